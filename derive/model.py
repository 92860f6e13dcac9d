"""The frozen model description: every derived quantity of one robot, in SymPy.

``derive_model(robot)`` returns a :class:`Model` holding the symbols, the named
parameter vectors (theta_d, theta_k, the base kinematic parameters) and the derived
expressions: M, C, g, the regressors Y_d, Y_a, Y_b, Y_dr, the slices dM/dtheta_d, the
task maps x_i, Jacobians J_i and kinematic regressors Y_ki, and the coupling structure
of Ybar_dr / theta_dk.
"""
from __future__ import annotations

import random
from dataclasses import dataclass

import sympy as sp

from .dynamics import derive_dynamics, equivalent_link, physical_symbols
from .kinematics import Param, TaskModel, derive_tasks, kinematic_base
from .robot import Robot


@dataclass(frozen=True)
class CouplingEntry:
    """One column of Ybar_dr and its theta_dk entry: the (i, j) pairs merged into it.

    The pairs share one column; the entry is the sum of their theta_d,i theta_k,j."""

    name: str
    pairs: tuple[tuple[int, int], ...]  # (theta_d index, theta_k index), 0-based


@dataclass(frozen=True)
class Model:
    robot: Robot
    q: tuple
    qd: tuple
    qdd: tuple
    qdr: tuple
    qddr: tuple
    theta_d: list
    theta_k: list
    kin_base: list
    equivalent: dict
    M: sp.Matrix
    C: sp.Matrix
    g: sp.Matrix
    Yd: sp.Matrix
    Ya: sp.Matrix
    Yb: sp.Matrix
    Ydr: sp.Matrix
    dM: list             # dM/dtheta_d,i (n x n), one per theta_d entry
    tasks: list          # [TaskModel]
    theta_k_monomials: list
    coupling: list       # [CouplingEntry]

    @property
    def n(self) -> int:
        return self.robot.n

    @property
    def m(self) -> int:
        return sum(t.dim for t in self.tasks)

    @property
    def Yk(self) -> sp.Matrix:
        return sp.Matrix.vstack(*[t.Yk for t in self.tasks])

    @property
    def J(self) -> sp.Matrix:
        return sp.Matrix.vstack(*[t.J for t in self.tasks])


def _coupling_structure(n, dM, Yk, theta_d, theta_k) -> list[CouplingEntry]:
    """Columns (i, j) of Ybar_dr are dM/dtheta_d,i G Yk e_j for any G (n x m).

    A column is identically zero iff dM_i = 0 or Yk e_j = 0; two columns are identical for
    every G iff kron(dM_i, (Yk e_j)^T) agree as functions.  Candidates are grouped by a
    numeric fingerprint at random states and each merge is then confirmed symbolically.
    """
    cols = []
    for i in range(len(theta_d)):
        if dM[i].is_zero_matrix:
            continue
        for j in range(len(theta_k)):
            y = Yk[:, j]
            if y.is_zero_matrix:
                continue
            cols.append((i, j))
    syms = sorted(set().union(*[dM[i].free_symbols for i in range(len(dM))], Yk.free_symbols),
                  key=lambda s: s.name)
    rng = random.Random(20240)
    points = [{s: sp.Float(rng.uniform(-2.0, 2.0), 30) for s in syms} for _ in range(3)]

    def kron(i, j):
        return [sp.expand(a * b) for a in dM[i] for b in Yk[:, j]]

    def fingerprint(i, j):
        k = kron(i, j)
        return tuple(round(float(e.subs(p).evalf(25)), 11) for p in points for e in k)

    groups: dict = {}
    order = []
    for c in cols:
        fp = fingerprint(*c)
        for key, members in groups.items():
            if key == fp and all(sp.expand(a - b) == 0 for a, b in zip(kron(*members[0]), kron(*c))):
                members.append(c)
                break
        else:
            groups[fp] = [c]
            order.append(fp)
    out = []
    for fp in order:
        pairs = tuple(groups[fp])
        name = " + ".join(f"{theta_d[i].name}*{theta_k[j].name}" for i, j in pairs)
        out.append(CouplingEntry(name, pairs))
    return out


def derive_model(robot: Robot) -> Model:
    n = robot.n
    q = tuple(sp.Symbol(f"q{i + 1}", real=True) for i in range(n))
    qd = tuple(sp.Symbol(f"qd{i + 1}", real=True) for i in range(n))
    qdd = tuple(sp.Symbol(f"qdd{i + 1}", real=True) for i in range(n))
    qdr = tuple(sp.Symbol(f"qdr{i + 1}", real=True) for i in range(n))
    qddr = tuple(sp.Symbol(f"qddr{i + 1}", real=True) for i in range(n))
    phys = physical_symbols(robot)
    dyn = derive_dynamics(robot, phys, q, qd)
    th = [p.symbol for p in dyn.theta_d]

    def regressor(expr):
        return sp.Matrix(expr).jacobian(th).applyfunc(sp.expand)

    M, C, g = dyn.M, dyn.C, dyn.g
    Yd = regressor(M * sp.Matrix(qdd) + C * sp.Matrix(qd) + g)
    Ydr = regressor(M * sp.Matrix(qddr) + C * sp.Matrix(qdr) + g)
    Ya = regressor(M * sp.Matrix(qd))
    Yb = regressor(-dyn.Mdot * sp.Matrix(qd) + C * sp.Matrix(qd) + g)
    dM = [M.diff(s).applyfunc(sp.expand) for s in th]

    base = kinematic_base(robot, phys)
    theta_k, tasks, monos = derive_tasks(robot, q, qd, base)
    Yk = sp.Matrix.vstack(*[t.Yk for t in tasks])
    coupling = _coupling_structure(n, dM, Yk, dyn.theta_d, theta_k)
    return Model(robot=robot, q=q, qd=qd, qdd=qdd, qdr=qdr, qddr=qddr,
                 theta_d=dyn.theta_d, theta_k=theta_k, kin_base=base,
                 equivalent=equivalent_link(robot, phys), M=M, C=C, g=g, Yd=Yd, Ya=Ya, Yb=Yb,
                 Ydr=Ydr, dM=dM, tasks=tasks, theta_k_monomials=monos, coupling=coupling)


__all__ = ["Model", "CouplingEntry", "derive_model", "Param", "TaskModel"]

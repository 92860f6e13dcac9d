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
from fractions import Fraction

import sympy as sp

from .dynamics import derive_dynamics, equivalent_link, physical_symbols
from .kinematics import Param, TaskModel, derive_tasks, kinematic_base
from .baseparams import rational_state
from ramgen.describe.planar import Robot

from .sx import ModelSX
from ramgen.describe.urdf import unit_circle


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

    # -- the model interface the generator uses (derive.spatial.SpatialModel has it too) --
    def sx(self) -> ModelSX:
        """The model's quantities as CasADi SX expressions."""
        return ModelSX(self)

    def physical_values(self) -> dict:
        """Symbol -> value of the robot file's physical parameters (the names the parameter
        formulas use), so the runtime can evaluate them for another tool without the generator."""
        vals = {}
        for i, lk in enumerate(self.robot.links, start=1):
            vals.update({f"m{i}": lk.mass, f"I{i}": lk.inertia, f"l{i}": lk.length, f"lc{i}": lk.com})
        if self.robot.tool is not None:
            t = self.robot.tool
            vals.update(me=t.mass, Ie=t.inertia, le=t.length, lce=t.com, de=t.deflection)
        return vals

    def manifest_extra(self) -> dict:
        """Manifest entries of this kind of model only (none for a planar chain)."""
        return {}


class ExactEvaluator:
    """Exact rational value of SymPy expressions at one state: joint angles enter through
    cos/sin only, at rational points of the unit circle (``cs``: q_i -> (cos, sin)); any
    other symbol takes its value from ``values``; Floats are read as exact decimals.
    Angle sums are expanded by angle addition, constants by ``derive.urdf.unit_circle``
    (exact for multiples of pi/2).  Memoized over shared subtrees."""

    def __init__(self, cs: dict, values: dict):
        self.cs, self.values, self.memo = cs, values, {}

    def trig(self, arg):
        c, s = Fraction(1), Fraction(0)
        const = sp.Integer(0)
        for term in sp.Add.make_args(sp.expand(arg)):
            coeff, rest = term.as_coeff_Mul()
            if rest in self.cs and coeff.is_Integer:
                ci, si = self.cs[rest]
                if coeff < 0:
                    si = -si
                for _ in range(abs(int(coeff))):
                    c, s = c * ci - s * si, s * ci + c * si
            else:
                const += term
        if const != 0:
            if not const.is_number:
                raise TypeError(f"cannot evaluate the angle {arg} exactly")
            co, so = unit_circle(Fraction(repr(float(const))))
            c, s = c * co - s * so, s * co + c * so
        return c, s

    def __call__(self, e):
        if e in self.memo:
            return self.memo[e]
        if e.is_Symbol:
            out = self.values[e]
        elif e.is_Rational:
            out = Fraction(int(e.p), int(e.q))
        elif e.is_Float:
            out = Fraction(repr(float(e)))
        elif isinstance(e, sp.Add):
            out = sum((self(a) for a in e.args), Fraction(0))
        elif isinstance(e, sp.Mul):
            out = Fraction(1)
            for a in e.args:
                out *= self(a)
        elif isinstance(e, sp.Pow) and e.exp.is_Integer:
            out = self(e.base) ** int(e.exp)
        elif isinstance(e, (sp.cos, sp.sin)):
            c, s_ = self.trig(e.args[0])
            out = c if isinstance(e, sp.cos) else s_
        else:
            raise TypeError(f"cannot evaluate {type(e).__name__} exactly: {e}")
        self.memo[e] = out
        return out


COUPLING_SAMPLES = 3


def _coupling_structure(q, dM, Yk, theta_d, theta_k) -> list[CouplingEntry]:
    """Columns (i, j) of Ybar_dr are dM/dtheta_d,i G Yk e_j for any G (n x m).

    A column is identically zero iff dM_i = 0 or Yk e_j = 0; two columns are identical for
    every G iff kron(dM_i, (Yk e_j)^T) agree as functions.  They are compared exactly, by
    their rational values at COUPLING_SAMPLES states of a fixed-seed generator (angles at
    rational points of the unit circle, velocities rational): equal functions give equal
    values, and different ones differ at random rational points.
    """
    cols = []
    used_i = [i for i in range(len(theta_d)) if not dM[i].is_zero_matrix]
    used_j = [j for j in range(len(theta_k)) if not Yk[:, j].is_zero_matrix]
    cols = [(i, j) for i in used_i for j in used_j]
    others = sorted(set().union(*[dM[i].free_symbols for i in used_i], Yk.free_symbols) - set(q),
                    key=lambda s: s.name)
    rng = random.Random(20240)
    values = []
    for _ in range(COUPLING_SAMPLES):
        cs, _, vel, _ = rational_state(rng, len(q), ["revolute"] * len(q))
        ev = ExactEvaluator(dict(zip(q, cs)), {s: Fraction(rng.randint(-9, 9), rng.randint(1, 7)) for s in others})
        values.append(({i: [ev(e) for e in dM[i]] for i in used_i},
                       {j: [ev(e) for e in Yk[:, j]] for j in used_j}))
    groups: dict = {}
    for i, j in cols:
        key = tuple(a * b for dv, yv in values for a in dv[i] for b in yv[j])
        groups.setdefault(key, []).append((i, j))
    out = []
    for pairs in groups.values():  # in order of first appearance
        name = " + ".join(f"{theta_d[i].name}*{theta_k[j].name}" for i, j in pairs)
        out.append(CouplingEntry(name, tuple(pairs)))
    return out


def linear_coefficients(X: sp.Matrix, th: list) -> list[sp.Matrix]:
    """The matrices X_i of X = sum_i X_i theta_i, for X expanded and linear in the symbols th
    (M, C, g and Mdot are): every term of an entry carries exactly one theta factor, so one
    pass over the terms sorts them by that factor -- the same expressions as X.diff(theta_i)
    after expansion, without differentiating the whole expression p_d times.  An entry whose
    terms are not of that form falls back to differentiation."""
    index = {s: i for i, s in enumerate(th)}
    out = [sp.zeros(X.rows, X.cols) for _ in th]
    for r in range(X.rows):
        for c in range(X.cols):
            e = X[r, c]
            parts = [[] for _ in th]
            for term in sp.Add.make_args(e):
                if term == 0:
                    continue
                factors = sp.Mul.make_args(term)
                hits = [f for f in factors if f in index]
                rest = sp.Mul(*[f for f in factors if f not in index]) if len(hits) == 1 else None
                if rest is None or rest.free_symbols & index.keys():
                    parts = None
                    break
                parts[index[hits[0]]].append(rest)
            for i in range(len(th)):
                out[i][r, c] = sp.expand(e.diff(th[i])) if parts is None else sp.Add(*parts[i])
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

    M, C, g = dyn.M, dyn.C, dyn.g
    dM, dC, dg, dMdot = (linear_coefficients(X, th) for X in (M, C, g, dyn.Mdot))

    def regressor(*products):
        """Columns i = sum over (coefficient matrices of theta_d,i, vector) products, expanded:
        the Jacobian of the sum of those products in theta_d, which is linear in theta_d."""
        cols = [sp.zeros(n, 1) for _ in th]
        for coeffs, v in products:
            for i in range(len(th)):
                cols[i] += coeffs[i] * v
        return sp.Matrix.hstack(*cols).applyfunc(sp.expand)

    one = sp.ones(1, 1)
    Yd = regressor((dM, sp.Matrix(qdd)), (dC, sp.Matrix(qd)), (dg, one))
    Ydr = regressor((dM, sp.Matrix(qddr)), (dC, sp.Matrix(qdr)), (dg, one))
    Ya = regressor((dM, sp.Matrix(qd)))
    Yb = regressor(([-D for D in dMdot], sp.Matrix(qd)), (dC, sp.Matrix(qd)), (dg, one))

    base = kinematic_base(robot, phys)
    theta_k, tasks, monos = derive_tasks(robot, q, qd, base)
    Yk = sp.Matrix.vstack(*[t.Yk for t in tasks])
    coupling = _coupling_structure(q, dM, Yk, dyn.theta_d, theta_k)
    return Model(robot=robot, q=q, qd=qd, qdd=qdd, qdr=qdr, qddr=qddr,
                 theta_d=dyn.theta_d, theta_k=theta_k, kin_base=base,
                 equivalent=equivalent_link(robot, phys), M=M, C=C, g=g, Yd=Yd, Ya=Ya, Yb=Yb,
                 Ydr=Ydr, dM=dM, tasks=tasks, theta_k_monomials=monos, coupling=coupling)


__all__ = ["Model", "CouplingEntry", "derive_model", "Param", "TaskModel"]

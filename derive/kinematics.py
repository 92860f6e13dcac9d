"""Planar-chain kinematics, the task library and the kinematic parameter vector theta_k.

Points along the chain are sums of rotating vectors ``c * e(psi)`` with
``e(psi) = (cos psi, sin psi)`` and ``psi`` a joint-angle sum (plus a constant).  Task
maps are built from those points; their velocities ``J(q) qdot`` are polynomials in the
*base* geometric parameters (link lengths, and the tool-tip offset ``a_n, b_n`` of the
last link), and every monomial that appears becomes one entry of theta_k.  For the
paper's arm that gives exactly Appendix 2's list
``(l1, l2, l3 + le cos de, le sin de, l2 (l3 + le cos de), l2 le sin de)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ramgen import tasks as registry
from ramgen.describe.planar import Robot, Task, task_dim


@dataclass(frozen=True)
class Param:
    """One named entry of a parameter vector: symbol, formula in physical symbols, value."""

    name: str
    symbol: sp.Symbol
    formula: sp.Expr
    value: float


@dataclass(frozen=True)
class TaskModel:
    name: str
    kind: str
    dim: int
    x: sp.Matrix    # task value, in q and the base kinematic symbols
    Yk: sp.Matrix   # kinematic regressor: xdot = Yk(q, qd) theta_k
    J: sp.Matrix    # task Jacobian J(q, theta_k) = d(Yk theta_k)/d qd


def angles(q):
    """Absolute link angles phi_j = q_1 + ... + q_j."""
    out, acc = [], sp.Integer(0)
    for qi in q:
        acc = acc + qi
        out.append(acc)
    return out


def kinematic_base(robot: Robot, phys: dict):
    """Base geometric parameters: lengths of links 1..n-1, and a_n, b_n of the last link.

    ``a_n`` / ``b_n`` are the tool tip's offset from joint n along / across the last link's
    axis (``a_n = l_n + l_e cos d_e``, ``b_n = l_e sin d_e``); without a tool ``a_n = l_n``
    and ``b_n`` does not exist.
    """
    n = robot.n
    base = []
    for i in range(n - 1):
        s = sp.Symbol(f"l{i + 1}", positive=True)
        base.append(Param(f"l{i + 1}", s, phys[f"l{i + 1}"], float(phys[f"l{i + 1}"].subs(phys["values"]))))
    ln = phys[f"l{n}"]
    if robot.tool is not None:
        a = ln + phys["le"] * sp.cos(phys["de"])
        b = phys["le"] * sp.sin(phys["de"])
        base.append(Param(f"a{n}", sp.Symbol(f"a{n}", positive=True), a, float(a.subs(phys["values"]))))
        base.append(Param(f"b{n}", sp.Symbol(f"b{n}", real=True), b, float(b.subs(phys["values"]))))
    else:
        base.append(Param(f"a{n}", sp.Symbol(f"a{n}", positive=True), ln, float(ln.subs(phys["values"]))))
    return base


def frame_terms(robot: Robot, frame: str, base, phi):
    """A chain point as a list of (coefficient, angle) terms of c * e(angle)."""
    n = robot.n
    syms = [p.symbol for p in base]
    if frame == "tip":
        terms = [(syms[i], phi[i]) for i in range(n - 1)]
        terms.append((syms[n - 1], phi[n - 1]))
        if robot.tool is not None:
            terms.append((syms[n], phi[n - 1] + sp.pi / 2))
        return terms
    k = int(frame[len("joint"):]) - 1  # joint k+1 sits at the end of link k
    return [(syms[i], phi[i]) for i in range(k)]


def point(terms):
    return sp.Matrix([sum((c * sp.cos(a) for c, a in terms), sp.Integer(0)),
                      sum((c * sp.sin(a) for c, a in terms), sp.Integer(0))])


def squared_norm(terms):
    """|sum c_t e(a_t)|^2 expanded exactly as sum c_t c_u cos(a_t - a_u)."""
    out = sp.Integer(0)
    for t, (ct, at) in enumerate(terms):
        out += ct * ct
        for cu, au in terms[t + 1:]:
            out += 2 * ct * cu * sp.cos(at - au)
    return out


class PlanarGeometry:
    """The chain points a planar kind's ``planar_value`` builds its value from (ramgen.tasks):
    absolute angles ``phi``, a frame's rotating-vector terms, a point, a squared norm."""

    matrix = staticmethod(sp.Matrix)
    point = staticmethod(point)
    squared_norm = staticmethod(squared_norm)

    def __init__(self, robot: Robot, base, phi):
        self.robot, self.base, self.phi = robot, base, phi

    def frame_terms(self, frame: str):
        return frame_terms(self.robot, frame, self.base, self.phi)


def task_value(robot: Robot, task: Task, base, phi) -> sp.Matrix:
    return registry.kind(task.kind).planar_value(task, PlanarGeometry(robot, base, phi))


def _monomial_key(expo):
    return (sum(expo), tuple(-e for e in expo))


def derive_tasks(robot: Robot, q, qd, base):
    """Task maps, theta_k (named monomials of the base parameters) and regressors Y_k."""
    phi = angles(q)
    bsyms = [p.symbol for p in base]
    values = [task_value(robot, t, base, phi) for t in robot.tasks]
    vels = [sp.expand(x.jacobian(q) * sp.Matrix(qd)) for x in values]

    monos = set()
    polys = []
    for t, v in zip(robot.tasks, vels):
        rows = []
        if registry.kind(t.kind).KNOWN:   # known exactly: no kinematic parameter, Y_k = 0
            polys.append(rows)
            continue
        for e in v:
            poly = sp.Poly(e, *bsyms)
            if any(sum(m) == 0 for m in poly.monoms()):
                raise ValueError("task velocity has a term free of kinematic parameters")
            rows.append(poly)
            monos.update(poly.monoms())
        polys.append(rows)
    order = sorted(monos, key=_monomial_key)

    theta_k = []
    for j, expo in enumerate(order):
        formula = sp.Mul(*[p.formula ** e for p, e in zip(base, expo)])
        value = 1.0
        for p, e in zip(base, expo):
            value *= p.value ** e
        theta_k.append(Param(f"theta_k{j + 1}", sp.Symbol(f"theta_k{j + 1}", real=True), formula, value))
    tk_syms = sp.Matrix([p.symbol for p in theta_k])

    tasks = []
    for t, x, rows in zip(robot.tasks, values, polys):
        Yk = sp.zeros(task_dim(t), len(order))
        for r, poly in enumerate(rows):
            coeffs = dict(zip(poly.monoms(), poly.coeffs()))
            for j, expo in enumerate(order):
                if expo in coeffs:
                    Yk[r, j] = sp.expand(coeffs[expo])
        J = x.jacobian(q) if registry.kind(t.kind).KNOWN else (Yk * tk_syms).jacobian(qd)
        tasks.append(TaskModel(t.name, t.kind, task_dim(t), x, Yk, J))
    monomial_names = ["*".join(f"{s}" if e == 1 else f"{s}^{e}" for s, e in zip(bsyms, expo) if e)
                      for expo in order]
    return theta_k, tasks, monomial_names

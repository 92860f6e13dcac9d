"""Rigid-body dynamics of the planar chain, linear in the dynamic parameters theta_d.

Each body j (link j; the last link merged with the tool into Appendix 2's equivalent
link) has its centre of mass at ``p_cj = sum_{i<j} l_i e(phi_i) + lc_j e(phi_j + d_j)``,
so its velocity is a sum of rotating vectors and its kinetic energy expands exactly into
``Omega_a Omega_b cos(angle difference)`` terms (``Omega_j = qd_1 + ... + qd_j``).  The
coefficients of those terms are the dynamic parameters, grouped as in Appendix 2:

* ``theta_d,j`` (j = 1..n): the constant part of ``M_jj``;
* one parameter per body j and inner link i < j: ``m_j l_i lc_j`` (COM term), and
  ``m_j l_i l_k`` for i < k < j (length term), ordered by (i, j, COM first, k);
* with gravity: ``(m_{i+1} + ... + m_n) l_i`` and ``m_j lc_j``.

M follows from the Lagrangian (Hessian of T in qd), C from Christoffel symbols, g from
the potential.  The offsets ``d_j`` (0 for a plain link, ``delta_ne`` for the equivalent
link) are known constants, as Appendix 2 assumes.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import sympy as sp

from .kinematics import Param, angles
from ramgen.describe.planar import Robot


def physical_symbols(robot: Robot) -> dict:
    """Symbols for masses, inertias, lengths, COM distances (and the tool), with values."""
    phys, values = {}, {}
    for i, lk in enumerate(robot.links, start=1):
        for key, attr in (("m", "mass"), ("I", "inertia"), ("l", "length"), ("lc", "com")):
            s = sp.Symbol(f"{key}{i}", positive=True)
            phys[f"{key}{i}"] = s
            values[s] = sp.Float(getattr(lk, attr), 17)
    if robot.tool is not None:
        for key, attr in (("me", "mass"), ("Ie", "inertia"), ("le", "length"), ("lce", "com")):
            s = sp.Symbol(key, positive=True)
            phys[key] = s
            values[s] = sp.Float(getattr(robot.tool, attr), 17)
        s = sp.Symbol("de", real=True)
        phys["de"] = s
        values[s] = sp.Float(robot.tool.deflection, 17)
    phys["values"] = values
    return phys


@dataclass(frozen=True)
class Body:
    """Body j of the dynamic chain, as formulas in the physical symbols."""

    mass: sp.Expr
    com: sp.Expr       # distance joint j -> COM
    offset: sp.Expr    # angle of the COM from the link axis (a known constant)
    inertia: sp.Expr   # about the body's own COM


def _equivalent_formulas(robot: Robot, phys: dict) -> dict:
    """Appendix 2's equivalent last link (last link + tool) in the physical symbols."""
    n = robot.n
    m, lc, I, ln = phys[f"m{n}"], phys[f"lc{n}"], phys[f"I{n}"], phys[f"l{n}"]
    me, Ie, le_c, de = phys["me"], phys["Ie"], phys["lce"], phys["de"]
    tool_x, tool_y = ln + le_c * sp.cos(de), le_c * sp.sin(de)  # tool COM in the link frame
    m_e = m + me
    x_e = (m * lc + me * tool_x) / m_e
    y_e = me * tool_y / m_e
    I_e = I + m * ((lc - x_e) ** 2 + y_e ** 2) + Ie + me * ((tool_x - x_e) ** 2 + (tool_y - y_e) ** 2)
    return {"m": m_e, "lc": sp.sqrt(x_e ** 2 + y_e ** 2), "delta": sp.atan2(y_e, x_e), "I": I_e}


def bodies(robot: Robot, phys: dict) -> list[Body]:
    """The dynamic chain; with a tool the last body is the equivalent link, written with
    its own symbols (m3e, lc3e, I3e for a 3-link arm) whose values come from Appendix 2."""
    out = []
    n = robot.n
    for j in range(1, n + 1):
        out.append(Body(phys[f"m{j}"], phys[f"lc{j}"], sp.Integer(0), phys[f"I{j}"]))
    if robot.tool is not None:
        eq = equivalent_link(robot, phys)
        out[-1] = Body(eq["m"].symbol, eq["lc"].symbol, sp.Float(eq["delta"].value, 17), eq["I"].symbol)
        for key in ("m", "lc", "I"):
            phys["values"][eq[key].symbol] = sp.Float(eq[key].value, 17)
    return out


def equivalent_link(robot: Robot, phys: dict) -> dict:
    """Appendix 2's equivalent last link (m_ne, l_cne, delta_ne, I_ne) as named Params."""
    if robot.tool is None:
        return {}
    n = robot.n
    vals = phys["values"]
    return {key: Param(f"{key}{n}e", sp.Symbol(f"{key}{n}e", positive=key != "delta"), f,
                       float(f.subs(vals).evalf(30)))
            for key, f in _equivalent_formulas(robot, phys).items()}


@dataclass(frozen=True)
class Dynamics:
    theta_d: list          # [Param]
    M: sp.Matrix           # M(q; theta_d symbols)
    C: sp.Matrix           # Christoffel-form C(q, qd; theta_d)
    g: sp.Matrix           # gravity vector g(q; theta_d)
    Mdot: sp.Matrix        # dM/dt along qd


def _kinetic_terms(n: int):
    """The kinetic-energy structure: (key, a, b, angle-offset) per cross parameter."""
    cross = []
    for i in range(n - 1):
        for j in range(i + 1, n):
            cross.append(((i, j, 0, 0), i, j, ("com", j)))
            for k in range(i + 1, j):
                cross.append(((i, j, 1, k), i, k, ("len", j)))
    cross.sort(key=lambda c: c[0])
    return cross


def _circle(offset) -> tuple:
    from ramgen.describe.urdf import unit_circle
    return unit_circle(Fraction(repr(float(offset))))


def appendix2_columns(robot: Robot, cross, offsets, grav_offsets, cs, qd, qdd) -> list:
    """The Appendix-2 regressor at one exact state, row by row (the Lagrange operator of
    each energy term, evaluated in exact rationals: cos/sin of the absolute angles by
    angle addition from the joints' rational points of the unit circle)."""
    n = robot.n
    C, S, c, s = [], [], Fraction(1), Fraction(0)
    for ci, si in cs:
        c, s = c * ci - s * si, s * ci + c * si
        C.append(c)
        S.append(s)
    Om, Omd, acc, accd = [], [], Fraction(0), Fraction(0)
    for v, a in zip(qd, qdd):
        acc, accd = acc + v, accd + a
        Om.append(acc)
        Omd.append(accd)

    def le(k, a):
        return 1 if k <= a else 0

    def angle(b, a, off):
        """cos, sin of phi_b + off - phi_a (a = None: phi_b + off)."""
        co, so = _circle(off) if off != 0 else (Fraction(1), Fraction(0))
        cb, sb = C[b], S[b]
        if a is not None:
            cb, sb = cb * C[a] + sb * S[a], sb * C[a] - cb * S[a]
        return cb * co - sb * so, sb * co + cb * so

    cols = []
    for i in range(n):  # 1/2 (theta_i - theta_i+1) Omega_i^2
        cols.append([le(k, i) * Omd[i] - (le(k, i - 1) * Omd[i - 1] if i > 0 else 0) for k in range(n)])
    for key, a, b, (what, j) in cross:  # theta Omega_a Omega_b cos(phi_b + off - phi_a)
        cp, sp_ = angle(b, a, offsets[j] if what == "com" else 0)
        u, w, ud, wd = Om[a], Om[b], Omd[a], Omd[b]
        cols.append([(le(k, a) * wd + le(k, b) * ud) * cp - (le(k, a) * w + le(k, b) * u) * sp_ * (w - u)
                     + u * w * sp_ * (le(k, b) - le(k, a)) for k in range(n)])
    gx, gy = (Fraction(repr(float(g))) for g in robot.gravity)
    for idx, off in grav_offsets:  # -theta (gx cos + gy sin)(phi_idx + off)
        cp, sp_ = angle(idx, None, off)
        cols.append([(gx * sp_ - gy * cp) * le(k, idx) for k in range(n)])
    return [[col[k] for col in cols] for k in range(n)]


def gravity_spec(robot: Robot, offsets) -> list:
    """The gravity terms' angles as (joint index, offset): phi_i for i < n, then phi_j + d_j."""
    if not any(v != 0.0 for v in robot.gravity):
        return []
    return [(i, sp.Integer(0)) for i in range(robot.n - 1)] + [(j, offsets[j]) for j in range(robot.n)]


def base_parameter_reduction(robot: Robot):
    """The exact reduction of a planar chain's Appendix-2 regressor (without deriving M)."""
    phys = physical_symbols(robot)
    offsets = [b.offset for b in bodies(robot, phys)]
    return minimal_reduction(robot, _kinetic_terms(robot.n), offsets, gravity_spec(robot, offsets))


def minimal_reduction(robot: Robot, cross, offsets, grav_spec):
    """Exact reduction of the Appendix-2 regressor to its independent columns."""
    from .baseparams import rational_state, reduce_columns
    width = robot.n + len(cross) + len(grav_spec)

    def rows(rng):
        cs, _, qd, qdd = rational_state(rng, robot.n, ["revolute"] * robot.n)
        return appendix2_columns(robot, cross, offsets, grav_spec, cs, qd, qdd)

    return reduce_columns(rows, width, 20261216)


def derive_dynamics(robot: Robot, phys: dict, q, qd) -> Dynamics:
    n = robot.n
    B = bodies(robot, phys)
    vals = phys["values"]
    l = [phys[f"l{i + 1}"] for i in range(n)]
    phi = angles(q)
    Omega = angles(qd)
    offsets = [b.offset for b in B]

    params = []  # (name, formula)
    # Diagonal groups: theta_d,j = sum_{i>=j} A_i,  A_i = m_i lc_i^2 + I_i + (sum_{k>i} m_k) l_i^2
    A = []
    for i in range(n):
        heavier = sum((B[k].mass for k in range(i + 1, n)), sp.Integer(0))
        A.append(B[i].mass * B[i].com ** 2 + B[i].inertia + heavier * l[i] ** 2)
    for j in range(n):
        params.append(sum(A[j:], sp.Integer(0)))
    cross = _kinetic_terms(n)
    for key, i, k, (what, j) in cross:
        if what == "com":
            params.append(B[j].mass * l[i] * B[j].com)
        else:
            params.append(B[j].mass * l[i] * l[k])
    gravity = sp.Matrix([sp.Float(robot.gravity[0], 17), sp.Float(robot.gravity[1], 17)])
    has_gravity = any(v != 0.0 for v in robot.gravity)
    grav_spec = gravity_spec(robot, offsets)   # (joint index, offset) of each gravity term
    grav_terms = [phi[i] + off for i, off in grav_spec]
    if has_gravity:
        for i in range(n - 1):
            params.append(sum((B[k].mass for k in range(i + 1, n)), sp.Integer(0)) * l[i])
        for j in range(n):
            params.append(B[j].mass * B[j].com)

    theta = [sp.Symbol(f"theta_d{p + 1}", real=True) for p in range(len(params))]
    if robot.parameters == "minimal":
        # keep the independent Appendix-2 columns (exact reduction); the others are folded
        # into them: theta_b = R theta, and the dependent entries are set to 0 (exact,
        # since R has the identity at the pivots)
        red = minimal_reduction(robot, cross, offsets, grav_spec)
        pivots = set(red.pivots)
        params = [sp.Add(*[sp.Rational(c.numerator, c.denominator) * f for c, f in zip(row, params) if c])
                  for row in red.rows]
        names = {p: k for k, p in enumerate(red.pivots)}
        theta = [sp.Symbol(f"theta_d{names[p] + 1}", real=True) if p in pivots else sp.Integer(0)
                 for p in range(len(theta))]
    theta_d = [Param(f"theta_d{k + 1}", sp.Symbol(f"theta_d{k + 1}", real=True), f,
                   float(f.subs(vals).evalf(30))) for k, f in enumerate(params)]

    # Kinetic energy in theta_d.
    T = sp.Integer(0)
    for i in range(n):
        Ai = theta[i] - (theta[i + 1] if i + 1 < n else 0)
        T += sp.Rational(1, 2) * Ai * Omega[i] ** 2
    for p, (key, i, k, (what, j)) in enumerate(cross):
        th = theta[n + p]
        if what == "com":
            T += th * Omega[i] * Omega[j] * sp.cos(phi[j] + offsets[j] - phi[i])
        else:
            T += th * Omega[i] * Omega[k] * sp.cos(phi[k] - phi[i])
    M = sp.Matrix(n, n, lambda a, b: sp.expand(sp.diff(T, qd[a], qd[b])))

    # Potential energy U = -sum m_j g . p_cj, in theta_d.
    U = sp.Integer(0)
    if has_gravity:
        base = n + len(cross)
        for t, ang in enumerate(grav_terms):
            U -= theta[base + t] * (gravity[0] * sp.cos(ang) + gravity[1] * sp.sin(ang))
    g = sp.Matrix([sp.expand(sp.diff(U, qi)) for qi in q])

    dM = [M.diff(qi) for qi in q]
    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sp.expand(sum((sp.Rational(1, 2) * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * qd[i]
                                     for i in range(n)), sp.Integer(0)))
    Mdot = sp.Matrix(n, n, lambda a, b: sp.expand(sum((dM[i][a, b] * qd[i] for i in range(n)),
                                                      sp.Integer(0))))
    return Dynamics(theta_d, M, C, g, Mdot)

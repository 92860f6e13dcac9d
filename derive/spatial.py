"""The model of a spatial arm (URDF robot): base parameters, recursive dynamics, tasks.

``derive_spatial(robot)`` returns a :class:`SpatialModel` with the same fields the
emitter reads from a planar :class:`derive.model.Model` (named theta_d, theta_k, the
base kinematic parameters, the tasks, the coupling structure) and, instead of SymPy
matrices, the quantities as CasADi SX graphs of the recursions in
``derive/recursion.py``:

* theta_d: base parameters of the joint-torque regressor (gravity included when it is
  non-zero), found by exact row reduction (``derive/baseparams.py``), each a named
  linear combination of the standard parameters ``m<j>, mx<j>, ..., Izz<j>`` of body j
  (link j with everything rigidly fixed behind it, and the tool on the tip link).  The
  dynamics run on ``theta_std = E theta_d`` (theta_d at the pivot positions, zeros
  elsewhere), which is exact because ``Y_std E = Y_b``.
* M = d tau / d qdd, g = tau(q, 0, 0), C qd + g = tau(q, qd, 0) (RNEA); C(q, qd) in
  Christoffel form as (1/2) d(C(q, qd) qd)/d qd (the Christoffel velocity terms are a
  symmetric bilinear form in qd); Y_d, Y_a (M qd) by the regressor recursion; Y_dr =
  Y(q, 0, qddr) + (1/2) (d Y(q, qd, 0)/d qd) qdr, i.e. M qddr + C(q, qd) qdr + g;
  Y_b = -dT/dq + g (since Mdot - C = C^T and C^T qd = dT/dq for the Christoffel C);
  dM/dtheta_d slices.
* Tasks: ``position`` of a frame or the tool tip (row selection) and ``axis`` (the tool
  axis, two rows), linear in the kinematic parameters theta_kb: joint-origin
  translations along the task's path, the travel direction of each prismatic joint on it
  (per unit of q_j: the origin moves by q_j times it), the task frame's offset, the tool
  tip t, the tool axis a.  theta_k is their identifiable reduction (the same exact row reduction on the
  kinematic regressor), so Y_k theta_k = J qd.  ``joint`` (posture: x = q_j) is known
  exactly: its J row is the unit row and its Y_k row is zero (J qd = qd_j).
* Ybar_dr is evaluated from the dM slices, G and Y_k (an MX Function: one n x n times
  n x p_k product per slice), never expanded; its columns are the (theta_d, theta_k)
  pairs whose columns differ, merged exactly as in the planar model.
"""
from __future__ import annotations

import random
from dataclasses import dataclass
from fractions import Fraction

import casadi as ca
import sympy as sp

from . import recursion as rc
from .baseparams import Reduction, rational_state, reduce_columns
from .sx import ModelSX, build_symbols
from .kinematics import Param
from .model import CouplingEntry, Model
from ramgen import tasks as registry
from ramgen.describe.urdf import STD_NAMES, SpatialRobot
from ramgen.control.structured import coupling_columns

DYN_SEED = 20261213
KIN_SEED = 20261214
COUPLING_SEED = 20261215
COUPLING_SAMPLES = 3
COUPLING_PRIME = 2 ** 61 - 1


def _residue(x, q: int) -> int:
    """x mod q for an exact rational (q prime), None where its denominator is divisible by q."""
    x = Fraction(x)
    d = x.denominator % q
    return None if d == 0 else x.numerator * pow(d, -1, q) % q


@dataclass(frozen=True)
class SpatialTaskModel:
    name: str
    kind: str
    dim: int


@dataclass
class SpatialModel:
    robot: SpatialRobot
    theta_d: list
    theta_k: list
    kin_base: list
    theta_std: list
    dyn_reduction: Reduction
    kin_reduction: Reduction
    std_columns: list          # (body, parameter index) of each standard parameter
    tasks: list
    theta_k_monomials: list
    coupling: list
    equivalent: dict
    kin_terms: list            # per kin_base entry: (kind, body, frame rotation or None, component)
    kin_columns: list          # columns of the kinematic regressor before reduction

    n = Model.n
    m = Model.m

    # -- the model interface the generator uses (see derive.model.Model) --
    def sx(self) -> SpatialSX:
        """The model's quantities as CasADi SX graphs of the recursion."""
        return SpatialSX(self)

    def physical_values(self) -> dict:
        """None: a URDF robot's parameters are the URDF's (the manifest names them)."""
        return {}

    def manifest_extra(self) -> dict:
        r = self.robot
        return {"urdf": {"file": r.urdf, "sha256": r.urdf_hash, "base": r.frames[0].name, "tip": r.tip,
                         "joints": [j.name for j in r.joints], "locked": [list(x) for x in r.locked],
                         "ranges": [{"lower": j.lower, "upper": j.upper, "velocity": j.velocity, "kind": j.kind}
                                          for j in r.joints],
                         "standard_parameters": [p.name for p in self.theta_std],
                         **({"tips": list(r.tips), "parents": list(r.parents)} if r.is_tree else {})}}


def _chain(robot: SpatialRobot, exact: bool) -> rc.Chain:
    return rc.Chain(robot.joints, exact, robot.parents or None)


def _std_symbols(n: int) -> list:
    return [sp.Symbol(f"{STD_NAMES[c]}{j + 1}", real=True) for j in range(n) for c in range(10)]


def _combination(row, syms) -> sp.Expr:
    return sp.Add(*[sp.Rational(c.numerator, c.denominator) * s for c, s in zip(row, syms) if c])


def dynamic_reduction(robot: SpatialRobot) -> tuple[Reduction, list]:
    chain = _chain(robot, exact=True)
    n = robot.n
    cols = [(j, c) for j in range(n) for c in range(10)]
    grav = list(robot.gravity_exact) if any(robot.gravity_exact) else None

    def rows(rng):
        cs, q, qd, qdd = rational_state(rng, n, chain.kinds)
        Y = rc.regressor_columns(chain, rc.kinematics(chain, cs, q, qd, qdd, grav), cols)
        return [[Y[c][i] for c in range(len(cols))] for i in range(n)]

    return reduce_columns(rows, len(cols), DYN_SEED), cols


# ------------------------------------------------------------------ kinematic parameters

def _task_frames(task) -> list:
    return registry.kind(task.kind).frames(task)


def _kin_layout(robot: SpatialRobot):
    """theta_kb entries: (name, value, kind, body, rotation, component).

    kind "origin": translation of joint j's origin (in the body it hangs from; body = j);
    "slide": the travel of a prismatic joint j per unit q_j (its axis in that body, ``R_origin k``: the translation
    is ``origin + q_j slide``); "offset": a task frame's translation in its body;
    "tool_tip": t (tip link frame); "tool_axis": a."""
    joints_used, frames = set(), []
    for t in robot.tasks:
        for name in _task_frames(t):
            fr = robot.frame(robot.tool_link if name == "tool" else name)
            joints_used.update(robot.ancestors(fr.body))
            if fr.name not in frames:
                frames.append(fr.name)
    out = []
    for j in sorted(joints_used):
        joint = robot.joints[j]
        for c in range(3):
            out.append((f"o{j + 1}{'xyz'[c]}", joint.translation[c], "origin", j, None, c))
        if joint.kind == "prismatic":
            travel = [sum((joint.rotation[r][k] * joint.axis[k] for k in range(3)), Fraction(0)) for r in range(3)]
            for c in range(3):
                out.append((f"s{j + 1}{'xyz'[c]}", travel[c], "slide", j, None, c))
    for name in frames:
        fr = robot.frame(name)
        tag = name.replace("-", "_")
        for c in range(3):
            out.append((f"{tag}_{'xyz'[c]}", fr.translation[c], "offset", fr.body, None, c))
    frames_used = [f for t in robot.tasks for f in _task_frames(t)]
    if robot.tool is not None and "tool" in frames_used:
        fr = robot.frame(robot.tool_link)
        for c in range(3):
            out.append((f"t{'xyz'[c]}", robot.tool.tip[c], "tool_tip", fr.body, fr.rotation, c))
        if any(registry.kind(t.kind).TOOL_AXIS for t in robot.tasks):
            for c in range(3):
                out.append((f"a{'xyz'[c]}", robot.tool.axis[c], "tool_axis", fr.body, fr.rotation, c))
    return out


def _frame_uses(robot, frame: str, entry) -> bool:
    """Whether the position of a frame (or the tool tip) depends on a theta_kb entry."""
    name, _, kind, body, _, _ = entry
    fr = robot.frame(robot.tool_link if frame == "tool" else frame)
    if kind in ("origin", "slide"):   # body: the joint's index
        return body in robot.ancestors(fr.body)
    if kind == "offset":
        return name.startswith(fr.name.replace("-", "_") + "_")
    return kind == "tool_tip" and frame == "tool"


def _sx(x):
    return ca.SX(x) if isinstance(x, (int, float)) else x


def _unit(c):
    return [1 if k == c else 0 for k in range(3)]


def _entry_vector(entry, R0, w, q, qd, parents):
    """(value, velocity) of one theta_kb entry's coefficient vector in the base frame: the
    entry's unit vector e rotated with its body, R0 e (velocity R0 (w x e)); a slide entry
    of joint j moves with q_j, q_j R0 e (velocity qd_j R0 e + q_j R0 (w x e)).  An origin or
    slide entry of joint j lives in the body joint j hangs from (``parents[j]``)."""
    _, _, kind, body, rot, c = entry
    e = _unit(c) if rot is None else [rot[r][c] for r in range(3)]  # tool vectors: the tool link's frame
    b = parents[body] if kind in ("origin", "slide") else body
    x, v = rc.matvec(R0[b], e), rc.matvec(R0[b], rc.cross(w[b], e))
    if kind == "slide":
        return rc.vscale(q[body], x), rc.vadd(rc.vscale(qd[body], x), rc.vscale(q[body], v))
    return x, v


def _linear_columns(uses, layout, R0, w, q, qd, parents):
    xs, vs = [], []
    for entry in layout:
        if uses(entry):
            x, v = _entry_vector(entry, R0, w, q, qd, parents)
        else:
            x, v = [0, 0, 0], [0, 0, 0]
        xs.append(x)
        vs.append(v)
    return xs, vs


class TaskContext:
    """What a spatial kind's derivation functions read (ramgen.tasks): the arm, theta_kb's
    layout, the bodies' base-frame rotations R0 and angular velocities w (None where only
    the layout matters), the joint positions q and velocities qd (a prismatic joint's
    travel multiplies its slide entries), the scalar operations (``derive/recursion.py``:
    Fraction or SX), and for the graphs theta_kb and the SX functions a value may use
    (sqrt, fmax, sumsqr, d/dq)."""

    ops = rc

    def __init__(self, robot: SpatialRobot, layout, R0=None, w=None, q=None, theta_kb=None, qd=None, exact=False):
        self.robot, self.layout, self.R0, self.w, self.q, self.theta_kb = robot, layout, R0, w, q, theta_kb
        self.qd = qd
        self.exact = exact   # exact rationals (the reductions) or floats / SX (the graphs)

    def frame_uses(self, frame: str, entry) -> bool:
        return _frame_uses(self.robot, frame, entry)

    def linear(self, uses):
        """(value, velocity) 3-vectors of every theta_kb entry ``uses`` selects (zero else)."""
        return _linear_columns(uses, self.layout, self.R0, self.w, self.q, self.qd, self.robot.parent_bodies)

    def joint_index(self, name: str) -> int:
        return [j.name for j in self.robot.joints].index(name)

    def combine(self, xs):
        """sum_e theta_kb,e xs_e as an SX 3-vector (xs: one 3-vector per entry)."""
        D = ca.vertcat(*[ca.horzcat(*[_sx(v[r]) for v in xs]) for r in range(3)])
        return ca.mtimes(D, self.theta_kb)

    sumsqr = staticmethod(ca.sumsqr)
    sqrt = staticmethod(ca.sqrt)
    fmax = staticmethod(ca.fmax)

    def derivative(self, expr) -> dict:
        """{column: entry} of d expr / d q (SX), its structural nonzeros."""
        g = ca.jacobian(expr, self.q)
        return {c: g[0, c] for c in range(g.size2()) if g.sparsity().has_nz(0, c)}


def kin_columns(robot: SpatialRobot, layout) -> list:
    """The kinematic regressor's columns: ("lin", r) for theta_kb,r, then the columns the
    kinds add (a squared distance: ("quad", r, s), r <= s, for the products theta_kb,r
    theta_kb,s that its velocity 2 (D theta)^T (Ddot theta) can contain)."""
    cols = [("lin", r) for r in range(len(layout))]
    ctx = TaskContext(robot, layout)
    for t in robot.tasks:
        for c in registry.kind(t.kind).extra_columns(t, ctx):
            if c not in cols:
                cols.append(c)
    return cols


def kinematic_rows(robot: SpatialRobot, layout, cols, R0, w, q, qd, exact=False):
    """Rows of the kinematic regressor over ``cols`` (xdot = rows . columns' values)."""
    index = {c: k for k, c in enumerate(cols)}
    ctx = TaskContext(robot, layout, R0, w, q, qd=qd, exact=exact)
    V = []
    for task in robot.tasks:
        V += registry.kind(task.kind).regressor_rows(task, ctx, cols, index)
    return V


def _kin_state(robot, chain, cs, q, qd):
    poses = rc.poses(chain, cs, q)
    vel = rc.velocities(chain, cs, q, qd)
    R0 = [P[0] for P in poses]
    w = [[0, 0, 0]] + [v[2] for v in vel]
    return R0, w


def kinematic_reduction(robot: SpatialRobot, layout, cols) -> Reduction:
    chain = _chain(robot, exact=True)

    def rows(rng):
        cs, q, qd, _ = rational_state(rng, robot.n, chain.kinds)
        R0, w = _kin_state(robot, chain, cs, q, qd)
        return kinematic_rows(robot, layout, cols, R0, w, q, qd, exact=True)

    return reduce_columns(rows, len(cols), KIN_SEED)


def _float_layout(layout):
    return [(a, b, c, d, None if g is None else [[rc.const(x, False) for x in row] for row in g], f)
            for (a, b, c, d, g, f) in layout]


# ------------------------------------------------------------------ coupling structure

def _exact_mass_matrix(chain, cs, q, columns):
    """dM/dtheta_d,i at one exact configuration: per base column i, an n x n matrix."""
    n = chain.n
    out = [[[0] * n for _ in range(n)] for _ in columns]
    zero = [0] * n
    for k in range(n):
        e = [1 if i == k else 0 for i in range(n)]
        Y = rc.regressor_columns(chain, rc.kinematics(chain, cs, q, zero, e, None), columns)
        for i, col in enumerate(Y):
            for r in range(n):
                out[i][r][k] = col[r]
    return out


def coupling_structure(robot, dyn_cols, theta_d, kin_layout, kin_cols, kin_red, theta_k) -> list[CouplingEntry]:
    """Columns (i, j) of Ybar_dr are dM_i G Yk e_j; two columns agree for every G iff
    kron(dM_i, Yk e_j) agree as functions.  Compared exactly at rational states (a column
    is zero iff its slice is zero there); equal columns are merged."""
    chain = _chain(robot, exact=True)
    rng = random.Random(COUPLING_SEED)
    samples = []
    for _ in range(COUPLING_SAMPLES):
        cs, q, qd, _ = rational_state(rng, robot.n, chain.kinds)
        dM = _exact_mass_matrix(chain, cs, q, dyn_cols)
        R0, w = _kin_state(robot, chain, cs, q, qd)
        V = kinematic_rows(robot, kin_layout, kin_cols, R0, w, q, qd, exact=True)
        Yk = [[row[p] for p in kin_red.pivots] for row in V]
        samples.append((dM, Yk))
    n = robot.n
    in_M = [i for i in range(len(theta_d))
            if any(dM[i][r][c] for dM, _ in samples for r in range(n) for c in range(n))]

    def key(i, j):
        return tuple(dM[i][r][c] * Yk[row][j] for dM, Yk in samples for r in range(n) for c in range(n)
                     for row in range(len(Yk)))

    # the products' residues mod a prime sort the pairs into candidate groups (equal keys
    # have equal residues); only candidates are compared exactly
    q = COUPLING_PRIME
    dMq = {i: [[[_residue(x, q) for x in row] for row in dM[i]] for dM, _ in samples] for i in in_M}
    Ykq = [[[_residue(x, q) for x in row] for row in Yk] for _, Yk in samples]
    modular = all(x is not None for dm in dMq.values() for m in dm for row in m for x in row) and \
        all(x is not None for m in Ykq for row in m for x in row)
    groups, order, exact = {}, [], {}
    for i in in_M:
        for j in range(len(theta_k)):
            cand = key(i, j) if not modular else tuple(
                dMq[i][s][r][c] * Ykq[s][row][j] % q for s in range(len(samples)) for r in range(n)
                for c in range(n) for row in range(len(Ykq[s])))
            for g in groups.setdefault(cand, []):
                if g[0] not in exact:
                    exact[g[0]] = key(*g[0])
                if (i, j) not in exact:
                    exact[(i, j)] = key(i, j)
                if exact[g[0]] == exact[(i, j)]:
                    g.append((i, j))
                    break
            else:
                groups[cand].append([(i, j)])
                order.append(groups[cand][-1])
    out = []
    for group in order:
        pairs = tuple(group)
        out.append(CouplingEntry(" + ".join(f"{theta_d[i].name}*{theta_k[j].name}" for i, j in pairs), pairs))
    return out


# ------------------------------------------------------------------ the model

def derive_spatial(robot: SpatialRobot) -> SpatialModel:
    n = robot.n
    red, cols = dynamic_reduction(robot)
    std_syms = _std_symbols(n)
    std_vals = [p for body in robot.bodies for p in body]
    theta_std = [Param(str(s), s, s, float(v)) for s, v in zip(std_syms, std_vals)]
    theta_d = []
    for k, row in enumerate(red.rows):
        val = sum((c * v for c, v in zip(row, std_vals) if c), Fraction(0))
        theta_d.append(Param(f"theta_d{k + 1}", sp.Symbol(f"theta_d{k + 1}", real=True),
                             _combination(row, std_syms), float(val)))

    layout = _kin_layout(robot)
    kcols = kin_columns(robot, layout)
    kin_red = kinematic_reduction(robot, layout, kcols)
    kb_syms = [sp.Symbol(e[0], real=True) for e in layout]
    kin_base = [Param(e[0], s, s, float(e[1])) for e, s in zip(layout, kb_syms)]

    def column_value(c):
        return layout[c[1]][1] if c[0] == "lin" else layout[c[1]][1] * layout[c[2]][1]

    def column_symbol(c):
        return kb_syms[c[1]] if c[0] == "lin" else kb_syms[c[1]] * kb_syms[c[2]]

    theta_k = []
    for k, row in enumerate(kin_red.rows):
        val = sum((x * column_value(c) for x, c in zip(row, kcols) if x), Fraction(0))
        theta_k.append(Param(f"theta_k{k + 1}", sp.Symbol(f"theta_k{k + 1}", real=True),
                             _combination(row, [column_symbol(c) for c in kcols]), float(val)))
    dyn_cols = [cols[p] for p in red.pivots]
    coupling = coupling_structure(robot, dyn_cols, theta_d, layout, kcols, kin_red, theta_k)
    tasks = [SpatialTaskModel(t.name, t.kind, t.dim) for t in robot.tasks]
    return SpatialModel(robot=robot, theta_d=theta_d, theta_k=theta_k, kin_base=kin_base,
                        theta_std=theta_std, dyn_reduction=red, kin_reduction=kin_red, std_columns=cols,
                        tasks=tasks, theta_k_monomials=[str(p.formula) for p in theta_k],
                        coupling=coupling, equivalent={}, kin_terms=layout, kin_columns=kcols)


class SpatialSX:
    """The spatial model's quantities as SX graphs (the interface of
    :class:`derive.sx.ModelSX`)."""

    def __init__(self, model: SpatialModel):
        self.model = model
        robot = model.robot
        n = self.n = model.n
        S = self.S = build_symbols(model)
        chain = self.chain = _chain(robot, exact=False)
        q, qd = S["q"], S["qd"]
        self.cs = [(ca.cos(q[i]), ca.sin(q[i])) for i in range(n)]
        qv = [q[i] for i in range(n)]
        grav = [rc.const(g, False) for g in robot.gravity_exact] if any(robot.gravity_exact) else None
        self.grav = grav
        dyn_cols = [model.std_columns[p] for p in model.dyn_reduction.pivots]
        th = S["theta_d"]
        params = [[0] * 10 for _ in range(n)]
        for k, (j, c) in enumerate(dyn_cols):
            params[j][c] = th[k]
        zero = [0] * n

        def vec(v):
            return ca.vertcat(*[ca.SX(x) if isinstance(x, (int, float)) else x for x in v])

        def kin(v, a, g):
            return rc.kinematics(chain, self.cs, qv, v, a, g)

        def regressor(v, a, g):
            cols = rc.regressor_columns(chain, kin(v, a, g), dyn_cols)
            return ca.horzcat(*[vec(c) for c in cols])

        acc = ca.SX.sym("a", n)
        lst = lambda x: [x[i] for i in range(x.numel())]  # noqa: E731
        tau_a = vec(rc.rnea(chain, kin(zero, lst(acc), None), params))
        self.M = ca.jacobian(tau_a, acc)
        self.g = vec(rc.rnea(chain, kin(zero, zero, grav), params)) if grav else ca.SX.zeros(n, 1)
        h = vec(rc.rnea(chain, kin(lst(qd), zero, None), params))
        self.nle = vec(rc.rnea(chain, kin(lst(qd), zero, grav), params))
        self.function_options = {"cse": True}
        self.C = 0.5 * ca.jacobian(h, qd)
        self.Yd = regressor(lst(qd), lst(S["qdd"]), grav)
        self.Ya = regressor(zero, lst(qd), None)
        Yg = regressor(zero, zero, grav) if grav else ca.SX.zeros(n, len(dyn_cols))
        Yv = regressor(lst(qd), zero, None)
        p = len(dyn_cols)
        dYv = ca.reshape(ca.jtimes(ca.vec(Yv), qd, S["qdr"]), n, p)
        self.Ydr = regressor(zero, lst(S["qddr"]), grav) + 0.5 * dYv
        vel = rc.velocities(chain, self.cs, qv, lst(qd))
        e = ca.vertcat(*[x if not isinstance(x, (int, float)) else ca.SX(x)
                         for x in rc.energy_columns(chain, vel, dyn_cols)])
        self.Yb = -ca.jacobian(e, q).T + Yg
        dMv = ca.jacobian(ca.vec(self.M), th)
        self.dM = [ca.reshape(dMv[:, i], n, n) for i in range(p)]
        # tasks

        layout = _float_layout(model.kin_terms)
        poses = rc.poses(chain, self.cs, qv)
        R0 = [P[0] for P in poses]
        w = [[0, 0, 0]] + [v[2] for v in vel]
        ctx = TaskContext(robot, layout, R0, w, q, S["theta_kb"], [qd[i] for i in range(n)])
        xs_rows = []
        known = []   # (first row, task, its rows) of the tasks whose J is known exactly
        for task in robot.tasks:
            kind = registry.kind(task.kind)
            rows = kind.value(task, ctx)
            if kind.KNOWN:
                known.append((len(xs_rows), task, rows))
            xs_rows += rows
        self.x = ca.vertcat(*xs_rows)
        V = kinematic_rows(robot, layout, model.kin_columns, R0, w, qv, [qd[i] for i in range(n)])
        Vm = ca.vertcat(*[ca.horzcat(*[_sx(x) for x in row]) for row in V])
        self.Yk = Vm[:, list(model.kin_reduction.pivots)]
        self.J = ca.jacobian(ca.mtimes(self.Yk, S["theta_k"]), qd)
        for r0, task, rows in known:
            for i, entries in enumerate(registry.kind(task.kind).jacobian(task, ctx, rows)):
                for c, v in entries.items():
                    self.J[r0 + i, c] = v
        self.S_ybar = {"q": ca.MX.sym("q", n), "qd": ca.MX.sym("qd", n), "G": ca.MX.sym("G", n, model.m)}

    def ybar(self, q, qd, G):
        """Ybar_dr(q, qd, G) as an MX graph: P_i = dM_i (G Y_k) per slice, then the
        coupling columns picked from the P_i."""
        model, n, S = self.model, self.n, self.S
        dM_f = ca.Function(f"{model.robot.name}_dM_slices", [S["q"]], [ca.densify(ca.horzcat(*self.dM))])
        Yk_f = ca.Function(f"{model.robot.name}_Yk_eval", [S["q"], S["qd"]], [ca.densify(self.Yk)])
        return coupling_columns(dM_f(q), ca.mtimes(G, Yk_f(q, qd)), [e.pairs[0] for e in model.coupling], n)

    theta_dk = ModelSX.theta_dk

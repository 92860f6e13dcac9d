"""Recursive rigid-body algorithms of a serial chain, written once over any scalar type.

The same code runs on exact rationals (``fractions.Fraction``: the base-parameter and
identifiability analysis, ``derive/baseparams.py``), on floats (tests) and on CasADi SX
(the generated model functions).  Intermediate quantities (body velocities, accelerations,
wrenches) are computed once per body and reused by the next, as in Newton-Euler, so the
graph grows linearly with the chain instead of expanding a Lagrangian.  Exact zeros and
ones of the geometry are kept as Python numbers and folded away, which is what makes the
SX graphs small (a Panda joint axis is a coordinate axis; most origin entries are 0).

Conventions (Featherstone's, Pinocchio's): body i's frame is the joint frame after the
motion; ``R_i`` maps body-i coordinates to body-(i-1) coordinates and ``p_i`` is the
joint origin in body i-1; vectors are in the body's own coordinates; accelerations are
classical (of the frame origin), gravity enters as the base acceleration ``-g``.  The 10
standard parameters of a body are ``(m, m c, I_O)`` with ``I_O`` the inertia about the
body frame's origin, ordered ``m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz``.
"""
from __future__ import annotations

from fractions import Fraction

_EXACT = (int, Fraction, float)


def _num(a) -> bool:
    return isinstance(a, _EXACT)


def mul(a, b):
    if _num(a):
        if a == 0:
            return 0
        if a == 1:
            return b
        if a == -1:
            return neg(b)
    if _num(b):
        if b == 0:
            return 0
        if b == 1:
            return a
        if b == -1:
            return neg(a)
    return a * b


def neg(a):
    if _num(a) and a == 0:
        return 0
    return -a


def add(*terms):
    out = 0
    for t in terms:
        if _num(t) and t == 0:
            continue
        out = t if (_num(out) and out == 0) else out + t
    return out


def sub(a, b):
    return add(a, neg(b))


def vadd(*vs):
    return [add(*[v[i] for v in vs]) for i in range(3)]


def vscale(s, v):
    return [mul(s, x) for x in v]


def cross(a, b):
    return [sub(mul(a[1], b[2]), mul(a[2], b[1])),
            sub(mul(a[2], b[0]), mul(a[0], b[2])),
            sub(mul(a[0], b[1]), mul(a[1], b[0]))]


def dot(a, b):
    return add(*[mul(a[i], b[i]) for i in range(3)])


def matvec(R, v):
    return [add(*[mul(R[i][k], v[k]) for k in range(3)]) for i in range(3)]


def matTvec(R, v):
    return [add(*[mul(R[k][i], v[k]) for k in range(3)]) for i in range(3)]


def matmul(A, B):
    return [[add(*[mul(A[i][k], B[k][j]) for k in range(3)]) for j in range(3)] for i in range(3)]


def const(x, exact: bool):
    """A geometric constant in the backend: exact rationals stay, else a float (0, 1, -1
    stay Python ints so that products with them fold away)."""
    if exact:
        return x
    if x == 0:
        return 0
    if x == 1:
        return 1
    if x == -1:
        return -1
    return float(x)


class Chain:
    """The chain's (or tree's) geometry as backend constants.

    ``joints``: sequence of objects with kind, rotation (3x3), translation, axis, in an
    order where every joint comes after the joint of the body it hangs from; ``exact``:
    keep Fractions (True) or use floats (SX and float backends); ``parents``: the body
    each joint hangs from (None: a serial chain).  A kinematic tree runs the same passes
    with each body's predecessor its parent body instead of the previous one."""

    def __init__(self, joints, exact: bool, parents=None):
        self.n = len(joints)
        # parents[i]: the body joint i hangs from (0 = the base, i = body i, the body behind
        # joint i - 1); a serial chain's is 0, 1, ..., n - 1
        self.parents = list(range(self.n)) if parents is None else list(parents)
        if any(not 0 <= p <= i for i, p in enumerate(self.parents)) or len(self.parents) != self.n:
            raise ValueError(f"parents must index earlier bodies, got {self.parents}")
        self.kinds = [j.kind for j in joints]
        self.rot0 = [[[const(x, exact) for x in row] for row in j.rotation] for j in joints]
        self.trans0 = [[const(x, exact) for x in j.translation] for j in joints]
        self.axis = [[const(x, exact) for x in j.axis] for j in joints]
        self.exact = exact

    def joint_transform(self, i, cq, sq, q):
        """(R_i, p_i) for joint i at (cos q, sin q) (revolute) or q (prismatic)."""
        R0, p0, k = self.rot0[i], self.trans0[i], self.axis[i]
        if self.kinds[i] == "revolute":
            # Rodrigues: Rot(k, q) = c 1 + s [k]x + (1 - c) k k^T
            one_c = sub(1, cq)
            K = [[0, neg(k[2]), k[1]], [k[2], 0, neg(k[0])], [neg(k[1]), k[0], 0]]
            Rq = [[add(cq if a == b else 0, mul(sq, K[a][b]), mul(one_c, mul(k[a], k[b])))
                   for b in range(3)] for a in range(3)]
            return matmul(R0, Rq), p0
        return R0, vadd(p0, vscale(q, matvec(R0, k)))


def kinematics(chain: Chain, cs, q, qd, qdd, gravity):
    """Forward pass: per body (R, p, omega, omega_dot, a) in body coordinates.

    ``cs``: per joint (cos, sin) (revolute; ignored for prismatic); ``gravity``: 3-vector
    in the base frame or None (no gravity)."""
    base = ([0, 0, 0], [0, 0, 0], [0, 0, 0] if gravity is None else [neg(x) for x in gravity])
    out = []
    for i in range(chain.n):
        par = chain.parents[i]
        w, wd, a = base if par == 0 else out[par - 1][2:]
        R, p = chain.joint_transform(i, cs[i][0], cs[i][1], q[i])
        k = chain.axis[i]
        a_i = matTvec(R, vadd(a, cross(wd, p), cross(w, cross(w, p))))
        w_i = matTvec(R, w)
        wd_i = matTvec(R, wd)
        kqd = vscale(qd[i], k)
        if chain.kinds[i] == "revolute":
            w_i = vadd(w_i, kqd)
            wd_i = vadd(wd_i, vscale(qdd[i], k), cross(w_i, kqd))
        else:
            a_i = vadd(a_i, vscale(qdd[i], k), vscale(2, cross(w_i, kqd)))
        out.append((R, p, w_i, wd_i, a_i))
    return out


def velocities(chain: Chain, cs, q, qd):
    """Forward pass: per body (R, p, omega, v) with v the velocity of the frame origin."""
    out = []
    for i in range(chain.n):
        par = chain.parents[i]
        w, v = ([0, 0, 0], [0, 0, 0]) if par == 0 else out[par - 1][2:]
        R, p = chain.joint_transform(i, cs[i][0], cs[i][1], q[i])
        k = chain.axis[i]
        v_i = matTvec(R, vadd(v, cross(w, p)))
        w_i = matTvec(R, w)
        if chain.kinds[i] == "revolute":
            w_i = vadd(w_i, vscale(qd[i], k))
        else:
            v_i = vadd(v_i, vscale(qd[i], k))
        out.append((R, p, w_i, v_i))
    return out


def _inertia_times(P, w):
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = P[4:10]
    return [add(mul(Ixx, w[0]), mul(Ixy, w[1]), mul(Ixz, w[2])),
            add(mul(Ixy, w[0]), mul(Iyy, w[1]), mul(Iyz, w[2])),
            add(mul(Ixz, w[0]), mul(Iyz, w[1]), mul(Izz, w[2]))]


def wrench(P, w, wd, a):
    """Body wrench (force, moment about the frame origin) needed for the motion, for the
    10 standard parameters P: f = m a + wd x h + w x (w x h), n = I wd + w x I w + h x a."""
    m, h = P[0], P[1:4]
    f = vadd(vscale(m, a), cross(wd, h), cross(w, cross(w, h)))
    n = vadd(_inertia_times(P, wd), cross(w, _inertia_times(P, w)), cross(h, a))
    return f, n


def energy(P, w, v, exact: bool):
    """Kinetic energy of a body: m v.v / 2 + v . (w x h) + w . I w / 2."""
    m, h = P[0], P[1:4]
    half = Fraction(1, 2) if exact else 0.5
    return add(mul(half, mul(m, dot(v, v))), dot(v, cross(w, h)), mul(half, dot(w, _inertia_times(P, w))))


def _joint_torque(chain, i, f, n):
    return dot(chain.axis[i], n if chain.kinds[i] == "revolute" else f)


def _to_parent(R, p, f, n):
    fp = matvec(R, f)
    return fp, vadd(matvec(R, n), cross(p, fp))


def rnea(chain: Chain, kin, params):
    """Joint torques for the body motions ``kin`` and per-body standard parameters."""
    n_b = chain.n
    tau = [0] * n_b
    # per body: the wrench its child bodies transmit to it, in its own coordinates
    acc = [([0, 0, 0], [0, 0, 0]) for _ in range(n_b + 1)]
    for i in reversed(range(n_b)):
        R, p, w, wd, a = kin[i]
        f, nn = wrench(params[i], w, wd, a)
        F, N = vadd(f, acc[i + 1][0]), vadd(nn, acc[i + 1][1])
        tau[i] = _joint_torque(chain, i, F, N)
        F, N = _to_parent(R, p, F, N)
        par = chain.parents[i]
        acc[par] = (vadd(acc[par][0], F), vadd(acc[par][1], N))
    return tau


UNIT = [tuple(1 if k == c else 0 for k in range(10)) for c in range(10)]


def regressor_columns(chain: Chain, kin, columns):
    """Columns (body j, parameter c) of the joint-torque regressor: torque per unit
    standard parameter.  Returns a list of n-lists, one per requested column."""
    out = []
    for j, c in columns:
        R, p, w, wd, a = kin[j]
        f, nn = wrench(UNIT[c], w, wd, a)
        col = [0] * chain.n
        i = j
        while True:
            col[i] = _joint_torque(chain, i, f, nn)
            if chain.parents[i] == 0:
                break
            f, nn = _to_parent(kin[i][0], kin[i][1], f, nn)
            i = chain.parents[i] - 1
        out.append(col)
    return out


def energy_columns(chain: Chain, vel, columns):
    """Kinetic energy per unit standard parameter, for the requested (body, parameter)."""
    return [energy(UNIT[c], vel[j][2], vel[j][3], chain.exact) for j, c in columns]


def poses(chain: Chain, cs, q):
    """Base-frame rotation and origin of every body: [(R0, p0)], body 0 (base) first."""
    out = [([[1, 0, 0], [0, 1, 0], [0, 0, 1]], [0, 0, 0])]
    for i in range(chain.n):
        R0, p0 = out[chain.parents[i]]
        R, p = chain.joint_transform(i, cs[i][0], cs[i][1], q[i])
        p0 = vadd(p0, matvec(R0, p))
        out.append((matmul(R0, R), p0))
    return out

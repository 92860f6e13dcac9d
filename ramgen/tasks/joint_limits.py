"""``joint_limits`` (spatial arms): keeps every joint inside its URDF ``<limit>`` range, one
row [1], desired value 0.

x = sum_j phi_j(q_j) over the chain's joints with a range [lo_j, hi_j]: with the band
w_j = band (hi_j - lo_j) at each end (``band``, default 0.1 of the range),

    phi_j(q) = (max(0, q - (hi_j - w_j)) / w_j)^3 + (max(0, (lo_j + w_j) - q) / w_j)^3,

zero inside the safe band [lo_j + w_j, hi_j - w_j], C^2 at its edges (the cube of a
positive part), 1 at a limit and growing beyond.  Tracking x_d = 0 pushes every joint in
its band back out of it; inside, the row and its Jacobian are exactly zero, so as a lower
level (2 and below) the Gaussian SRI's damping (sigma = 0: lambda = lambda_max) makes it
contribute nothing and its projector leaves the levels below alone.  Level 1 inverts its
J exactly (q_1 = J_1^+ x_1r, no damping), which an inactive task (J_1 = 0) makes 0/0: the
robot file is refused with joint_limits as the first task.
No kinematic parameter enters: the velocity is known exactly (Y_k = 0, J = dx/dq).
"""
from __future__ import annotations

import math

import numpy as np

from ramgen.tasks.base import SpatialTask, fail, named_rows, zero_rows

NAME = "joint_limits"
ROBOTS = ("spatial",)
FIELDS = ("band",)
KNOWN = True
TOOL_AXIS = False
PLOT = ("1", 1.0)
PLANE_PATH = False


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    if where == "tasks[0]":   # the first task is level 1 (ramgen.control.priority)
        fail(ctx, where, "kind", "joint_limits is inactive (J = 0) inside the safe bands, and level 1 "
             "inverts J exactly: put it below another task")
    band = tk.get("band", 0.1)
    if isinstance(band, bool) or not isinstance(band, (int, float)) or not 0 < band < 0.5:
        fail(ctx, where, "band", f"must be a fraction of each joint's range in (0, 0.5), got {band!r}")
    ranges = tuple((j.name, j.lower, j.upper) for j in ctx.joints if j.lower is not None and j.upper > j.lower)
    if not ranges:
        fail(ctx, where, "kind", "no moving joint of the chain has a <limit> range in the URDF")
    return SpatialTask(name, NAME, "", (0,), params=(float(band),) + ranges)


def rows(t):
    return named_rows(t, "1", "joint-limit potential")


def potential(q, lo, hi, band, fmax):
    """phi(q) of one joint (any scalar type with + - * / and ``fmax``)."""
    w = band * (hi - lo)
    u = fmax(0, q - (hi - w)) / w
    v = fmax(0, (lo + w) - q) / w
    return u * u * u + v * v * v


def frames(task):
    return []


def extra_columns(task, kin):
    return []


def regressor_rows(task, kin, cols, index):
    return zero_rows(task, cols)


def value(task, kin):
    band, ranges = task.params[0], task.params[1:]
    terms = [potential(kin.q[kin.joint_index(name)], lo, hi, band, kin.fmax) for name, lo, hi in ranges]
    return [sum(terms[1:], terms[0])]


def jacobian(task, kin, rows):
    return [kin.derivative(x) for x in rows]


def mujoco_spatial(task, joint_names):
    band, ranges = task.params[0], task.params[1:]
    return (), (band, tuple((list(joint_names).index(name), lo, hi) for name, lo, hi in ranges))


def mujoco_read(d, sites, spec):
    band, ranges = spec
    return np.array([math.fsum(potential(float(d.qpos[i]), lo, hi, band, max) for i, lo, hi in ranges)])

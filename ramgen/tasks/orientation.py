"""``orientation`` (spatial arms): the full orientation of a frame, 3 rows [1].

x = the vector part of the quaternion error ``q_ref^-1 * q(R_f(q))`` (scalar part >= 0):
with ``E = R_ref^T R_f(q)`` a rotation by the angle phi about the unit axis u (in the
reference frame), ``x = sin(phi/2) u``, computed as

    w = sqrt(1 + tr E) / 2,   x = (E_32 - E_23, E_13 - E_31, E_21 - E_12) / (4 w),

smooth and one-to-one for phi < pi (x = 0 at the reference; |x| = sin(phi/2), so a small
error of x is half the angle in rad).  The reference orientation is the robot file's
``reference`` = [w, x, y, z], a quaternion (normalized; default [1, 0, 0, 0], the base
frame's axes).  ``frame`` is any link of the chain or of a merged branch, or ``tool``
(the default with a tool): the tool is rigid on the tip link with the tip link's axes, so
its orientation is the tip link's (the task record names the tip link).  The arm's link
orientations are known (SPATIAL.md's uncertainty model): no kinematic parameter enters,
so the task is known exactly (Y_k = 0) and its J rows are dx/dq of the graph itself.  A
desired orientation R_d is x_d = vec(q_ref^-1 q(R_d)); x_d = 0 holds the reference."""
from __future__ import annotations

import math

import numpy as np

from ramgen.tasks.base import SpatialTask, default_frame, fail, frame_field, frame_rotation, named_rows, zero_rows

NAME = "orientation"
ROBOTS = ("spatial",)
FIELDS = ("frame", "reference")
KNOWN = True
AXES = True          # its rows are components of a 3-vector in the base frame (named x, y, z)
TOOL_AXIS = False
PLOT = ("deg", 360 / math.pi)   # 2 asin|x| ~ 2 |x| rad for a small error
PLANE_PATH = False


def reference_field(ctx, where, tk) -> tuple:
    """A task's ``reference`` quaternion [w, x, y, z] (default the identity), normalized."""
    ref = tk.get("reference", [1.0, 0.0, 0.0, 0.0])
    if (not isinstance(ref, list) or len(ref) != 4
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in ref)):
        fail(ctx, where, "reference", f"must be a quaternion [w, x, y, z] of four finite numbers, got {ref!r}")
    norm = math.sqrt(sum(float(v) ** 2 for v in ref))
    if norm < 1e-9:
        fail(ctx, where, "reference", "a zero quaternion is no orientation")
    return tuple(float(v) / norm for v in ref)


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    frame = frame_field(ctx, where, tk, "frame", default_frame(ctx))
    frame = ctx.tip if frame == "tool" else frame   # the tool has the tip link's axes
    return SpatialTask(name, NAME, frame, (0, 1, 2), params=reference_field(ctx, where, tk))


def rows(t):
    return named_rows(t, "1", f"orientation of {t['frame_to']}", "component")


def rotation(quat) -> list:
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = quat
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def error_vector(E, sqrt) -> list:
    """The vector part of the unit quaternion (scalar part >= 0) of a rotation E (3 x 3, any
    scalar type with + - * / and ``sqrt``)."""
    w4 = 2 * sqrt(1 + E[0][0] + E[1][1] + E[2][2])
    return [(E[2][1] - E[1][2]) / w4, (E[0][2] - E[2][0]) / w4, (E[1][0] - E[0][1]) / w4]


def frames(task):
    return []   # no position: no kinematic parameter on its path


def extra_columns(task, kin):
    return []


def regressor_rows(task, kin, cols, index):
    return zero_rows(task, cols)


def value(task, kin):
    ops = kin.ops
    R, _ = frame_rotation(kin, task.frame)
    ref = rotation(task.params)
    refT = [[ops.const(ref[j][i], False) for j in range(3)] for i in range(3)]
    return error_vector(ops.matmul(refT, R), kin.sqrt)


def jacobian(task, kin, rows):
    return [kin.derivative(x) for x in rows]


def mujoco_spatial(task, joint_names):
    # the MJCF site of a link has the link's axes (a tool task names the tip link)
    return (task.frame,), task.params


def mujoco_read(d, sites, params):
    E = np.array(rotation(params)).T @ d.site_xmat[sites[0]].reshape(3, 3)
    return np.array(error_vector(E, math.sqrt))

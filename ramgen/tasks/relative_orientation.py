"""``relative_orientation`` (spatial arms and trees): the orientation of a frame A (a link,
or ``tool``: the tool has its link's axes) relative to a frame B (``relative_to``, a link
on another body), 3 rows [1]: the vector part of the quaternion of

    E = R_ref^T R_B(q)^T R_A(q)       (scalar part >= 0),

computed as ``orientation`` does (``ramgen.tasks.orientation.error_vector``), with
``reference`` = [w, x, y, z] the relative orientation it holds at x = 0 (default: A's axes
along B's).  Both frames' orientations are known (the links'), so no kinematic parameter
enters: the task is known exactly (Y_k = 0), its J rows dx/dq of the graph itself."""
from __future__ import annotations

import math

import numpy as np

import ramgen.tasks.orientation as orientation
from ramgen.tasks.base import SpatialTask, default_frame, frame_field, frame_rotation, zero_rows
from ramgen.tasks.relative_position import relative_frame

NAME = "relative_orientation"
ROBOTS = ("spatial",)
FIELDS = ("frame", "relative_to", "reference")
KNOWN = True
AXES = True          # its rows are components of a 3-vector (x, y, z of the reference)
TOOL_AXIS = False
PLOT = ("deg", 360 / math.pi)   # 2 asin|x| ~ 2 |x| rad for a small error
PLANE_PATH = False


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    frame = frame_field(ctx, where, tk, "frame", default_frame(ctx))
    frame = ctx.tip if frame == "tool" else frame   # the tool has its link's axes
    b = relative_frame(ctx, where, tk, frame)
    return SpatialTask(name, NAME, frame, (0, 1, 2), frame_from=b, params=orientation.reference_field(ctx, where, tk))


def rows(t):
    return [(f"{t['name']}_{a}", "1", f"orientation of {t['frame_to']} relative to {t['frame_from']}, {a}")
            for a in "xyz"]


def frames(task):
    return []   # no position: no kinematic parameter on its path


def extra_columns(task, kin):
    return []


def regressor_rows(task, kin, cols, index):
    return zero_rows(task, cols)


def value(task, kin):
    ops = kin.ops
    RA, _ = frame_rotation(kin, task.frame)
    RB, _ = frame_rotation(kin, task.frame_from)
    ref = orientation.rotation(task.params)
    refT = [[ops.const(ref[j][i], False) for j in range(3)] for i in range(3)]
    RBT = [[RB[j][i] for j in range(3)] for i in range(3)]
    return orientation.error_vector(ops.matmul(refT, ops.matmul(RBT, RA)), kin.sqrt)


def jacobian(task, kin, rows):
    return [kin.derivative(x) for x in rows]


def mujoco_spatial(task, joint_names):
    # the MJCF site of a link has the link's axes
    return (task.frame, task.frame_from), task.params


def mujoco_read(d, sites, params):
    RA = d.site_xmat[sites[0]].reshape(3, 3)
    RB = d.site_xmat[sites[1]].reshape(3, 3)
    E = np.array(orientation.rotation(params)).T @ RB.T @ RA
    return np.array(orientation.error_vector(E, math.sqrt))

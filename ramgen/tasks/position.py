"""``position`` (spatial arms): ``p(q) = p_f(q) + R_f(q) t`` of a frame (any link of the
chain or of a merged branch) or of the tool tip (``frame = "tool"``, the default with a
tool), a selection of its x, y, z rows [m].  Linear in the kinematic parameters on the
frame's path (joint-origin translations, the frame's offset, the tool tip t)."""
from __future__ import annotations

from ramgen.tasks.base import (SpatialTask, default_frame, frame_field, mujoco_position, named_rows, rows_field,
                               selected_rows, selected_value)

NAME = "position"
ROBOTS = ("spatial",)
FIELDS = ("frame", "rows")
KNOWN = False
AXES = True          # its rows are components of a 3-vector in the base frame (named x, y, z)
TOOL_AXIS = False
PLOT = ("mm", 1e3)
PLANE_PATH = False


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    frame = frame_field(ctx, where, tk, "frame", default_frame(ctx))
    return SpatialTask(name, NAME, frame, rows_field(ctx, where, tk, ["x", "y", "z"]))


def rows(t):
    return named_rows(t, "m", f"position of {t['frame_to']}")


def frames(task):
    return [task.frame]


def columns(task, kin):
    """(value, velocity) columns over theta_kb: 3-vectors each."""
    return kin.linear(lambda e: kin.frame_uses(task.frame, e))


def extra_columns(task, kin):
    return []


def regressor_rows(task, kin, cols, index):
    return selected_rows(task, columns(task, kin)[1], cols, index)


def value(task, kin):
    return selected_value(task, kin, columns(task, kin)[0])


def mujoco_spatial(task, joint_names):
    return (task.frame,), task.rows


mujoco_read = mujoco_position

"""``axis`` (spatial arms): ``d(q) = R_f(q) a``, the tool axis a in the base frame, two of
its rows (a pointing task; default x, y) [1].  Linear in a (theta_kb ``ax, ay, az``)."""
from __future__ import annotations

import math

import ramgen.tasks.position as position
from ramgen.tasks.base import (SpatialTask, default_frame, fail, frame_field, named_rows, rows_field, selected_rows,
                               selected_value)

NAME = "axis"
ROBOTS = ("spatial",)
FIELDS = ("frame", "rows")
KNOWN = False
AXES = True          # its rows are components of a 3-vector in the base frame (named x, y, z)
TOOL_AXIS = True    # theta_kb holds the tool axis a
PLOT = ("deg", 180 / math.pi)   # components of a unit axis: their small-angle reading
PLANE_PATH = False
MUJOCO_AXIS_ROW = 2   # the MJCF tool site's z axis is the tool axis (ramgen.sim.mjcf)


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    frame = frame_field(ctx, where, tk, "frame", default_frame(ctx))
    if frame != "tool":
        fail(ctx, where, "frame", "the axis task points the tool's axis: frame = 'tool'")
    rows = rows_field(ctx, where, tk, ["x", "y"])
    if len(rows) != 2:
        fail(ctx, where, "rows", "a pointing task takes two rows of the axis")
    return SpatialTask(name, NAME, frame, rows)


def rows(t):
    return named_rows(t, "1", f"axis of {t['frame_to']}", "component")


def frames(task):
    return [task.frame]


def columns(task, kin):
    return kin.linear(lambda e: e[2] == "tool_axis")


extra_columns = position.extra_columns


def regressor_rows(task, kin, cols, index):
    return selected_rows(task, columns(task, kin)[1], cols, index)


def value(task, kin):
    return selected_value(task, kin, columns(task, kin)[0])


mujoco_spatial = position.mujoco_spatial


def mujoco_read(d, sites, rows):
    return d.site_xmat[sites[0]].reshape(3, 3)[:, MUJOCO_AXIS_ROW][list(rows)]

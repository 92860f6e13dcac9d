"""``axis`` (spatial arms): ``d(q) = R_f(q) a``, the tool axis a in the base frame, two of
its rows (a pointing task; default x, y) [1].  Linear in a (theta_kb ``ax, ay, az``).
With ``relative_to`` (a link on another body, e.g. the work piece held by the other hand)
the axis in that link's axes, ``R_B(q)^T R_f(q) a``, velocity ``R_B^T d' - w_B x d_B``
(``ramgen.tasks.relative_position.in_frame``): the torch at a fixed angle to the piece."""
from __future__ import annotations

import math

import ramgen.tasks.position as position
import ramgen.tasks.relative_position as relative_position
from ramgen.tasks.base import (SpatialTask, default_frame, fail, frame_field, named_rows, rows_field, selected_rows,
                               selected_value)

NAME = "axis"
ROBOTS = ("spatial",)
FIELDS = ("frame", "rows", "relative_to")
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
    rel = relative_position.relative_frame(ctx, where, tk, frame) if "relative_to" in tk else ""
    return SpatialTask(name, NAME, frame, rows, frame_from=rel)


def rows(t):
    if t.get("frame_from"):
        return [(f"{t['name']}_{a}", "1", f"axis of {t['frame_to']} in {t['frame_from']}, {a} "
                 f"({t['frame_from']} axes)") for a in (t.get("axes") or "xy")]
    return named_rows(t, "1", f"axis of {t['frame_to']}", "component")


def frames(task):
    return [task.frame]


def columns(task, kin):
    xs, vs = kin.linear(lambda e: e[2] == "tool_axis")
    return relative_position.in_frame(kin, task.frame_from, xs, vs) if task.frame_from else (xs, vs)


extra_columns = position.extra_columns


def regressor_rows(task, kin, cols, index):
    return selected_rows(task, columns(task, kin)[1], cols, index)


def value(task, kin):
    return selected_value(task, kin, columns(task, kin)[0])



def mujoco_spatial(task, joint_names):
    return ((task.frame, task.frame_from) if task.frame_from else (task.frame,)), task.rows


def mujoco_read(d, sites, rows):
    a = d.site_xmat[sites[0]].reshape(3, 3)[:, MUJOCO_AXIS_ROW]
    if len(sites) > 1:   # in the axes of the relative frame's site
        a = d.site_xmat[sites[1]].reshape(3, 3).T @ a
    return a[list(rows)]

"""``relative_position`` (spatial arms and trees): the position of a frame A (any link, or
the tool tip with ``frame = "tool"``, the default with a tool) in the coordinates of a
frame B (``relative_to``, a link on another body: e.g. the work piece held by the other
hand), a selection of its x, y, z rows [m]:

    p_rel(q) = R_B(q)^T (p_A(q) - p_B(q)).

Linear in the kinematic parameters on the two paths (B's orientation is known, as every
link's): the joint-origin translations that only one of the two paths passes through,
both frames' offsets, the tool tip.  An entry on both paths (a shared waist's origins)
enters A and B alike and cancels.  Its velocity, in B's coordinates,

    d/dt p_rel = R_B^T (v_A - v_B) - w_B x p_rel      (w_B: B's angular velocity, B's axes)

is linear in the same parameters: its Y_k rows are that expression per entry."""
from __future__ import annotations


from ramgen.tasks.base import (SpatialTask, default_frame, fail, frame_field, frame_rotation, rows_field,
                               selected_rows, selected_value)

NAME = "relative_position"
ROBOTS = ("spatial",)
FIELDS = ("frame", "relative_to", "rows")
KNOWN = False
AXES = True          # its rows are components of a 3-vector (x, y, z of frame B)
TOOL_AXIS = False
PLOT = ("mm", 1e3)
PLANE_PATH = False


def relative_frame(ctx, where, tk, frame) -> str:
    """The frame B of a relative task: a link frame on another body than A."""
    b = frame_field(ctx, where, tk, "relative_to", None)
    if b == "tool":
        fail(ctx, where, "relative_to", "must name a link frame (the tool has no axes of its own)")
    if ctx.body(b) == ctx.body(frame):
        fail(ctx, where, "relative_to", f"{frame} and {b} are on one rigid body: the relative pose is constant, "
             "not a task")
    return b


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    frame = frame_field(ctx, where, tk, "frame", default_frame(ctx))
    return SpatialTask(name, NAME, frame, rows_field(ctx, where, tk, ["x", "y", "z"]),
                       frame_from=relative_frame(ctx, where, tk, frame))


def rows(t):
    axes = t.get("axes") or "xyz"
    return [(f"{t['name']}_{a}" if int(t["dim"]) > 1 else t["name"], "m",
             f"position of {t['frame_to']} in {t['frame_from']}, {a} ({t['frame_from']} axes)") for a in axes]


def frames(task):
    return [task.frame, task.frame_from]


def in_frame(kin, name, xs, vs):
    """Columns of a base-frame vector and of its velocity (one 3-vector per theta_kb entry)
    in the axes of link frame ``name``: R_B^T x and R_B^T v - w_B x (R_B^T x)."""
    ops = kin.ops
    RB, wB = frame_rotation(kin, name)
    out_x, out_v = [], []
    for x, v in zip(xs, vs):
        xb = ops.matTvec(RB, x)
        out_x.append(xb)
        out_v.append(ops.vadd(ops.matTvec(RB, v), ops.vscale(-1, ops.cross(wB, xb))))
    return out_x, out_v


def columns(task, kin):
    """(value, velocity) columns over theta_kb, in B's axes."""
    ops = kin.ops
    xa, va = kin.linear(lambda e: kin.frame_uses(task.frame, e))
    xb, vb = kin.linear(lambda e: kin.frame_uses(task.frame_from, e))
    return in_frame(kin, task.frame_from, [ops.vadd(a, ops.vscale(-1, b)) for a, b in zip(xa, xb)],
                    [ops.vadd(a, ops.vscale(-1, b)) for a, b in zip(va, vb)])


def extra_columns(task, kin):
    return []


def regressor_rows(task, kin, cols, index):
    return selected_rows(task, columns(task, kin)[1], cols, index)


def value(task, kin):
    return selected_value(task, kin, columns(task, kin)[0])


def mujoco_spatial(task, joint_names):
    return (task.frame, task.frame_from), task.rows


def mujoco_read(d, sites, rows):
    R = d.site_xmat[sites[1]].reshape(3, 3)
    return (R.T @ (d.site_xpos[sites[0]] - d.site_xpos[sites[1]]))[list(rows)]

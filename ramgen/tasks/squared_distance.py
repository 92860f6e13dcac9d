"""``squared_distance`` between two frames (``from``, ``to``; the paper's x2, e.g. an
elbow-clearance task), one row [m^2].  Planar: between chain points (joint<j>, tip), the
squared norm of the rotating vectors between them; spatial: between any two frames on
different bodies, ``|p_to - p_from|^2``, whose velocity ``2 (D theta)^T (Ddot theta)`` is
linear in the pairwise products of the kinematic parameters on the two paths."""
from __future__ import annotations

import numpy as np

from ramgen.tasks.base import SpatialTask, Task, fail, frame_field

NAME = "squared_distance"
ROBOTS = ("planar", "spatial")
FIELDS = ("from", "to")
PLANAR_DIM = 1
KNOWN = False
TOOL_AXIS = False
PLOT = ("m²", 1.0)
PLANE_PATH = False


def parse_planar(ctx, where, name, tk) -> Task:
    frames = ctx.frames
    a, b = tk.get("from"), tk.get("to")
    for key, v in (("from", a), ("to", b)):
        if v not in frames:
            fail(ctx, where, key, f"unknown frame {v!r} (known: {', '.join(frames)})")
    if frames.index(a) >= frames.index(b):
        fail(ctx, where, "to", "must lie further along the chain than 'from'")
    if frames.index(b) - frames.index(a) < 2:
        fail(ctx, where, "to", f"{a} -> {b} spans one rigid body: the distance is constant, not a task")
    return Task(name, NAME, a, b)


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    ends = [frame_field(ctx, where, tk, key, None) for key in ("from", "to")]
    if ctx.body(ends[0]) == ctx.body(ends[1]):
        fail(ctx, where, "to", f"{ends[0]} and {ends[1]} are on one rigid body: the distance is constant, not a task")
    return SpatialTask(name, NAME, ends[1], (0,), ends[0])


def rows(t):
    return [(t["name"], "m^2", f"squared distance {t['frame_from']} -> {t['frame_to']}")]


def planar_value(task, geo):
    a = geo.frame_terms(task.frame_from)
    b = geo.frame_terms(task.frame_to)
    # b - a: the shared leading terms cancel (a's terms are a prefix of b's)
    assert b[:len(a)] == a
    return geo.matrix([geo.squared_norm(b[len(a):])])


def frames(task):
    return [task.frame_from, task.frame]


def columns(task, kin):
    """Columns of the difference to - from, whose squared norm the task is."""
    ops = kin.ops
    xb, vb = kin.linear(lambda e: kin.frame_uses(task.frame, e))
    xa, va = kin.linear(lambda e: kin.frame_uses(task.frame_from, e))
    return ([ops.vadd(b, ops.vscale(-1, a)) for a, b in zip(xa, xb)],
            [ops.vadd(b, ops.vscale(-1, a)) for a, b in zip(va, vb)])


def extra_columns(task, kin):
    """("quad", r, s), r <= s: the products theta_kb,r theta_kb,s its velocity can contain."""
    used = [r for r, e in enumerate(kin.layout)
            if kin.frame_uses(task.frame, e) != kin.frame_uses(task.frame_from, e)]
    return [("quad", r, s_) for a, r in enumerate(used) for s_ in used[a:]]


def regressor_rows(task, kin, cols, index):
    ops = kin.ops
    xs, vs = columns(task, kin)
    row = [0] * len(cols)   # 2 sum_{r,s} theta_r theta_s D_r . Ddot_s
    for r in range(len(kin.layout)):
        for s_ in range(len(kin.layout)):
            key = ("quad", min(r, s_), max(r, s_))
            if key in index:
                row[index[key]] = ops.add(row[index[key]], ops.mul(2, ops.dot(xs[r], vs[s_])))
    return [row]


def value(task, kin):
    return [kin.sumsqr(kin.combine(columns(task, kin)[0]))]


def mujoco_planar(t):
    return (t["frame_from"], t["frame_to"]), (0,)


def mujoco_spatial(task, joint_names):
    return (task.frame_from, task.frame), (0,)


def mujoco_read(d, sites, rows):
    diff = d.site_xpos[sites[1]] - d.site_xpos[sites[0]]
    return np.array([diff @ diff])[list(rows)]

"""``joint``: one joint's value (``joint = "joint5"`` / a URDF joint name: a posture task),
one row [rad; m for a prismatic joint, the manifest's ``unit``].  Known exactly: x = q_j,
J the unit row, Y_k = 0."""
from __future__ import annotations

from ramgen.tasks.base import SpatialTask, Task, fail, named_rows, zero_rows

NAME = "joint"
ROBOTS = ("planar", "spatial")
FIELDS = ("joint",)
PLANAR_DIM = 1
KNOWN = True
TOOL_AXIS = False
PLOT = ("rad", 1.0)
PLANE_PATH = False


def parse_planar(ctx, where, name, tk) -> Task:
    joints = ctx.frames[:ctx.n]
    j = tk.get("joint")
    if j not in joints:
        fail(ctx, where, "joint", f"unknown joint {j!r} (known: {', '.join(joints)})")
    return Task(name, NAME, j, j)


def parse_spatial(ctx, where, name, tk) -> SpatialTask:
    names = [j.name for j in ctx.joints]
    jn = tk.get("joint")
    if jn not in names:
        fail(ctx, where, "joint", f"unknown joint {jn!r} (known: {', '.join(names)})")
    return SpatialTask(name, NAME, jn, (0,), jn)


def manifest_entry(task, robot) -> dict:
    """The manifest's extra field: ``unit`` "m" for a prismatic joint (else nothing: rad)."""
    joint = next((j for j in getattr(robot, "joints", ()) if getattr(j, "name", None) == task.frame), None)
    return {"unit": "m"} if getattr(joint, "kind", "") == "prismatic" else {}


def rows(t):
    if t.get("unit") == "m":
        return named_rows(t, "m", f"position of {t['frame_from']} (prismatic)")
    return named_rows(t, "rad", f"angle of {t['frame_from']}")


def planar_value(task, geo):   # q_j = phi_j - phi_{j-1}
    phi = geo.phi
    j = int(task.frame_from[len("joint"):]) - 1
    return geo.matrix([phi[j] - (phi[j - 1] if j else 0)])


def frames(task):
    return []


def extra_columns(task, kin):
    return []


def regressor_rows(task, kin, cols, index):
    return zero_rows(task, cols)


def value(task, kin):
    return [kin.q[kin.joint_index(task.frame)]]


def jacobian(task, kin, rows):
    """Its J rows (``rows``: its value's rows), each as {column: entry}: the unit row."""
    return [{kin.joint_index(task.frame): 1}]


def mujoco_planar(t):   # x = q_j, read from qpos
    return (), (int(t["frame_from"][len("joint"):]) - 1,)


def mujoco_spatial(task, joint_names):
    return (), (list(joint_names).index(task.frame),)


def mujoco_read(d, sites, rows):
    return d.qpos[list(rows)]

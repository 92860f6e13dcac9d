"""``tip_position`` (planar chains): the tool tip's (or the last link's end's) x and y
[m], 2 rows; its velocity is linear in the monomials of the link lengths (theta_k)."""
from __future__ import annotations

from ramgen.tasks.base import Task, mujoco_position

NAME = "tip_position"
ROBOTS = ("planar",)
FIELDS = ()
PLANAR_DIM = 2
KNOWN = False
PLOT = ("m", 1.0)
PLANE_PATH = True   # the figure also draws the tip's path in the plane


def parse_planar(ctx, where, name, tk) -> Task:
    return Task(name, NAME)


def rows(t):
    return [(f"{t['name']}_{a}", "m", f"tip {a}") for a in "xy"]


def planar_value(task, geo):
    return geo.point(geo.frame_terms("tip"))


def mujoco_planar(t):
    return ("tip",), (0, 1)


mujoco_read = mujoco_position

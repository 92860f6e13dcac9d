"""The registry of task kinds: one module per kind, listed once in ``KINDS``.

A kind module (``ramgen/tasks/<kind>.py``) owns everything about its kind; every other
layer reads it from here instead of naming kinds:

* ``NAME``, ``ROBOTS`` (``"planar"`` and / or ``"spatial"``: the robot files it is read
  from), ``FIELDS`` (its keys of a ``[[tasks]]`` table besides ``name`` and ``kind``);
* robot file: ``parse_planar(ctx, where, name, table)`` / ``parse_spatial(...)`` check
  its fields (one error naming the field) and return the task record
  (:mod:`ramgen.tasks.base`); ``PLANAR_DIM`` (planar rows; a spatial task has ``dim``);
* rows and units: ``rows(t)`` -> (row name, SI unit, what) of every row of a manifest
  task entry; ``PLOT`` (plotted unit, scale from SI); ``PLANE_PATH`` (the figure adds
  the path in the plane);
* ``KNOWN``: its velocity is known exactly (no kinematic parameter enters: Y_k rows are
  zero, the law predicts nothing for them, J comes from ``jacobian``);
* derivation: ``planar_value(task, geo)`` (the planar generator's SymPy chain points,
  ``derive/kinematics.py``); spatial ``frames(task)`` (frames whose position it reads:
  the kinematic parameters on its path), ``TOOL_AXIS``, ``columns`` / ``extra_columns`` /
  ``regressor_rows`` (its value and velocity over theta_kb, the kinematic regressor) and
  ``value`` (its rows as graphs), all over the scalar operations the derivation passes
  in (``derive/spatial.py``'s task context: Fraction or CasADi SX), so no kind imports
  SymPy or the generator;
* MuJoCo: ``mujoco_planar(t)`` / ``mujoco_spatial(task, joint_names)`` -> (sites, rows):
  the sites of the MJCF model it reads (``ramgen.sim.mjcf`` puts a site at every frame)
  and its rows (or whatever else its reader takes), and ``mujoco_read(data, site ids,
  rows)`` -> its rows from MuJoCo's data.

Adding a kind is its module and one line in the import list below, which is the
registry (``KINDS`` follows its order, the order in which the robot-file errors list the
kinds; a static import, so the generator's provenance hash covers every kind).
"""
from __future__ import annotations

from types import ModuleType

from ramgen.tasks import (  # noqa: F401  KINDS: the kinds, in the order the robot-file errors list them
    tip_position,
    position,
    axis,
    squared_distance,
    joint,
    orientation,
    joint_limits,
    relative_position,
    relative_orientation,
)

_MODULES = {m.NAME: m for m in list(globals().values()) if isinstance(m, ModuleType) and hasattr(m, "ROBOTS")}
KINDS = tuple(_MODULES)


def kind(name: str):
    """The module of a task kind."""
    return _MODULES[name]


def kinds(robots: str) -> tuple:
    """The kind modules a robot file of type ``robots`` ("planar" or "spatial") may name."""
    return tuple(m for m in _MODULES.values() if robots in m.ROBOTS)


def fields(robots: str) -> tuple[str, ...]:
    """Every key a task table of that robot type may hold: name, kind, level, then each kind's."""
    out = ["name", "kind", "level"]
    for m in kinds(robots):
        out += [f for f in m.FIELDS if f not in out]
    return tuple(out)


def task_rows(t: dict) -> list[tuple[str, str, str]]:
    """(row name, SI unit, what) of every row of a manifest task entry."""
    return kind(t["kind"]).rows(t)


def known(t: dict) -> bool:
    """Whether a manifest task's velocity is known exactly."""
    return kind(t["kind"]).KNOWN

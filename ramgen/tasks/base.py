"""What the task kinds share: the task records of the robot descriptions, the contexts a
robot-file reader passes to a kind's parser, and the field checks and row naming several
kinds use."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ramgen.errors import DescriptionError

AXIS_ROWS = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class Task:
    """A task of a planar chain."""

    name: str
    kind: str
    frame_from: str = ""
    frame_to: str = ""
    level: int = 0            # its priority level (1 = primary; the robot file's ``level``, else its own)


@dataclass(frozen=True)
class SpatialTask:
    """A task of a spatial arm."""

    name: str
    kind: str
    frame: str                # a frame name, or "tool" (squared_distance: the "to" frame; joint: the joint)
    rows: tuple[int, ...]     # rows of the kind's vector (squared_distance: (0,), one row)
    frame_from: str = ""      # squared_distance: the "from" frame
    params: tuple = ()        # kind-specific constants (e.g. a reference orientation)
    level: int = 0            # its priority level (1 = primary; the robot file's ``level``, else its own)

    @property
    def dim(self) -> int:
        return len(self.rows)

    @property
    def frame_to(self) -> str:  # the planar task record's field, for the manifest
        return self.frame


@dataclass(frozen=True)
class PlanarContext:
    """What a planar kind's parser may refer to."""

    src: str
    n: int
    frames: tuple[str, ...]   # joint1 .. jointN, tip


@dataclass(frozen=True)
class SpatialContext:
    """What a spatial kind's parser may refer to."""

    src: str
    frames: tuple[str, ...]   # every frame of the chain and its branches, "tool" with a tool
    joints: tuple             # the moving joints (ramgen.describe.urdf.Joint)
    tool: object              # the SpatialTool or None
    tip: str                  # the tip link
    body: Callable            # frame name ("tool" included) -> moving body index


def frame_rotation(kin, name: str):
    """(rotation of a link frame in the base frame, its angular velocity in its own axes),
    over the derivation's scalar operations (``kin``: its task context)."""
    ops = kin.ops
    fr = kin.robot.frame(name)
    Rf = [[ops.const(x, kin.exact) for x in row] for row in fr.rotation]
    return ops.matmul(kin.R0[fr.body], Rf), ops.matTvec(Rf, kin.w[fr.body])


def fail(ctx, where: str, key: str, msg: str):
    raise DescriptionError(ctx.src, f"{where}.{key}", msg)


def frame_field(ctx, where: str, tk: dict, key: str, default):
    """A frame named by ``tk[key]`` (``default`` when absent), checked against the context."""
    f = tk.get(key, default)
    if f not in ctx.frames:
        fail(ctx, where, key, f"unknown frame {f!r} (known: {', '.join(ctx.frames)})")
    return f


def rows_field(ctx, where: str, tk: dict, default: list) -> tuple[int, ...]:
    """A row selection among x, y, z (sorted row indices)."""
    rows = tk.get("rows", default)
    if (not isinstance(rows, list) or not rows or len(set(map(str, rows))) != len(rows)
            or any(r not in AXIS_ROWS for r in rows)):
        fail(ctx, where, "rows", f"must be distinct names among x, y, z, got {rows!r}")
    return tuple(sorted(AXIS_ROWS[r] for r in rows))


def default_frame(ctx):
    """A spatial task's default frame: the tool, else the tip link."""
    return "tool" if ctx.tool else ctx.tip


def named_rows(t: dict, unit: str, what: str, part: str = "row") -> list[tuple[str, str, str]]:
    """Rows named by the task (one row) or name_i, each with its unit and what it is; the
    rows of a 3-vector in the base frame (the manifest's ``axes``: position, axis,
    orientation) by their axis: name_x, name_y, name_z, "position of tool, z (base frame)"."""
    name, dim, axes = t["name"], int(t["dim"]), t.get("axes")
    if axes:
        return [(name if dim == 1 else f"{name}_{a}", unit, f"{what}, {a} (base frame)") for a in axes]
    return [(name if dim == 1 else f"{name}_{i}", unit, what if dim == 1 else f"{what}, {part} {i}")
            for i in range(dim)]


def mujoco_position(d, sites, rows):
    """A site's position rows (MuJoCo data)."""
    return d.site_xpos[sites[0]][list(rows)]


def selected_rows(task, vs, cols, index):
    """Kinematic-regressor rows of a linear task's selected rows: row r of every column's
    velocity (``vs``, one 3-vector per theta_kb entry) in that entry's ("lin", e) column."""
    out = []
    for r in task.rows:
        row = [0] * len(cols)
        for e, v in enumerate(vs):
            row[index[("lin", e)]] = v[r]
        out.append(row)
    return out


def selected_value(task, kin, xs):
    """A linear task's selected rows of sum_e theta_kb,e xs_e."""
    p = kin.combine(xs)
    return [p[r] for r in task.rows]


def zero_rows(task, cols):
    """A known task's kinematic-regressor rows (no kinematic parameter: zero)."""
    return [[0] * len(cols) for _ in task.rows]

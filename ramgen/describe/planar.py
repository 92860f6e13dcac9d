"""Robot description: a planar serial chain of revolute joints with an optional rigid tool.

The description is data (a TOML file, see ``robots/``); this module loads it, validates
every field before anything is derived (one error naming the file and the field), and
returns a frozen :class:`Robot`.  Nothing here assumes a particular number of links.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ramgen.errors import DescriptionError  # noqa: F401  (one class for generator and runtime)
from ramgen.describe.common import _number, _table, _unknown_keys, name_and_description, parse_task, task_header, with_levels  # noqa: F401
from ramgen import tasks as registry
from ramgen.tasks.base import PlanarContext, Task  # noqa: F401  (the task record, ramgen.tasks)

TASK_KINDS = tuple(k.NAME for k in registry.kinds("planar"))
PARAMETER_SETS = ("minimal", "appendix2")


@dataclass(frozen=True)
class Link:
    mass: float
    inertia: float  # about the link's own centre of mass [kg m^2]
    length: float   # joint i -> joint i+1 [m]
    com: float      # joint i -> centre of mass, along the link axis [m]


@dataclass(frozen=True)
class Tool:
    mass: float
    inertia: float
    length: float      # tool base (end of the last link) -> tool tip [m]
    com: float         # tool base -> tool centre of mass, along the tool axis [m]
    deflection: float  # angle of the tool axis from the last link's axis [rad]


@dataclass(frozen=True)
class Robot:
    name: str
    description: str
    gravity: tuple[float, float]
    links: tuple[Link, ...]
    tool: Tool | None
    tasks: tuple[Task, ...]
    parameters: str = "minimal"   # theta_d: "minimal" (base parameters) or "appendix2"
    source_hash: str = field(default="", compare=False)
    notes: tuple = field(default=(), compare=False)   # warnings of the reading (none for planar files)

    @property
    def n(self) -> int:
        return len(self.links)

    def frames(self) -> tuple[str, ...]:
        """Points along the chain that tasks may refer to (joint1 is the base)."""
        return tuple(f"joint{i + 1}" for i in range(self.n)) + ("tip",)


def robot_from_dict(data: dict, src: str = "<robot>", source_hash: str = "") -> Robot:
    """Validate a parsed robot description and build a :class:`Robot`."""
    _unknown_keys(src, "<top>", data, ("robot", "links", "tool", "tasks"))
    if "robot" not in data:
        raise DescriptionError(src, "robot", "missing")
    head = _table(src, "robot", data["robot"])
    _unknown_keys(src, "robot", head, ("name", "description", "gravity", "parameters"))
    parameters = head.get("parameters", "minimal")
    if parameters not in PARAMETER_SETS:
        raise DescriptionError(src, "robot.parameters", f"must be one of {', '.join(PARAMETER_SETS)}, "
                               f"got {parameters!r}")
    name, desc = name_and_description(src, head)
    grav = head.get("gravity", [0.0, 0.0])
    if (not isinstance(grav, list) or len(grav) != 2
            or any(isinstance(g, bool) or not isinstance(g, (int, float)) or not math.isfinite(g)
                   for g in grav)):
        raise DescriptionError(src, "robot.gravity", f"must be two finite numbers [gx, gy], got {grav!r}")

    raw_links = data.get("links")
    if raw_links is None:
        raise DescriptionError(src, "links", "missing")
    if not isinstance(raw_links, list) or not raw_links:
        raise DescriptionError(src, "links", "must be a non-empty array of tables")
    links = []
    for i, lk in enumerate(raw_links):
        where = f"links[{i}]"
        lk = _table(src, where, lk)
        _unknown_keys(src, where, lk, ("mass", "inertia", "length", "com"))
        link = Link(mass=_number(src, where, lk, "mass", positive=True),
                    inertia=_number(src, where, lk, "inertia", positive=True),
                    length=_number(src, where, lk, "length", positive=True),
                    com=_number(src, where, lk, "com", positive=True, allow_zero=True))
        if link.com > link.length:
            raise DescriptionError(src, f"{where}.com", f"must not exceed the link length {link.length}")
        links.append(link)

    tool = None
    if "tool" in data:
        tt = _table(src, "tool", data["tool"])
        _unknown_keys(src, "tool", tt, ("mass", "inertia", "length", "com", "deflection",
                                        "deflection_deg"))
        if ("deflection" in tt) == ("deflection_deg" in tt):
            raise DescriptionError(src, "tool.deflection", "give exactly one of deflection (rad) "
                                   "or deflection_deg")
        if "deflection" in tt:
            defl = _number(src, "tool", tt, "deflection", positive=False)
        else:
            defl = math.radians(_number(src, "tool", tt, "deflection_deg", positive=False))
        if abs(defl) >= math.pi:
            raise DescriptionError(src, "tool.deflection", "must lie in (-180, 180) degrees")
        tool = Tool(mass=_number(src, "tool", tt, "mass", positive=True),
                    inertia=_number(src, "tool", tt, "inertia", positive=True),
                    length=_number(src, "tool", tt, "length", positive=True),
                    com=_number(src, "tool", tt, "com", positive=True, allow_zero=True),
                    deflection=defl)
        if tool.com > tool.length:
            raise DescriptionError(src, "tool.com", f"must not exceed the tool length {tool.length}")

    n = len(links)
    frames = tuple(f"joint{i + 1}" for i in range(n)) + ("tip",)
    raw_tasks = data.get("tasks")
    if raw_tasks is None:
        raise DescriptionError(src, "tasks", "missing")
    if not isinstance(raw_tasks, list) or not raw_tasks:
        raise DescriptionError(src, "tasks", "must be a non-empty array of tables")
    tasks = []
    ctx = PlanarContext(src, n, frames)
    allowed = registry.fields("planar")
    for i, tk in enumerate(raw_tasks):
        where = f"tasks[{i}]"
        tk, tname, kind = task_header(src, where, tk, tasks, allowed, TASK_KINDS)
        tasks.append(parse_task(ctx, where, tname, kind, tk, allowed, "planar"))
    tasks = list(with_levels(src, raw_tasks, tasks))
    if sum(_task_dim(t) for t in tasks) > n:
        raise DescriptionError(src, "tasks", f"total task dimension exceeds the {n} joints")
    for i, t in enumerate(tasks):
        twin = next((u for u in tasks[:i] if (u.kind, u.frame_from, u.frame_to) == (t.kind, t.frame_from, t.frame_to)),
                    None)
        if twin is not None:
            raise DescriptionError(src, f"tasks[{i}]", f"duplicates task {twin.name!r} (same kind and frames)")
    return Robot(name=name, description=desc, gravity=(float(grav[0]), float(grav[1])),
                 links=tuple(links), tool=tool, tasks=tuple(tasks), parameters=parameters,
                 source_hash=source_hash)


def _task_dim(t: Task) -> int:
    return registry.kind(t.kind).PLANAR_DIM


def task_dim(t: Task) -> int:
    """Dimension of a task's output."""
    return _task_dim(t)

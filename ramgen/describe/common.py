"""Checks shared by the robot-file readers (planar TOML and URDF): one error naming the
file and the field (:class:`ramgen.errors.DescriptionError`)."""
from __future__ import annotations

import math
import re
from dataclasses import replace

from ramgen import tasks as registry
from ramgen.errors import DescriptionError


def _number(src: str, where: str, table: dict, key: str, *, positive: bool, allow_zero=False):
    path = f"{where}.{key}"
    if key not in table:
        raise DescriptionError(src, path, "missing")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DescriptionError(src, path, f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise DescriptionError(src, path, f"must be finite, got {v!r}")
    if positive and not (v > 0 or (allow_zero and v == 0)):
        raise DescriptionError(src, path, f"must be {'>= 0' if allow_zero else '> 0'}, got {v!r}")
    return v


def _table(src: str, where: str, v) -> dict:
    if not isinstance(v, dict):
        raise DescriptionError(src, where, f"must be a table, got {type(v).__name__}")
    return v


def _unknown_keys(src: str, where: str, table: dict, allowed: tuple[str, ...]):
    for k in table:
        if k not in allowed:
            raise DescriptionError(src, f"{where}.{k}", f"unknown field (allowed: {', '.join(allowed)})")


def name_and_description(src: str, head: dict) -> tuple[str, str]:
    """The [robot] table's name (a C identifier) and one-line description, checked."""
    name = head.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[a-z][a-z0-9_]*", name or ""):
        raise DescriptionError(src, "robot.name", f"must be a lower-case C identifier, got {name!r}")
    desc = head.get("description", "")
    if not isinstance(desc, str) or not desc.isprintable():
        raise DescriptionError(src, "robot.description", "must be a one-line string")
    return name, desc


def task_header(src: str, where: str, tk, tasks, allowed: tuple, kinds: tuple):
    """A task table's common fields, checked: (table, name, kind)."""
    tk = _table(src, where, tk)
    _unknown_keys(src, where, tk, allowed)
    tname = tk.get("name")
    if not isinstance(tname, str) or not re.fullmatch(r"[a-z][a-z0-9_]*", tname or ""):
        raise DescriptionError(src, f"{where}.name", f"must be a lower-case identifier, got {tname!r}")
    if tname in (t.name for t in tasks):
        raise DescriptionError(src, f"{where}.name", f"duplicate task name {tname!r}")
    kind = tk.get("kind")
    if kind not in kinds:
        raise DescriptionError(src, f"{where}.kind", f"unknown task {kind!r} (known: {', '.join(kinds)})")
    return tk, tname, kind


def parse_task(ctx, where: str, name: str, kind: str, tk: dict, allowed: tuple, robots: str):
    """A task table's kind-specific fields, checked by its kind (ramgen.tasks): a field
    another kind uses is refused, then the kind's parser builds the task record."""
    mod = registry.kind(kind)
    for key in allowed[3:]:
        if key in tk and key not in mod.FIELDS:
            used = f" ({', '.join(mod.FIELDS)})" if mod.FIELDS else ""
            raise DescriptionError(ctx.src, f"{where}.{key}", f"not used by {kind}{used}")
    return getattr(mod, f"parse_{robots}")(ctx, where, name, tk)


def with_levels(src: str, raw_tasks: list, tasks: list) -> tuple:
    """The tasks with their priority levels: a task's ``level`` (an integer) joins it to the
    level of the task before it (the same number) or opens the next one (one more); a task
    without it opens the next level.  Level 1 is the first task's; the rows of one level are
    the rows of its tasks, in the file's order."""
    out, level = [], 0
    for i, (tk, t) in enumerate(zip(raw_tasks, tasks)):
        if "level" not in tk:
            level += 1
        else:
            lv = tk["level"]
            if isinstance(lv, bool) or not isinstance(lv, int):
                raise DescriptionError(src, f"tasks[{i}].level", f"must be an integer, got {lv!r}")
            want = (1,) if i == 0 else (level, level + 1)
            if lv not in want:
                ok = " or ".join(str(w) for w in dict.fromkeys(want))
                raise DescriptionError(src, f"tasks[{i}].level",
                                       f"must be {ok} (a level's tasks stand together, levels in order), got {lv}")
            level = lv
        out.append(replace(t, level=level))
    return tuple(out)

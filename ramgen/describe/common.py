"""Checks shared by the robot-file readers (planar TOML and URDF): one error naming the
file and the field (:class:`ramgen.errors.DescriptionError`)."""
from __future__ import annotations

import math
import re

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
    for key in allowed[2:]:
        if key in tk and key not in mod.FIELDS:
            used = f" ({', '.join(mod.FIELDS)})" if mod.FIELDS else ""
            raise DescriptionError(ctx.src, f"{where}.{key}", f"not used by {kind}{used}")
    return getattr(mod, f"parse_{robots}")(ctx, where, name, tk)

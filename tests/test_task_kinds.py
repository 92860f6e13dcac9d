"""The registry of task kinds (ramgen/tasks): every kind module defines the whole interface
its robot types need, the readers list exactly the registered kinds, and no other layer
names a kind."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from ramgen import tasks as registry
from ramgen.describe import planar, urdf

ROOT = Path(__file__).resolve().parent.parent
COMMON = ("NAME", "ROBOTS", "FIELDS", "KNOWN", "PLOT", "PLANE_PATH", "rows")
PLANAR = ("parse_planar", "PLANAR_DIM", "planar_value", "mujoco_planar", "mujoco_read")
SPATIAL = ("parse_spatial", "TOOL_AXIS", "frames", "extra_columns", "regressor_rows", "value", "mujoco_spatial",
           "mujoco_read")


@pytest.mark.parametrize("name", registry.KINDS)
def test_kind_defines_its_interface(name):
    m = registry.kind(name)
    assert m.NAME == name and m.__name__ == f"ramgen.tasks.{name}" and m.__doc__
    assert set(m.ROBOTS) <= {"planar", "spatial"} and m.ROBOTS
    need = COMMON + ("planar" in m.ROBOTS) * PLANAR + ("spatial" in m.ROBOTS) * SPATIAL
    need += ("jacobian",) if m.KNOWN and "spatial" in m.ROBOTS else ("columns",) if "spatial" in m.ROBOTS else ()
    assert [a for a in need if not hasattr(m, a)] == []


def test_readers_list_the_registered_kinds():
    assert set(planar.TASK_KINDS) == {k for k in registry.KINDS if "planar" in registry.kind(k).ROBOTS}
    assert set(urdf.SPATIAL_TASK_KINDS) == {k for k in registry.KINDS if "spatial" in registry.kind(k).ROBOTS}
    assert registry.fields("planar")[:2] == ("name", "kind")


def test_no_other_module_names_a_kind():
    """The runtime and the generator read kinds from the registry: no string literal of a
    kind's name outside ramgen/tasks (robot files and docs aside)."""
    every = "|".join(re.escape(k) for k in registry.KINDS)
    # joint, position and axis are ordinary words too (URDF elements, fields): what must not
    # appear is a comparison of a task's kind with any kind, or a literal of the other names
    words = "|".join(re.escape(k) for k in registry.KINDS if k not in ("joint", "position", "axis"))
    pat = re.compile(rf"""(?:\.kind|\[["']kind["']\])\s*(?:==|!=|in)\s*[("']*(?:{every})["']|["'](?:{words})["']""")
    found = []
    for base in (ROOT / "ramgen", ROOT / "derive"):
        for p in base.rglob("*.py"):
            if "tasks" in p.relative_to(ROOT).parts or "data" in p.relative_to(base).parts:
                continue
            for i, line in enumerate(p.read_text().splitlines(), 1):
                if pat.search(line):
                    found.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert found == []

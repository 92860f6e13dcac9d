"""The scenario schema (ramgen.scenario.schema): the parser's allowed fields and the generated
docs/scenario.md come from it; every field a shipped scenario uses is documented there."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from ramgen.scenario import schema

ROOT = Path(__file__).resolve().parent.parent


def test_docs_are_current():
    assert (ROOT / "docs" / "scenario.md").read_text() == schema.markdown()


def test_shipped_scenarios_use_documented_fields_only():
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        data = tomllib.loads(path.read_text())
        for section, body in data.items():
            assert section in schema.SECTIONS, (path.name, section)
            if section in ("gains", "sweep"):
                continue
            rows = body if isinstance(body, list) else [body]
            for row in rows:
                for key in row:
                    assert key in schema.fields(section), (path.name, section, key)


@pytest.mark.parametrize("section,key", [("initial", "qdot"), ("limits", "tau_limit"), ("estimates", "Pd")])
def test_a_field_outside_the_schema_is_refused_by_name(section, key):
    from ramgen.errors import DescriptionError
    from ramgen.scenario.parse import scenario_from_dict
    data = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())
    data.setdefault(section, {})[key] = 1.0
    with pytest.raises(DescriptionError, match=rf"{section}\.{key}: unknown field"):
        scenario_from_dict(data, "s.toml")

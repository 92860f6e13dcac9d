"""The table of gain specs (ramgen/control/gains.py): every gain defined once, read by the
layout, the scenario parser, the gain designer and docs/gains.md."""
from __future__ import annotations

import itertools
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ramgen.control import gains
from ramgen.control.gaincheck import PAPER
from ramgen.control.laws import LAWS, RESOLUTIONS, SCHEMES, LawOptions
from ramgen.control.layouts import gains_layout
from ramgen.model.loader import load_model
from ramgen.scenario.parse import NOT_GAINS, load_scenario

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ["paper_arm", "planar2", "planar4", "planar5", "panda"]


def test_docs_gains_md_is_current():
    want = subprocess.run([sys.executable, "-m", "ramgen.control.gains"], capture_output=True, text=True,
                          check=True).stdout
    assert (ROOT / "docs" / "gains.md").read_text() == want, "docs/gains.md is stale: python -m ramgen.control.gains"


def test_every_layout_block_is_a_row_and_every_row_is_used():
    used = set()
    for robot in ROBOTS:
        gm = load_model(robot)
        for s, law, res in itertools.product(SCHEMES, LAWS, RESOLUTIONS):
            L = gains_layout(gm, LawOptions(s, law, res))
            for b in L.blocks:
                spec = gains.spec(b.name)
                used.add(spec.name)
                if spec.shape == "n x n":
                    assert (b.rows, b.cols) == (gm.n, gm.n)
                elif spec.shape == "m x 1":
                    assert (b.rows, b.cols) == (gm.m, 1)
            assert [b.name for b in L.blocks][:3] == ["h", "alpha", "Kp"]
    assert used == set(gains.BY_NAME), f"rows no variant has: {set(gains.BY_NAME) - used}"


def test_km_family_one_per_level_in_ram_one_in_ch():
    gm = load_model("panda")   # three levels
    ram = [b.name for b in gains_layout(gm, LawOptions("ram")).blocks if b.name.startswith("Km")]
    ch = [b.name for b in gains_layout(gm, LawOptions("ch")).blocks if b.name.startswith("Km")]
    assert ram == ["Km1", "Km2", "Km3"] and ch == ["Km1"]
    assert gains.spec("Km3") is gains.KM and gains.default("Km3") == gains.KM_LOWER_DEFAULT
    with pytest.raises(KeyError):
        gains.spec("Km0")


def test_paper_defaults_are_the_paper_scenarios_values():
    """The rows whose default is the paper's (source "paper") equal scenarios/paper.toml's
    values under law = "paper" (its [gains] with [gains.paper] on top)."""
    table = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())["gains"]
    paper = {**{k: v for k, v in table.items() if not isinstance(v, dict)}, **table["paper"]}
    checked = 0
    for name, value in gains.defaults().items():
        s = gains.spec(name)
        if s.source != "paper" or name not in paper:
            continue
        v = paper[name]
        assert np.all(np.asarray(v, float) == value), (name, v, value)
        checked += 1
    assert checked >= 15


def test_designer_and_parser_read_the_table():
    assert PAPER == gains.defaults()
    assert set(NOT_GAINS) == {"h", "Gamma_d", "Gamma_k", "tau_limit", "f_v"}
    assert all(gains.spec(k).role != "gain" for k in NOT_GAINS)


@pytest.mark.parametrize("name, value, message", [
    ("alpha", 0.0, "must be > 0"),
    ("nu", -1.0, "must be >= 0"),
    ("Rd", [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "positive definite"),
])
def test_parser_constraints_come_from_the_table(tmp_path, name, value, message):
    text = (ROOT / "scenarios" / "paper.toml").read_text()
    lines = [ln for ln in text.splitlines() if not ln.startswith(f"{name} =")]
    i = lines.index("[gains]")
    lines.insert(i + 1, f"{name} = {value!r}")
    bad = tmp_path / "bad.toml"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError) as exc:
        load_scenario(bad)
    assert f"gains.{name}" in str(exc.value) and message in str(exc.value), str(exc.value)


def test_nu_zero_is_accepted(tmp_path):
    text = (ROOT / "scenarios" / "paper.toml").read_text().replace("nu = 5e-5", "nu = 0.0")
    f = tmp_path / "nu0.toml"
    f.write_text(text)
    assert float(load_scenario(f).gains["nu"][0, 0]) == 0.0

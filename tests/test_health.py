"""The verdict beyond divergence (ramgen.report.health): clipping, the primary task error and
the joint ranges and velocities make a completed run a failed one (exit 3, results written,
the reason and the time said); a passing run carries its margins in metrics.json."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.report.health import health, joint_limits
from ramgen.scenario.parse import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios" / "paper.toml").read_text()


def _scenario(tmp_path, limits: str, duration=1.5) -> Path:
    text = PAPER.replace("duration = 10.0 ", f"duration = {duration} ", 1)
    text = text.replace("tau_max = 1e4 ", limits + "\ntau_max = 1e4 ", 1)
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def _simulate(scenario: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ramgen", "simulate", "--scenario", str(scenario), "--out", str(out),
                           "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=600)


@pytest.fixture(scope="module")
def nominal(tmp_path_factory):
    """The paper's run (1.5 s) in process, and its health."""
    from ramgen.sim.simulate import simulate
    d = tmp_path_factory.mktemp("nominal")
    sc = load_scenario(_scenario(d, ""))
    r = simulate(sc, progress=False)
    return r, health(r)


def test_nominal_run_is_healthy_with_margins(nominal):
    r, h = nominal
    assert h["ok"] and h["problems"] == []
    m = h["margins"]
    assert 0 < m["primary_error_max"] < 0.05 and m["settle_s"] == 0.75
    assert "clipped_fraction" not in m   # no torque limits given
    assert m["qd_ratio_max"] == [0.0, 0.0, 0.0] and m["q_room_min"] == [None, None, None]   # a planar robot: none


def test_each_limit_fails_the_run_at_its_first_time(nominal):
    """Limits set just inside what the nominal run reaches: each is found, at the first period
    that crosses it (computed here from the series)."""
    from dataclasses import replace
    r, _ = nominal
    sc = r.scenario
    qmax = r.q.max(axis=0) - 1e-3
    h = health(replace(r, scenario=replace(sc, limits={"q_max": qmax})))
    p = [x for x in h["problems"] if x["what"] == "position limit"]
    assert not h["ok"] and len(p) == 1
    assert p[0]["t_s"] == r.t[int(np.argmax((r.q > qmax).any(axis=1)))]
    vmax = 0.9 * np.abs(r.qd).max()
    h = health(replace(r, scenario=replace(sc, limits={"qd_max": np.full(3, vmax)})))
    assert [x["what"] for x in h["problems"]] == ["velocity limit"]
    assert h["problems"][0]["t_s"] == r.t[int(np.argmax((np.abs(r.qd) > vmax).any(axis=1)))]
    h = health(replace(r, scenario=replace(sc, limits={"task_error": 1e-6})))
    assert [x["what"] for x in h["problems"]] == ["task error"] and h["problems"][0]["t_s"] >= 0.75
    tl = np.full(3, 0.5 * np.abs(r.tau).max())
    h = health(replace(r, scenario=replace(sc, tau_limit=tl)))   # the series as if clipped there
    assert [x["what"] for x in h["problems"]] == ["clipped"]
    assert h["margins"]["clipped_fraction"] == np.mean((np.abs(r.tau) >= tl).any(axis=1))
    h = health(replace(r, scenario=replace(sc, tau_limit=tl, limits={"clip_fraction": 1.0})))
    assert h["ok"]


def test_chattering_at_the_limits_exits_3_saying_so(tmp_path):
    """Torque limits a third of what the paper's run needs: the command sits at them, the run
    does not diverge, and the verdict is a failure: exit 3, one error line, results written."""
    p = _simulate(_scenario(tmp_path, "torque = [4.0, 1.0, 0.3]"), tmp_path / "out")
    assert p.returncode == 3, p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "failed its limits" in err[0] and "torque limits" in err[0], p.stderr
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert not m["diverged"] and not m["health"]["ok"]
    assert m["health"]["problems"][0]["what"] == "clipped" and m["health"]["margins"]["clipped_fraction"] > 0.01


def test_panda_urdf_limits_reach_the_manifest():
    from ramgen.model.loader import load_model
    gm = load_model("panda")
    sc = type("S", (), {"model": gm, "limits": {}})()
    lo, hi, vel = joint_limits(sc)
    assert lo[3] == -3.0718 and hi[3] == -0.0698 and vel.tolist() == [2.175] * 4 + [2.61] * 3


@pytest.mark.parametrize("text,field", [
    ("clip_fraction = 1.5", "limits.clip_fraction"),
    ("task_error = 0.0", "limits.task_error"),
    ("q_min = [0.0, 0.0]", "limits.q_min"),
    ("q_min = [1.0, 0.0, 0.0]\nq_max = [1.0, 1.0, 1.0]", "limits.q_min[0]"),
    ("qd_max = -1.0", "limits.qd_max"),
])
def test_bad_limits_are_one_line(tmp_path, text, field):
    from ramgen.errors import DescriptionError
    with pytest.raises(DescriptionError, match=field.replace("[", r"\[")):
        load_scenario(_scenario(tmp_path, text))

"""A user's own arm on the first try: stacks of known tasks only (joint tasks: no kinematic
parameters, no coupling), a minimal scenario whose every other field has a default, and a gain
designer whose values pass its own check, with refusals that name the real lever."""
from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ramgen.control import gaincheck
from ramgen.errors import DescriptionError as ScenarioError
from ramgen.model.loader import load_model
from ramgen.scenario.parse import DEFAULT_SUBSTEP, scenario_from_dict
from ramgen.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent


def _planar(name: str, links, joints) -> str:
    """A planar robot file: ``links`` as (mass, inertia, length, com), one level per joint task."""
    out = [f'[robot]\nname = "{name}"\ndescription = "planar chain, joint tasks only"\ngravity = [0.0, -9.81]\n']
    for m, i, length, c in links:
        out.append(f"[[links]]\nmass = {m}\ninertia = {i}\nlength = {length}\ncom = {c}\n")
    for k, j in enumerate(joints):
        out.append(f'[[tasks]]\nname = "x{k + 1}"\nkind = "joint"\njoint = "joint{j}"\n')
    return "\n".join(out)


LIGHT3 = [(2.0, 0.05, 0.5, 0.25), (1.2, 0.02, 0.35, 0.15), (0.8, 0.01, 0.25, 0.1)]
ROBOTS = {
    "jt3": _planar("jt3", LIGHT3, [1, 3]),                      # two levels of one joint each
    "jt3one": _planar("jt3one", LIGHT3, [2]),                   # a single joint task
    "jt5": _planar("jt5", LIGHT3 + [(0.6, 0.008, 0.2, 0.1), (0.4, 0.004, 0.15, 0.07)], [1, 3, 5]),  # structured
}


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    base = tmp_path_factory.mktemp("own_arm")
    files = []
    for name, text in ROBOTS.items():
        (base / f"{name}.toml").write_text(text)
        files.append(str(base / f"{name}.toml"))
    out = base / "gen"
    p = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(out), *files],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return out


def minimal(robot: str, q_deg, rows, duration=1.0) -> dict:
    """The smallest scenario: robot, duration, rate, q(0) and the desired rows; nothing else."""
    traj = [{"offset": float(off), "terms": [{"amplitude": float(a), "frequency_hz": 0.25}]} for off, a in rows]
    return {"scenario": {"robot": robot, "duration": duration, "rate": 1000.0},
            "initial": {"q_deg": list(q_deg)}, "trajectory": traj}


def test_joint_only_stacks_generate_controllers(generated):
    for name in ROBOTS:
        gm = load_model(name, generated)
        assert len(gm.theta_k) == 0 and gm.manifest["coupling"] == []
        assert "controllers_unsupported" not in gm.manifest
        assert {"ram_default", "ram_paper", "ch"} <= set(gm.manifest["controllers"])
    assert load_model("jt5", generated).manifest["controllers"]["ram_default"]["code"] == "structured"


def test_minimal_scenario_fills_its_defaults(generated):
    gm = load_model("jt3", generated)
    sc = scenario_from_dict(minimal("jt3", [30.0, -60.0, 40.0], [(0.52, 0.3), (0.7, 0.0)]), "s.toml", gm)
    assert np.array_equal(sc.qd0, np.zeros(3)) and sc.substep == DEFAULT_SUBSTEP
    assert np.array_equal(sc.estimates["theta_d"], gm.theta_d)   # theta_d_scale 1 by default
    assert {"Kp", "k0_d", "P_d", "P_k"} <= set(sc.derived)
    with pytest.raises(ScenarioError, match="estimates.theta_k: give at most one"):
        scenario_from_dict({**minimal("jt3", [0, 0, 0], [(0, 0), (0, 0)]),
                            "estimates": {"theta_k": [], "theta_k_scale": 1.0}}, "s.toml", gm)


def test_theta_k_scale_scales_the_nominal_theta_k():
    data = tomllib.loads((ROOT / "scenarios/paper.toml").read_text())
    data["estimates"].pop("theta_k")
    data["estimates"]["theta_k_scale"] = 0.7
    sc = scenario_from_dict(data, "s.toml")
    assert np.array_equal(sc.estimates["theta_k"], 0.7 * np.asarray(sc.model.theta_k, float))


@pytest.mark.parametrize("name,q_deg,rows", [
    ("jt3", [30.0, -60.0, 40.0], [(0.5236, 0.3), (0.698, 0.0)]),
    ("jt3one", [30.0, -60.0, 40.0], [(-1.0, 0.2)]),
    ("jt5", [30.0, -50.0, 40.0, -30.0, 20.0], [(0.52, 0.3), (0.7, 0.0), (0.35, 0.1)]),
])
def test_designed_gains_pass_their_check_and_track(generated, name, q_deg, rows):
    """Every gain and P_d(0), P_k(0) left to the designer: no loop refused or warned about at
    1 kHz, and the run tracks its primary joint to within 1 mrad after the first 0.5 s."""
    gm = load_model(name, generated)
    sc = scenario_from_dict(minimal(name, q_deg, rows), "s.toml", gm)
    refused, warned = gaincheck.problems(gaincheck.check(sc))
    assert not refused and not [f for f in warned if f.loop != "path"], [f.message("s") for f in refused + warned]
    r = simulate(sc, progress=False)
    assert not r.diverged and np.isfinite(r.tau).all()
    xd, _, _ = sc.desired(r.t)
    late = r.t >= 0.5
    assert np.sqrt(np.mean((r.x[late, 0] - xd[late, 0]) ** 2)) < 1e-3


def test_refusal_names_the_bound_that_is_the_lever(generated):
    """The theta_d loop of a light arm, whose lever is the adaptation gain's bound, not Rd:
    k0_d = 61 with P_d(0) = 2.5 I names k0_d and a bound; with P_d(0) = 20 I (k0_d must
    exceed |P_d(0)|_F = 60) it names estimates.P_d and the k0_d that goes with it; each
    bound, taken, passes (checked, not assumed)."""
    gm = load_model("jt3", generated)
    data = minimal("jt3", [30.0, -60.0, 40.0], [(0.5236, 0.3), (0.698, 0.0)])

    def theta_d(k0, pd):
        sc = scenario_from_dict({**data, "gains": {"k0_d": k0}, "estimates": {"P_d": pd}}, "s.toml", gm)
        return next(f for f in gaincheck.check(sc) if f.loop == "theta_d adaptation")
    f = theta_d(61.0, 2.5)
    assert (f.severity, f.where, f.gain) == ("refuse", "gains", "k0_d") and 7.5 < f.bound < 61.0
    assert f.message("s.toml").startswith("s.toml: gains.k0_d = 61: ") and f"k0_d < {f.bound:.4g}" in f.message("s")
    assert theta_d(0.99 * f.bound, 2.5).severity != "refuse"
    g = theta_d(61.0, 20.0)
    assert (g.severity, g.where, g.gain) == ("refuse", "estimates", "P_d") and g.bound < 20.0
    assert g.message("s.toml").startswith("s.toml: estimates.P_d = 20: ") and f"P_d < {g.bound:.4g}" in g.message("s")
    assert theta_d(0.99 * f.bound, 0.98 * g.bound).severity != "refuse"


# --------------------------------------------------------------------------- ramgen scenario new

@pytest.mark.parametrize("name", ["jt3", "jt5"])
def test_new_scenario_runs_healthy(generated, name):
    """The written scenario: q(0) from the seeded draws, rows starting at x(q(0)), every gain
    designed; it loads, passes its check, and a 2 s run at 1 kHz is healthy (no limit failed)."""
    from ramgen.report.health import health
    from ramgen.scenario.new import new_scenario
    gm = load_model(name, generated)
    text = new_scenario(gm, duration=2.0)
    assert text == new_scenario(gm, duration=2.0)   # seeded: the same file every time
    sc = scenario_from_dict(tomllib.loads(text), "new.toml", gm)
    xd, _, _ = sc.desired(np.zeros(1))
    assert np.allclose(xd[0], gm.eval("x", sc.q0, gm.theta_kb), rtol=0, atol=1e-12)   # starts at x(q0)
    refused, _ = gaincheck.problems(gaincheck.check(sc))
    assert not refused
    r = simulate(sc, progress=False)
    h = health(r)
    assert h["ok"], h["problems"]


def test_scenario_new_cli_then_simulate(tmp_path):
    out = tmp_path / "mine.toml"
    p = subprocess.run([sys.executable, "-m", "ramgen", "scenario", "new", "paper_arm", "--q0", "60,-90,-30",
                        "--duration", "2", "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    text = out.read_text()
    assert text.startswith("# A scenario for paper_arm") and "\n[gains]" not in text
    assert "q = [1.047198, -1.570796, -0.523599]" in text
    s = subprocess.run([sys.executable, "-m", "ramgen", "simulate", "--scenario", str(out), "--out",
                        str(tmp_path / "run"), "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert s.returncode == 0, s.stderr
    assert "warning" not in s.stderr
    bad = subprocess.run([sys.executable, "-m", "ramgen", "scenario", "new", "paper_arm", "--q0", "60,-90",
                          "--out", str(tmp_path / "x.toml")], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--q0" in bad.stderr
    assert not (tmp_path / "x.toml").exists()

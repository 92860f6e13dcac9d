"""`ramgen simulate` / `ramgen compare`: outputs, and bad input reported in one line."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios/paper.toml").read_text()


def ramgen(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or ROOT, timeout=300)


def test_simulate_writes_results(tmp_path):
    out = tmp_path / "res"
    p = ramgen("simulate", "--scheme", "ram", "--duration", "0.5", "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    names = {f.name for f in out.iterdir()}
    assert {"results.npz", "results.csv", "metrics.json", "fig5_tracking.png", "fig6_torques.png",
            "fig7_adaptation.png"} <= names
    m = json.loads((out / "metrics.json").read_text())
    assert m["scheme"] == "ram" and m["law"] == "default" and m["rate_hz"] == 1000.0
    data = np.load(out / "results.npz")
    assert data["tau"].shape == (500, 3) and data["state_theta_d"].shape == (500, 7)
    assert "RMS x1_x [0,0.5] [m]" in p.stdout and "RMS x2 [0,0.5] [m^2]" in p.stdout
    assert "[1,10]" not in p.stdout  # windows beyond the run are left out of the table


def test_compare_writes_table(tmp_path):
    out = tmp_path / "cmp"
    p = ramgen("compare", "--duration", "0.3", "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    assert (out / "metrics_table.txt").read_text().splitlines()[0].split() == \
        ["ram/default", "1000", "Hz", "ch/paper", "1000", "Hz"]
    assert (out / "ram_metrics.json").exists() and (out / "ch_metrics.json").exists()


BAD = [
    ("negative gain", ("alpha = 10.0", "alpha = -10.0"), "gains.alpha"),
    ("zero gain", ("L_dk = 1.2", "L_dk = 0.0"), "gains.L_dk"),
    ("wrong matrix size", ("Kp = 20.0 ", "Kp = [[20.0, 0.0], [0.0, 20.0]] "), "gains.Kp"),
    ("wrong vector size", ("lambda_fk = [20.0, 20.0, 20.0]", "lambda_fk = [20.0, 20.0]"), "gains.lambda_fk"),
    ("unknown scheme", ('scheme = "ram"', 'scheme = "pid"'), "scenario.scheme"),
    ("duration zero", ("duration = 10.0", "duration = 0.0"), "scenario.duration"),
    ("duration negative", ("duration = 10.0", "duration = -1.0"), "scenario.duration"),
    ("non-numeric", ("zeta = 0.07", 'zeta = "small"'), "gains.zeta"),
    ("NaN gain", ("zeta = 0.07", "zeta = nan"), "gains.zeta"),
    ("NaN law gain", ("zeta = 0.01", "zeta = nan"), "gains.paper.zeta"),
    ("unknown robot", ('robot = "paper_arm"', 'robot = "nope"'), "scenario.robot"),
    ("bad initial q", ("q_deg = [60.0, -90.0, -30.0]", "q_deg = [60.0, -90.0]"), "initial.q_deg"),
    ("k0 too small", ("k0_d = 20.0", "k0_d = 2.0"), "gains.k0_d"),
    ("malformed toml", ("[gains]", "[gains"), "<toml>"),
    ("misspelt field", ("viscous = [0.75", "viscus = [0.75"), "disturbance.viscus"),
    ("misspelt plant field", ("vision_every = 1 ", "vision_evry = 1 "), "plant.vision_evry"),
    ("terms not a list", ("terms = [{ amplitude = 0.3, frequency_hz = 0.1, phase_deg = 90.0 }]", "terms = 5"),
     "trajectory[0].terms"),
    ("robot as a path", ('robot = "paper_arm" ', 'robot = "../generated/paper_arm" '), "scenario.robot"),
    ("shorter than a period", ("duration = 10.0", "duration = 0.0004"), "scenario.duration"),
    ("unknown law", ('law = "default"', 'law = "bogus"'), "scenario.law"),
    ("a level the robot does not define", ("Km2 = 0.1", "Km2 = 0.1\nKm3 = 0.1"), "gains.Km3"),
    ("a projector threshold for two levels", ("Km2 = 0.1", "Km2 = 0.1\nsigma_r = 0.01"), "gains.sigma_r"),
    ("trajectory rows of another stack", ("[[trajectory]]\noffset = 0.5054", "[[trajectory]]\noffset = 0.5054\n"
                                          "[[trajectory]]\noffset = 0.7"), "trajectory"),
]


@pytest.mark.parametrize("case,edit,field", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_one_line_exit_2(tmp_path, case, edit, field):
    old, new = edit
    assert old in PAPER
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.replace(old, new, 1))
    out = tmp_path / "out"
    p = ramgen("simulate", "--scenario", bad, "--out", out)
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert field in lines[0] and str(bad) in lines[0], lines[0]
    assert "Traceback" not in p.stderr + p.stdout
    assert not out.exists()


@pytest.mark.parametrize("args,field", [
    (("--rate", "0"), "--rate"), (("--rate", "abc"), "--rate"), (("--duration", "-2"), "--duration"),
    (("--law", "fast"), "--law"), (("--scheme", "lqr"), "--scheme"), (("--backend", "gpu"), "--backend"),
])
def test_bad_arguments_one_line_exit_2(tmp_path, args, field):
    out = tmp_path / "out"
    p = ramgen("simulate", *args, "--out", out)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not out.exists()


def test_out_is_a_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    p = ramgen("simulate", "--duration", "0.01", "--out", f)
    assert p.returncode == 2 and "--out" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert f.read_text() == "x"


def test_out_on_another_filesystem(tmp_path):
    """The staging folder sits beside --out, so publishing never crosses filesystems."""
    shm = Path("/dev/shm")
    if not shm.is_dir():
        pytest.skip("no /dev/shm here")
    out = shm / f"ramgen-test-{tmp_path.name}"
    try:
        p = ramgen("simulate", "--duration", "0.05", "--out", out, "--no-progress")
        assert p.returncode == 0, p.stderr
        assert (out / "metrics.json").exists()
        assert not [q for q in shm.iterdir() if q.name.startswith(".ramgen-")]
    finally:
        import shutil
        shutil.rmtree(out, ignore_errors=True)


def test_missing_scenario_file(tmp_path):
    p = ramgen("simulate", "--scenario", tmp_path / "none.toml", "--out", tmp_path / "o")
    assert p.returncode == 2 and "none.toml" in p.stderr and "Traceback" not in p.stderr


def test_runtime_never_imports_sympy():
    code = ("import sys, ramgen.cli, ramgen.sim.run, ramgen.report.plots\n"
            "from ramgen.scenario.parse import load_scenario\n"
            "load_scenario('scenarios/paper.toml')\n"
            "print('sympy' in sys.modules or any(k.startswith('ramgen.derive') for k in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"

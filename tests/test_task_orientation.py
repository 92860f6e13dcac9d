"""The ``orientation`` task kind (ramgen/tasks/orientation.py) on the Panda
(tests/data/panda_orientation.toml: the torch tip's position, then the hand's orientation
against a reference quaternion), generated into a temporary folder: its value against
Pinocchio's frame rotation, its Jacobian against finite differences, its velocity known
exactly, MuJoCo's site reading, and a closed-loop run at 1 kHz through ``ramgen simulate``.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ramgen.control.laws import known_rows
from ramgen.describe.load import load_robot
from ramgen.errors import DescriptionError
from ramgen.model.loader import load_model

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import pin_arm  # noqa: E402  (Pinocchio's model of a URDF robot file)

ROOT = Path(__file__).resolve().parent.parent
ROBOT = ROOT / "tests" / "data" / "panda_orientation.toml"
Q0 = [0.314, -0.928, -0.371, -2.414, -0.061, 1.684, 1.382]   # scenarios/panda_weld.toml's start
ROWS = slice(3, 6)   # the orientation's rows of x


def generate(robot: Path, tmp_path_factory) -> Path:
    """``python -m ramgen.derive --out TMP robot``: the folder of its generated model."""
    out = tmp_path_factory.mktemp("generated")
    subprocess.run([sys.executable, "-m", "ramgen.derive", "--out", str(out), str(robot)], check=True,
                   capture_output=True, cwd=ROOT)
    return out


def simulate_two_levels(gm, generated: Path, tmp_path: Path, q0, trajectory: list[str], duration=3.0):
    """``ramgen simulate`` of tests/data/panda_two_levels.toml.in for a generated two-level
    Panda: (results.npz, metrics.json), after checking the run exited 0 with finite states."""
    sc = tmp_path / f"{gm.name}.toml"
    sc.write_text(SCENARIO.format(robot=gm.name, duration=duration, q0=list(q0), trajectory="\n".join(trajectory),
                                  theta_k=[float(v) for v in 1.2 * gm.theta_k]))
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "ramgen", "simulate", "--scenario", str(sc), "--generated",
                        str(generated), "--out", str(out), "--no-progress"], capture_output=True, text=True,
                       cwd=ROOT)
    assert p.returncode == 0, p.stderr
    r = np.load(out / "results.npz")
    assert np.all(np.isfinite(r["q"])) and np.all(np.isfinite(r["tau"]))
    return r, json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    return generate(ROBOT, tmp_path_factory)


@pytest.fixture(scope="module")
def gm(generated):
    return load_model("panda_orientation", generated)


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROBOT)


def quaternion_error(R, ref_wxyz) -> np.ndarray:
    """Pinocchio's quaternion of R_ref^T R, its vector part with the scalar part >= 0."""
    w, x, y, z = ref_wxyz
    ref = pin.Quaternion(w, x, y, z).toRotationMatrix()
    q = pin.Quaternion(ref.T @ R)
    v = np.array([q.x, q.y, q.z])
    return v if q.w >= 0 else -v


def random_q(k, seed=20261220):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-math.pi, math.pi, 7) for _ in range(k)]


def test_orientation_matches_pinocchio(gm, robot):
    """x2 = vec(q_ref^-1 q(R_hand(q))) against Pinocchio's hand placement at 200 random
    states (1e-10 relative; the rows are components of a unit quaternion).  The tool task
    names the tip link: the torch has the hand's axes."""
    t = robot.tasks[1]
    assert (t.kind, t.frame, t.rows) == ("orientation", "panda_hand", (0, 1, 2))
    model, data, _ = pin_arm.urdf_model(robot, ROBOT.parent)
    fid = model.getFrameId("panda_hand")
    worst, seen = 0.0, 0
    for q in random_q(200):
        pin.framesForwardKinematics(model, data, q)
        want = quaternion_error(data.oMf[fid].rotation, t.params)
        w = math.sqrt(max(0.0, 1 - want @ want))
        if w < 0.05:   # within ~6 deg of the half turn where the scalar part's sign flips
            continue
        seen += 1
        got = gm.eval("x", q, gm.theta_kb)[ROWS]
        worst = max(worst, np.abs(got - want).max())
    assert seen >= 150
    assert worst <= 1e-10, worst


def test_orientation_jacobian_matches_finite_differences(gm):
    """J's orientation rows against Richardson-extrapolated central differences of x
    (error O(h^4) at h = 1e-3: ~1e-13, rounding ~1e-13): 1e-10 relative to max |J|."""
    def fd(q, h, e):
        return (gm.eval("x", q + h * e, gm.theta_kb) - gm.eval("x", q - h * e, gm.theta_kb)) / (2 * h)
    worst = 0.0
    for q in random_q(20, seed=5):
        w = np.sqrt(max(0.0, 1 - np.sum(gm.eval("x", q, gm.theta_kb)[ROWS] ** 2)))
        if w < 0.2:    # away from the half turn (1/w scales every derivative)
            continue
        J = gm.eval("J", q, gm.theta_k)[ROWS]
        D = np.column_stack([(4 * fd(q, 5e-4, e) - fd(q, 1e-3, e)) / 3 for e in np.eye(7)])[ROWS]
        worst = max(worst, np.abs(J - D).max() / np.abs(J).max())
    assert 0 < worst <= 1e-10, worst


def test_orientation_velocity_is_known_exactly(gm):
    """No kinematic parameter enters (the link orientations are known): Y_k rows zero, the
    law predicts nothing for them, and J qd is the exact rate of x."""
    assert known_rows(gm) == [3, 4, 5]
    rng = np.random.default_rng(2)
    q, qd = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    assert not np.any(gm.eval("Yk", q, qd)[ROWS])
    assert not any(p["name"].startswith(("ax", "ay", "az")) for p in gm.manifest["kin_base"])
    J = gm.eval("J", q, gm.theta_k)[ROWS]
    J_wrong = gm.eval("J", q, 1.3 * gm.theta_k)[ROWS]
    assert np.array_equal(J, J_wrong)   # independent of the theta_k estimate


def test_mujoco_site_reads_the_orientation(gm, robot, monkeypatch, generated):
    """The MuJoCo plant's reading of the task (the hand site's rotation) equals the
    generated x at random states."""
    monkeypatch.setenv("RAMGEN_GENERATED", str(generated))
    from ramgen.sim.mujoco_plant import MujocoPlant
    zero = {"viscous": 0.0, "coulomb": 0.0, "bias": 0.0, "amplitude": 0.0, "frequency_hz": 1.0}
    plant = MujocoPlant(gm, 1e-3, 1, zero)
    for q in random_q(20, seed=9):
        plant.reset(q, np.zeros(7))
        x = gm.eval("x", q, gm.theta_kb)
        if np.sum(x[ROWS] ** 2) > 0.99:
            continue
        assert np.abs(plant.task_values() - x).max() <= 1e-12


def test_orientation_fields_are_checked(tmp_path):
    """A bad reference quaternion, a row selection, an unknown frame: one error naming the field."""
    text = ROBOT.read_text().replace("../../robots/panda/panda.urdf", str(ROOT / "robots/panda/panda.urdf"))
    head = text[:text.index('[[tasks]]\nname = "x2"')] + '[[tasks]]\nname = "x2"\nkind = "orientation"\n'
    for bad, field in (("reference = [0.0, 0.0, 0.0, 0.0]", "reference"),
                       ('reference = [1.0, "x", 0.0, 0.0]', "reference"),
                       ("reference = [1.0, 0.0, 0.0]", "reference"),
                       ('rows = ["x"]', "rows"),
                       ('frame = "nowhere"', "frame")):
        p = tmp_path / "bad.toml"
        p.write_text(head + bad + "\n")
        with pytest.raises(DescriptionError, match=rf"tasks\[1\]\.{field}"):
            load_robot(p)
    p.write_text(head)
    assert load_robot(p).tasks[1].params == (1.0, 0.0, 0.0, 0.0)   # default: the base frame's axes


SCENARIO = (ROOT / "tests" / "data" / "panda_two_levels.toml.in").read_text()


def test_orientation_held_at_1khz(gm, generated, tmp_path):
    """The torch tip moves 10 cm (rest to rest in 2 s) while level 2 holds the hand's
    orientation at its initial value, 1 kHz, the paper's disturbance, 50 % inertial
    parameters, 20 % wrong kinematic ones (the weld's gains, Km2 = 0.05): no divergence, and
    from 0.5 s on every orientation row within 3e-3 (a rotation of 2 asin(3e-3) = 0.34 deg)
    and their RMS within 1e-3 (measured: max 1.56e-3, RMS 5.6e-4; the tip's RMS 1.28 mm)."""
    x0 = [float(v) for v in gm.eval("x", np.array(Q0), gm.theta_kb)]
    traj = []
    for r in range(3):
        end = x0[r] + (0.1 if r == 1 else 0.0)
        traj.append(f"[[trajectory]]\npoints = [{x0[r]!r}, {x0[r]!r}, {end!r}]\ntimes = [0.0, 0.5, 2.5]")
    traj += [f"[[trajectory]]\noffset = {x0[r]!r}" for r in range(3, 6)]
    r, metrics = simulate_two_levels(gm, generated, tmp_path, Q0, traj)
    assert metrics["diverged"] is False
    e = r["xd"] - r["x"]
    after = r["t"] > 0.5
    ori, ori_rms = np.abs(e[after, 3:6]).max(), np.sqrt(np.mean(e[after, 3:6] ** 2))
    tip = np.sqrt(np.mean(np.sum(e[after, :3] ** 2, axis=1)))
    assert ori <= 3e-3, ori
    assert ori_rms <= 1e-3, ori_rms
    assert tip <= 2e-3, tip

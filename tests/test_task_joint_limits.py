"""The ``joint_limits`` task kind (ramgen/tasks/joint_limits.py) on the Panda
(tests/data/panda_joint_limits.toml: the torch tip's position, then the joint limits),
generated into a temporary folder: its value against the URDF's ranges read here, its
Jacobian against finite differences, an inactive task contributing nothing at a lower
level, MuJoCo's reading, and a closed-loop run at 1 kHz through ``ramgen simulate``.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ramgen.control.laws import known_rows
from ramgen.control.priority import Config, resolve
from ramgen.describe.load import load_robot
from ramgen.errors import DescriptionError
from ramgen.model.loader import load_model
from test_task_orientation import generate, simulate_two_levels   # the generation and the scenario run

ROOT = Path(__file__).resolve().parent.parent
ROBOT = ROOT / "tests" / "data" / "panda_joint_limits.toml"
URDF = ROOT / "robots" / "panda" / "panda.urdf"
ARM = [f"panda_joint{j}" for j in range(1, 8)]
BAND = 0.1
# scenarios/panda_weld.toml's start with joint 7 at 2.7 rad, in its upper band (2.318 ... 2.897)
Q0 = [0.314, -0.928, -0.371, -2.414, -0.061, 1.684, 2.7]


def urdf_ranges() -> np.ndarray:
    root = ET.parse(URDF).getroot()
    lim = {j.get("name"): j.find("limit") for j in root.findall("joint")}
    return np.array([[float(lim[n].get("lower")), float(lim[n].get("upper"))] for n in ARM])


def potential(q) -> float:
    """x from the URDF's ranges (numpy, independent of the task module)."""
    lo, hi = urdf_ranges().T
    w = BAND * (hi - lo)
    return float(np.sum((np.maximum(0, q - (hi - w)) / w) ** 3 + (np.maximum(0, lo + w - q) / w) ** 3))


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    return generate(ROBOT, tmp_path_factory)


@pytest.fixture(scope="module")
def gm(generated):
    return load_model("panda_joint_limits", generated)


def samples(k, seed=20261221):
    """Random states inside the ranges, a third of them with one joint in a band."""
    lo, hi = urdf_ranges().T
    rng = np.random.default_rng(seed)
    for i in range(k):
        q = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
        if i % 3 == 0:
            j = rng.integers(7)
            q[j] = rng.uniform(hi[j] - 0.099 * (hi[j] - lo[j]), hi[j]) if i % 2 else \
                rng.uniform(lo[j], lo[j] + 0.099 * (hi[j] - lo[j]))
        yield q


def test_value_follows_the_urdf_ranges(gm):
    """x against the potential of the URDF's own <limit> numbers; zero inside every safe band,
    1 at a limit; known exactly (Y_k = 0)."""
    assert known_rows(gm) == [3]
    lo, hi = urdf_ranges().T
    active = 0
    for q in samples(60):
        x = gm.eval("x", q, gm.theta_kb)[3]
        assert abs(x - potential(q)) <= 1e-12 * max(1.0, potential(q))
        active += x > 0
        assert not np.any(gm.eval("Yk", q, np.ones(7))[3])
    assert active >= 15
    q = (lo + hi) / 2
    q[2] = hi[2]
    assert gm.eval("x", q, gm.theta_kb)[3] == pytest.approx(1.0, abs=1e-14)
    assert gm.eval("x", (lo + hi) / 2, gm.theta_kb)[3] == 0.0


def test_jacobian_matches_finite_differences(gm):
    """J's row against Richardson-extrapolated central differences (h = 1e-4, the band edges
    more than 2h away: the potential is C^2, its third derivative jumps there): 1e-10
    relative to max |J|; exactly zero where no joint is in its band."""
    lo, hi = urdf_ranges().T
    w = BAND * (hi - lo)

    def fd(q, h, e):
        return (gm.eval("x", q + h * e, gm.theta_kb)[3] - gm.eval("x", q - h * e, gm.theta_kb)[3]) / (2 * h)
    worst, tested = 0.0, 0
    for q in samples(30, seed=3):
        if np.any(np.minimum(np.abs(q - (hi - w)), np.abs(q - (lo + w))) < 2e-4):
            continue
        J = gm.eval("J", q, gm.theta_k)[3]
        D = np.array([(4 * fd(q, 5e-5, e) - fd(q, 1e-4, e)) / 3 for e in np.eye(7)])
        if not np.any(J):
            assert not np.any(D)
            continue
        tested += 1
        worst = max(worst, np.abs(J - D).max() / np.abs(J).max())
    assert tested >= 5
    assert worst <= 1e-10, worst


def _qdr(J, xr, rows):
    """The Gaussian SRI resolution (ramgen.control.priority.resolve) at numbers."""
    Js, xs = ca.SX.sym("J", *J.shape), ca.SX.sym("xr", len(xr))
    g = {"lambda_max": ca.SX(0.1), "eps": ca.SX(0.04), "Delta": ca.SX(2e-3), "sigma_r": ca.SX(0.01)}
    qdr, _ = resolve(Js, xs, rows, g, Config("ram", "gaussian"))
    return np.asarray(ca.Function("qdr", [Js, xs], [qdr])(J, xr)).ravel()


def test_inactive_task_contributes_nothing_at_a_lower_level(gm):
    """Inside every safe band the row of J is exactly zero; as level 2 of two, or as the
    middle level of three (above a posture row), qdr is bit for bit that of the stack
    without it: the Gaussian SRI's A* = A^T U diag(1/(sigma^2 + lambda^2)) U^T of A = 0 is 0
    and the projector is unchanged.  Active (joint 7 in its band), the level acts."""
    rng = np.random.default_rng(4)
    q = np.array([0.314, -0.928, -0.371, -2.414, -0.061, 1.684, 1.382])
    J = gm.eval("J", q, gm.theta_k)
    assert not np.any(J[3])
    posture = np.eye(7)[[0]]
    xr = rng.uniform(-0.2, 0.2, 5)
    assert np.array_equal(_qdr(J, xr[:4], [3, 1]), _qdr(J[:3], xr[:3], [3]))
    J3 = np.vstack([J, posture])
    assert np.array_equal(_qdr(J3, xr, [3, 1, 1]), _qdr(np.vstack([J[:3], posture]), xr[[0, 1, 2, 4]], [3, 1]))
    Ja = gm.eval("J", np.array(Q0), gm.theta_k)
    assert np.abs(Ja[3]).max() > 0.1
    assert np.abs(_qdr(Ja, xr[:4], [3, 1]) - _qdr(Ja[:3], xr[:3], [3])).max() > 1e-3


def test_mujoco_reads_the_potential(gm, generated, monkeypatch):
    monkeypatch.setenv("RAMGEN_GENERATED", str(generated))
    from ramgen.sim.mujoco_plant import MujocoPlant
    zero = {"viscous": 0.0, "coulomb": 0.0, "bias": 0.0, "amplitude": 0.0, "frequency_hz": 1.0}
    plant = MujocoPlant(gm, 1e-3, 1, zero)
    for q in samples(12, seed=8):
        plant.reset(q, np.zeros(7))
        x = gm.eval("x", q, gm.theta_kb)
        assert np.abs(plant.task_values() - x).max() <= 1e-12 * max(1.0, np.abs(x).max())


def test_fields_are_checked(tmp_path):
    text = ROBOT.read_text().replace("../../robots/panda/panda.urdf", str(URDF))
    for bad, field in (("band = 0.5", "band"), ("band = 0.0", "band"), ('band = "x"', "band"),
                       ('frame = "tool"', "frame")):
        p = tmp_path / "bad.toml"
        p.write_text(text.replace("band = 0.1 ", bad + " "))
        with pytest.raises(DescriptionError, match=rf"tasks\[1\]\.{field}"):
            load_robot(p)
    t = load_robot(ROBOT).tasks[1]
    assert t.params[0] == BAND and [r[0] for r in t.params[1:]] == ARM
    # as level 1 it is refused: the exact pseudo-inverse of an inactive task's J = 0 is 0/0
    x1 = text[text.index('[[tasks]]\nname = "x1"'):text.index('[[tasks]]\nname = "x2"')]
    p.write_text(text.replace(x1, "").replace('name = "x2"', 'name = "x1"') + "\n" + x1.replace('"x1"', '"x2"'))
    with pytest.raises(DescriptionError, match=r"tasks\[0\]\.kind: joint_limits is inactive"):
        load_robot(p)
    J = np.zeros((4, 7))
    J[1:] = np.eye(7)[:3]
    assert not np.all(np.isfinite(_qdr(J, np.ones(4), [1, 3])))


def test_joint_limit_restored_at_1khz(gm, generated, tmp_path):
    """Joint 7 starts in its upper band (x2(0) = 0.29) while the torch tip holds, then moves
    5 cm: level 2 brings joint 7 back towards its safe band through level 1's null space, 1 kHz,
    the paper's disturbance, 50 % inertial and 20 % wrong kinematic parameters: no divergence,
    every joint inside its range, joint 7 never deeper in its band than at the start (but for
    1e-5 rad), x2 below 5e-4 from 1.5 s on (joint 7 at most 8 % of the band deep) and below
    x2(0)/500 at the end (measured: 3.1e-4 at 1.5 s, 2.0e-4 at 3 s; the tip's RMS 1.43 mm).  The last part
    converges slowly by design: the potential's slope vanishes with it (J ~ x^(2/3)), so the
    level's sigma falls below eps and the Gaussian SRI damps it."""
    x0 = [float(v) for v in gm.eval("x", np.array(Q0), gm.theta_kb)]
    assert 0.2 < x0[3] < 0.4
    traj = []
    for r in range(3):
        end = x0[r] + (0.05 if r == 0 else 0.0)
        traj.append(f"[[trajectory]]\npoints = [{x0[r]!r}, {x0[r]!r}, {end!r}]\ntimes = [0.0, 1.0, 2.5]")
    traj.append("[[trajectory]]\noffset = 0.0")
    r, metrics = simulate_two_levels(gm, generated, tmp_path, Q0, traj)
    assert metrics["diverged"] is False
    lo, hi = urdf_ranges().T
    assert np.all((r["q"] >= lo) & (r["q"] <= hi))
    late = r["t"] >= 1.5
    x2 = r["x"][late, 3]
    tip = np.sqrt(np.mean(np.sum((r["xd"] - r["x"])[r["t"] > 0.5, :3] ** 2, axis=1)))
    assert r["q"][:, 6].max() <= Q0[6] + 1e-5   # the first periods' transient: 1.7e-7 rad
    assert x2.max() <= 5e-4, x2.max()
    assert r["x"][-1, 3] <= r["x"][0, 3] / 500
    assert tip <= 2e-3, tip

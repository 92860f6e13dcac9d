"""benchmarks/robustness.py's draw generator: the path class's draws (no closed loop)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from ramgen.scenario.parse import load_scenario

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("robustness", ROOT / "benchmarks" / "robustness.py")
R = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(R)


@pytest.fixture(scope="module")
def base():
    return load_scenario(ROOT / "scenarios" / "paper.toml")


def test_path_draws_are_seeded_in_range_and_leave_the_other_classes_alone():
    a, b = R.draws("path", 30), R.draws("path", 30)
    for x, y in zip(a, b):
        assert all(np.array_equal(x[k], y[k]) for k in x)
    assert R.draws("path", 5)[0]["scale"] == a[0]["scale"]   # draw i does not depend on the count
    sh = np.array([d["shift"] for d in a])
    dq = np.degrees([d["dq"] for d in a])
    assert sh.shape == (30, 2) and np.abs(sh).max() <= 0.03 and dq.shape == (30, 3) and np.abs(dq).max() <= 4.0
    assert all(0.7 <= d["scale"] <= 1.2 and 0.8 <= d["speed"] <= 1.5 and 0.2 <= d["s"] <= 1.8 for d in a)
    assert all(d["tk"].shape == (6,) and d["tool"] == 1.0 for d in a)
    assert len({d["noise_seed"] for d in a}) == 30
    # the issue class's stream is its own: adding the path class changed none of its draws
    assert "shift" not in R.draws("issue", 1)[0]
    assert R.draws("issue", 1)[0]["s"] == np.random.default_rng([R.SEED, 0]).uniform(0.2, 1.8)


def test_path_is_the_papers_figure_eight_shifted_and_q0_the_papers_perturbed(base):
    gm = base.model
    for d in R.draws("path", 8):
        q0, traj, info = R.drawn_path(base, d)
        # q(0) is the paper's plus the drawn dq, whatever the path
        assert np.array_equal(q0, np.asarray(base.q0, float) + d["dq"])
        assert len(traj) == len(base.trajectory)
        for r, ((off, terms), (off0, terms0)) in enumerate(zip(traj, base.trajectory)):
            # the primary rows' centre moves by the drawn shift (|shift| <= 3 cm), the subtask's not
            assert off == pytest.approx(off0 + d["shift"][r] if r < 2 else off0, abs=1e-15)
            assert len(terms) == len(terms0)
            for (a, w, ph), (a0, w0, ph0) in zip(terms, terms0):
                if r < 2:
                    assert (a, w, ph) == pytest.approx((a0 * d["scale"], w0 * d["speed"], ph0))
                else:
                    assert (a, w, ph) == (a0, w0, ph0)
        # the start error is what the drawn path and q(0) give
        assert np.allclose(info["start_error"], R.start_of(traj) - R.task_x(gm, q0), atol=1e-15)
        assert info["offsets"] == [off for off, _ in traj]
    # the undrawn path and dq reproduce the paper's scenario
    d0 = dict(R.draws("path", 1)[0], shift=np.zeros(2), scale=1.0, speed=1.0, dq=np.zeros(3))
    q0, traj, _ = R.drawn_path(base, d0)
    assert np.array_equal(q0, np.asarray(base.q0, float))
    assert [(off, list(t)) for off, t in traj] == [(off, list(t)) for off, t in base.trajectory]


# The path class's draws with the largest peaks before the primary's damping constant and the
# kinematic law's error clamp (docs/benchmarks.md): at the start (draws 8, 191: a start error
# of 7-10 cm, 343 and 272 N m) and near the fold (99, 109, 179: sigma_min(J1) ~ 0.02 at the
# peak, 436, 243, 223 N m).  Each now stays within the class's 200 N m bound.
WORST_PATH_DRAWS = (8, 191, 99, 109, 179)


@pytest.mark.parametrize("i", WORST_PATH_DRAWS)
def test_path_class_worst_draws_stay_within_200_nm(base, i):
    from ramgen.sim.cbackend import simulate_c
    d = R.draws("path", max(WORST_PATH_DRAWS) + 1)[i]
    q0, traj, _ = R.drawn_path(base, d)
    sens = R.realistic_sensing(len(base.trajectory), base.model.n, d["noise_seed"])
    r = simulate_c(R.scenario_for(base, d, "ram", None, None, q0=q0, trajectory=traj, sensing=sens))
    m = R.run_metrics(r)
    assert not m["diverged"] and m["max_tau"] <= 200.0, (i, m["max_tau"], m["t_max_tau"])
    assert np.hypot(*m["rms_primary"]) < 5e-3, (i, m["rms_primary"])

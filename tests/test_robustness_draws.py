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


def test_path_starts_as_the_paper_does(base):
    gm = base.model
    e0 = R.start_of(base.trajectory) - R.task_x(gm, base.q0)
    assert np.abs(e0).max() > 1e-3   # the paper's path does not start at x(q(0))
    for d in R.draws("path", 8):
        q0, traj, info = R.drawn_path(base, d)
        assert np.allclose(R.start_of(traj) - R.task_x(gm, q0), e0, atol=1e-10)
        assert np.allclose(q0 - np.array(info["q_ref"]), d["dq"])
        for (off, terms), (off0, terms0) in zip(traj, base.trajectory):
            assert len(terms) == len(terms0)
            for (a, w, ph), (a0, w0, ph0) in zip(terms, terms0):
                assert (a, w, ph) == pytest.approx((a0 * d["scale"], w0 * d["speed"], ph0))
        # q_ref starts the drawn (shifted, scaled) path: x(q_ref) = its start - e0
        c = [off0 + d["shift"][r] if r < 2 else off0 for r, (off0, _) in enumerate(base.trajectory)]
        start = np.array([c[r] + sum(a * np.sin(ph) for a, _, ph in terms) for r, (_, terms) in enumerate(traj)])
        assert np.allclose(R.task_x(gm, info["q_ref"]), start - e0, atol=1e-9)

"""benchmarks/weld_robustness.py's draws and scenarios: the welding class (no closed loop)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from ramgen.scenario.parse import load_scenario

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("weld_robustness", ROOT / "benchmarks" / "weld_robustness.py")
W = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(W)


def test_weld_draws_are_seeded_and_make_the_class_s_scenarios():
    a, b = W.draws(12), W.draws(12)
    assert all(np.array_equal(x[k], y[k]) for x, y in zip(a, b) for k in x)
    assert W.draws(3)[2]["s"] == a[2]["s"]   # draw i does not depend on the count
    s = np.array([d["s"] for d in a])
    sh = np.array([d["shift"] for d in a])
    assert 0.3 <= s.min() and s.max() <= 1.7 and np.abs(sh).max() <= 0.03
    assert [d["faster"] for d in a] == [bool(i % 2) for i in range(12)]
    base = load_scenario(ROOT / "scenarios" / "panda_weld.toml")
    d = a[1]
    sc = W.scenario_for(base, d, "ram", True)
    for r in range(W.TIP_ROWS):   # the seam's way points shifted, its times 1.3 x sooner
        _, t0, v0 = base.trajectory[r]
        _, t1, v1 = sc.trajectory[r]
        assert np.allclose(v1, v0 + d["shift"][r], rtol=0, atol=1e-15) and np.allclose(t1 * 1.3, t0, rtol=1e-15)
    assert sc.trajectory[W.TIP_ROWS:] == base.trajectory[W.TIP_ROWS:]
    assert np.allclose(sc.estimates["theta_d"], d["s"] * base.model.theta_d, rtol=1e-15)
    se = sc.sensing
    assert se.vision_latency == 1 and se.velocity_cutoff_hz == 200.0 and se.encoder_counts == (65536.0,) * base.model.n
    assert W.scenario_for(base, d, "ch", False).sensing.ideal

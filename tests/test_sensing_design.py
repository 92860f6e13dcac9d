"""The gain check with the scenario's sensors: the velocity noise that rounded encoders give
through the filtered difference (predicted in closed form, checked against the sensing model's
own arithmetic), the torque noise it and the camera's put on each joint, and its verdict."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ramgen.control import gaincheck
from ramgen.scenario.parse import load_scenario
from ramgen.scenario.sensing import Sensing
from tests.conftest import ROOT


def _filtered(se: Sensing, q: np.ndarray, h: float) -> np.ndarray:
    """The sensing's filter (ramgen.scenario.sensing): v_k = a v_{k-1} + (1 - a)(q_k - q_{k-1})/h."""
    a = se.filter_coefficient(h)
    y, v = np.zeros_like(q), (q[1] - q[0]) / h
    for k in range(1, len(q)):
        v = a * v + (1 - a) * (q[k] - q[k - 1]) / h
        y[k] = v
    return y


@pytest.mark.parametrize("counts,fc,rel", [(65536.0, 200.0, 0.03), (65536.0, 100.0, 0.03), (16384.0, 300.0, 0.22)])
def test_velocity_noise_matches_the_sensing_filter(counts, fc, rel):
    """White rounding through the difference and the filter: the formula against the filter of
    rounded minus the filter of exact positions, along a motion of 0.57-1.03 rad/s, 100 000
    periods.  At 2^16 counts (6-11 counts a period) within 3 % (the std's sampling error is
    ~0.5 %).  The white model is exact on average over the fractional counts f a period moves:
    at a steady f the differenced rounding has variance f (1 - f) d^2, at most d^2/4 against the
    model's d^2/6, so its std is off by at most 1.22x (2^14 counts, 1.5-2.7 counts a period:
    measured 7 % above it at 300 Hz)."""
    h, K = 1e-3, 100_000
    se = Sensing(encoder_counts=(counts,), velocity_cutoff_hz=fc)
    t = np.arange(K) * h
    q = 0.1 * np.sin(2 * np.pi * 0.37 * t) + 0.8 * t + 0.123
    e = _filtered(se, se.quantize(q), h) - _filtered(se, q, h)
    predicted = gaincheck.velocity_noise(se, h, 1)[0]
    assert e[100:].std() == pytest.approx(predicted, rel=rel)
    # the exact velocity (no cutoff) and ideal encoders give none
    assert gaincheck.velocity_noise(Sensing(encoder_counts=(counts,)), h, 1)[0] == 0.0
    assert gaincheck.velocity_noise(Sensing(velocity_cutoff_hz=fc), h, 1)[0] == 0.0


def _weld(counts):
    sc = load_scenario(ROOT / "scenarios" / "panda_weld.toml")
    n, m = sc.model.n, sc.model.m
    se = Sensing(vision_noise=(3e-4,) * m, vision_latency=1, encoder_counts=(counts,) * n, velocity_cutoff_hz=200.0)
    return dataclasses.replace(sc, sensing=se)


def test_the_torque_noise_each_joint_receives_is_predicted_and_judged():
    """2^16 counts, a 200 Hz filter, 0.3 mm camera noise on the welding arm: 3 sigma of the
    predicted torque noise at most 10 % of a joint's limit (measured 3.1 %); 2^10 counts: 64x the
    velocity noise, warned about, the encoders named.  Ideal sensing: no such finding."""
    sc = _weld(65536.0)
    P = gaincheck.path_samples(sc)
    f = gaincheck.check(sc, P, loops=("sensor noise",))[0]
    assert f.severity == "ok" and 0.005 < f.value < gaincheck.NOISE_SHARE
    enc, cam, _, _ = gaincheck.torque_noise(sc, P, sc.gains)
    coarse = _weld(1024.0)
    enc2, cam2, _, _ = gaincheck.torque_noise(coarse, P, coarse.gains)
    assert np.max(np.abs(enc2 / enc - 64)) < 1e-9 * 64 and np.array_equal(cam, cam2)
    f2 = gaincheck.check(coarse, P, loops=("sensor noise",))[0]
    assert f2.severity == "warn" and f2.value > gaincheck.NOISE_SHARE
    assert "finer encoders" in f2.message("weld") and "the larger: the encoders" in f2.message("weld")
    ideal = load_scenario(ROOT / "scenarios" / "panda_weld.toml")
    assert not gaincheck.check(ideal, P, loops=("sensor noise",))


def test_the_step_estimator_cutoff_is_designed_for_the_joint_loop(tmp_path):
    """velocity_filter = "step" without a cutoff: f_v = f_J / tan 10 deg, f_J the joint loop's
    fastest mode along the path (the filter's lag there 10 deg), capped at 0.4/h; listed with the
    derived gains; designed again for another rate.  The welding arm: f_J 24.8 Hz, f_v 141 Hz
    (measured with it: tip RMS 0.84 mm, no period clipped, sensed loop 0.90, torque noise 2.5 %
    of a limit)."""
    import math
    text = (ROOT / "scenarios" / "panda_weld.toml").read_text()
    path = tmp_path / "weld_step.toml"
    path.write_text(text + '\n[sensing]\nencoder_counts = 65536\nvelocity_filter = "step"\n')
    sc = load_scenario(path)
    assert "f_v" in sc.derived and sc.sensing.velocity_in_step
    P = gaincheck.path_samples(sc)
    f_J = gaincheck.joint_loop_frequency(P, sc.gains, sc.estimates["D"], sc.model.n)
    assert 15.0 < f_J < 40.0
    f_v = sc.sensing.step_cutoff_hz
    assert math.degrees(math.atan(f_J / f_v)) == pytest.approx(gaincheck.PHASE_V, rel=1e-12)
    slow = sc.with_overrides(rate=100.0)
    assert slow.sensing.step_cutoff_hz == pytest.approx(0.4 * 100.0)
    from ramgen.sim.simulate import gains_vector
    from ramgen.control.layouts import gains_layout
    GL = gains_layout(sc.model, sc.options)
    assert gains_vector(sc)[GL.slice("f_v")][0] == f_v


def test_rho_dk_is_designed_narrower_with_noisy_sensors():
    """The coupling estimate's ball: 0.4 with ideal sensing, 0.1 with encoders or camera noise
    (on the welding arm 0.4 and 0.2 let the noise-driven drift turn a wrist mode unstable within
    10-20 s; 0.1 and 0.02 not: docs/gaincheck.md)."""
    ideal = load_scenario(ROOT / "scenarios" / "panda_weld.toml")
    assert gaincheck.derive_gains(ideal, ["rho_dk"])["rho_dk"].item() == 0.4
    assert gaincheck.derive_gains(_weld(65536.0), ["rho_dk"])["rho_dk"].item() == gaincheck.RHO_DK_NOISY == 0.1

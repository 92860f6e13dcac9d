"""The welding scenario (scenarios/panda_weld.toml): the Panda with an unknown torch, three
priority levels, an algorithmic singularity between levels 2 and 3, at 1 kHz."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ramgen.sim.cbackend import simulate_c
from ramgen.scenario.parse import load_scenario
from ramgen.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
WELD = ROOT / "scenarios/panda_weld.toml"


@pytest.fixture(scope="module")
def weld():
    return load_scenario(WELD)


@pytest.fixture(scope="module")
def run_c(weld):
    return simulate_c(weld)


def test_c_controller_equals_casadi_on_the_weld_run(weld, run_c):
    """The whole 10 s run (the CasADi backend evaluates the Panda's structured step in ~1 ms):
    same kernels, the closed loops agree to round-off at every period (measured: bit for bit)."""
    rp = simulate(weld, progress=False)
    assert len(rp.t) == len(run_c.t)
    assert np.max(np.abs(run_c.tau - rp.tau)) <= 1e-9
    assert np.max(np.abs(run_c.q - rp.q)) <= 1e-9


def test_weld_run_holds(weld, run_c):
    r = run_c
    assert not r.diverged
    lim = weld.tau_limit_vector
    assert np.all(np.nanmax(np.abs(r.tau), axis=0) <= lim + 1e-9)
    sigma3 = r.diag["sigma"][:, 1]
    eps = float(weld.gains["eps"][0, 0])
    window = sigma3 < eps
    # the seam's first leg brings the elbow to the top of its swivel circle: level 3 meets
    # an algorithmic singularity (computed here from the run, not typed in)
    assert window.any() and sigma3.min() < 0.25 * eps
    e = r.xd - r.x
    after = (r.t > 1.0) & ~window
    tip = np.sqrt(np.mean(np.sum(e[after, :3] ** 2, axis=1)))
    assert tip <= 2e-3, tip
    # the axis rows are the x, y components of a unit vector: small errors are angles [rad]
    axis = np.degrees(np.sqrt(np.mean(np.sum(e[after, 3:5] ** 2, axis=1))))
    assert axis <= 1.0, axis


def test_weld_run_on_mujoco_agrees(weld, run_c):
    """The same closed loop on the independent engine (robot written as MJCF from the URDF,
    the torch a welded body): both RK4 at the same sub-step, so the runs agree to round-off
    amplified by the loop (measured 1e-13 rad)."""
    from ramgen.sim.mujoco_plant import simulate_mujoco
    rm = simulate_mujoco(weld.with_overrides(engine="mujoco"), progress=False, backend="c")
    assert not rm.diverged
    assert np.max(np.abs(rm.q - run_c.q)) <= 1e-8
    assert np.max(np.abs(rm.tau - run_c.tau)) <= 1e-6


def test_panda_example_matches_the_c_backend(run_c, tmp_path):
    """examples/panda_weld: gains and estimates from panda_gains.h, the seam in C; its
    torques equal the closed loop of the C backend (same kernels; the seam's arithmetic
    written out in C agrees to round-off, measured 6e-13 N m over the 10 s run)."""
    import shutil
    import subprocess
    if shutil.which("make") is None or shutil.which("cc") is None:
        pytest.skip("make or cc missing")
    b = subprocess.run(["make", "-C", str(ROOT / "examples" / "panda_weld"), f"BUILD={tmp_path}"],
                       capture_output=True, text=True)
    assert b.returncode == 0, b.stderr[-2000:]
    out = tmp_path / "tau.txt"
    r = subprocess.run([str(tmp_path / "panda_weld"), "--duration", "2", "--tau", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    tau = np.loadtxt(out)
    assert tau.shape == (2000, 7)
    assert np.max(np.abs(tau - run_c.tau[:2000])) <= 1e-9


def test_weld_holds_with_derived_default_gains():
    """The welding scenario with no [gains] at all: every gain derived from the Panda's inertia
    along the seam and the rate (ramgen.control.gaincheck.derive_gains; Km_i per level); the check
    passes and the run holds at 1 kHz (measured: tip RMS 0.45, 0.45, 0.47 mm after 1 s; 0.48, 0.49,
    0.53 before the lower levels were capped)."""
    import tomllib
    from ramgen.control import gaincheck
    from ramgen.scenario.parse import scenario_from_dict
    d = tomllib.loads(WELD.read_text())
    d["gains"] = {}
    sc = scenario_from_dict(d, "<weld, derived gains>")
    assert {"Kp", "Km1", "Km2", "Km3"} <= set(sc.derived)
    # the lower levels' feedback in joint space at most LOWER_SHARE of the primary's (the elbow's
    # 37 kg apparent mass had given Km3 = 4.98, 0.93 of it): here both lower levels sit at the cap
    P = gaincheck.path_samples(sc)
    fb = [np.mean([np.linalg.norm(J[a:b].T @ np.atleast_2d(sc.gains[k]) @ J[a:b], 2) for J in P.J])
          for k, (a, b) in (("Km1", (0, 3)), ("Km2", (3, 5)), ("Km3", (5, 6)))]
    assert fb[1] / fb[0] == pytest.approx(gaincheck.LOWER_SHARE, rel=1e-9)
    assert fb[2] / fb[0] == pytest.approx(gaincheck.LOWER_SHARE, rel=1e-9)
    refused, _ = gaincheck.problems(gaincheck.check(sc, P))
    assert not refused
    r = simulate_c(sc)
    assert not r.diverged
    assert np.all(np.nanmax(np.abs(r.tau), axis=0) <= sc.tau_limit_vector + 1e-9)
    e = r.xd - r.x
    after = r.t > 1.0
    assert np.sqrt(np.mean(np.sum(e[after, :3] ** 2, axis=1))) <= 2e-3


ENCODERS = dict(vision_noise=3e-4, vision_latency=1, encoder_counts=65536.0, velocity_cutoff_hz=200.0)


def _sensed_scenario(weld, duration, **gains):
    """The weld scenario with realistic sensing (0.3 mm camera noise, one period of latency,
    2^16-count encoders, q' from a 200 Hz filtered difference), the seam's end held after 10 s."""
    import dataclasses
    from ramgen.scenario.sensing import Sensing
    n, m = weld.model.n, weld.model.m
    se = Sensing(vision_noise=(ENCODERS["vision_noise"],) * m, vision_latency=ENCODERS["vision_latency"],
                 encoder_counts=(ENCODERS["encoder_counts"],) * n, velocity_cutoff_hz=ENCODERS["velocity_cutoff_hz"])
    g = {**weld.gains, **{k: np.array([[v]]) for k, v in gains.items()}}
    return dataclasses.replace(weld, sensing=se, duration=duration, gains=g)


def _sensed(weld, duration, **gains):
    return simulate_c(_sensed_scenario(weld, duration, **gains))


def _wrist_hf(r, t0, t1):
    """RMS of joint 7's velocity above ~50 Hz (its change over 3 periods) on [t0, t1)."""
    from ramgen.sim.loopmap import high_frequency
    return float(high_frequency(r, t0, t1)[6])


def _clipped(weld, r, t0, t1):
    mk = (r.t >= t0) & (r.t < t1)
    return float(np.mean(np.any(np.abs(r.tau[mk]) >= weld.tau_limit_vector * (1 - 1e-12), axis=1)))


def test_weld_with_encoders_stays_free_of_the_wrist_oscillation(weld):
    """With encoders the coupling estimate drifts with the velocity noise (its regressor and
    s_q carry the same noise); within rho_dk = 0.4 of the product estimate that drift drives a
    ~250 Hz wrist oscillation at the 12 N m limits (measured with the shipped L_dk = 0.6: 40 % of
    [20, 30] s clipped, 65 % of every 10 s after).  The shipped rho_dk = 0.1: over 60 s (the end
    held from 10 s) no period clipped, the tip RMS on [1, 10] s at most 1.2 mm (measured
    0.86 mm), joint 7's torque small after 20 s (measured max 0.50 N m) and the wrist's velocity
    content above ~50 Hz falling, not growing (measured 0.049, 0.035, 0.026, 0.022, 0.018,
    0.020 rad/s per 10 s)."""
    r = _sensed(weld, 60.0)
    assert not r.diverged
    assert _clipped(weld, r, 0.0, 60.0) == 0.0
    mk = (r.t >= 1.0) & (r.t <= 10.0)
    tip = np.sqrt(np.mean(np.sum((r.xd - r.x)[mk, :3] ** 2, axis=1)))
    assert tip <= 1.2e-3, tip
    late = r.t >= 20.0
    assert np.max(np.abs(r.tau[late, 6])) < 3.0
    hf = [_wrist_hf(r, a, a + 10.0) for a in range(0, 60, 10)]
    assert max(hf[2:]) <= hf[1] and hf[-1] <= 0.6 * hf[0], hf
    # the same run with rho_dk = 0.4 falls into the oscillation (the check that the test sees it)
    bad = _sensed(weld, 30.0, rho_dk=0.4)
    assert _clipped(weld, bad, 25.0, 30.0) > 0.3
    assert _wrist_hf(bad, 20.0, 30.0) > 10 * hf[2]


def test_the_sensed_loop_check_sees_the_wrist_mode(weld):
    """The closed loop with the sensing's dynamics, linearized along the run with its noise and
    10 s more with the seam's end held (ramgen.sim.loopmap): with rho_dk = 0.4 the ~220 Hz wrist
    mode passes 1 in the hold and the run's wrist velocity content above ~50 Hz grows there
    (measured: 1.076 at 18.5 s, joint 7's content 1.35x from the hold's first half to its second;
    that loop clips 40 % of [20, 30] s): refused; the shipped gains hold (measured 0.889, 1.01x;
    over 60 s no period clipped).  The ideal-sensing loops see neither."""
    from ramgen.control import gaincheck
    from ramgen.sim.loopmap import jacobian_function, sensed_loop
    good, bad = _sensed_scenario(weld, 10.0), _sensed_scenario(weld, 10.0, rho_dk=0.4)
    assert not gaincheck.problems(gaincheck.check(bad))[0]     # blind to it
    jac = jacobian_function(good)                              # the same dynamics, other gains
    fb = sensed_loop(bad, jac=jac).finding()
    fg = sensed_loop(good, jac=jac).finding()
    assert fb.severity == "refuse" and fb.value > 1.05, fb.value
    assert fg.severity != "refuse" and fg.value < 0.97, fg.value
    assert 150 <= float(fb.note) <= 350                         # the wrist mode's frequency [Hz]
    assert fb.t_worst >= 15.0 and ": unstable" in fb.message("weld") and fb.extra["growth"] > 1.2
    assert fg.extra["growth"] < 1.2 and ": unstable" not in fg.message("weld")


def test_v_max_is_designed_within_the_joint_velocity_limits(weld):
    """The lower levels' contributions (each bounded by v_max) against the slowest joint's
    velocity limit (the Panda's 2.175 rad/s): the designer takes half of it, the check warns
    when the two lower levels together may ask more (measured on 100 shifted, faster seams:
    v_max = 2.5 crossed a velocity limit in 12, 1.0 in none)."""
    import dataclasses
    from ramgen.control import gaincheck
    assert gaincheck.slowest_joint(weld) == pytest.approx(2.175)
    d = gaincheck.derive_gains(weld, ["v_max"])
    assert d["v_max"].item() == pytest.approx(0.5 * 2.175)
    for v, sev in ((2.5, "warn"), (1.0, "ok")):
        sc = dataclasses.replace(weld, gains={**weld.gains, "v_max": np.array([[v]])})
        f = gaincheck.check(sc, loops=("joint velocity",))[0]
        assert f.severity == sev and f.bound == pytest.approx(2.175 / 2)
    assert "v_max <= 1.087" in f.message("weld").replace(f"{f.bound:.4g}", "1.087")

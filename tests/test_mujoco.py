"""The MuJoCo plant: MJCF model against the generated model, open-loop and closed-loop
agreement with the built-in RK4 plant, the scenario field and the CLI option.

Tolerances, and why:

* Model quantities (M by ``mj_fullM``, ``qfrc_bias`` = C qdot + g, gravity, task values
  from the sites): 1e-12 relative.  Both evaluate the same rigid bodies in double
  precision along different routes (MuJoCo's composite-rigid-body and RNE over its own
  body tree, which merges the welded bodies itself, against the generated expressions);
  the difference is round-off (measured <= 2e-15).
* Open loop (one torque sequence, 1000 periods): 1e-9.  Both plants are classical RK4 at
  the same step with the torque held over the period and the disturbance evaluated at each
  stage's time and velocity, so they integrate the same ODE with the same method; what is
  left is the round-off of the two forward-dynamics routes (MuJoCo's sparse L^T D L
  factorization of M against the generated solve) carried along the trajectory (measured
  <= 1e-15 on the paper arm).
* Closed loop (the paper scenario, 10 s at 1 kHz): q within 1e-9 rad, tau within 1e-8 N m,
  every metric within 1e-8 relative.  The adaptive loop feeds the plant's round-off back
  through the controller; measured 5e-15 rad and 5e-12 N m.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ramgen.sim.cbackend import simulate_c
from ramgen.report.metrics import compute_metrics
from ramgen.sim.mjcf import robot_mjcf
from ramgen.model.loader import load_model
from ramgen.sim.mujoco_plant import MujocoPlant, metric_differences, open_loop_difference, simulate_mujoco
from ramgen.sim.plant import plant_layout
from ramgen.scenario.parse import load_scenario, scenario_from_dict
from ramgen.sim.simulate import plant_vector, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
ROBOTS = ("paper_arm", "planar2", "planar4", "planar5", "panda")
NO_DISTURBANCE = {"viscous": 0.0, "coulomb": 0.0, "bias": 0.0, "amplitude": 0.0, "frequency_hz": 0.0}


def _mj(gm, substep=1e-4, **kw):
    m = mujoco.MjModel.from_xml_string(robot_mjcf(gm, substep, **kw))
    return m, mujoco.MjData(m)


@pytest.mark.parametrize("name", ROBOTS)
def test_mjcf_has_only_what_the_derivation_uses(name):
    gm = load_model(name)
    m, _ = _mj(gm, 2.5e-4)
    assert (m.nq, m.nv, m.nu) == (gm.n, gm.n, gm.n)
    assert m.ngeom == 0   # no visuals, no collision geometry: no contacts
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and m.opt.timestep == 2.5e-4
    for field in ("dof_damping", "dof_armature", "dof_frictionloss", "jnt_stiffness"):
        assert not getattr(m, field).any(), field
    assert not m.jnt_limited.any() and not m.actuator_ctrllimited.any()
    g = list(gm.manifest["gravity"]) + ([0.0] if len(gm.manifest["gravity"]) == 2 else [])
    assert m.opt.gravity.tolist() == g
    assert m.actuator_gear[:, 0].tolist() == [1.0] * gm.n


@pytest.mark.parametrize("name", ROBOTS)
def test_mujoco_model_equals_the_generated_model(name):
    """mj_fullM vs M, qfrc_bias vs C qdot + g, qfrc_bias at rest vs g, site task values vs
    the generated task maps: 200 random states, 1e-12 relative."""
    gm = load_model(name)
    plant = MujocoPlant(gm, 1e-3, 1, {k: (np.zeros(gm.n) if k != "frequency_hz" else 0.0) for k in NO_DISTURBANCE})
    m, d = plant.model, plant.data
    rng = np.random.default_rng(8)
    M = np.zeros((gm.n, gm.n))
    worst = dict(M=0.0, nle=0.0, g=0.0, x=0.0)
    for _ in range(200):
        q, qd = rng.uniform(-np.pi, np.pi, gm.n), rng.uniform(-3, 3, gm.n)
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        Mg = gm.eval("M", q, gm.theta_d)
        nle = gm.eval("C", q, qd, gm.theta_d) @ qd + gm.eval("g", q, gm.theta_d).ravel()   # C qdot + g
        worst["M"] = max(worst["M"], np.abs(M - Mg).max() / np.abs(Mg).max())
        worst["nle"] = max(worst["nle"], np.abs(d.qfrc_bias - nle).max() / max(1.0, np.abs(nle).max()))
        x = gm.eval("x", q, gm.theta_kb).ravel()
        worst["x"] = max(worst["x"], np.abs(plant.task_values() - x).max() / max(1.0, np.abs(x).max()))
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        g = gm.eval("g", q, gm.theta_d).ravel()
        worst["g"] = max(worst["g"], np.abs(d.qfrc_bias - g).max() / max(1.0, np.abs(g).max()))
    assert max(worst.values()) < 1e-12, worst


def test_open_loop_paper_arm_with_disturbance_and_limits(scenario):
    """The paper scenario's plant (eq. 69 disturbance, 10 RK4 steps per period) under a random
    torque sequence that also exceeds the actuator limits (clipped by MuJoCo's ctrlrange)."""
    gm = scenario.model
    rng = np.random.default_rng(3)
    taus = rng.uniform(-12, 12, (1000, gm.n))
    limits = np.array([8.0, 5.0, 2.0])
    eq, ev, q, qd = open_loop_difference(gm, scenario.h, scenario.substeps, scenario.disturbance, taus,
                                         scenario.q0, scenario.qd0, tau_limit=limits)
    assert eq < 1e-9 and ev < 1e-9, (eq, ev)
    assert np.abs(qd).max() > 1.0   # the arm moved


def test_open_loop_panda_under_gravity():
    """The Panda with its torch under gravity, from a random pose at a random velocity, under
    random torques and a per-joint disturbance of eq. 69 (the built-in plant of
    generated/panda, 2 RK4 steps per 1 ms period)."""
    gm = load_model("panda")
    rng = np.random.default_rng(11)
    dist = dict(zip(("viscous", "coulomb", "bias", "amplitude"), rng.uniform(0, 1, (4, 7))), frequency_hz=2.0)
    q0, qd0 = rng.uniform(-1.5, 1.5, 7), rng.uniform(-0.5, 0.5, 7)
    eq, ev, q, qd = open_loop_difference(gm, 1e-3, 2, dist, rng.uniform(-4, 4, (400, 7)), q0, qd0)
    assert eq < 1e-9 and ev < 1e-9, (eq, ev)
    assert np.abs(q - q0).max() > 0.05


def test_open_loop_true_tool(scenario):
    """[plant.tool]: a heavier, longer-reaching tool than the robot file's (the same COM
    angle): MuJoCo's bodies from the physical values against the built-in plant's
    theta_d and theta_kb from ramgen.model.physical."""
    text = PAPER.read_text().replace("vision_every = 1 ", "vision_every = 1\ntool = { inertia = 0.09, length = 0.26 } ")
    import tomllib
    sc = scenario_from_dict(tomllib.loads(text), "tool.toml")
    assert sc.tool
    rng = np.random.default_rng(5)
    taus = rng.uniform(-5, 5, (500, 3))
    eq, ev, *_ = open_loop_difference(sc.model, sc.h, sc.substeps, sc.disturbance, taus, sc.q0, sc.qd0,
                                      tool=sc.tool, pp=plant_vector(sc))
    assert eq < 1e-9 and ev < 1e-9, (eq, ev)
    plant = MujocoPlant.for_scenario(sc)
    plant.reset(sc.q0, sc.qd0)
    x = sc.model.eval("x", sc.q0, plant_vector(sc)[plant_layout(sc.model).slice("theta_kb")]).ravel()
    assert np.abs(plant.task_values() - x).max() < 1e-12


@pytest.fixture(scope="module")
def paper_runs(scenario):
    """The paper scenario, 10 s at 1 kHz, default law: built-in plant and MuJoCo plant."""
    return simulate_c(scenario), simulate_mujoco(scenario, progress=False)


def test_closed_loop_paper_scenario_agrees(paper_runs):
    rb, rm = paper_runs
    assert not rb.diverged and not rm.diverged
    assert rm.meta["plant"] == "mujoco" and len(rm.t) == len(rb.t) == 10000
    assert np.abs(rm.q - rb.q).max() < 1e-9
    assert np.abs(rm.qd - rb.qd).max() < 1e-8
    assert np.abs(rm.tau - rb.tau).max() < 1e-8
    assert np.abs(rm.x - rb.x).max() < 1e-9
    for key in ("theta_d", "theta_k"):
        assert np.abs(rm.state[key] - rb.state[key]).max() < 1e-8
    diff = metric_differences(compute_metrics(rb), compute_metrics(rm))
    assert len(diff) > 20 and max(diff.values()) <= 1e-8, max(diff.items(), key=lambda kv: kv[1])


def test_closed_loop_c_controller_and_sensing(scenario):
    """The C step on the MuJoCo plant equals the CasADi step on it, and the sensing model
    (noise, latency, a slower camera, quantized encoders, filtered velocity) is the
    built-in loop's: 0.5 s against the built-in plant."""
    import dataclasses
    from ramgen.scenario.sensing import Sensing
    se = Sensing(vision_noise=(1e-3, 1e-3, 1e-4), vision_latency=3, encoder_counts=(2 ** 16,) * 3,
                 velocity_cutoff_hz=200.0, seed=2)
    sc = dataclasses.replace(scenario.with_overrides(duration=0.5), sensing=se, vision_every=2)
    rb = simulate(sc, progress=False)
    rm = simulate_mujoco(sc, progress=False)
    rc = simulate_mujoco(sc, progress=False, backend="c")
    assert np.abs(rm.tau - rb.tau).max() < 1e-9 and np.abs(rm.q - rb.q).max() < 1e-10
    assert np.abs(rc.tau - rm.tau).max() < 1e-9
    assert np.abs(rm.tau - simulate(scenario.with_overrides(duration=0.5), progress=False).tau).max() > 1e-6


def test_closed_loop_with_actuator_limits(scenario):
    """[limits] torque below the run's peak torques: MuJoCo's ctrlrange clips as the built-in
    plant does (0.6 s, the joints saturate)."""
    import dataclasses
    short = scenario.with_overrides(duration=0.6)
    peak = np.abs(simulate(short, progress=False).tau).max(axis=0)
    sc = dataclasses.replace(short, tau_limit=0.6 * peak)
    rb, rm = simulate(sc, progress=False), simulate_mujoco(sc, progress=False)
    assert not rb.diverged and not rm.diverged
    assert min(compute_metrics(rm)["saturation_time_s"]) > 0   # every joint spent time at its limit
    # the runs agree to round-off through the first saturated periods; later a discrete
    # decision (clip, anti-windup freeze) can fall on a round-off tie and the runs part
    # (measured with the default law's gains: at period 214 of 600, by ~1 N m)
    dtau = np.abs(rm.tau - rb.tau).max(axis=1)
    k = int(np.argmax(dtau > 1e-9)) if (dtau > 1e-9).any() else len(dtau)
    sat = np.flatnonzero(np.asarray(rb.diag["saturated"]).ravel() > 0.5)
    assert sat.size and sat[0] + 50 < k, (sat[:1], k)
    assert np.abs(rm.q[:k] - rb.q[:k]).max() < 1e-10


def test_mujoco_refuses_a_bare_theta_d(scenario):
    import dataclasses
    from ramgen.errors import DescriptionError
    sc = dataclasses.replace(scenario, plant_theta_d=scenario.model.theta_d * 1.1)
    with pytest.raises(DescriptionError, match="plant.engine"):
        MujocoPlant.for_scenario(sc)


def ramgen(*args):
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_cli_plant_mujoco(tmp_path):
    out = tmp_path / "mj"
    text = PAPER.read_text().replace("substep = 1e-4 ", 'engine = "mujoco"\nsubstep = 1e-4 ')
    f = tmp_path / "mj.toml"
    f.write_text(text)
    assert load_scenario(f).engine == "mujoco"
    p = ramgen("simulate", "--scenario", f, "--duration", "0.2", "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    p2 = ramgen("simulate", "--plant", "mujoco", "--backend", "c", "--duration", "0.2", "--out", tmp_path / "c",
                "--no-progress")
    assert p2.returncode == 0, p2.stderr
    a, b = np.load(out / "results.npz"), np.load(tmp_path / "c" / "results.npz")
    assert np.array_equal(a["tau"], b["tau"]) or np.abs(a["tau"] - b["tau"]).max() < 1e-9
    m = json.loads((out / "metrics.json").read_text())
    assert m["scheme"] == "ram" and m["plant"] == "mujoco"
    p3 = ramgen("compare", "--plant", "mujoco", "--duration", "0.1", "--out", tmp_path / "cmp", "--no-progress")
    assert p3.returncode == 0, p3.stderr
    assert json.loads((tmp_path / "cmp" / "ch_metrics.json").read_text())["plant"] == "mujoco"


@pytest.mark.parametrize("args, field", [
    (("--plant", "bullet"), "--plant"),
    (("--scenario", "BAD"), "plant.engine"),
])
def test_unknown_engine_one_line_exit_2(tmp_path, args, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace("substep = 1e-4 ", 'engine = "bullet"\nsubstep = 1e-4 '))
    args = tuple(bad if a == "BAD" else a for a in args)
    out = tmp_path / "out"
    p = ramgen("simulate", *args, "--duration", "0.1", "--out", out, "--no-progress")
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "bullet" in lines[0] and "mujoco" in lines[0], p.stderr
    assert "Traceback" not in p.stderr and not out.exists()


def test_sweep_refuses_the_mujoco_engine(tmp_path):
    f = tmp_path / "mj.toml"
    f.write_text(PAPER.read_text().replace("substep = 1e-4 ", 'engine = "mujoco"\nsubstep = 1e-4 '))
    p = ramgen("sweep", f, "--samples", "1", "--out", tmp_path / "sw")
    assert p.returncode == 2 and "plant.engine" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_divergence_is_reported_as_on_the_builtin_plant(scenario, tmp_path, monkeypatch):
    """|tau| beyond [limits] tau_max stops both runs at the same period; a state MuJoCo
    would reset (non-finite or huge) is a divergence, not a silent restart."""
    import dataclasses
    short = scenario.with_overrides(duration=0.5)
    cap = 0.5 * np.abs(simulate(short, progress=False).tau).max()
    sc = dataclasses.replace(short, tau_max=cap)
    rb, rm = simulate(sc, progress=False), simulate_mujoco(sc, progress=False)
    assert rb.diverged and rm.diverged and rm.diverged_at == rb.diverged_at < 0.5
    assert rm.divergence_reason == rb.divergence_reason == f"|tau| > {cap:g} N m"
    assert len(rm.t) == len(rb.t) and np.array_equal(np.isnan(rm.tau), np.isnan(rb.tau))
    monkeypatch.chdir(tmp_path)
    plant = MujocoPlant.for_scenario(scenario)
    plant.reset([1e20, 0.0, 0.0], np.zeros(3))
    with plant.active():
        assert not plant.advance(np.zeros(3), 0.0)
    assert "QPOS" in plant.last_warning
    assert not list(tmp_path.iterdir())   # MuJoCo's warning went to the plant, not to MUJOCO_LOG.TXT


def test_c_step_status_becomes_a_nonfinite_torque(scenario):
    """The C step refuses a NaN input (status 1, tau = 0): on the MuJoCo plant that is a
    non-finite torque, a divergence, as in the built-in C loop."""
    from ramgen.control.layouts import input_layout
    from ramgen.sim.mujoco_plant import c_controller
    from ramgen.sim.simulate import gains_vector, initial_state
    st0 = initial_state(scenario)
    inputs = np.zeros(input_layout(scenario.model).size)
    inputs[1] = np.nan
    st, tau, _ = c_controller(scenario)(st0, inputs, gains_vector(scenario))
    assert np.isnan(tau).all() and np.array_equal(st, st0)

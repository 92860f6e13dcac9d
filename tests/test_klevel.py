"""Three priority levels on a robot: robots/planar5.toml (tip position, a squared distance, a
joint posture) generated, simulated and tracking in closed loop at 1 kHz, and its planar
``joint`` task (x = q_j, J a unit row, Y_k = 0) against finite differences."""
from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, state_layout
from ramgen.control.resolution import Resolution, reference_rate
from ramgen.model.loader import load_model
from ramgen.scenario.parse import load_scenario
from ramgen.sim.simulate import gains_vector, simulate

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def gm5():
    return load_model("planar5")


@pytest.fixture(scope="module")
def sc5(gm5):
    return load_scenario(ROOT / "scenarios/planar5.toml", model=gm5)


def test_joint_task_rows(gm5):
    """x3 = q5 exactly; its J row is e5 and its Y_k row zero; the other rows keep
    Y_k theta_k = J qd; every row of J matches central differences of x."""
    rng = np.random.default_rng(51)
    h = 1e-6
    row = next(t["row"] for t in gm5.tasks if t["kind"] == "joint")
    for _ in range(50):
        q, qd = rng.uniform(-np.pi, np.pi, 5), rng.normal(0, 1, 5)
        x = np.asarray(gm5.f("x")(q, gm5.theta_kb)).ravel()
        J = np.asarray(gm5.f("J")(q, gm5.theta_k))
        Yk = np.asarray(gm5.f("Yk")(q, qd))
        assert x[row] == q[4]
        assert np.array_equal(J[row], np.eye(5)[4]) and not Yk[row].any()
        other = [r for r in range(gm5.m) if r != row]
        ref = J[other] @ qd
        assert np.abs(Yk[other] @ gm5.theta_k - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())
        fd = np.column_stack([(np.asarray(gm5.f("x")(q + h * e, gm5.theta_kb))
                               - np.asarray(gm5.f("x")(q - h * e, gm5.theta_kb))).ravel() / (2 * h)
                              for e in np.eye(5)])
        assert np.abs(J - fd).max() < 1e-8     # central differences: O(h^2) + rounding/h


def test_layouts_are_per_level(gm5):
    opts = LawOptions("ram", "default")
    GL, SL, DL = gains_layout(gm5, opts), state_layout(gm5, opts), diag_layout(gm5)
    assert [b.name for b in GL.blocks if b.name.startswith("Km")] == ["Km1", "Km2", "Km3"]
    assert GL.by_name["Km1"].rows == 2 and "sigma_r" in GL
    assert (SL.by_name["v_f"].rows, SL.by_name["v_f"].cols) == (5, 2) and SL.by_name["regime"].rows == 2
    assert all(DL.by_name[k].rows == 2 for k in ("sigma", "damping", "mu", "gain", "lower_norm"))
    # C-H: its own DLS per level, the primary task gain only
    assert [b.name for b in gains_layout(gm5, LawOptions("ch")).blocks if b.name.startswith("Km")] == ["Km1"]
    manifest = json.loads((ROOT / "generated/planar5/manifest.json").read_text())
    assert not manifest.get("controllers_unsupported") and {"ram_default", "ram_paper", "ch"} <= set(
        manifest["controllers"])


def test_priority_on_the_robot(gm5, sc5):
    """On random states of planar5 (the generated J): level 1 met exactly whatever the
    filter states hold, level 2 independent of level 3's filter state."""
    opts = sc5.options
    GL = gains_layout(gm5, opts)
    zg = ca.SX.sym("g", GL.size)
    g = GL.unpack(zg)
    q, th, x, xd, xv = (ca.SX.sym(k, s) for k, s in (("q", 5), ("th", len(gm5.theta_k)), ("x", 4), ("xd", 4),
                                                      ("xv", 4)))
    vf = ca.SX.sym("vf", 5, 2)
    qdr, info = Resolution(gm5, opts, g)(q, th, x, xd, xv, vf)
    xr = reference_rate(xd - x, xv, g, 2, opts)
    F = ca.Function("r", [q, th, x, xd, xv, vf, zg], [qdr, xr, gm5.f("J")(q, th), info["sigma"]])
    gv = gains_vector(sc5)
    rng = np.random.default_rng(52)
    for _ in range(200):
        qv = rng.uniform(-np.pi, np.pi, 5)
        thv = gm5.theta_k * rng.uniform(0.7, 1.3, len(gm5.theta_k))
        xm = np.asarray(gm5.f("x")(qv, gm5.theta_kb)).ravel()
        args = [qv, thv, xm, xm + rng.normal(0, 0.02, 4), rng.normal(0, 0.3, 4)]
        v1 = rng.normal(0, 1, (5, 2))
        v2 = v1 + np.column_stack([np.zeros(5), rng.normal(0, 5, 5)])
        a, xrv, J, sig = (np.asarray(o) for o in F(*args, v1, gv))
        b = np.asarray(F(*args, v2, gv)[0])
        xrv, a, b = xrv.ravel(), a.ravel(), b.ravel()
        scale = max(1.0, np.abs(J).max() * max(np.abs(a).max(), np.abs(b).max()))
        assert np.abs(J[:2] @ a - xrv[:2]).max() <= 1e-12 * scale
        if sig.ravel()[0] >= float(sc5.gains["sigma_r"][0, 0]):
            assert abs(J[2] @ (a - b)) <= 1e-12 * scale


def test_three_levels_track_in_closed_loop_at_1khz(sc5):
    """The shipped planar5 scenario, default law at 1 kHz, 3 s: no divergence, every level
    tracks (measured on [1, 3] s: tip 2.6 / 2.9 mm, x2 1.0e-4 m^2, x3 1.3e-3 rad RMS; max|tau| 5.5 N m)."""
    r = simulate(sc5.with_overrides(duration=3.0), progress=False)
    assert not r.diverged
    e = (r.xd - r.x)[r.t >= 1.0]
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    assert np.all(rms[:2] < 4e-3) and rms[2] < 3e-4 and rms[3] < 3e-3, rms
    assert np.nanmax(np.abs(r.tau)) < 20.0
    assert r.diag["mu"].shape[1] == 2 and r.state["v_f"].shape[1] == 10   # n x (k-1), flat


def test_known_task_velocity_completes_the_coupling_term(gm5):
    """The law splits M G xdot into Ybar theta_dk (the Y_k theta_k part, estimated) and
    M G_known J_known qd (joint tasks, known exactly, in qddr0): with the true parameters the
    two add up to M G J qd for any G."""
    from ramgen.control.laws import known_rows
    known = known_rows(gm5)
    assert known == [3]
    rng = np.random.default_rng(53)
    for _ in range(50):
        q, qd, G = rng.uniform(-np.pi, np.pi, 5), rng.normal(0, 1, 5), rng.normal(0, 1, (5, 4))
        M = np.asarray(gm5.f("M")(q, gm5.theta_d))
        J = np.asarray(gm5.f("J")(q, gm5.theta_k))
        split = (np.asarray(gm5.f("Ybar")(q, qd, G)) @ gm5.theta_dk
                 + M @ G[:, known] @ (J[known] @ qd))
        want = M @ G @ (J @ qd)
        assert np.abs(split - want).max() <= 1e-12 * max(1.0, np.abs(want).max())


@pytest.mark.parametrize("opts", [LawOptions("ram", "default"), LawOptions("ram", "paper"),
                                  LawOptions("ram", "default", "gaussian"), LawOptions("ram", "default", "exact"),
                                  LawOptions("ram", "default", "alternative"), LawOptions("ch")], ids=lambda o: o.tag)
def test_structured_step_equals_unrolled_on_three_levels(sc5, opts):
    """planar5's steps are structured (MX, five joints); the unrolled SX graph of the same
    law agrees to round-off over 60 consecutive periods of random inputs."""
    from ramgen.control.code import structured_code
    from ramgen.control.step import build_step
    from ramgen.sim.simulate import initial_state
    from test_cbackend import _random_inputs
    sc = sc5.with_overrides(scheme=opts.scheme, law=opts.law, resolution=opts.resolution)
    gm = sc.model
    assert structured_code(gm)
    fu, fs = build_step(gm, opts, structured=False), build_step(gm, opts, structured=True)
    g, st = gains_vector(sc), initial_state(sc)
    rng = np.random.default_rng(54)
    compared = 0
    for k in range(60):
        u = _random_inputs(gm, rng, k)
        ref, out = fu(st, u, g), fs(st, u, g)
        if not np.isfinite(np.asarray(ref[0])).all():   # random inputs drove the estimates off
            st = initial_state(sc)
            continue
        for a, b in zip(out, ref):   # 1e-10: the two graphs order sums differently
            a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
            assert np.abs(a - b).max() <= 1e-10 * max(1.0, np.abs(b).max())
        st = np.asarray(out[0]).ravel()
        compared += 1
    assert compared >= 30, compared


def test_sampled_loop_check_takes_every_level(sc5):
    """The gain check's joint loop sums J_i^T K_mi J_i over the three levels: it runs on the
    shipped planar5 scenario and refuses nothing at 1 kHz."""
    from ramgen.control.gaincheck import check, problems
    refusals, _ = problems(check(sc5))
    assert not refusals, refusals

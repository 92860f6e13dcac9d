"""The bounded priority resolution and the actuator limits (ramgen/control/resolution.py, step.py).

On random states of the paper's arm, near-singular and exactly singular ones included:
the lower level's damped-inverse gain never exceeds b_max, the primary task is met exactly
whatever the bound, saturation and filter do, the exact pseudo-inverse is recovered far
from the singularity, and the joint-velocity contribution stays below v_max.  In closed
loop with actuator limits, the tracking-driven adaptation is frozen while the command is
clipped.
"""
from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, state_layout
from ramgen.control.resolution import LAMBDA_B_C, Resolution, damping_floor, reference_rate
from ramgen.control.priority import saturation_scale
from ramgen.sim.simulate import gains_vector, simulate

DRAWS = 400


def resolution_function(gm, opts=LawOptions("ram", "default", "bounded")):
    """(q, theta_k, x, xd, xd_dot, v_f, gains) -> (qdr, gain, sigma, v_target, xdot_r, J)."""
    GL = gains_layout(gm, opts)
    zg = ca.SX.sym("g", GL.size)
    g = GL.unpack(zg)
    n, m = gm.n, gm.m
    q, th, x, xd, xv, vf = (ca.SX.sym(k, s) for k, s in (("q", n), ("th", 6), ("x", m), ("xd", m), ("xv", m),
                                                          ("vf", n)))
    qdr, info = Resolution(gm, opts, g)(q, th, x, xd, xv, vf)
    xr = reference_rate(xd - x, xv, g, 2, opts)   # xdot_r, the primary error clamped at e_max
    return ca.Function("res", [q, th, x, xd, xv, vf, zg],
                       [qdr, info["gain"], info["sigma"], info["v_target"], xr, gm.f("J")(q, th)]), GL


def _eval(F, *args):
    """Outputs as arrays, scalars as floats, vectors flat."""
    out = []
    for o in F(*args):
        a = np.asarray(o)
        out.append(float(a.ravel()[0]) if a.size == 1 else (a.ravel() if 1 in a.shape else a))
    return out


def draw(rng, gm, k):
    """A random state; every third one at (or within 1e-9 rad of) sigma(J2 N1) = 0."""
    th = gm.theta_k * rng.uniform(0.5, 1.5, 6)
    q = rng.uniform(-math.pi, math.pi, 3)
    q[1] = rng.choice([-1, 1]) * rng.uniform(0.4, 2.6)
    if k % 3 == 1:  # sigma = 2 |th5 sin q3 + th6 cos q3| |...|: zero at q3 = atan2(-th6, th5)
        q[2] = math.atan2(-th[5], th[4]) + rng.choice([0.0, math.pi]) + (0.0 if k % 2 else 1e-9)
    x = np.asarray(gm.f("x")(q, gm.theta_kb)).ravel()
    return q, th, x, x + rng.normal(0, 0.05, 3), rng.normal(0, 0.5, 3), rng.normal(0, 2.0, 3)


def test_floor_constant_proves_the_bound():
    # c (1 - w^2/4)^2 >= w - w^2 on (0, 1) is what makes sigma/(sigma^2 + lambda_B^2) <= b_max
    w = np.linspace(0.0, 1.0, 2_000_001)[1:]
    need = np.max((w - w ** 2) / (1 - w ** 2 / 4) ** 2)
    assert 0.29 < need < LAMBDA_B_C
    # and on a sigma grid, with no Gaussian damping at all (the worst case)
    for b in (5.0, 25.0, 400.0):
        sig = np.concatenate([[0.0], np.logspace(-8, 2, 20001) / b])
        f = ca.Function("f", [s := ca.SX.sym("s")], [damping_floor(s, b)])
        floor = np.asarray(f(sig.reshape(1, -1))).ravel()
        gain = sig / (sig ** 2 + floor)
        assert np.all(gain <= b * (1 + 1e-12)), gain.max() / b
        assert np.all(floor[sig >= 2 / b] == 0.0)   # inactive from sigma = 2/b_max on
        assert gain.max() > 0.9 * b                 # and not needlessly conservative


def test_gain_bounded_and_primary_exact_on_random_states(gm, scenario):
    F, GL = resolution_function(gm)
    gv = gains_vector(scenario)
    b = float(scenario.gains["b_max"][0, 0])
    rng = np.random.default_rng(11)
    sigmas, worst_primary = [], 0.0
    for k in range(DRAWS):
        q, th, x, xd, xv, vf = draw(rng, gm, k)
        qdr, gain, sigma, vt, xr, J = _eval(F, q, th, x, xd, xv, vf, gv)
        sigmas.append(float(sigma))
        assert np.isfinite(qdr).all() and np.isfinite(vt).all()
        assert float(gain) <= b * (1 + 1e-12), (k, float(gain), float(sigma))
        # J1 qdr = xdot_1r whatever v_f is (N1 v_f lies in the null space of J1), while the
        # primary itself is not damped (sigma_min(J1) >= 2/b_1)
        if np.linalg.svd(J[:2], compute_uv=False).min() < 2 / float(scenario.gains["b_1"][0, 0]):
            continue
        e = np.abs(J[:2] @ qdr - xr[:2]).max() / max(1.0, np.abs(xr[:2]).max())
        worst_primary = max(worst_primary, e)
    assert min(sigmas) < 1e-8 and sum(s < 0.04 for s in sigmas) > DRAWS // 4
    assert worst_primary <= 1e-12, worst_primary


def test_exact_inverse_far_from_singularity(gm, scenario):
    """With sigma >= 2/b_max, sigma_min(J1) >= 2/b_1 and lambda_G negligible,
    v = N1 A^+ (xdot_2r - J2 J1^+ xdot_1r)."""
    F, GL = resolution_function(gm)
    sc = dataclasses.replace(scenario, gains=dict(scenario.gains, b_max=np.array([[100.0]]), e_max=np.array([[1e6]]),
                                                 b_1=np.array([[1e3]]),
                                                 eps=np.array([[0.004]]), v_max=np.array([[1e6]])))
    gv = gains_vector(sc)
    rng = np.random.default_rng(12)
    checked = 0
    for k in range(DRAWS):
        q, th, x, xd, xv, vf = draw(rng, gm, 3 * k)    # never the singular kind
        qdr, gain, sigma, vt, xr, J = _eval(F, q, th, x, xd, xv, vf, gv)
        if float(sigma) < 0.03:                        # 7.5 eps: lambda_G^2 < 1e-24 sigma^2
            continue
        J1, J2 = J[:2], J[2:]
        J1p = np.linalg.pinv(J1)
        N1 = np.eye(3) - J1p @ J1
        A = J2 @ N1
        v = N1 @ np.linalg.pinv(A) @ (xr[2:] - J2 @ J1p @ xr[:2])
        assert np.abs(vt - v).max() <= 1e-12 * max(1.0, np.abs(v).max()), k
        assert abs(float(gain) - 1 / float(sigma)) <= 1e-12 / float(sigma)
        checked += 1
    assert checked > DRAWS // 4


def test_velocity_saturation(gm, scenario):
    f = ca.Function("s", [r2 := ca.SX.sym("r2"), vm := ca.SX.sym("vm")], [saturation_scale(r2, vm)])
    r = np.concatenate([[0.0], np.logspace(-6, 4, 4001)])
    for vmax in (0.5, 3.0):
        s = np.asarray(f((r ** 2).reshape(1, -1), vmax)).ravel() * r
        # (< and increasing in exact arithmetic; in floating point tanh rounds to 1, s(r) r to an ulp)
        assert np.all(s <= vmax * (1 + 4e-16)) and np.all(np.diff(s) >= -4e-16 * vmax)
        assert np.array_equal(s[r <= vmax / 2], r[r <= vmax / 2])     # identity up to the knee
        # C^2 at the knee: one-sided first and second differences agree
        k, d = vmax / 2, 1e-4
        vals = np.asarray(f(np.array([[(k - 2 * d) ** 2, (k - d) ** 2, k ** 2, (k + d) ** 2, (k + 2 * d) ** 2]]),
                            vmax)).ravel() * np.array([k - 2 * d, k - d, k, k + d, k + 2 * d])
        left, right = (vals[2] - vals[1]) / d, (vals[3] - vals[2]) / d
        assert abs(left - 1) < 1e-9 and abs(right - 1) < 1e-3
        assert abs((vals[4] - 2 * vals[3] + vals[2]) / d ** 2) < 1e-2 * (1 / k)
    # in the resolution: |v_target| < v_max for any state, however large the task error
    F, GL = resolution_function(gm)
    gv = gains_vector(scenario)
    vmax = float(scenario.gains["v_max"][0, 0])
    rng = np.random.default_rng(13)
    for k in range(DRAWS):
        q, th, x, xd, xv, vf = draw(rng, gm, k)
        vt = np.asarray(F(q, th, x, xd + rng.normal(0, 1.0, 3), 10 * xv, vf, gv)[3]).ravel()
        assert np.linalg.norm(vt) <= vmax * (1 + 1e-15)


def test_adaptation_frozen_while_saturated(gm, scenario):
    """Tight limits: the commands stay within them, and in every clipped period the
    tracking-driven terms are off, so D only leaks (exactly exp(-N h)) and theta_dk is its
    leaked value, projected onto its consistency ball around theta_dk(theta_d, theta_k)."""
    lim = np.array([5.0, 4.0, 1.5])   # the nominal run needs up to 9, 8, 2 N m on [0, 3] s
    sc = dataclasses.replace(scenario, tau_limit=lim).with_overrides(duration=3.0)
    r = simulate(sc, progress=False)
    assert not r.diverged
    assert np.all(np.abs(r.tau) <= lim + 1e-12)
    sat = r.diag["saturated"][:, 0] > 0.5
    assert 0.05 < sat.mean() < 0.95, sat.mean()
    h = sc.h
    S, N = float(sc.gains["S"][0, 0]), float(sc.gains["N"][0, 0])
    k = np.where(sat[:-1])[0]
    assert np.allclose(r.state["D"][k + 1], math.exp(-N * h) * r.state["D"][k], rtol=1e-14, atol=1e-300)
    rho = float(sc.gains["rho_dk"][0, 0])
    for j in k[::7]:
        P = np.asarray(gm.f("theta_dk")(r.state["theta_d"][j + 1], r.state["theta_k"][j + 1])).ravel()
        dev = math.exp(-S * h) * r.state["theta_dk"][j] - P
        want = P + dev * min(1.0, rho * np.linalg.norm(P) / np.linalg.norm(dev))
        assert np.allclose(r.state["theta_dk"][j + 1], want, rtol=1e-12, atol=1e-14), j
    # and unclipped periods do adapt (the freeze is not always on)
    free = np.where(~sat[:-1])[0]
    assert np.any(np.abs(r.state["D"][free + 1] - math.exp(-N * h) * r.state["D"][free]) > 1e-9)
    m = dict(zip(("theta_d", "theta_dk"), (np.abs(r.state["theta_d"]).max(), np.abs(r.state["theta_dk"]).max())))
    assert m["theta_d"] < 10 * np.abs(gm.theta_d).max() and m["theta_dk"] < 10 * np.abs(gm.theta_dk).max(), m


def test_limits_reach_the_plant_and_the_metrics(scenario):
    from ramgen.report.metrics import compute_metrics
    lim = np.array([60.0, 60.0, 30.0])
    sc = dataclasses.replace(scenario, tau_limit=lim).with_overrides(duration=1.0)
    for scheme in ("ram", "ch"):
        r = simulate(sc.with_overrides(scheme=scheme), progress=False)
        m = compute_metrics(r)
        assert len(m["saturation_time_s"]) == 3 and all(t >= 0 for t in m["saturation_time_s"])
        assert m["max_abs_qd"] > 0
    # the layouts carry the limits: RAM's gains and the plant's parameters
    gm = sc.model
    assert "tau_limit" in gains_layout(gm, LawOptions("ram")) and "saturated" in diag_layout(gm)
    assert "v_f" in state_layout(gm, LawOptions("ram")) and "v_f" not in state_layout(gm, LawOptions("ram", "paper"))


def test_primary_error_clamp(gm, scenario):
    """xdot_1r = xdot_1d + alpha x~_1 exactly while |x~_1| <= e_max/2, and its error term never
    exceeds alpha e_max; the subtask rows are the paper's."""
    opts = LawOptions("ram", "default", "bounded")
    GL = gains_layout(gm, opts)
    zg = ca.SX.sym("g", GL.size)
    xt, xv = ca.SX.sym("xt", 3), ca.SX.sym("xv", 3)
    f = ca.Function("xr", [xt, xv, zg], [reference_rate(xt, xv, GL.unpack(zg), 2, opts)])
    gv = gains_vector(scenario)
    alpha, e_max = float(scenario.gains["alpha"][0, 0]), float(scenario.gains["e_max"][0, 0])
    rng = np.random.default_rng(14)
    for k in range(DRAWS):
        e = rng.normal(0, 10 ** rng.uniform(-4, 0), 3)
        v = rng.normal(0, 0.3, 3)
        xr = np.asarray(f(e, v, gv)).ravel()
        if np.linalg.norm(e[:2]) <= e_max / 2:
            assert np.array_equal(xr, v + alpha * e)
        assert np.linalg.norm(xr[:2] - v[:2]) <= alpha * e_max * (1 + 1e-15)
        assert xr[2] == v[2] + alpha * e[2]


def test_coupling_consistency_projection(gm):
    """theta_dk stays within rho |P| of P = theta_dk(theta_d, theta_k); inside the ball the
    projection is the identity, outside it lands on the sphere along the same direction."""
    from ramgen.control.adaptation import consistent_coupling
    from ramgen.control.code import Unrolled
    p = len(gm.manifest["coupling"])
    a, b, c, rho = ca.SX.sym("a", p), ca.SX.sym("b", 7), ca.SX.sym("c", 6), ca.SX.sym("rho")
    f = ca.Function("proj", [a, b, c, rho], [consistent_coupling(Unrolled(gm), gm, a, b, c, rho)])
    rng = np.random.default_rng(15)
    inside = outside = 0
    for _ in range(DRAWS):
        td, tk = gm.theta_d * rng.uniform(0.2, 2, 7), gm.theta_k * rng.uniform(0.5, 1.5, 6)
        P = np.asarray(gm.f("theta_dk")(td, tk)).ravel()
        x = P * (1 + rng.normal(0, 10 ** rng.uniform(-2, 0), p))
        r = rng.uniform(0.05, 1.0)
        y = np.asarray(f(x, td, tk, r)).ravel()
        if np.linalg.norm(x - P) <= r * np.linalg.norm(P):
            assert np.abs(y - x).max() <= 4e-16 * (np.abs(P) + np.abs(x)).max()   # P + (x - P), rounded
            inside += 1
        else:
            assert abs(np.linalg.norm(y - P) - r * np.linalg.norm(P)) <= 1e-12 * np.linalg.norm(P)
            u, v = (x - P) / np.linalg.norm(x - P), (y - P) / np.linalg.norm(y - P)
            assert np.abs(u - v).max() <= 1e-12
            outside += 1
    assert inside > DRAWS // 10 and outside > DRAWS // 10


# ---------------------------------------------------------------- the robust bound's driver

def test_robust_driver_is_the_exact_filter():
    """robust_driver is the exact one-period solution of s_f' = (s_q - s_f)/T_D for s_q held:
    two half periods equal one period (forward Euler would not), it matches the closed form
    of the linear ODE integrated by scipy to 1e-12, and its steady state is s_q."""
    from scipy.integrate import solve_ivp

    from ramgen.control.adaptation import robust_driver
    sq, sf, h, T = ca.SX.sym("sq", 3), ca.SX.sym("sf", 3), ca.SX.sym("h"), ca.SX.sym("T")
    f = ca.Function("drv", [sq, sf, h, T], [robust_driver(sq, sf, h, T)])
    rng = np.random.default_rng(21)
    for _ in range(50):
        a, b = rng.normal(0, 1, 3), rng.normal(0, 1, 3)
        hh, TT = 10 ** rng.uniform(-4, -2), 10 ** rng.uniform(-3, 0)
        one = np.asarray(f(a, b, hh, TT)).ravel()
        two = np.asarray(f(a, f(a, b, hh / 2, TT), hh / 2, TT)).ravel()
        assert np.allclose(one, two, rtol=0, atol=1e-14)
        ode = solve_ivp(lambda t, y: (a - y) / TT, (0, hh), b, rtol=1e-13, atol=1e-15).y[:, -1]
        assert np.allclose(one, ode, rtol=0, atol=1e-11 * (1 + np.abs(b).max())), (one - ode)
        assert np.allclose(np.asarray(f(a, a, hh, TT)).ravel(), a, rtol=0, atol=1e-15)


def test_robust_bound_learns_from_the_filtered_sliding_vector(gm, scenario):
    """Default law: D+ = exp(-N h) D + h L_r s_f+ tanh(s_f+/zeta) with s_f+ = robust_driver(s_q,
    s_f); the paper law keeps D' = L_r s_q tanh(s_q/zeta) - N D and has no s_f."""
    from ramgen.control.layouts import input_layout
    from ramgen.control.step import build_step
    opts = LawOptions("ram", "default")
    assert "s_f" in state_layout(gm, opts) and "T_D" in gains_layout(gm, opts)
    assert "s_f" not in state_layout(gm, LawOptions("ram", "paper"))
    assert "T_D" not in gains_layout(gm, LawOptions("ram", "paper"))
    r = simulate(scenario.with_overrides(duration=0.5), progress=False)
    g = scenario.gains
    h, N, L, z, T = scenario.h, *(float(g[k][0, 0]) for k in ("N", "L_r", "zeta", "T_D"))
    sq, sf, D = r.diag["s_q"], r.state["s_f"], r.state["D"]
    sf_next = sq[:-1] - math.exp(-h / T) * (sq[:-1] - sf[:-1])
    assert np.allclose(sf[1:], sf_next, rtol=1e-13, atol=1e-15)
    want = math.exp(-N * h) * D[:-1] + h * L * sf_next * np.tanh(sf_next / z)
    assert np.allclose(D[1:], want, rtol=1e-12, atol=1e-15)
    assert np.abs(sf[1:] - sq[:-1]).max() > 1e-3        # the filter does something


def test_robust_bound_does_not_drift_under_camera_noise(scenario):
    """2 mm of camera noise: driven by the filtered s_q, D stays within 40 % of its value
    without noise (measured +15 %, +11 %, +19 %); driven by s_q itself (T_D = h/100, the
    filter a pass-through) it drifts (measured 11x, 67x, 240x: 757 N m on joint 3)."""
    from ramgen.sim.cbackend import simulate_c
    from ramgen.scenario.sensing import Sensing
    noisy = dataclasses.replace(scenario, sensing=Sensing(vision_noise=(2e-3,) * 3, seed=1))
    clean = simulate_c(scenario).state["D"][-1]
    filt = simulate_c(noisy).state["D"][-1]
    raw_gains = dict(noisy.gains, T_D=np.array([[1e-5]]))
    raw = simulate_c(dataclasses.replace(noisy, gains=raw_gains)).state["D"][-1]
    print(f"\nD without noise {clean}, with 2 mm noise: filtered driver {filt}, unfiltered {raw}")
    assert np.all(filt <= 1.4 * clean), (filt, clean)
    assert np.all(raw >= 2.0 * clean), (raw, clean)

"""Scenario tests: the paper's Section 4 run and an independent-case run, as measured numbers.

Each run is simulated once per session (about 12 s in all on two cores).
"""
from __future__ import annotations

import dataclasses
import functools
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ramgen.report.metrics import compute_metrics, main_singular_window
from ramgen.scenario.parse import ScenarioError, load_scenario, scenario_from_dict
from ramgen.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios/paper.toml"
INDEPENDENT = ROOT / "scenarios/independent.toml"


@functools.lru_cache(maxsize=None)
def run(scheme: str, law: str, rate: float, path: Path = PAPER):
    sc = load_scenario(path).with_overrides(scheme=scheme, law=law, rate=rate)
    return simulate(sc, progress=False)


def rms_primary(r, t0=1.0, t1=10.0):
    mk = (r.t >= t0) & (r.t <= t1)
    e = (r.xd - r.x)[mk, :2]
    return np.sqrt(np.mean(e ** 2, axis=0))


def total_variation(r):
    return np.abs(np.diff(r.tau, axis=0)).sum(axis=0)


# ---------------------------------------------------------------- the singular window

def test_singular_window_from_sigma():
    r = run("ram", "default", 1000.0)
    win = main_singular_window(r, eps=0.04)
    # The window is geometric (the desired tip passes within 0.21 m of the base while the
    # subtask needs 0.29 m, from ~4.6 s to ~6.1 s); sigma is that of the *estimated*
    # projected Jacobian, so its edges move with the estimates: hence the wide bounds.
    assert win is not None
    assert 4.4 <= win[0] <= 4.9, win
    assert 5.9 <= win[1] <= 7.0, win


# ---------------------------------------------------------------- the paper's laws at 10 kHz

def test_paper_law_at_10khz_ram_beats_ch():
    ram, ch = run("ram", "paper", 10000.0), run("ch", "paper", 10000.0)
    assert not ram.diverged and not ch.diverged
    e_ram, e_ch = rms_primary(ram), rms_primary(ch)
    # measured: RAM (2.1e-3, 2.9e-3) m vs C-H (6.6e-3, 6.9e-3) m
    assert np.all(e_ram < e_ch), (e_ram, e_ch)
    tv_ram, tv_ch = total_variation(ram).sum(), total_variation(ch).sum()
    # sum over joints of sum_k |tau_k - tau_{k-1}|; measured ratio ~0.19
    assert tv_ram <= tv_ch / 5, (tv_ram, tv_ch)


def test_paper_law_diverges_at_1khz():
    """The pitfall the default law exists for: the paper's laws sampled at 1 kHz."""
    r = run("ram", "paper", 1000.0)
    assert r.diverged
    assert 4.0 < r.diverged_at < 5.5, r.diverged_at  # near the singular window (SPEC: ~4.6 s)


# ---------------------------------------------------------------- the default law at 1 kHz

def test_default_law_holds_at_1khz():
    d1, p10 = run("ram", "default", 1000.0), run("ram", "paper", 10000.0)
    assert not d1.diverged
    ratio = rms_primary(d1) / rms_primary(p10)
    assert np.all(ratio <= 1.25), ratio          # measured ~(0.43, 0.54)
    assert np.nanmax(np.abs(d1.tau)) <= 100.0    # measured ~31 N m


def test_default_law_rate_independent():
    d1, d10 = run("ram", "default", 1000.0), run("ram", "default", 10000.0)
    rel = np.abs(rms_primary(d1) - rms_primary(d10)) / rms_primary(d10)
    assert np.all(rel <= 0.20), rel              # measured ~0.2 %, 0.8 %


@pytest.mark.parametrize("law,rate", [("default", 1000.0), ("paper", 10000.0)])
def test_bgf_gains_stay_spd_and_bounded(law, rate):
    r = run("ram", law, rate)
    sc = r.scenario
    for key, k0 in (("P_d", "k0_d"), ("P_k", "k0_k")):
        P = r.state[key]
        p = int(round(np.sqrt(P.shape[1])))
        P = P.reshape(-1, p, p).transpose(0, 2, 1)  # rows hold column-major blocks
        assert np.allclose(P, P.transpose(0, 2, 1), rtol=0, atol=1e-9)
        lam_min = np.linalg.eigvalsh(0.5 * (P + P.transpose(0, 2, 1))).min(axis=1)
        assert lam_min.min() > 0, (key, lam_min.min())
        norms = np.linalg.norm(P.reshape(len(P), -1), axis=1)
        assert norms.max() < sc.gains[k0][0, 0], (key, norms.max())


# ---------------------------------------------------------------- torque continuity

def test_shaped_torque_is_continuous():
    r = run("ram", "default", 1000.0)
    sc = r.scenario
    T = sc.gains["T_shape"][0, 0]
    h = sc.h
    tau0 = r.diag["tau"][0]           # unshaped law at t = 0
    tau1 = r.diag["tau"][1]
    # before the first step the command is zero, and at the start the shaping holds it:
    assert np.all(r.tau[0] == 0.0)
    # first-step jump: tau_cmd(h) - tau_cmd(0) = tau(h) - exp(-h/T) tau(0), so
    # |jump| <= |tau(h) - tau(0)| + (1 - exp(-h/T)) |tau(0)|: one period of the law's own
    # change plus 1 - exp(-0.1) = 9.5 % of the initial torque, instead of all of it.
    jump = np.abs(r.tau[1] - r.tau[0])
    bound = np.abs(tau1 - tau0) + (1 - np.exp(-h / T)) * np.abs(tau0)
    assert np.all(jump <= bound + 1e-12)
    assert np.all(jump <= 0.2 * np.abs(tau0) + np.abs(tau1 - tau0))
    # and nowhere along the run does the command jump by more than 5 N m in one period
    # (measured max 1.2 N m, at t = 4.8 s in the singular window; the unshaped first
    # step would be |tau(0)| = (5.4, 7.5, 1.7) N m, the shaped one is (0.68, 0.85, 0.10)).
    steps = np.abs(np.diff(r.tau, axis=0)).max()
    assert steps < 5.0, steps


# ---------------------------------------------------------------- Lyapunov bound (eq. 59)

def lyapunov(r):
    """V of eq. 47 and the rate bound terms of eqs 58-59 along a recorded run."""
    sc, gm = r.scenario, r.scenario.model
    g = sc.gains
    th_dk_true = gm.theta_dk
    Km = np.zeros((gm.m, gm.m))
    m1 = gm.tasks[0]["dim"]
    Km[:m1, :m1] = g["Km1"]
    Km[m1:, m1:] = g["Km2"]
    alpha, L_dk, L_r = g["alpha"][0, 0], g["L_dk"][0, 0], g["L_r"][0, 0]
    pd, pk = len(gm.theta_d), len(gm.theta_k)
    V, eta = np.zeros(len(r.t)), np.zeros(len(r.t))
    Mf = gm.f("M")
    lam_min_Kp = np.linalg.eigvalsh(g["Kp"]).min()
    for k in range(len(r.t)):
        M = np.asarray(Mf(r.q[k], gm.theta_d))
        s = r.diag["s_q"][k]
        Pd = r.state["P_d"][k].reshape(pd, pd, order="F")
        Pk = r.state["P_k"][k].reshape(pk, pk, order="F")
        td = r.state["theta_d"][k] - gm.theta_d
        tk = r.state["theta_k"][k] - gm.theta_k
        tdk = r.state["theta_dk"][k] - th_dk_true
        D = r.state["D"][k]          # undisturbed: D_i = 0, so D~ = D^
        xt = r.diag["xtilde"][k]
        V[k] = 0.5 * (s @ M @ s + td @ np.linalg.solve(Pd, td) + tdk @ tdk / L_dk
                      + tk @ np.linalg.solve(Pk, tk) + D @ D / L_r) + alpha * xt @ Km @ xt
        lam_d = g["lambda_d"][0, 0] * (1 - np.linalg.norm(Pd) / g["k0_d"][0, 0])
        lam_k = g["lambda_k"][0, 0] * (1 - np.linalg.norm(Pk) / g["k0_k"][0, 0])
        eta[k] = min(2 * lam_min_Kp / np.linalg.eigvalsh(M).max(), lam_d, lam_k,
                     g["S"][0, 0], g["N"][0, 0], alpha)
    v = 0.5 * g["S"][0, 0] / L_dk * th_dk_true @ th_dk_true   # D_i = 0: no robust term
    return V, eta, v


def test_lyapunov_bound_independent_case():
    r = run("ram", "paper", 10000.0, INDEPENDENT)
    assert not r.diverged
    assert r.diag["sigma"].min() > 0.04          # the two tasks stay independent
    stride = 10                                   # check every 1 ms of the 10 kHz run
    sub = type("R", (), {})()
    for name in ("t", "q"):
        setattr(sub, name, getattr(r, name)[::stride])
    sub.diag = {k: v[::stride] for k, v in r.diag.items()}
    sub.state = {k: v[::stride] for k, v in r.state.items()}
    sub.scenario = r.scenario
    V, eta, v = lyapunov(sub)
    dt = r.scenario.h * stride
    # V' <= -eta V + v integrated step by step: B_{k+1} = B_k exp(-eta_k dt) + v dt.
    B = np.empty_like(V)
    B[0] = V[0]
    for k in range(len(V) - 1):
        B[k + 1] = B[k] * np.exp(-eta[k] * dt) + v * dt
    # 1e-3 relative slack: the laws are sampled at 10 kHz (forward Euler), the bound is
    # the continuous-time one; measured max V/B ~ 1 at the start, then well below.
    assert np.all(V <= B * (1 + 1e-3) + 1e-9), np.max(V / B)
    # The transient contracts V (measured V(0.5 s) = 0.46 V(0)); later the leakage terms
    # (v = S/(2 L_dk) |theta_dk|^2, the price of sigma-modification) let V drift up
    # toward its ultimate bound v/eta, still under B (measured V/B <= 0.35 after 1 s).
    k05 = int(round(0.5 / dt))
    assert V[k05] < 0.6 * V[0], (V[k05], V[0])
    assert np.max(V[int(round(1.0 / dt)):] / B[int(round(1.0 / dt)):]) < 0.5


def test_metrics_report():
    m = compute_metrics(run("ram", "default", 1000.0))
    assert set(m["task_errors"]) == {"[0,10]", "[1,10]", "[1,4.5]", "[4.5,6]", "[6,10]"}
    assert m["diverged"] is False
    assert len(m["max_abs_tau"]) == 3 and len(m["sum_abs_dtau"]) == 3
    est = m["estimates"]["theta_d4+theta_d6"]
    assert est["true"] == pytest.approx(0.462 + 0.4536, abs=1e-4)
    assert m["max_norm_P"]["P_d"] < 20.0


def test_metric_windows_follow_the_run(tmp_path):
    """Without [metrics] windows a run's windows are [0,T], [t1,T] (t1 = min(1 s, T/2)) and,
    around the first lower level's longest singular window [s0,s1], [t1,s0], [s0,s1], [s1,T];
    the paper scenario's own table keeps the paper's; a malformed window is one line naming it."""
    from ramgen.report.metrics import main_singular_window, run_metrics, windows
    from ramgen.sim.cbackend import simulate_c
    sc = load_scenario(PAPER)
    assert sc.windows == ((0.0, 10.0), (1.0, 10.0), (1.0, 4.5), (4.5, 6.0), (6.0, 10.0))
    free = dataclasses.replace(sc, windows=None, duration=8.0)
    r = simulate_c(free)
    s0, s1 = main_singular_window(r, float(free.gains["eps"][0, 0]))
    wins = windows(r)
    assert wins[:2] == ((0.0, 8.0), (1.0, 8.0))
    assert wins[2:] == ((1.0, round(s0, 3)), (round(s0, 3), round(s1, 3)), (round(s1, 3), 8.0))
    assert 4.0 < s0 < s1 < 7.0
    m = run_metrics(r)
    assert list(m["task_errors"]) == [f"[{a:g},{b:g}]" for a, b in wins]
    data = tomllib.loads(PAPER.read_text())
    for bad, field in (([[1.0]], "metrics.windows[0]"), ([[2.0, 1.0]], "metrics.windows[0]"),
                       ([], "metrics.windows"), ([[0, 1], [-1, 2]], "metrics.windows[1]")):
        data["metrics"] = {"windows": bad}
        with pytest.raises(ScenarioError, match=re.escape(field)):
            scenario_from_dict(data, "x.toml")

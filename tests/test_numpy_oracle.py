"""The hand-written NumPy controller step (benchmarks/numpy_step.py) against the CasADi graph.

The NumPy step is an independent oracle: its model is a closed form of Appendix 2 and its
reference-acceleration term an analytic derivative, so agreement to round-off checks the
generated model, the CasADi AD of qdr (jtimes / jacobian) and the law bookkeeping at once.
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.control.step import build_step
from ramgen.sim.simulate import gains_vector, simulate

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("numpy_step", ROOT / "benchmarks" / "numpy_step.py")
ns = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ns)

VARIANTS = [("ram", "default", "bounded"), ("ram", "default", "gaussian"), ("ram", "paper", "gaussian"),
            ("ram", "paper", "bounded"), ("ch", "paper", "gaussian"),
            ("ram", "default", "alternative"), ("ram", "default", "exact"), ("ch", "default", "alternative")]
DRAWS = 240
TOL = 1e-9
TAU_LIMIT = 4.0   # N m: the actuator limit of every other draw, low enough to clip often


def _rel(a, b):
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


def _spd(rng, n, scale):
    A = rng.normal(size=(n, n))
    return scale * (np.eye(n) + 0.3 * A @ A.T / n)


def _draw(rng, gm, opts: LawOptions, k: int):
    """One random (state, inputs); every third draw is near the algorithmic singularity."""
    n, m = gm.n, gm.m
    th_d = gm.theta_d * (1 + 0.4 * rng.uniform(-1, 1, 7))
    th_k = gm.theta_k * (1 + 0.4 * rng.uniform(-1, 1, 6))
    q = rng.uniform(-math.pi, math.pi, n)
    q[1] = rng.choice([-1, 1]) * rng.uniform(0.4, 2.6)      # keep J1 away from its own singularity
    kind = k % 3
    if kind == 1 and opts.resolution != "exact":
        # sigma = |J2 N1| ~ |th_k5 sin q3 + th_k6 cos q3| small: q3 near its zero
        q3z = math.atan2(-th_k[5], th_k[4]) + rng.choice([0.0, math.pi])
        q[2] = q3z + rng.choice([-1, 1]) * 10 ** rng.uniform(-5, -1)
    elif kind == 2:
        # sigma close to the regime threshold (lambda_G ~ Delta): sigma/eps ~ sqrt(ln(lmax/Delta))
        q3z = math.atan2(-th_k[5], th_k[4])
        q[2] = q3z + rng.choice([-1, 1]) * rng.uniform(0.02, 0.6)
    # and outside the damped region of the primary inverse (sigma_min(J1) >= 2/b_1, b_1 = 40,
    # with 10 % room): the NumPy step inverts J1 exactly
    while np.linalg.svd(ns.J(q, th_k)[:2], compute_uv=False).min() < 1.1 * 2 / 40.0:
        q[1] = rng.choice([-1, 1]) * rng.uniform(0.4, 2.6)
    qd = rng.normal(0, 1.0, n)
    x = ns.x_tasks(q, gm.theta_k)
    xd = x + rng.normal(0, 0.03, m)
    xv, xa = rng.normal(0, 0.3, m), rng.normal(0, 0.5, m)
    t = rng.uniform(0, 10)
    inputs = input_layout(gm).pack({"t": t, "q": q, "qd": qd, "x": x, "xd": xd, "xd_dot": xv, "xd_ddot": xa})
    vals = {"theta_d": th_d, "theta_k": th_k, "started": float(k % 2 if k < DRAWS - 2 else 1),
            "q_m": q - 1e-3 * (qd + rng.normal(0, 0.05, n)), "v_q": qd + rng.normal(0, 0.05, n)}
    if opts.scheme == "ram":
        Ya = ns.Ya(q, qd)
        vals.update(
            theta_dk=ns.theta_dk(gm.theta_d, gm.theta_k) * (1 + 0.4 * rng.uniform(-1, 1, len(gm.manifest["coupling"]))),
            D=np.abs(rng.normal(0, 1, n)),
            P_d=_spd(rng, 7, 2.5), P_k=_spd(rng, 6, 1.5),
            y_d=rng.normal(0, 2, n),
            W1=Ya + rng.normal(0, 0.3, (n, 7)), W2=rng.normal(0, 0.5, (n, 7)),
            x_f=x + rng.normal(0, 0.01, m), W_k=ns.Yk(q, qd) + rng.normal(0, 0.1, (m, 6)),
            tau_prev=rng.normal(0, 5, n), shape=rng.normal(0, 1, n),
            regime=float(rng.integers(0, 2)),
            v_f=rng.normal(0, 0.5, n), s_f=rng.normal(0, 0.1, n))
        if k % 4 == 3:  # the previous command at an actuator limit (theta_k's freeze); just past
            # it, so that a shaping switch (tau_pre = tau_prev) is not a rounding-level tie
            vals["tau_prev"][rng.integers(0, n)] = 1.001 * TAU_LIMIT * rng.choice([-1, 1])
    SL = state_layout(gm, opts)
    return SL.pack({b.name: vals[b.name] for b in SL.blocks}), inputs


@pytest.mark.parametrize("variant", VARIANTS, ids=["_".join(v) for v in VARIANTS])
def test_numpy_step_matches_casadi(gm, scenario, variant):
    opts = LawOptions(*variant)
    F = build_step(gm, opts)
    sc = scenario.with_overrides(scheme=opts.scheme, law=opts.law, resolution=opts.resolution)
    gv = gains_vector(sc)
    DL = diag_layout(gm)
    rng = np.random.default_rng(1234 + VARIANTS.index(variant))
    worst = {"tau": 0.0, "state": 0.0, "diag": 0.0}
    sig = []
    regimes = set()
    GL = gains_layout(gm, opts)
    clipped = 0
    for k in range(DRAWS):
        st, inp = _draw(rng, gm, opts, k)
        g = gv.copy()
        if opts.scheme == "ram" and k % 2:
            g[GL.slice("tau_limit")] = TAU_LIMIT
        if k % 3 == 0:   # the step's velocity estimator (its state started or not: k % 2)
            g[GL.slice("f_v")] = 200.0
        ref_s, ref_t, ref_d = (np.asarray(o).ravel() for o in F(st, inp, g))
        clipped += int(ref_d[DL.slice("saturated")][0] > 0.5)
        assert np.isfinite(ref_t).all()
        s1, t1, d1 = ns.step(st, inp, g, variant)
        e = {"tau": _rel(t1, ref_t), "state": _rel(s1, ref_s), "diag": _rel(d1, ref_d)}
        for key, v in e.items():
            worst[key] = max(worst[key], v)
        assert max(e.values()) <= TOL, (k, e)
        sig.append(ref_d[DL.slice("sigma")][0])
        regimes.add(bool(ref_d[DL.slice("damping")][0] > sc.gains.get("Delta", np.array([[2e-3]]))[0, 0]))
    sig = np.array(sig)
    if opts.resolution != "exact":
        assert sig.min() < 1e-3 and (sig < sc.gains["eps"][0, 0]).sum() > DRAWS // 4   # near-singular draws
    if opts.scheme == "ram" and opts.resolution in ("gaussian", "bounded"):
        assert regimes == {True, False}
    if opts.scheme == "ram":
        assert DRAWS // 8 < clipped < DRAWS // 2, clipped   # the limits clip in some draws, not all
    print(f"\n{'/'.join(variant)}: max rel err tau {worst['tau']:.2e} state {worst['state']:.2e} diag {worst['diag']:.2e}"
          f" (sigma in [{sig.min():.1e}, {sig.max():.2f}])")


def test_model_functions_match_generated(gm):
    """The closed-form NumPy model against the generated CasADi model Functions."""
    rng = np.random.default_rng(7)
    assert abs(ns.DELTA_3E - gm.manifest["equivalent_link"]["delta"]["value"]) < 1e-15
    for _ in range(30):
        q, qd, qdr, qddr = (rng.normal(size=3) for _ in range(4))
        td, tk, G = gm.theta_d * rng.uniform(0.5, 1.5, 7), gm.theta_k * rng.uniform(0.5, 1.5, 6), rng.normal(size=(3, 3))
        pairs = [(ns.M(q, td), gm.eval("M", q, td)), (ns.C(q, qd, td), gm.eval("C", q, qd, td)),
                 (ns.Ya(q, qd), gm.eval("Ya", q, qd)), (ns.Yb(q, qd), gm.eval("Yb", q, qd)),
                 (ns.Ydr(q, qd, qdr, qddr), gm.eval("Ydr", q, qd, qdr, qddr)),
                 (np.hstack(list(ns.dM(q))), gm.eval("dM", q)), (ns.J(q, tk), gm.eval("J", q, tk)),
                 (ns.Yk(q, qd), gm.eval("Yk", q, qd)), (ns.Ybar(q, qd, G), gm.eval("Ybar", q, qd, G)),
                 (ns.theta_dk(td, tk), gm.eval("theta_dk", td, tk)),
                 (ns.x_tasks(q, gm.theta_k), gm.eval("x", q, gm.theta_kb))]
        for a, b in pairs:
            assert _rel(a, b) <= 1e-13


def test_closed_loop_replay(gm, scenario):
    """200 periods of the paper scenario replayed through the NumPy step: same torques."""
    sc = scenario.with_overrides(duration=0.2)
    r = simulate(sc, progress=False)
    assert not r.diverged and len(r.t) == 200
    SL, IL = state_layout(gm, sc.options), input_layout(gm)
    gv = gains_vector(sc)
    xd, xv, xa = sc.desired(r.t)
    err_tau = err_state = 0.0
    for k in range(len(r.t)):
        st = np.concatenate([r.state[b.name][k] for b in SL.blocks])
        inp = IL.pack({"t": r.t[k], "q": r.q[k], "qd": r.qd[k], "x": r.x[k], "xd": xd[k], "xd_dot": xv[k],
                       "xd_ddot": xa[k]})
        s1, t1, d1 = ns.step(st, inp, gv, sc.options)
        err_tau = max(err_tau, float(np.abs(t1 - r.tau[k]).max()))
        if k + 1 < len(r.t):
            nxt = np.concatenate([r.state[b.name][k + 1] for b in SL.blocks])
            err_state = max(err_state, _rel(s1, nxt))
        for b in diag_layout(gm).blocks:
            assert _rel(d1[diag_layout(gm).slice(b.name)], r.diag[b.name][k]) <= 1e-9
    print(f"\nclosed loop: max |tau err| {err_tau:.2e} N m, max rel state err {err_state:.2e}")
    assert err_tau <= 1e-9
    assert err_state <= 1e-9

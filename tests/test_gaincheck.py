"""The sampled-loop gain check (ramgen/control/gaincheck.py): its linearization against the controller's
own derivative, its verdict against closed-loop runs, the derived defaults on planar chains,
and the command line."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ramgen.control import gaincheck
from ramgen.scenario.chains import chain_scenario, chain_toml
from ramgen.control.laws import LawOptions
from ramgen.control.layouts import input_layout, state_layout
from ramgen.model.loader import load_model
from ramgen.scenario.parse import scenario_from_dict
from ramgen.sim.simulate import controller_function, gains_vector, initial_state, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios/paper.toml").read_text()
_TABLE = __import__("tomllib").loads(PAPER)["gains"]
# the paper's gains: [gains] with the [gains.paper] entries (L_r = 1, zeta, k0_k), so that the
# robust bound stays small and the joint loop is what the verdicts are about
PAPER_GAINS = {k: v for k, v in _TABLE.items() if not isinstance(v, dict)} | _TABLE.get("paper", {})


@pytest.fixture(scope="module")
def planar4():
    return load_model("planar4")


def planar4_scenario(gm, gains=None, duration=10.0, rate=1000.0):
    return scenario_from_dict(chain_scenario(gm, duration=duration, rate=rate, gains=gains), "<planar4>", gm)


def paper_gains(m, **over):
    return dict(PAPER_GAINS, lambda_fk=[20.0] * m, **over)


def one_sample(sc, q):
    gm = sc.model
    P = gaincheck.Path(t=np.zeros(1), q=q[None], qd=np.zeros((1, gm.n)), qdd=np.zeros((1, gm.n)),
                       m1=gm.tasks[0]["dim"])
    P.M.append(gm.eval("M", q, gaincheck.plant_theta_d(sc)))
    P.J.append(gm.eval("J", q, gm.theta_k))
    return P


def test_joint_loop_is_the_steps_derivative(planar4):
    """The joint loop's A: d tau / d qd of the controller step (CasADi AD, the step's own graph)
    equals -M A at a state with exact estimates, zero task error and qd = 0 (where the Coriolis
    and adaptation terms vanish), for random poses, with D > 0 so the robust term's slope
    D/zeta is in it."""
    gm = planar4
    sc = planar4_scenario(gm, gains=paper_gains(gm.m))
    opts = sc.options
    step = controller_function(gm, opts)
    SL, IL = state_layout(gm, opts), input_layout(gm)
    rng = np.random.default_rng(8)
    checked = 0
    D = rng.uniform(0.1, 1.0, gm.n)
    for _ in range(40):
        q = np.array(sc.q0) + rng.uniform(-0.4, 0.4, gm.n)
        x = gm.eval("x", q, gm.theta_kb)
        st = SL.unpack(initial_state(sc))
        vals = {b.name: np.asarray(st[b.name]) for b in SL.blocks}
        vals.update(theta_d=gm.theta_d, theta_k=gm.theta_k, theta_dk=gm.theta_dk, D=D, started=1.0,
                    x_f=x)
        s0 = SL.pack(vals)
        zi = ca.SX.sym("in", IL.size)
        tau = step(s0, zi, gains_vector(sc))[2][diag_tau(gm)]
        qd_slice = IL.slice("qd")
        dtau = ca.Function("d", [zi], [ca.jacobian(tau, zi)[:, qd_slice.start:qd_slice.stop]])
        u = IL.pack({"t": 0.0, "q": q, "qd": np.zeros(gm.n), "x": x, "xd": x, "xd_dot": np.zeros(gm.m),
                     "xd_ddot": np.zeros(gm.m)})
        diag = np.asarray(step(s0, u, gains_vector(sc))[2]).ravel()
        if diag[diag_mu(gm)] != 1.0:   # mu = 1 is the check's worst case; skip damped poses
            continue
        P = one_sample(sc, q)
        A = gaincheck.joint_matrix(P, 0, sc.gains, D, gm.n)
        got = np.asarray(dtau(u))
        want = -P.M[0] @ A
        assert np.allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max()), (got, want)
        checked += 1
    assert checked >= 20


def diag_tau(gm):
    from ramgen.control.layouts import diag_layout
    s = diag_layout(gm).slice("tau")
    return slice(s.start, s.stop)


def diag_mu(gm):
    from ramgen.control.layouts import diag_layout
    return diag_layout(gm).slice("mu").start


def test_critical_period_is_where_the_sampled_map_loses_stability(planar4):
    """h_c = min 2 Re(l)/|l|^2 over the eigenvalues l of A: the spectral radius of I - h A
    crosses 1 there."""
    gm = planar4
    sc = planar4_scenario(gm, gains=paper_gains(gm.m))
    P = gaincheck.path_samples(sc, 12)
    D0 = np.zeros(gm.n)
    hc, k = gaincheck.joint_hcrit(P, sc.gains, D0, gm.n)
    A = gaincheck.joint_matrix(P, k, sc.gains, D0, gm.n)
    rad = lambda h: np.abs(np.linalg.eigvals(np.eye(gm.n) - h * A)).max()
    assert rad(hc * (1 - 1e-6)) < 1 < rad(hc * (1 + 1e-6))
    for j in range(len(P.t)):   # and it is the smallest over the samples
        Aj = gaincheck.joint_matrix(P, j, sc.gains, D0, gm.n)
        assert np.abs(np.linalg.eigvals(np.eye(gm.n) - hc * (1 - 1e-6) * Aj)).max() < 1
    # the robust term's room: the joint loop holds with D just below it, not just above
    room = gaincheck.robust_room(P, sc.gains, D0, gm.n, sc.h)
    assert gaincheck.joint_hcrit(P, sc.gains, D0 + 0.99 * room, gm.n)[0] > sc.h
    assert gaincheck.joint_hcrit(P, sc.gains, D0 + 1.01 * room, gm.n)[0] < sc.h


def lighter(sc, scale):
    """The same scenario on a plant whose masses and inertias are all times ``scale``
    (theta_d is linear in them)."""
    return replace(sc, plant_theta_d=scale * sc.model.theta_d)


def test_path_damping_is_the_bounded_resolutions():
    """The kinematic path's damped-inverse gains (``damped_gains``, NumPy over the singular
    values) are the bounded resolution's own law (``priority.level_damping``: Gaussian SRI
    plus the b_max floor) to round-off, from deep inside the floor (sigma << 2/b_max) through
    the Gaussian region (sigma ~ eps) to far outside both, with the paper's and other gains."""
    from ramgen.control.priority import Config, level_damping
    from ramgen.control.resolution import LAMBDA_B_C
    cfg = Config("ram", "bounded", LAMBDA_B_C)
    sig = np.concatenate([[0.0, 1e-6], np.geomspace(1e-4, 3.0, 200)])
    for g in ({"lambda_max": 0.1, "eps": 0.04, "b_max": 25.0}, {"lambda_max": 0.3, "eps": 0.1, "b_max": 8.0}):
        den, _, _ = level_damping([float(x) ** 2 for x in sig], dict(g, Delta=2e-3), cfg)
        want = sig / np.array([float(d) for d in den])
        got = gaincheck.damped_gains(sig, g)
        assert np.allclose(got, want, rtol=1e-13, atol=0), np.abs(got / want - 1).max()
        assert got.max() <= g["b_max"] and got[0] == 0.0
        far = sig > 1.0       # no damping at all: the exact inverse's gain 1/sigma
        assert np.allclose(got[far], 1 / sig[far], rtol=2e-16, atol=0)


def test_verdict_agrees_with_the_closed_loop(planar4):
    """Kp just inside the joint loop's bound tracks; well outside it diverges (and the check
    refuses it); the 0.5x-inertia planar4 with the paper's Kp = 20 is refused and diverges at
    1 kHz, and holds at the rate the check names for margin 2."""
    gm = planar4
    base = lighter(planar4_scenario(gm, gains=paper_gains(gm.m), duration=1.0), 0.5)
    f = {x.gain: x for x in gaincheck.check(base)}["Kp"]
    assert f.severity == "refuse" and f.bound < 20.0
    r = simulate(base, progress=False)
    assert r.diverged, "the check refused Kp = 20 but the run held"
    fast = base.with_overrides(rate=float(np.ceil(2 / f.h_crit / 100) * 100))
    assert {x.gain: x for x in gaincheck.check(fast)}["Kp"].severity == "ok"
    r = simulate(fast, progress=False)
    assert not r.diverged
    for c, diverges in ((0.8, False), (1.4, True)):
        gains = dict(base.gains, Kp=c * f.bound * np.eye(gm.n))
        sc = replace(base, gains=gains)
        verdict = {x.gain: x for x in gaincheck.check(sc)}["Kp"]
        assert (verdict.severity == "refuse") == diverges, (c, verdict)
        r = simulate(sc, progress=False)
        assert r.diverged == diverges, (c, f.bound, r.diverged_at)


@pytest.mark.parametrize("scale", [0.6, 0.8, 1.0, 1.2])
def test_verdict_on_lighter_planar4_with_the_paper_gains(scale):
    """The paper's gains on planar4 (tests/test_other_robots.py's circle) at 1 kHz on plants of
    0.6 ... 1.2x the masses and inertias: the check refuses exactly the runs that diverge
    (measured: margin 0.73 and 0.97 diverge at 0.019 and 0.109 s; 1.21 and 1.45 track)."""
    from test_other_robots import scenario as other_scenario
    sc = lighter(other_scenario("planar4", [0.3, 0.6, 0.5, 0.4], duration=2.0), scale)
    refused, _ = gaincheck.problems(gaincheck.check(sc))
    r = simulate(sc, progress=False)
    assert bool(refused) == r.diverged, (scale, [x.message("planar4") for x in refused], r.diverged_at)
    assert r.diverged == (scale < 1.0)


def test_unreachable_motion_is_flagged():
    """planar2 (two links) cannot follow the 0.15 m figure-eight from its pose: the check says
    so first (a warning), instead of only blaming the loops its singular samples upset.  (How
    far it misses is not a stable number: the kinematic path runs through the arm's singular
    pose, where the pseudo-inverse's last bits -- the LAPACK build's -- steer it: 4.1 cm on one
    CPU, over 5 cm on another.  Twice the warning's bound is what the test holds to.)"""
    gm = load_model("planar2")
    sc = scenario_from_dict(chain_scenario(gm), "<planar2>", gm)
    f = gaincheck.check(sc)
    assert f[0].loop == "path" and f[0].severity == "warn" and f[0].value > 2 * gaincheck.REACH_TOL
    assert "not reachable" in f[0].message("planar2")
    reachable = scenario_from_dict(chain_scenario(gm, amplitude=0.03), "<planar2>", gm)
    assert all(x.loop != "path" for x in gaincheck.check(reachable))


def test_paper_scenario_passes_at_1khz(scenario):
    findings = gaincheck.check(scenario)
    refused, _ = gaincheck.problems(findings)
    assert not refused, [x.message("paper") for x in refused]
    joint = next(x for x in findings if x.loop == "joint")
    assert joint.margin > 4


@pytest.fixture(scope="module")
def chains(tmp_path_factory):
    """Generated planar chains (the scaling benchmark's pattern), on demand."""
    out = tmp_path_factory.mktemp("chains")
    made = {}

    def get(n):
        if n not in made:
            src = out / f"chain{n}.toml"
            src.write_text(chain_toml(n))
            env = dict(os.environ, PYTHONHASHSEED="0")
            p = subprocess.run([sys.executable, "-m", "ramgen.derive", "--out", str(out / "gen"), str(src)],
                               env=env, capture_output=True, text=True, timeout=600)
            assert p.returncode == 0, p.stderr
            made[n] = load_model(f"chain{n}", out / "gen")
        return made[n]
    return get


def derived_run(gm, rate=1000.0):
    from ramgen.sim.cbackend import simulate_c
    sc = scenario_from_dict(chain_scenario(gm, duration=10.0, rate=rate), f"<chain{gm.n}>", gm)
    assert set(sc.derived) >= {"Kp", "Km1", "alpha", "nu", "L_r"}
    refused, _ = gaincheck.problems(gaincheck.check(sc))
    assert not refused, [x.message(gm.name) for x in refused]
    r = simulate_c(sc)
    assert not r.diverged, (gm.name, r.diverged_at, r.divergence_reason)
    e = (r.xd - r.x)[r.t >= 1.0, :2]
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    assert np.all(rms < 3e-3), (gm.name, rms)
    return sc, r, rms


def test_derived_defaults_hold_on_chain3(chains):
    """The 3-link chain, every gain derived, at 1 kHz on the figure-eight with the disturbance:
    no divergence, RMS tip error after 1 s below 3 mm (measured: README table)."""
    derived_run(chains(3))


@pytest.mark.slow
@pytest.mark.parametrize("n", [4, 5, 6, 7])
def test_derived_defaults_hold_on_longer_chains(chains, n):
    derived_run(chains(n))


def test_derived_gains_follow_the_rate(planar4):
    """At 100 Hz the derived Kp is limited by the rate (joint margin 4), at 1 kHz by the
    bandwidth 5 alpha; an override of the rate derives them again."""
    gm = planar4
    sc = planar4_scenario(gm)
    slow = sc.with_overrides(rate=100.0)
    kp1, kp01 = np.linalg.norm(sc.gains["Kp"]), np.linalg.norm(slow.gains["Kp"])
    assert kp01 < kp1
    j1 = next(x for x in gaincheck.check(sc) if x.loop == "joint")
    j01 = next(x for x in gaincheck.check(slow) if x.loop == "joint")
    assert j1.margin > gaincheck.DERIVE_MARGIN
    assert j01.margin == pytest.approx(gaincheck.DERIVE_MARGIN, rel=0.02)
    given = planar4_scenario(gm, gains={"Kp": 7.0}).with_overrides(rate=100.0)
    assert "Kp" not in given.derived and np.allclose(given.gains["Kp"], 7.0 * np.eye(gm.n))


# ------------------------------------------------------------------ command line

def ramgen(*args):
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def test_check_gains_command(tmp_path):
    p = ramgen("check-gains", "--json", tmp_path / "c.json")
    assert p.returncode == 0, p.stderr
    assert "joint | Kp | 20" in p.stdout
    rows = json.loads((tmp_path / "c.json").read_text())["findings"]
    assert {r["loop"] for r in rows} >= {"joint", "task", "theta_d adaptation", "theta_dk adaptation"}
    assert all(r["severity"] != "refuse" for r in rows)


def test_refusal_one_line_exit_2_nothing_written(tmp_path):
    bad = tmp_path / "stiff.toml"
    bad.write_text(PAPER.replace("Kp = 20.0 ", "Kp = 400.0 ", 1))
    out = tmp_path / "out"
    p = ramgen("simulate", "--scenario", bad, "--duration", "0.05", "--out", out, "--no-progress")
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "gains.Kp = 400" in lines[0] and "Hz" in lines[0] and str(bad) in lines[0], p.stderr
    assert "Traceback" not in p.stderr and not out.exists()
    p = ramgen("check-gains", "--scenario", bad)
    assert p.returncode == 2 and "gains.Kp = 400" in p.stderr
    p = ramgen("simulate", "--scenario", bad, "--duration", "0.05", "--out", out, "--no-progress", "--force")
    assert p.returncode in (0, 3), p.stderr
    assert "warning:" in p.stderr and (out / "metrics.json").exists()
    warn = tmp_path / "warn.toml"
    warn.write_text(PAPER.replace("Kp = 20.0 ", "Kp = 400.0 ", 1).replace('law = "default"',
                                                                          'law = "default"\ngain_check = "warn"', 1))
    p = ramgen("simulate", "--scenario", warn, "--duration", "0.05", "--out", tmp_path / "o2", "--no-progress")
    assert p.returncode in (0, 3) and "warning:" in p.stderr


@pytest.mark.parametrize("edit,field", [
    (('law = "default"', 'law = "default"\ngain_check = "maybe"'), "scenario.gain_check"),
    (("Kp = 20.0 ", "Kp = -1.0 "), "gains.Kp"),
])
def test_bad_input_one_line(tmp_path, edit, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.replace(*edit, 1))
    for cmd in ("check-gains", "simulate"):
        p = ramgen(cmd, "--scenario", bad, *(("--out", tmp_path / "o") if cmd == "simulate" else ()))
        assert p.returncode == 2
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and field in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()


def test_omitted_gains_are_derived_and_stated(tmp_path):
    sc = tmp_path / "nokp.toml"
    sc.write_text(PAPER.replace("Kp = 20.0 ", "# Kp derived ", 1).replace("nu = 5e-5 ", "# nu derived ", 1))
    out = tmp_path / "out"
    p = ramgen("simulate", "--scenario", sc, "--duration", "0.2", "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "derived gains" in p.stderr and "Kp = [" in p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["gains_derived"]) == {"Kp", "nu"}
    assert np.array(m["gains_derived"]["Kp"]).shape == (3, 3)


def test_robust_bound_loop_models_the_default_laws_filter(scenario):
    """Item 6 of the check: the share of the relay's 2-cycle that reaches the bound's driver is
    the held filter's gain at the Nyquist frequency, tanh(h / (2 T_D)) (checked by running the
    filter on +-1 until it settles), 1 for the paper law; the paper scenario's L_r = 200 then
    holds with margin > 2 in the default law (the bound 2 N l_min(M) / (h g)), while the paper
    law, driven by s_q itself, still gets the plain bound 2 N l_min(M) / h."""
    from ramgen.control.adaptation import robust_driver
    h, T_D = scenario.h, 0.05
    s_f = 0.0
    for k in range(4000):
        s_f = float(robust_driver(ca.DM((-1.0) ** k), ca.DM(s_f), h, T_D))
    assert abs(abs(s_f) - np.tanh(h / (2 * T_D))) <= 1e-12
    assert gaincheck.robust_drive(1.0, h, T_D) == pytest.approx(h * np.tanh(h / (2 * T_D)), rel=1e-15)
    assert gaincheck.robust_drive(3.0, h, None) == 3.0 * h
    f = next(x for x in gaincheck.check(scenario) if x.loop == "robust-bound adaptation")
    P = gaincheck.path_samples(scenario)
    lmin = min(np.linalg.eigvalsh(M).min() for M in P.M)
    N = float(scenario.gains["N"][0, 0])
    assert f.severity == "ok" and f.margin > 2 and f.value == 200.0
    assert f.bound == pytest.approx(2 * N * lmin / (h * np.tanh(h / (2 * scenario.gains["T_D"][0, 0]))), rel=1e-12)
    paper = scenario.with_overrides(law="paper")
    fp = next(x for x in gaincheck.check(paper) if x.loop == "robust-bound adaptation")
    assert fp.bound == pytest.approx(2 * N * lmin / h, rel=1e-12)


def test_check_table_bound_column_reads_as_a_bound(scenario):
    """The bound column says the relation (T_ gains: a lower bound) and '-' where the loop
    has margin and no bound was searched, never a bound equal to the value by default."""
    findings = gaincheck.check(scenario)
    text = gaincheck.table(findings)
    assert "bound at this rate" in text and "holds below" not in text
    rows = {ln.split(" | ")[1]: ln.split(" | ") for ln in text.splitlines()[1:] if " | " in ln}
    assert rows["T_v"][3].startswith("T_v > ") and rows["L_r"][3].startswith("L_r < ")
    assert rows["Kp"][3] == "-" and "not searched" in text
    for f in findings:
        assert not (np.isfinite(f.bound) and f.bound == f.value), (f.loop, f.bound)


def test_a_short_run_is_not_judged_inside_its_start_up_transient(scenario):
    """--duration 0.2: the kinematic path is still closing the paper's 3 cm initial offset at
    alpha = 10 (e^-1 of it at 0.1 s): not a reach warning; 5/alpha = 0.5 s is where the check
    starts judging (a full run is judged from there on, and the paper's path is reachable)."""
    short = scenario.with_overrides(duration=0.2)
    assert all(x.loop != "path" for x in gaincheck.check(short))
    assert all(x.loop != "path" for x in gaincheck.check(scenario))


def test_theta_k_worst_case_names_the_lever_that_lifts_it(scenario):
    """With P_k at its bound k0_k = 30 in every direction (the designer's worst case) the
    paper scenario's theta_k loop is at margin 0.68: no Rk lifts it to margin 2 (the tracking
    term 2 alpha Y1^T Km1 Y1 does not scale with Rk: halving Rk leaves margin 0.64), so the
    finding names k0_k with the bound it states, and k0_k just below that bound gives margin 2."""
    P = gaincheck.path_samples(scenario)
    alpha = float(scenario.gains["alpha"][0, 0])

    def worst(sc):
        return gaincheck._theta_k_finding(sc, P, sc.gains, alpha, predicted=False)
    f = worst(scenario)
    assert f.severity == "warn" and f.gain == "k0_k" and f.value == 30.0 and 3.67 < f.bound < 30.0
    assert 0.6 < f.margin < 0.75
    assert f"k0_k < {f.bound:.4g}" in f.message("paper")
    half = replace(scenario, gains={**scenario.gains, "Rk": scenario.gains["Rk"] / 2})
    assert worst(half).margin < 2
    lifted = replace(scenario, gains={**scenario.gains, "k0_k": np.array([[0.99 * f.bound]])})
    g = worst(lifted)
    assert g.severity == "ok" and g.margin >= 2


def test_predicted_theta_k_gain_is_the_runs(scenario):
    """The check's P_k along the path (the BGF recursion run over the path's W_k from P_k(0))
    against the P_k the closed-loop run (C backend) reaches: the spectral norm within 5 % at
    every second of the run (measured 28.8 against 28.8 at 10 s, 3.6 % apart at worst), and with it the theta_k loop
    passes at margin > 2 where the worst case (P_k at k0_k in every direction) gave 0.68."""
    from ramgen.sim.cbackend import simulate_c
    P = gaincheck.path_samples(scenario)
    g = scenario.gains
    pred = gaincheck.predicted_gain(P, np.asarray(scenario.estimates["P_k"], float), g["Rk"],
                                    float(g["lambda_k"][0, 0]), float(g["k0_k"][0, 0]))
    r = simulate_c(scenario)
    p = len(scenario.model.theta_k)
    for t in (1.0, 2.0, 5.0, 8.0, 9.9):
        k = int(np.argmin(np.abs(P.t - t)))
        i = int(np.argmin(np.abs(r.t - P.t[k])))
        run = np.linalg.norm(r.state["P_k"][i].reshape(p, p), 2)
        assert abs(np.linalg.norm(pred[k], 2) / run - 1) < 0.05, (t, np.linalg.norm(pred[k], 2), run)
    f = next(x for x in gaincheck.check(scenario, P) if x.loop == "theta_k adaptation")
    assert f.severity == "ok" and f.margin > 2 and "predicted" in f.note


def test_paper_scenario_has_no_warning(scenario):
    """The shipped scenario with its explicit gains: no loop below margin 2 (the coupling loop
    at 2.02 with the arm's velocity through the joint loop, 1.95 with the path's q'; the run's
    own states give 2.08)."""
    findings = gaincheck.check(scenario)
    assert not any(f.severity != "ok" for f in findings), [f.message("paper") for f in findings if f.severity != "ok"]
    dk = next(x for x in findings if x.loop == "theta_dk adaptation")
    assert 2.0 <= dk.margin < 2.2


def test_a_path_without_its_whole_arrays_takes_the_isotropic_bound(scenario):
    """A Path built from samples alone (no whole-path q, q', W_k) cannot run the BGF recursion:
    the theta_k loop takes P0 I as before (a warning at margin 0.68 on the paper scenario, not
    a refusal), the coupling loop the samples' q'."""
    P = gaincheck.path_samples(scenario)
    bare = replace(P, Q=None, QD=None, Wk_all=None, index=None)
    findings = gaincheck.check(scenario, bare)
    k = next(x for x in findings if x.loop == "theta_k adaptation")
    assert k.severity == "warn" and 0.6 < k.margin < 0.75
    dk = next(x for x in findings if x.loop == "theta_dk adaptation")
    assert 1.9 < dk.margin < 2.0   # the path's own q' (1.95), not the arm's (2.02)

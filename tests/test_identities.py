"""Numeric identity tests of the derived model (generated CasADi Functions).

Every identity is checked on N_STATES random states per robot (paper_arm, planar2, planar4
via the ``gmodel`` fixture).  Errors are measured as

    relative error = max|value - reference| / max(1, max|reference|)

and, run with ``pytest -s``, each check prints its measured error.

Independence: where an identity needs Mdot or a Jacobian, it is obtained by automatic
differentiation (casadi.jacobian / jtimes) of the generated ``M`` / ``x`` Functions, or by
finite differences, never from the derivation's own symbolic Mdot/C/J formulas.  The
rigid-body test at the end rebuilds M, g and x from the robot description (TOML) with
plain numpy, without the equivalent-link algebra or theta_d grouping of the derivation.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ramgen.control.laws import known_rows
from ramgen.model.loader import load_model

# Identities that hold exactly in real arithmetic, evaluated with the generated expanded
# trig/polynomial formulas on O(1) states: round-off is at most a few hundred ulps
# (measured <= ~1e-14), so 1e-10 leaves a wide margin while any wrong coefficient, sign or
# missing term shows up at >= 1e-4.
RTOL = 1e-10
# Symmetry of M is a structural property of the generated code (both triangles come from
# the same Hessian entry), so only a couple of ulps of slack.
SYM_TOL = 1e-14
# Central differences with h = 1e-6: truncation h^2/6 |x'''| ~ 2e-13 plus cancellation
# eps |x| / h ~ 2e-16 * 1 / 1e-6 = 2e-10; 1e-8 keeps a 50x margin over the worst case.
FD_STEP = 1e-6
FD_TOL = 1e-8
# Exact AD Jacobian vs generated J: pure round-off, O(1e-15); 1e-12 as asked.
AD_TOL = 1e-12
# Filtered-regressor identities along a DOP853 run (rtol = atol = 1e-12): the identity
# error e obeys de/dt = -lambda e + (integration defect), so it does not accumulate; states
# (the W entries) reach O(10), hence absolute defects of O(1e-11).  1e-9 leaves margin.
SIM_TOL = 1e-9

N_STATES = 200


# ---------------------------------------------------------------------------- helpers

def rel_err(value, reference) -> float:
    value, reference = np.asarray(value, float), np.asarray(reference, float)
    return float(np.max(np.abs(value - reference)) / max(1.0, float(np.max(np.abs(reference)))))


def report(label: str, gmodel, err: float, tol: float):
    print(f"[identity] {label:<44s} {gmodel.name:<10s} max rel err = {err:.3e} (tol {tol:.0e})")


def check(label: str, gmodel, err: float, tol: float):
    report(label, gmodel, err, tol)
    assert err <= tol, f"{gmodel.name}: {label}: relative error {err:.3e} > {tol:.0e}"


def batch(gmodel, quantity: str, *args) -> np.ndarray:
    """Evaluate ``quantity`` on a batch with ``f.map``: per-state arguments have shape
    (N, rows) or (N, rows, cols); 1-D arguments (parameter vectors) are shared.
    Returns an array of shape (N, rows_out, cols_out) (first output only)."""
    sizes = [a.shape[0] for a in map(np.asarray, args) if np.ndim(a) > 1]
    N = sizes[0]
    cols_in = []
    for a in args:
        a = np.asarray(a, float)
        if a.ndim == 1:
            cols_in.append(a)
        elif a.ndim == 2:
            cols_in.append(a.T)
        else:
            cols_in.append(a.transpose(1, 0, 2).reshape(a.shape[1], N * a.shape[2]))
    f = gmodel.f(quantity)
    out = np.asarray(f.map(N)(*cols_in))
    r, c = f.size1_out(0), f.size2_out(0)
    return out.reshape(r, N, c).transpose(1, 0, 2)


def mv(A, v):
    """Batched matrix-vector product: (N, r, c) x (N, c) -> (N, r)."""
    return np.einsum("nij,nj->ni", A, v)


def random_states(gmodel, rng, N=N_STATES):
    n, m = gmodel.n, gmodel.m
    return {
        "q": rng.uniform(-math.pi, math.pi, (N, n)),
        "qd": rng.uniform(-2.0, 2.0, (N, n)),
        "qdd": rng.uniform(-5.0, 5.0, (N, n)),
        "qdr": rng.uniform(-2.0, 2.0, (N, n)),
        "qddr": rng.uniform(-5.0, 5.0, (N, n)),
        "G": rng.normal(0.0, 1.0, (N, n, m)),
        "v": rng.normal(0.0, 1.0, (N, n)),
    }


def ad_mdot(gmodel) -> ca.Function:
    """Mdot(q, qd) = sum_k dM/dq_k qd_k by exact AD of the generated M Function."""
    q, qd = ca.SX.sym("q", gmodel.n), ca.SX.sym("qd", gmodel.n)
    M = gmodel.f("M")(q, gmodel.theta_d)
    Mdot = ca.reshape(ca.mtimes(ca.jacobian(ca.vec(M), q), qd), gmodel.n, gmodel.n)
    return ca.Function("Mdot_ad", [q, qd], [Mdot])


def ad_jacobian_x(gmodel) -> ca.Function:
    """dx/dq by exact AD of the generated x Function (true base kinematic parameters)."""
    q = ca.SX.sym("q", gmodel.n)
    return ca.Function("Jx_ad", [q], [ca.jacobian(gmodel.f("x")(q, gmodel.theta_kb), q)])


def batch_fn(f: ca.Function, *args) -> np.ndarray:
    N = np.asarray(args[0]).shape[0]
    out = np.asarray(f.map(N)(*[np.asarray(a, float).T for a in args]))
    r, c = f.size1_out(0), f.size2_out(0)
    return out.reshape(r, N, c).transpose(1, 0, 2)


@pytest.fixture(scope="module")
def paper():
    return load_model("paper_arm")


# ------------------------------------------------------------------- 1. Yd regressor

def test_Yd_inverse_dynamics(gmodel, rng):
    s = random_states(gmodel, rng)
    q, qd, qdd = s["q"], s["qd"], s["qdd"]
    M = batch(gmodel, "M", q, gmodel.theta_d)
    C = batch(gmodel, "C", q, qd, gmodel.theta_d)
    g = batch(gmodel, "g", q, gmodel.theta_d)[:, :, 0]
    Yd = batch(gmodel, "Yd", q, qd, qdd)
    ref = mv(M, qdd) + mv(C, qd) + g
    check("Yd theta_d = M qdd + C qd + g", gmodel, rel_err(Yd @ gmodel.theta_d, ref), RTOL)


def test_fd_and_nle_consistent(gmodel, rng):
    """fd inverts the dynamics (M fd + C qd + g = tau) and nle = C qd + g."""
    s = random_states(gmodel, rng)
    q, qd = s["q"], s["qd"]
    tau = rng.uniform(-5.0, 5.0, q.shape)
    M = batch(gmodel, "M", q, gmodel.theta_d)
    C = batch(gmodel, "C", q, qd, gmodel.theta_d)
    g = batch(gmodel, "g", q, gmodel.theta_d)[:, :, 0]
    nle = batch(gmodel, "nle", q, qd, gmodel.theta_d)[:, :, 0]
    qdd = batch(gmodel, "fd", q, qd, tau, gmodel.theta_d)[:, :, 0]
    check("nle = C qd + g", gmodel, rel_err(nle, mv(C, qd) + g), RTOL)
    check("M fd(tau) + C qd + g = tau", gmodel, rel_err(mv(M, qdd) + mv(C, qd) + g, tau), RTOL)


# ------------------------------------------------------------------ 2. Ydr regressor

def test_Ydr_slotine_li(gmodel, rng):
    s = random_states(gmodel, rng)
    q, qd, qdr, qddr = s["q"], s["qd"], s["qdr"], s["qddr"]
    M = batch(gmodel, "M", q, gmodel.theta_d)
    C = batch(gmodel, "C", q, qd, gmodel.theta_d)
    g = batch(gmodel, "g", q, gmodel.theta_d)[:, :, 0]
    Ydr = batch(gmodel, "Ydr", q, qd, qdr, qddr)
    ref = mv(M, qddr) + mv(C, qdr) + g
    check("Ydr theta_d = M qddr + C qdr + g", gmodel, rel_err(Ydr @ gmodel.theta_d, ref), RTOL)


# --------------------------------------------------------- 3. Ya, Yb filter regressors

def test_Ya_Yb_filter_regressors(gmodel, rng):
    s = random_states(gmodel, rng)
    q, qd = s["q"], s["qd"]
    M = batch(gmodel, "M", q, gmodel.theta_d)
    C = batch(gmodel, "C", q, qd, gmodel.theta_d)
    g = batch(gmodel, "g", q, gmodel.theta_d)[:, :, 0]
    Mdot = batch_fn(ad_mdot(gmodel), q, qd)
    Ya = batch(gmodel, "Ya", q, qd)
    Yb = batch(gmodel, "Yb", q, qd)
    check("Ya theta_d = M qd", gmodel, rel_err(Ya @ gmodel.theta_d, mv(M, qd)), RTOL)
    check("Yb theta_d = -Mdot qd + C qd + g", gmodel,
          rel_err(Yb @ gmodel.theta_d, -mv(Mdot, qd) + mv(C, qd) + g), RTOL)
    # SPEC's equivalent form: Yb theta_d = g - C^T qd (uses Mdot = C + C^T).
    check("Yb theta_d = g - C^T qd", gmodel,
          rel_err(Yb @ gmodel.theta_d, g - mv(C.transpose(0, 2, 1), qd)), RTOL)


def test_ad_mdot_matches_finite_difference(gmodel, rng):
    """Sanity check of the AD Mdot used above: central difference of M along q + t qd."""
    s = random_states(gmodel, rng)
    q, qd = s["q"], s["qd"]
    h = 1e-5
    Mp = batch(gmodel, "M", q + h * qd, gmodel.theta_d)
    Mm = batch(gmodel, "M", q - h * qd, gmodel.theta_d)
    # truncation h^2/6 |M'''| |qd|^3 ~ 1e-10 * O(10), cancellation eps |M| / h ~ 1e-11 * O(3)
    check("AD Mdot = FD Mdot (h=1e-5)", gmodel,
          rel_err((Mp - Mm) / (2 * h), batch_fn(ad_mdot(gmodel), q, qd)), 1e-8)


# ------------------------------------------------------ 4. Mdot - 2C skew-symmetric

def test_Mdot_minus_2C_skew(gmodel, rng):
    s = random_states(gmodel, rng)
    q, qd, v = s["q"], s["qd"], s["v"]
    C = batch(gmodel, "C", q, qd, gmodel.theta_d)
    Mdot = batch_fn(ad_mdot(gmodel), q, qd)
    S = Mdot - 2 * C
    scale = max(1.0, float(np.max(np.abs(Mdot))))
    err_sym = float(np.max(np.abs(S + S.transpose(0, 2, 1)))) / scale
    check("(Mdot-2C) + (Mdot-2C)^T = 0", gmodel, err_sym, RTOL)
    quad = np.einsum("ni,nij,nj->n", v, S, v)
    vscale = max(1.0, float(np.max(np.abs(np.einsum("ni,nij,nj->n", v, Mdot, v)))))
    check("v^T (Mdot-2C) v = 0", gmodel, float(np.max(np.abs(quad))) / vscale, RTOL)


# ------------------------------------------------------------------ 5. M SPD

def test_M_symmetric_positive_definite(gmodel, rng):
    q = random_states(gmodel, rng)["q"]
    M = batch(gmodel, "M", q, gmodel.theta_d)
    check("M = M^T", gmodel, rel_err(M, M.transpose(0, 2, 1)), SYM_TOL)
    eig = np.linalg.eigvalsh(M)
    print(f"[identity] {'min eig M':<44s} {gmodel.name:<10s} {eig.min():.4e}")
    assert eig.min() > 0.0
    # a Cholesky factorisation exists for every state
    np.linalg.cholesky(M)


# ------------------------------------------------------------------ 6. task Jacobians

def test_J_equals_derivative_of_x(gmodel, rng):
    q = random_states(gmodel, rng)["q"]
    N, n = q.shape
    J = batch(gmodel, "J", q, gmodel.theta_k)
    assert J.shape == (N, gmodel.m, n)
    fd = np.empty_like(J)
    for k in range(n):
        e = np.zeros(n)
        e[k] = FD_STEP
        xp = batch(gmodel, "x", q + e, gmodel.theta_kb)[:, :, 0]
        xm = batch(gmodel, "x", q - e, gmodel.theta_kb)[:, :, 0]
        fd[:, :, k] = (xp - xm) / (2 * FD_STEP)
    check("J = central FD of x (h=1e-6)", gmodel, rel_err(J, fd), FD_TOL)
    check("J = AD jacobian of x", gmodel, rel_err(J, batch_fn(ad_jacobian_x(gmodel), q)), AD_TOL)
    # each task's rows sit where the manifest says
    assert sum(t["dim"] for t in gmodel.tasks) == gmodel.m
    assert [t["row"] for t in gmodel.tasks] == list(np.cumsum([0] + [t["dim"] for t in gmodel.tasks])[:-1])


def test_theta_k_are_monomials_of_base(gmodel):
    """theta_k (used by J) and theta_kb (used by x) describe the same geometry."""
    kb = dict(zip(gmodel.names("kin_base"), gmodel.theta_kb))
    for name, mono, val in zip(gmodel.names("theta_k"), gmodel.manifest["theta_k_monomials"],
                               gmodel.theta_k):
        prod = 1.0
        for factor in mono.split("*"):
            base, _, power = factor.partition("^")
            prod *= kb[base] ** int(power or 1)
        assert abs(prod - val) <= 1e-15 * max(1.0, abs(val)), name


# ------------------------------------------------------------------ 7. Yk

def test_Yk_task_velocity(gmodel, rng):
    s = random_states(gmodel, rng)
    q, qd = s["q"], s["qd"]
    J = batch(gmodel, "J", q, gmodel.theta_k)
    Yk = batch(gmodel, "Yk", q, qd)
    # joint tasks (posture) are known exactly: their J rows are unit rows, their Y_k rows zero
    J0 = np.zeros_like(J)
    for r in known_rows(gmodel):
        assert not Yk[:, r].any() and np.all(np.abs(J[:, r]).sum(axis=1) == 1.0) and np.all(J[:, r].max(axis=1) == 1)
        J0[:, r] = J[:, r]
    check("Yk theta_k = J qd", gmodel, rel_err(Yk @ gmodel.theta_k + mv(J0, qd), mv(J, qd)), RTOL)


# --------------------------------------------------- 8. theta_dk and the coupling term

def test_theta_dk_matches_coupling_structure(gmodel):
    td, tk = gmodel.theta_d, gmodel.theta_k
    expect = np.array([sum(td[i] * tk[j] for i, j in c["pairs"]) for c in gmodel.manifest["coupling"]])
    check("theta_dk = merged theta_d (x) theta_k", gmodel, rel_err(gmodel.theta_dk, expect), RTOL)
    pairs = [tuple(p) for c in gmodel.manifest["coupling"] for p in c["pairs"]]
    assert len(pairs) == len(set(pairs)), "a (theta_d, theta_k) pair is used twice"


def _coupling_columns(gmodel, q, qd, G):
    """Reference Ybar built from M alone.  M is linear in theta_d, so dM/dtheta_d,i is
    M(q, e_i); column (i, j) is dM_i G Yk e_j.  Returns (dM (pd, N, n, n), Yk, the
    per-pair columns {(i, j): (N, n)})."""
    pd = len(gmodel.theta_d)
    dM = np.stack([batch(gmodel, "M", q, np.eye(pd)[i]) for i in range(pd)])
    Yk = batch(gmodel, "Yk", q, qd)
    pair_col = {(i, j): mv(dM[i], mv(G, Yk[:, :, j]))
                for i in range(pd) for j in range(len(gmodel.theta_k))}
    return dM, Yk, pair_col


def test_coupling_structure(gmodel, rng):
    """The manifest's coupling structure (kept / merged (i, j) pairs) and theta_dk are right:
    merged pairs have identical columns, dropped pairs are identically zero, kept columns
    are nonzero and pairwise distinct, and sum_c col_c theta_dk,c = M G Yk theta_k."""
    s = random_states(gmodel, rng)
    q, qd, G = s["q"], s["qd"], s["G"]
    N, n = q.shape
    pd = len(gmodel.theta_d)
    dM, Yk, pair_col = _coupling_columns(gmodel, q, qd, G)
    dM_gen = batch(gmodel, "dM", q).reshape(N, n, pd, n).transpose(2, 0, 1, 3)
    check("dM slices = M(q, e_i)", gmodel, rel_err(dM_gen, dM), RTOL)
    coupling = gmodel.manifest["coupling"]
    for c in coupling:
        first = pair_col[tuple(c["pairs"][0])]
        for p in c["pairs"][1:]:
            assert rel_err(pair_col[tuple(p)], first) <= RTOL, f"{c['name']}: merged columns differ"
    kept = {tuple(p) for c in coupling for p in c["pairs"]}
    for p, col in pair_col.items():
        if p not in kept:
            assert np.max(np.abs(col)) <= 1e-14, f"dropped column {p} is not identically zero"
    rep = np.stack([pair_col[tuple(c["pairs"][0])] for c in coupling], axis=-1)   # (N, n, p_dk)
    flat = rep.transpose(2, 0, 1).reshape(rep.shape[2], -1)
    assert np.min(np.max(np.abs(flat), axis=1)) > 1e-6, "an identically-zero column was kept"
    for a in range(len(flat) - 1):
        assert np.min(np.max(np.abs(flat[a + 1:] - flat[a]), axis=1)) > 1e-6, \
            f"coupling column {a} duplicates a later one (should be merged)"
    M = batch(gmodel, "M", q, gmodel.theta_d)
    ref = mv(M, mv(G, Yk @ gmodel.theta_k))
    check("M G Yk th_k = sum_c col_c th_dk,c", gmodel, rel_err(rep @ gmodel.theta_dk, ref), RTOL)


def test_Ybar_coupling_regressor(gmodel, rng):
    """The generated Ybar Function: M G Yk theta_k = Ybar(q, qd, G) theta_dk, and each of
    its columns is the (common) column dM_i G Yk e_j of the pairs merged into it."""
    s = random_states(gmodel, rng)
    q, qd, G = s["q"], s["qd"], s["G"]
    M = batch(gmodel, "M", q, gmodel.theta_d)
    Yk = batch(gmodel, "Yk", q, qd)
    Ybar = batch(gmodel, "Ybar", q, qd, G)
    ref = mv(M, mv(G, Yk @ gmodel.theta_k))
    err_identity = rel_err(Ybar @ gmodel.theta_dk, ref)
    _, _, pair_col = _coupling_columns(gmodel, q, qd, G)
    rep = np.stack([pair_col[tuple(c["pairs"][0])] for c in gmodel.manifest["coupling"]], axis=-1)
    err_cols = rel_err(Ybar, rep)
    report("Ybar columns = dM_i G Yk e_j", gmodel, err_cols, RTOL)
    check("M G Yk theta_k = Ybar theta_dk", gmodel, err_identity, RTOL)
    check("Ybar columns = dM_i G Yk e_j", gmodel, err_cols, RTOL)


def test_full_reference_identity(gmodel, rng):
    """SPEC: qddr = qddr0 + G xdot, xdot = J qd;
    M qddr + C qdr + g = Ydr(q, qd, qdr, qddr0) theta_d + Ybar(q, qd, G) theta_dk, with the
    known task velocities (joint tasks) moved into qddr0 as the law does."""
    s = random_states(gmodel, rng)
    q, qd, qdr, qddr0, G = s["q"], s["qd"], s["qdr"], s["qddr"], s["G"]
    J = batch(gmodel, "J", q, gmodel.theta_k)
    qddr = qddr0 + mv(G, mv(J, qd))
    kn = known_rows(gmodel)
    qddr0 = qddr0 + mv(G[:, :, kn], mv(J[:, kn], qd))
    M = batch(gmodel, "M", q, gmodel.theta_d)
    C = batch(gmodel, "C", q, qd, gmodel.theta_d)
    g = batch(gmodel, "g", q, gmodel.theta_d)[:, :, 0]
    lhs = mv(M, qddr) + mv(C, qdr) + g
    rhs = batch(gmodel, "Ydr", q, qd, qdr, qddr0) @ gmodel.theta_d \
        + batch(gmodel, "Ybar", q, qd, G) @ gmodel.theta_dk
    check("M qddr + C qdr + g = Ydr th_d + Ybar th_dk", gmodel, rel_err(rhs, lhs), RTOL)


# ------------------------------------------------------- 9. filtered regressors (sim)

LF, LF_K, T_END, N_SAMPLES = 2.0, 20.0, 2.5, 250


def _sim_rhs(gmodel, amp, omega, phase, kd):
    """One SX Function for the plant + all filter states (a single call per RHS)."""
    n, m = gmodel.n, gmodel.m
    pd, pk = len(gmodel.theta_d), len(gmodel.theta_k)
    sizes = [n, n, n, n * pd, n * pd, m, m * pk]
    t, z = ca.SX.sym("t"), ca.SX.sym("z", sum(sizes))
    parts = ca.vertsplit(z, list(np.cumsum([0] + sizes)))
    q, qd, yd, W1, W2, xf, Wk = parts
    W1, W2, Wk = ca.reshape(W1, n, pd), ca.reshape(W2, n, pd), ca.reshape(Wk, m, pk)
    # gravity compensation + sinusoids + light damping: smooth, bounded motion
    tau = gmodel.f("g")(q, gmodel.theta_d) + amp * ca.sin(omega * t + phase) - kd * qd
    qdd = gmodel.f("fd")(q, qd, tau, gmodel.theta_d)
    Ya, Yb = gmodel.f("Ya")(q, qd), gmodel.f("Yb")(q, qd)
    x, Yk = gmodel.f("x")(q, gmodel.theta_kb), gmodel.f("Yk")(q, qd)
    dz = ca.vertcat(qd, qdd, LF * (tau - yd), ca.vec(LF * (Ya - W1)), ca.vec(LF * (Yb - W2)),
                    LF_K * (x - xf), ca.vec(LF_K * (Yk - Wk)))
    return ca.Function("rhs", [t, z], [dz]), sizes


def test_filtered_regressors_along_trajectory(gmodel):
    n, m = gmodel.n, gmodel.m
    pd, pk = len(gmodel.theta_d), len(gmodel.theta_k)
    q0 = np.array([math.pi / 3, -math.pi / 2, -math.pi / 6, 0.4, -0.3])[:n]
    qd0 = np.array([0.3, -0.2, 0.4, -0.1, 0.2])[:n]
    Mdiag = np.diag(gmodel.eval("M", q0, gmodel.theta_d))
    amp = 2.0 * Mdiag                                   # ~2 rad/s^2 of commanded acceleration
    omega = 2 * math.pi * np.array([0.5, 0.7, 0.9, 1.1, 1.3])[:n]
    phase = 0.7 * np.arange(n)
    kd = 1.5 * Mdiag                                    # light damping
    rhs, sizes = _sim_rhs(gmodel, amp, omega, phase, kd)
    Ya0 = gmodel.eval("Ya", q0, qd0)
    z0 = np.concatenate([q0, qd0, np.zeros(n), Ya0.ravel(order="F"), np.zeros(n * pd),
                         gmodel.eval("x", q0, gmodel.theta_kb), np.zeros(m * pk)])
    t_eval = np.linspace(0.0, T_END, N_SAMPLES + 1)
    sol = solve_ivp(lambda t, z: np.asarray(rhs(t, z)).ravel(), (0.0, T_END), z0, method="DOP853",
                    t_eval=t_eval, rtol=1e-12, atol=1e-12)
    assert sol.success, sol.message
    Z = sol.y.T
    idx = np.cumsum([0] + sizes)
    q, qd, yd, W1, W2, xf, Wk = (Z[:, idx[k]:idx[k + 1]] for k in range(len(sizes)))
    N = len(Z)
    W1 = W1.reshape(N, pd, n).transpose(0, 2, 1)       # column-major vec -> (N, n, pd)
    W2 = W2.reshape(N, pd, n).transpose(0, 2, 1)
    Wk = Wk.reshape(N, pk, m).transpose(0, 2, 1)
    print(f"[identity] {'sim: max |qd| [rad/s]':<44s} {gmodel.name:<10s} {np.max(np.abs(qd)):.3f}")
    assert np.max(np.abs(qd)) < 20.0, "the test trajectory is not moderate"

    Ya = batch(gmodel, "Ya", q, qd)
    Wd = LF * (Ya - W1) + W2
    check("y_d = W_d theta_d (DOP853 1e-12)", gmodel, rel_err(Wd @ gmodel.theta_d, yd), SIM_TOL)
    x = batch(gmodel, "x", q, gmodel.theta_kb)[:, :, 0]
    yk = LF_K * (x - xf)
    rows = [r for r in range(m) if r not in known_rows(gmodel)]   # joint tasks: no prediction (law: e_k = 0)
    check("y_k = W_k theta_k (DOP853 1e-12)", gmodel, rel_err((Wk @ gmodel.theta_k)[:, rows], yk[:, rows]), SIM_TOL)
    # the identities are not trivially 0 = 0
    assert np.max(np.abs(yd)) > 0.1 and np.max(np.abs(yk)) > 0.01


# ------------------------------------------------------------ 10. paper_arm anchors

def test_paper_arm_anchors(paper):
    assert np.allclose(np.round(paper.theta_d, 4), [3.4603, 1.3137, 0.3277, 0.462, 0.3017, 0.4536, 0.2155],
                       rtol=0.0, atol=1e-12)
    assert np.allclose(np.round(paper.theta_k, 4), [0.42, 0.3, 0.4132, 0.1, 0.124, 0.03],
                       rtol=0.0, atol=1e-12)
    x = paper.eval("x", [math.pi / 3, -math.pi / 2, -math.pi / 6], paper.theta_kb)
    assert np.allclose(np.round(x, 4), [0.7630, -0.0941, 0.5154], rtol=0.0, atol=1e-12)
    eq = paper.manifest["equivalent_link"]
    assert float(f"{eq['delta']['value']:.4g}") == 0.06966
    assert round(eq["I"]["value"], 6) == 0.184331


# ------------------------------------- independent rigid-body model from the TOML

def _e(a):
    return np.array([np.cos(a), np.sin(a)])


def _eperp(a):
    return np.array([-np.sin(a), np.cos(a)])


def _rigid_bodies(robot):
    """Bodies as (mass, inertia, [(coef, link index, angle offset), ...]) - the COM is
    sum coef e(phi_link + offset); the body rotates with phi of its last term."""
    L = robot.links
    out = []
    for j, lk in enumerate(L):
        terms = [(L[i].length, i, 0.0) for i in range(j)] + [(lk.com, j, 0.0)]
        out.append((lk.mass, lk.inertia, terms))
    if robot.tool is not None:
        tl, n = robot.tool, robot.n
        terms = [(L[i].length, i, 0.0) for i in range(n)] + [(tl.com, n - 1, tl.deflection)]
        out.append((tl.mass, tl.inertia, terms))
    return out


def _rigid_M_g(robot, q):
    n = robot.n
    phi = np.cumsum(q)
    grav = np.array(robot.gravity)
    M, g = np.zeros((n, n)), np.zeros(n)
    for mass, inertia, terms in _rigid_bodies(robot):
        Jv = np.zeros((2, n))
        for c, i, off in terms:
            Jv[:, :i + 1] += (c * _eperp(phi[i] + off))[:, None]
        Jw = np.zeros(n)
        Jw[:terms[-1][1] + 1] = 1.0
        M += mass * Jv.T @ Jv + inertia * np.outer(Jw, Jw)
        g -= mass * Jv.T @ grav     # U = -m grav . p_c
    return M, g


def _rigid_x(robot, q):
    L, phi = robot.links, np.cumsum(q)
    joints = [sum((L[i].length * _e(phi[i]) for i in range(k)), np.zeros(2)) for k in range(robot.n)]
    tip = joints[-1] + L[-1].length * _e(phi[-1])
    if robot.tool is not None:
        tip = tip + robot.tool.length * _e(phi[-1] + robot.tool.deflection)
    frames = {f"joint{k + 1}": joints[k] for k in range(robot.n)} | {"tip": tip}
    x = []
    for t in robot.tasks:
        if t.kind == "tip_position":
            x.extend(tip)
        elif t.kind == "joint":
            x.append(q[int(t.frame_from[len("joint"):]) - 1])
        else:
            d = frames[t.frame_to] - frames[t.frame_from]
            x.append(d @ d)
    return np.array(x)


def test_rigid_body_model_from_description(gmodel, robot, rng):
    """M, g and x agree with a direct rigid-body computation from the robot description,
    treating link n and the tool as two separate bodies (no equivalent-link algebra)."""
    q = random_states(gmodel, rng)["q"]
    M = batch(gmodel, "M", q, gmodel.theta_d)
    g = batch(gmodel, "g", q, gmodel.theta_d)[:, :, 0]
    x = batch(gmodel, "x", q, gmodel.theta_kb)[:, :, 0]
    ref = [_rigid_M_g(robot, qi) for qi in q]
    check("M = rigid-body M from TOML", gmodel, rel_err(M, np.stack([r[0] for r in ref])), RTOL)
    check("g = rigid-body g from TOML", gmodel, rel_err(g, np.stack([r[1] for r in ref])), RTOL)
    check("x = rigid-body tasks from TOML", gmodel, rel_err(x, np.stack([_rigid_x(robot, qi) for qi in q])),
          RTOL)

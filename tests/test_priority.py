"""The k-level priority resolution (ramgen/control/priority.py) against an independent NumPy recursion.

The NumPy side below uses numpy.linalg.eigh for each level's SRI and stacked projector
and numpy.linalg.pinv for the primary level, so it shares no code with the CasADi graph.  On random stacks (1 to 4 levels, 1 to 3 rows each, up to 6 rows in
a level's eigenproblem), near-singular and exactly singular ones included:

* the eigen routine matches numpy.linalg.eigh to 1e-12, repeated and zero eigenvalues too;
* qdr and every diagnostic equal the NumPy recursion (every resolution, RAM and C-H);
* with no damping active (a feasible stack, sigma >> eps) every level's rows are met
  exactly, and the SRI is the exact pseudo-inverse;
* lower levels never disturb higher ones: J_j qdr does not depend on the filter states of
  levels below j, whatever they hold;
* the bounded resolution bounds every direction's gain by b_max, the stacked projectors
  have norm <= 1 and release a direction by at most sigma_r.
"""
from __future__ import annotations

import math
import zlib

import casadi as ca
import numpy as np
import pytest

from ramgen.control.laws import _split_tasks, levels
from ramgen.control.resolution import LAMBDA_B_C
from ramgen.control.priority import JACOBI_SWEEPS, LAMBDA_P_C, MAX_LEVEL_ROWS, Config, resolve, sym_eig
from ramgen.model.loader import GeneratedModel

GAINS = {"lambda_max": 0.1, "eps": 0.04, "Delta": 2e-3, "b_max": 25.0, "v_max": 2.5, "sigma_r": 0.01, "b_1": 40.0}
STACKS = [(2, 1), (2, 1, 1), (3, 2, 1), (1, 1, 1, 1), (2, 2), (3, 2), (2, 3, 1), (1, 6)]
VARIANTS = [("ram", "gaussian"), ("ram", "bounded"), ("ram", "exact"), ("ram", "alternative"), ("ch", "gaussian")]


# ------------------------------------------------------------------ eigen routine
def _eig_function(m):
    S = ca.SX.sym("S", m, m)
    w, U = sym_eig((S + S.T) / 2)
    return ca.Function("eig", [S], [ca.vertcat(*w), U])


def _symmetric(rng, m, kind):
    Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
    if kind == "random":
        lam = rng.normal(size=m) * 10 ** rng.uniform(-3, 1)
    elif kind == "repeated":       # every eigenvalue repeated, zero among them
        lam = rng.choice([0.0, 1.0, 2.5], m)
    elif kind == "zero":           # a gram matrix of rank m - 2 (or 0)
        X = rng.normal(size=(m, max(m - 2, 0)))
        return X @ X.T
    elif kind == "scalar":         # c I: all eigenvalues equal, already diagonal
        return rng.normal() * np.eye(m)
    else:                          # graded: eigenvalues over 8 decades
        lam = np.logspace(-8, 0, m)
    A = Q @ np.diag(lam) @ Q.T
    return (A + A.T) / 2


@pytest.mark.parametrize("m", range(1, MAX_LEVEL_ROWS + 1))
def test_eigen_routine_matches_eigh(m):
    f = _eig_function(m)
    rng = np.random.default_rng(100 + m)
    worst = {"values": 0.0, "reconstruction": 0.0, "orthogonality": 0.0, "projectors": 0.0}
    for k in range(300):
        A = _symmetric(rng, m, ("random", "repeated", "zero", "scalar", "graded")[k % 5])
        w, U = (np.asarray(v) for v in f(A))
        w = w.ravel()
        ref_w, ref_U = np.linalg.eigh(A)
        scale = max(1.0, np.abs(ref_w).max())
        worst["values"] = max(worst["values"], np.abs(np.sort(w) - ref_w).max() / scale)
        worst["reconstruction"] = max(worst["reconstruction"], np.abs(U @ np.diag(w) @ U.T - A).max() / scale)
        worst["orthogonality"] = max(worst["orthogonality"], np.abs(U.T @ U - np.eye(m)).max())
        # eigenspaces: the spectral projector of each distinct eigenvalue (clusters 1e-6 apart)
        for lam in np.unique(np.round(ref_w / scale, 6)):
            P = (U[:, np.abs(w / scale - lam) < 1e-6]) @ U[:, np.abs(w / scale - lam) < 1e-6].T
            R = ref_U[:, np.abs(ref_w / scale - lam) < 1e-6] @ ref_U[:, np.abs(ref_w / scale - lam) < 1e-6].T
            if k % 5 != 4:  # graded spectra have clusters closer than 1e-6 (projectors ill-posed)
                worst["projectors"] = max(worst["projectors"], np.abs(P - R).max())
    assert max(worst.values()) <= 1e-12, worst


@pytest.mark.parametrize("m", range(3, MAX_LEVEL_ROWS + 1))
def test_eigen_routine_converges_on_clustered_spectra(m):
    """Spectra of a few values, each repeated (three 1s and three 2.5s, say), in many random
    bases: the class where noise-level pi/4 rotations inside a cluster made cyclic Jacobi only
    halve the coupling entries per sweep.  At the routine's fixed sweep count the
    decomposition reconstructs A to 1e-14 of its scale (1e-12 in the test above; here the
    margin that a converged sweep gives, a few ulps of the scale per entry)."""
    f = _eig_function(m)
    rng = np.random.default_rng(7000 + m)
    worst = 0.0
    for k in range(400):
        Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
        values = rng.choice([0.0, 1.0, 2.5, -0.5], size=2, replace=False)
        lam = np.sort(rng.choice(values, m)) if k % 2 else np.repeat(values, [m // 2, m - m // 2])
        A = Q @ np.diag(lam) @ Q.T
        A = (A + A.T) / 2
        w, U = (np.asarray(v) for v in f(A))
        worst = max(worst, np.abs(U @ np.diag(w.ravel()) @ U.T - A).max() / max(1.0, np.abs(lam).max()))
    assert worst <= 1e-14, worst


def test_eigen_routine_is_exact_on_diagonal_and_zero_matrices():
    for m in range(2, MAX_LEVEL_ROWS + 1):
        f = _eig_function(m)
        for A in (np.zeros((m, m)), np.diag(np.arange(m, dtype=float)), 3.0 * np.eye(m)):
            w, U = (np.asarray(v) for v in f(A))
            assert np.array_equal(w.ravel(), np.diag(A)) and np.array_equal(U, np.eye(m))
    assert JACOBI_SWEEPS[1] == 0 and JACOBI_SWEEPS[2] == 1


# ------------------------------------------------------------------ NumPy recursion
def _sat(v, vmax):
    r, knee = np.linalg.norm(v), vmax / 2
    return v if r <= knee else v * (knee + knee * math.tanh((r - knee) / knee)) / r


def np_damped_pinv(A, b, c=LAMBDA_P_C):
    """The bounded resolution's primary inverse: A^T (A A^T + lambda_P^2 I)^-1, lambda_P^2 =
    (c/b^2) (1 - (sigma_min b/2)^2)^2 below sigma_min = 2/b, else 0 (numpy.linalg.pinv there)."""
    S = A @ A.T
    u2 = max(np.linalg.eigvalsh(S).min(), 0.0) * b * b / 4
    if u2 >= 1:
        return np.linalg.pinv(A)
    return A.T @ np.linalg.inv(S + c / b ** 2 * (1 - u2) ** 2 * np.eye(len(S)))


def np_resolve(J, xr, rows, g, scheme, resolution, v_f):
    """The recursion of SPATIAL.md written directly in NumPy (see the module docstring)."""
    n, k = J.shape[1], len(rows)
    off = np.concatenate([[0], np.cumsum(rows)])
    J1 = J[:rows[0]]
    filtered = scheme == "ram" and resolution == "bounded"
    J1p = np_damped_pinv(J1, g["b_1"]) if filtered else np.linalg.pinv(J1)
    q = J1p @ xr[:rows[0]]
    N = np.eye(n) - J1p @ J1
    out = {key: [] for key in ("sigma", "damping", "mu", "gain", "lower_norm", "v_target")}
    for i in range(1, k):
        Ji, xri = J[off[i]:off[i + 1]], xr[off[i]:off[i + 1]]
        An = Ji @ N
        A, rhs = (Ji, xri) if resolution == "alternative" else (An, xri - Ji @ q)
        w, U = np.linalg.eigh(A @ A.T)
        w = np.maximum(w, 0.0)
        if scheme == "ch":
            lam2 = np.where(w >= g["eps"] ** 2, 0.0, (1 - w / g["eps"] ** 2) * g["lambda_max"] ** 2)
            damp, mu = math.sqrt(lam2.max()), 1.0
        elif resolution == "exact":
            lam2, damp, mu = np.zeros_like(w), 0.0, 1.0
        else:
            lamG = g["lambda_max"] * np.exp(-w / g["eps"] ** 2)
            lam2 = lamG ** 2
            if resolution == "bounded":
                u2 = w * g["b_max"] ** 2 / 4
                lam2 = lam2 + np.where(u2 < 1, LAMBDA_B_C / g["b_max"] ** 2 * (1 - u2) ** 2, 0.0)
            damp = lamG.max()
            mu = 1.0 if damp <= g["Delta"] else math.exp(-(1 - damp / g["Delta"]) ** 2)
        Astar = A.T @ U @ np.diag(1 / (w + lam2)) @ U.T
        v = N @ Astar @ rhs
        out["sigma"].append(math.sqrt(w.min()))
        out["damping"].append(damp)
        out["mu"].append(mu)
        out["gain"].append(float(np.max(np.sqrt(w) / (w + lam2))))
        out["lower_norm"].append(np.linalg.norm(v))
        if filtered:
            v = _sat(v, g["v_max"])
            q_next = q + N @ v_f[:, i - 1]
        else:
            q_next = q + v
        out["v_target"].append(v)
        if i + 1 < k:   # stacked projector: N - N J^T rho(J N J^T) J N, rho from eigh
            wm, Um = np.linalg.eigh(Ji @ N @ Ji.T)
            wr = g["sigma_r"] ** 2
            rho = np.where(wm >= wr, 1 / np.maximum(wm, wr), (2 * wr - wm) / wr ** 2)
            N = N - An.T @ Um @ np.diag(rho) @ Um.T @ An
        q = q_next
    return q, out


def _casadi_resolve(rows, n, scheme, resolution):
    m, k = sum(rows), len(rows)
    J, xr = ca.SX.sym("J", m, n), ca.SX.sym("xr", m)
    vf = ca.SX.sym("vf", n, max(k - 1, 1))
    g = {key: ca.SX.sym(key) for key in GAINS}
    qdr, info = resolve(J, xr, list(rows), g, Config(scheme, resolution, LAMBDA_B_C, LAMBDA_P_C), vf)
    outs = [qdr] + [ca.vertcat(*info[key]) for key in ("sigma", "damping", "mu", "gain", "lower_norm")]
    outs.append(ca.horzcat(*info["v_target"]))
    f = ca.Function("res", [J, xr, vf] + [g[key] for key in GAINS], outs)
    return lambda Jv, xv, vv, gv: [np.asarray(o) for o in f(Jv, xv, vv, *[gv[key] for key in GAINS])]


def _stack(rng, rows, n, kind):
    """A random stack; 'singular': level 2 (or a later one) made exactly or nearly
    dependent on the levels above it; 'near': within the damping region."""
    m = sum(rows)
    J = rng.normal(size=(m, n))
    if kind != "regular" and len(rows) > 1:
        lv = rng.integers(1, len(rows))
        a = sum(rows[:lv])
        r = a + rng.integers(0, rows[lv])
        mix = rng.normal(size=a) @ J[:a]
        scale = 0.0 if kind == "singular" else rng.uniform(0.005, 0.05)
        J[r] = mix + scale * rng.normal(size=n) / math.sqrt(n)
    return J


@pytest.mark.parametrize("scheme,resolution", VARIANTS)
@pytest.mark.parametrize("rows", STACKS)
def test_resolution_equals_numpy_recursion(rows, scheme, resolution):
    n = sum(rows) + 2 if sum(rows) < 7 else 7
    F = _casadi_resolve(rows, n, scheme, resolution)
    rng = np.random.default_rng(zlib.crc32(repr((rows, scheme, resolution)).encode()))
    kinds = ("regular", "near", "singular") if resolution != "exact" else ("regular",)
    worst = 0.0
    for t in range(60):
        J = _stack(rng, rows, n, kinds[t % len(kinds)])
        xr = rng.normal(size=sum(rows))
        vf = rng.normal(size=(n, max(len(rows) - 1, 1)))
        got = F(J, xr, vf, GAINS)
        q, ref = np_resolve(J, xr, list(rows), GAINS, scheme, resolution, vf)
        want = [q] + [np.array(ref[key]) for key in ("sigma", "damping", "mu", "gain", "lower_norm")]
        want.append(np.column_stack(ref["v_target"]))
        for key, a, b in zip(("qdr", "sigma", "damping", "mu", "gain", "lower_norm", "v_target"), got, want):
            a, b = a.ravel(), np.asarray(b).ravel()
            assert np.all(np.isfinite(a)), (t, key)
            if key == "sigma":   # of an exactly dependent row: sqrt of a round-off-sized w, so compare w
                a, b = a ** 2, b ** 2
            err = np.abs(a - b).max() / max(1.0, np.abs(b).max())
            # regular stacks: 1e-10.  Near-singular ones: the exact weights 1/w (SRI with a
            # negligible lambda, projector update down to w = sigma_r^2 = 1e-4) amplify the two
            # eigen-solvers' rounding by |J|^2 / w ~ 1e5, hence 1e-8 there.
            tol = 1e-10 if t % len(kinds) == 0 else 1e-8
            worst = max(worst, err / tol)
            assert err <= tol, (t, key, err, a, b)
    assert worst <= 1.0


@pytest.mark.parametrize("rows", [r for r in STACKS if len(r) > 1])
def test_feasible_stack_meets_every_level_exactly(rows):
    """No damping active (every sigma >= 10 eps, so lambda_G^2 < 1e-43): J_i qdr = xdot_ir for
    every level, and each level's SRI is the exact pseudo-inverse of J_i N_{i-1}."""
    n = sum(rows) + 3
    F = _casadi_resolve(rows, n, "ram", "gaussian")
    Fb = _casadi_resolve(rows, n, "ram", "bounded")
    rng = np.random.default_rng(7)
    off = np.concatenate([[0], np.cumsum(rows)])
    checked = 0
    for _ in range(100):
        J = _stack(rng, rows, n, "regular")
        xr = rng.normal(size=sum(rows))
        qdr, sigma, *_ = F(J, xr, np.zeros((n, len(rows) - 1)), GAINS)
        if sigma.min() < 10 * GAINS["eps"]:
            continue
        qdr = qdr.ravel()
        for i in range(len(rows)):
            e = J[off[i]:off[i + 1]] @ qdr - xr[off[i]:off[i + 1]]
            assert np.abs(e).max() <= 1e-12 * max(1.0, np.abs(xr).max()), (i, e)
        # the SRI of level 2 is the exact pseudo-inverse: v_2 = N1 (J2 N1)^+ (xdot_2r - J2 q1)
        J1p = np.linalg.pinv(J[:rows[0]])
        N1 = np.eye(n) - J1p @ J[:rows[0]]
        A = J[off[1]:off[2]] @ N1
        v2 = N1 @ np.linalg.pinv(A) @ (xr[off[1]:off[2]] - J[off[1]:off[2]] @ J1p @ xr[:rows[0]])
        big = dict(GAINS, b_max=1e3, v_max=1e9)   # the floor off (sigma >= 2/b_max) and no saturation
        vt = Fb(J, xr, np.zeros((n, len(rows) - 1)), big)[-1]
        assert np.abs(vt[:, 0] - v2).max() <= 1e-12 * max(1.0, np.abs(v2).max())
        checked += 1
    assert checked >= 30


@pytest.mark.parametrize("rows", [(2, 1, 1), (3, 2, 1), (1, 1, 1, 1), (2, 3, 1)])
def test_lower_levels_never_disturb_higher_ones(rows):
    """Bounded resolution: J_j qdr is independent of the filter states of all levels below j
    (each contribution N_{i-1} v_f,i lies in the null space of J_1..J_{i-1}), on regular,
    near-singular and exactly singular stacks; and |v_target| < v_max, gains <= b_max."""
    n = min(sum(rows) + 2, 7)
    F = _casadi_resolve(rows, n, "ram", "bounded")
    rng = np.random.default_rng(8)
    off = np.concatenate([[0], np.cumsum(rows)])
    k = len(rows)
    for t in range(120):
        J = _stack(rng, rows, n, ("regular", "near", "singular")[t % 3])
        xr = rng.normal(size=sum(rows)) * 5
        vf = rng.normal(size=(n, k - 1)) * 3
        base, sigma, _, _, gain, _, vt = F(J, xr, vf, GAINS)
        assert np.all(gain <= GAINS["b_max"] * (1 + 1e-12))
        assert np.all(np.linalg.norm(vt, axis=0) <= GAINS["v_max"] * (1 + 1e-15))
        for i in range(1, k):        # perturb level i+1's filter state
            vf2 = vf.copy()
            vf2[:, i - 1] += rng.normal(size=n) * 10
            moved = F(J, xr, vf2, GAINS)[0].ravel()
            dq = moved - base.ravel()
            for j in range(i):       # levels 1..i see nothing of it
                d = np.linalg.norm(J[off[j]:off[j + 1]] @ dq)
                if j == 0 and np.linalg.svd(J[:rows[0]], compute_uv=False).min() < 2 / GAINS["b_1"]:
                    # the primary itself damped: |J1 N_{i-1}| <= lambda_P <= sqrt(c)/b_1
                    assert d <= math.sqrt(LAMBDA_P_C) / GAINS["b_1"] * np.linalg.norm(vf2 - vf) * (1 + 1e-9)
                elif j == 0 or sigma.ravel()[j - 1] >= GAINS["sigma_r"]:
                    assert d <= 1e-12 * np.linalg.norm(dq) * max(1.0, np.abs(J).max()), (t, i, j, d)
                else:                # level j itself below sigma_r: released by at most sigma_r
                    assert d <= GAINS["sigma_r"] * np.linalg.norm(vf2 - vf) * (1 + 1e-9), (t, i, j, d)


def test_stacked_projector_is_bounded_at_rank_loss():
    """N_2 of the bounded update: symmetric, eigenvalues in [0, 1], exact projector when
    every singular value of J2 N1 is >= sigma_r, and |J2 N2| <= sigma_r when one is below."""
    from ramgen.control.priority import pinv_rows, projector_weight, spectral_apply
    n, rows = 5, (2, 2)
    J = ca.SX.sym("J", sum(rows), n)
    sr = ca.SX.sym("sr")
    J1, J2 = J[:2, :], J[2:, :]
    N1 = ca.SX.eye(n) - ca.mtimes(pinv_rows(J1), J1)
    An = ca.mtimes(J2, N1)
    w, U = sym_eig(ca.mtimes(An, An.T))
    N2 = N1 - spectral_apply(An, U, [projector_weight(wj, sr ** 2) for wj in w], An)
    f = ca.Function("N2", [J, sr], [N2])
    rng = np.random.default_rng(9)
    s_r = 0.05
    for t in range(300):
        Jv = _stack(rng, rows, n, ("regular", "near", "singular")[t % 3])
        N2v = np.asarray(f(Jv, s_r))
        ev = np.linalg.eigvalsh((N2v + N2v.T) / 2)
        assert np.abs(N2v - N2v.T).max() <= 1e-12
        assert ev.min() >= -1e-12 and ev.max() <= 1 + 1e-12
        assert np.abs(Jv[:2] @ N2v).max() <= 1e-12 * max(1.0, np.abs(Jv).max())
        sv = np.linalg.svd(Jv[2:] @ (np.eye(n) - np.linalg.pinv(Jv[:2]) @ Jv[:2]), compute_uv=False)
        if sv.min() >= s_r:
            assert np.abs(N2v @ N2v - N2v).max() <= 1e-10 and np.abs(Jv[2:] @ N2v).max() <= 1e-10
        assert np.linalg.norm(Jv[2:] @ N2v, 2) <= s_r * (1 + 1e-9)


class _Stub:
    """The manifest's task list of a generated model (its levels as GeneratedModel reads them)."""

    def __init__(self, dims, n):
        self.name, self.n = "stub", n
        self.tasks = [{"name": f"x{i + 1}", "dim": d, "kind": "position", "row": 0} for i, d in enumerate(dims)]

    levels = GeneratedModel.levels
    level_rows = GeneratedModel.level_rows


def test_task_stack_limits():
    assert _split_tasks(_Stub((3, 2, 1), 7)) == [3, 2, 1] and levels(_Stub((3, 2, 1), 7)) == 3
    with pytest.raises(ValueError, match="has 7 rows"):
        _split_tasks(_Stub((7,), 9))
    with pytest.raises(ValueError, match="8 rows, more than the 7 joints"):
        _split_tasks(_Stub((3, 3, 2), 7))


@pytest.mark.parametrize("resolution", ["gaussian", "bounded"])
def test_derivatives_through_the_eigen_routine(resolution):
    """The law differentiates qdr (G and the reference acceleration, by AD through the Jacobi
    rotations): the AD Jacobian matches central differences on regular stacks, and stays
    finite where the eigenproblem is degenerate (a level dependent on the ones above,
    A A^T = I, an exactly diagonal A A^T)."""
    rows, n = (2, 3, 1), 8
    m = sum(rows)
    J, xr, vf = ca.SX.sym("J", m, n), ca.SX.sym("xr", m), ca.SX.sym("vf", n, 2)
    g = {key: ca.SX(v) for key, v in GAINS.items()}
    qdr, _ = resolve(J, xr, list(rows), g, Config("ram", resolution, LAMBDA_B_C, LAMBDA_P_C), vf)
    z = ca.vertcat(ca.vec(J), xr, ca.vec(vf))
    F = ca.Function("f", [z], [qdr, ca.jacobian(qdr, z)])
    rng = np.random.default_rng(10)
    for _ in range(10):
        zv = np.concatenate([_stack(rng, rows, n, "regular").ravel(order="F"), rng.normal(size=m),
                             rng.normal(size=2 * n)])
        jac = np.asarray(F(zv)[1])
        d = 1e-6
        fd = np.column_stack([(np.asarray(F(zv + d * e)[0]) - np.asarray(F(zv - d * e)[0])).ravel() / (2 * d)
                              for e in np.eye(len(zv))])
        assert np.abs(jac - fd).max() <= 1e-6 * max(1.0, np.abs(jac).max())   # O(d^2) + rounding/d
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    J1 = rng.normal(size=(2, n))
    for Jv in (np.vstack([J1, rng.normal(size=(3, 2)) @ J1, rng.normal(size=(1, n))]),   # A = 0
               np.vstack([Q[:, :2].T, Q[:, 2:5].T, rng.normal(size=(1, n))]),              # A A^T = I
               np.vstack([np.eye(n)[:2], 0.5 * np.eye(n)[2:5], np.ones((1, n))])):         # diagonal
        zv = np.concatenate([Jv.ravel(order="F"), rng.normal(size=m), rng.normal(size=2 * n)])
        assert all(np.isfinite(np.asarray(o)).all() for o in F(zv))


# ------------------------------------------------------------------ the primary's damped inverse
def _damped_functions(m, n, b=GAINS["b_1"]):
    from ramgen.control.priority import damped_pinv_rows, pinv_rows
    A = ca.SX.sym("A", m, n)
    return ca.Function("d", [A], [damped_pinv_rows(A, b, LAMBDA_P_C), pinv_rows(A)])


def _with_singular_values(rng, m, n, sig):
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, m)))
    return U @ np.diag(sig) @ V.T


@pytest.mark.parametrize("m", [1, 2, 3, 6])
def test_primary_damped_inverse(m):
    """damped_pinv_rows: bit for bit pinv_rows while sigma_min >= 2/b_1; against a NumPy
    reference everywhere; every direction's gain <= b_1 below (exact rank loss included);
    continuous with its slope at sigma_min = 2/b_1."""
    n, b = 7, GAINS["b_1"]
    F = _damped_functions(m, n)
    rng = np.random.default_rng(20 + m)
    thr = 2 / b
    for t in range(200):
        kind = t % 4
        if kind == 0:                  # a random matrix, mostly far from singular
            A = rng.normal(size=(m, n)) * rng.uniform(0.2, 2)
        else:                          # sigma_min above, near or below the threshold, or 0
            smin = (thr * rng.uniform(1, 3), thr * rng.uniform(0, 1), 0.0)[kind - 1]
            sig = np.sort(np.concatenate([[smin], rng.uniform(smin, 2, m - 1)]))[::-1]
            A = _with_singular_values(rng, m, n, sig)
        d, p = (np.asarray(v) for v in F(A))
        s = np.linalg.svd(A, compute_uv=False)
        assert np.all(np.isfinite(d)), t
        if s.min() ** 2 * b * b / 4 >= 1 + 1e-12:       # outside the damped region: the same numbers
            assert np.array_equal(d, p), t
        ref = np_damped_pinv(A, b)
        assert np.abs(d - ref).max() <= 1e-10 * max(1.0, np.abs(ref).max()), (t, s.min())
        assert np.linalg.norm(d, 2) <= b * (1 + 1e-12), (t, s.min())
    # continuity (value and slope) across sigma_min = 2/b along a one-parameter family
    sig0 = np.linspace(2, 1, m) if m > 1 else np.array([1.0])
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(n, m)))
    from ramgen.control.priority import damped_pinv_rows
    sv = ca.SX.sym("s")
    sig = ca.vertcat(*[ca.DM(x) for x in sig0[:-1]], sv) if m > 1 else sv
    A = ca.mtimes(ca.mtimes(ca.DM(U), ca.diag(sig)), ca.DM(V.T))
    D = ca.vec(damped_pinv_rows(A, b, LAMBDA_P_C))
    f = ca.Function("f", [sv], [D, ca.jacobian(D, sv)])
    for h in (1e-6, 1e-8):
        lo, hi = (np.asarray(v) for v in f(thr - h)), (np.asarray(v) for v in f(thr + h))
        (vl, dl), (vh, dh) = lo, hi
        assert np.abs(vl - vh).max() <= 2 * h * (np.abs(dl).max() + 1), h
        assert np.abs(dl - dh).max() <= 1e-4 * np.abs(dh).max() + 1e3 * h, h


def test_smallest_eigenvalue_and_its_derivative_at_a_double_eigenvalue():
    from ramgen.control.priority import smallest_eigenvalue
    rng = np.random.default_rng(31)
    for m in (1, 2, 3, 4):
        S = ca.SX.sym("S", m, m)
        f = ca.Function("f", [S], [smallest_eigenvalue((S + S.T) / 2), ca.jacobian(smallest_eigenvalue((S + S.T) / 2), S)])
        for t in range(40):
            X = rng.normal(size=(m, m + 1)) if t % 2 else np.eye(m) * rng.uniform(0.1, 2)   # a double eigenvalue
            G = X @ X.T
            w, dw = (np.asarray(v) for v in f(G))
            assert abs(w.item() - np.linalg.eigvalsh(G).min()) <= 1e-12 * max(1.0, np.abs(G).max()), (m, t)
            assert np.all(np.isfinite(dw)), (m, t)

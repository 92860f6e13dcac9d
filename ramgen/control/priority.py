"""The recursive priority resolution for k levels (SPATIAL.md, "k priority levels"), on CasADi SX.

Levels i = 1..k with m_i rows each (the robot file's task list, in priority order), task
Jacobians J_i and reference rates xdot_ir:

    q_1 = J_1^+ xdot_1r
    q_i = q_{i-1} + N_{i-1} (J_i N_{i-1})* (xdot_ir - J_i q_{i-1}),   qdr = q_k

with N_{i-1} the null-space projector of the stacked J_1..J_{i-1}.  For k = 2 this is
eq. 21/61.  ``(.)*`` is the level's singularity-robust inverse (SRI): with
``A A^T = U diag(w_j) U^T`` (w_j = sigma_j^2, a small symmetric eigenproblem, see
:func:`sym_eig`),

    A* = A^T U diag(1/(w_j + lambda_j^2)) U^T

per singular direction: ``lambda_j = lambda_G(sigma_j) = lambda_max exp(-(sigma_j/eps)^2)``
(eq. 63, RAM), plus the bounded resolution's damping floor lambda_B^2(sigma_j) (resolution.py),
or C-H's variable damping gamma_j^2 = (1 - (sigma_j/eps)^2) lambda_max^2 for sigma_j < eps
(eq. 60), or none ("exact").  mu_i (eq. 66) uses the level's largest lambda_G, i.e. that of
its smallest singular value.

Stacked projectors.  N_1 = I - J_1^+ J_1 (the primary task is assumed of full rank, as in
the paper).  For i >= 2 the projector is updated through a small eigenproblem of its own,

    N_i = N_{i-1} - N_{i-1} J_i^T U diag(r(w_j)) U^T J_i N_{i-1},
    M = J_i N_{i-1} J_i^T = U diag(w_j) U^T,

with r(w) = 1/w the exact update (N_{i-1} an exact projector: M = A A^T for A = J_i N_{i-1},
and N_i = N_{i-1} - sum_j v_j v_j^T with v_j the right singular vectors of A).  At an
algorithmic singularity of the stack (sigma_j = sqrt(w_j) -> 0) 1/w is 0/0; the bounded update
takes ``r(w) = 1/w`` for ``w >= w_r = sigma_r^2`` and ``r(w) = (2 w_r - w)/w_r^2`` below, so
that ``c_j = w r(w) = 1 - (1 - w/w_r)^2`` lies in [0, 1] (continuous with its slope at w_r,
zero at w = 0).  Writing N_{i-1} = L L^T and B = J_i L (so M = B B^T):

    N_i = L (I - B^T U diag(r) U^T B) L^T,   I - B^T U diag(r) U^T B = I - V diag(c_j) V^T,

so N_i is symmetric with eigenvalues in [0, 1] for any state (|N_i| <= 1: bounded); its
range lies in that of N_{i-1} (so J_j N_i = 0 wherever J_j N_{i-1} = 0: what a lower level
adds never reaches the levels above); ``J_i N_i = U diag(sigma_j (1 - c_j)) V^T L^T`` is zero
while every sigma_j >= sigma_r, and below sigma_r a direction of level i is released
gradually, |J_i N_i| <= sigma_r: a lower level may move level i's rows by at most sigma_r |v|
there, inside the region where level i is already damped (choose sigma_r below eps).  The
metric M = J_i N_{i-1} J_i^T (rather than A A^T) is what keeps J_i N_i = 0 exact even where
a higher level's direction is half released (N_{i-1} not idempotent).

Bounded resolution (every lower level i >= 2, see resolution.py for the derivations): the
damping floor bounds every singular direction's gain sigma_j/(w_j + lambda_j^2) by b_max;
the level's contribution v_i = N_{i-1} A_i* (xdot_ir - J_i q_{i-1}) is saturated smoothly at
v_max and followed by its own first-order filter state v_f,i, and

    q_i = q_{i-1} + N_{i-1} v_f,i

(projected with the current N_{i-1}, so J_j q_i = J_j q_{i-1} exactly for j < i whatever
v_f,i holds: the priority structure is kept exactly).  q_{i-1} in level i's error is the
(filtered) reference so far, the one the arm is actually asked to follow.

Everything is branch-free (``if_else`` evaluates both sides; the unused side is finite),
with loops of fixed length, so the same graph is emitted as straight-line C.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

MAX_LEVEL_ROWS = 6          # rows of one level (the SRI's eigenproblem size)
JACOBI_SWEEPS = {1: 0, 2: 1, 3: 5, 4: 6, 5: 7, 6: 8}   # cyclic sweeps per size (tests: 1e-12 vs eigh)
_TINY = 1e-300              # keeps the unused branch of a rotation finite (value and derivative)
_NOISE = 2.0 ** -52         # a pair whose S_pq and S_qq - S_pp are both below this times ||S||_F is diagonal


def sym_inv(A):
    """Inverse of a small SX or MX matrix in closed form (1x1, 2x2), else by solve."""
    r = A.size1()
    if r == 1:
        return 1 / A
    if r == 2:
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        return ca.vertcat(ca.horzcat(A[1, 1], -A[0, 1]), ca.horzcat(-A[1, 0], A[0, 0])) / det
    return ca.solve(A, type(A).eye(r))


def pinv_rows(A):
    """Right pseudo-inverse A^T (A A^T)^-1 of a full-row-rank matrix."""
    return ca.mtimes(A.T, sym_inv(ca.mtimes(A, A.T)))


def smallest_eigenvalue(S):
    """Smallest eigenvalue of a small symmetric SX matrix S (>= 0 for a Gram matrix): S itself
    for 1x1, the closed form for 2x2 (its square root kept off 0, so that its derivative is
    finite at a double eigenvalue), else through :func:`sym_eig`."""
    r = S.size1()
    if r == 1:
        return S
    if r == 2:
        half_d = (S[0, 0] - S[1, 1]) / 2
        return (S[0, 0] + S[1, 1]) / 2 - ca.sqrt(ca.fmax(half_d * half_d + S[0, 1] * S[1, 0], _TINY))
    w, _ = sym_eig(S)
    return _fmin(w)


# The primary inverse's damping-floor constant c of damped_pinv_rows (b_1's floor).  Any
# c > 0.2904 keeps every direction's gain <= b_1; the floor is exactly 0 while
# sigma_min(J1) >= 2/b_1, so c only shapes the damped region: with c = 3 (gain at most
# b_1/(2 sqrt 3) as sigma_min -> 0) the path class's seven draws nearest the fold peak at
# 60-110 N m where c = 0.3 gave 115-436 (benchmarks/robustness.py, docs/benchmarks.md).
LAMBDA_P_C = 3.0


def damped_pinv_rows(A, b, c):
    """The primary task's inverse of the bounded resolution: ``A^T (A A^T + lambda_P^2 I)^-1``
    with ``lambda_P^2 = damping_floor_sq(w_min, b, c)``, w_min the smallest eigenvalue of
    A A^T (sigma_min^2).

    lambda_P^2 is exactly 0 while sigma_min >= 2/b, and then this is :func:`pinv_rows` with
    the same operations (its diagonal gets + 0), bit for bit.  Below, the damping grows as
    (c/b^2) (1 - (sigma_min b/2)^2)^2, continuous with its slope at sigma_min = 2/b (the
    reference acceleration, the AD of qdr, stays continuous).  Every direction's gain
    sigma_j/(sigma_j^2 + lambda_P^2) is at most b: for sigma_j >= 2/b it is below
    1/sigma_j <= b/2; for sigma_j < 2/b, lambda_P^2 >= damping_floor_sq(sigma_j^2) (the floor
    falls with sigma, sigma_min <= sigma_j) and the floor's own bound holds (resolution.py:
    c > 0.2904)."""
    S = ca.mtimes(A, A.T)
    lam2 = damping_floor_sq(smallest_eigenvalue(S), b, c)
    return ca.mtimes(A.T, sym_inv(S + lam2 * ca.SX.eye(S.size1())))


def primary_inverse(J1, g, cfg: "Config"):
    """J1's inverse in the resolution: damped near the primary task's own singularity in the
    bounded resolution of RAM (gain b_1, :func:`damped_pinv_rows`), else J1^+ (the paper's)."""
    if cfg.filtered:
        return damped_pinv_rows(J1, g["b_1"], cfg.primary_c)
    return pinv_rows(J1)


def sym_eig(S, sweeps: int | None = None):
    """Eigen-decomposition of a small symmetric SX matrix: (w, U) with S = U diag(w) U^T.

    Cyclic Jacobi: a fixed number of sweeps over the pairs (p, q), each rotation the one
    that zeroes S_pq (``t = tan(theta) = 2 S_pq sgn(d) / (|d| + sqrt(d^2 + 4 S_pq^2))``,
    d = S_qq - S_pp, |theta| <= pi/4).  Branch-free and exact where it must be: a pair that
    is already diagonal (S_pq = 0, repeated eigenvalues included) gets t = 0, the identity;
    zero eigenvalues need nothing special.  For 1x1 the decomposition is S itself, for 2x2
    one rotation is exact; larger sizes converge quadratically (JACOBI_SWEEPS).  Eigenvalues
    are not sorted.  w is a list of SX scalars, U an SX matrix (columns: eigenvectors).

    From 3x3 on, a pair whose S_pq and S_qq - S_pp are both rounding noise (below 2^-52 ||S||_F)
    inside a cluster of equal eigenvalues is left alone: rotating it by the pi/4 that such noise
    asks for mixes the cluster's rows and undoes the last sweep's work on the entries coupling it
    to the other clusters, which then only halve per sweep (measured: a 6x6 spectrum
    {1, 1, 1, 2.5, 2.5, 2.5} at 5e-12 after the 8 sweeps instead of 1e-15 after 3).  Anywhere
    else the rotation is the one above, bit for bit."""
    m = S.size1()
    if m > MAX_LEVEL_ROWS:
        raise ValueError(f"eigenproblem of size {m} > {MAX_LEVEL_ROWS}")
    a = [[S[i, j] for j in range(m)] for i in range(m)]
    V = [[ca.SX(1) if i == j else ca.SX(0) for j in range(m)] for i in range(m)]
    noise = _NOISE * ca.sqrt(ca.sumsqr(S)) if m >= 3 else None
    for _ in range(JACOBI_SWEEPS[m] if sweeps is None else sweeps):
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = a[p][q]
                d = a[q][q] - a[p][p]
                sgn = ca.if_else(d >= 0, 1, -1)
                t = 2 * apq * sgn / (ca.fabs(d) + ca.sqrt(ca.fmax(d * d + 4 * apq * apq, _TINY)))
                if noise is not None:
                    t = ca.if_else(ca.logic_and(ca.fabs(apq) <= noise, ca.fabs(d) <= noise), 0, t)
                c = 1 / ca.sqrt(1 + t * t)
                s = t * c
                app, aqq = a[p][p] - t * apq, a[q][q] + t * apq
                for r in range(m):
                    if r in (p, q):
                        continue
                    arp, arq = a[r][p], a[r][q]
                    a[r][p] = a[p][r] = c * arp - s * arq
                    a[r][q] = a[q][r] = s * arp + c * arq
                a[p][p], a[q][q] = app, aqq
                a[p][q] = a[q][p] = ca.SX(0)
                for r in range(m):
                    vrp, vrq = V[r][p], V[r][q]
                    V[r][p] = c * vrp - s * vrq
                    V[r][q] = s * vrp + c * vrq
    w = [a[i][i] for i in range(m)]
    U = ca.vertcat(*[ca.horzcat(*row) for row in V])
    return w, U


def spectral_apply(A, U, f, rhs):
    """A^T U diag(f) U^T rhs (rhs a column or a matrix with A's rows); for one row A^T f rhs."""
    if A.size1() == 1:
        return ca.mtimes(A.T, f[0] * rhs)
    return ca.mtimes(A.T, ca.mtimes(U, ca.mtimes(ca.diag(ca.vertcat(*f)), ca.mtimes(U.T, rhs))))


def _gram(A):
    return ca.sumsqr(A) if A.size1() == 1 else ca.mtimes(A, A.T)


def smallest_singular_value(A):
    """Smallest singular value of a matrix of <= 6 rows (a diagnostic): closed form for one
    or two rows, else through :func:`sym_eig`."""
    if A.size1() == 1:
        return ca.sqrt(ca.sumsqr(A))
    S = ca.mtimes(A, A.T)
    if A.size1() == 2:
        half_tr = (S[0, 0] + S[1, 1]) / 2
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        lam_min = half_tr - ca.sqrt(ca.fmax(half_tr ** 2 - det, 0))
        return ca.sqrt(ca.fmax(lam_min, 0))
    w, _ = sym_eig(S)
    return ca.sqrt(ca.fmax(_fmin(w), 0))


def _fmin(xs):
    out = xs[0]
    for x in xs[1:]:
        out = ca.fmin(out, x)
    return out


def _fmax(xs):
    out = xs[0]
    for x in xs[1:]:
        out = ca.fmax(out, x)
    return out


def damping_floor_sq(w, b_max, c):
    """lambda_B^2 of the bounded resolution in terms of w = sigma^2 (resolution.damping_floor)."""
    u2 = w * b_max ** 2 / 4
    return ca.if_else(u2 < 1, c / b_max ** 2 * (1 - u2) ** 2, 0)


def projector_weight(w, w_r):
    """r(w) of the bounded projector update: 1/w from w_r on, (2 w_r - w)/w_r^2 below."""
    return ca.if_else(w >= w_r, 1 / ca.fmax(w, w_r), (2 * w_r - w) / w_r ** 2)


def saturation_scale(r2, v_max):
    """s(r)/r for r = sqrt(r2): 1 up to the knee r = v_max/2, then a tanh approach to v_max
    (C^2 at the knee).  The square root is taken of max(r2, knee^2), so neither branch nor its
    derivative is singular at r = 0."""
    knee = v_max / 2
    r = ca.sqrt(ca.fmax(r2, knee ** 2))
    return ca.if_else(r2 > knee ** 2, (knee + knee * ca.tanh((r - knee) / knee)) / r, 1)


@dataclass(frozen=True)
class Config:
    """What the resolution needs to know of the law variant."""

    scheme: str = "ram"             # "ram" | "ch"
    resolution: str = "gaussian"    # "bounded" | "gaussian" | "exact" | "alternative"
    floor_c: float = 0.3            # damping-floor constant (resolution.LAMBDA_B_C)
    primary_c: float = LAMBDA_P_C   # the primary inverse's floor constant

    @property
    def filtered(self) -> bool:
        return self.resolution == "bounded" and self.scheme == "ram"


def level_damping(w, g, cfg: Config):
    """Per singular direction (w_j = sigma_j^2): the denominators w_j + lambda_j^2 of the SRI,
    the level's largest damping factor, and its mu (eq. 66; 1 for C-H and exact)."""
    one = ca.SX(1)
    if cfg.scheme == "ch":
        eps2, lm2 = g["eps"] ** 2, g["lambda_max"] ** 2
        gam2 = [ca.if_else(wj >= eps2, 0, (1 - wj / eps2) * lm2) for wj in w]
        return [wj + gj for wj, gj in zip(w, gam2)], ca.sqrt(_fmax(gam2)), one
    if cfg.resolution == "exact":
        return list(w), ca.SX(0), one
    lam = [g["lambda_max"] * ca.exp(-wj / g["eps"] ** 2) for wj in w]        # eq. 63
    den = [wj + lj ** 2 for wj, lj in zip(w, lam)]                             # eq. 62
    if cfg.resolution == "bounded":
        den = [d + damping_floor_sq(wj, g["b_max"], cfg.floor_c) for d, wj in zip(den, w)]
    damp = _fmax(lam)
    mu = ca.if_else(damp <= g["Delta"], 1, ca.exp(-(1 - damp / g["Delta"]) ** 2))   # eq. 66
    return den, damp, mu


def resolve(J, xr, rows, g, cfg: Config, v_f=None):
    """qdr and per-level diagnostics.

    J: stacked task Jacobian (sum(rows) x n), xr: stacked reference rates, rows: m_i per
    level, g: gains (SX; lambda_max, eps, Delta, and b_max, v_max for the bounded resolution,
    sigma_r with three levels or more), v_f: the filter states (n x (k-1)) of the bounded
    resolution.  Returns (qdr, info) with info's entries lists over the lower levels
    i = 2..k (for one level: level 1's sigma and neutral values): sigma (smallest singular
    value of the matrix the level inverts), damping, mu, gain (largest |A*| over directions),
    lower_norm (|v_i| before saturation) and v_target (the columns v_f follows)."""
    n = J.size2()
    k = len(rows)
    off = [sum(rows[:i]) for i in range(k + 1)]
    J1 = J[:rows[0], :]
    J1p = primary_inverse(J1, g, cfg)
    qdr = ca.mtimes(J1p, xr[:rows[0]])
    zero, one = ca.SX(0), ca.SX(1)
    if k == 1:
        return qdr, {"sigma": [smallest_singular_value(J1)], "damping": [zero], "mu": [one],
                     "gain": [zero], "lower_norm": [zero], "v_target": [ca.SX.zeros(n)]}
    N = ca.SX.eye(n) - ca.mtimes(J1p, J1)
    info = {key: [] for key in ("sigma", "damping", "mu", "gain", "lower_norm", "v_target")}
    for i in range(1, k):
        Ji, xri = J[off[i]:off[i + 1], :], xr[off[i]:off[i + 1]]
        An = ca.mtimes(Ji, N)                       # J_i N_{i-1}
        if cfg.resolution == "alternative":         # eq. 68: N_{i-1} J_i* xdot_ir
            A, rhs = Ji, xri
        else:                                       # eqs 21 / 61
            A, rhs = An, xri - ca.mtimes(Ji, qdr)
        Sg = _gram(A)
        if rows[i] == 1:
            w, U = [Sg], None
        else:
            w, U = sym_eig(Sg)
        den, damp, mu = level_damping(w, g, cfg)
        f = [1 / d for d in den]
        v = ca.mtimes(N, spectral_apply(A, U, f, rhs))
        sigma = ca.sqrt(ca.fmax(_fmin(w), 0))
        gains = [ca.sqrt(ca.fmax(wj, 0)) * fj for wj, fj in zip(w, f)]
        info["sigma"].append(sigma)
        info["damping"].append(damp)
        info["mu"].append(mu)
        info["gain"].append(_fmax(gains))
        info["lower_norm"].append(ca.sqrt(ca.sumsqr(v)))
        if cfg.filtered:
            v = v * saturation_scale(ca.sumsqr(v), g["v_max"])
            qdr_next = qdr + ca.mtimes(N, v_f[:, i - 1])
        else:
            qdr_next = qdr + v
        info["v_target"].append(v)
        if i + 1 < k:                               # N_i for the next level (bounded update)
            M = ca.mtimes(An, Ji.T)                 # J_i N_{i-1} J_i^T
            if rows[i] == 1:
                w, U = [M], None
            else:
                w, U = sym_eig((M + M.T) / 2)
            r = [projector_weight(wj, g["sigma_r"] ** 2) for wj in w]
            N = N - spectral_apply(An, U, r, An)
        qdr = qdr_next
    return qdr, info

"""The RAM / C-H controller step of ramgen, written by hand in plain NumPy for the paper arm.

This is the baseline a user would otherwise write by hand, and an independent oracle for
the CasADi graph ``ramgen.control.step.build_step``: every model quantity below is a closed form
derived from SPEC.md / Appendix 2 (no CasADi model Function, no ``derive`` code), and the
exact time derivative of the reference velocity is computed analytically (derivatives of
the pseudo-inverse, of the null-space projector and of the damped inverse), not by finite
differences.  Only the *layouts* of the flat vectors (state, inputs, gains, diagnostics)
are taken from ``ramgen.control.layouts`` so that ``step`` reads and writes exactly the same vectors
as the CasADi Function.

Model (3 revolute joints, horizontal plane, equivalent link 3e = link 3 + tool):

    p   = tk1 e(q1) + tk2 e(q12) + tk3 e(q123) + tk4 e_perp(q123)          (task 1)
    x2  = |p - p_joint2|^2,  xdot2 = -2 (tk5 sin q3 + tk6 cos q3) qd3      (task 2)
    M   = sum_i theta_d,i dM_i(q),
          dM_1 = E11,  dM_2 = [[0,1,0],[1,1,0],[0,0,0]],  dM_3 = [[0,0,1],[0,0,1],[1,1,1]],
          dM_4 = dM_6 = cos q2 [[2,1,0],[1,0,0],[0,0,0]],
          dM_5 = cos(q2+q3+d) [[2,1,1],[1,0,0],[1,0,0]],
          dM_7 = cos(q3+d) [[2,2,1],[2,2,1],[1,1,0]],
    (theta_d1..3 are the constant parts of M11, M22, M33: M11 = theta_d1 + 2 (theta_d4 +
    theta_d6) cos q2 + 2 theta_d5 cos(q2+q3+d) + 2 theta_d7 cos(q3+d), and so on),
    with d = delta_3e = atan2(y_3e, x_3e) the (known) COM offset angle of link 3e.
    C from Christoffel symbols, no gravity (the arm moves in a horizontal plane).

Reference velocity (task priority): with xr = xd_dot + alpha (xd - x),

    qdr = J1p xr1 + N1 A* (xr2 - K xr1)  =  H(q, theta_k) xr,
    J1p = J1^T (J1 J1^T)^-1,  N1 = I - J1p J1,
    A = J2 N1, K = J2 J1p  (eqs 21/61)   or   A = J2, K = 0  (eq. 68, "alternative"),
    A* = A^T / (sigma^2 + lambda^2),  sigma = |A|  (A has one row),

so G = d qdr / dx = -alpha H, and the total derivative with the xdot-term left out is
``qddr0 = Hdot xr + H (xd_ddot + alpha xd_dot)`` with Hdot the derivative of H along
(qdot, theta_k_rate).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.model.loader import load_model

ROBOT = "paper_arm"
N_JOINTS, N_TASKS, M1 = 3, 3, 2
P_D, P_K = 7, 6

# --- Table 1 (SPEC "The arm"): the equivalent link 3e ------------------------------------
_M3, _LC3, _L3 = 2.6, 0.15, 0.24
_ME, _LCE, _DE = 1.0, 0.1, math.pi / 6
_X3E = (_M3 * _LC3 + _ME * (_L3 + _LCE * math.cos(_DE))) / (_M3 + _ME)
_Y3E = _ME * _LCE * math.sin(_DE) / (_M3 + _ME)
DELTA_3E = math.atan2(_Y3E, _X3E)          # ~0.06966 rad, a known constant (Appendix 2)

# constant patterns of the dM slices
_P1 = np.zeros((3, 3)); _P1[0, 0] = 1.0
_P2 = np.array([[0.0, 1, 0], [1, 1, 0], [0, 0, 0]])
_P3 = np.array([[0.0, 0, 1], [0, 0, 1], [1, 1, 1]])
_P46 = np.array([[2.0, 1, 0], [1, 0, 0], [0, 0, 0]])
_P5 = np.array([[2.0, 1, 1], [1, 0, 0], [1, 0, 0]])
_P7 = np.array([[2.0, 2, 1], [2, 2, 1], [1, 1, 0]])


# --- coupling structure (read from the manifest) -----------------------------------------
@lru_cache(maxsize=None)
def _manifest(robot: str = ROBOT) -> dict:
    gm = load_model(robot)
    return gm.manifest


@lru_cache(maxsize=None)
def coupling(robot: str = ROBOT):
    """[(i, j) representative pair, ((i, j), ...) all pairs] per theta_dk entry."""
    out = []
    for c in _manifest(robot)["coupling"]:
        pairs = tuple((int(a), int(b)) for a, b in c["pairs"])
        out.append((pairs[0], pairs))
    return tuple(out)


@lru_cache(maxsize=None)
def _coupling_index(robot: str = ROBOT):
    cp = coupling(robot)
    return (np.array([p[0][0] for p in cp]), np.array([p[0][1] for p in cp]))


# --- dynamics ----------------------------------------------------------------------------
def dM(q) -> np.ndarray:
    """Slices dM/dtheta_d,i, shape (7, 3, 3)."""
    c2 = math.cos(q[1])
    c23 = math.cos(q[1] + q[2] + DELTA_3E)
    c3 = math.cos(q[2] + DELTA_3E)
    out = np.empty((P_D, 3, 3))
    out[0], out[1], out[2] = _P1, _P2, _P3
    out[3] = out[5] = c2 * _P46
    out[4] = c23 * _P5
    out[6] = c3 * _P7
    return out


def dM_dq(q) -> np.ndarray:
    """D[i, a, b, k] = d (dM_i)_ab / dq_k, shape (7, 3, 3, 3)."""
    D = np.zeros((P_D, 3, 3, 3))
    s2 = math.sin(q[1])
    s23 = math.sin(q[1] + q[2] + DELTA_3E)
    s3 = math.sin(q[2] + DELTA_3E)
    D[3, :, :, 1] = D[5, :, :, 1] = -s2 * _P46
    D[4, :, :, 1] = D[4, :, :, 2] = -s23 * _P5
    D[6, :, :, 2] = -s3 * _P7
    return D


def _dyn_terms(q, qd):
    """(dM_i, C_i, Mdot_i) per parameter slice, each (7, 3, 3); C_i in Christoffel form,

    (C_i)_kj = 1/2 sum_l (d(M_i)_kj/dq_l + d(M_i)_kl/dq_j - d(M_i)_lj/dq_k) qd_l.
    """
    D = dM_dq(q)
    Mdot = D @ qd                                      # [i, k, j] = sum_l D[i,k,j,l] qd_l
    t2 = np.einsum("iklj,l->ikj", D, qd)
    t3 = np.einsum("iljk,l->ikj", D, qd)
    return dM(q), 0.5 * (Mdot + t2 - t3), Mdot


def M(q, theta_d) -> np.ndarray:
    return np.tensordot(theta_d, dM(q), axes=1)


def C(q, qd, theta_d) -> np.ndarray:
    return np.tensordot(theta_d, _dyn_terms(q, qd)[1], axes=1)


def Ya(q, qd, terms=None) -> np.ndarray:
    """Ya theta_d = M qd, shape (3, 7)."""
    dMq = dM(q) if terms is None else terms[0]
    return (dMq @ qd).T


def Yb(q, qd, terms=None) -> np.ndarray:
    """Yb theta_d = -Mdot qd + C qd + g (g = 0), shape (3, 7)."""
    _, Cs, Mdot = _dyn_terms(q, qd) if terms is None else terms
    return ((Cs - Mdot) @ qd).T


def Ydr(q, qd, qdr, qddr, terms=None) -> np.ndarray:
    """Ydr theta_d = M qddr + C(q, qd) qdr + g, shape (3, 7)."""
    dMq, Cs, _ = _dyn_terms(q, qd) if terms is None else terms
    return (dMq @ qddr + Cs @ qdr).T


# --- kinematics --------------------------------------------------------------------------
def _angles(q):
    a1, a12, a123 = q[0], q[0] + q[1], q[0] + q[1] + q[2]
    return (math.cos(a1), math.sin(a1), math.cos(a12), math.sin(a12), math.cos(a123), math.sin(a123))


def x_tasks(q, theta_k) -> np.ndarray:
    """Task values from the kinematic parameters (true x2 uses the exact formula of SPEC)."""
    c1, s1, c12, s12, c123, s123 = _angles(q)
    tk = theta_k
    px = tk[0] * c1 + tk[1] * c12 + tk[2] * c123 - tk[3] * s123
    py = tk[0] * s1 + tk[1] * s12 + tk[2] * s123 + tk[3] * c123
    x2 = tk[1] ** 2 + tk[2] ** 2 + tk[3] ** 2 + 2 * (tk[4] * math.cos(q[2]) - tk[5] * math.sin(q[2]))
    return np.array([px, py, x2])


def J(q, theta_k) -> np.ndarray:
    """Stacked task Jacobian (3, 3): rows 0-1 tool tip, row 2 squared distance."""
    c1, s1, c12, s12, c123, s123 = _angles(q)
    k1, k2, k3, k4, k5, k6 = theta_k
    # column 3: d/dq3 of k3 e(q123) + k4 e_perp(q123) = k3 e_perp - k4 e
    j3 = np.array([-k3 * s123 - k4 * c123, k3 * c123 - k4 * s123])
    j2 = j3 + k2 * np.array([-s12, c12])
    j1 = j2 + k1 * np.array([-s1, c1])
    out = np.zeros((3, 3))
    out[:2, 0], out[:2, 1], out[:2, 2] = j1, j2, j3
    out[2, 2] = -2.0 * (k5 * math.sin(q[2]) + k6 * math.cos(q[2]))
    return out


def J_dot_q(q, qd, theta_k) -> np.ndarray:
    """dJ/dq [qd] (theta_k held), shape (3, 3)."""
    c1, s1, c12, s12, c123, s123 = _angles(q)
    k1, k2, k3, k4, k5, k6 = theta_k
    w1, w2, w3 = qd[0], qd[0] + qd[1], qd[0] + qd[1] + qd[2]
    # d/dt e(phi) = e_perp phidot, d/dt e_perp(phi) = -e phidot
    d3 = w3 * np.array([-k3 * c123 + k4 * s123, -k3 * s123 - k4 * c123])
    d2 = d3 + k2 * w2 * np.array([-c12, -s12])
    d1 = d2 + k1 * w1 * np.array([-c1, -s1])
    out = np.zeros((3, 3))
    out[:2, 0], out[:2, 1], out[:2, 2] = d1, d2, d3
    out[2, 2] = -2.0 * (k5 * math.cos(q[2]) - k6 * math.sin(q[2])) * qd[2]
    return out


def Yk(q, qd) -> np.ndarray:
    """Yk theta_k = J qd, shape (3, 6)."""
    c1, s1, c12, s12, c123, s123 = _angles(q)
    w1, w2, w3 = qd[0], qd[0] + qd[1], qd[0] + qd[1] + qd[2]
    Y = np.zeros((3, 6))
    Y[0, :4] = [-s1 * w1, -s12 * w2, -s123 * w3, -c123 * w3]
    Y[1, :4] = [c1 * w1, c12 * w2, c123 * w3, -s123 * w3]
    Y[2, 4] = -2.0 * math.sin(q[2]) * qd[2]
    Y[2, 5] = -2.0 * math.cos(q[2]) * qd[2]
    return Y


def Ybar(q, qd, G, robot: str = ROBOT, dMq=None, Ykq=None) -> np.ndarray:
    """Coupling regressor (3, p_dk): column (i, j) = dM_i G Yk e_j, one copy per merged entry."""
    ii, jj = _coupling_index(robot)
    GY = G @ (Yk(q, qd) if Ykq is None else Ykq)     # (3, 6)
    return np.einsum("cab,bc->ac", (dM(q) if dMq is None else dMq)[ii], GY[:, jj])


def theta_dk(theta_d, theta_k, robot: str = ROBOT) -> np.ndarray:
    return np.array([sum(theta_d[i] * theta_k[j] for i, j in pairs) for _, pairs in coupling(robot)])


# --- reference velocity, G and qddr0 -----------------------------------------------------
def _inv2(B):
    det = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
    return np.array([[B[1, 1], -B[0, 1]], [-B[1, 0], B[0, 0]]]) / det


def _sat_scale(r2, vmax):
    """s(r)/r of ramgen.control.priority.saturation_scale."""
    knee = vmax / 2
    if r2 <= knee ** 2:
        return 1.0
    r = math.sqrt(r2)
    return (knee + knee * math.tanh((r - knee) / knee)) / r


def clamp_jacobian(e, vmax):
    """d(e s(|e|))/de of the smooth clamp (identity up to the knee)."""
    r2 = float(e @ e)
    knee = vmax / 2
    if r2 <= knee ** 2:
        return np.eye(len(e))
    r = math.sqrt(r2)
    th = math.tanh((r - knee) / knee)
    S, dS = knee + knee * th, 1 - th * th
    s, ds = S / r, dS / r - S / r2
    return s * np.eye(len(e)) + np.outer(e, e) * (ds / r)


def consistent_coupling(th_dk, th_d, th_k, rho):
    """theta_dk projected onto |theta_dk - P| <= rho |P|, P = theta_dk(theta_d, theta_k)."""
    P = theta_dk(th_d, th_k)
    dev = th_dk - P
    nd, r = float(np.linalg.norm(dev)), rho * float(np.linalg.norm(P))
    return P + dev * (r / nd if nd > r else 1.0)


def fed_back_error(xt, g, opts: LawOptions):
    """x~ with the primary rows clamped at e_max (the bounded resolution of RAM), else x~."""
    e = np.array(xt, dtype=float)
    if opts.resolution == "bounded" and opts.scheme == "ram":
        e[:M1] *= _sat_scale(float(e[:M1] @ e[:M1]), g["e_max"])
    return e


def reference_rate(xt, xd_dot, g, opts: LawOptions):
    """xdot_r, the primary error clamped at e_max with the bounded resolution."""
    return xd_dot + g["alpha"] * fed_back_error(xt, g, opts)


def resolution(q, qd, theta_k, theta_k_rate, x, xd, xd_dot, xd_ddot, g, opts: LawOptions, v_f=None):
    """qdr, G = d qdr/dx, qddr0 and (sigma, damping, mu).

    ``theta_k_rate`` may be a callable mu -> rate (the RAM rate depends on mu).  With the
    bounded resolution qdr = q1 + N1 v_f (``v_f`` the filter state) and ``v_target`` is the
    bounded, saturated contribution the filter follows."""
    alpha, lam_max, eps = g["alpha"], g["lambda_max"], g["eps"]
    Jq = J(q, theta_k)
    xr = reference_rate(xd - x, xd_dot, g, opts)
    J1, J2 = Jq[:M1], Jq[M1:]
    B = J1 @ J1.T
    Bi = _inv2(B)
    J1p = J1.T @ Bi
    N1 = np.eye(N_JOINTS) - J1p @ J1
    alt = opts.resolution == "alternative"
    A = J2 if alt else J2 @ N1                        # (1, 3)
    sigma = math.sqrt(float((A @ A.T)[0, 0]))
    if opts.scheme == "ch":
        if sigma >= eps:
            gam2, dgam2_dsig = 0.0, 0.0
        else:
            gam2 = (1 - (sigma / eps) ** 2) * lam_max ** 2
            dgam2_dsig = -2 * sigma / eps ** 2 * lam_max ** 2
        damp = math.sqrt(gam2)
        den, dden_dsig = sigma ** 2 + gam2, 2 * sigma + dgam2_dsig
        mu = 1.0
    elif opts.resolution == "exact":
        damp = 0.0
        den, dden_dsig = sigma ** 2, 2 * sigma
        mu = 1.0
    else:
        damp = lam_max * math.exp(-(sigma / eps) ** 2)
        ddamp_dsig = damp * (-2 * sigma / eps ** 2)
        den, dden_dsig = sigma ** 2 + damp ** 2, 2 * sigma + 2 * damp * ddamp_dsig
        Dl = g["Delta"]
        mu = 1.0 if damp <= Dl else math.exp(-(1 - damp / Dl) ** 2)
        if opts.resolution == "bounded":
            b = g["b_max"]
            u2 = (sigma * b / 2) ** 2
            den += 0.3 / b ** 2 * (1 - u2) ** 2 if u2 < 1 else 0.0   # the damping floor
    Astar = A.T / den                                  # (3, 1)
    K = np.zeros((1, M1)) if alt else J2 @ J1p         # (1, 2)
    NA = N1 @ Astar
    H = np.hstack([J1p - NA @ K, NA])                  # qdr = H xr
    out = {"J": Jq, "sigma": sigma, "damping": damp, "mu": mu, "gain": sigma / den}
    rate = theta_k_rate(mu) if callable(theta_k_rate) else theta_k_rate
    Jd = J_dot_q(q, qd, theta_k) + J(q, rate)
    J1d, J2d = Jd[:M1], Jd[M1:]
    Bd = J1d @ J1.T + J1 @ J1d.T
    J1pd = J1d.T @ Bi - J1p @ Bd @ Bi
    N1d = -(J1pd @ J1 + J1p @ J1d)
    v_raw = NA @ (xr[M1:] - K @ xr[:M1])            # the lower level's contribution
    out["lower_norm"] = math.sqrt(float(v_raw @ v_raw))
    if opts.resolution == "bounded" and opts.scheme == "ram":
        # qdr = J1^+ xdot_1r + N1 v_f: the lower level enters through the filter state only
        v = v_raw * _sat_scale(float(v_raw @ v_raw), g["v_max"])
        v_rate = (v - v_f) / g["T_v"]
        qdr = J1p @ xr[:M1] + N1 @ v_f
        Jc = clamp_jacobian((xd - x)[:M1], g["e_max"])
        G = np.hstack([-alpha * J1p @ Jc, np.zeros((N_JOINTS, len(xr) - M1))])
        qddr0 = J1pd @ xr[:M1] + J1p @ (xd_ddot[:M1] + alpha * Jc @ xd_dot[:M1]) + N1d @ v_f + N1 @ v_rate
        out.update(qdr=qdr, G=G, qddr0=qddr0, theta_k_rate=rate, v_target=v, v_rate=v_rate)
        return out
    qdr = H @ xr
    G = -alpha * H

    # analytic derivative along (qd, theta_k_rate): Jdot (J is linear in theta_k), then the
    # derivatives of (J1 J1^T)^-1, J1p, N1, A, sigma, the damping and A* by the product rule
    Ad = J2d if alt else J2d @ N1 + J2 @ N1d
    sigd = float((A @ Ad.T)[0, 0]) / sigma
    dend = dden_dsig * sigd
    Astard = Ad.T / den - A.T * (dend / den ** 2)
    Kd = np.zeros((1, M1)) if alt else J2d @ J1p + J2 @ J1pd
    NAd = N1d @ Astar + N1 @ Astard
    Hd = np.hstack([J1pd - NAd @ K - NA @ Kd, NAd])
    qddr0 = Hd @ xr + H @ (xd_ddot + alpha * xd_dot)
    out.update(qdr=qdr, G=G, qddr0=qddr0, theta_k_rate=rate)
    return out


# --- bounded-gain forgetting ---------------------------------------------------------------
def _bgf(P, W, R, lam0, k0, h, law):
    nrm = math.sqrt(float(np.sum(P * P)))
    lam = lam0 * (1 - nrm / k0)
    if law == "paper":
        return P + h * (lam * P - P @ W.T @ R @ W @ P)
    c = math.exp(-lam * h)
    PW = P @ W.T
    inner = (c / h) * np.linalg.inv(R) + W @ PW
    Pn = (P - PW @ np.linalg.solve(inner, PW.T)) / c
    return (Pn + Pn.T) / 2


# --- the step ------------------------------------------------------------------------------
def _opts(variant) -> LawOptions:
    if isinstance(variant, LawOptions):
        return variant
    return LawOptions(*variant)


@lru_cache(maxsize=None)
def layouts(variant, robot: str = ROBOT):
    """(state, inputs, gains, diag) layouts of the CasADi step for this variant."""
    gm = load_model(robot)
    o = _opts(variant)
    return state_layout(gm, o), input_layout(gm), gains_layout(gm, o), diag_layout(gm)


@lru_cache(maxsize=None)
def _blocks(variant, robot: str = ROBOT):
    """Per layout: ((name, start, stop, rows, cols), ...), for fast (un)packing."""
    return tuple(tuple((b.name, L.offsets[b.name], L.offsets[b.name] + b.size, b.rows, b.cols)
                       for b in L.blocks) for L in layouts(variant, robot))


def _unpack(blocks, v):
    out = {}
    for name, a, b, r, c in blocks:
        if b - a == 1:
            out[name] = float(v[a])
        elif c > 1:
            out[name] = v[a:b].reshape((r, c), order="F")
        else:
            out[name] = v[a:b]
    return out


def _pack(blocks, vals):
    out = np.empty(blocks[-1][2])
    for name, a, b, r, c in blocks:
        val = vals[name]
        out[a:b] = val.ravel(order="F") if isinstance(val, np.ndarray) else val
    return out


def step(state, inputs, gains, variant=("ram", "default", "gaussian")):
    """One controller period: (state_next, tau_cmd, diag), the same flat vectors as
    ``ramgen.control.step.build_step(gm, LawOptions(*variant))``."""
    opts = _opts(variant)
    SL, IL, GL, DL = _blocks(opts)
    s = _unpack(SL, np.asarray(state, dtype=float))
    u = _unpack(IL, np.asarray(inputs, dtype=float))
    g = _unpack(GL, np.asarray(gains, dtype=float))
    h, alpha = g["h"], g["alpha"]
    q, x, xd, xdd, xddd = u["q"], u["x"], u["xd"], u["xd_dot"], u["xd_ddot"]
    # the velocity estimator: f_v > 0 filters the backward difference of q (started at qd)
    first = s["started"] < 0.5
    qd = u["qd"]
    if g["f_v"] > 0:
        q_prev, v_prev = (q - g["h"] * u["qd"], u["qd"]) if first else (s["q_m"], s["v_q"])
        a = math.exp(-2 * math.pi * g["f_v"] * g["h"])
        qd = a * v_prev + (1 - a) * ((q - q_prev) / g["h"])
    velocity = {"q_m": q, "v_q": qd}
    th_d, th_k = s["theta_d"], s["theta_k"]
    xt = xd - x
    Yk_ = Yk(q, qd)
    terms = _dyn_terms(q, qd)
    Km1 = np.atleast_2d(g["Km1"])
    Km2 = np.atleast_2d(g["Km2"]) if "Km2" in g else None
    Yk1, Yk2 = Yk_[:M1], Yk_[M1:]

    if opts.scheme == "ch":
        rate = -2 * alpha * (np.atleast_2d(g["Gamma_k"]) @ (Yk1.T @ (Km1 @ xt[:M1])))
    else:
        started = s["started"] > 0
        Ya_, Yb_ = Ya(q, qd, terms), Yb(q, qd, terms)
        W1n = s["W1"] if started else Ya_
        x_fn = s["x_f"] if started else x
        lam_f = g["lambda_f"]
        lam_fk = np.asarray(g["lambda_fk"], dtype=float)
        W_d = lam_f * (Ya_ - W1n) + s["W2"]
        e_d = W_d @ th_d - s["y_d"]
        y_k = lam_fk * (x - x_fn)
        e_k = s["W_k"] @ th_k - y_k
        Rk, Rd = g["Rk"], g["Rd"]

        lim = np.asarray(g["tau_limit"], dtype=float)
        free_prev = 0.0 if np.any(np.abs(s["tau_prev"]) >= lim) else 1.0

        e1 = fed_back_error(xt, g, opts)[:M1]     # the reference's clamp at e_max

        def rate(mu):
            track = Yk1.T @ (Km1 @ e1) + mu * (Yk2.T @ (Km2 @ xt[M1:]))
            return s["P_k"] @ (-2 * alpha * free_prev * track - s["W_k"].T @ (Rk @ e_k))

    r = resolution(q, qd, th_k, rate, x, xd, xdd, xddd, g, opts, v_f=s.get("v_f"))
    Jq, qdr, G, qddr0, mu = r["J"], r["qdr"], r["G"], r["qddr0"], r["mu"]
    th_k_rate = r["theta_k_rate"]
    s_q = qdr - qd
    sx = reference_rate(xt, xdd, g, opts) - Jq @ qd
    Km_sx = Jq[:M1].T @ (Km1 @ sx[:M1])
    if Km2 is not None:  # RAM only; C-H uses the primary task's term alone
        Km_sx = Km_sx + mu * (Jq[M1:].T @ (Km2 @ sx[M1:]))
    Kp = g["Kp"]

    saturated = 0.0
    if opts.scheme == "ch":
        qddr = qddr0 + G @ (Jq @ qd)
        Ydr_ch = Ydr(q, qd, qdr, qddr, terms)
        tau = Ydr_ch @ th_d + Km_sx + Kp @ s_q
        state_new = _pack(SL, {"theta_d": th_d + h * (np.atleast_2d(g["Gamma_d"]) @ (Ydr_ch.T @ s_q)),
                               "theta_k": th_k + h * th_k_rate, **velocity, "started": 1.0})
        tau_cmd = tau
    else:
        Ydr_ = Ydr(q, qd, qdr, qddr0, terms)
        Yb_dk = Ybar(q, qd, G, dMq=terms[0], Ykq=Yk_)
        th_dk, D = s["theta_dk"], s["D"]
        th_ = np.tanh(s_q / g["zeta"])
        Lam = D * th_
        tau = Ydr_ @ th_d + Yb_dk @ th_dk + Km_sx + Kp @ s_q + Lam
        regime = 1.0 if r["damping"] > g["Delta"] else 0.0
        switch = s["started"] < 0.5 or abs(regime - s["regime"]) > 0.5
        shape = s["tau_prev"] - tau if switch else s["shape"] * math.exp(-h / g["T_shape"])
        tau_pre = tau + shape
        tau_cmd = np.clip(tau_pre, -lim, lim)
        saturated = 1.0 if np.any(np.abs(tau_pre) > lim) else 0.0
        free = 1.0 - saturated

        th_d_rate = s["P_d"] @ (free * (Ydr_.T @ s_q) - W_d.T @ (Rd @ e_d))
        grad_dk = free * g["L_dk"] * (Yb_dk.T @ s_q)
        s_f_new = None
        if opts.law == "default":
            # the robust bound learns from s_q low-passed over T_D (exact for s_q held)
            s_f_new = s_q - math.exp(-h / g["T_D"]) * (s_q - s["s_f"])
            grad_D = free * g["L_r"] * s_f_new * np.tanh(s_f_new / g["zeta"])
        else:
            grad_D = free * g["L_r"] * s_q * th_
        if opts.law == "paper":
            th_dk_new = th_dk + h * (grad_dk - g["S"] * th_dk)
            D_new = D + h * (grad_D - g["N"] * D)
            y_d_new = s["y_d"] + h * lam_f * (tau_cmd - s["y_d"])
            W1_new = W1n + h * lam_f * (Ya_ - W1n)
            W2_new = s["W2"] + h * lam_f * (Yb_ - s["W2"])
            x_f_new = x_fn + h * lam_fk * (x - x_fn)
            W_k_new = s["W_k"] + h * lam_fk[:, None] * (Yk_ - s["W_k"])
            v_f_new = s["v_f"] + h * r["v_rate"] if "v_rate" in r else None
        else:
            th_dk_new = math.exp(-g["S"] * h) * th_dk + h * grad_dk / (1 + g["nu"] * float(np.sum(Yb_dk ** 2)))
            D_new = math.exp(-g["N"] * h) * D + h * grad_D
            a_f = math.exp(-lam_f * h)
            a_k = np.exp(-lam_fk * h)
            y_d_new = a_f * s["y_d"] + (1 - a_f) * tau_cmd
            W1_new = a_f * W1n + (1 - a_f) * Ya_
            W2_new = a_f * s["W2"] + (1 - a_f) * Yb_
            x_f_new = a_k * x_fn + (1 - a_k) * x
            W_k_new = a_k[:, None] * s["W_k"] + (1 - a_k[:, None]) * Yk_
            v_f_new = (r["v_target"] - math.exp(-h / g["T_v"]) * (r["v_target"] - s["v_f"])
                       if "v_target" in r else None)
        P_d_new = _bgf(s["P_d"], W_d, Rd, g["lambda_d"], g["k0_d"], h, opts.law)
        P_k_new = _bgf(s["P_k"], s["W_k"], Rk, g["lambda_k"], g["k0_k"], h, opts.law)
        state_new = _pack(SL, {
            "theta_d": th_d + h * th_d_rate, "theta_k": th_k + h * th_k_rate,
            "theta_dk": (consistent_coupling(th_dk_new, th_d + h * th_d_rate, th_k + h * th_k_rate, g["rho_dk"])
                         if opts.law == "default" else th_dk_new), "D": D_new, "P_d": P_d_new, "P_k": P_k_new,
            "y_d": y_d_new, "W1": W1_new, "W2": W2_new, "x_f": x_f_new, "W_k": W_k_new,
            "tau_prev": tau_cmd, "shape": shape, "regime": regime, "started": 1.0, "v_f": v_f_new,
            "s_f": s_f_new, **velocity})

    diag = _pack(DL, {"sigma": r["sigma"], "damping": r["damping"], "mu": mu, "xtilde": xt, "s_q": s_q,
                      "tau": tau, "qdr": qdr, "gain": r["gain"], "lower_norm": r["lower_norm"],
                      "saturated": saturated})
    return state_new, tau_cmd, diag

"""The sampled-loop check of a scenario's gains, and gains derived from the robot's inertia.

The controller runs at period h with zero-order hold; its loops are continuous-time designs
sampled at h.  Each loop is linearized along the desired motion and its discrete map over one
period is checked for stability; the check reports, per loop, the critical period h_c (the
loop is stable for h < h_c at every sample of the path) and per gain the largest value that
holds at the scenario's h.

Path samples
------------
The desired task trajectory is resolved kinematically with the robot file's (true)
kinematics, the way the bounded resolution does it: q' = J1^+ (xd1' + a e1) + N1 v_f, v_f the
first-order filter (T_v) of v = N1 A* (xd2' + a e2 - J2 J1^+ (xd1' + a e1)) saturated at
v_max, A = J2 N1, A* its damped inverse with the Gaussian damping and the b_max floor,
a = the scenario's alpha (the reference velocity the controller asks for, initial task error
included), from the scenario's q(0), over the run's first min(duration, 30 s), with steps
dt = min(2 ms, that/2000); gains the scenario omits take the paper's values here.
``SAMPLES`` points of it, evenly spaced in time, give q, q' and q'' (central differences).
M, J, Y_d, Ybar and Y_k are evaluated there with the plant's theta_d (the robot file's, or
the scenario's true theta_d and tool) and the true theta_k: the check asks whether the loops
hold on the plant the scenario simulates.  The controller's filtered regressors W_d
(lambda_f, from Y_a and Y_b) and W_k (lambda_fk, from Y_k) are run along the whole path with
the controller's own exact filters and read at the samples.

The loops (s = qdr - qd, theta~ = theta - theta^)
-------------------------------------------------
0. **Path** (warning).  When the kinematic path stays more than REACH_TOL = 1 cm from the
   desired primary task after its start-up transient (the first second, or 5/alpha where that
   is sooner: ``path_error``), the motion leaves the workspace or crosses a
   singularity of the primary task: the samples there (huge qd, qdd) make every finding
   unreliable, and the check says so first.
1. **Joint loop** (gains Kp, Km1, Km2, alpha; refusal).  Within one period the torque is held,
   so the velocity error obeys d qd_{k+1} = (I - h A) d qd_k with the torque's derivative in qd:

       A = M^-1 (Kp + J1^T Km1 J1 + J2^T Km2 J2 + diag(D(0))/zeta) + alpha J1^+ J1

   (the last term is Ybar theta_dk = M G xdot with G = -alpha J1^+ [I 0]; mu = 1, the worst
   case; Coriolis terms neglected, O(|qd|)).  |1 - h l| < 1 for every eigenvalue l of A is
   h < h_c = min_l 2 Re(l)/|l|^2; for a scalar Kp = k I that is k h / l_min(M) < 2 when Kp
   dominates.  The robust term's slope D/zeta grows as D is learnt and takes part of the
   margin: the finding states the D (on every joint) up to which the loop stays stable
   (measured: the 6-link chain with the paper's gains sits at margin 1.0004 with D = 0; its
   distal D reached 0.1 N m, margin 0.7 with D(t), and it diverged at 1.98 s).  Beyond h_c the
   torque alternates sign every period and grows geometrically: the
   measured failure of the paper's gains (Kp = 20) on light chains at 1 kHz (planar4 with
   0.8x its masses and inertias: margin 0.97, diverged at 0.109 s; 0.6x: 0.73, 0.019 s; 1.0x
   and 1.2x, margins 1.21 and 1.45, track -- tests/test_gaincheck.py).
2. **Task loop** (alpha; refusal).  With qd ~ qdr the task error obeys
   e_{k+1} = e_k - alpha h e_{k-d}, d the vision delay in periods (latency + vision_every - 1),
   stable for alpha h < 2 sin(pi / (2 (2d + 1))) (2 without delay).
3. **theta_d loop** (Rd, k0_d; refusal).  s_{k+1} = (I - hA) s_k + h M^-1 Y theta~_k,
   theta~_{k+1} = theta~_k - h P (Y^T s_k + W^T Rd W theta~_k), with Y = Y_d(q, qd, qdd) of the
   path (Y_dr with qdr ~ qd) and W = W_d, the filtered regressor.  The gain: with P0 =
   max(|P_d(0)|_2, k0_d/sqrt(p_d)) (the bounded-gain forgetting keeps |P|_F < k0_d), the paper
   law's forward-Euler BGF may hold P = P0 I; the default law propagates P in information form,
   P^-1 <- e^(-lambda h) P^-1 + h W^T Rd W, so the P it uses has h l_max(P W^T Rd W) < 1
   whatever Rd and k0_d are: the check takes P = (I/P0 + h W^T Rd W)^-1.  Its spectral radius
   must stay <= 1 (modes of eigenvalue 1 -- parameters the path does not excite -- are
   neutral).
4. **theta_dk loop** (L_dk, nu; refusal).  The coupling law as seen by s: with
   u = Ybar theta~_dk, u_{k+1} = u_k - h c L_dk Ybar Ybar^T s_k, c = 1/(1 + nu |Ybar|_F^2)
   (the paper law: c = 1), s_{k+1} = (I - hA) s_k + h M^-1 u_k; G as in 1.  Without the
   normalization the loop gain grows like |Ybar|^2; with it, L_dk Ybar Ybar^T c <= L_dk / nu.
   Ybar is linear in qd, and qd is the arm's velocity: the path's q' through the joint loop
   (``arm_velocity``), which lags the reference where the path turns fast (on the paper
   scenario its largest |Ybar|^2 1.9e5 against 3.7e5 from the path's q'; the run's own 1.7e5:
   margin 2.02 at the path's worst sample, 2.08 along the run's states).
5. **theta_k loop** (Rk, k0_k; refusal).  Forward Euler of theta_k' = -P_k (2 alpha Y1^T Km1 Y1 +
   W_k^T Rk W_k) theta~_k (the tracking term with x~ ~ Y_k1 theta~_k, quasi-static): stable for
   h l_max(P_k (...)) < 2, Y_k1 the primary rows of Y_k(q, qd), W_k the filtered Y_k, and P_k
   the gain the BGF recursion is predicted to reach at that sample, run from P_k(0) along the
   whole path with the controller's W_k (``predicted_gain``; information form in the default
   law, as in 3; the paper law's forward-Euler BGF agrees to first order in h).  The paper
   scenario: predicted |P_k|_2 28.8 at 10 s, the run's own 28.8 (3.6 % apart at worst over the
   samples); it grows in the directions the path does not excite, so the loop keeps margin 6.4,
   where P_k = k0_k/sqrt(p) in every direction (the isotropic bound) gave 0.68.  Neither bounds
   the other (|P|_F < k0_k lets one direction reach k0_k): the designer asks its margin of both.
6. **Robust-bound adaptation** (L_r; warning).  Once D/zeta is past the joint loop's bound the
   tanh term chatters at the sampling rate with |s| = h D / (2 l_min(M)) (the relay's 2-cycle),
   and D' = L_r g |s| - N D grows exponentially when L_r h g / (2 l_min(M)) > N, g the share
   of the chatter that reaches the bound's driver: 1 in the paper law (driven by s_q), and
   tanh(h / (2 T_D)) in the default law, whose driver s_f is s_q through the T_D filter
   (0.01 for T_D = 50 ms at 1 kHz; ``robust_drive``).  The bound is L_r < 2 N l_min(M) / (h g)
   (a describing-function argument, hence a warning).
7. **Filters** (lambda_f, lambda_fk, T_v, T_shape).  The default law integrates them exactly
   (stable for every h): a bandwidth beyond 1/h is only warned about (the filter then passes
   nothing it was meant to smooth).  The paper law uses forward Euler: lambda h < 2 and
   h < 2 T_v are refusals.  lambda_d h < 1 and lambda_k h < 1 are checked on load.

A loop is *refused* when h >= h_c (margin h_c/h <= 1) and *warned* about when the margin is
below 2.  The rate that holds is 1/h_c; with margin 2, 2/h_c.  The maps of 3 and 4 contain the
joint loop: where their h_c is the joint loop's (within 2 %) the joint loop's finding names
the gain and theirs is not repeated.  The gain bound of 1, 3 and 4 is found by bisection on
the scale of that gain (others fixed); for 2, 5, 6 and 7 the loop is linear in gain * h.

Derived defaults
----------------
Gains the scenario omits are derived (``derive_gains``), each from the robot's inertia along
the path and the rate, for every robot:

* Kp = w_J Mbar, Mbar the mean of M(q) over the path samples (inertia-shaped: M^-1 Kp ~ w_J I
  in every direction), w_J = min(W_J, the largest w with joint-loop margin >= 4 at h);
  W_J = 5 alpha (the joint loop five times faster than the task loop);
* Km1 = 0.025 w_J lbar1, Km_i = 0.005 w_J lbar_i for every lower level i (the paper's ratios
  Km/Kp at its w_J), scaled down where a lower level's feedback in joint space, the path's mean
  of |J_i^T Km_i J_i|_2, would exceed LOWER_SHARE = 0.1 of the primary's (the welding arm's elbow
  height: an apparent mass of 37 kg gave Km3 = 4.98, 0.93 of the primary's feedback, and on
  shifted, faster seams, where that level stays near its singularity, 6 of 100 runs lost the
  seam by 2-13 mm; capped, 0.54, none of them; the family's planar chains sit at 0.002-0.082,
  unchanged), lbar the smallest eigenvalue of the mean task-space inertia
  (J M^-1 J^T)^-1 of each level;
* alpha = min(10, 0.25 * 2/h) (task loop margin >= 4); T_v = 1/(2 alpha) (damping 0.71);
* nu = 5e-5 2^j, the smallest j >= 0 with theta_dk margin >= 4;
* v_max = min(2.5, VELOCITY_SHARE x the slowest joint's velocity limit);
* rho_dk = 0.4, RHO_DK_NOISY = 0.1 with encoders or camera noise in [sensing]: the noise drives
  theta_dk across its consistency ball, and on the welding arm 0.4 and 0.2 let it turn a wrist
  mode unstable within 10-20 s, 0.1 and 0.02 not (the sensed loop, ramgen.sim.loopmap);
* f_v (the step's velocity estimator, [sensing] velocity_filter = "step" without a cutoff):
  f_J / tan(PHASE_V), f_J the joint loop's fastest mode, at most 0.4/h (``design_velocity_cutoff``);
* Rd, Rk: the paper's 5 and 0.8, halved while their loop's margin is below 4 and halving
  raises it (in the default law the theta_d loop's margin is set by its tracking coupling
  Y_dr P Y_dr^T through M^-1, which Rd does not lower: then Rd stays 5);
* L_r = min(1, 2 N l_min(M) / (4 h g(4 h))) (item 6: margin 4 on the robust bound's loop);
* lambda_f = min(2, 0.1/h), lambda_fk = min(20, 0.1/h) per row, T_shape = max(0.01, 10 h);
* k0_d = max(20, 3 |P_d(0)|_F), k0_k = max(10, 3 |P_k(0)|_F); where the theta_d (theta_k) loop's
  margin is still below 4 after Rd (Rk), k0_d (k0_k) is scaled down to the largest scale with
  margin 4, and P_d(0) (P_k(0)) with it where [estimates] gives none (its default 2.5 I, 1.5 I):
  on a light arm the loop's gain is M^-1 Y_dr P Y_dr^T, which only the bound P0 lowers
  (``_design_bgf_bounds``); a refusal that no Rd (Rk) lifts names k0_d, or estimates.P_d where
  |P_d(0)| alone is past the bound, with the value that holds;
* the rest (zeta, S, N, lambda_d, lambda_k, lambda_max, eps, Delta, rho_dk, b_max, v_max, e_max,
  T_D) are the paper scenario's values (zeta with the paper's L_r, its [gains.paper] entry): they set shapes and geometric sizes, not rates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ramgen.control import gains as gain_specs
from ramgen.control.adaptation import Exact, filtered_regressor, held
from ramgen.control.priority import saturation_scale
from ramgen.control.resolution import LAMBDA_B_C
from ramgen.model.ranges import joint_ranges

SAMPLES = 60
PATH_SPAN = 30.0    # s of the desired motion the check follows (the whole run when shorter)
WARN_MARGIN = 2.0
REACH_TOL = 0.01    # m: a kinematic path farther than this from the desired primary task is flagged
VELOCITY_SHARE = 0.5   # the designed v_max: this share of the slowest joint's velocity limit
NOISE_SHARE = 0.1      # 3 sigma of a joint's predicted torque noise within this share of its limit
LOWER_SHARE = 0.1      # a designed lower level's feedback in joint space: at most this share of the primary's
RHO_DK_NOISY = 0.1     # the designed rho_dk with encoders or camera noise (measured, docs/gaincheck.md)
PHASE_V = 10.0         # degrees: the designed velocity filter's lag at the joint loop's fastest mode
DERIVE_MARGIN = 4.0
PAPER = gain_specs.defaults()   # every gain's default (ramgen.control.gains)


@dataclass
class Path:
    """Samples of the desired motion, resolved kinematically, with the model there."""
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    M: list = field(default_factory=list)
    J: list = field(default_factory=list)
    Yd: list = field(default_factory=list)
    Yk: list = field(default_factory=list)
    Wd: list = field(default_factory=list)   # the filtered regressor of the theta_d prediction error
    Wk: list = field(default_factory=list)   # the filtered kinematic regressor
    m1: int = 0
    # the whole path at its step dt (the samples are rows ``index`` of it): q, q' and the
    # filtered kinematic regressor W_k at every step (for the loops that follow the path in
    # time: the arm's velocity through the joint loop, the theta_k gain P_k)
    dt: float = 0.0
    index: np.ndarray | None = None
    Q: np.ndarray | None = None
    QD: np.ndarray | None = None
    Wk_all: np.ndarray | None = None


def slowest_joint(sc) -> float:
    """The smallest joint velocity limit [rad/s or m/s]: [limits] qd_max, else the URDF's (inf: none)."""
    given = sc.limits.get("qd_max")
    vel = np.asarray(given, float) if given is not None else joint_ranges(sc.model)[2]
    return float(np.min(vel)) if len(vel) else math.inf


def plant_theta_d(sc) -> np.ndarray:
    gm = sc.model
    th = gm.theta_d if sc.plant_theta_d is None else np.asarray(sc.plant_theta_d, float)
    if sc.tool:
        from ramgen.model.physical import derived, physical_values
        th = th + (derived(gm, {**physical_values(gm), **sc.tool})["theta_d"] - gm.theta_d)
    return th


def path_samples(sc, count: int = SAMPLES) -> Path:
    """q, qd, qdd along the desired motion (module docstring) and M, J, Y_d, Y_k there."""
    gm = sc.model
    m1 = gm.level_rows()[0]
    th_d, th_k, th_kb = plant_theta_d(sc), gm.theta_k, gm.theta_kb
    span = min(sc.duration, PATH_SPAN)
    dt = min(2e-3, span / 2000)
    steps = max(2, int(math.ceil(span / dt)))
    tt = np.arange(steps + 1) * dt
    xd, xv, _ = sc.desired(tt)
    fJ, fx = gm.f("J"), gm.f("x")
    pick = lambda key: _scalar(sc.gains, key) if key in sc.gains else PAPER[key]
    alpha = min(pick("alpha"), 0.25 / dt)
    g = {key: pick(key) for key in ("lambda_max", "eps", "b_max")}
    v_max, T_v = pick("v_max"), pick("T_v")
    q = np.array(sc.q0, float)
    v_f = np.zeros(gm.n)
    Q = np.empty((steps + 1, gm.n))
    for k in range(steps + 1):
        Q[k] = q
        if k == steps:
            break
        J = np.asarray(fJ(q, th_k))
        r = xv[k] + alpha * (xd[k] - np.asarray(fx(q, th_kb)).ravel())
        J1 = J[:m1]
        J1p = np.linalg.pinv(J1)
        v1 = J1p @ r[:m1]
        if gm.m > m1:
            N1 = np.eye(gm.n) - J1p @ J1
            U, sig, Vt = np.linalg.svd(J[m1:] @ N1, full_matrices=False)
            v = N1 @ (Vt.T @ (damped_gains(sig, g) * (U.T @ (r[m1:] - J[m1:] @ v1))))
            v = v * float(saturation_scale(float(v @ v), v_max))
            v_f = held(v, v_f, dt, T_v)
            v1 = v1 + N1 @ v_f
        q = q + dt * v1
    QD = np.gradient(Q, dt, axis=0)
    QDD = np.gradient(QD, dt, axis=0)
    idx = np.unique(np.linspace(0, steps, count).round().astype(int))
    P = Path(t=tt[idx], q=Q[idx], qd=QD[idx], qdd=QDD[idx], m1=m1, dt=dt, index=idx, Q=Q, QD=QD)
    # the controller's filtered regressors along the whole path (its filters, exact over dt)
    N = steps + 1
    Ya, Yb, Yk = (_mapped(gm, f, Q, QD) for f in ("Ya", "Yb", "Yk"))
    f_d = Exact(math.exp(-pick("lambda_f") * dt))
    lam_fk = np.asarray(sc.gains["lambda_fk"], float).ravel() if "lambda_fk" in sc.gains \
        else np.full(gm.m, PAPER["lambda_fk"])
    f_k = Exact(np.exp(-lam_fk * dt)[:, None])
    W1, W2, Wk = Ya[0].copy(), np.zeros_like(Yb[0]), np.zeros_like(Yk[0])
    keep = set(idx.tolist())
    P.Wk_all = np.empty((N,) + Wk.shape)
    for j in range(N):
        if j in keep:
            P.Wd.append(filtered_regressor(Ya[j], W1, W2, pick("lambda_f")))
            P.Wk.append(Wk.copy())
        P.Wk_all[j] = Wk
        W1 = f_d(W1, Ya[j])
        W2 = f_d(W2, Yb[j])
        Wk = f_k(Wk, Yk[j])
    for k in range(len(idx)):
        qk, vk, ak = P.q[k], P.qd[k], P.qdd[k]
        P.M.append(gm.eval("M", qk, th_d))
        P.J.append(np.asarray(fJ(qk, th_k)))
        P.Yd.append(gm.eval("Yd", qk, vk, ak))
        P.Yk.append(gm.eval("Yk", qk, vk))
    return P


def damped_gains(sig, g) -> np.ndarray:
    """Per singular value sigma_j of the lower level's matrix, its damped inverse's gain
    sigma_j / (sigma_j^2 + lambda_j^2), lambda_j^2 = lambda_G^2 + lambda_B^2: the bounded
    resolution's damping (the Gaussian SRI and the b_max floor of
    ``ramgen.control.priority.level_damping``, the same law: tests/test_gaincheck.py), vectorized
    over the sigma_j in an order of operations of its own.  (Evaluated through level_damping
    itself the check's numbers move in their last digits where the path nears a singularity:
    the weld seam's h_c 0.012829600182513692 s becomes ...704.)"""
    lam2 = (g["lambda_max"] * np.exp(-(sig / g["eps"]) ** 2)) ** 2
    u2 = (sig * g["b_max"] / 2) ** 2
    lam2 = lam2 + np.where(u2 < 1, LAMBDA_B_C / g["b_max"] ** 2 * (1 - u2) ** 2, 0.0)
    return sig / (sig ** 2 + lam2)


def _mapped(gm, name, Q, QD) -> np.ndarray:
    """The regressor ``name``(q, qd) at every row of Q, QD: array (rows, r, c)."""
    f = gm.f(name)
    r, c = f.size_out(0)
    out = np.asarray(f.map(Q.shape[0])(Q.T, QD.T))       # r x (c * rows), one column block per row
    return out.reshape(r, Q.shape[0], c).transpose(1, 0, 2)


# ---------------------------------------------------------------------------- the loops

def _g(gains, key):
    v = gains[key]
    return np.atleast_2d(np.asarray(v, float))


def _scalar(gains, key):
    return float(_g(gains, key)[0, 0])


def _feedback(J, m1: int, gains: dict) -> np.ndarray:
    """Kp + J1^T Km1 J1 + sum_i J_i^T Km_i J_i: the torque's slope in the velocity error through
    the joint and task feedback, each lower level's rows with its own Km_i."""
    B = _g(gains, "Kp") + J[:m1].T @ _g(gains, "Km1") @ J[:m1]
    off, i = m1, 2
    while J.shape[0] > off and f"Km{i}" in gains:
        K = np.atleast_2d(_g(gains, f"Km{i}"))
        Ji = J[off:off + K.shape[0]]
        B = B + Ji.T @ K @ Ji
        off, i = off + K.shape[0], i + 1
    return B


def joint_matrix(P: Path, k: int, gains: dict, D0, n: int) -> np.ndarray:
    """A of the joint loop at path sample k (module docstring, item 1)."""
    M, J, m1 = P.M[k], P.J[k], P.m1
    B = _feedback(J, m1, gains) + np.diag(np.asarray(D0, float)) / _scalar(gains, "zeta")
    J1p = np.linalg.pinv(J[:m1])
    return np.linalg.solve(M, B) + _scalar(gains, "alpha") * (J1p @ J[:m1])


def joint_hcrit(P: Path, gains: dict, D0, n: int) -> tuple[float, int]:
    """h_c of the joint loop and the path sample where it is smallest."""
    best, where = math.inf, 0
    for k in range(len(P.t)):
        lam = np.linalg.eigvals(joint_matrix(P, k, gains, D0, n))
        if np.any(lam.real <= 0):
            return 0.0, k
        hc = float(np.min(2 * lam.real / np.abs(lam) ** 2))
        if hc < best:
            best, where = hc, k
    return best, where


def velocity_noise(se, h: float, n: int) -> np.ndarray:
    """Standard deviation per joint of the controller's velocity from rounded encoders: the
    rounding e (uniform, variance d^2/12, d = 2 pi / counts) through the backward difference and
    the first-order filter y_k = a y_{k-1} + (1 - a)(e_k - e_{k-1})/h, whose impulse response
    has squared sum 2/(1 + a): var y = (1 - a)^2 2/(1 + a) d^2/(12 h^2) (exact on average over the
    fraction f of a count the joint moves a period; at a steady f the differenced rounding's
    variance is f (1 - f) d^2 <= d^2/4 against d^2/6, so at most 1.22x in std).  Zero where the
    controller sees the true velocity (no velocity_cutoff_hz) or the encoders are ideal."""
    if not se.quantized or se.velocity_cutoff_hz is None:
        return np.zeros(n)
    a = se.filter_coefficient(h)
    return se.resolution() / math.sqrt(12) / h * (1 - a) * math.sqrt(2 / (1 + a))


def joint_loop_frequency(P: Path, gains: dict, D0, n: int) -> float:
    """The joint loop's fastest mode along the path [Hz]: max |l(A)| / (2 pi) over the samples."""
    return max(float(np.max(np.abs(np.linalg.eigvals(joint_matrix(P, k, gains, D0, n)))))
               for k in range(len(P.t))) / (2 * math.pi)


def design_velocity_cutoff(sc, P: Path | None = None) -> float:
    """The step estimator's cutoff f_v [Hz] for velocity_filter = "step" without a cutoff: as
    much filtering of the encoders' noise as the joint loop allows, the first-order filter's lag
    at the loop's fastest mode f_J at most PHASE_V (f_v = f_J / tan PHASE_V), and below 0.4/h
    (the filter passes nothing it smooths beyond that).  Measured on the welding arm (f_J 24.8 Hz:
    141 Hz) in the sensed loop (ramgen.sim.loopmap) against the 200 Hz of the sensing examples."""
    P = P or path_samples(sc)
    f_J = joint_loop_frequency(P, sc.gains, sc.estimates["D"], sc.model.n)
    return float(min(f_J / math.tan(math.radians(PHASE_V)), 0.4 / sc.h))


def torque_noise(sc, P: Path, gains: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(encoder part, camera part) of each joint's torque-noise standard deviation [N m] and
    3 sigma of their sum as a share of each joint's limit, at the path sample where the largest
    share is reached, and that sample.  The velocity
    noise enters through the torque's slope in q' (M A of the joint loop: K_p, the task
    feedback, D(0)/zeta, the coupling term); the camera noise n_x of the primary rows through
    the reference velocity (q'_r = J1^+ (xd' + alpha (xd - x_m))): (K_p + D(0)/zeta) alpha J1^+
    and J1^T K_m1 alpha.  The lower levels' share of the camera noise is bounded by v_max and
    left out; so is the encoders' position noise (d / sqrt 12 rad, through J and M only)."""
    gm, h, se = sc.model, sc.h, sc.sensing
    n, m1 = gm.n, P.m1
    sv = velocity_noise(se, h, n)
    sx = np.zeros(m1)
    if se.noisy:
        sx = np.asarray(se.vision_noise, float)[:m1]
    alpha, zeta = _scalar(gains, "alpha"), _scalar(gains, "zeta")
    Dz = np.diag(np.asarray(sc.estimates["D"], float)) / zeta
    lim = np.asarray(sc.tau_limit_vector, float)
    best = None
    for k in range(len(P.t)):
        M, J = P.M[k], P.J[k]
        J1p = np.linalg.pinv(J[:m1])
        Kv = M @ joint_matrix(P, k, gains, sc.estimates["D"], n)
        Kx = alpha * ((_g(gains, "Kp") + Dz) @ J1p + J[:m1].T @ _g(gains, "Km1"))
        enc = np.sqrt((Kv ** 2) @ (sv ** 2))
        cam = np.sqrt((Kx ** 2) @ (sx ** 2))
        share = 3 * np.hypot(enc, cam) / lim
        if best is None or share.max() > best[2].max():
            best = (enc, cam, share, k)
    return best


def path_error(gm, P: Path, sc) -> tuple[float, float]:
    """The largest primary-task error [m] of the kinematic path once its start-up transient
    is over, and when: after the first second, or after 5/alpha where that is sooner (the
    resolution closes the task error at the rate alpha: 5/alpha leaves e^-5 of the initial
    offset).  A run shorter than that is all transient and is not judged."""
    xd, _, _ = sc.desired(P.t)
    alpha = _scalar(sc.gains, "alpha") if "alpha" in sc.gains else PAPER["alpha"]
    late = P.t >= min(1.0, 5.0 / alpha)
    err = [float(np.linalg.norm(gm.eval("x", q, gm.theta_kb)[:P.m1] - xd[k, :P.m1]))
           for k, q in enumerate(P.q)]
    err = np.where(late, err, 0.0)
    k = int(np.argmax(err))
    return float(err[k]), float(P.t[k])


def robust_room(P: Path, gains: dict, D0, n: int, h: float) -> float:
    """The largest D (the same on every joint, on top of D(0)) with the joint loop stable at h:
    the robust term D tanh(s/zeta) has slope D/zeta, which adds to the joint loop's gain as the
    bound D is learnt (module docstring, item 1)."""
    D0 = np.asarray(D0, float)
    if joint_hcrit(P, gains, D0, n)[0] <= h:
        return 0.0
    ok = lambda d: joint_hcrit(P, gains, D0 + d, n)[0] > h
    return _hcrit_by_bisection(ok, 0.01 * _scalar(gains, "zeta") / h)


def _radius(Amat) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(Amat))))


def _stable(Amat) -> bool:
    return _radius(Amat) <= 1 + 1e-9


def robust_drive(L_r: float, h: float, T_D: float | None) -> float:
    """L_r h g: the growth per period of the robust bound D per unit of D / (2 l_min(M)) when
    the tanh term chatters in the sampling rate's 2-cycle (module docstring, item 6); g is the
    share of the chatter that reaches the bound's driver: 1 for the paper law (s_q itself),
    the held first-order filter's gain at the Nyquist frequency, tanh(h / (2 T_D)), for the
    default law's s_f (s_q alternating +-a leaves s_f alternating +-a (1 - e)/(1 + e), e =
    exp(-h/T_D))."""
    return L_r * h * (1.0 if T_D is None else math.tanh(h / (2 * T_D)))


def _robust_filter(sc, g) -> float | None:
    """T_D of the robust bound's driver filter: None in the paper law (no filter)."""
    return None if sc.options.law == "paper" else _scalar(g, "T_D") if "T_D" in g else PAPER["T_D"]


def _hcrit_by_bisection(stable_at, h0: float) -> float:
    """The largest h with stable_at(h) (assumed monotone), to 0.5 %, searched around h0."""
    lo, hi = 0.0, h0
    while stable_at(hi):
        lo, hi = hi, hi * 2
        if hi > 1e3 * h0:
            return math.inf
    while hi - lo > 5e-3 * hi:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if stable_at(mid) else (lo, mid)
    return lo


def _iso(P0, k0, p):
    return max(float(np.linalg.norm(P0, 2)), k0 / math.sqrt(p))


def effective_gain(P0, W, R, h: float, law: str) -> np.ndarray:
    """The adaptation gain P the theta update uses, from P0 (a number: P0 I; or a matrix): P0
    for the paper law (forward Euler of the BGF); for the default law the information-form
    update P^-1 = P0^-1 + h W^T R W of one period (module docstring, item 3), which keeps
    h l_max(P W^T R W) < 1."""
    p = W.shape[1]
    P0 = P0 * np.eye(p) if np.ndim(P0) == 0 else np.asarray(P0, float)
    if law == "paper":
        return P0
    return np.linalg.inv(np.linalg.inv(P0) + h * (W.T @ R @ W))


def theta_d_map(P: Path, k: int, gains, D0, n, Pd, h, law="default"):
    A = joint_matrix(P, k, gains, D0, n)
    M, Y, W = P.M[k], P.Yd[k], P.Wd[k]
    Rd = _g(gains, "Rd")
    p = Y.shape[1]
    Pe = effective_gain(Pd, W, Rd, h, law)
    top = np.hstack([np.eye(n) - h * A, h * np.linalg.solve(M, Y)])
    bot = np.hstack([-h * Pe @ Y.T, np.eye(p) - h * Pe @ (W.T @ Rd @ W)])
    return np.vstack([top, bot])


def theta_d_stable(P: Path, gains, D0, n, Pd, h, law) -> bool:
    """Whether the theta_d loop's map is stable at every path sample (with gain bound Pd, period h)."""
    return all(_stable(theta_d_map(P, k, gains, D0, n, Pd, h, law)) for k in range(len(P.t)))


def theta_dk_map(P: Path, k: int, gains, D0, n, Ybar, h, law):
    A = joint_matrix(P, k, gains, D0, n)
    c = 1.0 if law == "paper" else 1.0 / (1.0 + _scalar(gains, "nu") * float(np.sum(Ybar ** 2)))
    L = _scalar(gains, "L_dk")
    top = np.hstack([np.eye(n) - h * A, h * np.linalg.inv(P.M[k])])
    bot = np.hstack([-h * c * L * (Ybar @ Ybar.T), np.eye(n)])
    return np.vstack([top, bot])


def arm_velocity(sc, P: Path, gains) -> np.ndarray:
    """The arm's q' at the path samples: the kinematic path's q' (the reference the joint loop
    follows) through the joint loop, v' = A_s (q'_path - v), A_s = M^-1 (Kp + sum_i J_i^T Km_i
    J_i) (the loop of s, module docstring item 1, without its alpha and robust terms), backward
    Euler at the path's step from v(0) = q'_path(0).  Where the path turns fast (a lower level's
    singular window) the arm's velocity lags the reference and its peaks are lower: on the paper
    scenario the largest |Ybar|^2 over the samples is 1.9e5 with it against 3.7e5 with the
    kinematic q', and the run's own largest (10 ms grid) 1.7e5.  The samples' q' where the
    whole path is not kept (a Path built by hand)."""
    if P.Q is None:
        return P.qd
    gm, n = sc.model, sc.model.n
    last = int(P.index[-1])
    th_d = plant_theta_d(sc)
    fM, fJ = gm.f("M"), gm.f("J")
    Ms = np.asarray(fM.map(last + 1)(P.Q[:last + 1].T, np.tile(th_d[:, None], last + 1)))
    Js = np.asarray(fJ.map(last + 1)(P.Q[:last + 1].T, np.tile(gm.theta_k[:, None], last + 1)))
    Ms = Ms.reshape(n, last + 1, n).transpose(1, 0, 2)
    Js = Js.reshape(gm.m, last + 1, n).transpose(1, 0, 2)
    v, out, want = P.QD[0].copy(), [], set(P.index.tolist())
    for j in range(last + 1):
        if j in want:
            out.append(v.copy())
        Ad = P.dt * np.linalg.solve(Ms[j], _feedback(Js[j], P.m1, gains))
        v = np.linalg.solve(np.eye(n) + Ad, v + Ad @ P.QD[min(j + 1, len(P.QD) - 1)])
    return np.array(out)


def ybar_samples(gm, P: Path, gains, V=None) -> list:
    """Ybar(q, qd, G) along the path, G = -alpha J1^+ [I 0] (module docstring, item 1), qd the
    arm's velocity V at the samples (``arm_velocity``; the path's q' when not given)."""
    out = []
    if not gm.manifest["coupling"]:   # no coupling parameters (theta_k empty): Ybar is n x 0
        return [np.zeros((gm.n, 0)) for _ in P.t]
    V = P.qd if V is None else V
    alpha = _scalar(gains, "alpha")
    for k in range(len(P.t)):
        J = P.J[k]
        G = np.zeros((gm.n, gm.m))
        G[:, :P.m1] = -alpha * np.linalg.pinv(J[:P.m1])
        out.append(np.asarray(gm.f("Ybar")(P.q[k], V[k], G)))
    return out


@dataclass
class Finding:
    loop: str
    gain: str            # the gain named in the message
    value: float
    bound: float         # largest value of the gain that holds at h (others fixed; smallest for a T_ gain);
                         # inf: every value holds; nan: not searched (margin >= WARN_MARGIN)
    h_crit: float        # the loop is stable for h < h_crit
    h: float
    severity: str        # "ok" | "warn" | "refuse"
    t_worst: float | None = None   # the path time of the worst sample (joint loop)
    note: str = ""
    where: str = "gains"           # the table the gain is in (estimates: P_d(0), P_k(0))
    extra: dict = field(default_factory=dict)   # what a finding of its own kind carries (sensed loop)

    @property
    def lower_bound(self) -> bool:
        """Whether the gain's bound is a lower one (a time constant, T_...), not an upper one."""
        return self.gain.startswith("T_")

    @property
    def margin(self) -> float:
        return self.h_crit / self.h if self.h > 0 else math.inf

    def message(self, src: str) -> str:
        if self.loop == "sensed loop":
            e = self.extra
            rm, tm, fm = e.get("moving", (0.0, None, 0.0))
            if not math.isfinite(self.value):
                return (f"{src}: sensing: the run with the scenario's sensing diverged at t = {self.t_worst:.3g} s "
                        f"(ramgen.sim.loopmap)")
            g, gj = e.get("growth", 0.0), e.get("growth_joint", 0)
            what = ("is at or past 1 (the map frozen in time)" if self.value >= 1 else
                    f"decays by {100 * (1 - self.value):.2g} % a period only" if self.value > 0.95 else "decays")
            what += (": unstable" if self.severity == "refuse" else "")
            what += (f", and the run's velocity content above ~50 Hz grows {g:.2f}x over the hold (joint {gj})"
                     if g > 1.2 else f"; the run's velocity content above ~50 Hz does not grow over the hold "
                     f"({g:.2f}x at most)")
            moving = (f"; along the motion the fastest mode reaches {rm:.3f} ({fm:.0f} Hz at t = {tm:.3g} s)"
                      if tm is not None else "")
            return (f"{src}: sensing: with the sensing's dynamics (velocity filter, latency) and the estimates' drift "
                    f"under its noise, the closed loop's fastest mode with the path's end held ({self.note} Hz, "
                    f"modulus {self.value:.3f} a period at t = {self.t_worst:.3g} s, the scenario ends at "
                    f"{e.get('end', 0.0):.3g} s) {what}{moving}; a lower gain on the joints it moves (Kp, L_dk, "
                    f"rho_dk), finer encoders or another velocity_cutoff_hz lower it (ramgen.sim.loopmap)")
        if self.loop == "sensor noise":
            larger = self.extra["source"]
            lever = ("finer encoders, a lower velocity_cutoff_hz or lower K_p, K_m, D(0)" if larger == "encoders"
                     else "a quieter camera or lower alpha, K_p, K_m1")
            what = "above" if self.severity == "warn" else "within"
            return (f"{src}: sensing: the predicted torque noise is {what} {100 * self.bound:g} % of a limit: "
                    f"{self.note}; the larger: the {larger} ({100 * self.value:.2g} % of the limit); {lever} lower it")
        if self.loop == "joint velocity":
            lower = self.extra["lower"]
            return (f"{src}: gains.v_max = {self.value:.4g}: the {lower} lower levels may together ask "
                    f"{lower} x v_max = {lower * self.value:.4g} rad/s of a joint whose velocity limit is "
                    f"{self.extra['slowest']:.4g} (the slowest joint, [limits] qd_max or the URDF); "
                    f"v_max <= {self.bound:.4g} keeps them within it")
        if self.loop == "path":
            return (f"{src}: trajectory: the desired motion is not reachable: the kinematic path is "
                    f"{self.value:.3g} m from the primary task at t = {self.t_worst:.3g} s{self.note}")
        rate = 1 / self.h_crit if self.h_crit > 0 else math.inf
        rate_s = "no rate" if not math.isfinite(rate) else f"a rate >= {rate:.4g} Hz ({2 * rate:.4g} Hz for margin 2)"
        rel = ">" if self.lower_bound else "<"
        bound = ("no value" if self.bound <= 0 else "any value" if self.bound == math.inf
                 else "another value" if math.isnan(self.bound) else f"{self.gain} {rel} {self.bound:.4g}")
        what = "unstable" if self.severity == "refuse" else f"margin {self.margin:.2f} < {WARN_MARGIN:g}"
        return (f"{src}: {self.where}.{self.gain} = {self.value:.4g}: the sampled {self.loop} loop is {what} at "
                f"{1 / self.h:.4g} Hz (h_c = {self.h_crit:.4g} s"
                + ("" if self.t_worst is None else f", worst at t = {self.t_worst:.3g} s of the path") + "); "
                f"it holds with {bound} or {rate_s}{self.note}")


def _severity(hc, h, refusing=True):
    if hc <= h:
        return "refuse" if refusing else "warn"
    return "warn" if hc < WARN_MARGIN * h else "ok"


def _scale_bound(gains, key, holds, value):
    """The largest c * value of gains[key] with holds(gains'), by bisection on c (0 if none)."""
    base = _g(gains, key)

    def ok(c):
        g2 = dict(gains)
        g2[key] = base * c
        return holds(g2)
    if not ok(1e-9):
        return 0.0
    c = _hcrit_by_bisection(ok, 1.0)
    return c * value


def check(sc, P: Path | None = None, loops=None) -> list[Finding]:
    """The findings of every loop (module docstring), or of the loops named in ``loops``."""
    gm, g, h = sc.model, sc.gains, sc.h
    if sc.options.scheme != "ram":
        return []
    P = P or path_samples(sc)
    n = gm.n
    D0 = sc.estimates["D"]
    out = []
    times = P.t

    # 0. the path itself: a desired motion the arm cannot follow makes every sample unreliable
    reach = path_error(gm, P, sc)
    if reach[0] > REACH_TOL:
        out.append(Finding("path", "trajectory", reach[0], REACH_TOL, math.inf, h, "warn", reach[1],
                           " (the kinematic resolution of the desired primary task stays this far [m] from it: "
                           "the motion leaves the workspace or crosses a singularity of the primary task, and "
                           "the loops' findings there are unreliable)"))
    # 1. joint loop
    hc, kw = joint_hcrit(P, g, D0, n)
    hc_joint = hc
    kp = float(np.linalg.norm(_g(g, "Kp"), 2))
    bound = math.nan             # searched only where the margin is short
    if hc <= WARN_MARGIN * h:
        bound = _scale_bound(g, "Kp", lambda g2: joint_hcrit(P, g2, D0, n)[0] > h, kp)
    d_room = robust_room(P, g, D0, n, h)
    out.append(Finding("joint", "Kp", kp, bound, hc, h, _severity(hc, h), float(times[kw]),
                       f" (h l_max(M^-1 K) = {2 * h / hc if hc > 0 else math.inf:.3g}, unstable above 2; "
                       f"l_min(M) = {min(np.linalg.eigvalsh(M).min() for M in P.M):.4g} kg m^2; the robust "
                       f"term's slope D/zeta keeps it stable up to D = {d_room:.3g} N m)"))
    # 2. task loop
    d = sc.sensing.vision_latency + sc.vision_every - 1
    alpha = _scalar(g, "alpha")
    hc = 2 * math.sin(math.pi / (2 * (2 * d + 1))) / alpha
    out.append(Finding("task", "alpha", alpha, alpha * hc / h, hc, h, _severity(hc, h), None,
                       f" (vision delay {d} periods)"))
    # 3. theta_d loop
    Pd = _iso(sc.estimates["P_d"], _scalar(g, "k0_d"), len(gm.theta_d))

    def theta_d_holds(gg, hh):
        return theta_d_stable(P, gg, D0, n, Pd, hh, sc.options.law)
    hc = _hcrit_by_bisection(lambda hh: theta_d_holds(g, hh), h)
    rd = float(np.linalg.norm(_g(g, "Rd"), 2))
    bound = math.nan if hc > WARN_MARGIN * h else _scale_bound(g, "Rd", lambda g2: theta_d_holds(g2, h), rd)
    found = Finding("theta_d adaptation", "Rd", rd, bound, hc, h, _severity(hc, h), None,
                    f" (with |P_d| <= {Pd:.3g}, from k0_d)")
    if found.severity != "ok" and (bound <= 0 or not math.isfinite(bound)):
        # no Rd holds (or every Rd does, at too small a margin): the lever is the gain's bound
        # P0 (k0_d, or P_d(0) itself), for stability (a refusal) or margin 2 (a warning)
        hh = h if found.severity == "refuse" else WARN_MARGIN * h
        found = _gain_bound_lever(found, sc, g, "k0_d", "P_d",
                                  lambda P0: theta_d_stable(P, g, D0, n, P0, hh, sc.options.law))
    out.append(_adaptation(found, hc_joint))
    # 4. theta_dk loop (none without coupling parameters)
    if gm.manifest["coupling"]:
        Yb = ybar_samples(gm, P, g, arm_velocity(sc, P, g))
        out.append(_theta_dk_finding(sc, P, g, Yb, D0, hc_joint))
    # 5. theta_k loop (none without kinematic parameters: a stack of known tasks)
    if len(gm.theta_k):
        out.append(_theta_k_finding(sc, P, g, alpha))
    # 6. robust bound
    lmin = min(np.linalg.eigvalsh(M).min() for M in P.M)
    lr, nN = _scalar(g, "L_r"), _scalar(g, "N")
    T_D = _robust_filter(sc, g)
    hc = _hcrit_by_bisection(lambda hh: robust_drive(lr, hh, T_D) < 2 * nN * lmin, h)
    out.append(Finding("robust-bound adaptation", "L_r", lr, 2 * nN * lmin / robust_drive(1.0, h, T_D), hc, h,
                       _severity(hc, h, refusing=False), None,
                       f" (D chatters and grows when L_r h g / (2 l_min(M)) > N = {nN:g}, g = "
                       + ("1: the paper law drives D with s_q itself)" if T_D is None else
                          f"tanh(h / (2 T_D)) = {robust_drive(1.0, h, T_D) / h:.3g}: the share of the chatter "
                          f"that passes the T_D = {T_D:g} s filter of s_f)")))
    # 7. filters
    paper = sc.options.law == "paper"
    for key, rate in (("lambda_f", _scalar(g, "lambda_f")), ("lambda_fk", float(np.max(_g(g, "lambda_fk")))),
                      ("T_v", 1 / _scalar(g, "T_v") if "T_v" in g else None),
                      ("T_shape", 1 / _scalar(g, "T_shape"))):
        if rate is None:
            continue
        euler = paper and key != "T_shape"
        hc = (2 if euler else 1) / rate
        val = 1 / rate if key.startswith("T_") else rate
        bound = val * (h / hc if key.startswith("T_") else hc / h)
        out.append(Finding("filter" if not key.startswith("T_") else "time-constant", key, val, bound, hc, h,
                           _severity(hc, h, refusing=euler), None,
                           " (forward Euler: 2/h)" if euler else " (exact discretization: only a bandwidth above 1/h)"))
    # 8. sensor noise: the torque noise each joint receives from the encoders and the camera
    if not sc.sensing.ideal:
        enc, cam, share, k = torque_noise(sc, P, g)
        lim = np.asarray(sc.tau_limit_vector, float)
        j = int(np.argmax(share))
        out.append(Finding("sensor noise", "sensing", float(share[j]), NOISE_SHARE, math.inf, h,
                           "warn" if share[j] > NOISE_SHARE else "ok", float(times[k]),
                           f"joint {j + 1}: 3 sigma = {3 * math.hypot(enc[j], cam[j]):.3g} N m of its {lim[j]:.4g} N m "
                           f"limit ({100 * enc[j] ** 2 / max(enc[j] ** 2 + cam[j] ** 2, 1e-300):.0f} % of the variance "
                           f"from the encoders' velocity, the rest from the camera)",
                           extra={"source": "encoders" if enc[j] >= cam[j] else "camera"}))
    # 9. joint velocity: the lower levels' contributions (each bounded by v_max) against the
    # slowest joint's velocity limit (warning: the primary task's own velocity adds to them)
    lower, slowest = len(gm.levels) - 1, slowest_joint(sc)
    if "v_max" in g and lower > 0 and math.isfinite(slowest):
        v_max, bound = _scalar(g, "v_max"), slowest / lower
        out.append(Finding("joint velocity", "v_max", v_max, bound, math.inf, h,
                           "warn" if v_max > bound else "ok", None, extra={"lower": lower, "slowest": slowest}))
    return [f for f in out if loops is None or f.loop in loops]


def _gain_bound_lever(found: Finding, sc, g, k0: str, p0: str, holds) -> Finding:
    """The finding of an adaptation loop that no value of its R gain holds, naming its lever
    instead: k0 (the BGF bound, P0 = max(|P(0)|_2, k0/sqrt(p))) with the largest value that
    holds (``holds(P0)``: the loop at P0, stable or at margin 2 as the finding is a refusal or
    a warning), or estimates.<p0> when P(0) alone is too large."""
    p = np.asarray(sc.estimates[p0]).shape[0]
    p0_norm = float(np.linalg.norm(sc.estimates[p0], 2))
    p0_frob = float(np.linalg.norm(sc.estimates[p0]))
    if not holds(1e-9 * max(p0_norm, 1.0)):
        return found   # not the gain: the joint loop's finding names its lever
    top = _hcrit_by_bisection(holds, _iso(sc.estimates[p0], _scalar(g, k0), p))
    which = "the bound for margin 2; " if found.severity == "warn" else ""
    k0_top = top * math.sqrt(p)
    if k0_top > p0_frob:
        return replace(found, gain=k0, value=_scalar(g, k0), bound=k0_top,
                       note=f" ({which}P0 = max(|{p0}(0)|_2, {k0}/sqrt({p})), |{p0}(0)|_F = {p0_frob:.3g})")
    # k0 must exceed |P(0)|_F (parse.py): P(0) comes down first (|P(0)|_2 < top keeps an
    # isotropic P(0)'s |P(0)|_F below k0_top)
    return replace(found, gain=p0, value=p0_norm, bound=top, where="estimates",
                   note=f" ({which}P0 = max(|{p0}(0)|_2, {k0}/sqrt({p})); with {k0} < {k0_top:.4g}, "
                        f"which must exceed |{p0}(0)|_F)")


def _theta_dk_finding(sc, P, g, Yb, D0, hc_joint) -> Finding:
    """Loop 4 (module docstring)."""
    h, n = sc.h, sc.model.n

    def theta_dk_holds(gg, hh):
        return all(_stable(theta_dk_map(P, k, gg, D0, n, Yb[k], hh, sc.options.law)) for k in range(len(P.t)))
    hc = _hcrit_by_bisection(lambda hh: theta_dk_holds(g, hh), h)
    ldk = _scalar(g, "L_dk")
    severity = _severity(hc, h)
    hh = h if severity == "refuse" else WARN_MARGIN * h   # a warning's bound: the one for margin 2
    bound = math.nan if severity == "ok" else _scale_bound(g, "L_dk", lambda g2: theta_dk_holds(g2, hh), ldk)
    return _adaptation(Finding("theta_dk adaptation", "L_dk", ldk, bound, hc, h, severity, None,
                               f" (nu = {_scalar(g, 'nu'):.3g})"
                               + (" (the bound for margin 2)" if severity == "warn" else "")), hc_joint)


def predicted_gain(P: Path, P0: np.ndarray, R, lam0: float, k0: float) -> list | None:
    """The BGF gain P_k at the path samples, run along the whole path from P_k(0) = P0 in
    information form at the path's step dt, P^-1 <- exp(-lambda dt) P^-1 + dt W_k^T R W_k,
    lambda = lambda0 (1 - |P|_F / k0) (ramgen.control.adaptation: the controller's own
    recursion at its period h; at dt = 2h the same ODE, exact to first order), W_k the
    controller's filtered regressor along the path.  None where the whole path is not kept."""
    if P.Wk_all is None:
        return None
    Pinv, Pk = np.linalg.inv(P0), np.array(P0, float)
    want, out = set(P.index.tolist()), []
    for j in range(int(P.index[-1]) + 1):
        if j in want:
            out.append(Pk)
        W = P.Wk_all[j]
        lam = lam0 * (1 - float(np.linalg.norm(Pk)) / k0)
        Pinv = math.exp(-lam * P.dt) * Pinv + P.dt * (W.T @ R @ W)
        Pk = np.linalg.inv(Pinv)
        Pk = (Pk + Pk.T) / 2
    return out


def _theta_k_finding(sc, P, g, alpha, predicted: bool = True) -> Finding:
    """Loop 5 (module docstring).  The bound on Rk is searched (the loop's gain is not linear
    in Rk: the tracking term 2 alpha Y1^T Km1 Y1 stays); where no Rk holds, the lever is the
    BGF bound k0_k (or P_k(0)), named with a value that holds (``_gain_bound_lever``).
    ``predicted``: P_k as the BGF recursion runs it along the path (``predicted_gain``; the
    check), else P0 I, P0 = max(|P_k(0)|_2, k0_k/sqrt(p)) (the isotropic bound; the designer
    asks its margin of both); a Path without the whole path's arrays takes the latter."""
    gm, h = sc.model, sc.h
    p = len(gm.theta_k)
    Pk0 = np.asarray(sc.estimates["P_k"], float)
    k0_k = _scalar(g, "k0_k")
    Pk = _iso(Pk0, k0_k, p)
    predicted = predicted and P.Wk_all is not None   # a Path without the whole path: the bound

    def gains_along(P0, gg, k0=None):
        """P_k at each sample: predicted from P_k(0) with the BGF bound k0 (the scenario's
        k0_k; for a lever's trial bound P0, k0 = P0 sqrt(p) and P_k(0) brought within P0 when
        larger), or P0 I."""
        if not predicted:
            return [P0] * len(P.t)
        c = 1.0 if k0 is not None else min(1.0, P0 / float(np.linalg.norm(Pk0, 2)))
        if k0 is None:
            k0 = max(P0 * math.sqrt(p), 1.0001 * c * float(np.linalg.norm(Pk0)))
        return predicted_gain(P, c * Pk0, _g(gg, "Rk"), _scalar(gg, "lambda_k"), k0)

    def theta_k_hcrit(P0, gg=g, k0=None):
        lk = 0.0
        for k, Pg in enumerate(gains_along(P0, gg, k0)):
            Y, W = P.Yk[k], P.Wk[k]
            H = 2 * alpha * Y[:P.m1].T @ _g(gg, "Km1") @ Y[:P.m1] + W.T @ _g(gg, "Rk") @ W
            Pe = effective_gain(Pg, W, _g(gg, "Rk"), h, sc.options.law)
            lk = max(lk, float(np.max(np.linalg.eigvals(Pe @ H).real)))
        return 2 / lk if lk > 0 else math.inf
    own = k0_k if predicted else None   # the scenario's own bound (a lever's trials set theirs)
    hc = theta_k_hcrit(Pk, g, own)
    rk = float(np.linalg.norm(_g(g, "Rk"), 2))
    if predicted:
        # the gain the run is predicted to use: unstable there is a refusal
        severity = _severity(hc, h)
        peak = max(float(np.linalg.norm(x, 2)) for x in gains_along(Pk, g, own))
        note = f" (with P_k predicted along the path: |P_k|_2 <= {peak:.3g}, its BGF bound k0_k = {k0_k:.3g})"
    else:
        # a refusal needs the loop unstable with the gain the run starts with; unstable only
        # once P_k has grown to its BGF bound k0_k (which the run may never reach) is a warning
        hc0 = theta_k_hcrit(float(np.linalg.norm(Pk0, 2)))
        severity = _severity(hc, h) if hc0 < h else _severity(hc, h, refusing=False)
        note = f" (with |P_k| <= {Pk:.3g}, from k0_k)"
    hh = h if severity == "refuse" else WARN_MARGIN * h
    bound = math.nan if severity == "ok" else _scale_bound(g, "Rk", lambda g2: theta_k_hcrit(Pk, g2, own) > hh, rk)
    found = Finding("theta_k adaptation", "Rk", rk, bound, hc, h, severity, None, note)
    if severity != "ok" and (bound <= 0 or not math.isfinite(bound)):
        found = _gain_bound_lever(found, sc, g, "k0_k", "P_k", lambda P0: theta_k_hcrit(P0) > hh)
    return found


def _adaptation(f: Finding, hc_joint: float) -> Finding:
    """An adaptation loop whose h_c is the joint loop's (its map contains the joint loop) adds
    nothing: the joint loop's finding names the gain."""
    if f.h_crit >= 0.98 * hc_joint and f.severity != "ok":
        f.severity, f.bound = "ok", math.nan
        f.note += " (limited by the joint loop)"
    return f


def problems(findings) -> tuple[list, list]:
    return ([f for f in findings if f.severity == "refuse"], [f for f in findings if f.severity == "warn"])


def bound_text(f: Finding) -> str:
    """The bound column: the gain's range that holds at this rate, the others fixed (an upper
    bound, or a lower one for a time constant), or why there is none."""
    if math.isnan(f.bound):
        return "-"
    rel = ">" if f.lower_bound else "<"
    if f.bound <= 0:
        return "none holds"
    return "any" if not math.isfinite(f.bound) else f"{f.gain} {rel} {f.bound:.4g}"


def table(findings) -> str:
    rows = ["loop | gain | value | bound at this rate | h_c [s] | margin h_c/h | rate that holds [Hz] | verdict"]
    for f in findings:
        rows.append(" | ".join([f.loop, f.gain, f"{f.value:.4g}", bound_text(f),
                                f"{f.h_crit:.4g}", f"{f.margin:.3g}",
                                "any" if math.isinf(f.h_crit) else f"{1 / f.h_crit:.4g}" if f.h_crit > 0 else "none", f.severity]))
    if any(math.isnan(f.bound) for f in findings):
        rows.append(f"(bound -: not searched, the loop's margin is at least {WARN_MARGIN:g} at this rate)")
    return "\n".join(rows)


# ---------------------------------------------------------------------------- derived defaults

def _mean_task_inertia_min(P: Path, rows: slice) -> float | None:
    """The smallest eigenvalue of the level's task-space inertia (J M^-1 J^T)^-1, averaged over
    the samples where the level moves (J M^-1 J^T invertible); None where it moves at none
    (a joint_limits level inside its safe bands all along the path: J = 0)."""
    lams = [J[rows] @ np.linalg.solve(M, J[rows].T) for M, J in zip(P.M, P.J)]
    regular = [A for A in lams if np.linalg.svd(A, compute_uv=False).min() > 1e-12 * max(1.0, np.abs(A).max())]
    if not regular:
        return None
    L = np.mean([np.linalg.inv(A) for A in regular], axis=0)
    return float(np.linalg.eigvalsh((L + L.T) / 2).min())


def derive_gains(sc, missing) -> dict:
    """Values for the gains named in ``missing`` (module docstring, "Derived defaults"); the
    scenario's other gains are kept.  Returns name -> array in the gains layout's shape."""
    gm, h = sc.model, sc.h
    n, m = gm.n, gm.m
    missing = [k for k in missing]
    g = dict(sc.gains)
    out = {}

    def put(key, val):
        if key in missing:
            arr = np.atleast_2d(np.asarray(val, float))
            out[key] = g[key] = arr if arr.shape != (1, m) else arr.T

    for s in gain_specs.SPECS:   # the gains whose design is their default (shapes and sizes, not rates)
        if s.design == gain_specs.PAPER_VALUE and s.default is not None:
            put(s.name, s.default)
    put("lambda_f", min(PAPER["lambda_f"], 0.1 / h))
    put("lambda_fk", np.full((m, 1), min(PAPER["lambda_fk"], 0.1 / h)))
    put("T_shape", max(PAPER["T_shape"], 10 * h))
    put("k0_d", max(PAPER["k0_d"], 3 * float(np.linalg.norm(sc.estimates["P_d"]))))
    put("k0_k", max(PAPER["k0_k"], 3 * float(np.linalg.norm(sc.estimates["P_k"]))))
    put("alpha", min(PAPER["alpha"], 0.5 / h))
    put("v_max", min(PAPER["v_max"], VELOCITY_SHARE * slowest_joint(sc)))
    put("rho_dk", RHO_DK_NOISY if sc.sensing.quantized or sc.sensing.noisy else PAPER["rho_dk"])
    alpha = _scalar(g, "alpha")
    put("T_v", 1 / (2 * alpha))
    # the path with the task gains now known; the inertia along it
    sc_g = _with_gains(sc, g)
    P = path_samples(sc_g)
    m1 = P.m1
    Mbar = np.mean(P.M, axis=0)
    Mbar = (Mbar + Mbar.T) / 2
    # each level's rows and the smallest eigenvalue of its mean task-space inertia
    dims = gm.level_rows()
    offs = np.cumsum([0] + dims)
    lam = [_mean_task_inertia_min(P, slice(offs[i], offs[i + 1])) for i in range(len(dims))]
    # a level that does not move along the path (None) takes the smallest of the others'
    known = [v for v in lam if v is not None]
    lam = [v if v is not None else (min(known) if known else 1.0) for v in lam]
    km_keys = [f"Km{i + 1}" for i in range(len(dims))]
    D0 = sc.estimates["D"]

    def feedback(i, K):   # the mean over the path of |J_i^T K J_i|_2: level i's feedback in joint space
        return float(np.mean([np.linalg.norm(J[offs[i]:offs[i + 1]].T @ K @ J[offs[i]:offs[i + 1]], 2) for J in P.J]))

    def joint_set(w):
        gg = dict(g)
        if "Kp" in missing:
            gg["Kp"] = w * Mbar
        for i, key in enumerate(km_keys):   # Km1: 0.025 w lbar1; every lower level 0.005 w lbar_i
            if key in missing:
                K = (0.025 if i == 0 else 0.005) * w * lam[i] * np.eye(dims[i])
                if i > 0:   # at most LOWER_SHARE of the primary's feedback in joint space
                    r = feedback(i, K) / max(feedback(0, np.atleast_2d(np.asarray(gg["Km1"], float))), 1e-300)
                    K = K * min(1.0, LOWER_SHARE / r) if r > 0 else K
                gg[key] = K
        return gg
    if any(k in missing for k in ["Kp"] + km_keys):
        w_bw = 5 * alpha
        holds = lambda w: joint_hcrit(P, joint_set(w), D0, n)[0] >= DERIVE_MARGIN * h
        w = w_bw if holds(w_bw) else _hcrit_by_bisection(holds, w_bw)
        for key, val in joint_set(w).items():
            if key in ["Kp"] + km_keys and key in missing:
                put(key, val)
    lmin = min(np.linalg.eigvalsh(M).min() for M in P.M)
    nN = _scalar(g, "N")
    T_D = _robust_filter(sc, g)
    put("L_r", min(PAPER["L_r"], 2 * nN * lmin / robust_drive(1.0, DERIVE_MARGIN * h, T_D)))
    if "nu" in missing:
        put("nu", PAPER["nu"])
    if "nu" in missing and gm.manifest["coupling"]:
        # with the path's q' and with the arm's (the check's): neither bounds the other sample by sample
        Ybs = (ybar_samples(gm, P, g), ybar_samples(gm, P, g, arm_velocity(sc, P, g)))

        def dk_holds(nu):
            gg = dict(g, nu=np.array([[nu]]))
            return all(_stable(theta_dk_map(P, k, gg, D0, n, Yb[k], DERIVE_MARGIN * h, sc.options.law))
                       for Yb in Ybs for k in range(len(P.t)))
        nu = PAPER["nu"]
        while not dk_holds(nu) and nu < 1e6:
            nu *= 2
        put("nu", nu)
    put("Rd", PAPER["Rd"] * np.eye(n))
    put("Rk", PAPER["Rk"] * np.eye(m))
    for key, loop in (("Rd", "theta_d adaptation"), ("Rk", "theta_k adaptation")):
        if key in missing:
            dim = n if key == "Rd" else m
            val = PAPER[key]
            found = check(_with_gains(sc, g), P, loops=(loop,))
            if not found:   # no such loop (theta_k empty)
                continue
            margin = found[0].margin
            for _ in range(20):   # halve while that raises the margin (it may not: item 3)
                if margin >= DERIVE_MARGIN:
                    break
                put(key, val / 2 * np.eye(dim))
                new = next(x for x in check(_with_gains(sc, g), P, loops=(loop,))).margin
                if new <= 1.01 * margin:
                    put(key, val * np.eye(dim))
                    break
                val, margin = val / 2, new
    _design_bgf_bounds(sc, P, g, missing, put)
    return out


def _design_bgf_bounds(sc, P, g, missing, put):
    """k0_d (k0_k) where the theta_d (theta_k) loop's margin is still below DERIVE_MARGIN: the
    loop's real lever is the adaptation gain's bound P0 = max(|P(0)|_2, k0/sqrt(p)) (module
    docstring, item 3), so k0 is scaled down, with P(0) where the file gives none ("P_d" / "P_k"
    in ``missing``), to the largest scale with that margin (bisection on the scale; each trial
    one pass over the path samples at the target period).  The target is the joint loop's own
    margin where that is lower (the adaptation maps contain the joint loop).  k0 >= |P(0)|_F
    stays (the BGF's forgetting is positive from P(0) on)."""
    gm, h, n, D0 = sc.model, sc.h, sc.model.n, sc.estimates["D"]
    target = min(DERIVE_MARGIN, 0.98 * joint_hcrit(P, g, D0, n)[0] / h)
    alpha = _scalar(g, "alpha")
    for k0, p0 in (("k0_d", "P_d"), ("k0_k", "P_k")):
        p = len(gm.theta_d) if p0 == "P_d" else len(gm.theta_k)
        if k0 not in missing or p == 0:
            continue
        base_k0 = _scalar(g, k0)
        base_p0 = np.asarray(sc.estimates[p0], float)
        scale_p0 = p0 in missing

        def trial(c):
            est = dict(sc.estimates)
            if scale_p0:
                est[p0] = c * base_p0
            k = max(c * base_k0, float(np.linalg.norm(est[p0])))
            return est, dict(g, **{k0: np.array([[k]])})

        def holds(c):
            est, gg = trial(c)
            if p0 == "P_d":
                P0 = _iso(est["P_d"], _scalar(gg, "k0_d"), p)
                return theta_d_stable(P, gg, D0, n, P0, target * h, sc.options.law)
            # the isotropic bound P0 I and the predicted P_k both (the check takes the latter;
            # neither bounds the other: |P|_F < k0 lets one direction reach k0)
            sc2 = replace(sc, gains=gg, estimates=est)
            return (_theta_k_finding(sc2, P, gg, alpha, predicted=False).margin >= target
                    and _theta_k_finding(sc2, P, gg, alpha).margin >= target)
        if holds(1.0):
            continue
        c = _hcrit_by_bisection(holds, 1.0)
        if c <= 0:
            continue   # no bound helps (P(0) as given): the check's refusal names it
        est, gg = trial(c)
        put(k0, gg[k0])
        if scale_p0:
            put(p0, est[p0])


def _with_gains(sc, gains):
    return replace(sc, gains=gains)

"""The control laws, written once as CasADi graphs: RAM (paper eqs 33-43, 61-66, 68) and C-H.

Each law is a discrete-time step with period ``h`` (a gain) and zero-order hold:

    (state, inputs, gains) -> (state_next, tau_cmd, diagnostics)

built from the generated model Functions (so it needs no SymPy).  The same graph is
serialized into ``generated/<robot>/`` for the Python runtime and emitted as C.

Variants (``LawOptions``):

* ``scheme``: ``"ram"`` or ``"ch"`` (the comparison scheme, SPEC's reconstruction).
* ``law``: ``"paper"`` keeps the paper's continuous-time laws and integrates every
  internal state by forward Euler at the control rate, exactly as a direct
  implementation would.  ``"default"`` is the law ramgen ships for 1 kHz (see below).
* ``resolution``: ``"bounded"`` (eqs 61-63 made safe for any estimate, see below; the
  default law's), ``"gaussian"`` (eqs 61-63 as published; the paper law's), ``"exact"``
  (eq. 21, independent case: mu = 1 and the exact pseudo-inverse), ``"alternative"``
  (eq. 68).  A variant's tag names the resolution only where it is not its law's own.

The bounded resolution
----------------------
The Gaussian damping ``lambda_G = lambda_max exp(-(sigma/eps)^2)`` only engages at
sigma ~ eps; for sigma in (eps, 3 eps) it is negligible, so the lower level's gain
``|A*| = sigma/(sigma^2 + lambda^2)`` grows like 1/sigma before any damping acts.  Measured
on the paper's arm with perturbed initial estimates, the danger is less the size of qdr
than its *sensitivity*: G = d qdr/dx reaches ~200 (alpha times the lower level's gain),
and the coupling torque Ybar_dr theta_dk = (estimate of) M G xdot then acts as a velocity
feedback of that gain whose sign depends on the estimation error -- s_q grows from 1 to
10 rad/s within ~60 ms and the torque to ~1 kN m, with qdr itself below 2 rad/s.  The
bounded resolution keeps the paper's structure (priority, Gaussian SRI, mu, shaping) and

1. bounds the gain of every singular direction by ``b_max`` with a damping floor:
   ``lambda^2 = lambda_G^2 + lambda_B^2``, ``lambda_B^2 = (c/b_max^2) (1 - u^2)^2`` for
   ``u = sigma b_max / 2 < 1``, else 0, with c = 0.3.  Proof of the bound: for
   sigma >= 1/b_max, sigma/(sigma^2 + lambda^2) <= 1/sigma <= b_max; for sigma < 1/b_max the
   bound needs lambda^2 >= sigma/b_max - sigma^2, i.e. c (1 - w^2/4)^2 >= w - w^2 with
   w = sigma b_max in (0, 1); the maximum of (w - w^2)/(1 - w^2/4)^2 there is 0.2904 < c.
   The floor vanishes with its slope at sigma = 2/b_max (C^1);
2. saturates the lower level's joint-velocity contribution ``v = N1 A* (xdot_2r - J2 qdot_1)``
   smoothly: ``v -> v s(|v|)/|v|`` with s(r) = r for r <= v_max/2 and
   ``v_max/2 (1 + tanh((r - v_max/2)/(v_max/2)))`` above (C^2 at the knee, s < v_max);
3. passes that contribution through a first-order filter, a state v_f with
   ``v_f' = (v - v_f)/T_v``, and uses ``qdr = J1^+ xdot_1r + N1 v_f``.  The filter is what
   removes the sensitivity: qdr no longer depends on x through the lower level, so G keeps
   only the primary task's alpha J1^+; the reference acceleration stays exact (the AD of
   qdr along v_f' = (v - v_f)/T_v).  For a one-row subtask the loop x2 -> v -> v_f is of
   second order with damping ratio 1/(2 sqrt(alpha T_v)).

N1 v_f lies in the null space of J1, so the primary task is met exactly (J1 qdr = xdot_1r)
whatever the bound, the saturation and the filter do.  Far from the singularity
(sigma >= 2/b_max, lambda_G negligible) the damped inverse is the exact pseudo-inverse.

Consistent coupling estimate (default law): the coupling parameters are products,
theta_dk = theta_d (x) theta_k, but the gradient law (37) adapts them as free parameters; early
in a run, under a disturbance the robust term has not yet learnt, s_q is large for reasons no
parameter explains and theta_dk drifts within a fraction of a second to values whose
coupling torque Ybar_dr theta_dk (the estimate of M G xdot, a braking term) pushes instead:
measured, 120 N m of the 117 N m command in a draw whose true coupling is a few N m.  After
each update theta_dk is therefore projected onto the ball
``|theta_dk - P| <= rho_dk |P|``, ``P = theta_dk(theta_d, theta_k)`` of the current
estimates: it may still differ from the product (the paper's reason to adapt it at all) but
not by more than rho_dk relative.  The projection is the identity inside the ball and
continuous; when the product of the estimates is within rho_dk of the true theta_dk the ball
holds the true value and the projection cannot increase |theta_dk~| (the usual projection
argument), otherwise it trades that guarantee for boundedness, like the normalization.

Robust bound's driver (default law): the paper's law ``D' = L_r s_q tanh(s_q/zeta) - N D``
integrates a positive function of s_q, so zero-mean measurement noise in s_q (camera noise
enters through alpha J1^+ x~) raises D as if it were disturbance.  With the paper's L_r = 1
this is harmless because D hardly moves (measured on the paper's run: D = 0.29 N m on joint 1
after 10 s against a disturbance of ~6 N m, so the robust term does nothing); with a gain
that lets D learn the disturbance bound within a second or two (L_r = 200 in the paper
scenario) it drifts: measured, 2 mm of camera noise drives D to 94, 317, 757 N m in 10 s
(8.9, 4.7, 3.2 N m without noise; 10.2, 5.3, 3.8 N m with the filter).  The default law
therefore drives the adaptation with ``s_f``, s_q low-passed over T_D (a state,
``s_f' = (s_q - s_f)/T_D``, integrated exactly for s_q held over the period):

    D' = L_r s_f tanh(s_f/zeta) - N D        (``robust_driver``)

White noise sampled at period h passes with its standard deviation reduced by about
sqrt(h/(2 T_D)) (0.1 for T_D = 50 ms at 1 kHz); a disturbance below 1/(2 pi T_D) (3 Hz)
passes nearly unattenuated.  The robust torque itself, D tanh(s_q/zeta), is the paper's.
Like the normalization this is outside the paper's proof: the cross term of eq. 47 that the
robust bound's law cancels, D~ s_q tanh(s_q/zeta), is cancelled only up to s_q - s_f.

Actuator limits (RAM): the command is clipped to ``tau_limit`` (the plant's limits; a
value larger than any torque means none), the shaping and the torque filter use the clipped
command (the torque actually applied), and while any joint is clipped the adaptation
terms driven by the tracking errors (Y_dr^T s_q, Ybar^T s_q, the robust bound's s_q term,
the task-error term of theta_k) are frozen.  Those terms come from cancelling the
closed-loop cross terms of eq. 47, which assumes the computed torque is applied; while it
is not, s_q and x~ grow for a reason no parameter explains, and integrating them would wind
the estimates up.  The prediction-error terms (W_d, W_k) stay on: y_d is the filtered
applied torque, so W_d theta_d = y_d holds during saturation too.

Why the default law holds at 1 kHz where the paper's diverges
--------------------------------------------------------------
The coupling law (37) is a gradient law with regressor Ybar_dr, whose size grows like
alpha |M| |qd| / sigma near the algorithmic singularity.  Together with the torque term
Ybar_dr theta_dk it forms an integral loop on s_q with gain ``Ybar L_dk Ybar^T``; sampled
at period h with forward Euler this loop is unstable once its natural frequency
approaches ~1/h.  The default law therefore

1. normalizes the coupling gradient, in the manner of normalized adaptive laws:
   ``theta_dk' = L_dk Ybar^T s_q / (1 + nu |Ybar|_F^2) - S theta_dk``; the loop gain is
   then bounded by ``L_dk / nu`` whatever the regressor does, and for |Ybar|_F^2 << 1/nu
   the law is the paper's.  ``nu`` is a continuous-time gain, not tied to h, so the law
   converges as h -> 0 (1 kHz and 10 kHz runs agree).  This is an engineering choice
   outside the paper's proof: it leaves the cross term s_q^T Ybar theta_dk~ of eq. 47
   partly uncancelled.  On the paper's run it is active much of the time (median factor
   1/(1 + nu |Ybar|^2) = 0.17 inside the singular window, 0.92 outside);
2. integrates the linear leakage terms and the first-order filters exactly over one
   period (``exp(-a h)`` factors), which is stable for every h; the torque filter is
   exact since the torque is held constant over the period;
3. propagates the bounded-gain-forgetting gains in information form,
   ``P+^-1 = exp(-lambda h) P^-1 + h W^T R W`` (via the Woodbury identity, so only a
   small matrix is inverted): P+ stays symmetric positive definite for every h, and for
   lambda0 h < 1 the bound |P|_F < k0 is invariant (|P+| <= exp(lambda h) |P| and
   p exp(lambda0 h (1 - p/k0)) is increasing in p with fixed point k0).

The BGF norm is the Frobenius norm (an upper bound of the spectral norm, smooth in P).

Transition shaping (RAM): at every switch of the law -- the start, and each change of
the dependence regime (largest lambda_G crossing Delta) -- the command is blended
``tau_cmd = tau + exp(-(t - t_s)/T) (tau_cmd(t_s^-) - tau(t_s))``; the offset is kept in
the state and decays by exp(-h/T) per period, so tau_cmd is continuous: at a switch
tau_cmd equals the previous command.  Before the first step the command is zero.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ramgen import tasks as registry
from ramgen.model.layout import Block, Layout
from ramgen.model.loader import GeneratedModel
from ramgen.control.priority import MAX_LEVEL_ROWS, Config, damping_floor_sq, resolve, saturation_scale
from ramgen.control.priority import sym_inv as _sym_inv

SCHEMES = ("ram", "ch")
LAWS = ("paper", "default")
RESOLUTIONS = ("bounded", "gaussian", "exact", "alternative")
CANONICAL_RESOLUTION = {"default": "bounded", "paper": "gaussian"}
LAMBDA_B_C = 0.3   # damping-floor constant of the bounded resolution (> 0.2904, see above)


@dataclass(frozen=True)
class LawOptions:
    scheme: str = "ram"
    law: str = "default"
    resolution: str | None = None   # None: the law's own (CANONICAL_RESOLUTION)

    def __post_init__(self):
        # C-H has one discretization (forward Euler of its gradient laws) and its own
        # DLS resolution: law and resolution do not apply to it.
        if self.scheme == "ch":
            object.__setattr__(self, "law", "paper")
            object.__setattr__(self, "resolution", "gaussian")
        elif self.resolution is None:
            object.__setattr__(self, "resolution", CANONICAL_RESOLUTION.get(self.law, "gaussian"))

    @property
    def tag(self) -> str:
        if self.scheme == "ch":
            return "ch"
        own = CANONICAL_RESOLUTION.get(self.law)
        res = "" if self.resolution == own else f"_{self.resolution}"
        return f"ram_{self.law}{res}"


def controller_support(gm: GeneratedModel) -> str | None:
    """Why the controllers cannot be built for this robot's tasks, or None when they can."""
    try:
        _split_tasks(gm)
    except ValueError as exc:
        return str(exc)
    return None


def _split_tasks(gm: GeneratedModel) -> list[int]:
    """Rows per priority level: each task of the robot file one level, in priority order."""
    rows = [int(t["dim"]) for t in gm.tasks]
    if not rows:
        raise ValueError(f"{gm.name}: the controllers need at least one task")
    big = next((i for i, r in enumerate(rows) if r > MAX_LEVEL_ROWS), None)
    if big is not None:
        raise ValueError(f"{gm.name}: task {gm.tasks[big]['name']!r} has {rows[big]} rows "
                         f"(a priority level takes {MAX_LEVEL_ROWS} at most)")
    if sum(rows) > gm.n:
        raise ValueError(f"{gm.name}: the task stack has {sum(rows)} rows, more than the {gm.n} joints")
    return rows


def levels(gm: GeneratedModel) -> int:
    """Number of priority levels k (the robot file's tasks)."""
    return len(_split_tasks(gm))


def known_rows(gm: GeneratedModel) -> list[int]:
    """Task rows whose velocity is known exactly (their kind's KNOWN, ramgen.tasks: Y_k = 0)."""
    return [t["row"] + r for t in gm.tasks if registry.known(t) for r in range(int(t["dim"]))]


def lower_filtered(gm: GeneratedModel, opts: LawOptions) -> bool:
    """Whether the step has the bounded resolution's lower levels: subtasks, whose gains are
    bounded (b_max), velocities saturated (v_max) and contributions filtered (state v_f, T_v).
    (C-H's resolution is always its own DLS, so "bounded" implies RAM.)"""
    return levels(gm) > 1 and opts.resolution == "bounded"


def gains_layout(gm: GeneratedModel, opts: LawOptions) -> Layout:
    n, m = gm.n, gm.m
    rows = _split_tasks(gm)
    B = [Block("h", 1, 1, "control period [s]"),
         Block("alpha", 1, 1, "task error gain alpha [1/s]"),
         Block("Kp", n, n, "joint sliding gain K_p [N m s/rad]"),
         Block("Km1", rows[0], rows[0], "primary task gain K_m1")]
    if opts.scheme == "ram":
        B += [Block(f"Km{i + 1}", r, r, f"level-{i + 1} task gain K_m{i + 1}" if len(rows) > 2 else "subtask gain K_m2")
              for i, r in enumerate(rows) if i]
    B += [Block("lambda_max", 1, 1, "maximum damping (Gaussian SRI) / gamma_max (C-H DLS)"),
          Block("eps", 1, 1, "singular region size epsilon")]
    if len(rows) > 2:
        B.append(Block("sigma_r", 1, 1, "rank threshold of the stacked null-space projectors "
                       "(levels 3 and below; below eps)"))
    if opts.scheme == "ch":
        B += [Block("Gamma_d", len(gm.theta_d), len(gm.theta_d), "constant gain for theta_d (P_d(0))"),
              Block("Gamma_k", len(gm.theta_k), len(gm.theta_k), "constant gain for theta_k (P_k(0))")]
        return Layout(f"{gm.name}_{opts.tag}_gains", B)
    B += [Block("Delta", 1, 1, "dead-zone threshold Delta for mu"),
          Block("Rd", n, n, "prediction-error weight R_d"),
          Block("Rk", m, m, "prediction-error weight R_k"),
          Block("lambda_f", 1, 1, "torque filter bandwidth lambda_f [1/s]"),
          Block("lambda_fk", m, 1, "task filter bandwidths lambda_fk per task row [1/s]"),
          Block("L_dk", 1, 1, "coupling adaptation gain L_dk"),
          Block("S", 1, 1, "coupling leakage (fraktur S) [1/s]"),
          Block("L_r", 1, 1, "robust bound adaptation gain L_r"),
          Block("N", 1, 1, "robust bound leakage (fraktur N) [1/s]"),
          Block("zeta", 1, 1, "tanh smoothing width zeta [rad/s]"),
          Block("lambda_d", 1, 1, "BGF maximum forgetting rate for P_d [1/s]"),
          Block("k0_d", 1, 1, "BGF bound on |P_d|_F"),
          Block("lambda_k", 1, 1, "BGF maximum forgetting rate for P_k [1/s]"),
          Block("k0_k", 1, 1, "BGF bound on |P_k|_F"),
          Block("T_shape", 1, 1, "transition shaping time constant T [s]"),
          Block("nu", 1, 1, "coupling-law normalization nu (default law only)"),
          Block("tau_limit", n, 1, "actuator torque limits [N m] (larger than any torque: none)")]
    if opts.law == "default":
        B.append(Block("rho_dk", 1, 1, "relative radius of theta_dk's consistency ball around "
                       "theta_dk(theta_d, theta_k) (default law)"))
        B.append(Block("T_D", 1, 1, "time constant of the filter of s_q that drives the robust "
                       "bound's adaptation [s] (default law)"))
    if lower_filtered(gm, opts):
        B += [Block("b_max", 1, 1, "bound on every lower level's damped-inverse gain |(J_i N_{i-1})*|"),
              Block("v_max", 1, 1, "bound on each lower level's joint-velocity contribution [rad/s]"),
              Block("T_v", 1, 1, "time constant of the lower levels' contribution filters [s]")]
    if opts.resolution == "bounded" and opts.scheme == "ram":
        B.append(Block("e_max", 1, 1, "clamp of the primary task error in the reference velocity "
                       "(task units)"))
    return Layout(f"{gm.name}_{opts.tag}_gains", B)


def state_layout(gm: GeneratedModel, opts: LawOptions) -> Layout:
    n, m = gm.n, gm.m
    pd, pk = len(gm.theta_d), len(gm.theta_k)
    pdk = len(gm.manifest["coupling"])
    nl = max(levels(gm) - 1, 1)
    B = [Block("theta_d", pd, 1, "estimate of theta_d"),
         Block("theta_k", pk, 1, "estimate of theta_k")]
    if opts.scheme == "ch":
        return Layout(f"{gm.name}_{opts.tag}_state", B)
    B += [Block("theta_dk", pdk, 1, "estimate of the coupling parameters theta_dk"),
          Block("D", n, 1, "estimated disturbance bounds D_i [N m]"),
          Block("P_d", pd, pd, "BGF gain for theta_d"),
          Block("P_k", pk, pk, "BGF gain for theta_k"),
          Block("y_d", n, 1, "filtered torque y_d"),
          Block("W1", n, pd, "filter state of Y_a"),
          Block("W2", n, pd, "filter state of Y_b"),
          Block("x_f", m, 1, "filter state of the measured tasks"),
          Block("W_k", m, pk, "filtered kinematic regressor W_k"),
          Block("tau_prev", n, 1, "previous commanded torque [N m]"),
          Block("shape", n, 1, "transition-shaping offset [N m]"),
          Block("regime", nl, 1, "per lower level: 1 while its largest lambda_G exceeds Delta, else 0"),
          Block("started", 1, 1, "0 before the first step, then 1")]
    if lower_filtered(gm, opts):
        B.append(Block("v_f", n, nl, "filtered joint-velocity contribution of each lower level "
                       "(column i-1: level i) [rad/s]"))
    if opts.law == "default":
        B.append(Block("s_f", n, 1, "filtered joint sliding vector driving the robust bound's "
                       "adaptation [rad/s] (default law)"))
    return Layout(f"{gm.name}_{opts.tag}_state", B)


def input_layout(gm: GeneratedModel) -> Layout:
    n, m = gm.n, gm.m
    return Layout(f"{gm.name}_inputs", [
        Block("t", 1, 1, "time [s]"),
        Block("q", n, 1, "joint angles [rad]"),
        Block("qd", n, 1, "joint velocities [rad/s]"),
        Block("x", m, 1, "measured tasks (vision)"),
        Block("xd", m, 1, "desired tasks"),
        Block("xd_dot", m, 1, "desired task velocities"),
        Block("xd_ddot", m, 1, "desired task accelerations")])


def diag_layout(gm: GeneratedModel) -> Layout:
    n, m = gm.n, gm.m
    nl = max(levels(gm) - 1, 1)   # per lower level i = 2..k (level 1 with a single task)
    return Layout(f"{gm.name}_diagnostics", [
        Block("sigma", nl, 1, "per level: smallest singular value of the matrix the priority resolution "
              "inverts (J_i N_{i-1}; J_i for eq. 68; J1 with a single task)"),
        Block("damping", nl, 1, "per level: largest damping factor (lambda_G, or gamma for C-H)"),
        Block("mu", nl, 1, "per level: subtask activation mu"),
        Block("xtilde", m, 1, "task errors x_d - x"),
        Block("s_q", n, 1, "joint sliding vector qdr - qd"),
        Block("tau", n, 1, "unshaped control torque [N m]"),
        Block("qdr", n, 1, "reference joint velocity"),
        Block("gain", nl, 1, "per level: gain of the level's damped inverse |(J_i N_{i-1})*| "
              "(0 with one task)"),
        Block("lower_norm", nl, 1, "per level: norm of its joint-velocity contribution before "
              "saturation [rad/s]"),
        Block("saturated", 1, 1, "1 while the command is clipped to tau_limit (RAM), else 0")])


class _Resolution:
    """Reference joint velocity qdr(q, theta_k, x, xd, xd_dot) and its diagnostics: the
    recursive k-level resolution of ramgen/control/priority.py."""

    def __init__(self, gm: GeneratedModel, opts: LawOptions, g: dict):
        self.gm, self.opts, self.g = gm, opts, g
        self.rows = _split_tasks(gm)
        self.cfg = Config(opts.scheme, opts.resolution, LAMBDA_B_C)

    @property
    def filtered(self) -> bool:
        return lower_filtered(self.gm, self.opts)

    def __call__(self, q, theta_k, x, xd, xd_dot, v_f=None):
        """qdr and its diagnostics (each an SX column over the lower levels); with the
        bounded resolution qdr = q1 + sum_i N_{i-1} v_f,i (v_f the filter states, n x (k-1))
        and info["v_target"] holds the bounded contributions v_f follows (n x (k-1))."""
        J = self.gm.f("J")(q, theta_k)
        xr = reference_rate(xd - x, xd_dot, self.g, self.rows[0], self.opts)
        qdr, info = resolve(J, xr, self.rows, self.g, self.cfg, v_f if self.filtered else None)
        out = {k: ca.vertcat(*v) for k, v in info.items() if k != "v_target"}
        out["v_target"] = ca.horzcat(*info["v_target"])
        out["J"] = J
        return qdr, out


def reference_rate(xt, xd_dot, g, m1, opts):
    """xdot_r = xdot_d + alpha x~ (eq. 24); with the bounded resolution the primary task's
    error term is clamped smoothly at e_max (saturation_scale on |x~_1|): the reference never
    asks to close more than alpha e_max of task speed, however far the arm has fallen behind
    (at an actuator limit, say).  Below e_max/2 it is the paper's term exactly."""
    if opts.resolution != "bounded" or opts.scheme != "ram":
        return xd_dot + g["alpha"] * xt
    e1 = xt[:m1] * saturation_scale(ca.sumsqr(xt[:m1]), g["e_max"])
    return xd_dot + g["alpha"] * ca.vertcat(e1, xt[m1:])


def damping_floor(sigma, b_max):
    """lambda_B^2 of the bounded resolution: sigma/(sigma^2 + lambda_B^2) <= b_max for every
    sigma >= 0; zero, with its slope, from sigma = 2/b_max on (see the module docstring)."""
    return damping_floor_sq(sigma ** 2, b_max, LAMBDA_B_C)


def sumsqr(x):
    """|x|_F^2.  SX, and short MX: ca.sumsqr.  A long MX vector or matrix (structured steps):
    the squares as an R x C matrix (R a divisor of the size, at most 48) times a ones vector,
    then the R partial sums added: CasADi's own sum is one serial chain of additions, which
    runs at an addition's latency; the product's rows are independent and vectorize."""
    N = x.numel()
    R = max((r for r in range(8, 49) if N % r == 0), default=0) if isinstance(x, ca.MX) and N >= 64 else 0
    if not R:
        return ca.sumsqr(x)
    X = ca.reshape(x * x, R, N // R)
    return ca.mtimes(ca.MX.ones(1, R), ca.mtimes(X, ca.MX.ones(N // R, 1)))


def consistent_coupling(gm, th_dk, th_d, th_k, rho):
    """theta_dk projected onto the ball |theta_dk - P| <= rho |P| around the product
    P = theta_dk(theta_d, theta_k) of the other two estimates (default law).

    On a coupling grid (structured steps) P is the outer product theta_k theta_d,I^T, so
    |P| = |theta_k| |theta_d,I|, and the projection f theta_dk + (1 - f) P is one scaling pass
    and one rank-1 product accumulated onto it: P itself is never formed."""
    grid = coupling_grid(gm) if isinstance(th_dk, ca.MX) else None
    if grid is None:
        P = gm.f("theta_dk")(th_d, th_k)
        dev = th_dk - P
        nd2, r = sumsqr(dev), rho * ca.sqrt(sumsqr(P))
        return P + dev * ca.if_else(nd2 > r ** 2, r / ca.sqrt(ca.fmax(nd2, r ** 2)), 1)
    pk, tdI = th_k.size1(), th_d[grid]
    Th = ca.reshape(th_dk, pk, len(grid))
    dev = ca.mac(th_k, -tdI.T, Th)
    nd2, r = sumsqr(dev), rho * ca.norm_2(th_k) * ca.norm_2(tdI)
    f = ca.if_else(nd2 > r ** 2, r / ca.sqrt(ca.fmax(nd2, r ** 2)), 1)
    return ca.vec(ca.mac(th_k, ((1 - f) * tdI).T, f * Th))


def robust_driver(s_q, s_f, h, T_D):
    """One period of the filter s_f' = (s_q - s_f)/T_D, exact for s_q held over the period
    (default law): the signal the robust bound's adaptation integrates."""
    return s_q - ca.exp(-h / T_D) * (s_q - s_f)


def _any(flags):
    """1 where any entry of a 0/1 SX column is 1, else 0."""
    out = type(flags)(0)
    for i in range(flags.size1()):
        out = ca.logic_or(out, flags[i])
    return ca.if_else(out, 1, 0)


def _bgf(P, W, R, lam0, k0, h, law, structured=False, first=None):
    """One period of the bounded-gain-forgetting gain P' = lambda P - P W^T R W P.

    Default law: the exact information-form period P' = (P - PW S^-1 PW^T)/c, PW = P W^T,
    S = (c/h) R^-1 + W PW, c = exp(-lambda h), symmetrized.  Structured, the same period
    as P' = P/c - B B^T with B = PW L^-T / sqrt(c), S = L L^T (Cholesky, an SX Function of R
    and W PW): B B^T is symmetric bit for bit (each entry's products and their order are those
    of its mirror), so a symmetric P stays symmetric exactly, with no pass that symmetrizes it
    (P(0) is: the C API's init symmetrizes what it is given)."""
    nrm = ca.sqrt(sumsqr(P))
    lam = lam0 * (1 - nrm / k0)
    if law == "paper":
        return P + h * (lam * P - ca.mtimes([P, W.T, R, W, P]))
    c = ca.exp(-lam * h)
    PW = staircase_product(P, W, first) if structured else ca.mtimes(P, W.T)
    if structured:     # 1/c and 1/sqrt(c) as exponentials: multiplications, not divisions
        LiT = _bgf_factor(R.size1())(R, ca.mtimes(W, PW), c / h)
        B = ca.mtimes(PW, ca.exp(lam * h / 2) * LiT)
        return ca.mac(-B, B.T, P * ca.exp(lam * h))
    inner = (c / h) * _sym_inv(R) + ca.mtimes(W, PW)
    Pn = (P - ca.mtimes([PW, _sym_inv(inner), PW.T])) / c
    return (Pn + Pn.T) / 2


def staircase_product(P, W, first=None):
    """P W^T, row j of W taken from column first[j] on (its entries before are structural
    zeros): P times the sparse matrix of those entries of W^T (one gather), which the C code
    generator emits as a dense-sparse product over the structural nonzeros alone.  A serial
    chain's regressor is such a staircase (joint j's torque does not depend on the links
    before j): on the Panda 190 of W_d's 301 entries, so 37 % fewer multiply-adds than the full
    product.  Without ``first``, or where the staircase saves less than a quarter (a planar
    chain saves 11-14 %, less than the gather costs), the full product.  The state's W1 and W2
    keep those zeros (the C API's init zeroes them and the filter updates keep them); a value
    written there by hand is not read by this product."""
    W = ca.densify(W)
    r, k = W.size1(), W.size2()
    if first is None or sum(k - f for f in first) > 0.75 * r * k:
        return ca.mtimes(P, W.T)
    rows = [c for f in first for c in range(f, k)]
    colind = [0]
    for f in first:
        colind.append(colind[-1] + k - f)
    nz = W.nz[[j + r * c for j, f in enumerate(first) for c in range(f, k)]]
    return ca.mtimes(P, ca.MX(ca.Sparsity(k, r, colind, rows), nz))


def regressor_staircase(gm: GeneratedModel, names=("Ya", "Yb")) -> list[int]:
    """Per row, the first column where any of the regressors ``names`` (Functions of q, qd) is
    structurally nonzero: the entries before it are exactly zero for every state."""
    q, qd = ca.SX.sym("q", gm.n), ca.SX.sym("qd", gm.n)
    first = [len(gm.theta_d)] * gm.n
    for nm in names:
        S = ca.sparsify(gm.f(nm)(q, qd)).sparsity()
        for i, j in zip(S.row(), S.get_col()):
            first[i] = min(first[i], j)
    return first


def _chol_lower(A):
    """Cholesky factor L (A = L L^T) of a symmetric positive definite SX matrix, from its
    lower triangle."""
    r = A.size1()
    L = [[ca.SX(0)] * r for _ in range(r)]
    for j in range(r):
        d = A[j, j] - sum((L[j][k] ** 2 for k in range(j)), ca.SX(0))
        L[j][j] = ca.sqrt(d)
        for i in range(j + 1, r):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    return L


def _tri_inv_lower(L):
    """Inverse of a lower-triangular SX matrix given as rows (forward substitution)."""
    r = len(L)
    X = [[ca.SX(0)] * r for _ in range(r)]
    for j in range(r):
        X[j][j] = 1 / L[j][j]
        for i in range(j + 1, r):
            X[i][j] = -sum((L[i][k] * X[k][j] for k in range(j, i)), ca.SX(0)) / L[i][i]
    return X


def _rows(X) -> ca.SX:
    return ca.vertcat(*[ca.horzcat(*row) for row in X])


def _bgf_factor(r: int) -> ca.Function:
    """L^-T of S = a R^-1 + Q = L L^T (R, S symmetric positive definite, r x r), with R^-1
    from R's own Cholesky factor: the structured BGF period's only factorization.  L^-T is
    upper triangular, and sparse so (PW L^-T over its r (r + 1) / 2 entries)."""
    R, Q, a = ca.SX.sym("R", r, r), ca.SX.sym("Q", r, r), ca.SX.sym("a")
    Ri = _rows(_tri_inv_lower(_chol_lower(R)))
    S = a * ca.mtimes(Ri.T, Ri) + Q
    Li = _rows(_tri_inv_lower(_chol_lower(S)))
    return ca.Function(f"bgf_factor_{r}", [R, Q, a], [ca.sparsify(Li.T)], ["R", "Q", "a"], ["LiT"])


def _transposed_times(Y, K, x, structured: bool):
    """Y^T K x; structured as ((K x)^T Y)^T, a row vector times Y (no transposed copy of Y)."""
    return ca.mtimes(ca.mtimes(K, x).T, Y).T if structured else ca.mtimes([Y.T, K, x])


def structured_code(gm: GeneratedModel) -> bool:
    """Whether a robot's controller steps are built structured (see ``build_step``): from five
    joints on, or for any spatial robot, where the unrolled step outgrows the cache and the
    compiler (a 7-link planar chain: 2.2 MB of C, 88 k operations)."""
    return gm.n >= STRUCTURED_FROM_N or "urdf" in gm.manifest


STRUCTURED_FROM_N = 5


def _evaluate(f: ca.Function, *args):
    """f(*args): how the unrolled step calls its Functions (``build_step``'s ``call``)."""
    return f(*args)


def coupling_regressor(gm: GeneratedModel, q, Yk, G, call=_evaluate):
    """Ybar_dr(q, qd, G) from the dM/dtheta_d slices (a generated Function) and W = G Y_k(q, qd)
    (``coupling_columns``)."""
    return coupling_columns(call(_sparse_slices(gm), q), ca.mtimes(G, Yk), _first_pairs(gm), gm.n)


def coupling_columns(dM, W, pairs, n: int):
    """The coupling regressor's columns dM_i W e_j, one per coupling entry, from its first
    (slice, column) pair ``(i, j)`` (merged entries share one column): P_i = dM_i W for every
    slice an entry uses, then the entries' columns picked from the P_i.  dM is the slices side
    by side (n x n p_d), W = G Y_k (n x p_k).  The generator's Ybar_dr Function is built by it
    too (derive/spatial.py)."""
    pk = W.size2()
    slices = sorted({i for i, _ in pairs})
    pos = {i: k for k, i in enumerate(slices)}
    P = ca.horzcat(*[ca.mtimes(dM[:, i * n:(i + 1) * n], W) for i in slices])
    return P[:, [pos[i] * pk + j for i, j in pairs]]


def _first_pairs(gm: GeneratedModel) -> list[tuple[int, int]]:
    return [(int(e["pairs"][0][0]), int(e["pairs"][0][1])) for e in gm.manifest["coupling"]]


def coupling_grid(gm: GeneratedModel) -> list[int] | None:
    """The slices I when the coupling entries are exactly the grid I x {0..p_k-1}, slice-major
    (one pair each, none merged: a spatial arm whose every mass-matrix parameter meets every
    kinematic column); else None."""
    pk = len(gm.theta_k)
    pairs = _first_pairs(gm)
    if any(len(e["pairs"]) != 1 for e in gm.manifest["coupling"]) or len(pairs) % pk:
        return None
    slices = [pairs[k * pk][0] for k in range(len(pairs) // pk)]
    return slices if pairs == [(i, j) for i in slices for j in range(pk)] else None


def coupling_terms(gm: GeneratedModel, q, qd, Yk, G, th_dk, s_q, structured: bool, norm: bool = True,
                   step: bool = False, call=_evaluate):
    """(Ybar theta_dk, Ybar^T s_q, |Ybar|_F^2) of the coupling regressor Ybar_dr(q, qd, G)
    (the norm None unless ``norm``).  With ``step`` the second entry is a function
    (c, base) -> base + c Ybar^T s_q instead (theta_dk's step: on a grid the product is
    accumulated onto base, c applied to the small factor).  ``call(f, *args)`` evaluates the
    Functions of q it uses (``build_step``'s, with the step's shared cos q and sin q).

    Unrolled, or structured without the grid structure: from Ybar itself.  On a grid
    (``coupling_grid``: column (i, j) of Ybar is dM_i W e_j, W = G Y_k) Ybar is never formed:
    with Theta = theta_dk as a p_k x |I| matrix and dM_I = [dM_i]_{i in I} (n x n|I|),
      Ybar theta_dk = dM_I vec(W Theta),
      Ybar^T s_q    = vec(W^T [dM_i s_q]_i)      (dM_i symmetric: [dM_i s_q]_i from s_q^T dM_I),
      |Ybar|_F^2    = sum_i |dM_i W|_F^2 = <dM_I dM_I^T, W W^T>,
    about 2 n p_k |I| multiply-adds for the products instead of the n p_k nnz(dM) of forming
    Ybar and 3 n p_k |I| of using it; the products with dM_I, and dM_I itself, are one SX
    Function of (q, vec(W Theta), s_q) (``_slice_products``).  Where G has structurally zero
    columns (the bounded resolution: qdr depends on the primary task's x only) W = G_r Y_r has
    rank r = the used columns, and W Theta, W^T X and W W^T go through the r-row factor
    (r (n + p_k) |I| multiply-adds each instead of n p_k |I|)."""
    grid = coupling_grid(gm) if structured else None
    if grid is None:
        Ybar = coupling_regressor(gm, q, Yk, G, call) if structured else gm.f("Ybar")(q, qd, G)
        nrm2 = ca.sumsqr(Ybar) if norm else None
        grad = ca.mtimes(Ybar.T, s_q)
        return ca.mtimes(Ybar, th_dk), (lambda c, base: base + c * grad) if step else grad, nrm2
    n, pk, nI = gm.n, len(gm.theta_k), len(grid)
    Th = ca.reshape(th_dk, pk, nI)
    cols = sorted(set(G.sparsity().get_col()))
    if len(cols) < min(n, pk):
        Gr, Yr = ca.densify(G[:, cols]), ca.densify(Yk[cols, :])
        WTh, L, WWt = ca.mtimes(Gr, ca.mtimes(Yr, Th)), Yr.T, ca.mtimes([Gr, ca.mtimes(Yr, Yr.T), Gr.T])
        right = lambda X: ca.mtimes(Gr.T, X)   # noqa: E731  W^T X = Y_r^T (G_r^T X)
    else:
        W = ca.mtimes(ca.densify(G), ca.densify(Yk))
        WTh, L, WWt = ca.mtimes(W, Th), W.T, ca.mtimes(W, W.T)
        right = lambda X: X   # noqa: E731
    out = call(_slice_products(gm, tuple(grid), norm), q, ca.vec(WTh), s_q)
    nrm2 = ca.dot(out[2], WWt) if norm else None
    R = right(ca.reshape(out[1], n, nI))
    if not step:
        return out[0], ca.vec(ca.mtimes(L, R)), nrm2
    return out[0], (lambda c, base: ca.vec(ca.mac(L, c * R, ca.reshape(base, pk, nI)))), nrm2


def _slice_products(gm: GeneratedModel, grid: tuple, norm: bool) -> ca.Function:
    """(dM_I v, s^T dM_I[, dM_I dM_I^T]) as one straight-line SX Function of (q, v, s), dM_I the
    used dM slices side by side (n x n|I|): the slices never leave it, and the sparse
    products (latency-bound scattered sums in C) are straight-line code over the slices'
    nonzeros; of the Gram matrix only the upper triangle is formed."""
    n = gm.n
    q = ca.SX.sym("q", n)
    dM = _sparse_slices(gm)(q)
    A = ca.horzcat(*[dM[:, i * n:(i + 1) * n] for i in grid])
    v, s = ca.SX.sym("v", A.size2()), ca.SX.sym("s", n)
    outs = [ca.densify(ca.mtimes(A, v)), ca.densify(ca.mtimes(s.T, A))]
    names = ["Av", "sA"]
    if norm:
        rows = [A[i, :] for i in range(n)]
        Gm = [[None] * n for _ in range(n)]
        for i in range(n):
            for j in range(i, n):
                Gm[i][j] = Gm[j][i] = ca.densify(ca.mtimes(rows[i], rows[j].T))
        outs.append(_rows(Gm))
        names.append("AAt")
    return ca.Function(f"{gm.name}_dM_products{'_gram' if norm else ''}", [q, v, s], outs, ["q", "v", "s"], names)


def _sparse_slices(gm: GeneratedModel) -> ca.Function:
    """The dM/dtheta_d slices with their structural zeros dropped (most parameters move a few
    entries of M only), so that the products dM_i W loop over the nonzeros alone."""
    f = gm.f("dM")
    q = ca.SX.sym("q", gm.n)
    return ca.Function(f"{gm.name}_dM_sparse", [q], [ca.sparsify(f(q))], ["q"], ["dM"])


def trig_inputs(f: ca.Function, qi: int = 0) -> ca.Function:
    """The SX Function f with cos and sin of input ``qi``'s entries taken from two inputs
    appended to its own, (..., cos q, sin q): f's algorithm replayed instruction by
    instruction, each cos or sin of an entry of q as it is read replaced by that entry of the
    new inputs, everything else the same operation on the same operands.  A structured step
    computes cos q and sin q once for all its model Functions (seven of each per Function,
    and their derivatives', otherwise; each a libm call that spills every live register)."""
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    n = f.sparsity_in(qi).nnz()
    trig = {ca.OP_COS: ca.SX.sym("cos_q", n), ca.OP_SIN: ca.SX.sym("sin_q", n)}
    onz = [[None] * f.sparsity_out(j).nnz() for j in range(f.n_out())]
    w, entry = {}, {}     # work slot -> its SX value; -> the entry of q it holds unchanged
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            onz[o[0]][o[1]] = w[i[0]]
            continue
        if op == ca.OP_INPUT:
            w[o[0]], entry[o[0]] = ins[i[0]].nz[i[1]], (i[1] if i[0] == qi else None)
            continue
        if op == ca.OP_CONST:
            v = ca.SX(f.instruction_constant(k))
        elif op in trig and entry.get(i[0]) is not None:
            v = trig[op][entry[i[0]]]
        elif len(i) == 1:
            v = ca.SX.unary(op, w[i[0]])
        else:
            v = ca.SX.binary(op, w[i[0]], w[i[1]])
        w[o[0]], entry[o[0]] = v, None
    outs = [ca.SX(f.sparsity_out(j), ca.vertcat(*onz[j])) if onz[j] else ca.SX(f.sparsity_out(j))
            for j in range(f.n_out())]
    return ca.Function(f"{f.name()}_trig", ins + [trig[ca.OP_COS], trig[ca.OP_SIN]], outs,
                       [f.name_in(i) for i in range(f.n_in())] + ["cos_q", "sin_q"],
                       [f.name_out(j) for j in range(f.n_out())])


def build_step(gm: GeneratedModel, opts: LawOptions, structured: bool | None = None) -> ca.Function:
    """The controller step as one CasADi Function (see the module docstring).

    Unrolled (``structured=False``, the default below five joints): one SX graph with the
    model Functions inlined, straight-line code after CSE -- the fastest form for small arms.
    Structured (``structured=True``, the default from five joints and for spatial robots): an
    MX graph whose nodes are calls of the generated model Functions (each one straight-line
    SX code, emitted once; cos q and sin q computed once for all of them), the priority
    resolution with G, J, theta_k's rate and the exact derivative qddr0 as one SX Function,
    and the law's linear algebra (the BGF gain propagation, the coupling products
    dM_i G Y_k, the torque sums) as matrix operations, which the C code generator emits as
    loops: code size grows with the kinds of operations, not with p_d^2.  Both forms compute
    the same step (equal to round-off; tests/test_structured.py)."""
    if opts.scheme not in SCHEMES or opts.law not in LAWS or opts.resolution not in RESOLUTIONS:
        raise ValueError(f"unknown law variant {opts}")
    if structured is None:
        structured = structured_code(gm)
    X = ca.MX if structured else ca.SX
    n, m = gm.n, gm.m
    rows = _split_tasks(gm)
    m1, nl = rows[0], max(len(rows) - 1, 1)
    off = [sum(rows[:i]) for i in range(len(rows) + 1)]
    SL, GL, IL, DL = state_layout(gm, opts), gains_layout(gm, opts), input_layout(gm), diag_layout(gm)
    zs, zg, zi = X.sym("state", SL.size), X.sym("gains", GL.size), X.sym("inputs", IL.size)
    s, g, u = SL.unpack(zs), GL.unpack(zg), IL.unpack(zi)
    # the resolution and its derivative are SX Functions of their own (over SX gains)
    zg_sx = ca.SX.sym("gains", GL.size) if structured else zg
    g_sx = GL.unpack(zg_sx) if structured else g
    h, alpha = g["h"], g["alpha"]
    q, qd, x, xd, xdd, xddd = u["q"], u["qd"], u["x"], u["xd"], u["xd_dot"], u["xd_ddot"]
    th_d, th_k = s["theta_d"], s["theta_k"]
    xt = xd - x

    res = _Resolution(gm, opts, g_sx)
    # qdr as a function of everything it depends on, for its exact derivative
    sq_, sth_, sx_, sxd_, sxdd_, svf_ = (ca.SX.sym(k, v) for k, v in
                                         (("q", n), ("th", th_k.size1()), ("x", m), ("xd", m), ("xdd", m),
                                          ("vf", n * nl)))
    qdr_expr, info_expr = res(sq_, sth_, sx_, sxd_, sxdd_, ca.reshape(svf_, n, nl))
    G_expr = ca.jacobian(qdr_expr, sx_)
    args = [sq_, sth_, sx_, sxd_, sxdd_, svf_]
    info_keys = ("sigma", "damping", "mu", "gain", "lower_norm", "v_target")
    v_f = s["v_f"] if res.filtered else X.zeros(n, nl)
    # structured: cos q and sin q once, for every model Function of q (``trig_inputs``, one
    # replay per Function however often the step calls it)
    if structured:
        trig, replayed = (ca.cos(q), ca.sin(q)), {}

        def call(f, *a):
            if f.name() not in replayed:
                replayed[f.name()] = trig_inputs(f)
            return replayed[f.name()](*a, *trig)
    else:
        call = _evaluate
    Yk = call(gm.f("Yk"), q, qd)
    Km1 = g["Km1"]
    if opts.scheme != "ch":
        x_fn = ca.if_else(s["started"] > 0, s["x_f"], x)
        y_k = g["lambda_fk"] * (x - x_fn)
        e_k = ca.mtimes(s["W_k"], th_k) - y_k
        for r in known_rows(gm):    # a joint task's velocity is known: no prediction error
            e_k[r] = 0
        # anti-windup: theta_k's rate enters qddr0 and so the torque itself, so its freeze
        # follows the previous period's command (clipped commands sit exactly at the limit)
        free_prev = 1 - _any(ca.fabs(s["tau_prev"]) >= g["tau_limit"])
        # theta_k's rate P_k (-2 alpha free_prev track - W_k^T R_k e_k) is affine in the lower
        # levels' mu: track = t_1 + sum_i mu_i t_i, t_i = Y_k,i^T K_m,i x~_i
        t = [_transposed_times(Yk[off[i]:off[i + 1], :], g[f"Km{i + 1}"], xt[off[i]:off[i + 1]], structured)
             for i in range(len(rows))]
        rate_terms = [-2 * alpha * free_prev * t[0] - _transposed_times(s["W_k"], g["Rk"], e_k, structured)] \
            + [-2 * alpha * free_prev * ti for ti in t[1:]]
    else:
        rate_terms = [-2 * alpha * ca.mtimes([g["Gamma_k"], Yk[:m1, :].T, Km1, xt[:m1]])]

    # exact total derivative of qdr, the xdot-term left out (it goes through G and theta_dk)
    if structured:
        # one SX Function: qdr, G, the diagnostics, J, theta_k's rate and qddr0, the
        # resolution evaluated once for itself and its derivative; theta_k's rate from the
        # products P_k [terms] (C-H: the rate itself) and mu
        sqd, sxddd = ca.SX.sym("qd", n), ca.SX.sym("xddd", m)
        sR = ca.SX.sym("rate_terms", th_k.size1(), len(rate_terms))
        th_rate = sR[:, 0]
        for i in range(1, len(rate_terms)):
            th_rate = th_rate + info_expr["mu"][i - 1] * sR[:, i]
        vf_rate = (info_expr["v_target"] - ca.reshape(svf_, n, nl)) / g_sx["T_v"] if res.filtered \
            else ca.SX.zeros(n, nl)
        qddr0_expr = ca.jtimes(qdr_expr, ca.vertcat(sq_, sth_, sxd_, sxdd_, svf_),
                               ca.vertcat(sqd, th_rate, sxdd_, sxddd, ca.vec(vf_rate)))
        fres = ca.Function(f"{gm.name}_{opts.tag}_resolution", args + [zg_sx, sqd, sxddd, sR],
                           [qdr_expr, G_expr] + [info_expr[k] for k in info_keys]
                           + [info_expr["J"], th_rate, qddr0_expr])
        R = ca.mtimes(s["P_k"], ca.horzcat(*rate_terms)) if opts.scheme != "ch" else rate_terms[0]
        qdr, G, *info, J, th_k_rate, qddr0 = call(fres, q, th_k, x, xd, xdd, ca.vec(v_f), zg, qd, xddd, R)
        info = dict(zip(info_keys, info))
    else:
        fres = ca.Function(f"{gm.name}_{opts.tag}_resolution", args + [zg_sx],
                           [qdr_expr, G_expr] + [info_expr[k] for k in info_keys])
        qdr, G, *info = fres(q, th_k, x, xd, xdd, ca.vec(v_f), zg)
        info = dict(zip(info_keys, info))
        J = gm.f("J")(q, th_k)
        if opts.scheme != "ch":   # the same rate as the structured form's, in the unrolled step's
            track = t[0]          # own order of operations (its serialized steps stay as they were)
            for i in range(1, len(rows)):   # level i+1, weighted by its mu
                track = track + info["mu"][i - 1] * t[i]
            th_k_rate = ca.mtimes(s["P_k"], -2 * alpha * free_prev * track
                                  - ca.mtimes([s["W_k"].T, g["Rk"], e_k]))
        else:
            th_k_rate = rate_terms[0]
    # the lower levels' filters (bounded resolution): v_f' = (v_target - v_f) / T_v
    v_f_rate = (info["v_target"] - v_f) / g["T_v"] if res.filtered else X.zeros(n, nl)
    if not structured:
        dirs = [ca.SX.sym("dq", n), ca.SX.sym("dth", th_k.size1()), ca.SX.sym("dxd", m), ca.SX.sym("dxdd", m),
                ca.SX.sym("dvf", n * nl)]
        qddr0 = ca.jtimes(qdr_expr, ca.vertcat(sq_, sth_, sxd_, sxdd_, svf_), ca.vertcat(*dirs))
        fdd = ca.Function(f"{gm.name}_{opts.tag}_qddr0", args + [zg_sx] + dirs, [qddr0])
        qddr0 = fdd(q, th_k, x, xd, xdd, ca.vec(v_f), zg, qd, th_k_rate, xdd, xddd, ca.vec(v_f_rate))
    sigma, damp, mu = info["sigma"], info["damping"], info["mu"]
    saturated = X(0)

    J1 = J[:m1, :]
    s_q = qdr - qd
    sx = reference_rate(xt, xdd, g, m1, opts) - ca.mtimes(J, qd)     # eq. 24: xdot_r - J^ qd

    fold = structured and opts.law == "default"   # the structured default law's fused forms
    if opts.scheme != "ch":
        Ya, Yb = call(gm.f("Ya"), q, qd), call(gm.f("Yb"), q, qd)
        lam_f = g["lambda_f"]
        if fold:   # W1n = Ya + st (W1 - Ya), st = 0 before the first step: the switch on scalars
            st = s["started"] > 0     # 0 or 1 as a number (an if_else would be pushed into the matrices)
            dY = Ya - s["W1"]
            W_d = s["W2"] + (lam_f * st) * dY
        else:
            W1n = ca.if_else(s["started"] > 0, s["W1"], Ya)
            W_d = lam_f * (Ya - W1n) + s["W2"]
        e_d = ca.mtimes(W_d, th_d) - s["y_d"]

    known = known_rows(gm)
    if known and opts.scheme == "ram":
        # the known task velocities (joint tasks, J a unit row) enter qddr exactly; the
        # coupling term Ybar theta_dk estimates M G Y_k theta_k, the rest (C-H: G J qd below)
        qddr0 = qddr0 + ca.mtimes(G[:, known], ca.mtimes(J[known, :], qd))
    Ydr = call(gm.f("Ydr"), q, qd, qdr, qddr0)
    Km_sx = ca.mtimes([J1.T, Km1, sx[:m1]])
    for i in range(1, len(rows) if opts.scheme == "ram" else 1):  # C-H: the primary task's term only
        a, b = off[i], off[i + 1]
        Km_sx = Km_sx + mu[i - 1] * ca.mtimes([J[a:b, :].T, g[f"Km{i + 1}"], sx[a:b]])

    if opts.scheme == "ch":
        # C-H: qddr with the estimated task velocity J^ qd in place of xdot
        qddr = qddr0 + ca.mtimes(G, ca.mtimes(J, qd))
        Ydr_ch = call(gm.f("Ydr"), q, qd, qdr, qddr)
        tau = ca.mtimes(Ydr_ch, th_d) + Km_sx + ca.mtimes(g["Kp"], s_q)
        th_d_new = th_d + h * ca.mtimes([g["Gamma_d"], Ydr_ch.T, s_q])
        th_k_new = th_k + h * th_k_rate
        state_new = SL.pack_sx({"theta_d": th_d_new, "theta_k": th_k_new})
        tau_cmd = tau
    else:
        th_dk, D = s["theta_dk"], s["D"]
        Ybar_th, Ybar_s, Ybar_nrm2 = coupling_terms(gm, q, qd, Yk, G, th_dk, s_q, structured,
                                                    norm=opts.law == "default", step=fold, call=call)
        Lam = D * ca.tanh(s_q / g["zeta"])
        tau = (ca.mtimes(Ydr, th_d) + Ybar_th + Km_sx + ca.mtimes(g["Kp"], s_q) + Lam)
        # transition shaping
        # (fires when any lower level changes regime; per level 1 while its damping exceeds Delta)
        regime = ((damp > g["Delta"]) if nl > 1 else ca.if_else(damp > g["Delta"], 1, 0)) \
            if len(rows) > 1 else X(0)
        switch = ca.logic_or(s["started"] < 0.5, _any(ca.fabs(regime - s["regime"]) > 0.5))
        decay = ca.exp(-h / g["T_shape"])
        shape = ca.if_else(switch, s["tau_prev"] - tau, s["shape"] * decay)
        tau_pre = tau + shape
        lim = g["tau_limit"]
        tau_cmd = ca.fmin(ca.fmax(tau_pre, -lim), lim)       # actuator limits
        saturated = _any(ca.fabs(tau_pre) > lim)
        free = 1 - saturated                                    # anti-windup (module docstring)

        if fold:   # Y^T v as (v^T Y)^T: no transposed copy of Y
            th_d_rate = ca.mtimes(s["P_d"], (free * ca.mtimes(s_q.T, Ydr) - ca.mtimes(ca.mtimes(g["Rd"], e_d).T, W_d)).T)
        else:
            th_d_rate = ca.mtimes(s["P_d"], free * ca.mtimes(Ydr.T, s_q) - ca.mtimes([W_d.T, g["Rd"], e_d]))
        grad_dk = None if fold else free * g["L_dk"] * Ybar_s
        if opts.law == "default":
            s_f_new = robust_driver(s_q, s["s_f"], h, g["T_D"])
            grad_D = free * g["L_r"] * s_f_new * ca.tanh(s_f_new / g["zeta"])
        else:
            grad_D = free * g["L_r"] * s_q * ca.tanh(s_q / g["zeta"])
        lam_fk = g["lambda_fk"]
        if opts.law == "paper":
            th_dk_new = th_dk + h * (grad_dk - g["S"] * th_dk)
            D_new = D + h * (grad_D - g["N"] * D)
            y_d_new = s["y_d"] + h * lam_f * (tau_cmd - s["y_d"])
            W1_new = W1n + h * lam_f * (Ya - W1n)
            W2_new = s["W2"] + h * lam_f * (Yb - s["W2"])
            x_f_new = x_fn + h * lam_fk * (x - x_fn)
            W_k_new = s["W_k"] + h * ca.repmat(lam_fk, 1, Yk.size2()) * (Yk - s["W_k"])
            v_f_new = v_f + h * v_f_rate
        else:
            if fold:          # exp(-S h) theta_dk + (free L_dk h / (1 + nu |Ybar|^2)) Ybar^T s_q
                th_dk_new = Ybar_s(free * g["L_dk"] * h / (1 + g["nu"] * Ybar_nrm2), ca.exp(-g["S"] * h) * th_dk)
            else:
                th_dk_new = ca.exp(-g["S"] * h) * th_dk + h * grad_dk / (1 + g["nu"] * Ybar_nrm2)
            D_new = ca.exp(-g["N"] * h) * D + h * grad_D
            a_f = ca.exp(-lam_f * h)
            a_k = ca.exp(-lam_fk * h)
            y_d_new = a_f * s["y_d"] + (1 - a_f) * tau_cmd
            W1_new = Ya - (a_f * st) * dY if fold else a_f * W1n + (1 - a_f) * Ya
            W2_new = a_f * s["W2"] + (1 - a_f) * Yb
            x_f_new = a_k * x_fn + (1 - a_k) * x
            A_k = ca.repmat(a_k, 1, Yk.size2())
            W_k_new = A_k * s["W_k"] + (1 - A_k) * Yk
            v_f_new = info["v_target"] - ca.exp(-h / g["T_v"]) * (info["v_target"] - v_f) if res.filtered else v_f
        P_d_new = _bgf(s["P_d"], W_d, g["Rd"], g["lambda_d"], g["k0_d"], h, opts.law, structured,
                       regressor_staircase(gm) if fold else None)
        P_k_new = _bgf(s["P_k"], s["W_k"], g["Rk"], g["lambda_k"], g["k0_k"], h, opts.law, structured)
        th_d_new, th_k_new = th_d + h * th_d_rate, th_k + h * th_k_rate
        if opts.law == "default":
            th_dk_new = consistent_coupling(gm, th_dk_new, th_d_new, th_k_new, g["rho_dk"])
        state_new = SL.pack_sx({
            "theta_d": th_d_new, "theta_k": th_k_new,
            "theta_dk": th_dk_new, "D": D_new, "P_d": P_d_new, "P_k": P_k_new,
            "y_d": y_d_new, "W1": W1_new, "W2": W2_new, "x_f": x_f_new, "W_k": W_k_new,
            "tau_prev": tau_cmd, "shape": shape, "regime": regime, "started": X(1), "v_f": v_f_new,
            **({"s_f": s_f_new} if opts.law == "default" else {})})

    diag = DL.pack_sx({"sigma": sigma, "damping": damp, "mu": mu, "xtilde": xt, "s_q": s_q,
                       "tau": tau, "qdr": qdr, "gain": info["gain"], "lower_norm": info["lower_norm"],
                       "saturated": saturated})
    return ca.Function(f"{gm.name}_{opts.tag}_step", [zs, zi, zg], [state_new, tau_cmd, diag],
                       ["state", "inputs", "gains"], ["state_next", "tau", "diag"])

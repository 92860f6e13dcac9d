"""How a law's estimates, filters and gains advance over one period: the paper's law
(``Paper``: forward Euler of its continuous-time laws at the control rate, as a direct
implementation would) and ramgen's law for 1 kHz (``Default``, derived below).  Each
operation whose form depends on the step's code comes from the code object
(``ramgen/control/code.py``).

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
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


class Euler:
    """One forward-Euler period of the first-order filter x' = lam (u - x)."""

    def __init__(self, lam, h):
        self.lam, self.h = lam, h

    def __call__(self, x, u):
        return x + self.h * self.lam * (u - x)

    def widened(self, cols: int) -> "Euler":
        """The same filter on every column of a matrix with ``cols`` columns (lam per row)."""
        return Euler(ca.repmat(self.lam, 1, cols), self.h)


class Exact:
    """One period of the first-order filter x' = lam (u - x), exact for u held over it:
    a x + (1 - a) u, a = exp(-lam h) (computed once for every use)."""

    def __init__(self, a):
        self.a = a

    def __call__(self, x, u):
        return self.a * x + (1 - self.a) * u

    def widened(self, cols: int) -> "Exact":
        return Exact(ca.repmat(self.a, 1, cols))


def filtered_regressor(Ya, W1, W2, lam_f):
    """W_d = lambda_f (Y_a - W1) + W2, the regressor of the filtered torque y_d: W1 and W2 the
    filter states of Y_a and Y_b (W1 = Y_a before the first step)."""
    return lam_f * (Ya - W1) + W2


def held(u, x, h, T):
    """One period of the filter x' = (u - x)/T, exact for u held over the period (the form
    of a filter whose input is the fresher: u - exp(-h/T) (u - x))."""
    return u - ca.exp(-h / T) * (u - x)


def robust_driver(s_q, s_f, h, T_D):
    """One period of the filter s_f' = (s_q - s_f)/T_D, exact for s_q held over the period
    (default law): the signal the robust bound's adaptation integrates."""
    return held(s_q, s_f, h, T_D)


def forgetting(code, P, lam0, k0):
    """The bounded-gain-forgetting rate lambda = lambda_0 (1 - |P|_F / k0) (the Frobenius
    norm: an upper bound of the spectral norm, smooth in P)."""
    nrm = ca.sqrt(code.sumsqr(P))
    return lam0 * (1 - nrm / k0)


def _ball(nd2, r):
    """The factor that brings a deviation of squared norm nd2 into the ball of radius r."""
    return ca.if_else(nd2 > r ** 2, r / ca.sqrt(ca.fmax(nd2, r ** 2)), 1)


def consistent_coupling(code, gm, th_dk, th_d, th_k, rho):
    """theta_dk projected onto the ball |theta_dk - P| <= rho |P| around the product
    P = theta_dk(theta_d, theta_k) of the other two estimates (default law).

    On a coupling grid (``code.coupling_grid()``, structured steps) P is the outer product
    theta_k theta_d,I^T, so |P| = |theta_k| |theta_d,I|, and the projection
    f theta_dk + (1 - f) P is one scaling pass and one rank-1 product accumulated onto it:
    P itself is never formed."""
    grid = code.coupling_grid()
    if grid is None:
        P = gm.f("theta_dk")(th_d, th_k)
        dev = th_dk - P
        nd2, r = code.sumsqr(dev), rho * ca.sqrt(code.sumsqr(P))
        return P + dev * _ball(nd2, r)
    pk, tdI = th_k.size1(), th_d[grid]
    Th = ca.reshape(th_dk, pk, len(grid))
    dev = ca.mac(th_k, -tdI.T, Th)
    nd2, r = code.sumsqr(dev), rho * ca.norm_2(th_k) * ca.norm_2(tdI)
    f = _ball(nd2, r)
    return ca.vec(ca.mac(th_k, ((1 - f) * tdI).T, f * Th))


@dataclass
class Period:
    """What a RAM law's adaptation reads of one period."""
    s_q: object             # joint sliding vector qdr - qd
    free: object            # 0 while the command is clipped (anti-windup), else 1
    tau_cmd: object         # the command applied (clipped)
    Ydr: object             # Y_dr(q, qd, qdr, qddr)
    coupling: object        # the coupling regressor's products (code.Coupling)
    regressor: object       # the filtered regressor W_d and its filter (code.regressor_filter)
    e_d: object             # the prediction error W_d theta_d - y_d
    Yb: object              # the regressors of the filters (Y_a's: the regressor filter's)
    Yk: object
    x: object               # the measured tasks
    x_f: object             # their filter state as read (x before the first step)
    v_f: object             # the lower levels' filter states (n x (k-1))
    v_target: object        # what they follow
    v_f_rate: object        # their rate
    filtered: bool          # whether there are such filters (the bounded resolution)
    theta_k_rate: object


class Paper:
    """The paper's laws, every internal state integrated by forward Euler at period h."""

    name = "paper"
    normalized = False      # the coupling law's normalization 1/(1 + nu |Ybar|^2)

    def __init__(self, code, h):
        self.code, self.h = code, h

    def lowpass(self, lam):
        """A first-order filter of bandwidth lam (``Euler``)."""
        return Euler(lam, self.h)

    def leak(self, x, grad, k):
        """x' = grad - k x."""
        return x + self.h * (grad - k * x)

    def contribution(self, v_f, v_target, v_f_rate, T_v, filtered: bool):
        """The lower levels' filter states v_f after the period."""
        return v_f + self.h * v_f_rate

    def robust_signal(self, s_q, s, g):
        """The signal the robust bound's adaptation integrates, and the states it adds."""
        return s_q, {}

    def coupling(self, th_dk, cpl, free, g):
        """theta_dk' = free L_dk Ybar^T s_q - S theta_dk (eq. 37)."""
        return self.leak(th_dk, free * g["L_dk"] * cpl.grad, g["S"])

    def bound(self, D, grad_D, N):
        """D' = grad_D - N D."""
        return self.leak(D, grad_D, N)

    def bgf(self, P, W, R, lam0, k0, first=None):
        """One period of the bounded-gain-forgetting gain P' = lambda P - P W^T R W P."""
        lam = forgetting(self.code, P, lam0, k0)
        return P + self.h * (lam * P - ca.mtimes([P, W.T, R, W, P]))

    def project(self, gm, th_dk, th_d, th_k, g):
        """theta_dk after the period's update (the paper law: as updated)."""
        return th_dk

    def advance(self, gm, s, g, p: Period) -> dict:
        """The adapted states after the period: the estimates, the robust bound, the BGF gains
        and the filters (state layout names)."""
        code, h = self.code, self.h
        th_d_rate = code.gradient(s["P_d"], p.Ydr, p.s_q, p.regressor.W_d, g["Rd"], p.e_d, p.free)
        signal, driver_state = self.robust_signal(p.s_q, s, g)
        grad_D = p.free * g["L_r"] * signal * ca.tanh(signal / g["zeta"])
        f_d, f_k = self.lowpass(g["lambda_f"]), self.lowpass(g["lambda_fk"])
        th_d_new, th_k_new = s["theta_d"] + h * th_d_rate, s["theta_k"] + h * p.theta_k_rate
        th_dk_new = self.coupling(s["theta_dk"], p.coupling, p.free, g)
        return {
            "theta_d": th_d_new, "theta_k": th_k_new,
            "theta_dk": self.project(gm, th_dk_new, th_d_new, th_k_new, g),
            "D": self.bound(s["D"], grad_D, g["N"]),
            "P_d": self.bgf(s["P_d"], p.regressor.W_d, g["Rd"], g["lambda_d"], g["k0_d"], code.staircase()),
            "P_k": self.bgf(s["P_k"], s["W_k"], g["Rk"], g["lambda_k"], g["k0_k"]),
            "y_d": f_d(s["y_d"], p.tau_cmd), "W1": p.regressor.next(f_d), "W2": f_d(s["W2"], p.Yb),
            "x_f": f_k(p.x_f, p.x), "W_k": f_k.widened(p.Yk.size2())(s["W_k"], p.Yk),
            "v_f": self.contribution(p.v_f, p.v_target, p.v_f_rate, g["T_v"] if p.filtered else None, p.filtered),
            **driver_state}


class Default(Paper):
    """ramgen's law for 1 kHz (module docstring): the leakages and filters integrated exactly,
    the coupling law normalized, the BGF gains in information form, theta_dk kept near the
    product of the other estimates, the robust bound driven by the filtered s_q."""

    name = "default"
    normalized = True

    def lowpass(self, lam):
        return Exact(ca.exp(-lam * self.h))

    def contribution(self, v_f, v_target, v_f_rate, T_v, filtered: bool):
        return held(v_target, v_f, self.h, T_v) if filtered else v_f

    def robust_signal(self, s_q, s, g):
        s_f = robust_driver(s_q, s["s_f"], self.h, g["T_D"])
        return s_f, {"s_f": s_f}

    def coupling(self, th_dk, cpl, free, g):
        """exp(-S h) theta_dk + (free L_dk h / (1 + nu |Ybar|^2)) Ybar^T s_q."""
        return self.code.coupling_update(cpl, ca.exp(-g["S"] * self.h) * th_dk, free * g["L_dk"], self.h,
                                         1 + g["nu"] * cpl.nrm2)

    def bound(self, D, grad_D, N):
        return ca.exp(-N * self.h) * D + self.h * grad_D

    def bgf(self, P, W, R, lam0, k0, first=None):
        """The exact information-form period of the BGF gain, P+^-1 = exp(-lambda h) P^-1 +
        h W^T R W (``code.bgf_period``); ``first``: W's staircase (structured steps)."""
        lam = forgetting(self.code, P, lam0, k0)
        c = ca.exp(-lam * self.h)
        return self.code.bgf_period(P, W, R, c, lam, self.h, first)

    def project(self, gm, th_dk, th_d, th_k, g):
        return consistent_coupling(self.code, gm, th_dk, th_d, th_k, g["rho_dk"])


ADAPTATIONS = {"paper": Paper, "default": Default}

"""The priority resolution as a controller step uses it: the reference joint velocity qdr of
``ramgen/control/priority.py`` over the law's gains, the reference rates it resolves, and
the step's resolution piece (``Reference``: qdr over symbols of everything it depends on,
its Jacobian G in x, its diagnostics and its exact derivative).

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
"""
from __future__ import annotations

import casadi as ca

from ramgen.model.loader import GeneratedModel
from ramgen.control.laws import LawOptions, _split_tasks, levels, lower_filtered
from ramgen.control.priority import LAMBDA_P_C, Config, damping_floor_sq, resolve, saturation_scale

LAMBDA_B_C = 0.3   # damping-floor constant of the bounded resolution (> 0.2904, see above)
INFO = ("sigma", "damping", "mu", "gain", "lower_norm", "v_target")   # the resolution's diagnostics


class Resolution:
    """Reference joint velocity qdr(q, theta_k, x, xd, xd_dot) and its diagnostics: the
    recursive k-level resolution of ramgen/control/priority.py."""

    def __init__(self, gm: GeneratedModel, opts: LawOptions, g: dict):
        self.gm, self.opts, self.g = gm, opts, g
        self.rows = _split_tasks(gm)
        self.cfg = Config(opts.scheme, opts.resolution, LAMBDA_B_C, LAMBDA_P_C)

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


def fed_back_error(xt, g, m1, opts):
    """The task error the law feeds back: x~, with the bounded resolution of RAM its primary
    rows clamped smoothly at e_max (saturation_scale on |x~_1|; below e_max/2 exactly x~).
    Read by the reference velocity and by the kinematic law's task-error term."""
    if opts.resolution != "bounded" or opts.scheme != "ram":
        return xt
    return ca.vertcat(xt[:m1] * saturation_scale(ca.sumsqr(xt[:m1]), g["e_max"]), xt[m1:])


def reference_rate(xt, xd_dot, g, m1, opts):
    """xdot_r = xdot_d + alpha x~ (eq. 24), x~ as ``fed_back_error`` gives it: with the bounded
    resolution the reference never asks to close more than alpha e_max of task speed, however
    far the arm has fallen behind (at an actuator limit, say)."""
    return xd_dot + g["alpha"] * fed_back_error(xt, g, m1, opts)


def damping_floor(sigma, b_max):
    """lambda_B^2 of the bounded resolution: sigma/(sigma^2 + lambda_B^2) <= b_max for every
    sigma >= 0; zero, with its slope, from sigma = 2/b_max on (see the module docstring)."""
    return damping_floor_sq(sigma ** 2, b_max, LAMBDA_B_C)


class Reference:
    """The step's resolution piece: qdr(q, theta_k, x, xd, xd_dot, v_f) and its diagnostics
    over SX symbols of everything qdr depends on (``args``; v_f as a column, n (k-1)) and the
    SX gains ``zg`` (``g`` unpacked), with G = d qdr / dx, and the exact total derivative
    along given directions (``derivative``).  How the step evaluates it is its code's choice
    (``ramgen/control/code.py``)."""

    def __init__(self, gm: GeneratedModel, opts: LawOptions, zg, g: dict):
        n, m = gm.n, gm.m
        self.zg, self.g = zg, g
        self.nl = max(levels(gm) - 1, 1)
        self.resolution = Resolution(gm, opts, g)
        self.name = f"{gm.name}_{opts.tag}"
        self.q, self.theta_k, self.x, self.xd, self.xd_dot, self.v_f = (
            ca.SX.sym(k, v) for k, v in (("q", n), ("th", len(gm.theta_k)), ("x", m), ("xd", m), ("xdd", m),
                                         ("vf", n * self.nl)))
        self.qdr, self.info = self.resolution(self.q, self.theta_k, self.x, self.xd, self.xd_dot,
                                              self.v_filters())
        self.G = ca.jacobian(self.qdr, self.x)
        self.args = [self.q, self.theta_k, self.x, self.xd, self.xd_dot, self.v_f]

    @property
    def filtered(self) -> bool:
        return self.resolution.filtered

    def v_filters(self):
        """The filter states v_f as the n x (k-1) matrix the resolution reads."""
        return ca.reshape(self.v_f, self.resolution.gm.n, self.nl)

    def outputs(self) -> list:
        """qdr, G and the diagnostics (``INFO``)."""
        return [self.qdr, self.G] + [self.info[k] for k in INFO]

    def derivative(self, directions):
        """d qdr along (q, theta_k, xd, xd_dot, v_f) -> ``directions``: the exact total
        derivative of qdr with the x-term left out (it goes through G and theta_dk)."""
        return ca.jtimes(self.qdr, ca.vertcat(self.q, self.theta_k, self.xd, self.xd_dot, self.v_f),
                         ca.vertcat(*directions))


def filter_rate(target, state, T):
    """The rate (target - state)/T of a first-order filter with time constant T."""
    return (target - state) / T


def weighted_by_mu(terms, mu):
    """terms[0] + sum_i mu_i terms[i]: a quantity summed over the levels, each lower level's
    term weighted by its activation mu (level 1's by 1)."""
    out = terms[0]
    for i in range(1, len(terms)):
        out = out + mu[i - 1] * terms[i]
    return out

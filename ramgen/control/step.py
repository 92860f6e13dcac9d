"""The controller step, composed of its pieces (``build_step``):

    (state, inputs, gains) -> (state_next, tau_cmd, diagnostics)

a discrete-time step with period ``h`` (a gain) and zero-order hold, built from the generated
model Functions (so it needs no SymPy): the priority resolution and the reference rates
(``ramgen/control/resolution.py``), the torque -- the regressor terms, the coupling term, the
task and joint sliding terms and the robust term D tanh(s_q/zeta) --, the transition shaping
and the actuator limits (below), and the law's adaptation (``ramgen/control/adaptation.py``),
each linear-algebra operation in the form of the step's code (``ramgen/control/code.py``).
The same graph is serialized into ``generated/<robot>/`` for the Python runtime and emitted as C.

Actuator limits (RAM): the command is clipped to ``tau_limit`` (the plant's limits; a
value larger than any torque means none), the shaping and the torque filter use the clipped
command (the torque actually applied), and while any joint is clipped the adaptation
terms driven by the tracking errors (Y_dr^T s_q, Ybar^T s_q, the robust bound's s_q term,
the task-error term of theta_k) are frozen.  Those terms come from cancelling the
closed-loop cross terms of eq. 47, which assumes the computed torque is applied; while it
is not, s_q and x~ grow for a reason no parameter explains, and integrating them would wind
the estimates up.  The prediction-error terms (W_d, W_k) stay on: y_d is the filtered
applied torque, so W_d theta_d = y_d holds during saturation too.

Transition shaping (RAM): at every switch of the law -- the start, and each change of
the dependence regime (largest lambda_G crossing Delta) -- the command is blended
``tau_cmd = tau + exp(-(t - t_s)/T) (tau_cmd(t_s^-) - tau(t_s))``; the offset is kept in
the state and decays by exp(-h/T) per period, so tau_cmd is continuous: at a switch
tau_cmd equals the previous command.  Before the first step the command is zero.
"""
from __future__ import annotations

import casadi as ca

from ramgen.model.loader import GeneratedModel
from ramgen.control.adaptation import ADAPTATIONS, Period
from ramgen.control.code import Folded, KinematicRate, Structured, Unrolled, structured_code
from ramgen.control.laws import LAWS, RESOLUTIONS, SCHEMES, LawOptions, _split_tasks, known_rows
from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.control.resolution import Reference, fed_back_error, reference_rate, weighted_by_mu


def _any(flags):
    """1 where any entry of a 0/1 SX column is 1, else 0."""
    out = type(flags)(0)
    for i in range(flags.size1()):
        out = ca.logic_or(out, flags[i])
    return ca.if_else(out, 1, 0)


def _code(gm: GeneratedModel, opts: LawOptions, structured: bool, q):
    """The step's code: ``Unrolled``, or ``Structured`` (``Folded`` for the default law,
    whose exactly integrated filters allow the fused forms)."""
    if not structured:
        return Unrolled(gm)
    return (Folded if opts.law == "default" else Structured)(gm, q)


def _kinematic_rate(gm, code, s, g, Yk, x, xt, off, ram: bool):
    """theta_k's rate before its code orders it (``KinematicRate``) and, RAM, the task filter
    state as read (x_f; x before the first step).

    RAM: P_k (-2 alpha free_prev track - W_k^T R_k e_k), affine in the lower levels' mu:
    track = t_1 + sum_i mu_i t_i, t_i = Y_k,i^T K_m,i x~_i.  C-H: its own gradient law with
    Gamma_k, the primary task's term only.  ``off``: the levels' first rows (and the end).

    ``xt``: the error the reference velocity feeds back (``fed_back_error``: with the bounded
    resolution the primary rows clamped at e_max, the paper's term below e_max/2).  The term
    cancels the cross term x~_1^T K_m1 Y_k,1 theta~_k that the reference's error feedback
    leaves in V', so it follows the error that feedback uses; unclamped, a start error of
    7-13 cm drove theta^_k within 0.1 s far from the truth (a link's length estimate 0.16 ->
    0.015, the true 0.41) and the command to 272-343 N m (the path class's draws 8, 191)."""
    alpha, m1 = g["alpha"], off[1]
    if not ram:
        return KinematicRate([ca.mtimes([g["Gamma_k"], Yk[:m1, :].T, g["Km1"], xt[:m1]])],
                             lambda t: -2 * alpha * t), None
    x_fn = ca.if_else(s["started"] > 0, s["x_f"], x)
    y_k = g["lambda_fk"] * (x - x_fn)
    e_k = ca.mtimes(s["W_k"], s["theta_k"]) - y_k
    for r in known_rows(gm):    # a joint task's velocity is known: no prediction error
        e_k[r] = 0
    # anti-windup: theta_k's rate enters qddr0 and so the torque itself, so its freeze
    # follows the previous period's command (clipped commands sit exactly at the limit)
    free_prev = 1 - _any(ca.fabs(s["tau_prev"]) >= g["tau_limit"])
    terms = [code.transposed_times(Yk[off[i]:off[i + 1], :], g[f"Km{i + 1}"], xt[off[i]:off[i + 1]])
             for i in range(len(off) - 1)]
    return KinematicRate(terms, lambda t: -2 * alpha * free_prev * t,
                         code.transposed_times(s["W_k"], g["Rk"], e_k), s["P_k"]), x_fn


def velocity_estimate(s, g, q, qd_in):
    """(the joint velocity the step uses, the estimator's next state).

    f_v > 0: v_k = a v_{k-1} + (1 - a)(q_k - q_{k-1}) / h, a = exp(-2 pi f_v h) (the exact
    discretization of a first-order low-pass of the backward difference; the formula of the
    sensing model's filter, ramgen.scenario.sensing), started at v = qd_in with the previous
    reading q - h qd_in, so the first step uses qd_in.  f_v = 0: qd_in, every step."""
    first = s["started"] < 0.5
    q_prev = ca.if_else(first, q - g["h"] * qd_in, s["q_m"])
    v_prev = ca.if_else(first, qd_in, s["v_q"])
    a = ca.exp(-2 * ca.pi * g["f_v"] * g["h"])
    v = ca.if_else(g["f_v"] > 0, a * v_prev + (1 - a) * ((q - q_prev) / g["h"]), qd_in)
    return v, {"q_m": q, "v_q": v}


def _shaped(s, g, tau, damp, levels: int, X):
    """Transition shaping and the actuator limits (module docstring): the command, the
    shaping offset, the regime and whether the command is clipped."""
    # (fires when any lower level changes regime; per level 1 while its damping exceeds Delta)
    regime = ((damp > g["Delta"]) if levels > 2 else ca.if_else(damp > g["Delta"], 1, 0)) \
        if levels > 1 else X(0)
    switch = ca.logic_or(s["started"] < 0.5, _any(ca.fabs(regime - s["regime"]) > 0.5))
    decay = ca.exp(-g["h"] / g["T_shape"])
    shape = ca.if_else(switch, s["tau_prev"] - tau, s["shape"] * decay)
    tau_pre = tau + shape
    lim = g["tau_limit"]
    tau_cmd = ca.fmin(ca.fmax(tau_pre, -lim), lim)       # actuator limits
    return tau_cmd, shape, regime, _any(ca.fabs(tau_pre) > lim)


def build_step(gm: GeneratedModel, opts: LawOptions, structured: bool | None = None) -> ca.Function:
    """The controller step as one CasADi Function (see the module docstring), its code
    ``Unrolled`` (``structured=False``, the default below five joints) or ``Structured``
    (``structured=True``, the default from five joints and for spatial robots;
    ``ramgen/control/code.py``)."""
    if opts.scheme not in SCHEMES or opts.law not in LAWS or opts.resolution not in RESOLUTIONS:
        raise ValueError(f"unknown law variant {opts}")
    if structured is None:
        structured = structured_code(gm)
    X = Structured.X if structured else Unrolled.X
    n = gm.n
    rows = _split_tasks(gm)
    m1, nl = rows[0], max(len(rows) - 1, 1)
    off = [sum(rows[:i]) for i in range(len(rows) + 1)]
    ram = opts.scheme == "ram"
    SL, GL, IL, DL = state_layout(gm, opts), gains_layout(gm, opts), input_layout(gm), diag_layout(gm)
    zs, zg, zi = X.sym("state", SL.size), X.sym("gains", GL.size), X.sym("inputs", IL.size)
    s, g, u = SL.unpack(zs), GL.unpack(zg), IL.unpack(zi)
    q, x, xd, xdd, xddd = u["q"], u["x"], u["xd"], u["xd_dot"], u["xd_ddot"]
    qd, velocity_state = velocity_estimate(s, g, q, u["qd"])
    code = _code(gm, opts, structured, q)
    call = code.call
    ref = Reference(gm, opts, *code.resolution_gains(GL, zg, g))
    h, th_d, th_k = g["h"], s["theta_d"], s["theta_k"]
    xt = xd - x
    v_f = s["v_f"] if ref.filtered else X.zeros(n, nl)

    # the resolution: qdr, G, J, theta_k's rate and the exact derivative qddr0 (the x-term left out)
    Yk = call(gm.f("Yk"), q, qd)
    rate, x_fn = _kinematic_rate(gm, code, s, g, Yk, x, fed_back_error(xt, g, m1, opts), off, ram)
    qdr, G, info, J, th_k_rate, qddr0, v_f_rate = code.resolve(
        ref, zg, (q, th_k, x, xd, xdd, ca.vec(v_f)), qd, xddd, rate, v_f, g["T_v"] if ref.filtered else None)
    mu = info["mu"]
    s_q = qdr - qd
    sx = reference_rate(xt, xdd, g, m1, opts) - ca.mtimes(J, qd)     # eq. 24: xdot_r - J^ qd
    known = known_rows(gm)
    if known and ram:
        # the known task velocities (joint tasks, J a unit row) enter qddr exactly; the
        # coupling term Ybar theta_dk estimates M G Y_k theta_k, the rest (C-H: G J qd below)
        qddr0 = qddr0 + ca.mtimes(G[:, known], ca.mtimes(J[known, :], qd))
    Km_sx = weighted_by_mu([ca.mtimes([J[off[i]:off[i + 1], :].T, g[f"Km{i + 1}"], sx[off[i]:off[i + 1]]])
                            for i in range(len(rows) if ram else 1)], mu)   # C-H: the primary task's term only

    if not ram:
        # C-H: qddr with the estimated task velocity J^ qd in place of xdot
        Ydr = call(gm.f("Ydr"), q, qd, qdr, qddr0 + ca.mtimes(G, ca.mtimes(J, qd)))
        tau = ca.mtimes(Ydr, th_d) + Km_sx + ca.mtimes(g["Kp"], s_q)
        state_new = SL.pack_sx({"theta_d": th_d + h * ca.mtimes([g["Gamma_d"], Ydr.T, s_q]),
                                "theta_k": th_k + h * th_k_rate, **velocity_state, "started": X(1)})
        tau_cmd, saturated = tau, X(0)
    else:
        law = ADAPTATIONS[opts.law](code, h)
        Ya, Yb = call(gm.f("Ya"), q, qd), call(gm.f("Yb"), q, qd)
        regressor = code.regressor_filter(Ya, s["W1"], s["W2"], s["started"], g["lambda_f"])
        Ydr = call(gm.f("Ydr"), q, qd, qdr, qddr0)
        cpl = code.coupling(q, qd, Yk, G, s["theta_dk"], s_q, norm=law.normalized)
        robust = s["D"] * ca.tanh(s_q / g["zeta"])
        tau = (ca.mtimes(Ydr, th_d) + cpl.torque + Km_sx + ca.mtimes(g["Kp"], s_q) + robust)
        tau_cmd, shape, regime, saturated = _shaped(s, g, tau, info["damping"], len(rows), X)
        period = Period(s_q=s_q, free=1 - saturated, tau_cmd=tau_cmd, Ydr=Ydr, coupling=cpl, regressor=regressor,
                        e_d=ca.mtimes(regressor.W_d, th_d) - s["y_d"], Yb=Yb, Yk=Yk, x=x, x_f=x_fn,
                        v_f=v_f, v_target=info["v_target"], v_f_rate=v_f_rate, filtered=ref.filtered,
                        theta_k_rate=th_k_rate)
        state_new = SL.pack_sx({**law.advance(gm, s, g, period), "tau_prev": tau_cmd, "shape": shape,
                                "regime": regime, "started": X(1), **velocity_state})

    diag = DL.pack_sx({"sigma": info["sigma"], "damping": info["damping"], "mu": mu, "xtilde": xt, "s_q": s_q,
                       "tau": tau, "qdr": qdr, "gain": info["gain"], "lower_norm": info["lower_norm"],
                       "saturated": saturated})
    return ca.Function(f"{gm.name}_{opts.tag}_step", [zs, zi, zg], [state_new, tau_cmd, diag],
                       ["state", "inputs", "gains"], ["state_next", "tau", "diag"])

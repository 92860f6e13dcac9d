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
from ramgen.control.adaptation import ADAPTATIONS
from ramgen.control.code import KinematicRate, Structured, Unrolled, structured_code
from ramgen.control.laws import LAWS, RESOLUTIONS, SCHEMES, LawOptions, _split_tasks, known_rows
from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.control.resolution import Reference, reference_rate, weighted_by_mu


def _any(flags):
    """1 where any entry of a 0/1 SX column is 1, else 0."""
    out = type(flags)(0)
    for i in range(flags.size1()):
        out = ca.logic_or(out, flags[i])
    return ca.if_else(out, 1, 0)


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
    n, m = gm.n, gm.m
    rows = _split_tasks(gm)
    m1, nl = rows[0], max(len(rows) - 1, 1)
    off = [sum(rows[:i]) for i in range(len(rows) + 1)]
    ram = opts.scheme == "ram"
    SL, GL, IL, DL = state_layout(gm, opts), gains_layout(gm, opts), input_layout(gm), diag_layout(gm)
    zs, zg, zi = X.sym("state", SL.size), X.sym("gains", GL.size), X.sym("inputs", IL.size)
    s, g, u = SL.unpack(zs), GL.unpack(zg), IL.unpack(zi)
    q, qd, x, xd, xdd, xddd = u["q"], u["qd"], u["x"], u["xd"], u["xd_dot"], u["xd_ddot"]
    code = Structured(gm, q, fold=opts.law == "default") if structured else Unrolled(gm)
    ref = Reference(gm, opts, *code.resolution_gains(GL, zg, g))
    h, alpha = g["h"], g["alpha"]
    th_d, th_k = s["theta_d"], s["theta_k"]
    xt = xd - x
    v_f = s["v_f"] if ref.filtered else X.zeros(n, nl)
    call = code.call

    # theta_k's rate: P_k (-2 alpha free_prev track - W_k^T R_k e_k), affine in the lower
    # levels' mu: track = t_1 + sum_i mu_i t_i, t_i = Y_k,i^T K_m,i x~_i (C-H: its own
    # gradient law with Gamma_k, the primary task's term only)
    Yk = call(gm.f("Yk"), q, qd)
    Km1 = g["Km1"]
    if ram:
        x_fn = ca.if_else(s["started"] > 0, s["x_f"], x)
        y_k = g["lambda_fk"] * (x - x_fn)
        e_k = ca.mtimes(s["W_k"], th_k) - y_k
        for r in known_rows(gm):    # a joint task's velocity is known: no prediction error
            e_k[r] = 0
        # anti-windup: theta_k's rate enters qddr0 and so the torque itself, so its freeze
        # follows the previous period's command (clipped commands sit exactly at the limit)
        free_prev = 1 - _any(ca.fabs(s["tau_prev"]) >= g["tau_limit"])
        rate = KinematicRate([code.transposed_times(Yk[off[i]:off[i + 1], :], g[f"Km{i + 1}"], xt[off[i]:off[i + 1]])
                              for i in range(len(rows))], lambda t: -2 * alpha * free_prev * t,
                             code.transposed_times(s["W_k"], g["Rk"], e_k), s["P_k"])
    else:
        rate = KinematicRate([ca.mtimes([g["Gamma_k"], Yk[:m1, :].T, Km1, xt[:m1]])], lambda t: -2 * alpha * t)

    # qdr, G, J, theta_k's rate and the exact derivative qddr0 (the xdot-term left out)
    qdr, G, info, J, th_k_rate, qddr0, v_f_rate = code.resolve(
        ref, zg, (q, th_k, x, xd, xdd, ca.vec(v_f)), qd, xddd, rate, v_f, g["T_v"] if ref.filtered else None)
    sigma, damp, mu = info["sigma"], info["damping"], info["mu"]
    saturated = X(0)

    s_q = qdr - qd
    sx = reference_rate(xt, xdd, g, m1, opts) - ca.mtimes(J, qd)     # eq. 24: xdot_r - J^ qd

    if ram:
        Ya, Yb = call(gm.f("Ya"), q, qd), call(gm.f("Yb"), q, qd)
        lam_f = g["lambda_f"]
        W1f = code.regressor_filter(Ya, s["W1"], s["W2"], s["started"], lam_f)
        W_d = W1f.W_d
        e_d = ca.mtimes(W_d, th_d) - s["y_d"]

    known = known_rows(gm)
    if known and ram:
        # the known task velocities (joint tasks, J a unit row) enter qddr exactly; the
        # coupling term Ybar theta_dk estimates M G Y_k theta_k, the rest (C-H: G J qd below)
        qddr0 = qddr0 + ca.mtimes(G[:, known], ca.mtimes(J[known, :], qd))
    Ydr = call(gm.f("Ydr"), q, qd, qdr, qddr0)
    Km_sx = weighted_by_mu([ca.mtimes([J[off[i]:off[i + 1], :].T, g[f"Km{i + 1}"], sx[off[i]:off[i + 1]]])
                            for i in range(len(rows) if ram else 1)], mu)   # C-H: the primary task's term only

    if not ram:
        # C-H: qddr with the estimated task velocity J^ qd in place of xdot
        qddr = qddr0 + ca.mtimes(G, ca.mtimes(J, qd))
        Ydr_ch = call(gm.f("Ydr"), q, qd, qdr, qddr)
        tau = ca.mtimes(Ydr_ch, th_d) + Km_sx + ca.mtimes(g["Kp"], s_q)
        th_d_new = th_d + h * ca.mtimes([g["Gamma_d"], Ydr_ch.T, s_q])
        th_k_new = th_k + h * th_k_rate
        state_new = SL.pack_sx({"theta_d": th_d_new, "theta_k": th_k_new})
        tau_cmd = tau
    else:
        law = ADAPTATIONS[opts.law](code, h)
        th_dk, D = s["theta_dk"], s["D"]
        cpl = code.coupling(q, qd, Yk, G, th_dk, s_q, norm=law.normalized)
        Lam = D * ca.tanh(s_q / g["zeta"])                  # the robust term
        tau = (ca.mtimes(Ydr, th_d) + cpl.torque + Km_sx + ca.mtimes(g["Kp"], s_q) + Lam)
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

        # the adaptation (ramgen/control/adaptation.py)
        th_d_rate = code.gradient(s["P_d"], Ydr, s_q, W_d, g["Rd"], e_d, free)
        signal, driver_state = law.robust_signal(s_q, s, g)
        grad_D = free * g["L_r"] * signal * ca.tanh(signal / g["zeta"])
        th_dk_new = law.coupling(th_dk, cpl, free, g)
        D_new = law.bound(D, grad_D, g["N"])
        f_d, f_k = law.lowpass(lam_f), law.lowpass(g["lambda_fk"])
        y_d_new = f_d(s["y_d"], tau_cmd)
        W1_new = W1f.next(f_d)
        W2_new = f_d(s["W2"], Yb)
        x_f_new = f_k(x_fn, x)
        W_k_new = f_k.widened(Yk.size2())(s["W_k"], Yk)
        v_f_new = law.contribution(v_f, info["v_target"], v_f_rate, g["T_v"] if ref.filtered else None,
                                   ref.filtered)
        P_d_new = law.bgf(s["P_d"], W_d, g["Rd"], g["lambda_d"], g["k0_d"], code.staircase())
        P_k_new = law.bgf(s["P_k"], s["W_k"], g["Rk"], g["lambda_k"], g["k0_k"])
        th_d_new, th_k_new = th_d + h * th_d_rate, th_k + h * th_k_rate
        th_dk_new = law.project(gm, th_dk_new, th_d_new, th_k_new, g)
        state_new = SL.pack_sx({
            "theta_d": th_d_new, "theta_k": th_k_new,
            "theta_dk": th_dk_new, "D": D_new, "P_d": P_d_new, "P_k": P_k_new,
            "y_d": y_d_new, "W1": W1_new, "W2": W2_new, "x_f": x_f_new, "W_k": W_k_new,
            "tau_prev": tau_cmd, "shape": shape, "regime": regime, "started": X(1), "v_f": v_f_new,
            **driver_state})

    diag = DL.pack_sx({"sigma": sigma, "damping": damp, "mu": mu, "xtilde": xt, "s_q": s_q,
                       "tau": tau, "qdr": qdr, "gain": info["gain"], "lower_norm": info["lower_norm"],
                       "saturated": saturated})
    return ca.Function(f"{gm.name}_{opts.tag}_step", [zs, zi, zg], [state_new, tau_cmd, diag],
                       ["state", "inputs", "gains"], ["state_next", "tau", "diag"])

"""Closed-loop simulation: controller step (ZOH, period h) + RK4 plant + vision sampling.

The controller, the plant step and the vision model are composed into one CasADi
Function per control period; ``mapaccum`` runs it over chunks of periods, so Python
is called once per chunk, not per period or sub-step.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, state_layout
from ramgen.control.step import build_step
from ramgen.model.loader import GeneratedModel
from ramgen.sim.plant import apply_tool
from ramgen.sim.plant import build_plant_step, plant_layout, plant_params
from ramgen.scenario.parse import Scenario
from ramgen.scenario.sensing import Sensing

CHUNK = 250
MAX_STEPS = 10 ** 8   # periods in one run; longer requests are refused up front


@dataclass
class Result:
    scenario: Scenario
    t: np.ndarray            # (K,) time at the start of each period
    q: np.ndarray            # (K, n)
    qd: np.ndarray
    x: np.ndarray            # (K, m) true task values
    xd: np.ndarray           # (K, m) desired
    tau: np.ndarray          # (K, n) commanded torque
    diag: dict               # name -> (K, ...) controller diagnostics
    state: dict              # name -> (K, ...) controller state at the start of each period
    diverged: bool = False
    diverged_at: float | None = None
    divergence_reason: str = ""
    wall_time: float = 0.0
    meta: dict = field(default_factory=dict)


def controller_function(gm: GeneratedModel, opts: LawOptions) -> ca.Function:
    """The serialized step of generated/<robot>/ when present, else built now (same code)."""
    return gm.f_or_build(f"{opts.tag}_step", lambda: build_step(gm, opts))


def initial_state(sc: Scenario) -> np.ndarray:
    gm, opts = sc.model, sc.options
    SL = state_layout(gm, opts)
    e = sc.estimates
    vals = {"theta_d": e["theta_d"], "theta_k": e["theta_k"]}
    if opts.scheme == "ram":
        n, m = gm.n, gm.m
        pd, pk = len(gm.theta_d), len(gm.theta_k)
        vals.update(theta_dk=e["theta_dk"], D=e["D"], P_d=e["P_d"], P_k=e["P_k"],
                    y_d=np.zeros(n), W1=np.zeros((n, pd)), W2=np.zeros((n, pd)), x_f=np.zeros(m),
                    W_k=np.zeros((m, pk)), tau_prev=np.zeros(n), shape=np.zeros(n), started=0.0,
                    s_f=np.zeros(n))
        for name in ("regime", "v_f"):   # per lower level
            if name in SL:
                vals[name] = np.zeros((SL.by_name[name].rows, SL.by_name[name].cols))
    return SL.pack({b.name: vals[b.name] for b in SL.blocks})


def plant_vector(sc: Scenario) -> np.ndarray:
    """The plant's parameters for a scenario (true parameters, disturbance, limits)."""
    pp = plant_params(sc.model, sc.disturbance, sc.h, theta_d=sc.plant_theta_d, tau_limit=sc.tau_limit_vector)
    return apply_tool(sc, pp)


def gains_vector(sc: Scenario) -> np.ndarray:
    GL = gains_layout(sc.model, sc.options)
    vals = dict(sc.gains)
    vals["h"] = sc.h
    vals["tau_limit"] = sc.tau_limit_vector
    if sc.options.scheme == "ch":
        vals["Gamma_d"] = sc.estimates["P_d"]
        vals["Gamma_k"] = sc.estimates["P_k"]
    return GL.pack({b.name: vals[b.name] for b in GL.blocks})


def sense(gm: GeneratedModel, se: Sensing, h: float | None, q, qd, x_true, zs, w):
    """The sensing model of one period on MX symbols: (controller inputs, next sensing
    state) from the true state, the true task values ``x_true``, the sensing state ``zs``
    (the held image or delay line, then the encoder filter) and the period's inputs ``w``.
    Shared by the built-in plant's loop and the MuJoCo plant's."""
    n, m = gm.n, gm.m
    tail = [zs[i * m:(i + 1) * m] for i in range(se.tail)]
    t, xd, xv, xa, vis = w[0], w[1:1 + m], w[1 + m:1 + 2 * m], w[1 + 2 * m:1 + 3 * m], w[1 + 3 * m]
    image = x_true + w[2 + 3 * m:] if se.noisy else x_true
    camera = ca.if_else(vis > 0.5, image, tail[-1])
    x_meas = tail[0] if se.vision_latency else camera
    q_meas, qd_meas, extra = q, qd, []
    if se.quantized:
        res = ca.DM(se.resolution())
        q_meas = res * ca.floor(q / res + 0.5)
    if se.filtered:
        a = se.filter_coefficient(h)
        q_prev, v_prev = zs[se.tail * m:se.tail * m + n], zs[se.tail * m + n:]
        qd_meas = a * v_prev + (1 - a) * ((q_meas - q_prev) / h)
        extra = [q_meas, qd_meas]
    inputs = ca.vertcat(t, q_meas, qd_meas, x_meas, xd, xv, xa)
    return inputs, ca.vertcat(*tail[1:], camera, *extra)


def period_inputs_size(gm: GeneratedModel, se: Sensing) -> int:
    """Length of w = [t, xd, xd', xd'', vision?, noise?]."""
    return 1 + 3 * gm.m + 1 + (gm.m if se.noisy else 0)


def closed_loop(gm: GeneratedModel, opts: LawOptions, substeps: int, ctrl: ca.Function | None = None,
                sensing: Sensing | None = None, h: float | None = None):
    """One period: (z = [q, qd, state, sensing state], w = [t, xd, xd', xd'', vision?, noise?],
    gains, plant).  The sensing state is the held image (ideal sensing), or the delay line
    of the last ``vision_latency`` images, then the encoder filter (ramgen.scenario.sensing)."""
    n, m = gm.n, gm.m
    se = sensing or Sensing()
    SL, GL, PL = state_layout(gm, opts), gains_layout(gm, opts), plant_layout(gm)
    ctrl = ctrl or controller_function(gm, opts)
    plant = build_plant_step(gm, substeps)
    ns = 2 * n + SL.size
    nz = ns + se.state_size(n, m)
    z, w = ca.MX.sym("z", nz), ca.MX.sym("w", period_inputs_size(gm, se))
    zg, zp = ca.MX.sym("gains", GL.size), ca.MX.sym("plant", PL.size)
    q, qd, st = z[:n], z[n:2 * n], z[2 * n:ns]
    P = PL.unpack(zp)
    x_true = gm.f("x")(q, P["theta_kb"])
    inputs, zs_next = sense(gm, se, h, q, qd, x_true, z[ns:], w)
    st_next, tau, diag = ctrl(st, inputs, zg)
    q_next, qd_next = plant(q, qd, tau, w[0], zp)
    z_next = ca.vertcat(q_next, qd_next, st_next, zs_next)
    out = ca.vertcat(tau, diag, x_true)
    return ca.Function("loop", [z, w, zg, zp], [z_next, out]), nz


def sensing_inputs(sc: Scenario):
    """(noise (K, m) or None, initial sensing state) of a scenario, for both backends."""
    gm, se = sc.model, sc.sensing
    noise = se.noise(sc.steps, gm.m) if se.noisy else None
    x0 = np.zeros(gm.m)
    if se.vision_latency:
        kb = plant_vector(sc)[plant_layout(gm).slice("theta_kb")]
        x0 = np.asarray(gm.f("x")(sc.q0, kb)).ravel()
    n0 = noise[0] if noise is not None else np.zeros(gm.m)
    return noise, se.initial(x0, n0, sc.q0, sc.qd0, sc.h)


class Progress:
    """A one-line progress bar on stderr (elapsed time and ETA), shown only for runs longer
    than a second."""

    def __init__(self, total: float, label: str, enabled: bool = True):
        self.total, self.label, self.enabled = total, label, enabled and sys.stderr.isatty() or enabled == "force"
        self.t0 = time.perf_counter()
        self.shown = False

    def update(self, done: float):
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        if el < 1.0 and not self.shown:
            return
        self.shown = True
        frac = min(1.0, done / self.total)
        bar = "#" * int(30 * frac)
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}%  {el:6.1f} s, ETA {eta:6.1f} s ")
        sys.stderr.flush()

    def close(self):
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


class Recorder:
    """Collects the per-period rows Z = [q, qd, state, x_held] and Y = [tau, diag, x] chunk
    by chunk: keeps every ``save_every``-th period (memory bounded by the stored rows, not
    by the run's length) and the torque statistics of every period."""

    def __init__(self, sc: Scenario, nz: int, ny: int, save_every: int = 1):
        self.sc, self.every, self.n = sc, int(save_every), sc.model.n
        rows = -(-sc.steps // self.every)
        self.idx = np.arange(rows) * self.every
        self.t = self.idx * sc.h
        self.xd = sc.desired(self.t)[0]
        self.Z = np.full((rows, nz), np.nan)
        self.Y = np.full((rows, ny), np.nan)
        self.tau_max = np.zeros(self.n)
        self.tau_dsum = np.zeros(self.n)
        self.tau_last = None

    def add(self, k0: int, Zc: np.ndarray, Yc: np.ndarray):
        """Rows of periods k0, k0 + 1, ... (period-major)."""
        first = (-k0) % self.every
        sel = slice(first, len(Zc), self.every)
        r0 = (k0 + first) // self.every
        zs, ys = Zc[sel], Yc[sel]
        self.Z[r0:r0 + len(zs)] = zs
        self.Y[r0:r0 + len(ys)] = ys
        tau = Yc[:, :self.n]
        tau = tau[np.isfinite(tau).all(axis=1)]
        if len(tau):
            self.tau_max = np.maximum(self.tau_max, np.abs(tau).max(axis=0))
            seq = tau if self.tau_last is None else np.vstack([self.tau_last, tau])
            self.tau_dsum += np.abs(np.diff(seq, axis=0)).sum(axis=0)
            self.tau_last = tau[-1:]

    def result(self, diverged, when, reason, wall) -> "Result":
        r = assemble(self.sc, self.t, self.xd, self.Z, self.Y, diverged, when, reason, wall)
        r.meta.update(save_every=self.every, max_abs_tau=self.tau_max.tolist(),
                      sum_abs_dtau=self.tau_dsum.tolist())
        return r


def row_bytes(sc: Scenario) -> int:
    """Bytes a stored period takes (t, x_d, Z and Y rows)."""
    gm, opts = sc.model, sc.options
    SL, DL = state_layout(gm, opts), diag_layout(gm)
    return 8 * (1 + gm.m + (2 * gm.n + SL.size + gm.m) + (gm.n + DL.size + gm.m))


def simulate(sc: Scenario, progress: bool | str = True, ctrl: ca.Function | None = None,
             save_every: int = 1) -> Result:
    gm, opts = sc.model, sc.options
    n, m = gm.n, gm.m
    K = sc.steps
    wall0 = time.perf_counter()
    loop, nz = closed_loop(gm, opts, sc.substeps, ctrl, sc.sensing, sc.h)
    DL = diag_layout(gm)
    g = gains_vector(sc)
    pp = plant_vector(sc)
    noise, s0 = sensing_inputs(sc)
    z = np.concatenate([sc.q0, sc.qd0, initial_state(sc), s0])
    rec = Recorder(sc, nz, n + DL.size + m, save_every)
    maps = {}
    bar = Progress(K, f"{opts.tag} {sc.rate:g} Hz", progress)
    diverged, when, reason = False, None, ""
    k = 0
    while k < K:
        c = min(CHUNK, K - k)
        if c not in maps:
            maps[c] = loop.mapaccum(f"loop{c}", c)
        t, xd, xv, xa = drive_inputs(sc, k, c)
        vis = ((k + np.arange(c)) % sc.vision_every == 0).astype(float)
        W = np.vstack([t, xd.T, xv.T, xa.T, vis] + ([noise[k:k + c].T] if noise is not None else []))
        zs, ys = maps[c](z, W, g, pp)
        zs, ys = np.asarray(zs), np.asarray(ys)
        Zc = np.vstack([z[None, :], zs[:, :-1].T])
        z = zs[:, -1]
        tau_c = np.vstack([ys[:n], ys[n + DL.offsets["tau"]:n + DL.offsets["tau"] + n]])  # command, law
        bad = ~np.isfinite(ys).all(axis=0) | (np.abs(tau_c) > sc.tau_max).any(axis=0) | \
            ~np.isfinite(zs).all(axis=0)
        if bad.any():
            j = int(np.argmax(bad))
            diverged, when = True, float(t[j])
            reason = ("non-finite value" if not (np.isfinite(ys[:, j]).all() and np.isfinite(zs[:, j]).all())
                      else f"|tau| > {sc.tau_max:g} N m")
            rec.add(k, Zc[:j + 1], ys[:, :j + 1].T)
            break
        rec.add(k, Zc, ys.T)
        k += c
        bar.update(k)
    bar.close()
    return rec.result(diverged, when, reason, time.perf_counter() - wall0)


def drive_inputs(sc: Scenario, k0: int = 0, count: int | None = None):
    """Per-period inputs of the closed loop for periods k0 .. k0 + count - 1 (default: all):
    times and the desired trajectory."""
    count = sc.steps - k0 if count is None else count
    t = (k0 + np.arange(count)) * sc.h
    xd, xv, xa = sc.desired(t)
    return t, xd, xv, xa


def assemble(sc: Scenario, t, xd, Z, Y, diverged, when, reason, wall) -> Result:
    """A Result from the period times, the desired tasks and the per-period rows
    Z = [q, qd, state, x_held] and Y = [tau, diag, x]."""
    gm, opts = sc.model, sc.options
    n = gm.n
    SL, DL = state_layout(gm, opts), diag_layout(gm)
    q, qd = Z[:, :n], Z[:, n:2 * n]
    st = Z[:, 2 * n:2 * n + SL.size]
    tau = Y[:, :n]
    dg = Y[:, n:n + DL.size]
    x_true = Y[:, n + DL.size:]
    diag = {b.name: dg[:, DL.slice(b.name)] for b in DL.blocks}
    state = {b.name: st[:, SL.slice(b.name)] for b in SL.blocks}
    return Result(scenario=sc, t=t, q=q, qd=qd, x=x_true, xd=xd, tau=tau, diag=diag, state=state,
                  diverged=diverged, diverged_at=when, divergence_reason=reason, wall_time=wall,
                  meta={"substeps": sc.substeps, "scheme": opts.scheme, "law": opts.law,
                        "resolution": opts.resolution, "rate": sc.rate})

"""The built-in plant's closed loop in CasADi, and the scenario's vectors every plant reads.

The controller step (ZOH, period h), the RK4 plant step and the sensing model are
composed into one CasADi Function per control period (``closed_loop``); ``mapaccum``
runs it over chunks of periods (``BuiltinLoop``, a ``ramgen.sim.driver.Plant``), so
Python is called once per chunk, not per period or sub-step.  The scenario's initial
controller state, gains, plant parameters, sensing inputs and per-period inputs are
built here for every plant (``ramgen.sim.cbackend``, ``ramgen.sim.mujoco_plant``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, state_layout
from ramgen.control.step import build_step
from ramgen.model.loader import GeneratedModel
from ramgen.scenario.parse import Scenario
from ramgen.scenario.sensing import Sensing
from ramgen.sim.driver import Result, Segment, drive
from ramgen.sim.plant import apply_tool, build_plant_step, plant_layout, plant_params

CHUNK = 250   # periods per call into a plant that runs Python per chunk or per period


def controller_function(gm: GeneratedModel, opts: LawOptions) -> ca.Function:
    """The serialized step of generated/<robot>/ when present, else built now (same code)."""
    return gm.f_or_build(f"{opts.tag}_step", lambda: build_step(gm, opts))


def initial_state(sc: Scenario) -> np.ndarray:
    gm, opts = sc.model, sc.options
    SL = state_layout(gm, opts)
    e = sc.estimates
    vals = {"theta_d": e["theta_d"], "theta_k": e["theta_k"], "q_m": np.zeros(gm.n), "v_q": np.zeros(gm.n),
            "started": 0.0}
    if opts.scheme == "ram":
        n, m = gm.n, gm.m
        pd, pk = len(gm.theta_d), len(gm.theta_k)
        vals.update(theta_dk=e["theta_dk"], D=e["D"], P_d=e["P_d"], P_k=e["P_k"],
                    y_d=np.zeros(n), W1=np.zeros((n, pd)), W2=np.zeros((n, pd)), x_f=np.zeros(m),
                    W_k=np.zeros((m, pk)), tau_prev=np.zeros(n), shape=np.zeros(n), s_f=np.zeros(n))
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
    vals["f_v"] = sc.sensing.step_cutoff_hz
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



def drive_inputs(sc: Scenario, k0: int = 0, count: int | None = None):
    """Per-period inputs of the closed loop for periods k0 .. k0 + count - 1 (default: all):
    times and the desired trajectory."""
    count = sc.steps - k0 if count is None else count
    t = (k0 + np.arange(count)) * sc.h
    xd, xv, xa = sc.desired(t)
    return t, xd, xv, xa


def period_inputs(sc: Scenario, k0: int, count: int, noise: np.ndarray | None) -> np.ndarray:
    """W = [t, xd, xd', xd'', vision?, noise?] of periods k0 .. k0 + count - 1, one column
    a period (vision: 1 where the camera takes an image)."""
    t, xd, xv, xa = drive_inputs(sc, k0, count)
    vis = ((k0 + np.arange(count)) % sc.vision_every == 0).astype(float)
    return np.vstack([t, xd.T, xv.T, xa.T, vis] + ([noise[k0:k0 + count].T] if noise is not None else []))


class BuiltinLoop:
    """The built-in RK4 plant under the CasADi step: the period's Function (``closed_loop``)
    mapped over CHUNK periods a call."""
    label, chunk, meta = "", CHUNK, {}

    def __init__(self, sc: Scenario, ctrl: ca.Function | None = None):
        self.sc = sc
        self.loop, self.nz = closed_loop(sc.model, sc.options, sc.substeps, ctrl, sc.sensing, sc.h)
        self.g, self.pp = gains_vector(sc), plant_vector(sc)
        self.noise, s0 = sensing_inputs(sc)
        self.z = np.concatenate([sc.q0, sc.qd0, initial_state(sc), s0])
        self.maps = {}

    def advance(self, k0: int, count: int) -> Segment:
        if count not in self.maps:
            self.maps[count] = self.loop.mapaccum(f"loop{count}", count)
        zs, ys = self.maps[count](self.z, period_inputs(self.sc, k0, count, self.noise), self.g, self.pp)
        zs, ys = np.asarray(zs), np.asarray(ys)
        Z = np.vstack([self.z[None, :], zs[:, :-1].T])
        self.z = zs[:, -1]
        return Segment(Z, ys.T, np.isfinite(zs).all(axis=0))


def simulate(sc: Scenario, progress: bool | str = True, ctrl: ca.Function | None = None,
             save_every: int = 1) -> Result:
    """The closed-loop run on the built-in plant with the CasADi step (``ctrl`` if given)."""
    return drive(sc, lambda: BuiltinLoop(sc, ctrl), progress, save_every)

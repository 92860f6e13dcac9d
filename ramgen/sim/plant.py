"""The plant: true rigid-body dynamics plus the disturbance of eq. 69, fixed-step RK4.

``build_plant_step(gm, substeps)`` returns one SX Function that advances (q, qd) over a
full control period with ``substeps`` RK4 steps under a torque held constant (ZOH), so
the runtime makes one call per control period.  The true parameters and the disturbance
enter through a parameter vector (``plant_layout``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ramgen.model.layout import NO_LIMIT, Block, Layout
from ramgen.model.loader import GeneratedModel
from ramgen.model.physical import derived, physical_values


def plant_layout(gm: GeneratedModel) -> Layout:
    n = gm.n
    return Layout(f"{gm.name}_plant", [
        Block("theta_d", len(gm.theta_d), 1, "true dynamic parameters"),
        Block("theta_kb", len(gm.theta_kb), 1, "true base kinematic parameters (vision)"),
        Block("viscous", n, 1, "viscous friction [N m s/rad]"),
        Block("coulomb", n, 1, "Coulomb friction [N m]"),
        Block("bias", n, 1, "constant disturbance [N m]"),
        Block("amplitude", n, 1, "sinusoidal disturbance amplitude [N m]"),
        Block("omega", 1, 1, "disturbance angular frequency [rad/s]"),
        Block("h", 1, 1, "control period [s]"),
        Block("tau_limit", n, 1, "actuator torque limits [N m]: the applied torque is the command "
              "clipped to +-tau_limit (NO_LIMIT: none)")])



def plant_params(gm: GeneratedModel, disturbance: dict, h: float, theta_d=None, tau_limit=None) -> np.ndarray:
    """The plant's parameter vector: the true parameters (``theta_d``: the model's unless
    given), the disturbance of eq. 69, the period and the actuator limits (none unless given)."""
    d = disturbance
    return plant_layout(gm).pack({
        "theta_d": gm.theta_d if theta_d is None else theta_d, "theta_kb": gm.theta_kb,
        "viscous": d["viscous"], "coulomb": d["coulomb"], "bias": d["bias"], "amplitude": d["amplitude"],
        "omega": 2 * np.pi * d["frequency_hz"], "h": h,
        "tau_limit": np.full(gm.n, NO_LIMIT) if tau_limit is None else tau_limit})


def disturbance_torque(p: dict, qd, t):
    """tau_d = -(viscous qd + coulomb sgn(qd)) + bias + amplitude sin(omega t)   (eq. 69)."""
    return -(p["viscous"] * qd + p["coulomb"] * ca.sign(qd)) + p["bias"] + p["amplitude"] * ca.sin(p["omega"] * t)


def build_plant_substep(gm: GeneratedModel) -> ca.Function:
    """One classical RK4 step of length dt from time t, torque held constant (and clipped to
    the actuator limits: the applied torque)."""
    n = gm.n
    L = plant_layout(gm)
    q, qd, tau = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("tau", n)
    t, dt = ca.SX.sym("t"), ca.SX.sym("dt")
    zp = ca.SX.sym("plant", L.size)
    p = L.unpack(zp)
    fd = gm.f("fd")
    applied = ca.fmin(ca.fmax(tau, -p["tau_limit"]), p["tau_limit"])

    def rhs(qq, vv, tt):
        return vv, fd(qq, vv, applied + disturbance_torque(p, vv, tt), p["theta_d"])

    k1q, k1v = rhs(q, qd, t)
    k2q, k2v = rhs(q + dt / 2 * k1q, qd + dt / 2 * k1v, t + dt / 2)
    k3q, k3v = rhs(q + dt / 2 * k2q, qd + dt / 2 * k2v, t + dt / 2)
    k4q, k4v = rhs(q + dt * k3q, qd + dt * k3v, t + dt)
    q_next = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
    qd_next = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return ca.Function(f"{gm.name}_plant_substep", [q, qd, tau, t, dt, zp], [q_next, qd_next],
                       ["q", "qd", "tau", "t", "dt", "plant"], ["q_next", "qd_next"])


def plant_substep_function(gm: GeneratedModel) -> ca.Function:
    """The serialized substep of generated/<robot>/ when present, else built now."""
    return gm.f_or_build("plant_substep", lambda: build_plant_substep(gm))


def build_plant_step(gm: GeneratedModel, substeps: int) -> ca.Function:
    """A control period: ``substeps`` calls of the RK4 substep, dt = h / substeps,
    t_k = t + k dt -- the same arithmetic as the generated C ``<robot>_plant_step``."""
    n = gm.n
    L = plant_layout(gm)
    sub = plant_substep_function(gm)
    q, qd, tau, t0 = ca.MX.sym("q", n), ca.MX.sym("qd", n), ca.MX.sym("tau", n), ca.MX.sym("t")
    zp = ca.MX.sym("plant", L.size)
    dt = zp[L.offsets["h"]] / substeps
    qk, vk = q, qd
    for k in range(substeps):
        qk, vk = sub(qk, vk, tau, t0 + k * dt, dt, zp)
    return ca.Function(f"{gm.name}_plant_step", [q, qd, tau, t0, zp], [qk, vk],
                       ["q", "qd", "tau", "t", "plant"], ["q_next", "qd_next"])


def apply_tool(sc, pp: np.ndarray) -> np.ndarray:
    """The plant parameter vector ``pp`` with the tool of [plant.tool]: theta_kb of that
    tool, and theta_d moved by the tool's change (on top of any other true theta_d)."""
    if not sc.tool:
        return pp
    gm = sc.model
    d = derived(gm, {**physical_values(gm), **sc.tool})
    L = plant_layout(gm)
    pp = np.array(pp, dtype=float)
    pp[L.slice("theta_d")] = pp[L.slice("theta_d")] + (d["theta_d"] - gm.theta_d)
    pp[L.slice("theta_kb")] = d["theta_kb"]
    return pp

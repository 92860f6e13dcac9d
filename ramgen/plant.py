"""The plant: true rigid-body dynamics plus the disturbance of eq. 69, fixed-step RK4.

``build_plant_step(gm, substeps)`` returns one SX Function that advances (q, qd) over a
full control period with ``substeps`` RK4 steps under a torque held constant (ZOH), so
the runtime makes one call per control period.  The true parameters and the disturbance
enter through a parameter vector (``plant_layout``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .layout import Block, Layout
from .model import GeneratedModel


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
        Block("h", 1, 1, "control period [s]")])


def plant_params(gm: GeneratedModel, disturbance: dict, h: float) -> np.ndarray:
    d = disturbance
    return plant_layout(gm).pack({
        "theta_d": gm.theta_d, "theta_kb": gm.theta_kb, "viscous": d["viscous"],
        "coulomb": d["coulomb"], "bias": d["bias"], "amplitude": d["amplitude"],
        "omega": 2 * np.pi * d["frequency_hz"], "h": h})


def disturbance_torque(p: dict, qd, t):
    """tau_d = -(viscous qd + coulomb sgn(qd)) + bias + amplitude sin(omega t)   (eq. 69)."""
    return -(p["viscous"] * qd + p["coulomb"] * ca.sign(qd)) + p["bias"] + p["amplitude"] * ca.sin(p["omega"] * t)


def build_plant_step(gm: GeneratedModel, substeps: int) -> ca.Function:
    n = gm.n
    L = plant_layout(gm)
    q, qd, tau, t0 = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("tau", n), ca.SX.sym("t")
    zp = ca.SX.sym("plant", L.size)
    p = L.unpack(zp)
    fd = gm.f("fd")
    dt = p["h"] / substeps

    def rhs(qq, vv, tt):
        return vv, fd(qq, vv, tau + disturbance_torque(p, vv, tt), p["theta_d"])

    qk, vk = q, qd
    for k in range(substeps):
        t = t0 + k * dt
        k1q, k1v = rhs(qk, vk, t)
        k2q, k2v = rhs(qk + dt / 2 * k1q, vk + dt / 2 * k1v, t + dt / 2)
        k3q, k3v = rhs(qk + dt / 2 * k2q, vk + dt / 2 * k2v, t + dt / 2)
        k4q, k4v = rhs(qk + dt * k3q, vk + dt * k3v, t + dt)
        qk = qk + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        vk = vk + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return ca.Function(f"{gm.name}_plant_step", [q, qd, tau, t0, zp], [qk, vk],
                       ["q", "qd", "tau", "t", "plant"], ["q_next", "qd_next"])

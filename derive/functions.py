"""CasADi Functions of one robot's model, built from the SymPy derivation.

Every Function has named inputs and outputs; matrices are dense and column-major.
``model_functions(model)`` returns them in a fixed order with a record per function
for the manifest.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .model import Model


@dataclass(frozen=True)
class FunctionSpec:
    quantity: str
    doc: str
    inputs: tuple      # ((name, rows, cols, doc), ...)
    outputs: tuple
    function: ca.Function


def model_functions(model: Model, msx=None, suffix: str = "") -> list[FunctionSpec]:
    msx = model.sx() if msx is None else msx
    S = msx.S
    S_ybar = msx.S_ybar  # a spatial model evaluates Ybar as an MX graph
    n, m = model.n, model.m
    pd, pk, pb = len(model.theta_d), len(model.theta_k), len(model.kin_base)
    name = model.robot.name
    I = {
        "q": ("q", n, 1, "joint angles [rad]"),
        "qd": ("qd", n, 1, "joint velocities [rad/s]"),
        "qdd": ("qdd", n, 1, "joint accelerations [rad/s^2]"),
        "qdr": ("qdr", n, 1, "reference joint velocity [rad/s]"),
        "qddr": ("qddr", n, 1, "reference joint acceleration [rad/s^2]"),
        "theta_d": ("theta_d", pd, 1, "dynamic parameters"),
        "theta_k": ("theta_k", pk, 1, "kinematic parameters"),
        "theta_kb": ("theta_kb", pb, 1, "base kinematic parameters (lengths) [m]"),
        "G": ("G", n, m, "d(qdr)/dx, the reference velocity's sensitivity to the measured tasks"),
        "tau": ("tau", n, 1, "joint torques [Nm]"),
    }
    dM_all = ca.horzcat(*msx.dM)
    nle = msx.nle  # a spatial model has the recursion's own C qd + g
    if nle is None:
        nle = ca.mtimes(msx.C, S["qd"]) + msx.g
        Minv_rhs = ca.solve(msx.M, S["tau"] - ca.mtimes(msx.C, S["qd"]) - msx.g)
    else:
        Minv_rhs = ca.solve(msx.M, S["tau"] - nle)
    options = msx.function_options
    table = [
        ("M", "inertia matrix M(q)", ["q", "theta_d"], [("M", msx.M, "inertia matrix [kg m^2]")]),
        ("C", "Coriolis/centripetal matrix C(q, qd), Christoffel form", ["q", "qd", "theta_d"],
         [("C", msx.C, "Christoffel-form C [kg m^2/s]")]),
        ("g", "gravity torque vector g(q)", ["q", "theta_d"], [("g", msx.g, "gravity torques [Nm]")]),
        ("nle", "nonlinear effects C(q, qd) qd + g(q)", ["q", "qd", "theta_d"],
         [("nle", nle, "C qd + g [Nm]")]),
        ("fd", "forward dynamics qdd = M^-1 (tau - C qd - g)", ["q", "qd", "tau", "theta_d"],
         [("qdd", Minv_rhs, "joint accelerations [rad/s^2]")]),
        ("Yd", "regressor: Yd theta_d = M qdd + C qd + g", ["q", "qd", "qdd"],
         [("Yd", msx.Yd, "n x p_d")]),
        ("Ya", "filter regressor: Ya theta_d = M qd", ["q", "qd"], [("Ya", msx.Ya, "n x p_d")]),
        ("Yb", "filter regressor: Yb theta_d = -Mdot qd + C qd + g", ["q", "qd"],
         [("Yb", msx.Yb, "n x p_d")]),
        ("Ydr", "Slotine-Li regressor: Ydr theta_d = M qddr + C(q, qd) qdr + g", ["q", "qd", "qdr", "qddr"],
         [("Ydr", msx.Ydr, "n x p_d")]),
        ("dM", "slices dM/dtheta_d,i, stacked side by side", ["q"],
         [("dM", dM_all, "n x (n p_d): [dM/dtheta_d1 ... dM/dtheta_dp]")]),
        ("x", "task values x = (x_1, ..., x_T)", ["q", "theta_kb"], [("x", msx.x, "stacked task values")]),
        ("J", "task Jacobians J(q, theta_k), stacked", ["q", "theta_k"], [("J", msx.J, "m x n")]),
        ("Yk", "kinematic regressor: Yk theta_k = J qd", ["q", "qd"], [("Yk", msx.Yk, "m x p_k")]),
        ("Ybar", "coupling regressor: Ybar theta_dk = M G Yk theta_k", ["q", "qd", "G"],
         [("Ybar", msx.ybar(S_ybar["q"], S_ybar["qd"], S_ybar["G"]), "n x p_dk")]),
        ("theta_dk", "coupling parameters theta_dk(theta_d, theta_k)", ["theta_d", "theta_k"],
         [("theta_dk", msx.theta_dk(S["theta_d"], S["theta_k"]), "p_dk")]),
    ]
    specs = []
    for quantity, doc, ins, outs in table:
        syms = S_ybar if quantity == "Ybar" else S
        f = ca.Function(f"{name}_{quantity}{suffix}", [syms[k] for k in ins], [ca.densify(o[1]) for o in outs],
                        ins, [o[0] for o in outs], {} if quantity == "Ybar" else options)
        inputs = tuple(I[k] for k in ins)
        outputs = tuple((o[0], f.size1_out(i), f.size2_out(i), o[2]) for i, o in enumerate(outs))
        specs.append(FunctionSpec(quantity, doc, inputs, outputs, f))
    return specs

"""CasADi Functions of one robot's model, built from the SymPy derivation.

Every Function has named inputs and outputs; matrices are dense and column-major.
``model_functions(model)`` returns them in a fixed order with a record per function
for the manifest.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import sympy as sp

from .lower import Lowering
from .model import Model


@dataclass(frozen=True)
class FunctionSpec:
    quantity: str
    doc: str
    inputs: tuple      # ((name, rows, cols, doc), ...)
    outputs: tuple
    function: ca.Function


def _sx(name, k):
    return ca.SX.sym(name, k)


def build_symbols(model: Model):
    n, m = model.n, model.m
    return {
        "q": _sx("q", n), "qd": _sx("qd", n), "qdd": _sx("qdd", n),
        "qdr": _sx("qdr", n), "qddr": _sx("qddr", n), "tau": _sx("tau", n),
        "theta_d": _sx("theta_d", len(model.theta_d)),
        "theta_k": _sx("theta_k", len(model.theta_k)),
        "theta_kb": _sx("theta_kb", len(model.kin_base)),
        "G": ca.SX.sym("G", n, m),
    }


def _env(model: Model, S: dict) -> dict:
    env = {}
    for i in range(model.n):
        env[model.q[i]] = S["q"][i]
        env[model.qd[i]] = S["qd"][i]
        env[model.qdd[i]] = S["qdd"][i]
        env[model.qdr[i]] = S["qdr"][i]
        env[model.qddr[i]] = S["qddr"][i]
    for i, p in enumerate(model.theta_d):
        env[p.symbol] = S["theta_d"][i]
    for i, p in enumerate(model.theta_k):
        env[p.symbol] = S["theta_k"][i]
    for i, p in enumerate(model.kin_base):
        env[p.symbol] = S["theta_kb"][i]
    return env


class ModelSX:
    """The model's quantities as SX expressions over the symbols of ``build_symbols``."""

    def __init__(self, model: Model):
        self.model = model
        self.S = build_symbols(model)
        low = Lowering(_env(model, self.S))
        n = model.n
        (self.M, self.C, self.g, self.Yd, self.Ya, self.Yb, self.Ydr) = low.lower_many(
            [model.M, model.C, model.g, model.Yd, model.Ya, model.Yb, model.Ydr])
        self.dM = Lowering(_env(model, self.S)).lower_many(model.dM)
        kin = Lowering(_env(model, self.S))
        x = sp.Matrix.vstack(*[t.x for t in model.tasks])
        self.x, self.J, self.Yk = kin.lower_many([x, model.J, model.Yk])
        self.n = n

    def ybar(self, q, qd, G):
        """Ybar_dr(q, qd, G): column c = dM_i G Yk e_j for any (i, j) merged into entry c.

        The merged pairs have identical columns, and theta_dk,c already sums their
        products theta_d,i theta_k,j, so the column is one copy."""
        dM = ca.Function("dM", [self.S["q"]], self.dM)(q)
        if not isinstance(dM, (list, tuple)):
            dM = [dM]
        Yk = ca.Function("Yk", [self.S["q"], self.S["qd"]], [self.Yk])(q, qd)
        cols = []
        for entry in self.model.coupling:
            i, j = entry.pairs[0]
            cols.append(ca.mtimes(dM[i], ca.mtimes(G, Yk[:, j])))
        return ca.densify(ca.horzcat(*cols))

    def theta_dk(self, theta_d, theta_k):
        vals = []
        for entry in self.model.coupling:
            v = 0
            for i, j in entry.pairs:
                v = v + theta_d[i] * theta_k[j]
            vals.append(v)
        return ca.vertcat(*vals)


def model_functions(model: Model, msx: ModelSX | None = None, suffix: str = "") -> list[FunctionSpec]:
    if msx is None:
        if getattr(model.robot, "spatial", False):
            from .spatial import SpatialSX
            msx = SpatialSX(model)
        else:
            msx = ModelSX(model)
    S = msx.S
    S_ybar = getattr(msx, "S_ybar", S)  # a spatial model evaluates Ybar as an MX graph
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
    nle = getattr(msx, "nle", None)  # a spatial model has the recursion's own C qd + g
    if nle is None:
        nle = ca.mtimes(msx.C, S["qd"]) + msx.g
        Minv_rhs = ca.solve(msx.M, S["tau"] - ca.mtimes(msx.C, S["qd"]) - msx.g)
    else:
        Minv_rhs = ca.solve(msx.M, S["tau"] - nle)
    options = getattr(msx, "function_options", {})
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

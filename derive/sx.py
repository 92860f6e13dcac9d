"""The planar model's quantities as CasADi SX expressions (:class:`ModelSX`), and the SX
symbols every model Function takes (``build_symbols``), shared with the spatial model."""
from __future__ import annotations

import casadi as ca
import sympy as sp

from .lower import Lowering


def _sx(name, k):
    return ca.SX.sym(name, k)


def build_symbols(model: "Model"):
    n, m = model.n, model.m
    return {
        "q": _sx("q", n), "qd": _sx("qd", n), "qdd": _sx("qdd", n),
        "qdr": _sx("qdr", n), "qddr": _sx("qddr", n), "tau": _sx("tau", n),
        "theta_d": _sx("theta_d", len(model.theta_d)),
        "theta_k": _sx("theta_k", len(model.theta_k)),
        "theta_kb": _sx("theta_kb", len(model.kin_base)),
        "G": ca.SX.sym("G", n, m),
    }


def _env(model: "Model", S: dict) -> dict:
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
    """The model's quantities as SX expressions over the symbols of ``build_symbols``.

    The interface every model's SX form has (:class:`derive.spatial.SpatialSX` too): the
    symbols ``S``, the expressions ``M C g Yd Ya Yb Ydr dM x J Yk``, ``ybar`` and ``theta_dk``;
    ``nle`` (C qd + g, None: formed from C and g), ``S_ybar`` (the symbols Ybar takes) and
    ``function_options`` (of the CasADi Functions)."""

    nle = None
    function_options: dict = {}

    def __init__(self, model: Model):
        self.model = model
        self.S = self.S_ybar = build_symbols(model)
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

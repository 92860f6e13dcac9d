"""The two forms of a controller step's code, as strategies: ``Unrolled`` and ``Structured``.

``ramgen/control/step.py`` composes a step from its pieces once; the code object it is given
supplies every operation whose form differs between the two, each in its own order of
operations (the serialized steps are built from exactly these expressions):

* ``Unrolled`` (the default below five joints): one SX graph with the model Functions
  inlined, straight-line code after CSE -- the fastest form for small arms;
* ``Structured`` (the default from five joints and for spatial robots, ``structured_code``):
  an MX graph whose nodes are calls of the generated model Functions (each one straight-line
  SX code, emitted once; cos q and sin q computed once for all of them), the priority
  resolution with G, J, theta_k's rate and the exact derivative qddr0 as one SX Function,
  and the law's linear algebra (the BGF gain propagation, the coupling products dM_i G Y_k,
  the torque sums) as matrix operations, which the C code generator emits as loops: code
  size grows with the kinds of operations, not with p_d^2;
* ``Folded`` (the structured default law's): ``Structured`` with the fused forms that the
  exactly integrated filters allow (the filtered regressor's switch on scalars, theta_dk's
  step accumulated onto its decay, the staircase product of the regressor filter, no
  transposed copy of Y_dr).

Both forms compute the same step (equal to round-off; tests/test_structured.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import casadi as ca

from ramgen.model.loader import GeneratedModel
from ramgen.control.adaptation import filtered_regressor
from ramgen.control.priority import sym_inv
from ramgen.control.resolution import INFO, Reference, filter_rate, weighted_by_mu
from ramgen.control.structured import (bgf_factor, coupling_grid, coupling_regressor, grid_coupling,
                                       regressor_staircase, staircase_product, sumsqr, trig_inputs)

STRUCTURED_FROM_N = 5


def structured_code(gm: GeneratedModel) -> bool:
    """Whether a robot's controller steps are built structured: from five joints on, or for
    any spatial robot, where the unrolled step outgrows the cache and the compiler (a 7-link
    planar chain: 2.2 MB of C, 88 k operations)."""
    return gm.n >= STRUCTURED_FROM_N or "urdf" in gm.manifest


@dataclass
class KinematicRate:
    """theta_k's rate as the step assembles it, before its code orders the operations:

        gain (weigh(sum_i w_i terms_i) - prediction),   w_1 = 1, w_i = mu_i (lower levels)

    with ``weigh`` the scaling of a tracking term (a function: each use its own product),
    ``prediction`` the prediction-error term (None: none) and ``gain`` P_k (None: the gain is
    in the terms, C-H's Gamma_k)."""
    terms: list
    weigh: Callable
    prediction: object = None
    gain: object = None


@dataclass
class Coupling:
    """The coupling regressor Ybar_dr(q, qd, G) as the step uses it: Ybar theta_dk, Ybar^T s_q,
    |Ybar|_F^2 (None unless asked) and theta_dk's step (c, base) -> base + c Ybar^T s_q."""
    torque: object
    grad: object
    nrm2: object
    step: Callable


def _no_coupling(X, n: int, norm: bool) -> Coupling:
    """No coupling parameters (theta_k empty: a stack of known tasks only, joint tasks say):
    Ybar is n x 0, its products zero."""
    return Coupling(X.zeros(n, 1), X.zeros(0, 1), X(0) if norm else None, lambda c, base: base)


def _from_regressor(Ybar, th_dk, s_q, norm: bool) -> Coupling:
    """The coupling products from Ybar itself."""
    nrm2 = ca.sumsqr(Ybar) if norm else None
    grad = ca.mtimes(Ybar.T, s_q)
    return Coupling(ca.mtimes(Ybar, th_dk), grad, nrm2, lambda c, base: base + c * grad)


class _PlainFilter:
    """The filtered regressor W_d = lambda_f (Y_a - W1n) + W2, W1n = W1 (Y_a before the first
    step), and W1's next value from a filter step ``lowpass(W1n, Y_a)``."""

    def __init__(self, Ya, W1, W2, started, lam_f):
        self.Ya = Ya
        self.W1n = ca.if_else(started > 0, W1, Ya)
        self.W_d = filtered_regressor(Ya, self.W1n, W2, lam_f)

    def next(self, lowpass):
        return lowpass(self.W1n, self.Ya)


class _FoldedFilter:
    """W_d as W2 + (lambda_f st) (Y_a - W1), st = 0 before the first step (the switch on
    scalars: an if_else would be pushed into the matrices), and W1's next value of the exact
    filter a W1n + (1 - a) Y_a as Y_a - (a st) (Y_a - W1)."""

    def __init__(self, Ya, W1, W2, started, lam_f):
        self.Ya = Ya
        self.st = started > 0     # 0 or 1 as a number
        self.dY = Ya - W1
        self.W_d = W2 + (lam_f * self.st) * self.dY

    def next(self, lowpass):
        return self.Ya - (lowpass.a * self.st) * self.dY


class Unrolled:
    """The unrolled step's operations (module docstring)."""

    X = ca.SX

    def __init__(self, gm: GeneratedModel):
        self.gm = gm

    def call(self, f: ca.Function, *args):
        """f(*args): a model Function of q, inlined."""
        return f(*args)

    def resolution_gains(self, GL, zg, g):
        """The gains the resolution is built over: the step's own."""
        return zg, g

    @staticmethod
    def sumsqr(x):
        return ca.sumsqr(x)

    @staticmethod
    def transposed_times(Y, K, x):
        """Y^T K x."""
        return ca.mtimes([Y.T, K, x])

    def gradient(self, P, Y, s, W, R, e, free):
        """P (free Y^T s - W^T R e): a gradient law with its prediction-error term."""
        return ca.mtimes(P, free * ca.mtimes(Y.T, s) - ca.mtimes([W.T, R, e]))

    def regressor_filter(self, Ya, W1, W2, started, lam_f):
        return _PlainFilter(Ya, W1, W2, started, lam_f)

    def staircase(self):
        """The regressor filter's staircase for P_d's BGF product (None: the full product)."""
        return None

    def coupling(self, q, qd, Yk, G, th_dk, s_q, norm: bool = True) -> Coupling:
        """The coupling products of Ybar_dr(q, qd, G), the generated Function."""
        if not self.gm.manifest["coupling"]:
            return _no_coupling(self.X, self.gm.n, norm)
        return _from_regressor(self.gm.f("Ybar")(q, qd, G), th_dk, s_q, norm)

    def coupling_update(self, cpl: Coupling, decayed, c_free, h, den):
        """theta_dk's exact-leakage step decayed + h c_free Ybar^T s_q / den."""
        return decayed + h * (c_free * cpl.grad) / den

    def coupling_grid(self):
        """The coupling grid the projection and the products use (None: none)."""
        return None

    def bgf_period(self, P, W, R, c, lam, h, first=None):
        """The exact information-form BGF period P' = (P - PW S^-1 PW^T)/c, PW = P W^T,
        S = (c/h) R^-1 + W PW, symmetrized."""
        PW = ca.mtimes(P, W.T)
        inner = (c / h) * sym_inv(R) + ca.mtimes(W, PW)
        Pn = (P - ca.mtimes([PW, sym_inv(inner), PW.T])) / c
        return (Pn + Pn.T) / 2

    def resolve(self, ref: Reference, zg, point, qd, xd_ddot, rate: KinematicRate, v_f, T_v):
        """(qdr, G, info, J, theta_k's rate, qddr0, v_f's rate) at ``point`` = (q, theta_k, x,
        xd, xd_dot, v_f as a column): the resolution one SX Function, inlined; theta_k's rate
        from its mu-weighted tracking terms; qddr0 a second Function, inlined."""
        gm = self.gm
        fres = ca.Function(f"{ref.name}_resolution", ref.args + [ref.zg], ref.outputs())
        qdr, G, *info = fres(*point, zg)
        info = dict(zip(INFO, info))
        q, th_k, x, xd, xd_dot, _ = point
        J = gm.f("J")(q, th_k)
        track = weighted_by_mu(rate.terms, info["mu"])
        th_k_rate = rate.weigh(track)
        if rate.prediction is not None:
            th_k_rate = th_k_rate - rate.prediction
        if rate.gain is not None:
            th_k_rate = ca.mtimes(rate.gain, th_k_rate)
        v_f_rate = filter_rate(info["v_target"], v_f, T_v) if ref.filtered else self.X.zeros(*v_f.shape)
        n, m = gm.n, gm.m
        dirs = [ca.SX.sym("dq", n), ca.SX.sym("dth", th_k.size1()), ca.SX.sym("dxd", m), ca.SX.sym("dxdd", m),
                ca.SX.sym("dvf", n * ref.nl)]
        fdd = ca.Function(f"{ref.name}_qddr0", ref.args + [ref.zg] + dirs, [ref.derivative(dirs)])
        qddr0 = fdd(*point, zg, qd, th_k_rate, xd_dot, xd_ddot, ca.vec(v_f_rate))
        return qdr, G, info, J, th_k_rate, qddr0, v_f_rate


class Structured(Unrolled):
    """The structured step's operations (module docstring).  ``q``: the step's joint angles,
    whose cos and sin every model Function of q then reads (None: the Functions as they are)."""

    X = ca.MX

    def __init__(self, gm: GeneratedModel, q=None):
        super().__init__(gm)
        self.trig = None if q is None else (ca.cos(q), ca.sin(q))
        self.replayed = {}

    def call(self, f: ca.Function, *args):
        """f(*args) with the step's cos q and sin q (``trig_inputs``: one replay per Function
        however often the step calls it)."""
        if self.trig is None:
            return f(*args)
        if f.name() not in self.replayed:
            self.replayed[f.name()] = trig_inputs(f)
        return self.replayed[f.name()](*args, *self.trig)

    def resolution_gains(self, GL, zg, g):
        """The resolution is an SX Function of its own, over SX gains."""
        zg_sx = ca.SX.sym("gains", GL.size)
        return zg_sx, GL.unpack(zg_sx)

    @staticmethod
    def sumsqr(x):
        return sumsqr(x)

    @staticmethod
    def transposed_times(Y, K, x):
        """Y^T K x as ((K x)^T Y)^T, a row vector times Y (no transposed copy of Y)."""
        return ca.mtimes(ca.mtimes(K, x).T, Y).T

    def coupling(self, q, qd, Yk, G, th_dk, s_q, norm: bool = True) -> Coupling:
        """On a coupling grid without forming Ybar (``grid_coupling``), else from Ybar built
        of the dM slices (``coupling_regressor``)."""
        if not self.gm.manifest["coupling"]:
            return _no_coupling(self.X, self.gm.n, norm)
        grid = self.coupling_grid()
        if grid is None:
            return _from_regressor(coupling_regressor(self.gm, q, Yk, G, self.call), th_dk, s_q, norm)
        return Coupling(*grid_coupling(self.gm, grid, q, Yk, G, th_dk, s_q, norm, self.call))

    def coupling_grid(self):
        return coupling_grid(self.gm)

    def bgf_period(self, P, W, R, c, lam, h, first=None):
        """The same period as P' = P/c - B B^T with B = PW L^-T / sqrt(c), S = L L^T (Cholesky,
        an SX Function of R and W PW): B B^T is symmetric bit for bit (each entry's products
        and their order are those of its mirror), so a symmetric P stays symmetric exactly,
        with no pass that symmetrizes it (P(0) is: the C API's init symmetrizes what it is
        given).  1/c and 1/sqrt(c) as exponentials: multiplications, not divisions."""
        PW = staircase_product(P, W, first)
        LiT = bgf_factor(R.size1())(R, ca.mtimes(W, PW), c / h)
        B = ca.mtimes(PW, ca.exp(lam * h / 2) * LiT)
        return ca.mac(-B, B.T, P * ca.exp(lam * h))

    def resolve(self, ref: Reference, zg, point, qd, xd_ddot, rate: KinematicRate, v_f, T_v):
        """One SX Function: qdr, G, the diagnostics, J, theta_k's rate and qddr0, the
        resolution evaluated once for itself and its derivative; theta_k's rate from the
        products gain [terms] (without a gain: the terms) and mu."""
        n, m = self.gm.n, self.gm.m
        q, th_k = point[0], point[1]
        sqd, sxddd = ca.SX.sym("qd", n), ca.SX.sym("xddd", m)
        sR = ca.SX.sym("rate_terms", th_k.size1(), len(rate.terms))
        th_rate = weighted_by_mu([sR[:, i] for i in range(len(rate.terms))], ref.info["mu"])
        vf_rate = filter_rate(ref.info["v_target"], ref.v_filters(), ref.g["T_v"]) if ref.filtered \
            else ca.SX.zeros(n, ref.nl)
        qddr0 = ref.derivative([sqd, th_rate, ref.xd_dot, sxddd, ca.vec(vf_rate)])
        fres = ca.Function(f"{ref.name}_resolution", ref.args + [ref.zg, sqd, sxddd, sR],
                           ref.outputs() + [ref.info["J"], th_rate, qddr0])
        cols = [rate.weigh(rate.terms[0]) - rate.prediction if rate.prediction is not None
                else rate.weigh(rate.terms[0])] + [rate.weigh(t) for t in rate.terms[1:]]
        R = ca.mtimes(rate.gain, ca.horzcat(*cols)) if rate.gain is not None else ca.horzcat(*cols)
        qdr, G, *info, J, th_k_rate, qddr0 = self.call(fres, *point, zg, qd, xd_ddot, R)
        info = dict(zip(INFO, info))
        v_f_rate = filter_rate(info["v_target"], v_f, T_v) if ref.filtered else self.X.zeros(*v_f.shape)
        return qdr, G, info, J, th_k_rate, qddr0, v_f_rate


class Folded(Structured):
    """The structured default law's operations: the fused forms its exactly integrated filters
    allow (module docstring).  (The paper law's structured step keeps the plain forms.)"""

    def gradient(self, P, Y, s, W, R, e, free):
        """Y^T v as (v^T Y)^T: no transposed copy of Y."""
        return ca.mtimes(P, (free * ca.mtimes(s.T, Y) - ca.mtimes(ca.mtimes(R, e).T, W)).T)

    def regressor_filter(self, Ya, W1, W2, started, lam_f):
        return _FoldedFilter(Ya, W1, W2, started, lam_f)

    def staircase(self):
        return regressor_staircase(self.gm)

    def coupling_update(self, cpl: Coupling, decayed, c_free, h, den):
        """The step accumulated onto the decayed estimate, its factor c_free h / den applied
        to the small factor."""
        return cpl.step(c_free * h / den, decayed)

"""Minimal dynamic parameters of planar chains: the exact reduction of the Appendix-2
regressor (derive/dynamics.py) keeps as many entries as the regressor's numerical rank.

The rank is measured independently of the exact column formulas: the Appendix-2 energy
(the kinetic-energy terms theta Omega_a Omega_b cos(phi_b + d - phi_a), the diagonal and
gravity terms) is written in CasADi, the Lagrange equations formed by automatic
differentiation, the regressor d tau / d theta stacked over random float states, and its
singular values above 1e-10 of the largest counted.  Chains n = 2..9 with a bent tool,
with and without in-plane gravity; the paper's arm keeps its Appendix-2 list by default.

(Appendix 2's uncertainty model has the link lengths uncertain and the centres of mass
on the link axes, so its rank differs from that of Pinocchio's standard 10-parameter
regressor with known geometry: planar4 has 14 here, 12 there.)
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ramgen.derive.dynamics import _kinetic_terms, base_parameter_reduction, bodies, gravity_spec, physical_symbols
from ramgen.derive.functions import model_functions
from ramgen.derive.model import derive_model
from ramgen.describe.load import load_robot
from ramgen.describe.planar import robot_from_dict

ROOT = Path(__file__).resolve().parent.parent


def chain(n: int, gravity=(1.5, -9.0), tool=True) -> dict:
    links = [{"mass": 4.0 - 0.3 * i, "inertia": 0.1 / (i + 1), "length": 0.4 - 0.02 * i, "com": 0.18 - 0.01 * i}
             for i in range(n)]
    data = {"robot": {"name": f"chain{n}", "gravity": list(gravity)}, "links": links,
            "tasks": [{"name": "x1", "kind": "tip_position"}]}
    if tool:
        data["tool"] = {"mass": 0.5, "inertia": 0.004, "length": 0.15, "com": 0.06, "deflection_deg": -20.0}
    return data


def appendix2_regressor(robot) -> ca.Function:
    """Y(q, qd, qdd) of the Appendix-2 parameters by automatic differentiation of T and U."""
    n = robot.n
    phys = physical_symbols(robot)
    offsets = [float(b.offset) for b in bodies(robot, phys)]
    cross = _kinetic_terms(n)
    grav = gravity_spec(robot, offsets)
    p = n + len(cross) + len(grav)
    q, qd, qdd, th = (ca.SX.sym(s, k) for s, k in (("q", n), ("qd", n), ("qdd", n), ("th", p)))
    phi = ca.cumsum(q)
    Om = ca.cumsum(qd)
    T = sum(0.5 * (th[i] - (th[i + 1] if i + 1 < n else 0)) * Om[i] ** 2 for i in range(n))
    for c, (_, a, b, (what, j)) in enumerate(cross):
        T += th[n + c] * Om[a] * Om[b] * ca.cos(phi[b] + (offsets[j] if what == "com" else 0.0) - phi[a])
    gx, gy = robot.gravity
    U = sum(-th[n + len(cross) + t] * (gx * ca.cos(phi[i] + float(off)) + gy * ca.sin(phi[i] + float(off)))
            for t, (i, off) in enumerate(grav)) if grav else 0
    dTdqd = ca.gradient(T, qd)
    tau = ca.jtimes(dTdqd, q, qd) + ca.jtimes(dTdqd, qd, qdd) - ca.gradient(T, q)
    if grav:
        tau += ca.gradient(U, q)
    return ca.Function("Y", [q, qd, qdd], [ca.jacobian(tau, th)])


def numerical_rank(robot, seed=11) -> int:
    Y = appendix2_regressor(robot)
    rng = np.random.default_rng(seed)
    k = Y.size2_out(0) // robot.n + 6
    rows = [np.asarray(Y(*(rng.uniform(-2, 2, robot.n) for _ in range(3)))) for _ in range(k)]
    s = np.linalg.svd(np.vstack(rows), compute_uv=False)
    return int((s > s[0] * 1e-10).sum())


@pytest.mark.parametrize("n", range(2, 10))
@pytest.mark.parametrize("gravity", [(1.5, -9.0), (0.0, 0.0)], ids=["gravity", "no_gravity"])
def test_minimal_count_is_the_regressor_rank(n, gravity):
    robot = robot_from_dict(chain(n, gravity))
    red = base_parameter_reduction(robot)
    assert red.rank == numerical_rank(robot)
    appendix2 = n + n * (n - 1) * (n + 1) // 6 + (2 * n - 1 if any(gravity) else 0)  # (n^3 + 17n - 6)/6 with gravity
    assert red.rank <= appendix2


def test_paper_arm_keeps_appendix2_and_minimal_is_selectable():
    paper = load_robot(ROOT / "robots" / "paper_arm.toml")
    assert paper.parameters == "appendix2"
    a2 = derive_model(paper)
    assert [p.name for p in a2.theta_d] == [f"theta_d{i}" for i in range(1, 8)]
    mini = derive_model(replace(paper, parameters="minimal"))
    assert len(mini.theta_d) == base_parameter_reduction(paper).rank == numerical_rank(paper)
    # both parameterizations give the same torques at the true parameters
    fa = {s.quantity: s.function for s in model_functions(a2)}
    fm = {s.quantity: s.function for s in model_functions(mini)}
    ta = np.array([p.value for p in a2.theta_d])
    tm = np.array([p.value for p in mini.theta_d])
    rng = np.random.default_rng(2)
    for _ in range(50):
        q, qd, qdd = (rng.uniform(-3, 3, 3) for _ in range(3))
        want = np.asarray(fa["Yd"](q, qd, qdd)) @ ta
        got = np.asarray(fm["Yd"](q, qd, qdd)) @ tm
        assert np.abs(got - want).max() <= 1e-10 * max(1.0, np.abs(want).max())
        np.testing.assert_allclose(np.asarray(fm["M"](q, tm)), np.asarray(fa["M"](q, ta)), rtol=1e-12, atol=1e-12)


def test_unknown_parameter_set_is_refused():
    from ramgen.describe.planar import DescriptionError
    bad = chain(3)
    bad["robot"]["parameters"] = "lagrangian"
    with pytest.raises(DescriptionError, match="robot.parameters"):
        robot_from_dict(bad, "x.toml")


def test_exact_evaluator_matches_floats():
    """Exact values of trigonometric polynomials at rational points of the unit circle."""
    import math
    from fractions import Fraction

    import sympy as sp

    from ramgen.derive.model import ExactEvaluator
    q1, q2, v = sp.symbols("q1 q2 v", real=True)
    t1, t2 = Fraction(1, 3), Fraction(-2, 7)
    cs = {q1: ((1 - t1 ** 2) / (1 + t1 ** 2), 2 * t1 / (1 + t1 ** 2)),
          q2: ((1 - t2 ** 2) / (1 + t2 ** 2), 2 * t2 / (1 + t2 ** 2))}
    a1, a2 = 4 * math.atan(float(t1)) / 2, 4 * math.atan(float(t2)) / 2  # q = 2 atan t
    expr = (sp.cos(2 * q1 - q2 + sp.pi / 2) * v ** 2 + sp.Float(0.25) * sp.sin(q1 + q2)
            - sp.Rational(3, 5) * sp.cos(q2 + sp.Float(0.5)))
    got = ExactEvaluator(cs, {v: Fraction(3, 2)})(expr)
    assert isinstance(got, Fraction)
    want = (math.cos(2 * a1 - a2 + math.pi / 2) * 2.25 + 0.25 * math.sin(a1 + a2) - 0.6 * math.cos(a2 + 0.5))
    assert abs(float(got) - want) < 1e-14

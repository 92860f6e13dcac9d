"""The plant's true parameters from physical values, without SymPy.

The manifest stores every derived parameter as a formula in the physical symbols of the
robot description (links: m1, I1, l1, lc1, ...; tool: me, Ie, le, lce, de; the
equivalent last link m3e, lc3e, I3e, delta3e of Appendix 2).  ``[plant.tool]`` in a
scenario gives the true tool where it differs from the robot file (mass, inertia,
length, com, deflection_deg); the plant's true theta_d and theta_kb then follow from
those formulas, evaluated here with a small arithmetic interpreter (+ - * / **, sin, cos,
atan2, sqrt).

The generated dynamics hold the equivalent link's COM angle delta_ne as a constant of
the robot file, so a tool that changes it (its mass, COM or deflection, on a bent tool)
is a different generated robot: such a scenario is refused in one line.  The tool's
inertia and length change only theta_d and theta_kb and are exact.
"""
from __future__ import annotations

import ast
import math
import operator

import numpy as np

TOOL_FIELDS = {"mass": "me", "inertia": "Ie", "length": "le", "com": "lce", "deflection_deg": "de"}
_BIN = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
        ast.Pow: operator.pow}
_FN = {"sin": math.sin, "cos": math.cos, "atan2": math.atan2, "sqrt": math.sqrt}
DELTA_RTOL = 1e-12


def evaluate(formula: str, values: dict) -> float:
    """A manifest formula at the given symbol values (only arithmetic and _FN)."""
    def ev(nd):
        if isinstance(nd, ast.Expression):
            return ev(nd.body)
        if isinstance(nd, ast.Constant) and isinstance(nd.value, (int, float)):
            return float(nd.value)
        if isinstance(nd, ast.Name):
            return values[nd.id]
        if isinstance(nd, ast.BinOp) and type(nd.op) in _BIN:
            return _BIN[type(nd.op)](ev(nd.left), ev(nd.right))
        if isinstance(nd, ast.UnaryOp) and isinstance(nd.op, (ast.USub, ast.UAdd)):
            v = ev(nd.operand)
            return -v if isinstance(nd.op, ast.USub) else v
        if isinstance(nd, ast.Call) and isinstance(nd.func, ast.Name) and nd.func.id in _FN and not nd.keywords:
            return _FN[nd.func.id](*[ev(a) for a in nd.args])
        raise ValueError(f"unsupported formula element {ast.dump(nd)[:60]}")
    return ev(ast.parse(formula, mode="eval"))


def physical_values(gm) -> dict:
    """Symbol -> value of the robot file the model was generated from (manifest)."""
    return dict(gm.manifest["physical_values"])


def derived(gm, vals: dict) -> dict:
    """Equivalent link, theta_d and theta_kb at the physical values ``vals``."""
    vals = dict(vals)
    eq = {}
    for key, e in gm.manifest.get("equivalent_link", {}).items():
        eq[f"{key}{gm.n}e"] = evaluate(e["formula"], vals)
    vals.update(eq)
    return {"equivalent_link": eq,
            "theta_d": np.array([evaluate(p["formula"], vals) for p in gm.manifest["theta_d"]]),
            "theta_kb": np.array([evaluate(p["formula"], vals) for p in gm.manifest["kin_base"]])}

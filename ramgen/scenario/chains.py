"""Planar chains of any length: robots/planar4.toml's pattern extended to n links.

The scaling benchmark, the gain check's tests and its README table use the same chains:
link i (0-based) of n has mass 4 - 3 i/n kg (3 decimals), inertia 0.1/(i + 1) kg m^2 (4), length
0.4 - 0.2 i/n m and COM 0.2 - 0.1 i/n m; a bent tool (0.5 kg, 0.15 m, -20 deg) on the last
link; in-plane gravity (1.5, -9.0) m/s^2; tasks: the tip position, and from n = 3 on the
squared distance joint n-1 -> tip as the subtask.  ``scale`` multiplies every mass and
inertia (links and tool), so a lighter or heavier arm of the same geometry.
"""
from __future__ import annotations

from ramgen.tasks import squared_distance, tip_position


def chain_name(n: int, scale: float = 1.0) -> str:
    return f"chain{n}" if scale == 1.0 else f"chain{n}_s{round(scale * 100):d}"


def chain_toml(n: int, scale: float = 1.0) -> str:
    """The robot file text of the n-link chain (masses and inertias times ``scale``)."""
    links = "".join(f"[[links]]\nmass = {scale * round(4.0 - 3.0 * i / n, 3):.6g}\n"
                    f"inertia = {scale * round(0.10 / (i + 1), 4):.6g}\n"
                    f"length = {0.40 - 0.2 * i / n:.3f}\ncom = {0.20 - 0.1 * i / n:.3f}\n\n" for i in range(n))
    return (f'[robot]\nname = "{chain_name(n, scale)}"\ndescription = "{n}-link planar chain"\n'
            f"gravity = [1.5, -9.0]\n\n{links}"
            f"[tool]\nmass = {scale * 0.5:.6g}\ninertia = {scale * 0.004:.6g}\nlength = 0.15\ncom = 0.06\n"
            "deflection_deg = -20.0\n\n"
            f'[[tasks]]\nname = "x1"\nkind = "{tip_position.NAME}"\n\n'
            + (f'[[tasks]]\nname = "x2"\nkind = "{squared_distance.NAME}"\nfrom = "joint{n - 1}"\nto = "tip"\n'
               if n >= 3 else ""))


def chain_scenario(gm, *, duration: float = 10.0, rate: float = 1000.0, amplitude: float = 0.15,
                   gains: dict | None = None) -> dict:
    """A figure-eight for the chain's tip (the paper's shape: x = c_x + A cos(0.2 pi t),
    y = c_y + A sin(0.4 pi t), starting where the tip is at q(0)), the subtask held at its
    initial value, a disturbance of the paper's kind on every joint (viscous, Coulomb, bias and
    a 1 Hz torque, halving joint by joint outward), 50 % theta_d and 120 % theta_k initial
    estimates.  ``gains`` (a [gains] table) is omitted by default: every gain is derived.
    Returns the scenario as a dict for ``scenario_from_dict``."""
    import numpy as np
    n = gm.n
    q0 = np.array(chain_pose(n))
    x0 = gm.eval("x", q0, gm.theta_kb)
    traj = [{"offset": float(x0[0]) - amplitude, "terms": [{"amplitude": amplitude, "frequency_hz": 0.1,
                                                             "phase_deg": 90.0}]},
            {"offset": float(x0[1]), "terms": [{"amplitude": amplitude, "frequency_hz": 0.2}]}]
    traj += [{"offset": float(v)} for v in x0[2:]]
    half = [0.5 ** i for i in range(n)]
    return {"scenario": {"robot": gm.name, "duration": duration, "rate": rate, "scheme": "ram", "law": "default"},
            "initial": {"q": [float(v) for v in q0], "qd": [0.0] * n},
            "plant": {"substep": 1e-4},
            "disturbance": {"viscous": [0.75 * f for f in half], "coulomb": [0.1 * f for f in half],
                            "bias": [0.5 * f for f in half], "amplitude": [2.0 * f for f in half],
                            "frequency_hz": 1.0},
            "trajectory": traj,
            "gains": dict(gains or {}),
            "estimates": {"theta_d_scale": 0.5, "theta_k": [float(v) for v in gm.theta_k * 1.2],
                          "theta_dk": "product", "D": [0.0] * n, "P_d": 2.5, "P_k": 1.5},
            "limits": {"tau_max": 1e4}}


def chain_pose(n: int) -> list:
    """The start pose of ``chain_scenario``: bent, away from the chain's singularities."""
    return [0.5] + [0.8] * (n - 1)

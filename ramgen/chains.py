"""Planar chains of any length: robots/planar4.toml's pattern extended to n links.

The scaling benchmark, the gain check's tests and its README table use the same chains:
link i (0-based) of n has mass 4 - 3 i/n kg (3 decimals), inertia 0.1/(i + 1) kg m^2 (4), length
0.4 - 0.2 i/n m and COM 0.2 - 0.1 i/n m; a bent tool (0.5 kg, 0.15 m, -20 deg) on the last
link; in-plane gravity (1.5, -9.0) m/s^2; tasks: the tip position, and from n = 3 on the
squared distance joint n-1 -> tip as the subtask.  ``scale`` multiplies every mass and
inertia (links and tool), so a lighter or heavier arm of the same geometry.
"""
from __future__ import annotations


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
            '[[tasks]]\nname = "x1"\nkind = "tip_position"\n\n'
            + (f'[[tasks]]\nname = "x2"\nkind = "squared_distance"\nfrom = "joint{n - 1}"\nto = "tip"\n'
               if n >= 3 else ""))

"""A generated robot's joint ranges and velocity limits, as its manifest carries them
(``urdf.ranges``: the URDF's ``<limit lower upper velocity>``; planar robots have none)."""
from __future__ import annotations

import numpy as np


def prismatic(gm) -> np.ndarray:
    """Per joint, whether it is prismatic (its q in metres, not radians): the manifest's
    ``urdf.ranges`` kind (planar robots, and manifests without it, are revolute)."""
    out = np.zeros(gm.n, dtype=bool)
    for i, lim in enumerate(gm.manifest.get("urdf", {}).get("ranges", [])):
        out[i] = lim.get("kind") == "prismatic"
    return out


def from_degrees(gm, values) -> np.ndarray:
    """q given in degrees for revolute joints, metres for prismatic ones, in radians / metres."""
    v = np.asarray(values, dtype=float)
    return np.where(prismatic(gm), v, np.radians(v))


def joint_ranges(gm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, velocity) per joint, -inf / inf / inf where the manifest gives none."""
    lo, hi, vel = np.full(gm.n, -np.inf), np.full(gm.n, np.inf), np.full(gm.n, np.inf)
    for i, lim in enumerate(gm.manifest.get("urdf", {}).get("ranges", [])):
        if lim.get("lower") is not None and lim.get("upper") is not None:
            lo[i], hi[i] = lim["lower"], lim["upper"]
        if lim.get("velocity") is not None:
            vel[i] = lim["velocity"]
    return lo, hi, vel

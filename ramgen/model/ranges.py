"""A generated robot's joint ranges and velocity limits, as its manifest carries them
(``urdf.ranges``: the URDF's ``<limit lower upper velocity>``; planar robots have none)."""
from __future__ import annotations

import numpy as np


def joint_ranges(gm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower, upper, velocity) per joint, -inf / inf / inf where the manifest gives none."""
    lo, hi, vel = np.full(gm.n, -np.inf), np.full(gm.n, np.inf), np.full(gm.n, np.inf)
    for i, lim in enumerate(gm.manifest.get("urdf", {}).get("ranges", [])):
        if lim.get("lower") is not None and lim.get("upper") is not None:
            lo[i], hi[i] = lim["lower"], lim["upper"]
        if lim.get("velocity") is not None:
            vel[i] = lim["velocity"]
    return lo, hi, vel

"""Whether a completed run is one a user can accept: the verdict beyond divergence.

A run that did not diverge still fails when

* its command sits at the actuator limits more than ``[limits] clip_fraction`` of the time
  (default 1 %; a period counts when any joint's command is at its limit): a controller
  chattering between its limits tracks by luck, and a real arm would not take it;
* its primary task error exceeds ``[limits] task_error`` (default 0.05 in the primary task's
  unit: 5 cm for a position, 0.05 rad for a joint) after the settling time, the first second
  (half the run when it is shorter);
* a joint leaves its position range or exceeds its velocity limit: the URDF's ``<limit lower
  upper velocity>`` (generated into manifest.json's ``urdf.ranges``), or ``[limits] q_min`` / ``q_max`` /
  ``qd_max`` where the scenario gives them (these override; planar robots have only these).

``health(r)`` gives ``{"ok", "problems", "margins"}`` for metrics.json: each problem says what,
when (the first time it happens) and by how much; the margins are the run's own numbers
against each limit (positive: inside), so a passing run shows how close it came.
The series are the stored ones (every ``save_every``-th period), as for every metric.
"""
from __future__ import annotations

import numpy as np

from ramgen.model.ranges import joint_ranges

CLIP_FRACTION = 0.01   # default [limits] clip_fraction [1]
TASK_ERROR = 0.05      # default [limits] task_error [primary task unit]
SETTLE_S = 1.0         # s before the task error is held to task_error (half the run if shorter)


def joint_limits(sc) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q_min, q_max, qd_max) per joint, inf where there is none: [limits] first, then the
    URDF's ranges and velocities from the manifest."""
    lo, hi, vel = joint_ranges(sc.model)
    given = sc.limits
    if given.get("q_min") is not None:
        lo = np.asarray(given["q_min"], float)
    if given.get("q_max") is not None:
        hi = np.asarray(given["q_max"], float)
    if given.get("qd_max") is not None:
        vel = np.asarray(given["qd_max"], float)
    return lo, hi, vel


def settle_time(sc) -> float:
    return min(SETTLE_S, sc.duration / 2)


def _first(t, mask) -> float:
    return float(t[int(np.argmax(mask))])


def health(r) -> dict:
    """The verdict of the module docstring on a completed run (a diverged run: its own)."""
    sc, gm = r.scenario, r.scenario.model
    lim = sc.limits
    clip_max = lim.get("clip_fraction", CLIP_FRACTION)
    err_max = lim.get("task_error", TASK_ERROR)
    problems, margins = [], {}
    ok = np.isfinite(r.tau).all(axis=1) & np.isfinite(r.q).all(axis=1) & np.isfinite(r.qd).all(axis=1)
    t = r.t[ok]
    # clipping
    if sc.tau_limit is not None and ok.any():
        at = np.abs(r.tau[ok]) >= sc.tau_limit_vector
        clipped = at.any(axis=1)
        frac = float(np.mean(clipped))
        margins["clipped_fraction"] = frac
        margins["clipped_fraction_per_joint"] = np.mean(at, axis=0).tolist()
        margins["clip_fraction_limit"] = clip_max
        if frac > clip_max:
            worst = int(np.argmax(np.mean(at, axis=0)))
            problems.append({"what": "clipped", "t_s": _first(t, clipped),
                             "detail": f"the command is at its torque limits {100 * frac:.1f} % of the time "
                                       f"(limit {100 * clip_max:g} %, [limits] clip_fraction; joint {worst + 1} "
                                       f"the most, {100 * np.mean(at[:, worst]):.1f} %)"})
    # primary task error after settling
    m1 = gm.level_rows()[0]
    late = ok & (r.t >= settle_time(sc))
    if late.any():
        e = np.linalg.norm(r.x[late, :m1] - r.xd[late, :m1], axis=1)
        emax = float(np.max(e))
        margins["primary_error_max"] = emax
        margins["primary_error_limit"] = err_max
        margins["settle_s"] = settle_time(sc)
        if emax > err_max:
            problems.append({"what": "task error", "t_s": _first(r.t[late], e > err_max),
                             "detail": f"the primary task error reaches {emax:.3g} after {settle_time(sc):g} s "
                                       f"(limit {err_max:g}, [limits] task_error)"})
    # joint position and velocity limits
    lo, hi, vel = joint_limits(sc)
    if r.q.shape[1] != gm.n:       # a run that recorded no joint states (a sweep's): not judged
        margins["joint_ranges"] = "not recorded"
    elif ok.any():
        q, qd = r.q[ok], r.qd[ok]
        room = np.minimum(q - lo, hi - q)          # > 0 inside the range
        margins["q_room_min"] = [float(v) if np.isfinite(v) else None for v in room.min(axis=0)]
        out = room < 0
        if out.any():
            j = int(np.argmax(out.any(axis=0) * -room.min(axis=0)))
            problems.append({"what": "position limit", "t_s": _first(t, out.any(axis=1)),
                             "detail": f"joint {j + 1} leaves its range [{lo[j]:.4g}, {hi[j]:.4g}] by "
                                       f"{-room[:, j].min():.3g} (q_min/q_max of [limits] or the URDF)"})
        ratio = np.abs(qd) / vel
        margins["qd_ratio_max"] = [float(v) for v in ratio.max(axis=0)]
        fast = ratio > 1
        if fast.any():
            j = int(np.argmax(ratio.max(axis=0)))
            problems.append({"what": "velocity limit", "t_s": _first(t, fast.any(axis=1)),
                             "detail": f"joint {j + 1} reaches {ratio[:, j].max():.3g} x its velocity limit "
                                       f"{vel[j]:.4g} (qd_max of [limits] or the URDF)"})
    if r.diverged:
        problems = []   # its own verdict says it
    return {"ok": not problems and not r.diverged, "problems": sorted(problems, key=lambda p: p["t_s"]),
            "margins": margins}

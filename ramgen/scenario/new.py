"""``ramgen scenario new``: a complete, commented, runnable scenario for a generated robot.

* q(0): given, or the best of a fixed set of draws (seeded: the same file every time): the
  largest smallest singular value of the primary task's Jacobian, each joint at least 10 %
  of its range from its URDF limits, the score scaled down by min(1, room / (1/4 of the
  range)) for the joint nearest a limit (room its distance to that limit), so a joint is
  not started next to a limit where the conditioning is best (planar chains: angles in
  [-2, 2] rad, elbows bent at least 0.3 rad).  Measured: the family's rail arms
  (benchmarks/family.py) were started 3 cm from the end of a 0.3 m slide and left it by
  2-6 cm within 2 s;
* the desired rows start at x(q(0)) (computed from the model, written with their digits)
  and move by ``path``: ``circle`` (the primary task's first two rows on a circle, the
  others held), ``seam`` (the first row back and forth), ``hold`` (every row held); sizes by
  the row's unit (0.05 m, 0.2 rad), halved until the kinematic path stays within the gain
  check's reach tolerance of it;
* estimates by scale (theta_d 30 % low, theta_k 10 % off), every gain left to the designer,
  which the file says how to see (``ramgen check-gains``).
"""
from __future__ import annotations

import math
import tomllib

import numpy as np

from ramgen.errors import DescriptionError
from ramgen.model.loader import GeneratedModel, task_rows
from ramgen.model.ranges import joint_ranges, prismatic

PATHS = ("circle", "seam", "hold")
SIZE = {"m": 0.05, "rad": 0.2}   # amplitude of a moving row by its unit
FREQUENCY_HZ = 0.1
DRAWS = 400
SEED = 20261224
ROOM = 0.25   # of a joint's range: a q(0) closer to a limit scores less (limit_room)



def _metres(gm) -> str:
    """The q line's note of the prismatic joints, whose entries are metres."""
    pj = [str(j + 1) for j in range(gm.n) if prismatic(gm)[j]]
    return f"; m for joint{'s' if len(pj) > 1 else ''} {', '.join(pj)} (prismatic)" if pj else ""

def _limits(gm: GeneratedModel) -> tuple[np.ndarray, np.ndarray]:
    """The box q(0) is drawn from: the inner 80 % of each URDF range; [-pi, pi] for a URDF
    joint without one, [-2, 2] rad for a planar chain's."""
    lo, hi, _ = joint_ranges(gm)
    wide = math.pi if "urdf" in gm.manifest else 2.0
    finite = np.isfinite(lo) & np.isfinite(hi)
    lo, hi = np.where(finite, lo, -wide / 0.8), np.where(finite, hi, wide / 0.8)
    span = hi - lo
    return lo + 0.1 * span, hi - 0.1 * span


def limit_room(gm: GeneratedModel, q) -> float:
    """min(1, room / (ROOM x range)) over the joints with a finite URDF range: 1 while every
    such joint is at least ROOM of its range from both limits, falling linearly to 0 at a limit."""
    lo, hi, _ = joint_ranges(gm)
    finite = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    if not finite.any():
        return 1.0
    q = np.asarray(q, float)
    room = np.minimum(q - lo, hi - q)[finite] / (hi - lo)[finite]
    return float(np.clip(room.min() / ROOM, 0.0, 1.0))


def well_conditioned_q0(gm: GeneratedModel) -> np.ndarray:
    """The draw with the largest smallest singular value of J_1 times its ``limit_room``
    (module docstring)."""
    rng = np.random.default_rng(SEED)
    lo, hi = _limits(gm)
    m1 = gm.level_rows()[0]
    planar = "urdf" not in gm.manifest
    best, score = None, -1.0
    for _ in range(DRAWS):
        q = lo + (hi - lo) * rng.random(gm.n)
        if planar and np.any(np.abs(q[1:]) < 0.3):
            continue
        J = np.asarray(gm.f("J")(q, gm.theta_k))
        s = float(np.linalg.svd(J[:m1], compute_uv=False).min()) * limit_room(gm, q)
        if s > score:
            best, score = q, s
    return best


def _rows(gm, x0, path: str, scale: float) -> list[tuple[float, list]]:
    """(offset, [(amplitude, frequency, phase_deg)]) per row, starting at x0."""
    rows = task_rows(gm.tasks)
    m1 = gm.level_rows()[0]
    out = [(float(x0[i]), []) for i in range(len(rows))]
    moving = [i for i in range(m1) if rows[i].unit in SIZE]
    if path == "circle" and len(moving) >= 2:
        a, b = moving[:2]
        ra, rb = SIZE[rows[a].unit] * scale, SIZE[rows[b].unit] * scale
        out[a] = (float(x0[a]) - ra, [(ra, FREQUENCY_HZ, 90.0)])   # x0 + r (cos wt - 1)
        out[b] = (float(x0[b]), [(rb, FREQUENCY_HZ, 0.0)])         # x0 + r sin wt
    elif path in ("circle", "seam") and moving:
        a = moving[0]
        out[a] = (float(x0[a]), [(SIZE[rows[a].unit] * scale, FREQUENCY_HZ, 0.0)])
    return out


def scenario_text(gm: GeneratedModel, q0, path: str, scale: float, rate: float, duration: float) -> str:
    rows = task_rows(gm.tasks)
    q0 = np.round(np.asarray(q0, float), 6)   # as written: x(q0) from the digits in the file
    x0 = np.asarray(gm.eval("x", q0, gm.theta_kb)).ravel()
    lines = [f"# A scenario for {gm.name} written by `ramgen scenario new` (path: {path}).",
             "# Every gain is left to the designer: `ramgen check-gains --scenario THIS_FILE` shows",
             "# the values and each sampled loop's margin; give a gain under [gains] to fix it.",
             "[scenario]", f'robot = "{gm.name}"', f"duration = {duration!r}              # s",
             f"rate = {rate!r}                # control rate [Hz]", "",
             "[initial]",
             "q = [" + ", ".join(f"{v:.6f}" for v in q0) + "]   # rad" + _metres(gm), "",
             "# Desired rows: offset + sum of amplitude * sin(2 pi frequency_hz t + phase_deg), each",
             "# starting at x(q(0)):"]
    for r, (off, terms) in zip(rows, _rows(gm, x0, path, scale)):
        lines.append(f"[[trajectory]]   # {r.name}: {r.what} [{r.unit}], x(q0) = {x0[r.column]:.6g}")
        lines.append(f"offset = {off!r}")
        if terms:
            lines.append("terms = [" + ", ".join(
                f"{{ amplitude = {a!r}, frequency_hz = {f!r}, phase_deg = {p!r} }}" for a, f, p in terms) + "]")
    lines += ["",
              "# The controller starts from estimates off the robot file's values:",
              "[estimates]", "theta_d_scale = 0.7   # dynamic parameters 30 % low",
              *(["theta_k_scale = 1.1   # kinematic parameters (lengths, tool) 10 % off"] if len(gm.theta_k) else []),
              "", "# [disturbance], [sensing], [limits] (torque, clip_fraction, task_error, q_min, q_max, qd_max)",
              "# and [plant] (substep, engine) are optional: see docs/scenario.md.", ""]
    return "\n".join(lines)


def new_scenario(gm: GeneratedModel, q0=None, path: str = "circle", rate: float = 1000.0,
                 duration: float = 10.0) -> str:
    """The text of a scenario (module docstring), checked by loading it: its path reachable
    (sizes halved up to four times until it is) and its designed gains not refused."""
    from ramgen.control.gaincheck import REACH_TOL, check, path_error, path_samples, problems
    from ramgen.scenario.parse import scenario_from_dict
    if path not in PATHS:
        raise DescriptionError("ramgen scenario new", "--path", f"unknown path {path!r} (known: {', '.join(PATHS)})")
    if q0 is None:
        q0 = well_conditioned_q0(gm)
    elif len(q0) != gm.n:
        raise DescriptionError("ramgen scenario new", "--q0", f"must have {gm.n} entries, got {len(q0)}")
    scale, text = 1.0, ""
    for _ in range(5):
        text = scenario_text(gm, q0, path, scale, rate, duration)
        sc = scenario_from_dict(tomllib.loads(text), "<new scenario>", gm)
        P = path_samples(sc)
        if path_error(gm, P, sc)[0] <= REACH_TOL:
            refused, _ = problems(check(sc, P))
            if refused:
                raise DescriptionError("ramgen scenario new", "--rate", refused[0].message("the designed gains"))
            return text
        scale /= 2
    raise DescriptionError("ramgen scenario new", "--path", f"the {path} path is not reachable from q0 even at "
                           f"{scale * 2:g} of its size (give another --q0)")

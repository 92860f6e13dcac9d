"""Write scenarios/humanoid_weld.toml from the generated G1 upper body (robots/trees/g1_upper.toml).

    ramgen generate --out build/trees robots/trees/g1_upper.toml
    python examples/humanoid_weld/make_scenario.py --generated build/trees

Everything in the scenario that is a number of the robot is computed here, not typed in:

* q(0): the work piece (the left hand) in front of the chest at PIECE with the hand's axes
  the pelvis's, the torch tip at SEAM0 in the piece's axes with the torch axis at AXIS there,
  the waist upright; solved by least squares on the generated task map x(q) (the arms'
  self-motion taken closest to the middle of their joint ranges, then the rows exact).
* the desired rows: x(q(0)) then the seam's two legs (SEAM_LEGS, in the piece's axes).
* the estimates: theta_d(0) of a torch 30 % light with its centre of mass 30 % further out
  and every link 30 % light, evaluated from the manifest's base-parameter formulas on the
  robot file's bodies; theta_k(0) with the torch tip 30 % long, its axis 20 deg off and
  every other kinematic parameter 10 % off (the arms' offsets: the work piece's pose in the
  world is uncertain with them).
* the torque limits: the URDF's effort limits.

The singular window the script prints is that of the path solved with the waist upright
(sigma_3 = the smallest singular value of J3 N2, J3 the waist rows, N2 the null space of
levels 1-2): at the end of the first leg the right arm reaches out as far as it goes with
the waist upright, the torch can then only follow the seam by turning the waist, and the
waist's rows lose a direction in the null space of levels 1-2.
"""
from __future__ import annotations

import argparse
import ast
import math
import re
import sys
import xml.etree.ElementTree as ET
from fractions import Fraction
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.linalg import null_space
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import pin_arm                                         # noqa: E402  (Pinocchio's model of the same URDF)

from ramgen.describe.load import load_robot           # noqa: E402
from ramgen.describe.urdf import STD_NAMES            # noqa: E402
from ramgen.model.loader import load_model, task_rows  # noqa: E402
from ramgen.model.ranges import joint_ranges          # noqa: E402

ROBOT_FILE = ROOT / "robots" / "trees" / "g1_upper.toml"
PIECE = np.array([0.28, 0.05, 0.20])           # m, the left hand in the pelvis frame
SEAM0 = np.array([0.10, -0.08, 0.03])          # m, the torch tip in the piece's axes at t = 0
AXIS = np.array([0.0, 0.5, -math.sqrt(0.75)])  # the torch axis in the piece's axes (30 deg from its -z)
SEAM_LEGS = [(1.0, np.zeros(3)), (5.5, np.array([0.115, 0.0, 0.0])), (10.0, np.array([0.015, -0.10, 0.0]))]
HOLD = 1.0                                      # s at rest before the first leg
THETA_D_SCALE = 0.7                             # every link's inertial parameters 30 % low
TORCH = {"mass": 0.7, "com": 1.3, "inertia": 0.7}
THETA_K_ARM, THETA_K_TIP, AXIS_TILT_DEG = 1.1, 1.3, 20.0


def solve_q0(gm, robot, lo, hi):
    """q(0) (module docstring): the rows from Pinocchio's frames (the torch axis's sign with
    them), checked against the generated x(q) afterwards."""
    pm, pd, tip = pin_arm.urdf_model(robot, ROBOT_FILE.parent)
    hand, a = pm.getFrameId("left_rubber_hand"), np.array([float(v) for v in robot.tool.axis])
    torch = pm.getFrameId(robot.tool_link)
    mid = (lo + hi) / 2

    def res(qa, w):
        q = np.r_[0.0, 0.0, 0.0, qa]
        pin.forwardKinematics(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        L, T, R = pd.oMf[hand], pd.oMf[tip], pd.oMf[torch]
        return np.concatenate([L.translation - PIECE, pin.log3(L.rotation), L.rotation.T @ (T.translation - L.translation)
                               - SEAM0, L.rotation.T @ R.rotation @ a - AXIS, w * (qa - mid[3:])])

    rng = np.random.default_rng(3)
    best = None
    for _ in range(30):
        x0 = lo[3:] + (hi[3:] - lo[3:]) * (0.2 + 0.6 * rng.random(14))
        r = least_squares(res, x0, args=(0.03,), bounds=(0.9 * lo[3:], 0.9 * hi[3:]))
        r = least_squares(lambda qa: res(qa, 0.0)[:12], r.x, bounds=(0.9 * lo[3:], 0.9 * hi[3:]), xtol=1e-15,
                          ftol=1e-15, gtol=1e-15)
        if np.abs(r.fun).max() > 1e-9:
            continue
        q = np.r_[0.0, 0.0, 0.0, r.x]
        s = min(sigmas(gm, q))
        if best is None or s > best[0]:
            best = (s, q)
    return best[1]


def sigmas(gm, q):
    """sigma_min of J1, J2 N1 and J3 N2 at q (the true kinematic parameters)."""
    J = np.asarray(gm.f("J")(q, gm.theta_k))
    J1, J2, J3 = J[:5], J[5:11], J[11:14]
    s1 = np.linalg.svd(J1, compute_uv=False).min()
    s2 = np.linalg.svd(J2 @ null_space(J1), compute_uv=False).min()
    s3 = np.linalg.svd(J3 @ null_space(np.vstack([J1, J2])), compute_uv=False).min()
    return s1, s2, s3


def seam(t):
    """The torch tip's offset from SEAM0 at time t (rest to rest on each leg, as the scenario's
    points/times rows: a quintic from rest to rest)."""
    pts = [(0.0, np.zeros(3))] + SEAM_LEGS
    for (t0, p0), (t1, p1) in zip(pts[:-1], pts[1:]):
        if t <= t1:
            u = 0.0 if t1 == t0 else min(max((t - t0) / (t1 - t0), 0.0), 1.0)
            return p0 + (p1 - p0) * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
    return pts[-1][1]


def singular_window(gm, q0, eps, dt=0.05):
    """Follow the seam with the waist upright (least squares on x(q) from the last q, the
    smallest step): the times where sigma_3 < eps, and the smallest sigma_3."""
    fx = gm.f("x")
    x0 = np.asarray(fx(q0, gm.theta_kb)).ravel()
    q, inside, smallest = q0.copy(), [], (np.inf, 0.0)
    for t in np.arange(0.0, SEAM_LEGS[-1][0] + dt / 2, dt):
        want = x0[:11].copy()
        want[:3] += seam(t)
        prev = q[3:].copy()
        r = least_squares(lambda qa: np.r_[np.asarray(fx(np.r_[0, 0, 0, qa], gm.theta_kb)).ravel()[:11] - want,
                                           1e-3 * (qa - prev)], prev)
        q = np.r_[0.0, 0.0, 0.0, r.x]
        s3 = sigmas(gm, q)[2]
        smallest = min(smallest, (s3, t))
        if s3 < eps:
            inside.append(t)
    return inside, smallest


def estimates(gm, robot):
    """theta_d(0), theta_k(0) (module docstring)."""
    def bodies(text):
        path = ROBOT_FILE.with_name("_estimate.toml")
        path.write_text(text)
        try:
            return np.array([[float(v) for v in b] for b in load_robot(path).bodies])
        finally:
            path.unlink()
    text = ROBOT_FILE.read_text()
    tool = re.search(r"\[tool\][^\[]*", text).group(0)

    def with_tool(mass, com, inertia):
        t = tool
        t = re.sub(r"mass = [^#\n]*", f"mass = {mass!r} ", t, count=1)
        t = re.sub(r"com = \[[^\]]*\]", "com = [" + ", ".join(repr(c) for c in com) + "]", t, count=1)
        t = re.sub(r"inertia = \[[^\]]*\]", "inertia = [" + ", ".join(repr(c) for c in inertia) + "]", t, count=1)
        return text.replace(tool, t)
    m, c = float(robot.tool.mass), [float(v) for v in robot.tool.com]
    Ic = [float(robot.tool.inertia[i][j]) for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
    true = bodies(text)
    half = bodies(with_tool(m / 2, c, [v / 2 for v in Ic]))
    torch = 2 * (true - half)                       # the torch's own standard parameters (linear in m, m c, I)
    est_torch = bodies(with_tool(TORCH["mass"] * m, [TORCH["com"] * v for v in c],
                                 [TORCH["inertia"] * v for v in Ic])) - (true - torch)
    pi = THETA_D_SCALE * (true - torch) + est_torch

    def theta_d(P):
        vals = {f"{STD_NAMES[k]}{j + 1}": Fraction(P[j, k]) for j in range(P.shape[0]) for k in range(10)}
        return np.array([float(exact(p["formula"], vals)) for p in gm.manifest["theta_d"]])
    check = theta_d(true)
    assert np.abs(check - gm.theta_d).max() <= 1e-12 * max(1.0, np.abs(gm.theta_d).max()), "formulas vs manifest"
    th_d = theta_d(pi)
    th_k = []
    tilt = math.radians(AXIS_TILT_DEG)
    a = np.array([float(v) for v in robot.tool.axis])
    a_est = np.array([a[0] * math.cos(tilt) + a[2] * math.sin(tilt), a[1], -a[0] * math.sin(tilt) + a[2] * math.cos(tilt)])
    for p, v in zip(gm.manifest["theta_k"], gm.theta_k):
        f = p["formula"]
        if f in ("ax", "ay", "az"):
            th_k.append(float(a_est["xyz".index(f[1])]))
        elif re.search(r"\bt[xyz]\b", f):
            th_k.append(THETA_K_TIP * v)
        else:
            th_k.append(THETA_K_ARM * v)
    return th_d, np.array(th_k)


class _Exact(ast.NodeTransformer):
    """Integer literals as Fractions: the formulas' rationals overflow a float."""

    def visit_Constant(self, node):
        return ast.Call(ast.Name("Fraction", ast.Load()), [node], []) if isinstance(node.value, int) else node


def exact(formula: str, vals: dict) -> Fraction:
    """A manifest formula (sums of rational multiples of the standard parameters) in exact arithmetic."""
    tree = ast.fix_missing_locations(_Exact().visit(ast.parse(formula, mode="eval")))
    return eval(compile(tree, "<formula>", "eval"), {"__builtins__": {}, "Fraction": Fraction}, vals)


def efforts(robot):
    urdf = ET.parse(ROBOT_FILE.parent / robot.urdf).getroot()
    lim = {j.get("name"): float(j.find("limit").get("effort")) for j in urdf.iter("joint") if j.find("limit") is not None}
    return [lim[j.name] for j in robot.joints]


# eq. 69's kind on every joint: viscous and Coulomb friction, a bias and a 1 Hz torque, about
# 1-4 % of each joint's effort limit (waist 3, shoulders and elbow 4 per arm, wrist 3 per arm)
WAIST, SHOULDER_ELBOW, WRIST = (0.5, 0.4, 0.3), (0.3, 0.3, 0.2, 0.2), (0.05, 0.02, 0.02)


def per_joint(waist, arm, wrist, sign=(1.0,) * 17):
    v = list(waist) + (list(arm) + list(wrist)) * 2
    return [round(a * b, 6) for a, b in zip(v, sign)]


def fmt(v, digits=6):
    return "[" + ", ".join(f"{x:.{digits}g}" for x in v) + "]"


def scenario_text(gm, robot, q0, th_d, th_k, window, smallest, eps):
    x0 = np.asarray(gm.f("x")(q0, gm.theta_kb)).ravel()
    rows = task_rows(gm.tasks)
    lines = [
        "# The paper's own robot class: a humanoid upper body (the Unitree G1's waist and two arms,",
        "# 17 DOF, robots/trees/g1_upper.toml) welds with an unknown torch in its right hand along a seam",
        "# drawn on a work piece held in its left hand.  Written by examples/humanoid_weld/make_scenario.py",
        "# from the generated model (every number of the robot in it computed there; rerun it after a",
        "# change of the robot file).",
        "# Level 1: the torch tip follows the seam in the piece's axes, the torch axis at 30 deg to the",
        "# piece's -z (5 rows); level 2: the piece held still in the world (6 rows); level 3: the waist",
        "# upright (3 rows); level 4: every joint inside its URDF range (1 row).",
        f"# The algorithmic singularity: with the waist upright, sigma_3 (the smallest singular value of",
        f"# J3 N2, the waist's rows in the null space of levels 1-2) falls from {sigmas(gm, q0)[2]:.3f} at t = 0 to",
        f"# {smallest[0]:.2g} at t = {smallest[1]:.2f} s, below eps = {eps:g} on [{window[0]:.2f}, {window[-1]:.2f}] s: at the end of",
        "# the first leg the right arm reaches as far as it goes with the waist upright, so the torch",
        "# follows the seam only if the waist turns, and the waist loses a direction it can move in",
        "# without disturbing levels 1-2.",
        "[scenario]", 'robot = "g1_upper"', "duration = 10.0", "rate = 1000.0", 'scheme = "ram"', 'law = "default"',
        "", "[initial]",
        f"q = {fmt(q0)}   # rad: waist upright",
        "", "[plant]", "substep = 2.5e-4",
        "", "# eq. 69's kind on every joint (1-4 % of each joint's effort limit)", "[disturbance]",
        f"viscous = {fmt(per_joint(WAIST, SHOULDER_ELBOW, WRIST))}",
        f"coulomb = {fmt(per_joint(WAIST, SHOULDER_ELBOW, WRIST, [0.4] * 17))}",
        f"bias = {fmt(per_joint(WAIST, SHOULDER_ELBOW, WRIST, [0.6, -0.6, 0.6] + [0.6, -0.6] * 7))}",
        f"amplitude = {fmt(per_joint(WAIST, SHOULDER_ELBOW, WRIST, [1.0, -1.0, 1.0] + [1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0] * 2))}",
        "frequency_hz = 1.0",
        "",
        f"# The seam in the piece's axes: hold {HOLD:g} s, leg 1 along the piece's x to t = {SEAM_LEGS[1][0]:g} s (the",
        f"# singular window), leg 2 back along x and along -y to t = {SEAM_LEGS[2][0]:g} s, rest to rest on each leg.",
    ]
    times = [0.0] + [t for t, _ in SEAM_LEGS]
    for i, r in enumerate(rows):
        lines.append(f"[[trajectory]]   # {r.name}: {r.what} [{r.unit}], x(q0) = {x0[i]:.6f}")
        if i < 3:
            pts = [x0[i]] + [x0[i] + p[i] for _, p in SEAM_LEGS]
            lines += [f"points = {fmt(pts, 10)}", f"times = {fmt(times)}"]
        elif r.kind == "joint_limits":   # 0: every joint out of its bands at the ends of its range
            lines.append("offset = 0.0")
        else:
            lines.append(f"offset = {float(x0[i])!r}")
    lines += ["", "[gains]                      # the others designed (ramgen check-gains --scenario THIS_FILE)",
              "alpha = 80.0                 # the designer's 10 leaves 7 mm on the seam (30 % off dynamics through K_p: measured)",
              "zeta = 0.2                   # the robust term's slope D/zeta: with 0.01 the joint loop (l_min(M) = 3e-4 kg m^2,",
              "                             # a wrist) holds only up to D = 0.006 N m, and the learnt D diverges the left wrist at 1 s",
              "L_dk = 0.12                  # with the designed 1.2 a wrist oscillates at its torque limits from 2.5 s",
              "nu = 0.025                   # the coupling law's normalization: the designer's 0.0016 for this L_dk lets",
              "                             # L_dk Ybar Ybar^T reach L_dk / nu = 75 (a wrist then diverges within 1 s)",
              "", "[estimates]",
              f"# theta_d(0): every link {100 * (1 - THETA_D_SCALE):.0f} % light, the torch {100 * (1 - TORCH['mass']):.0f} % light with its centre of",
              f"# mass {100 * (TORCH['com'] - 1):.0f} % further out (the manifest's base-parameter formulas on those bodies)",
              f"theta_d = {fmt(th_d, 10)}",
              f"# theta_k(0): the torch tip {100 * (THETA_K_TIP - 1):.0f} % long, its axis {AXIS_TILT_DEG:g} deg off, every other",
              f"# kinematic parameter {100 * (THETA_K_ARM - 1):.0f} % off (the work piece's pose in the world with them)",
              f"theta_k = {fmt(th_k, 10)}",
              'theta_dk = "product"',
              "", "[limits]", f"torque = {fmt(efforts(robot))}   # N m: the URDF's effort limits", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generated", type=Path, required=True, help="folder holding the generated g1_upper")
    ap.add_argument("--out", type=Path, default=ROOT / "scenarios" / "humanoid_weld.toml")
    args = ap.parse_args(argv)
    gm = load_model("g1_upper", args.generated)
    robot = load_robot(ROBOT_FILE)
    lo, hi, _ = joint_ranges(gm)
    q0 = np.round(solve_q0(gm, robot, lo, hi), 6)
    eps = 0.04
    window, smallest = singular_window(gm, q0, eps)
    th_d, th_k = estimates(gm, robot)
    args.out.write_text(scenario_text(gm, robot, q0, th_d, th_k, window, smallest, eps))
    print(f"wrote {args.out}: sigma_1,2,3(q0) = " + ", ".join(f"{s:.3f}" for s in sigmas(gm, q0))
          + f"; sigma_3 < {eps:g} on [{window[0]:.2f}, {window[-1]:.2f}] s, smallest {smallest[0]:.2g} at {smallest[1]:.2f} s")


if __name__ == "__main__":
    main()

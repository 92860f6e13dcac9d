"""A family of arms on the first try: seeded random serial URDF arms and planar chains, each
taken through the user's path (``ramgen generate`` -> ``ramgen scenario new`` -> ``ramgen
check-gains`` -> ``ramgen simulate``) at 1 kHz, with the verdict of every stage collected.

URDF arms (draw i of ``urdf_arm(i)``): n = 4..8 joints (n = 4 + i mod 5), joint axes a unit
axis or a random unit vector, joint origins 0.05-0.4 m from the previous joint in a random
direction with rpy angles that are exact multiples of pi/2 or generic ones, links of 0.2-10 kg
with the inertia of a random box about a COM between the joint and the next one (positive
definite, triangle inequality by construction), a rigid tool of 0.1-3 kg, gravity -9.81 z and
the tool tip's position as the task.  Every third draw has one or two prismatic joints on the
task's path (``--no-prismatic`` marks those draws "pending: prismatic-before-task" and skips
them).  A draw whose tool-position Jacobian is close to rank
deficient at every sampled pose (e.g. all axes parallel) is redrawn (a sub-seed).

URDF limits: ranges +-(2.4..3.0) rad (prismatic 0..0.3 m), velocity 3 rad/s (1 m/s), and
effort = 3 x the largest |g_j(q)| over 400 sampled poses (tool included), at least 2 N m
(20 N).  The effort is the run's actuator limit: the driver appends ``[limits] torque`` with
these values to the scenario that ``scenario new`` wrote (ramgen reads no effort from the
URDF), so the clipping criterion has the arm's own limits.

Planar chains: ``ramgen.scenario.chains.chain_toml(n, scale)``, n = 2..7 at mass scales 0.2
and 5 (every mass and inertia, tool included), torque limits 3 x the stretched-arm gravity
torque of each joint.

    .venv/bin/python benchmarks/family.py [--urdf-draws 60] [--planar 2-7] [--scales 0.2,5]
        [--duration 5] [--workers 2] [--backend c] [--out results/family] [--only NAME,...] [--resume]

Prints one row per draw and writes results/family/family.json (``acceptance`` holds the
counts of the criteria).  A draw holds when it did not diverge, crossed no joint limit, was
clipped < 1 % of the time and its primary RMS error after the first second is <= 2 mm.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from ramgen.scenario.chains import chain_name, chain_toml  # noqa: E402

SEED = 20240601
PRISMATIC_ON_TASK_PATH = True      # --no-prismatic: skip the draws with prismatic joints
GRAVITY = np.array([0.0, 0.0, -9.81])
RMS_LIMIT = 2e-3                   # m, primary RMS after the first second
CLIP_LIMIT = 0.01
SETTLE_S = 1.0
EFFORT_FACTOR = 3.0
PLANAR_GRAVITY = (1.5, -9.0)       # chain_toml's


# --------------------------------------------------------------------------- kinematics

def rpy_matrix(r, p, y) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def axis_rotation(a, angle) -> np.ndarray:
    a = np.asarray(a, float)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def forward(arm: dict, q) -> tuple[list, list, np.ndarray]:
    """Per joint: its world position and axis; then world COM of each body (tool merged as an
    extra body) and the tool tip."""
    R, p = np.eye(3), np.zeros(3)
    pos, axes, coms = [], [], []
    for j, qj in zip(arm["joints"], q):
        p = p + R @ j["xyz"]
        R = R @ rpy_matrix(*j["rpy"])
        a = R @ j["axis"]
        pos.append(p.copy())
        axes.append(a)
        if j["type"] == "revolute":
            R = R @ axis_rotation(j["axis"], qj)
        else:
            p = p + a * qj
        coms.append(p + R @ j["com"])
    t = arm["tool"]
    coms.append(p + R @ t["com"])
    return pos, axes, coms, p + R @ t["tip"]


def gravity_torque(arm: dict, q) -> np.ndarray:
    """g(q): joint j holds the weight of every body outward of it (suffix sums of the weights
    and their moments about the origin)."""
    pos, axes, coms, _ = forward(arm, q)
    masses = np.array([j["mass"] for j in arm["joints"]] + [arm["tool"]["mass"]])
    w = -masses[:, None] * GRAVITY                      # each body's weight, held
    coms = np.array(coms)
    f = np.cumsum(w[::-1], axis=0)[::-1]                # sum of the weights from body j on
    mom = np.cumsum(np.cross(coms, w)[::-1], axis=0)[::-1]
    out = np.zeros(len(pos))
    for i, (pi, ai, j) in enumerate(zip(pos, axes, arm["joints"])):
        out[i] = ai @ (mom[i] - np.cross(pi, f[i])) if j["type"] == "revolute" else ai @ f[i]
    return out


def tip_jacobian(arm: dict, q) -> np.ndarray:
    pos, axes, _, tip = forward(arm, q)
    cols = [np.cross(a, tip - p) if j["type"] == "revolute" else a
            for j, p, a in zip(arm["joints"], pos, axes)]
    return np.array(cols).T


def sample_q(arm: dict, rng, k: int) -> np.ndarray:
    lo = np.array([j["lower"] for j in arm["joints"]])
    hi = np.array([j["upper"] for j in arm["joints"]])
    return lo + (hi - lo) * rng.random((k, len(lo)))


# --------------------------------------------------------------------------- the random arm

def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _angle(rng) -> float:
    return float(rng.choice([0.0, math.pi / 2, -math.pi / 2, math.pi])) if rng.random() < 0.5 else float(rng.uniform(-math.pi, math.pi))


def _box_inertia(rng, m, size) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments of a box of mass m and random sides (<= size), and a random rotation."""
    a, b, c = rng.uniform(0.2, 1.0, 3) * size
    Ip = m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    Rr = rpy_matrix(_angle(rng), _angle(rng), _angle(rng))
    return Rr @ np.diag(Ip) @ Rr.T, Rr


def _draw(rng, n: int, prismatic: list[int]) -> dict:
    joints = []
    for k in range(n):
        kind = "prismatic" if k in prismatic else "revolute"
        if rng.random() < 0.6:
            axis = np.zeros(3)
            axis[rng.integers(3)] = rng.choice([-1.0, 1.0])
        else:
            axis = _unit(rng)
        length = rng.uniform(0.05, 0.4)
        d = np.zeros(3)
        if rng.random() < 0.4:
            d[rng.integers(3)] = rng.choice([-1.0, 1.0])
        else:
            d = _unit(rng)
        xyz = d * length if k > 0 else np.array([0.0, 0.0, length])
        rpy = np.array([_angle(rng) for _ in range(3)])
        mass = float(rng.uniform(0.2, 10.0))
        com = rng.uniform(-0.05, 0.05, 3) + rng.uniform(0.2, 0.8) * rng.uniform(0.05, 0.3) * _unit(rng)
        I, _ = _box_inertia(rng, mass, max(0.06, 0.4 * length + 0.05))
        if kind == "revolute":
            lim = float(rng.uniform(2.4, 3.0))
            lower, upper, vel = -lim, lim, 3.0
        else:
            lower, upper, vel = 0.0, 0.3, 1.0
        joints.append({"type": kind, "axis": axis, "xyz": xyz, "rpy": rpy, "mass": mass, "com": com,
                       "inertia": I, "lower": lower, "upper": upper, "velocity": vel})
    tmass = float(rng.uniform(0.1, 3.0))
    tI, _ = _box_inertia(rng, tmass, 0.12)
    tip = rng.uniform(-0.05, 0.05, 3) + np.array([0.0, 0.0, rng.uniform(0.05, 0.2)])
    tool = {"mass": tmass, "com": tip * rng.uniform(0.3, 0.7), "inertia": tI, "tip": tip, "axis": tip / np.linalg.norm(tip)}
    return {"joints": joints, "tool": tool}


@functools.lru_cache(maxsize=None)
def urdf_arm(i: int) -> dict:
    """Draw i of the family (seeded): the arm's numbers, its efforts, and whether it is pending."""
    n = 4 + i % 5
    for sub in range(50):
        rng = np.random.default_rng([SEED, i, sub])
        prismatic = []
        if i % 3 == 2:
            prismatic = sorted(int(k) for k in rng.choice(n, size=int(rng.integers(1, 3)), replace=False))
        arm = _draw(rng, n, prismatic)
        qs = sample_q(arm, rng, 400)
        sig = np.array([np.linalg.svd(tip_jacobian(arm, q), compute_uv=False)[2] for q in qs[:60]])
        if np.max(sig) > 0.05:           # the tool position is well conditioned somewhere
            break
    g = np.max(np.abs(np.array([gravity_torque(arm, q) for q in qs])), axis=0)
    floor = np.array([2.0 if j["type"] == "revolute" else 20.0 for j in arm["joints"]])
    arm["effort"] = np.maximum(EFFORT_FACTOR * g, floor)
    arm["gravity_max"] = g
    arm["name"] = f"arm{i:02d}"
    arm["n"] = n
    arm["redraws"] = sub
    arm["prismatic"] = prismatic
    arm["pending"] = "prismatic-before-task" if prismatic and not PRISMATIC_ON_TASK_PATH else None
    return arm


def _v(a) -> str:
    return " ".join(f"{float(x):.6g}" for x in a)


def urdf_text(arm: dict) -> str:
    out = [f'<?xml version="1.0"?>\n<robot name="{arm["name"]}">', '  <link name="base_link"/>']
    parent = "base_link"
    for k, j in enumerate(arm["joints"]):
        I = j["inertia"]
        link = f"link{k + 1}"
        out.append(f'  <link name="{link}">\n    <inertial>\n      <origin xyz="{_v(j["com"])}" rpy="0 0 0"/>\n'
                   f'      <mass value="{j["mass"]:.6g}"/>\n'
                   f'      <inertia ixx="{I[0, 0]:.8g}" ixy="{I[0, 1]:.8g}" ixz="{I[0, 2]:.8g}" '
                   f'iyy="{I[1, 1]:.8g}" iyz="{I[1, 2]:.8g}" izz="{I[2, 2]:.8g}"/>\n    </inertial>\n  </link>')
        rpy = " ".join(("1.5707963267948966" if abs(v - math.pi / 2) < 1e-15 else
                        "-1.5707963267948966" if abs(v + math.pi / 2) < 1e-15 else
                        "3.141592653589793" if abs(v - math.pi) < 1e-15 else f"{v:.6g}") for v in j["rpy"])
        out.append(f'  <joint name="joint{k + 1}" type="{j["type"]}">\n    <parent link="{parent}"/>\n'
                   f'    <child link="{link}"/>\n    <origin xyz="{_v(j["xyz"])}" rpy="{rpy}"/>\n'
                   f'    <axis xyz="{_v(j["axis"])}"/>\n'
                   f'    <limit effort="{arm["effort"][k]:.4g}" lower="{j["lower"]:.6g}" upper="{j["upper"]:.6g}" '
                   f'velocity="{j["velocity"]:.6g}"/>\n  </joint>')
        parent = link
    out.append("</robot>\n")
    return "\n".join(out)


def arm_toml(arm: dict) -> str:
    """The robot file: the URDF next to it, the tool, the tool tip's position as the task.  The
    rpy angles are written with their full float text, so the multiples of pi/2 are exact to
    the reader (it snaps them)."""
    t = arm["tool"]
    I = t["inertia"]
    return (f'[robot]\nname = "{arm["name"]}"\ndescription = "random serial arm, {arm["n"]} joints"\n'
            f'urdf = "{arm["name"]}.urdf"\nbase = "base_link"\ntip = "link{arm["n"]}"\n'
            'gravity = [0.0, 0.0, -9.81]\n\n'
            f'[tool]\nmass = {t["mass"]:.6g}\ncom = [{", ".join(f"{x:.6g}" for x in t["com"])}]\n'
            f'inertia = [{I[0, 0]:.8g}, {I[1, 1]:.8g}, {I[2, 2]:.8g}, {I[0, 1]:.8g}, {I[0, 2]:.8g}, {I[1, 2]:.8g}]\n'
            f'tip = [{", ".join(f"{x:.6g}" for x in t["tip"])}]\naxis = [{", ".join(f"{x:.8g}" for x in t["axis"])}]\n\n'
            '[[tasks]]\nname = "x1"\nkind = "position"\nframe = "tool"\n')


def write_urdf_draw(i: int, folder: Path) -> dict:
    arm = urdf_arm(i)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{arm['name']}.urdf").write_text(urdf_text(arm))
    (folder / f"{arm['name']}.toml").write_text(arm_toml(arm))
    return {"name": arm["name"], "kind": "urdf", "n": arm["n"], "robot": str(folder / f"{arm['name']}.toml"),
            "effort": [round(float(e), 4) for e in arm["effort"]], "pending": arm["pending"],
            "prismatic": arm["prismatic"], "masses": [round(j["mass"], 3) for j in arm["joints"]],
            "tool_mass": round(arm["tool"]["mass"], 3), "redraws": arm["redraws"]}


def planar_effort(n: int, scale: float) -> np.ndarray:
    """EFFORT_FACTOR x the gravity torque of each joint with the chain stretched (its largest)."""
    g = math.hypot(*PLANAR_GRAVITY)
    lengths = [0.40 - 0.2 * i / n for i in range(n)]
    coms = [0.20 - 0.1 * i / n for i in range(n)]
    masses = [scale * round(4.0 - 3.0 * i / n, 3) for i in range(n)] + [scale * 0.5]
    along = [sum(lengths[:k]) + coms[k] for k in range(n)] + [sum(lengths) + 0.06]
    starts = [sum(lengths[:k]) for k in range(n)]
    return np.array([EFFORT_FACTOR * g * sum(m * (a - starts[j]) for m, a in zip(masses[j:], along[j:]))
                     for j in range(n)])


def write_planar_draw(n: int, scale: float, folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    name = chain_name(n, scale)
    (folder / f"{name}.toml").write_text(chain_toml(n, scale))
    return {"name": name, "kind": "planar", "n": n, "scale": scale, "robot": str(folder / f"{name}.toml"),
            "effort": [round(float(e), 4) for e in planar_effort(n, scale)], "pending": None}


# --------------------------------------------------------------------------- the user's path

def _ramgen(args, timeout=1800) -> tuple[int, str, str, float]:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "ramgen", *args], capture_output=True, text=True,
                           cwd=ROOT, env=env, timeout=timeout)
        return p.returncode, p.stdout, p.stderr, time.perf_counter() - t0
    except subprocess.TimeoutExpired:
        return 124, "", f"timed out after {timeout} s", time.perf_counter() - t0


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1][:400] if lines else ""


def _rate_named(stderr: str, cg_json: Path) -> float | None:
    """The rate a refusal names: the JSON's refused loops' 1/h_crit (the 'rate that holds'),
    rounded up to 100 Hz with 10 % room; else a number of Hz in the message."""
    try:
        found = json.loads(cg_json.read_text())["findings"]
        need = [1.0 / f["h_crit"] for f in found if f.get("severity") == "refuse" and f.get("h_crit")]
        if need:
            return float(math.ceil(1.1 * max(need) / 100.0) * 100.0)
    except (OSError, ValueError, KeyError):
        pass
    m = re.findall(r"([0-9.]+(?:e[+-]?[0-9]+)?) Hz", stderr)
    return float(m[-1]) if m else None


def run_draw(draw: dict, work: str, duration: float, backend: str) -> dict:
    """generate -> scenario new -> check-gains (-> at the rate a refusal names) -> simulate."""
    w = Path(work) / draw["name"]
    w.mkdir(parents=True, exist_ok=True)
    gen = w / "gen"
    row = dict(draw)
    rc, out, err, dt = _ramgen(["generate", "--out", str(gen), draw["robot"]])
    row["generate_s"] = round(dt, 2)
    if rc != 0:
        return {**row, "stage": "generate", "exit": rc, "reason": _last_line(err or out)}
    scen = w / "scenario.toml"
    rc, out, err, dt = _ramgen(["scenario", "new", draw["name"], "--generated", str(gen),
                                "--duration", f"{duration:g}", "--out", str(scen)])
    row["scenario_s"] = round(dt, 2)
    if rc != 0:
        return {**row, "stage": "scenario new", "exit": rc, "reason": _last_line(err or out)}
    with scen.open("a") as fh:
        fh.write("\n# actuator limits: the URDF's efforts (3 x the worst gravity torque)\n"
                 f"[limits]\ntorque = [{', '.join(f'{e:.6g}' for e in draw['effort'])}]\n")
    cg = w / "check.json"
    rc, out, err, dt = _ramgen(["check-gains", "--scenario", str(scen), "--generated", str(gen), "--json", str(cg)])
    row["check_s"] = round(dt, 2)
    rate = 1000.0
    row["check"] = "pass" if rc == 0 else "refused"
    row["check_message"] = _last_line(err) if rc != 0 else ""
    if rc != 0:
        named = _rate_named(err, cg)
        if named is None:
            return {**row, "stage": "check-gains", "exit": rc, "reason": row["check_message"]}
        rate = named
        rc, out, err, dt = _ramgen(["check-gains", "--scenario", str(scen), "--generated", str(gen),
                                    "--rate", f"{rate:g}", "--json", str(w / "check_named.json")])
        row["check_named_rate"] = rate
        row["check"] = f"refused; passes at {rate:g} Hz" if rc == 0 else f"refused; fails at the named {rate:g} Hz"
        if rc != 0:
            return {**row, "stage": "check-gains", "exit": rc, "reason": _last_line(err)}
    row["rate"] = rate
    run = w / "run"
    args = ["simulate", "--scenario", str(scen), "--generated", str(gen), "--rate", f"{rate:g}",
            "--out", str(run), "--no-progress", "--force"]
    if backend == "c":
        args += ["--backend", "c"]
    rc, out, err, dt = _ramgen(args)
    row["simulate_s"] = round(dt, 2)
    row["exit"] = rc
    if rc not in (0, 3) or not (run / "metrics.json").exists():
        return {**row, "stage": "simulate", "reason": _last_line(err or out)}
    return {**row, **judge(run, gen / draw["name"] / "manifest.json", draw)}


def judge(run: Path, manifest: Path, draw: dict) -> dict:
    m = json.loads((run / "metrics.json").read_text())
    h = m.get("health", {})
    r = np.load(run / "results.npz")
    dim = int(json.loads(manifest.read_text())["tasks"][0]["dim"])
    t, x, xd, q, qd, tau = r["t"], r["x"], r["xd"], r["q"], r["qd"], r["tau"]
    finite = np.isfinite(tau).all(axis=1) & np.isfinite(q).all(axis=1)
    late = finite & (t >= SETTLE_S)
    e = np.linalg.norm(x[late, :dim] - xd[late, :dim], axis=1)
    rms = float(np.sqrt(np.mean(e ** 2))) if late.any() else math.inf
    eff = np.asarray(draw["effort"])
    at = np.abs(tau[finite]) >= eff
    clip = float(np.mean(at.any(axis=1))) if finite.any() else 1.0
    per_joint = np.mean(at, axis=0) if finite.any() else np.ones(len(eff))
    limit_problems = [p for p in h.get("problems", []) if p["what"] in ("position limit", "velocity limit")]
    holds = {"no_divergence": not m["diverged"], "no_limit_crossing": not limit_problems,
             "clip_under_1pct": clip < CLIP_LIMIT, "primary_rms_2mm": rms <= RMS_LIMIT}
    why = []
    if m["diverged"]:
        why.append(f"diverged at {m.get('diverged_at_s')} s: {m.get('divergence_reason')}")
    for p in h.get("problems", []):
        why.append(f"{p['what']} at {p['t_s']:.3g} s: {p['detail']}")
    if rms > RMS_LIMIT:
        why.append(f"primary RMS after {SETTLE_S:g} s {1e3 * rms:.3g} mm > {1e3 * RMS_LIMIT:g} mm")
    if clip >= CLIP_LIMIT and not any("clipped" in w for w in why):
        why.append(f"clipped {100 * clip:.2g} % (joint {int(np.argmax(per_joint)) + 1} the most)")
    max_tau = np.nanmax(np.abs(np.where(np.isfinite(tau), tau, np.nan)), axis=0) if finite.any() else eff * np.nan
    return {"stage": "simulate", "holds": all(holds.values()), "criteria": holds, "health_ok": h.get("ok"),
            "clipped_fraction": clip, "clipped_per_joint": [round(float(v), 4) for v in per_joint],
            "primary_rms_after_1s": rms, "primary_error_max": h.get("margins", {}).get("primary_error_max"),
            "limit_crossings": [p["detail"] for p in limit_problems],
            "max_abs_tau": [round(float(v), 4) for v in max_tau],
            "qd_ratio_max": h.get("margins", {}).get("qd_ratio_max"),
            "q_room_min": h.get("margins", {}).get("q_room_min"),
            "wall_time_s": m.get("wall_time_s"), "reason": "; ".join(why)}


# --------------------------------------------------------------------------- the family

def family(urdf_draws: int, planar_n, scales, folder: Path) -> list[dict]:
    draws = [write_urdf_draw(i, folder / "robots") for i in range(urdf_draws)]
    draws += [write_planar_draw(n, s, folder / "robots") for n in planar_n for s in scales]
    return draws


def acceptance(rows: list[dict]) -> dict:
    ran = [r for r in rows if not r.get("pending")]
    sim = [r for r in ran if "criteria" in r]
    count = lambda key: sum(1 for r in sim if r["criteria"][key])   # noqa: E731
    checks = [r for r in ran if "check" in r]
    check_ok = sum(1 for r in checks if r["check"] == "pass" or "passes at" in r["check"])
    holds = sum(1 for r in sim if r["holds"])
    return {"draws": len(rows), "pending": len(rows) - len(ran),
            "urdf_run": sum(1 for r in ran if r["kind"] == "urdf"), "planar_run": sum(1 for r in ran if r["kind"] == "planar"),
            "generated": sum(1 for r in ran if "scenario_s" in r), "checked": len(checks),
            "check_pass_or_named_rate_passes": check_ok, "simulated": len(sim),
            "no_divergence": count("no_divergence"), "no_limit_crossing": count("no_limit_crossing"),
            "clip_under_1pct": count("clip_under_1pct"), "primary_rms_2mm": count("primary_rms_2mm"),
            "holds": holds, "hold_fraction": holds / len(ran) if ran else 0.0,
            "gains_ok": check_ok == len(ran), "holds_95pct": bool(ran) and holds >= 0.95 * len(ran)}


def table(rows: list[dict]) -> str:
    head = f"{'draw':<14}{'n':>2} {'gen s':>6} {'sim s':>6} {'check':<26}{'exit':>4} {'clip %':>7} {'rms mm':>7}  verdict"
    out = [head, "-" * len(head)]
    for r in rows:
        if r.get("pending"):
            out.append(f"{r['name']:<14}{r['n']:>2} {'':>6} {'':>6} {'':<26}{'':>4} {'':>7} {'':>7}  pending: {r['pending']}")
            continue
        clip = f"{100 * r['clipped_fraction']:.2f}" if "clipped_fraction" in r else "-"
        rms = f"{1e3 * r['primary_rms_after_1s']:.3g}" if "primary_rms_after_1s" in r else "-"
        verdict = "holds" if r.get("holds") else f"FAILS [{r.get('stage')}]: {r.get('reason', '')}"
        out.append(f"{r['name']:<14}{r['n']:>2} {r.get('generate_s', 0):>6.1f} {r.get('simulate_s', 0):>6.1f} "
                   f"{r.get('check', '-')[:25]:<26}{r.get('exit', '-'):>4} {clip:>7} {rms:>7}  {verdict[:300]}")
    return "\n".join(out)


def main(argv=None) -> int:
    global PRISMATIC_ON_TASK_PATH
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--urdf-draws", type=int, default=60, help="URDF draws 0..N-1 (every third has prismatic joints)")
    ap.add_argument("--planar", default="2-7", help="planar chain lengths, a-b")
    ap.add_argument("--scales", default="0.2,5", help="planar mass scales")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--backend", default="c", choices=["c", "casadi"])
    ap.add_argument("--no-prismatic", action="store_true", help="skip the draws with prismatic joints on the task's path")
    ap.add_argument("--only", default="", help="comma-separated draw names")
    ap.add_argument("--out", default=str(ROOT / "results" / "family"))
    ap.add_argument("--resume", action="store_true", help="keep the finished draws of --out's family.json, run the rest")
    args = ap.parse_args(argv)
    PRISMATIC_ON_TASK_PATH = not args.no_prismatic
    lo, hi = (int(v) for v in args.planar.split("-"))
    out = Path(args.out)
    draws = family(args.urdf_draws, range(lo, hi + 1), [float(s) for s in args.scales.split(",")], out)
    if not args.no_prismatic:
        for d in draws:
            d["pending"] = None
    if args.only:
        keep = set(args.only.split(","))
        draws = [d for d in draws if d["name"] in keep]
    todo = [d for d in draws if not d["pending"]]
    arms, chains = [d for d in todo if d["kind"] == "urdf"], [d for d in todo if d["kind"] == "planar"]
    step = max(1, len(arms) // max(1, len(chains)))   # the chains spread among the arms
    todo = [d for k, a in enumerate(arms) for d in ([a] + ([chains[k // step]] if k % step == step - 1 and k // step < len(chains) else []))]
    todo += [c for c in chains if c not in todo]
    rows = {d["name"]: d for d in draws}
    if args.resume and (out / "family.json").exists():
        done = {r["name"]: r for r in json.loads((out / "family.json").read_text())["draws"] if r.get("stage")}
        rows.update({k: v for k, v in done.items() if k in rows})
        todo = [d for d in todo if d["name"] not in done]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, min(args.workers, 2))) as pool:
        futs = {pool.submit(run_draw, d, str(out / "work"), args.duration, args.backend): d["name"] for d in todo}
        for f in futs:
            name = futs[f]
            try:
                rows[name] = f.result()
            except Exception as exc:   # noqa: BLE001 - a draw's crash is its row
                rows[name] = {**rows[name], "stage": "driver", "reason": repr(exc)}
            r = rows[name]
            print(f"[{time.perf_counter() - t0:7.0f} s] {name}: {'holds' if r.get('holds') else 'FAILS ' + str(r.get('reason'))[:200]}",
                  flush=True)
            _write(out, draws, rows, args)
    print(table([rows[d["name"]] for d in draws]))
    res = _write(out, draws, rows, args)
    print(json.dumps(res["acceptance"], indent=1))
    return 0 if res["acceptance"]["gains_ok"] and res["acceptance"]["holds_95pct"] else 1


def _write(out: Path, draws, rows, args) -> dict:
    ordered = [rows[d["name"]] for d in draws]
    res = {"settings": {"seed": SEED, "duration_s": args.duration, "rate_hz": 1000.0, "backend": args.backend,
                        "prismatic_on_task_path": PRISMATIC_ON_TASK_PATH, "effort_factor": EFFORT_FACTOR,
                        "rms_limit_m": RMS_LIMIT, "clip_limit": CLIP_LIMIT},
           "acceptance": acceptance(ordered), "draws": ordered}
    (out / "family.json").write_text(json.dumps(res, indent=1, default=float))
    return res


if __name__ == "__main__":
    sys.exit(main())

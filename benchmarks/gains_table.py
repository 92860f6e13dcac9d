"""The README's table of the gain check on planar chains n = 3..7 (ramgen.scenario.chains): the paper
scenario's gains against the derived defaults, on the figure-eight of ``chain_scenario``, at
1 kHz, 10 s, C backend; and the check's verdict against the run for lighter chains.

    .venv/bin/python benchmarks/gains_table.py [--out results/gains] [--max-n 7]

Writes gains_table.json and gains_table.csv into --out and prints the markdown table.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
from ramgen.control import gaincheck  # noqa: E402
from ramgen.sim.cbackend import simulate_c  # noqa: E402
from ramgen.scenario.chains import chain_scenario, chain_toml  # noqa: E402
from ramgen.model.loader import load_model  # noqa: E402
from ramgen.scenario.parse import derive_missing, scenario_from_dict  # noqa: E402

PAPER_GAINS = tomllib.loads((ROOT / "scenarios/paper.toml").read_text())["gains"]


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _room(joint):
    """The D up to which the joint loop holds, from the joint finding's note."""
    import re
    m = re.search(r"up to D = ([0-9.e+-]+) N m", joint.note)
    return float(m.group(1)) if m else None


def run(sc):
    f = gaincheck.check(sc)
    joint = next(x for x in f if x.loop == "joint")
    refused, warned = gaincheck.problems(f)
    r = simulate_c(sc)
    e = (r.xd - r.x)[r.t >= 1.0, :2]
    ok = np.isfinite(e).all(axis=1)
    rms = np.sqrt(np.mean(e[ok] ** 2, axis=0)) * 1e3 if ok.any() and not r.diverged else [None, None]
    return {"joint_margin": joint.margin, "joint_rate_hz": 1 / joint.h_crit, "refused": [x.gain for x in refused],
            "warned": [f"{x.gain} (margin {x.margin:.2f})" for x in warned], "robust_room_N_m": _room(joint),
            "diverged": bool(r.diverged), "diverged_at_s": r.diverged_at,
            "rms_after_1s_mm": [None if v is None else float(v) for v in rms],
            "max_abs_tau": None if r.diverged else float(np.nanmax(np.abs(r.tau)))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "gains")
    ap.add_argument("--max-n", type=int, default=7)
    ap.add_argument("--rate", type=float, default=1000.0)
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in range(3, args.max_n + 1):
            log(f"chain{n}: generating")
            src = tmp / f"chain{n}.toml"
            src.write_text(chain_toml(n))
            p = subprocess.run([sys.executable, "-m", "ramgen.derive", "--out", str(tmp / "gen"), str(src)],
                               env=dict(os.environ, PYTHONHASHSEED="0"), capture_output=True, text=True)
            if p.returncode != 0:
                log(f"chain{n}: generation failed: {p.stderr.strip()[:200]}")
                continue
            gm = load_model(f"chain{n}", tmp / "gen")
            paper = dict(PAPER_GAINS, lambda_fk=[PAPER_GAINS["lambda_fk"][0]] * gm.m)
            for scale in (1.0, 0.5):
                for which in ("paper", "derived"):
                    log(f"chain{n} x{scale:g} {which}")
                    data = chain_scenario(gm, duration=10.0, rate=args.rate, gains=paper if which == "paper" else None)
                    sc = scenario_from_dict(data, f"<chain{n}>", gm)
                    if scale != 1.0:   # a lighter plant (theta_d is linear in masses and inertias)
                        sc = replace(sc, plant_theta_d=scale * gm.theta_d)
                        if sc.derived:   # derived again for it
                            sc = derive_missing(sc, sc.derived)
                    P = gaincheck.path_samples(sc)
                    lmin = min(float(np.linalg.eigvalsh(M).min()) for M in P.M)
                    kp = np.atleast_2d(sc.gains["Kp"])
                    row = {"n": n, "inertia_scale": scale, "gains": which, "lambda_min_M": lmin,
                           "Kp_diag": np.diag(kp).tolist() if kp.shape[0] > 1 else [float(kp[0, 0])] * n,
                           "nu": float(np.asarray(sc.gains["nu"]).ravel()[0]),
                           "L_r": float(np.asarray(sc.gains["L_r"]).ravel()[0])}
                    row.update(run(sc))
                    rows.append(row)
                    log(f"  {row}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gains_table.json").write_text(json.dumps(rows, indent=2) + "\n")
    with open(args.out / "gains_table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        keys = list(rows[0])
        w.writerow(keys)
        for r in rows:
            w.writerow([json.dumps(r[k]) if isinstance(r[k], list) else r[k] for k in keys])
    print("| n | inertia | gains | l_min(M) [kg m^2] | Kp (diagonal) | joint margin | D room [N m] | check | run at "
          f"{args.rate:g} Hz | RMS x, y after 1 s [mm] | max abs tau [N m] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        kp = r["Kp_diag"]
        kps = f"{kp[0]:.3g}" if len(set(kp)) == 1 else f"{kp[0]:.3g} ... {kp[-1]:.3g}"
        run_s = f"diverged at {r['diverged_at_s']:.3f} s" if r["diverged"] else "holds"
        rms = "-" if r["rms_after_1s_mm"][0] is None else ", ".join(f"{v:.2f}" for v in r["rms_after_1s_mm"])
        tau = "-" if r["max_abs_tau"] is None else f"{r['max_abs_tau']:.1f}"
        check = (("refused (" + ", ".join(r["refused"]) + ")") if r["refused"] else
                 ("warns (" + ", ".join(r["warned"]) + ")") if r["warned"] else "passes")
        print(f"| {r['n']} | {r['inertia_scale']:g}x | {r['gains']} | {r['lambda_min_M']:.4f} | {kps} | "
              f"{r['joint_margin']:.2f} | {r['robust_room_N_m']:.3g} | {check} | {run_s} | {rms} | {tau} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

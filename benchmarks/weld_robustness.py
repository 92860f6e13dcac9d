"""The welding class: the Panda's seam (scenarios/panda_weld.toml) over draws it was not tuned on,
with realistic sensing and without (`python benchmarks/weld_robustness.py --n 100`).

Each draw (``numpy.random.default_rng(SEED)``: the same draws on every machine):

* theta_d(0) = s theta_d, s ~ U(0.3, 1.7); theta_k(0) = the scenario's guess x U(0.7, 1.3) per
  entry (theta_dk(0) their product); the disturbance of the scenario x U(0.5, 2);
* the seam (the torch tip's three way-point rows) shifted by U(-3, 3) cm per coordinate; every
  other draw 30 % faster (its way-point times / 1.3: the seam ends at 7.7 s, its end is held);
* sensing: 0.3 mm camera noise on every task row, one period of latency, 2^16-count encoders,
  q' from the backward difference through a 200 Hz first-order filter (a noise seed per draw);
  and the same draw with perfect sensing.

RAM (the scenario's gains) and C-H run each draw at 1 kHz, 10 s, on the C backend.  Per run: the
verdict of ramgen.report.health (clipped fraction, joint position and velocity limits from the
URDF), the torch tip RMS and the axis error (degrees) after 1 s, max |tau|.  ``--check`` also
runs the sampled-loop gain check on each RAM draw with sensing, with its sensed loop
(``ramgen.sim.loopmap``: the draw run again with 10 s held; about 45 s a draw in all).  Output under ``--out``
(default results/weld_robustness/): weld_robustness.json (every run), weld_robustness.txt (the
per-draw table) and weld_robustness.png (clipped fraction and tip RMS per draw).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ramgen.report.health import health  # noqa: E402
from ramgen.scenario.parse import load_scenario  # noqa: E402
from ramgen.scenario.sensing import Sensing  # noqa: E402
from ramgen.sim.cbackend import simulate_c  # noqa: E402

if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
from robustness import drawn_estimates  # noqa: E402

SEED = 20261225
TIP_ROWS = 3          # the torch tip's position rows (x1); rows 3, 4: the axis's x, y components


def draws(n: int, seed: int = SEED) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        out.append(dict(s=float(rng.uniform(0.3, 1.7)), tk=rng.uniform(0.7, 1.3, 20), dist=float(rng.uniform(0.5, 2.0)),
                        shift=rng.uniform(-0.03, 0.03, TIP_ROWS), faster=bool(i % 2), noise_seed=int(rng.integers(2 ** 31))))
    return out


def sensing(m: int, n: int, seed: int) -> Sensing:
    return Sensing(vision_noise=(3e-4,) * m, vision_latency=1, encoder_counts=(65536.0,) * n,
                   velocity_cutoff_hz=200.0, seed=seed)


def scenario_for(base, d: dict, scheme: str, sensed: bool):
    gm = base.model
    est, dist = drawn_estimates(base, d)
    traj = []
    for r, row in enumerate(base.trajectory):
        if r < TIP_ROWS and row[0] == "points":
            _, times, values = row
            traj.append(("points", times / (1.3 if d["faster"] else 1.0), values + d["shift"][r]))
        else:
            traj.append(row)
    se = sensing(gm.m, gm.n, d["noise_seed"]) if sensed else Sensing()
    sc = dataclasses.replace(base, estimates=est, disturbance=dist, trajectory=traj, sensing=se)
    return sc.with_overrides(scheme=scheme)


def designed(path: Path, base):
    """The scenario with every gain the designer's, designed once for the nominal seam and the
    class's sensing (so rho_dk 0.1), then fixed (not designed again per draw or scheme)."""
    import tomllib
    from ramgen.scenario.parse import scenario_from_dict
    d = tomllib.loads(path.read_text())
    d["gains"] = {}
    d["sensing"] = {"vision_noise": 3e-4, "vision_latency": 1, "encoder_counts": 65536, "velocity_cutoff_hz": 200.0}
    sc = scenario_from_dict(d, f"{path} (designed gains)")
    print("designed: " + ", ".join(f"{k} = {np.round(np.asarray(sc.gains[k]).ravel()[:7], 4).tolist()}"
                                   for k in sc.derived if k in sc.gains), file=sys.stderr)
    return dataclasses.replace(sc, sensing=Sensing(), derived=())


def run_row(r) -> dict:
    hv = health(r)
    mk = (r.t >= 1.0) & np.isfinite(r.x).all(axis=1)
    e = (r.xd - r.x)[mk]
    tip = float(np.sqrt(np.mean(np.sum(e[:, :TIP_ROWS] ** 2, axis=1))))
    axis = float(np.degrees(np.sqrt(np.mean(np.sum(e[:, TIP_ROWS:TIP_ROWS + 2] ** 2, axis=1)))))
    ok = np.isfinite(r.tau).all(axis=1)
    return {"diverged": bool(r.diverged), "held": bool(hv["ok"]) and not r.diverged,
            "problems": [p["what"] for p in hv.get("problems", [])],
            "clipped": float(hv["margins"].get("clipped_fraction", float("nan"))),
            "qd_ratio_max": max(hv["margins"].get("qd_ratio_max", [float("nan")])),
            "tip_rms_mm": 1e3 * tip, "axis_rms_deg": axis,
            "max_tau": np.max(np.abs(r.tau[ok]), axis=0).tolist() if ok.any() else None}


def summary(rows: list[dict]) -> dict:
    clip = np.array([r["clipped"] for r in rows])
    return {"runs": len(rows), "diverged": sum(r["diverged"] for r in rows), "held": sum(r["held"] for r in rows),
            "clipped_le_1pct": int(np.sum(clip <= 0.01)), "clipped_le_5pct": int(np.sum(clip <= 0.05)),
            "clipped_max": float(np.nanmax(clip)),
            "limit_crossings": sum(any(p in ("position limit", "velocity limit") for p in r["problems"]) for r in rows),
            "tip_rms_mm_median": float(np.median([r["tip_rms_mm"] for r in rows])),
            "tip_rms_mm_max": float(np.max([r["tip_rms_mm"] for r in rows])),
            "tip_le_2mm": sum(r["tip_rms_mm"] <= 2.0 for r in rows),
            "axis_le_1deg": sum(r["axis_rms_deg"] <= 1.0 for r in rows)}


def figure(by: dict, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for key, mark in (("ram_sensing", "o"), ("ram_ideal", "."), ("ch_sensing", "x")):
        rows = by[key]
        ax[0].plot([100 * r["clipped"] for r in rows], mark, label=key.replace("_", ", "))
        ax[1].semilogy([max(r["tip_rms_mm"], 1e-3) for r in rows], mark, label=key.replace("_", ", "))
    ax[0].axhline(1, color="k", lw=0.8, ls="--")
    ax[0].set(xlabel="draw", ylabel="periods at the torque limits [%]", title="clipped (1 % dashed)")
    ax[1].axhline(2, color="k", lw=0.8, ls="--")
    ax[1].set(xlabel="draw", ylabel="torch tip RMS after 1 s [mm]", title="tracking (2 mm dashed)")
    for a in ax:
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="draws (default 100)")
    ap.add_argument("--check", action="store_true", help="also run the gain check on each RAM draw, the "
                    "sensed loop (ramgen.sim.loopmap) on each draw with sensing")
    ap.add_argument("--designed", action="store_true",
                    help="the gains of the designer (ramgen.control.gaincheck.derive_gains) for the nominal seam "
                    "with the class's sensing, instead of the scenario's; the same on every draw")
    ap.add_argument("--draws", default=None, metavar="A:B", help="run only draws A..B-1 of the n (to split a run)")
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "panda_weld.toml")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "weld_robustness")
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    if args.designed:
        base = designed(args.scenario, base)
    by = {"ram_sensing": [], "ram_ideal": [], "ch_sensing": []}
    t0 = time.perf_counter()
    jac = None
    first, last = (int(x) for x in args.draws.split(":")) if args.draws else (0, args.n)
    for i, d in enumerate(draws(args.n)):
        if not first <= i < last:
            continue
        for key in by:
            scheme, sens = key.split("_")
            sc = scenario_for(base, d, scheme, sens == "sensing")
            r = simulate_c(sc)
            row = run_row(r)
            if args.check and key == "ram_sensing":
                from ramgen.control.gaincheck import check, problems
                from ramgen.sim.loopmap import jacobian_function, sensed_loop
                found = check(sc)
                jac = jac or jacobian_function(sc)   # the same dynamics on every draw
                found.append(sensed_loop(sc, jac=jac).finding())
                row["sensed_radius"] = found[-1].value
                row["sensed_moving"] = found[-1].extra["moving"][0]
                refused, warned = problems(found)
                row["check"] = "refuse" if refused else "warn" if warned else "ok"
                row["check_findings"] = [f"{f.loop}: {f.severity}" for f in refused + warned]
            row.update(index=i, s=d["s"], dist=d["dist"], shift_mm=(1e3 * d["shift"]).tolist(), faster=d["faster"])
            by[key].append(row)
        print(f"\rweld: {i + 1}/{args.n} draws ({time.perf_counter() - t0:.0f} s)", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    summ = {k: summary(v) for k, v in by.items()}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "weld_robustness.json").write_text(json.dumps({"seed": SEED, "summary": summ, "runs": by}, indent=1) + "\n")
    cols = ("draw", "s", "dist", "dx", "dy", "dz", "fast", "clip%", "tip mm", "axis deg", "clip% id", "tip id", "CH")
    lines = ["  ".join(f"{c:>8s}" for c in cols)]
    for a, b, c in zip(by["ram_sensing"], by["ram_ideal"], by["ch_sensing"]):
        vals = [a["index"], a["s"], a["dist"], *a["shift_mm"], int(a["faster"]), 100 * a["clipped"], a["tip_rms_mm"],
                a["axis_rms_deg"], 100 * b["clipped"], b["tip_rms_mm"], "held" if c["held"] else "failed"]
        lines.append("  ".join(f"{v:>8s}" if isinstance(v, str) else f"{v:8d}" if isinstance(v, int) else f"{v:8.3g}"
                               for v in vals))
    (args.out / "weld_robustness.txt").write_text("\n".join(lines) + "\n")
    figure(by, args.out / "weld_robustness.png")
    print(f"weld class, {args.n} draws (seed {SEED}), 1 kHz, 10 s")
    for k, v in summ.items():
        print(f"  {k:12s} " + ", ".join(f"{kk} {vv:.3g}" if isinstance(vv, float) else f"{kk} {vv}" for kk, vv in v.items()))
    if args.check:
        verdicts = [r["check"] for r in by["ram_sensing"]]
        print("  gain check on the RAM draws with sensing: " + ", ".join(f"{v} {verdicts.count(v)}" for v in ("ok", "warn", "refuse")))
        rad = [r["sensed_radius"] for r in by["ram_sensing"]]
        mov = [r["sensed_moving"] for r in by["ram_sensing"]]
        print(f"  sensed loop's largest fast modulus, end held: median {np.median(rad):.3f}, max {np.max(rad):.3f}; "
              f"along the motion: median {np.median(mov):.3f}, max {np.max(mov):.3f}")
    print(f"wrote {args.out}/ (weld_robustness.json, weld_robustness.txt, weld_robustness.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

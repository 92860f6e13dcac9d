"""Robustness of RAM and C-H over random initial estimates, disturbances and tools (`make bench`).

The paper's scenario (paper_arm, 10 s, 1 kHz, C backend) is run for draws of

* ``issue`` class: theta_d(0) = s theta_d with s ~ U(0.2, 1.8); theta_k(0) = the paper's guess
  times U(0.6, 1.4) per entry; the whole disturbance of eq. 69 (friction and periodic
  torque) times U(0.5, 3);
* ``wide`` class: s ~ U(0.1, 2), theta_k(0) x U(0.5, 1.5), disturbance x U(0, 4), and the tool's
  mass in the plant x U(0.5, 2).  The plant's true theta_d is the manifest's parameter
  formulas evaluated with the scaled tool mass (ramgen.model.physical).  The generated
  plant keeps the nominal equivalent-link angle delta_3e (a known constant of Appendix 2's
  model), so a draw's plant is the arm with the scaled tool mass whose combined COM keeps its
  nominal direction; the controller's model class is unchanged.

For each draw: RAM (default law: bounded resolution, 1 kHz discretization) and C-H on the
same draw, and RAM with actuator limits of 60, 60, 30 N m.  Reported per scheme: divergence
count, quantiles of max |tau|, sum |dtau|, peak |qd|, the primary and subtask RMS on [1, 10] s,
and the saturation time.  Draws come from ``numpy.random.default_rng(SEED)``: the same draws
on every machine.  A figure of max |tau| over the draws and a JSON of every run go to
``--out`` (default results/robustness/).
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

from ramgen.sim.cbackend import simulate_c  # noqa: E402
from ramgen.scenario.parse import load_scenario  # noqa: E402

SEED = 20261213
LIMITS = np.array([60.0, 60.0, 30.0])
CLASSES = {
    "issue": dict(s=(0.2, 1.8), tk=(0.6, 1.4), dist=(0.5, 3.0), tool=(1.0, 1.0)),
    "wide": dict(s=(0.1, 2.0), tk=(0.5, 1.5), dist=(0.0, 4.0), tool=(0.5, 2.0)),
}


def draws(kind: str, n: int, seed: int = SEED) -> list[dict]:
    c = CLASSES[kind]
    rng = np.random.default_rng([seed, list(CLASSES).index(kind)])
    return [dict(s=rng.uniform(*c["s"]), tk=rng.uniform(*c["tk"], 6), dist=rng.uniform(*c["dist"]),
                 tool=rng.uniform(*c["tool"])) for _ in range(n)]


def tool_theta(gm, scale: float) -> np.ndarray:
    """The true theta_d of the arm with its tool's mass scaled: the manifest's parameter
    formulas evaluated at the robot file's physical values (ramgen.model.physical, no SymPy)."""
    from ramgen.model.physical import derived, physical_values
    vals = physical_values(gm)
    vals["me"] *= scale
    return derived(gm, vals)["theta_d"]


def scenario_for(base, d: dict, scheme: str, theta_plant, limits=None):
    gm = base.model
    est = dict(base.estimates)
    est["theta_d"] = d["s"] * gm.theta_d
    est["theta_k"] = base.estimates["theta_k"] * d["tk"]
    est["theta_dk"] = np.asarray(gm.f("theta_dk")(est["theta_d"], est["theta_k"])).ravel()
    dist = dict(base.disturbance)
    for k in ("viscous", "coulomb", "bias", "amplitude"):
        dist[k] = base.disturbance[k] * d["dist"]
    sc = dataclasses.replace(base, estimates=est, disturbance=dist, plant_theta_d=theta_plant, tau_limit=limits)
    return sc.with_overrides(scheme=scheme)


def run_metrics(r) -> dict:
    ok = np.isfinite(r.tau).all(axis=1) & np.isfinite(r.qd).all(axis=1)
    mk = (r.t >= 1.0) & (r.t <= 10.0) & ok
    e = (r.xd - r.x)[mk]
    tau = r.tau[ok]
    sat = np.abs(tau) >= r.scenario.tau_limit_vector
    return {"diverged": bool(r.diverged), "diverged_at": r.diverged_at,
            "max_tau": float(np.abs(tau).max()), "tv": float(np.abs(np.diff(tau, axis=0)).sum()),
            "max_qd": float(np.abs(r.qd[ok]).max()),
            "rms_primary": np.sqrt(np.mean(e[:, :2] ** 2, axis=0)).tolist(),
            "rms_subtask": float(np.sqrt(np.mean(e[:, 2] ** 2))),
            "saturation_s": float(r.scenario.h * sat.any(axis=1).sum()),
            "max_abs_theta_d": float(np.abs(r.state["theta_d"][ok]).max())}


def summarize(rows: list[dict]) -> dict:
    mt = np.array([r["max_tau"] for r in rows])
    qd = np.array([r["max_qd"] for r in rows])
    ok = [r for r in rows if not r["diverged"]]
    q = lambda a, p: float(np.percentile(a, p)) if len(a) else float("nan")  # noqa: E731
    prim = np.array([np.hypot(*r["rms_primary"]) for r in ok]) if ok else np.array([])
    return {"runs": len(rows), "diverged": sum(r["diverged"] for r in rows),
            "max_tau_q50": q(mt, 50), "max_tau_q95": q(mt, 95), "max_tau_max": float(mt.max()),
            "frac_max_tau_le_100": float(np.mean(mt <= 100.0)), "all_max_tau_le_200": bool((mt <= 200.0).all()),
            "tv_q50": q(np.array([r["tv"] for r in rows]), 50),
            "max_qd_q50": q(qd, 50), "max_qd_max": float(qd.max()),
            "rms_primary_x_q50": q(np.array([r["rms_primary"][0] for r in ok]), 50),
            "rms_primary_y_q50": q(np.array([r["rms_primary"][1] for r in ok]), 50),
            "rms_primary_norm_q50": q(prim, 50),
            "rms_subtask_q50": q(np.array([r["rms_subtask"] for r in ok]), 50),
            "saturation_s_q50": q(np.array([r["saturation_s"] for r in rows]), 50),
            "max_abs_theta_d": float(max(r["max_abs_theta_d"] for r in rows))}


def figure(results: dict, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.2), squeeze=False)
    for ax, (kind, by) in zip(axs[0], results.items()):
        for key, style in (("ram", dict(color="tab:blue")), ("ram_limits", dict(color="tab:green")),
                           ("ch", dict(color="tab:red"))):
            rows = by[key]
            mt = np.sort([r["max_tau"] for r in rows])
            nd = sum(r["diverged"] for r in rows)
            ax.semilogy(np.arange(1, len(mt) + 1) / len(mt), mt, label=f"{key} ({nd} diverged)", **style)
        ax.axhline(100, color="k", lw=0.8, ls=":")
        ax.axhline(200, color="k", lw=0.8, ls="--")
        ax.set_xlabel("fraction of draws")
        ax.set_ylabel("max |τ| over the run [N m]")
        ax.set_title(f"{kind} class, {len(by['ram'])} draws")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle("Paper scenario at 1 kHz: max |τ| per draw, sorted")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--classes", default="issue,wide")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "robustness")
    args = ap.parse_args(argv)
    base = load_scenario(ROOT / "scenarios" / "paper.toml")
    results, summary = {}, {}
    t0 = time.perf_counter()
    for kind in args.classes.split(","):
        by = {"ram": [], "ch": [], "ram_limits": []}
        for i, d in enumerate(draws(kind, args.draws)):
            theta_plant = None if d["tool"] == 1.0 else tool_theta(base.model, d["tool"])
            for key, scheme, lim in (("ram", "ram", None), ("ch", "ch", None), ("ram_limits", "ram", LIMITS)):
                row = run_metrics(simulate_c(scenario_for(base, d, scheme, theta_plant, lim)))
                row.update(index=i, s=d["s"], tk=d["tk"].tolist(), dist=d["dist"], tool=d["tool"])
                by[key].append(row)
            print(f"\r{kind}: {i + 1}/{args.draws} draws ({time.perf_counter() - t0:.0f} s)", end="",
                  file=sys.stderr, flush=True)
        print(file=sys.stderr)
        results[kind] = by
        summary[kind] = {k: summarize(v) for k, v in by.items()}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "robustness.json").write_text(json.dumps({"seed": SEED, "summary": summary, "runs": results},
                                                         indent=1) + "\n")
    figure(results, args.out / "robustness_max_tau.png")
    keys = ["diverged", "max_tau_q50", "max_tau_q95", "max_tau_max", "frac_max_tau_le_100", "tv_q50",
            "max_qd_q50", "max_qd_max", "rms_primary_x_q50", "rms_primary_y_q50", "rms_subtask_q50",
            "saturation_s_q50", "max_abs_theta_d"]
    for kind, by in summary.items():
        print(f"\n{kind} class, {args.draws} draws (seed {SEED}); RMS on [1,10] s of the runs that held")
        print(f"{'':22s}" + "".join(f"{k:>14s}" for k in by))
        for k in keys:
            vals = [by[s][k] for s in by]
            fmt = (lambda v: f"{v:14d}") if k == "diverged" else (
                lambda v: f"{v * 1e3:14.2f}" if k.startswith("rms_p") else (
                    f"{v * 1e3:14.3f}" if k.startswith("rms_s") else f"{v:14.3g}"))
            print(f"{k + (' [mm]' if k.startswith('rms_p') else ' [1e-3 m2]' if k.startswith('rms_s') else ''):22s}"
                  + "".join(fmt(v) for v in vals))
    print(f"\nwrote {args.out}/robustness.json, robustness_max_tau.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

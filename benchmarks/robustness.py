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
* ``path`` class: the estimates and disturbance of the issue class, and a task the gains were
  not tuned on: the paper's figure-eight (its offsets) shifted by U(-3, 3) cm in each primary
  coordinate, scaled about its centre by U(0.7, 1.2) and sped up by U(0.8, 1.5) (every
  frequency; still 10 s); the subtask row (the squared distance from joint 2 to the tip, which
  the primary's position does not enter) keeps its offset.  q(0) = the paper's q(0) +
  U(-4, 4) deg per joint, independently of the path: the start error x_d(0) - x(q(0)) is
  what the drawn path and q(0) give.  Realistic sensing on every draw
  and on its nominal reference: 0.5 mm camera noise on every task row, one period of
  latency, 2^16-count encoders, q_dot from the backward difference through a 200 Hz
  low-pass (``[sensing]``), the noise seed drawn per draw.  The reference is the paper
  scenario with the same sensing; it is also run with perfect sensing.

For each draw: RAM (default law: bounded resolution, 1 kHz discretization) and C-H on the
same draw, and (issue, wide) RAM with actuator limits of 60, 60, 30 N m.  Reported per scheme:
divergence count, quantiles of max |tau| (per run also when it occurs, and its largest value
in the first second), sum |dtau|, peak |qd|, the primary and subtask RMS on [1, 10] s, and the
saturation time; for the path class also sigma_min of the primary task's Jacobian J1 over
the run and at the peak (how near the run comes to the primary task's own singularity).  Draws come from ``numpy.random.default_rng(SEED)``: the same draws
on every machine.  A figure of max |tau| over the draws and a JSON of every run go to
``--out`` (default results/robustness/); for the path class also a table of every draw
(robustness_path.txt) and a figure of each draw's peak against its time and speed-up
(robustness_path.png).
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
from ramgen.scenario.sensing import Sensing  # noqa: E402

SEED = 20261213
LIMITS = np.array([60.0, 60.0, 30.0])
CLASSES = {
    "issue": dict(s=(0.2, 1.8), tk=(0.6, 1.4), dist=(0.5, 3.0), tool=(1.0, 1.0)),
    "wide": dict(s=(0.1, 2.0), tk=(0.5, 1.5), dist=(0.0, 4.0), tool=(0.5, 2.0)),
    "path": dict(s=(0.2, 1.8), tk=(0.6, 1.4), dist=(0.5, 3.0), tool=(1.0, 1.0),
                 shift=(-0.03, 0.03), scale=(0.7, 1.2), speed=(0.8, 1.5), dq_deg=(-4.0, 4.0)),
}
N_JOINTS, M_PRIMARY = 3, 2   # the paper arm: joints, primary task rows (the path class's draw sizes)


def realistic_sensing(m: int, n: int, seed: int = 0) -> Sensing:
    """The path class's sensing: 0.5 mm camera noise on every task row, one period of
    latency, 2^16-count encoders, q_dot through a 200 Hz filtered difference."""
    return Sensing(vision_noise=(0.5e-3,) * m, vision_latency=1, encoder_counts=(2 ** 16,) * n,
                   velocity_cutoff_hz=200.0, seed=seed)


def draws(kind: str, n: int, seed: int = SEED) -> list[dict]:
    c = CLASSES[kind]
    rng = np.random.default_rng([seed, list(CLASSES).index(kind)])
    out = []
    for _ in range(n):
        d = dict(s=rng.uniform(*c["s"]), tk=rng.uniform(*c["tk"], 6), dist=rng.uniform(*c["dist"]),
                 tool=rng.uniform(*c["tool"]))
        if "shift" in c:
            d.update(shift=rng.uniform(*c["shift"], M_PRIMARY), scale=rng.uniform(*c["scale"]),
                     speed=rng.uniform(*c["speed"]), dq=np.radians(rng.uniform(*c["dq_deg"], N_JOINTS)),
                     noise_seed=int(rng.integers(2 ** 31)))
        out.append(d)
    return out


def task_x(gm, q) -> np.ndarray:
    """x(q) of the true arm (as ramgen.scenario.new computes it: the generated function, no SymPy)."""
    return np.asarray(gm.eval("x", np.asarray(q, float), gm.theta_kb)).ravel()


def start_of(trajectory) -> np.ndarray:
    """x_d(0) of sinusoidal rows (offset, [(amplitude, omega, phase), ...])."""
    return np.array([off + sum(a * np.sin(ph) for a, _, ph in terms) for off, terms in trajectory])


def drawn_path(base, d: dict):
    """(q0, trajectory, info) of a path-class draw (module docstring): the paper's figure-eight
    shifted, scaled about its centre and sped up; the subtask row unchanged; q0 = the paper's
    q(0) + dq, independently of the path."""
    gm = base.model
    rows = []
    for r, (off, terms) in enumerate(base.trajectory):
        if r < M_PRIMARY:   # the figure-eight's centre is its offset
            rows.append((float(off + d["shift"][r]), [(a * d["scale"], w * d["speed"], ph) for a, w, ph in terms]))
        else:
            rows.append((off, list(terms)))
    q0 = np.asarray(base.q0, float) + d["dq"]
    info = dict(q0=q0.tolist(), offsets=[off for off, _ in rows],
                start_error=(start_of(rows) - task_x(gm, q0)).tolist())
    return q0, rows, info


def tool_theta(gm, scale: float) -> np.ndarray:
    """The true theta_d of the arm with its tool's mass scaled: the manifest's parameter
    formulas evaluated at the robot file's physical values (ramgen.model.physical, no SymPy)."""
    from ramgen.model.physical import derived, physical_values
    vals = physical_values(gm)
    vals["me"] *= scale
    return derived(gm, vals)["theta_d"]


def drawn_estimates(base, d: dict) -> tuple[dict, dict]:
    """(estimates, disturbance) of a draw: theta_d(0) = s theta_d, theta_k(0) = the scenario's
    times the drawn factors (one per entry), theta_dk(0) their product, the disturbance's
    friction, bias and amplitude times d["dist"] (also benchmarks/weld_robustness.py's)."""
    gm = base.model
    est = dict(base.estimates)
    est["theta_d"] = d["s"] * gm.theta_d
    est["theta_k"] = np.asarray(base.estimates["theta_k"]) * d["tk"][:len(gm.theta_k)]
    est["theta_dk"] = np.asarray(gm.f("theta_dk")(est["theta_d"], est["theta_k"])).ravel()
    dist = dict(base.disturbance)
    for k in ("viscous", "coulomb", "bias", "amplitude"):
        dist[k] = np.asarray(base.disturbance[k]) * d["dist"]
    return est, dist


def scenario_for(base, d: dict, scheme: str, theta_plant, limits=None, **extra):
    est, dist = drawn_estimates(base, d)
    sc = dataclasses.replace(base, estimates=est, disturbance=dist, plant_theta_d=theta_plant, tau_limit=limits,
                             **extra)
    return sc.with_overrides(scheme=scheme)


def peak(a) -> float:
    return float(np.abs(a).max()) if a.size else float("nan")


def run_metrics(r) -> dict:
    ok = np.isfinite(r.tau).all(axis=1) & np.isfinite(r.qd).all(axis=1)
    mk = (r.t >= 1.0) & (r.t <= 10.0) & ok
    e = (r.xd - r.x)[mk]
    tau = r.tau[ok]
    sat = np.abs(tau) >= r.scenario.tau_limit_vector
    k, j = np.unravel_index(int(np.argmax(np.abs(tau))), tau.shape)
    return {"diverged": bool(r.diverged), "diverged_at": r.diverged_at,
            "max_tau": float(np.abs(tau).max()), "t_max_tau": float(r.t[ok][k]), "joint_max_tau": int(j),
            "max_tau_first_1s": peak(r.tau[ok & (r.t < 1.0)]), "max_tau_after_1s": peak(r.tau[ok & (r.t >= 1.0)]),
            "tv": float(np.abs(np.diff(tau, axis=0)).sum()),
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


def primary_conditioning(r, every: int = 5) -> dict:
    """sigma_min of the true arm's primary-task Jacobian J1 over the run (every k-th period)
    and at the largest |tau|: how near the run comes to the primary task's own singularity."""
    gm = r.scenario.model
    ok = np.isfinite(r.tau).all(axis=1) & np.isfinite(r.q).all(axis=1)
    k = int(np.argmax(np.where(ok[:, None], np.abs(r.tau), 0.0).max(axis=1)))
    Q = np.vstack([r.q[ok][::every], r.q[k]])
    J = np.asarray(gm.f("J").map(len(Q))(Q.T, gm.theta_k))           # (m, n * K), J(q_j) side by side
    J = J.reshape(J.shape[0], len(Q), gm.n).transpose(1, 0, 2)[:, :M_PRIMARY]
    s = np.linalg.svd(J, compute_uv=False).min(axis=1)
    return {"min_sigma_J1": float(s[:-1].min()), "sigma_J1_at_max_tau": float(s[-1])}


def relative_rms(summary: dict, nominal: dict) -> dict:
    """The draws' median primary RMS over the nominal run's, per coordinate and for the norm."""
    x, y = nominal["rms_primary"]
    return {"x": summary["rms_primary_x_q50"] / x, "y": summary["rms_primary_y_q50"] / y,
            "norm": summary["rms_primary_norm_q50"] / float(np.hypot(x, y))}


def figure(results: dict, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.2), squeeze=False)
    for ax, (kind, by) in zip(axs[0], results.items()):
        for key, style in (("ram", dict(color="tab:blue")), ("ram_limits", dict(color="tab:green")),
                           ("ch", dict(color="tab:red"))):
            if key not in by:
                continue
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


def path_figure(rows: list[dict], nominal: dict, path: Path):
    """RAM's max |tau| per path-class draw against the time of its peak and the speed-up."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(12.4, 4.2))
    mt = np.array([r["max_tau"] for r in rows])
    sp = axs[0].scatter([r["t_max_tau"] for r in rows], mt, c=[r["speed"] for r in rows], cmap="viridis", s=14)
    fig.colorbar(sp, ax=axs[0], label="speed-up")
    axs[0].set_xlabel("time of the peak [s]")
    axs[1].scatter([r["speed"] for r in rows], mt, c=[r["scale"] for r in rows], cmap="plasma", s=14)
    fig.colorbar(axs[1].collections[0], ax=axs[1], label="scale")
    axs[1].set_xlabel("speed-up")
    for ax in axs:
        for ref, ls in (("sensing", "-"), ("ideal", "-.")):
            ax.axhline(nominal[ref]["ram"]["max_tau"], color="tab:gray", lw=0.8, ls=ls, label=f"nominal, {ref}")
        ax.axhline(100, color="k", lw=0.8, ls=":")
        ax.axhline(200, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.set_ylabel("RAM: max |τ| over the run [N m]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(f"path class, {len(rows)} draws: RAM's peak torque, realistic sensing")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


PATH_COLUMNS = ("draw", "dx mm", "dy mm", "scale", "speed", "dq1 deg", "dq2 deg", "dq3 deg", "s", "dist",
                "RAM max|tau|", "t peak s", "RAM rms x mm", "RAM rms y mm", "min s(J1)", "C-H max|tau|", "C-H div")


def path_table(by: dict) -> str:
    lines = ["  ".join(f"{c:>12s}" for c in PATH_COLUMNS)]
    for r, c in zip(by["ram"], by["ch"]):
        vals = [r["index"], *(1e3 * np.asarray(r["shift"])), r["scale"], r["speed"], *np.degrees(r["dq"]), r["s"],
                r["dist"], r["max_tau"], r["t_max_tau"], *(1e3 * np.asarray(r["rms_primary"])), r["min_sigma_J1"],
                c["max_tau"], int(c["diverged"])]
        lines.append("  ".join(f"{v:12d}" if isinstance(v, int) else f"{v:12.4g}" for v in vals))
    return "\n".join(lines) + "\n"


def run_path_class(base, n: int, t0: float):
    """The path class's draws and its nominal references (the paper scenario with the same
    sensing, and with perfect sensing): RAM and C-H on each."""
    gm = base.model
    m = len(base.trajectory)
    nominal = {}
    for ref, sens in (("sensing", realistic_sensing(m, gm.n)), ("ideal", Sensing())):
        sc = dataclasses.replace(base, sensing=sens)
        nominal[ref] = {}
        for key in ("ram", "ch"):
            r = simulate_c(sc.with_overrides(scheme=key))
            nominal[ref][key] = {**run_metrics(r), **primary_conditioning(r)}
    by = {"ram": [], "ch": []}
    for i, d in enumerate(draws("path", n)):
        q0, traj, info = drawn_path(base, d)
        extra = dict(q0=q0, trajectory=traj, sensing=realistic_sensing(m, gm.n, d["noise_seed"]))
        for key in by:
            r = simulate_c(scenario_for(base, d, key, None, None, **extra))
            row = {**run_metrics(r), **primary_conditioning(r)}
            row.update(index=i, s=d["s"], tk=d["tk"].tolist(), dist=d["dist"], shift=d["shift"].tolist(),
                       scale=d["scale"], speed=d["speed"], dq=d["dq"].tolist(), noise_seed=d["noise_seed"], **info)
            by[key].append(row)
        print(f"\rpath: {i + 1}/{n} draws ({time.perf_counter() - t0:.0f} s)", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return by, nominal


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", "--draws", dest="draws", type=int, default=200, help="draws per class (default 200)")
    ap.add_argument("--classes", default="issue,wide,path")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "robustness")
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper.toml",
                    help="the base scenario (default: the paper's; a modified copy to try other gains)")
    args = ap.parse_args(argv)
    base = load_scenario(args.scenario)
    results, summary, nominal = {}, {}, {}
    t0 = time.perf_counter()
    for kind in args.classes.split(","):
        if kind == "path":
            by, nominal = run_path_class(base, args.draws, t0)
            results[kind] = by
            summary[kind] = {k: summarize(v) for k, v in by.items()}
            for k, v in summary[kind].items():
                v["rms_primary_vs_nominal"] = {ref: relative_rms(v, nominal[ref][k]) for ref in nominal}
            continue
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
    doc = {"seed": SEED, "summary": summary, "runs": results}
    if nominal:
        doc["nominal_path_class"] = nominal
    (args.out / "robustness.json").write_text(json.dumps(doc, indent=1) + "\n")
    figure(results, args.out / "robustness_max_tau.png")
    wrote = ["robustness.json", "robustness_max_tau.png"]
    if "path" in results:
        (args.out / "robustness_path.txt").write_text(path_table(results["path"]))
        path_figure(results["path"]["ram"], nominal, args.out / "robustness_path.png")
        wrote += ["robustness_path.txt", "robustness_path.png"]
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
        if kind == "path":
            for ref in nominal:
                print(f"{'rms x, y / nom. ' + ref:22s}" + "".join(
                    f"{by[s]['rms_primary_vs_nominal'][ref]['x']:7.2f}{by[s]['rms_primary_vs_nominal'][ref]['y']:7.2f}"
                    for s in by))
            for ref, runs in nominal.items():
                print(f"nominal ({'realistic' if ref == 'sensing' else 'perfect'} sensing): " + "; ".join(
                    f"{s} max|tau| {v['max_tau']:.3g} N m, rms x, y {v['rms_primary'][0] * 1e3:.2f}, "
                    f"{v['rms_primary'][1] * 1e3:.2f} mm" for s, v in runs.items()))
            worst = sorted(results["path"]["ram"], key=lambda r: -r["max_tau"])[:5]
            print("RAM's largest peaks: " + "; ".join(
                f"draw {r['index']} {r['max_tau']:.0f} N m at {r['t_max_tau']:.2f} s (joint {r['joint_max_tau'] + 1}, "
                f"sigma_min(J1) {r['sigma_J1_at_max_tau']:.3f})"
                for r in worst))
    print(f"\nwrote {args.out}/" + ", ".join(wrote))
    return 0


if __name__ == "__main__":
    sys.exit(main())

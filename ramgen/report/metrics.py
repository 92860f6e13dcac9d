"""Metrics of a simulation run, all measured from the recorded time series."""
from __future__ import annotations

import numpy as np

from ramgen.model.loader import task_rows as model_task_rows
from ramgen.report.health import health
from ramgen.sim.simulate import Result

PAPER_WINDOWS = ((0.0, 10.0), (1.0, 10.0), (1.0, 4.5), (4.5, 6.0), (6.0, 10.0))   # the paper's Section 4


def intervals(t: np.ndarray, flag: np.ndarray, h: float) -> list[list[float]]:
    """Maximal time intervals [start, end) on which flag holds (end = last true sample + h)."""
    out, start = [], None
    for ti, f in zip(t, flag):
        if f and start is None:
            start = ti
        elif not f and start is not None:
            out.append([float(start), float(ti)])
            start = None
    if start is not None:
        out.append([float(start), float(t[-1] + h)])
    return out


def singular_windows(r: Result, eps: float, min_length: float = 0.0, level: int = 0) -> list[list[float]]:
    """Where sigma of J_i N_{i-1} (the inverted projected Jacobian of lower level i = level + 2;
    J1 with a single task) is below eps."""
    sig = r.diag["sigma"][:, level]
    ok = np.isfinite(sig)
    w = intervals(r.t[ok], sig[ok] < eps, r.scenario.h)
    return [iv for iv in w if iv[1] - iv[0] >= min_length]


def main_singular_window(r: Result, eps: float, level: int = 0):
    """The longest singular interval (the paper's shaded window) of a lower level, or None."""
    w = singular_windows(r, eps, level=level)
    return max(w, key=lambda iv: iv[1] - iv[0]) if w else None


def stored_every(runs) -> list[int]:
    """The K > 1 of runs that stored only every K-th period (``--save-every``), sorted; [] when
    every run stored every period."""
    return sorted({int(r.meta.get("save_every", 1)) for r in runs} - {1})


def _stats(e: np.ndarray) -> dict:
    ok = np.isfinite(e).all(axis=1)
    if not ok.any():
        return {"rms": [None] * e.shape[1], "max": [None] * e.shape[1]}
    e = e[ok]
    return {"rms": np.sqrt(np.mean(e ** 2, axis=0)).tolist(), "max": np.max(np.abs(e), axis=0).tolist()}


def task_error_stats(r: Result, t0: float, t1: float) -> dict:
    mk = (r.t >= t0) & (r.t <= t1)
    return _stats((r.xd - r.x)[mk])


def task_rows(gm) -> list[tuple[str, str]]:
    """(name, unit) of every task row (``ramgen.model.loader.task_rows``)."""
    return [(r.name, r.unit) for r in model_task_rows(gm.tasks)]


def window_stats(r: Result, a: float, b: float) -> dict:
    """Error statistics on [a, b], cut at the run's end or its divergence: the real end
    is in ``end_s`` and ``label`` (e.g. [1,4.644] when the run diverged at 4.644 s)."""
    end = min(b, r.scenario.duration)
    cut = bool(r.diverged and r.diverged_at is not None and r.diverged_at < end)
    if cut:
        end = r.diverged_at
    st = task_error_stats(r, a, end)
    st.update(start_s=a, end_s=float(end), label=f"[{a:g},{round(float(end), 3):g}]",
              cut_by_divergence=cut, empty=bool(end < a))
    return st


def identifiable_sums(gm) -> list[tuple[int, ...]]:
    """Groups of theta_d indices merged in the coupling structure (same j, several i)."""
    groups = []
    for entry in gm.manifest["coupling"]:
        ids = tuple(sorted({i for i, _ in entry["pairs"]}))
        if len(ids) > 1 and ids not in groups:
            groups.append(ids)
    return groups


def windows(r: Result) -> tuple:
    """The run's error windows: the scenario's [metrics] windows, or, following the run, the
    whole run [0, T], the run after its start [t1, T] (t1 = min(1 s, T/2), as the verdict's
    settling, ramgen.report.health) and, where the first lower level has a singular window
    [s0, s1] (its longest, to the millisecond) inside (t1, T): [t1, s0], [s0, s1], [s1, T]."""
    sc = r.scenario
    if sc.windows is not None:
        return sc.windows
    T = sc.duration
    t1 = min(1.0, T / 2)
    out = [(0.0, T), (t1, T)]
    if len(sc.model.levels) > 1:
        w = main_singular_window(r, float(sc.gains["eps"][0, 0]))
        if w is not None:
            s0, s1 = round(w[0], 3), round(min(w[1], T), 3)
            if t1 < s0 < s1 < T:
                out += [(t1, s0), (s0, s1), (s1, T)]
    return tuple(out)


def headline_window(task_errors: dict) -> str:
    """The key of a run's headline window: its second (the run after its start: [1,10] of a
    10 s run with the paper's windows or its own, [min(1, T/2), T] with its own) where the run
    reached into it, else its first."""
    keys = [k for k in task_errors if k != "run"]
    if len(keys) > 1 and task_errors[keys[1]]["rms"][0] is not None:
        return keys[1]
    return keys[0]


def run_metrics(r: Result) -> dict:
    """The tracking, torque and divergence metrics of a run and its verdict (``health``): what
    every run reports (metrics.json, and each row of a sweep, whose runs record no state rows:
    their verdict judges no joint limits)."""
    sc = r.scenario
    wins = windows(r)
    errors = {f"[{a:g},{b:g}]": window_stats(r, a, b) for a, b in wins}
    if sc.duration > max(b for _, b in wins):   # a run longer than its windows also gets its whole length
        errors["run"] = window_stats(r, 0.0, sc.duration)
    tau = r.tau[np.isfinite(r.tau).all(axis=1)]
    if "max_abs_tau" in r.meta:   # every period, also where only every K-th one is stored
        max_tau, dtau = r.meta["max_abs_tau"], r.meta["sum_abs_dtau"]
    else:
        max_tau = np.max(np.abs(tau), axis=0).tolist() if len(tau) else [None] * r.tau.shape[1]
        dtau = np.sum(np.abs(np.diff(tau, axis=0)), axis=0).tolist()
    return {"task_errors": errors, "max_abs_tau": max_tau, "sum_abs_dtau": dtau,
            "diverged": bool(r.diverged), "diverged_at_s": r.diverged_at,
            "divergence_reason": r.divergence_reason, "wall_time_s": r.wall_time,
            "health": health(r)}


def compute_metrics(r: Result) -> dict:
    sc, gm = r.scenario, r.scenario.model
    eps = float(sc.gains["eps"][0, 0])
    rows = task_rows(gm)
    row_names = [nm for nm, _ in rows]
    core = run_metrics(r)
    errors, max_tau, dtau = core["task_errors"], core["max_abs_tau"], core["sum_abs_dtau"]
    mu_stats = _mu_stats(r.diag["mu"][:, 0])
    # per lower level i = 2..k (the top-level keys are level 2's, or level 1's with one task)
    per_level = [{"level": c + 2, "singular_windows": singular_windows(r, eps, level=c),
                  "main_singular_window": main_singular_window(r, eps, level=c),
                  "mu": _mu_stats(r.diag["mu"][:, c])}
                 for c in range(r.diag["mu"].shape[1])] if len(gm.levels) > 1 else []
    tau = r.tau[np.isfinite(r.tau).all(axis=1)]
    every = int(r.meta.get("save_every", 1))
    th_d = r.state["theta_d"]
    th_k = r.state["theta_k"]
    last = np.where(np.isfinite(th_d).all(axis=1))[0][-1]
    names_d = gm.names("theta_d")
    est = {
        "theta_d": {"names": names_d, "final": th_d[last].tolist(), "true": gm.theta_d.tolist()},
        "theta_k": {"names": gm.names("theta_k"), "final": th_k[last].tolist(), "true": gm.theta_k.tolist()},
    }
    # theta_d entries that share their dM slice only ever act as their sum (e.g. theta_d4 +
    # theta_d6 of the paper's arm): read them off the merged coupling columns
    for group in identifiable_sums(gm):
        key = "+".join(names_d[i] for i in group)
        est[key] = {"final": float(sum(th_d[last, i] for i in group)),
                    "true": float(sum(gm.theta_d[i] for i in group))}
    if "D" in r.state:
        est["D"] = {"final": r.state["D"][last].tolist()}
    out = {
        "scenario": sc.source, "robot": gm.name, "scheme": sc.options.scheme, "law": sc.options.law,
        "resolution": sc.options.resolution, "rate_hz": sc.rate, "duration_s": sc.duration,
        "substeps": sc.substeps, "plant": r.meta.get("plant", "builtin"), "task_rows": row_names,
        "task_errors": errors,
        "singular_windows": singular_windows(r, eps),
        "main_singular_window": main_singular_window(r, eps),
        "mu": mu_stats,
        "levels": per_level,
        "max_abs_tau": max_tau,
        # the law's torque before shaping and actuator limits, and the time each joint spends
        # at its limit (the plant applies the command clipped to +-tau_limit); over the stored
        # periods (every save_every-th)
        "max_abs_tau_law": np.max(np.abs(r.diag["tau"][np.isfinite(r.diag["tau"]).all(axis=1)]), axis=0).tolist(),
        "saturation_time_s": (every * sc.h * np.sum(np.abs(tau) >= sc.tau_limit_vector, axis=0)).tolist(),
        "max_abs_qd": float(np.max(np.abs(r.qd[np.isfinite(r.qd).all(axis=1)]))),
        "sum_abs_dtau": dtau,
        "save_every": every,
        "estimates": est,
        "diverged": bool(r.diverged), "diverged_at_s": r.diverged_at, "divergence_reason": r.divergence_reason,
        "wall_time_s": r.wall_time,
        "units": {"task_errors": dict(rows), "max_abs_tau": "N m", "sum_abs_dtau": "N m",
                  "max_abs_tau_law": "N m", "saturation_time_s": "s", "max_abs_qd": "rad/s",
                  "singular_windows": "s", "main_singular_window": "s", "diverged_at_s": "s",
                  "rate_hz": "Hz", "duration_s": "s", "wall_time_s": "s", "mu": "1",
                  "estimates": "SI (per parameter: kg m^2, kg m, m, m^2; D in N m)",
                  "max_norm_P": "1 (Frobenius norm of the gain matrix)"},
    }
    out["health"] = core["health"]
    out["units"]["health"] = "margins: clipped fraction 1, primary error its task's unit, q_room rad or m, qd_ratio 1"
    if "P_d" in r.state:
        okp = np.isfinite(r.state["P_d"]).all(axis=1)
        out["max_norm_P"] = {k: float(np.max(np.linalg.norm(r.state[k][okp], axis=1))) for k in ("P_d", "P_k")}
    return out


def _mu_stats(mu: np.ndarray) -> dict:
    ok = np.isfinite(mu)
    return {"min": float(np.min(mu[ok])), "mean": float(np.mean(mu[ok])),
            "fraction_below_0.5": float(np.mean(mu[ok] < 0.5)),
            "fraction_equal_1": float(np.mean(mu[ok] == 1.0)),
            "crossings_of_0.5": int(np.count_nonzero(np.diff((mu[ok] < 0.5).astype(int))))}


def table(metrics: list[dict]) -> str:
    """A plain-text table of the headline metrics, one column per run; every row names its unit."""
    rows = []
    heads = [f"{m['scheme']}/{m['law']} {m['rate_hz']:g} Hz" for m in metrics]
    rows.append(("", heads))
    names = metrics[0]["task_rows"]
    units = metrics[0]["units"]["task_errors"]
    shown = set()
    order = ["run"] + [w for w in metrics[0]["task_errors"] if w != "run"]
    order += [w for m in metrics[1:] for w in m["task_errors"] if w not in order]
    for w in order:
        labels = {m["task_errors"][w]["label"] for m in metrics if w in m["task_errors"]}
        wl = w if labels == {w} or not labels else "/".join(sorted(labels))
        if all(m["task_errors"].get(w, {}).get("empty", True) for m in metrics) or wl in shown:
            continue   # the window lies beyond every run, or a shorter run made it the same as another
        shown.add(wl)
        for i, nm in enumerate(names):
            vals = []
            for m in metrics:
                st = m["task_errors"].get(w)
                vals.append("-" if st is None or st["rms"][i] is None else f"{st['rms'][i]:.3e}")
            rows.append((f"RMS {nm} {wl} [{units[nm]}]", vals))
    for i in range(len(metrics[0]["max_abs_tau"])):
        rows.append((f"max|tau{i + 1}| [N m]", [f"{m['max_abs_tau'][i]:.2f}" for m in metrics]))
    for i in range(len(metrics[0]["sum_abs_dtau"])):
        rows.append((f"sum|dtau{i + 1}| [N m]", [f"{m['sum_abs_dtau'][i]:.1f}" for m in metrics]))
    rows.append(("singular window [s]", [
        "-" if m["main_singular_window"] is None else
        f"{m['main_singular_window'][0]:.3f}-{m['main_singular_window'][1]:.3f}" for m in metrics]))
    rows.append(("mu min / mean [1]", [f"{m['mu']['min']:.3f} / {m['mu']['mean']:.3f}" for m in metrics]))
    for lv in range(1, min(len(m.get("levels", [])) for m in metrics)):   # levels 3..k
        rows.append((f"level {lv + 2} singular window [s]", [
            "-" if (w := m["levels"][lv]["main_singular_window"]) is None else f"{w[0]:.3f}-{w[1]:.3f}"
            for m in metrics]))
        rows.append((f"level {lv + 2} mu min / mean [1]", [
            f"{m['levels'][lv]['mu']['min']:.3f} / {m['levels'][lv]['mu']['mean']:.3f}" for m in metrics]))
    rows.append(("diverged [s]", [("at %.3f" % m["diverged_at_s"]) if m["diverged"] else "no" for m in metrics]))
    if any("health" in m for m in metrics):
        rows.append(("limits (clip, error, q, qd)", [
            "-" if "health" not in m else "ok" if not m["health"]["problems"] else
            ", ".join(p["what"] for p in m["health"]["problems"]) for m in metrics]))
    sums = [k for k in metrics[0]["estimates"] if "+" in k and all(k in m["estimates"] for m in metrics)]
    for key in sums:
        rows.append((f"{key} (true {metrics[0]['estimates'][key]['true']:.4f})",
                     [f"{m['estimates'][key]['final']:.4f}" for m in metrics]))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(max(len(v) for v in r[1]) for r in rows)
    lines = []
    for label, vals in rows:
        lines.append(label.ljust(w0) + "  " + "  ".join(v.rjust(w1) for v in vals))
    return "\n".join(lines)

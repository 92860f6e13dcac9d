"""Metrics of a simulation run, all measured from the recorded time series."""
from __future__ import annotations

import numpy as np

from .simulate import Result

WINDOWS = ((0.0, 10.0), (1.0, 10.0), (1.0, 4.5), (4.5, 6.0), (6.0, 10.0))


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


def singular_windows(r: Result, eps: float, min_length: float = 0.0) -> list[list[float]]:
    """Where sigma of J2 N1 (the inverted projected Jacobian) is below eps."""
    sig = r.diag["sigma"][:, 0]
    ok = np.isfinite(sig)
    w = intervals(r.t[ok], sig[ok] < eps, r.scenario.h)
    return [iv for iv in w if iv[1] - iv[0] >= min_length]


def main_singular_window(r: Result, eps: float):
    """The longest singular interval (the paper's shaded window), or None."""
    w = singular_windows(r, eps)
    return max(w, key=lambda iv: iv[1] - iv[0]) if w else None


def _stats(e: np.ndarray) -> dict:
    ok = np.isfinite(e).all(axis=1)
    if not ok.any():
        return {"rms": [None] * e.shape[1], "max": [None] * e.shape[1]}
    e = e[ok]
    return {"rms": np.sqrt(np.mean(e ** 2, axis=0)).tolist(), "max": np.max(np.abs(e), axis=0).tolist()}


def task_error_stats(r: Result, t0: float, t1: float) -> dict:
    mk = (r.t >= t0) & (r.t <= t1)
    return _stats((r.xd - r.x)[mk])


def identifiable_sums(gm) -> list[tuple[int, ...]]:
    """Groups of theta_d indices merged in the coupling structure (same j, several i)."""
    groups = []
    for entry in gm.manifest["coupling"]:
        ids = tuple(sorted({i for i, _ in entry["pairs"]}))
        if len(ids) > 1 and ids not in groups:
            groups.append(ids)
    return groups


def compute_metrics(r: Result) -> dict:
    sc, gm = r.scenario, r.scenario.model
    eps = float(sc.gains["eps"][0, 0])
    row_names = []
    for t in gm.tasks:
        row_names += [f"{t['name']}[{i}]" for i in range(t["dim"])] if t["dim"] > 1 else [t["name"]]
    errors = {f"[{a:g},{b:g}]": task_error_stats(r, a, b) for a, b in WINDOWS}
    mu = r.diag["mu"][:, 0]
    okmu = np.isfinite(mu)
    mu_stats = {
        "min": float(np.min(mu[okmu])), "mean": float(np.mean(mu[okmu])),
        "fraction_below_0.5": float(np.mean(mu[okmu] < 0.5)),
        "fraction_equal_1": float(np.mean(mu[okmu] == 1.0)),
        "crossings_of_0.5": int(np.count_nonzero(np.diff((mu[okmu] < 0.5).astype(int)))),
    }
    tau = r.tau[np.isfinite(r.tau).all(axis=1)]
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
        "substeps": sc.substeps, "task_rows": row_names, "task_errors": errors,
        "singular_windows": singular_windows(r, eps),
        "main_singular_window": main_singular_window(r, eps),
        "mu": mu_stats,
        "max_abs_tau": np.max(np.abs(tau), axis=0).tolist(),
        # the law's torque before shaping and actuator limits, and the time each joint spends
        # at its limit (the plant applies the command clipped to +-tau_limit)
        "max_abs_tau_law": np.max(np.abs(r.diag["tau"][np.isfinite(r.diag["tau"]).all(axis=1)]), axis=0).tolist(),
        "saturation_time_s": (sc.h * np.sum(np.abs(tau) >= sc.tau_limit_vector, axis=0)).tolist(),
        "max_abs_qd": float(np.max(np.abs(r.qd[np.isfinite(r.qd).all(axis=1)]))),
        "sum_abs_dtau": np.sum(np.abs(np.diff(tau, axis=0)), axis=0).tolist(),
        "estimates": est,
        "diverged": bool(r.diverged), "diverged_at_s": r.diverged_at, "divergence_reason": r.divergence_reason,
        "wall_time_s": r.wall_time,
    }
    if "P_d" in r.state:
        okp = np.isfinite(r.state["P_d"]).all(axis=1)
        out["max_norm_P"] = {k: float(np.max(np.linalg.norm(r.state[k][okp], axis=1))) for k in ("P_d", "P_k")}
    return out


def table(metrics: list[dict]) -> str:
    """A plain-text table of the headline metrics, one column per run."""
    rows = []
    heads = [f"{m['scheme']}/{m['law']} {m['rate_hz']:g} Hz" for m in metrics]
    rows.append(("", heads))
    names = metrics[0]["task_rows"]
    for w in ("[0,10]", "[1,10]", "[1,4.5]", "[4.5,6]", "[6,10]"):
        for i, nm in enumerate(names):
            vals = []
            for m in metrics:
                st = m["task_errors"].get(w)
                vals.append("-" if st is None or st["rms"][i] is None else f"{st['rms'][i]:.3e}")
            rows.append((f"RMS {nm} {w}", vals))
    for i in range(len(metrics[0]["max_abs_tau"])):
        rows.append((f"max|tau{i + 1}| [Nm]", [f"{m['max_abs_tau'][i]:.2f}" for m in metrics]))
    for i in range(len(metrics[0]["sum_abs_dtau"])):
        rows.append((f"sum|dtau{i + 1}| [Nm]", [f"{m['sum_abs_dtau'][i]:.1f}" for m in metrics]))
    rows.append(("singular window [s]", [
        "-" if m["main_singular_window"] is None else
        f"{m['main_singular_window'][0]:.3f}-{m['main_singular_window'][1]:.3f}" for m in metrics]))
    rows.append(("mu min / mean", [f"{m['mu']['min']:.3f} / {m['mu']['mean']:.3f}" for m in metrics]))
    rows.append(("diverged", [("at %.3f s" % m["diverged_at_s"]) if m["diverged"] else "no" for m in metrics]))
    if all("theta_d4+theta_d6" in m["estimates"] for m in metrics):
        rows.append(("theta_d4+theta_d6 (true %.4f)" % metrics[0]["estimates"]["theta_d4+theta_d6"]["true"],
                     [f"{m['estimates']['theta_d4+theta_d6']['final']:.4f}" for m in metrics]))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(max(len(v) for v in r[1]) for r in rows)
    lines = []
    for label, vals in rows:
        lines.append(label.ljust(w0) + "  " + "  ".join(v.rjust(w1) for v in vals))
    return "\n".join(lines)

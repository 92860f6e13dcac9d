"""Statistics of sweep rows shared by the summary and the figures: binomial intervals,
the primary task's RMS of a row, whether a run held, the bins of a swept field."""
from __future__ import annotations

import json
import math

import numpy as np


def wilson(k: int, n: int, z: float = 1.959963984540054) -> list:
    """The Wilson score interval of a binomial proportion k / n (95 % by default)."""
    if n == 0:
        return [None, None]
    ph = k / n
    den = 1 + z * z / n
    c = (ph + z * z / (2 * n)) / den
    hw = z * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n)) / den
    return [max(0.0, min(ph, c - hw)), min(1.0, max(ph, c + hw))]   # round-off kept off the wrong side


def held(row) -> bool:
    """A run that did not diverge and passed the verdict of ramgen.report.health (command
    clipped within [limits] clip_fraction, primary error within task_error after settling);
    rows recorded before the verdict existed count by divergence alone."""
    return not row["diverged"] and row.get("health", {"ok": True})["ok"]


def primary_rms(row, window, rows_primary) -> float:
    """RMS of the primary task's error vector (x1: the tip distance) on the window; inf
    when the run diverged or the window holds no finite sample."""
    if row["diverged"]:
        return math.inf
    rms = row["task_errors"][window]["rms"]
    vals = [rms[i] for i in rows_primary]
    if any(v is None for v in vals):
        return math.inf
    return math.sqrt(sum(v * v for v in vals))


def field_bins(e, values):
    """Group labels of a swept field's values: each value of grid/choice, else 6 quantile bins."""
    if e.dist in ("grid", "choice"):
        labels = [json.dumps(v) for v in values]
        order = [json.dumps(v) for v in e.args["values"]]
        return labels, list(dict.fromkeys(order))
    v = np.asarray(values, dtype=float)
    edges = np.unique(np.quantile(v, np.linspace(0, 1, 7)))
    idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, max(0, len(edges) - 2))
    names = [f"[{edges[i]:.4g}, {edges[i + 1]:.4g}]" for i in range(len(edges) - 1)] or [f"{v[0]:.4g}"]
    return [names[i] for i in idx], names

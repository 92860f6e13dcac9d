"""Figures like the paper's Figs 5-7, drawn from measured runs (PNG), for any task list.

Each run's panels shade every singular window of that run that metrics.json lists (σ < ε of
the Jacobian it inverts, per lower level) and mark where it diverged.  A run that stored only
every K-th period says so in each figure's title.  Estimates of more than MAX_CURVES entries
are drawn as the median and largest relative error over the entries, not one line each."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from ramgen.report.metrics import identifiable_sums, singular_windows, stored_every  # noqa: E402
from ramgen.model.loader import task_rows  # noqa: E402
from ramgen import tasks as registry  # noqa: E402
from ramgen.sim.simulate import Result  # noqa: E402

STYLE = {"ram": dict(color="tab:blue", lw=1.3), "ch": dict(color="tab:red", lw=1.0, ls="--")}
LABEL = {"ram": "RAM", "ch": "C-H"}


def _label(r: Result) -> str:
    o = r.scenario.options
    extra = "" if o.scheme == "ch" else f" ({o.law} law)"
    return f"{LABEL[o.scheme]}{extra}, {r.scenario.rate:g} Hz"


def _sigma_name(r: Result, level: int = 0) -> str:
    """What sigma is the singular value of, for this run (lower level level + 2)."""
    if len(r.scenario.model.levels) == 1:
        return "Ĵ1"
    i = level + 2
    return f"Ĵ{i}" if r.scenario.options.resolution == "alternative" else f"Ĵ{i}N̂{i - 1}"


def _levels(r: Result) -> int:
    """Number of per-level diagnostic columns (lower levels; 1 with a single task)."""
    return r.diag["sigma"].shape[1]


def _windows(r: Result, level: int = 0) -> list[list[float]]:
    """Every singular window of the run's lower level, as metrics.json lists them (each scheme
    inverts its own Jacobian)."""
    return singular_windows(r, float(r.scenario.gains["eps"][0, 0]), level=level)


def _stored_note(runs: list[Result]) -> str:
    """'' when every run stored every period, else what was stored (for a figure's title)."""
    every = stored_every(runs)
    if not every:
        return ""
    return "\n(stored series: 1 period in " + " / ".join(map(str, every)) + ")"


LEVEL_SHADES = ("#f3e0c0", "#d8e8f3", "#e3f0d8")
SHADE = {"ram": dict(color="0.85"), "ch": dict(facecolor="none", edgecolor="tab:red", hatch="///", lw=0.0,
                                               alpha=0.5)}


def _mark(ax, runs: list[Result]):
    """Shade each run's singular windows (every one, one legend entry per run and level) and
    mark where a run diverged."""
    for r in runs:
        sch = r.scenario.options.scheme
        for lv in range(_levels(r)):   # each lower level's own windows, a lighter shade further down
            who = f", {LABEL[sch]}" if len(runs) > 1 else ""
            style = dict(SHADE[sch])
            if lv and sch == "ram":
                style["color"] = LEVEL_SHADES[(lv - 1) % len(LEVEL_SHADES)]
            for k, win in enumerate(_windows(r, lv)):
                label = f"σ({_sigma_name(r, lv)}) < ε{who}" if k == 0 else "_nolegend_"
                ax.axvspan(win[0], win[1], zorder=0, label=label, **style)
        if r.diverged and r.diverged_at is not None:
            ax.axvline(r.diverged_at, color="k", lw=1.0, ls="-.",
                       label=f"{LABEL[sch]} diverged, t = {r.diverged_at:.3f} s")


def _rows(gm):
    """(title, axis label, unit, column, scale) of every task row: the error plotted is
    scale * (x_d - x)[:, column], in its kind's plotted unit (ramgen.tasks: PLOT)."""
    out = []
    for r in task_rows(gm.tasks):
        unit, scale = registry.kind(r.kind).PLOT
        if r.unit == "m" and unit == "rad":   # a joint task on a prismatic joint: metres as they are
            unit, scale = "m", 1.0
        if r.unit == "1" and unit != "1":   # a dimensionless component read as an angle
            unit = f"{unit}: {scale:.4g} × the component, which metrics.json gives in 1"
        out.append((f"task {r.task} ({r.what})", f"x̃ ({r.name})", unit, r.column, scale))
    return out


def fig5(runs: list[Result], path: Path):
    """One panel per task row (its error), and the tip path in the plane where a task is
    the tip position."""
    gm = runs[0].scenario.model
    rows = _rows(gm)
    tip = next((t["row"] for t in gm.tasks if registry.kind(t["kind"]).PLANE_PATH), None)
    panels = len(rows) + (tip is not None)
    ncol = 1 if panels == 1 else 2
    nrow = -(-panels // ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(6 * ncol, 4 * nrow), squeeze=False)
    letters = "abcdefghijklmnop"
    for i, (title, ylab, unit, col, scale) in enumerate(rows):
        ax = axs.flat[i]
        _mark(ax, runs)
        for r in runs:
            ax.plot(r.t, scale * (r.xd[:, col] - r.x[:, col]), label=_label(r), **STYLE[r.scenario.options.scheme])
        ax.set_title(f"({letters[i]}) error of {title}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{ylab} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if tip is not None:
        ax = axs.flat[len(rows)]
        ax.plot(runs[0].xd[:, tip], runs[0].xd[:, tip + 1], color="k", lw=2.5, alpha=0.35, label="desired")
        for r in runs:
            ax.plot(r.x[:, tip], r.x[:, tip + 1], label=_label(r), **STYLE[r.scenario.options.scheme])
        ax.set_title(f"({letters[len(rows)]}) tip position in the X-Y plane")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axs.flat)[panels:]:
        ax.set_visible(False)
    fig.suptitle("Multi-task tracking (cf. Fig. 5)" + _stored_note(runs))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig6(runs: list[Result], path: Path):
    """Commanded joint torques, one panel per run."""
    fig, axs = plt.subplots(len(runs), 1, figsize=(11, 3.6 * len(runs)), squeeze=False)
    for k, (ax, r) in enumerate(zip(axs[:, 0], runs)):
        _mark(ax, [r])
        for j in range(r.tau.shape[1]):
            ax.plot(r.t, r.tau[:, j], lw=1.0, label=f"τ{j + 1}")
        ax.set_title(f"({'abcdefgh'[k]}) commanded joint torques, {_label(r)}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("τ [N m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=4)
    fig.suptitle("Joint commanded torques (cf. Fig. 6)" + _stored_note(runs))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


MAX_CURVES = 8   # more estimates than this are summarized (a legend of 43 entries covers the plot)


def _estimate_curves(r: Result, key: str) -> tuple[list, bool]:
    """(label, estimate series, true value) per plotted entry; theta_d entries that act only
    through their sum are that sum.  Also whether such sums were formed."""
    gm = r.scenario.model
    names, true, est = gm.names(key), gm.true(key), r.state[key]
    curves = []
    groups = identifiable_sums(gm) if key == "theta_d" else []
    grouped = {i for g in groups for i in g}
    for j, nm in enumerate(names):
        if j not in grouped:
            curves.append((nm.replace("theta_", "θ"), est[:, j], float(true[j])))
    for g in groups:
        curves.append(("+".join(names[i].replace("theta_", "θ") for i in g),
                       est[:, list(g)].sum(axis=1), float(true[list(g)].sum())))
    return curves, bool(groups)


def relative_errors(curves) -> tuple[np.ndarray, int]:
    """|estimate - true| / |true| per time (rows) and entry (columns) over the entries whose true
    value is not zero, and the number of entries left out (true value zero)."""
    keep = [(y, yt) for _, y, yt in curves if yt != 0.0]
    if not keep:
        return np.zeros((len(curves[0][1]) if curves else 0, 0)), len(curves)
    err = np.column_stack([np.abs(y - yt) / abs(yt) for y, yt in keep])
    return err, len(curves) - len(keep)


def _estimates(ax, r: Result, key: str, title: str):
    """Estimates as solid lines, their true values dotted in the same colour; more than
    MAX_CURVES entries as the median and largest relative error over the entries."""
    curves, summed = _estimate_curves(r, key)
    note = " (sums where only the sum is identifiable)" if summed else ""
    if len(curves) > MAX_CURVES:
        err, zero = relative_errors(curves)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # a diverged run's all-NaN periods
            ax.plot(r.t, np.nanmedian(err, axis=1), lw=1.3, label=f"median over {err.shape[1]} entries")
            ax.plot(r.t, np.nanmax(err, axis=1), lw=1.0, label="largest")
        if zero:
            ax.plot([], [], " ", label=f"({zero} with true value 0 left out)")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.set_title(f"{title}: |θ̂ − θ|/|θ|, {len(curves)} entries{note}")
        ax.set_ylabel("relative error [1]")
    else:
        for label, y, y_true in curves:
            line, = ax.plot(r.t, y, lw=1.0, label=label)
            ax.axhline(y_true, color=line.get_color(), lw=0.9, ls=":")
        h, lab = ax.get_legend_handles_labels()
        h.append(Line2D([], [], color="0.3", lw=0.9, ls=":"))
        lab.append("true value (dotted, same colour)")
        ax.legend(h, lab, fontsize=7, ncol=2)
        ax.set_title(title + note)
        ax.set_ylabel("estimate [SI]")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)


def fig7(r: Result, path: Path):
    """(a) damping and sigma (and mu), (b) bound estimates, (c) theta_d, (d) theta_k."""
    gm = r.scenario.model
    fig, axs = plt.subplots(2, 2, figsize=(12, 8))
    ax = axs[0, 0]
    _mark(ax, [r])
    for lv in range(_levels(r)):
        tag = f", level {lv + 2}" if _levels(r) > 1 else ""
        ax.plot(r.t, r.diag["sigma"][:, lv], label=f"σ of {_sigma_name(r, lv)}")
        ax.plot(r.t, r.diag["damping"][:, lv], label=f"damping λ_G{tag}")
    ax.axhline(float(r.scenario.gains["eps"][0, 0]), color="k", lw=0.8, ls=":", label="ε")
    ax.set_ylabel("σ, λ_G [1]")
    ax.set_xlabel("t [s]")
    ax2 = ax.twinx()
    for lv in range(_levels(r)):
        ax2.plot(r.t, r.diag["mu"][:, lv], color=("tab:green", "tab:olive", "tab:cyan")[lv % 3], lw=0.8,
                 alpha=0.7, label=f"μ{lv + 2}" if _levels(r) > 1 else "μ")
    ax2.set_ylabel("μ [1]")
    ax2.set_ylim(-0.05, 1.05)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper right")
    ax.set_title("(a) damping factor and singular value")
    ax.grid(alpha=0.3)
    ax = axs[0, 1]
    if "D" in r.state:
        _mark(ax, [r])
        for j in range(gm.n):
            ax.plot(r.t, r.state["D"][:, j], label=f"D̂{j + 1}")
        ax.legend(fontsize=8)
        ax.set_title("(b) estimates of the disturbance bounds")
    else:
        ax.text(0.5, 0.5, f"{LABEL[r.scenario.options.scheme]} estimates no disturbance bound",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_title("(b) disturbance bounds")
        ax.set_xticks([])
        ax.set_yticks([])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("D̂ [N m]")
    ax.grid(alpha=0.3)
    _estimates(axs[1, 0], r, "theta_d", "(c) dynamic parameter estimates")
    _estimates(axs[1, 1], r, "theta_k", "(d) kinematic parameter estimates")
    for ax in (axs[1, 0], axs[1, 1]):
        if r.diverged and r.diverged_at is not None:
            ax.axvline(r.diverged_at, color="k", lw=1.0, ls="-.")
    fig.suptitle(f"Parameter adaptation, {_label(r)} (cf. Fig. 7)" + _stored_note([r]))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def all_figures(runs: list[Result], out: Path) -> list[str]:
    """Figs 5 and 6 for all runs together, a Fig. 7 per run (RAM and C-H)."""
    out = Path(out)
    files = ["fig5_tracking.png", "fig6_torques.png"]
    fig5(runs, out / files[0])
    fig6(runs, out / files[1])
    for r in runs:
        name = "fig7_adaptation.png" if len(runs) == 1 else f"fig7_adaptation_{r.scenario.options.tag}.png"
        fig7(r, out / name)
        files.append(name)
    return files

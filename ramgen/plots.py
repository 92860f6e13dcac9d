"""Figures like the paper's Figs 5-7, drawn from measured runs (PNG)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .metrics import main_singular_window  # noqa: E402
from .simulate import Result  # noqa: E402

STYLE = {"ram": dict(color="tab:blue", lw=1.3), "ch": dict(color="tab:red", lw=1.0, ls="--")}
LABEL = {"ram": "RAM", "ch": "C-H"}


def _label(r: Result) -> str:
    o = r.scenario.options
    extra = "" if o.scheme == "ch" else f" ({o.law} law)"
    return f"{LABEL[o.scheme]}{extra}, {r.scenario.rate:g} Hz"


def _sigma_name(r: Result) -> str:
    """What sigma is the singular value of, for this run."""
    if len(r.scenario.model.tasks) == 1:
        return "Ĵ1"
    return "Ĵ2" if r.scenario.options.resolution == "alternative" else "Ĵ2N̂1"


def _shade(ax, window, name="Ĵ2N̂1"):
    if window is not None:
        ax.axvspan(window[0], window[1], color="0.85", zorder=0, label=f"σ({name}) < ε")


def _window(runs):
    r = next((r for r in runs if r.scenario.options.scheme == "ram"), runs[0])
    return main_singular_window(r, float(r.scenario.gains["eps"][0, 0]))


def fig5(runs: list[Result], path: Path):
    """(a, b) primary task errors, (c) subtask error, (d) tip path in the plane."""
    gm = runs[0].scenario.model
    win = _window(runs)
    fig, axs = plt.subplots(2, 2, figsize=(12, 8))
    titles = ["(a) primary task error, x axis", "(b) primary task error, y axis", "(c) subtask error"]
    units = ["m", "m", "m²"]
    rows = min(3, gm.m)
    for i in range(rows):
        ax = axs.flat[i]
        _shade(ax, win, _sigma_name(runs[0]))
        for r in runs:
            ax.plot(r.t, r.xd[:, i] - r.x[:, i], label=_label(r), **STYLE[r.scenario.options.scheme])
        ax.set_title(titles[i])
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"x̃ [{units[i]}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax = axs.flat[3]
    ax.plot(runs[0].xd[:, 0], runs[0].xd[:, 1], color="k", lw=2.5, alpha=0.35, label="desired")
    for r in runs:
        ax.plot(r.x[:, 0], r.x[:, 1], label=_label(r), **STYLE[r.scenario.options.scheme])
    ax.set_title("(d) primary task in the X-Y plane")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle("Multi-task tracking (cf. Fig. 5)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig6(runs: list[Result], path: Path):
    """Commanded joint torques, one panel per run."""
    win = _window(runs)
    fig, axs = plt.subplots(len(runs), 1, figsize=(11, 3.6 * len(runs)), squeeze=False)
    for k, (ax, r) in enumerate(zip(axs[:, 0], runs)):
        _shade(ax, win, _sigma_name(r))
        for j in range(r.tau.shape[1]):
            ax.plot(r.t, r.tau[:, j], lw=1.0, label=f"τ{j + 1}")
        ax.set_title(f"({'abcdefgh'[k]}) commanded joint torques, {_label(r)}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("τ [N m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=4)
    fig.suptitle("Joint commanded torques (cf. Fig. 6)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig7(r: Result, path: Path):
    """(a) damping and sigma (and mu), (b) bound estimates, (c) theta_d, (d) theta_k."""
    gm = r.scenario.model
    win = _window([r])
    fig, axs = plt.subplots(2, 2, figsize=(12, 8))
    ax = axs[0, 0]
    _shade(ax, win, _sigma_name(r))
    ax.plot(r.t, r.diag["sigma"][:, 0], label=f"σ of {_sigma_name(r)}")
    ax.plot(r.t, r.diag["damping"][:, 0], label="damping λ_G")
    ax.axhline(float(r.scenario.gains["eps"][0, 0]), color="k", lw=0.8, ls=":", label="ε")
    ax.set_ylabel("σ, λ_G")
    ax.set_xlabel("t [s]")
    ax2 = ax.twinx()
    ax2.plot(r.t, r.diag["mu"][:, 0], color="tab:green", lw=0.8, alpha=0.7, label="μ")
    ax2.set_ylabel("μ")
    ax2.set_ylim(-0.05, 1.05)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper right")
    ax.set_title("(a) damping factor and singular value")
    ax.grid(alpha=0.3)
    ax = axs[0, 1]
    if "D" in r.state:
        for j in range(gm.n):
            ax.plot(r.t, r.state["D"][:, j], label=f"D̂{j + 1}")
        ax.legend(fontsize=8)
    ax.set_title("(b) estimates of the disturbance bounds")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("D̂ [N m]")
    ax.grid(alpha=0.3)
    for ax, key, title in ((axs[1, 0], "theta_d", "(c) dynamic parameter estimates"),
                           (axs[1, 1], "theta_k", "(d) kinematic parameter estimates")):
        names = gm.names(key)
        true = gm.true(key)
        for j, nm in enumerate(names):
            line, = ax.plot(r.t, r.state[key][:, j], lw=1.0, label=nm.replace("theta_", "θ"))
            ax.axhline(true[j], color=line.get_color(), lw=0.7, ls=":")
        ax.set_title(title + " (dotted: true)")
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.suptitle(f"Parameter adaptation, {_label(r)} (cf. Fig. 7)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def all_figures(runs: list[Result], out: Path) -> list[str]:
    out = Path(out)
    files = ["fig5_tracking.png", "fig6_torques.png"]
    fig5(runs, out / files[0])
    fig6(runs, out / files[1])
    for r in runs:
        if r.scenario.options.scheme == "ram":
            name = "fig7_adaptation.png" if len(runs) == 1 else f"fig7_adaptation_{r.scenario.options.tag}.png"
            fig7(r, out / name)
            files.append(name)
    return files



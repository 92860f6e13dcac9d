"""Figures of a sweep (PNG): error distributions, success against each swept field, RAM vs
C-H paired, and for two grid fields a map of success and median error."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
import numpy as np  # noqa: E402

from ramgen.sweep.stats import field_bins, held, primary_rms, wilson  # noqa: E402

COLOR = {"ram": "tab:blue", "ch": "tab:red"}
LABEL = {"ram": "RAM", "ch": "C-H"}



NOT_RUN = "not run"


def grid_cells(rs, gx, gy, win, prim):
    """(M, S, labels) of a two-grid sweep: per cell the median primary RMS [mm] of its runs
    (NaN where half or more diverged, or none ran), the fraction that held (neither diverged nor
    failed the health verdict), and
    its label: the median, "div." when diverged, "not run" when no sample fell in it (a
    sweep with fewer samples than cells), with the success rate where below 100 %."""
    M = np.full((len(gy.args["values"]), len(gx.args["values"])), np.nan)
    S = np.zeros_like(M)
    labels = [[NOT_RUN] * M.shape[1] for _ in range(M.shape[0])]
    for iy, vy in enumerate(gy.args["values"]):
        for ix, vx in enumerate(gx.args["values"]):
            cell = [r for r in rs if r["params"][gx.path] == vx and r["params"][gy.path] == vy]
            sel = [primary_rms(r, win, prim) for r in cell]
            if not sel:
                continue
            fin = [v for v in sel if math.isfinite(v)]
            S[iy, ix] = sum(math.isfinite(v) and held(r) for v, r in zip(sel, cell)) / len(sel)
            M[iy, ix] = np.median(fin) * 1e3 if len(fin) * 2 > len(sel) else np.nan
            txt = "div." if not np.isfinite(M[iy, ix]) else f"{M[iy, ix]:.2g}"
            labels[iy][ix] = txt + (f"\n{100 * S[iy, ix]:.0f}% ok" if S[iy, ix] < 1 else "")
    return M, S, labels


def sweep_figures(p, by: dict, win: str, prim: list, out: Path):
    err = {s: np.array([primary_rms(r, win, prim) for r in rs]) for s, rs in by.items() if rs}

    fig, ax = plt.subplots(figsize=(7, 4))
    fin = np.concatenate([e[np.isfinite(e)] for e in err.values()]) if err else np.array([])
    if fin.size:
        lo, hi = max(fin.min(), 1e-6), max(fin.max(), 1e-6) * 1.01
        bins = np.geomspace(lo, hi if hi > lo else lo * 10, 40)
        for s, e in err.items():
            ok = e[np.isfinite(e)]
            ax.hist(ok * 1e3, bins=bins * 1e3, histtype="step", lw=1.5, color=COLOR.get(s),
                    label=f"{LABEL.get(s, s)}: {ok.size} of {e.size} held (median {np.median(ok) * 1e3:.3g} mm)"
                    if ok.size else f"{LABEL.get(s, s)}: none held")
        ax.set_xscale("log")
    ax.set_xlabel(f"RMS of the primary-task error on {win} s [mm]")
    ax.set_ylabel("runs")
    ax.set_title("Distribution of the tracking error (diverged runs left out)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "sweep_errors.png", dpi=120)
    plt.close(fig)

    k = len(p.entries)
    fig, axes = plt.subplots(1, k, figsize=(4.2 * k, 3.6), squeeze=False)
    for ax, e in zip(axes[0], p.entries):
        for s, rs in by.items():
            if not rs:
                continue
            ok = np.isfinite(err[s]) & np.array([held(r) for r in rs], dtype=bool)
            labels, order = field_bins(e, [r["params"][e.path] for r in rs])
            xs, ys, lo, hi = [], [], [], []
            for j, lb in enumerate(order):
                sel = [o for o, l_ in zip(ok, labels) if l_ == lb]
                if not sel:
                    continue
                w = wilson(sum(sel), len(sel))
                xs.append(j)
                ys.append(sum(sel) / len(sel))
                lo.append(ys[-1] - w[0])
                hi.append(w[1] - ys[-1])
            ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, color=COLOR.get(s), label=LABEL.get(s, s))
        ax.set_xticks(range(len(order)))
        ax.set_xticklabels(order, rotation=30, fontsize=7, ha="right")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(e.path, fontsize=9)
        ax.set_ylabel("success rate (95 % Wilson)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "sweep_success.png", dpi=120)
    plt.close(fig)

    if len(by) == 2 and all(by.values()):
        a, b = list(by)
        ea = {r["index"]: primary_rms(r, win, prim) for r in by[a]}
        eb = {r["index"]: primary_rms(r, win, prim) for r in by[b]}
        idx = sorted(set(ea) & set(eb))
        xa, xb = np.array([ea[i] for i in idx]), np.array([eb[i] for i in idx])
        fin = np.concatenate([xa[np.isfinite(xa)], xb[np.isfinite(xb)]])
        if fin.size:
            top = fin.max() * 3
            fig, ax = plt.subplots(figsize=(5, 5))
            ax.scatter(np.where(np.isfinite(xb), xb, top) * 1e3, np.where(np.isfinite(xa), xa, top) * 1e3, s=8,
                       alpha=0.6)
            lo = fin.min() / 2
            ax.plot([lo * 1e3, top * 1e3], [lo * 1e3, top * 1e3], "k:", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel(f"{LABEL.get(b, b)}: primary RMS [mm] (diverged at the edge)")
            ax.set_ylabel(f"{LABEL.get(a, a)}: primary RMS [mm]")
            ax.set_title(f"Paired on {len(idx)} samples: {sum(xa < xb)} below the diagonal")
            fig.tight_layout()
            fig.savefig(out / "sweep_paired.png", dpi=120)
            plt.close(fig)

    grids = [e for e in p.entries if e.dist == "grid"]
    if len(grids) == 2:
        gx, gy = grids
        fig, axes = plt.subplots(1, len(by), figsize=(5.2 * len(by), 4.2), squeeze=False)
        for ax, (s, rs) in zip(axes[0], by.items()):
            M, S, labels = grid_cells(rs, gx, gy, win, prim)
            im = ax.imshow(M, origin="lower", aspect="auto", cmap="viridis")
            for iy in range(M.shape[0]):
                for ix in range(M.shape[1]):
                    if labels[iy][ix] == NOT_RUN:   # no sample fell in the cell: not a divergence
                        ax.add_patch(Rectangle((ix - 0.5, iy - 0.5), 1, 1, facecolor="0.9", edgecolor="0.6",
                                               hatch="//", lw=0.5))
                    ax.text(ix, iy, labels[iy][ix], ha="center", va="center", fontsize=6.5,
                            color="k" if labels[iy][ix] == NOT_RUN or (np.isfinite(M[iy, ix]) and S[iy, ix] == 1)
                            else "w")
            ax.set_xticks(range(M.shape[1]))
            ax.set_xticklabels([f"{v:g}" for v in gx.args["values"]], fontsize=8)
            ax.set_yticks(range(M.shape[0]))
            ax.set_yticklabels([f"{v:g}" for v in gy.args["values"]], fontsize=8)
            ax.set_xlabel(gx.path)
            ax.set_ylabel(gy.path)
            ax.set_facecolor("0.3")
            ax.set_title(f"{LABEL.get(s, s)}: median primary RMS [mm]", fontsize=9)
            fig.colorbar(im, ax=ax)
        fig.tight_layout()
        fig.savefig(out / "sweep_grid.png", dpi=120)
        plt.close(fig)

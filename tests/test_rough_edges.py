"""Rough edges a new user hit: output paths under a file, a missing --generated folder, a
substep longer than the period, derived matrices printed by rows (each one line, exit 2,
naming what was typed, nothing written); figures that shaded only the main singular window,
thinned series stored without a word, a 43-entry legend over Fig. 7(c)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios" / "paper.toml").read_text()


def ramgen(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def _one_line(p, *needles):
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    for s in needles:
        assert s in p.stderr, p.stderr


def test_generate_out_below_a_file(tmp_path):
    afile = tmp_path / "AFILE"
    afile.write_text("x")
    p = ramgen("generate", ROOT / "robots" / "planar2.toml", "--out", afile / "gen")
    _one_line(p, f"--out: {afile / 'gen'}: {afile} is a file, not a folder")
    assert afile.read_text() == "x"


def test_simulate_out_below_a_file(tmp_path):
    afile = tmp_path / "AFILE"
    afile.write_text("x")
    p = ramgen("simulate", "--duration", "0.01", "--out", afile / "run", "--no-progress")
    _one_line(p, f"--out: {afile / 'run'}: {afile} is a file, not a folder")
    assert [q.name for q in tmp_path.iterdir()] == ["AFILE"]


@pytest.mark.parametrize("cmd", [("simulate", "--duration", "0.01"), ("check-gains",)])
def test_missing_generated_folder_is_named(tmp_path, cmd):
    p = ramgen(*cmd, "--generated", tmp_path / "NODIR", *(["--out", tmp_path / "o"] if cmd[0] == "simulate" else []))
    _one_line(p, f"--generated: {tmp_path / 'NODIR'} is not a folder (it does not exist)")


def test_sweep_takes_generated(tmp_path):
    p = ramgen("sweep", ROOT / "scenarios" / "paper.toml", "--samples", "1", "--generated", tmp_path / "NODIR",
               "--out", tmp_path / "s")
    _one_line(p, "--generated:")
    assert not (tmp_path / "s").exists()


def test_substep_longer_than_the_period_is_refused(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(PAPER.replace("substep = 1e-4 ", "substep = 0.01 ", 1))
    p = ramgen("simulate", "--scenario", f, "--out", tmp_path / "o", "--no-progress")
    _one_line(p, "plant.substep: 0.01 s is longer than the control period 1/1000 s")
    assert not (tmp_path / "o").exists()


def test_derived_matrices_print_by_rows():
    from ramgen.cli import _short
    assert _short(np.eye(3) * 2.5) == "2.5 I"
    assert _short(np.diag([1.0, 2.0])) == "diag(1, 2)"
    M = np.arange(16.0).reshape(4, 4) + np.eye(4)
    assert _short(M) == "[[1, 1, 2, ...], [4, 6, 6, ...], [8, 9, 11, ...], ...]"
    assert _short(np.array([[3.0]])) == "3"


def test_sweep_grid_cells_that_never_ran_say_so():
    """A 2 x 3 grid with samples in three cells (one diverged, one half diverged): the empty
    cells are "not run", not "div. 0% ok"."""
    from types import SimpleNamespace as NS

    from ramgen.sweep.plots import NOT_RUN, grid_cells
    gx = NS(path="a", args={"values": [0, 1, 2]})
    gy = NS(path="b", args={"values": [0, 1]})

    def row(a, b, rms, diverged=False):
        return {"params": {"a": a, "b": b}, "diverged": diverged, "task_errors": {"w": {"rms": [rms]}}}
    rs = [row(0, 0, 1e-3), row(1, 0, 2e-3, True), row(2, 1, 3e-3), row(2, 1, 1.0, True)]
    M, S, labels = grid_cells(rs, gx, gy, "w", [0])
    assert labels[0][0] == "1" and M[0, 0] == 1.0 and S[0, 0] == 1.0
    assert labels[0][1] == "div.\n0% ok"
    assert labels[1][2] == "div.\n50% ok"   # half diverged: no median
    assert [labels[0][2], labels[1][0], labels[1][1]] == [NOT_RUN] * 3


# ------------------------------------------------------------ reports and sweeps

def _fake_run(t, sigma, eps=0.04, save_every=1, scheme="ram"):
    """What the figure helpers read of a Result: times, per-level sigma, the scenario's eps."""
    from types import SimpleNamespace as NS
    sc = NS(gains={"eps": np.array([[eps]])}, h=float(t[1] - t[0]), model=NS(tasks=[{}, {}], levels=[[{}], [{}]]),
            options=NS(scheme=scheme, resolution="bounded"))
    return NS(t=t, diag={"sigma": np.asarray(sigma, float).reshape(len(t), -1)}, scenario=sc, diverged=False,
              diverged_at=None, meta={"save_every": save_every})


def test_every_singular_window_is_shaded():
    """metrics.json lists a short window at the start and the main one: both are shaded, one
    legend entry."""
    import matplotlib.pyplot as plt

    from ramgen.report import plots
    from ramgen.report.metrics import singular_windows
    t = np.arange(0.0, 1.0, 0.01)
    sigma = np.where((t < 0.1) | ((t >= 0.5) & (t < 0.7)), 0.01, 0.5)
    r = _fake_run(t, sigma)
    listed = singular_windows(r, 0.04)
    assert len(listed) == 2
    fig, ax = plt.subplots()
    plots._mark(ax, [r])
    spans = [(p.get_label(), p.get_x(), p.get_x() + p.get_width()) for p in ax.patches]
    plt.close(fig)
    np.testing.assert_allclose([s[1:] for s in spans], listed, rtol=0, atol=1e-12)
    assert [s[0] for s in spans if not s[0].startswith("_")] == ["σ(Ĵ2N̂1) < ε"]


def test_thinned_series_are_said_in_the_figures_and_on_the_console(tmp_path):
    from ramgen.report.plots import _stored_note
    t = np.arange(0.0, 1.0, 0.01)
    assert _stored_note([_fake_run(t, 0.5 + 0 * t)]) == ""
    assert "1 period in 5" in _stored_note([_fake_run(t, 0.5 + 0 * t, save_every=5)])
    out = tmp_path / "thin"
    p = ramgen("simulate", "--duration", "0.1", "--save-every", "5", "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    line = p.stdout.strip().splitlines()[-1]
    assert line.startswith(f"wrote {out}/") and "1 period in 5" in line and "--save-every 5" in line, line
    p = ramgen("simulate", "--duration", "0.1", "--out", tmp_path / "full", "--no-progress")
    assert p.returncode == 0 and "period in" not in p.stdout, p.stdout


def test_many_estimates_are_summarized_not_one_line_each():
    """43 estimates (the Panda's theta_d) are two lines, median and largest relative error,
    not a 43-entry legend over the plot; a few keep one line each with their true values."""
    from types import SimpleNamespace as NS

    import matplotlib.pyplot as plt

    from ramgen.report import plots
    t = np.linspace(0.0, 1.0, 50)

    def run(p):
        true = np.linspace(0.1, 2.0, p)
        true[0] = 0.0   # a true value 0 has no relative error: left out, and said
        est = true[None, :] * (1 + 0.5 * np.exp(-t))[:, None] + 0.01
        gm = NS(names=lambda key: [f"theta_k{j + 1}" for j in range(p)], true=lambda key: true)
        return NS(t=t, state={"theta_k": est}, scenario=NS(model=gm))
    fig, ax = plt.subplots()
    plots._estimates(ax, run(43), "theta_k", "(d) kinematic parameter estimates")
    labels = [h.get_label() for h in ax.get_legend().legend_handles]
    texts = [x.get_text() for x in ax.get_legend().get_texts()]
    assert len(ax.lines) <= 3 and len(texts) <= 3, texts
    assert texts[0] == "median over 42 entries" and texts[1] == "largest" and "1 with true value 0" in texts[2]
    assert ax.get_yscale() == "log" and "43 entries" in ax.get_title() and labels
    curves, _ = plots._estimate_curves(run(43), "theta_k")
    err, zero = plots.relative_errors(curves)
    np.testing.assert_allclose(ax.lines[1].get_ydata(), err.max(axis=1))
    assert zero == 1 and err.shape == (50, 42)
    plt.close(fig)
    fig, ax = plt.subplots()
    plots._estimates(ax, run(plots.MAX_CURVES), "theta_k", "(d)")
    assert len([ln for ln in ax.lines if ln.get_linestyle() == "-"]) == plots.MAX_CURVES
    assert ax.get_yscale() == "linear"
    plt.close(fig)


def test_derived_gains_print_only_what_the_variant_uses(tmp_path, capsys):
    """T_D left to derivation: the RAM run prints it among the derived gains, the C-H run
    (which has no T_D) does not."""
    from ramgen.cli import gate_gains
    from ramgen.scenario.parse import load_scenario
    f = tmp_path / "s.toml"
    text = "\n".join(ln for ln in PAPER.splitlines() if not ln.startswith("T_D ="))
    f.write_text(text + "\n")
    sc = load_scenario(f)
    assert "T_D" in sc.derived
    gate_gains(sc.with_overrides(duration=0.1), force=True)
    assert "T_D = " in capsys.readouterr().err
    gate_gains(sc.with_overrides(scheme="ch", law="paper"), force=True)
    assert "T_D" not in capsys.readouterr().err


def test_names_say_the_axis_the_level_and_the_unit(tmp_path):
    """Spatial task rows are named by their base-frame axis (x1_x ... x2_y, not x1_0); the
    CSV's diagnostics carry their level (sigma_2, mu_2, sigma_3, ...); an axis error plotted
    in deg says how it relates to metrics.json's unit 1."""
    from ramgen.cli import csv_header
    from ramgen.model.loader import load_model, task_rows
    from ramgen.report.plots import _rows
    gm = load_model("panda")
    rows = task_rows(gm.tasks)
    assert [r.name for r in rows] == ["x1_x", "x1_y", "x1_z", "x2_x", "x2_y", "x3"]
    assert rows[2].what == "position of tool, z (base frame)"
    head = csv_header(7, [r.name for r in rows], levels=2)
    assert head[-6:] == ["sigma_2", "damping_2", "mu_2", "sigma_3", "damping_3", "mu_3"]
    assert csv_header(2, ["r"], levels=1, first=1)[-3:] == ["sigma_1", "damping_1", "mu_1"]
    axis = [u for title, _, u, _, _ in _rows(gm) if "axis" in title]
    assert axis and all(u.startswith("deg: 57.3 × the component") and "in 1" in u for u in axis)

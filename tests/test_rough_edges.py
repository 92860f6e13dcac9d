"""Rough edges a new user hit: output paths under a file, a missing --generated folder, a
substep longer than the period, derived matrices printed by rows; each one line, exit 2,
naming what was typed, nothing written."""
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

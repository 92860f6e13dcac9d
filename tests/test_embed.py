"""examples/embed: the hand-written C99 integration builds (make and CMake), matches the
Python closed loop period for period, and runs clean under valgrind."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
EMBED = ROOT / "examples" / "embed"
TOL_TAU = 1e-9  # N m, every period

MAKE = shutil.which("make")
CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(MAKE is None or CC is None, reason="make or a C compiler not found")


def _run(cmd, **kw):
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


@pytest.fixture(scope="module")
def make_build(tmp_path_factory) -> Path:
    """./embed built by the Makefile, every product in a temp folder (nothing in the tree)."""
    build = tmp_path_factory.mktemp("embed-make")
    before = sorted(p.name for p in EMBED.iterdir())
    _run([MAKE, "-C", EMBED, f"BUILD={build}"], timeout=300)
    after = sorted(p.name for p in EMBED.iterdir())
    assert after == before, f"the BUILD={build} build wrote into examples/embed: {set(after) - set(before)}"
    exe = build / "embed"
    assert exe.is_file()
    return exe


@pytest.fixture(scope="module")
def python_run():
    from ramgen.report.metrics import compute_metrics, task_error_stats
    from ramgen.scenario.parse import load_scenario
    from ramgen.sim.simulate import simulate

    r = simulate(load_scenario(ROOT / "scenarios" / "paper.toml"), progress=False)
    assert not r.diverged
    return r, compute_metrics(r), task_error_stats(r, 1.0, 10.0)


def _numbers(text: str, label: str) -> list[float]:
    line = next(ln for ln in text.splitlines() if ln.startswith(label))
    return [float(v) for v in re.findall(r"[-+]?\d+\.\d+(?:e[-+]?\d+)?", line.split(":", 1)[1])]


def _compare(exe: Path, tmp_path: Path, python_run) -> float:
    r, metrics, err = python_run
    tau_file = tmp_path / "tau.txt"
    proc = _run([exe, "--tau", tau_file], timeout=120)
    tau = np.loadtxt(tau_file)
    assert tau.shape == r.tau.shape
    diff = float(np.max(np.abs(tau - r.tau)))
    assert diff <= TOL_TAU, f"max |tau_C - tau_python| = {diff:.3e} N m"
    # The printed metrics are those of ramgen.report.metrics (printed with 6 decimals).
    out = proc.stdout
    np.testing.assert_allclose(_numbers(out, "RMS primary task error"), err["rms"][:2], rtol=1e-5)
    np.testing.assert_allclose(_numbers(out, "max |tau|"), metrics["max_abs_tau"], rtol=0, atol=2e-6)
    np.testing.assert_allclose(_numbers(out, "sum |dtau|"), metrics["sum_abs_dtau"], rtol=0, atol=2e-6)
    # C prints the estimate after the last step, ramgen at the start of the last period.
    final = _numbers(out, "final theta_d4 + theta_d6")[0]
    assert final == pytest.approx(metrics["estimates"]["theta_d4+theta_d6"]["final"], abs=1e-3)
    return diff


def test_make_build_matches_python(make_build, tmp_path, python_run, record_property):
    diff = _compare(make_build, tmp_path, python_run)
    record_property("max_tau_difference", diff)
    print(f"max |tau_C - tau_python| = {diff:.3e} N m")


def test_cmake_build_matches_python(tmp_path, python_run):
    cmake = shutil.which("cmake")
    if cmake is None:
        pytest.skip("cmake not found: the CMake build of examples/embed is not checked")
    build = tmp_path / "build"
    _run([cmake, "-S", EMBED, "-B", build], timeout=120)
    _run([cmake, "--build", build], timeout=300)
    _compare(build / "embed", tmp_path, python_run)


def test_valgrind_clean(make_build, tmp_path):
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind not found: the memory check of examples/embed is not run")
    proc = _run([valgrind, "--error-exitcode=1", "--leak-check=full",
                 make_build, "--duration", "1", "--tau", tmp_path / "tau.txt"], timeout=300)
    assert "ERROR SUMMARY: 0 errors" in proc.stderr, proc.stderr
    assert len(np.loadtxt(tmp_path / "tau.txt")) == 1000


def test_bad_arguments_fail(make_build):
    for args in (["--duration", "abc"], ["--bogus"], ["--tau"], ["--tau", "/nonexistent/dir/tau.txt"]):
        proc = subprocess.run([str(make_build), *args], capture_output=True, text=True, timeout=30)
        assert proc.returncode != 0, args
        assert proc.stderr.strip(), args


MINIMAL = r"""
#include <stdio.h>
#include "{p}_gains.h"
int main(void) {{
  static {p}_ram_state s;
  static {p}_ram_work work;
  {p}_ram_gains g;
  {p}_ram_inputs in = {{0}};
  {p}_ram_outputs out;
  {p}_ram_gains_default(&g);
  if ({p}_ram_init_default(&s) != {P}_RAM_OK) return 3;
  if ({p}_ram_step(&s, &g, &in, &out, &work) != {P}_RAM_OK) return 4;
  if ({p}_ram_step(&s, &g, &in, &out, NULL) != {P}_RAM_ERR_ARGUMENT) return 5;
  printf("ok %zu\n", sizeof work / sizeof(double));
  return 0;
}}
"""


@pytest.mark.parametrize("robot", ["paper_arm", "panda"])
def test_the_files_the_readme_lists_suffice(robot, tmp_path):
    """The embedding table's required files and the gains header, copied alone into a
    folder, build a program that fills the shipped gains, inits and steps (the gains header
    includes the default controller's header only, not the optional variants')."""
    src = ROOT / "generated" / robot
    for name in (f"{robot}_ram.h", f"{robot}_ram.c", f"{robot}_model.h", f"{robot}_model.c", f"{robot}_gains.h"):
        shutil.copy(src / name, tmp_path / name)
    (tmp_path / "main.c").write_text(MINIMAL.format(p=robot, P=robot.upper()))
    exe = tmp_path / "minimal"
    _run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O0", "-I", tmp_path, "-o", exe,
          tmp_path / "main.c", tmp_path / f"{robot}_ram.c", tmp_path / f"{robot}_model.c", "-lm"], timeout=600)
    out = _run([exe], timeout=60).stdout.split()
    assert out[0] == "ok" and int(out[1]) == int(re.search(rf"#define {robot.upper()}_RAM_WORK_SIZE (\d+)",
                                                          (src / f"{robot}_ram.h").read_text()).group(1))

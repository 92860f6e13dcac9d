"""examples/rt_loop: the POSIX real-time loop builds (make, out of tree), runs, reports its
timing figures and, the robot thread running in lockstep with the controller, commands
the torques of examples/embed bit for bit."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from test_embed import CC, EMBED, MAKE, ROOT, _run

RT_LOOP = ROOT / "examples" / "rt_loop"
NUM = r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?"

pytestmark = pytest.mark.skipif(MAKE is None or CC is None, reason="make or a C compiler not found")


def _make(folder: Path, build: Path, name: str) -> Path:
    before = sorted(p.name for p in folder.iterdir())
    _run([MAKE, "-C", folder, f"BUILD={build}"], timeout=300)
    assert sorted(p.name for p in folder.iterdir()) == before, f"the BUILD={build} build wrote into {folder}"
    assert (build / name).is_file()
    return build / name


@pytest.fixture(scope="module")
def rt_loop(tmp_path_factory) -> Path:
    return _make(RT_LOOP, tmp_path_factory.mktemp("rt-make"), "rt_loop")


@pytest.fixture(scope="module")
def embed_tau(tmp_path_factory) -> np.ndarray:
    build = tmp_path_factory.mktemp("embed-make")
    exe = _make(EMBED, build, "embed")
    _run([exe, "--duration", "2", "--tau", build / "tau.txt"], timeout=120)
    return np.loadtxt(build / "tau.txt")


def _check_report(out: str, periods: int) -> None:
    """The figures are printed with numbers; none is asserted on (the machine is shared)."""
    for label in ("wake-up lateness [us]", "step time [us]"):
        line = next(ln for ln in out.splitlines() if ln.startswith(label))
        p50, p99, mx = (float(v) for v in re.fullmatch(rf"{re.escape(label)}: p50 ({NUM}) p99 ({NUM}) max ({NUM})",
                                                        line).groups())
        assert p50 <= p99 <= mx, line
    misses = re.search(rf"^deadline misses: (\d+) of (\d+) \(late measurements: (\d+)\)$", out, re.M)
    assert misses, out
    assert int(misses.group(2)) == periods and int(misses.group(1)) <= periods
    rms = re.search(rf"^RMS primary task error on \[1,10\] s \[m\]: ({NUM}) ({NUM})$", out, re.M)
    assert rms, out
    # The paper's figure-eight is tracked to a few millimetres once the transient is over.
    assert all(0.0 < float(v) < 0.01 for v in rms.groups()), rms.group(0)


def test_two_second_run_reports_and_matches_embed(rt_loop, embed_tau, tmp_path):
    tau_file = tmp_path / "tau.txt"
    proc = _run([rt_loop, "--duration", "2", "--tau", tau_file], timeout=60)
    print(proc.stdout)
    _check_report(proc.stdout, 2000)
    tau = np.loadtxt(tau_file)
    assert tau.shape == embed_tau.shape == (2000, 3)
    # Lockstep: one plant period per controller tick, so the run is deterministic.
    assert np.array_equal(tau, embed_tau), f"max |tau_rt - tau_embed| = {np.max(np.abs(tau - embed_tau)):.3e} N m"


def test_bad_arguments_fail(rt_loop):
    for args in (["--duration", "abc"], ["--duration", "0"], ["--bogus"], ["--tau"],
                 ["--tau", "/nonexistent/dir/tau.txt"]):
        proc = subprocess.run([str(rt_loop), *args], capture_output=True, text=True, timeout=30)
        assert proc.returncode != 0, args
        assert proc.stderr.strip(), args


def test_falls_back_without_privileges(rt_loop):
    """Without CAP_SYS_NICE / CAP_IPC_LOCK and with RLIMIT_RTPRIO 0, RLIMIT_MEMLOCK 64 kB, the
    loop says which calls were refused and runs under SCHED_OTHER."""
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("setpriv not found: the unprivileged fallback is not checked")
    drop = "-sys_nice,-ipc_lock"
    proc = subprocess.run([setpriv, f"--inh-caps={drop}", f"--bounding-set={drop}", "sh", "-c",
                           f"ulimit -r 0 && ulimit -l 64 && exec {rt_loop} --duration 0.3"],
                          capture_output=True, text=True, timeout=60)
    if proc.returncode != 0 and "setpriv" in proc.stderr:
        pytest.skip(f"setpriv cannot drop the capabilities here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert re.search(r"^rt_loop: mlockall\(MCL_CURRENT \| MCL_FUTURE\) refused \(.+\): memory not locked$",
                     proc.stdout, re.M), proc.stdout
    assert re.search(r"^rt_loop: SCHED_FIFO priority 80 for the controller thread refused \(.+\): "
                     r"running SCHED_OTHER$", proc.stdout, re.M), proc.stdout
    assert "SCHED_OTHER, memory not locked" in proc.stdout
    assert re.search(r"^deadline misses: \d+ of 300 ", proc.stdout, re.M), proc.stdout


def test_helgrind_clean(rt_loop):
    """The mailbox is race-free: helgrind finds no data race or lock-order error."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind not found: the thread check of examples/rt_loop is not run")
    proc = _run([valgrind, "--tool=helgrind", "--error-exitcode=1", rt_loop, "--duration", "0.3"], timeout=300)
    assert "ERROR SUMMARY: 0 errors" in proc.stderr, proc.stderr


@pytest.mark.slow
def test_ten_second_run(rt_loop):
    proc = _run([rt_loop], timeout=120)
    print(proc.stdout)
    _check_report(proc.stdout, 10000)

"""`ramgen sweep`: samples, resumable results (a rerun with fewer samples summarizes every stored
row), Dask (a worker killed mid-sweep, SIGINT, SIGTERM's clean shutdown), bad input."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ramgen.sweep import run as sweep
from ramgen.sim.cbackend import simulate_c
from ramgen.report.metrics import compute_metrics
from ramgen.scenario.parse import ScenarioError

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios/paper.toml").read_text()
BASE = PAPER[:PAPER.index("[sweep]")]
SWEEP = """[sweep]
"estimates.theta_d_scale" = { dist = "uniform", low = 0.4, high = 0.6 }
"estimates.theta_k[2]" = { dist = "normal", mean = 0.2, std = 0.02 }
"gains.Kp" = { dist = "log-uniform", low = 15.0, high = 25.0 }
"disturbance.amplitude[0]" = { dist = "choice", values = [0.0, 5.0] }
"sensing.vision_noise" = { dist = "grid", values = [0.0, 1e-3] }
"sensing.vision_latency" = { dist = "grid", values = [0, 2] }
"""
OVR = {"rate": None, "duration": 1.5, "law": None}
TIMING = ("wall_time_s", "run_time_s")


@pytest.fixture
def scen(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(BASE + SWEEP)
    return p


def ramgen(*args, **kw):
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300, **kw)


def strip(rows):
    """Rows keyed by (index, scheme), timings left out (they are not results)."""
    return {(r["index"], r["scheme"]): {k: v for k, v in r.items() if k not in TIMING} for r in rows}


def test_samples_depend_only_on_seed_and_index(scen):
    p = sweep.plan(scen, 4, 7, ("ram",), "c", OVR)
    a = [sweep.sample(p.entries, 7, i) for i in range(200)]
    b = [sweep.sample(p.entries, 7, i) for i in reversed(range(200))][::-1]
    assert a == b and a != [sweep.sample(p.entries, 8, i) for i in range(200)]
    # grid: the Cartesian product, first entry slowest, cycled by index
    cells = [(s["sensing.vision_noise"], s["sensing.vision_latency"]) for s in a[:8]]
    assert cells == [(0.0, 0), (0.0, 2), (1e-3, 0), (1e-3, 2)] * 2
    sd = np.array([s["estimates.theta_d_scale"] for s in a])
    kp = np.array([s["gains.Kp"] for s in a])
    assert sd.min() >= 0.4 and sd.max() < 0.6 and kp.min() >= 15.0 and kp.max() < 25.0
    assert {s["disturbance.amplitude[0]"] for s in a} == {0.0, 5.0}
    # log-uniform: log Kp uniform; normal: mean and spread (6 sigma of the estimators, n = 4000)
    many = [sweep.sample(p.entries, 7, i) for i in range(4000)]
    lk = np.log([s["gains.Kp"] for s in many])
    assert abs(lk.mean() - (math.log(15) + math.log(25)) / 2) < 6 * (math.log(25 / 15) / math.sqrt(12)) / math.sqrt(4000)
    th = np.array([s["estimates.theta_k[2]"] for s in many])
    assert abs(th.mean() - 0.2) < 6 * 0.02 / math.sqrt(4000) and abs(th.std() - 0.02) < 6 * 0.02 / math.sqrt(2 * 4000)
    assert len({s["sensing.seed"] for s in many}) == 4000   # a noise sequence of its own per run


def test_a_run_is_the_scenario_with_its_fields_replaced(scen):
    p = sweep.plan(scen, 4, 3, ("ram",), "c", OVR)
    prm = sweep.sample(p.entries, 3, 2)
    sc = sweep.build(p.job(), prm, "ram")
    assert sc.duration == 1.5 and sc.sensing.vision_latency == prm["sensing.vision_latency"]
    assert np.allclose(sc.estimates["theta_d"], prm["estimates.theta_d_scale"] * sc.model.theta_d, rtol=1e-15)
    assert sc.estimates["theta_k"][2] == prm["estimates.theta_k[2]"]
    assert np.all(sc.gains["Kp"] == prm["gains.Kp"] * np.eye(3))
    assert sc.disturbance["amplitude"][0] == prm["disturbance.amplitude[0]"]
    assert sc.sensing.seed == prm["sensing.seed"]
    # the metrics a row keeps are those of metrics.json
    r = simulate_c(sc)
    row, full = sweep.run_metrics(r), compute_metrics(r)
    lean = sweep.run_metrics(simulate_c(sc, states=False))   # what a sweep runs: no state rows
    for k in ("task_errors", "max_abs_tau", "sum_abs_dtau", "diverged", "diverged_at_s"):
        assert row[k] == full[k] == lean[k], k


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest
    for k, n in ((0, 10), (3, 10), (10, 10), (517, 1000)):
        ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert np.allclose(sweep.wilson(k, n), [ci.low, ci.high], rtol=1e-12, atol=1e-15)


def test_torn_last_line_is_dropped_and_rerun(scen, tmp_path):
    out = tmp_path / "o"
    p = sweep.plan(scen, 3, 0, ("ram",), "c", {**OVR, "duration": 0.3})
    sweep.run_sweep(p, out, workers=0, progress=False)
    ref = strip(sweep.read_rows(out / "runs.jsonl"))
    lines = (out / "runs.jsonl").read_bytes().splitlines(keepends=True)
    (out / "runs.jsonl").write_bytes(b"".join(lines[:1]) + lines[1][:40])   # a crash mid-line
    st = sweep.run_sweep(p, out, workers=0, progress=False)
    assert st == {"computed": 2, "recorded": 3, "samples": 3}
    assert strip(sweep.read_rows(out / "runs.jsonl")) == ref
    # a different sweep into the same folder is refused
    with pytest.raises(sweep.SweepError):
        sweep.run_sweep(sweep.plan(scen, 3, 1, ("ram",), "c", {**OVR, "duration": 0.3}), out, workers=0,
                        progress=False)


def test_worker_killed_mid_sweep_is_rescheduled(scen, tmp_path):
    """Exactly N rows, each (index, scheme) once, the metrics of a serial run."""
    from distributed import Client, LocalCluster
    N, ovr = 40, {**OVR, "duration": 3.0}
    p = sweep.plan(scen, N, 5, ("ram", "ch"), "c", ovr)
    sweep.run_sweep(p, tmp_path / "serial", workers=0, progress=False)
    serial = strip(sweep.read_rows(tmp_path / "serial" / "runs.jsonl"))
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster, set_as_default=False)
    killed = {}

    def kill_one(rows):
        if killed:
            return
        busy = {w: len(t) for w, t in client.processing().items()}
        victim = max(busy, key=busy.get)
        pid = client.run(os.getpid, workers=[victim])[victim]
        killed.update(rows_before=len(sweep.read_rows(tmp_path / "dask" / "runs.jsonl")), tasks=busy[victim])
        os.kill(pid, signal.SIGKILL)

    try:
        st = sweep.run_sweep(p, tmp_path / "dask", client=client, batch=1, progress=False, on_rows=kill_one)
    finally:
        client.close()
        cluster.close()
    rows = sweep.read_rows(tmp_path / "dask" / "runs.jsonl")
    assert killed["rows_before"] < 2 * N and killed["tasks"] >= 1       # it died with work in hand
    assert len(rows) == 2 * N == st["recorded"]
    assert sorted((r["index"], r["scheme"]) for r in rows) == sorted((i, s) for i in range(N) for s in ("ram", "ch"))
    assert strip(rows) == serial


def _interruptible():
    """The child starts as from a shell: SIGINT unblocked and at its default disposition
    (a signal mask or SIG_IGN left by an earlier test's libraries would be inherited)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _signal_mid_sweep(args, sig, rows: int, runs: Path) -> tuple[int, str]:
    """Start ``ramgen *args``, send ``sig`` once runs.jsonl holds ``rows`` lines: (exit status, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "ramgen", *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_interruptible)
    t0 = time.time()
    while time.time() - t0 < 120 and not (runs.exists() and len(runs.read_bytes().splitlines()) >= rows):
        time.sleep(0.05)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def test_sigint_then_rerun_computes_only_the_missing_rows(scen, tmp_path):
    out = tmp_path / "o"
    # enough runs that the interrupt lands mid-sweep even when a loaded machine delivers the
    # workers' results to the client in bursts
    N = 600
    args = ["sweep", scen, "--samples", N, "--seed", 2, "--workers", 2, "--batch", 1, "--duration", 2.0,
            "--schemes", "ram", "--out", out, "--no-progress"]
    runs = out / "runs.jsonl"
    rc, err = _signal_mid_sweep(args, signal.SIGINT, 4, runs)
    assert rc == 130, err
    before = len(sweep.read_rows(runs))
    assert 4 <= before < N, "interrupted after the sweep had finished"
    p = ramgen(*args)
    assert p.returncode == 0, p.stderr
    assert f"computed {N - before} runs; {N} rows" in p.stdout
    rows = sweep.read_rows(runs)
    assert sorted(r["index"] for r in rows) == list(range(N))
    ref = tmp_path / "ref"
    sweep.run_sweep(sweep.plan(scen, N, 2, ("ram",), "c", {**OVR, "duration": 2.0}), ref, workers=0,
                    progress=False)
    assert strip(rows) == strip(sweep.read_rows(ref / "runs.jsonl"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rows"] == N and summary["schemes"]["ram"]["runs"] == N
    for f in ("sweep_errors.png", "sweep_success.png", "sweep_grid.png", "runs.csv"):
        assert (out / f).stat().st_size > 0
    with open(out / "runs.csv", newline="") as fh:      # columns named by task row
        head = next(__import__("csv").reader(fh))
    assert "rms_x1_x[0,10]" in head and "rms_x2[0,10]" in head and not any(c.startswith("rms[") for c in head)


BAD = [
    ("unknown field", '"gains.Kpp" = { dist = "uniform", low = 1.0, high = 2.0 }', "gains.Kpp"),
    ("unknown table", '"gain.Kp" = { dist = "uniform", low = 1.0, high = 2.0 }', "gain"),
    ("index out of range", '"estimates.theta_k[9]" = { dist = "uniform", low = 0.1, high = 0.2 }', "theta_k[9]"),
    ("low >= high", '"gains.Kp" = { dist = "uniform", low = 2.0, high = 1.0 }', "high"),
    ("log-uniform low <= 0", '"gains.Kp" = { dist = "log-uniform", low = 0.0, high = 1.0 }', "low"),
    ("std <= 0", '"gains.Kp" = { dist = "normal", mean = 20.0, std = 0.0 }', "std"),
    ("unknown distribution", '"gains.Kp" = { dist = "beta", low = 0.0, high = 1.0 }', "dist"),
    ("empty choice", '"gains.Kp" = { dist = "choice", values = [] }', "values"),
    ("sample out of range", '"gains.Kp" = { dist = "normal", mean = 0.5, std = 1.0 }', "sweep sample"),
    ("tool mass", '"plant.tool.mass" = { dist = "uniform", low = 0.5, high = 1.5 }', "plant.tool.mass"),
]


@pytest.mark.parametrize("what,entry,field", BAD, ids=[b[0] for b in BAD])
def test_bad_sweep_is_one_line_exit_2_nothing_written(tmp_path, what, entry, field):
    scen = tmp_path / "s.toml"
    scen.write_text(BASE + "[sweep]\n" + entry + "\n")
    out = tmp_path / "out"
    p = ramgen("sweep", scen, "--samples", 20, "--workers", 0, "--out", out)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and field in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("args,field", [(("--samples", 0), "--samples"), (("--samples", -3), "--samples"),
                                        (("--samples", 5, "--schemes", "ram,pid"), "--schemes"),
                                        (("--samples", 5, "--workers", -1), "--workers")])
def test_bad_arguments(scen, tmp_path, args, field):
    p = ramgen("sweep", scen, *args, "--out", tmp_path / "out")
    assert p.returncode == 2 and field in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_unreachable_scheduler_fails_fast(scen, tmp_path):
    t0 = time.perf_counter()
    p = ramgen("sweep", scen, "--samples", 4, "--scheduler", "tcp://127.0.0.1:9", "--out", tmp_path / "out")
    assert time.perf_counter() - t0 < 10.0   # the connection gives up after 5 s
    assert p.returncode == 2 and "--scheduler" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_sweep_file_replaces_the_scenarios_table(tmp_path):
    scen = ROOT / "scenarios/paper.toml"
    own = sweep.plan(scen, 2, 0, ("ram",), "c", OVR)
    other = sweep.plan(scen, 2, 0, ("ram",), "c", OVR, sweep_file=ROOT / "scenarios/noise_breakdown.toml")
    assert [e.path for e in own.entries] == [e.path for e in other.entries]
    assert own.entries[0].args != other.entries[0].args and own.identity() != other.identity()
    bad = tmp_path / "bad.toml"
    bad.write_text('[gains]\nKp = 1.0\n[sweep]\n"gains.Kp" = { dist = "uniform", low = 1.0, high = 2.0 }\n')
    p = ramgen("sweep", scen, "--sweep", bad, "--samples", 2, "--workers", 0, "--out", tmp_path / "out")
    assert p.returncode == 2 and "bad.toml: gains" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_summary_counts_quantiles_and_pairs(scen, tmp_path):
    """summary.json from hand-made rows: success (not diverged, RMS bound), Wilson, quantiles, pairs."""
    p = sweep.plan(scen, 6, 0, ("ram", "ch"), "c", OVR, check_samples=False)
    rng = np.random.default_rng(1)
    rows = []
    for i in range(6):
        for s in ("ram", "ch"):
            e = rng.uniform(1e-3, 9e-3, 3)
            div = s == "ch" and i % 3 == 0
            rows.append({"index": i, "scheme": s, "params": sweep.sample(p.entries, 0, i),
                         "task_errors": {w: {"rms": e.tolist(), "max": (2 * e).tolist()}
                                         for w in ("[0,10]", "[1,10]", "[1,4.5]", "[4.5,6]", "[6,10]")},
                         "max_abs_tau": [1.0, 2.0, 3.0], "sum_abs_dtau": [1.0, 1.0, 1.0], "diverged": div,
                         "diverged_at_s": 5.0 + i if div else None, "divergence_reason": "", "wall_time_s": 0.0,
                         "run_time_s": 0.0})
    out = tmp_path / "o"
    out.mkdir()
    summ = sweep.summarize(p, rows, out, max_rms=8e-3)
    prim = {(r["index"], r["scheme"]): math.hypot(*r["task_errors"]["[1,10]"]["rms"][:2]) for r in rows}
    for s in ("ram", "ch"):
        mine = [r for r in rows if r["scheme"] == s]
        ok = [not r["diverged"] and prim[r["index"], s] <= 8e-3 for r in mine]
        v = summ["schemes"][s]
        assert v["successes"] == sum(ok) and v["runs"] == 6 and v["wilson_95"] == sweep.wilson(sum(ok), 6)
        fin = [prim[r["index"], s] for r in mine if not r["diverged"]]
        assert v["primary_rms_m"]["q50"] == float(np.quantile(fin, 0.5))
        assert v["diverged"] == sum(r["diverged"] for r in mine)
    better = sum(prim[i, "ram"] < (math.inf if i % 3 == 0 else prim[i, "ch"]) for i in range(6))
    assert summ["paired"]["ram_better"] == better and summ["paired"]["pairs"] == 6
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summ))
    assert (out / "sweep_paired.png").stat().st_size > 0


def test_scale_multiplies_the_files_value(tmp_path):
    scen = tmp_path / "s.toml"
    scen.write_text(BASE + '[sweep]\n"estimates.theta_k[3]" = { dist = "uniform", low = 0.5, high = 1.5, scale = true }\n'
                    '"disturbance.amplitude" = { dist = "choice", values = [0.0, 2.0], scale = true }\n')
    p = sweep.plan(scen, 8, 4, ("ram",), "c", OVR)
    base = sweep.build(p.job(), {}, "ram")
    for i in range(8):
        prm = sweep.sample(p.entries, 4, i)
        sc = sweep.build(p.job(), prm, "ram")
        assert sc.estimates["theta_k"][3] == base.estimates["theta_k"][3] * prm["estimates.theta_k[3]"]
        np.testing.assert_array_equal(sc.disturbance["amplitude"],
                                      base.disturbance["amplitude"] * prm["disturbance.amplitude"])
        np.testing.assert_array_equal(np.delete(sc.estimates["theta_k"], 3), np.delete(base.estimates["theta_k"], 3))
    bad = tmp_path / "b.toml"
    bad.write_text(BASE + '[sweep]\n"sensing.vision_noise" = { dist = "uniform", low = 0.5, high = 1.5, scale = true }\n')
    with pytest.raises(ScenarioError, match="needs the field in the file"):
        sweep.plan(bad, 2, 0, ("ram",), "c", OVR)


def test_rerun_with_fewer_samples_reports_and_summarizes_every_stored_row(scen, tmp_path):
    """6 samples stored, rerun with --samples 3: nothing computed, the line says what the file
    holds, and summary.json and the figures still cover all 6 rows (not the first 3)."""
    out = tmp_path / "o"
    st = sweep.run_sweep(sweep.plan(scen, 6, 0, ("ram",), "c", {**OVR, "duration": 0.3}), out,
                         workers=0, progress=False)
    assert st == {"computed": 6, "recorded": 6, "samples": 6}
    p = ramgen("sweep", scen, "--samples", 3, "--workers", 0, "--duration", 0.3, "--schemes", "ram", "--out", out,
               "--no-progress")
    assert p.returncode == 0, p.stderr
    assert f"computed 0 runs; 6 rows in {out / 'runs.jsonl'}" in p.stdout
    assert "holds 6 samples, more than --samples 3; the summary and figures cover all 6 rows" in p.stdout
    summ = json.loads((out / "summary.json").read_text())
    assert summ["rows"] == 6 and summ["samples"] == 6 and summ["schemes"]["ram"]["runs"] == 6
    assert "/6 = " in p.stdout
    assert len(sweep.read_rows(out / "runs.jsonl")) == 6


def test_sigterm_shuts_the_pool_down_cleanly(scen, tmp_path):
    """SIGTERM mid-sweep: exit 143 after closing the Dask client and cluster (no leaked
    semaphores from killed workers), the finished rows kept for the rerun."""
    out = tmp_path / "o"
    args = ["sweep", scen, "--samples", 300, "--workers", 2, "--batch", 1, "--duration", 1.0, "--schemes", "ram",
            "--out", out, "--no-progress"]
    runs = out / "runs.jsonl"
    rc, err = _signal_mid_sweep(args, signal.SIGTERM, 2, runs)
    assert rc == 128 + signal.SIGTERM, err
    kept = len(sweep.read_rows(runs))
    assert 2 <= kept < 300, "terminated after the sweep had finished"
    assert "leaked" not in err and "Traceback" not in err, err
    assert f"interrupted (SIGTERM): {kept} rows kept" in err, err


def test_runs_that_fail_the_verdict_are_not_successes(tmp_path):
    """Torque limits the paper arm clips at most of the time: the runs do not diverge, but each
    fails the health verdict (clipped beyond [limits] clip_fraction), so the summary counts
    them as failed, not as successes, and each row says why."""
    text = BASE.replace("tau_max = 1e4 ", "torque = [4.0, 1.0, 0.3]\ntau_max = 1e4 ", 1)
    assert text != BASE
    p = tmp_path / "sweep.toml"
    p.write_text(text + '[sweep]\n"gains.Kp" = { dist = "uniform", low = 19.0, high = 21.0 }\n')
    out = tmp_path / "o"
    sweep.run_sweep(sweep.plan(p, 2, 0, ("ram",), "c", {**OVR, "duration": 1.5}), out, workers=0, progress=False)
    rows = sweep.read_rows(out / "runs.jsonl")
    assert all(not r["diverged"] and not r["health"]["ok"] for r in rows)
    assert all("clipped" in [q["what"] for q in r["health"]["problems"]] for r in rows)
    s = json.loads((out / "summary.json").read_text())
    assert s["schemes"]["ram"]["failed"] == 2 and s["schemes"]["ram"]["successes"] == 0
    assert "clip_fraction" in s["success"]

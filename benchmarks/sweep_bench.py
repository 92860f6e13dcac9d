"""Sweep throughput (`make bench`): `ramgen sweep` of the paper scenario (10 s, 1 kHz, C
backend, RAM default law) on a local Dask cluster of 1 worker and of 2 workers.

Each configuration runs the same N samples (estimates.theta_d_scale uniform in
[0.4, 0.6], none diverges) into its own temporary folder through ramgen.sweep.run.run_sweep,
the same code path as the command line: Dask tasks of automatic batch size, the client
appending every row to runs.jsonl (fsync) and writing the summary and figures at the end.
Throughput = N / wall time of run_sweep (cluster start-up excluded, timed on its own),
and N / (wall time + start-up) beside it.  The two configurations alternate in rounds
(1, 2, 2, 1, ...) so that a busy spell of the shared machine hits both; the ratio is of
the summed times.  Targets (issue 9): 2 workers >= 1.7x one worker and >= 20 runs/s.

Beside it, the machine's own parallel capacity at the time: the same C runs in 1 and in
2 plain processes (multiprocessing, no Dask, no files), interleaved with the sweeps.  A
2-process ratio well below 2 means the cores were not free (a shared machine), which
bounds the sweep's ratio too.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ramgen.sweep import run as sweep  # noqa: E402

SWEEP = '\n[sweep]\n"estimates.theta_d_scale" = { dist = "uniform", low = 0.4, high = 0.6 }\n'


def scenario_file(tmp: Path) -> Path:
    text = (ROOT / "scenarios/paper.toml").read_text()
    for cut in ("\n# `ramgen sweep", "\n[sweep]"):   # the file's own sweep (the noise sweep) is replaced
        if cut in text:
            text = text[:text.index(cut)]
    p = tmp / "paper_sweep.toml"
    p.write_text(text + SWEEP)
    return p


def one(path: Path, tmp: Path, n: int, workers: int, tag: str) -> dict:
    from distributed import Client, LocalCluster
    p = sweep.plan(path, n, 1, ("ram",), "c", {"rate": None, "duration": None, "law": None})
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    client = Client(cluster, set_as_default=False)
    client.wait_for_workers(workers)
    start = time.perf_counter() - t0
    load = os.getloadavg()[0]
    t1 = time.perf_counter()
    st = sweep.run_sweep(p, tmp / tag, client=client, progress=sys.stderr.isatty())
    wall = time.perf_counter() - t1
    client.close()
    cluster.close()
    rows = sweep.read_rows(tmp / tag / "runs.jsonl")
    assert st["computed"] == n and len(rows) == n and not any(r["diverged"] for r in rows)
    c = sorted(r["wall_time_s"] for r in rows)
    return {"workers": workers, "runs": n, "wall_s": wall, "startup_s": start, "load_before": load,
            "median_c_loop_s": c[len(c) // 2]}


def _plain(n: int) -> float:
    """Wall time of n C runs of the paper scenario in this process (library loaded first)."""
    from ramgen.sim.cbackend import simulate_c
    from ramgen.scenario.parse import load_scenario
    sc = load_scenario(ROOT / "scenarios/paper.toml")
    simulate_c(sc, states=False)
    t0 = time.perf_counter()
    for _ in range(n):
        simulate_c(sc, states=False)
    return time.perf_counter() - t0


def plain(n: int, procs: int) -> float:
    """Runs per second of ``procs`` processes doing n runs each."""
    import multiprocessing as mp
    with mp.get_context("spawn").Pool(procs) as pool:
        walls = pool.map(_plain, [n] * procs)
    return procs * n / max(walls)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="runs per configuration and round (default 1000)")
    ap.add_argument("--rounds", type=int, default=1, help="rounds of (1 worker, 2 workers) (default 1)")
    ap.add_argument("--plain", type=int, default=100, help="runs per process of the plain calibration (default 100)")
    ap.add_argument("--json", type=Path, default=None, help="also write the measurements here")
    a = ap.parse_args(argv)
    res, cal = [], {}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        path = scenario_file(tmp)
        for rnd in range(a.rounds):
            for w in ((1, 2) if rnd % 2 == 0 else (2, 1)):
                print(f"[sweep bench] round {rnd + 1}: {a.runs} runs, {w} worker(s) ...", file=sys.stderr)
                res.append(one(path, tmp, a.runs, w, f"r{rnd}w{w}"))
                print(f"[sweep bench] round {rnd + 1}: plain, {w} process(es) ...", file=sys.stderr)
                cal.setdefault(w, []).append(plain(a.plain, w))
    tot = {w: (sum(r["runs"] for r in res if r["workers"] == w), sum(r["wall_s"] for r in res if r["workers"] == w),
               sum(r["startup_s"] for r in res if r["workers"] == w)) for w in (1, 2)}
    thr = {w: n / t for w, (n, t, _) in tot.items()}
    thr_all = {w: n / (t + s) for w, (n, t, s) in tot.items()}
    print("Sweep throughput: paper scenario, 10 s at 1 kHz, C backend, RAM default law, local Dask cluster")
    print(f"{'workers':>8} {'runs':>6} {'wall [s]':>9} {'runs/s':>8} {'start [s]':>10} {'runs/s incl. start':>19}"
          f" {'median C loop [ms]':>19} {'load before':>12}")
    for r in res:
        print(f"{r['workers']:>8} {r['runs']:>6} {r['wall_s']:>9.2f} {r['runs'] / r['wall_s']:>8.1f} "
              f"{r['startup_s']:>10.2f} {r['runs'] / (r['wall_s'] + r['startup_s']):>19.1f} "
              f"{1e3 * r['median_c_loop_s']:>19.1f} {r['load_before']:>12.2f}")
    ratio, ratio_all = thr[2] / thr[1], thr_all[2] / thr_all[1]
    print(f"2 workers / 1 worker: {ratio:.2f}x (target >= 1.7: {'met' if ratio >= 1.7 else 'NOT met'}); "
          f"incl. start-up {ratio_all:.2f}x")
    print(f"2 workers: {thr[2]:.1f} runs/s (target >= 20: {'met' if thr[2] >= 20 else 'NOT met'}); "
          f"incl. start-up {thr_all[2]:.1f} runs/s; cores here: {os.cpu_count()}")
    pr = {w: sum(v) / len(v) for w, v in cal.items()}
    print(f"plain processes (no Dask): 1: {pr[1]:.1f} runs/s, 2: {pr[2]:.1f} runs/s, ratio {pr[2] / pr[1]:.2f}x "
          "(the machine's parallel capacity at the time)")
    if a.json:
        a.json.write_text(json.dumps({"runs": res, "ratio": ratio, "ratio_incl_start": ratio_all,
                                      "throughput": thr, "throughput_incl_start": thr_all,
                                      "plain_runs_per_s": pr}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

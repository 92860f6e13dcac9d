"""The MuJoCo plant beside the built-in plant (`make bench`): agreement and cost.

1. Open loop: one random torque sequence (paper arm: the paper scenario's plant with the
   eq. 69 disturbance and actuator limits the sequence exceeds, 1000 periods; Panda with the
   torch under gravity, torques around gravity compensation plus a disturbance, 500
   periods of 4 RK4 steps), MuJoCo against the built-in CasADi plant step: largest |q| and
   relative |qd| difference.
2. Closed loop: the paper scenario, 10 s at 1 kHz, default law: the built-in plant (C
   backend) against the MuJoCo plant with the CasADi and the C controller: largest |q|,
   |tau| differences, the worst relative difference of a metric, and the wall time per run.
3. Cost of one control period of the plant alone (10 RK4 sub-steps, paper arm; 4, Panda):
   the generated C plant step (ctypes, pointers prepared once), the built-in CasADi plant
   step, and MuJoCo (``MujocoPlant.advance``: 10 ``mj_step`` calls with the per-stage
   disturbance callback); medians over interleaved batches.

Progress goes to stderr; stdout is the table.  ``--quick``: fewer batches, a 2 s run.
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ramgen.sim.cbackend import simulate_c  # noqa: E402
from ramgen.report.metrics import compute_metrics  # noqa: E402
from ramgen.model.loader import load_model  # noqa: E402
from ramgen.sim.mujoco_plant import MujocoPlant, metric_differences, open_loop_difference, simulate_mujoco  # noqa: E402
from ramgen.sim.plant import build_plant_step, plant_params  # noqa: E402
from ramgen.scenario.parse import load_scenario  # noqa: E402

P = ctypes.POINTER(ctypes.c_double)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def panda_case():
    gm = load_model("panda")
    rng = np.random.default_rng(4)
    dist = {"viscous": np.full(7, 0.2), "coulomb": np.full(7, 0.05), "bias": rng.uniform(-1, 1, 7),
            "amplitude": rng.uniform(-2, 2, 7), "frequency_hz": 1.0}
    q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    taus = gm.eval("g", q0, gm.theta_d).ravel() + rng.uniform(-3, 3, (500, 7))
    return gm, 1e-3, 4, dist, None, q0, taus


def paper_case(sc):
    rng = np.random.default_rng(3)
    return (sc.model, sc.h, sc.substeps, sc.disturbance, np.array([8.0, 5.0, 2.0]), sc.q0,
            rng.uniform(-12, 12, (1000, sc.model.n)))


def c_plant(gm, tmp: Path):
    """The generated model + plant C compiled into a shared library (gcc -O2)."""
    so = tmp / f"lib{gm.name}_plant.so"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fPIC", "-shared", "-I", str(gm.folder), "-o", str(so),
                    str(gm.folder / f"{gm.name}_model.c"), str(gm.folder / f"{gm.name}_plant.c"), "-lm"], check=True)
    fn = getattr(ctypes.CDLL(str(so)), f"{gm.name}_plant_step_flat")
    fn.restype = ctypes.c_int
    return fn


def batch(fn, calls):
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        return (time.perf_counter() - t0) / calls
    finally:
        gc.enable()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    rounds, calls, duration = (3, 100, 2.0) if args.quick else (11, 400, 10.0)
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    lines = ["MuJoCo plant beside the built-in plant (benchmarks/mujoco_bench.py)", ""]

    log("1. open loop")
    lines.append("1. open loop, one torque sequence: largest difference MuJoCo - built-in RK4 plant")
    for name, case in (("paper_arm, 1000 periods x 10 RK4 steps", paper_case(sc)),
                       ("panda, 500 periods x 4 RK4 steps", panda_case())):
        gm, h, substeps, dist, lim, q0, taus = case
        eq, ev, _, _ = open_loop_difference(gm, h, substeps, dist, taus, q0, np.zeros(gm.n), tau_limit=lim)
        lines.append(f"   {name:<42} |dq| {eq:.2e} rad   |dqd|/max(1,|qd|) {ev:.2e}   (test tolerance 1e-9)")

    log("2. closed loop")
    run = sc.with_overrides(duration=duration)
    t0 = time.perf_counter()
    rb = simulate_c(run)
    tb = time.perf_counter() - t0
    lines += ["", f"2. closed loop, the paper scenario, {duration:g} s at 1 kHz (default law): MuJoCo - built-in (C backend)"]
    mb = compute_metrics(rb)
    for backend in ("casadi", "c"):
        t0 = time.perf_counter()
        rm = simulate_mujoco(run, progress=False, backend=backend)
        tm = time.perf_counter() - t0
        diff = metric_differences(mb, compute_metrics(rm))
        worst = max((v, k) for k, v in diff.items())
        lines.append(f"   {backend:<6} controller: |dq| {np.abs(rm.q - rb.q).max():.2e} rad, |dtau| "
                     f"{np.abs(rm.tau - rb.tau).max():.2e} N m, worst metric {worst[0]:.1e} ({worst[1]}); "
                     f"{tm:.1f} s per run (built-in C: {tb:.2f} s)")
    lines.append("   test tolerances: |dq| 1e-9 rad, |dtau| 1e-8 N m, metrics 1e-8 relative")

    log("3. cost per period")
    lines += ["", "3. one control period of the plant alone (median of interleaved batches, ratio to the C plant)"]
    with tempfile.TemporaryDirectory(prefix="ramgen-mjbench-") as td:
        for gm, h, substeps, dist, lim, q0, taus in (paper_case(sc), panda_case()):
            pp = np.ascontiguousarray(plant_params(gm, dist, h, tau_limit=lim))
            cfn = c_plant(gm, Path(td))
            step = build_plant_step(gm, substeps)
            plant = MujocoPlant(gm, h, substeps, dist, lim)
            tau = np.ascontiguousarray(taus[0])
            qc, vc = np.array(q0, float), np.zeros(gm.n)

            def c_call():
                qc[:] = q0
                vc[:] = 0.0
                cfn(pp.ctypes.data_as(P), ctypes.c_int(substeps), ctypes.c_double(0.0), tau.ctypes.data_as(P),
                    qc.ctypes.data_as(P), vc.ctypes.data_as(P))

            def casadi_call():
                step(q0, np.zeros(gm.n), tau, 0.0, pp)

            def mj_call():
                plant.data.qpos[:], plant.data.qvel[:] = q0, 0.0
                plant.advance(tau, 0.0)
            kinds = {"C plant step (ctypes)": c_call, "CasADi plant step": casadi_call, "MuJoCo (advance)": mj_call}
            T = {k: [] for k in kinds}
            with plant.active():
                for r in range(rounds):
                    for j, k in enumerate(list(kinds)[r % 3:] + list(kinds)[:r % 3]):
                        T[k].append(batch(kinds[k], calls))
            base = np.median(T["C plant step (ctypes)"])
            for k in kinds:
                med = np.median(T[k])
                lines.append(f"   {gm.name:<9} {k:<24} {med * 1e6:8.1f} us per period ({substeps} RK4 steps)  "
                             f"{med / base:6.1f}x")
    lines.append("   (each call starts from q0 at rest: both copy the state in; MuJoCo's period includes its "
                 "Python control callback at every RK4 stage)")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

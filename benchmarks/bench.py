"""ramgen benchmarks (`make bench`): one plain-text table, sections 1-3 and the targets.

1. Controller step (paper_arm, RAM default law, bounded resolution, paper-scenario gains)
   at a mid-run state: the state and inputs of period t = 2 s of a simulate() run.
     - C timed inside C (benchmarks/step_bench.c, gcc -O2 -std=c99 against the generated
       paper_arm_ram.c + paper_arm_model.c): paper_arm_ram_step_flat in batches of calls,
       clock_gettime(CLOCK_MONOTONIC) around each batch.  Baseline: every call starts from
       the mid-run state (restored by a memcpy of the state vector before every call, inside
       the timed region; the memcpy alone is timed too).  Second row: a replay of the 1000
       recorded periods from t = 2 s, the state evolving in place (restored per batch,
       untimed), so the controller retraces the recorded run.  (Letting the state evolve
       on *fixed* inputs is not used: it runs away, |tau| ~ 2e3 N m after 1000 calls.)
     - the same C function called from Python through ctypes (ramgen.sim.cbackend.library),
       pointers prepared once, on the same replay;
     - the CasADi Function (ramgen.sim.simulate.controller_function) called with numpy arrays
       (outputs left as casadi.DM), always on the mid-run state (it is pure);
     - the plain NumPy step of benchmarks/numpy_step.py, always on the mid-run state.
1b. The Panda's structured RAM step (welding scenario, t = 2 s), timed in C the same way,
   built with the same flags, with -O3 -march=native, with the work struct on the step's
   stack (the layout before the caller-owned work struct) and as the previous text emitter
   wrote it (the builds interleaved).
1c. Worst case: every call of a whole run (the paper arm's 10 s, the welding Panda's 10 s)
   timed alone in C (benchmarks/wcet_bench.c), each period's recorded inputs replayed through
   the evolving state; p50, p99, p99.9 and max over all calls of all replays.
2. Model functions at the true parameters, q, qd from the mid-run state, qdd from the run:
   generated C (ctypes, preallocated numpy outputs) against Pinocchio's Python bindings
   (one Python call per evaluation on both sides), then C against C++ in one compiled loop
   (benchmarks/model_bench.cpp) where the wheel's headers, Eigen and g++ allow.
3. The 10 s paper scenario at 1 kHz and 10 kHz: ramgen.sim.simulate.simulate (CasADi) against
   ramgen.sim.cbackend.simulate_c, Result.wall_time and time.perf_counter around the call.

Every time is the median over batches (or runs); the kinds of measurement of one section
are interleaved round by round in a rotating order, so a slow spell of the (shared) machine
hits them all alike.  Build products go to a temporary folder.  Progress goes to stderr;
stdout is the table only.  `--quick` runs a short smoke version (fewer repetitions).
"""
from __future__ import annotations

import argparse
import ctypes
import gc
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (str(ROOT), str(HERE)):
    if p not in sys.path:
        sys.path.insert(0, p)

import casadi  # noqa: E402

from ramgen.scenario.chains import chain_toml  # noqa: E402
from ramgen.describe.load import load_robot  # noqa: E402
from ramgen.sim.cbackend import library, simulate_c  # noqa: E402
from ramgen.control.laws import LawOptions  # noqa: E402
from ramgen.control.layouts import diag_layout, input_layout, state_layout  # noqa: E402
from ramgen.model.loader import load_model  # noqa: E402
from ramgen.scenario.parse import load_scenario  # noqa: E402
from ramgen.sim.simulate import controller_function, gains_vector, simulate  # noqa: E402

import numpy_step  # noqa: E402
import text_emitter  # noqa: E402

ROBOT = "paper_arm"
SCENARIO = ROOT / "scenarios" / "paper.toml"
VARIANT = ("ram", "default", "bounded")   # the variant of the generated paper_arm_ram.c
T_MID = 2.0                           # s: the mid-run state of section 1
REPLAY = 1000                         # recorded periods from T_MID on (the "replay" rows)
TARGET_STEP_US = 2.0                  # C step median, timed in C
TARGET_PANDA_STEP_US = 20.0           # the Panda's C step median, timed in C (issue 8)
TARGET_SPEEDUP = 100.0                # NumPy step / C step
TARGET_SIM_1K_MS = 100.0              # C backend, 10 s at 1 kHz

CC = os.environ.get("CC", "gcc")
CXX = os.environ.get("CXX", "g++")
CFLAGS = ["-O2", "-std=c99"]
NATIVE = ["-O3", "-march=native"]      # section 1b's second build of the Panda's step
CXXFLAGS = ["-O2", "-DNDEBUG", "-std=c++17"]
# the pinocchio::pinocchio_default target's INTERFACE_COMPILE_DEFINITIONS (lib/cmake/pinocchio)
PIN_DEFINES = ["-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
               "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30", "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
               "-DBOOST_FUSION_INVOKE_MAX_ARITY=12"]


def log(msg: str) -> None:
    sys.stderr.write(f"[bench {time.strftime('%H:%M:%S')}] {msg}\n")
    sys.stderr.flush()


# ----------------------------------------------------------------------------- the table

class Table:
    def __init__(self):
        self.lines: list = []          # ("title", text) | ("row", ...) | ("note", text)
        self.targets: list = []

    def title(self, text):
        self.lines.append(("title", text))

    def note(self, text):
        self.lines.append(("note", text))

    def row(self, what, samples, base=None, vs="", n=""):
        """samples: per-call seconds (one per batch or run); base: the baseline's median."""
        s = np.asarray(samples, dtype=float)
        med = float(np.median(s))
        q1, q3 = (float(v) for v in np.percentile(s, [25, 75]))
        ratio = med / base if base else 1.0
        self.lines.append(("row", what, med, q1, q3, ratio, vs, n))
        return med

    def target(self, what, value_text, target_text, ok):
        self.targets.append((what, value_text, target_text, "PASS" if ok else "FAIL"))

    def render(self, header) -> str:
        rows = [ln for ln in self.lines if ln[0] == "row"]
        w_what = max([len(r[1]) for r in rows] + [40])
        w_vs = max([len(r[6]) for r in rows] + [8])
        head = f"  {'what':<{w_what}}  {'median':>10}  {'IQR (q1 .. q3)':>21}  {'ratio':>9}  {'vs':<{w_vs}}  n"
        width = max(len(head), 100)
        out = ["=" * width, *header, "=" * width]
        for ln in self.lines:
            if ln[0] == "title":
                out += ["", ln[1], head, "  " + "-" * (width - 2)]
            elif ln[0] == "note":
                out.append(f"  # {ln[1]}")
            else:
                _, what, med, q1, q3, ratio, vs, n = ln
                iqr = f"{fmt_t(q1)} .. {fmt_t(q3)}"
                out.append(f"  {what:<{w_what}}  {fmt_t(med):>10}  {iqr:>21}  {fmt_ratio(ratio):>9}  "
                           f"{vs:<{w_vs}}  {n}")
        out += ["", "targets", "  " + "-" * (width - 2)]
        wt = max([len(t[0]) for t in self.targets] + [10])
        wv = max([len(t[1]) for t in self.targets] + [10])
        wg = max([len(t[2]) for t in self.targets] + [10])
        for what, val, tgt, res in self.targets:
            out.append(f"  {what:<{wt}}  {val:>{wv}}  target {tgt:<{wg}}  {res}")
        out.append("=" * width)
        return "\n".join(out)


def fmt_t(s: float) -> str:
    if not np.isfinite(s):
        return "n/a"
    for unit, f in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if s >= f:
            return f"{s / f:.3g} {unit}" if s / f < 100 else f"{s / f:.0f} {unit}"
    return f"{s / 1e-9:.3g} ns" if s / 1e-9 < 100 else f"{s / 1e-9:.0f} ns"


def fmt_ratio(r: float) -> str:
    return f"{r:.2f}x" if r < 10 else f"{r:.3g}x" if r < 1000 else f"{r:.0f}x"


def timed_batch(fn, calls: int) -> float:
    """Seconds per call of `calls` back-to-back calls of fn (garbage collector off)."""
    gc_was = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        t1 = time.perf_counter()
    finally:
        if gc_was:
            gc.enable()
    return (t1 - t0) / calls


def run_cmd(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)


def tool_version(cmd) -> str:
    try:
        return run_cmd([cmd, "--version"]).stdout.splitlines()[0].strip()
    except (OSError, IndexError):
        return f"{cmd}: not found"


# ----------------------------------------------------------------------------- set-up

def mid_run(sc):
    """The recorded run from t = T_MID on: dict with the state at T_MID (st0), the inputs of
    REPLAY periods (inp, rows), their torques (tau), the gains, and q, qd, qdd at T_MID."""
    gm = sc.model
    k = int(round(T_MID * sc.rate))
    r = simulate(sc.with_overrides(duration=(k + REPLAY + 1) * sc.h), progress=False)
    if r.diverged:
        raise RuntimeError(f"the set-up run diverged at t = {r.diverged_at}")
    SL, IL = state_layout(gm, sc.options), input_layout(gm)
    ks = np.arange(k, k + REPLAY)
    xd, xv, xa = sc.desired(r.t[ks])
    inp = np.array([IL.pack({"t": r.t[j], "q": r.q[j], "qd": r.qd[j], "x": r.x[j], "xd": xd[i],
                             "xd_dot": xv[i], "xd_ddot": xa[i]}) for i, j in enumerate(ks)])
    return dict(st0=np.ascontiguousarray(np.concatenate([r.state[b.name][k] for b in SL.blocks])),
                inp=np.ascontiguousarray(inp), tau=r.tau[ks].copy(), g=np.ascontiguousarray(gains_vector(sc)),
                q=r.q[k].copy(), qd=r.qd[k].copy(), qdd=(r.qd[k + 1] - r.qd[k]) / sc.h)


def _vp(a: np.ndarray) -> int:
    assert a.flags.c_contiguous and a.dtype == np.float64
    return a.ctypes.data


# ----------------------------------------------------------------------------- section 1

def build_step_bench(tmp: Path, gm, rec: dict, tag: str, cflags=None, folder=None,
                     source: str = "step_bench.c") -> tuple[Path, Path]:
    """step_bench.c (or ``source``) compiled (CFLAGS unless ``cflags``) against <robot>_ram.c
    (of ``folder``, else the model's generated folder), and its data file (the recorded state,
    gains and inputs of ``rec``): (executable, data)."""
    gen, robot = Path(folder or gm.folder), gm.name
    exe = tmp / f"step_bench_{tag}"
    pick = [f'-DRAM_HEADER="{robot}_ram.h"', f"-DRAM_PREFIX={robot}_ram", f"-DRAM_MACRO={robot.upper()}_RAM"]
    p = run_cmd([CC, *(cflags or CFLAGS), *pick, "-I", gen, "-o", exe, HERE / source, gen / f"{robot}_ram.c",
                 gen / f"{robot}_model.c", "-lm"])
    if p.returncode != 0:
        raise RuntimeError(f"compiling {source} for {robot} failed:\n" + p.stderr)
    data = tmp / f"step_data_{tag}.bin"
    np.concatenate([rec["st0"], rec["g"], rec["inp"].ravel()]).astype("<f8").tofile(data)
    return exe, data


def run_step_bench(exe: Path, data: Path, periods: int, batches: int, calls: int) -> dict:
    """One run of step_bench: its per-batch times [s] by kind ("restore", "replay",
    "memcpy"), the torques it prints ("tau_first", "tau_last") and "status"."""
    p = run_cmd([exe, data, periods, batches, calls])
    if p.returncode != 0:
        raise RuntimeError(f"{Path(exe).name} failed: {p.stderr}")
    out = {"restore": [], "replay": [], "memcpy": []}
    for ln in p.stdout.splitlines():
        w = ln.split()
        if w and w[0] in ("restore", "replay", "memcpy"):
            out[w[0]].append(float(w[1]) * 1e-9)
        elif w and w[0].startswith("tau_"):
            out[w[0]] = np.array([float(v) for v in w[1:]])
        elif w and w[0] == "status":
            out["status"] = int(w[1])
    return out


def section_step(tab: Table, tmp: Path, gm, rec: dict, reps: dict, results: dict):
    st0, g, inp_all, P = rec["st0"], rec["g"], rec["inp"], len(rec["inp"])
    inp = np.ascontiguousarray(inp_all[0])
    tab.title(f"1. controller step: {ROBOT} RAM {'/'.join(VARIANT[1:])}, paper-scenario gains, "
              f"state and inputs of t = {T_MID:g} s of a simulate() run")
    exe, data = build_step_bench(tmp, gm, rec, ROBOT)

    # ctypes: the state evolves in place over the recorded periods (restored per batch, untimed)
    lib = library(gm)
    fn = lib[f"{ROBOT}_ram_step_flat"]
    fn.argtypes = [ctypes.c_void_p] * 6
    fn.restype = ctypes.c_int
    work = st0.copy()
    tau_c, diag_c = np.zeros(gm.n), np.zeros(diag_layout(gm).size)
    scratch = np.zeros(gm.manifest["c_controllers"]["ram_default"]["work_size"])   # the step's work memory
    pw, pg, pt, pdg, pk = _vp(work), _vp(g), _vp(tau_c), _vp(diag_c), _vp(scratch)
    p_inp = [_vp(row) for row in inp_all]           # rows of a C-contiguous array

    def replay_ctypes() -> float:
        np.copyto(work, st0)
        gc.disable()
        t0 = time.perf_counter()
        for pu in p_inp:
            fn(pw, pu, pg, pt, pdg, pk)
        t1 = time.perf_counter()
        gc.enable()
        return (t1 - t0) / P

    # CasADi and NumPy (pure functions: always the mid-run state)
    F = controller_function(gm, LawOptions(*VARIANT))
    call_cas = (lambda: F(st0, inp, g))
    call_np = (lambda: numpy_step.step(st0, inp, g, VARIANT))

    # agreement at the mid-run state and at the end of a replay
    np.copyto(work, st0)
    bad = int(fn(pw, _vp(inp), pg, pt, pdg, pk) != 0)
    tau_ct = tau_c.copy()
    tau_cas = np.asarray(F(st0, inp, g)[1]).ravel()
    tau_np = np.asarray(numpy_step.step(st0, inp, g, VARIANT)[1]).ravel()
    np.copyto(work, st0)
    for pu in p_inp:
        bad += int(fn(pw, pu, pg, pt, pdg, pk) != 0)
    tau_ct_last = tau_c.copy()

    R = reps["step_rounds"]
    kinds = ["c", "ctypes", "casadi", "numpy"]
    S = {k: [] for k in ("c_restore", "c_replay", "c_memcpy", *kinds[1:])}
    c_status, c_tau = [], {}
    for r in range(R):
        for i in range(len(kinds)):
            k = kinds[(i + r) % len(kinds)]
            if k == "c":
                out = run_step_bench(exe, data, P, reps["c_batches"], reps["c_calls"])
                for kind in ("restore", "replay", "memcpy"):
                    S["c_" + kind] += out[kind]
                c_tau.update({key: v for key, v in out.items() if key.startswith("tau_")})
                c_status.append(out["status"])
            elif k == "ctypes":
                S[k] += [replay_ctypes() for _ in range(reps["ctypes_batches"])]
            elif k == "casadi":
                S[k] += [timed_batch(call_cas, reps["casadi_calls"]) for _ in range(reps["casadi_batches"])]
            else:
                S[k] += [timed_batch(call_np, reps["numpy_calls"]) for _ in range(reps["numpy_batches"])]
        log(f"section 1: round {r + 1}/{R}")
    c_memcpy = S["c_memcpy"]

    base = np.median(S["c_restore"])
    nb, nc = len(S["c_restore"]), reps["c_calls"]
    tab.row("C timed in C: mid-run state, restored before every call", S["c_restore"], base, "C-in-C",
            f"{nb} batches x {nc} = {nb * nc:,} calls (memcpy incl.)")
    tab.row("  (that restore, a 1.7 kB memcpy, alone)", c_memcpy, base, "C-in-C", f"{len(c_memcpy)} x {nc}")
    nr = len(S["c_replay"])
    tab.row(f"C timed in C: replay of {P} recorded periods, state evolving", S["c_replay"], base, "C-in-C",
            f"{nr} batches x {P} = {nr * P:,} calls")
    tab.row("C via ctypes from Python: the same replay", S["ctypes"], base, "C-in-C",
            f"{len(S['ctypes'])} x {P} (cbackend lib, -O2 -fPIC)")
    tab.row("CasADi Function from Python (numpy in, DM out)", S["casadi"], base, "C-in-C",
            f"{len(S['casadi'])} x {reps['casadi_calls']}")
    tab.row("NumPy step (benchmarks/numpy_step.py)", S["numpy"], base, "C-in-C",
            f"{len(S['numpy'])} x {reps['numpy_calls']}")
    ref, last = tau_cas, rec["tau"][-1]
    tab.note(f"tau at t = {T_MID:g} s: [{', '.join(f'{v:.6g}' for v in ref)}] N m; max |diff| to CasADi: "
             f"C-in-C {np.max(np.abs(c_tau['tau_first'] - ref)):.1e}, ctypes {np.max(np.abs(tau_ct - ref)):.1e}, "
             f"NumPy {np.max(np.abs(tau_np - ref)):.1e}")
    tab.note(f"replay t = {T_MID:g} .. {T_MID + (P - 1) * float(g[0]):g} s: last tau vs the recorded run: "
             f"C-in-C {np.max(np.abs(c_tau['tau_last'] - last)):.1e}, ctypes {np.max(np.abs(tau_ct_last - last)):.1e} "
             f"N m; non-OK status: {sum(c_status)} in C, {bad} via ctypes")
    results["step_c"] = base
    results["step_numpy"] = float(np.median(S["numpy"]))


def section_panda_step(tab: Table, tmp: Path, reps: dict, results: dict):
    """The Panda's structured RAM step (three levels, the welding scenario) timed in C beside
    the paper arm's: state and inputs of t = T_MID s of a simulate() run of panda_weld.
    Compiled with CFLAGS (the target's row) and, where the compiler takes it, with NATIVE
    (vector units of this CPU), and, with CFLAGS, the same step as the previous emitter wrote it
    (CasADi's C text rewritten by regular expressions: benchmarks/text_emitter.py), all
    interleaved round by round; the builds' torques must agree bit for bit."""
    sc = load_scenario(ROOT / "scenarios" / "panda_weld.toml")
    gm = sc.model
    rec = mid_run(sc)
    tab.title(f"1b. controller step: panda RAM default (structured, {len(gm.levels)} levels), welding scenario, "
              f"t = {T_MID:g} s")
    plain, native = CFLAGS[0], " ".join(NATIVE)
    builds = {plain: build_step_bench(tmp, gm, rec, "panda")}
    try:
        builds[native] = build_step_bench(tmp, gm, rec, "panda_native", [*NATIVE, "-std=c99"])
    except RuntimeError as e:
        log(f"section 1b: no {native} build ({str(e).splitlines()[0]})")
    stack = f"{plain}, work on the step's stack (the layout before the work struct)"
    builds[stack] = build_step_bench(tmp, gm, rec, "panda_stack", [*CFLAGS, "-DWORK_ON_STACK"])
    text = f"{plain}, previous text emitter"
    log("section 1b: the Panda generated with the previous text emitter ...")
    text_emitter.generate(ROOT / "robots" / "panda.toml", tmp / "text_emitter")
    builds[text] = build_step_bench(tmp, gm, rec, "panda_text", folder=tmp / "text_emitter" / "panda")
    taus = {}
    S = {(k, kind): [] for k in builds for kind in ("restore", "replay")}
    calls = max(50, reps["c_calls"] // 20)
    for r in range(max(3, reps["step_rounds"] // 2)):
        for key in (list(builds) if r % 2 == 0 else list(builds)[::-1]):
            out = run_step_bench(*builds[key], len(rec["inp"]), max(2, reps["c_batches"] // 4), calls)
            for kind in ("restore", "replay"):
                S[key, kind] += out[kind]
            taus[key] = (out["tau_first"], out["tau_last"])
        log(f"section 1b: round {r + 1}")
    base = results.get("step_c")
    for key in builds:
        tab.row(f"Panda C timed in C ({key}): mid-run state, restored before every call", S[key, "restore"], base,
                "paper arm C-in-C" if base else "", f"{len(S[key, 'restore'])} batches x {calls} calls")
        tab.row(f"Panda C timed in C ({key}): replay of {len(rec['inp'])} recorded periods", S[key, "replay"], base,
                "paper arm C-in-C" if base else "", f"{len(S[key, 'replay'])} batches")
    same = all(np.array_equal(a, b) for a, b in zip(taus[plain], taus[text]))
    ratio = float(np.median(S[plain, "restore"]) / np.median(S[text, "restore"]))
    tab.note(f"graph emitter / previous text emitter, Panda step ({plain}): {ratio:.3f}x the time; "
             f"torques {'bit for bit equal' if same else 'DIFFER'}")
    same_ws = all(np.array_equal(a, b) for a, b in zip(taus[plain], taus[stack]))
    ws = float(np.median(S[plain, "restore"]) / np.median(S[stack, "restore"]))
    tab.note(f"caller's work struct / work on the stack, Panda step ({plain}): {ws:.3f}x the time; "
             f"torques {'bit for bit equal' if same_ws else 'DIFFER'}")
    results["panda_work_vs_stack"], results["panda_work_stack_same"] = ws, same_ws
    results["step_c_panda"] = float(np.median(S[plain, "restore"]))
    results["panda_graph_vs_text"] = ratio
    results["panda_graph_text_same"] = same
    if native in builds:
        results["step_c_panda_native"] = float(np.median(S[native, "restore"]))


def whole_run(sc):
    """The recorded closed-loop run (generated C backend), every period: dict with the
    initial controller state (st0), the inputs of every period (inp, rows), the gains and
    the torques the run commanded (tau)."""
    gm = sc.model
    r = simulate_c(sc)
    if r.diverged:
        raise RuntimeError(f"the recorded run of {gm.name} diverged at t = {r.diverged_at}")
    SL, IL = state_layout(gm, sc.options), input_layout(gm)
    xd, xv, xa = sc.desired(r.t)
    inp = np.array([IL.pack({"t": r.t[j], "q": r.q[j], "qd": r.qd[j], "x": r.x[j], "xd": xd[j],
                             "xd_dot": xv[j], "xd_ddot": xa[j]}) for j in range(len(r.t))])
    return dict(st0=np.ascontiguousarray(np.concatenate([r.state[b.name][0] for b in SL.blocks])),
                inp=np.ascontiguousarray(inp), tau=r.tau.copy(), g=np.ascontiguousarray(gains_vector(sc)))


def section_wcet(tab: Table, tmp: Path, reps: dict, results: dict):
    """Worst case, not median: every call of a whole run timed alone (benchmarks/wcet_bench.c),
    the paper arm's and the welding Panda's, each period's actual inputs replayed from the
    recorded closed-loop run, REPEATS replays; p50, p99, p99.9 and max over all calls."""
    tab.title("1c. worst case: every step of a whole run timed alone (each period's recorded inputs replayed), "
              f"{CFLAGS[0]}")
    for name in ("paper", "panda_weld"):
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        gm = sc.model
        log(f"section 1c: recording the {name} run")
        rec = whole_run(sc)
        robot, P = gm.name, len(rec["inp"])
        exe, data = build_step_bench(tmp, gm, rec, f"wcet_{robot}", source="wcet_bench.c")
        out = tmp / f"wcet_{robot}.times"
        repeats = reps["wcet_repeats"]
        q = run_cmd([exe, data, P, repeats, out])
        if q.returncode != 0:
            raise RuntimeError(f"wcet_bench for {robot} failed: {q.stderr}")
        lines = {ln.split()[0]: ln.split()[1:] for ln in q.stdout.splitlines() if ln.strip()}
        t = np.fromfile(out, dtype="<f8") * 1e-9
        dtau = float(np.max(np.abs(np.array([float(v) for v in lines["tau_last"]]) - rec["tau"][-1])))
        pct = {k: float(np.percentile(t, v)) for k, v in (("p50", 50), ("p99", 99), ("p99.9", 99.9))}
        pct["max"] = float(t.max())
        worst = int(np.argmax(t)) % P
        per = t.reshape(repeats, P).min(axis=0)    # each period's fastest replay: the machine's spells removed
        kp = int(np.argmax(per))
        tab.note(f"{robot} RAM ({sc.duration:g} s run, {P} periods x {repeats} replays = {t.size} calls): "
                 + ", ".join(f"{k} {fmt_t(v)}" for k, v in pct.items())
                 + f" (max at period {worst}, t = {worst * sc.h:.3f} s); timer {float(lines['timer'][0]):.0f} ns; "
                 f"calls not OK {lines['status'][0]}; last torque vs the recorded run {dtau:.1e} N m")
        tab.note(f"  {robot}, each period at its fastest of the {repeats} replays (what the data costs, the "
                 f"machine's spells removed): median {fmt_t(float(np.median(per)))}, p99.9 "
                 f"{fmt_t(float(np.percentile(per, 99.9)))}, max {fmt_t(float(per[kp]))} at t = {kp * sc.h:.3f} s")
        pct["data_max"] = float(per[kp])
        results[f"wcet_{robot}"] = pct


# ----------------------------------------------------------------------------- section 2

def find_eigen(prefix: Path):
    cands = [os.environ.get("EIGEN3_INCLUDE_DIR", ""), prefix / "include" / "eigen3",
             "/usr/include/eigen3", "/usr/local/include/eigen3"]
    for c in cands:
        if c and (Path(c) / "Eigen" / "Core").exists():
            return Path(c)
    return None


def section_model(tab: Table, tmp: Path, gm, q, qd, qdd, reps: dict):
    tab.title(f"2. model functions, {ROBOT} at the true parameters (q, qd, qdd of t = {T_MID:g} s of the run); "
              "ratio = time / the Pinocchio row of the pair")
    try:
        import pinocchio as pin
        import pin_arm
    except ImportError as e:
        tab.note(f"SKIPPED: Pinocchio's Python bindings cannot be imported ({e}); `pip install pin==4.1.0`")
        return
    robot = load_robot(ROOT / "robots" / f"{ROBOT}.toml")
    model = pin_arm.build_pinocchio_model(robot)
    data = model.createData()
    th = np.ascontiguousarray(gm.theta_d)
    q, qd, qdd = (np.ascontiguousarray(v, dtype=float) for v in (q, qd, qdd))
    zero = np.zeros(model.nv)
    n, pd = gm.n, len(th)

    lib = library(gm)
    fM, fN, fY = lib[f"{ROBOT}_M"], lib[f"{ROBOT}_nle"], lib[f"{ROBOT}_Ydr"]
    for f, k in ((fM, 3), (fN, 4), (fY, 5)):
        f.argtypes = [ctypes.c_void_p] * k
        f.restype = ctypes.c_int
    M, nle, Ydr = np.zeros(n * n), np.zeros(n), np.zeros(n * pd)
    pq, pqd, pqdd, pth = _vp(q), _vp(qd), _vp(qdd), _vp(th)
    pM, pN, pY = _vp(M), _vp(nle), _vp(Ydr)

    calls = {
        "gen_M": lambda: fM(pq, pth, pM),
        "pin_crba": lambda: pin.crba(model, data, q),
        "gen_nle": lambda: fN(pq, pqd, pth, pN),
        "pin_rnea": lambda: pin.rnea(model, data, q, qd, zero),
        "gen_Ydr": lambda: fY(pq, pqd, pqd, pqdd, pY),
        "pin_regressor": lambda: pin.computeJointTorqueRegressor(model, data, q, qd, qdd),
    }
    # agreement
    for f in calls.values():
        f()
    Mp = pin.crba(model, data, q).copy()
    Mp = np.triu(Mp) + np.triu(Mp, 1).T
    pi = pin_arm.dynamic_parameters(model)
    tau_pin = pin.computeJointTorqueRegressor(model, data, q, qd, qdd).copy() @ pi
    err_py = (np.max(np.abs(M.reshape(n, n, order="F") - Mp)),
              np.max(np.abs(nle - pin.rnea(model, data, q, qd, zero))),
              np.max(np.abs(Ydr.reshape(n, pd, order="F") @ th - tau_pin)))

    S = {k: [] for k in calls}
    keys = list(calls)
    R = reps["model_rounds"]
    for r in range(R):
        for i in range(len(keys)):
            k = keys[(i + r) % len(keys)]
            S[k] += [timed_batch(calls[k], reps["model_calls"]) for _ in range(reps["model_batches"])]
    log("section 2: Python-level calls done")

    nrow = f"{R * reps['model_batches']} x {reps['model_calls']}"
    tab.note("2a. one Python call per evaluation (generated C: ctypes, pointers prepared once, "
             "preallocated numpy outputs)")
    pairs = (("gen_M", "pin_crba", "generated C  M(q)            (ctypes)", "pin.crba (upper triangle)",
              "pin.crba"),
             ("gen_nle", "pin_rnea", "generated C  nle = C(q,qd) qd (ctypes)", "pin.rnea(q, qd, 0)",
              "pin.rnea"),
             ("gen_Ydr", "pin_regressor", "generated C  Y_dr 3x7 (qdr=qd, qddr=qdd)",
              "pin.computeJointTorqueRegressor 3x30", "pin.regressor"))
    for g_, p_, gname, pname, vs in pairs:
        base = np.median(S[p_])
        tab.row(gname, S[g_], base, vs, nrow)
        tab.row(pname, S[p_], base, vs, nrow)
    tab.note(f"max |generated - Pinocchio|: M {err_py[0]:.1e}, nle {err_py[1]:.1e}, "
             f"Y_dr theta_d vs Y_pin pi {err_py[2]:.1e}")

    # C against C++ in one compiled loop
    tab.note("2b. C and C++ in one compiled loop (model_bench.cpp): generated C vs Pinocchio C++")
    cpp_compare(tab, tmp, gm, model, q, qd, qdd, th, reps, ROBOT)


def cpp_compare(tab: Table, tmp: Path, gm, model, q, qd, qdd, th, reps: dict, robot: str, rows: bool = True,
                obj: Path | None = None):
    """Generated M, nle, Y_dr (C) against Pinocchio's crba, rnea, regressor (C++), one loop;
    returns the median seconds per call by key (None when it cannot be built).  ``obj``: the
    model's object file, already compiled with CFLAGS (else compiled here)."""
    import pinocchio as pin
    import pin_arm
    keys = ["gen_M", "pin_crba", "gen_nle", "pin_rnea", "gen_Ydr", "pin_regressor"]
    pd = len(th)
    # the wheel's install prefix (.../site-packages/cmeel.prefix): the first folder above the
    # Python package that holds include/pinocchio
    prefix = next((d for d in Path(pin.__file__).resolve().parents if (d / "include" / "pinocchio").is_dir()),
                  Path(pin.__file__).resolve().parent)
    why = None
    eigen = find_eigen(prefix)
    libpin = prefix / "lib" / "libpinocchio_default.so"
    if shutil.which(CXX) is None:
        why = f"no C++ compiler {CXX!r} (set CXX)"
    elif not (prefix / "include" / "pinocchio" / "algorithm" / "crba.hpp").exists() or not libpin.exists():
        why = f"no Pinocchio headers or libpinocchio_default.so under {prefix}"
    elif eigen is None:
        why = ("the pin wheel ships no Eigen headers (no cmeel.prefix/include/eigen3; none in "
               "/usr/include/eigen3 or $EIGEN3_INCLUDE_DIR): `pip install cmeel-eigen==3.4.1` "
               "or `apt-get install libeigen3-dev` enables it")
    if why is None:
        log(f"section 2: compiling model_bench.cpp against {prefix} (Eigen: {eigen}) ...")
        t0 = time.perf_counter()
        if obj is None:
            obj = tmp / f"{robot}_model.o"
            p = run_cmd([CC, *CFLAGS, "-c", "-I", gm.folder, "-o", obj, gm.folder / f"{robot}_model.c"])
        else:
            p = subprocess.CompletedProcess([], 0, "", "")
        if p.returncode == 0:
            exe = tmp / f"model_bench_{robot}"
            which = [f"-DBENCH_ROBOT={robot}", f"-DBENCH_ROBOT_UPPER={robot.upper()}",
                     f'-DBENCH_HEADER="{robot}_model.h"']
            p = run_cmd([CXX, *CXXFLAGS, *PIN_DEFINES, *which, "-I", prefix / "include", "-I", eigen, "-I", gm.folder,
                         "-o", exe, HERE / "model_bench.cpp", obj, f"-L{prefix / 'lib'}",
                         f"-Wl,-rpath,{prefix / 'lib'}", "-lpinocchio_default", "-lm"])
        if p.returncode != 0:
            err = [ln for ln in p.stderr.splitlines() if "error" in ln][:1] or p.stderr.splitlines()[-1:]
            why = f"building model_bench.cpp failed: {err[0][:160] if err else '?'}"
        else:
            log(f"section 2: built in {time.perf_counter() - t0:.1f} s; running")
    if why is not None:
        tab.note(f"SKIPPED: {why}")
        return None
    dfile = tmp / f"{robot}_model_data.txt"
    dfile.write_text(pin_arm.model_text(model) + "\n" + " ".join(repr(float(v)) for v in (*q, *qd, *qdd))
                     + f"\n{pd} " + " ".join(repr(float(v)) for v in th) + "\n")
    p = run_cmd([exe, dfile, reps["cpp_rounds"], reps["cpp_calls"]])
    if p.returncode != 0:
        tab.note(f"SKIPPED: model_bench failed: {p.stderr.strip()[:160]}")
        return None
    T = {k: [] for k in keys}
    errs = {}
    for ln in p.stdout.splitlines():
        w = ln.split()
        if w[0] in T:
            T[w[0]].append(float(w[1]) * 1e-9)
        elif w[0].startswith("err_"):
            errs[w[0][4:]] = float(w[1])
    nrow = f"{reps['cpp_rounds']} x {reps['cpp_calls']}"
    pairs = (("gen_M", "pin_crba", f"generated C  {robot}_M", "pinocchio::crba (wheel's .so)", "crba (C++)"),
             ("gen_nle", "pin_rnea", f"generated C  {robot}_nle", "pinocchio::rnea(q, qd, 0)", "rnea (C++)"),
             ("gen_Ydr", "pin_regressor", f"generated C  {robot}_Ydr",
              "pinocchio::computeJointTorqueRegressor", "regressor (C++)"))
    for g_, p_, gname, pname, vs in pairs:
        if rows:
            base = np.median(T[p_])
            tab.row(gname, T[g_], base, vs, nrow)
            tab.row(pname, T[p_], base, vs, nrow)
    if rows:
        tab.note(f"max |generated - Pinocchio| in C++: M {errs.get('M', np.nan):.1e}, "
                 f"nle {errs.get('nle', np.nan):.1e}, Y_dr theta_d vs Y_pin pi {errs.get('Y', np.nan):.1e}; "
                 f"C {' '.join(CFLAGS)}, C++ {' '.join(CXXFLAGS)} (Pinocchio's algorithms run the wheel's "
                 f"precompiled code); Eigen {eigen}")
    return {k: float(np.median(v)) for k, v in T.items()}


def measured_child(cmd, env=None):
    """Run cmd: (returncode, stderr, wall s, peak RSS GB).  The peak comes from
    /usr/bin/time (the child's own high-water mark); without it, from os.wait4, which on
    Linux also counts the resident set the child inherited from this process at fork."""
    timer = shutil.which("time") or ("/usr/bin/time" if Path("/usr/bin/time").exists() else None)
    full = ([timer, "-f", "maxrss_kb %M"] if timer else []) + [str(c) for c in cmd]
    t0 = time.perf_counter()
    p = subprocess.Popen(full, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    err = p.stderr.read().decode()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    rss = ru.ru_maxrss / 1e6
    tail = err.strip().splitlines()[-1:] if timer else []
    if tail and tail[0].startswith("maxrss_kb "):
        rss = int(tail[0].split()[1]) / 1e6
        err = "\n".join(ln for ln in err.strip().splitlines()[:-1] if not ln.startswith("Command exited"))
    return p.returncode, err, wall, rss


def section_scaling(tab: Table, tmp: Path, reps: dict, max_n: int = 9):
    """Planar chains n = 2..max_n and the Panda: parameter sizes, op counts, C size,
    generation and compile cost, model functions in C vs Pinocchio (C++ and Python)."""
    import pinocchio as pin
    import pin_arm
    tab.title("5. scaling: planar chains (planar4's pattern, n links) and the Panda")
    env = dict(os.environ, PYTHONHASHSEED="0")
    lines = []
    head = ("robot", "th_d", "th_k", "th_dk", "ops M/nle/Ydr", "RAM ops", "model C", "RAM C", "gen s", "RSS GB",
            "cc model s", "cc RAM s", "M/crba C:C++ ns", "nle/rnea ns", "Ydr/regr ns", "pin py crba/rnea/regr us")
    robots = [(f"chain{n}", n) for n in range(2, max_n + 1)] + [("panda", None)]
    targets = []
    for name, n in robots:
        log(f"section 5: {name}")
        if n is None:
            src = ROOT / "robots" / "panda.toml"
        else:
            src = tmp / f"{name}.toml"
            src.write_text(chain_toml(n))
        out = tmp / "scaling"
        rc, err, gen_s, rss = measured_child([sys.executable, "-m", "ramgen.derive", "--out", out, src], env=env)
        if rc != 0:
            lines.append(f"{name}: generation failed: {err.strip()[:120]}")
            continue
        gm = load_model(name, out)
        mf = gm.manifest
        ops = {r["quantity"]: r["ops"]["total"] for r in mf["functions"]}
        ram_ops = mf["controllers"].get("ram_default", {}).get("ops", {}).get("total")
        model_c = gm.folder / f"{name}_model.c"
        ram_c = gm.folder / f"{name}_ram.c"
        t0 = time.perf_counter()
        run_cmd([CC, *CFLAGS, "-c", "-o", tmp / "m.o", model_c])
        cc_model = time.perf_counter() - t0
        cc_ram = None
        if ram_c.exists() and ram_c.stat().st_size <= 4e6:  # larger ones take minutes and GBs
            t0 = time.perf_counter()
            run_cmd([CC, *CFLAGS, "-c", "-o", tmp / "r.o", ram_c])
            cc_ram = time.perf_counter() - t0
        if n is None:
            robot = load_robot(src)
            model = pin_arm.urdf_model(robot, ROOT / "robots")[0]
        else:
            model = pin_arm.build_pinocchio_model(load_robot(src))
        data = model.createData()
        rng = np.random.default_rng(3)
        q, qd, qdd = (np.ascontiguousarray(rng.uniform(-1, 1, gm.n)) for _ in range(3))
        T = cpp_compare(tab, tmp, gm, model, q, qd, qdd, np.ascontiguousarray(gm.theta_d), reps, name, rows=False)
        py = [np.median([timed_batch(f, 2000) for _ in range(5)]) * 1e6 for f in
              (lambda: pin.crba(model, data, q), lambda: pin.rnea(model, data, q, qd, qdd),
               lambda: pin.computeJointTorqueRegressor(model, data, q, qd, qdd))]

        def ns(a, b):
            return "-" if T is None else f"{T[a] * 1e9:.0f}:{T[b] * 1e9:.0f}"
        row = (name, len(gm.theta_d), len(gm.theta_k), len(mf["coupling"]),
               f"{ops['M']}/{ops['nle']}/{ops['Ydr']}", "-" if ram_ops is None else ram_ops,
               f"{model_c.stat().st_size / 1e6:.2f} MB", f"{ram_c.stat().st_size / 1e6:.2f} MB" if ram_c.exists() else "-",
               f"{gen_s:.1f}", f"{rss:.2f}", f"{cc_model:.1f}", "-" if cc_ram is None else f"{cc_ram:.1f}",
               ns("gen_M", "pin_crba"), ns("gen_nle", "pin_rnea"), ns("gen_Ydr", "pin_regressor"),
               "/".join(f"{v:.2f}" for v in py))
        lines.append(" | ".join(str(c) for c in row))
        if n == 7:   # issue 7's targets for the 7-link chain (tip + squared-distance tasks)
            targets.append((gen_s, ram_c.stat().st_size if ram_c.exists() else None))
        shutil.rmtree(out, ignore_errors=True)
    tab.note(" | ".join(head))
    for ln in lines:
        tab.note(ln)
    for gen_s, size in targets:
        tab.target("7-link chain: generation (wall)", f"{gen_s:.1f} s", "<= 30 s", gen_s <= 30)
        tab.target("7-link chain: RAM controller C (structured step)",
                   "-" if size is None else f"{size / 1e6:.2f} MB", "<= 1 MB", size is not None and size <= 1e6)
    tab.note("C:C++ = generated C / Pinocchio C++ in one compiled loop (model_bench.cpp); RAM C compiled "
             "only up to 4 MB; RAM ops of structured steps count every multiply-add of their dense products")


def section_spatial(tab: Table, tmp: Path, reps: dict):
    """The Panda (robots/panda.toml): generation cost, C size and compile time, and its
    model functions in C against Pinocchio C++ built from the same URDF."""
    import resource
    tab.title("4. spatial arm: robots/panda.toml (7 DOF, URDF), generation and model functions")
    out = tmp / "gen"
    t0 = time.perf_counter()
    p = run_cmd([sys.executable, "-m", "ramgen.derive", "--out", out, ROOT / "robots" / "panda.toml"],
                env=dict(os.environ, PYTHONHASHSEED="0"))
    gen_s = time.perf_counter() - t0
    rss_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1e6
    if p.returncode != 0:
        tab.note(f"SKIPPED: generation failed: {p.stderr.strip()[:160]}")
        return
    folder = out / "panda"
    size = sum(f.stat().st_size for f in folder.glob("*.c"))
    t0 = time.perf_counter()
    p = run_cmd([CC, "-O2", "-std=c99", "-c", "-o", tmp / "pm.o", folder / "panda_model.c"])
    cc_s = time.perf_counter() - t0
    gm = load_model("panda", out)
    tab.note(f"theta_d {len(gm.theta_d)}, theta_k {len(gm.theta_k)}, theta_dk {len(gm.manifest['coupling'])}; "
             "ops " + ", ".join(f"{r['quantity']} {r['ops']['total']}" for r in gm.manifest["functions"]
                                if r["quantity"] in ("M", "nle", "C", "Ydr", "Yd")))
    tab.target("Panda generation (wall; peak RSS of the largest child so far)", f"{gen_s:.1f} s ({rss_gb:.2f} GB)",
               "<= 120 s, <= 4 GB", gen_s <= 120 and rss_gb <= 4)
    tab.target("Panda generated C (model + plant)", f"{size / 1e6:.2f} MB", "<= 3 MB", size <= 3e6)
    tab.target("gcc -O2 of panda_model.c", f"{cc_s:.1f} s", "<= 30 s", cc_s <= 30 and p.returncode == 0)
    try:
        import pin_arm
    except ImportError as e:
        tab.note(f"SKIPPED: Pinocchio's Python bindings cannot be imported ({e})")
        return
    robot = load_robot(ROOT / "robots" / "panda.toml")
    model = pin_arm.urdf_model(robot, ROOT / "robots")[0]
    rng = np.random.default_rng(1)
    q, qd, qdd = (rng.uniform(-1, 1, gm.n) for _ in range(3))
    tab.note("4b. C and C++ in one compiled loop (model_bench.cpp): generated C vs Pinocchio C++, Panda")
    cpp_compare(tab, tmp, gm, model, q, qd, qdd, np.ascontiguousarray(gm.theta_d), reps, "panda")


def section_tree(tab: Table, tmp: Path, reps: dict):
    """The G1's upper body (robots/trees/g1_upper.toml, a kinematic tree of 17 DOF):
    generation cost, C size, gcc -O2 of the model and the RAM controller (the two compiled
    side by side, one per core), and its model functions against Pinocchio C++."""
    tab.title("4c. kinematic tree: robots/trees/g1_upper.toml (waist 3 + arms 2 x 7 DOF, URDF)")
    out = tmp / "gen_tree"
    code, err, gen_s, rss_gb = measured_child([sys.executable, "-m", "ramgen.derive", "--out", out,
                                               ROOT / "robots" / "trees" / "g1_upper.toml"],
                                              env=dict(os.environ, PYTHONHASHSEED="0"))
    if code != 0:
        tab.note(f"SKIPPED: generation failed: {err.strip()[:160]}")
        return
    folder = out / "g1_upper"
    gm = load_model("g1_upper", out)
    sizes = {f.name: f.stat().st_size for f in sorted(folder.glob("*.c"))}
    tab.note(f"theta_d {len(gm.theta_d)}, theta_k {len(gm.theta_k)}, theta_dk {len(gm.manifest['coupling'])}; "
             "C files " + ", ".join(f"{k} {v / 1e6:.1f} MB" for k, v in sizes.items()))
    tab.target("tree generation (wall; peak RSS)", f"{gen_s:.1f} s ({rss_gb:.2f} GB)", "<= 180 s, <= 4 GB",
               gen_s <= 180 and rss_gb <= 4)
    total = sum(sizes.values())
    tab.target("tree generated C (all files)", f"{total / 1e6:.1f} MB", "<= 6 MB", total <= 6e6)
    timer = shutil.which("time") or "/usr/bin/time"
    log("section 4c: gcc -O2 of g1_upper_model.c and g1_upper_ram.c, side by side (minutes) ...")
    procs = {}
    for stem in ("model", "ram"):
        src = folder / f"g1_upper_{stem}.c"
        procs[stem] = subprocess.Popen([timer, "-f", "%e %M", CC, *CFLAGS, "-c", "-I", folder, "-o",
                                        tmp / f"g1_upper_{stem}.o", src], stderr=subprocess.PIPE, text=True)
    cc = {}
    for stem, p in procs.items():
        err = p.stderr.read()
        p.wait()
        last = err.strip().splitlines()[-1].split() if err.strip() else ["nan", "0"]
        cc[stem] = (p.returncode, float(last[0]), int(last[1]) / 1e6)
    for stem, (rc_, sec, gb) in cc.items():
        tab.note(f"gcc {' '.join(CFLAGS)} g1_upper_{stem}.c: {sec:.0f} s, {gb:.2f} GB{'' if rc_ == 0 else ' (FAILED)'}")
    worst = max(c[1] for c in cc.values())
    tab.target("gcc -O2 of the tree's model + RAM controller (each on its own core; the slower)",
               f"{worst:.0f} s", "<= 120 s total", worst <= 120 and all(c[0] == 0 for c in cc.values()))
    if cc["model"][0] != 0:
        return
    try:
        import pin_arm
    except ImportError as e:
        tab.note(f"SKIPPED: Pinocchio's Python bindings cannot be imported ({e})")
        return
    robot = load_robot(ROOT / "robots" / "trees" / "g1_upper.toml")
    model = pin_arm.urdf_model(robot, ROOT / "robots" / "trees")[0]
    rng = np.random.default_rng(1)
    q, qd, qdd = (rng.uniform(-1, 1, gm.n) for _ in range(3))
    tab.note("4d. C and C++ in one compiled loop (model_bench.cpp): generated C vs Pinocchio C++, G1 upper body")
    cpp_compare(tab, tmp, gm, model, q, qd, qdd, np.ascontiguousarray(gm.theta_d), reps, "g1_upper",
                obj=tmp / "g1_upper_model.o")


# ----------------------------------------------------------------------------- section 3

def section_sim(tab: Table, sc, reps: dict, results: dict):
    tab.title(f"3. closed loop: the paper scenario, {sc.duration:g} s, in-process time per run "
              "(ratio = time / the C backend at the same rate, same clock)")
    rates = (1000.0, 10000.0)
    scs = {r: sc.with_overrides(rate=r) for r in rates}
    # warm-up: the C library (compiled once per source hash) and CasADi's first call
    for r in rates:
        simulate_c(scs[r])
    simulate(sc.with_overrides(duration=0.5), progress=False)
    runs = [(b, r) for r in rates for b in ("c", "casadi")]
    W = {k: [] for k in runs}
    P = {k: [] for k in runs}
    div = []
    R = reps["sim_rounds"]
    for i in range(R):
        for j in range(len(runs)):
            b, r = runs[(i + j) % len(runs)]
            fn = simulate_c if b == "c" else (lambda s: simulate(s, progress=False))
            gc.collect()
            t0 = time.perf_counter()
            res = fn(scs[r])
            t1 = time.perf_counter()
            W[(b, r)].append(res.wall_time)
            P[(b, r)].append(t1 - t0)
            if res.diverged:
                div.append(f"{b} {r:g} Hz at t = {res.diverged_at}")
        log(f"section 3: round {i + 1}/{R}")
    for r in rates:
        lbl = f"{r / 1000:g} kHz"
        for clock, D in (("perf_counter", P), ("Result.wall_time", W)):
            base = np.median(D[("c", r)])
            steps = scs[r].steps
            tab.row(f"C backend  (simulate_c)  {lbl}, {clock}", D[("c", r)], base, f"C {lbl}",
                    f"{R} runs, {steps} periods, {scs[r].substeps} RK4 substeps each")
            tab.row(f"CasADi     (simulate)    {lbl}, {clock}", D[("casadi", r)], base, f"C {lbl}", f"{R} runs")
    for r in rates:
        tab.note(f"{r / 1000:g} kHz real-time factor (perf_counter): C {sc.duration / np.median(P[('c', r)]):.0f}x, "
                 f"CasADi {sc.duration / np.median(P[('casadi', r)]):.1f}x")
    tab.note("diverged: " + ("; ".join(div) if div else "none") + ".  Result.wall_time: CasADi's includes building "
             "the closed-loop graph and its mapaccum; simulate_c's is the C loop alone (perf_counter adds the "
             "set-up and assembling the Result)")
    results["sim_c_1k_perf"] = float(np.median(P[("c", 1000.0)]))
    results["sim_c_1k_wall"] = float(np.median(W[("c", 1000.0)]))


# ----------------------------------------------------------------------------- main

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a short smoke run (fewer repetitions)")
    ap.add_argument("--only-scaling", action="store_true", help="section 5 (scaling) alone")
    ap.add_argument("--only-wcet", action="store_true", help="section 1c (worst-case step times) alone")
    ap.add_argument("--only-tree", action="store_true", help="section 4c (the kinematic tree) alone")
    args = ap.parse_args(argv)
    reps = dict(step_rounds=11, c_batches=20, c_calls=1000, ctypes_batches=8,
                casadi_batches=10, casadi_calls=200, numpy_batches=8, numpy_calls=30,
                model_rounds=9, model_batches=4, model_calls=2000, cpp_rounds=60, cpp_calls=20000,
                sim_rounds=5, wcet_repeats=5)
    if args.quick:
        reps.update(step_rounds=2, c_batches=5, ctypes_batches=3, casadi_batches=3, numpy_batches=2,
                    model_rounds=2, model_batches=2, cpp_rounds=6, cpp_calls=5000, sim_rounds=1,
                    wcet_repeats=1)
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    if args.only_scaling:
        tab = Table()
        with tempfile.TemporaryDirectory(prefix="ramgen-bench-") as td:
            section_scaling(tab, Path(td), reps, max_n=5 if args.quick else 9)
        tab.note(f"bench.py --only-scaling total {time.perf_counter() - t_start:.0f} s, load avg "
                 f"{load0[0]:.2f} at start, {os.getloadavg()[0]:.2f} at end")
        print(tab.render([f"ramgen benchmarks, section 5 alone; {os.cpu_count()} CPUs; {platform.platform()}"]))
        return 0
    if args.only_tree:
        tab = Table()
        with tempfile.TemporaryDirectory(prefix="ramgen-bench-") as td:
            section_tree(tab, Path(td), reps)
        print(tab.render([f"ramgen benchmarks, section 4c alone; {os.cpu_count()} CPUs; {platform.platform()}"]))
        return 0
    if args.only_wcet:
        tab, results = Table(), {}
        with tempfile.TemporaryDirectory(prefix="ramgen-bench-") as td:
            section_wcet(tab, Path(td), reps, results)
        print(tab.render([f"ramgen benchmarks, section 1c alone; {os.cpu_count()} CPUs; {platform.platform()}"]))
        return 0
    sc = load_scenario(SCENARIO)
    gm = sc.model
    log("set-up: simulate() to the mid-run state, C library")
    rec = mid_run(sc)
    library(gm)
    tab = Table()
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="ramgen-bench-") as td:
        tmp = Path(td)
        section_step(tab, tmp, gm, rec, reps, results)
        section_panda_step(tab, tmp, reps, results)
        section_wcet(tab, tmp, reps, results)
        section_model(tab, tmp, gm, rec["q"], rec["qd"], rec["qdd"], reps)
        section_sim(tab, sc, reps, results)
        section_spatial(tab, tmp, reps)
        section_tree(tab, tmp, reps)
        section_scaling(tab, tmp, reps, max_n=5 if args.quick else 9)

    c_us = results["step_c"] * 1e6
    speed = results["step_numpy"] / results["step_c"]
    tab.target("C step median, timed in C", f"{c_us:.3f} us", f"<= {TARGET_STEP_US:g} us", c_us <= TARGET_STEP_US)
    p_us = results["step_c_panda"] * 1e6
    tab.target("Panda C step median (structured, three levels), timed in C", f"{p_us:.1f} us",
               f"<= {TARGET_PANDA_STEP_US:g} us", p_us <= TARGET_PANDA_STEP_US)
    if "step_c_panda_native" in results:
        n_us = results["step_c_panda_native"] * 1e6
        tab.target(f"  the same, built {' '.join(NATIVE)}", f"{n_us:.1f} us", f"<= {TARGET_PANDA_STEP_US:g} us",
                   n_us <= TARGET_PANDA_STEP_US)
    gv = results["panda_graph_vs_text"]
    tab.target("Panda C step, graph emitter / previous text emitter (same torques)",
               f"{gv:.3f}x ({'bit for bit' if results['panda_graph_text_same'] else 'torques DIFFER'})", "<= 1.00x",
               gv <= 1.0 and results["panda_graph_text_same"])
    wv = results["panda_work_vs_stack"]
    tab.target("Panda C step, caller's work struct / work on the stack (same torques)",
               f"{wv:.3f}x ({'bit for bit' if results['panda_work_stack_same'] else 'torques DIFFER'})", "<= 1.03x",
               wv <= 1.03 and results["panda_work_stack_same"])
    tab.target("NumPy step / C step (timed in C)", f"{speed:.0f}x", f">= {TARGET_SPEEDUP:g}x", speed >= TARGET_SPEEDUP)
    perf_ms, wall_ms = results["sim_c_1k_perf"] * 1e3, results["sim_c_1k_wall"] * 1e3
    tab.target("C backend, 10 s at 1 kHz (perf_counter; wall_time)",
               f"{perf_ms:.1f} ms ({wall_ms:.1f} ms)", f"<= {TARGET_SIM_1K_MS:g} ms (perf_counter)",
               perf_ms <= TARGET_SIM_1K_MS)
    cpu = "?"
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    try:
        import pinocchio as pin
        pin_version = pin.__version__
    except ImportError:
        pin_version = "not installed"
    header = [f"ramgen benchmarks{' (--quick)' if args.quick else ''}: {ROBOT}, {SCENARIO.relative_to(ROOT)}; "
              f"medians, interleaved rounds",
              f"machine: {cpu}, {os.cpu_count()} CPUs, load avg {load0[0]:.2f} at start; {platform.platform()}",
              f"python {platform.python_version()}, numpy {np.__version__}, casadi {casadi.__version__}, "
              f"pinocchio {pin_version}; {tool_version(CC)}; C flags {' '.join(CFLAGS)}"]
    tab.note(f"bench.py total {time.perf_counter() - t_start:.0f} s, load avg at end {os.getloadavg()[0]:.2f}")
    print(tab.render(header))
    return 0


if __name__ == "__main__":
    sys.exit(main())

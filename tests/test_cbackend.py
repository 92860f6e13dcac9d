"""The generated C controller and plant: equivalence, reentrancy, NaN handling, sanitizers."""
from __future__ import annotations

import ctypes
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.sim.cbackend import library, simulate_c
from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.model.loader import load_model
from ramgen.sim.plant import build_plant_step, plant_params
from ramgen.scenario.parse import load_scenario
from ramgen.sim.simulate import controller_function, gains_vector, initial_state, simulate

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "generated" / "paper_arm"
PAPER = ROOT / "scenarios/paper.toml"
D = ctypes.POINTER(ctypes.c_double)


def ptr(a):
    return a.ctypes.data_as(D)


@pytest.fixture(scope="module")
def gm():
    return load_model("paper_arm")


@pytest.fixture(scope="module")
def lib(gm):
    return library(gm)


@pytest.fixture(scope="module")
def sc():
    return load_scenario(PAPER)


@pytest.mark.parametrize("scheme,law", [("ram", "default"), ("ch", "paper")])
def test_c_backend_equals_casadi_over_the_paper_run(sc, scheme, law):
    s = sc.with_overrides(scheme=scheme, law=law)
    rc, rp = simulate_c(s), simulate(s, progress=False)
    assert not rc.diverged and not rp.diverged
    assert np.isfinite(rc.tau).all()
    # same kernels, same operation order: agreement to round-off at every period
    assert np.max(np.abs(rc.tau - rp.tau)) <= 1e-9
    assert np.max(np.abs(rc.q - rp.q)) <= 1e-9
    for k in rc.state:
        assert np.max(np.abs(rc.state[k] - rp.state[k])) <= 1e-9, k


def _step_fn(lib, name):
    f = getattr(lib, name)
    f.restype = ctypes.c_int
    return f


def _ctrl_step(gm, lib, work_fill=0.0):
    """paper_arm_ram_step_flat with a work struct of the manifest's size bound (its contents on
    entry do not matter: filled with work_fill)."""
    f = _step_fn(lib, "paper_arm_ram_step_flat")
    work = np.full(gm.manifest["c_controllers"]["ram_default"]["work_size"], work_fill)
    return lambda *a: f(*a, ptr(work))


def _random_inputs(gm, rng, k):
    IL = input_layout(gm)
    q = rng.uniform(-np.pi, np.pi, gm.n)
    x = gm.eval("x", q, gm.theta_kb)
    return IL.pack({"t": 0.001 * k, "q": q, "qd": rng.uniform(-2, 2, gm.n),
                    "x": x + rng.normal(0, 0.01, gm.m), "xd": x + rng.normal(0, 0.02, gm.m),
                    "xd_dot": rng.normal(0, 0.3, gm.m), "xd_ddot": rng.normal(0, 1.0, gm.m)})


def test_step_flat_leaves_the_state_on_a_nonfinite_result(gm, lib, sc, rng):
    """A finite state whose step overflows (P_d ~ 1e300: the BGF products are Inf): status
    NONFINITE_RESULT, the caller's state exactly as it was (the kernel writes it in place; the
    entry state copied aside restores it), tau and the diagnostics zero."""
    opts = LawOptions("ram", "default")
    SL, DL = state_layout(gm, opts), diag_layout(gm)
    step = _ctrl_step(gm, lib)
    st = initial_state(sc)
    o = SL.offsets["P_d"]
    st[o:o + len(gm.theta_d) ** 2] = 1e300
    assert np.isfinite(st).all()
    ref = controller_function(gm, opts)(st, u := _random_inputs(gm, rng, 1), g := gains_vector(sc))
    assert not np.isfinite(np.asarray(ref[0])).all()
    s_c, tau, dg = st.copy(), np.ones(gm.n), np.ones(DL.size)
    assert step(ptr(s_c), ptr(u), ptr(g), ptr(tau), ptr(dg)) == 3
    assert np.array_equal(s_c.view(np.uint64), st.view(np.uint64)) and not tau.any() and not dg.any()


def test_step_flat_matches_casadi_on_random_states(gm, lib, sc, rng):
    """300 periods against the CasADi step, the work memory handed in full of NaN (what it
    holds on entry never reaches the result)."""
    opts = LawOptions("ram", "default")
    f = controller_function(gm, opts)
    step = _ctrl_step(gm, lib, work_fill=np.nan)
    g = gains_vector(sc)
    st = initial_state(sc)
    DL = diag_layout(gm)
    for k in range(300):
        u = _random_inputs(gm, rng, k)
        s_ref, tau_ref, dg_ref = (np.asarray(v).ravel() for v in f(st, u, g))
        s_c = st.copy()
        tau, dg = np.zeros(gm.n), np.zeros(DL.size)
        status = step(ptr(s_c), ptr(u), ptr(g), ptr(tau), ptr(dg))
        if not np.isfinite(s_ref).all():
            assert status == 3
            assert np.array_equal(s_c, st) and not tau.any()
            continue
        assert status == 0
        assert np.max(np.abs(tau - tau_ref)) <= 1e-12 * max(1.0, np.abs(tau_ref).max())
        assert np.max(np.abs(s_c - s_ref)) <= 1e-12 * max(1.0, np.abs(s_ref).max())
        assert np.max(np.abs(dg - dg_ref)) <= 1e-12 * max(1.0, np.abs(dg_ref).max())
        st = s_c


def test_plant_step_matches_casadi(gm, lib, sc, rng):
    f = build_plant_step(gm, sc.substeps)
    step = _step_fn(lib, "paper_arm_plant_step_flat")
    pp = plant_params(gm, sc.disturbance, sc.h)
    for _ in range(100):
        q, qd, tau = rng.uniform(-np.pi, np.pi, 3), rng.uniform(-2, 2, 3), rng.uniform(-20, 20, 3)
        t = float(rng.uniform(0, 10))
        qr, vr = (np.asarray(v).ravel() for v in f(q, qd, tau, t, pp))
        qc, vc = q.copy(), qd.copy()
        assert step(ptr(pp), ctypes.c_int(sc.substeps), ctypes.c_double(t), ptr(tau), ptr(qc), ptr(vc)) == 0
        assert np.max(np.abs(qc - qr)) <= 1e-12 and np.max(np.abs(vc - vr)) <= 1e-12


def test_two_instances_do_not_interfere(gm, lib, sc, rng):
    """Reentrancy: interleaving two controllers gives each the result it gets alone."""
    step = _ctrl_step(gm, lib)
    g = gains_vector(sc)
    DL = diag_layout(gm)
    inputs_a = [_random_inputs(gm, rng, k) for k in range(50)]
    inputs_b = [_random_inputs(gm, rng, k) for k in range(50)]

    def run(st, seq):
        out = []
        for u in seq:
            tau, dg = np.zeros(3), np.zeros(DL.size)
            step(ptr(st), ptr(u), ptr(g), ptr(tau), ptr(dg))
            out.append(tau.copy())
        return np.array(out), st

    alone_a, sa = run(initial_state(sc), inputs_a)
    alone_b, sb = run(initial_state(sc) * 1.01, inputs_b)
    st_a, st_b = initial_state(sc), initial_state(sc) * 1.01
    mix_a, mix_b = [], []
    for ua, ub in zip(inputs_a, inputs_b):
        for st, u, acc in ((st_a, ua, mix_a), (st_b, ub, mix_b)):
            tau, dg = np.zeros(3), np.zeros(DL.size)
            step(ptr(st), ptr(u), ptr(g), ptr(tau), ptr(dg))
            acc.append(tau.copy())
    assert np.array_equal(np.array(mix_a), alone_a) and np.array_equal(np.array(mix_b), alone_b)
    assert np.array_equal(st_a, sa) and np.array_equal(st_b, sb)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_input_leaves_state_untouched(gm, lib, sc, rng, bad):
    step = _ctrl_step(gm, lib)
    g = gains_vector(sc)
    IL, DL = input_layout(gm), diag_layout(gm)
    st0 = initial_state(sc)
    for i in range(IL.size):
        u = _random_inputs(gm, rng, 1)
        u[i] = bad
        st = st0.copy()
        tau, dg = np.full(3, 7.0), np.full(DL.size, 7.0)
        assert step(ptr(st), ptr(u), ptr(g), ptr(tau), ptr(dg)) == 1
        assert st.tobytes() == st0.tobytes()
        assert not tau.any() and not dg.any()
    gb = g.copy()
    gb[3] = bad
    st = st0.copy()
    tau, dg = np.zeros(3), np.zeros(DL.size)
    assert step(ptr(st), ptr(_random_inputs(gm, rng, 1)), ptr(gb), ptr(tau), ptr(dg)) == 1
    assert st.tobytes() == st0.tobytes()


def test_bad_arguments(gm, lib, sc, rng):
    step = _ctrl_step(gm, lib)
    g = gains_vector(sc)
    GL, DL = gains_layout(gm, LawOptions("ram", "default")), diag_layout(gm)
    st, u = initial_state(sc), _random_inputs(gm, rng, 1)
    tau, dg = np.zeros(3), np.zeros(DL.size)
    assert step(None, ptr(u), ptr(g), ptr(tau), ptr(dg)) == 4
    raw = _step_fn(lib, "paper_arm_ram_step_flat")
    assert raw(ptr(st.copy()), ptr(u), ptr(g), ptr(tau), ptr(dg), None) == 4     # no work memory
    for name, value in (("h", 0.0), ("zeta", 0.0), ("eps", -1.0), ("T_shape", 0.0), ("lambda_d", 2000.0)):
        g0 = g.copy()
        g0[GL.offsets[name]] = value      # lambda_d h = 2 >= 1 breaks the BGF bound
        s0 = st.copy()
        assert step(ptr(s0), ptr(u), ptr(g0), ptr(tau), ptr(dg)) == 4, name
        assert np.array_equal(s0, st)
    g0 = g.copy()
    g0[GL.offsets["nu"]] = 0.0            # nu = 0 is allowed (the unnormalized coupling law)
    assert step(ptr(st.copy()), ptr(u), ptr(g0), ptr(tau), ptr(dg)) == 0
    plant = _step_fn(lib, "paper_arm_plant_step_flat")
    pp = plant_params(gm, sc.disturbance, sc.h)
    q, qd = np.zeros(3), np.zeros(3)
    assert plant(ptr(pp), ctypes.c_int(0), ctypes.c_double(0), ptr(tau), ptr(q), ptr(qd)) == 4
    tau_nan = np.array([np.nan, 0.0, 0.0])
    assert plant(ptr(pp), ctypes.c_int(10), ctypes.c_double(0), ptr(tau_nan), ptr(q), ptr(qd)) == 1
    assert not q.any() and not qd.any()


def test_struct_api_init_and_step(gm, lib, sc):
    """paper_arm_ram_init fills the same state as the runtime's initial_state."""
    SL = state_layout(gm, LawOptions("ram", "default"))
    init = _step_fn(lib, "paper_arm_ram_init")
    e = sc.estimates
    st = np.full(SL.size, 9.0)
    args = [np.ascontiguousarray(e[k], dtype=float).reshape(-1, order="F") for k in
            ("theta_d", "theta_k", "D", "P_d", "P_k")]
    assert init(ptr(st), ptr(args[0]), ptr(args[1]), None, ptr(args[2]), ptr(args[3]), ptr(args[4])) == 0
    assert np.array_equal(st, initial_state(sc))


# ---------------------------------------------------------------- sanitizers

DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "paper_arm_ram.h"
#include "paper_arm_model.h"
static unsigned long long rs = 88172645463325252ULL;
static double urand(void) { rs ^= rs << 13; rs ^= rs >> 7; rs ^= rs << 17; return (double)(rs >> 11) / 9007199254740992.0; }
static double u(double a, double b) { return a + (b - a) * urand(); }
int main(void) {
  paper_arm_ram_state s; paper_arm_ram_gains g; paper_arm_ram_inputs in; paper_arm_ram_outputs out;
  static paper_arm_ram_work work;
  double Pd[49] = {0}, Pk[36] = {0}, D0[3] = {0}, td[7], tk[6] = {0.6, 0.5, 0.2, 0.05, 0.2, 0.1};
  int i, k, st, counts[5] = {0};
  for (i = 0; i < 7; ++i) { Pd[i * 8] = 2.5; td[i] = 0.5 * paper_arm_theta_d_true[i]; }
  for (i = 0; i < 6; ++i) Pk[i * 7] = 1.5;
  {
    const double *gv = GAINS_VALUES;
    double *gp = (double *)&g;
    for (i = 0; i < PAPER_ARM_RAM_GAINS_SIZE; ++i) gp[i] = gv[i];
  }
  if (paper_arm_ram_init(&s, td, tk, 0, D0, Pd, Pk) != 0) return 10;
  for (k = 0; k < 10000; ++k) {
    in.t = 1e-3 * k;
    for (i = 0; i < 3; ++i) { in.q[i] = u(-3.2, 3.2); in.qd[i] = u(-3, 3); }
    if (k % 7 == 0) { in.q[2] = 0.0; in.q[1] = 1e-9 * u(-1, 1); }  /* near-singular states */
    if (k % 11 == 0) { in.q[1] = 0.0; }
    if (k % 13 == 0) {  /* inside the algorithmic singularity of the paper's run */
      for (i = 0; i < 3; ++i) { in.q[i] = QSING[(k / 13) % NSING][i] + u(-1e-3, 1e-3); in.qd[i] *= 0.1; }
    }
    paper_arm_x(in.q, paper_arm_theta_kb_true, in.x);
    for (i = 0; i < 3; ++i) { in.xd[i] = in.x[i] + u(-0.05, 0.05); in.xd_dot[i] = u(-1, 1); in.xd_ddot[i] = u(-3, 3); }
    if (k % 97 == 0) in.qd[1] = NAN;
    st = paper_arm_ram_step(&s, &g, &in, &out, &work);
    if (st < 0 || st > 4) return 11;
    counts[st]++;
    if (k % 500 == 0 && paper_arm_ram_init(&s, td, tk, 0, D0, Pd, Pk) != 0) return 12;
  }
  printf("%d %d %d\n", counts[0], counts[1], counts[3]);
  return 0;
}
"""


def test_sanitizers_on_random_steps(tmp_path, sc):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc not found")
    g = gains_vector(sc)
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    if subprocess.run([gcc, "-fsanitize=address,undefined", str(probe), "-o", str(tmp_path / "probe")],
                      capture_output=True).returncode != 0:
        pytest.skip("gcc cannot link -fsanitize=address,undefined here")
    # configurations where sigma of J2 N1 is smallest along the paper's run (t in the window)
    r = simulate(sc.with_overrides(duration=6.0), progress=False)
    ks = np.argsort(r.diag["sigma"][:, 0])[:8]
    qs = ",\n".join("{" + ", ".join(repr(float(v)) for v in r.q[k]) + "}" for k in ks)
    assert r.diag["sigma"][ks, 0].max() < 0.01
    src = DRIVER.replace("int main(void) {", "static const double GAINS_VALUES[] = {"
                         + ", ".join(repr(float(v)) for v in g) + "};\n"
                         + f"#define NSING {len(ks)}\nstatic const double QSING[NSING][3] = {{{qs}}};\n"
                         + "int main(void) {")
    (tmp_path / "drv.c").write_text(src)
    exe = tmp_path / "drv"
    cmd = [gcc, "-std=c99", "-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
           "-I", str(GEN), str(tmp_path / "drv.c"), str(GEN / "paper_arm_ram.c"),
           str(GEN / "paper_arm_model.c"), "-lm", "-o", str(exe)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert "runtime error" not in r.stderr and "ERROR: AddressSanitizer" not in r.stderr
    ok, nonfinite, result = map(int, r.stdout.split())
    assert ok + nonfinite + result == 10000 and ok > 5000 and nonfinite > 50


def test_cli_backend_c(tmp_path):
    out = tmp_path / "r"
    p = subprocess.run([sys.executable, "-m", "ramgen", "simulate", "--backend", "c", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (out / "metrics.json").exists()
    ind = subprocess.run([sys.executable, "-m", "ramgen", "simulate", "--backend", "c", "--scenario",
                          str(ROOT / "scenarios/independent.toml"), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert ind.returncode == 2 and "--backend" in ind.stderr and "Traceback" not in ind.stderr
    assert len(ind.stderr.strip().splitlines()) == 1

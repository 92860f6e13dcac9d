"""The structured controller step (an MX graph of model-Function calls and matrix
operations, emitted as loops) against the unrolled one (a single inlined SX graph), and its
generated C against CasADi, on a 5-link chain that is structured by default."""
from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.derive.emit import op_counts
from ramgen.laws import (LawOptions, build_step, diag_layout, input_layout, state_layout,
                         structured_code)
from ramgen.model import load_model
from ramgen.chains import chain_scenario, chain_toml
from ramgen.scenario import load_scenario, scenario_from_dict
from ramgen.simulate import gains_vector, initial_state

from test_cbackend import _random_inputs as _inputs
from test_other_robots import scenario as other_arm_scenario

ROOT = Path(__file__).resolve().parent.parent
VARIANTS = [LawOptions("ram", "default"), LawOptions("ram", "paper"), LawOptions("ram", "default", "gaussian"),
            LawOptions("ram", "default", "exact"), LawOptions("ram", "default", "alternative"), LawOptions("ch")]


def _close(a, b, tol):
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    return np.max(np.abs(a - b)) <= tol * max(1.0, np.abs(b).max())


def _scenario(robot):
    if robot == "paper_arm":
        return load_scenario(ROOT / "scenarios/paper.toml")
    return other_arm_scenario("planar4", [0.3, 0.6, 0.5, 0.4])


@pytest.mark.parametrize("robot", ["paper_arm", "planar4"])
@pytest.mark.parametrize("opts", VARIANTS, ids=lambda o: o.tag)
def test_structured_step_equals_unrolled(robot, opts, rng):
    """Same step, two graphs: state, torque and diagnostics agree to round-off over 150
    consecutive periods of random inputs (the structured step's state fed back)."""
    sc = _scenario(robot).with_overrides(scheme=opts.scheme, law=opts.law, resolution=opts.resolution)
    gm = sc.model
    assert not structured_code(gm)             # both small arms are unrolled by default
    fu, fs = build_step(gm, opts, structured=False), build_step(gm, opts, structured=True)
    assert fu.is_a("SXFunction") and fs.is_a("MXFunction")
    g, st = gains_vector(sc), initial_state(sc)
    for k in range(150):
        u = _inputs(gm, rng, k)
        ref, out = fu(st, u, g), fs(st, u, g)
        if not np.isfinite(np.asarray(ref[0])).all():
            continue
        # 1e-10: the two graphs order sums differently; relative to the largest entry
        for a, b in zip(out, ref):
            assert _close(a, b, 1e-10)
        st = np.asarray(out[0]).ravel()


def test_structured_op_count_is_of_the_same_order():
    gm = load_model("paper_arm")
    ou = op_counts(build_step(gm, LawOptions(), structured=False))["total"]
    os_ = op_counts(build_step(gm, LawOptions(), structured=True))["total"]
    # matrix products count every multiply-add (no sparsity, no CSE across calls)
    assert ou < os_ < 2 * ou


CC = shutil.which("gcc")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


@pytest.fixture(scope="module")
def chain5(tmp_path_factory):
    """A 5-link chain (planar4's pattern: tool, gravity, tip + squared distance), generated
    into a temporary folder; the generator builds its controllers structured."""
    tmp = tmp_path_factory.mktemp("chain5")
    (tmp / "chain5.toml").write_text(chain_toml(5))
    r = subprocess.run([sys.executable, "-m", "ramgen.derive", "--out", str(tmp / "gen"), str(tmp / "chain5.toml")],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONHASHSEED="0"))
    assert r.returncode == 0, r.stderr
    return load_model("chain5", tmp / "gen")


def test_chain5_is_structured(chain5):
    assert structured_code(chain5)
    for tag, rec in chain5.manifest["controllers"].items():
        assert rec["code"] == "structured", tag


@pytest.mark.skipif(CC is None, reason="gcc not installed")
@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_structured_c_compiles_strict(chain5, compiler, tmp_path):
    cc = shutil.which(compiler)
    if cc is None:
        pytest.skip(f"{compiler} not installed")
    for rec in chain5.manifest["c_controllers"].values():
        r = subprocess.run([cc, *STRICT, "-O1", "-c", "-o", str(tmp_path / "o.o"), str(chain5.folder / rec["source"])],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.skipif(CC is None, reason="gcc not installed")
@pytest.mark.parametrize("tag", ["ram_default", "ram_paper", "ch"])
def test_structured_c_equals_casadi(chain5, tag, tmp_path, rng):
    """The structured C step against the serialized CasADi step: 300 periods of random
    inputs, 1e-12 relative (same operations in the same order, up to the C compiler)."""
    rec = chain5.manifest["c_controllers"][tag]
    lib_path = tmp_path / "lib.so"
    r = subprocess.run([CC, "-std=c99", "-O2", "-fPIC", "-shared", "-o", str(lib_path),
                        str(chain5.folder / rec["source"]), str(chain5.folder / "chain5_model.c"), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    lib = ctypes.CDLL(str(lib_path))
    step = getattr(lib, f"{rec['c_name']}_step_flat")
    step.restype = ctypes.c_int
    opts = {"ram_default": LawOptions("ram", "default"), "ram_paper": LawOptions("ram", "paper"),
            "ch": LawOptions("ch")}[tag]
    f = chain5.f(f"{opts.tag}_step")
    assert f.is_a("MXFunction")
    # the chain's figure-eight scenario (gains derived from its inertia), this variant
    sc = scenario_from_dict(chain_scenario(chain5, duration=1.0), "<chain5>", chain5).with_overrides(
        scheme=opts.scheme, law=opts.law)
    SL, DL = state_layout(chain5, opts), diag_layout(chain5)
    g = gains_vector(sc)
    D = ctypes.POINTER(ctypes.c_double)
    ptr = lambda a: a.ctypes.data_as(D)  # noqa: E731
    checked = 0
    for k in range(300):
        if k % 20 == 0:   # random inputs drive the paper's Euler laws away within tens of periods
            st = initial_state(sc)
        u = _inputs(chain5, rng, k)
        s_ref, tau_ref, dg_ref = (np.asarray(v).ravel() for v in f(st, u, g))
        s_c, tau, dg = st.copy(), np.zeros(chain5.n), np.zeros(DL.size)
        status = step(ptr(s_c), ptr(u), ptr(g), ptr(tau), ptr(dg))
        if not np.isfinite(s_ref).all():
            assert status == 3
            continue
        assert status == 0
        assert _close(tau, tau_ref, 1e-12) and _close(s_c, s_ref, 1e-12) and _close(dg, dg_ref, 1e-12)
        st, checked = s_c, checked + 1
    assert checked >= 100   # measured: 167 (paper law) to 300 of 300 periods finite
    assert SL.size == st.size



# ------------------------------------------------------------------ the structured pieces

def test_grid_coupling_terms_equal_the_regressor(rng):
    """The Panda's coupling on the slice grid (Ybar never formed) against Ybar_dr itself:
    Ybar theta_dk, Ybar^T s_q and |Ybar|_F^2 at random states, G and theta_dk."""
    import casadi as ca
    from ramgen.laws import coupling_grid, coupling_terms
    gm = load_model("panda")
    assert coupling_grid(gm) is not None
    n, m, pdk = gm.n, gm.m, len(gm.manifest["coupling"])
    q, qd, G, th, s = (ca.MX.sym(k, r, c) for k, r, c in (("q", n, 1), ("qd", n, 1), ("G", n, m),
                                                          ("th", pdk, 1), ("s", n, 1)))
    Yk = gm.f("Yk")(q, qd)
    grid = ca.Function("grid", [q, qd, G, th, s], list(coupling_terms(gm, q, qd, Yk, G, th, s, True)))
    full = ca.Function("full", [q, qd, G, th, s], list(coupling_terms(gm, q, qd, Yk, G, th, s, False)))
    for _ in range(10):
        a = [rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.normal(size=(n, m)), rng.normal(size=pdk),
             rng.normal(size=n)]
        for x, y in zip(grid(*a), full(*a)):
            assert _close(x, y, 1e-12)        # measured 3e-15


@pytest.mark.parametrize("p, r", [(43, 7), (20, 6), (5, 2)])
def test_structured_bgf_period_equals_the_information_form(p, r, rng):
    """P/c - B B^T (Cholesky factor) against the symmetrized information form, and exactly
    symmetric for a symmetric P, so that no pass has to symmetrize it."""
    import casadi as ca
    from ramgen.laws import _bgf
    P, W, R = ca.MX.sym("P", p, p), ca.MX.sym("W", r, p), ca.MX.sym("R", r, r)
    lam, k0, h = ca.MX.sym("lam"), ca.MX.sym("k0"), ca.MX.sym("h")
    fs = ca.Function("s", [P, W, R, lam, k0, h], [_bgf(P, W, R, lam, k0, h, "default", True)])
    fu = ca.Function("u", [P, W, R, lam, k0, h], [_bgf(P, W, R, lam, k0, h, "default", False)])
    for _ in range(5):
        A, B = rng.normal(size=(p, p)), rng.normal(size=(r, r))
        args = [A @ A.T / p + np.eye(p), rng.normal(size=(r, p)), B @ B.T + np.eye(r), 0.5, 100.0, 1e-3]
        a, b = fs(*args).full(), fu(*args).full()
        assert _close(a, b, 1e-12) and np.array_equal(a, a.T)


@pytest.mark.skipif(CC is None, reason="gcc not installed")
def test_specialized_c_kernels_are_casadi_bit_for_bit(tmp_path, rng):
    """The emitted C's literal-size kernels (dense products of every row/term remainder,
    long copies, elementwise loops in place and out of place) against CasADi's own
    evaluation of the same Function: equal bit for bit, strict flags clean."""
    import casadi as ca
    from ramgen.derive import emit
    shapes = [(1, 3, 1), (2, 1, 2), (7, 20, 41), (20, 6, 6), (43, 7, 1), (43, 43, 7), (43, 7, 43), (5, 5, 3)]
    ins, outs = [], []
    for r, k, c in shapes:
        X, Y = ca.MX.sym(f"X{r}_{k}_{c}", r, k), ca.MX.sym(f"Y{r}_{k}_{c}", k, c)
        ins += [X, Y]
        outs.append(ca.mtimes(X, Y))
    v, u, a = ca.MX.sym("v", 301), ca.MX.sym("u", 301), ca.MX.sym("a")
    ins += [v, u, a]
    w = a * v + u
    outs += [w, (w - v) * u, ca.sin(v) * a, -w, w / a]
    f = ca.Function("kern", ins, outs)
    code = emit.casadi_c("kt", [f])
    assert "casadi_mtimes_dense_43x43x7(" in code and "casadi_copy_301(" in code and "RAMGEN_RESTRICT p0" in code
    src = tmp_path / "kt.c"
    src.write_text("#include <math.h>\n#include <string.h>\n" + code)
    lib = tmp_path / "kt.so"
    for flags in (["-O1", "-c", "-o", str(tmp_path / "kt.o")], ["-O2", "-fPIC", "-shared", "-o", str(lib)]):
        p = subprocess.run([CC, *STRICT, *flags, str(src), "-lm"], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-2000:]
    L = ctypes.CDLL(str(lib))
    vals = [rng.normal(size=(x.size1(), x.size2())) for x in ins]
    ref = [np.asarray(o) for o in f(*vals)]
    D = ctypes.POINTER(ctypes.c_double)
    arg_bufs = [np.asfortranarray(x, dtype=float).ravel(order="F") for x in vals]
    res_bufs = [np.zeros(o.size) for o in ref]
    argv = (D * max(1, f.sz_arg()))(*[b.ctypes.data_as(D) for b in arg_bufs])
    resv = (D * max(1, f.sz_res()))(*[b.ctypes.data_as(D) for b in res_bufs])
    work = np.zeros(max(1, f.sz_w()))
    iw = (ctypes.c_longlong * max(1, f.sz_iw()))()
    L.kern.restype = ctypes.c_int
    assert L.kern(argv, resv, iw, work.ctypes.data_as(D), 0) == 0
    for got, want in zip(res_bufs, ref):
        assert np.array_equal(got, want.ravel(order="F"))

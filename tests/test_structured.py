"""The structured controller step (an MX graph of model-Function calls and matrix
operations, emitted as loops) against the unrolled one (a single inlined SX graph), and its
generated C against CasADi, on a 5-link chain that is structured by default."""
from __future__ import annotations

import ctypes
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.derive.emit import op_counts
from ramgen.control.code import structured_code
from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, input_layout, state_layout
from ramgen.control.step import build_step
from ramgen.model.loader import load_model
from ramgen.scenario.chains import chain_scenario, chain_toml
from ramgen.scenario.parse import load_scenario, scenario_from_dict
from ramgen.sim.simulate import gains_vector, initial_state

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


@pytest.mark.parametrize("robot", ["planar2", "paper_arm", "planar4", "planar5", "panda"])
def test_steps_serialize_as_generated(robot):
    """Every serialized controller step of a robot, built again from its loaded model, is the
    file generated/ holds byte for byte (the unrolled and the structured code alike: the step
    is composed in one order of operations, whatever module supplies each piece)."""
    import json
    manifest = json.loads((ROOT / "generated" / robot / "manifest.json").read_text())
    gm = load_model(robot)
    assert manifest["controllers"]
    for rec in manifest["controllers"].values():
        f = build_step(gm, LawOptions(rec["scheme"], rec["law"], rec["resolution"]))
        assert f.name() == rec["function"] and ("structured" if f.is_a("MXFunction") else "unrolled") == rec["code"]
        assert f.serialize() + "\n" == (ROOT / "generated" / robot / rec["file"]).read_text(), rec["file"]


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


@pytest.fixture(scope="module")
def chain5_lib(chain5, tmp_path_factory):
    """The three controllers and the model of chain5 in one library, built once for the three
    variants below (each translation unit compiled alone, as when linked one by one)."""
    srcs = [chain5.folder / rec["source"] for _, rec in sorted(chain5.manifest["c_controllers"].items())]
    lib_path = tmp_path_factory.mktemp("chain5_lib") / "lib.so"
    r = subprocess.run([CC, "-std=c99", "-O2", "-fPIC", "-shared", "-o", str(lib_path), *map(str, srcs),
                        str(chain5.folder / "chain5_model.c"), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return ctypes.CDLL(str(lib_path))


@pytest.mark.skipif(CC is None, reason="gcc not installed")
@pytest.mark.parametrize("tag", ["ram_default", "ram_paper", "ch"])
def test_structured_c_equals_casadi(chain5, tag, chain5_lib, rng):
    """The structured C step against the serialized CasADi step: 300 periods of random
    inputs, 1e-12 relative (same operations in the same order, up to the C compiler)."""
    rec = chain5.manifest["c_controllers"][tag]
    lib = chain5_lib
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
    work = np.full(rec["work_size"], np.nan)   # the step's work memory: its contents on entry do not matter
    checked = 0
    for k in range(300):
        if k % 20 == 0:   # random inputs drive the paper's Euler laws away within tens of periods
            st = initial_state(sc)
        u = _inputs(chain5, rng, k)
        s_ref, tau_ref, dg_ref = (np.asarray(v).ravel() for v in f(st, u, g))
        s_c, tau, dg = st.copy(), np.zeros(chain5.n), np.zeros(DL.size)
        status = step(ptr(s_c), ptr(u), ptr(g), ptr(tau), ptr(dg), ptr(work))
        if not np.isfinite(s_ref).all():
            assert status == 3
            continue
        assert status == 0
        assert _close(tau, tau_ref, 1e-12) and _close(s_c, s_ref, 1e-12) and _close(dg, dg_ref, 1e-12)
        st, checked = s_c, checked + 1
    assert checked >= 100   # measured: 167 (paper law) to 300 of 300 periods finite
    assert SL.size == st.size



# ------------------------------------------------------------------ the structured pieces

@pytest.mark.parametrize("used", [None, 3])
def test_grid_coupling_terms_equal_the_regressor(used, rng):
    """The Panda's coupling on the slice grid (Ybar never formed) against Ybar_dr itself:
    Ybar theta_dk, Ybar^T s_q, |Ybar|_F^2 and theta_dk's step base + c Ybar^T s_q at random
    states, G and theta_dk; G dense, and G with structurally zero columns (the bounded
    resolution's: only the primary task's 3 used, so W = G Y_k goes through a 3-row factor)."""
    import casadi as ca
    from ramgen.control.code import Structured, Unrolled
    from ramgen.control.structured import coupling_grid
    gm = load_model("panda")
    assert coupling_grid(gm) is not None
    n, m, pdk = gm.n, gm.m, len(gm.manifest["coupling"])
    q, qd, Gs, th, s, b, c = (ca.MX.sym(k, r, cc) for k, r, cc in (
        ("q", n, 1), ("qd", n, 1), ("G", n, used or m), ("th", pdk, 1), ("s", n, 1), ("b", pdk, 1), ("c", 1, 1)))
    G = Gs if used is None else ca.horzcat(Gs, ca.MX(n, m - used))
    Yk = gm.f("Yk")(q, qd)

    def terms(code):
        cpl = code.coupling(q, qd, Yk, G, th, s)
        return ca.Function("f", [q, qd, Gs, th, s, b, c], [cpl.torque, cpl.grad, cpl.step(1, 0 * b), cpl.nrm2,
                                                           cpl.step(c, b)])
    grid, full = terms(Structured(gm)), terms(Unrolled(gm))
    for _ in range(10):
        a = [rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.normal(size=(n, used or m)), rng.normal(size=pdk),
             rng.normal(size=n), rng.normal(size=pdk), rng.normal()]
        for x, y in zip(grid(*a), full(*a)):
            assert _close(x, y, 1e-12)        # measured 3e-15


def _trig_of_inputs(f, qi=0) -> int:
    """How many cos or sin instructions of f act on an entry of its input qi as read."""
    import casadi as ca
    held, hits = {}, 0
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            continue
        hits += op in (ca.OP_SIN, ca.OP_COS) and held.get(i[0], False)
        held[o[0]] = op == ca.OP_INPUT and i[0] == qi
    return hits


@pytest.mark.parametrize("name", ["J", "Ya", "Yb", "Yk", "Ydr", "dM", "dJ"])
def test_trig_inputs_replays_the_function(name, rng):
    """A model Function with cos q and sin q as inputs (``trig_inputs``, the structured step's
    form) against the Function itself at random arguments (the Panda's, and a directional
    derivative, whose derivative nodes are cos and sin of q too), with no cos or sin of an
    entry of q left in it."""
    import casadi as ca
    from ramgen.control.structured import trig_inputs
    gm = load_model("panda")
    if name == "dJ":
        q, th, dq = ca.SX.sym("q", gm.n), ca.SX.sym("th", len(gm.theta_k)), ca.SX.sym("dq", gm.n)
        orig = ca.Function("dJ", [q, th, dq], [ca.jtimes(gm.f("J")(q, th), q, dq)])
    else:
        orig = gm.f(name)
    f = trig_inputs(orig)
    assert _trig_of_inputs(orig) >= gm.n and _trig_of_inputs(f) == 0
    for _ in range(5):
        args = [rng.uniform(-2, 2, orig.sparsity_in(i).shape) for i in range(orig.n_in())]
        want = orig.call(args)
        got = f.call(args + [np.cos(args[0]), np.sin(args[0])])
        for x, y in zip(got, want):
            assert _close(x, y, 1e-15)     # the same operations; numpy's cos and sin against libm's


def test_grid_projection_equals_the_product_form(rng):
    """The default law's theta_dk projection on the Panda's grid (P = theta_k theta_d,I^T never
    formed, |P| = |theta_k| |theta_d,I|) against the product-function form, inside and outside
    the ball."""
    import casadi as ca
    from ramgen.control.adaptation import consistent_coupling
    from ramgen.control.code import Structured, Unrolled
    gm = load_model("panda")
    p, pd, pk = len(gm.manifest["coupling"]), len(gm.theta_d), len(gm.theta_k)
    assert Structured(gm).coupling_grid() is not None and Unrolled(gm).coupling_grid() is None
    f = {}
    for code in (Structured(gm), Unrolled(gm)):
        X = code.X
        a, b, c, rho = X.sym("a", p), X.sym("b", pd), X.sym("c", pk), X.sym("rho")
        f[X] = ca.Function("proj", [a, b, c, rho], [consistent_coupling(code, gm, a, b, c, rho)])
    outside = 0
    for _ in range(40):
        td, tk = gm.theta_d * rng.uniform(0.2, 2, pd), gm.theta_k * rng.uniform(0.5, 1.5, pk)
        P = np.asarray(gm.f("theta_dk")(td, tk)).ravel()
        x = P * (1 + rng.normal(0, 10 ** rng.uniform(-2, 0), p))
        r = rng.uniform(0.05, 1.0)
        outside += np.linalg.norm(x - P) > r * np.linalg.norm(P)
        assert _close(f[ca.MX](x, td, tk, r), f[ca.SX](x, td, tk, r), 1e-13)
    assert 5 <= outside <= 35


@pytest.mark.parametrize("p, r", [(43, 7), (20, 6), (5, 2)])
def test_structured_bgf_period_equals_the_information_form(p, r, rng):
    """P/c - B B^T (Cholesky factor) against the symmetrized information form, and exactly
    symmetric for a symmetric P, so that no pass has to symmetrize it."""
    import casadi as ca
    from ramgen.control.adaptation import Default
    from ramgen.control.code import Structured, Unrolled
    P, W, R = ca.MX.sym("P", p, p), ca.MX.sym("W", r, p), ca.MX.sym("R", r, r)
    lam, k0, h = ca.MX.sym("lam"), ca.MX.sym("k0"), ca.MX.sym("h")
    gm = load_model("panda")
    fs = ca.Function("s", [P, W, R, lam, k0, h], [Default(Structured(gm), h).bgf(P, W, R, lam, k0)])
    fu = ca.Function("u", [P, W, R, lam, k0, h], [Default(Unrolled(gm), h).bgf(P, W, R, lam, k0)])
    for _ in range(5):
        A, B = rng.normal(size=(p, p)), rng.normal(size=(r, r))
        args = [A @ A.T / p + np.eye(p), rng.normal(size=(r, p)), B @ B.T + np.eye(r), 0.5, 100.0, 1e-3]
        a, b = fs(*args).full(), fu(*args).full()
        assert _close(a, b, 1e-12) and np.array_equal(a, a.T)


@pytest.mark.skipif(CC is None, reason="gcc not installed")
def test_emitted_function_of_elementwise_loops_only_compiles_strict(tmp_path):
    """A Function whose every loop becomes an elementwise function call (its loop counter used
    nowhere else) compiles under the strict flags."""
    import casadi as ca
    from ramgen.derive import emit
    x, y = ca.MX.sym("x", 20), ca.MX.sym("y", 20)
    src = tmp_path / "g.c"
    src.write_text(emit.casadi_c("g", [ca.Function("g", [x, y], [ca.sin(x * y)])]))
    p = subprocess.run([CC, *STRICT, "-O1", "-c", "-o", str(tmp_path / "g.o"), str(src)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]


def test_regressor_staircase_and_its_product(rng):
    """The Panda's filtered regressors Y_a, Y_b vanish before each row's first column
    (``regressor_staircase``; a serial chain: joint j's torque does not depend on the links
    before j) at random states, and P W^T through the staircase equals the full product bit
    for bit for such a W (the skipped terms add exact zeros); a W whose staircase saves less
    than a quarter goes through the full product."""
    import casadi as ca
    from ramgen.control.structured import regressor_staircase, staircase_product
    gm = load_model("panda")
    first = regressor_staircase(gm)
    n, p = gm.n, len(gm.theta_d)
    assert first[0] == 0 and all(a < b for a, b in zip(first, first[1:])) and first[-1] < p
    assert sum(p - f for f in first) <= 0.75 * n * p     # the staircase is taken (190 of 301)
    seen = np.zeros((n, p), bool)
    for _ in range(5):
        q, qd = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
        for nm in ("Ya", "Yb"):
            Y = np.asarray(gm.f(nm)(q, qd))
            seen |= Y != 0
            for j, f in enumerate(first):
                assert not Y[j, :f].any()
    assert all(seen[j, f] or seen[j, f + 1] for j, f in enumerate(first))   # the first columns live
    P, W = ca.MX.sym("P", p, p), ca.MX.sym("W", n, p)
    f = ca.Function("f", [P, W], [staircase_product(P, W, first), ca.mtimes(P, W.T)])
    for _ in range(5):
        Wv = rng.normal(size=(n, p))
        for j, c in enumerate(first):
            Wv[j, :c] = 0.0
        a, b = (np.asarray(v) for v in f(rng.normal(size=(p, p)), Wv))
        assert np.array_equal(a, b)
    assert staircase_product(P, W, [0, 1, 2, 3, 4, 5, 6]).is_op(ca.OP_MTIMES)


@pytest.mark.skipif(CC is None, reason="gcc not installed")
def test_specialized_c_kernels_are_casadi_bit_for_bit(tmp_path, rng):
    """The emitted C's literal-size kernels (dense products of every row/term remainder, into
    a new z, accumulated onto a given one, onto a copy and onto one a scaling pass set, out of
    place and in place, the copy or pass folded into the kernel; sums of squares and products with a transposed y,
    the squaring, transposing or filling with ones folded into the kernel where the product is its one consumer,
    and a product written into its output directly (also one that scaled its z in place);
    adjacent elementwise passes fused into one, with the copy into an output that follows;
    a dense times a sparse matrix over the literal pattern;
    long copies, elementwise loops in place and out of
    place) against CasADi's own evaluation of the same Function: equal bit for bit (signed
    zeros included: one product's operands are all -0.0 and 0.0), strict flags clean."""
    import casadi as ca
    from ramgen.derive import emit
    from ramgen.control.structured import sumsqr
    shapes = [(1, 3, 1), (2, 1, 2), (7, 20, 41), (20, 6, 6), (43, 7, 1), (43, 43, 7), (43, 7, 43), (5, 5, 3)]
    a = ca.MX.sym("a")
    ins, outs = [a], []
    for r, k, c in shapes:
        X, Y, Z = ca.MX.sym(f"X{r}_{k}_{c}", r, k), ca.MX.sym(f"Y{r}_{k}_{c}", k, c), ca.MX.sym(f"Z{r}_{k}_{c}", r, c)
        ins += [X, Y, Z]
        T = a * (Z + 1)        # a product onto a copy of T (T has a second consumer)
        outs += [ca.mtimes(X, Y), ca.mac(X, Y, 2 * Z), ca.mac(X, Y, a * Z), ca.mac(X, Y, a * (Z - 1)),
                 ca.mac(X, Y, T), T, 2 * ca.mac(X, Y, a * (Z + 2))]   # (z scaled in place: into the output, or not)
    v, u = ca.MX.sym("v", 301), ca.MX.sym("u", 301)
    ins += [v, u]
    # sums of squares (ramgen.control.structured.sumsqr): of an input, of a temporary squared in place, and a
    # square with a second consumer (its pass must stay)
    Q = ca.MX.sym("Q", 43, 43)
    ins.append(Q)
    sq = Q * Q
    outs += [sumsqr(Q), sumsqr(2 * u[:300]), ca.mtimes(sq, ca.MX.ones(43, 1)), sq]
    # products with a transposed y: of an input, of a temporary, and one whose transpose has
    # a second consumer (its pass must stay)
    V, U = ca.MX.sym("V", 7, 43), ca.MX.sym("U", 6, 20)
    ins += [V, U]
    Ut = U.T
    outs += [ca.mtimes(Q, V.T), ca.mtimes(Q, (2 * V).T), ca.mtimes(ca.MX.ones(4, 20), Ut), Ut]
    # a product onto a scaled input, written into its place in an output vector directly
    outs.append(ca.vertcat(2 * u, ca.vec(ca.mac(V.T, 3 * V, a * Q)), 3 * u))
    w = a * v + u
    outs += [w, (w - v) * u, ca.sin(v) * a, -w, w / a]
    # adjacent elementwise passes, fused, with the copy into an output folded in
    e = (v - u) * a
    outs.append(e + u)
    # a dense times a sparse matrix (the staircase product): runs of rows and single rows
    cols = [list(range(20)), [3, 4, 5, 9, 15], [7], [19], list(range(1, 13))]
    sp = ca.Sparsity(20, 5, [0] + list(np.cumsum([len(c) for c in cols])), [i for c in cols for i in c])
    Dn, ynz = ca.MX.sym("Dn", 43, 20), ca.MX.sym("ynz", sp.nnz())
    ins += [Dn, ynz]
    outs.append(ca.mtimes(Dn, ca.MX(sp, ynz)))
    f = ca.Function("kern", ins, outs)
    code = emit.casadi_c("kt", [f])
    assert "casadi_mtimes_dense_sparse_43_p" in code                        # over its literal pattern
    assert re.search(r"for \(i = 0; i < 300; \+\+i\) \{ p\d\[i\] [^}]*; p\d\[i\] [^}]*; po\[i\] = p\d\[i\]; \}",
                     code)                                                 # a fused run into its output
    assert "casadi_mtimes_dense_43x43x7(" in code and "casadi_copy_301(" in code and "RAMGEN_RESTRICT p0" in code
    assert code.count("_squares") >= 4 and re.search(r"p\d\[i\] = ramgen_sq\(p\d\[i\]\)", code)  # 2 sums, one pass kept
    assert code.count("_squares_ones(") >= 4                                # their ones vectors folded
    assert code.count("_yt(") == 3 and re.search(r"w\d+\[0 \+ j \* 20 \+ i\] = r\d+\[", code)  # 2 products, one pass kept
    assert re.search(r"_scaleds\([^;]*res\[\d+\] \? res\[\d+\] \+ 301 : w", code)   # into its place in the output
    assert re.search(r"if \(res\[\d+\]\) casadi_mtimes_dense_\w+_scaleds\(", code)   # in place, into it
    assert "__scaled_" not in code and "__into_res_" not in code and "casadi_mtimes_dense(" not in code
    for r, k, c in shapes[1:]:   # (1 x 1 z: a scalar, no pass)
        assert all(f"casadi_mtimes_dense_{r}x{k}x{c}_scaled{v}(" in code for v in "szc"), (r, k, c)
    src = tmp_path / "kt.c"
    src.write_text("#include <math.h>\n#include <string.h>\n" + code)
    lib = tmp_path / "kt.so"
    for flags in (["-O1", "-c", "-o", str(tmp_path / "kt.o")], ["-O2", "-fPIC", "-shared", "-o", str(lib)]):
        p = subprocess.run([CC, *STRICT, *flags, str(src), "-lm"], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-2000:]
    L = ctypes.CDLL(str(lib))
    vals = [rng.normal(size=(x.size1(), x.size2())) for x in ins]
    vals[1], vals[2] = np.full(vals[1].shape, -0.0), np.zeros(vals[2].shape)   # X1_3_1 Y1_3_1: -0.0 products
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
        assert np.array_equal(got.view(np.uint64), np.ascontiguousarray(want.ravel(order="F")).view(np.uint64))

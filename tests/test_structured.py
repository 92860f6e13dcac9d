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


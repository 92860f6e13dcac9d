"""[sensing] (camera noise, latency, rate; encoders; velocity filter) and [plant.tool]."""
from __future__ import annotations

import ctypes
import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ramgen.sim.cbackend import library, simulate_c
from ramgen.model.loader import load_model
from ramgen.model.physical import derived, evaluate, physical_values
from ramgen.sim.plant import plant_layout, plant_params
from ramgen.scenario.parse import ScenarioError, load_scenario, scenario_from_dict
from ramgen.scenario.sensing import Sensing
from ramgen.control.layouts import diag_layout, state_layout
from ramgen.sim.simulate import drive_inputs, gains_vector, initial_state, plant_vector, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios/paper.toml"
RAW = tomllib.loads(PAPER.read_text())


def scenario(**sections):
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in RAW.items()}
    for k, v in sections.items():
        data[k] = {**data.get(k, {}), **v}
    return scenario_from_dict(data, str(PAPER))


def short(sc, duration=0.4, **kw):
    return sc.with_overrides(duration=duration, **kw)


def same(a, b):
    """Bit-for-bit equality of two results (NaN where both are NaN)."""
    for k in ("q", "qd", "x", "tau"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    for k in a.state:
        np.testing.assert_array_equal(a.state[k], b.state[k])
    assert (a.diverged, a.diverged_at) == (b.diverged, b.diverged_at)


@pytest.mark.parametrize("scheme", ["ram", "ch"])
def test_explicit_perfect_sensing_is_bit_identical_to_none(scheme):
    base = short(load_scenario(PAPER), scheme=scheme)
    zero = short(scenario(sensing={"vision_noise": 0.0, "vision_latency": 0, "seed": 3}), scheme=scheme)
    assert zero.sensing.ideal
    same(simulate(base, progress=False), simulate(zero, progress=False))
    same(simulate_c(base), simulate_c(zero))


def test_c_simulate_is_simulate_sensed_with_perfect_sensing():
    """The published driver <p>_simulate gives the same bits as the sensed driver that
    the runtime calls."""
    sc = short(load_scenario(PAPER), duration=0.3)
    r = simulate_c(sc)
    gm = sc.model
    lib = library(gm)
    fn = lib.paper_arm_ram_simulate
    fn.restype = ctypes.c_long
    K = sc.steps
    t, xd, xv, xa = drive_inputs(sc)
    W = np.ascontiguousarray(np.vstack([t, xd.T, xv.T, xa.T]).T)
    SL, DL = state_layout(gm, sc.options), diag_layout(gm)
    Z = np.full((K, 2 * gm.n + SL.size + gm.m), np.nan)
    Y = np.full((K, gm.n + DL.size + gm.m), np.nan)
    P = ctypes.POINTER(ctypes.c_double)
    arrs = [np.ascontiguousarray(a, dtype=float) for a in
            (initial_state(sc), gains_vector(sc), plant_params(gm, sc.disturbance, sc.h), sc.q0, sc.qd0)]
    reason = ctypes.c_int(0)
    done = fn(ctypes.c_long(K), ctypes.c_int(sc.substeps), ctypes.c_int(1), ctypes.c_double(sc.tau_max),
              *[a.ctypes.data_as(P) for a in arrs], W.ctypes.data_as(P), Z.ctypes.data_as(P),
              Y.ctypes.data_as(P), ctypes.byref(reason))
    assert done == K and reason.value == 0
    np.testing.assert_array_equal(Y[:, :gm.n], r.tau)
    np.testing.assert_array_equal(Z[:, :gm.n], r.q)


SENSED = [
    {"vision_noise": [1e-3, 1e-3, 5e-4], "vision_latency": 3, "encoder_counts": 4096,
     "velocity_cutoff_hz": 50.0, "seed": 7, "vision_every": 2},
    {"vision_noise": 2e-3, "seed": 1},
    {"vision_latency": 5},
    {"encoder_counts": [1000, 2000, 4000]},
    {"velocity_cutoff_hz": 80.0},
]


@pytest.mark.parametrize("scheme", ["ram", "ch"])
@pytest.mark.parametrize("sensing", SENSED, ids=lambda s: ",".join(s))
def test_backends_agree_with_sensing_on(scheme, sensing):
    plant = {"vision_every": 1}
    if "vision_every" in sensing:
        plant = {}
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in RAW.items()}
    data["plant"] = {"substep": RAW["plant"]["substep"], **plant}
    data["sensing"] = sensing
    sc = short(scenario_from_dict(data, str(PAPER)), duration=0.6, scheme=scheme)
    rc, rp = simulate_c(sc), simulate(sc, progress=False)
    assert (rc.diverged, rc.diverged_at) == (rp.diverged, rp.diverged_at)
    ok = np.isfinite(rc.tau).all(axis=1)
    assert ok.sum() > 100
    # same kernels and the same sensing arithmetic in the same order: round-off only
    assert np.max(np.abs(rc.tau[ok] - rp.tau[ok])) <= 1e-9
    assert np.max(np.abs(rc.q[ok] - rp.q[ok])) <= 1e-9
    for k in rc.state:
        assert np.max(np.abs(rc.state[k][ok] - rp.state[k][ok])) <= 1e-9, k


def measured_x(r):
    """What the controller saw as x: x_d - xtilde (xtilde is a diagnostic of the step)."""
    return r.xd - r.diag["xtilde"]


@pytest.mark.parametrize("latency,every", [(0, 1), (3, 1), (2, 5), (0, 4)])
def test_camera_semantics_latency_rate_noise(latency, every):
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in RAW.items()}
    data["plant"] = {"substep": RAW["plant"]["substep"], "vision_every": every}
    data["sensing"] = {"vision_noise": [1e-3, 2e-3, 5e-4], "vision_latency": latency, "seed": 11}
    sc = short(scenario_from_dict(data, str(PAPER)), duration=0.1)
    r = simulate_c(sc)
    noise = sc.sensing.noise(sc.steps, sc.model.m)
    K = sc.steps
    cam = np.empty_like(r.x)
    for k in range(K):      # the camera model of ramgen.scenario.sensing, written out
        cam[k] = r.x[k] + noise[k] if k % every == 0 else cam[k - 1]
    expect = np.array([cam[max(k - latency, 0)] for k in range(K)])
    # x_d - (x_d - x_m) loses a few ulps of x_d
    assert np.max(np.abs(measured_x(r) - expect)) <= 1e-15 * 4
    assert np.max(np.abs(measured_x(simulate(sc, progress=False)) - expect)) <= 1e-15 * 4


def test_noise_depends_only_on_the_seed():
    a = Sensing((1e-3, 1e-3, 1e-3), seed=5)
    np.testing.assert_array_equal(a.noise(100, 3), dataclasses.replace(a, vision_latency=4).noise(100, 3))
    assert not np.array_equal(a.noise(100, 3), dataclasses.replace(a, seed=6).noise(100, 3))
    n = a.noise(20000, 3)
    assert abs(n.std() - 1e-3) < 3e-5 and abs(n.mean()) < 3e-5   # 6 sigma of the estimates


def test_quantizer_and_filter():
    s = Sensing(encoder_counts=(1000, 1000, 1000), velocity_cutoff_hz=20.0)
    q = np.array([0.1, -0.3, 2.0])
    qm = s.quantize(q)
    res = 2 * math.pi / 1000
    assert np.all(np.abs(qm - q) <= res / 2 + 1e-15)
    assert np.allclose(qm / res, np.round(qm / res), rtol=0, atol=1e-9)
    assert s.filter_coefficient(1e-3) == math.exp(-2 * math.pi * 20.0 * 1e-3)
    h, qd0 = 1e-3, np.array([0.5, -1.0, 0.2])
    init = s.initial(np.zeros(3), np.zeros(3), q, qd0, h)
    # v_0 = a qd0 + (1 - a) (q_m(0) - prev) / h = qd0
    assert np.allclose((qm - init[3:6]) / h, qd0, rtol=1e-9) and np.array_equal(init[6:], qd0)


BAD = [
    ({"vision_noise": -1e-3}, "sensing.vision_noise"),
    ({"vision_noise": [1e-3, 1e-3]}, "sensing.vision_noise"),
    ({"vision_latency": 1.5}, "sensing.vision_latency"),
    ({"vision_latency": 65}, "sensing.vision_latency"),
    ({"encoder_counts": 0}, "sensing.encoder_counts"),
    ({"velocity_cutoff_hz": 0.0}, "sensing.velocity_cutoff_hz"),
    ({"vision_every": 2}, "sensing.vision_every"),   # plant.vision_every is given too
    ({"noise": 1.0}, "sensing.noise"),
]


@pytest.mark.parametrize("table,field", BAD, ids=[b[1] + str(i) for i, b in enumerate(BAD)])
def test_bad_sensing_is_one_line(table, field):
    with pytest.raises(ScenarioError) as ei:
        scenario(sensing=table)
    assert field in str(ei.value) and "\n" not in str(ei.value)


# --- [plant.tool]: the true tool of the plant -------------------------------------------------

def test_formulas_reproduce_the_manifest(gmodel):
    vals = physical_values(gmodel)
    d = derived(gmodel, vals)
    for key in ("theta_d", "kin_base"):
        ref = gmodel.true(key)
        got = d["theta_d" if key == "theta_d" else "theta_kb"]
        assert np.allclose(got, ref, rtol=1e-13, atol=1e-15), key
    for key, e in gmodel.manifest.get("equivalent_link", {}).items():
        assert math.isclose(d["equivalent_link"][f"{key}{gmodel.n}e"], e["value"], rel_tol=1e-13)


def test_evaluator_refuses_anything_but_arithmetic():
    assert evaluate("atan2(1, 2) + sqrt(4)*-x**2", {"x": 3.0}) == math.atan2(1, 2) - 18.0
    for bad in ("__import__('os')", "x.real", "[x]", "exp(x)"):
        with pytest.raises((ValueError, KeyError)):
            evaluate(bad, {"x": 1.0})


def test_tool_inertia_and_length_change_the_plant_exactly():
    gm = load_model("paper_arm")
    sc = scenario(plant={"tool": {"inertia": 0.09, "length": 0.21}})
    pv = plant_vector(sc)
    L = plant_layout(gm)
    dI = 0.09 - 0.06
    # I3e = I3 + Ie + (terms without Ie): theta_d1..3 carry I3e once, the others not at all
    np.testing.assert_allclose(pv[L.slice("theta_d")] - gm.theta_d, [dI, dI, dI, 0, 0, 0, 0], rtol=0, atol=1e-15)
    de = math.radians(30.0)
    np.testing.assert_allclose(pv[L.slice("theta_kb")], [0.42, 0.3, 0.24 + 0.21 * math.cos(de), 0.21 * math.sin(de)],
                               rtol=1e-15)
    np.testing.assert_array_equal(plant_vector(load_scenario(PAPER)), plant_params(gm, sc.disturbance, sc.h))
    # both backends run the changed plant
    s = short(sc, duration=0.3)
    assert np.max(np.abs(simulate_c(s).q - simulate(s, progress=False).q)) <= 1e-9
    assert np.max(np.abs(simulate_c(s).q - simulate_c(short(load_scenario(PAPER), duration=0.3)).q)) > 1e-6


@pytest.mark.parametrize("tool,field", [({"mass": 1.5}, "plant.tool.mass"), ({"com": 0.12}, "plant.tool.com"),
                                        ({"inertia": -1.0}, "plant.tool.inertia"),
                                        ({"colour": 1.0}, "plant.tool.colour")])
def test_tool_changes_the_generated_dynamics_cannot_hold_are_refused(tool, field):
    with pytest.raises(ScenarioError) as ei:
        scenario(plant={"tool": tool})
    assert field in str(ei.value) and "\n" not in str(ei.value)


def test_sensed_driver_under_sanitizers(tmp_path):
    """The longest delay line, noise, quantization and the filter in exactly sized heap
    buffers under ASan + UBSan; out-of-range latency is refused."""
    import os
    import shutil
    import subprocess
    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        pytest.skip("no C compiler")
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in RAW.items()}
    data["sensing"] = {"vision_noise": 1e-3, "vision_latency": 64, "encoder_counts": 4096,
                       "velocity_cutoff_hz": 50.0, "seed": 2}
    sc = short(scenario_from_dict(data, str(PAPER)), duration=0.1)
    gm, se = sc.model, sc.sensing
    K = sc.steps
    from ramgen.sim.simulate import sensing_inputs
    noise, s0 = sensing_inputs(sc)
    t, xd, xv, xa = drive_inputs(sc)
    W = np.vstack([t, xd.T, xv.T, xa.T]).T
    SL, DL = state_layout(gm, sc.options), diag_layout(gm)
    nz, ny = 2 * gm.n + SL.size + se.state_size(gm.n, gm.m), gm.n + DL.size + gm.m

    def arr(name, v):
        v = np.ravel(v)
        return f"static const double {name}[{v.size}] = {{{', '.join(repr(float(x)) for x in v)}}};"
    src = "\n".join([
        "#include <stdio.h>", "#include <stdlib.h>", "#include <string.h>",
        '#include "paper_arm_sim.h"',
        arr("S0", initial_state(sc)), arr("G", gains_vector(sc)), arr("PP", plant_vector(sc)),
        arr("Q0", sc.q0), arr("QD0", sc.qd0), arr("RES", se.resolution()),
        "int main(void) {",
        f"  double *W = malloc(sizeof(double) * {W.size}), *N = malloc(sizeof(double) * {noise.size});",
        f"  double *S = malloc(sizeof(double) * {s0.size});",
        f"  double *Z = malloc(sizeof(double) * {K * nz}), *Y = malloc(sizeof(double) * {K * ny});",
        "  int reason = 0; long done, bad;",
        arr("W0", W).replace("static const", "  static const"),
        arr("N0", noise).replace("static const", "  static const"),
        arr("SE", s0).replace("static const", "  static const"),
        "  memcpy(W, W0, sizeof W0); memcpy(N, N0, sizeof N0); memcpy(S, SE, sizeof SE);",
        f"  done = paper_arm_ram_simulate_sensed({K}, {sc.substeps}, 1, 64, 1e4, S0, G, PP, Q0, QD0, W, N, RES,",
        f"                                       {se.filter_coefficient(sc.h)!r}, {sc.h!r}, S, Z, Y, &reason);",
        f"  bad = paper_arm_ram_simulate_sensed({K}, {sc.substeps}, 1, 65, 1e4, S0, G, PP, Q0, QD0, W, N, RES,",
        f"                                      0.5, {sc.h!r}, S, Z, Y, &reason);",
        '  printf("%ld %ld %.17g\\n", done, bad, Y[0]);',
        "  free(W); free(N); free(S); free(Z); free(Y);",
        "  return 0;", "}"])
    (tmp_path / "drv.c").write_text(src)
    folder = gm.folder
    srcs = [folder / f for f in ("paper_arm_sim.c", "paper_arm_model.c", "paper_arm_plant.c", "paper_arm_ram.c",
                                  "paper_arm_ram_paper.c", "paper_arm_ch.c")]
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O1", "-g", "-fsanitize=address,undefined",
             "-fno-sanitize-recover=all"]
    b = subprocess.run([cc, *flags, "-I", str(folder), "-o", str(tmp_path / "drv"), str(tmp_path / "drv.c"),
                        *map(str, srcs), "-lm"], capture_output=True, text=True, timeout=300)
    if b.returncode != 0 and "sanitize" in b.stderr:
        pytest.skip(f"sanitizer runtime unavailable: {b.stderr[:200]}")
    assert b.returncode == 0, b.stderr
    r = subprocess.run([str(tmp_path / "drv")], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, ASAN_OPTIONS="detect_leaks=0:halt_on_error=1"))
    assert r.returncode == 0, r.stderr
    done, bad, y0 = r.stdout.split()
    assert int(done) == K and int(bad) == -1
    assert float(y0) == simulate_c(sc).tau[0, 0]

"""The controller step's joint-velocity estimator (gain f_v, ``[sensing] velocity_filter =
"step"``): the sensing model's velocity filter moved into the step, its state (q_m, v_q) in
the step's state.

* the same run, filtered by the sensing model or by the step, is the same to the bit, on the
  C backend and on CasADi (the paper arm with 2^16-count encoders and a 200 Hz cutoff);
* the generated C step equals the CasADi step on random states, the estimator started or
  not, f_v zero or not (1e-12);
* f_v = 0 leaves the step as it was: the qd input, whatever q_m and v_q hold;
* a non-finite input leaves the whole state, the estimator's included, exactly as it was;
  f_v < 0 is refused (ERR_ARGUMENT);
* a scenario that asks the step to filter without a cutoff, or names another place, is one
  line naming the field.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ramgen.control.layouts import diag_layout, gains_layout, input_layout, state_layout
from ramgen.scenario.fields import ScenarioError
from ramgen.scenario.parse import load_scenario
from ramgen.scenario.sensing import Sensing
from ramgen.sim.cbackend import c_step, ptr, simulate_c
from ramgen.sim.simulate import controller_function, gains_vector, initial_state, simulate

ROOT = Path(__file__).resolve().parent.parent
COUNTS, CUTOFF = 2 ** 16, 200.0


@pytest.fixture(scope="module")
def paper():
    return load_scenario(ROOT / "scenarios" / "paper.toml")


def _sensed(sc, in_step: bool, duration: float = 1.0):
    se = Sensing(encoder_counts=(COUNTS,) * sc.model.n, velocity_cutoff_hz=CUTOFF, velocity_in_step=in_step)
    return dataclasses.replace(sc, sensing=se, duration=duration)


@pytest.mark.parametrize("scheme", ["ram", "ch"])
def test_step_filter_is_the_sensing_filter_bit_for_bit(paper, scheme):
    base = paper.with_overrides(scheme=scheme)
    sensor, step = _sensed(base, False), _sensed(base, True)
    assert gains_layout(step.model, step.options).unpack(gains_vector(step))["f_v"][0] == CUTOFF
    assert gains_layout(sensor.model, sensor.options).unpack(gains_vector(sensor))["f_v"][0] == 0.0
    runs = {(where, be): f(sc) for where, sc in (("sensor", sensor), ("step", step))
            for be, f in (("c", simulate_c), ("casadi", simulate))}
    ref = runs[("sensor", "c")]
    assert not ref.diverged
    for key, r in runs.items():
        for name in ("tau", "q", "qd", "x"):
            assert np.array_equal(getattr(r, name), getattr(ref, name)), (key, name)
    # the step's estimate is the filtered velocity the sensing model would have handed it
    r = runs[("step", "c")]
    assert np.abs(r.state["v_q"][1:] - r.qd[1:]).max() > 1e-3      # filtered, not the true velocity
    unfiltered = simulate_c(dataclasses.replace(base, duration=1.0,
                                                sensing=Sensing(encoder_counts=(COUNTS,) * base.model.n)))
    assert np.abs(unfiltered.tau - r.tau).max() > 1e-2              # and the filter matters


def _random_case(rng, sc, k):
    gm, opts = sc.model, sc.options
    SL, IL, GL = state_layout(gm, opts), input_layout(gm), gains_layout(gm, opts)
    st = initial_state(sc).copy()
    q = np.asarray(sc.q0, float) + rng.normal(0, 0.05, gm.n)
    qd = rng.normal(0, 0.5, gm.n)
    st[SL.slice("q_m")] = q - 1e-3 * (qd + rng.normal(0, 0.1, gm.n))
    st[SL.slice("v_q")] = qd + rng.normal(0, 0.1, gm.n)
    st[SL.slice("started")] = float(k % 2)
    x = np.asarray(gm.f("x")(q, gm.theta_kb)).ravel()
    u = IL.pack({"t": 0.01 * k, "q": q, "qd": qd, "x": x, "xd": x + rng.normal(0, 0.002, gm.m),
                 "xd_dot": rng.normal(0, 0.05, gm.m), "xd_ddot": rng.normal(0, 0.1, gm.m)})
    g = gains_vector(sc).copy()
    g[GL.slice("f_v")] = (0.0, 50.0, CUTOFF)[k % 3]
    return st, u, g


@pytest.mark.parametrize("scheme", ["ram", "ch"])
def test_generated_c_equals_casadi_with_the_estimator(paper, scheme):
    sc = paper.with_overrides(scheme=scheme)
    gm, opts = sc.model, sc.options
    F, step = controller_function(gm, opts), c_step(sc)
    SL, DL = state_layout(gm, opts), diag_layout(gm)
    rng = np.random.default_rng(20261225)
    for k in range(24):
        st, u, g = _random_case(rng, sc, k)
        ref_s, ref_t, ref_d = (np.asarray(o).ravel() for o in F(st, u, g))
        s1, t1, d1 = st.copy(), np.zeros(gm.n), np.zeros(DL.size)
        assert step(ptr(s1), ptr(np.ascontiguousarray(u)), ptr(g), ptr(t1), ptr(d1)) == 0, k
        for a, b in ((s1, ref_s), (t1, ref_t), (d1, ref_d)):
            assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), k
        q_in = u[input_layout(gm).slice("q")]
        assert np.array_equal(ref_s[SL.slice("q_m")], q_in)          # the reading, for the next step
        f_v = g[gains_layout(gm, opts).slice("f_v")][0]
        if f_v == 0:        # the qd input, whatever the estimator's state held
            assert np.array_equal(ref_s[SL.slice("v_q")], u[input_layout(gm).slice("qd")])


def test_f_v_zero_ignores_the_estimator_state(paper):
    gm, opts = paper.model, paper.options
    F, SL = controller_function(gm, opts), state_layout(gm, opts)
    rng = np.random.default_rng(7)
    st, u, g = _random_case(rng, paper, 0)           # k = 0: f_v = 0, not started
    st[SL.slice("started")] = 1.0
    out = [np.asarray(F(s, u, g)[1]).ravel() for s in (st, _scrambled(st, SL, rng))]
    assert np.array_equal(out[0], out[1])


def _scrambled(st, SL, rng):
    s = st.copy()
    s[SL.slice("q_m")] = rng.normal(0, 3, SL.by_name["q_m"].rows)
    s[SL.slice("v_q")] = rng.normal(0, 30, SL.by_name["v_q"].rows)
    return s


def test_nonfinite_input_keeps_the_estimator_state_and_negative_f_v_is_refused(paper):
    gm, opts = paper.model, paper.options
    step, IL, GL, DL = c_step(paper), input_layout(gm), gains_layout(gm, opts), diag_layout(gm)
    rng = np.random.default_rng(11)
    st, u, g = _random_case(rng, paper, 3)           # f_v = 0 -> set it
    g[GL.slice("f_v")] = CUTOFF
    st[state_layout(gm, opts).slice("started")] = 1.0
    bad = u.copy()
    bad[IL.slice("q")][1] = np.nan
    s1, t1, d1 = st.copy(), np.full(gm.n, 7.0), np.zeros(DL.size)
    assert step(ptr(s1), ptr(bad), ptr(g), ptr(t1), ptr(d1)) == 1          # ERR_NONFINITE_INPUT
    assert np.array_equal(s1, st) and np.array_equal(t1, np.zeros(gm.n))
    neg = g.copy()
    neg[GL.slice("f_v")] = -1.0
    assert step(ptr(s1), ptr(np.ascontiguousarray(u)), ptr(neg), ptr(t1), ptr(d1)) == 4   # ERR_ARGUMENT
    assert np.array_equal(s1, st)


@pytest.mark.parametrize("sensing, field", [
    ('velocity_filter = 3\n', "sensing.velocity_filter"),   # ("step" without a cutoff: designed)
    ('velocity_cutoff_hz = 200.0\nvelocity_filter = "drive"\n', "sensing.velocity_filter"),
])
def test_bad_velocity_filter_is_one_line(tmp_path, sensing, field):
    text = (ROOT / "scenarios" / "paper.toml").read_text()
    assert "[sensing]" not in text
    f = tmp_path / "s.toml"
    f.write_text(text + "\n[sensing]\n" + sensing)
    with pytest.raises(ScenarioError) as e:
        load_scenario(f)
    assert field in str(e.value) and "\n" not in str(e.value)


def test_scenario_step_filter_sets_f_v(tmp_path):
    text = (ROOT / "scenarios" / "paper.toml").read_text()
    f = tmp_path / "s.toml"
    f.write_text(text + '\n[sensing]\nencoder_counts = 65536\nvelocity_cutoff_hz = 150.0\nvelocity_filter = "step"\n')
    sc = load_scenario(f)
    assert sc.sensing.velocity_in_step and not sc.sensing.filtered
    assert gains_layout(sc.model, sc.options).unpack(gains_vector(sc))["f_v"][0] == 150.0


def test_f_v_in_gains_names_the_sensing_fields(tmp_path):
    text = (ROOT / "scenarios" / "paper.toml").read_text()
    lines = text.splitlines()
    lines.insert(lines.index("[gains]") + 1, "f_v = 200.0")
    f = tmp_path / "s.toml"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ScenarioError) as e:
        load_scenario(f)
    assert "gains.f_v" in str(e.value) and "velocity_filter" in str(e.value)


def test_step_filter_is_the_sensing_filter_on_the_panda():
    """The same on the Panda's structured step (the spatial robot's code path), C backend."""
    weld = load_scenario(ROOT / "scenarios" / "panda_weld.toml")
    a, b = (simulate_c(_sensed(weld, where)) for where in (False, True))
    assert not a.diverged
    for name in ("tau", "q", "qd", "x"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name

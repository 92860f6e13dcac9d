"""The closed-loop driver's one verdict rule (ramgen.sim.driver): on hand-made segments, and
on runs forced to diverge on every plant and backend -- the built-in RK4 plant under the
CasADi step and in the generated C loop, MuJoCo under the CasADi and the C step -- which
must give the same verdict fields (diverged, diverged_at, divergence_reason) and keep the
same rows.

The forced runs are the paper scenario, 0.3 s at 1 kHz.  The torque cap is set halfway
into the largest step up of the running peak |tau| between 0.02 and 0.25 s (measured on
the built-in C run; the plants agree to ~1e-9 N m there, the step is far larger), so
every run crosses it in the same period.  The non-finite run has one NaN camera sample.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ramgen.control.layouts import diag_layout
from ramgen.scenario.parse import load_scenario
from ramgen.scenario.sensing import Sensing
from ramgen.sim import cbackend
from ramgen.sim.driver import Segment, Verdict
from ramgen.sim.run import run
from ramgen.paths import SCENARIOS

PLANTS = [("builtin", "casadi"), ("builtin", "c"), ("mujoco", "casadi"), ("mujoco", "c")]


@pytest.fixture(scope="module")
def base():
    return load_scenario(SCENARIOS / "paper.toml").with_overrides(duration=0.3)


def fields(r):
    return r.diverged, r.diverged_at, r.divergence_reason


def kept(r):
    """Periods with a recorded row (q at their start)."""
    return int((~np.isnan(r.q).all(axis=1)).sum())


def test_rule_on_segments(base):
    gm = base.model
    n, o = gm.n, gm.n + diag_layout(gm).offsets["tau"]
    ny = n + diag_layout(gm).size + gm.m
    v = Verdict(dataclasses.replace(base, tau_max=10.0))
    Y, ok = np.zeros((5, ny)), np.ones(5, bool)
    seg = lambda note="": Segment(np.zeros((5, 0)), Y, ok, note)  # noqa: E731
    assert v(seg()) is None
    Y[3, o + 1] = -10.5                     # the law's torque, not the command
    assert v(seg()) == (3, "|tau| > 10 N m")
    Y[1, 0] = 10.0                          # at the cap is not over it
    assert v(seg()) == (3, "|tau| > 10 N m")
    Y[3, ny - 1] = np.nan                   # non-finite wins over the cap in one period
    assert v(seg()) == (3, "non-finite value")
    ok[2] = False                           # a refused end state, earlier
    assert v(seg("MuJoCo: bad")) == (2, "non-finite value")   # the note is the last row's
    ok[:] = True
    Y[:] = 0.0
    ok[4] = False
    assert v(seg("MuJoCo: bad")) == (4, "non-finite value (MuJoCo: bad)")


def test_torque_cap_same_verdict_on_every_plant(base):
    ref = run(base, backend="c")
    per = np.maximum(np.abs(ref.tau).max(axis=1), np.abs(ref.diag["tau"]).max(axis=1))
    assert not ref.diverged and per.shape == (300,)
    prev = np.maximum.accumulate(per)[:-1]
    gap = np.where(np.arange(1, 300) >= 20, per[1:] - prev, 0.0)
    gap[250:] = 0.0                          # periods 20 .. 250
    k = 1 + int(np.argmax(gap))
    assert gap[k - 1] > 1e-3, gap[k - 1]     # a step far above the plants' ~1e-9 N m difference
    cap = 0.5 * (prev[k - 1] + per[k])
    sc = dataclasses.replace(base, tau_max=cap)
    runs = [run(sc, plant=p, backend=b, progress=False) for p, b in PLANTS]
    for r in runs:
        assert fields(r) == (True, k * base.h, f"|tau| > {cap:g} N m"), (r.meta, fields(r))
        assert kept(r) == k + 1 and len(r.t) == 300
    np.testing.assert_array_equal(runs[1].tau[:k + 1], ref.tau[:k + 1])   # the same run up to the cap


@pytest.mark.parametrize("k", [49, 50, 51, 137])
def test_non_finite_value_same_verdict_on_every_plant(base, monkeypatch, k):
    """A NaN camera sample at period k: the controller's inputs are non-finite there.  The C
    loop runs in chunks of 50 here (one period longer to read the state it ends in), so
    k = 49, 50, 51 put the NaN at a chunk's last period, its extra period and the next
    chunk's first."""
    def noise(self, K, m):
        w = np.zeros((K, m))
        w[k, 0] = np.nan
        return w
    monkeypatch.setattr(Sensing, "noise", noise)
    monkeypatch.setattr(cbackend, "C_CHUNK", 50)
    sc = dataclasses.replace(base, sensing=Sensing(vision_noise=(1e-3, 0.0, 0.0)))
    plants = PLANTS if k == 137 else PLANTS[:2]   # MuJoCo once: its loop has no C chunks
    runs = [run(sc, plant=p, backend=b, progress=False) for p, b in plants]
    for r in runs:
        assert fields(r) == (True, k * base.h, "non-finite value"), (r.meta, fields(r))
        assert kept(r) == k + 1 and np.isfinite(r.q[:k + 1]).all()
    np.testing.assert_array_equal(runs[0].q, runs[1].q)   # the C loop and the CasADi loop, bit for bit
    assert (runs[1].tau[k] == 0).all()   # the C step refused its NaN input (status 1, tau = 0)


def test_mujoco_refusal_is_a_divergence_with_its_note(base):
    """A joint velocity MuJoCo takes for bad (beyond 1e10) under finite commands below the
    cap: a non-finite verdict in the first period, MuJoCo's warning as the note."""
    sc = dataclasses.replace(base, qd0=np.array([1e11, 0.0, 0.0]), tau_max=1e300)
    r = run(sc, plant="mujoco", progress=False)
    assert r.diverged and r.diverged_at == 0.0 and kept(r) == 1, fields(r)
    assert r.divergence_reason.startswith("non-finite value (MuJoCo: ") and "QVEL" in r.divergence_reason, fields(r)
    assert np.isfinite(r.tau[0]).all() and np.abs(r.tau[0]).max() < 1e300

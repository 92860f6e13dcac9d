"""The same controllers on the 2-link (gravity, one task) and 4-link (gravity, tool, two
tasks) arms: the pipeline assumes no particular chain, and the closed loop tracks."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from ramgen.model.loader import load_model
from ramgen.scenario.parse import scenario_from_dict
from ramgen.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
BASE = tomllib.loads((ROOT / "scenarios/paper.toml").read_text())


def scenario(robot: str, q0, duration=4.0):
    """The paper's gains on another arm: a 3 cm circle at 0.25 Hz from the start pose, the
    other tasks held, no disturbance, 80 % / 110 % initial estimates."""
    gm = load_model(robot)
    x0 = gm.eval("x", np.asarray(q0, float), gm.theta_kb)
    traj = [{"offset": float(x0[0]) - 0.03, "terms": [{"amplitude": 0.03, "frequency_hz": 0.25, "phase_deg": 90.0}]},
            {"offset": float(x0[1]), "terms": [{"amplitude": 0.03, "frequency_hz": 0.25}]}]
    traj += [{"offset": float(v)} for v in x0[2:]]
    gains = dict(BASE["gains"], lambda_fk=[20.0] * gm.m)
    if gm.m == 2:
        for key in ("Km2", "b_max", "v_max", "T_v"):  # no subtask: its gains do not exist
            gains.pop(key)
    data = dict(BASE, scenario=dict(BASE["scenario"], robot=robot, duration=duration),
                initial={"q": list(map(float, q0)), "qd": [0.0] * gm.n}, disturbance={}, trajectory=traj,
                gains=gains, estimates={"theta_d_scale": 0.8, "theta_k": list(gm.theta_k * 1.1),
                                        "P_d": 2.5, "P_k": 1.5, "D": [0.0] * gm.n})
    return scenario_from_dict(data, f"<{robot} test scenario>")


@pytest.mark.parametrize("robot,q0", [("planar2", [0.4, 0.9]), ("planar4", [0.3, 0.6, 0.5, 0.4])])
def test_tracks_on_other_arms(robot, q0):
    r = simulate(scenario(robot, q0), progress=False)
    assert not r.diverged
    e = r.xd - r.x
    first = np.sqrt(np.mean(e[r.t < 1.0, :2] ** 2, axis=0))
    last = np.sqrt(np.mean(e[r.t > 3.0, :2] ** 2, axis=0))
    # measured: planar2 (0.92, 1.04) -> (0.29, 0.14) mm; planar4 (5.8, 3.7) -> (1.5, 0.6) mm
    assert np.all(last < first) and np.all(last < 2e-3), (first, last)
    assert np.nanmax(np.abs(r.tau)) < 100.0


def test_vision_sampled_every_fifth_period():
    """x is measured every 5th period and held in between (a 200 Hz camera at 1 kHz)."""
    from ramgen.scenario.parse import load_scenario
    sc = load_scenario(ROOT / "scenarios/paper.toml").with_overrides(duration=2.0)
    r1 = simulate(sc, progress=False)
    r5 = simulate(sc.with_overrides(vision_every=5), progress=False)
    assert not r5.diverged
    xt = r5.diag["xtilde"]                      # computed from the held measurement
    held = r5.xd - xt                           # the x the controller saw
    k = np.arange(len(r5.t))
    same = (k % 5 != 0)[1:]
    assert np.allclose(held[1:][same], held[:-1][same], rtol=0, atol=1e-15)  # held between samples
    assert np.allclose(held[::5], r5.x[::5], rtol=0, atol=1e-15)          # and fresh on them
    # a slower camera costs little tracking here: within 50 % of every-period vision
    rms = lambda r: np.sqrt(np.mean((r.xd - r.x)[r.t > 1.0, :2] ** 2, axis=0))
    assert np.all(rms(r5) <= 1.5 * rms(r1)), (rms(r5), rms(r1))

"""Desired trajectories given as points at times (rest-to-rest quintic segments)."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from ramgen.errors import DescriptionError
from ramgen.scenario.parse import scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
BASE = tomllib.loads((ROOT / "scenarios/paper.toml").read_text())


def _with_rows(rows):
    return scenario_from_dict(dict(BASE, trajectory=rows), "<points test>")


def test_points_row_passes_its_points_and_is_c2():
    times, pts = [0.5, 2.0, 2.7, 4.0], [0.45, 0.60, 0.52, 0.58]
    sc = _with_rows([{"points": pts, "times": times}, {"offset": -0.12}, {"offset": 0.5054}])
    xd, xv, xa = sc.desired(np.array(times))
    assert np.allclose(xd[:, 0], pts, rtol=0, atol=1e-15)
    assert np.allclose(xv[:, 0], 0, atol=1e-15) and np.allclose(xa[:, 0], 0, atol=1e-12)
    t = np.linspace(0, 4.5, 9001)
    h = 1e-6
    x0, v0, a0 = sc.desired(t)
    xp, vp, _ = sc.desired(t + h)
    xm, vm, _ = sc.desired(t - h)
    # central differences away from the points (the jerk jumps there); error O(h^2) plus
    # round-off 1e-16 |x| / h ~ 1e-10
    far = np.min(np.abs(t[:, None] - np.array(times)[None, :]), axis=1) > 2 * h
    assert np.max(np.abs((xp - xm)[far, 0] / (2 * h) - v0[far, 0])) < 1e-8
    assert np.max(np.abs((vp - vm)[far, 0] / (2 * h) - a0[far, 0])) < 1e-7
    # C^2 through the points: velocity and acceleration continuous (both vanish there)
    for tk in times[1:-1]:
        _, v_l, a_l = sc.desired(np.array([tk - 1e-9]))
        _, v_r, a_r = sc.desired(np.array([tk + 1e-9]))
        assert abs(v_l[0, 0] - v_r[0, 0]) < 1e-12 and abs(a_l[0, 0] - a_r[0, 0]) < 1e-6
    # held outside [times[0], times[-1]]
    assert np.all(x0[t < 0.5, 0] == pts[0]) and np.all(x0[t > 4.0, 0] == pts[-1])
    # the other rows are the offsets
    assert np.all(x0[:, 1] == -0.12)


@pytest.mark.parametrize("row,field,msg", [
    ({"points": [0.1, 0.2], "times": [1.0, 1.0]}, "trajectory[0].times", "strictly increasing"),
    ({"points": [0.1, 0.2], "times": [1.0]}, "trajectory[0].times", "2 entries"),
    ({"points": [0.1], "times": [1.0]}, "trajectory[0].points", "at least 2"),
    ({"points": [0.1, 0.2], "times": [0.0, 1.0], "offset": 0.3}, "trajectory[0].offset", "not both"),
    ({"times": [0.0, 1.0]}, "trajectory[0].points", "missing"),
])
def test_points_row_bad_input(row, field, msg):
    with pytest.raises(DescriptionError) as e:
        _with_rows([row, {"offset": -0.12}, {"offset": 0.5054}])
    assert field in str(e.value) and msg in str(e.value)

"""Your own arm on the first try, as a family: benchmarks/family.py's seeded random serial URDF
arms (n = 4..8, revolute and prismatic joints, 0.2-10 kg links, a 0.1-3 kg tool, random frames)
and planar chains n = 2..7 at mass scales 0.2 and 5, each through generate -> scenario new ->
check-gains -> simulate at 1 kHz.

The draws themselves (valid inertias, efforts that hold the arm against gravity, robot files
that ramgen reads, prismatic joints on the task's path included) are checked
without generating anything; the family run has a marker of its own, `family`, run by
`make family-test` and by neither make test nor make test-slow (hours on two cores: generating
a 7- or 8-joint arm with generic frames takes minutes): every
draw's designed gains pass their check or the refusal names a rate that passes, and >= 95 % of
the runs hold (no divergence, no limit crossed, < 1 % of the time clipped, primary RMS <= 2 mm
after the first second), the rest listed with why.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.describe.load import load_robot

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("family", ROOT / "benchmarks" / "family.py")
family = importlib.util.module_from_spec(_spec)
sys.modules["family"] = family
_spec.loader.exec_module(family)

URDF_DRAWS = 60          # every third with prismatic joints on the task path


def test_draws_are_seeded_and_cover_the_ranges():
    a, b = family.urdf_arm(7), family.urdf_arm(7)
    assert family.urdf_text(a) == family.urdf_text(b) and family.arm_toml(a) == family.arm_toml(b)
    arms = [family.urdf_arm(i) for i in range(URDF_DRAWS)]
    assert {arm["n"] for arm in arms} == {4, 5, 6, 7, 8}
    assert sum(1 for arm in arms if not arm["prismatic"]) >= 40
    assert any(arm["prismatic"] for arm in arms)
    masses = [j["mass"] for arm in arms for j in arm["joints"]]
    assert 0.2 <= min(masses) and max(masses) <= 10.0
    assert all(0.1 <= arm["tool"]["mass"] <= 3.0 for arm in arms)
    rpy = np.concatenate([j["rpy"] for arm in arms for j in arm["joints"]])
    quarter = np.isclose(np.remainder(rpy, np.pi / 2), 0) & (rpy != 0)
    assert quarter.any() and (~quarter & (rpy != 0)).any()   # exact quarter turns and generic angles
    for arm in arms:
        for j in arm["joints"]:
            ev = np.linalg.eigvalsh(j["inertia"])
            assert ev.min() > 0 and 2 * ev.max() <= ev.sum() + 1e-12   # positive definite, triangle inequality
            assert 0.05 - 1e-12 <= np.linalg.norm(j["xyz"]) <= 0.4 + 1e-12


def test_efforts_hold_the_arm_against_gravity_with_margin():
    """The effort is 3 x the worst sampled gravity torque (tool included); the numpy gravity
    torque the efforts come from is Pinocchio's (the URDF without the tool)."""
    pin = pytest.importorskip("pinocchio")
    for i in range(0, URDF_DRAWS, 7):
        arm = family.urdf_arm(i)
        assert np.all(arm["effort"] >= family.EFFORT_FACTOR * arm["gravity_max"] - 1e-9)
        model = pin.buildModelFromXML(family.urdf_text(arm))
        data = model.createData()
        bare = {**arm, "tool": {**arm["tool"], "mass": 0.0}}
        rng = np.random.default_rng(i)
        for q in family.sample_q(arm, rng, 5):
            g = pin.computeGeneralizedGravity(model, data, q)
            # the URDF carries 6 digits of the drawn numbers
            assert np.abs(g - family.gravity_torque(bare, q)).max() <= 1e-4 * max(1.0, np.abs(g).max())
    for n in range(2, 8):
        assert np.all(np.diff(family.planar_effort(n, 1.0)) < 0)
        assert np.allclose(family.planar_effort(n, 5.0), 5 * family.planar_effort(n, 1.0))


def test_robot_files_read_and_pending_draws_say_why(tmp_path):
    """Every draw, prismatic joints on the task's path included, is a robot file ramgen reads,
    with its joints."""
    kinds = set()
    for i in range(0, URDF_DRAWS, 4):
        d = family.write_urdf_draw(i, tmp_path)
        assert not d["pending"], d["pending"]
        robot = load_robot(Path(d["robot"]))
        assert len(robot.joints) == d["n"]
        kinds |= {j.kind for j in robot.joints}
    assert kinds == {"revolute", "prismatic"}
    d = family.write_planar_draw(3, 0.2, tmp_path)
    assert load_robot(Path(d["robot"])).name == "chain3_s20"


@pytest.mark.family
def test_family_holds(tmp_path):
    out = tmp_path / "family"
    rc = family.main(["--urdf-draws", str(URDF_DRAWS), "--out", str(out)])
    import json
    res = json.loads((out / "family.json").read_text())
    acc = res["acceptance"]
    failing = [f"{r['name']}: [{r.get('stage')}] {r.get('reason')}" for r in res["draws"]
               if not r.get("pending") and not r.get("holds")]
    assert acc["urdf_run"] == URDF_DRAWS and acc["planar_run"] == 12   # the prismatic draws ran too
    assert acc["gains_ok"], failing
    assert acc["holds_95pct"], failing
    assert rc == 0

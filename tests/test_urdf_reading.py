"""Reading the URDF arms users bring: rounded quarter turns in rpy snapped (with a warning
naming the element), point-mass frame links accepted (as Pinocchio takes them), a model
generated from outside the checkout carrying its robot file (the MuJoCo plant finds it)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.describe.load import load_robot

ROOT = Path(__file__).resolve().parent.parent
URDF = (ROOT / "robots" / "panda" / "panda.urdf").read_text()
TOML = (ROOT / "robots" / "panda.toml").read_text()
POINT_MASS = """  <link name="sensor_frame">
    <inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="1e-9"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="sensor_joint" type="fixed">
    <parent link="panda_link3"/><child link="sensor_frame"/><origin rpy="0 0 0" xyz="0.1 0 0"/>
  </joint>
</robot>"""


def _write(d: Path, urdf: str) -> Path:
    (d / "panda").mkdir(exist_ok=True)
    (d / "panda" / "panda.urdf").write_text(urdf)
    (d / "panda.toml").write_text(TOML)
    return d / "panda.toml"


def test_rounded_quarter_turns_are_snapped_with_a_note(tmp_path):
    exact = load_robot(ROOT / "robots" / "panda.toml")
    assert URDF.count("1.5707963267948966") >= 6
    rounded = load_robot(_write(tmp_path, URDF.replace("1.5707963267948966", "1.5708")))
    assert [j.rotation for j in rounded.joints] == [j.rotation for j in exact.joints]   # exact rationals, equal
    assert rounded.bodies == exact.bodies and exact.notes == ()
    assert len(rounded.notes) == URDF.count("1.5707963267948966")
    assert all(" taken as 1 pi/2 " in n or "-1.5708 taken as -1 pi/2 " in n for n in rounded.notes)
    assert "panda.urdf: joint[panda_joint2]/origin@rpy: -1.5708 taken as -1 pi/2 (3.7e-06 rad off" in rounded.notes[0]
    # beyond the tolerance an angle is taken as written: no note, another rotation
    far = load_robot(_write(tmp_path, URDF.replace('rpy="-1.5707963267948966 0 0"', 'rpy="-1.5710 0 0"', 1)))
    assert far.notes == () and far.joints[1].rotation != exact.joints[1].rotation


def test_generator_prints_the_notes_before_any_work(tmp_path, monkeypatch, capsys):
    import ramgen.derive.generate as gen
    from ramgen.describe.urdf import SpatialRobot
    robot = _write(tmp_path, URDF.replace('rpy="-1.5707963267948966 0 0"', 'rpy="-1.5708 0 0"', 1))

    class Stop(Exception):
        pass

    def stop(_):
        raise Stop
    monkeypatch.setitem(gen.DERIVATIONS, SpatialRobot, stop)
    with pytest.raises(Stop):
        gen.generate([robot], tmp_path / "g")
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("warning: ") and "panda.urdf: joint[panda_joint2]/origin@rpy" in err[0]
    assert not (tmp_path / "g").exists()


def test_point_mass_frame_link_is_accepted(tmp_path):
    exact = load_robot(ROOT / "robots" / "panda.toml")
    r = load_robot(_write(tmp_path, URDF.replace("</robot>", POINT_MASS)))
    assert r.n == exact.n
    # its 1e-9 kg sits on body 3, 0.1 m out along x
    assert float(r.bodies[2][0] - exact.bodies[2][0]) == 1e-9
    assert np.isclose(float(r.bodies[2][1] - exact.bodies[2][1]), 1e-10, rtol=1e-12)


def test_model_generated_outside_the_checkout_carries_its_robot_file(tmp_path):
    from ramgen.model.loader import load_model
    from ramgen.sim.mjcf import robot_file
    src = tmp_path / "elsewhere"
    src.mkdir()
    text = (ROOT / "robots" / "planar2.toml").read_text().replace('name = "planar2"', 'name = "outside2"')
    (src / "outside2.toml").write_text(text)
    out = tmp_path / "gen"
    p = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(out), str(src / "outside2.toml")],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    man = json.loads((out / "outside2" / "manifest.json").read_text())
    assert man["robot_source"] == "robot/outside2.toml"
    shutil.rmtree(src)   # the source is gone: the generated folder has what the plant reads
    gm = load_model("outside2", out)
    assert robot_file(gm) == out / "outside2" / "robot" / "outside2.toml"
    assert (out / "outside2" / "robot" / "outside2.toml").read_text() == text

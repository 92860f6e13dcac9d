"""Priority levels holding several tasks: ``level = k`` on a robot file's task joins it to the
level of the task before it.  The robot file's errors, the manifest's levels, the controller's
per-level layouts, and a closed loop whose second level (two tasks, two rows) is tracked
beside the first; a robot without ``level`` keeps a manifest without it."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.control import gaincheck
from ramgen.control.laws import LawOptions
from ramgen.control.layouts import diag_layout, gains_layout
from ramgen.describe.load import load_robot
from ramgen.errors import DescriptionError
from ramgen.model.loader import load_model
from ramgen.scenario.parse import scenario_from_dict
from ramgen.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
LINKS = [(2.0, 0.05, 0.5, 0.25), (1.2, 0.02, 0.35, 0.15), (0.8, 0.01, 0.25, 0.1), (0.6, 0.008, 0.2, 0.1),
         (0.4, 0.004, 0.15, 0.07)]


def robot_text(name: str, tasks: list[str], links=LINKS) -> str:
    out = [f'[robot]\nname = "{name}"\ndescription = "planar chain, grouped levels"\ngravity = [0.0, -9.81]\n']
    out += [f"[[links]]\nmass = {m}\ninertia = {i}\nlength = {ln}\ncom = {c}\n" for m, i, ln, c in links]
    out += [f"[[tasks]]\n{t}\n" for t in tasks]
    return "\n".join(out)


TIP = 'name = "x1"\nkind = "tip_position"'
GROUPED = [TIP, 'name = "x2"\nkind = "joint"\njoint = "joint3"',
           'name = "x3"\nkind = "joint"\njoint = "joint5"\nlevel = 2']


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    base = tmp_path_factory.mktemp("levels")
    (base / "lv5.toml").write_text(robot_text("lv5", GROUPED))
    out = base / "gen"
    p = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(out), str(base / "lv5.toml")],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return out


def test_levels_from_the_robot_file(tmp_path):
    """A task without ``level`` opens the next level; ``level`` equal to the one before joins it."""
    path = tmp_path / "r.toml"
    path.write_text(robot_text("r5", GROUPED))
    assert [t.level for t in load_robot(path).tasks] == [1, 2, 2]
    path.write_text(robot_text("r5", [TIP + "\nlevel = 1", GROUPED[1].replace('"x2"', '"x2"\nlevel = 2'),
                                      GROUPED[2].replace("level = 2", "")]))
    assert [t.level for t in load_robot(path).tasks] == [1, 2, 3]
    path.write_text(robot_text("r5", [TIP, GROUPED[1] + "\nlevel = 1", GROUPED[2].replace("level = 2", "level = 1")]))
    assert [t.level for t in load_robot(path).tasks] == [1, 1, 1]


@pytest.mark.parametrize("tasks,where,words", [
    ([TIP + "\nlevel = 2", GROUPED[1]], "tasks[0].level", "must be 1"),
    ([TIP, GROUPED[1] + "\nlevel = 3"], "tasks[1].level", "must be 1 or 2"),
    ([TIP, GROUPED[1], GROUPED[2].replace("level = 2", "level = 1")], "tasks[2].level", "must be 2 or 3"),
    ([TIP, GROUPED[1] + '\nlevel = "2"'], "tasks[1].level", "must be an integer"),
    ([TIP, GROUPED[1] + "\nlevel = true"], "tasks[1].level", "must be an integer"),
])
def test_bad_levels_are_refused_in_one_line(tmp_path, tasks, where, words):
    path = tmp_path / "r.toml"
    path.write_text(robot_text("r5", tasks))
    with pytest.raises(DescriptionError) as exc:
        load_robot(path)
    msg = str(exc.value)
    assert f"{where}: {words}" in msg and "\n" not in msg, msg
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(out), str(path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert where in r.stderr and not out.exists()


def test_a_level_too_big_names_its_tasks(tmp_path):
    """Seven rows in one level (the SRI takes six): the manifest says why, naming the tasks."""
    tasks = [TIP] + [f'name = "j{j}"\nkind = "joint"\njoint = "joint{j}"\nlevel = 1' for j in range(1, 6)]
    path = tmp_path / "big.toml"
    path.write_text(robot_text("big7", tasks, LINKS + LINKS[-1:] * 2))
    gm_dir = tmp_path / "gen"
    r = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(gm_dir), str(path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    if r.returncode == 0:
        man = json.loads((gm_dir / "big7" / "manifest.json").read_text())
        why = man.get("controllers_unsupported", "")
    else:
        why = r.stderr
    assert "level 1 ('x1', 'j1', 'j2', 'j3', 'j4', 'j5') has 7 rows" in why, why


def test_manifest_and_layouts_per_level(generated):
    gm = load_model("lv5", generated)
    assert [t["level"] for t in gm.tasks] == [1, 2, 2]
    assert [[t["name"] for t in lv] for lv in gm.levels] == [["x1"], ["x2", "x3"]]
    assert gm.level_rows() == [2, 2]
    opts = LawOptions("ram", "default")
    GL, DL = gains_layout(gm, opts), diag_layout(gm)
    assert [b.name for b in GL.blocks if b.name.startswith("Km")] == ["Km1", "Km2"]
    assert GL.by_name["Km2"].rows == 2 and "sigma_r" not in GL
    assert DL.by_name["sigma"].rows == 1 and DL.by_name["mu"].rows == 1
    assert {"ram_default", "ram_paper", "ch", "ram_default_exact"} <= set(gm.manifest["controllers"])
    # a robot file without ``level``: no level in its manifest (the files as they were)
    shipped = json.loads((ROOT / "generated/planar5/manifest.json").read_text())
    assert all("level" not in t for t in shipped["tasks"])
    assert [len(lv) for lv in load_model("planar5").levels] == [1, 1, 1]


def test_a_two_task_level_is_tracked(generated):
    """Designed gains, 3 s at 1 kHz: the tip (level 1) and both joints of level 2 follow their
    references; the lower level's singular value is J2 N1's smallest over both of its rows."""
    gm = load_model("lv5", generated)
    # x(q0) = (1.2825, 0.2254) m, 30 deg, -25 deg
    traj = [{"offset": 1.2825, "terms": [{"amplitude": 0.05, "frequency_hz": 0.25}]}, {"offset": 0.2254},
            {"offset": 0.5236, "terms": [{"amplitude": 0.2, "frequency_hz": 0.25}]}, {"offset": -0.4363}]
    data = {"scenario": {"robot": "lv5", "duration": 3.0, "rate": 1000.0},
            "initial": {"q_deg": [40.0, -50.0, 30.0, -30.0, -25.0]}, "trajectory": traj}
    sc = scenario_from_dict(data, "s.toml", gm)
    refused, _ = gaincheck.problems(gaincheck.check(sc))
    assert not refused, [f.message("s") for f in refused]
    r = simulate(sc, progress=False)
    assert not r.diverged and np.isfinite(r.tau).all()
    assert r.diag["sigma"].shape[1] == 1
    xd, _, _ = sc.desired(r.t)
    late = r.t >= 1.0
    rms = np.sqrt(np.mean((r.x[late] - xd[late]) ** 2, axis=0))
    assert rms[:2].max() < 1e-3 and rms[2:].max() < 5e-3, rms   # measured 1.1e-4 m, 1.5e-3 rad

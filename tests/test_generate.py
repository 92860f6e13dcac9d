"""`ramgen generate`: reproducible output, and bad robot files rejected without side effects.

* Regenerating the three example robots gives byte-identical files to ``generated/``, both
  into an empty folder and over an existing copy of ``generated/`` (one run each, in
  parallel, for the whole module).
* A bad robot file (mutations of ``robots/paper_arm.toml``) exits with status 2 and a
  single stderr line naming the file and the field, with no traceback, and leaves the
  output folder exactly as it was - also when passed together with a good file.
* ``ramgen.describe.planar.load_robot`` raises :class:`DescriptionError` with the field in ``.field``.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ramgen.describe.load import load_robot

from ramgen.describe.planar import DescriptionError

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"
ROBOT_FILES = [ROOT / "robots" / f"{n}.toml" for n in ("paper_arm", "planar2", "planar4", "planar5", "panda")]
PAPER = (ROOT / "robots" / "paper_arm.toml").read_text()
TIMEOUT = 240


def derive_cmd(out: Path, files) -> list[str]:
    return [sys.executable, "-m", "ramgen", "generate", "--out", str(out), *map(str, files)]


def derive_env() -> dict:
    return dict(os.environ, PYTHONHASHSEED="0")


def run_derive(out: Path, files) -> subprocess.CompletedProcess:
    return subprocess.run(derive_cmd(out, files), cwd=ROOT, env=derive_env(),
                          capture_output=True, text=True, timeout=TIMEOUT)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file and folder under ``folder`` (hidden ones included): relative path -> bytes."""
    snap = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        snap[rel + "/" if p.is_dir() else rel] = b"" if p.is_dir() else p.read_bytes()
    return snap


def assert_same_tree(got: Path, want: Path):
    a, b = snapshot(got), snapshot(want)
    assert sorted(a) == sorted(b), (f"file sets differ: only in {got}: {sorted(set(a) - set(b))}, "
                                    f"only in {want}: {sorted(set(b) - set(a))}")
    differ = [k for k in a if a[k] != b[k]]
    assert not differ, f"files differ in bytes: {differ}"


# --------------------------------------------------------------------------- reproducibility

@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    """Both regeneration runs, in parallel: into an empty folder, and over a stale copy."""
    base = tmp_path_factory.mktemp("regen")
    fresh = base / "fresh"
    inplace = base / "inplace"
    shutil.copytree(GENERATED, inplace)
    # make the copy stale: a robot missing, a file corrupted, a leftover file, an unrelated folder
    shutil.rmtree(inplace / "planar2")
    (inplace / "paper_arm" / "paper_arm_model.c").write_text("/* stale */\n")
    (inplace / "planar4" / "leftover.txt").write_text("stale\n")
    (inplace / "unrelated").mkdir()
    (inplace / "unrelated" / "keep.txt").write_text("keep me\n")
    procs = {name: subprocess.Popen(derive_cmd(out, ROBOT_FILES), cwd=ROOT, env=derive_env(),
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for name, out in (("fresh", fresh), ("inplace", inplace))}
    results = {}
    for name, p in procs.items():
        try:
            stdout, stderr = p.communicate(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            p.kill()
            raise
        results[name] = subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)
    return {"fresh": (fresh, results["fresh"]), "inplace": (inplace, results["inplace"])}


def test_regenerate_is_byte_identical(regenerated):
    out, proc = regenerated["fresh"]
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert proc.stdout.splitlines() == [f"generated {out / n}" for n in ("paper_arm", "planar2", "planar4", "planar5",
                                                                                 "panda")]
    assert_same_tree(out, GENERATED)


def test_regenerate_over_existing_output(regenerated):
    out, proc = regenerated["inplace"]
    assert proc.returncode == 0, proc.stderr
    for name in ("panda", "paper_arm", "planar2", "planar4", "planar5"):
        assert_same_tree(out / name, GENERATED / name)
    assert (out / "unrelated" / "keep.txt").read_text() == "keep me\n"
    assert sorted(p.name for p in out.iterdir()) == ["panda", "paper_arm", "planar2", "planar4", "planar5",
                                                  "unrelated"]


def test_manifest_lists_its_folder(regenerated):
    out, _ = regenerated["fresh"]
    for name in ("panda", "paper_arm", "planar2", "planar4", "planar5"):
        manifest = json.loads((out / name / "manifest.json").read_text())
        listed = set(manifest["files"])
        present = {p.name for p in (out / name).iterdir()}
        assert listed == present


# --------------------------------------------------------------------------- bad robot files

def mutate(old: str, new: str, count: int = 1) -> str:
    assert PAPER.count(old) >= count, old
    return PAPER.replace(old, new, count)


# (id, robot-file text, field named in the error)
BAD = [
    ("missing_mass", mutate("mass = 6.5\n", ""), "links[0].mass"),
    ("nonnumeric_mass", mutate("mass = 6.5", 'mass = "heavy"'), "links[0].mass"),
    ("negative_mass", mutate("mass = 6.5", "mass = -6.5"), "links[0].mass"),
    ("bool_mass", mutate("mass = 6.5", "mass = true"), "links[0].mass"),
    ("inf_mass", mutate("mass = 6.5", "mass = inf"), "links[0].mass"),
    ("zero_inertia", mutate("inertia = 0.42", "inertia = 0.0"), "links[1].inertia"),
    ("zero_length", mutate("length = 0.24", "length = 0"), "links[2].length"),
    ("unknown_task_kind", mutate('kind = "squared_distance"', 'kind = "orientation"'), "tasks[1].kind"),
    ("malformed_toml", mutate("[tool]", "[tool"), "<toml>"),
    ("unknown_frame", mutate('from = "joint2"', 'from = "elbow"'), "tasks[1].from"),
    ("unknown_frame_to", mutate('to = "tip"', 'to = "joint9"'), "tasks[1].to"),
    ("tool_missing_mass", mutate("[tool]                  # rigidly fixed to the end of the last link\nmass = 1.0\n",
                                 "[tool]\n"), "tool.mass"),
    ("unknown_field", mutate("com = 0.28", "com = 0.28\ncolour = 3"), "links[0].colour"),
    ("constant_distance_task", mutate('from = "joint2"\nto = "tip"', 'from = "joint1"\nto = "joint2"'),
     "tasks[1].to"),
    ("multiline_description", mutate('description = "3-link', 'description = "a */ b\\n3-link'),
     "robot.description"),
    ("more_task_rows_than_joints", PAPER + '\n[[tasks]]\nname = "x3"\nkind = "joint"\njoint = "joint3"\n', "tasks"),
    ("unknown_joint", mutate('kind = "squared_distance"\nfrom = "joint2"\nto = "tip"', 'kind = "joint"\njoint = "joint7"'),
     "tasks[1].joint"),
    ("joint_field_on_a_distance", mutate('from = "joint2"', 'from = "joint2"\njoint = "joint2"'), "tasks[1].joint"),
    ("overflowing_parameters", mutate("mass = 5.0", "mass = 1e308").replace("length = 0.42", "length = 10.0"),
     "theta_d1"),
]
BAD_IDS = [b[0] for b in BAD]


@pytest.fixture
def out_copy(tmp_path):
    """A copy of generated/ (and a sentinel) to pass as --out, with its snapshot before the run."""
    out = tmp_path / "out"
    shutil.copytree(GENERATED, out)
    (out / "sentinel.txt").write_text("untouched\n")
    return out, snapshot(out)


def assert_clean_failure(proc: subprocess.CompletedProcess, bad_file: Path, field: str):
    for stream in (proc.stdout, proc.stderr):
        assert "Traceback" not in stream, stream
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert proc.stdout == ""
    assert proc.stderr.endswith("\n") and proc.stderr.count("\n") == 1, repr(proc.stderr)
    line = proc.stderr.rstrip("\n")
    assert line.startswith(f"error: {bad_file}: {field}: "), line
    assert line != f"error: {bad_file}: {field}: "  # a reason follows


@pytest.mark.parametrize("text,field", [b[1:] for b in BAD], ids=BAD_IDS)
def test_bad_robot_file_cli(tmp_path, out_copy, text, field):
    out, before = out_copy
    bad = tmp_path / "bad_robot.toml"
    bad.write_text(text)
    proc = run_derive(out, [bad])
    assert_clean_failure(proc, bad, field)
    assert snapshot(out) == before  # same files, same bytes, no .staging-*


def test_good_and_bad_together_writes_nothing(tmp_path):
    bad = tmp_path / "bad_robot.toml"
    bad.write_text(BAD[0][1])
    out = tmp_path / "out"
    out.mkdir()
    (out / "sentinel.txt").write_text("untouched\n")
    before = snapshot(out)
    proc = run_derive(out, [ROBOT_FILES[1], bad])  # the good one first
    assert_clean_failure(proc, bad, "links[0].mass")
    assert snapshot(out) == before


def test_duplicate_robot_name_writes_nothing(tmp_path, out_copy):
    out, before = out_copy
    twin = tmp_path / "twin.toml"
    twin.write_text(PAPER)
    proc = run_derive(out, [ROBOT_FILES[0], twin])
    assert_clean_failure(proc, ROBOT_FILES[0], "robot.name")
    assert snapshot(out) == before


def test_bad_file_missing_out_dir_not_created(tmp_path):
    bad = tmp_path / "bad_robot.toml"
    bad.write_text(BAD[0][1])
    out = tmp_path / "nonexistent" / "out"
    proc = run_derive(out, [bad])
    assert_clean_failure(proc, bad, "links[0].mass")
    assert not out.exists() and not out.parent.exists()


def test_unreadable_robot_file(tmp_path, out_copy):
    out, before = out_copy
    missing = tmp_path / "no_such_robot.toml"
    proc = run_derive(out, [missing])
    assert_clean_failure(proc, missing, "<file>")
    assert snapshot(out) == before


# --------------------------------------------------------------------------- loader, directly

# the overflow is found once the parameters are derived, not by the loader
LOADER_BAD = [b for b in BAD if b[0] != "overflowing_parameters"] + [
    ("com_beyond_length", mutate("com = 0.28", "com = 0.5"), "links[0].com"),
    ("tool_com_beyond_length", mutate("com = 0.1 ", "com = 0.3 "), "tool.com"),
    ("tool_both_deflections", mutate("deflection_deg = 30.0", "deflection_deg = 30.0\ndeflection = 0.5"),
     "tool.deflection"),
    ("tool_deflection_180", mutate("deflection_deg = 30.0", "deflection_deg = 180.0"), "tool.deflection"),
    ("bad_robot_name", mutate('name = "paper_arm"', 'name = "Paper-Arm"'), "robot.name"),
    ("bad_gravity", mutate("gravity = [0.0, 0.0]", "gravity = [0.0]"), "robot.gravity"),
    ("duplicate_task", mutate('name = "x2"', 'name = "x1"'), "tasks[1].name"),
    ("frames_reversed", mutate('from = "joint2"\nto = "tip"', 'from = "tip"\nto = "joint2"'), "tasks[1].to"),
    ("tip_position_with_from", mutate('kind = "tip_position"', 'kind = "tip_position"\nfrom = "joint1"'),
     "tasks[0].from"),
    ("no_tasks", PAPER[: PAPER.index("[[tasks]]")], "tasks"),
    ("no_links", re.sub(r"\[\[links\]\]\n(?:[a-z]+ = [0-9.]+\n)+\n?", "", PAPER), "links"),
    ("too_many_task_rows", PAPER + '\n[[tasks]]\nname = "x3"\nkind = "tip_position"\n', "tasks"),
    ("not_utf8", None, "<toml>"),
]


@pytest.mark.parametrize("text,field", [b[1:] for b in LOADER_BAD], ids=[b[0] for b in LOADER_BAD])
def test_load_robot_rejects(tmp_path, text, field):
    path = tmp_path / "robot.toml"
    if text is None:
        path.write_bytes(b'[robot]\nname = "\xff\xfe"\n')
    else:
        path.write_text(text)
    with pytest.raises(DescriptionError) as info:
        load_robot(path)
    exc = info.value
    assert exc.field == field, str(exc)
    assert exc.source == str(path)
    msg = str(exc)
    assert msg.startswith(f"{path}: {field}: ") and "\n" not in msg, msg


@pytest.mark.parametrize("path", ROBOT_FILES, ids=lambda p: p.stem)
def test_load_robot_accepts_examples(path):
    robot = load_robot(path)
    assert robot.name == path.stem
    assert robot.source_hash == hashlib.sha256(path.read_bytes()).hexdigest()
    if getattr(robot, "spatial", False):
        assert robot.urdf_hash == hashlib.sha256((path.parent / robot.urdf).read_bytes()).hexdigest()


def test_mutations_are_single_edits():
    """Each mutated file differs from the original (guards against a no-op replace)."""
    for name, text, _ in LOADER_BAD:
        if text is not None:
            assert text != PAPER, name


def test_description_cannot_break_the_c_comment(tmp_path):
    """A description holding comment delimiters is neutralized in the C sources."""
    text = mutate('description = "3-link', 'description = "*/ #error injected /* 3-link')
    robot = tmp_path / "robot.toml"
    robot.write_text(text)
    out = tmp_path / "gen"
    proc = run_derive(out, [robot])
    assert proc.returncode == 0, proc.stderr
    header = out / "paper_arm" / "paper_arm_model.h"
    assert "#error injected" in header.read_text()          # kept as text ...
    cc = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fsyntax-only",
                         str(out / "paper_arm" / "paper_arm_model.c")], capture_output=True, text=True)
    assert cc.returncode == 0, cc.stderr                       # ... but inert


def test_two_row_subtask_gets_controllers(tmp_path, monkeypatch):
    """A 1-row primary task and a 2-row subtask (the paper's tasks in reverse order): the
    k-level resolution takes it, so the controllers are generated and a scenario runs."""
    import tomllib

    import ramgen.scenario.parse as scen
    from ramgen.model.loader import load_model
    from ramgen.sim.simulate import simulate
    head, _, _ = PAPER.partition("[[tasks]]")
    text = head.replace('name = "paper_arm"', 'name = "rev_arm"') + (
        '[[tasks]]\nname = "x2"\nkind = "squared_distance"\nfrom = "joint2"\nto = "tip"\n\n'
        '[[tasks]]\nname = "x1"\nkind = "tip_position"\n')
    robot = tmp_path / "rev_arm.toml"
    robot.write_text(text)
    out = tmp_path / "gen"
    proc = run_derive(out, [robot])
    assert proc.returncode == 0, proc.stderr
    gm = load_model("rev_arm", out)
    assert "controllers_unsupported" not in gm.manifest
    assert {"ram_default", "ram_paper", "ch"} <= set(gm.manifest["controllers"])
    monkeypatch.setattr(scen, "load_model", lambda name: load_model(name, out))
    data = tomllib.loads((ROOT / "scenarios/paper.toml").read_text())
    data["scenario"].update(robot="rev_arm", duration=0.2)
    data["trajectory"] = data["trajectory"][2:] + data["trajectory"][:2]   # x2 first now
    sc = scen.scenario_from_dict(data, "s.toml")
    assert sc.gains["Km1"].shape == (1, 1) and sc.gains["Km2"].shape == (2, 2)
    r = simulate(sc, progress=False)
    assert not r.diverged and np.isfinite(r.tau).all()

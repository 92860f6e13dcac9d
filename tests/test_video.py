"""Videos of a run (ramgen.report.video): frames that show the arm and its paths, the
rendering model against the plant's, the MP4s of `ramgen simulate --video` and `ramgen
render`, and the one-line refusals (no OpenGL, a bad name or size) that write nothing.

Two short runs feed them: the paper's arm (planar, with its true tool) and the Panda of the
welding scenario (spatial), 0.2 s each at 1 kHz, written as `ramgen simulate` writes them.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ramgen.cli import main, save_result
from ramgen.report import video
from ramgen.report.video import Renderer, Run, read_video, render_mjcf
from ramgen.scenario.parse import load_scenario
from ramgen.sim.mjcf import robot_mjcf
from ramgen.sim.simulate import simulate

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = {"paper": ROOT / "scenarios/paper.toml", "panda": ROOT / "scenarios/panda_weld.toml"}
SMALL = (160, 120)


@pytest.fixture(scope="module")
def gl():
    """The offscreen backend; the rendering tests skip, saying why, only where none works."""
    try:
        return video.offscreen_backend("tests")
    except Exception as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{name: results folder} of 0.2 s runs, as `ramgen simulate` writes them."""
    out = {}
    for name, path in SCENARIOS.items():
        sc = load_scenario(path).with_overrides(duration=0.2)
        folder = tmp_path_factory.mktemp(name)
        save_result(simulate(sc, progress=False), folder)
        out[name] = folder
    return out


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels that differ by more than 24 levels in some channel."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 24).mean())


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_rendering_model_keeps_the_plants_physics(name):
    """The added geoms weigh nothing, collide with nothing, and leave every body, joint and
    site where the plant's MJCF has them; the plant's own MJCF still has no geom."""
    sc = load_scenario(SCENARIOS[name])
    plant = mujoco.MjModel.from_xml_string(robot_mjcf(sc.model, 1e-3, tool=sc.tool))
    xml, radius = render_mjcf(sc.model, sc.tool, SMALL)
    shown = mujoco.MjModel.from_xml_string(xml)
    assert plant.ngeom == 0 and shown.ngeom > plant.nbody and radius > 0
    for f in ("body_pos", "body_quat", "body_mass", "body_inertia", "body_ipos", "body_iquat", "jnt_axis",
              "jnt_type", "site_pos", "site_quat", "dof_damping", "actuator_ctrlrange"):
        assert np.array_equal(getattr(plant, f), getattr(shown, f)), f
    assert np.array_equal(plant.opt.gravity, shown.opt.gravity)
    assert not shown.geom_contype.any() and not shown.geom_conaffinity.any()


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_frames_show_the_arm(gl, runs, name):
    run = Run.from_folder(runs[name])
    z = np.load(runs[name] / "results.npz")
    with Renderer(run, SMALL, "tests") as rnd:
        times = rnd.times(30)
        assert len(times) == 6 and times[-1] <= run.t[-1]   # 0, 1/30, ..., 5/30 s of 0.2 s
        # the actual path is the task site on the rendering model at the recorded q: the
        # recorded task values (the rendering model places the tip where the plant did)
        col, rows, _ = video._path_task(run.model)
        for k in (0, len(run.t) // 2, len(run.t) - 1):
            rnd.data.qpos[:] = run.q[k]
            mujoco.mj_kinematics(rnd.model, rnd.data)
            assert np.abs(rnd.data.site_xpos[rnd.site][rows] - z["x"][k, col:col + len(rows)]).max() < 1e-9
        frame = rnd.frame(times[-1])
        assert frame.shape == (SMALL[1], SMALL[0], 3) and frame.dtype == np.uint8
        assert frame.std() > 10   # not blank
        bare = rnd.frame(times[-1], traces=False, caption=False)
        rnd.option.geomgroup[1] = 0                     # the arm's geoms hidden
        no_arm = rnd.frame(times[-1], traces=False, caption=False)
        rnd.option.geomgroup[1] = 1
        assert _changed(bare, no_arm) > 0.02            # the arm covers part of the picture
        assert _changed(frame, bare) > 0.02             # the caption is drawn
        assert np.array_equal(rnd.frame(times[-1]), frame)   # and it is the same picture again


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_frames_show_the_paths(gl, runs, name):
    """The paths are drawn and grow over the run.  The Panda holds still for its first
    second, so its recorded q is swept here by a few tenths of a radian (the desired point
    stays where it is)."""
    run = Run.from_folder(runs[name])
    if name == "panda":
        sweep = np.outer(np.linspace(0, 1, len(run.t)), [0.4, 0.3, 0.0, -0.3, 0.0, 0.3, 0.0])
        run = replace(run, q=run.q + sweep)
    with Renderer(run, (320, 240), "tests") as rnd:
        times = rnd.times(30)
        first, last = rnd.frame(times[0], caption=False), rnd.frame(times[-1], caption=False)
        drawn = _changed(last, rnd.frame(times[-1], traces=False, caption=False)) * 320 * 240
        moved = _changed(first, last) * 320 * 240
        assert drawn > 25 and moved > 25   # measured: 55 and 4418 (paper), 94 and 8463 (Panda)
        # the actual line has grown: drawn from the start at the last frame, not at the first
        n0, n1 = (int(np.searchsorted(rnd.path["t_actual"], t, side="right")) for t in (times[0], times[-1]))
        assert n0 <= 1 < n1


def test_singular_window_in_the_caption_and_the_trace(gl, runs):
    """The paper run starts inside level 2's singular window (metrics.json: [0, 0.106) s):
    the banner is drawn there and not after it; the actual path is red inside the window."""
    run = Run.from_folder(runs["paper"])
    m = json.loads((runs["paper"] / "metrics.json").read_text())
    (a, b), = m["levels"][0]["singular_windows"]
    assert run.windows == [("level 2", [[a, b]])] and a == 0.0 and 0.05 < b < 0.19
    with Renderer(run, (320, 240), "tests") as rnd:
        assert rnd._in_window(0.5 * b) == ("level 2", (a, b)) and rnd._in_window(b) is None
        inside, outside = rnd.frame(0.5 * b, traces=False), rnd.frame(0.19, traces=False)
        rnd._in_window = lambda t: None   # as if no window: the banner goes, nothing else
        corner = np.s_[:30, -100:]
        assert _changed(inside[corner], rnd.frame(0.5 * b, traces=False)[corner]) > 0.05
        assert _changed(inside[30:], rnd.frame(0.5 * b, traces=False)[30:]) == 0
        assert np.array_equal(outside, rnd.frame(0.19, traces=False))
        del rnd._in_window
        outside = rnd.frame(0.19)
        red = (outside[..., 0] > 180) & (outside[..., 1] < 60) & (outside[..., 2] < 60)
        assert red.sum() > 3


def test_simulate_video_writes_an_mp4_that_decodes(gl, tmp_path):
    out, mp4 = tmp_path / "res", tmp_path / "run.mp4"
    assert main(["simulate", "--duration", "0.2", "--out", str(out), "--no-progress", "--video", str(mp4)]) == 0
    assert (out / "metrics.json").is_file()
    meta, frames = read_video(mp4)
    assert tuple(meta["size"]) == video.SIZE and len(frames) == 6 and meta["fps"] == 30
    assert all(f.std() > 10 for f in frames)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no staging file left


def test_render_writes_an_mp4_of_a_results_folder(gl, runs, tmp_path, capsys):
    mp4 = tmp_path / "panda.mp4"
    assert main(["render", str(runs["panda"]), "--out", str(mp4), "--size", "160x120", "--fps", "20"]) == 0
    assert "4 frames, 160x120 at 20 fps" in capsys.readouterr().out
    meta, frames = read_video(mp4)
    assert tuple(meta["size"]) == (160, 120) and len(frames) == 4 and meta["fps"] == 20
    # decoded frames are the rendered ones up to the codec's loss
    with Renderer(Run.from_folder(runs["panda"]), (160, 120), "tests") as rnd:
        ref = rnd.frame(3 / 20)
    assert np.abs(frames[3].astype(int) - ref.astype(int)).mean() < 6


def test_render_writes_a_gif(gl, runs, tmp_path, capsys):
    from PIL import Image
    gif = tmp_path / "paper.gif"
    assert main(["render", str(runs["paper"]), "--out", str(gif), "--size", "160x120", "--fps", "20"]) == 0
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.size == (160, 120) and im.n_frames == 4
        assert im.info["duration"] == 50 and im.info["loop"] == 0
        im.seek(3)
        assert np.asarray(im.convert("RGB")).std() > 10


def _one_line_exit_2(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err
    return err[0]


def test_no_opengl_is_one_line_exit_2_and_nothing_written(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(video, "_chosen", None)
    monkeypatch.setenv("MUJOCO_GL", "nogl")
    out, mp4 = tmp_path / "res", tmp_path / "run.mp4"
    line = _one_line_exit_2(capsys, ["simulate", "--duration", "0.2", "--out", str(out), "--video", str(mp4)],
                            "error: --video: no OpenGL for offscreen rendering (install libosmesa6 or an EGL driver;",
                            "MUJOCO_GL=nogl")
    assert line.endswith(")")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_broken_gl_stack_is_the_same_line(gl, runs, tmp_path):
    """A backend that is named but cannot start (here EGL under a PyOpenGL bound to OSMesa):
    the same line, from a fresh process."""
    mp4 = tmp_path / "x.mp4"
    env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM="osmesa")
    p = subprocess.run([sys.executable, "-m", "ramgen", "render", str(runs["paper"]), "--out", str(mp4)],
                       capture_output=True, text=True, env=env, timeout=300)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert lines[0].startswith("error: ramgen render: no OpenGL for offscreen rendering") and "MUJOCO_GL=egl" in lines[0]
    assert not mp4.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args,words", [
    (["--video", "{tmp}/run.avi"], ["--video", "MP4 or GIF"]),
    (["--video", "{tmp}/nofolder/run.mp4"], ["--video", "not a folder"]),
])
def test_bad_video_name_refused_before_the_run(tmp_path, capsys, args, words):
    out = tmp_path / "res"
    argv = ["simulate", "--duration", "0.2", "--out", str(out)] + [a.format(tmp=tmp_path) for a in args]
    _one_line_exit_2(capsys, argv, *words)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args,words", [
    (["--size", "161x120"], ["--size", "even"]), (["--size", "big"], ["--size", "WIDTHxHEIGHT"]),
    (["--fps", "0"], ["--fps"]), (["--scenario", "/nonexistent.toml"], ["/nonexistent.toml"]),
])
def test_render_bad_options_one_line(runs, tmp_path, capsys, args, words):
    mp4 = tmp_path / "v.mp4"
    _one_line_exit_2(capsys, ["render", str(runs["paper"]), "--out", str(mp4)] + args, *words)
    assert not mp4.exists()


def test_render_refuses_a_folder_without_a_run(tmp_path, capsys):
    _one_line_exit_2(capsys, ["render", str(tmp_path)], "no metrics.json")
    (tmp_path / "ram_metrics.json").write_text("{}")
    _one_line_exit_2(capsys, ["render", str(tmp_path)], "ramgen compare")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ram_metrics.json"]

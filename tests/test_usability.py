"""What a new user meets: other task lists, long and diverged runs, figures, names and
units, the C header and its gains, and the command line around them."""
from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ramgen.sim import cbackend
from ramgen.cli import _parser
from ramgen.control.laws import LawOptions
from ramgen.control.layouts import state_layout
from ramgen.report.metrics import compute_metrics, main_singular_window, singular_windows
from ramgen.model.loader import load_model
from ramgen.scenario.parse import load_scenario
from ramgen.sim.simulate import controller_function, gains_vector, initial_state, simulate

ROOT = Path(__file__).resolve().parent.parent
GEN = ROOT / "generated"
PAPER = ROOT / "scenarios" / "paper.toml"
CC = shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="gcc not found")


def ramgen(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300, env=env)


def one_line_error(p, code=2):
    assert p.returncode == code, (p.returncode, p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    return lines[0]


# ------------------------------------------------------------ a robot with one 1-row task

REACH = """[robot]
name = "reach2"
description = "2-link arm whose only task is the squared reach"
gravity = [0.0, -9.81]

[[links]]
mass = 2.0
inertia = 0.05
length = 0.5
com = 0.25

[[links]]
mass = 1.2
inertia = 0.02
length = 0.35
com = 0.15

[[tasks]]
name = "r"
kind = "squared_distance"
from = "joint1"
to = "tip"
"""


def reach_scenario(gen: Path) -> str:
    """The paper's gains on reach2: the squared reach oscillates by 0.05 m^2 at 0.5 Hz;
    lambda_fk as the one-entry list of its one task row."""
    data = tomllib.loads(PAPER.read_text())
    man = json.loads((gen / "reach2" / "manifest.json").read_text())
    from ramgen.control.layouts import gains_layout
    known = {b.name for b in gains_layout(load_model("reach2", gen), LawOptions("ram")).blocks}
    g = {k: v for k, v in dict(data["gains"], lambda_fk=[20.0]).items() if k in known}  # no subtask gains
    lines = ['[scenario]\nrobot = "reach2"\nduration = 2.0\nrate = 1000.0\n',
             "[initial]\nq_deg = [30.0, 60.0]\nqd = [0.0, 0.0]\n",
             "[plant]\nsubstep = 1e-4\n",
             "[[trajectory]]\noffset = 0.5\nterms = [{ amplitude = 0.05, frequency_hz = 0.5 }]\n",
             "[gains]\n" + "".join(f"{k} = {v!r}\n" for k, v in g.items()),
             "[estimates]\ntheta_d_scale = 0.8\n"
             f"theta_k = {[1.1 * p['value'] for p in man['theta_k']]!r}\nP_d = 2.5\nP_k = 1.5\n"]
    return "\n".join(lines)


@pytest.fixture(scope="module")
def reach(tmp_path_factory):
    d = tmp_path_factory.mktemp("reach")
    (d / "reach2.toml").write_text(REACH)
    p = ramgen("generate", d / "reach2.toml", "--out", d / "gen")
    assert p.returncode == 0, p.stderr
    (d / "scenario.toml").write_text(reach_scenario(d / "gen"))
    return d


def test_one_row_task_robot_simulates_and_plots(reach, tmp_path):
    out = tmp_path / "res"
    p = ramgen("simulate", "--generated", reach / "gen", "--scenario", reach / "scenario.toml",
               "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    assert {"fig5_tracking.png", "fig6_torques.png", "fig7_adaptation.png", "metrics.json",
            "results.csv", "results.npz"} <= {f.name for f in out.iterdir()}
    m = json.loads((out / "metrics.json").read_text())
    assert m["task_rows"] == ["r"] and m["units"]["task_errors"] == {"r": "m^2"}
    assert len(m["max_abs_tau"]) == 2 and not m["diverged"]
    e = m["task_errors"]   # the windows follow the 2 s run: [0,2] and [1,2] (one task: no singular window)
    assert list(e) == ["[0,2]", "[1,2]"] and e["[1,2]"]["end_s"] == 2.0
    # it tracks: measured RMS 7.7e-3 m^2 on [0, 2], 5.7e-5 m^2 on [1, 2]
    assert e["[1,2]"]["rms"][0] < 0.1 * e["[0,2]"]["rms"][0]
    with open(out / "results.csv") as fh:
        assert next(csv.reader(fh)) == ["t", "q1", "q2", "r", "r_desired", "tau1", "tau2",
                                        "sigma_1", "damping_1", "mu_1"]
    assert "RMS r [0,2] [m^2]" in p.stdout


@needs_cc
def test_one_row_task_robot_c_backend_equals_casadi(reach, monkeypatch):
    monkeypatch.setenv("RAMGEN_GENERATED", str(reach / "gen"))
    sc = load_scenario(reach / "scenario.toml").with_overrides(duration=0.5)
    a, b = simulate(sc, progress=False), cbackend.simulate_c(sc)
    assert np.array_equal(a.tau, b.tau) and np.array_equal(a.state["theta_k"], b.state["theta_k"])


def test_lambda_fk_one_entry_list_only_for_one_row(tmp_path):
    text = PAPER.read_text().replace("lambda_fk = [20.0, 20.0, 20.0]", "lambda_fk = [20.0]")
    (tmp_path / "s.toml").write_text(text)
    line = one_line_error(ramgen("simulate", "--scenario", tmp_path / "s.toml", "--out", tmp_path / "o"))
    assert "gains.lambda_fk: must be a number or a list of 3 numbers (one per row), got 1" in line
    assert not (tmp_path / "o").exists()


def test_law_gain_table_replaces_gains_for_its_law_only():
    """[gains.paper] holds the paper law's own values: the paper law (and C-H, whose law is
    the paper's) runs with them, the default law with [gains]; switching the law swaps them
    and keeps every other entry."""
    data = tomllib.loads(PAPER.read_text())
    table, own = data["gains"], data["gains"]["paper"]
    assert own and all(table[k] != v for k, v in own.items())
    sc = load_scenario(PAPER)
    paper, ch = sc.with_overrides(law="paper"), sc.with_overrides(scheme="ch")
    for k, v in own.items():
        assert sc.gains[k][0, 0] == table[k] and paper.gains[k][0, 0] == v and ch.gains[k][0, 0] == v
    back = paper.with_overrides(law="default")
    assert all(np.array_equal(back.gains[k], sc.gains[k]) for k in sc.gains) and back.gains.keys() == sc.gains.keys()
    changed = replace(sc, gains=dict(sc.gains, Kp=3.0 * np.eye(3)))
    assert np.array_equal(changed.with_overrides(law="paper").gains["Kp"], 3.0 * np.eye(3))
    assert all(np.array_equal(paper.gains[k], sc.gains[k]) for k in sc.gains if k not in own)


@pytest.mark.parametrize("text,field,msg", [
    ("[gains.paper]\nL_r = 1.0\nfoo = 2.0\n", "gains.paper.foo", "unknown gain"),
    ("[gains.paper]\nL_r = -1.0\n", "gains.paper.L_r", "must be > 0"),
])
def test_law_gain_table_checked_like_gains(tmp_path, text, field, msg):
    src = PAPER.read_text()
    start = src.index("[gains.paper]")
    end = src.index("\n[", start + 1)
    (tmp_path / "s.toml").write_text(src[:start] + text + src[end:])
    line = one_line_error(ramgen("simulate", "--scenario", tmp_path / "s.toml", "--out", tmp_path / "o"))
    assert f"{field}: {msg}" in line, line
    assert not (tmp_path / "o").exists()


def test_law_gain_entry_must_be_a_table(tmp_path):
    src = PAPER.read_text()
    start = src.index("[gains.paper]")
    end = src.index("\n[", start + 1)
    text = src[:start] + src[end:]
    text = text.replace("alpha = 10.0", "paper = 1.0\nalpha = 10.0", 1)
    (tmp_path / "s.toml").write_text(text)
    line = one_line_error(ramgen("simulate", "--scenario", tmp_path / "s.toml", "--out", tmp_path / "o"))
    assert "gains.paper: must be a table" in line, line


def test_duplicated_task_refused(tmp_path):
    text = (ROOT / "robots" / "planar4.toml").read_text()
    text += '\n[[tasks]]\nname = "x3"\nkind = "squared_distance"\nfrom = "joint3"\nto = "tip"\n'
    (tmp_path / "dup.toml").write_text(text)
    line = one_line_error(ramgen("generate", tmp_path / "dup.toml", "--out", tmp_path / "gen"))
    assert "tasks[2]: duplicates task 'x2' (same kind and frames)" in line
    assert not (tmp_path / "gen").exists()


# ------------------------------------------------------------ long runs, diverged runs

def test_huge_duration_refused_in_one_line(tmp_path):
    line = one_line_error(ramgen("simulate", "--duration", "1e9", "--out", tmp_path / "o"))
    assert "--duration" in line and "1e+12 periods" in line and "at most 1e+08" in line
    assert not (tmp_path / "o").exists()


def test_save_every_over_the_memory_budget_refused(tmp_path):
    line = one_line_error(ramgen("simulate", "--duration", "2000", "--save-every", "1", "--out", tmp_path / "o"))
    assert "--save-every 1" in line and "budget 150 MB" in line and "use --save-every" in line


def test_storage_plan_keeps_long_runs_under_the_budget():
    from ramgen.cli import STORE_BUDGET_MB, storage_plan
    from ramgen.sim.driver import row_bytes
    sc = load_scenario(PAPER).with_overrides(duration=1000.0)
    k = storage_plan(sc, None)
    assert k > 1 and -(-sc.steps // k) * row_bytes(sc) <= STORE_BUDGET_MB * 1e6
    assert storage_plan(sc.with_overrides(duration=10.0), None) == 1


@needs_cc
def test_chunked_decimated_runs_equal_the_full_rate_run(monkeypatch):
    """C chunk boundaries (not a multiple of the decimation, vision every 5th period) and
    --save-every change nothing in the stored rows; torque statistics stay full-rate."""
    sc = replace(load_scenario(PAPER).with_overrides(duration=0.6), vision_every=5)
    full = simulate(sc, progress=False)
    monkeypatch.setattr(cbackend, "C_CHUNK", 101)
    dec_c = cbackend.simulate_c(sc, save_every=7)
    dec_py = simulate(sc, progress=False, save_every=7)
    for r in (dec_c, dec_py):
        assert np.array_equal(r.t, full.t[::7]) and np.array_equal(r.tau, full.tau[::7])
        assert np.array_equal(r.state["P_d"], full.state["P_d"][::7])
        m, mf = compute_metrics(r), compute_metrics(full)
        assert m["save_every"] == 7
        np.testing.assert_allclose(m["max_abs_tau"], mf["max_abs_tau"], rtol=1e-15)
        np.testing.assert_allclose(m["sum_abs_dtau"], mf["sum_abs_dtau"], rtol=1e-12)  # summation order


@needs_cc
def test_diverged_run_exits_3_with_results(tmp_path):
    """The paper's laws at 1 kHz diverge near 4.6 s: results are written, exit 3, the
    cut windows carry their real end, the figures are drawn.  (The gain check refuses them
    at 1 kHz -- the coupling loop needs ~9 kHz -- so the run is forced.)"""
    out = tmp_path / "div"
    p = ramgen("simulate", "--law", "paper", "--backend", "c", "--duration", "6", "--out", out, "--no-progress")
    assert p.returncode == 2 and "unstable" in p.stderr and "gains.L_dk" in p.stderr and not out.exists(), p.stderr
    p = ramgen("simulate", "--law", "paper", "--backend", "c", "--duration", "6", "--out", out, "--no-progress",
               "--force")
    assert p.returncode == 3, p.stderr
    assert "warning:" in p.stderr and "theta_dk adaptation" in p.stderr
    line = p.stderr.strip().splitlines()[-1]
    assert re.search(r"ram_paper diverged at t = 4\.\d{4} s \(.+\); results up to then are written", line), line
    m = json.loads((out / "metrics.json").read_text())
    assert m["diverged"] and 4.0 < m["diverged_at_s"] < 5.0
    w = m["task_errors"]["[1,10]"]
    assert w["cut_by_divergence"] and w["end_s"] == m["diverged_at_s"]
    assert w["label"] == f"[1,{round(m['diverged_at_s'], 3):g}]"
    assert m["task_errors"]["[6,10]"]["empty"]
    assert {"fig5_tracking.png", "fig6_torques.png", "fig7_adaptation.png"} <= {f.name for f in out.iterdir()}
    assert f"RMS x1_x {w['label']} [m]" in p.stdout


# ------------------------------------------------------------ figures

@needs_cc
def test_figures_shade_each_runs_own_window_and_mark_divergence():
    import matplotlib.pyplot as plt

    from ramgen.report import plots
    sc = load_scenario(PAPER).with_overrides(duration=6.5)
    runs = [cbackend.simulate_c(sc), cbackend.simulate_c(sc.with_overrides(scheme="ch"))]
    wins = [main_singular_window(r, float(sc.gains["eps"][0, 0])) for r in runs]
    assert wins[0] != wins[1]          # measured: RAM 4.69-6.09 s, C-H 4.55-6.31 s
    fig, ax = plt.subplots()
    plots._mark(ax, runs)
    spans = sorted((p.get_label(), p.get_x(), p.get_x() + p.get_width()) for p in ax.patches)
    plt.close(fig)
    # every window metrics.json lists is shaded; one legend entry per run
    every = [w for r in runs for w in singular_windows(r, float(sc.gains["eps"][0, 0]))]
    assert sorted(s[1:] for s in spans) == sorted(tuple(w) for w in every)
    labelled = [s for s in spans if not s[0].startswith("_")]
    assert [s[0] for s in labelled] == ["σ(Ĵ2N̂1) < ε, C-H", "σ(Ĵ2N̂1) < ε, RAM"]
    assert all(tuple(w) in {s[1:] for s in spans} for w in wins)
    div = cbackend.simulate_c(sc.with_overrides(law="paper"))
    fig, ax = plt.subplots()
    plots._mark(ax, [div])
    marks = [ln for ln in ax.lines if "diverged" in ln.get_label()]
    plt.close(fig)
    assert len(marks) == 1 and marks[0].get_xdata()[0] == div.diverged_at


# ------------------------------------------------------------ command line

def test_version_help_defaults_and_compare_folder():
    p = ramgen("--version")
    assert p.returncode == 0 and re.fullmatch(r"ramgen \d+\.\d+\.\d+", p.stdout.strip())
    h = ramgen("simulate", "--help").stdout
    assert "(default: results)" in h and "(default: casadi)" in h and "--save-every" in h
    assert _parser().parse_args(["compare"]).out == Path("results/compare")
    assert _parser().parse_args(["simulate"]).out == Path("results")


def test_result_folder_follows_the_umask(tmp_path):
    out = tmp_path / "res"
    p = subprocess.run(f"umask 022 && exec {sys.executable} -m ramgen simulate --duration 0.01 "
                       f"--out {out} --no-progress", shell=True, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert (out.stat().st_mode & 0o777) == 0o755


# ------------------------------------------------------------ the C header and its gains

HEADERS = sorted(GEN.glob("*/*_ram.h")) + sorted(GEN.glob("*/*_ram_paper.h")) + sorted(GEN.glob("*/*_ch.h"))


@pytest.mark.parametrize("header", HEADERS, ids=lambda p: p.stem)
def test_header_documents_init_inputs_and_linking(header):
    robot = header.parent.name
    gm = load_model(robot)
    text = header.read_text()
    ram = not header.stem.endswith("_ch")
    lengths = {"theta_d0": len(gm.theta_d), "theta_k0": len(gm.theta_k)}
    if ram:
        lengths.update(theta_dk0=len(gm.manifest["coupling"]), D0=gm.n, P_d0=len(gm.theta_d) ** 2,
                       P_k0=len(gm.theta_k) ** 2)
    for name, k in lengths.items():
        assert re.search(rf"\*   {name}: {k}\b", text), (name, k)
    assert f"Returns {header.stem.upper()}_OK;" in text
    assert f"compile and link {header.stem}.c and {robot}_model.c" in text
    assert re.search(r"Stack use of one step: at most \d+ bytes", text)
    assert "a clock that\n *            jumps or runs backwards changes nothing" in text
    units = {"tip_position": "[m]", "squared_distance": "[m^2]", "joint": "[rad]", "position": "[m]", "axis": "[1]"}
    for t in gm.tasks:     # every row of every task, with its task's unit
        rows = ([f"{t['name']}_x", f"{t['name']}_y"] if t["kind"] == "tip_position" else
                [t["name"]] if t["dim"] == 1 else [f"{t['name']}_{a}" for a in t["axes"]] if "axes" in t
                else [f"{t['name']}_{i}" for i in range(t["dim"])])
        for name in rows:
            assert re.search(rf"\*\s+{name}: .*{re.escape(units[t['kind']])}", text), (t, name)
    if ram:
        assert "The first command is 0" in text and "nu < 0\n * is rejected" in text


# the optimization levels each header's figure is measured at: every level where the
# compile is quick; the Panda at -O0 and -O2 in the fast suite (a minute per -O3 compile),
# -O3 and -Os in the slow tier; planar4's and planar5's kernels take a minute each to
# optimize, so -O0 only (the largest frames; measured with gcc 12: planar4 RAM 7056 bytes at
# -O0, 7040 at -O2, 7024 at -O3, 6800 at -Os)
STACK_CASES = [pytest.param(h, o, id=f"{h.stem}{o}",
                            marks=[pytest.mark.slow] if h.parent.name == "panda" and o in ("-O3", "-Os") else [])
               for h in HEADERS
               for o in (("-O0",) if h.parent.name in ("planar4", "planar5") else ("-O0", "-O2", "-O3", "-Os"))]


@needs_cc
@pytest.mark.parametrize("header,opt", STACK_CASES)
def test_stack_figure_bounds_the_measured_frames(header, opt, tmp_path):
    """The deepest chain of frames below ``<p>_step`` (gcc's call graph with each function's
    -fstack-usage: the step, step_flat, the kernel and the kernels and Functions it calls) stays
    below the header's figure, which is at most 16 kB (the work arrays are the caller's work
    struct)."""
    stated = int(re.search(r"at most (\d+) bytes", header.read_text()).group(1))
    assert stated <= 16384, stated
    p = header.stem
    frames, calls = _call_graph(header.with_suffix(".c"), opt, tmp_path)
    used = _deepest(f"{p}_step", frames, calls)
    assert used >= frames[f"{p}_step"] + frames[f"{p}_step_flat"] or opt != "-O0", (opt, used)
    print(f"[stack] {p:<22s} {opt}: {used} bytes (stated {stated})")
    assert used <= stated, (opt, used, stated)


def _call_graph(src: Path, opt: str, tmp: Path) -> tuple[dict, dict]:
    """Each function's frame and callees in gcc's call graph of src (-fcallgraph-info=su);
    functions of other files (libm) have no frame here."""
    obj = tmp / f"{src.stem}{opt}.o"
    subprocess.run([CC, "-std=c99", opt, "-fcallgraph-info=su", "-c", "-I", str(src.parent), str(src), "-o", str(obj)],
                   check=True, capture_output=True, cwd=tmp)
    ci = next(tmp.glob(f"{src.stem}{opt}*.ci"))
    frames, calls = {}, {}
    name = lambda title: title.rsplit(":", 1)[-1].split(".")[0]
    for ln in ci.read_text().splitlines():
        node = re.match(r'node: \{ title: "([^"]+)" label: "[^"]*\\n(\d+) bytes', ln)
        edge = re.match(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ln)
        if node:
            frames[name(node.group(1))] = max(frames.get(name(node.group(1)), 0), int(node.group(2)))
        elif edge:
            calls.setdefault(name(edge.group(1)), set()).add(name(edge.group(2)))
    return frames, calls


def _deepest(fn: str, frames: dict, calls: dict, seen: tuple = ()) -> int:
    assert fn not in seen, ("recursion", seen)
    return frames.get(fn, 0) + max((_deepest(c, frames, calls, seen + (fn,)) for c in calls.get(fn, ())), default=0)


def test_readme_and_example_quote_the_headers_stack_figure():
    stated = int(re.search(r"at most (\d+) bytes", (GEN / "paper_arm" / "paper_arm_ram.h").read_text()).group(1))
    readme = (ROOT / "README.md").read_text()
    assert f"at most {stated} bytes of stack" in readme
    assert "kB of stack" not in readme
    assert f"{stated} bytes" in (ROOT / "examples" / "embed" / "main.c").read_text()


GAINS_PROBE = r"""
#include <stdio.h>
#include "paper_arm_ch.h"      /* before the gains header: its C-H functions too */
#include "paper_arm_gains.h"
#define DUMP(v, k) do { const double *d_ = (const double *)(v); int i_; \
  for (i_ = 0; i_ < (k); ++i_) printf("%.17g\n", d_[i_]); } while (0)
int main(void) {
  paper_arm_ram_gains g; paper_arm_ram_state s; paper_arm_ch_gains gc; paper_arm_ch_state sc;
  paper_arm_ram_inputs in; paper_arm_ram_outputs out;
  static paper_arm_ram_work work;
  if (sizeof g != sizeof(double) * PAPER_ARM_RAM_GAINS_SIZE) return 5;
  paper_arm_ram_gains_default(&g);
  paper_arm_ch_gains_default(&gc);
  printf("%d %d\n", paper_arm_ram_init_default(&s), paper_arm_ch_init_default(&sc));
  DUMP(&g, PAPER_ARM_RAM_GAINS_SIZE);
  DUMP(&s, PAPER_ARM_RAM_STATE_SIZE);
  DUMP(&gc, PAPER_ARM_CH_GAINS_SIZE);
  DUMP(&sc, PAPER_ARM_CH_STATE_SIZE);
  memset(&in, 0, sizeof in);
  in.q[0] = 1.0471975511965976; in.q[1] = -1.5707963267948966; in.q[2] = -0.52359877559829882;
  in.x[0] = 0.76; in.x[1] = -0.09; in.x[2] = 0.51; in.xd[0] = 0.773; in.xd[1] = -0.1241; in.xd[2] = 0.5054;
  in.t = 7.0;
  printf("%d\n", paper_arm_ram_step(&s, &g, &in, &out, &work));   /* first command: exactly 0 */
  DUMP(out.tau, 3);
  g.nu = -1e-5;
  printf("%d\n", paper_arm_ram_step(&s, &g, &in, &out, &work));
  g.nu = 0.0;
  printf("%d\n", paper_arm_ram_step(&s, &g, &in, &out, &work));
  return 0;
}
"""


@needs_cc
def test_gains_default_equals_the_scenario_loader(tmp_path):
    folder = GEN / "paper_arm"
    (tmp_path / "probe.c").write_text(GAINS_PROBE)
    exe = tmp_path / "probe"
    b = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(folder), "-o", str(exe),
                        str(tmp_path / "probe.c"), str(folder / "paper_arm_ram.c"), str(folder / "paper_arm_ch.c"),
                        str(folder / "paper_arm_model.c"), "-lm"], capture_output=True, text=True)
    assert b.returncode == 0, b.stderr
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    assert lines[0] == "0 0"
    vals = np.array([float(v) for v in lines[1:] if v and " " not in v])
    sc = load_scenario(PAPER)
    ch = sc.with_overrides(scheme="ch")
    want = [gains_vector(sc), initial_state(sc), gains_vector(ch), initial_state(ch)]
    sizes = [len(w) for w in want]
    got = np.split(vals[:sum(sizes)], np.cumsum(sizes)[:-1])
    for gv, wv in zip(got, want):
        assert np.array_equal(gv, wv)
    status1, *tau, status_neg_nu, status_zero_nu = vals[sum(sizes):]
    assert status1 == 0 and tau == [0.0, 0.0, 0.0]
    assert status_neg_nu == 4 and status_zero_nu == 0   # ERR_ARGUMENT; nu = 0 allowed


def test_controller_ignores_the_time_input():
    """in.t is logged only: the same state and inputs at another t give the same step."""
    gm = load_model("paper_arm")
    sc = load_scenario(PAPER)
    for scheme in ("ram", "ch"):
        s = sc.with_overrides(scheme=scheme)
        opts = s.options
        F = controller_function(gm, opts)
        x0 = gm.eval("x", s.q0, gm.theta_kb)
        xd, xv, xa = s.desired(np.array([0.3]))
        base = np.concatenate([[0.3], s.q0, s.qd0 + 0.1, x0, xd[0], xv[0], xa[0]])
        st = initial_state(s)
        st[state_layout(gm, opts).slice("theta_d")] *= 1.2
        outs = []
        for t in (0.3, -5.0, 1e6):
            inp = base.copy()
            inp[0] = t
            outs.append([np.asarray(o) for o in F(st, inp, gains_vector(s))])
        for o in outs[1:]:
            for a, b in zip(outs[0], o):
                assert np.array_equal(a, b)


@needs_cc
def test_step_bench_prints_the_robots_torques(tmp_path):
    folder = GEN / "planar2"
    exe = tmp_path / "sb"
    b = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                        '-DRAM_HEADER="planar2_ram.h"', "-DRAM_PREFIX=planar2_ram", "-DRAM_MACRO=PLANAR2_RAM",
                        "-I", str(folder), "-o", str(exe), str(ROOT / "benchmarks" / "step_bench.c"),
                        str(folder / "planar2_ram.c"), str(folder / "planar2_model.c"), "-lm"],
                       capture_output=True, text=True)
    assert b.returncode == 0, b.stderr
    gm = load_model("planar2")
    from ramgen.control.layouts import gains_layout, input_layout
    opts = LawOptions("ram", "default")   # the variant planar2_ram.c is (its law's own resolution)
    data = np.zeros(state_layout(gm, opts).size + gains_layout(gm, opts).size + input_layout(gm).size)
    data.astype("<f8").tofile(tmp_path / "d.bin")
    r = subprocess.run([str(exe), str(tmp_path / "d.bin"), "1", "1", "10"], capture_output=True, text=True,
                       timeout=60)
    rows = {ln.split()[0]: ln.split()[1:] for ln in r.stdout.splitlines()}
    assert len(rows["tau_first"]) == gm.n and len(rows["tau_last"]) == gm.n


def test_runtime_paths_follow_the_override(tmp_path, monkeypatch):
    from ramgen import paths
    monkeypatch.setenv("RAMGEN_GENERATED", str(tmp_path))
    assert paths.generated_dir() == tmp_path
    paths.set_generated(tmp_path / "x")
    try:
        assert paths.generated_dir() == tmp_path / "x"
    finally:
        paths.set_generated(None)
    monkeypatch.delenv("RAMGEN_GENERATED")
    assert paths.generated_dir() == paths.DATA / "generated"
    assert os.path.isfile(paths.SCENARIOS / "paper.toml") and os.path.isdir(paths.TEMPLATES)


def test_progress_bar_shows_eta(capsys):
    from ramgen.sim.driver import Progress
    bar = Progress(100, "ram_default 1000 Hz", enabled="force")
    bar.t0 -= 2.0                       # as if 2 s had passed
    bar.update(25)
    bar.close()
    err = capsys.readouterr().err
    eta = float(re.search(r"ETA\s+([0-9.]+) s", err).group(1))
    assert "25.0%" in err and 5.5 < eta < 6.5   # 2 s for a quarter: about 6 s to go

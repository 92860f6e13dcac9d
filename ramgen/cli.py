"""Command line: ``ramgen simulate``, ``ramgen compare`` and ``ramgen generate``.

Errors in the scenario or the arguments are reported in one line naming the field, with
exit code 2; nothing is written unless the whole run completes (results are assembled in
a temporary folder and moved into ``--out`` at the end).  A run that diverges, or fails its
limits (``ramgen.report.health``: clipped beyond [limits] clip_fraction, primary error beyond
task_error, a joint range or velocity limit crossed), is a completed run: its results are
written and the exit code is 3 (EXIT_DIVERGED), with the reason and the time.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from ramgen import __version__
from ramgen.errors import UsageError
from ramgen.output import check_out, staged_output
from ramgen.paths import SCENARIOS, set_generated

DEFAULT_SCENARIO = SCENARIOS / "paper.toml"
STORE_BUDGET_MB = 150
EXIT_DIVERGED = 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise UsageError(f"{self.prog}: {message}")


def _finite_positive(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text!r}")
        return v
    return conv


def _positive_int(name):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {text!r}")
        return v
    return conv


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="ramgen", description="Robust adaptive multi-priority control: derive a robot's "
                 "model and controllers, simulate the paper's scenario")
    ap.add_argument("--version", action="version", version=f"ramgen {__version__}")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser)
    for name, helptext, out in (
            ("simulate", "run one scheme and write results, metrics and figures", "results"),
            ("compare", "run RAM and C-H and write side-by-side figures and a metrics table",
             "results/compare")):
        p = sub.add_parser(name, help=helptext, description=helptext)
        if name == "simulate":
            p.add_argument("--scheme", default=None, help="ram | ch (default: the scenario's)")
        p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO,
                       help="scenario TOML file (default: the shipped paper.toml)")
        p.add_argument("--rate", type=_finite_positive("--rate"), default=None,
                       help="control rate [Hz] (default: the scenario's)")
        p.add_argument("--duration", type=_finite_positive("--duration"), default=None,
                       help="duration [s] (default: the scenario's)")
        p.add_argument("--law", default=None, help="paper | default, the RAM adaptation law (default: the scenario's)")
        p.add_argument("--backend", default="casadi", help="casadi | c (default: casadi)")
        p.add_argument("--plant", default=None, metavar="ENGINE",
                       help="builtin | mujoco, the simulated robot (default: the scenario's [plant] engine, "
                       "else builtin)")
        p.add_argument("--save-every", type=_positive_int("--save-every"), default=None, metavar="K",
                       help="store every K-th period of the time series (default: 1, or what keeps "
                       f"the stored series under {STORE_BUDGET_MB} MB)")
        p.add_argument("--generated", type=Path, default=None, metavar="DIR",
                       help="folder of generated models (default: $RAMGEN_GENERATED, else the shipped ones)")
        p.add_argument("--out", type=Path, default=Path(out), help=f"output folder (default: {out})")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--force", action="store_true",
                       help="run even when the sampled-loop gain check refuses the gains (it then warns)")
        if name == "simulate":
            p.add_argument("--video", type=Path, default=None, metavar="FILE.mp4",
                           help="also render the run as a video (ramgen render's defaults)")
    p = sub.add_parser("render", help="render a results folder of ramgen simulate as a video (MP4)",
                       description="render a results folder of ramgen simulate as a video (MP4): the arm, "
                       "the desired and actual task paths, the singular windows")
    p.add_argument("results", type=Path, metavar="RESULTS_DIR", help="a folder that ramgen simulate wrote")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.mp4",
                   help="the video, MP4 or (named .gif) GIF (default: RESULTS_DIR/video.mp4)")
    p.add_argument("--fps", type=_finite_positive("--fps"), default=30.0, help="frames per second (default: 30)")
    p.add_argument("--size", default="640x480", metavar="WxH", help="frame size in pixels (default: 640x480)")
    p.add_argument("--scenario", type=Path, default=None, help="the run's scenario file (default: metrics.json's)")
    p.add_argument("--generated", type=Path, default=None, metavar="DIR", help="folder of generated models")
    p = sub.add_parser("check-gains", help="the sampled-loop check of a scenario's gains at its rate",
                       description="the sampled-loop check of a scenario's gains at its rate: one row per "
                       "loop, exit 2 when a loop is unstable at the control period")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario TOML file")
    p.add_argument("--rate", type=_finite_positive("--rate"), default=None, help="control rate [Hz]")
    p.add_argument("--law", default=None, help="paper | default (default: the scenario's)")
    p.add_argument("--generated", type=Path, default=None, metavar="DIR", help="folder of generated models")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the findings as JSON")
    p.add_argument("--no-sensed", action="store_true",
                   help="skip the sensed loop (with [sensing]: the scenario is run and its closed loop, "
                   "sensing dynamics included, linearized along the run)")
    p = sub.add_parser("scenario", help="write scenarios: `ramgen scenario new ROBOT --out FILE`",
                       description="write scenarios for a generated robot")
    ssub = p.add_subparsers(dest="scenario_command", parser_class=_Parser)
    p = ssub.add_parser("new", help="a complete, commented, runnable scenario for a generated robot",
                        description="a complete, commented, runnable scenario for a generated robot: q(0) "
                        "(given or well conditioned), desired rows starting at x(q(0)), every gain left to the "
                        "designer")
    p.add_argument("robot", help="a generated robot's name, or its robot file (TOML)")
    p.add_argument("--q0", default=None, metavar="DEG,DEG,...", help="q(0) in degrees (metres for a prismatic joint), "
                   "comma-separated (default: the best-conditioned of seeded draws)")
    p.add_argument("--path", default="circle", help="circle | seam | hold (default: circle)")
    p.add_argument("--rate", type=_finite_positive("--rate"), default=1000.0, help="control rate [Hz] (default 1000)")
    p.add_argument("--duration", type=_finite_positive("--duration"), default=10.0, help="duration [s] (default 10)")
    p.add_argument("--generated", type=Path, default=None, metavar="DIR", help="folder of generated models")
    p.add_argument("--out", type=Path, required=True, help="the scenario file to write")
    p = sub.add_parser("generate", help="derive robots' models and C controllers (SymPy -> CasADi -> C99)",
                       description="derive robots' models and C controllers (SymPy -> CasADi -> C99)")
    p.add_argument("robots", nargs="+", type=Path, help="robot description files (TOML)")
    p.add_argument("--out", type=Path, required=True, help="output folder (one subfolder per robot)")
    from ramgen.sweep.run import add_parser
    add_parser(sub, _finite_positive)
    return ap


def csv_header(n: int, rows: list[str], levels: int = 1, first: int = 2) -> list[str]:
    """Columns of results.csv: joints by number, task values by task row name (SI units:
    s, rad, m or m^2, N m); sigma_i, damping_i, mu_i (dimensionless) of each level i the
    diagnostics describe: the lower levels 2, 3, ... (``first`` = 2), or level 1 with one
    task (``first`` = 1)."""
    diag = [f"{c}_{i + first}" for i in range(levels) for c in ("sigma", "damping", "mu")]
    return (["t"] + [f"q{i + 1}" for i in range(n)] + rows + [f"{nm}_desired" for nm in rows]
            + [f"tau{i + 1}" for i in range(n)] + diag)


def save_result(r, folder: Path, prefix: str = ""):
    """results.npz (every series), a CSV of the main ones, metrics.json."""
    from ramgen.report.metrics import compute_metrics, task_rows
    arrays = {"t": r.t, "q": r.q, "qd": r.qd, "x": r.x, "xd": r.xd, "tau": r.tau}
    arrays.update({f"diag_{k}": v for k, v in r.diag.items()})
    arrays.update({f"state_{k}": v for k, v in r.state.items()})
    np.savez_compressed(folder / f"{prefix}results.npz", **arrays)
    n = r.q.shape[1]
    rows = [nm for nm, _ in task_rows(r.scenario.model)]
    with open(folder / f"{prefix}results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        lv = r.diag["sigma"].shape[1]
        w.writerow(csv_header(n, rows, lv, first=1 if len(r.scenario.model.levels) == 1 else 2))
        for k in range(len(r.t)):
            w.writerow([f"{r.t[k]:.10g}"] + [f"{v:.9g}" for v in r.q[k]] + [f"{v:.9g}" for v in r.x[k]]
                       + [f"{v:.9g}" for v in r.xd[k]] + [f"{v:.9g}" for v in r.tau[k]]
                       + [f"{r.diag[c][k, i]:.9g}" for i in range(lv) for c in ("sigma", "damping", "mu")])
    metrics = compute_metrics(r)
    from ramgen.scenario.parse import derived_value
    if r.scenario.derived:
        metrics["gains_derived"] = {k: np.asarray(derived_value(r.scenario, k)).tolist() for k in r.scenario.derived}
    (folder / f"{prefix}metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return metrics


def _run(sc, args, scheme=None):
    from ramgen.sim.run import run
    kw = {"rate": args.rate, "duration": args.duration}
    if scheme:
        kw["scheme"] = scheme
    if args.law:
        kw["law"] = args.law
    if args.plant:
        kw["engine"] = args.plant
    sc = sc.with_overrides(**kw)
    every = storage_plan(sc, args.save_every)
    gate_gains(sc, force=args.force)
    return run(sc, backend=args.backend, progress=not args.no_progress, save_every=every)


def _gain_lines(sc):
    """Messages of the refused loops (the smallest margin first) and of the warned ones."""
    from ramgen.control.gaincheck import check, problems
    refused, warned = problems(check(sc))
    refused = sorted(refused, key=lambda f: f.margin)
    path = [f for f in warned if f.loop == "path"]
    msgs = [f.message(sc.source) for f in refused]
    if msgs and path:   # the refusal's one line says why its samples may be unreliable
        msgs[0] += (f"; note: the desired motion is not reachable ({path[0].value:.3g} m off at "
                    f"t = {path[0].t_worst:.3g} s), the samples there are unreliable")
    return msgs, [f.message(sc.source) for f in warned], refused


def gate_gains(sc, force: bool = False):
    """The sampled-loop check before a run: warnings to stderr; an unstable loop refuses the
    run in one line (exit 2) unless ``--force`` or ``[scenario] gain_check = "warn"``."""
    from ramgen.control.layouts import gains_layout
    from ramgen.scenario.parse import derived_value
    GL = gains_layout(sc.model, sc.options)     # only what this variant uses (C-H has no T_D, say)
    shown = [k for k in sc.derived if k in GL or (k in ("P_d", "P_k") and sc.options.scheme == "ram")]
    if shown:
        print(f"{sc.source}: derived gains ({sc.options.tag} at {sc.rate:g} Hz): "
              + ", ".join(f"{k} = {_short(derived_value(sc, k))}" for k in shown), file=sys.stderr)
    if sc.gain_check == "off" or sc.options.scheme != "ram":
        return
    refused, warned, found = _gain_lines(sc)
    if refused and not force and sc.gain_check == "refuse":
        more = (" (also unstable: " + ", ".join(f"gains.{f.gain}" for f in found[1:]) + ")") if len(found) > 1 else ""
        raise UsageError(refused[0] + more + "; --force or [scenario] gain_check = \"warn\" runs it anyway")
    for line in refused + warned:
        print(f"warning: {line}", file=sys.stderr)


def _short(v) -> str:
    a = np.asarray(v, float)
    if a.size == 1:
        return f"{a.item():.4g}"
    if a.ndim == 2 and a.shape[0] == a.shape[1] and np.array_equal(a, np.diag(np.diag(a))):
        d = np.diag(a)
        return f"{d[0]:.4g} I" if np.all(d == d[0]) else "diag(" + ", ".join(f"{x:.4g}" for x in d) + ")"
    if a.ndim == 2 and min(a.shape) > 1:   # a full matrix: by rows, the first three of each
        rows = ["[" + ", ".join(f"{x:.4g}" for x in r[:3]) + (", ...]" if len(r) > 3 else "]") for r in a[:3]]
        return "[" + ", ".join(rows) + (", ...]" if a.shape[0] > 3 else "]")
    return "[" + ", ".join(f"{x:.4g}" for x in a.ravel()[:6]) + (", ...]" if a.size > 6 else "]")


def cmd_check_gains(args) -> int:
    """ramgen check-gains: the table of every loop; exit 2 when one is unstable."""
    from ramgen.control.gaincheck import check, problems, table
    from ramgen.scenario.parse import load_scenario
    sc = load_scenario(args.scenario)
    kw = {"rate": args.rate}
    if args.law:
        kw["law"] = args.law
    sc = sc.with_overrides(**kw)
    if sc.options.scheme != "ram":
        raise UsageError(f"{args.scenario}: scenario.scheme: the gain check covers the RAM controller")
    findings = check(sc)
    if not sc.sensing.ideal and not args.no_sensed:   # the loop with the sensing's dynamics, along a run
        from ramgen.sim.loopmap import sensed_loop
        findings.append(sensed_loop(sc).finding())
    from ramgen.scenario.parse import derived_value
    if sc.derived:
        print("derived: " + ", ".join(f"{k} = {_short(derived_value(sc, k))}" for k in sc.derived))
    print(f"{sc.source}: {sc.options.tag} at {sc.rate:g} Hz (h = {sc.h:g} s)")
    print(table(findings))
    if args.json:
        rows = [{"loop": f.loop, "gain": f.gain, "value": f.value, "bound": f.bound if math.isfinite(f.bound) else None,
                 "bound_kind": "lower" if f.lower_bound else "upper",
                 "h_crit": f.h_crit if math.isfinite(f.h_crit) else None, "margin": f.margin if math.isfinite(f.margin) else None,
                 "severity": f.severity} for f in findings]
        args.json.write_text(json.dumps({"scenario": str(sc.source), "rate": sc.rate, "findings": rows}, indent=2) + "\n")
    refused, warned = problems(findings)
    for f in refused + warned:
        print(("error: " if f.severity == "refuse" else "warning: ") + f.message(sc.source), file=sys.stderr)
    return 2 if refused else 0


def storage_plan(sc, save_every: int | None) -> int:
    """The decimation of the stored series: ``--save-every`` if given (refused when the
    stored rows would exceed STORE_BUDGET_MB), else the smallest that fits the budget.
    Runs longer than MAX_STEPS periods are refused up front."""
    from ramgen.sim.driver import MAX_STEPS, row_bytes
    src = f"{sc.source}: --duration"
    if sc.steps > MAX_STEPS:
        raise UsageError(f"{src}: {sc.duration:g} s at {sc.rate:g} Hz is {sc.steps:.3g} periods; "
                         f"ramgen runs at most {MAX_STEPS:.0e} periods in one go")
    per_row = row_bytes(sc)
    budget = STORE_BUDGET_MB * 1e6
    if save_every is None:
        return max(1, math.ceil(sc.steps * per_row / budget))
    rows = math.ceil(sc.steps / save_every)
    if rows * per_row > budget:
        need = math.ceil(sc.steps * per_row / budget)
        raise UsageError(f"ramgen: --save-every {save_every}: {rows} stored periods need "
                         f"{rows * per_row / 1e6:.0f} MB (budget {STORE_BUDGET_MB} MB); use --save-every {need} or more")
    return save_every


def stored_note(runs) -> str:
    """What the written series hold when a run stored only every K-th period ('' otherwise)."""
    from ramgen.report.metrics import stored_every
    every = stored_every(runs)
    if not every:
        return ""
    k = " / ".join(str(e) for e in every)
    return (f"; the stored series hold 1 period in {k} (as with --save-every {k}; "
            "max |tau| and sum |dtau| are over every period)")


def cmd_simulate(args) -> int:
    from ramgen.report.metrics import table
    from ramgen.report.plots import all_figures
    from ramgen.scenario.parse import load_scenario
    check_out(args.out)
    if args.video:
        from ramgen.report.video import check_video
        check_video(args.video)   # before the run: an MP4 name, the encoder, an offscreen GL
    sc = load_scenario(args.scenario)
    r = _run(sc, args, args.scheme)
    with staged_output(args.out) as tmp:
        metrics = save_result(r, tmp)
        all_figures([r], tmp)
        if args.video:
            from ramgen.report.video import Run, write_video
            write_video(Run.from_result(r, metrics), args.video)
    print(table([metrics]))
    print(f"wrote {args.out}/ (results.npz, results.csv, metrics.json, figures)" + (f" and {args.video}" if args.video else "")
          + stored_note([r]))
    return _divergence_status([r], [metrics])


def _divergence_status(runs, metrics) -> int:
    """Exit status 3 when a run diverged (its results are written), saying when and why, or
    failed its limits (its metrics' ``health``, ramgen.report.health: clipping, task error,
    joint ranges, velocities)."""
    bad = 0
    for r, m in zip(runs, metrics):
        if r.diverged:
            bad += 1
            print(f"error: {r.scenario.options.tag} diverged at t = {r.diverged_at:.4f} s "
                  f"({r.divergence_reason}); results up to then are written", file=sys.stderr)
            continue
        problems = m["health"]["problems"]
        if problems:
            bad += 1
            p = problems[0]
            more = "" if len(problems) == 1 else " (also: " + ", ".join(q["what"] for q in problems[1:]) + ")"
            print(f"error: {r.scenario.options.tag} failed its limits from t = {p['t_s']:.4f} s: {p['detail']}"
                  f"{more}; results are written", file=sys.stderr)
    return EXIT_DIVERGED if bad else 0


def cmd_compare(args) -> int:
    from ramgen.report.metrics import table
    from ramgen.report.plots import all_figures
    from ramgen.scenario.parse import load_scenario
    check_out(args.out)
    sc = load_scenario(args.scenario)
    runs = [_run(sc, args, "ram"), _run(sc, args, "ch")]
    with staged_output(args.out) as tmp:
        metrics = [save_result(r, tmp, prefix=f"{r.scenario.options.scheme}_") for r in runs]
        all_figures(runs, tmp)
        text = table(metrics)
        (tmp / "metrics_table.txt").write_text(text + "\n")
    print(text)
    print(f"wrote {args.out}/" + stored_note(runs))
    return _divergence_status(runs, metrics)


def cmd_render(args) -> int:
    """ramgen render: the video of a results folder."""
    from ramgen.report.video import Run, check_video, parse_size, write_video
    out, size = args.out or args.results / "video.mp4", parse_size(args.size)
    run = Run.from_folder(args.results, args.scenario)
    check_video(out, "ramgen render", size, args.fps)
    v = write_video(run, out, args.fps, size, "ramgen render")
    print(f"wrote {out} ({v['frames']} frames, {size[0]}x{size[1]} at {args.fps:g} fps, {v['bytes'] / 1e6:.2f} MB)")
    return 0


def cmd_generate(args) -> int:
    """The generator, in a child process with PYTHONHASHSEED=0 (byte-identical output);
    the runtime itself never imports it."""
    import subprocess
    env = dict(os.environ, PYTHONHASHSEED="0")
    cmd = [sys.executable, "-m", "ramgen.derive", "--out", str(args.out), *map(str, args.robots)]
    return subprocess.run(cmd, env=env).returncode


def cmd_scenario(args) -> int:
    """ramgen scenario new: the scenario (ramgen.scenario.new) written to --out, checked first."""
    import tomllib

    from ramgen.model.loader import ModelNotFound, load_model
    from ramgen.scenario.new import new_scenario
    if args.scenario_command != "new":
        raise UsageError("ramgen scenario: choose a command: new")
    name = args.robot
    if name.endswith(".toml"):
        try:
            name = tomllib.loads(Path(name).read_text(encoding="utf-8"))["robot"]["name"]
        except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
            raise UsageError(f"ramgen scenario new: {args.robot}: cannot read its [robot] name ({exc})") from None
    try:
        gm = load_model(name)
    except ModelNotFound:
        raise UsageError(f"ramgen scenario new: no generated model {name!r} (run `ramgen generate` first, "
                         "or give --generated DIR)") from None
    q0 = None
    if args.q0 is not None:
        try:
            q0 = [float(v) for v in args.q0.split(",")]
        except ValueError:
            raise UsageError(f"ramgen scenario new: --q0: must be comma-separated numbers, got {args.q0!r}") from None
        if not all(math.isfinite(v) for v in q0):
            raise UsageError(f"ramgen scenario new: --q0: must be finite, got {args.q0!r}")
        if len(q0) == gm.n:   # degrees; a prismatic joint's entry in metres
            from ramgen.model.ranges import from_degrees
            q0 = from_degrees(gm, q0).tolist()
    if args.out.exists() and args.out.is_dir():
        raise UsageError(f"ramgen scenario new: --out: {args.out} is a folder")
    text = new_scenario(gm, q0, args.path, args.rate, args.duration)
    tmp = args.out.with_name(args.out.name + ".part")
    tmp.write_text(text)
    tmp.replace(args.out)
    print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:
    from ramgen.errors import DescriptionError

    from ramgen.sim.cbackend import CBackendError
    from ramgen.scenario.parse import ENGINES
    from ramgen.sweep.run import SweepError
    ap = _parser()
    try:
        args = ap.parse_args(argv)
        if args.command is None:
            raise UsageError("ramgen: choose a command: simulate, compare, render, check-gains, sweep, scenario or generate")
        if args.command == "generate":
            return cmd_generate(args)
        gen = getattr(args, "generated", None)
        if gen is not None and not Path(gen).is_dir():
            raise UsageError(f"ramgen {args.command}: --generated: {gen} is not a folder"
                             + (" (it does not exist)" if not Path(gen).exists() else ""))
        set_generated(gen)
        if gen is not None:   # the sweep's worker processes read it from the environment
            os.environ["RAMGEN_GENERATED"] = str(Path(gen).resolve())
        if args.command == "render":
            return cmd_render(args)
        if args.command == "scenario":
            return cmd_scenario(args)
        if args.command == "check-gains":
            if args.law not in (None, "paper", "default"):
                raise UsageError(f"ramgen: --law: unknown law {args.law!r} (known: paper, default)")
            return cmd_check_gains(args)
        if getattr(args, "scheme", None) not in (None, "ram", "ch"):
            raise UsageError(f"ramgen simulate: --scheme: unknown scheme {args.scheme!r} (known: ram, ch)")
        if args.law not in (None, "paper", "default"):
            raise UsageError(f"ramgen: --law: unknown law {args.law!r} (known: paper, default)")
        if args.backend not in ("casadi", "c"):
            raise UsageError(f"ramgen: --backend: unknown backend {args.backend!r} (known: casadi, c)")
        if getattr(args, "plant", None) not in (None, *ENGINES):
            raise UsageError(f"ramgen: --plant: unknown plant engine {args.plant!r} (known: {', '.join(ENGINES)})")
        if args.command == "sweep":
            from ramgen.sweep.run import cmd_sweep
            return cmd_sweep(args)
        return cmd_simulate(args) if args.command == "simulate" else cmd_compare(args)
    except (UsageError, DescriptionError, SweepError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except CBackendError as exc:
        print(f"error: --backend c: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130



"""Command line: ``ramgen simulate`` and ``ramgen compare``.

Errors in the scenario or the arguments are reported in one line naming the field, with
exit code 2; nothing is written unless the whole run succeeds (results are assembled in
a temporary folder and moved into ``--out`` at the end).
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .model import ROOT

DEFAULT_SCENARIO = ROOT / "scenarios" / "paper.toml"


class UsageError(Exception):
    pass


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


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="ramgen", description="Robust adaptive multi-priority control: simulate the paper's scenario")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser)
    for name, helptext in (("simulate", "run one scheme and write results, metrics and figures"),
                           ("compare", "run RAM and C-H and write side-by-side figures and a metrics table")):
        p = sub.add_parser(name, help=helptext)
        if name == "simulate":
            p.add_argument("--scheme", default=None, help="ram | ch (default: the scenario's)")
        p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO, help="scenario TOML file")
        p.add_argument("--rate", type=_finite_positive("--rate"), default=None, help="control rate [Hz]")
        p.add_argument("--duration", type=_finite_positive("--duration"), default=None, help="duration [s]")
        p.add_argument("--law", default=None, help="paper | default (RAM adaptation law)")
        p.add_argument("--backend", default="casadi", help="casadi | c")
        p.add_argument("--out", type=Path, default=Path("results"), help="output folder")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
    from .sweep import add_parser
    add_parser(sub, _finite_positive)
    return ap


def save_result(r, folder: Path, prefix: str = ""):
    """results.npz (every series), a CSV of the main ones, metrics.json."""
    from .metrics import compute_metrics
    arrays = {"t": r.t, "q": r.q, "qd": r.qd, "x": r.x, "xd": r.xd, "tau": r.tau}
    arrays.update({f"diag_{k}": v for k, v in r.diag.items()})
    arrays.update({f"state_{k}": v for k, v in r.state.items()})
    np.savez_compressed(folder / f"{prefix}results.npz", **arrays)
    n, m = r.q.shape[1], r.x.shape[1]
    with open(folder / f"{prefix}results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t"] + [f"q{i + 1}" for i in range(n)] + [f"x{i + 1}" for i in range(m)]
                   + [f"xd{i + 1}" for i in range(m)] + [f"tau{i + 1}" for i in range(n)]
                   + ["sigma", "damping", "mu"])
        for k in range(len(r.t)):
            w.writerow([f"{r.t[k]:.10g}"] + [f"{v:.9g}" for v in r.q[k]] + [f"{v:.9g}" for v in r.x[k]]
                       + [f"{v:.9g}" for v in r.xd[k]] + [f"{v:.9g}" for v in r.tau[k]]
                       + [f"{r.diag[c][k, 0]:.9g}" for c in ("sigma", "damping", "mu")])
    metrics = compute_metrics(r)
    (folder / f"{prefix}metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return metrics


def check_out(out: Path) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"ramgen: --out: {out} exists and is not a folder")
    return out


@contextlib.contextmanager
def staged_output(out: Path):
    """A temporary folder beside ``out`` (same filesystem), published into ``out`` only
    when the block succeeds: a new ``out`` appears whole (one rename); into an existing
    one the files are moved one by one."""
    out = check_out(out)
    parent = out.resolve().parent
    made = []
    for d in reversed([parent, *parent.parents]):
        if not d.exists():
            d.mkdir()
            made.append(d)
    tmp = Path(tempfile.mkdtemp(prefix=".ramgen-", dir=parent))
    try:
        yield tmp
        if not out.exists():
            os.replace(tmp, out)
        else:
            for p in sorted(tmp.iterdir()):
                os.replace(p, out / p.name)
    except BaseException:
        if made:  # the folders this run created hold nothing else
            shutil.rmtree(made[0], ignore_errors=True)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _run(sc, args, scheme=None):
    from .simulate import simulate
    kw = {"rate": args.rate, "duration": args.duration}
    if scheme:
        kw["scheme"] = scheme
    if args.law:
        kw["law"] = args.law
    sc = sc.with_overrides(**kw)
    if args.backend == "c":
        from .cbackend import simulate_c
        return simulate_c(sc, progress=not args.no_progress)
    return simulate(sc, progress=not args.no_progress)


def cmd_simulate(args) -> int:
    from .metrics import table
    from .plots import all_figures
    from .scenario import load_scenario
    check_out(args.out)
    sc = load_scenario(args.scenario)
    r = _run(sc, args, args.scheme)
    with staged_output(args.out) as tmp:
        metrics = save_result(r, tmp)
        all_figures([r], tmp)
    print(table([metrics]))
    if r.diverged:
        print(f"diverged at t = {r.diverged_at:.4f} s ({r.divergence_reason})")
    print(f"wrote {args.out}/ (results.npz, results.csv, metrics.json, figures)")
    return 0


def cmd_compare(args) -> int:
    from .metrics import table
    from .plots import all_figures
    from .scenario import load_scenario
    check_out(args.out)
    sc = load_scenario(args.scenario)
    runs = [_run(sc, args, "ram"), _run(sc, args, "ch")]
    with staged_output(args.out) as tmp:
        metrics = [save_result(r, tmp, prefix=f"{r.scenario.options.scheme}_") for r in runs]
        all_figures(runs, tmp)
        text = table(metrics)
        (tmp / "metrics_table.txt").write_text(text + "\n")
    print(text)
    print(f"wrote {args.out}/")
    return 0


def main(argv=None) -> int:
    from derive.robot import DescriptionError

    from .cbackend import CBackendError
    from .sweep import SweepError
    ap = _parser()
    try:
        args = ap.parse_args(argv)
        if args.command is None:
            raise UsageError("ramgen: choose a command: simulate, compare or sweep")
        if getattr(args, "scheme", None) not in (None, "ram", "ch"):
            raise UsageError(f"ramgen simulate: --scheme: unknown scheme {args.scheme!r} (known: ram, ch)")
        if args.law not in (None, "paper", "default"):
            raise UsageError(f"ramgen: --law: unknown law {args.law!r} (known: paper, default)")
        if args.backend not in ("casadi", "c"):
            raise UsageError(f"ramgen: --backend: unknown backend {args.backend!r} (known: casadi, c)")
        if args.command == "sweep":
            from .sweep import cmd_sweep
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



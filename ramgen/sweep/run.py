"""Monte Carlo sweeps of a scenario (``ramgen sweep``), run on Dask.

The scenario's ``[sweep]`` table maps field paths of the scenario file to distributions::

    [sweep]
    "estimates.theta_d_scale" = { dist = "uniform", low = 0.3, high = 1.0 }
    "estimates.theta_k[2]"    = { dist = "normal", mean = 0.2, std = 0.02 }
    "gains.Kp"                = { dist = "log-uniform", low = 5.0, high = 50.0 }
    "sensing.vision_latency"  = { dist = "choice", values = [0, 1, 2] }
    "sensing.vision_noise"    = { dist = "grid", values = [0.0, 1e-3, 2e-3] }

A path is dotted table names with optional list indices (``disturbance.amplitude[0]``);
the value replaces that field of the file before it is validated like any scenario, so
every field a scenario has can be swept (``plant.tool.inertia`` for the true tool).  With
``scale = true`` the value multiplies the file's (a number, or every entry of a list):
``"estimates.theta_k[3]" = { dist = "uniform", low = 0.5, high = 1.5, scale = true }``.
``grid`` entries form a Cartesian product (the first entry varies slowest) and run i
takes cell i mod (number of cells); the other entries are drawn from a generator seeded
by ``SeedSequence(seed, spawn_key=(i, 0))``, and the run's sensing noise from
``(i, 1)``: a run's parameters depend only on (seed, i), never on scheduling, and with
``--schemes ram,ch`` both schemes run on the same parameters and the same noise.

Results: ``runs.jsonl`` in ``--out``, one line per (index, scheme), appended (flushed and
fsynced) by the client as runs finish -- the client is the only writer, so a run is never
recorded twice; a rerun of the same command computes only the missing rows (a torn last
line from a crash is dropped).  ``sweep.json`` holds the sweep's identity (scenario text,
seed, schemes, backend, overrides): a different sweep into the same folder is refused.
At the end: ``runs.csv``, ``summary.json`` (quantiles, success rate with a 95 % Wilson
interval) and the figures.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import signal
import sys
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ramgen.scenario.parse import ScenarioError, scenario_from_dict
from ramgen.model.loader import task_rows as model_task_rows
from ramgen.sweep.stats import field_bins, held, primary_rms, wilson

DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "log-uniform": ("low", "high"),
                 "choice": ("values",), "grid": ("values",)}
_SEG = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


@dataclass(frozen=True)
class Entry:
    path: str
    dist: str
    args: dict
    scale: bool = False    # the sample multiplies the file's value (a number or a list of numbers)


def _parse_path(src, path):
    parts = []
    for seg in path.split("."):
        mt = _SEG.fullmatch(seg)
        if not mt:
            raise ScenarioError(src, f"sweep.{path!r}", "not a field path (table.field or table.field[i])")
        parts.append(mt.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", mt.group(2))]
    if parts[0] == "sweep":
        raise ScenarioError(src, f"sweep.{path!r}", "the sweep cannot sweep itself")
    if len(parts) < 2:
        raise ScenarioError(src, f"sweep.{path!r}", "not a field path (table.field)")
    return parts


def set_path(data: dict, parts: list, value, src: str, path: str):
    """data[parts...] = value; missing tables are created, list entries must exist."""
    cur = data
    for k, nxt in zip(parts[:-1], parts[1:]):
        if isinstance(k, int):
            if not isinstance(cur, list) or k >= len(cur):
                raise ScenarioError(src, f"sweep.{path!r}", f"index [{k}] is not in the file's list")
            if not isinstance(cur[k], (dict, list)):
                cur[k] = {} if isinstance(nxt, str) else cur[k]
            cur = cur[k]
        else:
            if not isinstance(cur, dict):
                raise ScenarioError(src, f"sweep.{path!r}", f"{k!r} is not inside a table")
            if k not in cur:
                if isinstance(nxt, int):
                    raise ScenarioError(src, f"sweep.{path!r}", f"{k} is not a list of the file")
                cur[k] = {}
            cur = cur[k]
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(cur, list) or last >= len(cur):
            raise ScenarioError(src, f"sweep.{path!r}", f"index [{last}] is not in the file's list")
    elif not isinstance(cur, dict):
        raise ScenarioError(src, f"sweep.{path!r}", f"{last!r} is not inside a table")
    cur[last] = value


def _number(src, where, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(src, where, f"must be a finite number, got {v!r}")
    return v


def parse_sweep(src: str, table) -> list[Entry]:
    if not isinstance(table, dict) or not table:
        raise ScenarioError(src, "sweep", "missing or empty: give one entry per swept field")
    out = []
    for path, spec in table.items():
        where = f"sweep.{path!r}"
        _parse_path(src, path)
        if not isinstance(spec, dict) or "dist" not in spec:
            raise ScenarioError(src, where, "must be a table { dist = ..., ... }")
        dist = spec["dist"]
        if dist not in DISTRIBUTIONS:
            raise ScenarioError(src, f"{where}.dist", f"unknown distribution {dist!r} (known: {', '.join(DISTRIBUTIONS)})")
        need = DISTRIBUTIONS[dist]
        for k in spec:
            if k not in ("dist", "scale") and k not in need:
                raise ScenarioError(src, f"{where}.{k}", f"unknown field for {dist} (allowed: {', '.join(need)}, scale)")
        scale = spec.get("scale", False)
        if not isinstance(scale, bool):
            raise ScenarioError(src, f"{where}.scale", f"must be true or false, got {scale!r}")
        for k in need:
            if k not in spec:
                raise ScenarioError(src, f"{where}.{k}", "missing")
        args = {}
        if dist in ("choice", "grid"):
            vals = spec["values"]
            if not isinstance(vals, list) or not vals:
                raise ScenarioError(src, f"{where}.values", "must be a non-empty list")
            args["values"] = list(vals)
        else:
            a, b = need
            args = {k: float(_number(src, f"{where}.{k}", spec[k])) for k in need}
            if dist == "normal" and not args["std"] > 0:
                raise ScenarioError(src, f"{where}.std", f"must be > 0, got {args['std']!r}")
            if dist in ("uniform", "log-uniform") and not args["low"] < args["high"]:
                raise ScenarioError(src, f"{where}.high", f"must exceed low ({args['low']!r}), got {args['high']!r}")
            if dist == "log-uniform" and not args["low"] > 0:
                raise ScenarioError(src, f"{where}.low", f"must be > 0 for log-uniform, got {args['low']!r}")
        out.append(Entry(path, dist, args, scale))
    return out


def grid_cells(entries: list[Entry]) -> list[tuple]:
    grids = [e.args["values"] for e in entries if e.dist == "grid"]
    return list(itertools.product(*grids)) if grids else [()]


def run_seeds(seed: int, index: int) -> tuple[np.random.Generator, int]:
    """The parameter generator and the sensing-noise seed of run ``index``."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, 0)))
    noise_seed = int(np.random.SeedSequence(seed, spawn_key=(index, 1)).generate_state(1, np.uint32)[0])
    return rng, noise_seed


def sample(entries: list[Entry], seed: int, index: int) -> dict:
    """path -> value of run ``index`` (plus the run's sensing seed under "sensing.seed")."""
    rng, noise_seed = run_seeds(seed, index)
    cells = grid_cells(entries)
    cell = iter(cells[index % len(cells)])
    out = {}
    for e in entries:
        a = e.args
        if e.dist == "grid":
            v = next(cell)
        elif e.dist == "choice":
            v = a["values"][int(rng.integers(len(a["values"])))]
        elif e.dist == "uniform":
            v = float(rng.uniform(a["low"], a["high"]))
        elif e.dist == "normal":
            v = float(rng.normal(a["mean"], a["std"]))
        else:
            v = float(math.exp(rng.uniform(math.log(a["low"]), math.log(a["high"]))))
        out[e.path] = v
    out.setdefault("sensing.seed", noise_seed)
    return out


def get_path(data: dict, parts: list, src: str, path: str):
    cur = data
    for k in parts:
        ok = (0 <= k < len(cur)) if isinstance(k, int) and isinstance(cur, list) else \
            (isinstance(k, str) and isinstance(cur, dict) and k in cur)
        if not ok:
            raise ScenarioError(src, f"sweep.{path!r}", "scale = true needs the field in the file")
        cur = cur[k]
    return cur


def _scaled(cur, v, src, path):
    num = (int, float)
    if isinstance(cur, num) and not isinstance(cur, bool):
        return cur * v
    if isinstance(cur, list) and cur and all(isinstance(x, num) and not isinstance(x, bool) for x in cur):
        return [x * v for x in cur]
    raise ScenarioError(src, f"sweep.{path!r}", f"scale = true needs a number or a list of numbers, got {cur!r}")


def apply(data: dict, params: dict, src: str, scaled: frozenset = frozenset()) -> dict:
    """The scenario data with the run's values; paths in ``scaled`` multiply the file's value."""
    d = copy.deepcopy(data)
    d.pop("sweep", None)
    for path, v in params.items():
        parts = _parse_path(src, path)
        if path in scaled:
            v = _scaled(get_path(d, parts, src, path), v, src, path)
        set_path(d, parts, v, src, path)
    return d


# --- one run, on a worker --------------------------------------------------------------------

_CACHE: dict = {}


def _model(robot):
    from ramgen.model.loader import load_model
    if robot not in _CACHE:
        _CACHE[robot] = load_model(robot)
    return _CACHE[robot]


def build(job: dict, params: dict, scheme: str):
    """The Scenario of one run (validated like any scenario file)."""
    data = apply(job["data"], params, job["source"], frozenset(e.path for e in job["entries"] if e.scale))
    robot = data.get("scenario", {}).get("robot") if isinstance(data.get("scenario"), dict) else None
    gm = None
    if isinstance(robot, str) and re.fullmatch(r"[a-z][a-z0-9_]*", robot):
        from ramgen.model.loader import ModelNotFound
        try:
            gm = _model(robot)
        except ModelNotFound:   # scenario_from_dict says so in one line
            pass
    sc = scenario_from_dict(data, job["source"], model=gm)
    kw = {k: v for k, v in job["overrides"].items() if v is not None}
    sc = sc.with_overrides(scheme=scheme, **kw)
    if sc.windows is None:
        # one set of windows for every row (a run's own would follow its singular window or its
        # swept duration): the base scenario's whole run and the run after min(1 s, T/2)
        base = job["data"].get("scenario", {})
        T = float(kw.get("duration", base.get("duration", sc.duration)))
        sc = dataclasses.replace(sc, windows=((0.0, T), (min(1.0, T / 2), T)))
    return sc


def run_metrics(r) -> dict:
    """The per-run metrics of metrics.json that a sweep keeps (the same function)."""
    from ramgen.report.metrics import run_metrics as metrics_of_run
    return metrics_of_run(r)


def run_one(job: dict, index: int, scheme: str) -> dict:
    from ramgen.sim.run import run
    params = sample(job["entries"], job["seed"], index)
    sc = build(job, params, scheme)
    t0 = time.perf_counter()
    r = run(sc, plant="builtin", backend=job["backend"], progress=False, states=False)
    row = {"index": index, "scheme": scheme, "params": params, **run_metrics(r)}
    row["run_time_s"] = time.perf_counter() - t0
    return row


def run_batch(job: dict, items: list) -> list[dict]:
    """A Dask task: several runs, in order (a batch amortizes the per-task overhead)."""
    return [run_one(job, i, s) for i, s in items]


# --- the client --------------------------------------------------------------------------------

class SweepError(Exception):
    """Bad input of a sweep (one line, exit 2)."""


@dataclass
class Plan:
    source: str
    text: str
    data: dict
    entries: list
    seed: int
    samples: int
    schemes: tuple
    backend: str
    overrides: dict

    def job(self) -> dict:
        return {"source": self.source, "data": self.data, "entries": self.entries, "seed": self.seed,
                "backend": self.backend, "overrides": self.overrides}

    def identity(self) -> dict:
        """What makes rows comparable: the files' text (not their path), seed, schemes..."""
        return {"scenario_sha256": hashlib.sha256(self.text.encode()).hexdigest(), "seed": self.seed, "schemes": list(self.schemes), "backend": self.backend,
                "overrides": self.overrides}


def read_sweep_file(path: Path) -> tuple[dict, str]:
    """A TOML file holding only a [sweep] table (``--sweep FILE``): (table, text)."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except OSError as exc:
        raise ScenarioError(src, "<file>", f"cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(src, "<toml>", f"not valid TOML ({exc})") from None
    for k in data:
        if k != "sweep":
            raise ScenarioError(src, k, "unknown section (a sweep file holds only [sweep])")
    return data.get("sweep"), text


def plan(path: Path, samples: int, seed: int, schemes: tuple, backend: str, overrides: dict,
         check_samples: bool = True, sweep_file: Path | None = None) -> Plan:
    """Everything checked before anything runs or is written.  ``sweep_file``: a file with
    the [sweep] table to use instead of the scenario's own."""
    from ramgen.scenario.parse import load_scenario
    src = str(path)
    if samples <= 0:
        raise SweepError(f"ramgen sweep: --samples must be >= 1, got {samples}")
    if seed < 0:
        raise SweepError(f"ramgen sweep: --seed must be >= 0, got {seed}")
    base = load_scenario(path)
    if base.engine != "builtin":
        raise SweepError(f"{src}: plant.engine: a sweep runs on the built-in plant, not {base.engine!r} "
                         "(run single MuJoCo runs with ramgen simulate)")
    text = path.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    if sweep_file is not None:
        data["sweep"], stext = read_sweep_file(sweep_file)
        text += "\n# --sweep " + str(sweep_file) + "\n" + stext   # the identity covers both files
        src_sweep = str(sweep_file)
    else:
        src_sweep = src
    entries = parse_sweep(src_sweep, data.get("sweep"))
    p = Plan(src, text, data, entries, seed, samples, schemes, backend, overrides)
    job = p.job()
    _CACHE.setdefault(base.model.name, base.model)
    for e in entries:  # each path alone, at a representative value: a bad path names itself
        probe = e.args["values"][0] if "values" in e.args else e.args.get("low", e.args.get("mean"))
        try:
            build(job, {e.path: probe}, schemes[0])
        except ScenarioError as exc:
            detail = str(exc).split(": ", 1)[-1]
            detail = detail.removeprefix(f"sweep.{e.path!r}: ")
            raise ScenarioError(src_sweep, f"sweep.{e.path!r}", detail) from None
    if check_samples:
        for i in range(samples):
            params = sample(entries, seed, i)
            for s in schemes:
                try:
                    build(job, params, s)
                except ScenarioError as exc:
                    shown = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                                      for k, v in params.items() if k != "sensing.seed")
                    raise ScenarioError(src_sweep, f"sweep sample {i} ({shown})", str(exc)) from None
    return p


def read_rows(path: Path) -> list[dict]:
    """The recorded rows; a torn last line (a crash while writing) is cut off the file."""
    if not path.exists():
        return []
    raw = path.read_bytes()
    good = raw[:raw.rfind(b"\n") + 1]
    if len(good) != len(raw):
        with open(path, "r+b") as fh:
            fh.truncate(len(good))
    return [json.loads(line) for line in good.decode().splitlines() if line.strip()]


class Recorder:
    """Appends rows to runs.jsonl, one line each, flushed and fsynced."""

    def __init__(self, path: Path):
        self.fh = open(path, "a", encoding="utf-8")

    def write(self, rows: list[dict]):
        for r in rows:
            self.fh.write(json.dumps(r, sort_keys=True) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self):
        self.fh.close()


class Bar:
    """runs done / total, rate and ETA on stderr."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.t0, self.done, self.last = total, enabled, time.perf_counter(), 0, 0.0

    def add(self, k: int):
        self.done += k
        now = time.perf_counter()
        if not self.enabled or (now - self.last < 0.2 and self.done < self.total):
            return
        self.last = now
        el = now - self.t0
        rate = self.done / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        frac = self.done / self.total if self.total else 1.0
        sys.stderr.write(f"\rsweep [{'#' * int(30 * frac):<30}] {self.done}/{self.total} runs  "
                         f"{rate:6.1f} runs/s  elapsed {el:6.1f} s  ETA {eta:6.1f} s ")
        sys.stderr.flush()

    def close(self):
        if self.enabled and self.total:
            sys.stderr.write("\n")


def connect(scheduler: str | None, workers: int, timeout: float = 5.0):
    """(client, cluster) of Dask: the scheduler at ADDRESS, or a LocalCluster of K worker
    processes with one thread each."""
    import logging

    from distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout=timeout, set_as_default=False), None
        except (OSError, TimeoutError, ValueError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise SweepError(f"ramgen sweep: --scheduler {scheduler}: cannot connect within {timeout:g} s ({msg})") \
                from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster, set_as_default=False), cluster


def batches(items: list, size: int) -> list[list]:
    return [items[k:k + size] for k in range(0, len(items), size)]


def run_sweep(p: Plan, out: Path, *, client=None, workers: int = 2, batch: int | None = None,
              progress: bool = True, on_rows=None, max_rms: float | None = None) -> dict:
    """Run the missing rows of the plan into ``out`` and summarize every stored row (also those
    of an earlier, larger --samples); returns the stats {"computed": rows computed now,
    "recorded": rows in the file, "samples": the sample indices they cover}.  ``client`` None
    and ``workers`` 0: serial, in this process."""
    out.mkdir(parents=True, exist_ok=True)
    ident = p.identity()
    idf = out / "sweep.json"
    old = json.loads(idf.read_text()) if idf.exists() else {}
    if old and {k: v for k, v in old.items() if k != "samples"} != ident:
        raise SweepError(f"ramgen sweep: --out {out}: holds another sweep (different scenario, seed, "
                         "schemes, backend or overrides); choose another folder")
    samples = max(p.samples, old.get("samples", 0))   # the most samples this folder was asked for
    idf.write_text(json.dumps({**ident, "samples": samples}, indent=2, sort_keys=True) + "\n")
    runs = out / "runs.jsonl"
    have = {(r["index"], r["scheme"]) for r in read_rows(runs)}
    todo = [(i, s) for i in range(p.samples) for s in p.schemes if (i, s) not in have]
    job = p.job()
    nw = workers if client is None else len(client.scheduler_info().get("workers", {})) or workers
    # about 8 tasks per worker (load balance, little lost on interrupt), at most 20 runs each
    size = batch or max(1, min(20, math.ceil(len(todo) / (8 * max(1, nw)))))
    rec = Recorder(runs)
    bar = Bar(len(todo), progress)
    computed = 0

    def take(rows):
        nonlocal computed
        rec.write(rows)
        computed += len(rows)
        bar.add(len(rows))
        if on_rows:
            on_rows(rows)

    try:
        if client is None:
            for b in batches(todo, size):
                take(run_batch(job, b))
        else:
            from distributed import as_completed
            if p.backend == "c":
                from ramgen.sim.cbackend import library
                library(_model(p.data["scenario"]["robot"]))  # once here; workers find it in the cache
            futs = [client.submit(run_batch, job, b, pure=False) for b in batches(todo, size)]
            try:
                for fut in as_completed(futs, loop=client.loop):
                    rows = fut.result()
                    rows = [r for r in rows if (r["index"], r["scheme"]) not in have]
                    have.update((r["index"], r["scheme"]) for r in rows)
                    take(rows)
            finally:
                for f in futs:
                    if not f.done():
                        f.cancel()
    finally:
        bar.close()
        rec.close()
    # the summary and figures cover every stored row: a rerun with a smaller --samples neither
    # hides the rows beyond it nor overwrites the figures with a subset
    rows = read_rows(runs)
    summarize(dataclasses.replace(p, samples=samples), rows, out, max_rms)
    return {"computed": computed, "recorded": len(rows), "samples": len({r["index"] for r in rows})}


# --- summary and figures -----------------------------------------------------------------------

def window_of(rows) -> str:
    """The headline window of the rows (``ramgen.report.metrics.headline_window``: the second,
    the run after its start, when the runs reach into it, else the first); every row of a sweep
    has the same windows (``build``)."""
    from ramgen.report.metrics import headline_window
    return headline_window(rows[0]["task_errors"])


def _quant(v) -> dict:
    v = np.asarray([x for x in v if math.isfinite(x)], dtype=float)
    if not len(v):
        return {f"q{int(q * 100):02d}": None for q in QUANTILES}
    return {f"q{int(q * 100):02d}": float(np.quantile(v, q)) for q in QUANTILES}


def summarize(p: Plan, rows: list[dict], out: Path, max_rms: float | None = None) -> dict:
    gm = _model(p.data["scenario"]["robot"])
    prim = list(range(gm.level_rows()[0]))
    summ = {"identity": p.identity(), "samples": p.samples, "rows": len(rows), "schemes": {}}
    if not rows:
        (out / "summary.json").write_text(json.dumps(summ, indent=2, sort_keys=True) + "\n")
        return summ
    win = window_of(rows)
    summ["window"] = win
    summ["success"] = ("not diverged, not failed (clipped beyond [limits] clip_fraction or the primary error "
                       "beyond task_error after settling)" + (f", and primary RMS <= {max_rms:g} m" if max_rms else ""))
    by = {s: sorted([r for r in rows if r["scheme"] == s], key=lambda r: r["index"]) for s in p.schemes}
    for s, rs in by.items():
        if not rs:
            continue
        e = [primary_rms(r, win, prim) for r in rs]
        ok = [math.isfinite(v) and held(r) and (max_rms is None or v <= max_rms) for v, r in zip(e, rs)]
        k, n = sum(ok), len(ok)
        per_row = {}
        for i in range(len(rs[0]["task_errors"][win]["rms"])):
            per_row[str(i)] = _quant([r["task_errors"][win]["rms"][i] if not r["diverged"] and
                                      r["task_errors"][win]["rms"][i] is not None else math.inf for r in rs])
        summ["schemes"][s] = {
            "runs": n, "successes": k, "success_rate": k / n, "wilson_95": wilson(k, n),
            "diverged": sum(r["diverged"] for r in rs),
            "failed": sum(not r["diverged"] and not held(r) for r in rs),
            "primary_rms_m": _quant(e), "task_row_rms": per_row,
            "max_abs_tau": _quant([max(x for x in r["max_abs_tau"] if x is not None) if r["max_abs_tau"][0]
                                   is not None else math.inf for r in rs]),
            "sum_abs_dtau": _quant([sum(r["sum_abs_dtau"]) for r in rs]),
            "diverged_at_s": _quant([r["diverged_at_s"] for r in rs if r["diverged"]]),
            "run_time_s": _quant([r["run_time_s"] for r in rs]),
            "by_field": {e_.path: _by_field(e_, rs, ok) for e_ in p.entries},
        }
    if len(p.schemes) == 2 and all(by[s] for s in p.schemes):
        a, b = p.schemes
        ea = {r["index"]: primary_rms(r, win, prim) for r in by[a]}
        eb = {r["index"]: primary_rms(r, win, prim) for r in by[b]}
        common = sorted(set(ea) & set(eb))
        summ["paired"] = {"pairs": len(common), f"{a}_better": sum(ea[i] < eb[i] for i in common),
                          f"{b}_better": sum(eb[i] < ea[i] for i in common),
                          "median_ratio": _median_ratio([ea[i] for i in common], [eb[i] for i in common])}
    (out / "summary.json").write_text(json.dumps(summ, indent=2, sort_keys=True) + "\n")
    write_csv(rows, out / "runs.csv", [r.name for r in model_task_rows(gm.tasks)])
    from ramgen.sweep.plots import sweep_figures
    sweep_figures(p, by, win, prim, out)
    return summ


def _median_ratio(a, b):
    r = [x / y for x, y in zip(a, b) if math.isfinite(x) and math.isfinite(y) and y > 0]
    return float(np.median(r)) if r else None


def _by_field(e: Entry, rs, ok) -> list:
    labels, order = field_bins(e, [r["params"][e.path] for r in rs])
    out = []
    for lb in order:
        sel = [o for o, l_ in zip(ok, labels) if l_ == lb]
        if sel:
            out.append({"value": lb, "runs": len(sel), "success_rate": sum(sel) / len(sel),
                        "wilson_95": wilson(sum(sel), len(sel))})
    return out


def flat(row: dict, names: list[str] | None = None) -> dict:
    """One CSV row: the draw, each window's RMS per task row (``rms_<row name><window>``,
    e.g. ``rms_x1_x[1,10]``; by index where ``names`` is not given) and the torque figures."""
    out = {"index": row["index"], "scheme": row["scheme"]}
    out.update({k: v for k, v in row["params"].items()})
    for w, st in row["task_errors"].items():
        for i, v in enumerate(st["rms"]):
            out[f"rms_{names[i] if names else i}{w}"] = v
    for i, v in enumerate(row["max_abs_tau"]):
        out[f"max_abs_tau_{i + 1}"] = v
    for i, v in enumerate(row["sum_abs_dtau"]):
        out[f"sum_abs_dtau_{i + 1}"] = v
    out.update(diverged=row["diverged"], diverged_at_s=row["diverged_at_s"], wall_time_s=row["wall_time_s"],
               run_time_s=row["run_time_s"])
    return out


def write_csv(rows, path: Path, names: list[str] | None = None):
    import csv
    fl = [flat(r, names) for r in sorted(rows, key=lambda r: (r["index"], r["scheme"]))]
    cols = list(dict.fromkeys(k for r in fl for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in fl:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


# --- command line ------------------------------------------------------------------------------

def add_parser(sub, finite_positive):
    p = sub.add_parser("sweep", help="Monte Carlo sweep of a scenario's [sweep] fields, on Dask")
    p.add_argument("scenario", type=Path, help="scenario TOML file with a [sweep] table")
    p.add_argument("--samples", type=int, required=True, help="number of parameter samples N")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples and the sensing noise")
    p.add_argument("--scheduler", default=None, help="address of a running Dask scheduler")
    p.add_argument("--workers", type=int, default=2,
                   help="local worker processes (default 2; 0: run serially in this process)")
    p.add_argument("--sweep", type=Path, default=None,
                   help="a TOML file with the [sweep] table to use instead of the scenario's")
    p.add_argument("--schemes", default=None, help="ram, ch or ram,ch (paired on the same samples)")
    p.add_argument("--backend", default="c", help="c | casadi")
    p.add_argument("--law", default=None, help="paper | default (RAM adaptation law)")
    p.add_argument("--rate", type=finite_positive("--rate"), default=None, help="control rate [Hz]")
    p.add_argument("--duration", type=finite_positive("--duration"), default=None, help="duration [s]")
    p.add_argument("--batch", type=int, default=None, help="runs per Dask task (default: automatic)")
    p.add_argument("--max-rms", type=finite_positive("--max-rms"), default=None,
                   help="a run succeeds when it does not diverge and its primary RMS is at most this [m]")
    p.add_argument("--generated", type=Path, default=None, metavar="DIR",
                   help="folder of generated models (default: $RAMGEN_GENERATED, else the shipped ones)")
    p.add_argument("--out", type=Path, default=Path("results/sweep"), help="output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


class Stopped(BaseException):
    """SIGTERM or SIGINT during a sweep: the finished rows are kept and the pool shut down."""

    def __init__(self, signum: int):
        self.signum, self.name = signum, signal.Signals(signum).name
        super().__init__(self.name)


def _stop(signum, frame):
    raise Stopped(signum)


def _catch_stop_signals() -> dict:
    """SIGTERM and SIGINT raise Stopped (where they are not ignored); returns the previous
    handlers to restore."""
    caught = {}
    if threading.current_thread() is not threading.main_thread():   # handlers belong to the main thread
        return caught
    for sig in (signal.SIGTERM, signal.SIGINT):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            caught[sig] = signal.signal(sig, _stop)
    return caught


def cmd_sweep(args) -> int:
    from ramgen.output import check_out
    from ramgen.scenario.parse import load_scenario
    check_out(args.out)
    if args.workers < 0:
        raise SweepError(f"ramgen sweep: --workers must be >= 0, got {args.workers}")
    if args.batch is not None and args.batch < 1:
        raise SweepError(f"ramgen sweep: --batch must be >= 1, got {args.batch}")
    if args.samples <= 0:
        raise SweepError(f"ramgen sweep: --samples must be >= 1, got {args.samples}")
    if args.schemes is None:
        schemes = (load_scenario(args.scenario).options.scheme,)
    else:
        schemes = tuple(s.strip() for s in args.schemes.split(","))
        bad = [s for s in schemes if s not in ("ram", "ch")] or ([] if len(set(schemes)) == len(schemes) else [schemes])
        if bad or not schemes:
            raise SweepError(f"ramgen sweep: --schemes: give ram, ch or ram,ch, got {args.schemes!r}")
    overrides = {"rate": args.rate, "duration": args.duration, "law": args.law}
    p = plan(args.scenario, args.samples, args.seed, schemes, args.backend, overrides, sweep_file=args.sweep)
    client = cluster = None
    stop = None
    caught = _catch_stop_signals()
    try:
        if args.scheduler or args.workers > 0:
            client, cluster = connect(args.scheduler, args.workers)
        st = run_sweep(p, args.out, client=client, workers=args.workers, batch=args.batch,
                       progress=not args.no_progress and sys.stderr.isatty(), max_rms=args.max_rms)
    except Stopped as exc:
        stop = exc
    finally:   # the worker pool shut down cleanly (no leaked processes or semaphores), not interrupted
        for sig in caught:
            signal.signal(sig, signal.SIG_IGN)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        for sig, handler in caught.items():
            signal.signal(sig, handler)
    if stop is not None:
        kept = len(read_rows(args.out / "runs.jsonl"))
        print(f"interrupted ({stop.name}): {kept} rows kept in {args.out / 'runs.jsonl'}; the same command "
              "computes the rest", file=sys.stderr)
        return 128 + stop.signum
    summ = json.loads((args.out / "summary.json").read_text())
    print(f"computed {st['computed']} runs; {st['recorded']} rows in {args.out / 'runs.jsonl'}")
    if st["samples"] > args.samples:
        print(f"note: {args.out / 'runs.jsonl'} holds {st['samples']} samples, more than --samples {args.samples}; "
              f"the summary and figures cover all {st['recorded']} rows")
    for s, v in summ["schemes"].items():
        q = v["primary_rms_m"]
        med = "-" if q["q50"] is None else f"{q['q50'] * 1e3:.3g} mm"
        print(f"{LABEL_TXT.get(s, s)}: success {v['successes']}/{v['runs']} = {100 * v['success_rate']:.1f} % "
              f"(95 % CI {100 * v['wilson_95'][0]:.1f}-{100 * v['wilson_95'][1]:.1f} %), "
              f"median primary RMS on {summ['window']} s {med}")
    print(f"wrote {args.out}/ (runs.jsonl, runs.csv, summary.json, figures)")
    return 0


LABEL_TXT = {"ram": "RAM", "ch": "C-H"}

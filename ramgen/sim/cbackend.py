"""The C backend: the generated C sources compiled once, loaded with ctypes.

The shared library is cached under ``$RAMGEN_CACHE`` (default ``~/.cache/ramgen``),
keyed by the sha256 of the sources and the compiler command, so a changed source or
flag builds a new library and an unchanged one is reused.  The whole closed loop runs
in C (``<robot>_<variant>_simulate_sensed``, ``CLoop``, a ``ramgen.sim.driver.Plant``):
no Python call per period or sub-step.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ramgen.errors import DescriptionError
from ramgen.model.loader import GeneratedModel
from ramgen.scenario.parse import Scenario
from ramgen.sim.driver import Result, Segment, drive, widths
from ramgen.sim.simulate import gains_vector, initial_state, period_inputs, plant_vector, sensing_inputs

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")
C_CHUNK = 20000   # periods per call into the C loop
_LIBS: dict = {}


class CBackendError(RuntimeError):
    pass


def cache_dir() -> Path:
    return Path(os.environ.get("RAMGEN_CACHE", Path.home() / ".cache" / "ramgen"))


def sources(gm: GeneratedModel) -> list[Path]:
    names = [f"{gm.name}_model.c", f"{gm.name}_plant.c", f"{gm.name}_sim.c"]
    names += [v["source"] for v in gm.manifest.get("c_controllers", {}).values()]
    return [gm.folder / nm for nm in sorted(names)]


def library(gm: GeneratedModel, cc: str | None = None) -> ctypes.CDLL:
    """Compile (once per source hash) and load the robot's C library."""
    cc = cc or os.environ.get("CC", "gcc")
    srcs = sources(gm)
    missing = [s for s in srcs if not s.exists()]
    if missing:
        raise CBackendError(f"{missing[0]}: generated C source missing (run `make generate`)")
    h = hashlib.sha256()
    for part in (cc, *CFLAGS):
        h.update(part.encode() + b"\0")
    for s in srcs:
        h.update(s.name.encode() + b"\0" + s.read_bytes() + b"\0")
    key = h.hexdigest()[:24]
    if key in _LIBS:
        return _LIBS[key]
    out = cache_dir() / key / f"lib{gm.name}.so"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        if shutil.which(cc) is None:
            raise CBackendError(f"C compiler {cc!r} not found (set CC)")
        with tempfile.TemporaryDirectory(dir=out.parent) as td:
            tmp = Path(td) / out.name
            objs = [Path(td) / f"{s.stem}.o" for s in srcs]
            compile_ = [cc, *(f for f in CFLAGS if f != "-shared"), "-c", "-I", str(gm.folder)]
            # one compiler per source, side by side (a kinematic tree's sources take minutes each)
            with ThreadPoolExecutor(max_workers=max(1, min(len(srcs), os.cpu_count() or 1))) as pool:
                runs = list(pool.map(lambda so: subprocess.run([*compile_, "-o", str(so[1]), str(so[0])],
                                                               capture_output=True, text=True), zip(srcs, objs)))
            runs.append(subprocess.run([cc, *CFLAGS, "-o", str(tmp), *map(str, objs), "-lm"],
                                       capture_output=True, text=True) if all(r.returncode == 0 for r in runs)
                        else next(r for r in runs if r.returncode != 0))
            p = runs[-1]
            if p.returncode != 0:
                raise CBackendError(f"compiling the generated C failed: {p.stderr.strip().splitlines()[:1]}")
            os.replace(tmp, out)
    lib = ctypes.CDLL(str(out))
    _LIBS[key] = lib
    return lib


def ptr(a: np.ndarray | None):
    """A double* to a contiguous float array (NULL for None)."""
    return None if a is None else a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def c_function(sc: Scenario, suffix: str, restype):
    """``<robot>_<variant><suffix>`` of the scenario's variant in the robot's C library."""
    cvars = sc.model.manifest.get("c_controllers", {})
    if sc.options.tag not in cvars:
        raise DescriptionError(sc.source, "--backend",
                               f"the C backend has {', '.join(sorted(cvars))}; not {sc.options.tag}")
    fn = getattr(library(sc.model), cvars[sc.options.tag]["c_name"] + suffix)
    fn.restype = restype
    return fn


def c_step(sc: Scenario):
    """``<robot>_<variant>_step_flat`` with its work memory bound (one buffer of the
    manifest's ``work_size`` doubles, kept for the closure's life): ``step(state, inputs, gains,
    tau, diag)`` with double pointers, returning the status."""
    fn = c_function(sc, "_step_flat", ctypes.c_int)
    size = sc.model.manifest["c_controllers"][sc.options.tag].get("work_size")
    if size is None:
        raise CBackendError(f"{sc.model.folder}: generated before the work struct; run `ramgen generate` again")
    work = np.zeros(size)
    return lambda state, inputs, gains, tau, diag: fn(state, inputs, gains, tau, diag, ptr(work))


class CLoop:
    """The generated C loop (controller, RK4 plant and sensing in C), chunk by chunk: each
    chunk a multiple of the vision period, run one period longer to read the state it ends
    in (q, qd, the controller state and the sensing state), so memory stays bounded.
    ``states=False`` records only [tau, diagnostics, x] per period (what the metrics of a
    sweep read): q, qd and the controller state come back as arrays of width 0."""
    label, meta = " (C)", {"backend": "c"}

    def __init__(self, sc: Scenario, states: bool = True):
        se, c = sc.sensing, np.ascontiguousarray
        self.sc, self.states, self.fn = sc, states, c_function(sc, "_simulate_sensed", ctypes.c_long)
        self.ns, self.ny = widths(sc)
        self.nzc = self.ns + se.state_size(sc.model.n, sc.model.m)
        self.nz, self.chunk = self.nzc if states else 0, max(1, C_CHUNK // sc.vision_every) * sc.vision_every
        self.st, self.g, self.pp = c(initial_state(sc)), c(gains_vector(sc)), c(plant_vector(sc))
        noise, s_sense = sensing_inputs(sc)
        self.noise, self.s_sense = None if noise is None else c(noise), c(s_sense)
        self.res = c(se.resolution()) if se.quantized else None
        self.vel_a = se.filter_coefficient(sc.h) if se.filtered else -1.0
        self.q, self.qd, self.reason = c(sc.q0, dtype=float), c(sc.qd0, dtype=float), ctypes.c_int(0)

    def advance(self, k0: int, count: int) -> Segment:
        sc, se, c = self.sc, self.sc.sensing, count
        run = c + 1 if k0 + c < sc.steps else c   # the extra period's Z row is the next chunk's start
        W = np.ascontiguousarray(period_inputs(sc, k0, run, None)[:1 + 3 * sc.model.m].T)
        Z = np.full((run, self.nzc), np.nan) if self.states or run > c else None
        Y = np.full((run, self.ny), np.nan)
        noise = None if self.noise is None else np.ascontiguousarray(self.noise[k0:k0 + run])
        done = self.fn(ctypes.c_long(run), ctypes.c_int(sc.substeps), ctypes.c_int(sc.vision_every),
                       ctypes.c_int(se.vision_latency), ctypes.c_double(sc.tau_max), ptr(self.st), ptr(self.g),
                       ptr(self.pp), ptr(self.q), ptr(self.qd), ptr(W), ptr(noise), ptr(self.res),
                       ctypes.c_double(self.vel_a), ctypes.c_double(sc.h), ptr(self.s_sense), ptr(Z), ptr(Y),
                       ctypes.byref(self.reason))
        if done < 0:
            raise CBackendError(f"{self.fn.__name__} refused its arguments")
        stopped = self.reason.value != 0 and done <= c   # (a stop in the extra period: the next chunk's)
        rows = max(done, 1) if stopped else c
        ok = np.ones(rows, bool)
        ok[-1] = not (stopped and self.reason.value == 1)   # 1: non-finite, or an error status of a C step
        if not stopped and run > c:
            zn, n, ns = Z[c].copy(), sc.model.n, self.ns
            self.q, self.qd, self.st, self.s_sense = zn[:n], zn[n:2 * n], zn[2 * n:ns], zn[ns:]
        return Segment(Z[:rows] if self.states else np.empty((rows, 0)), Y[:rows], ok)


def simulate_c(sc: Scenario, progress=False, save_every: int = 1, states: bool = True) -> Result:
    """The closed-loop run of ramgen.sim.simulate.simulate in C (``CLoop``); the same Result."""
    return drive(sc, lambda: CLoop(sc, states), progress, save_every)

"""The C backend: the generated C sources compiled once, loaded with ctypes.

The shared library is cached under ``$RAMGEN_CACHE`` (default ``~/.cache/ramgen``),
keyed by the sha256 of the sources and the compiler command, so a changed source or
flag builds a new library and an unchanged one is reused.  The whole closed loop runs
in C (``<robot>_<variant>_simulate``): no Python call per period or sub-step.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ramgen.errors import DescriptionError
from ramgen.control.layouts import diag_layout, state_layout
from ramgen.model.loader import GeneratedModel
from ramgen.scenario.parse import Scenario
from ramgen.sim.simulate import Progress, Recorder, drive_inputs, gains_vector, initial_state, plant_vector, sensing_inputs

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
            cmd = [cc, *CFLAGS, "-I", str(gm.folder), "-o", str(tmp), *map(str, srcs), "-lm"]
            p = subprocess.run(cmd, capture_output=True, text=True)
            if p.returncode != 0:
                raise CBackendError(f"compiling the generated C failed: {p.stderr.strip().splitlines()[:1]}")
            os.replace(tmp, out)
    lib = ctypes.CDLL(str(out))
    _LIBS[key] = lib
    return lib


def _ptr(a: np.ndarray | None):
    if a is None:
        return None
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def simulate_c(sc: Scenario, progress=False, save_every: int = 1, states: bool = True):
    """The closed-loop run of ramgen.sim.simulate.simulate, in C; returns the same Result.

    The C loop runs chunk by chunk (each a multiple of the vision period, one period
    longer than the chunk to read the state it ends in: q, qd, the controller state and the
    sensing state), so memory stays bounded.  ``states=False`` records only
    [tau, diagnostics, x] per period (what the metrics of a sweep read): q, qd and the
    controller state come back as arrays of width 0."""
    gm, opts = sc.model, sc.options
    cvars = gm.manifest.get("c_controllers", {})
    if opts.tag not in cvars:
        raise DescriptionError(sc.source, "--backend",
                               f"the C backend has {', '.join(sorted(cvars))}; not {opts.tag}")
    lib = library(gm)
    fn = getattr(lib, f"{cvars[opts.tag]['c_name']}_simulate_sensed")
    fn.restype = ctypes.c_long
    n, m = gm.n, gm.m
    SL, DL = state_layout(gm, opts), diag_layout(gm)
    K = sc.steps
    se = sc.sensing
    nz, ny = 2 * n + SL.size + se.state_size(n, m), n + DL.size + m
    chunk = max(1, C_CHUNK // sc.vision_every) * sc.vision_every
    rec = Recorder(sc, nz if states else 0, ny, save_every)
    st = np.ascontiguousarray(initial_state(sc))
    g = np.ascontiguousarray(gains_vector(sc))
    pp = np.ascontiguousarray(plant_vector(sc))
    noise, s_sense = sensing_inputs(sc)
    noise = None if noise is None else np.ascontiguousarray(noise)
    res = np.ascontiguousarray(se.resolution()) if se.quantized else None
    s_sense = np.ascontiguousarray(s_sense)
    vel_a = se.filter_coefficient(sc.h) if se.filtered else -1.0
    q, qd = np.ascontiguousarray(sc.q0, dtype=float), np.ascontiguousarray(sc.qd0, dtype=float)
    reason = ctypes.c_int(0)
    bar = Progress(K, f"{opts.tag} {sc.rate:g} Hz (C)", progress)
    wall0 = time.perf_counter()
    k, diverged, when, why = 0, False, None, ""
    while k < K:
        c = min(chunk, K - k)
        run = c + 1 if k + c < K else c   # the extra period's Z row is the next chunk's start
        t, xd, xv, xa = drive_inputs(sc, k, run)
        W = np.ascontiguousarray(np.vstack([t, xd.T, xv.T, xa.T]).T)
        Z = np.full((run, nz), np.nan) if states or run > c else None
        Y = np.full((run, ny), np.nan)
        w_noise = None if noise is None else np.ascontiguousarray(noise[k:k + run])
        done = fn(ctypes.c_long(run), ctypes.c_int(sc.substeps), ctypes.c_int(sc.vision_every),
                  ctypes.c_int(se.vision_latency), ctypes.c_double(sc.tau_max), _ptr(st), _ptr(g), _ptr(pp),
                  _ptr(q), _ptr(qd), _ptr(W), _ptr(w_noise), _ptr(res), ctypes.c_double(vel_a),
                  ctypes.c_double(sc.h), _ptr(s_sense), _ptr(Z), _ptr(Y), ctypes.byref(reason))
        if done < 0:
            raise CBackendError(f"{cvars[opts.tag]['c_name']}_simulate refused its arguments")
        rows = lambda j: Z[:j] if states else np.empty((j, 0))  # noqa: E731
        if reason.value != 0 and done <= c:
            diverged, when = True, float(t[done - 1])
            why = {1: "non-finite value", 2: f"|tau| > {sc.tau_max:g} N m"}.get(reason.value, "error")
            rec.add(k, rows(done), Y[:done])
            break
        rec.add(k, rows(c), Y[:c])
        if run > c:
            zn = Z[c]
            q = np.ascontiguousarray(zn[:n])
            qd = np.ascontiguousarray(zn[n:2 * n])
            st = np.ascontiguousarray(zn[2 * n:2 * n + SL.size])
            s_sense = np.ascontiguousarray(zn[2 * n + SL.size:])
        k += c
        bar.update(k)
    bar.close()
    r = rec.result(diverged, when, why, time.perf_counter() - wall0)
    r.meta["backend"] = "c"
    return r

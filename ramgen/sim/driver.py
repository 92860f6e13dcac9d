"""The closed-loop driver: one step loop over a ``Plant``, one recorder, one verdict rule.

A plant advances the closed loop (the controller step held over the period h, the plant's
dynamics, the sensing model) over a chunk of periods per call and hands back a ``Segment``.
The plants: the built-in RK4 plant under the CasADi step (``ramgen.sim.simulate``, a
``mapaccum`` over 250 periods a call), the generated C loop (``ramgen.sim.cbackend``, 20000
a call) and MuJoCo under the CasADi or C step (``ramgen.sim.mujoco_plant``, period by
period); ``ramgen.sim.run`` picks one by name.  ``drive`` owns the chunks, the progress
line, the recording (every ``save_every``-th period, the torque statistics of all) and the
verdict.  ``wall_time`` runs from building the plant to its last period.

The verdict, one rule for every plant and backend: period k diverged when
  - a value is non-finite -- the period's command tau, diagnostics or task values x, or the
    state it ends in (q, qd, controller state, sensing state) -- or the plant refused to
    advance (a generated C step or plant returned an error status; MuJoCo met a bad state):
    reason "non-finite value", or "non-finite value (MuJoCo: <its warning>)";
  - else the command or the law's torque before shaping and limits (``diag["tau"]``)
    exceeds ``[limits] tau_max`` on a joint: reason "|tau| > <tau_max> N m".
The first such period ends the run: ``diverged_at`` = k h, the rows through period k are kept.
This was the CasADi loop's rule, and the generated C loop's (it stops itself at that period,
status first, then the cap); the MuJoCo loop now follows it too: it checks the sensing
state it ends in, and a period over the cap is advanced like any (a refusal there is a
non-finite verdict, as on the built-in plant), where before it stopped short of it.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from ramgen.control.layouts import diag_layout, state_layout
from ramgen.scenario.parse import Scenario

MAX_STEPS = 10 ** 8   # periods in one run; longer requests are refused up front


@dataclass
class Result:
    scenario: Scenario
    t: np.ndarray            # (K,) time at the start of each period
    q: np.ndarray            # (K, n)
    qd: np.ndarray
    x: np.ndarray            # (K, m) true task values
    xd: np.ndarray           # (K, m) desired
    tau: np.ndarray          # (K, n) commanded torque
    diag: dict               # name -> (K, ...) controller diagnostics
    state: dict              # name -> (K, ...) controller state at the start of each period
    diverged: bool = False
    diverged_at: float | None = None
    divergence_reason: str = ""
    wall_time: float = 0.0
    meta: dict = field(default_factory=dict)


@dataclass
class Segment:
    """A plant's periods k0, k0 + 1, ...: Z rows [q, qd, state, sensing state] at each start
    (width 0: not recorded), Y rows [tau, diag, x], ``ok`` False where the end state is
    non-finite or the plant refused it (``note``: why, for the last row)."""
    Z: np.ndarray
    Y: np.ndarray
    ok: np.ndarray
    note: str = ""


class Plant(Protocol):
    label: str     # added to the progress line's variant and rate, e.g. " (C)"
    chunk: int     # periods per ``advance``
    nz: int        # width of the recorded Z rows
    meta: dict     # added to Result.meta

    def advance(self, k0: int, count: int) -> Segment:
        """Periods k0 .. k0 + count - 1 on from the last call's end; may stop at a period not ok."""


def widths(sc: Scenario) -> tuple[int, int]:
    """(2n + controller state size, n + diagnostics + m): a Z row before its sensing state, a Y row."""
    gm = sc.model
    return 2 * gm.n + state_layout(gm, sc.options).size, gm.n + diag_layout(gm).size + gm.m


class Verdict:
    """The verdict rule of the module docstring: ``Verdict(sc)(segment)`` is (index of the
    segment's first diverged period, reason) or None."""

    def __init__(self, sc: Scenario):
        self.n, self.o, self.cap = sc.model.n, sc.model.n + diag_layout(sc.model).offsets["tau"], sc.tau_max

    def __call__(self, seg: Segment) -> tuple[int, str] | None:
        n, o, Y = self.n, self.o, seg.Y
        finite = np.isfinite(Y).all(axis=1) & seg.ok
        bad = ~finite | (np.abs(Y[:, :n]) > self.cap).any(axis=1) | (np.abs(Y[:, o:o + n]) > self.cap).any(axis=1)
        if not bad.any():
            return None
        j = int(np.argmax(bad))
        if finite[j]:
            return j, f"|tau| > {self.cap:g} N m"
        return j, "non-finite value" + (f" ({seg.note})" if seg.note and j == len(Y) - 1 else "")


def drive(sc: Scenario, make_plant: Callable[[], Plant], progress: bool | str = True, save_every: int = 1) -> Result:
    """The closed-loop run of a scenario on the plant ``make_plant()`` builds."""
    wall0 = time.perf_counter()
    plant, K, verdict = make_plant(), sc.steps, Verdict(sc)
    rec = Recorder(sc, plant.nz, save_every)
    bar = Progress(K, f"{sc.options.tag} {sc.rate:g} Hz{plant.label}", progress)
    k, v = 0, None
    while k < K and v is None:
        c = min(plant.chunk, K - k)
        seg = plant.advance(k, c)
        v = verdict(seg)
        rows = c if v is None else v[0] + 1
        if len(seg.Y) < rows:
            raise RuntimeError(f"the plant stopped after {len(seg.Y)} of {c} periods with no diverged period")
        rec.add(k, seg.Z[:rows], seg.Y[:rows])
        k += rows
        bar.update(k)
    bar.close()
    r = rec.result(v is not None, None if v is None else float((k - 1) * sc.h), v[1] if v else "",
                   time.perf_counter() - wall0)
    r.meta.update(plant.meta)
    return r


class Progress:
    """A one-line progress bar on stderr (elapsed time and ETA), shown only for runs longer
    than a second."""

    def __init__(self, total: float, label: str, enabled: bool = True):
        self.total, self.label, self.enabled = total, label, enabled and sys.stderr.isatty() or enabled == "force"
        self.t0 = time.perf_counter()
        self.shown = False

    def update(self, done: float):
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        if el < 1.0 and not self.shown:
            return
        self.shown = True
        frac = min(1.0, done / self.total)
        bar = "#" * int(30 * frac)
        eta = el * (1 - frac) / frac if frac > 0 else float("nan")
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}%  {el:6.1f} s, ETA {eta:6.1f} s ")
        sys.stderr.flush()

    def close(self):
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


class Recorder:
    """Collects the per-period rows Z = [q, qd, state, sensing state] and Y = [tau, diag, x]
    chunk by chunk: keeps every ``save_every``-th period (memory bounded by the stored rows,
    not by the run's length) and the torque statistics of every period."""

    def __init__(self, sc: Scenario, nz: int, save_every: int = 1):
        self.sc, self.every, self.n = sc, int(save_every), sc.model.n
        rows = -(-sc.steps // self.every)
        self.idx = np.arange(rows) * self.every
        self.t = self.idx * sc.h
        self.xd = sc.desired(self.t)[0]
        self.Z = np.full((rows, nz), np.nan)
        self.Y = np.full((rows, widths(sc)[1]), np.nan)
        self.tau_max = np.zeros(self.n)
        self.tau_dsum = np.zeros(self.n)
        self.tau_last = None

    def add(self, k0: int, Zc: np.ndarray, Yc: np.ndarray):
        """Rows of periods k0, k0 + 1, ... (period-major)."""
        first = (-k0) % self.every
        sel = slice(first, len(Zc), self.every)
        r0 = (k0 + first) // self.every
        zs, ys = Zc[sel], Yc[sel]
        self.Z[r0:r0 + len(zs)] = zs
        self.Y[r0:r0 + len(ys)] = ys
        tau = Yc[:, :self.n]
        tau = tau[np.isfinite(tau).all(axis=1)]
        if len(tau):
            self.tau_max = np.maximum(self.tau_max, np.abs(tau).max(axis=0))
            seq = tau if self.tau_last is None else np.vstack([self.tau_last, tau])
            self.tau_dsum += np.abs(np.diff(seq, axis=0)).sum(axis=0)
            self.tau_last = tau[-1:]

    def result(self, diverged, when, reason, wall) -> Result:
        sc, n, Z, Y = self.sc, self.n, self.Z, self.Y
        gm, opts = sc.model, sc.options
        SL, DL = state_layout(gm, opts), diag_layout(gm)
        st, dg = Z[:, 2 * n:2 * n + SL.size], Y[:, n:n + DL.size]
        return Result(scenario=sc, t=self.t, q=Z[:, :n], qd=Z[:, n:2 * n], x=Y[:, n + DL.size:], xd=self.xd,
                      tau=Y[:, :n], diag={b.name: dg[:, DL.slice(b.name)] for b in DL.blocks},
                      state={b.name: st[:, SL.slice(b.name)] for b in SL.blocks}, diverged=diverged,
                      diverged_at=when, divergence_reason=reason, wall_time=wall,
                      meta={"substeps": sc.substeps, "scheme": opts.scheme, "law": opts.law,
                            "resolution": opts.resolution, "rate": sc.rate, "save_every": self.every,
                            "max_abs_tau": self.tau_max.tolist(), "sum_abs_dtau": self.tau_dsum.tolist()})


def row_bytes(sc: Scenario) -> int:
    """Bytes a stored period takes (t, x_d, Z and Y rows)."""
    return 8 * (1 + 2 * sc.model.m + sum(widths(sc)))

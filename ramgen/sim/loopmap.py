"""The closed loop as it runs, with the sensing's dynamics: its period map linearized along a run.

The sampled-loop check (``ramgen.control.gaincheck``) analyses each loop on its own, about the
desired path, with ideal sensing.  What it cannot see is a loop that only the sensing closes:
the velocity filter's and the camera latency's lag inside the joint loop, and the estimates'
drift under the sensor noise, which changes the loop's gain as the run goes on (the welding
arm's ~250 Hz wrist mode: with 2^16-count encoders and a 200 Hz velocity filter the coupling
estimate drifts with the velocity noise, which its regressor and s_q share, and with a wide
consistency ball, rho_dk = 0.4, that mode turns unstable after ~5 s).  This module takes the
loop whole: one control period of the built-in plant, the scenario's sensing (the delay line of
the camera images, the velocity filter of the sensing model or the step's own estimator) and
the controller step, composed as the simulator composes them (``ramgen.sim.simulate.closed_loop``)
and differentiated exactly (CasADi) in its **fast states**: q, q', the sensing's delay line and
filter, and the controller's filter and memory states (``FAST``).  The estimates, their gains and
the regressor filters are held: they move on the adaptation's time scale, far below the
frequencies this looks at.

The operating points are the states of the scenario's own run, with its sensing (camera noise,
encoder rounding), every ``every`` seconds: the estimates there carry the drift the noise drove.
The encoder rounding and the camera noise are left out of the derivative (the rounding's
derivative is zero almost everywhere: it is noise, not dynamics).

Per sample, of the eigenvalues of the fast map, the slow cluster |lambda - 1| <= SLOW (modes
below ~16 Hz at 1 kHz: the task loops and the integrators) is set aside; the largest modulus
of the rest is the sample's radius, its frequency |arg lambda| / (2 pi h).

The run is the scenario's, then HOLD more seconds with the end of the desired motion held.
The linear finding is the largest radius over the second half of that hold (the loop at rest
at the path's end, after the noise has driven the estimates for longest); the run's own is the
growth of its velocity content above ~50 Hz from the hold's first half to its second, per joint
(``hold_growth``).  A frozen-time map of a time-varying loop can reach 1 without the loop
growing: on 100 shifted seams with the shipped gains a quarter had hold radii of 1.005-1.17 and
no oscillation over 60 s (their high-frequency content fell, 0.095 -> 0.039 rad/s at the
worst).  So: a radius >= 1 and a growth above GROWTH (1.2) together are refused (a mode that
grows, seen growing); either alone, a radius above WARN, or a radius >= 1 along the motion, is
warned about.

Measured (scenarios/panda_weld.toml with L_dk = 1.2, 2^16 counts, a 200 Hz filter, 0.3 mm
camera noise, one period of latency; 10 s and 10 s held, every 0.1 s), against 60 s runs of the
same loop (clipped share of every 10 s, wrist velocity content above ~50 Hz):

    rho_dk   motion max   hold, last 5 s   60 s run
    0.4      1.12         1.34             clips 35 % of [10, 20] s
    0.2      1.02         1.07             clips 22 % of [20, 30] s, 60 % after 30 s
    0.1      0.975        0.91             none; the wrist content falls 0.046 -> 0.034
    0.02     1.06         0.91             none; 0.055 -> 0.011
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ramgen.control.gaincheck import Finding
from ramgen.control.layouts import state_layout
from ramgen.scenario.sensing import Sensing
from ramgen.sim.simulate import closed_loop, gains_vector, period_inputs_size, plant_vector

FAST = ("y_d", "x_f", "tau_prev", "shape", "v_f", "s_f", "q_m", "v_q")   # the controller's fast states
SLOW = 0.1     # |lambda - 1| at or below this: a slow mode (below ~16 Hz at 1 kHz), set aside
WARN = 0.95    # a fast mode's modulus above this is warned about
GROWTH = 1.2   # the run's high-frequency velocity content, second half of the hold over the first: grows
EVERY = 0.1    # s between operating points
HOLD = 10.0    # s the run goes on with the desired motion's end held; the verdict is on its second half


@dataclass
class SensedLoop:
    t: np.ndarray          # the samples' times [s]
    radius: np.ndarray     # the largest modulus of the fast modes at each
    freq: np.ndarray       # that mode's frequency [Hz]
    h: float
    end: float             # the scenario's duration: the hold after it is [end, end + hold]
    hold: float
    growth: np.ndarray     # per joint: the run's velocity content above ~50 Hz, hold's 2nd half / 1st
    diverged_at: float | None

    def _worst(self, mask) -> int:
        idx = np.flatnonzero(mask)
        return int(idx[np.argmax(self.radius[idx])]) if len(idx) else -1

    @property
    def judged(self) -> int:
        """The sample with the largest radius over the hold's second half (-1: none)."""
        return self._worst(self.t >= self.end + self.hold / 2)

    @property
    def moving(self) -> int:
        """The sample with the largest radius along the motion."""
        return self._worst(self.t < self.end)

    def finding(self) -> Finding:
        k, km = self.judged, self.moving
        r = float(self.radius[k]) if k >= 0 else 0.0
        rm = float(self.radius[km]) if km >= 0 else 0.0
        g = float(np.nanmax(self.growth))
        if self.diverged_at is not None:
            sev, r, k = "refuse", math.inf, -1
        else:   # a mode at or past 1 and a growing oscillation in the run: both, refused; one, warned
            sev = ("refuse" if r >= 1 and g > GROWTH else
                   "warn" if r > WARN or rm >= 1 or g > GROWTH else "ok")
        at = float(self.t[k]) if k >= 0 else (self.diverged_at if self.diverged_at is not None else None)
        moving = (rm, float(self.t[km]) if km >= 0 else None, float(self.freq[km]) if km >= 0 else 0.0)
        j = int(np.nanargmax(self.growth))
        return Finding("sensed loop", "sensing", r, 1.0, math.inf, self.h, sev, at,
                       f"{self.freq[k] if k >= 0 else 0.0:.0f}",
                       extra={"moving": moving, "end": self.end, "growth": g, "growth_joint": j + 1})


def linear_sensing(se: Sensing) -> Sensing:
    """The sensing's dynamics without its noise: latency and the velocity filter, no rounding."""
    return Sensing(vision_latency=se.vision_latency, velocity_cutoff_hz=se.velocity_cutoff_hz,
                   velocity_in_step=se.velocity_in_step)


def fast_indices(sc, se: Sensing) -> np.ndarray:
    """Indices of the fast states in the loop state z = [q, qd, controller state, sensing state]."""
    gm = sc.model
    SL = state_layout(gm, sc.options)
    n = gm.n
    ns = 2 * n + SL.size
    idx = list(range(2 * n))
    for name in FAST:
        if name in SL.by_name:
            sl = SL.slice(name)
            idx += range(2 * n + sl.start, 2 * n + sl.stop)
    idx += range(ns, ns + se.state_size(n, gm.m))
    return np.array(idx, dtype=int)


def jacobian_function(sc) -> tuple[ca.Function, np.ndarray, Sensing]:
    """(z, w, gains, plant) -> d z_next[fast] / d z[fast] of one period, the fast indices, the sensing."""
    gm, lin = sc.model, linear_sensing(sc.sensing)
    F, nz = closed_loop(gm, sc.options, sc.substeps, None, lin, sc.h)
    fast = fast_indices(sc, lin)
    z = ca.MX.sym("z", nz)
    w = ca.MX.sym("w", period_inputs_size(gm, lin))
    zg, zp = ca.MX.sym("gains", len(gains_vector(sc))), ca.MX.sym("plant", len(plant_vector(sc)))
    dz = ca.MX.sym("dz", len(fast))
    E = ca.DM(ca.Sparsity.triplet(nz, len(fast), [int(i) for i in fast], list(range(len(fast)))), 1.0)
    z_next, _ = F(z + ca.mtimes(E, dz), w, zg, zp)
    J = ca.jacobian(ca.mtimes(E.T, z_next), dz)
    J = ca.substitute(J, dz, ca.DM.zeros(len(fast)))
    return ca.Function("fast_map", [z, w, zg, zp], [J]), fast, lin


def fast_radius(J: np.ndarray, h: float) -> tuple[float, float]:
    """(largest modulus, its frequency [Hz]) of the eigenvalues of J outside the slow cluster."""
    ev = np.linalg.eigvals(J)
    fast = ev[np.abs(ev - 1) > SLOW]
    if not len(fast):
        return 0.0, 0.0
    i = int(np.argmax(np.abs(fast)))
    return float(abs(fast[i])), float(abs(np.angle(fast[i])) / (2 * math.pi * h))


def operating_points(sc, r, lin: Sensing, every: float = EVERY):
    """(k, z, w) along the run ``r`` every ``every`` s: the run's q, qd and controller state; the
    sensing state as the noise-free sensing would hold it there (the images of the run's last
    periods, the previous period's q and its velocity)."""
    gm = sc.model
    SL = state_layout(gm, sc.options)
    kb = plant_vector(sc)[_plant_slice(gm)]
    fx = gm.f("x")
    xd, xv, xa = sc.desired(r.t)
    stride = max(1, int(round(every / (sc.h * _save_every(r)))))
    ok = np.isfinite(r.tau).all(axis=1)
    for k in range(max(stride, lin.tail + 1), len(r.t), stride):
        if not ok[k]:
            break
        st = SL.pack({b.name: np.asarray(r.state[b.name][k]).reshape(b.rows, b.cols) for b in SL.blocks})
        parts = [np.asarray(fx(r.q[k - j], kb)).ravel() for j in range(lin.tail, 0, -1)] if lin.vision_latency \
            else [np.asarray(fx(r.q[k - 1], kb)).ravel()]
        if lin.filtered:
            parts += [r.q[k - 1], r.qd[k - 1]]
        z = np.concatenate([r.q[k], r.qd[k], st, *parts])
        vis = 1.0 if (int(round(r.t[k] / sc.h)) % sc.vision_every == 0) else 0.0
        w = np.concatenate([[r.t[k]], xd[k], xv[k], xa[k], [vis]])
        yield k, z, w


def _save_every(r) -> int:
    return int(r.meta.get("save_every", 1)) if isinstance(getattr(r, "meta", None), dict) else 1


def _plant_slice(gm):
    from ramgen.sim.plant import plant_layout
    return plant_layout(gm).slice("theta_kb")


def high_frequency(r, t0: float, t1: float) -> np.ndarray:
    """RMS per joint of the velocity's change over 3 periods on [t0, t1): its content above
    ~50 Hz at 1 kHz (the change over 3 periods passes 1/(6h) and up), where a fast mode shows."""
    mk = (r.t >= t0) & (r.t < t1) & np.isfinite(r.qd).all(axis=1)
    v = r.qd[mk]
    return np.sqrt(np.mean((v[3:] - v[:-3]) ** 2, axis=0)) if len(v) > 6 else np.full(r.qd.shape[1], np.nan)


def hold_growth(r, end: float, hold: float) -> np.ndarray:
    """The run's high-frequency velocity content over the hold's second half against its first."""
    a, b = high_frequency(r, end, end + hold / 2), high_frequency(r, end + hold / 2, end + hold)
    return b / np.maximum(a, 1e-300)


def run_with_states(sc):
    """The scenario's run (its sensing included), controller states stored every period: the C
    backend where a compiler is there, else the CasADi loop."""
    from ramgen.sim.cbackend import CBackendError, simulate_c
    try:
        return simulate_c(sc)
    except (CBackendError, OSError):   # no compiler: the CasADi loop (same arithmetic, slower)
        from ramgen.sim.simulate import simulate
        return simulate(sc, progress=False)


def sensed_loop(sc, every: float = EVERY, hold: float = HOLD, run=None, jac=None) -> SensedLoop:
    """The fast map's radius along the scenario's run and ``hold`` s more with the end held
    (module docstring).  ``run``: a run of ``sc`` with its duration extended by ``hold`` and
    states every period (default: simulated now); ``jac``: a ``jacobian_function(sc)`` to reuse
    (it depends on the robot, the variant, the sensing's dynamics and the rate, not on the
    gains' values)."""
    end = sc.duration
    sc = dataclasses.replace(sc, duration=end + hold)
    r = run if run is not None else run_with_states(sc)
    fn, _, lin = jac or jacobian_function(sc)
    g, p = gains_vector(sc), plant_vector(sc)
    ts, rad, fr = [], [], []
    for k, z, w in operating_points(sc, r, lin, every):
        rr, f = fast_radius(np.asarray(fn(z, w, g, p)), sc.h)
        ts.append(r.t[k]); rad.append(rr); fr.append(f)
    ok = np.isfinite(r.tau).all(axis=1)
    return SensedLoop(np.array(ts), np.array(rad), np.array(fr), sc.h, end, hold, hold_growth(r, end, hold),
                      float(r.t[np.argmin(ok)]) if not ok.all() else None)


"""The MuJoCo plant: the robot as an independent dynamics engine, ``[plant] engine = "mujoco"``.

The robot is loaded into MuJoCo from the MJCF that ``ramgen.sim.mjcf`` writes from its robot
file (the tool welded to the tip link, no geoms, no joint damping, armature, friction loss
or contacts, the robot file's gravity).  Each control period holds the command (ZOH) on
one torque motor per joint, clipped by MuJoCo to the actuator limits of ``[limits]
torque``, and advances with ``substeps`` calls of ``mj_step`` under MuJoCo's RK4
integrator at dt = h / substeps.  The disturbance of eq. 69 enters as the generalized
force ``qfrc_applied``, written by a control callback at every RK4 stage from that stage's
time and velocity (as the built-in plant evaluates it), so both plants integrate the same
ODE with the same method.  The task values are read from MuJoCo's sites (``ramgen.sim.mjcf``
puts one at every frame a task reads) and pass through the same sensing model as the
built-in plant's (``ramgen.sim.simulate.sense``).

The true inertial parameters are the robot file's, with ``[plant.tool]``'s true tool for
a planar chain; a plant theta_d given only as a vector (no physical bodies behind it) has
no MuJoCo model and is refused.  The controller runs either as its CasADi step
(``backend="casadi"``) or as the generated C step (``backend="c"``, ``<ctrl>_step_flat``
through ctypes); the loop itself (``MujocoLoop``, a ``ramgen.sim.driver.Plant``) is
Python, one MuJoCo call per sub-step.
"""
from __future__ import annotations

import contextlib
import ctypes
import math

import casadi as ca
import numpy as np

from ramgen import tasks as registry
from ramgen.control.layouts import diag_layout
from ramgen.errors import DescriptionError
from ramgen.sim.mjcf import robot_file, robot_mjcf
from ramgen.scenario.parse import Scenario
from ramgen.sim.driver import Result, Segment, Verdict, drive, widths
from ramgen.sim.mjcf import robot_file, robot_mjcf
from ramgen.sim.simulate import (CHUNK, controller_function, gains_vector, initial_state, period_inputs,
                                 period_inputs_size, sense, sensing_inputs)

ENGINE = "mujoco"


def _mujoco():
    try:
        import mujoco
    except ImportError:  # pragma: no cover - a core dependency
        raise DescriptionError("<install>", "mujoco", "the MuJoCo plant needs the mujoco package "
                               "(pip install mujoco)") from None
    return mujoco


def task_specs(gm) -> list[tuple]:
    """Per task: (kind, site names, rows) to read from MuJoCo's sites, in the model's order
    (its kind's mujoco_planar / mujoco_spatial, ramgen.tasks)."""
    if "urdf" not in gm.manifest:
        return [(t["kind"], *registry.kind(t["kind"]).mujoco_planar(t)) for t in gm.tasks]
    from ramgen.describe.load import load_robot
    robot = load_robot(robot_file(gm))
    names = [j.name for j in robot.joints]
    return [(t.kind, *registry.kind(t.kind).mujoco_spatial(t, names)) for t in robot.tasks]


class MujocoPlant:
    """One MuJoCo model and data of a scenario's robot, advanced one control period at a time."""

    def __init__(self, gm, h: float, substeps: int, disturbance: dict, tau_limit=None, tool: dict | None = None,
                 source: str = "<plant>"):
        mj = self.mj = _mujoco()
        self.n, self.substeps = gm.n, int(substeps)
        self.dt = h / self.substeps
        self.xml = robot_mjcf(gm, self.dt, tool=tool, tau_limit=tau_limit)
        self.model = mj.MjModel.from_xml_string(self.xml)
        self.data = mj.MjData(self.model)
        if self.model.nv != gm.n or self.model.nu != gm.n:
            raise DescriptionError(source, "plant.engine", f"the MuJoCo model has {self.model.nv} joints, "
                                   f"the generated {gm.name!r} {gm.n}")
        d = disturbance
        per_joint = [np.broadcast_to(np.asarray(d[k], dtype=float), (gm.n,)).tolist()
                     for k in ("viscous", "coulomb", "bias", "amplitude")]
        self._rows = list(zip(*per_joint))   # (viscous, coulomb, bias, amplitude) per joint
        self.omega = 2 * np.pi * d["frequency_hz"]
        names = [self.model.site(i).name for i in range(self.model.nsite)]
        self.tasks = [(registry.kind(kind).mujoco_read, [names.index(s) for s in sites], rows)
                      for kind, sites, rows in task_specs(gm)]
        self._qvel, self._applied = self.data.qvel, self.data.qfrc_applied   # views into mjData
        W = mj.mjtWarning
        self._bad = [self.data.warning[int(w)] for w in (W.mjWARN_BADQPOS, W.mjWARN_BADQVEL, W.mjWARN_BADQACC,
                                                               W.mjWARN_BADCTRL)]
        self.last_warning = ""
        self._warnings = self._warning_count()

    @classmethod
    def for_scenario(cls, sc: Scenario) -> "MujocoPlant":
        """The plant of a scenario: its robot, period, sub-steps, disturbance, limits and true tool."""
        if sc.plant_theta_d is not None:
            raise DescriptionError(sc.source, "plant.engine", "the MuJoCo plant takes its bodies from the robot "
                                   "file; a true theta_d without physical bodies has no MuJoCo model")
        return cls(sc.model, sc.h, sc.substeps, sc.disturbance, sc.tau_limit, sc.tool, sc.source)

    def _callback(self, m, d):
        """At every RK4 stage, the disturbance of eq. 69 at the stage's time t and velocity qd:
        tau_d = -(viscous qd + coulomb sgn(qd)) + bias + amplitude sin(omega t)  (Python floats:
        a few joints, called four times per sub-step)."""
        s = math.sin(self.omega * self.data.time)
        self._applied[:] = [-(c * v + f * ((v > 0) - (v < 0))) + b + a * s
                            for (c, f, b, a), v in zip(self._rows, self._qvel.tolist())]

    def _warning(self, msg):   # instead of MuJoCo's print and MUJOCO_LOG.TXT in the working folder
        self.last_warning = str(msg).strip()

    @contextlib.contextmanager
    def active(self):
        """MuJoCo's control callback (process-wide) set to this plant's disturbance, and its
        warnings kept in ``last_warning`` (a bad state is reported as a divergence)."""
        mj = self.mj
        prev, prev_warn = mj.get_mjcb_control(), mj.get_mju_user_warning()
        mj.set_mjcb_control(self._callback)
        mj.set_mju_user_warning(self._warning)
        try:
            yield self
        finally:
            mj.set_mjcb_control(prev)
            mj.set_mju_user_warning(prev_warn)

    def reset(self, q, qd, t: float = 0.0):
        d = self.data
        self.mj.mj_resetData(self.model, d)
        d.qpos[:], d.qvel[:], d.time = q, qd, t
        self._warnings = self._warning_count()

    def _warning_count(self) -> int:
        """MuJoCo's count of bad positions, velocities, accelerations and controls (it resets the state or
        zeroes the control on each)."""
        return sum(w.number for w in self._bad)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel.copy()

    def task_values(self) -> np.ndarray:
        """The tasks x(q) at the current state, from the sites."""
        mj, d = self.mj, self.data
        mj.mj_kinematics(self.model, d)
        out = []
        for read, sites, rows in self.tasks:
            out.extend(read(d, sites, rows))
        return np.array(out)

    def advance(self, tau, t: float) -> bool:
        """One control period from time t under the held command tau (the callback must be
        active); False when MuJoCo met a bad state (it would reset it: a divergence)."""
        mj, m, d = self.mj, self.model, self.data
        d.ctrl[:] = tau
        for k in range(self.substeps):
            d.time = t + k * self.dt
            mj.mj_step(m, d)
        w = self._warning_count()
        ok = w == self._warnings and np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        self._warnings = w
        return ok


def sensing_function(sc: Scenario) -> ca.Function:
    """(q, qd, x_true, sensing state, w) -> (controller inputs, next sensing state)."""
    gm, se = sc.model, sc.sensing
    n, m = gm.n, gm.m
    q, qd, x = ca.MX.sym("q", n), ca.MX.sym("qd", n), ca.MX.sym("x", m)
    zs, w = ca.MX.sym("zs", se.state_size(n, m)), ca.MX.sym("w", period_inputs_size(gm, se))
    inputs, zs_next = sense(gm, se, sc.h, q, qd, x, zs, w)
    return ca.Function("sense", [q, qd, x, zs, w], [inputs, zs_next])


def c_controller(sc: Scenario):
    """The generated C step of the scenario's variant as (state, inputs, gains) -> (state', tau, diag);
    a status other than OK (non-finite input or result: tau = 0, state untouched) comes back as
    a non-finite tau, which the driver reports as a divergence as it does for the built-in C loop."""
    from ramgen.sim.cbackend import ptr, c_step
    fn, n, nd = c_step(sc), sc.model.n, diag_layout(sc.model).size

    def step(st, inputs, g):
        st, tau, diag = np.array(st, dtype=float), np.zeros(n), np.zeros(nd)
        inp, gg = np.ascontiguousarray(inputs, dtype=float), np.ascontiguousarray(g, dtype=float)
        if fn(ptr(st), ptr(inp), ptr(gg), ptr(tau), ptr(diag)) != 0:
            tau[:] = np.nan
        return st, tau, diag
    return step


def casadi_controller(sc: Scenario, ctrl: ca.Function | None = None):
    f = ctrl or controller_function(sc.model, sc.options)

    def step(st, inputs, g):
        a, b, c = f(st, inputs, g)
        return np.asarray(a).ravel(), np.asarray(b).ravel(), np.asarray(c).ravel()
    return step


class MujocoLoop:
    """The MuJoCo plant under the CasADi or C step, period by period in Python; a chunk stops
    at the first diverged period (the driver's rule: MuJoCo's state cannot be rewound)."""
    label, chunk = " (MuJoCo)", CHUNK

    def __init__(self, sc: Scenario, backend: str = "casadi", ctrl: ca.Function | None = None):
        self.sc, self.meta, self.verdict = sc, {"plant": ENGINE, "backend": backend}, Verdict(sc)
        self.plant = MujocoPlant.for_scenario(sc)
        self.step = c_controller(sc) if backend == "c" else casadi_controller(sc, ctrl)
        self.sensef, self.g, self.st = sensing_function(sc), gains_vector(sc), initial_state(sc)
        self.noise, self.zs = sensing_inputs(sc)
        ns, self.ny = widths(sc)
        self.nz = ns + len(self.zs)
        self.plant.reset(sc.q0, sc.qd0)

    def advance(self, k0: int, count: int) -> Segment:
        plant, finite = self.plant, np.isfinite
        W = period_inputs(self.sc, k0, count, self.noise)
        Z, Y = np.full((count, self.nz), np.nan), np.full((count, self.ny), np.nan)
        ok, note = np.ones(count, bool), ""
        with plant.active():
            for j in range(count):
                q, qd = plant.q, plant.qd
                x = plant.task_values()
                Z[j] = np.concatenate([q, qd, self.st, self.zs])
                inputs, zs_next = self.sensef(q, qd, x, self.zs, W[:, j])
                st_next, tau, diag = self.step(self.st, np.asarray(inputs).ravel(), self.g)
                zs_next = np.asarray(zs_next).ravel()
                Y[j] = np.concatenate([tau, diag, x])
                ok[j] = finite(Y[j]).all() and finite(st_next).all() and finite(zs_next).all()
                if ok[j] and not plant.advance(tau, float(W[0, j])):   # (MuJoCo takes no non-finite command)
                    ok[j], note = False, f"MuJoCo: {plant.last_warning or 'bad state'}"
                if self.verdict(Segment(Z[j:j + 1], Y[j:j + 1], ok[j:j + 1])) is not None:
                    return Segment(Z[:j + 1], Y[:j + 1], ok[:j + 1], note)
                self.st, self.zs = st_next, zs_next
        return Segment(Z, Y, ok)


def simulate_mujoco(sc: Scenario, progress: bool | str = True, save_every: int = 1, backend: str = "casadi",
                    ctrl: ca.Function | None = None) -> Result:
    """The closed loop of ramgen.sim.simulate.simulate with the MuJoCo plant (``MujocoLoop``);
    the same Result (``meta["plant"] = "mujoco"``).  ``backend``: "casadi" (the controller's
    CasADi step, ``ctrl`` if given) or "c" (the generated C step)."""
    return drive(sc, lambda: MujocoLoop(sc, backend, ctrl), progress, save_every)


def open_loop_difference(gm, h: float, substeps: int, disturbance: dict, taus, q0, qd0, tau_limit=None,
                         tool: dict | None = None, pp=None):
    """Both plants under one torque sequence (one row per period) from (q0, qd0): the largest
    |q| difference, the largest |qd| difference relative to max(1, |qd|), and the built-in
    plant's final (q, qd).  ``pp``: the built-in plant's parameter vector (default: the
    model's true parameters with ``disturbance`` and ``tau_limit``)."""
    from ramgen.sim.plant import build_plant_step, plant_params
    plant = MujocoPlant(gm, h, substeps, disturbance, tau_limit, tool)
    step = build_plant_step(gm, substeps)
    pp = plant_params(gm, disturbance, h, tau_limit=tau_limit) if pp is None else pp
    q, qd = np.array(q0, float), np.array(qd0, float)
    plant.reset(q, qd)
    eq = ev = 0.0
    with plant.active():
        for k, tau in enumerate(taus):
            if not plant.advance(tau, k * h):
                return np.inf, np.inf, q, qd
            qn, qdn = step(q, qd, tau, k * h, pp)
            q, qd = np.asarray(qn).ravel(), np.asarray(qdn).ravel()
            eq = max(eq, float(np.abs(plant.q - q).max()))
            ev = max(ev, float(np.abs(plant.qd - qd).max() / max(1.0, np.abs(qd).max())))
    return eq, ev, q, qd


def _numbers(d, pre=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_numbers(v, f"{pre}{k}."))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[pre + k] = float(v)
        elif isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v):
            out.update({f"{pre}{k}[{i}]": float(x) for i, x in enumerate(v)})
    return out


def metric_differences(ref: dict, other: dict, floor: float = 1e-6) -> dict:
    """Relative difference |other - ref| / max(|ref|, floor) of every number the two
    metrics.json dictionaries share (wall times left out), by dotted key."""
    a, b = _numbers(ref), _numbers(other)
    return {k: abs(b[k] - v) / max(abs(v), floor) for k, v in a.items() if k in b and "wall" not in k}

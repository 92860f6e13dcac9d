"""Scenario files: robot, trajectory, disturbance, gains and initial estimates (TOML).

``load_scenario`` validates the whole file against the generated model before anything
runs; every problem is one line naming the file and the field (``ScenarioError``).
"""
from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ramgen.errors import DescriptionError as ScenarioError
from ramgen.scenario import schema
from ramgen.scenario.fields import gain_matrix, get_field, known_keys, number, sub_table, vector
from ramgen.control.gains import SPECS as GAIN_SPECS
from ramgen.control.gains import spec as gain_spec
from ramgen.control.laws import LAWS, RESOLUTIONS, SCHEMES, LawOptions, levels
from ramgen.control.layouts import gains_layout
from ramgen.model.loader import GeneratedModel, ModelNotFound, load_model
from ramgen.model.physical import DELTA_RTOL, TOOL_FIELDS, derived, physical_values
from ramgen.model.layout import NO_LIMIT
from ramgen.model.ranges import from_degrees
from ramgen.scenario.sensing import Sensing, parse_sensing

DEFAULT_SUBSTEP = 1e-4   # plant.substep's default [s]: the paper's RK4 step
DEFAULT_P = {"P_d": 2.5, "P_k": 1.5}   # P_d(0), P_k(0) before the designer scales them (the paper scenario's)
ENGINES = ("builtin", "mujoco")   # [plant] engine: ramgen's RK4 plant (default) or MuJoCo (ramgen.sim.mujoco_plant)


@dataclass
class Scenario:
    source: str
    robot: str
    duration: float
    rate: float
    options: LawOptions
    q0: np.ndarray
    qd0: np.ndarray
    substep: float
    vision_every: int
    disturbance: dict
    trajectory: list           # per task row: (offset, [(amplitude, omega, phase), ...]) or
                               # ("points", times, values): rest-to-rest quintic segments
    gains: dict                # name -> ndarray, per the gains layout (h excluded), of options.law
    estimates: dict            # theta_d, theta_k, theta_dk ("product" or array), D, P_d, P_k
    tau_max: float
    model: GeneratedModel = field(repr=False, default=None)
    tau_limit: np.ndarray | None = None      # actuator limits per joint [N m]; None: none
    plant_theta_d: np.ndarray | None = None  # the plant's true theta_d; None: the robot file's
    resolution_given: bool = True            # False: the resolution follows the law (its own)
    sensing: Sensing = field(default_factory=Sensing)
    tool: dict = field(default_factory=dict)   # plant.tool: the true tool, where it differs from the robot file
    engine: str = "builtin"                    # plant.engine: one of ENGINES
    gain_table: dict = field(default_factory=dict, repr=False)  # [gains] as given (law tables aside)
    law_gains: dict = field(default_factory=dict, repr=False)   # law -> its [gains.<law>] entries

    def _gains_for(self, law: str) -> dict:
        """This scenario's gains with the current law's [gains.<law>] entries swapped for
        ``law``'s (entries set otherwise, by a sweep say, are kept)."""
        out = dict(self.gains)
        for key in self.law_gains.get(self.options.law, {}):
            if key in self.gain_table:
                out[key] = self.gain_table[key]
            else:
                out.pop(key, None)
        out.update(self.law_gains.get(law, {}))
        return out
    limits: dict = field(default_factory=dict)   # [limits] clip_fraction, task_error, q_min, q_max, qd_max
                                                 # as given (ramgen.report.health: the run's verdict)
    derived: tuple = ()                      # gains the file omits, derived (ramgen.control.gaincheck.derive_gains);
                                             # "P_d" / "P_k": estimates.P_d / P_k(0) designed with them
    gain_check: str = "refuse"               # the sampled-loop check before a run: refuse | warn | off
    windows: tuple | None = None             # [metrics] windows ((a, b), ...) [s]; None: follow the run

    @property
    def tau_limit_vector(self) -> np.ndarray:
        return np.full(self.model.n, NO_LIMIT) if self.tau_limit is None else np.asarray(self.tau_limit, float)

    @property
    def h(self) -> float:
        return 1.0 / self.rate

    @property
    def steps(self) -> int:
        return int(round(self.duration * self.rate))

    @property
    def substeps(self) -> int:
        return max(1, int(math.ceil(self.h / self.substep - 1e-9)))

    def with_overrides(self, **kw) -> "Scenario":
        opts = self.options
        if "scheme" in kw or "law" in kw or "resolution" in kw:
            given = self.resolution_given or kw.get("resolution") is not None
            keep = opts.resolution if self.resolution_given else None
            opts = _options(self.source, kw.pop("scheme", opts.scheme), kw.pop("law", opts.law),
                            kw.pop("resolution", None) or keep)
            kw["resolution_given"] = given
            if opts.law != self.options.law and self.law_gains:
                kw["gains"] = self._gains_for(opts.law)
        for k, v in list(kw.items()):
            if v is None:
                kw.pop(k)
        if "engine" in kw:
            _engine(self.source, "--plant", kw["engine"])
        if "rate" in kw and not (math.isfinite(kw["rate"]) and kw["rate"] > 0):
            raise ScenarioError(self.source, "--rate", f"must be > 0, got {kw['rate']!r}")
        if "duration" in kw and not (math.isfinite(kw["duration"]) and kw["duration"] > 0):
            raise ScenarioError(self.source, "--duration", f"must be > 0, got {kw['duration']!r}")
        out = replace(self, options=opts, **kw)
        if out.derived and ("rate" in kw or "scheme" in kw or "law" in kw):
            names = tuple(k for k in out.derived if k != "f_v")
            if names:
                out = derive_missing(out, names)   # derived for the new rate / variant
            out = design_cutoff(out)
        if out.steps < 1:
            raise ScenarioError(self.source, "--duration", f"shorter than one control period (1/{out.rate:g} s)")
        _check_gain_set(out)
        return out

    def desired(self, t: np.ndarray):
        """x_d, xdot_d, xddot_d at times t: arrays (len(t), m)."""
        t = np.asarray(t, dtype=float)
        m = len(self.trajectory)
        xd, xv, xa = (np.zeros((t.size, m)) for _ in range(3))
        for r, row in enumerate(self.trajectory):
            if row[0] == "points":
                xd[:, r], xv[:, r], xa[:, r] = _points_row(row[1], row[2], t)
                continue
            off, terms = row
            xd[:, r] = off
            for a, w, ph in terms:
                xd[:, r] += a * np.sin(w * t + ph)
                xv[:, r] += a * w * np.cos(w * t + ph)
                xa[:, r] -= a * w * w * np.sin(w * t + ph)
        return xd, xv, xa


def _points_row(times: np.ndarray, values: np.ndarray, t: np.ndarray):
    """A task row through values[i] at times[i], rest to rest: on each segment the quintic
    s(u) = 10u^3 - 15u^4 + 6u^5 of u = (t - t_i)/(t_i+1 - t_i), whose velocity and
    acceleration vanish at both ends, so x_d is C^2 through every point (a path with
    corners stops at each corner); held at the first value before times[0] and the last
    after times[-1]."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    T = times[k + 1] - times[k]
    u = np.clip((t - times[k]) / T, 0.0, 1.0)
    dv = values[k + 1] - values[k]
    s = u ** 3 * (10 - 15 * u + 6 * u ** 2)
    ds = 30 * u ** 2 * (1 - u) ** 2
    dds = 60 * u * (1 - u) * (1 - 2 * u)
    return values[k] + dv * s, dv * ds / T, dv * dds / T ** 2


def _engine(src, path, v) -> str:
    if v not in ENGINES:
        raise ScenarioError(src, path, f"unknown plant engine {v!r} (known: {', '.join(ENGINES)})")
    return v


def _parse_points(src, where, row):
    """A row given as points = [...] at times = [...] [s] (strictly increasing)."""
    for k in ("offset", "terms"):
        if k in row:
            raise ScenarioError(src, f"{where}.{k}", "give either offset/terms or points/times, not both")
    pts, ts = get_field(src, row, where, "points"), get_field(src, row, where, "times")
    if not isinstance(pts, list) or len(pts) < 2:
        raise ScenarioError(src, f"{where}.points", f"must be a list of at least 2 numbers, got {pts!r}")
    values = vector(src, f"{where}.points", pts, len(pts))
    times = vector(src, f"{where}.times", ts, len(pts))
    if np.any(np.diff(times) <= 0):
        raise ScenarioError(src, f"{where}.times", "must be strictly increasing")
    return ("points", times, values)


def _options(src, scheme: str, law: str, resolution: str | None) -> LawOptions:
    """Validated law options (checked before LawOptions normalizes C-H's law)."""
    if scheme not in SCHEMES:
        raise ScenarioError(src, "scenario.scheme", f"unknown scheme {scheme!r} (known: {', '.join(SCHEMES)})")
    if law not in LAWS:
        raise ScenarioError(src, "scenario.law", f"unknown law {law!r} (known: {', '.join(LAWS)})")
    if resolution is not None and resolution not in RESOLUTIONS:
        raise ScenarioError(src, "scenario.resolution",
                            f"unknown resolution {resolution!r} (known: {', '.join(RESOLUTIONS)})")
    return LawOptions(scheme, law, resolution)


def _check_gain_set(sc: Scenario):
    """Every gain the variant needs is present (RAM and C-H need different sets)."""
    layout = gains_layout(sc.model, sc.options)
    for b in layout.blocks:
        if b.name in NOT_GAINS:
            continue
        if b.name not in sc.gains:
            raise ScenarioError(sc.source, f"gains.{b.name}", "missing")
    if sc.options.scheme == "ram":
        for key, k0 in (("P_d", "k0_d"), ("P_k", "k0_k")):
            nrm = np.linalg.norm(sc.estimates[key])
            if not nrm < float(sc.gains[k0][0, 0]):
                raise ScenarioError(sc.source, f"gains.{k0}",
                                    f"must exceed |{key}(0)|_F = {nrm:.4g} (bounded-gain forgetting)")
        if sc.gains["lambda_d"][0, 0] * sc.h >= 1 or sc.gains["lambda_k"][0, 0] * sc.h >= 1:
            raise ScenarioError(sc.source, "gains.lambda_d", "lambda * h must be < 1")


def _level_gains(src, where, table, known, gm):
    """A level's gain (Km<i>, sigma_r) for a task stack the robot file does not define: one line."""
    for key in table:
        if key not in known and (re.fullmatch(r"Km[1-9][0-9]*", key) or key == "sigma_r"):
            k = levels(gm)
            raise ScenarioError(src, f"{where}.{key}", f"{gm.name} defines {k} priority level{'s' if k > 1 else ''} "
                                f"(its [[tasks]]), so its gains are {', '.join(f'Km{i + 1}' for i in range(k))}"
                                + (" and sigma_r" if k > 2 else " (sigma_r from three levels on)"))


def _gains(src, where, table, known) -> dict:
    """The gains of one table ([gains] or [gains.<law>]), each checked against its block."""
    gains = {}
    for key, v in table.items():
        if key in known and key in NOT_GAINS and gain_spec(key).role == "sensing":
            raise ScenarioError(src, f"{where}.{key}", "set by [sensing]: velocity_cutoff_hz with "
                                "velocity_filter = \"step\"")
        if key not in known or key in NOT_GAINS:
            raise ScenarioError(src, f"{where}.{key}", "unknown gain")
        b, s = known[key], gain_spec(key)
        if b.rows == 1 and b.cols == 1:
            if isinstance(v, list) and len(v) == 1 and s.shape == "m x 1":
                v = v[0]   # the per-row list of a one-row task set
            nonneg = s.constraint == "nonneg"
            val = number(src, f"{where}.{key}", v, positive=not nonneg, nonneg=nonneg)
            gains[key] = np.array([[val]])
        elif b.cols == 1:
            if isinstance(v, list):
                if len(v) != b.rows:
                    raise ScenarioError(src, f"{where}.{key}", f"must be a number or a list of {b.rows} numbers "
                                        f"(one per row), got {len(v)}")
                gains[key] = vector(src, f"{where}.{key}", v, b.rows, positive=True).reshape(-1, 1)
            else:
                gains[key] = np.full((b.rows, 1), number(src, f"{where}.{key}", v, positive=True))
        else:
            gains[key] = gain_matrix(src, f"{where}.{key}", v, b.rows, b.cols, spd=s.constraint == "spd")
    return gains


def _law_gains(gain_table: dict, law_gains: dict, law: str) -> dict:
    """The gains a law runs with: [gains], with the entries of [gains.<law>] replaced."""
    out = dict(gain_table)
    out.update(law_gains.get(law, {}))
    return out


GAIN_CHECK = ("refuse", "warn", "off")
NOT_GAINS = tuple(s.name for s in GAIN_SPECS if s.role != "gain")   # set by the period, estimates and [limits]



def parse_windows(src: str, met: dict) -> tuple | None:
    """[metrics] windows: pairs [a, b] with 0 <= a < b (s), or None where not given."""
    known_keys(src, "metrics", met, schema.fields("metrics"))
    if "windows" not in met:
        return None
    raw = met["windows"]
    if not isinstance(raw, list) or not raw:
        raise ScenarioError(src, "metrics.windows", "must be a non-empty list of [a, b] pairs")
    out = []
    for i, w in enumerate(raw):
        where = f"metrics.windows[{i}]"
        if not isinstance(w, list) or len(w) != 2:
            raise ScenarioError(src, where, f"must be a pair [a, b], got {w!r}")
        a, b = (number(src, where, v) for v in w)
        if not 0 <= a < b:
            raise ScenarioError(src, where, f"must have 0 <= a < b, got [{a!r}, {b!r}]")
        out.append((a, b))
    return tuple(out)

def scenario_from_dict(data: dict, src: str, model: GeneratedModel | None = None) -> Scenario:
    """A validated Scenario; ``model``, when it is the scenario's robot, is used instead of
    loading generated/<robot> again (sweeps build many scenarios of one robot)."""
    head = sub_table(src, data, "scenario")
    known_keys(src, "scenario", head, schema.fields("scenario"))
    robot = get_field(src, head, "scenario", "robot")
    if not isinstance(robot, str) or not re.fullmatch(r"[a-z][a-z0-9_]*", robot):
        raise ScenarioError(src, "scenario.robot", f"must be a generated robot's name, got {robot!r}")
    try:
        gm = model if model is not None and model.name == robot else load_model(robot)
    except ModelNotFound:
        raise ScenarioError(src, "scenario.robot", f"no generated model {robot!r}") from None
    if gm.manifest.get("controllers_unsupported"):
        raise ScenarioError(src, "scenario.robot", f"no controller for {robot!r}: "
                            f"{gm.manifest['controllers_unsupported']}")
    n, m = gm.n, gm.m
    duration = number(src, "scenario.duration", get_field(src, head, "scenario", "duration"), positive=True)
    rate = number(src, "scenario.rate", get_field(src, head, "scenario", "rate"), positive=True)
    res = get_field(src, head, "scenario", "resolution", None)
    opts = _options(src, str(get_field(src, head, "scenario", "scheme", "ram")),
                    str(get_field(src, head, "scenario", "law", "default")),
                    None if res is None else str(res))
    if int(round(duration * rate)) < 1:
        raise ScenarioError(src, "scenario.duration", f"shorter than one control period (1/{rate:g} s)")
    gain_check = get_field(src, head, "scenario", "gain_check", "refuse")
    if gain_check not in GAIN_CHECK:
        raise ScenarioError(src, "scenario.gain_check", f"must be one of {', '.join(GAIN_CHECK)}, got {gain_check!r}")

    ini = sub_table(src, data, "initial")
    known_keys(src, "initial", ini, schema.fields("initial"))
    if ("q" in ini) == ("q_deg" in ini):
        raise ScenarioError(src, "initial.q", "give exactly one of q (rad) or q_deg")
    q0 = (vector(src, "initial.q", ini["q"], n) if "q" in ini
          else from_degrees(gm, vector(src, "initial.q_deg", ini["q_deg"], n)))
    qd0 = vector(src, "initial.qd", ini.get("qd", [0.0] * n), n)

    plant = sub_table(src, data, "plant", required=False)
    known_keys(src, "plant", plant, schema.fields("plant"))
    engine = _engine(src, "plant.engine", plant.get("engine", "builtin"))
    substep = number(src, "plant.substep", plant.get("substep", DEFAULT_SUBSTEP), positive=True)
    if "substep" in plant and substep > 1.0 / rate * (1 + 1e-12):
        raise ScenarioError(src, "plant.substep", f"{substep!r} s is longer than the control period 1/{rate:g} s "
                            "(the plant would step once per period: give a substep <= the period)")
    ve = get_field(src, plant, "plant", "vision_every", 1)
    if isinstance(ve, bool) or not isinstance(ve, int) or ve < 1:
        raise ScenarioError(src, "plant.vision_every", f"must be an integer >= 1, got {ve!r}")
    sensing, ve_s = parse_sensing(src, sub_table(src, data, "sensing", required=False), n, m)
    if ve_s is not None:
        if "vision_every" in plant:
            raise ScenarioError(src, "sensing.vision_every", "give one of plant.vision_every or sensing.vision_every")
        ve = ve_s

    dist = sub_table(src, data, "disturbance", required=False)
    known_keys(src, "disturbance", dist, schema.fields("disturbance"))
    disturbance = {
        "viscous": vector(src, "disturbance.viscous", dist.get("viscous", [0.0] * n), n, nonneg=True),
        "coulomb": vector(src, "disturbance.coulomb", dist.get("coulomb", [0.0] * n), n, nonneg=True),
        "bias": vector(src, "disturbance.bias", dist.get("bias", [0.0] * n), n),
        "amplitude": vector(src, "disturbance.amplitude", dist.get("amplitude", [0.0] * n), n),
        "frequency_hz": number(src, "disturbance.frequency_hz", dist.get("frequency_hz", 0.0), nonneg=True),
    }

    traj = data.get("trajectory")
    if not isinstance(traj, list):
        raise ScenarioError(src, "trajectory", "missing (one [[trajectory]] table per task row)")
    if len(traj) != m:
        raise ScenarioError(src, "trajectory", f"must have {m} rows (the tasks of {robot}), got {len(traj)}")
    trajectory = []
    for r, row in enumerate(traj):
        where = f"trajectory[{r}]"
        if not isinstance(row, dict):
            raise ScenarioError(src, where, "must be a table")
        known_keys(src, where, row, schema.fields("trajectory"))
        if "points" in row or "times" in row:
            trajectory.append(_parse_points(src, where, row))
            continue
        off = number(src, f"{where}.offset", get_field(src, row, where, "offset"))
        terms = []
        raw_terms = row.get("terms", [])
        if not isinstance(raw_terms, list):
            raise ScenarioError(src, f"{where}.terms", "must be a list of tables "
                                "[{ amplitude = ..., frequency_hz = ..., phase_deg = ... }]")
        for k, tm in enumerate(raw_terms):
            tw = f"{where}.terms[{k}]"
            if not isinstance(tm, dict):
                raise ScenarioError(src, tw, "must be a table")
            known_keys(src, tw, tm, ("amplitude", "frequency_hz", "phase_deg"))
            a = number(src, f"{tw}.amplitude", get_field(src, tm, tw, "amplitude"))
            f = number(src, f"{tw}.frequency_hz", get_field(src, tm, tw, "frequency_hz"), nonneg=True)
            ph = number(src, f"{tw}.phase_deg", tm.get("phase_deg", 0.0))
            terms.append((a, 2 * math.pi * f, math.radians(ph)))
        trajectory.append((off, terms))

    graw = sub_table(src, data, "gains", required=False)
    known = {b.name: b for sch in SCHEMES for b in gains_layout(gm, LawOptions(sch)).blocks}
    _level_gains(src, "gains", graw, known, gm)
    gain_table = _gains(src, "gains", {k: v for k, v in graw.items() if k not in LAWS}, known)
    law_gains = {}
    for law in LAWS:
        if law in graw:
            if not isinstance(graw[law], dict):
                raise ScenarioError(src, f"gains.{law}", f"must be a table ([gains.{law}]: the {law} law's "
                                    "own values of gains given in [gains])")
            _level_gains(src, f"gains.{law}", graw[law], known, gm)
            law_gains[law] = _gains(src, f"gains.{law}", graw[law], known)
    gains = _law_gains(gain_table, law_gains, opts.law)

    est = sub_table(src, data, "estimates", required=False)
    known_keys(src, "estimates", est, schema.fields("estimates"))
    pd, pk = len(gm.theta_d), len(gm.theta_k)
    if "theta_d" in est and "theta_d_scale" in est:
        raise ScenarioError(src, "estimates.theta_d", "give at most one of theta_d or theta_d_scale")
    theta_d0 = (vector(src, "estimates.theta_d", est["theta_d"], pd) if "theta_d" in est
                else number(src, "estimates.theta_d_scale", est.get("theta_d_scale", 1.0), positive=True)
                * gm.theta_d)
    if "theta_k" in est and "theta_k_scale" in est:
        raise ScenarioError(src, "estimates.theta_k", "give at most one of theta_k or theta_k_scale")
    theta_k0 = (vector(src, "estimates.theta_k", est["theta_k"], pk) if "theta_k" in est
                else number(src, "estimates.theta_k_scale", est.get("theta_k_scale", 1.0), positive=True)
                * np.asarray(gm.theta_k, float))
    tdk = est.get("theta_dk", "product")
    if tdk == "product":
        theta_dk0 = np.asarray(gm.f("theta_dk")(theta_d0, theta_k0)).ravel()
    else:
        theta_dk0 = vector(src, "estimates.theta_dk", tdk, len(gm.manifest["coupling"]))
    estimates = {
        "theta_d": theta_d0, "theta_k": theta_k0, "theta_dk": theta_dk0,
        "D": vector(src, "estimates.D", est.get("D", [0.0] * n), n, nonneg=True),
        "P_d": gain_matrix(src, "estimates.P_d", est.get("P_d", DEFAULT_P["P_d"]), pd, pd, spd=True),
        "P_k": gain_matrix(src, "estimates.P_k", est.get("P_k", DEFAULT_P["P_k"]), pk, pk, spd=True),
    }
    designed = tuple(k for k in ("P_d", "P_k") if k not in est)
    lim = sub_table(src, data, "limits", required=False)
    known_keys(src, "limits", lim, schema.fields("limits"))
    tau_max = number(src, "limits.tau_max", lim.get("tau_max", 1000.0), positive=True)
    tau_limit = None
    if "torque" in lim:
        v = lim["torque"]
        tau_limit = (np.full(n, number(src, "limits.torque", v, positive=True)) if not isinstance(v, list)
                     else vector(src, "limits.torque", v, n, positive=True))
    limits = {}
    if "clip_fraction" in lim:
        limits["clip_fraction"] = number(src, "limits.clip_fraction", lim["clip_fraction"], nonneg=True)
        if limits["clip_fraction"] > 1:
            raise ScenarioError(src, "limits.clip_fraction", f"must be a fraction in [0, 1], got {lim['clip_fraction']!r}")
    if "task_error" in lim:
        limits["task_error"] = number(src, "limits.task_error", lim["task_error"], positive=True)
    for key in ("q_min", "q_max"):
        if key in lim:
            limits[key] = vector(src, f"limits.{key}", lim[key], n)
    if "qd_max" in lim:
        v = lim["qd_max"]
        limits["qd_max"] = (np.full(n, number(src, "limits.qd_max", v, positive=True)) if not isinstance(v, list)
                            else vector(src, "limits.qd_max", v, n, positive=True))
    if "q_min" in limits and "q_max" in limits and (limits["q_min"] >= limits["q_max"]).any():
        j = int(np.argmax(limits["q_min"] >= limits["q_max"]))
        raise ScenarioError(src, f"limits.q_min[{j}]", f"must be below limits.q_max[{j}] = {limits['q_max'][j]!r}")
    for key in data:
        if key not in schema.SECTIONS:
            raise ScenarioError(src, key, "unknown section")
    windows = parse_windows(src, sub_table(src, data, "metrics", required=False))
    sc = Scenario(source=src, robot=robot, duration=duration, rate=rate, options=opts, q0=q0, qd0=qd0,
                  substep=substep, vision_every=ve, disturbance=disturbance, trajectory=trajectory,
                  gains=gains, estimates=estimates, tau_max=tau_max, model=gm, tau_limit=tau_limit,
                  resolution_given=res is not None, sensing=sensing,
                  tool=parse_tool(src, gm, plant.get("tool", {})), engine=engine, gain_table=gain_table,
                  law_gains=law_gains, gain_check=gain_check, limits=limits, windows=windows)
    layout = gains_layout(gm, sc.options)
    missing = tuple(b.name for b in layout.blocks if b.name not in NOT_GAINS and b.name not in gains)
    missing += designed if missing else ()
    if missing:
        sc = derive_missing(sc, missing)
    sc = design_cutoff(sc)
    _check_gain_set(sc)
    return sc


def design_cutoff(sc: Scenario) -> Scenario:
    """velocity_filter = "step" without a cutoff: the designer's (gaincheck.design_velocity_cutoff),
    listed with the derived gains as f_v."""
    if not sc.sensing.designed_cutoff:
        return sc
    from ramgen.control.gaincheck import design_velocity_cutoff
    f_v = design_velocity_cutoff(sc)
    return replace(sc, sensing=replace(sc.sensing, velocity_cutoff_hz=f_v),
                   derived=tuple(k for k in sc.derived if k != "f_v") + ("f_v",))


def derive_missing(sc: Scenario, names) -> Scenario:
    """The scenario with the gains ``names`` derived from the robot's inertia and the rate
    (and P_d(0), P_k(0) where ``names`` holds "P_d", "P_k": the file gave none)."""
    from ramgen.control.gaincheck import derive_gains
    keep = {k: v for k, v in sc.gains.items() if k not in names}
    need = tuple(b.name for b in gains_layout(sc.model, sc.options).blocks
                 if b.name not in NOT_GAINS and b.name not in keep)
    need += tuple(k for k in ("P_d", "P_k") if k in names)
    est = dict(sc.estimates)
    for k in ("P_d", "P_k"):
        if k in names:   # designed from the default again (for the new rate / variant)
            est[k] = DEFAULT_P[k] * np.eye(est[k].shape[0])
    base = replace(sc, gains=keep, estimates=est)
    out = derive_gains(base, need)
    est.update({k: out.pop(k) for k in ("P_d", "P_k") if k in out})
    return replace(sc, gains={**keep, **out}, estimates=est, derived=need)


def derived_value(sc: Scenario, name: str):
    """A derived entry's value: a gain's, or estimates.P_d / P_k(0)'s."""
    if name == "f_v":
        return sc.sensing.step_cutoff_hz
    return sc.estimates[name] if name in ("P_d", "P_k") else sc.gains[name]


def load_scenario(path: str | Path, model: GeneratedModel | None = None) -> Scenario:
    """Read and validate a scenario file (against ``model`` when given and it is the
    scenario's robot, else the generated model of that name)."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(src, "<file>", f"cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ScenarioError(src, "<file>", "not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(src, "<toml>", f"not valid TOML ({exc})") from None
    return scenario_from_dict(data, src, model)


def parse_tool(src: str, gm, table) -> dict:
    """[plant.tool] -> {symbol: value}; refused when the robot has no tool or when the
    tool changes the equivalent link's COM angle (a constant of the generated model)."""
    if not isinstance(table, dict):
        raise ScenarioError(src, "plant.tool", "must be a table")
    if not table:
        return {}
    known_keys(src, "plant.tool", table, tuple(TOOL_FIELDS))
    if "equivalent_link" not in gm.manifest:
        raise ScenarioError(src, "plant.tool", f"robot {gm.name!r} has no tool")
    out = {}
    for key, v in table.items():
        x = number(src, f"plant.tool.{key}", v, positive=key != "deflection_deg")
        out[TOOL_FIELDS[key]] = math.radians(x) if key == "deflection_deg" else x
    nominal = physical_values(gm)
    d0 = gm.manifest["equivalent_link"]["delta"]["value"]
    d1 = derived(gm, {**nominal, **out})["equivalent_link"][f"delta{gm.n}e"]
    if abs(d1 - d0) > DELTA_RTOL * max(1.0, abs(d0)):
        key = next(k for k in table if k != "inertia" and k != "length")
        raise ScenarioError(src, f"plant.tool.{key}",
                            f"moves the equivalent link's COM angle delta{gm.n}e from {d0:.6g} to {d1:.6g} rad, "
                            "a constant of the generated dynamics (generate a robot with that tool)")
    return out

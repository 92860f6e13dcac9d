"""The scenario file's schema: every section and field, its unit, default and constraint.

The parser (``ramgen.scenario.parse``) takes each section's allowed fields from here (a field
not listed is refused by name), and ``docs/scenario.md`` is generated from it
(``python -m ramgen.scenario.schema > docs/scenario.md``; a test keeps it current).  Gains
have their own table (``ramgen.control.gains``, docs/gains.md).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    name: str
    unit: str
    default: str        # "required", or the value / rule taken when the field is absent
    constraint: str
    doc: str


SECTIONS: dict[str, tuple[str, tuple[Field, ...]]] = {
    "scenario": ("the run (required)", (
        Field("robot", "", "required", "a generated robot's name", "generated/<robot> (or --generated DIR)"),
        Field("duration", "s", "required", "> 0, at least one period", "length of the run"),
        Field("rate", "Hz", "required", "> 0", "control rate"),
        Field("scheme", "", "ram", "ram | ch", "RAM, or the paper's C-H comparison scheme"),
        Field("law", "", "default", "default | paper", "RAM's adaptation law (paper: eqs as published)"),
        Field("resolution", "", "the law's own", "bounded | gaussian | exact | alternative",
              "the kinematic resolution (bounded: the default law's; gaussian: the paper law's)"),
        Field("gain_check", "", "refuse", "refuse | warn | off",
              "the sampled-loop gain check before a run: refuse an unstable loop, only warn, or skip"),
    )),
    "initial": ("the initial state", (
        Field("q", "rad (m for a prismatic joint)", "required (or q_deg)", "n numbers; exactly one of q, q_deg", "q(0)"),
        Field("q_deg", "deg (m for a prismatic joint)", "required (or q)", "n numbers", "q(0) in degrees; a prismatic joint's entry in metres"),
        Field("qd", "rad/s", "0", "n numbers", "q_dot(0)"),
    )),
    "plant": ("the simulated robot", (
        Field("substep", "s", "1e-4", "> 0", "RK4 step inside each control period (ceil(h / substep) steps)"),
        Field("vision_every", "", "1", "integer >= 1", "a camera image every k-th period (or sensing.vision_every)"),
        Field("tool", "", "the robot file's", "table: mass, inertia, length, com, deflection_deg",
              "the true tool where it differs from the robot file's (planar robots with a tool)"),
        Field("engine", "", "builtin", "builtin | mujoco", "ramgen's RK4 plant or MuJoCo"),
    )),
    "sensing": ("sensing realism (ramgen.scenario.sensing; every field optional: perfect sensing)", (
        Field("vision_noise", "task units", "0", ">= 0; one number or one per task row",
              "std of Gaussian noise on each camera image"),
        Field("vision_latency", "periods", "0", "integer 0..64", "periods between an image and its use"),
        Field("vision_every", "periods", "1", "integer >= 1", "camera rate (give this or plant.vision_every)"),
        Field("encoder_counts", "counts/rev", "ideal", "> 0; one number or one per joint", "q quantized to 2 pi / counts"),
        Field("velocity_cutoff_hz", "Hz", "the true velocity", "> 0",
              "q_dot from the backward difference of the measured q through a first-order low-pass"),
        Field("velocity_filter", "", "sensor", "sensor | step",
              "where that filter runs: the sensing model, or the controller step (gain f_v; without "
              "velocity_cutoff_hz the designer chooses it: ramgen.control.gaincheck.design_velocity_cutoff)"),
        Field("seed", "", "0", "integer >= 0", "seed of the noise sequence"),
    )),
    "disturbance": ("tau_d = -F(qd) + bias + amplitude sin(2 pi frequency_hz t) (eq. 69; optional: none)", (
        Field("viscous", "N m s/rad", "0", "n numbers >= 0", "viscous friction"),
        Field("coulomb", "N m", "0", "n numbers >= 0", "Coulomb friction"),
        Field("bias", "N m", "0", "n numbers", "constant torque"),
        Field("amplitude", "N m", "0", "n numbers", "sinusoidal torque amplitude"),
        Field("frequency_hz", "Hz", "0", ">= 0", "sinusoidal torque frequency"),
    )),
    "trajectory": ("[[trajectory]]: one table per task row, x_d(t) (required)", (
        Field("offset", "task unit", "required (or points)", "number",
              "x_d = offset + sum of amplitude sin(2 pi frequency_hz t + phase_deg)"),
        Field("terms", "", "none", "list of {amplitude, frequency_hz >= 0, phase_deg (0)}", "the sinusoids"),
        Field("points", "task unit", "", "numbers", "way points, joined by rest-to-rest quintic segments"),
        Field("times", "s", "", "increasing numbers, one per point", "when each way point is reached"),
    )),
    "gains": ("controller gains: every one optional, derived by the designer (docs/gains.md)", ()),
    "estimates": ("the controller's initial estimates (optional)", (
        Field("theta_d", "SI", "theta_d_scale x the robot file's", "p_d numbers", "theta_d(0)"),
        Field("theta_d_scale", "1", "1", "> 0; not with theta_d", "theta_d(0) = scale x the robot file's"),
        Field("theta_k", "SI", "theta_k_scale x the robot file's", "p_k numbers", "theta_k(0)"),
        Field("theta_k_scale", "1", "1", "> 0; not with theta_k", "theta_k(0) = scale x the robot file's"),
        Field("theta_dk", "SI", "product", "\"product\" or p_dk numbers",
              "theta_dk(0); product: theta_dk(theta_d(0), theta_k(0))"),
        Field("D", "N m", "0", "n numbers >= 0", "robust bound D(0)"),
        Field("P_d", "1", "designed (2.5 I scaled to the theta_d loop's margin)", "SPD: number, diagonal or matrix",
              "P_d(0) (C-H: its constant gain Gamma_d)"),
        Field("P_k", "1", "designed (1.5 I scaled to the theta_k loop's margin)", "SPD: number, diagonal or matrix",
              "P_k(0) (C-H: Gamma_k)"),
    )),
    "limits": ("actuator limits and the run's verdict (ramgen.report.health; optional)", (
        Field("tau_max", "N m", "1000", "> 0", "|tau| beyond this is divergence"),
        Field("torque", "N m", "none", "> 0; one number or one per joint", "actuator limits: the command is clipped"),
        Field("clip_fraction", "1", "0.01", "in [0, 1]", "a run clipped longer than this fraction of the time fails"),
        Field("task_error", "primary task unit", "0.05", "> 0",
              "a run whose primary error exceeds this after the first second (half the run if shorter) fails"),
        Field("q_min", "rad or m", "the URDF's lower limits", "n numbers < q_max", "a run below them fails"),
        Field("q_max", "rad or m", "the URDF's upper limits", "n numbers", "a run above them fails"),
        Field("qd_max", "rad/s or m/s", "the URDF's velocity limits", "> 0; one number or one per joint",
              "a run faster than them fails"),
    )),
    "metrics": ("the run's error statistics (ramgen.report.metrics; optional)", (
        Field("windows", "s", "[0,T], [t1,T] and, around the run's longest singular window [s0,s1] of its first "
              "lower level, [t1,s0], [s0,s1], [s1,T] (T the duration, t1 = min(1 s, T/2))",
              "a list of [a, b] pairs, 0 <= a < b",
              "the windows of the task-error RMS and max (metrics.json, the printed table, sweep rows); the "
              "second one is a sweep's headline"),
    )),
    "sweep": ("the sweep's distributions (ramgen sweep; ramgen simulate ignores it)", ()),
}


def fields(section: str) -> tuple[str, ...]:
    """The names of a section's fields (the parser's allowed keys)."""
    return tuple(f.name for f in SECTIONS[section][1])


def markdown() -> str:
    """docs/scenario.md: the reference of every scenario field, from SECTIONS."""
    out = ["# Scenario file reference", "",
           "Generated from `ramgen/scenario/schema.py` (`python -m ramgen.scenario.schema > docs/scenario.md`);",
           "the parser takes its allowed fields from the same table.  `ramgen scenario new ROBOT --out FILE`",
           "writes a complete one.  n: joints, m: task rows, p_d, p_k, p_dk: the parameter counts of",
           "the robot's manifest.", ""]
    for name, (what, flds) in SECTIONS.items():
        head = f"[[{name}]]" if name == "trajectory" else f"[{name}]"
        out += [f"## `{head}`: {what}", ""]
        if not flds:
            out += ["See docs/gains.md." if name == "gains" else "See the README's sweep section.", ""]
            continue
        out += ["| field | unit | default | constraint | meaning |", "|---|---|---|---|---|"]
        cell = lambda text: text.replace("|", "\\|")   # noqa: E731  (a | in a cell would split it)
        out += [f"| `{f.name}` | {cell(f.unit)} | {cell(f.default)} | {cell(f.constraint)} | {cell(f.doc)} |"
                for f in flds]
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(markdown(), end="")

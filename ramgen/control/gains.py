"""The gains of the RAM and C-H controllers, each defined once: one row of ``SPECS``.

A row names a gain and says everything the rest of ramgen needs of it:

* ``shape``: how its block in the gains vector is sized (``1``, ``n x n`` joints, ``m x 1``
  task rows, ``m x m``, ``level``: the rows of one priority level, one gain per level);
* ``constraint``: what the scenario parser accepts (``positive``, ``nonneg``, ``spd``: a
  scalar s (s I), a diagonal list or a full symmetric positive definite matrix);
* ``role``: ``gain`` (a scenario's ``[gains]`` entry), or a block set from elsewhere: ``period``
  (h, from the rate), ``estimate`` (C-H's constant gradient gains, P_d(0) and P_k(0) of
  ``[estimates]``), ``limit`` (the torque limits of ``[limits]``), ``sensing`` (the velocity
  estimator's cutoff f_v, from ``[sensing]``);
* ``when``: the controller variants that have it (scheme, law, resolution, number of levels);
* ``default``: the value a derivation falls back on (the paper's Section 4 value where the
  paper has one, ``source = "paper"``; ramgen's own otherwise), and ``design``: how the gain
  designer (``ramgen.control.gaincheck.derive_gains``) chooses it for a robot and a rate;
* ``doc``: one line with its unit, read by the C headers, the manifest and docs/gains.md.

The gains layout (``ramgen.control.laws.gains_layout``), the scenario parser, the gain check and
designer and the generated reference ``docs/gains.md`` (``python -m ramgen.control.gains``) all
read this table; a new gain is one new row.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Callable

PAPER_VALUE = "the default as is (a shape or a size, not a rate)"


@dataclass(frozen=True)
class Variant:
    """What decides which gains a controller has."""
    scheme: str            # ram | ch
    law: str               # paper | default
    resolution: str        # paper | bounded
    levels: int            # priority levels of the task stack
    lower_filtered: bool   # the bounded resolution's lower levels (levels > 1, bounded)


@dataclass(frozen=True)
class GainSpec:
    name: str
    shape: str
    constraint: str
    doc: str
    role: str = "gain"
    when: Callable[[Variant], bool] = lambda v: True
    when_doc: str = "every controller"
    default: float | None = None
    source: str = "paper"
    design: str = PAPER_VALUE

    def family(self) -> bool:
        """One gain per priority level (Km1, Km2, ...)."""
        return self.shape == "level"


def RAM(v: Variant) -> bool:
    return v.scheme == "ram"


def LOWER(v: Variant) -> bool:
    return v.scheme == "ram" and v.lower_filtered


SPECS: tuple[GainSpec, ...] = (
    GainSpec("h", "1", "positive", "control period [s]", role="period", default=None, design="1 / rate"),
    GainSpec("alpha", "1", "positive", "task error gain alpha [1/s]", default=10.0,
             design="min(10, 0.5 / h): the task loop's margin >= 4"),
    GainSpec("Kp", "n x n", "spd", "joint sliding gain K_p [N m s/rad]",
             design="w_J Mbar, Mbar the mean M(q) along the path, w_J = min(5 alpha, the largest w with "
             "joint-loop margin >= 4)"),
    GainSpec("Km", "level", "spd", "task gain K_m<i> of priority level i (the primary task's K_m1)",
             when_doc="K_m1 always; K_m2 ... per lower level in RAM", default=0.5,
             design="K_m1 = 0.025 w_J lbar_1, K_mi = 0.005 w_J lbar_i for lower levels (lbar_i the smallest "
             "eigenvalue of level i's mean task-space inertia); the paper's K_m1 = 0.5, K_m2 = 0.1"),
    GainSpec("lambda_max", "1", "positive", "maximum damping (Gaussian SRI) / gamma_max (C-H DLS)", default=0.1),
    GainSpec("eps", "1", "positive", "singular region size epsilon", default=0.04),
    GainSpec("sigma_r", "1", "positive", "rank threshold of the stacked null-space projectors "
             "(levels 3 and below; below eps)", when=lambda v: v.levels > 2, when_doc="three or more levels",
             default=0.01, source="ramgen"),
    GainSpec("Gamma_d", "pd x pd", "spd", "constant gain for theta_d (P_d(0))", role="estimate",
             when=lambda v: v.scheme == "ch", when_doc="C-H", design="P_d(0) of [estimates]"),
    GainSpec("Gamma_k", "pk x pk", "spd", "constant gain for theta_k (P_k(0))", role="estimate",
             when=lambda v: v.scheme == "ch", when_doc="C-H", design="P_k(0) of [estimates]"),
    GainSpec("Delta", "1", "positive", "dead-zone threshold Delta for mu", when=RAM, when_doc="RAM", default=2e-3),
    GainSpec("Rd", "n x n", "spd", "prediction-error weight R_d", when=RAM, when_doc="RAM", default=5.0,
             design="5 I, halved while the theta_d loop's margin is below 4 and halving raises it"),
    GainSpec("Rk", "m x m", "spd", "prediction-error weight R_k", when=RAM, when_doc="RAM", default=0.8,
             design="0.8 I, halved while the theta_k loop's margin is below 4 and halving raises it"),
    GainSpec("lambda_f", "1", "positive", "torque filter bandwidth lambda_f [1/s]", when=RAM, when_doc="RAM",
             default=2.0, design="min(2, 0.1 / h)"),
    GainSpec("lambda_fk", "m x 1", "positive", "task filter bandwidths lambda_fk per task row [1/s]",
             when=RAM, when_doc="RAM", default=20.0, design="min(20, 0.1 / h) on every row"),
    GainSpec("L_dk", "1", "positive", "coupling adaptation gain L_dk", when=RAM, when_doc="RAM", default=1.2),
    GainSpec("S", "1", "positive", "coupling leakage (fraktur S) [1/s]", when=RAM, when_doc="RAM", default=0.1),
    GainSpec("L_r", "1", "positive", "robust bound adaptation gain L_r", when=RAM, when_doc="RAM", default=1.0,
             design="min(1, 2 N l_min(M) / (4 h g)), g = tanh(2 h / T_D) (1 in the paper law)"),
    GainSpec("N", "1", "positive", "robust bound leakage (fraktur N) [1/s]", when=RAM, when_doc="RAM", default=0.1),
    GainSpec("zeta", "1", "positive", "tanh smoothing width zeta [rad/s]", when=RAM, when_doc="RAM", default=0.01),
    GainSpec("lambda_d", "1", "positive", "BGF maximum forgetting rate for P_d [1/s]", when=RAM, when_doc="RAM",
             default=1.0),
    GainSpec("k0_d", "1", "positive", "BGF bound on |P_d|_F", when=RAM, when_doc="RAM", default=20.0,
             design="max(20, 3 |P_d(0)|_F), scaled down (with P_d(0) where the file gives none) to theta_d loop margin 4"),
    GainSpec("lambda_k", "1", "positive", "BGF maximum forgetting rate for P_k [1/s]", when=RAM, when_doc="RAM",
             default=5.0),
    GainSpec("k0_k", "1", "positive", "BGF bound on |P_k|_F", when=RAM, when_doc="RAM", default=10.0,
             design="max(10, 3 |P_k(0)|_F), scaled down (with P_k(0) where the file gives none) to theta_k loop margin 4"),
    GainSpec("T_shape", "1", "positive", "transition shaping time constant T [s]", when=RAM, when_doc="RAM",
             default=0.01, source="ramgen", design="max(0.01, 10 h)"),
    GainSpec("nu", "1", "nonneg", "coupling-law normalization nu (default law only)", when=RAM, when_doc="RAM",
             default=5e-5, source="ramgen", design="5e-5 2^j, the smallest j >= 0 with theta_dk margin >= 4"),
    GainSpec("tau_limit", "n x 1", "positive", "actuator torque limits [N m] (larger than any torque: none)",
             role="limit", when=RAM, when_doc="RAM", design="[limits] torque"),
    GainSpec("rho_dk", "1", "positive", "relative radius of theta_dk's consistency ball around "
             "theta_dk(theta_d, theta_k) (default law)", when=lambda v: v.scheme == "ram" and v.law == "default",
             when_doc="RAM, default law", default=0.4, source="ramgen",
             design="0.4; 0.1 with encoders or camera noise in [sensing] (the noise drives theta_dk across its ball)"),
    GainSpec("T_D", "1", "positive", "time constant of the filter of s_q that drives the robust "
             "bound's adaptation [s] (default law)", when=lambda v: v.scheme == "ram" and v.law == "default",
             when_doc="RAM, default law", default=0.05, source="ramgen"),
    GainSpec("b_max", "1", "positive", "bound on every lower level's damped-inverse gain |(J_i N_{i-1})*|",
             when=LOWER, when_doc="bounded resolution with lower levels", default=25.0,
             source="ramgen"),
    GainSpec("b_1", "1", "positive", "bound on the primary task's damped-inverse gain |J_1*|: damping from "
             "sigma_min(J_1) < 2/b_1 on, none above (bounded resolution)",
             when=lambda v: v.resolution == "bounded" and v.scheme == "ram", when_doc="RAM, bounded resolution",
             default=40.0, source="ramgen"),
    GainSpec("v_max", "1", "positive", "bound on each lower level's joint-velocity contribution [rad/s]",
             when=LOWER, when_doc="bounded resolution with lower levels", default=2.5,
             source="ramgen", design="min(2.5, 0.5 min_j qd_max_j), the joint velocity limits of the URDF "
             "or [limits] qd_max"),
    GainSpec("T_v", "1", "positive", "time constant of the lower levels' contribution filters [s]",
             when=LOWER, when_doc="bounded resolution with lower levels", default=0.05,
             source="ramgen", design="1 / (2 alpha): damping 0.71"),
    GainSpec("e_max", "1", "positive", "clamp of the primary task error in the reference velocity "
             "(task units)", when=lambda v: v.resolution == "bounded" and v.scheme == "ram",
             when_doc="RAM, bounded resolution", default=0.05, source="ramgen"),
    GainSpec("f_v", "1", "nonneg", "cutoff of the step's joint-velocity estimator [Hz]: 0 uses the qd input; "
             "> 0 the backward difference of the q inputs through an exact first-order low-pass (qd read at "
             "the first step only)", role="sensing", default=0.0, source="ramgen",
             design="[sensing] velocity_cutoff_hz with velocity_filter = \"step\" (without it f_J / tan 10 deg, f_J "
             "the joint loop's fastest mode, at most 0.4/h), else 0"),
)
BY_NAME = {s.name: s for s in SPECS}
KM = BY_NAME["Km"]
KM_LOWER_DEFAULT = 0.1   # the paper's K_m2: every level below the first


def spec(name: str) -> GainSpec:
    """The row of a gain; Km1, Km2, ... are the rows of the family Km."""
    if name in BY_NAME:
        return BY_NAME[name]
    if name.startswith("Km") and name[2:].isdigit() and int(name[2:]) >= 1:
        return KM
    raise KeyError(name)


def names(role: str | None = None) -> tuple[str, ...]:
    return tuple(s.name for s in SPECS if role is None or s.role == role)


def default(name: str) -> float | None:
    """The default value of a gain (Km<i>: 0.5 for level 1, 0.1 below)."""
    s = spec(name)
    if s is KM:
        return s.default if name == "Km1" else KM_LOWER_DEFAULT
    return s.default


def defaults() -> dict[str, float]:
    """name -> default of every gain with one (the family as Km1, Km2)."""
    out = {}
    for s in SPECS:
        if s.family():
            out["Km1"], out["Km2"] = s.default, KM_LOWER_DEFAULT
        elif s.default is not None:
            out[s.name] = s.default
    return out


def blocks(v: Variant, n: int, m: int, rows: list[int], pd: int, pk: int) -> list[tuple[str, int, int, str]]:
    """(name, rows, cols, doc) of every block of the gains vector of a variant, in layout order."""
    size = {"1": (1, 1), "n x n": (n, n), "m x m": (m, m), "m x 1": (m, 1), "n x 1": (n, 1),
            "pd x pd": (pd, pd), "pk x pk": (pk, pk)}
    out = []
    for s in SPECS:
        if s.family():
            for i, r in enumerate(rows if v.scheme == "ram" else rows[:1]):
                doc = ("primary task gain K_m1" if i == 0 else
                       f"level-{i + 1} task gain K_m{i + 1}" if len(rows) > 2 else "subtask gain K_m2")
                out.append((f"Km{i + 1}", r, r, doc))
        elif s.when(v):
            out.append((s.name, *size[s.shape], s.doc))
    return out


def markdown() -> str:
    """docs/gains.md: the reference of every gain, from the table."""
    lines = ["# Gains", "",
             "Generated from `ramgen/control/gains.py` (`python -m ramgen.control.gains > docs/gains.md`);",
             "a test fails when this file is stale. Every gain of a scenario's `[gains]` table is optional:",
             "the gain designer derives what a scenario leaves out, from the robot's inertia along the",
             "desired path and the rate (\"design\"). `[gains.paper]` / `[gains.default]` override entries",
             "for one law. Scalars given for a matrix gain mean `s I`; a list of n numbers, the diagonal.", "",
             "| gain | shape | constraint | controllers | default | design | meaning |",
             "|---|---|---|---|---|---|---|"]
    for s in SPECS:
        if s.family():
            dflt = f"{s.default:g} (K_m1), {KM_LOWER_DEFAULT:g} (lower levels)"
        else:
            dflt = "—" if s.default is None else f"{s.default:g}" + (" (ours)" if s.source == "ramgen" else "")
        name = "Km1, Km2, ..." if s.family() else s.name
        role = "" if s.role == "gain" else f" (set by {s.role}, not in `[gains]`)"
        lines.append(f"| `{name}` | {s.shape} | {s.constraint} | {s.when_doc} | {dflt} | {s.design} | "
                     f"{s.doc}{role} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(markdown())

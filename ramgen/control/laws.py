"""The control laws, written once as CasADi graphs: RAM (paper eqs 33-43, 61-66, 68) and C-H.

Each law is a discrete-time step with period ``h`` (a gain) and zero-order hold:

    (state, inputs, gains) -> (state_next, tau_cmd, diagnostics)

built from the generated model Functions (so it needs no SymPy).  The same graph is
serialized into ``generated/<robot>/`` for the Python runtime and emitted as C.

Variants (``LawOptions``):

* ``scheme``: ``"ram"`` or ``"ch"`` (the comparison scheme, SPEC's reconstruction).
* ``law``: ``"paper"`` keeps the paper's continuous-time laws and integrates every
  internal state by forward Euler at the control rate, exactly as a direct
  implementation would.  ``"default"`` is the law ramgen ships for 1 kHz (``ramgen/control/adaptation.py``).
* ``resolution``: ``"bounded"`` (eqs 61-63 made safe for any estimate, ``ramgen/control/resolution.py``; the
  default law's), ``"gaussian"`` (eqs 61-63 as published; the paper law's), ``"exact"``
  (eq. 21, independent case: mu = 1 and the exact pseudo-inverse), ``"alternative"``
  (eq. 68).  A variant's tag names the resolution only where it is not its law's own.

The step is composed of pieces, one module each:

* ``ramgen/control/layouts.py``: the vectors a step reads and writes (gains, state, inputs,
  diagnostics);
* ``ramgen/control/resolution.py``: the priority resolution of ``ramgen/control/priority.py``
  as the step uses it (qdr, its Jacobian G in x, its exact derivative) and the reference
  rates, with the bounded resolution's derivation;
* ``ramgen/control/adaptation.py``: per law, how the estimates, the filters and the
  bounded-gain-forgetting gains advance over one period, with the default law's derivations;
* ``ramgen/control/code.py``: the two forms of the step's code, ``Unrolled`` and
  ``Structured``, each supplying the linear algebra in its own order of operations
  (``ramgen/control/structured.py``: the structured form's own building blocks);
* ``ramgen/control/step.py``: ``build_step``, the composition, with the robust term, the
  transition shaping and the actuator limits.

This module owns the variants (``LawOptions``) and the task stack a step controls (levels,
known rows).
"""
from __future__ import annotations

from dataclasses import dataclass

from ramgen import tasks as registry
from ramgen.model.loader import GeneratedModel
from ramgen.control.priority import MAX_LEVEL_ROWS

SCHEMES = ("ram", "ch")
LAWS = ("paper", "default")
RESOLUTIONS = ("bounded", "gaussian", "exact", "alternative")
CANONICAL_RESOLUTION = {"default": "bounded", "paper": "gaussian"}


@dataclass(frozen=True)
class LawOptions:
    scheme: str = "ram"
    law: str = "default"
    resolution: str | None = None   # None: the law's own (CANONICAL_RESOLUTION)

    def __post_init__(self):
        # C-H has one discretization (forward Euler of its gradient laws) and its own
        # DLS resolution: law and resolution do not apply to it.
        if self.scheme == "ch":
            object.__setattr__(self, "law", "paper")
            object.__setattr__(self, "resolution", "gaussian")
        elif self.resolution is None:
            object.__setattr__(self, "resolution", CANONICAL_RESOLUTION.get(self.law, "gaussian"))

    @property
    def tag(self) -> str:
        if self.scheme == "ch":
            return "ch"
        own = CANONICAL_RESOLUTION.get(self.law)
        res = "" if self.resolution == own else f"_{self.resolution}"
        return f"ram_{self.law}{res}"


def controller_support(gm: GeneratedModel) -> str | None:
    """Why the controllers cannot be built for this robot's tasks, or None when they can."""
    try:
        _split_tasks(gm)
    except ValueError as exc:
        return str(exc)
    return None


def _split_tasks(gm: GeneratedModel) -> list[int]:
    """Rows per priority level, in priority order: each level the rows of its tasks (the
    robot file's ``level``; a task without it is a level of its own)."""
    rows = gm.level_rows()
    if not rows:
        raise ValueError(f"{gm.name}: the controllers need at least one task")
    big = next((i for i, r in enumerate(rows) if r > MAX_LEVEL_ROWS), None)
    if big is not None:
        names = ", ".join(repr(t["name"]) for t in gm.levels[big])
        raise ValueError(f"{gm.name}: level {big + 1} ({names}) has {rows[big]} rows "
                         f"(a priority level takes {MAX_LEVEL_ROWS} at most)")
    if sum(rows) > gm.n:
        raise ValueError(f"{gm.name}: the task stack has {sum(rows)} rows, more than the {gm.n} joints")
    return rows


def levels(gm: GeneratedModel) -> int:
    """Number of priority levels k (the robot file's tasks, grouped by their ``level``)."""
    return len(_split_tasks(gm))


def known_rows(gm: GeneratedModel) -> list[int]:
    """Task rows whose velocity is known exactly (their kind's KNOWN, ramgen.tasks: Y_k = 0)."""
    return [t["row"] + r for t in gm.tasks if registry.known(t) for r in range(int(t["dim"]))]


def lower_filtered(gm: GeneratedModel, opts: LawOptions) -> bool:
    """Whether the step has the bounded resolution's lower levels: subtasks, whose gains are
    bounded (b_max), velocities saturated (v_max) and contributions filtered (state v_f, T_v).
    (C-H's resolution is always its own DLS, so "bounded" implies RAM.)"""
    return levels(gm) > 1 and opts.resolution == "bounded"

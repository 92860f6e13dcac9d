"""Loading of a generated robot model: the manifest and the serialized CasADi Functions."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ramgen import tasks as registry
from ramgen.paths import generated_dir


class ModelNotFound(FileNotFoundError):
    pass


@dataclass(frozen=True)
class TaskRow:
    """One row of the task vector x: its name (x1_x, x1_z, x2, ...), SI unit, what it is,
    column in x, and the task it belongs to (name and kind)."""

    name: str
    unit: str
    what: str
    column: int
    task: str
    kind: str


def task_rows(tasks: list[dict]) -> list[TaskRow]:
    """Every row of a manifest's task list, in the order of x, named by its kind
    (ramgen.tasks: e.g. a tip position's x1_x [m], a joint angle [rad], a unit axis'
    components [1], a squared distance [m^2]; name_i, or the task's name for one row)."""
    out = []
    for t in tasks:
        c = int(t["row"])
        out += [TaskRow(name, unit, what, c + i, t["name"], t["kind"])
                for i, (name, unit, what) in enumerate(registry.task_rows(t))]
    return out


@dataclass
class GeneratedModel:
    """One robot's generated model: named parameter vectors and CasADi Functions."""

    name: str
    folder: Path
    manifest: dict
    functions: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.manifest["n"])

    @property
    def m(self) -> int:
        return int(self.manifest["m"])

    @property
    def tasks(self) -> list[dict]:
        return self.manifest["tasks"]

    @property
    def levels(self) -> list[list[dict]]:
        """The priority levels, in order, each the list of its tasks (a task's ``level`` in the
        manifest; without it each task is a level of its own)."""
        out: list[list[dict]] = []
        for i, t in enumerate(self.tasks):
            lv = int(t.get("level", i + 1))
            if lv > len(out):
                out.append([])
            out[lv - 1].append(t)
        return out

    def level_rows(self) -> list[int]:
        """Rows of each priority level (its tasks' rows together, contiguous in x)."""
        return [sum(int(t["dim"]) for t in lv) for lv in self.levels]

    def names(self, vector: str) -> list[str]:
        return [p["name"] for p in self.manifest[vector]]

    def true(self, vector: str) -> np.ndarray:
        """True values of theta_d, theta_k or kin_base from the description."""
        return np.array([p["value"] for p in self.manifest[vector]], dtype=float)

    @property
    def theta_d(self) -> np.ndarray:
        return self.true("theta_d")

    @property
    def theta_k(self) -> np.ndarray:
        return self.true("theta_k")

    @property
    def theta_kb(self) -> np.ndarray:
        return self.true("kin_base")

    @property
    def theta_dk(self) -> np.ndarray:
        return np.asarray(self.f("theta_dk")(self.theta_d, self.theta_k)).ravel()

    def f(self, quantity: str) -> ca.Function:
        """The CasADi Function ``<robot>_<quantity>``, loaded on first use."""
        if quantity not in self.functions:
            path = self.folder / f"{self.name}_{quantity}.casadi"
            if not path.exists():
                raise ModelNotFound(f"{path}: no such generated function (run `make generate`)")
            self.functions[quantity] = ca.Function.deserialize(path.read_text().strip())
        return self.functions[quantity]

    def f_or_build(self, quantity: str, build) -> ca.Function:
        """The serialized ``<robot>_<quantity>`` when generated/ has it, else ``build()``
        (the same code that serialized it, for variants make generate does not emit)."""
        try:
            return self.f(quantity)
        except ModelNotFound:
            return build()

    def eval(self, quantity: str, *args) -> np.ndarray:
        """Evaluate a Function numerically; a single output comes back as an ndarray."""
        out = self.f(quantity)(*[np.asarray(a, dtype=float) for a in args])
        if isinstance(out, (list, tuple)):
            return [np.asarray(o) for o in out]
        arr = np.asarray(out)
        return arr.ravel() if arr.shape[1:] == (1,) else arr


def load_model(name: str, generated: Path | None = None) -> GeneratedModel:
    folder = Path(generated or generated_dir()) / name
    mf = folder / "manifest.json"
    if not mf.exists():
        raise ModelNotFound(f"{mf}: no generated model {name!r} (run `make generate`)")
    return GeneratedModel(name=name, folder=folder, manifest=json.loads(mf.read_text()))

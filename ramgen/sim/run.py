"""A scenario's closed-loop run by name: the plant (``[plant] engine``, "builtin" or "mujoco")
and the controller backend ("casadi" or "c"), each a ``ramgen.sim.driver.Plant``."""
from __future__ import annotations

from ramgen.scenario.parse import Scenario
from ramgen.sim.cbackend import simulate_c
from ramgen.sim.driver import Result
from ramgen.sim.mujoco_plant import simulate_mujoco
from ramgen.sim.simulate import simulate


def run(sc: Scenario, plant: str | None = None, backend: str = "casadi", progress: bool | str = True,
        save_every: int = 1, ctrl=None, states: bool = True) -> Result:
    """The run on ``plant`` (default: the scenario's engine) under the ``backend`` step; ``ctrl``:
    a CasADi step instead of the variant's; ``states=False``: no state rows (the C loop's
    option, what a sweep reads)."""
    if (plant or sc.engine) == "mujoco":
        return simulate_mujoco(sc, progress, save_every, backend, ctrl)
    if backend == "c":
        return simulate_c(sc, progress, save_every, states)
    return simulate(sc, progress, ctrl, save_every)

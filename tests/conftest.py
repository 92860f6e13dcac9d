"""Shared fixtures: the generated models of the example robots, the paper's arm and scenario."""
from pathlib import Path

import numpy as np
import pytest

from ramgen.describe.load import load_robot
from ramgen.model.loader import load_model
from ramgen.scenario.parse import load_scenario

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = {"paper_arm": ROOT / "robots/paper_arm.toml",
          "planar2": ROOT / "robots/planar2.toml",
          "planar4": ROOT / "robots/planar4.toml",
          "planar5": ROOT / "robots/planar5.toml"}


@pytest.fixture(params=sorted(ROBOTS), scope="session")
def robot_name(request):
    return request.param


@pytest.fixture(scope="session")
def gmodel(robot_name):
    """The generated model (manifest + CasADi Functions) of each example robot."""
    return load_model(robot_name)


@pytest.fixture(scope="session")
def robot(robot_name):
    """The parsed robot description of each example robot."""
    return load_robot(ROBOTS[robot_name])


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture(scope="module")
def gm():
    """The paper's arm (a module may define its own ``gm``)."""
    return load_model("paper_arm")


@pytest.fixture(scope="module")
def scenario():
    """scenarios/paper.toml, loaded (a module may define its own ``scenario``)."""
    return load_scenario(ROOT / "scenarios" / "paper.toml")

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


# --------------------------------------------------------------------------- tiers and workers
#
# `make test` runs the whole suite on two xdist workers (--dist loadgroup); `make test-fast`
# runs the tests marked ``fast`` below (the edit loop: identities, parsers, CLI errors, layers).
#
# Grouping: a test that uses a module- or session-scoped fixture of its own module (a
# regenerated tree, a compiled library, a long closed loop) runs on the worker that runs its
# module's other such tests, so the fixture is built once per run; its parameter of the
# robot (``robot_name``) splits the group, since the fixtures are per robot.  Every other
# test is scheduled alone.  The heaviest groups go first (longest first keeps the two
# workers busy to the end).

# modules whose tests share state that is not a fixture (test_scenarios: an lru_cache of runs)
GROUP_WHOLE_MODULE = {"test_scenarios"}

# scheduled first, in this order (measured: the slowest units of the suite)
HEAVY_FIRST = [
    "test_sweep.py::test_sigint_then_rerun_computes_only_the_missing_rows",
    "test_spatial_codegen.py::test_every_source_compiles_strict",
    "test_spatial_codegen.py::test_sanitizers",
    "test_usability.py::test_stack_figure_bounds_the_measured_frames",
    "test_weld.py",
    "test_own_arm.py",
    "test_prismatic.py::test_rail_arm_generates_designs_and_tracks_at_1khz",
    "test_structured.py",
    "test_sweep.py::test_worker_killed_mid_sweep_is_rescheduled",
    "test_spatial.py",
    "test_spatial_codegen.py",
    "test_generate.py",
    "test_codegen.py",
    "test_scenarios.py",
    "test_mujoco.py",
    "test_usability.py",
    "test_gaincheck.py",
]

# the fast tier: whole modules, and single tests (by function name) of the others
FAST_MODULES = {"test_identities", "test_layers", "test_priority", "test_trajectory", "test_tiers",
                "test_numpy_oracle", "test_gain_table", "test_task_kinds", "test_scenario_schema", "test_docs"}
FAST_TESTS = {
    "test_cli": {"test_bad_scenario_one_line_exit_2", "test_bad_arguments_one_line_exit_2", "test_out_is_a_file",
                 "test_missing_scenario_file"},
    # the robot-file parser in process; its command-line cases (a generator process each) are not
    "test_generate": {"test_load_robot_rejects", "test_load_robot_accepts_examples", "test_mutations_are_single_edits"},
    "test_sweep": {"test_bad_sweep_is_one_line_exit_2_nothing_written", "test_bad_arguments",
                   "test_sweep_file_replaces_the_scenarios_table", "test_scale_multiplies_the_files_value",
                   "test_samples_depend_only_on_seed_and_index", "test_wilson_interval_matches_scipy"},
    "test_sensing": {"test_bad_sensing_is_one_line", "test_evaluator_refuses_anything_but_arithmetic",
                     "test_noise_depends_only_on_the_seed", "test_formulas_reproduce_the_manifest"},
    "test_bounded": {"test_floor_constant_proves_the_bound", "test_robust_driver_is_the_exact_filter"},
    "test_spatial": {"test_row_reducer_is_exact"},
    "test_mujoco": {"test_unknown_engine_one_line_exit_2"},
    "test_usability": {"test_lambda_fk_one_entry_list_only_for_one_row", "test_law_gain_table_replaces_gains_for_its_law_only",
                       "test_law_gain_table_checked_like_gains", "test_law_gain_entry_must_be_a_table",
                       "test_duplicated_task_refused", "test_huge_duration_refused_in_one_line",
                       "test_save_every_over_the_memory_budget_refused", "test_storage_plan_keeps_long_runs_under_the_budget",
                       "test_version_help_defaults_and_compare_folder", "test_runtime_paths_follow_the_override",
                       "test_progress_bar_shows_eta", "test_readme_and_example_quote_the_headers_stack_figure",
                       "test_header_documents_init_inputs_and_linking"},
    "test_codegen": {"test_date_pattern_sanity"},
    "test_gaincheck": {"test_bad_input_one_line"},
}


def _module(item) -> str:
    return item.path.stem


def _own_shared_fixtures(item) -> bool:
    """Whether the test uses a module- or session-scoped fixture defined in its own module."""
    mod = item.parent.nodeid if item.parent is not None else ""
    for name in item.fixturenames:
        defs = item._fixtureinfo.name2fixturedefs.get(name)
        if defs and defs[-1].scope in ("module", "session", "package") and defs[-1].baseid == mod:
            return True
    return False


def _group(item) -> str | None:
    mod = _module(item)
    if mod in GROUP_WHOLE_MODULE:
        return mod
    if not _own_shared_fixtures(item):
        return None
    robot = getattr(getattr(item, "callspec", None), "params", {}).get("robot_name")
    return f"{mod}[{robot}]" if robot else mod


def _heaviness(item) -> int:
    rel = f"{item.path.name}::{item.originalname if hasattr(item, 'originalname') else item.name}"
    for i, prefix in enumerate(HEAVY_FIRST):
        if rel == prefix or rel.startswith(prefix + "::") or item.path.name == prefix:
            return i
    return len(HEAVY_FIRST)


def pytest_configure(config):
    if hasattr(config, "workerinput"):
        config.pluginmanager.register(_HeaviestFirst(), "ramgen-heaviest-first")
    config.addinivalue_line("markers", "fast: the edit loop's tier (make test-fast): no closed loop, no compiler, "
                                       "no generation; set in tests/conftest.py")


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    for item in items:
        mod = _module(item)
        name = getattr(item, "originalname", item.name)
        if mod in FAST_MODULES or name in FAST_TESTS.get(mod, ()):
            item.add_marker(pytest.mark.fast)
        g = _group(item)
        if g is not None:
            item.add_marker(pytest.mark.xdist_group(g))


class _HeaviestFirst:
    """On an xdist worker (make test passes --no-loadscope-reorder): the units in the order of
    HEAVY_FIRST, each group's tests together, the rest in collection order after them.  Runs
    after pytest's own reordering (by fixture parameter), which it keeps within a unit."""

    @pytest.hookimpl(trylast=True)
    def pytest_collection_modifyitems(self, config, items):
        key = {}
        for item in items:
            unit = _group(item) or item.nodeid
            key[unit] = min(key.get(unit, len(HEAVY_FIRST)), _heaviness(item))
        first = {}
        for i, item in enumerate(items):
            first.setdefault(_group(item) or item.nodeid, i)
        items.sort(key=lambda it: (key[_group(it) or it.nodeid], first[_group(it) or it.nodeid]))

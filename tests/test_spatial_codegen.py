"""The generated C of the spatial arm (generated/panda/) under the same checks as the planar
robots' (tests/test_codegen.py): strict compilation under gcc and clang, C == CasADi on
1000 random inputs per function, NaN/Inf status, provenance, no timestamps, ASan/UBSan."""
from __future__ import annotations

import shutil
import subprocess

import pytest

from ramgen.model.loader import load_model
from test_codegen import (c_lib, cmodel, sanitizer_ok, test_c_matches_casadi,  # noqa: F401
                          test_every_manifest_function_is_exported,
                          test_header_is_self_contained_and_guarded, test_header_prototypes_match_manifest,
                          test_no_timestamp, test_nonfinite_input_rejected, test_provenance_block,
                          test_sanitizers, test_true_parameter_arrays)


@pytest.fixture(scope="session")
def robot_name():
    return "panda"


@pytest.fixture(scope="session")
def gmodel(robot_name):
    return load_model(robot_name)


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_every_source_compiles_strict(robot_name, compiler, tmp_path):
    """Model, plant, the structured controllers and the simulation drivers."""
    from test_codegen import GENERATED
    cc = shutil.which(compiler)
    if cc is None:
        pytest.skip(f"{compiler} not installed")
    sources = sorted((GENERATED / robot_name).glob("*.c"))
    assert {s.name for s in sources} >= {"panda_model.c", "panda_plant.c", "panda_ram.c", "panda_ch.c"}
    for src in sources:
        p = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O1", "-c", str(src),
                            "-o", str(tmp_path / (src.stem + ".o"))], capture_output=True, text=True)
        assert p.returncode == 0 and p.stderr == "", (src.name, p.stderr)


def test_controllers_are_structured(gmodel):
    assert "controllers_unsupported" not in gmodel.manifest
    assert {"ram_default", "ram_paper", "ch"} <= set(gmodel.manifest["controllers"])
    for tag, rec in gmodel.manifest["controllers"].items():
        assert rec["code"] == "structured", tag


def test_controller_header_documents_the_spatial_task_rows():
    """The Panda's C header lists x's rows as ramgen.model.loader.task_rows names them (the names
    metrics.json and the CSV use), each with what it is and its unit."""
    from ramgen.report.metrics import task_rows
    gm = load_model("panda")
    head = (gm.folder / "panda_ram.h").read_text()
    for line in ("x1_x: position of tool, x (base frame) [m]", "x2_y: axis of tool, y (base frame) [1]",
                 "x3: position of panda_link4, z (base frame) [m]"):
        assert line in head
    assert "squared distance" not in head
    assert [nm for nm, _ in task_rows(gm)] == ["x1_x", "x1_y", "x1_z", "x2_x", "x2_y", "x3"]


def test_controllers_evaluate_cos_and_sin_of_q_once(gmodel):
    """Every structured controller computes cos q and sin q in one place, for all its model
    Functions (ramgen.control.structured.trig_inputs): one loop of each, no other call of either."""
    import re
    for tag in ("ram", "ram_paper", "ch"):
        code = (gmodel.folder / f"panda_{tag}.c").read_text()
        for fn in ("cos", "sin"):
            calls = re.findall(rf"\b{fn}\(", code)
            assert len(calls) == 1, (tag, fn, len(calls))

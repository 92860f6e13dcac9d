"""A 5-joint arm with generic frames (rpy angles that are not multiples of pi/2, oblique
joint axes): the base-parameter reduction (rank tests mod a prime, the echelon form
rebuilt by multi-modular reconstruction, ``derive/baseparams.py``) is the exact one, and
the derived dynamics agree with Pinocchio built from the same URDF."""
from __future__ import annotations

import math
import random
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from ramgen.derive import baseparams as bp
from ramgen.derive import recursion as rc
from ramgen.derive.spatial import SpatialSX, derive_spatial
from ramgen.describe.load import load_robot

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import pin_arm as pin_arm_module  # noqa: E402

REL_TOL = 1e-10
JOINTS = [  # xyz, rpy, axis, mass, com, (ixx, ixy, ixz, iyy, iyz, izz)
    ("0 0 0.21", "0.3 -0.71 1.234", "0 0 1", 3.1, "0.01 -0.02 0.05", (0.02, 0.001, -0.002, 0.018, 0.0015, 0.012)),
    ("0.05 -0.11 0.02", "-1.1 0.4123 2.9", "0.267261 0.534522 0.801784", 2.7, "0.12 0.01 -0.03",
     (0.011, -0.0007, 0.0009, 0.025, 0.0004, 0.022)),
    ("0.3 0.02 -0.04", "2.05 -0.333 0.77", "0.6 0 -0.8", 1.9, "0.02 0.1 0.01", (0.009, 0.0005, 0.0003, 0.006, -0.0008, 0.01)),
    ("-0.02 0.24 0.03", "0.123 1.3 -2.2", "-0.408248 0.816497 0.408248", 1.2, "-0.01 0.03 0.07",
     (0.004, 0.0002, -0.0004, 0.005, 0.0003, 0.003)),
    ("0.01 0.02 0.09", "-0.6 0.05 0.9", "0 1 0", 0.6, "0.0 0.01 0.03", (0.001, 0.0, 0.0001, 0.0012, 0.0, 0.0009)),
]


def arm_files(folder: Path, tip: str = "link5") -> Path:
    out = ['<?xml version="1.0"?>\n<robot name="generic5">', '  <link name="base_link"/>']
    parent = "base_link"
    for k, (xyz, rpy, axis, m, com, I) in enumerate(JOINTS):
        link = f"link{k + 1}"
        out.append(f'  <link name="{link}"><inertial><origin xyz="{com}" rpy="0 0 0"/><mass value="{m}"/>'
                   f'<inertia ixx="{I[0]}" ixy="{I[1]}" ixz="{I[2]}" iyy="{I[3]}" iyz="{I[4]}" izz="{I[5]}"/>'
                   f'</inertial></link>')
        out.append(f'  <joint name="joint{k + 1}" type="revolute"><parent link="{parent}"/><child link="{link}"/>'
                   f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
                   f'<limit effort="50" lower="-2.8" upper="2.8" velocity="3"/></joint>')
        parent = link
    out.append("</robot>\n")
    (folder / "generic5.urdf").write_text("\n".join(out))
    (folder / "generic5.toml").write_text(
        '[robot]\nname = "generic5"\nurdf = "generic5.urdf"\nbase = "base_link"\n'
        f'tip = "{tip}"\n'
        'gravity = [0.0, 0.0, -9.81]\n\n'
        + ("" if tip == "link5" else "[robot.lock]\n" + "".join(
            f"joint{k} = 0.0\n" for k in range(int(tip[4:]) + 1, 6)) + "\n")
        + '[tool]\nmass = 0.4\ncom = [0.0, 0.01, 0.04]\n'
        'inertia = [0.0006, 0.0005, 0.0004, 0.0, 0.0, 0.0]\ntip = [0.01, 0.02, 0.11]\naxis = [0.0, 0.6, 0.8]\n\n'
        '[[tasks]]\nname = "x1"\nkind = "position"\nframe = "tool"\n')
    return folder / "generic5.toml"


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    toml = arm_files(tmp_path_factory.mktemp("generic5"))
    robot = load_robot(toml)
    return robot, derive_spatial(robot), pin_arm_module.urdf_model(robot, toml.parent)


def _dynamic_rows(robot):
    chain = rc.Chain(robot.joints, exact=True)
    cols = [(j, c) for j in range(robot.n) for c in range(10)]

    def rows(rng):
        cs, q, qd, qdd = bp.rational_state(rng, robot.n, chain.kinds)
        Y = rc.regressor_columns(chain, rc.kinematics(chain, cs, q, qd, qdd, list(robot.gravity_exact)), cols)
        return [[Y[c][i] for c in range(len(cols))] for i in range(robot.n)]
    return rows, len(cols)


def test_modular_reduction_is_the_exact_one(tmp_path):
    """The same pivots, rows (exact rationals) and sample count as the reduction that runs
    every step over the rationals (the arm's first three joints: that one takes minutes for
    all five); the rows reproduce every sampled row exactly."""
    robot = load_robot(arm_files(tmp_path, tip="link3"))
    rows, ncols = _dynamic_rows(robot)
    exact = bp._exact_reduction(rows, ncols, 11, 1)
    fast = bp.reduce_columns(rows, ncols, 11)
    assert fast == exact
    rng = random.Random(5)
    for row in rows(rng):
        back = [sum(row[p] * fast.rows[k][c] for k, p in enumerate(fast.pivots)) for c in range(ncols)]
        assert back == row


def test_mod_reducer_agrees_on_a_small_matrix():
    from fractions import Fraction as F
    rows = [[1, 2, 3, 4], [2, 4, 7, 9], [3, 6, 10, 13], [0, 0, 1, F(1, 3)]]
    it = iter([rows])
    red = bp.reduce_columns(lambda rng: next(it, []), 4, 0)
    ref = bp.RowReducer(4)
    for r in rows:
        ref.add(r)
    assert red.pivots == (0, 2, 3) and red.rows == ref.result(1).rows


def test_generic_arm_matches_pinocchio(arm):
    robot, model, (pmodel, data, fid) = arm
    red = model.dyn_reduction
    R = np.array([[float(x) for x in row] for row in red.rows])
    std = np.concatenate([pmodel.inertias[i].toDynamicParameters() for i in range(1, pmodel.njoints)])
    th = np.array([p.value for p in model.theta_d])
    np.testing.assert_allclose(R @ std, th, rtol=1e-12, atol=1e-14)
    sx = SpatialSX(model)
    S = sx.S
    f_M = ca.Function("M", [S["q"], S["theta_d"]], [sx.M])
    f_Yd = ca.Function("Yd", [S["q"], S["qd"], S["qdd"]], [sx.Yd])
    rng = np.random.default_rng(3)
    rows = []
    for _ in range(40):
        q, qd, qdd = (rng.uniform(-math.pi, math.pi, 5), rng.uniform(-2, 2, 5), rng.uniform(-2, 2, 5))
        Ystd = pin.computeJointTorqueRegressor(pmodel, data, q, qd, qdd)
        rows.append(Ystd.copy())
        Yd = np.array(f_Yd(q, qd, qdd))
        scale = max(1.0, np.abs(Ystd).max())
        assert np.abs(Yd - Ystd[:, list(red.pivots)]).max() / scale < REL_TOL
        assert np.abs(Yd @ R - Ystd).max() / scale < REL_TOL
        M = pin.crba(pmodel, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.abs(np.array(f_M(q, th)) - M).max() / max(1.0, np.abs(M).max()) < REL_TOL
    s = np.linalg.svd(np.vstack(rows), compute_uv=False)
    assert red.rank == int((s > s[0] * 1e-10).sum())

"""The spatial arm (robots/panda.toml, a URDF robot) against Pinocchio and its own identities.

Pinocchio builds the same arm from the same URDF (``buildModelFromUrdf``), locks the
finger joints at the robot file's values (``buildReducedModel``), appends the tool as a
body on the hand's joint and adds the tool tip as a frame.  The generated CasADi
Functions (generated/panda/, the true parameter values from the manifest) must agree with
``crba``, ``rnea``, ``computeCoriolisMatrix``, the frame placements and Jacobians on random
states, entry by entry.  The base-parameter count is checked against the numerical rank
of Pinocchio's ``computeJointTorqueRegressor`` stacked over random states.
"""
from __future__ import annotations

import math
import sys
import sysconfig
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from ramgen.derive.baseparams import RowReducer
from ramgen.describe.load import load_robot
from ramgen.derive.spatial import derive_spatial, dynamic_reduction
from ramgen.model.loader import load_model

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import pin_arm as pin_arm_module  # noqa: E402  (the same construction the benchmark uses)

ROOT = Path(__file__).resolve().parent.parent
PANDA = ROOT / "robots" / "panda.toml"
# Relative tolerance, max |generated - Pinocchio| / max(1, max |Pinocchio|): both sides are
# double-precision evaluations of exact recursions; the measured differences are ~1e-14.
REL_TOL = 1e-10
N_STATES = 200


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


@pytest.fixture(scope="module")
def robot():
    return load_robot(PANDA)


@pytest.fixture(scope="module")
def gm():
    return load_model("panda")


def pinocchio_arm(robot, gravity=True):
    """(model, data, tool-tip frame id) of the robot built by Pinocchio from its URDF."""
    model, data, fid = pin_arm_module.urdf_model(robot, PANDA.parent)
    if not gravity:
        model.gravity.linear = np.zeros(3)
    return model, data, fid


@pytest.fixture(scope="module")
def pin_arm(robot):
    return pinocchio_arm(robot)


def states(k, n=7, seed=20261213):
    rng = np.random.default_rng(seed)
    for _ in range(k):
        yield (rng.uniform(-math.pi, math.pi, n), rng.uniform(-2, 2, n), rng.uniform(-2, 2, n),
               rng.uniform(-2, 2, n))


# ----------------------------------------------------------------------------- parameters

def numerical_rank(model, data, k=40, seed=7) -> int:
    rows = [pin.computeJointTorqueRegressor(model, data, q, qd, qdd) for q, qd, qdd, _ in states(k, seed=seed)]
    s = np.linalg.svd(np.vstack(rows), compute_uv=False)
    return int((s > s[0] * 1e-10).sum())


def test_base_parameter_count_is_the_numerical_rank(robot, pin_arm, gm):
    model, data, _ = pin_arm
    assert len(gm.theta_d) == numerical_rank(model, data)
    assert len(gm.theta_d) < 10 * robot.n


def test_base_parameter_count_without_gravity(robot):
    model, data, _ = pinocchio_arm(robot, gravity=False)
    from dataclasses import replace
    from fractions import Fraction
    red, _ = dynamic_reduction(replace(robot, gravity_exact=(Fraction(0),) * 3, gravity=(0.0, 0.0, 0.0)))
    assert red.rank == numerical_rank(model, data)


def test_base_parameters_reproduce_the_standard_regressor(robot, pin_arm, gm):
    """Y_std theta_std = Y_d theta_d with Pinocchio's regressor and inertias, and
    Y_std = Y_d R (the exact combinations) at random states."""
    model, data, _ = pin_arm
    red = derive_spatial(robot).dyn_reduction
    R = np.array([[float(x) for x in row] for row in red.rows])
    std = np.concatenate([model.inertias[i].toDynamicParameters() for i in range(1, model.njoints)])
    np.testing.assert_allclose(R @ std, gm.theta_d, rtol=1e-13, atol=1e-15)
    for q, qd, qdd, _ in states(20):
        Ystd = pin.computeJointTorqueRegressor(model, data, q, qd, qdd)
        Yd = gm.eval("Yd", q, qd, qdd)
        assert rel_err(Yd, Ystd[:, list(red.pivots)]) < REL_TOL
        assert rel_err(Yd @ R, Ystd) < REL_TOL


def test_row_reducer_is_exact():
    """A dependent row adds nothing; the reduced rows reproduce the columns exactly."""
    from fractions import Fraction as F
    red = RowReducer(4)
    rows = [[1, 2, 3, 4], [2, 4, 7, 9], [3, 6, 10, 13], [0, 0, 1, F(1, 3)]]
    added = [red.add(r) for r in rows]
    assert added == [True, True, False, True]
    res = red.result(1)
    assert res.pivots == (0, 2, 3)
    W = [[F(x) for x in r] for r in rows]
    for r in W:  # each row is its pivot entries times R
        back = [sum(r[p] * res.rows[k][c] for k, p in enumerate(res.pivots)) for c in range(4)]
        assert back == r


# ----------------------------------------------------------------------------- dynamics

def test_dynamics_match_pinocchio(pin_arm, gm):
    model, data, _ = pin_arm
    th = gm.theta_d
    worst = {"M": 0.0, "nle": 0.0, "C": 0.0, "g": 0.0, "Yd": 0.0}
    for q, qd, qdd, _ in states(N_STATES):
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        worst["M"] = max(worst["M"], rel_err(gm.eval("M", q, th), M))
        worst["nle"] = max(worst["nle"], rel_err(gm.eval("nle", q, qd, th), pin.rnea(model, data, q, qd, 0 * qd)))
        worst["g"] = max(worst["g"], rel_err(gm.eval("g", q, th), pin.computeGeneralizedGravity(model, data, q)))
        worst["C"] = max(worst["C"], rel_err(gm.eval("C", q, qd, th), pin.computeCoriolisMatrix(model, data, q, qd)))
        worst["Yd"] = max(worst["Yd"], rel_err(gm.eval("Yd", q, qd, qdd) @ th, pin.rnea(model, data, q, qd, qdd)))
    assert max(worst.values()) < REL_TOL, worst


def _mdot(gm, q, qd):
    """dM/dt along qd by automatic differentiation of the M Function."""
    qs = ca.SX.sym("q", len(q))
    M = gm.f("M")(qs, gm.theta_d)
    Md = ca.Function("Md", [qs], [ca.reshape(ca.jtimes(ca.vec(M), qs, ca.DM(qd)), len(q), len(q))])
    return np.asarray(Md(q))


def test_skew_symmetry_and_regressor_identities(pin_arm, gm):
    model, data, _ = pin_arm
    th = gm.theta_d
    for q, qd, qddr, qdr in states(N_STATES // 4):
        M, C, g = gm.eval("M", q, th), gm.eval("C", q, qd, th), gm.eval("g", q, th)
        Md = _mdot(gm, q, qd)
        S = Md - 2 * C
        assert rel_err(S, -S.T) < REL_TOL
        assert rel_err(gm.eval("Ydr", q, qd, qdr, qddr) @ th, M @ qddr + C @ qdr + g) < REL_TOL
        assert rel_err(gm.eval("Ya", q, qd) @ th, M @ qd) < REL_TOL
        assert rel_err(gm.eval("Yb", q, qd) @ th, -Md @ qd + C @ qd + g) < REL_TOL
        dM = gm.eval("dM", q)
        n = len(q)
        assert rel_err(sum(th[i] * dM[:, i * n:(i + 1) * n] for i in range(len(th))), M) < REL_TOL
        tau = gm.eval("Yd", q, qd, qddr) @ th
        assert rel_err(gm.eval("fd", q, qd, tau, th), qddr) < 1e-8  # a 7x7 solve: cond(M) ~ 1e3


# ----------------------------------------------------------------------------- tasks

def _tool_axis(robot):
    return np.array([float(x) for x in robot.tool.axis])


def test_task_maps_and_jacobians_match_pinocchio(robot, pin_arm, gm):
    """Every task row against Pinocchio's frame placements and frame Jacobians: the tool's
    position and axis, and a position task on a link frame (the Panda's elbow)."""
    model, data, fid = pin_arm
    a = _tool_axis(robot)
    for q, qd, _, _ in states(N_STATES):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        want_x, want_J = [], []
        for t in robot.tasks:
            f = fid if t.frame == "tool" else model.getFrameId(t.frame)
            oMf = data.oMf[f]
            Jf = pin.computeFrameJacobian(model, data, q, f, pin.LOCAL_WORLD_ALIGNED)
            if t.kind == "position":
                want_x.append(oMf.translation[list(t.rows)])
                want_J.append(Jf[:3][list(t.rows)])
            elif t.kind == "axis":
                d = oMf.rotation @ a
                want_x.append(d[list(t.rows)])
                want_J.append((-pin.skew(d) @ Jf[3:])[list(t.rows)])
            else:
                raise AssertionError(f"no Pinocchio reference for task kind {t.kind}")
        assert rel_err(gm.eval("x", q, gm.theta_kb), np.concatenate(want_x)) < REL_TOL
        J = gm.eval("J", q, gm.theta_k)
        assert rel_err(J, np.vstack(want_J)) < REL_TOL
        assert rel_err(gm.eval("Yk", q, qd) @ gm.theta_k, J @ qd) < REL_TOL


def test_jacobian_matches_finite_differences(gm):
    h = 1e-6
    for q, _, _, _ in states(10):
        J = gm.eval("J", q, gm.theta_k)
        fd = np.column_stack([(gm.eval("x", q + h * e, gm.theta_kb) - gm.eval("x", q - h * e, gm.theta_kb)) / (2 * h)
                              for e in np.eye(len(q))])
        assert np.abs(J - fd).max() < 1e-8  # central differences: O(h^2) + rounding/h ~ 1e-10


def test_coupling_regressor_identity(gm):
    """Ybar(q, qd, G) theta_dk = M G Yk theta_k = M G xdot with the true parameters."""
    rng = np.random.default_rng(3)
    th, tk, tdk = gm.theta_d, gm.theta_k, gm.theta_dk
    for q, qd, _, _ in states(30):
        G = rng.uniform(-1, 1, (gm.n, gm.m))
        xdot = gm.eval("J", q, tk) @ qd
        want = gm.eval("M", q, th) @ G @ xdot
        assert rel_err(gm.eval("Ybar", q, qd, G) @ tdk, want) < REL_TOL


def test_coupling_merges_are_identical_columns(gm):
    """Merged (theta_d, theta_k) pairs have equal columns at random float states; distinct
    entries differ."""
    n = gm.n
    rng = np.random.default_rng(5)
    for q, qd, _, _ in states(3):
        G = rng.uniform(-1, 1, (n, gm.m))
        dM, Yk = gm.eval("dM", q), gm.eval("Yk", q, qd)
        cols = {}
        for c, entry in enumerate(gm.manifest["coupling"]):
            vals = [dM[:, i * n:(i + 1) * n] @ G @ Yk[:, j] for i, j in entry["pairs"]]
            for v in vals[1:]:
                assert rel_err(v, vals[0]) < REL_TOL
            cols[c] = vals[0]
        Y = np.column_stack(list(cols.values()))
        np.testing.assert_allclose(gm.eval("Ybar", q, qd, G), Y, rtol=1e-12, atol=1e-12)


def test_kinematic_parameters_are_identifiable(gm):
    """The kinematic regressor has full column rank over random states."""
    Y = np.vstack([gm.eval("Yk", q, qd) for q, qd, _, _ in states(20)])
    assert np.linalg.matrix_rank(Y) == len(gm.theta_k)


# ----------------------------------------------------------------------------- description

def _package_urdf() -> Path | None:
    p = (Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data"
         / "robots" / "panda_description" / "urdf" / "panda.urdf")
    return p if p.exists() else None


@pytest.mark.skipif(_package_urdf() is None, reason="example-robot-data is not installed")
def test_vendored_urdf_matches_the_package(tmp_path):
    """robots/panda/panda.urdf keeps the package file's kinematics and inertials exactly."""
    text = PANDA.read_text().replace('urdf = "panda/panda.urdf"', f'urdf = "{_package_urdf()}"')
    (tmp_path / "panda.toml").write_text(text)
    ours, theirs = load_robot(PANDA), load_robot(tmp_path / "panda.toml")
    assert ours.joints == theirs.joints
    assert ours.bodies == theirs.bodies
    assert ours.frames == theirs.frames


def test_generation_is_deterministic(robot):
    a, b = derive_spatial(robot), derive_spatial(robot)
    assert [(p.name, str(p.formula), p.value) for p in a.theta_d] == \
        [(p.name, str(p.formula), p.value) for p in b.theta_d]
    assert [c.pairs for c in a.coupling] == [c.pairs for c in b.coupling]


# ----------------------------------------------------------------------------- bad input

URDF_TEXT = (ROOT / "robots" / "panda" / "panda.urdf").read_text()
TOML_TEXT = PANDA.read_text()

URDF_MUTATIONS = [  # (old, new, element named in the message)
    ("</robot>", "", "<xml>"),
    ('<joint name="panda_joint1" type="revolute">', '<joint name="panda_joint1" type="floating">',
     "joint[panda_joint1]@type"),
    ('<mass value="4.970684" />', '<mass value="-4.970684" />', "link[panda_link1]/inertial"),
    ('ixx="0.70337"', 'ixx="-0.70337"', "link[panda_link1]/inertial"),
    ('izz="0.009117"', 'izz="1.5"', "link[panda_link1]/inertial"),
    ('<child link="panda_link4" />', '<child link="panda_link44" />', "joint[panda_joint4]/child"),
]
TOML_MUTATIONS = [
    ('tip = "panda_hand"', 'tip = "panda_link9"', "robot.tip"),
    ('base = "panda_link0"', 'base = "panda_leftfinger"', "robot.tip"),
    ("panda_finger_joint1 = 0.02\n", "", "robot.lock"),
    ("mass = 0.8 ", "mass = -0.8 ", "tool.mass"),
    ("inertia = [0.004, 0.004, 0.0008,", "inertia = [0.004, 0.004, 0.01,", "tool.inertia"),
    ('kind = "axis"', 'kind = "velocity"', "tasks[1].kind"),
    ('kind = "axis"\nframe = "tool"\nrows = ["x", "y"]', 'kind = "joint"\njoint = "panda_joint9"', "tasks[1].joint"),
    ('rows = ["x", "y"]', 'rows = ["x", "y"]\njoint = "panda_joint4"', "tasks[1].joint"),
    ('rows = ["z"]', 'rows = ["z"]\n\n[[tasks]]\nname = "x4"\nkind = "position"\nframe = "panda_link4"',
     "tasks: total task dimension exceeds the 7 joints"),
]


def _run_bad(tmp_path, urdf_text, toml_text):
    import subprocess
    import sys
    (tmp_path / "panda").mkdir()
    (tmp_path / "panda" / "panda.urdf").write_text(urdf_text)
    (tmp_path / "panda.toml").write_text(toml_text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "ramgen.derive", "--out", str(out), str(tmp_path / "panda.toml")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    return proc, out


@pytest.mark.parametrize("old,new,where", URDF_MUTATIONS + TOML_MUTATIONS,
                         ids=[m[2] + ":" + m[1][:12] for m in URDF_MUTATIONS + TOML_MUTATIONS])
def test_bad_description_is_one_line_exit_2(tmp_path, old, new, where):
    in_urdf = (old, new, where) in URDF_MUTATIONS
    text = URDF_TEXT if in_urdf else TOML_TEXT
    assert text.count(old) == 1
    mutated = text.replace(old, new)
    proc, out = _run_bad(tmp_path, mutated if in_urdf else URDF_TEXT, TOML_TEXT if in_urdf else mutated)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    named = "panda.urdf" if in_urdf else "panda.toml"
    assert named in lines[0] and where in lines[0], lines[0]
    assert not out.exists()


# ----------------------------------------------------------------------------- squared distance

SQDIST_TASKS = '''
[[tasks]]
name = "x1"
kind = "position"
frame = "tool"
rows = ["x", "z"]

[[tasks]]
name = "x2"
kind = "squared_distance"
from = "panda_link2"
to = "panda_link6"

[[tasks]]
name = "x3"
kind = "squared_distance"
from = "panda_link3"
to = "tool"
'''


def panda_variant(d: Path, tasks: str):
    """(robot, model, functions) of the Panda with another task list, derived in memory
    (model functions only)."""
    from ramgen.derive.functions import model_functions
    text = TOML_TEXT[:TOML_TEXT.index("# Tasks in priority order")] + tasks
    (d / "panda.toml").write_text(text.replace('urdf = "panda/panda.urdf"',
                                               f'urdf = "{ROOT / "robots" / "panda" / "panda.urdf"}"'))
    robot = load_robot(d / "panda.toml")
    model = derive_spatial(robot)
    return robot, model, {s.quantity: s.function for s in model_functions(model)}


@pytest.fixture(scope="module")
def sqdist(tmp_path_factory):
    """A Panda variant with a row selection and two squared-distance tasks."""
    return panda_variant(tmp_path_factory.mktemp("sqdist"), SQDIST_TASKS)


def test_squared_distance_tasks(sqdist, pin_arm):
    robot, model, f = sqdist
    pm, data, fid = pin_arm
    tk = np.array([p.value for p in model.theta_k])
    tkb = np.array([p.value for p in model.kin_base])
    ids = [pm.getFrameId(n) for n in ("panda_link2", "panda_link6", "panda_link3")]
    h = 1e-6
    for q, qd, _, _ in states(50):
        pin.forwardKinematics(pm, data, q)
        pin.updateFramePlacements(pm, data)
        p2, p6, p3 = (data.oMf[i].translation for i in ids)
        tip = data.oMf[fid].translation
        want = np.array([tip[0], tip[2], np.sum((p6 - p2) ** 2), np.sum((tip - p3) ** 2)])
        x = np.asarray(f["x"](q, tkb)).ravel()
        assert rel_err(x, want) < REL_TOL
        J = np.asarray(f["J"](q, tk))
        assert rel_err(np.asarray(f["Yk"](q, qd)) @ tk, J @ qd) < REL_TOL
        fd = np.column_stack([(np.asarray(f["x"](q + h * e, tkb)) - np.asarray(f["x"](q - h * e, tkb))).ravel()
                              / (2 * h) for e in np.eye(7)])
        assert np.abs(J - fd).max() < 1e-8
    Y = np.vstack([np.asarray(f["Yk"](q, qd)) for q, qd, _, _ in states(40)])
    assert np.linalg.matrix_rank(Y) == len(model.theta_k)


# ----------------------------------------------------------------------------- joint task

JOINT_TASKS = '''
[[tasks]]
name = "x1"
kind = "position"
frame = "tool"

[[tasks]]
name = "x2"
kind = "axis"
frame = "tool"
rows = ["x", "y"]

[[tasks]]
name = "x3"
kind = "joint"
joint = "panda_joint4"
'''


def test_joint_task(tmp_path, pin_arm):
    """A posture level (x = q_4): its J row is the unit row, its Y_k row zero; the other rows
    keep Y_k theta_k = J qd, and J matches central differences of x on every row."""
    _, model, f = panda_variant(tmp_path, JOINT_TASKS)
    tk = np.array([p.value for p in model.theta_k])
    tkb = np.array([p.value for p in model.kin_base])
    pm, data, fid = pin_arm
    h = 1e-6
    for q, qd, _, _ in states(30):
        x = np.asarray(f["x"](q, tkb)).ravel()
        pin.forwardKinematics(pm, data, q)
        pin.updateFramePlacements(pm, data)
        assert rel_err(x[:3], data.oMf[fid].translation) < REL_TOL and x[5] == q[3]
        J, Yk = np.asarray(f["J"](q, tk)), np.asarray(f["Yk"](q, qd))
        assert np.array_equal(J[5], np.eye(7)[3]) and not Yk[5].any()
        assert rel_err(Yk[:5] @ tk, J[:5] @ qd) < REL_TOL
        fd = np.column_stack([(np.asarray(f["x"](q + h * e, tkb)) - np.asarray(f["x"](q - h * e, tkb))).ravel()
                              / (2 * h) for e in np.eye(7)])
        assert np.abs(J - fd).max() < 1e-8

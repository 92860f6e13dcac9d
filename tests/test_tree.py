"""A kinematic tree (robots/trees/g1_upper.toml: the Unitree G1's waist and two arms, 17
DOF, the legs locked, a tool in the right hand) against Pinocchio and its own identities.

Pinocchio builds the same tree from the same URDF (``buildModelFromUrdf``), locks the legs
at the robot file's values (``buildReducedModel``), appends the tool as a body on the right
wrist's joint and adds the tool tip as a frame.  The derived SX graphs (the true parameter
values) must agree with ``crba``, ``rnea``, ``computeCoriolisMatrix``, the gravity, the
frame placements and Jacobians of both hands on 200 random states; the base-parameter
count is the numerical rank of Pinocchio's ``computeJointTorqueRegressor`` stacked over
random states.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from ramgen.describe.load import load_robot
from ramgen.derive.spatial import derive_spatial
from ramgen.errors import DescriptionError

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import pin_arm  # noqa: E402  (the same construction the benchmark uses)

ROOT = Path(__file__).resolve().parent.parent
G1 = ROOT / "robots" / "trees" / "g1_upper.toml"
# max |derived - Pinocchio| / max(1, max |Pinocchio|): both sides evaluate exact recursions
# in double precision (the geometry is the URDF's to 1e-24); measured 1e-15 (dynamics) to 1.5e-13 (Jacobians).
REL_TOL = 1e-12
N_STATES = 200


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


# one task more than the robot file's stack: the torch's orientation relative to the work
# piece, so that every relative kind meets Pinocchio (17 rows in all, n)
TORCH_ROT = """
[[tasks]]
name = "torch_rot"
kind = "relative_orientation"
frame = "tool"
relative_to = "left_rubber_hand"
reference = [0.0, 0.0, 0.0, 1.0]
"""


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    """The robot file's tree and its stack, its joint-limit level replaced by TORCH_ROT."""
    text = G1.read_text()
    urdf = 'urdf = "../g1/g1_29dof.urdf"'
    assert urdf in text
    path = tmp_path_factory.mktemp("g1") / G1.name
    limits = '\n[[tasks]]\nname = "limits"\nkind = "joint_limits"\n'
    assert text.endswith(limits)            # the stack's last level, in place of which TORCH_ROT goes
    text = text[:-len(limits)]
    path.write_text(text.replace(urdf, f'urdf = "{(G1.parent / "../g1/g1_29dof.urdf").resolve()}"') + TORCH_ROT)
    return load_robot(path)


@pytest.fixture(scope="module")
def derived(robot):
    """(model, functions) of the tree: every quantity as a CasADi Function of its symbols."""
    model = derive_spatial(robot)
    sx = model.sx()
    S = sx.S
    f = {
        "M": ca.Function("M", [S["q"], S["theta_d"]], [sx.M]),
        "nle": ca.Function("nle", [S["q"], S["qd"], S["theta_d"]], [sx.nle]),
        "g": ca.Function("g", [S["q"], S["theta_d"]], [sx.g]),
        "C": ca.Function("C", [S["q"], S["qd"], S["theta_d"]], [sx.C]),
        "Yd": ca.Function("Yd", [S["q"], S["qd"], S["qdd"]], [sx.Yd]),
        "x": ca.Function("x", [S["q"], S["theta_kb"]], [sx.x]),
        "J": ca.Function("J", [S["q"], S["theta_k"]], [sx.J]),
        "Yk": ca.Function("Yk", [S["q"], S["qd"]], [sx.Yk]),
    }
    def numeric(fn):
        def call(*args):
            out = np.asarray(fn(*args))
            return out.ravel() if out.shape[1] == 1 else out   # a column vector as a vector
        return call
    ev = {k: numeric(fn) for k, fn in f.items()}
    return model, ev


@pytest.fixture(scope="module")
def pin_tree(robot):
    return pin_arm.urdf_model(robot, G1.parent)


def states(k, n=17, seed=20261225):
    rng = np.random.default_rng(seed)
    for _ in range(k):
        yield rng.uniform(-math.pi, math.pi, n), rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)


def test_tree_is_read_as_a_tree(robot):
    """Waist (3) then the left arm (7) then the right arm (7), both arms hanging from the
    torso (body 3); legs, head and sensors merged; the tool on the right hand."""
    names = [j.name for j in robot.joints]
    assert robot.n == 17 and robot.is_tree
    assert names[:3] == ["waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"]
    assert robot.parent_bodies == (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 3, 11, 12, 13, 14, 15, 16)
    assert robot.tool_link == "right_rubber_hand"
    assert robot.frame("head_link").body == 3 and robot.frame("left_rubber_hand").body == 10
    assert robot.ancestors(17) == (0, 1, 2, 10, 11, 12, 13, 14, 15, 16)


def test_base_parameter_count_is_the_numerical_rank(robot, derived, pin_tree):
    model, _ = derived
    pm, pd, _ = pin_tree
    rows = [pin.computeJointTorqueRegressor(pm, pd, q, qd, qdd) for q, qd, qdd in states(30, seed=7)]
    s = np.linalg.svd(np.vstack(rows), compute_uv=False)
    assert len(model.theta_d) == int((s > s[0] * 1e-10).sum())
    assert len(model.theta_d) < 10 * robot.n


def test_dynamics_match_pinocchio(derived, pin_tree):
    model, ev = derived
    pm, pd, _ = pin_tree
    th = np.array([p.value for p in model.theta_d])
    worst = dict.fromkeys(("M", "nle", "g", "C", "Yd"), 0.0)
    for q, qd, qdd in states(N_STATES):
        M = pin.crba(pm, pd, q)
        M = np.triu(M) + np.triu(M, 1).T
        worst["M"] = max(worst["M"], rel_err(ev["M"](q, th), M))
        worst["nle"] = max(worst["nle"], rel_err(ev["nle"](q, qd, th), pin.rnea(pm, pd, q, qd, 0 * qd)))
        worst["g"] = max(worst["g"], rel_err(ev["g"](q, th), pin.computeGeneralizedGravity(pm, pd, q)))
        worst["C"] = max(worst["C"], rel_err(ev["C"](q, qd, th), pin.computeCoriolisMatrix(pm, pd, q, qd)))
        worst["Yd"] = max(worst["Yd"], rel_err(ev["Yd"](q, qd, qdd) @ th, pin.rnea(pm, pd, q, qd, qdd)))
    assert max(worst.values()) < REL_TOL, worst


def test_the_arms_couple_only_through_the_waist(derived):
    """M's left-arm/right-arm block is zero (no body moves with both), the waist rows are
    not: one arm's motion reaches the other only through the torso."""
    model, ev = derived
    th = np.array([p.value for p in model.theta_d])
    q = next(states(1))[0]
    M = ev["M"](q, th)
    assert np.abs(M[3:10, 10:17]).max() == 0.0
    assert np.abs(M[0:3, 3:10]).max() > 1e-3 and np.abs(M[0:3, 10:17]).max() > 1e-3


def _quaternion_error(R, ref):
    w, x, y, z = ref
    q = pin.Quaternion(pin.Quaternion(w, x, y, z).toRotationMatrix().T @ R)
    v, s = np.array([q.x, q.y, q.z]), q.w
    return (v, s) if s >= 0 else (-v, -s)


def test_task_maps_and_jacobians_match_pinocchio(robot, derived, pin_tree):
    """Both hands' rows against Pinocchio's frame placements and Jacobians: the torch tip's
    position and axis (right hand), the work piece's position and orientation (left hand).
    The orientation rows x = vec(q_ref^-1 q(R)) move as xdot = (|w| 1 - [x]x) R_ref^T omega / 2."""
    model, ev = derived
    pm, pd, tool_tip = pin_tree
    a = np.array([float(x) for x in robot.tool.axis])
    kb = np.array([p.value for p in model.kin_base])
    tk = np.array([p.value for p in model.theta_k])
    worst = {"x": 0.0, "J": 0.0, "Yk": 0.0}
    seen = 0
    unknown = [r for t, r0 in zip(robot.tasks, np.cumsum([0] + [t.dim for t in robot.tasks]))
               if not t.kind.endswith("orientation") and t.kind != "joint" for r in range(r0, r0 + t.dim)]
    for q, qd, _ in states(N_STATES):
        pin.forwardKinematics(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        want_x, want_J, near_flip = [], [], False
        for t in robot.tasks:
            f = tool_tip if t.frame == "tool" else pm.getFrameId(t.frame)   # orientation: the tool link
            if t.kind == "axis":   # the tool axis turns with the tool link
                f = pm.getFrameId(robot.tool_link)
            oMf = pd.oMf[f]
            Jf = pin.computeFrameJacobian(pm, pd, q, f, pin.LOCAL_WORLD_ALIGNED)
            if t.kind == "position":
                want_x.append(oMf.translation[list(t.rows)])
                want_J.append(Jf[:3][list(t.rows)])
            elif t.kind == "axis" and t.frame_from:   # in B's axes: R_B^T (w_A - w_B) x d_B
                RB = pd.oMf[pm.getFrameId(t.frame_from)].rotation
                Jb = pin.computeFrameJacobian(pm, pd, q, pm.getFrameId(t.frame_from), pin.LOCAL_WORLD_ALIGNED)
                d = RB.T @ oMf.rotation @ a
                want_x.append(d[list(t.rows)])
                want_J.append((-pin.skew(d) @ RB.T @ (Jf[3:] - Jb[3:]))[list(t.rows)])
            elif t.kind == "axis":
                d = oMf.rotation @ a
                want_x.append(d[list(t.rows)])
                want_J.append((-pin.skew(d) @ Jf[3:])[list(t.rows)])
            elif t.kind == "relative_position":
                oMb = pd.oMf[pm.getFrameId(t.frame_from)]
                Jb = pin.computeFrameJacobian(pm, pd, q, pm.getFrameId(t.frame_from), pin.LOCAL_WORLD_ALIGNED)
                d = oMf.translation - oMb.translation
                RB = oMb.rotation
                want_x.append((RB.T @ d)[list(t.rows)])
                # d/dt R_B^T d = R_B^T (v_A - v_B - w_B x d)
                want_J.append((RB.T @ (Jf[:3] - Jb[:3] + pin.skew(d) @ Jb[3:]))[list(t.rows)])
            elif t.kind == "relative_orientation":
                oMb = pd.oMf[pm.getFrameId(t.frame_from)]
                Jb = pin.computeFrameJacobian(pm, pd, q, pm.getFrameId(t.frame_from), pin.LOCAL_WORLD_ALIGNED)
                RB = oMb.rotation
                x, w = _quaternion_error(RB.T @ oMf.rotation, t.params)
                near_flip |= w < 0.05
                Rref = pin.Quaternion(*t.params).toRotationMatrix()
                want_x.append(x)
                # relative angular velocity in B's axes: R_B^T (w_A - w_B)
                want_J.append(0.5 * (w * np.eye(3) - pin.skew(x)) @ Rref.T @ RB.T @ (Jf[3:] - Jb[3:]))
            elif t.kind == "orientation":
                x, w = _quaternion_error(oMf.rotation, t.params)
                near_flip |= w < 0.05   # the scalar part's sign flips at the half turn
                Rref = pin.Quaternion(*t.params).toRotationMatrix()
                want_x.append(x)
                want_J.append(0.5 * (w * np.eye(3) - pin.skew(x)) @ Rref.T @ Jf[3:])
            elif t.kind == "joint":
                j = pm.joints[pm.getJointId(t.frame)].idx_q
                want_x.append(q[[j]])
                want_J.append(np.eye(len(q))[[j]])
            else:
                raise AssertionError(f"no Pinocchio reference for task kind {t.kind}")
        J = ev["J"](q, tk)
        # Y_k theta_k = J qd on the rows with kinematic parameters (a known task's Y_k rows
        # are zero: the orientation's)
        worst["Yk"] = max(worst["Yk"], rel_err((ev["Yk"](q, qd) @ tk)[unknown], (J @ qd)[unknown]))
        if near_flip:
            continue
        seen += 1
        worst["x"] = max(worst["x"], rel_err(ev["x"](q, kb), np.concatenate(want_x)))
        worst["J"] = max(worst["J"], rel_err(J, np.vstack(want_J)))
    assert seen >= 150
    assert max(worst.values()) < REL_TOL, worst


def test_mujoco_model_of_the_tree(derived):
    """The MJCF written for the MuJoCo plant (``ramgen.sim.mjcf``: every URDF link a body, the
    locked legs rigid, the tool a body on the right hand) has the tree's M and C qd + g, and
    its sites read the task rows the derivation computes (20 random states)."""
    mujoco = pytest.importorskip("mujoco")
    from ramgen import tasks as registry
    from ramgen.sim.mjcf import spatial_mjcf
    model, ev = derived
    robot = model.robot
    mm = mujoco.MjModel.from_xml_string(spatial_mjcf(G1, 0.001))
    md = mujoco.MjData(mm)
    assert [mm.joint(i).name for i in range(mm.njnt)] == [j.name for j in robot.joints]
    th = np.array([p.value for p in model.theta_d])
    kb = np.array([p.value for p in model.kin_base])
    names = [j.name for j in robot.joints]
    worst = 0.0
    for q, qd, _ in states(20, seed=11):
        md.qpos[:], md.qvel[:] = q, qd
        mujoco.mj_forward(mm, md)
        M = np.zeros((robot.n, robot.n))
        mujoco.mj_fullM(mm, md, M)
        worst = max(worst, rel_err(ev["M"](q, th), M), rel_err(ev["nle"](q, qd, th), md.qfrc_bias))
        rows = []
        for t in robot.tasks:
            kind = registry.kind(t.kind)
            sites, arg = kind.mujoco_spatial(t, names)
            rows.append(kind.mujoco_read(md, [mm.site(s).id for s in sites], arg))
        x = ev["x"](q, kb)
        worst = max(worst, rel_err(x, np.concatenate(rows)))
    assert worst < 1e-12, worst


def test_kinematic_parameters_are_identifiable(derived):
    """The kinematic regressor (both branches) has full column rank over random states."""
    model, ev = derived
    Y = np.vstack([ev["Yk"](q, qd) for q, qd, _ in states(10, seed=3)])
    assert np.linalg.matrix_rank(Y) == len(model.theta_k)


def test_kinematic_parameters_follow_each_branch(robot, derived):
    """A hand's rows depend on its own arm's and the waist's joint origins only."""
    model, _ = derived
    left = {f"o{j + 1}{c}" for j in robot.ancestors(robot.frame("left_rubber_hand").body) for c in "xyz"}
    right = {f"o{j + 1}{c}" for j in robot.ancestors(robot.frame("right_rubber_hand").body) for c in "xyz"}
    names = {p.name for p in model.kin_base if p.name.startswith("o")}
    assert names == left | right
    assert {"o1x", "o2x", "o3x"} <= left & right and not ({"o4x", "o11x"} & (left & right))


def _package_urdf() -> Path | None:
    import sysconfig
    p = (Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data"
         / "robots" / "g1_description" / "urdf" / "g1_29dof_rev_1_0.urdf")
    return p if p.exists() else None


@pytest.mark.skipif(_package_urdf() is None, reason="example-robot-data is not installed")
def test_vendored_urdf_matches_the_package(tmp_path, robot):
    """robots/g1/g1_29dof.urdf keeps the package file's kinematics and inertials exactly."""
    text = G1.read_text().replace('urdf = "../g1/g1_29dof.urdf"', f'urdf = "{_package_urdf()}"')
    (tmp_path / "g1.toml").write_text(text)
    theirs = load_robot(tmp_path / "g1.toml")
    assert robot.joints == theirs.joints and robot.parents == theirs.parents
    assert robot.bodies == theirs.bodies
    assert robot.frames == theirs.frames


# ----------------------------------------------------------------------------- bad input

TREE_HEAD = """[robot]
name = "tree"
urdf = "{urdf}"
base = "pelvis"
{tips}
rpy_snap = 0.0

[robot.lock]
{lock}

[[tasks]]
name = "x1"
kind = "position"
frame = "{frame}"
"""
LEGS = [f"{s}_{j}_joint" for s in ("left", "right")
        for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")]


def _tree_file(tmp_path, tips='tips = ["left_rubber_hand", "right_rubber_hand"]', lock=None,
               frame="left_rubber_hand") -> Path:
    lock = LEGS if lock is None else lock
    p = tmp_path / "tree.toml"
    p.write_text(TREE_HEAD.format(urdf=(ROOT / "robots" / "g1" / "g1_29dof.urdf").as_posix(), tips=tips,
                                  lock="\n".join(f"{j} = 0.0" for j in lock), frame=frame))
    return p


@pytest.mark.parametrize("case, where, words", [
    ("frame", "tasks[0].frame", "unknown frame 'left_knee_link'"),
    ("same_branch", "robot.tips[0]", "lies on the path to tip 'left_rubber_hand'"),
    ("locked_on_path", "robot.lock.left_elbow_joint", "a task path's joint cannot be locked"),
    ("leg_free", "robot.lock", "'left_knee_joint' moves and is not on the tree"),
    ("tip_unknown", "robot.tips[1]", "no link 'right_hand' in the URDF"),
    ("both", "robot.tips", "either tip (a chain) or tips (a tree)"),
])
def test_bad_tree_is_one_line_exit_2(tmp_path, case, where, words):
    kw = {
        "frame": dict(frame="left_knee_link"),
        "same_branch": dict(tips='tips = ["left_elbow_link", "left_rubber_hand"]'),
        "locked_on_path": dict(lock=LEGS + ["left_elbow_joint"]),
        "leg_free": dict(lock=[j for j in LEGS if j != "left_knee_joint"]),
        "tip_unknown": dict(tips='tips = ["left_rubber_hand", "right_hand"]'),
        "both": dict(tips='tip = "left_rubber_hand"\ntips = ["left_rubber_hand", "right_rubber_hand"]'),
    }[case]
    path = _tree_file(tmp_path, **kw)
    with pytest.raises(DescriptionError) as exc:
        load_robot(path)
    msg = str(exc.value)
    assert where in msg and words in msg and "\n" not in msg, msg
    import subprocess
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(out), str(path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


# ----------------------------------------------------------------------------- end to end

@pytest.mark.slow
def test_tree_generates_and_runs_the_ram_controller(tmp_path):
    """`ramgen generate` on the tree (model, controllers, C), `scenario new` and 0.2 s of the
    RAM controller at 1 kHz with the designed gains (CasADi backend, the built-in plant): the
    run does not diverge, no limit is crossed and the five levels are tracked."""
    import json
    import subprocess
    gen = tmp_path / "gen"
    r = subprocess.run([sys.executable, "-m", "ramgen", "generate", "--out", str(gen), str(G1)],
                       capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    man = json.loads((gen / "g1_upper" / "manifest.json").read_text())
    assert man["urdf"]["parents"] == [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 3, 11, 12, 13, 14, 15, 16]
    sc = tmp_path / "g1.toml"
    r = subprocess.run([sys.executable, "-m", "ramgen", "scenario", "new", "g1_upper", "--generated", str(gen),
                        "--out", str(sc)], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr
    sc.write_text(sc.read_text().replace("duration = 10.0 ", "duration = 0.2 ", 1))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "ramgen", "simulate", "--scenario", str(sc), "--generated", str(gen),
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr + r.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged"] is False
    assert "limits (clip, error, q, qd)" in r.stdout and r.stdout.split("limits (clip, error, q, qd)")[1].split()[0] == "ok"
    # the shipped welding scenario is what examples/humanoid_weld/make_scenario.py writes from
    # the generated model (its q(0), rows, estimates and limits computed, not typed in), and
    # its first 0.3 s run: the five rows of level 1 within 5 mm / 0.05 of their references (the C
    # backend's run: 3.2 mm, 0.018)
    made = tmp_path / "humanoid_weld.toml"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "humanoid_weld" / "make_scenario.py"),
                        "--generated", str(gen), "--out", str(made)], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert made.read_text() == (ROOT / "scenarios" / "humanoid_weld.toml").read_text()
    from ramgen.model.loader import load_model
    from ramgen.scenario.parse import load_scenario
    from ramgen.sim.simulate import simulate
    sc = load_scenario(made, model=load_model("g1_upper", gen)).with_overrides(duration=0.3)
    res = simulate(sc, progress=False)
    assert not res.diverged
    err = np.abs(res.x - res.xd)
    assert err[:, :3].max() < 5e-3 and err[:, 3:5].max() < 0.05, (err[:, :3].max(), err[:, 3:5].max())

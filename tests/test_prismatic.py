"""Tasks through prismatic joints: an arm on a linear rail (tests/data/rail_arm.toml: a
carriage along the base x axis, four revolute joints, a tool) and the Panda with its third
joint made prismatic (a slide in the middle of the chain, along a rotated axis).

A prismatic joint j moves its child's origin by ``q_j s_j``, with ``s_j`` its axis in the
parent body's frame: the task map stays linear in the kinematic parameters, ``s_j``
entering as three of them with the known coefficient ``q_j R_{j-1}(q)`` (derive/spatial.py).
Every derived quantity is checked on random states: x, J against Pinocchio's frame
placements and Jacobians, ``Y_k theta_k = J qd``, J against finite differences of x,
M, C, g against Pinocchio, the base-parameter count against Pinocchio's regressor rank,
``Ybar theta_dk = M G J qd``.  Then the rail arm end to end: generated, a scenario written
by ``ramgen scenario new``, its designed gains passing ``ramgen check-gains``, a 1 kHz run
that exits 0 and tracks.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ramgen import tasks as registry
from ramgen.derive.functions import model_functions
from ramgen.derive.spatial import derive_spatial
from ramgen.describe.load import load_robot

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import pin_arm as pin_arm_module  # noqa: E402  (the Pinocchio construction of tests/test_spatial.py)

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
RAIL = DATA / "rail_arm.toml"
REL_TOL = 1e-10    # relative, as tests/test_spatial.py: double evaluations of exact recursions
N_STATES = 100


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


class Arm:
    """A robot file derived in memory: robot, model, model Functions, Pinocchio's model."""

    def __init__(self, toml: Path):
        self.robot = load_robot(toml)
        self.model = derive_spatial(self.robot)
        self.f = {s.quantity: s.function for s in model_functions(self.model)}
        self.pin, self.data, self.fid = pin_arm_module.urdf_model(self.robot, toml.parent)
        self.theta_d = np.array([p.value for p in self.model.theta_d])
        self.theta_k = np.array([p.value for p in self.model.theta_k])
        self.theta_kb = np.array([p.value for p in self.model.kin_base])
        self.n = self.robot.n
        # rows whose velocity the kinematic regressor carries (a known task's Y_k rows are 0)
        self.adapted = np.concatenate([[not registry.kind(t.kind).KNOWN] * t.dim for t in self.robot.tasks])

    def ev(self, name, *args):
        return np.asarray(self.f[name](*args))

    def x(self, q):
        return self.ev("x", q, self.theta_kb).ravel()

    def states(self, k, seed=20261225):
        """Random (q, qd, qdd, qr): revolute angles in [-pi, pi], prismatic travel in [-1, 1] m."""
        rng = np.random.default_rng(seed)
        span = np.array([np.pi if j.kind == "revolute" else 1.0 for j in self.robot.joints])
        for _ in range(k):
            yield (rng.uniform(-1, 1, self.n) * span, rng.uniform(-2, 2, self.n), rng.uniform(-2, 2, self.n),
                   rng.uniform(-2, 2, self.n))


@pytest.fixture(scope="module")
def rail():
    return Arm(RAIL)


@pytest.fixture(scope="module")
def panda_slide(tmp_path_factory):
    """The Panda (robots/panda.toml's tasks: tool position, tool axis, elbow height) with
    panda_joint3 prismatic: a slide along its joint frame's z axis, rotated by the joints
    before it."""
    d = tmp_path_factory.mktemp("panda_slide")
    urdf = (ROOT / "robots" / "panda" / "panda.urdf").read_text()
    old = '<joint name="panda_joint3" type="revolute">'
    assert urdf.count(old) == 1
    (d / "panda").mkdir()
    (d / "panda" / "panda.urdf").write_text(urdf.replace(old, '<joint name="panda_joint3" type="prismatic">'))
    (d / "panda.toml").write_text((ROOT / "robots" / "panda.toml").read_text())
    return Arm(d / "panda.toml")


ARMS = ["rail", "panda_slide"]


@pytest.fixture(params=ARMS)
def arm(request):
    return request.getfixturevalue(request.param)


def test_prismatic_joint_is_on_the_task_path(rail, panda_slide):
    """The slide's travel is a kinematic parameter (s<j>x, s<j>y, s<j>z: its axis in the
    parent frame), identifiable where it moves the task: the rail's along the base x axis
    (theta_k1..3 = s1), the Panda's third joint's rotated with the first two."""
    kinds = [j.kind for j in rail.robot.joints]
    assert kinds == ["prismatic"] + ["revolute"] * 4
    names = [p.name for p in rail.model.kin_base]
    assert names[3:6] == ["s1x", "s1y", "s1z"] and list(rail.theta_kb[3:6]) == [1.0, 0.0, 0.0]
    assert [str(p.formula) for p in rail.model.theta_k[:3]] == ["s1x", "s1y", "s1z"]
    assert panda_slide.robot.joints[2].kind == "prismatic"
    assert {"s3x", "s3y", "s3z"} <= {p.name for p in panda_slide.model.kin_base}
    formulas = " ".join(str(p.formula) for p in panda_slide.model.theta_k)
    assert all(s in formulas for s in ("s3x", "s3y", "s3z"))


def _pinocchio_task(arm, q):
    """(x, J) of the arm's tasks from Pinocchio: position rows of a frame or the tool tip,
    the tool axis rows, a joint row."""
    model, data = arm.pin, arm.data
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    a = np.array([float(v) for v in arm.robot.tool.axis])
    xs, Js = [], []
    for t in arm.robot.tasks:
        if t.kind == "joint":
            j = [jt.name for jt in arm.robot.joints].index(t.frame)
            xs.append(q[[j]])
            Js.append(np.eye(arm.n)[[j]])
            continue
        f = arm.fid if t.frame == "tool" else model.getFrameId(t.frame)
        Jf = pin.computeFrameJacobian(model, data, q, f, pin.LOCAL_WORLD_ALIGNED)
        if t.kind == "position":
            xs.append(data.oMf[f].translation[list(t.rows)])
            Js.append(Jf[:3][list(t.rows)])
        elif t.kind == "axis":
            d = data.oMf[f].rotation @ a
            xs.append(d[list(t.rows)])
            Js.append((-pin.skew(d) @ Jf[3:])[list(t.rows)])
        else:
            raise AssertionError(f"no Pinocchio reference for task kind {t.kind}")
    return np.concatenate(xs), np.vstack(Js)


def test_pinocchio_model_has_the_prismatic_joint(arm):
    kinds = [arm.pin.joints[j].shortname() for j in range(1, arm.pin.njoints)]
    assert sum("Prismatic" in k or k.startswith("JointModelP") for k in kinds) == 1, kinds
    assert arm.pin.nq == arm.n


def test_task_maps_and_jacobians_match_pinocchio(arm):
    worst = {"x": 0.0, "J": 0.0, "Yk": 0.0}
    for q, qd, _, _ in arm.states(N_STATES):
        want_x, want_J = _pinocchio_task(arm, q)
        J = arm.ev("J", q, arm.theta_k)
        worst["x"] = max(worst["x"], rel_err(arm.x(q), want_x))
        worst["J"] = max(worst["J"], rel_err(J, want_J))
        Yk = arm.ev("Yk", q, qd)
        worst["Yk"] = max(worst["Yk"], rel_err((Yk @ arm.theta_k)[arm.adapted], (J @ qd)[arm.adapted]))
        assert not Yk[~arm.adapted].any()
    assert max(worst.values()) < REL_TOL, worst


def test_jacobian_matches_finite_differences(arm):
    """Fourth-order central differences (h = 1e-3: truncation ~ h^4, rounding ~ 1e-16 / h)."""
    h = 1e-3
    for q, _, _, _ in arm.states(20):
        J = arm.ev("J", q, arm.theta_k)
        cols = []
        for e in np.eye(arm.n):
            cols.append((-arm.x(q + 2 * h * e) + 8 * arm.x(q + h * e) - 8 * arm.x(q - h * e) + arm.x(q - 2 * h * e))
                        / (12 * h))
        assert rel_err(J, np.column_stack(cols)) < REL_TOL


def test_kinematic_parameters_are_identifiable(arm):
    Y = np.vstack([arm.ev("Yk", q, qd)[arm.adapted] for q, qd, _, _ in arm.states(20)])
    assert np.linalg.matrix_rank(Y) == len(arm.theta_k)


def test_dynamics_match_pinocchio(arm):
    model, data, th = arm.pin, arm.data, arm.theta_d
    worst = {"M": 0.0, "C": 0.0, "g": 0.0, "nle": 0.0, "Yd": 0.0}
    for q, qd, qdd, _ in arm.states(N_STATES):
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        worst["M"] = max(worst["M"], rel_err(arm.ev("M", q, th), M))
        worst["C"] = max(worst["C"], rel_err(arm.ev("C", q, qd, th), pin.computeCoriolisMatrix(model, data, q, qd)))
        worst["g"] = max(worst["g"], rel_err(arm.ev("g", q, th).ravel(), pin.computeGeneralizedGravity(model, data, q)))
        nle = pin.rnea(model, data, q, qd, 0 * qd)
        worst["nle"] = max(worst["nle"], rel_err(arm.ev("nle", q, qd, th).ravel(), nle))
        worst["Yd"] = max(worst["Yd"], rel_err(arm.ev("Yd", q, qd, qdd) @ th, pin.rnea(model, data, q, qd, qdd)))
    assert max(worst.values()) < REL_TOL, worst


def test_base_parameter_count_is_the_numerical_rank(arm):
    rows = [pin.computeJointTorqueRegressor(arm.pin, arm.data, q, qd, qdd) for q, qd, qdd, _ in arm.states(40)]
    s = np.linalg.svd(np.vstack(rows), compute_uv=False)
    assert len(arm.theta_d) == int((s > s[0] * 1e-10).sum())


def test_coupling_regressor_identity(arm):
    """Ybar(q, qd, G) theta_dk = M G Yk theta_k with the true parameters (= M G J qd on the
    rows the kinematic regressor carries)."""
    rng = np.random.default_rng(3)
    tdk = arm.ev("theta_dk", arm.theta_d, arm.theta_k).ravel()
    m = len(arm.x(np.zeros(arm.n)))
    for q, qd, _, _ in arm.states(20):
        G = rng.uniform(-1, 1, (arm.n, m))
        xdot = np.where(arm.adapted, arm.ev("J", q, arm.theta_k) @ qd, 0.0)
        want = arm.ev("M", q, arm.theta_d) @ G @ xdot
        assert rel_err(arm.ev("Ybar", q, qd, G) @ tdk, want) < REL_TOL


# ----------------------------------------------------------------------------- end to end

def _ramgen(*args, cwd):
    return subprocess.run([sys.executable, "-m", "ramgen", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_rail_arm_generates_designs_and_tracks_at_1khz(tmp_path):
    """ramgen generate, scenario new (1.5 s of a circle of the tool tip), check-gains, simulate at
    1 kHz: each exits 0, every sampled loop of the designed gains ok, the run healthy, and
    the primary (tool-tip position) RMS error after 1 s under 1 mm (measured: 0.3-0.4 mm)."""
    gen = tmp_path / "gen"
    p = _ramgen("generate", "--out", gen, RAIL, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    sc = tmp_path / "rail.toml"
    p = _ramgen("scenario", "new", "rail_arm", "--generated", gen, "--duration", "1.5", "--out", sc, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    p = _ramgen("check-gains", "--generated", gen, "--scenario", sc, "--json", tmp_path / "gains.json", cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    findings = json.loads((tmp_path / "gains.json").read_text())["findings"]
    assert findings and all(f["severity"] == "ok" for f in findings), findings
    out = tmp_path / "run"
    p = _ramgen("simulate", "--generated", gen, "--scenario", sc, "--out", out, "--no-progress", cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["rate_hz"] == 1000.0 and not metrics["diverged"] and metrics["health"]["ok"], metrics["health"]
    r = np.load(out / "results.npz")
    late = r["t"] >= 1.0
    e = (r["x"] - r["xd"])[late, :3]
    rms = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    assert rms < 1e-3, rms
    # the carriage's q(0) is metres: the file says so, and q_deg / --q0 take it in metres
    text = sc.read_text()
    qline = next(ln for ln in text.splitlines() if ln.startswith("q = ["))
    assert qline.endswith("# rad; m for joint 1 (prismatic)"), qline
    from ramgen.model.loader import load_model
    from ramgen.model.ranges import from_degrees, prismatic
    gm = load_model("rail_arm", gen)
    assert prismatic(gm).tolist() == [True] + [False] * (gm.n - 1)
    q = from_degrees(gm, [0.25] + [90.0] * (gm.n - 1))
    assert q[0] == 0.25 and np.allclose(q[1:], np.pi / 2, rtol=1e-15)


def test_joint_task_on_a_prismatic_joint_is_in_metres(tmp_path):
    """A ``joint`` task on the rail (a prismatic joint): its row in metres in the manifest, the
    row names and the scenario that ``scenario new`` writes; on a revolute joint, radians."""
    import json
    from ramgen.model.loader import load_model, task_rows
    robot = tmp_path / "rail_slide.toml"
    text = RAIL.read_text().replace('name = "rail_arm"', 'name = "rail_slide"')
    assert text.count('joint = "wrist_pitch"') == 1
    robot.write_text(text.replace('joint = "wrist_pitch"', 'joint = "rail"'))
    (tmp_path / "rail_arm.urdf").write_text((RAIL.parent / "rail_arm.urdf").read_text())
    gen = tmp_path / "gen"
    p = _ramgen("generate", "--out", gen, robot, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    tasks = json.loads((gen / "rail_slide" / "manifest.json").read_text())["tasks"]
    assert tasks[1]["kind"] == "joint" and tasks[1]["unit"] == "m"
    rows = task_rows(load_model("rail_slide", gen).tasks)
    assert rows[-1].unit == "m" and "prismatic" in rows[-1].what, rows[-1]
    sc = tmp_path / "s.toml"
    p = _ramgen("scenario", "new", "rail_slide", "--generated", gen, "--path", "hold", "--out", sc, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "[m]" in next(ln for ln in sc.read_text().splitlines() if "# x2" in ln)
    # a joint task on a revolute joint (planar5's x3) stays in radians, its manifest entry unchanged
    planar = json.loads((ROOT / "generated" / "planar5" / "manifest.json").read_text())["tasks"][2]
    assert planar["kind"] == "joint" and "unit" not in planar
    assert task_rows([planar])[0].unit == "rad"

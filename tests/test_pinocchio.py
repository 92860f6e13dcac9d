"""Independent cross-check of the generated dynamics and kinematics against Pinocchio.

For each example robot the same arm is built in Pinocchio straight from the parsed
description: n revolute joints about z, the links as rigid bodies, and the tool as a
separate rigid body appended to the last joint (not Appendix 2's equivalent link, which
is what the generated model uses).  The generated CasADi Functions, evaluated at the true
parameters, must then agree with Pinocchio's algorithms on random states.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

# Relative tolerance: max |generated - Pinocchio| / max(1, max |Pinocchio|).  Both sides
# are double-precision evaluations of exact formulas; the measured errors are a few ulp
# (about 1e-15), so 1e-10 leaves ample room for rounding while any modelling error
# (a wrong mass, offset or sign) shows up many orders of magnitude above it.
REL_TOL = 1e-10

N_STATES = 200
Q_RANGE = math.pi      # joint angles uniform in [-Q_RANGE, Q_RANGE] [rad]
QD_RANGE = 2.0         # joint velocities and accelerations uniform in [-QD_RANGE, QD_RANGE]
# Pinocchio wants a positive-definite 3-D rotational inertia; the in-plane motion about z
# never excites Ixx and Iyy, so any small positive value does.
OUT_OF_PLANE_INERTIA = 1e-6


# ----------------------------------------------------------------------------- helpers

def _translation(x: float, y: float = 0.0) -> pin.SE3:
    return pin.SE3(np.eye(3), np.array([x, y, 0.0]))


def _planar_inertia(mass: float, com_xy, izz: float) -> pin.Inertia:
    """Body inertia with COM at (x, y, 0) and rotational inertia izz about z at the COM."""
    rot = np.diag([OUT_OF_PLANE_INERTIA, OUT_OF_PLANE_INERTIA, izz])
    return pin.Inertia(mass, np.array([com_xy[0], com_xy[1], 0.0]), rot)


def tip_offset(robot) -> np.ndarray:
    """Tool tip (or the end of the last link without a tool) in the last link's frame."""
    ln = robot.links[-1].length
    if robot.tool is None:
        return np.array([ln, 0.0, 0.0])
    t = robot.tool
    return np.array([ln + t.length * math.cos(t.deflection), t.length * math.sin(t.deflection), 0.0])


def build_pinocchio_model(robot):
    """The arm of ``robot`` as a Pinocchio model; returns (model, tip frame id)."""
    model = pin.Model()
    parent, placement = 0, pin.SE3.Identity()
    for i, link in enumerate(robot.links):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        model.appendBodyToJoint(jid, _planar_inertia(link.mass, (link.com, 0.0), link.inertia),
                                pin.SE3.Identity())
        parent, placement = jid, _translation(link.length)
    if robot.tool is not None:
        t = robot.tool
        ln = robot.links[-1].length
        # The tool body's own frame sits at its COM (identity rotation: only I_zz matters).
        tool_com = _translation(ln + t.com * math.cos(t.deflection), t.com * math.sin(t.deflection))
        model.appendBodyToJoint(parent, _planar_inertia(t.mass, (0.0, 0.0), t.inertia), tool_com)
    tip = pin.SE3(np.eye(3), tip_offset(robot))
    frame_id = model.addFrame(pin.Frame("tip", parent, tip, pin.FrameType.OP_FRAME))
    model.gravity.linear = np.array([robot.gravity[0], robot.gravity[1], 0.0])
    return model, frame_id


def dynamic_parameters(model: pin.Model) -> np.ndarray:
    """Pinocchio's 10 inertial parameters per joint (all bodies merged), stacked."""
    return np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, model.njoints)])


def symmetric_crba(model, data, q) -> np.ndarray:
    """M(q) from CRBA; Pinocchio fills only the upper triangle."""
    M = pin.crba(model, data, q).copy()
    return np.triu(M) + np.triu(M, 1).T


def mdot_function(gmodel) -> ca.Function:
    """Mdot(q, qd) = dM/dt along qd, by automatic differentiation of the generated M."""
    q, qd = ca.MX.sym("q", gmodel.n), ca.MX.sym("qd", gmodel.n)
    M = gmodel.f("M")(q, ca.DM(gmodel.theta_d))
    Mdot = ca.reshape(ca.jtimes(ca.vec(M), q, qd), gmodel.n, gmodel.n)
    return ca.Function("Mdot", [q, qd], [Mdot])


def rel_err(value, reference) -> float:
    value, reference = np.asarray(value, dtype=float), np.asarray(reference, dtype=float)
    assert value.shape == reference.shape, (value.shape, reference.shape)
    return float(np.max(np.abs(value - reference)) / max(1.0, float(np.max(np.abs(reference)))))


def max_rel_err(pairs) -> float:
    """Largest relative error over an iterable of (value, reference) pairs."""
    return max(rel_err(v, r) for v, r in pairs)


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def pin_arm(robot):
    """(model, data, tip frame id) of the Pinocchio model built from the description."""
    model, frame_id = build_pinocchio_model(robot)
    return model, model.createData(), frame_id


@pytest.fixture
def states(robot, rng):
    """N_STATES random (q, qd, qdd)."""
    n = robot.n
    return [(rng.uniform(-Q_RANGE, Q_RANGE, n), rng.uniform(-QD_RANGE, QD_RANGE, n),
             rng.uniform(-QD_RANGE, QD_RANGE, n)) for _ in range(N_STATES)]


# ----------------------------------------------------------------------------- tests

def test_pinocchio_model_matches_description(robot, gmodel, pin_arm):
    model, _, _ = pin_arm
    assert model.nq == model.nv == robot.n == gmodel.n
    total = sum(lk.mass for lk in robot.links) + (robot.tool.mass if robot.tool else 0.0)
    assert sum(model.inertias[j].mass for j in range(1, model.njoints)) == pytest.approx(total, rel=1e-14)


def test_inertia_matrix_matches_crba(gmodel, pin_arm, states):
    model, data, _ = pin_arm
    th = gmodel.theta_d
    err = max_rel_err((gmodel.eval("M", q, th), symmetric_crba(model, data, q)) for q, _, _ in states)
    assert err <= REL_TOL


def test_nonlinear_effects_match_rnea(gmodel, pin_arm, states):
    model, data, _ = pin_arm
    th = gmodel.theta_d
    zero = np.zeros(model.nv)
    err = max_rel_err((gmodel.eval("nle", q, qd, th), pin.rnea(model, data, q, qd, zero).copy())
                      for q, qd, _ in states)
    assert err <= REL_TOL


def test_gravity_matches_generalized_gravity(gmodel, pin_arm, states):
    model, data, _ = pin_arm
    th = gmodel.theta_d
    err = max_rel_err((gmodel.eval("g", q, th), pin.computeGeneralizedGravity(model, data, q).copy())
                      for q, _, _ in states)
    assert err <= REL_TOL


def test_coriolis_matrix_matches_elementwise(gmodel, pin_arm, states):
    # A C with C qd = the Coriolis/centripetal torques and Mdot - 2C skew is not unique in
    # general, so an elementwise comparison needs both sides to be the same factorization.
    # Measured: Pinocchio's computeCoriolisMatrix equals the Christoffel-symbol C to rounding
    # (~1e-15) on all three planar arms, and also (to finite-difference accuracy, ~1e-9)
    # on Pinocchio's 3-D sample manipulator, i.e. it is the Christoffel form itself.  Hence
    # the entries are compared directly; the skew property of Mdot - 2C (Mdot by AD of
    # the generated M) is checked on top.
    model, data, _ = pin_arm
    th = gmodel.theta_d
    mdot = mdot_function(gmodel)
    pairs, skew = [], []
    for q, qd, _ in states:
        C_pin = pin.computeCoriolisMatrix(model, data, q, qd).copy()
        C_gen = gmodel.eval("C", q, qd, th)
        pairs.append((C_gen, C_pin))
        N = np.asarray(mdot(q, qd)) - 2.0 * C_gen
        skew.append((N + N.T, np.zeros_like(N)))
    assert max_rel_err(pairs) <= REL_TOL
    assert max_rel_err(skew) <= REL_TOL


def test_regressor_matches_rnea(gmodel, pin_arm, states):
    model, data, _ = pin_arm
    th = gmodel.theta_d
    err = max_rel_err((gmodel.eval("Yd", q, qd, qdd) @ th, pin.rnea(model, data, q, qd, qdd).copy())
                      for q, qd, qdd in states)
    assert err <= REL_TOL


def test_regressor_matches_pinocchio_torque_regressor(gmodel, pin_arm, states):
    model, data, _ = pin_arm
    th, pi = gmodel.theta_d, dynamic_parameters(model)
    err = max_rel_err((gmodel.eval("Yd", q, qd, qdd) @ th,
                       pin.computeJointTorqueRegressor(model, data, q, qd, qdd).copy() @ pi)
                      for q, qd, qdd in states)
    assert err <= REL_TOL


def test_tip_position_matches_frame_placement(gmodel, pin_arm, states):
    model, data, frame_id = pin_arm
    kb = gmodel.theta_kb
    pairs = []
    for q, _, _ in states:
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        pairs.append((gmodel.eval("x", q, kb)[:2], data.oMf[frame_id].translation[:2].copy()))
    assert max_rel_err(pairs) <= REL_TOL


def test_tip_jacobian_matches_frame_jacobian(gmodel, pin_arm, states):
    model, data, frame_id = pin_arm
    tk = gmodel.theta_k
    pairs = []
    for q, _, _ in states:
        J = pin.computeFrameJacobian(model, data, q, frame_id, pin.LOCAL_WORLD_ALIGNED)
        pairs.append((gmodel.eval("J", q, tk)[:2], J[:2].copy()))
    assert max_rel_err(pairs) <= REL_TOL

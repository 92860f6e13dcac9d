"""The planar arm of a robot description as a Pinocchio model (for benchmarks/bench.py).

The same construction as tests/test_pinocchio.py (copied, so that the benchmarks do not
import the test suite): n revolute joints about z, the links as rigid bodies, the tool as a
separate rigid body appended to the last joint.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

# Pinocchio wants a positive-definite 3-D rotational inertia; the in-plane motion about z
# never excites Ixx and Iyy, so any small positive value does (as in the tests).
OUT_OF_PLANE_INERTIA = 1e-6


def _translation(x: float, y: float = 0.0) -> pin.SE3:
    return pin.SE3(np.eye(3), np.array([x, y, 0.0]))


def _planar_inertia(mass: float, com_xy, izz: float) -> pin.Inertia:
    rot = np.diag([OUT_OF_PLANE_INERTIA, OUT_OF_PLANE_INERTIA, izz])
    return pin.Inertia(mass, np.array([com_xy[0], com_xy[1], 0.0]), rot)


def build_pinocchio_model(robot) -> pin.Model:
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
        tool_com = _translation(ln + t.com * math.cos(t.deflection), t.com * math.sin(t.deflection))
        model.appendBodyToJoint(parent, _planar_inertia(t.mass, (0.0, 0.0), t.inertia), tool_com)
    model.gravity.linear = np.array([robot.gravity[0], robot.gravity[1], 0.0])
    return model


def dynamic_parameters(model: pin.Model) -> np.ndarray:
    """Pinocchio's 10 inertial parameters per joint (all bodies merged), stacked."""
    return np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, model.njoints)])


AXIS_CODES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


def model_text(model: pin.Model) -> str:
    """The model as the text benchmarks/model_bench.cpp reads (joints with their parent and
    axis, merged inertias, gravity)."""
    out = [str(model.njoints - 1)]
    for j in range(1, model.njoints):
        pl, Y = model.jointPlacements[j], model.inertias[j]
        kind = model.joints[j].shortname()
        if kind not in AXIS_CODES:
            raise ValueError(f"model_bench.cpp builds revolute joints about x, y or z, not {kind}")
        vals = [model.parents[j], *pl.rotation.ravel(), *pl.translation, Y.mass, *Y.lever, *Y.inertia.ravel(),
                AXIS_CODES[kind]]
        out.append(" ".join(repr(float(v)) if not isinstance(v, int) else str(v) for v in vals))
    out.append(" ".join(repr(float(v)) for v in model.gravity.linear))
    return "\n".join(out)


def urdf_model(robot, robots_dir):
    """A URDF robot (derive.urdf.SpatialRobot) built by Pinocchio from the same URDF: locked
    joints held at their values (buildReducedModel), the tool appended as a body on the tip
    link's joint, its tip as a frame.  Returns (model, data, tool-tip frame id)."""
    from pathlib import Path
    full = pin.buildModelFromUrdf(str(Path(robots_dir) / robot.urdf))
    q0 = pin.neutral(full)
    lock = []
    for name, v in robot.locked:
        jid = full.getJointId(name)
        lock.append(jid)
        q0[full.joints[jid].idx_q] = v
    model = pin.buildReducedModel(full, lock, q0)
    hand = model.frames[model.getFrameId(robot.tool_link)]
    fid = None
    if robot.tool is not None:
        tool = robot.tool
        Ic = np.array([[float(x) for x in row] for row in tool.inertia])
        model.appendBodyToJoint(hand.parentJoint,
                                pin.Inertia(float(tool.mass), np.array([float(x) for x in tool.com]), Ic),
                                hand.placement)
        tip = hand.placement * pin.SE3(np.eye(3), np.array([float(x) for x in tool.tip]))
        fid = model.addFrame(pin.Frame("tool_tip", hand.parentJoint, hand.parentFrame, tip,
                                       pin.FrameType.OP_FRAME))
    model.gravity.linear = np.array(robot.gravity)
    return model, model.createData(), fid

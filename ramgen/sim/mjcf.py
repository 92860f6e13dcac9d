"""An MJCF (MuJoCo XML) model of a robot description: the same bodies the derivation uses.

``robot_mjcf(gm, tool=None, substep=..., tau_limit=None)`` writes the model of a
generated robot as MJCF text, from the robot file it was generated from (the manifest's
``physical_values`` for a planar chain, the robot TOML and its URDF for a spatial arm).
Nothing but what the derivation uses goes in: no geoms (so no visuals and no contacts),
no joint limits, damping, armature or friction loss, the robot file's gravity, and the
RK4 integrator at the given step.  One torque motor per joint (gear 1); its control
range is the actuator limit when one is given (MuJoCo clips the control to it), else
unlimited.  Every frame a task can read carries a site of the same name.

How the parameters map:

* **Planar chain** (``[[links]]``): body ``link<j>`` at the end of link j-1 (``pos =
  (l_{j-1}, 0, 0)`` in its parent), a hinge about z; ``<inertial pos="lc_j 0 0"
  mass="m_j" diaginertia="I_j I_j I_j">``.  In-plane motion about parallel z axes reads
  only the z moment about the COM, so the x and y moments are set equal to it (any value
  satisfying the triangle inequality gives the same joint dynamics).  The tool is body
  ``tool`` welded (no joint) at ``(l_n, 0, 0)`` of the last link, rotated by the deflection
  ``d_e`` about z; its COM at ``(l_ce, 0, 0)``, its tip (site ``tip``) at ``(l_e, 0, 0)`` of
  the tool frame.  Sites ``joint<j>`` sit at the body origins; without a tool, ``tip`` is
  ``(l_n, 0, 0)`` of the last link.  The plane's gravity ``(g_x, g_y)`` is ``(g_x, g_y, 0)``.
* **URDF arm**: one body per URDF link below ``base`` (its name), placed by its joint's
  ``<origin>`` (``pos`` = xyz, ``quat`` = the roll-pitch-yaw rotation); revolute and
  prismatic joints of the chain become ``hinge`` / ``slide`` joints about the URDF axis,
  fixed and locked joints none (a locked joint's value is folded into the body's pose), so
  MuJoCo merges those bodies itself.  ``<inertial>``: ``pos`` = the COM, ``mass``, and
  ``fullinertia`` = (Ixx Iyy Izz Ixy Ixz Iyz) of the URDF inertia about the COM rotated into
  the link frame (R I R^T with R of the inertial's rpy).  The tool is body ``tool``, welded to
  the tip link at its origin with the tip link's axes: COM ``com``, ``fullinertia`` from
  ``[tool] inertia``; site ``tool`` at the tip offset ``t``, its z axis along the tool axis
  ``a``.  Each link body has a site of its name at its origin.  The URDF's ``<dynamics>``,
  ``<limit>``, visuals and collisions are ignored, as in the derivation.
"""
from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ramgen.errors import DescriptionError
from ramgen.paths import DATA


def _f(x) -> str:
    """A number as MJCF text that reads back as the same double."""
    return repr(float(x))


def _v(xs) -> str:
    return " ".join(_f(x) for x in xs)


def mat_to_quat(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method, w >= 0)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    cands = [1 + tr, 1 + 2 * R[0, 0] - tr, 1 + 2 * R[1, 1] - tr, 1 + 2 * R[2, 2] - tr]
    k = int(np.argmax(cands))
    s = 2 * math.sqrt(cands[k])
    if k == 0:
        q = [s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        q = [(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s]
    else:
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4]
    q = np.array(q)
    q = q if q[0] >= 0 else -q
    return q / np.linalg.norm(q)


def z_to(a) -> np.ndarray:
    """The quaternion of the smallest rotation taking the z axis to the unit vector ``a``."""
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    w, v = 1.0 + a[2], np.array([-a[1], a[0], 0.0])   # ez x a
    if w < 1e-12:                                     # a = -z: a half turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, *v])
    return q / np.linalg.norm(q)


def _full(I) -> str:
    """fullinertia="Ixx Iyy Izz Ixy Ixz Iyz" of a symmetric 3x3."""
    I = np.asarray(I, dtype=float)
    return _v([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def _header(name: str, gravity, substep: float) -> list[str]:
    return [f"<mujoco model={quoteattr(name)}>",
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="false" balanceinertia="false" '
            'boundmass="0" boundinertia="0"/>',
            f'  <option timestep="{_f(substep)}" integrator="RK4" gravity="{_v(gravity)}">',
            '    <flag contact="disable" constraint="disable"/>',
            '  </option>']


def _footer(joints: list[str], tau_limit) -> list[str]:
    out = ["  <actuator>"]
    for i, jn in enumerate(joints):
        lim = ""
        if tau_limit is not None and tau_limit[i] < 1e299:
            lim = f' ctrllimited="true" ctrlrange="{_f(-tau_limit[i])} {_f(tau_limit[i])}"'
        else:
            lim = ' ctrllimited="false"'
        out.append(f'    <motor name={quoteattr("motor_" + jn)} joint={quoteattr(jn)} gear="1"{lim}/>')
    out += ["  </actuator>", "</mujoco>", ""]
    return out


def planar_mjcf(name: str, values: dict, n: int, has_tool: bool, gravity, substep: float,
                tau_limit=None) -> str:
    """MJCF of a planar chain from its physical values (m<j>, I<j>, l<j>, lc<j>; tool me, Ie,
    le, lce, de)."""
    lines = _header(name, [gravity[0], gravity[1], 0.0], substep)
    lines.append("  <worldbody>")
    ind = "    "
    for j in range(1, n + 1):
        pos = (0.0 if j == 1 else values[f"l{j - 1}"], 0.0, 0.0)
        I = values[f"I{j}"]
        lines += [f'{ind}<body name="link{j}" pos="{_v(pos)}">',
                  f'{ind}  <joint name="joint{j}" type="hinge" axis="0 0 1" pos="0 0 0"/>',
                  f'{ind}  <inertial pos="{_f(values[f"lc{j}"])} 0.0 0.0" mass="{_f(values[f"m{j}"])}" '
                  f'diaginertia="{_v([I, I, I])}"/>',
                  f'{ind}  <site name="joint{j}" pos="0 0 0"/>']
        ind += "  "
    ln = values[f"l{n}"]
    if has_tool:
        de, Ie = values["de"], values["Ie"]
        q = (math.cos(de / 2), 0.0, 0.0, math.sin(de / 2))
        lines += [f'{ind}<body name="tool" pos="{_f(ln)} 0.0 0.0" quat="{_v(q)}">',
                  f'{ind}  <inertial pos="{_f(values["lce"])} 0.0 0.0" mass="{_f(values["me"])}" '
                  f'diaginertia="{_v([Ie, Ie, Ie])}"/>',
                  f'{ind}  <site name="tip" pos="{_f(values["le"])} 0.0 0.0"/>',
                  f"{ind}</body>"]
    else:
        lines.append(f'{ind}<site name="tip" pos="{_f(ln)} 0.0 0.0"/>')
    for j in range(n, 0, -1):
        ind = ind[:-2]
        lines.append(f"{ind}</body>")
    lines.append("  </worldbody>")
    return "\n".join(lines + _footer([f"joint{j}" for j in range(1, n + 1)], tau_limit))


def _mat(R) -> np.ndarray:
    return np.array([[float(x) for x in row] for row in R])


def spatial_mjcf(robot_file: Path, substep: float, tau_limit=None) -> str:
    """MJCF of a URDF robot file (the robot TOML: URDF, base, tip, lock, gravity, tool)."""
    from ramgen.describe.load import load_robot
    from ramgen.describe.urdf import _inertial, axis_rotation, parse_urdf, unit_circle
    robot = load_robot(robot_file)   # validates the file as the generator does
    import tomllib
    head = tomllib.loads(Path(robot_file).read_text(encoding="utf-8"))["robot"]
    upath = Path(robot_file).parent / head["urdf"]
    links, joints = parse_urdf(upath, str(upath), snap=robot.rpy_snap)
    locked = dict(robot.locked)
    moving = [j.name for j in robot.joints]
    children: dict = {}
    for j in joints.values():
        children.setdefault(j.parent, []).append(j)
    lines = _header(robot.name, robot.gravity, substep)
    lines.append("  <worldbody>")

    def inertial(link_name, ind):
        p = _inertial(str(upath), links[link_name], snap=robot.rpy_snap)   # standard parameters about the link origin
        m = float(p[0])
        if m == 0:
            return []
        c = np.array([float(x) for x in p[1:4]]) / m
        Io = np.array([[float(p[4]), float(p[5]), float(p[7])], [float(p[5]), float(p[6]), float(p[8])],
                       [float(p[7]), float(p[8]), float(p[9])]])
        Ic = Io - m * (c @ c * np.eye(3) - np.outer(c, c))
        return [f'{ind}<inertial pos="{_v(c)}" mass="{_f(m)}" fullinertia="{_full(Ic)}"/>']

    def body(link_name, ind):
        out = [f'{ind}<site name={quoteattr(link_name)} pos="0 0 0"/>']
        out += inertial(link_name, ind)
        if link_name == robot.tool_link and robot.tool is not None:
            tl = robot.tool
            out += [f'{ind}<body name="tool" pos="0 0 0">',
                    f'{ind}  <inertial pos="{_v(tl.com)}" mass="{_f(tl.mass)}" fullinertia="{_full(_mat(tl.inertia))}"/>',
                    f'{ind}  <site name="tool" pos="{_v(tl.tip)}" quat="{_v(z_to([float(a) for a in tl.axis]))}"/>',
                    f"{ind}</body>"]
        for j in children.get(link_name, []):
            R, t = j.rotation, j.translation
            if j.name in locked:
                v = Fraction(repr(locked[j.name]))
                if j.kind == "revolute":
                    c, s = unit_circle(v)
                    R = tuple(tuple(sum(R[i][k] * axis_rotation(j.axis, c, s)[k][jj] for k in range(3))
                                    for jj in range(3)) for i in range(3))
                else:
                    t = tuple(t[i] + v * sum(R[i][k] * j.axis[k] for k in range(3)) for i in range(3))
            out.append(f'{ind}<body name={quoteattr(j.child)} pos="{_v(t)}" quat="{_v(mat_to_quat(_mat(R)))}">')
            if j.name in moving:
                kind = "hinge" if j.kind == "revolute" else "slide"
                out.append(f'{ind}  <joint name={quoteattr(j.name)} type="{kind}" axis="{_v(j.axis)}" pos="0 0 0"/>')
            out += body(j.child, ind + "  ")
            out.append(f"{ind}</body>")
        return out

    base = head["base"]
    lines.append(f'    <body name={quoteattr(base)} pos="0 0 0">')
    lines += body(base, "      ")
    lines += ["    </body>", "  </worldbody>"]
    return "\n".join(lines + _footer(moving, tau_limit))


def robot_file(gm) -> Path:
    """The robot file the model was generated from, checked against the manifest's hash."""
    import hashlib
    path = DATA / gm.manifest["robot_file"]
    if not path.is_file() and "robot_source" in gm.manifest:   # generated from outside the checkout
        path = gm.folder / gm.manifest["robot_source"]
    try:
        raw = path.read_bytes()
    except OSError:
        raise DescriptionError(str(gm.folder / "manifest.json"), "robot_file",
                               f"robot file {gm.manifest['robot_file']} not found (the MuJoCo plant reads it)") from None
    if hashlib.sha256(raw).hexdigest() != gm.manifest["robot_hash"]:
        raise DescriptionError(str(path), "<file>", f"changed since {gm.name!r} was generated (run `make generate`)")
    return path


def robot_mjcf(gm, substep: float, tool: dict | None = None, tau_limit=None) -> str:
    """MJCF of a generated robot; ``tool``: the true tool's physical values where they differ
    from the robot file (planar chains: the symbols me, Ie, le, lce, de of [plant.tool])."""
    if "urdf" in gm.manifest:
        if tool:
            raise DescriptionError(str(robot_file(gm)), "plant.tool",
                                   "a true tool other than the robot file's is not available on the MuJoCo plant "
                                   "for a URDF robot")
        return spatial_mjcf(robot_file(gm), substep, tau_limit)
    values = {**gm.manifest["physical_values"], **(tool or {})}
    return planar_mjcf(gm.name, values, gm.n, "me" in values, gm.manifest["gravity"], substep, tau_limit)

"""Spatial robots described by a URDF: load, validate, and freeze the kinematic chain or tree.

A robot TOML file names a URDF (path relative to the TOML file), the ``base`` and ``tip``
links of a chain (or the ``tips`` of a tree: the sub-tree the base and the tips span, one
tip per branch, e.g. a torso's two hands), joints to lock at given values, the gravity
vector (3-D, base frame) and an optional rigid tool on the tip link (``tool.link``: on any
link).  A tree's joints are numbered depth first, children in the URDF's order; each
records the body it hangs from (``SpatialRobot.parents``); a chain is the tree whose
joints each hang from the one before.  The URDF is read with the standard
library's XML parser: only ``<link>/<inertial>`` and ``<joint>`` (origin, axis, type,
parent, child, and a moving joint's ``<limit>`` range, kept for the tasks that read it)
are used; meshes, visuals, collisions and dynamics tags are ignored.  Revolute (and
continuous) and prismatic joints move; fixed joints, and the joints listed under
``[robot.lock]``, are rigid, and the bodies behind them are merged
into the moving body they hang from (off-chain branches included, e.g. a gripper's
fingers); a movable joint off the chain that is not locked is an error, and so is a
locked joint on the path from the base to a tip.

Every number is kept as an exact rational: decimal strings convert exactly, rotations
by multiples of 90 degrees are exact, and any other rotation is represented by the
rational point of the unit circle ``((1 - t^2)/(1 + t^2), 2t/(1 + t^2))`` with ``t``
the tangent of the half angle rounded to 24 significant digits (an exactly orthogonal
rotation within 1e-24 of the written one; ``[robot] rpy_snap``, default 1e-4 rad, is how
close to a multiple of pi/2 an angle is taken as that multiple); a joint axis that is not a coordinate axis is
likewise the rational point of the unit sphere nearest the written direction.  Exact
geometry is what lets the base parameters be found by exact row reduction
(``derive/baseparams.py``), identically on every machine.
"""
from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import mpmath

from ramgen import tasks as registry
from ramgen.describe.common import _unknown_keys as _unknown, name_and_description, parse_task, task_header, with_levels
from ramgen.errors import DescriptionError
from ramgen.tasks.base import SpatialContext, SpatialTask  # noqa: F401  (the task record)

SPATIAL_TASK_KINDS = tuple(k.NAME for k in registry.kinds("spatial"))

# Standard inertial parameters of one body, in Pinocchio's order: mass, first moments
# m c (COM c in the body frame), inertia about the body frame's origin.
STD_NAMES = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")

Vec = tuple  # 3 exact rationals
Mat = tuple  # 3 rows of 3 exact rationals


@dataclass(frozen=True)
class Joint:
    """One moving joint of the chain: the fixed transform from the previous moving body's
    frame (or the base) to the joint frame, then the motion about / along ``axis``."""

    name: str
    kind: str          # "revolute" | "prismatic"
    rotation: Mat      # origin rotation, previous body frame -> joint frame
    translation: Vec   # origin translation, in the previous body frame [m]
    axis: Vec          # unit axis in the joint frame
    lower: float | None = None   # the URDF's <limit> range [rad or m] (None: unlimited)
    upper: float | None = None
    velocity: float | None = None   # the URDF's <limit velocity> [rad/s or m/s] (None: none given)


@dataclass(frozen=True)
class Frame:
    """A named frame rigidly attached to moving body ``body`` (0 = the base)."""

    name: str
    body: int
    rotation: Mat
    translation: Vec


@dataclass(frozen=True)
class SpatialTool:
    mass: Fraction
    com: Vec          # in the tool link's frame [m]
    inertia: Mat      # about the tool's COM, the tool link's axes [kg m^2]
    tip: Vec          # tool tip offset t in the tool link's frame [m]
    axis: Vec         # tool axis a in the tool link's frame (unit)
    link: str = ""    # the link that holds it ("": the tip link)


@dataclass(frozen=True)
class SpatialRobot:
    name: str
    description: str
    urdf: str                          # path as written in the TOML file
    gravity: tuple                     # 3 floats, base frame [m/s^2]
    gravity_exact: Vec
    joints: tuple[Joint, ...]
    bodies: tuple[tuple, ...]          # per moving body: 10 standard parameters (Fractions)
    frames: tuple[Frame, ...]          # every link of the chain and its merged branches
    tip: str
    tool: SpatialTool | None
    tasks: tuple[SpatialTask, ...]
    locked: tuple[tuple[str, float], ...]
    tips: tuple[str, ...] = ()         # a tree's task links, one per branch (empty: the chain's tip)
    parents: tuple[int, ...] = ()      # per joint, the body it hangs from (0 = base; empty: serial)
    rpy_snap: float = 1e-4             # rad: rpy angles this close to a multiple of pi/2 are that multiple
    source_hash: str = field(default="", compare=False)   # of the robot file
    urdf_hash: str = field(default="", compare=False)     # of the URDF it names
    notes: tuple = field(default=(), compare=False)       # warnings of the reading (rpy snaps)

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def parent_bodies(self) -> tuple[int, ...]:
        """Per joint, the body it hangs from (0 = the base, i = the body behind joint i - 1)."""
        return self.parents or tuple(range(self.n))

    @property
    def is_tree(self) -> bool:
        return self.parent_bodies != tuple(range(self.n))

    @property
    def tool_link(self) -> str:
        """The link that holds the tool (the frame "tool" names its tip)."""
        return (self.tool.link or self.tip) if self.tool is not None else self.tip

    def ancestors(self, body: int) -> tuple[int, ...]:
        """The joints (indices) on the path from the base to a body, base first."""
        out, par = [], self.parent_bodies
        while body > 0:
            out.append(body - 1)
            body = par[body - 1]
        return tuple(out[::-1])

    def frame(self, name: str) -> Frame:
        for f in self.frames:
            if f.name == name:
                return f
        raise KeyError(name)


# ------------------------------------------------------------------ exact 3-D algebra

def mat_mul(A, B):
    return tuple(tuple(sum(A[i][k] * B[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def mat_vec(A, v):
    return tuple(sum(A[i][k] * v[k] for k in range(3)) for i in range(3))


def transpose(A):
    return tuple(tuple(A[j][i] for j in range(3)) for i in range(3))


IDENTITY = ((Fraction(1), Fraction(0), Fraction(0)), (Fraction(0), Fraction(1), Fraction(0)),
            (Fraction(0), Fraction(0), Fraction(1)))


def _digits(x) -> Fraction:
    """A real (mpmath) number as an exact rational with 24 significant digits."""
    return Fraction(mpmath.nstr(x, 24, strip_zeros=False, min_fixed=-1, max_fixed=-1))


SNAP_TOL = 1e-4   # rad: an rpy angle this close to a multiple of pi/2 is that multiple (a warning says so)


def quarter_turns(angle: Fraction, tol: float) -> tuple[int, float] | None:
    """(k, |angle - k pi/2|) where angle is within ``tol`` of k pi/2; else None."""
    with mpmath.workdps(40):
        a = mpmath.mpf(angle.numerator) / angle.denominator
        k = mpmath.nint(a / (mpmath.pi / 2))
        off = abs(a - k * mpmath.pi / 2)
        return (int(k), float(off)) if off < mpmath.mpf(tol) else None


def unit_circle(angle: Fraction, snap: float = 1e-12) -> tuple[Fraction, Fraction]:
    """(cos, sin) of an angle as an exact rational point of the unit circle; within ``snap``
    of a multiple of pi/2, exactly that multiple's ("1.5708" is pi/2 to 3.7e-6: taken as
    written it makes every kinematic parameter behind it a rational of ~130 digits, with
    spurious 1e-7 entries)."""
    with mpmath.workdps(40):
        a = mpmath.mpf(angle.numerator) / angle.denominator
        k = mpmath.nint(a / (mpmath.pi / 2))
        off = abs(a - k * mpmath.pi / 2)
        if off < mpmath.mpf(snap):
            return ((Fraction(1), Fraction(0)), (Fraction(0), Fraction(1)), (Fraction(-1), Fraction(0)),
                    (Fraction(0), Fraction(-1)))[int(k) % 4]
        a = mpmath.atan2(mpmath.sin(a), mpmath.cos(a))  # (-pi, pi]
        t = _digits(mpmath.tan(a / 2))
    return (1 - t * t) / (1 + t * t), 2 * t / (1 + t * t)


def unit_vector(v: Vec) -> Vec:
    """The exact rational unit vector nearest a direction (exact for coordinate axes)."""
    nz = [i for i in range(3) if v[i] != 0]
    if len(nz) == 1:
        i = nz[0]
        return tuple(Fraction(0) if j != i else Fraction(1 if v[i] > 0 else -1) for j in range(3))
    with mpmath.workdps(40):
        w = [mpmath.mpf(c.numerator) / c.denominator for c in v]
        r = mpmath.sqrt(sum(c * c for c in w))
        w = [c / r for c in w]
        flip = w[2] < 0   # project from the pole farther away
        z = -w[2] if flip else w[2]
        u, s = _digits(w[0] / (1 + z)), _digits(w[1] / (1 + z))
    d = 1 + u * u + s * s
    out = (2 * u / d, 2 * s / d, (1 - u * u - s * s) / d)
    return (out[0], out[1], -out[2]) if flip else out


def axis_rotation(axis: Vec, c: Fraction, s: Fraction) -> Mat:
    """Rotation by (cos, sin) about a unit axis (Rodrigues)."""
    k = axis
    K = ((0, -k[2], k[1]), (k[2], 0, -k[0]), (-k[1], k[0], 0))
    return tuple(tuple((c if i == j else 0) + s * K[i][j] + (1 - c) * k[i] * k[j] for j in range(3))
                 for i in range(3))


def rpy_rotation(rpy: Vec, snap: float = SNAP_TOL) -> Mat:
    """URDF's roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    X, Y, Z = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
    R = IDENTITY
    for ax, ang in ((Z, rpy[2]), (Y, rpy[1]), (X, rpy[0])):
        c, s = unit_circle(ang, max(snap, 1e-12))
        R = mat_mul(R, axis_rotation(tuple(Fraction(a) for a in ax), c, s))
    return R


# ------------------------------------------------------------------ URDF parsing

def _floats(src, where, text, k=3) -> Vec:
    parts = (text or "").split()
    try:
        vals = tuple(Fraction(p) for p in parts)
    except (ValueError, ZeroDivisionError):
        raise DescriptionError(src, where, f"must be {k} numbers, got {text!r}") from None
    if len(vals) != k:
        raise DescriptionError(src, where, f"must be {k} numbers, got {text!r}")
    return vals


def _origin(src, where, el, notes: list | None = None, snap: float = SNAP_TOL) -> tuple[Mat, Vec]:
    """An element's <origin> (rotation, translation); rpy angles within ``snap`` of a multiple
    of pi/2 are taken as that multiple, each such snap beyond rounding added to ``notes``."""
    o = el.find("origin")
    if o is None:
        return IDENTITY, (Fraction(0),) * 3
    xyz = _floats(src, f"{where}/origin@xyz", o.get("xyz", "0 0 0"))
    rpy = _floats(src, f"{where}/origin@rpy", o.get("rpy", "0 0 0"))
    if notes is not None:
        for ang in rpy:
            near = quarter_turns(ang, max(snap, 1e-12))
            if near is not None and near[1] >= 1e-12:
                notes.append(f"{src}: {where}/origin@rpy: {float(ang)!r} taken as {near[0]} pi/2 "
                             f"({near[1]:.2g} rad off, within {snap:g})")
    return rpy_rotation(rpy, snap), xyz


def _std_params(mass: Fraction, com: Vec, inertia_c: Mat) -> tuple:
    """(m, m c, inertia about the frame origin) from mass, COM and inertia about the COM."""
    c2 = sum(x * x for x in com)
    I = [[inertia_c[i][j] + mass * ((c2 if i == j else 0) - com[i] * com[j]) for j in range(3)]
         for i in range(3)]
    return (mass, mass * com[0], mass * com[1], mass * com[2],
            I[0][0], I[0][1], I[1][1], I[0][2], I[1][2], I[2][2])


def transform_params(p: tuple, R: Mat, t: Vec) -> tuple:
    """Standard parameters of a body given in a child frame, expressed in the parent frame
    (child frame = R, t in the parent)."""
    m = p[0]
    h = mat_vec(R, p[1:4])
    Ic = ((p[4], p[5], p[7]), (p[5], p[6], p[8]), (p[7], p[8], p[9]))
    Ir = mat_mul(mat_mul(R, Ic), transpose(R))
    # I_parent = R I R^T + m (|t|^2 1 - t t^T) + (2 (t . h') 1 - t h'^T - h' t^T) with h' = R h
    th = sum(t[i] * h[i] for i in range(3))
    t2 = sum(x * x for x in t)
    I = [[Ir[i][j] + m * ((t2 if i == j else 0) - t[i] * t[j])
          + ((2 * th if i == j else 0) - t[i] * h[j] - h[i] * t[j]) for j in range(3)] for i in range(3)]
    hp = tuple(h[i] + m * t[i] for i in range(3))
    return (m, hp[0], hp[1], hp[2], I[0][0], I[0][1], I[1][1], I[0][2], I[1][2], I[2][2])


def _check_inertia(src, where, mass: Fraction, I: Mat):
    if mass < 0:
        raise DescriptionError(src, where, f"negative mass {float(mass)!r}")
    vals = [float(I[i][j]) for i in range(3) for j in range(3)]
    if mass == 0:
        if any(v != 0 for v in vals):
            raise DescriptionError(src, where, "a massless body must have zero inertia")
        return
    import numpy as np
    ev = np.linalg.eigvalsh(np.array(vals).reshape(3, 3))
    scale = max(abs(ev).max(), 1e-300)
    # positive semi-definite, as Pinocchio takes it: a point mass (tool frames, sensors) has
    # zero rotational inertia; negative beyond rounding is an error
    if ev.min() < -1e-12 * scale:
        raise DescriptionError(src, where, f"inertia is not positive semi-definite (eigenvalues {ev.tolist()})")
    a, b, c = sorted(ev)
    if a + b < c * (1 - 1e-9) - 1e-12 * scale:
        raise DescriptionError(src, where, f"inertia violates the triangle inequality (principal "
                               f"moments {a:.6g} + {b:.6g} < {c:.6g})")


def _inertial(src, link, notes: list | None = None, snap: float = SNAP_TOL) -> tuple:
    name = link.get("name")
    where = f"link[{name}]/inertial"
    el = link.find("inertial")
    if el is None:
        return (Fraction(0),) * 10
    R, com = _origin(src, where, el, notes, snap)
    mel = el.find("mass")
    if mel is None:
        raise DescriptionError(src, f"{where}/mass", "missing")
    try:
        mass = Fraction(mel.get("value", ""))
    except (ValueError, ZeroDivisionError):
        raise DescriptionError(src, f"{where}/mass@value", f"not a number: {mel.get('value')!r}") from None
    iel = el.find("inertia")
    if iel is None:
        raise DescriptionError(src, f"{where}/inertia", "missing")
    vals = {}
    for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
        try:
            vals[k] = Fraction(iel.get(k, "0"))
        except (ValueError, ZeroDivisionError):
            raise DescriptionError(src, f"{where}/inertia@{k}", f"not a number: {iel.get(k)!r}") from None
    Ic = ((vals["ixx"], vals["ixy"], vals["ixz"]), (vals["ixy"], vals["iyy"], vals["iyz"]),
          (vals["ixz"], vals["iyz"], vals["izz"]))
    _check_inertia(src, where, mass, Ic)
    Ic = mat_mul(mat_mul(R, Ic), transpose(R))
    return _std_params(mass, com, Ic)


def _add(a: tuple, b: tuple) -> tuple:
    return tuple(x + y for x, y in zip(a, b))


@dataclass
class _UJoint:
    name: str
    kind: str
    parent: str
    child: str
    rotation: Mat
    translation: Vec
    axis: Vec
    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None


def _velocity(src, where, j, kind):
    """A moving joint's <limit velocity> as a float > 0; None where it gives none (or 0, which
    URDF writers use for "unspecified")."""
    le = j.find("limit")
    if kind not in ("revolute", "prismatic", "continuous") or le is None or le.get("velocity") is None:
        return None
    try:
        v = float(le.get("velocity"))
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or v < 0:
        raise DescriptionError(src, f"{where}/limit@velocity", f"must be a finite number >= 0, got {le.get('velocity')!r}")
    return v if v > 0 else None


def _limits(src, where, j, kind):
    """A moving joint's <limit lower upper> as floats; (None, None) for a continuous joint
    or a joint without both bounds."""
    le = j.find("limit")
    if kind not in ("revolute", "prismatic") or le is None or le.get("lower") is None or le.get("upper") is None:
        return None, None
    out = []
    for key in ("lower", "upper"):
        try:
            v = float(le.get(key))
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            raise DescriptionError(src, f"{where}/limit@{key}", f"must be a finite number, got {le.get(key)!r}")
        out.append(v)
    if out[0] > out[1]:
        raise DescriptionError(src, f"{where}/limit", f"lower {out[0]!r} exceeds upper {out[1]!r}")
    return tuple(out)


def parse_urdf(path: Path, src_name: str, notes: list | None = None, snap: float = SNAP_TOL):
    """Links (name -> element) and joints (child link -> _UJoint) of a URDF file; ``snap``:
    the rpy angles' tolerance to a multiple of pi/2 (``[robot] rpy_snap``)."""
    src = src_name
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise DescriptionError(src, "<file>", f"cannot read ({exc.strerror})") from None
    except ET.ParseError as exc:
        raise DescriptionError(src, "<xml>", f"not valid XML ({exc})") from None
    if root.tag != "robot":
        raise DescriptionError(src, f"<{root.tag}>", "the root element must be <robot>")
    links = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise DescriptionError(src, "link", "a link without a name")
        if name in links:
            raise DescriptionError(src, f"link[{name}]", "duplicate link name")
        links[name] = link
    joints = {}
    names = set()
    for j in root.findall("joint"):
        name = j.get("name") or ""
        where = f"joint[{name}]"
        if not name:
            raise DescriptionError(src, "joint", "a joint without a name")
        if name in names:
            raise DescriptionError(src, where, "duplicate joint name")
        names.add(name)
        kind = j.get("type")
        if kind == "continuous":
            kind = "revolute"
        if kind not in ("revolute", "prismatic", "fixed"):
            raise DescriptionError(src, f"{where}@type", f"unsupported joint type {j.get('type')!r} "
                                   "(revolute, continuous, prismatic, fixed)")
        pe, ce = j.find("parent"), j.find("child")
        if pe is None or ce is None:
            raise DescriptionError(src, where, "needs <parent link=...> and <child link=...>")
        parent, child = pe.get("link"), ce.get("link")
        for key, ln in (("parent", parent), ("child", child)):
            if ln not in links:
                raise DescriptionError(src, f"{where}/{key}", f"unknown link {ln!r}")
        if child in joints:
            raise DescriptionError(src, where, f"link {child!r} has two parent joints")
        R, t = _origin(src, where, j, notes, snap)
        axis = (Fraction(1), Fraction(0), Fraction(0))
        if kind != "fixed":
            ae = j.find("axis")
            if ae is not None:
                a = _floats(src, f"{where}/axis@xyz", ae.get("xyz", "1 0 0"))
                if all(x == 0 for x in a):
                    raise DescriptionError(src, f"{where}/axis@xyz", "zero axis")
                axis = unit_vector(a)
        joints[child] = _UJoint(name, kind, parent, child, R, t, axis, *_limits(src, where, j, j.get("type")),
                                _velocity(src, where, j, j.get("type")))
    return links, joints


def _number(src, where, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DescriptionError(src, where, f"must be a finite number, got {v!r}")
    return float(v)


def _vector(src, where, v, k=3) -> Vec:
    if not isinstance(v, list) or len(v) != k:
        raise DescriptionError(src, where, f"must be {k} numbers, got {v!r}")
    return tuple(Fraction(repr(_number(src, where, x))) for x in v)


def _chain(src, links, joints, base, tip, key="robot.tip"):
    """Joints from base to tip (outermost last)."""
    for k, ln in (("robot.base", base), (key, tip)):
        if not isinstance(ln, str) or ln not in links:
            raise DescriptionError(src, k, f"no link {ln!r} in the URDF")
    path, cur = [], tip
    while cur != base:
        if cur not in joints:
            raise DescriptionError(src, key, f"the chain does not connect base {base!r} to tip {tip!r}")
        path.append(joints[cur])
        cur = joints[cur].parent
    return path[::-1]


def _tips(src, head) -> tuple[list, str]:
    """The task links: ``tip`` (a chain) or ``tips`` (a tree, one per branch), and the
    field they came from."""
    if "tip" in head and "tips" in head:
        raise DescriptionError(src, "robot.tips", "give either tip (a chain) or tips (a tree), not both")
    if "tips" not in head:
        return [head.get("tip")], "robot.tip"
    tips = head["tips"]
    if (not isinstance(tips, list) or not tips or not all(isinstance(t, str) for t in tips)
            or len(set(tips)) != len(tips)):
        raise DescriptionError(src, "robot.tips", f"must be distinct link names, got {tips!r}")
    return tips, "robot.tips"


def _subtree(src, links, joints, base, tips, key):
    """The joints of the sub-tree spanned by the base and the tips: per tip its path, and
    the set of links on some path.  Two tips on one branch (one on the other's path) are
    refused: the outer one's path already holds the inner one's."""
    paths = [_chain(src, links, joints, base, t, key if key == "robot.tip" else f"{key}[{i}]")
             for i, t in enumerate(tips)]
    for i, (ti, pi) in enumerate(zip(tips, paths)):
        for k, (tk, pk) in enumerate(zip(tips, paths)):
            if k != i and ti in {j.child for j in pk}:
                raise DescriptionError(src, f"{key}[{i}]", f"{ti!r} lies on the path to tip {tk!r}: "
                                       "tips must end different branches")
    return paths, {base} | {j.child for p in paths for j in p}


def robot_from_urdf_dict(data: dict, toml_path: Path, src: str, source_hash: str) -> SpatialRobot:
    _unknown(src, "<top>", data, ("robot", "tool", "tasks"))
    head = data["robot"]
    if not isinstance(head, dict):
        raise DescriptionError(src, "robot", "must be a table")
    _unknown(src, "robot", head, ("name", "description", "urdf", "base", "tip", "tips", "gravity", "lock",
                                  "rpy_snap"))
    name, desc = name_and_description(src, head)
    urdf = head.get("urdf")
    if not isinstance(urdf, str):
        raise DescriptionError(src, "robot.urdf", "must be a path (relative to the robot file)")
    upath = (toml_path.parent / urdf)
    usrc = str(upath)
    gravity = _vector(src, "robot.gravity", head.get("gravity", [0.0, 0.0, 0.0]))
    lock = head.get("lock", {})
    if not isinstance(lock, dict):
        raise DescriptionError(src, "robot.lock", "must be a table {joint name = value}")

    notes = []
    snap = SNAP_TOL
    if "rpy_snap" in head:
        snap = _number(src, "robot.rpy_snap", head["rpy_snap"])
        if not 0 <= snap < 0.1:
            raise DescriptionError(src, "robot.rpy_snap", f"must be in [0, 0.1) rad, got {snap!r}")
    links, joints = parse_urdf(upath, usrc, notes, snap)
    by_name = {j.name: j for j in joints.values()}
    locked = {}
    for jn, v in lock.items():
        if jn not in by_name:
            raise DescriptionError(src, f"robot.lock.{jn}", "no such joint in the URDF")
        if by_name[jn].kind == "fixed":
            raise DescriptionError(src, f"robot.lock.{jn}", "is a fixed joint")
        locked[jn] = _number(src, f"robot.lock.{jn}", v)
    tips, tips_key = _tips(src, head)
    paths, tree_links = _subtree(src, links, joints, head.get("base"), tips, tips_key)
    for i, path in enumerate(paths):
        for j in path:
            if j.name in locked:
                raise DescriptionError(src, f"robot.lock.{j.name}", f"is on the path {head['base']} -> "
                                       f"{tips[i]}: a task path's joint cannot be locked")

    def rigid(j: _UJoint) -> tuple[Mat, Vec]:
        """Transform of a fixed or locked joint, parent frame -> child frame."""
        if j.kind == "fixed":
            return j.rotation, j.translation
        v = Fraction(repr(locked[j.name]))
        if j.kind == "revolute":
            c, s = unit_circle(v)
            return mat_mul(j.rotation, axis_rotation(j.axis, c, s)), j.translation
        return j.rotation, tuple(j.translation[i] + v * mat_vec(j.rotation, j.axis)[i] for i in range(3))

    children: dict = {}
    for j in joints.values():
        children.setdefault(j.parent, []).append(j)

    # Walk the sub-tree depth first, children in the URDF's order (a chain: base to tip):
    # each link gets (body index, transform from that body's frame); a moving joint starts
    # a body, numbered in the order met, and records the body it hangs from.
    body_of, frames_out, jout, parents = {}, [], [], []
    frames_out.append(Frame(head["base"], 0, IDENTITY, (Fraction(0),) * 3))

    def walk(link, b, R, t):
        for j in children.get(link, []):
            if j.child not in tree_links:
                continue
            if j.kind != "fixed":
                # the joint's origin, expressed from the current body's frame
                Rj = mat_mul(R, j.rotation)
                tj = tuple(t[i] + mat_vec(R, j.translation)[i] for i in range(3))
                jout.append(Joint(j.name, j.kind, Rj, tj, j.axis, j.lower, j.upper, j.velocity))
                parents.append(b)
                nb, R2, t2 = len(jout), IDENTITY, (Fraction(0),) * 3
            else:
                Rr, tr = rigid(j)
                nb, R2 = b, mat_mul(R, Rr)
                t2 = tuple(t[i] + mat_vec(R, tr)[i] for i in range(3))
            frames_out.append(Frame(j.child, nb, R2, t2))
            body_of[j.child] = (nb, R2, t2)
            walk(j.child, nb, R2, t2)

    walk(head["base"], 0, IDENTITY, (Fraction(0),) * 3)
    bodies = [(Fraction(0),) * 10 for _ in jout]
    tree_order = [f.name for f in frames_out[1:]]

    def merge(link_name, b, R, t):
        """Add a link's inertia, and that of every rigid branch behind it, to body b."""
        params = _inertial(usrc, links[link_name], notes, snap)  # validated even where it does not move
        if b > 0:   # the base and what is rigidly fixed to it do not move
            bodies[b - 1] = _add(bodies[b - 1], transform_params(params, R, t))
        for cj in children.get(link_name, []):
            if cj.child in tree_links:
                continue
            if cj.kind != "fixed" and cj.name not in locked:
                raise DescriptionError(src, "robot.lock", f"joint {cj.name!r} moves and is not on the "
                                       f"{'chain' if len(tips) == 1 else 'tree'} {head['base']} -> "
                                       f"{', '.join(tips)}: lock it")
            Rr, tr = rigid(cj)
            t2 = tuple(t[i] + mat_vec(R, tr)[i] for i in range(3))
            R2 = mat_mul(R, Rr)
            if b > 0:
                frames_out.append(Frame(cj.child, b, R2, t2))
            merge(cj.child, b, R2, t2)

    merge(head["base"], 0, IDENTITY, (Fraction(0),) * 3)
    for link_name in tree_order:
        bb, Rb, tb = body_of[link_name]
        merge(link_name, bb, Rb, tb)
    if not jout:
        raise DescriptionError(src, tips_key, "the chain has no moving joint")

    tool, tool_link = None, tips[0]
    if "tool" in data:
        tt = data["tool"]
        if not isinstance(tt, dict):
            raise DescriptionError(src, "tool", "must be a table")
        _unknown(src, "tool", tt, ("mass", "com", "inertia", "tip", "axis", "link"))
        link = tt.get("link", tips[0])
        if not isinstance(link, str) or link not in body_of:
            raise DescriptionError(src, "tool.link", f"must be a link of the {'tree' if len(tips) > 1 else 'chain'} "
                                   f"({', '.join(tree_order)}), got {link!r}")
        for k in ("mass", "com", "inertia", "tip", "axis"):
            if k not in tt:
                raise DescriptionError(src, f"tool.{k}", "missing")
        mass = Fraction(repr(_number(src, "tool.mass", tt["mass"])))
        if mass <= 0:
            raise DescriptionError(src, "tool.mass", f"must be > 0, got {float(mass)!r}")
        com = _vector(src, "tool.com", tt["com"])
        iv = _vector(src, "tool.inertia", tt["inertia"], 6)   # ixx iyy izz ixy ixz iyz
        Ic = ((iv[0], iv[3], iv[4]), (iv[3], iv[1], iv[5]), (iv[4], iv[5], iv[2]))
        _check_inertia(src, "tool.inertia", mass, Ic)
        axis = _vector(src, "tool.axis", tt["axis"])
        if all(a == 0 for a in axis):
            raise DescriptionError(src, "tool.axis", "zero axis")
        tool = SpatialTool(mass, com, Ic, _vector(src, "tool.tip", tt["tip"]), unit_vector(axis),
                           "" if "link" not in tt else link)
        tb, Rt, ttr = body_of[link]
        if tb == 0:
            raise DescriptionError(src, "tool.link" if "link" in tt else tips_key, "the tool must sit on a moving link")
        bodies[tb - 1] = _add(bodies[tb - 1], transform_params(_std_params(mass, com, Ic), Rt, ttr))
        tool_link = link

    frame_names = [f.name for f in frames_out] + (["tool"] if tool else [])

    def robot_frame_body(name):
        return next(f.body for f in frames_out if f.name == (tool_link if name == "tool" else name))
    raw_tasks = data.get("tasks")
    if not isinstance(raw_tasks, list) or not raw_tasks:
        raise DescriptionError(src, "tasks", "must be a non-empty array of tables")
    tasks = []
    ctx = SpatialContext(src, tuple(frame_names), tuple(jout), tool, tool_link, robot_frame_body)
    allowed = registry.fields("spatial")
    for i, tk in enumerate(raw_tasks):
        where = f"tasks[{i}]"
        tk, tname, kind = task_header(src, where, tk, tasks, allowed, SPATIAL_TASK_KINDS)
        tasks.append(parse_task(ctx, where, tname, kind, tk, allowed, "spatial"))
    tasks = list(with_levels(src, raw_tasks, tasks))
    if sum(t.dim for t in tasks) > len(jout):
        raise DescriptionError(src, "tasks", f"total task dimension exceeds the {len(jout)} joints")
    return SpatialRobot(name=name, description=desc, urdf=urdf,
                        gravity=tuple(float(g) for g in gravity), gravity_exact=gravity,
                        joints=tuple(jout), bodies=tuple(bodies), frames=tuple(frames_out),
                        tip=tips[0], tool=tool, tasks=tuple(tasks),
                        locked=tuple(sorted(locked.items())),
                        tips=tuple(tips) if tips_key == "robot.tips" else (),
                        parents=tuple(parents) if parents != list(range(len(jout))) else (), rpy_snap=snap,
                        source_hash=source_hash, urdf_hash=hashlib.sha256(upath.read_bytes()).hexdigest(),
                        notes=tuple(dict.fromkeys(notes)))

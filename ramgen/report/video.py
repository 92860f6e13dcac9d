"""Videos of a run: the arm moving, its desired and actual task paths, the singular windows.

``ramgen simulate ... --video FILE.mp4`` renders the run it has just made, ``ramgen render
RESULTS_DIR`` a results folder that ``ramgen simulate`` wrote (results.npz, metrics.json and
the scenario file metrics.json names).  Both go through :class:`Run` (what a video needs of
a run) and :func:`write_video`.

* **The model** is the plant's MJCF (``ramgen.sim.mjcf.robot_mjcf``, with the scenario's true
  tool) with geoms added for the picture only (:func:`render_mjcf`): a capsule from every
  body's origin to each child body and site, a cylinder along each joint's axis, the tool in
  its own colour, a floor, a light.  The geoms neither collide nor weigh anything
  (``contype = conaffinity = 0``; the compiler does not take inertia from geoms), and the
  plant's own MJCF, the one the MuJoCo plant integrates, is unchanged.
* **The traces** are MuJoCo scene geoms added after ``mjv_updateScene``: the desired path of
  the first position task over the whole run as beads at equal arc length (blue once the
  desired point has passed them, pale ahead of it), the actual path up to the frame's time
  as a line (orange, red inside a singular window).  The actual path is the task's site on
  the rendering model at the recorded q; the desired one is that point with the task's rows
  replaced by the recorded x_d (a planar tip keeps z = 0).
* **The caption** is MuJoCo's own text overlay in the offscreen buffer: scenario, robot,
  scheme, the time, each level's singular windows (sigma < eps) from metrics.json, and a
  banner while the time lies inside one.
* **Frames** are taken at t0 + k/fps up to the last finite recorded state (the nearest
  recorded period), so the video runs at the simulation's own speed; ``imageio-ffmpeg``
  (its wheel carries an ffmpeg binary) encodes them as H.264 MP4 (yuv420p).  A name ending
  in .gif gets an endless GIF instead (Pillow, one palette), small enough for a README.

**OpenGL.** MuJoCo renders offscreen through EGL or OSMesa.  :func:`offscreen_backend`
picks one: ``MUJOCO_GL`` when it is set (egl or osmesa, nothing else is tried), else EGL,
then OSMesa, each first tried in a child process (PyOpenGL binds one platform per process,
so a failed try could not be undone here).  None working is one line, ``<what>: no OpenGL
for offscreen rendering (install libosmesa6 or an EGL driver; MUJOCO_GL=...)``, raised as a
UsageError (exit 2) before anything is run or written.
"""
from __future__ import annotations

import importlib
import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ramgen import tasks as registry
from ramgen.errors import UsageError
from ramgen.tasks.base import mujoco_position

BACKENDS = ("egl", "osmesa")
FPS, SIZE = 30, (640, 480)
DESIRED_RGBA = (0.15, 0.4, 1.0, 1.0)   # the desired path's beads, passed
AHEAD_RGBA = (0.6, 0.72, 0.95, 1.0)    # and still ahead
BEAD, LINE = 0.24, 0.15               # bead and actual line radii, in link radii
ACTUAL_RGBA = (1.0, 0.55, 0.05, 1.0)
SINGULAR_RGBA = (0.9, 0.05, 0.05, 1.0)
MAX_TRACE_POINTS = 1500   # per path: scene geoms per frame stay bounded on long runs
MAX_GIF_FRAMES = 600      # a GIF's frames are held in memory until it is written

_PROBE = """\
import importlib, sys
ctx = importlib.import_module("mujoco." + sys.argv[1]).GLContext(16, 16)
ctx.make_current()
import mujoco
con = mujoco.MjrContext(mujoco.MjModel.from_xml_string("<mujoco/>"), 100)
con.free()
ctx.free()
"""
_chosen: str | None = None


def _reason(text: str) -> str:
    lines = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    return (lines[-1] if lines else "failed")[:160]


def _probe(backend: str) -> str:
    """'' when a child process gets an offscreen context of ``backend``, else why not."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE, backend], env=env, capture_output=True, text=True,
                           timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return _reason(str(exc))
    return "" if p.returncode == 0 else _reason(p.stderr)


def _context(backend: str, width: int, height: int):
    """An offscreen GL context of ``backend`` in this process, made current."""
    ctx = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
    ctx.make_current()
    return ctx


def offscreen_backend(what: str = "--video") -> str:
    """The offscreen GL backend that works here (see the module docstring), or a UsageError
    naming ``what``."""
    global _chosen
    if _chosen:
        return _chosen
    given = os.environ.get("MUJOCO_GL", "").strip().lower()
    bound = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower() if "OpenGL" in sys.modules else ""
    tries = [given] if given else [bound] if bound else list(BACKENDS)
    why = []
    for b in tries:
        name = f"{b}: " if len(tries) > 1 else ""
        if b not in BACKENDS:
            why.append(f"{b!r} is not an offscreen backend (egl, osmesa)")
            continue
        if len(tries) > 1 and (err := _probe(b)):
            why.append(name + err)
            continue
        try:
            _context(b, 16, 16).free()
        except Exception as exc:   # any failure of the GL stack: a missing library, no device
            why.append(name + _reason(f"{type(exc).__name__}: {exc}"))
            continue
        _chosen = b
        return b
    said = f"MUJOCO_GL={given}" if given else "MUJOCO_GL unset, tried " + ", ".join(tries)
    raise UsageError(f"{what}: no OpenGL for offscreen rendering (install libosmesa6 or an EGL driver; "
                     f"{said}: {'; '.join(why)})")


def _encoder():
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    return imageio_ffmpeg


def check_video(path: Path, what: str = "--video", size=SIZE, fps: float = FPS) -> Path:
    """Everything a video needs, checked before a run: an .mp4 (or .gif) name whose folder
    exists, the encoder, the frame size and rate, an offscreen GL."""
    path = Path(path)
    who = f"ramgen: {what}" if what.startswith("--") else what
    if path.suffix.lower() not in (".mp4", ".gif"):
        raise UsageError(f"{who}: {path}: the video is written as MP4 or GIF (name it FILE.mp4 or FILE.gif)")
    if path.exists() and not path.is_file():
        raise UsageError(f"{who}: {path} exists and is not a file")
    if not path.resolve().parent.is_dir():
        raise UsageError(f"{who}: {path.parent} is not a folder")
    w, h = size
    if not (16 <= w <= 4096 and 16 <= h <= 4096 and w % 2 == 0 and h % 2 == 0):
        raise UsageError(f"ramgen: --size: {w}x{h}: width and height must be even, 16 to 4096 pixels")
    if not (math.isfinite(fps) and 0 < fps <= 240):
        raise UsageError(f"ramgen: --fps: {fps:g}: must be > 0 and at most 240")
    if _encoder() is None and path.suffix.lower() == ".mp4":
        raise UsageError(f"{who}: MP4 encoding needs imageio-ffmpeg (pip install 'ramgen[video]')")
    offscreen_backend(what)
    return path


def parse_size(text: str) -> tuple[int, int]:
    """--size WxH."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"ramgen: --size: {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    return w, h


# ---------------------------------------------------------------------------------------------
# the run


@dataclass
class Run:
    """What a video shows of a run: the model, the recorded series, the caption's facts."""
    model: object             # GeneratedModel
    tool: dict                # the plant's true tool (planar chains), as in the run
    name: str                 # the scenario's name
    scheme: str
    t: np.ndarray             # (K,)
    q: np.ndarray             # (K, n)
    xd: np.ndarray            # (K, m)
    windows: list = field(default_factory=list)   # [(label, [[t0, t1], ...])] per level
    diverged_at: float | None = None

    @classmethod
    def from_result(cls, r, metrics: dict) -> "Run":
        sc = r.scenario
        return cls(sc.model, sc.tool, Path(sc.source).stem, _scheme(metrics), r.t, r.q, r.xd,
                   _windows(metrics), r.diverged_at if r.diverged else None)

    @classmethod
    def from_folder(cls, folder: Path, scenario: Path | None = None) -> "Run":
        """A results folder of ``ramgen simulate``; ``scenario``: the scenario file where the
        one metrics.json names has moved."""
        from ramgen.scenario.parse import load_scenario
        folder = Path(folder)
        where = folder / "metrics.json"
        if not folder.is_dir():
            raise UsageError(f"ramgen render: {folder}: not a folder")
        for f in ("metrics.json", "results.npz"):
            if not (folder / f).is_file():
                more = " (ramgen compare's folders hold one run per prefix: not rendered)" \
                    if (folder / f"ram_{f}").is_file() else ""
                raise UsageError(f"ramgen render: {folder}: no {f}, not a folder of ramgen simulate{more}")
        try:
            metrics = json.loads(where.read_text(encoding="utf-8"))
            src, robot = metrics["scenario"], metrics["robot"]
        except (ValueError, KeyError) as exc:
            raise UsageError(f"ramgen render: {where}: not the metrics of a run ({exc})") from None
        path = Path(scenario) if scenario else Path(src)
        if not path.is_file():
            raise UsageError(f"ramgen render: --scenario: {path} not found" if scenario else
                             f"ramgen render: {where}: scenario: {src} not found (give it with --scenario)")
        sc = load_scenario(path)
        if sc.model.name != robot:
            raise UsageError(f"ramgen render: {path}: scenario.robot: {sc.model.name!r}, the run's robot is {robot!r}")
        z = np.load(folder / "results.npz")
        t, q, xd = z["t"], z["q"], z["xd"]
        if q.shape != (len(t), sc.model.n) or xd.shape != (len(t), sc.model.m):
            raise UsageError(f"ramgen render: {folder / 'results.npz'}: q, xd do not fit {robot!r} "
                             f"({sc.model.n} joints, {sc.model.m} task rows)")
        return cls(sc.model, sc.tool, Path(src).stem, _scheme(metrics), t, q, xd, _windows(metrics),
                   metrics.get("diverged_at_s") if metrics.get("diverged") else None)


def _scheme(metrics: dict) -> str:
    s = {"ram": "RAM", "ch": "C-H"}.get(metrics.get("scheme"), str(metrics.get("scheme")))
    law = f", {metrics['law']} law" if metrics.get("scheme") == "ram" and metrics.get("law") else ""
    plant = metrics.get("plant", "builtin")
    return f"{s}{law}, {metrics.get('rate_hz', 0):g} Hz, {plant} plant"


def _windows(metrics: dict) -> list:
    """Each level's singular windows (level 2..k; level 1 with a single task)."""
    if metrics.get("levels"):
        return [(f"level {lv['level']}", lv["singular_windows"]) for lv in metrics["levels"]]
    return [("level 1", metrics.get("singular_windows") or [])]


# ---------------------------------------------------------------------------------------------
# the rendering model


def _vec(text: str | None, default=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.array(default, dtype=float)


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def render_mjcf(gm, tool: dict | None = None, size=SIZE) -> tuple[str, float]:
    """The plant's MJCF with geoms to see it by (and the capsules' radius): see the module
    docstring.  The physics elements are the plant's, untouched."""
    from ramgen.sim.mjcf import robot_mjcf
    root = ET.fromstring(robot_mjcf(gm, 1e-3, tool=tool))
    world = root.find("worldbody")
    bodies = list(world.iter("body"))
    # the arm's size: the longest chain of body offsets and sites from the base
    reach = {world: 0.0}
    parent = {c: p for p in [world, *bodies] for c in p if c.tag == "body"}
    longest = 0.0
    for b in bodies:
        reach[b] = reach[parent[b]] + float(np.linalg.norm(_vec(b.get("pos"))))
        ends = [np.linalg.norm(_vec(s.get("pos"))) for s in b if s.tag == "site"]
        longest = max(longest, reach[b] + max(ends, default=0.0))
    radius = float(0.025 * max(longest, 1e-3))
    planar = "urdf" not in gm.manifest
    for b in bodies:
        tool_body = b.get("name") == "tool"
        rgba = "0.2 0.62 0.6 1" if tool_body else "0.78 0.8 0.84 1"
        ends = [_vec(c.get("pos")) for c in b if c.tag in ("body", "site")]
        geoms = []
        for e in ends:
            if np.linalg.norm(e) > 1e-6:
                geoms.append(dict(type="capsule", fromto=_fmt([0, 0, 0, *e]),
                                  size=repr(radius * (0.6 if tool_body else 1.0)), rgba=rgba))
        for j in b.findall("joint"):
            a = _vec(j.get("axis"), (0, 0, 1))
            a = a / np.linalg.norm(a) * radius * 1.3
            geoms.append(dict(type="cylinder", fromto=_fmt([*-a, *a]), size=repr(radius * 1.35),
                              rgba="0.25 0.28 0.34 1"))
        at = list(b).index(b.find("inertial")) + 1 if b.find("inertial") is not None else 0
        for k, g in enumerate(geoms):
            b.insert(at + k, ET.Element("geom", dict(contype="0", conaffinity="0", group="1", **g)))
    w, h = size
    vis = ET.Element("visual")
    ET.SubElement(vis, "global", offwidth=str(w), offheight=str(h))
    # no shadows and no multisampling: a software GL (llvmpipe) renders a frame 5x faster
    ET.SubElement(vis, "quality", shadowsize="0", offsamples="0", numslices="16")
    ET.SubElement(vis, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5", specular="0.1 0.1 0.1")
    ET.SubElement(vis, "rgba", haze="0.15 0.2 0.25 1")
    asset = ET.Element("asset")
    ET.SubElement(asset, "texture", type="skybox", builtin="gradient", width="64", height="64",
                  rgb1="0.32 0.42 0.52", rgb2="0.05 0.06 0.08")
    ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker", width="256", height="256",
                  rgb1="0.2 0.23 0.27", rgb2="0.26 0.29 0.33")
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="8 8")
    at = list(root).index(world)
    root.insert(at, asset)
    root.insert(at, vis)
    floor_z = -3 * radius if planar else 0.0
    world.insert(0, ET.Element("geom", dict(name="floor", type="plane", size=_fmt([4 * longest, 4 * longest, 0.1]),
                                            pos=_fmt([0, 0, floor_z]), material="grid", contype="0",
                                            conaffinity="0", group="0")))
    world.insert(0, ET.Element("light", dict(pos=_fmt([0, 0, floor_z + 4 * longest]), dir="0.3 -0.3 -1",
                                             directional="true", castshadow="false", diffuse="0.6 0.6 0.6")))
    return ET.tostring(root, encoding="unicode"), radius


# ---------------------------------------------------------------------------------------------
# the renderer


def _path_task(gm):
    """(first column in x, rows of the site position, MuJoCo site name) of the first position
    task, or None."""
    from ramgen.sim.mujoco_plant import task_specs
    for t, (kind, sites, rows) in zip(gm.tasks, task_specs(gm)):
        if registry.kind(kind).mujoco_read is mujoco_position:   # a site's position (ramgen.tasks)
            return int(t["row"]), list(rows), sites[0]
    return None


def _thin(points: np.ndarray, step: float) -> np.ndarray:
    """Indices of a polyline's points at least ``step`` apart (the first and last kept)."""
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    keep, last = [0], points[0]
    for i in range(1, len(points)):
        if np.linalg.norm(points[i] - last) >= step:
            keep.append(i)
            last = points[i]
    if keep[-1] != len(points) - 1:
        keep.append(len(points) - 1)
    return np.array(keep)


class Renderer:
    """Frames of a run: ``frame(t)`` is the picture at time t (H x W x 3, uint8)."""

    def __init__(self, run: Run, size=SIZE, what: str = "--video"):
        import mujoco
        self.mj, self.run = mujoco, run
        self.width, self.height = w, h = size
        backend = offscreen_backend(what)
        xml, self.radius = render_mjcf(run.model, run.tool, size)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        ok = np.isfinite(run.q).all(axis=1)
        last = int(np.nonzero(ok)[0][-1]) + 1 if ok.any() else 0
        self.t, self.q, self.xd = run.t[:last], run.q[:last], run.xd[:last]
        if last == 0:
            raise UsageError("ramgen: the run has no finite state to render")
        self._paths()
        self._camera()
        self.ctx = _context(backend, w, h)
        self.scene = mujoco.MjvScene(self.model, maxgeom=1000 + 2 * MAX_TRACE_POINTS + 10)
        self.option = mujoco.MjvOption()
        self.option.flags[mujoco.mjtVisFlag.mjVIS_JOINT] = 0
        scale = next(s for lim, s in ((300, 50), (700, 100), (1100, 150), (math.inf, 200)) if h < lim)
        self.con = mujoco.MjrContext(self.model, scale)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.viewport = mujoco.MjrRect(0, 0, w, h)
        self._rgb = np.zeros((h, w, 3), dtype=np.uint8)

    def close(self):
        if getattr(self, "con", None) is not None:
            self.con.free()
            self.con = None
        if getattr(self, "ctx", None) is not None:
            self.ctx.free()
            self.ctx = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _pose(self, k: int):
        self.data.qpos[:] = self.q[k]
        self.mj.mj_forward(self.model, self.data)

    def _paths(self):
        """The desired and actual points of the path task along the recorded periods."""
        task = _path_task(self.run.model)
        self.path = None
        if task is None:
            return
        col, rows, site = task
        sid = self.mj.mj_name2id(self.model, self.mj.mjtObj.mjOBJ_SITE, site)
        stride = max(1, len(self.t) // (4 * MAX_TRACE_POINTS))
        idx = np.unique(np.r_[np.arange(0, len(self.t), stride), len(self.t) - 1])
        actual = np.empty((len(idx), 3))
        for i, k in enumerate(idx):
            self.data.qpos[:] = self.q[k]
            self.mj.mj_kinematics(self.model, self.data)
            actual[i] = self.data.site_xpos[sid]
        desired = actual.copy()
        desired[:, rows] = self.xd[idx][:, col:col + len(rows)]
        ok = np.isfinite(desired).all(axis=1)
        extent = float(np.ptp(np.vstack([actual, desired[ok]]), axis=0).max())   # actual: never empty
        ka = _thin(actual, max(extent / MAX_TRACE_POINTS, 0.1 * self.radius))
        # the desired path as beads at equal arc length, each with the time it is passed
        d, td = desired[ok], self.t[idx][ok]
        self.site = sid
        if len(d) == 0:
            self.path = dict(t_actual=self.t[idx][ka], actual=actual[ka], beads=np.zeros((0, 3)), t_beads=td)
            return
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(d, axis=0), axis=1))]
        gap = max(BEAD * self.radius * 3, arc[-1] / MAX_TRACE_POINTS)
        at = np.r_[np.arange(0.0, arc[-1], gap), arc[-1]] if arc[-1] > 0 else np.zeros(1)
        first = np.minimum(np.searchsorted(arc, at, side="left"), len(arc) - 1)   # the first pass
        beads = np.column_stack([np.interp(at, arc, d[:, i]) for i in range(3)]) if len(d) > 1 else d[:1]
        self.path = dict(t_actual=self.t[idx][ka], actual=actual[ka], beads=beads, t_beads=td[first])

    def _camera(self):
        """A fixed free camera that keeps the arm and the paths in view over the run."""
        mj, m, d = self.mj, self.model, self.data
        pts = []
        for k in np.unique(np.linspace(0, len(self.t) - 1, 40).astype(int)):
            self._pose(k)
            pts.append(d.xpos[1:])
            pts.append(d.site_xpos)
        if self.path is not None:
            pts += [self.path["actual"], self.path["beads"]]
        pts = np.vstack(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        cam = self.cam = mj.MjvCamera()
        cam.type = mj.mjtCamera.mjCAMERA_FREE
        if "urdf" not in self.run.model.manifest:   # the plane of motion, from above (x right, y up)
            cam.azimuth, cam.elevation = 90.0, -90.0
        else:                                       # from the front and the side, a little above
            cam.azimuth, cam.elevation = 120.0, -25.0
        az, el = math.radians(cam.azimuth), math.radians(cam.elevation)
        fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        up = np.array([-math.sin(el) * math.cos(az), -math.sin(el) * math.sin(az), math.cos(el)])
        right = np.cross(fwd, up)
        # centre the points' extent across the view; back off until every point (and a
        # capsule's width around it) lies within 90 % of the half-angles, |x| / depth <= tan,
        # between the caption (the top quarter) and the legend (the bottom eighth)
        x, y = (pts - lo) @ right, (pts - lo) @ up
        centre = lo + right * (x.min() + x.max()) / 2 + up * (y.min() + y.max()) / 2
        t_full = 0.9 * math.tan(math.radians(m.vis.global_.fovy) / 2)
        tx, top, bottom = t_full * self.width / self.height, 0.5 * t_full, -0.75 * t_full
        rel = pts - centre
        x, y, z = np.abs(rel @ right) + 2 * self.radius, np.abs(rel @ up) + 2 * self.radius, rel @ fwd
        dist = float(max(np.max(x / tx - z), np.max(y / ((top - bottom) / 2) - z), 4 * self.radius))
        for _ in range(40):
            lookat = centre - up * (top + bottom) / 2 * dist
            rel = pts - (lookat - dist * fwd)
            depth = rel @ fwd
            xn, yn = (np.abs(rel @ right) + 2 * self.radius) / depth, rel @ up / depth
            if xn.max() <= tx and (yn + 2 * self.radius / depth).max() <= top \
                    and (yn - 2 * self.radius / depth).min() >= bottom:
                break
            dist *= 1.05
        cam.lookat[:], cam.distance = lookat, dist

    def _in_window(self, t: float):
        for label, ws in self.run.windows:
            for a, b in ws:
                if a <= t < b:
                    return label, (a, b)
        return None

    def _geom(self, kind, size, pos, rgba):
        s = self.scene
        if s.ngeom >= s.maxgeom:
            return None
        g = s.geoms[s.ngeom]
        self.mj.mjv_initGeom(g, kind, np.asarray(size, float), np.asarray(pos, float), np.eye(3).ravel(),
                             np.asarray(rgba, np.float32))
        s.ngeom += 1
        return g

    def _segments(self, pts, radius, rgba_of):
        mj = self.mj
        for i in range(len(pts) - 1):
            g = self._geom(mj.mjtGeom.mjGEOM_CAPSULE, [radius, 0, 0], pts[i], rgba_of(i))
            if g is None:
                return
            mj.mjv_connector(g, mj.mjtGeom.mjGEOM_CAPSULE, radius, pts[i], pts[i + 1])

    def _traces(self, t: float):
        """The desired path's beads (dark once passed, pale ahead) and the actual path up to t."""
        p = self.path
        if p is None:
            return
        mj = self.mj
        for x, tb in zip(p["beads"], p["t_beads"]):
            self._geom(mj.mjtGeom.mjGEOM_SPHERE, [BEAD * self.radius] * 3, x, DESIRED_RGBA if tb <= t else AHEAD_RGBA)
        n = int(np.searchsorted(p["t_actual"], t, side="right"))
        pts = np.vstack([p["actual"][:n], self.data.site_xpos[self.site][None]])
        ts = np.r_[p["t_actual"][:n], t]
        self._segments(pts, LINE * self.radius,
                       lambda i: SINGULAR_RGBA if self._in_window(ts[i + 1]) else ACTUAL_RGBA)

    def _caption(self, t: float):
        mj, r = self.mj, self.run
        lines = [f"{r.name} ({r.model.name})", r.scheme, f"t = {t:.3f} s"]
        for label, ws in r.windows:
            text = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in ws[:3]) + (f" (+{len(ws) - 3})" if len(ws) > 3 else "")
            lines.append(f"singular, {label}: " + (f"{text} s" if ws else "none"))
        if r.diverged_at is not None:
            lines.append(f"diverged at {r.diverged_at:.3f} s")
        mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPLEFT, self.viewport, "\n".join(lines), "",
                       self.con)
        if (w := self._in_window(t)) is not None:
            big = mj.mjtFont.mjFONT_BIG if self.width >= 600 else mj.mjtFont.mjFONT_NORMAL
            mj.mjr_overlay(big, mj.mjtGridPos.mjGRID_TOPRIGHT, self.viewport, "singular", w[0], self.con)
        if self.path is not None:
            mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_BOTTOMLEFT, self.viewport,
                           "blue: desired path (pale: ahead)\norange: actual (red: singular)", "", self.con)

    def index(self, t: float) -> int:
        """The recorded period nearest to time t."""
        k = int(np.clip(np.searchsorted(self.t, t), 1, len(self.t) - 1)) if len(self.t) > 1 else 0
        return k - 1 if k > 0 and abs(self.t[k - 1] - t) <= abs(self.t[k] - t) else k

    def frame(self, t: float, traces: bool = True, caption: bool = True) -> np.ndarray:
        """The picture at the recorded period nearest to t (with the paths and the caption)."""
        mj = self.mj
        k = self.index(t)
        self._pose(k)
        self.ctx.make_current()
        mj.mjv_updateScene(self.model, self.data, self.option, None, self.cam, mj.mjtCatBit.mjCAT_ALL, self.scene)
        if traces:
            self._traces(float(self.t[k]))
        mj.mjr_render(self.viewport, self.scene, self.con)
        if caption:
            self._caption(float(self.t[k]))
        mj.mjr_readPixels(self._rgb, None, self.viewport, self.con)
        return np.flipud(self._rgb).copy()

    def times(self, fps: float) -> np.ndarray:
        """The frames' times: t0 + k/fps up to the last finite recorded period."""
        t0, t1 = float(self.t[0]), float(self.t[-1])
        return t0 + np.arange(int(math.floor((t1 - t0) * fps + 1e-9)) + 1) / fps


def write_video(run: Run, path: Path, fps: float = FPS, size=SIZE, what: str = "--video") -> dict:
    """Render ``run`` into ``path``, MP4 (H.264) or, for a small animation, GIF (written beside
    it, then renamed: nothing half-written); returns frames, seconds of rendering and bytes."""
    import time
    from ramgen.output import staged_file
    check_video(path, what, size, fps)
    gif = Path(path).suffix.lower() == ".gif"
    t0 = time.perf_counter()
    with Renderer(run, size, what) as rnd, staged_file(path) as tmp:
        times = rnd.times(fps)
        if gif and len(times) > MAX_GIF_FRAMES:
            raise UsageError(f"{what}: {path}: {len(times)} frames; a GIF holds at most {MAX_GIF_FRAMES} "
                             "(lower --fps, or write MP4)")
        if gif:
            _gif(tmp, [rnd.frame(float(t)) for t in times], fps)
        else:
            writer = _encoder().write_frames(str(tmp), size, fps=fps, codec="libx264", quality=7,
                                             macro_block_size=2, ffmpeg_log_level="error",
                                             output_params=["-movflags", "+faststart"])
            writer.send(None)
            try:
                for t in times:
                    writer.send(rnd.frame(float(t)))
            finally:
                writer.close()
    return {"frames": len(times), "seconds": time.perf_counter() - t0, "bytes": Path(path).stat().st_size}


def _gif(path: Path, frames: list, fps: float):
    """An endless GIF of the frames on one palette of 128 colours (from every tenth frame and
    the paths' colours), undithered: the still background then compresses well."""
    from PIL import Image
    w = frames[0].shape[1]
    shades = np.linspace(0.4, 1.0, w)[:, None]   # the paths' colours, lit and in shade, kept apart
    swatch = np.vstack([np.repeat((255 * shades * np.array(c[:3]))[None], 8, axis=0)
                        for c in (DESIRED_RGBA, AHEAD_RGBA, ACTUAL_RGBA, SINGULAR_RGBA)]).astype(np.uint8)
    palette = Image.fromarray(np.vstack(frames[::10] + [swatch] * 4)).quantize(colors=128,
                                                                              method=Image.Quantize.MEDIANCUT)
    ims = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    ims[0].save(path, format="GIF", save_all=True, append_images=ims[1:], duration=round(1000 / fps), loop=0)


def read_video(path: Path) -> tuple[dict, list[np.ndarray]]:
    """The metadata and frames of an MP4 file (decoded by the same ffmpeg)."""
    enc = _encoder()
    gen = enc.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    return meta, [np.frombuffer(f, dtype=np.uint8).reshape(h, w, 3) for f in gen]

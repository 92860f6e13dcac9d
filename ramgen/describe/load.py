"""One entry point for robot files: ``load_robot(path)`` reads a robot TOML file and returns the
frozen description, planar (:class:`ramgen.describe.planar.Robot`) or spatial, from a URDF
(:class:`ramgen.describe.urdf.SpatialRobot`)."""
from __future__ import annotations

import hashlib
import tomllib
from pathlib import Path

from ramgen.describe.planar import Robot, robot_from_dict
from ramgen.describe.urdf import robot_from_urdf_dict
from ramgen.errors import DescriptionError


def load_robot(path: str | Path) -> Robot:
    """Read and validate a robot TOML file."""
    path = Path(path)
    src = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DescriptionError(src, "<file>", f"cannot read ({exc.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DescriptionError(src, "<toml>", f"not valid TOML ({exc})") from None
    head = data.get("robot")
    if isinstance(head, dict) and "urdf" in head:  # a spatial arm described by a URDF
        return robot_from_urdf_dict(data, path, src, hashlib.sha256(raw).hexdigest())
    return robot_from_dict(data, src, hashlib.sha256(raw).hexdigest())

"""Where ramgen finds its data: generated models, scenarios, robots and templates.

An installed wheel carries them under ``ramgen/data/``; a checkout (editable install)
reads them from the repository root.  ``RAMGEN_GENERATED`` (or ``--generated DIR``)
points the runtime at another folder of generated models.
"""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent


def _data_root() -> Path:
    shipped = PACKAGE / "data"
    return shipped if (shipped / "generated").is_dir() else PACKAGE.parent


DATA = _data_root()
SCENARIOS = DATA / "scenarios"
ROBOTS = DATA / "robots"
TEMPLATES = DATA / "templates"
_OVERRIDE: list[Path] = []


def set_generated(folder: Path | None):
    """Use ``folder`` for generated models in this process (``--generated DIR``)."""
    _OVERRIDE[:] = [Path(folder)] if folder is not None else []


def generated_dir() -> Path:
    """The folder of generated models: --generated, else $RAMGEN_GENERATED, else the shipped one."""
    if _OVERRIDE:
        return _OVERRIDE[0]
    env = os.environ.get("RAMGEN_GENERATED")
    return Path(env) if env else DATA / "generated"

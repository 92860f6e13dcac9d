"""Provenance of generated files: the generator's source hash over its real import closure.

The generated sources name only their robot file's hash and the ramgen version (so a change
of the generator that does not change a file's text leaves the file alone); the generator's
own hash lives in ``manifest.json``.  It is computed, not listed: every ``ramgen`` module
that generation imports, found by walking the import statements (module level and inside
functions) from ``ramgen.derive.generate``, plus the templates.  Each file enters the hash
under its module name (``ramgen.control.laws``), the same in a checkout and installed.
"""
from __future__ import annotations

import ast
import hashlib
from pathlib import Path

from ramgen.paths import PACKAGE, TEMPLATES

DERIVE = Path(__file__).resolve().parent
ENTRY = "ramgen.derive.generate"


def module_file(name: str) -> Path | None:
    """The source file of a ramgen module (``ramgen.derive.*`` is the folder derive/), or
    None for a name that is not a module of the project (an attribute, a third party)."""
    parts = name.split(".")
    if parts[0] != "ramgen":
        return None
    base = DERIVE if parts[1:2] == ["derive"] else PACKAGE
    rest = parts[2:] if parts[1:2] == ["derive"] else parts[1:]
    p = base.joinpath(*rest)
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return None


def _imports(name: str, path: Path) -> set[str]:
    """Project modules named by ``path``'s import statements (relative ones resolved)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")
                up = up[:len(up) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)   # `from pkg import module`
    mods = set()
    for m in out:
        parts = m.split(".")
        for k in range(1, len(parts) + 1):   # a module's packages run their __init__ too
            if module_file(".".join(parts[:k])) is not None:
                mods.add(".".join(parts[:k]))
    return mods


def import_closure(entry: str = ENTRY) -> dict[str, Path]:
    """Every project module that importing ``entry`` (and running it) may import."""
    seen: dict[str, Path] = {}
    todo = [entry]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = module_file(name)
        if path is None:
            continue
        seen[name] = path
        todo.extend(sorted(_imports(name, path) - set(seen)))
    return dict(sorted(seen.items()))


def generator_hash() -> str:
    """sha256 over the generator's import closure and the templates, in sorted name order."""
    h = hashlib.sha256()
    files = [(name, p) for name, p in import_closure().items()]
    files += [(f"templates/{p.name}", p) for p in sorted(TEMPLATES.glob("*.jinja"))]
    for name, p in sorted(files):
        h.update(name.encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()

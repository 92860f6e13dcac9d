"""The test tiers of tests/conftest.py name tests that exist: a renamed test would otherwise
drop out of `make test-fast` (or out of the heaviest-first order) without a word."""
from __future__ import annotations

import ast
from pathlib import Path

import conftest

TESTS = Path(__file__).resolve().parent


def functions_by_module() -> dict[str, set[str]]:
    """Every test module's test function names, its own and those it imports (module stem -> names)."""
    out = {}
    for p in sorted(TESTS.glob("test_*.py")):
        tree = ast.parse(p.read_text())
        names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        names |= {a.asname or a.name for n in tree.body if isinstance(n, ast.ImportFrom) for a in n.names}
        out[p.stem] = {n for n in names if n.startswith("test_")}
    return out


def test_fast_tier_names_exist():
    have = functions_by_module()
    assert conftest.FAST_MODULES <= set(have), conftest.FAST_MODULES - set(have)
    for mod, names in conftest.FAST_TESTS.items():
        assert mod in have and mod not in conftest.FAST_MODULES, mod
        assert names <= have[mod], (mod, names - have[mod])


def test_heaviest_first_names_exist():
    have = functions_by_module()
    assert conftest.GROUP_WHOLE_MODULE <= set(have)
    for entry in conftest.HEAVY_FIRST:
        file, _, name = entry.partition("::")
        assert file.endswith(".py") and file[:-3] in have, entry
        assert not name or name in have[file[:-3]], entry

"""The house in layers: ramgen's packages import only downward, with no circle of imports,
and the runtime never imports the generator (ramgen.derive).

The graph is read from the sources (every import statement, module level and inside
functions, relative ones resolved), so a lazy import inside a function counts like any.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Lowest first: a module may import its own layer and the layers before it.
LAYERS = [
    ("foundation", ("ramgen", "ramgen.errors", "ramgen.paths", "ramgen.output")),
    ("tasks", ("ramgen.tasks",)),
    ("describe", ("ramgen.describe",)),
    ("model", ("ramgen.model",)),
    ("control", ("ramgen.control",)),
    ("scenario", ("ramgen.scenario",)),
    ("sim", ("ramgen.sim",)),
    ("report", ("ramgen.report",)),
    ("sweep", ("ramgen.sweep",)),
    ("cli", ("ramgen.cli", "ramgen.__main__")),
    ("generator", ("ramgen.derive",)),
]
RUNTIME_LAYERS = {name for name, _ in LAYERS} - {"generator"}


def module_files() -> dict[str, Path]:
    out = {}
    for base, pkg in ((ROOT / "ramgen", "ramgen"), (ROOT / "derive", "ramgen.derive")):
        for p in sorted(base.rglob("*.py")):
            if "data" in p.relative_to(base).parts:
                continue
            rel = p.relative_to(base).with_suffix("").parts
            name = ".".join((pkg,) + rel)
            out[name.removesuffix(".__init__")] = p
    return out


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    out = set()
    for m in names:   # the deepest project module a name refers to
        parts = m.split(".")
        for k in range(len(parts), 0, -1):
            if ".".join(parts[:k]) in known:
                out.add(".".join(parts[:k]))
                break
    out.discard(name)
    return out


def layer_of(name: str) -> int:
    best = None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if name == p or name.startswith(p + "."):
                if best is None or len(p) > best[1]:
                    best = (i, len(p))
    assert best is not None, f"{name} is in no layer: add it to LAYERS"
    return best[0]


GRAPH = {n: imports(n, p, set(module_files())) for n, p in module_files().items()}


def test_every_module_is_in_a_layer():
    assert len(GRAPH) > 40
    for name in GRAPH:
        layer_of(name)


def test_imports_go_only_downward():
    bad = [f"{a} ({LAYERS[layer_of(a)][0]}) imports {b} ({LAYERS[layer_of(b)][0]})"
           for a, deps in sorted(GRAPH.items()) for b in sorted(deps)
           if layer_of(b) > layer_of(a) and not (a == "ramgen" or b == "ramgen")]
    assert not bad, "\n".join(bad)


def test_runtime_never_imports_the_generator():
    bad = [f"{a} imports {b}" for a, deps in sorted(GRAPH.items())
           if LAYERS[layer_of(a)][0] in RUNTIME_LAYERS for b in sorted(deps) if b.startswith("ramgen.derive")]
    assert not bad, "\n".join(bad)


def _cycles(graph: dict) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    # a module importing its own package counts too: a circle when the package's __init__
    # imports the module back (ramgen.tasks lists its kinds)
    assert _cycles(GRAPH) == []


@pytest.mark.parametrize("graph, expected", [
    ({"a": {"b"}, "b": {"a"}}, [["a", "b"]]),
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}, [["a", "b", "c"]]),
    ({"a": {"b"}, "b": set()}, []),
])
def test_the_cycle_finder_finds_cycles(graph, expected):
    assert _cycles(graph) == expected


def test_the_graph_sees_lazy_and_relative_imports():
    # ramgen.cli imports the simulation inside a function; derive/generate imports .emit
    assert "ramgen.sim.run" in GRAPH["ramgen.cli"]
    assert "ramgen.derive.emit" in GRAPH["ramgen.derive.generate"]

"""Bounded time: every loop of the generated C has a bound fixed at compile time.

The step is straight-line code and loops of literal trip counts: no ``while``, ``do`` or
``goto``, no recursion (tests/test_usability.py walks the call graph), and every ``for``
compares its counter with an integer literal, with the counter of an enclosing loop that is
itself bounded so, or with a parameter that every call of its function passes as a literal
(the finite tests' lengths, ramgen_dot's n).  The priority resolution's eigenproblems are
cyclic Jacobi at a fixed number of sweeps per size (ramgen.control.priority.JACOBI_SWEEPS,
unrolled: no loop at all in C), checked against numpy.linalg.eigh at exactly that count on
random, repeated, zero, scalar, graded and clustered spectra (tests/test_priority.py)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from ramgen.control.priority import JACOBI_SWEEPS, MAX_LEVEL_ROWS

ROOT = Path(__file__).resolve().parent.parent
# the controllers and the model functions they call; the plant and the simulation drivers loop
# over the substeps and periods their caller asks for (a simulation, not the control step)
SOURCES = sorted(p for p in (ROOT / "generated").glob("*/*.c") if not p.stem.endswith(("_plant", "_sim")))


def test_the_plant_and_the_drivers_loop_only_on_their_arguments():
    """What the controller sources exclude: the plant's substeps, the drivers' periods and
    latency line, each a bound the caller passes (checked by the functions: substeps >= 1,
    0 <= latency <= the line's length)."""
    for p in sorted((ROOT / "generated").glob("*/*_plant.c")) + sorted((ROOT / "generated").glob("*/*_sim.c")):
        counters = {re.search(r"for \((.*)\)", b).group(1) for b in unbounded_loops(p.read_text())}
        assert counters <= {"k = 0; k < substeps; ++k", "i = 0; i < tail; ++i", "k = 0; k < periods; ++k",
                            "i = 0; i + 1 < tail; ++i"}, (p.name, counters)

FUNC = re.compile(r"^(?:static\s+)?(?:inline\s+)?(?:RAMGEN_NOINLINE\s+)?[A-Za-z_][\w \*]*?\b(\w+)\(([^)]*)\)\s*\{",
                  re.M)
FOR = re.compile(r"\bfor \(([^;]*);([^;]*);([^)]*)\)")
LIT = re.compile(r"^\d+$")


def _functions(text: str) -> list[tuple[str, list[str], int, int]]:
    """(name, parameter names, body start, body end) of every function definition (the
    generated C closes each at column 0)."""
    out = []
    for m in FUNC.finditer(text):
        end = text.find("\n}", m.end())
        params = [re.split(r"[\s\*]+", p.strip())[-1] for p in m.group(2).split(",") if p.strip() not in ("", "void")]
        out.append((m.group(1), params, m.end(), end))
    return out


def _call_args(text: str, name: str) -> list[list[str]]:
    """The argument lists of every call of name (not its definition)."""
    calls = []
    for m in re.finditer(rf"\b{name}\(", text):
        line = text[text.rfind("\n", 0, m.start()) + 1:m.start()]
        if re.match(r"^(?:static\s+)?(?:inline\s+)?(?:RAMGEN_NOINLINE\s+)?[A-Za-z_][\w \*]*$", line) and \
                not re.search(r"[=(,]", line):
            continue                       # the definition (or a prototype)
        depth, args, cur, i = 0, [], "", m.end()
        while True:
            ch = text[i]
            if ch == "(":
                depth += 1
            elif ch == ")":
                if depth == 0:
                    break
                depth -= 1
            if ch == "," and depth == 0:
                args.append(cur.strip())
                cur = ""
            else:
                cur += ch
            i += 1
        args.append(cur.strip())
        calls.append(args)
    return calls


def _bound(cond: str) -> tuple[str, str]:
    """(counter, bound) of a loop condition ``i < B``, ``i <= B`` or ``i + 4 <= B``."""
    m = re.fullmatch(r"\s*(\w+)(?:\s*\+\s*\d+)?\s*<=?\s*(\w+)\s*", cond)
    assert m, f"a loop condition of another form: {cond!r}"
    return m.group(1), m.group(2)


def unbounded_loops(text: str) -> list[str]:
    """Every loop of the C text whose trip count is not fixed at compile time (empty: none)."""
    bad = [f"{kw}" for kw in ("while", "goto") if re.search(rf"\b{kw}\b", text)]
    bad += ["do" for _ in re.finditer(r"\bdo\s*\{", text)]
    funcs = _functions(text)
    literal_params: dict[tuple[str, int], bool] = {}
    for name, params, start, end in funcs:
        body = text[start:end]
        open_loops: list[tuple[int, int, str]] = []      # (start, end, counter) of loops bounded by a literal
        for m in FOR.finditer(body):
            counter, bound = _bound(m.group(2))
            if LIT.match(bound):
                ok = True
            elif any(a <= m.start() < b and c == bound for a, b, c in open_loops):
                ok = True                  # an enclosing loop's counter, itself bounded
            elif bound in params:
                k = params.index(bound)
                key = (name, k)
                if key not in literal_params:
                    calls = _call_args(text, name)
                    literal_params[key] = bool(calls) and all(len(c) > k and LIT.match(c[k]) for c in calls)
                ok = literal_params[key]
            else:
                ok = False
            if not ok:
                bad.append(f"{name}: for ({m.group(1)};{m.group(2)};{m.group(3)})")
            else:
                depth, i = 0, m.end()   # the loop's extent: its statement or its braces
                while i < len(body):
                    if body[i] == "{":
                        depth += 1
                    elif body[i] == "}":
                        depth -= 1
                        if depth == 0:
                            break
                    elif body[i] == ";" and depth == 0:
                        break
                    i += 1
                open_loops.append((m.start(), i, counter))
    return bad


@pytest.mark.parametrize("src", SOURCES, ids=lambda p: p.name)
def test_every_loop_of_the_generated_c_has_a_literal_bound(src):
    assert unbounded_loops(src.read_text()) == []


def test_the_checker_sees_a_loop_without_a_bound():
    """The checker itself: a loop on a runtime value, a while and a parameter passed a
    variable are found; the shapes the generator writes pass."""
    good = ("static int f(const double *v, int k) {\n  int i;\n  for (i = 0; i + 4 <= k; i += 4) ;\n"
            "  for (; i < k; ++i) ;\n  return 0;\n}\n"
            "int g(double *x) {\n  int r, c;\n  for (r = 0; r < 3; ++r) {\n    for (c = 0; c < r; ++c) x[c] = 0;\n  }\n"
            "  return f(x, 12);\n}\n")
    assert unbounded_loops(good) == []
    assert unbounded_loops(good.replace("f(x, 12)", "f(x, (int)x[0])")) != []
    assert unbounded_loops(good.replace("r < 3", "r < (int)x[1]").replace("(r = 0; r < (int)x[1]", "(r = 0; r < n")) != []
    assert unbounded_loops(good + "int h(double *x) {\n  while (x[0] > 0) x[0] -= 1;\n  return 0;\n}\n") != []


def test_the_eigen_routine_is_unrolled_at_its_fixed_sweeps():
    """Every level size the resolution serves has a sweep count; the C has no loop for it (the
    step's loops are the kernels' literal ones, checked above)."""
    assert sorted(JACOBI_SWEEPS) == list(range(1, MAX_LEVEL_ROWS + 1))
    assert all(isinstance(v, int) and 0 <= v <= 16 for v in JACOBI_SWEEPS.values())

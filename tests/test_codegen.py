"""The generated C99 sources are code: they compile cleanly and agree with the CasADi Functions.

Each robot's ``generated/<robot>/<robot>_model.c`` is compiled once per session with
``gcc -std=c99 -Wall -Wextra -Werror -pedantic -O2 -fPIC -shared`` and loaded with ctypes.
Every entry point ``int <robot>_<quantity>(const double *in..., double *out...)`` is then
compared with ``gmodel.f(quantity)`` on random inputs; its NaN/Inf guard, the exported
true-parameter arrays and the provenance block of the header are checked too.  An optional
AddressSanitizer/UBSan run drives every function from a small C program.
"""
from __future__ import annotations

import ctypes
import hashlib
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import jinja2
import numpy as np
import pytest
import sympy

import ramgen
from ramgen.derive import emit
from ramgen.derive.provenance import generator_hash

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"
CC = shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-fPIC", "-shared"]
N_SAMPLES = 1000
RTOL = 1e-12
OK, ERR_NONFINITE = 0, 1  # <PREFIX>_OK, <PREFIX>_ERR_NONFINITE in the header

pytestmark = pytest.mark.skipif(CC is None, reason="gcc not found")

MAX_REL_ERR: dict[str, dict[str, float]] = {}


# --------------------------------------------------------------------------- helpers

def _size(a: dict) -> int:
    return int(a["rows"]) * int(a["cols"])


def _functions(gmodel) -> list[dict]:
    return gmodel.manifest["functions"]


def random_inputs(gmodel, fn: dict, rng: np.random.Generator, k: int) -> list[np.ndarray]:
    """k random inputs for each argument of ``fn``: arrays of shape (k, rows*cols), column-major.

    Parameter vectors are the description's true values under a common random scale (and a
    1 % jitter), so that M(q) stays positive definite and the forward dynamics well posed.
    """
    true = {"theta_d": gmodel.theta_d, "theta_k": gmodel.theta_k, "theta_kb": gmodel.theta_kb}
    out = []
    for a in fn["inputs"]:
        size = _size(a)
        if a["name"] in true:
            base = true[a["name"]]
            assert base.shape == (size,), (fn["name"], a["name"])
            scale = rng.uniform(0.5, 2.0, (k, 1)) * (1.0 + 0.01 * rng.standard_normal((k, size)))
            x = base[None, :] * scale
        elif a["name"] == "q":
            x = rng.uniform(-math.pi, math.pi, (k, size))
        else:
            x = rng.uniform(-2.0, 2.0, (k, size))
        out.append(np.ascontiguousarray(x, dtype=float))
    return out


def casadi_batch(f: ca.Function, fn: dict, inputs: list[np.ndarray]) -> list[np.ndarray]:
    """Evaluate ``f`` on every sample at once (``f.map``); results as (k, rows*cols), column-major."""
    k = inputs[0].shape[0]
    args = []
    for a, x in zip(fn["inputs"], inputs):
        r, c = int(a["rows"]), int(a["cols"])
        # sample i, column j of the r x c input is column i*c + j of the mapped argument
        args.append(ca.DM(x.reshape(k * c, r).T))
    res = f.map(k).call(args)
    outs = []
    for o, y in zip(fn["outputs"], res):
        r, c = int(o["rows"]), int(o["cols"])
        y = np.asarray(ca.DM(y), dtype=float).reshape(r, k * c)
        outs.append(np.ascontiguousarray(y.T.reshape(k, r * c)))
    return outs


class CModel:
    """ctypes view of one compiled ``<robot>_model.c``."""

    def __init__(self, lib: ctypes.CDLL, gmodel):
        self.lib = lib
        self.prefix = gmodel.manifest["prefix"]
        self.fns = {}
        for fn in _functions(gmodel):
            cfn = getattr(lib, f"{self.prefix}_{fn['quantity']}")
            cfn.restype = ctypes.c_int
            cfn.argtypes = [ctypes.c_void_p] * (len(fn["inputs"]) + len(fn["outputs"]))
            self.fns[fn["quantity"]] = cfn

    def call(self, fn: dict, inputs: list[np.ndarray], fill: float = np.nan):
        """Call the entry point on each row of ``inputs``; returns (statuses, outputs)."""
        k = inputs[0].shape[0]
        outs = [np.full((k, _size(o)), fill) for o in fn["outputs"]]
        arrays = [np.ascontiguousarray(x, dtype=float) for x in inputs] + outs
        bases = [a.ctypes.data for a in arrays]
        strides = [a.strides[0] for a in arrays]
        cfn = self.fns[fn["quantity"]]
        status = np.empty(k, dtype=int)
        for i in range(k):
            status[i] = cfn(*[b + i * s for b, s in zip(bases, strides)])
        return status, outs


def compile_shared(src: Path, out: Path, extra=()) -> subprocess.CompletedProcess:
    cmd = [CC, *CFLAGS, *extra, "-o", str(out), str(src), "-lm"]
    return subprocess.run(cmd, capture_output=True, text=True)


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="session")
def c_lib(robot_name, tmp_path_factory):
    """The robot's generated C, compiled once (strict warnings as errors) and loaded."""
    src = GENERATED / robot_name / f"{robot_name}_model.c"
    out = tmp_path_factory.mktemp(f"c_{robot_name}") / f"lib{robot_name}_model.so"
    proc = compile_shared(src, out)
    assert proc.returncode == 0, f"gcc failed on {src}:\n{proc.stderr}"
    assert proc.stderr.strip() == "", f"gcc printed diagnostics for {src}:\n{proc.stderr}"
    return ctypes.CDLL(str(out))


@pytest.fixture(scope="session")
def cmodel(c_lib, gmodel):
    return CModel(c_lib, gmodel)


# --------------------------------------------------------------------------- tests

def test_header_is_self_contained_and_guarded(robot_name, tmp_path):
    """The header compiles on its own, twice (include guard), as C99 and as C++."""
    folder = GENERATED / robot_name
    tu = tmp_path / "tu.c"
    tu.write_text(f'#include "{robot_name}_model.h"\n#include "{robot_name}_model.h"\n'
                  "int main(void) { return 0; }\n")
    proc = subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic",
                           "-fsyntax-only", "-I", str(folder), str(tu)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    cxx = shutil.which("g++")
    if cxx:
        tucc = tmp_path / "tu.cc"
        tucc.write_text(tu.read_text())
        proc = subprocess.run([cxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic",
                               "-fsyntax-only", "-I", str(folder), str(tucc)],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr


def test_header_prototypes_match_manifest(gmodel, robot_name):
    """The ctypes calling convention used below is the one the header declares."""
    header = (GENERATED / robot_name / f"{robot_name}_model.h").read_text()
    prefix = gmodel.manifest["prefix"]
    assert prefix == robot_name
    for fn in _functions(gmodel):
        params = [f"const double *{a['name']}" for a in fn["inputs"]]
        params += [f"double *{o['name']}" for o in fn["outputs"]]
        proto = f"int {prefix}_{fn['quantity']}({', '.join(params)});"
        assert proto in header, proto
    P = prefix.upper()
    for macro, value in ((f"{P}_OK", OK), (f"{P}_ERR_NONFINITE", ERR_NONFINITE),
                         (f"{P}_N", gmodel.n), (f"{P}_M", gmodel.m)):
        assert re.search(rf"^#define {macro} {value}\b", header, re.M), macro


def test_every_manifest_function_is_exported(cmodel, gmodel):
    files = set(gmodel.manifest["files"])
    for fn in _functions(gmodel):
        assert fn["quantity"] in cmodel.fns
        assert fn["file"] in files
        f = gmodel.f(fn["quantity"])
        assert f.n_in() == len(fn["inputs"]) and f.n_out() == len(fn["outputs"])
        for i, a in enumerate(fn["inputs"]):
            assert f.name_in(i) == a["name"] and f.size_in(i) == (a["rows"], a["cols"])
        for i, o in enumerate(fn["outputs"]):
            assert f.name_out(i) == o["name"] and f.size_out(i) == (o["rows"], o["cols"])


def test_true_parameter_arrays(c_lib, gmodel):
    prefix = gmodel.manifest["prefix"]
    for cname, vec in (("theta_d_true", "theta_d"), ("theta_k_true", "theta_k"),
                       ("theta_kb_true", "kin_base")):
        ref = gmodel.true(vec)
        arr = (ctypes.c_double * len(ref)).in_dll(c_lib, f"{prefix}_{cname}")
        np.testing.assert_array_equal(np.array(arr[:]), ref, err_msg=cname)  # repr() round-trips


def test_c_matches_casadi(cmodel, gmodel, robot_name):
    """Every function, 1000 random inputs: status OK and C == CasADi to 1e-12 relative."""
    rng = np.random.default_rng(sum(map(ord, robot_name)) + 20261212)
    errors = {}
    for fn in _functions(gmodel):
        inputs = random_inputs(gmodel, fn, rng, N_SAMPLES)
        status, c_out = cmodel.call(fn, inputs)
        ref = casadi_batch(gmodel.f(fn["quantity"]), fn, inputs)
        assert np.all(status == OK), (fn["name"], np.unique(status))
        worst = 0.0
        for o, c, r in zip(fn["outputs"], c_out, ref):
            assert np.all(np.isfinite(r)), f"{fn['name']}.{o['name']}: non-finite reference"
            assert np.all(np.isfinite(c)), f"{fn['name']}.{o['name']}: output not (fully) written"
            rel = np.max(np.abs(c - r), axis=1) / np.maximum(1.0, np.max(np.abs(r), axis=1))
            worst = max(worst, float(rel.max()))
        errors[fn["quantity"]] = worst
    MAX_REL_ERR[robot_name] = errors
    worst_q = max(errors, key=errors.get)
    print(f"\n{robot_name}: max rel. error C vs CasADi {errors[worst_q]:.3g} ({worst_q}); "
          + ", ".join(f"{q} {e:.2g}" for q, e in errors.items()))
    bad = {q: e for q, e in errors.items() if not e <= RTOL}
    assert not bad, f"C vs CasADi relative error above {RTOL}: {bad}"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_nonfinite_input_rejected(cmodel, gmodel, robot_name, bad):
    """A NaN or an infinity in any input: status ERR_NONFINITE and every output zeroed."""
    rng = np.random.default_rng(7 + sum(map(ord, robot_name)))
    for fn in _functions(gmodel):
        good = random_inputs(gmodel, fn, rng, 1)
        for j, a in enumerate(fn["inputs"]):
            for pos in sorted({0, _size(a) - 1, int(rng.integers(_size(a)))}):
                inputs = [x.copy() for x in good]
                inputs[j][0, pos] = bad
                status, outs = cmodel.call(fn, inputs, fill=12345.0)
                where = f"{fn['name']}: {a['name']}[{pos}] = {bad}"
                assert status[0] == ERR_NONFINITE, where
                for o, y in zip(fn["outputs"], outs):
                    assert np.all(y == 0.0), f"{where}: output {o['name']} not zeroed"
        # no state: the same function still works on good inputs afterwards
        status, outs = cmodel.call(fn, good)
        assert status[0] == OK
        ref = casadi_batch(gmodel.f(fn["quantity"]), fn, good)
        for y, r in zip(outs, ref):
            assert np.max(np.abs(y - r)) <= RTOL * max(1.0, np.max(np.abs(r)))


# --------------------------------------------------------------------------- provenance

def _provenance(text: str) -> str:
    assert text.startswith("/*\n"), text[:80]
    end = text.index("\n */\n")
    return text[: end + 4]


DATE_LIKE = re.compile(
    r"\b(19|20)\d\d[-/.](0?[1-9]|1[0-2])[-/.]\d\d?\b"        # 2026-12-12, 2026/1/2
    r"|\b\d\d?[-/.](0?[1-9]|1[0-2])[-/.](19|20)\d\d\b"       # 12.12.2026
    r"|\b\d\d?:\d\d(:\d\d)?\b"                               # 09:42, 09:42:17
    r"|\b(Monday|Tuesday|Wednesday|Thursday|Friday|Saturday|Sunday"
    r"|Mon|Tue|Wed|Thu|Fri|Sat|Sun)\b,? \d"                     # Fri, 12
    r"|\b(January|February|March|April|June|July|August|September|October|November|December"
    r"|Jan|Feb|Mar|Apr|May|Jun|Jul|Aug|Sep|Oct|Nov|Dec)\b\.? \d"  # Dec 12
    r"|\btimestamp\b|\bgenerated (on|at)\b", re.I)


@pytest.mark.parametrize("kind", ["h", "c"])
def test_provenance_block(gmodel, robot_name, kind):
    path = GENERATED / robot_name / f"{robot_name}_model.{kind}"
    text = path.read_text()
    block = _provenance(text)
    robot_file = ROOT / "robots" / f"{robot_name}.toml"
    sha = hashlib.sha256(robot_file.read_bytes()).hexdigest()
    lines = block.splitlines()
    assert lines[1] == f" * {path.name}: model functions, C99" + (" API" if kind == "h" else "")
    assert f"Generated by {emit.GENERATOR} from robots/{robot_name}.toml" in block
    assert f"with the template templates/model.{kind}.jinja." in block
    assert "DO NOT EDIT" in block
    m = re.search(r"Input hash \(robot file\): sha256 ([0-9a-f]{64})$", block, re.M)
    assert m, block
    assert m.group(1) == sha == gmodel.manifest["robot_hash"]
    assert f" * ramgen {ramgen.__version__}; the generator's source hash is in manifest.json" in lines
    assert "Generator hash" not in block      # the generator's hash lives in the manifest only
    assert gmodel.manifest["version"] == ramgen.__version__
    assert gmodel.manifest["generator_hash"] == generator_hash(), "generated/ is stale: run `make generate`"
    tools = f" * Tools: casadi {ca.__version__}, jinja2 {jinja2.__version__}, sympy {sympy.__version__}"
    assert tools in lines
    assert gmodel.manifest["tools"] == {"casadi": ca.__version__, "jinja2": jinja2.__version__,
                                        "sympy": sympy.__version__}


@pytest.mark.parametrize("name", ["model.h", "model.c", "manifest.json"])
def test_no_timestamp(robot_name, name):
    fname = "manifest.json" if name == "manifest.json" else f"{robot_name}_{name}"
    text = (GENERATED / robot_name / fname).read_text()
    m = DATE_LIKE.search(text)
    assert m is None, f"{fname}: date-like string {m.group(0)!r} near {text[max(0, m.start() - 60):m.end() + 20]!r}"


def test_date_pattern_sanity():
    for s in ("2026-12-12", "12.12.2026", "09:42:17", "Dec 12 2026", "Fri, 12", "timestamp"):
        assert DATE_LIKE.search(s), s
    for s in ("0.4132050808", "1996", "sha256 69ba382ede41fcb1", "a ? b : c", "x[3 x 21]",
              "viscous friction [N m s/rad]", "marked 2 times", "decay 3"):
        assert not DATE_LIKE.search(s), s


# --------------------------------------------------------------------------- sanitizers

# -O0: every load and store stays in the program, so instrumented (nothing the optimizer folds away
# escapes the check), and the Panda's model compiles ten times faster than at -O1 with -g, where
# gcc's variable tracking of the long kernels dominates (260 s against 25 s, measured side by side)
SAN_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O0", "-g",
             "-fno-omit-frame-pointer", "-fsanitize=address,undefined",
             "-fno-sanitize-recover=all"]
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=0:halt_on_error=1:abort_on_error=0:exitcode=86",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1:exitcode=87"}
SAN_SAMPLES = 3


@pytest.fixture(scope="session")
def sanitizer_ok(tmp_path_factory):
    """Whether gcc can build and run an ASan+UBSan program here; skip otherwise."""
    d = tmp_path_factory.mktemp("san_probe")
    (d / "p.c").write_text("#include <stdlib.h>\nint main(void) { int *p = malloc(4);"
                           " p[0] = 0; free(p); return 0; }\n")
    env = dict(os.environ, **SAN_ENV)
    try:
        b = subprocess.run([CC, *SAN_FLAGS, "-o", str(d / "p"), str(d / "p.c")],
                           capture_output=True, text=True, timeout=60)
        if b.returncode != 0:
            pytest.skip(f"sanitizer runtime unavailable: {b.stderr.strip()[:200]}")
        r = subprocess.run([str(d / "p")], capture_output=True, text=True, env=env, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"sanitizer runtime unavailable: {exc}")
    if r.returncode != 0:
        pytest.skip(f"sanitized programs do not run here: {r.stderr.strip()[:200]}")
    return True


def _c_array(name: str, values) -> str:
    body = ", ".join(repr(float(v)) for v in values)
    return f"static const double {name}[{len(values)}] = {{{body}}};"


def sanitizer_driver(gmodel, rng) -> tuple[str, dict]:
    """A C program calling every function on exact-size heap buffers; prints every output."""
    prefix = gmodel.manifest["prefix"]
    P = prefix.upper()
    decls, body, samples = [], [], {}
    for fn in _functions(gmodel):
        q = fn["quantity"]
        inputs = random_inputs(gmodel, fn, rng, SAN_SAMPLES)
        samples[q] = inputs
        for s in range(SAN_SAMPLES):
            for a, x in zip(fn["inputs"], inputs):
                decls.append(_c_array(f"in_{q}_{a['name']}_{s}", x[s]))
        ins = [f"i_{a['name']}" for a in fn["inputs"]]
        outs = [f"o_{o['name']}" for o in fn["outputs"]]
        body.append("  {")
        for a, v in zip(fn["inputs"], ins):
            body.append(f"    double *{v} = (double *)xmalloc({_size(a)});")
        for o, v in zip(fn["outputs"], outs):
            body.append(f"    double *{v} = (double *)xmalloc({_size(o)});")
        for s in range(SAN_SAMPLES):
            for a, v in zip(fn["inputs"], ins):
                body.append(f"    memcpy({v}, in_{q}_{a['name']}_{s}, sizeof in_{q}_{a['name']}_{s});")
            body.append(f"    st = {prefix}_{q}({', '.join(ins + outs)});")
            body.append(f"    if (st != {P}_OK) {{ printf(\"status {q} %d\\n\", st); bad = 1; }}")
            for o, v in zip(fn["outputs"], outs):
                body.append(f"    dump(\"{q} {s} {o['name']}\", {v}, {_size(o)});")
        # a NaN in the first input: rejected, outputs zeroed
        body.append(f"    {ins[0]}[0] = NAN;")
        body.append(f"    st = {prefix}_{q}({', '.join(ins + outs)});")
        body.append(f"    if (st != {P}_ERR_NONFINITE) {{ printf(\"nan-status {q} %d\\n\", st); bad = 1; }}")
        for o, v in zip(fn["outputs"], outs):
            body.append(f"    for (k = 0; k < {_size(o)}; ++k) if ({v}[k] != 0.0) bad = 1;")
        for v in ins + outs:
            body.append(f"    free({v});")
        body.append("  }")
    src = "\n".join([
        "#include <math.h>", "#include <stdio.h>", "#include <stdlib.h>", "#include <string.h>",
        f'#include "{prefix}_model.h"', "",
        "static void *xmalloc(size_t n) {",
        "  void *p = malloc(n * sizeof(double));",
        "  if (!p) { fputs(\"out of memory\\n\", stderr); exit(3); }",
        "  return p;", "}",
        "static void dump(const char *tag, const double *v, int k) {",
        "  int i;", "  printf(\"out %s\", tag);",
        "  for (i = 0; i < k; ++i) printf(\" %.17g\", v[i]);", "  printf(\"\\n\");", "}",
        *decls, "",
        "int main(void) {", "  int st, k, bad = 0;", "  (void)k;",
        *body,
        f"  (void){prefix}_theta_d_true[0];",
        "  return bad;", "}", ""])
    return src, samples


def test_sanitizers(sanitizer_ok, gmodel, robot_name, tmp_path):
    folder = GENERATED / robot_name
    rng = np.random.default_rng(99 + sum(map(ord, robot_name)))
    src, samples = sanitizer_driver(gmodel, rng)
    drv = tmp_path / "driver.c"
    drv.write_text(src)
    exe = tmp_path / "driver"
    b = subprocess.run([CC, *SAN_FLAGS, "-I", str(folder), "-o", str(exe), str(drv),
                        str(folder / f"{robot_name}_model.c"), "-lm"],
                       capture_output=True, text=True, timeout=300)
    assert b.returncode == 0, b.stderr
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, **SAN_ENV))
    assert r.returncode == 0, f"rc {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    assert "runtime error" not in r.stderr and "Sanitizer" not in r.stderr, r.stderr[-4000:]
    got = {}
    for line in r.stdout.splitlines():
        assert line.startswith("out "), line
        _, q, s, name, *vals = line.split(" ")
        got[(q, int(s), name)] = np.array([float(v) for v in vals])
    for fn in _functions(gmodel):
        ref = casadi_batch(gmodel.f(fn["quantity"]), fn, samples[fn["quantity"]])
        for oi, o in enumerate(fn["outputs"]):
            for s in range(SAN_SAMPLES):
                c = got[(fn["quantity"], s, o["name"])]
                rr = ref[oi][s]
                assert np.max(np.abs(c - rr)) <= RTOL * max(1.0, np.max(np.abs(rr))), (fn["name"], s)



@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_every_generated_source_compiles_strict(robot_name, compiler, tmp_path):
    """Model, controllers, plant and simulation drivers: C99, warnings as errors."""
    cc = shutil.which(compiler)
    if cc is None:
        pytest.skip(f"{compiler} not installed (.ci/run installs it where the registry allows)")
    from concurrent.futures import ThreadPoolExecutor
    sources = sorted((GENERATED / robot_name).glob("*.c"))
    assert len(sources) >= 5

    def build(src):
        return src, subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-c",
                                    str(src), "-o", str(tmp_path / (src.stem + ".o"))],
                                   capture_output=True, text=True)

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        for src, p in pool.map(build, sources):
            assert p.returncode == 0 and p.stderr == "", (src.name, p.stderr)

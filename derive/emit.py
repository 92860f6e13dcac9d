"""Emission of generated/<robot>/: serialized CasADi Functions, a manifest and C99 sources.

The output is a pure function of the robot files, the generator sources and the
templates: no timestamps, sorted keys, fixed names.  Everything is rendered into a
temporary folder first and moved into place only when every robot succeeded, so a bad
input leaves ``generated/`` untouched.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import jinja2
import sympy

from ramgen.paths import TEMPLATES

from .cgraph import CCode, graph_c, without_pre
from .functions import FunctionSpec

DERIVE = Path(__file__).resolve().parent
ROOT = DERIVE.parent  # the checkout (or, installed, the ramgen package folder)
GENERATOR = "ramgen derive (derive/emit.py)"

_OP_CLASSES = {
    "add": ("OP_ADD", "OP_SUB", "OP_NEG"),
    "mul": ("OP_MUL", "OP_SQ", "OP_TWICE"),
    "div": ("OP_DIV", "OP_INV"),
    "trig": ("OP_SIN", "OP_COS", "OP_TAN", "OP_ATAN2", "OP_ATAN", "OP_ASIN", "OP_ACOS"),
    "other": ("OP_SQRT", "OP_EXP", "OP_LOG", "OP_POW", "OP_CONSTPOW", "OP_FABS", "OP_TANH",
              "OP_FMAX", "OP_FMIN", "OP_IF_ELSE_ZERO", "OP_LT", "OP_LE", "OP_EQ", "OP_NE",
              "OP_NOT", "OP_AND", "OP_OR", "OP_SIGN", "OP_HYPOT", "OP_FMOD", "OP_FLOOR",
              "OP_CEIL", "OP_COPYSIGN", "OP_ERF", "OP_SINH", "OP_COSH", "OP_LOG1P", "OP_EXPM1"),
}
_OP_OF = {}
for _cls, _names in _OP_CLASSES.items():
    for _n in _names:
        if hasattr(ca, _n):
            _OP_OF[getattr(ca, _n)] = _cls


def op_counts(f: ca.Function) -> dict:
    """Arithmetic operations of a Function, by class, and their total.

    SX: one per instruction.  MX (a structured controller step): the operations of every
    called Function, once per call; an elementwise matrix operation counts one per nonzero;
    a product A B (n x k times k x m) counts n k m multiplications and as many additions;
    a linear solve (QR of an r x r matrix, then r right-hand sides) 2 r^3 of each."""
    counts = {k: 0 for k in _OP_CLASSES}
    mx = f.is_a("MXFunction")
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if not mx:
            cls = _OP_OF.get(op)
            if cls:
                counts[cls] += 1
            continue
        node = f.instruction_MX(k)
        if op == ca.OP_CALL:
            for cls, v in op_counts(node.which_function()).items():
                if cls != "total":
                    counts[cls] += v
        elif op == ca.OP_MTIMES:
            a, b = node.dep(1), node.dep(2)
            counts["mul"] += a.size1() * a.size2() * b.size2()
            counts["add"] += a.size1() * a.size2() * b.size2()
        elif op == ca.OP_SOLVE:
            r = node.dep(1).size1()
            counts["mul"] += 2 * r ** 3
            counts["add"] += 2 * r ** 3
        elif _OP_OF.get(op):
            counts[_OP_OF[op]] += node.nnz()
    counts["total"] = sum(counts.values())
    return counts


def tool_versions() -> dict:
    return {"casadi": ca.__version__, "jinja2": jinja2.__version__, "sympy": sympy.__version__}


def c_comment(text) -> str:
    """Text that is safe inside a C block comment (no comment terminator, one line)."""
    return " ".join(str(text).split()).replace("*/", "* /").replace("/*", "/ *")


def environment() -> jinja2.Environment:
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True, keep_trailing_newline=True,
                             autoescape=False)
    env.filters["c_comment"] = c_comment
    return env


def casadi_c(prefix: str, functions: list[ca.Function]) -> str:
    """C99 of the Functions.  MX Functions (a structured controller step) come from their
    instruction lists through the project's own kernels (``derive/cgraph.py``); SX Functions
    (the model's kernels, an unrolled step, the plant's substep) are CasADi's own code
    generator's straight-line code, as it prints it.  CasADi's kernels take (arg, res, iw, w,
    mem) whether or not they use them; under ``-Wall -Wextra -Werror`` an unused parameter
    is an error, which a diagnostic pragma around that code lifts for it alone."""
    if any(f.is_a("MXFunction") for f in functions):
        return graph_c(f"{prefix}: C99 from the Functions' instruction lists ({GENERATOR})", functions)
    cg = ca.CodeGenerator(prefix, {"with_header": False, "verbose": False, "mex": False,
                                   "main": False, "casadi_real": "double", "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    code = CCode("#pragma GCC diagnostic push\n#pragma GCC diagnostic ignored \"-Wunused-parameter\"\n"
                 + without_pre(cg.dump(), max(f.n_instructions() for f in functions))
                 + "#pragma GCC diagnostic pop\n")
    code.scalars = max(f.sz_w() for f in functions)
    return code


def kernel_scalars(code: str) -> int:
    """Scalar locals of the largest emitted SX function (the headers' stack estimate): its
    work scalars (CasADi and the graph emitter declare a0 ... a(sz_w - 1) in each)."""
    return code.scalars


def function_record(spec: FunctionSpec, kernel: str) -> dict:
    f = spec.function
    return {
        "name": f.name(),
        "quantity": spec.quantity,
        "doc": spec.doc,
        "kernel": kernel,
        "inputs": [{"name": a, "rows": r, "cols": c, "doc": d} for a, r, c, d in spec.inputs],
        "outputs": [{"name": a, "rows": r, "cols": c, "doc": d} for a, r, c, d in spec.outputs],
        "ops": op_counts(f),
        "instructions": f.n_instructions(),
        "work": function_record_work(f),
        "file": f"{f.name()}.casadi",
    }


def function_record_work(f: ca.Function) -> dict:
    """Work-array sizes of a kernel (at least 1, so no zero-length arrays in C)."""
    return {"sz_arg": f.sz_arg(), "sz_res": f.sz_res(), "sz_iw": max(1, f.sz_iw()), "sz_w": max(1, f.sz_w())}


def kernel_copy(f: ca.Function, name: str) -> ca.Function:
    """The same SX graph under another name (the C kernel beside the typed wrapper)."""
    ins = f.mx_in() if f.is_a("MXFunction") else f.sx_in()
    return ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out())


def write_function(f: ca.Function, path: Path):
    path.write_text(f.serialize() + "\n")


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def atomic_replace(staging: Path, out_dir: Path, names: list[str]):
    """Move staging/<name> over out_dir/<name> for each name, after all were rendered."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        dst = out_dir / name
        old = None
        if dst.exists():
            old = out_dir / f".{name}.old"
            if old.exists():
                shutil.rmtree(old)
            os.replace(dst, old)
        os.replace(staging / name, dst)
        if old is not None:
            shutil.rmtree(old)


def staging_dir(out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=".staging-", dir=str(out_dir)))

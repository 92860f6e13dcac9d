"""Emission of generated/<robot>/: serialized CasADi Functions, a manifest and C99 sources.

The output is a pure function of the robot files, the generator sources and the
templates: no timestamps, sorted keys, fixed names.  Everything is rendered into a
temporary folder first and moved into place only when every robot succeeded, so a bad
input leaves ``generated/`` untouched.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from pathlib import Path

import casadi as ca
import jinja2
import sympy

from ramgen.paths import PACKAGE, TEMPLATES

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


def generator_hash() -> str:
    """sha256 over the generator's sources (derive/, the control laws it serializes from
    ramgen/) and the templates, sorted by their path in the checkout (the same names when
    installed, where derive/ is ramgen/derive/ and templates/ is ramgen/data/templates/)."""
    h = hashlib.sha256()
    files = sorted([(f"derive/{p.name}", p) for p in DERIVE.glob("*.py")]
                   + [(f"templates/{p.name}", p) for p in TEMPLATES.glob("*.jinja")]
                   + [(f"ramgen/{f}", PACKAGE / f) for f in ("laws.py", "layout.py", "model.py", "plant.py")])
    for name, p in files:
        h.update(name.encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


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


_DEF = re.compile(r"^(?:static |CASADI_SYMBOL_EXPORT )?[A-Za-z_][\w \*]*?\b\w+\(([^()]*)\)\s*\{\s*$")


def silence_unused(code: str) -> str:
    """Mark every parameter of every function definition as used.

    CasADi's kernels take (arg, res, iw, w, mem) whether or not they need them; under
    ``-Wall -Wextra -Werror`` an unused parameter is an error.  A ``(void)p;`` per
    parameter is the standard, behaviour-free way to say so.
    """
    out = []
    for line in code.splitlines():
        out.append(line)
        m = _DEF.match(line)
        if m and m.group(1).strip() not in ("", "void"):
            names = [re.findall(r"(\w+)\s*$", p.strip())[0] for p in m.group(1).split(",")]
            out.append("  " + " ".join(f"(void){p};" for p in names))
    return "\n".join(out) + "\n"


def casadi_c(prefix: str, functions: list[ca.Function]) -> str:
    cg = ca.CodeGenerator(prefix, {"with_header": False, "verbose": False, "mex": False,
                                   "main": False, "casadi_real": "double", "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    return specialize_kernels(scalar_gathers(silence_unused(cg.dump())))


_GATHER1 = re.compile(r"for \(rr=\(&(w\d+)\), cs=(w\w*)\+(\d+); cs!=\2\+(\d+); cs\+=1\) \*rr\+\+ = \*cs;")


def scalar_gathers(code: str) -> str:
    """A one-entry gather ``for (rr=(&w1), cs=w2+k; cs!=w2+k+1; cs+=1) *rr++ = *cs;`` as the
    assignment ``w1 = w2[k];`` it is (gcc's -Wmaybe-uninitialized does not see a scalar set
    through a pointer loop)."""
    def sub(m):
        dst, src, a, b = m.group(1), m.group(2), int(m.group(3)), int(m.group(4))
        return f"{dst} = {src}[{a}];" if b == a + 1 else m.group(0)
    return _GATHER1.sub(sub, code)


_DENSE_CALL = re.compile(r"casadi_mtimes_dense\((\w+|\(&\w+\)), (\d+), (\d+), (\w+|\(&\w+\)), (\d+), "
                         r"(\w+|\(&\w+\)), 0\);")


def _dense_kernel(name: str, r: int, k: int, c: int) -> str:
    """z += x y for x r x k, y k x c, z r x c, all dense and column-major, with literal sizes.
    A column of z takes four columns of x per pass (one load and store of z per four
    multiply-adds; the last one to three together), over a fixed, even trip count (the last
    odd row apart), which gcc and clang vectorize at -O2.  Every entry of z gets its products added one by one in the order of
    CasADi's own kernel (k ascending), so the results are bit for bit those of
    casadi_mtimes_dense."""
    even, k4 = r - r % 2, k - k % 4

    def rows(terms: list[str], ind: str) -> str:
        expr = lambda j: "(" * (len(terms) - 1) + f"zi[{j}]" + "".join(
            f" + x{t}[{j}] * b{t}" + (")" if u < len(terms) - 1 else "") for u, t in enumerate(terms))
        out = f"{ind}for (j = 0; j < {even}; ++j) zi[j] = {expr('j')};\n" if even else ""
        if r % 2:
            out += f"{ind}zi[{r - 1}] = {expr(str(r - 1))};\n"
        return out

    body = f"""static void {name}(const casadi_real* RAMGEN_RESTRICT x, const casadi_real* RAMGEN_RESTRICT y,
    casadi_real* RAMGEN_RESTRICT z) {{
  casadi_int i, j, k;
  for (i = 0; i < {c}; ++i) {{
    casadi_real* zi = z + i * {r};
    const casadi_real* yi = y + i * {k};
"""
    if k4:
        body += f"""    for (k = 0; k < {k4}; k += 4) {{
      const casadi_real *x0 = x + k * {r}, *x1 = x0 + {r}, *x2 = x1 + {r}, *x3 = x2 + {r};
      const casadi_real b0 = yi[k], b1 = yi[k + 1], b2 = yi[k + 2], b3 = yi[k + 3];
{rows(["0", "1", "2", "3"], "      ")}    }}
"""
    if k % 4:
        t = [str(u) for u in range(k % 4)]
        xs = ", ".join(f"*x{u} = x + {(k4 + int(u)) * r}" for u in t)
        bs = ", ".join(f"b{u} = yi[{k4 + int(u)}]" for u in t)
        body += f"""    {{
      const casadi_real {xs};
      const casadi_real {bs};
{rows(t, "      ")}    }}
"""
    return body + "  }\n  (void)j;\n  (void)k;\n}\n"


_ELEMENTWISE = re.compile(r"^( +)for \(i=0, rr=(w\w+)(?:, cr=(w\w+))?(?:, cs=(w\w+))?; i<(\d+); \+\+i\) ([^{};]+);$",
                          re.M)
_ELEMENT_REFS = (("rr", re.compile(r"\(\*rr\+\+\)|\*rr\+\+")), ("cr", re.compile(r"\(\*cr\+\+\)|\*cr\+\+")),
                 ("cs", re.compile(r"\(\*cs\+\+\)|\*cs\+\+|\bcs\[i\]")))


def _indexed_loop(m) -> str:
    """One of CasADi's elementwise loops over n >= 16 entries, ``for (i=0, rr=w1, cs=w2; i<n;
    ++i) (*rr++) += (*cs++);`` and the like, as an indexed loop over restrict pointers with an
    even trip count (and the last entry of an odd n after it): the same operations on the
    same entries, which gcc and clang vectorize at -O2 (with the walking pointers they cannot
    rule out that the output overlaps an input).  Operands that are one work vector (an
    in-place operation) share one pointer."""
    ind, names, n, body = m.group(1), {"rr": m.group(2), "cr": m.group(3), "cs": m.group(4)}, int(m.group(5)), m.group(6)
    if n < 16:
        return m.group(0)
    ptr = {}    # work vector -> (its restrict pointer, the walker that initializes it)
    for key, pat in _ELEMENT_REFS:
        if names[key] is not None:
            ptr.setdefault(names[key], (f"p{len(ptr)}", key))
            body = pat.sub(f"{ptr[names[key]][0]}[i]", body)
    if re.search(r"\b(rr|cr|cs)\b", body):   # a walker the loop does not set, or another use
        return m.group(0)
    # the walkers keep their values (the function declares them; they are read once)
    keys = [key for key, _ in _ELEMENT_REFS if names[key] is not None]
    walk = " ".join(f"{key}={names[key]};" for key in keys)
    unused = " ".join(f"(void){key};" for key in keys if ptr[names[key]][1] != key)
    decl = " ".join(f"{'' if w == names['rr'] else 'const '}casadi_real* RAMGEN_RESTRICT {v} = {key};"
                    for w, (v, key) in ptr.items())
    even = n - n % 2
    tail = f" i = {even}; {body};" if n % 2 else ""
    return f"{ind}{walk} {{ {decl}{' ' + unused if unused else ''} for (i = 0; i < {even}; ++i) {body};{tail} }}"


_COPY_CALL = re.compile(r"casadi_copy\((w\w+), (\d+), ([^;()]+(?:\[\d+\])?(?:\+\d+)?)\);")


def specialize_kernels(code: str) -> str:
    """Literal-size kernels in CasADi's C.  Each dense product call casadi_mtimes_dense(x, r,
    k, y, c, z, 0) becomes a call of a kernel for those sizes (``_dense_kernel``; the generic
    kernel's loop order, row-strided dot products, neither vectorizes nor pipelines).  The
    operands are distinct work vectors (an MX product writes z, reads x and y), which the
    kernels' restrict qualifiers state; a call whose z is x or y is left as it is.  A copy of
    32 or more entries out of a work vector, casadi_copy(w, n, y), likewise becomes a copy of n
    entries (a loop the compiler turns into a block move), and an elementwise loop an indexed
    one (``_indexed_loop``)."""
    kernels = {}

    def sub(m):
        x, r, k, y, c, z = m.groups()
        if z in (x, y):
            return m.group(0)
        name = f"casadi_mtimes_dense_{r}x{k}x{c}"
        kernels[name] = _dense_kernel(name, int(r), int(k), int(c))
        return f"{name}({x}, {y}, {z});"

    def copy(m):
        x, n, y = m.group(1), int(m.group(2)), m.group(3)
        if n < 32 or x == y:
            return m.group(0)
        name = f"casadi_copy_{n}"
        kernels[name] = (f"static void {name}(const casadi_real* RAMGEN_RESTRICT x, casadi_real* RAMGEN_RESTRICT y) {{\n"
                         f"  casadi_int i;\n  if (y) for (i = 0; i < {n}; ++i) y[i] = x[i];\n}}\n")
        return f"{name}({x}, {y});"

    out = _COPY_CALL.sub(copy, _DENSE_CALL.sub(sub, code))
    out, loops = _ELEMENTWISE.subn(_indexed_loop, out)
    if not kernels and not loops:
        return out
    at = out.index("\nCASADI_SYMBOL_EXPORT ")
    block = ("\n/* kernels with literal sizes (ramgen derive/emit.py, specialize_kernels) */\n"
             "#ifdef __cplusplus\n#define RAMGEN_RESTRICT __restrict\n#else\n#define RAMGEN_RESTRICT restrict\n"
             "#endif\n\n" + "\n".join(kernels[k] for k in sorted(kernels)))
    return out[:at] + block + out[at:]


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


def kernel_scalars(code: str) -> int:
    """Number of scalar locals CasADi declares in a generated kernel (casadi_real a0, ...)."""
    return sum(len(re.findall(r"\ba\d+\b", line)) for line in code.splitlines()
               if line.strip().startswith("casadi_real a"))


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

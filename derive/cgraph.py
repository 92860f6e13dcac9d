"""C99 for CasADi Functions from their instruction lists.

An MX Function (a structured controller step) is walked instruction by instruction
(``Function.instruction_id``, ``instruction_input``, ``instruction_output``,
``instruction_MX``): each operation becomes a statement over the Function's own work
vectors -- a read-only reference into an input, a gather, a fill, an elementwise pass, a
product, a call, a copy into an output -- and the statements are then emitted through the
kernels below: dense products with literal sizes, dense times sparse products over the literal
pattern, elementwise passes as functions with restrict parameters (adjacent ones fused into
one pass, with the copy into an output that follows), long copies.  A pass whose one consumer
is a product (a scaling or copy that sets z, a squaring of x, a fill of y with ones, a
transpose into y) is folded into the product's kernel, decided from the statements' reads
and writes.  Every kernel does each entry's operations in the order of CasADi's own
evaluation (a product's terms added one by one in casadi_mtimes' order), so the results are
CasADi's bit for bit under ISO C (no contraction into fused multiply-adds).

An SX Function (a called model function, a factorization) is straight-line code: one
assignment per instruction, in the instruction list's order.

``derive/emit.py`` emits every controller step that is an MX Function through it
(``graph_c``); tests/test_emit_graph.py fuzzes it against CasADi's evaluation under ASan and
UBSan, and every C-vs-CasADi test of the shipped robots holds bit for bit.  The previous
emitter, CasADi's text rewritten by regular expressions, is kept in benchmarks/text_emitter.py
as the reference that ``make bench`` times the Panda's step against.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca

# --------------------------------------------------------------------------- operations

_UNARY = {
    "OP_NEG": "(-{0})", "OP_SQ": "ramgen_sq({0})", "OP_TWICE": "(2.*{0})", "OP_INV": "(1./{0})",
    "OP_NOT": "(!{0})", "OP_FABS": "fabs({0})", "OP_SQRT": "sqrt({0})", "OP_EXP": "exp({0})",
    "OP_LOG": "log({0})", "OP_SIN": "sin({0})", "OP_COS": "cos({0})", "OP_TAN": "tan({0})",
    "OP_ASIN": "asin({0})", "OP_ACOS": "acos({0})", "OP_ATAN": "atan({0})", "OP_SINH": "sinh({0})",
    "OP_COSH": "cosh({0})", "OP_TANH": "tanh({0})", "OP_ASINH": "asinh({0})", "OP_ACOSH": "acosh({0})",
    "OP_ATANH": "atanh({0})", "OP_FLOOR": "floor({0})", "OP_CEIL": "ceil({0})", "OP_ERF": "erf({0})",
    "OP_LOG1P": "log1p({0})", "OP_EXPM1": "expm1({0})", "OP_SIGN": "ramgen_sign({0})",
}
_BINARY = {
    "OP_ADD": "({0}+{1})", "OP_SUB": "({0}-{1})", "OP_MUL": "({0}*{1})", "OP_DIV": "({0}/{1})",
    "OP_LT": "({0}<{1})", "OP_LE": "({0}<={1})", "OP_EQ": "({0}=={1})", "OP_NE": "({0}!={1})",
    "OP_AND": "({0}&&{1})", "OP_OR": "({0}||{1})", "OP_IF_ELSE_ZERO": "({0}?{1}:0)",
    "OP_FMAX": "fmax({0},{1})", "OP_FMIN": "fmin({0},{1})", "OP_POW": "pow({0},{1})",
    "OP_CONSTPOW": "pow({0},{1})", "OP_ATAN2": "atan2({0},{1})", "OP_HYPOT": "hypot({0},{1})",
    "OP_FMOD": "fmod({0},{1})", "OP_COPYSIGN": "copysign({0},{1})",
}
ELEMENTWISE = {getattr(ca, k): v for k, v in {**_UNARY, **_BINARY}.items() if hasattr(ca, k)}
_HELPERS = {
    "ramgen_sq": "static casadi_real ramgen_sq(casadi_real x) { return x*x; }\n",
    "ramgen_sign": "static casadi_real ramgen_sign(casadi_real x) { return x<0 ? -1 : x>0 ? 1 : x; }\n",
    "ramgen_dot": ("static casadi_real ramgen_dot(casadi_int n, const casadi_real* x, const casadi_real* y) {\n"
                   "  casadi_int i;\n  casadi_real r = 0;\n  for (i = 0; i < n; ++i) r += x[i] * y[i];\n"
                   "  return r;\n}\n"),
}
# data movement: each output nonzero is one nonzero of a dependency, or zero
_MOVES = {getattr(ca, k) for k in ("OP_TRANSPOSE", "OP_HORZCAT", "OP_VERTCAT", "OP_DIAGCAT", "OP_HORZREPMAT",
                                   "OP_SETNONZEROS", "OP_RESHAPE", "OP_GETNONZEROS", "OP_PROJECT")
          if hasattr(ca, k)}
_SAME_NONZEROS = {getattr(ca, k) for k in ("OP_RESHAPE", "OP_SPARSITY_CAST") if hasattr(ca, k)}   # nonzeros as they are
_MOVES |= _SAME_NONZEROS


def literal(v: float) -> str:
    """A C literal of the double v (the shortest decimal that reads back as v)."""
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    s = repr(float(v))
    return s if any(c in s for c in ".e") else s + "."


# --------------------------------------------------------------------------- kernels

def added_in_order(first: str, terms: list[str]) -> str:
    """The C expression ((first + t_0) + t_1) + ...: the terms added one by one, in order."""
    return "(" * (len(terms) - 1) + first + "".join(f" + {t}" + (")" if u < len(terms) - 1 else "")
                                                    for u, t in enumerate(terms))


def dense_kernel(name: str, r: int, k: int, c: int, scaled: str = "", squared: bool = False,
                 transposed: bool = False, ones: bool = False) -> str:
    """z += x y for x r x k, y k x c, z r x c, all dense and column-major, with literal sizes.
    A column of z takes four columns of x per pass (one load and store of z per four
    multiply-adds; the last one to three together), over a fixed, even trip count (the last
    odd row apart), which gcc and clang vectorize at -O2.  Every entry of z gets its products
    added one by one in the order of CasADi's own kernel (k ascending), so the results are bit
    for bit those of casadi_mtimes_dense.  ``scaled="s"``: z = s a + x y, the scaling pass that
    set z = s a folded into the first pass (two more arguments, s and a); ``scaled="z"``:
    z = z a + x y, the pass scaled z in place (one more argument, a); ``scaled="c"``: z = s + x
    y, the copy of s into z folded likewise (one more argument, s).  ``squared``: z += (x o x) y
    with x given unsquared, each square formed as the squaring pass formed it, x * x.
    ``transposed``: y given as its transpose (c x k), its entries read where the transposing
    pass read them.  ``ones``: y is all ones, the fill that set it folded: the products by one
    (exact) are not formed and y is not read."""
    even, k4 = r - r % 2, k - k % 4

    def bq(terms: list[str], k0) -> str:
        if k0 == "k":
            at = [f"yi[({e}) * {c}]" if transposed else f"yi[{e}]" for e in ["k" if t == "0" else f"k + {t}" for t in terms]]
        else:
            at = [f"yi[{e * c}]" if transposed else f"yi[{e}]" for e in [k0 + int(t) for t in terms]]
        return ", ".join(f"b{t} = {a}" for t, a in zip(terms, at))

    def bdecl(terms: list[str], k0) -> str:
        return "" if ones else f"      const casadi_real {bq(terms, k0)};\n"

    def rows(terms: list[str], ind: str, first: bool) -> str:
        z0 = (lambda j: f"si[{j}]" if scaled == "c" else f"{scaled}i[{j}] * a") if first else (lambda j: f"zi[{j}]")
        xt = (lambda t, j: f"x{t}[{j}] * x{t}[{j}]") if squared else (lambda t, j: f"x{t}[{j}]")
        expr = lambda j: added_in_order(z0(j), [f"{xt(t, j)}{'' if ones else f' * b{t}'}" for t in terms])
        out = f"{ind}for (j = 0; j < {even}; ++j) zi[j] = {expr('j')};\n" if even else ""
        if r % 2:
            out += f"{ind}zi[{r - 1}] = {expr(str(r - 1))};\n"
        return out

    extra = {"": "", "z": ", casadi_real a", "s": ",\n    const casadi_real* RAMGEN_RESTRICT s, casadi_real a",
             "c": ",\n    const casadi_real* RAMGEN_RESTRICT s"}[scaled]
    body = f"""static void {name}(const casadi_real* RAMGEN_RESTRICT x, const casadi_real* RAMGEN_RESTRICT y,
    casadi_real* RAMGEN_RESTRICT z{extra}) {{
  casadi_int i, j, k;
{"  (void)y;" + chr(10) if ones else ""}  for (i = 0; i < {c}; ++i) {{
    casadi_real* zi = z + i * {r};
{"" if ones else f"    const casadi_real* yi = y + i{'' if transposed else f' * {k}'};" + chr(10)}"""
    if scaled in ("s", "c"):
        body += f"    const casadi_real* si = s + i * {r};\n"
    start = 0
    if scaled and k4:    # the first four columns on their own: their pass sets z
        body += f"""    {{
      const casadi_real *x0 = x, *x1 = x0 + {r}, *x2 = x1 + {r}, *x3 = x2 + {r};
{bdecl(["0", "1", "2", "3"], 0)}{rows(["0", "1", "2", "3"], "      ", True)}    }}
"""
        start = 4
    if k4 > start:
        body += f"""    for (k = {start}; k < {k4}; k += 4) {{
      const casadi_real *x0 = x + k * {r}, *x1 = x0 + {r}, *x2 = x1 + {r}, *x3 = x2 + {r};
{bdecl(["0", "1", "2", "3"], "k")}{rows(["0", "1", "2", "3"], "      ", False)}    }}
"""
    if k % 4:
        t = [str(u) for u in range(k % 4)]
        xs = ", ".join(f"*x{u} = x + {(k4 + int(u)) * r}" for u in t)
        body += f"""    {{
      const casadi_real {xs};
{bdecl(t, k4)}{rows(t, "      ", scaled and not k4)}    }}
"""
    return body + "  }\n  (void)j;\n  (void)k;\n}\n"


def dense_sparse_kernel(name: str, r: int, sp: ca.Sparsity) -> str:
    """z += x y for x r x k dense, y k x c with the literal sparsity pattern sp, z r x c dense,
    all column-major: column j of z takes y's nonzeros of column j in order, four at a time
    (the columns of x they pick and the nonzeros' places literal; a run of consecutive rows
    as a loop), over a fixed, even trip count (the last odd row apart).  The products are
    added one by one in the order of casadi_mtimes_dense_sparse (y's nonzeros ascending), so
    the results are bit for bit its results."""
    c, colind, row = sp.size2(), list(sp.colind()), list(sp.row())
    even = r - r % 2

    def rows(t: int) -> str:
        expr = lambda i: added_in_order(f"zj[{i}]", [f"x{u}[{i}] * b{u}" for u in range(t)])
        out = f"      for (i = 0; i < {even}; ++i) zj[i] = {expr('i')};\n" if even else ""
        return out + (f"      zj[{r - 1}] = {expr(r - 1)};\n" if r % 2 else "")

    body = f"""static void {name}(const casadi_real* RAMGEN_RESTRICT x, const casadi_real* RAMGEN_RESTRICT y,
    casadi_real* RAMGEN_RESTRICT z) {{
  casadi_int i, k;
"""
    for j in range(c):
        nz = list(range(colind[j], colind[j + 1]))
        if not nz:
            continue
        body += f"  {{\n    casadi_real* zj = z + {j * r};\n"
        runs, start = [], 0           # runs of consecutive rows (their nonzeros are consecutive too)
        for a in range(1, len(nz) + 1):
            if a == len(nz) or row[nz[a]] != row[nz[a - 1]] + 1:
                runs.append(nz[start:a])
                start = a
        for run in runs:
            full = len(run) - len(run) % 4
            if full > 4:
                body += (f"    for (k = 0; k < {full}; k += 4) {{\n"
                         f"      const casadi_real *x0 = x + ({row[run[0]]} + k) * {r}, *x1 = x0 + {r}, *x2 = x1 + {r}, "
                         f"*x3 = x2 + {r};\n"
                         f"      const casadi_real b0 = y[{run[0]} + k], b1 = y[{run[0]} + k + 1], "
                         f"b2 = y[{run[0]} + k + 2], b3 = y[{run[0]} + k + 3];\n" + rows(4) + "    }\n")
                done = full
            else:
                done = 0
            for q in range(done, len(run), 4):
                part = run[q:q + 4]
                xs = ", ".join(f"*x{u} = x + {row[e] * r}" for u, e in enumerate(part))
                bs = ", ".join(f"b{u} = y[{e}]" for u, e in enumerate(part))
                body += f"    {{\n      const casadi_real {xs};\n      const casadi_real {bs};\n{rows(len(part))}    }}\n"
        body += "  }\n"
    return body + "  (void)i;\n  (void)k;\n}\n"


def sparse_kernel(name: str, xs: ca.Sparsity, ys: ca.Sparsity, zs: ca.Sparsity) -> str:
    """z += x y over literal sparsity patterns (x or z sparse): each nonzero of z gets the
    products x(i, k) y(k, j) of the structural nonzeros, k ascending, added one by one -- the
    order of casadi_mtimes (y's nonzeros of column j in order, each scattered over x's column),
    so the results are bit for bit its results."""
    xc, xr, yc, yr, zc, zr = (list(v) for v in (xs.colind(), xs.row(), ys.colind(), ys.row(), zs.colind(), zs.row()))
    xat = {(xr[t], j): t for j in range(xs.size2()) for t in range(xc[j], xc[j + 1])}
    lines = []
    for j in range(zs.size2()):
        for t in range(zc[j], zc[j + 1]):
            i = zr[t]
            terms = [f"x[{xat[i, yr[u]]}] * y[{u}]" for u in range(yc[j], yc[j + 1]) if (i, yr[u]) in xat]
            if terms:
                lines.append(f"  z[{t}] = {added_in_order(f'z[{t}]', terms)};")
    return (f"static void {name}(const casadi_real* RAMGEN_RESTRICT x, const casadi_real* RAMGEN_RESTRICT y,\n"
            f"    casadi_real* RAMGEN_RESTRICT z) {{\n  (void)x;\n  (void)y;\n  (void)z;\n" + "\n".join(lines)
            + ("\n" if lines else "") + "}\n")


def copy_kernel(name: str, n: int) -> str:
    return (f"static void {name}(const casadi_real* RAMGEN_RESTRICT x, casadi_real* RAMGEN_RESTRICT y) {{\n"
            f"  casadi_int i;\n  if (y) for (i = 0; i < {n}; ++i) y[i] = x[i];\n}}\n")


# --------------------------------------------------------------------------- statements

@dataclass(frozen=True)
class V:
    """A value as a statement reads it: work vector ``idx``, either a read-only reference into
    an input (``ref``) or the work vector's own storage; ``n`` nonzeros."""
    idx: int
    ref: bool
    n: int


@dataclass
class S:
    """One statement: ``kind`` and its fields; ``reads``/``writes``: the work vectors it reads
    and writes (for the folds' conditions)."""
    kind: str
    reads: set = field(default_factory=set)
    writes: set = field(default_factory=set)
    f: dict = field(default_factory=dict)


class Unsupported(ValueError):
    """An operation the graph emitter has no kernel for."""


def _nz(info: dict) -> list[int]:
    """The nonzero indices of a GetNonzeros/SetNonzeros node's info (-1: none)."""
    if "slice" in info:
        s = info["slice"]
        return list(range(s["start"], s["stop"], s["step"]))
    if "inner" in info:
        a, b = info["outer"], info["inner"]
        return [o + i for o in range(a["start"], a["stop"], a["step"]) for i in range(b["start"], b["stop"], b["step"])]
    return list(info["nz"])


def _move_map(op: int, node: ca.MX) -> list:
    """For a data-movement node: for each output nonzero, (dependency, nonzero) or None (a
    structural nonzero that is zero).  A transpose, concatenation, repetition, reshape or
    projection is rebuilt on fresh symbols and evaluated on distinct integers."""
    deps = [node.dep(i) for i in range(node.n_dep())]
    if op == ca.OP_SETNONZEROS:
        out = [(0, j) for j in range(node.nnz())]
        for j, t in enumerate(_nz(node.info())):
            if t >= 0:
                out[t] = (1, j)
        return out
    syms = [ca.MX.sym(f"d{i}", d.sparsity()) for i, d in enumerate(deps)]
    build = {ca.OP_TRANSPOSE: lambda: syms[0].T, ca.OP_HORZCAT: lambda: ca.horzcat(*syms),
             ca.OP_VERTCAT: lambda: ca.vertcat(*syms), ca.OP_DIAGCAT: lambda: ca.diagcat(*syms),
             ca.OP_HORZREPMAT: lambda: ca.repmat(syms[0], 1, node.size2() // syms[0].size2()),
             ca.OP_RESHAPE: lambda: ca.reshape(syms[0], node.sparsity()),
             ca.OP_PROJECT: lambda: ca.project(syms[0], node.sparsity())}
    if op not in build:
        raise Unsupported(f"no data movement for operation {op} ({node})")
    expr = build[op]()
    if expr.sparsity() != node.sparsity():
        raise Unsupported(f"rebuilt data movement differs in sparsity ({node})")
    g = ca.Function("m", syms, [expr])
    vals, base, off = [], [], 0
    for d in deps:
        base.append(off)
        vals.append(ca.DM(d.sparsity(), [float(off + j + 1) for j in range(d.nnz())]))
        off += d.nnz()
    out = []
    for v in (int(v) for v in ca.DM(g(*vals)).nonzeros()):
        if v == 0:
            out.append(None)
            continue
        i = max(t for t in range(len(deps)) if base[t] < v)
        out.append((i, v - 1 - base[i]))
    return out


class Graph:
    """The statements of one MX Function and their emission."""

    def __init__(self, em: "Emitter", f: ca.Function, cname: str, static: bool):
        self.em, self.f, self.cname, self.static = em, f, cname, static
        self.loc: dict[int, V] = {}        # the current value of each work vector
        self.size: dict[int, int] = {}     # storage of each work vector (entries)
        self.stmts: list[S] = []
        self._walk()

    # values ------------------------------------------------------------------
    def _read(self, idx: int) -> V:
        return self.loc[idx]

    def _write(self, idx: int, n: int) -> V:
        v = V(idx, False, n)
        self.loc[idx] = v
        self.size[idx] = max(self.size.get(idx, 0), n)
        return v

    def _ref(self, idx: int, n: int) -> V:
        v = V(idx, True, n)
        self.loc[idx] = v
        return v

    def _add(self, kind, reads=(), writes=(), **f):
        self.stmts.append(S(kind, {v.idx for v in reads}, {v.idx for v in writes}, f))

    # the walk ---------------------------------------------------------------
    def _walk(self):
        f = self.f
        for k in range(f.n_instructions()):
            op, node = f.instruction_id(k), f.instruction_MX(k)
            ins, outs = list(f.instruction_input(k)), list(f.instruction_output(k))
            if op == ca.OP_INPUT:
                info = node.info()
                self._add("input", writes=[self._ref(outs[0], node.nnz())], ind=info["ind"], off=info["offset"])
                self.em.zeros = max(self.em.zeros, f.nnz_in(info["ind"]))
            elif op == ca.OP_OUTPUT:
                info = node.info()
                src = self._read(ins[0])
                if src.n:
                    self._add("output", reads=[src], src=src, ind=info["ind"], off=info["offset"])
            elif op == ca.OP_CONST:
                self._const(node, outs[0])
            elif op in ELEMENTWISE:
                self._elementwise(op, node, ins, outs[0])
            elif op == ca.OP_MTIMES:
                self._mtimes(node, ins, outs[0])
            elif op == ca.OP_CALL:
                self._call(node, ins, outs)
            elif op == ca.OP_DOT:
                x, y = self._read(ins[0]), self._read(ins[1])
                w = self._write(outs[0], 1)
                self._add("dot", reads=[x, y], writes=[w], x=x, y=y, dst=w, norm=False)
            elif op == ca.OP_NORMF:
                x = self._read(ins[0])
                w = self._write(outs[0], 1)
                self._add("dot", reads=[x], writes=[w], x=x, y=x, dst=w, norm=True)
            elif op in _MOVES:
                self._move(op, node, ins, outs[0])
            else:
                raise Unsupported(f"{f.name()}: instruction {k}: no C for operation {op} ({node})")

    def _const(self, node, out):
        vals = [float(v) for v in ca.DM(ca.evalf(node)).nonzeros()]
        n = len(vals)
        if n == 0:
            return
        w = self._write(out, n)
        if n == 1:
            self._add("scalar", writes=[w], dst=w, expr=literal(vals[0]))
        elif all(v == vals[0] and math.copysign(1, v) == math.copysign(1, vals[0]) for v in vals):
            self._add("fill", writes=[w], dst=w, value=vals[0])
        else:
            self._add("constant", writes=[w], dst=w, name=self.em.constant(vals))

    def _elementwise(self, op, node, ins, out):
        n = node.nnz()
        if n == 0:
            return
        args = []
        for i in ins:
            a = self._read(i)
            if a.n not in (1, n):
                raise Unsupported(f"{self.f.name()}: elementwise operand of {a.n} nonzeros into {n}")
            args.append(a)
        if any(node.dep(j).nnz() != node.dep(j).numel() and node.dep(j).nnz() != n for j in range(node.n_dep())):
            raise Unsupported(f"{self.f.name()}: elementwise over differing sparsity")
        w = self._write(out, n)
        self._add("elem", reads=args, writes=[w], dst=w, op=op, args=args)

    def _mtimes(self, node, ins, out):
        z, x, y = (self._read(i) for i in ins)
        xs, ys, zs = node.dep(1).sparsity(), node.dep(2).sparsity(), node.dep(0).sparsity()
        r, k, c = xs.size1(), xs.size2(), ys.size2()
        if zs != node.sparsity():
            raise Unsupported(f"{self.f.name()}: product whose z is not of the result's sparsity ({node})")
        if out in (ins[1], ins[2]):
            raise Unsupported(f"{self.f.name()}: product into its own operand")
        if r * k * c == 0 or ys.nnz() == 0 or xs.nnz() == 0:
            if z.idx != out or z.ref:
                w = self._write(out, z.n)
                self._add("copy", reads=[z], writes=[w], src=z, dst=w)
            return
        inplace = z.idx == out and not z.ref
        w = self._write(out, zs.nnz())
        if not (xs.is_dense() and zs.is_dense()):
            if not inplace:
                self._add("copy", reads=[z], writes=[w], src=z, dst=w)
            self._add("mtimes_sp", reads=[x, y, w], writes=[w], x=x, y=y, dst=w, sps=(xs, ys, zs))
            return
        if ys.is_dense():
            self._add("mtimes", reads=[x, y, w] if inplace else [x, y, z], writes=[w], x=x, y=y, dst=w,
                      src=None if inplace else z, r=r, k=k, c=c, scaled="" if inplace else "c", a=None,
                      squared=False, transposed=False, ones=False, into=None)
        else:
            if not inplace:
                self._add("copy", reads=[z], writes=[w], src=z, dst=w)
            self._add("mtimes_ds", reads=[x, y, w], writes=[w], x=x, y=y, dst=w, r=r, sp=ys)

    def _call(self, node, ins, outs):
        g = node.which_function()
        name = self.em.function(g)
        args = [self._read(i) if i >= 0 and g.nnz_in(j) else None for j, i in enumerate(ins)]
        res = [self._write(o, g.nnz_out(j)) if o >= 0 and g.nnz_out(j) else None for j, o in enumerate(outs)]
        self._add("call", reads=[a for a in args if a], writes=[r for r in res if r], name=name, args=args, res=res)

    def _move(self, op, node, ins, out):
        n = node.nnz()
        if op in _SAME_NONZEROS:
            src = self._read(ins[0])
            if out == ins[0]:                   # in place: the same nonzeros, where they are
                return
            if src.ref:
                self._add("alias", writes=[self._ref(out, n)], dst=out, src=src, off=0)
                return
            w = self._write(out, n)
            self._add("copy", reads=[src], writes=[w], src=src, dst=w)
            return
        if n == 0:
            return
        if op == ca.OP_GETNONZEROS:
            src = self._read(ins[0])
            nz = _nz(node.info())
            if src.ref and n > 1 and nz == list(range(nz[0], nz[0] + n)):
                self._add("alias", writes=[self._ref(out, n)], dst=out, src=src, off=nz[0])
                return
            srcs = [src]
            mapping = [(0, j) if j >= 0 else None for j in nz]
        else:
            srcs = [self._read(i) for i in ins]
            mapping = _move_map(op, node)
            if op == ca.OP_SETNONZEROS and out == ins[0] and not srcs[0].ref:   # in place: the set entries only
                w = self._write(out, n)
                self._add("gather", reads=srcs + [w], writes=[w], dst=w, srcs=srcs,
                          mapping=[(j, m) for j, m in enumerate(mapping) if m != (0, j)], transpose=None)
                return
        w = self._write(out, n)
        if w.idx in {s.idx for s in srcs if not s.ref}:
            raise Unsupported(f"{self.f.name()}: data movement in place ({node})")
        dense_t = op == ca.OP_TRANSPOSE and node.dep(0).sparsity().is_dense()
        self._add("gather", reads=srcs, writes=[w], dst=w, srcs=srcs, mapping=list(enumerate(mapping)),
                  transpose=srcs[0] if dense_t else None)

    # folds ------------------------------------------------------------------
    def _producer(self, j: int, idx: int):
        """The statement before j that last wrote work vector idx, and its position."""
        for i in range(j - 1, -1, -1):
            if idx in self.stmts[i].writes:
                return i, self.stmts[i]
        return None, None

    def _untouched(self, i: int, j: int, t: int, src: V | None) -> bool:
        """Whether no statement strictly between i and j reads or writes t, or writes src's
        work vector (a reference's variable is reassigned by a write too)."""
        for s in self.stmts[i + 1:j]:
            if t in s.reads or t in s.writes or (src is not None and src.idx in s.writes):
                return False
        return True

    def _dead_after(self, j: int, idx: int) -> bool:
        """Whether the value of work vector idx after statement j is never read (the next
        statement that names it writes it without reading it, or none does)."""
        for s in self.stmts[j + 1:]:
            if idx in s.reads:
                return False
            if idx in s.writes:
                return True
        return True

    def _fold_pass(self, j: int, m: S, operand: str, ok) -> tuple | None:
        """The statement that set the product's ``operand`` (x or y) if ``ok`` takes it, it
        consumes nothing between and its result dies with the product: (position, stmt)."""
        v = m.f[operand]
        if v.ref:
            return None
        i, p = self._producer(j, v.idx)
        if p is None or not ok(p):
            return None
        src = p.f.get("srcs", [None])[0] if p.kind == "gather" else (p.f["args"][0] if p.kind == "elem" else None)
        if not self._untouched(i, j, v.idx, src) or not self._dead_after(j, v.idx):
            return None
        others = {m.f["dst"].idx} | {m.f[o].idx for o in ("x", "y") if o != operand and not m.f[o].ref}
        if v.idx in others or (src is not None and not src.ref and src.idx == m.f["dst"].idx):
            return None
        return i, p

    def fold(self):
        st, scale = self.stmts, 0
        for j, m in enumerate(st):
            if m.kind != "mtimes":
                continue
            d, n = m.f["dst"], m.f["dst"].n
            if m.f["scaled"] == "" and n > 1:          # z set by a scaling pass or a copy just before
                i, p = self._producer(j, d.idx)
                if p is not None and p.f.get("dst") == d:
                    if p.kind == "elem" and p.f["op"] == ca.OP_MUL and len(p.f["args"]) == 2:
                        a, b = p.f["args"]
                        s, c = (a, b) if b.n == 1 and a.n == n else (b, a) if a.n == 1 and b.n == n else (None, None)
                        if s is not None and self._untouched(i, j, d.idx, s):
                            name = f"ramgen_scale{scale}"
                            scale += 1
                            st[i] = S("keep", set(p.reads), set(), {"name": name, "value": c})
                            if s.idx == d.idx and not s.ref:
                                m.f.update(scaled="z", a=name)
                            else:
                                m.f.update(scaled="s", src=s, a=name)
                                m.reads |= {s.idx}
                    elif p.kind == "copy" and p.f["src"].n == n and self._untouched(i, j, d.idx, p.f["src"]):
                        s = p.f["src"]
                        if s.ref or s.idx != d.idx:
                            st[i] = S("none", set(), {d.idx})
                            m.f.update(scaled="c", src=s)
                            m.reads |= {s.idx}
            x, y = m.f["x"], m.f["y"]
            got = self._fold_pass(j, m, "x", lambda p: p.kind == "elem" and p.f["op"] == ca.OP_SQ
                                  and p.f["args"][0].n == x.n and p.f["dst"] == x)
            if got:
                i, p = got
                st[i] = S("none", set(), {x.idx})
                m.f.update(x=p.f["args"][0], squared=True)
                m.reads |= p.reads
            got = self._fold_pass(j, m, "y", lambda p: p.kind == "fill" and p.f["value"] == 1.0 and p.f["dst"] == y)
            if got:
                st[got[0]] = S("none", set(), {y.idx})
                m.f.update(ones=True)
            else:
                got = self._fold_pass(j, m, "y", lambda p: p.kind == "gather" and p.f.get("transpose") is not None
                                      and p.f["dst"] == y)
                if got:
                    i, p = got
                    st[i] = S("none", set(), {y.idx})
                    m.f.update(y=p.f["transpose"], transposed=True)
                    m.reads |= p.reads
        for j, m in enumerate(st):                     # a product that sets z, then z copied into an output
            if m.kind != "mtimes" or m.f["scaled"] not in ("s", "c", "z"):
                continue
            k = next((t for t in range(j + 1, len(st)) if st[t].kind != "none"), None)
            if k is None:
                continue
            o, d = st[k], m.f["dst"]
            if o.kind == "output" and o.f["src"] == d and self._dead_after(k, d.idx):
                if m.f["scaled"] == "z":
                    m.f.update(scaled="s", src=d, into=(o.f["ind"], o.f["off"], True))
                else:
                    m.f.update(into=(o.f["ind"], o.f["off"], False))
                st[k] = S("none")

    # emission ---------------------------------------------------------------
    def layout(self) -> int:
        """Offsets of the work vectors of more than one entry in w, after the called Functions'
        work; returns the entries used."""
        self.offset, at = {}, self.em.callee_work(self.f)
        for idx in sorted(self.size):
            if self.size[idx] > 1:
                self.offset[idx] = at
                at += self.size[idx]
        return at

    def scalar(self, idx: int) -> bool:
        return self.size.get(idx, 0) == 1

    def ptr(self, v: V) -> str:
        if v.ref:
            return f"r{v.idx}"
        return f"(&w{v.idx})" if self.scalar(v.idx) else f"w{v.idx}"

    def at(self, v: V, i) -> str:
        """Entry i of v (a scalar's one entry whatever i)."""
        if not v.ref and self.scalar(v.idx):
            return f"w{v.idx}"
        return f"{self.ptr(v)}[{i}]"

    def copy(self, src: str, n: int, dst: str, ind: str) -> str:
        if n >= 32:
            name = f"casadi_copy_{n}"
            self.em.kernels[name] = copy_kernel(name, n)
            return f"{ind}{name}({src}, {dst});"
        return f"{ind}for (i = 0; i < {n}; ++i) ({dst})[i] = ({src})[i];"

    def render(self) -> str:
        em, f = self.em, self.f
        used = self.layout()
        if used > max(1, f.sz_w()):
            raise Unsupported(f"{f.name()}: work of {used} entries beyond the Function's {f.sz_w()}")
        body = []
        ind = "  "
        st = self.stmts
        j = 0
        while j < len(st):
            s = st[j]
            if s.kind == "elem" and s.f["dst"].n >= 16:     # a run of elementwise passes
                run, t = [s], j + 1
                while t < len(st) and (st[t].kind == "none" or (st[t].kind == "elem" and st[t].f["dst"].n == s.f["dst"].n)):
                    if st[t].kind == "elem":
                        run.append(st[t])
                    t += 1
                out = st[t] if t < len(st) and st[t].kind == "output" else None
                if out is not None and not (out.f["src"].n == s.f["dst"].n and not out.f["src"].ref
                                            and out.f["src"] in [r.f["dst"] for r in run]):
                    out = None
                body.append(self.elementwise_call(run, out, ind))
                j = t + (out is not None)
                continue
            body.append(self.statement(s, ind))
            j += 1
        decl = []
        if any(s.kind == "call" for s in st):
            decl.append(f"  const casadi_real **arg1 = arg + {f.n_in()};")
            decl.append(f"  casadi_real **res1 = res + {f.n_out()};")
        decl.append("  casadi_int i, j;")
        ptrs = [f"*w{i} = w + {o}" for i, o in sorted(self.offset.items())]
        scal = [f"w{i}" for i in sorted(self.size) if self.size[i] == 1]
        refs = sorted({i for s in st if s.kind in ("input", "alias") for i in s.writes})
        for group, pre in ((ptrs, "casadi_real "), (scal, "casadi_real "), ([f"*r{i}" for i in refs], "const casadi_real ")):
            for a in range(0, len(group), 10):
                decl.append(f"  {pre}{', '.join(group[a:a + 10])};")
        voids = ["arg", "res", "iw", "w", "mem", "i", "j"] + [f"w{i}" for i in sorted(self.offset)] \
            + [f"r{i}" for i in refs] + scal
        static = "static " if self.static else ""
        head = (f"/* {f.name()}: {', '.join(f'{f.name_in(i)}[{f.nnz_in(i)}]' for i in range(f.n_in()))} -> "
                f"{', '.join(f'{f.name_out(i)}[{f.nnz_out(i)}]' for i in range(f.n_out()))} */\n"
                f"{static}int {self.cname}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{\n")
        tail = "  " + " ".join(f"(void){v};" for v in voids) + "\n  return 0;\n}\n"
        return head + "\n".join(decl + [b for b in body if b]) + "\n" + tail

    def statement(self, s: S, ind: str) -> str:
        k, f = s.kind, s.f
        if k == "none":
            return ""
        if k == "input":
            self.em.helpers.add("zeros")
            return f"{ind}r{next(iter(s.writes))} = arg[{f['ind']}] ? arg[{f['ind']}] + {f['off']} : ramgen_zeros;"
        if k == "alias":
            return f"{ind}r{f['dst']} = {self.ptr(f['src'])} + {f['off']};"
        if k == "output":
            v, o = f["src"], f"res[{f['ind']}]"
            if v.n == 1:
                return f"{ind}if ({o}) {o}[{f['off']}] = {self.at(v, 0)};"
            return self.copy(self.ptr(v), v.n, f"{o} + {f['off']}", f"{ind}if ({o}) ")
        if k == "scalar":
            return f"{ind}{self.at(f['dst'], 0)} = {f['expr']};"
        if k == "fill":
            d = f["dst"]
            return f"{ind}for (i = 0; i < {d.n}; ++i) {self.ptr(d)}[i] = {literal(f['value'])};"
        if k == "constant":
            d = f["dst"]
            return self.copy(f["name"], d.n, self.ptr(d), ind)
        if k == "copy":
            d, v = f["dst"], f["src"]
            if d.n == 1:
                return f"{ind}{self.at(d, 0)} = {self.at(v, 0)};"
            return self.copy(self.ptr(v), d.n, self.ptr(d), ind)
        if k == "keep":
            return f"{ind}const casadi_real {f['name']} = {self.at(f['value'], 0)};"
        if k == "elem":
            d = f["dst"]
            if d.n == 1:
                return f"{ind}{self.at(d, 0)} = {self.expr(f['op'], [self.at(a, 0) for a in f['args']])};"
            args = [self.at(a, "i") if a.n > 1 else self.at(a, 0) for a in f["args"]]
            return f"{ind}for (i = 0; i < {d.n}; ++i) {self.ptr(d)}[i] = {self.expr(f['op'], args)};"
        if k == "dot":
            self.em.helpers.add("ramgen_dot")
            e = f"ramgen_dot({f['x'].n}, {self.ptr(f['x'])}, {self.ptr(f['y'])})"
            return f"{ind}{self.at(f['dst'], 0)} = {'sqrt(' + e + ')' if f['norm'] else e};"
        if k == "gather":
            return self.gather(s, ind)
        if k == "call":
            lines = [f"{ind}arg1[{i}] = {self.ptr(a) if a else 0};" for i, a in enumerate(f["args"])]
            lines += [f"{ind}res1[{i}] = {self.ptr(r) if r else 0};" for i, r in enumerate(f["res"])]
            lines.append(f"{ind}if ({f['name']}(arg1, res1, iw, w, 0)) return 1;")
            return "\n".join(lines)
        if k == "mtimes":
            return self.mtimes(s, ind)
        if k == "mtimes_ds":
            name = f"casadi_mtimes_dense_sparse_{f['r']}_p{self.em.pattern(f['sp'])}"
            self.em.kernels[name] = dense_sparse_kernel(name, f["r"], f["sp"])
            return f"{ind}{name}({self.ptr(f['x'])}, {self.ptr(f['y'])}, {self.ptr(f['dst'])});"
        if k == "mtimes_sp":
            name = "casadi_mtimes_sparse" + "".join(f"_p{self.em.pattern(p)}" for p in f["sps"])
            self.em.kernels[name] = sparse_kernel(name, *f["sps"])
            return f"{ind}{name}({self.ptr(f['x'])}, {self.ptr(f['y'])}, {self.ptr(f['dst'])});"
        raise Unsupported(k)

    def expr(self, op, args: list[str]) -> str:
        t = ELEMENTWISE[op]
        for h in ("ramgen_sq", "ramgen_sign"):
            if t.startswith(h):
                self.em.helpers.add(h)
        return t.format(*args)

    def mtimes(self, s: S, ind: str) -> str:
        f = s.f
        kind = f["scaled"]
        name = (f"casadi_mtimes_dense_{f['r']}x{f['k']}x{f['c']}{'_scaled' + kind if kind else ''}"
                f"{'_squares' if f['squared'] else ''}{'_yt' if f['transposed'] else ''}{'_ones' if f['ones'] else ''}")
        self.em.kernels[name] = dense_kernel(name, f["r"], f["k"], f["c"], scaled=kind, squared=f["squared"],
                                             transposed=f["transposed"], ones=f["ones"])
        z = self.ptr(f["dst"])
        guard = ""
        if f["into"] is not None:
            o, off, only = f["into"]
            if only:
                z, guard = f"res[{o}] + {off}", f"if (res[{o}]) "
            else:
                z = f"res[{o}] ? res[{o}] + {off} : {z}"
        extra = []
        if kind in ("s", "c"):
            extra.append(self.ptr(f["src"]))
        if kind in ("s", "z"):
            extra.append(f["a"])
        return f"{ind}{guard}{name}({', '.join([self.ptr(f['x']), self.ptr(f['y']), z] + extra)});"

    def gather(self, s: S, ind: str) -> str:
        """Data movement: runs of destination entries from a source at a fixed stride (or
        zeros), runs of runs of one shape as nested loops."""
        f, d = s.f, s.f["dst"]
        runs = []                       # [dst0, src or None, nz0, step, length]
        for j, m in f["mapping"]:
            if runs:
                r = runs[-1]
                if r[0] + r[4] == j:
                    if m is None and r[1] is None:
                        r[4] += 1
                        continue
                    if m is not None and r[1] == m[0]:
                        if r[4] == 1 and m[1] != r[2]:
                            r[3], r[4] = m[1] - r[2], 2
                            continue
                        if r[4] > 1 and m[1] == r[2] + r[3] * r[4]:
                            r[4] += 1
                            continue
            runs.append([j, None, 0, 1, 1] if m is None else [j, m[0], m[1], 1, 1])
        groups = []                     # [run, count, nz stride]
        for r in runs:
            if groups:
                g = groups[-1]
                q = g[0]
                if (r[1] == q[1] and r[3] == q[3] and r[4] == q[4] and r[0] == q[0] + q[4] * g[1]
                        and (g[1] == 1 or r[2] == q[2] + g[2] * g[1])):
                    if g[1] == 1:
                        g[2] = r[2] - q[2]
                    g[1] += 1
                    continue
            groups.append([r, 1, 0])
        out = []
        dp = self.ptr(d)
        for (d0, src, nz0, step, length), count, stride in groups:
            sp = self.ptr(f["srcs"][src]) if src is not None else None
            val = (lambda e: "0.") if src is None else (lambda e: f"{sp}[{e}]")
            if count == 1 and length == 1:
                out.append(f"{ind}{self.at(d, d0)} = {val(nz0) if src is None or not self._scalar_src(f, src) else self.at(f['srcs'][src], 0)};")
            elif count == 1:
                if src is not None and step == 1 and length >= 32:
                    out.append(self.copy(f"{sp} + {nz0}", length, f"{dp} + {d0}", ind))
                else:
                    out.append(f"{ind}for (i = 0; i < {length}; ++i) {dp}[{d0} + i] = {val(f'{nz0} + i * {step}')};")
            else:
                out.append(f"{ind}for (j = 0; j < {count}; ++j) for (i = 0; i < {length}; ++i) "
                           f"{dp}[{d0} + j * {length} + i] = {val(f'{nz0} + j * {stride} + i * {step}')};")
        return "\n".join(out)

    def _scalar_src(self, f, src) -> bool:
        v = f["srcs"][src]
        return not v.ref and self.scalar(v.idx)

    def elementwise_call(self, run: list[S], out: S | None, ind: str) -> str:
        """One function for the elementwise passes ``run`` (and the copy into an output after
        them): element i of every pass reads and writes element i of its vectors only, so each
        entry gets the same operations in the same order with one pass over memory.  One
        restrict parameter per vector, one value parameter per scalar."""
        ptr, written, scal, stmts = {}, set(), {}, []
        for s in run:
            d = s.f["dst"]
            args = []
            for a in s.f["args"]:
                if a.n > 1:
                    key = self.ptr(a)
                    ptr.setdefault(key, f"p{len(ptr)}")
                    args.append(f"{ptr[key]}[i]")
                else:
                    key = self.at(a, 0)
                    scal.setdefault(key, f"s{len(scal)}")
                    args.append(scal[key])
            key = self.ptr(d)
            ptr.setdefault(key, f"p{len(ptr)}")
            written.add(key)
            stmts.append(f"{ptr[key]}[i] = {self.expr(s.f['op'], args)}")
        n = run[0].f["dst"].n
        params = [f"{'' if k in written else 'const '}casadi_real* RAMGEN_RESTRICT {v}" for k, v in ptr.items()] \
            + [f"casadi_real {v}" for v in scal.values()]
        call_args = list(ptr) + list(scal)

        def function(extra: list[str], more: list[str]) -> str:
            even = n - n % 2
            each = " ".join(f"{b};" for b in stmts + extra)
            text = (f"({', '.join(params + more)}) {{\n  casadi_int i;\n  for (i = 0; i < {even}; ++i) {{ {each} }}\n"
                    + (f"  i = {even};\n  {each}\n" if n % 2 else "") + "}\n")
            return self.em.elementwise(text)
        if out is None:
            return f"{ind}{function([], [])}({', '.join(call_args)});"
        o, off = f"res[{out.f['ind']}]", out.f["off"]
        with_copy = function([f"po[i] = {ptr[self.ptr(out.f['src'])]}[i]"], ["casadi_real* RAMGEN_RESTRICT po"])
        return (f"{ind}if ({o}) {with_copy}({', '.join(call_args + [f'{o} + {off}'])}); "
                f"else {function([], [])}({', '.join(call_args)});")


# --------------------------------------------------------------------------- SX

# Straight-line functions longer than this many instructions are compiled without GCC's
# tree-PRE and code hoisting (one pass, on at -O2): its time grows faster than linearly
# in a function's length and it finds nothing in code CasADi has already CSE'd.  Measured
# on the dM-slice products of the 17-DOF tree (96.7 k instructions, one function): gcc 12
# -O2 spends 244 of 269 s in that pass; -O2 -fno-tree-pre -fno-code-hoisting takes 22.5 s
# (-fno-tree-pre alone: the hoisting keeps it over 160 s).  Every function of the shipped
# chains is below the limit, so their C is unchanged.
NO_PRE_INSTRUCTIONS = 20000
NO_PRE_BEGIN = ("#if defined(__GNUC__) && !defined(__clang__)\n#pragma GCC push_options\n"
                "#pragma GCC optimize (\"no-tree-pre\", \"no-code-hoisting\")\n#endif\n")
NO_PRE_END = "#if defined(__GNUC__) && !defined(__clang__)\n#pragma GCC pop_options\n#endif\n"


def without_pre(text: str, instructions: int) -> str:
    """``text`` (C definitions) compiled without tree-PRE where ``instructions`` exceeds
    NO_PRE_INSTRUCTIONS (GCC only; other compilers see the code unchanged)."""
    return NO_PRE_BEGIN + text + NO_PRE_END if instructions > NO_PRE_INSTRUCTIONS else text


def sx_function(f: ca.Function, cname: str, static: bool) -> tuple[str, int, set]:
    """Straight-line C of an SX Function, one assignment per instruction; returns the text,
    the number of scalars it declares and the helpers it uses."""
    names = {getattr(ca, k): k for k in dir(ca) if k.startswith("OP_")}
    helpers, lines, nw = set(), [], 0
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"  a{o[0]} = arg[{i[0]}] ? arg[{i[0]}][{i[1]}] : 0;")
            nw = max(nw, o[0] + 1)
        elif op == ca.OP_OUTPUT:
            lines.append(f"  if (res[{o[0]}]) res[{o[0]}][{o[1]}] = a{i[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"  a{o[0]} = {literal(f.instruction_constant(k))};")
            nw = max(nw, o[0] + 1)
        elif op in ELEMENTWISE:
            t = ELEMENTWISE[op]
            for h in ("ramgen_sq", "ramgen_sign"):
                if t.startswith(h):
                    helpers.add(h)
            lines.append(f"  a{o[0]} = {t.format(*[f'a{x}' for x in i])};")
            nw = max(nw, o[0] + 1)
        else:
            raise Unsupported(f"{f.name()}: no C for SX operation {names.get(op, op)}")
    decl = [f"  casadi_real {', '.join(f'a{v}' for v in range(a, min(a + 12, nw)))};" for a in range(0, nw, 12)]
    head = (f"/* {f.name()} */\n{'static RAMGEN_NOINLINE ' if static else ''}int {cname}(const casadi_real** arg, casadi_real** res, "
            f"casadi_int* iw, casadi_real* w, int mem) {{\n")
    text = head + "\n".join(decl + ["  (void)arg; (void)res; (void)iw; (void)w; (void)mem;"] + lines) + "\n  return 0;\n}\n"
    return without_pre(text, f.n_instructions()), nw, helpers


# --------------------------------------------------------------------------- files

class CCode(str):
    """C text that knows how many scalars its largest SX function declares (the stack
    estimate: the SX functions are never inlined, so one frame of them is live at a time)."""
    scalars: int = 0


class Emitter:
    """The C of a list of Functions (MX ones walked, the SX Functions they call emitted
    as straight-line code), with the kernels they use."""

    def __init__(self):
        self.kernels: dict[str, str] = {}
        self.helpers: set[str] = set()
        self.consts: dict[tuple, str] = {}
        self.patterns: dict[tuple, int] = {}
        self.names: dict[str, str] = {}      # Function name -> C name
        self.work: dict[str, int] = {}       # C name -> entries of w it uses
        self.defs: list[str] = []
        self.zeros = 0
        self.scalars = 0
        self._elementwise: dict[str, str] = {}

    def constant(self, vals: list[float]) -> str:
        key = tuple(float(v).hex() for v in vals)
        if key not in self.consts:
            self.consts[key] = f"ramgen_c{len(self.consts)}"
        return self.consts[key]

    def pattern(self, sp: ca.Sparsity) -> int:
        key = (sp.size1(), sp.size2(), tuple(sp.colind()), tuple(sp.row()))
        return self.patterns.setdefault(key, len(self.patterns))

    def elementwise(self, body: str) -> str:
        if body not in self._elementwise:
            name = f"casadi_elementwise_{len(self._elementwise)}"
            self._elementwise[body] = name
            self.kernels[name] = f"static void {name}{body}"
        return self._elementwise[body]

    def callee_work(self, f: ca.Function) -> int:
        """Entries of w that the Functions f calls use (they get w from its start)."""
        need = 0
        for k in range(f.n_instructions()):
            if f.instruction_id(k) == ca.OP_CALL:
                self.function(f.instruction_MX(k).which_function())
                need = max(need, self.work[self.names[f.instruction_MX(k).which_function().name()]])
        return need

    def function(self, g: ca.Function, cname: str | None = None, static: bool = True) -> str:
        """The C name of Function g, its definition emitted once."""
        if g.name() in self.names:
            return self.names[g.name()]
        cname = cname or f"ramgen_f{len(self.names)}"
        self.names[g.name()] = cname
        if g.is_a("MXFunction"):
            graph = Graph(self, g, cname, static)
            graph.fold()
            text = graph.render()
            self.work[cname] = graph.layout()
        elif g.is_a("SXFunction"):
            text, nw, helpers = sx_function(g, cname, static)
            self.helpers |= helpers
            self.scalars = max(self.scalars, nw)
            self.work[cname] = 0
        else:
            raise Unsupported(f"{g.name()}: a {g.class_name()} has no C here")
        self.defs.append(text)
        return cname

    def source(self, title: str) -> CCode:
        out = [f"/* {title} */\n#include <math.h>\n",
               "#ifndef casadi_real\n#define casadi_real double\n#endif\n",
               "#ifndef casadi_int\n#define casadi_int long long int\n#endif\n",
               "#ifdef __cplusplus\n#define RAMGEN_RESTRICT __restrict\n#else\n#define RAMGEN_RESTRICT restrict\n#endif\n",
               "/* the SX functions keep frames of their own (the headers' stack figure counts one at a time) */\n"
               "#if defined(__GNUC__)\n#define RAMGEN_NOINLINE __attribute__((noinline))\n#else\n#define RAMGEN_NOINLINE\n#endif\n\n"]
        for h in sorted(self.helpers - {"zeros"}):
            out.append(_HELPERS[h])
        if "zeros" in self.helpers:
            out.append(f"static const casadi_real ramgen_zeros[{max(1, self.zeros)}];\n")
        for key, name in self.consts.items():
            vals = [literal(float.fromhex(v)) for v in key]
            rows = ",\n  ".join(", ".join(vals[a:a + 8]) for a in range(0, len(vals), 8))
            out.append(f"static const casadi_real {name}[{len(vals)}] = {{\n  {rows}}};\n")
        out.append("\n")
        out += [self.kernels[k] + "\n" for k in sorted(self.kernels)]
        out += [d + "\n" for d in self.defs]
        code = CCode("".join(out))
        code.scalars = self.scalars
        return code


def graph_c(title: str, functions: list[ca.Function]) -> CCode:
    """C99 for the Functions (MX or SX), each exported under its own name."""
    em = Emitter()
    for f in functions:
        em.function(f, f.name(), static=False)
    return em.source(title)

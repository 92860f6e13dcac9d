"""The C emitted from MX Functions' instruction lists (derive/cgraph.py) against CasADi's own
evaluation, bit for bit: random Functions of products (dense, dense times sparse, onto fresh,
given, scaled and copied accumulators, with squared, transposed and ones operands), elementwise
operations (unary, binary, with scalars, in runs, into outputs), data movement (slices, index
lists, transposes, reshapes, concatenations, repetitions, nonzero assignments), dot products and
norms, and calls of SX Functions.  The C is compiled with the strict flags and run under ASan and
UBSan on heap buffers of exactly the Functions' sizes, so a read or write out of bounds fails."""
from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

import casadi as ca

from ramgen.control.structured import sumsqr
from ramgen.derive import cgraph

CC = shutil.which("gcc")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SAN = ["-O1", "-g", "-fno-omit-frame-pointer", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=0:halt_on_error=1:exitcode=86",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1:exitcode=87"}
DIMS = [1, 2, 3, 4, 5, 7, 16, 17, 20, 33]


class Fuzz:
    """A random MX Function built from a pool of expressions."""

    def __init__(self, rng, name: str, steps: int):
        self.rng, self.ins, self.pool = rng, [], []
        g_x, g_y = ca.SX.sym("x", 3), ca.SX.sym("y", 3)
        self.sx = ca.Function(f"{name}_sx", [g_x, g_y], [ca.sin(g_x) * g_y + g_x[0], ca.sumsqr(g_x - g_y), g_x * 2])
        self.a = self.new(1, 1)
        for _ in range(3):
            self.new(self.dim(), self.dim())
        for _ in range(steps):
            self.step()
        n_out = int(rng.integers(3, 8))
        picks = [self.pool[int(i)] for i in rng.choice(len(self.pool), size=min(n_out, len(self.pool)), replace=False)]
        outs = picks[:-2] + ([ca.vertcat(*[ca.vec(p) for p in picks[-2:]])] if len(picks) >= 2 else picks[-2:])
        self.f = ca.Function(name, self.ins, outs)

    def dim(self) -> int:
        return int(self.rng.choice(DIMS))

    def new(self, r: int, c: int, sp: ca.Sparsity | None = None) -> ca.MX:
        x = ca.MX.sym(f"i{len(self.ins)}", sp if sp is not None else ca.Sparsity.dense(r, c))
        self.ins.append(x)
        if sp is None:
            self.pool.append(x)
        return x

    def pick(self, pred=lambda e: True) -> ca.MX | None:
        got = [e for e in self.pool if e.sparsity().is_dense() and pred(e)]
        return got[int(self.rng.integers(len(got)))] if got else None

    def pick_or_new(self, pred, r: int, c: int) -> ca.MX:
        got = self.pick(pred)
        return got if got is not None else self.new(r, c)

    def like(self, e: ca.MX) -> ca.MX:
        return self.pick_or_new(lambda x: x.shape == e.shape, *e.shape) if self.rng.random() < 0.6 else self.new(*e.shape)

    def step(self):
        rng, e = self.rng, self.pick()
        kind = rng.choice(["unary", "binary", "scalar", "mtimes", "mac", "sparse", "move", "call", "sumsqr",
                           "dot", "setnz", "transposed", "run"])
        a = self.a
        if kind == "unary":
            out = [ca.sin(e), ca.cos(e), ca.tanh(e), ca.fabs(e), ca.sqrt(ca.fabs(e)), -e, e * e, 2 * e,
                   ca.exp(e / 8)][int(rng.integers(9))]
        elif kind == "binary":
            o = self.like(e)
            out = [e + o, e - o, e * o, e / (1 + o * o), ca.fmax(e, o), ca.fmin(e, o), e < o,
                   ca.if_else(e <= o, o, 0)][int(rng.integers(8))]
        elif kind == "scalar":
            out = [a * e, e * a, e / a, e + a, a - e, ca.fmax(e, a)][int(rng.integers(6))]
        elif kind in ("mtimes", "mac", "transposed"):
            r, k = e.shape
            c = self.dim()
            y = self.pick(lambda x: x.shape[0] == k) if rng.random() < 0.5 else None
            y = y if y is not None else self.new(k, c)
            c = y.shape[1]
            if kind == "transposed":
                yt = self.pick_or_new(lambda x: x.shape == (c, k), c, k)
                y = (yt if rng.random() < 0.5 else 2 * yt).T
            if kind == "mtimes":
                out = ca.mtimes(e if rng.random() < 0.7 else e * e, y)
            else:
                z = self.pick_or_new(lambda x: x.shape == (r, c), r, c)
                out = ca.mac(e, y, [z, a * z, z * a, a * (z - 1), 2 * z][int(rng.integers(5))])
                if rng.random() < 0.3:
                    out = 2 * out
        elif kind == "sparse":
            r, k = e.shape
            c = self.dim()
            mask = rng.random((k, c)) < rng.choice([0.2, 0.5, 0.9])
            cols, rows = [0], []
            for j in range(c):
                rows += [i for i in range(k) if mask[i, j]]
                cols.append(len(rows))
            sp = ca.Sparsity(k, c, cols, rows)
            y = ca.MX(sp, self.new(0, 0, ca.Sparsity.dense(sp.nnz(), 1))) if sp.nnz() else ca.MX(k, c)
            z = self.pick(lambda x: x.shape == (r, c))
            out = ca.mac(e, y, z) if z is not None and rng.random() < 0.5 else ca.mtimes(e, y)
        elif kind == "move":
            r, c = e.shape
            i0, i1 = sorted(rng.integers(0, r * c, 2))
            out = [e.T, ca.vec(e)[int(i0):int(i1) + 1], ca.reshape(e, c, r),
                   ca.vertcat(e, self.like(e)), ca.horzcat(e, self.like(e)), ca.repmat(e, 1, 2),
                   ca.vec(e)[[int(v) for v in rng.integers(0, r * c, 1 + int(rng.integers(12)))]],
                   e[int(rng.integers(r)), :], e[:, int(rng.integers(c))]][int(rng.integers(9))]
        elif kind == "call":
            x = self.pick(lambda v: v.numel() >= 3)
            x = ca.vec(x)[:3] if x is not None else self.new(3, 1)
            y = self.pick_or_new(lambda v: v.shape == (3, 1), 3, 1)
            res = self.sx(x, y)
            self.pool += [res[0], res[1]]
            out = res[2] * a
        elif kind == "sumsqr":
            out = sumsqr(e if rng.random() < 0.5 else 2 * e)
        elif kind == "dot":
            o = self.like(e)
            out = [ca.dot(e, o), ca.norm_fro(e)][int(rng.integers(2))]
        elif kind == "setnz":
            out = ca.MX(e) * 1
            n = e.numel()
            idx = sorted({int(v) for v in rng.integers(0, n, 1 + int(rng.integers(min(n, 6))))})
            src = self.pick(lambda v: v.numel() >= len(idx))
            out[idx] = ca.vec(src)[:len(idx)] if src is not None else 0.5
        else:   # a run of elementwise passes on long vectors
            v = self.pick_or_new(lambda x: x.numel() >= 16, 17, 1)
            w = self.like(v)
            out = ((v - w) * a + w) / (1 + v * v)
        self.pool.append(out)


def _driver(fuzzes: list[Fuzz]) -> str:
    """A C program that reads every input (raw doubles, in order) from the file argv[1], calls
    each Function on heap buffers of exactly its sizes and prints every output entry in
    hexadecimal floating point (exact)."""
    lines = ["#include <math.h>", "#include <stdio.h>", "#include <stdlib.h>", "",
             "static double *xmalloc(long long n) {", "  double *p = malloc((size_t)(n > 0 ? n : 1) * sizeof(double));",
             "  if (!p) exit(3);", "  return p;", "}", ""]
    decl = [f"int {z.f.name()}(const double** arg, double** res, long long int* iw, double* w, int mem);" for z in fuzzes]
    body = ["int main(int argc, char **argv) {", "  int k;", "  FILE *in = argc > 1 ? fopen(argv[1], \"rb\") : 0;",
            "  if (!in) return 4;"]
    for z in fuzzes:
        f = z.f
        body.append("  {")
        body.append(f"    const double **arg = malloc({max(1, f.sz_arg())} * sizeof(double*));")
        body.append(f"    double **res = malloc({max(1, f.sz_res())} * sizeof(double*));")
        body.append(f"    long long int *iw = malloc({max(1, f.sz_iw())} * sizeof(long long int));")
        body.append(f"    double *w = xmalloc({f.sz_w()});")
        for i in range(f.n_in()):
            body.append(f"    double *a{i} = xmalloc({f.nnz_in(i)});")
            body.append(f"    if (fread(a{i}, sizeof(double), {f.nnz_in(i)}, in) != {f.nnz_in(i)}) return 5;")
            body.append(f"    arg[{i}] = a{i};")
        for i in range(f.n_out()):
            body.append(f"    double *o{i} = xmalloc({f.nnz_out(i)});")
            body.append(f"    res[{i}] = o{i};")
        body.append(f"    if ({f.name()}(arg, res, iw, w, 0)) return 2;")
        for i in range(f.n_out()):
            body.append(f'    printf("{f.name()} {i}"); for (k = 0; k < {f.nnz_out(i)}; ++k) printf(" %a", o{i}[k]);'
                        ' printf("\\n");')
            body.append(f"    free(o{i});")
        body += [f"    free(a{i});" for i in range(f.n_in())]
        body += ["    free(w); free(iw); free(res); free(arg);", "  }"]
    return "\n".join(lines + decl + body + ["  fclose(in);", "  return 0;", "}", ""])


@pytest.mark.skipif(CC is None, reason="gcc not installed")
def test_random_mx_functions_are_casadi_bit_for_bit(tmp_path):
    rng = np.random.default_rng(20261220)
    fuzzes, vals = [], []
    for t in range(40):
        z = Fuzz(rng, f"fz{t}", steps=int(rng.integers(6, 25)))
        v = []
        for x in z.ins:
            x = rng.normal(size=x.nnz())
            x[rng.random(x.size) < 0.05] = -0.0          # signed zeros
            x[rng.random(x.size) < 0.05] = 0.0
            v.append(x)
        fuzzes.append(z)
        vals.append(v)
    code = cgraph.graph_c("fz: C99 from the Functions' instruction lists (derive/cgraph.py)", [z.f for z in fuzzes])
    assert isinstance(code, cgraph.CCode)
    kinds = ["casadi_mtimes_dense_", "casadi_mtimes_dense_sparse_", "casadi_elementwise_", "_scaleds(", "_scaledc(",
             "_scaledz(", "_squares", "_ones(", "_yt(", "ramgen_dot(", "res1[0]"]
    assert all(k in code for k in kinds), [k for k in kinds if k not in code]   # every kernel and fold exercised
    (tmp_path / "fz.c").write_text(code)
    (tmp_path / "main.c").write_text(_driver(fuzzes))
    np.concatenate([x for v in vals for x in v]).astype("<f8").tofile(tmp_path / "inputs.bin")
    exe = tmp_path / "fz"
    for flags in (["-O2", "-c", "-o", str(tmp_path / "fz.o")], [*SAN, "-o", str(exe), str(tmp_path / "main.c")]):
        p = subprocess.run([CC, *STRICT, *flags, str(tmp_path / "fz.c"), "-lm"], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-3000:]
    r = subprocess.run([str(exe), str(tmp_path / "inputs.bin")], capture_output=True, text=True, timeout=300, env=dict(os.environ, **SAN_ENV))
    assert r.returncode == 0 and "runtime error" not in r.stderr, r.stderr[-3000:]
    got = {}
    for line in r.stdout.splitlines():
        name, i, *xs = line.split(" ")
        got[name, int(i)] = np.array([float.fromhex(x) for x in xs])
    compared = 0
    for z, v in zip(fuzzes, vals):
        ref = z.f(*[ca.DM(s.sparsity(), x) for s, x in zip(z.ins, v)])
        ref = [ref] if z.f.n_out() == 1 else ref
        for i, y in enumerate(ref):
            want = np.array(ca.DM(y).nonzeros())
            c = got[z.f.name(), i]
            assert np.array_equal(c.view(np.uint64), want.view(np.uint64)), (z.f.name(), i, c, want)
            compared += want.size
    assert compared > 5000


class _Long:
    """An MX Function calling one SX Function longer than cgraph.NO_PRE_INSTRUCTIONS, and a
    short one."""

    def __init__(self):
        x, y = ca.SX.sym("x", 4), ca.SX.sym("y", 4)
        acc, outs = x, []
        for _ in range(cgraph.NO_PRE_INSTRUCTIONS // 20):   # ~ 30 instructions each
            acc = ca.sin(acc) * y + acc / (1 + acc * acc)
            outs.append(ca.sum1(acc))
        self.long = ca.Function("long_sx", [x, y], [ca.vertcat(*outs)])
        assert self.long.n_instructions() > cgraph.NO_PRE_INSTRUCTIONS
        self.short = ca.Function("short_sx", [x, y], [x * y])
        X, Y = ca.MX.sym("X", 4), ca.MX.sym("Y", 4)
        self.f = ca.Function("fz_long", [X, Y], [self.long(X, Y), self.short(X, Y) * 2])
        self.ins = [X, Y]


@pytest.mark.skipif(CC is None, reason="gcc not installed")
def test_long_straight_line_functions_skip_tree_pre(tmp_path):
    """A straight-line SX function longer than NO_PRE_INSTRUCTIONS is emitted between GCC's
    push_options / optimize ("no-tree-pre", "no-code-hoisting") / pop_options (guarded for GCC alone), a short
    one is not; the C compiles with the strict flags under gcc (and clang where installed)
    and equals CasADi bit for bit."""
    z = _Long()
    code = cgraph.graph_c("fz_long: C99 (derive/cgraph.py)", [z.f])
    assert code.count('#pragma GCC optimize ("no-tree-pre", "no-code-hoisting")') == 1
    begin = code.index(cgraph.NO_PRE_BEGIN)
    body = code[begin:code.index(cgraph.NO_PRE_END, begin)]
    assert "/* long_sx */" in body and "/* short_sx */" not in body
    from ramgen.derive.emit import casadi_c
    assert cgraph.NO_PRE_BEGIN in casadi_c("m", [z.long]) and cgraph.NO_PRE_BEGIN not in casadi_c("m", [z.short])
    (tmp_path / "fz.c").write_text(code)
    (tmp_path / "main.c").write_text(_driver([z]))
    rng = np.random.default_rng(5)
    vals = [rng.normal(size=4), rng.normal(size=4)]
    np.concatenate(vals).astype("<f8").tofile(tmp_path / "inputs.bin")
    if shutil.which("clang"):   # the guarded pragmas are nothing to clang (-O0: the warnings are the point)
        p = subprocess.run(["clang", *STRICT, "-O0", "-c", "-o", str(tmp_path / "fz.o"), str(tmp_path / "fz.c")],
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-3000:]
    exe = tmp_path / "fz"
    p = subprocess.run([CC, *STRICT, "-O2", "-o", str(exe), str(tmp_path / "main.c"), str(tmp_path / "fz.c"), "-lm"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-3000:]
    r = subprocess.run([str(exe), str(tmp_path / "inputs.bin")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = {}
    for line in r.stdout.splitlines():
        name, i, *xs = line.split(" ")
        got[name, int(i)] = np.array([float.fromhex(x) for x in xs])
    ref = z.f(*[ca.DM(v) for v in vals])
    for i, y in enumerate(ref):
        want = np.array(ca.DM(y).nonzeros())
        assert np.array_equal(got["fz_long", i].view(np.uint64), want.view(np.uint64)), i

"""The C emitter ramgen used before ``derive/cgraph.py``: CasADi's code generator's text,
rewritten with regular expressions (literal-size kernels, folded passes, fused elementwise
loops).  Kept here only as the reference that ``make bench`` times the graph emitter's Panda
step against (benchmarks/bench.py, section 1b); nothing in ramgen imports it.  Its output is
the same operations in the same order (tests/test_structured.py checks the graph emitter's
results bit for bit against CasADi; the bench checks the two builds' torques agree exactly)."""
from __future__ import annotations

import re

import casadi as ca

from ramgen.derive.cgraph import dense_kernel, dense_sparse_kernel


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


_DENSE_SPARSE_CALL = re.compile(r"casadi_mtimes_dense_sparse\((\w+|\(&\w+\)), (\d+), (\w+), (casadi_s\d+), (\w+)\);")


def _sparsity_array(code: str, name: str) -> list[int]:
    """The entries of the sparsity pattern ``static const casadi_int name[n] = {...};``."""
    m = re.search(rf"static const casadi_int {name}\[\d+\] =\s*\{{([^}}]*)\}};", code)
    return [int(v) for v in m.group(1).replace("\n", " ").split(",")]


def _dense_sparse_kernel(name: str, r: int, sp: list[int]) -> str:
    """cgraph.dense_sparse_kernel over a sparsity read from CasADi's compressed-column array
    (k, c, column offsets, row of each nonzero)."""
    k, c = sp[0], sp[1]
    return dense_sparse_kernel(name, r, ca.Sparsity(k, c, sp[2:3 + c], sp[3 + c:]))


def _z_mark(z: str, kind: str, *args: str) -> str:
    """z marked as set by a folded pass of ``kind`` ("s": s a, "z": z a in place, "c": a copy
    of s) with the kernel's extra arguments."""
    return f"{z}{_SCALED}{kind}" + "".join(f"{_SCALED}{a}" for a in args)


def _z_fold(z: str) -> tuple[str, str, list[str]]:
    """(z, kind, extra arguments) of a product's z as ``_z_mark`` marked it ("" and [] if not)."""
    z, *rest = z.split(_SCALED)
    return (z, rest[0], rest[1:]) if rest else (z, "", [])


def _scaled_products(code: str) -> str:
    """A scaling pass ``for (i=0, rr=z, cr=s; i<n; ++i) (*rr++) = ((*cr++)*a);`` (or a*s), or a
    copy ``casadi_copy(s, n, z)``, that a dense product onto the whole of z follows, folded
    into that product (``_fold``'s conditions): the kernel adds its first products to s[j] * a
    (or s[j]), the value z[j] held (``dense_kernel(..., scaled="s")``, "z" for a pass in
    place, s = z, "c" for a copy).  The pass becomes the declaration of a constant that keeps
    a's value (CasADi reuses scalars)."""
    count = [0]

    def parse(ln):
        m, c = _SCALE.match(ln), _COPY_LINE.match(ln)
        if m:
            return m.group(1), m.group(2), (int(m.group(3)), m.group(4) or m.group(5))
        if c and c.group(1) != c.group(3):
            return c.group(3), c.group(1), (int(c.group(2)), None)
        return None

    def fits(p, z, src, info):
        return p.group(6) == z and int(p.group(2)) * int(p.group(5)) == info[0] and z not in (p.group(1), p.group(4))

    def rewrite(ln, call, p, z, src, info):
        ind, a = ln[:len(ln) - len(ln.lstrip())], info[1]
        if a is None:       # a copy: z = s + x y
            first, marked = f"{ind}(void){z};", _z_mark(z, "c", src)
        else:
            keep = f"ramgen_scale{count[0]}"
            count[0] += 1
            first = f"{ind}const casadi_real {keep} = {a};"
            marked = _z_mark(z, "z", keep) if src == z else _z_mark(z, "s", src, keep)
        return first, call[:p.start(6)] + marked + call[p.end(6):]
    return _fold(code, parse, fits, rewrite, window=80, dead_after=False)


def _fold(code: str, parse, fits, rewrite, window: int, dead_after: bool) -> str:
    """The frame of the folds of a pass into the dense product that consumes its result.  For
    each line ``parse`` takes, giving (t, s, info) -- the work vector the pass sets, the one
    it reads, the rest --, the first dense product within ``window`` lines that ``fits(p, t,
    s, info)`` takes, with no line between that names t or writes s (an input's ``wr``
    pointer is read-only: only its reassignment counts; the Functions called between write
    their outputs only, named where they are set, never the caller's work vectors); with
    ``dead_after``, the first line after the product that names t must set t without reading
    it (CasADi reuses a work vector only once its producer is dead: the product was t's one
    consumer).  ``rewrite(line, product, p, t, s, info)`` gives the two lines anew."""
    lines = code.split("\n")
    for i, ln in enumerate(lines):
        got = parse(ln)
        if got is None:
            continue
        t, src, info = got
        between = re.compile(_named(t) + (rf"|\b{src}\s*=[^=]" if src.startswith("wr") and src != t
                                          else "|" + _named(src)))
        for j in range(i + 1, min(i + window, len(lines))):
            p = _DENSE_CALL.search(lines[j])
            if p and fits(p, t, src, info):
                if not dead_after or _dead_after(lines, j, t):
                    lines[i], lines[j] = rewrite(ln, lines[j], p, t, src, info)
                break
            if between.search(lines[j]) or "return 0;" in lines[j] or lines[j].startswith("}"):
                break
    return "\n".join(lines)


def _named(w: str) -> str:
    """A pattern for the work vector w where a line names it, also as a fold marked it."""
    return rf"\b{w}(?![0-9A-Za-z])"


def _dead_after(lines: list[str], j: int, t: str) -> bool:
    """Whether the first line after line j that names t sets it without reading it (or the
    function ends first)."""
    word = re.compile(_named(t))
    after = next((ln for ln in lines[j + 1:] if word.search(ln) or ln.startswith("}")), "}")
    return after.startswith("}") or _sets_only(after, t)


_ELEMENTWISE = re.compile(r"^( +)for \(i=0, rr=(w\w+)(?:, cr=(w\w+))?(?:, cs=(w\w+))?; i<(\d+); \+\+i\) ([^{};]+);$",
                          re.M)
_ELEMENT_REFS = (("rr", re.compile(r"\(\*rr\+\+\)|\*rr\+\+")), ("cr", re.compile(r"\(\*cr\+\+\)|\*cr\+\+")),
                 ("cs", re.compile(r"\(\*cs\+\+\)|\*cs\+\+|\bcs\[i\]")))


def _elementwise_kernels(code: str, kernels: dict) -> str:
    """CasADi's elementwise loops over n >= 16 entries (lines ``_ELEMENTWISE`` matches) as calls
    of static functions with restrict parameters and an even trip count (the last odd entry
    after it), which gcc and clang vectorize at -O2: the walking pointers of CasADi's loops
    they cannot tell apart, and a restrict pointer declared in a block of the caller gcc does
    not use to rule out overlap between a work vector, an input and an output.  A run of
    adjacent loops over the same n, with the copy of one of their vectors into an output that
    may follow them (``if (res[k]) casadi_copy(w, n, res[k]+o);``), becomes one function whose
    body is theirs in their order: element i of every loop reads and writes element i of its
    vectors only, so each entry gets the same operations in the same order (bit for bit), with
    one pass over memory instead of one per loop.  One parameter per vector (a loop's output
    that a later one reads is the same pointer; the vectors are distinct work vectors,
    read-only input pointers and the output) and per scalar.  With a copy: the function with
    it where the output is asked for, the one without it where not.  Identical bodies share a
    function (``kernels``: name -> definition)."""
    lines, out, i = code.split("\n"), [], 0
    while i < len(lines):
        m = _ELEMENTWISE.match(lines[i])
        run = [m] if m and int(m.group(5)) >= 16 else []
        while run and i + len(run) < len(lines):
            nxt = _ELEMENTWISE.match(lines[i + len(run)])
            if not nxt or nxt.group(5) != run[0].group(5):
                break
            run.append(nxt)
        c = _out_copy(lines[i + len(run)]) if run and i + len(run) < len(lines) else None
        if c and (int(c.group(3)) != int(run[0].group(5)) or c.group(2) not in {r.group(2) for r in run}):
            c = None
        call = _loop_call(run, c, kernels) if run else None
        if call is None:
            out.append(lines[i])
            i += 1
            continue
        out.append(call)
        i += len(run) + (c is not None)
    return "\n".join(out)


def _loop_call(run, copy, kernels: dict) -> str | None:
    """The call of one function for the elementwise loops ``run`` and the output copy ``copy``
    after them (``_elementwise_kernels``), or None where a loop does not fit."""
    ptr, written, stmts, walkers = {}, set(), [], {}
    for m in run:
        names = {"rr": m.group(2), "cr": m.group(3), "cs": m.group(4)}
        if names["rr"].startswith("wr"):
            return None
        written.add(names["rr"])
        body = m.group(6)
        for key, pat in _ELEMENT_REFS:
            if names[key] is not None:
                ptr.setdefault(names[key], f"p{len(ptr)}")
                walkers.setdefault(key, names[key])
                body = pat.sub(f"{ptr[names[key]]}[i]", body)
        if re.search(r"\b(rr|cr|cs)\b", body):
            return None
        stmts.append(body)
    scalars = list(dict.fromkeys(re.findall(r"\bw\w*\b", " ".join(stmts))))
    if any(w.startswith("wr") or w in ptr for w in scalars):
        return None
    sub = {w: f"s{k}" for k, w in enumerate(scalars)}
    stmts = [re.sub(r"\bw\w*\b", lambda t: sub[t.group(0)], b) for b in stmts]
    ind, n = run[0].group(1), int(run[0].group(5))
    walk = " ".join(["(void)i;"] + [f"{k}={w}; (void){k};" for k, w in walkers.items()])   # (all its loops may go)
    params = [f"{'' if w in written else 'const '}casadi_real* RAMGEN_RESTRICT {v}" for w, v in ptr.items()] \
        + [f"casadi_real s{k}" for k in range(len(scalars))]
    args = list(ptr) + scalars

    def function(extra: list[str], more: list[str]) -> str:
        even = n - n % 2
        each = " ".join(f"{b};" for b in stmts + extra)
        body = (f"({', '.join(params + more)}) {{\n  casadi_int i;\n  for (i = 0; i < {even}; ++i) {{ {each} }}\n"
                + (f"  i = {even};\n  {each}\n" if n % 2 else "") + "}\n")
        for name, text in kernels.items():
            if name.startswith("casadi_elementwise_") and text.endswith(body):
                return name
        name = f"casadi_elementwise_{sum(k.startswith('casadi_elementwise_') for k in kernels)}"
        kernels[name] = f"static void {name}{body}"
        return name
    if copy is None:
        return f"{ind}{walk} {function([], [])}({', '.join(args)});"
    k, src, off = copy.group(4), copy.group(2), copy.group(5)
    target = f"res[{k}]" + (f"+{off}" if off else "")
    with_copy = function([f"po[i] = {ptr[src]}[i]"], ["casadi_real* RAMGEN_RESTRICT po"])
    return (f"{ind}{walk} if (res[{k}]) {with_copy}({', '.join(args + [target])}); "
            f"else {function([], [])}({', '.join(args)});")


_COPY_CALL = re.compile(r"casadi_copy\((w\w+), (\d+), ([^;()]+(?:\[\d+\])?(?:\+\d+)?)\);")


_SQUARE = re.compile(r"^ +for \(i=0, rr=(w\w+), cs=(w\w+); i<(\d+); \+\+i\) \*rr\+\+ = casadi_sq\( \*cs\+\+ \);$")
_SQUARED = "__squares_of_"   # marks a product whose x a squaring pass set (``_squared_operands``)


def _sets_only(line: str, w: str) -> bool:
    """Whether ``line``, which names the work vector w, sets w without reading it: an
    elementwise, transposing or gathering loop into it from other vectors, a clear or fill,
    a copy into it, a product onto a scaled copy of another vector (``_scaled_products``), or
    a Function call's output."""
    t = line.strip()
    m = _ELEMENTWISE.match(line)
    if m and m.group(2) == w:
        return w not in (m.group(3), m.group(4)) and re.match(r"\(?\*rr\+\+\)?\s*=[^=]", m.group(6)) is not None
    if re.match(rf"for \(i=0, rr={w}, cs=(w\w+); i<\d+; \+\+i\) for \(j=0; j<\d+; \+\+j\) rr\[i\+j\*\d+\] = \*cs\+\+;$", t):
        return True                                   # a transpose into w
    if re.match(rf"for \(cii=casadi_s\d+, rr={w}, cs=(w\w+);", t):
        return re.match(rf"for \(cii=casadi_s\d+, rr={w}, cs={w}\b", t) is None     # a gather
    if re.match(rf"casadi_(clear|fill)\({w}, ", t) or re.match(rf"casadi_copy\((w\w+), \d+, {w}\);$", t):
        return not t.startswith(f"casadi_copy({w},")
    p = _DENSE_CALL.search(t)
    if p and _z_fold(p.group(6))[:2] in ((w, "s"), (w, "c")):
        return w not in (p.group(1), p.group(4))      # a product onto a (scaled) copy of another vector
    return re.match(rf"res1\[\d+\]={w};$", t) is not None   # a Function call's output


def _void(line: str, t: str) -> str:
    """A dropped pass, fill or copy that set t, as ``(void)t;`` at its indent (t's declaration
    stays)."""
    return f"{line[:len(line) - len(line.lstrip())]}(void){t};"


def _squared_operands(code: str) -> str:
    """A squaring pass ``for (i=0, rr=t, cs=s; i<n; ++i) *rr++ = casadi_sq( *cs++ );`` whose one
    consumer is the dense product that follows with x = t (a sum of squares: ``ramgen.control.laws.
    sumsqr``), folded into that product (``_fold``'s conditions): the kernel squares s itself
    (``dense_kernel(..., squared=True)``); the pass becomes ``(void)t;``."""
    def parse(ln):
        m = _SQUARE.match(ln)
        return (m.group(1), m.group(2), int(m.group(3))) if m else None

    def fits(p, t, src, n):
        return p.group(1) == t and int(p.group(2)) * int(p.group(3)) == n \
            and not {t, src} & {p.group(4), _z_fold(p.group(6))[0]}

    def rewrite(ln, call, p, t, src, n):
        return _void(ln, t), call[:p.start(1)] + f"{t}{_SQUARED}{src}" + call[p.end(1):]
    return _fold(code, parse, fits, rewrite, window=20, dead_after=True)


_FILL1 = re.compile(r"^ +casadi_fill\((w\w+), (\d+), 1\.\);$")
_ONES = "__ones"   # marks a product whose y a fill set to ones (``_ones_operands``)


def _ones_operands(code: str) -> str:
    """A fill with ones ``casadi_fill(t, n, 1.);`` whose one consumer is the dense product that
    follows with y = t (the ones vector of a sum: ``ramgen.control.laws.sumsqr``), folded into that
    product (``_fold``'s conditions): the kernel adds x's entries (or their squares) without
    multiplying them by one (``dense_kernel(..., ones=True)``); the fill becomes ``(void)t;``."""
    def parse(ln):
        m = _FILL1.match(ln)
        return (m.group(1), m.group(1), int(m.group(2))) if m else None

    def fits(p, t, src, n):
        return p.group(4) == t and int(p.group(3)) * int(p.group(5)) == n \
            and t not in (p.group(1).split(_SQUARED)[-1], _z_fold(p.group(6))[0])

    def rewrite(ln, call, p, t, src, n):
        return _void(ln, t), call[:p.start(4)] + f"{t}{_ONES}" + call[p.end(4):]
    return _fold(code, parse, fits, rewrite, window=20, dead_after=True)


_TRANSPOSE = re.compile(r"^ +for \(i=0, rr=(w\w+), cs=(w\w+); i<(\d+); \+\+i\) for \(j=0; j<(\d+); \+\+j\) "
                        r"rr\[i\+j\*\3\] = \*cs\+\+;$")
_TRANSPOSED = "__transpose_of_"   # marks a product whose y a transposing pass set


def _transposed_operands(code: str) -> str:
    """A transposing pass ``for (i=0, rr=t, cs=s; i<a; ++i) for (j=0; j<b; ++j) rr[i+j*a] =
    *cs++;`` (t = s^T, s b x a) whose one consumer is the dense product that follows with
    y = t, folded into that product (``_fold``'s conditions): the kernel reads y's entries
    from s (they are scalars there, one per column of x, so the stride costs nothing); the
    pass becomes ``(void)t;``."""
    def parse(ln):
        m = _TRANSPOSE.match(ln)
        return (m.group(1), m.group(2), (int(m.group(3)), int(m.group(4)))) if m else None

    def fits(p, t, src, ab):
        return p.group(4) == t and (int(p.group(3)), int(p.group(5))) == ab \
            and t != p.group(1).split(_SQUARED)[-1] and _z_fold(p.group(6))[0] not in (t, src)

    def rewrite(ln, call, p, t, src, ab):
        return _void(ln, t), call[:p.start(4)] + f"{t}{_TRANSPOSED}{src}" + call[p.end(4):]
    return _fold(code, parse, fits, rewrite, window=20, dead_after=True)


_ANY_OUT_COPY = re.compile(r"^ +(?:if \(res\[(\d+)\]\) )?casadi_copy\((w\w+), (\d+), res\[(\d+)\](?:\+(\d+))?\);$")


def _out_copy(line: str):
    """The match of a copy into an output, ``if (res[k]) casadi_copy(w, n, res[k]+o);`` or the
    same unguarded (casadi_copy does nothing for a null output), or None: groups 2 (w), 3 (n),
    4 (k), 5 (o or None)."""
    m = _ANY_OUT_COPY.match(line)
    return m if m and m.group(1) in (None, m.group(4)) else None
_INTO = "__into_res_"   # marks a product that writes its result into an output (``_output_products``)


def _output_products(code: str) -> str:
    """A product that sets its whole z from another vector (onto a scaled copy or a copy of
    it: ``_scaled_products``) followed by the copy of z into an output, ``if (res[i])
    casadi_copy(z, n, res[i]+o);`` (or the same unguarded: casadi_copy does nothing for a null
    output), with z dead after it: the product writes the output itself (into z if the output
    is not asked for) and the copy goes.  A product that scaled z in place (z = z a + x y)
    writes z a + x y into the output where it is asked for, and nothing where not."""
    lines = code.split("\n")
    for j in range(len(lines) - 1):
        p, c = _DENSE_CALL.search(lines[j]), _out_copy(lines[j + 1])
        if not (p and c):
            continue
        z, kind, extra = _z_fold(p.group(6))
        if kind not in ("s", "c", "z") or c.group(2) != z or int(c.group(3)) != int(p.group(2)) * int(p.group(5)) \
                or not _dead_after(lines, j + 1, z):
            continue
        mark = f"{_INTO}{c.group(4)}_{c.group(5) or 0}"
        if kind == "z":    # z = z a + x y in place: the output = z a + x y, where it is asked for
            lines[j] = lines[j][:p.start(6)] + _z_mark(z, "s", z, *extra) + mark + "_only" + lines[j][p.end(6):]
        else:
            lines[j] = lines[j][:p.end(6)] + mark + lines[j][p.end(6):]
        lines[j + 1] = _void(lines[j + 1], z)
    return "\n".join(lines)


def specialize_kernels(code: str) -> str:
    """Literal-size kernels in CasADi's C.  Each dense product call casadi_mtimes_dense(x, r,
    k, y, c, z, 0) becomes a call of a kernel for those sizes (``_dense_kernel``; the generic
    kernel's loop order, row-strided dot products, neither vectorizes nor pipelines).  The
    operands are distinct work vectors (an MX product writes z, reads x and y), which the
    kernels' restrict qualifiers state; a call whose z is x or y is left as it is.  A copy of
    32 or more entries out of a work vector, casadi_copy(w, n, y), likewise becomes a copy of n
    entries (a loop the compiler turns into a block move), and an elementwise loop, or a run
    of them, a function call (``_elementwise_kernels``).  A scaling pass that sets a product's z just before it is folded
    into the product's kernel (``_scaled_products``), and a squaring pass whose one consumer
    is a product, likewise (``_squared_operands``), and a transposing pass whose one consumer
    is a product's y (``_transposed_operands``); a product that sets its z then writes the
    output z was copied into (``_output_products``)."""
    kernels = {}

    def sub(m):
        x, r, k, y, c, z = m.groups()
        if z in (x, y):
            return m.group(0)
        z, into = (z.split(_INTO) + [""])[:2]
        z, kind, extra = _z_fold(z)
        guard = ""
        if into:       # the output itself, or z when it is not asked for (or nothing: "only")
            out, off, *only = into.split("_")
            if only:
                z, guard = f"res[{out}] + {off}", f"if (res[{out}]) "
            else:
                z = f"res[{out}] ? res[{out}] + {off} : {z}"
        squared, transposed, ones = _SQUARED in x, _TRANSPOSED in y, y.endswith(_ONES)
        x, y = x.split(_SQUARED)[-1], y.split(_TRANSPOSED)[-1].removesuffix(_ONES)
        name = (f"casadi_mtimes_dense_{r}x{k}x{c}{'_scaled' + kind if kind else ''}{'_squares' if squared else ''}"
                f"{'_yt' if transposed else ''}{'_ones' if ones else ''}")
        kernels[name] = dense_kernel(name, int(r), int(k), int(c), scaled=kind, squared=squared, transposed=transposed,
                                      ones=ones)
        return f"{guard}{name}({x}, {y}, {', '.join([z, *extra])});"

    def dense_sparse(m):
        x, r, y, sp, z = m.groups()
        if z in (x, y):
            return m.group(0)
        name = f"casadi_mtimes_dense_sparse_{r}_{sp}"
        kernels[name] = _dense_sparse_kernel(name, int(r), _sparsity_array(code, sp))
        return f"{name}({x}, {y}, {z}); (void){sp};"   # (the pattern is literal in the kernel)

    def copy(m):
        x, n, y = m.group(1), int(m.group(2)), m.group(3)
        if n < 32 or x == y:
            return m.group(0)
        name = f"casadi_copy_{n}"
        kernels[name] = (f"static void {name}(const casadi_real* RAMGEN_RESTRICT x, casadi_real* RAMGEN_RESTRICT y) {{\n"
                         f"  casadi_int i;\n  if (y) for (i = 0; i < {n}; ++i) y[i] = x[i];\n}}\n")
        return f"{name}({x}, {y});"

    folded = _output_products(_ones_operands(_transposed_operands(_squared_operands(_scaled_products(code)))))
    out = _elementwise_kernels(_DENSE_SPARSE_CALL.sub(dense_sparse, _DENSE_CALL.sub(sub, folded)), kernels)
    out = _COPY_CALL.sub(copy, out)
    if not kernels:
        return out
    at = out.index("\nCASADI_SYMBOL_EXPORT ")
    block = ("\n/* kernels with literal sizes (ramgen derive/emit.py, specialize_kernels) */\n"
             "#ifdef __cplusplus\n#define RAMGEN_RESTRICT __restrict\n#else\n#define RAMGEN_RESTRICT restrict\n"
             "#endif\n\n" + "\n".join(kernels[k] for k in sorted(kernels)))
    return out[:at] + block + out[at:]


def kernel_scalars(code: str) -> int:
    """Number of scalar locals CasADi declares in a generated kernel (casadi_real a0, ...)."""
    return sum(len(re.findall(r"\ba\d+\b", line)) for line in code.splitlines()
               if line.strip().startswith("casadi_real a"))


def generate(robot_file, out) -> None:
    """The robot's generated folder under out, its C from this emitter."""
    from ramgen.derive import emit, generate as gen
    saved = emit.casadi_c, emit.kernel_scalars
    emit.casadi_c, emit.kernel_scalars = casadi_c, kernel_scalars
    try:
        gen.generate([robot_file], out)
    finally:
        emit.casadi_c, emit.kernel_scalars = saved

"""The structured step's building blocks (``ramgen/control/code.py``'s ``Structured``): MX
linear algebra that the C code generator emits as loops, and the small SX Functions it calls.

* sums of squares as independent partial sums (``sumsqr``);
* the staircase product P W^T of a serial chain's regressor (``staircase_product``,
  ``regressor_staircase``);
* the BGF period's Cholesky factor (``bgf_factor``);
* the coupling regressor from the dM/dtheta_d slices (``coupling_regressor``,
  ``coupling_columns``) and, on a coupling grid, its products without forming it
  (``coupling_grid``, ``grid_coupling``);
* model Functions with cos q and sin q as inputs, computed once per step (``trig_inputs``).
"""
from __future__ import annotations

import casadi as ca

from ramgen.model.loader import GeneratedModel


def sumsqr(x):
    """|x|_F^2.  SX, and short MX: ca.sumsqr.  A long MX vector or matrix (structured steps):
    the squares as an R x C matrix (R a divisor of the size, at most 48) times a ones vector,
    then the R partial sums added: CasADi's own sum is one serial chain of additions, which
    runs at an addition's latency; the product's rows are independent and vectorize."""
    N = x.numel()
    R = max((r for r in range(8, 49) if N % r == 0), default=0) if isinstance(x, ca.MX) and N >= 64 else 0
    if not R:
        return ca.sumsqr(x)
    X = ca.reshape(x * x, R, N // R)
    return ca.mtimes(ca.MX.ones(1, R), ca.mtimes(X, ca.MX.ones(N // R, 1)))


def staircase_product(P, W, first=None):
    """P W^T, row j of W taken from column first[j] on (its entries before are structural
    zeros): P times the sparse matrix of those entries of W^T (one gather), which the C code
    generator emits as a dense-sparse product over the structural nonzeros alone.  A serial
    chain's regressor is such a staircase (joint j's torque does not depend on the links
    before j): on the Panda 190 of W_d's 301 entries, so 37 % fewer multiply-adds than the full
    product.  Without ``first``, or where the staircase saves less than a quarter (a planar
    chain saves 11-14 %, less than the gather costs), the full product.  The state's W1 and W2
    keep those zeros (the C API's init zeroes them and the filter updates keep them); a value
    written there by hand is not read by this product."""
    W = ca.densify(W)
    r, k = W.size1(), W.size2()
    if first is None or sum(k - f for f in first) > 0.75 * r * k:
        return ca.mtimes(P, W.T)
    rows = [c for f in first for c in range(f, k)]
    colind = [0]
    for f in first:
        colind.append(colind[-1] + k - f)
    nz = W.nz[[j + r * c for j, f in enumerate(first) for c in range(f, k)]]
    return ca.mtimes(P, ca.MX(ca.Sparsity(k, r, colind, rows), nz))


def regressor_staircase(gm: GeneratedModel, names=("Ya", "Yb")) -> list[int]:
    """Per row, the first column where any of the regressors ``names`` (Functions of q, qd) is
    structurally nonzero: the entries before it are exactly zero for every state."""
    q, qd = ca.SX.sym("q", gm.n), ca.SX.sym("qd", gm.n)
    first = [len(gm.theta_d)] * gm.n
    for nm in names:
        S = ca.sparsify(gm.f(nm)(q, qd)).sparsity()
        for i, j in zip(S.row(), S.get_col()):
            first[i] = min(first[i], j)
    return first


def _chol_lower(A):
    """Cholesky factor L (A = L L^T) of a symmetric positive definite SX matrix, from its
    lower triangle."""
    r = A.size1()
    L = [[ca.SX(0)] * r for _ in range(r)]
    for j in range(r):
        d = A[j, j] - sum((L[j][k] ** 2 for k in range(j)), ca.SX(0))
        L[j][j] = ca.sqrt(d)
        for i in range(j + 1, r):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), ca.SX(0))) / L[j][j]
    return L


def _tri_inv_lower(L):
    """Inverse of a lower-triangular SX matrix given as rows (forward substitution)."""
    r = len(L)
    X = [[ca.SX(0)] * r for _ in range(r)]
    for j in range(r):
        X[j][j] = 1 / L[j][j]
        for i in range(j + 1, r):
            X[i][j] = -sum((L[i][k] * X[k][j] for k in range(j, i)), ca.SX(0)) / L[i][i]
    return X


def _rows(X) -> ca.SX:
    return ca.vertcat(*[ca.horzcat(*row) for row in X])


def bgf_factor(r: int) -> ca.Function:
    """L^-T of S = a R^-1 + Q = L L^T (R, S symmetric positive definite, r x r), with R^-1
    from R's own Cholesky factor: the structured BGF period's only factorization.  L^-T is
    upper triangular, and sparse so (PW L^-T over its r (r + 1) / 2 entries)."""
    R, Q, a = ca.SX.sym("R", r, r), ca.SX.sym("Q", r, r), ca.SX.sym("a")
    Ri = _rows(_tri_inv_lower(_chol_lower(R)))
    S = a * ca.mtimes(Ri.T, Ri) + Q
    Li = _rows(_tri_inv_lower(_chol_lower(S)))
    return ca.Function(f"bgf_factor_{r}", [R, Q, a], [ca.sparsify(Li.T)], ["R", "Q", "a"], ["LiT"])


def coupling_regressor(gm: GeneratedModel, q, Yk, G, call):
    """Ybar_dr(q, qd, G) from the dM/dtheta_d slices (a generated Function) and W = G Y_k(q, qd)
    (``coupling_columns``); ``call(f, *args)`` evaluates the Functions of q."""
    return coupling_columns(call(_sparse_slices(gm), q), ca.mtimes(G, Yk), _first_pairs(gm), gm.n)


def coupling_columns(dM, W, pairs, n: int):
    """The coupling regressor's columns dM_i W e_j, one per coupling entry, from its first
    (slice, column) pair ``(i, j)`` (merged entries share one column): P_i = dM_i W for every
    slice an entry uses, then the entries' columns picked from the P_i.  dM is the slices side
    by side (n x n p_d), W = G Y_k (n x p_k).  The generator's Ybar_dr Function is built by it
    too (derive/spatial.py)."""
    pk = W.size2()
    slices = sorted({i for i, _ in pairs})
    pos = {i: k for k, i in enumerate(slices)}
    P = ca.horzcat(*[ca.mtimes(dM[:, i * n:(i + 1) * n], W) for i in slices])
    return P[:, [pos[i] * pk + j for i, j in pairs]]


def _first_pairs(gm: GeneratedModel) -> list[tuple[int, int]]:
    return [(int(e["pairs"][0][0]), int(e["pairs"][0][1])) for e in gm.manifest["coupling"]]


def coupling_grid(gm: GeneratedModel) -> list[int] | None:
    """The slices I when the coupling entries are exactly the grid I x {0..p_k-1}, slice-major
    (one pair each, none merged: a spatial arm whose every mass-matrix parameter meets every
    kinematic column); else None."""
    pk = len(gm.theta_k)
    if pk == 0:
        return None
    pairs = _first_pairs(gm)
    if any(len(e["pairs"]) != 1 for e in gm.manifest["coupling"]) or len(pairs) % pk:
        return None
    slices = [pairs[k * pk][0] for k in range(len(pairs) // pk)]
    return slices if pairs == [(i, j) for i in slices for j in range(pk)] else None


def grid_coupling(gm: GeneratedModel, grid: list[int], q, Yk, G, th_dk, s_q, norm: bool, call):
    """(Ybar theta_dk, Ybar^T s_q, |Ybar|_F^2 or None, step) of the coupling regressor
    Ybar_dr(q, qd, G) on a coupling grid (``coupling_grid``), Ybar never formed; ``step`` is
    (c, base) -> base + c Ybar^T s_q, the product accumulated onto base with c applied to the
    small factor (theta_dk's step).  ``call(f, *args)`` evaluates the Functions of q.

    Column (i, j) of Ybar is dM_i W e_j, W = G Y_k; with Theta = theta_dk as a p_k x |I|
    matrix and dM_I = [dM_i]_{i in I} (n x n|I|),
      Ybar theta_dk = dM_I vec(W Theta),
      Ybar^T s_q    = vec(W^T [dM_i s_q]_i)      (dM_i symmetric: [dM_i s_q]_i from s_q^T dM_I),
      |Ybar|_F^2    = sum_i |dM_i W|_F^2 = <dM_I dM_I^T, W W^T>,
    about 2 n p_k |I| multiply-adds for the products instead of the n p_k nnz(dM) of forming
    Ybar and 3 n p_k |I| of using it; the products with dM_I, and dM_I itself, are one SX
    Function of (q, vec(W Theta), s_q) (``_slice_products``).  Where G has structurally zero
    columns (the bounded resolution: qdr depends on the primary task's x only) W = G_r Y_r has
    rank r = the used columns, and W Theta, W^T X and W W^T go through the r-row factor
    (r (n + p_k) |I| multiply-adds each instead of n p_k |I|)."""
    n, pk, nI = gm.n, len(gm.theta_k), len(grid)
    Th = ca.reshape(th_dk, pk, nI)
    cols = sorted(set(G.sparsity().get_col()))
    if len(cols) < min(n, pk):
        Gr, Yr = ca.densify(G[:, cols]), ca.densify(Yk[cols, :])
        WTh, L, WWt = ca.mtimes(Gr, ca.mtimes(Yr, Th)), Yr.T, ca.mtimes([Gr, ca.mtimes(Yr, Yr.T), Gr.T])
        right = lambda X: ca.mtimes(Gr.T, X)   # noqa: E731  W^T X = Y_r^T (G_r^T X)
    else:
        W = ca.mtimes(ca.densify(G), ca.densify(Yk))
        WTh, L, WWt = ca.mtimes(W, Th), W.T, ca.mtimes(W, W.T)
        right = lambda X: X   # noqa: E731
    out = call(_slice_products(gm, tuple(grid), norm), q, ca.vec(WTh), s_q)
    nrm2 = ca.dot(out[2], WWt) if norm else None
    R = right(ca.reshape(out[1], n, nI))
    return (out[0], ca.vec(ca.mtimes(L, R)), nrm2,
            lambda c, base: ca.vec(ca.mac(L, c * R, ca.reshape(base, pk, nI))))


def _slice_products(gm: GeneratedModel, grid: tuple, norm: bool) -> ca.Function:
    """(dM_I v, s^T dM_I[, dM_I dM_I^T]) as one straight-line SX Function of (q, v, s), dM_I the
    used dM slices side by side (n x n|I|): the slices never leave it, and the sparse
    products (latency-bound scattered sums in C) are straight-line code over the slices'
    nonzeros; of the Gram matrix only the upper triangle is formed."""
    n = gm.n
    q = ca.SX.sym("q", n)
    dM = _sparse_slices(gm)(q)
    A = ca.horzcat(*[dM[:, i * n:(i + 1) * n] for i in grid])
    v, s = ca.SX.sym("v", A.size2()), ca.SX.sym("s", n)
    outs = [ca.densify(ca.mtimes(A, v)), ca.densify(ca.mtimes(s.T, A))]
    names = ["Av", "sA"]
    if norm:
        rows = [A[i, :] for i in range(n)]
        Gm = [[None] * n for _ in range(n)]
        for i in range(n):
            for j in range(i, n):
                Gm[i][j] = Gm[j][i] = ca.densify(ca.mtimes(rows[i], rows[j].T))
        outs.append(_rows(Gm))
        names.append("AAt")
    return ca.Function(f"{gm.name}_dM_products{'_gram' if norm else ''}", [q, v, s], outs, ["q", "v", "s"], names)


def _sparse_slices(gm: GeneratedModel) -> ca.Function:
    """The dM/dtheta_d slices with their structural zeros dropped (most parameters move a few
    entries of M only), so that the products dM_i W loop over the nonzeros alone."""
    f = gm.f("dM")
    q = ca.SX.sym("q", gm.n)
    return ca.Function(f"{gm.name}_dM_sparse", [q], [ca.sparsify(f(q))], ["q"], ["dM"])


def trig_inputs(f: ca.Function, qi: int = 0) -> ca.Function:
    """The SX Function f with cos and sin of input ``qi``'s entries taken from two inputs
    appended to its own, (..., cos q, sin q): f's algorithm replayed instruction by
    instruction, each cos or sin of an entry of q as it is read replaced by that entry of the
    new inputs, everything else the same operation on the same operands.  A structured step
    computes cos q and sin q once for all its model Functions (seven of each per Function,
    and their derivatives', otherwise; each a libm call that spills every live register)."""
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    n = f.sparsity_in(qi).nnz()
    trig = {ca.OP_COS: ca.SX.sym("cos_q", n), ca.OP_SIN: ca.SX.sym("sin_q", n)}
    onz = [[None] * f.sparsity_out(j).nnz() for j in range(f.n_out())]
    w, entry = {}, {}     # work slot -> its SX value; -> the entry of q it holds unchanged
    for k in range(f.n_instructions()):
        op, i, o = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            onz[o[0]][o[1]] = w[i[0]]
            continue
        if op == ca.OP_INPUT:
            w[o[0]], entry[o[0]] = ins[i[0]].nz[i[1]], (i[1] if i[0] == qi else None)
            continue
        if op == ca.OP_CONST:
            v = ca.SX(f.instruction_constant(k))
        elif op in trig and entry.get(i[0]) is not None:
            v = trig[op][entry[i[0]]]
        elif len(i) == 1:
            v = ca.SX.unary(op, w[i[0]])
        else:
            v = ca.SX.binary(op, w[i[0]], w[i[1]])
        w[o[0]], entry[o[0]] = v, None
    outs = [ca.SX(f.sparsity_out(j), ca.vertcat(*onz[j])) if onz[j] else ca.SX(f.sparsity_out(j))
            for j in range(f.n_out())]
    return ca.Function(f"{f.name()}_trig", ins + [trig[ca.OP_COS], trig[ca.OP_SIN]], outs,
                       [f.name_in(i) for i in range(f.n_in())] + ["cos_q", "sin_q"],
                       [f.name_out(j) for j in range(f.n_out())])

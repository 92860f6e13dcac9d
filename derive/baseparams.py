"""Exact identifiable parameters of a linear-in-parameters map, by rational row reduction.

A regressor ``Y(x)`` (dynamic: joint torques per standard inertial parameter; kinematic:
task velocities per geometric parameter) is evaluated at states where every entry is an
exact rational: revolute joints at rational points of the unit circle
``cos = (1 - t^2)/(1 + t^2)``, ``sin = 2t/(1 + t^2)`` with ``t`` rational, velocities and
accelerations rational, the geometry exact (``ramgen/describe/urdf.py``).  Stacking the samples
gives an exact matrix ``W`` whose reduced row echelon form ``R`` (over the rationals)
yields

* the independent columns (pivots): ``Y_b = Y[:, pivots]``;
* the exact linear combinations: ``Y = Y_b R``, so ``Y theta = Y_b (R theta)`` and the
  base parameters are ``theta_b = R theta``, each pivot's parameter plus rational
  multiples of the parameters whose columns depend on it.

The samples come from a fixed-seed generator of small integers and the arithmetic is
exact, so the result is the same on every machine.  Sampling continues until
``STABLE_SAMPLES`` consecutive samples add no rank; the rank found is the regressor's
generic rank (a proper subset of the generic column space would need every sample to
lie on an algebraic subvariety).  Tests confirm it against the numerical rank.
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass
from fractions import Fraction

import sympy

STABLE_SAMPLES = 4


@dataclass(frozen=True)
class Reduction:
    pivots: tuple[int, ...]            # independent columns, increasing
    rows: tuple[tuple[Fraction, ...], ...]  # R: one row per pivot, over all columns
    samples: int

    @property
    def rank(self) -> int:
        return len(self.pivots)


class RowReducer:
    """Incremental exact reduced row echelon form."""

    def __init__(self, ncols: int):
        self.ncols = ncols
        self.rows: dict[int, list] = {}   # pivot column -> row (1 at the pivot)

    def add(self, row) -> bool:
        r = [Fraction(x) for x in row]
        for pc, pr in self.rows.items():
            f = r[pc]
            if f:
                for k in range(self.ncols):
                    if pr[k]:
                        r[k] -= f * pr[k]
        lead = next((k for k in range(self.ncols) if r[k]), None)
        if lead is None:
            return False
        inv = 1 / r[lead]
        r = [x * inv for x in r]
        for pr in self.rows.values():
            f = pr[lead]
            if f:
                for k in range(self.ncols):
                    if r[k]:
                        pr[k] -= f * r[k]
        self.rows[lead] = r
        return True

    def result(self, samples: int) -> Reduction:
        piv = tuple(sorted(self.rows))
        return Reduction(piv, tuple(tuple(self.rows[p]) for p in piv), samples)


def rational_state(rng: random.Random, n: int, kinds):
    """One exact sample: per joint (cos, sin) or q, and rational qd, qdd."""
    cs, q = [], []
    for kind in kinds:
        t = Fraction(rng.randint(-9, 9), rng.randint(1, 9))
        if kind == "revolute":
            cs.append(((1 - t * t) / (1 + t * t), 2 * t / (1 + t * t)))
            q.append(None)
        else:
            cs.append((None, None))
            q.append(t)
    qd = [Fraction(rng.randint(-9, 9), rng.randint(1, 5)) for _ in range(n)]
    qdd = [Fraction(rng.randint(-9, 9), rng.randint(1, 5)) for _ in range(n)]
    return cs, q, qd, qdd


# ------------------------------------------------------------------ modular reduction

PRIME = 2 ** 61 - 1   # a Mersenne prime: the rank tests and the p-adic reconstruction's base


def _mod(x: Fraction, m: int):
    """x mod m, or None where x's denominator is not a unit mod m."""
    d = x.denominator % m
    if d == 0 or (m != PRIME and d % PRIME == 0):
        return None
    return x.numerator * pow(d, -1, m) % m


class ModReducer:
    """Incremental reduced row echelon form over the integers mod ``PRIME``: which rows are
    independent (a row independent mod p is independent over the rationals)."""

    def __init__(self, ncols: int):
        self.ncols = ncols
        self.rows: dict[int, list] = {}

    def add(self, r: list) -> bool:
        p = PRIME
        r = list(r)
        for pc, pr in self.rows.items():
            f = r[pc]
            if f:
                for k in range(self.ncols):
                    if pr[k]:
                        r[k] = (r[k] - f * pr[k]) % p
        lead = next((k for k in range(self.ncols) if r[k]), None)
        if lead is None:
            return False
        inv = pow(r[lead], -1, p)
        r = [x * inv % p for x in r]
        for pr in self.rows.values():
            f = pr[lead]
            if f:
                for k in range(self.ncols):
                    if r[k]:
                        pr[k] = (pr[k] - f * r[k]) % p
        self.rows[lead] = r
        return True


def _rref_mod(rows: list, pivots: tuple, q: int):
    """The reduced row echelon form mod the prime ``q`` of independent rows with pivot
    columns ``pivots``; None where those columns are singular mod q."""
    A = [list(r) for r in rows]
    ncols = len(A[0])
    for i, pc in enumerate(pivots):
        piv = next((j for j in range(i, len(A)) if A[j][pc]), None)
        if piv is None:
            return None
        A[i], A[piv] = A[piv], A[i]
        inv = pow(A[i][pc], -1, q)
        ri = A[i] = [x * inv % q for x in A[i]]
        nz = [k for k in range(ncols) if ri[k]]
        for j in range(len(A)):
            f = A[j][pc]
            if j != i and f:
                rj = A[j]
                for k in nz:
                    rj[k] = (rj[k] - f * ri[k]) % q
    return A


def _primes():
    """The primes below PRIME, descending (the moduli of the reconstruction)."""
    q = PRIME
    while True:
        q = sympy.prevprime(q)
        yield q


def _reconstruct(u: int, m: int, bound: int):
    """The rational n/d with |n|, d <= bound and n = u d mod m, or None (Wang's algorithm)."""
    r0, r1, t0, t1 = m, u, 0, 1
    while r1 > bound:
        qt = r0 // r1
        r0, r1, t0, t1 = r1, r0 - qt * r1, t1, t0 - qt * t1
    if t1 == 0 or abs(t1) > bound:
        return None
    if t1 < 0:
        r1, t1 = -r1, -t1
    if math.gcd(r1, t1) != 1:
        return None
    return Fraction(r1, t1)


def _lift_row(row: list, m: int, bound: int):
    """One RREF row mod m as rationals: one full reconstruction per new denominator, the
    other entries by scaling with the denominators found so far."""
    out, den, half = [], 1, m // 2
    for u in row:
        if u == 0:
            out.append(Fraction(0))
            continue
        n = u * den % m
        if n > half:
            n -= m
        if abs(n) <= bound:
            out.append(Fraction(n, den))
            continue
        x = _reconstruct(u, m, bound)
        if x is None:
            return None
        den = den * x.denominator // math.gcd(den, x.denominator)
        out.append(x)
    return out


class _SpanCheck:
    """Exactly whether a row is row[pivots] . R (R in reduced row echelon form), in
    integers: R and the row scaled to common denominators."""

    def __init__(self, R, pivots):
        D = 1
        for r in R:
            for x in r:
                D = D * x.denominator // math.gcd(D, x.denominator)
        self.D, self.pivots = D, pivots
        self.free = [k for k in range(len(R[0])) if k not in set(pivots)] if R else []
        self.Ri = [[x.numerator * (D // x.denominator) for x in r] for r in R]

    def __call__(self, row) -> bool:
        L = 1
        for x in row:
            L = L * x.denominator // math.gcd(L, x.denominator)
        w = [x.numerator * (L // x.denominator) for x in row]
        wp = [(w[p], Ri) for p, Ri in zip(self.pivots, self.Ri) if w[p]]
        return all(sum(a * Ri[k] for a, Ri in wp) == w[k] * self.D for k in self.free)


def _lift(kept: list, pivots: tuple, seen: list):
    """The exact reduced row echelon form of the span of ``seen``, whose rows ``kept`` are
    independent mod PRIME with pivot columns ``pivots``: Gauss-Jordan mod word-size primes,
    combined by the Chinese remainder theorem, each entry reconstructed as a rational once
    the product of the primes is large enough, and verified exactly (every seen row in its
    span, zeros left of each pivot); None where that fails."""
    if not kept:
        return () if not any(x for r in seen for x in r) else None
    ncols = len(kept[0])
    bits = max(max(abs(x.numerator).bit_length(), x.denominator.bit_length()) for r in kept for x in r)
    X = [[0] * ncols for _ in kept]
    M, count, attempt = 1, 0, 8
    for q in _primes():
        A = [[_mod(x, q) for x in r] for r in kept]
        if any(x is None for r in A for x in r):
            continue
        E = _rref_mod(A, pivots, q)
        if E is None:
            continue
        inv = pow(M % q, -1, q)
        for Xi, Ei in zip(X, E):
            for k in range(ncols):
                Xi[k] += M * ((Ei[k] - Xi[k]) * inv % q)
        M *= q
        count += 1
        if count < attempt:
            continue
        attempt *= 2
        bound = math.isqrt(M // 2)
        R = [_lift_row(row, M, bound) for row in X]
        if all(r is not None for r in R) and all(not any(r[:pc]) and r[pc] == 1 for r, pc in zip(R, pivots)):
            check = _SpanCheck(R, pivots)
            if all(check(r) for r in seen):
                return tuple(tuple(r) for r in R)
        if M.bit_length() > 64 * bits + 4096:
            return None


def _exact_reduction(sample_rows, ncols: int, seed: int, min_samples: int) -> Reduction:
    """The same sampling with every rank test and elimination over the rationals."""
    rng = random.Random(seed)
    red = RowReducer(ncols)
    stable, k = 0, 0
    while k < min_samples or stable < STABLE_SAMPLES:
        grew = False
        for row in sample_rows(rng):
            grew |= red.add(row)
        k += 1
        stable = 0 if grew else stable + 1
        if len(red.rows) == ncols:
            break
    return red.result(k)


def reduce_columns(sample_rows, ncols: int, seed: int, min_samples: int = 1) -> Reduction:
    """Row-reduce ``sample_rows(rng)`` (the rows of one exact sample) until the rank is
    stable for STABLE_SAMPLES samples (and at least ``min_samples`` were taken).

    The rank tests run mod PRIME and the reduced row echelon form is reconstructed from
    the independent rows (``_lift``, verified exactly), which gives the same result as
    ``_exact_reduction`` without its intermediate echelon forms (rational functions of the
    samples far larger than the final one); a sample whose numbers are not units mod PRIME,
    or a reconstruction that does not verify, falls back to ``_exact_reduction``."""
    rng = random.Random(seed)
    red = ModReducer(ncols)
    kept, seen = [], []
    stable, k = 0, 0
    while k < min_samples or stable < STABLE_SAMPLES:
        grew = False
        for row in sample_rows(rng):
            r = [Fraction(x) for x in row]
            rm = [_mod(x, PRIME) for x in r]
            if any(x is None for x in rm):
                return _exact_reduction(sample_rows, ncols, seed, min_samples)
            seen.append(r)
            if red.add(rm):
                kept.append(r)
                grew = True
        k += 1
        stable = 0 if grew else stable + 1
        if len(red.rows) == ncols:
            break
    pivots = tuple(sorted(red.rows))
    rows = _lift(kept, pivots, seen)
    if rows is None:
        return _exact_reduction(sample_rows, ncols, seed, min_samples)
    return Reduction(pivots, rows, k)

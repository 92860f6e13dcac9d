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

import random
from dataclasses import dataclass
from fractions import Fraction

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


def reduce_columns(sample_rows, ncols: int, seed: int, min_samples: int = 1) -> Reduction:
    """Row-reduce ``sample_rows(rng)`` (the rows of one exact sample) until the rank is
    stable for STABLE_SAMPLES samples (and at least ``min_samples`` were taken)."""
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

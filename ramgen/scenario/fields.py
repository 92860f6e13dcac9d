"""Field checks of scenario files: numbers, vectors, tables and gain matrices, each refusing
bad input with one line naming the file and the field (``ScenarioError``)."""
from __future__ import annotations

import math

import numpy as np

from ramgen.errors import DescriptionError as ScenarioError


def number(src, path, v, *, positive=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(src, path, f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ScenarioError(src, path, f"must be finite, got {v!r}")
    if positive and not v > 0:
        raise ScenarioError(src, path, f"must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(src, path, f"must be >= 0, got {v!r}")
    return v


def vector(src, path, v, n, *, positive=False, nonneg=False):
    if not isinstance(v, list):
        raise ScenarioError(src, path, f"must be a list of {n} numbers, got {v!r}")
    if len(v) != n:
        raise ScenarioError(src, path, f"must have {n} entries, got {len(v)}")
    return np.array([number(src, f"{path}[{i}]", x, positive=positive, nonneg=nonneg)
                     for i, x in enumerate(v)])


def get_field(src, table, where, key, default=...):
    if key not in table:
        if default is ...:
            raise ScenarioError(src, f"{where}.{key}", "missing")
        return default
    return table[key]


def known_keys(src, where, table, allowed):
    """Misspelt fields are errors, not silently ignored."""
    for k in table:
        if k not in allowed:
            raise ScenarioError(src, f"{where}.{k}", f"unknown field (allowed: {', '.join(allowed)})")


def sub_table(src, data, key, required=True):
    if key not in data:
        if required:
            raise ScenarioError(src, key, "missing")
        return {}
    if not isinstance(data[key], dict):
        raise ScenarioError(src, key, "must be a table")
    return data[key]


def gain_matrix(src, path, v, r, c, *, spd):
    """A gain matrix: scalar s (s I), list of r numbers (diagonal) or r x c nested list."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        s = number(src, path, v, positive=spd)
        return s * np.eye(r) if r == c else np.full((r, c), s)
    if isinstance(v, list) and v and all(not isinstance(x, list) for x in v):
        d = vector(src, path, v, r, positive=spd)
        return np.diag(d) if r == c else d.reshape(r, 1)
    if isinstance(v, list) and len(v) == r and all(isinstance(x, list) for x in v):
        A = np.array([vector(src, f"{path}[{i}]", row, c) for i, row in enumerate(v)])
        if spd:
            if not np.allclose(A, A.T, rtol=0, atol=1e-12 * max(1.0, np.abs(A).max())):
                raise ScenarioError(src, path, "must be symmetric")
            if np.linalg.eigvalsh(A).min() <= 0:
                raise ScenarioError(src, path, "must be positive definite")
        return A
    raise ScenarioError(src, path, f"must be a number, {r} numbers or a {r}x{c} matrix, got {v!r}")

"""Named, fixed layouts of flat vectors (controller state, gains, plant parameters).

A layout is an ordered list of (name, rows, cols) blocks; matrices are stored
column-major.  The same layout packs NumPy values, unpacks CasADi symbols, and is
written into the manifest so that the C structs and the Python runtime agree.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class Block:
    name: str
    rows: int
    cols: int
    doc: str = ""

    @property
    def size(self) -> int:
        return self.rows * self.cols


class Layout:
    def __init__(self, name: str, blocks: list[Block]):
        self.name = name
        self.blocks = list(blocks)
        self.offsets = {}
        off = 0
        for b in self.blocks:
            if b.name in self.offsets:
                raise ValueError(f"duplicate block {b.name!r} in layout {name}")
            self.offsets[b.name] = off
            off += b.size
        self.size = off
        self.by_name = {b.name: b for b in self.blocks}

    def __contains__(self, name: str) -> bool:
        return name in self.by_name

    def slice(self, name: str) -> slice:
        o = self.offsets[name]
        return slice(o, o + self.by_name[name].size)

    def unpack(self, v) -> dict:
        """SX/MX/DM or ndarray vector -> {name: matrix (rows x cols)}."""
        out = {}
        for b in self.blocks:
            o = self.offsets[b.name]
            seg = v[o:o + b.size]
            if isinstance(v, np.ndarray):
                out[b.name] = seg.reshape((b.rows, b.cols), order="F") if b.cols > 1 else seg.copy()
            else:
                out[b.name] = ca.reshape(seg, b.rows, b.cols)
        return out

    def pack(self, values: dict) -> np.ndarray:
        v = np.zeros(self.size)
        for b in self.blocks:
            if b.name not in values:
                raise KeyError(f"{self.name}: missing {b.name}")
            a = np.asarray(values[b.name], dtype=float)
            if a.size == 1 and b.size == 1:
                a = a.reshape(1)
            if a.shape not in ((b.rows, b.cols), (b.size,)) and not (b.cols == 1 and a.shape == (b.rows,)):
                raise ValueError(f"{self.name}.{b.name}: expected shape ({b.rows}, {b.cols}), got {a.shape}")
            v[self.slice(b.name)] = a.reshape(-1, order="F")
        return v

    def pack_sx(self, values: dict):
        return ca.vertcat(*[ca.reshape(values[b.name], b.size, 1) for b in self.blocks])

    def describe(self) -> list[dict]:
        return [{"name": b.name, "rows": b.rows, "cols": b.cols, "size": b.size, "offset": self.offsets[b.name],
                 "doc": b.doc} for b in self.blocks]


NO_LIMIT = 1e300   # a torque limit no command reaches (the C API takes finite numbers only)

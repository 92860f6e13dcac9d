"""Lowering of SymPy expressions to CasADi SX, after SymPy's common-subexpression pass."""
from __future__ import annotations

import casadi as ca
import sympy as sp


class Lowering:
    """Translate SymPy expressions over known symbols into SX expressions.

    ``env`` maps every free SymPy symbol to an SX scalar.  Expressions are lowered
    together (``lower_many``) so that their shared subexpressions become shared SX nodes.
    """

    def __init__(self, env: dict):
        self.env = dict(env)
        self.cache: dict = {}

    def _num(self, e):
        return ca.SX(float(e))

    def scalar(self, e):
        if e in self.cache:
            return self.cache[e]
        if isinstance(e, sp.Symbol):
            out = self.env[e]
        elif e.is_Number:
            out = self._num(e)
        elif isinstance(e, sp.Add):
            terms = [self.scalar(a) for a in e.args]
            out = terms[0]
            for t in terms[1:]:
                out = out + t
        elif isinstance(e, sp.Mul):
            args = list(e.args)
            coeff = [a for a in args if a.is_Number]
            rest = [a for a in args if not a.is_Number]
            out = None
            for a in rest:
                v = self.scalar(a)
                out = v if out is None else out * v
            if coeff:
                c = sp.Mul(*coeff)
                if out is None:
                    out = self._num(c)
                elif c == -1:
                    out = -out
                elif c != 1:
                    out = self._num(c) * out
        elif isinstance(e, sp.Pow):
            base = self.scalar(e.base)
            ex = e.exp
            if ex == 2:
                out = base * base
            elif ex == sp.Rational(1, 2):
                out = ca.sqrt(base)
            elif ex == -1:
                out = 1 / base
            elif ex.is_Integer and ex > 0:
                out = base
                for _ in range(int(ex) - 1):
                    out = out * base
            else:
                out = base ** float(ex)
        elif isinstance(e, sp.sin):
            out = ca.sin(self.scalar(e.args[0]))
        elif isinstance(e, sp.cos):
            out = ca.cos(self.scalar(e.args[0]))
        else:
            raise TypeError(f"cannot lower {type(e).__name__}: {e}")
        self.cache[e] = out
        return out

    def lower_many(self, mats: list) -> list:
        """Lower a list of SymPy matrices, sharing common subexpressions across them."""
        flat, shapes = [], []
        for m in mats:
            m = sp.Matrix(m)
            shapes.append(m.shape)
            flat.extend(list(m.T))  # column-major, CasADi's storage order
        repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("cse_"), order="canonical")
        for s, e in repl:
            self.env[s] = self.scalar(e)
        values = [self.scalar(e) for e in reduced]
        out, k = [], 0
        for r, c in shapes:
            sx = ca.SX(r, c)
            for j in range(c):
                for i in range(r):
                    sx[i, j] = values[k]
                    k += 1
            out.append(ca.densify(sx))
        return out

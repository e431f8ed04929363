"""Sparse multivariate polynomials with exact arithmetic on float64 coefficients, and a
whitelist parser for polynomial expressions read from untrusted scene files.

A polynomial is ``sum_m c_m * prod_j v_j ** e_{m,j}`` over named variables ``v``. Terms are
stored as ``{exponent tuple: coefficient}``; the algebra (``+ - *``, integer powers, expectation
over a random variable, affine substitution) is what the risk-contour moments and the SOS
certifier need, nothing more.

The parser accepts numbers, the declared variable names, ``+ - * /``, parentheses and
non-negative integer powers ``**``. Division is allowed only by a non-zero constant. Nothing is
ever passed to ``eval``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from .errors import SceneError

__all__ = ["Polynomial", "PolynomialSyntaxError", "parse_polynomial", "MAX_DEGREE"]

#: Largest total degree a parsed expression may reach. Untrusted files must not be able to
#: ask for ``x**100000``; degree 24 is far beyond any practical risk contour (q has degree 2 deg o).
MAX_DEGREE = 24
#: ``Polynomial.__call__`` evaluates all terms at once up to this many points, term by term beyond
FEW_POINTS = 256


class PolynomialSyntaxError(SceneError):
    """The text is not a polynomial in the declared variables (message says where and why)."""


Exponent = tuple[int, ...]


class Polynomial:
    """A polynomial over the ordered variable names ``variables``.

    ``terms`` maps exponent tuples (one entry per variable) to non-zero float coefficients.
    """

    __slots__ = ("variables", "terms")

    def __init__(self, variables: Sequence[str], terms: Mapping[Exponent, float] | None = None):
        self.variables: tuple[str, ...] = tuple(variables)
        if len(set(self.variables)) != len(self.variables):
            raise ValueError(f"duplicate variable names in {self.variables}")
        self.terms: dict[Exponent, float] = {}
        for exponent, coefficient in (terms or {}).items():
            if len(exponent) != len(self.variables):
                raise ValueError(f"exponent {exponent} does not match variables {self.variables}")
            if coefficient != 0.0:
                self.terms[tuple(int(e) for e in exponent)] = float(coefficient)

    # ----------------------------------------------------------------------------- builders
    @classmethod
    def constant(cls, variables: Sequence[str], value: float) -> Polynomial:
        return cls(variables, {(0,) * len(variables): float(value)})

    @classmethod
    def variable(cls, variables: Sequence[str], name: str) -> Polynomial:
        variables = tuple(variables)
        exponent = tuple(1 if v == name else 0 for v in variables)
        if sum(exponent) != 1:
            raise ValueError(f"unknown variable {name!r}; variables are {variables}")
        return cls(variables, {exponent: 1.0})

    # ----------------------------------------------------------------------------- queries
    @property
    def degree(self) -> int:
        return max((sum(e) for e in self.terms), default=0)

    def degree_in(self, name: str) -> int:
        j = self.variables.index(name)
        return max((e[j] for e in self.terms), default=0)

    def is_constant(self) -> bool:
        return all(sum(e) == 0 for e in self.terms)

    def constant_value(self) -> float:
        return self.terms.get((0,) * len(self.variables), 0.0)

    def __len__(self) -> int:
        return len(self.terms)

    def __repr__(self) -> str:
        return f"Polynomial({self.variables}, {len(self.terms)} terms, degree {self.degree})"

    def __str__(self) -> str:
        if not self.terms:
            return "0"
        parts = []
        for exponent, c in sorted(self.terms.items(), key=lambda kv: (-sum(kv[0]), kv[0])):
            factors = [v if e == 1 else f"{v}**{e}" for v, e in zip(self.variables, exponent) if e]
            mag = abs(c)
            text = "*".join(([f"{mag:.12g}"] if (mag != 1.0 or not factors) else []) + factors)
            parts.append(("- " if c < 0 else "+ ") + text)
        out = " ".join(parts)
        return out[2:] if out.startswith("+ ") else "-" + out[2:]

    # ----------------------------------------------------------------------------- algebra
    def _coerce(self, other: Polynomial | float | int) -> Polynomial:
        if isinstance(other, Polynomial):
            if other.variables != self.variables:
                raise ValueError(f"variables differ: {self.variables} vs {other.variables}")
            return other
        return Polynomial.constant(self.variables, float(other))

    def __add__(self, other):
        other = self._coerce(other)
        terms = dict(self.terms)
        for e, c in other.terms.items():
            terms[e] = terms.get(e, 0.0) + c
        return Polynomial(self.variables, terms)

    __radd__ = __add__

    def __neg__(self):
        return Polynomial(self.variables, {e: -c for e, c in self.terms.items()})

    def __sub__(self, other):
        return self + (-self._coerce(other))

    def __rsub__(self, other):
        return self._coerce(other) - self

    def __mul__(self, other):
        other = self._coerce(other)
        terms: dict[Exponent, float] = {}
        for e1, c1 in self.terms.items():
            for e2, c2 in other.terms.items():
                e = tuple(a + b for a, b in zip(e1, e2))
                terms[e] = terms.get(e, 0.0) + c1 * c2
        return Polynomial(self.variables, terms)

    __rmul__ = __mul__

    def __pow__(self, n: int):
        if not isinstance(n, int) or n < 0:
            raise ValueError(f"only non-negative integer powers are polynomials, got {n!r}")
        result = Polynomial.constant(self.variables, 1.0)
        base = self
        while n:
            if n & 1:
                result = result * base
            n >>= 1
            if n:
                base = base * base
        return result

    def scale(self, factor: float) -> Polynomial:
        return Polynomial(self.variables, {e: c * factor for e, c in self.terms.items()})

    # ----------------------------------------------------------------------------- transforms
    def reorder(self, variables: Sequence[str]) -> Polynomial:
        """The same polynomial over ``variables`` (a superset of those actually used)."""
        variables = tuple(variables)
        index = {v: i for i, v in enumerate(variables)}
        terms = {}
        for e, c in self.terms.items():
            new = [0] * len(variables)
            for v, k in zip(self.variables, e):
                if k:
                    if v not in index:
                        raise ValueError(f"variable {v!r} is used but not in {variables}")
                    new[index[v]] = k
            terms[tuple(new)] = c
        return Polynomial(variables, terms)

    def expectation(self, name: str, raw_moments: Sequence[float]) -> Polynomial:
        """E over variable ``name``: replace ``name**k`` by ``raw_moments[k]`` (``raw_moments[0] = 1``).

        Exact for independent parameters applied one after another.
        """
        j = self.variables.index(name)
        needed = self.degree_in(name)
        if len(raw_moments) <= needed:
            raise ValueError(f"need raw moments up to order {needed} of {name!r}")
        rest = self.variables[:j] + self.variables[j + 1 :]
        terms: dict[Exponent, float] = {}
        for e, c in self.terms.items():
            key = e[:j] + e[j + 1 :]
            terms[key] = terms.get(key, 0.0) + c * float(raw_moments[e[j]])
        return Polynomial(rest, terms)

    def substitute_affine(
        self, matrix: np.ndarray, offset: np.ndarray, new_variables: Sequence[str]
    ) -> Polynomial:
        """``self(offset + matrix @ v)`` as a polynomial in ``new_variables`` ``v``.

        matrix: (len(self.variables), len(new_variables)); offset: (len(self.variables),).
        """
        matrix = np.asarray(matrix, dtype=np.float64)
        offset = np.asarray(offset, dtype=np.float64)
        new_variables = tuple(new_variables)
        k = len(new_variables)
        if matrix.shape != (len(self.variables), k) or offset.shape != (len(self.variables),):
            raise ValueError("substitute_affine: matrix (n_old, n_new) and offset (n_old,) expected")
        linear = []
        for i in range(len(self.variables)):
            terms = {(0,) * k: offset[i]}
            for j in range(k):
                e = [0] * k
                e[j] = 1
                terms[tuple(e)] = terms.get(tuple(e), 0.0) + matrix[i, j]
            linear.append(Polynomial(new_variables, terms))
        powers: list[dict[int, Polynomial]] = [{0: Polynomial.constant(new_variables, 1.0)} for _ in linear]

        def power(i: int, n: int) -> Polynomial:
            cache = powers[i]
            if n not in cache:
                cache[n] = power(i, n - 1) * linear[i]
            return cache[n]

        result = Polynomial(new_variables)
        for e, c in self.terms.items():
            term = Polynomial.constant(new_variables, c)
            for i, n in enumerate(e):
                if n:
                    term = term * power(i, n)
            result = result + term
        return result

    # ----------------------------------------------------------------------------- evaluation
    def to_arrays(self, variables: Sequence[str] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(exponents (M, n_vars) int32, coefficients (M,) float64), in ``variables`` order."""
        poly = self if variables is None else self.reorder(variables)
        if not poly.terms:
            return np.zeros((0, len(poly.variables)), np.int32), np.zeros(0, np.float64)
        exps = np.array(list(poly.terms.keys()), dtype=np.int32).reshape(-1, len(poly.variables))
        coefs = np.array(list(poly.terms.values()), dtype=np.float64)
        return exps, coefs

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """Evaluate at ``values`` of shape (..., n_vars) in float64; returns shape (...)."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape[-1] != len(self.variables):
            raise ValueError(f"expected last axis {len(self.variables)} ({self.variables})")
        exps, coefs = self.to_arrays()
        if len(coefs) == 0:
            return np.zeros(values.shape[:-1])
        # Few points (the IK search, one waypoint at a time): all terms at once, since a Python
        # loop over the terms cost 7 ms a call on a 4-part scan fit, whatever the points
        # (docs/benchmarks.md); many points: term by term, vectorised over the points. Both give
        # the same numbers: c x^a y^b z^c multiplied in that order (x^0 = 1 exactly), the terms
        # summed in their order (cumsum adds row after row; a plain reduce may pair them)
        flat = values.reshape(-1, values.shape[-1])
        pw = [np.ones_like(flat)]
        for _ in range(int(exps.max())):
            pw.append(pw[-1] * flat)
        pw = np.stack(pw)  # (max_e + 1, m, n_vars)
        if len(flat) <= FEW_POINTS:
            terms = np.repeat(coefs[:, None], len(flat), axis=1)  # (M, m)
            for j in range(flat.shape[1]):
                if exps[:, j].any():
                    terms *= pw[exps[:, j], :, j]
            return np.cumsum(terms, axis=0)[-1].reshape(values.shape[:-1])
        out = np.zeros(len(flat))
        for e, c in zip(exps, coefs):
            term = np.full(len(flat), c)
            for j, k in enumerate(e):
                if k:
                    term = term * pw[k, :, j]
            out = out + term
        return out.reshape(values.shape[:-1])

    def almost_equal(self, other: Polynomial, tol: float = 1e-9) -> bool:
        diff = self - other
        scale = max([1.0] + [abs(c) for c in self.terms.values()])
        return all(abs(c) <= tol * scale for c in diff.terms.values())


# ================================================================================= parser
_TOKEN = re.compile(
    r"\s*(?:(?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z_0-9]*)"
    r"|(?P<op>\*\*|[-+*/()]))"
)


def _tokenize(text: str) -> list[tuple[str, str, int]]:
    tokens, pos = [], 0
    text = text.rstrip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            bad = text[pos:].lstrip()[:1]
            col = len(text) - len(text[pos:].lstrip())
            hint = " (use ** for powers)" if bad == "^" else ""
            raise PolynomialSyntaxError(f"unexpected character {bad!r} at column {col + 1}{hint}")
        kind = m.lastgroup
        tokens.append((kind, m.group(kind), m.start(kind)))
        pos = m.end()
    tokens.append(("end", "", len(text)))
    return tokens


class _Parser:
    def __init__(self, text: str, variables: tuple[str, ...]):
        self.text = text
        self.variables = variables
        self.tokens = _tokenize(text)
        self.i = 0

    def peek(self) -> tuple[str, str, int]:
        return self.tokens[self.i]

    def take(self) -> tuple[str, str, int]:
        tok = self.tokens[self.i]
        self.i += 1
        return tok

    def fail(self, message: str, at: int | None = None):
        at = self.peek()[2] if at is None else at  # 0-based offset; columns are counted from 1
        raise PolynomialSyntaxError(f"{message} at column {at + 1}")

    def parse(self) -> Polynomial:
        if self.peek()[0] == "end":
            self.fail("empty expression")
        poly = self.expr()
        kind, value, at = self.peek()
        if kind != "end":
            self.fail(f"unexpected {value!r} (missing operator?)", at)
        return poly

    def check_degree(self, poly: Polynomial, at: int) -> Polynomial:
        if poly.degree > MAX_DEGREE:
            self.fail(f"degree {poly.degree} exceeds the limit {MAX_DEGREE}", at)
        return poly

    def expr(self) -> Polynomial:
        poly = self.term()
        while self.peek()[1] in ("+", "-") and self.peek()[0] == "op":
            op = self.take()[1]
            rhs = self.term()
            poly = poly + rhs if op == "+" else poly - rhs
        return poly

    def term(self) -> Polynomial:
        poly = self.unary()
        while self.peek()[0] == "op" and self.peek()[1] in ("*", "/"):
            _, op, at = self.take()
            rhs = self.unary()
            if op == "*":
                poly = self.check_degree(poly * rhs, at)
            else:
                if not rhs.is_constant():
                    self.fail("division by a non-constant is not a polynomial", at)
                divisor = rhs.constant_value()
                if divisor == 0.0:
                    self.fail("division by zero", at)
                poly = poly.scale(1.0 / divisor)
        return poly

    def unary(self) -> Polynomial:
        kind, value, _ = self.peek()
        if kind == "op" and value in ("+", "-"):
            self.take()
            operand = self.unary()
            return -operand if value == "-" else operand
        return self.power()

    def power(self) -> Polynomial:
        base = self.atom()
        kind, value, at = self.peek()
        if kind == "op" and value == "**":
            self.take()
            exponent_at = self.peek()[2]
            exponent = self.unary()  # right-associative, like Python: -x**2 == -(x**2)
            if not exponent.is_constant():
                self.fail("exponent must be a constant non-negative integer", exponent_at)
            n = exponent.constant_value()
            if n < 0 or n != math.floor(n):
                self.fail(f"exponent {n:g} is not a non-negative integer", exponent_at)
            if base.degree * n > MAX_DEGREE:
                self.fail(f"degree {int(base.degree * n)} exceeds the limit {MAX_DEGREE}", at)
            if base.is_constant():
                return Polynomial.constant(self.variables, base.constant_value() ** int(n))
            return base ** int(n)
        return base

    def atom(self) -> Polynomial:
        kind, value, at = self.take()
        if kind == "number":
            v = float(value)
            if not math.isfinite(v):
                self.fail(f"number {value!r} is not finite", at)
            return Polynomial.constant(self.variables, v)
        if kind == "name":
            if self.peek()[1] == "(":
                self.fail(f"function calls like {value}(...) are not polynomials", at)
            if value not in self.variables:
                self.fail(f"unknown name {value!r}; allowed: {', '.join(self.variables)}", at)
            return Polynomial.variable(self.variables, value)
        if kind == "op" and value == "(":
            poly = self.expr()
            if self.peek()[1] != ")":
                self.fail("missing ')'")
            self.take()
            return poly
        if kind == "end":
            self.fail("expression ends unexpectedly", at)
        self.fail(f"unexpected {value!r}", at)
        raise AssertionError  # unreachable


def parse_polynomial(text: str, variables: Iterable[str]) -> Polynomial:
    """Parse ``text`` as a polynomial over ``variables`` (whitelist grammar, never ``eval``).

    Raises PolynomialSyntaxError naming the offending token and its column (counted from 1).
    """
    if not isinstance(text, str):
        raise PolynomialSyntaxError(f"expected a string, got {type(text).__name__}")
    if len(text) > 20000:
        raise PolynomialSyntaxError("expression longer than 20000 characters")
    return _Parser(text, tuple(variables)).parse()

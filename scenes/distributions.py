"""Distributions of the uncertain obstacle parameters and their exact raw moments.

Grammar (scene text, parsed without ``eval``)::

    uniform(a, b)                     a < b
    normal(mean, std)                 std > 0     (second argument is the standard deviation)
    beta(alpha, beta, low, high)      alpha, beta > 0, low < high; low + (high - low) * Beta
    truncnormal(mean, std, low, high) normal(mean, std) conditioned on [low, high]
    discrete([v1, v2, ...], [p1, p2, ...])   p_i >= 0, sum p_i = 1

``raw_moment(n) = E[w**n]`` is exact (closed forms or exact recurrences), not sampled.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

__all__ = [
    "Distribution",
    "Uniform",
    "Normal",
    "Beta",
    "TruncNormal",
    "Discrete",
    "DistributionError",
    "parse_distribution",
]


class DistributionError(SceneError):
    """A distribution text is malformed or its parameters are impossible."""


class Distribution:
    """Base: ``raw_moment(n)``, ``raw_moments(n_max)``, ``sample(rng, size)``, ``text``."""

    def raw_moment(self, n: int) -> float:
        raise NotImplementedError

    def raw_moments(self, n_max: int) -> list[float]:
        return [self.raw_moment(n) for n in range(n_max + 1)]

    def sample(self, rng: np.random.Generator, size) -> np.ndarray:
        raise NotImplementedError

    @property
    def mean(self) -> float:
        return self.raw_moment(1)

    @property
    def std(self) -> float:
        return math.sqrt(max(self.raw_moment(2) - self.raw_moment(1) ** 2, 0.0))


def _binomial_shift(moments_standard: list[float], loc: float, scale: float, n: int) -> float:
    """E[(loc + scale X)^n] from the raw moments of X."""
    return sum(math.comb(n, k) * loc ** (n - k) * scale**k * moments_standard[k] for k in range(n + 1))


@dataclass(frozen=True)
class Uniform(Distribution):
    low: float
    high: float

    def __post_init__(self):
        if not self.low < self.high:
            raise DistributionError(f"uniform(a, b) needs a < b, got a={self.low:g}, b={self.high:g}")

    def raw_moment(self, n: int) -> float:
        a, b = self.low, self.high
        return (b ** (n + 1) - a ** (n + 1)) / ((n + 1) * (b - a))

    def sample(self, rng, size):
        return rng.uniform(self.low, self.high, size)

    @property
    def text(self) -> str:
        return f"uniform({self.low:g}, {self.high:g})"


@dataclass(frozen=True)
class Normal(Distribution):
    mean_: float
    std_: float

    def __post_init__(self):
        if not self.std_ > 0:
            raise DistributionError(f"normal(mean, std) needs std > 0, got std={self.std_:g}")

    def raw_moment(self, n: int) -> float:
        # m_n = mu m_{n-1} + (n-1) sigma^2 m_{n-2}
        m_prev, m = 0.0, 1.0
        for k in range(1, n + 1):
            m_prev, m = m, self.mean_ * m + (k - 1) * self.std_**2 * m_prev
        return m

    def sample(self, rng, size):
        return rng.normal(self.mean_, self.std_, size)

    @property
    def text(self) -> str:
        return f"normal({self.mean_:g}, {self.std_:g})"


@dataclass(frozen=True)
class Beta(Distribution):
    alpha: float
    beta: float
    low: float = 0.0
    high: float = 1.0

    def __post_init__(self):
        if not (self.alpha > 0 and self.beta > 0):
            raise DistributionError(
                f"beta(alpha, beta, low, high) needs alpha, beta > 0, got {self.alpha:g}, {self.beta:g}"
            )
        if not self.low < self.high:
            raise DistributionError(f"beta(...) needs low < high, got {self.low:g}, {self.high:g}")

    def raw_moment(self, n: int) -> float:
        standard = [1.0]
        for r in range(n):
            standard.append(standard[-1] * (self.alpha + r) / (self.alpha + self.beta + r))
        return _binomial_shift(standard, self.low, self.high - self.low, n)

    def sample(self, rng, size):
        return self.low + (self.high - self.low) * rng.beta(self.alpha, self.beta, size)

    @property
    def text(self) -> str:
        return f"beta({self.alpha:g}, {self.beta:g}, {self.low:g}, {self.high:g})"


@dataclass(frozen=True)
class TruncNormal(Distribution):
    mean_: float
    std_: float
    low: float
    high: float

    def __post_init__(self):
        if not self.std_ > 0:
            raise DistributionError(f"truncnormal needs std > 0, got std={self.std_:g}")
        if not self.low < self.high:
            raise DistributionError(f"truncnormal needs low < high, got {self.low:g}, {self.high:g}")
        a, b = self._standard_limits()
        if self._mass(a, b) <= 1e-300:
            raise DistributionError("truncnormal: [low, high] has no probability mass")

    def _standard_limits(self) -> tuple[float, float]:
        return (self.low - self.mean_) / self.std_, (self.high - self.mean_) / self.std_

    @staticmethod
    def _mass(a: float, b: float) -> float:
        # Phi(b) - Phi(a) without cancellation in the tails
        if a > 0:
            return 0.5 * (math.erfc(a / math.sqrt(2)) - math.erfc(b / math.sqrt(2)))
        if b < 0:
            return 0.5 * (math.erfc(-b / math.sqrt(2)) - math.erfc(-a / math.sqrt(2)))
        return 0.5 * (math.erf(b / math.sqrt(2)) - math.erf(a / math.sqrt(2)))

    def raw_moment(self, n: int) -> float:
        # Standard truncated normal X on [a, b]:
        #   m_k = (k-1) m_{k-2} - (b^{k-1} phi(b) - a^{k-1} phi(a)) / Z,  m_0 = 1, m_{-1} = 0
        a, b = self._standard_limits()
        z = self._mass(a, b)
        pa = math.exp(-0.5 * a * a) / math.sqrt(2 * math.pi)
        pb = math.exp(-0.5 * b * b) / math.sqrt(2 * math.pi)
        standard = [1.0]
        m_prev = 0.0
        for k in range(1, n + 1):
            bk = b ** (k - 1) * pb if pb > 0 else 0.0
            ak = a ** (k - 1) * pa if pa > 0 else 0.0
            mk = (k - 1) * m_prev - (bk - ak) / z
            m_prev = standard[-1]
            standard.append(mk)
        return _binomial_shift(standard, self.mean_, self.std_, n)

    def sample(self, rng, size):
        from scipy.stats import truncnorm

        a, b = self._standard_limits()
        return truncnorm.rvs(a, b, loc=self.mean_, scale=self.std_, size=size, random_state=rng)

    @property
    def text(self) -> str:
        return f"truncnormal({self.mean_:g}, {self.std_:g}, {self.low:g}, {self.high:g})"


@dataclass(frozen=True)
class Discrete(Distribution):
    values: tuple[float, ...]
    probabilities: tuple[float, ...]

    def __post_init__(self):
        if len(self.values) == 0 or len(self.values) != len(self.probabilities):
            raise DistributionError(
                f"discrete(values, probabilities) needs two non-empty lists of equal length, "
                f"got {len(self.values)} values and {len(self.probabilities)} probabilities"
            )
        if any(p < 0 for p in self.probabilities):
            raise DistributionError("discrete: probabilities must be non-negative")
        total = sum(self.probabilities)
        if abs(total - 1.0) > 1e-9:
            raise DistributionError(f"discrete: probabilities sum to {total:.12g}, not 1")

    def raw_moment(self, n: int) -> float:
        return float(sum(p * v**n for v, p in zip(self.values, self.probabilities)))

    def sample(self, rng, size):
        p = np.asarray(self.probabilities, dtype=np.float64)
        return rng.choice(np.asarray(self.values, dtype=np.float64), size=size, p=p / p.sum())

    @property
    def text(self) -> str:
        vs = ", ".join(f"{v:g}" for v in self.values)
        ps = ", ".join(f"{p:g}" for p in self.probabilities)
        return f"discrete([{vs}], [{ps}])"


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_CALL = re.compile(r"^\s*([a-z]+)\s*\((.*)\)\s*$", re.S)
_ARITY = {"uniform": 2, "normal": 2, "beta": 4, "truncnormal": 4}


def _number(text: str, what: str) -> float:
    text = text.strip()
    if not re.fullmatch(_NUMBER, text):
        raise DistributionError(f"{what}: {text!r} is not a number")
    value = float(text)
    if not math.isfinite(value):
        raise DistributionError(f"{what}: {text!r} is not finite")
    return value


def _number_list(text: str, what: str) -> tuple[float, ...]:
    text = text.strip()
    if not (text.startswith("[") and text.endswith("]")):
        raise DistributionError(f"{what}: expected a list [v1, v2, ...], got {text!r}")
    inner = text[1:-1].strip()
    if not inner:
        return ()
    return tuple(_number(t, what) for t in inner.split(","))


def parse_distribution(text: str) -> Distribution:
    """Parse one distribution (see the module docstring). Raises DistributionError."""
    if not isinstance(text, str):
        raise DistributionError(f"expected a string, got {type(text).__name__}")
    m = _CALL.match(text)
    if not m:
        raise DistributionError(f"{text!r} is not of the form name(arguments)")
    name, args = m.group(1), m.group(2)
    if name == "discrete":
        parts = re.fullmatch(r"\s*(\[[^\]]*\])\s*,\s*(\[[^\]]*\])\s*", args)
        if not parts:
            raise DistributionError(f"discrete needs ([values], [probabilities]), got {text!r}")
        values = _number_list(parts.group(1), "discrete values")
        probs = _number_list(parts.group(2), "discrete probabilities")
        return Discrete(values, probs)
    if name not in _ARITY:
        known = ", ".join(list(_ARITY) + ["discrete"])
        raise DistributionError(f"unknown distribution {name!r}; known: {known}")
    fields = [f for f in args.split(",")] if args.strip() else []
    if len(fields) != _ARITY[name]:
        raise DistributionError(f"{name} takes {_ARITY[name]} arguments, got {len(fields)} in {text!r}")
    values = [_number(f, f"{name} argument {i + 1}") for i, f in enumerate(fields)]
    return {"uniform": Uniform, "normal": Normal, "beta": Beta, "truncnormal": TruncNormal}[name](*values)

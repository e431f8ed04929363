"""Distributions of the uncertain obstacle parameters and their raw moments, exact to float64.

Grammar (scene text, parsed without ``eval``)::

    uniform(a, b)                     a < b
    normal(mean, std)                 std > 0     (second argument is the standard deviation)
    beta(alpha, beta, low, high)      alpha, beta > 0, low < high; low + (high - low) * Beta
    truncnormal(mean, std, low, high) normal(mean, std) conditioned on [low, high]
    discrete([v1, v2, ...], [p1, p2, ...])   p_i >= 0, sum p_i = 1

Moments and their accuracy
--------------------------
``raw_moments(n_max)[n] = E[w**n]`` come from closed forms or exact recurrences evaluated in
``mpmath`` arithmetic, never in float64: the float64 forms cancel catastrophically (a truncated
normal whose window is narrow against its std, or far in a tail, gave negative even moments;
a beta on [low, high] with low < 0 lost up to 7 digits in the binomial shift). Each table is
computed at two working precisions ``d`` and ``2 d`` decimal digits (``d`` = 40, 80, ... up to
``MAX_DIGITS``) until the two agree to ``2^-64`` relative, or to ``1e-30`` of the moment's scale
``S_n`` (``E|w|^n <= S_n``) for a moment that is 0 or nearly so (odd moments of a symmetric
window). The float64 value is the rounded ``2 d`` result, so per moment::

    |raw_moments(n)[n] - E[w^n]| <= moment_errors(n)[n]
                                 =  2^-53 |raw_moments[n]| + |m_d - m_2d| + 2^-60 |m_2d|

which is about one unit in the last place (``MOMENT_RELATIVE_ERROR`` relative, plus a floor far
below float64's reach for moments that vanish). ``exact_moments`` returns the ``mpmath`` values
for the consumers that need more than float64 (the parameter covariances of the variance form,
planner/safety/certify.py's majorant). ``validate_moments`` checks a float64 sequence before use.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import mpmath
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
    "MomentTable",
    "MOMENT_RELATIVE_ERROR",
    "monomial_moments",
    "parse_distribution",
    "parse_noise",
    "validate_moments",
]

#: Relative error bound of every float64 moment (one rounding, plus the 2^-60 agreement slack).
MOMENT_RELATIVE_ERROR = 2.0**-52
#: Highest working precision [decimal digits] tried before a moment table is refused.
MAX_DIGITS = 1280
#: Moments are computed in blocks: a request for n_max gets a table up to the next multiple.
_BLOCK = 8


class DistributionError(SceneError):
    """A distribution text is malformed, its parameters are impossible, or its moments cannot
    be computed to float64 accuracy."""


def _exact(value: float) -> str:
    """A parameter as scene text that parses back to the same float64: short (``%g``) where that
    is exact, else the shortest round-trip form (``text`` is what ``scenes.save`` writes)."""
    short = f"{float(value):g}"
    return short if float(short) == float(value) else repr(float(value))


@dataclass(frozen=True)
class MomentTable:
    """Raw moments 0..n_max of one distribution: float64 values, their absolute error bounds
    and the high-precision values they were rounded from (``digits`` decimal digits)."""

    values: tuple[float, ...]
    errors: tuple[float, ...]
    exact: tuple  # of mpmath.mpf
    digits: int


class Distribution:
    """Base: ``raw_moment(n)``, ``raw_moments(n_max)``, ``moment_errors(n_max)``,
    ``exact_moments(n_max)``, ``support``, ``sample(rng, size)``, ``text``.

    Subclasses implement ``_moments_mp(n_max)``: the raw moments 0..n_max in the current
    ``mpmath`` precision, from exact formulas (no float64 step)."""

    def _moments_mp(self, n_max: int) -> list:
        raise NotImplementedError

    def _scale(self) -> float:
        """S with E|w|^n <= S^n (bounded support) or a comparable magnitude (normal)."""
        low, high = self.support
        return max(abs(low), abs(high), 1e-300)

    @property
    def support(self) -> tuple[float, float]:
        raise NotImplementedError

    def moment_table(self, n_max: int) -> MomentTable:
        """Moments 0..n_max (at least) with error bounds; cached per distribution."""
        if n_max < 0:
            raise ValueError("n_max must be >= 0")
        return _moment_table(self, _BLOCK * (n_max // _BLOCK + 1))

    def raw_moment(self, n: int) -> float:
        return self.moment_table(n).values[n]

    def raw_moments(self, n_max: int) -> list[float]:
        return list(self.moment_table(n_max).values[: n_max + 1])

    def moment_errors(self, n_max: int) -> list[float]:
        """Absolute error bound of each ``raw_moments(n_max)`` entry (see the module docstring)."""
        return list(self.moment_table(n_max).errors[: n_max + 1])

    def exact_moments(self, n_max: int) -> list:
        """The ``mpmath`` values the float64 moments were rounded from."""
        return list(self.moment_table(n_max).exact[: n_max + 1])

    def sample(self, rng: np.random.Generator, size) -> np.ndarray:
        raise NotImplementedError

    @property
    def mean(self) -> float:
        return self.raw_moment(1)

    @property
    def std(self) -> float:
        m = self.exact_moments(2)
        with mpmath.workdps(self.moment_table(2).digits):
            return float(mpmath.sqrt(max(m[2] - m[1] ** 2, 0)))


@functools.lru_cache(maxsize=1024)
def _moment_table(dist: Distribution, n_max: int) -> MomentTable:
    digits = 40
    while digits <= MAX_DIGITS:
        with mpmath.workdps(digits):
            coarse = dist._moments_mp(n_max)
        with mpmath.workdps(2 * digits):
            fine = dist._moments_mp(n_max)
            scale = mpmath.mpf(dist._scale())
            values, errors, agree = [], [], True
            for n, (a, b) in enumerate(zip(coarse, fine)):
                gap = abs(a - b)
                if not (gap <= abs(b) * mpmath.mpf(2) ** -64 or gap <= mpmath.mpf(10) ** -30 * scale**n):
                    agree = False
                    break
                value = float(b)
                if not math.isfinite(value):
                    raise DistributionError(f"{dist.text}: moment E[w^{n}] overflows float64")
                values.append(value)
                errors.append(float(abs(mpmath.mpf(value) - b) + gap + abs(b) * mpmath.mpf(2) ** -60))
            if agree:
                return MomentTable(tuple(values), tuple(errors), tuple(fine), 2 * digits)
        digits *= 2
    raise DistributionError(
        f"{dist.text}: its moments up to order {n_max} cannot be computed to float64 accuracy "
        f"within {2 * MAX_DIGITS} digits"
    )


def _binomial_shift_mp(standard: list, loc, scale, n_max: int) -> list:
    """E[(loc + scale X)^n], n = 0..n_max, from the raw moments of X (current mpmath precision)."""
    loc, scale = mpmath.mpf(loc), mpmath.mpf(scale)
    loc_powers = [mpmath.mpf(1)]
    scaled = [standard[0]]
    for k in range(1, n_max + 1):
        loc_powers.append(loc_powers[-1] * loc)
        scaled.append(scale**k * standard[k])
    out, row = [], [1]
    for n in range(n_max + 1):
        out.append(mpmath.fsum(row[k] * loc_powers[n - k] * scaled[k] for k in range(n + 1)))
        row = [1] + [row[k] + row[k + 1] for k in range(n)] + [1]
    return out


def monomial_moments(distributions, monomials):
    """Mean and covariance of the monomials w^a_m of independent parameters, in float64::

        mean_m = prod_j E[w_j^a_mj]      cov_mn = prod_j E[w_j^(a_mj + a_nj)] - mean_m mean_n

    computed in mpmath at two precisions, raised until every entry agrees (as ``_moment_table``),
    so that a covariance far below its parts (a narrow parameter) keeps its relative accuracy.
    Returns (mean (M,), cov (M, M), mean_magnitude, cov_magnitude): magnitudes A >= |value| with
    |value - exact| <= MOMENT_RELATIVE_ERROR * A.
    """
    monomials = [tuple(int(e) for e in a) for a in monomials]
    k = len(distributions)
    count = len(monomials)
    top = [2 * max((a[j] for a in monomials), default=0) for j in range(k)]
    scales = [d._scale() for d in distributions]

    def evaluate():
        tables = [d._moments_mp(n) for d, n in zip(distributions, top)]

        def product(a):
            value = mpmath.mpf(1)
            for j in range(k):
                value *= tables[j][a[j]]
            return value

        means = [product(a) for a in monomials]
        cov = [[None] * count for _ in range(count)]
        for m, a in enumerate(monomials):
            for n in range(m, count):
                both = tuple(x + y for x, y in zip(a, monomials[n]))
                cov[m][n] = cov[n][m] = product(both) - means[m] * means[n]
        return means, cov

    def scale(a) -> mpmath.mpf:
        return mpmath.mpf(math.prod(scales[j] ** a[j] for j in range(k)))

    digits = 40
    while digits <= MAX_DIGITS:
        with mpmath.workdps(digits):
            coarse = evaluate()
        with mpmath.workdps(2 * digits):
            fine = evaluate()
            upper = [(m, n) for m in range(count) for n in range(m, count)]
            pairs = [(coarse[0][m], fine[0][m], scale(monomials[m])) for m in range(count)]
            for m, n in upper:
                both = tuple(x + y for x, y in zip(monomials[m], monomials[n]))
                pairs.append((coarse[1][m][n], fine[1][m][n], scale(both)))
            tiny, floor = mpmath.mpf(2) ** -64, mpmath.mpf(10) ** -30
            if all(abs(a - b) <= tiny * abs(b) or abs(a - b) <= floor * s for a, b, s in pairs):
                values, magnitudes = [], []
                for a, b, _ in pairs:
                    value = float(b)
                    error = abs(mpmath.mpf(value) - b) + abs(a - b) + abs(b) * mpmath.mpf(2) ** -60
                    values.append(value)
                    magnitudes.append(float(abs(b) + error / MOMENT_RELATIVE_ERROR) * (1 + 2.0**-50))
                mean, mean_mag = np.array(values[:count]), np.array(magnitudes[:count])
                cov, cov_mag = np.zeros((count, count)), np.zeros((count, count))
                rows, cols = np.array(upper, dtype=np.int64).reshape(-1, 2).T
                cov[rows, cols] = cov[cols, rows] = values[count:]
                cov_mag[rows, cols] = cov_mag[cols, rows] = magnitudes[count:]
                return mean, cov, mean_mag, cov_mag
        digits *= 2
    texts = ", ".join(d.text for d in distributions)
    raise DistributionError(f"the moments of {texts} cannot be computed to float64 accuracy")


def validate_moments(dist: Distribution, values, errors=None) -> None:
    """Refuse a float64 moment sequence that no distribution on ``dist.support`` can have.

    Checks: E[w^0] = 1; finite; even moments >= 0 and within [min_support |w|^n, max |w|^n];
    odd moments within the support's bounds; the Hankel matrix [m_(i+j)] positive semidefinite
    (its diagonally scaled form, up to the sequence's error bounds). Raises DistributionError.
    """
    values = [float(v) for v in values]
    errors = [0.0] * len(values) if errors is None else [float(e) for e in errors]
    if not values or values[0] != 1.0:
        raise DistributionError(f"{dist.text}: E[w^0] must be 1, got {values[:1]}")
    low, high = dist.support
    top = max(abs(low), abs(high))
    bottom = 0.0 if low <= 0.0 <= high else min(abs(low), abs(high))
    for n, (m, e) in enumerate(zip(values, errors)):
        slack = e + 1e-12 * abs(m)
        if not math.isfinite(m):
            raise DistributionError(f"{dist.text}: moment E[w^{n}] = {m} is not finite")
        if math.isfinite(top) and abs(m) > top**n + slack:
            raise DistributionError(
                f"{dist.text}: moment E[w^{n}] = {m:.6g} exceeds the support's bound {top**n:.6g}"
            )
        if n % 2 == 0 and m < bottom**n - slack:
            raise DistributionError(
                f"{dist.text}: even moment E[w^{n}] = {m:.6g} is below {bottom**n:.6g} "
                "(an even moment is never negative)"
            )
    size = (len(values) - 1) // 2 + 1
    hankel = np.array([[values[i + j] for j in range(size)] for i in range(size)])
    slack = np.array([[errors[i + j] for j in range(size)] for i in range(size)])
    diag = np.sqrt(np.maximum(np.diag(hankel), 1e-300))
    scaled = hankel / np.outer(diag, diag)
    allowance = np.linalg.norm(slack / np.outer(diag, diag), 2) + size * 1e-12
    lowest = float(np.linalg.eigvalsh(scaled)[0])
    if lowest < -allowance:
        raise DistributionError(
            f"{dist.text}: the moments up to order {2 * (size - 1)} are not a moment sequence "
            f"(Hankel matrix has eigenvalue {lowest:.3g} < 0)"
        )


@dataclass(frozen=True)
class Uniform(Distribution):
    low: float
    high: float

    def __post_init__(self):
        if not self.low < self.high:
            raise DistributionError(f"uniform(a, b) needs a < b, got a={self.low:g}, b={self.high:g}")

    @property
    def support(self):
        return (self.low, self.high)

    def _moments_mp(self, n_max):
        a, b = mpmath.mpf(self.low), mpmath.mpf(self.high)
        return [(b ** (n + 1) - a ** (n + 1)) / ((n + 1) * (b - a)) for n in range(n_max + 1)]

    def sample(self, rng, size):
        return rng.uniform(self.low, self.high, size)

    @property
    def text(self) -> str:
        return f"uniform({_exact(self.low)}, {_exact(self.high)})"


@dataclass(frozen=True)
class Normal(Distribution):
    mean_: float
    std_: float

    def __post_init__(self):
        if not self.std_ > 0:
            raise DistributionError(f"normal(mean, std) needs std > 0, got std={self.std_:g}")

    @property
    def support(self):
        return (-math.inf, math.inf)

    def _scale(self):
        # E|w|^n <= (|mu| + sigma sqrt(n))^n roughly; the floor only needs the magnitude
        return abs(self.mean_) + 4.0 * self.std_

    def _moments_mp(self, n_max):
        # m_n = mu m_{n-1} + (n-1) sigma^2 m_{n-2}
        mu, var = mpmath.mpf(self.mean_), mpmath.mpf(self.std_) ** 2
        out = [mpmath.mpf(1)]
        previous = mpmath.mpf(0)
        for k in range(1, n_max + 1):
            previous, current = out[-1], mu * out[-1] + (k - 1) * var * previous
            out.append(current)
        return out

    def sample(self, rng, size):
        return rng.normal(self.mean_, self.std_, size)

    @property
    def text(self) -> str:
        return f"normal({_exact(self.mean_)}, {_exact(self.std_)})"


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

    @property
    def support(self):
        return (self.low, self.high)

    def _moments_mp(self, n_max):
        a, b = mpmath.mpf(self.alpha), mpmath.mpf(self.beta)
        standard = [mpmath.mpf(1)]
        for r in range(n_max):
            standard.append(standard[-1] * (a + r) / (a + b + r))
        return _binomial_shift_mp(standard, self.low, mpmath.mpf(self.high) - mpmath.mpf(self.low), n_max)

    def sample(self, rng, size):
        return self.low + (self.high - self.low) * rng.beta(self.alpha, self.beta, size)

    @property
    def text(self) -> str:
        return f"beta({_exact(self.alpha)}, {_exact(self.beta)}, {_exact(self.low)}, {_exact(self.high)})"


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
            raise DistributionError(
                f"truncnormal: [low, high] has no probability mass in float64 (window {a:.3g} to "
                f"{b:.3g} standard deviations from the mean)"
            )

    @property
    def support(self):
        return (self.low, self.high)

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

    def _moments_mp(self, n_max):
        # Unnormalised moments of the standard normal on [a, b] (a, b exact from the floats):
        #   J_k = (k-1) J_{k-2} + a^{k-1} phi(a) - b^{k-1} phi(b),  J_0 = Z,  J_{-1} = 0.
        # The recurrence cancels when the window is narrow or far out: the precision loop of
        # _moment_table raises the working precision until two precisions agree.
        mu, sigma = mpmath.mpf(self.mean_), mpmath.mpf(self.std_)
        a = (mpmath.mpf(self.low) - mu) / sigma
        b = (mpmath.mpf(self.high) - mu) / sigma
        if a > 0:
            z = (mpmath.erfc(a / mpmath.sqrt(2)) - mpmath.erfc(b / mpmath.sqrt(2))) / 2
        elif b < 0:
            z = (mpmath.erfc(-b / mpmath.sqrt(2)) - mpmath.erfc(-a / mpmath.sqrt(2))) / 2
        else:
            z = (mpmath.erf(b / mpmath.sqrt(2)) - mpmath.erf(a / mpmath.sqrt(2))) / 2
        pa = mpmath.npdf(a)
        pb = mpmath.npdf(b)
        standard = [mpmath.mpf(1)]
        j_prev, j = mpmath.mpf(0), z
        for k in range(1, n_max + 1):
            j_prev, j = j, (k - 1) * j_prev + a ** (k - 1) * pa - b ** (k - 1) * pb
            standard.append(j / z)
        return _binomial_shift_mp(standard, mu, sigma, n_max)

    def sample(self, rng, size):
        from scipy.stats import truncnorm

        a, b = self._standard_limits()
        return truncnorm.rvs(a, b, loc=self.mean_, scale=self.std_, size=size, random_state=rng)

    @property
    def text(self) -> str:
        return (
            f"truncnormal({_exact(self.mean_)}, {_exact(self.std_)}, {_exact(self.low)}, {_exact(self.high)})"
        )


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

    @property
    def support(self):
        return (min(self.values), max(self.values))

    def _moments_mp(self, n_max):
        # the probabilities as given, normalised exactly (they sum to 1 within 1e-9)
        ps = [mpmath.mpf(p) for p in self.probabilities]
        total = mpmath.fsum(ps)
        vs = [mpmath.mpf(v) for v in self.values]
        return [mpmath.fsum(p * v**n for v, p in zip(vs, ps)) / total for n in range(n_max + 1)]

    def sample(self, rng, size):
        p = np.asarray(self.probabilities, dtype=np.float64)
        return rng.choice(np.asarray(self.values, dtype=np.float64), size=size, p=p / p.sum())

    @property
    def text(self) -> str:
        vs = ", ".join(_exact(v) for v in self.values)
        ps = ", ".join(_exact(p) for p in self.probabilities)
        return f"discrete([{vs}], [{ps}])"


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_CALL = re.compile(r"^\s*([A-Za-z_]\w*)\s*\((.*)\)\s*$", re.S)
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


def parse_noise(text: str | None) -> Distribution | None:
    """A distribution that may be absent: None, "" or "none" (any case) mean no noise (None);
    anything else is ``parse_distribution``'s. The one reading of "no motion noise"."""
    if text is None or str(text).strip().lower() in ("", "none"):
        return None
    return parse_distribution(str(text))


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

"""Stage 2 of the certifier: sound lower bounds of polynomials over the unit ball (Warp, float64).

Input per check (one ellipsoid against one obstacle): the coefficients ``b`` of

    g(u) = q(c + L u) = sum_a b_a u^a,     |u| <= 1,  u in R^3,  total degree d <= MAX_DEGREE,

in the graded basis ``graded_exponents(3, d)``, with ``e_total >= sum_a |b_a - b_a^exact|``.
The ball lies in the box [-1, 1]^3. Level n splits the box into n^3 sub-boxes (n a power of two,
so every corner is exact in float64) and keeps those that meet the ball. On a sub-box
[lo, lo + w]^3 (per axis), with u_i = lo_i + w_i t_i, t in [0, 1]^3, g has the tensor Bernstein form

    g = sum_{i,j,k <= d} B_ijk  b_i(t_1) b_j(t_2) b_k(t_3),   b_i(t) = C(d, i) t^i (1 - t)^(d - i) >= 0,
    B_ijk = sum_{a,b,c} M1[i, a] M2[j, b] M3[k, c] b_abc,
    M[i, a] = sum_{m <= min(a, i)} C(a, m) lo^(a - m) w^m C(i, m) / C(d, m)

(u^a = sum_m C(a, m) lo^(a-m) w^m t^m and t^m = sum_{i >= m} C(i, m)/C(d, m) b_i(t)).

Soundness (why the returned number is <= min over the ball of the exact g):
1. The Bernstein basis functions are >= 0 and sum to 1 on [0, 1]^3, so g >= min_ijk B_ijk on the
   sub-box; every ball point lies in a kept sub-box (they tile the box; a dropped one has its
   nearest point to the origin farther than 1), so min over a level's sub-boxes bounds the ball;
   so does the max over levels.
2. Float rounding: B_ijk is a sum of products of exact inputs (lo, w, binomials, b) with at most
   K = 8 d + 40 rounded operations on any path (M on the host, three contractions in the kernel),
   so |computed - exact| <= gamma_K * (the same sum on absolute values) (Higham, "Accuracy and
   Stability", Ch. 3) <= gamma_K * sum_abc |b_abc| mu1_a mu2_b mu3_c, mu_a = max_i |M|[i, a]
   computed with |lo| and rounded up. The kernel subtracts twice that.
3. Input error: on the box |u^a| <= 1, so |g_exact - g| <= e_total, subtracted once.

``BernsteinBounds`` allocates its buffers in ``__init__`` (``reserve`` grows them when a larger
batch comes); ``launch`` only launches kernels (levels after the first skip checks already
certified, on the device), so it can be graph-captured, and ``evaluate`` replays it as a captured
graph between one packed upload and one download. The kernel runs one thread per (check, cell, i)
(i the first Bernstein index), so a batch of checks keeps d + 1 times as many GPU threads busy.

Also here: ``refine_bound``, the host (NumPy) adaptive branch and bound that continues from the
root box for the few checks the fixed levels leave (same bounds, de Casteljau splits), and
``WarpSymmetricPowers``, the Warp kernel for S_j(L) used by the composition in
``planner/safety/sos.py`` (shared by every obstacle of an ellipsoid).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import warp as wp

from .staging import HostMirror, LaunchGraphs, launch_dim

wp.set_module_options({"enable_backward": False})

__all__ = [
    "MAX_DEGREE",
    "graded_exponents",
    "bernstein_matrix",
    "box_cells",
    "BernsteinBounds",
    "bernstein_slab_kernel",
    "level_reduce_kernel",
    "refine_bound",
    "refine_start",
    "WarpSymmetricPowers",
    "symmetric_power_step_kernel",
]

#: Largest total degree stage 2 handles (bounds the size of the per-thread scratch tables).
MAX_DEGREE = 16
_U = 2.0**-53
_NEG = -1.0e300
_POS = 1.0e300


def graded_exponents(variable_count: int, degree: int) -> np.ndarray:
    """All exponents with total degree <= ``degree``, sorted by (total degree, descending lex).

    Returns (n, variable_count) int32, n = C(degree + variable_count, variable_count). Row 0 is
    the constant, rows 1..variable_count the linear monomials in variable order.
    """
    rows = [e for e in itertools.product(range(degree + 1), repeat=variable_count) if sum(e) <= degree]
    rows.sort(key=lambda e: (sum(e), tuple(-x for x in e)))
    return np.asarray(rows, dtype=np.int32).reshape(-1, variable_count)


def bernstein_matrix(lo: float, width: float, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """(M (d+1, d+1), mu (d+1,)): monomial -> Bernstein map on [lo, lo + width] and its column
    maxima of the absolute-value version (with |lo|), rounded up (see module docstring)."""
    d = degree
    m = np.zeros((d + 1, d + 1))
    m_abs = np.zeros((d + 1, d + 1))
    for i in range(d + 1):
        for a in range(d + 1):
            s = 0.0
            s_abs = 0.0
            for k in range(min(a, i) + 1):
                w = math.comb(a, k) * width**k * math.comb(i, k) / math.comb(d, k)
                s += w * lo ** (a - k)
                s_abs += w * abs(lo) ** (a - k)
            m[i, a] = s
            m_abs[i, a] = s_abs
    return m, m_abs.max(axis=0) * (1.0 + 1e-10)


def box_cells(levels: tuple[int, ...]) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Per level n (a power of two): the sub-boxes (lo (3,), width (3,)) of [-1, 1]^3 meeting the ball."""
    out = []
    for n in levels:
        if n < 1 or n & (n - 1):
            raise ValueError(f"subdivision levels must be powers of two, got {levels}")
        h = 2.0 / n
        cells = []
        for idx in itertools.product(range(n), repeat=3):
            lo = -1.0 + h * np.asarray(idx, float)
            hi = lo + h
            nearest = np.clip(0.0, lo, hi)
            if np.linalg.norm(nearest) > 1.0:
                continue
            cells.append((lo, np.full(3, h)))
        out.append(cells)
    return out


_WIDTH = MAX_DEGREE + 1
_table_vector = wp.types.vector(length=_WIDTH * _WIDTH, dtype=wp.float64)
_row_vector = wp.types.vector(length=_WIDTH, dtype=wp.float64)


@wp.kernel
def bernstein_slab_kernel(
    # model
    exponents: wp.array2d(dtype=wp.int32),
    monomial_count: int,
    degree: int,
    matrices: wp.array4d(dtype=wp.float64),  # (cells, 3, d+1, d+1)
    column_maxima: wp.array3d(dtype=wp.float64),  # (cells, 3, d+1)
    cell_offset: int,
    gamma: wp.float64,
    # inputs: per check [coefficients (monomial_count), error, active (1 or 0)]
    inputs: wp.array2d(dtype=wp.float64),
    bound_in: wp.array(dtype=wp.float64),
    # outputs
    slab_min_out: wp.array3d(dtype=wp.float64),  # (checks, cells of the level, d+1): min_jk B_ijk
    margin_out: wp.array2d(dtype=wp.float64),  # (checks, cells of the level): rounding + input error
):
    # one thread per (check, cell, i): d+1 times the parallelism of one per (check, cell), the
    # same work in total (the margin is computed by the i = 0 thread)
    check, local_cell, i = wp.tid()
    if inputs[check, monomial_count + 1] == wp.float64(0.0) or bound_in[check] > wp.float64(0.0):
        slab_min_out[check, local_cell, i] = wp.float64(_NEG)
        if i == 0:
            margin_out[check, local_cell] = wp.float64(0.0)
        return
    cell = cell_offset + local_cell
    if i == 0:
        rounding = wp.float64(0.0)
        for mono in range(monomial_count):
            a = exponents[mono, 0]
            b = exponents[mono, 1]
            c = exponents[mono, 2]
            rounding += (
                wp.abs(inputs[check, mono])
                * column_maxima[cell, 0, a]
                * column_maxima[cell, 1, b]
                * column_maxima[cell, 2, c]
            )
        margin_out[check, local_cell] = (
            wp.float64(2.0) * gamma * rounding * wp.float64(1.01) + inputs[check, monomial_count]
        )
    # table[b, c] = sum_a M1[i, a] coef[a, b, c]
    table = _table_vector()
    for mono in range(monomial_count):
        a = exponents[mono, 0]
        b = exponents[mono, 1]
        c = exponents[mono, 2]
        table[b * _WIDTH + c] += matrices[cell, 0, i, a] * inputs[check, mono]
    lowest = wp.float64(_POS)
    row = _row_vector()
    for j in range(degree + 1):
        # row[c] = sum_b M2[j, b] table[b, c];  B_ijk = sum_c M3[k, c] row[c]
        for c in range(degree + 1):
            acc = wp.float64(0.0)
            for b in range(degree + 1 - c):
                acc += matrices[cell, 1, j, b] * table[b * _WIDTH + c]
            row[c] = acc
        for k in range(degree + 1):
            value = wp.float64(0.0)
            for c in range(degree + 1):
                value += matrices[cell, 2, k, c] * row[c]
            lowest = wp.min(lowest, value)
    slab_min_out[check, local_cell, i] = lowest


@wp.kernel
def level_reduce_kernel(
    cell_count: int,
    width: int,
    slab_min_in: wp.array3d(dtype=wp.float64),
    margin_in: wp.array2d(dtype=wp.float64),
    bound_out: wp.array(dtype=wp.float64),
):
    """bound = max(bound, min over the level's cells of (min_ijk B_ijk - margin))."""
    check = wp.tid()
    lowest = wp.float64(_POS)
    for cell in range(cell_count):
        # (not ``cell_min = wp.float64(_POS)``: Warp 1.19 reuses the variable that first took the
        # module constant, here ``lowest``, so the loop would start from the running minimum)
        cell_min = slab_min_in[check, cell, 0]
        for i in range(1, width):
            cell_min = wp.min(cell_min, slab_min_in[check, cell, i])
        lowest = wp.min(lowest, cell_min - margin_in[check, cell])
    bound_out[check] = wp.max(bound_out[check], lowest)


@wp.kernel
def fill_kernel(value: wp.float64, out: wp.array(dtype=wp.float64)):
    out[wp.tid()] = value


class BernsteinBounds:
    """Batched sound lower bounds over |u| <= 1 of polynomials of one degree.

    Args:
        degree: total degree d <= MAX_DEGREE (coefficients in ``graded_exponents(3, d)``).
        capacity: largest number of checks per launch.
        device: Warp device string.
        levels: subdivision levels, powers of two, tried in order (later levels only for checks
            the earlier ones did not certify).
        host: ``evaluate`` computes the same bounds with NumPy (three BLAS contractions) instead
            of the Warp kernels; None: on the CPU device, where that is faster than Warp's
            scalar loops (docs/benchmarks.md, "Safety gate check"). ``launch`` (device buffers, graph-capturable) always runs the kernels.
    """

    def __init__(
        self,
        degree: int,
        capacity: int,
        device: str,
        levels: tuple[int, ...] = (1, 2, 4),
        host: bool | None = None,
    ):
        if not 1 <= degree <= MAX_DEGREE:
            raise ValueError(f"BernsteinBounds handles degrees 1..{MAX_DEGREE}, got {degree}")
        self.degree = d = int(degree)
        self.device = device
        self.capacity = cap = max(int(capacity), 1)
        exps = graded_exponents(3, d)
        self.monomial_count = len(exps)
        self.levels = tuple(levels)
        per_level = box_cells(self.levels)
        self.level_sizes = [len(c) for c in per_level]
        self.level_offsets = list(np.cumsum([0] + self.level_sizes[:-1]))
        mats, maxima = [], []
        for cells in per_level:
            for lo, width in cells:
                parts = [bernstein_matrix(float(lo[a]), float(width[a]), d) for a in range(3)]
                mats.append(np.stack([p[0] for p in parts]))
                maxima.append(np.stack([p[1] for p in parts]))
        k = 8 * d + 40
        self.gamma = k * _U / (1.0 - k * _U)
        self.exponents = wp.array(exps, dtype=wp.int32, device=device)
        self.matrices = wp.array(np.asarray(mats), dtype=wp.float64, device=device)
        self.column_maxima = wp.array(np.asarray(maxima), dtype=wp.float64, device=device)
        self.host = (not str(device).startswith("cuda")) if host is None else bool(host)
        self._host_tables = (
            exps,
            np.asarray(mats),
            # per cell: mu_1[a] mu_2[b] mu_3[c] of each monomial (the kernel's rounding weights)
            np.stack([m[0][exps[:, 0]] * m[1][exps[:, 1]] * m[2][exps[:, 2]] for m in maxima]),
        )
        self.graphs = LaunchGraphs(device)
        self.capacity = 0
        self.reserve(cap)

    def reserve(self, capacity: int) -> None:
        """Grow the per-check buffers to hold ``capacity`` checks (never shrinks; only here)."""
        if capacity <= self.capacity:
            return
        cap, d, device = int(capacity), self.degree, self.device
        self.capacity = cap
        #: per check: coefficients (monomial_count), coefficient error, active flag (1.0 / 0.0)
        self.inputs = wp.zeros((cap, self.monomial_count + 2), dtype=wp.float64, device=device)
        self.bound = wp.zeros(cap, dtype=wp.float64, device=device)
        widest = max(self.level_sizes)
        self.slab_min = wp.zeros((cap, widest, d + 1), dtype=wp.float64, device=device)
        self.margin = wp.zeros((cap, widest), dtype=wp.float64, device=device)
        self._inputs_host = HostMirror(self.inputs)
        self._bound_host = HostMirror(self.bound)
        self.graphs.clear()

    def launch(self, count: int) -> None:
        """Bound rows 0..count-1 of ``inputs`` into ``bound`` (inactive rows: -1e300)."""
        d = self.degree
        wp.launch(fill_kernel, dim=count, inputs=[wp.float64(_NEG)], outputs=[self.bound], device=self.device)
        for size, offset in zip(self.level_sizes, self.level_offsets):
            wp.launch(
                bernstein_slab_kernel,
                dim=(count, size, d + 1),
                inputs=[
                    self.exponents,
                    self.monomial_count,
                    d,
                    self.matrices,
                    self.column_maxima,
                    int(offset),
                    wp.float64(self.gamma),
                    self.inputs,
                    self.bound,
                ],
                outputs=[self.slab_min, self.margin],
                device=self.device,
            )
            wp.launch(
                level_reduce_kernel,
                dim=count,
                inputs=[size, d + 1, self.slab_min, self.margin],
                outputs=[self.bound],
                device=self.device,
            )

    def evaluate(
        self,
        coefficients: np.ndarray,
        coefficient_error: np.ndarray | None = None,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Host convenience: (count, n) coefficients -> (count,) lower bounds over |u| <= 1.

        One upload (coefficients, errors and flags packed), one graph replay (or the launches),
        one download; buffers grow when a larger batch comes.
        """
        coefficients = np.asarray(coefficients, dtype=np.float64)
        if coefficients.ndim != 2 or coefficients.shape[1] != self.monomial_count:
            raise ValueError(f"coefficients must be (count, {self.monomial_count}), got {coefficients.shape}")
        count = coefficients.shape[0]
        if count == 0:
            return np.zeros(0)
        if self.host:
            return self._evaluate_host(coefficients, coefficient_error, active)
        dim = launch_dim(count, self.device)
        self.reserve(dim)
        host = self._inputs_host.host
        n = self.monomial_count
        host[:count, :n] = coefficients
        host[:count, n] = 0.0 if coefficient_error is None else coefficient_error
        host[:count, n + 1] = 1.0 if active is None else np.asarray(active, dtype=bool)
        host[count:dim, n + 1] = 0.0  # rows of the rounded-up launch beyond the batch: skipped
        self._inputs_host.upload(dim)
        self.graphs.run(dim, lambda: self.launch(dim))
        return self._bound_host.download(count).copy()

    def _evaluate_host(self, coefficients, coefficient_error, active) -> np.ndarray:
        """The kernels' computation in NumPy: per level, for the checks not yet certified,
        max(bound, min over cells of (min_ijk B_ijk - 2 gamma_K rounding 1.01 - error)) with
        B = M1 x M2 x M3 b as three matrix products (the rounding analysis of the module
        docstring holds for any summation order: each B_ijk is still a sum over <= K products)."""
        m = self.degree + 1
        count = len(coefficients)
        error = np.zeros(count) if coefficient_error is None else np.asarray(coefficient_error, np.float64)
        active = np.ones(count, bool) if active is None else np.asarray(active, dtype=bool)
        exps, matrices, weights = self._host_tables
        cube = np.zeros((count, m * m * m))
        cube[:, (exps[:, 0] * m + exps[:, 1]) * m + exps[:, 2]] = coefficients
        cube = cube.reshape(count, m, m * m)
        absolute = np.abs(coefficients)
        bound = np.full(count, _NEG)
        for size, offset in zip(self.level_sizes, self.level_offsets):
            rows = np.nonzero(active & ~(bound > 0.0))[0]
            if len(rows) == 0:
                continue
            lowest = np.full(len(rows), _POS)
            for cell in range(offset, offset + size):
                m1, m2, m3 = matrices[cell]
                table = np.matmul(m1, cube[rows]).reshape(len(rows), m, m, m)  # (check, i, b, c)
                table = np.matmul(m2, table)  # (check, i, j, c)
                values = (table.reshape(-1, m) @ m3.T).reshape(len(rows), -1)  # (check, ijk)
                margin = 2.0 * self.gamma * (absolute[rows] @ weights[cell]) * 1.01 + error[rows]
                lowest = np.minimum(lowest, values.min(axis=1) - margin)
            bound[rows] = np.maximum(bound[rows], lowest)
        return bound


@functools.lru_cache(maxsize=8)
def _root_tables(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m, mu = bernstein_matrix(-1.0, 2.0, degree)
    return graded_exponents(3, degree), m, mu


@functools.lru_cache(maxsize=8)
def _half_matrices(degree: int) -> np.ndarray:
    """(2, d+1, d+1) de Casteljau at t = 1/2 as matrices: left[i, j] = C(i, j)/2^i (j <= i),
    right[i, j] = C(d-i, j-i)/2^(d-i) (j >= i). Dyadic rationals, exact in float64; rows are
    non-negative and sum to 1 (convex combinations)."""
    d = degree
    out = np.zeros((2, d + 1, d + 1))
    for i in range(d + 1):
        for j in range(i + 1):
            out[0, i, j] = math.comb(i, j) / 2.0**i
        for j in range(i, d + 1):
            out[1, i, j] = math.comb(d - i, j - i) / 2.0 ** (d - i)
    return out


def _split_all(bern: np.ndarray) -> np.ndarray:
    """(n, m, m, m) Bernstein boxes -> (n * 8, m, m, m), children ordered (half_x, half_y, half_z)
    with half 1 the upper half."""
    m = bern.shape[1]
    stacked = _half_matrices(m - 1).reshape(2 * m, m)
    out = bern
    for axis in range(3):
        count = out.shape[0]
        moved = np.moveaxis(out, axis + 1, 1).reshape(count, m, m * m)
        split = np.matmul(stacked, moved).reshape(count, 2, m, m, m)
        out = np.moveaxis(split, 2, axis + 2).reshape(2 * count, m, m, m)
    return out


def ball_multiplier_bound(
    lo: np.ndarray, width: np.ndarray, bern: np.ndarray, allowance: float, degree: int
) -> np.ndarray:
    """Sound lower bounds of g over box ∩ unit ball, for boxes that reach outside the ball.

    lo (n, 3), width (3,): the boxes [lo, lo + width]; bern (n, m) their computed Bernstein
    coefficients of g (m = (d+1)^3, within ``allowance`` of the exact ones). Returns (n,) numbers
    <= min of the exact g over box ∩ {|u| <= 1} (with lam = 0, the plain bound, where no
    multiplier helps).

    For any lam >= 0, h = g + lam (|u|^2 - 1) <= g on the ball (there |u|^2 - 1 <= 0), so a lower
    bound of h over the whole box bounds g over its part in the ball: the multiplier discounts the
    part outside, where g may be negative although it is positive on the ball (a pair tangent to
    the contour from outside: its minimum sits on the sphere, and the plain bound needs boxes too
    small for the budget). The Bernstein coefficients of |u|^2 - 1 in degree d are sums of one
    per axis (sum_j b_j = 1): u_a^2 on [l, l + w] has b_k = l^2 + 2 l w k/d + w^2 k(k-1)/(d(d-1)),
    computed within eps_q = 256 u of the exact ones (|l| <= 1, w <= 2; a few roundings of terms
    <= 4). lam is the middle of the interval where every coefficient of h exceeds the allowance
    (0 if that is empty), and the bound is min(B_g + lam B_q - 4u (|B_g| + lam |B_q|)) - allowance
    - lam eps_q: the exact coefficients of h are at least that (input errors plus the two
    roundings of the sum), and h >= its least Bernstein coefficient on the box.
    """
    d = int(degree)
    n = len(lo)
    k = np.arange(d + 1)
    one, two = k / d, k * (k - 1) / (d * (d - 1))
    sq = [lo[:, a, None] ** 2 + 2.0 * lo[:, a, None] * width[a] * one + width[a] ** 2 * two for a in range(3)]
    q = (sq[0][:, :, None, None] + sq[1][:, None, :, None] + sq[2][:, None, None, :] - 1.0).reshape(n, -1)
    slack = bern - allowance
    up, down = q > 0.0, q < 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.where(up, -slack / np.where(up, q, 1.0), -np.inf).max(axis=1)  # lam >= need
        room = np.where(down, slack / np.where(down, -q, 1.0), np.inf).min(axis=1)  # lam <= room
    need = np.maximum(need, 0.0)
    lam = np.where(np.isfinite(room) & (room > need), 0.5 * (need + room), need)[:, None]
    h = bern + lam * q - 4.0 * _U * (np.abs(bern) + lam * np.abs(q))
    return h.min(axis=1) - allowance - lam[:, 0] * 256.0 * _U


def refine_start(coefficients: np.ndarray, coefficient_error: float, degree: int) -> tuple[np.ndarray, float, float]:
    """The root box of ``refine_bound``'s search: (B (d+1, d+1, d+1) the Bernstein coefficients of g
    over [-1, 1]^3, A the absolute-value majorant of that conversion, the allowance before any
    split: 2 gamma_K A 1.01 + the coefficient error, K = 8 d + 40)."""
    d = int(degree)
    size = d + 1
    exps, m, mu = _root_tables(d)
    cube = np.zeros((size,) * 3)
    cube[exps[:, 0], exps[:, 1], exps[:, 2]] = coefficients
    # B_ijk = sum_abc M_ia M_jb M_kc b_abc as three matrix products (any order of each sum: the
    # rounding bound below counts <= K roundings on every path)
    root = np.matmul(m, (m @ cube.reshape(size, size * size)).reshape(size, size, size)) @ m.T
    # A = sum_abc mu_a mu_b mu_c |b_abc| (an upper bound; its own rounding is covered by the 1.01)
    majorant = float(((np.abs(cube) @ mu) @ mu) @ mu)
    k = 8 * d + 40
    base = 2.0 * k * _U / (1.0 - k * _U) * majorant * 1.01 + coefficient_error
    return root, majorant, base


def refine_bound(
    coefficients: np.ndarray,
    coefficient_error: float,
    degree: int,
    budget: int = 4000,
    *,
    ball_multiplier: bool = True,
) -> tuple[int, float]:
    """Host-side adaptive continuation of stage 2 for one check the fixed levels left undecided.

    Branch and bound on the Bernstein form of g over [-1, 1]^3, all open boxes at once: a box is
    done when its minimum coefficient minus the error allowance is > 0, when it reaches outside
    the ball and ``ball_multiplier_bound`` proves g > 0 on its part in the ball, or when it misses
    the unit ball; otherwise it is halved by de Casteljau. A box corner inside the ball (|u| <= 1 - 1e-8)
    whose Bernstein coefficient (the exact value of g there) is below -allowance is a witness that
    g < 0 inside the ball. Soundness: as in the module docstring, plus de Casteljau at 1/2 is a
    convex combination with exact dyadic weights (``_half_matrices``), so after s one-axis splits
    every coefficient is within (d + 2) s u max|B| of its exact value (max|B| <= A, the
    absolute-value majorant of the root conversion), whatever the order of the d + 1 products'
    sum (so on any device). Boxes are split along x, y, z in turn. ``kernels.refine.WarpRefiner``
    runs the same search for many checks at once on a device.

    ball_multiplier: use ``ball_multiplier_bound`` on boxes reaching outside the ball (False: the
    plain box bounds only, as before 2026-12-21; for comparisons and recorded runs).

    Returns (verdict, value): (1, lower bound > 0) certified, (-1, g at the witness) negative,
    (0, best lower bound) when more than ``budget`` boxes would be needed.
    """
    d = int(degree)
    root, majorant, base = refine_start(coefficients, coefficient_error, d)
    lo = np.full((1, 3), -1.0)
    bern = root[None]
    width = np.full(3, 2.0)
    lowest = math.inf
    processed = 0
    corner_index = np.array(list(itertools.product((0, -1), repeat=3)))
    upper_corner = corner_index[None] == -1
    halves = _half_matrices(d).reshape(2 * (d + 1), d + 1)
    # the multiplier needs |u|^2 - 1 in degree d
    ball_multiplier = ball_multiplier and d >= 2
    # one axis per step (x, y, z, x, ...): every box of a step has the same widths
    for splits in range(3 * 40):
        keep = np.linalg.norm(np.clip(0.0, lo, lo + width), axis=-1) <= 1.0
        lo, bern = lo[keep], bern[keep]
        if len(lo) == 0:
            return 1, lowest
        allowance = base + ((d + 2) * splits + 3) * 2.0 * _U * majorant
        flat = bern.reshape(len(lo), -1)
        low = flat.min(axis=1) - allowance
        done = low > 0.0
        if ball_multiplier:  # boxes reaching outside the ball: g over their part in it
            beyond = ~done & (np.linalg.norm(np.maximum(np.abs(lo), np.abs(lo + width)), axis=-1) > 1.0)
            if beyond.any():
                rows = np.flatnonzero(beyond)
                low[rows] = ball_multiplier_bound(lo[rows], width, flat[rows], allowance, d)
                done = low > 0.0
        if done.any():
            lowest = min(lowest, float(low[done].min()))
        lo, bern, low = lo[~done], bern[~done], low[~done]
        if len(lo) == 0:
            return 1, lowest
        values = bern[:, corner_index[:, 0], corner_index[:, 1], corner_index[:, 2]]  # (n, 8)
        points = lo[:, None, :] + width * upper_corner
        inside = np.linalg.norm(points, axis=-1) <= 1.0 - 1e-8
        witness = inside & (values < -allowance)
        if witness.any():
            return -1, float(values[witness].min())
        count, size = len(lo), d + 1
        processed += count
        if processed + 2 * count > budget:
            return 0, min(lowest, float(low.min()))
        axis = splits % 3
        moved = np.moveaxis(bern, axis + 1, 1).reshape(count, size, size * size)
        split = (halves @ moved).reshape(count, 2, size, size, size)
        bern = np.moveaxis(split, 2, axis + 2).reshape(2 * count, size, size, size)
        width = width.copy()
        width[axis] *= 0.5
        upper = lo.copy()
        upper[:, axis] += float(width[axis])
        lo = np.stack([lo, upper], 1).reshape(-1, 3)
    return 0, min(lowest, float(low.min()))


@wp.kernel
def symmetric_power_step_kernel(
    parents: wp.array(dtype=wp.int32),
    parent_var: wp.array(dtype=wp.int32),
    gather: wp.array2d(dtype=wp.int32),
    variable_count: int,
    previous_offset: int,
    previous_count: int,
    offset: int,
    new_count: int,
    matrices_in: wp.array3d(dtype=wp.float64),
    powers: wp.array2d(dtype=wp.float64),  # (E, all degrees): reads degree j - 1, writes j
):
    """Column b of S_j(M): y^b = y_i y^(b - e_i) with y_i = M_i . v (one linear-form product)."""
    # degree j is stored transposed, (n_old_j, n_new_j) row-major from ``offset``, so that this
    # thread reads and writes contiguously
    e, b = wp.tid()
    p = parents[b]
    i = parent_var[b]
    for g in range(new_count):
        acc = wp.float64(0.0)
        for v in range(variable_count):
            src = gather[v, g]
            if src < previous_count:
                acc += matrices_in[e, i, v] * powers[e, previous_offset + p * previous_count + src]
        powers[e, offset + b * new_count + g] = acc


class WarpSymmetricPowers:
    """Warp version of ``planner.safety.sos.SymmetricPowers.compute``: S_j(M) for j = 0..degree.

    Built from the index tables of a ``SymmetricPowers`` (``tables``). All degrees live in one
    (capacity, total) buffer, so ``compute(matrices (E, 3, k))`` is one upload, one graph replay
    (or ``degree`` launches) and one download; it returns host arrays (E, n_new_j, n_old_j),
    views valid until the next call. Buffers grow when a larger batch comes.
    """

    def __init__(self, tables, capacity: int, device: str):
        self.degree = tables.degree
        self.variable_count = self.k = tables.variable_count
        self.device = device
        self.parents, self.parent_var, self.gather = [None], [None], [None]
        self.sizes = [(1, 1)]  # (n_old_j, n_new_j)
        for j in range(1, self.degree + 1):
            self.parents.append(wp.array(tables.parents[j].astype(np.int32), dtype=wp.int32, device=device))
            self.parent_var.append(
                wp.array(tables.parent_var[j].astype(np.int32), dtype=wp.int32, device=device)
            )
            self.gather.append(wp.array(tables.gather[j].astype(np.int32), dtype=wp.int32, device=device))
            self.sizes.append((len(tables.parents[j]), tables.gather[j].shape[1]))
        self.offsets = [int(x) for x in np.cumsum([0] + [a * b for a, b in self.sizes])]
        self.graphs = LaunchGraphs(device)
        self.capacity = 0
        self.reserve(capacity)

    def reserve(self, capacity: int) -> None:
        """Grow the buffers to hold ``capacity`` matrices (never shrinks; only here)."""
        if capacity <= self.capacity:
            return
        cap = self.capacity = max(int(capacity), 1)
        initial = np.zeros((cap, self.offsets[-1]))
        initial[:, 0] = 1.0  # S_0 = [1]
        self.powers = wp.array(initial, dtype=wp.float64, device=self.device)
        self.matrices = wp.zeros((cap, 3, self.variable_count), dtype=wp.float64, device=self.device)
        self._powers_host = HostMirror(self.powers)
        self._matrices_host = HostMirror(self.matrices)
        self.graphs.clear()

    def launch(self, count: int) -> None:
        for j in range(1, self.degree + 1):
            wp.launch(
                symmetric_power_step_kernel,
                dim=(count, self.sizes[j][0]),
                inputs=[
                    self.parents[j],
                    self.parent_var[j],
                    self.gather[j],
                    self.variable_count,
                    self.offsets[j - 1],
                    self.sizes[j - 1][1],
                    self.offsets[j],
                    self.sizes[j][1],
                    self.matrices,
                ],
                outputs=[self.powers],
                device=self.device,
            )

    def compute(self, matrices: np.ndarray) -> list[np.ndarray]:
        matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, self.variable_count)
        count = len(matrices)
        if count == 0:
            return [np.ones((0, a, b)) for b, a in self.sizes]
        dim = launch_dim(count, self.device)
        self.reserve(dim)
        self._matrices_host.host[:count] = matrices
        self._matrices_host.upload(count)
        self.graphs.run(dim, lambda: self.launch(dim))
        flat = self._powers_host.download(count)
        return [
            flat[:, self.offsets[j] : self.offsets[j + 1]].reshape(count, *self.sizes[j]).transpose(0, 2, 1)
            for j in range(self.degree + 1)
        ]

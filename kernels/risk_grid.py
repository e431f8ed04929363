"""A precomputed Cantelli risk field of static obstacles, sampled trilinearly (Warp, float32).

The obstacles do not move during a run, so MPPI's risk cost need not evaluate the degree-12
moment polynomials (kernels/risk_field.py) at every probe point of every iteration. Once per
scene each obstacle i gets a regular grid in its local frame holding the *standardised margin*

    z_i(p) = P2 / sqrt(V)               (mean of o over its standard deviation; clipped to +-Z_MAX)

from which the Cantelli bound is recovered exactly as

    risk = V / (V + P2^2) = 1 / (1 + z^2)   if z > 0,        1   if z <= 0.

(V = P1 - P2^2 is the obstacle's variance polynomial, formed from the parameter covariances so that
it does not cancel: scenes/obstacle.py.)

Why z and not the risk itself: for o = f(p) - w the margin z = (f - E w) / std(w) is a scaled
polynomial, smooth across the contour, while the risk falls from 1 to ~0 across a shell thinner
than a grid cell (franka_hearts' second heart: std(w) = 0.01). Interpolating z instead of the risk
cuts the error near the contours 2-6x (mean) and ~4x (max) at the same grid (docs/benchmarks.md).

Build (host, float64, from the exact P2/V coefficients): on a tensor grid a polynomial is three
small contractions, P(x_a, y_b, z_c) = sum_{ijk} C_ijk x_a^i y_b^j z_c^k (Vandermonde factors), so
a 96^3 grid of a degree-12 polynomial takes milliseconds. The box is grown until the risk on its
boundary nodes is at most ``floor`` and then tightened to the nodes above it plus two cells; outside
the box the field continues its boundary value (<= floor), so the error there is at most ``floor``
wherever the risk keeps decaying away from the obstacle.

Error estimate (stated per cell, ``RiskGridModel.cell_bound``): tensor-product linear interpolation
of a function with bounded second derivatives errs by at most sum_k h_k^2 / 8 max|d^2 z / dx_k^2|;
the second derivatives are estimated by the grid's second differences over the cell and its
neighbours (times ``SAFETY`` = 2), and mapped to the risk through the largest |d risk / d z| =
2 z / (1 + z^2)^2 (at most 3 sqrt(3) / 8) over the cell's z range. An estimate, not a proof: the
cost needs a smooth cheap signal; the gate certifies against the exact polynomials.

``RiskGrid`` holds the device arrays (allocated once); ``sample`` gives per-obstacle risks at points
and ``ellipsoid_cost`` the risk cost of probed link ellipsoids, one launch each, no allocation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import warp as wp
from scipy.ndimage import maximum_filter

__all__ = [
    "Z_MAX",
    "RiskGridModel",
    "RiskGrid",
    "UnboundedRiskError",
    "build_risk_grid",
    "polynomial_on_grid",
    "risk_from_margin",
    "risk_grid_points_kernel",
    "ellipsoid_risk_cost_kernel",
]

Z_MAX = 100.0
"""Clip of the stored margin: |z| = 100 is a risk of 1e-4 (z > 0) or certainly inside (z < 0)."""
BLOCK = wp.constant(4)
"""Cells per side of the blocks whose least margin lets the cost kernel skip a probe's 8 loads."""
SAFETY = 2.0
"""Factor on the second-difference estimate of the interpolation error."""
_CLIP_RISK = 1.0 / (1.0 + Z_MAX**2)  # the largest risk the clip hides
_PEAK_SLOPE = 3.0 * np.sqrt(3.0) / 8.0  # max over z > 0 of |d/dz 1/(1+z^2)|, at z = 1/sqrt(3)


# --------------------------------------------------------------------------------------- build
def _dense_coefficients(exponents: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    exponents = np.asarray(exponents, dtype=np.int64).reshape(-1, 3)
    shape = tuple(int(d) + 1 for d in exponents.max(axis=0)) if len(exponents) else (1, 1, 1)
    dense = np.zeros(shape)
    np.add.at(dense, tuple(exponents.T), np.asarray(coefficients, dtype=np.float64))
    return dense


def polynomial_on_grid(exponents: np.ndarray, coefficients: np.ndarray, axes) -> np.ndarray:
    """A polynomial in (x, y, z) at every node of the tensor grid ``axes`` (three 1-D arrays),
    float64, shape (len(ax), len(ay), len(az)): sum_ijk C_ijk x^i y^j z^k by three contractions."""
    dense = _dense_coefficients(exponents, coefficients)
    vandermonde = [np.asarray(a, np.float64)[:, None] ** np.arange(d) for a, d in zip(axes, dense.shape)]
    t = np.tensordot(vandermonde[0], dense, axes=(1, 0))  # (nx, j, k)
    t = np.tensordot(t, vandermonde[1], axes=(1, 1))  # (nx, k, ny)
    t = np.tensordot(t, vandermonde[2], axes=(1, 1))  # (nx, ny, nz)
    return t


def risk_from_margin(z: np.ndarray) -> np.ndarray:
    """Cantelli risk 1 / (1 + z^2) for z > 0, else 1 (NumPy, elementwise)."""
    z = np.asarray(z, dtype=np.float64)
    return np.where(z > 0, 1.0 / (1.0 + np.square(z)), 1.0)


def _margin(variance: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """z = P2 / sqrt(V), +-Z_MAX where the variance vanishes (a certain obstacle)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(variance > 0, p2 / np.sqrt(np.where(variance > 0, variance, 1.0)), np.sign(p2) * np.inf)
    z = np.where(np.isnan(z), 0.0, z)
    return np.clip(z, -Z_MAX, Z_MAX)


def _margin_on_box(p2_poly, variance_poly, lo, hi, counts) -> tuple[np.ndarray, list[np.ndarray]]:
    axes = [np.linspace(lo[k], hi[k], int(counts[k])) for k in range(3)]
    p2 = polynomial_on_grid(*p2_poly, axes)
    variance = polynomial_on_grid(*variance_poly, axes)
    return _margin(variance, p2), axes


def _boundary_max(values: np.ndarray) -> float:
    return float(max(values[[0, -1]].max(), values[:, [0, -1]].max(), values[:, :, [0, -1]].max()))


class UnboundedRiskError(ValueError):
    """An obstacle whose risk stays above the grid's floor far from its origin (a floor plane, an
    endless pole): no finite box holds it, so it cannot be gridded."""


def _find_box(p2_poly, variance_poly, lo, hi, floor: float, search_cells: int = 32, max_half: float = 16.0):
    """Grow [lo, hi] about its centre until the risk on the boundary nodes of a coarse grid is <=
    floor, then tighten it to the nodes above floor plus two coarse cells."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    counts = np.full(3, search_cells + 1)
    while True:
        z, axes = _margin_on_box(p2_poly, variance_poly, lo, hi, counts)
        risk = risk_from_margin(z)
        if _boundary_max(risk) <= floor:
            break
        centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        if half.max() > max_half:
            raise UnboundedRiskError(f"the risk stays above {floor:g} beyond {max_half:g} m of the obstacle's origin")
        lo, hi = centre - 2.0 * half, centre + 2.0 * half
    above = risk > floor
    if not above.any():
        return None
    index = np.argwhere(above)
    step = (hi - lo) / search_cells
    new_lo = np.array([axes[k][index[:, k].min()] for k in range(3)]) - 2.0 * step
    new_hi = np.array([axes[k][index[:, k].max()] for k in range(3)]) + 2.0 * step
    return np.maximum(new_lo, lo), np.minimum(new_hi, hi)


def _cell_max(values: np.ndarray, ring: int = 0) -> np.ndarray:
    """Max over the 8 corner nodes of every cell and ``ring`` layers of nodes around them:
    (nx, ny, nz) -> (nx-1, ny-1, nz-1)."""
    size = 2 + 2 * ring  # nodes i - ring .. i + 1 + ring of cell i
    return maximum_filter(values, size=size, mode="nearest", origin=-1)[:-1, :-1, :-1]


def _second_difference_bound(z: np.ndarray) -> np.ndarray:
    """Per cell (nx-1, ny-1, nz-1): SAFETY / 8 sum_k max |z[i+1] - 2 z[i] + z[i-1]| along axis k over
    the cell's nodes and their neighbours (second differences in index units = h_k^2 z_kk)."""
    total = np.zeros(tuple(n - 1 for n in z.shape))
    for axis in range(3):
        pad = [(0, 0)] * 3
        pad[axis] = (1, 1)
        d2 = np.pad(np.abs(np.diff(z, n=2, axis=axis)), pad, mode="edge")  # at the nodes
        total += _cell_max(d2, ring=1)
    return SAFETY * total / 8.0


def _slope_over(z_lo: np.ndarray, z_hi: np.ndarray) -> np.ndarray:
    """max |d risk / dz| over [z_lo, z_hi] (elementwise): 0 for z <= 0, 2z/(1+z^2)^2 unimodal on z > 0."""
    slope = lambda z: np.where(z > 0, 2.0 * z / np.square(1.0 + np.square(z)), 0.0)  # noqa: E731
    peak = 1.0 / np.sqrt(3.0)
    inside = (z_lo <= peak) & (z_hi >= peak)
    return np.where(inside, _PEAK_SLOPE, np.maximum(slope(z_lo), slope(z_hi)))


@dataclass
class RiskGridModel:
    """Host (NumPy) arrays of the grids of K obstacles, each in its local frame.

    margin: (K, NX, NY, NZ) float32, z at the nodes (padded with the obstacle's last node where its
    grid is smaller). counts: (K, 3) nodes per axis. lower: (K, 3) local position of node (0, 0, 0)
    [m]. spacing: (K, 3) [m]. world_to_local: (K, 4, 4). floor: the risk bound outside the boxes.
    build_seconds: host time of the build (``cell_bound``, computed on demand, not included).
    """

    margin: np.ndarray
    counts: np.ndarray
    lower: np.ndarray
    spacing: np.ndarray
    world_to_local: np.ndarray
    floor: float
    build_seconds: float

    def __post_init__(self):
        self._cell_bounds: dict[int, np.ndarray] = {}

    @property
    def obstacle_count(self) -> int:
        return len(self.counts)

    def cell_bound(self, obstacle: int) -> np.ndarray:
        """The stated risk error of every cell of obstacle ``obstacle``'s grid, (nx-1, ny-1, nz-1)
        (module doc: second differences of z, times SAFETY, through the slope of the risk)."""
        bound = self._cell_bounds.get(obstacle)
        if bound is None:
            nx, ny, nz = self.counts[obstacle]
            z = self.margin[obstacle, :nx, :ny, :nz].astype(np.float64)
            bound_z = _second_difference_bound(z)
            slope = _slope_over(-_cell_max(-z) - bound_z, _cell_max(z) + bound_z)
            # + the clip at Z_MAX (risk 1e-4) and float32 rounding; a risk error is never above 1
            bound = np.minimum(bound_z * slope + _CLIP_RISK + 1e-6, 1.0)
            self._cell_bounds[obstacle] = bound
        return bound

    @property
    def error_bound(self) -> float:
        """The largest stated risk error: max over cells of ``cell_bound`` and ``floor`` (outside)."""
        return float(max([self.floor] + [float(self.cell_bound(i).max()) for i in range(self.obstacle_count)]))

    def cell_bound_at(self, obstacle: int, points_world: np.ndarray) -> np.ndarray:
        """``cell_bound`` of the cell holding each (n, 3) world point (``floor`` outside the box)."""
        local = np.asarray(points_world, np.float64) @ self.world_to_local[obstacle, :3, :3].T
        local = local + self.world_to_local[obstacle, :3, 3]
        u = (local - self.lower[obstacle]) / self.spacing[obstacle]
        counts = self.counts[obstacle]
        outside = np.any((u < 0) | (u > counts - 1), axis=-1)
        index = np.clip(np.floor(u).astype(np.int64), 0, counts - 2)
        bound = self.cell_bound(obstacle)[index[:, 0], index[:, 1], index[:, 2]]
        return np.where(outside, max(self.floor, float(bound.max(initial=0.0))), bound)

    def node_points(self, obstacle: int) -> np.ndarray:
        """World positions of obstacle ``obstacle``'s grid nodes, (nx, ny, nz, 3) [m]."""
        axes = [self.lower[obstacle, k] + self.spacing[obstacle, k] * np.arange(self.counts[obstacle, k])
                for k in range(3)]  # fmt: skip
        local = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        local_to_world = np.linalg.inv(self.world_to_local[obstacle])
        return local @ local_to_world[:3, :3].T + local_to_world[:3, 3]


_CACHE: dict[tuple, RiskGridModel] = {}


def build_risk_grid(
    moment_polynomials,
    world_to_local: np.ndarray,
    *,
    floor: float = 0.01,
    cells: int = 96,
    bounds=None,
) -> RiskGridModel:
    """Grids of z = P2 / sqrt(V) for each obstacle (module doc), float64 build, cached.

    moment_polynomials: per obstacle ((P2 exponents (M, 3), coefficients (M,)), (V exponents,
    coefficients)) in the local frame (``UncertainObstacle.mean_polynomial`` and
    ``variance_polynomial``). world_to_local: (K, 4, 4). floor: the risk the box boundary
    must be below. cells: grid cells along the box's longest side (the spacing is the same on every
    axis). bounds: optional per-obstacle local (min (3,), max (3,)) to start the box search from
    (default a 0.25 m cube about the local origin). Results are cached per process by content.
    """
    if not 0.0 < floor < 1.0:
        raise ValueError(f"floor must lie in (0, 1), got {floor!r}")
    if int(cells) < 4:
        raise ValueError(f"cells must be >= 4, got {cells!r}")
    transforms = np.asarray(world_to_local, dtype=np.float64).reshape(-1, 4, 4)
    key = (
        tuple(
            (np.asarray(e).tobytes(), np.asarray(c, np.float64).tobytes())
            for pair in moment_polynomials for e, c in pair
        ),
        transforms.tobytes(), float(floor), int(cells),
        None if bounds is None else tuple(None if b is None else np.asarray(b, np.float64).tobytes() for b in bounds),
    )  # fmt: skip
    cached = _CACHE.get(key)
    if cached is not None:
        return cached
    start = time.perf_counter()
    margins, counts, lowers, spacings = [], [], [], []
    for index, (p2_poly, variance_poly) in enumerate(moment_polynomials):
        given = None if bounds is None else bounds[index]
        lo, hi = (np.full(3, -0.125), np.full(3, 0.125)) if given is None else given
        box = _find_box(p2_poly, variance_poly, lo, hi, floor)
        if box is None:  # risk <= floor everywhere: one cell at z_max
            lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
            z = np.full((2, 2, 2), Z_MAX)
            count, step = np.array([2, 2, 2]), hi - lo
        else:
            lo, hi = box
            step = float((hi - lo).max()) / int(cells)
            count = np.maximum(np.ceil((hi - lo) / step).astype(np.int64) + 1, 2)
            hi = lo + step * (count - 1)
            z, _ = _margin_on_box(p2_poly, variance_poly, lo, hi, count)
            step = np.full(3, step)
        margins.append(z)
        counts.append(np.asarray(count, np.int64))
        lowers.append(np.asarray(lo, np.float64))
        spacings.append(np.asarray(step, np.float64))
    k = len(margins)
    shape = tuple(np.max(counts, axis=0)) if k else (2, 2, 2)
    stacked = np.empty((max(k, 1), *shape), dtype=np.float32)
    stacked.fill(Z_MAX)
    for i, z in enumerate(margins):
        stacked[i] = np.pad(z, [(0, s - n) for s, n in zip(shape, z.shape)], mode="edge")
    model = RiskGridModel(
        margin=stacked,
        counts=np.array(counts, np.int64).reshape(-1, 3),
        lower=np.array(lowers, np.float64).reshape(-1, 3),
        spacing=np.array(spacings, np.float64).reshape(-1, 3),
        world_to_local=transforms[:k],
        floor=float(floor),
        build_seconds=time.perf_counter() - start,
    )
    _CACHE[key] = model
    return model


# ------------------------------------------------------------------------------------- kernels
@wp.func
def _trilinear(
    margin: wp.array4d(dtype=wp.float32), obstacle: int, i: int, j: int, k: int, tx: float, ty: float, tz: float
) -> float:  # fmt: skip
    c00 = wp.lerp(margin[obstacle, i, j, k], margin[obstacle, i + 1, j, k], tx)
    c10 = wp.lerp(margin[obstacle, i, j + 1, k], margin[obstacle, i + 1, j + 1, k], tx)
    c01 = wp.lerp(margin[obstacle, i, j, k + 1], margin[obstacle, i + 1, j, k + 1], tx)
    c11 = wp.lerp(margin[obstacle, i, j + 1, k + 1], margin[obstacle, i + 1, j + 1, k + 1], tx)
    return wp.lerp(wp.lerp(c00, c10, ty), wp.lerp(c01, c11, ty), tz)


@wp.func
def _sample_local(
    margin: wp.array4d(dtype=wp.float32), obstacle: int, count: wp.vec3i, lower: wp.vec3, inv_spacing: wp.vec3,
    local: wp.vec3,
) -> float:  # fmt: skip
    """Trilinear z of obstacle ``obstacle`` at a local point (clamped to the box: its boundary value outside)."""
    u = wp.cw_mul(local - lower, inv_spacing)
    fx = wp.clamp(u[0], 0.0, float(count[0] - 1))
    fy = wp.clamp(u[1], 0.0, float(count[1] - 1))
    fz = wp.clamp(u[2], 0.0, float(count[2] - 1))
    i = wp.min(int(fx), count[0] - 2)
    j = wp.min(int(fy), count[1] - 2)
    k = wp.min(int(fz), count[2] - 2)
    return _trilinear(margin, obstacle, i, j, k, fx - float(i), fy - float(j), fz - float(k))


@wp.func
def _risk(z: float) -> float:
    if z > 0.0:
        return 1.0 / (1.0 + z * z)
    return 1.0


@wp.kernel
def risk_grid_points_kernel(
    # model
    margin: wp.array4d(dtype=wp.float32),
    counts: wp.array(dtype=wp.vec3i),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    inv_spacing: wp.array(dtype=wp.vec3),
    world_to_local: wp.array(dtype=wp.mat44),
    obstacle_count: int,
    # inputs
    points_in: wp.array(dtype=wp.vec3),
    # outputs
    risk_out: wp.array2d(dtype=wp.float32),
):
    pid = wp.tid()
    p = points_in[pid]
    for i in range(obstacle_count):
        local = wp.transform_point(world_to_local[i], p)
        risk_out[pid, i] = _risk(_sample_local(margin, i, counts[i], lower[i], inv_spacing[i], local))


@wp.kernel
def ellipsoid_risk_cost_kernel(
    # model
    margin: wp.array4d(dtype=wp.float32),
    counts: wp.array(dtype=wp.vec3i),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    inv_spacing: wp.array(dtype=wp.vec3),
    world_to_local: wp.array(dtype=wp.mat44),
    obstacle_count: int,
    block_min: wp.array4d(dtype=wp.float32),
    probes: wp.array(dtype=wp.vec3),
    threshold: float,
    inv_delta: float,
    skip_outside: int,
    z_skip: float,
    # inputs
    centres_in: wp.array3d(dtype=wp.vec3),
    axes_in: wp.array3d(dtype=wp.mat33),
    # outputs
    cost_out: wp.array3d(dtype=wp.float32),
):
    n, h, e = wp.tid()
    c = centres_in[n, h, e]
    L = axes_in[n, h, e]
    total = float(0.0)  # noqa: UP018 - Warp needs a dynamic (loop-mutable) variable
    for i in range(obstacle_count):
        T = world_to_local[i]
        local_c = wp.transform_point(T, c)
        A = wp.mat33(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2]) * L
        # every probe u has |u| <= 1, so |A u| <= |A|_F: an ellipsoid that far outside the box only
        # meets the boundary extension (risk <= floor <= threshold) and adds nothing
        reach = wp.sqrt(wp.ddot(A, A))
        lo = lower[i]
        hi = upper[i]
        away = (local_c[0] < lo[0] - reach or local_c[0] > hi[0] + reach
                or local_c[1] < lo[1] - reach or local_c[1] > hi[1] + reach
                or local_c[2] < lo[2] - reach or local_c[2] > hi[2] + reach)  # fmt: skip
        if skip_outside != 0 and away:
            continue
        count = counts[i]
        inv = inv_spacing[i]
        for pr in range(probes.shape[0]):
            u = wp.cw_mul(local_c + A * probes[pr] - lo, inv)
            fx = wp.clamp(u[0], 0.0, float(count[0] - 1))
            fy = wp.clamp(u[1], 0.0, float(count[1] - 1))
            fz = wp.clamp(u[2], 0.0, float(count[2] - 1))
            ci = wp.min(int(fx), count[0] - 2)
            cj = wp.min(int(fy), count[1] - 2)
            ck = wp.min(int(fz), count[2] - 2)
            # trilinear z >= the least node z of its block: above z_skip the risk is below threshold
            if block_min[i, ci / BLOCK, cj / BLOCK, ck / BLOCK] > z_skip:
                continue
            z = _trilinear(margin, i, ci, cj, ck, fx - float(ci), fy - float(cj), fz - float(ck))
            total += wp.max(_risk(z) - threshold, 0.0) * inv_delta
    cost_out[n, h, e] = total


def _block_min(model: RiskGridModel, block: int) -> np.ndarray:
    """(K, BX, BY, BZ) float32: the least node margin of each block of block^3 cells (nodes
    block*b .. block*(b+1) per axis), so every trilinear value inside a block is at least it."""
    k = max(model.obstacle_count, 1)
    cells = np.maximum(model.counts - 1, 1) if model.obstacle_count else np.ones((1, 3), np.int64)
    shape = tuple(int(v) for v in (-(-cells.max(axis=0) // block)))
    out = np.full((k, *shape), Z_MAX, dtype=np.float32)
    for i in range(model.obstacle_count):
        nx, ny, nz = model.counts[i]
        cell_min = -_cell_max(-model.margin[i, :nx, :ny, :nz])  # least corner of every cell
        blocks = [-(-n // block) for n in cell_min.shape]
        padded = np.full([b * block for b in blocks], np.inf, dtype=np.float32)
        padded[: cell_min.shape[0], : cell_min.shape[1], : cell_min.shape[2]] = cell_min
        tiled = padded.reshape(blocks[0], block, blocks[1], block, blocks[2], block)
        out[i, : blocks[0], : blocks[1], : blocks[2]] = tiled.min(axis=(1, 3, 5))
    return out


class RiskGrid:
    """A ``RiskGridModel`` on one Warp device (arrays uploaded once).

    ``sample(points, out)``: per-obstacle risk (M, K) at world points (M,) vec3.
    ``ellipsoid_cost(centres, axes, probes, threshold, delta, out)``: for ellipsoids
    (N, H, E) (centre vec3, axes mat33 with points c + L u), out[n, h, e] = sum_{probes u, obstacles i}
    relu(risk_i(c + L u) - threshold) / delta, the probes u (P,) vec3 in the unit ball. Launches
    only; allocates nothing.
    """

    def __init__(self, model: RiskGridModel, device: str):
        self.model, self.device = model, device
        self.obstacle_count = model.obstacle_count
        k = max(self.obstacle_count, 1)
        pad = lambda a, fill: np.concatenate([a, np.full((k - len(a), *a.shape[1:]), fill)]) if len(a) < k else a  # noqa: E731
        upper = model.lower + model.spacing * (model.counts - 1)
        self.margin = wp.array(model.margin, dtype=wp.float32, device=device)
        self.counts = wp.array(pad(model.counts, 2).astype(np.int32), dtype=wp.vec3i, device=device)
        self.lower = wp.array(pad(model.lower, 0.0).astype(np.float32), dtype=wp.vec3, device=device)
        self.upper = wp.array(pad(upper, 0.0).astype(np.float32), dtype=wp.vec3, device=device)
        self.inv_spacing = wp.array(
            (1.0 / pad(model.spacing, 1.0)).astype(np.float32), dtype=wp.vec3, device=device
        )
        self.world_to_local = wp.array(
            pad(model.world_to_local, 0.0).astype(np.float32), dtype=wp.mat44, device=device
        )
        self.block_min = wp.array(_block_min(model, int(BLOCK)), dtype=wp.float32, device=device)

    def _model_inputs(self) -> list:
        return [self.margin, self.counts, self.lower, self.upper, self.inv_spacing, self.world_to_local,
                self.obstacle_count]  # fmt: skip

    def sample(self, points: wp.array, out: wp.array, count: int | None = None) -> None:
        """risk (count, K) float32 into ``out`` at world points (count,) vec3 [m]."""
        n = points.shape[0] if count is None else int(count)
        wp.launch(risk_grid_points_kernel, dim=n, inputs=[*self._model_inputs(), points], outputs=[out],
                  device=self.device)  # fmt: skip

    def ellipsoid_cost(
        self, centres: wp.array, axes: wp.array, probes: wp.array, threshold: float, delta: float, out: wp.array
    ) -> None:
        """out (N, H, E) float32 = sum over probes and obstacles of relu(risk - threshold) / delta.

        Ellipsoids whose reach stays outside an obstacle's box skip it when threshold >= floor
        (the boundary extension adds exactly nothing then)."""
        skip = int(float(threshold) >= self.model.floor)
        # risk(z) = 1 / (1 + z^2) < threshold for z > sqrt(1 / threshold - 1); a little above it
        # so that float32 rounding never skips a probe that adds more than rounding
        z_skip = np.sqrt(1.0 / threshold - 1.0) * (1.0 + 1e-5) + 1e-5 if 0.0 < threshold < 1.0 else None
        z_skip = (-Z_MAX - 1.0 if threshold >= 1.0 else 2.0 * Z_MAX) if z_skip is None else float(z_skip)
        wp.launch(
            ellipsoid_risk_cost_kernel,
            dim=centres.shape,
            inputs=[*self._model_inputs(), self.block_min, probes, float(threshold), 1.0 / float(delta), skip,
                    z_skip, centres, axes],  # fmt: skip
            outputs=[out],
            device=self.device,
        )

    def evaluate(self, points_world: np.ndarray) -> np.ndarray:
        """Host convenience: (n, 3) world points -> risk (n, K) float64 (allocates; not for hot loops)."""
        pts = np.ascontiguousarray(np.asarray(points_world, dtype=np.float32).reshape(-1, 3))
        if len(pts) == 0 or self.obstacle_count == 0:
            return np.zeros((len(pts), self.obstacle_count))
        points = wp.array(pts, dtype=wp.vec3, device=self.device)
        out = wp.zeros((len(pts), self.obstacle_count), dtype=wp.float32, device=self.device)
        self.sample(points, out)
        return out.numpy().astype(np.float64)

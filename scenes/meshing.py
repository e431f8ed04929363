"""Risk-contour boundary meshes: the surface { p : risk(p) = Delta } of an obstacle, by marching
cubes over its local bounding box, returned in world coordinates.

The unsafe region U(Delta) = { p : risk(p) > Delta } contains the mean obstacle {P2 <= 0} and the
Cantelli margin around it. The mesh is its closed boundary (the grid is padded with safe cells),
for the viewer and for physics contacts.
"""

from __future__ import annotations

import numpy as np

from .errors import SceneError
from .obstacle import UncertainObstacle

__all__ = [
    "CONTACT_MESH_RESOLUTION",
    "contour_bounding_box",
    "risk_contour_mesh",
    "unsafe_bounds",
    "widen_bounds_to_contour",
]

#: Marching-cubes cells (longest side) of the risk-contour meshes the Newton contact cost collides
#: with. Newton's collide time grows with the triangles; 24 cells (6.9k triangles for
#: franka_hearts' two contours) classify the states touching/free as 64 cells do at a fraction of
#: the time (benchmarks/contact.py; figures in docs/benchmarks.md, "Contact-cost variants"). At 24 cells a heart's mesh lies within 9.6 mm of
#: its 128-cell surface and misses at most 2.9 mm of it: a cost term, not the guarantee (the
#: gate certifies against the exact polynomial contour).
CONTACT_MESH_RESOLUTION = 24


def _local_risk(obstacle: UncertainObstacle, local: np.ndarray) -> np.ndarray:
    return obstacle.risk_local(local)


def unsafe_bounds(
    obstacle: UncertainObstacle,
    delta: float,
    start_half_size: float = 0.125,
    max_half_size: float = 16.0,
    use_bounds: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """A local box that contains U(Delta): the obstacle's ``riskmppi:bounds`` where it has them
    (and ``use_bounds``), else a cube around the local origin grown until the risk on its surface
    (sampled on a 33 x 33 grid per face) is at most Delta. Raises SceneError if the unsafe region
    reaches ``max_half_size`` (e.g. a half-space obstacle): give riskmppi:bounds then.
    """
    if obstacle.bounds is not None and use_bounds:
        return obstacle.bounds
    surface = np.concatenate([face for _, _, face in _box_faces(-np.ones(3), np.ones(3), 33)])
    half = start_half_size
    while half <= max_half_size:
        if np.all(_local_risk(obstacle, surface * half) <= delta):
            return -np.full(3, half), np.full(3, half)
        half *= 2.0
    raise SceneError(
        f"the unsafe region at Delta={delta:g} reaches beyond {max_half_size:g} m of the local origin; "
        "give riskmppi:bounds",
        prim=obstacle.name,
        attribute="riskmppi:bounds",
    )


def _tighten(obstacle, delta, lo, hi, cells: int = 40):
    """Shrink [lo, hi] to the unsafe cells of a coarse grid, padded by two cells (the coarse grid
    can miss features thinner than a cell; two cells of margin keep them inside)."""
    axes = [np.linspace(lo[k], hi[k], cells + 1) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    unsafe = _local_risk(obstacle, grid) > delta
    if not np.any(unsafe):
        return lo, hi
    pts = grid[unsafe]
    pad = 2.0 * (hi - lo) / cells
    return np.maximum(pts.min(0) - pad, lo), np.minimum(pts.max(0) + pad, hi)


def risk_contour_mesh(
    obstacle: UncertainObstacle, delta: float, resolution: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """Boundary of U(Delta) as a triangle mesh: (vertices (V, 3) world [m], faces (F, 3) int64).

    resolution: grid cells along the longest side of the local box. Returns empty arrays when the
    unsafe region is empty inside the box.
    """
    from skimage.measure import marching_cubes

    if not 0.0 < delta < 1.0:
        raise SceneError(f"Delta must lie in (0, 1), got {delta!r}")
    lo, hi = unsafe_bounds(obstacle, delta)
    lo, hi = _tighten(obstacle, delta, np.asarray(lo, float), np.asarray(hi, float))
    step = float((hi - lo).max()) / max(int(resolution), 4)
    counts = np.maximum(np.ceil((hi - lo) / step).astype(int) + 1, 2)
    axes = [np.linspace(lo[k], hi[k], counts[k]) for k in range(3)]
    spacing = np.array([ax[1] - ax[0] for ax in axes])
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    field = _local_risk(obstacle, grid.reshape(-1, 3)).reshape(grid.shape[:3]) - delta
    if not np.any(field > 0):
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    # pad with a safe layer so the surface closes at the box faces
    field = np.pad(field, 1, constant_values=-delta)
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=tuple(spacing))
    local = verts + (lo - spacing)
    faces = faces[:, ::-1].astype(np.int64)  # wind counter-clockwise seen from outside: normals point out
    if np.linalg.det(obstacle.local_to_world[:3, :3]) < 0:  # a mirroring transform flips the winding
        faces = faces[:, ::-1]
    return obstacle.to_world(local), np.ascontiguousarray(faces)


def contour_bounding_box(
    obstacle: UncertainObstacle, delta: float, cells: int = 32, use_bounds: bool = True
) -> tuple[np.ndarray, np.ndarray, bool] | None:
    """World axis-aligned box ((3,) min, (3,) max) [m] around U(Delta) = {risk > Delta} and
    whether U(Delta) reaches the faces of its local box (``riskmppi:bounds`` cut it: meshes and
    the box stop there), or None when the region is empty in its box. The unsafe grid points of a
    ``cells``-cell grid over ``unsafe_bounds``, padded by one cell: the box holds U(Delta) up to
    features thinner than a cell (a summary for people, not a certificate). ``use_bounds=False``:
    the box ``unsafe_bounds`` finds without the obstacle's bounds."""
    lo, hi = (np.asarray(v, dtype=np.float64) for v in unsafe_bounds(obstacle, delta, use_bounds=use_bounds))
    axes = [np.linspace(lo[k], hi[k], cells + 1) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    unsafe = grid[_local_risk(obstacle, grid) > delta]
    if len(unsafe) == 0:
        return None
    cut = bool(np.any(np.isclose(unsafe, lo) | np.isclose(unsafe, hi)))
    pad = (hi - lo) / cells
    corners = np.array(np.meshgrid(*zip(unsafe.min(0) - pad, unsafe.max(0) + pad), indexing="ij"))
    world = obstacle.to_world(corners.reshape(3, -1).T)  # the 8 corners: any affine transform
    return world.min(0), world.max(0), cut


def widen_bounds_to_contour(obstacle: UncertainObstacle, delta: float, max_growth: float = 1.0) -> bool:
    """Grow ``obstacle.bounds`` (local) to hold U(Delta) = {risk > Delta} where it reaches their
    faces, so that the contour's meshes (contacts, display) are not cut there: the union of the
    bounds and the contour's box found without them (``unsafe_bounds``, padded by one cell), by
    at most ``max_growth`` times the bounds' size per side. Returns whether they grew. Bounds
    None, an empty contour, or one no finite box holds (SceneError from ``unsafe_bounds``) are
    left as they are."""
    if obstacle.bounds is None:
        return False
    box = contour_bounding_box(obstacle, delta)
    if box is None or not box[2]:
        return False
    fitted = tuple(np.asarray(b, dtype=np.float64) for b in obstacle.bounds)
    try:
        free = contour_bounding_box(obstacle, delta, use_bounds=False)
    except SceneError:
        free = None
    if free is None:
        return False
    lo_w, hi_w = free[0], free[1]
    corners = np.array(np.meshgrid(*zip(lo_w, hi_w), indexing="ij")).reshape(3, -1).T
    local = obstacle.to_local(corners)  # the world box's 8 corners: any affine frame
    # at most the bounds' own size further per side: a far-off piece of the contour (a fit's
    # spurious lobe) stays out of the meshes (the gate still certifies against all of it)
    reach = max_growth * (fitted[1] - fitted[0])
    floor, ceiling = fitted[0] - reach, fitted[1] + reach
    lo = np.maximum(np.minimum(fitted[0], local.min(0)), floor)
    hi = np.minimum(np.maximum(fitted[1], local.max(0)), ceiling)
    # the grid's box can stop short of a contour thinner than a cell: push out each face on which
    # the risk (a 65 x 65 grid of it) is still above Delta, a tenth of the box at a time
    for _ in range(20):
        pushed = False
        for axis, side in _faces_above(obstacle, delta, lo, hi):
            step = 0.1 * (hi[axis] - lo[axis])
            if side < 0 and lo[axis] > floor[axis]:
                lo[axis], pushed = max(lo[axis] - step, floor[axis]), True
            elif side > 0 and hi[axis] < ceiling[axis]:
                hi[axis], pushed = min(hi[axis] + step, ceiling[axis]), True
        if not pushed:
            break
    obstacle.bounds = (lo, hi)
    return bool(np.any(lo < fitted[0]) or np.any(hi > fitted[1]))


def _box_faces(lo: np.ndarray, hi: np.ndarray, n: int):
    """The six faces of the box [lo, hi] as (axis, side -1 | +1, (n * n, 3) grid points)."""
    s = np.linspace(0.0, 1.0, n)
    a, b = (g.ravel() for g in np.meshgrid(s, s, indexing="ij"))
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        for side, value in ((-1, lo[axis]), (1, hi[axis])):
            face = np.empty((a.size, 3))
            face[:, axis] = value
            face[:, u] = lo[u] + a * (hi[u] - lo[u])
            face[:, v] = lo[v] + b * (hi[v] - lo[v])
            yield axis, side, face


def _faces_above(obstacle: UncertainObstacle, delta: float, lo: np.ndarray, hi: np.ndarray, n: int = 65):
    """The faces (axis, -1 | +1) of the local box [lo, hi] where the risk on an n x n grid exceeds Delta."""
    return [
        (axis, side)
        for axis, side, face in _box_faces(lo, hi, n)
        if float(_local_risk(obstacle, face).max()) > delta
    ]

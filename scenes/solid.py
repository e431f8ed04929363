"""The solid a scan bounds: which points are inside it, samples of its inside, and a cover of it by
tetrahedra.

A fitted obstacle must contain the object, not only its scanned surface: a polynomial that is
<= 0 only near the surface leaves the object's inside reading as safe. What counts as inside:

- a mesh (closed or open): the points of generalised winding number |w(p)| >= 1/2 (Jacobson,
  Kavan and Sorkine-Hornung 2013, "Robust inside-outside segmentation using generalized winding
  numbers")::

      w(p) = (1 / 4 pi) sum_f Omega_f(p),   Omega_f the signed solid angle of triangle f at p

  w is 1 inside a closed outward-wound mesh and 0 outside; for a scan with holes it is close to
  1 inside and falls to 1/2 across a hole. A surface patch that bounds nothing (a height field)
  has |w| < 1/2 off the patch except close to it in its troughs, where it wraps more than half
  of the directions: its inside is that thin layer.
- a point cloud: its convex hull. Assumption (stated in docs/scenes.md): the points sample the
  object's whole outer surface, so the object lies in their hull. A non-convex object is then
  over-approximated by its hull; give a mesh to fit it tighter. Points that span no volume (all
  in one plane, or on one line) bound nothing: like an open patch, only the points are fitted.
"""

from __future__ import annotations

import numpy as np

from .errors import SceneError
from .scan import Scan

__all__ = ["winding_number", "inside_solid", "solid_samples", "hull_tetrahedra"]


def winding_number(points: np.ndarray, triangles: np.ndarray, exact_below: int = 4_000_000) -> np.ndarray:
    """Generalised winding number w at (n, 3) points of (F, 3, 3) triangles (float64, (n,)).

    Exact (``_winding_exact``) when n F < ``exact_below``; otherwise the triangles are grouped in
    grid cells and each cell farther than ``FAR_FACTOR`` times its radius from a point counts as
    its dipole (Barill et al. 2018, "Fast winding numbers for soups and clouds", first order)::

        Omega_cell(p) ~ N . (c - p) / |c - p|^3,   N = sum_f A_f n_f,  c = area-weighted centroid

    whose error falls like (radius / distance)^2; near cells are summed exactly.
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    triangles = np.asarray(triangles, dtype=np.float64)
    if len(points) * len(triangles) < exact_below:
        return _winding_exact(points, triangles)
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])  # 2 A n
    centroid = triangles.mean(axis=1)
    lo = centroid.min(0)
    cells = max(2, int(round((len(triangles) / 40) ** 0.5)))  # about 40 triangles per surface cell
    key = np.floor((centroid - lo) / (np.ptp(centroid, axis=0).max() / cells + 1e-300)).astype(np.int64)
    _, label = np.unique(key, axis=0, return_inverse=True)
    label = label.ravel()
    out = np.zeros(len(points))
    for c in range(int(label.max()) + 1):
        members = np.flatnonzero(label == c)
        tri = triangles[members]
        area = 0.5 * np.linalg.norm(cross[members], axis=1)
        centre = (centroid[members] * area[:, None]).sum(0) / max(area.sum(), 1e-300)
        radius = float(np.linalg.norm(tri - centre, axis=-1).max())
        rel = centre - points
        dist = np.linalg.norm(rel, axis=1)
        near = dist <= FAR_FACTOR * radius
        far = ~near
        normal_area = 0.5 * cross[members].sum(0)
        out[far] += (rel[far] @ normal_area) / dist[far] ** 3 / (4.0 * np.pi)
        if near.any():
            out[near] += _winding_exact(points[near], tri)
    return out


#: A grid cell of triangles counts as its dipole beyond this many of its radii (Barill's beta = 2).
FAR_FACTOR = 2.5


def _winding_exact(points: np.ndarray, triangles: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """Generalised winding number w at (n, 3) points of (F, 3, 3) triangles (float64, (n,)).

    Omega_f = 2 atan2(a . (b x c), |a||b||c| + (a . b)|c| + (b . c)|a| + (c . a)|b|) with a, b, c
    the corners relative to p (Van Oosterom and Strackee 1983).
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    triangles = np.asarray(triangles, dtype=np.float64)
    out = np.zeros(len(points))
    step = max(1, chunk // max(len(triangles), 1))
    t0, t1, t2 = (triangles[None, :, k, :] for k in range(3))  # (1, F, 3)
    for s in range(0, len(points), step):
        p = points[s : s + step, None, :]
        a, b, c = t0 - p, t1 - p, t2 - p  # (n, F, 3)
        ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
        bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
        cx, cy, cz = c[..., 0], c[..., 1], c[..., 2]
        la, lb, lc = (
            np.sqrt(ax * ax + ay * ay + az * az),
            np.sqrt(bx * bx + by * by + bz * bz),
            np.sqrt(cx * cx + cy * cy + cz * cz),
        )
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = (
            la * lb * lc
            + (ax * bx + ay * by + az * bz) * lc
            + (bx * cx + by * cy + bz * cz) * la
            + (cx * ax + cy * ay + cz * az) * lb
        )
        out[s : s + step] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


def inside_solid(scan: Scan, points: np.ndarray) -> np.ndarray:
    """(n,) bool: whether (n, 3) world points lie in the solid of ``scan`` (module docstring)."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if scan.is_mesh:
        return np.abs(winding_number(points, scan.triangles())) >= 0.5
    found = _convex_hull(scan.vertices)  # facets n . (p - centre) + d <= 0 inside (outward normals)
    if found is None:  # the points span no volume: nothing is inside (as for an open patch)
        return np.zeros(len(points), dtype=bool)
    hull, centre = found
    points = points - centre
    inside = np.ones(len(points), dtype=bool)
    for s in range(0, len(hull.equations), 2048):
        eq = hull.equations[s : s + 2048]
        inside &= np.all(points @ eq[:, :3].T + eq[:, 3] <= 0.0, axis=1)
    return inside


def solid_samples(scan: Scan, count: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``count`` points uniform in the solid of ``scan`` (world, (k, 3)) by rejection from its
    bounding box; none for a scan whose solid is empty (an open patch)."""
    lo, hi = scan.vertices.min(0), scan.vertices.max(0)
    found, total = [], 0
    for _ in range(8):
        q = rng.uniform(lo, hi, size=(2 * count, 3))
        q = q[inside_solid(scan, q)]
        found.append(q)
        total += len(q)
        if total >= count or len(q) < 0.02 * count:  # done, or the solid is empty or a sliver
            break
    return np.concatenate(found)[:count] if found else np.zeros((0, 3))


def _convex_hull(vertices: np.ndarray):
    """(scipy's ConvexHull of the (n, 3) points less ``centre``, ``centre``), or None where they span no volume: all in one plane
    (a synthetic table top) or on one line, which qhull refuses ("initial simplex is flat").
    The points are centred first (qhull's precision is relative to the coordinates: a scan placed
    far out failed with "wide merge" errors), and a precision failure of a cloud that does span a
    volume is a SceneError, never taken for a flat one (whose inside would not be covered)."""
    from scipy.spatial import ConvexHull, QhullError

    centred = vertices - vertices.mean(axis=0)
    singular = np.linalg.svd(centred[:: max(1, len(centred) // 100_000)], compute_uv=False)
    if singular[-1] <= 1e-9 * singular[0]:
        return None
    try:
        return ConvexHull(centred), vertices.mean(axis=0)
    except QhullError as exc:
        first = (str(exc).strip().splitlines() or ["qhull error"])[0][:160]
        raise SceneError(f"the convex hull of the points could not be computed (qhull: {first})") from None


def hull_tetrahedra(vertices: np.ndarray) -> np.ndarray:
    """(T, 4, 3) tetrahedra whose union is the convex hull of (n, 3) points (a Delaunay
    tetrahedralisation of the hull's vertices, in centred coordinates); none, (0, 4, 3), where the
    points span no volume."""
    from scipy.spatial import Delaunay, QhullError

    vertices = np.asarray(vertices, dtype=np.float64)
    found = _convex_hull(vertices)
    if found is None:
        return np.zeros((0, 4, 3))
    corners = vertices[found[0].vertices]
    centre = corners.mean(axis=0)
    try:
        simplices = Delaunay(corners - centre).simplices
    except QhullError as exc:
        first = (str(exc).strip().splitlines() or ["qhull error"])[0][:160]
        raise SceneError(f"the hull of the points could not be split into tetrahedra (qhull: {first})") from None
    return corners[simplices]

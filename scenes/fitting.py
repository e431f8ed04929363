"""From a scan to uncertain polynomial obstacles whose mean sublevel set contains the scan.

A scan is first split into its connected pieces (``scenes.scan.scan_pieces``), each fitted on its
own and split further by k-means where one polynomial is not tight: the space between two
separate objects is never part of an obstacle. Each part of a scan gets its own normalised frame, which becomes the obstacle prim's transform::

    p = centre + scale * u          (world [m] -> local u, |u| <= 1 on the part's vertices)

and a polynomial o(u) of total degree D in u with O(1) monomial coefficients. The obstacle is::

    o(x - a, y - b, z - c) - l <= 0,   a, b, c ~ normal(0, S / scale),   l ~ normal(0, sigma_l)

(a, b, c: the scan's pose uncertainty S [m] per axis, in local units; l: the fit's level
uncertainty, sigma_l the standard deviation of o over the scanned surface.)

Three fits, all in the normalised frame, all scaled so that |grad o| has median 1 on the surface
(o is then roughly a distance, in units of ``scale``):

- ``gradient-one`` (Tasdizen, Tarel, Cooper 2000, "Improving the stability of algebraic curves"):
  ridge least squares  sum_i o(p_i)^2 + mu |grad o(p_i) - n_i|^2  on surface samples p_i with
  outward normals n_i, plus signed distance targets at off-surface points (minus a thickness for
  an open scan or point cloud), with the leading form fixed to
  c |u|^E, c > 0, so that {o <= 0} is bounded by construction.
- ``box``: the superquadric of the part's oriented bounding box (principal axes d_k, half-widths
  h_k):  sum_k ((d_k . (u - m)) / h_k)^E - 1  with E the largest even degree <= D. Boxes and
  shelves: shapes a degree-4 least-squares fit rounds off by centimetres; for round shapes one
  of the others wins, and ``auto`` leaves it out for parts thinner than ``BOX_MIN_STDS`` pose stds.
- ``christoffel`` (Lasserre and Pauwels 2019, "The empirical Christoffel function"):
  Lambda(u) = v(u)^T M^-1 v(u),  M = mean of v v^T over the samples (+ Tikhonov), v the monomials
  of degree D // 2; samples are the surface and the solid's inside. Lambda's leading
  form is positive definite, so {Lambda <= gamma} is always bounded.

Both fits see the scan's solid, not only its surface (scenes/solid.py: the inside of a mesh by
its winding number, a point cloud's convex hull): inside samples get negative distance targets
(gradient-one) or join the Christoffel samples. A fit to the surface alone is a thin shell whose
inside reads as safe.

Soundness where it matters: after the fit, the constant of o is lowered until a Bernstein bound
proves P2(p) = E[o(p - t) - l] <= -margin on every triangle of the scan (for a point cloud: at
every point; scenes/bernstein.py) and on the solid: proven on every tetrahedron of a point
cloud's hull, checked at the inside samples of a mesh. So the scanned surface and the solid lie
in the mean obstacle {P2 <= 0}, whose risk bound is 1.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .bernstein import (
    XYZ,
    evaluate_xyz,
    monomial_design,
    monomial_exponents,
    monomial_gradients,
    surface_upper_bound,
    tetrahedra_upper_bound,
)
from .distributions import parse_distribution
from .errors import SceneError
from .obstacle import UncertainObstacle
from .polynomial import Polynomial, parse_polynomial
from .scan import MAX_GIVEN_PIECES, Scan, principal_extents, scan_pieces
from .solid import hull_tetrahedra, solid_samples

__all__ = [
    "FIT_METHODS",
    "MAX_FIT_DEGREE",
    "FitConfig",
    "FittedObstacle",
    "ScanFit",
    "fit_scan",
]

FIT_METHODS = ("gradient-one", "christoffel", "box")
MAX_FIT_DEGREE = 8
PARAMETERS = ("a", "b", "c", "l")


@dataclass
class FitConfig:
    """How ``fit_scan`` fits.

    degree: total degree D of o, 2..8 (the Christoffel fit uses 2 * (D // 2)).
    pose_std: S [m], standard deviation of the scan's pose per axis (0: no pose parameters).
    method: ``auto`` (fit both, keep the better by Hausdorff distance), or one of FIT_METHODS.
    max_parts: split into at most this many obstacles when one cannot contain the scan tightly.
    split_tolerance: one-sided Hausdorff distance of the zero set to the scan, as a fraction of
        the scan's bounding radius, above which a split is tried.
    margin: certified -P2 on the surface, in units of the part's radius (o is distance-like).
    surface_samples: samples of the surface per part for the fits.
    grid_cells: cells along the longest side of the grid the over-approximation is measured on.
    seed: seed of the sampling.
    piece_gap: [m] a point cloud's points farther apart than this fall in separate pieces, each
        fitted on its own (``scenes.scan.scan_pieces``; None: ``PIECE_GAP_SPACINGS`` times the
        median point spacing; inf: the whole scan is one piece). A mesh splits into its face
        components whatever this is, unless it is inf.
    """

    degree: int = 4
    pose_std: float = 0.01
    method: str = "auto"
    max_parts: int = 4
    split_tolerance: float = 0.25
    margin: float = 0.005
    surface_samples: int = 3000
    grid_cells: int = 40
    seed: int = 0
    piece_gap: float | None = None

    def __post_init__(self):
        if (
            isinstance(self.degree, bool)
            or not isinstance(self.degree, int)
            or not 2 <= self.degree <= MAX_FIT_DEGREE
        ):
            raise SceneError(f"degree must be an integer in 2..{MAX_FIT_DEGREE}, got {self.degree!r}")
        if not (math.isfinite(self.pose_std) and self.pose_std >= 0):
            raise SceneError(f"pose std must be a finite number >= 0 [m], got {self.pose_std!r}")
        if self.method not in ("auto", *FIT_METHODS):
            raise SceneError(f"method must be auto, {' or '.join(FIT_METHODS)}; got {self.method!r}")
        if not 1 <= int(self.max_parts) <= 16:
            raise SceneError(f"max parts must lie in 1..16, got {self.max_parts!r}")
        if self.piece_gap is not None and not self.piece_gap > 0:
            raise SceneError(f"piece gap must be > 0 [m] (inf: one piece), got {self.piece_gap!r}")
        if not (math.isfinite(self.margin) and self.margin > 0):
            raise SceneError(f"margin must be positive, got {self.margin!r}")


@dataclass
class FittedObstacle:
    """One obstacle of a fitted scan: the obstacle and its fit report (JSON-ready dict)."""

    obstacle: UncertainObstacle
    report: dict


@dataclass
class ScanFit:
    """The obstacles of a scan (one, or several: its pieces and their splits) and the whole fit
    report."""

    parts: list[FittedObstacle]
    report: dict = field(default_factory=dict)

    @property
    def obstacles(self) -> list[UncertainObstacle]:
        return [p.obstacle for p in self.parts]


# ----------------------------------------------------------------------------- fits
def _distance_targets(query: np.ndarray, region: _Region, closed: bool) -> np.ndarray:
    """Distance of points to the sampled surface, signed (negative inside): for a closed surface
    by the normal of the nearest sample; otherwise a point is inside when an inside sample of the
    solid (scenes/solid.py) is nearer than the surface; unsigned when the scan bounds no solid."""
    dist, index = region.tree.query(query)
    if closed:
        side = np.einsum("ij,ij->i", query - region.dense[index], region.dense_normals[index])
        return np.where(side < 0, -dist, dist)
    if region.inside_tree is None:
        return dist
    inner, _ = region.inside_tree.query(query)
    return np.where(inner < dist, -dist, dist)


def _fit_gradient_one(region: _Region, exps: np.ndarray, rng, shell_weight: float) -> np.ndarray:
    """Ridge least squares of o(u) = sum c_m u^m (see the module docstring); returns c (M,)."""
    u, n = region.surface, region.normals
    closed = region.closed and n is not None
    thickness = 0.0 if closed else 0.02
    rows, targets = [monomial_design(u, exps)], [np.full(len(u), -thickness)]
    if closed:
        mu = 0.5  # Tasdizen's gradient-one weight: |grad o| = 1 along the normal at the data
        grad = monomial_gradients(u, exps)
        rows += [math.sqrt(mu) * grad[k] for k in range(3)]
        targets += [math.sqrt(mu) * n[:, k] for k in range(3)]
    # off-surface distance targets: near the surface on both sides, and through the box
    near = [u + e * rng.standard_normal(u.shape) for e in (0.05, 0.15)]
    box = rng.uniform(-1.4, 1.4, size=(len(u), 3))
    shell = rng.standard_normal((len(u) // 4, 3))
    shell *= rng.uniform(1.5, 4.0, len(shell))[:, None] / np.linalg.norm(shell, axis=1, keepdims=True)
    query = np.concatenate(near + [box, shell])
    d = _distance_targets(query, region, closed) - thickness
    growth = np.maximum(np.linalg.norm(query, axis=1) / 1.5, 1.0) ** (int(exps.sum(axis=1).max()) - 1)
    d = d * growth
    # near targets are distances; far ones (the shell, 1.5..4 radii) grow like |u|^D as a degree-D
    # polynomial must, weighted by relative error: they keep the zero set closed around the scan
    weight = np.where(growth > 1.0, shell_weight / growth, 0.05 / (1.0 + 2.0 * np.abs(d)))
    rows.append(weight[:, None] * monomial_design(query, exps))
    targets.append(weight * d)
    A, y = np.concatenate(rows), np.concatenate(targets)
    B = _isotropic_top_basis(exps)
    A = A @ B
    ridge = 1e-6
    A = np.concatenate([A, math.sqrt(ridge * len(A)) * np.eye(A.shape[1])])
    y = np.concatenate([y, np.zeros(A.shape[1])])
    theta, *_ = np.linalg.lstsq(A, y, rcond=None)
    if theta[-1] < TOP_MIN:  # keep the leading form positive definite: fix c and refit the rest
        y = y - TOP_MIN * A[:, -1]
        theta, *_ = np.linalg.lstsq(A[:, :-1], y, rcond=None)
        theta = np.append(theta, TOP_MIN)
    return B @ theta


#: Smallest coefficient c of the leading form c |u|^E of a gradient-one fit.
TOP_MIN = 0.05
#: Weight of the far shell's targets, tried in order: the light one fits tighter (the torus at
#: degree 4: 5.7 mm against 28.8 mm), the heavy one when the light one leaves a far component.
SHELL_WEIGHTS = (0.02, 0.1, 0.5)


def _isotropic_top_basis(exps: np.ndarray) -> np.ndarray:
    """(M, M_low + 1) map from (coefficients of the monomials of degree < E, c) to coefficients
    over ``exps``, whose degree-E part is c (x^2 + y^2 + z^2)^(E/2), E the largest even degree.

    A free degree-E part can be indefinite, and then {o <= 0} reaches infinity (least squares
    fits did: a second sheet 2-4 radii out). With the leading form c |u|^E, c > 0, o -> +inf in
    every direction, so the sublevel set is bounded by construction (for odd D the degree-D
    monomials are dropped: an odd leading form always changes sign).
    """
    degree = exps.sum(axis=1)
    top = 2 * (int(degree.max()) // 2)
    low = np.flatnonzero(degree < top)
    B = np.zeros((len(exps), len(low) + 1))
    B[low, np.arange(len(low))] = 1.0
    k = top // 2
    for m, e in enumerate(exps.tolist()):
        if sum(e) == top and all(v % 2 == 0 for v in e):
            i, j, t = (v // 2 for v in e)
            B[m, -1] = math.factorial(k) / (math.factorial(i) * math.factorial(j) * math.factorial(t))
    return B


def _fit_christoffel(region: _Region, exps: np.ndarray, regularisation: float = 1e-6) -> np.ndarray:
    """Lambda(u) = v(u)^T M^-1 v(u) as coefficients over ``exps`` (degree 2 (D // 2))."""
    half = monomial_exponents(int(exps.sum(axis=1).max()) // 2)
    points = region.surface if region.inside is None else np.concatenate([region.surface, region.inside])
    V = monomial_design(points, half)
    M = V.T @ V / len(points)
    M += regularisation * np.trace(M) / len(M) * np.eye(len(M))
    Minv = np.linalg.inv(M)
    Minv = 0.5 * (Minv + Minv.T)
    index = {tuple(e): k for k, e in enumerate(exps)}
    pair = np.array([[index[tuple(a + b)] for b in half] for a in half])
    coefs = np.zeros(len(exps))
    np.add.at(coefs, pair.ravel(), Minv.ravel())
    return coefs


#: ``auto`` leaves the box fit out for a part whose oriented box is thinner than this many pose
#: standard deviations (half-width)
BOX_MIN_STDS = 3.0


def _thinnest_half_width(region: _Region) -> float:
    """[m] the smallest half-width of the part's oriented bounding box (principal axes)."""
    _, _, lo, hi = principal_extents(region.points)
    return float(0.5 * np.min(hi - lo)) * region.scale


def _fit_box(region: _Region, exps: np.ndarray, rng) -> np.ndarray:
    """Coefficients (over ``exps``) of the oriented bounding box's superquadric (module docstring):
    the polynomial is evaluated at random points and solved for exactly in the monomial basis (it
    lies in it), which needs no symbolic expansion."""
    degree = int(exps.sum(axis=1).max())
    power = degree - degree % 2
    mean, directions, lo, hi = principal_extents(np.concatenate([region.points, region.surface]))
    centre = mean + directions.T @ (0.5 * (lo + hi))
    half = 0.5 * (hi - lo)
    half = np.maximum(half, 1e-3 * half.max())
    probe = rng.uniform(-1.5, 1.5, (4 * len(exps), 3))
    values = np.sum((((probe - centre) @ directions.T) / half) ** power, axis=1) - 1.0
    coefs, *_ = np.linalg.lstsq(monomial_design(probe, exps), values, rcond=None)
    return coefs


def _normalise(coefs: np.ndarray, exps: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """Scale o so that |grad o| has median 1 on the surface, and shift it to median 0 there."""
    grad = np.einsum("knm,m->nk", monomial_gradients(surface, exps), coefs)
    scale = float(np.median(np.linalg.norm(grad, axis=1)))
    coefs = coefs / max(scale, 1e-300)
    coefs[0] -= float(np.median(monomial_design(surface, exps) @ coefs))
    return coefs


# ----------------------------------------------------------------------------- regions
@dataclass
class _Region:
    """One part of a scan, in its normalised frame u = (p - centre) / scale."""

    centre: np.ndarray
    scale: float
    surface: np.ndarray  # (n, 3) fit samples
    normals: np.ndarray | None
    dense: np.ndarray  # (m, 3) samples for distances
    dense_normals: np.ndarray | None
    triangles: np.ndarray | None  # (F, 3, 3) or None (point cloud)
    points: np.ndarray  # (V, 3) the part's scan points (vertices), normalised
    closed: bool
    inside: np.ndarray | None  # (k, 3) points inside the scan's solid (scenes/solid.py)
    tetrahedra: np.ndarray | None  # (T, 4, 3) cover of the solid (a point cloud's hull) or None
    volume: float | None  # [m^3] of a closed scan
    world_vertices: np.ndarray
    world_faces: np.ndarray | None
    tree: object = None
    world_tree: object = None
    inside_tree: object = None

    def __post_init__(self):
        from scipy.spatial import cKDTree

        self.tree = cKDTree(self.dense)
        self.world_tree = cKDTree(self.dense * self.scale + self.centre)
        if self.inside is not None:
            self.inside_tree = cKDTree(self.inside)


def _make_region(
    scan: Scan, faces: np.ndarray | None, vertex_mask, inside_world, closed, config, rng, tetrahedra=None
) -> _Region:
    verts_world = scan.vertices
    if faces is not None:
        used = np.unique(faces)
        remap = -np.ones(len(verts_world), np.int64)
        remap[used] = np.arange(len(used))
        part_vertices, part_faces = verts_world[used], remap[faces]
    else:
        part_vertices = verts_world if vertex_mask is None else verts_world[vertex_mask]
        part_faces = None
    lo, hi = part_vertices.min(0), part_vertices.max(0)
    centre = 0.5 * (lo + hi)
    scale = float(np.linalg.norm(part_vertices - centre, axis=1).max())
    part = Scan(part_vertices, part_faces, closed=False)
    surface, normals = part.sample_surface(config.surface_samples, rng)
    dense, dense_normals = part.sample_surface(max(4 * config.surface_samples, 12_000), rng)
    if normals is None and len(dense) < 4 * config.surface_samples:
        dense = part_vertices
    u = lambda p: (p - centre) / scale  # noqa: E731
    return _Region(
        centre=centre,
        scale=scale,
        surface=u(surface),
        normals=normals,
        dense=u(dense),
        dense_normals=dense_normals,
        triangles=None if part_faces is None else u(part_vertices[part_faces]),
        points=u(part_vertices),
        closed=closed,
        inside=None if inside_world is None or len(inside_world) == 0 else u(inside_world),
        tetrahedra=None if tetrahedra is None or len(tetrahedra) == 0 else u(tetrahedra),
        volume=scan.volume() if closed else None,
        world_vertices=part_vertices,
        world_faces=part_faces,
    )


# ----------------------------------------------------------------------------- obstacles
def _factor(var: str, param: str, power: int, translated: bool) -> str:
    if power == 0:
        return ""
    base = f"({var} - {param})" if translated else var
    return base if power == 1 else f"{base}**{power}"


def polynomial_text(exps: np.ndarray, coefs: np.ndarray, translated: bool, level: bool) -> str:
    """o(x - a, y - b, z - c) [- l] with full-precision coefficients (the whitelist grammar)."""
    parts = []
    for e, c in zip(exps.tolist(), coefs.tolist()):
        if c == 0.0:
            continue
        factors = [_factor(v, p, k, translated) for v, p, k in zip(XYZ, PARAMETERS, e)]
        body = "*".join([repr(abs(c))] + [f for f in factors if f])
        parts.append(("- " if c < 0 else "+ ") + body)
    if level:
        parts.append("- l")
    text = " ".join(parts) or "0"
    return text[2:] if text.startswith("+ ") else "-" + text[2:]


def _build_obstacle(name, exps, coefs, region: _Region, config: FitConfig, level_std: float):
    translated = config.pose_std > 0
    level = level_std > 0
    names = (PARAMETERS[:3] if translated else ()) + (("l",) if level else ())
    text = polynomial_text(exps, coefs, translated, level)
    polynomial = parse_polynomial(text, XYZ + names)
    local_std = config.pose_std / region.scale
    dists = [f"normal(0, {local_std!r})"] * (3 if translated else 0) + (
        [f"normal(0, {level_std!r})"] if level else []
    )
    T = np.eye(4)
    T[:3, :3] *= region.scale
    T[:3, 3] = region.centre
    return UncertainObstacle(
        name=name,
        polynomial=polynomial,
        parameters=names,
        distributions=tuple(parse_distribution(d) for d in dists),
        local_to_world=T,
        mesh=None if region.world_faces is None else (region.world_vertices, region.world_faces),
        expression=text,
    )


def _surface_bound(polynomial: Polynomial, region: _Region) -> tuple[float, bool]:
    """(upper bound of the polynomial on the scan, whether it is proven for the whole surface)."""
    if region.triangles is not None:
        bound, _ = surface_upper_bound(polynomial, region.triangles)
        return bound, True
    return float(evaluate_xyz(polynomial, region.points).max()), False


def _inside_bound(polynomial: Polynomial, region: _Region) -> tuple[float, str]:
    """(upper bound of the polynomial on the scan's solid, what it holds on): proven on every
    tetrahedron of a point cloud's hull, checked at the inside samples of a mesh."""
    if region.tetrahedra is not None:
        return tetrahedra_upper_bound(polynomial, region.tetrahedra), "every tetrahedron of the hull"
    if region.inside is not None:
        return float(evaluate_xyz(polynomial, region.inside).max()), f"{len(region.inside)} inside samples"
    return -math.inf, "nothing (the scan bounds no solid)"


def _metrics(obstacle: UncertainObstacle, region: _Region, cells: int, pad: float, scan_tree=None) -> dict:
    """Over-approximation of the mean obstacle {P2 <= 0} on a grid over the part's box + pad:
    its volume, and the one-sided Hausdorff distance [m] of its zero set (marching cubes) to the
    scan's surface samples ``scan_tree`` (world; default the part's own)."""
    from skimage.measure import marching_cubes

    lo = region.points.min(0) - pad
    hi = region.points.max(0) + pad
    step = float((hi - lo).max()) / cells
    axes = [np.arange(lo[k], hi[k] + 0.5 * step, step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    values = evaluate_xyz(obstacle.mean_polynomial, grid.reshape(-1, 3)).reshape(grid.shape[:3])
    faces = [values[0], values[-1], values[:, 0], values[:, -1], values[:, :, 0], values[:, :, -1]]
    bounded = bool(min(float(f.min()) for f in faces) > 0)
    s = region.scale
    volume = float((values <= 0).sum()) * (step * s) ** 3
    out = {
        "bounded_in_box": bounded,
        "bounds_local": [lo.tolist(), (lo + step * (np.array(grid.shape[:3]) - 1)).tolist()],
        "volume_m3": volume,
        "volume_ratio": None if region.volume is None else volume / region.volume,
    }
    if values.min() < 0 < values.max():
        verts, *_ = marching_cubes(values, level=0.0, spacing=(step, step, step))
        world = (verts + lo) * s + region.centre
        dist, _ = (scan_tree or region.world_tree).query(world)
        out["hausdorff_m"] = float(dist.max())
        out["mean_distance_m"] = float(dist.mean())
    else:
        out["hausdorff_m"] = math.inf
        out["mean_distance_m"] = math.inf
    out["grid_step_m"] = step * s
    return out


FAR_RADII = (1.5, 2.0, 3.0, 4.0, 6.0, 10.0)


def _bounded_far(p2: Polynomial, rng) -> bool:
    """Whether P2 > 0 at 2000 random points on each sphere |u| = FAR_RADII (local units): the mean
    obstacle has no second component far from the scan (sampled, a quality check, not a proof)."""
    g = rng.standard_normal((2000, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return all(float(evaluate_xyz(p2, g * r).min()) > 0 for r in FAR_RADII)


def _far_positive(coefs: np.ndarray, exps: np.ndarray, rng) -> bool:
    """Whether o > 0 at 2000 random points on each sphere |u| = FAR_RADII (sampled)."""
    g = rng.standard_normal((2000, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return all(float((monomial_design(g * r, exps) @ coefs).min()) > 0 for r in FAR_RADII)


def _fit_region(region: _Region, name: str, config: FitConfig, rng, scan_tree=None) -> FittedObstacle:
    """Fit every requested method to one part, verify and inflate, keep the better."""
    exps = monomial_exponents(config.degree)
    methods = FIT_METHODS if config.method == "auto" else (config.method,)
    if config.method == "auto" and _thinnest_half_width(region) < BOX_MIN_STDS * config.pose_std:
        # a superquadric about a part thinner than a few pose stds blocks far more than the
        # others under the pose uncertainty (a sheet's: 82 x 114 cm), however tight its zero set
        methods = tuple(m for m in methods if m != "box")
    candidates = []
    for method in methods:
        t0 = time.perf_counter()
        if method == "gradient-one":
            for shell_weight in SHELL_WEIGHTS:
                coefs = _normalise(_fit_gradient_one(region, exps, rng, shell_weight), exps, region.surface)
                if _far_positive(coefs, exps, rng):
                    break
        elif method == "box":
            coefs = _normalise(_fit_box(region, exps, rng), exps, region.surface)
        else:
            coefs = _normalise(_fit_christoffel(region, exps), exps, region.surface)
        level_std = float(np.std(monomial_design(region.surface, exps) @ coefs))
        fit_seconds = time.perf_counter() - t0
        obstacle, bound, proven = None, math.inf, False
        for _ in range(4):  # lower the constant until P2 <= -margin holds (rounding: rarely twice)
            obstacle = _build_obstacle(name, exps, coefs, region, config, level_std)
            bound, proven = _surface_bound(obstacle.mean_polynomial, region)
            inside_bound, inside_on = _inside_bound(obstacle.mean_polynomial, region)
            bound = max(bound, inside_bound)
            if bound <= -0.5 * config.margin:
                break
            coefs = coefs.copy()
            coefs[0] -= bound + config.margin
        if bound > 0:
            raise SceneError(f"{name}: the {method} fit could not be verified (bound {bound:.3g})")
        p2 = obstacle.mean_polynomial
        report = {
            "method": method,
            "degree": int(obstacle.mean_polynomial.degree),
            "certified_margin": -bound,
            "margin_proven_on": "every triangle" if proven else "every point",
            "inside_on": inside_on,
            "margin_m": _distance_margin(p2, region),
            "level_std": level_std,
            "coefficient_max_abs": float(np.abs(coefs).max()),
            "fit_seconds": fit_seconds,
        }
        report.update(
            _metrics(obstacle, region, config.grid_cells, pad=0.35 + 4 * config.pose_std / region.scale)
        )
        report["bounded_far"] = _bounded_far(p2, rng)
        report["seconds"] = time.perf_counter() - t0
        candidates.append((obstacle, report))
    # prefer a mean obstacle inside its box and without far components, then the tighter
    ranked = sorted(
        candidates, key=lambda c: (not c[1]["bounded_in_box"], not c[1]["bounded_far"], c[1]["hausdorff_m"])
    )
    best_obstacle, best = ranked[0]
    lo, hi = best["bounds_local"]
    best_obstacle.bounds = (np.array(lo), np.array(hi))
    best = dict(best, name=name, scale_m=region.scale, centre=region.centre.tolist())
    best["compared"] = {
        r["method"]: {
            k: r[k] for k in ("hausdorff_m", "volume_ratio", "seconds", "bounded_in_box", "bounded_far")
        }
        for _, r in candidates
    }
    return FittedObstacle(best_obstacle, best)


def _distance_margin(p2: Polynomial, region: _Region) -> float:
    """First-order distance [m] from the surface samples to the zero set: min -P2 / |grad P2|."""
    h = 1e-6
    u = region.surface
    g = np.stack(
        [(evaluate_xyz(p2, u + h * e) - evaluate_xyz(p2, u - h * e)) / (2 * h) for e in np.eye(3)], -1
    )
    value = evaluate_xyz(p2, u)
    with np.errstate(over="ignore"):  # a huge -P2 over a tiny gradient: a large margin, not a warning
        return float(np.min(-value / np.maximum(np.linalg.norm(g, axis=1), 1e-300)) * region.scale)


# ----------------------------------------------------------------------------- split
def _split_regions(
    scan: Scan, k: int, config: FitConfig, rng, inside_world, tetrahedra
) -> list[_Region] | None:
    """k regions by k-means of surface samples; faces (or points), inside samples and hull
    tetrahedra go to their nearest centre, so that the parts together cover the solid."""
    from scipy.cluster.vq import kmeans2

    samples, _ = scan.sample_surface(20 * config.surface_samples // 4, rng)
    centres, _ = kmeans2(samples, k, seed=int(rng.integers(2**31)), minit="++")
    items = scan.triangles().mean(axis=1) if scan.is_mesh else scan.vertices
    label = np.argmin(((items[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    nearest = lambda p: np.argmin(((p[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)  # noqa: E731
    inside_label = None if inside_world is None else nearest(inside_world)
    tet_label = None if tetrahedra is None else nearest(tetrahedra.mean(axis=1))
    regions = []
    for j in range(k):
        mask = label == j
        if mask.sum() < 4:
            return None
        faces = scan.faces[mask] if scan.is_mesh else None
        inside = None if inside_label is None else inside_world[inside_label == j]
        tets = None if tet_label is None else tetrahedra[tet_label == j]
        regions.append(_make_region(scan, faces, mask, inside, False, config, rng, tets))
    return regions


def _fit_piece(
    scan: Scan, config: FitConfig, rng, label: str
) -> tuple[list[FittedObstacle], list[dict]]:
    """Fit one connected piece: as one obstacle, then split by k-means into 2..max_parts while the
    worst part's Hausdorff distance exceeds ``split_tolerance`` of the piece's radius; keep the
    split with the smallest worst distance. Returns (parts, tried).

    label: the obstacle name of an unsplit piece (its split parts get ``label_1``, ...).
    """
    inside = solid_samples(scan, config.surface_samples, rng)  # winding number: exact for a closed mesh
    inside = inside if len(inside) else None
    tetrahedra = None if scan.is_mesh else hull_tetrahedra(scan.vertices)
    whole = _make_region(scan, scan.faces, None, inside, scan.closed, config, rng, tetrahedra)
    single = _fit_region(whole, label, config, rng)
    radius = whole.scale
    best_parts, best_worst = [single], single.report["hausdorff_m"]
    tried = [{"parts": 1, "hausdorff_m": best_worst}]
    k = 2
    while best_worst > config.split_tolerance * radius and k <= config.max_parts:
        regions = _split_regions(scan, k, config, rng, inside, tetrahedra)
        if regions is not None:
            parts = [_fit_region(r, f"{label}_{j + 1}", config, rng) for j, r in enumerate(regions)]
            worst = max(p.report["hausdorff_m"] for p in parts)
            tried.append({"parts": k, "hausdorff_m": worst})
            if worst < best_worst:
                best_parts, best_worst = parts, worst
        k += 1
    return best_parts, tried


#: a flat piece is fitted as a slab of at least this half-thickness [m] (or the pose std, or
#: FLAT_FRACTION of its half-width, whichever is largest)
FLAT_LEAST = 0.005
FLAT_FRACTION = 0.05
FLAT_LAYERS = 5  # copies of the points across the slab's thickness (per thin direction)
MAX_FILLED = 60_000  # points of a filled slab, at most


def _thickened(piece: Scan, config: FitConfig, rng) -> tuple[Scan, float]:
    """An open piece that is flat (a table top, a box's top face seen by a depth camera, a sheet)
    or a line, as a point cloud that fills a slab (or rod) of half-thickness T about it, and T
    [m]; else ``(piece, 0.0)``. T = max(FLAT_LEAST, pose std, FLAT_FRACTION x half-width).

    Why: such a piece bounds no solid, and the polynomial fitted to it is huge across its plane
    and nearly flat along it; under the pose uncertainty its Cantelli risk then stays above Delta
    along the whole plane, metres out (a 20 cm patch blocked the table it lay on). A slab is
    a solid, its fit is bounded, and it contains the patch. Closed meshes are left as they are
    (their inside is known)."""
    if piece.closed:
        return piece, 0.0
    points = piece.vertices
    if piece.is_mesh:  # an open surface: its faces' points, not only the corners
        points = np.concatenate([points, piece.sample_surface(config.surface_samples, rng)[0]])
    _, directions, lo, hi = principal_extents(points)
    half = np.maximum(-lo, hi)
    target = max(FLAT_LEAST, config.pose_std, FLAT_FRACTION * float(half[0]))
    thin = [k for k in (1, 2) if half[k] < target]
    if not thin:
        return piece, 0.0
    offsets = np.zeros((1, 3))
    for k in thin:
        layer = np.linspace(-target, target, FLAT_LAYERS)[:, None] * directions[k]
        offsets = (offsets[:, None, :] + layer[None, :, :]).reshape(-1, 3)
    filled = (points[:, None, :] + offsets[None, :, :]).reshape(-1, 3)
    if len(filled) > MAX_FILLED:
        filled = filled[rng.choice(len(filled), MAX_FILLED, replace=False)]
    return Scan(filled, None, closed=False, path=piece.path), target


def _unbounded_warning(part: dict) -> str | None:
    """The warning for a kept part whose mean obstacle is not bounded, or None."""
    problems = []
    if not part["bounded_in_box"]:
        problems.append("reaches the edge of the box it was measured in")
    if not part["bounded_far"]:
        problems.append(f"has a component away from the scan (sampled out to {FAR_RADII[-1]:g} radii)")
    if not problems:
        return None
    return (
        f"{part['name']}: the mean obstacle {' and '.join(problems)}; it still contains the scan, but "
        "blocks space far from it: try another --degree, more parts (--max-parts), or clean the scan "
        "(stray points, other objects)"
    )


def fit_scan(scan: Scan, config: FitConfig | None = None, name: str = "Scan") -> ScanFit:
    """Fit uncertain polynomial obstacles to ``scan`` (see the module docstring).

    The scan is first split into its connected pieces (``scenes.scan.scan_pieces``: a mesh's face
    components, a point cloud's clusters apart by more than ``config.piece_gap``), and each piece
    is fitted on its own (and split further when one polynomial is not tight), so that the space
    between two separate objects is never part of an obstacle.

    name: obstacle prim name; a scan of several parts (pieces, or a split) has ``name_1``,
    ``name_2``, ... Returns the obstacles and a JSON-ready report: per part the method kept, the
    certified margin (value and metres), the over-approximation (volume ratio for a closed scan,
    one-sided Hausdorff distance of the zero set to the scan [m]) and the time [s]; for the scan
    the pieces found, the stray points dropped, the parts whose mean obstacle is not bounded, and
    ``warnings`` (one line each) for all of these.
    """
    config = config or FitConfig()
    if not name.isidentifier():
        raise SceneError(f"obstacle name {name!r} must be an identifier (letters, digits, _)")
    t0 = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    # the pieces' spacing estimate draws from its own stream: a one-piece scan fits as before
    found = scan_pieces(scan, config.piece_gap, np.random.default_rng([config.seed, 1]))
    base = f"/World/Obstacles/{name}"
    several = len(found.pieces) > 1
    parts, tried, split = [], [], False
    for index, piece in enumerate(found.pieces, start=1):
        piece, slab = _thickened(piece, config, rng)
        piece_parts, piece_tried = _fit_piece(
            piece, config, rng, f"{base}_piece{index}" if several else base
        )
        split = split or len(piece_parts) > 1
        for part in piece_parts:
            part.report["piece"] = index
            part.report["flat_slab_m"] = slab
        parts += piece_parts
        tried += [dict(t, piece=index) for t in piece_tried]
    if several:  # one numbering over all parts: NAME_1, NAME_2, ... stay unique prim names
        for j, part in enumerate(parts, start=1):
            part.obstacle.name = part.report["name"] = f"{base}_{j}"
    warnings = list(scan.notes)
    if found.note:
        if scan.is_mesh:
            hint = "fit the objects from separate files"
        elif config.piece_gap is None:
            hint = f"pass --piece-gap M [m] (a given gap splits into up to {MAX_GIVEN_PIECES} pieces)"
        else:
            hint = "pass a larger --piece-gap, or fit the objects from separate files"

        warnings.append(
            f"{scan.path or 'the scan'}: kept as one piece ({found.note}); the space between its "
            f"pieces counts as solid: {hint}"
        )
    if found.stray_points:
        warnings.append(
            f"{scan.path or 'the scan'}: dropped {found.stray_points} stray point(s) in "
            f"{found.stray_clusters} small cluster(s) more than {found.gap * 1000:.3g} mm from the rest "
            "(sensor noise?); if they are real, fit them as a scan of their own or pass a larger --piece-gap"
        )
    for part in parts:
        if part.report["flat_slab_m"]:
            warnings.append(
                f"{part.report['name']}: the scan is flat or thin here (thinner than "
                f"{2 * part.report['flat_slab_m'] * 1000:.3g} mm across, or open): fitted as a slab that thick "
                "around it, since an obstacle with no thickness would block its whole plane under the pose "
                "uncertainty"
            )
    unbounded_warnings = {p.report["name"]: _unbounded_warning(p.report) for p in parts}
    unbounded = [name for name, warning in unbounded_warnings.items() if warning]
    warnings += [unbounded_warnings[name] for name in unbounded]
    report = {
        "scan": scan.path,
        "vertices": int(len(scan.vertices)),
        "faces": int(0 if scan.faces is None else len(scan.faces)),
        "closed": bool(scan.closed),
        "degree": config.degree,
        "pose_std_m": config.pose_std,
        "pieces": len(found.pieces),
        "piece_gap_m": found.gap,
        "stray_points": found.stray_points,
        "split": split,
        "tried": tried,
        "parts": [p.report for p in parts],
        "unbounded_parts": unbounded,
        "warnings": warnings,
        "seconds": time.perf_counter() - t0,
    }
    return ScanFit(parts, report)

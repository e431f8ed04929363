"""Monomials of x, y, z and sound upper bounds of a polynomial over triangles and tetrahedra
(Bernstein).

On a triangle, a degree-D polynomial restricted to it is a degree-D form in the barycentric
coordinates; its Bernstein coefficients (interpolation at the (D+1)(D+2)/2 lattice points
alpha / D) bound it above, since the Bernstein basis is non-negative and sums to one. Triangles
whose bound is loose are split in four. The same holds on a tetrahedron with four barycentric
coordinates (lattice (D+1)(D+2)(D+3)/6; loose ones are bisected at their longest edge).
scenes/fitting.py proves with them that a fitted obstacle contains every triangle of a scan and,
for a point cloud, its whole convex hull.
"""

from __future__ import annotations

import math

import numpy as np

from .polynomial import Polynomial

__all__ = [
    "XYZ",
    "monomial_exponents",
    "monomial_design",
    "monomial_gradients",
    "evaluate_xyz",
    "surface_upper_bound",
    "tetrahedra_upper_bound",
]

XYZ = ("x", "y", "z")


def monomial_exponents(degree: int) -> np.ndarray:
    """(M, 3) exponents of the monomials of x, y, z of total degree <= ``degree``, by degree."""
    rows = [
        (i, j, t - i - j) for t in range(degree + 1) for i in range(t, -1, -1) for j in range(t - i, -1, -1)
    ]
    return np.array(rows, dtype=np.int64)


def _powers(u: np.ndarray, degree: int) -> np.ndarray:
    pw = np.ones((degree + 1,) + u.shape)
    for k in range(1, degree + 1):
        pw[k] = pw[k - 1] * u
    return pw  # (degree + 1, n, 3)


def monomial_design(u: np.ndarray, exps: np.ndarray) -> np.ndarray:
    """(n, M) monomials at (n, 3) points."""
    pw = _powers(u, int(exps.max(initial=0)))
    return pw[exps[:, 0], :, 0].T * pw[exps[:, 1], :, 1].T * pw[exps[:, 2], :, 2].T


def monomial_gradients(u: np.ndarray, exps: np.ndarray) -> np.ndarray:
    """(3, n, M) partial derivatives of the monomials at (n, 3) points."""
    pw = _powers(u, int(exps.max(initial=0)))
    out = np.empty((3, len(u), len(exps)))
    for k in range(3):
        lowered = exps.copy()
        lowered[:, k] = np.maximum(exps[:, k] - 1, 0)
        out[k] = (
            exps[:, k] * pw[lowered[:, 0], :, 0].T * pw[lowered[:, 1], :, 1].T * pw[lowered[:, 2], :, 2].T
        )
    return out


def evaluate_xyz(polynomial: Polynomial, u: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """A polynomial in x, y, z at (n, 3) points (float64): the terms summed one after another
    over a chunk of points, from the chunk's powers. No (n, M) design matrix: building one took
    19 of a 27 s scan fit's seconds (its gathers), the loop over the M terms 9-13x less
    (degree 4 and 8, 10^6 points; the sums agree to 5e-16 relative)."""
    exps, coefs = polynomial.to_arrays(XYZ)
    exps = exps.astype(np.int64)
    u = np.asarray(u, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(u))
    if not len(coefs):
        return out
    degree = int(exps.max(initial=0))
    for s in range(0, len(u), chunk):
        pw = _powers(u[s : s + chunk], degree)  # (degree + 1, m, 3)
        x, y, z = pw[..., 0], pw[..., 1], pw[..., 2]
        acc, term = out[s : s + chunk], np.empty(len(pw[0]))
        for (a, b, c), coef in zip(exps, coefs):
            np.multiply(x[a], y[b], out=term)
            term *= z[c]
            term *= coef
            acc += term
    return out


def _collocation_inverse(lattice: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric points alpha / D of a simplex lattice (L, n) of degree D and the inverse (L, L)
    of its collocation matrix C[i, j] = B_j(lattice_i) (a triangle: n = 3; a tetrahedron: n = 4)."""
    lam = lattice / degree
    fact = np.array([math.factorial(degree) / math.prod(math.factorial(int(v)) for v in a) for a in lattice])
    C = fact[None, :] * np.prod(lam[:, None, :] ** lattice[None, :, :], axis=-1)
    return lam, np.linalg.inv(C)


def _bernstein_inverse(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Lattice (L, 3) barycentric points alpha / D and the inverse (L, L) of the collocation matrix
    C[i, j] = B_j(lattice_i), so that Bernstein coefficients = values @ inverse.T."""
    lattice = np.array([(i, j, degree - i - j) for i in range(degree + 1) for j in range(degree + 1 - i)])
    return _collocation_inverse(lattice, degree)


def surface_upper_bound(
    polynomial: Polynomial, triangles: np.ndarray, levels: int = 3, max_triangles: int = 400_000
) -> tuple[float, float]:
    """Sound upper bound of a polynomial in x, y, z over the union of (F, 3, 3) triangles, and the
    largest value it takes at the lattice points (a lower bound of the true maximum).

    Bernstein coefficients on each triangle bound it above; a triangle whose bound exceeds the
    sampled maximum by more than 1 % of the polynomial's spread is split in four, ``levels``
    times at most. The bound is padded for rounding by 1e-12 x the number of terms x the
    magnitude polynomial (sum |c| |x|^a |y|^b |z|^c) at the triangle's corner-wise largest
    |coordinates| x the infinity norm of the inverse collocation matrix.
    """
    degree = max(1, polynomial.degree)
    lam, inverse = _bernstein_inverse(degree)
    exps, coefs = polynomial.to_arrays(XYZ)
    abs_poly = Polynomial(XYZ, {tuple(e): abs(c) for e, c in zip(exps.tolist(), coefs)})
    pad_factor = 1e-12 * len(coefs) * float(np.abs(inverse).sum(axis=1).max())
    bound, sampled = -np.inf, -np.inf
    todo = np.asarray(triangles, dtype=np.float64)
    for level in range(levels + 1):
        if len(todo) == 0:
            break
        points = lam @ todo  # (F, L, 3)
        values = evaluate_xyz(polynomial, points.reshape(-1, 3)).reshape(len(todo), -1)
        pad = pad_factor * evaluate_xyz(abs_poly, np.abs(todo).max(axis=1))  # as in tetrahedra_upper_bound
        upper = (values @ inverse.T).max(axis=1) + pad
        sampled = max(sampled, float(values.max()))
        spread = float(np.ptp(values)) + 1e-300
        loose = upper > sampled + 0.01 * spread
        if level == levels or 4 * loose.sum() > max_triangles:
            bound = max(bound, float(upper.max()))
            break
        bound = max(bound, float(upper[~loose].max(initial=-np.inf)))
        t = todo[loose]
        m01, m12, m20 = 0.5 * (t[:, 0] + t[:, 1]), 0.5 * (t[:, 1] + t[:, 2]), 0.5 * (t[:, 2] + t[:, 0])
        todo = np.concatenate(
            [
                np.stack([t[:, 0], m01, m20], 1),
                np.stack([m01, t[:, 1], m12], 1),
                np.stack([m20, m12, t[:, 2]], 1),
                np.stack([m01, m12, m20], 1),
            ]
        )
    return bound, sampled


def _simplex_inverse(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedron lattice (L, 4) alpha / D and the inverse of its collocation matrix."""
    lattice = np.array(
        [
            (i, j, k, degree - i - j - k)
            for i in range(degree + 1)
            for j in range(degree + 1 - i)
            for k in range(degree + 1 - i - j)
        ]
    )
    return _collocation_inverse(lattice, degree)


def tetrahedra_upper_bound(
    polynomial: Polynomial, tetrahedra: np.ndarray, levels: int = 6, max_tetrahedra: int = 200_000
) -> float:
    """Sound upper bound of a polynomial in x, y, z over the union of (T, 4, 3) tetrahedra.

    Bernstein coefficients on each tetrahedron bound it above; a tetrahedron whose bound is above
    the largest lattice value by more than 1 % of the spread is bisected at the midpoint of its
    longest edge, ``levels`` times at most. Rounding pad as in ``surface_upper_bound``.
    """
    degree = max(1, polynomial.degree)
    lam, inverse = _simplex_inverse(degree)
    exps, coefs = polynomial.to_arrays(XYZ)
    abs_poly = Polynomial(XYZ, {tuple(e): abs(c) for e, c in zip(exps.tolist(), coefs)})
    pad_factor = 1e-12 * len(coefs) * float(np.abs(inverse).sum(axis=1).max())
    bound, sampled = -np.inf, -np.inf
    todo = np.asarray(tetrahedra, dtype=np.float64).reshape(-1, 4, 3)
    edges = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    for level in range(levels + 1):
        if len(todo) == 0:
            break
        points = (lam @ todo).reshape(-1, 3)
        values = evaluate_xyz(polynomial, points).reshape(len(todo), -1)
        # the magnitude polynomial (|coefficients|) at the corner-wise largest |x|, |y|, |z| of
        # each simplex bounds sum |c| |x|^a |y|^b |z|^c over all of it (it grows in each |coordinate|)
        pad = pad_factor * evaluate_xyz(abs_poly, np.abs(todo).max(axis=1))
        upper = (values @ inverse.T).max(axis=1) + pad
        sampled = max(sampled, float(values.max()))
        loose = upper > sampled + 0.01 * (float(np.ptp(values)) + 1e-300)
        if level == levels or 2 * loose.sum() > max_tetrahedra:
            return max(bound, float(upper.max()))
        bound = max(bound, float(upper[~loose].max(initial=-np.inf)))
        t = todo[loose]
        length = np.stack([np.linalg.norm(t[:, i] - t[:, j], axis=1) for i, j in edges], 1)
        longest = np.argmax(length, axis=1)
        first, second = t.copy(), t.copy()
        for e, (i, j) in enumerate(edges):
            sel = longest == e
            mid = 0.5 * (t[sel, i] + t[sel, j])
            first[sel, j] = mid
            second[sel, i] = mid
        todo = np.concatenate([first, second])
    return bound

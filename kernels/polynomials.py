"""Packed polynomials in (x, y, z) and their evaluation inside Warp kernels, in float64.

A set of polynomials is packed as three flat arrays (all polynomials back to back)::

    exponents    (M, 3) int32     exponent of x, y, z of each term
    coefficients (M,)   float64
    offsets      (P+1,) int32     terms of polynomial i are offsets[i] .. offsets[i+1]-1

``eval_polynomial(exponents, coefficients, start, end, p)`` is a ``wp.func`` that other kernels
call; it builds the power tables x^k, y^k, z^k (k <= MAX_DEGREE) once per point, so a term costs
two multiplications.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

__all__ = ["MAX_DEGREE", "PackedPolynomials", "pack_polynomials", "eval_polynomial", "powers"]

#: Largest exponent of one variable the kernels support (matches scenes.polynomial.MAX_DEGREE).
MAX_DEGREE = 24

vec25d = wp.types.vector(length=MAX_DEGREE + 1, dtype=wp.float64)


@wp.func
def powers(v: wp.float64) -> vec25d:
    """(1, v, v^2, ..., v^MAX_DEGREE)."""
    out = vec25d()
    acc = wp.float64(1.0)
    for k in range(MAX_DEGREE + 1):
        out[k] = acc
        acc = acc * v
    return out


@wp.func
def eval_with_powers(
    exponents: wp.array2d(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    start: int,
    end: int,
    px: vec25d,
    py: vec25d,
    pz: vec25d,
) -> wp.float64:
    """sum_{m=start}^{end-1} c_m x^a_m y^b_m z^c_m from precomputed power tables."""
    total = wp.float64(0.0)
    for m in range(start, end):
        total += coefficients[m] * px[exponents[m, 0]] * py[exponents[m, 1]] * pz[exponents[m, 2]]
    return total


@wp.func
def eval_polynomial(
    exponents: wp.array2d(dtype=wp.int32),
    coefficients: wp.array(dtype=wp.float64),
    start: int,
    end: int,
    p: wp.vec3d,
) -> wp.float64:
    """Value of one packed polynomial at the point p (float64)."""
    return eval_with_powers(exponents, coefficients, start, end, powers(p[0]), powers(p[1]), powers(p[2]))


@dataclass
class PackedPolynomials:
    """Device arrays of a packed polynomial set (see module docstring)."""

    exponents: wp.array  # (M, 3) int32
    coefficients: wp.array  # (M,) float64
    offsets: np.ndarray  # (P+1,) host copy, int
    offsets_device: wp.array  # (P+1,) int32
    device: str

    @property
    def count(self) -> int:
        return len(self.offsets) - 1


def pack_polynomials(polynomials: list[tuple[np.ndarray, np.ndarray]], device: str) -> PackedPolynomials:
    """Pack [(exponents (M_i, 3), coefficients (M_i,)), ...] into device arrays.

    Raises ValueError if an exponent exceeds MAX_DEGREE or a coefficient is not finite.
    """
    exps, coefs, offsets = [], [], [0]
    for e, c in polynomials:
        e = np.asarray(e, dtype=np.int32).reshape(-1, 3)
        c = np.asarray(c, dtype=np.float64).reshape(-1)
        if len(e) != len(c):
            raise ValueError("exponents and coefficients differ in length")
        if len(e) and (e.min() < 0 or e.max() > MAX_DEGREE):
            raise ValueError(f"exponents must lie in [0, {MAX_DEGREE}]")
        if not np.all(np.isfinite(c)):
            raise ValueError("polynomial coefficients must be finite")
        exps.append(e)
        coefs.append(c)
        offsets.append(offsets[-1] + len(c))
    all_e = np.concatenate(exps) if exps else np.zeros((0, 3), np.int32)
    all_c = np.concatenate(coefs) if coefs else np.zeros(0, np.float64)
    if len(all_c) == 0:  # Warp dislikes empty arrays in launches; one zero term evaluates to 0
        all_e, all_c = np.zeros((1, 3), np.int32), np.zeros(1, np.float64)
    return PackedPolynomials(
        exponents=wp.array(all_e, dtype=wp.int32, device=device),
        coefficients=wp.array(all_c, dtype=wp.float64, device=device),
        offsets=np.asarray(offsets, dtype=np.int64),
        offsets_device=wp.array(np.asarray(offsets, dtype=np.int32), dtype=wp.int32, device=device),
        device=device,
    )

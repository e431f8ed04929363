"""Control-sequence sampling for MPPI: Halton points, Gaussian knots, cubic B-spline smoothing.

As STORM does, a sample is not drawn step by step: ``knot_count`` Gaussian knots per joint are
drawn from a low-discrepancy (Halton) sequence and a clamped cubic B-spline through them gives the
H-step sequence, so every sampled command sequence is C2-smooth in time::

    u_halton  in [0, 1)^(K nq)       one scrambled Halton point per sample (fixed, made once)
    u         = frac(u_halton + s)    s ~ U[0, 1)^(K nq) per call (Cranley-Patterson rotation:
                                      fresh samples each call, discrepancy unchanged)
    z         = sqrt(2) erfinv(2 u - 1)                  (N, K, nq) standard normal knots
    e[n,h,j]  = sum_k B[h,k] z[n,k,j] / |B[h,:]|         (N, H, nq) unit variance at every step
    U         = mean + std * e

B (H, K) is the clamped cubic B-spline basis evaluated at H equally spaced times in [0, 1]; the
row normalisation makes Var(e[n,h,j]) = 1 exactly, so ``std`` is the per-step standard deviation
that Eq. (10) of the paper updates. Row 0 of U is always the current mean and row 1 always the
zero sequence (hold still), so MPPI can keep its plan or stop.

Everything after ``__init__`` runs on the device with preallocated buffers and no host sync, so
the sampling step can be captured in a CUDA graph.
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["halton", "bspline_basis", "HaltonSplineSampler"]

_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83)


def _primes(count: int) -> list[int]:
    primes = list(_PRIMES)
    candidate = primes[-1] + 2
    while len(primes) < count:
        if all(candidate % p for p in primes if p * p <= candidate):
            primes.append(candidate)
        candidate += 2
    return primes[:count]


def halton(count: int, dims: int, *, skip: int = 1) -> np.ndarray:
    """Unscrambled Halton points, (count, dims) in [0, 1), float64.

    Coordinate j of point i is the radical inverse of (i + skip) in the j-th prime base:
    digits of i in base b mirrored behind the radix point. ``skip=1`` drops the origin.
    """
    if count < 0 or dims < 1:
        raise ValueError(f"halton: count must be >= 0 and dims >= 1, got {count}, {dims}")
    out = np.zeros((count, dims))
    index = np.arange(skip, skip + count, dtype=np.int64)
    for j, base in enumerate(_primes(dims)):
        remaining = index.copy()
        scale = 1.0 / base
        while np.any(remaining > 0):
            out[:, j] += (remaining % base) * scale
            remaining //= base
            scale /= base
    return out


def bspline_basis(knot_count: int, step_count: int, degree: int = 3) -> np.ndarray:
    """Clamped (open uniform) B-spline basis, (step_count, knot_count), float64.

    Row h holds N_k(t_h) for t_h = h / (step_count - 1), k = 0..knot_count-1 (Cox-de Boor).
    Rows sum to 1 (partition of unity), row 0 is e_0 and the last row e_{K-1} (clamped ends).
    """
    if knot_count < degree + 1:
        raise ValueError(
            f"bspline_basis: a degree-{degree} spline needs >= {degree + 1} knots, got {knot_count}"
        )
    inner = knot_count - degree - 1
    knots = np.concatenate([np.zeros(degree), np.linspace(0.0, 1.0, inner + 2), np.ones(degree)])
    t = np.linspace(0.0, 1.0, step_count) if step_count > 1 else np.zeros(1)
    # degree-0 basis; the last span is closed on the right so that t = 1 belongs to it
    basis = np.zeros((len(t), len(knots) - 1))
    for i in range(len(knots) - 1):
        if knots[i] < knots[i + 1]:
            basis[:, i] = (t >= knots[i]) & (t < knots[i + 1])
    last = max(i for i in range(len(knots) - 1) if knots[i] < knots[i + 1])
    basis[t == 1.0, :] = 0.0
    basis[t == 1.0, last] = 1.0
    for p in range(1, degree + 1):
        nxt = np.zeros((len(t), len(knots) - 1 - p))
        for i in range(len(knots) - 1 - p):
            left_den = knots[i + p] - knots[i]
            right_den = knots[i + p + 1] - knots[i + 1]
            if left_den > 0:
                nxt[:, i] += (t - knots[i]) / left_den * basis[:, i]
            if right_den > 0:
                nxt[:, i] += (knots[i + p + 1] - t) / right_den * basis[:, i + 1]
        basis = nxt
    return basis


class HaltonSplineSampler:
    """Smooth Gaussian control sequences around a mean, from Halton knots (see module docstring).

    sample_count: N, rows of U (>= 3: the mean, the zero sequence and at least one sample).
    horizon: H steps. dof: nq joints. knot_count: K spline control points per joint
    (default max(4, H // 3)). seed: seeds the Halton scrambling and the per-call rotations.
    """

    def __init__(
        self,
        sample_count: int,
        horizon: int,
        dof: int,
        *,
        knot_count: int | None = None,
        degree: int = 3,
        device: str = "cpu",
        dtype: torch.dtype = torch.float32,
        seed: int = 0,
    ):
        if sample_count < 3:
            raise ValueError(f"sample_count must be >= 3 (mean, zero, samples), got {sample_count}")
        if horizon < 1 or dof < 1:
            raise ValueError(f"horizon and dof must be >= 1, got {horizon}, {dof}")
        knot_count = knot_count or max(degree + 1, horizon // 3)
        self.sample_count, self.horizon, self.dof, self.knot_count = sample_count, horizon, dof, knot_count
        self.device, self.dtype = torch.device(device), dtype
        basis = bspline_basis(knot_count, horizon, degree)
        basis /= np.linalg.norm(basis, axis=1, keepdims=True)
        self.basis = torch.as_tensor(basis, dtype=dtype, device=self.device)  # (H, K)
        # A random digit shift per dimension breaks the correlation between coordinates of
        # high prime bases that plain Halton shows in many dimensions (K nq is ~35 here).
        rng = np.random.default_rng(seed)
        points = halton(sample_count, knot_count * dof)
        points = np.mod(points + rng.random(knot_count * dof), 1.0)
        self._points = torch.as_tensor(points, dtype=dtype, device=self.device)  # (N, K nq)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))
        self._shift = torch.zeros(knot_count * dof, dtype=dtype, device=self.device)
        self._uniform = torch.empty_like(self._points)
        self.noise = torch.zeros(sample_count, horizon, dof, dtype=dtype, device=self.device)
        self.controls = torch.zeros_like(self.noise)
        eps = 1e-6 if dtype == torch.float32 else 1e-12
        self._clip = (eps, 1.0 - eps)

    def renew_generator(self, state: torch.Tensor) -> torch.Generator:
        """A fresh generator at ``state`` (``Generator.get_state()``) replaces this one (after a
        failed CUDA graph capture, planner/warp_bridge.py's CapturedCall); returns it."""
        generator = torch.Generator(device=self.device)
        generator.set_state(state)
        self.generator = generator
        return generator

    def draw_noise(self) -> torch.Tensor:
        """Fresh unit-variance smooth noise e (N, H, nq); rows 0 and 1 are zero. Returns self.noise."""
        self._shift.uniform_(0.0, 1.0, generator=self.generator)
        torch.add(self._points, self._shift, out=self._uniform)
        self._uniform.remainder_(1.0).clamp_(*self._clip)
        knots = torch.special.erfinv(self._uniform.mul_(2.0).sub_(1.0)).mul_(math.sqrt(2.0))
        knots = knots.view(self.sample_count, self.knot_count, self.dof)
        torch.matmul(self.basis, knots, out=self.noise)  # (H, K) @ (N, K, nq)
        self.noise[:2].zero_()
        return self.noise

    def sample(self, mean: torch.Tensor, std: torch.Tensor, *, draw: bool = True) -> torch.Tensor:
        """U = mean + std * e (N, H, nq) [rad/s]; row 0 = mean, row 1 = zeros. Returns self.controls.

        mean: (H, nq) [rad/s]; std: (H, nq) or (nq,) [rad/s]. draw=False reuses the last noise.
        """
        if draw:
            self.draw_noise()
        # mul + add rather than addcmul(mean, std, noise, out=): the broadcasting addcmul takes a
        # slow path on the CPU (docs/benchmarks.md, "Figures moved from the code")
        torch.mul(self.noise, std, out=self.controls).add_(mean)
        self.controls[1].zero_()
        return self.controls

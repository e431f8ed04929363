"""Stage 3 of the certifier: sum-of-squares certificates (Theorem 1 of the paper) with a sound check.

Static ellipsoid E = {c + L u : |u| <= 1}, g(u) = q(c + L u) of degree d (coefficients from
``AffineComposition``):

    g(u) - gamma = s0(u) + s1(u) (1 - |u|^2),     s0 = z0^T G0 z0,  s1 = z1^T G1 z1,  G0, G1 >= 0

with z0 the monomials of degree <= d/2 and z1 those of degree <= d/2 - 1. Swept (time tau = t/dt
in [0, 1], centre moving linearly): g(tau, u) = q(c0 + (c1 - c0) tau + L u) and the extra term
s2(tau, u) tau (1 - tau). The program (maximise gamma) is built ONCE per (degree, swept): the
Gram matrices are PSD variables, the coefficient matching is one sparse equality
``A0 vec(G0) + A1 vec(G1) [+ A2 vec(G2)] + gamma e_0 == c`` with ``c`` a cvxpy Parameter (DPP),
so a solve costs only the solver. SCS by default, Clarabel selectable.

A numerical solution is accepted only after ``check_certificate`` proves, in float64 with
rounding margins, a lower bound of the exact g on the (swept) ball:

    g_exact >= gamma - sum_a |r_a| - n0 max(0, -lmin(G0)) - n1 max(0, -lmin(G1)) - n2 max(0, -lmin(G2))/4
               - (rounding of r and of lmin) - e_total

where r = g - gamma e_0 - A vec(G) is the coefficient residual. Why: g = gamma + s0 + s1 (1-|u|^2)
+ s2 tau (1-tau) + r holds exactly for the returned float G (s_i defined by them); on the set,
|u^a| <= 1 and |tau^a| <= 1, so |r(u)| <= sum |r_a|, |z|^2 <= n, z^T G z >= lmin |z|^2,
0 <= 1 - |u|^2 <= 1 and 0 <= tau (1 - tau) <= 1/4. This implies the Gershgorin-type criterion
lmin(G) >= n max|r| of DESIGN.md and is slightly sharper. Solver error, a status other than
"optimal" (inaccurate, infeasible, time-out) or a non-positive bound means NOT certified.
"""

from __future__ import annotations

import itertools
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from kernels.bounds import graded_exponents

__all__ = [
    "AffineComposition",
    "compose_batch",
    "SymmetricPowers",
    "SosConfig",
    "SosResult",
    "SosProgram",
    "check_certificate",
    "dense_coefficients",
    "solve_fresh",
]

_U = 2.0**-53


def _index(exponents: np.ndarray) -> dict[tuple[int, ...], int]:
    return {tuple(int(x) for x in e): i for i, e in enumerate(exponents)}


def dense_coefficients(exponents: np.ndarray, coefficients: np.ndarray, degree: int) -> np.ndarray:
    """Sparse (exponents (M, k), coefficients (M,)) -> dense (n,) in ``graded_exponents(k, degree)``."""
    exponents = np.asarray(exponents).reshape(len(coefficients), -1)
    basis = _index(graded_exponents(exponents.shape[1], degree))
    out = np.zeros(len(basis))
    for e, c in zip(exponents, coefficients):
        out[basis[tuple(int(x) for x in e)]] += c
    return out


class SymmetricPowers:
    """S_j(M) for j = 0..degree: the linear map of homogeneous degree-j coefficients under y = M v.

    For y in R^3, v in R^k: y^b = sum_g S_j[g, b] v^g (|b| = |g| = j), built column by column as
    y^b = y_i y^(b - e_i), one linear-form product each. S_j(AB) = S_j(A) S_j(B), and S_j does not
    depend on the polynomial, so one computation serves every obstacle of an ellipsoid.
    ``compute(matrices (E, 3, k))`` -> list of (E, n_new_j, n_old_j) arrays.
    """

    def __init__(self, variable_count: int, degree: int):
        self.degree = d = int(degree)
        self.variable_count = nv = int(variable_count)
        old = graded_exponents(3, d)
        new = graded_exponents(nv, d)
        self.parents, self.parent_var, self.gather = [None], [None], [None]
        for j in range(1, d + 1):
            old_j = [tuple(int(x) for x in e) for e in old if sum(e) == j]
            new_j = [tuple(int(x) for x in e) for e in new if sum(e) == j]
            prev_old = {tuple(int(x) for x in e): i for i, e in enumerate(e for e in old if sum(e) == j - 1)}
            prev_new = {tuple(int(x) for x in e): i for i, e in enumerate(e for e in new if sum(e) == j - 1)}
            parents, parent_var = [], []
            for e in old_j:
                i = next(i for i in range(3) if e[i] > 0)
                p = list(e)
                p[i] -= 1
                parents.append(prev_old[tuple(p)])
                parent_var.append(i)
            self.parents.append(np.asarray(parents, np.int64))
            self.parent_var.append(np.asarray(parent_var, np.int64))
            gather = np.full((nv, len(new_j)), len(prev_new), np.int64)
            for g, e in enumerate(new_j):
                for i in range(nv):
                    if e[i] > 0:
                        p = list(e)
                        p[i] -= 1
                        gather[i, g] = prev_new[tuple(p)]
            self.gather.append(gather)

    def compute(self, matrices: np.ndarray) -> list[np.ndarray]:
        matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, self.variable_count)
        count = matrices.shape[0]
        out = [np.ones((count, 1, 1))]
        for j in range(1, self.degree + 1):
            parent = out[-1][:, :, self.parents[j]]  # (E, n_new_{j-1}, n_old_j)
            padded = np.concatenate([parent, np.zeros((count, 1, parent.shape[2]))], axis=1)
            forms = matrices[:, self.parent_var[j], :]  # (E, n_old_j, k)
            sym = forms[:, None, :, 0] * padded[:, self.gather[j][0], :]
            for i in range(1, self.variable_count):
                sym = sym + forms[:, None, :, i] * padded[:, self.gather[j][i], :]
            out.append(sym)
        return out


class AffineComposition:
    """Batched coefficients of g(v) = q(offset + M v) for one polynomial q in (x, y, z).

    q: exponents (M, 3), coefficients (M,) of total degree <= ``degree``. ``majorant`` optional
    (exponents, coefficients) of a polynomial whose |coefficients| times ``relative_error`` bound
    the error of q's own coefficients (``certify.py`` passes one covering the rounding made while
    forming q and moving it to the world frame).

    ``compose(offsets (E, 3), matrices (E, 3, k), powers=None)`` returns (coefficients (E, n_k),
    error (E,)) in ``graded_exponents(k, degree)`` with sum_a |coefficient_a - exact_a| <= error;
    ``powers`` may pass ``SymmetricPowers.compute(matrices)`` shared across obstacles.

    With ``pre_map`` W (3, 3) it computes q(offset + W M v) instead, as r_j = S_j(M) S_j(W) b_j
    (S_j(W) precomputed), so that q can stay in the obstacle's local frame (small offsets, small
    error majorant) while S_j(M) of the world-frame shape is shared by all obstacles.

    Algorithm: Taylor shift by the offset as one product with a fixed matrix,

        q(o + v) = sum_B v^B sum_k o^k C(B + k, k) b_(B+k)    (multi-index binomials),

    i.e. t = mono(o) Z with Z[k, B] = C(B + k, k) b_(B+k) built once (the pre-map folded in per
    homogeneous block: Z S_j(W)^T), then per homogeneous degree j: r_j = S_j(M) t_j.

    Error (why it is sound): every output coefficient is a sum of products of the inputs with at
    most K = 2 n + 8 degree + 100 rounded operations on any path (n = monomial count), so it is
    within gamma_K R_a of the exact value, with R_a the same computation on absolute values
    (Higham, "Accuracy and Stability", Ch. 3). All of R's terms are non-negative, so
    sum_a R_a = q_abs(|offset| + |M| 1), a single evaluation of the absolute-coefficient
    polynomial at a point (doubled to cover its own rounding); with a pre-map the point is
    |offset| + |W| |M| 1 (|S_j(W)| <= S_j(|W|) up to rounding, covered by the doubling).
    """

    def __init__(
        self,
        exponents: np.ndarray,
        coefficients: np.ndarray,
        degree: int,
        variable_count: int = 3,
        majorant: tuple[np.ndarray, np.ndarray] | None = None,
        relative_error: float = 1e-12,
        powers: SymmetricPowers | None = None,
        pre_map: np.ndarray | None = None,
    ):
        self.degree = d = int(degree)
        self.variable_count = nv = int(variable_count)
        old = graded_exponents(3, d)
        self.old_count = len(old)
        dense = dense_coefficients(exponents, coefficients, d)
        self.input_error_majorant = np.zeros_like(dense)
        if majorant is not None:
            self.input_error_majorant = relative_error * dense_coefficients(
                majorant[0], np.abs(majorant[1]), d
            )
        self.abs_exponents = old
        self.abs_coefficients = np.abs(dense)
        new = graded_exponents(nv, d)
        self.new_exponents = new
        self.new_count = len(new)
        new_index = _index(new)
        old_index = _index(old)
        self.old_positions, self.new_positions = [], []
        for j in range(d + 1):
            self.old_positions.append(
                np.asarray([old_index[tuple(int(x) for x in e)] for e in old if sum(e) == j], np.int64)
            )
            self.new_positions.append(
                np.asarray([new_index[tuple(int(x) for x in e)] for e in new if sum(e) == j], np.int64)
            )
        # graded order: each homogeneous degree is one contiguous block [start, stop)
        self.old_blocks = [(int(p[0]), int(p[-1]) + 1) for p in self.old_positions]
        self.new_blocks = [(int(p[0]), int(p[-1]) + 1) for p in self.new_positions]
        assert all(np.array_equal(p, np.arange(*b)) for p, b in zip(self.old_positions, self.old_blocks))
        assert all(np.array_equal(p, np.arange(*b)) for p, b in zip(self.new_positions, self.new_blocks))
        self.powers = powers if powers is not None else SymmetricPowers(nv, d)
        self.pre_map = None if pre_map is None else np.asarray(pre_map, dtype=np.float64).reshape(3, 3)
        self.pre_powers = None
        if self.pre_map is not None:
            self.pre_powers = [p[0] for p in SymmetricPowers(3, d).compute(self.pre_map[None])]
        # Z[k, B] = C(a, k) b_a for B = a - k >= 0 (a term of q, k <= a componentwise): every entry
        # is one rounded product of an exact integer and a coefficient
        shift = np.zeros((self.old_count, self.old_count))
        for a in np.nonzero(dense)[0]:
            ea = old[a]
            for k in itertools.product(*(range(int(x) + 1) for x in ea)):
                binomial = (
                    math.comb(int(ea[0]), k[0]) * math.comb(int(ea[1]), k[1]) * math.comb(int(ea[2]), k[2])
                )
                rest = tuple(int(x) - y for x, y in zip(ea, k))
                shift[old_index[k], old_index[rest]] += float(binomial) * dense[a]
        if self.pre_powers is not None:
            for j in range(1, d + 1):
                cols = self.old_positions[j]
                shift[:, cols] = shift[:, cols] @ self.pre_powers[j].T
        self.shift_map = shift
        k = 2 * self.old_count + 11 * d + 300
        self.gamma = k * _U / (1.0 - k * _U)

    def compose(
        self, offsets: np.ndarray, matrices: np.ndarray, powers: list[np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """offsets (E, 3) [m], matrices (E, 3, k) [m] -> (coefficients (E, n_k), error bound (E,))."""
        offsets = np.asarray(offsets, dtype=np.float64).reshape(1, -1, 3)
        coefficients, error = compose_batch([self], offsets, matrices, powers)
        return coefficients[0], error[0]


def compose_batch(
    compositions: list[AffineComposition],
    offsets: np.ndarray,
    matrices: np.ndarray,
    powers: list[np.ndarray] | None = None,
    shape_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``AffineComposition.compose`` of K polynomials of one degree at once (same math, batched).

    compositions: K compositions of the same degree and variable count (e.g. one per obstacle).
    offsets: (K, E, 3) [m], row e of polynomial k in k's own frame.
    matrices: (S, 3, k) [m] distinct shape matrices; check e uses ``matrices[shape_index[e]]``
        (``shape_index`` (E,) int, None: S == E and the identity), so that the S_j(M) of a shape
        shared by several checks (the segments of one swept cover) are computed once.
    powers: ``SymmetricPowers.compute(matrices)`` (S rows) or None to compute them here.

    Returns coefficients (K, E, n_k) and error bounds (K, E): the per-composition results, with
    the error analysis of ``AffineComposition`` (each output is the same sum of products).
    """
    first = compositions[0]
    d, nv = first.degree, first.variable_count
    if any(c.degree != d or c.variable_count != nv for c in compositions):
        raise ValueError("compose_batch needs compositions of one degree and variable count")
    kc = len(compositions)
    offsets = np.asarray(offsets, dtype=np.float64).reshape(kc, -1, 3)
    matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, nv)
    count = offsets.shape[1]
    if shape_index is None and len(matrices) != count:
        raise ValueError(f"{len(matrices)} matrices for {count} offsets need a shape_index")
    if count == 0:
        return np.zeros((kc, 0, first.new_count)), np.zeros((kc, 0))
    if powers is None:
        powers = first.powers.compute(matrices)
    tables = _batch_tables(compositions)
    monomials = _monomials(offsets, first.abs_exponents, d)  # (K, E, n_old): o^k
    # sparse (q has few terms) and single-threaded: BLAS threads cost more than they save here
    translated = np.stack([(z @ mono.T).T for z, mono in zip(tables["shift"], monomials)])
    # group the rows by shape once: (S, n_old, K R) with R rows per shape (padded by a zero row)
    shape_count = len(matrices)
    rows, slots = _shape_groups(shape_index, shape_count, count)
    padded = np.concatenate([translated, np.zeros((kc, 1, translated.shape[2]))], axis=1)
    grouped = padded[:, rows].transpose(1, 3, 0, 2).reshape(shape_count, translated.shape[2], -1)
    result = np.empty((shape_count, first.new_count, grouped.shape[2]))
    result[:, 0] = grouped[:, 0]
    for j in range(1, d + 1):
        # S_j(M) once per distinct shape (graded bases: degree j is a contiguous block)
        old, new = first.old_blocks[j], first.new_blocks[j]
        np.matmul(powers[j], grouped[:, old[0] : old[1]], out=result[:, new[0] : new[1]])
    result = result.reshape(shape_count, first.new_count, kc, -1).transpose(2, 0, 3, 1)  # (K, S, R, n)
    out = np.empty((kc, count, first.new_count))
    out[:, slots[0]] = result[:, slots[1], slots[2]]
    radius = np.abs(matrices).sum(axis=2)
    if shape_index is not None:
        radius = radius[shape_index]
    point = np.abs(offsets) + np.matmul(radius[None], tables["absolute_maps"])  # (K, E, 3)
    monomials = _monomials(point, first.abs_exponents, d)  # (K, E, n_old)
    parts = np.matmul(monomials, tables["weights"])  # (K, E, 2)
    return out, parts[:, :, 0] + parts[:, :, 1]


def _batch_tables(compositions: list[AffineComposition]) -> dict:
    """Stacked per-composition tables of ``compose_batch``, cached on the first composition (the
    entry holds the compositions, so their ids cannot be reused while it lives)."""
    first = compositions[0]
    key = tuple(id(c) for c in compositions)
    cache = first.__dict__.setdefault("_batch_cache", {})
    if key not in cache:
        cache[key] = {
            "compositions": tuple(compositions),
            "shift": [sp.csr_matrix(c.shift_map.T) for c in compositions],  # t^T = Z^T mono^T
            "absolute_maps": np.stack(
                [(np.abs(c.pre_map) if c.pre_map is not None else np.eye(3)).T for c in compositions]
            ),
            # error = gamma_K R (doubled for its own rounding) + the input error (with 1 % slack)
            "weights": np.stack(
                [
                    np.stack([c.abs_coefficients * c.gamma * 2.0, c.input_error_majorant * 1.01]).T
                    for c in compositions
                ]
            ),
        }
    return cache[key]


def _shape_groups(shape_index: np.ndarray | None, shape_count: int, count: int):
    """Rows of each shape, padded: (rows (S, R) into E rows with E meaning none, and (row, shape,
    slot) index triples of the real entries)."""
    index = np.arange(count) if shape_index is None else np.asarray(shape_index, dtype=np.int64)
    order = np.argsort(index, kind="stable")
    counts = np.bincount(index, minlength=shape_count)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(count) - np.repeat(starts, counts)
    rows = np.full((shape_count, max(1, int(counts.max()))), count, np.int64)
    rows[index[order], slot] = order
    return rows, (order, index[order], slot)


def _monomials(points: np.ndarray, exponents: np.ndarray, degree: int) -> np.ndarray:
    """points (..., 3) -> (..., n) values points^a for the rows a of ``exponents`` (n, 3)."""
    table = np.ones(points.shape + (degree + 1,))
    for k in range(1, degree + 1):
        table[..., k] = table[..., k - 1] * points
    return table[..., 0, exponents[:, 0]] * table[..., 1, exponents[:, 1]] * table[..., 2, exponents[:, 2]]


# ================================================================================== SOS


@dataclass
class SosConfig:
    """Solver settings of stage 3.

    solver: "SCS" (default, fast, first order) or "CLARABEL" (interior point, slow on degree 12).
    eps: SCS eps_abs = eps_rel on the coefficient-normalised problem.
    max_iters: SCS iteration cap.
    time_limit: seconds per solve; reaching it means not certified.
    accept_inaccurate: accept "optimal_inaccurate" solutions when the a-posteriori check passes
        (off: the issue asks that inaccuracy means not certified).
    """

    solver: str = "SCS"
    eps: float = 1e-7
    max_iters: int = 2500
    time_limit: float = 2.0
    accept_inaccurate: bool = False


@dataclass
class SosResult:
    """Outcome of one SOS check. ``lower_bound`` is the proved min of g over the set (or -inf);
    ``grams`` (G0, G1[, G2]) in the units of g: g - gamma = z0^T G0 z0 + (z1^T G1 z1)(1 - |u|^2) ..."""

    certified: bool
    lower_bound: float
    gamma: float
    status: str
    seconds: float
    grams: tuple[np.ndarray, ...] = ()


def _matching_matrices(variable_count: int, degree: int, swept: bool):
    """Sparse matching matrices: rows = monomials of degree <= d, one block per Gram matrix."""
    out_exps = graded_exponents(variable_count, degree)
    index = _index(out_exps)
    half = degree // 2
    z0 = graded_exponents(variable_count, half)
    z1 = graded_exponents(variable_count, half - 1)
    # variable positions of u (the ball) and tau (swept: variable 0)
    ball_vars = list(range(1, variable_count)) if swept else list(range(variable_count))

    def block(z: np.ndarray, multiplier: list[tuple[tuple[int, ...], float]]) -> sp.csr_matrix:
        n = len(z)
        rows, cols, vals = [], [], []
        for j in range(n):
            for i in range(n):
                base = z[i] + z[j]
                for shift, weight in multiplier:
                    e = tuple(int(a + b) for a, b in zip(base, shift))
                    rows.append(index[e])
                    cols.append(j * n + i)  # column-major vec, as cvxpy's vec
                    vals.append(weight)
        return sp.csr_matrix((vals, (rows, cols)), shape=(len(out_exps), n * n))

    zero = (0,) * variable_count

    def unit(v: int, times: int) -> tuple[int, ...]:
        e = [0] * variable_count
        e[v] = times
        return tuple(e)

    ball = [(zero, 1.0)] + [(unit(v, 2), -1.0) for v in ball_vars]
    blocks = [block(z0, [(zero, 1.0)]), block(z1, ball)]
    sizes = [len(z0), len(z1)]
    if swept:
        blocks.append(block(z1, [(unit(0, 1), 1.0), (unit(0, 2), -1.0)]))
        sizes.append(len(z1))
    return out_exps, blocks, sizes


class SosProgram:
    """The Theorem 1 program for one (variable_count, degree, swept), built once.

    ``solve(coefficients (n,), error)`` sets the Parameter and solves; ``coefficients`` are those of
    g in ``graded_exponents(variable_count, degree)`` (swept: variables (tau, u1, u2, u3)).
    Odd degrees are raised to the next even one.
    """

    def __init__(self, degree: int, swept: bool = False, config: SosConfig | None = None):
        import cvxpy as cp

        self.config = config or SosConfig()
        self.swept = bool(swept)
        self.variable_count = 4 if swept else 3
        self.input_degree = int(degree)
        self.degree = max(2, degree + (degree % 2))
        self.exponents, self.blocks, self.sizes = _matching_matrices(
            self.variable_count, self.degree, self.swept
        )
        self.input_count = math.comb(self.input_degree + self.variable_count, self.variable_count)
        self._input_index = np.asarray(
            [
                _index(self.exponents)[tuple(int(x) for x in e)]
                for e in graded_exponents(self.variable_count, self.input_degree)
            ]
        )
        self.grams = [cp.Variable((n, n), PSD=True) for n in self.sizes]
        self.gamma = cp.Variable()
        self.target = cp.Parameter(len(self.exponents))
        lhs = self.gamma * np.eye(len(self.exponents))[:, 0]
        for block, gram in zip(self.blocks, self.grams):
            lhs = lhs + block @ cp.vec(gram, order="F")
        self.problem = cp.Problem(cp.Maximize(self.gamma), [lhs == self.target])
        self._abs_blocks = [abs(b) for b in self.blocks]
        self._row_nnz = max(int(np.diff(b.indptr).max()) for b in self.blocks) * len(self.blocks) + 4

    def embed(self, coefficients: np.ndarray) -> np.ndarray:
        """Coefficients in the input degree's basis -> the program's (even) degree basis."""
        out = np.zeros(len(self.exponents))
        out[self._input_index] = coefficients
        return out

    def _run_solver(self, cp, cfg: SosConfig) -> None:
        if cfg.solver.upper() == "SCS":
            self.problem.solve(
                solver=cp.SCS,
                eps_abs=cfg.eps,
                eps_rel=cfg.eps,
                max_iters=cfg.max_iters,
                time_limit_secs=cfg.time_limit,
            )
        elif cfg.solver.upper() == "CLARABEL":
            self.problem.solve(solver=cp.CLARABEL, time_limit=cfg.time_limit)
        else:
            raise ValueError(f"SosConfig.solver must be 'SCS' or 'CLARABEL', got {cfg.solver!r}")

    def solve(self, coefficients: np.ndarray, error: float = 0.0) -> SosResult:
        import cvxpy as cp

        start = time.perf_counter()
        g = self.embed(np.asarray(coefficients, dtype=np.float64))
        scale = float(np.max(np.abs(g)))
        if not np.isfinite(scale) or scale == 0.0:
            return SosResult(False, -math.inf, math.nan, "degenerate input", time.perf_counter() - start)
        self.target.value = g / scale
        cfg = self.config
        try:
            with warnings.catch_warnings():  # inaccuracy is handled below (not certified)
                warnings.simplefilter("ignore", UserWarning)
                self._run_solver(cp, cfg)
        except cp.error.SolverError as exc:
            return SosResult(False, -math.inf, math.nan, f"solver error: {exc}", time.perf_counter() - start)
        status = str(self.problem.status)
        ok = status == "optimal" or (cfg.accept_inaccurate and status == "optimal_inaccurate")
        if not ok or self.gamma.value is None or any(G.value is None for G in self.grams):
            return SosResult(False, -math.inf, math.nan, status, time.perf_counter() - start)
        grams = tuple(np.asarray(G.value, dtype=np.float64) for G in self.grams)
        gamma = float(self.gamma.value)
        bound = check_certificate(self, g / scale, error / scale, gamma, grams)
        return SosResult(
            bool(bound > 0.0),
            bound * scale,
            gamma * scale,
            status,
            time.perf_counter() - start,
            tuple(G * scale for G in grams),
        )


def check_certificate(
    program: SosProgram, g: np.ndarray, error: float, gamma: float, grams: tuple[np.ndarray, ...]
) -> float:
    """Proved lower bound of the exact g over the set from a numerical certificate (module doc).

    g: (n,) coefficients in ``program.exponents``; error: bound on sum |g - g_exact|.
    Returns a float64 number <= min of g_exact over the (swept) ball; certified iff > 0.
    """
    if not np.isfinite(gamma) or any(not np.all(np.isfinite(G)) for G in grams):
        return -math.inf
    vecs = [G.reshape(-1, order="F") for G in grams]
    residual = g.copy()
    residual[0] -= gamma
    magnitude = np.abs(g).copy()
    magnitude[0] += abs(gamma)
    for block, absolute, v in zip(program.blocks, program._abs_blocks, vecs):
        residual -= block @ v
        magnitude += absolute @ np.abs(v)
    k = program._row_nnz
    rounding = 2.0 * k * _U / (1.0 - k * _U) * magnitude.sum()
    bound = gamma - np.abs(residual).sum() - rounding - error
    factors = [1.0, 1.0, 0.25]
    for G, factor in zip(grams, factors):
        n = G.shape[0]
        sym = 0.5 * (G + G.T)
        lmin = float(np.linalg.eigvalsh(sym)[0])
        lmin -= (10.0 * n + 2.0) * _U * float(np.linalg.norm(sym))
        bound -= factor * n * max(0.0, -lmin)
    # the final sum above has a few more roundings, each relative to |terms| <= magnitude
    return float(bound - 16.0 * _U * (abs(gamma) + magnitude.sum()))


def solve_fresh(
    coefficients: np.ndarray, degree: int, config: SosConfig | None = None, swept: bool = False
) -> SosResult:
    """The paper's way: build a new cvxpy program (constant coefficients, no parameters) and solve.

    Used as the benchmark baseline and as an independent cross-check; same a-posteriori check
    (with no coefficient error term: the baseline takes its coefficients as exact).
    """
    import cvxpy as cp

    config = config or SosConfig()
    start = time.perf_counter()
    program = SosProgram.__new__(SosProgram)
    program.config = config
    program.swept = swept
    program.variable_count = 4 if swept else 3
    program.input_degree = int(degree)
    program.degree = max(2, degree + (degree % 2))
    program.exponents, program.blocks, program.sizes = _matching_matrices(
        program.variable_count, program.degree, swept
    )
    index = _index(program.exponents)
    program._input_index = np.asarray(
        [index[tuple(int(x) for x in e)] for e in graded_exponents(program.variable_count, degree)]
    )
    program._abs_blocks = [abs(b) for b in program.blocks]
    program._row_nnz = max(int(np.diff(b.indptr).max()) for b in program.blocks) * len(program.blocks) + 4
    g = program.embed(np.asarray(coefficients, dtype=np.float64))
    scale = float(np.max(np.abs(g))) or 1.0
    grams = [cp.Variable((n, n), PSD=True) for n in program.sizes]
    gamma = cp.Variable()
    lhs = gamma * np.eye(len(g))[:, 0]
    for block, gram in zip(program.blocks, grams):
        lhs = lhs + block @ cp.vec(gram, order="F")
    problem = cp.Problem(cp.Maximize(gamma), [lhs == g / scale])
    program.problem = problem
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            program._run_solver(cp, config)
    except cp.error.SolverError as exc:
        return SosResult(False, -math.inf, math.nan, f"solver error: {exc}", time.perf_counter() - start)
    status = str(problem.status)
    if status != "optimal" or gamma.value is None:
        return SosResult(False, -math.inf, math.nan, status, time.perf_counter() - start)
    values = tuple(np.asarray(G.value, dtype=np.float64) for G in grams)
    bound = check_certificate(program, g / scale, 0.0, float(gamma.value), values)
    return SosResult(
        bool(bound > 0),
        bound * scale,
        float(gamma.value) * scale,
        status,
        time.perf_counter() - start,
        tuple(G * scale for G in values),
    )

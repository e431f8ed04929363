"""The certifier's adaptive Bernstein branch and bound for many checks at once, on the device.

``kernels.bounds.refine_bound`` searches one check on the host, one NumPy call per operation
and level: a certified search of 12 levels and ~4 open boxes per level is bound by that overhead
(1.7 ms median on a 2-core CPU core), and a search that exhausts its 4000-box budget takes 70-110
ms. ``WarpRefiner`` runs the same search for a wave of checks (up to ``pairs``) level by level in
Warp kernels, with every per-level decision on the device, so that a whole search is a few graph
replays and two small transfers:

    per level l (every open box b of every check p; widths w_a = 2 / 2^(splits along a so far)):
      test    drop b if it misses the unit ball; low_b = min_ijk B_ijk - allowance_p(l);
              done if low_b > 0, else (reaching outside the ball) the ball-multiplier bound;
              open boxes: witness if a corner inside the ball has B < -allowance_p(l)
      decide  per check: no open box -> certified (the least done bound); a witness -> unsafe
              (the least witness value); processed + 3 open > budget, or l the last level ->
              undecided; else place its 2 x open children in the next level's buffer
      split   de Casteljau at 1/2 along axis l mod 3 (the exact dyadic half matrices)
      advance the next level becomes the current one

Every decision is ``refine_bound``'s, taken at the same level from the same quantities: the
searches' trees, verdicts and values are the host's (each per-check reduction is a minimum or a
count, so the order boxes sit in does not matter). The arithmetic differs only in the order of
the d + 1 products of a split and in fused multiply-adds, which the rounding bound of
``refine_bound`` allows (it holds for any order of a sum, and an FMA rounds once instead of
twice), so its soundness argument carries over unchanged; values may differ from the host's in
the last bits.

Buffers (two levels of ``pairs * budget`` boxes of (d + 1)^3 float64 coefficients: 1.1 GB for
degree 12, 8 checks and 4000 boxes) are allocated in ``__init__``; ``refine`` only uploads a
wave's root boxes, replays the captured chunk of ``chunk`` levels until no check is open, and
downloads the verdicts.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .bounds import _U, _half_matrices, refine_start
from .staging import HostMirror, LaunchGraphs

wp.set_module_options({"enable_backward": False})

__all__ = ["MAX_SPLITS", "WarpRefiner", "refine_test_kernel", "refine_decide_kernel", "refine_split_kernel"]

#: Levels of a search (40 halvings per axis), as ``refine_bound``.
MAX_SPLITS = wp.constant(120)

# float64 constants: a bare literal in a kernel is float32 (1.0 - 1e-8 would round to 1.0)
_U64 = wp.constant(wp.float64(_U))
_INF = wp.constant(wp.float64(math.inf))
_INSIDE = wp.constant(wp.float64(1.0 - 1e-8))  # a witness corner's |u| bound, as refine_bound's

# a check's status (int per-check array, column 0)
_OPEN, _CERTIFIED, _UNSAFE, _UNDECIDED, _UNUSED = (wp.constant(v) for v in (0, 1, -1, 2, 3))
# per-check float columns: base allowance, majorant, least done bound, result, least witness,
# least open bound of the level
_BASE, _MAJORANT, _LOWEST, _VALUE, _WITNESS, _OPEN_LOW = (wp.constant(v) for v in range(6))
# per-check int columns: status, processed boxes, open boxes of the level, witnesses, child offset
_STATUS, _PROCESSED, _OPEN_COUNT, _WITNESSES, _OFFSET = (wp.constant(v) for v in range(5))
# scalars: level, boxes of the level, boxes of the next level, checks still open
_LEVEL, _COUNT, _NEXT, _ACTIVE = (wp.constant(v) for v in range(4))


@wp.func
def _axis_width(level: int, axis: int) -> wp.float64:
    """Width along ``axis`` of every box at ``level`` (splits go x, y, z, x, ...): 2 / 2^n exactly."""
    w = wp.float64(2.0)
    for _ in range((level - axis + 2) // 3):
        w = w * wp.float64(0.5)
    return w


@wp.func
def _ball_coefficient(
    c: int,
    size: int,
    l0: wp.float64,
    l1: wp.float64,
    l2: wp.float64,
    w0: wp.float64,
    w1: wp.float64,
    w2: wp.float64,
    one: wp.array(dtype=wp.float64),
    two: wp.array(dtype=wp.float64),
) -> wp.float64:
    """Bernstein coefficient c = (i, j, k) of |u|^2 - 1 on the box [l, l + w] (degree size - 1):
    one term per axis, l^2 + 2 l w k/d + w^2 k(k-1)/(d(d-1)), as ``ball_multiplier_bound`` sums them."""
    i = c // (size * size)
    j = (c // size) % size
    k = c % size
    return (
        (l0 * l0 + wp.float64(2.0) * l0 * w0 * one[i] + w0 * w0 * two[i])
        + (l1 * l1 + wp.float64(2.0) * l1 * w1 * one[j] + w1 * w1 * two[j])
        + (l2 * l2 + wp.float64(2.0) * l2 * w2 * one[k] + w2 * w2 * two[k])
        - wp.float64(1.0)
    )


@wp.kernel
def refine_test_kernel(
    # model
    size: int,  # d + 1
    ball: int,  # 1: the ball-multiplier bound on boxes reaching outside the ball
    one: wp.array(dtype=wp.float64),  # (d + 1,) k / d
    two: wp.array(dtype=wp.float64),  # (d + 1,) k (k - 1) / (d (d - 1))
    capacity: int,
    stride: int,  # threads of the launch
    # inputs
    scalars: wp.array(dtype=wp.int32),
    box_lo: wp.array2d(dtype=wp.float64),  # (2 capacity, 3)
    box_bern: wp.array2d(dtype=wp.float64),  # (2 capacity, (d + 1)^3)
    box_check: wp.array(dtype=wp.int32),  # (2 capacity,)
    # outputs
    check_f: wp.array2d(dtype=wp.float64),
    check_i: wp.array2d(dtype=wp.int32),
    box_slot: wp.array(dtype=wp.int32),  # (capacity,) rank of an open box among its check's, -1 else
):
    level = scalars[_LEVEL]
    if level >= MAX_SPLITS:
        return
    count = scalars[_COUNT]
    first = (level % 2) * capacity
    d = size - 1
    n = size * size * size
    w0 = _axis_width(level, 0)
    w1 = _axis_width(level, 1)
    w2 = _axis_width(level, 2)
    b = wp.tid()
    while b < count:
        row = first + b
        p = box_check[row]
        box_slot[b] = -1
        if check_i[p, _STATUS] == _OPEN:
            l0 = box_lo[row, 0]
            l1 = box_lo[row, 1]
            l2 = box_lo[row, 2]
            h0 = l0 + w0
            h1 = l1 + w1
            h2 = l2 + w2
            n0 = wp.min(wp.max(wp.float64(0.0), l0), h0)
            n1 = wp.min(wp.max(wp.float64(0.0), l1), h1)
            n2 = wp.min(wp.max(wp.float64(0.0), l2), h2)
            if wp.sqrt(n0 * n0 + n1 * n1 + n2 * n2) <= wp.float64(1.0):  # meets the ball
                majorant = check_f[p, _MAJORANT]
                allowance = check_f[p, _BASE] + wp.float64((d + 2) * level + 3) * wp.float64(2.0) * _U64 * majorant
                least = _INF
                for c in range(n):
                    least = wp.min(least, box_bern[row, c])
                low = least - allowance
                f0 = wp.max(wp.abs(l0), wp.abs(h0))
                f1 = wp.max(wp.abs(l1), wp.abs(h1))
                f2 = wp.max(wp.abs(l2), wp.abs(h2))
                if ball != 0 and not (low > wp.float64(0.0)) and wp.sqrt(f0 * f0 + f1 * f1 + f2 * f2) > wp.float64(1.0):
                    # kernels.bounds.ball_multiplier_bound for this box, in its order of operations
                    need = -_INF
                    room = _INF
                    for c in range(n):
                        q = _ball_coefficient(c, size, l0, l1, l2, w0, w1, w2, one, two)
                        slack = box_bern[row, c] - allowance
                        if q > wp.float64(0.0):
                            need = wp.max(need, -slack / q)
                        if q < wp.float64(0.0):
                            room = wp.min(room, slack / (-q))
                    need = wp.max(need, wp.float64(0.0))
                    lam = need
                    if wp.isfinite(room) and room > need:
                        lam = wp.float64(0.5) * (need + room)
                    lowest_h = _INF
                    for c in range(n):
                        q = _ball_coefficient(c, size, l0, l1, l2, w0, w1, w2, one, two)
                        bern = box_bern[row, c]
                        h = bern + lam * q - wp.float64(4.0) * _U64 * (wp.abs(bern) + lam * wp.abs(q))
                        lowest_h = wp.min(lowest_h, h)
                    low = lowest_h - allowance - lam * wp.float64(256.0) * _U64
                if low > wp.float64(0.0):
                    wp.atomic_min(check_f, p, _LOWEST, low)
                else:
                    # a corner inside the ball (the Bernstein coefficient there is g's value)
                    top = size - 1
                    for corner in range(8):
                        c0 = corner // 4
                        c1 = (corner // 2) % 2
                        c2 = corner % 2
                        x = l0 + w0 * wp.float64(c0)
                        y = l1 + w1 * wp.float64(c1)
                        z = l2 + w2 * wp.float64(c2)
                        value = box_bern[row, ((c0 * top) * size + c1 * top) * size + c2 * top]
                        if wp.sqrt(x * x + y * y + z * z) <= _INSIDE and value < -allowance:
                            wp.atomic_add(check_i, p, _WITNESSES, 1)
                            wp.atomic_min(check_f, p, _WITNESS, value)
                    box_slot[b] = wp.atomic_add(check_i, p, _OPEN_COUNT, 1)
                    wp.atomic_min(check_f, p, _OPEN_LOW, low)
        b += stride


@wp.kernel
def refine_decide_kernel(
    check_count: int,
    budget: int,
    # inputs / outputs
    scalars: wp.array(dtype=wp.int32),
    check_f: wp.array2d(dtype=wp.float64),
    check_i: wp.array2d(dtype=wp.int32),
):
    """One thread: every check's verdict at this level (``refine_bound``'s order of tests), and
    where its children go in the next level's buffer."""
    level = scalars[_LEVEL]
    if level >= MAX_SPLITS:
        return
    total = int(0)  # noqa: UP018 - Warp needs a dynamic (loop-mutable) variable
    active = int(0)  # noqa: UP018
    for p in range(check_count):
        if check_i[p, _STATUS] == _OPEN:
            opened = check_i[p, _OPEN_COUNT]
            if opened == 0:
                check_i[p, _STATUS] = _CERTIFIED
                check_f[p, _VALUE] = check_f[p, _LOWEST]
            elif check_i[p, _WITNESSES] > 0:
                check_i[p, _STATUS] = _UNSAFE
                check_f[p, _VALUE] = check_f[p, _WITNESS]
            else:
                processed = check_i[p, _PROCESSED] + opened
                check_i[p, _PROCESSED] = processed
                if processed + 2 * opened > budget or level == MAX_SPLITS - 1:
                    check_i[p, _STATUS] = _UNDECIDED
                    check_f[p, _VALUE] = wp.min(check_f[p, _LOWEST], check_f[p, _OPEN_LOW])
                else:
                    check_i[p, _OFFSET] = total
                    total += 2 * opened
                    active += 1
        check_i[p, _OPEN_COUNT] = 0
        check_i[p, _WITNESSES] = 0
        check_f[p, _WITNESS] = _INF
        check_f[p, _OPEN_LOW] = _INF
    scalars[_NEXT] = total
    scalars[_ACTIVE] = active


@wp.kernel
def refine_split_kernel(
    size: int,
    half: wp.array2d(dtype=wp.float64),  # (2 (d + 1), d + 1) de Casteljau at 1/2 (lower, upper half)
    capacity: int,
    stride: int,
    # inputs
    scalars: wp.array(dtype=wp.int32),
    check_i: wp.array2d(dtype=wp.int32),
    box_slot: wp.array(dtype=wp.int32),
    # inputs / outputs (this level's rows in, the next level's out)
    box_lo: wp.array2d(dtype=wp.float64),
    box_bern: wp.array2d(dtype=wp.float64),
    box_check: wp.array(dtype=wp.int32),
):
    """Children of the open boxes: one thread per (box, half, line of coefficients along the
    split axis), grid-stride; a thread writes the d + 1 coefficients of its line."""
    level = scalars[_LEVEL]
    if level >= MAX_SPLITS:
        return
    lines = size * size
    work = scalars[_COUNT] * 2 * lines
    first = (level % 2) * capacity
    target = ((level + 1) % 2) * capacity
    axis = level % 3
    item = wp.tid()
    while item < work:
        b = item // (2 * lines)
        rest = item - b * 2 * lines
        h = rest // lines
        line = rest - h * lines
        slot = box_slot[b]
        row = first + b
        p = box_check[row]
        if slot >= 0 and check_i[p, _STATUS] == _OPEN:
            out = target + check_i[p, _OFFSET] + 2 * slot + h
            # the line's first coefficient and the step along the axis, (i, j, k) row-major
            outer = line // size
            inner = line - outer * size
            origin = line  # axis 0: (j, k) = line
            step = lines
            if axis == 1:  # (i, k)
                origin = outer * lines + inner
                step = size
            if axis == 2:  # (i, j)
                origin = line * size
                step = 1
            for i in range(size):
                acc = wp.float64(0.0)
                for t in range(size):
                    acc += half[h * size + i, t] * box_bern[row, origin + t * step]
                box_bern[out, origin + i * step] = acc
            if line == 0:
                box_check[out] = p
                for a in range(3):
                    box_lo[out, a] = box_lo[row, a]
                if h == 1:
                    box_lo[out, axis] = box_lo[row, axis] + _axis_width(level + 1, axis)
        item += stride


@wp.kernel
def refine_advance_kernel(scalars: wp.array(dtype=wp.int32)):
    if scalars[_LEVEL] >= MAX_SPLITS:
        return
    scalars[_COUNT] = scalars[_NEXT]
    scalars[_LEVEL] = scalars[_LEVEL] + 1


class WarpRefiner:
    """``refine_bound`` for up to ``pairs`` checks of one degree at a time, on ``device``.

    degree: the checks' total degree d; budget: boxes per check (``refine_bound``'s); pairs:
    checks per wave; ball_multiplier: as ``refine_bound``; chunk: levels per captured replay
    (after each the host reads whether a check is still open).
    """

    def __init__(
        self,
        degree: int,
        device: str,
        *,
        budget: int = 4000,
        pairs: int = 8,
        ball_multiplier: bool = True,
        chunk: int = 6,
    ):
        d = self.degree = int(degree)
        if d < 1:
            raise ValueError(f"degree must be >= 1, got {degree}")
        self.device, self.budget, self.pairs = str(device), int(budget), int(pairs)
        self.chunk = int(chunk)
        # the ball multiplier needs |u|^2 - 1 in degree d (d >= 2)
        self.ball = 1 if (ball_multiplier and d >= 2) else 0
        size = self.size = d + 1
        n = size**3
        # a check's level holds at most ``budget`` boxes (2 x open <= budget - processed)
        cap = self.capacity = self.pairs * max(self.budget, 1)
        cuda = self.device.startswith("cuda")
        self.test_threads = cap if cuda else 1
        self.split_threads = min(cap * 2 * size * size, 1 << 18) if cuda else 1
        k = np.arange(size, dtype=np.float64)
        two = k * (k - 1) / (d * (d - 1)) if d >= 2 else np.zeros(size)
        dev = self.device
        self.one = wp.array(k / d, dtype=wp.float64, device=dev)
        self.two = wp.array(two, dtype=wp.float64, device=dev)
        self.half = wp.array(_half_matrices(d).reshape(2 * size, size), dtype=wp.float64, device=dev)
        self.box_lo = wp.zeros((2 * cap, 3), dtype=wp.float64, device=dev)
        self.box_bern = wp.zeros((2 * cap, n), dtype=wp.float64, device=dev)
        self.box_check = wp.zeros(2 * cap, dtype=wp.int32, device=dev)
        self.box_slot = wp.zeros(cap, dtype=wp.int32, device=dev)
        self.check_f = wp.zeros((self.pairs, 6), dtype=wp.float64, device=dev)
        self.check_i = wp.zeros((self.pairs, 5), dtype=wp.int32, device=dev)
        self.scalars = wp.zeros(4, dtype=wp.int32, device=dev)
        self._f = HostMirror(self.check_f)
        self._i = HostMirror(self.check_i)
        self._s = HostMirror(self.scalars)
        # a wave's root boxes, copied into rows 0..count-1 of the level-0 buffers
        self._roots = HostMirror(self.box_bern, rows=self.pairs)
        self._root_lo = HostMirror(self.box_lo, rows=self.pairs)
        self._root_check = HostMirror(self.box_check, rows=self.pairs)
        self.graphs = LaunchGraphs(dev)

    _shared: dict = {}

    @classmethod
    def shared(cls, degree: int, device: str, **options) -> WarpRefiner:
        """One refiner per (degree, device, options) in this process: certifiers of one scene at
        several risk levels share its buffers (1.1 GB at degree 12 on a GPU) instead of one each.
        A refiner is used by one call at a time (the closed loop's certifiers run in turn)."""
        key = (int(degree), str(device), tuple(sorted(options.items())))
        if key not in cls._shared:
            cls._shared[key] = cls(degree, device, **options)
        return cls._shared[key]

    def _launch_chunk(self) -> None:
        dev, cap = self.device, self.capacity
        for _ in range(self.chunk):
            wp.launch(
                refine_test_kernel,
                dim=self.test_threads,
                inputs=[self.size, self.ball, self.one, self.two, cap, self.test_threads, self.scalars,
                        self.box_lo, self.box_bern, self.box_check],
                outputs=[self.check_f, self.check_i, self.box_slot],
                device=dev,
            )  # fmt: skip
            wp.launch(
                refine_decide_kernel, dim=1, inputs=[self.pairs, self.budget],
                outputs=[self.scalars, self.check_f, self.check_i], device=dev,
            )  # fmt: skip
            wp.launch(
                refine_split_kernel,
                dim=self.split_threads,
                inputs=[self.size, self.half, cap, self.split_threads, self.scalars, self.check_i, self.box_slot],
                outputs=[self.box_lo, self.box_bern, self.box_check],
                device=dev,
            )  # fmt: skip
            wp.launch(refine_advance_kernel, dim=1, outputs=[self.scalars], device=dev)

    def refine(self, checks: list[tuple[np.ndarray, float]]) -> list[tuple[int, float]]:
        """checks: (coefficients in ``graded_exponents(3, d)`` order, coefficient error) each.
        Returns ``refine_bound``'s (verdict, value) for each: (1, bound > 0) certified, (-1, g at
        a witness) unsafe, (0, best bound) undecided within the budget."""
        out: list[tuple[int, float]] = []
        for start in range(0, len(checks), self.pairs):
            out.extend(self._wave(checks[start : start + self.pairs]))
        return out

    def _wave(self, checks) -> list[tuple[int, float]]:
        count = len(checks)
        f, i, s = self._f.host, self._i.host, self._s.host
        f[:] = 0.0
        f[:, _LOWEST] = f[:, _WITNESS] = f[:, _OPEN_LOW] = math.inf
        i[:] = 0
        i[count:, _STATUS] = _UNUSED
        roots, lo, owner = self._roots.host, self._root_lo.host, self._root_check.host
        for p, (coefficients, error) in enumerate(checks):
            root, majorant, base = refine_start(np.asarray(coefficients, np.float64), float(error), self.degree)
            roots[p] = root.reshape(-1)
            f[p, _BASE], f[p, _MAJORANT] = base, majorant
        lo[:count] = -1.0
        owner[:count] = np.arange(count, dtype=np.int32)
        s[:] = (0, count, 0, count)
        for mirror, rows in (
            (self._roots, count), (self._root_lo, count), (self._root_check, count),
            (self._f, self.pairs), (self._i, self.pairs), (self._s, 4),
        ):  # fmt: skip
            mirror.upload(rows)
        for _ in range(math.ceil(MAX_SPLITS / self.chunk)):
            self.graphs.run("chunk", self._launch_chunk)
            if self._s.download(4)[_ACTIVE] == 0:
                break
        f, i = self._f.download(self.pairs), self._i.download(self.pairs)
        verdict = {_CERTIFIED: 1, _UNSAFE: -1, _UNDECIDED: 0}
        return [(verdict[int(i[p, _STATUS])], float(f[p, _VALUE])) for p in range(count)]

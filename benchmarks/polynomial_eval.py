"""``Polynomial.__call__`` (scenes/polynomial.py) against the term-by-term loop it replaced for
few points, side by side in one process: ms per ``Scene.risk`` call by point count.

    python benchmarks/polynomial_eval.py [SCENE.usda ...]

Default scenes: the shipped ones. A scan fit (``riskmppi fit``) has hundreds of terms a part;
the IK search of a stall recovery calls the risk at a handful of points at a time, where the
old loop's Python overhead per term dominated (a 10 s step on a 4-part fit of a rocker arm).
Also checks that the two give the same numbers, bit for bit.
"""

from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def term_by_term(poly, values: np.ndarray) -> np.ndarray:
    """The evaluation before: a Python loop over the terms, vectorised over the points."""
    values = np.asarray(values, dtype=np.float64)
    exps, coefs = poly.to_arrays()
    out = np.zeros(values.shape[:-1])
    if len(coefs) == 0:
        return out
    pw = [np.ones_like(values)]
    for _ in range(int(exps.max())):
        pw.append(pw[-1] * values)
    pw = np.stack(pw)
    for e, c in zip(exps, coefs):
        term = np.full(values.shape[:-1], c)
        for j, k in enumerate(e):
            if k:
                term = term * pw[k, ..., j]
        out = out + term
    return out


def per_call_ms(function, seconds: float = 0.5) -> float:
    t0, calls = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        function()
        calls += 1
    return 1000 * (time.perf_counter() - t0) / calls


def main() -> None:
    import scenes
    from scenes.polynomial import Polynomial

    paths = sys.argv[1:] or sorted(str(p) for p in (ROOT / "scenes").glob("*.usda"))
    rng = np.random.default_rng(0)
    print(
        f"{'scene':<28} {'terms':>6} {'points':>6} {'before ms':>10} {'now ms':>8} {'ratio':>6} {'same':>5}"
    )
    for path in paths:
        scene = scenes.load(path)
        if not scene.obstacles:
            continue
        terms = sum(len(o.variance_polynomial.terms) + len(o.mean_polynomial.terms) for o in scene.obstacles)
        low, high = scene.goal_position - 0.3, scene.goal_position + 0.3
        for count in (1, 30, 1000):
            points = rng.uniform(low, high, (count, 3))
            now = per_call_ms(lambda s=scene, p=points: s.risk(p))
            original = Polynomial.__call__
            Polynomial.__call__ = term_by_term
            try:
                before_values = scene.risk(points)
                before = per_call_ms(lambda s=scene, p=points: s.risk(p))
            finally:
                Polynomial.__call__ = original
            same = bool(np.array_equal(before_values, scene.risk(points)))
            print(f"{pathlib.Path(path).name[:28]:<28} {terms:>6} {count:>6} {before:>10.2f} {now:>8.2f} "
                  f"{before / now:>6.1f} {str(same):>5}")  # fmt: skip


if __name__ == "__main__":
    main()

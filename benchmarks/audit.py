"""The run audit (``planner.loop.metrics.audit_collisions``: the executed path's link probe points
against draws of every obstacle's parameters) against the evaluation it replaced, side by side in
one process: seconds per audit of a path, and whether the two agree.

    python benchmarks/audit.py [SCENE.usda ...] [--steps T] [--draws D]

Default scenes: the shipped ones. The path: T + 1 configurations from the scene's start, each
joint moved linearly by up to 0.5 rad (the audit's cost is the points in the obstacles' boxes
times the draws, not where the arm goes). Before: the (points, draws, 3 + k) grid of every point
with every draw through ``Polynomial.__call__``, term by term; now: ``Obstacle.evaluate``, the
spatial coefficient of each parameter monomial at every point, then one matrix product with the
draws' monomials. On a scan fit (``riskmppi fit``, hundreds of terms, pose uncertainty) the
audit took most of a short run's wall: 7.8 s of a 40-step plan's 18 s (cProfile).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def grid_audit(scene, robot, q: np.ndarray, draws: int, seed: int = 0, margin: float = 0.5) -> float:
    """The audit before: the same probe points and draws, every pair through the polynomial."""
    from planner.loop.metrics import near_obstacle, path_probe_points

    points = path_probe_points(robot, q)
    rng = np.random.default_rng(seed)
    union = np.zeros(draws, dtype=bool)
    for obstacle in scene.obstacles:
        local = near_obstacle(obstacle, points, margin)
        w = obstacle.sample_parameters(rng, draws)
        step = max(1, 2_000_000 // draws)
        for start in range(0, len(local), step):
            block = local[start : start + step]
            values = np.concatenate(
                [np.broadcast_to(block[:, None, :], (len(block), draws, 3)),
                 np.broadcast_to(w[None, :, :], (len(block), draws, w.shape[1]))],
                axis=-1,
            )  # fmt: skip
            union |= np.any(obstacle.polynomial(values) <= 0, axis=0)
    return float(union.mean())


def main() -> int:
    import scenes
    from planner.loop.metrics import audit_collisions
    from scenes.errors import SceneError
    from scenes.robots import load_scene_robot

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", default=sorted(str(p) for p in (ROOT / "scenes").glob("*.usda")))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--draws", type=int, default=200)
    args = parser.parse_args()
    print(f"path of {args.steps + 1} configurations, {args.draws} draws; seconds per audit (best of 3)\n")
    print("| scene | terms | probe points | before s | now s | ratio | frequency before / now |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- |")
    if args.steps < 1 or args.draws < 1:
        raise SystemExit(f"--steps {args.steps} --draws {args.draws}: expected positive counts")
    for path in args.scenes:
        try:
            scene = scenes.load(path)
            robot = load_scene_robot(scene)
        except (SceneError, OSError) as exc:
            raise SystemExit(f"{path}: {exc}") from None
        rng = np.random.default_rng(0)
        ramp = np.linspace(0.0, 1.0, args.steps + 1)[:, None] * rng.uniform(-0.5, 0.5, len(scene.start))
        q = robot.clip(np.asarray(scene.start) + ramp)
        ways = {
            "before": lambda scene=scene, robot=robot, q=q: grid_audit(scene, robot, q, args.draws),
            "now": lambda scene=scene, robot=robot, q=q: audit_collisions(scene, robot, q, draws=args.draws)[
                "collision_frequency"
            ],
        }
        times = {}
        for name, fn in ways.items():
            best, value = np.inf, None
            for _ in range(3):
                t0 = time.perf_counter()
                value = fn()
                best = min(best, time.perf_counter() - t0)
            times[name] = (best, value)
        points = audit_collisions(scene, robot, q, draws=1)["points"]
        terms = sum(len(o.polynomial.terms) for o in scene.obstacles)
        (b, fb), (n, fn_) = times["before"], times["now"]
        print(
            f"| {pathlib.Path(path).stem} | {terms} | {points} | {b:.3f} | {n:.3f} | {b / n:.1f} | {fb:.4f} / {fn_:.4f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

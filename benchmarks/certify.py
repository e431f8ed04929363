"""Certification benchmark on the paper's case: 15 predicted steps x 6 Panda link ellipsoids (90)
against the two uncertain hearts of ``franka_hearts`` (Delta = 0.3), two ways in one run:

(a) the paper's way: every check a fresh SOS program (exact composition with Polynomial algebra,
    a new cvxpy problem with constant coefficients), solved by SCS, same a-posteriori check;
(b) ours: ``planner.safety.certify.Certifier`` (falsify -> Bernstein bound -> parametrised SOS).

Prints time per ellipsoid-obstacle check, the share decided by each stage, verdict differences
and an independent soundness audit of (b)'s certificates (dense samples of every certified
ellipsoid: q >= 0 and P2 > 0).

    .venv/bin/python benchmarks/certify.py --device cpu [--baseline-checks 180] [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import pathlib
import time

import numpy as np

from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def panda_path(steps: int = 15, links: int = 6) -> tuple[np.ndarray, np.ndarray, str]:
    """Link ellipsoids along a joint-space line from the scene's start through the hearts' gap."""
    try:
        from planner.safety.link_ellipsoids import LinkEllipsoids
        from scenes.robots import load_robot

        robot = load_robot("panda")
        q0 = np.array([0, -0.785398, 0, -2.356194, 0, 1.570796, 0.785398])
        q1 = np.array([0, 0.35, 0, -1.75, 0, 2.1, 0.785398])
        qs = q0 + (q1 - q0) * np.linspace(0.0, 1.0, steps)[:, None]
        centres, axes = LinkEllipsoids(robot).nominal(qs)
        return (
            centres[:, -links:].reshape(-1, 3),
            axes[:, -links:].reshape(-1, 3, 3),
            "Panda FK (link_ellipsoids)",
        )
    except Exception as exc:  # the FK module is optional for this benchmark
        rng = np.random.default_rng(0)
        t = np.linspace(0, 1, steps * links)
        centres = np.stack([0.2 + 0.5 * t, 0.05 * np.sin(6 * t), 0.6 - 0.2 * t], axis=1)
        q = np.linalg.qr(rng.normal(size=(steps * links, 3, 3)))[0]
        radii = rng.uniform(0.05, 0.12, size=(steps * links, 3))
        return centres, q * radii[:, None, :], f"synthetic ellipsoids ({exc.__class__.__name__})"


def paper_way(obstacles, delta, centres, shapes, config, limit):
    """Fresh program per check; returns (certified (E, K), done (E, K), seconds per check, count,
    solver statuses {status: count})."""
    from planner.safety.sos import dense_coefficients, solve_fresh

    k_obs = len(obstacles)
    certified = np.zeros((len(centres), k_obs), bool)
    done = np.zeros((len(centres), k_obs), bool)
    start = time.perf_counter()
    count = 0
    statuses: dict[str, int] = {}
    for e in range(len(centres)):
        for k, ob in enumerate(obstacles):
            if count >= limit:
                break
            W = ob.world_to_local
            q = ob.safety_polynomial(delta)
            composed = q.substitute_affine(
                W[:3, :3] @ shapes[e], W[:3, :3] @ centres[e] + W[:3, 3], ("u", "v", "w")
            )
            coefs = dense_coefficients(*composed.to_arrays(), q.degree)
            result = solve_fresh(coefs, q.degree, config)
            key = (
                result.status
                if result.status != "optimal"
                else ("optimal, check passed" if result.certified else "optimal, check failed")
            )
            statuses[key] = statuses.get(key, 0) + 1
            centre_p2 = ob.mean_polynomial(ob.to_local(centres[e][None]))[0]
            certified[e, k] = result.certified and centre_p2 > 0
            done[e, k] = True
            count += 1
    return certified, done, (time.perf_counter() - start) / max(count, 1), count, statuses


def audit(certifier, result, centres, shapes, rng, samples: int = 3000) -> int:
    """Number of certified pairs with a dense sample violating q >= 0 or P2 > 0 (must be 0)."""
    bad = 0
    for e, k in zip(*np.nonzero(result.verdict == 1)):
        ob = certifier.obstacles[k]
        u = rng.normal(size=(samples, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        r = rng.uniform(size=(samples, 1)) ** (1 / 3)
        r[: samples // 3] = 1.0
        local = ob.to_local(centres[e] + (u * r) @ shapes[e].T)
        if ob.safety_polynomial(certifier.delta)(local).min() < 0 or ob.mean_polynomial(local).min() <= 0:
            bad += 1
    return bad


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs of (b) after warm-up")
    parser.add_argument(
        "--baseline-checks", type=int, default=180, help="checks run the paper's way (all 180 by default)"
    )
    args = parser.parse_args()

    import warp as wp

    wp.config.quiet = True
    import scenes
    from planner.device import resolve_device
    from planner.safety.certify import STAGE_NAMES, Certifier
    from planner.safety.sos import SosConfig

    device = resolve_device(args.device)
    scene = scenes.load(ROOT / "scenes" / "franka_hearts.usda")
    centres, shapes, source = panda_path()
    checks = len(centres) * len(scene.obstacles)

    t0 = time.perf_counter()
    certifier = Certifier(scene.obstacles, scene.delta, capacity=len(centres), device=device)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    certifier.certify(centres, shapes)  # warm-up: kernel compilation, SOS program canonicalisation
    warm = time.perf_counter() - t0
    runs = []
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        result = certifier.certify(centres, shapes)
        runs.append(time.perf_counter() - t0)
    ours = min(runs)

    baseline, done, per_check_a, count_a, statuses_a = paper_way(
        scene.obstacles, scene.delta, centres, shapes, SosConfig(), args.baseline_checks
    )
    ours_certified = result.verdict == 1
    differ = [(int(e), int(k)) for e, k in zip(*np.nonzero(done & (ours_certified != baseline)))]
    unsound = audit(certifier, result, centres, shapes, np.random.default_rng(0))

    print(
        f"franka_hearts, Delta = {scene.delta}, {len(centres)} ellipsoids ({source}) x "
        f"{len(scene.obstacles)} obstacles = {checks} checks, device {device}"
    )
    print(f"(b) build {build:.2f} s, warm-up run {warm:.2f} s (compiles), best of {len(runs)} runs")
    print()
    print("| way | checks timed | ms / check | total [s] |")
    print("| --- | ---: | ---: | ---: |")
    print(
        f"| (a) fresh cvxpy + SCS per check | {count_a} | {1e3 * per_check_a:.1f} | {per_check_a * checks:.2f} (extrapolated to {checks}) |"
    )
    print(f"| (b) hierarchy | {checks} | {1e3 * ours / checks:.3f} | {ours:.3f} |")
    print()
    print(f"speed-up (a)/(b) per check: {per_check_a / (ours / checks):.0f}x")
    shares = result.stage_shares()
    print("(b) share decided by stage: " + ", ".join(f"{k} {100 * v:.1f}%" for k, v in shares.items()))
    print("(b) seconds by stage: " + ", ".join(f"{k} {v:.3f}" for k, v in result.seconds.items()))
    print(
        f"(a) certified {int(baseline[done].sum())} of {int(done.sum())}; (b) certified "
        f"{int(ours_certified[done].sum())} of the same, {int(ours_certified.sum())} of {checks} overall"
    )
    print("(a) solver outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(statuses_a.items())))
    print(f"verdicts that differ on the checks run both ways: {len(differ)}")
    for e, k in differ:
        way = "(b) certified, (a) not" if ours_certified[e, k] else "(a) certified, (b) not"
        print(
            f"    ellipsoid {e} (step {e // 6}, link {e % 6}) vs {certifier.names[k]}: {way}; "
            f"(b) stage {STAGE_NAMES[result.stage[e, k]]}, margin {result.margin[e, k]:.4g}"
        )
    print(f"unsound (b) verdicts found by dense sampling of every certified ellipsoid: {unsound}")
    return 0 if unsound == 0 and math.isfinite(ours) else 1


if __name__ == "__main__":
    exit_with_user_errors(main)

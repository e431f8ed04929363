"""Milliseconds per MPPI iteration of the robot kernels: FK, link ellipsoids, contact-force cost.

    python benchmarks/warp_kernels.py [--device cpu|cuda] [--scene SCENE] [--samples 1000] [--horizon 15]
                                 [--contact-samples N] [--repeat 5] [--mesh-resolution 24] [--graph]

One "iteration" evaluates all N x H predicted states once. The scene gives the robot, its start and
the obstacles (risk-contour meshes at the scene's Delta, as the planner would use them); states are
the start plus N(0, 0.3^2) rad noise so that some of them touch. ``--contact-samples`` runs the
contact cost with fewer samples (it is the slow stage on a CPU); the table says which N each row
used. Kernel compilation and Newton model building are excluded (reported separately). With
``--graph`` (CUDA) each stage is also timed as a captured CUDA graph replay.
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import time

import numpy as np

from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _graph_time(function, repeat: int, device: str) -> float:
    import warp as wp

    with wp.ScopedCapture(device) as capture:
        function()
    from planner.timing import best_time_ms

    return best_time_ms(lambda: wp.capture_launch(capture.graph), repeat, device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--contact-samples", type=int, default=None)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--mesh-resolution",
        type=int,
        default=None,
        help="risk-contour marching-cubes cells (default: scenes.meshing.CONTACT_MESH_RESOLUTION, the planner's)",
    )
    parser.add_argument("--graph", action="store_true", help="also time CUDA graph replays")
    args = parser.parse_args()

    import warp as wp

    import scenes
    from planner.costs.contact import ContactForceCost
    from planner.device import resolve_device
    from planner.safety.link_ellipsoids import LinkEllipsoids, inflation_scale
    from planner.timing import best_time_ms
    from scenes.meshing import CONTACT_MESH_RESOLUTION, risk_contour_mesh
    from scenes.robots import load_scene_robot

    device = resolve_device(args.device)
    resolution = args.mesh_resolution or CONTACT_MESH_RESOLUTION
    scene = scenes.load(args.scene)
    robot = load_scene_robot(scene)
    N, H = args.samples, args.horizon
    Nc = args.contact_samples or N
    rng = np.random.default_rng(0)
    q_np = (scene.start + rng.normal(0.0, 0.3, size=(N, H, robot.nq))).astype(np.float32)
    q = wp.array(q_np, dtype=wp.float32, device=device)
    q_contact = wp.array(q_np[:Nc], dtype=wp.float32, device=device)
    std = wp.full((N, H, robot.nq), 0.02, dtype=wp.float32, device=device)
    meshes = [
        m for m in (risk_contour_mesh(ob, scene.delta, resolution) for ob in scene.obstacles) if len(m[1])
    ]

    start = time.perf_counter()
    ellipsoids = LinkEllipsoids(robot, (N, H), device)
    fk = ellipsoids.kinematics
    scale = inflation_scale(0.01, robot.nq)
    fk.forward(q)
    ellipsoids.pose(q, joint_std=std, scale=scale)
    setup_kernels = time.perf_counter() - start
    start = time.perf_counter()
    cost = ContactForceCost(robot, meshes, Nc, H, device)
    cost.evaluate(q_contact)
    wp.synchronize_device(device)
    setup_contact = time.perf_counter() - start

    stages = [
        ("forward kinematics", N, lambda: fk.forward(q)),
        ("link ellipsoids (posed + inflated)", N, lambda: ellipsoids.pose(q, joint_std=std, scale=scale)),
        ("contact-force cost (Newton)", Nc, lambda: cost.evaluate(q_contact)),
    ]
    rows = []
    for name, n, function in stages:
        ms = best_time_ms(function, args.repeat, device)
        graph_ms = _graph_time(function, args.repeat, device) if args.graph and device != "cpu" else None
        rows.append((name, n, ms, graph_ms))
    contacts = cost.contact_count()

    hardware = (
        wp.get_device(device).name if device != "cpu" else f"{platform.processor() or 'CPU'} (Warp cpu)"
    )
    print(
        f"robot {robot.name}, scene {pathlib.Path(args.scene).name}, {len(meshes)} obstacle meshes "
        f"({sum(len(f) for _, f in meshes)} triangles), H = {H}, device {device}: {hardware}"
    )
    print(
        f"setup: kernels + ellipsoid tables {setup_kernels:.1f} s, Newton contact model {setup_contact:.1f} s "
        f"(includes first compile); {contacts} contacts in the last contact evaluation"
        f"{' (buffer overflowed)' if cost.overflowed() else ''}"
    )
    print()
    header = "| stage | N | states | ms / iteration |" + (" graph ms |" if args.graph else "")
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))
    total = 0.0
    for name, n, ms, graph_ms in rows:
        scaled = ms * N / n
        total += scaled
        extra = f" {graph_ms:.2f} |" if args.graph else ""
        print(f"| {name} | {n} | {n * H} | {ms:.2f} |{extra}")
    print()
    print(
        f"total for N = {N}, H = {H} (contact cost scaled linearly from N = {Nc}): {total:.1f} ms / iteration"
    )


if __name__ == "__main__":
    exit_with_user_errors(main)

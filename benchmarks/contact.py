"""Variants of the Newton contact-force cost: where the time goes and what each variant changes.

    python benchmarks/contact.py [--device cuda] [--scene SCENE] [--samples 1000] [--horizon 15]
                                 [--variants 64:convex_hull,32:convex_hull,...] [--spread 0.3]
                                 [--repeat 5]

A variant is ``RESOLUTION:LINK_SHAPE[+sdf][+noreduce]``: the risk-contour meshes at that
marching-cubes resolution, the links collided as ``convex_hull`` | ``mesh`` | ``sphere``,
``ellipsoid`` (the gate's one-step inflated link ellipsoids + 1.5 cm, as the planner's contact
term uses them), ``+sdf`` attaches Newton SDFs to the obstacle meshes (CUDA), ``+noreduce`` turns Newton's
contact reduction off, ``+nointerior`` drops the interior-point term. For each variant: the
triangles, the build time, the best of ``--repeat`` times per stage of one evaluation of all
N x H states (``ContactForceCost.stages``: pose, collide, forces, interior; each synchronised),
the whole evaluation, the contacts found, and agreement with the first variant (the reference):
the share of states both call touching / both call free, and the relative difference of the
total force.

States: the scene's start + N(0, spread^2) rad (the default 0.3 makes many of them touch; 0.05
is closer to what MPPI samples near a collision-free plan).
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import time

import numpy as np

from planner.errors import InputError, exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]

DEFAULT_VARIANTS = (
    "64:convex_hull,32:convex_hull,24:convex_hull,24:ellipsoid,64:sphere,32:sphere,"
    "32:convex_hull+noreduce,32:mesh+sdf,32:convex_hull+nointerior"
)


def _parse(variant: str) -> dict:
    resolution, _, rest = variant.partition(":")
    parts = rest.split("+")
    options = {p for p in parts[1:] if p}
    unknown = options - {"sdf", "noreduce", "nointerior"}
    if unknown or not resolution.isdigit():
        raise InputError(
            f"--variants {variant!r}: expected RESOLUTION:LINK_SHAPE[+sdf][+noreduce][+nointerior]"
        )
    return {
        "resolution": int(resolution),
        "link_shape": parts[0] or "convex_hull",
        "obstacle_sdf": "sdf" in options,
        "reduce_contacts": "noreduce" not in options,
        "interior_points_per_link": 0 if "nointerior" in options else 24,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--variants", default=DEFAULT_VARIANTS)
    parser.add_argument(
        "--spread", type=float, default=0.3, help="std of the joint noise of the states [rad]"
    )
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()

    import warp as wp

    import scenes
    from planner.costs.contact import ContactForceCost
    from planner.device import resolve_device
    from planner.timing import best_time_ms
    from scenes.meshing import risk_contour_mesh
    from scenes.robots import load_scene_robot

    device = resolve_device(args.device)
    scene = scenes.load(args.scene)
    robot = load_scene_robot(scene)
    N, H = args.samples, args.horizon
    rng = np.random.default_rng(0)
    q_np = (scene.start + rng.normal(0.0, args.spread, size=(N, H, robot.nq))).astype(np.float32)
    q = wp.array(q_np, dtype=wp.float32, device=device)
    hardware = (
        wp.get_device(device).name if device != "cpu" else f"{platform.processor() or 'CPU'} (Warp cpu)"
    )
    print(
        f"robot {robot.name}, scene {pathlib.Path(args.scene).name}, N = {N}, H = {H} ({N * H} states, "
        f"spread {args.spread} rad), device {device}: {hardware}"
    )
    print()
    print(
        "| variant | triangles | build s | pose | collide | forces | interior | total ms | contacts "
        "| touching | agree | force rel. diff |"
    )
    print("|" + " --- |" * 12, flush=True)
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig
    from planner.safety.gate import MotionUncertainty, risk_budget

    loop_cfg = ClosedLoopConfig()
    budget = risk_budget(scene.delta, scene.max_planning_cycles or loop_cfg.run.max_steps)
    gate_ellipsoids = ClosedLoop.contact_ellipsoids(
        robot, loop_cfg, budget, MotionUncertainty.from_text(scene.motion_noise)
    )
    mesh_cache: dict[int, list] = {}
    reference = None
    for variant in args.variants.split(","):
        options = _parse(variant)
        resolution = options.pop("resolution")
        if resolution not in mesh_cache:
            mesh_cache[resolution] = [
                m
                for m in (risk_contour_mesh(ob, scene.delta, resolution) for ob in scene.obstacles)
                if len(m[1])
            ]
        meshes = mesh_cache[resolution]
        if options["link_shape"] == "ellipsoid":
            options["link_ellipsoids"] = gate_ellipsoids
        start = time.perf_counter()
        try:
            cost = ContactForceCost(robot, meshes, N, H, device, **options)
            cost.evaluate(q)
            wp.synchronize_device(device)
        except Exception as exc:  # a variant Newton refuses is reported, the others still run
            print(f"| {variant} | {sum(len(f) for _, f in meshes)} | failed: {type(exc).__name__}: {exc} |")
            continue
        build = time.perf_counter() - start
        stage_ms = {name: best_time_ms(fn, args.repeat, device) for name, fn in cost.stages(q)}
        total = best_time_ms(lambda c=cost: c.evaluate(q), args.repeat, device)
        force = cost.force.numpy().astype(np.float64)
        touching = force > 0
        if reference is None:
            reference = (touching, force)
        agree = float(np.mean(touching == reference[0]))
        rel = abs(force.sum() - reference[1].sum()) / max(reference[1].sum(), 1e-12)
        cells = " | ".join(
            f"{stage_ms[s]:.2f}" if s in stage_ms else "-" for s in ("pose", "collide", "forces", "interior")
        )
        print(
            f"| {variant} | {sum(len(f) for _, f in meshes)} | {build:.1f} | {cells} | {total:.2f} | "
            f"{cost.contact_count()}{' (overflow)' if cost.overflowed() else ''} | {touching.mean():.3f} | "
            f"{agree:.3f} | {rel:.3f} |",
            flush=True,
        )
        del cost  # free its buffers before the next variant is built


if __name__ == "__main__":
    exit_with_user_errors(main)

"""What viewing costs the planner: closed-loop ms per step with the viewer off, on (throttled) and
on at every step, plus the cost of one drawn frame and of re-meshing the Delta contours.

    .venv/bin/python benchmarks/viewer.py [--device cpu|cuda] [--scene S] [--samples N] [--steps T]

No browser needs to be connected: viser queues the messages either way (a connected browser adds
the websocket send on viser's own thread).
"""

from __future__ import annotations

import argparse
import pathlib
import socket
import time

from planner.errors import exit_with_user_errors

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _loop(scene, args, device):
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, GateConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig

    config = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=args.samples, horizon=args.horizon), gate=GateConfig(enabled=False),
        run=RunConfig(max_steps=args.steps, audit_draws=1),
    )  # fmt: skip
    return ClosedLoop(scene, config, device=device)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "franka_hearts.usda"))
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--steps", type=int, default=30)
    args = parser.parse_args()

    import scenes
    from planner.device import resolve_device
    from planner.viewer.feeds import attach_live_viewer
    from planner.viewer.server import ViewerConfig

    device = resolve_device(args.device)
    scene = scenes.load(args.scene)
    rows = []
    for label, rate in (("off", None), ("on, 10 Hz", 10.0), ("on, every step", 1e9)):
        loop = _loop(scene, args, device)
        viewer, callback_s = None, []
        if rate is not None:
            viewer = attach_live_viewer(loop, ViewerConfig(port=_free_port(), max_rate_hz=rate))
            inner = loop.progress

            def timed(step, info, inner=inner, sink=callback_s):
                t0 = time.perf_counter()
                inner(step, info)
                sink.append(time.perf_counter() - t0)

            loop.progress = timed
        loop.run(max_steps=3)  # warm-up: kernels compiled, buffers touched
        callback_s.clear()
        if viewer is not None:
            viewer.flush()
        drawn_before = viewer._drawn if viewer is not None else 0
        start = time.perf_counter()
        result = loop.run()
        wall = time.perf_counter() - start
        steps = len(result.arrays["u"])
        callback_ms = 1000.0 * sum(callback_s) / max(steps, 1) if rate is not None else 0.0
        drawn = 0
        if viewer is not None:
            viewer.flush()
            drawn = viewer._drawn - drawn_before
        rows.append((label, steps, 1000.0 * wall / max(steps, 1), callback_ms, drawn))
        if viewer is not None:
            if rate > 100:
                info = viewer._last_info
                t0 = time.perf_counter()
                for _ in range(20):
                    viewer._draw(info)
                draw_ms = 1000.0 * (time.perf_counter() - t0) / 20
                t0 = time.perf_counter()
                viewer._mesh_contours(0.5 * viewer.drawing.contour_delta)
                mesh_ms = 1000.0 * (time.perf_counter() - t0)
            viewer.close()

    print(
        f"viewer overhead: {pathlib.Path(args.scene).name}, N={args.samples}, H={args.horizon}, device {device}"
    )
    print(f"{'viewer':<16} {'steps':>6} {'ms/step':>9} {'in callback ms/step':>20} {'frames drawn':>13}")
    for label, steps, ms, cb, drawn in rows:
        print(f"{label:<16} {steps:>6} {ms:>9.1f} {cb:>20.2f} {drawn:>13}")
    print(f"one frame drawn on the viewer's thread (robot, rollouts, ellipsoids, panel): {draw_ms:.1f} ms")
    print(f"re-meshing every Delta contour (GUI thread): {mesh_ms:.0f} ms")


if __name__ == "__main__":
    exit_with_user_errors(main)

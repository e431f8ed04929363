"""``riskmppi view RUN``: replay a run record (RUN.npz + RUN.json) in the browser.

Serves a viser page on 127.0.0.1 (``--host`` to change; other machines can then reach it) and
prints its URL; Ctrl+C stops it. The scene is the one the record names (as written, else relative
to the record's folder) unless ``--scene`` is given. A missing, corrupt or inconsistent record is
refused with one error line. ``--exit-after S`` stops serving after S seconds (scripts, CI).
"""

from __future__ import annotations

import sys
import time

from planner.errors import InputError

HELP = "replay a run record (RUN.npz / RUN.json) in the browser (viser)"


def add_arguments(parser) -> None:
    parser.add_argument("run", metavar="RUN", help="run record written by `riskmppi plan --out RUN`")
    from planner.viewer.arguments import add_server_arguments

    add_server_arguments(parser)
    parser.add_argument("--scene", default=None, metavar="SCENE", help="scene file (default: the record's)")
    parser.add_argument(
        "--geometry", default="visual", help="robot meshes: visual | collision (default visual)"
    )
    parser.add_argument(
        "--light", action="store_true", help="no shadows or environment map (browsers without a GPU)"
    )
    parser.add_argument(
        "--exit-after", type=float, default=None, metavar="S", help="stop serving after S seconds"
    )


def run(args) -> int:
    from planner.viewer.feeds import open_replay
    from planner.viewer.server import ViewerConfig

    if not 0 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: expected a TCP port in 0..65535")
    if args.geometry not in ("visual", "collision"):
        raise InputError(f"--geometry {args.geometry!r}: expected visual or collision")
    if args.exit_after is not None and not args.exit_after >= 0:
        raise InputError(f"--exit-after {args.exit_after}: expected seconds >= 0")
    viewer = open_replay(
        args.run,
        ViewerConfig(host=args.host, port=args.port, geometry=args.geometry, light_rendering=args.light),
        scene=args.scene,
    )
    print(f"viewer: {viewer.url}  (Ctrl+C to stop)", flush=True)
    deadline = None if args.exit_after is None else time.monotonic() + args.exit_after
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
    finally:
        viewer.close()
    return 0

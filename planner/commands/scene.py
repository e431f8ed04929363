"""``riskmppi scene SCENE``: a readable summary of a scene file."""

from __future__ import annotations

HELP = "print a readable summary of a scene (robot, start, goal, Delta, obstacles)"


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene file (.usda / .usd)")


def run(args) -> int:
    import scenes

    print(scenes.load(args.scene).summary())
    return 0

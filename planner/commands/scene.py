"""``riskmppi scene SCENE``: a readable summary of a scene file."""

from __future__ import annotations

HELP = "print a readable summary of a scene (robot, start, goal, Delta, obstacles)"


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene file (.usda / .usd)")


def run(args) -> int:
    import scenes

    scene = scenes.load(args.scene)
    print(scene.summary())
    if any(2 * o.mean_polynomial.degree > 14 for o in scene.obstacles):  # else no need to load the certifier
        from planner.safety.certify import beyond_the_stages

        for line in beyond_the_stages(scene.obstacles):
            print(f"PROBLEM: {line}")
    return 0

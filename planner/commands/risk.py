"""``riskmppi risk SCENE X,Y,Z [...]``: Cantelli risk bound of world points, per obstacle.

With ``--json`` it prints exactly one object::

    {"delta": D, "obstacles": [prim paths], "points": [[x, y, z], ...],
     "risk": [[bound per obstacle] per point], "max_risk": [largest bound per point],
     "safe": [bool per point]}

A scene without obstacles has risk 0 everywhere (``max_risk`` 0, every point safe), as
``riskmppi certify`` certifies every ellipsoid of it.
"""

from __future__ import annotations

import json
import math

from planner.errors import InputError

HELP = "risk bound (Cantelli) of world points against each obstacle of a scene"


def parse_point(text: str) -> list[float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise InputError(f"point {text!r}: expected X,Y,Z (three comma-separated numbers)")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"point {text!r}: expected X,Y,Z (three comma-separated numbers)") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"point {text!r}: coordinates must be finite")
    return values


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene file (.usda / .usd)")
    parser.add_argument("points", nargs="+", metavar="X,Y,Z", help="world points [m]")
    parser.add_argument("--risk", type=float, default=None, metavar="D", help="Delta (default: the scene's)")
    parser.add_argument("--device", default="cpu", help="Warp device: cpu or cuda (default cpu)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    import numpy as np

    import scenes
    from kernels.risk_field import RiskField, risk_polynomials
    from planner.commands import delta_argument
    from planner.device import resolve_device
    from scenes.obstacle import COEFFICIENT_RELATIVE_ERROR

    points = np.array([parse_point(p) for p in args.points], dtype=np.float64)
    scene = scenes.load(args.scene)
    delta = delta_argument(scene, args.risk)
    device = resolve_device(args.device)
    names = [ob.name for ob in scene.obstacles]
    if scene.obstacles:
        field = RiskField(
            [risk_polynomials(ob) for ob in scene.obstacles],
            np.array([ob.world_to_local for ob in scene.obstacles]).reshape(-1, 4, 4),
            capacity=len(points),
            device=device,
            eps=COEFFICIENT_RELATIVE_ERROR,  # never below the exact moments' bound
        )
        out = field.evaluate(points, delta)
    else:  # nothing to collide with: risk 0, every point safe (certify agrees)
        out = {"risk": np.zeros((len(points), 0)), "safe": np.ones(len(points), dtype=bool)}
    worst = np.max(out["risk"], axis=1, initial=0.0)
    if args.json:
        print(
            json.dumps(
                {
                    "delta": delta,
                    "obstacles": names,
                    "points": points.tolist(),
                    "risk": out["risk"].tolist(),
                    "max_risk": worst.tolist(),
                    "safe": [bool(s) for s in out["safe"]],
                }
            )
        )
        return 0
    print(
        f"Delta = {delta:g}   (risk = Cantelli bound on the collision probability, 1 inside the mean obstacle)"
    )
    if not names:
        print("the scene has no obstacles: risk 0 at every point")
    columns = "".join(n.rsplit("/", 1)[-1][:14].rjust(15) for n in names)
    print("point (world, m)".ljust(28) + columns + "max".rjust(15) + "   safe")
    for p, r, m, s in zip(points, out["risk"], worst, out["safe"]):
        label = "({:.3f}, {:.3f}, {:.3f})".format(*p).ljust(28)
        print(label + "".join(f"{v:15.4g}" for v in r) + f"{m:15.4g}" + ("   yes" if s else "   NO"))
    return 0

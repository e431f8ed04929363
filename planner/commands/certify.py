"""``riskmppi certify SCENE --ellipsoid CX,CY,CZ,RX,RY,RZ [...] [--risk D] [--swept ...] [--json]``.

Ellipsoids are world-frame and axis-aligned (centre [m], semi-axes [m]). ``--swept`` gives, per
ellipsoid and in the same order, the end pose CX,CY,CZ,RX,RY,RZ of a linear motion; the tube
between the two poses is certified instead of the pose. With ``--json`` it prints exactly one
object::

    {"delta": D, "seconds": total,
     "ellipsoids": [{"center": [...], "radii": [...], "certified": bool,
                     "obstacles": [{"name": path, "verdict": "certified|unsafe|undecided",
                                    "stage": "falsify|bound|sos", "margin": m}]}]}

(swept entries also carry "end_center" and "end_radii"). What "certified" means is the paper's
guarantee, per point: every point of the set lies in the Delta risk contour, so each point's
collision probability is <= Delta. It is not a bound on the chance that the set as a whole meets
the obstacle: where the obstacle's position is uncertain (a ball sliding along a rod), a long
ellipsoid whose every point is rarely hit can be hit somewhere in every draw. The closed loop's
``audit`` measures the whole robot's collision frequency along a run. ``margin`` is in q units: the proved
lower bound of q = P2^2 - (1 - D) P1 over the set when certified, the minimum of q found when
unsafe (null when not finite); its scale is the obstacle polynomial's, so it compares the
obstacles of one scene poorly. ``sampled_max_risk`` is readable instead: the largest Cantelli
risk bound at the audit's 47 probe points of the ellipsoid (``ellipsoid_probe_points``: its
centre, axis ends, surface and half-size surface; at 9 poses along a tube), to set against D. A sample, not a bound: the verdict is the proof. A scene without obstacles certifies every ellipsoid (nothing to
collide with; ``obstacles`` is empty), as ``riskmppi risk`` gives it risk 0 everywhere.
"""

from __future__ import annotations

import json
import math
import sys

from planner.errors import InputError

HELP = "certify ellipsoids against a scene's uncertain obstacles (falsify, bound, SOS)"


def parse_ellipsoid(text: str, what: str = "--ellipsoid") -> tuple[list[float], list[float]]:
    """'CX,CY,CZ,RX,RY,RZ' -> (centre, radii); radii must be finite and positive."""
    parts = text.split(",")
    expected = f"{what} {text!r}: expected CX,CY,CZ,RX,RY,RZ (six comma-separated numbers)"
    if len(parts) != 6:
        raise InputError(expected)
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(expected) from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{what} {text!r}: values must be finite (no nan/inf)")
    if any(r <= 0 for r in values[3:]):
        raise InputError(f"{what} {text!r}: semi-axes RX,RY,RZ must be positive")
    return values[:3], values[3:]


def add_arguments(parser) -> None:
    parser.add_argument("scene", help="scene file (.usda / .usd)")
    parser.add_argument(
        "--ellipsoid",
        action="append",
        required=True,
        metavar="CX,CY,CZ,RX,RY,RZ",
        help="world-frame axis-aligned ellipsoid: centre and semi-axes [m] (repeatable)",
    )
    parser.add_argument(
        "--swept",
        action="append",
        default=None,
        metavar="CX,CY,CZ,RX,RY,RZ",
        help="end pose of each --ellipsoid (same order): certify the tube swept between them",
    )
    parser.add_argument("--risk", type=float, default=None, metavar="D", help="Delta (default: the scene's)")
    parser.add_argument(
        "--solver", default="SCS", choices=["SCS", "CLARABEL"], help="SOS solver (default SCS)"
    )
    parser.add_argument("--device", default="cpu", help="Warp device: cpu or cuda (default cpu)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def run(args) -> int:
    import time

    import numpy as np

    import scenes
    from planner.commands import delta_argument
    from planner.device import resolve_device
    from planner.safety.certify import STAGE_NAMES, VERDICT_NAMES, ellipsoid_shapes

    start = [parse_ellipsoid(t) for t in args.ellipsoid]
    end = None
    if args.swept is not None:
        if len(args.swept) != len(start):
            raise InputError(
                f"--swept: got {len(args.swept)} end poses for {len(start)} --ellipsoid (one each expected)"
            )
        end = [parse_ellipsoid(t, "--swept") for t in args.swept]
    scene = scenes.load(args.scene)
    delta = delta_argument(scene, args.risk)
    device = resolve_device(args.device)
    t0 = time.perf_counter()
    centres = np.array([c for c, _ in start])
    radii = np.array([r for _, r in start])
    if not scene.obstacles:  # nothing to collide with (the gate's adapter agrees)
        result = None
    elif end is None:
        result = _certifier(scene, delta, len(start), device, args.solver).certify(
            centres, ellipsoid_shapes(radii)
        )
    else:
        result = _certifier(scene, delta, len(start), device, args.solver).certify_swept(
            centres,
            ellipsoid_shapes(radii),
            np.array([c for c, _ in end]),
            ellipsoid_shapes(np.array([r for _, r in end])),
        )
    seconds = time.perf_counter() - t0
    probes = [_probe_points(start[e], None if end is None else end[e]) for e in range(len(start))]
    entries = []
    for e, (centre, r) in enumerate(start):
        entry = {"center": centre, "radii": r, "certified": result is None or bool(result.certified[e])}
        if end is not None:
            entry["end_center"], entry["end_radii"] = end[e]
        entry["obstacles"] = [
            {
                "name": name,
                "verdict": VERDICT_NAMES[int(result.verdict[e, k])],
                "stage": STAGE_NAMES[int(result.stage[e, k])],
                "margin": _finite(result.margin[e, k]),
                "sampled_max_risk": float(scene.obstacles[k].risk(probes[e]).max()),
            }
            for k, name in enumerate([] if result is None else result.obstacle_names)
        ]
        entries.append(entry)
    from planner.safety.certify import beyond_the_stages

    for line in beyond_the_stages(scene.obstacles):
        print(f"warning: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps({"delta": delta, "seconds": seconds, "ellipsoids": entries}))
        return 0
    kind = "swept tube" if end is not None else "ellipsoid"
    print(f"Delta = {delta:g}, {len(entries)} {kind}(s), {seconds:.3f} s")
    print("(certified: each point of the set has collision probability <= Delta; the set as a whole may meet an "
          "obstacle of uncertain position more often)")  # fmt: skip
    if result is None:
        print("the scene has no obstacles: every ellipsoid is certified")
    for entry in entries:
        c, r = entry["center"], entry["radii"]
        head = f"centre ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) radii ({r[0]:.4g}, {r[1]:.4g}, {r[2]:.4g})"
        if "end_center" in entry:  # a tube: say where it ends, not only where it starts
            c, r = entry["end_center"], entry["end_radii"]
            head += (
                f" to centre ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) radii ({r[0]:.4g}, {r[1]:.4g}, {r[2]:.4g})"
            )
        print(f"{head}: {'CERTIFIED' if entry['certified'] else 'not certified'}")
        for ob in entry["obstacles"]:
            m = "n/a" if ob["margin"] is None else f"{ob['margin']:.4g}"
            print(
                f"    {ob['name']}: {ob['verdict']} ({ob['stage']}, q margin {m}; "
                f"largest sampled risk {ob['sampled_max_risk']:.3g} against Delta {delta:g})"
            )
    return 0


def _probe_points(start, end=None):
    """(P, 3) world points of an ellipsoid (centre, radii) or of the tube to ``end``: the audit's
    probe points of the unit ball (``ellipsoid_probe_points``), at 9 poses along a tube."""
    import numpy as np

    from planner.loop.metrics import ellipsoid_probe_points

    unit = ellipsoid_probe_points()
    poses = [start] if end is None else [
        [(1 - s) * np.asarray(a) + s * np.asarray(b) for a, b in zip(start, end)] for s in np.linspace(0, 1, 9)
    ]  # fmt: skip
    return np.concatenate([np.asarray(c) + unit * np.asarray(r) for c, r in poses])


def _certifier(scene, delta: float, count: int, device: str, solver: str):
    from planner.safety.certify import Certifier, CertifyConfig
    from planner.safety.sos import SosConfig

    return Certifier(
        scene.obstacles,
        delta,
        capacity=max(1, count),
        device=device,
        config=CertifyConfig(sos=SosConfig(solver=solver)),
    )

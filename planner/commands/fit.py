"""``riskmppi fit SCAN --out SCENE.usda``: uncertain polynomial obstacles from a scanned mesh.

Reads a mesh or point cloud (OBJ, PLY, STL, GLB/GLTF, OFF, a text cloud, or USD Mesh and Points
prims; every object of the file), fits
o(p) of degree D whose mean sublevel set provably contains the scanned surface (scenes/fitting.py), and writes a
scene with one obstacle prim per part (the scan's Mesh, the polynomial, pose parameters a, b, c
and a level parameter l); with ``--into`` the obstacles are added to an existing scene.

With ``--json`` it prints exactly one object::

    {"scene": path written, "obstacles": [prim paths], "scan", "vertices", "faces", "closed",
     "degree", "pose_std_m", "pieces", "piece_gap_m", "stray_points", "split",
     "tried": [{"parts", "hausdorff_m", "piece"}],
     "parts": [{"name", "piece", "method", "degree", "certified_margin", "margin_proven_on", "inside_on", "margin_m",
                "level_std", "hausdorff_m", "mean_distance_m", "volume_m3", "volume_ratio",
                "bounded_in_box", "bounded_far", "bounds_widened_to_contour", "contour_box_m",
                "flat_slab_m", "seconds",
                "compared": {method: {...}}, ...}],
     "unbounded_parts": [prim paths], "warnings": [lines], "seconds", "goal_problem", "start_problem"}

(infinite distances are written as null). ``pieces``: how many connected pieces the scan fell
into (``scenes.scan.scan_pieces``: a mesh's face components, a point cloud's clusters more than
``piece_gap_m`` apart; null for a mesh), each fitted on its own; ``piece`` numbers them in
``tried`` and ``parts``. ``split``: some piece was split further by k-means (one polynomial was not
tight), ``tried`` the splits tried per piece. ``stray_points``: points of tiny clusters dropped.
``unbounded_parts``: parts whose mean obstacle reaches the edge of its box (``bounded_in_box``
false) or has a component far from the scan (``bounded_far`` false); conservative, but it blocks
free space. ``warnings``: one line for each such part, for stray points, and for a scan kept
whole despite its gaps; they are also printed on stderr, with ``--json`` too. ``bounds_widened_to_contour``: the part's
``riskmppi:bounds`` (the box its fit was measured in) were grown to hold the scene's Delta contour
(``scenes.meshing.widen_bounds_to_contour``), which the contact and display meshes stop at.
``contour_box_m``: the world box [min, max] of the part's Delta contour, the set it makes unsafe
(the Hausdorff distance and margin describe the mean obstacle alone; under the pose uncertainty
the contour reaches further), null where empty; a contour the widened bounds still cut is
warned about. ``flat_slab_m``: the half-thickness of the slab a flat piece was fitted as (0: not
flat). ``goal_problem`` is null, or the line ``riskmppi plan``
would refuse the written scene with because its goal lies inside an obstacle's Delta contour
(the scan sits on the goal: move the goal, or the scan); ``start_problem`` null, or why the arm at
the scene's start reaches into a fitted obstacle's Delta contour (risk above Delta at its link
ellipsoids' probe points: ``plan`` could not certify the start). That is a quick screen, not
``plan``'s check: ``plan`` certifies the start's hold ellipsoids (the links swollen by the motion
noise) by SOS, which a start close to a fitted obstacle can fail although its links are outside
the contour; a start nearer than ``START_CLEARANCE`` to a fitted contour is warned about too.
Both are also ``warnings``.
"""

from __future__ import annotations

import json
import math
import re
import sys

from planner.errors import InputError

HELP = "fit uncertain polynomial obstacles to a scanned mesh or point cloud and write a scene"

#: The scene a fit is written into without --into: the Panda in its ready pose, Delta = 0.1.
DEFAULT_GOAL = (0.5, 0.2, 0.35)


def add_arguments(parser) -> None:
    parser.add_argument(
        "scan",
        help="mesh or point cloud: .obj .ply .stl .glb .gltf .off, a text cloud .xyz .txt .pts .csv "
        "(x y z per line), or .usd/.usda/.usdc (its Mesh and Points prims)"
    )
    parser.add_argument("--out", required=True, metavar="SCENE.usda", help="scene file to write")
    parser.add_argument("--into", default=None, metavar="SCENE.usda", help="add the obstacles to this scene")
    parser.add_argument(
        "--degree", type=int, default=4, metavar="D", help="polynomial degree, 2..8 (default 4)"
    )
    parser.add_argument(
        "--pose-std", type=float, default=0.01, metavar="S", help="scan pose std per axis [m] (default 0.01)"
    )
    parser.add_argument("--name", default="Scan", help="obstacle prim name (parts: NAME_1, NAME_2, ...)")
    parser.add_argument(
        "--method",
        default="auto",
        choices=("auto", "gradient-one", "christoffel", "box"),
        help="fit (default auto: all three, keep the best)",
    )
    parser.add_argument(
        "--max-parts",
        type=int,
        default=4,
        metavar="K",
        help="split each connected piece into at most K obstacles (default 4; 1: never)",
    )
    parser.add_argument(
        "--piece-gap",
        type=float,
        default=None,
        metavar="M",
        help="point clouds: points closer than M [m] always share a piece, and pieces are at least M apart "
        "(linked through voxels of side M: points up to 2 sqrt(3) M apart may share one); each piece is "
        "fitted on its own (default: 6 times the median point spacing; inf: the scan is one piece, meshes too)",
    )
    parser.add_argument(
        "--units", default="m", choices=("m", "cm", "mm"), help="length unit of the scan file (default m)"
    )
    parser.add_argument(
        "--scale",
        type=float,
        default=1.0,
        metavar="S",
        help="size factor after --units (a graphics mesh in no unit, sized for the scene; default 1)",
    )
    parser.add_argument(
        "--up",
        default="z",
        choices=("z", "y"),
        help="the scan file's up axis (default z; y: glTF and most graphics tools), turned to z up",
    )
    parser.add_argument(
        "--drop-plane",
        action="store_true",
        help="point clouds: remove the plane most points lie on (the table or floor under the objects) before fitting",
    )
    parser.add_argument(
        "--translate",
        default=None,
        metavar="DX,DY,DZ",
        help="world offset [m] added to the scan (after --units, --scale, --up): place a scan made in its own frame",
    )
    parser.add_argument(
        "--drop-nan",
        action="store_true",
        help="a point cloud's points that are not finite (a depth camera's holes) are dropped, with a "
        "warning, instead of refusing the file",
    )
    parser.add_argument("--json", action="store_true", help="print the fit report as one JSON object")


def _finite(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def _offset(text: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise InputError(
            f"--translate {text!r}: expected DX,DY,DZ (three finite comma-separated numbers [m])"
        )
    return values


def _placement_warnings(scan, args) -> list[str]:
    """Lines about a scan that reads but looks misplaced: smaller than a centimetre (a file in
    metres read with --units mm?), or far from the robot's base at the world origin; and the
    non-finite points --drop-nan dropped."""
    import numpy as np

    lines = []
    if scan.dropped:
        lines.append(f"{scan.path}: dropped {scan.dropped} point(s) that were not finite (--drop-nan)")
    extent = float(np.ptp(scan.vertices, axis=0).max())
    if extent < 0.01:
        hint = f" read with --units {args.units}: is the file in metres?" if args.units != "m" else ""
        lines.append(f"{scan.path}: the scan spans only {extent * 1000:.3g} mm{hint}")
    centre = 0.5 * (scan.vertices.min(axis=0) + scan.vertices.max(axis=0))
    if float(np.linalg.norm(centre)) > 5.0:
        lines.append(
            f"{scan.path}: the scan's centre lies {float(np.linalg.norm(centre)):.3g} m from the world origin (the "
            "robot's base), beyond any arm's reach: check --translate and --units"
        )
    return lines


def run(args) -> int:
    import pathlib

    import scenes
    from scenes.fitting import FitConfig, fit_scan
    from scenes.scan import read_scan
    from scenes.shipped import PANDA_READY

    out = pathlib.Path(args.out)
    if out.suffix not in (".usda", ".usd", ".usdc"):
        raise InputError(f"--out {args.out}: scene files end in .usda, .usd or .usdc")
    if not args.name.isidentifier():
        raise InputError(f"--name {args.name!r}: expected an identifier (letters, digits, _)")
    try:
        config = FitConfig(
            degree=args.degree,
            pose_std=args.pose_std,
            method=args.method,
            max_parts=args.max_parts,
            piece_gap=args.piece_gap,
        )
    except scenes.SceneError as exc:
        flags = {"degree": "--degree", "pose std": "--pose-std", "method": "--method", "max parts": "--max-parts",
                 "piece gap": "--piece-gap"}  # fmt: skip
        flag = next((f for start, f in flags.items() if str(exc).startswith(start)), "fit options")
        raise InputError(f"{flag}: {exc}") from None
    scene = scenes.load(args.into) if args.into else None  # a bad --into fails before the fit
    if scene is not None:
        pattern = re.compile(rf"{re.escape(args.name)}(_\d+)?")
        clash = [ob.name for ob in scene.obstacles if pattern.fullmatch(ob.name.rsplit("/", 1)[-1])]
        if clash:
            raise InputError(
                f"--into {args.into}: it already has an obstacle {clash[0]}; pass another --name"
            )
    translate = None if args.translate is None else _offset(args.translate)
    if not (math.isfinite(args.scale) and args.scale > 0):
        raise InputError(f"--scale {args.scale}: expected a finite number > 0")
    scan = read_scan(args.scan, units=args.units, translate=translate, scale=args.scale, up=args.up,
                     drop_nonfinite=args.drop_nan)  # fmt: skip
    scan = _support_plane(scan, args.drop_plane)
    for line in _placement_warnings(scan, args):
        print(f"warning: {line}", file=sys.stderr)
    fit = fit_scan(scan, config, name=args.name)
    if scene is None:
        scene = scenes.Scene(
            robot="panda", start=PANDA_READY, delta=0.1, goal_position=DEFAULT_GOAL, goal_radius=0.1
        )
    # the fit's bounds are the box its over-approximation was measured in; the scene's Delta
    # contour often reaches past them (9 of 11 fitted parts of tests/scan_meshes.py at Delta 0.1),
    # and the meshes for contacts and display would stop there
    from scenes.meshing import widen_bounds_to_contour

    widened = [widen_bounds_to_contour(ob, scene.delta) for ob in fit.obstacles]
    contours = [_contour_box(ob, scene.delta) for ob in fit.obstacles]
    scene.obstacles = list(scene.obstacles) + fit.obstacles
    scenes.save(scene, out, comment=f"riskmppi fit {args.scan}: {len(fit.obstacles)} obstacle(s) from a scan")
    written = scenes.load(out)  # what the planner will read: the text must parse again
    names = [ob.name for ob in written.obstacles[-len(fit.obstacles) :]]
    report = dict(scene=str(out), obstacles=names, **fit.report, goal_problem=written.goal_blocked(),
                  start_problem=_start_problem(written, names))  # fmt: skip
    for part, grew, (box, cut) in zip(report["parts"], widened, contours):
        part["bounds_widened_to_contour"] = grew
        part["contour_box_m"] = box
        if cut and part["name"] not in report["unbounded_parts"]:  # those are warned about already
            report["warnings"].append(
                f"{part['name']}: its Delta = {scene.delta:g} contour (where the risk exceeds Delta) reaches past "
                "twice the fit's box, which the meshes stop at: the obstacle blocks space far from the scan "
                "(the gate certifies against all of it); try --max-parts, another --degree or a smaller --pose-std"
            )
    report["warnings"] += [f"{out}: {report[k]}" for k in ("goal_problem", "start_problem") if report[k]]
    for line in report["warnings"]:
        print(f"warning: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps(_finite(report)))
        return 0
    print(
        f"scan: {scan.path} ({len(scan.vertices)} vertices, {report['faces']} faces, "
        f"{'closed' if scan.closed else 'open or point cloud'})"
        + (
            f", {report['pieces']} separate pieces"
            + ("" if report["piece_gap_m"] is None else f" (gaps > {report['piece_gap_m'] * 1000:.3g} mm)")
            if report["pieces"] > 1
            else ""
        )
    )
    print(
        f"wrote {out}: {len(names)} obstacle(s), degree {config.degree}, pose std {config.pose_std:g} m, "
        f"{fit.report['seconds']:.2f} s"
        + ("  (split: one polynomial was not tight)" if fit.report["split"] else "")
    )
    for name, part in zip(names, fit.report["parts"]):
        ratio = part["volume_ratio"]
        print(
            f"  {name}: {part['method']}{_kept_over(part)}, Hausdorff {_mm(part['hausdorff_m'])}, "
            f"margin {part['margin_m'] * 1000:.2f} mm "
            f"(proven on {part['margin_proven_on']}; inside: {part['inside_on']})"
            + ("" if ratio is None else f", volume ratio {ratio:.2f}")
            + _contour_size(part["contour_box_m"], scene.delta)
            + (
                f"; riskmppi:bounds widened to hold the Delta = {scene.delta:g} contour"
                if part["bounds_widened_to_contour"]
                else ""
            )
        )
    return 0


def _support_plane(scan, drop: bool):
    """A point cloud most of whose points lie on one plane with others off it (objects on a table
    or floor): with ``drop`` (``--drop-plane``), the scan without that plane's points; without,
    the scan and a note (the plane is fitted with the objects, as one piece with them where they
    touch it). ``--drop-plane`` where there is no such plane, or on a mesh: InputError."""
    import dataclasses

    import numpy as np

    from scenes.scan import PLANE_SHARE, dominant_plane, supports

    if scan.is_mesh:
        if drop:
            raise InputError(f"--drop-plane: {scan.path} is a mesh; it applies to point clouds (a mesh's "
                             "table is its own component: its pieces are fitted apart)")  # fmt: skip
        return scan
    plane = dominant_plane(scan.vertices, np.random.default_rng(0))
    found = plane is not None and plane.share >= PLANE_SHARE and supports(plane, scan.vertices)
    if drop and not found:
        share = 0.0 if plane is None else plane.share
        raise InputError(f"--drop-plane: no plane holds {PLANE_SHARE:.0%} of the points of {scan.path} "
                         f"(the best holds {share:.0%}) under the others, covering more than they do (a "
                         "table under objects, not a face of one); nothing dropped")  # fmt: skip
    if not found:
        return scan
    where = f"normal ({', '.join(f'{v:.2f}' for v in plane.normal)}), {plane.inliers.sum()} of {len(plane.inliers)} points within {plane.tolerance * 1000:.3g} mm"
    if drop:
        note = f"{scan.path}: dropped the support plane ({where})"
        return dataclasses.replace(scan, vertices=scan.vertices[~plane.inliers], notes=(*scan.notes, note))
    note = (f"{scan.path}: {plane.share:.0%} of the points lie on one plane ({where}): a table or floor "
            "under the objects? It is fitted with them (one obstacle where they touch it); "
            "--drop-plane removes it")  # fmt: skip
    return dataclasses.replace(scan, notes=(*scan.notes, note))


def _contour_box(obstacle, delta: float) -> tuple[list | None, bool]:
    """The world box [[x, y, z] min, max] of an obstacle's Delta contour (None: empty) and
    whether its bounds still cut it."""
    from scenes.errors import SceneError
    from scenes.meshing import contour_bounding_box

    try:
        box = contour_bounding_box(obstacle, delta)
    except SceneError:
        return None, True
    if box is None:
        return None, False
    return [box[0].tolist(), box[1].tolist()], bool(box[2])


def _contour_size(box, delta: float) -> str:
    """'; Delta contour W x D x H cm' (how far the unsafe set reaches: the Hausdorff distance
    and margin describe the mean obstacle only)."""
    if box is None:
        return ""
    size = " x ".join(f"{(hi - lo) * 100:.3g}" for lo, hi in zip(*box))
    return f"; Delta = {delta:g} contour {size} cm"


def _start_problem(scene, names: list[str]) -> str | None:
    """Whether the arm at the scene's start reaches into a fitted obstacle's Delta contour (risk
    above Delta at its link ellipsoids' probe points, ``path_probe_points``), which ``plan`` would
    refuse (the start cannot be certified for holding), or comes within ``START_CLEARANCE`` of it
    (``plan`` may refuse it); None if neither, or if the robot cannot be read."""
    import numpy as np

    from planner.loop.metrics import path_probe_points
    from scenes.errors import SceneError
    from scenes.robots import load_scene_robot

    try:
        robot = load_scene_robot(scene)
    except SceneError:
        return None
    points = path_probe_points(robot, np.asarray(scene.start, dtype=np.float64)[None])
    fitted = [ob for ob in scene.obstacles if ob.name in names]
    worst = max((float(np.max(ob.risk(points))) for ob in fitted), default=0.0)
    if worst > scene.delta:
        return (f"the scan covers the robot at its start (risk up to {worst:.3g} > Delta = {scene.delta:g} at its "
                "links): `riskmppi plan` would refuse the scene; move the scan (--translate) or the start")  # fmt: skip
    # the probe points moved START_CLEARANCE along 26 directions: a contour that close may fail
    # plan's hold certificate, whose ellipsoids are the links swollen by the motion noise
    directions = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if x or y or z], float)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    near = (points[:, None, :] + START_CLEARANCE * directions[None]).reshape(-1, 3)
    worst = max((float(np.max(ob.risk(near))) for ob in fitted), default=0.0)
    if worst <= scene.delta:
        return None
    return (f"the robot at its start is within {START_CLEARANCE * 100:g} cm of a fitted obstacle's Delta = "
            f"{scene.delta:g} contour: `riskmppi plan` may not certify the start for holding (it certifies the "
            "links swollen by the motion noise); move the scan (--translate) or the start if it refuses")  # fmt: skip


START_CLEARANCE = 0.1  # [m]: the hold ellipsoids of a Panda at the default noise reach 5-10 cm past its links


def _mm(metres: float) -> str:
    """A Hausdorff distance for the summary: millimetres, or why there is none (no zero set
    crossed the box it was measured in: the mean obstacle fills that box)."""
    return f"{metres * 1000:.1f} mm" if math.isfinite(metres) else "not measured (no zero set in its box)"


def _kept_over(part: dict) -> str:
    """' (kept over M 12.3 mm)' naming the other methods fitted, or '' when only one was."""
    others = [
        f"{m} {_mm(c['hausdorff_m'])}" if math.isfinite(c["hausdorff_m"]) else f"{m}: no zero set in its box"
        for m, c in part["compared"].items()
        if m != part["method"]
    ]
    return f" (kept over {', '.join(others)})" if others else ""

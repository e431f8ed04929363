"""Reading and writing riskmppi scenes as USD (``.usda`` / ``.usd``), DESIGN.md section 3.

Schema::

    /World (default prim)
        string   riskmppi:robot            built-in name (panda, ur5e) or URDF path relative to the file
        double[] riskmppi:start            start joint configuration [rad]
        double   riskmppi:riskTolerance    Delta in (0, 1)
        int      riskmppi:maxPlanningCycles    optional (zbar)
        string   riskmppi:motionNoise          optional, e.g. "normal(0.2, 0.2)"
        string   riskmppi:endEffector          optional, URDF robots: end-effector link
        string[] riskmppi:joints               optional, URDF robots: planned joints in q order
        string[] riskmppi:lockedJoints         optional, URDF robots: ["joint=value", ...] [rad | m]
        bool     riskmppi:collisionFromVisual  optional, URDF robots: links without <collision> use
                                               their <visual> shapes (default false)
    /World/Goal            Sphere: its world translation is the goal, its radius the success distance
    /World/Obstacles/<X>   one uncertain obstacle each
        string   riskmppi:polynomial       o(p, w) in local x, y, z and the parameter names
        string[] riskmppi:parameters       default ["w"]
        string[] riskmppi:distributions    one per parameter
        float3[] riskmppi:bounds           optional local box [min, max] for meshing
        (a Mesh prim at or below the obstacle prim: optional scanned geometry)

World poses come from the prims' USD transforms (any xformOps). Everything read from the file is
validated; expressions go through the whitelist parser, never ``eval``. Every error is a
SceneError naming the file, prim and attribute.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from .distributions import parse_distribution
from .errors import SceneError
from .obstacle import UncertainObstacle
from .polynomial import parse_polynomial
from .scene import Scene, check_delta

__all__ = ["load", "save", "BUILTIN_ROBOTS"]

BUILTIN_ROBOTS = ("panda", "ur5e")
_NS = "riskmppi:"


def _gf_to_numpy(matrix) -> np.ndarray:
    """Gf.Matrix4d (row-vector convention, p' = p M) -> (4, 4) column-vector convention."""
    return np.array(matrix, dtype=np.float64).reshape(4, 4).T


class _Reader:
    def __init__(self, path: pathlib.Path):
        self.path = path
        self.file = str(path)

    def error(self, message: str, prim=None, attribute: str | None = None) -> SceneError:
        prim_path = str(prim.GetPath()) if prim is not None and hasattr(prim, "GetPath") else prim
        return SceneError(message, file=self.file, prim=prim_path, attribute=attribute)

    def attr(self, prim, name: str, required: bool = True):
        attr = prim.GetAttribute(_NS + name)
        if not attr or not attr.HasAuthoredValue():
            if required:
                raise self.error("required attribute is missing", prim, _NS + name)
            return None
        try:
            return attr.Get()
        except Exception as exc:  # pxr raises Tf errors for unreadable values
            raise self.error(f"cannot read value ({exc})", prim, _NS + name) from None

    def typed(self, prim, name: str, kind: str, required: bool = True):
        value = self.attr(prim, name, required)
        if value is None:
            return None
        full = _NS + name
        if kind == "string":
            if not isinstance(value, str):
                raise self.error(f"expected a string, got {type(value).__name__}", prim, full)
            return value
        if kind == "string[]":
            items = list(value) if not isinstance(value, str) else None
            if items is None or not all(isinstance(v, str) for v in items):
                raise self.error("expected a string array", prim, full)
            return items
        if kind == "double":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(f"expected a number, got {type(value).__name__}", prim, full)
            return float(value)
        if kind == "bool":
            if not isinstance(value, bool):
                raise self.error(f"expected a bool (true or false), got {type(value).__name__}", prim, full)
            return value
        if kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(f"expected an int, got {type(value).__name__}", prim, full)
            return int(value)
        if kind == "double[]":
            try:
                arr = np.array(list(value), dtype=np.float64)
            except (TypeError, ValueError):
                raise self.error("expected a number array", prim, full) from None
            if arr.ndim != 1:
                raise self.error("expected a flat number array", prim, full)
            return arr
        raise AssertionError(kind)

    def load(self) -> Scene:
        from pxr import Sdf, Usd, UsdGeom

        if not self.path.exists():
            raise SceneError("no such file", file=self.file)
        if self.path.is_dir():
            raise SceneError("is a directory, not a USD file", file=self.file)
        try:
            # USD keeps a layer that is still referenced (by an earlier stage, or a traceback that
            # holds one) and Stage.Open would reuse it as it was: a file edited since is read anew
            # (forced: two writes within the file system's clock tick share a modification time).
            opened = Sdf.Layer.Find(self.file)
            if opened is not None:
                opened.Reload(force=True)
            stage = Usd.Stage.Open(self.file, Usd.Stage.LoadAll)
        except Exception as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise SceneError(f"not a valid USD file ({first[:300]})", file=self.file) from None
        if stage is None:
            raise SceneError("not a valid USD file", file=self.file)
        # every length here is read as metres in a z-up world: a stage that declares other units
        # or another up axis would be planned wrongly, so it is refused (authored values only: a
        # file that declares neither gets USD's fallbacks, centimetres and y up, which no riskmppi
        # scene means)
        if stage.HasAuthoredMetadata("metersPerUnit"):
            unit = float(UsdGeom.GetStageMetersPerUnit(stage))
            if abs(unit - 1.0) > 1e-12:
                raise SceneError(
                    f"metersPerUnit = {unit:g}: riskmppi scenes are in metres (metersPerUnit = 1); "
                    "scale the stage's lengths to metres", file=self.file,
                )  # fmt: skip
        if stage.HasAuthoredMetadata("upAxis") and UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.z:
            raise SceneError(
                f'upAxis = "{UsdGeom.GetStageUpAxis(stage)}": riskmppi scenes are z up (upAxis = "Z"), the '
                "robot's base frame; rotate the stage to z up", file=self.file,
            )  # fmt: skip

        world = stage.GetPrimAtPath("/World")
        if not world or not world.IsValid():
            raise SceneError("the scene has no /World prim", file=self.file, prim="/World")
        xform_cache = UsdGeom.XformCache(Usd.TimeCode.Default())
        placed = np.array(xform_cache.GetLocalToWorldTransform(world), dtype=np.float64)
        if not np.allclose(placed, np.eye(4), atol=1e-12):
            raise self.error(
                "/World is transformed (xformOp), which would move the goal and the obstacles but not "
                "the robot, whose base is the world origin: remove the transform (place the base "
                "with a fixed joint from a world link in the URDF)",
                world, "xformOpOrder",
            )  # fmt: skip

        robot = self.typed(world, "robot", "string").strip()
        if not robot:
            raise self.error("robot name or URDF path is empty", world, _NS + "robot")
        if robot.lower() in BUILTIN_ROBOTS:
            robot = robot.lower()
        else:
            urdf = pathlib.Path(robot)
            if not urdf.is_absolute():
                urdf = (self.path.parent / urdf).resolve()
            if not urdf.is_file():
                raise self.error(
                    f"{robot!r} is neither a built-in robot ({', '.join(BUILTIN_ROBOTS)}) nor an existing URDF file",
                    world,
                    _NS + "robot",
                )
            robot = str(urdf)

        end_effector = self.typed(world, "endEffector", "string", required=False)
        joints = self.typed(world, "joints", "string[]", required=False)
        locked = self.locked_joints(world)
        options = {
            "end_effector": None if end_effector is None else end_effector.strip(),
            "joints": None if joints is None else tuple(j.strip() for j in joints),
            "locked_joints": locked,
            "collision_from_visual": bool(self.typed(world, "collisionFromVisual", "bool", required=False)),
        }
        start = self.typed(world, "start", "double[]")
        if not np.all(np.isfinite(start)):
            raise self.error("start must be an array of finite angles [rad]", world, _NS + "start")
        # an empty start is refused by its length, after the robot: a URDF with no movable joint
        # is named as such, not as a start of no angles
        self.check_start(world, robot, start, options)
        delta = self.typed(world, "riskTolerance", "double")
        try:
            delta = check_delta(delta, "riskTolerance")
        except SceneError as exc:
            raise self.error(str(exc), world, _NS + "riskTolerance") from None
        cycles = self.typed(world, "maxPlanningCycles", "int", required=False)
        if cycles is not None and cycles < 1:
            raise self.error(f"must be >= 1, got {cycles}", world, _NS + "maxPlanningCycles")
        noise = self.typed(world, "motionNoise", "string", required=False)
        if noise is not None:
            try:
                parse_distribution(noise)
            except SceneError as exc:
                raise self.error(str(exc), world, _NS + "motionNoise") from None

        goal_position, goal_radius = self.goal(stage, xform_cache)
        obstacles = self.obstacles(stage, xform_cache)
        return Scene(
            robot=robot,
            start=start,
            delta=delta,
            goal_position=goal_position,
            goal_radius=goal_radius,
            obstacles=obstacles,
            max_planning_cycles=cycles,
            motion_noise=noise,
            path=self.file,
            **options,
        )

    def locked_joints(self, world) -> dict[str, float] | None:
        """``riskmppi:lockedJoints`` = ["name=value", ...] -> {name: value}."""
        entries = self.typed(world, "lockedJoints", "string[]", required=False)
        if entries is None:
            return None
        locked = {}
        for entry in entries:
            name, sep, text = entry.partition("=")
            name = name.strip()
            try:
                value = float(text)
            except ValueError:
                value = float("nan")
            if not sep or not name or not np.isfinite(value):
                raise self.error(
                    f"entry {entry!r}: expected 'joint=value' with a finite value [rad | m]",
                    world,
                    _NS + "lockedJoints",
                )
            if name in locked:
                raise self.error(f"joint {name!r} is locked twice", world, _NS + "lockedJoints")
            locked[name] = value
        return locked

    def check_start(self, world, robot: str, start: np.ndarray, options: dict | None = None) -> None:
        """The robot options must name its links and joints; the start must have one angle per
        planned joint, within the joint limits."""
        from .robots import distinct_digits, load_robot

        from_visual = bool((options or {}).get("collision_from_visual"))
        # The options are applied one at a time, so that an error names the attribute that causes
        # it; yet only the robot with all of them must load (a joint that the default chain to the
        # deepest link has, and the chosen joints or end effector do not, may be unusable).
        given = {"collision_from_visual": from_visual}
        stages = [("collisionFromVisual" if from_visual else "robot", dict(given))]
        for key, attribute in (
            ("end_effector", "endEffector"),
            ("joints", "joints"),
            ("locked_joints", "lockedJoints"),
        ):
            if (options or {}).get(key) is not None:
                given[key] = options[key]
                stages.append((attribute, dict(given)))
        try:
            description = load_robot(robot, **stages[-1][1])
        except SceneError as exc:
            final, first = str(exc), len(stages) - 1
            while first > 0:  # back to the option from which on this error stays
                try:
                    load_robot(robot, **stages[first - 1][1])
                    break
                except SceneError as earlier:
                    if str(earlier) != final:
                        break
                first -= 1
            text = final if first > 0 else f"cannot load robot {robot!r}: {final}"
            raise self.error(text, world, _NS + stages[first][0]) from None
        if len(start) != description.nq:
            raise self.error(
                f"{len(start)} values for the {description.nq} joints of {description.name} "
                f"({', '.join(description.joint_names)})",
                world,
                _NS + "start",
            )
        outside = [
            f"{name}={distinct_digits(value, lo, hi)} not in [{distinct_digits(lo, value)}, {distinct_digits(hi, value)}]"
            for name, value, lo, hi in zip(
                description.joint_names, start, description.lower, description.upper
            )
            if not lo - 1e-9 <= value <= hi + 1e-9
        ]
        if outside:
            raise self.error("outside the joint limits: " + "; ".join(outside), world, _NS + "start")

    def goal(self, stage, xform_cache) -> tuple[np.ndarray, float]:
        from pxr import UsdGeom

        prim = stage.GetPrimAtPath("/World/Goal")
        if not prim or not prim.IsValid():
            raise SceneError("the scene has no /World/Goal Sphere", file=self.file, prim="/World/Goal")
        if not prim.IsA(UsdGeom.Sphere):
            raise self.error(f"must be a Sphere, is a {prim.GetTypeName() or 'typeless prim'}", prim)
        if not prim.IsActive():
            raise self.error("the goal is inactive (active = false): the scene needs its goal", prim)
        self.check_placement(prim)
        transform = _gf_to_numpy(xform_cache.GetLocalToWorldTransform(prim))
        if not np.all(np.isfinite(transform)):
            raise self.error("transform is not finite", prim)
        radius_attr = UsdGeom.Sphere(prim).GetRadiusAttr()
        if not radius_attr.HasAuthoredValue():
            raise self.error(
                "radius is not authored (USD's fallback would make it 1 m): give the success distance",
                prim,
                "radius",
            )
        radius = radius_attr.Get()
        if radius is None or not np.isfinite(radius) or radius <= 0:
            raise self.error(f"radius must be positive, got {radius}", prim, "radius")
        scales = np.linalg.norm(transform[:3, :3], axis=0)
        if np.ptp(scales) > 1e-6 * max(scales.max(), 1e-12):
            raise self.error("the goal sphere must not be scaled non-uniformly", prim, "xformOp")
        if not scales.min() > 0:
            raise self.error("the goal sphere is scaled to nothing (scale 0)", prim, "xformOp")
        return transform[:3, 3].copy(), float(radius * scales.mean())

    def check_placement(self, prim) -> None:
        """Refuse transform ops that USD would ignore, or that hold only time samples, so that a
        prim is never read at the origin while its file says otherwise: an ``xformOp:*`` authored
        but missing from ``xformOpOrder``, or one with time samples and no default value."""
        from pxr import Usd, UsdGeom

        xformable = UsdGeom.Xformable(prim)
        if not xformable:
            return
        ordered = {op.GetName() for op in xformable.GetOrderedXformOps()}  # attribute names (an !invert! op too)
        for attribute in prim.GetAttributes():
            name = attribute.GetName()
            if (
                not name.startswith("xformOp:")
                or not attribute.HasAuthoredValue()
                and not attribute.GetNumTimeSamples()
            ):
                continue
            if name not in ordered:
                raise self.error(
                    f"{name} is authored but not in xformOpOrder, so USD ignores it: list it there",
                    prim,
                    name,
                )
            if attribute.GetNumTimeSamples() and attribute.Get(Usd.TimeCode.Default()) is None:
                raise self.error(
                    f"{name} has only time samples; riskmppi reads the default value: author one", prim, name
                )

    def obstacles(self, stage, xform_cache) -> list[UncertainObstacle]:
        from pxr import Usd

        root = stage.GetPrimAtPath("/World/Obstacles")
        if not root or not root.IsValid():
            return []
        result = []

        def gather(parent):
            for prim in parent.GetChildren():
                if not prim.IsActive():
                    continue
                if not prim.HasAttribute(_NS + "polynomial") and prim.GetChildren():
                    self.check_placement(prim)
                    gather(prim)  # a group (an Xform placing the obstacles under it)
                    continue
                self.check_placement(prim)
                result.append(self.obstacle(prim, xform_cache, Usd))

        self.check_placement(root)
        gather(root)
        return result

    def obstacle(self, prim, xform_cache, Usd) -> UncertainObstacle:
        expression = self.typed(prim, "polynomial", "string")
        parameters = self.typed(prim, "parameters", "string[]", required=False)
        parameters = ["w"] if parameters is None else [p.strip() for p in parameters]
        for name in parameters:
            if not name.isidentifier() or name in ("x", "y", "z"):
                raise self.error(
                    f"parameter name {name!r} must be an identifier other than x, y, z",
                    prim,
                    _NS + "parameters",
                )
        if len(set(parameters)) != len(parameters):
            raise self.error("parameter names repeat", prim, _NS + "parameters")
        distributions_text = self.typed(prim, "distributions", "string[]")
        if len(distributions_text) != len(parameters):
            raise self.error(
                f"{len(distributions_text)} distributions for {len(parameters)} parameters "
                f"({', '.join(parameters)}): give exactly one per parameter",
                prim,
                _NS + "distributions",
            )
        try:
            polynomial = parse_polynomial(expression, ("x", "y", "z", *parameters))
        except SceneError as exc:
            raise self.error(
                f"not a polynomial in x, y, z, {', '.join(parameters)}: {exc}", prim, _NS + "polynomial"
            ) from None
        distributions = []
        for name, text in zip(parameters, distributions_text):
            try:
                distributions.append(parse_distribution(text))
            except SceneError as exc:
                raise self.error(f"parameter {name}: {exc}", prim, _NS + "distributions") from None
        transform = _gf_to_numpy(xform_cache.GetLocalToWorldTransform(prim))
        if not np.all(np.isfinite(transform)) or abs(np.linalg.det(transform[:3, :3])) < 1e-12:
            raise self.error("transform is singular or not finite", prim, "xformOp")
        bounds = None
        raw_bounds = self.attr(prim, "bounds", required=False)
        if raw_bounds is not None:
            try:
                arr = np.array([list(v) for v in raw_bounds], dtype=np.float64)
            except (TypeError, ValueError):
                raise self.error("expected two float3 values [min, max]", prim, _NS + "bounds") from None
            if arr.shape != (2, 3) or not np.all(np.isfinite(arr)) or not np.all(arr[0] < arr[1]):
                raise self.error("expected [min, max] with min < max in x, y, z", prim, _NS + "bounds")
            bounds = (arr[0], arr[1])
        mesh = self.mesh_below(prim, xform_cache, Usd)
        try:
            return UncertainObstacle(
                name=str(prim.GetPath()),
                polynomial=polynomial,
                parameters=tuple(parameters),
                distributions=tuple(distributions),
                local_to_world=transform,
                bounds=bounds,
                mesh=mesh,
                expression=expression.strip(),
            )
        except ValueError as exc:  # the obstacle's own messages start with its name; say it once
            raise self.error(str(exc).removeprefix(f"{prim.GetPath()}: "), prim) from None

    def mesh_below(self, prim, xform_cache, Usd):
        """World-frame triangles of the first Mesh at or below ``prim`` (fan-triangulated)."""
        from pxr import UsdGeom

        for p in Usd.PrimRange(prim):
            if not p.IsA(UsdGeom.Mesh):
                continue
            mesh = UsdGeom.Mesh(p)
            points = mesh.GetPointsAttr().Get()
            counts = mesh.GetFaceVertexCountsAttr().Get()
            indices = mesh.GetFaceVertexIndicesAttr().Get()
            if points is None or counts is None or indices is None:
                raise self.error("Mesh lacks points, faceVertexCounts or faceVertexIndices", p)
            verts = np.array([list(v) for v in points], dtype=np.float64).reshape(-1, 3)
            counts = np.array(list(counts), dtype=np.int64)
            indices = np.array(list(indices), dtype=np.int64)
            if counts.sum() != len(indices) or np.any(counts < 3):
                raise self.error("faceVertexCounts do not match faceVertexIndices", p, "faceVertexCounts")
            if len(indices) and (indices.min() < 0 or indices.max() >= len(verts)):
                raise self.error("faceVertexIndices out of range", p, "faceVertexIndices")
            faces, cursor = [], 0
            for c in counts:
                poly = indices[cursor : cursor + c]
                faces.extend([poly[0], poly[k], poly[k + 1]] for k in range(1, c - 1))
                cursor += c
            T = _gf_to_numpy(xform_cache.GetLocalToWorldTransform(p))
            world = verts @ T[:3, :3].T + T[:3, 3]
            return world, np.array(faces, dtype=np.int64).reshape(-1, 3)
        return None


def load(path: str | os.PathLike) -> Scene:
    """Load and validate a scene file. Raises SceneError (file, prim, attribute) for bad input."""
    return _Reader(pathlib.Path(path)).load()


def save(scene: Scene, path: str | os.PathLike, comment: str = "") -> pathlib.Path:
    """Write ``scene`` as USD at ``path`` (``.usda`` text or ``.usd``); returns the path.

    The file is written to a temporary name first and renamed, so a failure never leaves a
    half-written scene behind. Obstacle transforms are written as one matrix xformOp.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = pathlib.Path(path)
    if path.suffix not in (".usda", ".usd", ".usdc"):
        raise SceneError("scene files must end in .usda, .usd or .usdc", file=str(path))
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World").GetPrim()
    stage.SetDefaultPrim(world)
    if comment:
        stage.GetRootLayer().documentation = comment

    robot = scene.robot
    if robot not in BUILTIN_ROBOTS:
        try:
            robot = os.path.relpath(robot, path.parent.resolve())
        except ValueError:  # different drive
            pass
    world.CreateAttribute(_NS + "robot", Sdf.ValueTypeNames.String).Set(robot)
    world.CreateAttribute(_NS + "start", Sdf.ValueTypeNames.DoubleArray).Set(
        Vt.DoubleArray([float(v) for v in scene.start])
    )
    world.CreateAttribute(_NS + "riskTolerance", Sdf.ValueTypeNames.Double).Set(float(scene.delta))
    if scene.max_planning_cycles is not None:
        world.CreateAttribute(_NS + "maxPlanningCycles", Sdf.ValueTypeNames.Int).Set(
            int(scene.max_planning_cycles)
        )
    if scene.motion_noise is not None:
        world.CreateAttribute(_NS + "motionNoise", Sdf.ValueTypeNames.String).Set(scene.motion_noise)
    if scene.end_effector is not None:
        world.CreateAttribute(_NS + "endEffector", Sdf.ValueTypeNames.String).Set(scene.end_effector)
    if scene.joints is not None:
        world.CreateAttribute(_NS + "joints", Sdf.ValueTypeNames.StringArray).Set(
            Vt.StringArray(list(scene.joints))
        )
    if scene.locked_joints is not None:
        world.CreateAttribute(_NS + "lockedJoints", Sdf.ValueTypeNames.StringArray).Set(
            Vt.StringArray([f"{name}={value!r}" for name, value in scene.locked_joints.items()])
        )
    if scene.collision_from_visual:
        world.CreateAttribute(_NS + "collisionFromVisual", Sdf.ValueTypeNames.Bool).Set(True)

    goal = UsdGeom.Sphere.Define(stage, "/World/Goal")
    goal.CreateRadiusAttr(float(scene.goal_radius))
    goal.AddTranslateOp().Set(Gf.Vec3d(*[float(v) for v in scene.goal_position]))
    goal.CreateDisplayColorAttr([(0.1, 0.8, 0.2)])

    UsdGeom.Scope.Define(stage, "/World/Obstacles")
    used = set()
    for ob in scene.obstacles:
        name = ob.name.rsplit("/", 1)[-1] or "Obstacle"
        name = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name)
        if not name or name[0].isdigit():
            name = "Obstacle_" + name
        base, k = name, 1
        while name in used:
            k += 1
            name = f"{base}_{k}"
        used.add(name)
        xf = UsdGeom.Xform.Define(stage, f"/World/Obstacles/{name}")
        xf.AddTransformOp().Set(Gf.Matrix4d(*ob.local_to_world.T.reshape(-1).tolist()))
        prim = xf.GetPrim()
        prim.CreateAttribute(_NS + "polynomial", Sdf.ValueTypeNames.String).Set(
            ob.expression or str(ob.polynomial)
        )
        prim.CreateAttribute(_NS + "parameters", Sdf.ValueTypeNames.StringArray).Set(
            Vt.StringArray(list(ob.parameters))
        )
        prim.CreateAttribute(_NS + "distributions", Sdf.ValueTypeNames.StringArray).Set(
            Vt.StringArray([d.text for d in ob.distributions])
        )
        if ob.bounds is not None:
            prim.CreateAttribute(_NS + "bounds", Sdf.ValueTypeNames.Float3Array).Set(
                Vt.Vec3fArray([Gf.Vec3f(*map(float, ob.bounds[0])), Gf.Vec3f(*map(float, ob.bounds[1]))])
            )
        if ob.mesh is not None:
            verts, faces = ob.mesh
            local = ob.to_local(verts)  # the mesh prim inherits the obstacle transform
            mesh = UsdGeom.Mesh.Define(stage, f"/World/Obstacles/{name}/Scan")
            mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in local]))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in np.asarray(faces).reshape(-1)]))
    try:
        stage.GetRootLayer().Export(str(tmp))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path

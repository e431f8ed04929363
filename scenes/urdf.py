"""URDF files -> a validated, immutable ``UrdfModel`` (links, joints, geometry, resolved meshes).

Parsing is done by ``urdf_parser_py`` (ROS's reference URDF parser, in the copy that
pytorch-kinematics ships as ``pytorch_kinematics.urdf_parser_py``). We use it rather than adding
yourdfpy because pytorch-kinematics is already a dependency here and in the GPU machine's
runtime, it reads exactly the URDF schema (``<joint>`` elements of ``<transmission>`` blocks
are transmission joints, not kinematic ones; ``<mimic>``; ``<capsule>``), and the same parser is
the reference the FK tests compare against. yourdfpy would add a dependency for nothing we need:
we do not use its scene graph or its mesh loading (trimesh loads meshes here, with our own URI
resolution and errors).

On top of the parser this module checks what the planner relies on and names the file and the
link or joint at fault: one tree with one root, known joint types, non-zero axes, mimic targets
that exist and do not form cycles, and every collision mesh found on disk. Mesh URIs:
``package://NAME/rest`` (against each package dir ``D/NAME/rest``, then against any ancestor
folder of the URDF called ``NAME``), ``file://`` (absolute), absolute and relative paths
(against the URDF's folder).
"""

from __future__ import annotations

import functools
import math
import pathlib
import urllib.parse
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

__all__ = [
    "MOVABLE_TYPES",
    "GeometryShape",
    "UrdfJoint",
    "UrdfModel",
    "parse_urdf",
    "rpy_matrix",
]

MOVABLE_TYPES = ("revolute", "continuous", "prismatic")
_JOINT_TYPES = ("fixed", *MOVABLE_TYPES)


def rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _pose(origin, what: str, file: str) -> np.ndarray:
    """4x4 transform of a parsed ``<origin xyz rpy>`` (identity when absent)."""
    T = np.eye(4)
    if origin is not None:
        xyz = np.asarray(origin.xyz if origin.xyz is not None else [0, 0, 0], dtype=np.float64)
        rpy = np.asarray(origin.rpy if origin.rpy is not None else [0, 0, 0], dtype=np.float64)
        if xyz.shape != (3,) or rpy.shape != (3,) or not np.all(np.isfinite(np.r_[xyz, rpy])):
            raise SceneError(f"{what}: origin xyz and rpy must be 3 finite numbers each", file=file)
        T[:3, :3] = rpy_matrix(rpy)
        T[:3, 3] = xyz
    return T


@dataclass(frozen=True)
class GeometryShape:
    """One ``<collision>`` or ``<visual>`` element, in its link's frame.

    kind ``mesh|box|cylinder|sphere|capsule``; pose (4, 4) in the link frame; size: box (3,) full
    extents [m]; cylinder and capsule (radius, length) along local z [m] (a capsule's length is
    that of its cylinder part, without the caps); sphere (radius,); mesh: scale (3,).
    mesh_path: the resolved mesh file (kind ``mesh``; None for a visual mesh not found).
    uri: the mesh filename as written. rgba: the visual material colour (4,) or None.
    """

    kind: str
    pose: np.ndarray
    size: np.ndarray
    mesh_path: pathlib.Path | None = None
    uri: str = ""
    rgba: tuple[float, float, float, float] | None = None

    def hull_vertices(self) -> np.ndarray:
        """(V, 3) points in the LINK frame whose convex hull contains the shape [m].

        Curved primitives are sampled on circumscribing surfaces, so anything convex that contains
        these points contains the true shape: a 32-gon of radius r / cos(pi/32) for cylinders, an
        icosphere scaled by 1 / its inradius for spheres, and for a capsule such an icosphere at
        both ends of its axis (the hull of the two balls is the capsule).
        """
        if self.kind == "mesh":
            local = _mesh_hull_points(str(self.mesh_path), self.mesh_path.stat().st_mtime_ns) * self.size
        elif self.kind == "box":
            half = 0.5 * self.size
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        elif self.kind == "cylinder":
            radius, length = self.size
            sides = 32
            angles = 2 * np.pi * np.arange(sides) / sides
            ring = np.stack([np.cos(angles), np.sin(angles)], axis=1) * (radius / math.cos(math.pi / sides))
            local = np.concatenate(
                [np.column_stack([ring, np.full(sides, z)]) for z in (-0.5 * length, 0.5 * length)]
            )
        elif self.kind in ("sphere", "capsule"):
            ball = _circumscribed_unit_sphere() * self.size[0]
            if self.kind == "sphere":
                local = ball
            else:
                ends = [np.array([0.0, 0.0, z]) for z in (-0.5 * self.size[1], 0.5 * self.size[1])]
                local = np.concatenate([ball + end for end in ends])
        else:  # pragma: no cover - parse_urdf admits only the five kinds
            raise SceneError(f"unknown geometry kind {self.kind!r}")
        return local @ self.pose[:3, :3].T + self.pose[:3, 3]

    def trimesh(self):
        """The shape as a ``trimesh.Trimesh`` in the link frame (for display), or None when its
        mesh file is missing."""
        import trimesh

        if self.kind == "mesh":
            if self.mesh_path is None:
                return None
            mesh = trimesh.load(self.mesh_path, force="mesh", process=False)
            mesh.apply_scale(self.size)
        elif self.kind == "box":
            mesh = trimesh.creation.box(extents=self.size)
        elif self.kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=float(self.size[0]), height=float(self.size[1]))
        elif self.kind == "capsule":
            mesh = trimesh.creation.capsule(radius=float(self.size[0]), height=float(self.size[1]))
        else:
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=float(self.size[0]))
        mesh.apply_transform(self.pose)
        return mesh


@functools.lru_cache(maxsize=256)
def _mesh_hull_points(path: str, stamp: int) -> np.ndarray:
    """The vertices of a mesh file (read-only), cached per file and modification time: link
    ellipsoids, their reach and the contact model all need them, and a visual-quality STL can
    have hundreds of thousands of vertices."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises anything on a garbled file
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise SceneError(f"collision mesh {path}: cannot be read (corrupt? {first})") from None
    points = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3).copy()
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(np.unique(points, axis=0)) < 4:
        raise SceneError(
            f"collision mesh {path}: {len(points)} finite vertices, too few for a solid (empty or corrupt?)"
        )
    points.setflags(write=False)
    return points


@functools.lru_cache(maxsize=1)
def _circumscribed_unit_sphere() -> np.ndarray:
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    inradius = np.min(np.einsum("ij,ij->i", ico.face_normals, ico.vertices[ico.faces[:, 0]]))
    return np.asarray(ico.vertices) / inradius


@dataclass(frozen=True)
class UrdfJoint:
    """One kinematic joint. origin (4, 4): child joint frame in the parent link frame; axis (3,)
    unit (in the joint frame); lower, upper [rad | m] (continuous: +-inf); velocity [rad/s | m/s]
    and effort [Nm | N] (inf when not given); mimic: (joint, multiplier, offset) or None
    (value = multiplier * value(joint) + offset)."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    effort: float
    mimic: tuple[str, float, float] | None = None


@dataclass(frozen=True)
class UrdfModel:
    """A parsed, checked URDF. links: names in document order; root: the link no joint moves;
    joints: {name: UrdfJoint}; parent_joint: {child link: joint name}; collisions / visuals:
    {link: (GeometryShape, ...)}; package_dirs: the folders that resolved ``package://`` URIs;
    collision_from_visual: links whose collisions are their visual shapes (``parse_urdf``'s option)."""

    path: pathlib.Path
    name: str
    links: tuple[str, ...]
    root: str
    joints: dict[str, UrdfJoint]
    parent_joint: dict[str, str]
    collisions: dict[str, tuple[GeometryShape, ...]]
    visuals: dict[str, tuple[GeometryShape, ...]]
    package_dirs: tuple[pathlib.Path, ...]
    collision_from_visual: tuple[str, ...] = ()

    def topological_links(self) -> tuple[str, ...]:
        """Links breadth-first from the root (every parent before its children)."""
        children: dict[str, list[str]] = {}
        for joint in self.joints.values():
            children.setdefault(joint.parent, []).append(joint.child)
        order, frontier = [], [self.root]
        while frontier:
            order.append(frontier.pop(0))
            frontier.extend(children.get(order[-1], []))
        return tuple(order)

    def path_joints(self, link: str) -> tuple[str, ...]:
        """Joint names from the root down to ``link``."""
        names = []
        while link in self.parent_joint:
            names.append(self.parent_joint[link])
            link = self.joints[names[-1]].parent
        return tuple(reversed(names))

    def mimic_source(self, joint: str) -> tuple[str, float, float]:
        """(master, multiplier, offset) of a joint after following mimic chains to a joint that
        mimics none (the joint itself with (1, 0) when it is not a mimic joint)."""
        multiplier, offset, seen = 1.0, 0.0, [joint]
        while self.joints[joint].mimic is not None:
            target, m, o = self.joints[joint].mimic
            offset, multiplier = offset + multiplier * o, multiplier * m
            joint = target
            seen.append(joint)
        return joint, multiplier, offset


def parse_urdf(path: str | pathlib.Path, package_dirs=(), collision_from_visual: bool = False) -> UrdfModel:
    """Parse and check a URDF (cached per path, modification time and package dirs).

    ``collision_from_visual``: a link without ``<collision>`` elements takes its ``<visual>``
    shapes as its collision geometry (their meshes are then required); its name is in the model's
    ``collision_from_visual``. For URDFs written for rendering (converted from MJCF, say), whose
    links carry no collision geometry."""
    path = pathlib.Path(path)
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        raise SceneError("URDF file cannot be read", file=str(path)) from None
    return _parse_cached(str(path), stamp, tuple(str(d) for d in package_dirs), bool(collision_from_visual))


@functools.cache
def _urdf_parser_py():
    """pytorch-kinematics' copy of urdf_parser_py, without pytorch-kinematics: importing
    ``pytorch_kinematics.urdf_parser_py`` runs the package's ``__init__`` first (torch,
    matplotlib: 2.8 s of `riskmppi scene`'s 4 s). Where pytorch-kinematics is loaded already,
    its own; else the same files under a private name (their imports are all relative)."""
    import importlib.util
    import sys

    if "pytorch_kinematics" in sys.modules:
        import pytorch_kinematics.urdf_parser_py as package

        return package
    name = "_riskmppi_urdf_parser_py"
    if name in sys.modules:
        return sys.modules[name]
    found = importlib.util.find_spec("pytorch_kinematics")
    if found is None or not found.submodule_search_locations:
        raise ImportError("pytorch-kinematics is not installed (it ships the URDF parser)")
    folder = pathlib.Path(next(iter(found.submodule_search_locations))) / "urdf_parser_py"
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    package = importlib.util.module_from_spec(spec)
    sys.modules[name] = package
    try:
        spec.loader.exec_module(package)
    except BaseException:
        del sys.modules[name]
        raise
    return package


# Elements riskmppi never reads, removed before urdf_parser_py sees them: its reflection layer
# refuses forms that ROS accepts (PR2's <transmission type="..."> with <rightActuator>/<flexJoint>,
# iCub's empty <texture/> in a material), which would refuse the whole robot over data a planner
# has no use for.
_IGNORED_ELEMENTS = ("transmission", "gazebo", "texture")


def _without_ignored_elements(text: bytes, file: str) -> bytes:
    """The URDF's bytes without ``_IGNORED_ELEMENTS`` (anywhere in the tree); malformed XML is
    refused here, naming the line."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise SceneError(f"not a valid URDF (XML: {exc})", file=file) from None
    removed = 0
    for parent in root.iter():
        for child in list(parent):
            if isinstance(child.tag, str) and child.tag.rsplit("}", 1)[-1] in _IGNORED_ELEMENTS:
                parent.remove(child)
                removed += 1
    return ET.tostring(root) if removed else text


@functools.lru_cache(maxsize=32)
def _parse_cached(
    path: str, stamp: int, package_dirs: tuple[str, ...], collision_from_visual: bool
) -> UrdfModel:
    parser = _urdf_parser_py()
    urdf_parser, xml_core = parser.urdf, parser.xml_reflection.core

    file = path
    text = _without_ignored_elements(pathlib.Path(path).read_bytes(), file)
    previous = xml_core.on_error
    xml_core.on_error = lambda message: None  # unknown tags (gazebo, dynamics K/D) are not errors here
    try:
        robot = urdf_parser.URDF.from_xml_string(text)
    except Exception as exc:  # lxml and the reflection layer raise many types for bad input
        # one line, all of it: the parser puts where on the first line and what on the next
        lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
        detail = " ".join(lines or [type(exc).__name__])[:300]
        raise SceneError(f"not a valid URDF ({detail})", file=file) from None
    finally:
        xml_core.on_error = previous
    resolver = _MeshResolver(pathlib.Path(path), [pathlib.Path(d) for d in package_dirs])

    links = tuple(link.name for link in robot.links)
    if not links:
        raise SceneError("URDF has no <link>", file=file)
    duplicates = sorted({n for n in links if links.count(n) > 1})
    if duplicates:
        raise SceneError(f"links {duplicates} are defined more than once", file=file)
    joints: dict[str, UrdfJoint] = {}
    parent_joint: dict[str, str] = {}
    for j in robot.joints:
        what = f"joint {j.name!r}"
        if j.name in joints:
            raise SceneError(f"{what} is defined more than once", file=file)
        if j.type not in _JOINT_TYPES:
            raise SceneError(
                f"{what}: unsupported type {j.type!r} (expected {', '.join(_JOINT_TYPES)})", file=file
            )
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in links:
                raise SceneError(f"{what}: {role} link {link!r} is not defined", file=file)
        if j.child in parent_joint:
            raise SceneError(
                f"{what}: link {j.child!r} already has parent joint {parent_joint[j.child]!r}", file=file
            )
        parent_joint[j.child] = j.name
        axis = np.asarray(j.axis if j.axis is not None else [1.0, 0.0, 0.0], dtype=np.float64)
        norm = float(np.linalg.norm(axis)) if axis.shape == (3,) and np.all(np.isfinite(axis)) else 0.0
        if j.type != "fixed" and norm < 1e-12:
            raise SceneError(f"{what}: axis must be 3 finite numbers, not all zero", file=file)
        limit = j.limit
        lower, upper = (-math.inf, math.inf) if j.type == "continuous" else (math.nan, math.nan)
        velocity = effort = math.inf
        if limit is not None:
            if j.type != "continuous":
                lower, upper = float(limit.lower), float(limit.upper)
            velocity = math.inf if limit.velocity is None else float(limit.velocity)
            effort = math.inf if limit.effort is None else float(limit.effort)
        mimic = None
        if j.mimic is not None:
            multiplier = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
            offset = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
            mimic = (str(j.mimic.joint), multiplier, offset)
        joints[j.name] = UrdfJoint(
            name=j.name,
            type=j.type,
            parent=j.parent,
            child=j.child,
            origin=_pose(j.origin, what, file),
            axis=axis / max(norm, 1e-300),
            lower=lower,
            upper=upper,
            velocity=velocity,
            effort=effort,
            mimic=mimic,
        )
    for joint in joints.values():
        if joint.mimic is None:
            continue
        seen, target = [joint.name], joint.mimic[0]
        while True:
            if target not in joints or joints[target].type == "fixed":
                raise SceneError(
                    f"joint {seen[-1]!r}: mimics {target!r}, which is no movable joint", file=file
                )
            if target in seen:
                raise SceneError(f"mimic joints form a cycle: {' -> '.join([*seen, target])}", file=file)
            seen.append(target)
            if joints[target].mimic is None:
                break
            target = joints[target].mimic[0]
    roots = [name for name in links if name not in parent_joint]
    if len(roots) != 1:
        raise SceneError(f"URDF must be one tree with one root link, found roots {roots}", file=file)
    collisions, visuals, from_visual = {}, {}, []
    for link in robot.links:
        collisions[link.name] = tuple(
            _geometry(c, f"link {link.name!r} collision", resolver, file, required=True)
            for c in link.collisions
            if c.geometry is not None
        )
        if collision_from_visual and not link.collisions:
            collisions[link.name] = tuple(
                _geometry(
                    v, f"link {link.name!r} visual (its collision geometry)", resolver, file, required=True
                )
                for v in link.visuals
                if v.geometry is not None
            )
            from_visual += [link.name] if collisions[link.name] else []
        visuals[link.name] = tuple(
            _geometry(v, f"link {link.name!r} visual", resolver, file, required=False)
            for v in link.visuals
            if v.geometry is not None
        )
    model = UrdfModel(
        path=pathlib.Path(path),
        name=robot.name or pathlib.Path(path).stem,
        links=links,
        root=roots[0],
        joints=joints,
        parent_joint=parent_joint,
        collisions=collisions,
        visuals=visuals,
        package_dirs=tuple(resolver.used),
        collision_from_visual=tuple(from_visual),
    )
    if len(model.topological_links()) != len(links):
        raise SceneError("URDF joints form a cycle", file=file)
    return model


def _positive(values, count: int, what: str, file: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (count,) or not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise SceneError(f"{what}: expected {count} positive finite numbers, got {values!r}", file=file)
    return array


def _geometry(element, what: str, resolver: _MeshResolver, file: str, required: bool) -> GeometryShape:
    urdf_parser = _urdf_parser_py().urdf
    pose = _pose(element.origin, what, file)
    g = element.geometry
    rgba = None
    material = getattr(element, "material", None)
    if material is not None and getattr(material, "color", None) is not None:
        rgba = tuple(float(v) for v in material.color.rgba)
    if isinstance(g, urdf_parser.Box):
        return GeometryShape("box", pose, _positive(g.size, 3, f"{what} box size", file), rgba=rgba)
    if isinstance(g, urdf_parser.Cylinder):
        size = _positive([g.radius, g.length], 2, f"{what} cylinder radius, length", file)
        return GeometryShape("cylinder", pose, size, rgba=rgba)
    if isinstance(g, urdf_parser.Capsule):
        size = _positive([g.radius, g.length], 2, f"{what} capsule radius, length", file)
        return GeometryShape("capsule", pose, size, rgba=rgba)
    if isinstance(g, urdf_parser.Sphere):
        return GeometryShape(
            "sphere", pose, _positive([g.radius], 1, f"{what} sphere radius", file), rgba=rgba
        )
    if isinstance(g, urdf_parser.Mesh):
        scale = np.ones(3) if g.scale is None else np.asarray(g.scale, dtype=np.float64).reshape(-1)
        if scale.shape == (1,):
            scale = np.repeat(scale, 3)
        if scale.shape != (3,) or not np.all(np.isfinite(scale)) or np.any(scale == 0):
            raise SceneError(f"{what}: mesh scale must be 3 finite non-zero numbers", file=file)
        mesh_path = resolver.resolve(str(g.filename or ""), what, required)
        return GeometryShape("mesh", pose, scale, mesh_path, uri=str(g.filename), rgba=rgba)
    raise SceneError(f"{what}: unsupported geometry {type(g).__name__}", file=file)


class _MeshResolver:
    """``package://``, ``file://``, absolute and relative mesh URIs -> existing files."""

    def __init__(self, urdf: pathlib.Path, package_dirs: list[pathlib.Path]):
        self.urdf = urdf.resolve()
        self.package_dirs = package_dirs
        self.used: list[pathlib.Path] = []

    def resolve(self, uri: str, what: str, required: bool) -> pathlib.Path | None:
        if uri.startswith("package://"):
            package, _, rest = uri[len("package://") :].partition("/")
            roots = [*self.package_dirs, *(a.parent for a in self.urdf.parents if a.name == package)]
            candidates = [(root, root / package / rest) for root in roots]
        elif uri.startswith("file://"):  # a URI: %20 is a space
            candidates = [(None, pathlib.Path(urllib.parse.unquote(uri[len("file://") :])))]
        else:
            candidates = [(None, self.urdf.parent / uri)]  # an absolute path stays absolute
        for root, candidate in candidates:
            if candidate.is_file():
                if root is not None and root not in self.used:
                    self.used.append(root)
                return candidate
        if not required:
            return None
        looked = ", ".join(str(c) for _, c in candidates) or "no package dir given"
        raise SceneError(f"{what}: mesh {uri!r} not found (looked in {looked})", file=str(self.urdf))

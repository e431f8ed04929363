"""Robot descriptions: which URDF, which joints are planned, limits, end effector, collision geometry.

A robot is named in a scene (``panda``, ``ur5e``) or given as a URDF path. ``load_robot`` returns a
``RobotDescription``; everything downstream (Warp kinematics, link ellipsoids, the Newton contact
model, the MPPI arm simulation) reads the robot only through it.

- ``panda``: Franka Emika Panda of the ``example-robot-data`` package (collision meshes as STL).
  The URDF's ``package://example-robot-data/...`` URIs resolve against ``package_dirs`` without any
  ROS environment. The two finger joints are locked (``locked_joints``); nq = 7.
- ``ur5e``: ``scenes/robots/ur5e.urdf``, written from the published UR5e DH parameters with
  primitive (cylinder, box) collision geometry and a rebar-tying tool whose tip ``nozzle_tcp`` is
  the end effector; nq = 6.
- a URDF path: every revolute/prismatic/continuous joint is planned, the deepest link is the end
  effector, every link with collision geometry gets an ellipsoid.

``RobotDescription.kinematic_chain()`` parses the URDF (``xml.etree``) into flat arrays for the
Warp kernels: the tree is folded into rigid *segments* (a segment is the root or a link moved by a
planned joint; fixed and locked joints are folded into constant offsets), so a forward-kinematics
pass costs one transform product per planned joint.

``RobotDescription.newton_urdf_arguments()`` gives the keyword arguments of
``newton.ModelBuilder.add_urdf`` for this robot; ``newton_joint_q(q)`` maps planned joints to
Newton's ``joint_q`` layout (locked joints at their value).
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
import pathlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError

__all__ = [
    "JOINT_FIXED",
    "JOINT_PRISMATIC",
    "JOINT_REVOLUTE",
    "BUILTIN_ROBOTS",
    "CollisionShape",
    "KinematicChain",
    "RobotDescription",
    "example_robot_data_share",
    "load_robot",
]

JOINT_FIXED, JOINT_REVOLUTE, JOINT_PRISMATIC = 0, 1, 2
BUILTIN_ROBOTS = ("panda", "ur5e")
ROBOTS_DIR = pathlib.Path(__file__).resolve().parent / "robots"


def example_robot_data_share() -> pathlib.Path:
    """The ``share`` folder that holds ``example-robot-data/`` (the ``package://`` root)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        share = pathlib.Path(dist.locate_file("cmeel.prefix/share"))
    except importlib.metadata.PackageNotFoundError:
        raise SceneError(
            "robot panda needs the example-robot-data package (pip install example-robot-data)"
        ) from None
    if not (share / "example-robot-data").is_dir():
        raise SceneError(f"example-robot-data is installed but {share / 'example-robot-data'} is missing")
    return share


def _rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _floats(text: str | None, count: int, default: float, what: str) -> np.ndarray:
    if text is None:
        return np.full(count, default, dtype=np.float64)
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise SceneError(f"{what}: expected {count} numbers, got {text!r}") from None
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise SceneError(f"{what}: expected {count} finite numbers, got {text!r}")
    return values


def _origin(element: ET.Element | None, what: str) -> np.ndarray:
    """4x4 transform of a URDF ``<origin xyz rpy>`` (identity when absent)."""
    T = np.eye(4)
    if element is not None:
        T[:3, :3] = _rpy_matrix(_floats(element.get("rpy"), 3, 0.0, f"{what} origin rpy"))
        T[:3, 3] = _floats(element.get("xyz"), 3, 0.0, f"{what} origin xyz")
    return T


@dataclass(frozen=True)
class CollisionShape:
    """One ``<collision>`` element: kind ``mesh|box|cylinder|sphere``, pose in the link frame (4x4).

    size: box (3,) full extents [m]; cylinder (radius, length) along local z [m]; sphere (radius,);
    mesh: scale (3,). mesh_path: the resolved mesh file (kind ``mesh`` only).
    """

    kind: str
    pose: np.ndarray
    size: np.ndarray
    mesh_path: pathlib.Path | None = None

    def hull_vertices(self) -> np.ndarray:
        """(V, 3) points in the LINK frame whose convex hull contains the shape [m].

        Curved primitives are replaced by circumscribing polytopes (a 32-gon of radius r / cos(pi/32)
        for cylinders, an icosphere scaled by 1 / its inradius for spheres), so anything convex that
        contains these points contains the true shape.
        """
        if self.kind == "mesh":
            import trimesh

            mesh = trimesh.load(self.mesh_path, force="mesh", process=False)
            local = np.asarray(mesh.vertices, dtype=np.float64) * self.size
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
        elif self.kind == "sphere":
            import trimesh

            ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            normals = ico.face_normals
            inradius = np.min(np.einsum("ij,ij->i", normals, ico.vertices[ico.faces[:, 0]]))
            local = np.asarray(ico.vertices) * (self.size[0] / inradius)
        else:  # pragma: no cover - parse step admits only the four kinds
            raise SceneError(f"unknown collision shape kind {self.kind!r}")
        return local @ self.pose[:3, :3].T + self.pose[:3, 3]


@dataclass(frozen=True)
class KinematicChain:
    """A URDF tree folded into rigid segments, as flat float64/int32 arrays for the Warp kernels.

    Segment s (0 = root, which does not move) follows its parent segment by
        X_s = X_parent[s] * origin[s] * motion(type[s], axis[s], value)
    with value = q[q_index[s]]; motion = rotation about axis [rad] (revolute) or translation along
    axis [m] (prismatic). Segments are in topological order (parents first).
    Link l sits at X_{link_segment[l]} * link_offset[l].

    segment_parent (S,) int32, segment_origin (S, 4, 4), segment_axis (S, 3) unit,
    segment_type (S,) int32, segment_q_index (S,) int32; link_names (L,), link_segment (L,) int32,
    link_offset (L, 4, 4); joint_names (nq,) planned joints in q order;
    segment_joint_origin_distance (S,) |translation of origin[s]| [m] (for motion bounds).
    """

    link_names: tuple[str, ...]
    link_segment: np.ndarray
    link_offset: np.ndarray
    segment_parent: np.ndarray
    segment_origin: np.ndarray
    segment_axis: np.ndarray
    segment_type: np.ndarray
    segment_q_index: np.ndarray
    joint_names: tuple[str, ...]

    @property
    def segment_count(self) -> int:
        return len(self.segment_parent)

    def link_index(self, name: str) -> int:
        try:
            return self.link_names.index(name)
        except ValueError:
            raise SceneError(f"robot has no link {name!r} (links: {', '.join(self.link_names)})") from None

    def forward_numpy(self, q: np.ndarray) -> np.ndarray:
        """Reference FK in float64: q (..., nq) [rad] -> link transforms (..., L, 4, 4)."""
        q = np.asarray(q, dtype=np.float64)
        batch = q.shape[:-1]
        S = self.segment_count
        X = np.zeros(batch + (S, 4, 4))
        X[..., 0, :, :] = np.eye(4)
        for s in range(1, S):
            motion = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()
            value = q[..., self.segment_q_index[s]]
            axis = self.segment_axis[s]
            if self.segment_type[s] == JOINT_REVOLUTE:
                K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
                sin, cos = np.sin(value)[..., None, None], np.cos(value)[..., None, None]
                motion[..., :3, :3] = np.eye(3) + sin * K + (1 - cos) * (K @ K)
            else:
                motion[..., :3, 3] = value[..., None] * axis
            X[..., s, :, :] = X[..., self.segment_parent[s], :, :] @ self.segment_origin[s] @ motion
        return X[..., self.link_segment, :, :] @ self.link_offset


@dataclass(frozen=True)
class RobotDescription:
    """Everything the planner needs to know about one manipulator.

    name: ``panda``, ``ur5e`` or the URDF's robot name. urdf_path: the URDF file.
    package_dirs: folders that ``package://NAME/...`` mesh URIs resolve against.
    joint_names: (nq,) planned joints, in the order of q. lower, upper: (nq,) position limits
    [rad or m]; velocity_limits: (nq,) [rad/s or m/s]; effort_limits: (nq,) [Nm or N].
    end_effector_link: link whose origin is the end-effector pose.
    ellipsoid_links: links that get a bounding ellipsoid; each ellipsoid also covers the geometry of
    links rigidly attached below it (fixed or locked joints) that are not themselves listed.
    locked_joints: joint name -> value for movable URDF joints that are not planned (Panda fingers).
    """

    name: str
    urdf_path: pathlib.Path
    package_dirs: tuple[pathlib.Path, ...]
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray
    effort_limits: np.ndarray
    end_effector_link: str
    ellipsoid_links: tuple[str, ...]
    locked_joints: dict[str, float] = field(default_factory=dict)

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    def newton_urdf_arguments(self) -> dict:
        """Keyword arguments for ``newton.ModelBuilder.add_urdf(**args)``: a fixed-base arm.

        Newton's ``joint_q`` then holds every movable URDF joint (planned and locked) in
        ``newton_joint_order()``; use ``newton_joint_q`` to fill it.
        """
        return {
            "source": str(self.urdf_path),
            "floating": False,
            "package_dirs": [str(p) for p in self.package_dirs],
            "enable_self_collisions": False,
        }

    def collision_urdf_text(self) -> str:
        """The URDF as XML text without ``<visual>`` elements and with every collision mesh file
        resolved to an absolute path: a lean ``source`` for ``add_urdf`` when thousands of worlds
        are replicated and only collisions matter (visual shapes would be copied to every world)."""
        import copy

        root = copy.deepcopy(self._root())
        for link in root.iter("link"):
            for visual in link.findall("visual"):
                link.remove(visual)
            for mesh in link.iter("mesh"):
                mesh.set(
                    "filename", str(self._resolve_mesh(mesh.get("filename", ""), f"link {link.get('name')}"))
                )
        return ET.tostring(root, encoding="unicode")

    def newton_joint_order(self) -> tuple[str, ...]:
        """Names of the movable URDF joints in document order (how Newton's URDF importer lays
        out ``joint_q`` for a serial arm)."""
        return tuple(j.get("name") for j in self._root().iter("joint") if j.get("type") != "fixed")

    def newton_joint_q(self, q: np.ndarray) -> np.ndarray:
        """(..., nq) planned joints -> (..., n_movable) Newton ``joint_q`` with locked joints filled."""
        q = np.asarray(q, dtype=np.float64)
        order = self.newton_joint_order()
        out = np.zeros(q.shape[:-1] + (len(order),))
        for k, name in enumerate(order):
            out[..., k] = (
                q[..., self.joint_names.index(name)] if name in self.joint_names else self.locked_joints[name]
            )
        return out

    def clip(self, q: np.ndarray) -> np.ndarray:
        """q clipped to the position limits, (..., nq)."""
        return np.clip(q, self.lower, self.upper)

    # -- URDF parsing -------------------------------------------------------------------------

    def _root(self) -> ET.Element:
        return _parse_urdf(str(self.urdf_path))

    def kinematic_chain(self) -> KinematicChain:
        """Fold the URDF tree into segments; see ``KinematicChain``."""
        return _build_chain(str(self.urdf_path), self.joint_names, tuple(sorted(self.locked_joints.items())))

    def collision_shapes(self, link: str) -> list[CollisionShape]:
        """The ``<collision>`` elements of one link, in that link's frame."""
        element = next((e for e in self._root().iter("link") if e.get("name") == link), None)
        if element is None:
            raise SceneError(f"link {link!r} not found", file=str(self.urdf_path))
        return [self._collision_shape(c, link) for c in element.findall("collision")]

    def ellipsoid_hull_vertices(self, link: str) -> np.ndarray:
        """(V, 3) points in ``link``'s frame whose hull contains the link's collision geometry and
        that of the rigidly attached links below it that are not ellipsoid links themselves."""
        chain = self.kinematic_chain()
        li = chain.link_index(link)
        T_link_inv = np.linalg.inv(chain.link_offset[li])
        points = []
        parents = {
            j.find("child").get("link"): j.find("parent").get("link") for j in self._root().iter("joint")
        }
        for other, name in enumerate(chain.link_names):
            if chain.link_segment[other] != chain.link_segment[li]:
                continue
            # The geometry belongs to the nearest ellipsoid link at or above it on this segment.
            owner = name
            while owner not in self.ellipsoid_links and owner in parents:
                owner = parents[owner]
            if owner != link:
                continue
            T = T_link_inv @ chain.link_offset[other]
            for shape in self.collision_shapes(name):
                v = shape.hull_vertices()
                points.append(v @ T[:3, :3].T + T[:3, 3])
        if not points:
            raise SceneError(f"ellipsoid link {link!r} has no collision geometry", file=str(self.urdf_path))
        return np.concatenate(points)

    def _collision_shape(self, element: ET.Element, link: str) -> CollisionShape:
        what = f"link {link} collision"
        pose = _origin(element.find("origin"), what)
        geometry = element.find("geometry")
        if geometry is None or len(geometry) == 0:
            raise SceneError(f"{what}: missing <geometry>", file=str(self.urdf_path))
        g = geometry[0]
        if g.tag == "box":
            return CollisionShape("box", pose, _floats(g.get("size"), 3, 0.0, f"{what} box size"))
        if g.tag == "cylinder":
            size = np.array([float(g.get("radius", "nan")), float(g.get("length", "nan"))])
            return CollisionShape("cylinder", pose, size)
        if g.tag == "sphere":
            return CollisionShape("sphere", pose, np.array([float(g.get("radius", "nan"))]))
        if g.tag == "mesh":
            scale = _floats(g.get("scale"), 3, 1.0, f"{what} mesh scale")
            return CollisionShape("mesh", pose, scale, self._resolve_mesh(g.get("filename", ""), what))
        raise SceneError(f"{what}: unsupported geometry <{g.tag}>", file=str(self.urdf_path))

    def _resolve_mesh(self, uri: str, what: str) -> pathlib.Path:
        if uri.startswith("package://"):
            rest = uri[len("package://") :]
            candidates = [pathlib.Path(d) / rest for d in self.package_dirs]
        elif uri.startswith("file://"):
            candidates = [pathlib.Path(uri[len("file://") :])]
        else:
            candidates = [self.urdf_path.parent / uri]
        for path in candidates:
            if path.is_file():
                return path
        raise SceneError(
            f"{what}: mesh {uri!r} not found (looked in {', '.join(map(str, candidates))})",
            file=str(self.urdf_path),
        )


def _parse_urdf(path: str) -> ET.Element:
    """Parsed URDF root, cached per (path, modification time)."""
    try:
        stamp = pathlib.Path(path).stat().st_mtime_ns
    except OSError:
        raise SceneError("URDF file cannot be read", file=path) from None
    return _parse_urdf_cached(path, stamp)


@functools.lru_cache(maxsize=16)
def _parse_urdf_cached(path: str, stamp: int) -> ET.Element:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SceneError(f"not a valid URDF (XML error: {exc})", file=path) from None
    if root.tag != "robot":
        raise SceneError(f"root element is <{root.tag}>, expected <robot>", file=path)
    return root


@functools.lru_cache(maxsize=16)
def _build_chain(
    path: str, joint_names: tuple[str, ...], locked: tuple[tuple[str, float], ...]
) -> KinematicChain:
    root = _parse_urdf(path)
    locked_values = dict(locked)
    joints = {}
    for j in root.iter("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise SceneError(f"joint {j.get('name')!r} lacks <parent> or <child>", file=path)
        joints[child.get("link")] = j
    links = [e.get("name") for e in root.iter("link")]
    roots = [name for name in links if name not in joints]
    if len(roots) != 1:
        raise SceneError(f"URDF must be one tree with one root link, found roots {roots}", file=path)
    children: dict[str, list[str]] = {}
    for child, j in joints.items():
        children.setdefault(j.find("parent").get("link"), []).append(child)
    # Breadth-first from the root: parents always come before their children.
    order, frontier = [], [roots[0]]
    while frontier:
        order.append(frontier.pop(0))
        frontier.extend(children.get(order[-1], []))
    missing = set(joint_names) - {j.get("name") for j in joints.values()}
    if missing:
        raise SceneError(f"planned joints {sorted(missing)} not in the URDF", file=path)

    seg_parent, seg_origin, seg_axis, seg_type, seg_q = [-1], [np.eye(4)], [np.zeros(3)], [JOINT_FIXED], [-1]
    link_segment, link_offset = {roots[0]: 0}, {roots[0]: np.eye(4)}
    for name in order[1:]:
        j = joints[name]
        jname, jtype = j.get("name"), j.get("type")
        parent = j.find("parent").get("link")
        what = f"joint {jname}"
        origin = link_offset[parent] @ _origin(j.find("origin"), what)
        axis = _floats(
            j.find("axis").get("xyz") if j.find("axis") is not None else None, 3, 0.0, f"{what} axis"
        )
        if j.find("axis") is None:
            axis = np.array([1.0, 0.0, 0.0])  # URDF default
        if jtype not in ("fixed", "revolute", "continuous", "prismatic"):
            raise SceneError(f"{what}: unsupported joint type {jtype!r}", file=path)
        if jtype != "fixed" and np.linalg.norm(axis) < 1e-12:
            raise SceneError(f"{what}: zero axis", file=path)
        axis = axis / max(np.linalg.norm(axis), 1e-300)
        if jtype != "fixed" and jname in joint_names:
            seg_parent.append(link_segment[parent])
            seg_origin.append(origin)
            seg_axis.append(axis)
            seg_type.append(JOINT_PRISMATIC if jtype == "prismatic" else JOINT_REVOLUTE)
            seg_q.append(joint_names.index(jname))
            link_segment[name], link_offset[name] = len(seg_parent) - 1, np.eye(4)
            continue
        motion = np.eye(4)
        if jtype != "fixed":
            if jname not in locked_values:
                raise SceneError(f"{what}: movable joint is neither planned nor locked", file=path)
            value = locked_values[jname]
            if jtype == "prismatic":
                motion[:3, 3] = value * axis
            else:
                K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
                motion[:3, :3] = np.eye(3) + math.sin(value) * K + (1 - math.cos(value)) * K @ K
        link_segment[name], link_offset[name] = link_segment[parent], origin @ motion
    return KinematicChain(
        link_names=tuple(order),
        link_segment=np.array([link_segment[n] for n in order], dtype=np.int32),
        link_offset=np.array([link_offset[n] for n in order]),
        segment_parent=np.array(seg_parent, dtype=np.int32),
        segment_origin=np.array(seg_origin),
        segment_axis=np.array(seg_axis),
        segment_type=np.array(seg_type, dtype=np.int32),
        segment_q_index=np.array(seg_q, dtype=np.int32),
        joint_names=tuple(joint_names),
    )


def _limits(root: ET.Element, joint_names: tuple[str, ...], path: str) -> tuple[np.ndarray, ...]:
    by_name = {j.get("name"): j for j in root.iter("joint")}
    rows = []
    for name in joint_names:
        j = by_name[name]
        limit = j.find("limit")
        if j.get("type") == "continuous":
            lower, upper = -math.pi * 2, math.pi * 2
        elif limit is None or limit.get("lower") is None or limit.get("upper") is None:
            raise SceneError(f"joint {name}: <limit lower upper> required", file=path)
        else:
            lower, upper = float(limit.get("lower")), float(limit.get("upper"))
        velocity = float(limit.get("velocity", "inf")) if limit is not None else math.inf
        effort = float(limit.get("effort", "inf")) if limit is not None else math.inf
        if not lower < upper or not velocity > 0:
            raise SceneError(f"joint {name}: limits must satisfy lower < upper, velocity > 0", file=path)
        rows.append((lower, upper, velocity, effort))
    table = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return table[:, 0], table[:, 1], table[:, 2], table[:, 3]


def _describe(name: str, urdf: pathlib.Path, package_dirs, joint_names, ee_link, ellipsoid_links, locked):
    root = _parse_urdf(str(urdf))
    lower, upper, velocity, effort = _limits(root, tuple(joint_names), str(urdf))
    robot = RobotDescription(
        name=name,
        urdf_path=urdf,
        package_dirs=tuple(pathlib.Path(p) for p in package_dirs),
        joint_names=tuple(joint_names),
        lower=lower,
        upper=upper,
        velocity_limits=velocity,
        effort_limits=effort,
        end_effector_link=ee_link,
        ellipsoid_links=tuple(ellipsoid_links),
        locked_joints=dict(locked),
    )
    chain = robot.kinematic_chain()
    for link in (ee_link, *ellipsoid_links):
        chain.link_index(link)
    return robot


def load_robot(
    name_or_path: str | pathlib.Path, base_dir: str | pathlib.Path | None = None
) -> RobotDescription:
    """Resolve ``panda``, ``ur5e`` or a URDF path (relative paths against ``base_dir``, e.g. the
    scene file's folder) to a ``RobotDescription``. Raises SceneError naming what is wrong."""
    text = str(name_or_path).strip()
    if text.lower() == "panda":
        share = example_robot_data_share()
        urdf = share / "example-robot-data/robots/panda_description/urdf/panda.urdf"
        return _describe(
            "panda",
            urdf,
            [share],
            [f"panda_joint{i}" for i in range(1, 8)],
            "panda_hand_tcp",
            [f"panda_link{i}" for i in range(1, 8)] + ["panda_hand"],
            {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
        )
    if text.lower() == "ur5e":
        joints = [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint",
        ]
        links = [
            "shoulder_link",
            "upper_arm_link",
            "forearm_link",
            "wrist_1_link",
            "wrist_2_link",
            "wrist_3_link",
            "rebar_tier_link",
        ]
        return _describe("ur5e", ROBOTS_DIR / "ur5e.urdf", [ROBOTS_DIR], joints, "nozzle_tcp", links, {})
    path = pathlib.Path(text).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = pathlib.Path(base_dir) / path
    if path.suffix.lower() != ".urdf":
        raise SceneError(f"robot {text!r}: expected one of {', '.join(BUILTIN_ROBOTS)} or a .urdf file path")
    if not path.is_file():
        raise SceneError(f"robot URDF {path} does not exist")
    root = _parse_urdf(str(path))
    movable = [
        j.get("name") for j in root.iter("joint") if j.get("type") in ("revolute", "continuous", "prismatic")
    ]
    if not movable:
        raise SceneError("URDF has no movable joint", file=str(path))
    chain = _build_chain(str(path), tuple(movable), ())
    # Deepest link (most joints from the root) is the end effector.
    depth = {chain.link_names[0]: 0}
    parents = {j.find("child").get("link"): j.find("parent").get("link") for j in root.iter("joint")}
    for name in chain.link_names[1:]:
        depth[name] = depth[parents[name]] + 1
    ee = max(chain.link_names, key=lambda n: depth[n])
    with_geometry = [e.get("name") for e in root.iter("link") if e.find("collision") is not None]
    ellipsoid_links = [n for n in with_geometry if chain.link_segment[chain.link_index(n)] != 0]
    return _describe(
        root.get("name") or path.stem,
        path.resolve(),
        [path.resolve().parent],
        movable,
        ee,
        ellipsoid_links,
        {},
    )

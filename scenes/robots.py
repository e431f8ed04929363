"""Robot descriptions: which URDF, which joints are planned, limits, end effector, collision geometry.

A robot is named in a scene (``panda``, ``ur5e``) or given as a URDF path. ``load_robot`` returns a
``RobotDescription``; everything downstream (Warp kinematics, link ellipsoids, the Newton contact
model, the MPPI arm simulation, the viewer) reads the robot only through it. URDF files are parsed
and checked by ``scenes.urdf`` (urdf_parser_py, the parser pytorch-kinematics ships).

- ``panda``: Franka Emika Panda of the ``example-robot-data`` package (collision meshes as STL).
  The two finger joints are locked; nq = 7.
- ``ur5e``: ``scenes/robots/ur5e.urdf``, written from the published UR5e DH parameters with
  primitive (cylinder, box) collision geometry and a rebar-tying tool whose tip ``nozzle_tcp`` is
  the end effector; nq = 6.
- a URDF path (any arm): ``end_effector`` (default: the deepest link, first in document order on a
  tie), ``joints`` (default: the movable, non-mimic joints on the path from the root to the end
  effector) and ``locked_joints`` (name -> value) choose what is planned. Every other movable
  joint is locked at its ``locked_joints`` value or at 0 (clipped into its limits). A mimic joint
  follows the joint it mimics (value = multiplier * value + offset), planned or locked. Every
  link with collision geometry that a planned joint moves gets an ellipsoid.

``RobotDescription.kinematic_chain()`` folds the tree into flat arrays for the Warp kernels: a
segment is the root or a link moved by a planned (or planned-mimic) joint; fixed and locked joints
are folded into constant offsets, so a forward-kinematics pass costs one transform product per
moving joint.

``RobotDescription.newton_urdf_arguments()`` gives the keyword arguments of
``newton.ModelBuilder.add_urdf``; ``newton_coordinates(builder)`` maps the planned joints onto the
joint coordinates Newton laid out (locked and mimic joints filled).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib.metadata
import math
import pathlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError
from .urdf import MOVABLE_TYPES, GeometryShape, UrdfModel, parse_urdf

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
    "load_scene_robot",
]

JOINT_FIXED, JOINT_REVOLUTE, JOINT_PRISMATIC = 0, 1, 2
BUILTIN_ROBOTS = ("panda", "ur5e")
ROBOTS_DIR = pathlib.Path(__file__).resolve().parent / "robots"
CollisionShape = GeometryShape  # one ``<collision>`` element (scenes.urdf.GeometryShape)
_CONTINUOUS_RANGE = 2 * math.pi  # planning range [rad] of a continuous joint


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


def _motion(joint_type: str, axis: np.ndarray, value: float) -> np.ndarray:
    motion = np.eye(4)
    if joint_type == "prismatic":
        motion[:3, 3] = value * axis
    elif joint_type in ("revolute", "continuous"):
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        motion[:3, :3] = np.eye(3) + math.sin(value) * K + (1 - math.cos(value)) * K @ K
    return motion


@dataclass(frozen=True)
class KinematicChain:
    """A URDF tree folded into rigid segments, as flat float64/int32 arrays for the Warp kernels.

    Segment s (0 = root, which does not move) follows its parent segment by
        X_s = X_parent[s] * origin[s] * motion(type[s], axis[s], value_s)
    with value_s = scale[s] * q[q_index[s]] + offset[s] (scale 1, offset 0 for a planned joint;
    a mimic joint's multiplier and offset for a joint that mimics a planned one); motion = rotation
    about axis [rad] (revolute) or translation along axis [m] (prismatic). Segments are in
    topological order (parents first). Link l sits at X_{link_segment[l]} * link_offset[l].

    segment_parent (S,) int32, segment_origin (S, 4, 4), segment_axis (S, 3) unit,
    segment_type (S,) int32, segment_q_index (S,) int32, segment_scale (S,), segment_offset (S,);
    link_names (L,), link_segment (L,) int32, link_offset (L, 4, 4); joint_names (nq,) planned
    joints in q order.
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
    segment_scale: np.ndarray | None = None
    segment_offset: np.ndarray | None = None

    def __post_init__(self):
        S = len(self.segment_parent)
        if self.segment_scale is None:
            object.__setattr__(self, "segment_scale", np.ones(S))
        if self.segment_offset is None:
            object.__setattr__(self, "segment_offset", np.zeros(S))

    @property
    def segment_count(self) -> int:
        return len(self.segment_parent)

    def link_index(self, name: str) -> int:
        try:
            return self.link_names.index(name)
        except ValueError:
            raise SceneError(f"robot has no link {name!r} (links: {', '.join(self.link_names)})") from None

    @functools.cached_property
    def _rotation_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(S, 3, 3) K and K K of each segment's axis (Rodrigues), and the (S,) revolute mask."""
        a = self.segment_axis
        zero = np.zeros(len(a))
        K = np.stack([zero, -a[:, 2], a[:, 1], a[:, 2], zero, -a[:, 0], -a[:, 1], a[:, 0], zero], axis=-1)
        K = K.reshape(-1, 3, 3)
        return K, K @ K, self.segment_type == JOINT_REVOLUTE

    def forward_numpy(self, q: np.ndarray) -> np.ndarray:
        """Reference FK in float64: q (..., nq) [rad] -> link transforms (..., L, 4, 4).

        Every segment's motion at once (Rodrigues' formula for a revolute joint, a translation
        along the axis for a prismatic one), composed with its origin in one batched product;
        then one 4 x 4 product per segment down the tree (the gate calls this twice a step)."""
        q = np.asarray(q, dtype=np.float64)
        batch = q.shape[:-1]
        S = self.segment_count
        K, KK, revolute = self._rotation_tables
        value = (
            self.segment_scale * q[..., np.maximum(self.segment_q_index, 0)] + self.segment_offset
        )  # (..., S)
        motion = np.zeros(batch + (S, 4, 4))
        motion[..., 3, 3] = 1.0
        sin = np.where(revolute, np.sin(value), 0.0)[..., None, None]
        one_minus_cos = np.where(revolute, 1.0 - np.cos(value), 0.0)[..., None, None]
        motion[..., :3, :3] = np.eye(3) + sin * K + one_minus_cos * KK
        motion[..., :3, 3] = np.where(revolute[:, None], 0.0, value[..., None] * self.segment_axis)
        local = self.segment_origin @ motion  # (..., S, 4, 4)
        X = np.empty(batch + (S, 4, 4))
        X[..., 0, :, :] = np.eye(4)
        for s in range(1, S):
            X[..., s, :, :] = X[..., self.segment_parent[s], :, :] @ local[..., s, :, :]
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
    locked_joints: joint name -> value [rad | m] of every movable URDF joint that is neither
    planned nor follows a planned joint (mimic joints of locked joints included).
    mimic_joints: joint name -> (planned joint, multiplier, offset) of the joints that follow a
    planned joint.
    collision_from_visual: links without ``<collision>`` take their ``<visual>`` shapes as their
    collision geometry (the scene's ``riskmppi:collisionFromVisual``; see ``scenes.urdf.parse_urdf``).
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
    mimic_joints: dict[str, tuple[str, float, float]] = field(default_factory=dict)
    collision_from_visual: bool = False

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    @property
    def urdf(self) -> UrdfModel:
        """The parsed URDF (cached)."""
        return parse_urdf(self.urdf_path, self.package_dirs, self.collision_from_visual)

    def newton_urdf_arguments(self, collisions: bool = True) -> dict:
        """Keyword arguments for ``newton.ModelBuilder.add_urdf(**args)``: a fixed-base arm from
        ``collision_urdf_text`` (no visual shapes; with ``collisions=False`` no shapes at all, for
        dynamics without contacts: the URDF's inertials give the masses, and Newton need not
        process meshes of hundreds of thousands of triangles). Fill Newton's ``joint_q`` with
        ``newton_coordinates``."""
        return {
            "source": self.collision_urdf_text(collisions),
            "floating": False,
            "package_dirs": [str(p) for p in self.package_dirs],
            "enable_self_collisions": False,
        }

    def collision_urdf_text(self, collisions: bool = True) -> str:
        """The URDF as XML text for Newton: no ``<visual>`` or ``<transmission>`` elements (nor
        ``<collision>`` with ``collisions=False``), every
        collision mesh file as an absolute path, and capsules given Newton's ``height`` attribute
        (URDF capsules have ``length``). A lean ``source`` when thousands of worlds are replicated
        and only collisions matter (visual shapes would be copied to every world)."""
        model = self.urdf
        root = copy.deepcopy(_xml_root(str(self.urdf_path)))
        for element in root.findall("transmission"):
            root.remove(element)
        for link in root.findall("link"):
            if collisions and link.get("name") in model.collision_from_visual:
                for element in link.findall("visual"):  # its visual shapes are its collisions
                    element.tag = "collision"
                    for material in element.findall("material"):
                        element.remove(material)
            for element in link.findall("visual") + ([] if collisions else link.findall("collision")):
                link.remove(element)
            shapes = iter(model.collisions.get(link.get("name"), ()))
            for collision in link.findall("collision"):
                geometry = collision.find("geometry")
                if geometry is None or len(geometry) == 0:
                    continue
                shape = next(shapes)
                if shape.kind == "mesh":
                    geometry[0].set("filename", str(shape.mesh_path))
                elif shape.kind == "capsule":
                    geometry[0].set("height", repr(float(shape.size[1])))
        return ET.tostring(root, encoding="unicode")

    def newton_joint_names(self, builder) -> tuple[str, ...]:
        """URDF names of the joints behind Newton's joint coordinates, in coordinate order."""
        names = []
        starts = list(builder.joint_q_start) + [builder.joint_coord_count]
        for j, label in enumerate(builder.joint_label):
            count = starts[j + 1] - starts[j]
            if count == 0:
                continue
            name = str(label).rsplit("/", 1)[-1]
            if count != 1 or name not in self.urdf.joints:
                raise SceneError(
                    f"Newton made joint {label!r} with {count} coordinates; expected 1-dof URDF joints",
                    file=str(self.urdf_path),
                )
            names.append(name)
        return tuple(names)

    def newton_coordinates(self, builder) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Map q onto the joint coordinates of one robot in a ``newton.ModelBuilder`` (after
        ``add_urdf(**newton_urdf_arguments())``): coordinate k = scale[k] * q[source[k]] + offset[k]
        (source -1 for a locked joint: coordinate = offset). Returns source (C,) int32,
        scale (C,), offset (C,) float64. Raises SceneError when Newton's joints differ."""
        rows = []  # (source, scale, offset) per coordinate
        for name in self.newton_joint_names(builder):
            if name in self.joint_names:
                rows.append((self.joint_names.index(name), 1.0, 0.0))
            elif name in self.mimic_joints:
                master, multiplier, constant = self.mimic_joints[name]
                rows.append((self.joint_names.index(master), multiplier, constant))
            else:
                rows.append((-1, 0.0, self.locked_joints[name]))
        table = np.array(rows, dtype=np.float64).reshape(-1, 3)
        return table[:, 0].astype(np.int32), table[:, 1], table[:, 2]

    def clip(self, q: np.ndarray) -> np.ndarray:
        """q clipped to the position limits, (..., nq)."""
        return np.clip(q, self.lower, self.upper)

    def kinematic_chain(self) -> KinematicChain:
        """Fold the URDF tree into segments; see ``KinematicChain``."""
        return _build_chain(
            str(self.urdf_path),
            tuple(str(p) for p in self.package_dirs),
            self.joint_names,
            tuple(sorted(self.locked_joints.items())),
            tuple(sorted(self.mimic_joints.items())),
        )

    def reach(self) -> float:
        """An upper bound [m] on |p_ee(q)| over every q within the limits, p_ee the end effector's
        origin in the base frame.

        The smaller of two bounds, walked from the end effector up. The sum of the joint origins'
        offsets on the path from the root, the link's offset and each prismatic joint's largest
        travel (rotations keep lengths). And a ball holding the points the end effector can take in
        each joint's frame: a rotation about the joint's axis sweeps it into a ball centred on the
        axis, wider by the centre's distance from it (an offset along the axis adds nothing: the
        Panda's flange and hand), a prismatic joint moves it along the axis (wider by half its
        travel), and the joint's origin moves it into the parent's frame.
        """
        chain = self.kinematic_chain()
        link = chain.link_index(self.end_effector_link)
        centre, radius = np.array(chain.link_offset[link][:3, 3], dtype=float), 0.0
        total = float(np.linalg.norm(centre))
        s = int(chain.link_segment[link])
        while s > 0:
            u = np.asarray(chain.segment_axis[s], dtype=float)
            total += float(np.linalg.norm(chain.segment_origin[s][:3, 3]))
            if chain.segment_type[s] == JOINT_PRISMATIC:
                i = int(chain.segment_q_index[s])
                ends = (
                    chain.segment_scale[s] * np.array([self.lower[i], self.upper[i]])
                    + chain.segment_offset[s]
                )
                total += float(np.abs(ends).max())
                centre = centre + 0.5 * float(ends.min() + ends.max()) * u
                radius += 0.5 * float(ends.max() - ends.min())
            else:
                along = float(centre @ u) * u
                radius += float(np.linalg.norm(centre - along))
                centre = along
            origin = chain.segment_origin[s]
            centre = origin[:3, 3] + origin[:3, :3] @ centre
            s = int(chain.segment_parent[s])
        return min(total, float(np.linalg.norm(centre)) + radius)

    def prismatic_joints(self) -> list[str]:
        """The planned joints that are prismatic (their values are metres, not radians)."""
        return [j for j in self.joint_names if self.urdf.joints[j].type == "prismatic"]

    def collision_shapes(self, link: str) -> list[GeometryShape]:
        """The ``<collision>`` elements of one link, in that link's frame."""
        if link not in self.urdf.collisions:
            raise SceneError(f"link {link!r} not found", file=str(self.urdf_path))
        return list(self.urdf.collisions[link])

    def ellipsoid_hull_vertices(self, link: str) -> np.ndarray:
        """(V, 3) points in ``link``'s frame whose hull contains the link's collision geometry and
        that of the rigidly attached links below it that are not ellipsoid links themselves."""
        chain = self.kinematic_chain()
        model = self.urdf
        li = chain.link_index(link)
        T_link_inv = np.linalg.inv(chain.link_offset[li])
        points = []
        for other, name in enumerate(chain.link_names):
            if chain.link_segment[other] != chain.link_segment[li]:
                continue
            # The geometry belongs to the nearest ellipsoid link at or above it on this segment.
            owner = name
            while owner not in self.ellipsoid_links and owner in model.parent_joint:
                owner = model.joints[model.parent_joint[owner]].parent
            if owner != link:
                continue
            T = T_link_inv @ chain.link_offset[other]
            for shape in self.collision_shapes(name):
                v = shape.hull_vertices()
                points.append(v @ T[:3, :3].T + T[:3, 3])
        if not points:
            raise SceneError(f"ellipsoid link {link!r} has no collision geometry", file=str(self.urdf_path))
        return np.concatenate(points)


@functools.lru_cache(maxsize=16)
def _xml_root(path: str) -> ET.Element:
    return ET.parse(path).getroot()


@functools.lru_cache(maxsize=32)
def _build_chain(
    path: str,
    package_dirs: tuple[str, ...],
    joint_names: tuple[str, ...],
    locked: tuple[tuple[str, float], ...],
    mimic: tuple[tuple[str, tuple[str, float, float]], ...],
) -> KinematicChain:
    model = parse_urdf(path, package_dirs)
    locked_values, mimic_of = dict(locked), dict(mimic)
    order = model.topological_links()
    seg_parent, seg_origin, seg_axis, seg_type = [-1], [np.eye(4)], [np.zeros(3)], [JOINT_FIXED]
    seg_q, seg_scale, seg_offset = [-1], [1.0], [0.0]
    link_segment, link_offset = {model.root: 0}, {model.root: np.eye(4)}
    for name in order[1:]:
        joint = model.joints[model.parent_joint[name]]
        origin = link_offset[joint.parent] @ joint.origin
        moving = joint.type != "fixed" and (joint.name in joint_names or joint.name in mimic_of)
        if moving:
            master, multiplier, constant = mimic_of.get(joint.name, (joint.name, 1.0, 0.0))
            seg_parent.append(link_segment[joint.parent])
            seg_origin.append(origin)
            seg_axis.append(joint.axis)
            seg_type.append(JOINT_PRISMATIC if joint.type == "prismatic" else JOINT_REVOLUTE)
            seg_q.append(joint_names.index(master))
            seg_scale.append(multiplier)
            seg_offset.append(constant)
            link_segment[name], link_offset[name] = len(seg_parent) - 1, np.eye(4)
            continue
        motion = np.eye(4)
        if joint.type != "fixed":
            if joint.name not in locked_values:
                raise SceneError(
                    f"joint {joint.name!r}: movable joint is neither planned nor locked", file=path
                )
            motion = _motion(joint.type, joint.axis, locked_values[joint.name])
        link_segment[name], link_offset[name] = link_segment[joint.parent], origin @ motion
    return KinematicChain(
        link_names=order,
        link_segment=np.array([link_segment[n] for n in order], dtype=np.int32),
        link_offset=np.array([link_offset[n] for n in order]),
        segment_parent=np.array(seg_parent, dtype=np.int32),
        segment_origin=np.array(seg_origin),
        segment_axis=np.array(seg_axis),
        segment_type=np.array(seg_type, dtype=np.int32),
        segment_q_index=np.array(seg_q, dtype=np.int32),
        joint_names=tuple(joint_names),
        segment_scale=np.array(seg_scale),
        segment_offset=np.array(seg_offset),
    )


def _limits(model: UrdfModel, joint_names: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    rows = []
    for name in joint_names:
        joint = model.joints[name]
        lower, upper = joint.lower, joint.upper
        if joint.type == "continuous":
            lower, upper = -_CONTINUOUS_RANGE, _CONTINUOUS_RANGE
        if math.isnan(lower) and math.isnan(upper):
            raise SceneError(
                f"joint {name!r}: {joint.type} joint has no <limit lower=... upper=...> (the URDF "
                "spec requires one for revolute and prismatic joints; a planned joint needs its range)",
                file=str(model.path),
            )
        if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
            raise SceneError(
                f"joint {name!r}: needs <limit lower upper> with lower < upper, got {lower}, {upper}",
                file=str(model.path),
            )
        if not joint.velocity > 0:
            raise SceneError(
                f"joint {name!r}: limit velocity must be > 0, got {joint.velocity}", file=str(model.path)
            )
        rows.append((lower, upper, joint.velocity, joint.effort))
    table = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return table[:, 0], table[:, 1], table[:, 2], table[:, 3]


def _describe(
    name: str,
    urdf: pathlib.Path,
    package_dirs,
    end_effector: str | None = None,
    joints=None,
    locked: dict[str, float] | None = None,
    ellipsoid_links=None,
    collision_from_visual: bool = False,
) -> RobotDescription:
    """Resolve the planned joints, locked joints, mimic joints and ellipsoid links of a URDF."""
    model = parse_urdf(urdf, package_dirs, collision_from_visual)
    file = str(urdf)
    movable = [j for j in model.joints.values() if j.type in MOVABLE_TYPES]
    if not movable:
        raise SceneError("URDF has no movable joint", file=file)
    order = model.topological_links()
    if end_effector is None:
        depth = {link: len(model.path_joints(link)) for link in order}
        end_effector = max(model.links, key=lambda link: depth[link])
    elif end_effector not in model.links:
        raise SceneError(
            f"end effector: URDF has no link {end_effector!r}{_closest(end_effector, model.links)} "
            f"(links: {', '.join(model.links)})",
            file=file,
        )
    locked = dict(locked or {})
    if joints is None:  # the chain's joints, less those the scene locks
        joints = [
            j
            for j in model.path_joints(end_effector)
            if model.joints[j].type in MOVABLE_TYPES and model.joints[j].mimic is None and j not in locked
        ]
        if not joints:
            raise SceneError(
                f"no movable joint between root {model.root!r} and end effector {end_effector!r}"
                + (" that is not locked" if locked else ""),
                file=file,
            )
    joints = tuple(joints)
    for role, names in (("planned", joints), ("locked", tuple(locked))):
        for joint in names:
            if joint not in model.joints:
                raise SceneError(
                    f"{role} joint {joint!r} is not a joint of the URDF{_closest(joint, model.joints)}", file=file
                )
            if model.joints[joint].type not in MOVABLE_TYPES:
                raise SceneError(
                    f"{role} joint {joint!r} is {model.joints[joint].type}, not movable", file=file
                )
    repeated = sorted({j for j in joints if joints.count(j) > 1} | (set(joints) & set(locked)))
    if repeated:
        raise SceneError(f"joints {repeated} are listed twice (planned joints are not locked)", file=file)
    for joint in joints:
        if model.joints[joint].mimic is not None:
            raise SceneError(
                f"planned joint {joint!r} mimics {model.joints[joint].mimic[0]!r}: plan that joint instead",
                file=file,
            )
    chain_joints = [j for j in model.path_joints(end_effector) if model.joints[j].type in MOVABLE_TYPES]
    if not any(j in joints or model.mimic_source(j)[0] in joints for j in chain_joints):
        raise SceneError(
            f"no planned joint moves the end effector {end_effector!r} (the movable joints from the root to it: "
            f"{', '.join(chain_joints) or 'none'}): plan some of them (riskmppi:joints) or choose another end effector",
            file=file,
        )
    for joint, value in locked.items():
        if not math.isfinite(float(value)):
            raise SceneError(f"locked joint {joint!r}: value must be finite, got {value}", file=file)
        limits = model.joints[joint]
        bounded = limits.type != "continuous" and math.isfinite(limits.lower) and math.isfinite(limits.upper)
        if bounded and not limits.lower - 1e-9 <= float(value) <= limits.upper + 1e-9:
            raise SceneError(
                f"locked joint {joint!r}: value {distinct_digits(float(value), limits.lower, limits.upper)} is outside "
                f"its limits [{distinct_digits(limits.lower, float(value))}, {distinct_digits(limits.upper, float(value))}]",
                file=file,
            )
    values, mimic = {}, {}
    for joint in movable:
        if joint.name in joints:
            continue
        master, multiplier, offset = model.mimic_source(joint.name)
        if master in joints:
            if joint.name in locked:
                raise SceneError(f"locked joint {joint.name!r} mimics planned joint {master!r}", file=file)
            mimic[joint.name] = (master, multiplier, offset)
            continue
        if joint.name in locked and joint.mimic is None:
            values[joint.name] = float(locked[joint.name])
            continue
        base = locked.get(master)
        if base is None:
            source = model.joints[master]
            limited = (
                source.type != "continuous" and math.isfinite(source.lower) and math.isfinite(source.upper)
            )
            base = float(np.clip(0.0, source.lower, source.upper)) if limited else 0.0
        value = multiplier * float(base) + offset
        if joint.name in locked and abs(float(locked[joint.name]) - value) > 1e-9:
            raise SceneError(
                f"locked joint {joint.name!r} mimics {master!r}: its value is {value:g}, not {locked[joint.name]:g}",
                file=file,
            )
        values[joint.name] = value
    lower, upper, velocity, effort = _limits(model, joints)
    robot = RobotDescription(
        name=name,
        urdf_path=pathlib.Path(urdf),
        package_dirs=tuple(pathlib.Path(p) for p in package_dirs),
        joint_names=joints,
        lower=lower,
        upper=upper,
        velocity_limits=velocity,
        effort_limits=effort,
        end_effector_link=end_effector,
        ellipsoid_links=(),
        locked_joints=values,
        mimic_joints=mimic,
        collision_from_visual=bool(collision_from_visual),
    )
    chain = robot.kinematic_chain()
    if ellipsoid_links is None:
        # A link on the root segment never moves; a link without collision geometry has no ellipsoid.
        ellipsoid_links = [
            link
            for link in order
            if model.collisions[link] and chain.link_segment[chain.link_index(link)] != 0
        ]
    for link in (end_effector, *ellipsoid_links):
        chain.link_index(link)
    return dataclasses.replace(robot, ellipsoid_links=tuple(ellipsoid_links))


def distinct_digits(value: float, *others: float) -> str:
    """``value`` with as many digits (4 to 17) as it takes to tell it from ``others`` (a start of
    -0.1920 against a limit of -0.19198 read "-0.192 not in [-0.192, ...]")."""
    for digits in range(4, 18):
        text = f"{value:.{digits}g}"
        if all(text != f"{other:.{digits}g}" for other in others if other != value):
            return text
    return repr(value)


def _closest(name: str, names) -> str:
    """', did you mean X?' for the nearest of ``names`` to a misspelled ``name``, or ''."""
    import difflib

    names = list(names)
    same = [n for n in names if n.lower() == name.lower()]  # a case slip ('pZ' for 'pz')
    match = same or difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    return f"; did you mean {match[0]!r}?" if match else ""


def load_robot(
    name_or_path: str | pathlib.Path,
    base_dir: str | pathlib.Path | None = None,
    *,
    end_effector: str | None = None,
    joints=None,
    locked_joints: dict[str, float] | None = None,
    collision_from_visual: bool = False,
) -> RobotDescription:
    """Resolve ``panda``, ``ur5e`` or a URDF path (relative paths against ``base_dir``, e.g. the
    scene file's folder) to a ``RobotDescription``. ``end_effector``, ``joints``,
    ``locked_joints`` and ``collision_from_visual`` (see the module docstring) apply to URDF
    paths. Raises SceneError naming what is wrong."""
    text = str(name_or_path).strip()
    if text.lower() in BUILTIN_ROBOTS:
        if end_effector is not None or joints is not None or locked_joints or collision_from_visual:
            raise SceneError(
                f"robot {text.lower()}: endEffector, joints, lockedJoints and collisionFromVisual apply "
                "to URDF robots only "
                "(give the URDF path to choose them)"
            )
    if text.lower() == "panda":
        share = example_robot_data_share()
        urdf = share / "example-robot-data/robots/panda_description/urdf/panda.urdf"
        return _describe(
            "panda",
            urdf,
            [share],
            "panda_hand_tcp",
            [f"panda_joint{i}" for i in range(1, 8)],
            {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0},
            [f"panda_link{i}" for i in range(1, 8)] + ["panda_hand"],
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
        return _describe("ur5e", ROBOTS_DIR / "ur5e.urdf", [ROBOTS_DIR], "nozzle_tcp", joints, {}, links)
    path = pathlib.Path(text).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = pathlib.Path(base_dir) / path
    if path.suffix.lower() != ".urdf":
        raise SceneError(f"robot {text!r}: expected one of {', '.join(BUILTIN_ROBOTS)} or a .urdf file path")
    if not path.is_file():
        raise SceneError(f"robot URDF {path} does not exist")
    path = path.resolve()
    share = []
    try:
        share = [example_robot_data_share()]
    except SceneError:
        pass
    model = parse_urdf(path, share, collision_from_visual)
    return _describe(
        model.name,
        path,
        model.package_dirs,
        end_effector,
        joints,
        locked_joints,
        collision_from_visual=collision_from_visual,
    )


def load_scene_robot(scene, check_geometry: bool = True) -> RobotDescription:
    """The robot of a ``scenes.Scene`` with its ``end_effector``, ``joints``, ``locked_joints`` and
    ``collision_from_visual``. Raises SceneError (``geometry_problem``, unless ``check_geometry``
    is False) where the scene has obstacles and no link the planned joints move has collision
    geometry."""
    base_dir = None if scene.path is None else pathlib.Path(scene.path).parent
    robot = load_robot(
        scene.robot,
        base_dir,
        end_effector=getattr(scene, "end_effector", None),
        joints=getattr(scene, "joints", None),
        locked_joints=getattr(scene, "locked_joints", None),
        collision_from_visual=bool(getattr(scene, "collision_from_visual", False)),
    )
    problem = geometry_problem(robot, scene) if check_geometry else None
    if problem is not None:
        raise SceneError(problem, file=str(robot.urdf_path))
    return robot


def visual_only_links(robot: RobotDescription) -> tuple[str, ...]:
    """Links that the planned joints move which have ``<visual>`` shapes but no ``<collision>``
    ones: drawn, yet not kept off the obstacles (no ellipsoid covers them). Empty with
    ``collision_from_visual``, which gives them their visual shapes. Links with no geometry at
    all (frames, the placeholder bodies of converted models) are not listed."""
    model, chain = robot.urdf, robot.kinematic_chain()
    return tuple(
        link
        for link in chain.link_names
        if chain.link_segment[chain.link_index(link)] != 0
        and model.visuals.get(link)
        and not model.collisions.get(link)
    )


def visual_only_note(robot: RobotDescription) -> str | None:
    """One line about ``visual_only_links``, or None where there are none."""
    links = visual_only_links(robot)
    if not links:
        return None
    return (
        f"link(s) {', '.join(links)} of {robot.name} have <visual> but no <collision> shapes: they are not kept "
        "off the obstacles (riskmppi:collisionFromVisual = true uses their visual shapes)"
    )


def idle_joints(robot: RobotDescription) -> tuple[str, ...]:
    """Planned joints that do not move the end effector (off its chain from the root, e.g. a
    head pan): MPPI's goal cost cannot steer them, so they only wander (the gate still certifies
    every link they move)."""
    on_chain = set(robot.urdf.path_joints(robot.end_effector_link))
    return tuple(j for j in robot.joint_names if j not in on_chain)


def robot_notes(robot: RobotDescription, scene) -> list[str]:
    """One line per thing a user should know before planning with ``robot`` in ``scene``: links
    drawn but not guarded (``visual_only_note``, where there are obstacles) and ``idle_joints``."""
    notes = [visual_only_note(robot)] if scene.obstacles else []
    idle = idle_joints(robot)
    if idle:
        notes.append(
            f"planned joint(s) {', '.join(idle)} do not move the end effector {robot.end_effector_link} (not on its "
            "chain from the root): the goal cannot steer them; lock them (riskmppi:lockedJoints) unless meant"
        )
    return [n for n in notes if n]


def goal_reach_problem(robot: RobotDescription, goal, goal_radius: float) -> str | None:
    """Why a goal sphere lies entirely beyond the arm's reach (``RobotDescription.reach``, an
    upper bound from the base at the world origin), or None: planning could only run out of steps."""
    goal = np.asarray(goal, dtype=float)
    distance, reach = float(np.linalg.norm(goal)), robot.reach()
    if distance - goal_radius <= reach:
        return None
    where = ", ".join(f"{v:g}" for v in goal)
    return (
        f"goal ({where}) is {distance:.3g} m from the base of {robot.name}, beyond its reach "
        f"(at most {reach:.3g} m to {robot.end_effector_link}, goal radius {goal_radius:g} m)"
    )


def mesh_problem(robot: RobotDescription, scene) -> str | None:
    """Why a collision mesh of a link that gets an ellipsoid cannot be used (empty, garbled,
    unreadable: the ``SceneError`` its ellipsoid would raise at plan time), or None. The built-in
    robots' meshes are not read (they ship with their package, and reading Panda's takes 0.7 s);
    without obstacles no ellipsoid is built, so none is needed."""
    if str(scene.robot).strip().lower() in BUILTIN_ROBOTS or not getattr(scene, "obstacles", None):
        return None
    for link in robot.ellipsoid_links:
        try:
            robot.ellipsoid_hull_vertices(link)
        except (SceneError, OSError) as exc:
            return f"link {link!r}: {exc}"
    return None


def geometry_problem(robot: RobotDescription, scene) -> str | None:
    """Why ``robot`` cannot plan among ``scene``'s obstacles, or None: no link that its planned
    joints move has collision geometry, so no part of the arm could be kept off them (every
    certificate would hold of nothing). Without obstacles there is nothing to keep off."""
    if robot.ellipsoid_links or not getattr(scene, "obstacles", None):
        return None
    if robot.collision_from_visual:
        fix = "nor <visual> shapes: add <collision> elements to the URDF"
    else:
        fix = (
            "geometry: add <collision> elements to the URDF, or set riskmppi:collisionFromVisual = true "
            "in the scene to use their <visual> shapes"
        )
    return f"no link that the planned joints ({', '.join(robot.joint_names)}) move has <collision> {fix}"

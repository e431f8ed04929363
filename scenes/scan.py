"""Scanned geometry: read a mesh or point cloud, validate it, and sample its surface.

Formats: OBJ, PLY, STL, GLB/GLTF, OFF (through trimesh), USD (``.usd``, ``.usda``, ``.usdc``:
every visible Mesh and Points prim, instances included, in world coordinates) and text point
clouds (``TEXT_SUFFIXES``); every mesh and cloud of a file is read. Coordinates are metres.
Every problem with the file (missing, empty, unreadable, no geometry, non-finite or absurd
coordinates, too large) is one SceneError naming the file and what is wrong.

``scan_pieces`` splits a scan into its connected pieces (a mesh's face components, a point
cloud's clusters separated by gaps), so that the fit never counts the space between two separate
objects as solid.
"""

from __future__ import annotations

import math
import os
import pathlib
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

__all__ = [
    "Scan",
    "ScanPieces",
    "read_scan",
    "scan_pieces",
    "MAX_SCAN_BYTES",
    "MAX_SCAN_VERTICES",
    "MAX_COORDINATE",
    "MAX_EXTENT",
    "UNITS",
    "UP_AXES",
]

#: Larger files are refused before they are read (a phone scan is tens of MB).
MAX_SCAN_BYTES = 512 * 1024 * 1024
#: More vertices than this are refused (decimate the scan first).
MAX_SCAN_VERTICES = 2_000_000
#: Coordinates beyond this many metres are refused (millimetre files read as metres, garbage).
MAX_COORDINATE = 1.0e4
#: Scans wider than this many metres are refused: an arm reaches about a metre, and a scan in
#: millimetres read as metres (a 20 cm object as 200 m) lands here. Pass ``units`` instead.
MAX_EXTENT = 10.0
#: Length units a scan file may be in, in metres.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: A scan file's up axis: the rotation that turns it to the scene's (z up). y up: +90 degrees
#: about x, (x, y, z) -> (x, -z, y).
UP_AXES = {"z": np.eye(3), "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])}

#: A point cloud's points closer than this many times its median nearest-neighbour spacing are
#: linked into one piece (``scan_pieces``). A uniform random sample of a surface becomes connected
#: at about 3.4 spacings for 10^4 points (pi r^2 rho ~ log n); 6 leaves room for uneven density,
#: and two objects are still told apart by gaps of a few centimetres in a millimetre-spaced scan.
PIECE_GAP_SPACINGS = 6.0
#: A point-cloud cluster with fewer points than this fraction of the cloud (or than
#: ``STRAY_MIN_POINTS``) is stray (a flying pixel, sensor noise): dropped, and reported.
STRAY_FRACTION = 0.01
STRAY_MIN_POINTS = 10
#: More pieces than this and the estimated gap is not trusted: the scan is kept as one piece.
MAX_PIECES = 16
#: The most pieces a scan is split into where they are certain: a mesh's components, or clusters
#: at a gap the user gave (``--piece-gap``); each becomes at least one obstacle.
MAX_GIVEN_PIECES = 64
#: [m] a scan smaller than this is no obstacle an arm plans around (a file in metres read in mm?);
#: far below it the obstacle's frame would be singular
MIN_EXTENT = 1e-3

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
#: point clouds as text, one point a line: x y z first (spaces, tabs or commas; or ``;`` with
#: decimal commas), further columns (colour, intensity, normals) ignored; "#" and "//" lines are
#: comments; a first line of names is a header (naming x, y, z: those columns), a .pts point
#: count is skipped
TEXT_SUFFIXES = (".xyz", ".txt", ".pts", ".csv")
USD_SUFFIXES = (".usd", ".usda", ".usdc")


@dataclass
class Scan:
    """A scanned surface in world coordinates [m].

    vertices: (V, 3) float64. faces: (F, 3) int64 triangles, or None for a point cloud.
    closed: True for a watertight mesh with positive volume (its inside is known).
    path: the file it came from. dropped: non-finite points left out (``read_scan``'s drop_nonfinite).
    notes: lines about how the file was read that a user should see (``fit`` prints them).
    """

    vertices: np.ndarray
    faces: np.ndarray | None
    closed: bool
    path: str = ""
    dropped: int = 0
    notes: tuple[str, ...] = ()

    @property
    def is_mesh(self) -> bool:
        return self.faces is not None and len(self.faces) > 0

    def triangles(self) -> np.ndarray:
        """(F, 3, 3) triangle corners [m] (empty for a point cloud)."""
        if not self.is_mesh:
            return np.zeros((0, 3, 3))
        return self.vertices[self.faces]

    def volume(self) -> float | None:
        """Enclosed volume [m^3] of a closed mesh (divergence theorem), else None."""
        if not self.closed:
            return None
        t = self.triangles()
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def sample_surface(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
        """(count, 3) points uniform on the surface by area and their (count, 3) face normals
        (outward for a closed mesh); a point cloud returns its own points (all, or a subset) and
        no normals."""
        if not self.is_mesh:
            if len(self.vertices) <= count:
                return self.vertices.copy(), None
            return self.vertices[rng.choice(len(self.vertices), count, replace=False)], None
        t = self.triangles()
        cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        face = rng.choice(len(t), count, p=area / area.sum())
        r1, r2 = rng.random(count), rng.random(count)
        flip = r1 + r2 > 1.0
        r1, r2 = np.where(flip, 1.0 - r1, r1), np.where(flip, 1.0 - r2, r2)
        tf = t[face]
        points = tf[:, 0] + r1[:, None] * (tf[:, 1] - tf[:, 0]) + r2[:, None] * (tf[:, 2] - tf[:, 0])
        normals = cross[face] / np.maximum(2.0 * area[face], 1e-300)[:, None]
        return points, normals


def _fail(path: pathlib.Path, message: str) -> SceneError:
    return SceneError(message, file=str(path))


def _read_trimesh(path: pathlib.Path):
    import trimesh

    if path.suffix.lower() == ".ply":
        with open(path, "rb") as f:
            head = f.readline(64).rstrip(b"\r\n")
        if head != b"ply":
            shown = head[:40].decode("ascii", "replace")
            raise _fail(path, f"not a PLY file: its first line must be 'ply', not {shown!r}")
    try:
        loaded = trimesh.load(str(path), process=False)  # processing would drop NaN vertices silently
    except Exception as exc:  # trimesh raises anything from IndexError to ValueError on garbage
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise _fail(
            path,
            f"cannot read as a {path.suffix} mesh or point cloud: corrupt? (the reader's {type(exc).__name__}: {first})",
        ) from None
    geometry = list(loaded.dump()) if isinstance(loaded, trimesh.Scene) and loaded.geometry else [loaded]
    if isinstance(loaded, trimesh.Scene) and not loaded.geometry:
        raise _fail(path, "no geometry could be read from it (corrupt, or no vertices)")
    meshes, clouds, other = [], [], []
    for g in geometry:  # dump() placed each in the file's frame
        if isinstance(g, trimesh.Trimesh) and len(g.faces):
            meshes.append((np.asarray(g.vertices, np.float64), np.asarray(g.faces, np.int64).reshape(-1, 3)))
        elif isinstance(g, (trimesh.Trimesh, trimesh.PointCloud)):
            clouds.append(np.asarray(g.vertices, np.float64).reshape(-1, 3))
        else:
            other.append(type(g).__name__)
    if not meshes and not clouds:
        raise _fail(
            path, f"unsupported geometry {', '.join(sorted(set(other)))}: expected a mesh or point cloud"
        )
    notes = (
        [
            f"{path}: left out {len(other)} geometry item(s) that are neither mesh nor points ({', '.join(sorted(set(other)))})"
        ]
        if other
        else []
    )
    return _combine(path, meshes, clouds, notes)


def _combine(path: pathlib.Path, meshes: list, clouds: list, notes: list[str]):
    """Every mesh and point cloud of a file as one scan (its pieces are found later): meshes
    joined into one mesh, clouds into one cloud; a file with both is one cloud, each mesh's surface
    sampled at the clouds' point spacing (a mesh's faces and a cloud's points cannot share one
    inside test). Returns (vertices, faces or None, notes)."""
    if not clouds:
        offsets = np.cumsum([0] + [len(v) for v, _ in meshes])
        faces = np.concatenate([f + o for (_, f), o in zip(meshes, offsets)])
        return np.concatenate([v for v, _ in meshes]), faces, notes
    cloud = np.concatenate(clouds)
    if not meshes:
        return cloud, None, notes
    finite = cloud[np.all(np.isfinite(cloud), axis=1)]
    spacing = median_spacing(finite, np.random.default_rng(0)) if len(finite) > 1 else 0.0
    rng, sampled = np.random.default_rng(0), []
    for vertices, faces in meshes:
        surface = Scan(vertices, faces, closed=False)
        t = surface.triangles()
        area = 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())
        count = int(np.clip(area / max(spacing, 1e-6) ** 2, 200, 20_000)) if area > 0 else 0
        sampled += [vertices] + ([surface.sample_surface(count, rng)[0]] if count else [])
    notes = notes + [
        f"{path}: holds {len(meshes)} mesh(es) and {len(clouds)} point cloud(s): fitted together as one "
        f"point cloud, each mesh's surface sampled at the cloud's spacing ({spacing * 1000:.3g} mm)"
    ]
    return np.concatenate([cloud, *sampled]), None, notes


def _split_fields(line: str) -> list[str]:
    """A text cloud line's fields: split on ``;`` where there is one, or on tabs where every
    tab-separated field holds at most one comma (then a comma is a decimal comma, as spreadsheets
    in many locales write ``0,46;0,24;0,00``); else on commas, tabs, or whitespace. Empty fields
    between commas or tabs are kept (a missing value is an error, not a shift of the columns)."""
    if ";" in line:
        return [f.strip().replace(",", ".") for f in line.split(";") if f.strip()]
    if "\t" in line:
        fields = [f.strip() for f in line.split("\t")]
        if "," in line and all(f.count(",") <= 1 for f in fields):
            return [f.replace(",", ".") for f in fields]
        if "," not in line:
            return fields
    if "," in line:
        return [f.strip() for f in line.split(",")]
    return line.split()


def _column_names(fields: list[str]) -> tuple[int, int, int] | None:
    """The x, y, z column indices a header line names (``x``, ``y``, ``z`` in any case, with or
    without quotes or a unit after them, e.g. ``id,X,Y,Z,intensity`` or ``X [m],Y [m],Z [m]``),
    or None."""
    names = [(f.strip().strip("\"'").split() or [""])[0].strip("\"'").lower() for f in fields]
    if all(axis in names for axis in ("x", "y", "z")):
        return names.index("x"), names.index("y"), names.index("z")
    return None


def _read_text_points(path: pathlib.Path) -> np.ndarray:
    """(n, 3) points of a text point cloud (``TEXT_SUFFIXES``); "nan" reads as NaN (checked later).
    The first line may be a header: a point count (.pts), or column names, which then choose the
    x, y, z columns (else they are the first three)."""
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")  # -sig: a spreadsheet's BOM
    except UnicodeDecodeError:
        raise _fail(path, "not a text point cloud: the file is not UTF-8 text (a binary file?)") from None
    rows, header_lines, columns = [], 0, (0, 1, 2)
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith(("#", "//")):
            continue
        fields = _split_fields(line)
        numbers = []
        for field in fields:
            try:
                numbers.append(float(field))
            except ValueError:
                numbers.append(None)
        if header_lines < 2 and not rows:  # a .pts point count, then perhaps names; or names alone
            named = _column_names(fields)
            if named is not None:
                columns, header_lines = named, 2
                continue
            if len(numbers) == 1 and header_lines == 0:  # a point count
                header_lines = 1
                continue
            if any(n is None for n in numbers) and header_lines == 0:  # names that are not x, y, z
                header_lines = 2
                continue
        picked = [numbers[c] for c in columns if c < len(numbers)]
        if len(picked) < 3 or any(n is None for n in picked):
            what = (
                "x y z numbers first"
                if columns == (0, 1, 2)
                else f"numbers in columns {[c + 1 for c in columns]} (x, y, z)"
            )
            raise _fail(path, f"line {number}: expected {what}, got {line[:60]!r}")
        rows.append(picked)
    if not rows:
        raise _fail(path, "the file holds no points (lines of x y z)")
    return np.asarray(rows, dtype=np.float64)


def _usd_value(attribute):
    """An attribute's value at the default time, else at its first time sample (a scan exported
    as an animation's frame 1), else None."""
    from pxr import Usd

    value = attribute.Get()
    if value is None and attribute.GetNumTimeSamples():
        value = attribute.Get(Usd.TimeCode(attribute.GetTimeSamples()[0]))
    return value


def _usd_mesh(path: pathlib.Path, prim, T: np.ndarray):
    """(vertices (V, 3) world, faces (F, 3) or None) of a Mesh prim under the world transform T
    (4 x 4, column vectors)."""
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    points = _usd_value(mesh.GetPointsAttr())
    counts, indices = _usd_value(mesh.GetFaceVertexCountsAttr()), _usd_value(mesh.GetFaceVertexIndicesAttr())
    where = f"Mesh {prim.GetPath()}"
    if points is None or len(points) == 0:
        raise _fail(path, f"{where} has no points")
    verts = np.array(points, dtype=np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
    if counts is None or indices is None or len(counts) == 0:
        return verts, None
    counts = np.array(counts, dtype=np.int64)
    indices = np.array(indices, dtype=np.int64)
    if counts.sum() != len(indices) or np.any(counts < 3):
        raise _fail(path, f"{where}: faceVertexCounts do not match faceVertexIndices")
    if indices.min() < 0 or indices.max() >= len(verts):
        raise _fail(path, f"{where}: faceVertexIndices out of range")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    fan = [(indices[s], indices[s + k], indices[s + k + 1]) for s, c in zip(starts, counts) for k in range(1, c - 1)]
    return verts, np.array(fan, dtype=np.int64).reshape(-1, 3)


def _read_usd(path: pathlib.Path):
    """Every Mesh and Points prim of a USD file in world coordinates: instance proxies (instanceable
    references) included, a PointInstancer's prototypes placed at each instance (not where they
    are defined), invisible and guide/proxy prims left out (said in a note). A stage's
    ``metersPerUnit`` and ``upAxis`` are applied (``read_scan`` refuses --units / --up beside
    them). Returns (vertices, faces or None, notes, (meters per unit or None, up axis or None))."""
    from pxr import Gf, Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise _fail(path, f"not a valid USD file ({first})") from None
    if stage is None:
        raise _fail(path, "not a valid USD file")
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    world = lambda prim: np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4).T  # noqa: E731
    meshes, clouds, skipped, prototypes = [], [], [], set()

    local: dict[str, tuple] = {}  # a prim's points in its own frame and faces, read once

    def add(prim, T):
        key = str(prim.GetPath())
        if key not in local:
            if prim.IsA(UsdGeom.Points):
                points = _usd_value(UsdGeom.Points(prim).GetPointsAttr())
                if points is None or len(points) == 0:
                    raise _fail(path, f"Points {prim.GetPath()} has no points")
                local[key] = (np.array(points, dtype=np.float64).reshape(-1, 3), None)
            else:
                local[key] = _usd_mesh(path, prim, np.eye(4))
        verts, faces = local[key]
        verts = verts @ T[:3, :3].T + T[:3, 3]
        (clouds.append(verts) if faces is None else meshes.append((verts, faces)))

    def geometric(prim) -> bool:
        return prim.IsA(UsdGeom.Points) or prim.IsA(UsdGeom.Mesh)

    def hidden(prim) -> bool:
        imageable = UsdGeom.Imageable(prim)
        if not imageable:
            return False
        if imageable.ComputeVisibility() == UsdGeom.Tokens.invisible:
            return True
        return imageable.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

    for instancer_prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if instancer_prim.IsA(UsdGeom.PointInstancer):
            instancer = UsdGeom.PointInstancer(instancer_prim)
            targets = instancer.GetPrototypesRel().GetTargets()
            prototypes.update(str(t) for t in targets)
            if hidden(instancer_prim):
                skipped.append(str(instancer_prim.GetPath()))
                continue
            transforms = instancer.ComputeInstanceTransformsAtTime(Usd.TimeCode.Default(), Usd.TimeCode.Default())
            indices = _usd_value(instancer.GetProtoIndicesAttr())
            if transforms is None or indices is None:
                raise _fail(path, f"PointInstancer {instancer_prim.GetPath()}: no instances (protoIndices, positions)")
            W = world(instancer_prim)
            members = {}  # per prototype: its geometry prims, each as it sits under the prototype's root
            for instance, index in zip(transforms, indices):
                if not 0 <= int(index) < len(targets):
                    raise _fail(path, f"PointInstancer {instancer_prim.GetPath()}: protoIndex {index} out of range")
                if int(index) not in members:
                    root = stage.GetPrimAtPath(targets[int(index)])
                    inverse = np.linalg.inv(world(root))
                    members[int(index)] = [
                        (prim, inverse @ world(prim))
                        for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies())
                        if geometric(prim) and not hidden(prim)
                    ]
                # the instance's transform in the instancer includes the prototype root's own
                placed = W @ np.array(Gf.Matrix4d(instance), dtype=np.float64).reshape(4, 4).T
                for prim, relative in members[int(index)]:
                    add(prim, placed @ relative)
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if not geometric(prim):
            continue
        if any(str(prim.GetPath()).startswith(t + "/") or str(prim.GetPath()) == t for t in prototypes):
            continue  # placed by its instancer above, not where it is defined
        if hidden(prim):
            skipped.append(str(prim.GetPath()))
            continue
        add(prim, world(prim))
    if not meshes and not clouds:
        raise _fail(path, "the USD file has no visible Mesh or Points prim" + (f" ({len(skipped)} hidden)" if skipped else ""))
    notes = [f"{path}: left out {len(skipped)} invisible or guide prim(s): {', '.join(skipped[:5])}"] if skipped else []
    units = (
        float(UsdGeom.GetStageMetersPerUnit(stage)) if stage.HasAuthoredMetadata("metersPerUnit") else None,
        str(UsdGeom.GetStageUpAxis(stage)).lower() if stage.HasAuthoredMetadata("upAxis") else None,
    )
    vertices, faces, notes = _combine(path, meshes, clouds, notes)
    return vertices, faces, notes, units


def _closed(vertices: np.ndarray, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """Vertices merged (STL repeats them per face), faces wound outward, and whether the mesh is
    watertight with a positive volume."""
    if faces is None or len(faces) == 0:
        return vertices, None, False
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=True)
    vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if len(faces) == 0:
        return vertices, None, False
    if not mesh.is_watertight or not mesh.is_winding_consistent:
        if not mesh.is_winding_consistent:  # the winding number of an open scan needs one winding
            trimesh.repair.fix_winding(mesh)
            faces = np.asarray(mesh.faces, np.int64)
        return vertices, faces, False
    volume = float(mesh.volume)
    if abs(volume) < 1e-15:
        return vertices, faces, False
    return vertices, (faces if volume > 0 else faces[:, ::-1].copy()), True


def read_scan(
    path: str | os.PathLike,
    units: str = "m",
    translate: np.ndarray | None = None,
    scale: float = 1.0,
    up: str = "z",
    drop_nonfinite: bool = False,
) -> Scan:
    """Read and validate a scan file. Raises SceneError naming the file and the problem.

    drop_nonfinite: a point cloud's non-finite points (NaN rows of a depth camera's organised
    cloud) are dropped and counted (``Scan.dropped``) instead of refusing the file; a mesh's are
    always refused (its faces use them).

    units: the file's length unit (``UNITS``: m, cm, mm); scale: a factor after it (a graphics
    mesh in no unit at all, sized for the scene); up: the file's up axis, ``"z"`` (the scene's)
    or ``"y"`` (glTF's by its specification, and most graphics tools'), turned to z up by a
    rotation of +90 degrees about x; translate: (3,) world offset [m] added to every vertex after
    those (a scan made in its own frame, placed in the scene). The size checks see the result.
    """
    if units not in UNITS:
        raise SceneError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    if up not in UP_AXES:
        raise SceneError(f"up must be one of {', '.join(UP_AXES)}, got {up!r}")
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise SceneError(f"scale must be a number, got {scale!r}") from None
    if not (np.isfinite(scale) and scale > 0):
        raise SceneError(f"scale must be a finite number > 0, got {scale!r}")
    path = pathlib.Path(path)
    if not path.exists():
        raise _fail(path, "no such file")
    if path.is_dir():
        raise _fail(path, "is a directory, not a scan file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES + USD_SUFFIXES + TEXT_SUFFIXES:
        raise _fail(
            path,
            f"unknown scan format {suffix or '(none)'!r}; expected one of "
            + ", ".join(MESH_SUFFIXES + USD_SUFFIXES + TEXT_SUFFIXES),
        )
    size = path.stat().st_size
    if size == 0:
        raise _fail(path, "the file is empty")
    if size > MAX_SCAN_BYTES:
        raise _fail(
            path,
            f"the file is {size / 2**20:.0f} MiB, more than the {MAX_SCAN_BYTES // 2**20} MiB "
            "a scan may have: decimate it first",
        )
    notes: list[str] = []
    if suffix in USD_SUFFIXES:
        vertices, faces, notes, (per_unit, stage_up) = _read_usd(path)
        if per_unit is not None and per_unit != 1.0:
            if units != "m":
                raise _fail(path, f"the stage declares metersPerUnit = {per_unit:g}, which is applied: drop --units {units}")
            vertices = np.asarray(vertices) * per_unit
            notes.append(f"{path}: read in the stage's unit, metersPerUnit = {per_unit:g}")
        if stage_up == "y":
            if up != "z":
                raise _fail(path, 'the stage declares upAxis = "Y", which is applied: drop --up')
            up = "y"
            notes.append(f'{path}: turned to z up from the stage\'s upAxis = "Y"')
    elif suffix in TEXT_SUFFIXES:
        vertices, faces = _read_text_points(path), None
    else:
        vertices, faces, notes = _read_trimesh(path)
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3) * (UNITS[units] * scale)
    vertices = vertices @ UP_AXES[up].T  # a rotation: the faces keep their orientation
    if len(vertices) == 0:
        raise _fail(path, "the file holds no vertices")
    if len(vertices) > MAX_SCAN_VERTICES:
        raise _fail(
            path,
            f"{len(vertices)} vertices, more than the {MAX_SCAN_VERTICES} a scan may have: decimate it first",
        )
    bad = ~np.all(np.isfinite(vertices), axis=1)
    dropped = 0
    if bad.any() and drop_nonfinite and faces is None:
        dropped, vertices = int(bad.sum()), vertices[~bad]
        if len(vertices) == 0:
            raise _fail(path, "none of its points is finite")
    elif bad.any():
        hint = "" if faces is not None else " (riskmppi fit --drop-nan drops them)"
        raise _fail(path, f"{int(bad.sum())} of {len(vertices)} vertices are not finite (NaN or inf){hint}")
    reach = float(np.abs(vertices).max())
    if reach > MAX_COORDINATE:
        raise _fail(
            path,
            f"coordinates reach {reach:.3g} m, beyond {MAX_COORDINATE:g} m: "
            "scans are read in metres (is it in millimetres?)",
        )
    if faces is not None:
        used = np.unique(faces)
        vertices_used = vertices[used] if len(used) else vertices
    else:
        vertices_used = vertices
    if len(np.unique(vertices_used, axis=0)) < 4:
        raise _fail(path, f"only {len(np.unique(vertices_used, axis=0))} distinct points: too few to fit")
    extent = np.ptp(vertices_used, axis=0).max()
    if not extent >= MIN_EXTENT:
        hint = f" (is it in metres, read with --units {units}?)" if units != "m" else ""
        raise _fail(
            path,
            f"the scan spans {extent * 1000:.3g} mm, less than the {MIN_EXTENT * 1000:g} mm an obstacle "
            f"must span{hint}",
        )
    if extent > MAX_EXTENT:
        hint = ""
        if units == "m" and scale == 1.0:
            hint = "; is it in millimetres? (riskmppi fit --units mm; --scale S sizes a mesh in no unit)"
        raise _fail(
            path, f"the scan spans {extent:.3g} m, more than the {MAX_EXTENT:g} m a scene obstacle may{hint}"
        )
    if translate is not None:
        vertices = vertices + np.asarray(translate, dtype=np.float64).reshape(3)
    vertices, faces, closed = _closed(vertices, faces)
    return Scan(
        vertices=vertices, faces=faces, closed=closed, path=str(path), dropped=dropped, notes=tuple(notes)
    )


@dataclass
class ScanPieces:
    """A scan split into its connected pieces (``scan_pieces``).

    pieces: the pieces, each a Scan of its own vertices (and faces), largest first.
    gap: [m] the linking distance of a point cloud (points in different pieces are farther apart
        than this), or None for a mesh (its pieces share no vertex) or an unsplit scan.
    stray_points, stray_clusters: point-cloud points dropped as stray, and their clusters.
    note: why the scan was kept whole although it has gaps, or "".
    """

    pieces: list[Scan]
    gap: float | None = None
    stray_points: int = 0
    stray_clusters: int = 0
    note: str = ""


def _mesh_components(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(F,) component label of every face: faces sharing a vertex are connected."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = len(faces)
    # bipartite graph faces -- vertices: two faces are connected through any shared vertex
    rows = np.repeat(np.arange(f), 3)
    graph = coo_matrix((np.ones(3 * f), (rows, f + faces.reshape(-1))), shape=(f + vertex_count,) * 2)
    _, label = connected_components(graph, directed=False)
    return label[:f]


def median_spacing(points: np.ndarray, rng: np.random.Generator, queries: int = 20_000) -> float:
    """Median distance [m] from a point to its nearest other point of (n, 3) ``points`` (over up to
    ``queries`` random points; duplicates are merged first, so repeated points do not read as 0)."""
    from scipy.spatial import cKDTree

    unique = np.unique(points, axis=0)
    if len(unique) < 2:
        return 0.0
    probe = unique if len(unique) <= queries else unique[rng.choice(len(unique), queries, replace=False)]
    dist, _ = cKDTree(unique).query(probe, k=2)
    return float(np.median(dist[:, 1]))


def principal_extents(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(mean (3,), directions (3, 3) rows: the principal axes, widest first, lo (3,), hi (3,)):
    the extent of (n, 3) ``points`` along each axis, from their mean. Their oriented bounding box
    is mean + directions.T @ [lo, hi]."""
    mean = points.mean(axis=0)
    centred = points - mean
    _, _, directions = np.linalg.svd(centred, full_matrices=False)
    along = centred @ directions.T
    return mean, directions, along.min(axis=0), along.max(axis=0)


#: The 13 neighbour offsets of a voxel that, with their opposites, make its 26-neighbourhood.
_HALF_NEIGHBOURS = np.array([d for d in np.ndindex(3, 3, 3) if d > (1, 1, 1)], dtype=np.int64) - 1


def link_points(points: np.ndarray, gap: float) -> np.ndarray:
    """(n,) cluster label of (n, 3) points linked by voxels of side ``gap`` [m]: points in one voxel
    or in two of its 26 neighbours are linked, transitively.

    So two points closer than ``gap`` always share a cluster (their voxels touch), points of two
    clusters are more than ``gap`` apart, and one link spans at most 2 sqrt(3) gap: the clusters
    lie between single linkage at ``gap`` and at 2 sqrt(3) gap, in memory linear in n (an exact
    single linkage lists all pairs within ``gap``, ~50 per point here).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    lo = points.min(0)
    # at most 10^5 voxels a side: the codes below stay inside int64
    gap = max(gap, float(np.ptp(points, axis=0).max()) / 1e5, 1e-300)
    key = np.floor((points - lo) / gap).astype(np.int64) + 1  # +1: neighbours at -1 stay >= 0
    voxels, inverse = np.unique(key, axis=0, return_inverse=True)
    dims = voxels.max(0) + 2
    code = (voxels[:, 0] * dims[1] + voxels[:, 1]) * dims[2] + voxels[:, 2]  # sorted, as voxels are
    rows, cols = [], []
    for offset in _HALF_NEIGHBOURS:
        nb = voxels + offset
        nb_code = (nb[:, 0] * dims[1] + nb[:, 1]) * dims[2] + nb[:, 2]
        at = np.minimum(np.searchsorted(code, nb_code), len(code) - 1)
        hit = np.flatnonzero(code[at] == nb_code)
        rows.append(hit)
        cols.append(at[hit])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(voxels),) * 2)
    _, label = connected_components(graph, directed=False)
    return label[inverse.reshape(-1)]


def _sub_scan(scan: Scan, vertex_index: np.ndarray, faces: np.ndarray | None) -> Scan:
    """The scan restricted to ``vertex_index`` (and ``faces``, in the scan's vertex numbering)."""
    if faces is None:
        return Scan(scan.vertices[vertex_index], None, closed=False, path=scan.path)
    remap = -np.ones(len(scan.vertices), np.int64)
    remap[vertex_index] = np.arange(len(vertex_index))
    piece = Scan(scan.vertices[vertex_index], remap[faces], closed=False, path=scan.path)
    # one component of a watertight outward mesh is watertight; it is a solid of its own when
    # its volume is positive (an inner shell, wound inward, is a cavity: kept open, as a patch)
    if scan.closed:
        piece.closed = True
        volume = piece.volume()
        piece.closed = volume is not None and volume > 1e-15
    return piece


def scan_pieces(scan: Scan, gap: float | None = None, rng: np.random.Generator | None = None) -> ScanPieces:
    """Split ``scan`` into its connected pieces, largest first.

    A mesh: the connected components of its faces (faces sharing a vertex; read_scan has merged
    repeated vertices). Every component is kept, however small: it is scanned surface.
    A point cloud: clusters of points linked across gaps of at most ``gap`` [m] (``link_points``;
    None: ``PIECE_GAP_SPACINGS`` times the median nearest-neighbour spacing). Clusters with fewer
    than ``STRAY_FRACTION`` of the points (at least ``STRAY_MIN_POINTS``) are stray points and
    dropped (counted in the result, for a warning); they are not obstacles, and fitting them with
    the rest would count the space out to them as solid.
    ``gap = inf`` keeps the scan whole; so does a split into more than ``MAX_PIECES`` pieces at
    the estimated gap (``MAX_GIVEN_PIECES`` for a mesh's components or a given gap) or one that
    would drop every point (``note`` says why).
    """
    given = gap is not None
    if gap is not None and not (gap > 0):
        raise SceneError(f"piece gap must be > 0 [m] (inf: one piece), got {gap!r}")
    if gap is not None and math.isinf(gap):
        return ScanPieces([scan])
    if scan.is_mesh:
        label = _mesh_components(scan.faces, len(scan.vertices))
        count = int(label.max()) + 1
        if count == 1:
            return ScanPieces([scan])
        if count > MAX_GIVEN_PIECES:
            return ScanPieces([scan], note=f"{count} separate mesh components, more than {MAX_GIVEN_PIECES}")
        pieces = []
        for j in np.argsort(-np.bincount(label), kind="stable"):
            faces = scan.faces[label == j]
            pieces.append(_sub_scan(scan, np.unique(faces), faces))
        return ScanPieces(pieces)
    rng = rng if rng is not None else np.random.default_rng(0)
    gap = PIECE_GAP_SPACINGS * median_spacing(scan.vertices, rng) if gap is None else float(gap)
    if not gap > 0:
        return ScanPieces([scan])
    label = link_points(scan.vertices, gap)
    sizes = np.bincount(label)
    stray = sizes < max(STRAY_MIN_POINTS, STRAY_FRACTION * len(scan.vertices))
    kept = np.flatnonzero(~stray)
    kept = kept[np.argsort(-sizes[kept], kind="stable")]
    if len(kept) == 0:
        return ScanPieces([scan], gap=gap, note=f"every cluster of points {gap * 1000:.3g} mm apart is small")
    limit = MAX_GIVEN_PIECES if given else MAX_PIECES
    if len(kept) > limit:
        how = "the given gap" if given else "the gap estimated from the point spacing"
        return ScanPieces(
            [scan],
            gap=gap,
            note=f"{len(kept)} clusters separated by more than {gap * 1000:.3g} mm ({how}), more than {limit}",
        )
    if len(kept) == 1 and not stray.any():
        return ScanPieces([scan], gap=gap)
    pieces = [_sub_scan(scan, np.flatnonzero(label == j), None) for j in kept]
    return ScanPieces(pieces, gap=gap, stray_points=int(sizes[stray].sum()), stray_clusters=int(stray.sum()))


@dataclass
class Plane:
    """A plane most of a point cloud lies on (``dominant_plane``): unit normal, offset (normal . p
    = offset on it), the mask of the points within ``tolerance`` [m] of it."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray
    tolerance: float

    @property
    def share(self) -> float:
        return float(self.inliers.mean())


#: a plane holding at least this share of a cloud's points, with points off it, is a support (a
#: table, the floor) the objects stand on: ``fit`` says so, and ``--drop-plane`` removes it
PLANE_SHARE = 0.4


def dominant_plane(points: np.ndarray, rng: np.random.Generator, tolerance: float | None = None,
                   trials: int = 300) -> Plane | None:  # fmt: skip
    """RANSAC: the plane with the most points within ``tolerance`` (default: 1.5 x the median point
    spacing, at least 2 mm), refined by least squares on its inliers; None for fewer than 10
    points or no plane through 3 of them."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 10:
        return None
    if tolerance is None:
        tolerance = max(0.002, 1.5 * median_spacing(points, rng))
    sample = points if len(points) <= 20_000 else points[rng.choice(len(points), 20_000, replace=False)]
    best, best_count = None, 0
    for _ in range(trials):
        a, b, c = sample[rng.choice(len(sample), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = float(np.linalg.norm(normal))
        if norm < 1e-12:
            continue
        normal /= norm
        count = int(np.count_nonzero(np.abs((sample - a) @ normal) <= tolerance))
        if count > best_count:
            best, best_count = (normal, float(normal @ a)), count
    if best is None:
        return None
    normal, offset = best
    near = np.abs(points @ normal - offset) <= tolerance
    centre = points[near].mean(axis=0)
    normal = np.linalg.svd(points[near] - centre, full_matrices=False)[2][-1]  # least squares on the inliers
    offset = float(normal @ centre)
    # a noisy plane is thicker than the spacing: widen to 3 robust stds of the residuals near it
    residual = points @ normal - offset
    close = np.abs(residual) <= 3.0 * tolerance
    spread = 1.4826 * float(np.median(np.abs(residual[close] - np.median(residual[close]))))
    tolerance = max(tolerance, 3.0 * spread)
    return Plane(normal, offset, np.abs(residual) <= tolerance, float(tolerance))


def supports(plane: Plane, points: np.ndarray, ratio: float = 1.5) -> bool:
    """Whether ``plane`` is under the rest of ``points`` as a table is under objects: its points
    cover at least ``ratio`` times the area (in the plane) the others do. One face of a flat
    object (a plate's top: the same area as its bottom) is no support."""
    on, off = points[plane.inliers], points[~plane.inliers]
    if len(off) < 10:
        return False
    basis = principal_extents(on)[1][:2]
    # 5-95 % ranges: the plane's own noisy points beyond its band do not spread the others
    area = lambda p: float(np.prod(np.subtract(*np.percentile(p @ basis.T, [95, 5], axis=0))))  # noqa: E731
    return area(on) >= ratio * area(off)

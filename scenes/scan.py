"""Scanned geometry: read a mesh or point cloud, validate it, and sample its surface.

Formats: OBJ, PLY, STL, GLB/GLTF, OFF (through trimesh) and a USD Mesh prim (``.usd``,
``.usda``, ``.usdc``: the first Mesh on the stage, in world coordinates). Coordinates are metres.
Every problem with the file (missing, empty, unreadable, no geometry, non-finite or absurd
coordinates, too large) is one SceneError naming the file and what is wrong.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass

import numpy as np

from .errors import SceneError

__all__ = [
    "Scan",
    "read_scan",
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

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
USD_SUFFIXES = (".usd", ".usda", ".usdc")


@dataclass
class Scan:
    """A scanned surface in world coordinates [m].

    vertices: (V, 3) float64. faces: (F, 3) int64 triangles, or None for a point cloud.
    closed: True for a watertight mesh with positive volume (its inside is known).
    path: the file it came from.
    """

    vertices: np.ndarray
    faces: np.ndarray | None
    closed: bool
    path: str = ""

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


def _read_trimesh(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray | None]:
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
    if isinstance(loaded, trimesh.Scene):
        geometry = list(loaded.dump()) if loaded.geometry else []
        meshes = [g for g in geometry if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if meshes:
            loaded = trimesh.util.concatenate(meshes)
        elif geometry:
            loaded = geometry[0]
        else:
            raise _fail(path, "no geometry could be read from it (corrupt, or no vertices)")
    if isinstance(loaded, trimesh.Trimesh):
        faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
        return np.asarray(loaded.vertices, dtype=np.float64), faces if len(faces) else None
    if isinstance(loaded, trimesh.PointCloud):
        return np.asarray(loaded.vertices, dtype=np.float64), None
    raise _fail(path, f"unsupported geometry {type(loaded).__name__}: expected a mesh or point cloud")


def _read_usd(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray | None]:
    from pxr import Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
        raise _fail(path, f"not a valid USD file ({first})") from None
    if stage is None:
        raise _fail(path, "not a valid USD file")
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        points, counts, indices = (
            mesh.GetPointsAttr().Get(),
            mesh.GetFaceVertexCountsAttr().Get(),
            mesh.GetFaceVertexIndicesAttr().Get(),
        )
        where = f"Mesh {prim.GetPath()}"
        if points is None or len(points) == 0:
            raise _fail(path, f"{where} has no points")
        verts = np.array(points, dtype=np.float64).reshape(-1, 3)
        if counts is None or indices is None or len(counts) == 0:
            faces = None
        else:
            counts = np.array(counts, dtype=np.int64)
            indices = np.array(indices, dtype=np.int64)
            if counts.sum() != len(indices) or np.any(counts < 3):
                raise _fail(path, f"{where}: faceVertexCounts do not match faceVertexIndices")
            if indices.min() < 0 or indices.max() >= len(verts):
                raise _fail(path, f"{where}: faceVertexIndices out of range")
            starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
            fan = [
                (indices[s], indices[s + k], indices[s + k + 1])
                for s, c in zip(starts, counts)
                for k in range(1, c - 1)
            ]
            faces = np.array(fan, dtype=np.int64).reshape(-1, 3)
        T = np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4).T
        return verts @ T[:3, :3].T + T[:3, 3], faces
    raise _fail(path, "the USD file has no Mesh prim")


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
) -> Scan:
    """Read and validate a scan file. Raises SceneError naming the file and the problem.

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
    if suffix not in MESH_SUFFIXES + USD_SUFFIXES:
        raise _fail(
            path,
            f"unknown scan format {suffix or '(none)'!r}; expected one of "
            + ", ".join(MESH_SUFFIXES + USD_SUFFIXES),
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
    vertices, faces = _read_usd(path) if suffix in USD_SUFFIXES else _read_trimesh(path)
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
    if bad.any():
        raise _fail(path, f"{int(bad.sum())} of {len(vertices)} vertices are not finite (NaN or inf)")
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
    if not extent > 1e-6:
        raise _fail(path, f"the scan spans {extent:.3g} m: too small to fit")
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
    return Scan(vertices=vertices, faces=faces, closed=closed, path=str(path))

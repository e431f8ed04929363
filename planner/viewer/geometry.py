"""Geometry for the viewer: robot link meshes from the URDF, ellipsoid poses, mean obstacle
surfaces and polyline segments. NumPy / trimesh / scikit-image only (no viser)."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation
from skimage.measure import marching_cubes

from planner.errors import InputError
from scenes.meshing import unsafe_bounds

__all__ = [
    "robot_link_meshes",
    "ellipsoid_pose",
    "mean_surface_mesh",
    "quaternions_wxyz",
    "polyline_segments",
]

ROBOT_COLOUR = (200, 200, 210)


def _geometry_mesh(shape):
    """A coloured trimesh of one URDF geometry (``scenes.urdf.GeometryShape``) in its link's frame,
    or None when its mesh file is missing (any format trimesh reads: STL, DAE, OBJ, ...)."""
    mesh = shape.trimesh()
    if mesh is None:
        return None
    if not isinstance(mesh.visual, trimesh.visual.TextureVisuals):
        colour = [int(255 * float(v)) for v in shape.rgba] if shape.rgba is not None else (*ROBOT_COLOUR, 255)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=np.tile(colour, (len(mesh.faces), 1)))
    return mesh


def robot_link_meshes(robot, geometry: str = "visual") -> dict[str, object]:
    """{link name: trimesh.Trimesh in that link's frame [m]} of a RobotDescription.

    geometry ``visual``: the link's <visual> elements, else its <collision> ones; ``collision``:
    only <collision>. Links without geometry are left out.
    """
    if geometry not in ("visual", "collision"):
        raise InputError(f"geometry {geometry!r}: expected visual or collision")
    model = robot.urdf
    meshes = {}
    for link in model.links:
        shapes = model.visuals[link] if geometry == "visual" else ()
        parts = [m for m in (_geometry_mesh(shape) for shape in shapes) if m is not None]
        if not parts:
            parts = [m for m in (_geometry_mesh(shape) for shape in model.collisions[link]) if m is not None]
        if parts:
            meshes[link] = parts[0] if len(parts) == 1 else trimesh.util.concatenate(parts)
    return meshes


def quaternions_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (w, x, y, z) of rotation matrices (..., 3, 3)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    xyzw = Rotation.from_matrix(rotation.reshape(-1, 3, 3)).as_quat()
    return xyzw[:, [3, 0, 1, 2]].reshape(rotation.shape[:-2] + (4,))


def ellipsoid_pose(axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (..., 4) as (w, x, y, z) and per-axis scales (..., 3) that map the unit sphere onto
    the ellipsoids {L u : |u| <= 1} of axes L (..., 3, 3).

    With the SVD L = U S V^T, {L u} = {U S v : |v| <= 1} (V^T maps the ball onto itself), so the
    ellipsoid is the unit sphere scaled by S and rotated by U (a column flipped if det U < 0).
    """
    U, S, _ = np.linalg.svd(np.asarray(axes, dtype=np.float64))
    U[..., :, 2] *= np.sign(np.linalg.det(U))[..., None]
    return quaternions_wxyz(U), S


def mean_surface_mesh(obstacle, delta: float, resolution: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """The mean obstacle surface { p : E[o(p, w)] = 0 } (vertices (V, 3) world [m], faces (F, 3)).

    Marching cubes of P2 over the local box that holds U(delta) (which contains { P2 <= 0 }).
    Empty arrays when P2 does not change sign in the box.
    """
    lo, hi = (np.asarray(b, dtype=np.float64) for b in unsafe_bounds(obstacle, delta))
    step = float(np.max(hi - lo)) / resolution
    axes = [np.arange(lo[k], hi[k] + 0.5 * step, step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    values = obstacle.mean_polynomial(grid.reshape(-1, 3)).reshape(grid.shape[:3])
    # pad with the box's own values pushed positive so that the surface closes at the box
    values = np.pad(values, 1, constant_values=max(float(np.max(values)), 1e-9))
    if not (np.min(values) < 0.0 < np.max(values)):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(step, step, step))
    local = verts - step + lo
    T = obstacle.local_to_world
    if np.linalg.det(T[:3, :3]) < 0:  # a mirroring prim transform flips the winding
        faces = faces[:, ::-1]
    return local @ T[:3, :3].T + T[:3, 3], faces.astype(np.int64)


def polyline_segments(paths: np.ndarray) -> np.ndarray:
    """(R, H, 3) polylines -> (R * (H - 1), 2, 3) line segments."""
    paths = np.asarray(paths, dtype=np.float32).reshape(-1, paths.shape[-2], 3) if paths.size else paths
    if paths.size == 0 or paths.shape[-2] < 2:
        return np.zeros((0, 2, 3), dtype=np.float32)
    return np.stack([paths[:, :-1], paths[:, 1:]], axis=2).reshape(-1, 2, 3)

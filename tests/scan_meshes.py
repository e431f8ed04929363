"""Synthetic scans for the fitting tests and benchmarks/fit.py: meshes in world metres.

Each function returns (vertices (V, 3), faces (F, 3)). Closed shapes come out of marching cubes
of a signed distance (watertight, wound outward); the open patch is a height field.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SCANS", "torus", "box_with_hole", "noisy_capsule", "bumpy_sphere", "open_patch", "write"]

CENTRE = np.array([0.55, 0.0, 0.45])


def _mesh_of_sdf(sdf, half: float, cells: int = 36) -> tuple[np.ndarray, np.ndarray]:
    from skimage.measure import marching_cubes

    axis = np.linspace(-half, half, cells + 1)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
    values = sdf(grid)
    step = axis[1] - axis[0]
    verts, faces, _, _ = marching_cubes(values, 0.0, spacing=(step, step, step))
    return verts - half + CENTRE, faces[:, ::-1].astype(np.int64)


def torus(major: float = 0.1, minor: float = 0.035) -> tuple[np.ndarray, np.ndarray]:
    """A ring torus about z (the degree-4 quartic is exact for it)."""

    def sdf(p):
        ring = np.hypot(p[..., 0], p[..., 1]) - major
        return np.hypot(ring, p[..., 2]) - minor

    return _mesh_of_sdf(sdf, major + minor + 0.02)


def box_with_hole(
    size: float = 0.2, hole: float = 0.08, thickness: float = 0.06
) -> tuple[np.ndarray, np.ndarray]:
    """A square plate size x size x thickness with a square through-hole (a frame)."""

    def box(p, half):
        q = np.abs(p) - half
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)

    def sdf(p):
        outer = box(p, np.array([size / 2, size / 2, thickness / 2]))
        inner = box(p, np.array([hole / 2, hole / 2, thickness]))
        return np.maximum(outer, -inner)

    return _mesh_of_sdf(sdf, size / 2 + 0.02, cells=44)


def noisy_capsule(
    length: float = 0.2, radius: float = 0.04, noise: float = 0.002, seed: int = 7
) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along x with Gaussian scan noise (std ``noise`` [m]) on every vertex."""

    def sdf(p):
        x = np.clip(p[..., 0], -length / 2, length / 2)
        return np.linalg.norm(p - np.stack([x, 0 * x, 0 * x], -1), axis=-1) - radius

    verts, faces = _mesh_of_sdf(sdf, length / 2 + radius + 0.02, cells=40)
    return verts + np.random.default_rng(seed).normal(0, noise, verts.shape), faces


def bumpy_sphere(radius: float = 0.1, bump: float = 0.012) -> tuple[np.ndarray, np.ndarray]:
    """A sphere with bumps: r(theta, phi) = radius + bump sin(5 theta) cos(4 phi)."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(sphere.vertices)
    theta = np.arccos(np.clip(v[:, 2], -1, 1))
    phi = np.arctan2(v[:, 1], v[:, 0])
    r = radius + bump * np.sin(5 * theta) * np.cos(4 * phi)
    return v * r[:, None] + CENTRE, np.asarray(sphere.faces, dtype=np.int64)


def open_patch(size: float = 0.24, height: float = 0.03, cells: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """An open scan patch: a wavy height field z = h sin(2 pi x / size) cos(pi y / size)."""
    axis = np.linspace(-size / 2, size / 2, cells + 1)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    z = height * np.sin(2 * np.pi * x / size) * np.cos(np.pi * y / size)
    verts = np.stack([x, y, z], -1).reshape(-1, 3) + CENTRE
    idx = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces


SCANS = {
    "torus": torus,
    "box_with_hole": box_with_hole,
    "noisy_capsule": noisy_capsule,
    "bumpy_sphere": bumpy_sphere,
    "open_patch": open_patch,
}


def write(path, vertices: np.ndarray, faces: np.ndarray | None) -> None:
    """Write a mesh (or, with faces None, a point cloud) in the format of the suffix."""
    import trimesh

    if faces is None:
        trimesh.PointCloud(vertices).export(str(path))
    else:
        trimesh.Trimesh(vertices, faces, process=False).export(str(path))

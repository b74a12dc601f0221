"""Small geometric helpers shared by the readers, the cage generator, the encoder and transfer."""

from __future__ import annotations

import numpy as np

__all__ = ["point_triangle_distance", "bounding_box_diagonal", "tet_boundary", "fan_triangulate", "vertex_normals",
           "face_normals"]


def bounding_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)``: the corners of the axis-aligned bounding box of points (..., 3)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return pts.min(0), pts.max(0)


def bounding_box_diagonal(points: np.ndarray) -> float:
    """Length of the axis-aligned bounding-box diagonal of points (..., 3)."""
    low, high = bounding_box(points)
    return float(np.linalg.norm(high - low))


def point_triangle_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unsigned distance from each point (N, 3) to the triangle mesh ``(vertices, faces)``."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return np.zeros(0)
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    return np.asarray(dist, dtype=np.float64)


def tet_boundary(tets: np.ndarray) -> np.ndarray:
    """Triangles that belong to exactly one tetrahedron, in tet order, oriented outward.

    For a tet ``(a, b, c, d)`` with positive volume the outward faces are ``(b, c, d)``,
    ``(a, d, c)``, ``(a, b, d)`` and ``(a, c, b)``.
    """
    tets = np.asarray(tets, dtype=np.int64)
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 3, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 1]]])
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inverse.reshape(-1)] == 1
    order = np.argsort(np.tile(np.arange(tets.shape[0]), 4), kind="stable")
    return faces[order][once[order]]


def fan_triangulate(indices: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Fan triangles ``[p0, p_j, p_j+1]`` of every polygon, in polygon order (k_total - 2 per polygon)."""
    counts = np.diff(offsets)
    n_tri = counts - 2
    poly = np.repeat(np.arange(counts.size), n_tri)
    local = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    start = offsets[:-1][poly]
    return np.stack([indices[start], indices[start + local + 1], indices[start + local + 2]], axis=1)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals of triangles (zero for degenerate ones)."""
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    norm = np.linalg.norm(fn, axis=1, keepdims=True)
    return fn / np.where(norm > 0, norm, 1.0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (zero where no face has area)."""
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    vn = np.zeros_like(vertices, dtype=np.float64)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)

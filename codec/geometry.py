"""Small geometric helpers shared by the cage generator, the encoder and transfer."""

from __future__ import annotations

import numpy as np

__all__ = ["point_triangle_distance", "bounding_box_diagonal"]


def bounding_box_diagonal(points: np.ndarray) -> float:
    """Length of the axis-aligned bounding-box diagonal of points (..., 3)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(pts.max(0) - pts.min(0)))


def point_triangle_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unsigned distance from each point (N, 3) to the triangle mesh ``(vertices, faces)``."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces), process=False)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return np.zeros(0)
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    return np.asarray(dist, dtype=np.float64)

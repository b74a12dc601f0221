"""Per-cage constants of the basis closed forms, shared by every backend."""

from __future__ import annotations

import numpy as np

from vhma.cage.cage import Cage

__all__ = ["CageGeometry"]


class CageGeometry:
    """Per-cage constants of the closed forms: undirected edges, face frames and corner terms.

    Attributes
    ----------
    vertices : (nv, 3) float64
    faces : (nf, 3) int64
    edges : (ne, 2) int64, undirected with ``edges[:, 0] < edges[:, 1]``
    edge_length : (ne,) float64
    edge_vector : (ne, 3) float64, ``p_j - p_i`` for the stored direction
    face_edges : (nf, 3) int64, edge index of face edge k (corner k to corner k+1)
    face_edge_sign : (nf, 3) float64, +1 where the face runs along the stored direction
    normal : (nf, 3) unit outward normals
    edge_normal : (nf, 3, 3) in-plane outward unit normal ``m_k`` of face edge k
    bary_gradient : (nf, 3, 3) gradient ``g_k`` of the barycentric coordinate of corner k
    corner_edge : (nf, 3, 3) ``c[k, e] = g_k . m_e``
    corner_vertex : (3 nf,) the vertex at each face corner
    """

    def __init__(self, cage: Cage) -> None:
        V = np.ascontiguousarray(cage.vertices, dtype=np.float64)
        F = np.ascontiguousarray(cage.faces, dtype=np.int64)
        nv, nf = V.shape[0], F.shape[0]
        heads = F.reshape(-1)
        tails = np.roll(F, -1, axis=1).reshape(-1)
        lo, hi = np.minimum(heads, tails), np.maximum(heads, tails)
        keys = lo * nv + hi
        uniq, inverse = np.unique(keys, return_inverse=True)
        edges = np.stack(np.divmod(uniq, nv), axis=1).astype(np.int64)
        self.vertices = V
        self.faces = F
        self.edges = edges
        self.edge_vector = V[edges[:, 1]] - V[edges[:, 0]]
        self.edge_length = np.linalg.norm(self.edge_vector, axis=1)
        self.face_edges = inverse.reshape(nf, 3).astype(np.int64)
        self.face_edge_sign = np.where(heads < tails, 1.0, -1.0).reshape(nf, 3)

        p = V[F]  # (nf, 3 corners, 3)
        l_k = np.roll(p, -1, axis=1) - p  # directed edge k: corner k -> k+1
        cross = np.cross(l_k[:, 0], -l_k[:, 2])  # (p2 - p1) x (p3 - p1)
        area2 = np.linalg.norm(cross, axis=1)
        n = cross / area2[:, None]
        t = l_k / np.linalg.norm(l_k, axis=2, keepdims=True)
        m = np.cross(t, n[:, None, :])
        # g_k = n x l_{k+1} / (2 A): the edge opposite corner k is edge k+1
        g = np.cross(n[:, None, :], np.roll(l_k, -1, axis=1)) / area2[:, None, None]
        self.normal = n
        self.area = 0.5 * area2
        self.edge_normal = m
        self.bary_gradient = g
        self.corner_edge = np.einsum("fkd,fed->fke", g, m)
        #: the vertex at each face corner, corners in face order (3 nf,)
        self.corner_vertex = np.ascontiguousarray(heads, dtype=np.int64)
        #: the corners grouped for per-vertex sums (:func:`corner_rounds`)
        self.corner_rounds = corner_rounds(self.corner_vertex, nv)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])


def corner_rounds(corner_vertex: np.ndarray, n_vertices: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(vertices, corners), ...]``: round ``j`` pairs each vertex of valence above ``j`` with its
    ``j``-th corner in ascending order (what :func:`vhma.basis.reference.corner_sums` adds per round)."""
    order = np.argsort(corner_vertex, kind="stable")
    at = corner_vertex[order]
    counts = np.bincount(at, minlength=n_vertices)
    first = np.zeros(n_vertices + 1, np.int64)
    np.cumsum(counts, out=first[1:])
    rank = np.arange(at.size) - first[at]
    return [(at[rank == j], order[rank == j]) for j in range(int(counts.max(initial=0)))]

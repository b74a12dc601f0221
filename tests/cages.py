"""Test cages and sample points, built without the harmonic basis.

Five cages, convex and strongly non-convex (the validation set of ``vhm-basis.md`` section 3):
cube, icosphere L1, L-shaped prism (three voxels), stellated icosahedron, jittered icosphere L2.
Points inside or outside are chosen by ray-casting parity (Moller-Trumbore against every face,
three skew rays with a majority vote) and filtered by their exact distance to the cage surface;
nothing here evaluates the basis.
"""

from __future__ import annotations

import numpy as np
import trimesh

import vhma
from vhma.geometry import point_triangle_distance

__all__ = [
    "cube",
    "icosphere",
    "l_prism",
    "stellated_icosahedron",
    "jittered_icosphere",
    "CAGES",
    "ray_parity_inside",
    "interior_points",
    "exterior_points",
]


def cube() -> vhma.Cage:
    """Unit cube [0, 1]^3: 8 vertices, 12 faces, outward."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    m = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    # map trimesh's vertex order onto ours, keeping its (outward) faces
    idx = [int(np.flatnonzero(np.all(v == p, axis=1))[0]) for p in np.asarray(m.vertices)]
    return vhma.Cage(v, np.asarray(idx)[np.asarray(m.faces)])


def icosphere(level: int = 1) -> vhma.Cage:
    """Unit icosphere (level 1: 42 vertices, 80 faces)."""
    m = trimesh.creation.icosphere(subdivisions=level)
    return vhma.Cage(np.asarray(m.vertices), np.asarray(m.faces))


def l_prism() -> vhma.Cage:
    """Three unit voxels in an L: 16 vertices, 28 faces, one reflex edge line."""
    voxels = {(0, 0, 0), (1, 0, 0), (0, 1, 0)}
    verts: dict[tuple[int, int, int], int] = {}
    faces = []

    def vid(p):
        return verts.setdefault(tuple(int(c) for c in p), len(verts))

    for vox in voxels:
        o = np.array(vox)
        for axis in range(3):
            for side in (0, 1):
                nb = list(vox)
                nb[axis] += 1 if side else -1
                if tuple(nb) in voxels:
                    continue
                u, w = (axis + 1) % 3, (axis + 2) % 3
                base = o.copy()
                base[axis] += side
                eu, ew = np.eye(3, dtype=int)[u], np.eye(3, dtype=int)[w]
                q = [base, base + eu, base + eu + ew, base + ew]  # CCW about +axis
                if not side:
                    q = q[::-1]
                a, b, c, d = (vid(p) for p in q)
                faces += [[a, b, c], [a, c, d]]
    v = np.zeros((len(verts), 3))
    for p, i in verts.items():
        v[i] = p
    return vhma.Cage(v, np.array(faces))


def stellated_icosahedron(height: float = 0.9) -> vhma.Cage:
    """Icosahedron with a spike on every face: 32 vertices, 60 faces, strongly non-convex."""
    m = trimesh.creation.icosahedron()
    v = np.asarray(m.vertices, float)
    f = np.asarray(m.faces)
    cent = v[f].mean(axis=1)
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    apex = cent + height * nrm
    nv = v.shape[0]
    faces = []
    for j, (a, b, c) in enumerate(f):
        t = nv + j
        faces += [[a, b, t], [b, c, t], [c, a, t]]
    return vhma.Cage(np.vstack([v, apex]), np.array(faces))


def jittered_icosphere(level: int = 2, amount: float = 0.12, seed: int = 3) -> vhma.Cage:
    """Icosphere with every vertex moved randomly (irregular triangles): 162 vertices, 320 faces."""
    m = trimesh.creation.icosphere(subdivisions=level)
    v = np.asarray(m.vertices, float).copy()
    edge = float(np.mean(m.edges_unique_length))
    rng = np.random.default_rng(seed)
    v += amount * edge * rng.uniform(-1, 1, size=v.shape)
    v *= rng.uniform(0.9, 1.1, size=(v.shape[0], 1))
    return vhma.Cage(v, np.asarray(m.faces))


#: name -> builder, the five validation cages
CAGES = {
    "cube": cube,
    "icosphere1": icosphere,
    "l_prism": l_prism,
    "stellated": stellated_icosahedron,
    "jittered2": jittered_icosphere,
}


def _ray_hits(points: np.ndarray, direction: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Number of faces the ray ``points + s direction`` (s > 0) crosses (Moller-Trumbore)."""
    p0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(direction, e2)  # (F, 3)
    det = np.einsum("fd,fd->f", e1, pv)
    inv = 1.0 / det
    tv = points[:, None, :] - p0[None]  # (N, F, 3)
    u = np.einsum("nfd,fd->nf", tv, pv) * inv
    qv = np.cross(tv, e1[None])
    w = (qv @ direction) * inv
    s = np.einsum("nfd,fd->nf", qv, e2) * inv
    hit = (u >= 0) & (w >= 0) & (u + w <= 1) & (s > 0)
    return hit.sum(axis=1)


def ray_parity_inside(cage: vhma.Cage, points) -> np.ndarray:
    """Inside test by ray-casting parity: majority of three skew rays."""
    pts = np.asarray(points, float).reshape(-1, 3)
    tri = cage.vertices[cage.faces]
    dirs = np.array([[0.5773, 0.4127, 0.7045], [-0.3133, 0.8221, -0.4757], [0.6419, -0.5501, -0.5343]])
    votes = sum((_ray_hits(pts, d / np.linalg.norm(d), tri) % 2) for d in dirs)
    return votes >= 2


def _sample(cage: vhma.Cage, n: int, inside: bool, min_dist: float, seed: int, pad: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = cage.vertices.min(0), cage.vertices.max(0)
    span = hi - lo
    out: list[np.ndarray] = []
    have = 0
    while have < n:
        cand = rng.uniform(lo - pad * span, hi + pad * span, size=(4 * n, 3))
        mask = ray_parity_inside(cage, cand) == inside
        cand = cand[mask]
        if cand.shape[0]:
            d = point_triangle_distance(cand, cage.vertices, cage.faces)
            cand = cand[d > min_dist]
        out.append(cand)
        have += cand.shape[0]
    return np.concatenate(out)[:n]


def interior_points(cage: vhma.Cage, n: int, min_dist: float = 0.02, seed: int = 0) -> np.ndarray:
    """``n`` random points strictly inside ``cage`` at distance > ``min_dist`` from its surface."""
    return _sample(cage, n, True, min_dist, seed, 0.0)


def exterior_points(cage: vhma.Cage, n: int, min_dist: float = 0.02, seed: int = 1) -> np.ndarray:
    """``n`` random points outside ``cage`` (within its padded box), farther than ``min_dist``."""
    return _sample(cage, n, False, min_dist, seed, 0.5)

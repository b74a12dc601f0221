"""Geometric checks of a generated cage: containment, clearance, self-intersection, face quality.

The cage generator (:mod:`vhma.cagegen`) calls these before it returns a cage. They are exact
(closed forms, no sampling) and vectorised; a cheap spatial pre-screen decides which (point,
triangle) or (triangle, triangle) pairs need the exact test.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "winding_numbers",
    "point_triangle_distances",
    "closest_faces",
    "self_intersections",
    "face_quality",
]

#: (point x face) pairs one chunk of the solid-angle sum may hold
_CHUNK_PAIRS = 1 << 19


def winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point: the cage's solid angle over ``4 pi``.

    This is the exact sum of the vertex functions of the harmonic basis (their partition of unity):
    1 strictly inside a closed outward cage, 0 strictly outside. It uses the same closed form
    (Van Oosterom and Strackee, with ``atan2``) as :mod:`vhma.basis`.

    Parameters
    ----------
    points : (N, 3) float
    vertices : (n, 3) float
    faces : (k, 3) int, outward oriented

    Returns
    -------
    (N,) float
    """
    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    out = np.empty(X.shape[0])
    chunk = max(1, _CHUNK_PAIRS // max(1, F.shape[0]))
    f0, f1, f2 = F[:, 0], F[:, 1], F[:, 2]
    for start in range(0, X.shape[0], chunk):
        x = X[start : start + chunk]
        # coordinates of a_v = p_v - x as separate (n, nv) planes: cheaper than (n, nv, 3) crosses
        ax = V[None, :, 0] - x[:, 0, None]
        ay = V[None, :, 1] - x[:, 1, None]
        az = V[None, :, 2] - x[:, 2, None]
        R = np.sqrt(ax * ax + ay * ay + az * az)
        x1, y1, z1, R1 = ax[:, f0], ay[:, f0], az[:, f0], R[:, f0]
        x2, y2, z2, R2 = ax[:, f1], ay[:, f1], az[:, f1], R[:, f1]
        x3, y3, z3, R3 = ax[:, f2], ay[:, f2], az[:, f2], R[:, f2]
        num = x1 * (y2 * z3 - z2 * y3) + y1 * (z2 * x3 - x2 * z3) + z1 * (x2 * y3 - y2 * x3)
        den = (
            R1 * R2 * R3
            + (x1 * x2 + y1 * y2 + z1 * z2) * R3
            + (x2 * x3 + y2 * y3 + z2 * z3) * R1
            + (x3 * x1 + y3 * y1 + z3 * z1) * R2
        )
        out[start : start + chunk] = np.arctan2(num, den).sum(axis=1) / (2.0 * np.pi)
    return out


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point on triangle ``(a, b, c)`` to ``p``, row by row (Ericson, *Real-Time Collision
    Detection*, 5.1.5), all arrays (n, 3)."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]  # interior
        # edge regions
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[m] = a[m] + ab[m] * t_ab[m, None]
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[m] = a[m] + ac[m] * t_ac[m, None]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out[m] = b[m] + (c[m] - b[m]) * t_bc[m, None]
    # vertex regions last: they take precedence
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


def point_triangle_distances(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance from ``points[i]`` to ``triangles[i]`` (n, 3) and (n, 3, 3)."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    q = _closest_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
    return np.linalg.norm(p - q, axis=1)


def closest_faces(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the cage surface and the nearest face, for every point closer than ``radius``.

    Pairs are pre-screened with the bounding sphere of each face (a KD-tree ball query of the
    points), then measured exactly. Points farther than ``radius`` from every face get distance
    ``inf`` and face ``-1``.

    Returns
    -------
    distance : (N,) float
    face : (N,) int
    """
    from scipy.spatial import cKDTree

    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    centre = T.mean(axis=1)
    reach = np.linalg.norm(T - centre[:, None], axis=2).max(axis=1) + radius
    tree = cKDTree(X)
    hits = tree.query_ball_point(centre, reach)
    counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
    dist = np.full(X.shape[0], np.inf)
    nearest = np.full(X.shape[0], -1, dtype=np.int64)
    if counts.sum() == 0:
        return dist, nearest
    pts = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits if h])
    tri = np.repeat(np.arange(T.shape[0]), counts)
    # cheap second screen: a point farther than the radius from a face's plane is farther from it
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    height = np.abs(np.einsum("ij,ij->i", X[pts] - T[tri, 0], n[tri]))
    close = height < radius
    pts, tri = pts[close], tri[close]
    d = point_triangle_distances(X[pts], T[tri])
    keep = d < radius
    pts, tri, d = pts[keep], tri[keep], d[keep]
    # per point minimum, ties broken by face index (deterministic)
    order = np.lexsort((tri, d, pts))
    pts, tri, d = pts[order], tri[order], d[order]
    first = np.ones(pts.size, bool)
    first[1:] = pts[1:] != pts[:-1]
    dist[pts[first]] = d[first]
    nearest[pts[first]] = tri[first]
    return dist, nearest


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Signed volume (times 6) of tetrahedra ``(a, b, c, d)``, row by row."""
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)


def _segment_hits_triangle(
    p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float
) -> np.ndarray:
    """Whether segment ``pq`` meets triangle ``abc``, row by row.

    An end point within distance ``tol`` of the triangle's plane counts as touching it (so near
    misses are reported); a segment lying in the plane is left to the coplanar tests.
    """
    n = np.cross(b - a, c - a)
    scale = np.linalg.norm(n, axis=1)
    scale = np.where(scale > 0, scale, 1.0)
    sp = np.einsum("ij,ij->i", n, p - a) / scale
    sq = np.einsum("ij,ij->i", n, q - a) / scale
    near_p, near_q = np.abs(sp) <= tol, np.abs(sq) <= tol
    crosses = ((sp * sq <= 0) | near_p | near_q) & ~(near_p & near_q)
    e1 = _orient(p, q, a, b)
    e2 = _orient(p, q, b, c)
    e3 = _orient(p, q, c, a)
    inside = ((e1 >= 0) & (e2 >= 0) & (e3 >= 0)) | ((e1 <= 0) & (e2 <= 0) & (e3 <= 0))
    return crosses & inside


def self_intersections(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Pairs of faces ``(i, j)``, ``i < j``, of a closed manifold mesh that intersect improperly.

    Faces that share no vertex intersect if an edge of one meets the other. Faces that share one
    vertex ``s`` (and are not coplanar) can only meet along a segment from ``s`` whose far end lies
    on an edge opposite ``s``, so only those edges are tested. Faces that share an edge intersect
    only when they fold onto each other (dihedral angle near zero), detected from their normals.
    Touching within ``tolerance`` (relative to the bounding-box diagonal) counts as intersecting.

    Returns
    -------
    (p, 2) int
        Offending pairs, sorted; empty when the mesh is free of self-intersections.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    nf = F.shape[0]
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    tol = tolerance * diag
    T = V[F]
    lo, hi = T.min(axis=1), T.max(axis=1)
    pad = tolerance * diag
    # sweep and prune along x: after sorting by the boxes' low x, the faces whose boxes can meet
    # face i's are the ones that follow it up to its high x
    order = np.argsort(lo[:, 0], kind="stable")
    lo_s, hi_s = lo[order], hi[order]
    stop = np.searchsorted(lo_s[:, 0], hi_s[:, 0] + pad, side="right")
    counts = np.maximum(stop - np.arange(nf) - 1, 0)
    first = np.repeat(np.arange(nf), counts)
    offsets = np.arange(first.size) - np.repeat(np.cumsum(counts) - counts, counts)
    second = first + 1 + offsets
    overlap = np.all(lo_s[first, 1:] <= hi_s[second, 1:] + pad, axis=1) & np.all(
        hi_s[first, 1:] + pad >= lo_s[second, 1:], axis=1
    )
    a, b = order[first[overlap]], order[second[overlap]]
    P = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1).astype(np.int64)
    P = P[np.lexsort((P[:, 1], P[:, 0]))]
    if P.size == 0:
        return P
    fi, fj = F[P[:, 0]], F[P[:, 1]]
    share = (fi[:, :, None] == fj[:, None, :])  # (p, 3, 3)
    n_shared = share.sum(axis=(1, 2))
    bad = np.zeros(P.shape[0], bool)

    # --- disjoint faces: six edge-triangle tests
    m = np.flatnonzero(n_shared == 0)
    if m.size:
        A, B = T[P[m, 0]], T[P[m, 1]]
        hit = np.zeros(m.size, bool)
        for k in range(3):
            hit |= _segment_hits_triangle(A[:, k], A[:, (k + 1) % 3], B[:, 0], B[:, 1], B[:, 2], tol)
            hit |= _segment_hits_triangle(B[:, k], B[:, (k + 1) % 3], A[:, 0], A[:, 1], A[:, 2], tol)
        bad[m] = hit

    # --- one shared vertex: opposite edges against the other face, plus coplanar overlap
    m = np.flatnonzero(n_shared == 1)
    if m.size:
        s = share[m]
        ki = s.any(axis=2).argmax(axis=1)  # corner of face i at the shared vertex
        kj = s.any(axis=1).argmax(axis=1)
        A, B = T[P[m, 0]], T[P[m, 1]]
        r = np.arange(m.size)
        a1, a2 = A[r, (ki + 1) % 3], A[r, (ki + 2) % 3]
        b1, b2 = B[r, (kj + 1) % 3], B[r, (kj + 2) % 3]
        hit = _segment_hits_triangle(a1, a2, B[:, 0], B[:, 1], B[:, 2], tol)
        hit |= _segment_hits_triangle(b1, b2, A[:, 0], A[:, 1], A[:, 2], tol)
        # both faces in one plane and on the same side of the shared vertex: overlapping fans
        na = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
        nb = np.cross(B[:, 1] - B[:, 0], B[:, 2] - B[:, 0])
        cosang = np.einsum("ij,ij->i", na, nb) / (np.linalg.norm(na, axis=1) * np.linalg.norm(nb, axis=1))
        scale = np.linalg.norm(na, axis=1)
        coplanar = np.abs(_orient(A[:, 0], A[:, 1], A[:, 2], b1)) <= tol * scale
        coplanar &= np.abs(_orient(A[:, 0], A[:, 1], A[:, 2], b2)) <= tol * scale
        hit |= coplanar & (np.abs(cosang) > 1 - 1e-9) & _coplanar_fans_overlap(A, ki, B, kj)
        bad[m] = hit

    # --- shared edge: folded onto each other
    m = np.flatnonzero(n_shared == 2)
    if m.size:
        A, B = T[P[m, 0]], T[P[m, 1]]
        na = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
        nb = np.cross(B[:, 1] - B[:, 0], B[:, 2] - B[:, 0])
        cosang = np.einsum("ij,ij->i", na, nb) / (np.linalg.norm(na, axis=1) * np.linalg.norm(nb, axis=1))
        bad[m] = cosang < -1 + 1e-6
    bad |= n_shared == 3  # duplicated face
    return P[bad]


def _coplanar_fans_overlap(A: np.ndarray, ki: np.ndarray, B: np.ndarray, kj: np.ndarray) -> np.ndarray:
    """For coplanar faces sharing a corner: whether their angular sectors at it overlap."""
    r = np.arange(A.shape[0])
    s = A[r, ki]
    u1, u2 = A[r, (ki + 1) % 3] - s, A[r, (ki + 2) % 3] - s
    w1, w2 = B[r, (kj + 1) % 3] - s, B[r, (kj + 2) % 3] - s
    n = np.cross(u1, u2)

    def within(x: np.ndarray) -> np.ndarray:
        # x strictly inside the sector spanned by u1, u2 (same side tests about n)
        return (np.einsum("ij,ij->i", np.cross(u1, x), n) > 0) & (np.einsum("ij,ij->i", np.cross(x, u2), n) > 0)

    return within(w1) | within(w2) | within(w1 + w2)


def face_quality(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per face: the smallest height over the longest edge (0 for a degenerate face, ~0.87 equilateral)."""
    T = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    area2 = np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    longest = np.linalg.norm(T - np.roll(T, -1, axis=1), axis=2).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(longest > 0, area2 / (longest * longest), 0.0)

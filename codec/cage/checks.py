"""Geometric checks of a generated cage: containment, clearance, self-intersection, face quality.

The cage generator (:mod:`vhma.cage.generate`) calls these before it returns a cage. They are exact
(closed forms, no sampling) and vectorised; a cheap spatial pre-screen decides which (point,
triangle) or (triangle, triangle) pairs need the exact test.
"""

from __future__ import annotations

from itertools import chain

import numpy as np

__all__ = [
    "winding_numbers",
    "point_triangle_distances",
    "closest_faces",
    "self_intersections",
    "triangle_pairs_intersect",
    "face_quality",
]

#: (point x face) pairs one chunk of the solid-angle sum may hold
_CHUNK_PAIRS = 1 << 19


def winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point: the cage's solid angle over ``4 pi``.

    This is the exact sum of the vertex functions of the harmonic basis (their partition of unity):
    1 strictly inside a closed outward cage, 0 strictly outside. It uses the same closed form
    (Van Oosterom and Strackee, with ``atan2``) as :mod:`vhma.basis.harmonic`.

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
    # (each face's ball on its own, whichever thread asks; the pairs are sorted below)
    hits = tree.query_ball_point(centre, reach, return_sorted=False, workers=-1)
    counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
    dist = np.full(X.shape[0], np.inf)
    nearest = np.full(X.shape[0], -1, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return dist, nearest
    pts = np.fromiter(chain.from_iterable(hits), dtype=np.int64, count=total)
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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (cheaper than ``np.cross`` for short arrays)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Signed volume (times 6) of tetrahedra ``(a, b, c, d)``, row by row."""
    return _rowdot(_cross(b - a, c - a), d - a)


def _segment_hits_triangle(
    p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, tol: float
) -> np.ndarray:
    """Whether segment ``pq`` meets triangle ``abc``, row by row.

    A segment crossing the triangle's plane is tested where it crosses; an end point within
    distance ``tol`` of the plane (the other end farther) is tested itself, so touching counts. A
    segment lying in the plane is left to the coplanar tests. The point-in-triangle test allows
    ``tol`` too.
    """
    n = _cross(b - a, c - a)
    norm = np.sqrt(_rowdot(n, n))
    scale = np.where(norm > 0, norm, 1.0)
    sp = _rowdot(n, p - a) / scale
    sq = _rowdot(n, q - a) / scale
    near_p, near_q = np.abs(sp) <= tol, np.abs(sq) <= tol
    proper = (sp * sq < 0) & ~near_p & ~near_q
    candidate = proper | (near_p ^ near_q)
    out = np.zeros(p.shape[0], bool)
    idx = np.flatnonzero(candidate)
    if idx.size == 0:
        return out
    sp, sq = sp[idx], sq[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(proper[idx], sp / (sp - sq), np.where(near_p[idx], 0.0, 1.0))
    x = p[idx] + t[:, None] * (q[idx] - p[idx])
    n, norm = n[idx], norm[idx]
    inside = np.ones(idx.size, bool)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v[idx] - u[idx]
        side = _rowdot(_cross(e, x - u[idx]), n)  # |e| |n| times the in-plane distance from the edge
        inside &= side >= -tol * np.sqrt(_rowdot(e, e)) * norm
    out[idx] = inside
    return out


def self_intersections(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Pairs of faces ``(i, j)``, ``i < j``, of a closed manifold mesh that intersect improperly.

    Candidate pairs are the faces whose bounding boxes meet (found with a KD-tree); each is tested
    exactly by :func:`triangle_pairs_intersect`. Touching within ``tolerance`` (relative to the
    bounding-box diagonal) counts as intersecting.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (k, 3) int
    tolerance : float, default 1e-9
        Relative to the bounding-box diagonal of ``vertices``.

    Returns
    -------
    (p, 2) int
        Offending pairs, sorted; empty when the mesh is free of self-intersections.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    nf = F.shape[0]
    if nf == 0:
        return np.zeros((0, 2), np.int64)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    tol = tolerance * diag
    T = V[F]
    P = _box_pairs(T.min(axis=1) - 0.5 * tol, T.max(axis=1) + 0.5 * tol)
    if P.size == 0:
        return P
    bad = triangle_pairs_intersect(T[P[:, 0]], T[P[:, 1]], F[P[:, 0]], F[P[:, 1]], tol)
    return P[bad]


def _box_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, of boxes that meet, sorted.

    Boxes are found through a KD-tree of their centres: two boxes meet only if their centres are
    closer than the sum of their half diagonals, so the pairs of "small" boxes (half diagonal up to
    the 90th percentile) come from one pair query and each larger box is queried on its own.
    """
    n = lo.shape[0]
    if n < 2:
        return np.zeros((0, 2), np.int64)
    from scipy.spatial import cKDTree

    centre = 0.5 * (lo + hi)
    half = 0.5 * np.linalg.norm(hi - lo, axis=1)
    small = float(np.quantile(half, 0.9))
    tree = cKDTree(centre)
    found = [tree.query_pairs(2.0 * small * (1 + 1e-9), output_type="ndarray")]
    big = np.flatnonzero(half > small)
    if big.size:
        hits = tree.query_ball_point(centre[big], (half[big] + half.max()) * (1 + 1e-9), return_sorted=False)
        counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=big.size)
        if counts.sum():
            other = np.fromiter(chain.from_iterable(hits), dtype=np.int64, count=int(counts.sum()))
            found.append(np.stack([np.repeat(big, counts), other], axis=1))
    P = np.concatenate(found).astype(np.int64)
    P = np.stack([P.min(axis=1), P.max(axis=1)], axis=1)
    P = P[P[:, 0] != P[:, 1]]
    meet = np.all(lo[P[:, 0]] <= hi[P[:, 1]], axis=1) & np.all(hi[P[:, 0]] >= lo[P[:, 1]], axis=1)
    P = np.unique(P[meet], axis=0)
    return P


def triangle_pairs_intersect(
    A: np.ndarray, B: np.ndarray, FA: np.ndarray, FB: np.ndarray, tol: float
) -> np.ndarray:
    """Whether triangle ``A[i]`` and triangle ``B[i]`` of one mesh intersect improperly, row by row.

    Faces that share no vertex intersect if an edge of one meets the other or, when they lie in one
    plane, if their interiors overlap (no in-plane separating axis). Faces that share one vertex
    ``s`` (and are not coplanar) can only meet along a segment from ``s`` whose far end lies on an
    edge opposite ``s``, so only those edges are tested; coplanar ones intersect when their sectors
    at ``s`` overlap. Faces that share an edge intersect only when they fold onto each other
    (dihedral angle near zero), detected from their normals. Touching within ``tol`` (a distance)
    counts as intersecting.

    Parameters
    ----------
    A, B : (p, 3, 3) float
        Corner coordinates of the two faces of each pair.
    FA, FB : (p, 3) int
        Their vertex indices (which vertices they share decides the test).
    tol : float
        Absolute distance below which faces count as touching.

    Returns
    -------
    (p,) bool
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    share = np.asarray(FA)[:, :, None] == np.asarray(FB)[:, None, :]  # (p, 3, 3)
    n_shared = share.sum(axis=(1, 2))
    bad = np.zeros(A.shape[0], bool)
    # Screen: faces sharing at most a vertex cannot meet improperly when the unshared corners of one
    # lie strictly on one side of the other's plane.
    todo = n_shared <= 1
    if todo.any():
        todo[todo] = ~(
            _strictly_one_side(A[todo], B[todo], share[todo].any(axis=1), tol)
            | _strictly_one_side(B[todo], A[todo], share[todo].any(axis=2), tol)
        )

    # --- disjoint faces: six edge-triangle tests, and the coplanar overlap
    m = np.flatnonzero((n_shared == 0) & todo)
    if m.size:
        a, b = A[m], B[m]
        # the six edge-triangle tests as one batch: edges of a against b, then edges of b against a
        ends_p = np.concatenate([a, b], axis=1).transpose(1, 0, 2).reshape(-1, 3)
        ends_q = np.concatenate([np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)], axis=1)
        ends_q = ends_q.transpose(1, 0, 2).reshape(-1, 3)
        other = np.concatenate([np.broadcast_to(b, (3,) + b.shape), np.broadcast_to(a, (3,) + a.shape)])
        other = other.reshape(-1, 3, 3)
        hit = _segment_hits_triangle(ends_p, ends_q, other[:, 0], other[:, 1], other[:, 2], tol)
        hit = hit.reshape(6, m.size).any(axis=0)
        rest = np.flatnonzero(~hit)
        if rest.size:
            hit[rest] = _coplanar_overlap(a[rest], b[rest], tol)
        bad[m] = hit

    # --- one shared vertex: opposite edges against the other face, plus coplanar overlap
    m = np.flatnonzero((n_shared == 1) & todo)
    if m.size:
        s = share[m]
        ki = s.any(axis=2).argmax(axis=1)  # corner of face i at the shared vertex
        kj = s.any(axis=1).argmax(axis=1)
        a, b = A[m], B[m]
        r = np.arange(m.size)
        a1, a2 = a[r, (ki + 1) % 3], a[r, (ki + 2) % 3]
        b1, b2 = b[r, (kj + 1) % 3], b[r, (kj + 2) % 3]
        both = np.concatenate([b, a])
        hit = _segment_hits_triangle(
            np.concatenate([a1, b1]), np.concatenate([a2, b2]), both[:, 0], both[:, 1], both[:, 2], tol
        )
        hit = hit[: m.size] | hit[m.size :]
        # both faces in one plane and on the same side of the shared vertex: overlapping fans
        na = _cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
        scale = np.sqrt(_rowdot(na, na))
        coplanar = np.abs(_orient(a[:, 0], a[:, 1], a[:, 2], b1)) <= tol * scale
        coplanar &= np.abs(_orient(a[:, 0], a[:, 1], a[:, 2], b2)) <= tol * scale
        c = np.flatnonzero(coplanar & ~hit)
        if c.size:
            nb = _cross(b[c, 1] - b[c, 0], b[c, 2] - b[c, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                cosang = _rowdot(na[c], nb) / (scale[c] * np.sqrt(_rowdot(nb, nb)))
            hit[c] = (np.abs(cosang) > 1 - 1e-9) & _coplanar_fans_overlap(a[c], ki[c], b[c], kj[c])
        bad[m] = hit

    # --- shared edge: folded onto each other
    m = np.flatnonzero(n_shared == 2)
    if m.size:
        a, b = A[m], B[m]
        na = _cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
        nb = _cross(b[:, 1] - b[:, 0], b[:, 2] - b[:, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            cosang = _rowdot(na, nb) / np.sqrt(_rowdot(na, na) * _rowdot(nb, nb))
        bad[m] = cosang < -1 + 1e-6
    bad |= n_shared >= 3  # duplicated face
    return bad


def _strictly_one_side(A: np.ndarray, B: np.ndarray, shared_b: np.ndarray, tol: float) -> np.ndarray:
    """Whether the corners of ``B`` not shared with ``A`` all lie farther than ``tol`` on one side
    of ``A``'s plane (``shared_b``: (p, 3) which corners of ``B`` are corners of ``A``)."""
    n = _cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
    lim = tol * np.sqrt(_rowdot(n, n))[:, None]
    h = np.einsum("pkj,pj->pk", B - A[:, None, 0], n)
    above = ((h > lim) | shared_b).all(axis=1)
    below = ((h < -lim) | shared_b).all(axis=1)
    return (above | below) & ~shared_b.all(axis=1)


def _coplanar_overlap(A: np.ndarray, B: np.ndarray, tol: float) -> np.ndarray:
    """For faces sharing no vertex: whether they lie in one plane (within ``tol``) and overlap there.

    Two coplanar triangles are disjoint exactly when one of the six in-plane edge normals separates
    them (the separating axis theorem); a gap of at most ``tol`` along it counts as touching.
    """
    n = _cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
    norm = np.sqrt(_rowdot(n, n))
    ok = norm > 0
    unit = n / np.where(ok, norm, 1.0)[:, None]
    height = np.einsum("ikj,ij->ik", B - A[:, None, 0], unit)  # (p, 3) heights of B over A's plane
    coplanar = ok & (np.abs(height) <= tol).all(axis=1)
    out = np.zeros(A.shape[0], bool)
    idx = np.flatnonzero(coplanar)
    if idx.size == 0:
        return out
    a, b, u = A[idx], B[idx], unit[idx]
    separated = np.zeros(idx.size, bool)
    for tri in (a, b):
        for k in range(3):
            axis = _cross(tri[:, (k + 1) % 3] - tri[:, k], u)
            length = np.sqrt(_rowdot(axis, axis))
            usable = length > 0
            axis = axis / np.where(usable, length, 1.0)[:, None]
            pa = np.einsum("ikj,ij->ik", a, axis)
            pb = np.einsum("ikj,ij->ik", b, axis)
            gap = np.maximum(pb.min(axis=1) - pa.max(axis=1), pa.min(axis=1) - pb.max(axis=1))
            separated |= usable & (gap > tol)
    out[idx] = ~separated
    return out


def _coplanar_fans_overlap(A: np.ndarray, ki: np.ndarray, B: np.ndarray, kj: np.ndarray) -> np.ndarray:
    """For coplanar faces sharing a corner: whether their angular sectors at it overlap."""
    r = np.arange(A.shape[0])
    s = A[r, ki]
    u1, u2 = A[r, (ki + 1) % 3] - s, A[r, (ki + 2) % 3] - s
    w1, w2 = B[r, (kj + 1) % 3] - s, B[r, (kj + 2) % 3] - s
    n = _cross(u1, u2)

    def within(x: np.ndarray) -> np.ndarray:
        # x strictly inside the sector spanned by u1, u2 (same side tests about n)
        return (_rowdot(_cross(u1, x), n) > 0) & (_rowdot(_cross(x, u2), n) > 0)

    return within(w1) | within(w2) | within(w1 + w2)


def face_quality(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per face: the smallest height over the longest edge (0 for a degenerate face, ~0.87 equilateral)."""
    T = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    area2 = np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    longest = np.linalg.norm(T - np.roll(T, -1, axis=1), axis=2).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(longest > 0, area2 / (longest * longest), 0.0)

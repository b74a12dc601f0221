"""Topology-safe quadric edge-collapse decimation for the last stage of cage generation.

``fast-simplification`` reduces the dense envelope quickly but, near its target, can pinch thin
tubes (legs, tails) into non-manifold edges. This decimator finishes the job with the classic
Garland-Heckbert quadric error metric plus the checks a cage needs: the link condition (the collapse
keeps the mesh a closed 2-manifold), no flipped or sliver faces, and at least a tetrahedron per
component. It works on a few thousand faces, so plain Python with a heap is fast enough, and its
heap is ordered by ``(cost, u, v)``, so it is deterministic.

Given the points a cage must enclose, every collapse (and every sliver flip) is also checked
locally and exactly before it is made (:class:`LocalGuard`): the new faces may not intersect any
nearby face of the mesh, no point may cross the surface (the region swept between the old and the
new faces contains no point) and the new faces keep the clearance from every point that had it.
So the mesh keeps every guarantee it started with, and the caller's exact final check finds
nothing new to refuse. Candidate positions of a collapse are tried cheapest first until one passes.
"""

from __future__ import annotations

import functools
import heapq

import numpy as np

from vhma.cage.checks import _cross as cross
from vhma.cage.checks import _rowdot as dot
from vhma.cage.checks import closest_faces, point_triangle_distances, triangle_pairs_intersect
from vhma.progress import Progress

__all__ = ["decimate", "flip_slivers", "LocalGuard", "unit_frame"]

#: smallest (height / longest edge) a face may have after a collapse
_MIN_QUALITY = 0.04
#: a face normal may turn by at most this much (cosine) in one collapse
_MIN_NORMAL_COS = 0.2


def _cone_winding(P: np.ndarray, faces: np.ndarray, apex: np.ndarray) -> np.ndarray:
    """Signed count of the tetrahedra ``(apex, face)`` that contain each point.

    For the closed surface made of ``faces`` and of triangles that all have ``apex`` as a corner
    (their cones are flat), this is its winding number at every point off the tetrahedra's sides.
    """

    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    x = np.broadcast_to(apex, a.shape)
    ab, ac, ax = b - a, c - a, x - a
    volume = dot(cross(ab, ac), ax)
    scale = np.sqrt(dot(ab, ab) * dot(ac, ac) * dot(ax, ax))
    solid = np.abs(volume) > 1e-12 * scale
    if not solid.all():
        if not solid.any():
            return np.zeros(P.shape[0])
        a, b, c, x, volume = a[solid], b[solid], c[solid], x[solid], volume[solid]
    sign = np.sign(volume)
    # the four faces of each tetrahedron, normals pointing inwards (to the opposite corner)
    N = np.empty((a.shape[0], 4, 3))
    D = np.empty((a.shape[0], 4))
    for k, (p, q, r) in enumerate(((a, b, c), (a, x, b), (b, x, c), (c, x, a))):
        n = cross(q - p, r - p) * sign[:, None]
        N[:, k] = n
        D[:, k] = dot(n, p)
    values = P @ N.reshape(-1, 3).T - D.reshape(-1)
    inside = (values.reshape(P.shape[0], -1, 4) > 0).all(axis=2)
    return inside.astype(np.float64) @ sign


def _near_pairs(Q: np.ndarray, tris: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(point, triangle) index pairs that may be closer than ``reach``: within reach of the
    triangle's plane and of its bounding box."""

    n = cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.maximum(np.sqrt(dot(n, n)), 1e-300)[:, None]
    height = np.abs(Q @ n.T - dot(n, tris[:, 0]))
    lo, hi = tris.min(axis=1) - reach, tris.max(axis=1) + reach
    inside = height < reach
    for k in range(3):
        inside &= (Q[:, None, k] >= lo[None, :, k]) & (Q[:, None, k] <= hi[None, :, k])
    return np.nonzero(inside)


@functools.lru_cache(maxsize=64)
def _pairs_below(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(k, 1)``, kept per ``k`` (the guard asks for the same few sizes again and again)."""
    return np.triu_indices(k, 1)


class LocalGuard:
    """Exact local checks that keep a changing mesh free of self-intersections and around its points.

    The guard holds a copy of the faces (indices and corner coordinates) and, optionally, the points
    the mesh must keep enclosed. A local change replaces some faces by new ones with the same
    boundary (an edge collapse, an edge flip); :meth:`allows` says whether it keeps the guarantees:

    * no new face intersects another new face or any live face outside the change (candidates
      are the faces whose bounding boxes meet the new faces'; exact tests of
      :func:`vhma.cage.checks.triangle_pairs_intersect`, touching within ``1e-7`` of the diagonal
      counts as intersecting);
    * no point changes side: the old faces and the reversed new ones bound the swept region, which
      must contain no point (its winding number, the signed count of the tetrahedra from a corner
      common to the new faces to the old faces, is 0 at every point);
    * the new faces stay at least ``clearance`` from every point that was at least ``clearance``
      from the mesh when the guard was made (the others are left to the caller's offset step).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (k, 3) int
    points : (m, 3) float, optional
        Points the mesh must keep on their side (inside, for a cage).
    clearance : float, default 0
    intersections : bool, default True
        Check self-intersections of new faces.
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        points: np.ndarray | None = None,
        clearance: float = 0.0,
        intersections: bool = True,
    ) -> None:
        V = np.asarray(vertices, dtype=np.float64)
        F = np.asarray(faces, dtype=np.int64)
        self.faces = F.copy()
        self.corners = V[F]
        self.lo = self.corners.min(axis=1)
        self.hi = self.corners.max(axis=1)
        self.alive = np.ones(F.shape[0], bool)
        self.tol = 1e-7 * float(np.linalg.norm(V.max(0) - V.min(0))) if V.size else 0.0
        self.intersections = bool(intersections)
        if self.intersections:
            self._index_faces()
        self.clearance = float(clearance)
        self.points = None
        if points is not None and len(points):
            from scipy.spatial import cKDTree


            self.points = np.ascontiguousarray(points, dtype=np.float64)
            self.tree = cKDTree(self.points)
            if self.clearance > 0:
                dist, _ = closest_faces(self.points, V, F, self.clearance)
                self.strict = ~np.isfinite(dist)
            else:
                self.strict = np.zeros(self.points.shape[0], bool)

    def _index_faces(self) -> None:
        """KD-tree of the live faces' box centres; faces changed since are kept in a short list."""
        from scipy.spatial import cKDTree

        self.indexed = np.flatnonzero(self.alive)
        lo, hi = self.lo[self.indexed], self.hi[self.indexed]
        self.face_tree = cKDTree(0.5 * (lo + hi)) if self.indexed.size else None
        self.reach = 0.5 * float(np.linalg.norm(hi - lo, axis=1).max()) if self.indexed.size else 0.0
        self.dirty = np.zeros(self.alive.size, bool)
        self.dirty_list: list[int] = []

    def _nearby_faces(self, qlo: np.ndarray, qhi: np.ndarray) -> np.ndarray:
        """Live faces whose bounding boxes meet the box ``[qlo, qhi]``, sorted."""
        parts = []
        if self.face_tree is not None:
            radius = 0.5 * float(np.linalg.norm(qhi - qlo)) + self.reach
            hits = self.face_tree.query_ball_point(0.5 * (qlo + qhi), radius)
            if hits:
                idx = self.indexed[hits]
                parts.append(idx[~self.dirty[idx]])  # changed faces are looked at in the list below
        if self.dirty_list:
            parts.append(np.asarray(self.dirty_list, dtype=np.int64))
        if not parts:
            return np.zeros(0, np.int64)
        idx = np.concatenate(parts)
        idx = idx[self.alive[idx]]
        lo, hi = self.lo[idx], self.hi[idx]
        meet = (lo <= qhi).all(axis=1) & (hi >= qlo).all(axis=1)
        return np.sort(idx[meet])

    def allows(
        self, old: list[int], new_faces: list[list[int]], new_corners: np.ndarray, apex: np.ndarray
    ) -> bool:
        """Whether replacing faces ``old`` by ``new_faces`` (corners ``new_corners``, (k, 3, 3)) is safe.

        ``apex`` is a corner that every new face has (the collapsed vertex, or an end of a flipped
        edge): the swept region is the signed union of the tetrahedra from it to the old faces.
        """

        old_corners = self.corners[old]
        if self.points is not None:
            lo = np.minimum(old_corners.min(axis=(0, 1)), new_corners.min(axis=(0, 1)))
            hi = np.maximum(old_corners.max(axis=(0, 1)), new_corners.max(axis=(0, 1)))
            c = self.clearance
            idx = self.tree.query_ball_point(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)) + c)
            if idx:
                P = self.points[idx]
                box = ((P >= lo - c) & (P <= hi + c)).all(axis=1)
                strict = self.strict[idx][box]
                P = P[box]
                if P.shape[0] and np.abs(_cone_winding(P, old_corners, apex)).max() > 0.5:
                    return False  # a point would cross the surface
                if c > 0 and strict.any():
                    Q = P[strict]
                    near = _near_pairs(Q, new_corners, c)
                    if near[0].size and point_triangle_distances(Q[near[0]], new_corners[near[1]]).min() < c:
                        return False
        if self.intersections:
            tol = self.tol
            nlo = new_corners.min(axis=1) - tol
            nhi = new_corners.max(axis=1) + tol
            qlo, qhi = nlo.min(axis=0), nhi.max(axis=0)
            cand = self._nearby_faces(qlo, qhi)
            if cand.size:
                cand = cand[(cand[:, None] != np.asarray(old)[None, :]).all(axis=1)]
            NF = np.asarray(new_faces, dtype=np.int64)
            k = NF.shape[0]
            ia, ib = _pairs_below(k)
            A_list, B_list, FA_list, FB_list = [new_corners[ia]], [new_corners[ib]], [NF[ia]], [NF[ib]]
            if cand.size:
                meet = (nlo[:, None, :] <= self.hi[cand][None]).all(axis=2) & (
                    nhi[:, None, :] >= self.lo[cand][None]
                ).all(axis=2)
                pa, pb = np.nonzero(meet)
                if pa.size:
                    A_list.append(new_corners[pa])
                    B_list.append(self.corners[cand[pb]])
                    FA_list.append(NF[pa])
                    FB_list.append(self.faces[cand[pb]])
            A = np.concatenate(A_list)
            if A.shape[0] and triangle_pairs_intersect(
                A, np.concatenate(B_list), np.concatenate(FA_list), np.concatenate(FB_list), tol
            ).any():
                return False
        return True

    def apply(
        self, removed: list[int], changed: list[int], new_faces: list[list[int]], new_corners: np.ndarray
    ) -> None:
        """Record a change :meth:`allows` accepted: faces ``removed`` die, ``changed`` get new corners."""
        if removed:
            self.alive[removed] = False
        if changed:
            self.faces[changed] = np.asarray(new_faces, dtype=np.int64)
            self.corners[changed] = new_corners
            self.lo[changed] = new_corners.min(axis=1)
            self.hi[changed] = new_corners.max(axis=1)
            if self.intersections:
                for f in changed:
                    if not self.dirty[f]:
                        self.dirty[f] = True
                        self.dirty_list.append(f)
                if len(self.dirty_list) > max(256, self.indexed.size // 8):
                    self._index_faces()


def _face_quadrics(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted fundamental quadrics of the faces as 10 coefficients of the symmetric 4x4
    ``A p p^T`` (``aa ab ac ad bb bc bd cc cd dd``), shape (k, 10)."""
    T = V[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    unit = n / np.where(area2 > 0, area2, 1.0)[:, None]
    p = np.concatenate([unit, -np.einsum("ij,ij->i", unit, T[:, 0])[:, None]], axis=1)
    iu = np.triu_indices(4)
    return 0.5 * area2[:, None] * (p[:, :, None] * p[:, None, :])[:, iu[0], iu[1]]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _quality(a, b, c):
    """(height / longest edge ratio ``2 area / longest^2``, unnormalised normal) of a triangle."""
    ab, bc, ca = _sub(b, a), _sub(c, b), _sub(a, c)
    n = _cross(ab, _sub(c, a))
    area2 = _dot(n, n) ** 0.5
    longest = max(_dot(ab, ab), _dot(bc, bc), _dot(ca, ca))
    return (area2 / longest if longest > 0 else 0.0), n


def _quadric_cost(q, x) -> float:
    aa, ab, ac, ad, bb, bc, bd, cc, cd, dd = q
    X, Y, Z = x
    return (
        aa * X * X + bb * Y * Y + cc * Z * Z
        + 2.0 * (ab * X * Y + ac * X * Z + bc * Y * Z + ad * X + bd * Y + cd * Z)
        + dd
    )


def _quadric_minimiser(q):
    """Point minimising the quadric (Cramer's rule), or None when it is ill-conditioned."""
    aa, ab, ac, ad, bb, bc, bd, cc, cd, _ = q
    c00, c01, c02 = bb * cc - bc * bc, ac * bc - ab * cc, ab * bc - ac * bb
    det = aa * c00 + ab * c01 + ac * c02
    scale = (aa + bb + cc) ** 3
    if scale <= 0 or abs(det) <= 1e-10 * scale:
        return None
    c11, c12, c22 = aa * cc - ac * ac, ab * ac - aa * bc, aa * bb - ab * ab
    r0, r1, r2 = -ad, -bd, -cd
    return (
        (c00 * r0 + c01 * r1 + c02 * r2) / det,
        (c01 * r0 + c11 * r1 + c12 * r2) / det,
        (c02 * r0 + c12 * r1 + c22 * r2) / det,
    )


def unit_frame(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """``(centre, scale)`` of a point set: its bounding-box centre and diagonal (1 where it is 0).

    The decimator and the flips work on ``(x - centre) / scale``: every tolerance they use is then
    relative to the mesh's size and independent of its position (a mesh at 1e12 or 1e-9, or moved
    to 1e7, is decimated as the same mesh at unit size would be).
    """
    V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if V.size == 0:
        return np.zeros(3), 1.0
    lo, hi = V.min(axis=0), V.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    return 0.5 * (lo + hi), (diag if np.isfinite(diag) and diag > 0 else 1.0)


def decimate(
    vertices: np.ndarray,
    faces: np.ndarray,
    target_faces: int,
    hull_slack: float | None = None,
    points: np.ndarray | None = None,
    clearance: float = 0.0,
    intersections: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Collapse edges of a closed manifold mesh until it has at most ``target_faces`` faces.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (k, 3) int
        A closed, 2-manifold, consistently oriented triangle mesh.
    target_faces : int
    hull_slack : float, optional
        When given, every new vertex must lie outside the planes of the faces it replaces, by at
        least ``-hull_slack`` (a distance): the decimated mesh then (nearly) encloses the input, as
        in Sander et al.'s progressive hulls. Collapses with no such position are refused.
    points : (m, 3) float, optional
        Points the mesh must keep enclosing: a collapse that would move the surface across one, or
        bring it closer than ``clearance`` to one that had the clearance, is refused.
    clearance : float, default 0
    intersections : bool, default True
        Refuse collapses whose new faces would intersect other faces (the input must be free of
        self-intersections for the output to be).

    Returns
    -------
    vertices, faces
        The decimated mesh (unused vertices removed). It may keep more than ``target_faces`` faces
        when every remaining collapse would break a guarantee; the caller checks the count. The work
        is done in centred, unit-size coordinates (:func:`unit_frame`); vertices that were not moved
        keep their input coordinates exactly.
    """
    V_in = np.array(vertices, dtype=np.float64)
    centre, scale = unit_frame(V_in)
    unit_points = None if points is None else (np.asarray(points, dtype=np.float64) - centre) / scale
    V, F, moved = _decimate_unit((V_in - centre) / scale, faces, target_faces,
                                 None if hull_slack is None else hull_slack / scale, unit_points,
                                 clearance / scale, intersections)
    V = np.where(moved[:, None], V * scale + centre, V_in)
    used = np.unique(F)
    remap = np.full(V.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return V[used], remap[F]


def _decimate_unit(V0, faces, target_faces, hull_slack, points, clearance, intersections):
    """:func:`decimate` in unit coordinates: ``(all vertices, faces, moved mask)``, not compacted."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    F0 = np.array(faces, dtype=np.int64)
    nv = V0.shape[0]
    moved = np.zeros(nv, dtype=bool)
    K = _face_quadrics(V0, F0)
    Qa = np.zeros((nv, 10))
    for k in range(3):
        np.add.at(Qa, F0[:, k], K)
    Q = [tuple(row) for row in Qa.tolist()]
    V = [tuple(row) for row in V0.tolist()]
    F = [list(row) for row in F0.tolist()]
    alive = [True] * len(F)
    vfaces: list[set[int]] = [set() for _ in range(nv)]
    for f, (a, b, c) in enumerate(F):
        vfaces[a].add(f)
        vfaces[b].add(f)
        vfaces[c].add(f)
    stamp = [0] * nv
    n_alive = len(F)
    guard = LocalGuard(V0, F0, points, clearance, intersections) if (points is not None or intersections) else None
    # component sizes: never collapse a component below a tetrahedron
    rows = np.concatenate([F0[:, 0], F0[:, 1], F0[:, 2]])
    cols = np.concatenate([F0[:, 1], F0[:, 2], F0[:, 0]])
    _, label = connected_components(coo_matrix((np.ones(rows.size), (rows, cols)), shape=(nv, nv)), directed=False)
    comp_vertices = np.bincount(label).tolist()
    label = label.tolist()

    def neighbours(u: int) -> set[int]:
        out: set[int] = set()
        for f in vfaces[u]:
            out.update(F[f])
        out.discard(u)
        return out

    # cached per face: (unit normal, offset less the hull slack) as four floats, or False for a
    # degenerate face
    face_plane: list = [None] * len(F)

    def planes(u: int, v: int) -> list[tuple[float, float, float, float]]:
        """Unit normal and offset (less the slack) of every face around the edge (the hull constraints)."""
        out = []
        for f in sorted(vfaces[u] | vfaces[v]):
            plane = face_plane[f]
            if plane is None:
                a, b, c = (V[t] for t in F[f])
                n = _cross(_sub(b, a), _sub(c, a))
                norm = _dot(n, n) ** 0.5
                if norm > 0:
                    n = (n[0] / norm, n[1] / norm, n[2] / norm)
                    plane = (n[0], n[1], n[2], _dot(n, a) - hull_slack)
                else:
                    plane = False
                face_plane[f] = plane
            if plane:
                out.append(plane)
        return out

    def outside_all(x, constraints):
        """``x`` moved onto the outer side of every plane (within the slack), or None."""
        x0, x1, x2 = x
        for _ in range(12):
            worst, worst_plane = 0.0, None
            for plane in constraints:
                n0, n1, n2, limit = plane
                gap = limit - (n0 * x0 + n1 * x1 + n2 * x2)
                if gap > worst:
                    worst, worst_plane = gap, plane
            if worst_plane is None:
                return (x0, x1, x2)
            step = worst * 1.0001 + 1e-15
            x0, x1, x2 = x0 + step * worst_plane[0], x1 + step * worst_plane[1], x2 + step * worst_plane[2]
        return None

    def placement(u: int, v: int) -> tuple[float, tuple]:
        options = placements(u, v)
        return options[0] if options else (np.inf, None)

    def placements(u: int, v: int) -> list[tuple[float, tuple]]:
        """Candidate positions of the collapsed vertex with their costs, cheapest first."""
        q = tuple(a + b for a, b in zip(Q[u], Q[v]))
        pu, pv = V[u], V[v]
        mid = ((pu[0] + pv[0]) * 0.5, (pu[1] + pv[1]) * 0.5, (pu[2] + pv[2]) * 0.5)
        e = _sub(pu, pv)
        length2 = _dot(e, e)
        candidates = [pu, pv, mid]
        x = _quadric_minimiser(q)
        if x is not None:
            d = _sub(x, mid)
            if _dot(d, d) <= 4.0 * length2:
                candidates.insert(0, x)
        if hull_slack is not None:
            # progressive hull: the new vertex stays outside the planes of the faces it replaces,
            # so the coarse mesh keeps enclosing the envelope (and the shape inside it)
            constraints = planes(u, v)
            moved = [outside_all(x, constraints) for x in candidates]
            candidates = [x for x in moved if x is not None]
        # among equal-cost (flat) collapses prefer short edges
        options = [(max(_quadric_cost(q, x), 0.0) + 1e-12 * length2, k, x) for k, x in enumerate(candidates)]
        options.sort()
        return [(c, x) for c, _, x in options]

    heap: list[tuple[float, int, int, int, int]] = []

    # The shortest edge of each sliver the input brings goes first: collapsing it removes the sliver.
    T0 = V0[F0]
    lengths = np.linalg.norm(T0 - np.roll(T0, -1, axis=1), axis=2)
    area2 = np.linalg.norm(np.cross(T0[:, 1] - T0[:, 0], T0[:, 2] - T0[:, 0]), axis=1)
    sliver = area2 < _MIN_QUALITY * lengths.max(axis=1) ** 2
    k = lengths[sliver].argmin(axis=1)
    a_, b_ = F0[sliver, k], F0[sliver, (k + 1) % 3]
    priority = set(zip(np.minimum(a_, b_).tolist(), np.maximum(a_, b_).tolist()))

    def push(u: int, v: int) -> None:
        if u > v:
            u, v = v, u
        cost, _ = placement(u, v)
        if cost == np.inf:
            return
        if (u, v) in priority:
            cost = -1.0 / (1.0 + cost)
        heapq.heappush(heap, (cost, u, v, stamp[u], stamp[v]))

    edges = np.unique(np.sort(np.concatenate([F0[:, [0, 1]], F0[:, [1, 2]], F0[:, [2, 0]]]), axis=1), axis=0)
    for u, v in edges.tolist():
        push(u, v)

    def _collapse(heap, n_alive: int, min_quality: float, min_normal_cos: float) -> int:
        while n_alive > target_faces and heap:
            _, u, v, su, sv = heapq.heappop(heap)
            if su != stamp[u] or sv != stamp[v]:
                continue
            shared = vfaces[u] & vfaces[v]
            if len(shared) != 2:
                continue
            if comp_vertices[label[u]] <= 4:
                continue
            opposite = set()
            for f in shared:
                opposite.update(F[f])
            opposite -= {u, v}
            if neighbours(u) & neighbours(v) != opposite:
                continue  # link condition: the collapse would pinch the surface
            options = placements(u, v)
            if not options:
                continue  # no position keeps the hull
            star = sorted(vfaces[u] | vfaces[v])
            kept = [f for f in star if f not in shared]
            new_faces = [[u if t == v else t for t in F[f]] for f in kept]
            old_normals = [_quality(*(V[t] for t in F[f]))[1] for f in kept]
            found = None
            for _, x in options:
                ok = True
                for new, n_old in zip(new_faces, old_normals):
                    q, n_new = _quality(*(x if t == u else V[t] for t in new))
                    if q < min_quality:
                        ok = False
                        break
                    denom = (_dot(n_old, n_old) * _dot(n_new, n_new)) ** 0.5
                    if denom <= 0 or _dot(n_old, n_new) < min_normal_cos * denom:
                        ok = False
                        break
                if not ok:
                    continue
                if guard is not None:
                    corners = np.array([[x if t == u else V[t] for t in new] for new in new_faces])
                    if not guard.allows(star, new_faces, corners, np.asarray(x)):
                        continue
                    guard.apply(sorted(shared), kept, new_faces, corners)
                found = x
                break
            if found is None:
                continue
            x = found
            changed = list(zip(kept, new_faces))
            for f in shared:
                alive[f] = False
                for w in F[f]:
                    vfaces[w].discard(f)
            n_alive -= 2
            bar.update(2)
            for f, new in changed:
                F[f] = new
                face_plane[f] = None
            vfaces[u] |= vfaces[v]
            vfaces[v] = set()
            V[u] = x
            moved[u] = True
            Q[u] = tuple(a + b for a, b in zip(Q[u], Q[v]))
            comp_vertices[label[u]] -= 1
            stamp[u] += 1
            stamp[v] += 1
            # only edges at u change cost; the others are re-checked when popped
            for w in neighbours(u):
                push(u, w)

        return n_alive

    min_quality, min_normal_cos = _MIN_QUALITY, _MIN_NORMAL_COS
    bar = Progress(max(0, n_alive - target_faces), "cage: simplify", unit="face")  # updated by _collapse
    try:
        for relax in range(4):
            if relax:
                # Collapses refused earlier are dropped from the heap: retry all edges, less strictly.
                if n_alive <= target_faces:
                    break
                # a little less strict each pass, but never allowing a face to turn by 90 degrees
                min_quality = max(0.5 * min_quality, 0.01)
                min_normal_cos = max(min_normal_cos - 0.1, 0.0)
                live = {tuple(sorted((a, b))) for f in range(len(F)) if alive[f] for a, b in
                        ((F[f][0], F[f][1]), (F[f][1], F[f][2]), (F[f][2], F[f][0]))}
                heap = []
                for u, v in sorted(live):
                    push(u, v)
            n_alive = _collapse(heap, n_alive, min_quality, min_normal_cos)
    finally:
        bar.close()
    Fk = np.asarray([F[f] for f in range(len(F)) if alive[f]], dtype=np.int64).reshape(-1, 3)
    return np.asarray(V, dtype=np.float64).reshape(-1, 3), Fk, moved


def flip_slivers(
    vertices: np.ndarray,
    faces: np.ndarray,
    min_quality: float = 0.02,
    points: np.ndarray | None = None,
    clearance: float = 0.0,
    intersections: bool = True,
) -> np.ndarray:
    """Flip the longest edge of sliver faces where that makes both faces better and keeps the mesh
    manifold and the surface nearly unchanged (the two faces almost coplanar or the flip convex).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (k, 3) int
    min_quality : float, default 0.02
        Faces below this quality (height over longest edge) are flipped where possible.
    points, clearance, intersections
        As for :func:`decimate`: flips that would let a point cross the surface, come closer than
        ``clearance`` or make faces intersect are refused.

    Returns
    -------
    (k, 3) int
        The new faces (same vertices).
    """
    centre, scale = unit_frame(vertices)  # relative tolerances: see decimate
    vertices = (np.asarray(vertices, dtype=np.float64) - centre) / scale
    if points is not None:
        points = (np.asarray(points, dtype=np.float64) - centre) / scale
    clearance = clearance / scale
    V = [tuple(r) for r in vertices.tolist()]
    F = [list(r) for r in np.asarray(faces, dtype=np.int64).tolist()]
    guarded = points is not None or intersections
    guard = None  # made at the first flip it is asked about: no flip is made before, so the same guard
    edge_faces: dict[tuple[int, int], list[int]] = {}
    for f, tri in enumerate(F):
        for k in range(3):
            edge_faces.setdefault(tuple(sorted((tri[k], tri[(k + 1) % 3]))), []).append(f)
    for _ in range(3):
        changed = False
        for f in range(len(F)):
            a, b, c = F[f]
            q, _ = _quality(V[a], V[b], V[c])
            if q >= min_quality:
                continue
            tri = F[f]
            sides = [_sub(V[tri[k]], V[tri[(k + 1) % 3]]) for k in range(3)]
            lengths = [_dot(e, e) for e in sides]
            k = int(np.argmax(lengths))
            i, j, o1 = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            key = tuple(sorted((i, j)))
            pair = [g for g in edge_faces.get(key, []) if g != f]
            if len(pair) != 1:
                continue
            g = pair[0]
            o2 = [t for t in F[g] if t not in (i, j)][0]
            if tuple(sorted((o1, o2))) in edge_faces:
                continue  # the flipped edge exists already: flipping would break the manifold
            new_f, new_g = [o1, i, o2], [o2, j, o1]  # keeps the orientation of (i -> j) in f
            qf, nf = _quality(*(V[t] for t in new_f))
            qg, ng = _quality(*(V[t] for t in new_g))
            if min(qf, qg) <= q:
                continue
            _, n1 = _quality(*(V[t] for t in F[f]))
            _, n2 = _quality(*(V[t] for t in F[g]))
            nn = (_dot(n1, n1) * _dot(n2, n2)) ** 0.5
            mm = (_dot(nf, nf) * _dot(ng, ng)) ** 0.5
            if nn <= 0 or mm <= 0 or _dot(nf, ng) < 0.5 * mm:
                continue  # the flip would fold the surface
            if guarded:
                if guard is None:
                    guard = LocalGuard(vertices, faces, points, clearance, intersections)
                corners = np.array([[V[t] for t in new_f], [V[t] for t in new_g]])
                if not guard.allows(sorted((f, g)), [new_f, new_g], corners, np.asarray(V[o1])):
                    continue
                guard.apply([], [f, g], [new_f, new_g], corners)
            for t in range(3):
                for face_id, tri_old in ((f, F[f]), (g, F[g])):
                    e = tuple(sorted((tri_old[t], tri_old[(t + 1) % 3])))
                    if face_id in edge_faces.get(e, []):
                        edge_faces[e].remove(face_id)
            del edge_faces[key]
            F[f], F[g] = new_f, new_g
            for face_id in (f, g):
                tri_new = F[face_id]
                for t in range(3):
                    edge_faces.setdefault(tuple(sorted((tri_new[t], tri_new[(t + 1) % 3]))), []).append(face_id)
            changed = True
        if not changed:
            break
    return np.asarray(F, dtype=np.int64)

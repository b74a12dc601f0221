"""Topology-safe quadric edge-collapse decimation for the last stage of cage generation.

``fast-simplification`` reduces the dense envelope quickly but, near its target, can pinch thin
tubes (legs, tails) into non-manifold edges. This decimator finishes the job with the classic
Garland-Heckbert quadric error metric plus the checks a cage needs: the link condition (the collapse
keeps the mesh a closed 2-manifold), no flipped or sliver faces, and at least a tetrahedron per
component. It works on a few thousand faces, so plain Python with a heap is fast enough, and its
heap is ordered by ``(cost, u, v)``, so it is deterministic.
"""

from __future__ import annotations

import heapq

import numpy as np

__all__ = ["decimate", "flip_slivers"]

#: smallest (height / longest edge) a face may have after a collapse
_MIN_QUALITY = 0.04
#: a face normal may turn by at most this much (cosine) in one collapse
_MIN_NORMAL_COS = 0.2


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


def decimate(
    vertices: np.ndarray, faces: np.ndarray, target_faces: int, hull_slack: float | None = None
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

    Returns
    -------
    vertices, faces
        The decimated mesh (unused vertices removed). It may keep more than ``target_faces`` faces
        when every remaining collapse would break a guarantee; the caller checks the count.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    V0 = np.array(vertices, dtype=np.float64)
    F0 = np.array(faces, dtype=np.int64)
    nv = V0.shape[0]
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

    def planes(u: int, v: int) -> list[tuple[tuple, float]]:
        """Unit normal and offset of every face around the edge (the hull constraints)."""
        out = []
        for f in vfaces[u] | vfaces[v]:
            a, b, c = (V[t] for t in F[f])
            n = _cross(_sub(b, a), _sub(c, a))
            norm = _dot(n, n) ** 0.5
            if norm > 0:
                n = (n[0] / norm, n[1] / norm, n[2] / norm)
                out.append((n, _dot(n, a)))
        return out

    def outside_all(x, constraints, slack: float):
        """``x`` moved onto the outer side of every plane (within ``slack``), or None."""
        for _ in range(12):
            worst, worst_n, worst_gap = 0.0, None, 0.0
            for n, off in constraints:
                gap = off - slack - _dot(n, x)
                if gap > worst:
                    worst, worst_n, worst_gap = gap, n, gap
            if worst_n is None:
                return x
            step = worst_gap * 1.0001 + 1e-15
            x = (x[0] + step * worst_n[0], x[1] + step * worst_n[1], x[2] + step * worst_n[2])
        return None

    def placement(u: int, v: int) -> tuple[float, tuple]:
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
            moved = [outside_all(x, constraints, hull_slack) for x in candidates]
            candidates = [x for x in moved if x is not None]
        best, best_x = np.inf, mid
        for x in candidates:
            c = _quadric_cost(q, x)
            if c < best:
                best, best_x = c, x
        # among equal-cost (flat) collapses prefer short edges
        return max(best, 0.0) + 1e-12 * length2, best_x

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
            cost_now, x = placement(u, v)
            if cost_now == np.inf:
                continue  # no position keeps the hull
            ok = True
            changed = []
            for f in (vfaces[u] | vfaces[v]) - shared:
                tri = F[f]
                _, n_old = _quality(V[tri[0]], V[tri[1]], V[tri[2]])
                new = [u if t == v else t for t in tri]
                P = [x if t == u else V[t] for t in new]
                q, n_new = _quality(P[0], P[1], P[2])
                if q < min_quality:
                    ok = False
                    break
                denom = (_dot(n_old, n_old) * _dot(n_new, n_new)) ** 0.5
                if denom <= 0 or _dot(n_old, n_new) < min_normal_cos * denom:
                    ok = False
                    break
                changed.append((f, new))
            if not ok:
                continue
            for f in shared:
                alive[f] = False
                for w in F[f]:
                    vfaces[w].discard(f)
            n_alive -= 2
            for f, new in changed:
                F[f] = new
            vfaces[u] |= vfaces[v]
            vfaces[v] = set()
            V[u] = x
            Q[u] = tuple(a + b for a, b in zip(Q[u], Q[v]))
            comp_vertices[label[u]] -= 1
            stamp[u] += 1
            stamp[v] += 1
            # only edges at u change cost; the others are re-checked when popped
            for w in neighbours(u):
                push(u, w)

        return n_alive

    min_quality, min_normal_cos = _MIN_QUALITY, _MIN_NORMAL_COS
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
    Fk = np.asarray([F[f] for f in range(len(F)) if alive[f]], dtype=np.int64).reshape(-1, 3)
    Vk = np.asarray(V, dtype=np.float64)
    used = np.unique(Fk)
    remap = np.full(nv, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return Vk[used], remap[Fk]


def flip_slivers(vertices: np.ndarray, faces: np.ndarray, min_quality: float = 0.02) -> np.ndarray:
    """Flip the longest edge of sliver faces where that makes both faces better and keeps the mesh
    manifold and the surface nearly unchanged (the two faces almost coplanar or the flip convex).

    Returns the new faces (same vertices).
    """
    V = [tuple(r) for r in np.asarray(vertices, dtype=np.float64).tolist()]
    F = [list(r) for r in np.asarray(faces, dtype=np.int64).tolist()]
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

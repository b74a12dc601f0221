"""Automatic cage generation: a closed, coarse triangle cage that strictly encloses any shape.

This is the loop of *Spatial Deformation Transfer*, section 4.1, built from well-kept parts and made
robust:

1. **Points and normals.** The input (a mesh, several meshes, a polygon soup, a tet mesh's boundary,
   bare points) becomes its points plus dense samples of its triangles.
2. **Envelope.** The unsigned distance to the samples on a regular grid, thresholded at an offset and
   with cavities filled, is meshed with marching cubes (scikit-image). The offset varies: where two
   parts of the shape face each other closer than twice the offset (legs, fingers), it shrinks to a
   fraction of the local gap (detected on the exterior's medial surface), so the envelope keeps the
   parts apart. The grid cell of every sample is kept inside the solid, so thin parts (sheets,
   feathers) that the offset and the smoothing would lose stay enclosed.
3. **Simplify.** Quadric decimation (``fast-simplification``) to a few thousand faces; where it
   pinches thin parts or narrow tunnels into non-manifold places or folds faces through each other,
   the envelope around them is kept and the rest decimated again. Then a topology-safe quadric edge
   collapse (:mod:`vhma.cage.decimate`) to the face budget, constrained like a progressive hull
   (each new vertex stays outside the planes of the faces it replaces) and checked locally and
   exactly: no collapse may make faces intersect, let a point cross the surface or bring the surface
   within the clearance of a point; sliver faces are flipped away under the same checks.
4. **Offset.** Vertices move outward along their area-weighted normals, by as much as the points
   near their faces need to lie strictly inside with the requested clearance (rarely needed: the
   checked decimation keeps every point that the envelope enclosed with the clearance).
5. **Repeat** with a coarser grid and a larger offset when the budget or a guarantee is not met; an
   envelope with more separate parts than the budget can hold (four faces each) is refused at once.
   Where no attempt succeeds, the padded bounding box (which meets every guarantee) is returned with
   a warning that says why.

Before returning, every guarantee is checked exactly: the cage is closed, 2-manifold and outward
(:class:`vhma.Cage`), has no degenerate and no self-intersecting faces, has at most ``max_faces``
faces, and every input point has winding number 1 (the partition of unity of the harmonic basis: the
exact solid-angle sum of the cage) and lies at least ``clearance`` from every face.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from os import PathLike

import numpy as np

from vhma.cage.cage import Cage
from vhma.cage.checks import closest_faces, face_quality, self_intersections, winding_numbers
from vhma.cage.decimate import decimate, flip_slivers, unit_frame
from vhma.cage.envelope import DistanceGrid, envelope_surface, fill_holes, sample_triangles
from vhma.errors import DegenerateCageError, InvalidInputError, UnsupportedFeatureError, VhmaError
from vhma.geometry import face_normals, fan_triangulate, tet_boundary, vertex_normals
from vhma.io.registry import load_sequence
from vhma.sequence import Sequence

__all__ = ["make_cage", "CageReport", "shape_geometry"]

#: default clearance, as a fraction of the shape's bounding-box diagonal
DEFAULT_CLEARANCE = 0.002
#: faces of fast-simplification's output before the topology-safe decimator takes over
_HANDOFF_FACES = 2500
#: largest mesh the (pure Python) topology-safe decimator is given
_MAX_SAFE_DECIMATION = 40_000
#: faces below which a cage cannot be more than a tetrahedron or an octahedron
_MIN_ENVELOPE_FACES = 20
#: smallest face quality (height / longest edge) a returned cage may have
MIN_FACE_QUALITY = 1e-4
#: largest radius (grid steps) of the ball over which the offset field takes its minimum exactly
_MAX_BALL_REACH = 8


@dataclass
class CageReport:
    """What :func:`make_cage_with_report` did.

    Attributes
    ----------
    attempts : list of dict
        Per attempt: grid step, offset, face count, the reason it was refused (if it was) and the
        seconds it took.
    clearance : float
        The clearance that was guaranteed (absolute).
    min_distance : float
        Smallest distance from an input point to the cage.
    min_winding : float
        Smallest winding number of an input point (1 inside).
    """

    attempts: list
    clearance: float
    min_distance: float
    min_winding: float
    #: True when no envelope cage met every guarantee and the padded bounding box was returned
    bounding_box: bool = False


# ---- input ---------------------------------------------------------------------------------------


def shape_geometry(shape, faces=None, tets=None) -> tuple[np.ndarray, np.ndarray]:
    """The points a cage must enclose and the triangles to sample, from any accepted input.

    Parameters
    ----------
    shape : trimesh.Trimesh, trimesh.PointCloud, trimesh.Scene, Sequence, array_like or path
        A mesh, a point set (``(m, 3)``, optionally with ``faces`` (k, 3) or ``tets`` (k, 4)), a
        :class:`vhma.Sequence` (its reference shape and connectivity), or a path that
        :func:`vhma.load_sequence` (or, for plain mesh files, trimesh) reads.

    Returns
    -------
    points : (m, 3) float64
    triangles : (k, 3) int64, indexing ``points`` (possibly empty)
    """

    triangles: list[np.ndarray] = []
    if isinstance(shape, (str, PathLike)):
        shape = _load_path(shape)
    if isinstance(shape, Sequence):
        points = shape.reference
        if shape.faces is not None:
            triangles.append(shape.faces)
        if shape.tets is not None:
            triangles.append(tet_boundary(shape.tets))
        if shape.polygons is not None:
            triangles.append(fan_triangulate(*shape.polygons))
    elif hasattr(shape, "to_geometry") and hasattr(shape, "geometry"):  # trimesh.Scene
        return shape_geometry(shape.to_geometry(), faces, tets)
    elif hasattr(shape, "vertices"):  # trimesh.Trimesh, PointCloud, or anything alike
        points = np.asarray(shape.vertices, dtype=np.float64)
        mesh_faces = getattr(shape, "faces", None)
        if mesh_faces is not None and len(mesh_faces):
            triangles.append(np.asarray(mesh_faces, dtype=np.int64))
    else:
        points = np.asarray(shape, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InvalidInputError(f"shape points must have shape (m, 3), got {points.shape}")
    if points.shape[0] == 0:
        raise InvalidInputError("shape has no points")
    if not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        raise InvalidInputError(f"shape point {bad} has a non-finite coordinate")
    m = points.shape[0]
    for arr, width, name in ((faces, 3, "faces"), (tets, 4, "tets")):
        if arr is None:
            continue
        a = np.asarray(arr)
        if a.size == 0:
            continue
        if a.ndim != 2 or a.shape[1] != width or not np.issubdtype(a.dtype, np.integer):
            raise InvalidInputError(f"{name} must be integer indices of shape (k, {width}), got {a.shape}")
        triangles.append(a.astype(np.int64) if width == 3 else tet_boundary(a))
    tri = np.concatenate(triangles) if triangles else np.zeros((0, 3), np.int64)
    if tri.size and (tri.min() < 0 or tri.max() >= m):
        raise InvalidInputError(f"shape connectivity indexes points outside 0..{m - 1}")
    return np.ascontiguousarray(points), tri


def _load_path(path):

    try:
        return load_sequence(path)
    except (InvalidInputError, UnsupportedFeatureError) as exc:
        # Plain mesh and point files (.ply, .off, .stl, ...) that no sequence reader claims.
        import trimesh

        try:
            loaded = trimesh.load(str(path), process=False)
        except Exception:
            raise exc from None
        return loaded


# ---- geometry helpers ----------------------------------------------------------------------------


#: rounds of :func:`_enclose` without fewer violating points than ever before, after which it gives up
ENCLOSE_PATIENCE = 6


def _enclose(
    V: np.ndarray,
    F: np.ndarray,
    points: np.ndarray,
    clearance: float,
    max_rounds: int = 60,
    hull: bool = False,
) -> tuple[np.ndarray, bool]:
    """Push cage vertices outward until every point is inside with ``clearance`` to spare.

    The faces nearest to a violating point move out along the area-weighted vertex normals by what
    that point needs (the paper's offset step, applied where it is needed). Winding numbers are
    recomputed only for points the moving surface came near. With ``hull`` (the cage came from the
    hull-constrained decimation, which keeps the envelope inside) points far from the cage are
    taken to be inside without computing their winding numbers; the caller's final check is exact.
    It gives up (returns ``ok`` False) after ``max_rounds``, or once :data:`ENCLOSE_PATIENCE` rounds
    in a row have not brought the count of violating points below its fewest so far.
    """

    V = V.copy()
    target = 1.25 * clearance
    first = None
    if hull:
        inside = np.ones(points.shape[0], bool)
        first = closest_faces(points, V, F, 2.0 * target)  # (the first round's distances too)
        dist = first[0]
        near = np.isfinite(dist)
        inside[near] = _near_winding(points[near], V, F, dist[near]) > 0.5
    else:
        inside = winding_numbers(points, V, F) > 0.5
    moved = np.inf
    fewest, stalled = np.inf, 0  # the fewest violating points so far, and the rounds since
    for _ in range(max_rounds):
        radius = max(2.0 * target, 1.5 * moved) if np.isfinite(moved) else 2.0 * target
        if first is not None:
            (dist, face), first = first, None
        else:
            dist, face = closest_faces(points, V, F, radius)
        near = np.isfinite(dist)
        if np.isfinite(moved) and near.any():
            inside[near] = _near_winding(points[near], V, F, dist[near]) > 0.5
        outside = ~inside
        if outside.any():
            # outside points may be far from every face: measure them with a wider reach
            far = outside & ~near
            if far.any():
                import trimesh

                mesh = trimesh.Trimesh(V, F, process=False)
                _, d_far, f_far = trimesh.proximity.closest_point(mesh, points[far])
                dist[far], face[far] = d_far, f_far
        signed = np.where(inside, dist, -dist)
        violating = signed < clearance
        if not violating.any():
            return V, True
        idx = np.flatnonzero(violating)
        if idx.size < fewest:
            fewest, stalled = idx.size, 0
        else:  # the pushes make as many violations as they mend: the caller's other ways take over
            stalled += 1
            if stalled >= ENCLOSE_PATIENCE:
                return V, False
        need = target - signed[idx]
        vn = vertex_normals(V, F)
        fn = face_normals(V, F)[face[idx]]
        push = np.zeros(V.shape[0])
        for k in range(3):
            corner = F[face[idx], k]
            cos = np.maximum(np.einsum("ij,ij->i", vn[corner], fn), 0.3)
            np.maximum.at(push, corner, need / cos)
        V += push[:, None] * vn
        moved = float(push.max())
    return V, False


def _near_winding(points: np.ndarray, V: np.ndarray, F: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Winding numbers of points whose distances ``dist`` to the surface ``(V, F)`` are known: each
    point shares its winding number with every point closer to it than its own distance
    (:func:`_clustered_winding`; points on the surface, at distance 0, are evaluated on their own)."""
    if points.shape[0] < 32:
        return winding_numbers(points, V, F)
    return _clustered_winding(points, V, F, dist)


def _clustered_winding(points: np.ndarray, V: np.ndarray, F: np.ndarray, radius) -> np.ndarray:
    """Winding numbers of ``points``, the exact solid-angle sum evaluated at one point per cluster.

    A point ``p`` whose ball of ``radius`` (per point, or one for all) holds none of the surface has
    the winding number of every point in that ball (the segment between them stays in it). So each
    point is joined to those of its eight nearest that lie closer than its radius, and one point of
    each connected cluster is evaluated for all (memory bounded by the number of points).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = points.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
    k = min(9, n)
    d, nb = cKDTree(points).query(points, k=k, distance_upper_bound=0.99 * float(radius.max()), workers=-1)
    d, nb = d.reshape(n, k), nb.reshape(n, k)
    joined = d < 0.99 * radius[:, None]
    rows = np.broadcast_to(np.arange(n)[:, None], nb.shape)[joined]
    graph = coo_matrix((np.ones(rows.size), (rows, nb[joined])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    _, first = np.unique(label, return_index=True)
    return winding_numbers(points[first], V, F)[label]


# ---- envelope offsets ----------------------------------------------------------------------------


def _offset_field(grid, base: float, separation: float, floor: float) -> np.ndarray:
    """Offset per grid node: ``base``, reduced where parts of the shape face each other closely.

    A node lies on the exterior's medial surface (between two parts, or in a deep concave crease)
    when its nearest shape point and a neighbour's lie on surfaces facing each other: the unit
    vectors from those points to the nodes point more than 120 degrees apart, the points are more
    than 1.5 grid steps apart (not the same spot seen from both sides of one surface), and the
    node is outside the shape's own (voxelised, filled) solid. There,
    the gap is about twice the node's distance ``d``; every node within ``base`` of such a ridge
    gets the offset ``separation * d`` (at least ``floor``), so the envelope keeps the parts apart.
    """
    from scipy import ndimage

    d = grid.distance
    offset = np.full(d.shape, base)
    if separation <= 0:
        return offset
    # Only nodes with a nearest point within reach have a direction (zero vectors never face): the
    # tests run on those nodes and their neighbours along each axis.
    U = grid.direction.reshape(-1, 3)
    has = np.flatnonzero(np.any(U != 0.0, axis=1))
    position = np.full(d.size, -1, dtype=np.int64)
    position[has] = np.arange(has.size)
    ijk = np.stack(np.unravel_index(has, d.shape), axis=1)
    Uh, dh = U[has], d.reshape(-1)[has]
    # nearest shape point of every such node, in grid units
    foot = ijk.astype(np.float64) - (dh / grid.step)[:, None] * Uh
    ridge = np.full(d.size, np.inf)
    strides = (d.shape[1] * d.shape[2], d.shape[2], 1)
    for axis in range(3):
        first = np.flatnonzero(ijk[:, axis] < d.shape[axis] - 1)
        second = position[has[first] + strides[axis]]
        pair = second >= 0
        i, j = first[pair], second[pair]
        facing = np.einsum("ij,ij->i", Uh[i], Uh[j]) < -0.5
        # ... and far apart: two nodes on either side of one surface have the same nearest point
        apart = foot[i] - foot[j]
        facing &= np.einsum("ij,ij->i", apart, apart) > 1.5**2
        i, j = i[facing], j[facing]
        value = np.minimum(dh[i], dh[j])
        np.minimum.at(ridge, has[i], value)
        np.minimum.at(ridge, has[j], value)
    ridge = ridge.reshape(d.shape)
    ridge[ridge >= base / separation] = np.inf
    # Only gaps outside the shape count: the shape's own medial surface (inside a closed part)
    # would shrink the offset of every thin part.
    ridge[fill_holes(d <= 0.87 * grid.step)] = np.inf
    if not np.isfinite(ridge).any():
        return offset
    reach = int(np.ceil(base / grid.step)) + 1
    if reach <= _MAX_BALL_REACH:
        zz, yy, xx = np.mgrid[-reach : reach + 1, -reach : reach + 1, -reach : reach + 1]
        ball = zz * zz + yy * yy + xx * xx <= reach * reach
        nearby = _sparse_minimum_filter(ridge, ball)
        if nearby is None:
            nearby = ndimage.minimum_filter(ridge, footprint=ball, mode="constant", cval=np.inf)
    else:
        # a ball this large costs its volume per node: the enclosing cube is separable (and only
        # shrinks the offset a little farther out)
        nearby = ndimage.minimum_filter(ridge, size=2 * reach + 1, mode="constant", cval=np.inf)
    local = np.clip(separation * nearby, floor, base)
    return np.where(np.isfinite(nearby), local, offset)


def _sparse_minimum_filter(values: np.ndarray, footprint: np.ndarray, chunk: int = 4096) -> np.ndarray | None:
    """``ndimage.minimum_filter(values, footprint=footprint, mode="constant", cval=inf)`` where few
    values are finite: each finite node lowers the nodes its (centred, symmetric) footprint reaches.

    The same array exactly (a minimum is exact), at a cost proportional to the finite nodes rather
    than to the grid; None where they are too many for that to pay (the caller filters densely).
    """
    finite = np.flatnonzero(np.isfinite(values))
    if finite.size * 16 > values.size:
        return None
    shape = np.array(values.shape)
    offsets = np.argwhere(footprint) - np.array(footprint.shape) // 2  # (b, 3)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    out = np.full(values.size, np.inf)
    flat_values = values.reshape(-1)
    for a in range(0, finite.size, chunk):
        nodes = finite[a : a + chunk]
        ijk = np.stack(np.unravel_index(nodes, values.shape), axis=1)
        target = ijk[:, None, :] + offsets[None]  # (k, b, 3)
        inside = np.all((target >= 0) & (target < shape), axis=2)
        flat = target[inside] @ strides
        v = np.broadcast_to(flat_values[nodes][:, None], inside.shape)[inside]
        np.minimum.at(out, flat, v)
    return out.reshape(values.shape)


# ---- the generator -------------------------------------------------------------------------------


def _box_cage(points: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = points.min(0) - pad, points.max(0) + pad
    V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
        dtype=np.int64,
    )
    return V, F


def _tetra_cage(points: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    centre = 0.5 * (points.min(0) + points.max(0))
    radius = float(np.linalg.norm(points - centre, axis=1).max()) + pad
    # a regular tetrahedron whose inscribed sphere has this radius
    unit = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3.0)
    V = centre + 3.0 * radius * unit
    F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]], dtype=np.int64)
    if np.einsum("ij,ij->", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])) < 0:
        F = F[:, ::-1].copy()
    return V, F


def _quick_decimate(V: np.ndarray, F: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    V1, F1 = fast_simplification.simplify(
        np.array(V, dtype=np.float64, order="C"), np.array(F, dtype=np.int32, order="C"), target_count=target
    )
    return np.asarray(V1, dtype=np.float64), np.asarray(F1, dtype=np.int64)


def _count_components(n_vertices: int, F: np.ndarray) -> int:
    """Connected components of a mesh (through shared vertices)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.concatenate([F[:, 0], F[:, 1]])
    cols = np.concatenate([F[:, 1], F[:, 2]])
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vertices, n_vertices))
    return int(connected_components(graph, directed=False)[0])


def _defect_vertices(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Vertices where a mesh is not a closed, oriented 2-manifold: on edges used other than once in
    each direction, on repeated faces, or where several face fans meet (sorted indices)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nv = V.shape[0]
    heads = F.reshape(-1).astype(np.int64)
    tails = np.roll(F, -1, axis=1).reshape(-1).astype(np.int64)
    directed = heads * nv + tails
    uniq, inverse, counts = np.unique(directed, return_inverse=True, return_counts=True)
    bad_edge = (counts[inverse.reshape(-1)] != 1) | ~np.isin(tails * nv + heads, directed) | (heads == tails)
    bad = [heads[bad_edge], tails[bad_edge]]
    key = np.sort(F, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    bad.append(F[cnt[inv.reshape(-1)] > 1].reshape(-1))
    if not bad_edge.any():
        # edge-manifold: count the face fans around each vertex (as Cage does)
        prev = np.roll(F, 1, axis=1).reshape(-1).astype(np.int64)
        order = np.argsort(directed)
        neighbour = order[np.searchsorted(directed[order], heads * nv + prev)]
        n = heads.size
        _, labels = connected_components(coo_matrix((np.ones(n), (np.arange(n), neighbour)), shape=(n, n)))
        fans = np.unique(np.stack([heads, labels], 1), axis=0)[:, 0]
        bad.append(np.flatnonzero(np.bincount(fans, minlength=nv) > 1))
    return np.unique(np.concatenate(bad))


def _simplify_unprotected(
    V: np.ndarray, F: np.ndarray, protect: np.ndarray, target: int
) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation of the faces not in ``protect``, their border to the protected faces kept
    in place, then the protected faces put back as they were."""
    import fast_simplification

    free = F[~protect]
    used = np.unique(free)
    remap = np.full(V.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    n_target = max(int(target) - int(protect.sum()), free.shape[0] // 8, 4)
    if n_target >= free.shape[0]:
        return V, F
    V1, F1 = fast_simplification.simplify(
        np.ascontiguousarray(V[used]), remap[free].astype(np.int32), target_count=n_target, preserve_border=True
    )
    V1 = np.asarray(V1, dtype=np.float64)
    F1 = np.asarray(F1, dtype=np.int64)
    # the border vertices keep their exact coordinates: match the protected faces' vertices to them
    lookup = {tuple(p): k for k, p in enumerate(V1.tolist())}
    kept = F[protect]
    kept_vertices = np.unique(kept)
    index = np.empty(kept_vertices.size, dtype=np.int64)
    extra = []
    for n, (v, p) in enumerate(zip(kept_vertices.tolist(), V[kept_vertices].tolist())):
        k = lookup.get(tuple(p))
        if k is None:
            k = V1.shape[0] + len(extra)
            extra.append(v)
        index[n] = k
    V2 = np.concatenate([V1, V[np.asarray(extra, dtype=np.int64)].reshape(-1, 3)])
    F2 = np.concatenate([F1, index[np.searchsorted(kept_vertices, kept)]])
    return V2, F2


def _quick_reduce(V: np.ndarray, F: np.ndarray, handoff: int, rounds: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation towards ``handoff`` faces that keeps a closed manifold free of
    self-intersections.

    Near small targets quadric decimation can pinch thin parts and narrow tunnels into
    non-manifold edges and vertices, or fold faces through each other. Where it does, the envelope's
    faces around those places are protected (kept as they are, and their border with them) and
    the rest decimated again; a few rounds find every such place. The topology-safe decimator then
    deals with the protected parts. Returns the envelope itself when no round succeeds.

    The quadric decimation's tolerances are absolute, so it works on the envelope in centred,
    unit-size coordinates (:func:`vhma.cage.decimate.unit_frame`), whatever the shape's scale and
    position.
    """
    if F.shape[0] <= handoff:
        return V, F
    centre, scale = unit_frame(V)
    V1, F1 = _quick_reduce_unit((V - centre) / scale, F, handoff, rounds)
    if F1 is F:
        return V, F
    return V1 * scale + centre, F1


def _quick_reduce_tiers(V: np.ndarray, F: np.ndarray, default: int, handoff: int | None, last: bool = True,
                        rounds: int = 6):
    """:func:`_quick_reduce` towards ``handoff`` faces and, where that stops far above the target
    (the places it protects grow as the target shrinks), towards targets 1.5 times larger in turn,
    up to three times ``handoff`` and (``last``) then ``default``: the first result within 1.5 times
    its target, else the one with the fewest faces. Without ``handoff`` (or with one at least
    ``default``), :func:`_quick_reduce` towards ``default``. ``rounds``: of protection at most.
    """
    targets = [default]
    if handoff is not None and int(handoff) < default:
        targets = [max(int(handoff), 4)]
        while 1.5 * targets[-1] < min(default, 3 * targets[0]):
            targets.append(int(1.5 * targets[-1]))
        if last:
            targets.append(default)
    best = None
    for target in targets:
        V1, F1 = _quick_reduce(V, F, target, rounds)
        if best is None or F1.shape[0] < best[1].shape[0]:
            best = (V1, F1)
        if F1.shape[0] <= 1.5 * target:
            break
    return best


def _quick_reduce_unit(V: np.ndarray, F: np.ndarray, handoff: int, rounds: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_quick_reduce` of an envelope of unit size (``rounds``: of protection at most)."""
    from scipy.spatial import cKDTree

    protect = np.zeros(F.shape[0], bool)
    tree = None  # of the envelope's face centres, made when a first place needs protecting
    V1, F1 = _quick_decimate(V, F, handoff)
    for n in range(rounds):
        bad = _defect_vertices(V1, F1)
        if bad.size == 0:
            pairs = self_intersections(V1, F1)
            if pairs.size == 0:
                return V1, F1
            bad = np.unique(F1[pairs.reshape(-1)])
        if tree is None:
            T = V[F]
            area = 0.5 * float(np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1).sum())
            # edge length of a mesh with the hand-off number of equilateral faces
            reach = 2.0 * np.sqrt(4.0 * area / (np.sqrt(3.0) * handoff))
            tree = cKDTree(T.mean(axis=1))
        hits = tree.query_ball_point(V1[bad], reach)
        protect[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])] = True
        if protect.mean() > 0.5 or n == rounds - 1:
            break  # (a last re-simplification would go unchecked)
        V1, F1 = _simplify_unprotected(V, F, protect, handoff)
    return V, F


def _is_closed_manifold(V: np.ndarray, F: np.ndarray) -> bool:
    """Closed, edge- and vertex-manifold and consistently oriented (areas are not checked here:
    the intermediate meshes may keep slivers that the final decimation removes)."""
    if F.shape[0] < 4:
        return False
    nv = V.shape[0]
    heads = F.reshape(-1).astype(np.int64)
    tails = np.roll(F, -1, axis=1).reshape(-1).astype(np.int64)
    if (heads == tails).any():
        return False
    directed = heads * nv + tails
    if np.unique(directed).size != directed.size:
        return False  # an edge used twice in one direction: non-manifold or inconsistent
    # every directed edge needs its twin
    if not np.isin(tails * nv + heads, directed).all():
        return False
    try:
        Cage._check_vertex_manifold(F.astype(np.int64), nv)
    except VhmaError:
        return False
    return True


def _exact_winding(points: np.ndarray, cage: Cage, dist: np.ndarray, reach: float) -> np.ndarray:
    """Winding number of every point: the exact solid-angle sum, evaluated once per cluster.

    A point at least ``reach`` from the cage has the same winding number as every point within
    ``reach`` of it (the segment between them stays in a ball free of the cage). So points farther
    than ``reach`` (``dist`` is ``inf`` for them) are clustered with that radius, and nearer points
    with their own distances (:func:`_clustered_winding`).
    """
    w = np.empty(points.shape[0])
    near = np.isfinite(dist)
    if near.any():
        w[near] = _near_winding(points[near], cage.vertices, cage.faces, dist[near])
    far = np.flatnonzero(~near)
    if far.size:
        w[far] = _clustered_winding(points[far], cage.vertices, cage.faces, reach)
    return w


def _point_distances(points: np.ndarray, cage: Cage, reach: float) -> tuple[np.ndarray, float]:
    """``(distance, reach)``: every point's distance to the cage where below ``reach`` (``inf``
    beyond), with ``reach`` doubled while no point lies within it.

    So the nearest point's distance is always found, and where every point lies far from the cage
    (a large envelope offset) the reach grows with it: :func:`_exact_winding` then evaluates one
    point per larger cube.
    """
    dist, _ = closest_faces(points, cage.vertices, cage.faces, reach)
    while not np.isfinite(dist).any():
        dist, _ = closest_faces(points, cage.vertices, cage.faces, 2.0 * reach)
        if np.isfinite(dist).any():
            # the points found lie between reach and 2 reach; the others beyond 2 reach
            return dist, 2.0 * reach
        reach *= 2.0
    return dist, reach


def _check(V, F, points, clearance, max_faces) -> tuple[Cage | None, str, float, float]:
    """Every guarantee, exactly. Returns ``(cage or None, reason, min distance, min winding)``."""

    if F.shape[0] > max_faces:
        return None, f"{F.shape[0]} faces exceed the budget of {max_faces}", np.nan, np.nan
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cage = Cage(V, F)
    except VhmaError as exc:
        return None, f"not a valid cage: {exc}", np.nan, np.nan
    q = face_quality(cage.vertices, cage.faces)
    if q.min() < MIN_FACE_QUALITY:
        return None, f"face {int(q.argmin())} is degenerate (quality {q.min():.2e})", np.nan, np.nan
    pairs = self_intersections(cage.vertices, cage.faces)
    if pairs.size:
        return None, f"{len(pairs)} pairs of faces intersect (first: {pairs[0].tolist()})", np.nan, np.nan
    dist, reach = _point_distances(points, cage, 4 * clearance)
    w = _exact_winding(points, cage, dist, reach)
    if w.min() <= 0.5:
        i = int(w.argmin())
        return None, f"point {i} lies outside (winding number {w[i]:.3f})", np.nan, float(w.min())
    if dist.min() < clearance:
        i = int(dist.argmin())
        return None, f"point {i} lies {dist[i]:.3g} from the cage (< clearance {clearance:.3g})", float(
            dist.min()
        ), float(w.min())
    return cage, "", float(dist.min()), float(w.min())


def make_cage(shape, max_faces: int = 500, **options) -> Cage:
    """A closed triangle cage with at most ``max_faces`` faces that strictly encloses a shape.

    The cage of :func:`make_cage_with_report` (same parameters), without the report.
    """
    return make_cage_with_report(shape, max_faces, **options)[0]


def make_cage_with_report(
    shape,
    max_faces: int = 500,
    *,
    faces=None,
    tets=None,
    clearance: float | None = None,
    resolution: int | None = None,
    offset: float | None = None,
    separation: float = 0.6,
    max_attempts: int = 6,
    handoff: int | None = None,
    quick: bool = False,
) -> tuple[Cage, CageReport]:
    """A closed triangle cage with at most ``max_faces`` faces that strictly encloses a shape, and
    what it took to make it.

    Parameters
    ----------
    shape : trimesh.Trimesh, array_like (m, 3), Sequence or path
        The shape: a triangle mesh (one or several components, or a soup), a point set (with
        optional ``faces`` or ``tets``), a :class:`vhma.Sequence` (its reference) or a file path.
    max_faces : int, default 500
        Face budget (at least 4).
    faces : array_like (k, 3), optional
        Triangles over the points of an array ``shape``.
    tets : array_like (k, 4), optional
        Tetrahedra over the points of an array ``shape``; their boundary is used.
    clearance : float, optional
        Smallest distance every point keeps from the cage (absolute units); default
        ``0.002 *`` the shape's bounding-box diagonal.
    resolution : int, optional
        Grid cells along the bounding-box diagonal for the envelope; default from the budget.
    offset : float, optional
        Envelope offset (absolute); default two grid steps plus the clearance.
    separation : float, default 0.6
        Where parts lie closer than twice the offset, the offset becomes ``separation`` times half
        the gap so the parts stay apart. 0 gives a uniform offset.
    max_attempts : int, default 6
        Rounds of the envelope-simplify-offset loop, each coarser and with a larger offset.
    handoff : int, optional
        Faces of the quick quadric decimation's output, from which the (slower) topology-safe
        decimator goes on to the budget; default ``max(2500, 4 * max_faces)``. Closer to the budget
        is faster; where the quick decimation cannot get near it without pinching the envelope,
        targets up to three times larger are tried, and then (but at the last attempt) the next,
        coarser attempt.
    quick : bool, default False
        With ``handoff``: an attempt whose quick decimation is not clean near the hand-off at once
        (no places protected and decimated again) is refused, and no bounding box is offered when
        every attempt is: a caller with a slower fallback (a coarser grid) tries that instead.

    Returns
    -------
    cage : Cage
    report : CageReport
        Attempts, clearance, and whether the bounding-box fallback was used (``bounding_box``).

    Raises
    ------
    InvalidInputError
        If the shape is empty, non-finite or a single point, or the budget is below 4 faces.
    DegenerateCageError
        If no attempt produced a cage that meets every guarantee (the message says which failed).

    Examples
    --------
    >>> import trimesh, vhma
    >>> mesh = trimesh.creation.capsule(height=2.0, radius=0.5)
    >>> cage = vhma.make_cage(mesh, max_faces=100)
    >>> cage.n_faces <= 100
    True
    >>> bool(vhma.HarmonicBasis(cage, backend="numpy").inside(mesh.vertices).all())
    True
    """

    max_faces = int(max_faces)
    if max_faces < 4:
        raise InvalidInputError(f"a closed cage needs at least 4 faces; max_faces={max_faces} is impossible")
    points, triangles = shape_geometry(shape, faces, tets)
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    if diag == 0.0:
        raise InvalidInputError("shape has no extent: all its points coincide")
    clearance = DEFAULT_CLEARANCE * diag if clearance is None else float(clearance)
    if not np.isfinite(clearance) or clearance <= 0:
        raise InvalidInputError(f"clearance must be a positive distance, got {clearance}")
    attempts: list[dict] = []

    def finish(V, F, note):
        cage, reason, dmin, wmin = _check(V, F, points, clearance, max_faces)
        refuse(note, F, reason or None)
        return cage, reason, dmin, wmin

    def refuse(note, F, reason):
        now = time.perf_counter()
        seconds = now - note.pop("_t0", now)
        attempts.append({**note, "faces": int(F.shape[0]), "refused": reason, "seconds": seconds})

    result, boxed = None, False
    if max_faces < _MIN_ENVELOPE_FACES:
        V, F = (_box_cage(points, 2 * clearance) if max_faces >= 12 else _tetra_cage(points, 2 * clearance))
        cage, reason, dmin, wmin = finish(V, F, {"kind": "box" if max_faces >= 12 else "tetrahedron"})
        if cage is not None:
            result = (cage, dmin, wmin)
    else:
        if resolution is None:
            resolution = int(np.clip(7.0 * np.sqrt(max_faces), 90, 220))
        # Point sets without faces need an offset that bridges their sampling gaps.
        if triangles.shape[0] == 0:
            from scipy.spatial import cKDTree

            # every point's ball must reach its nearest neighbour (no one-point components)
            nn, _ = cKDTree(points).query(points, k=2)
            # (an outlier farther than 5% of the diagonal keeps a small cage component of its own)
            spacing = min(float(nn[:, 1].max()), 0.05 * diag) if points.shape[0] > 1 else 0.0
        else:
            spacing = 0.0
        for attempt in range(max_attempts):
            t0 = time.perf_counter()
            step = diag / (resolution / 1.35**attempt)
            base = (2.0 * step + clearance) * 1.5**attempt if offset is None else float(offset) * 1.5**attempt
            base = max(base, 0.75 * spacing)
            samples = points
            if triangles.shape[0]:
                samples = np.concatenate([points, sample_triangles(points, triangles, 0.5 * step)])
            cutoff = base / separation if separation > 0 else base
            grid = DistanceGrid.build(samples, step, margin=cutoff + 2 * step, cutoff=cutoff + 2 * step)
            field = _offset_field(grid, base, separation, floor=max(0.75 * step, 0.75 * spacing))
            V, F, _ = envelope_surface(grid, field, inside=samples)
            note = {"attempt": attempt, "step": step, "offset": base, "envelope_faces": int(F.shape[0]), "_t0": t0}
            parts = _count_components(V.shape[0], F)
            if 4 * parts > max_faces:
                # every closed part needs a tetrahedron at least: no decimation can meet the budget
                # until a larger offset merges parts
                refuse(note, F, f"the envelope has {parts} separate parts, more than a {max_faces}-face cage can hold")
                continue
            # Quick quadric decimation to the hand-off size, protecting the places where it would
            # break the manifold; the topology-safe decimator finishes.
            last = attempt == max_attempts - 1 and not quick
            V, F = _quick_reduce_tiers(V, F, max(_HANDOFF_FACES, 4 * max_faces), handoff, last, 1 if quick else 6)
            if handoff is not None and not last and F.shape[0] > 4.5 * handoff:
                # a quick cage was asked for: a coarser envelope rather than a long decimation
                refuse(note, F, f"quick decimation stopped at {F.shape[0]} faces, far above the hand-off of {handoff}")
                continue
            if F.shape[0] > _MAX_SAFE_DECIMATION:
                refuse(note, F, f"quick decimation kept no closed manifold below {_MAX_SAFE_DECIMATION} faces")
                continue
            slack = 0.5 * max(0.75 * step - clearance, 0.0)
            V, F = decimate(V, F, max_faces, hull_slack=slack, points=points, clearance=clearance)
            hull = F.shape[0] <= max_faces
            if not hull:
                # the hull constraint can stall on bumpy envelopes: finish without it (the points
                # stay enclosed all the same)
                V, F = decimate(V, F, max_faces, points=points, clearance=clearance)
            F = flip_slivers(V, F, points=points, clearance=clearance)
            if F.shape[0] > max_faces:
                refuse(note, F, f"decimation stopped at {F.shape[0]} faces, above the budget")
                continue
            V, ok = _enclose(V, F, points, clearance, hull=hull)
            cage, reason, dmin, wmin = finish(V, F, note)
            if cage is not None:
                result = (cage, dmin, wmin)
                break
        if result is None and max_faces >= 12 and not quick:
            # Last resort that always meets every guarantee: the padded bounding box.
            V, F = _box_cage(points, 2 * clearance)
            cage, reason, dmin, wmin = finish(V, F, {"kind": "box"})
            if cage is not None:
                warnings.warn(
                    f"make_cage: no envelope cage with at most {max_faces} faces met every guarantee in "
                    f"{len(attempts) - 1} attempts (last: {attempts[-2]['refused']}); returning the padded "
                    "bounding box",
                    stacklevel=2,
                )
                result, boxed = (cage, dmin, wmin), True
    if result is None:
        raise DegenerateCageError(
            f"could not build a cage with at most {max_faces} faces that meets every guarantee: "
            f"{attempts[-1]['refused']}"
        )
    cage, dmin, wmin = result
    return cage, CageReport(attempts, clearance, dmin, wmin, bounding_box=boxed)

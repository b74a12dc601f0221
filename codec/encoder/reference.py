"""Coding the reference shape: the Draco candidates (order-preserving mesh or points, edgebreaker
with maps, edgebreaker alone) and the choice of the smallest; the ``REFS`` layout is
:mod:`vhma.format.reference`."""

from __future__ import annotations

import numpy as np

from vhma.errors import InvalidInputError
from vhma.format.reference import (
    _DRACO_MESHES,
    DRACO_MAPPED,
    DRACO_MESH,
    DRACO_POINTS,
    DRACO_REORDERED,
    METHOD_NAMES,
    RAW,
    Connectivity,
    _apply_maps,
    encode_connectivity,
    pack_blob,
    pack_external,
    pack_mapped,
    pack_raw,
    pack_refs,
)

__all__ = ["encode_reference", "draco_mesh", "draco_edgebreaker", "draco_reordered", "separate_coincident",
           "float32_holds"]


def float32_holds(points: np.ndarray) -> bool:
    """Whether float32 (Draco's coordinates) keeps the points' shape: rounding moves none by more
    than 1e-6 of their extent (it moves them by up to 6e-8 of their distance from the origin)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    extent = float(np.linalg.norm(p.max(0) - p.min(0))) if p.size else 0.0
    return extent > 0 and float(np.abs(p.astype(np.float32) - p).max()) <= 1e-6 * extent


def draco_mesh(points: np.ndarray, faces: np.ndarray | None, bits: int) -> tuple[bytes, np.ndarray] | None:
    import DracoPy

    if not float32_holds(points):  # far from the origin for its size: Draco would merge it into a point
        return None

    try:
        if faces is not None:
            data = DracoPy.encode(points, faces, quantization_bits=bits, compression_level=7, preserve_order=True)
        else:
            data = DracoPy.encode(points, quantization_bits=bits, compression_level=7, preserve_order=True)
        decoded = DracoPy.decode(data)
    except Exception:
        return None
    pts = np.asarray(decoded.points, dtype=np.float64).reshape(-1, 3)
    if pts.shape != points.shape:
        return None
    if faces is not None:
        dfaces = np.asarray(getattr(decoded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
        if not np.array_equal(dfaces, faces):
            return None
    return bytes(data), pts


def draco_edgebreaker(points: np.ndarray, faces: np.ndarray, bits: int):
    """Edgebreaker Draco mesh of ``(points, faces)`` and the maps from the input to Draco's order.

    Returns ``(bitstream, Draco points, vmap, fmap, rotation)`` with ``vmap[i]`` the Draco vertex of
    input point ``i`` and input face ``i`` = Draco face ``fmap[i]`` rotated left by ``rotation[i]``
    (in Draco vertices), or None where Draco merged or dropped points or faces.
    """
    import DracoPy
    from scipy.spatial import cKDTree

    if not float32_holds(points):
        return None
    try:
        data = bytes(DracoPy.encode(points, faces, quantization_bits=bits, compression_level=7))
        decoded = DracoPy.decode(data)
    except Exception:
        return None
    dpts = np.asarray(decoded.points, dtype=np.float64).reshape(-1, 3)
    dfaces = np.asarray(decoded.faces, dtype=np.int64).reshape(-1, 3)
    if dpts.shape[0] != points.shape[0] or dfaces.shape[0] != faces.shape[0]:
        return None  # Draco merged points or dropped faces: the order cannot be restored
    _, vmap = cKDTree(dpts).query(points, workers=-1)
    vmap = np.asarray(vmap, dtype=np.int64)
    if np.unique(vmap).size != vmap.size:
        return None
    # each input face, expressed in Draco vertices, must be one of Draco's faces up to a rotation
    mapped = vmap[faces]

    def canonical(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rot = np.argmin(f, axis=1)
        rows = np.arange(f.shape[0])
        return np.stack([f[rows, (rot + k) % 3] for k in range(3)], axis=1), rot

    ckey, crot = canonical(mapped)
    dkey, drot = canonical(dfaces)
    nd = dpts.shape[0]
    kin = (ckey[:, 0] * nd + ckey[:, 1]) * nd + ckey[:, 2]
    kd = (dkey[:, 0] * nd + dkey[:, 1]) * nd + dkey[:, 2]
    order = np.argsort(kd, kind="stable")
    pos = np.searchsorted(kd[order], kin)
    pos = np.minimum(pos, kd.size - 1)
    fmap = order[pos]
    if not np.array_equal(kd[fmap], kin) or np.unique(fmap).size != fmap.size:
        return None
    rotation = (crot - drot[fmap]) % 3
    recon = _apply_maps(dfaces, vmap, fmap, rotation)
    if not np.array_equal(vmap[faces], recon):
        return None
    return data, dpts, dfaces, vmap, fmap, rotation


def separate_coincident(points: np.ndarray, bits: int) -> np.ndarray:
    """The points with those that share a Draco quantization cell moved a few cells apart.

    Draco merges or arbitrarily orders points that quantize alike, which would make the points' order
    unrecoverable; for the coder's order (method 5) such points are pushed apart along x by whole
    quantization steps (a few steps of the reference's 2^-bits resolution; the basis is evaluated at
    the decoded reference, and residuals absorb the difference like any quantization error).
    """
    lo = points.min(axis=0)
    extent = float((points.max(axis=0) - lo).max())
    if extent <= 0:
        return points
    quantum = extent / ((1 << bits) - 1)
    cells = np.round((points - lo) / quantum).astype(np.int64)
    out = points
    for _ in range(8):
        _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        clash = counts[inverse] > 1
        if not clash.any():
            return out
        # within each clashing cell, the k-th point (in input order) moves k steps along x
        idx = np.flatnonzero(clash)
        order = idx[np.argsort(inverse[idx], kind="stable")]
        groups = inverse[order]
        starts = np.r_[0, np.flatnonzero(np.diff(groups)) + 1]
        rank = np.arange(order.size) - np.repeat(starts, np.diff(np.r_[starts, order.size]))
        moved = order[rank > 0]
        shift = 2 * rank[rank > 0]  # two steps: distinct cells however Draco's grid is aligned
        cells[moved, 0] += shift
        out = out.copy()
        out[moved, 0] += shift * quantum
    return out


def draco_reordered(points: np.ndarray, faces: np.ndarray, bits: int, edgebreaker=None):
    """The reference coding in Draco's own order (method 5): ``(bitstream, decoded points, permutation)``
    with ``permutation[i]`` the input index of the file's point ``i``, or None where Draco fails.

    Points that share a quantization cell are first moved apart (:func:`separate_coincident`);
    ``edgebreaker`` is :func:`draco_edgebreaker` of the unmoved points where the caller has it (it
    serves when none moved).
    """
    separated = separate_coincident(points, bits)
    if separated is not points or edgebreaker is None:
        edgebreaker = draco_edgebreaker(separated, faces, bits)
    if edgebreaker is None:
        return None
    data, decoded, _, vmap, _, _ = edgebreaker
    permutation = np.empty(points.shape[0], dtype=np.int64)
    permutation[vmap] = np.arange(points.shape[0])
    return data, decoded, permutation


def _draco_candidates(points: np.ndarray, faces: np.ndarray | None, bits: int, order: str, candidates: list,
                      stats: dict) -> np.ndarray | None:
    """Add the Draco codings of the reference to ``candidates`` (their sizes to ``stats``); returns the
    input index of each point in Draco's order where ``order`` is ``coder`` and that coding exists."""
    permutation = None
    if faces is not None and faces.shape[0] > 0:
        got = draco_mesh(points, faces, bits)
        if got is not None:
            candidates.append((DRACO_MESH, pack_blob(got[0]), got[1], True))
            stats["draco_mesh_bytes"] = len(got[0])
        got = draco_edgebreaker(points, faces, bits)
        if got is not None:
            data, dpts, _, vmap, fmap, rotation = got
            mapped = pack_mapped(data, vmap, fmap, rotation)
            candidates.append((DRACO_MAPPED, mapped, dpts[vmap], True))
            stats["draco_mapped_bytes"] = len(mapped)
        if order == "coder":
            reordered = draco_reordered(points, faces, bits, got)
            if reordered is not None:
                data, dpts, permutation = reordered
                candidates.append((DRACO_REORDERED, pack_blob(data), dpts, True))
                stats["draco_reordered_bytes"] = len(data) + 4
    got = draco_mesh(points, None, bits)
    if got is not None:
        extra = 0
        if faces is not None and faces.shape[0] > 0:
            extra = len(encode_connectivity(Connectivity(faces=faces)))
        candidates.append((DRACO_POINTS, pack_blob(got[0]), got[1], False))
        stats["draco_points_bytes"] = len(got[0]) + extra
        stats["draco_points_faces_bytes"] = extra
    return permutation


def encode_reference(
    points: np.ndarray, faces: np.ndarray | None, method: str = "auto", bits: int = 16, order: str = "input"
) -> tuple[bytes, np.ndarray, bool, dict, np.ndarray | None]:
    """Code the reference points.

    Parameters
    ----------
    points : ndarray, shape (m, 3)
    faces : ndarray, shape (k, 3), or None
    method : str
        ``auto``, ``raw``, ``draco`` or one method name (``draco-mesh``, ``draco-points``,
        ``draco-mapped``, ``draco-reordered``, ``external``).
    bits : int
        Draco quantization bits.
    order : str
        ``input`` keeps the input's point and face order; ``coder`` also lets Draco's edgebreaker order
        stand (method 5), where that is smaller.

    Returns
    -------
    payload : bytes
        The ``REFS`` payload.
    decoded : ndarray, shape (m, 3)
        The points the decoder will see, in the file's order.
    faces_carried : bool
        Whether the payload already holds the faces (then ``CONN`` need not).
    stats : dict
        JSON-serialisable sizes of the candidates and the chosen method.
    permutation : ndarray or None
        For method 5, the input index of each file point (the file's faces are then
        ``inverse[faces]`` up to face order and rotation); None when the input order is kept.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    m = points.shape[0]
    stats: dict = {}
    candidates: list[tuple[int, bytes, np.ndarray, bool]] = []
    if method in ("external",):
        return pack_external(points), points.copy(), False, {"method": "external"}, None
    if not 4 <= bits <= 30:
        raise InvalidInputError(f"reference quantization bits must be within 4..30, got {bits}")
    if method not in ("auto", "raw", "draco", "draco-mesh", "draco-points", "draco-mapped", "draco-reordered"):
        raise InvalidInputError(f"unknown reference coding '{method}'")
    if order not in ("input", "coder"):
        raise InvalidInputError(f"unknown point order '{order}' (input or coder)")
    if method == "draco-reordered" and order != "coder":
        raise InvalidInputError("reference coding 'draco-reordered' needs the coder's point order (order='coder')")
    raw_coding = None  # with auto, the raw candidate is compressed in a thread beside Draco's candidates
    permutation = None
    if method == "auto":
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vhma-refs") as pool:
            raw_coding = pool.submit(pack_raw, points)
            permutation = _draco_candidates(points, faces, bits, order, candidates, stats)
    elif method != "raw":
        permutation = _draco_candidates(points, faces, bits, order, candidates, stats)
    if method in ("auto", "raw") or (method == "draco" and not candidates):
        raw = raw_coding.result() if raw_coding is not None else pack_raw(points)
        candidates.append((RAW, raw, points.copy(), False))
        stats["raw_bytes"] = len(raw)

    def cost(c):
        kind, data, _, carried = c
        if kind == DRACO_POINTS:
            return stats["draco_points_bytes"]
        if kind == RAW and faces is not None and faces.shape[0] > 0 and method == "auto":
            faces_bytes = stats.get("draco_points_faces_bytes")  # the faces' CONN bytes, if found already
            if faces_bytes is None:
                faces_bytes = len(encode_connectivity(Connectivity(faces=faces)))
            return len(data) + faces_bytes
        return len(data)

    if method in METHOD_NAMES.values() and method not in ("raw", "external"):
        forced = [c for c in candidates if METHOD_NAMES[c[0]] == method]
        if not forced:
            raise InvalidInputError(f"reference coding '{method}' does not apply to this shape")
        candidates = forced
    kind, data, decoded, carried = min(candidates, key=cost)
    stats["method"] = METHOD_NAMES[kind]
    stats["bits"] = bits if kind in (DRACO_POINTS,) + _DRACO_MESHES else 64
    payload = pack_refs(kind, m, data)
    return payload, decoded, carried, stats, (permutation if kind == DRACO_REORDERED else None)

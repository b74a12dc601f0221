"""Coding of the reference shape (``REFS`` chunk) and of its connectivity (``CONN`` chunk).

The decoded reference has exactly the input's point count and order, duplicates included. Methods:

* ``RAW`` (0): float64 coordinates, zstd-compressed: exact.
* ``DRACO_MESH`` (1): a Draco triangle mesh with ``preserve_order`` (points and faces in input order).
* ``DRACO_POINTS`` (2): a Draco point cloud with ``preserve_order``; connectivity, if any, in ``CONN``.
* ``EXTERNAL`` (3): only the SHA-256 of the float64 reference; the user supplies the reference.
* ``DRACO_MAPPED`` (4): a Draco triangle mesh in Draco's own (edgebreaker) order, plus the maps back
  to the input's order: for each input point its Draco vertex, for each input face its Draco face,
  and the corner rotation that restores the input's first corner. Points that Draco merged map to
  the same Draco vertex (their positions coincide after quantization).
* ``DRACO_REORDERED`` (5): a Draco triangle mesh in Draco's own (edgebreaker) order and nothing else:
  the file's points and faces are in that order (format 1.1). Only written when the caller allows the
  coder to reorder the points (``order="coder"``), as Draco and glTF compressors do; it saves the maps
  of method 4 (on horse-gallop, 27 of its 47 KB).

The encoder tries the Draco variants that apply and keeps the smallest whose decoded point count and
order match; connectivity Draco does not carry (tets, polygons, components, or faces when the point
cloud variant wins) goes to ``CONN``.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

import numpy as np

from .container import Reader, pack_blob
from .entropy import compress, decode_ints, decompress, encode_ints
from .errors import CorruptDataError, InvalidInputError

__all__ = ["encode_reference", "decode_reference", "encode_connectivity", "decode_connectivity",
           "reference_digest", "Connectivity"]

RAW, DRACO_MESH, DRACO_POINTS, EXTERNAL, DRACO_MAPPED, DRACO_REORDERED = 0, 1, 2, 3, 4, 5
METHOD_NAMES = {RAW: "raw", DRACO_MESH: "draco-mesh", DRACO_POINTS: "draco-points", EXTERNAL: "external",
                DRACO_MAPPED: "draco-mapped", DRACO_REORDERED: "draco-reordered"}
#: methods whose bitstream is a Draco triangle mesh
_DRACO_MESHES = (DRACO_MESH, DRACO_MAPPED, DRACO_REORDERED)
#: a raw float stream may expand at most this much when inflated (bounds hostile allocations)
_MAX_FLOAT_EXPANSION = 1024
#: Draco cannot code this many points per byte: more declared points than that is corrupt
_MAX_DRACO_POINTS_PER_BYTE = 64


def reference_digest(points: np.ndarray) -> bytes:
    """SHA-256 of the reference coordinates as little-endian float64 in C order."""
    return hashlib.sha256(np.ascontiguousarray(points, dtype="<f8").tobytes()).digest()


@dataclass
class Connectivity:
    """What ``CONN`` carries: any of faces, tets, polygons and component offsets."""

    faces: np.ndarray | None = None
    tets: np.ndarray | None = None
    polygons: tuple[np.ndarray, np.ndarray] | None = None
    components: np.ndarray | None = None

    def empty(self) -> bool:
        return self.faces is None and self.tets is None and self.polygons is None and self.components is None


def _draco(points: np.ndarray, faces: np.ndarray | None, bits: int) -> tuple[bytes, np.ndarray] | None:
    import DracoPy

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


def _draco_edgebreaker(points: np.ndarray, faces: np.ndarray, bits: int):
    """Edgebreaker Draco mesh of ``(points, faces)`` and the maps from the input to Draco's order.

    Returns ``(bitstream, Draco points, vmap, fmap, rotation)`` with ``vmap[i]`` the Draco vertex of
    input point ``i`` and input face ``i`` = Draco face ``fmap[i]`` rotated left by ``rotation[i]``
    (in Draco vertices), or None where Draco merged or dropped points or faces.
    """
    import DracoPy
    from scipy.spatial import cKDTree

    try:
        data = bytes(DracoPy.encode(points, faces, quantization_bits=bits, compression_level=7))
        decoded = DracoPy.decode(data)
    except Exception:
        return None
    dpts = np.asarray(decoded.points, dtype=np.float64).reshape(-1, 3)
    dfaces = np.asarray(decoded.faces, dtype=np.int64).reshape(-1, 3)
    if dpts.shape[0] != points.shape[0] or dfaces.shape[0] != faces.shape[0]:
        return None  # Draco merged points or dropped faces: the order cannot be restored
    _, vmap = cKDTree(dpts).query(points)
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


def _separate_coincident(points: np.ndarray, bits: int) -> np.ndarray:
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


def _apply_maps(dfaces: np.ndarray, vmap: np.ndarray, fmap: np.ndarray, rotation: np.ndarray):
    """Input faces in Draco vertex indices: Draco face ``fmap[i]`` rotated by ``rotation[i]``."""
    f = dfaces[fmap]
    rows = np.arange(f.shape[0])
    return np.stack([f[rows, (k - rotation) % 3] for k in range(3)], axis=1)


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
        payload = struct.pack("<BI", EXTERNAL, m) + reference_digest(points)
        return payload, points.copy(), False, {"method": "external"}, None
    if not 4 <= bits <= 30:
        raise InvalidInputError(f"reference quantization bits must be within 4..30, got {bits}")
    if method not in ("auto", "raw", "draco", "draco-mesh", "draco-points", "draco-mapped", "draco-reordered"):
        raise InvalidInputError(f"unknown reference coding '{method}'")
    if order not in ("input", "coder"):
        raise InvalidInputError(f"unknown point order '{order}' (input or coder)")
    if method == "draco-reordered" and order != "coder":
        raise InvalidInputError("reference coding 'draco-reordered' needs the coder's point order (order='coder')")
    permutation = None
    if method != "raw":
        if faces is not None and faces.shape[0] > 0:
            got = _draco(points, faces, bits)
            if got is not None:
                candidates.append((DRACO_MESH, pack_blob(got[0]), got[1], True))
                stats["draco_mesh_bytes"] = len(got[0])
            got = _draco_edgebreaker(points, faces, bits)
            if got is not None:
                data, dpts, _, vmap, fmap, rotation = got
                mapped = pack_blob(data) + (encode_ints(np.diff(vmap, prepend=0))
                                            + encode_ints(np.diff(fmap, prepend=0)) + encode_ints(rotation))
                candidates.append((DRACO_MAPPED, mapped, dpts[vmap], True))
                stats["draco_mapped_bytes"] = len(mapped)
            if order == "coder":
                separated = _separate_coincident(points, bits)
                if separated is not points:
                    got = _draco_edgebreaker(separated, faces, bits)
                if got is not None:
                    data, dpts, _, vmap, _, _ = got
                    candidates.append((DRACO_REORDERED, pack_blob(data), dpts, True))
                    stats["draco_reordered_bytes"] = len(data) + 4
                    permutation = np.empty(m, dtype=np.int64)
                    permutation[vmap] = np.arange(m)
        got = _draco(points, None, bits)
        if got is not None:
            extra = 0
            if faces is not None and faces.shape[0] > 0:
                extra = len(encode_connectivity(Connectivity(faces=faces)))
            candidates.append((DRACO_POINTS, pack_blob(got[0]), got[1], False))
            stats["draco_points_bytes"] = len(got[0]) + extra
            stats["draco_points_faces_bytes"] = extra
    if method in ("auto", "raw") or (method == "draco" and not candidates):
        raw = pack_blob(compress(points.astype("<f8").tobytes()))
        candidates.append((RAW, raw, points.copy(), False))
        stats["raw_bytes"] = len(raw)

    def cost(c):
        kind, data, _, carried = c
        if kind == DRACO_POINTS:
            return stats["draco_points_bytes"]
        if kind == RAW and faces is not None and faces.shape[0] > 0 and method == "auto":
            return len(data) + len(encode_connectivity(Connectivity(faces=faces)))
        return len(data)

    if method in METHOD_NAMES.values() and method not in ("raw", "external"):
        forced = [c for c in candidates if METHOD_NAMES[c[0]] == method]
        if not forced:
            raise InvalidInputError(f"reference coding '{method}' does not apply to this shape")
        candidates = forced
    kind, data, decoded, carried = min(candidates, key=cost)
    stats["method"] = METHOD_NAMES[kind]
    stats["bits"] = bits if kind in (DRACO_POINTS,) + _DRACO_MESHES else 64
    payload = struct.pack("<BI", kind, m) + data
    return payload, decoded, carried, stats, (permutation if kind == DRACO_REORDERED else None)


def decode_reference(
    payload: bytes, n_points: int, external: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None, str]:
    """Decode a ``REFS`` payload to ``(points (m, 3), faces or None, method name)``."""
    r = Reader(payload, "REFS")
    kind = r.u8()
    m = r.u32()
    if m != n_points:
        raise CorruptDataError(f"REFS holds {m} points but HEAD declares {n_points}")
    if kind == EXTERNAL:
        digest = r.take(32)
        r.done()
        if external is None:
            raise InvalidInputError(
                "this file stores only a hash of its reference shape; pass the reference (reference=...)"
            )
        ext = np.ascontiguousarray(external, dtype=np.float64)
        if ext.shape != (m, 3):
            raise InvalidInputError(f"the supplied reference has shape {ext.shape}; the file needs ({m}, 3)")
        if reference_digest(ext) != digest:
            raise InvalidInputError("the supplied reference does not match the hash stored in the file")
        return ext.copy(), None, "external"
    data = r.blob()
    if kind == RAW:
        r.done()
        if 24 * m > _MAX_FLOAT_EXPANSION * max(len(data), 1):
            raise CorruptDataError(f"REFS declares {m} points but holds only {len(data)} bytes")
        pts = np.frombuffer(decompress(data, 24 * m, "REFS"), dtype="<f8").reshape(m, 3).astype(np.float64)
        faces = None
    elif kind in (DRACO_POINTS,) + _DRACO_MESHES:
        if m > _MAX_DRACO_POINTS_PER_BYTE * max(len(data), 1):
            raise CorruptDataError(f"REFS declares {m} points but holds only {len(data)} bytes of Draco data")
        from . import draco_guard

        # header checked against HEAD, then decoded in a memory- and time-limited child process
        geometry = draco_guard.POINT_CLOUD if kind == DRACO_POINTS else draco_guard.TRIANGULAR_MESH
        # methods 1 and 2 preserve the order, which only Draco's sequential coding does; 4, 5 may be either
        either = (draco_guard.SEQUENTIAL, draco_guard.EDGEBREAKER)
        method = either if kind in (DRACO_MAPPED, DRACO_REORDERED) else draco_guard.SEQUENTIAL
        pts, faces = draco_guard.decode(data, geometry, method, m)
        if pts.shape[0] != m:
            raise CorruptDataError(f"REFS Draco data holds {pts.shape[0]} points, expected {m}")
        if kind in _DRACO_MESHES:
            if faces is None or faces.size == 0:
                raise CorruptDataError("REFS Draco mesh holds no faces")
            if faces.min() < 0 or faces.max() >= m:
                raise CorruptDataError("REFS Draco mesh faces index points out of range")
        if kind == DRACO_MAPPED:
            k = faces.shape[0]
            vals = []
            for count, what in ((m, "vertex map"), (k, "face map"), (k, "corner rotations")):
                v, used = decode_ints(r.data[r.pos :], count, f"REFS {what}")
                r.take(used)
                vals.append(v)
            r.done()
            vmap, fmap, rotation = np.cumsum(vals[0]), np.cumsum(vals[1]), vals[2]
            for arr, n, what in ((vmap, m, "vertex map"), (fmap, k, "face map")):
                if arr.min() < 0 or arr.max() >= n or np.unique(arr).size != n:
                    raise CorruptDataError(f"REFS {what} is not a permutation")
            if rotation.min() < 0 or rotation.max() > 2:
                raise CorruptDataError("REFS corner rotations must be 0, 1 or 2")
            inverse = np.empty(m, dtype=np.int64)
            inverse[vmap] = np.arange(m)
            faces = inverse[_apply_maps(faces, vmap, fmap, rotation)]
            pts = pts[vmap]
        else:
            r.done()
    else:
        raise CorruptDataError(f"REFS: unknown reference coding method {kind}")
    if not np.all(np.isfinite(pts)):
        raise CorruptDataError("REFS: reference holds non-finite coordinates")
    if np.abs(pts).max() > 1e30:
        raise CorruptDataError("REFS: reference coordinates beyond +-1e30")
    return pts, faces, METHOD_NAMES[kind]


# ---- connectivity ----------------------------------------------------------------------------------

_TAG_FACES, _TAG_TETS, _TAG_POLY_INDICES, _TAG_POLY_SIZES, _TAG_COMPONENTS = 1, 2, 3, 4, 5
_MAX_CONN_ROWS = 1 << 28


def _delta_flat(arr: np.ndarray) -> np.ndarray:
    flat = np.asarray(arr, dtype=np.int64).reshape(-1)
    return np.diff(flat, prepend=0)


def encode_connectivity(conn: Connectivity) -> bytes:
    """Code connectivity as tagged integer blocks (indices delta-coded in flat order)."""
    parts = []

    def add(tag: int, rows: int, width: int, values: np.ndarray) -> None:
        parts.append(struct.pack("<BII", tag, rows, width) + encode_ints(values))

    if conn.faces is not None:
        add(_TAG_FACES, conn.faces.shape[0], 3, _delta_flat(conn.faces))
    if conn.tets is not None:
        add(_TAG_TETS, conn.tets.shape[0], 4, _delta_flat(conn.tets))
    if conn.polygons is not None:
        idx, off = conn.polygons
        add(_TAG_POLY_INDICES, idx.size, 1, _delta_flat(idx))
        add(_TAG_POLY_SIZES, off.size - 1, 1, np.diff(off))
    if conn.components is not None:
        add(_TAG_COMPONENTS, conn.components.size - 1, 1, np.diff(conn.components))
    return struct.pack("<B", len(parts)) + b"".join(parts)


def decode_connectivity(payload: bytes, n_points: int) -> Connectivity:
    """Decode a ``CONN`` payload, checking every index against ``n_points``."""
    r = Reader(payload, "CONN")
    count = r.u8()
    conn = Connectivity()
    seen: set[int] = set()
    poly_idx = None
    poly_sizes = None
    for _ in range(count):
        tag, rows, width = r.unpack("BII")
        if tag in seen:
            raise CorruptDataError(f"CONN: block {tag} repeated")
        seen.add(tag)
        expected_width = {_TAG_FACES: 3, _TAG_TETS: 4}.get(tag, 1)
        if tag not in (_TAG_FACES, _TAG_TETS, _TAG_POLY_INDICES, _TAG_POLY_SIZES, _TAG_COMPONENTS):
            raise CorruptDataError(f"CONN: unknown block tag {tag}")
        # delta-coded indices of a soup compress to almost nothing, so bound the count by the points
        # (no legitimate mesh references each point more than 64 times per corner slot)
        limit = 64 * n_points * width + (1 << 16)
        if width != expected_width or rows > _MAX_CONN_ROWS or rows * width > limit:
            raise CorruptDataError(f"CONN: block {tag} declares an impossible size ({rows} x {width})")
        values, used = decode_ints(r.data[r.pos :], rows * width, f"CONN block {tag}")
        r.take(used)
        if tag in (_TAG_FACES, _TAG_TETS, _TAG_POLY_INDICES):
            flat = np.cumsum(values)
            if flat.size and (flat.min() < 0 or flat.max() >= n_points):
                raise CorruptDataError(f"CONN: block {tag} indexes points outside 0..{n_points - 1}")
            if tag == _TAG_FACES:
                conn.faces = flat.reshape(rows, 3)
            elif tag == _TAG_TETS:
                conn.tets = flat.reshape(rows, 4)
            else:
                poly_idx = flat
        elif tag == _TAG_POLY_SIZES:
            if values.size and values.min() < 1:
                raise CorruptDataError("CONN: polygon sizes must be positive")
            poly_sizes = values
        else:
            if values.size and values.min() < 0:
                raise CorruptDataError("CONN: component sizes must not be negative")
            offsets = np.concatenate([[0], np.cumsum(values)])
            if offsets[-1] != n_points:
                raise CorruptDataError("CONN: components do not cover the points")
            conn.components = offsets
    r.done()
    if (poly_idx is None) != (poly_sizes is None):
        raise CorruptDataError("CONN: polygon indices and sizes must come together")
    if poly_idx is not None:
        offsets = np.concatenate([[0], np.cumsum(poly_sizes)])
        if offsets[-1] != poly_idx.size:
            raise CorruptDataError("CONN: polygon sizes do not add up to the index count")
        conn.polygons = (poly_idx, offsets)
    return conn

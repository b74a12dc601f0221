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
  of method 4.

The encoder (:mod:`vhma.encoder.reference`) tries the Draco variants that apply and keeps the
smallest whose decoded point count and order match; connectivity Draco does not carry (tets,
polygons, components, or faces when the point cloud variant wins) goes to ``CONN``.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

import numpy as np

from vhma.errors import CorruptDataError, InvalidInputError
from vhma.format import draco
from vhma.format.container import Reader, pack_blob
from vhma.format.integers import compress, decode_ints, decompress, encode_ints
from vhma.format.sums import running_sum

__all__ = ["pack_refs", "pack_raw", "pack_mapped", "pack_external", "decode_reference", "encode_connectivity",
           "decode_connectivity", "reference_digest", "Connectivity"]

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


def _apply_maps(dfaces: np.ndarray, vmap: np.ndarray, fmap: np.ndarray, rotation: np.ndarray):
    """Input faces in Draco vertex indices: Draco face ``fmap[i]`` rotated by ``rotation[i]``."""
    f = dfaces[fmap]
    rows = np.arange(f.shape[0])
    return np.stack([f[rows, (k - rotation) % 3] for k in range(3)], axis=1)


def pack_refs(method: int, n_points: int, data: bytes) -> bytes:
    """A ``REFS`` payload: method, point count, then the method's data."""
    return struct.pack("<BI", method, n_points) + data


def pack_external(points: np.ndarray) -> bytes:
    """Method 3: only the digest of the float64 reference."""
    return pack_refs(EXTERNAL, points.shape[0], reference_digest(points))


def pack_raw(points: np.ndarray) -> bytes:
    """Method 0's data: the float64 coordinates, zstd-compressed."""
    return pack_blob(compress(np.ascontiguousarray(points, dtype="<f8").tobytes()))


def pack_mapped(bitstream: bytes, vmap: np.ndarray, fmap: np.ndarray, rotation: np.ndarray) -> bytes:
    """Method 4's data: the Draco mesh, then the point map, face map and corner rotations."""
    return pack_blob(bitstream) + (encode_ints(np.diff(vmap, prepend=0)) + encode_ints(np.diff(fmap, prepend=0))
                                   + encode_ints(rotation))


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

        # header checked against HEAD, then decoded in a memory- and time-limited child process
        geometry = draco.POINT_CLOUD if kind == DRACO_POINTS else draco.TRIANGULAR_MESH
        # methods 1 and 2 preserve the order, which only Draco's sequential coding does; 4, 5 may be either
        either = (draco.SEQUENTIAL, draco.EDGEBREAKER)
        method = either if kind in (DRACO_MAPPED, DRACO_REORDERED) else draco.SEQUENTIAL
        pts, faces = draco.decode(data, geometry, method, m)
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
            vmap = running_sum(vals[0], 0, "REFS vertex map")
            fmap, rotation = running_sum(vals[1], 0, "REFS face map"), vals[2]
            for arr, n, what in ((vmap, m, "vertex map"), (fmap, k, "face map")):
                if arr.min() < 0 or arr.max() >= n or np.count_nonzero(np.bincount(arr, minlength=n)) != n:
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
            flat = running_sum(values, 0, "CONN indices")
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
            offsets = np.concatenate([[0], running_sum(values, 0, "CONN component sizes")])
            if offsets[-1] != n_points:
                raise CorruptDataError("CONN: components do not cover the points")
            conn.components = offsets
    r.done()
    if (poly_idx is None) != (poly_sizes is None):
        raise CorruptDataError("CONN: polygon indices and sizes must come together")
    if poly_idx is not None:
        offsets = np.concatenate([[0], running_sum(poly_sizes, 0, "CONN polygon sizes")])
        if offsets[-1] != poly_idx.size:
            raise CorruptDataError("CONN: polygon sizes do not add up to the index count")
        conn.polygons = (poly_idx, offsets)
    return conn

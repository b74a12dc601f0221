"""The ``CAGE`` chunk: the cage exactly (float32 or float64 vertices, delta-coded faces) or as a
Draco mesh (format 1.2)."""

from __future__ import annotations

import struct

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format import draco
from vhma.format.container import Reader, pack_blob
from vhma.format.head import Header
from vhma.format.integers import compress, decode_ints, decompress, encode_ints
from vhma.format.limits import MAX_MAGNITUDE
from vhma.format.sums import running_sum


def pack_cage(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Exact cage: vertices as float32 when that is exact (else float64), zstd; delta-coded faces."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    single = vertices.astype(np.float32)
    width = 4 if np.array_equal(single.astype(np.float64), vertices) else 8
    raw = single.astype("<f4").tobytes() if width == 4 else vertices.astype("<f8").tobytes()
    v = compress(raw)
    f = encode_ints(np.diff(np.asarray(faces, np.int64).reshape(-1), prepend=0))
    return struct.pack("<IIB", vertices.shape[0], faces.shape[0], width) + pack_blob(v) + f


#: CAGE vertex width 0 (format 1.2): the cage is a Draco mesh, its vertices and faces in Draco's order
CAGE_DRACO = 0


def pack_cage_draco(n_vertices: int, n_faces: int, bitstream: bytes) -> bytes:
    """A cage stored as a Draco mesh (the encoder evaluates its basis on the decoded cage)."""
    return struct.pack("<IIB", n_vertices, n_faces, CAGE_DRACO) + pack_blob(bitstream)


def unpack_cage(payload: bytes, header: Header) -> tuple[np.ndarray, np.ndarray]:
    r = Reader(payload, "CAGE")
    nv, nf = r.u32(), r.u32()
    if (nv, nf) != (header.n_cage_vertices, header.n_cage_faces):
        raise CorruptDataError(f"CAGE holds {nv}/{nf} vertices/faces; HEAD declares "
                               f"{header.n_cage_vertices}/{header.n_cage_faces}")
    width = r.u8()
    if width == CAGE_DRACO:
        data = r.blob()
        r.done()
        verts, faces = draco.decode(data, draco.TRIANGULAR_MESH, draco.EDGEBREAKER, nv)
        if faces is None or verts.shape != (nv, 3) or faces.shape != (nf, 3):
            raise CorruptDataError(f"CAGE: the Draco mesh does not hold {nv} vertices and {nf} faces")
        if faces.min(initial=0) < 0 or faces.max(initial=0) >= nv:
            raise CorruptDataError("CAGE: face indices out of range")
        if not np.all(np.isfinite(verts)) or np.abs(verts).max(initial=0) > MAX_MAGNITUDE:
            raise CorruptDataError("CAGE: vertex coordinates not finite or too large")
        return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    if width not in (4, 8):
        raise CorruptDataError(f"CAGE: vertex width {width} must be 0 (Draco), 4 or 8 bytes")
    vblob = r.blob()
    if 3 * width * nv > 1024 * max(len(vblob), 1):
        raise CorruptDataError("CAGE: vertex data too short for the declared size")
    if nf > 64 * len(payload):  # delta-coded faces of a real cage take far more than 1/64 byte each
        raise CorruptDataError(f"CAGE: {nf} faces cannot fit in {len(payload)} bytes")
    dtype = "<f4" if width == 4 else "<f8"
    verts = np.frombuffer(decompress(vblob, 3 * width * nv, "CAGE vertices"), dtype=dtype)
    verts = verts.reshape(nv, 3).astype(np.float64)
    flat, used = decode_ints(r.data[r.pos :], 3 * nf, "CAGE faces")
    r.take(used)
    r.done()
    faces = running_sum(flat, 0, "CAGE faces").reshape(nf, 3)
    if faces.min() < 0 or faces.max() >= nv:
        raise CorruptDataError("CAGE: face indices out of range")
    if not np.all(np.isfinite(verts)):
        raise CorruptDataError("CAGE: non-finite vertex coordinates")
    if np.abs(verts).max() > MAX_MAGNITUDE:
        raise CorruptDataError(f"CAGE: vertex coordinates beyond +-{MAX_MAGNITUDE:g}")
    return verts, faces

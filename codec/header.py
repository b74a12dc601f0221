"""The fixed-layout chunks of format 1: ``HEAD``, ``CAGE``, ``QPAR``, ``GIDX`` and the ``FGRP`` prefix.

Shared by the encoder and the decoder so the two cannot disagree on a byte. The normative
description is ``format_spec/vhma-format.md``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from .container import Reader, pack_blob
from .entropy import compress, decode_ints, decompress, encode_ints
from .errors import CorruptDataError

FLAG_RESIDUALS = 1 << 0
FLAG_EXTERNAL_REFERENCE = 1 << 1
#: residuals are points of the body-centred cubic lattice (cell = residual step), not the cube lattice
FLAG_BCC_RESIDUALS = 1 << 2
KNOWN_FLAGS = FLAG_RESIDUALS | FLAG_EXTERNAL_REFERENCE | FLAG_BCC_RESIDUALS

# Sanity limits a decoder enforces before allocating anything.
MAX_FRAMES = 1 << 24
MAX_POINTS = 1 << 26
MAX_FRAMES_PER_GROUP = 1 << 12
MAX_CAGE_VERTICES = 1 << 17
MAX_CAGE_FACES = 200_000
#: coordinates, steps, lengths and rates beyond this magnitude (or positive ones below its inverse) are
#: refused: products and squares of them must stay finite in float64
MAX_MAGNITUDE = 1e30
#: basis evaluation (points x functions, about 0.4 us each) a file may demand: a floor plus this much per
#: byte of the file. A real file pays at least a byte per point (REFS) and per function (QPAR), so its
#: ratio is at most min(points, functions); 4096 admits any cage up to ~2700 faces at any point count.
BASIS_WORK_FLOOR = 1 << 20
BASIS_WORK_PER_BYTE = 4096
#: integers one frame group may decode to ((points + functions) x 3 per frame): a floor plus this many
#: per byte of the file (a real file pays a byte per point in REFS; 3 values x frames per group per point)
GROUP_VALUES_FLOOR = 1 << 20
GROUP_VALUES_PER_BYTE = 4096

_HEAD = struct.Struct("<6I5d2I")
HEAD_SIZE = _HEAD.size

RESIDUALS_NONE, RESIDUALS_ABSOLUTE, RESIDUALS_DELTA = 0, 1, 2
COEFFICIENTS_DIRECT, COEFFICIENTS_LOW_RANK = 0, 1


@dataclass
class Header:
    """Decoded ``HEAD`` chunk."""

    n_frames: int
    n_points: int
    frames_per_group: int
    n_groups: int
    n_cage_vertices: int
    n_cage_faces: int
    fps: float
    max_error: float
    residual_step: float
    coefficient_step: float
    diagonal: float
    flags: int

    @property
    def has_residuals(self) -> bool:
        return bool(self.flags & FLAG_RESIDUALS)

    @property
    def n_functions(self) -> int:
        return self.n_cage_vertices + self.n_cage_faces

    def pack(self) -> bytes:
        return _HEAD.pack(
            self.n_frames, self.n_points, self.frames_per_group, self.n_groups, self.n_cage_vertices,
            self.n_cage_faces, self.fps, self.max_error, self.residual_step, self.coefficient_step,
            self.diagonal, self.flags, 0,
        )

    @classmethod
    def unpack(cls, payload: bytes) -> Header:
        if len(payload) != HEAD_SIZE:
            raise CorruptDataError(f"HEAD chunk has {len(payload)} bytes, expected {HEAD_SIZE}")
        (F, m, G, ng, nv, nf, fps, max_error, rstep, cstep, diag, flags, reserved) = _HEAD.unpack(payload)
        if reserved != 0:
            raise CorruptDataError("HEAD: reserved field must be 0")
        if flags & ~KNOWN_FLAGS:
            raise CorruptDataError(f"HEAD: unknown flag bits {flags & ~KNOWN_FLAGS:#x}")
        if not 1 <= F <= MAX_FRAMES:
            raise CorruptDataError(f"HEAD: frame count {F} outside 1..{MAX_FRAMES}")
        if not 1 <= m <= MAX_POINTS:
            raise CorruptDataError(f"HEAD: point count {m} outside 1..{MAX_POINTS}")
        if not 1 <= G <= MAX_FRAMES_PER_GROUP:
            raise CorruptDataError(f"HEAD: frames per group {G} outside 1..{MAX_FRAMES_PER_GROUP}")
        if ng != -(-F // G):
            raise CorruptDataError(f"HEAD: {ng} groups cannot hold {F} frames of {G} per group")
        if not 4 <= nv <= MAX_CAGE_VERTICES or not 4 <= nf <= MAX_CAGE_FACES:
            raise CorruptDataError(f"HEAD: cage size {nv} vertices / {nf} faces is impossible")
        for name, value in (("fps", fps), ("coefficient step", cstep), ("diagonal", diag)):
            if not (math.isfinite(value) and 1 / MAX_MAGNITUDE <= value <= MAX_MAGNITUDE):
                raise CorruptDataError(f"HEAD: {name} must be a positive number within "
                                       f"{1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}, got {value}")
        has_res = bool(flags & FLAG_RESIDUALS)
        for name, value in (("max error", max_error), ("residual step", rstep)):
            if not math.isfinite(value) or value < 0 or (value > 0) != has_res:
                raise CorruptDataError(f"HEAD: {name} {value} is inconsistent with the residual flag")
            if value and not 1 / MAX_MAGNITUDE <= value <= MAX_MAGNITUDE:
                raise CorruptDataError(f"HEAD: {name} {value} is outside {1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}")
        return cls(F, m, G, ng, nv, nf, fps, max_error, rstep, cstep, diag, flags)


# ---- CAGE ----------------------------------------------------------------------------------------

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
        from . import draco_guard

        data = r.blob()
        r.done()
        verts, faces = draco_guard.decode(data, draco_guard.TRIANGULAR_MESH, draco_guard.EDGEBREAKER, nv)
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
    faces = np.cumsum(flat).reshape(nf, 3)
    if faces.min() < 0 or faces.max() >= nv:
        raise CorruptDataError("CAGE: face indices out of range")
    if not np.all(np.isfinite(verts)):
        raise CorruptDataError("CAGE: non-finite vertex coordinates")
    if np.abs(verts).max() > MAX_MAGNITUDE:
        raise CorruptDataError(f"CAGE: vertex coordinates beyond +-{MAX_MAGNITUDE:g}")
    return verts, faces


def check_work(header: Header, file_size: int) -> None:
    """Refuse a file whose basis evaluation or frame-group decoding exceeds what its size justifies.

    Raises
    ------
    CorruptDataError
        When ``points x functions`` exceeds ``BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * file_size``, or
        the largest group's ``frames x (points + functions) x 3`` exceeds the group limit.
    """
    m, a = header.n_points, header.n_functions
    work = m * a
    allowed = BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * file_size
    if work > allowed:
        raise CorruptDataError(
            f"HEAD: evaluating {a} basis functions at {m} points ({work:.3g} terms) is more work than a "
            f"{file_size}-byte file can justify (at most {allowed:.3g})")
    n = min(header.frames_per_group, header.n_frames)
    values = 3 * n * (m + a)
    allowed = GROUP_VALUES_FLOOR + GROUP_VALUES_PER_BYTE * file_size
    if values > allowed:
        raise CorruptDataError(
            f"HEAD: a frame group of {n} frames x {m} points decodes to {values:.3g} values, more than a "
            f"{file_size}-byte file can justify (at most {allowed:.3g})")


# ---- QPAR: per-function step exponents -------------------------------------------------------------

def pack_qpar(exponents: np.ndarray) -> bytes:
    """One i8 per function, or (format 1.2) the integer block of their deltas where smaller (it is
    never exactly one byte per function long, which marks the raw form)."""
    raw = np.asarray(exponents, dtype=np.int8).tobytes()
    block = encode_ints(np.diff(np.asarray(exponents, dtype=np.int64), prepend=0))
    return block if len(block) < len(raw) else raw


def unpack_qpar(payload: bytes, header: Header) -> np.ndarray:
    a = header.n_functions
    if len(payload) == a:
        return np.frombuffer(payload, dtype=np.int8).astype(np.int64)
    deltas, used = decode_ints(payload, a, "QPAR")
    if used != len(payload):
        raise CorruptDataError(f"QPAR: {len(payload) - used} bytes after its integer block")
    if np.abs(deltas).max(initial=0) > 255:
        raise CorruptDataError("QPAR: exponent steps outside -255..255")
    exponents = np.cumsum(deltas)
    if np.abs(exponents).max(initial=0) > 127:
        raise CorruptDataError("QPAR: exponents outside -127..127")
    return exponents


def coefficient_steps(base_step: float, exponents: np.ndarray) -> np.ndarray:
    """Quantization step of each basis function: ``base_step * 2**-exponent``."""
    return base_step * np.ldexp(1.0, -np.asarray(exponents, dtype=np.int64))


# ---- GIDX ---------------------------------------------------------------------------------------

_GIDX = struct.Struct("<IIQI")


def pack_gidx(entries: list[tuple[int, int, int, int]]) -> bytes:
    return b"".join(_GIDX.pack(*e) for e in entries)


def unpack_gidx(payload: bytes, header: Header) -> list[tuple[int, int, int, int]]:
    if len(payload) != _GIDX.size * header.n_groups:
        raise CorruptDataError(f"GIDX has {len(payload)} bytes for {header.n_groups} groups")
    entries = [_GIDX.unpack_from(payload, i * _GIDX.size) for i in range(header.n_groups)]
    for g, (first, count, _offset, _length) in enumerate(entries):
        expect_first = g * header.frames_per_group
        expect_count = min(header.frames_per_group, header.n_frames - expect_first)
        if first != expect_first or count != expect_count:
            raise CorruptDataError(f"GIDX entry {g} covers frames {first}+{count}, expected "
                                   f"{expect_first}+{expect_count}")
    return entries


# ---- FGRP prefix ----------------------------------------------------------------------------------

_FGRP = struct.Struct("<IBBH")
FGRP_PREFIX = _FGRP.size


def pack_fgrp_prefix(group: int, residual_mode: int, coefficient_mode: int = COEFFICIENTS_DIRECT) -> bytes:
    return _FGRP.pack(group, coefficient_mode, residual_mode, 0)


def unpack_fgrp_prefix(r: Reader, group: int, header: Header, low_rank: bool) -> tuple[int, int]:
    """``(coefficient mode, residual mode)`` of a group, checked against the file's structure."""
    index, coef_mode, residual_mode, reserved = r.unpack("IBBH")
    if index != group:
        raise CorruptDataError(f"FGRP {group} is labelled as group {index}")
    expected = COEFFICIENTS_LOW_RANK if low_rank else COEFFICIENTS_DIRECT
    if coef_mode != expected or reserved != 0:
        raise CorruptDataError(f"FGRP {group}: coefficient mode {coef_mode} (expected {expected}) "
                               "or reserved bits set")
    allowed = (RESIDUALS_ABSOLUTE, RESIDUALS_DELTA) if header.has_residuals else (RESIDUALS_NONE,)
    if residual_mode not in allowed:
        raise CorruptDataError(f"FGRP {group}: residual mode {residual_mode} not allowed here")
    return coef_mode, residual_mode


def check_low_rank_work(header: Header, rank: int, file_size: int, chunk: str = "CBAS") -> None:
    """Refuse a low-rank model (``CBAS`` or ``RBAS``) whose ``rank x (points + functions) x 3`` values
    exceed the group limit of :func:`check_work` (the decoder holds every component in positions).
    """
    values = 3 * rank * (header.n_points + header.n_functions)
    allowed = GROUP_VALUES_FLOOR + GROUP_VALUES_PER_BYTE * file_size
    if values > allowed:
        raise CorruptDataError(
            f"{chunk}: a rank-{rank} model over {header.n_points} points needs {values:.3g} values, more than a "
            f"{file_size}-byte file can justify (at most {allowed:.3g})")

"""Frame groups: the ``GIDX`` index and the prefix of each ``FGRP`` chunk."""

from __future__ import annotations

import struct

from vhma.errors import CorruptDataError
from vhma.format.container import Reader
from vhma.format.head import (
    COEFFICIENTS_DIRECT,
    COEFFICIENTS_LOW_RANK,
    RESIDUALS_ABSOLUTE,
    RESIDUALS_DELTA,
    RESIDUALS_NONE,
    Header,
)
from vhma.format.zstd_blocks import read_block_header

_GIDX = struct.Struct("<IIQI")
#: bytes of one GIDX entry: first frame, frame count, file offset of the FGRP chunk, its payload length
GIDX_ENTRY_SIZE = _GIDX.size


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


def fgrp_block_sizes(payload: bytes, group: int, header: Header, coefficient_count: int,
                     checked: bool) -> tuple[int, int]:
    """``(coefficient block bytes, residual block bytes)`` of an ``FGRP`` payload, from block headers alone.

    Decodes no value: each integer block's size is its header (6 bytes at width 0, else 10) plus its
    ``zlen``. The residual size is 0 in residual mode 0.

    Parameters
    ----------
    payload : bytes
        The group chunk's payload.
    group : int
        The group's index.
    header : Header
        The file's ``HEAD``.
    coefficient_count : int
        Values in the coefficient block (``n * a * 3`` direct, ``n * r`` low-rank).
    checked : bool
        Format 1.3 or later: the payload ends with the 4-byte group check.

    Raises
    ------
    CorruptDataError
        A block header that is malformed, declares another count, or overruns the payload.
    """
    what = f"FGRP {group}"
    if len(payload) < FGRP_PREFIX + (4 if checked else 0):
        raise CorruptDataError(f"{what}: shorter than its prefix")
    body = payload[:-4] if checked else payload
    _, _, residual_mode, _ = _FGRP.unpack_from(body, 0)
    width, _, zlen = read_block_header(body[FGRP_PREFIX:], coefficient_count, f"{what} coefficients")
    coefficient_bytes = 6 if width == 0 else 10 + zlen
    if residual_mode == RESIDUALS_NONE:
        return coefficient_bytes, 0
    n = min(header.frames_per_group, header.n_frames - group * header.frames_per_group)
    width, _, zlen = read_block_header(body[FGRP_PREFIX + coefficient_bytes:], n * header.n_points * 3,
                                       f"{what} residuals")
    return coefficient_bytes, 6 if width == 0 else 10 + zlen

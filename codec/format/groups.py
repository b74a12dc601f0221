"""Frame groups: the ``GIDX`` index, the prefix of each ``FGRP`` chunk and (format 1.4, level order)
of each ``FRES`` chunk."""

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
    """The ``FGRP`` entries of the ``GIDX`` of a file in group order (format 1.0-1.3 layout)."""
    if len(payload) != _GIDX.size * header.n_groups:
        raise CorruptDataError(f"GIDX has {len(payload)} bytes for {header.n_groups} groups")
    return _entries(payload, 0, header, "GIDX entry")


def _entries(payload: bytes, start: int, header: Header, what: str) -> list[tuple[int, int, int, int]]:
    entries = [_GIDX.unpack_from(payload, start + i * _GIDX.size) for i in range(header.n_groups)]
    for g, (first, count, _offset, _length) in enumerate(entries):
        expect_first = g * header.frames_per_group
        expect_count = min(header.frames_per_group, header.n_frames - expect_first)
        if first != expect_first or count != expect_count:
            raise CorruptDataError(f"{what} {g} covers frames {first}+{count}, expected "
                                   f"{expect_first}+{expect_count}")
    return entries


_LEVEL_ENDS = struct.Struct("<QQ")


def level_gidx_size(header: Header) -> int:
    """Bytes of the ``GIDX`` payload of a level-ordered file (format 1.4): the two level ends, the
    ``FGRP`` entries and, with residuals, the ``FRES`` entries."""
    return _LEVEL_ENDS.size + _GIDX.size * header.n_groups * (2 if header.has_residuals else 1)


def pack_level_gidx(harmonic_end: int, model_end: int, groups: list[tuple[int, int, int, int]],
                    residuals: list[tuple[int, int, int, int]]) -> bytes:
    """The ``GIDX`` payload of a level-ordered file: level ends, ``FGRP`` then ``FRES`` entries."""
    return _LEVEL_ENDS.pack(harmonic_end, model_end) + pack_gidx(groups) + pack_gidx(residuals)


def unpack_level_gidx(payload: bytes, header: Header) -> tuple[int, int, list, list]:
    """``(harmonic end, model end, FGRP entries, FRES entries)`` of a level-ordered file's ``GIDX``
    (the FRES entries empty without residuals); the ends are checked against the chunks by the caller."""
    if len(payload) != level_gidx_size(header):
        raise CorruptDataError(f"GIDX has {len(payload)} bytes for {header.n_groups} groups of a "
                               f"level-ordered file (expected {level_gidx_size(header)})")
    harmonic_end, model_end = _LEVEL_ENDS.unpack_from(payload, 0)
    if model_end < harmonic_end:
        raise CorruptDataError(f"GIDX: the model level ends at {model_end}, before the harmonic level ({harmonic_end})")
    groups = _entries(payload, _LEVEL_ENDS.size, header, "GIDX entry")
    residuals = (_entries(payload, _LEVEL_ENDS.size + _GIDX.size * header.n_groups, header, "GIDX FRES entry")
                 if header.has_residuals else [])
    return harmonic_end, model_end, groups, residuals


# ---- FGRP prefix ----------------------------------------------------------------------------------

_FGRP = struct.Struct("<IBBH")
FGRP_PREFIX = _FGRP.size


def pack_fgrp_prefix(group: int, residual_mode: int, coefficient_mode: int = COEFFICIENTS_DIRECT) -> bytes:
    return _FGRP.pack(group, coefficient_mode, residual_mode, 0)


def unpack_fgrp_prefix(r: Reader, group: int, header: Header, low_rank: bool) -> tuple[int, int]:
    """``(coefficient mode, residual mode)`` of a group, checked against the file's structure (in a
    level-ordered file the residual mode is 0: the residuals are in the group's ``FRES`` chunk)."""
    index, coef_mode, residual_mode, reserved = r.unpack("IBBH")
    if index != group:
        raise CorruptDataError(f"FGRP {group} is labelled as group {index}")
    expected = COEFFICIENTS_LOW_RANK if low_rank else COEFFICIENTS_DIRECT
    if coef_mode != expected or reserved != 0:
        raise CorruptDataError(f"FGRP {group}: coefficient mode {coef_mode} (expected {expected}) "
                               "or reserved bits set")
    allowed = ((RESIDUALS_ABSOLUTE, RESIDUALS_DELTA) if header.has_residuals and not header.level_ordered
               else (RESIDUALS_NONE,))
    if residual_mode not in allowed:
        raise CorruptDataError(f"FGRP {group}: residual mode {residual_mode} not allowed here")
    return coef_mode, residual_mode


#: bytes of an FRES prefix: group (u32), residual mode (u8), reserved (u8, u16)
FRES_PREFIX = _FGRP.size


def pack_fres_prefix(group: int, residual_mode: int) -> bytes:
    """The 8-byte prefix of a group's ``FRES`` chunk (format 1.4)."""
    return _FGRP.pack(group, residual_mode, 0, 0)


def unpack_fres_prefix(r: Reader, group: int) -> int:
    """The residual mode of a group's ``FRES`` chunk, its prefix checked."""
    index, residual_mode, reserved8, reserved16 = r.unpack("IBBH")
    if index != group:
        raise CorruptDataError(f"FRES {group} is labelled as group {index}")
    if residual_mode not in (RESIDUALS_ABSOLUTE, RESIDUALS_DELTA) or reserved8 or reserved16:
        raise CorruptDataError(f"FRES {group}: residual mode {residual_mode} (expected 1 or 2) or reserved bits set")
    return residual_mode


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

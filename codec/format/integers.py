"""Integer blocks: the self-describing coding of an integer array (every layout).

An *integer block*::

    u8   width        bytes per value after zigzag: 0 (all zero), 1, 2, 4 or 8
    u8   layout       0 = plain little-endian values, 1 = byte planes (all low bytes first),
                      2 = range-coded (format 1.2): a context block of count x 1 values, no neighbours
    u32  count        number of values (must equal what the caller expects)
    u32  zlen         length of the zstd frame (or context block) that follows (absent when width is 0)
    ...  zstd frame   decompressing to exactly width * count bytes

Layouts 0 and 1 are :mod:`vhma.format.zstd_blocks`; layout 2 (:mod:`vhma.format.context`) is the
order-0 range coder, written where it is at least :data:`RANGE_CODED_GAIN` smaller than zstd (sparse
blocks, such as residuals that are nearly all zero, where zstd's Huffman literals cannot go below a
bit per value).

Decompression is bounded: the expected output size is known before a byte is inflated, and a frame
that would produce more is corrupt.
"""

from __future__ import annotations

import struct

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.context import decode_rows, encode_rows
from vhma.format.zstd_blocks import (
    DEFAULT_LEVEL,
    compress,
    decode_zstd_block,
    decompress,
    encode_zstd_block,
    read_block_header,
    unzigzag,
    zigzag,
)

__all__ = ["encode_ints", "decode_ints", "zigzag", "unzigzag", "compress", "decompress", "DEFAULT_LEVEL"]

#: layout 2 is kept only when it is at most this fraction of the zstd layouts' size (range decoding
#: costs more time per value than inflating)
RANGE_CODED_GAIN = 0.9
#: fewest values for which layout 2 is tried
RANGE_CODED_MIN_COUNT = 256


def encode_ints(values: np.ndarray, level: int = DEFAULT_LEVEL, range_coded: bool = True,
                trial_level: int | None = None) -> bytes:
    """Code a signed integer array (any shape, C order) as one integer block.

    ``range_coded`` allows layout 2 where it pays (values must then be below 2**52 in magnitude).
    ``trial_level`` (default ``level``): the zstd level at which layout 2 is coded and weighed against
    the zstd layouts; where those are kept they are coded again at ``level`` (a slow level then costs
    only the blocks it codes, and never turns a block that layout 2 codes well into a larger zstd one).
    """
    flat = np.ascontiguousarray(values, dtype=np.int64).reshape(-1)
    count = flat.size
    if count == 0 or not flat.any():
        return struct.pack("<BBI", 0, 0, count)
    contender = range_coded and count >= RANGE_CODED_MIN_COUNT and int(np.abs(flat).max()) < (1 << 52)
    trial = level if trial_level is None or not contender else trial_level  # (nothing to weigh: no trial)
    width, layout, frame = encode_zstd_block(flat, trial)
    if contender:
        coded = encode_rows(flat[:, None], None, trial)
        if len(coded) <= RANGE_CODED_GAIN * len(frame):
            return struct.pack("<BBII", width, 2, count, len(coded)) + coded
    if trial != level:
        width, layout, frame = encode_zstd_block(flat, level)
    return struct.pack("<BBII", width, layout, count, len(frame)) + frame


def decode_ints(block: bytes, expected_count: int, what: str) -> tuple[np.ndarray, int]:
    """Decode one integer block from the start of ``block``; returns ``(int64 array, bytes used)``."""
    width, layout, zlen = read_block_header(block, expected_count, what)
    if width == 0:
        return np.zeros(expected_count, dtype=np.int64), 6
    if layout == 2:
        values, used = decode_rows(block[10:10 + zlen], expected_count, 1, None, what)
        if used != zlen:
            raise CorruptDataError(f"{what}: range-coded block ends {zlen - used} bytes early")
        if width < 8 and values.size and int(zigzag(values).max()) >= 1 << (8 * width):
            raise CorruptDataError(f"{what}: value wider than the declared {width} bytes")
        return values.reshape(-1), 10 + zlen
    return decode_zstd_block(block, width, layout, expected_count, zlen, what), 10 + zlen

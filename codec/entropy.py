"""Entropy coding of integer and float arrays: zigzag, byte-plane shuffle and zstandard.

An *integer block* is self-describing::

    u8   width        bytes per value after zigzag: 0 (all zero), 1, 2, 4 or 8
    u8   layout       0 = plain little-endian values, 1 = byte planes (all low bytes first),
                      2 = range-coded (format 1.2): a context block of count x 1 values, no neighbours
    u32  count        number of values (must equal what the caller expects)
    u32  zlen         length of the zstd frame (or context block) that follows (absent when width is 0)
    ...  zstd frame   decompressing to exactly width * count bytes

Layout 2 (:mod:`vhma.context_coding`) is the order-0 range coder: it is written where it is at least
:data:`RANGE_CODED_GAIN` smaller than zstd (sparse blocks, such as residuals that are nearly all
zero, where zstd's Huffman literals cannot go below a bit per value).

Decompression is bounded: the expected output size is known before a byte is inflated, and a frame
that would produce more is corrupt.
"""

from __future__ import annotations

import struct

import numpy as np
import zstandard

from .errors import CorruptDataError

__all__ = ["encode_ints", "decode_ints", "zigzag", "unzigzag", "compress", "decompress"]

_WIDTHS = (0, 1, 2, 4, 8)
DEFAULT_LEVEL = 19
#: layout 2 is kept only when it is at most this fraction of the zstd layouts' size (range decoding
#: costs more time per value than inflating)
RANGE_CODED_GAIN = 0.9
#: fewest values for which layout 2 is tried
RANGE_CODED_MIN_COUNT = 256


def zigzag(values: np.ndarray) -> np.ndarray:
    """Map signed integers to unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ..."""
    v = np.asarray(values, dtype=np.int64)
    return ((v << 1) ^ (v >> 63)).astype(np.uint64)


def unzigzag(values: np.ndarray) -> np.ndarray:
    """Inverse of :func:`zigzag` (any unsigned dtype in, int64 out)."""
    u = np.asarray(values)
    if u.dtype != np.uint64:
        v = u.astype(np.int64)  # widths below 8 bytes fit int64 without wrapping
    else:
        v = u.view(np.int64)  # logical shift below, so the sign bit is harmless
        v = (v >> 1) & np.int64(0x7FFFFFFFFFFFFFFF) ^ -(v & 1)
        return v
    out = v >> 1
    out ^= -(v & 1)
    return out


def compress(data: bytes, level: int = DEFAULT_LEVEL) -> bytes:
    """One zstd frame with the content size recorded."""
    return zstandard.ZstdCompressor(level=level, write_content_size=True).compress(data)


def decompress(frame: bytes, expected_size: int, what: str) -> bytes:
    """Inflate one zstd frame that must produce exactly ``expected_size`` bytes."""
    try:
        params = zstandard.get_frame_parameters(frame)
    except zstandard.ZstdError as exc:
        raise CorruptDataError(f"{what}: invalid zstd frame ({exc})") from None
    if params.content_size not in (zstandard.CONTENTSIZE_UNKNOWN, expected_size):
        raise CorruptDataError(
            f"{what}: compressed frame declares {params.content_size} bytes, expected {expected_size}"
        )
    try:
        out = zstandard.ZstdDecompressor().decompress(frame, max_output_size=expected_size)
    except zstandard.ZstdError as exc:
        raise CorruptDataError(f"{what}: corrupt compressed data ({exc})") from None
    if len(out) != expected_size:
        raise CorruptDataError(f"{what}: decompressed to {len(out)} bytes, expected {expected_size}")
    return out


def encode_ints(values: np.ndarray, level: int = DEFAULT_LEVEL, range_coded: bool = True) -> bytes:
    """Code a signed integer array (any shape, C order) as one integer block.

    ``range_coded`` allows layout 2 where it pays (values must then be below 2**52 in magnitude).
    """
    flat = np.ascontiguousarray(values, dtype=np.int64).reshape(-1)
    count = flat.size
    if count == 0 or not flat.any():
        return struct.pack("<BBI", 0, 0, count)
    u = zigzag(flat)
    top = int(u.max())
    width = next(w for w in _WIDTHS[1:] if top < (1 << (8 * w)))
    raw = u.astype(f"<u{width}")
    best = None
    for layout in (0, 1) if width > 1 else (0,):
        if layout == 1:
            payload = raw.view(np.uint8).reshape(count, width).T.tobytes()
        else:
            payload = raw.tobytes()
        frame = compress(payload, level)
        if best is None or len(frame) < len(best[1]):
            best = (layout, frame)
    layout, frame = best
    if range_coded and count >= RANGE_CODED_MIN_COUNT and int(np.abs(flat).max()) < (1 << 52):
        from .context_coding import encode_rows

        coded = encode_rows(flat[:, None], None, level)
        if len(coded) <= RANGE_CODED_GAIN * len(frame):
            layout, frame = 2, coded
    return struct.pack("<BBII", width, layout, count, len(frame)) + frame


def decode_ints(block: bytes, expected_count: int, what: str) -> tuple[np.ndarray, int]:
    """Decode one integer block from the start of ``block``; returns ``(int64 array, bytes used)``."""
    if len(block) < 6:
        raise CorruptDataError(f"{what}: integer block header truncated")
    width, layout, count = struct.unpack_from("<BBI", block, 0)
    if count != expected_count:
        raise CorruptDataError(f"{what}: holds {count} values, expected {expected_count}")
    if width not in _WIDTHS:
        raise CorruptDataError(f"{what}: invalid value width {width}")
    if width == 0:
        if layout != 0:
            raise CorruptDataError(f"{what}: invalid layout {layout}")
        return np.zeros(count, dtype=np.int64), 6
    if layout not in (0, 1, 2) or (layout == 1 and width == 1):
        raise CorruptDataError(f"{what}: invalid layout {layout}")
    if len(block) < 10:
        raise CorruptDataError(f"{what}: integer block header truncated")
    (zlen,) = struct.unpack_from("<I", block, 6)
    if 10 + zlen > len(block):
        raise CorruptDataError(f"{what}: compressed data overruns its chunk ({zlen} bytes declared)")
    if layout == 2:
        from .context_coding import decode_rows

        values, used = decode_rows(block[10:10 + zlen], count, 1, None, what)
        if used != zlen:
            raise CorruptDataError(f"{what}: range-coded block ends {zlen - used} bytes early")
        if width < 8 and values.size and int(zigzag(values).max()) >= 1 << (8 * width):
            raise CorruptDataError(f"{what}: value wider than the declared {width} bytes")
        return values.reshape(-1), 10 + zlen
    raw = decompress(block[10 : 10 + zlen], width * count, what)
    arr = np.frombuffer(raw, dtype=np.uint8)
    if layout == 1:
        arr = arr.reshape(width, count).T.copy()
    return unzigzag(arr.view(f"<u{width}").reshape(-1)), 10 + zlen

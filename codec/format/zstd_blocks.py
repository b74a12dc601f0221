"""Integer blocks of layouts 0 and 1 (zstd), the bounded zstd frames and the zigzag coding they use.

The integer block itself (all layouts, its header) is :mod:`vhma.format.integers`; this module is
the part of it that :mod:`vhma.format.context` needs for its own table, which is always of layout 0
or 1. Decompression is bounded: the expected output size is known before a byte is inflated.
"""

from __future__ import annotations

import struct

import numpy as np
import zstandard

from vhma.errors import CorruptDataError

__all__ = ["zigzag", "unzigzag", "compress", "decompress", "encode_zstd_block", "read_block_header",
           "decode_zstd_block", "encode_plain_ints",
           "decode_plain_ints", "frame_length", "DEFAULT_LEVEL", "WIDTHS"]

WIDTHS = (0, 1, 2, 4, 8)
DEFAULT_LEVEL = 19
#: layouts of at least this many bytes are compressed at once, each in its own thread
PARALLEL_BYTES = 1 << 16


def zigzag(values: np.ndarray) -> np.ndarray:
    """Map signed integers to unsigned: 0, -1, 1, -2, ... -> 0, 1, 2, 3, ..."""
    v = np.asarray(values, dtype=np.int64)
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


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


_ZSTD_MAGIC = 0xFD2FB528
#: zstd block types (RFC 8878, 3.1.1.2): raw, RLE, compressed; 3 is reserved
_BLOCK_RAW, _BLOCK_RLE, _BLOCK_COMPRESSED = 0, 1, 2


def frame_length(frame: bytes, what: str) -> int:
    """Bytes of the one zstd frame at the start of ``frame`` (RFC 8878: header, blocks, checksum).

    Walks the block headers only (nothing is inflated). Raises :class:`CorruptDataError` where the
    frame is malformed or truncated.
    """
    try:
        pos = zstandard.frame_header_size(frame)
    except zstandard.ZstdError as exc:
        raise CorruptDataError(f"{what}: invalid zstd frame ({exc})") from None
    if len(frame) < 5 or int.from_bytes(frame[:4], "little") != _ZSTD_MAGIC:
        raise CorruptDataError(f"{what}: not a zstd frame")
    has_checksum = bool(frame[4] & 0x04)
    n = len(frame)
    while True:
        if pos + 3 > n:
            raise CorruptDataError(f"{what}: zstd frame truncated")
        word = frame[pos] | (frame[pos + 1] << 8) | (frame[pos + 2] << 16)
        last, kind, size = word & 1, (word >> 1) & 3, word >> 3
        pos += 3 + (1 if kind == _BLOCK_RLE else size)
        if kind not in (_BLOCK_RAW, _BLOCK_RLE, _BLOCK_COMPRESSED):
            raise CorruptDataError(f"{what}: zstd block of reserved type")
        if pos > n:
            raise CorruptDataError(f"{what}: zstd frame truncated")
        if last:
            break
    pos += 4 if has_checksum else 0
    if pos > n:
        raise CorruptDataError(f"{what}: zstd frame truncated")
    return pos


def decompress(frame: bytes, expected_size: int, what: str) -> bytes:
    """Inflate one zstd frame that must produce exactly ``expected_size`` bytes and fill ``frame``
    exactly (nothing may follow it: not a second frame, not a byte)."""
    try:
        params = zstandard.get_frame_parameters(frame)
    except zstandard.ZstdError as exc:
        raise CorruptDataError(f"{what}: invalid zstd frame ({exc})") from None
    used = frame_length(frame, what)
    if used != len(frame):
        raise CorruptDataError(f"{what}: {len(frame) - used} bytes after the compressed frame")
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


def encode_zstd_block(flat: np.ndarray, level: int = DEFAULT_LEVEL) -> tuple[int, int, bytes]:
    """``(width, layout, zstd frame)`` of a non-zero int64 array in the smaller of layouts 0 and 1."""
    count = flat.size
    u = zigzag(flat)
    top = int(u.max())
    width = next(w for w in WIDTHS[1:] if top < (1 << (8 * w)))
    raw = u.astype(f"<u{width}")
    payloads = [raw.tobytes()]
    if width > 1:  # layout 1: byte planes
        payloads.append(raw.view(np.uint8).reshape(count, width).T.tobytes())
    if len(payloads) > 1 and len(payloads[0]) >= PARALLEL_BYTES:  # zstd lets go of the GIL: both at once
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vhma-zstd") as pool:
            second = pool.submit(compress, payloads[1], level)
            frames = [compress(payloads[0], level), second.result()]
    else:
        frames = [compress(payload, level) for payload in payloads]
    layout = min(range(len(frames)), key=lambda i: (len(frames[i]), i))
    return width, layout, frames[layout]


def encode_plain_ints(values: np.ndarray, level: int = DEFAULT_LEVEL) -> bytes:
    """An integer block of layout 0 or 1 (never range-coded)."""
    flat = np.ascontiguousarray(values, dtype=np.int64).reshape(-1)
    if flat.size == 0 or not flat.any():
        return struct.pack("<BBI", 0, 0, flat.size)
    width, layout, frame = encode_zstd_block(flat, level)
    return struct.pack("<BBII", width, layout, flat.size, len(frame)) + frame


def read_block_header(block: bytes, expected_count: int, what: str, layouts=(0, 1, 2)) -> tuple[int, int, int]:
    """``(width, layout, zlen)`` of the integer block at the start of ``block`` (``zlen`` 0 for width 0)."""
    if len(block) < 6:
        raise CorruptDataError(f"{what}: integer block header truncated")
    width, layout, count = struct.unpack_from("<BBI", block, 0)
    if count != expected_count:
        raise CorruptDataError(f"{what}: holds {count} values, expected {expected_count}")
    if width not in WIDTHS:
        raise CorruptDataError(f"{what}: invalid value width {width}")
    if width == 0:
        if layout != 0:
            raise CorruptDataError(f"{what}: invalid layout {layout}")
        return 0, 0, 0
    if layout not in layouts or (layout == 1 and width == 1):
        raise CorruptDataError(f"{what}: invalid layout {layout}")
    if len(block) < 10:
        raise CorruptDataError(f"{what}: integer block header truncated")
    (zlen,) = struct.unpack_from("<I", block, 6)
    if 10 + zlen > len(block):
        raise CorruptDataError(f"{what}: compressed data overruns its chunk ({zlen} bytes declared)")
    return width, layout, zlen


def decode_zstd_block(block: bytes, width: int, layout: int, count: int, zlen: int, what: str) -> np.ndarray:
    """The values of a layout 0 or 1 block whose header :func:`read_block_header` has read."""
    if width == 0:
        return np.zeros(count, dtype=np.int64)
    raw = decompress(block[10 : 10 + zlen], width * count, what)
    arr = np.frombuffer(raw, dtype=np.uint8)
    if layout == 1:
        arr = arr.reshape(width, count).T.copy()
    return unzigzag(arr.view(f"<u{width}").reshape(-1))


def decode_plain_ints(block: bytes, expected_count: int, what: str) -> tuple[np.ndarray, int]:
    """Decode an integer block that must be of layout 0 or 1; returns ``(int64 array, bytes used)``."""
    width, layout, zlen = read_block_header(block, expected_count, what, layouts=(0, 1))
    values = decode_zstd_block(block, width, layout, expected_count, zlen, what)
    return values, (10 + zlen if width else 6)

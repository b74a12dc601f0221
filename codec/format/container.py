"""The ``.vhma`` container: signature, version, and typed chunks with lengths and CRC-32.

Layout (little-endian, normative text in ``format_spec/vhma-format.md``)::

    signature  8 bytes   89 56 48 4D 41 0D 0A 1A   ("\\x89VHMA\\r\\n\\x1a")
    major      u16       format major version (a decoder refuses a larger one)
    minor      u16       format minor version (newer minors only add ancillary chunks)
    reserved   u32       must be 0
    chunks     ...       type (4 ASCII letters), length u32, payload, CRC-32 u32 of type + payload

A chunk whose type starts with a lowercase letter is ancillary (a decoder may skip it when unknown);
an unknown critical chunk is an error. The last chunk is ``IEND``; nothing may follow it.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass

from vhma.errors import CorruptDataError, TruncatedError, UnsupportedVersionError

__all__ = [
    "SIGNATURE",
    "FORMAT_MAJOR",
    "FORMAT_MINOR",
    "Chunk",
    "write_container",
    "read_container",
    "read_container_prefix",
    "Reader",
]

SIGNATURE = b"\x89VHMA\r\n\x1a"
FORMAT_MAJOR = 1
#: the newest minor version this decoder reads
FORMAT_MINOR = 6
#: the minor version of a file that uses nothing newer than format 1.3 (a writer writes the lowest
#: version that defines what its file uses, from 1.3 on: a 1.3 decoder reads it)
BASE_MINOR = 3
HEADER_SIZE = 16
CHUNK_OVERHEAD = 12
#: the largest chunk payload a decoder accepts (a file can be larger: it holds many chunks)
MAX_CHUNK_BYTES = 1 << 31
#: a file cannot hold more chunks than this
MAX_CHUNKS = 1 << 20


@dataclass(frozen=True)
class Chunk:
    """One chunk: ``type`` (4 ASCII letters), its ``payload`` and where it starts in the file."""

    type: str
    payload: bytes
    offset: int = 0

    @property
    def ancillary(self) -> bool:
        return self.type[0].islower()


def _check_type(kind: str) -> bytes:
    raw = kind.encode("ascii")
    if len(raw) != 4 or not raw.isalpha():
        raise ValueError(f"chunk type must be 4 ASCII letters, got {kind!r}")
    return raw


def encode_chunk(kind: str, payload: bytes) -> bytes:
    """Serialise one chunk: type, length, payload, CRC-32 over type and payload."""
    raw = _check_type(kind)
    if len(payload) >= MAX_CHUNK_BYTES:
        raise ValueError(f"chunk {kind} payload of {len(payload)} bytes exceeds the format's limit")
    crc = zlib.crc32(payload, zlib.crc32(raw)) & 0xFFFFFFFF
    return raw + struct.pack("<I", len(payload)) + payload + struct.pack("<I", crc)


def write_container(chunks: Iterable[tuple[str, bytes]], minor: int = BASE_MINOR) -> bytes:
    """The bytes of a ``.vhma`` file holding ``chunks`` (``IEND`` is appended), of format ``1.minor``."""
    parts = [SIGNATURE, struct.pack("<HHI", FORMAT_MAJOR, minor, 0)]
    for kind, payload in chunks:
        if kind == "IEND":
            raise ValueError("IEND is written by write_container")
        parts.append(encode_chunk(kind, payload))
    parts.append(encode_chunk("IEND", b""))
    return b"".join(parts)


def read_container(data: bytes, verify_crc: bool = True) -> tuple[tuple[int, int], list[Chunk]]:
    """Parse the container strictly; returns ``((major, minor), chunks)`` without the ``IEND``.

    Raises
    ------
    CorruptDataError
        Bad signature, reserved field, chunk type, CRC, or bytes after ``IEND``.
    TruncatedError
        The data ends inside the header or a chunk, or before ``IEND``.
    UnsupportedVersionError
        A major version newer than this decoder's.
    """
    version, chunks, complete = read_container_prefix(data, verify_crc)
    if not complete:
        raise TruncatedError(f"file is truncated: no IEND chunk after {len(chunks)} chunks")
    return version, chunks


def read_container_prefix(data: bytes, verify_crc: bool = True) -> tuple[tuple[int, int], list[Chunk], bool]:
    """As :func:`read_container`, also for data that ends at a chunk boundary before ``IEND`` (a
    level prefix, format 1.4, is such data): returns ``((major, minor), chunks, complete)`` with
    ``complete`` False there. Whether such data is a level prefix is the caller's to decide.

    Raises
    ------
    CorruptDataError
        Bad signature, reserved field, chunk type, CRC, or bytes after ``IEND``.
    TruncatedError
        The data ends inside the header or a chunk.
    UnsupportedVersionError
        A major version newer than this decoder's.
    """
    n = len(data)
    if n < len(SIGNATURE):
        if SIGNATURE.startswith(bytes(data)):
            raise TruncatedError(f"file is truncated: {n} bytes, shorter than the vhma signature")
        raise CorruptDataError("not a vhma file (bad signature)")
    sig = bytes(data[: len(SIGNATURE)])
    if sig != SIGNATURE:
        if sig[1:5] == b"VHMA":
            raise CorruptDataError(
                "vhma signature damaged (line endings converted or high bit stripped: "
                "was the file transferred in text mode?)"
            )
        raise CorruptDataError("not a vhma file (bad signature)")
    if n < HEADER_SIZE:
        raise TruncatedError(f"file is truncated inside the header ({n} of {HEADER_SIZE} bytes)")
    major, minor, reserved = struct.unpack_from("<HHI", data, len(SIGNATURE))
    if major > FORMAT_MAJOR:
        raise UnsupportedVersionError(
            f"file format version {major}.{minor} is newer than this decoder's {FORMAT_MAJOR}.{FORMAT_MINOR}; "
            "upgrade vhma"
        )
    if major < 1:
        raise UnsupportedVersionError(f"file format version {major}.{minor} is not a released version")
    if reserved != 0:
        raise CorruptDataError(f"reserved header field is {reserved:#x}, must be 0")
    chunks: list[Chunk] = []
    pos = HEADER_SIZE
    while True:
        if pos == n:
            return (major, minor), chunks, False
        if n - pos < CHUNK_OVERHEAD:
            raise TruncatedError(f"file is truncated inside a chunk header at offset {pos}")
        raw_type = bytes(data[pos : pos + 4])
        (length,) = struct.unpack_from("<I", data, pos + 4)
        if not raw_type.isalpha() or not raw_type.isascii():
            raise CorruptDataError(f"invalid chunk type {raw_type!r} at offset {pos}")
        kind = raw_type.decode("ascii")
        if length >= MAX_CHUNK_BYTES:
            raise CorruptDataError(f"chunk {kind} at offset {pos} declares an impossible length {length}")
        end = pos + 8 + length
        if end + 4 > n:
            raise TruncatedError(
                f"file is truncated inside chunk {kind} at offset {pos} "
                f"(declares {length} bytes, {max(0, n - pos - 8)} present)"
            )
        payload = bytes(data[pos + 8 : end])
        (crc,) = struct.unpack_from("<I", data, end)
        if verify_crc and (zlib.crc32(payload, zlib.crc32(raw_type)) & 0xFFFFFFFF) != crc:
            raise CorruptDataError(f"CRC mismatch in chunk {kind} at offset {pos}")
        if kind == "IEND":
            if length != 0:
                raise CorruptDataError("IEND chunk must be empty")
            if end + 4 != n:
                raise CorruptDataError(f"{n - end - 4} unexpected trailing bytes after IEND")
            return (major, minor), chunks, True
        chunks.append(Chunk(kind, payload, pos))
        if len(chunks) > MAX_CHUNKS:
            raise CorruptDataError("file holds more chunks than the format allows")
        pos = end + 4


class Reader:
    """Sequential reader of a chunk payload with strict bounds: every read past the end raises."""

    def __init__(self, payload: bytes, name: str) -> None:
        self.data = payload
        self.name = name
        self.pos = 0

    @property
    def remaining(self) -> int:
        return len(self.data) - self.pos

    def take(self, size: int) -> bytes:
        if size < 0 or size > self.remaining:
            raise CorruptDataError(
                f"chunk {self.name}: field of {size} bytes at offset {self.pos} overruns the payload "
                f"({self.remaining} bytes left)"
            )
        out = self.data[self.pos : self.pos + size]
        self.pos += size
        return out

    def unpack(self, fmt: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        return struct.unpack("<" + fmt, self.take(size))

    def u8(self) -> int:
        return self.unpack("B")[0]

    def u16(self) -> int:
        return self.unpack("H")[0]

    def u32(self) -> int:
        return self.unpack("I")[0]

    def u64(self) -> int:
        return self.unpack("Q")[0]

    def f64(self) -> float:
        return self.unpack("d")[0]

    def blob(self) -> bytes:
        """A u32 length followed by that many bytes."""
        return self.take(self.u32())

    def done(self) -> None:
        if self.remaining:
            raise CorruptDataError(f"chunk {self.name} has {self.remaining} unexpected trailing bytes")


def pack_blob(data: bytes) -> bytes:
    """A u32 length followed by ``data``."""
    return struct.pack("<I", len(data)) + data

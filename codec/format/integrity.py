"""Format 1.3 group checks: a CRC-32 of each frame group's decoded integers, seeded by the model.

Chunk CRCs catch damage to the bytes between writing and reading. They cannot catch a decoder that
decodes valid bytes to other integers than the encoder coded (a divergence in an entropy decoder),
nor a chunk damaged and then re-framed with a fresh CRC by a tool. From format 1.3 every ``FGRP``
payload therefore ends with a u32 *group check* (normative text: ``format_spec/vhma-format.md``,
section 9.1)::

    model = CRC-32 of every critical chunk before GIDX (HEAD .. RBAS), in file order, each as its
            type (4 bytes), its length (u32) and its payload
    check = CRC-32, continuing from model, of the group's 8-byte FGRP prefix, then of the values of
            its coefficient block and of its residual block (when present) as decoded, each value
            an int64 little-endian

In a level-ordered file (format 1.4) ``RBAS`` follows ``GIDX``: the group checks cover the
coefficients only, and each group's ``FRES`` chunk ends with a *residual check*, the CRC-32 continuing
from the model check extended over ``RBAS``, of the FRES prefix and its residual values.

CRC-32 is ISO-HDLC (zlib's and PNG's, the chunks' own). A decoder of a 1.3 file compares the check
of every group it decodes and refuses the file on a mismatch.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Sequence

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.container import Reader
from vhma.format.groups import FGRP_PREFIX, FRES_PREFIX
from vhma.format.head import RESIDUALS_NONE, Header
from vhma.format.integers import decode_ints

__all__ = ["CHECK_SIZE", "model_check", "residual_model_check", "group_check", "seal_groups", "seal_residuals",
           "verify_group", "GROUP_CHECK_VERSION"]

#: bytes of the group check at the end of a 1.3 FGRP payload
CHECK_SIZE = 4
#: the first format version whose frame groups end with a check
GROUP_CHECK_VERSION = (1, 3)
#: critical chunks the model check covers (those before GIDX)
_MODEL_CHUNKS = ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "RBAS")


def model_check(chunks: Iterable) -> int:
    """CRC-32 of the critical chunks before ``GIDX``: type, u32 length and payload of each, in order.

    ``chunks`` holds :class:`vhma.format.container.Chunk` objects or ``(type, payload)`` pairs in file
    order (other chunk types are skipped; the check ends at ``GIDX``).
    """
    crc = 0
    for c in chunks:
        kind, payload = (c.type, c.payload) if hasattr(c, "type") else c
        if kind == "GIDX":
            break
        if kind in _MODEL_CHUNKS:
            crc = _chunk_crc(kind, payload, crc)
    return crc & 0xFFFFFFFF


def _chunk_crc(kind: str, payload: bytes, crc: int) -> int:
    crc = zlib.crc32(kind.encode("ascii") + struct.pack("<I", len(payload)), crc)
    return zlib.crc32(payload, crc)


def residual_model_check(model: int, rbas: bytes | None) -> int:
    """The seed of a level-ordered file's residual checks: ``model`` continued over the ``RBAS`` chunk
    (type, u32 length, payload) where the file has one."""
    return model if rbas is None else _chunk_crc("RBAS", rbas, model) & 0xFFFFFFFF


def group_check(model: int, prefix: bytes, blocks: Sequence[np.ndarray]) -> int:
    """The check of one group: CRC-32 from ``model`` over its prefix and its decoded integer blocks."""
    crc = zlib.crc32(prefix, model)
    for values in blocks:
        crc = zlib.crc32(np.ascontiguousarray(values, dtype="<i8").tobytes(), crc)
    return crc & 0xFFFFFFFF


def _group_blocks(payload: bytes, header: Header, rank: int | None, n: int, g: int) -> list[np.ndarray]:
    """The decoded integer blocks of a group payload without its check (for :func:`seal_groups`)."""
    r = Reader(payload, f"FGRP {g}")
    r.take(FGRP_PREFIX)
    residual_mode = payload[5]
    count = n * rank if rank is not None else n * header.n_functions * 3
    coefficients, used = decode_ints(r.data[r.pos:], count, f"FGRP {g} coefficients")
    r.take(used)
    blocks = [coefficients]
    if residual_mode != RESIDUALS_NONE:
        residuals, used = decode_ints(r.data[r.pos:], n * header.n_points * 3, f"FGRP {g} residuals")
        r.take(used)
        blocks.append(residuals)
    r.done()
    return blocks


def seal_groups(critical: Sequence[tuple[str, bytes]], groups: Sequence[bytes]) -> list[bytes]:
    """The ``FGRP`` payloads of a 1.3 file: each of ``groups`` (laid out as in 1.2) with its check.

    ``critical`` holds the chunks ``HEAD`` .. ``RBAS`` in file order as ``(type, payload)``.
    """
    by_type = dict(critical)
    header = Header.unpack(by_type["HEAD"])
    rank = struct.unpack_from("<I", by_type["CBAS"])[0] if by_type.get("CBAS") else None
    model = model_check(critical)
    out = []
    for g, payload in enumerate(groups):
        n = min(header.frames_per_group, header.n_frames - g * header.frames_per_group)
        check = group_check(model, payload[:FGRP_PREFIX], _group_blocks(payload, header, rank, n, g))
        out.append(payload + struct.pack("<I", check))
    return out


def seal_residuals(model_r: int, payloads: Sequence[bytes], header: Header) -> list[bytes]:
    """The ``FRES`` payloads of a level-ordered file: each of ``payloads`` (prefix and residual block)
    with its residual check, seeded by ``model_r`` (:func:`residual_model_check`)."""
    out = []
    for g, payload in enumerate(payloads):
        n = min(header.frames_per_group, header.n_frames - g * header.frames_per_group)
        values, used = decode_ints(payload[FRES_PREFIX:], n * header.n_points * 3, f"FRES {g} residuals")
        if FRES_PREFIX + used != len(payload):
            raise ValueError(f"FRES {g}: {len(payload) - FRES_PREFIX - used} bytes after its residual block")
        out.append(payload + struct.pack("<I", group_check(model_r, payload[:FRES_PREFIX], [values])))
    return out


def verify_group(model: int, prefix: bytes, blocks: Sequence[np.ndarray], stored: bytes, g: int,
                 chunk: str = "FGRP", what: str = "group check") -> None:
    """Refuse a group whose stored check (4 bytes) differs from the check of what was decoded
    (``chunk``, ``what``: ``"FRES"`` and ``"residual check"`` for a level-ordered file's residuals)."""
    (expected,) = struct.unpack("<I", stored)
    actual = group_check(model, prefix, blocks)
    if actual != expected:
        raise CorruptDataError(f"{chunk} {g}: {what} {actual:08x} does not match the stored {expected:08x} "
                               "(the decoded integers or the model chunks differ from what was written)")

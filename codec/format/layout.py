"""The chunk layout of a ``.vhma`` file, known in one place: which critical chunks, in what order,
which are optional, where ancillary chunks go, and how ``GIDX`` points at the ``FGRP`` chunks.

Two layouts: group order (every file without HEAD flags bit 3: each ``FGRP`` holds a group's coefficients and residuals)
and level order (format 1.4, HEAD flags bit 3: every group's coefficients, then ``RBAS``, then every
group's residuals in its ``FRES`` chunk), whose prefixes up to a level's end decode that level."""

from __future__ import annotations

import struct

from vhma.errors import CorruptDataError
from vhma.format.container import BASE_MINOR, CHUNK_OVERHEAD, Chunk, write_container
from vhma.format.geometric_prediction import GEOMETRIC_MINOR
from vhma.format.groups import (
    FGRP_PREFIX,
    GIDX_ENTRY_SIZE,
    fgrp_block_sizes,
    level_gidx_size,
    pack_fgrp_prefix,
    pack_fres_prefix,
    pack_gidx,
    pack_level_gidx,
)
from vhma.format.head import FLAG_LEVEL_ORDER, FLAG_VERSIONS, Header
from vhma.format.integrity import model_check, residual_model_check, seal_groups, seal_residuals
from vhma.format.residual_model import HARMONIC_BIT, HARMONIC_MINOR, coding_of

__all__ = ["CRITICAL_ORDER", "LEVEL_ORDER", "LEVEL_ORDER_MINOR", "OPTIONAL", "check_order", "lay_out"]

#: critical chunks in file order; ``FGRP`` repeats, once per frame group
CRITICAL_ORDER = ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "RBAS", "GIDX", "FGRP")
#: the same in a level-ordered file (format 1.4): ``FGRP`` and ``FRES`` repeat, once per group
LEVEL_ORDER = ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "GIDX", "FGRP", "RBAS", "FRES")
#: the minor version of a level-ordered file (the version that defines its flag)
LEVEL_ORDER_MINOR = FLAG_VERSIONS[FLAG_LEVEL_ORDER][1]
#: critical chunks a file may omit (``FRES`` only in a file without residuals, or a level prefix)
OPTIONAL = frozenset({"CONN", "CBAS", "RBAS"})
_REPEATED = frozenset({"FGRP", "FRES"})


def check_order(critical: list[Chunk], level_ordered: bool = False) -> None:
    """Refuse critical chunks that are unknown, out of order, repeated or missing (``level_ordered``:
    in the order of a format 1.4 level-ordered file). The counts of ``FGRP`` and ``FRES`` are the
    caller's to check against ``GIDX``."""
    kinds = [c.type for c in critical]
    if not kinds or kinds[0] != "HEAD":
        raise CorruptDataError("the first chunk must be HEAD")
    order = LEVEL_ORDER if level_ordered else CRITICAL_ORDER
    rank = {k: i for i, k in enumerate(order)}
    last = -1
    for c in critical:
        if c.type not in rank:
            raise CorruptDataError(f"unknown critical chunk {c.type} at offset {c.offset}"
                                   + (" (FRES belongs to level-ordered files only)" if c.type == "FRES" else ""))
        r = rank[c.type]
        if r < last or (r == last and c.type not in _REPEATED):
            raise CorruptDataError(f"chunk {c.type} at offset {c.offset} is out of order or repeated")
        last = r
    for required in order:
        if required not in OPTIONAL and required not in _REPEATED and required not in kinds:
            raise CorruptDataError(f"required chunk {required} is missing")


def lay_out(critical: dict[str, bytes | None], ancillary: list[tuple[str, bytes]], groups: list[bytes],
            frames_per_group: int, n_frames: int) -> tuple[bytes, list[tuple[str, bytes]]]:
    """The file's bytes and its chunks in order.

    Parameters
    ----------
    critical : dict
        Payloads of ``HEAD`` .. ``RBAS`` by type; None (or absent) for an omitted optional chunk.
    ancillary : list of (type, payload)
        Written after the critical prefix, before ``GIDX``.
    groups : list of bytes
        The ``FGRP`` payloads without their checks (added here, format 1.3), each laid out as in a
        file in group order; ``GIDX`` is computed from their offsets. Where ``HEAD`` sets flags bit 3
        (level order), each is split here into its ``FGRP`` (residual mode 0) and ``FRES`` chunks
        and the file is laid out by level (:func:`_lay_out_levels`, format 1.4).
    """
    if Header.unpack(critical["HEAD"]).level_ordered:
        return _lay_out_levels(critical, ancillary, groups)
    minor = _minor(critical, BASE_MINOR)
    chunks = _present(critical, CRITICAL_ORDER[:-2])
    groups = seal_groups(chunks, groups)  # format 1.3: every group ends with its check
    chunks += ancillary
    # GIDX offsets: absolute file offsets of the FGRP chunks, known once the prefix is laid out
    prefix = write_container(chunks + [("GIDX", b"\0" * (GIDX_ENTRY_SIZE * len(groups)))])
    offset = len(prefix) - CHUNK_OVERHEAD  # minus the IEND chunk write_container appended
    entries = []
    for g, payload in enumerate(groups):
        f0 = g * frames_per_group
        entries.append((f0, min(frames_per_group, n_frames - f0), offset, len(payload)))
        offset += CHUNK_OVERHEAD + len(payload)
    chunks.append(("GIDX", pack_gidx(entries)))
    chunks += [("FGRP", p) for p in groups]
    return write_container(chunks, minor), chunks


def _minor(critical: dict[str, bytes | None], floor: int) -> int:
    """The lowest minor version at or above ``floor`` that defines what the chunks use (format 1.5: an
    ``RBAS`` geometric prediction, coding bit 2; format 1.6: its harmonic weights, coding bit 3)."""
    rbas = critical.get("RBAS")
    coding = 0 if rbas is None else coding_of(rbas)
    if coding & HARMONIC_BIT:
        return max(floor, HARMONIC_MINOR)
    if coding & 4:
        return max(floor, GEOMETRIC_MINOR)
    return floor


def _present(critical: dict[str, bytes | None], kinds: tuple[str, ...]) -> list[tuple[str, bytes]]:
    """``(type, payload)`` of those of ``kinds`` that ``critical`` holds, in order; a required one missing
    is a ValueError."""
    chunks = []
    for kind in kinds:
        payload = critical.get(kind)
        if payload is None:
            if kind not in OPTIONAL:
                raise ValueError(f"chunk {kind} is required")
            continue
        chunks.append((kind, payload))
    return chunks


def _lay_out_levels(critical: dict[str, bytes | None], ancillary: list[tuple[str, bytes]],
                    groups: list[bytes]) -> tuple[bytes, list[tuple[str, bytes]]]:
    """:func:`lay_out` of a level-ordered file (format 1.4): ``HEAD`` .. ``CBAS``, the ancillary
    chunks, ``GIDX`` (level ends, ``FGRP`` and ``FRES`` entries), every ``FGRP`` (its coefficients),
    ``RBAS``, every ``FRES`` (its residuals)."""
    header = Header.unpack(critical["HEAD"])
    rbas = critical.get("RBAS")
    models = _present(critical, LEVEL_ORDER[:LEVEL_ORDER.index("GIDX")])
    cbas = critical.get("CBAS")
    rank = struct.unpack_from("<I", cbas)[0] if cbas else None
    coefficient_parts, residual_parts = [], []
    for g, payload in enumerate(groups):
        n = min(header.frames_per_group, header.n_frames - g * header.frames_per_group)
        count = n * rank if rank is not None else n * header.n_functions * 3
        coefficient_bytes, residual_bytes = fgrp_block_sizes(payload, g, header, count, checked=False)
        end = FGRP_PREFIX + coefficient_bytes
        if end + residual_bytes != len(payload):
            raise ValueError(f"FGRP {g}: {len(payload) - end - residual_bytes} bytes after its blocks")
        coefficient_mode, residual_mode = payload[4], payload[5]
        coefficient_parts.append(pack_fgrp_prefix(g, 0, coefficient_mode) + payload[FGRP_PREFIX:end])
        if header.has_residuals:
            residual_parts.append(pack_fres_prefix(g, residual_mode) + payload[end:])
        elif residual_bytes:
            raise ValueError(f"FGRP {g} holds residuals in a file without them")
    model = model_check(models)
    fgrp = seal_groups(models, coefficient_parts)
    fres = seal_residuals(residual_model_check(model, rbas), residual_parts, header)
    chunks = models + list(ancillary)
    prefix_end = len(write_container(chunks)) - CHUNK_OVERHEAD  # minus the IEND write_container appended
    offset = prefix_end + CHUNK_OVERHEAD + level_gidx_size(header)  # the first FGRP, after GIDX
    group_entries, residual_entries = [], []
    for g, payload in enumerate(fgrp):
        f0 = g * header.frames_per_group
        group_entries.append((f0, min(header.frames_per_group, header.n_frames - f0), offset, len(payload)))
        offset += CHUNK_OVERHEAD + len(payload)
    harmonic_end = offset
    if rbas is not None:
        offset += CHUNK_OVERHEAD + len(rbas)
    model_end = offset
    for (f0, n, _, _), payload in zip(group_entries, fres):
        residual_entries.append((f0, n, offset, len(payload)))
        offset += CHUNK_OVERHEAD + len(payload)
    chunks.append(("GIDX", pack_level_gidx(harmonic_end, model_end, group_entries, residual_entries)))
    chunks += [("FGRP", p) for p in fgrp]
    if rbas is not None:
        chunks.append(("RBAS", rbas))
    chunks += [("FRES", p) for p in fres]
    data = write_container(chunks, _minor(critical, LEVEL_ORDER_MINOR))
    if len(data) != offset + CHUNK_OVERHEAD:
        raise RuntimeError("level-ordered layout: the offsets disagree with the bytes")
    return data, chunks

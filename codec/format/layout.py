"""The chunk layout of a ``.vhma`` file, known in one place: which critical chunks, in what order,
which are optional, where ancillary chunks go, and how ``GIDX`` points at the ``FGRP`` chunks."""

from __future__ import annotations

from vhma.errors import CorruptDataError
from vhma.format.container import CHUNK_OVERHEAD, Chunk, write_container
from vhma.format.groups import GIDX_ENTRY_SIZE, pack_gidx
from vhma.format.integrity import seal_groups

__all__ = ["CRITICAL_ORDER", "OPTIONAL", "check_order", "lay_out"]

#: critical chunks in file order; ``FGRP`` repeats, once per frame group
CRITICAL_ORDER = ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "RBAS", "GIDX", "FGRP")
#: critical chunks a file may omit
OPTIONAL = frozenset({"CONN", "CBAS", "RBAS"})


def check_order(critical: list[Chunk]) -> None:
    """Refuse critical chunks that are unknown, out of order, repeated or missing."""
    kinds = [c.type for c in critical]
    if not kinds or kinds[0] != "HEAD":
        raise CorruptDataError("the first chunk must be HEAD")
    rank = {k: i for i, k in enumerate(CRITICAL_ORDER)}
    last = -1
    for c in critical:
        if c.type not in rank:
            raise CorruptDataError(f"unknown critical chunk {c.type} at offset {c.offset}")
        r = rank[c.type]
        if r < last or (r == last and c.type != "FGRP"):
            raise CorruptDataError(f"chunk {c.type} at offset {c.offset} is out of order or repeated")
        last = r
    for required in CRITICAL_ORDER:
        if required not in OPTIONAL and required != "FGRP" and required not in kinds:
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
        The ``FGRP`` payloads without their checks (added here, format 1.3); ``GIDX`` is computed
        from their offsets.
    """
    chunks: list[tuple[str, bytes]] = []
    for kind in CRITICAL_ORDER[:-2]:
        payload = critical.get(kind)
        if payload is None:
            if kind not in OPTIONAL:
                raise ValueError(f"chunk {kind} is required")
            continue
        chunks.append((kind, payload))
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
    return write_container(chunks), chunks

"""Rewriting a ``.vhma`` file in the other chunk layout without re-encoding (as ``ffmpeg -c copy``).

A file in group order (no HEAD flags bit 3: each ``FGRP`` holds a group's coefficients and residuals)
becomes level-ordered (format 1.4: every group's coefficients, then ``RBAS``, then every group's
residuals in ``FRES`` chunks, so that a prefix decodes the coarser levels), or back. The coded blocks
are moved, not re-coded: the frames decode to the same values. Every group is decoded first (its
integers and checks, no basis), so a damaged file is refused instead of being re-sealed; the checks of
the output are computed afresh (:func:`vhma.format.layout.lay_out`). A file of format 1.0-1.2 written
in group order comes out as 1.3, with group checks. The level order cannot hold a residual model's
harmonic weights (format 1.6, spec section 7.2): laid out by level, a file loses them (its model and
full levels unchanged, its harmonic level that of the rest pose).
"""

from __future__ import annotations

import struct
from os import PathLike
from pathlib import Path

from vhma.decode import VhmaFile
from vhma.errors import InvalidInputError
from vhma.format.groups import FGRP_PREFIX, FRES_PREFIX, pack_fgrp_prefix
from vhma.format.head import FLAG_LEVEL_ORDER, Header
from vhma.format.integrity import CHECK_SIZE, GROUP_CHECK_VERSION
from vhma.format.layout import CRITICAL_ORDER, lay_out
from vhma.format.residual_model import HARMONIC_BIT, ResidualModel, coding_of
from vhma.io.atomic import atomic_write

__all__ = ["remux", "remux_file"]

#: the critical chunks before the groups in group order, whose payloads move unchanged (HEAD apart)
_MODEL_CHUNKS = CRITICAL_ORDER[:CRITICAL_ORDER.index("GIDX")]


def remux(data: bytes, level_order: bool, name: str = "<bytes>") -> bytes:
    """The bytes of ``data`` laid out by level (``level_order``) or by group.

    Parameters
    ----------
    data : bytes
        A whole ``.vhma`` file (not a level prefix).
    level_order : bool
        True: the level-ordered layout of format 1.4; False: group order (format 1.3).
    name : str
        The file's name, for messages.

    Returns
    -------
    bytes
        The file in the asked layout (the same bytes where ``data`` is already in it and of format 1.3
        or later, as the encoder writes it).

    Raises
    ------
    CorruptDataError, TruncatedError
        ``data`` is not a valid file (every group's integers and checks are decoded first).
    InvalidInputError
        ``data`` is a level prefix: it lacks the finer levels.
    """
    f = VhmaFile(data, name=name, deep=False)
    if f.held_level != "full":
        raise InvalidInputError(f"{name} is a level prefix (it holds the {f.held_level} level): only a whole "
                                "file can be remuxed")
    f.check_groups()  # every block decodes and every check matches, or the file is refused
    critical: dict[str, bytes | None] = {c.type: c.payload for c in f.chunks if c.type in _MODEL_CHUNKS}
    header = Header.unpack(critical["HEAD"])
    header.flags = (header.flags | FLAG_LEVEL_ORDER) if level_order else (header.flags & ~FLAG_LEVEL_ORDER)
    critical["HEAD"] = header.pack()
    rbas = critical.get("RBAS")
    if level_order and rbas is not None and coding_of(rbas) & HARMONIC_BIT:
        # the level order's harmonic level ends before RBAS (spec section 7.2): no harmonic weights
        critical["RBAS"] = ResidualModel.without_harmonic(rbas, f._residual_model.harmonic_start)
    ancillary = [(c.type, c.payload) for c in f.chunks if c.ancillary]
    groups = [c.payload[:-CHECK_SIZE] if f.version >= GROUP_CHECK_VERSION else c.payload
              for c in f.chunks if c.type == "FGRP"]
    residuals = [c.payload[:-CHECK_SIZE] for c in f.chunks if c.type == "FRES"]
    if residuals:  # level order: each group's residuals back behind its coefficients, with their mode
        groups = [pack_fgrp_prefix(g, r[4], p[4]) + p[FGRP_PREFIX:] + r[FRES_PREFIX:]
                  for g, (p, r) in enumerate(zip(groups, residuals, strict=True))]
    return lay_out(critical, ancillary, groups, f.header.frames_per_group, f.header.n_frames)[0]


def remux_file(source: str | PathLike, output: str | PathLike, level_order: bool) -> tuple[int, tuple[int, int]]:
    """Write ``source`` remuxed (:func:`remux`) to ``output``, atomically; returns the bytes written and
    the format version ``(major, minor)`` they state."""
    source = Path(source)
    out = remux(source.read_bytes(), level_order, source.name)
    with atomic_write(Path(output)) as fh:
        fh.write(out)
    return len(out), struct.unpack_from("<HH", out, 8)

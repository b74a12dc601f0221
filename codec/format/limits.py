"""Decoder limits: the sizes a file may declare, the work its payload can justify, and the caller's.

Every check here runs before the allocation or evaluation it guards. Three kinds of limit:

* the format's own (``MAX_*`` below, normative: ``format_spec/vhma-format.md`` section 3);
* the work a file's *payload* can justify (:func:`check_work`, :func:`check_low_rank_work`): a floor
  plus a constant per byte of the file's critical chunks. Ancillary chunks (``meta``, ``prov``, or
  any unknown one, which a decoder skips) never count: padding a file buys no work;
* the caller's (:class:`Limits`): points, frames, basis terms and memory a decoder is willing to
  spend on one file, with safe defaults that any file of the corpus meets, raised through
  ``vhma.open(..., limits=...)``, the ``VHMA_MAX_*`` environment settings or the CLI's flags (as
  zstd's window limit and libpng's user limits are).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Protocol

from vhma.errors import CorruptDataError

__all__ = ["Limits", "check_work", "check_low_rank_work", "basis_work_allowed", "critical_size", "MAX_FRAMES",
           "MAX_POINTS", "MAX_FRAMES_PER_GROUP", "MAX_CAGE_VERTICES", "MAX_CAGE_FACES", "MAX_MAGNITUDE", "MAX_INTEGER",
           "BASIS_WORK_FLOOR", "BASIS_WORK_PER_BYTE", "GROUP_VALUES_FLOOR", "GROUP_VALUES_PER_BYTE"]

# Sanity limits a decoder enforces before allocating anything.
MAX_FRAMES = 1 << 24
MAX_POINTS = 1 << 26
MAX_FRAMES_PER_GROUP = 1 << 12
MAX_CAGE_VERTICES = 1 << 17
MAX_CAGE_FACES = 200_000
#: coordinates, steps, lengths and rates beyond this magnitude (or positive ones below its inverse) are
#: refused: products and squares of them must stay finite in float64
MAX_MAGNITUDE = 1e30
#: every stored integer and every running sum of them (coefficients, residuals, model values) must be
#: below this in magnitude: float64 holds them exactly, and no int64 sum of them wraps
MAX_INTEGER = 1 << 52
#: basis evaluation (points x functions) a file may demand: a floor plus this much per byte of its
#: critical chunks. A real file pays for its points (REFS, CONN) and for its functions (CAGE, QPAR),
#: so legitimate files stay several times below this constant; padding with ancillary chunks buys
#: nothing.
BASIS_WORK_FLOOR = 1 << 20
BASIS_WORK_PER_BYTE = 1024
#: integers one frame group may decode to ((points + functions) x 3 per frame): a floor plus this many
#: per byte of the critical chunks (real files use a small fraction of it; a static animation codes
#: nearly free)
GROUP_VALUES_FLOOR = 1 << 20
GROUP_VALUES_PER_BYTE = 4096
#: bytes of memory per decoded float64 value the decoder holds for the basis and one frame group
#: (the matrix or group itself, plus the temporaries of one GEMM)
_BYTES_PER_TERM = 8
_BYTES_PER_GROUP_VALUE = 32


class Counts(Protocol):
    """The counts of a ``HEAD`` chunk that the work limits read."""

    n_frames: int
    n_points: int
    frames_per_group: int

    @property
    def n_functions(self) -> int: ...


@dataclass(frozen=True)
class Limits:
    """What a decoder is willing to spend on one file (every field a count or bytes; None: no limit).

    The defaults are safe for untrusted input and admit every file of the corpus. Each can be set by
    the environment (``VHMA_MAX_POINTS``, ``VHMA_MAX_FRAMES``, ``VHMA_MAX_BASIS_TERMS``,
    ``VHMA_MAX_MEMORY``: an integer, ``0`` or ``none`` for no limit) or passed to ``vhma.open``.

    Attributes
    ----------
    max_points : int or None
        Most points a file may declare (default 2^22).
    max_frames : int or None
        Most frames a file may declare (default 2^20).
    max_basis_terms : int or None
        Most ``points x functions`` terms of the basis matrix (default 2^27: 134 million).
    max_memory : int or None
        Most bytes the basis matrix and one decoded frame group may take together (default 2 GiB).
    """

    max_points: int | None = 1 << 22
    max_frames: int | None = 1 << 20
    max_basis_terms: int | None = 1 << 27
    max_memory: int | None = 2 << 30

    _ENV = {"max_points": "VHMA_MAX_POINTS", "max_frames": "VHMA_MAX_FRAMES",
            "max_basis_terms": "VHMA_MAX_BASIS_TERMS", "max_memory": "VHMA_MAX_MEMORY"}

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Limits:
        """The defaults, overridden by the ``VHMA_MAX_*`` settings present in ``environ``.

        Raises
        ------
        ValueError
            A setting that is not a non-negative integer (or ``none``).
        """
        environ = os.environ if environ is None else environ
        values = {}
        for name, var in cls._ENV.items():
            raw = environ.get(var)
            if raw is not None and raw.strip() != "":
                values[name] = _parse_limit(raw, var)
        return cls(**values)

    def updated(self, **changes: int | None) -> Limits:
        """These limits with the given fields replaced (unknown names raise TypeError)."""
        known = {f.name for f in fields(self)}
        unknown = set(changes) - known
        if unknown:
            raise TypeError(f"unknown limit(s): {', '.join(sorted(unknown))}")
        for name, value in changes.items():
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise ValueError(f"limit {name} must be a non-negative integer or None, got {value!r}")
        return replace(self, **{k: (None if v == 0 else v) for k, v in changes.items()})

    def check(self, header: Counts) -> None:
        """Refuse a file whose declared counts exceed these limits (before anything is decoded).

        Raises
        ------
        CorruptDataError
            Naming the limit and the setting that raises it.
        """
        m, a, F = header.n_points, header.n_functions, header.n_frames
        n = min(header.frames_per_group, F)
        terms = m * a
        memory = _BYTES_PER_TERM * terms + _BYTES_PER_GROUP_VALUE * 3 * n * (m + a)
        for value, limit, what, var in (
                (m, self.max_points, f"{m} points", "VHMA_MAX_POINTS"),
                (F, self.max_frames, f"{F} frames", "VHMA_MAX_FRAMES"),
                (terms, self.max_basis_terms, f"a basis of {terms:.3g} terms", "VHMA_MAX_BASIS_TERMS"),
                (memory, self.max_memory, f"about {memory / 2**20:.0f} MiB to decode", "VHMA_MAX_MEMORY")):
            if limit is not None and value > limit:
                raise CorruptDataError(f"HEAD: the file needs {what}, beyond this decoder's limit of {limit} "
                                       f"(raise it with {var} or the limits argument)")


def _parse_limit(raw: str, var: str) -> int | None:
    text = raw.strip().lower()
    if text in ("none", "0"):
        return None
    try:
        value = int(text, 0)
    except ValueError:
        raise ValueError(f"{var}={raw!r} is not an integer") from None
    if value < 0:
        raise ValueError(f"{var}={raw!r} must not be negative")
    return value


def critical_size(chunks: Iterable) -> int:
    """Bytes the work limits count: the 16-byte file header, the ``IEND`` chunk and every critical
    chunk with its 12 bytes of framing; ancillary chunks (lowercase type) are left out.

    ``chunks`` holds :class:`vhma.format.container.Chunk` objects or ``(type, payload)`` pairs.
    """
    total = 16 + 12
    for c in chunks:
        kind, payload = (c.type, c.payload) if hasattr(c, "type") else c
        if kind[0].isupper() and kind != "IEND":
            total += 12 + len(payload)
    return total


def basis_work_allowed(payload_size: int) -> int:
    """The basis evaluation (points x functions) ``payload_size`` bytes of critical chunks justify
    (spec section 3): :data:`BASIS_WORK_FLOOR` plus :data:`BASIS_WORK_PER_BYTE` per byte."""
    return BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * payload_size


def check_work(header: Counts, payload_size: int) -> None:
    """Refuse a file whose basis evaluation or frame-group decoding exceeds what its payload justifies.

    ``payload_size`` is :func:`critical_size` of the file's chunks (ancillary bytes excluded).

    Raises
    ------
    CorruptDataError
        When ``points x functions`` exceeds ``BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * payload_size``, or
        the largest group's ``frames x (points + functions) x 3`` exceeds the group limit.
    """
    m, a = header.n_points, header.n_functions
    work = m * a
    allowed = basis_work_allowed(payload_size)
    if work > allowed:
        raise CorruptDataError(
            f"HEAD: evaluating {a} basis functions at {m} points ({work:.3g} terms) is more work than "
            f"{payload_size} bytes of critical chunks can justify (at most {allowed:.3g})")
    n = min(header.frames_per_group, header.n_frames)
    values = 3 * n * (m + a)
    allowed = GROUP_VALUES_FLOOR + GROUP_VALUES_PER_BYTE * payload_size
    if values > allowed:
        raise CorruptDataError(
            f"HEAD: a frame group of {n} frames x {m} points decodes to {values:.3g} values, more than "
            f"{payload_size} bytes of critical chunks can justify (at most {allowed:.3g})")


def check_low_rank_work(header: Counts, rank: int, payload_size: int, chunk: str = "CBAS") -> None:
    """Refuse a low-rank model (``CBAS`` or ``RBAS``) whose ``rank x (points + functions) x 3`` values
    exceed the group limit of :func:`check_work` (the decoder holds every component in positions).
    """
    values = 3 * rank * (header.n_points + header.n_functions)
    allowed = GROUP_VALUES_FLOOR + GROUP_VALUES_PER_BYTE * payload_size
    if values > allowed:
        raise CorruptDataError(
            f"{chunk}: a rank-{rank} model over {header.n_points} points needs {values:.3g} values, more than "
            f"{payload_size} bytes of critical chunks can justify (at most {allowed:.3g})")

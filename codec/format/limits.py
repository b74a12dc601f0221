"""Decoder limits: the sizes a file may declare, and the work a file's size can justify.

Every check here runs before the allocation or evaluation it guards.
"""

from __future__ import annotations

from typing import Protocol

from vhma.errors import CorruptDataError

# Sanity limits a decoder enforces before allocating anything.
MAX_FRAMES = 1 << 24
MAX_POINTS = 1 << 26
MAX_FRAMES_PER_GROUP = 1 << 12
MAX_CAGE_VERTICES = 1 << 17
MAX_CAGE_FACES = 200_000
#: coordinates, steps, lengths and rates beyond this magnitude (or positive ones below its inverse) are
#: refused: products and squares of them must stay finite in float64
MAX_MAGNITUDE = 1e30
#: basis evaluation (points x functions, about 0.4 us each) a file may demand: a floor plus this much per
#: byte of the file. A real file pays at least a byte per point (REFS) and per function (QPAR), so its
#: ratio is at most min(points, functions); 4096 admits any cage up to ~2700 faces at any point count.
BASIS_WORK_FLOOR = 1 << 20
BASIS_WORK_PER_BYTE = 4096
#: integers one frame group may decode to ((points + functions) x 3 per frame): a floor plus this many
#: per byte of the file (a real file pays a byte per point in REFS; 3 values x frames per group per point)
GROUP_VALUES_FLOOR = 1 << 20
GROUP_VALUES_PER_BYTE = 4096


class Counts(Protocol):
    """The counts of a ``HEAD`` chunk that the work limits read."""

    n_frames: int
    n_points: int
    frames_per_group: int

    @property
    def n_functions(self) -> int: ...


def check_work(header: Counts, file_size: int) -> None:
    """Refuse a file whose basis evaluation or frame-group decoding exceeds what its size justifies.

    Raises
    ------
    CorruptDataError
        When ``points x functions`` exceeds ``BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * file_size``, or
        the largest group's ``frames x (points + functions) x 3`` exceeds the group limit.
    """
    m, a = header.n_points, header.n_functions
    work = m * a
    allowed = BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * file_size
    if work > allowed:
        raise CorruptDataError(
            f"HEAD: evaluating {a} basis functions at {m} points ({work:.3g} terms) is more work than a "
            f"{file_size}-byte file can justify (at most {allowed:.3g})")
    n = min(header.frames_per_group, header.n_frames)
    values = 3 * n * (m + a)
    allowed = GROUP_VALUES_FLOOR + GROUP_VALUES_PER_BYTE * file_size
    if values > allowed:
        raise CorruptDataError(
            f"HEAD: a frame group of {n} frames x {m} points decodes to {values:.3g} values, more than a "
            f"{file_size}-byte file can justify (at most {allowed:.3g})")


def check_low_rank_work(header: Counts, rank: int, file_size: int, chunk: str = "CBAS") -> None:
    """Refuse a low-rank model (``CBAS`` or ``RBAS``) whose ``rank x (points + functions) x 3`` values
    exceed the group limit of :func:`check_work` (the decoder holds every component in positions).
    """
    values = 3 * rank * (header.n_points + header.n_functions)
    allowed = GROUP_VALUES_FLOOR + GROUP_VALUES_PER_BYTE * file_size
    if values > allowed:
        raise CorruptDataError(
            f"{chunk}: a rank-{rank} model over {header.n_points} points needs {values:.3g} values, more than a "
            f"{file_size}-byte file can justify (at most {allowed:.3g})")

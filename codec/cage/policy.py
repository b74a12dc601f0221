"""Which cage a shape gets when the user gives none: one policy for encoding and transfer.

:func:`vhma.make_cage` first; where it fails or can only offer its padded bounding box (a valid cage
but a poor one: it couples parts that lie near each other), the voxel cage of
:func:`vhma.cage.voxel.voxel_cage`. The choice is returned as a value, never signalled by a warning.
"""

from __future__ import annotations

from dataclasses import dataclass

from vhma.cage.cage import Cage
from vhma.cage.generate import CageReport, make_cage_with_report
from vhma.cage.voxel import voxel_cage
from vhma.errors import VhmaError

__all__ = ["CageChoice", "choose_cage"]


@dataclass
class CageChoice:
    """The cage chosen for a shape and how it was made."""

    cage: Cage
    #: ``"make_cage"`` or ``"voxel"`` (make_cage failed or offered only its bounding box)
    generator: str
    #: make_cage's report, None where it raised
    report: CageReport | None
    #: why make_cage's cage was not used (empty when it was)
    reason: str = ""


def choose_cage(shape, max_faces: int = 500, **cage_options) -> CageChoice:
    """A cage for ``shape`` (a :class:`vhma.Sequence`: its reference, with its connectivity).

    Parameters
    ----------
    shape : Sequence
        The shape; its reference points are enclosed.
    max_faces : int, default 500
        Face budget of either generator.
    **cage_options
        Passed to :func:`vhma.cage.generate.make_cage_with_report` (``resolution=`` ...).
    """
    try:
        cage, report = make_cage_with_report(shape, max_faces=max_faces, **cage_options)
    except VhmaError as exc:
        cage, report, reason = None, None, f"make_cage failed: {exc}"
    else:
        reason = "make_cage could only offer its padded bounding box" if report.bounding_box else ""
    if cage is not None and not reason:
        return CageChoice(cage, "make_cage", report)
    faces = getattr(shape, "faces", None)
    return CageChoice(voxel_cage(shape.reference, faces, max_faces=max_faces), "voxel", report, reason)

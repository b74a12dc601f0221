"""The ``HEAD`` chunk: counts, rates, steps and flags (spec section "HEAD").

Shared by the encoder and the decoder so the two cannot disagree on a byte. The normative
description is ``format_spec/vhma-format.md``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from vhma.errors import CorruptDataError
from vhma.format.limits import (
    MAX_CAGE_FACES,
    MAX_CAGE_VERTICES,
    MAX_FRAMES,
    MAX_FRAMES_PER_GROUP,
    MAX_MAGNITUDE,
    MAX_POINTS,
)

FLAG_RESIDUALS = 1 << 0
FLAG_EXTERNAL_REFERENCE = 1 << 1
#: residuals are points of the body-centred cubic lattice (cell = residual step), not the cube lattice
FLAG_BCC_RESIDUALS = 1 << 2
#: format 1.4: the file is level-ordered (every group's coefficients, then RBAS, then every group's
#: residuals in FRES chunks), so its prefixes up to a level's end decode that level
FLAG_LEVEL_ORDER = 1 << 3
KNOWN_FLAGS = FLAG_RESIDUALS | FLAG_EXTERNAL_REFERENCE | FLAG_BCC_RESIDUALS | FLAG_LEVEL_ORDER
#: the first format version that defines each flag beyond those of format 1.0
FLAG_VERSIONS = {FLAG_LEVEL_ORDER: (1, 4)}

#: covering radius of the residual lattices per unit step: rounding to the cube lattice moves a point
#: by at most sqrt(3)/2 steps, to the body-centred cubic lattice by at most sqrt(5)/4 cells
CUBE_RADIUS = math.sqrt(3.0) / 2.0
BCC_RADIUS = math.sqrt(5.0) / 4.0
#: relative slack of the step check (the encoder's float64 rounding of the step)
STEP_TOLERANCE = 1e-12


def header_flags(residuals: bool, bcc: bool, external_reference: bool, level_ordered: bool) -> int:
    """The ``HEAD`` flags of a file: residuals present (and on the body-centred cubic lattice), an
    external reference, level order (format 1.4)."""
    return ((FLAG_RESIDUALS | (FLAG_BCC_RESIDUALS if bcc else 0) if residuals else 0)
            | (FLAG_EXTERNAL_REFERENCE if external_reference else 0) | (FLAG_LEVEL_ORDER if level_ordered else 0))


def peek_flags(payload: bytes) -> int | None:
    """The flags field of a ``HEAD`` payload, or None where it is too short to hold one (nothing else
    is checked: for deciding how to read the rest before :meth:`Header.unpack`)."""
    offset = _HEAD.size - 8  # flags and reserved are its last two u32
    return struct.unpack_from("<I", payload, offset)[0] if len(payload) >= offset + 4 else None


def lattice_radius(flags: int) -> float:
    """Covering radius per unit residual step of the lattice that ``flags`` select."""
    return BCC_RADIUS if flags & FLAG_BCC_RESIDUALS else CUBE_RADIUS


_HEAD = struct.Struct("<6I5d2I")
HEAD_SIZE = _HEAD.size

RESIDUALS_NONE, RESIDUALS_ABSOLUTE, RESIDUALS_DELTA = 0, 1, 2
COEFFICIENTS_DIRECT, COEFFICIENTS_LOW_RANK = 0, 1


@dataclass
class Header:
    """Decoded ``HEAD`` chunk."""

    n_frames: int
    n_points: int
    frames_per_group: int
    n_groups: int
    n_cage_vertices: int
    n_cage_faces: int
    fps: float
    max_error: float
    residual_step: float
    coefficient_step: float
    diagonal: float
    flags: int

    @property
    def has_residuals(self) -> bool:
        return bool(self.flags & FLAG_RESIDUALS)

    @property
    def level_ordered(self) -> bool:
        """Format 1.4 level order (flags bit 3): coefficients, then ``RBAS``, then residuals."""
        return bool(self.flags & FLAG_LEVEL_ORDER)

    def check_version(self, version: tuple[int, int]) -> None:
        """Refuse flag bits that the file's format version does not define."""
        for flag, since in FLAG_VERSIONS.items():
            if self.flags & flag and tuple(version) < since:
                raise CorruptDataError(f"HEAD: flags bit {flag.bit_length() - 1} (defined from format "
                                       f"{since[0]}.{since[1]}) in a format {version[0]}.{version[1]} file")

    @property
    def n_functions(self) -> int:
        return self.n_cage_vertices + self.n_cage_faces

    def pack(self) -> bytes:
        return _HEAD.pack(
            self.n_frames, self.n_points, self.frames_per_group, self.n_groups, self.n_cage_vertices,
            self.n_cage_faces, self.fps, self.max_error, self.residual_step, self.coefficient_step,
            self.diagonal, self.flags, 0,
        )

    @classmethod
    def unpack(cls, payload: bytes) -> Header:
        if len(payload) != HEAD_SIZE:
            raise CorruptDataError(f"HEAD chunk has {len(payload)} bytes, expected {HEAD_SIZE}")
        (F, m, G, ng, nv, nf, fps, max_error, rstep, cstep, diag, flags, reserved) = _HEAD.unpack(payload)
        if reserved != 0:
            raise CorruptDataError("HEAD: reserved field must be 0")
        if flags & ~KNOWN_FLAGS:
            raise CorruptDataError(f"HEAD: unknown flag bits {flags & ~KNOWN_FLAGS:#x}")
        if not 1 <= F <= MAX_FRAMES:
            raise CorruptDataError(f"HEAD: frame count {F} outside 1..{MAX_FRAMES}")
        if not 1 <= m <= MAX_POINTS:
            raise CorruptDataError(f"HEAD: point count {m} outside 1..{MAX_POINTS}")
        if not 1 <= G <= MAX_FRAMES_PER_GROUP:
            raise CorruptDataError(f"HEAD: frames per group {G} outside 1..{MAX_FRAMES_PER_GROUP}")
        if ng != -(-F // G):
            raise CorruptDataError(f"HEAD: {ng} groups cannot hold {F} frames of {G} per group")
        if not 4 <= nv <= MAX_CAGE_VERTICES or not 4 <= nf <= MAX_CAGE_FACES:
            raise CorruptDataError(f"HEAD: cage size {nv} vertices / {nf} faces is impossible")
        for name, value in (("fps", fps), ("coefficient step", cstep), ("diagonal", diag)):
            if not (math.isfinite(value) and 1 / MAX_MAGNITUDE <= value <= MAX_MAGNITUDE):
                raise CorruptDataError(f"HEAD: {name} must be a positive number within "
                                       f"{1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}, got {value}")
        has_res = bool(flags & FLAG_RESIDUALS)
        for name, value in (("max error", max_error), ("residual step", rstep)):
            if not math.isfinite(value) or value < 0 or (value > 0) != has_res:
                raise CorruptDataError(f"HEAD: {name} {value} is inconsistent with the residual flag")
            if value and not 1 / MAX_MAGNITUDE <= value <= MAX_MAGNITUDE:
                raise CorruptDataError(f"HEAD: {name} {value} is outside {1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}")
        if has_res and rstep * lattice_radius(flags) > max_error * (1 + STEP_TOLERANCE):
            lattice = "body-centred cubic" if flags & FLAG_BCC_RESIDUALS else "cube"
            raise CorruptDataError(f"HEAD: residual step {rstep!r} on the {lattice} lattice cannot keep the stated "
                                   f"bound {max_error!r} (covering radius {rstep * lattice_radius(flags)!r})")
        return cls(F, m, G, ng, nv, nf, fps, max_error, rstep, cstep, diag, flags)

"""Animation sequences in memory.

A :class:`Sequence` is a reference shape and ``F`` keyframes of the same ``m`` points, with optional
connectivity: triangles, tetrahedra, general polygons, and a component layout. Reading and writing
files is :mod:`vhma.io.registry`'s job.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from vhma.errors import InvalidInputError

__all__ = ["Sequence"]


@dataclass
class Sequence:
    """A deforming shape: ``frames`` (F, m, 3) of the points of ``reference`` (m, 3).

    Attributes
    ----------
    frames : ndarray, shape (F, m, 3)
        Keyframe positions (float64).
    reference : ndarray, shape (m, 3), optional
        Rest pose; the first frame when not given.
    faces : ndarray, shape (k, 3), optional
        Triangles (vertex indices).
    tets : ndarray, shape (k, 4), optional
        Tetrahedra.
    polygons : tuple of ndarray, optional
        General polygons as ``(indices, offsets)``: polygon ``i`` is
        ``indices[offsets[i]:offsets[i + 1]]``.
    components : ndarray, optional
        Point offsets of components (``c + 1`` increasing values from 0 to m).
    fps : float
        Frames per second.
    metadata : dict
        Free-form string metadata carried through (source names, component names).
    """

    frames: np.ndarray
    reference: np.ndarray | None = None
    faces: np.ndarray | None = None
    tets: np.ndarray | None = None
    polygons: tuple[np.ndarray, np.ndarray] | None = None
    components: np.ndarray | None = None
    fps: float = 30.0
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            frames = np.asarray(self.frames, dtype=np.float64)
        except (ValueError, TypeError):
            raise InvalidInputError(_describe_bad_frames(self.frames)) from None
        if frames.size == 0:
            raise InvalidInputError(f"empty sequence: frames of shape {frames.shape} hold no points")
        if frames.ndim == 2 and frames.shape[-1] == 3:
            frames = frames[None]
        if frames.ndim != 3 or frames.shape[2] != 3:
            raise InvalidInputError(f"frames must have shape (F, m, 3), got {frames.shape}")
        if frames.shape[0] == 0 or frames.shape[1] == 0:
            raise InvalidInputError(f"empty sequence: {frames.shape[0]} frames of {frames.shape[1]} points")
        self.frames = frames
        m = frames.shape[1]
        if self.reference is None:
            self.reference = frames[0].copy()
        else:
            ref = np.asarray(self.reference, dtype=np.float64)
            if ref.shape != (m, 3):
                raise InvalidInputError(f"reference has shape {ref.shape}; the frames have {m} points")
            self.reference = ref
        self.faces = _index_array(self.faces, 3, m, "faces")
        self.tets = _index_array(self.tets, 4, m, "tets")
        if self.polygons is not None:
            idx, off = (np.asarray(x, dtype=np.int64) for x in self.polygons)
            if off.ndim != 1 or off.size < 1 or off[0] != 0 or off[-1] != idx.size or np.any(np.diff(off) < 1):
                raise InvalidInputError("polygon offsets must rise from 0 to the number of indices")
            if idx.size and (idx.min() < 0 or idx.max() >= m):
                raise InvalidInputError(f"polygons index points outside 0..{m - 1}")
            self.polygons = (idx, off)
        if self.components is not None:
            comp = np.asarray(self.components, dtype=np.int64)
            if comp.ndim != 1 or comp.size < 2 or comp[0] != 0 or comp[-1] != m or np.any(np.diff(comp) < 0):
                raise InvalidInputError("component offsets must rise from 0 to the number of points")
            self.components = comp
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0:
            raise InvalidInputError(f"fps must be a positive number, got {self.fps}")
        self.fps = fps

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.frames.shape[1])

    def validate_finite(self) -> None:
        """Refuse NaN or infinite coordinates, naming the first frame and point."""
        for name, arr in (("reference", self.reference[None]), ("frames", self.frames)):
            bad = ~np.isfinite(arr).all(axis=2)
            if bad.any():
                f, p = (int(v[0]) for v in np.nonzero(bad))
                where = f"point {p}" if name == "reference" else f"frame {f}, point {p}"
                raise InvalidInputError(f"non-finite coordinate in {name} at {where}")

    def replace(self, **changes) -> Sequence:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)


def _describe_bad_frames(frames) -> str:
    """Why a list of frames does not stack into (F, m, 3): the first frame whose shape differs, or bad values."""
    try:
        items = list(frames)
    except TypeError:
        return f"frames must be an array of shape (F, m, 3), got {type(frames).__name__}"
    shapes = []
    for i, item in enumerate(items):
        try:
            shapes.append(np.asarray(item, dtype=np.float64).shape)
        except (ValueError, TypeError):
            return f"frame {i} holds values that are not numbers (or rows of different lengths)"
        if shapes[i] != shapes[0]:
            if len(shapes[i]) == 2 and len(shapes[0]) == 2:
                return (f"frame {i} has {shapes[i][0]} points; frame 0 has {shapes[0][0]} "
                        "(every frame needs the same points)")
            return f"frame {i} has shape {shapes[i]}; frame 0 has shape {shapes[0]}"
    return "frames do not form an array of shape (F, m, 3)"


def _index_array(arr, width: int, m: int, name: str):
    if arr is None:
        return None
    a = np.asarray(arr)
    if a.size == 0:
        return None
    if a.ndim != 2 or a.shape[1] != width:
        raise InvalidInputError(f"{name} must have shape (k, {width}), got {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        if not np.all(np.mod(a, 1) == 0):
            raise InvalidInputError(f"{name} must hold integer indices")
    a = a.astype(np.int64)
    if a.min() < 0 or a.max() >= m:
        bad = int(np.flatnonzero((a < 0).any(1) | (a >= m).any(1))[0])
        raise InvalidInputError(f"{name} row {bad} indexes a point outside 0..{m - 1}: {a[bad].tolist()}")
    return a


# ---- format registry ------------------------------------------------------------------------------

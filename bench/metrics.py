"""Distortion and rate metrics shared by every benchmark.

All errors are measured per point (Euclidean distance between a decoded point and its original) and
reported relative to the bounding-box diagonal of the whole sequence (every frame together), so
sequences at different scales compare directly. Definitions follow ``docs/design.md``:

* max and RMS per-point error, as % of the bbox diagonal;
* KG error ``100 ||A - A'||_F / ||A - E(A)||_F`` (Karni and Gotsman), where ``E(A)`` replaces each
  frame's points by that frame's mean;
* bpvf, bits per vertex per frame: ``8 * bytes / (points * frames)``, counting every byte a decoder needs.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from vhma.geometry import bounding_box_diagonal

__all__ = [
    "Distortion",
    "bbox_diagonal",
    "point_errors",
    "kg_error",
    "bpvf",
    "distortion",
]


def _frames(a) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"frames must have shape (F, m, 3), got {arr.shape}")
    return arr


def bbox_diagonal(frames) -> float:
    """Length of the diagonal of the axis-aligned box holding every point of every frame.

    Parameters
    ----------
    frames : array_like, shape (F, m, 3) or (m, 3)

    Returns
    -------
    float
    """
    return bounding_box_diagonal(_frames(frames))


def point_errors(original, decoded) -> np.ndarray:
    """Euclidean distance of every decoded point to its original, shape (F, m)."""
    a, b = _frames(original), _frames(decoded)
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch: original {a.shape}, decoded {b.shape}")
    return np.linalg.norm(a - b, axis=-1)


def kg_error(original, decoded) -> float:
    """Karni-Gotsman error ``100 ||A - A'||_F / ||A - E(A)||_F``.

    Parameters
    ----------
    original, decoded : array_like, shape (F, m, 3)

    Returns
    -------
    float
        In percent; 0 for a perfect reconstruction. ``inf`` when every frame is a single point
        repeated (the denominator vanishes) and the reconstruction is not exact.
    """
    a, b = _frames(original), _frames(decoded)
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch: original {a.shape}, decoded {b.shape}")
    num = np.linalg.norm(a - b)
    den = np.linalg.norm(a - a.mean(axis=1, keepdims=True))
    if den == 0.0:
        return 0.0 if num == 0.0 else float("inf")
    return float(100.0 * num / den)


def bpvf(n_bytes: int, n_points: int, n_frames: int) -> float:
    """Bits per vertex per frame: ``8 * n_bytes / (n_points * n_frames)``."""
    if n_points <= 0 or n_frames <= 0:
        raise ValueError("n_points and n_frames must be positive")
    return 8.0 * float(n_bytes) / (float(n_points) * float(n_frames))


@dataclass(frozen=True)
class Distortion:
    """Errors of a decoded sequence against its original.

    Attributes
    ----------
    max_percent, rms_percent : float
        Max and RMS per-point Euclidean error, % of the sequence's bbox diagonal.
    kg : float
        Karni-Gotsman error (percent).
    max_abs : float
        Max per-point error in the sequence's own units.
    diagonal : float
        The bbox diagonal the percentages refer to.
    """

    max_percent: float
    rms_percent: float
    kg: float
    max_abs: float
    diagonal: float

    def as_dict(self) -> dict:
        """The fields as a plain dict (JSON-ready)."""
        return asdict(self)


def distortion(original, decoded, diagonal: float | None = None) -> Distortion:
    """All error metrics of ``decoded`` against ``original``.

    Parameters
    ----------
    original, decoded : array_like, shape (F, m, 3)
    diagonal : float, optional
        Bbox diagonal to normalise by; that of ``original`` when omitted.

    Returns
    -------
    Distortion
    """
    a = _frames(original)
    d = bbox_diagonal(a) if diagonal is None else float(diagonal)
    err = point_errors(a, decoded)
    scale = 100.0 / d if d > 0 else float("inf")
    max_abs = float(err.max())
    return Distortion(
        max_percent=max_abs * scale,
        rms_percent=float(np.sqrt(np.mean(err**2))) * scale,
        kg=kg_error(a, decoded),
        max_abs=max_abs,
        diagonal=d,
    )

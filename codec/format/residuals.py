"""Residual lattices and mesh-neighbour prediction (used by ``FGRP`` residuals and ``RBAS``)."""

from __future__ import annotations

import math

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.context import neighbour_sums

__all__ = ["BCC_COVERING_RADIUS", "bcc_points", "earlier_neighbours", "predict_residuals", "unpredict",
           "MAX_PREDICTORS"]

#: covering radius of the body-centred cubic lattice with cubic cell side 1 (the deep holes)
BCC_COVERING_RADIUS = math.sqrt(5.0) / 4.0


def bcc_points(n: np.ndarray, cell: float) -> np.ndarray:
    """Positions of BCC lattice coordinates ``n`` (..., 3) (inverse of :func:`bcc_quantize`)."""
    n = np.asarray(n, dtype=np.float64)
    n1, n2, n3 = n[..., 0], n[..., 1], n[..., 2]
    return np.stack([-n1 + n2 + n3, n1 - n2 + n3, n1 + n2 - n3], axis=-1) * (0.5 * cell)


#: earlier neighbours a point's prediction averages at most (the highest-numbered ones)
MAX_PREDICTORS = 8


def earlier_neighbours(n_points: int, faces: np.ndarray | None, tets: np.ndarray | None):
    """``(ptr, idx)``: for point ``i``, ``idx[ptr[i]:ptr[i + 1]]`` are its mesh neighbours ``j < i``
    (edges of the triangles and tetrahedra), the highest-numbered first, at most ``MAX_PREDICTORS``.
    None without faces or tetrahedra."""
    edges = []
    if faces is not None and len(faces):
        f = np.asarray(faces, dtype=np.int64)
        edges += [f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]
    if tets is not None and len(tets):
        t = np.asarray(tets, dtype=np.int64)
        edges += [t[:, [a, b]] for a, b in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]
    if not edges:
        return None
    e = np.concatenate(edges)
    e = e[e[:, 0] != e[:, 1]]
    hi, lo = e.max(axis=1), e.min(axis=1)
    pairs = np.unique(np.stack([hi, -lo], axis=1), axis=0)  # by point, then highest neighbour first
    point, nb = pairs[:, 0], -pairs[:, 1]
    starts = np.searchsorted(point, np.arange(n_points))
    rank_in = np.arange(point.size) - starts[point]
    keep = rank_in < MAX_PREDICTORS
    point, nb = point[keep], nb[keep]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(point, minlength=n_points))])
    return ptr, nb


def _predictions(values: np.ndarray, neighbours) -> np.ndarray:
    """``floor(mean of values at the earlier neighbours)`` per point (0 without any), from known values."""
    sums, counts = neighbour_sums(values, neighbours)
    return np.where(counts[:, None] > 0, np.floor_divide(sums, np.maximum(counts, 1)[:, None]), 0)


def predict_residuals(values: np.ndarray, neighbours) -> np.ndarray:
    """Per-point integer values (m, c) as differences from their earlier neighbours' mean."""
    values = np.asarray(values, dtype=np.int64)
    return values - _predictions(values, neighbours)


#: rows restored between two range checks of :func:`unpredict` (1024 * 2^52 < 2^63)
_CHECK_ROWS = 1024


def unpredict(residuals: np.ndarray, neighbours, what: str) -> np.ndarray:
    """Inverse of :func:`predict_residuals`, point by point (each needs its earlier neighbours)."""
    ptr, idx = neighbours
    out = np.array(residuals, dtype=np.int64)
    starts = ptr.tolist()
    # each restored row is at most its neighbours' largest magnitude plus a stored value (< 2^52),
    # so rows checked every _CHECK_ROWS rows stay far inside int64 in between
    checked = 0
    for i in range(out.shape[0]):
        a, b = starts[i], starts[i + 1]
        if b > a:
            out[i] += out[idx[a:b]].sum(axis=0) // (b - a)
        if i + 1 - checked == _CHECK_ROWS or i + 1 == out.shape[0]:
            if np.abs(out[checked:i + 1]).max(initial=0) >= 2**52:
                raise CorruptDataError(f"{what}: predicted values beyond 2^52")
            checked = i + 1
    return out

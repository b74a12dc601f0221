"""Geometric prediction of per-point integers from earlier mesh neighbours (``RBAS`` coding bit 2, format 1.5).

The mean prediction (:func:`vhma.format.residuals.predict_residuals`) takes the floor of the earlier
neighbours' mean. Per-point values of a residual model are smooth functions of the point's position,
and a point's earlier neighbours lie on one side of it, so their mean misses the value's gradient.
The geometric prediction fits an affine function of the reference position to the values of the
points the fit reads (:func:`vhma.format.residuals.fit_neighbours`: the earlier one- and two-ring,
at most 12), by least squares with a ridge on the gradient, and evaluates it at the point. The
prediction is linear in those values: its weights depend on the reference positions only, are worked
out once per file, and sum to one: a constant is predicted to rounding, and an affine field to within
an error that shrinks with the ridge ``2^-g`` along the directions the neighbours' offsets span.

For point ``i`` reading ``n >= 2`` points ``j_0 .. j_(n-1)`` (highest-numbered first),
``d_s = X[j_s] - X[i]``, ``dbar`` their mean, ``e_s = d_s - dbar``, ``S = sum_s e_s e_s^T``,
``lambda = trace(S) 2^-g`` and ``M = S + lambda I``. The gradient's weights are ``gamma = M^-1 (-dbar)``
(by cofactors) and the prediction weights ``c_s = 1 / n + gamma . e_s``. The prediction is
``floor(sum_s c_s v[j_s] + 0.5)``. Every sum runs in the order written (left to right, over ``s``
in order) with one IEEE double rounding per operation, so every decoder computes the same integers
(the format spec gives each operation). Points whose fit reads fewer than two points, or whose
``trace(S)`` or determinant is not positive and finite, keep the mean prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.residuals import (
    MAX_FIT_NEIGHBOURS,
    POINT_ORDER,
    THIN_WAVES,
    predict_residuals,
    prediction_schedule,
    predictions_at,
    schedule_of_waves,
    unpredict,
    waves_of,
)

__all__ = ["GeometricPredictor", "geometric_predictor", "predictor_for", "geometric_schedule", "predict_geometric",
           "unpredict_geometric", "predict_per_point", "per_point_schedule", "unpredict_per_point",
           "MIN_RIDGE_EXPONENT", "MAX_RIDGE_EXPONENT", "GEOMETRIC_MINOR"]

#: the minor format version that defines geometric prediction
GEOMETRIC_MINOR = 5
#: the ridge exponent ``g`` a file may state (``lambda = trace(S) 2^-g``)
MIN_RIDGE_EXPONENT, MAX_RIDGE_EXPONENT = 1, 40
#: magnitude a geometric prediction's sum must stay below (else the file is corrupt)
_SUM_LIMIT = 2.0**53


@dataclass(frozen=True)
class GeometricPredictor:
    """The prediction weights of every point: ``weights[i, s]`` of neighbour ``slots[i, s]`` (zero where
    the point has fewer neighbours), and ``geometric[i]`` (False: the mean prediction)."""

    weights: np.ndarray  # (m, MAX_FIT_NEIGHBOURS) float64
    slots: np.ndarray  # (m, MAX_FIT_NEIGHBOURS) int64
    geometric: np.ndarray  # (m,) bool
    counts: np.ndarray  # (m,) int64: the points each fit reads


def geometric_predictor(positions: np.ndarray, fit, exponent: int) -> GeometricPredictor:
    """The prediction weights of every point from the reference ``positions`` (m, 3) and the ``fit``
    lists ``(ptr, idx)`` of :func:`vhma.format.residuals.fit_neighbours`, with ridge exponent
    ``exponent`` (``g``)."""
    if not MIN_RIDGE_EXPONENT <= exponent <= MAX_RIDGE_EXPONENT:
        raise ValueError(f"ridge exponent {exponent} outside {MIN_RIDGE_EXPONENT}..{MAX_RIDGE_EXPONENT}")
    X = np.asarray(positions, dtype=np.float64)
    ptr, idx = fit
    m = ptr.size - 1
    counts = np.diff(ptr)
    width = MAX_FIT_NEIGHBOURS
    slots = np.zeros((m, width), dtype=np.int64)
    valid = np.zeros((m, width), dtype=bool)
    rows = np.repeat(np.arange(m), counts)
    at = np.arange(int(ptr[-1])) - np.repeat(ptr[:-1], counts)
    slots[rows, at] = idx[: ptr[-1]]
    valid[rows, at] = True
    n = counts.astype(np.float64)
    with np.errstate(all="ignore"):
        # sums run slot by slot (the spec's left-to-right order; absent slots add +0.0, which changes
        # no non-zero value, and no sign of zero reaches a prediction)
        d = np.where(valid[..., None], X[slots] - X[:, None, :], 0.0)
        dbar = np.zeros((m, 3))
        for s in range(width):
            dbar = dbar + d[:, s]
        dbar = dbar / np.where(counts > 0, n, 1.0)[:, None]
        e = np.where(valid[..., None], d - dbar[:, None, :], 0.0)
        S = {}
        for a, b in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
            acc = np.zeros(m)
            for s in range(width):
                acc = acc + e[:, s, a] * e[:, s, b]
            S[a, b] = acc
        trace = (S[0, 0] + S[1, 1]) + S[2, 2]
        ridge = np.ldexp(trace, -exponent)
        m00, m11, m22 = S[0, 0] + ridge, S[1, 1] + ridge, S[2, 2] + ridge
        m01, m02, m12 = S[0, 1], S[0, 2], S[1, 2]
        a00 = m11 * m22 - m12 * m12
        a01 = m02 * m12 - m01 * m22
        a02 = m01 * m12 - m02 * m11
        a11 = m00 * m22 - m02 * m02
        a12 = m01 * m02 - m00 * m12
        a22 = m00 * m11 - m01 * m01
        det = (m00 * a00 + m01 * a01) + m02 * a02
        r0, r1, r2 = -dbar[:, 0], -dbar[:, 1], -dbar[:, 2]
        g0 = ((a00 * r0 + a01 * r1) + a02 * r2) / det
        g1 = ((a01 * r0 + a11 * r1) + a12 * r2) / det
        g2 = ((a02 * r0 + a12 * r1) + a22 * r2) / det
        inverse = 1.0 / np.where(counts > 0, n, 1.0)
        weights = inverse[:, None] + ((g0[:, None] * e[..., 0] + g1[:, None] * e[..., 1]) + g2[:, None] * e[..., 2])
    geometric = ((counts >= 2) & np.isfinite(trace) & (trace > 0) & np.isfinite(det) & (det > 0)
                 & np.all(np.isfinite(weights) | ~valid, axis=1))
    weights = np.where(valid & geometric[:, None], weights, 0.0)
    return GeometricPredictor(np.ascontiguousarray(weights), slots, geometric, counts.astype(np.int64))


def predictor_for(neighbours, exponent: int) -> GeometricPredictor:
    """:func:`geometric_predictor` of the positions and fit lists that ``neighbours`` (a
    :class:`~vhma.format.residuals.PointNeighbours`) carries, worked out once per exponent and kept on
    them (an encoder's search codes many models over the same points)."""
    positions, fit = neighbours.positions, neighbours.fit
    if positions is None or fit is None:
        raise ValueError("a geometric prediction needs the reference positions and the mesh")
    key = ("geometric predictor", exponent)
    if key not in neighbours.derived:
        neighbours.derived[key] = geometric_predictor(positions, fit, exponent)
    return neighbours.derived[key]


def geometric_schedule(neighbours, predictor: GeometricPredictor) -> list:
    """The order :func:`unpredict_geometric` restores points in: wave by wave, a point's wave one more
    than the latest of its earlier neighbours and of the points its fit reads. Per wave: its points,
    their earlier neighbours in point order, where each point's start and how many (as
    :func:`vhma.format.residuals.prediction_schedule`); or, where the waves are thin,
    :data:`~vhma.format.residuals.POINT_ORDER` (the points restored one by one)."""
    ptr, idx = neighbours
    n = ptr.size - 1
    # what each point reads: its earlier neighbours, and (geometric points) its fit's points, each once
    fitted = np.where(predictor.geometric, predictor.counts, 0)
    used = np.arange(predictor.slots.shape[1])[None, :] < fitted[:, None]
    reader = np.concatenate([np.repeat(np.arange(n), np.diff(ptr)), np.nonzero(used)[0]])
    read = np.concatenate([idx[:ptr[-1]], predictor.slots[used]])
    keys = np.unique(reader * n + read) if reader.size else reader
    bounds = np.searchsorted(keys // n, np.arange(n + 1))
    waves = waves_of(bounds, keys % n)
    later = int(np.count_nonzero(waves))
    if later and later < THIN_WAVES * int(waves.max()):  # nearly a wave per point: one by one
        return POINT_ORDER
    return schedule_of_waves(waves, neighbours)


def _weighted(values: np.ndarray, predictor: GeometricPredictor, points: np.ndarray, what: str) -> np.ndarray:
    """``floor(sum_s c_s v[j_s] + 0.5)`` of ``points`` from known ``values`` (p, c) as float64 (exact below
    2^52); a sum that is not finite or reaches 2^53 in magnitude is corrupt."""
    w, slots, counts = predictor.weights[points], predictor.slots[points], predictor.counts[points]
    acc = np.zeros((points.size, values.shape[1]))
    with np.errstate(all="ignore"):
        for s in range(int(counts.max(initial=0))):
            rows = np.flatnonzero(counts > s)  # (a point's absent slots would add +0.0: skipped)
            if rows.size == points.size:
                acc += w[:, s, None] * values[slots[:, s]]
            else:
                acc[rows] += w[rows, s, None] * values[slots[rows, s]]
    if not np.all(np.abs(acc) < _SUM_LIMIT):  # also refuses NaN
        raise CorruptDataError(f"{what}: a geometric prediction beyond 2^53")
    return np.floor(acc + 0.5).astype(np.int64)


def predict_geometric(values: np.ndarray, neighbours, predictor: GeometricPredictor) -> np.ndarray:
    """Per-point integer values (m, c) as differences from their geometric prediction (the mean
    prediction where a point is not geometric). Raises ValueError where a prediction would leave the
    range a decoder accepts (the encoder then keeps the mean prediction)."""
    v = np.asarray(values, dtype=np.int64)
    points = np.flatnonzero(predictor.geometric)
    others = np.flatnonzero(~predictor.geometric)  # the mean prediction, worked out for these alone
    out = np.empty_like(v)
    out[others] = v[others] - predictions_at(v, neighbours, others)
    if points.size:
        try:
            out[points] = v[points] - _weighted(v.astype(np.float64), predictor, points, "geometric prediction")
        except CorruptDataError as exc:
            raise ValueError(str(exc)) from None
    if np.abs(out).max(initial=0) >= 2**52:
        raise ValueError("geometric prediction residuals beyond 2^52")
    return out


def unpredict_geometric(residuals: np.ndarray, neighbours, predictor: GeometricPredictor, what: str,
                        schedule=None) -> np.ndarray:
    """Inverse of :func:`predict_geometric`, wave by wave (:func:`geometric_schedule`), or point by
    point where the schedule is :data:`~vhma.format.residuals.POINT_ORDER`.

    Raises :class:`CorruptDataError` where a restored value reaches 2^52 in magnitude or a prediction's
    sum is not finite or reaches 2^53.
    """
    out = np.array(residuals, dtype=np.int64)
    if schedule is None:
        schedule = geometric_schedule(neighbours, predictor)
    flat = out.reshape(out.shape[0], -1)
    if np.abs(flat[np.diff(neighbours[0]) == 0]).max(initial=0) >= 2**52:  # the first wave: as stored
        raise CorruptDataError(f"{what}: predicted values beyond 2^52")
    values = flat.astype(np.float64)
    if isinstance(schedule, str):
        _unpredict_geometric_point_by_point(flat, values, neighbours, predictor, what)
        return out
    for points, nb, first, k in schedule:
        mean = np.add.reduceat(flat[nb], first, axis=0) // k[:, None]
        geometric = predictor.geometric[points]
        prediction = mean
        if geometric.any():
            prediction = mean.copy()
            prediction[geometric] = _weighted(values, predictor, points[geometric], what)
        restored = flat[points] + prediction
        if np.abs(restored).max(initial=0) >= 2**52:
            raise CorruptDataError(f"{what}: predicted values beyond 2^52")
        flat[points] = restored
        values[points] = restored
    return out


#: longest rows :func:`unpredict_geometric` restores one by one on Python numbers (NumPy beyond)
_SHORT_ROW = 24


def _unpredict_geometric_point_by_point(flat: np.ndarray, values: np.ndarray, neighbours,
                                        predictor: GeometricPredictor, what: str) -> None:
    """:func:`unpredict_geometric`'s restoration in point order, in place on ``flat`` (m, c) and its
    float64 copy ``values``: each sum slot by slot as :func:`_weighted` adds them (one IEEE product
    and one IEEE sum at a time, on Python floats for short rows), the mean prediction on integers."""
    ptr, idx = neighbours
    starts, reads = ptr.tolist(), idx.tolist()
    geometric, counts = predictor.geometric.tolist(), predictor.counts.tolist()
    n, c = flat.shape
    short = c <= _SHORT_ROW
    rows = flat.tolist() if short else flat
    reals = values.tolist() if short else values
    weights, slots = predictor.weights.tolist(), predictor.slots.tolist()
    for i in range(n):
        if geometric[i]:
            w, j = weights[i], slots[i]
            if short:
                acc = [0.0] * c
                for s in range(counts[i]):
                    ws, src = w[s], reals[j[s]]
                    acc = [a + ws * x for a, x in zip(acc, src, strict=True)]
                if not all(abs(a) < _SUM_LIMIT for a in acc):  # (NaN too)
                    raise CorruptDataError(f"{what}: a geometric prediction beyond 2^53")
                restored = [x + math.floor(a + 0.5) for x, a in zip(rows[i], acc, strict=True)]
            else:
                acc = np.zeros(c)
                for s in range(counts[i]):
                    acc += w[s] * values[j[s]]
                if not np.all(np.abs(acc) < _SUM_LIMIT):
                    raise CorruptDataError(f"{what}: a geometric prediction beyond 2^53")
                restored = flat[i] + np.floor(acc + 0.5).astype(np.int64)
        else:
            a, b = starts[i], starts[i + 1]
            if b == a:
                continue
            if short:
                sums = [sum(column) for column in zip(*[rows[r] for r in reads[a:b]], strict=True)]
                restored = [x + y // (b - a) for x, y in zip(rows[i], sums, strict=True)]
            else:
                restored = flat[i] + flat[reads[a:b]].sum(axis=0) // (b - a)
        if short:
            if not all(abs(x) < 2**52 for x in restored):
                raise CorruptDataError(f"{what}: predicted values beyond 2^52")
            rows[i] = restored
            reals[i] = [float(x) for x in restored]
        else:
            if np.abs(restored).max(initial=0) >= 2**52:
                raise CorruptDataError(f"{what}: predicted values beyond 2^52")
            flat[i] = restored
            values[i] = restored
    if short:
        flat[:] = np.array(rows, dtype=np.int64).reshape(flat.shape)


# ---- either prediction, by the ridge exponent (0: the mean prediction) ------------------------------


def predict_per_point(values: np.ndarray, neighbours, geometry: int) -> np.ndarray:
    """Per-point values (m, c) as differences from their prediction: geometric at ridge exponent
    ``geometry`` (``neighbours`` must carry the positions), or the mean prediction where it is 0."""
    if geometry:
        return predict_geometric(values, neighbours, predictor_for(neighbours, geometry))
    return predict_residuals(values, neighbours)


def per_point_schedule(neighbours, geometry: int):
    """The restoration schedule of :func:`unpredict_per_point` (one for several arrays of the points)."""
    if geometry:
        return geometric_schedule(neighbours, predictor_for(neighbours, geometry))
    return prediction_schedule(neighbours)


def unpredict_per_point(residuals: np.ndarray, neighbours, geometry: int, what: str, schedule=None) -> np.ndarray:
    """Inverse of :func:`predict_per_point` (``schedule``: :func:`per_point_schedule`, or worked out)."""
    if geometry:
        return unpredict_geometric(residuals, neighbours, predictor_for(neighbours, geometry), what, schedule)
    return unpredict(residuals, neighbours, what, schedule)

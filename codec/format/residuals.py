"""Residual lattices and mesh-neighbour prediction (used by ``FGRP`` residuals and ``RBAS``)."""

from __future__ import annotations

import math

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.context import neighbour_sums

__all__ = ["BCC_COVERING_RADIUS", "bcc_points", "earlier_neighbours", "fit_neighbours", "predict_residuals",
           "predictions_at", "unpredict", "POINT_ORDER", "THIN_WAVES", "prediction_schedule", "schedule_of_waves",
           "waves_of", "mesh_edges", "MAX_PREDICTORS", "MAX_FIT_NEIGHBOURS", "PointNeighbours"]

#: covering radius of the body-centred cubic lattice with cubic cell side 1 (the deep holes)
BCC_COVERING_RADIUS = math.sqrt(5.0) / 4.0


def bcc_points(n: np.ndarray, cell: float) -> np.ndarray:
    """Positions of BCC lattice coordinates ``n`` (..., 3) (inverse of :func:`bcc_quantize`)."""
    n = np.asarray(n, dtype=np.float64)
    n1, n2, n3 = n[..., 0], n[..., 1], n[..., 2]
    return np.stack([-n1 + n2 + n3, n1 - n2 + n3, n1 + n2 - n3], axis=-1) * (0.5 * cell)


#: earlier neighbours a point's prediction averages at most (the highest-numbered ones)
MAX_PREDICTORS = 8
#: most neighbours a geometric fit reads (the highest-numbered of the earlier one- and two-ring)
MAX_FIT_NEIGHBOURS = 12


class PointNeighbours(tuple):
    """``(ptr, idx)`` of :func:`earlier_neighbours` that also carries what a geometric prediction needs:
    the points' reference ``positions`` (m, 3, or None) and :attr:`fit`, the lists of
    :func:`fit_neighbours` (worked out from the mesh when first asked for)."""

    def __new__(cls, ptr: np.ndarray, idx: np.ndarray, positions: np.ndarray | None = None,
                mesh: tuple | None = None, fit: tuple[np.ndarray, np.ndarray] | None = None) -> PointNeighbours:
        self = super().__new__(cls, (ptr, idx))
        self.positions, self._mesh, self._fit = positions, mesh, fit
        #: what predictions over these points worked out once (by :mod:`vhma.format.geometric_prediction`)
        self.derived: dict = {}
        return self

    @property
    def fit(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The geometric fit's lists (:func:`fit_neighbours`), or None where neither they nor the mesh
        were given."""
        if self._fit is None and self._mesh is not None:
            self._fit = fit_neighbours(self[0].size - 1, *self._mesh)
        return self._fit


def mesh_edges(faces: np.ndarray | None, tets: np.ndarray | None) -> np.ndarray | None:
    """The edges (k, 2) of the triangles and tetrahedra, pairs of equal points dropped (repeats kept);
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
    return e[e[:, 0] != e[:, 1]]


def earlier_neighbours(n_points: int, faces: np.ndarray | None, tets: np.ndarray | None,
                       positions: np.ndarray | None = None) -> PointNeighbours | None:
    """``(ptr, idx)``: for point ``i``, ``idx[ptr[i]:ptr[i + 1]]`` are its mesh neighbours ``j < i``
    (edges of the triangles and tetrahedra), the highest-numbered first, at most ``MAX_PREDICTORS``,
    carrying ``positions`` (the decoded reference) and the mesh, for a geometric prediction. None
    without faces or tetrahedra."""
    e = mesh_edges(faces, tets)
    if e is None:
        return None
    hi, lo = e.max(axis=1), e.min(axis=1)
    span = max(int(n_points), int(hi.max(initial=0)) + 1)
    keys = _sorted_unique(hi * span + (span - 1 - lo))  # by point, then highest neighbour first, each once
    return PointNeighbours(*_highest_lists(keys, span, n_points, MAX_PREDICTORS), positions, (faces, tets))


def _highest_lists(keys: np.ndarray, span: int, n_points: int, cap: int) -> tuple[np.ndarray, np.ndarray]:
    """``(ptr, idx)`` from sorted distinct keys ``point * span + (span - 1 - neighbour)`` (by point, the
    highest neighbour first), at most ``cap`` per point."""
    point, nb = keys // span, span - 1 - keys % span
    first = np.searchsorted(point, np.arange(n_points))
    keep = np.arange(point.size) - first[point] < cap
    point, nb = point[keep], nb[keep]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(point, minlength=n_points))])
    return ptr.astype(np.int64), nb.astype(np.int64)


def _sorted_unique(keys: np.ndarray) -> np.ndarray:
    """The distinct values of ``keys``, ascending (one sort)."""
    keys = np.sort(keys)
    return keys[np.concatenate([[True], keys[1:] != keys[:-1]])] if keys.size else keys


def fit_neighbours(n_points: int, faces: np.ndarray | None,
                   tets: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
    """``(ptr, idx)``: for point ``i``, ``idx[ptr[i]:ptr[i + 1]]`` are the points a geometric fit reads,
    highest-numbered first, at most :data:`MAX_FIT_NEIGHBOURS`: the points ``j < i`` joined to ``i``
    by an edge, and the points ``l < i`` joined by an edge to such a ``j`` (the two-ring through
    earlier points). None without faces or tetrahedra."""
    e = mesh_edges(faces, tets)
    if e is None:
        return None
    span = max(int(n_points), int(e.max(initial=0)) + 1)
    both = np.concatenate([e, e[:, ::-1]])
    key = _sorted_unique(both[:, 0] * span + both[:, 1])  # each directed edge once, by source then target
    src, dst = key // span, key % span
    starts = np.searchsorted(src, np.arange(span + 1))
    lower = dst < src  # the earlier one-ring: (i, j), j < i
    i1, j1 = src[lower], dst[lower]
    # the two-ring through them: (i, l) for the edges (j, l) with l < i, of each j only the
    # MAX_FIT_NEIGHBOURS highest (no others can be among i's; so a point of high degree costs no more)
    below = np.searchsorted(key, j1 * span + i1)  # j's targets below i end here (its row is ascending)
    first = np.maximum(starts[j1], below - MAX_FIT_NEIGHBOURS)
    counts = below - first
    i2 = np.repeat(i1, counts)
    at = np.repeat(first - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))
    l2 = dst[at]
    # by point, then highest neighbour first (one sort), each pair once
    keys = _sorted_unique(np.concatenate([i1 * span + (span - 1 - j1), i2 * span + (span - 1 - l2)]))
    return _highest_lists(keys, span, n_points, MAX_FIT_NEIGHBOURS)


def _predictions(values: np.ndarray, neighbours) -> np.ndarray:
    """``floor(mean of values at the earlier neighbours)`` per point (0 without any), from known values."""
    sums, counts = neighbour_sums(values, neighbours)
    return np.where(counts[:, None] > 0, np.floor_divide(sums, np.maximum(counts, 1)[:, None]), 0)


def predictions_at(values: np.ndarray, neighbours, rows: np.ndarray) -> np.ndarray:
    """:func:`_predictions` of the points ``rows`` alone (ascending indices), from known values."""
    ptr, idx = neighbours
    values = np.asarray(values, dtype=np.int64)
    counts = ptr[rows + 1] - ptr[rows]
    out = np.zeros((rows.size,) + values.shape[1:], dtype=np.int64)
    has = np.flatnonzero(counts)
    if has.size:
        k = counts[has]
        first = np.cumsum(k) - k  # where each row's neighbours start among the gathered ones
        at = np.repeat(ptr[rows[has]] - first, k) + np.arange(int(k.sum()))
        sums = np.add.reduceat(values[idx[at]], first, axis=0)
        out[has] = np.floor_divide(sums, k.reshape((-1,) + (1,) * (values.ndim - 1)))
    return out


def predict_residuals(values: np.ndarray, neighbours) -> np.ndarray:
    """Per-point integer values (m, c) as differences from their earlier neighbours' mean."""
    values = np.asarray(values, dtype=np.int64)
    return values - _predictions(values, neighbours)


def prediction_schedule(neighbours) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] | str:
    """The order :func:`unpredict` restores points in: wave by wave, every point of a wave needing only
    points of earlier waves.

    ``neighbours`` are ``(ptr, idx)`` of :func:`earlier_neighbours` (every neighbour of point ``i`` is
    below ``i``). A point's wave is one more than its neighbours' latest (0 without any), so a
    wave's points are independent of each other. Returns, per wave from the first one with neighbours:
    its points, the indices of their neighbours in point order, where each point's neighbours start
    in that list, and how many each has. Where the waves hold fewer than :data:`THIN_WAVES` points
    on average (a mesh whose point order runs along a strip, as rings of a tube numbered ring by
    ring: nearly every point waits for the one before it), returns :data:`POINT_ORDER` instead: the
    points are then restored one by one, which costs less than one step per wave.
    """
    waves = waves_of(*neighbours)
    later = int(np.count_nonzero(waves))
    if later and later < THIN_WAVES * int(waves.max()):
        return POINT_ORDER
    return schedule_of_waves(waves, neighbours)


def waves_of(ptr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Each point's wave: 0 where it reads no point, else one more than the latest wave among the
    points ``idx[ptr[i]:ptr[i + 1]]`` it reads (all below it)."""
    starts, reads = ptr.tolist(), idx.tolist()
    wave = [0] * (len(starts) - 1)
    wave_of = wave.__getitem__
    for i in range(len(wave)):
        a, b = starts[i], starts[i + 1]
        if b > a:
            wave[i] = 1 + max(map(wave_of, reads[a:b]))
    return np.asarray(wave, dtype=np.int64)


def schedule_of_waves(waves: np.ndarray, neighbours) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """The schedule of :func:`prediction_schedule` for points in the given ``waves`` (wave 0: no
    neighbours, not listed): per later wave, its points, their earlier neighbours in point order,
    where each point's start and how many."""
    ptr, idx = neighbours
    order = np.argsort(waves, kind="stable")
    bounds = np.searchsorted(waves[order], np.arange(int(waves.max(initial=0)) + 2))
    counts = np.diff(ptr)
    schedule = []
    for w in range(1, bounds.size - 1):
        points = order[bounds[w]:bounds[w + 1]]
        k = counts[points]
        first = np.cumsum(k) - k
        at = np.repeat(ptr[points] - first, k) + np.arange(int(k.sum()))
        schedule.append((points, idx[at], first, k))
    return schedule


def unpredict(residuals: np.ndarray, neighbours, what: str, schedule=None) -> np.ndarray:
    """Inverse of :func:`predict_residuals`: each point's value is its stored residual plus the floor of
    its earlier neighbours' mean, restored wave by wave (:func:`prediction_schedule`; pass it to
    restore several arrays of the same points without working it out again), or point by point
    where the schedule is :data:`POINT_ORDER`.

    Raises :class:`CorruptDataError` where a restored value reaches 2^52 in magnitude (checked wave by
    wave, or every :data:`_CHECKED_RUN` points, so no sum overflows: the stored values are below 2^52
    and a point averages at most ``MAX_PREDICTORS`` neighbours).
    """
    out = np.array(residuals, dtype=np.int64)
    if schedule is None:
        schedule = prediction_schedule(neighbours)
    flat = out.reshape(out.shape[0], -1)
    if np.abs(flat[np.diff(neighbours[0]) == 0]).max(initial=0) >= 2**52:  # the first wave: as stored
        raise CorruptDataError(f"{what}: predicted values beyond 2^52")
    if isinstance(schedule, str):
        _unpredict_point_by_point(flat, neighbours, what)
        return out
    for points, nb, first, k in schedule:
        restored = flat[points] + np.add.reduceat(flat[nb], first, axis=0) // k[:, None]
        if np.abs(restored).max(initial=0) >= 2**52:
            raise CorruptDataError(f"{what}: predicted values beyond 2^52")
        flat[points] = restored
    return out


#: the schedule of :func:`prediction_schedule` where points are restored one by one
POINT_ORDER = "point order"
#: fewest points per wave, on average, that :func:`unpredict` restores wave by wave
THIN_WAVES = 4
#: longest rows :func:`unpredict` restores one by one on Python integers (NumPy per row beyond)
_SHORT_ROW = 12
#: points restored one by one between range checks: values below 2^52 before the run stay below
#: 2^52 * (run + 1) in it, so a sum of ``MAX_PREDICTORS`` of them stays within int64
_CHECKED_RUN = 64


def _unpredict_point_by_point(flat: np.ndarray, neighbours, what: str) -> None:
    """:func:`unpredict`'s restoration in point order, in place on ``flat`` (m, c): on Python integers
    where rows are short (no overflow, so the range is checked once at the end), else row by row in
    NumPy with the range checked every :data:`_CHECKED_RUN` points."""
    ptr, idx = neighbours
    starts, reads = ptr.tolist(), idx.tolist()
    n = len(starts) - 1
    if flat.shape[1] <= _SHORT_ROW:
        rows = flat.tolist()
        for i in range(n):
            a, b = starts[i], starts[i + 1]
            k = b - a
            if k == 1:  # the floor of one value's mean is the value
                rows[i] = [x + y for x, y in zip(rows[i], rows[reads[a]], strict=True)]
            elif k == 2:
                pair = zip(rows[i], rows[reads[a]], rows[reads[a + 1]], strict=True)
                rows[i] = [x + (y + z) // 2 for x, y, z in pair]
            elif k:
                sums = [sum(column) for column in zip(*[rows[j] for j in reads[a:b]], strict=True)]
                rows[i] = [x + y // k for x, y in zip(rows[i], sums, strict=True)]
        try:
            restored = np.array(rows, dtype=np.int64).reshape(flat.shape)
        except OverflowError:  # (Python integers do not wrap: beyond int64 is beyond 2^52 too)
            restored = None
        if restored is None or np.abs(restored).max(initial=0) >= 2**52:
            raise CorruptDataError(f"{what}: predicted values beyond 2^52")
        flat[:] = restored
        return
    checked = 0  # points [0, checked) are known to be below 2^52
    for i in range(n):
        a, b = starts[i], starts[i + 1]
        if b - a == 1:
            flat[i] += flat[reads[a]]
        elif b > a:
            flat[i] += flat[reads[a:b]].sum(axis=0) // (b - a)
        if i + 1 - checked == _CHECKED_RUN or i + 1 == n:
            if np.abs(flat[checked:i + 1]).max(initial=0) >= 2**52:
                raise CorruptDataError(f"{what}: predicted values beyond 2^52")
            checked = i + 1

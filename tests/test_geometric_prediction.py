"""The geometric prediction of ``RBAS`` per-point values (format 1.5, spec section 7.2, coding bit 2)."""

from __future__ import annotations

import struct
import sys
from pathlib import Path

import numpy as np
import pytest

import vhma
from vhma.errors import CorruptDataError
from vhma.format.geometric_prediction import geometric_predictor, predict_geometric, unpredict_geometric
from vhma.format.residual_model import RIDGE_EXPONENTS, TRAJECTORY_SPACE, ResidualModel
from vhma.format.residuals import earlier_neighbours, fit_neighbours, predict_residuals
from vhma.synthetic import bending_tube

sys.path.insert(0, str(Path(__file__).parent))
import spec_decoder  # noqa: E402


def _grid_mesh(n: int = 12, noise: float = 0.15, seed: int = 0):
    """A bumpy n x n grid of triangles (irregular spacing), its points (n*n, 3) and faces."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    pts = np.stack([u + noise * rng.standard_normal(u.shape), v + noise * rng.standard_normal(u.shape),
                    0.3 * np.sin(u) * np.cos(v)], axis=-1).reshape(-1, 3)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return pts, faces


def test_an_affine_field_is_predicted_to_rounding_where_the_mean_is_not():
    """On a flat, irregular mesh (the neighbours span the directions the field varies in), with a
    negligible ridge."""
    pts, faces = _grid_mesh()
    pts[:, 2] = 0.0
    nb = earlier_neighbours(len(pts), faces, None)
    field = np.round(pts @ np.array([[3000.0, -200.0], [1700.0, 900.0], [-500.0, 40.0]]) + 123.0).astype(np.int64)
    predictor = geometric_predictor(pts, fit_neighbours(len(pts), faces, None), 30)  # a negligible ridge
    geometric = predict_geometric(field, nb, predictor)
    mean = predict_residuals(field, nb)
    on = predictor.geometric.copy()
    assert on.sum() > 0.9 * len(pts)
    ptr, idx = fit_neighbours(len(pts), faces, None)
    for i in np.flatnonzero(on):  # a fit over points on a line cannot see the field across it
        offsets = pts[idx[ptr[i]:ptr[i + 1]]] - pts[i]
        on[i] = np.linalg.matrix_rank(np.c_[offsets[:, :2], np.ones(len(offsets))]) == 3
    assert on.sum() > 0.8 * len(pts)
    # the field is affine up to its rounding to integers (|error| <= 0.5): a geometric point's residual is
    # then that rounding, extrapolated by weights that sum to one
    assert np.abs(geometric[on]).max() <= 3
    assert np.abs(mean[on]).mean() > 50 * max(np.abs(geometric[on]).mean(), 1e-3)


def test_points_that_cannot_fit_keep_the_mean_prediction():
    pts = np.array([[0.0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    faces = np.array([[0, 1, 2], [2, 3, 0]])  # 0 and 1 coincide: point 2's fit reads only them
    nb = earlier_neighbours(5, faces, None)
    predictor = geometric_predictor(pts, fit_neighbours(5, faces, None), 5)
    # 0: no earlier point; 1: one; 2: two on one spot; 3: reads 2, 1, 0; 4: joined to nothing
    assert list(predictor.geometric) == [False, False, False, True, False]
    values = np.array([[7], [11], [-4], [9], [20]], dtype=np.int64)
    r = predict_geometric(values, nb, predictor)
    off = ~predictor.geometric
    assert np.array_equal(r[off], predict_residuals(values, nb)[off])
    assert np.array_equal(unpredict_geometric(r, nb, predictor, "test"), values)


@pytest.mark.parametrize("seed", range(6))
def test_the_library_computes_the_spec_decoders_weights_bit_for_bit(seed):
    """The vectorised predictor against the specification's operations one scalar at a time, on shapes
    with irregular spacing, coincident points, huge and tiny coordinates."""
    rng = np.random.default_rng(seed)
    pts, faces = _grid_mesh(9, 0.4, seed)
    scale = [1.0, 1e-12, 1e12, 3e-300, 1e150, 1.0][seed]
    pts = pts * scale + rng.normal(0, 1, 3) * scale * 10
    pts[rng.integers(0, len(pts), 6)] = pts[rng.integers(0, len(pts), 6)]  # some points on one spot
    g = int(rng.integers(1, 41))
    nb = earlier_neighbours(len(pts), faces, None)
    fit = fit_neighbours(len(pts), faces, None)
    predictor = geometric_predictor(pts, fit, g)
    ptr, idx = fit
    lists = spec_decoder.fit_lists(len(pts), faces, None)
    for i in range(len(pts)):
        nbrs = idx[ptr[i]:ptr[i + 1]].tolist()
        assert nbrs == lists[i], i
        want = spec_decoder.geometric_weights(pts, nbrs, i, g)
        assert predictor.geometric[i] == (want is not None), i
        if want is not None:
            got = predictor.weights[i, :len(nbrs)]
            assert np.array_equal(got, np.array(want)), i  # exact, not close
    values = rng.integers(-2**40, 2**40, (len(pts), 3))
    r = predict_geometric(values, nb, predictor)
    assert np.array_equal(unpredict_geometric(r, nb, predictor, "test"), values)


def test_a_prediction_beyond_the_range_is_corrupt():
    pts = np.array([[0.0, 0, 0], [1e-6, 0, 0], [1, 1e-9, 0]])
    faces = np.array([[0, 1, 2]])
    nb = earlier_neighbours(3, faces, None)
    predictor = geometric_predictor(pts, fit_neighbours(3, faces, None), 40)  # point 2: far along a needle
    assert predictor.geometric[2]
    residuals = np.array([[2**51], [-(2**51)], [0]], dtype=np.int64)
    assert np.abs(predictor.weights[2, :2]).max() > 1e3
    from vhma.format.residuals import POINT_ORDER

    for schedule, columns in ((None, 1), (POINT_ORDER, 1), (POINT_ORDER, 30)):  # (short rows, long rows)
        with pytest.raises(CorruptDataError, match="geometric prediction beyond 2\\^53"):
            unpredict_geometric(np.repeat(residuals, columns, axis=1), nb, predictor, "test", schedule)


def _trajectory_model(pts: np.ndarray, rng) -> ResidualModel:
    m, F, rank = len(pts), 7, 3
    weights = np.round(pts @ rng.normal(0, 500, (3, rank)) + rng.normal(0, 2, (m, rank))).astype(np.int64)
    return ResidualModel(1e-4, np.zeros(rank, dtype=np.int64), rng.integers(-5, 6, (F, 3)),
                         rng.integers(-50, 51, (rank, F, 3)), weights, TRAJECTORY_SPACE, 1, 1)


def test_the_residual_model_round_trips_and_chooses_the_geometric_prediction_where_smaller():
    rng = np.random.default_rng(3)
    pts, faces = _grid_mesh(14)
    model = _trajectory_model(pts, rng)
    nb = earlier_neighbours(len(pts), faces, None, pts)
    mean_only = model.choose_coding(19, earlier_neighbours(len(pts), faces, None))
    size = model.choose_coding(19, nb)
    assert model.geometry in RIDGE_EXPONENTS and model.prediction == 1
    assert size < mean_only
    payload = model.pack(19, nb)
    assert payload[5] & 4 and model.minor_version == 5
    back = ResidualModel.unpack(payload, len(pts), 7, nb)
    assert back.geometry == model.geometry
    for part in ("mean", "basis", "weights"):
        assert np.array_equal(getattr(back, part), getattr(model, part))
    with pytest.raises(CorruptDataError, match="unknown coding"):
        ResidualModel.unpack(payload, len(pts), 7, nb, minor=4)
    bad = bytearray(payload)
    bad[14 + model.rank] = 41
    with pytest.raises(CorruptDataError, match="ridge exponent"):
        ResidualModel.unpack(bytes(bad), len(pts), 7, nb)


def test_the_encoder_predicts_geometrically_where_it_pays_and_keeps_older_versions_when_asked(tmp_path):
    """The bending tube's trajectory weights are smooth over the mesh: the default encoding predicts
    them geometrically (format 1.5, coding bit 2 and the ridge byte) within its bound, and is smaller
    than the same encoding held to format 1.4 (the mean prediction, a file a 1.4 decoder reads)."""
    seq = bending_tube(n_frames=24)
    new, old = tmp_path / "new.vhma", tmp_path / "old.vhma"
    report = vhma.encode(seq, new, max_error="0.05%")
    vhma.encode(seq, old, max_error="0.05%", format_version="1.4")
    f, g = vhma.open(new), vhma.open(old)
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= report.max_error_bound
    assert np.linalg.norm(g.frames() - seq.frames, axis=2).max() <= g.header.max_error
    model, kept = f._residual_model, g._residual_model
    assert f.version == (1, 5) and model.prediction == 1 and model.geometry in RIDGE_EXPONENTS
    payload = f._by_type["RBAS"][0].payload
    assert payload[5] & 4 and struct.unpack_from("<B", payload, 14 + model.rank)[0] == model.geometry
    assert g.version == (1, 3) and kept.prediction == 1 and kept.geometry == 0
    assert new.stat().st_size < old.stat().st_size
    with pytest.raises(vhma.InvalidInputError, match="format 1.4 or later"):
        vhma.encode(seq, tmp_path / "p.vhma", progressive=True, format_version="1.3")
    with pytest.raises(vhma.InvalidInputError, match="unknown format version"):
        vhma.encode(seq, tmp_path / "p.vhma", format_version="2.0")


@pytest.mark.parametrize("hub", [0, 59])
def test_the_fit_lists_of_a_point_of_high_degree_are_the_specs(hub):
    """A fan around one point (joined to every other): each point's two-ring through the hub is cut to
    the highest twelve without listing all of the hub's neighbours."""
    m = 60
    others = [i for i in range(m) if i != hub]
    faces = np.array([[hub, a, b] for a, b in zip(others[:-1], others[1:], strict=True)])
    ptr, idx = fit_neighbours(m, faces, None)
    lists = spec_decoder.fit_lists(m, faces, None)
    assert [idx[ptr[i]:ptr[i + 1]].tolist() for i in range(m)] == lists
    assert max(len(x) for x in lists) == 12


def test_the_mean_prediction_of_some_points_is_that_of_all_points_there():
    """predictions_at (the mean prediction of the points a geometric prediction leaves to it) agrees
    with the prediction of every point, on points with and without earlier neighbours."""
    from vhma.format.residuals import _predictions, earlier_neighbours, predictions_at

    rng = np.random.default_rng(5)
    m = 300
    faces = rng.integers(0, m, size=(700, 3))
    neighbours = earlier_neighbours(m, faces, None)
    values = rng.integers(-10**6, 10**6, size=(m, 7))
    whole = _predictions(values, neighbours)
    for rows in (np.arange(m), np.sort(rng.choice(m, 40, replace=False)), np.array([0]), np.zeros(0, np.int64)):
        np.testing.assert_array_equal(predictions_at(values, neighbours, rows), whole[rows])
    np.testing.assert_array_equal(predictions_at(values[:, 0], neighbours, np.arange(m)), whole[:, 0])


@pytest.mark.parametrize("columns", [5, 40])
def test_a_tube_numbered_ring_by_ring_is_restored_point_by_point_as_wave_by_wave(columns):
    """A tube whose points run ring by ring has nearly a wave per point: its schedule is the point
    order, and restoring one point at a time (Python numbers for short rows, NumPy for long ones)
    gives exactly what the wave-by-wave restoration gives, and refuses what it refuses."""
    from vhma.format.geometric_prediction import geometric_schedule
    from vhma.format.residuals import POINT_ORDER, schedule_of_waves

    seq = bending_tube(n_frames=2, rings=30, segments=10)
    m = seq.n_points
    nb = earlier_neighbours(m, seq.faces, None, seq.reference)
    predictor = geometric_predictor(seq.reference, nb.fit, 9)
    assert predictor.geometric.mean() > 0.8 and (~predictor.geometric[1:]).any()  # both predictions
    assert geometric_schedule(nb, predictor) == POINT_ORDER
    shuffled = np.random.default_rng(1).permutation(m)
    other = earlier_neighbours(m, shuffled[seq.faces], None, seq.reference[np.argsort(shuffled)])
    assert geometric_schedule(other, geometric_predictor(other.positions, other.fit, 9)) != POINT_ORDER
    # the waves as the wave-by-wave restoration would run them
    ptr, idx = nb
    fitted = np.where(predictor.geometric, predictor.counts, 0)
    reads = [set(idx[ptr[i]:ptr[i + 1]].tolist()) | set(predictor.slots[i, :fitted[i]].tolist()) for i in range(m)]
    wave = np.zeros(m, dtype=np.int64)
    for i in range(m):
        wave[i] = 1 + max((wave[j] for j in reads[i]), default=-1) if reads[i] else 0
    by_waves = schedule_of_waves(wave, nb)
    rng = np.random.default_rng(columns)
    values = np.round(seq.reference[:, :1] * 1e4 + rng.normal(0, 50, (m, columns))).astype(np.int64)
    residuals = predict_geometric(values, nb, predictor)
    for schedule in (POINT_ORDER, by_waves, None):
        assert np.array_equal(unpredict_geometric(residuals, nb, predictor, "test", schedule), values)
    hostile = np.full((m, columns), 1 << 50, dtype=np.int64)  # values growing beyond the range
    late = predict_geometric(values + 10**5, nb, predictor)  # a restored value beyond 2^52, sums within
    last = int(np.flatnonzero(predictor.geometric)[-1])
    late[last] = (1 << 52) - 1
    for schedule in (POINT_ORDER, by_waves):
        for bad, message in ((hostile, "beyond 2\\^5"), (late, "beyond 2\\^52")):
            with pytest.raises(CorruptDataError, match=message):
                unpredict_geometric(bad, nb, predictor, "test", schedule)

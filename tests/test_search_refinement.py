"""The modelled search's sample factorisation extended to every point, and the near ties it re-ranks."""

from __future__ import annotations

import math

import numpy as np
import pytest

import vhma.encoder.pipeline as pipeline
from vhma.encoder.search import GramResidualModelFitter, ModelledFit
from vhma.format.residual_model import SHAPE_SPACE, TRAJECTORY_SPACE


def _remainder(F: int = 24, m: int = 600, rank: int = 3, seed: int = 0) -> np.ndarray:
    """A remainder (F, m, 3) of ``rank`` smooth components plus a little noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, F)[:, None, None]
    comps = rng.standard_normal((rank, 1, m, 3))
    out = sum(np.sin((k + 1) * np.pi * t) * comps[k] for k in range(rank))
    return 0.01 * out + 1e-4 * rng.standard_normal((F, m, 3))


@pytest.mark.parametrize("space", [SHAPE_SPACE, TRAJECTORY_SPACE])
def test_a_fitter_extended_to_its_own_points_fits_the_same_model(space):
    E = _remainder()
    fitter = GramResidualModelFitter(E, space, 8)
    a, b = fitter.fit(3, 1e-4), fitter.extended(E).fit(3, 1e-4)
    for part in ("mean", "basis", "weights", "weight_exponents"):
        assert np.array_equal(getattr(a, part), getattr(b, part)), part


@pytest.mark.parametrize("space, rank", [(SHAPE_SPACE, 3), (TRAJECTORY_SPACE, 9)])
def test_a_sample_factorisation_extends_to_the_points_it_did_not_see(space, rank):
    """Fitted on every fourth point, extended to all: a model of every point whose error there is
    about that of a model fitted to all of them (and far below the remainder itself). (Trajectory
    space shares a point's weights between x, y and z: three components per shape component.)"""
    E = _remainder()
    F, m, _ = E.shape
    sampled = GramResidualModelFitter(np.ascontiguousarray(E[:, ::4]), space, 16)
    extended = sampled.extended(E).fit(rank, 1e-4)
    full = GramResidualModelFitter(E, space, 16).fit(rank, 1e-4)
    assert extended.basis.shape == full.basis.shape and extended.weights.shape == full.weights.shape

    def error(model):
        return float(np.abs(model.positions(0, F) - E).max())

    assert error(extended) <= 2.0 * error(full) + 1e-4 < 0.1 * float(np.abs(E).max())


class _Fit(ModelledFit):
    """A fit whose measured estimate is given (what :meth:`refined_estimate` would measure)."""

    def __init__(self, estimate, model_part, measured):
        self.estimate, self.model_part, self._measured = estimate, model_part, measured

    def refined_estimate(self, neighbours=None):
        return self._measured


def test_near_ties_are_ranked_again_by_their_measured_models(monkeypatch):
    monkeypatch.setattr(pipeline, "SEARCH_THREADS", 1)
    # the search's estimates: A (100) just ahead of B (101); measured on every point, B's model is smaller
    a = (100.0, 0, _Fit(80.0, 60.0, 85.0))  # coefficients 20 + measured 85 = 105
    b = (101.0, 1, _Fit(90.0, 70.0, 70.0))  # coefficients 11 + measured 70 = 81
    tied = pipeline._refine_near_ties([a, b], None)
    assert [i for _, i, _ in tied] == [1, 0] and [r[0] for r in tied] == [81.0, 105.0]
    # a tie with a fit the search could not measure (or no residual model) keeps the search's order
    assert pipeline._refine_near_ties([a, (101.0, 1, _Fit(90.0, math.nan, 70.0))], None) is None
    assert pipeline._refine_near_ties([a, (101.0, 1, None)], None) is None


def test_ranks_are_searched_at_each_of_the_policys_first_step_fractions(monkeypatch):
    """Rank and step interact (a finer step can favour a lower rank): the default level searches the
    ranks at its first two step fractions, a level with ``rank_search_fractions=1`` at the first only
    (then the other fractions at the best rank alone)."""
    import dataclasses

    from vhma.encoder import search
    from vhma.encoder.options import effort_policy

    calls: list[tuple[int, float]] = []
    fit = GramResidualModelFitter.fit

    def spy(self, rank, step):
        calls.append((rank, step))
        return fit(self, rank, step)

    monkeypatch.setattr(GramResidualModelFitter, "fit", spy)
    E = _remainder(F=40, m=800, rank=6)
    policy = effort_policy(5)
    assert policy.rank_search_fractions == 2
    tried = {}
    for n in (1, 2):
        calls.clear()
        search.search_residual_model_modelled(E, 1e-4, 8, True, dataclasses.replace(policy, rank_search_fractions=n))
        tried[n] = set(calls)
    for n, pairs in tried.items():
        for space, fractions in ((SHAPE_SPACE, search.SHAPE_STEP_FRACTIONS),
                                 (TRAJECTORY_SPACE, search.RESIDUAL_MODEL_STEP_FRACTIONS)):
            ranks_at = [{r for r, s in pairs if math.isclose(s, f * search.basis_step(1e-4, space, r))}
                        for f in fractions[:2]]
            # a rank loop visits several ranks; the second fraction sees them only where searched there
            assert len(ranks_at[0]) >= 3, (n, space)
            assert (len(ranks_at[1]) >= 3) == (n == 2), (n, space, ranks_at)


def test_the_modelled_ranks_end_at_the_largest_rank_the_remainder_allows():
    """The rank list steps over a remainder's largest rank (few frames: 3 F trajectory values per point);
    that rank is tried itself (a complete basis can be the best model), and none above it."""
    from vhma.encoder.search import MODELLED_RANKS, modelled_ranks

    assert modelled_ranks(27) == [2, 4, 8, 16, 24, 27]
    assert modelled_ranks(64) == [r for r in MODELLED_RANKS if r <= 64]
    assert modelled_ranks(1) == [1]
    for top in range(1, 300):
        ranks = modelled_ranks(top)
        assert ranks[-1] == top and ranks == sorted(set(ranks))


def test_a_few_frames_remainder_is_searched_up_to_its_complete_trajectory_basis(monkeypatch):
    """Nine frames: the trajectory space has 27 values a point; rank 27 is among the ranks tried."""
    from vhma.encoder import search
    from vhma.encoder.options import effort_policy

    ranks: set[int] = set()
    fit = GramResidualModelFitter.fit

    def spy(self, rank, step):
        if self.space == TRAJECTORY_SPACE:
            ranks.add(rank)
        return fit(self, rank, step)

    monkeypatch.setattr(GramResidualModelFitter, "fit", spy)
    rng = np.random.default_rng(3)
    E = 0.01 * rng.standard_normal((9, 700, 3))  # full-rank trajectories: every rank pays
    search.search_residual_model_modelled(E, 1e-3, 9, True, effort_policy(5))
    assert 27 in ranks and max(ranks) == 27


def test_a_rank_scan_stops_two_ranks_after_its_best():
    """The rank scan keeps the smallest size below the no-model size and stops once two ranks after
    its best are worse; with nothing below, the no-model entry comes back."""
    from vhma.encoder.search import _scan_ranks

    sizes = {2: 90.0, 4: 80.0, 8: 70.0, 16: 75.0, 24: 76.0, 32: 10.0}
    seen = []

    def cost(rank):
        seen.append(rank)
        return (sizes[rank], rank, 0.5)

    assert _scan_ranks(list(sizes), cost, 100.0) == (70.0, 8, 0.5)
    assert seen == [2, 4, 8, 16, 24]  # 32 (smaller still) is never reached: the scan stopped
    seen.clear()
    assert _scan_ranks([8, 4, 2], cost, 100.0) == (70.0, 8, 0.5)  # downwards from a start
    assert seen == [8, 4, 2]
    assert _scan_ranks(list(sizes), cost, 5.0) == (5.0, 0, 0.0)


def test_levels_one_to_four_each_add_one_thing_to_the_level_below(monkeypatch):
    """Levels 1-4 code the best estimated residual model of each space on the sampled points (level 4:
    the two best), level 2 adds the near ties, level 3 a higher zstd level; all four read more frame
    groups than the default level's estimates and search ranks above 64."""
    import dataclasses

    from vhma.encoder import search
    from vhma.encoder.options import LOW_LEVEL_RESIDUAL_MODEL_RANK, LOW_LEVEL_SEARCH_GROUPS, effort_policy

    levels = {e: effort_policy(e) for e in (1, 2, 3, 4, 5)}
    assert [levels[e].sampled_finalists for e in (1, 2, 3, 4)] == [1, 1, 1, 2]
    assert [levels[e].close_estimate is not None for e in (1, 2, 3, 4)] == [False, True, True, True]
    assert [levels[e].max_zstd_level for e in (1, 2, 3, 4)] == [3, 3, 6, 6]
    assert all(levels[e].search_groups == LOW_LEVEL_SEARCH_GROUPS > levels[5].search_groups for e in (1, 2, 3, 4))
    assert all(levels[e].max_residual_model_rank == LOW_LEVEL_RESIDUAL_MODEL_RANK > 64 for e in (1, 2, 3, 4))
    # (each difference in one field: replacing it gives the level below)
    assert dataclasses.replace(levels[2], effort=1, close_estimate=None) == levels[1]
    assert dataclasses.replace(levels[3], effort=2, max_zstd_level=3) == levels[2]
    assert dataclasses.replace(levels[4], effort=3, sampled_finalists=1) == levels[3]
    packed = search._packed_bytes
    coded: list[int] = []

    def spy(model, nb):
        coded.append(model.rank)
        return packed(model, nb)

    monkeypatch.setattr(search, "_packed_bytes", spy)
    E = _remainder(F=40, m=800, rank=6)
    counts = {}
    for effort in (1, 4):
        coded.clear()
        base, found = search.search_residual_model_modelled(E, 1e-4, 8, True, levels[effort])
        counts[effort] = len(coded)
        assert found and all(math.isfinite(size) for size, _ in found)
    assert 1 <= counts[1] <= 2 and counts[1] < counts[4] <= 4  # per space searched: one, then two
    coded.clear()
    search.search_residual_model_modelled(E, 1e-4, 8, True, dataclasses.replace(levels[1], sampled_finalists=0))
    assert not coded


def test_the_estimates_read_the_policys_count_of_frame_groups_spread_over_the_sequence():
    """400 frames in groups of 32: 13 groups, the last of 16 frames; the estimate reads the asked count
    of whole groups, the first and the last among them, and scales their bytes up to 400 frames."""
    from vhma.encoder.search import SEARCH_GROUPS, ResidualSample

    for groups in (SEARCH_GROUPS, 8):
        sample = ResidualSample(400, 3000, 32, groups=groups)
        starts = sample.frames[np.cumsum([0] + sample.lengths[:-1])]
        assert len(sample.lengths) == groups and starts[0] == 0 and starts[-1] == 384
        assert np.all(np.diff(starts) > 0) and np.all(starts % 32 == 0)  # distinct groups, whole ones
        assert sample.lengths == [32] * (groups - 1) + [16]
        assert sample.point_scale == 1.0 and sample.scale == 400 / (32 * (groups - 1) + 16)
    short = ResidualSample(64, 3000, 32, groups=8)  # fewer groups than asked: all of them
    assert short.frames.tolist() == list(range(64))
    assert ResidualSample(400, 3000, 32, groups=1).lengths == [32, 16]  # never fewer than the two ends


def test_a_model_too_cheap_for_a_context_block_is_sized_as_integer_blocks():
    """Many rows that code into a few bytes exceed a context block's row bound (a large, smooth
    model): the estimate of its bytes, on every point, is then that of the integer blocks the
    encoder codes it as (it failed with no size at all before)."""
    from vhma.encoder.search import CODED_LEVEL, _packed_bytes
    from vhma.format.residual_model import ResidualModel
    from vhma.format.residuals import earlier_neighbours

    m, F = 20000, 8
    weights = np.zeros((m, 1), dtype=np.int64)
    weights[::997] = 1
    basis = np.ones((1, F, 3), dtype=np.int64)
    model = ResidualModel(1e-3, np.zeros(1, dtype=np.int64), np.zeros((F, 3), dtype=np.int64), basis, weights,
                          TRAJECTORY_SPACE)
    faces = np.stack([np.arange(m - 2), np.arange(1, m - 1), np.arange(2, m)], axis=1)
    neighbours = earlier_neighbours(m, faces, None)
    model.prediction, model.context, model.geometry = 0, 1, 0
    with pytest.raises(ValueError):
        model.pack(CODED_LEVEL, neighbours)
    expected = []
    for model.prediction in (0, 1):
        model.context = 0
        expected.append(len(model.pack(CODED_LEVEL, neighbours)))
    assert _packed_bytes(model, neighbours) == min(expected)

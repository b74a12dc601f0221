"""The rest-pose candidate's residual-model search, begun beside the cage: the same file, no thread left."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import vhma
import vhma.encoder.pipeline as pipeline
from vhma.synthetic import bending_tube


@pytest.fixture(scope="module")
def tube():
    return bending_tube(n_frames=40, rings=30, segments=12)  # at least REST_MIN_FRAMES: a rest candidate


def _rest_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("vhma-rest")]


def _decoded(data: bytes, tmp_path, name: str):
    path = tmp_path / name
    path.write_bytes(data)
    return vhma.open(path)


def test_the_early_search_makes_the_same_model_within_the_bound(tube, monkeypatch, tmp_path):
    """Its remainder is the frames less the decoded reference, which the rest pose's coefficients
    reconstruct to rounding: the same model, a file of the same size to a few bytes (a value at a
    rounding boundary may go either way), every point within the bound, the same bytes every time."""
    begun = []
    real = pipeline._RestPoseSearch.__init__

    def recording(self, *args, **kwargs):
        begun.append(self)
        real(self, *args, **kwargs)

    monkeypatch.setattr(pipeline._RestPoseSearch, "__init__", recording)
    early, report = pipeline.encode_bytes(tube, max_error="0.05%")
    assert len(begun) == 1  # (it ran)
    assert pipeline.encode_bytes(tube, max_error="0.05%")[0] == early
    monkeypatch.setattr(pipeline._RestPoseSearch, "applies", staticmethod(lambda *args: False))
    late, _ = pipeline.encode_bytes(tube, max_error="0.05%")
    assert not _rest_threads()
    f, g = _decoded(early, tmp_path, "early.vhma"), _decoded(late, tmp_path, "late.vhma")
    assert f.info()["coefficient_model"] == g.info()["coefficient_model"] == "rest"
    assert f.info()["residual_model"] == g.info()["residual_model"]
    assert abs(len(early) - len(late)) <= 0.01 * len(late)
    assert np.linalg.norm(f.frames() - tube.frames, axis=2).max() <= report.max_error_bound


@pytest.mark.parametrize("options", [{"effort": 9}, {"coefficient_model": "direct"}, {"residuals": False}])
def test_it_begins_only_where_the_rest_candidate_is_searched_by_the_model(tube, options):
    assert not pipeline._RestPoseSearch.applies(pipeline.EncodeOptions(**options), 1.0 if options.get(
        "residuals", True) else None, tube.n_frames)
    assert pipeline._RestPoseSearch.applies(pipeline.EncodeOptions(), 1.0, tube.n_frames)
    assert not pipeline._RestPoseSearch.applies(pipeline.EncodeOptions(), 1.0, pipeline.REST_MIN_FRAMES - 1)


def test_an_encode_that_fails_after_the_reference_leaves_no_thread(tube, monkeypatch):
    begun = []
    real = pipeline._RestPoseSearch.__init__

    def recording(self, *args, **kwargs):
        begun.append(self)
        real(self, *args, **kwargs)

    def broken(*args, **kwargs):
        raise RuntimeError("the basis failed")

    monkeypatch.setattr(pipeline._RestPoseSearch, "__init__", recording)
    monkeypatch.setattr(pipeline, "_draco_cage", broken)
    monkeypatch.setattr(pipeline, "HarmonicBasis", broken)
    with pytest.raises(RuntimeError, match="the basis failed"):
        pipeline.encode_bytes(tube, max_error="0.05%")
    assert len(begun) == 1  # (the search had begun when the basis failed)
    assert not _rest_threads()


def test_a_model_fitted_ahead_is_the_one_a_call_fits(tube, monkeypatch):
    from vhma.encoder.options import effort_policy
    from vhma.encoder.quantize import ResidualModelFitter
    from vhma.encoder.search import search_residual_model_modelled

    def best_fit():
        _, found = search_residual_model_modelled(tube.frames - tube.reference, 1e-3, 32, True, effort_policy(5))
        assert found
        return found[0][1]

    ahead, fresh = best_fit(), best_fit()  # (the search is deterministic: two equal fits)
    ahead.prefit()
    fits = []
    real = ResidualModelFitter.fit
    monkeypatch.setattr(ResidualModelFitter, "fit", lambda self, *a, **k: fits.append(1) or real(self, *a, **k))
    first = ahead()
    assert not fits  # the call fitted nothing: it took the model fitted ahead
    direct = fresh()
    assert fits
    for name in ("mean", "basis", "weights", "weight_exponents"):
        assert np.array_equal(getattr(first, name), getattr(direct, name))
    second = ahead()  # only the first call takes the model fitted ahead
    assert second is not first and np.array_equal(second.weights, first.weights)

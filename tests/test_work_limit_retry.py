"""The basis work limit at encode time: a generated cage too large for a small file is made smaller."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import vhma
import vhma.encoder.pipeline as pipeline
import vhma.format.limits as limits
from vhma.errors import InvalidInputError
from vhma.synthetic import bending_tube


@pytest.fixture
def strict_limit(monkeypatch):
    """A basis work limit of 2 terms per critical byte and no floor (the format's is 1024 and 2^20):
    a small tube then meets it as a large shape at a coarse bound meets the real one."""
    monkeypatch.setattr(limits, "BASIS_WORK_FLOOR", 0)  # (the decoder's check and the encoder's retry
    monkeypatch.setattr(limits, "BASIS_WORK_PER_BYTE", 2)  # read the limit in one place)


def test_a_generated_cage_is_made_again_smaller(strict_limit, tmp_path):
    seq = bending_tube(n_frames=4, rings=24, segments=12)
    path = tmp_path / "tube.vhma"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = vhma.encode(seq, path, max_error="1%")
    assert any("cage of at most" in str(w.message) for w in caught)
    f = vhma.open(path)  # the decoder, under the same limit, reads it
    critical = sum(size for kind, size in f.chunk_sizes().items() if kind == "header" or kind[0].isupper())
    assert f.n_points * f.header.n_functions <= 2 * critical
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= report.max_error_bound
    assert report.cage_faces < pipeline.default_cage_faces(seq.n_points)


def test_a_cage_the_user_chose_is_refused_with_advice(strict_limit, tmp_path):
    seq = bending_tube(n_frames=4, rings=24, segments=12)
    with pytest.raises(InvalidInputError, match="smaller cage"):
        vhma.encode(seq, tmp_path / "tube.vhma", max_error="1%", cage_faces=pipeline.default_cage_faces(seq.n_points))
    assert not (tmp_path / "tube.vhma").exists()


def test_the_cage_is_made_smaller_again_while_the_file_still_needs_it(tmp_path, monkeypatch):
    """A retry's smaller cage makes a smaller file, which may justify less: the next retry goes on from
    the budget the retry set (it is not the caller's), each from the latest refusal."""
    real, real_reference = pipeline._encode_prepared, pipeline.coded_reference
    # two refusals as a 20,000-point shape would meet them: on 100 faces (150 functions, 1,000 bytes),
    # then on the retry's cage (120 functions, 800 bytes)
    refusals = [pipeline.BasisWorkRefused("refused", 20000, 150, 100, 1000)]
    refusals.append(pipeline.BasisWorkRefused("refused", 20000, 120, refusals[0].smaller_budget(), 800))
    budgets, references = [], []

    def refused_twice(prep, point_order, path, options, timings, t_start):
        budgets.append(options.cage_faces)
        if len(budgets) <= len(refusals):
            raise refusals[len(budgets) - 1]
        return real(prep, point_order, path, options, timings, t_start)

    def counted(*args, **kwargs):
        references.append(1)
        return real_reference(*args, **kwargs)

    monkeypatch.setattr(pipeline, "_encode_prepared", refused_twice)
    monkeypatch.setattr(pipeline, "coded_reference", counted)
    seq = bending_tube(n_frames=3, rings=10, segments=8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vhma.encode(seq, tmp_path / "tube.vhma", max_error="1%")
    assert budgets == [None, refusals[0].smaller_budget(), refusals[1].smaller_budget()]
    assert 4 <= budgets[2] < budgets[1] < 100
    assert references == [1]  # the reference coded once: only the stages from the cage on are made again
    assert sum("cage of at most" in str(w.message) for w in caught) == 2
    vhma.open(tmp_path / "tube.vhma").frames()


def test_the_memory_bounded_encoder_makes_its_generated_cage_smaller_too(strict_limit, tmp_path, monkeypatch):
    """The encoder for inputs beyond the memory budget meets the same limit the same way: a generated
    cage is made again with fewer faces (with the warning, at the caller's line), a chosen one refused."""
    import vhma.encoder.bounded as bounded

    seq = bending_tube(n_frames=4, rings=24, segments=12)
    path = tmp_path / "tube.vhma"
    scans, references = [], []
    real_scan, real_reference = bounded._scan, bounded.coded_reference
    monkeypatch.setattr(bounded, "_scan", lambda *a: (scans.append(1), real_scan(*a))[1])
    monkeypatch.setattr(bounded, "coded_reference", lambda *a: (references.append(1), real_reference(*a))[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = vhma.encode(seq, path, max_error="1%", bounded=True)
    retries = [w for w in caught if "cage of at most" in str(w.message)]
    assert retries and all(w.filename == __file__ for w in retries)
    assert scans == [1] and references == [1]  # the input read and the reference coded once
    assert report.cage_faces < pipeline.default_cage_faces(seq.n_points)
    f = vhma.open(path)
    critical = sum(size for kind, size in f.chunk_sizes().items() if kind == "header" or kind[0].isupper())
    assert f.n_points * f.header.n_functions <= 2 * critical
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= report.max_error_bound
    with pytest.raises(InvalidInputError, match="smaller cage"):
        vhma.encode(seq, tmp_path / "chosen.vhma", max_error="1%", bounded=True,
                    cage_faces=pipeline.default_cage_faces(seq.n_points))
    assert not (tmp_path / "chosen.vhma").exists()


def test_the_in_memory_retry_warns_at_the_callers_line(strict_limit, tmp_path):
    seq = bending_tube(n_frames=4, rings=24, segments=12)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vhma.encode(seq, tmp_path / "tube.vhma", max_error="1%")
    retries = [w for w in caught if "cage of at most" in str(w.message)]
    assert retries and all(w.filename == __file__ for w in retries)

"""The corpus helper: locating the corpus, the catalogue, libigl .dmat, the LBS-baked elephant."""

from __future__ import annotations

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.io.corpus import corpus_dir, corpus_sequences, load_corpus_sequence, read_dmat


def test_corpus_dir_env(tmp_path, monkeypatch):
    monkeypatch.setenv("VHMA_CORPUS", str(tmp_path))
    assert corpus_dir() == tmp_path
    with pytest.raises(InvalidInputError, match="corpus archive missing"):
        load_corpus_sequence("horse-gallop")
    with pytest.raises(InvalidInputError, match="unknown corpus sequence 'zebra'.*horse-gallop"):
        load_corpus_sequence("zebra")


def test_catalogue_names():
    names = set(corpus_sequences())
    assert {"horse-gallop", "horse-collapse", "horse-poses", "elephant-poses", "cat-poses", "lion-poses",
            "face-poses", "chicken-crossing", "cow-elastic-pcow", "dance-pdance"} <= names


def test_read_dmat_ascii_and_binary(tmp_path):
    m = np.arange(6.0).reshape(2, 3)  # 2 rows, 3 columns
    (tmp_path / "a.dmat").write_text("3 2\n" + "\n".join(str(v) for v in m.T.reshape(-1)) + "\n")
    np.testing.assert_array_equal(read_dmat(tmp_path / "a.dmat"), m)
    (tmp_path / "b.dmat").write_bytes(b"0 0\n3 2\n" + m.T.astype("<f8").tobytes())
    np.testing.assert_array_equal(read_dmat(tmp_path / "b.dmat"), m)
    (tmp_path / "c.dmat").write_bytes(b"0 0\n3 2\n" + bytes(8))
    with pytest.raises(InvalidInputError, match="malformed"):
        read_dmat(tmp_path / "c.dmat")


@pytest.mark.corpus
def test_corpus_elephant_lbs(corpus):
    seq = load_corpus_sequence("elephant-lbs", corpus)
    assert seq.frames.shape == (457, 6034, 3) and seq.faces.shape == (12064, 3)
    np.testing.assert_allclose(seq.frames[0], seq.reference, atol=1e-9)  # frame 0: identity bones
    edges = seq.faces[:, :2]
    rest = np.linalg.norm(np.diff(seq.reference[edges], axis=1)[:, 0], axis=1)
    moved = np.linalg.norm(np.diff(seq.frames[300][edges], axis=1)[:, 0], axis=1)
    assert abs(np.median(moved / rest) - 1) < 1e-3  # near-rigid bones: edge lengths kept
    diag = np.linalg.norm(np.ptp(seq.reference, axis=0))
    assert np.abs(seq.frames[300] - seq.reference).max() > 0.2 * diag  # and it really moves


@pytest.mark.corpus
def test_corpus_cesium_man_entry(corpus):
    seq = load_corpus_sequence("cesium-man", corpus)
    assert seq.frames.shape == (61, 3273, 3)

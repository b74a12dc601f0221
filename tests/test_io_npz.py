"""``.npz`` sequences: full round trip, metadata without pickle, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence


def test_round_trip_everything(tmp_path):
    rng = np.random.default_rng(0)
    seq = Sequence(
        frames=rng.normal(size=(3, 6, 3)), reference=rng.normal(size=(6, 3)), faces=[[0, 1, 2]],
        tets=[[0, 1, 2, 3]], polygons=(np.array([0, 1, 2, 3, 4, 5, 0]), np.array([0, 4, 7])),
        components=[0, 4, 6], fps=24.0, metadata={"component_names": json.dumps(["a", "b"])},
    )
    save_sequence(seq, tmp_path / "s.npz")
    back = load_sequence(tmp_path / "s.npz")
    for name in ("frames", "reference", "faces", "tets", "components"):
        np.testing.assert_array_equal(getattr(back, name), getattr(seq, name))
    np.testing.assert_array_equal(back.polygons[0], seq.polygons[0])
    np.testing.assert_array_equal(back.polygons[1], seq.polygons[1])
    assert back.fps == 24.0 and back.metadata == seq.metadata


def test_refusals(tmp_path):
    np.savez(tmp_path / "nof.npz", faces=np.zeros((1, 3)))
    with pytest.raises(InvalidInputError, match="no 'frames'"):
        load_sequence(tmp_path / "nof.npz")
    np.savez(tmp_path / "obj.npz", frames=np.array([object()], dtype=object))
    with pytest.raises(InvalidInputError, match="obj.npz"):
        load_sequence(tmp_path / "obj.npz")  # pickled objects are never loaded
    np.savez(tmp_path / "meta.npz", frames=np.zeros((1, 2, 3)), metadata=np.array("[1, 2]"))
    with pytest.raises(InvalidInputError, match="metadata"):
        load_sequence(tmp_path / "meta.npz")

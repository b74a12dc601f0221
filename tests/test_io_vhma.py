"""``.vhma`` through the format registry: save_sequence encodes, load_sequence decodes."""

from __future__ import annotations

import numpy as np

from vhma.cage.boxes import box_cage
from vhma.io.registry import load_sequence, save_sequence
from vhma.synthetic import bending_tube


def test_vhma_round_trip_through_registry(tmp_path):
    seq = bending_tube(n_frames=4, rings=8, segments=8)
    diag = float(np.linalg.norm(np.ptp(seq.frames.reshape(-1, 3), axis=0)))
    pts = np.concatenate([seq.frames.reshape(-1, 3), seq.reference])
    cage = box_cage(pts.min(0) - 0.1 * diag, pts.max(0) + 0.1 * diag, divisions=2)
    save_sequence(seq, tmp_path / "t.vhma", max_error=1e-3 * diag, cage=cage)
    back = load_sequence(tmp_path / "t.vhma")
    assert back.frames.shape == seq.frames.shape
    np.testing.assert_array_equal(back.faces, seq.faces)
    assert np.linalg.norm(back.frames - seq.frames, axis=2).max() <= 1e-3 * diag
    part = load_sequence(tmp_path / "t.vhma", frames=(1, 3))
    np.testing.assert_array_equal(part.frames, back.frames[1:3])

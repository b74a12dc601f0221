"""The frame groups coded two at a time: the same file as one at a time, and no group thread left."""

from __future__ import annotations

import threading

import numpy as np

import vhma
import vhma.encoder.pipeline as pipeline
from vhma.synthetic import bending_tube


def test_groups_coded_at_once_make_the_same_bytes(monkeypatch, tmp_path):
    # (level 1 codes one candidate: its groups two at a time)
    seq = bending_tube(n_frames=40, rings=20, segments=10)  # five groups of eight frames
    threads = []
    real = pipeline._code_streams

    def recording(*args, **kwargs):
        threads.append(kwargs.get("threads", 1))
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "_code_streams", recording)
    report = vhma.encode(seq, tmp_path / "together.vhma", max_error="0.05%", frames_per_group=8, effort=1)
    assert max(threads) == pipeline.SEARCH_THREADS > 1  # (the chosen candidate's groups were coded at once)
    assert not [t for t in threading.enumerate() if t.name.startswith("vhma-group")]
    monkeypatch.setattr(pipeline, "PARALLEL_GROUP_BYTES", 0)  # every group one after the other
    vhma.encode(seq, tmp_path / "alone.vhma", max_error="0.05%", frames_per_group=8, effort=1)
    assert (tmp_path / "together.vhma").read_bytes() == (tmp_path / "alone.vhma").read_bytes()
    frames = vhma.open(tmp_path / "together.vhma").frames()
    assert np.linalg.norm(frames - seq.frames, axis=2).max() <= report.max_error_bound

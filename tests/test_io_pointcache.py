"""PC2 and MDD point caches: byte layouts built by hand from the public specifications, round trips."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from vhma.errors import InvalidInputError, TruncatedError
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence


def _frames(f=3, m=4, seed=0):
    return np.random.default_rng(seed).normal(size=(f, m, 3)).astype(np.float32).astype(np.float64)


def test_pc2_bytes_match_spec(tmp_path):
    frames = _frames()
    save_sequence(Sequence(frames=frames), tmp_path / "a.pc2")
    expected = b"POINTCACHE2\0" + struct.pack("<iiffi", 1, 4, 0.0, 1.0, 3)
    expected += struct.pack("<36f", *frames.reshape(-1))
    assert (tmp_path / "a.pc2").read_bytes() == expected


def test_pc2_read_handmade(tmp_path):
    pts = [float(i) for i in range(2 * 2 * 3)]
    raw = b"POINTCACHE2\0" + struct.pack("<iiffi", 1, 2, 10.0, 0.5, 2) + struct.pack("<12f", *pts)
    (tmp_path / "h.pc2").write_bytes(raw)
    seq = load_sequence(tmp_path / "h.pc2", fps=24)
    np.testing.assert_array_equal(seq.frames, np.arange(12.0).reshape(2, 2, 3))
    assert seq.fps == 24 and seq.metadata["start_frame"] == 10.0 and seq.metadata["sample_rate"] == 0.5
    assert seq.faces is None  # PC2 carries no connectivity
    save_sequence(seq, tmp_path / "again.pc2")
    assert (tmp_path / "again.pc2").read_bytes() == raw  # header fields carried through


def test_mdd_bytes_match_spec(tmp_path):
    frames = _frames()
    save_sequence(Sequence(frames=frames, fps=25.0), tmp_path / "a.mdd")
    expected = struct.pack(">ii", 3, 4) + struct.pack(">3f", 0.0, 1 / 25, 2 / 25)
    expected += struct.pack(">36f", *frames.reshape(-1))
    assert (tmp_path / "a.mdd").read_bytes() == expected
    back = load_sequence(tmp_path / "a.mdd")
    assert back.fps == 25.0
    np.testing.assert_array_equal(back.frames, frames)


def test_mdd_blender_rest_block(tmp_path):
    rest, frames = _frames(1, 2, 1)[0], _frames(2, 2, 2)
    raw = struct.pack(">ii", 2, 2) + struct.pack(">2f", 0.0, 0.5)
    raw += struct.pack(">6f", *rest.reshape(-1)) + struct.pack(">12f", *frames.reshape(-1))
    (tmp_path / "b.mdd").write_bytes(raw)
    seq = load_sequence(tmp_path / "b.mdd")
    np.testing.assert_array_equal(seq.frames, frames)
    np.testing.assert_array_equal(seq.reference, rest)
    assert seq.fps == 2.0


@pytest.mark.parametrize("ext", [".pc2", ".mdd"])
def test_round_trip_with_faces_from_mesh(tmp_path, ext):
    frames = _frames(5, 6, 3)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    save_sequence(Sequence(frames=frames, faces=faces), tmp_path / "mesh", format="obj-sequence")
    save_sequence(Sequence(frames=frames), tmp_path / f"c{ext}")
    mesh = tmp_path / "mesh" / "frame_0001.obj"
    seq = load_sequence(tmp_path / f"c{ext}", faces=mesh)
    np.testing.assert_array_equal(seq.frames, frames)
    np.testing.assert_array_equal(seq.faces, faces)
    seq2 = load_sequence(tmp_path / f"c{ext}", reference=mesh)
    np.testing.assert_array_equal(seq2.faces, faces)
    np.testing.assert_array_equal(seq2.reference, frames[0])
    with pytest.raises(InvalidInputError, match="points"):
        load_sequence(tmp_path / f"c{ext}", reference=np.zeros((5, 3)))


def test_float64_rounded_to_float32(tmp_path):
    frames = np.random.default_rng(4).normal(size=(2, 3, 3))
    save_sequence(Sequence(frames=frames), tmp_path / "r.pc2")
    back = load_sequence(tmp_path / "r.pc2")
    np.testing.assert_array_equal(back.frames, frames.astype(np.float32))


@pytest.mark.parametrize("ext", [".pc2", ".mdd"])
def test_truncated_and_trailing_refused(tmp_path, ext):
    save_sequence(Sequence(frames=_frames()), tmp_path / f"t{ext}")
    raw = (tmp_path / f"t{ext}").read_bytes()
    for cut in (0, 5, len(raw) // 2, len(raw) - 1):
        (tmp_path / f"x{ext}").write_bytes(raw[:cut])
        with pytest.raises((TruncatedError, InvalidInputError)):
            load_sequence(tmp_path / f"x{ext}")
    (tmp_path / f"x{ext}").write_bytes(raw + b"\0")
    with pytest.raises(InvalidInputError, match="bytes"):
        load_sequence(tmp_path / f"x{ext}")


def test_bad_headers_refused(tmp_path):
    (tmp_path / "s.pc2").write_bytes(b"POINTCACHE3\0" + bytes(20))
    with pytest.raises(InvalidInputError, match="signature"):
        load_sequence(tmp_path / "s.pc2")
    (tmp_path / "v.pc2").write_bytes(b"POINTCACHE2\0" + struct.pack("<iiffi", 2, 1, 0, 1, 1) + bytes(12))
    with pytest.raises(InvalidInputError, match="version 2"):
        load_sequence(tmp_path / "v.pc2")
    (tmp_path / "n.mdd").write_bytes(struct.pack(">ii", 1 << 30, 1 << 30))
    with pytest.raises(InvalidInputError, match="impossible"):
        load_sequence(tmp_path / "n.mdd")

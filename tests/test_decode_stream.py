"""Decoding group by group (`vhma decode big.vhma -o out.pc2|.mdd|.npz`): the frames written equal the
all-at-once decode, and neither the decoder's iterator nor the frames writers hold a group once the next
one is decoded."""

from __future__ import annotations

import weakref

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import bounding_box_cage
from vhma.cli.main import main
from vhma.errors import InvalidInputError
from vhma.io.npz import write_npz
from vhma.io.registry import load_sequence, save_frames
from vhma.synthetic import bending_tube


@pytest.fixture(scope="module")
def encoded(tmp_path_factory):
    """A 10-frame tube in groups of 4 (three groups, the last one short)."""
    folder = tmp_path_factory.mktemp("stream")
    seq = bending_tube(n_frames=10, rings=6, segments=6)
    path = folder / "tube.vhma"
    vhma.encode(seq, path, max_error="0.05%", cage=bounding_box_cage(seq.frames.reshape(-1, 3)),
                frames_per_group=4, effort=1)
    return path


def _root(array: np.ndarray) -> np.ndarray:
    while isinstance(array.base, np.ndarray):
        array = array.base
    return array


def test_iter_frames_equals_frames_and_lets_each_group_go(encoded):
    f = vhma.open(encoded)
    whole = f.frames()
    assert np.array_equal(np.concatenate(list(f.iter_frames()), axis=0), whole)
    assert np.array_equal(np.concatenate(list(f.iter_frames(3, 9)), axis=0), whole[3:9])
    assert [b.shape[0] for b in f.iter_frames(3, 9)] == [1, 4, 1]
    assert list(f.iter_frames(5, 5)) == []
    blocks = f.iter_frames()
    previous = None
    for _ in range(3):
        block = next(blocks)
        if previous is not None:
            assert previous() is None  # the iterator let the previous group go
        previous = weakref.ref(_root(block))
        del block
    with pytest.raises(InvalidInputError, match="outside"):
        next(f.iter_frames(0, 11))


@pytest.mark.parametrize("suffix", [".pc2", ".mdd", ".npz"])
def test_decode_writes_the_all_at_once_frames(encoded, tmp_path, suffix):
    f = vhma.open(encoded)
    out = tmp_path / f"out{suffix}"
    assert main(["decode", str(encoded), "-o", str(out)]) == 0
    got = load_sequence(out).frames
    whole = f.frames()
    if suffix == ".npz":
        assert np.array_equal(got, whole)
        gathered = tmp_path / "gathered.npz"
        write_npz(f.to_sequence(), gathered)
        a, b = np.load(out), np.load(gathered)
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            assert np.array_equal(a[name], b[name]), name
    else:
        assert np.array_equal(got, whole.astype(np.float32))
    part = tmp_path / f"part{suffix}"
    assert main(["decode", str(encoded), "-o", str(part), "--frames", "3:9"]) == 0
    assert np.array_equal(load_sequence(part).frames, got[3:9])


@pytest.mark.parametrize("suffix", [".pc2", ".mdd", ".npz"])
def test_frames_writers_hold_one_block(tmp_path, suffix):
    template = bending_tube(n_frames=1, rings=4, segments=4)
    m = template.n_points
    rng = np.random.default_rng(0)
    made = []

    def blocks():
        for _ in range(4):
            assert all(r() is None for r in made)  # every earlier block already written and dropped
            block = rng.standard_normal((3, m, 3))
            made.append(weakref.ref(block))
            yield block
            del block

    save_frames(template, blocks(), 12, tmp_path / f"x{suffix}")
    assert load_sequence(tmp_path / f"x{suffix}").n_frames == 12


def test_frames_writers_refuse_a_wrong_count_and_write_nothing(tmp_path):
    template = bending_tube(n_frames=1, rings=4, segments=4)
    block = np.zeros((2, template.n_points, 3))
    for suffix in (".pc2", ".npz"):
        with pytest.raises(InvalidInputError, match="declared"):
            save_frames(template, [block, block], 5, tmp_path / f"short{suffix}")
        with pytest.raises(InvalidInputError, match="declared"):
            save_frames(template, [block, block], 3, tmp_path / f"long{suffix}")
    assert list(tmp_path.iterdir()) == []


def test_a_small_memory_budget_decodes_in_point_chunks(encoded, tmp_path):
    whole = vhma.open(encoded).frames()
    f = vhma.open(encoded, memory="4k")  # far below the basis matrix: chunks of a few points
    chunked = f.frames()
    assert f._phi is None  # the basis matrix was never held whole
    recon = f._reconstructor()
    assert recon.Phi.chunk < f.n_points
    np.testing.assert_allclose(chunked, whole, rtol=0, atol=1e-12)
    out = tmp_path / "chunked.pc2"
    assert main(["decode", str(encoded), "-o", str(out), "--memory", "4k"]) == 0
    np.testing.assert_allclose(load_sequence(out).frames, whole.astype(np.float32), rtol=0, atol=1e-6)
    assert main(["decode", str(encoded), "-o", str(out), "--memory", "lots"]) == 2


def test_memory_sizes():
    from vhma.sizes import parse_memory

    assert parse_memory("2G") == 2 << 30 and parse_memory("512MiB") == 512 << 20 and parse_memory("64k") == 65536
    assert parse_memory("1024") == 1024 and parse_memory(4096) == 4096
    for bad in ("", "-1G", "0", "G", "x"):
        with pytest.raises(InvalidInputError):
            parse_memory(bad)

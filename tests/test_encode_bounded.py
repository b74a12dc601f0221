"""The memory-bounded encoder (:mod:`vhma.encoder.bounded`): a tiny memory budget forces it on small
inputs; its files must decode with every point of every frame within the bound."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.encoder.bounded import BoundedPlan, in_memory_bytes, over_budget
from vhma.encoder.options import EncodeOptions
from vhma.errors import InvalidInputError, OutsideCageError
from vhma.io.frame_source import open_frames, probe_counts
from vhma.io.registry import save_sequence
from vhma.synthetic import bending_tube

CAGE_BOX = ([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 2)


@pytest.fixture(scope="module")
def tube():
    return bending_tube(n_frames=11, rings=14, segments=10)


def _stored_npz(seq, path):
    np.savez(path, frames=seq.frames, reference=seq.reference, faces=seq.faces, fps=np.float64(seq.fps))
    return path


def _check(path, seq, order=None):
    """Decode ``path`` group by group; every point within the file's bound. The file's header."""
    f = vhma.open(path)
    G = f.header.frames_per_group
    frames = seq.frames if order is None else seq.frames[:, order]
    for g, block in enumerate(f.iter_frames()):
        err = np.linalg.norm(block - frames[g * G:g * G + block.shape[0]], axis=2)
        assert err.max() <= f.header.max_error
    return f


def test_tiny_budget_forces_the_bounded_encoder_and_the_bound_holds(tube, tmp_path):
    src = _stored_npz(tube, tmp_path / "tube.npz")
    report = vhma.encode(src, tmp_path / "b.vhma", max_error="0.05%", cage=box_cage(*CAGE_BOX), effort=1,
                         frames_per_group=4, memory="1M")
    f = _check(tmp_path / "b.vhma", tube)
    assert f.meta["memory_bounded"]["budget"] == 1 << 20
    assert not f.meta["memory_bounded"]["basis_held"]  # the basis went to its temporary file
    assert report.max_error <= report.max_error_bound
    assert f.n_frames == tube.n_frames and f.n_points == tube.n_points
    assert f.header.frames_per_group <= 4


def test_default_budget_keeps_the_in_memory_encoder(tube, tmp_path):
    vhma.encode(tube, tmp_path / "a.vhma", max_error="0.05%", cage=box_cage(*CAGE_BOX), effort=1)
    assert "memory_bounded" not in vhma.open(tmp_path / "a.vhma").meta
    assert not over_budget(tube, None, EncodeOptions())


def test_held_basis_and_every_source_give_the_same_frames(tube, tmp_path):
    """A budget the basis fits (held whole) and one it does not (a temporary file) code the same
    integers; a stored npz, a deflated npz, a PC2 and the sequence in memory give valid files."""
    cage = box_cage(*CAGE_BOX)
    stored = _stored_npz(tube, tmp_path / "stored.npz")
    kwargs = dict(max_error="0.05%", cage=cage, effort=1, frames_per_group=3)
    vhma.encode(stored, tmp_path / "held.vhma", memory="64M", **kwargs)
    held = vhma.open(tmp_path / "held.vhma")
    assert held.meta["memory_bounded"]["basis_held"]
    vhma.encode(stored, tmp_path / "disk.vhma", memory="64k", **kwargs)
    disk = vhma.open(tmp_path / "disk.vhma")
    assert not disk.meta["memory_bounded"]["basis_held"]
    if disk.header.frames_per_group == held.header.frames_per_group:
        np.testing.assert_array_equal(disk.coefficients(), held.coefficients())
    deflated = tmp_path / "deflated.npz"
    save_sequence(tube, deflated)
    pc2 = tmp_path / "tube.pc2"
    save_sequence(tube, pc2)
    for i, source in enumerate((deflated, tube)):
        vhma.encode(source, tmp_path / f"s{i}.vhma", memory="64M", **kwargs)
        _check(tmp_path / f"s{i}.vhma", tube)
    vhma.encode(pc2, tmp_path / "pc2.vhma", memory="64M", **kwargs)  # float32 frames
    f = vhma.open(tmp_path / "pc2.vhma")
    frames32 = tube.frames.astype(np.float32).astype(np.float64)
    assert np.linalg.norm(f.frames() - frames32, axis=2).max() <= f.header.max_error


def test_bounded_encoder_with_a_generated_cage_reorder_and_no_residuals(tube, tmp_path):
    report = vhma.encode(tube, tmp_path / "r.vhma", max_error="0.05%", effort=1, memory="1M", vertex_order="coder")
    _check(tmp_path / "r.vhma", tube, report.point_order)
    report = vhma.encode(tube, tmp_path / "n.vhma", residuals=False, effort=1, memory="1M",
                         cage=box_cage(*CAGE_BOX))
    f = vhma.open(tmp_path / "n.vhma")
    assert report.max_error_bound is None and f.frames().shape == tube.frames.shape


def test_bounded_encoder_refusals(tube, tmp_path):
    small = box_cage([-0.1, -0.1, -0.1], [0.1, 0.1, 0.1], 1)
    with pytest.raises(OutsideCageError, match="outside the cage"):
        vhma.encode(tube, tmp_path / "x.vhma", cage=small, cage_coding="exact", memory="1M", effort=1)
    bad = tube.frames.copy()
    bad[3, 5, 1] = np.nan
    with pytest.raises(InvalidInputError, match="frame 3, point 5"):
        vhma.encode(tube.replace(frames=bad), tmp_path / "x.vhma", cage=box_cage(*CAGE_BOX), memory="1M")
    with pytest.raises(InvalidInputError, match="memory"):
        EncodeOptions(memory="lots")


def test_frame_source_reads_what_numpy_reads(tube, tmp_path):
    stored = _stored_npz(tube, tmp_path / "stored.npz")
    deflated = tmp_path / "deflated.npz"
    save_sequence(tube, deflated)
    for path in (stored, deflated):
        assert probe_counts(path) == (tube.n_frames, tube.n_points)
        with open_frames(path) as source:
            np.testing.assert_array_equal(source.block(2, 7), tube.frames[2:7])
            np.testing.assert_array_equal(source.template.reference, tube.reference)
            np.testing.assert_array_equal(source.template.faces, tube.faces)
            assert source.sequence().fps == tube.fps
    assert open_frames(tmp_path / "missing.obj") is None
    frames32 = tube.frames.astype(np.float32).astype(np.float64)
    for ext in ("pc2", "mdd"):
        path = tmp_path / f"tube.{ext}"
        save_sequence(tube, path)
        whole = vhma.load_sequence(path)
        assert probe_counts(path) == (tube.n_frames, tube.n_points)
        with open_frames(path) as source:
            np.testing.assert_array_equal(source.block(0, tube.n_frames), frames32)
            np.testing.assert_array_equal(source.points(3, 9), frames32[:, 3:9])
            assert source.template.fps == whole.fps and source.template.metadata == whole.metadata
    with open_frames(stored) as source:
        np.testing.assert_array_equal(source.points(3, 9), tube.frames[:, 3:9])


def test_plan_lowers_frames_per_group_and_chunks_within_the_budget():
    plan = BoundedPlan(4 << 30, 10**6, 64, 74, 74, 32, held=300 << 20)
    assert plan.hold_basis and 1 <= plan.frames_per_group < 32 and plan.chunk >= 64
    tight = BoundedPlan(4 << 30, 10**6, 64, 1500, 1500, 32, held=300 << 20)
    assert not tight.hold_basis  # 12 GB of basis rows: never held whole
    assert in_memory_bytes(10**6, 64, 74) > 4 << 30 > in_memory_bytes(1000, 16, 74)


def test_cli_memory_budget_streams_the_input(tube, tmp_path, capsys):
    from vhma.cli.main import main

    src = _stored_npz(tube, tmp_path / "tube.npz")
    box_cage(*CAGE_BOX).save(tmp_path / "cage.obj")
    out = tmp_path / "cli.vhma"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(tmp_path / "cage.obj"), "--memory", "1M",
                 "--effort", "1", "--max-error", "0.05%", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["max_error"] <= report["max_error_bound"]
    f = _check(out, tube)
    assert f.meta["memory_bounded"]["budget"] == 1 << 20
    assert f.meta["metadata"] == {}  # nothing but the archive's own metadata (none here)


def test_bounded_option_forces_either_path(tube, tmp_path):
    cage = box_cage(*CAGE_BOX)
    vhma.encode(tube, tmp_path / "f.vhma", cage=cage, effort=1, bounded=True, frames_per_group=4)
    f = _check(tmp_path / "f.vhma", tube)
    assert "memory_bounded" in f.meta and f.header.frames_per_group == 4  # a group fits the default budget
    vhma.encode(tube, tmp_path / "m.vhma", cage=cage, effort=1, bounded=False, memory="1M")
    assert "memory_bounded" not in vhma.open(tmp_path / "m.vhma").meta
    with pytest.raises(InvalidInputError, match="bounded"):
        EncodeOptions(bounded="yes")


def test_bounded_encoder_fits_a_residual_model_where_it_pays(tmp_path):
    seq = bending_tube(n_frames=24, rings=30, segments=16)
    cage = box_cage(*CAGE_BOX)
    vhma.encode(seq, tmp_path / "model.vhma", cage=cage, effort=1, bounded=True)
    vhma.encode(seq, tmp_path / "none.vhma", cage=cage, effort=1, bounded=True, residual_model="none")
    model, none = _check(tmp_path / "model.vhma", seq), _check(tmp_path / "none.vhma", seq)
    assert model.meta["detail_rank"] > 0 and "RBAS" in model.chunk_sizes()
    assert none.meta["detail_rank"] == -1 and "RBAS" not in none.chunk_sizes()
    assert model.size < none.size
    vhma.encode(seq, tmp_path / "forced.vhma", cage=cage, effort=1, bounded=True, residual_model=3)
    assert _check(tmp_path / "forced.vhma", seq).meta["detail_rank"] == 3


def test_randomized_frame_components_match_the_gram_ones(tube):
    """Long sequences (whose F x F Gram matrix would not fit) take the randomized range finder: its
    leading components are the Gram matrix's."""
    from vhma.encoder.bounded import _BasisRows, _frame_components
    from vhma.io.frame_source import ArrayFrames

    source = ArrayFrames(tube)
    m, F = tube.n_points, tube.n_frames
    rows = _BasisRows(m, 4, 50, hold=True)
    rows.put(0, np.zeros((m, 4)))
    W_flat = np.zeros((4, 3 * F))  # the remainder is then the frames themselves
    ranges = [(lo, min(m, lo + 50)) for lo in range(0, m, 50)]
    mu_g, U_g, s_g = _frame_components(source, rows, W_flat, 3, ranges, gram_fits=True)
    mu_r, U_r, s_r = _frame_components(source, rows, W_flat, 3, ranges, gram_fits=False)
    np.testing.assert_allclose(mu_r, mu_g)
    np.testing.assert_allclose(s_r, s_g, rtol=1e-6)
    np.testing.assert_allclose(np.abs(np.sum(U_r * U_g, axis=0)), 1.0, atol=1e-6)  # the same up to sign

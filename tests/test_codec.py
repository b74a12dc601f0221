"""Round trips through the codec: shapes, order, connectivity and the error bound on every point."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import bounding_box_cage, box_cage
from vhma.encoder.pipeline import encode
from vhma.sequence import Sequence
from vhma.synthetic import bending_tube, twisting_blocks


def _check_roundtrip(seq: Sequence, path, cage=None, **options):
    report = encode(seq, path, cage=cage if cage is not None else bounding_box_cage(seq.frames.reshape(-1, 3)),
                    **options)
    f = vhma.open(path)
    decoded = f.frames()
    assert decoded.shape == seq.frames.shape
    err = np.linalg.norm(decoded - seq.frames, axis=2)
    if options.get("residuals", True):
        assert f.header.max_error > 0
        assert err.max() <= f.header.max_error, (err.max(), f.header.max_error)
        assert report.max_error <= report.max_error_bound
    assert np.isclose(err.max(), report.max_error, rtol=1e-6, atol=1e-12 * report.diagonal)
    # connectivity and order
    for name in ("faces", "tets", "components"):
        expected = getattr(seq, name)
        got = getattr(f, name)
        if expected is None:
            assert got is None
        else:
            assert np.array_equal(got, expected), name
    if seq.polygons is not None:
        assert np.array_equal(f.polygons[0], seq.polygons[0])
        assert np.array_equal(f.polygons[1], seq.polygons[1])
    assert f.reference.shape == seq.reference.shape
    for i in (0, seq.n_frames // 2, seq.n_frames - 1):
        assert np.array_equal(f.frame(i), decoded[i])
    return f, report, err


def test_bending_tube_within_bound(tmp_path):
    seq = bending_tube(n_frames=10)
    f, report, err = _check_roundtrip(seq, tmp_path / "tube.vhma", max_error="0.05%", frames_per_group=4)
    assert f.header.n_groups == 3
    assert abs(f.header.max_error - 0.0005 * report.diagonal) < 1e-15 * report.diagonal
    assert report.bpvf < 32  # far below raw float32 (96 bpvf)


def test_multi_component_rigid_parts(tmp_path):
    seq = twisting_blocks(n_frames=6)
    f, report, err = _check_roundtrip(seq, tmp_path / "blocks.vhma", max_error=1e-3)
    assert f.components is not None and f.components.size == 4


def test_polygon_soup_with_duplicate_points(tmp_path):
    rng = np.random.default_rng(3)
    # 30 separate triangles whose corners are duplicated points (a soup), plus exact duplicates
    base = rng.uniform(-1, 1, size=(30, 3))
    corners = np.concatenate([base + rng.normal(scale=0.05, size=(30, 3)) for _ in range(3)])
    corners = np.vstack([corners, corners[:10]])  # duplicate points stay distinct
    faces = np.arange(90).reshape(3, 30).T
    t = np.linspace(0, 1, 5)[:, None, None]
    frames = corners[None] * (1 + 0.1 * t) + 0.05 * np.sin(3 * corners[None] + t)
    seq = Sequence(frames, reference=corners, faces=faces)
    f, report, err = _check_roundtrip(seq, tmp_path / "soup.vhma", max_error="0.1%")
    assert f.n_points == 100


def test_general_polygons_kept(tmp_path):
    seq = bending_tube(n_frames=3, rings=6, segments=8)
    idx = np.arange(seq.n_points)
    offsets = np.array([0, 4, 9, 12, seq.n_points])  # quads, a pentagon, a triangle, then the rest
    seq = seq.replace(faces=None, polygons=(idx, offsets))
    _check_roundtrip(seq, tmp_path / "poly.vhma", max_error="0.1%")


def test_tet_mesh(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(60, 3))
    from scipy.spatial import Delaunay

    tets = Delaunay(pts).simplices
    frames = np.stack([pts @ np.diag([1 + 0.05 * k, 1, 1 - 0.03 * k]) + 0.01 * np.sin(4 * pts) * k
                       for k in range(4)])
    seq = Sequence(frames, reference=pts, tets=tets)
    _check_roundtrip(seq, tmp_path / "tets.vhma", max_error="0.05%")


def test_point_cloud(tmp_path):
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(200, 3)) * [1.0, 0.5, 0.3]
    frames = np.stack([pts + 0.1 * np.sin(pts[:, [1, 2, 0]] * 2 + k) for k in range(5)])
    seq = Sequence(frames, reference=pts)
    _check_roundtrip(seq, tmp_path / "cloud.vhma", max_error="0.02%")


def test_no_residuals_is_the_harmonic_map(tmp_path):
    seq = bending_tube(n_frames=5)
    cage = bounding_box_cage(seq.frames.reshape(-1, 3))
    report = encode(seq, tmp_path / "a.vhma", cage=cage, residuals=False)
    f = vhma.open(tmp_path / "a.vhma")
    assert not f.header.has_residuals and f.info()["max_error"] is None
    W = f.coefficients()
    assert W.shape == (5, cage.n_functions, 3)
    basis = vhma.HarmonicBasis(f.cage)
    expected = np.einsum("ma,fak->fmk", basis.values(f.reference), W)
    assert np.allclose(f.frames(), expected, atol=1e-9 * report.diagonal)
    with_res = encode(seq, tmp_path / "b.vhma", cage=cage, max_error="0.01%")
    assert report.max_error > with_res.max_error


def test_affine_motion_coefficients_are_affine(tmp_path):
    """An affine animation is reproduced by the basis: coefficients carry it, residuals are tiny."""
    seq = bending_tube(n_frames=1)
    ref = seq.reference
    rng = np.random.default_rng(5)
    mats = [np.eye(3) + 0.1 * rng.normal(size=(3, 3)) for _ in range(4)]
    frames = np.stack([ref @ A.T + rng.normal(size=3) * 0.1 for A in mats])
    seq = Sequence(frames, reference=ref, faces=seq.faces)
    cage = box_cage(frames.reshape(-1, 3).min(0) - 0.5, frames.reshape(-1, 3).max(0) + 0.5, 2)
    encode(seq, tmp_path / "aff.vhma", cage=cage, max_error="0.01%")
    f = vhma.open(tmp_path / "aff.vhma")
    W = f.coefficients()
    basis = vhma.HarmonicBasis(f.cage)
    x = f.reference[::50]
    J = np.einsum("naj,fak->fnkj", basis.gradients(x), W)
    for k, A in enumerate(mats):
        assert np.abs(J[k] - A).max() < 2e-3  # measured 2.3e-4: coefficient quantization only


@pytest.mark.parametrize("scale,offset", [(1e-4, 0.0), (1e4, 0.0), (1.0, 1e5), (3e3, -2e6)])
def test_bound_holds_far_from_origin_and_at_extreme_scales(tmp_path, scale, offset):
    seq = bending_tube(n_frames=4, rings=10, segments=8)
    seq = seq.replace(frames=seq.frames * scale + offset, reference=seq.reference * scale + offset)
    f, report, err = _check_roundtrip(seq, tmp_path / "s.vhma", max_error="0.02%")
    assert err.max() <= 0.0002 * report.diagonal


def test_duplicate_points_roundtrip(tmp_path):
    seq = bending_tube(n_frames=4, rings=8, segments=8)
    dup = np.concatenate([np.arange(seq.n_points), np.arange(0, seq.n_points, 3)])
    seq2 = Sequence(seq.frames[:, dup], reference=seq.reference[dup], faces=seq.faces)
    f, _, _ = _check_roundtrip(seq2, tmp_path / "dup.vhma", max_error="0.05%")
    assert np.array_equal(f.frames()[:, seq.n_points:], f.frames()[:, dup[seq.n_points:]])


def test_external_reference(tmp_path):
    seq = bending_tube(n_frames=3, rings=8, segments=8)
    encode(seq, tmp_path / "e.vhma", cage=bounding_box_cage(seq.frames.reshape(-1, 3)), external_reference=True)
    with pytest.raises(vhma.InvalidInputError, match="hash"):
        vhma.open(tmp_path / "e.vhma")
    with pytest.raises(vhma.InvalidInputError, match="does not match"):
        vhma.open(tmp_path / "e.vhma", reference=seq.reference + 1e-9)
    f = vhma.open(tmp_path / "e.vhma", reference=seq.reference)
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= f.header.max_error


def test_deterministic_output(tmp_path):
    seq = bending_tube(n_frames=4, rings=8, segments=8)
    cage = bounding_box_cage(seq.frames.reshape(-1, 3))
    encode(seq, tmp_path / "a.vhma", cage=cage)
    encode(seq, tmp_path / "b.vhma", cage=cage)
    assert (tmp_path / "a.vhma").read_bytes() == (tmp_path / "b.vhma").read_bytes()


def test_points_outside_cage_named(tmp_path):
    seq = bending_tube(n_frames=2, rings=8, segments=8)
    cage = box_cage([-0.3, -0.3, 0.1], [0.3, 0.3, 1.0], 1)
    with pytest.raises(vhma.OutsideCageError, match=r"\d+ of \d+ reference points lie outside"):
        encode(seq, tmp_path / "x.vhma", cage=cage)
    assert not (tmp_path / "x.vhma").exists()


def test_info_reports_sizes(tmp_path):
    seq = bending_tube(n_frames=4, rings=8, segments=8)
    report = encode(seq, tmp_path / "i.vhma", cage=bounding_box_cage(seq.frames.reshape(-1, 3)))
    info = vhma.open(tmp_path / "i.vhma").info()
    assert info["bytes"] == report.bytes == sum(info["chunk_bytes"].values())
    assert info["frames"] == 4 and info["points"] == seq.n_points
    assert np.isclose(info["bpvf"], 8 * report.bytes / (4 * seq.n_points))
    assert info["max_error_percent"] == pytest.approx(0.02)


@pytest.mark.parametrize("model", ["direct", "low-rank"])
def test_coefficient_models_keep_the_bound(tmp_path, model):
    seq = bending_tube(n_frames=16, rings=12, segments=10)
    cage = bounding_box_cage(seq.frames.reshape(-1, 3))
    report = encode(seq, tmp_path / "m.vhma", cage=cage, max_error="0.02%", coefficient_model=model,
                    frames_per_group=6)
    f = vhma.open(tmp_path / "m.vhma")
    assert f.info()["coefficient_model"] == model
    frames = f.frames()
    assert np.linalg.norm(frames - seq.frames, axis=2).max() <= f.header.max_error
    assert np.array_equal(f.frame(7), frames[7])
    W = f.coefficients()
    basis = vhma.HarmonicBasis(f.cage)
    harmonic = np.einsum("ma,fak->fmk", basis.values(f.reference), W)
    assert np.abs(harmonic - frames).max() <= 0.05 * report.diagonal


def test_large_polygon_soup_roundtrip(tmp_path):
    """Unshared corners: delta-coded face indices compress to almost nothing and must still decode."""
    tube = bending_tube(n_frames=3)
    corners = tube.faces.reshape(-1)
    soup = Sequence(tube.frames[:, corners], reference=tube.reference[corners],
                    faces=np.arange(corners.size).reshape(-1, 3))
    f, _, _ = _check_roundtrip(soup, tmp_path / "soup.vhma", max_error="0.1%")
    assert f.n_points == corners.size


def test_basis_cache_is_written_after_the_first_frames(tmp_path, monkeypatch):
    """A decode's cache write starts once the frames that needed the basis are made (its work does not
    compete with them); one whose frames never come is written at exit."""
    import vhma.decode
    import vhma.reconstruct

    vectors = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"
    monkeypatch.setenv("VHMA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("VHMA_CACHE", raising=False)
    monkeypatch.setattr(vhma.decode, "CACHE_MIN_WORK", 0)
    events = []
    frames, store = vhma.reconstruct.Reconstructor.frames, vhma.decode._store_basis
    monkeypatch.setattr(vhma.reconstruct.Reconstructor, "frames",
                        lambda self, *a, **k: (events.append("frames"), frames(self, *a, **k))[1])
    monkeypatch.setattr(vhma.decode, "_store_basis", lambda *a: (events.append("write"), store(*a)))
    vhma.open(vectors / "tube-no-residuals.vhma").frame(0)
    vhma.decode.wait_for_cache_writes()
    assert events == ["frames", "write"] and len(list(tmp_path.glob("basis-*.npy"))) == 1
    other = tmp_path / "exit"
    script = "import sys, vhma; vhma.open(sys.argv[1], cache=True)._basis_matrix(defer_cache=True)"
    env = {**os.environ, "VHMA_CACHE_DIR": str(other)}
    subprocess.run([sys.executable, "-c", script, str(vectors / "sphere-residual-context.vhma")], env=env,
                   check=True)
    assert len(list(other.glob("basis-*.npy"))) == 1


def test_basis_cache_writes_from_several_threads(tmp_path, monkeypatch):
    """Files decoded at once in several threads queue, start and finish their cache writes safely."""
    from concurrent.futures import ThreadPoolExecutor

    import vhma.decode

    vectors = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"
    monkeypatch.setenv("VHMA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("VHMA_CACHE", raising=False)
    monkeypatch.setattr(vhma.decode, "CACHE_MIN_WORK", 0)
    names = ["tube-no-residuals", "sphere-residual-context", "tube-low-rank-bcc", "tets-raw-points"] * 2
    with ThreadPoolExecutor(max_workers=4) as pool:
        firsts = list(pool.map(lambda n: vhma.open(vectors / f"{n}.vhma").frame(0), names))
    vhma.decode.wait_for_cache_writes()
    assert all(np.array_equal(a, b) for a, b in zip(firsts[:4], firsts[4:], strict=True))
    assert len(list(tmp_path.glob("basis-*.npy"))) == 4


def test_basis_cache_default_policy(tmp_path, monkeypatch):
    """Costly bases are cached on disk by default, read back instead of evaluated, and the folder trimmed."""
    import vhma.decode

    vectors = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"
    monkeypatch.setenv("VHMA_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("VHMA_CACHE", raising=False)
    first = vhma.open(vectors / "tube-no-residuals.vhma").frames()
    assert list(tmp_path.glob("basis-*.npy")) == []  # a cheap basis is not worth a file
    monkeypatch.setattr(vhma.decode, "CACHE_MIN_WORK", 0)
    (tmp_path / "basis-old.npy").write_bytes(b"x" * 4096)
    os.utime(tmp_path / "basis-old.npy", (1, 1))
    monkeypatch.setenv("VHMA_CACHE_MAX_BYTES", "1")  # only the newest entry survives the trim
    assert np.array_equal(vhma.open(vectors / "tube-no-residuals.vhma").frames(), first)
    vhma.decode.wait_for_cache_writes()  # written beside the decode, not before its first frame
    assert [p.name.startswith("basis-") and p.name != "basis-old.npy" for p in tmp_path.glob("basis-*.npy")] == [True]
    f = vhma.open(vectors / "tube-no-residuals.vhma")
    monkeypatch.setattr(type(f.basis), "values", lambda *a: (_ for _ in ()).throw(AssertionError("evaluated")))
    assert np.array_equal(f.frames(), first)
    monkeypatch.setenv("VHMA_CACHE", "0")
    g = vhma.open(vectors / "tube-no-residuals.vhma")
    with pytest.raises(AssertionError, match="evaluated"):
        g.frames()

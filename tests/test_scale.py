"""The encoder at any scale and position: cage generation and encoding of a shape scaled by 1e-9..1e20
or moved to 1e7 behave as for the same shape at unit size near the origin (issue 14: decimation looped
at 1e10-1e20; a shape moved to (6.4e6, 1e6, 0) was refused as outside the cage vhma generated)."""

from __future__ import annotations

import numpy as np
import pytest

import vhma
from vhma.cage.cage import Cage
from vhma.cage.checks import self_intersections, winding_numbers
from vhma.cage.decimate import decimate, flip_slivers, unit_frame
from vhma.cage.generate import make_cage_with_report


def _sphere(subdivisions: int = 2):
    """A bumpy icosphere (no two collapses cost the same, so the decimation order is well defined)."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions, radius=0.5)
    V = np.asarray(s.vertices, dtype=np.float64)
    V *= 1 + 0.05 * np.random.default_rng(4).random((V.shape[0], 1))
    return V, np.asarray(s.faces, dtype=np.int64)


def _placed(points: np.ndarray, scale: float, offset: float) -> np.ndarray:
    return points * scale + np.array([1.0, 0.3, -0.2]) * offset


@pytest.mark.parametrize("scale, offset", [(1e-9, 0.0), (1e-3, 0.0), (1e6, 0.0), (1e12, 0.0), (1e20, 0.0),
                                           (1.0, 1e7), (1e3, 1e7)])
def test_decimation_is_independent_of_scale_and_position(scale, offset):
    V, F = _sphere(2)
    inner = 0.8 * V
    V1, F1 = decimate(V, F, 60, hull_slack=0.01, points=inner, clearance=0.01)
    Vs, Fs = decimate(_placed(V, scale, offset), F, 60, hull_slack=0.01 * scale,
                      points=_placed(inner, scale, offset), clearance=0.01 * scale)
    assert Fs.shape[0] <= 60
    assert np.array_equal(Fs, F1)  # the same collapses, in the same order
    centre, size = unit_frame(Vs)
    assert np.allclose((Vs - centre) / size, (V1 - unit_frame(V1)[0]) / unit_frame(V1)[1], atol=1e-9)
    flipped = flip_slivers(Vs, Fs, points=_placed(inner, scale, offset), clearance=0.01 * scale)
    assert np.array_equal(flipped, flip_slivers(V1, F1, points=inner, clearance=0.01))


def test_unmoved_vertices_keep_their_coordinates():
    V, F = _sphere(1)
    far = _placed(V, 1e-3, 1e7)
    Vd, Fd = decimate(far, F, 40)
    kept = np.isin(Vd, far).all(axis=1)
    assert kept.any()  # vertices no collapse moved are the input's, bit for bit


def test_cage_volume_far_from_the_origin():
    V, F = _sphere(1)
    near = Cage(V, F)
    far = Cage(_placed(V, 1e-3, 6.4e6), F)
    assert np.array_equal(far.faces, near.faces)  # orientation found the same way
    assert far.volume() == pytest.approx(near.volume() * 1e-9, rel=1e-6)


def _wobble(scale: float, offset: float, n_frames: int = 3):
    V, F = _sphere(1)
    frames = np.stack([V * (1 + 0.05 * np.sin(k + V[:, [2]])) for k in range(n_frames)])
    return vhma.Sequence(_placed(frames, scale, offset), reference=_placed(V, scale, offset), faces=F)


def _encode_and_check(tmp_path, seq) -> float:
    cage, report = make_cage_with_report(seq, max_faces=40, resolution=40)
    assert not report.bounding_box and cage.n_faces <= 40
    assert (winding_numbers(seq.reference, cage.vertices, cage.faces) > 0.5).all()
    assert self_intersections(cage.vertices, cage.faces).size == 0
    path = tmp_path / "scaled.vhma"
    vhma.encode(seq, path, cage=cage, max_error="0.1%", backend="numpy")
    f = vhma.open(path)
    err = float(np.linalg.norm(f.frames() - seq.frames, axis=2).max())
    assert err <= f.header.max_error
    return err / f.header.max_error


@pytest.mark.parametrize("scale, offset", [(1e-9, 0.0), (1e12, 0.0), (1.0, 6.4e6)])
def test_encode_at_extreme_scales_and_positions(tmp_path, scale, offset):
    _encode_and_check(tmp_path, _wobble(scale, offset))


@pytest.mark.slow
@pytest.mark.parametrize("scale, offset", [(1e20, 0.0), (1.0, 1e7), (1e3, 1e7), (1e-3, 1e4)])
def test_encode_at_more_scales_and_positions(tmp_path, scale, offset):
    _encode_and_check(tmp_path, _wobble(scale, offset))

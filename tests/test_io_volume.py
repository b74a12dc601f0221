"""Tet and volume meshes through meshio (.mesh, .msh, .vtk, .vtu)."""

from __future__ import annotations

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence

pytest.importorskip("meshio", reason="volume meshes need meshio (pip install 'vhma[volume]')")

from vhma.geometry import tet_boundary

# two tets sharing the face (1, 2, 3), both positively oriented
POINTS = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [5, 5, 5]], dtype=float)
TETS = np.array([[0, 1, 2, 3], [1, 2, 3, 4][::-1]])  # second one reordered below to be positive


def _positive(points, tets):
    t = tets.copy()
    p = points[t]
    vol = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    t[vol < 0] = t[vol < 0][:, [1, 0, 2, 3]]
    return t


def test_tet_boundary_outward():
    tets = _positive(POINTS, TETS)
    faces = tet_boundary(tets)
    assert faces.shape == (6, 3)  # 8 faces minus the shared one counted twice
    assert not any(sorted(f) == [1, 2, 3] for f in faces.tolist())
    centroid = POINTS[:5].mean(0)
    p = POINTS[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert np.all(np.einsum("ij,ij->i", normal, p.mean(1) - centroid) > 0)


@pytest.mark.parametrize("ext", [".mesh", ".msh", ".vtk", ".vtu"])
def test_round_trip(tmp_path, ext):
    tets = _positive(POINTS, TETS)
    rng = np.random.default_rng(0)
    pts = POINTS + rng.normal(size=POINTS.shape) * 1e-3  # point 5 is used by no cell: kept anyway
    seq = Sequence(frames=pts[None], tets=tets, faces=tet_boundary(tets))
    save_sequence(seq, tmp_path / f"t{ext}")
    back = load_sequence(tmp_path / f"t{ext}")
    np.testing.assert_array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.tets, tets)
    np.testing.assert_array_equal(back.faces, seq.faces)
    assert back.n_frames == 1


def test_boundary_option_and_multi_frame_write(tmp_path):
    tets = _positive(POINTS, TETS)
    save_sequence(Sequence(frames=POINTS[None], tets=tets), tmp_path / "b.vtu")
    assert load_sequence(tmp_path / "b.vtu").faces is None
    np.testing.assert_array_equal(load_sequence(tmp_path / "b.vtu", boundary=True).faces, tet_boundary(tets))
    with pytest.raises(InvalidInputError, match="frame="):
        save_sequence(Sequence(frames=np.stack([POINTS, POINTS]), tets=tets), tmp_path / "c.vtu")


def test_garbage_refused(tmp_path):
    (tmp_path / "g.mesh").write_text("this is not a mesh\n")
    with pytest.raises(InvalidInputError, match="g.mesh"):
        load_sequence(tmp_path / "g.mesh")


@pytest.mark.corpus
@pytest.mark.parametrize(
    "name, points, tris, tets",
    [("octopus-low.mesh", 452, 898, 1140), ("hand.mesh", 7234, 9556, 29998), ("hand.msh", 7234, 9556, 29998)],
)
def test_corpus_tet_meshes(corpus, name, points, tris, tets):
    seq = load_sequence(corpus / "tet-meshes-libigl" / name)
    assert seq.frames.shape == (1, points, 3)
    assert seq.faces.shape == (tris, 3) and seq.tets.shape == (tets, 4)


@pytest.mark.corpus
def test_corpus_hand_mesh_equals_msh_and_boundary(corpus):
    a = load_sequence(corpus / "tet-meshes-libigl" / "hand.mesh")
    b = load_sequence(corpus / "tet-meshes-libigl" / "hand.msh")
    np.testing.assert_allclose(a.frames, b.frames, atol=1e-6)  # .mesh stores float32
    np.testing.assert_array_equal(a.tets, b.tets)
    octo = load_sequence(corpus / "tet-meshes-libigl" / "octopus-low.mesh")
    derived = {tuple(sorted(f)) for f in tet_boundary(octo.tets).tolist()}
    assert derived == {tuple(sorted(f)) for f in octo.faces.tolist()}

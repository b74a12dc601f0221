"""Cage validation: bad cages are refused with a message naming the offending element."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from cages import CAGES

import vhma

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _two_tets(shared: list[int]):
    """Two outward tetrahedra; the second reuses the first's vertices listed in ``shared``."""
    v2 = TET_V + np.array([0.3, -1.4, -1.2])  # moved away (so only shared indices touch)
    k = len(shared)
    V = np.vstack([TET_V, v2[k:]])
    mapping = list(shared) + list(range(4, 4 + 4 - k))
    F2 = np.array(mapping)[TET_F]
    return V, np.vstack([TET_F, F2])


def test_valid_tetrahedron():
    cage = vhma.Cage(TET_V, TET_F)
    assert cage.n_vertices == 4 and cage.n_faces == 4 and cage.n_functions == 8
    assert cage.volume() == pytest.approx(1 / 6)
    np.testing.assert_array_equal(cage.faces, TET_F)
    assert not cage.vertices.flags.writeable


@pytest.mark.parametrize("name", list(CAGES))
def test_validation_cages_accepted(name):
    cage = CAGES[name]()
    assert cage.volume() > 0


def test_open_edge():
    # tetrahedron without face 3 = (1, 2, 3): its three edges are open
    pattern = r"not closed: edge \((\d+), (\d+)\) belongs to one face"
    with pytest.raises(vhma.DegenerateCageError, match=pattern) as err:
        vhma.Cage(np.vstack([TET_V, [[1, 1, 1]]]), np.vstack([TET_F[:3], [[1, 2, 4]]]))
    i, j = map(int, re.search(r"edge \((\d+), (\d+)\)", str(err.value)).groups())
    assert {i, j} in ({1, 2}, {1, 4}, {2, 4}, {2, 3}, {1, 3}, {3, 4}) and "open edges" in str(err.value)


def test_non_manifold_edge():
    V, F = _two_tets([0, 1])  # two tetrahedra hinged on edge (0, 1): four faces on it
    with pytest.raises(vhma.DegenerateCageError, match=r"not 2-manifold: edge \(0, 1\) is shared by 4 faces"):
        vhma.Cage(V, F)


def test_non_manifold_vertex():
    V, F = _two_tets([0])  # two tetrahedra touching at vertex 0 only
    with pytest.raises(vhma.DegenerateCageError, match=r"not 2-manifold at vertex 0\b.*2 separate face fans"):
        vhma.Cage(V, F)


def test_inconsistent_orientation():
    F = TET_F.copy()
    F[3] = F[3][::-1]  # flip face 3 = (1, 2, 3)
    pattern = r"not consistently oriented: edge \((\d+), (\d+)\)"
    with pytest.raises(vhma.DegenerateCageError, match=pattern) as err:
        vhma.Cage(TET_V, F)
    i, j = map(int, re.search(r"edge \((\d+), (\d+)\)", str(err.value)).groups())
    assert {i, j} <= {1, 2, 3}  # an edge of the flipped face


def test_degenerate_face_zero_area():
    # tetrahedron whose face (0, 1, 3) is split at a point 4 on edge (0, 1), closed by the
    # zero-area face (0, 1, 4): closed, consistently oriented, positive volume, one degenerate face
    V = np.vstack([TET_V, [[0.5, 0, 0]]])
    F = np.array([[0, 2, 1], [0, 4, 3], [4, 1, 3], [0, 3, 2], [1, 2, 3], [0, 1, 4]])
    with pytest.raises(vhma.DegenerateCageError, match=r"degenerate \(zero-area\) face.*face 5 \[0, 1, 4\]"):
        vhma.Cage(V, F)


def test_degenerate_face_repeated_vertex():
    F = TET_F.copy()
    F[2] = [0, 3, 3]
    with pytest.raises(vhma.DegenerateCageError, match=r"face 2 repeats a vertex: \[0, 3, 3\]"):
        vhma.Cage(TET_V, F)


def test_unreferenced_vertex():
    V = np.vstack([TET_V[:2], [[5, 5, 5]], TET_V[2:]])  # vertex 2 is not used
    F = np.where(TET_F >= 2, TET_F + 1, TET_F)
    with pytest.raises(vhma.DegenerateCageError, match=r"vertex 2 is not used by any face"):
        vhma.Cage(V, F)


def test_inward_cage_is_flipped_with_warning():
    with pytest.warns(UserWarning, match="inward"):
        cage = vhma.Cage(TET_V, TET_F[:, ::-1])
    assert cage.volume() == pytest.approx(1 / 6)
    np.testing.assert_array_equal(cage.faces, TET_F)  # each face reversed back to outward
    p = TET_V[cage.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centroid = TET_V.mean(0)
    assert (np.einsum("fd,fd->f", n, TET_V[cage.faces[:, 0]] - centroid) > 0).all()


def test_outward_cage_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vhma.Cage(TET_V, TET_F)


def test_zero_volume_refused():
    V = TET_V.copy()
    V[3] = [0.2, 0.2, 0.0]  # flat: every face lies in z = 0, each with a nonzero area
    with pytest.raises(vhma.DegenerateCageError, match="zero volume"):
        vhma.Cage(V, TET_F)


@pytest.mark.parametrize(
    "vertices, faces, pattern",
    [
        (TET_V[:, :2], TET_F, r"vertices must have shape"),
        (TET_V, TET_F[:, :2], r"faces must be triangles"),
        (np.where(np.arange(12).reshape(4, 3) == 4, np.nan, TET_V), TET_F, r"vertex 1 has a non-finite"),
        (TET_V, np.where(TET_F == 3, 7, TET_F), r"face 1 indexes a vertex outside 0\.\.3"),
        (TET_V, TET_F + 0.5, r"integers"),
    ],
)
def test_invalid_arrays(vertices, faces, pattern):
    with pytest.raises(vhma.InvalidInputError, match=pattern):
        vhma.Cage(vertices, faces)


def test_obj_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    cage = CAGES["jittered2"]()
    V = cage.vertices + 1e-7 * rng.normal(size=cage.vertices.shape)  # full-precision floats
    cage = vhma.Cage(V, cage.faces)
    path = tmp_path / "cage.obj"
    cage.save(path)
    back = vhma.Cage.load(path)
    assert back == cage  # bit-exact vertices, same order, same faces
    np.testing.assert_array_equal(back.vertices, cage.vertices)


def test_load_errors(tmp_path):
    with pytest.raises(vhma.InvalidInputError, match="not found"):
        vhma.Cage.load(tmp_path / "missing.obj")
    bad = tmp_path / "open.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 1 1 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 5\n")
    with pytest.raises(vhma.DegenerateCageError, match=r"edge \(\d+, \d+\)"):
        vhma.Cage.load(bad)
    with pytest.raises(vhma.InvalidInputError, match="unsupported cage format"):
        vhma.Cage(TET_V, TET_F).save(tmp_path / "cage.xyz")

"""USD: Mesh / Points / TetMesh point time samples, written and read back."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence

pxr = pytest.importorskip("pxr", reason="USD needs usd-core (pip install 'vhma[usd]')")
from pxr import Usd, UsdGeom  # noqa: E402


def _seq(frames=4, polygons=False, components=False):
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(8, 3)).astype(np.float32).astype(np.float64)
    fr = (ref[None] + rng.normal(size=(frames, 8, 3)) * 0.1).astype(np.float32).astype(np.float64)
    kw = {}
    if polygons:
        kw["polygons"] = (np.array([0, 1, 2, 3, 4, 5, 6, 4, 6, 7]), np.array([0, 4, 7, 10]))
        kw["faces"] = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    else:
        kw["faces"] = np.array([[0, 1, 2], [1, 2, 3], [4, 5, 6], [5, 6, 7]])
    if components:
        kw["components"] = np.array([0, 4, 8])
        kw["metadata"] = {"component_names": json.dumps(["body", "head"])}
    return Sequence(frames=fr, reference=ref, fps=25.0, **kw)


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_mesh_round_trip(tmp_path, ext):
    seq = _seq()
    save_sequence(seq, tmp_path / f"a{ext}")
    stage = Usd.Stage.Open(str(tmp_path / f"a{ext}"))
    assert stage.GetTimeCodesPerSecond() == 25.0 and UsdGeom.GetStageUpAxis(stage) == "Y"
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Root/component_0"))
    assert mesh.GetPointsAttr().GetTimeSamples() == [0.0, 1.0, 2.0, 3.0]
    back = load_sequence(tmp_path / f"a{ext}")
    np.testing.assert_array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.reference, seq.reference)
    np.testing.assert_array_equal(back.faces, seq.faces)
    assert back.fps == 25.0 and back.polygons is None


def test_polygons_components_and_names(tmp_path):
    seq = _seq(polygons=True, components=True)
    save_sequence(seq, tmp_path / "p.usda")
    back = load_sequence(tmp_path / "p.usda")
    np.testing.assert_array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.polygons[0], seq.polygons[0])
    np.testing.assert_array_equal(back.polygons[1], seq.polygons[1])
    np.testing.assert_array_equal(back.components, [0, 4, 8])
    assert json.loads(back.metadata["component_names"]) == ["/Root/body", "/Root/head"]
    only = load_sequence(tmp_path / "p.usda", prim="/Root/head")
    np.testing.assert_array_equal(only.frames, seq.frames[:, 4:])


def test_points_and_tets(tmp_path):
    pts = _seq().replace(faces=None)
    save_sequence(pts, tmp_path / "pts.usdc")
    stage = Usd.Stage.Open(str(tmp_path / "pts.usdc"))
    assert stage.GetPrimAtPath("/Root/component_0").IsA(UsdGeom.Points)
    back = load_sequence(tmp_path / "pts.usdc")
    assert back.faces is None
    np.testing.assert_array_equal(back.frames, pts.frames)
    tet = Sequence(frames=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), tets=[[0, 1, 2, 3]])
    save_sequence(tet, tmp_path / "t.usda")
    back = load_sequence(tmp_path / "t.usda")
    np.testing.assert_array_equal(back.tets, [[0, 1, 2, 3]])
    assert back.faces.shape == (4, 3)


def test_transform_and_interpolated_samples(tmp_path):
    """A hand-made stage: a translated Xform parent, two prims with different sample times."""
    path = tmp_path / "hand.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(10)
    xf = UsdGeom.Xform.Define(stage, "/W")
    xf.AddTranslateOp().Set((10.0, 0.0, 0.0))
    a = UsdGeom.Points.Define(stage, "/W/a")
    a.GetPointsAttr().Set([(0, 0, 0)], 0.0)
    a.GetPointsAttr().Set([(2, 0, 0)], 2.0)
    b = UsdGeom.Points.Define(stage, "/W/b")
    b.GetPointsAttr().Set([(0, 1, 0)], 1.0)
    stage.GetRootLayer().Save()
    seq = load_sequence(path)
    assert seq.n_frames == 3 and seq.fps == 10
    np.testing.assert_allclose(seq.frames[:, 0], [[10, 0, 0], [11, 0, 0], [12, 0, 0]])  # linear in between
    np.testing.assert_allclose(seq.frames[:, 1], [[10, 1, 0]] * 3)  # held
    local = load_sequence(path, world=False)
    np.testing.assert_allclose(local.frames[:, 0, 0], [0, 1, 2])


def test_changing_topology_refused(tmp_path):
    path = tmp_path / "bad.usda"
    stage = Usd.Stage.CreateNew(str(path))
    m = UsdGeom.Mesh.Define(stage, "/m")
    m.GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)])
    m.GetFaceVertexCountsAttr().Set([3])
    m.GetFaceVertexIndicesAttr().Set([0, 1, 2], 0.0)
    m.GetFaceVertexIndicesAttr().Set([1, 3, 2], 1.0)
    stage.GetRootLayer().Save()
    with pytest.raises(InvalidInputError, match="faceVertexIndices changes"):
        load_sequence(path)
    (tmp_path / "junk.usda").write_text("#usda 1.0\nthis is not usd\n")
    with pytest.raises(InvalidInputError, match="junk.usda"):
        load_sequence(tmp_path / "junk.usda")

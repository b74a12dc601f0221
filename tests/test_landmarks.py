"""Landmark files (JSON schema, Sumner .cons, YAML marker lists), inward placement, suggestions."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import vhma
from vhma.errors import InvalidInputError
from vhma.retarget.landmarks import Landmarks, Shape, load_landmarks, move_inside, propose_landmarks

CORPUS_MARKERS = Path(__file__).resolve().parents[2] / "shared" / "corpus" / "dt-markers-correspondences"


def _write(tmp_path: Path, doc, name: str = "lm.json") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


@pytest.fixture(scope="module")
def cylinder() -> Shape:
    from vhma.synthetic import _tube_mesh

    V, F = _tube_mesh(2.0, 0.2, 21, 24)  # capped tube along z from 0 to 2, radius 0.2
    return Shape(V - [0.0, 0.0, 1.0], F)


def test_json_schema_pairs_segments_anchor_fixed(tmp_path):
    doc = {
        "version": 1,
        "pairs": [
            {"source": [0, 0, 0], "target": [1, 1, 1], "name": "hip"},
            {"source_vertex": 3, "target": [0.5, 0.5, 0.5], "weight": 2.0},
        ],
        "segments": [{"source": [[0, 0, 0], [0, 0, 1]], "target": [[1, 0, 0], [1, 0, 2]], "samples": 5}],
        "anchor": 4,
        "fixed": [0, {"pair": 6}, {"target": [0.1, 0.2, 0.3]}],
        "inward": "none",
    }
    lm = load_landmarks(_write(tmp_path, doc))
    assert lm.n_pairs == 7 and lm.anchor == 4
    assert lm.pairs[1].source == 3 and lm.pairs[1].weight == 2.0
    points = np.array([[0, 0, 0], [0, 0, 0.5], [0, 0, 1], [0.2, 0.1, 0.3]], float)
    res = lm.resolve(Shape(points), Shape(points + 1))
    # segment samples: evenly spaced, both ends included, in file order after the pairs
    np.testing.assert_allclose(res.source[2:], np.column_stack([np.zeros(5), np.zeros(5), np.linspace(0, 1, 5)]))
    np.testing.assert_allclose(res.target[2:, 2], np.linspace(0, 2, 5))
    assert res.fixed == [0, 6]
    np.testing.assert_allclose(res.pinned, [[0.1, 0.2, 0.3]])
    assert res.weights.tolist() == [1.0, 2.0, 1, 1, 1, 1, 1]
    assert res.names[0] == "hip"
    np.testing.assert_allclose(res.source[1], points[3])
    # round trip through the schema
    again = Landmarks.from_dict(json.loads(json.dumps(lm.to_dict())))
    assert again.to_dict() == lm.to_dict()


def test_one_sample_segment_is_the_midpoint():
    lm = Landmarks.from_dict({"segments": [{"source": [[0, 0, 0], [2, 0, 0]], "target": [[0, 0, 0], [0, 4, 0]],
                                            "samples": 1}]})
    res = lm.resolve(Shape(np.zeros((4, 3))), Shape(np.zeros((4, 3))))
    np.testing.assert_allclose(res.source, [[1, 0, 0]])
    np.testing.assert_allclose(res.target, [[0, 2, 0]])


@pytest.mark.parametrize(
    "doc, message",
    [
        ("{not json", "not valid JSON"),
        ([1, 2], "top level"),
        ({"pairs": []}, "no landmark pairs"),
        ({"pairs": [{"source": [0, 0, 0]}]}, r"pairs\[0\] needs exactly one of 'target'"),
        ({"pairs": [{"source": [0, 0, 0], "source_vertex": 1, "target": [0, 0, 0]}]}, "exactly one of 'source'"),
        ({"pairs": [{"source": [0, 0], "target": [0, 0, 0]}]}, r"pairs\[0\].source must be 3 finite numbers"),
        ({"pairs": [{"source": [0, 0, "x"], "target": [0, 0, 0]}]}, "must be 3"),
        ({"pairs": [{"source_vertex": 1.5, "target": [0, 0, 0]}]}, "integer vertex index"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0], "weight": -1}]}, "weight"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0], "colour": 1}]}, "unknown key"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]}], "anchor": 1}, "anchor must be a pair index"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]}], "fixed": [3]}, r"fixed\[0\]"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]}], "fixed": [{"foot": 1}]}, r"fixed\[0\]"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]}], "version": 7}, "version"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]}], "index_base": 2}, "index_base"),
        ({"segments": [{"source": [[0, 0, 0]], "target": [[0, 0, 0], [1, 1, 1]]}]}, r"segments\[0\].source"),
        ({"segments": [{"source": [[0, 0, 0], [1, 0, 0]], "target": [[0, 0, 0], [1, 1, 1]], "samples": 0}]},
         "samples"),
        ({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]}], "inward": "sideways"}, "inward"),
    ],
)
def test_bad_json_files_give_clear_errors(tmp_path, doc, message):
    path = _write(tmp_path, doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(InvalidInputError, match=message):
        load_landmarks(path)


def test_missing_file_and_unknown_type(tmp_path):
    with pytest.raises(InvalidInputError, match="not found"):
        load_landmarks(tmp_path / "nope.json")
    with pytest.raises(InvalidInputError, match="unknown landmark file type"):
        load_landmarks(_write(tmp_path, "1", "lm.txt"))


def test_cons_files(tmp_path):
    lm = load_landmarks(_write(tmp_path, "3\n750, 3386\n524, 3737\n1409, 3060\n", "m.cons"))
    assert [(p.source, p.target) for p in lm.pairs] == [(750, 3386), (524, 3737), (1409, 3060)]
    one = load_landmarks(_write(tmp_path, "1\n5, 9\n", "one.cons"), index_base=1)
    assert (one.pairs[0].source, one.pairs[0].target) == (4, 8)
    with pytest.raises(InvalidInputError, match="declares 3 markers but holds 2"):
        load_landmarks(_write(tmp_path, "3\n1, 2\n3, 4\n", "short.cons"))
    with pytest.raises(InvalidInputError, match="line 2"):
        load_landmarks(_write(tmp_path, "1\n1, x\n", "bad.cons"))
    with pytest.raises(InvalidInputError, match="marker count"):
        load_landmarks(_write(tmp_path, "a b\n", "head.cons"))


def test_yaml_marker_lists(tmp_path):
    lm = load_landmarks(_write(tmp_path, 'markers:\n  - "10:20"  # paw\n  - "11:21"\n', "m.yml"))
    assert [(p.source, p.target) for p in lm.pairs] == [(10, 20), (11, 21)]
    with pytest.raises(InvalidInputError, match=r"markers\[0\]"):
        load_landmarks(_write(tmp_path, 'markers:\n  - "10-20"\n', "bad.yml"))
    with pytest.raises(InvalidInputError, match="'markers' list"):
        load_landmarks(_write(tmp_path, "pairs: 3\n", "none.yaml"))


@pytest.mark.corpus
def test_corpus_marker_files():
    if not CORPUS_MARKERS.is_dir():
        pytest.skip("the shared corpus (../shared/corpus) is absent")
    cat_lion = load_landmarks(CORPUS_MARKERS / "markers-cat-lion.yml")
    assert cat_lion.n_pairs == 55
    assert (cat_lion.pairs[0].source, cat_lion.pairs[0].target) == (2653, 1316)
    cons = load_landmarks(CORPUS_MARKERS / "golevka_horse_camel.cons")
    assert cons.n_pairs == 107 and (cons.pairs[0].source, cons.pairs[0].target) == (750, 3386)


def test_surface_vertices_move_to_the_medial_axis(cylinder):
    side = np.flatnonzero(np.abs(cylinder.points[:, 2]) < 0.8)[::37]
    assert side.size >= 6
    moved = move_inside(cylinder, side)
    # the inward chord of a cylinder's side vertex runs through the axis: its midpoint is on it
    assert np.linalg.norm(moved[:, :2], axis=1).max() < 0.02
    np.testing.assert_allclose(moved[:, 2], cylinder.points[side, 2], atol=0.05)


def test_sphere_vertices_move_to_the_centre():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    sphere = Shape(np.asarray(mesh.vertices) + [5.0, 0.0, 0.0], np.asarray(mesh.faces))
    moved = move_inside(sphere, [0, 10, 100])
    np.testing.assert_allclose(moved, np.tile([5.0, 0.0, 0.0], (3, 1)), atol=0.03)


def test_inconsistently_oriented_soup_still_moves_inside():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    faces = np.asarray(mesh.faces).copy()
    faces[::2] = faces[::2, ::-1]  # half the triangles flipped
    moved = move_inside(Shape(np.asarray(mesh.vertices), faces), [3])
    assert np.linalg.norm(moved[0]) < 0.9


def test_vertex_landmark_errors(cylinder):
    lm = Landmarks.from_dict({"pairs": [{"source_vertex": 10_000, "target": [0, 0, 0]}]})
    with pytest.raises(InvalidInputError, match="source vertex 10000 is out of range"):
        lm.resolve(cylinder, cylinder)
    lm = Landmarks.from_dict({"pairs": [{"source_vertex": 1, "target": [0, 0, 0]}]})
    with pytest.raises(InvalidInputError, match="need a shape with faces"):
        lm.resolve(Shape(cylinder.points), cylinder)
    # "inward": "none" keeps surface vertices where they are
    lm = Landmarks.from_dict({"pairs": [{"source_vertex": 1, "target": [0, 0, 0]}], "inward": "none"})
    np.testing.assert_allclose(lm.resolve(Shape(cylinder.points), cylinder).source[0], cylinder.points[1])


def test_open_surface_without_an_opposite_side_is_named():
    tri = Shape(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float), np.array([[0, 1, 2], [1, 3, 2]]))
    with pytest.raises(InvalidInputError, match="no surface found"):
        move_inside(tri, [0], names=["landmark nose"])


def test_tet_mesh_shape_uses_its_boundary():
    from vhma.retarget.landmarks import shape_of

    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    seq = vhma.Sequence(pts[None], tets=np.array([[0, 1, 2, 3]]))
    assert shape_of(seq).triangles.shape == (4, 3)


def test_landmark_outside_the_cage_is_named_in_a_transfer(tmp_path, cylinder):
    from vhma.cage.boxes import box_cage
    from vhma.retarget.transfer import operator_from_landmarks

    cage = box_cage([-0.3, -0.3, -1.1], [0.3, 0.3, 1.1], 2)
    lm = Landmarks.from_dict({"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0]},
                                        {"source": [0, 0, 0.5], "target": [0, 0, 1.5], "name": "tail tip"}]})
    with pytest.raises(vhma.OutsideCageError, match=r"target landmark 1 \(tail tip\)"):
        operator_from_landmarks(lm, cage, cage, cylinder, cylinder, n_samples=100)


def test_propose_landmarks_lie_on_the_medial_axis(cylinder):
    doc = propose_landmarks(cylinder, n=12, resolution=48)
    pts = np.array([c["point"] for c in doc["candidates"]])
    assert pts.shape == (12, 3)
    # the skeleton of a cylinder is (close to) its axis; candidates spread along it
    assert np.linalg.norm(pts[:, :2], axis=1).max() < 3 * doc["voxel"]
    assert np.ptp(pts[:, 2]) > 1.2
    assert all(c["radius"] > 0 for c in doc["candidates"])


def test_cli_landmarks(tmp_path):
    from vhma.cli.main import main

    mesh = trimesh.creation.capsule(height=1.0, radius=0.2)
    shape = tmp_path / "capsule.obj"
    mesh.export(shape)
    out = tmp_path / "candidates.json"
    assert main(["landmarks", str(shape), "-o", str(out), "-n", "8", "--resolution", "40"]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["candidates"]) == 8
    assert main(["landmarks", str(shape), "-n", "0"]) == 2


def test_cli_landmarks_json_without_output_is_one_document(tmp_path, capsys):
    """``--json`` without ``-o``: stdout is one JSON document, the summary with the candidates in it."""
    from vhma.cli.main import main

    mesh = trimesh.creation.capsule(height=1.0, radius=0.2)
    shape = tmp_path / "capsule.obj"
    mesh.export(shape)
    capsys.readouterr()
    assert main(["landmarks", str(shape), "-n", "5", "--resolution", "32", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["output"] is None and doc["count"] == 5 and len(doc["candidates"]) == 5
    # the same candidates as the file -o writes
    out = tmp_path / "candidates.json"
    assert main(["landmarks", str(shape), "-n", "5", "--resolution", "32", "-o", str(out), "-q"]) == 0
    assert doc["candidates"] == json.loads(out.read_text())["candidates"]


# ---- the quadruped procedure ---------------------------------------------------------------------------


def _box_points(lo, hi, step=0.02):
    axes = [np.linspace(lo[d], hi[d], int(np.ceil((hi[d] - lo[d]) / step)) + 1) for d in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inner = np.all((g > np.asarray(lo) + 1e-9) & (g < np.asarray(hi) - 1e-9), axis=1)
    return g[~inner]  # the box's surface points


def _quadruped(scale=1.0, shift=(0.0, 0.0, 0.0)):
    """A box animal standing on y = 0, facing +z, symmetric in x: body, four legs, neck/head, tail."""
    parts = [([-0.2, 0.5, -0.5], [0.2, 0.8, 0.5])]  # body
    for x in (-0.15, 0.1):
        for z in (-0.45, 0.35):
            parts.append(([x, 0.0, z], [x + 0.05, 0.5, z + 0.08]))
    parts.append(([-0.05, 0.7, 0.5], [0.05, 0.9, 0.8]))  # neck and head
    parts.append(([-0.02, 0.6, -0.7], [0.02, 0.66, -0.5]))  # tail
    P = np.vstack([_box_points(lo, hi) for lo, hi in parts])
    return P * scale + np.asarray(shift)


def test_quadruped_points_are_symmetric_and_named():
    from vhma.retarget.quadruped_landmarks import FOOT_NAMES, LEG_FRACTIONS, quadruped_points

    pts = quadruped_points(_quadruped())
    for foot in FOOT_NAMES:
        for f in LEG_FRACTIONS:
            assert f"{foot} leg {int(f * 100)}%" in pts
    for front_back in ("front", "hind"):
        for f in LEG_FRACTIONS:
            left, right = pts[f"{front_back} left leg {int(f * 100)}%"], pts[f"{front_back} right leg {int(f * 100)}%"]
            np.testing.assert_allclose(left * [-1, 1, 1], right, atol=1e-9)
    assert pts["hind left leg 5%"][2] < pts["front left leg 5%"][2]
    assert pts["head 67%"][2] > pts["body 100%"][2] > pts["body 0%"][2] > pts["tail tip"][2]
    for name in ("body 33%", "head 33%", "head 67%", "tail root", "tail tip"):
        assert abs(pts[name][0]) <= 0.02  # on the symmetry plane, to the point spacing


def test_quadruped_pairs_are_covariant_under_similarity():
    from vhma.retarget.quadruped_landmarks import pair_quadrupeds

    # jittered, so that no point lies on a slab boundary of the rules
    P = _quadruped()
    P = P + np.random.default_rng(1).uniform(-2e-3, 2e-3, P.shape)
    lm, dropped = pair_quadrupeds(P, 2.0 * P + [0.5, 0.0, -2.0])
    assert not dropped and lm.n_pairs == 24
    for p in lm.pairs:
        np.testing.assert_allclose(np.asarray(p.target), 2.0 * np.asarray(p.source) + [0.5, 0.0, -2.0], atol=1e-9)
    assert lm.pairs[lm.anchor].name == "body 33%"


def test_quadruped_procedure_refuses_what_is_not_a_quadruped():
    from vhma.errors import InvalidInputError
    from vhma.retarget.quadruped_landmarks import quadruped_points

    one_leg = np.vstack([_box_points([-0.2, 0.5, -0.5], [0.2, 0.8, 0.5]), _box_points([0.1, 0, 0.3], [0.15, 0.5, 0.4])])
    with pytest.raises(InvalidInputError, match="no vertices for the front right foot"):
        quadruped_points(one_leg)
    flat = np.column_stack([np.linspace(0, 1, 20), np.zeros(20), np.linspace(0, 1, 20)])
    with pytest.raises(InvalidInputError, match="flat along an axis"):
        quadruped_points(flat)
    with pytest.raises(InvalidInputError, match="two different axes"):
        quadruped_points(_quadruped(), up=1, forward=1)


def test_cli_landmarks_pair_writes_a_loadable_file(tmp_path):
    from vhma.cli.main import main

    P = _quadruped()
    src, tgt = tmp_path / "a.npz", tmp_path / "b.npz"
    vhma.save_sequence(vhma.Sequence(P[None]), src)
    vhma.save_sequence(vhma.Sequence((1.5 * P)[None]), tgt)
    out = tmp_path / "pairs.json"
    assert main(["landmarks", str(src), "--pair", str(tgt), "-o", str(out)]) == 0
    lm = load_landmarks(out)
    assert lm.n_pairs == 24 and lm.pairs[lm.anchor].name == "body 33%"
    flat = tmp_path / "flat.npz"
    vhma.save_sequence(vhma.Sequence(np.column_stack([np.arange(9.0), np.zeros(9), np.arange(9.0)])[None]), flat)
    assert main(["landmarks", str(src), "--pair", str(flat), "-o", str(out)]) == 3


def test_cli_landmarks_pair_json_without_output_is_one_document(tmp_path, capsys):
    from vhma.cli.main import main

    P = _quadruped()
    src, tgt = tmp_path / "a.npz", tmp_path / "b.npz"
    vhma.save_sequence(vhma.Sequence(P[None]), src)
    vhma.save_sequence(vhma.Sequence((1.5 * P)[None]), tgt)
    capsys.readouterr()
    assert main(["landmarks", str(src), "--pair", str(tgt), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["pairs"] == 24 and len(doc["landmarks"]["pairs"]) == 24
    # the same landmark file as -o writes
    out = tmp_path / "pairs.json"
    assert main(["landmarks", str(src), "--pair", str(tgt), "-o", str(out), "-q"]) == 0
    assert doc["landmarks"] == json.loads(out.read_text())

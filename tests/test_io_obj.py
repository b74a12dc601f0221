"""OBJ/OFF sequences: folders, globs, tar archives, references, connectivity checks, round trips."""

from __future__ import annotations

import io
import tarfile

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.geometry import fan_triangulate
from vhma.io.obj import natural_key, parse_obj, read_obj_sequence
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence

QUAD_OBJ = b"""# a quad, a triangle and a pentagon sharing nothing: a polygon soup
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 0
v 2 0 0
v 2 2 0
v 3 0 0
v 3 1 0
v 3.5 2 0
v 3 3 0
v 2.5 2 0
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
f 5//1 6//1 7//1
f -5 -4 -3 -2 -1
"""


def _random_seq(rng, frames=5, m=30, k=40) -> Sequence:
    pts = rng.normal(size=(frames, m, 3)) * 10 ** rng.uniform(-3, 3)
    faces = rng.integers(0, m, size=(k, 3))
    return Sequence(frames=pts, faces=faces, fps=24.0)


def _write_frames(folder, frames, faces, names):
    folder.mkdir(parents=True, exist_ok=True)
    for name, pts in zip(names, frames):
        text = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in pts.tolist())
        text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
        (folder / name).write_text(text)


def test_natural_sort():
    names = ["10.obj", "2.obj", "1.obj", "frame_100.obj", "frame_9.obj"]
    assert sorted(names, key=natural_key) == ["1.obj", "2.obj", "10.obj", "frame_9.obj", "frame_100.obj"]


def test_parse_polygons_kept_exactly():
    mesh = parse_obj(QUAD_OBJ)
    assert mesh.points.shape == (12, 3)  # duplicate point 5 == point 1 stays distinct
    assert np.diff(mesh.offsets).tolist() == [4, 3, 5]
    assert mesh.indices.tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]
    tris = fan_triangulate(mesh.indices, mesh.offsets)
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]


def test_folder_round_trip_exact(tmp_path):
    rng = np.random.default_rng(1)
    seq = _random_seq(rng)
    save_sequence(seq, tmp_path / "out", format="obj-sequence")
    back = load_sequence(tmp_path / "out")
    np.testing.assert_array_equal(back.frames, seq.frames)  # bit for bit
    np.testing.assert_array_equal(back.faces, seq.faces)
    np.testing.assert_array_equal(back.reference, seq.frames[0])
    assert sorted(p.name for p in (tmp_path / "out").iterdir())[0] == "frame_0001.obj"


def test_round_trip_polygons_and_reference(tmp_path):
    mesh = parse_obj(QUAD_OBJ)
    frames = np.stack([mesh.points + i for i in range(3)])
    ref = mesh.points * 2.0
    seq = Sequence(frames=frames, reference=ref, polygons=(mesh.indices, mesh.offsets))
    save_sequence(seq, tmp_path / "poly", format="obj-sequence")
    assert (tmp_path / "poly" / "reference.obj").exists()
    back = load_sequence(tmp_path / "poly")
    assert back.n_frames == 3  # reference.obj is not a frame
    np.testing.assert_array_equal(back.reference, ref)
    np.testing.assert_array_equal(back.frames, frames)
    np.testing.assert_array_equal(back.polygons[0], mesh.indices)
    np.testing.assert_array_equal(back.polygons[1], mesh.offsets)
    assert back.faces.shape == (6, 3)


def test_glob_natural_order_and_reference_option(tmp_path):
    rng = np.random.default_rng(2)
    frames = rng.normal(size=(12, 8, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4], [5, 6, 7]])
    _write_frames(tmp_path / "a", frames, faces, [f"{i + 1}.obj" for i in range(12)])
    seq = load_sequence(str(tmp_path / "a" / "*.obj"), fps=12)
    np.testing.assert_array_equal(seq.frames, frames)
    assert seq.fps == 12
    ref = rng.normal(size=(8, 3))
    seq2 = read_obj_sequence(tmp_path / "a", reference=ref)
    np.testing.assert_array_equal(seq2.reference, ref)
    seq3 = read_obj_sequence(tmp_path / "a", reference=tmp_path / "a" / "5.obj")
    np.testing.assert_array_equal(seq3.reference, frames[4])


def test_point_count_change_names_frame(tmp_path):
    rng = np.random.default_rng(3)
    faces = np.array([[0, 1, 2]])
    _write_frames(tmp_path / "s", rng.normal(size=(3, 5, 3)), faces, ["1.obj", "2.obj", "3.obj"])
    _write_frames(tmp_path / "s", rng.normal(size=(1, 6, 3)), faces, ["2.obj"])
    with pytest.raises(InvalidInputError, match=r"2\.obj has 6 points.*1\.obj.*has 5"):
        load_sequence(tmp_path / "s")


def test_connectivity_change_names_frame(tmp_path):
    rng = np.random.default_rng(4)
    frames = rng.normal(size=(3, 5, 3))
    _write_frames(tmp_path / "s", frames[:2], np.array([[0, 1, 2], [2, 3, 4]]), ["1.obj", "2.obj"])
    _write_frames(tmp_path / "s", frames[2:], np.array([[0, 1, 2], [2, 4, 3]]), ["3.obj"])
    with pytest.raises(InvalidInputError, match=r"3\.obj has different faces.*face 2"):
        load_sequence(tmp_path / "s")


def test_same_faces_written_differently_accepted(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "1.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "s" / "2.obj").write_text("v 0 0 1\nv 1 0 1\nv 0 1 1\nvn 0 0 1\nf 1//1 2//1 3//1\n")
    assert load_sequence(tmp_path / "s").n_frames == 2


@pytest.mark.parametrize(
    "text, match",
    [
        ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "face 1 indexes vertex 3"),
        ("v 0 0 0\nv 1 0 x\nv 0 1 0\n", "vertex 2"),
        ("f 1 2 3\n", "no vertices"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "face 1 has 2 vertices"),
        # the right number of coordinates in all, but not three on every line
        ("v 0 0 0 0\nv 1 0\nv 0 1 0\n", "vertex 2 is not three numbers"),
    ],
)
def test_bad_obj_refused(tmp_path, text, match):
    (tmp_path / "bad.obj").write_text(text)
    with pytest.raises(InvalidInputError, match=match):
        load_sequence(tmp_path / "bad.obj")


def test_parse_records_interleaved_and_line_endings():
    """v and f records mixed with other records, CRLF, tabs and blank lines read as the plain layout."""
    plain = parse_obj(b"v 1 2 3\nv 4 5 6\nv 7 8 9.5\nf 1 2 3\nf 3 2 1\n")
    mixed = parse_obj(
        b"# c\r\nv\t1 2 3\r\nvn 0 0 1\r\n\r\nv 4  5\t6 \r\nvt 0 0\r\nv 7 8 9.5\r\n"
        b"f 1/1/1 2/1/1 3/1/1\r\ns off\r\nf 3 2 1"
    )
    np.testing.assert_array_equal(mixed.points, plain.points)
    np.testing.assert_array_equal(mixed.indices, plain.indices)
    np.testing.assert_array_equal(mixed.offsets, plain.offsets)
    w = parse_obj(b"v 1 2 3 1\nv 4 5 6 1\nv 7 8 9.5 1\n")  # a w component is dropped
    np.testing.assert_array_equal(w.points, plain.points)


def test_archive_reference_member_read_in_the_frames_pass(tmp_path, monkeypatch):
    from vhma.io import obj

    rng = np.random.default_rng(5)
    faces = np.array([[0, 1, 2]])
    files = {f"a/f/{i}.obj": _obj(rng.normal(size=(3, 3)), faces) for i in range(3)}
    ref = rng.normal(size=(3, 3))
    files["a/rest.obj"] = _obj(ref, faces)
    archive = tmp_path / "x.tar.gz"
    _make_archive(archive, files)
    passes = []
    real = obj._read_archive
    monkeypatch.setattr(obj, "_read_archive", lambda *a: passes.append(1) or real(*a))
    seq = read_obj_sequence(archive, member="a/f/", reference="a/rest.obj")
    np.testing.assert_array_equal(seq.reference, ref)
    assert seq.n_frames == 3 and len(passes) == 1


def test_empty_folder_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="no .obj or .off frames"):
        read_obj_sequence(tmp_path)


def test_single_obj_write_needs_one_frame(tmp_path):
    seq = _random_seq(np.random.default_rng(5), frames=2)
    with pytest.raises(InvalidInputError, match="one frame"):
        save_sequence(seq, tmp_path / "x.obj")
    save_sequence(seq.replace(frames=seq.frames[:1], reference=None), tmp_path / "x.obj")
    back = load_sequence(tmp_path / "x.obj")
    np.testing.assert_array_equal(back.frames[0], seq.frames[0])


def _make_archive(path, files: dict[str, bytes], mode="w:gz"):
    with tarfile.open(path, mode) as tf:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))


def _obj(points, faces) -> bytes:
    text = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in points.tolist())
    return (text + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())).encode()


@pytest.mark.parametrize("suffix, mode", [(".tar.gz", "w:gz"), (".tar.xz", "w:xz"), (".tar", "w")])
def test_archive_layout_with_sibling_reference(tmp_path, suffix, mode):
    rng = np.random.default_rng(6)
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    frames = rng.normal(size=(11, 4, 3))
    ref = rng.normal(size=(4, 3))
    files = {f"models/run/{i + 1}.obj": _obj(frames[i], faces) for i in range(11)}
    files["models/run.obj"] = _obj(ref, faces)
    files["models/other/1.obj"] = _obj(ref, faces)
    archive = tmp_path / f"anim{suffix}"
    _make_archive(archive, files, mode)
    seq = load_sequence(archive)
    np.testing.assert_array_equal(seq.frames, frames)
    np.testing.assert_array_equal(seq.reference, ref)
    assert seq.metadata["reference_source"] == "models/run.obj"
    # the glob-into-archive path and member= pick the same frames
    seq2 = load_sequence(str(archive / "models" / "run" / "*.obj"))
    np.testing.assert_array_equal(seq2.frames, frames)
    seq3 = read_obj_sequence(archive, member="models/run/", reference=False)
    np.testing.assert_array_equal(seq3.reference, frames[0])
    seq4 = read_obj_sequence(f"{archive}#models/run/", reference=str(archive / "models/other/1.obj"))
    np.testing.assert_array_equal(seq4.reference, ref)


@pytest.mark.parametrize("name", ["out.tar.gz", "out.tar"])
def test_archive_writer_round_trip(tmp_path, name):
    rng = np.random.default_rng(7)
    seq = _random_seq(rng, frames=3)
    seq = seq.replace(reference=seq.frames[0] + 1.0)
    save_sequence(seq, tmp_path / name)
    assert (tmp_path / name).is_file()
    back = load_sequence(tmp_path / name)
    np.testing.assert_array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.reference, seq.reference)
    np.testing.assert_array_equal(back.faces, seq.faces)


@pytest.mark.corpus
def test_corpus_horse_gallop(corpus):
    from vhma.io.corpus import load_corpus_sequence

    seq = load_corpus_sequence("horse-gallop", corpus)
    assert seq.frames.shape == (48, 8431, 3)
    assert seq.faces.shape == (16843, 3)
    assert seq.metadata["reference_source"] == "models/horse-gallop.obj"
    assert not np.array_equal(seq.reference, seq.frames[0])  # the rest pose, not frame 1
    # first vertex of 0001.obj as written in the file
    np.testing.assert_array_equal(seq.frames[0, 0], [-0.022739015899999999, 0.97907069999999996,
                                                     -0.63614849900000003])
    assert seq.faces[0].tolist() == [8430, 11, 12]


@pytest.mark.corpus
def test_corpus_cat_poses_glob_layout(corpus):
    from vhma.io.corpus import load_corpus_sequence

    seq = load_corpus_sequence("cat-poses", corpus)
    assert seq.frames.shape == (9, 7207, 3) and seq.faces.shape == (14410, 3)
    assert seq.metadata["first_frame"].endswith("cat-01.obj")
    auto = load_sequence(corpus / "cat-poses/sumner_original/cat-poses.tgz")
    np.testing.assert_array_equal(auto.reference, seq.reference)  # cat-reference.obj found by name


@pytest.mark.corpus
def test_corpus_changing_connectivity_refused(corpus):
    archive = corpus / "camel-gallop-decimated-pyfm" / "pyfm_examples_data.tar.xz"
    with pytest.raises(InvalidInputError, match=r"camel-gallop-02\.off has \d+ points.*camel-gallop-01"):
        load_sequence(archive)


@pytest.mark.corpus
@pytest.mark.slow
def test_corpus_every_sequence(corpus):

    from vhma.io.corpus import corpus_sequences, load_corpus_sequence

    for name, entry in corpus_sequences().items():
        seq = load_corpus_sequence(name, corpus)
        assert seq.frames.shape == (entry.frames, entry.points, 3), name

"""The encoder's refusals: each bad input raises an InvalidInputError subclass saying what and where."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.errors import (
    CorruptDataError,
    DegenerateCageError,
    InvalidInputError,
    OutsideCageError,
    TruncatedError,
    UnsupportedFeatureError,
    UnsupportedVersionError,
    UsageError,
    VhmaError,
)

CAGE = box_cage(np.full(3, -1.0), np.full(3, 1.0), 1)


def _frames(n_frames: int = 3, n_points: int = 20, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.4, 0.4, (n_points, 3))
    return np.stack([pts * (1 + 0.05 * t) for t in range(n_frames)])


def _encode(tmp_path, seq, **options):
    return vhma.encode(seq, tmp_path / "out.vhma", **{"cage": CAGE, **options})


def _no_output(tmp_path) -> None:
    assert not (tmp_path / "out.vhma").exists()
    assert not list(tmp_path.glob(".out.vhma.*.tmp"))


def test_valid_input_encodes(tmp_path):
    report = _encode(tmp_path, vhma.Sequence(_frames()))
    assert report.bytes == (tmp_path / "out.vhma").stat().st_size


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_frame_coordinate(tmp_path, value):
    frames = _frames()
    frames[2, 7, 1] = value
    with pytest.raises(InvalidInputError, match=r"non-finite coordinate in frames at frame 2, point 7"):
        _encode(tmp_path, vhma.Sequence(frames))
    _no_output(tmp_path)


def test_non_finite_reference_coordinate(tmp_path):
    frames = _frames()
    ref = frames[0].copy()
    ref[5, 0] = np.nan
    with pytest.raises(InvalidInputError, match=r"non-finite coordinate in reference at point 5"):
        _encode(tmp_path, vhma.Sequence(frames, reference=ref))


def test_coordinates_beyond_the_format_range(tmp_path):
    frames = _frames()
    frames[1, 3, 2] = 1e31
    with pytest.raises(InvalidInputError, match=r"beyond \+-1e\+30 in frames at frame 1, point 3"):
        _encode(tmp_path, vhma.Sequence(frames))


def test_frames_with_differing_point_counts(tmp_path):
    frames = list(_frames(4, 20))
    frames[2] = frames[2][:-1]
    with pytest.raises(InvalidInputError, match=r"frame 2 has 19 points; frame 0 has 20"):
        _encode(tmp_path, frames)
    with pytest.raises(InvalidInputError, match=r"frame 2 has 19 points"):
        vhma.Sequence(frames)
    _no_output(tmp_path)


def test_non_numeric_frames(tmp_path):
    with pytest.raises(InvalidInputError, match=r"frame 1 holds values that are not numbers"):
        vhma.Sequence([np.zeros((2, 3)), [["a", "b", "c"], ["d", "e", "f"]]])


@pytest.mark.parametrize("frames", [np.zeros((0, 10, 3)), np.zeros((3, 0, 3)), [], np.zeros((0,))])
def test_empty_sequence(tmp_path, frames):
    with pytest.raises(InvalidInputError, match=r"empty sequence"):
        _encode(tmp_path, frames)
    _no_output(tmp_path)


def test_wrong_shape(tmp_path):
    with pytest.raises(InvalidInputError, match=r"frames must have shape \(F, m, 3\), got \(2, 5, 2\)"):
        _encode(tmp_path, np.zeros((2, 5, 2)))


def test_all_points_coincide(tmp_path):
    with pytest.raises(InvalidInputError, match=r"zero extent"):
        _encode(tmp_path, np.zeros((2, 5, 3)))


def test_faces_indexing_out_of_range(tmp_path):
    frames = _frames()
    faces = np.array([[0, 1, 2], [3, 4, 20]])
    with pytest.raises(InvalidInputError, match=r"faces row 1 indexes a point outside 0\.\.19: \[3, 4, 20\]"):
        _encode(tmp_path, vhma.Sequence(frames, faces=faces))
    with pytest.raises(InvalidInputError, match=r"faces row 0 indexes a point outside"):
        vhma.Sequence(frames, faces=np.array([[-1, 1, 2]]))
    with pytest.raises(InvalidInputError, match=r"tets row 0 indexes a point outside"):
        vhma.Sequence(frames, tets=np.array([[0, 1, 2, 99]]))
    with pytest.raises(InvalidInputError, match=r"polygons index points outside"):
        vhma.Sequence(frames, polygons=(np.array([0, 1, 2, 50]), np.array([0, 4])))
    _no_output(tmp_path)


def test_reference_with_wrong_point_count(tmp_path):
    with pytest.raises(InvalidInputError, match=r"reference has shape \(19, 3\); the frames have 20 points"):
        vhma.Sequence(_frames(), reference=np.zeros((19, 3)))


def _box():
    return CAGE.vertices.copy(), CAGE.faces.copy()


def test_cage_not_closed(tmp_path):
    v, f = _box()
    with pytest.raises(DegenerateCageError, match=r"not closed: edge"):
        _encode(tmp_path, _frames(), cage=(v, f[:-1]))
    _no_output(tmp_path)


def test_cage_non_manifold_edge(tmp_path):
    v, f = _box()
    with pytest.raises(DegenerateCageError, match=r"not 2-manifold"):
        _encode(tmp_path, _frames(), cage=(v, np.vstack([f, f[:1], f[:1, ::-1]])))


def test_cage_non_manifold_vertex(tmp_path):
    # two tetrahedra sharing only one vertex: closed and edge-manifold, but not vertex-manifold
    a = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    b = -a[1:]
    v = np.vstack([a, b])
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    tet2 = np.array([[0, 5, 6], [0, 6, 4], [0, 4, 5], [4, 6, 5]])
    with pytest.raises(DegenerateCageError, match=r"not 2-manifold at vertex 0"):
        _encode(tmp_path, _frames() * 0.1, cage=(v, np.vstack([tet, tet2])))


def test_cage_degenerate_face(tmp_path):
    v, f = _box()
    v[f[0, 2]] = 0.5 * (v[f[0, 0]] + v[f[0, 1]])  # collapse one triangle onto its edge
    with pytest.raises(DegenerateCageError, match=r"degenerate \(zero-area\) face"):
        _encode(tmp_path, _frames(), cage=(v, f))


def test_cage_repeated_vertex_in_face(tmp_path):
    v, f = _box()
    f[3, 1] = f[3, 0]
    with pytest.raises(DegenerateCageError, match=r"cage face 3 repeats a vertex"):
        _encode(tmp_path, _frames(), cage=(v, f))


def test_cage_inconsistent_orientation(tmp_path):
    v, f = _box()
    f[0] = f[0, ::-1]
    with pytest.raises(DegenerateCageError, match=r"not consistently oriented"):
        _encode(tmp_path, _frames(), cage=(v, f))


def test_cage_with_non_finite_vertex(tmp_path):
    v, f = _box()
    v[4, 2] = np.nan
    with pytest.raises(InvalidInputError, match=r"cage vertex 4 has a non-finite coordinate"):
        _encode(tmp_path, _frames(), cage=(v, f))


def test_cage_face_index_out_of_range(tmp_path):
    v, f = _box()
    f[2, 2] = 8
    with pytest.raises(InvalidInputError, match=r"cage face 2 indexes a vertex outside 0\.\.7"):
        _encode(tmp_path, _frames(), cage=(v, f))


def test_points_outside_the_cage(tmp_path):
    frames = _frames()
    ref = frames[0].copy()
    ref[11] = [3.0, 0.0, 0.0]
    with pytest.raises(OutsideCageError, match=r"1 of 20 reference points lie outside the cage \(first: 11 at"):
        _encode(tmp_path, vhma.Sequence(frames, reference=ref))
    _no_output(tmp_path)


@pytest.mark.parametrize("bound", ["-1", "0", "nan", "abc%", -0.5, float("inf")])
def test_bad_error_bound(tmp_path, bound):
    with pytest.raises(InvalidInputError, match=r"error bound"):
        _encode(tmp_path, vhma.Sequence(_frames()), max_error=bound)


@pytest.mark.parametrize("group", [0, -1, 5000])
def test_bad_frames_per_group(tmp_path, group):
    with pytest.raises(InvalidInputError, match=r"frames per group"):
        _encode(tmp_path, vhma.Sequence(_frames()), frames_per_group=group)


def test_bad_fps():
    with pytest.raises(InvalidInputError, match=r"fps must be a positive number"):
        vhma.Sequence(_frames(), fps=0.0)


def test_obj_sequence_with_changing_connectivity(corpus):
    """Each camel-gallop frame is remeshed: the OBJ/OFF reader refuses it, naming the frame file."""
    archive = corpus / "camel-gallop-decimated-pyfm" / "pyfm_examples_data.tar.xz"
    if not archive.is_file():
        pytest.skip("camel-gallop-decimated-pyfm not in the corpus")
    with pytest.raises(InvalidInputError, match=r"camel-gallop-0\d\.off has \d+ points.*camel-gallop-01"):
        vhma.load_sequence(archive, member="examples/data/camel_gallop/*.off")


def test_obj_sequence_with_changing_faces(tmp_path):
    """Same point count, different faces: refused, naming the frame."""
    folder = tmp_path / "anim"
    folder.mkdir()
    verts = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
    (folder / "f1.obj").write_text(verts + "f 1 2 3\nf 1 3 4\n")
    (folder / "f2.obj").write_text(verts + "f 1 2 4\nf 1 3 4\n")
    with pytest.raises(InvalidInputError, match=r"f2\.obj"):
        vhma.load_sequence(folder)


# ---- the hierarchy itself ----------------------------------------------------------------------

ERRORS = [VhmaError, InvalidInputError, CorruptDataError, TruncatedError, UnsupportedVersionError,
          UnsupportedFeatureError, UsageError, OutsideCageError, DegenerateCageError]


@pytest.mark.parametrize("cls", ERRORS)
def test_errors_pickle(cls):
    exc = cls("something at frame 3")
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is cls and str(back) == "something at frame 3" and back.exit_code == exc.exit_code
    assert isinstance(back, VhmaError)


def test_exit_codes():
    assert VhmaError.exit_code == 1
    assert UsageError.exit_code == 2
    for cls in (InvalidInputError, CorruptDataError, TruncatedError, UnsupportedVersionError,
                OutsideCageError, DegenerateCageError, UnsupportedFeatureError):
        assert cls.exit_code == 3, cls


def test_errors_cross_a_process_pool():
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1) as pool:
        with pytest.raises(CorruptDataError, match="bad signature"):
            pool.submit(_open_garbage).result()


def _open_garbage():
    from vhma.decode import VhmaFile

    VhmaFile(b"definitely not a vhma file")

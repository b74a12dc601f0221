"""Format 1.1: the coder's point order (REFS method 5) and the residual trajectory model (RBAS)."""

from __future__ import annotations

import itertools
import struct

import numpy as np
import pytest

import vhma
from vhma.basis.projection import Projector
from vhma.bench.fuzz import mutate_chunk, split_chunks
from vhma.cage.boxes import box_cage
from vhma.decode import VhmaFile
from vhma.encoder.pipeline import encode
from vhma.encoder.quantize import ResidualModelFitter
from vhma.errors import CorruptDataError, InvalidInputError
from vhma.format.container import BASE_MINOR
from vhma.format.geometric_prediction import GEOMETRIC_MINOR
from vhma.format.residual_model import ResidualModel
from vhma.sequence import Sequence
from vhma.synthetic import bending_tube


def _residual_model_sequence(n_frames: int = 24, n_points: int = 300, seed: int = 0) -> Sequence:
    """Smooth motion plus per-point detail that no cage basis expresses but that is rank 3 over time."""
    rng = np.random.default_rng(seed)
    ref = rng.uniform(-0.4, 0.4, (n_points, 3))
    modes = rng.standard_normal((3, n_points, 3)) * 0.01
    frames = []
    for i in range(n_frames):
        angle = 0.3 * np.sin(2 * np.pi * i / n_frames)
        c, s = np.cos(angle), np.sin(angle)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        w = np.array([np.sin(0.4 * i), np.cos(0.25 * i), 0.5 * np.sin(0.9 * i)])
        frames.append(ref @ R.T + np.tensordot(w, modes, axes=1))
    return Sequence(np.stack(frames), reference=ref)


CAGE = box_cage(np.full(3, -1.0), np.full(3, 1.0), 2)
TUBE_CAGE = box_cage(np.array([-1.5, -1.5, -0.5]), np.array([1.5, 1.5, 2.5]), 2)


# ---- the coder's point order -------------------------------------------------------------------------


def _inverse(perm: np.ndarray) -> np.ndarray:
    inv = np.empty_like(perm)
    inv[perm] = np.arange(perm.size)
    return inv


def _face_set(faces: np.ndarray) -> np.ndarray:
    """Faces as a sorted set of cyclically normalised rows (orientation kept)."""
    rot = np.argmin(faces, axis=1)
    rows = np.arange(faces.shape[0])
    canon = np.stack([faces[rows, (rot + k) % 3] for k in range(3)], axis=1)
    return np.unique(canon, axis=0)


def _irregular_tube(n_frames: int) -> Sequence:
    """The bending tube with jittered points (a regular grid codes smaller raw than with Draco)."""
    seq = bending_tube(n_frames=n_frames)
    jitter = np.random.default_rng(5).normal(0.0, 2e-3, seq.reference.shape)
    return seq.replace(frames=seq.frames + jitter, reference=seq.reference + jitter)


def test_coder_order_bound_faces_and_size(tmp_path):
    seq = _irregular_tube(8)
    kept = encode(seq, tmp_path / "kept.vhma", max_error="0.05%", cage=TUBE_CAGE)
    report = encode(seq, tmp_path / "coder.vhma", max_error="0.05%", cage=TUBE_CAGE, vertex_order="coder")
    assert kept.point_order is None
    perm = report.point_order
    assert perm is not None and np.array_equal(np.sort(perm), np.arange(seq.n_points))
    assert not np.array_equal(perm, np.arange(seq.n_points))  # Draco did reorder
    f = vhma.open(tmp_path / "coder.vhma")
    assert f.reference_method == "draco-reordered"
    geometric = f._residual_model is not None and f._residual_model.geometry > 0
    assert f.version == (1, GEOMETRIC_MINOR if geometric else BASE_MINOR)  # the lowest that defines it
    decoded = f.frames()
    err = np.linalg.norm(decoded - seq.frames[:, perm], axis=2)
    assert err.max() <= f.header.max_error
    # the same triangles with the same orientation, in the file's point numbering
    assert np.array_equal(_face_set(f.faces), _face_set(_inverse(perm)[seq.faces]))
    assert report.chunk_bytes["REFS"] < kept.chunk_bytes["REFS"]
    assert report.to_dict()["reordered"] is True and kept.to_dict()["reordered"] is False


def test_coder_order_keeps_order_where_it_cannot_apply(tmp_path):
    """Point clouds and tet meshes keep the input order even when reordering is allowed."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.4, 0.4, (60, 3))
    seq = Sequence(np.stack([pts, pts * 1.01]), reference=pts)
    report = encode(seq, tmp_path / "pts.vhma", max_error="0.1%", cage=CAGE, vertex_order="coder")
    assert report.point_order is None
    f = vhma.open(tmp_path / "pts.vhma")
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= f.header.max_error


def test_unknown_vertex_order_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="vertex order"):
        encode(bending_tube(n_frames=3), tmp_path / "x.vhma", cage=TUBE_CAGE, vertex_order="sorted")
    assert not (tmp_path / "x.vhma").exists()


# ---- the residual trajectory model ----------------------------------------------------------------


def test_residual_model_pays_and_keeps_the_bound(tmp_path):
    seq = _residual_model_sequence()
    plain = encode(seq, tmp_path / "plain.vhma", max_error="0.05%", cage=CAGE, residual_model="none")
    report = encode(seq, tmp_path / "detail.vhma", max_error="0.05%", cage=CAGE)
    assert "RBAS" not in plain.chunk_bytes
    assert "RBAS" in report.chunk_bytes
    assert report.bytes < 0.8 * plain.bytes
    f = vhma.open(tmp_path / "detail.vhma")
    assert f.meta["detail_rank"] >= 3
    decoded = f.frames()
    err = np.linalg.norm(decoded - seq.frames, axis=2)
    assert err.max() <= f.header.max_error
    assert np.isclose(err.max(), report.max_error, rtol=1e-9)
    for i in (0, 11, 23):  # random access: one group alone reproduces the full decode
        assert np.array_equal(f.frame(i), decoded[i])


@pytest.mark.parametrize("rank", [0, 1, 5])
def test_forced_residual_model_ranks_keep_the_bound(tmp_path, rank):
    seq = _residual_model_sequence(n_frames=10, n_points=120, seed=rank)
    report = encode(seq, tmp_path / "r.vhma", max_error="0.1%", cage=CAGE, residual_model=rank,
                    frames_per_group=3)
    f = vhma.open(tmp_path / "r.vhma")
    assert f.meta["detail_rank"] <= rank
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= report.max_error_bound


def test_residual_model_reconstruction_is_exact_arithmetic():
    """The integer model reproduces what it was fitted to within its quantization steps."""
    rng = np.random.default_rng(1)
    E = np.einsum("fk,kmc->fmc", rng.standard_normal((30, 4)), rng.standard_normal((4, 50, 3)))
    model = ResidualModelFitter(E).fit(4, 1e-4)
    got = model.positions(0, 30)
    assert np.abs(got - E).max() < 2e-3 * np.abs(E).max()
    again = ResidualModel.unpack(model.pack(3), 50, 30)
    assert np.array_equal(again.positions(0, 30), got)


@pytest.mark.parametrize("value", ["full", -1, True, 2000])
def test_unknown_residual_model_refused(tmp_path, value):
    with pytest.raises(InvalidInputError, match="residual model"):
        encode(_residual_model_sequence(n_frames=4, n_points=30), tmp_path / "x.vhma", cage=CAGE, residual_model=value)


def _residual_model_file(tmp_path) -> bytes:
    seq = _residual_model_sequence(n_frames=6, n_points=40)
    encode(seq, tmp_path / "d.vhma", max_error="0.1%", cage=CAGE, residual_model=3, level=3,
           frames_per_group=2, reference_coding="raw")
    return (tmp_path / "d.vhma").read_bytes()


@pytest.mark.parametrize("field, value, match", [
    ("rank", 7, "RBAS: rank"),
    ("rank", 1 << 30, "RBAS: rank"),
    ("step", 0.0, "RBAS: step"),
    ("step", float("nan"), "RBAS: step"),
    ("exponent", 65, "RBAS: weight exponent"),
    ("exponent", -70, "RBAS: weight exponent"),
    ("space", 2, "RBAS: unknown space"),
    ("prediction", 4, "RBAS: unknown coding flags"),
    ("prediction", 2, "RBAS"),  # integer blocks read as context-coded ones
    ("prediction", 1, "RBAS: mesh-neighbour prediction in a file without"),
])
def test_hostile_rbas_fields_refused(tmp_path, field, value, match):
    data = _residual_model_file(tmp_path)

    def change(payload: bytes) -> bytes:
        rank, space, prediction, step = struct.unpack_from("<IBBd", payload)
        values = {"rank": rank, "space": space, "prediction": prediction, "step": step, field: value}
        head = struct.pack("<IBBd", values["rank"], values["space"], values["prediction"], values["step"])
        exponents = bytearray(payload[14:14 + rank])
        if field == "exponent":
            exponents[0] = value & 0xFF
        return head + bytes(exponents) + payload[14 + rank:]

    with pytest.raises(CorruptDataError, match=match):
        VhmaFile(mutate_chunk(data, "RBAS", change))


def test_rbas_trailing_bytes_and_truncation_refused(tmp_path):
    data = _residual_model_file(tmp_path)
    with pytest.raises(CorruptDataError):
        VhmaFile(mutate_chunk(data, "RBAS", lambda p: p + b"\0"))
    with pytest.raises(CorruptDataError):
        VhmaFile(mutate_chunk(data, "RBAS", lambda p: p[:-3]))
    kinds = [k for k, _ in split_chunks(data)[1]]
    assert b"RBAS" in kinds and kinds.index(b"RBAS") < kinds.index(b"GIDX")


def test_rbas_weights_beyond_range_refused(tmp_path):
    data = _residual_model_file(tmp_path)
    f = VhmaFile(data)
    model = f._residual_model
    hostile = ResidualModel(model.step, model.weight_exponents, model.mean, model.basis,
                          np.full_like(model.weights, 1 << 55))
    with pytest.raises(CorruptDataError, match="RBAS"):
        VhmaFile(mutate_chunk(data, "RBAS", lambda _: hostile.pack(3)))


def test_coder_order_with_coincident_points(tmp_path):
    """A second part touching the first at one point (two points, one position) keeps exact order."""
    seq = _irregular_tube(4)
    m = seq.n_points
    tip = seq.reference[0]
    tetra = np.array([tip, tip + [0.05, 0, 0], tip + [0, 0.05, 0], tip + [0, 0, 0.05]])
    tetra_faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]) + m
    faces = np.concatenate([seq.faces, tetra_faces])
    frames = np.concatenate([seq.frames, np.broadcast_to(tetra, (seq.n_frames, 4, 3))], axis=1).copy()
    frames[1:, m] += 1e-3  # the coincident points part after the first frame
    touching = Sequence(frames, reference=frames[0], faces=faces)
    assert np.array_equal(touching.reference[0], touching.reference[m])
    report = encode(touching, tmp_path / "t.vhma", max_error="0.05%", cage=TUBE_CAGE, vertex_order="coder")
    perm = report.point_order
    assert perm is not None
    f = vhma.open(tmp_path / "t.vhma")
    assert np.linalg.norm(f.frames() - touching.frames[:, perm], axis=2).max() <= f.header.max_error
    assert np.array_equal(_face_set(f.faces), _face_set(_inverse(perm)[faces]))


def test_rest_pose_candidate_for_long_pure_residual_model_sequences(tmp_path):
    """With no motion a cage can express, the rest pose plus the residual model (a PCA) wins."""
    rng = np.random.default_rng(4)
    ref = rng.uniform(-0.4, 0.4, (150, 3))
    modes = 0.01 * rng.standard_normal((2, 150, 3))
    frames = np.stack([ref + np.sin(0.3 * t) * modes[0] + np.cos(0.2 * t) * modes[1] for t in range(40)])
    seq = Sequence(frames, reference=ref)
    report = encode(seq, tmp_path / "rest.vhma", max_error="0.05%", cage=CAGE)
    f = vhma.open(tmp_path / "rest.vhma")
    assert f.meta["coefficient_model"] == "rest"
    assert f.meta["detail_rank"] >= 2
    summary = f.info()["residual_model"]
    assert summary["rank"] == f.meta["detail_rank"] and summary["mesh_prediction"] is False  # no mesh
    assert np.abs(f.coefficients() - f.coefficients()[:1]).max() == 0  # the rest pose in every frame
    assert np.linalg.norm(f.frames() - frames, axis=2).max() <= report.max_error_bound
    # what transfer carries: the motion the residual model holds, projected onto the cage basis
    motion = f.motion_coefficients()
    fitted = Projector(f.basis_matrix, f.reference, f.basis.affine_coefficients).solve_frames(f.frames())
    assert np.abs(motion - motion[:1]).max() > 0.5 * np.abs(fitted - fitted[:1]).max() > 0
    assert np.abs(motion - fitted).max() <= 0.1 * np.abs(fitted - fitted[:1]).max()


@pytest.mark.parametrize("effort", [5, 9])
def test_a_coefficient_stream_is_written_at_the_level_asked(tmp_path, effort):
    """What transfer writes (``encode_coefficients``): the harmonic map of the given coefficients,
    quantized at the same step at every level, the level recorded in the file."""
    from vhma.encoder.pipeline import encode_coefficients

    rng = np.random.default_rng(8)
    ref = rng.uniform(-0.4, 0.4, (120, 3))
    seq = Sequence(ref[None], reference=ref)
    basis = vhma.HarmonicBasis(CAGE)
    identity = basis.affine_coefficients(np.eye(3), np.zeros(3))
    t = np.arange(12)[:, None, None]
    W = identity + 0.01 * np.sin(0.4 * t + rng.uniform(0, 6, (1, identity.shape[0], 3)))
    encode_coefficients(seq, CAGE, W, tmp_path / "w.vhma", effort=effort)
    f = vhma.open(tmp_path / "w.vhma")
    assert f.meta.get("effort", 9) == effort  # (no entry: the most thorough level)
    exact = np.einsum("ma,fak->fmk", basis.values(f.reference), W)
    assert np.abs(f.frames() - exact).max() <= 1e-3 * np.ptp(exact, axis=(0, 1)).max()


@pytest.mark.parametrize("max_error", ["0.5%", "2%"])
def test_loose_bounds_write_only_models_the_decoder_accepts(tmp_path, max_error):
    """At loose bounds a residual model is nearly all zeros (very compressible): the encoder keeps
    only what the decoder's allocation bound accepts, and the file always opens."""
    seq = _residual_model_sequence(n_frames=12, n_points=4000, seed=2)
    for model in ("auto", 5):
        report = encode(seq, tmp_path / "loose.vhma", max_error=max_error, cage=CAGE, residual_model=model)
        f = vhma.open(tmp_path / "loose.vhma")
        assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= report.max_error_bound
        if f._residual_model is not None:
            assert ResidualModel.plausible(f._residual_model.rank, seq.n_points, report.chunk_bytes["RBAS"] - 12)


def test_trajectory_space_model_roundtrip_and_choice(tmp_path):
    """Per-point amplitudes of a few shared trajectories: the trajectory-space model is exact
    arithmetic, survives pack/unpack, and the encoder picks it where it is the smaller."""
    from vhma.format.residual_model import TRAJECTORY_SPACE

    rng = np.random.default_rng(8)
    F, m = 48, 200
    amp = rng.standard_normal((m, 3))
    paths = 0.01 * rng.standard_normal((3, F, 3)).cumsum(axis=1) / 4
    E = np.einsum("ij,jtc->tic", amp, paths)
    model = ResidualModelFitter(E, TRAJECTORY_SPACE).fit(3, 1e-4)
    assert model.space == TRAJECTORY_SPACE and model.basis.shape == (3, F, 3) and model.weights.shape == (m, 3)
    got = model.positions(0, F)
    assert np.abs(got - E).max() < 1e-2 * np.abs(E).max()
    again = ResidualModel.unpack(model.pack(3), m, F)
    assert np.array_equal(again.positions(5, 20), got[5:20])
    ref = rng.uniform(-0.4, 0.4, (m, 3))
    seq = Sequence(ref[None] + E, reference=ref)
    report = encode(seq, tmp_path / "traj.vhma", max_error="0.05%", cage=CAGE)
    f = vhma.open(tmp_path / "traj.vhma")
    assert f._residual_model is not None and f._residual_model.space == TRAJECTORY_SPACE
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= report.max_error_bound


def test_mesh_neighbour_prediction_roundtrip_and_choice(tmp_path):
    """Per-point values predicted from earlier mesh neighbours decode exactly; a smooth detail field on
    a mesh chooses the prediction and keeps the bound."""
    from vhma.format.residuals import earlier_neighbours, predict_residuals, unpredict

    seq = _irregular_tube(40)
    nb = earlier_neighbours(seq.n_points, seq.faces, None)
    values = np.random.default_rng(2).integers(-1000, 1000, (seq.n_points, 5))
    assert np.array_equal(unpredict(predict_residuals(values, nb), nb, "test"), values)
    ptr, idx = nb
    assert all((idx[ptr[i]:ptr[i + 1]] < i).all() for i in range(seq.n_points))
    # smooth per-point amplitudes of shared trajectories (a detail the box cage cannot express)
    ref = seq.reference
    amp = np.stack([np.sin(4 * ref[:, 2]), np.cos(3 * ref[:, 2] + ref[:, 0]), ref[:, 1]], axis=1)
    paths = 0.004 * np.random.default_rng(3).standard_normal((3, 40, 3)).cumsum(axis=1)
    frames = ref[None] + np.einsum("ij,jtc->tic", amp, paths)
    mesh = Sequence(frames, reference=ref, faces=seq.faces)
    report = encode(mesh, tmp_path / "p.vhma", max_error="0.02%", cage=TUBE_CAGE)
    f = vhma.open(tmp_path / "p.vhma")
    assert f._residual_model is not None and f._residual_model.prediction == 1
    assert np.linalg.norm(f.frames() - frames, axis=2).max() <= report.max_error_bound


def _unpredict_point_by_point(residuals, neighbours):
    """The definition: point by point in order, each the stored value plus the floor of its earlier
    neighbours' mean."""
    ptr, idx = neighbours
    out = np.array(residuals, dtype=np.int64)
    for i in range(out.shape[0]):
        a, b = ptr[i], ptr[i + 1]
        if b > a:
            out[i] += out[idx[a:b]].sum(axis=0) // (b - a)
    return out


@pytest.mark.parametrize("kind", ["triangles", "tets", "strip", "strip in order"])
def test_unpredict_wave_by_wave_equals_point_by_point(kind):
    """Restoring wave by wave (every point of a wave needing only earlier waves) gives exactly what the
    point-by-point definition gives, negative values and floors included, on meshes whose point order
    is shuffled (long and short waves) or runs along a strip (a wave per point); so does the
    restoration one point at a time that a schedule of thin waves chooses."""
    from vhma.format.residuals import (
        POINT_ORDER,
        earlier_neighbours,
        prediction_schedule,
        schedule_of_waves,
        unpredict,
        waves_of,
    )

    rng = np.random.default_rng(11)
    if kind == "triangles":
        n, faces, tets = _irregular_tube(40).n_points, _irregular_tube(40).faces, None
    elif kind == "tets":
        n, faces, tets = 300, None, rng.integers(0, 300, (500, 4))
    else:
        n = 200
        faces, tets = np.stack([np.arange(n - 2), np.arange(1, n - 1), np.arange(2, n)], axis=1), None
    # a shuffled point order: waves of many independent points
    perm = np.arange(n) if kind == "strip in order" else rng.permutation(n)
    nb = earlier_neighbours(n, None if faces is None else perm[faces], None if tets is None else perm[tets])
    by_waves = schedule_of_waves(waves_of(*nb), nb)
    ptr, idx = nb
    waves = np.zeros(n, dtype=np.int64)
    for w, (points, _, _, _) in enumerate(by_waves, start=1):
        waves[points] = w
    assert all((waves[idx[ptr[i]:ptr[i + 1]]] < waves[i]).all() for i in range(n))
    assert (prediction_schedule(nb) == POINT_ORDER) == (kind == "strip in order")
    for columns in (7, 1, 30):  # (short rows are restored on Python integers, long ones in NumPy)
        stored = rng.integers(-(1 << 40), 1 << 40, (n, columns))
        want = _unpredict_point_by_point(stored, nb)
        assert np.array_equal(unpredict(stored, nb, "test"), want)
        for schedule in (prediction_schedule(nb), by_waves, POINT_ORDER):
            assert np.array_equal(unpredict(stored, nb, "test", schedule), want)
    assert np.array_equal(unpredict(stored[:, 0], nb, "test", POINT_ORDER), want[:, 0])


def test_unpredict_refuses_values_growing_beyond_range():
    """Hostile residuals that add up along a chain of neighbours are refused, never wrap around."""
    from vhma.format.residuals import POINT_ORDER, earlier_neighbours, schedule_of_waves, unpredict, waves_of

    for n in (64, 1000):  # one point-by-point run of range checks, and many
        chain = np.stack([np.arange(n - 2), np.arange(1, n - 1), np.arange(2, n)], axis=1)  # a strip
        nb = earlier_neighbours(n, chain, None)
        for schedule, columns in itertools.product((None, schedule_of_waves(waves_of(*nb), nb), POINT_ORDER), (2, 30)):
            hostile = np.full((n, columns), 1 << 50, dtype=np.int64)
            with pytest.raises(CorruptDataError, match="beyond 2"):
                unpredict(hostile, nb, "RBAS weights", schedule)
            late = np.zeros((n, columns), dtype=np.int64)  # in range until the last point's sum
            late[-1] = (1 << 52) - 1
            late[-2] = 1 << 51
            with pytest.raises(CorruptDataError, match="beyond 2"):
                unpredict(late, nb, "RBAS weights", schedule)


@pytest.mark.parametrize("bound", [1e-5, 3e-4, 2e-3, 0.01, 0.05, 1.0])
def test_default_reference_bits_are_the_fewest_with_a_step_within_the_bound(bound):
    from vhma.encoder.pipeline import MAX_REFERENCE_BITS, MIN_REFERENCE_BITS, reference_bits_for
    from vhma.encoder.stages import COARSE_LEVELS, COARSE_MIN_REFERENCE_BITS

    ref = np.random.default_rng(1).uniform(-0.3, 0.7, (50, 3)) * [1.0, 2.0, 0.5]
    bits = reference_bits_for(ref, bound)
    extent = np.ptp(ref, axis=0).max()
    floor = COARSE_MIN_REFERENCE_BITS if extent <= COARSE_LEVELS * bound else MIN_REFERENCE_BITS
    assert floor <= bits <= MAX_REFERENCE_BITS
    if floor < bits < MAX_REFERENCE_BITS:
        assert extent / (2**bits - 1) <= bound < extent / (2 ** (bits - 1) - 1)
    elif bits == floor:
        assert extent / (2**bits - 1) <= bound
    else:  # capped: fewer bits would not do
        assert extent / (2 ** (bits - 1) - 1) > bound

"""Harmonic weights of a trajectory-space residual model (``RBAS`` coding bit 3, format 1.6).

A rest-pose file keeps its motion in the residual model; its harmonic weights carry the leading
components' weight fields in the cage basis, so that the ``harmonic`` level and the coefficients show
the motion. The properties: the harmonic level is the map of the reported coefficients; it follows the
motion where the rest pose alone does not; the ``model`` and ``full`` levels do not depend on the
harmonic weights (the error bound holds on every point); the payload round-trips; files for older
decoders and level-ordered files do without them.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

import vhma
from vhma.cage.boxes import box_cage
from vhma.encoder.harmonic_weights import HARMONIC_TARGET, fit_harmonic_weights, motion_norm
from vhma.format.residual_model import HARMONIC_BIT, TRAJECTORY_SPACE, ResidualModel
from vhma.sequence import Sequence


def _kg(original: np.ndarray, decoded: np.ndarray) -> float:
    """Karni-Gotsman error: the error's norm over the norm of the motion about each point's mean."""
    motion = original - original.mean(axis=0, keepdims=True)
    return 100.0 * float(np.linalg.norm(original - decoded) / np.linalg.norm(motion))


@functools.cache
def _sphere_motion() -> Sequence:
    """Per-point amplitudes that vary smoothly over a sphere (fields of low degree, which a coarse
    cage's basis nearly spans), on eight shared trajectories."""
    sphere = trimesh.creation.icosphere(3, radius=0.5)
    V, F = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    x, y, z = V.T
    amp = np.stack([x, y, z, x * y, y * z, x * z, x * x - y * y, 1 + x * y * z], axis=1)
    paths = 0.02 * np.stack([np.stack([np.sin(0.15 * k * (j + 1) + j * np.arange(3)) for k in range(40)])
                              for j in range(8)])
    return Sequence(V[None] + np.einsum("ij,jtc->tic", amp, paths), reference=V, faces=F, fps=25.0)


_CAGE = box_cage([-0.8] * 3, [0.8] * 3, 2)


@functools.cache
def _encoded(tmp_dir: str, **options) -> tuple[vhma.VhmaFile, object]:
    path = f"{tmp_dir}/{'-'.join(f'{k}={v}' for k, v in sorted(options.items())) or 'default'}.vhma"
    report = vhma.encode(_sphere_motion(), path, max_error="0.005%", cage=_CAGE, frames_per_group=8,
                         coefficient_model="rest", backend="numpy", **options)
    return vhma.open(path), report


@pytest.fixture(scope="module")
def tmp_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("harmonic-weights"))


def test_a_rest_pose_file_shows_its_motion_at_the_harmonic_level(tmp_dir):
    f, report = _encoded(tmp_dir)
    old, _ = _encoded(tmp_dir, format_version="1.5")
    X = _sphere_motion().frames
    assert f.version == (1, 6) and f.info()["residual_model"]["harmonic_weights"]
    assert old.version <= (1, 5) and not old.info()["residual_model"]["harmonic_weights"]
    harmonic, static = _kg(X, f.frames(level="harmonic")), _kg(X, old.frames(level="harmonic"))
    assert static > 90.0  # the rest pose alone: no motion at all
    assert harmonic < 5.0  # the motion, as the cage basis carries it
    # the harmonic level is the map of the coefficients the file reports, W_h
    W = f.coefficients()
    mapped = np.einsum("ia,tac->tic", f.basis_matrix, W)
    assert np.abs(mapped - f.frames(level="harmonic")).max() <= 1e-9 * f.header.diagonal
    # and they move: the rest pose's coefficients would be the same in every frame
    assert np.abs(np.diff(W, axis=0)).max() > 0
    # the error bound still holds on every point of every frame
    assert np.linalg.norm(f.frames() - X, axis=2).max() <= report.max_error_bound


def test_the_harmonic_weights_change_no_model_or_full_position(tmp_dir):
    f, _ = _encoded(tmp_dir)
    model, full = f.frames(level="model"), f.frames()
    W_h = f.coefficients()
    stored = f._residual_model.harmonic
    f._residual_model.harmonic = None  # the same file read as if it had none
    try:
        f._recon = None
        assert np.array_equal(f.frames(level="model"), model)
        assert np.array_equal(f.frames(), full)
        W = f.coefficients()
    finally:
        f._residual_model.harmonic = stored
        f._recon = None
    assert not np.array_equal(W, W_h)
    # W_h - W: the model's mean on the vertex functions, plus the harmonic components
    nv = f.cage.n_vertices
    extra = f._residual_model.harmonic_coefficients(np.arange(f.n_frames), nv)
    np.testing.assert_allclose(W_h, W + extra, rtol=0, atol=1e-12 * np.abs(W_h).max())


def test_the_harmonic_level_reads_the_residual_model(tmp_dir):
    f, _ = _encoded(tmp_dir)
    old, _ = _encoded(tmp_dir, format_version="1.5")
    levels = f.levels()
    assert "RBAS" in levels["harmonic"]["reads"] and "RBAS" not in old.levels()["harmonic"]["reads"]
    assert levels["harmonic"]["bytes"] > old.levels()["harmonic"]["bytes"]
    assert levels["full"]["bytes"] == f.size


def test_level_ordered_files_keep_the_format_1_5_harmonic_level(tmp_dir):
    """The level order's harmonic prefix ends before RBAS: such a file has no harmonic weights."""
    f, _ = _encoded(tmp_dir, progressive=True)
    assert f.level_ends is not None and not f.info()["residual_model"]["harmonic_weights"]


def test_pack_round_trip_and_what_unpack_needs():
    rng = np.random.default_rng(3)
    m, F, k, a = 30, 12, 3, 14
    model = ResidualModel(1e-3, np.array([1, 0, 2]), rng.integers(-9, 9, (F, 3)), rng.integers(-9, 9, (k, F, 3)),
                          rng.integers(-50, 50, (m, k)), TRAJECTORY_SPACE)
    model.harmonic, model.harmonic_exponents = rng.integers(-300, 300, (a, 2)), np.array([3, -2])
    payload = model.pack(3)
    assert payload[5] & HARMONIC_BIT and model.minor_version == 6
    back = ResidualModel.unpack(payload, m, F, n_functions=a)
    for part in ("mean", "basis", "weights", "harmonic", "harmonic_exponents"):
        assert np.array_equal(getattr(back, part), getattr(model, part)), part
    with pytest.raises(ValueError, match="number of basis functions"):
        ResidualModel.unpack(payload, m, F)
    with pytest.raises(vhma.CorruptDataError, match="bit 3 is format 1.6"):
        ResidualModel.unpack(payload, m, F, minor=5, n_functions=a)
    with pytest.raises(vhma.CorruptDataError):  # a block for another number of functions
        ResidualModel.unpack(payload, m, F, n_functions=a + 1)


def test_fit_reproduces_weight_fields_that_the_basis_spans():
    """Weights that are exactly fields of the cage basis are fitted to within their rounding."""
    rng = np.random.default_rng(5)
    cage = box_cage([-1.0] * 3, [1.0] * 3, 1)
    basis = vhma.HarmonicBasis(cage, backend="numpy")
    pts = rng.uniform(-0.6, 0.6, (400, 3))
    Phi = basis.values(pts)
    affine = np.stack([pts[:, 0], pts[:, 1] - 2 * pts[:, 2], 1 + pts.sum(axis=1)], axis=1)  # (m, 3)
    weights = np.rint(4000 * affine).astype(np.int64)
    F = 6
    basis = rng.integers(-20, 20, (3, F, 3))
    model = ResidualModel(1e-3, np.zeros(3, np.int64), np.zeros((F, 3), np.int64), basis, weights, TRAJECTORY_SPACE)
    motion = model.positions(0, F)
    norm = motion_norm(motion)
    fit_harmonic_weights(model, Phi, norm)
    r = model.harmonic.shape[1]
    assert model.harmonic.shape[0] == Phi.shape[1] and model.harmonic_exponents.shape == (r,) and 1 <= r <= 3
    # the harmonic level it makes is within the target of the model's motion
    steps = np.ldexp(1.0, -model.harmonic_exponents)
    field = Phi @ (model.harmonic * steps)
    harmonic = np.einsum("ik,ktc->tic", field, model.parts()[1][:r]) + model.parts()[0][:, None, :]
    kg = 100.0 * np.linalg.norm(harmonic - motion) / norm
    assert kg <= HARMONIC_TARGET
    # a model of rank 0, or no motion, is left as it is
    flat = ResidualModel(1e-3, np.zeros(0, np.int64), np.zeros((F, 3), np.int64), np.zeros((0, F, 3), np.int64),
                         np.zeros((400, 0), np.int64), TRAJECTORY_SPACE)
    assert fit_harmonic_weights(flat, Phi, norm).harmonic is None
    model.harmonic = None
    assert fit_harmonic_weights(model, Phi, 0.0).harmonic is None


def test_remux_by_level_takes_the_harmonic_weights_out(tmp_dir):
    """A level-ordered file cannot hold harmonic weights: remuxing to it drops them, and nothing else."""
    from vhma.remux import remux

    f, _ = _encoded(tmp_dir)
    data = open(f"{tmp_dir}/default.vhma", "rb").read()
    ordered = vhma.VhmaFile(remux(data, level_order=True))
    assert ordered.level_ends is not None and not ordered.info()["residual_model"]["harmonic_weights"]
    assert ordered.version == (1, 5)  # its geometric prediction still needs 1.5
    for level in ("model", "full"):
        assert np.array_equal(ordered.frames(level=level), f.frames(level=level)), level
    static = ordered.frames(level="harmonic")
    assert np.abs(np.diff(static, axis=0)).max() == 0  # the rest pose's harmonic level
    back = vhma.VhmaFile(remux(data, level_order=False))  # group order keeps them
    assert back.info()["residual_model"]["harmonic_weights"]
    assert np.array_equal(back.coefficients(), f.coefficients())


@pytest.mark.parametrize("level", ["harmonic", "model", "full"])
def test_harmonic_coefficients_beyond_the_format_limit_are_refused_at_every_level(tmp_dir, level):
    """Section 7.2: a W_h beyond 1e30 makes the file corrupt whichever level a decoder is asked for."""
    f, _ = _encoded(tmp_dir)
    hostile = vhma.open(f"{tmp_dir}/default.vhma")
    hostile._residual_model.harmonic = np.full_like(f._residual_model.harmonic, 2**50)
    hostile._residual_model.harmonic_exponents = np.full_like(f._residual_model.harmonic_exponents, -64)
    with pytest.raises(vhma.CorruptDataError, match="harmonic coefficients beyond"):
        hostile.frames(level=level)
    with pytest.raises(vhma.CorruptDataError, match="harmonic coefficients beyond"):
        hostile.coefficients()

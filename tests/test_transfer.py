"""Spatial deformation transfer: exactness on affine motion, self-transfer, similarity covariance,
errors, the file pipeline and the ground truth of the corpus."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.errors import InvalidInputError, OutsideCageError
from vhma.retarget.transfer import TransferOperator, regularization_samples
from vhma.synthetic import bending_tube, twisting_blocks

SAMPLES = 300  # regularisation samples: enough for the small cages used here, and fast


def _fit(cage: vhma.Cage, reference: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Least-squares harmonic coefficients (F, a, 3) of frames at the reference points."""
    Phi = vhma.HarmonicBasis(cage).values(reference)
    F, m, _ = frames.shape
    W = np.linalg.lstsq(Phi, frames.transpose(1, 0, 2).reshape(m, 3 * F), rcond=None)[0]
    return W.reshape(-1, F, 3).transpose(1, 0, 2)


def _synthesise(cage: vhma.Cage, points: np.ndarray, W: np.ndarray) -> np.ndarray:
    return np.einsum("ma,fak->fmk", vhma.HarmonicBasis(cage).values(points), W)


@pytest.fixture(scope="module")
def tube():
    seq = bending_tube(n_frames=5)
    cage = box_cage([-0.6, -0.6, -0.3], [0.6, 0.6, 2.3], 2)
    W = _fit(cage, seq.reference, seq.frames)
    axis = np.column_stack([np.zeros(9), np.zeros(9), np.linspace(0.15, 1.85, 9)])
    return seq, cage, W, axis


@pytest.fixture(scope="module")
def tube_self(tube):
    """The tube transferred onto itself through another cage."""
    seq, cage, W, axis = tube
    cage_T = box_cage([-0.45, -0.5, -0.2], [0.5, 0.45, 2.2], 3)
    op = TransferOperator(cage, cage_T, axis, axis, n_samples=SAMPLES)
    return cage_T, op, _synthesise(cage_T, seq.reference, op.apply(W))


def _affine_fit(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Best affine map Y ~ X A^T + t; returns (A, t, max residual)."""
    Xh = np.column_stack([X, np.ones(len(X))])
    M = np.linalg.lstsq(Xh, Y, rcond=None)[0]
    return M[:3].T, M[3], float(np.abs(Xh @ M - Y).max())


def test_affine_motion_transfers_exactly_onto_multicomponent_target():
    rng = np.random.default_rng(3)
    cage_S = box_cage([-1, -1, -1], [1, 1, 1], 2)
    basis_S = vhma.HarmonicBasis(cage_S)
    target = twisting_blocks()  # three separate boxes
    ref_T = target.reference
    cage_T = box_cage(ref_T.min(0) - 0.1, ref_T.max(0) + 0.1, 3)
    centres = np.array([[-0.6, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.0, 0.0]])
    r = np.vstack([centres, centres + [0.0, 0.08, 0.05]])
    q = rng.uniform(-0.6, 0.6, r.shape)
    op = TransferOperator(cage_S, cage_T, q, r, n_samples=SAMPLES)
    A = [np.eye(3) + 0.4 * rng.normal(size=(3, 3)) for _ in range(3)]
    b = [rng.normal(size=3) for _ in range(3)]
    W_S = np.stack([basis_S.affine_coefficients(a, t) for a, t in zip(A, b)])
    frames = _synthesise(cage_T, ref_T, op.apply(W_S))
    for f in range(3):
        A_fit, t_fit, resid = _affine_fit(ref_T, frames[f])
        assert resid < 1e-9
        np.testing.assert_allclose(A_fit, A[f], atol=1e-9)
        # the anchor follows the source anchor landmark's displacement, scaled to the target's size
        y0 = r[0] + op.anchor_scale * (A[f] @ q[0] + b[f] - q[0])
        np.testing.assert_allclose(A_fit @ r[0] + t_fit, y0, atol=1e-9)


def test_transfer_onto_a_copy_reproduces_the_source(tube, tube_self):
    seq, _, _, _ = tube
    _, op, frames = tube_self
    diag = np.linalg.norm(np.ptp(seq.reference, axis=0))
    err = np.linalg.norm(frames - seq.frames, axis=2)
    static = np.linalg.norm(seq.reference - seq.frames, axis=2)
    assert err.mean() / diag < 0.005
    assert err.max() / diag < 0.02
    assert err.mean() < 0.05 * static.mean()
    assert op.anchor_scale == pytest.approx(1.0)


def test_uniformly_scaled_target_gives_the_scaled_animation(tube, tube_self):
    seq, cage, W, axis = tube
    cage_T, _, frames = tube_self
    s = 2.5
    cage_big = vhma.Cage(s * cage_T.vertices, cage_T.faces)
    op = TransferOperator(cage, cage_big, axis, s * axis, n_samples=SAMPLES)
    assert op.anchor_scale == pytest.approx(s)
    big = _synthesise(cage_big, s * seq.reference, op.apply(W))
    np.testing.assert_allclose(big, s * frames, atol=1e-8 * s)
    diag = np.linalg.norm(np.ptp(seq.reference, axis=0))
    assert np.linalg.norm(big - s * seq.frames, axis=2).mean() / (s * diag) < 0.005


@pytest.mark.parametrize("scale, shift", [(1.0, [3.0, -2.0, 7.0]), (0.01, [0.0, 0.0, 0.0]), (40.0, [1e3, 0, -5])])
def test_results_do_not_change_when_both_shapes_move(tube, tube_self, scale, shift):
    """Translating and uniformly rescaling both shapes (and the animation) transforms the result alike."""
    seq, cage, _, axis = tube
    cage_T, _, frames = tube_self
    shift = np.asarray(shift)

    def sim(x):
        return scale * np.asarray(x) + shift

    cage_S2 = vhma.Cage(sim(cage.vertices), cage.faces)
    cage_T2 = vhma.Cage(sim(cage_T.vertices), cage_T.faces)
    W2 = _fit(cage_S2, sim(seq.reference), sim(seq.frames))
    op = TransferOperator(cage_S2, cage_T2, sim(axis), sim(axis), n_samples=SAMPLES)
    moved = _synthesise(cage_T2, sim(seq.reference), op.apply(W2))
    np.testing.assert_allclose((moved - shift) / scale, frames, atol=1e-7)


def test_regularization_samples_are_covariant_and_inside():
    cage = box_cage([0, 0, 0], [2, 1, 1], 2)
    pts, w = regularization_samples(cage, 400)
    assert 0.75 * 400 <= len(pts) <= 1.4 * 400
    assert w.sum() == pytest.approx(1.0)
    assert vhma.HarmonicBasis(cage).inside(pts, clearance=1e-3).all()
    moved, _ = regularization_samples(vhma.Cage(3 * cage.vertices + 5, cage.faces), 400)
    np.testing.assert_allclose(moved, 3 * pts + 5, atol=1e-12)


def test_surface_samples_are_covariant_inside_and_cover_thin_parts():
    from vhma.retarget.transfer import surface_regularization_samples

    # an L-shaped cage with a thin arm: every face gets samples, all strictly inside
    cage = box_cage([0, 0, 0], [2, 0.1, 0.1], 2)
    pts, w = surface_regularization_samples(cage, 4 * cage.n_faces)
    assert len(pts) == 4 * cage.n_faces
    assert w.sum() == pytest.approx(1.0)
    assert vhma.HarmonicBasis(cage).inside(pts, clearance=1e-4).all()
    assert np.all((pts[:, 1] > 0) & (pts[:, 1] < 0.1))
    moved, w2 = surface_regularization_samples(vhma.Cage(7 * cage.vertices - 2, cage.faces), 4 * cage.n_faces)
    np.testing.assert_allclose(moved, 7 * pts - 2, atol=1e-12)
    np.testing.assert_allclose(w2, w, atol=1e-15)


def test_sample_count_barely_changes_the_result(tube, tube_self):
    """lambda weights an area mean: 1, 3 or 4 samples per face give nearly the same transfer."""
    seq, cage, W, axis = tube
    cage_T, _, frames = tube_self
    diag = np.linalg.norm(np.ptp(seq.reference, axis=0))
    for n in (cage_T.n_faces, 3 * cage_T.n_faces):
        op = TransferOperator(cage, cage_T, axis, axis, n_samples=n)
        other = _synthesise(cage_T, seq.reference, op.apply(W))
        assert np.linalg.norm(other - frames, axis=2).mean() / diag < 2e-3


def test_synthesize_from_jacobians_matches_apply(tube):
    seq, cage, W, axis = tube
    cage_T = box_cage([-0.5, -0.5, -0.25], [0.5, 0.5, 2.25], 2)
    op = TransferOperator(cage, cage_T, axis, axis, n_samples=SAMPLES)
    G = vhma.HarmonicBasis(cage).gradients(axis)  # (k, a, 3)
    J = np.einsum("ac,kad->kcd", W[2], G)  # J[i][c, d] = d f_c / d x_d
    h0 = vhma.HarmonicBasis(cage).values(axis[:1])[0]
    y0 = axis[0] + (W[2].T @ h0 - axis[0])
    np.testing.assert_allclose(op.synthesize(J, y0[None]), op.apply(W[2]), atol=1e-9)


def test_fixed_and_pinned_constraints(tube):
    seq, cage, W, axis = tube
    cage_T = box_cage([-0.5, -0.5, -0.25], [0.5, 0.5, 2.25], 2)
    pin = np.array([[0.0, 0.0, 1.95]])
    op = TransferOperator(cage, cage_T, axis, axis, fixed=[8], pinned=pin, n_samples=SAMPLES)
    W_T = op.apply(W)
    basis_T, basis_S = vhma.HarmonicBasis(cage_T), vhma.HarmonicBasis(cage)
    pinned_path = np.einsum("a,fak->fk", basis_T.values(pin)[0], W_T)
    np.testing.assert_allclose(pinned_path, np.repeat(pin, len(W), 0), atol=1e-9)
    followed = np.einsum("a,fak->fk", basis_T.values(axis[8:9])[0], W_T)
    source = np.einsum("a,fak->fk", basis_S.values(axis[8:9])[0], W)
    np.testing.assert_allclose(followed, source, atol=1e-9)
    assert op.fixed == [8]


def test_landmark_outside_a_cage_is_named(tube):
    _, cage, _, axis = tube
    cage_T = box_cage([-0.5, -0.5, -0.25], [0.5, 0.5, 2.25], 2)
    bad = axis.copy()
    bad[4] = [0.0, 3.0, 1.0]
    with pytest.raises(OutsideCageError, match="target landmark 4"):
        TransferOperator(cage, cage_T, axis, bad, n_samples=SAMPLES)
    with pytest.raises(OutsideCageError, match="source landmark 4 \\(knee\\)"):
        TransferOperator(cage, cage_T, bad, axis, n_samples=SAMPLES, names=[""] * 4 + ["knee"] + [""] * 4)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"anchor": 12}, "anchor 12"),
        ({"fixed": [-1]}, "fixed landmark -1"),
        ({"smoothness": 0.0}, "smoothness"),
        ({"anchor_scale": -1.0}, "anchor_scale"),
        ({"weights": [1.0, -1.0]}, "weights"),
    ],
)
def test_bad_operator_parameters(tube, kwargs, message):
    _, cage, _, axis = tube
    with pytest.raises(InvalidInputError, match=message):
        TransferOperator(cage, cage, axis, axis, n_samples=SAMPLES, **kwargs)


def test_mismatched_landmark_sets(tube):
    _, cage, _, axis = tube
    with pytest.raises(InvalidInputError, match="matching"):
        TransferOperator(cage, cage, axis, axis[:3], n_samples=SAMPLES)


def test_apply_checks_shapes(tube, tube_self):
    _, _, W, _ = tube
    _, op, _ = tube_self
    with pytest.raises(InvalidInputError, match="source coefficients"):
        op.apply(W[:, :-1])
    assert op.apply(W[0]).shape == (op.n_target_functions, 3)


def test_file_pipeline_onto_another_tessellation(tmp_path, tube):
    """encode -> vhma.retarget.transfer (target: the tube re-tessellated) -> open -> frames.

    The reference for the target's points is the source's harmonic map evaluated at them (what the
    source animation does to those points of space).
    """
    from vhma.synthetic import _tube_mesh

    seq, cage, _, axis = tube
    src_path = tmp_path / "tube.vhma"
    vhma.encode(seq, src_path, cage=cage)
    V, F = _tube_mesh(2.0, 0.25, 23, 17)
    other = vhma.Sequence(V[None], faces=F)
    lm_path = tmp_path / "lm.json"
    lm_path.write_text(json.dumps({"pairs": [{"source": p.tolist(), "target": p.tolist()} for p in axis],
                                   "anchor": 3}))
    cage_T = box_cage([-0.45, -0.5, -0.2], [0.5, 0.45, 2.2], 3)
    out = tmp_path / "other.vhma"
    report = vhma.transfer(src_path, other, lm_path, out, target_cage=cage_T, n_samples=SAMPLES)
    assert report.n_frames == seq.n_frames and report.n_landmarks == len(axis)
    src = vhma.open(src_path)
    expected = _synthesise(src.cage, V, src.coefficients())
    f = vhma.open(out)
    diag = np.linalg.norm(np.ptp(V, axis=0))
    assert np.linalg.norm(f.frames() - expected, axis=2).mean() / diag < 0.005
    prov = f.provenance
    assert prov["source_sha256"] == src.sha256
    assert prov["lambda"] == report.parameters["smoothness"]
    assert prov["landmarks"]["anchor"] == 3
    assert f.info()["transferred"] is True


def test_polygon_soup_target_matches_the_mesh_target(tube, tube_self):
    """The representation of the target does not enter the operator: a soup of the tube's triangles
    (unshared corners) moves exactly as the mesh's vertices do."""
    seq, _, _, _ = tube
    cage_T, op, frames = tube_self
    corners = seq.faces.reshape(-1)
    W_T = op.apply(_fit(tube[1], seq.reference, seq.frames))
    soup_frames = _synthesise(cage_T, seq.reference[corners], W_T)
    np.testing.assert_allclose(soup_frames, frames[:, corners], atol=1e-12)


def test_cli_transfer(tmp_path, tube):
    from vhma.cli.main import main

    seq, cage, _, axis = tube
    src = tmp_path / "tube.vhma"
    vhma.encode(seq, src, cage=cage)
    target = tmp_path / "target.npz"
    vhma.save_sequence(seq.replace(frames=seq.reference[None]), target)
    cage_path = tmp_path / "cage.obj"
    box_cage([-0.45, -0.5, -0.2], [0.5, 0.45, 2.2], 3).save(cage_path)
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"segments": [{"source": [axis[0].tolist(), axis[-1].tolist()],
                                            "target": [axis[0].tolist(), axis[-1].tolist()], "samples": 9}]}))
    out = tmp_path / "out.vhma"
    decoded = tmp_path / "out_frames.npz"
    code = main(["transfer", str(src), "--target", str(target), "-l", str(lm), "-o", str(out),
                 "--target-cage", str(cage_path), "--samples", str(SAMPLES), "--decode", str(decoded)])
    assert code == 0 and out.is_file() and decoded.is_file()
    np.testing.assert_allclose(vhma.load_sequence(decoded).frames, vhma.open(out).frames(), atol=1e-3)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"pairs": [{"source": [0, 0, 1], "target": [5, 5, 5]}]}))
    assert main(["transfer", str(src), "--target", str(target), "-l", str(bad), "-o", str(out),
                 "--target-cage", str(cage_path), "--samples", str(SAMPLES)]) == 3


# ---- ground truth (corpus) -------------------------------------------------------------------------


def _corpus():
    from vhma.io.corpus import corpus_dir

    return corpus_dir()


@pytest.mark.slow
@pytest.mark.corpus
def test_cat_to_lion_beats_the_static_target():
    corpus = _corpus()
    if corpus is None:
        pytest.skip("the shared corpus (../shared/corpus) is absent")
    import argparse

    from vhma.bench.transfer import _run_pair

    args = argparse.Namespace(cage_faces=500, smoothness=None, samples=None, cage_cache=None)
    r = _run_pair("cat-lion", corpus, args)
    assert r["error_percent"] < 0.5 * r["static_error_percent"]


# ---- ground contacts ---------------------------------------------------------------------------------


def _slab_points(lo, hi, n=7, n_sole=40):
    """A coarse grid of a box and a dense grid of its bottom face (its sole)."""
    axes = [np.linspace(lo[d], hi[d], n) for d in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    u, v = np.meshgrid(np.linspace(lo[0], hi[0], n_sole), np.linspace(lo[2], hi[2], n_sole), indexing="ij")
    sole = np.column_stack([u.ravel(), np.full(u.size, lo[1]), v.ravel()])
    return np.vstack([grid, sole])


@pytest.fixture(scope="module")
def grounded():
    """A block standing on y = 0 (source) and a wider one (target), with landmarks along the middle."""
    src = _slab_points([-0.5, 0.0, -0.5], [0.5, 1.0, 0.5])
    tgt = _slab_points([-0.8, 0.0, -0.6], [0.8, 1.2, 0.6])
    cage_S = box_cage([-0.7, -0.2, -0.7], [0.7, 1.2, 0.7], 2)
    cage_T = box_cage([-1.0, -0.2, -0.8], [1.0, 1.4, 0.8], 2)
    q = np.array([[0.0, 0.1, 0.0], [0.0, 0.5, 0.0], [0.0, 0.9, 0.0], [0.3, 0.5, 0.2]])
    r = q * [1.6, 1.2, 1.2]
    op = TransferOperator(cage_S, cage_T, q, r, anchor=1, n_samples=SAMPLES)
    return src, tgt, op


def test_contacts_hold_the_feet_on_the_ground_only_when_the_source_touches(grounded):
    from vhma.retarget.contacts import contact_constraints

    src, tgt, op = grounded
    basis_S = vhma.HarmonicBasis(op.source_cage)
    c, s = np.cos(0.3), np.sin(0.3)
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    W = np.stack([
        basis_S.affine_coefficients(np.eye(3), [0.0, 0.0, 0.0]),  # standing
        basis_S.affine_coefficients(np.eye(3), [0.0, 0.4, 0.0]),  # lifted: no contact
        basis_S.affine_coefficients(np.diag([1.0, 0.8, 1.0]), [0.1, 0.0, 0.0]),  # squashed, still touching
        basis_S.affine_coefficients(tilt, [0.0, 0.0, 0.0]),  # tilted about x: one edge touches
    ])
    cc = contact_constraints(op, src, tgt)
    assert cc.target_soles.n_soles == 1
    active = cc.contacts(W)[:, 0]
    assert active.tolist() == [True, False, True, True]
    free, fixed = op.apply(W), cc.apply(W)
    np.testing.assert_allclose(fixed[1], free[1], atol=1e-12)  # no contact: the plain operator
    h = vhma.HarmonicBasis(op.target_cage).values(cc.target_soles.points)
    g = cc.target_soles.ground
    diag = op.target_cage.diagonal
    for f in (0, 2, 3):
        y = h @ fixed[f][:, 1]
        assert y.min() >= g - 1e-4 * diag  # no sampled sole point sinks
        # the sole's flat bottom rests on the ground (stiff springs: to 1e-4 of the diagonal)
        assert np.abs(y[cc._flat] - g).max() <= 1e-4 * diag
    # the other two coordinates are the operator's
    np.testing.assert_allclose(fixed[:, :, [0, 2]], free[:, :, [0, 2]], atol=1e-12)


def test_contacts_refuse_shapes_without_extent():
    from vhma.retarget.contacts import find_soles

    flat = np.column_stack([np.linspace(0, 1, 10), np.zeros(10), np.linspace(0, 1, 10)])
    with pytest.raises(InvalidInputError, match="no extent along the up axis"):
        find_soles(flat)


def test_coinciding_landmarks_are_refused_with_a_reason(tube):
    _, cage, _, axis = tube
    dup = axis.copy()
    dup[5] = dup[2]
    with pytest.raises(InvalidInputError, match="source landmarks 2 and 5 coincide"):
        TransferOperator(cage, cage, dup, axis, n_samples=SAMPLES)


def test_cli_transfer_fix_contacts(tmp_path, grounded):
    from vhma.cli.main import main

    src_pts, tgt_pts, op = grounded
    c, s = np.cos(0.2), np.sin(0.2)
    frames = np.stack([src_pts, src_pts + [0.0, 0.3, 0.0], src_pts @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])])
    frames[2, :, 1] -= frames[2, :, 1].min()  # tilted, standing on one edge
    src = tmp_path / "block.vhma"
    vhma.encode(vhma.Sequence(frames, reference=src_pts), src, cage=op.source_cage)
    target = tmp_path / "target.npz"
    vhma.save_sequence(vhma.Sequence(tgt_pts[None]), target)
    cage_path = tmp_path / "cage.obj"
    op.target_cage.save(cage_path)
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"pairs": [{"source": a.tolist(), "target": b.tolist()}
                                        for a, b in zip(op.landmarks_source, op.landmarks_target)], "anchor": 1}))
    out, decoded = tmp_path / "out.vhma", tmp_path / "out.npz"
    code = main(["transfer", str(src), "--target", str(target), "-l", str(lm), "-o", str(out), "--target-cage",
                 str(cage_path), "--samples", str(SAMPLES), "--fix-contacts", "--decode", str(decoded)])
    assert code == 0
    y = vhma.load_sequence(decoded).frames[:, :, 1]
    diag = np.linalg.norm(np.ptp(tgt_pts, axis=0))
    ground = tgt_pts[:, 1].min()
    assert abs(y[0].min() - ground) < 1e-3 * diag and abs(y[2].min() - ground) < 1e-3 * diag
    assert y[1].min() > ground + 0.1  # lifted: not pulled down
    assert vhma.open(out).provenance["operator"]["contacts"]["target_soles"] == 1


@pytest.mark.slow
@pytest.mark.corpus
def test_horse_to_elephant_contacts_hold_the_feet():
    """The issue's contact check: feet within 0.1 % of the diagonal of the ground where the source's
    touch it, the mean error raised by at most 5 %."""
    corpus = _corpus()
    if corpus is None:
        pytest.skip("the shared corpus (../shared/corpus) is absent")
    import argparse

    from vhma.bench.transfer import _run_pair

    args = argparse.Namespace(cage_faces=500, smoothness=None, samples=None, cage_cache=None, fix_contacts=True)
    r = _run_pair("horse-elephant", corpus, args)
    c = r["contacts"]
    assert c["held_sole_frames"] > 0
    assert c["fixed"]["max_gap_percent"] < 0.1
    assert c["error_percent"] <= 1.05 * r["error_percent"]

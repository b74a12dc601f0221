"""Rotation-aware Jacobian blending: rotation algebra, exact affine transfer, pure rotations kept."""

from __future__ import annotations

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.errors import InvalidInputError
from vhma.retarget.rotation_blend import RotationBlend, blend_weights, polar, rotation_exp, rotation_log

SAMPLES = 200


def test_log_exp_and_polar_round_trip():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(50, 3))
    w *= (rng.uniform(0.0, np.pi - 1e-3, 50) / np.linalg.norm(w, axis=1))[:, None]
    R = rotation_exp(w)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(rotation_log(R), w, atol=1e-9)
    J = rng.normal(size=(50, 3, 3))
    Rp, S = polar(J)
    np.testing.assert_allclose(Rp @ S, J, atol=1e-12)
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), atol=1e-12)
    assert np.allclose(np.linalg.det(Rp), 1.0)


def test_blending_two_rotations_does_not_shrink():
    """Halfway between landmarks turned by 0 and 120 degrees about z: a 60-degree rotation, no shrink
    (the linear average of the two matrices would shrink to half in the xy plane)."""
    R = rotation_exp(np.array([[0.0, 0, 0], [0, 0, 2 * np.pi / 3]]))
    w = blend_weights(np.array([[0.5, 0.0, 0.0]]), np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    np.testing.assert_allclose(w, [[0.5, 0.5]])
    mid = rotation_exp(w @ rotation_log(R))[0]
    np.testing.assert_allclose(mid, rotation_exp(np.array([0, 0, np.pi / 3])), atol=1e-12)
    assert np.linalg.det(0.5 * (R[0] + R[1])) < 0.3  # what a linear blend would give


@pytest.fixture(scope="module")
def blend():
    rng = np.random.default_rng(3)
    cage_S = box_cage([-1, -1, -1], [1, 1, 1], 2)
    cage_T = box_cage([-1.5, -1, -1], [1.5, 1, 1], 2)
    q = rng.uniform(-0.6, 0.6, (8, 3))
    r = q * [1.4, 0.9, 0.9]
    rb = RotationBlend(cage_S, cage_T, q, r, blend_points=rng.uniform(-0.8, 0.8, (40, 3)), n_samples=SAMPLES)
    return rb, vhma.HarmonicBasis(cage_S), vhma.HarmonicBasis(cage_T), r


@pytest.mark.parametrize("kind", ["affine", "rotation"])
def test_affine_and_rotation_motion_transfer_exactly(blend, kind):
    rb, basis_S, basis_T, r = blend
    rng = np.random.default_rng(5)
    A = rotation_exp(rng.normal(size=3)) if kind == "rotation" else np.eye(3) + 0.4 * rng.normal(size=(3, 3))
    W = basis_S.affine_coefficients(A, rng.normal(size=3))
    np.testing.assert_allclose(rb.blended_jacobians(W[None])[0], np.broadcast_to(A, (40, 3, 3)), atol=1e-12)
    W_T = rb.apply(W)
    pts = np.vstack([r, rb.blend_points])
    np.testing.assert_allclose(np.einsum("ac,kad->kcd", W_T, basis_T.gradients(pts)),
                               np.broadcast_to(A, (len(pts), 3, 3)), atol=1e-9)


def test_blend_at_a_landmark_is_its_jacobian(blend):
    rb, basis_S, _, r = blend
    op = rb.operator
    rb2 = RotationBlend(op.source_cage, op.target_cage, op.landmarks_source, r, blend_points=r[:3],
                        n_samples=SAMPLES)
    W = np.random.default_rng(1).normal(scale=0.1, size=(basis_S.n_functions, 3))
    W += basis_S.affine_coefficients(np.eye(3), [0, 0, 0])
    J = np.einsum("ac,kad->kcd", W, basis_S.gradients(op.landmarks_source[:3]))
    np.testing.assert_allclose(rb2.blended_jacobians(W[None])[0], J, atol=1e-9)


def test_bad_blend_parameters(blend):
    rb, _, _, r = blend
    op = rb.operator
    with pytest.raises(InvalidInputError, match="blend_weight"):
        RotationBlend(op.source_cage, op.target_cage, op.landmarks_source, r, blend_points=r, blend_weight=0.0)
    with pytest.raises(InvalidInputError, match="target_reference or blend_points"):
        RotationBlend(op.source_cage, op.target_cage, op.landmarks_source, r)

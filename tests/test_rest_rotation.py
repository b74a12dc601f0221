"""Per-pair rest rotations of deformation transfer: a pair's source Jacobian ``J`` is transferred as
``J C``, read from and written to the landmark JSON, and refused when ``C`` is not a rotation."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.errors import InvalidInputError
from vhma.retarget.landmarks import Landmarks, load_landmarks
from vhma.retarget.transfer import TransferOperator

S = box_cage([-1, -1, -1], [1, 1, 1], 1)
T = box_cage([-2, -1, -1], [2, 1, 1], 2)
Q = np.array([[0.0, 0, 0], [0.5, 0.2, 0.1], [-0.4, 0.3, -0.2], [0.1, -0.5, 0.4], [-0.3, -0.2, -0.5]])
R = Q * [1.8, 0.9, 0.9]


def _turn(axis, degrees):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis, float)).as_matrix()


def test_rest_rotation_transfers_J_times_C():
    """With the anchor at the origin (its displacement is zero for every linear map), transferring the
    linear map A with rest rotations C equals transferring A C without them."""
    C = _turn([1, 0, 0], 50)
    A = np.array([[1.1, 0.2, 0.0], [-0.1, 0.9, 0.3], [0.05, 0.0, 1.2]])
    basis = vhma.HarmonicBasis(S)
    rotated = TransferOperator(S, T, Q, R, rest_rotations=np.repeat(C[None], len(Q), axis=0), n_samples=200)
    plain = TransferOperator(S, T, Q, R, n_samples=200)
    got = rotated.apply(basis.affine_coefficients(A, [0, 0, 0]))
    want = plain.apply(basis.affine_coefficients(A @ C, [0, 0, 0]))
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
    # identity rotations change nothing
    same = TransferOperator(S, T, Q, R, rest_rotations=np.repeat(np.eye(3)[None], len(Q), axis=0), n_samples=200)
    W = basis.affine_coefficients(A, [0.1, 0, 0])
    assert np.allclose(same.apply(W), plain.apply(W), rtol=1e-12, atol=1e-12)


def test_rest_rotation_round_trips_through_json(tmp_path):
    C = _turn([0, 1, 0], 30)
    doc = {"pairs": [{"source": q.tolist(), "target": r.tolist()} for q, r in zip(Q, R)]}
    doc["pairs"][2]["rest_rotation"] = C.tolist()
    path = tmp_path / "lm.json"
    path.write_text(json.dumps(doc))
    lm = load_landmarks(path)
    assert np.allclose(lm.pairs[2].rest_rotation, C) and lm.pairs[0].rest_rotation is None
    resolved = lm.resolve(Q, R)
    assert resolved.rest_rotations.shape == (len(Q), 3, 3)
    assert np.allclose(resolved.rest_rotations[2], C) and np.allclose(resolved.rest_rotations[0], np.eye(3))
    lm.save(tmp_path / "again.json")
    assert np.allclose(load_landmarks(tmp_path / "again.json").pairs[2].rest_rotation, C)
    assert Landmarks.from_dict({"pairs": doc["pairs"][:1]}).resolve(Q, R).rest_rotations is None


@pytest.mark.parametrize("bad", [[[1, 0], [0, 1]], [[2, 0, 0], [0, 1, 0], [0, 0, 1]],
                                 [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "x", [[float("nan")] * 3] * 3])
def test_rest_rotation_must_be_a_rotation(bad):
    doc = {"pairs": [{"source": [0, 0, 0], "target": [0, 0, 0], "rest_rotation": bad}]}
    with pytest.raises(InvalidInputError, match="rest_rotation"):
        Landmarks.from_dict(doc)

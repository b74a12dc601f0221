"""Rotation-aware Jacobian blending for deformation transfer (a per-frame step on one factorisation).

Between landmarks, the linear synthesis of :class:`~vhma.retarget.transfer.TransferOperator` interpolates the
landmark Jacobians linearly: two landmarks turned by different rotations get a shrunk, sheared
Jacobian between them, and a part without landmarks gets whatever the Hessian energy extrapolates.
This step adds, at ``n_blend`` points spread over the target (farthest-point samples of its reference
points), soft Jacobian targets blended from the landmark Jacobians the rotation-aware way:

* each source landmark Jacobian ``J_i = W_S^T G_S(q_i)`` is split by polar decomposition
  ``J_i = R_i S_i`` (rotation times symmetric stretch);
* at a blend point ``b`` the rotations are averaged in the tangent space at the anchor landmark's
  rotation ``R_0`` (log-rotation blending), ``R_b = R_0 exp(sum_i w_bi log(R_0^T R_i))``, and the
  stretches linearly, ``S_b = sum_i w_bi S_i``; ``J_b = R_b S_b``;
* the weights ``w_bi`` are normalised inverse fourth powers of the distances from ``b`` to the target
  landmarks (the nearest landmarks dominate);
* the energy gains ``beta_b |W_T^T G_T(b) - J_b|_F^2`` with ``beta_b = blend_weight * sum_i omega_i /
  n_blend`` (the blend terms together weigh ``blend_weight`` times the landmark terms).

The blend terms' Gram matrix joins ``Q`` before the one Cholesky factorisation; per frame only the
right-hand side changes, so ``W_T = T W_S + c + M vec(J_b)`` with ``M`` precomputed (the constrained
solve of the blend right-hand sides). Affine source motion gives equal ``J_i = A`` everywhere, hence
``J_b = A`` and the affine target motion, exactly; pure rotations are blended without shrinking.

This step is a library option, not used by :func:`vhma.retarget.transfer`: on the corpus pairs the blended
targets moved the result away from the Sumner-Popovic ground truth (``vhma bench transfer`` numbers
are in the project's issue notes).
"""

from __future__ import annotations

import time

import numpy as np

from vhma.basis.harmonic import HarmonicBasis
from vhma.errors import InvalidInputError
from vhma.retarget.transfer import TransferOperator, _stack_gradients, check_inside

__all__ = ["RotationBlend", "polar", "rotation_log", "rotation_exp", "blend_weights", "DEFAULT_BLEND_WEIGHT",
           "DEFAULT_BLEND_POINTS"]

#: total weight of the blend terms relative to the landmark terms
DEFAULT_BLEND_WEIGHT = 0.5
#: number of blend points on the target
DEFAULT_BLEND_POINTS = 150


def polar(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polar decomposition ``J = R S`` of (..., 3, 3) matrices: ``R`` a rotation, ``S`` symmetric.

    Where ``det J < 0`` the smallest singular direction is flipped so that ``R`` stays a rotation.
    """
    U, s, Vt = np.linalg.svd(J)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    s = s.copy()
    s[..., 2] *= d
    R = U @ Vt
    S = np.einsum("...ji,...j,...jl->...il", Vt, s, Vt)
    return R, S


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of rotations (..., 3, 3) (angle in [0, pi] times the unit axis)."""
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(c)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(theta)
    small = s < 1e-8
    scale = np.where(small, 0.5, theta / (2.0 * np.where(small, 1.0, s)))
    out = w * scale[..., None]
    # near pi the skew part vanishes: read the axis off the symmetric part
    near_pi = small & (c < 0)
    if np.any(near_pi):
        B = (R[near_pi] + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diagonal(B, axis1=-2, axis2=-1), 0.0, None))
        k = np.argmax(axis, axis=-1)
        rows = B[np.arange(B.shape[0]), k]
        axis = rows / np.linalg.norm(rows, axis=-1, keepdims=True)
        out[near_pi] = axis * np.pi
    return out


def rotation_exp(w: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) of rotation vectors (..., 3) (Rodrigues)."""
    theta = np.linalg.norm(w, axis=-1)
    small = theta < 1e-12
    k = w / np.where(small, 1.0, theta)[..., None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = np.sin(theta)[..., None, None], np.cos(theta)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def blend_weights(points: np.ndarray, landmarks: np.ndarray, power: float = 4.0) -> np.ndarray:
    """Normalised inverse-distance weights (n, k) of ``landmarks`` at ``points``."""
    d = np.linalg.norm(points[:, None, :] - landmarks[None, :, :], axis=-1)
    d = np.maximum(d, 1e-12 * max(float(d.max()), 1e-300))
    w = d ** (-power)
    return w / w.sum(1, keepdims=True)


def _farthest_points(P: np.ndarray, n: int) -> np.ndarray:
    centre = P.mean(0)
    chosen = [int(np.argmin(np.linalg.norm(P - centre, axis=1)))]
    dist = np.linalg.norm(P - P[chosen[0]], axis=1)
    for _ in range(min(n, P.shape[0]) - 1):
        nxt = int(np.argmax(dist))
        if dist[nxt] <= 0:
            break
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(P - P[nxt], axis=1))
    return P[chosen]


class RotationBlend:
    """Deformation transfer with rotation-aware blended Jacobian targets (module docstring).

    Parameters
    ----------
    source_cage, target_cage, source_points, target_points
        As for :class:`~vhma.retarget.transfer.TransferOperator`.
    target_reference : array_like, shape (m, 3), optional
        Points of the target shape the blend points are drawn from (default: the regularisation
        samples' region is not used; then ``blend_points`` must be given).
    blend_points : array_like, shape (n, 3), optional
        Explicit blend points (strictly inside the target cage).
    n_blend : int
        Number of blend points drawn from ``target_reference``.
    blend_weight : float
        Total weight of the blend terms relative to the landmark terms.
    **options
        Further :class:`~vhma.retarget.transfer.TransferOperator` arguments (anchor, fixed, weights, ...).

    Attributes
    ----------
    operator : TransferOperator
        The factorised operator (its ``Q`` includes the blend terms).
    """

    def __init__(self, source_cage, target_cage, source_points, target_points, target_reference=None,
                 blend_points=None, n_blend: int = DEFAULT_BLEND_POINTS, blend_weight: float = DEFAULT_BLEND_WEIGHT,
                 **options) -> None:
        t0 = time.perf_counter()
        if not np.isfinite(blend_weight) or blend_weight <= 0:
            raise InvalidInputError(f"blend_weight must be a positive number, got {blend_weight}")
        bt = options.pop("target_basis", None) or HarmonicBasis(target_cage)
        if blend_points is None:
            if target_reference is None:
                raise InvalidInputError("rotation blend: give target_reference or blend_points")
            P = np.asarray(target_reference, dtype=np.float64).reshape(-1, 3)
            P = P[bt.inside(P, clearance=1e-6 * target_cage.diagonal)]
            if P.shape[0] == 0:
                raise InvalidInputError("rotation blend: no target point lies strictly inside the target cage")
            blend_points = _farthest_points(P, int(n_blend))
        b = np.asarray(blend_points, dtype=np.float64).reshape(-1, 3)
        check_inside(bt, b, "blend point")
        r = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
        k = r.shape[0]
        lw = options.get("weights")
        total = float(k if lw is None else np.sum(lw))
        beta = np.full(b.shape[0], blend_weight * total / b.shape[0])
        Gb = _stack_gradients(bt.gradients(b), beta)  # (a_T, 3 n_b), sqrt(beta) folded in
        op = TransferOperator(source_cage, target_cage, source_points, target_points, target_basis=bt,
                              extra_gram=Gb @ Gb.T, **options)
        X = op.solve_q(Gb)
        self._M = X - op._Z @ (op._S_inv @ (op._C.T @ X))  # constrained solve of unit blend targets
        self._sqrt_beta = np.sqrt(beta)
        self._GS = _stack_gradients(op.source_basis.gradients(op.landmarks_source), np.ones(k))  # (a_S, 3k)
        self._W = blend_weights(b, op.landmarks_target)  # (n_b, k)
        self.operator = op
        self.blend_points = b
        self.blend_weight = float(blend_weight)
        self.setup_seconds = time.perf_counter() - t0

    @property
    def n_source_functions(self) -> int:
        return self.operator.n_source_functions

    def blended_jacobians(self, coefficients) -> np.ndarray:
        """The blend targets ``J_b`` (F, n_b, 3, 3) of source coefficient frames (F, a_S, 3)."""
        W = np.asarray(coefficients, dtype=np.float64)
        F, a_S, _ = W.shape
        k = self._W.shape[1]
        # J[f, i, c, d] = d f_c / d x_d at landmark i: one GEMM over all frames
        J = (W.transpose(0, 2, 1).reshape(F * 3, a_S) @ self._GS).reshape(F, 3, k, 3).transpose(0, 2, 1, 3)
        R, S = polar(J)
        R0 = R[:, self.operator.anchor]  # (F, 3, 3)
        omega = rotation_log(np.einsum("fji,fkjl->fkil", R0, R))  # (F, k, 3)
        Rb = np.einsum("fij,fbjl->fbil", R0, rotation_exp(np.einsum("bk,fkd->fbd", self._W, omega)))
        Sb = np.einsum("bk,fkij->fbij", self._W, S)
        return Rb @ Sb

    def apply(self, coefficients) -> np.ndarray:
        """Target coefficients (a_T, 3) or (F, a_T, 3) for source coefficients (a_S, 3) or (F, a_S, 3)."""
        W = np.asarray(coefficients, dtype=np.float64)
        single = W.ndim == 2
        W = W[None] if single else W
        out = self.operator.apply(W)
        Jb = self.blended_jacobians(W)  # (F, n_b, 3, 3)
        F, n_b = Jb.shape[:2]
        # vec[f, 3b + d, c] = sqrt(beta_b) J_b[c, d]
        vec = (self._sqrt_beta[None, :, None, None] * np.swapaxes(Jb, 2, 3)).reshape(F, 3 * n_b, 3)
        out += np.einsum("ap,fpc->fac", self._M, vec, optimize=True)
        return out[0] if single else out

    __call__ = apply

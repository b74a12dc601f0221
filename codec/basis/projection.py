"""Analysis: least-squares projection of frames onto a harmonic basis, factorised once.

The basis matrix ``Phi = [h_j(p_i)]`` is ill-conditioned (its column-scaled condition number grows
by orders of magnitude where the points fill little of the cage), so the fit never uses normal
equations. With column scaling
``D`` (inverse column norms) and the SVD ``Phi D = U S V^T``, each frame is fitted as the best
affine map plus a Tikhonov-filtered correction:

    W = W_affine + D V diag(s / (s^2 + mu)) U^T (P - Phi W_affine),   mu = (regularization * s_max)^2

The affine part is exact (the basis reproduces affine maps), so affine motion is recovered without
bias whatever ``regularization``; the filter damps only the directions the reference points barely
determine, which otherwise cost bits and make the map oscillate between the points (and so spoil
the Jacobians that transfer reads).
"""

from __future__ import annotations

import numpy as np

__all__ = ["Projector", "DEFAULT_REGULARIZATION"]

#: default relative Tikhonov parameter of the fit
DEFAULT_REGULARIZATION = 1e-3


def _largest_eigenvalue(gram: np.ndarray, iterations: int = 60) -> float:
    """Largest eigenvalue of a symmetric positive semi-definite matrix by power iteration (an upper
    estimate: the last Rayleigh quotient, raised by the residual's norm)."""
    v = np.full(gram.shape[0], 1.0 / np.sqrt(gram.shape[0]))
    value = 0.0
    for _ in range(iterations):
        w = gram @ v
        value = float(v @ w)
        norm = float(np.linalg.norm(w))
        if norm == 0.0:
            return 0.0
        residual = float(np.linalg.norm(w - value * v))
        v = w / norm
        if residual <= 1e-6 * value:
            break
    return value + residual


class Projector:
    """Regularised least-squares solver for ``Phi W ~ P`` with one factorisation for all frames.

    Parameters
    ----------
    Phi : ndarray, shape (m, a)
        Basis matrix at the reference points.
    reference : ndarray, shape (m, 3)
        The points ``Phi`` was evaluated at (for the affine part of the fit).
    affine_coefficients : callable
        ``(A, b) -> W`` of the basis (:meth:`HarmonicBasis.affine_coefficients`).
    regularization : float
        Relative Tikhonov parameter; 0 gives the plain least-squares fit (singular values below
        1e-12 of the largest are then dropped).
    solver : str
        ``svd`` (one SVD of the column-scaled basis matrix) or ``gram`` (Cholesky of its regularised
        normal equations; needs ``regularization > 0``).
    gram : ndarray, shape (a, a), optional
        ``Phi^T Phi`` where the caller has it (the ``gram`` solver then skips that product).
    """

    def __init__(self, Phi: np.ndarray, reference: np.ndarray, affine_coefficients,
                 regularization: float = DEFAULT_REGULARIZATION, solver: str = "svd",
                 gram: np.ndarray | None = None) -> None:
        Phi = np.asarray(Phi, dtype=np.float64)
        if not regularization >= 0:
            raise ValueError("regularization must be non-negative")
        if solver not in ("svd", "gram"):
            raise ValueError(f"unknown solver {solver!r} (svd or gram)")
        self.Phi = Phi
        normal = solver == "gram" and regularization > 0
        if normal and gram is None:
            gram = Phi.T @ Phi
        # the column norms: from the normal equations' diagonal where they are formed (no pass over Phi)
        norms = np.sqrt(np.diag(gram)) if normal else np.linalg.norm(Phi, axis=0)
        norms[norms == 0] = 1.0
        scale = 1.0 / norms
        self._U = self._solve = None
        if normal:
            # the same Tikhonov filter from the normal equations: (A^T A + mu I)^-1 A^T, A = Phi D
            # (never formed: A^T r = D Phi^T r); mu bounds their condition number by 1 / regularization^2,
            # so Cholesky is accurate
            gram = gram * np.outer(scale, scale)
            top = _largest_eigenvalue(gram)
            s = None  # the condition number is not computed (it would cost the SVD this solver avoids)
            mu = regularization**2 * top
            gram[np.diag_indices_from(gram)] += mu
            import scipy.linalg  # heavy: imported where the projection is made, not by decoders

            self._solve = (scipy.linalg.cho_factor(gram), scale)
        else:
            U, s, Vt = np.linalg.svd(Phi * scale, full_matrices=False)
            mu = (regularization * s[0]) ** 2
            with np.errstate(divide="ignore"):
                filt = np.where(s > 1e-12 * s[0], s / (s * s + mu), 0.0)
            self._U = U
            self._right = (Vt.T * filt) * scale[:, None]  # D V diag(filter)  (a, a)
        self.singular_values = s
        self.regularization = regularization
        # affine part: least squares of [p 1] -> P, mapped to coefficients linearly
        m = reference.shape[0]
        X = np.hstack([reference, np.ones((m, 1))])
        self._affine_solve = np.linalg.pinv(X)  # (4, m)
        self._points_affine = X  # (m, 4): [p 1]
        self._affine_coefficients = affine_coefficients

    @property
    def condition_number(self) -> float | None:
        """Condition number of the column-scaled basis matrix (None: not computed, ``solver="gram"``)."""
        s = self.singular_values
        if s is None:
            return None
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    def solve_frames(self, frames: np.ndarray) -> np.ndarray:
        """Coefficients (F, a, 3) of frames (F, m, 3)."""
        frames = np.asarray(frames, dtype=np.float64)
        F, m, _ = frames.shape
        flat = np.transpose(frames, (1, 0, 2)).reshape(m, 3 * F)
        Aff = (self._affine_solve @ flat).reshape(4, F, 3)
        W_aff = np.stack([self._affine_coefficients(Aff[:3, f].T, Aff[3, f]) for f in range(F)])  # (F, a, 3)
        # the residual P - Phi W_affine is P - X Aff, since the basis reproduces affine maps (to
        # rounding): formed from the points (X Aff), it needs one product with the basis, not two
        residual = flat - self._points_affine @ Aff.reshape(4, 3 * F)
        if self._solve is not None:
            factor, scale = self._solve
            import scipy.linalg

            dW = scipy.linalg.cho_solve(factor, (self.Phi.T @ residual) * scale[:, None]) * scale[:, None]
        else:
            dW = self._right @ (self._U.T @ residual)
        return W_aff + np.transpose(dW.reshape(-1, F, 3), (1, 0, 2))

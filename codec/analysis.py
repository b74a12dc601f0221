"""Analysis: least-squares projection of frames onto a harmonic basis, factorised once.

The basis matrix ``Phi = [h_j(p_i)]`` is ill-conditioned (condition numbers of 1e3 to 1e5), so the
fit uses a column-scaled SVD rather than normal equations: ``Phi D = U S V^T`` with ``D`` the inverse
column norms, and ``W = D V S^+ U^T P``. Singular values below ``rcond * s_max`` are truncated, which
keeps coefficients bounded along directions the reference points do not determine.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Projector"]


class Projector:
    """Least-squares solver for ``min_W ||Phi W - P||`` with one factorisation shared by all frames.

    Parameters
    ----------
    Phi : ndarray, shape (m, a)
        Basis matrix at the reference points.
    rcond : float
        Relative cut-off for singular values of the column-scaled matrix.
    """

    def __init__(self, Phi: np.ndarray, rcond: float = 1e-6) -> None:
        Phi = np.asarray(Phi, dtype=np.float64)
        norms = np.linalg.norm(Phi, axis=0)
        norms[norms == 0] = 1.0
        self.scale = 1.0 / norms
        U, s, Vt = np.linalg.svd(Phi * self.scale, full_matrices=False)
        keep = s > rcond * s[0]
        self.rank = int(keep.sum())
        self.singular_values = s
        self._U = U[:, keep]
        self._right = (Vt[keep].T / s[keep]) * self.scale[:, None]  # D V S^-1  (a, r)

    @property
    def condition_number(self) -> float:
        """Condition number of the column-scaled basis matrix."""
        return float(self.singular_values[0] / self.singular_values[-1])

    def solve(self, P: np.ndarray) -> np.ndarray:
        """Coefficients for targets ``P`` of shape (m, ...) -> (a, ...)."""
        P = np.asarray(P, dtype=np.float64)
        flat = P.reshape(P.shape[0], -1)
        W = self._right @ (self._U.T @ flat)
        return W.reshape((self._right.shape[0],) + P.shape[1:])

    def solve_frames(self, frames: np.ndarray) -> np.ndarray:
        """Coefficients (F, a, 3) of frames (F, m, 3)."""
        F, m, _ = frames.shape
        W = self.solve(np.transpose(frames, (1, 0, 2)).reshape(m, 3 * F))
        return np.transpose(W.reshape(-1, F, 3), (1, 0, 2))

"""Quantizers and model fitting of the encoder: coefficients (direct or low rank), residual lattices,
the residual model.

The coded forms are :mod:`vhma.format.coefficients`, :mod:`vhma.format.residuals` and
:mod:`vhma.format.residual_model`. Summary of the coefficient representations:

Coefficients are measured in *step units*: ``Z = (W - W_id) / q`` with ``q_j`` the per-function step
(``QPAR``) and ``W_id`` the identity map's coefficients. Two representations:

* **direct** (coefficient mode 0): ``K_t = round(Z_t)`` per frame, delta-coded along time.
* **low-rank** (coefficient mode 1): ``Z_t ~ K_mean + sum_k (tau * c_tk) B_k`` with integer mean
  ``K_mean`` (a, 3), integer basis ``B`` (r, a, 3) stored once in the ``CBAS`` chunk, and integer
  weights ``c`` (F, r) per frame group. It costs ``(r + 1) 3a`` basis values plus ``r`` values per
  frame instead of ``3a`` per frame, and decoding needs one small ``(n x r) (r x 3m)`` product per
  group instead of the full ``Phi W``.
"""

from __future__ import annotations

import math

import numpy as np

from vhma.format.coefficients import LowRankModel
from vhma.format.residual_model import SHAPE_SPACE, TRAJECTORY_SPACE, ResidualModel

__all__ = ["fit_low_rank", "quantize_error_feedback", "ErrorFeedback", "bcc_quantize", "ResidualModelFitter"]

def fit_low_rank(Z: np.ndarray, Phi_steps: np.ndarray | None = None, discard: float = 0.25,
                 max_rank: int = 64, blas: bool = False, feedback: ErrorFeedback | None = None,
                 block: int | None = None, gram_steps: np.ndarray | None = None,
                 ) -> tuple[LowRankModel, np.ndarray] | None:
    """Fit the low-rank model to step-unit coefficients ``Z`` (F, a, 3).

    The rank is the smallest whose discarded energy is at most ``discard`` times the energy of plain
    rounding (1/12 per value). With ``Phi_steps`` (the basis matrix scaled by the steps), the integer
    basis is rounded with error feedback and the weights are fitted to the positions rather than to
    the coefficients. Returns ``(model, integer weights (F, r))``, or None when a low-rank model
    cannot pay off (rank would not be below the frame count). ``blas`` evaluates the position-space
    products as matrix products (faster; rounding may differ in the last bits from the default).
    ``feedback`` (the :class:`ErrorFeedback` of ``Phi_steps``, where already made) and ``block`` are
    passed to the basis rounding. ``gram_steps`` (``Phi_steps^T Phi_steps``, (a, a)) may stand for
    ``Phi_steps``: the weights then come from the normal equations of the same fit, and no product
    runs over the points.
    """
    F = Z.shape[0]
    shape = Z.shape[1:]
    if F < 3:
        return None
    mean = np.round(Z.mean(axis=0))
    Zc = (Z - mean).reshape(F, -1)
    U, s, Vt = np.linalg.svd(Zc, full_matrices=False)
    budget = discard * Zc.size / 12.0
    tail = np.concatenate([np.cumsum((s**2)[::-1])[::-1], [0.0]])  # tail[r] = energy beyond rank r
    rank = int(np.argmax(tail <= budget))
    rank = max(1, min(rank, max_rank, F - 1))
    if rank >= F - 1:
        return None
    C = U[:, :rank] * s[:rank]  # (F, r)
    peak = np.abs(C).max(axis=0)
    peak[peak == 0] = 1.0
    scaled = (Vt[:rank] * peak[:, None]).reshape((rank,) + shape)  # (r, a, 3)
    if Phi_steps is not None or gram_steps is not None:
        a = shape[0]
        if feedback is None:
            feedback = ErrorFeedback.of_basis(Phi_steps) if Phi_steps is not None else ErrorFeedback(gram_steps.copy())
        flat = feedback.quantize(scaled.transpose(1, 0, 2).reshape(a, -1), block)
        basis = flat.reshape(a, rank, 3).transpose(1, 0, 2)
        # weights that best reproduce each frame's positions from the integer basis
        if gram_steps is not None:
            w = _weights_by_normal_equations(gram_steps, basis, Z - mean)
        else:
            if blas:  # (m, a) @ (a, 3r) and (m, a) @ (a, 3F), laid out as the einsums below
                M = (Phi_steps @ basis.transpose(1, 2, 0).reshape(a, -1).astype(np.float64)).reshape(-1, rank)
                target = (Phi_steps @ (Z - mean).transpose(1, 2, 0).reshape(a, -1)).reshape(-1, F)
            else:
                M = np.einsum("ma,rak->mkr", Phi_steps, basis).reshape(-1, rank)
                target = np.einsum("ma,fak->mkf", Phi_steps, Z - mean).reshape(-1, F)
            w, *_ = np.linalg.lstsq(M, target, rcond=None)
    else:
        basis = np.round(scaled).astype(np.int64)
        w, *_ = np.linalg.lstsq(basis.reshape(rank, -1).T.astype(float), Zc.T, rcond=None)
    top = max(1.0, float(np.abs(basis).max()))
    exponent = int(math.ceil(math.log2(top))) + 1
    tau = math.ldexp(1.0, -exponent)
    wi = np.round(w.T / tau).astype(np.int64)
    return LowRankModel(mean.astype(np.int64), basis.astype(np.int64), exponent), wi


def _weights_by_normal_equations(H: np.ndarray, basis: np.ndarray, Zc: np.ndarray) -> np.ndarray:
    """The least-squares weights (r, F) of the positions of integer ``basis`` (r, a, 3) against those of
    ``Zc`` (F, a, 3), by the normal equations from ``H = Phi_steps^T Phi_steps`` (a, a): per coordinate
    ``c``, ``M^T M = sum_c B_c^T H B_c`` and ``M^T T = sum_c B_c^T H Z_c``, no product over the points."""
    rank, F = basis.shape[0], Zc.shape[0]
    MtM = np.zeros((rank, rank))
    MtT = np.zeros((rank, F))
    for c in range(3):
        Bc = basis[:, :, c].T.astype(np.float64)  # (a, r)
        HB = H @ Bc
        MtM += Bc.T @ HB
        MtT += HB.T @ Zc[:, :, c].T
    return np.linalg.lstsq(MtM, MtT, rcond=None)[0]


class ErrorFeedback:
    """Error-feedback rounding of step-unit coefficients with one factorisation, reusable.

    Coefficients are rounded one basis function at a time; after each rounding the still unrounded
    coefficients are corrected to cancel, in the least-squares sense, the position error it caused
    (the optimal-brain-quantization / GPTQ update with the Gram matrix ``H = Phi_q^T Phi_q``). On a
    redundant, ill-conditioned basis this leaves a position error several times smaller than plain
    rounding at the same step, so steps can be coarser for the same accuracy.

    Parameters
    ----------
    gram : ndarray, shape (a, a)
        ``Phi_q^T Phi_q``, the Gram matrix of the basis matrix with column j multiplied by the step of
        function j (modified in place).
    damping : float
        Relative diagonal loading of ``H`` (keeps the updates bounded on near-null directions).
    factor : {"flipped", "inverse"}
        How the upper Cholesky factor ``U`` of ``H^-1`` (``H^-1 = U^T U``) is found. ``flipped``: from
        the Cholesky factor ``L`` of ``H`` with its rows and columns reversed (``J H J = L L^T`` gives
        ``U = J L^-1 J``), one factorisation and one triangular inverse. ``inverse``: ``H^-1`` by
        solving against the identity, then its Cholesky factor, about four times the work; the
        exhaustive level keeps it, so its files stay byte for byte what they were. The two agree to
        rounding.
    """

    def __init__(self, gram: np.ndarray, damping: float = 1e-2, factor: str = "flipped") -> None:
        import scipy.linalg

        a = gram.shape[0]
        H = gram
        H[np.diag_indices(a)] += damping * float(np.mean(np.diag(H)))
        if factor == "inverse":
            Hinv = scipy.linalg.cho_solve(scipy.linalg.cho_factor(H), np.eye(a))
            self.U = scipy.linalg.cholesky(Hinv, lower=False)
            return
        if factor != "flipped":
            raise ValueError(f"unknown factor {factor!r}")
        L = scipy.linalg.cholesky(H[::-1, ::-1], lower=True)
        Linv, info = scipy.linalg.lapack.dtrtri(L, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError("singular Cholesky factor")
        self.U = np.ascontiguousarray(Linv[::-1, ::-1])

    @classmethod
    def of_basis(cls, Phi_steps: np.ndarray, damping: float = 1e-2) -> ErrorFeedback:
        """The quantizer of the step-scaled basis matrix ``Phi_steps`` (m, a), as the exhaustive level
        has always made it (``factor="inverse"``)."""
        return cls(Phi_steps.T @ Phi_steps, damping, factor="inverse")

    def quantize(self, Z: np.ndarray, block: int | None = None) -> np.ndarray:
        """Integers (a, n) for step-unit coefficients ``Z`` (a, n), one column per right-hand side.

        ``block`` applies the updates of each run of ``block`` functions to the later ones by one
        matrix product (the same values up to rounding, much faster); None: one function at a time.
        """
        U = self.U
        a = Z.shape[0]
        work = np.array(Z, dtype=np.float64, copy=True)
        out = np.empty(work.shape, dtype=np.int64)
        if block is None:
            for j in range(a):
                q = np.round(work[j])
                out[j] = q
                err = (work[j] - q) / U[j, j]
                if j + 1 < a:
                    work[j + 1 :] -= np.outer(U[j, j + 1 :], err)
            return out
        for j0 in range(0, a, block):
            j1 = min(a, j0 + block)
            run = work[j0:j1]
            errs = np.empty_like(run)
            for k in range(j1 - j0):
                j = j0 + k
                q = np.round(run[k])
                out[j] = q
                errs[k] = (run[k] - q) / U[j, j]
                if j + 1 < j1:
                    run[k + 1 :] -= np.outer(U[j, j + 1 : j1], errs[k])
            if j1 < a:
                work[j1:] -= U[j0:j1, j1:].T @ errs
        return out


def quantize_error_feedback(Z: np.ndarray, Phi_steps: np.ndarray, damping: float = 1e-2) -> np.ndarray:
    """Round step-unit coefficients ``Z`` (a, n) to integers with error feedback (:class:`ErrorFeedback`)
    on the step-scaled basis matrix ``Phi_steps`` (m, a); int64 (a, n)."""
    return ErrorFeedback.of_basis(Phi_steps, damping).quantize(Z)


# ---- residual lattices ------------------------------------------------------------------------------
#: covering radius of the body-centred cubic lattice with cubic cell side 1 (the deep holes)
BCC_COVERING_RADIUS = math.sqrt(5.0) / 4.0


#: a vector whose summed rounding distances lie within this of the tie between the lattice's two
#: cosets (or with a coordinate beyond :data:`_BCC_EXACT`) is decided by the squared distances
_BCC_TIE = 2.0**-30
#: coordinates (in cells) below which half-cell centres and their differences are exact
_BCC_EXACT = 2.0**50


def bcc_quantize(R: np.ndarray, cell: float) -> np.ndarray:
    """Nearest points of the body-centred cubic lattice of cubic cell ``cell`` to vectors R (..., 3).

    Returns integer coordinates ``n`` in the basis ``cell/2 * (-1, 1, 1), (1, -1, 1), (1, 1, -1)``. Every
    vector lies within ``BCC_COVERING_RADIUS * cell`` of its lattice point, a cell 1.86 times larger
    in volume than the cube lattice with the same Euclidean bound.

    Notes
    -----
    The lattice is the cube corners (integer cells) and the cube centres (half-integer cells). A
    vector's nearest centre is nearer than its nearest corner exactly when its distances to the
    nearest integer, summed over the three coordinates, exceed 3/4: per coordinate at distance ``g``
    from the nearest integer, the squared distance to the nearest half-integer is the corner's
    ``g**2`` plus ``1/4 - g``. That sum decides; the few vectors within :data:`_BCC_TIE` of the tie
    (or too large for exact half-cells) are decided by comparing the two squared distances, so the
    result is the same as computing both for every vector.
    """
    x = np.asarray(R, dtype=np.float64) / cell
    even = np.rint(x)  # the cube corners
    g = np.abs(x - even)  # (exact: a float's distance to its nearest integer is representable)
    s = g[..., 0] + g[..., 1]
    s += g[..., 2]
    del g
    odd = s > 0.75
    unsure = np.abs(s - 0.75) <= _BCC_TIE
    if not np.abs(x).max(initial=0.0) < _BCC_EXACT:  # (NaN too) rare: each such vector checked
        unsure |= ~(np.abs(x) < _BCC_EXACT).all(axis=-1)
    v = np.floor(x)  # twice the nearer of the cube's centre and its nearest corner
    v *= 2.0
    v += 1.0
    even *= 2.0
    np.copyto(v, even, where=~odd[..., None])
    del even
    if unsure.any():  # both squared distances, as the definition compares them
        xu = x[unsure]
        corner, centre = np.rint(xu), np.floor(xu) + 0.5
        nearer = ((xu - centre) ** 2).sum(axis=-1) < ((xu - corner) ** 2).sum(axis=-1)
        v[unsure] = 2.0 * np.where(nearer[:, None], centre, corner)
    n = v.astype(np.int64)  # same parity
    out = np.empty(n.shape, dtype=np.int64)
    np.add(n[..., 1], n[..., 2], out=out[..., 0])
    np.add(n[..., 0], n[..., 2], out=out[..., 1])
    np.add(n[..., 0], n[..., 1], out=out[..., 2])
    out >>= 1  # (an even sum: the shift divides exactly)
    return out


# ---- the residual model (RBAS) ----------------------------------------------------------------------


class ResidualModelFitter:
    """Fits :class:`ResidualModel` at several ranks and steps from one SVD of the remainder ``E`` (F, m, 3)."""

    def __init__(self, E: np.ndarray, space: int = SHAPE_SPACE):
        flat = self._samples(E, space)
        U, s, Vt = np.linalg.svd(flat - self.mu, full_matrices=False)
        self.U, self.s, self.Vt = U, s, Vt

    def _samples(self, E: np.ndarray, space: int) -> np.ndarray:
        """Set ``shape``, ``space``, ``flat`` (the samples: frames in shape space, points' trajectories
        in trajectory space) and their mean ``mu``; returns ``flat``."""
        self.shape = E.shape
        self.space = space
        F, m, _ = E.shape
        self.flat = E.reshape(F, -1) if space == SHAPE_SPACE else E.transpose(1, 0, 2).reshape(m, -1)
        self.mu = self.flat.mean(axis=0)
        return self.flat

    @staticmethod
    def _solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Least-squares solution of ``A X ~ B`` (the weights refitted to the rounded basis)."""
        return np.linalg.lstsq(A, B, rcond=None)[0]

    def fit(self, rank: int, step: float, balanced: bool | None = None) -> ResidualModel:
        """The model at ``rank`` with basis step ``step`` (position units), weights refitted to it.

        ``balanced`` (default: in trajectory space) gives each component the weight step that makes
        its weight rounding cost about what its basis rounding does, on rows scaled to unit-RMS
        weights; otherwise rows are scaled to weights within [-1, 1] and every weight gets the finest
        step (cheap where weights are few: one per frame in shape space).
        """
        if balanced is None:
            balanced = self.space == TRAJECTORY_SPACE
        F, m, _ = self.shape
        n_samples = self.flat.shape[0]
        rank = int(min(rank, self.s.size))
        C = self.U[:, :rank] * self.s[:rank]  # weights (samples, rank)
        scale = np.sqrt(np.mean(C**2, axis=0)) if balanced else np.abs(C).max(axis=0)
        scale[scale == 0] = 1.0
        qmu = np.round(self.mu / step)
        # rows scaled by their weights' RMS (balanced) or peak, every row rounded with the same step
        qB = np.round(self.Vt[:rank] * scale[:, None] / step)
        qB = qB[np.abs(qB).max(axis=1) > 0]
        rank = qB.shape[0]
        if balanced:  # per component: rounding a weight costs about what rounding a basis value does
            row_rms = np.sqrt(np.mean(qB**2, axis=1)) if rank else np.zeros(0)
            exponents = np.clip(np.round(np.log2(np.maximum(row_rms, 2.0**-64))), -64, 64).astype(np.int64)
        else:  # one fine step: a weight's rounding moves no component by more than a quarter step
            top = max(1.0, float(np.abs(qB).max(initial=1.0)))
            exponents = np.full(rank, min(64, int(math.ceil(math.log2(top))) + 1), dtype=np.int64)
        tau = np.ldexp(1.0, -exponents)
        if rank:
            w = self._solve((qB * step).T, (self.flat - qmu * step).T)
            qw = np.round(w.T / tau).astype(np.int64)
        else:
            qw = np.zeros((n_samples, 0), dtype=np.int64)
        if self.space == SHAPE_SPACE:
            mean, basis = qmu.reshape(m, 3), qB.reshape(rank, m, 3)
        else:
            mean, basis = qmu.reshape(F, 3), qB.reshape(rank, F, 3)
        return ResidualModel(float(step), exponents, mean.astype(np.int64), basis.astype(np.int64), qw, self.space)

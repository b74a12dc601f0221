"""The harmonic weights of a trajectory-space residual model (``RBAS`` coding bit 3, format 1.6).

A file whose coefficients are the rest pose's in every frame keeps all of its motion in the residual
model: per-point weights ``w[i, k]`` of components over time. Each component's weights are a field over
the shape; fitted by the cage basis, ``w[:, k] ~ Phi sigma_k H[:, k]``, they give the harmonic
coefficients of every frame (spec section 7.2), so that the cage basis carries the motion too: the
``harmonic`` decoding level shows it and coefficient-space tools read it. The model and full levels
do not use them: they cost only the bytes of ``H`` and change no position the error bound holds for.

How many components and how fine a step: the fewest bytes whose harmonic level is within
:data:`HARMONIC_TARGET` per cent (of the Karni-Gotsman denominator, or of the motion where that is
smaller, :func:`motion_norm`) of the model's motion, by an exact expression of that error in the
components' Gram matrices, the fields fitted by every basis function or by the vertex functions alone
(the face functions' weights zero, which code to almost nothing); where no choice reaches it (a cage
that cannot follow the motion), the fewest bytes within :data:`NEAR_BEST` of the best error reached.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from vhma.format.integers import encode_ints
from vhma.format.residual_model import TRAJECTORY_SPACE, ResidualModel

__all__ = ["HARMONIC_RANKS", "HARMONIC_LEVELS", "HARMONIC_RIDGE", "HARMONIC_TARGET", "NEAR_BEST",
           "fit_harmonic_weights", "motion_norm"]

#: the numbers of leading components tried (the residual model's components come in the order of
#: their singular values)
HARMONIC_RANKS = (2, 3, 4, 6, 8, 12, 16, 24, 32)
#: the precisions tried: a component's largest fitted coefficient spans this many steps
HARMONIC_LEVELS = (4, 6, 8, 12, 16, 24, 32)
#: ridge of the least-squares fit, relative to the mean diagonal of ``Phi^T Phi``: it keeps the
#: coefficients of functions that barely reach the points from growing without bound
HARMONIC_RIDGE = 1e-3
#: the harmonic level's error against the model's motion that a choice must reach (KG, per cent)
HARMONIC_TARGET = 4.5
#: where none reaches the target: the fewest bytes within this factor of the smallest error found
NEAR_BEST = 1.25
#: zstd level at which the choices' blocks are weighed
_TRIAL_LEVEL = 3


def fit_harmonic_weights(model: ResidualModel, Phi: np.ndarray, motion_norm: float,
                         gram: np.ndarray | None = None, n_vertices: int | None = None) -> ResidualModel:
    """Give a trajectory-space ``model`` harmonic weights, in place.

    Parameters
    ----------
    model : ResidualModel
        Trajectory space, rank at least 1 (otherwise returned unchanged).
    Phi : ndarray (m, a)
        The basis at the decoded reference.
    motion_norm : float
        The scale of the error (:func:`motion_norm` of the frames); 0: returned unchanged.
    gram : ndarray (a, a), optional
        ``Phi^T Phi`` where the caller has it.
    n_vertices : int, optional
        Cage vertices (the vertex functions come first): fields fitted by the vertex functions alone
        (the face functions' weights zero, which code to almost nothing) are tried too.

    Returns
    -------
    ResidualModel
        ``model``, with :attr:`~ResidualModel.harmonic` (a, r) and its exponents set.
    """
    if model.space != TRAJECTORY_SPACE or model.rank == 0 or not motion_norm > 0:
        return model
    a, K = Phi.shape[1], model.rank
    top = min(max(HARMONIC_RANKS), K)
    G = Phi.T @ Phi if gram is None else gram
    w = model.weights.astype(np.float64)  # (m, K)
    _, comps = model.parts()
    c = comps.reshape(K, -1)
    C = c @ c.T  # (K, K): the components' inner products over frames and coordinates
    WtW = w.T @ w
    PtW = Phi.T @ w  # (a, K): every inner product of a weight field with a basis function
    choices = []
    for used in sorted({a, a if n_vertices is None else int(n_vertices)}):
        Gs = G[:used, :used]
        ridge = HARMONIC_RIDGE * float(np.trace(Gs)) / used
        fitted = np.zeros((a, top))
        fitted[:used] = scipy.linalg.solve(Gs + ridge * np.eye(used), PtW[:used, :top], assume_a="pos")
        choices += _choices(fitted, used, PtW, Gs, WtW, C, top, motion_norm)
    best = min(x[0] for x in choices)
    reached = [x for x in choices if x[0] <= HARMONIC_TARGET]
    pool = reached or [x for x in choices if x[0] <= NEAR_BEST * best]
    # only the choices that qualify are weighed in bytes
    _, _, H, exponents = min(((len(encode_ints(H, level=_TRIAL_LEVEL)), kg, H, e) for kg, H, e in pool),
                             key=lambda x: (x[0], x[1]))
    model.harmonic = np.ascontiguousarray(H)
    model.harmonic_exponents = np.ascontiguousarray(exponents)
    return model


def _choices(fitted: np.ndarray, used: int, PtW: np.ndarray, G: np.ndarray, WtW: np.ndarray, C: np.ndarray,
             top: int, motion_norm: float) -> list[tuple]:
    """``(error %, H, exponents)`` of every rank and precision for fitted fields (a, top) of which the
    first ``used`` functions are non-zero (``G``: those functions' Gram matrix), the error from inner
    products alone: with ``h = Phi sigma H``, ``w^T h = (Phi^T w)^T sigma H`` and
    ``h^T h = (sigma H)^T (Phi^T Phi) (sigma H)``."""
    peak = np.abs(fitted).max(axis=0)
    out = []
    for levels in HARMONIC_LEVELS:
        exponents = np.zeros(top, dtype=np.int64)
        live = peak > 0
        exponents[live] = np.clip(-np.round(np.log2(peak[live] / levels)), -64, 64).astype(np.int64)
        H = np.rint(fitted * np.ldexp(1.0, exponents)).astype(np.int64)
        scaled = H[:used] * np.ldexp(1.0, -exponents)  # (used, top): the fields' coefficients
        Wth, hth = PtW[:used].T @ scaled, scaled.T @ (G @ scaled)  # (K, top), (top, top)
        for r in sorted({min(x, top) for x in HARMONIC_RANKS}):
            # |model - harmonic|^2 = sum_kl <w_k - h_k, w_l - h_l> C_kl, with h_k = 0 for k >= r
            D = WtW.copy()
            D[:, :r] -= Wth[:, :r]
            D[:r, :] -= Wth[:, :r].T
            D[:r, :r] += hth[:r, :r]
            kg = 100.0 * float(np.sqrt(max(float((D * C).sum()), 0.0))) / motion_norm
            out.append((kg, H[:, :r], exponents[:r]))
    return out


def motion_norm(frames: np.ndarray) -> float:
    """The scale the harmonic level's error is measured against: the smaller of the Frobenius norms of
    ``frames`` (F, m, 3) about each frame's centroid (the Karni-Gotsman error's denominator, as
    ``vhma bench`` measures it) and about each point's mean over time (the motion itself: a small
    motion of a large shape is measured against the motion, not the shape)."""
    spread = sum(float(((frame - frame.mean(axis=0)) ** 2).sum()) for frame in frames)
    mean = frames.mean(axis=0)
    motion = sum(float(((frame - mean) ** 2).sum()) for frame in frames)
    return float(np.sqrt(min(spread, motion)))

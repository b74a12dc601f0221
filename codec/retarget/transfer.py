"""Spatial deformation transfer as an affine operator between two cages' coefficient spaces.

The method is Ben-Chen, Weber and Gotsman's *Spatial Deformation Transfer* (SCA 2009), sections 2-3
and 5, on the harmonic basis of :mod:`vhma.basis.harmonic`:

* **Analysis.** A source frame is its coefficients ``W_S`` (a_S, 3) on the source cage. Its Jacobian
  at a source landmark ``q_i`` is ``J_i = W_S^T G_S(q_i)`` with ``G_S`` the basis gradients (a_S, 3):
  linear in ``W_S``, read from the stored coefficients, no frame is decoded.
* **Synthesis** (equation (2) of the paper). Target coefficients ``W_T`` minimise

  .. math::

     \\sum_i \\omega_i \\|W_T^T G_T(r_i) - J_i\\|_F^2
     + \\lambda \\, \\frac{D^2}{|\\partial\\Omega'|} \\oint_{\\partial\\Omega'} \\|\\mathrm{Hess}\\, f_T\\|_F^2 \\, dA

  subject to the positional constraints ``f_T(r_c) = y_c``. As in equation (2) the Hessian
  integral runs over the cage's boundary, moved just inside it (the basis is singular on the cage):
  :func:`surface_regularization_samples` puts fixed barycentric samples on every face, offset inward
  by a tenth of the face's size (less where the cage is thin), each weighted by its share of the
  cage's area. Every entry of ``Hess f`` is harmonic, so by the maximum principle a small Hessian on
  that closed surface bounds it everywhere inside. ``D`` is the target cage's bounding-box diagonal:
  ``|Hess f|^2`` has units of 1/length^2, so ``D^2`` times an area (or volume) *mean* is dimensionless
  and ``lambda`` (``smoothness``) depends neither on the shape's units nor on the number of samples.
  ``regularization="volume"`` uses a regular grid of the cage's interior instead
  (:func:`regularization_samples`). On tight cages a grid misses thin parts such as legs, leaving
  ``Q`` nearly singular (cond ~1e12 on the corpus cat's 500-face cage against 7e4 with the surface
  samples), so the default is ``surface``.
* **Positional constraints.** Jacobian and Hessian terms are blind to translation. The anchor pair
  (and every ``fixed`` pair) follows its source landmark: ``y_c = r_c + s (f_S(q_c) - q_c)``, where
  ``s`` (``anchor_scale``, by default the ratio of the RMS spreads of the target and source landmarks)
  converts source displacements to target size. Pinned points (``fixed`` entries with a target point
  only) stay where they are. The constraints are exact (a Lagrange/Schur step on one Cholesky factor).
* **Rest-pose frames.** As in the paper (section 4.2) and in Sumner-Popovic, Jacobians are transferred
  as they are: each is the deformation gradient relative to the source reference pose and becomes the
  target's deformation gradient relative to the target reference pose. Differences between the two
  rest poses (a tail held differently) therefore persist in every transferred pose, as the paper notes.

Every quadratic term separates over the three coordinates with one shared matrix ``Q``, so the whole
transfer is ``W_T[:, k] = T W_S[:, k] + c[:, k]`` with ``T`` (a_T, a_S) shared by the three columns
and ``c`` (a_T, 3): :class:`TransferOperator` factors ``Q`` once (Cholesky), forms ``T`` and ``c``, and
then maps a stream of frames with one matrix product.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla

from vhma.basis.harmonic import HarmonicBasis
from vhma.cage.cage import Cage
from vhma.cage.policy import choose_cage
from vhma.decode import open as open_vhma
from vhma.encoder.pipeline import encode_coefficients
from vhma.errors import InvalidInputError, OutsideCageError, UsageError
from vhma.io.registry import load_sequence, save_sequence
from vhma.progress import Progress
from vhma.reconstruct import harmonic_positions
from vhma.retarget.contacts import contact_constraints
from vhma.retarget.landmarks import (
    Landmarks,
    _first_hit,
    _refuse_coinciding,
    load_landmarks,
    shape_of,
    warn_if_degenerate,
)
from vhma.sequence import Sequence

__all__ = [
    "TransferOperator",
    "TransferReport",
    "regularization_samples",
    "surface_regularization_samples",
    "check_inside",
    "transfer",
    "DEFAULT_SMOOTHNESS",
    "DEFAULT_SAMPLES",
]

#: default ``lambda`` of the Hessian energy (dimensionless, see the module docstring)
DEFAULT_SMOOTHNESS = 1e-3
#: default number of regularisation samples inside the target cage
DEFAULT_SAMPLES = 1500
#: samples keep this fraction of the mean cage edge length away from the cage
DEFAULT_SAMPLE_CLEARANCE = 0.2
#: landmarks must keep this fraction of the cage diagonal away from the cage ("strictly inside")
LANDMARK_CLEARANCE = 1e-6
#: positional constraints whose Schur complement is worse conditioned than this are dependent
_MAX_CONSTRAINT_CONDITION = 1e12
#: Hessian samples evaluated per chunk (bounds the (chunk, a, 3, 3) temporary)
_HESSIAN_CHUNK = 128


def regularization_samples(
    cage: Cage,
    n_samples: int = DEFAULT_SAMPLES,
    clearance: float = DEFAULT_SAMPLE_CLEARANCE,
    basis: HarmonicBasis | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points strictly inside ``cage`` for the Hessian energy, with their volume weights.

    A regular grid aligned with the cage's bounding box, its spacing chosen so that about
    ``n_samples`` nodes fall inside; nodes closer to the cage than ``clearance`` times the mean cage
    edge length are dropped (basis Hessians grow like 1/distance near cage edges, vhm-basis.md 2.7).
    The construction is covariant under translation and uniform scaling of the cage, so transfers do
    not depend on units or placement.

    Parameters
    ----------
    cage : Cage
    n_samples : int
        Target number of samples (the result is within a few tens of percent of it).
    clearance : float
        Minimum distance to the cage, as a fraction of the mean cage edge length.
    basis : HarmonicBasis, optional
        The cage's basis, reused for the inside test.

    Returns
    -------
    points : ndarray, shape (N, 3)
    weights : ndarray, shape (N,)
        Equal shares of the sampled volume; they sum to 1 (a volume mean).
    """
    if n_samples < 1:
        raise InvalidInputError(f"n_samples must be positive, got {n_samples}")
    basis = basis or HarmonicBasis(cage)
    V = cage.vertices
    lo, hi = V.min(0), V.max(0)
    ext = hi - lo
    geom = basis.geometry
    edge = float(geom.edge_length.mean())
    volume = cage.volume()
    points = np.zeros((0, 3))
    spacing = (volume / n_samples) ** (1.0 / 3.0)
    for _ in range(8):
        counts = np.maximum(1, np.round(ext / spacing).astype(int))
        # cell centres of a grid that exactly tiles the box: covariant under similarity transforms
        axes = [lo[d] + ext[d] * (np.arange(counts[d]) + 0.5) / counts[d] for d in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        mask = basis.inside(grid, clearance=clearance * edge)
        points = grid[mask]
        found = points.shape[0]
        if 0.75 * n_samples <= found <= 1.4 * n_samples:
            break
        # adjust the spacing by the missing (or excess) factor and try again
        spacing *= (max(found, 1) / n_samples) ** (1.0 / 3.0)
    if points.shape[0] == 0:
        raise InvalidInputError(
            "no regularisation sample fits inside the target cage with the requested clearance"
        )
    weights = np.full(points.shape[0], 1.0 / points.shape[0])
    return points, weights


#: barycentric sample patterns on a cage face, by number of samples per face
_FACE_PATTERNS = {
    1: np.array([[1 / 3, 1 / 3, 1 / 3]]),
    3: np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]]),
    4: np.array([[1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2], [0.2, 0.6, 0.2], [0.2, 0.2, 0.6]]),
}
#: surface samples sit this fraction of sqrt(face area) inside the cage ...
DEFAULT_SURFACE_OFFSET = 0.1
#: ... but never deeper than this fraction of the cage's local thickness along the inward normal
_THICKNESS_FRACTION = 0.3


def surface_regularization_samples(
    cage: Cage,
    n_samples: int = DEFAULT_SAMPLES,
    offset: float = DEFAULT_SURFACE_OFFSET,
    basis: HarmonicBasis | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Points on an inward offset of the cage for the Hessian energy, with their area weights.

    Equation (2) of the paper integrates the Hessian energy over the cage's boundary. The basis is
    singular on the cage, so each face is sampled at fixed barycentric points moved inward along the
    face normal by ``offset * sqrt(face area)``, or by 30 % of the cage's thickness there (a ray cast
    against the other faces) where the cage is thinner. Every part of the cage is sampled, however
    thin (legs, tails, ears), which a volume grid cannot guarantee. Each sample carries its share of
    the face's area over the total area. The weights sum to 1. The construction is covariant under
    translation and uniform scaling.

    Returns
    -------
    points : ndarray, shape (N, 3)
    weights : ndarray, shape (N,)
    """

    if n_samples < 1:
        raise InvalidInputError(f"n_samples must be positive, got {n_samples}")
    basis = basis or HarmonicBasis(cage)
    geom = basis.geometry
    nf = cage.n_faces
    per_face = max((k for k in _FACE_PATTERNS if k * nf <= max(n_samples, nf)), default=1)
    bary = _FACE_PATTERNS[per_face]
    tri = cage.vertices[cage.faces]  # (nf, 3, 3)
    pts = np.einsum("sk,fkd->fsd", bary, tri)  # (nf, s, 3)
    n = geom.normal
    depth = offset * np.sqrt(geom.area)
    out = np.empty_like(pts)
    for f in range(nf):
        skip = np.zeros(nf, bool)
        skip[f] = True
        for j in range(per_face):
            t = _first_hit(pts[f, j], -n[f], tri, skip)
            d = min(depth[f], _THICKNESS_FRACTION * t)
            out[f, j] = pts[f, j] - d * n[f]
    points = out.reshape(-1, 3)
    weights = np.repeat(geom.area / per_face, per_face)
    keep = basis.inside(points, clearance=1e-6 * cage.diagonal)
    if not keep.any():
        raise InvalidInputError("no regularisation sample fits inside the target cage")
    points, weights = points[keep], weights[keep]
    return points, weights / weights.sum()


def check_inside(
    basis: HarmonicBasis, points: np.ndarray, what: str, names: SequenceABC[str] | None = None
) -> None:
    """Raise :class:`OutsideCageError` naming the first of ``points`` not strictly inside the cage.

    "Strictly" means inside by the partition-of-unity test and farther than ``LANDMARK_CLEARANCE``
    times the cage diagonal from every cage face (the basis is undefined on the cage).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 0:
        return
    mask = basis.inside(points, clearance=LANDMARK_CLEARANCE * basis.cage.diagonal)
    if not mask.all():
        bad = np.flatnonzero(~mask)
        i = int(bad[0])
        label = f"{what} {i}"
        if names is not None and i < len(names) and names[i]:
            label += f" ({names[i]})"
        coords = ", ".join(f"{c:.6g}" for c in points[i])
        raise OutsideCageError(
            f"{label} at ({coords}) is not strictly inside its cage"
            + (f" ({bad.size} of {points.shape[0]} are outside)" if bad.size > 1 else "")
        )


def _hessian_gram(basis: HarmonicBasis, samples: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``sum_k w_k sum_bc H_k,bc H_k,bc^T`` (a, a) accumulated over chunks of samples."""
    a = basis.n_functions
    gram = np.zeros((a, a))
    with Progress(samples.shape[0], "transfer: Hessian energy", unit="sample") as bar:
        for start in range(0, samples.shape[0], _HESSIAN_CHUNK):
            sl = slice(start, start + _HESSIAN_CHUNK)
            H = basis.hessians(samples[sl])  # (n, a, 3, 3)
            n = H.shape[0]
            Hm = np.sqrt(weights[sl])[:, None, None, None] * H
            Hm = Hm.transpose(1, 0, 2, 3).reshape(a, n * 9)
            gram += Hm @ Hm.T
            bar.update(n)
    return gram


def _stack_gradients(G: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Gradients (k, a, 3) -> (a, 3k) with each landmark's columns scaled by sqrt(weight)."""
    k, a, _ = G.shape
    return (np.sqrt(weights)[:, None, None] * G).transpose(1, 0, 2).reshape(a, 3 * k)


def _rms_spread(points: np.ndarray) -> float:
    return float(np.sqrt(((points - points.mean(0)) ** 2).sum(1).mean()))


class TransferOperator:
    """The factorised synthesis of spatial deformation transfer between two cages.

    Maps source coefficient frames ``W_S`` (F, a_S, 3) to target coefficient frames
    ``W_T = T W_S + c`` (F, a_T, 3): one matrix ``T`` (a_T, a_S) shared by the three coordinate
    columns and one offset ``c`` (a_T, 3). See the module docstring for the energy.

    Parameters
    ----------
    source_cage, target_cage : Cage
        Cages enclosing the source and target reference shapes.
    source_points, target_points : array_like, shape (k, 3)
        Corresponding landmarks, strictly inside their cages (moved to the medial region already).
    anchor : int
        Index of the landmark pair that carries the positional constraint.
    fixed : sequence of int, optional
        Further pairs constrained to follow their source landmark (section 5: feet on the ground).
    pinned : array_like, shape (p, 3), optional
        Target points held at their rest position in every frame.
    weights : array_like, shape (k,), optional
        Per-pair weights of the Jacobian term (default 1).
    rest_rotations : array_like, shape (k, 3, 3), optional
        Per pair, the turn ``C`` between the two rest poses there: the source Jacobian ``J`` is
        transferred as ``J C`` (identity: the rest poses correspond, the default).
    smoothness : float
        ``lambda``, the dimensionless weight of the Hessian energy.
    n_samples : int
        Number of regularisation samples inside the target cage (ignored when ``samples`` is given).
    regularization : {"surface", "volume"}
        Where the Hessian energy is sampled: an inward offset of the cage surface (area weights,
        the paper's choice, default) or a grid of its interior (volume weights).
    samples : tuple of ndarray, optional
        Explicit ``(points (N, 3), weights (N,))`` for the Hessian energy; weights are normalised to
        sum to 1.
    anchor_scale : float or "auto"
        Factor converting source displacements of constrained landmarks into target displacements;
        ``"auto"``: RMS spread of the target landmarks over that of the source landmarks (with a
        single landmark: the ratio of cage diagonals).
    source_basis, target_basis : HarmonicBasis, optional
        Precomputed bases (to share evaluation caches or pick a backend).
    extra_gram : ndarray, shape (a_T, a_T), optional
        A symmetric positive semi-definite matrix added to ``Q`` before it is factored: the Gram
        matrix of further Jacobian terms whose right-hand sides a caller supplies per frame
        (:class:`vhma.retarget.rotation_blend.RotationBlend`).

    Attributes
    ----------
    T : ndarray, shape (a_T, a_S)
    c : ndarray, shape (a_T, 3)
    setup_seconds : float
        Wall time the construction took.

    Examples
    --------
    >>> import numpy as np, vhma
    >>> from vhma.cage.boxes import box_cage
    >>> S = box_cage([-1, -1, -1], [1, 1, 1], 1); T = box_cage([-2, -1, -1], [2, 1, 1], 2)
    >>> q = np.array([[0.0, 0, 0], [0.5, 0.2, 0.1], [-0.4, 0.3, -0.2]]); r = q * [1.8, 0.9, 0.9]
    >>> from vhma.retarget.transfer import TransferOperator
    >>> op = TransferOperator(S, T, q, r, n_samples=200)
    >>> W = vhma.HarmonicBasis(S).affine_coefficients(2 * np.eye(3), [0, 0, 0])
    >>> bool(np.allclose(vhma.HarmonicBasis(T).gradients(r[:1])[0].T @ op.apply(W), 2 * np.eye(3)))
    True
    """

    def __init__(
        self,
        source_cage: Cage,
        target_cage: Cage,
        source_points,
        target_points,
        anchor: int = 0,
        fixed: SequenceABC[int] = (),
        pinned=None,
        weights=None,
        rest_rotations=None,
        smoothness: float = DEFAULT_SMOOTHNESS,
        n_samples: int = DEFAULT_SAMPLES,
        samples: tuple[np.ndarray, np.ndarray] | None = None,
        regularization: str = "surface",
        anchor_scale: float | str = "auto",
        source_basis: HarmonicBasis | None = None,
        target_basis: HarmonicBasis | None = None,
        names: SequenceABC[str] | None = None,
        extra_gram: np.ndarray | None = None,
    ) -> None:
        t0 = time.perf_counter()
        q = np.asarray(source_points, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
        if q.shape != r.shape or q.shape[0] == 0:
            raise InvalidInputError(
                f"need matching non-empty landmark sets, got {q.shape[0]} source and {r.shape[0]} target"
            )
        if not (np.isfinite(q).all() and np.isfinite(r).all()):
            raise InvalidInputError("landmarks hold non-finite coordinates")
        k = q.shape[0]
        if not math.isfinite(smoothness) or smoothness <= 0:
            raise InvalidInputError(f"smoothness must be a positive number, got {smoothness}")
        anchor = int(anchor)
        if not 0 <= anchor < k:
            raise InvalidInputError(f"anchor {anchor} is not a landmark pair index (0..{k - 1})")
        follow = [anchor] + [int(i) for i in fixed if int(i) != anchor]
        for i in follow:
            if not 0 <= i < k:
                raise InvalidInputError(f"fixed landmark {i} is not a pair index (0..{k - 1})")
        follow = list(dict.fromkeys(follow))
        pinned = np.zeros((0, 3)) if pinned is None else np.asarray(pinned, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(pinned).all():
            raise InvalidInputError("pinned target points hold non-finite coordinates")
        for side, pts in (("source", q), ("target", r)):
            _refuse_coinciding(pts, side, names)
        constrained = np.vstack([r[follow], pinned])
        if constrained.shape[0] > 1:
            from scipy.spatial import cKDTree

            extent = float(np.linalg.norm(np.ptp(constrained, axis=0))) or 1.0
            close = cKDTree(constrained).query_pairs(1e-9 * extent)
            if close:
                def label(c: int) -> str:
                    if c < len(follow):
                        return f"the anchor (pair {follow[c]})" if c == 0 else f"fixed pair {follow[c]}"
                    return f"pinned point {c - len(follow)}"
                i, j = sorted(min(close))
                raise InvalidInputError(
                    f"degenerate constraints: {label(i)} and {label(j)} hold the same target point "
                    "(the anchor, the fixed pairs and the pinned points need distinct points)")
        w = np.ones(k) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != (k,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise InvalidInputError("landmark weights must be k non-negative numbers, not all zero")

        self.source_cage = source_cage
        self.target_cage = target_cage
        self.source_basis = source_basis or HarmonicBasis(source_cage)
        self.target_basis = target_basis or HarmonicBasis(target_cage)
        bs, bt = self.source_basis, self.target_basis
        if constrained.shape[0] > bt.n_functions:
            raise InvalidInputError(
                f"{constrained.shape[0]} positional constraints (the anchor, {len(follow) - 1} fixed pairs, "
                f"{pinned.shape[0]} pinned points) for a target cage of {bt.n_functions} basis functions: "
                f"give at most {bt.n_functions}")
        check_inside(bs, q, "source landmark", names)
        check_inside(bt, r, "target landmark", names)
        check_inside(bt, pinned, "pinned target point")

        if anchor_scale == "auto":
            ss, st = _rms_spread(q), _rms_spread(r)
            scale = st / ss if k > 1 and ss > 0 and st > 0 else target_cage.diagonal / source_cage.diagonal
        else:
            scale = float(anchor_scale)
            if not math.isfinite(scale) or scale <= 0:
                raise InvalidInputError(f"anchor_scale must be positive or 'auto', got {anchor_scale}")

        if regularization not in ("surface", "volume"):
            raise InvalidInputError(f"regularization must be 'surface' or 'volume', got {regularization!r}")
        if samples is None and regularization == "surface":
            s_pts, s_w = surface_regularization_samples(target_cage, n_samples, basis=bt)
        elif samples is None:
            s_pts, s_w = regularization_samples(target_cage, n_samples, basis=bt)
        else:
            s_pts = np.asarray(samples[0], dtype=np.float64).reshape(-1, 3)
            s_w = np.asarray(samples[1], dtype=np.float64).reshape(-1)
            if s_w.shape[0] != s_pts.shape[0] or np.any(s_w < 0) or s_w.sum() <= 0:
                raise InvalidInputError("sample weights must be non-negative, one per sample, not all zero")
            s_w = s_w / s_w.sum()
            check_inside(bt, s_pts, "regularisation sample")

        D = target_cage.diagonal
        a_S = bs.n_functions
        G_T = _stack_gradients(bt.gradients(r), w)  # (a_T, 3k)
        G_q = bs.gradients(q)  # (k, a_S, 3)
        if rest_rotations is not None:
            R = np.asarray(rest_rotations, dtype=np.float64)
            if R.shape != (q.shape[0], 3, 3) or not np.isfinite(R).all():
                raise InvalidInputError(f"rest_rotations must have shape ({q.shape[0]}, 3, 3), got {R.shape}")
            G_q = G_q @ R  # J_i C_i = W_S^T (G_S(q_i) C_i)
        G_S = _stack_gradients(G_q, w)  # (a_S, 3k)
        Q = G_T @ G_T.T
        Q_H = _hessian_gram(bt, s_pts, s_w)
        Q += (smoothness * D * D) * Q_H
        if extra_gram is not None:
            # further quadratic terms of the same form (the rotation blend of vhma.retarget.rotation_blend)
            Q += np.asarray(extra_gram, dtype=np.float64)
        # constraint rows: basis values at the constrained target points
        C_pts = np.vstack([r[follow], pinned])
        C = bt.values(C_pts).T  # (a_T, p)
        # a soft copy of the constraints removes the translation null direction so that Q is SPD;
        # on the constraint set it adds a constant, so the constrained minimiser is unchanged
        Q += (1.0 / (D * D)) * (C @ C.T)
        try:
            factor = sla.cho_factor(Q, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            raise InvalidInputError(
                "the synthesis matrix is singular: use more regularisation samples or a larger smoothness"
            ) from None
        B = G_T @ G_S.T  # (a_T, a_S): right-hand side per unit source coefficient
        X = sla.cho_solve(factor, B, check_finite=False)
        Z = sla.cho_solve(factor, C, check_finite=False)  # (a_T, p)
        Schur = C.T @ Z
        # constraint targets y = Y_lin W_S + y_const, per coordinate column
        p_follow = len(follow)
        Y_lin = np.zeros((C.shape[1], a_S))
        Y_lin[:p_follow] = scale * bs.values(q[follow])
        y_const = np.vstack([r[follow] - scale * q[follow], pinned])  # (p, 3)
        if not np.isfinite(Schur).all() or np.linalg.cond(Schur) > _MAX_CONSTRAINT_CONDITION:
            raise InvalidInputError(
                "the positional constraints (the anchor, fixed pairs, pinned points) are nearly dependent on "
                "the target cage: use fewer of them, farther apart")
        S_inv = np.linalg.inv(Schur)
        self.T = X - Z @ (S_inv @ (C.T @ X - Y_lin))
        self.c = Z @ (S_inv @ y_const)
        self._factor = factor
        self._C = C
        self._Z = Z
        self._S_inv = S_inv
        self._G_T = G_T
        self.landmarks_source = q
        self.landmarks_target = r
        self.landmark_weights = w
        self.anchor = anchor
        self.fixed = follow[1:]
        self.pinned = pinned
        self.smoothness = float(smoothness)
        self.anchor_scale = float(scale)
        self.regularization = regularization if samples is None else "explicit"
        self.samples = s_pts
        self.sample_weights = s_w
        # squared ratio of the Cholesky factor's extreme pivots: a cheap lower bound on cond(Q)
        pivots = np.abs(np.diag(factor[0]))
        self.condition_estimate = float((pivots.max() / pivots.min()) ** 2)
        #: ground contacts applied by :func:`transfer` (a :class:`vhma.retarget.contacts.ContactConstraints`)
        self.contacts = None
        self.setup_seconds = time.perf_counter() - t0

    # -- sizes ------------------------------------------------------------------------------------
    @property
    def n_source_functions(self) -> int:
        return int(self.T.shape[1])

    @property
    def n_target_functions(self) -> int:
        return int(self.T.shape[0])

    def solve_q(self, rhs) -> np.ndarray:
        """``Q^{-1} rhs`` on the operator's Cholesky factor (``rhs`` (a_T,) or (a_T, n)); for further
        constraints solved in the same factorisation (:mod:`vhma.retarget.contacts`)."""
        return sla.cho_solve(self._factor, np.asarray(rhs, dtype=np.float64), check_finite=False)

    # -- application ------------------------------------------------------------------------------
    def apply(self, coefficients) -> np.ndarray:
        """Target coefficients for source coefficients (a_S, 3) or (F, a_S, 3).

        Returns an array of the same leading shape with ``a_T`` rows per frame.
        """
        W = np.asarray(coefficients, dtype=np.float64)
        single = W.ndim == 2
        if single:
            W = W[None]
        if W.ndim != 3 or W.shape[1:] != (self.n_source_functions, 3):
            raise InvalidInputError(
                f"source coefficients must have shape (F, {self.n_source_functions}, 3), got {W.shape}"
            )
        F = W.shape[0]
        # one GEMM for the whole stream: (a_T, a_S) @ (a_S, 3F)
        flat = W.transpose(1, 0, 2).reshape(self.n_source_functions, 3 * F)
        out = (self.T @ flat).reshape(self.n_target_functions, F, 3).transpose(1, 0, 2) + self.c
        return out[0] if single else out

    __call__ = apply

    def synthesize(self, jacobians, positions) -> np.ndarray:
        """Target coefficients (a_T, 3) from Jacobians (k, 3, 3) and constraint positions (p, 3).

        The lower-level form of :meth:`apply` (Jacobians given directly instead of read from source
        coefficients); ``positions`` are the targets of the anchor, the fixed pairs and the pinned
        points, in that order.
        """
        J = np.asarray(jacobians, dtype=np.float64)
        k = self.landmarks_target.shape[0]
        if J.shape != (k, 3, 3):
            raise InvalidInputError(f"jacobians must have shape ({k}, 3, 3), got {J.shape}")
        y = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if y.shape[0] != self._C.shape[1]:
            raise InvalidInputError(f"need {self._C.shape[1]} constraint positions, got {y.shape[0]}")
        sw = np.sqrt(self.landmark_weights)[:, None, None]
        # b[:, col] = sum_i w_i G_T(r_i) J_i[col, :]^T
        rhs = self._G_T @ (sw * np.swapaxes(J, 1, 2)).reshape(3 * k, 3)
        Xb = sla.cho_solve(self._factor, rhs, check_finite=False)
        return Xb - self._Z @ (self._S_inv @ (self._C.T @ Xb - y))

    def parameters(self) -> dict[str, Any]:
        """JSON-serialisable description of the operator (for the provenance chunk)."""
        return {
            "method": "spatial-deformation-transfer (Ben-Chen, Weber, Gotsman 2009), eq. (2)",
            "smoothness": self.smoothness,
            "smoothness_normalisation": "lambda * diag(target cage)^2 * area (surface) or volume mean of |Hess f|_F^2",
            "regularization": self.regularization,
            "n_samples": int(self.samples.shape[0]),
            "anchor": self.anchor,
            "fixed": list(self.fixed),
            "pinned": self.pinned.tolist(),
            "anchor_scale": self.anchor_scale,
            "n_landmarks": int(self.landmarks_target.shape[0]),
            "source_functions": self.n_source_functions,
            "target_functions": self.n_target_functions,
        }


# ---- the file-level API ---------------------------------------------------------------------------


@dataclass
class TransferReport:
    """What :func:`transfer` did."""

    out_path: str
    n_frames: int
    n_landmarks: int
    source_functions: int
    target_functions: int
    target_cage_faces: int
    setup_seconds: float
    apply_seconds: float
    total_seconds: float
    parameters: dict = field(default_factory=dict)
    decoded_path: str | None = None

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def _load_target(target):
    """A :class:`vhma.Sequence` from a path, a Sequence, or an (m, 3) point array."""

    if isinstance(target, Sequence):
        return target
    if isinstance(target, (str, PathLike)):
        return load_sequence(target)
    if isinstance(target, np.ndarray):
        return Sequence(target[None] if target.ndim == 2 else target)
    raise UsageError(f"target must be a path, a vhma.Sequence or an (m, 3) array, not {type(target).__name__}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def transfer(
    source_path: str | PathLike,
    target,
    landmarks,
    out_path: str | PathLike,
    target_cage: Cage | str | PathLike | None = None,
    smoothness: float = DEFAULT_SMOOTHNESS,
    n_samples: int = DEFAULT_SAMPLES,
    anchor_scale: float | str = "auto",
    target_cage_faces: int = 500,
    decode: str | PathLike | None = None,
    regularization: str = "surface",
    fix_contacts: bool = False,
) -> TransferReport:
    """Retarget the animation of a ``.vhma`` file onto another shape; write a new ``.vhma``.

    Parameters
    ----------
    source_path : path
        The source ``.vhma`` file; its stored harmonic coefficients are the source deformation.
    target : path, vhma.Sequence or ndarray
        The target shape (anything :func:`vhma.load_sequence` reads; its reference pose is used).
    landmarks : path or Landmarks
        Landmark pairs (see :mod:`vhma.retarget.landmarks`).
    out_path : path
        Where to write the transferred ``.vhma``.
    target_cage : Cage or path, optional
        Cage of the target; generated when omitted.
    smoothness : float
        ``lambda`` of equation (2), dimensionless.
    n_samples : int
        Number of regularisation samples.
    anchor_scale : float or "auto"
        See :class:`TransferOperator`.
    target_cage_faces : int
        Face budget of a generated target cage.
    decode : path, optional
        Also write the transferred frames there (any format :func:`vhma.save_sequence` writes).
    regularization : {"surface", "volume"}
        Where the Hessian energy is sampled (see :class:`TransferOperator`).
    fix_contacts : bool
        Keep the target's feet on its ground (the lowest points of its reference, up axis +y) in the
        frames where the source's feet touch the source's ground (:mod:`vhma.retarget.contacts`).

    Returns
    -------
    TransferReport
    """
    return _run_transfer(source_path, target, landmarks, out_path, target_cage, smoothness, n_samples,
                         anchor_scale, target_cage_faces, decode, regularization, fix_contacts)[0]


def _run_transfer(source_path, target, landmarks, out_path, target_cage, smoothness, n_samples, anchor_scale,
                  target_cage_faces, decode, regularization: str = "surface", fix_contacts: bool = False,
                  ) -> tuple[TransferReport, TransferOperator]:
    """:func:`transfer`, also returning the operator (for benchmarks)."""

    t0 = time.perf_counter()
    source_path = Path(source_path)
    if isinstance(landmarks, (str, PathLike)):  # a malformed or oversized file is refused first
        lm_path = str(landmarks)
        landmarks = load_landmarks(landmarks)
    elif isinstance(landmarks, Landmarks):
        lm_path = None
    else:
        raise UsageError("landmarks must be a path or a vhma.Landmarks")
    src = open_vhma(source_path)
    tgt = _load_target(target)
    src_shape = shape_of(src)
    tgt_shape = shape_of(tgt)
    # totals, indices, weights, coinciding landmarks: refused before the cage and the bases cost anything
    landmarks.validate(src_shape, tgt_shape)
    # the stages: target cage, operator (bases, Hessian energy, factorisation), apply and write, decode
    with Progress(3 + (decode is not None), "transfer", unit="step") as bar:
        if target_cage is None:
            cage_T = choose_cage(tgt, target_cage_faces).cage
        elif isinstance(target_cage, Cage):
            cage_T = target_cage
        else:
            cage_T = Cage.load(target_cage)
        bar.to(1)

        op = operator_from_landmarks(
            landmarks, src.cage, cage_T, src_shape, tgt_shape,
            smoothness=smoothness, n_samples=n_samples, anchor_scale=anchor_scale, regularization=regularization,
        )
        contacts = None
        if fix_contacts:
            contacts = contact_constraints(op, src_shape, tgt_shape)
            op.contacts = contacts
        bar.to(2)
        W_S = src.motion_coefficients()  # with the motion a residual model holds
        t1 = time.perf_counter()
        W_T = op.apply(W_S) if contacts is None else contacts.apply(W_S)
        apply_seconds = time.perf_counter() - t1
        params = op.parameters()
        if contacts is not None:
            params["contacts"] = contacts.parameters()
        provenance = {
            "kind": "transfer",
            "source_sha256": getattr(src, "sha256", None) or _sha256(source_path),
            "source_file": source_path.name,
            "landmarks": landmarks.to_dict(),
            "landmarks_file": Path(lm_path).name if lm_path else None,
            "landmarks_resolved": {
                "source": op.landmarks_source.tolist(),
                "target": op.landmarks_target.tolist(),
            },
            "lambda": op.smoothness,
            "operator": params,
        }
        out_path = Path(out_path)
        encode_coefficients(tgt, cage_T, W_T, out_path, provenance=json.loads(json.dumps(provenance)))
        decoded = None
        bar.to(3)
        if decode is not None:

            Phi = op.target_basis.values(tgt.reference)
            frames = harmonic_positions(Phi, W_T)
            seq = Sequence(frames, reference=tgt.reference, faces=tgt.faces, tets=tgt.tets,
                           polygons=tgt.polygons, components=tgt.components, fps=float(getattr(src, "fps", 30.0)))
            save_sequence(seq, decode)
            decoded = str(decode)
    report = TransferReport(
        out_path=str(out_path),
        n_frames=int(W_T.shape[0]),
        n_landmarks=int(op.landmarks_target.shape[0]),
        source_functions=op.n_source_functions,
        target_functions=op.n_target_functions,
        target_cage_faces=cage_T.n_faces,
        setup_seconds=op.setup_seconds,
        apply_seconds=apply_seconds,
        total_seconds=time.perf_counter() - t0,
        parameters=params,
        decoded_path=decoded,
    )
    return report, op


def operator_from_landmarks(
    landmarks,
    source_cage: Cage,
    target_cage: Cage,
    source_shape,
    target_shape,
    **options,
) -> TransferOperator:
    """Resolve :class:`~vhma.retarget.landmarks.Landmarks` on the two shapes and build the operator.

    ``source_shape`` / ``target_shape`` are :class:`~vhma.retarget.landmarks.Shape` (reference points and
    surface triangles); ``options`` go to :class:`TransferOperator`. The landmarks are validated first
    (:meth:`~vhma.retarget.landmarks.Landmarks.validate`); resolved landmarks with fewer than 4 affinely
    independent points on a side are warned about
    (:class:`~vhma.retarget.landmarks.DegenerateLandmarksWarning`).
    """
    landmarks.validate(source_shape, target_shape)
    resolved = landmarks.resolve(source_shape, target_shape)
    warn_if_degenerate(resolved.source, resolved.target, stacklevel=2)
    return TransferOperator(
        source_cage,
        target_cage,
        resolved.source,
        resolved.target,
        anchor=resolved.anchor,
        fixed=resolved.fixed,
        pinned=resolved.pinned,
        weights=resolved.weights,
        rest_rotations=resolved.rest_rotations,
        names=resolved.names,
        **options,
    )

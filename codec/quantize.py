"""Coefficient quantizers: direct per-frame integers, or a low-rank model over time.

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
import struct
from dataclasses import dataclass

import numpy as np

from .container import Reader
from .context_coding import MAX_ROWS, chain_neighbours, decode_rows, encode_rows, neighbour_sums
from .entropy import decode_ints, encode_ints
from .errors import CorruptDataError

__all__ = ["LowRankModel", "fit_low_rank", "MAX_RANK", "DetailModel", "DetailFitter", "SHAPE_SPACE",
           "TRAJECTORY_SPACE", "earlier_neighbours", "predict_residuals", "unpredict"]

#: the largest rank a file may declare
MAX_RANK = 1024


@dataclass
class LowRankModel:
    """``Z_t = mean + tau * weights_t @ basis`` in coefficient step units."""

    mean: np.ndarray  # (a, 3) int64
    basis: np.ndarray  # (r, a, 3) int64
    weight_exponent: int  # tau = 2 ** -weight_exponent

    @property
    def rank(self) -> int:
        return int(self.basis.shape[0])

    @property
    def weight_step(self) -> float:
        return math.ldexp(1.0, -self.weight_exponent)

    def reconstruct(self, weights: np.ndarray) -> np.ndarray:
        """Step-unit coefficients (n, a, 3) from integer weights (n, r)."""
        w = np.asarray(weights, dtype=np.float64) * self.weight_step
        flat = self.basis.reshape(self.rank, -1).astype(np.float64)
        return self.mean[None].astype(np.float64) + (w @ flat).reshape((-1,) + self.mean.shape)

    def pack(self, level: int) -> bytes:
        return (struct.pack("<Ii", self.rank, self.weight_exponent) + encode_ints(self.mean, level)
                + encode_ints(self.basis, level))

    @classmethod
    def unpack(cls, payload: bytes, n_functions: int) -> LowRankModel:
        r = Reader(payload, "CBAS")
        rank, exponent = r.unpack("Ii")
        if not 1 <= rank <= MAX_RANK:
            raise CorruptDataError(f"CBAS: rank {rank} outside 1..{MAX_RANK}")
        if not -64 <= exponent <= 64:
            raise CorruptDataError(f"CBAS: weight exponent {exponent} out of range")
        # the basis holds rank x a x 3 rounded SVD components, almost all non-zero: a real one takes well
        # over 1/16 byte per value, so a larger claim is a hostile (zero-filled) block
        if rank * n_functions * 3 > 16 * len(payload) + 4096:
            raise CorruptDataError(f"CBAS: rank {rank} impossible for {len(payload)} bytes")
        mean, used = decode_ints(r.data[r.pos :], n_functions * 3, "CBAS mean")
        r.take(used)
        basis, used = decode_ints(r.data[r.pos :], rank * n_functions * 3, "CBAS basis")
        r.take(used)
        r.done()
        return cls(mean.reshape(n_functions, 3), basis.reshape(rank, n_functions, 3), exponent)


def fit_low_rank(Z: np.ndarray, Phi_steps: np.ndarray | None = None, discard: float = 0.25,
                 max_rank: int = 64, blas: bool = False) -> tuple[LowRankModel, np.ndarray] | None:
    """Fit the low-rank model to step-unit coefficients ``Z`` (F, a, 3).

    The rank is the smallest whose discarded energy is at most ``discard`` times the energy of plain
    rounding (1/12 per value). With ``Phi_steps`` (the basis matrix scaled by the steps), the integer
    basis is rounded with error feedback and the weights are fitted to the positions rather than to
    the coefficients. Returns ``(model, integer weights (F, r))``, or None when a low-rank model
    cannot pay off (rank would not be below the frame count). ``blas`` evaluates the position-space
    products as matrix products (faster; rounding may differ in the last bits from the default).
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
    if Phi_steps is not None:
        a = shape[0]
        flat = quantize_error_feedback(scaled.transpose(1, 0, 2).reshape(a, -1), Phi_steps)
        basis = flat.reshape(a, rank, 3).transpose(1, 0, 2)
        # weights that best reproduce each frame's positions from the integer basis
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

def quantize_error_feedback(Z: np.ndarray, Phi_steps: np.ndarray, damping: float = 1e-2) -> np.ndarray:
    """Round step-unit coefficients to integers while shaping the error away from the positions.

    Coefficients are rounded one basis function at a time; after each rounding the still unrounded
    coefficients are corrected to cancel, in the least-squares sense, the position error it caused
    (the optimal-brain-quantization / GPTQ update with the Gram matrix ``H = Phi_q^T Phi_q``). On a
    redundant, ill-conditioned basis this leaves a position error several times smaller than plain
    rounding at the same step, so steps can be coarser for the same accuracy.

    Parameters
    ----------
    Z : ndarray, shape (a, n)
        Coefficients in step units, one column per right-hand side (frame and coordinate).
    Phi_steps : ndarray, shape (m, a)
        The basis matrix with column j multiplied by the step of function j.
    damping : float
        Relative diagonal loading of ``H`` (keeps the updates bounded on near-null directions).

    Returns
    -------
    ndarray of int64, shape (a, n)
    """
    import scipy.linalg

    a = Z.shape[0]
    H = Phi_steps.T @ Phi_steps
    H[np.diag_indices(a)] += damping * float(np.mean(np.diag(H)))
    Hinv = scipy.linalg.cho_solve(scipy.linalg.cho_factor(H), np.eye(a))
    U = scipy.linalg.cholesky(Hinv, lower=False)
    work = np.array(Z, dtype=np.float64, copy=True)
    out = np.empty(work.shape, dtype=np.int64)
    for j in range(a):
        q = np.round(work[j])
        out[j] = q
        err = (work[j] - q) / U[j, j]
        if j + 1 < a:
            work[j + 1 :] -= np.outer(U[j, j + 1 :], err)
    return out


# ---- residual lattices ------------------------------------------------------------------------------
#: covering radius of the body-centred cubic lattice with cubic cell side 1 (the deep holes)
BCC_COVERING_RADIUS = math.sqrt(5.0) / 4.0


def bcc_quantize(R: np.ndarray, cell: float) -> np.ndarray:
    """Nearest points of the body-centred cubic lattice of cubic cell ``cell`` to vectors R (..., 3).

    Returns integer coordinates ``n`` in the basis ``cell/2 * (-1, 1, 1), (1, -1, 1), (1, 1, -1)``. Every
    vector lies within ``BCC_COVERING_RADIUS * cell`` of its lattice point, a cell 1.86 times larger
    in volume than the cube lattice with the same Euclidean bound.
    """
    x = np.asarray(R, dtype=np.float64) / cell
    even = np.round(x)  # the cube corners
    odd = np.floor(x) + 0.5  # the cube centres
    d_even = ((x - even) ** 2).sum(axis=-1)
    d_odd = ((x - odd) ** 2).sum(axis=-1)
    v = np.where((d_odd < d_even)[..., None], 2.0 * odd, 2.0 * even).astype(np.int64)  # same parity
    return np.stack([(v[..., 1] + v[..., 2]) // 2, (v[..., 0] + v[..., 2]) // 2,
                     (v[..., 0] + v[..., 1]) // 2], axis=-1)


def bcc_points(n: np.ndarray, cell: float) -> np.ndarray:
    """Positions of BCC lattice coordinates ``n`` (..., 3) (inverse of :func:`bcc_quantize`)."""
    n = np.asarray(n, dtype=np.float64)
    n1, n2, n3 = n[..., 0], n[..., 1], n[..., 2]
    return np.stack([-n1 + n2 + n3, n1 - n2 + n3, n1 + n2 - n3], axis=-1) * (0.5 * cell)


# ---- low-rank model of the residual trajectories (RBAS, format 1.1) -------------------------------


#: most basis values per payload byte a residual model may declare (zstd inflates long zero runs
#: about this much; a coarse model at a loose bound measured 118 on horse-gallop)
DETAIL_VALUES_PER_BYTE = 1024
#: the two spaces of the residual trajectory model
SHAPE_SPACE, TRAJECTORY_SPACE = 0, 1
#: earlier neighbours a point's prediction averages at most (the highest-numbered ones)
MAX_PREDICTORS = 8


def earlier_neighbours(n_points: int, faces: np.ndarray | None, tets: np.ndarray | None):
    """``(ptr, idx)``: for point ``i``, ``idx[ptr[i]:ptr[i + 1]]`` are its mesh neighbours ``j < i``
    (edges of the triangles and tetrahedra), the highest-numbered first, at most ``MAX_PREDICTORS``.
    None without faces or tetrahedra."""
    edges = []
    if faces is not None and len(faces):
        f = np.asarray(faces, dtype=np.int64)
        edges += [f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]
    if tets is not None and len(tets):
        t = np.asarray(tets, dtype=np.int64)
        edges += [t[:, [a, b]] for a, b in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]
    if not edges:
        return None
    e = np.concatenate(edges)
    e = e[e[:, 0] != e[:, 1]]
    hi, lo = e.max(axis=1), e.min(axis=1)
    pairs = np.unique(np.stack([hi, -lo], axis=1), axis=0)  # by point, then highest neighbour first
    point, nb = pairs[:, 0], -pairs[:, 1]
    starts = np.searchsorted(point, np.arange(n_points))
    rank_in = np.arange(point.size) - starts[point]
    keep = rank_in < MAX_PREDICTORS
    point, nb = point[keep], nb[keep]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(point, minlength=n_points))])
    return ptr, nb


def _predictions(values: np.ndarray, neighbours) -> np.ndarray:
    """``floor(mean of values at the earlier neighbours)`` per point (0 without any), from known values."""
    sums, counts = neighbour_sums(values, neighbours)
    return np.where(counts[:, None] > 0, np.floor_divide(sums, np.maximum(counts, 1)[:, None]), 0)


def predict_residuals(values: np.ndarray, neighbours) -> np.ndarray:
    """Per-point integer values (m, c) as differences from their earlier neighbours' mean."""
    values = np.asarray(values, dtype=np.int64)
    return values - _predictions(values, neighbours)


def unpredict(residuals: np.ndarray, neighbours, what: str) -> np.ndarray:
    """Inverse of :func:`predict_residuals`, point by point (each needs its earlier neighbours)."""
    ptr, idx = neighbours
    out = np.array(residuals, dtype=np.int64)
    for i in range(out.shape[0]):
        a, b = ptr[i], ptr[i + 1]
        if b > a:
            row = out[i] + np.floor_divide(out[idx[a:b]].sum(axis=0), b - a)
            if np.abs(row).max(initial=0) >= 2**52:
                raise CorruptDataError(f"{what}: predicted values beyond 2^52")
            out[i] = row
    return out


@dataclass
class DetailModel:
    """Low-rank model of what the harmonic map leaves over, in shape or trajectory space.

    The remainder of a harmonic fit (fine detail the cage basis cannot express) is still strongly
    correlated; a few dense components capture most of it, so the lattice residuals that remain are
    smaller and cheaper. With ``s`` the step and ``tau_k = 2 ** -weight_exponents[k]`` (per component,
    so that rounding a weight and rounding a basis value cost each component about the same error):

    * shape space (0): ``E[t, i] = s mean[i] + sum_k weights[t, k] (s tau_k basis[k, i])``, ``mean``
      (m, 3), ``basis`` (k, m, 3), ``weights`` (F, k): components over the points, weights per frame;
    * trajectory space (1): ``E[t, i] = s mean[t] + sum_k weights[i, k] (s tau_k basis[k, t])``, ``mean``
      (F, 3), ``basis`` (k, F, 3), ``weights`` (m, k): components over time, weights per point (a
      point's x, y and z share them).
    """

    step: float
    weight_exponents: np.ndarray  # (k,) int64
    mean: np.ndarray  # int64
    basis: np.ndarray  # int64
    weights: np.ndarray  # int64
    space: int = SHAPE_SPACE
    #: 1: per-point values coded as differences from the mean of earlier mesh neighbours
    prediction: int = 0
    #: 1: basis and weights range-coded under neighbour contexts (:mod:`vhma.context_coding`)
    context: int = 0

    def __post_init__(self) -> None:
        self._parts: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def rank(self) -> int:
        return int(self.basis.shape[0])

    def parts(self) -> tuple[np.ndarray, np.ndarray]:
        """``(s * mean, s * tau_k * basis[k])`` as float64, each product exact (cached)."""
        if self._parts is None:
            scales = np.ldexp(self.step, -np.asarray(self.weight_exponents, dtype=np.int64))
            with np.errstate(all="ignore"):
                self._parts = (self.mean.astype(np.float64) * self.step,
                               self.basis.astype(np.float64) * scales[:, None, None])
        return self._parts

    def positions(self, f0: int, f1: int) -> np.ndarray:
        """The modelled detail of frames ``f0:f1``, (n, m, 3); the decoder computes exactly this."""
        return self.positions_at(np.arange(f0, f1))

    def positions_at(self, frames: np.ndarray) -> np.ndarray:
        """The modelled detail of the given frames, (n, m, 3)."""
        mean, comps = self.parts()
        with np.errstate(all="ignore"):
            if self.space == SHAPE_SPACE:
                out = (self.weights[frames].astype(np.float64) @ comps.reshape(self.rank, mean.size)).reshape(
                    len(frames), -1, 3)
                out += mean
                return out
            out = np.einsum("ik,knc->nic", self.weights.astype(np.float64), comps[:, frames], optimize=False)
            out += mean[frames, None, :]
            return out

    def scale(self) -> float:
        """Bound on the magnitude of the terms summed per coordinate (for the rounding margin)."""
        mean, comps = self.parts()
        peak = np.abs(comps).reshape(self.rank, -1).max(axis=1) if self.rank else np.zeros(0)
        return float(np.abs(mean).max(initial=0.0) + (np.abs(self.weights) @ peak).max(initial=0.0))

    def within_bounds(self, payload_bytes: int) -> bool:
        """Whether a decoder accepts this model from ``payload_bytes`` bytes (see :meth:`plausible`)."""
        along, across = self.basis.shape[1], self.weights.shape[0]
        return (self.plausible(self.rank, 3 * along, payload_bytes)
                and self.plausible(self.rank, across, payload_bytes))

    def pack(self, level: int, neighbours: tuple[np.ndarray, np.ndarray] | None = None) -> bytes:
        """The ``RBAS`` payload; ``neighbours`` (see :func:`earlier_neighbours`) are needed when
        ``prediction`` is 1, and give the context coder its point contexts (``context`` 1)."""
        if self.space == SHAPE_SPACE:
            mean, basis, weights = self.mean, self.basis, np.diff(self.weights, axis=0, prepend=0)
            if self.prediction:
                mean = predict_residuals(mean, neighbours)
                k, m, _ = basis.shape
                basis = predict_residuals(basis.transpose(1, 0, 2).reshape(m, 3 * k), neighbours).reshape(
                    m, k, 3).transpose(1, 0, 2)
        else:  # trajectories are smooth in time: delta along it
            mean = np.diff(self.mean, axis=0, prepend=0)
            basis, weights = np.diff(self.basis, axis=1, prepend=0), self.weights
            if self.prediction:
                weights = predict_residuals(weights, neighbours)
        head = struct.pack("<IBBd", self.rank, self.space, self.prediction | (self.context << 1), self.step)
        exponents = np.asarray(self.weight_exponents, dtype="<i1").tobytes()
        if not self.context:
            return (head + exponents + encode_ints(mean, level) + encode_ints(basis, level)
                    + encode_ints(weights, level))
        return head + exponents + encode_ints(mean, level) + b"".join(
            encode_rows(rows, nb, level) for rows, nb in self._context_rows(basis, weights, neighbours))

    def _context_rows(self, basis: np.ndarray, weights: np.ndarray, neighbours):
        """The basis and weights as the context coder's rows, each with its earlier-neighbour rows."""
        k = self.rank
        if self.space == SHAPE_SPACE:  # basis over the points, weights over time
            m = basis.shape[1]
            return ((basis.transpose(1, 0, 2).reshape(m, 3 * k), neighbours),
                    (weights, chain_neighbours(weights.shape[0])))
        F = basis.shape[1]  # basis over time, weights over the points
        return ((basis.transpose(1, 0, 2).reshape(F, 3 * k), chain_neighbours(F)), (weights, neighbours))

    def choose_coding(self, level: int, neighbours=None) -> int:
        """Set ``prediction`` and ``context`` to the smallest coding; returns its payload size."""
        rows = max(self.basis.shape[1], self.weights.shape[0])
        contexts = (0, 1) if rows <= MAX_ROWS else (0,)  # the row-by-row decoder's limit
        options = [(p, c) for p in ((0, 1) if neighbours is not None else (0,)) for c in contexts]
        sizes = {}
        for self.prediction, self.context in options:
            sizes[(self.prediction, self.context)] = len(self.pack(level, neighbours))
        (self.prediction, self.context), size = min(sizes.items(), key=lambda kv: (kv[1], kv[0]))
        return size

    @staticmethod
    def plausible(rank: int, n_values: int, payload_bytes: int) -> bool:
        """Whether ``rank x n_values`` values can come from ``payload_bytes`` bytes (the decoder's
        allocation bound; the encoder writes no model beyond it)."""
        return rank * n_values <= DETAIL_VALUES_PER_BYTE * payload_bytes + 4096

    @classmethod
    def unpack(cls, payload: bytes, n_points: int, n_frames: int,
               neighbours: tuple[np.ndarray, np.ndarray] | None = None) -> DetailModel:
        r = Reader(payload, "RBAS")
        rank, space, coding, step = r.unpack("IBBd")
        if space not in (SHAPE_SPACE, TRAJECTORY_SPACE):
            raise CorruptDataError(f"RBAS: unknown space {space}")
        if coding not in (0, 1, 2, 3):
            raise CorruptDataError(f"RBAS: unknown coding flags {coding}")
        prediction, context = coding & 1, coding >> 1
        if prediction and neighbours is None:
            raise CorruptDataError("RBAS: mesh-neighbour prediction in a file without faces or tetrahedra")
        along, across = (n_points, n_frames) if space == SHAPE_SPACE else (n_frames, n_points)
        limit = min(MAX_RANK, across)
        if rank > limit:
            raise CorruptDataError(f"RBAS: rank {rank} outside 0..{limit}")
        if not (math.isfinite(step) and 1e-30 <= step <= 1e30):
            raise CorruptDataError(f"RBAS: step {step!r} outside 1e-30..1e30")
        # a real basis is rounded data, never nearly free to code; a larger claim is hostile
        if not (cls.plausible(rank, 3 * along, len(payload)) and cls.plausible(rank, across, len(payload))):
            raise CorruptDataError(f"RBAS: rank {rank} over {along} x 3 values impossible for {len(payload)} bytes")
        exponents = np.frombuffer(r.take(rank), dtype="<i1").astype(np.int64)
        if exponents.size and np.abs(exponents).max() > 64:
            raise CorruptDataError("RBAS: weight exponent out of -64..64")
        mean, used = decode_ints(r.data[r.pos :], 3 * along, "RBAS mean")
        r.take(used)
        if context:
            basis, w = cls._decode_context(r, rank, space, n_points, n_frames, neighbours)
        else:
            basis, used = decode_ints(r.data[r.pos :], rank * along * 3, "RBAS basis")
            r.take(used)
            w, used = decode_ints(r.data[r.pos :], across * rank, "RBAS weights")
            r.take(used)
        r.done()
        for arr, what in ((mean, "mean"), (basis, "basis"), (w, "weights")):
            if np.abs(arr).max(initial=0) >= 2**52:
                raise CorruptDataError(f"RBAS: {what} beyond 2^52")
        with np.errstate(over="ignore"):
            if space == SHAPE_SPACE:
                mean, basis = mean.reshape(n_points, 3), basis.reshape(rank, n_points, 3)
                weights = np.cumsum(w.reshape(n_frames, rank), axis=0)
                if prediction:
                    mean = unpredict(mean, neighbours, "RBAS mean")
                    basis = unpredict(basis.transpose(1, 0, 2).reshape(n_points, 3 * rank), neighbours,
                                      "RBAS basis").reshape(n_points, rank, 3).transpose(1, 0, 2)
            else:
                mean = np.cumsum(mean.reshape(n_frames, 3), axis=0)
                basis = np.cumsum(basis.reshape(rank, n_frames, 3), axis=1)
                weights = w.reshape(n_points, rank)
                if prediction:
                    weights = unpredict(weights, neighbours, "RBAS weights")
        for arr, what in ((mean, "mean"), (basis, "basis"), (weights, "weights")):
            if np.abs(arr).max(initial=0) >= 2**52:
                raise CorruptDataError(f"RBAS: {what} beyond 2^52")
        return cls(step, exponents, np.ascontiguousarray(mean), np.ascontiguousarray(basis),
                   np.ascontiguousarray(weights), space, prediction, context)

    @staticmethod
    def _decode_context(r: Reader, rank: int, space: int, n_points: int, n_frames: int, neighbours):
        """Context-coded basis and weights, flattened as the integer blocks would hold them."""
        if space == SHAPE_SPACE:
            shapes = ((n_points, 3 * rank, neighbours, "RBAS basis"),
                      (n_frames, rank, chain_neighbours(n_frames), "RBAS weights"))
        else:
            shapes = ((n_frames, 3 * rank, chain_neighbours(n_frames), "RBAS basis"),
                      (n_points, rank, neighbours, "RBAS weights"))
        out = []
        for n, c, nb, what in shapes:
            rows, used = decode_rows(r.data[r.pos :], n, c, nb, what)
            r.take(used)
            out.append(rows)
        rows, w = out
        # basis rows (along, rank x 3) back to (rank, along, 3)
        basis = rows.reshape(rows.shape[0], rank, 3).transpose(1, 0, 2).reshape(-1)
        return basis, w.reshape(-1)


class DetailFitter:
    """Fits :class:`DetailModel` at several ranks and steps from one SVD of the remainder ``E`` (F, m, 3)."""

    def __init__(self, E: np.ndarray, space: int = SHAPE_SPACE):
        self.shape = E.shape
        self.space = space
        F, m, _ = E.shape
        # samples: frames (shape space) or points' trajectories (trajectory space)
        flat = E.reshape(F, -1) if space == SHAPE_SPACE else E.transpose(1, 0, 2).reshape(m, -1)
        self.flat = flat
        self.mu = flat.mean(axis=0)
        U, s, Vt = np.linalg.svd(flat - self.mu, full_matrices=False)
        self.U, self.s, self.Vt = U, s, Vt

    @staticmethod
    def _solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Least-squares solution of ``A X ~ B`` (the weights refitted to the rounded basis)."""
        return np.linalg.lstsq(A, B, rcond=None)[0]

    def fit(self, rank: int, step: float, balanced: bool | None = None) -> DetailModel:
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
        return DetailModel(float(step), exponents, mean.astype(np.int64), basis.astype(np.int64), qw, self.space)

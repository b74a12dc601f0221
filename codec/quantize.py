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
from .entropy import decode_ints, encode_ints
from .errors import CorruptDataError

__all__ = ["LowRankModel", "fit_low_rank", "MAX_RANK"]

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


def fit_low_rank(Z: np.ndarray, discard: float = 0.25, max_rank: int = 64) -> tuple[LowRankModel, np.ndarray] | None:
    """Fit the low-rank model to step-unit coefficients ``Z`` (F, a, 3).

    The rank is the smallest whose discarded energy is at most ``discard`` times the energy of plain
    rounding (1/12 per value). Returns ``(model, integer weights (F, r))``, or None when a low-rank
    model cannot pay off (rank would not be below the frame count).
    """
    F = Z.shape[0]
    shape = Z.shape[1:]
    mean = np.round(Z.mean(axis=0))
    Zc = (Z - mean).reshape(F, -1)
    if F < 3:
        return None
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
    basis = np.round(Vt[:rank] * peak[:, None]).reshape((rank,) + shape)
    top = max(1.0, float(np.abs(basis).max()))
    exponent = int(math.ceil(math.log2(top))) + 1
    tau = math.ldexp(1.0, -exponent)
    # refit the weights to the integer basis (least squares), then round to the weight grid
    Bf = basis.reshape(rank, -1)
    w, *_ = np.linalg.lstsq(Bf.T, Zc.T, rcond=None)
    wi = np.round(w.T / tau).astype(np.int64)
    return LowRankModel(mean.astype(np.int64), basis.astype(np.int64), exponent), wi

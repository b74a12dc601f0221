"""Coefficient chunks: ``QPAR`` (per-function step exponents) and ``CBAS`` (the low-rank model).

Coefficients are measured in *step units*: ``Z = (W - W_id) / q`` with ``q_j`` the per-function step
(``QPAR``) and ``W_id`` the identity map's coefficients. Two representations:

* **direct** (coefficient mode 0): ``K_t = round(Z_t)`` per frame, delta-coded along time.
* **low-rank** (coefficient mode 1): ``Z_t ~ K_mean + sum_k (tau * c_tk) B_k`` with integer mean
  ``K_mean`` (a, 3), integer basis ``B`` (r, a, 3) stored once in the ``CBAS`` chunk, and integer
  weights ``c`` (F, r) per frame group.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.container import Reader
from vhma.format.head import Header
from vhma.format.integers import decode_ints, encode_ints
from vhma.format.sums import running_sum

__all__ = ["pack_qpar", "unpack_qpar", "coefficient_steps", "LowRankModel", "MAX_RANK"]

#: the largest rank a file may declare
MAX_RANK = 1024


def pack_qpar(exponents: np.ndarray) -> bytes:
    """One i8 per function, or (format 1.2) the integer block of their deltas where smaller (it is
    never exactly one byte per function long, which marks the raw form)."""
    raw = np.asarray(exponents, dtype=np.int8).tobytes()
    block = encode_ints(np.diff(np.asarray(exponents, dtype=np.int64), prepend=0))
    return block if len(block) < len(raw) else raw


def unpack_qpar(payload: bytes, header: Header) -> np.ndarray:
    a = header.n_functions
    if len(payload) == a:
        return np.frombuffer(payload, dtype=np.int8).astype(np.int64)
    deltas, used = decode_ints(payload, a, "QPAR")
    if used != len(payload):
        raise CorruptDataError(f"QPAR: {len(payload) - used} bytes after its integer block")
    if np.abs(deltas).max(initial=0) > 255:
        raise CorruptDataError("QPAR: exponent steps outside -255..255")
    exponents = running_sum(deltas, 0, "QPAR")
    if np.abs(exponents).max(initial=0) > 127:
        raise CorruptDataError("QPAR: exponents outside -127..127")
    return exponents


def coefficient_steps(base_step: float, exponents: np.ndarray) -> np.ndarray:
    """Quantization step of each basis function: ``base_step * 2**-exponent``."""
    return base_step * np.ldexp(1.0, -np.asarray(exponents, dtype=np.int64))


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

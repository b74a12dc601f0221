"""The ``RBAS`` chunk: the residual model, a low-rank model of what the harmonic map leaves over.

Its components run over the points (shape space) or over time (trajectory space); per-point values
may be predicted from earlier mesh neighbours and range-coded under contexts (format 1.2).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.coefficients import MAX_RANK
from vhma.format.container import Reader
from vhma.format.context import MAX_ROWS, chain_neighbours, decode_rows, encode_rows
from vhma.format.geometric_prediction import (
    GEOMETRIC_MINOR,
    MAX_RIDGE_EXPONENT,
    MIN_RIDGE_EXPONENT,
    per_point_schedule,
    predict_per_point,
    unpredict_per_point,
)
from vhma.format.integers import decode_ints, encode_ints
from vhma.format.sums import running_sum

__all__ = ["ResidualModel", "SHAPE_SPACE", "TRAJECTORY_SPACE", "RESIDUAL_MODEL_VALUES_PER_BYTE",
           "RIDGE_EXPONENTS", "SEARCH_RIDGE_EXPONENTS", "HARMONIC_MINOR", "HARMONIC_BIT", "coding_of"]

#: most basis values per payload byte a residual model may declare (zstd inflates long zero runs
#: about this much; real coarse models stay well below it)
RESIDUAL_MODEL_VALUES_PER_BYTE = 1024
#: the two spaces of the residual model
SHAPE_SPACE, TRAJECTORY_SPACE = 0, 1
#: the parts of the payload after the weight exponents, in order
_PARTS = ("mean", "basis", "weights")
#: the coding byte's low bits a decoder accepts (bit 0 prediction, 1 context, 2 geometric)
_CODINGS = (0, 1, 2, 3, 5, 7)
#: coding bit 3 (format 1.6, trajectory space): harmonic weights follow the weights
HARMONIC_BIT = 8
#: the first format minor version that defines the harmonic weights
HARMONIC_MINOR = 6
#: offset of the coding byte in an ``RBAS`` payload (after the u32 rank and the u8 space)
CODING_OFFSET = 5


def coding_of(payload: bytes) -> int:
    """The coding byte of an ``RBAS`` payload, read from its fixed prefix alone (0 for a payload too
    short to hold one, which unpacking refuses)."""
    return payload[CODING_OFFSET] if len(payload) > CODING_OFFSET else 0
#: ridge exponents of the geometric prediction that :meth:`ResidualModel.choose_coding` tries by
#: default (the first, then the others where it won), and the one a search tries (each costs a
#: coding of the per-point values)
RIDGE_EXPONENTS = (9, 7, 11)
SEARCH_RIDGE_EXPONENTS = (9,)
#: elements of the block of output rows that :func:`_weighted_sum` accumulates at a time (it stays
#: in cache while every component is added)
_SUM_BLOCK = 32768


def _weighted_sum(weights: np.ndarray, comps: np.ndarray) -> np.ndarray:
    """``weights @ comps`` for integer ``weights`` (p, k) and float ``comps`` (k, q), summed in order.

    Each value is ``((w_0 c_0 + w_1 c_1) + w_2 c_2) + ...``: products and sums rounded one at a time,
    component by component, as a plain loop over ``k`` computes them (no fused multiply-add and no
    reordering by a BLAS), block by block of output rows.
    """
    k, q = comps.shape
    p = weights.shape[0]
    out = np.zeros((p, q))
    if not (k and p and q):
        return out
    rows = max(1, _SUM_BLOCK // q)
    w = np.ascontiguousarray(weights.T, dtype=np.float64)  # (k, p): one component's weights together
    tmp = np.empty((min(rows, p), q))
    for lo in range(0, p, rows):
        hi = min(p, lo + rows)
        block, t = out[lo:hi], tmp[:hi - lo]
        for j in range(k):
            np.multiply(w[j, lo:hi, None], comps[j], out=t)
            block += t
    return out


@dataclass
class ResidualModel:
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
    #: 1: basis and weights range-coded under neighbour contexts (:mod:`vhma.format.context`)
    context: int = 0
    #: with ``prediction``: 0, the mean of the earlier neighbours; else the geometric prediction's
    #: ridge exponent ``g`` (:mod:`vhma.format.geometric_prediction`, format 1.5)
    geometry: int = 0
    #: trajectory space, format 1.6 (coding bit 3): the cage-basis coefficients ``H`` (a, r) of the
    #: first ``r`` components' weight fields, in steps ``2 ** -harmonic_exponents[k]``; None: none
    harmonic: np.ndarray | None = None
    harmonic_exponents: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._parts: tuple[np.ndarray, np.ndarray] | None = None
        self._blocks: dict = {}
        self._blocks_for = None
        #: where the harmonic weights begin in the payload this model was unpacked from (None: none)
        self.harmonic_start: int | None = None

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
            n, m = len(frames), self.weights.shape[0]
            out = _weighted_sum(self.weights, comps[:, frames].reshape(self.rank, 3 * n))
            return np.add(out.reshape(m, n, 3).transpose(1, 0, 2), mean[frames, None, :], out=np.empty((n, m, 3)))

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
        ``prediction`` is 1, and give the context coder its point contexts (``context`` 1); with
        ``geometry`` set they must carry the decoded reference's positions.

        Each part's block is kept (per coding it depends on, level and ``neighbours`` object), so
        packing again, or under another coding that shares a part, codes only what differs; the
        model's arrays are never changed once made (as :meth:`parts` assumes too).
        """
        geometric = bool(self.prediction and self.geometry)
        if geometric and getattr(neighbours, "positions", None) is None:
            raise ValueError("geometric prediction needs the reference positions")
        coding = self.prediction | (self.context << 1) | (int(geometric) << 2)
        if self.harmonic is not None:
            coding |= HARMONIC_BIT
        head = struct.pack("<IBBd", self.rank, self.space, coding, self.step)
        exponents = np.asarray(self.weight_exponents, dtype="<i1").tobytes()
        if geometric:
            exponents += struct.pack("<B", self.geometry)
        if self._blocks_for is not neighbours:
            self._blocks, self._blocks_for = {}, neighbours
        return (head + exponents + b"".join(self._block(part, level, neighbours) for part in _PARTS)
                + self._harmonic_part(level))

    def _harmonic_part(self, level: int) -> bytes:
        """The harmonic weights' rank, exponents and block (format 1.6), or nothing."""
        if self.harmonic is None:
            return b""
        r = self.harmonic.shape[1]
        return (struct.pack("<I", r) + np.asarray(self.harmonic_exponents, dtype="<i1").tobytes()
                + encode_ints(np.ascontiguousarray(self.harmonic, dtype=np.int64).reshape(-1), level))

    @property
    def harmonic_rank(self) -> int:
        """The number of components with harmonic weights (0: none)."""
        return 0 if self.harmonic is None else int(self.harmonic.shape[1])

    def scaled_harmonic(self) -> np.ndarray:
        """``sigma_k H[:, k]``, (a, r), with ``sigma_k = 2 ** -harmonic_exponents[k]`` (each product
        exact)."""
        return self.harmonic * np.ldexp(1.0, -np.asarray(self.harmonic_exponents, dtype=np.int64))

    def harmonic_coefficients(self, frames: np.ndarray, n_vertices: int) -> np.ndarray:
        """What the harmonic weights add to the coefficients of ``frames``, (n, a, 3) (format 1.6).

        ``s mean[t]`` on every vertex function (they sum to one inside the cage) plus, per component
        ``k < r``, ``(sigma_k H[:, k]) (s tau_k basis[k, t])``: section 7.2's ``W_h - W``.
        """
        mean, comps = self.parts()
        r = self.harmonic_rank
        with np.errstate(all="ignore"):
            out = np.einsum("jk,ktc->tjc", self.scaled_harmonic(), comps[:r, frames])
            out[:, :n_vertices] += mean[frames, None, :]
        return out

    def harmonic_right(self, n_functions: int, n_vertices: int) -> np.ndarray:
        """(a, 1 + r): the vertex functions' indicator, then ``sigma_k H[:, k]``: the basis times it
        gives :meth:`harmonic_positions` its fields."""
        right = np.zeros((n_functions, self.harmonic_rank + 1))
        right[:n_vertices, 0] = 1.0
        right[:, 1:] = self.scaled_harmonic()
        return right

    def harmonic_positions(self, fields: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """The basis times :meth:`harmonic_coefficients`, (n, m, 3), in factored form from ``fields``
        = ``Phi @ harmonic_right(...)`` (m, 1 + r): the vertex functions' sum at each point times
        ``s mean[t]``, plus each weight field ``Phi sigma_k H[:, k]`` times its component."""
        mean, comps = self.parts()
        n, r = len(frames), self.harmonic_rank
        with np.errstate(all="ignore"):
            out = (fields[:, 1:] @ comps[:r, frames].reshape(r, 3 * n)).reshape(-1, n, 3).transpose(1, 0, 2)
            out += fields[None, :, :1] * mean[frames, None, :]
        return out

    @property
    def minor_version(self) -> int:
        """The lowest format minor version that defines this model's coding (0: any from 1.2 on)."""
        if self.harmonic is not None:
            return HARMONIC_MINOR
        return GEOMETRIC_MINOR if self.prediction and self.geometry else 0

    def _block(self, part: str, level: int, neighbours) -> bytes:
        """The coded block of one part (``mean``, ``basis`` or ``weights``) under the current coding."""
        predicted = self.prediction if (part == "weights") == (self.space == TRAJECTORY_SPACE) else 0
        geometry = self.geometry if predicted else 0
        context = self.context if part != "mean" else 0
        key = (part, predicted, geometry, context, level)
        block = self._blocks.get(key)
        if block is None:
            values = self._values(part, predicted, geometry, neighbours)
            if context:
                block = encode_rows(*self._context_rows(part, values, neighbours), level)
            else:
                block = encode_ints(values, level)
            self._blocks[key] = block
        return block

    def _values(self, part: str, predicted: int, geometry: int, neighbours) -> np.ndarray:
        """The integers of one part as they are coded: deltas along time, mesh predictions (with
        ``predicted``: geometric at ridge exponent ``geometry``, or the mean where it is 0)."""

        def by_point(values: np.ndarray) -> np.ndarray:
            return predict_per_point(values, neighbours, geometry)

        if self.space == SHAPE_SPACE:
            if part == "weights":
                return np.diff(self.weights, axis=0, prepend=0)
            if part == "mean":
                return by_point(self.mean) if predicted else self.mean
            if not predicted:
                return self.basis
            k, m, _ = self.basis.shape
            return by_point(self.basis.transpose(1, 0, 2).reshape(m, 3 * k)).reshape(m, k, 3).transpose(1, 0, 2)
        # trajectories are smooth in time: delta along it
        if part == "mean":
            return np.diff(self.mean, axis=0, prepend=0)
        if part == "basis":
            return np.diff(self.basis, axis=1, prepend=0)
        return by_point(self.weights) if predicted else self.weights

    def _context_rows(self, part: str, values: np.ndarray, neighbours):
        """The basis or weights as the context coder's rows, with their earlier-neighbour rows."""
        if part == "weights":  # shape space: over time; trajectory space: over the points
            return values, chain_neighbours(values.shape[0]) if self.space == SHAPE_SPACE else neighbours
        k, n, _ = values.shape  # shape space: over the points; trajectory space: over time
        return (values.transpose(1, 0, 2).reshape(n, 3 * k),
                neighbours if self.space == SHAPE_SPACE else chain_neighbours(n))

    def choose_coding(self, level: int, neighbours=None, ridge_exponents: tuple[int, ...] = RIDGE_EXPONENTS,
                      thorough: bool = True) -> int:
        """Set ``prediction``, ``context`` and ``geometry`` to the smallest coding; returns its payload
        size.

        Without prediction, under each context coding a decoder allows; with the mean prediction (where
        there are ``neighbours``; only if ``thorough`` where a geometric one can be tried); and with the
        geometric prediction where ``neighbours`` carry the reference positions, under the context
        coding where allowed: at ``ridge_exponents[0]``, and, where that won, at the next ones in turn
        until one improves on it.
        """
        rows = max(self.basis.shape[1], self.weights.shape[0])
        contexts = (0, 1) if rows <= MAX_ROWS else (0,)  # the row-by-row decoder's limit
        geometric = getattr(neighbours, "positions", None) is not None and bool(ridge_exponents)
        options = [(0, c, 0) for c in contexts]
        if neighbours is not None and (thorough or not geometric):
            options += [(1, c, 0) for c in contexts]
        sizes = {}

        def attempt(option) -> float:
            self.prediction, self.context, self.geometry = option
            try:
                sizes[option] = len(self.pack(level, neighbours))
            except ValueError:  # rows too cheap for a context block's row bound (integer blocks only), or
                return math.inf  # a geometric prediction out of a decoder's range
            return sizes[option]

        for option in options:
            attempt(option)
        if geometric:
            best = min(sizes.values(), default=math.inf)
            first = attempt((1, contexts[-1], ridge_exponents[0]))
            if first < best:
                for g in ridge_exponents[1:]:
                    if attempt((1, contexts[-1], g)) < first:
                        break
        (self.prediction, self.context, self.geometry), size = min(sizes.items(), key=lambda kv: (kv[1], kv[0]))
        return size

    @staticmethod
    def plausible(rank: int, n_values: int, payload_bytes: int) -> bool:
        """Whether ``rank x n_values`` values can come from ``payload_bytes`` bytes (the decoder's
        allocation bound; the encoder writes no model beyond it)."""
        return rank * n_values <= RESIDUAL_MODEL_VALUES_PER_BYTE * payload_bytes + 4096

    @classmethod
    def unpack(cls, payload: bytes, n_points: int, n_frames: int,
               neighbours: tuple[np.ndarray, np.ndarray] | None = None, minor: int = HARMONIC_MINOR,
               n_functions: int | None = None) -> ResidualModel:
        """The model of an ``RBAS`` payload of a format ``1.minor`` file; a geometric prediction needs
        ``neighbours`` that carry the decoded reference's positions, harmonic weights (coding bit 3)
        the number of basis functions ``n_functions``."""
        r = Reader(payload, "RBAS")
        rank, space, coding, step = r.unpack("IBBd")
        if space not in (SHAPE_SPACE, TRAJECTORY_SPACE):
            raise CorruptDataError(f"RBAS: unknown space {space}")
        harmonic = bool(coding & HARMONIC_BIT)
        low = coding & ~HARMONIC_BIT
        if low not in _CODINGS or (coding & 4 and minor < GEOMETRIC_MINOR):
            raise CorruptDataError(f"RBAS: unknown coding flags {coding}"
                                   + (f" (bit 2 is format 1.{GEOMETRIC_MINOR})" if low in (5, 7) else ""))
        if harmonic and minor < HARMONIC_MINOR:
            raise CorruptDataError(f"RBAS: unknown coding flags {coding} (bit 3 is format 1.{HARMONIC_MINOR})")
        if harmonic and space != TRAJECTORY_SPACE:
            raise CorruptDataError("RBAS: harmonic weights (coding bit 3) in shape space")
        if harmonic and n_functions is None:
            raise ValueError("RBAS: harmonic weights need the number of basis functions")
        prediction, context, geometric = low & 1, (low >> 1) & 1, low >> 2
        if prediction and neighbours is None:
            raise CorruptDataError("RBAS: mesh-neighbour prediction in a file without faces or tetrahedra")
        if geometric and (getattr(neighbours, "positions", None) is None or neighbours.fit is None):
            raise ValueError("RBAS: a geometric prediction needs the reference positions and the mesh")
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
        geometry = 0
        if geometric:
            (geometry,) = r.unpack("B")
            if not MIN_RIDGE_EXPONENT <= geometry <= MAX_RIDGE_EXPONENT:
                raise CorruptDataError(f"RBAS: ridge exponent {geometry} outside "
                                       f"{MIN_RIDGE_EXPONENT}..{MAX_RIDGE_EXPONENT}")
        mean, used = decode_ints(r.data[r.pos :], 3 * along, "RBAS mean")
        r.take(used)
        if context:
            basis, w = cls._decode_context(r, rank, space, n_points, n_frames, neighbours)
        else:
            basis, used = decode_ints(r.data[r.pos :], rank * along * 3, "RBAS basis")
            r.take(used)
            w, used = decode_ints(r.data[r.pos :], across * rank, "RBAS weights")
            r.take(used)
        harmonic_weights = harmonic_exponents = None
        start = r.pos
        if harmonic:
            harmonic_weights, harmonic_exponents = cls._unpack_harmonic(r, rank, int(n_functions), len(payload))
        r.done()
        for arr, what in ((mean, "mean"), (basis, "basis"), (w, "weights")):
            if np.abs(arr).max(initial=0) >= 2**52:
                raise CorruptDataError(f"RBAS: {what} beyond 2^52")
        with np.errstate(over="ignore"):
            if space == SHAPE_SPACE:
                mean, basis = mean.reshape(n_points, 3), basis.reshape(rank, n_points, 3)
                weights = running_sum(w.reshape(n_frames, rank), 0, "RBAS weights")
                if prediction:
                    by_point = basis.transpose(1, 0, 2).reshape(n_points, 3 * rank)
                    schedule = per_point_schedule(neighbours, geometry)
                    mean = unpredict_per_point(mean, neighbours, geometry, "RBAS mean", schedule)
                    by_point = unpredict_per_point(by_point, neighbours, geometry, "RBAS basis", schedule)
                    basis = by_point.reshape(n_points, rank, 3).transpose(1, 0, 2)
            else:
                mean = running_sum(mean.reshape(n_frames, 3), 0, "RBAS mean")
                basis = running_sum(basis.reshape(rank, n_frames, 3), 1, "RBAS basis")
                weights = w.reshape(n_points, rank)
                if prediction:
                    weights = unpredict_per_point(weights, neighbours, geometry, "RBAS weights")
        for arr, what in ((mean, "mean"), (basis, "basis"), (weights, "weights")):
            if np.abs(arr).max(initial=0) >= 2**52:
                raise CorruptDataError(f"RBAS: {what} beyond 2^52")
        model = cls(step, exponents, np.ascontiguousarray(mean), np.ascontiguousarray(basis),
                    np.ascontiguousarray(weights), space, prediction, context, geometry,
                    harmonic_weights, harmonic_exponents)
        model.harmonic_start = start if harmonic else None
        return model

    @staticmethod
    def without_harmonic(payload: bytes, harmonic_start: int) -> bytes:
        """An ``RBAS`` payload with its harmonic weights (coding bit 3, from ``harmonic_start`` on) taken
        out: the same model, whose harmonic level is that of format 1.5."""
        body = bytearray(payload[:harmonic_start])
        body[CODING_OFFSET] &= ~HARMONIC_BIT & 0xFF
        return bytes(body)

    @classmethod
    def _unpack_harmonic(cls, r: Reader, rank: int, a: int, payload_bytes: int) -> tuple[np.ndarray, np.ndarray]:
        """The harmonic weights ``H`` (a, r) and their exponents after the weights (coding bit 3)."""
        (h_rank,) = r.unpack("I")
        if not 1 <= h_rank <= rank:
            raise CorruptDataError(f"RBAS: harmonic rank {h_rank} outside 1..{rank}")
        if not cls.plausible(h_rank, a, payload_bytes):
            raise CorruptDataError(f"RBAS: {a} x {h_rank} harmonic weights impossible for {payload_bytes} bytes")
        exponents = np.frombuffer(r.take(h_rank), dtype="<i1").astype(np.int64)
        if np.abs(exponents).max() > 64:
            raise CorruptDataError("RBAS: harmonic exponent out of -64..64")
        values, used = decode_ints(r.data[r.pos :], a * h_rank, "RBAS harmonic weights")
        r.take(used)
        if np.abs(values).max(initial=0) >= 2**52:
            raise CorruptDataError("RBAS: harmonic weights beyond 2^52")
        return np.ascontiguousarray(values.reshape(a, h_rank)), exponents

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

"""The memory-bounded encoder: frames read group by group, the basis applied in point chunks.

:func:`vhma.encode` holds the whole sequence and the dense basis matrix ``Phi`` (m x a) with several
copies of each. Where that would exceed the memory budget (``memory=``, ``--memory``; default
:func:`vhma.sizes.default_memory_budget`), it hands the input to :func:`encode_bounded`, which
holds at most one block of frames and one chunk of basis rows at a time besides what is O(a^2),
O(F a) or O(m) (the reference, its connectivity and coded bytes):

1. one pass over the frames (:mod:`vhma.io.frame_source`: an ``.npz`` or point cache read in place,
   a sequence in memory sliced) for the bounding box, finiteness and magnitudes;
2. the reference and cage coded as by the in-memory encoder (:mod:`vhma.encoder.stages`);
3. one pass over point chunks of the basis: containment of every reference point, each function's
   peak (the coefficient steps), the Gram matrix ``Phi^T Phi`` and ``X^T X`` of the affine fit; the
   rows are kept whole where they fit a quarter of the budget, else written to a temporary file and
   read back chunk by chunk (never held whole);
4. one pass over frame groups for the analysis: ``Phi^T P`` and ``X^T P`` accumulated chunk by chunk
   (the normal equations), solved as :class:`vhma.basis.projection.Projector`'s ``gram`` solver does
   (column scaling, Tikhonov filter, Cholesky);
5. coefficients rounded group by group with error feedback on the same Gram matrix (the direct
   coefficient model; the low-rank and rest-pose candidates of the in-memory search are not tried);
   then the residual model in shape space (:mod:`vhma.format.residual_model`): its rank chosen on a
   sample of points and groups as the modelled search estimates sizes
   (:class:`vhma.encoder.search.ResidualSample`), fitted to every point in two passes over point
   chunks (the frames' Gram matrix, then the rounded basis with the weights' normal equations); not
   where the F x F Gram matrix or the model's basis would not fit the budget, nor with the points
   reordered;
6. one pass over frame groups for the streams: each group's positions reconstructed exactly as the
   decoder does (:class:`vhma.reconstruct.Reconstructor` over :class:`vhma.reconstruct.PointChunks`),
   residuals on the lattice frame by frame, the error bound checked on every point of every frame,
   the group's integer blocks coded; the container is laid out from the coded groups.

Frames per group are lowered, where needed, so that one group of frames and its integers fit the
budget (the decoder then holds no more either). The file is an ordinary ``.vhma``: the decoder does
not know which encoder wrote it (``meta`` records ``memory_bounded``).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from os import PathLike
from pathlib import Path

import numpy as np

from vhma import __version__
from vhma.basis.harmonic import HarmonicBasis
from vhma.cage.cage import Cage
from vhma.encoder.options import MAX_EFFORT, EncodeOptions
from vhma.encoder.quantize import ErrorFeedback
from vhma.encoder.reference import draco_edgebreaker
from vhma.encoder.search import (
    SHAPE_STEP_FRACTIONS,
    GramResidualModelFitter,
    ResidualSample,
    estimate_model_bytes,
    modelled_ranks,
)
from vhma.encoder.stages import (
    BASIS_RELATIVE_TOLERANCE,
    CAGE_DRACO_BITS,
    EncodeReport,
    _inside,
    _jacobian_error,
    _lattice_ints,
    _residual_block,
    _residual_step,
    cage_for,
    check_decoder_work,
    coded_reference,
    default_cage_faces,
    diagnostic,
    exponents_of_peaks,
    parse_error_bound,
    with_smaller_cages,
)
from vhma.encoder.stages import timed as _timed
from vhma.errors import CorruptDataError, InvalidInputError, OutsideCageError
from vhma.format.cage_chunk import pack_cage, pack_cage_draco
from vhma.format.coefficients import coefficient_steps, pack_qpar
from vhma.format.context import MAX_ROWS
from vhma.format.groups import pack_fgrp_prefix
from vhma.format.head import (
    COEFFICIENTS_DIRECT,
    RESIDUALS_NONE,
    Header,
    header_flags,
)
from vhma.format.integers import encode_ints
from vhma.format.layout import lay_out
from vhma.format.limits import MAX_MAGNITUDE, critical_size
from vhma.format.reference import encode_connectivity
from vhma.format.residual_model import SHAPE_SPACE, ResidualModel
from vhma.format.residuals import earlier_neighbours
from vhma.io.atomic import atomic_write
from vhma.io.frame_source import ArrayFrames, FrameSource, open_frames, probe_counts
from vhma.io.registry import load_sequence
from vhma.reconstruct import PointChunks, Reconstructor
from vhma.sequence import Sequence
from vhma.sizes import default_memory_budget, parse_memory

__all__ = ["encode_bounded", "bounded_source", "over_budget", "in_memory_bytes", "memory_budget", "BoundedPlan"]

#: coefficient step as a fraction of the bbox diagonal without residuals (the in-memory encoder's)
_COEFFICIENT_STEP_NO_RESIDUALS = 2e-5
#: functions per run of the blocked error-feedback updates (the in-memory encoder's)
_FEEDBACK_BLOCK = 128
#: the in-memory encoder's peak, modelled from ``vhma bench scale`` runs (conservatively): a fixed part,
#: a part per point, copies of the frames and copies of the basis matrix
_IN_MEMORY_FIXED, _IN_MEMORY_PER_POINT, _IN_MEMORY_FRAME_COPIES, _IN_MEMORY_BASIS_COPIES = 400 << 20, 4096, 10, 6
#: group-sized arrays the coding pass holds at once (frames, positions, lattice integers, their
#: deltas, the integer coder's zigzag, narrowed and byte-plane copies, the group check's decoding)
_GROUP_COPIES = 9
#: the basis matrix is held whole where it takes at most this share of the budget
_BASIS_SHARE = 0.25
#: the share of the budget for one point chunk's work (basis rows, their evaluation, products)
_CHUNK_SHARE = 0.05
#: the share of the budget for one group of frames and its integers
_GROUP_SHARE = 0.4
#: floats the basis evaluation holds per point and cage element while evaluating a chunk
_EVALUATION_FLOATS = 48
#: range coding of a residual block (many int64 temporaries per value) only up to this many values
_RANGE_CODED_MAX_VALUES = 1 << 21
#: the residual model's share of the budget: its integer and float basis and the coder's copies of it
_MODEL_SHARE = 0.25
#: copies of the residual model's basis (r, m, 3) held at once (integers, floats, mesh prediction, coding)
_MODEL_COPIES = 6


def memory_budget(options: EncodeOptions) -> int:
    """The encoder's memory budget in bytes (``options.memory``, else the machine default)."""
    return parse_memory(options.memory) if options.memory is not None else default_memory_budget()


def in_memory_bytes(n_points: int, n_frames: int, n_functions: int) -> int:
    """A (generous) model of the in-memory encoder's peak resident bytes for an animation's size."""
    frames = 24 * n_points * n_frames
    return int(_IN_MEMORY_FIXED + _IN_MEMORY_PER_POINT * n_points + _IN_MEMORY_FRAME_COPIES * frames
               + _IN_MEMORY_BASIS_COPIES * 8 * n_points * n_functions)


def _functions_of(cage, n_points: int, options: EncodeOptions) -> int:
    """Basis functions of the cage the encoder will use (estimated for a generated cage)."""
    if isinstance(cage, Cage):
        return cage.n_functions
    if isinstance(cage, str | PathLike):
        try:
            return Cage.load(cage).n_functions
        except Exception:  # the encoder reports a bad cage itself
            return 0
    if cage is not None:
        vertices, faces = cage
        return len(vertices) + len(faces)
    faces = int(options.cage_faces or default_cage_faces(n_points))  # (the most: a coarse bound's is smaller)
    return faces + faces // 2 + 2  # a closed triangle mesh: |V| = |F| / 2 + 2


def over_budget(seq, cage, options: EncodeOptions) -> bool:
    """Whether :func:`vhma.encode` would hand ``seq`` to the bounded encoder, from its size alone
    (False where the size is not known without reading it whole).

    Parameters
    ----------
    seq : Sequence, path, array or FrameSource
    cage : Cage, path, (vertices, faces) or None
    options : EncodeOptions
    """
    if options.bounded is not None:
        return options.bounded
    counts = probe_counts(seq)
    if counts is None:
        return False
    F, m = counts
    return in_memory_bytes(m, F, _functions_of(cage, m, options)) > memory_budget(options)


def bounded_source(seq, cage, options: EncodeOptions) -> tuple[FrameSource | None, object]:
    """``(frame source, seq)``: the source the memory-bounded encoder reads, or None where the
    in-memory encoder fits the budget; ``seq`` is the input, read whole where it had to be read to
    learn its size (so that it is read once).

    Parameters
    ----------
    seq : Sequence, path, array or FrameSource
        :func:`vhma.encode`'s input (a :class:`FrameSource` is read whole for the in-memory encoder).
    cage : Cage, path, (vertices, faces) or None
        Its cage argument (for the number of basis functions).
    options : EncodeOptions
    """
    if options.bounded is False:
        return None, seq
    if not isinstance(seq, Sequence | FrameSource | str | PathLike):
        seq = Sequence(seq)  # an array: checked as the in-memory encoder checks it
    budget = memory_budget(options)
    counts = probe_counts(seq)
    if counts is None:  # no header to read the size from: read it whole (once)
        seq = load_sequence(seq)
        counts = (seq.n_frames, seq.n_points)
    F, m = counts
    if not options.bounded and in_memory_bytes(m, F, _functions_of(cage, m, options)) <= budget:
        if isinstance(seq, FrameSource):
            with seq:
                return None, seq.sequence()
        return None, seq
    source = open_frames(seq)
    if source is None:
        seq = load_sequence(seq)
        source = ArrayFrames(seq)
    return source, seq


class BoundedPlan:
    """Chunk and group sizes of one bounded encoding.

    Parameters
    ----------
    budget : int
        The memory budget (bytes).
    n_points, n_frames, n_functions, n_cage_elements : int
        The animation and cage sizes (``n_cage_elements``: cage vertices plus faces).
    frames_per_group : int
        The requested frames per group.
    held : int
        Bytes already held (the process and what the encoder keeps whole: reference, connectivity).
    """

    def __init__(self, budget: int, n_points: int, n_frames: int, n_functions: int, n_cage_elements: int,
                 frames_per_group: int, held: int = 0) -> None:
        m, F, a = n_points, n_frames, n_functions
        free = max(budget - held, budget // 8)
        self.budget, self.free = budget, free
        self.hold_basis = 8 * m * a <= _BASIS_SHARE * free
        per_point = 8 * (2 * a + _EVALUATION_FLOATS * n_cage_elements + 6 * min(F, frames_per_group))
        self.chunk = int(max(64, min(m, _CHUNK_SHARE * free // per_point)))
        per_frame = _GROUP_COPIES * 24 * m
        fit = int(_GROUP_SHARE * free // per_frame)
        self.frames_per_group = int(max(1, min(frames_per_group, F, fit)))
        #: frames read per block in the passes that only scan the frames
        self.read_frames = self.frames_per_group


class _BasisRows:
    """The basis matrix by point chunks: held whole, or kept in a temporary file and read back."""

    def __init__(self, m: int, a: int, chunk: int, hold: bool) -> None:
        self.shape, self.chunk, self.hold = (m, a), chunk, hold
        self._whole = np.empty((m, a)) if hold else None
        self._path: Path | None = None
        if not hold:
            fd, name = tempfile.mkstemp(prefix="vhma-basis-", suffix=".f8")
            os.close(fd)
            self._path = Path(name)

    def ranges(self):
        m = self.shape[0]
        for lo in range(0, m, self.chunk):
            yield lo, min(m, lo + self.chunk)

    def put(self, lo: int, rows: np.ndarray) -> None:
        """Store rows ``lo:lo + len(rows)`` (chunks arrive in order)."""
        if self._whole is not None:
            self._whole[lo:lo + rows.shape[0]] = rows
            return
        with open(self._path, "r+b" if lo else "wb") as fh:
            fh.seek(8 * lo * self.shape[1])
            np.ascontiguousarray(rows, dtype="<f8").tofile(fh)

    def rows(self, lo: int, hi: int) -> np.ndarray:
        if self._whole is not None:
            return self._whole[lo:hi]
        a = self.shape[1]
        with open(self._path, "rb") as fh:
            fh.seek(8 * lo * a)
            out = np.fromfile(fh, dtype="<f8", count=(hi - lo) * a)
        return out.reshape(hi - lo, a)

    def matrix(self) -> np.ndarray | PointChunks:
        """The whole matrix where held, else its :class:`PointChunks` (the reconstruction's input)."""
        if self._whole is not None:
            return self._whole
        return PointChunks(self.rows, self.shape, self.chunk)

    def close(self) -> None:
        self._whole = None
        if self._path is not None:
            self._path.unlink(missing_ok=True)


def _rss_now() -> int:
    """Resident bytes of this process now (0 where ``/proc`` is missing)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0




def _scan(source: FrameSource, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` corners of the frames' box; refuses non-finite and too large coordinates."""
    low, high = np.full(3, np.inf), np.full(3, -np.inf)
    for f0, P in source.blocks(size):
        bad = ~np.isfinite(P).all(axis=2)
        if bad.any():
            f, p = (int(v[0]) for v in np.nonzero(bad))
            raise InvalidInputError(f"non-finite coordinate in frames at frame {f0 + f}, point {p}")
        big = np.abs(P).max(axis=2) > MAX_MAGNITUDE
        if big.any():
            f, p = (int(v[0]) for v in np.nonzero(big))
            raise InvalidInputError(f"coordinate beyond +-{MAX_MAGNITUDE:g} in frames at frame {f0 + f}, point {p}")
        low = np.minimum(low, P.min(axis=(0, 1)))
        high = np.maximum(high, P.max(axis=(0, 1)))
        del P
    return low, high


def _check_shape(template: Sequence) -> None:
    """The reference's finiteness and magnitudes and the fps range (the frames are :func:`_scan`'s)."""
    ref = template.reference
    bad = ~np.isfinite(ref).all(axis=1)
    if bad.any():
        raise InvalidInputError(f"non-finite coordinate in reference at point {int(np.flatnonzero(bad)[0])}")
    big = np.abs(ref).max(axis=1) > MAX_MAGNITUDE
    if big.any():
        raise InvalidInputError(f"coordinate beyond +-{MAX_MAGNITUDE:g} in reference at point "
                                f"{int(np.flatnonzero(big)[0])}")
    if not 1 / MAX_MAGNITUDE <= template.fps <= MAX_MAGNITUDE:
        raise InvalidInputError(f"fps {template.fps} is outside {1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}")


class _BasisStats:
    """What one pass over the basis rows gathers: Gram matrix, peaks, the affine fit's ``X^T X``."""

    def __init__(self, a: int) -> None:
        self.gram = np.zeros((a, a))
        self.peaks = np.zeros(a)
        self.xtx = np.zeros((4, 4))
        self.outside = 0
        self.first_outside: list[int] = []


def _basis_pass(basis: HarmonicBasis, reference: np.ndarray, centre: np.ndarray, rows: _BasisRows,
                stop_outside: bool) -> _BasisStats | None:
    """Evaluate the basis chunk by chunk into ``rows`` and gather :class:`_BasisStats`.

    With ``stop_outside``, returns None at the first chunk with a point outside the cage.
    """
    a = rows.shape[1]
    nv = basis.cage.n_vertices
    stats = _BasisStats(a)
    for lo, hi in rows.ranges():
        with np.errstate(all="ignore"):
            values = basis.values(reference[lo:hi])
        inside = _inside(values, nv) & np.isfinite(values).all(axis=1)
        if not inside.all():
            if stop_outside:
                return None
            bad = np.flatnonzero(~inside)
            stats.outside += bad.size
            stats.first_outside += [lo + int(i) for i in bad[:3 - len(stats.first_outside)]]
            values = np.where(np.isfinite(values), values, 0.0)
        rows.put(lo, values)
        stats.gram += values.T @ values
        np.maximum(stats.peaks, np.abs(values).max(axis=0), out=stats.peaks)
        X = np.hstack([reference[lo:hi] - centre, np.ones((hi - lo, 1))])
        stats.xtx += X.T @ X
        del values
    return stats


def _cage_and_basis(cage_obj: Cage, reference: np.ndarray, centre: np.ndarray, options: EncodeOptions,
                    plan: BoundedPlan):
    """``(cage, basis, CAGE payload or None, rows, stats)``: the Draco-coded cage where every reference
    point stays inside it (as the in-memory encoder chooses), else the cage as given."""
    m = reference.shape[0]
    if options.cage_coding == "auto":
        for bits in CAGE_DRACO_BITS:
            coded = draco_edgebreaker(cage_obj.vertices, cage_obj.faces, bits)
            if coded is None:
                continue
            data, verts, faces = coded[:3]
            try:
                stored = Cage(verts, faces)
            except InvalidInputError:
                continue
            basis = HarmonicBasis(stored, backend=options.backend)
            rows = _BasisRows(m, stored.n_functions, plan.chunk, plan.hold_basis)
            stats = _basis_pass(basis, reference, centre, rows, stop_outside=True)
            if stats is not None:
                return stored, basis, pack_cage_draco(stored.n_vertices, stored.n_faces, data), rows, stats
            rows.close()
    basis = HarmonicBasis(cage_obj, backend=options.backend)
    rows = _BasisRows(m, cage_obj.n_functions, plan.chunk, plan.hold_basis)
    stats = _basis_pass(basis, reference, centre, rows, stop_outside=False)
    if stats.outside:
        rows.close()
        first = ", ".join(f"{i} at {np.array2string(reference[i], precision=4)}" for i in stats.first_outside)
        raise OutsideCageError(f"{stats.outside} of {m} reference points lie outside the cage (first: {first}); "
                               "use a larger cage or let vhma generate one (--cage-faces N)")
    return cage_obj, basis, None, rows, stats


class _Analysis:
    """The in-memory ``gram`` analysis from accumulated normal equations: per frame the best affine
    map plus the Tikhonov-filtered harmonic correction (:class:`vhma.basis.projection.Projector`)."""

    def __init__(self, stats: _BasisStats, basis: HarmonicBasis, centre: np.ndarray, regularization: float) -> None:
        import scipy.linalg

        gram = stats.gram
        norms = np.sqrt(np.maximum(np.diag(gram), 0.0))
        norms[norms == 0] = 1.0
        self.scale = 1.0 / norms
        A = gram * np.outer(self.scale, self.scale)
        self.gram = gram
        if regularization > 0:
            mu = regularization**2 * float(np.linalg.eigvalsh(A)[-1])
            A[np.diag_indices_from(A)] += mu
            factor = scipy.linalg.cho_factor(A)
            self._solve = lambda rhs: scipy.linalg.cho_solve(factor, rhs)
        else:  # plain least squares: directions below 1e-12 of the largest singular value dropped
            w, V = np.linalg.eigh(A)
            keep = w > (1e-12) ** 2 * w[-1]
            inv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
            self._solve = lambda rhs: V @ (inv[:, None] * (V.T @ rhs))
        self.xtx_pinv = np.linalg.pinv(stats.xtx, rcond=1e-10)
        self.centre = centre
        self.affine_coefficients = basis.affine_coefficients

    def solve(self, ptp: np.ndarray, xtp: np.ndarray, n: int) -> np.ndarray:
        """Coefficients (n, a, 3) of a group from ``Phi^T P`` (a, 3n) and ``X^T P`` (4, 3n), ``X`` the
        centred reference with a column of ones."""
        Aff = (self.xtx_pinv @ xtp).reshape(4, n, 3)
        W_aff = np.stack([self.affine_coefficients(Aff[:3, f].T, Aff[3, f] - self.centre @ Aff[:3, f])
                          for f in range(n)])  # (n, a, 3)
        a = W_aff.shape[1]
        rhs = ptp - self.gram @ np.transpose(W_aff, (1, 0, 2)).reshape(a, 3 * n)
        dW = self.scale[:, None] * self._solve(self.scale[:, None] * rhs)
        return W_aff + np.transpose(dW.reshape(a, n, 3), (1, 0, 2))


def _remainder(source: FrameSource, rows: _BasisRows, W_flat: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """What the harmonic map of the quantized coefficients leaves at points ``lo:hi`` of every frame,
    (F, hi - lo, 3); ``W_flat`` is the coefficients as (a, 3F)."""
    F = source.n_frames
    harmonic = (rows.rows(lo, hi) @ W_flat).reshape(hi - lo, F, 3).transpose(1, 0, 2)
    return source.points(lo, hi) - harmonic


def _model_rank(source: FrameSource, rows: _BasisRows, W_flat: np.ndarray, G: int, step: float, bcc: bool,
                max_rank: int, neighbours, share: float) -> int:
    """The shape-space rank of smallest estimated size on a sample of points and groups
    (:class:`vhma.encoder.search.ResidualSample`), 0 where no model pays. The components are fitted
    to every frame at the sampled points where those fit ``share`` bytes, else to the sampled groups."""
    F, m = source.n_frames, source.n_points
    sample = ResidualSample(F, m, G)
    idx = sample.points
    runs = np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1)  # contiguous blocks of points
    if 4 * 24 * F * idx.size + 8 * F * F <= share:
        E_fit = np.concatenate([_remainder(source, rows, W_flat, int(r[0]), int(r[-1]) + 1) for r in runs], axis=1)
        E_s, at = E_fit[sample.frames], sample.frames
    else:  # a long sequence: the sampled groups alone, read group by group
        Phi_p = np.concatenate([rows.rows(int(r[0]), int(r[-1]) + 1) for r in runs], axis=0)
        parts = []
        for offset, n in zip(np.cumsum([0, *sample.lengths[:-1]]), sample.lengths, strict=True):
            f0 = int(sample.frames[offset])  # the group's first frame
            H = (Phi_p @ W_flat[:, 3 * f0:3 * (f0 + n)]).reshape(idx.size, n, 3).transpose(1, 0, 2)
            parts.append(source.block(f0, f0 + n)[:, idx] - H)
        E_fit = E_s = np.concatenate(parts, axis=0)
        at = np.arange(E_s.shape[0])
    nb = sample.neighbours(neighbours)
    best_size, best_rank, worse = sample.bytes(E_s, step, bcc), 0, 0
    fitter = GramResidualModelFitter(E_fit, SHAPE_SPACE, max_rank)
    for rank in modelled_ranks(min(max_rank, fitter.s.size)):
        model = fitter.fit(rank, SHAPE_STEP_FRACTIONS[0] * step)
        if model.rank == 0:
            continue
        mean, comps = model.parts()
        positions = (model.weights[at].astype(np.float64) @ comps.reshape(model.rank, -1)).reshape(
            len(at), -1, 3) + mean
        size = estimate_model_bytes(model, nb, sample.point_scale) + sample.bytes(E_s - positions, step, bcc)
        if size < best_size:
            best_size, best_rank, worse = size, rank, 0
        elif best_rank:
            worse += 1
            if worse >= 2:
                break
    return best_rank


#: extra columns of the randomized range finder, and its power iterations
_OVERSAMPLING, _POWER_ITERATIONS = 10, 1


def _frame_components(source: FrameSource, rows: _BasisRows, W_flat: np.ndarray, k: int,
                      ranges: list, gram_fits: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mu (3m), U (F, k), s (k))``: the per-point mean of the remainder over the frames and its
    leading left singular vectors and values, from the frames' Gram matrix (one pass over point
    chunks) where it fits, else by a randomized range finder (``k + _OVERSAMPLING`` columns, one
    pass per power iteration and two more), never more than O(F k) besides a chunk."""
    import scipy.linalg

    F, m = source.n_frames, source.n_points
    mu = np.empty(3 * m)
    if gram_fits:
        gram = np.zeros((F, F))
        for lo, hi in ranges:
            X = _remainder(source, rows, W_flat, lo, hi).reshape(F, -1)
            mu[3 * lo:3 * hi] = X.mean(axis=0)
            X -= mu[3 * lo:3 * hi]
            gram += X @ X.T
            del X
        k = max(1, min(k, F))
        evals, U = scipy.linalg.eigh(gram, subset_by_index=(F - k, F - 1))
    else:
        width = min(F, k + _OVERSAMPLING)
        rng = np.random.default_rng(0)  # the same bytes every run
        Y = np.zeros((F, width))
        for lo, hi in ranges:
            X = _remainder(source, rows, W_flat, lo, hi).reshape(F, -1)
            mu[3 * lo:3 * hi] = X.mean(axis=0)
            X -= mu[3 * lo:3 * hi]
            Y += X @ rng.standard_normal((X.shape[1], width))
            del X
        for _ in range(_POWER_ITERATIONS):
            Q = np.linalg.qr(Y)[0]
            Y = np.zeros_like(Q)
            for lo, hi in ranges:
                X = _remainder(source, rows, W_flat, lo, hi).reshape(F, -1) - mu[3 * lo:3 * hi]
                Y += X @ (X.T @ Q)
                del X
        Q = np.linalg.qr(Y)[0]
        small = np.zeros((Q.shape[1], Q.shape[1]))
        for lo, hi in ranges:
            B = Q.T @ (_remainder(source, rows, W_flat, lo, hi).reshape(F, -1) - mu[3 * lo:3 * hi])
            small += B @ B.T
            del B
        evals, V = np.linalg.eigh(small)
        evals, U = evals[-k:], Q @ V[:, -k:]
    order = np.argsort(evals)[::-1]
    return mu, U[:, order], np.sqrt(np.maximum(evals[order], 0.0))


def _fit_model(source: FrameSource, rows: _BasisRows, W_flat: np.ndarray, rank: int, step: float,
               chunk: int, gram_fits: bool) -> ResidualModel | None:
    """The shape-space residual model of ``rank`` fitted to every point, as
    :class:`vhma.encoder.quantize.ResidualModelFitter` fits it, over point chunks: the frames'
    components (:func:`_frame_components`), then the rounded basis chunk by chunk with the normal
    equations of the weights (rank x rank and rank x F) accumulated."""
    import scipy.linalg

    F, m = source.n_frames, source.n_points
    ranges = [(lo, min(m, lo + chunk)) for lo in range(0, m, chunk)]
    mu, U, s = _frame_components(source, rows, W_flat, rank, ranges, gram_fits)
    keep = s > 1e-12 * max(float(s[0]) if s.size else 0.0, 1e-300)
    s, U = s[keep], U[:, keep]
    r = s.size
    if r == 0:
        return None
    scale = np.abs(U * s).max(axis=0)  # shape space: rows scaled to weights within [-1, 1]
    scale[scale == 0] = 1.0
    qmu = np.round(mu / step)
    qB = np.empty((r, 3 * m), dtype=np.int64)
    AtB = np.zeros((r, F))
    for lo, hi in ranges:
        X = _remainder(source, rows, W_flat, lo, hi).reshape(F, -1)
        Vt = (U.T @ (X - mu[3 * lo:3 * hi])) / s[:, None]
        qB[:, 3 * lo:3 * hi] = np.round(Vt * scale[:, None] / step)
        AtB += step * (qB[:, 3 * lo:3 * hi] @ (X - qmu[3 * lo:3 * hi] * step).T)
        del X, Vt
    nonzero = np.abs(qB).max(axis=1) > 0
    qB, AtB = qB[nonzero], AtB[nonzero]
    r = qB.shape[0]
    if r == 0:
        return None
    Bf = qB.astype(np.float64)
    AtA = step * step * (Bf @ Bf.T)
    del Bf
    try:
        w = scipy.linalg.solve(AtA, AtB, assume_a="pos")
    except (np.linalg.LinAlgError, ValueError):
        w = np.linalg.lstsq(AtA, AtB, rcond=None)[0]
    top = max(1.0, float(np.abs(qB).max(initial=1)))
    exponents = np.full(r, min(64, int(math.ceil(math.log2(top))) + 1), dtype=np.int64)
    tau = np.ldexp(1.0, -exponents)
    weights = np.round(w.T / tau).astype(np.int64)
    return ResidualModel(float(step), exponents, qmu.reshape(m, 3).astype(np.int64), qB.reshape(r, m, 3), weights,
                         SHAPE_SPACE)


def _residual_model(source: FrameSource, rows: _BasisRows, W_hat: np.ndarray, options: EncodeOptions,
                    plan: BoundedPlan, step: float, bcc: bool, neighbours, level: int):
    """``(residual model, RBAS payload)`` of the remainder in shape space, or ``(None, None)`` where
    none pays, none fits the budget or the points were reordered (point chunks must be contiguous)."""
    F, m = source.n_frames, source.n_points
    choice = options.residual_model_choice
    if choice is False or F < 4:
        return None, None
    free = plan.free
    # the frames' Gram matrix and its eigendecomposition where they fit, else a randomized range finder
    gram_fits = 8 * 4 * F * F <= _MODEL_SHARE * free
    max_rank = int(min(F - 1, options.policy.max_residual_model_rank, _MODEL_SHARE * free // (_MODEL_COPIES * 24 * m)))
    if max_rank < 1:
        return None, None
    a = W_hat.shape[1]
    W_flat = np.ascontiguousarray(W_hat.transpose(1, 0, 2)).reshape(a, 3 * F)
    per_point = 8 * (2 * 3 * F + a)
    chunk = int(max(64, min(m, _CHUNK_SHARE * free // per_point)))
    if choice is True:
        rank = _model_rank(source, rows, W_flat, plan.frames_per_group, step, bcc, max_rank, neighbours,
                           _MODEL_SHARE * free)
    else:
        rank = min(int(choice), max_rank)
    if rank < 1:
        return None, None
    model = _fit_model(source, rows, W_flat, rank, SHAPE_STEP_FRACTIONS[0] * step, chunk, gram_fits)
    if model is None:
        return None, None
    model.prediction = int(neighbours is not None)
    model.context = int(max(m, F) <= MAX_ROWS)
    try:
        packed = model.pack(level, neighbours)
    except ValueError:  # rows too cheap for a context block's row bound: integer blocks
        model.context = 0
        packed = model.pack(level, neighbours)
    if not model.within_bounds(len(packed)):
        return None, None
    try:  # the decoder must read back exactly this model
        back = ResidualModel.unpack(packed, m, F, neighbours)
    except CorruptDataError as exc:
        raise RuntimeError(f"internal error: the residual model was coded unreadably ({exc})") from None
    if not all(np.array_equal(getattr(back, k), getattr(model, k)) for k in ("mean", "basis", "weights")):
        raise RuntimeError("internal error: the residual model does not decode to what was coded")
    return model, packed


def encode_bounded(source: FrameSource, path: str | PathLike | None, cage, options: EncodeOptions,
                   provenance: dict | None, t_start: float) -> tuple[EncodeReport, bytes]:
    """Encode ``source`` within the options' memory budget; the report and the file's bytes, written
    atomically to ``path`` unless it is None.

    Parameters
    ----------
    source : FrameSource
        The animation (closed here).
    path : str, path-like or None
        The output file.
    cage : Cage, path, (vertices, faces) or None
        As for :func:`vhma.encode`.
    options : EncodeOptions
        As for :func:`vhma.encode`; the search is the direct coefficient model at the first
        coefficient step of the effort level, with a shape-space residual model where it pays.
    provenance : dict, optional
        Stored in the ancillary ``prov`` chunk.
    t_start : float
        ``time.perf_counter()`` when the encoding began (for the report).

    Returns
    -------
    (EncodeReport, bytes)
    """
    try:
        return _encode_bounded(source, path, cage, options, provenance, t_start)
    finally:
        source.close()


def _encode_bounded(source: FrameSource, path, cage, options: EncodeOptions, provenance, t_start: float):
    timings: dict = {}
    budget = memory_budget(options)
    F, m = source.n_frames, source.n_points
    template = source.template
    level = options.zstd_level
    bcc = options.residual_lattice == "bcc"
    held = _rss_now() + 8 * 24 * m  # the process now, and the reference, connectivity and maps it keeps
    # a first plan for the scan (the cage's size is not known yet)
    scan_plan = BoundedPlan(budget, m, F, 0, 0, options.frames_per_group, held)

    t = time.perf_counter()
    _check_shape(template)
    low, high = _scan(source, scan_plan.read_frames)
    diagonal = float(np.linalg.norm(high - low))
    if not diagonal >= 1 / MAX_MAGNITUDE:
        raise InvalidInputError("the sequence has zero extent (all points coincide)")
    centre = 0.5 * (low + high)
    t = _timed(timings, "input", t)

    bound = parse_error_bound(options.max_error, diagonal) if options.residuals else None
    refs_payload, reference, conn, ref_stats, template, point_order, _ = coded_reference(
        template, options, bound, timings, t)
    ref_centre = reference.mean(axis=0)

    def from_the_cage(opts: EncodeOptions):
        """The stages from the cage on: what a smaller cage makes again (the scan and the reference stay)."""
        cage_obj, t_cage = cage_for(template, reference, cage, opts, bound, diagonal, timings, time.perf_counter())
        plan = BoundedPlan(budget, m, F, cage_obj.n_functions, cage_obj.n_vertices + cage_obj.n_faces,
                           opts.frames_per_group, held)
        cage_obj, basis, cage_chunk, rows, stats = _cage_and_basis(cage_obj, reference, ref_centre, opts, plan)
        try:
            _timed(timings, "basis", t_cage)
            return _code(source, path, opts, provenance, t_start, timings, plan, template, point_order, reference,
                         refs_payload, ref_stats, conn, cage_obj, basis, cage_chunk, rows, stats, ref_centre,
                         bound, diagonal, centre, level, bcc)
        finally:
            rows.close()

    # a generated cage whose basis work the file's payload does not justify to a decoder: made again
    # smaller
    return with_smaller_cages(from_the_cage, options, cage, stacklevel=6)


def _code(source, path, options, provenance, t_start, timings, plan, template, point_order, reference,
          refs_payload, ref_stats, conn, cage_obj, basis, cage_chunk, rows, stats, ref_centre, bound, diagonal,
          centre, level, bcc):
    """Analysis, quantization, streams and container (see the module docstring, steps 4-6)."""
    F, m = source.n_frames, source.n_points
    a = cage_obj.n_functions
    G = plan.frames_per_group
    policy = options.policy
    perm = point_order
    group_level = options.group_zstd_level(3 * F * m)  # the frame groups' (``level``: the models')

    def frames_of(f0: int, f1: int) -> np.ndarray:
        P = source.block(f0, f1)
        return P[:, perm] if perm is not None else P

    # analysis: the normal equations, group by group
    t = time.perf_counter()
    analysis = _Analysis(stats, basis, ref_centre, options.regularization)
    W = np.empty((F, a, 3))
    for f0 in range(0, F, G):
        f1 = min(F, f0 + G)
        n = f1 - f0
        P = frames_of(f0, f1)
        ptp, xtp = np.zeros((a, 3 * n)), np.zeros((4, 3 * n))
        for lo, hi in rows.ranges():
            block = np.ascontiguousarray(P[:, lo:hi].transpose(1, 0, 2)).reshape(hi - lo, 3 * n)
            ptp += rows.rows(lo, hi).T @ block
            X = np.hstack([reference[lo:hi] - ref_centre, np.ones((hi - lo, 1))])
            xtp += X.T @ block
        del P
        W[f0:f1] = analysis.solve(ptp, xtp, n)
    t = _timed(timings, "analysis", t)

    # coefficients: the direct model at the first step of the effort level, error feedback per group
    exponents = exponents_of_peaks(stats.peaks)
    if options.coefficient_step is not None:
        base_step = options.coefficient_step
    elif bound is not None:
        base_step = policy.step_ratios[0] * bound
    else:
        base_step = _COEFFICIENT_STEP_NO_RESIDUALS * diagonal
    if not (math.isfinite(base_step) and base_step > 0):
        raise InvalidInputError(f"coefficient step must be positive, got {base_step}")
    steps = coefficient_steps(base_step, exponents)[:, None]
    W_id = basis.affine_coefficients(np.eye(3), np.zeros(3))
    feedback = ErrorFeedback(stats.gram * (steps @ steps.T))
    ints = np.empty((F, a, 3), dtype=np.int64)
    for f0 in range(0, F, G):
        Z = (W[f0:f0 + G] - W_id) / steps
        if np.abs(Z).max(initial=0) >= 2**52:
            raise InvalidInputError("coefficients too large for the chosen step (coordinates far beyond the cage?)")
        n = Z.shape[0]
        flat = feedback.quantize(Z.transpose(1, 0, 2).reshape(a, -1), _FEEDBACK_BLOCK)
        ints[f0:f0 + n] = flat.reshape(a, n, 3).transpose(1, 0, 2)
    W_hat = W_id + ints * steps
    t = _timed(timings, "quantize", t)

    # the residual model (shape space), fitted to what the harmonic map leaves, where it pays
    residual_model = rbas = None
    if bound is not None and perm is None:
        neighbours = earlier_neighbours(m, template.faces, template.tets)
        residual_model, rbas = _residual_model(source, rows, W_hat, options, plan, _residual_step(bound, 0.0, bcc),
                                               bcc, neighbours, level)
        t = _timed(timings, "residual model", t)

    # the precision margin from each function's peak (an upper bound of the in-memory encoder's)
    residual_step = margin = 0.0
    if bound is not None:
        scale = 0.0
        for f0 in range(0, F, 64):
            Wc = W_hat[f0:f0 + 64].copy()
            Wc[:, :cage_obj.n_vertices] -= centre
            scale = max(scale, float((stats.peaks @ np.abs(Wc).transpose(1, 0, 2).reshape(a, -1)).max()))
        margin = (BASIS_RELATIVE_TOLERANCE * scale + 1e-12 * diagonal
                  + 64 * np.finfo(float).eps * float(np.abs(centre).max()))
        if residual_model is not None:
            margin += 256 * np.finfo(float).eps * residual_model.scale()
        if margin >= 0.5 * bound:
            raise InvalidInputError(f"error bound {bound:g} is too small for float64 at this scale (margin {margin:g})")
        residual_step = _residual_step(bound, margin, bcc)
    recon = Reconstructor(rows.matrix(), W_id, steps, None, residual_model, residual_step, bcc)

    # streams, group by group: the decoder's positions, lattice residuals, the bound on every point
    payloads = []
    max_err = sq_err = 0.0
    for g, f0 in enumerate(range(0, F, G)):
        f1 = min(F, f0 + G)
        coef_block = encode_ints(np.diff(ints[f0:f1], axis=0, prepend=0), group_level, trial_level=level)
        out = recon.modelled(ints[f0:f1], f0)
        P = frames_of(f0, f1)
        if bound is not None:
            r = np.empty(P.shape, dtype=np.int64)
            for k in range(f1 - f0):  # frame by frame keeps the lattice's float temporaries small
                r[k] = _lattice_ints(P[k] - out[k], residual_step, bcc)
            recon.add_residuals(out, r)
        for k in range(f1 - f0):
            err = np.linalg.norm(out[k] - P[k], axis=1)
            max_err = max(max_err, float(err.max()))
            sq_err += float((err**2).sum())
        del out, P
        if bound is not None:
            res_mode, block = _residual_block(r, group_level, policy.effort <= 6, level,
                                              r.size <= _RANGE_CODED_MAX_VALUES)
            del r
            payloads.append(pack_fgrp_prefix(g, res_mode, COEFFICIENTS_DIRECT) + coef_block + block)
        else:
            payloads.append(pack_fgrp_prefix(g, RESIDUALS_NONE, COEFFICIENTS_DIRECT) + coef_block)
    if bound is not None and max_err > bound - 0.5 * margin:
        raise RuntimeError(f"internal error: closed-loop error {max_err:g} exceeds the bound {bound:g}")
    t = _timed(timings, "streams", t)

    # container
    jac_error = _jacobian_error(basis, reference, W, W_hat)
    flags = header_flags(bound is not None, bcc, options.external_reference, options.progressive)
    header = Header(F, m, G, len(payloads), cage_obj.n_vertices, cage_obj.n_faces, template.fps,
                    bound or 0.0, residual_step, base_step, diagonal, flags)
    meta = {
        "encoder": f"vhma {__version__}",
        "backend": basis.backend,
        "jacobian_error": diagnostic(jac_error),
        "condition_number": None,
        "reference_coding": {k: ref_stats[k] for k in ("method", "bits") if k in ref_stats},
        "coefficient_model": "direct",
        "detail_rank": residual_model.rank if residual_model is not None else -1,
        "memory_bounded": {"budget": plan.budget, "basis_held": plan.hold_basis, "point_chunk": plan.chunk},
        "metadata": {k: Path(v).name if k.endswith("source") and isinstance(v, str) else v  # no folders
                     for k, v in template.metadata.items() if isinstance(v, str | int | float)},
    }
    if options.effort != MAX_EFFORT:
        meta["effort"] = options.effort
    critical = {
        "HEAD": header.pack(), "REFS": refs_payload,
        "CONN": None if conn.empty() else encode_connectivity(conn),
        "CAGE": cage_chunk or pack_cage(cage_obj.vertices, cage_obj.faces), "QPAR": pack_qpar(exponents),
        "CBAS": None, "RBAS": rbas,
    }
    ancillary = [("meta", json.dumps(meta, sort_keys=True, allow_nan=False).encode())]
    if provenance is not None:
        ancillary.append(("prov", json.dumps(provenance, sort_keys=True, allow_nan=False).encode()))
    data, chunks = lay_out(critical, ancillary, payloads, G, F)
    del payloads
    check_decoder_work(header, critical_size(chunks), cage_obj.n_faces)
    chunk_bytes: dict = {}
    for kind, payload in chunks + [("IEND", b"")]:
        chunk_bytes[kind] = chunk_bytes.get(kind, 0) + len(payload) + 12
    chunk_bytes["header"] = 16
    del chunks
    t = _timed(timings, "container", t)
    if path is not None:
        with atomic_write(Path(path)) as fh:
            fh.write(data)
        timings["write"] = time.perf_counter() - t
    rms = math.sqrt(sq_err / (F * m))
    report = EncodeReport(
        path="" if path is None else str(Path(path)), bytes=len(data), chunk_bytes=chunk_bytes, n_frames=F,
        n_points=m, bpvf=8.0 * len(data) / (F * m), ratio_float32=(12.0 * F * m) / len(data), diagonal=diagonal,
        max_error_bound=bound, max_error=max_err, rms_error=rms, max_error_percent=100 * max_err / diagonal,
        rms_error_percent=100 * rms / diagonal, cage_faces=cage_obj.n_faces, basis_functions=a,
        condition_number=0.0, jacobian_error=jac_error, encode_seconds=time.perf_counter() - t_start,
        timings=dict(timings), reference=ref_stats, point_order=point_order, effort=options.effort)
    return report, data

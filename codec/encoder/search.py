"""The modelled search of effort levels 1-8: predict candidates' coded sizes, code only the best.

Coding a candidate in full (context-coding its residual model, zstd at level 19 on every frame
group) is what made the exhaustive search slow. Here a candidate's size is estimated from the
order-0 entropy of the integers it would code:

* the residual model's mean, basis and weights, as :meth:`ResidualModel.pack` transforms them (mesh
  prediction or temporal deltas), plus their exponents;
* the lattice residuals of a few frame groups spread over the sequence (absolute or temporal delta,
  the smaller), scaled to the whole sequence.

The residual model is fitted from one eigendecomposition of the smaller Gram matrix of the
remainder (shared by every rank and step), its weights refitted by the normal equations; ranks are
tried from small to large and the search stops two ranks past the best estimate.
"""

from __future__ import annotations

import copy
import functools
import math
import threading
import warnings

import numpy as np
import scipy.linalg

from vhma.encoder.options import EffortPolicy
from vhma.encoder.quantize import ResidualModelFitter, bcc_quantize
from vhma.format.geometric_prediction import predict_per_point
from vhma.format.integers import encode_ints, zigzag
from vhma.format.residual_model import SEARCH_RIDGE_EXPONENTS, SHAPE_SPACE, TRAJECTORY_SPACE, ResidualModel
from vhma.format.residuals import PointNeighbours

__all__ = ["entropy_bytes", "GramResidualModelFitter", "estimate_residual_bytes", "estimate_model_bytes",
           "search_residual_model_modelled", "modelled_ranks", "SEARCH_GROUPS", "ResidualSample", "ModelledFit",
           "basis_step", "RESIDUAL_MODEL_STEP_FRACTIONS", "SHAPE_STEP_FRACTIONS"]

#: frame groups whose residuals the estimate reads (evenly spread)
SEARCH_GROUPS = 4
#: most points the residual estimate reads per frame (evenly spread; the rest extrapolated)
SEARCH_POINTS = 4096
#: ranks tried, smallest first
MODELLED_RANKS = (2, 4, 8, 16, 24, 32, 48, 64, 96, 128, 192)
#: basis steps of the residual model tried in trajectory space, as fractions of the lattice cell over
#: sqrt(rank) (balanced components), and in shape space, as fractions of the cell (the exhaustive
#: search of :mod:`vhma.encoder.pipeline` tries the same)
RESIDUAL_MODEL_STEP_FRACTIONS = (0.5, 0.25, 1.0, 2.0, 0.35, 0.7, 1.4)
SHAPE_STEP_FRACTIONS = (0.25, 0.125, 0.5, 1.0)
#: zstd level at which the finalists of a search are coded (on the sampled points and groups)
CODED_LEVEL = 3
#: bytes an integer block or context block costs besides its entropy (headers, tables)
_BLOCK_OVERHEAD = 24


def modelled_ranks(max_rank: int) -> list[int]:
    """The ranks a modelled search tries below ``max_rank``, smallest first: :data:`MODELLED_RANKS`,
    and ``max_rank`` itself where the list steps over it (a complete basis of few frames' trajectories
    can be the best model)."""
    ranks = [rank for rank in MODELLED_RANKS if rank < max_rank]
    return ranks + [max_rank] if max_rank >= 1 else ranks


def _scan_ranks(ranks, cost, base: float) -> tuple:
    """The best ``(size, rank, fraction)`` of ``cost`` over ``ranks`` in order (``(base, 0, 0.0)``
    where none is below ``base``), stopping once two ranks after the best so far are worse."""
    lead, worse = (base, 0, 0.0), 0
    for rank in ranks:
        got = cost(rank)
        if got[0] < lead[0]:
            lead, worse = got, 0
        elif lead[1]:
            worse += 1
            if worse >= 2:
                break
    return lead


def basis_step(step: float, space: int, rank: int) -> float:
    """The residual model's base basis step for lattice step ``step``: in trajectory space the balanced
    components each add their rounding error, so ``step / sqrt(rank)``; in shape space ``step``."""
    return step / math.sqrt(rank) if space == TRAJECTORY_SPACE else step


def entropy_bytes(values: np.ndarray) -> float:
    """Order-0 entropy of an integer array, in bytes (what an ideal order-0 coder would need)."""
    v = np.asarray(values, dtype=np.int64).reshape(-1)
    n = v.size
    if n == 0:
        return 0.0
    u = zigzag(v)
    if int(u.max()) < 4096:  # every value counted (the usual case: no mask to apply)
        n_big = 0
        counts = np.bincount(u.view(np.int64), minlength=1)
    else:
        small = u < 4096
        counts = np.bincount(u[small].astype(np.int64), minlength=1)
        n_big = n - int(small.sum())
    counts = counts[counts > 0]
    p = counts / n
    bits = float(-(counts * np.log2(p)).sum())
    if n_big:  # escape: as if each large value cost its bit length plus its rarity
        big = u[~small]
        bits += float(np.log2(big.astype(np.float64) + 1.0).sum()) + n_big * (1.0 + math.log2(n / n_big))
    return bits / 8.0 + _BLOCK_OVERHEAD


def _lattice(R: np.ndarray, step: float, bcc: bool) -> np.ndarray:
    return bcc_quantize(R, step) if bcc else np.round(R / step).astype(np.int64)


def residual_block_bytes(r: np.ndarray) -> float:
    """Estimated bytes of one group's lattice integers (n, m, 3): absolute or delta, the smaller."""
    absolute = entropy_bytes(r)
    if r.shape[0] < 2:
        return absolute
    return min(absolute, entropy_bytes(np.diff(r, axis=0, prepend=0)))


#: contiguous blocks of points the estimates read (contiguous: most mesh neighbours stay inside)
SEARCH_BLOCKS = 4


class ResidualSample:
    """Frames and points the estimates read: a few groups, and at most ``max_points`` points in
    ``blocks`` contiguous blocks spread over the point order (the search's cost then stops growing
    with the number of points; more, smaller blocks cover more of the shape)."""

    def __init__(self, F: int, m: int, G: int, max_points: int = SEARCH_POINTS, blocks: int = SEARCH_BLOCKS,
                 groups: int = SEARCH_GROUPS) -> None:
        starts = list(range(0, F, G))
        groups = max(2, groups)  # (the first and the last group at least)
        if len(starts) > groups:
            starts = [starts[round(i * (len(starts) - 1) / (groups - 1))] for i in range(groups)]
        self.lengths = [min(G, F - f0) for f0 in starts]
        self.frames = np.concatenate([np.arange(f0, f0 + n) for f0, n in zip(starts, self.lengths, strict=True)])
        if m <= max_points:
            self.points = np.arange(m)
        else:
            size = max(1, max_points // blocks)
            firsts = np.linspace(0, m - size, blocks).round().astype(np.int64)
            self.points = np.unique(np.concatenate([np.arange(f, f + size) for f in firsts]))
        self.point_scale = m / self.points.size
        self.scale = (F / len(self.frames)) * self.point_scale

    def neighbours(self, neighbours):
        """The earlier-neighbour structure restricted to the sampled points (renumbered), or None; it
        carries the sampled points' positions and geometric-fit lists where ``neighbours`` does."""
        if neighbours is None or self.points.size == neighbours[0].size - 1:
            return neighbours
        positions = getattr(neighbours, "positions", None)
        fit = getattr(neighbours, "fit", None) if positions is not None else None
        return PointNeighbours(*self._restricted(neighbours),
                               None if positions is None else np.ascontiguousarray(positions[self.points]),
                               fit=None if fit is None else self._restricted(fit))

    def _restricted(self, lists) -> tuple[np.ndarray, np.ndarray]:
        """``(ptr, idx)`` lists of every point restricted to the sampled points, renumbered."""
        ptr, idx = lists
        new = np.full(ptr.size - 1, -1, dtype=np.int64)
        new[self.points] = np.arange(self.points.size)
        counts = np.diff(ptr)[self.points]
        owner = np.repeat(np.arange(self.points.size), counts)
        nb = new[np.concatenate([idx[ptr[i]:ptr[i + 1]] for i in self.points]) if counts.sum() else idx[:0]]
        keep = nb >= 0
        ptr_new = np.concatenate([[0], np.cumsum(np.bincount(owner[keep], minlength=self.points.size))])
        return ptr_new.astype(np.int64), nb[keep]

    def bytes(self, R_sampled: np.ndarray, step: float, bcc: bool, coded: bool = False) -> float:
        """Estimated residual bytes of the whole sequence from its sampled remainder (frames, points):
        from the entropy, or (``coded``) from coding the sampled groups at a fast zstd level."""
        r = _lattice(R_sampled, step, bcc)
        total, t0 = 0.0, 0
        for n in self.lengths:
            block = r[t0:t0 + n]
            if coded:
                sizes = [len(encode_ints(block, CODED_LEVEL))]
                if n > 1:
                    sizes.append(len(encode_ints(np.diff(block, axis=0, prepend=0), CODED_LEVEL)))
                total += min(sizes)
            else:
                total += residual_block_bytes(block)
            t0 += n
        return self.scale * total


def estimate_residual_bytes(R: np.ndarray, step: float, G: int, bcc: bool) -> float:
    """Estimated lattice-residual bytes of a remainder ``R`` (F, m, 3)."""
    sample = ResidualSample(R.shape[0], R.shape[1], G)
    return sample.bytes(R[sample.frames][:, sample.points], step, bcc)


def estimate_model_bytes(model: ResidualModel, neighbours, point_scale: float = 1.0) -> float:
    """Estimated ``RBAS`` payload bytes: the entropy of what :meth:`ResidualModel.pack` codes.

    ``point_scale`` extrapolates the per-point values of a model fitted to a sample of the points.
    """
    prediction = neighbours is not None
    positions = getattr(neighbours, "positions", None)

    def predict(values: np.ndarray) -> np.ndarray:
        # the geometric prediction at the search's ridge where it applies, as the coding mostly picks it
        geometry = SEARCH_RIDGE_EXPONENTS[0] if positions is not None else 0
        try:
            return predict_per_point(values, neighbours, geometry)
        except ValueError:  # out of a decoder's range: the mean prediction, as the coding then keeps
            return predict_per_point(values, neighbours, 0)

    if model.space == SHAPE_SPACE:
        mean, basis = model.mean, model.basis
        weights = np.diff(model.weights, axis=0, prepend=0)
        if prediction:
            k, m, _ = basis.shape
            mean = predict(mean)
            basis = predict(basis.transpose(1, 0, 2).reshape(m, 3 * k))
        per_point = entropy_bytes(mean) + entropy_bytes(basis)
        other = entropy_bytes(weights)
    else:
        mean = np.diff(model.mean, axis=0, prepend=0)
        basis, weights = np.diff(model.basis, axis=1, prepend=0), model.weights
        if prediction:
            weights = predict(weights)
        per_point = entropy_bytes(weights)
        other = entropy_bytes(mean) + entropy_bytes(basis)
    return 14 + model.rank + point_scale * per_point + other


def _packed_bytes(model: ResidualModel, neighbours) -> int:
    """Bytes of the model context-coded (without mesh prediction, and with it: geometric where the
    neighbours carry positions, else the mean; the smaller) at a fast level.

    A coding the context block refuses (rows too cheap for its row bound: a large, smooth model) is
    sized as integer blocks instead, as the encoder then codes it; one whose geometric prediction is
    out of a decoder's range is left out.
    """
    options = [(0, 0)]
    if neighbours is not None:  # the geometric prediction in place of the mean one where it applies
        geometric = getattr(neighbours, "positions", None) is not None
        options += [(1, g) for g in SEARCH_RIDGE_EXPONENTS] if geometric else [(1, 0)]
    sizes = []
    for model.prediction, model.geometry in options:
        for model.context in (1, 0):
            try:
                sizes.append(len(model.pack(CODED_LEVEL, neighbours)))
            except ValueError:
                continue
            break
    return min(sizes)


def _sampled_positions(model: ResidualModel, frames: np.ndarray) -> np.ndarray:
    """The model's detail at the given frames (all of its points), (n, p, 3), by one small product."""
    mean, comps = model.parts()
    r = model.rank
    if model.space == SHAPE_SPACE:
        out = (model.weights[frames].astype(np.float64) @ comps.reshape(r, -1)).reshape(len(frames), -1, 3)
        return out + mean
    c = comps[:, frames].reshape(r, -1)
    out = (model.weights.astype(np.float64) @ c).reshape(model.weights.shape[0], -1, 3)
    return out.transpose(1, 0, 2) + mean[frames, None, :]


class GramResidualModelFitter(ResidualModelFitter):
    """:class:`ResidualModelFitter` from the eigendecomposition of the smaller Gram matrix, truncated.

    One factorisation serves every rank and step; the weights are refitted by the normal equations of
    the rounded basis (rank x rank) instead of a least-squares solve over all values.
    """

    def __init__(self, E: np.ndarray, space: int = SHAPE_SPACE, max_rank: int = 192):
        X = self._samples(E, space) - self.mu
        S, D = X.shape
        k = max(1, min(max_rank, S, D))
        small = X @ X.T if S <= D else X.T @ X
        n = small.shape[0]
        evals, evecs = scipy.linalg.eigh(small, subset_by_index=(max(0, n - k), n - 1))
        order = np.argsort(evals)[::-1]
        evals, evecs = np.maximum(evals[order], 0.0), evecs[:, order]
        s = np.sqrt(evals)
        keep = s > 1e-12 * max(float(s[0]) if s.size else 0.0, 1e-300)
        s, evecs = s[keep], evecs[:, keep]
        if S <= D:
            U = evecs
            Vt = (U.T @ X) / s[:, None]
        else:
            Vt = evecs.T
            U = (X @ evecs) / s[None, :]
        self.U, self.s, self.Vt = U, s, Vt

    def extended(self, E: np.ndarray) -> GramResidualModelFitter:
        """This factorisation applied to every point of ``E`` (F, m, 3), the remainder whose sampled
        points it was made from: in trajectory space the same components, with every point's weights
        fitted by :meth:`fit`; in shape space the same per-frame weights, with every point's components
        and mean (no second eigendecomposition)."""
        other = copy.copy(self)
        F, m, _ = E.shape
        other.shape = E.shape
        if self.space == SHAPE_SPACE:
            other.flat = E.reshape(F, -1)
            other.mu = other.flat.mean(axis=0)
            other.Vt = (self.U.T @ (other.flat - other.mu)) / self.s[:, None]
        else:
            other.flat = E.transpose(1, 0, 2).reshape(m, -1)
        return other

    @staticmethod
    def _solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
        AtA = A.T @ A
        AtB = A.T @ B
        with warnings.catch_warnings():
            warnings.simplefilter("error", scipy.linalg.LinAlgWarning)
            try:
                return scipy.linalg.solve(AtA, AtB, assume_a="pos")
            except (np.linalg.LinAlgError, ValueError, scipy.linalg.LinAlgWarning):
                return np.linalg.lstsq(A, B, rcond=None)[0]  # ill-conditioned: the plain solve


class ModelledFit:
    """A residual model a modelled search chose: ``fit()`` fits it to every point of the remainder.

    ``space``, ``rank`` and ``fraction`` (of the basis step) name it, so a later search of a similar
    remainder can start from it (``hints``).
    """

    def __init__(self, E: np.ndarray, fitter: GramResidualModelFitter, sampled_all: bool, space: int, rank: int,
                 fraction: float, step: float, estimate: float = math.nan, model_part: float = math.nan) -> None:
        self._E, self._fitter, self._sampled_all = E, fitter, sampled_all
        self.space, self.rank, self.fraction, self._step = space, rank, fraction, step
        #: the search's estimate of the model's and the residuals' bytes, and the model's part of it
        #: (extrapolated from the sampled points; NaN where not made)
        self.estimate, self.model_part = estimate, model_part
        # the model fitted ahead of the call (:meth:`prefit`), until the first call takes it
        self._lock = threading.Lock()
        self._ahead: ResidualModel | None = None
        self._called = False

    def refined_estimate(self, neighbours=None) -> float:
        """:attr:`estimate` with the model's part measured on every point: the sample's factorisation
        extended to all of them (:meth:`GramResidualModelFitter.extended`) and context-coded at
        :data:`CODED_LEVEL`, as the search coded it on the sample (unchanged where the sample is every
        point or the part was not made)."""
        if self._sampled_all or not math.isfinite(self.model_part):
            return self.estimate
        step = self.fraction * basis_step(self._step, self.space, self.rank)
        model = self._fitter.extended(self._E).fit(self.rank, step)
        return self.estimate - self.model_part + _packed_bytes(model, neighbours)

    def prefit(self) -> None:
        """Fit the model ahead, on a thread with time to spare: the first call then returns it (a call
        while this runs waits for it; after a call this does nothing)."""
        with self._lock:
            if self._ahead is None and not self._called:
                self._ahead = self._fit()

    def __call__(self) -> ResidualModel:
        with self._lock:
            self._called = True
            model, self._ahead = self._ahead, None
        return model if model is not None else self._fit()

    def _fit(self) -> ResidualModel:
        full = self._fitter if self._sampled_all else GramResidualModelFitter(self._E, self.space, self.rank)
        return full.fit(self.rank, self.fraction * basis_step(self._step, self.space, self.rank))


def search_residual_model_modelled(E: np.ndarray, step: float, G: int, bcc: bool, policy: EffortPolicy,
                                   neighbours=None, hints=None) -> tuple[float, list]:
    """Estimated bytes of the best residual models of remainder ``E`` (F, m, 3).

    Models are fitted and sized on the sampled points; the chosen ones are refitted to every point
    on demand. Returns ``(estimate without a model, [(estimate, fit), ...] best first)`` where
    ``fit`` is a :class:`ModelledFit` (``fit()`` gives the :class:`ResidualModel`): at most one per
    space, only those estimated smaller than none.

    ``hints`` (:class:`ModelledFit` of a similar remainder: the same coefficient model at another
    step, or another coefficient model at this step) replaces the search of ranks and steps by the
    hinted models alone, in their spaces only; their estimates are made (and, with the policy's
    ``sampled_finalists``, coded on the sample) as in the full search.
    """
    F, m, _ = E.shape
    sample = ResidualSample(F, m, G, policy.search_points, policy.search_blocks, policy.search_groups)
    E_p = np.ascontiguousarray(E[:, sample.points])
    E_s = E_p[sample.frames]
    base = sample.bytes(E_s, step, bcc)
    if F < 4:
        return base, []
    nb = sample.neighbours(neighbours)
    found: list = []
    coded_bases: dict = {}
    # (rank, fraction) -> the model's part of a finalist's size, as coded on the sample (sampled finalists)
    model_parts: dict = {}
    hinted = None if hints is None else {(h.space, h.rank, h.fraction) for h in hints}
    for space in (SHAPE_SPACE, TRAJECTORY_SPACE):
        if hinted is not None and not any(h[0] == space for h in hinted):
            continue
        top = policy.max_residual_model_rank if hinted is None else max(h[1] for h in hinted if h[0] == space)
        fitter = GramResidualModelFitter(E_p, space, top)
        max_rank = min(fitter.flat.shape[0] - 1, fitter.s.size, policy.max_residual_model_rank)
        cache: dict = {}

        def cost(rank: int, fraction: float, fitter=fitter, cache=cache, space=space):
            key = (rank, fraction)
            if key not in cache:
                model = fitter.fit(rank, fraction * basis_step(step, space, rank))
                if model.rank == 0:
                    cache[key] = (math.inf, rank, fraction)
                else:
                    residual_model = _sampled_positions(model, sample.frames)
                    size = (estimate_model_bytes(model, nb, sample.point_scale)
                            + sample.bytes(E_s - residual_model, step, bcc))
                    cache[key] = (size, rank, fraction)
            return cache[key]

        fractions = (RESIDUAL_MODEL_STEP_FRACTIONS if space == TRAJECTORY_SPACE else SHAPE_STEP_FRACTIONS)
        best = (base, 0, 0.0)
        if hinted is not None:  # a warm start: the hinted models alone
            for _, r_, f_ in sorted(h for h in hinted if h[0] == space):
                got = cost(min(r_, max_rank), f_)
                if got[0] < best[0]:
                    best = got
        else:
            ranks = modelled_ranks(max_rank)
            start = None  # the previous fraction's best rank: later fractions search around it
            for fraction in fractions[:policy.rank_search_fractions]:  # the rank at each of the first fractions
                at_fraction = functools.partial(cost, fraction=fraction)
                if start is None:  # every rank from the smallest: two worse ranks after the best stop
                    lead = _scan_ranks(ranks, at_fraction, base)
                else:  # down and up from the previous best, each way until two ranks are worse
                    at = ranks.index(start)
                    lead = min((_scan_ranks(way, at_fraction, base) for way in (ranks[at::-1], ranks[at:])),
                               key=lambda c: c[0])
                best = min(best, lead, key=lambda c: c[0])
                start = lead[1] or start
        if not best[1]:
            continue
        rank = best[1]
        for f in fractions[1:policy.step_fractions] if hinted is None else ():
            best = min(best, cost(rank, f), key=lambda c: c[0])
        if policy.step_fractions > 4 and hinted is None:
            for r in sorted({max(1, round(rank * 0.75)), min(max_rank, round(rank * 1.33))} - {rank}):
                best = min(best, cost(r, best[2]), key=lambda c: c[0])
        if policy.sampled_finalists:  # the finalists coded on the sample: the estimate only ranks them
            finalists = sorted((c for c in cache.values() if math.isfinite(c[0])), key=lambda c: c[0])
            coded = []
            for _, r_, f_ in finalists[:policy.sampled_finalists]:
                model = fitter.fit(r_, f_ * basis_step(step, space, r_))
                packed = _packed_bytes(model, nb)
                per_frame = estimate_model_bytes(model, nb, 0.0)
                model_parts[r_, f_] = max(packed - per_frame, 0.0) * sample.point_scale + per_frame
                size = model_parts[r_, f_] + sample.bytes(E_s - _sampled_positions(model, sample.frames), step,
                                                          bcc, coded=True)
                coded.append((size, r_, f_))
            coded_base = coded_bases.setdefault("base", sample.bytes(E_s, step, bcc, coded=True))
            best = min(coded, key=lambda c: c[0])
            if best[0] >= coded_base:
                continue
        size, rank, fraction = best
        found.append((size, ModelledFit(E, fitter, sample.points.size == m, space, rank, fraction, step, size,
                                        model_parts.get((rank, fraction), math.nan))))
    found.sort(key=lambda c: c[0])
    if policy.sampled_finalists:  # sizes on one scale: the coded one
        base = coded_bases.get("base", base) if found else sample.bytes(E_s, step, bcc, coded=True)
    return base, found

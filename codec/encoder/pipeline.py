"""The ``.vhma`` encoder.

Data flow: code the reference (its decoded form is what the basis is evaluated at) -> cage (given,
or generated) -> basis matrix ``Phi`` at the decoded reference -> least-squares coefficients per
frame -> coefficients quantized per basis function (integer deltas along time within a group) ->
residuals against exactly what the decoder reconstructs, quantized so that every point lies within
the error bound -> integer streams entropy-coded -> container, written atomically.
"""

from __future__ import annotations

import json
import math
import time
from contextlib import ExitStack
from dataclasses import dataclass
from dataclasses import fields as dataclass_fields
from os import PathLike
from pathlib import Path

import numpy as np

from vhma import __version__
from vhma.basis.harmonic import HarmonicBasis
from vhma.basis.projection import DEFAULT_REGULARIZATION, Projector
from vhma.cage.cage import Cage
from vhma.encoder.bounded import bounded_source, encode_bounded
from vhma.encoder.harmonic_weights import fit_harmonic_weights, motion_norm
from vhma.encoder.options import (
    DEFAULT_EFFORT,
    LATEST_FORMAT_VERSION,
    MAX_CLOSE_CANDIDATES,
    MAX_EFFORT,
    EncodeOptions,
)
from vhma.encoder.quantize import (
    ErrorFeedback,
    ResidualModelFitter,
    fit_low_rank,
    quantize_error_feedback,
)
from vhma.encoder.reference import draco_edgebreaker
from vhma.encoder.search import (
    RESIDUAL_MODEL_STEP_FRACTIONS,
    SHAPE_STEP_FRACTIONS,
    basis_step,
    estimate_residual_bytes,
    search_residual_model_modelled,
)
from vhma.encoder.stages import (  # noqa: F401  (names the encoder's callers import from here)
    BASIS_RELATIVE_TOLERANCE,
    CAGE_DRACO_BITS,
    CAGE_FACES_PER_POINT,
    DEFAULT_FRAMES_PER_GROUP,
    DEFAULT_MAX_ERROR,
    MAX_CAGE_FACES,
    MAX_REFERENCE_BITS,
    MIN_CAGE_FACES,
    MIN_REFERENCE_BITS,
    REFERENCE_STEP_PER_BOUND,
    BasisWorkRefused,
    EncodeReport,
    _check_magnitudes,
    _code_reference,
    _coefficient_exponents,
    _inside,
    _jacobian_error,
    _lattice_ints,
    _residual_block,
    _residual_step,
    _resolve_cage,
    _single_precision,
    cage_for,
    check_decoder_work,
    check_reference_inside,
    coded_reference,
    default_cage_faces,
    diagnostic,
    parse_error_bound,
    reference_bits_for,
    with_smaller_cages,
)
from vhma.encoder.stages import timed as _timed
from vhma.errors import CorruptDataError, InvalidInputError, UsageError
from vhma.format.cage_chunk import pack_cage, pack_cage_draco
from vhma.format.coefficients import LowRankModel, coefficient_steps, pack_qpar
from vhma.format.context import MAX_ROWS
from vhma.format.geometric_prediction import GEOMETRIC_MINOR
from vhma.format.groups import pack_fgrp_prefix
from vhma.format.head import (
    COEFFICIENTS_DIRECT,
    COEFFICIENTS_LOW_RANK,
    RESIDUALS_NONE,
    Header,
    header_flags,
)
from vhma.format.integers import encode_ints
from vhma.format.layout import lay_out
from vhma.format.limits import MAX_MAGNITUDE, critical_size
from vhma.format.reference import Connectivity, encode_connectivity
from vhma.format.residual_model import (
    HARMONIC_MINOR,
    RIDGE_EXPONENTS,
    SEARCH_RIDGE_EXPONENTS,
    SHAPE_SPACE,
    TRAJECTORY_SPACE,
    ResidualModel,
)
from vhma.format.residuals import earlier_neighbours
from vhma.geometry import bounding_box, bounding_box_diagonal
from vhma.io.atomic import atomic_write
from vhma.io.registry import load_sequence
from vhma.reconstruct import Reconstructor, harmonic_positions
from vhma.sequence import Sequence

__all__ = ["encode", "encode_bytes", "encode_coefficients", "EncodeReport", "parse_error_bound", "DEFAULT_MAX_ERROR"]

#: coefficient steps tried, as fractions of the error bound (with residuals); the smallest file wins.
#: (``vhma bench rd`` reports which one each sequence and bound chooses)
COEFFICIENT_STEP_RATIOS = (0.25, 0.5)
#: functions per run of the blocked error-feedback updates below the exhaustive level
_FEEDBACK_BLOCK = 128
#: coefficient step as a fraction of the bbox diagonal (without residuals)
COEFFICIENT_STEP_NO_RESIDUALS = 2e-5
#: frames from which the rest-pose candidate (no harmonic motion, all in the residual model) is tried
REST_MIN_FRAMES = 32
#: largest rank of the residual model the encoder tries
MAX_RESIDUAL_MODEL_RANK = 384
def _sequence_from(seq) -> Sequence:
    if isinstance(seq, Sequence):
        return seq
    if isinstance(seq, str | PathLike):

        return load_sequence(seq)
    return Sequence(seq)  # Sequence names the first frame whose shape differs


def _draco_cage(cage: Cage, reference: np.ndarray, backend: str | None):
    """``(cage, basis, CAGE payload, basis values at the reference)`` with the cage as a Draco mesh
    where that keeps it valid and every reference point inside (usually a fraction of the exact
    float32 vertices' bytes); None where it does not.

    The basis is evaluated on the decoded cage, so the error bound is unaffected.
    """

    for bits in CAGE_DRACO_BITS:
        coded = draco_edgebreaker(cage.vertices, cage.faces, bits)  # None where Draco merged or dropped any
        if coded is None:
            continue
        data, verts, faces = coded[:3]
        try:
            stored = Cage(verts, faces)
        except InvalidInputError:
            continue
        basis = HarmonicBasis(stored, backend=backend)
        Phi = basis.values(reference)
        if _inside(Phi, stored.n_vertices).all():
            return stored, basis, pack_cage_draco(stored.n_vertices, stored.n_faces, data), Phi
    return None




def _progress(total: int, desc: str):
    from vhma.progress import Progress

    return Progress(total, desc, unit="frame")


def encode(
    seq,
    path: str | PathLike,
    max_error=DEFAULT_MAX_ERROR,
    cage=None,
    *,
    cage_faces: int | None = None,
    residuals: bool = True,
    frames_per_group: int = DEFAULT_FRAMES_PER_GROUP,
    external_reference: bool = False,
    reference_bits: int | None = None,
    reference_coding: str = "auto",
    coefficient_step: float | None = None,
    regularization: float = DEFAULT_REGULARIZATION,
    coefficient_model: str = "auto",
    residual_lattice: str = "bcc",
    residual_model: str | int = "auto",
    vertex_order: str = "input",
    cage_coding: str = "auto",
    level: int = 19,
    effort: int = DEFAULT_EFFORT,
    provenance: dict | None = None,
    backend: str | None = None,
    memory: int | str | None = None,
    bounded: bool | None = None,
    progressive: bool = False,
    format_version: str = LATEST_FORMAT_VERSION,
) -> EncodeReport:
    """Encode an animation to a ``.vhma`` file with every decoded point within ``max_error``.

    Parameters
    ----------
    seq : Sequence, path, array (F, m, 3) or FrameSource
        The animation; its ``reference`` is the rest pose the basis is evaluated at. A path or a
        :class:`vhma.io.frame_source.FrameSource` lets a large input be read group by group (see
        ``memory``).
    path : str or path-like
        Output file, written atomically.
    max_error : float or str
        Absolute bound, or a string such as ``"0.02%"`` of the frames' bounding-box diagonal.
        Ignored (no bound) when ``residuals`` is False.
    cage : Cage, path, (vertices, faces) or None
        The cage; generated with ``make_cage(reference, max_faces=cage_faces)`` when None.
    cage_faces : int, optional
        Face budget of the generated cage (default: :func:`default_cage_faces` at the bound).
    residuals : bool
        Store residuals that guarantee the bound (default). False stores the harmonic
        approximation alone.
    frames_per_group : int
        Frames per independently decodable group.
    external_reference : bool
        Store only a hash of the reference; the decoder must be given the reference.
    reference_bits : int, optional
        Draco quantization bits for the reference positions. By default with residuals (they absorb
        the rounding), the fewest bits whose step is at most the error bound (:func:`reference_bits_for`);
        16 without.
    reference_coding : str
        ``auto`` (the smallest that restores the exact order), ``raw`` (exact float64), ``draco``,
        or one Draco variant: ``draco-mesh``, ``draco-points``, ``draco-mapped``.
    coefficient_step : float, optional
        Base quantization step of the coefficients (length units); chosen from the bound by default.
    regularization : float
        Relative Tikhonov parameter of the fit (see :mod:`vhma.basis.projection`); 0 is plain least squares.
    coefficient_model : str
        ``auto`` (the smaller file), ``direct`` (integers per frame), ``low-rank`` (a basis over
        time, see :mod:`vhma.encoder.quantize`) or ``rest`` (the rest pose's coefficients in every
        frame, all motion in the residual model; needs residuals). ``auto`` considers ``rest`` for
        sequences of 32 frames or more; the report's ``coefficient_model`` says which was chosen.
    residual_lattice : str
        ``bcc`` (body-centred cubic, the default: larger cells for the same bound) or ``cube``.
    residual_model : str or int
        ``auto`` (default) adds a low-rank model of the residual trajectories (``RBAS``) where it makes
        the file smaller; ``none`` never does; an integer forces that rank (with residuals).
    vertex_order : str
        ``input`` (default) keeps the input's point and face order. ``coder`` lets a triangle mesh's
        points and faces be stored in Draco's edgebreaker order, as Draco and glTF compressors do: the
        decoder then returns them in that order (``EncodeReport.point_order`` maps them back), and the
        file saves the order maps (a large part of a mesh reference's bytes).
    cage_coding : str
        ``auto`` (default) stores the cage as a Draco mesh (14-16 bit vertices, in Draco's order) where
        every reference point stays inside it; the file's cage (``vhma.open(path).cage``) is then that
        quantized cage, on which the basis was evaluated. ``exact`` stores the cage's vertices as given
        (float32 where exact).
    level : int
        zstd compression level.
    effort : int
        1 (fastest) .. 9 (most thorough), as zstd's and Draco's levels. 9 codes every candidate
        (coefficient steps, coefficient models, residual models) and keeps the smallest file; 1-8
        estimate candidates' sizes from their integers' entropy and code only the best, with a
        cheaper cage grid and analysis at the lower levels (:mod:`vhma.encoder.options`). Recorded
        in the file's ``meta`` (levels below 9).
    provenance : dict, optional
        JSON-serialisable provenance stored in an ancillary ``prov`` chunk.
    backend : str, optional
        Basis backend (``numpy``, ``opencl``, ``auto``).
    memory : int or str, optional
        Memory budget (bytes, or ``"4G"``); default :func:`vhma.sizes.default_memory_budget`. Where
        this encoder would need more for the whole sequence and basis matrix, the input is encoded by
        :mod:`vhma.encoder.bounded` instead: frames read group by group (``.npz``, PC2 and MDD in
        place), the basis applied in point chunks, fewer frames per group where a group would not
        fit, and a smaller search (direct coefficients at the first step of the effort level, no
        residual model). Its files meet the same bound and decode as any other.
    bounded : bool, optional
        True: the bounded encoder whatever the size (within ``memory``); False: never; None
        (default): where the budget requires it.
    progressive : bool
        Write a level-ordered file (format 1.4): the coefficients of every group, then the residual
        model, then the residuals, so that the first bytes up to a level's end (``vhma info``:
        ``level_ends``) decode that level alone: a preview streams first. The same frames as the
        default layout, with a second chunk per group and a longer index; a 1.3 decoder refuses it.
    format_version : str
        The newest format version the file may use: "1.6" (default), "1.5" (no harmonic weights of
        a rest-pose file's residual model: a 1.5 decoder reads the file), "1.4" (no geometric
        prediction of the residual model either) or "1.3" (nor a level order). A file is written as
        the oldest version that defines what it uses, within this.

    Returns
    -------
    EncodeReport
    """
    t_start = time.perf_counter()
    options = EncodeOptions(
        max_error=max_error, cage_faces=cage_faces, residuals=residuals, frames_per_group=frames_per_group,
        external_reference=external_reference, reference_bits=reference_bits, reference_coding=reference_coding,
        coefficient_step=coefficient_step, regularization=regularization, coefficient_model=coefficient_model,
        residual_lattice=residual_lattice, residual_model=residual_model, vertex_order=vertex_order,
        cage_coding=cage_coding, level=level, effort=effort, backend=backend, memory=memory,
        bounded=bounded, progressive=progressive, format_version=format_version)
    with _blas_threads(options):
        return _encode(seq, path, cage, options, provenance, t_start)[0]


def encode_bytes(
    seq,
    max_error=DEFAULT_MAX_ERROR,
    cage=None,
    *,
    provenance: dict | None = None,
    progress: bool = True,
    **options,
) -> tuple[bytes, EncodeReport]:
    """Encode an animation to the bytes of a ``.vhma`` file, writing nothing.

    The same encoder as :func:`encode`, for callers that place the bytes themselves (a batch whose
    parent writes each file, :mod:`vhma.batch`). The bytes equal those :func:`encode` writes with the
    same arguments under the same BLAS thread count.

    Parameters
    ----------
    seq : Sequence, path or array (F, m, 3)
        The animation.
    max_error : float or str
        As for :func:`encode`.
    cage : Cage, path, (vertices, faces) or None
        As for :func:`encode`.
    provenance : dict, optional
        As for :func:`encode`.
    progress : bool
        Allow the per-frame progress bar on a terminal (False in batch workers).
    **options
        Any other keyword argument of :func:`encode` (``cage_faces``, ``frames_per_group``, ``effort`` ...).

    Returns
    -------
    (bytes, EncodeReport)
        The file's bytes and its report (``path`` empty).

    Raises
    ------
    UsageError
        An option :func:`encode` does not take.
    """
    t_start = time.perf_counter()
    known = {f.name for f in dataclass_fields(EncodeOptions)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise UsageError(f"encode_bytes: unknown option {unknown[0]!r}")
    opts = EncodeOptions(max_error=max_error, **options)
    from vhma.progress import allowed

    with allowed(progress), _blas_threads(opts):
        report, data = _encode(seq, None, cage, opts, provenance, t_start)
    return data, report


#: BLAS threads of the encoder below level 9 (``VHMA_BLAS_THREADS`` overrides): the products of the
#: search are small, and on a shared machine several BLAS threads per process mostly wait for each other
ENCODE_BLAS_THREADS = 1


#: threads the modelled search runs its independent candidates on (below level 9; the chain of warm
#: starts stays in one)
SEARCH_THREADS = 2


def _blas_limit(options: EncodeOptions, threads: int | None):
    """A context holding BLAS to ``threads`` below level 9 (level 9 runs as it always did; None: no
    change); threadpoolctl does it where installed, otherwise nothing changes."""
    import contextlib

    if options.policy.exhaustive or threads is None:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(max(1, threads), user_api="blas")


def _blas_threads(options: EncodeOptions):
    """:func:`_blas_limit` to ``VHMA_BLAS_THREADS``, else :data:`ENCODE_BLAS_THREADS`."""
    import os

    try:
        threads = int(os.environ.get("VHMA_BLAS_THREADS", ENCODE_BLAS_THREADS))
    except ValueError:
        threads = ENCODE_BLAS_THREADS
    return _blas_limit(options, threads)


def _large_products(options: EncodeOptions):
    """:func:`_blas_limit` to every core, for the few products of basis size (``Phi^T Phi``, the
    projection): large enough to divide well, where the search's small products do not
    (``VHMA_BLAS_THREADS`` still holds them, where set)."""
    import os

    return _blas_limit(options, None if "VHMA_BLAS_THREADS" in os.environ else os.cpu_count() or 1)


def _encode(seq, path, cage, options: EncodeOptions, provenance, t_start: float) -> tuple[EncodeReport, bytes]:
    """The report and bytes of the smallest coding; written atomically to ``path`` unless it is None.

    Where a generated cage makes a file the decoder's basis work limit refuses (many points, a coarse
    bound: a small file for a large basis), the cage is generated again with fewer faces
    (:func:`vhma.encoder.stages.with_smaller_cages`).
    """
    source, seq = bounded_source(seq, cage, options)  # beyond the memory budget: the bounded encoder
    if source is not None:
        return encode_bounded(source, path, cage, options, provenance, t_start)
    return _encode_in_memory(seq, path, cage, options, provenance, t_start)


def _encode_in_memory(seq, path, cage, options: EncodeOptions, provenance, t_start: float
                      ) -> tuple[EncodeReport, bytes]:
    """:func:`_encode` of a sequence held in memory: the reference coded once, then everything from the
    cage on, again on a smaller generated cage where a decoder would refuse the file's basis work."""
    timings: dict = {}
    t = time.perf_counter()
    seq = _sequence_from(seq)
    seq.validate_finite()
    _check_magnitudes(seq)
    timings["input"] = time.perf_counter() - t
    coded = _coded_reference(seq, options, timings)
    try:
        return with_smaller_cages(
            lambda opts: _encode_prepared(*_prepare(coded, cage, opts, provenance, timings, t_start), path, opts,
                                          timings, t_start), options, cage, stacklevel=5)
    finally:
        if coded.rest_search is not None:
            coded.rest_search.close()


def _encode_prepared(prep: _Prepared, point_order, path, options: EncodeOptions, timings: dict, t_start: float
                     ) -> tuple[EncodeReport, bytes]:
    """:func:`_encode_in_memory` from its prepared stages on: the search, the coding and the write."""
    bound = prep.bound
    if bound is not None:
        base_steps = [options.coefficient_step or r * bound for r in options.policy.step_ratios]
    else:
        base_steps = [options.coefficient_step or COEFFICIENT_STEP_NO_RESIDUALS * prep.diagonal]
    for step in base_steps:
        if not (math.isfinite(step) and step > 0):
            raise InvalidInputError(f"coefficient step must be positive, got {step}")
    if bound is None or options.coefficient_step is not None or options.coefficient_model == "rest":
        base_steps = base_steps[:1]  # (the rest pose's coefficients do not depend on the step)
    # rate-distortion choice of the coefficient step: code with each candidate, keep the smallest file;
    # the rest-pose candidate does not depend on the step: tried with the first only
    if options.policy.exhaustive:  # every step coded in full, the smallest file kept
        best = None
        for i, step in enumerate(base_steps):
            coded = _write(prep, options, _plan(prep, options, step, try_rest=(i == 0)))
            if best is None or len(coded.data) < len(best.data):
                best = coded
    else:  # every step estimated, the best coded
        from vhma.progress import Progress

        plans: list[_Plan] = []
        with Progress(len(base_steps), "search", unit="step") as bar:
            for i, step in enumerate(base_steps):
                modes = None if not plans else _modes_worth_another_step(plans[0], options.policy.step_prune)
                if modes is not None and not modes:
                    break  # only the rest-pose candidate (the same at every step) came near the best
                hints = None
                if plans and options.policy.warm_start and options.residual_model_choice is True:
                    hints = {}  # the first step's models, per coefficient model
                    for _, j, fit in plans[0].ranked:
                        hints.setdefault(plans[0].candidates[j].mode, []).extend([fit] if fit is not None else [])
                plans.append(_plan(prep, options, step, try_rest=(i == 0), modes=modes, hints=hints))
                bar.update()
        best = _write(prep, options, min(plans, key=lambda p: p.estimate))
    t = time.perf_counter()
    if path is not None:
        with atomic_write(Path(path)) as fh:
            fh.write(best.data)
        timings["write"] = time.perf_counter() - t
    report = best.report
    report.path = "" if path is None else str(Path(path))
    report.point_order = point_order
    report.encode_seconds = time.perf_counter() - t_start
    report.timings = dict(timings)
    return report, best.data


@dataclass
class _Prepared:
    """What every candidate coding shares: the input in the file's point order, the coded reference,
    the cage and its basis at the decoded reference, and the harmonic fit of every frame."""

    seq: Sequence
    reference: np.ndarray
    refs_payload: bytes
    ref_stats: dict
    conn: Connectivity
    cage: Cage
    basis: HarmonicBasis
    Phi: np.ndarray
    projector: Projector | None
    W: np.ndarray
    bound: float | None
    G: int
    diagonal: float
    cage_chunk: bytes | None
    provenance: dict | None
    external_reference: bool
    timings: dict
    t_start: float
    #: ``Phi^T Phi`` below the exhaustive level (None at level 9)
    gram: np.ndarray | None = None
    #: centre of the frames' bounding box (for the precision margin; None where there is no bound)
    centre: np.ndarray | None = None
    #: the earlier-neighbour structure of the residual models (:func:`_search_neighbours`), or None
    neighbours: object = None
    #: the rest-pose candidate's residual-model search, begun beside the cage (None: not begun)
    rest_search: _RestPoseSearch | None = None
    #: per-function step exponents of ``Phi`` (:func:`_coefficient_exponents`), found once
    _exponents: np.ndarray | None = None
    #: the scale of a harmonic level's error (:func:`vhma.encoder.harmonic_weights.motion_norm`), found once
    _motion_norm: float | None = None

    @property
    def exponents(self) -> np.ndarray:
        """The step exponents of the basis functions (from their peaks over the reference points)."""
        if self._exponents is None:
            self._exponents = _coefficient_exponents(self.Phi)
        return self._exponents

    @property
    def motion_norm(self) -> float:
        """The frames' :func:`~vhma.encoder.harmonic_weights.motion_norm` (every rest-pose coding shares it)."""
        if self._motion_norm is None:
            self._motion_norm = motion_norm(self.seq.frames)
        return self._motion_norm


@dataclass
class _Coded:
    """One complete file: its bytes and its report."""

    report: EncodeReport
    data: bytes




@dataclass
class _CodedReference:
    """What an in-memory encoding makes before the cage, and keeps where a smaller cage is made."""

    #: the sequence in the file's point order
    seq: Sequence
    #: the reference as the decoder sees it, its ``REFS`` payload, stats, ``CONN`` and point order
    reference: np.ndarray
    refs_payload: bytes | None
    ref_stats: dict
    conn: Connectivity
    point_order: np.ndarray | None
    bound: float | None
    diagonal: float
    #: centre of the frames' bounding box (for the precision margin)
    centre: np.ndarray
    #: the residual models' neighbour structure (:func:`_search_neighbours`), or None
    neighbours: object
    #: the rest-pose candidate's residual-model search, begun here (None: not begun)
    rest_search: _RestPoseSearch | None


def _coded_reference(seq: Sequence, options: EncodeOptions, timings: dict) -> _CodedReference:
    """The reference coded, and the rest-pose candidate's search begun on a thread where it applies (it
    needs no cage, so it runs beside the cage, the basis and the analysis)."""
    F = seq.frames.shape[0]
    # percentages are of the frames' box, as metrics report them; its centre serves the precision margin
    low, high = bounding_box(seq.frames)
    diagonal = float(np.linalg.norm(high - low))
    if not diagonal >= 1 / MAX_MAGNITUDE:
        raise InvalidInputError("the sequence has zero extent (all points coincide)")
    bound = parse_error_bound(options.max_error, diagonal) if options.residuals else None
    refs_payload, reference, conn, ref_stats, seq, point_order, t = coded_reference(
        seq, options, bound, timings, time.perf_counter())
    neighbours = _search_neighbours(seq, reference, options, bound)
    _timed(timings, "reference", t)  # (the neighbour structure: the reference's mesh)
    rest_search = None
    if _RestPoseSearch.applies(options, bound, F):
        rest_search = _RestPoseSearch(seq, reference, options, bound, min(int(options.frames_per_group), F),
                                      neighbours)
    return _CodedReference(seq, reference, refs_payload, ref_stats, conn, point_order, bound, diagonal,
                           0.5 * (low + high), neighbours, rest_search)


def _prepare(coded: _CodedReference, cage, options: EncodeOptions, provenance, timings: dict, t_start: float):
    """``(_Prepared, point order)``: the cage, the basis and the analysis, for the coded reference."""
    seq, reference, bound = coded.seq, coded.reference, coded.bound
    G = min(int(options.frames_per_group), seq.frames.shape[0])
    policy = options.policy
    cage_obj, t = cage_for(seq, reference, cage, options, bound, coded.diagonal, timings, time.perf_counter())
    compact = _draco_cage(cage_obj, reference, options.backend) if options.cage_coding == "auto" else None
    if compact is not None:
        cage_obj, basis, cage_chunk, Phi = compact
    else:
        basis, cage_chunk = HarmonicBasis(cage_obj, backend=options.backend), None
        Phi = basis.values(reference)
        check_reference_inside(basis, reference, "reference points", Phi)
    t = _timed(timings, "basis", t)

    # analysis
    # below the exhaustive level one Gram matrix serves the analysis and every error-feedback rounding
    with _large_products(options):
        gram = None if policy.exhaustive else Phi.T @ Phi
        projector = Projector(Phi, reference, basis.affine_coefficients, options.regularization,
                              policy.analysis, gram=gram)
        W = projector.solve_frames(seq.frames)
    _timed(timings, "analysis", t)
    prep = _Prepared(seq, reference, coded.refs_payload, coded.ref_stats, coded.conn, cage_obj, basis, Phi, projector,
                     W, bound, G, coded.diagonal, cage_chunk, provenance, options.external_reference, timings,
                     t_start, gram, coded.centre, neighbours=coded.neighbours, rest_search=coded.rest_search)
    return prep, coded.point_order


def encode_coefficients(
    template: Sequence,
    cage: Cage,
    coefficients: np.ndarray,
    path: str | PathLike,
    *,
    provenance: dict | None = None,
    coefficient_step: float | None = None,
    frames_per_group: int = DEFAULT_FRAMES_PER_GROUP,
    reference_bits: int = 16,
    level: int = 19,
    backend: str | None = None,
    effort: int = DEFAULT_EFFORT,
) -> EncodeReport:
    """Write a ``.vhma`` whose frames are the harmonic map of ``coefficients`` at ``template.reference``.

    Used by transfer: the file holds the given coefficient stream (quantized) and no residuals.

    Parameters
    ----------
    template : Sequence
        Its ``reference`` and connectivity define the shape; its frames are ignored.
    cage : Cage
        The cage the coefficients live on.
    coefficients : ndarray, shape (F, a, 3)
    path : str or path-like
    provenance : dict, optional
        Stored in the ancillary ``prov`` chunk.
    effort : int, default :data:`DEFAULT_EFFORT`
        How thoroughly the coefficient stream is coded (as :func:`encode`'s ``effort``; the
        coefficients are quantized at the same step at every level).
    """
    t_start = time.perf_counter()
    W = np.asarray(coefficients, dtype=np.float64)
    if W.ndim != 3 or W.shape[1] != cage.n_functions or W.shape[2] != 3:
        raise InvalidInputError(f"coefficients must have shape (F, {cage.n_functions}, 3), got {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InvalidInputError("coefficients hold non-finite values")
    options = EncodeOptions(residuals=False, frames_per_group=frames_per_group, reference_bits=reference_bits,
                            level=level, effort=effort, backend=backend)
    timings: dict = {}
    refs_payload, reference, conn, ref_stats, template, _ = _code_reference(template, "auto", reference_bits)
    basis = HarmonicBasis(cage, backend=backend)
    check_reference_inside(basis, reference, "reference points")
    Phi = basis.values(reference)
    frames = harmonic_positions(Phi, W)
    seq = template.replace(frames=frames, reference=template.reference)
    diagonal = bounding_box_diagonal(frames) or 1.0
    base_step = coefficient_step or COEFFICIENT_STEP_NO_RESIDUALS * diagonal
    G = min(int(frames_per_group), W.shape[0])
    prep = _Prepared(seq, reference, refs_payload, ref_stats, conn, cage, basis, Phi, None, W, None, G, diagonal,
                     None, provenance, False, timings, t_start)
    coded = _write(prep, options, _plan(prep, options, base_step))
    with atomic_write(Path(path)) as fh:
        fh.write(coded.data)
    coded.report.path = str(Path(path))
    return coded.report


@dataclass
class _Streams:
    """One candidate coding of the frame groups."""

    mode: str
    W_hat: np.ndarray
    group_payloads: list
    cbas: bytes | None
    residual_step: float
    margin: float
    max_err: float
    sq_err: float
    rbas: bytes | None = None
    residual_model: ResidualModel | None = None

    @property
    def residual_model_rank(self) -> int:
        return self.residual_model.rank if self.residual_model is not None else -1

    @property
    def size(self) -> int:
        return (sum(len(p) for p in self.group_payloads) + (len(self.cbas) + 12 if self.cbas else 0)
                + (len(self.rbas) + 12 if self.rbas else 0))


#: elements of the block of ``|Phi|`` rows the precision margin holds at a time
_MARGIN_ELEMENTS = 1 << 21


def _precision_margin(Phi, W_hat, centre, n_vertices, diagonal) -> float:
    """Bound on the float64 disagreement of ``Phi W`` between machines and backends.

    Backends agree on each basis value to BASIS_RELATIVE_TOLERANCE, and every backend keeps the
    partition of unity to rounding, so a common translation costs no margin: the coefficient magnitude
    is measured relative to ``centre``, the centre of the frames' bounding box.
    """
    F, a, _ = W_hat.shape
    m = Phi.shape[0]
    rows = max(1, min(m, _MARGIN_ELEMENTS // max(a, 1)))
    absphi = np.empty((rows, a))  # |Phi| a block of rows at a time: no copy of the whole matrix
    rights = []  # |W - centre| in chunks of 64 frames, (a, 3 x 64) each
    for f0 in range(0, F, 64):
        Wc = W_hat[f0:f0 + 64].copy()
        Wc[:, :n_vertices] -= centre
        rights.append(np.abs(Wc).transpose(1, 0, 2).reshape(a, -1))
    scale = 0.0
    for r0 in range(0, m, rows):
        block = np.abs(Phi[r0:r0 + rows], out=absphi[:min(rows, m - r0)])
        for right in rights:
            scale = max(scale, float((block @ right).max()))
    return (BASIS_RELATIVE_TOLERANCE * scale + 1e-12 * diagonal
            + 64 * np.finfo(float).eps * float(np.abs(centre).max()))


def _code_streams(prep: _Prepared, cand: _Candidate, recon: Reconstructor, level: int, show_progress: bool,
                  bcc: bool = True, residual_model: ResidualModel | None = None, neighbours=None,
                  estimate_blocks: bool = False, model_level: int | None = None, harmonic: bool = False,
                  threads: int = 1) -> _Streams:
    """Residuals against exactly what the decoder reconstructs (closed loop, :mod:`vhma.reconstruct`),
    all groups.

    ``cand.factored`` bounds the magnitude of the terms the decoder sums when it evaluates a low-rank
    model in factored form, and ``residual_model`` (the residual model, ``RBAS``) adds its own: both
    join the precision margin that covers other machines and backends. ``estimate_blocks`` picks a
    group's residual mode (absolute or delta) by entropy instead of coding both. ``model_level``: the
    residual model's zstd level, and the one at which the groups' blocks weigh their layouts
    (:func:`vhma.format.integers.encode_ints`'s ``trial_level``; default ``level``). ``harmonic``: a
    rest-pose candidate's trajectory-space residual model gets harmonic weights (format 1.6,
    :mod:`vhma.encoder.harmonic_weights`), which no position of the closed loop depends on.
    ``threads``: groups coded at once (see :data:`PARALLEL_GROUP_BYTES`).
    """
    frames, bound, G = prep.seq.frames, prep.bound, prep.G
    F = frames.shape[0]
    model_level = level if model_level is None else model_level
    W_hat = cand.W_hat
    residual_step = margin = 0.0
    if bound is not None:
        margin = cand.margin(prep)
        margin += 256 * np.finfo(float).eps * cand.factored
        if residual_model is not None:
            margin += 256 * np.finfo(float).eps * residual_model.scale()
        if margin >= 0.5 * bound:
            raise InvalidInputError(
                f"error bound {bound:g} is too small for float64 at this scale (margin {margin:g})")
        residual_step = _residual_step(bound, margin, bcc)
    recon.residual_model = residual_model
    recon.residual_step = residual_step
    recon.bcc = bcc
    coef_mode = COEFFICIENTS_LOW_RANK if cand.mode == "low-rank" else COEFFICIENTS_DIRECT

    def code_group(g: int) -> tuple[bytes, float, float]:
        """Group ``g``'s payload, largest error and sum of squared errors (groups are independent)."""
        f0, f1 = g * G, min(F, (g + 1) * G)
        coef_block = encode_ints(np.diff(cand.ints[f0:f1], axis=0, prepend=0), level, trial_level=model_level)
        kept = None if cand.harmonic is None else cand.harmonic[f0:f1]
        recon_g = recon.modelled(cand.ints[f0:f1], f0, harmonic=kept)
        if bound is not None:
            r = _lattice_ints(frames[f0:f1] - recon_g, residual_step, bcc)
            recon.add_residuals(recon_g, r)
            res_mode, block = _residual_block(r, level, estimate_blocks, model_level)
            payload = pack_fgrp_prefix(g, res_mode, coef_mode) + coef_block + block
        else:
            payload = pack_fgrp_prefix(g, RESIDUALS_NONE, coef_mode) + coef_block
        err = np.linalg.norm(recon_g - frames[f0:f1], axis=2)
        return payload, float(err.max()), float((err**2).sum())

    n_groups = -(-F // G)
    # two groups at a time where their temporaries are small (their zstd and most of their numpy
    # work release the interpreter); the payloads are the same bytes in the same order
    workers = threads if n_groups > 1 and G * frames.shape[1] * 3 * 8 <= PARALLEL_GROUP_BYTES else 1
    payloads = []
    max_err = sq_err = 0.0
    with _progress(F if show_progress else 0, "encode") as bar, ExitStack() as stack:
        if workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            pool = stack.enter_context(ThreadPoolExecutor(max_workers=workers, thread_name_prefix="vhma-group"))
            coded = pool.map(code_group, range(n_groups))
        else:
            coded = map(code_group, range(n_groups))
        for g, (payload, group_max, group_sq) in enumerate(coded):
            max_err = max(max_err, group_max)
            sq_err += group_sq
            payloads.append(payload)
            bar.update(min(F, (g + 1) * G) - g * G)
    if bound is not None and max_err > bound - 0.5 * margin:
        raise RuntimeError(f"internal error: closed-loop error {max_err:g} exceeds the bound {bound:g}")
    if harmonic and residual_model is not None and cand.mode == "rest":
        fit_harmonic_weights(residual_model, prep.Phi, prep.motion_norm, prep.gram, prep.basis.cage.n_vertices)
    rbas = residual_model.pack(model_level, neighbours) if residual_model is not None else None
    return _Streams(cand.mode, W_hat, payloads, cand.cbas, residual_step, margin, max_err, sq_err, rbas, residual_model)


#: largest positions array (bytes) of one frame group that :func:`_code_streams` codes beside another
PARALLEL_GROUP_BYTES = 64 << 20
#: ranks of the residual model tried first (then refined around the best)
RESIDUAL_MODEL_RANKS = (2, 4, 8, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384)
#: a candidate whose coefficient bytes alone exceed this multiple of the smallest whole-file estimate
#: found before it is not searched further (beyond the estimates' spread and the step search's prune)
COEFFICIENT_PRUNE = 1.3
#: zstd level of the size estimates in the search
_SEARCH_LEVEL = 3
#: largest harmonic-position array (bytes) a direct candidate keeps from the search for its codings
KEEP_HARMONIC_BYTES = 64 << 20


def _residual_bytes(R: np.ndarray, step: float, G: int, bcc: bool, level: int, starts=None) -> int:
    """Bytes of the lattice residuals of R (F, m, 3), group by group (absolute or delta, the smaller).

    ``starts`` (first frames of the groups to code) restricts the estimate to those groups.
    """
    return sum(len(_residual_block(_lattice_ints(R[f0:f0 + G], step, bcc), level)[1])
               for f0 in (range(0, R.shape[0], G) if starts is None else starts))


#: frame groups whose residuals the residual-model search codes (evenly spread; the rest extrapolated)
_SEARCH_GROUPS = 4


def _search_residual_model(E: np.ndarray, bound: float, G: int, bcc: bool, level: int = 19,
                   neighbours=None) -> ResidualModel | None:
    """The residual model that minimises model plus lattice residual bytes (None: none pays).

    ``E`` (F, m, 3) is what the harmonic map leaves; sizes are estimated at a fast zstd level.
    """
    F = E.shape[0]
    if F < 4:
        return None
    step = _residual_step(bound, 0.0, bcc)
    starts = list(range(0, F, G))
    scale = 1.0
    if len(starts) > _SEARCH_GROUPS:  # estimate on a few groups spread over the sequence
        chosen = [starts[round(i * (len(starts) - 1) / (_SEARCH_GROUPS - 1))] for i in range(_SEARCH_GROUPS)]
        scale = F / sum(min(G, F - f0) for f0 in chosen)
        starts = chosen
    frames_used = np.concatenate([np.arange(f0, min(F, f0 + G)) for f0 in starts])
    E_used = E[frames_used]
    starts_used = np.cumsum([0] + [min(G, F - f0) for f0 in starts[:-1]]).tolist()

    def residual_bytes(R: np.ndarray) -> float:
        return scale * _residual_bytes(R, step, G, bcc, _SEARCH_LEVEL, starts_used)

    base = residual_bytes(E_used)
    best_overall = (base, None)
    for space in (SHAPE_SPACE, TRAJECTORY_SPACE):
        got = _search_residual_model_space(ResidualModelFitter(E, space), E_used, frames_used, step, residual_bytes,
                                           base, level, neighbours)
        if got[0] < best_overall[0]:
            best_overall = got
    return best_overall[1]


def _search_residual_model_space(fitter: ResidualModelFitter, E_used, frames_used, step: float, residual_bytes,
                                 base: float, level: int, neighbours=None):
    """``(estimated bytes, model)`` of the best model in one space (model None: none beat no model)."""
    F, m, _ = fitter.shape
    samples = fitter.flat.shape[0]
    max_rank = min(samples - 1, fitter.s.size, MAX_RESIDUAL_MODEL_RANK)
    cache: dict = {}

    def cost(rank: int, fraction: float):
        """(bytes, model, rank, fraction); the basis step is ``fraction`` of the cell over sqrt(rank)
        (every component adds its rounding error)."""
        key = (rank, fraction)
        if key not in cache:
            model = fitter.fit(rank, fraction * basis_step(step, fitter.space, rank))
            # mesh prediction of per-point values and context coding, where smaller
            packed = model.choose_coding(_SEARCH_LEVEL, neighbours, ridge_exponents=SEARCH_RIDGE_EXPONENTS,
                                         thorough=False)
            if not model.within_bounds(packed):
                cache[key] = (math.inf, None, rank, fraction)  # more compressible than a decoder accepts
            else:
                size = packed + residual_bytes(E_used - model.positions_at(frames_used))
                cache[key] = (size, model, rank, fraction)
        return cache[key]

    best = (base, None, 0, 0.0)
    worse = 0
    fractions = RESIDUAL_MODEL_STEP_FRACTIONS if fitter.space == TRAJECTORY_SPACE else SHAPE_STEP_FRACTIONS
    for rank in RESIDUAL_MODEL_RANKS:
        if rank > max_rank:
            break
        got = cost(rank, fractions[0])
        if got[0] < best[0]:
            best, worse = got, 0
        elif best[1] is not None:  # past the best rank (low ranks may lose while higher ones win)
            worse += 1
            if worse >= 2:
                break
    if best[1] is None:
        return best[:2]
    rank = best[2]
    for f in fractions[1:]:
        best = min(best, cost(rank, f), key=lambda c: c[0])
    for r in sorted({max(1, round(rank * 0.75)), min(max_rank, round(rank * 1.33))} - {rank}):
        best = min(best, cost(r, best[3]), key=lambda c: c[0])
    model = best[1]
    # the file's zstd level may code it smaller than the search did: the decoder's bound holds on that
    return best[:2] if model.within_bounds(len(model.pack(level, neighbours))) else (base, None)


def _check_residual_model_round_trip(rbas: bytes, residual_model: ResidualModel, m: int, F: int, neighbours,
                                     n_functions: int | None = None) -> None:
    """Raise an internal error unless ``rbas`` decodes to exactly ``residual_model``'s integers."""
    try:
        back = ResidualModel.unpack(rbas, m, F, neighbours, n_functions=n_functions)
    except CorruptDataError as exc:
        raise RuntimeError(f"internal error: the residual model was coded unreadably ({exc})") from None
    parts = ("mean", "basis", "weights", "harmonic", "harmonic_exponents")
    if not all(np.array_equal(getattr(back, k), getattr(residual_model, k)) for k in parts):
        raise RuntimeError("internal error: the residual model does not decode to what was coded")


@dataclass
class _Candidate:
    """One quantized coefficient stream: a candidate for the file."""

    mode: str  # direct, low-rank or rest
    W_hat: np.ndarray  # (F, a, 3) what the decoder's coefficients are
    ints: np.ndarray  # coefficient integers (direct k, or low-rank weights)
    cbas: bytes | None
    factored: float  # magnitude of the terms the factored low-rank evaluation sums
    low_rank: LowRankModel | None = None
    #: :func:`_precision_margin` of ``W_hat`` (found once: every coding of the candidate shares it)
    basis_margin: float | None = None
    #: the decoder's harmonic positions (F, m, 3) of a direct candidate, kept from the search for its
    #: codings (where at most :data:`KEEP_HARMONIC_BYTES`)
    harmonic: np.ndarray | None = None

    def margin(self, prep: _Prepared) -> float:
        """The precision margin of this candidate's harmonic map (:func:`_precision_margin`), found once."""
        if self.basis_margin is None:
            W = self.W_hat[:1] if self.mode == "rest" else self.W_hat  # the rest pose: one pose for every frame
            self.basis_margin = _precision_margin(prep.Phi, W, prep.centre, prep.cage.n_vertices, prep.diagonal)
        return self.basis_margin


def _modes_worth_another_step(first: _Plan, ratio: float | None) -> set[str] | None:
    """The coefficient models whose estimate at the first step came within ``ratio`` of the best one
    (all, None, without a ratio): only those are quantized and searched again at the other steps."""
    if ratio is None or not first.ranked:
        return None
    best = first.ranked[0][0]
    return {first.candidates[i].mode for estimate, i, _ in first.ranked if estimate <= ratio * best} - {"rest"}


def _coefficient_candidates(prep: _Prepared, options: EncodeOptions, base_step: float, try_rest: bool,
                            level: int, modes: set[str] | None = None):
    """``(exponents, steps, W_id, candidates)``: the quantized coefficient streams to choose from
    (``modes``: only these of the policy's coefficient models, where the choice is automatic)."""
    W, Phi, basis = prep.W, prep.Phi, prep.basis
    F = W.shape[0]
    a = prep.cage.n_functions
    policy = options.policy
    exponents = prep.exponents
    steps = coefficient_steps(base_step, exponents)[:, None]  # (a, 1)
    W_id = basis.affine_coefficients(np.eye(3), np.zeros(3))
    Z = (W - W_id) / steps
    if np.abs(Z).max(initial=0) >= 2**52:
        raise InvalidInputError("coefficients too large for the chosen step (coordinates far beyond the cage?)")
    candidates: list[_Candidate] = []
    # the step-scaled basis matrix, at the exhaustive level only (below it the steps scale small factors)
    Phi_steps = Phi * steps[:, 0] if prep.gram is None else None
    model_choice = options.coefficient_model
    models = policy.models if modes is None else tuple(mode for mode in policy.models if mode in modes)
    if prep.gram is None:  # the exhaustive level: each rounding as it always was
        feedback, block = None, None
    else:  # one factorisation of the step-scaled Gram matrix for both roundings, blocked updates
        gram_steps = prep.gram * (steps @ steps.T)
        feedback, block = ErrorFeedback(gram_steps.copy()), _FEEDBACK_BLOCK  # (it loads its copy's diagonal)
    if model_choice == "direct" or (model_choice == "auto" and "direct" in models):
        if feedback is None:
            flat = quantize_error_feedback(Z.transpose(1, 0, 2).reshape(a, -1), Phi_steps)
        else:
            flat = feedback.quantize(Z.transpose(1, 0, 2).reshape(a, -1), block)
        k = flat.reshape(a, F, 3).transpose(1, 0, 2)
        candidates.append(_Candidate("direct", W_id + k * steps, k, None, 0.0))
    if model_choice == "low-rank" or (model_choice == "auto" and "low-rank" in models):
        fitted = fit_low_rank(Z, Phi_steps, blas=not policy.exhaustive, feedback=feedback, block=block,
                              gram_steps=None if Phi_steps is not None else gram_steps)
        if fitted is not None:
            model, weights = fitted
            W_lr = W_id + model.reconstruct(weights) * steps
            if policy.exhaustive:
                comps = np.abs(np.einsum("ma,rak->rmk", Phi, model.basis * steps)).reshape(model.rank, -1)
            else:  # the same magnitudes by one matrix product
                scaled = (model.basis * steps).transpose(1, 0, 2).reshape(a, -1)
                comps = np.abs(Phi @ scaled).reshape(-1, model.rank, 3).transpose(1, 0, 2).reshape(model.rank, -1)
            factored = float((np.abs(weights) * model.weight_step @ comps).max())
            candidates.append(_Candidate("low-rank", W_lr, weights, model.pack(level), factored, model))
        elif model_choice == "low-rank":
            raise InvalidInputError("a low-rank coefficient model does not apply to so few frames")
    if model_choice == "rest" or (model_choice == "auto" and "rest" in models and prep.bound is not None
                                  and options.residual_model_choice is True and F >= REST_MIN_FRAMES and try_rest):
        # the rest pose alone (all coefficient integers zero), every motion left to the residual
        # trajectory model: a PCA of the sequence, which long low-rank sequences can favour
        candidates.append(_Candidate("rest", np.broadcast_to(W_id, W.shape), np.zeros(W.shape, dtype=np.int64),
                                     None, 0.0))
    return exponents, steps, W_id, candidates


def _forced_residual_model(remainder: np.ndarray, rank: int, bound: float, bcc: bool, level: int, neighbours):
    """The residual model at a forced rank (None where a decoder would refuse it)."""
    residual_model = ResidualModelFitter(remainder).fit(rank, SHAPE_STEP_FRACTIONS[0] * _residual_step(bound, 0.0, bcc))
    residual_model.choose_coding(level, neighbours)
    return residual_model if residual_model.within_bounds(len(residual_model.pack(level, neighbours))) else None


def _harmonic_weights_allowed(options: EncodeOptions) -> bool:
    """Whether a rest-pose file's residual model may carry harmonic weights: format 1.6 allowed, and a
    layout in which its harmonic level can read them (not the level order, spec section 7.2)."""
    return options.format_minor >= HARMONIC_MINOR and not options.progressive


def _search_streams_exhaustive(prep, options, candidates, recons, neighbours, bcc, level) -> list[_Streams]:
    """Effort 9: every candidate coded in full, its residual model searched by coding (the smallest wins)."""
    frames, bound, G = prep.seq.frames, prep.bound, prep.G
    residual_model_choice = options.residual_model_choice
    streams = []
    for i, (cand, recon) in enumerate(zip(candidates, recons, strict=True)):
        residual_model = None
        if bound is not None and residual_model_choice is not False:
            # (the search's input as it always was: today's sizes stay reachable byte for byte)
            remainder = frames - np.einsum("ma,fak->fmk", prep.Phi, cand.W_hat)
            if residual_model_choice is True:
                residual_model = _search_residual_model(remainder, bound, G, bcc, level, neighbours)
            else:  # a forced rank
                residual_model = _forced_residual_model(remainder, int(residual_model_choice), bound, bcc, level,
                                                        neighbours)
            del remainder
        streams.append(_code_streams(prep, cand, recon, level, show_progress=(i == 0), bcc=bcc,
                                     residual_model=residual_model,
                                     neighbours=neighbours, harmonic=_harmonic_weights_allowed(options)))
    return streams


def _search_neighbours(seq: Sequence, reference: np.ndarray, options: EncodeOptions, bound: float | None):
    """The earlier-neighbour structure the residual models are predicted and context-coded with (with
    the decoded reference's positions where the format has geometric prediction), or None."""
    if bound is None or options.residual_model_choice is False:
        return None
    positions = reference if options.format_minor >= GEOMETRIC_MINOR else None
    return earlier_neighbours(seq.n_points, seq.faces, seq.tets, positions)


class _RestPoseSearch:
    """The rest-pose candidate's residual-model search (levels 1-8), begun on a thread once the
    reference is coded, so that it runs beside the cage generation, the basis and the analysis.

    The rest pose's coefficients reconstruct the decoded reference (the basis reproduces affine maps
    to rounding), so its remainder is the frames less the reference, known before the cage is. The
    search is the one :func:`_rank_modelled` would make (the same arguments; no warm start applies to
    this candidate), and the coding later closes the loop on what the decoder reconstructs. The
    thread then fits the best model to every point, which the coding needs if this candidate wins.
    """

    @staticmethod
    def applies(options: EncodeOptions, bound: float | None, n_frames: int) -> bool:
        """Whether the first coefficient step will have a rest-pose candidate searched by the model."""
        policy = options.policy
        if policy.exhaustive or bound is None or options.residual_model_choice is not True or SEARCH_THREADS < 2:
            return False
        choice = options.coefficient_model
        return choice == "rest" or (choice == "auto" and "rest" in policy.models and n_frames >= REST_MIN_FRAMES)

    def __init__(self, seq: Sequence, reference: np.ndarray, options: EncodeOptions, bound: float, G: int,
                 neighbours) -> None:
        from concurrent.futures import ThreadPoolExecutor

        bcc = options.residual_lattice == "bcc"
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vhma-rest")
        self._search = self._pool.submit(search_residual_model_modelled, seq.frames - reference,
                                         _residual_step(bound, 0.0, bcc), G, bcc, options.policy, neighbours)
        self._pool.submit(self._fit_ahead)  # (one worker: after the search)

    def _fit_ahead(self) -> None:
        """The best model fitted to every point while the other candidates are searched."""
        found = self._search.result()[1]
        if found:
            found[0][1].prefit()

    def result(self) -> tuple[float, list]:
        """``(estimate without a model, [(estimate, fit), ...])``: what
        :func:`~vhma.encoder.search.search_residual_model_modelled` returned (the first fit is then
        fitted ahead, :meth:`~vhma.encoder.search.ModelledFit.prefit`)."""
        return self._search.result()

    def close(self) -> None:
        """Wait for the thread (an encode that stops early never leaves it running)."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def _rank_modelled(prep, options, candidates, recons, neighbours, bcc, model_level, hints=None) -> list:
    """Effort 1-8: every candidate's size estimated (:mod:`vhma.encoder.search`); ``[(estimated bytes,
    candidate index, residual model or its fit), ...]`` smallest first.

    With the policy's warm starts, the direct candidate's residual models are searched among those
    found for the low-rank one, and a candidate whose coefficient model ``hints`` (coefficient model
    -> the :class:`vhma.encoder.search.ModelledFit` found at an earlier step) names among those.
    The candidates no other one starts from (the rest pose's) are searched in a second thread beside
    that chain (:data:`SEARCH_THREADS`); the ranking is the same as one after the other. The rest
    pose's search, where :attr:`_Prepared.rest_search` began it beside the cage, is that one's result.
    """
    frames, bound, G = prep.seq.frames, prep.bound, prep.G
    policy = options.policy
    residual_model_choice = options.residual_model_choice
    warm = policy.warm_start and residual_model_choice is True
    order = list(range(len(candidates)))
    if warm:  # the low-rank candidate before the direct one: its models are the direct one's start
        order.sort(key=lambda i: candidates[i].mode == "direct")
    found_by_mode: dict = {}
    # the smallest whole-file estimate of each candidate whose residual model was searched: they bound
    # the candidates searched after them (appended by the thread that searched it)
    searched: list[float] = []

    def ceiling() -> float:
        """Coefficient bytes beyond which a candidate is not searched further: :data:`COEFFICIENT_PRUNE`
        times the smallest whole-file estimate found so far."""
        return COEFFICIENT_PRUNE * min(searched, default=math.inf)

    def entries(i: int) -> list:
        cand, recon = candidates[i], recons[i]
        coef = sum(len(encode_ints(np.diff(cand.ints[f0:f0 + G], axis=0, prepend=0), _SEARCH_LEVEL))
                   for f0 in range(0, cand.ints.shape[0], G)) + (len(cand.cbas) if cand.cbas else 0)
        if bound is None:
            return [(coef, i, None)]
        if residual_model_choice is True and coef > ceiling():  # its coefficients alone cost more than a
            return [(coef, i, None)]  # whole file found before it: a lower bound, never searched further
        early = cand.mode == "rest" and prep.rest_search is not None and residual_model_choice is True
        if early:  # searched beside the cage, the basis and the analysis
            base, found = prep.rest_search.result()
        else:
            harmonic = _modelled_frames(recon, cand.ints, G)
            if cand.mode == "direct" and harmonic.nbytes <= KEEP_HARMONIC_BYTES:
                cand.harmonic = harmonic  # a basis-sized product per frame: the coding reuses it
            remainder = frames - harmonic
            del harmonic
            step = _residual_step(bound, 0.0, bcc)
        if residual_model_choice is True:
            if not early:
                start = None
                if warm and hints is not None and cand.mode in hints:
                    start = hints[cand.mode]
                elif warm and cand.mode == "direct" and "low-rank" in found_by_mode:
                    start = found_by_mode["low-rank"]
                base, found = search_residual_model_modelled(remainder, step, G, bcc, policy, neighbours, start)
            found_by_mode[cand.mode] = [fit for _, fit in found]
            searched.append(coef + min([base] + [est for est, _ in found]))
            return [(coef + base, i, None)] + [(coef + est, i, fit) for est, fit in found]
        if residual_model_choice is False:
            return [(coef + estimate_residual_bytes(remainder, step, G, bcc), i, None)]
        forced = _forced_residual_model(remainder, int(residual_model_choice), bound, bcc, model_level,
                                        neighbours)
        return [(coef, i, forced)]

    # the chain (low-rank, then direct from its models) here; a candidate outside it beside the chain
    aside = [i for i in order if candidates[i].mode == "rest"] if SEARCH_THREADS > 1 and bound is not None else []
    by_candidate: dict = {}
    if aside and len(aside) < len(order):
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="vhma-search") as pool:
            pending = {i: pool.submit(entries, i) for i in aside}
            for i in order:
                if i not in pending:
                    by_candidate[i] = entries(i)
            for i, future in pending.items():
                by_candidate[i] = future.result()
    else:
        for i in order:
            by_candidate[i] = entries(i)
    ranked = [entry for i in order for entry in by_candidate[i]]
    ranked.sort(key=lambda r: r[0])
    return ranked


#: near ties whose residual models were measured on every point (:func:`_refine_near_ties`) are all
#: coded where within this fraction of the best one's refined estimate
REFINED_CLOSE_ESTIMATE = 0.06


def _on_search_threads(fn, items: list, name: str) -> list:
    """``[fn(item) for item in items]``, on :data:`SEARCH_THREADS` threads where there are two or more
    items (in order)."""
    if len(items) < 2 or SEARCH_THREADS < 2:
        return [fn(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=SEARCH_THREADS, thread_name_prefix=name) as pool:
        return list(pool.map(fn, items))


def _refine_near_ties(tied: list, neighbours) -> list | None:
    """Near ties of a modelled ranking with their residual models' bytes measured on every point
    (:meth:`vhma.encoder.search.ModelledFit.refined_estimate`), smallest first; None where one of them
    has no such measure (no residual model, or a model part the search did not code on its sample)."""
    from vhma.encoder.search import ModelledFit

    fits = [fit for _, _, fit in tied]
    if not all(isinstance(fit, ModelledFit) and math.isfinite(fit.model_part) for fit in fits):
        return None

    def refined(entry):
        estimate, i, fit = entry
        return (estimate - fit.estimate + fit.refined_estimate(neighbours), i, fit)

    return sorted(_on_search_threads(refined, tied, "vhma-refine"), key=lambda r: r[0])


def _code_ranked(prep, options, candidates, recons, ranked, neighbours, bcc, level) -> list[_Streams]:
    """The best ``coded_candidates`` of a modelled ranking, coded in full (several at once on
    :data:`SEARCH_THREADS` threads, each on its own copy of its candidate's reconstructor); the frame
    groups at zstd ``level``, the residual models at the options' :attr:`zstd_level`."""
    import copy

    policy = options.policy
    residual_model_choice = options.residual_model_choice
    model_level = options.zstd_level
    count = max(1, policy.coded_candidates)
    if policy.close_estimate is not None and ranked:  # near ties: the estimate cannot tell them apart
        close = min(MAX_CLOSE_CANDIDATES,
                    sum(1 for r in ranked if r[0] <= ranked[0][0] * (1.0 + policy.close_estimate)))
        # more ties than threads to code them at once: their models measured on every point, and only
        # those still near the best coded
        if close > max(count, SEARCH_THREADS):
            tied = _refine_near_ties(ranked[:close], neighbours)
            if tied is not None:
                ranked = tied + ranked[close:]
                close = sum(1 for r in tied if r[0] <= tied[0][0] * (1.0 + REFINED_CLOSE_ESTIMATE))
        count = max(count, close)

    def code(n: int, i: int, residual_model) -> _Streams:
        if residual_model is not None and residual_model_choice is True:
            residual_model = residual_model()  # the chosen model, fitted to every point
            if policy.effort <= 4:  # no trial packing: mesh prediction where a mesh is (geometric where the
                residual_model.prediction = int(neighbours is not None)  # reference is known), context coding
                if neighbours is not None and getattr(neighbours, "positions", None) is not None:
                    residual_model.geometry = SEARCH_RIDGE_EXPONENTS[0]
                rows = max(residual_model.basis.shape[1], residual_model.weights.shape[0])
                residual_model.context = int(rows <= MAX_ROWS)
            else:  # levels 5-6 the search's ridge alone, 7-9 its neighbours too where it wins
                residual_model.choose_coding(model_level, neighbours, thorough=policy.exhaustive,
                                             ridge_exponents=RIDGE_EXPONENTS if policy.effort >= 7
                                             else SEARCH_RIDGE_EXPONENTS)
            try:
                packed = residual_model.pack(model_level, neighbours)
            except ValueError:  # rows too cheap for a context block's row bound: integer blocks, as
                residual_model.context = 0  # choose_coding falls back (a large, smooth shape)
                residual_model.geometry = 0
                packed = residual_model.pack(model_level, neighbours)
            if not residual_model.within_bounds(len(packed)):
                residual_model = None
        recon = copy.copy(recons[i])  # each coding sets its own residual model and step on it
        return _code_streams(prep, candidates[i], recon, level, show_progress=(n == 0), bcc=bcc,
                             residual_model=residual_model, neighbours=neighbours,
                             estimate_blocks=policy.effort <= 6, model_level=model_level,
                             harmonic=_harmonic_weights_allowed(options),
                             threads=SEARCH_THREADS if len(jobs) == 1 else 1)

    jobs = [(n, i, residual_model) for n, (_, i, residual_model) in enumerate(ranked[:count])]
    for i in {i for _, i, _ in jobs}:
        if recons[i].low_rank is not None:
            recons[i].factored()  # computed once, before the copies share it
        if prep.bound is not None:
            candidates[i].margin(prep)  # likewise: the codings of one candidate share its margin
    return _on_search_threads(lambda job: code(*job), jobs, "vhma-code")


def _modelled_frames(recon: Reconstructor, ints: np.ndarray, G: int) -> np.ndarray:
    """The decoder's harmonic positions (F, m, 3) of every frame (no residual model), group by group."""
    return np.concatenate([recon.modelled(ints[f0:f0 + G], f0) for f0 in range(0, ints.shape[0], G)], axis=0)


@dataclass
class _Plan:
    """The quantized candidates at one coefficient step (and, below level 9, their estimated ranking)."""

    base_step: float
    exponents: np.ndarray
    candidates: list
    recons: list
    neighbours: object
    ranked: list | None = None

    @property
    def estimate(self) -> float:
        return self.ranked[0][0] if self.ranked else math.inf


def _plan(prep: _Prepared, options: EncodeOptions, base_step: float, try_rest: bool = True,
          modes: set[str] | None = None, hints: dict | None = None) -> _Plan:
    """Quantize the candidates at ``base_step`` (``modes``: only these coefficient models); below
    level 9 also rank them by estimated size (``hints``: see :func:`_rank_modelled`)."""
    timings = prep.timings
    level = options.zstd_level
    F, m, _ = prep.seq.frames.shape
    t = time.perf_counter()
    exponents, steps, W_id, candidates = _coefficient_candidates(prep, options, base_step, try_rest,
                                                                 options.group_zstd_level(3 * F * m), modes)
    recons = [Reconstructor(prep.Phi, W_id, steps, c.low_rank if c.mode == "low-rank" else None,
                            n_vertices=prep.basis.cage.n_vertices)
              for c in candidates]
    t = _timed(timings, "quantize", t)
    neighbours = prep.neighbours
    plan = _Plan(base_step, exponents, candidates, recons, neighbours)
    if not options.policy.exhaustive:
        plan.ranked = _rank_modelled(prep, options, candidates, recons, neighbours,
                                     options.residual_lattice == "bcc", level, hints)
        _timed(timings, "search", t)
    return plan


def _write(prep: _Prepared, options: EncodeOptions, plan: _Plan) -> _Coded:
    """Code one file from a plan: every candidate (level 9) or the best estimated (nothing is written)."""
    timings = prep.timings
    level = options.zstd_level
    F, m, _ = prep.seq.frames.shape
    t = time.perf_counter()
    bcc = options.residual_lattice == "bcc"
    if plan.ranked is None:
        streams = _search_streams_exhaustive(prep, options, plan.candidates, plan.recons, plan.neighbours, bcc,
                                             level)
    else:
        streams = _code_ranked(prep, options, plan.candidates, plan.recons, plan.ranked, plan.neighbours, bcc,
                               options.group_zstd_level(3 * F * m))
    best = min(streams, key=lambda s: s.size)
    if best.rbas is not None:  # the decoder must read back exactly this model (never write what it refuses)
        _check_residual_model_round_trip(best.rbas, best.residual_model, m, F, plan.neighbours,
                                         prep.basis.n_functions)
    t = _timed(timings, "streams", t)
    coded = _assemble(prep, options, plan.base_step, plan.exponents, best, bcc)
    _timed(timings, "container", t)
    return coded


def _assemble(prep: _Prepared, options: EncodeOptions, base_step: float, exponents: np.ndarray,
              best: _Streams, bcc: bool) -> _Coded:
    """The container of the chosen streams, and its report."""
    seq, cage_obj, bound = prep.seq, prep.cage, prep.bound
    F, m, _ = seq.frames.shape
    G, diagonal = prep.G, prep.diagonal
    W_hat = best.W_hat
    group_payloads = best.group_payloads
    residual_step = best.residual_step
    max_err, sq_err = best.max_err, best.sq_err
    n_groups = len(group_payloads)
    jac_error = _jacobian_error(prep.basis, prep.reference, prep.W, W_hat)

    flags = header_flags(bound is not None, bcc, prep.external_reference, options.progressive)
    header = Header(F, m, G, n_groups, cage_obj.n_vertices, cage_obj.n_faces, seq.fps,
                    bound or 0.0, residual_step, base_step, diagonal, flags)
    projector = prep.projector
    meta = {
        "encoder": f"vhma {__version__}",
        "backend": prep.basis.backend,
        "jacobian_error": diagnostic(jac_error),
        "condition_number": diagnostic(projector.condition_number if projector is not None else None),
        "reference_coding": {k: prep.ref_stats[k] for k in ("method", "bits") if k in prep.ref_stats},
        "coefficient_model": best.mode,
        "detail_rank": best.residual_model_rank,
        "metadata": {k_: Path(v).name if k_.endswith("source") and isinstance(v, str) else v  # no folders
                     for k_, v in seq.metadata.items() if isinstance(v, str | int | float)},
    }
    if options.effort != MAX_EFFORT:  # files without it were written by the exhaustive search (level 9)
        meta["effort"] = options.effort
    critical = {
        "HEAD": header.pack(), "REFS": prep.refs_payload,
        "CONN": None if prep.conn.empty() else encode_connectivity(prep.conn),
        "CAGE": prep.cage_chunk or pack_cage(cage_obj.vertices, cage_obj.faces), "QPAR": pack_qpar(exponents),
        "CBAS": best.cbas, "RBAS": best.rbas,
    }
    ancillary = [("meta", json.dumps(meta, sort_keys=True, allow_nan=False).encode())]
    if prep.provenance is not None:
        ancillary.append(("prov", json.dumps(prep.provenance, sort_keys=True, allow_nan=False).encode()))
    data, chunks = lay_out(critical, ancillary, group_payloads, G, F)
    payload = critical_size(chunks)
    check_decoder_work(header, payload, cage_obj.n_faces)  # never write a file a decoder would refuse

    chunk_bytes: dict = {}
    for kind, payload in chunks + [("IEND", b"")]:
        chunk_bytes[kind] = chunk_bytes.get(kind, 0) + len(payload) + 12
    chunk_bytes["header"] = 16
    rms = math.sqrt(sq_err / (F * m))
    report = EncodeReport(
        path="", bytes=len(data), chunk_bytes=chunk_bytes, n_frames=F, n_points=m,
        bpvf=8.0 * len(data) / (F * m), ratio_float32=(12.0 * F * m) / len(data), diagonal=diagonal,
        max_error_bound=bound, max_error=max_err, rms_error=rms,
        max_error_percent=100 * max_err / diagonal, rms_error_percent=100 * rms / diagonal,
        cage_faces=cage_obj.n_faces, basis_functions=cage_obj.n_functions,
        condition_number=float(meta["condition_number"] or 0.0), jacobian_error=jac_error,
        encode_seconds=time.perf_counter() - prep.t_start, timings=prep.timings, reference=prep.ref_stats,
        effort=options.effort, coefficient_model=best.mode)
    return _Coded(report, data)

"""The stages both encoders share: the error bound, the reference and the cage, the report.

:mod:`vhma.encoder.pipeline` (the whole sequence in memory) and :mod:`vhma.encoder.bounded` (frames
read group by group, the basis applied in point chunks, under a memory budget) code the reference,
resolve the cage, turn a bound into a residual lattice step and report what they wrote the same way;
those parts live here so that neither encoder imports the other.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from os import PathLike

import numpy as np

from vhma.basis.harmonic import HarmonicBasis
from vhma.cage.cage import Cage
from vhma.cage.generate import make_cage_with_report
from vhma.cage.policy import choose_cage
from vhma.encoder.options import MAX_EFFORT, EffortPolicy
from vhma.encoder.quantize import bcc_quantize
from vhma.encoder.reference import encode_reference, float32_holds
from vhma.encoder.search import entropy_bytes
from vhma.errors import CorruptDataError, InvalidInputError, OutsideCageError, VhmaError
from vhma.format.head import RESIDUALS_ABSOLUTE, RESIDUALS_DELTA
from vhma.format.integers import encode_ints
from vhma.format.limits import MAX_MAGNITUDE, basis_work_allowed, check_work
from vhma.format.reference import Connectivity
from vhma.format.residuals import BCC_COVERING_RADIUS
from vhma.sequence import Sequence

__all__ = ["DEFAULT_MAX_ERROR", "DEFAULT_FRAMES_PER_GROUP", "EncodeReport", "default_cage_faces",
           "reference_bits_for", "parse_error_bound", "check_reference_inside", "BASIS_RELATIVE_TOLERANCE",
           "CAGE_DRACO_BITS", "BasisWorkRefused", "check_decoder_work", "with_smaller_cages", "WORK_RETRIES",
           "WORK_RETRY_MARGIN", "coded_reference", "cage_for"]

#: the default error bound: 0.02 % of the sequence's bounding-box diagonal
DEFAULT_MAX_ERROR = "0.02%"
DEFAULT_FRAMES_PER_GROUP = 32
#: the generated cage's face budget: about one face per ten points, within these limits
CAGE_FACES_PER_POINT = 0.1
MIN_CAGE_FACES, MAX_CAGE_FACES = 100, 1000
#: above this error bound (a fraction of the bbox diagonal) the budget shrinks as
#: ``(COARSE_CAGE_BOUND / bound) ** COARSE_CAGE_EXPONENT``, to at least ``COARSE_CAGE_FLOOR`` of it
COARSE_CAGE_BOUND, COARSE_CAGE_EXPONENT, COARSE_CAGE_FLOOR = 1e-3, 0.6, 0.45


def default_cage_faces(n_points: int, relative_bound: float | None = None) -> int:
    """Face budget of the generated cage for a shape of ``n_points`` points.

    More functions lower the residual cost and raise the coefficient cost; about one face per ten
    points balances them on the corpus at the usual bounds (``vhma bench rd`` measures it). At a
    coarse bound the residuals cost little and the coefficients most, so fewer functions make the
    smaller file: above :data:`COARSE_CAGE_BOUND` the budget shrinks (see its comment).

    Parameters
    ----------
    n_points : int
        Points of the shape.
    relative_bound : float, optional
        The error bound over the frames' bbox diagonal (None: no bound, the full budget).
    """
    floor = min(MIN_CAGE_FACES, max(12, n_points // 2))  # tiny shapes: no more functions than points
    faces = min(MAX_CAGE_FACES, CAGE_FACES_PER_POINT * n_points)
    if relative_bound is not None and relative_bound > COARSE_CAGE_BOUND:
        faces *= max(COARSE_CAGE_FLOOR, (COARSE_CAGE_BOUND / relative_bound) ** COARSE_CAGE_EXPONENT)
    return int(max(floor, round(faces)))


#: relative disagreement allowed between basis evaluations on different machines and backends
BASIS_RELATIVE_TOLERANCE = 1e-9


@dataclass
class EncodeReport:
    """What :func:`encode` wrote and measured."""

    path: str
    bytes: int
    chunk_bytes: dict
    n_frames: int
    n_points: int
    bpvf: float
    ratio_float32: float
    diagonal: float
    max_error_bound: float | None
    max_error: float
    rms_error: float
    max_error_percent: float
    rms_error_percent: float
    cage_faces: int
    basis_functions: int
    condition_number: float
    jacobian_error: float
    encode_seconds: float
    timings: dict = field(default_factory=dict)
    reference: dict = field(default_factory=dict)
    #: with ``vertex_order="coder"``, the input index of each stored point (None: input order kept)
    point_order: np.ndarray | None = None
    #: the effort level (1 fastest .. 9 most thorough)
    effort: int = MAX_EFFORT
    #: the coefficient model of the file: ``direct``, ``low-rank`` or ``rest`` (no harmonic motion)
    coefficient_model: str = "direct"

    def to_dict(self) -> dict:
        """JSON-ready fields (``point_order`` becomes a flag, ``reordered``)."""
        out = asdict(self)
        out["reordered"] = out.pop("point_order") is not None
        return out


#: the default reference quantization step (Draco's, over the largest extent) as a fraction of the bound
REFERENCE_STEP_PER_BOUND = 1.0
MIN_REFERENCE_BITS, MAX_REFERENCE_BITS = 10, 16
#: at a coarse bound, at least this many reference extents' worth of the bound (``extent / bound``
#: at most ``COARSE_LEVELS``), the floor is ``COARSE_MIN_REFERENCE_BITS`` (a step of at most an
#: eighth of the bound): the reference's bytes are then a large part of a small file (measured on
#: the corpus at coarse bounds, where 9 bits beat 10 on most files; at finer bounds they cost more in
#: residuals than they save, and 8 bits moves too many points of one quantization cell apart)
COARSE_LEVELS, COARSE_MIN_REFERENCE_BITS = 64, 9


def reference_bits_for(reference: np.ndarray, bound: float) -> int:
    """Draco bits for the reference when residuals keep every point within ``bound``: the fewest whose
    step (the largest extent over ``2**bits - 1``) is at most ``REFERENCE_STEP_PER_BOUND * bound``,
    and at least :data:`MIN_REFERENCE_BITS` (:data:`COARSE_MIN_REFERENCE_BITS` at a coarse bound).

    A coarser reference costs residual bits, a finer one reference bits; the constant balances them
    on the corpus sequences (``vhma bench rd``).
    """
    extent = float(np.ptp(np.asarray(reference, dtype=np.float64), axis=0).max(initial=0.0))
    levels = extent / (REFERENCE_STEP_PER_BOUND * bound) + 1.0
    bits = math.ceil(math.log2(levels)) if math.isfinite(levels) and levels > 1 else MIN_REFERENCE_BITS
    floor = COARSE_MIN_REFERENCE_BITS if extent <= COARSE_LEVELS * bound else MIN_REFERENCE_BITS
    return int(min(MAX_REFERENCE_BITS, max(floor, bits)))


def parse_error_bound(value, diagonal: float) -> float:
    """An absolute error bound from a float, or a string ``"0.02%"`` (of the bbox diagonal) or ``"0.001"``."""
    if isinstance(value, str):
        text = value.strip()
        try:
            if text.endswith("%"):
                bound = float(text[:-1]) / 100.0 * diagonal
            else:
                bound = float(text)
        except ValueError:
            raise InvalidInputError(f"invalid error bound {value!r} (use e.g. 0.02% or 0.001)") from None
    else:
        bound = float(value)
    if not math.isfinite(bound) or bound <= 0:
        raise InvalidInputError(f"the error bound must be positive, got {value!r}")
    if not 1 / MAX_MAGNITUDE <= bound <= MAX_MAGNITUDE:
        raise InvalidInputError(f"the error bound {value!r} is outside the format's range "
                                f"{1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}")
    return bound


def _check_magnitudes(seq: Sequence) -> None:
    """Refuse what the format cannot store: coordinates beyond +-1e30, fps outside 1e-30..1e30."""
    for name, arr in (("reference", seq.reference[None]), ("frames", seq.frames)):
        big = np.abs(arr).max(axis=2) > MAX_MAGNITUDE
        if big.any():
            f, p = (int(v[0]) for v in np.nonzero(big))
            where = f"point {p}" if name == "reference" else f"frame {f}, point {p}"
            raise InvalidInputError(f"coordinate beyond +-{MAX_MAGNITUDE:g} in {name} at {where}")
    if not 1 / MAX_MAGNITUDE <= seq.fps <= MAX_MAGNITUDE:
        raise InvalidInputError(f"fps {seq.fps} is outside {1 / MAX_MAGNITUDE:g}..{MAX_MAGNITUDE:g}")


def _resolve_cage(cage, seq: Sequence, reference: np.ndarray, cage_faces: int | None,
                  policy: EffortPolicy | None = None) -> Cage:
    """The cage given, or one generated for the reference (``policy``: the effort policy's
    ``cage_resolution``, ``cage_handoff`` and quick grid; None: the generator's defaults)."""
    if isinstance(cage, Cage):
        return cage
    if isinstance(cage, str | PathLike):
        return Cage.load(cage)
    if cage is not None:
        vertices, faces = cage
        return Cage(vertices, faces)
    max_faces = int(cage_faces or default_cage_faces(reference.shape[0]))
    shape = Sequence(reference[None], reference=reference, faces=seq.faces, tets=seq.tets,
                     polygons=seq.polygons, components=seq.components)
    options: dict = {}
    resolution = None if policy is None else policy.cage_resolution
    handoff = None if policy is None else policy.cage_handoff
    quick_resolution = None if policy is None else policy.quick_cage_resolution(max_faces)
    if resolution is not None:  # a coarser envelope grid than the generator's default (lower efforts)
        default = int(np.clip(7.0 * np.sqrt(max_faces), 90, 220))
        if resolution < default:
            options["resolution"] = resolution
    if handoff is not None:  # a quick decimation closer to the budget (lower efforts)
        options["handoff"] = int(np.ceil(handoff * max_faces))
        if quick_resolution is not None:  # a finer grid first, where it decimates quickly
            try:
                quick, report = make_cage_with_report(shape, max_faces=max_faces, resolution=quick_resolution,
                                                      handoff=options["handoff"], quick=True, max_attempts=1)
            except VhmaError:
                pass
            else:
                if not report.bounding_box:
                    return quick
    return choose_cage(shape, max_faces=max_faces, **options).cage


def _code_reference(seq: Sequence, method: str, bits: int, order: str = "input"):
    """``(REFS payload, decoded reference, CONN connectivity, stats, seq, permutation)`` for a shape.

    ``CONN`` carries whatever connectivity the chosen reference coding does not. With ``order="coder"``
    and a plain triangle mesh, the points may come back in Draco's order: then ``seq`` is the input
    with its points in that order (its faces Draco's) and ``permutation`` the input index of each
    file point; otherwise ``seq`` is the input and ``permutation`` None.
    """
    if order not in ("input", "coder"):
        raise InvalidInputError(f"unknown vertex order '{order}' (input or coder)")
    plain_mesh = (seq.faces is not None and seq.tets is None and seq.polygons is None
                  and seq.components is None)
    payload, reference, faces_carried, stats, perm = encode_reference(
        seq.reference, seq.faces, method=method, bits=bits, order=order if plain_mesh else "input")
    if perm is not None:
        inverse = np.empty_like(perm)
        inverse[perm] = np.arange(perm.size)
        seq = seq.replace(frames=seq.frames[:, perm], reference=seq.reference[perm], faces=inverse[seq.faces])
    conn = Connectivity(faces=None if faces_carried else seq.faces, tets=seq.tets, polygons=seq.polygons,
                        components=seq.components)
    return payload, reference, conn, stats, seq, perm


def _residual_block(r: np.ndarray, level: int, estimate: bool = False, trial_level: int | None = None,
                    range_coded: bool = True) -> tuple[int, bytes]:
    """``(residual mode, integer block)`` of a group's lattice integers (n, m, 3): absolute or temporal
    delta, the smaller (with ``estimate``, the one of smaller order-0 entropy, coded alone);
    ``trial_level`` and ``range_coded``: see :func:`vhma.format.integers.encode_ints`."""
    if r.shape[0] < 2:
        return RESIDUALS_ABSOLUTE, encode_ints(r, level, range_coded, trial_level)
    delta = np.diff(r, axis=0, prepend=0)
    if estimate:
        if entropy_bytes(delta) < entropy_bytes(r):
            return RESIDUALS_DELTA, encode_ints(delta, level, range_coded, trial_level)
        del delta
        return RESIDUALS_ABSOLUTE, encode_ints(r, level, range_coded, trial_level)
    coded_delta = encode_ints(delta, level, range_coded, trial_level)
    del delta
    absolute = encode_ints(r, level, range_coded, trial_level)
    return (RESIDUALS_DELTA, coded_delta) if len(coded_delta) < len(absolute) else (RESIDUALS_ABSOLUTE, absolute)


def timed(timings: dict, key: str, t0: float) -> float:
    """Add the time since ``t0`` to ``timings[key]``; returns now."""
    now = time.perf_counter()
    timings[key] = timings.get(key, 0.0) + now - t0
    return now


def coded_reference(seq: Sequence, options, bound: float | None, timings: dict, t0: float):
    """``(refs_payload, reference, conn, ref_stats, seq, point_order, now)``: what
    :func:`_code_reference` returns at the options' method and bits (``timings`` gains ``reference``)."""
    method = "external" if options.external_reference else options.reference_coding
    reference_bits = options.reference_bits
    if reference_bits is None:
        reference_bits = reference_bits_for(seq.reference, bound) if options.residuals else 16
    coded = _code_reference(seq, method, reference_bits, options.vertex_order)
    return (*coded, timed(timings, "reference", t0))


def cage_for(seq: Sequence, reference: np.ndarray, cage, options, bound: float | None, diagonal: float,
             timings: dict, t0: float) -> tuple[Cage, float]:
    """``(cage, now)``: the single-precision cage :func:`_resolve_cage` settles on for the decoded
    ``reference`` (a generated one at the options' budget, or this bound's) (``timings`` gains ``cage``).

    Both encoders code the reference (:func:`coded_reference`) and then make the cage; work that
    needs no cage can begin between the two.
    """
    faces = options.cage_faces
    if faces is None and cage is None:  # the generated cage's budget, for this bound
        faces = default_cage_faces(reference.shape[0], None if bound is None else bound / diagonal)
    cage_obj = _single_precision(_resolve_cage(cage, seq, reference, faces, options.policy))
    return cage_obj, timed(timings, "cage", t0)


def _single_precision(cage: Cage) -> Cage:
    """The cage with its vertices rounded to float32 (stored in half the bytes), when still valid.

    The basis is evaluated at the rounded cage, so the error bound is unaffected; containment is
    checked afterwards as for any cage.
    """
    rounded = cage.vertices.astype(np.float32).astype(np.float64)
    if np.array_equal(rounded, cage.vertices) or not float32_holds(cage.vertices):
        return cage  # exact already, or too far from the origin for its size to keep its shape
    try:
        return Cage(rounded, cage.faces)
    except InvalidInputError:
        return cage


#: Draco quantization bits tried for the stored cage, coarsest first
CAGE_DRACO_BITS = (14, 16, 18, 20)


def _inside(values: np.ndarray, n_vertices: int) -> np.ndarray:
    """:meth:`HarmonicBasis.inside` from the basis values: the vertex functions sum above 0.5."""
    return values[:, :n_vertices].sum(axis=1) > 0.5


def check_reference_inside(basis: HarmonicBasis, points: np.ndarray, what: str = "points",
                 values: np.ndarray | None = None) -> None:
    """Raise :class:`OutsideCageError` naming how many and which points are not strictly inside.

    ``values`` (the basis at ``points``, where already evaluated) spares a second evaluation.
    """
    inside = basis.inside(points) if values is None else _inside(values, basis.cage.n_vertices)
    if not inside.all():
        bad = np.flatnonzero(~inside)
        first = ", ".join(f"{int(i)} at {np.array2string(points[i], precision=4)}" for i in bad[:3])
        raise OutsideCageError(
            f"{bad.size} of {points.shape[0]} {what} lie outside the cage (first: {first}); "
            "use a larger cage or let vhma generate one (--cage-faces N)"
        )


def _coefficient_exponents(Phi: np.ndarray) -> np.ndarray:
    """Per-function step exponents: step_j = base * 2**-e_j with 2**e_j ~ max_i |Phi_ij|.

    The peak is ``max(max_i Phi_ij, -min_i Phi_ij)``: two reductions, no copy of ``Phi``.
    """
    return exponents_of_peaks(np.maximum(Phi.max(axis=0), -Phi.min(axis=0)))


def exponents_of_peaks(peak: np.ndarray) -> np.ndarray:
    """The step exponents of :func:`_coefficient_exponents` from each function's peak ``max_i |Phi_ij|``
    (accumulated chunk by chunk where the matrix is never held whole)."""
    peak = np.array(peak, dtype=np.float64)
    peak[peak == 0] = 1.0
    return np.clip(np.round(np.log2(peak)), -100, 100).astype(np.int64)


#: significant digits kept of the diagnostics a file's ``meta`` records (condition number, Jacobian error)
DIAGNOSTIC_DIGITS = 4


def diagnostic(value: float | None) -> float | None:
    """A diagnostic figure as ``meta`` stores it: rounded to :data:`DIAGNOSTIC_DIGITS` significant digits.

    The figures come from floating-point reductions whose last bits depend on the BLAS kernels of the
    machine that encodes (they differ between CPUs at about 1e-10 relative); rounded, the same input
    gives the same file bytes on every machine, as the rest of the file already is.

    Parameters
    ----------
    value : float or None
        The figure; ``None`` stays ``None``.

    Returns
    -------
    float or None
        ``value`` rounded to :data:`DIAGNOSTIC_DIGITS` significant digits.
    """
    return None if value is None else float(f"{float(value):.{DIAGNOSTIC_DIGITS}g}")


def _jacobian_error(basis: HarmonicBasis, reference: np.ndarray, W: np.ndarray, W_hat: np.ndarray) -> float:
    """Relative RMS Jacobian error caused by coefficient quantization, at up to 256 reference points."""
    idx = np.linspace(0, reference.shape[0] - 1, min(256, reference.shape[0])).astype(int)
    G = basis.gradients(reference[idx])  # (n, a, 3)
    frames = np.linspace(0, W.shape[0] - 1, min(8, W.shape[0])).astype(int)
    # the Jacobians J[f, n, k, j] = sum_a G[n, a, j] W[f, a, k] as one product: rows (n, j), columns (f, k)
    n, a, _ = G.shape
    rows = np.ascontiguousarray(G.transpose(0, 2, 1)).reshape(3 * n, a)

    def columns(V: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(V.transpose(1, 0, 2)).reshape(a, -1)

    denom = float(np.linalg.norm(rows @ columns(W[frames])))
    return float(np.linalg.norm(rows @ columns(W_hat[frames] - W[frames])) / denom) if denom > 0 else 0.0


def _lattice_ints(R: np.ndarray, step: float, bcc: bool) -> np.ndarray:
    """Integer coordinates of the nearest lattice points (body-centred cubic or cube) to R (..., 3)."""
    return bcc_quantize(R, step) if bcc else np.round(R / step).astype(np.int64)


def _residual_step(bound: float, margin: float, bcc: bool) -> float:
    # body-centred cubic lattice: covering radius sqrt(5)/4 of its cell; cube lattice: sqrt(3)/2
    return (bound - margin) / (BCC_COVERING_RADIUS if bcc else math.sqrt(3.0) / 2.0)


class BasisWorkRefused(InvalidInputError):
    """A file whose basis evaluation (points x functions) its critical bytes do not justify (spec 3):
    a small file of many points on a large cage, as a coarse bound makes."""

    def __init__(self, message: str, n_points: int, n_functions: int, cage_faces: int, payload: int) -> None:
        super().__init__(message)
        self.n_points, self.n_functions, self.cage_faces, self.payload = n_points, n_functions, cage_faces, payload

    def smaller_budget(self) -> int:
        """A cage face budget whose functions the same payload would justify, with a margin (the
        functions grow with the faces, about in proportion)."""
        allowed = basis_work_allowed(self.payload) / self.n_points
        return int(WORK_RETRY_MARGIN * self.cage_faces * allowed / self.n_functions)


#: a generated cage too large for the basis work limit is made again at this fraction of the face
#: budget the file's payload would justify (the smaller file of a smaller cage justifies less)
WORK_RETRY_MARGIN = 0.85
#: and at most this many times
WORK_RETRIES = 3


def check_decoder_work(header, payload: int, cage_faces: int) -> None:
    """Refuse a file a decoder's work limits would refuse (spec 3; degenerate, extremely compressible
    input): :class:`BasisWorkRefused` where the basis evaluation is what they refuse (a smaller cage
    mends it), :class:`InvalidInputError` otherwise (fewer frames per group)."""
    try:
        check_work(header, payload)
    except CorruptDataError as exc:
        if header.n_points * header.n_functions > basis_work_allowed(payload):
            raise BasisWorkRefused(f"this input would make a file the decoder refuses ({exc}); use a smaller "
                                   "cage (--cage-faces) or a tighter error bound", header.n_points,
                                   header.n_functions, cage_faces, payload) from None
        raise InvalidInputError(f"this input would make a file the decoder refuses ({exc}); "
                                "use fewer frames per group") from None


def with_smaller_cages(encode_once, options, cage, stacklevel: int = 2):
    """``encode_once(options)``, again with a smaller generated cage while the decoder's basis work
    limit refuses its file (:class:`BasisWorkRefused`), each retry's budget from the latest refusal,
    at most :data:`WORK_RETRIES` times, each with a one-line warning (``stacklevel`` names the
    caller's frame). A cage the caller gave or sized is kept: its refusal is the error."""
    chosen = cage is not None or options.cage_faces is not None
    for attempt in range(WORK_RETRIES + 1):
        try:
            return encode_once(options)
        except BasisWorkRefused as exc:
            budget = exc.smaller_budget()
            if chosen or attempt == WORK_RETRIES or budget < 4:
                raise InvalidInputError(str(exc)) from None
            warnings.warn(f"a {exc.cage_faces}-face cage needs more basis work than this file's {exc.payload} "
                          f"bytes justify to a decoder: a cage of at most {budget} faces instead",
                          stacklevel=stacklevel)
            options = replace(options, cage_faces=budget)
    raise AssertionError("unreachable")

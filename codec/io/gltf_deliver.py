"""glTF 2.0 export as a deliverable: the decoded animation as K low-rank morph targets, with the source's
static parts (``vhma decode x.vhma -o y.glb --like SOURCE.glb``).

Animation
---------
The frames' displacements from the reference, ``X = frames - reference`` (F, 3m), are factorised as
``X ~ U_K T_K``; the K rows of ``T_K`` become K morph targets and ``U_K`` the F x K weights of one
``weights`` channel keyed at the frame times (the source clip's key times when the file records them,
else ``i / fps``), so the file grows with F x K + K x m rather than F x F and F x m. Each target is
stored as normalized 8- or 16-bit integers scaled to its own largest value (the scale goes into its
weights), or float32 where integers cannot meet the tolerance; the base positions as float32. K is the
smallest rank (within :data:`RANK_PRECISION`; and the fewest bits) for which every point of every
frame, as a viewer computes it (float32 included), is within the tolerance of the frames compared
with: the source's own bake at the same times, within the file's bound, when a source is given and the
decoded frames are within the bound of it (the end-to-end guarantee); otherwise the decoded frames,
within ``tolerance``.

Against a source's bake the rank-K fit is not the plain truncated SVD of the decoded frames: those
carry the residuals' quantization noise at nearly the full bound, which no low rank follows, so the
plain fit needs K close to F. It is the rank-K displacement nearest the decoded frames whose every
point lies within :data:`FIT_FRACTION` of the bound of the bake (alternating projections: the best
rank-K fit, then the points beyond that radius moved back onto it, until every point is inside); the
rest of the bound is left to the targets' quantization, and the result is checked as above. The
search over K skips the ranks that provably cannot fit (their best fit of the frames is farther, in
the Frobenius norm, than every point within the bound allows) and gives a rank up once its worst point
stops coming in fast enough to reach the bound in the rounds left.

Vertices (``weld=True``, with a source): vertices equal in everything the source stores of them
(position, morph targets, joints and weights, normals, texture coordinates, colours) are the same point
of every frame and are written once, the triangles re-indexed onto them (a non-indexed source such as
Fox.glb repeats every corner).

Static parts (``like=``)
------------------------
Given the glTF the animation was encoded from, each of its drawn primitives (one component of the
decoded frames, in the reader's order) keeps its node and mesh names, material, texture
coordinates, vertex colours and indices; materials, textures, samplers and images (embedded in the
output) are copied. The skeleton is not: frames are world-space positions, so the nodes carry no
transform but the shared quantization scale. Normals are the source's, posed per frame as a viewer
poses them (skinning, morph normals, node rotation) and stored as morph normals on the first of the
same K weights (a least-squares fit, 8-bit): the fewest leading targets that keep every normal of every
frame within :data:`NORMAL_TOLERANCE_DEGREES` of the source's; the other targets' NORMAL is an accessor
without a bufferView (all zero, no bytes). Tangents are left out (they would not follow the
deformation).

Writing needs no third-party package; ``compress="meshopt"`` compresses the morph targets and weights
with ``EXT_meshopt_compression`` through the ``meshopt`` binding.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import mimetypes
import struct
import warnings
from os import PathLike
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError
from vhma.io.atomic import atomic_write
from vhma.io.gltf import (
    GltfDocument,
    _animated_state,
    _channels,
    _decode_draco,
    _evaluate,
    _normalise_skin_weights,
    _pick_animation,
    _pose,
)
from vhma.io.gltf import _Scene as Scene
from vhma.io.gltf_write import _component_names, _primitive_ranges, _version
from vhma.progress import Progress
from vhma.sequence import Sequence

__all__ = ["write_deliverable", "DeliveryReport", "low_rank_targets", "bake_at", "weld_index"]

_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _BYTE, _SHORT, _UINT, _USHORT = 5126, 5120, 5122, 5125, 5123
_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942
#: relative float32 rounding a viewer adds when it sums base and targets (a few ulps of the magnitude)
_F32 = 4 * float(np.finfo(np.float32).eps)
#: extensions of the source kept with its materials and textures
_MATERIAL_PREFIXES = ("KHR_materials_", "KHR_texture_", "EXT_texture_")


@dataclasses.dataclass
class DeliveryReport:
    """What :func:`write_deliverable` wrote."""

    path: str
    bytes: int
    frames: int
    points: int
    points_written: int  # fewer than ``points`` where identical vertices were merged
    targets: int  # morph targets of all meshes together
    target_bits: int  # the most bits a target value takes (8 or 16: normalized integers; 32: float32)
    targets_8bit: int
    max_error: float
    tolerance: float
    compared_with: str
    normals: bool
    normal_targets: int  # morph targets that carry morph normals (the others' are all zero)
    normal_max_degrees: float | None  # the largest angle of an exported normal from the source's posed one
    materials: int
    images: int
    duration_seconds: float
    meshes_animated: int = 1  # meshes with morph targets (each primitive its own targets and weights)
    normal_only_targets: int = 0  # targets that move no point, for the normals the others leave off

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---- the source -----------------------------------------------------------------------------------


def bake_at(path: str | PathLike, animation, times: np.ndarray):
    """``(frames (F, m, 3), normals (F, m, 3) or None, doc, prims)`` of a glTF clip at ``times`` (s).

    The same evaluation as :func:`vhma.io.gltf.read_gltf` (skin weights normalised as viewers do),
    at the given times; normals posed the same way (linear part only), unit length, where every
    primitive has them.
    """
    doc = GltfDocument(Path(path))
    scene = Scene(doc)
    prims = scene.primitives()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _normalise_skin_weights(prims, doc.path.name)
    _, anim = _pick_animation(doc, animation)
    channels = _channels(doc, anim) if anim is not None else []
    times = np.asarray(times, dtype=np.float64)
    frames = _evaluate(doc, scene, prims, channels, times)
    normals = _posed_normals(doc, scene, prims, channels, times)
    return frames, normals, doc, prims


def _source_attributes(doc: GltfDocument, p) -> dict[str, np.ndarray]:
    """The primitive's vertex attributes other than positions and skinning, as float arrays."""
    prim = doc.gltf.meshes[p.mesh].primitives[p.primitive]
    draco = (prim.extensions or {}).get("KHR_draco_mesh_compression")
    out: dict[str, np.ndarray] = {}
    if draco is not None:
        _, _, data = _decode_draco(doc, draco, f"{doc.path.name}: {p.name}")
        for name, values in data.items():
            out[name] = np.asarray(values, dtype=np.float64).reshape(p.positions.shape[0], -1)
    else:
        attrs = prim.attributes
        names = ["NORMAL"] + [f"TEXCOORD_{i}" for i in range(8)] + [f"COLOR_{i}" for i in range(8)]
        for name in names:
            index = getattr(attrs, name, None)
            if index is not None:
                out[name] = doc.accessor(index)
    return {k: v for k, v in out.items() if k == "NORMAL" or k.startswith(("TEXCOORD_", "COLOR_"))}


def _normal_targets_of(doc, p) -> np.ndarray | None:
    prim = doc.gltf.meshes[p.mesh].primitives[p.primitive]
    if not prim.targets:
        return None
    out = []
    for tgt in prim.targets:
        index = tgt.get("NORMAL") if isinstance(tgt, dict) else getattr(tgt, "NORMAL", None)
        out.append(np.zeros_like(p.positions) if index is None else doc.accessor(index))
    return np.stack(out)


def _posed_normals(doc, scene, prims, channels, times) -> np.ndarray | None:

    normals = []
    for p in prims:
        if p.mesh is None:
            return None
        attrs = _source_attributes(doc, p)
        if "NORMAL" not in attrs or attrs["NORMAL"].shape != p.positions.shape:
            return None
        normals.append((p, attrs["NORMAL"]))
    t, r, s, anim_weights = _animated_state(doc, scene, prims, channels, times)
    glob = scene.globals(t, r, s)
    parts = []
    for p, n in normals:
        targets = _normal_targets_of(doc, p) if p.targets is not None else None
        as_points = dataclasses.replace(p, positions=n, targets=targets)
        origin = dataclasses.replace(p, positions=np.zeros_like(n),
                                     targets=None if targets is None else np.zeros_like(targets))
        w = anim_weights.get(p.node)
        posed = _pose(doc, as_points, glob, w, times.size) - _pose(doc, origin, glob, w, times.size)
        length = np.linalg.norm(posed, axis=2, keepdims=True)
        parts.append(posed / np.where(length > 0, length, 1.0))
    return np.concatenate(parts, axis=1)


# ---- the factorisation ----------------------------------------------------------------------------


def _quantized(values: np.ndarray, bits: int) -> tuple[np.ndarray, float]:
    """Normalized signed integers of ``values`` and the scale they were divided by (the largest |value|);
    ``bits=32``: float32 values, scale 1."""
    if bits == 32:
        return values.astype(np.float32), 1.0
    scale = float(np.max(np.abs(values))) if values.size else 0.0
    if scale == 0.0:
        return np.zeros(values.shape, dtype=np.int8 if bits == 8 else np.int16), 0.0
    limit = 2 ** (bits - 1) - 1
    q = np.rint(values / scale * limit).astype(np.int8 if bits == 8 else np.int16)
    return q, scale


def _dequantized(q: np.ndarray, bits: int) -> np.ndarray:
    """What a viewer reads: ``max(q / (2^(b-1) - 1), -1)`` for normalized integers, float32 as is."""
    if bits == 32:
        return q.astype(np.float64)
    return np.maximum(q.astype(np.float64) / (2 ** (bits - 1) - 1), -1.0)


def _combine(weights: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """``sum_k weights[f, k] targets[k]`` (F, m, 3) in float64, as one matrix product (einsum's own
    loop for this contraction does not use BLAS: tens of times slower on clips of thousands of frames)."""
    k, m = targets.shape[:2]
    w = np.asarray(weights, dtype=np.float64)
    return (w @ np.asarray(targets, dtype=np.float64).reshape(k, m * 3)).reshape(w.shape[0], m, 3)


#: with a source bake to keep within, the low-rank fit is drawn into this fraction of the tolerance
#: (the rest is left to the targets' quantization)
FIT_FRACTION = 0.75
#: most rounds of the fit's alternating projections (low rank / within the bound of the bake) per rank
FIT_ROUNDS = 60
#: the rank search stops once the rank that fits is within this fraction of the highest that does not
#: (1/16: exact below 32 targets; each further bisection step of a long clip costs a fit of its own)
RANK_PRECISION = 16
#: fits of more than this many values times rank (frames x points x 3 x K) show their rounds on a terminal
_LONG_FIT = 1 << 30
#: the rounds over which the fit's pace is judged: a rank whose worst point would not come within the
#: radius in the rounds left at that pace is given up
STALL_ROUNDS = 5


class _Leading:
    """The leading singular vectors of a displacement matrix ``disp`` (F, n), from its F x F Gram matrix
    (F is the small side here), computed once for every rank asked."""

    def __init__(self, disp: np.ndarray) -> None:
        self.disp = disp
        values, vectors = np.linalg.eigh(disp @ disp.T)
        order = np.argsort(values)[::-1]
        self.vectors = vectors[:, order]
        energy = np.maximum(values[order], 0.0)
        #: ``tails[k]``: the Frobenius norm of ``disp`` less its best rank-``k`` approximation (k = 0..F)
        self.tails = np.sqrt(np.maximum(np.concatenate([np.cumsum(energy[::-1])[::-1], [0.0]]), 0.0))

    def __call__(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(U (F, k) orthonormal, T (k, n) = U^T disp)``: the best rank-``k`` approximation ``U T``."""
        u = self.vectors[:, :k]
        return u, u.T @ self.disp


def _principal(u: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same product ``U T`` with the rows of ``T`` along its principal axes, largest first."""
    values, r = np.linalg.eigh(t @ t.T)
    r = r[:, np.argsort(values)[::-1]]
    return u @ r, r.T @ t


def _within(frames, base, compare, leading: _Leading, k: int, radius: float, start=None):
    """A rank-``k`` displacement ``(U, T)`` near ``frames`` whose every point is within ``radius`` of
    ``compare``, by alternating projections (a rank-``k`` fit; points beyond ``radius`` moved back onto
    it), starting from the best rank-``k`` fit of ``frames`` (``leading``); that plain fit where the
    rounds do not reach it. Each round refines the subspace by one step of subspace iteration from the
    last one (two products with the frames), so a round costs ``O(F n k)``, not a decomposition.
    ``start``: a fit of a higher rank that reached the radius, whose leading ``k`` principal rows (and
    columns) the rounds start from instead (nearer a fit of rank ``k`` than the frames' own). Returns
    ``(U, T, whether every point is within the radius)``."""
    n_frames = frames.shape[0]
    u, t = first = leading(k)
    if start is not None:
        u, t = start[0][:, :k], start[1][:k]
    history: list[float] = []
    # a long clip's rounds take seconds each: on a terminal, a bar over them (its ETA the most they take)
    shown = frames.size * k > _LONG_FIT
    with Progress(FIT_ROUNDS if shown else 0, f"glTF deliverable: rank {k}", unit="round") as bar:
        for done in range(FIT_ROUNDS):
            fit = base[None] + (u @ t).reshape(frames.shape)
            offset = fit - compare
            dist = np.linalg.norm(offset, axis=2)
            history.append(float(dist.max()))
            if history[-1] <= radius:
                return (*_principal(u, t), True)
            if len(history) > STALL_ROUNDS:
                # the largest distance at its pace over the last rounds would not reach the radius in the
                # rounds left: this rank does not fit (rounds that barely move the worst point cost alike)
                pace = (history[-1 - STALL_ROUNDS] - history[-1]) / STALL_ROUNDS
                if history[-1] - pace * (FIT_ROUNDS - done - 1) > radius:
                    break
            pull = np.where(dist > radius, 0.95 * radius / np.where(dist > 0, dist, 1.0), 1.0)
            disp = (compare + offset * pull[..., None] - base[None]).reshape(n_frames, -1)
            u, _ = np.linalg.qr(disp @ (disp.T @ u))
            t = u.T @ disp
            bar.update()
    return (*first, False)


def _one_blas_thread():
    """A context holding BLAS to one thread where threadpoolctl is installed: the fit's products are
    small, and several threads on them mostly wait for each other."""
    import contextlib

    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")


def low_rank_targets(frames: np.ndarray, reference: np.ndarray, compare: np.ndarray, tolerance: float,
                     max_rank: int | None = None):
    """The smallest K (and target bits) whose quantized morph-target animation is within ``tolerance``.

    The K targets are the best rank-K fit of ``frames``' displacements from ``reference``. When
    ``compare`` is not ``frames`` (a source's bake), the fit is the rank-K one nearest ``frames`` with
    every point within ``FIT_FRACTION * tolerance`` of ``compare`` where alternating projections find
    one (the decoded frames carry their residuals' noise, which a low rank cannot follow; the bake
    says where the bound leaves room to smooth it), else the plain fit.

    Returns
    -------
    dict
        ``rank``, ``bits`` per target (8 or 16: normalized integers; 32: float32), ``targets`` (K arrays (m, 3)),
        ``scales`` (K,), ``weights`` (F, K) float32 (each target's scale folded in), ``base`` (m, 3)
        float32, ``error`` (the largest distance of a reconstructed point from ``compare``).
    """
    with _one_blas_thread():
        return _low_rank_targets(frames, reference, compare, tolerance, max_rank)


def _low_rank_targets(frames, reference, compare, tolerance, max_rank):
    n_frames, m = frames.shape[:2]
    base = reference.astype(np.float32)
    base64 = base.astype(np.float64)
    disp = (frames - base64[None]).reshape(n_frames, -1)
    projected = compare is not frames
    magnitude = float(np.max(np.abs(frames))) if frames.size else 0.0
    slack = _F32 * magnitude
    limit = min(max_rank or n_frames, n_frames, disp.shape[1])
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    leading = _Leading(disp)
    # a rank-k animation within ``tolerance`` of every point of ``compare`` is within sqrt(F m) tolerance of
    # it in the Frobenius norm, so within that plus |frames - compare| of the frames: no rank whose best
    # fit of the frames is farther can fit (ranks below the first that may are not tried)
    apart = float(np.linalg.norm(frames - compare)) if projected else 0.0
    reach = np.sqrt(n_frames * m) * tolerance + apart
    possible = np.flatnonzero(leading.tails[: limit + 1] <= reach)
    first = int(possible[0]) if possible.size else limit + 1

    reached: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # ranks whose rounds reached the radius

    def factors(k: int):
        if k not in cache:
            if projected and k:
                above = [j for j in reached if j > k]
                start = reached[min(above)] if above else None
                u, t, inside = _within(frames, base64, compare, leading, k, FIT_FRACTION * tolerance, start)
                cache[k] = u, t
                if inside:
                    reached[k] = u, t
            else:
                cache[k] = leading(k)
        return cache[k]

    def build(k: int, bits: int):
        u, t = factors(k)
        targets = t.reshape(k, m, 3)
        qs, scales = zip(*(_quantized(v, bits) for v in targets)) if k else ((), ())
        scales = np.asarray(scales, dtype=np.float64)
        weights = (u * scales[None]).astype(np.float32)
        recon = base64[None] + _combine(weights, np.stack([_dequantized(q, bits) for q in qs])) if k else \
            np.broadcast_to(base64, frames.shape)
        error = float(np.max(np.linalg.norm(recon - compare, axis=2))) + slack
        return {"rank": k, "bits": [bits] * k, "targets": list(qs), "scales": scales, "weights": weights,
                "base": base, "error": error, "recon": recon, "values": targets, "u": u}

    def fits(k: int):
        if k < first:
            return None
        for bits in (8, 16, 32):
            result = build(k, bits)
            if result["error"] <= tolerance:
                return result
        return None

    def fewer_bits(result):
        """Targets with the smallest weights first, each stored in fewer bits while the tolerance holds."""
        recon = np.array(result["recon"])
        w = result["weights"].astype(np.float64)
        values, u = result.pop("values"), result.pop("u")
        for i in np.argsort(np.abs(w).max(axis=0)):
            for bits in (8, 16):
                if bits >= result["bits"][i]:
                    break
                q, scale = _quantized(values[i], bits)
                weight = (u[:, i] * scale).astype(np.float32)
                trial = recon + (weight.astype(np.float64)[:, None, None] * _dequantized(q, bits)[None]
                                 - w[:, i, None, None] * _dequantized(result["targets"][i], result["bits"][i])[None])
                error = float(np.max(np.linalg.norm(trial - compare, axis=2))) + slack
                if error <= tolerance:
                    recon, result["error"] = trial, error
                    result["targets"][i], result["bits"][i] = q, bits
                    result["weights"][:, i], w[:, i] = weight, weight
                    result["scales"][i] = scale
                    break
        result.pop("recon")
        return result

    if first == 0 and (found := fits(0)) is not None:
        for key in ("recon", "values", "u"):
            found.pop(key)
        return found
    # doubling from the first rank that may fit, then bisection on the smallest rank that fits
    lo, hi, best = max(first - 1, 0), max(first, 1), None
    while hi < limit and (best := fits(hi)) is None:
        lo, hi = hi, min(2 * hi, limit)
    if best is None:
        best = fits(limit)
        if best is None:
            result = build(limit, 32)
            raise InvalidInputError(
                f"no morph-target animation of rank <= {limit} is within {tolerance:.4g} "
                f"(the closest is {result['error']:.4g} away)")
        lo, hi = lo, limit
    while hi - lo > max(1, hi // RANK_PRECISION):
        mid = (lo + hi) // 2
        result = fits(mid)
        if result is not None:
            best, hi = result, mid
        else:
            lo = mid
    return fewer_bits(best)


def _normal_fit(normals: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit base normals and K morph normals on ``weights``: ``N_f ~ N_base + sum_k w_fk T_k``, least
    squares; ``N_base`` is the fit at zero weights (the reference pose), normalized as NORMAL must be."""
    n_frames, m = normals.shape[:2]
    k = weights.shape[1]
    flat = normals.reshape(n_frames, -1)
    design = np.column_stack([np.ones(n_frames), weights.astype(np.float64)])
    coef, *_ = np.linalg.lstsq(design, flat, rcond=None)
    base = coef[0].reshape(m, 3)
    length = np.linalg.norm(base, axis=1, keepdims=True)
    fallback = normals.mean(axis=0)
    base = np.where(length > 1e-6, base / np.where(length > 0, length, 1.0), fallback)
    length = np.linalg.norm(base, axis=1, keepdims=True)
    base = np.where(length > 1e-6, base / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    if k == 0:
        return base, np.zeros((0, m, 3))
    fit, *_ = np.linalg.lstsq(weights.astype(np.float64), flat - base.reshape(1, -1), rcond=None)
    return base, fit.reshape(k, m, 3)


#: morph normals go on the fewest leading targets for which every posed normal of every frame is within
#: this many degrees of the source's (the others get an all-zero NORMAL, which costs no bytes)
NORMAL_TOLERANCE_DEGREES = 3.0


def _normal_sigma(targets: np.ndarray) -> float:
    """The node scale that keeps morph normals ``targets`` within [-1, 1] (their weights divided by it)."""
    largest = float(np.max(np.abs(targets))) if targets.size else 0.0
    return 1.0 / largest if largest > 1.0 else 1.0


def _viewer_normals(base: np.ndarray, targets: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The normals (F, m, 3) a viewer poses, before normalizing them, from base normals and morph normals
    ``targets`` (K, m, 3) as the writer stores them: 8-bit, scaled by :func:`_normal_sigma`."""
    sigma = _normal_sigma(targets)
    stored = np.rint(np.clip(targets * sigma, -1.0, 1.0) * 127) / 127
    return base[None] + _combine(np.asarray(weights, dtype=np.float64) / sigma, stored)


def _angles(posed: np.ndarray, normals: np.ndarray) -> float:
    """The largest angle (degrees) between the posed normals a viewer normalizes and ``normals``."""
    length = np.linalg.norm(posed, axis=2, keepdims=True)
    cos = np.sum(posed / np.where(length > 0, length, 1.0) * normals, axis=2)
    return float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))


def _normal_targets(normals: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, float]:
    """``(unit base normals (m, 3), morph normals (K, m, 3), how many are not zero, largest angle in
    degrees)``: the fewest leading targets (of ``weights`` (F, K)) whose 8-bit morph normals keep every
    posed normal within :data:`NORMAL_TOLERANCE_DEGREES` of ``normals`` (F, m, 3); all K otherwise."""
    n_frames, m = normals.shape[:2]
    k = weights.shape[1]
    w = weights.astype(np.float64)
    best = None  # (base, fit, used, worst): the fewest targets within the tolerance, else the closest

    def rank(r) -> tuple:
        return (0, r[2]) if r[3] <= NORMAL_TOLERANCE_DEGREES else (1, r[3])

    def attempt(used: int) -> bool:
        """Fit on the first ``used`` targets; whether every normal is within the tolerance."""
        nonlocal best
        base, fit = _normal_fit(normals, w[:, :used])
        result = (base, fit, used, _angles(_viewer_normals(base, fit, w[:, :used]), normals))
        if best is None or rank(result) < rank(best):
            best = result
        return result[3] <= NORMAL_TOLERANCE_DEGREES

    # the fewest leading targets that keep the normals within the tolerance: doubling, then bisection
    # (more targets fit the normals no worse); all K, the closest fit, where none does
    lo, hi = -1, 0
    while not (fitting := attempt(hi)) and hi < k:
        lo, hi = hi, min(k, max(1, 2 * hi))
    while fitting and hi - lo > 1:
        mid = (lo + hi) // 2
        if attempt(mid):
            hi = mid
        else:
            lo = mid
    base, fit, used, worst = best
    targets = np.zeros((k, m, 3))
    targets[:used] = fit
    return base, targets, used, worst


def _weld(doc: GltfDocument, prims) -> tuple[np.ndarray, np.ndarray]:
    """``(kept, index)``: the vertices a viewer cannot tell apart merged, within each primitive.

    Two vertices are merged when everything the source says of them is equal: position, morph
    target displacements, joints and skin weights, and every attribute the deliverable keeps (normals
    and their morph targets, texture coordinates, colours); so they are the same point in every frame
    of the source's bake. ``kept`` are the first of each group (source order), ``index`` (m,) maps every
    source vertex to its position in ``kept``.
    """
    kept, index, offset = [], [], 0
    for p in prims:
        n = p.positions.shape[0]
        columns = [p.positions.reshape(n, -1)]
        if p.targets is not None:
            columns.append(np.moveaxis(p.targets, 0, 1).reshape(n, -1))
        if p.joints is not None and p.weights is not None:
            columns += [np.where(p.weights != 0, p.joints, -1).reshape(n, -1), p.weights.reshape(n, -1)]
        if p.mesh is not None:
            columns += [v.reshape(n, -1) for _, v in sorted(_source_attributes(doc, p).items())]
            normal_targets = _normal_targets_of(doc, p)
            if normal_targets is not None:
                columns.append(np.moveaxis(normal_targets, 0, 1).reshape(n, -1))
        rows = np.ascontiguousarray(np.concatenate([np.asarray(c, dtype=np.float64) for c in columns], axis=1))
        keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).reshape(-1)
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        order = np.argsort(first)  # groups in the order of their first vertex
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        kept.append(offset + first[order])
        index.append(sum(len(k) for k in kept[:-1]) + rank[inverse.reshape(-1)])
        offset += n
    return np.concatenate(kept), np.concatenate(index)


def weld_index(doc: GltfDocument, prims) -> np.ndarray:
    """(m,): the vertex of a welded deliverable each source vertex became (see :func:`_weld`)."""
    return _weld(doc, prims)[1]


# ---- writing --------------------------------------------------------------------------------------


class _Bin:
    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict] = []

    def add(self, raw: bytes, target: int | None = None, stride: int | None = None,
            meshopt: tuple[int, int] | None = None) -> int:
        while len(self.data) % 4:
            self.data.append(0)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        if meshopt is not None:  # (count, stride): the bytes are meshopt-compressed into buffer 0
            count, row = meshopt
            view = {"buffer": 1, "byteLength": count * row, "byteStride": row,
                    "extensions": {"EXT_meshopt_compression": {
                        "buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw), "byteStride": row,
                        "count": count, "mode": "ATTRIBUTES"}}}
        else:
            if target is not None:
                view["target"] = target
            if stride is not None:
                view["byteStride"] = stride
        self.data += raw
        self.views.append(view)
        return len(self.views) - 1


def _padded(values: np.ndarray, dtype: str) -> tuple[np.ndarray, int]:
    """Rows of ``values`` padded to 4-byte elements (vertex attribute alignment)."""
    width = values.shape[1]
    item = np.dtype(dtype).itemsize
    cols = width if (width * item) % 4 == 0 else width + (-(width * item) % 4) // item
    out = np.zeros((values.shape[0], cols), dtype=dtype)
    out[:, :width] = values
    return out, cols * item


def _embed_images(doc: GltfDocument | None, binary: _Bin) -> list[dict]:
    if doc is None:
        return []
    images = []
    for i, im in enumerate(doc.gltf.images or []):
        entry = {k: v for k, v in (("name", im.name), ("mimeType", im.mimeType)) if v}
        if im.bufferView is not None:
            data, start, length, _ = doc.buffer_view(im.bufferView)
            raw = bytes(data[start : start + length])
        elif (im.uri or "").startswith("data:"):
            head, _, payload = im.uri.partition(",")
            raw = base64.b64decode(payload)
            entry.setdefault("mimeType", head[5:].split(";")[0] or "image/png")
        elif im.uri:
            file = doc.path.parent / unquote(im.uri)
            if not file.is_file():
                raise InvalidInputError(f"{doc.path.name}: image {i} ({im.uri}) not found beside it")
            raw = file.read_bytes()
            entry.setdefault("mimeType", mimetypes.guess_type(file.name)[0] or "image/png")
        else:
            raise InvalidInputError(f"{doc.path.name}: image {i} has neither a bufferView nor a uri")
        entry["bufferView"] = binary.add(raw)
        images.append(entry)
    return images


def _copied(doc: GltfDocument | None, key: str) -> list:
    if doc is None:
        return []
    raw = json.loads(doc.gltf.to_json()).get(key) or []
    return raw


def write_deliverable(
    seq: Sequence,
    path: str | PathLike,
    tolerance: float,
    like: str | PathLike | None = None,
    animation=None,
    times: np.ndarray | None = None,
    bound: float | None = None,
    compress: str | None = None,
    weld: bool = True,
) -> DeliveryReport:
    """Write ``seq`` as a ``.glb`` of low-rank morph targets, with ``like``'s static parts (atomic).

    Each primitive is its own mesh with its own K targets, the fewest that keep its points within the
    tolerance, and its own weights (a part that barely moves needs few, whatever the others need).

    Parameters
    ----------
    seq : Sequence
        The decoded frames (components in the reader's order of ``like``'s primitives).
    path : str or path-like
        Output ``.glb``.
    tolerance : float
        Largest distance of an exported point from the decoded frames, when they are the reference.
    like : str or path-like, optional
        The glTF the frames were read from: its materials, textures, attributes and names are kept.
    animation : str or int, optional
        The clip of ``like`` the frames are (its index or name).
    times : ndarray (F,), optional
        Frame times in seconds (default ``i / fps``).
    bound : float, optional
        The file's error bound: when ``like`` is given and matches, every exported point is kept
        within it of ``like``'s own bake at ``times`` (the end-to-end guarantee).
    compress : {None, "meshopt"}
        Compress morph targets and weights with EXT_meshopt_compression.
    weld : bool
        With ``like`` (and its bake as the reference): merge the vertices a viewer cannot tell apart
        (equal in everything the source stores of them, see :func:`_weld`; a non-indexed source such as
        Fox.glb repeats each corner), so the file has fewer vertices and the same triangles. False keeps
        every source vertex, in the source's order.
    """
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise InvalidInputError(f"the deliverable is a binary glTF (.glb), got '{path.name}'")
    if compress not in (None, "meshopt"):
        raise InvalidInputError(f"compress must be None or 'meshopt', got {compress!r}")
    seq.validate_finite()
    n_frames = seq.n_frames
    times = np.arange(n_frames) / seq.fps if times is None else np.asarray(times, dtype=np.float64)
    if times.shape != (n_frames,) or np.any(np.diff(times) <= 0):
        raise InvalidInputError("frame times must be increasing, one per frame")
    with Progress(4, "glTF deliverable", unit="step") as bar:  # bake, fit, normals, write
        return _write_deliverable(seq, path, tolerance, like, animation, times, bound, compress, weld, bar)


@dataclasses.dataclass
class _Part:
    """One primitive's morph-target animation: its own K targets (fitted to its own points) and weights."""

    a: int  # its vertices ``a:b`` of the written vertices
    b: int
    faces: np.ndarray | None
    rows: np.ndarray | None  # where vertices were merged: the kept source vertices of the primitive
    fit: dict  # :func:`low_rank_targets` of its points
    normal_base: np.ndarray | None = None
    normal_targets: np.ndarray | None = None
    normals_used: int = 0
    normal_degrees: float | None = None
    sigma: float = 1.0  # its node's scale: mesh units are world units / sigma (morph normals in [-1, 1])
    normal_only: np.ndarray | None = None  # (J, n, 3) int8 morph normals of targets that move no point
    normal_only_weights: np.ndarray | None = None  # (F, J) their weights

    @property
    def j(self) -> int:
        return 0 if self.normal_only is None else self.normal_only.shape[0]

    @property
    def k(self) -> int:
        return self.fit["rank"]


def _part_ranges(seq, prims, kept, index) -> tuple[list, list]:
    """``(ranges, rows)``: each written primitive's vertices ``(a, b, faces)`` and, where vertices were
    merged (``kept``, ``index`` of :func:`_weld`), the kept source vertices of each primitive."""
    ranges = _primitive_ranges(seq) if prims is None else _like_ranges(prims)
    rows: list[np.ndarray | None] = [None] * len(ranges)
    if index is None:
        return ranges, rows
    welded = []  # the welded vertices of each primitive, its triangles on them
    for c, (a, b, faces) in enumerate(ranges):
        rows[c] = kept[(kept >= a) & (kept < b)] - a
        start = int(index[a]) if b > a else 0
        welded.append((start, start + rows[c].size, None if faces is None else index[a:b][faces] - start))
    return welded, rows


def _fit_parts(frames, reference, compare, limit, ranges, rows) -> list[_Part]:
    """Each primitive's own low-rank fit (a part that barely moves needs few targets, whatever the
    others need); every point within ``limit`` of ``compare`` as one fit of all of them would be."""
    return [_Part(a, b, faces, row, low_rank_targets(frames[:, a:b], reference[a:b], compare[:, a:b], limit))
            for (a, b, faces), row in zip(ranges, rows, strict=True)]


#: most normal-only morph targets a part gets (targets whose POSITION is all zero, an accessor without
#: data, and whose NORMAL carries what the position targets' morph normals leave over)
NORMAL_ONLY_LIMIT = 64


def _fit_normals(part: _Part, normals: np.ndarray) -> None:
    """The part's morph normals on its position targets (:func:`_normal_targets`); where they stay off
    by more than :data:`NORMAL_TOLERANCE_DEGREES` (skinned normals are not linear in the positions'
    weights, and a small part turning in place needs no position target at all), normal-only targets:
    the leading components of what is left over, the fewest (doubling, up to
    :data:`NORMAL_ONLY_LIMIT`) that bring every normal within the tolerance, else the closest."""
    weights = part.fit["weights"]
    base, targets, used, worst = _normal_targets(normals, weights)
    part.normal_base, part.normal_targets, part.normals_used, part.normal_degrees = base, targets, used, worst
    n_frames, m = normals.shape[:2]
    if worst <= NORMAL_TOLERANCE_DEGREES or n_frames < 2:
        return
    posed = _viewer_normals(base, targets, weights)
    left = (normals - posed).reshape(n_frames, -1)
    U, S, Vt = np.linalg.svd(left, full_matrices=False)
    best = (worst, None, None)
    j = 1
    while True:
        comps = Vt[:j] * S[:j, None]  # (j, 3m), weights U[:, :j]
        peak = np.maximum(np.abs(comps).max(axis=1), 1e-30)
        q = np.rint(comps / peak[:, None] * 127).astype(np.int8)
        extra_w = (U[:, :j] * peak[None]).astype(np.float32)
        trial = posed + _combine(extra_w, q.reshape(j, m, 3) / 127.0)
        angle = _angles(trial, normals)
        if angle < best[0]:
            best = (angle, q.reshape(j, m, 3), extra_w)
        if angle <= NORMAL_TOLERANCE_DEGREES or j >= min(NORMAL_ONLY_LIMIT, S.size):
            break
        j = min(2 * j, NORMAL_ONLY_LIMIT, S.size)
    part.normal_degrees, part.normal_only, part.normal_only_weights = best


def _write_deliverable(seq, path, tolerance, like, animation, times, bound, compress, weld, bar) -> DeliveryReport:
    """:func:`write_deliverable` once its arguments are checked, its four steps shown on ``bar``."""
    n_frames, m = seq.n_frames, seq.n_points
    doc = prims = normals = None
    compare, limit, compared_with = seq.frames, tolerance, "decoded frames"
    if like is not None:
        bake, normals, doc, prims = bake_at(like, animation, times)
        if bake.shape != seq.frames.shape:
            raise InvalidInputError(f"{Path(like).name} bakes to {bake.shape[1]} points; the file decodes to {m} "
                                    "(was it encoded from another clip, or with --reorder?)")
        if bound is not None:
            within = float(np.max(np.linalg.norm(seq.frames - bake, axis=2)))
            if within <= bound:
                compare, limit, compared_with = bake, bound, f"{Path(like).name} baked at the frame times"
    bar.to(1)
    frames, reference, kept, index = seq.frames, seq.reference, None, None
    if weld and compare is not seq.frames:
        kept, index = _weld(doc, prims)
        if kept.size < m:  # each merged vertex at the mean of its decoded copies (all within the bound)
            counts = np.bincount(index, minlength=kept.size).astype(np.float64)
            frames = np.zeros((n_frames, kept.size, 3))
            np.add.at(frames, (slice(None), index), seq.frames)
            frames /= counts[None, :, None]
            reference = np.zeros((kept.size, 3))
            np.add.at(reference, index, seq.reference)
            reference /= counts[:, None]
            compare = compare[:, kept]
            normals = None if normals is None else normals[:, kept]
        else:
            kept = index = None
    try:
        parts = _fit_parts(frames, reference, compare, limit, *_part_ranges(seq, prims, kept, index))
    except InvalidInputError:
        if compare is seq.frames:
            raise
        # the decoded frames use nearly all of the bound: keep within the tolerance of them instead
        compare, limit, compared_with = seq.frames, tolerance, "decoded frames"
        frames, reference, kept, index = seq.frames, seq.reference, None, None
        if normals is not None and normals.shape[1] != m:
            normals = bake_at(like, animation, times)[1]
        parts = _fit_parts(frames, reference, compare, limit, *_part_ranges(seq, prims, None, None))
    bar.to(2)
    if normals is not None:
        for part in parts:
            _fit_normals(part, normals[:, part.a:part.b])
            fit = part.fit
            part.sigma = _normal_sigma(part.normal_targets)
            if part.sigma != 1.0:
                fit["base"] = (fit["base"].astype(np.float64) / part.sigma).astype(np.float32)
                fit["weights"] = (fit["weights"].astype(np.float64) / part.sigma).astype(np.float32)
                part.normal_targets = part.normal_targets * part.sigma

    bar.to(3)
    binary = _Bin()
    accessors: list[dict] = []

    def accessor(view, ctype, count, type_, lo=None, hi=None, normalized=False):
        acc = {"componentType": ctype, "count": int(count), "type": type_}
        if view is not None:
            acc = {"bufferView": view, **acc}
        if normalized:
            acc["normalized"] = True
        if lo is not None:
            acc["min"], acc["max"] = lo, hi
        accessors.append(acc)
        return len(accessors) - 1

    def vertex(values, dtype, ctype, type_, normalized=False, minmax=False, compressible=False):
        rows, stride = _padded(np.ascontiguousarray(values), dtype)
        width = values.shape[1]
        lo = hi = None
        if minmax:
            lo, hi = rows[:, :width].min(0).tolist(), rows[:, :width].max(0).tolist()
            if np.dtype(dtype).kind == "f":
                lo, hi = [_short(v) for v in lo], [_short(v) for v in hi]
        if compressible and compress == "meshopt":
            import meshopt  # the writer's optional dependency, checked in write_deliverable's caller

            packed = meshopt.encode_gltf_buffer(rows, "ATTRIBUTES")
        if compressible and compress == "meshopt" and len(packed) < rows.nbytes:  # only where it is smaller
            view = binary.add(packed, meshopt=(rows.shape[0], stride))
        else:
            view = binary.add(rows.tobytes(), _ARRAY_BUFFER, stride)
        return accessor(view, ctype, values.shape[0], type_, lo, hi, normalized)

    storage = {8: ("<i1", _BYTE), 16: ("<i2", _SHORT), 32: ("<f4", _FLOAT)}
    names = _component_names(seq)
    nodes, meshes = [], []
    materials = _copied(doc, "materials")
    for c, part in enumerate(parts):
        a, b, faces, k = part.a, part.b, part.faces, part.k
        base, q, bits = part.fit["base"], part.fit["targets"], part.fit["bits"]
        p = None if prims is None else prims[c]
        prim: dict = {"attributes": {"POSITION": vertex(base, "<f4", _FLOAT, "VEC3", minmax=True)}}
        if part.normal_base is not None:
            prim["attributes"]["NORMAL"] = vertex(part.normal_base.astype(np.float32), "<f4", _FLOAT, "VEC3")
        if p is not None:
            for name, values in _source_attributes(doc, p).items():
                if name == "NORMAL":
                    continue
                values = values if part.rows is None else values[part.rows]
                if name.startswith("COLOR_") and values.shape[1] not in (3, 4):
                    continue
                width = {2: "VEC2", 3: "VEC3", 4: "VEC4"}.get(values.shape[1])
                if width is None or name.startswith("TEXCOORD_") and values.shape[1] != 2:
                    continue
                prim["attributes"][name] = vertex(values.astype(np.float32), "<f4", _FLOAT, width)
            src = doc.gltf.meshes[p.mesh].primitives[p.primitive]
            if src.material is not None and 0 <= src.material < len(materials):
                prim["material"] = src.material
        if faces is not None:
            big = b - a > 65535
            idx = np.ascontiguousarray(faces.reshape(-1), dtype="<u4" if big else "<u2")
            raw = idx.tobytes()
            raw += b"\0" * (-len(raw) % 4)
            prim["indices"] = accessor(binary.add(raw, _ELEMENT_ARRAY_BUFFER), _UINT if big else _USHORT,
                                       idx.size, "SCALAR")
            prim["mode"] = 4
        else:
            prim["mode"] = 0
        if k:
            prim["targets"] = []
            zero_normals = None
            for i in range(k):
                tdtype, tctype = storage[bits[i]]
                target = {"POSITION": vertex(q[i], tdtype, tctype, "VEC3", normalized=bits[i] != 32,
                                             minmax=True, compressible=True)}
                if part.normal_targets is not None and i < part.normals_used:
                    nq = np.rint(np.clip(part.normal_targets[i], -1.0, 1.0) * 127).astype(np.int8)
                    target["NORMAL"] = vertex(nq, "<i1", _BYTE, "VEC3", normalized=True, compressible=True)
                elif part.normal_targets is not None:  # all zero: an accessor without a bufferView, shared
                    if zero_normals is None:
                        zero_normals = accessor(None, _BYTE, b - a, "VEC3", normalized=True)
                    target["NORMAL"] = zero_normals
                prim["targets"].append(target)
        if part.j:
            prim.setdefault("targets", [])
            still = accessor(None, _FLOAT, b - a, "VEC3", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # no data: all zero
            for i in range(part.j):
                prim["targets"].append({"POSITION": still, "NORMAL": vertex(
                    part.normal_only[i], "<i1", _BYTE, "VEC3", normalized=True, compressible=True)})
        mesh_name = names.get((a, b))
        node_name = None
        if p is not None:
            node_name = doc.gltf.nodes[p.node].name
            mesh_name = doc.gltf.meshes[p.mesh].name or mesh_name
        mesh = {"primitives": [prim]}
        if mesh_name:
            mesh["name"] = mesh_name
        if k + part.j:
            mesh["weights"] = [0.0] * (k + part.j)
        meshes.append(mesh)
        node = {"mesh": len(meshes) - 1}
        if part.sigma != 1.0:
            node["scale"] = [part.sigma, part.sigma, part.sigma]
        if node_name:
            node["name"] = node_name
        nodes.append(node)

    doc_json: dict = {
        "asset": {"version": "2.0", "generator": f"vhma {_version()}"},
        "scene": 0,
        "scenes": [{"nodes": list(range(len(nodes)))}],
        "nodes": nodes,
        "meshes": meshes,
    }
    images = _embed_images(doc, binary)
    for key, value in (("materials", materials), ("textures", _copied(doc, "textures")),
                       ("samplers", _copied(doc, "samplers")), ("images", images)):
        if value:
            doc_json[key] = value
    animated = [c for c, part in enumerate(parts) if part.k + part.j]
    if animated and n_frames > 1:
        t = times.astype("<f4")
        t_acc = accessor(binary.add(t.tobytes()), _FLOAT, t.size, "SCALAR", [_short(t[0])], [_short(t[-1])])
        samplers, channels = [], []
        for c in animated:  # one weights sampler per animated part: its position, then normal-only targets
            w = parts[c].fit["weights"]
            if parts[c].j:
                w = np.hstack([w, parts[c].normal_only_weights])
            w = np.ascontiguousarray(w, dtype="<f4")
            w_acc = accessor(binary.add(w.tobytes()), _FLOAT, w.size, "SCALAR")
            channels.append({"sampler": len(samplers), "target": {"node": c, "path": "weights"}})
            samplers.append({"input": t_acc, "output": w_acc, "interpolation": "LINEAR"})
        clip = seq.metadata.get("animation") or ""
        doc_json["animations"] = [{
            **({"name": clip} if clip and not clip.startswith("#") else {}),  # "#i": the source's was unnamed
            "samplers": samplers,
            "channels": channels,
        }]
    all_bits = [bits for part in parts for bits in part.fit["bits"]]
    max_error = max(part.fit["error"] for part in parts)
    used = {"KHR_mesh_quantization"} if all_bits or any(part.j for part in parts) else set()
    if doc is not None:
        used |= {e for e in (doc.gltf.extensionsUsed or []) if e.startswith(_MATERIAL_PREFIXES)}
    required = set(used & {"KHR_mesh_quantization"})
    if doc is not None:
        required |= {e for e in (doc.gltf.extensionsRequired or []) if e in used}
    if compress == "meshopt" and any("extensions" in v for v in binary.views):
        used.add("EXT_meshopt_compression")
        required.add("EXT_meshopt_compression")
    if used:
        doc_json["extensionsUsed"] = sorted(used)
    if required:
        doc_json["extensionsRequired"] = sorted(required)
    doc_json["extras"] = {"vhma": {"max_position_error": float(f"{max_error:.4g}")}}
    doc_json["accessors"] = accessors
    doc_json["bufferViews"] = binary.views
    while len(binary.data) % 4:
        binary.data.append(0)
    doc_json["buffers"] = [{"byteLength": len(binary.data)}]
    fallback = [v for v in binary.views if v["buffer"] == 1]
    if fallback:
        size = 0
        for v in fallback:
            size = (size + 3) // 4 * 4
            v["byteOffset"] = size
            size += v["byteLength"]
        doc_json["buffers"].append({"byteLength": size, "extensions": {"EXT_meshopt_compression": {"fallback": True}}})
    text = json.dumps(doc_json, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary.data)
    with atomic_write(path) as fh:
        fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
        fh.write(struct.pack("<II", len(text), _CHUNK_JSON) + text)
        fh.write(struct.pack("<II", len(binary.data), _CHUNK_BIN) + bytes(binary.data))
    degrees = [part.normal_degrees for part in parts if part.normal_degrees is not None]
    return DeliveryReport(
        path=str(path), bytes=total, frames=n_frames, points=m,
        points_written=sum(part.b - part.a for part in parts), targets=len(all_bits) + sum(part.j for part in parts),
        target_bits=max(all_bits, default=0), targets_8bit=sum(b == 8 for b in all_bits),
        max_error=max_error, tolerance=limit, compared_with=compared_with,
        normals=any(part.normal_base is not None for part in parts),
        normal_targets=sum(part.normals_used + part.j for part in parts),
        normal_only_targets=sum(part.j for part in parts),
        normal_max_degrees=round(max(degrees), 3) if degrees else None,
        materials=len(materials), images=len(images), duration_seconds=float(times[-1] - times[0]),
        meshes_animated=len(animated))


def _short(value) -> float:
    """A float32 value as the shortest decimal that reads back as the same float32 (short JSON)."""
    return float(str(np.float32(value)))


def _like_ranges(prims) -> list[tuple[int, int, np.ndarray | None]]:
    out, offset = [], 0
    for p in prims:
        n = p.positions.shape[0]
        out.append((offset, offset + n, p.faces))
        offset += n
    return out


def check_compress(compress: str | None) -> None:
    """Refuse ``compress="meshopt"`` without the ``meshopt`` binding (before any work)."""
    if compress == "meshopt":
        try:
            import meshopt  # noqa: F401
        except ImportError:
            raise UnsupportedFeatureError('--compress meshopt needs meshoptimizer\'s encoder: pip install meshopt '
                                          '(or pip install "vhma[gltf]")') from None

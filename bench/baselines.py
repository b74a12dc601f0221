"""Baseline animation coders that ``vhma bench`` measures vhma against.

Every baseline is an encoder and a decoder run in the same process on the same frames. The encoder
writes a real byte string; the decoder rebuilds the frames from those bytes alone, and the benchmark
measures the error of what the decoder returned. Each baseline is charged every byte its decoder
needs:

* the byte string itself (headers included);
* the mesh connectivity, coded once as compactly as Draco does (:func:`connectivity_bytes`), for
  every method except per-frame Draco, whose every frame already carries its connectivity.

Draco's mesh coder reorders vertices (edgebreaker traversal). Its order depends on the connectivity
only, so it is the same for every frame of a sequence: a per-frame Draco pipeline delivers a
consistent animation in that order, and the other coders can store their points in the same order
to match the connectivity they are charged for. No mapping is charged to anyone; the benchmark maps
Draco's points back to the input order (:func:`draco_vertex_order`; where Draco merged points of
equal position, by nearest decoded point) only to measure the error. The position coders store
points in whichever of the input's order and Draco's codes smaller
(:meth:`BenchSequence.storage_order`).
Vertices that no face references are dropped by Draco; per-frame Draco is charged 12 bytes
(float32) per such vertex per frame to carry them.

Each coder is a class with ``encode(seq, max_error_abs) -> BaselineResult`` (the smallest output
this coder finds whose every decoded point lies within ``max_error_abs``, or its most accurate one,
flagged ``met=False``, when it cannot get there) and ``sweep(seq) -> list[BaselineResult]``
(operating points for rate-distortion curves).
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zstandard

from vhma.bench.metrics import bbox_diagonal, distortion

__all__ = [
    "BenchSequence",
    "BaselineResult",
    "Baseline",
    "DracoPerFrame",
    "QuantDeltaZstd",
    "PCA",
    "RawFloat32",
    "Gltfpack",
    "all_baselines",
    "connectivity_bytes",
    "draco_vertex_order",
]

#: zstd level of every baseline's final output (searches use :data:`SEARCH_LEVEL`)
ZSTD_LEVEL = 19
SEARCH_LEVEL = 3
#: per-coordinate uniform rounding of step s bounds the Euclidean error by s * sqrt(3) / 2; this
#: factor (< 1) leaves a margin for floating-point rounding in the decoder
_BOUND_MARGIN = 1.0 - 1e-9


# --------------------------------------------------------------------------------------------------
# inputs and results


@dataclass
class BenchSequence:
    """The frames a benchmark codes, with the quantities every coder shares.

    Attributes
    ----------
    name : str
    frames : ndarray, shape (F, m, 3)
    faces : ndarray, shape (k, 3), or None
        Triangles (a point cloud when None).
    diagonal : float
        Bbox diagonal over all frames: the unit of every % error.
    connectivity : int
        Bytes charged for the connectivity (Draco's cost; 0 without faces).
    """

    name: str
    frames: np.ndarray
    faces: np.ndarray | None = None
    diagonal: float = 0.0
    connectivity: int = -1
    _draco_order: tuple | None = field(default=None, repr=False)
    _stored: BenchSequence | None = field(default=None, repr=False)
    _order: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.frames = np.ascontiguousarray(self.frames, dtype=np.float64)
        if self.faces is not None:
            self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if not self.diagonal:
            self.diagonal = bbox_diagonal(self.frames)
        if self.connectivity < 0:
            self.connectivity = connectivity_bytes(self.frames[0], self.faces)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.frames.shape[1])

    def draco_order(self) -> tuple[np.ndarray, np.ndarray]:
        """(input index of each point Draco returns, input indices of points Draco drops)."""
        if self._draco_order is None:
            if self.faces is None:
                self._draco_order = (np.arange(self.n_points), np.zeros(0, dtype=np.int64))
            else:
                order = draco_vertex_order(self.n_points, self.faces)
                present = np.zeros(self.n_points, dtype=bool)
                present[order] = True
                self._draco_order = (order, np.flatnonzero(~present))
        return self._draco_order

    def storage_order(self) -> np.ndarray:
        """The point order the position coders store: the input's, or Draco's (the order of the
        connectivity they are charged for, then the points no face references), whichever codes
        smaller (measured once per sequence on temporal deltas at 0.05% of the diagonal)."""
        if self._order is not None:
            return self._order
        identity = np.arange(self.n_points)
        if self.faces is None:
            self._order = identity
            return identity
        order, loose = self.draco_order()
        _, first = np.unique(order, return_index=True)
        draco = np.concatenate([order[np.sort(first)], loose]).astype(np.int64)
        step = 2.0 * 5e-4 * self.diagonal / math.sqrt(3.0)
        q = np.rint(self.frames / step).astype(np.int64)
        d = np.diff(q, axis=0, prepend=0).transpose(2, 0, 1)
        sizes = [len(pack_ints(d[:, :, o], SEARCH_LEVEL)) for o in (identity, draco)]
        self._order = identity if sizes[0] <= sizes[1] else draco
        return self._order

    def stored(self) -> BenchSequence:
        """This sequence with its points in :meth:`storage_order` (cached; no faces)."""
        if self._stored is None:
            order = self.storage_order()
            self._stored = BenchSequence(name=self.name, frames=self.frames[:, order], faces=None,
                                         diagonal=self.diagonal, connectivity=self.connectivity)
        return self._stored

    def unpermute(self, decoded_stored: np.ndarray) -> np.ndarray:
        """Frames decoded in :meth:`storage_order` back in input order (for measuring only)."""
        out = np.empty_like(decoded_stored)
        out[:, self.storage_order()] = decoded_stored
        return out

    @classmethod
    def from_sequence(cls, name: str, seq) -> BenchSequence:
        """Wrap a :class:`vhma.Sequence` (its ``frames`` and ``faces``)."""
        return cls(name=name, frames=seq.frames, faces=getattr(seq, "faces", None))


@dataclass
class BaselineResult:
    """One encode/decode run of a coder.

    Attributes
    ----------
    method : str
        Display name of the coder (with its variant).
    params : dict
        The parameters that produced this run (steps, rank, quantization bits).
    n_bytes : int
        Every byte charged: ``sum(bytes_breakdown.values())``.
    bytes_breakdown : dict
        Bytes per part (``"positions"``, ``"connectivity"``, ...).
    decoded : ndarray, shape (F, m, 3)
        What the decoder returned, in the input's point order.
    encode_s : float
        Wall time of the encoder for this operating point (parameter search excluded: see
        ``search_s``).
    startup_s : float
        Decoder start-up: parsing and unpacking what is needed before the first frame.
    decode_s : float
        Time to decode every frame after start-up.
    bound_abs : float or None
        Max error the coder was asked to meet (None: a sweep point with no target).
    met : bool
        Whether the decoded frames meet ``bound_abs`` (True without a bound).
    search_s : float
        Time spent searching parameters for this target (0 for sweep points).
    """

    method: str
    params: dict
    n_bytes: int
    bytes_breakdown: dict
    decoded: np.ndarray
    encode_s: float
    startup_s: float
    decode_s: float
    bound_abs: float | None = None
    met: bool = True
    search_s: float = 0.0

    def summary(self, seq: BenchSequence) -> dict:
        """JSON-ready metrics of this run against ``seq`` (no arrays)."""
        d = distortion(seq.frames, self.decoded, seq.diagonal)
        fps = seq.n_frames / self.decode_s if self.decode_s > 0 else float("inf")
        return {
            "method": self.method,
            "params": self.params,
            "bytes": int(self.n_bytes),
            "bytes_breakdown": {k: int(v) for k, v in self.bytes_breakdown.items()},
            "bpvf": 8.0 * self.n_bytes / (seq.n_points * seq.n_frames),
            **d.as_dict(),
            "target_abs": self.bound_abs,
            "target_percent": None if self.bound_abs is None else 100.0 * self.bound_abs / seq.diagonal,
            "met": bool(self.met),
            "encode_s": self.encode_s,
            "search_s": self.search_s,
            "startup_s": self.startup_s,
            "decode_s": self.decode_s,
            "decode_fps": fps,
        }


def _timed(fn: Callable, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0


def _decode_timed(decoder_cls, blob: bytes):
    """Run a decoder class: construction is start-up, ``.frames()`` is decoding."""
    dec, startup = _timed(decoder_cls, blob)
    frames, decode = _timed(dec.frames)
    return frames, startup, decode


def _meets(seq: BenchSequence, decoded: np.ndarray, bound: float) -> bool:
    err = np.linalg.norm(decoded - seq.frames, axis=-1).max()
    return bool(err <= bound)


# --------------------------------------------------------------------------------------------------
# byte packing shared by the coders


def _zstd(data: bytes, level: int) -> bytes:
    return zstandard.ZstdCompressor(level=level).compress(data)


def _unzstd(data: bytes) -> bytes:
    return zstandard.ZstdDecompressor().decompress(data)


def pack_ints(values: np.ndarray, level: int = ZSTD_LEVEL) -> bytes:
    """Integers -> zigzag, narrowest unsigned width, byte planes, zstd (self-delimiting).

    Layout: width (u8), count (u64), compressed length (u64), zstd frame. The caller knows the shape.
    """
    a = np.ascontiguousarray(values, dtype=np.int64).ravel()
    z = ((a << 1) ^ (a >> 63)).view(np.uint64)
    top = int(z.max()) if z.size else 0
    width = 1 if top < 1 << 8 else 2 if top < 1 << 16 else 4 if top < 1 << 32 else 8
    planes = z.astype(f"<u{width}").view(np.uint8).reshape(-1, width).T.tobytes()
    body = _zstd(planes, level)
    return struct.pack("<BQQ", width, a.size, len(body)) + body


def unpack_ints(buf: bytes, offset: int = 0) -> tuple[np.ndarray, int]:
    """Inverse of :func:`pack_ints`; returns the int64 values and the offset after them."""
    width, count, size = struct.unpack_from("<BQQ", buf, offset)
    offset += struct.calcsize("<BQQ")
    planes = np.frombuffer(_unzstd(buf[offset : offset + size]), dtype=np.uint8)
    if planes.size != count * width:
        raise ValueError("corrupt integer stream")
    z = planes.reshape(width, count).T.copy().view(f"<u{width}").ravel().astype(np.uint64)
    values = (z >> np.uint64(1)).astype(np.int64) ^ -(z & np.uint64(1)).astype(np.int64)
    return values, offset + size


# --------------------------------------------------------------------------------------------------
# connectivity at Draco's cost, and Draco's vertex order


def connectivity_bytes(reference: np.ndarray, faces: np.ndarray | None) -> int:
    """Bytes of the connectivity coded as Draco codes it (0 for a point cloud).

    Draco cannot code connectivity alone; the reference mesh coded at 1 quantization bit (compression
    level 7) is its connectivity plus a near-empty position stream, a slight over-estimate.
    """
    if faces is None or len(faces) == 0:
        return 0
    import DracoPy

    blob = DracoPy.encode(
        np.asarray(reference, dtype=np.float64), np.asarray(faces, dtype=np.uint32),
        quantization_bits=1, compression_level=7,
    )
    return len(blob)


def draco_vertex_order(n_points: int, faces: np.ndarray) -> np.ndarray:
    """Input index of each point Draco's mesh decoder returns, for this connectivity.

    The points are coded as their own indices (base 256 in x, y, z: exact at 14 bits), so the
    decoded positions name the input vertex of each output point.
    """
    import DracoPy

    i = np.arange(n_points)
    ids = np.stack([i % 256, (i // 256) % 256, i // 65536], axis=1).astype(np.float64)
    # a unit-cube range keeps the quantization grid on the integers whatever the vertex count
    rng = float(max(255, int(ids.max())))
    blob = DracoPy.encode(
        ids, np.asarray(faces, dtype=np.uint32), quantization_bits=16, compression_level=7,
        quantization_range=rng, quantization_origin=[0.0, 0.0, 0.0],
    )
    pts = np.rint(np.asarray(DracoPy.decode(blob).points, dtype=np.float64)).astype(np.int64)
    return pts[:, 0] + 256 * pts[:, 1] + 65536 * pts[:, 2]


# --------------------------------------------------------------------------------------------------
# the coders


class Baseline:
    """Interface of a baseline coder (see the module docstring)."""

    name = "baseline"

    def available(self) -> str | None:
        """None when the coder can run here, else a one-line reason it is skipped."""
        return None

    def encode(self, seq: BenchSequence, max_error_abs: float) -> BaselineResult:
        raise NotImplementedError

    def sweep(self, seq: BenchSequence) -> list[BaselineResult]:
        raise NotImplementedError


class _DracoFramesDecoder:
    """Per-frame Draco: each frame's points as Draco returns them, plus the points no face uses."""

    def __init__(self, blob: tuple[list[bytes], bytes, int]):
        self.buffers, self.loose, self.n_loose = blob

    def frames(self) -> list[tuple[np.ndarray, np.ndarray]]:
        import DracoPy

        loose = np.frombuffer(self.loose, dtype="<f4").reshape(len(self.buffers), self.n_loose, 3)
        return [(np.asarray(DracoPy.decode(buf).points, dtype=np.float64), loose[t])
                for t, buf in enumerate(self.buffers)]


def _draco_to_input_order(seq: BenchSequence, decoded: list) -> np.ndarray:
    """Per-frame Draco output back in input order, for measuring: by the connectivity's vertex
    order where Draco returned every point, else (it merged points of equal position) each input
    point's nearest decoded point."""
    from scipy.spatial import cKDTree

    order, loose_index = seq.draco_order()
    out = np.empty_like(seq.frames)
    for t, (pts, loose) in enumerate(decoded):
        if pts.shape[0] == order.size:
            out[t, order] = pts
            out[t, loose_index] = loose
        else:
            _, nearest = cKDTree(pts).query(seq.frames[t])
            out[t] = pts[nearest]
            out[t, loose_index] = loose
    return out


class DracoPerFrame(Baseline):
    """Every frame coded as its own Draco mesh (DracoPy, compression level 7), connectivity each frame.

    Parameters
    ----------
    bits : sequence of int
        Position quantization bits tried (8 to 16).
    compression_level : int
    """

    name = "draco-per-frame"

    def __init__(self, bits=range(8, 17), compression_level: int = 7):
        self.bits = list(bits)
        self.compression_level = compression_level

    def available(self) -> str | None:
        try:
            import DracoPy  # noqa: F401
        except ImportError:
            return "DracoPy is not installed"
        return None

    def run(self, seq: BenchSequence, bits: int) -> BaselineResult:
        """Code every frame at ``bits`` quantization bits."""
        import DracoPy

        if seq.faces is None:
            raise ValueError("per-frame Draco needs a triangle mesh")
        _, loose_index = seq.draco_order()
        faces = seq.faces.astype(np.uint32)
        t0 = time.perf_counter()
        buffers = [
            DracoPy.encode(f, faces, quantization_bits=bits, compression_level=self.compression_level)
            for f in seq.frames
        ]
        loose = seq.frames[:, loose_index].astype("<f4").tobytes()
        encode_s = time.perf_counter() - t0
        blob = (buffers, loose, loose_index.size)
        per_frame, startup, decode = _decode_timed(_DracoFramesDecoder, blob)
        decoded = _draco_to_input_order(seq, per_frame)
        n_mesh = sum(len(b) for b in buffers)
        return BaselineResult(
            method=self.name, params={"quantization_bits": bits, "compression_level": self.compression_level},
            n_bytes=n_mesh + len(loose), bytes_breakdown={"draco_frames": n_mesh, "loose_points": len(loose)},
            decoded=decoded, encode_s=encode_s, startup_s=startup, decode_s=decode,
        )

    def encode(self, seq: BenchSequence, max_error_abs: float) -> BaselineResult:
        t0 = time.perf_counter()
        best = None
        for bits in self.bits:
            best = self.run(seq, bits)
            if _meets(seq, best.decoded, max_error_abs):
                best.met = True
                break
            best.met = False
        best.bound_abs = max_error_abs
        best.search_s = time.perf_counter() - t0
        return best

    def sweep(self, seq: BenchSequence) -> list[BaselineResult]:
        return [self.run(seq, b) for b in self.bits]


class _QuantDeltaDecoder:
    def __init__(self, blob: bytes):
        self.F, self.m, self.order = struct.unpack_from("<IIB", blob, 0)
        off = struct.calcsize("<IIB")
        origin_step = struct.unpack_from("<4d", blob, off)
        self.origin, self.step = np.array(origin_step[:3]), origin_step[3]
        self.blob, self.offset = blob, off + 32

    def frames(self) -> np.ndarray:
        resid, _ = unpack_ints(self.blob, self.offset)
        # stored as (3, F, m): per coordinate, per frame, the prediction residual of every point
        q = resid.reshape(3, self.F, self.m)
        for _ in range(self.order):
            q = np.cumsum(q, axis=1)
        return q.transpose(1, 2, 0) * self.step + self.origin


class QuantDeltaZstd(Baseline):
    """Uniform quantization of every coordinate, temporal prediction, zstd.

    The step ``2 e / sqrt(3)`` bounds every point's Euclidean error by ``e``. Each point's quantized
    trajectory is predicted from the previous frame (order 1) or linearly from the two previous
    (order 2); the smaller output is kept. Points are stored in Draco's order, coordinate planes
    frame by frame (what zstd compresses best of the layouts measured).
    """

    name = "quant+delta+zstd"

    def run(self, seq: BenchSequence, step: float, order: int, level: int = ZSTD_LEVEL) -> BaselineResult:
        work = seq.stored()
        t0 = time.perf_counter()
        origin = work.frames.reshape(-1, 3).min(axis=0)
        r = np.rint((work.frames - origin) / step).astype(np.int64).transpose(2, 0, 1)  # (3, F, m)
        for _ in range(order):
            r = np.diff(r, axis=1, prepend=0)
        blob = struct.pack("<IIB", work.n_frames, work.n_points, order)
        blob += struct.pack("<4d", *origin, step) + pack_ints(r, level)
        encode_s = time.perf_counter() - t0
        decoded, startup, decode = _decode_timed(_QuantDeltaDecoder, blob)
        return BaselineResult(
            method=self.name, params={"step": step, "prediction_order": order},
            n_bytes=len(blob) + seq.connectivity,
            bytes_breakdown={"positions": len(blob), "connectivity": seq.connectivity},
            decoded=seq.unpermute(decoded), encode_s=encode_s, startup_s=startup, decode_s=decode,
        )

    def encode(self, seq: BenchSequence, max_error_abs: float) -> BaselineResult:
        t0 = time.perf_counter()
        step = 2.0 * max_error_abs / math.sqrt(3.0) * _BOUND_MARGIN
        runs = [self.run(seq, step, order) for order in (1, 2)]
        best = min(runs, key=lambda r: r.n_bytes)
        best.bound_abs = max_error_abs
        best.met = _meets(seq, best.decoded, max_error_abs)
        best.search_s = time.perf_counter() - t0 - best.encode_s
        return best

    def sweep(self, seq: BenchSequence) -> list[BaselineResult]:
        out = []
        for pct in (0.5, 0.2, 0.1, 0.05, 0.02, 0.01):
            r = self.encode(seq, pct / 100.0 * seq.diagonal)
            r.bound_abs, r.search_s = None, 0.0
            out.append(r)
        return out


class _RawDecoder:
    def __init__(self, blob: bytes):
        self.F, self.m = struct.unpack_from("<II", blob, 0)
        self.blob = blob

    def frames(self) -> np.ndarray:
        return np.frombuffer(self.blob, dtype="<f4", offset=8).reshape(self.F, self.m, 3).astype(np.float64)


class RawFloat32(Baseline):
    """Every coordinate of every frame as float32 (96 bpvf plus connectivity)."""

    name = "raw-float32"

    def run(self, seq: BenchSequence) -> BaselineResult:
        t0 = time.perf_counter()
        blob = struct.pack("<II", seq.n_frames, seq.n_points) + seq.frames.astype("<f4").tobytes()
        encode_s = time.perf_counter() - t0
        decoded, startup, decode = _decode_timed(_RawDecoder, blob)
        return BaselineResult(
            method=self.name, params={}, n_bytes=len(blob) + seq.connectivity,
            bytes_breakdown={"positions": len(blob), "connectivity": seq.connectivity},
            decoded=decoded, encode_s=encode_s, startup_s=startup, decode_s=decode,
        )

    def encode(self, seq: BenchSequence, max_error_abs: float) -> BaselineResult:
        r = self.run(seq)
        r.bound_abs = max_error_abs
        r.met = _meets(seq, r.decoded, max_error_abs)
        return r

    def sweep(self, seq: BenchSequence) -> list[BaselineResult]:
        return [self.run(seq)]


_PCA_HEADER = "<BIIIB3d"


def _rank_candidates(max_rank: int, ratio: float = 1.25) -> list[int]:
    ks, k = [], 1
    while k < max_rank:
        ks.append(k)
        k = max(k + 1, int(round(k * ratio)))
    ks.append(max_rank)
    return ks


class _PCADecoder:
    """Start-up unpacks mean, basis and coefficients; decoding is one matrix product per sequence."""

    def __init__(self, blob: bytes):
        space, self.F, self.m, k, res_mode, s_mu, s_c, s_r = struct.unpack_from(_PCA_HEADER, blob, 0)
        off = struct.calcsize(_PCA_HEADER)
        s_b = np.frombuffer(blob, dtype="<f4", count=k, offset=off).astype(np.float64)[:, None]
        off += 4 * k
        self.space, self.res_mode, self.residual_step = space, res_mode, s_r
        F, m = self.F, self.m
        mu, off = unpack_ints(blob, off)
        basis, off = unpack_ints(blob, off)
        coef, off = unpack_ints(blob, off)
        if space == 0:  # shape space: samples are frames; coefficients run over time
            self.mean = mu * s_mu
            self.basis = basis.reshape(k, 3 * m) * s_b
            self.coef = np.cumsum(coef.reshape(F, k), axis=0) * s_c
        else:  # trajectory space: samples are points; mean and basis run over time
            self.mean = np.cumsum(mu.reshape(F, 3), axis=0).ravel() * s_mu
            self.basis = np.cumsum(basis.reshape(k, F, 3), axis=1).reshape(k, 3 * F) * s_b
            self.coef = coef.reshape(m, k) * s_c
        self.blob, self.offset = blob, off

    def frames(self) -> np.ndarray:
        approx = self.coef @ self.basis + self.mean
        if self.space == 0:
            out = approx.reshape(self.F, self.m, 3)
        else:
            out = approx.reshape(self.m, self.F, 3).transpose(1, 0, 2)
        if self.res_mode:
            res, _ = unpack_ints(self.blob, self.offset)
            res = res.reshape(3, self.F, self.m)
            if self.res_mode == 2:
                res = np.cumsum(res, axis=1)
            out = out + res.transpose(1, 2, 0) * self.residual_step
        return out


class PCA(Baseline):
    """PCA of the sequence, basis and coefficients quantized and zstd-coded, optional residuals.

    ``space="shape"``: every frame is a sample (a 3m vector); the basis is k shapes, each frame k
    coefficients (temporally delta-coded). ``space="trajectory"``: every point's 3F trajectory is a
    sample; the basis is k trajectories (delta-coded over time), each point k coefficients.
    Quantization is closed-loop: coefficients are fitted to the quantized basis and mean.
    With ``residuals=True`` the remaining error is quantized to the bound (step ``2 e / sqrt 3``,
    coordinate planes, temporal delta where smaller). Points are stored in Draco's order.
    ``encode`` searches the rank, the quantization error budget and the split of that budget over
    the basis rows for the smallest output meeting the bound.

    Parameters
    ----------
    space : {"shape", "trajectory"}
    residuals : bool
    """

    def __init__(self, space: str = "shape", residuals: bool = False):
        if space not in ("shape", "trajectory"):
            raise ValueError(f"unknown PCA space {space!r}")
        self.space, self.residuals = space, residuals
        self.name = f"pca-{space}" + ("+residuals" if residuals else "")
        self._cache: tuple | None = None

    # the SVD of a sequence is computed once and reused over ranks, steps and targets
    def _svd(self, work: BenchSequence):
        if self._cache is None or self._cache[0] is not work:
            F, m = work.n_frames, work.n_points
            M = work.frames.reshape(F, 3 * m) if self.space == "shape" else (
                work.frames.transpose(1, 0, 2).reshape(m, 3 * F))
            mean = M.mean(axis=0)
            _, s, vt = np.linalg.svd(M - mean, full_matrices=False)
            rank = max(1, int(np.sum(s > s[0] * 1e-12))) if s.size and s[0] > 0 else 1
            self._cache = (work, M, mean, vt[:rank], s[:rank])
        return self._cache[1:]

    def _frames_of(self, work: BenchSequence, M: np.ndarray) -> np.ndarray:
        if self.space == "shape":
            return M.reshape(work.n_frames, work.n_points, 3)
        return M.reshape(work.n_points, work.n_frames, 3).transpose(1, 0, 2)

    def _truncation_error(self, work: BenchSequence, k: int) -> float:
        """Max point error of the unquantized rank-k model (a lower bound for the quantized one)."""
        M, mean, vt, _ = self._svd(work)
        approx = ((M - mean) @ vt[:k].T) @ vt[:k] + mean
        return float(np.linalg.norm(self._frames_of(work, approx) - work.frames, axis=-1).max())

    def _quantize(self, work: BenchSequence, k: int, e_q: float, split: int):
        """Closed-loop quantized model at rank k for a per-point quantization error budget e_q.

        Mean, basis and coefficients each get about ``e_q / sqrt 3`` of RMS coordinate error. Basis
        row j is multiplied by coefficients of RMS ``c_j``: ``split=1`` gives row j a step
        proportional to ``1 / c_j`` (each row the same share of the error), ``split=0`` one step for
        all rows (the error concentrated in the strong rows).
        """
        M, mean, vt, s = self._svd(work)
        n, dim = M.shape
        s_mu = e_q / math.sqrt(3.0)
        q_mu = np.rint(mean / s_mu)
        mu = q_mu * s_mu
        c = np.maximum(s[:k] / math.sqrt(n), 1e-300)
        if split:
            s_b = 2.0 * e_q / math.sqrt(k) / c
        else:
            s_b = np.full(k, 2.0 * e_q / float(np.sqrt(np.sum(c**2))))
        s_b = s_b.astype(np.float32).astype(np.float64)  # stored as float32
        q_b = np.rint(vt[:k] / s_b[:, None])
        basis = q_b * s_b[:, None]
        # coefficients fitted to the quantized basis (rows no longer exactly orthonormal)
        coef = (M - mu) @ basis.T @ np.linalg.pinv(basis @ basis.T)
        s_c = 2.0 * e_q / math.sqrt(k / dim)
        q_c = np.rint(coef / s_c)
        approx = (q_c * s_c) @ basis + mu
        return (q_mu, q_b, q_c, s_mu, s_b, s_c), approx

    def _pack(self, work: BenchSequence, model, residual, s_r: float, level: int) -> bytes:
        q_mu, q_b, q_c, s_mu, s_b, s_c = model
        F, m, k = work.n_frames, work.n_points, q_b.shape[0]
        q_mu, q_b, q_c = (x.astype(np.int64) for x in (q_mu, q_b, q_c))
        if self.space == "shape":
            q_c = np.diff(q_c, axis=0, prepend=0)
        else:
            q_mu = np.diff(q_mu.reshape(F, 3), axis=0, prepend=0)
            q_b = np.diff(q_b.reshape(k, F, 3), axis=1, prepend=0)
        order = 0
        if residual is not None:
            # coordinate planes frame by frame; temporal delta where it is smaller
            # (searches compare plain residuals only: the choice rarely changes which model wins)
            planes = residual.transpose(2, 0, 1)
            res_bytes = pack_ints(planes, level)
            if level != SEARCH_LEVEL:
                delta = pack_ints(np.diff(planes, axis=1, prepend=0), level)
                if len(delta) < len(res_bytes):
                    order, res_bytes = 1, delta
        head = struct.pack(_PCA_HEADER, 0 if self.space == "shape" else 1, F, m, k,
                           0 if residual is None else 1 + order, s_mu, s_c, s_r)
        blob = head + s_b.astype("<f4").tobytes()
        blob += pack_ints(q_mu, level) + pack_ints(q_b, level) + pack_ints(q_c, level)
        if residual is not None:
            blob += res_bytes
        return blob

    def _candidate(self, work: BenchSequence, k: int, e_q: float, split: int, bound: float | None,
                   level: int):
        """(bytes, blob, max error of the model before residuals) of one operating point."""
        model, approx = self._quantize(work, k, e_q, split)
        approx_frames = self._frames_of(work, approx)
        if self.residuals:
            s_r = 2.0 * bound / math.sqrt(3.0) * _BOUND_MARGIN
            residual = np.rint((work.frames - approx_frames) / s_r).astype(np.int64)
            blob = self._pack(work, model, residual, s_r, level)
            return len(blob), blob, 0.0
        err = float(np.linalg.norm(approx_frames - work.frames, axis=-1).max())
        blob = self._pack(work, model, None, 0.0, level)
        return len(blob), blob, err

    def _result(self, seq: BenchSequence, k: int, e_q: float, split: int, bound: float | None):
        work = seq.stored()
        t0 = time.perf_counter()
        _, blob, _ = self._candidate(work, k, e_q, split, bound, ZSTD_LEVEL)
        encode_s = time.perf_counter() - t0
        decoded, startup, decode = _decode_timed(_PCADecoder, blob)
        decoded = seq.unpermute(decoded)
        res = BaselineResult(
            method=self.name, params={"rank": k, "quantization_error": e_q, "basis_split": split},
            n_bytes=len(blob) + seq.connectivity,
            bytes_breakdown={"model": len(blob), "connectivity": seq.connectivity},
            decoded=decoded, encode_s=encode_s, startup_s=startup, decode_s=decode, bound_abs=bound,
        )
        if bound is not None:
            res.met = _meets(seq, decoded, bound)
        return res

    def _search_residuals(self, work: BenchSequence, bound: float):
        _, _, vt, _ = self._svd(work)
        size = functools.partial(self._size, work, bound)
        # coarse: every rank at ratio 1.5, two budgets; fine: ranks around the best, more budgets
        coarse = min(size(k, 1.5 * bound, 1) for k in _rank_candidates(vt.shape[0], 1.5))
        k0 = coarse[1]
        fine = [k for k in _rank_candidates(vt.shape[0]) if k0 / 1.6 <= k <= k0 * 1.6]
        best = min(size(k, f * bound, split) for k in fine for f in (0.5, 1.0, 2.0, 4.0) for split in (0, 1))
        best = min(best, coarse)
        _, k, e_q, split = best
        for f in (0.7, 1.4):
            best = min(best, size(k, f * e_q, split))
        return best

    def _size(self, work: BenchSequence, bound: float, k: int, e_q: float, split: int):
        return (self._candidate(work, k, e_q, split, bound, SEARCH_LEVEL)[0], k, e_q, split)

    def _search_plain(self, work: BenchSequence, bound: float):
        _, _, vt, _ = self._svd(work)
        ranks = _rank_candidates(vt.shape[0])
        best, feasible = None, 0
        for k in ranks:
            if self._truncation_error(work, k) > bound:
                continue
            feasible += 1
            for split in (0, 1):
                # the largest budget that still meets the bound: bisection on a log scale
                lo, hi = -10.0, 0.0  # log2 of e_q / bound
                for _ in range(6):
                    mid = 0.5 * (lo + hi)
                    if self._candidate(work, k, 2.0**mid * bound, split, None, SEARCH_LEVEL)[2] <= bound:
                        lo = mid
                    else:
                        hi = mid
                size = self._candidate(work, k, 2.0**lo * bound, split, None, SEARCH_LEVEL)[0]
                if best is None or size < best[0]:
                    best = (size, k, 2.0**lo * bound, split)
            if feasible >= 4 and best[1] != k:
                break
        if best is None:  # not even full rank gets there: the most accurate model
            best = (0, ranks[-1], 2.0**-10 * bound, 1)
        return best

    def encode(self, seq: BenchSequence, max_error_abs: float) -> BaselineResult:
        t0 = time.perf_counter()
        work = seq.stored()
        search = self._search_residuals if self.residuals else self._search_plain
        _, k, e_q, split = search(work, max_error_abs)
        search_s = time.perf_counter() - t0
        res = self._result(seq, k, e_q, split, max_error_abs)
        res.search_s = search_s
        return res

    def sweep(self, seq: BenchSequence) -> list[BaselineResult]:
        """Rank sweep at a fine quantization (0.01% of the diagonal), no residuals: the low-rate end."""
        if self.residuals:
            return []
        _, _, vt, _ = self._svd(seq.stored())
        e_q = 1e-4 * seq.diagonal
        return [self._result(seq, k, e_q, 1, None) for k in _rank_candidates(vt.shape[0], 1.5)[:12]]


def all_baselines() -> list[Baseline]:
    """Every baseline, in table order (gltfpack last, skipped where absent)."""
    return [
        DracoPerFrame(),
        QuantDeltaZstd(),
        PCA("shape", residuals=False),
        PCA("shape", residuals=True),
        PCA("trajectory", residuals=False),
        PCA("trajectory", residuals=True),
        RawFloat32(),
        Gltfpack(),
    ]


def gltfpack_version() -> str | None:
    """``gltfpack -v``'s version line, or None when the tool is not on PATH."""
    exe = shutil.which("gltfpack")
    if exe is None:
        return None
    import subprocess

    try:
        out = subprocess.run([exe, "-v"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout or out.stderr).strip().splitlines()[0] if (out.stdout or out.stderr) else None


_MESHOPT_DECODE_JS = r"""
// Decode every EXT/KHR_meshopt_compression bufferView of a .glb with meshoptimizer's reference
// JavaScript decoder; write the plain glTF JSON and one binary buffer; print timings as JSON.
import { readFileSync, writeFileSync } from "fs";
import { pathToFileURL } from "url";
const [decoderPath, input, outJson, outBin] = process.argv.slice(2);
const t0 = performance.now();
const { MeshoptDecoder } = await import(pathToFileURL(decoderPath).href);
await MeshoptDecoder.ready;
const startup = performance.now() - t0;
const glb = readFileSync(input);
const t1 = performance.now();
const jsonLen = glb.readUInt32LE(12);
const doc = JSON.parse(glb.subarray(20, 20 + jsonLen).toString("utf8"));
const binAt = 20 + jsonLen;
const bin = glb.subarray(binAt + 8, binAt + 8 + glb.readUInt32LE(binAt));
const parts = [];
let offset = 0;
for (const view of doc.bufferViews) {
  const ext = view.extensions && (view.extensions.EXT_meshopt_compression || view.extensions.KHR_meshopt_compression);
  let data;
  if (ext) {
    const at = ext.byteOffset || 0;
    data = new Uint8Array(ext.count * ext.byteStride);
    MeshoptDecoder.decodeGltfBuffer(data, ext.count, ext.byteStride, bin.subarray(at, at + ext.byteLength),
                                    ext.mode, ext.filter);
    delete view.extensions;
  } else {
    const at = view.byteOffset || 0;
    data = bin.subarray(at, at + view.byteLength);
  }
  view.buffer = 0;
  view.byteOffset = offset;
  view.byteLength = data.length;
  parts.push(data);
  const pad = (4 - (data.length % 4)) % 4;
  if (pad) parts.push(new Uint8Array(pad));
  offset += data.length + pad;
}
const decode = performance.now() - t1;
doc.buffers = [{ byteLength: offset }];
writeFileSync(outJson, JSON.stringify(doc));
writeFileSync(outBin, Buffer.concat(parts));
console.log(JSON.stringify({ startup_ms: startup, decode_ms: decode }));
"""

_GLTF_COMPONENTS = {5120: ("<i1", 127.0), 5121: ("<u1", 255.0), 5122: ("<i2", 32767.0),
                    5123: ("<u2", 65535.0), 5125: ("<u4", None), 5126: ("<f4", None)}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _gltf_accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """An accessor's values as float64, (count, width), normalized integers mapped as glTF says."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype, norm = _GLTF_COMPONENTS[acc["componentType"]]
    width = _GLTF_WIDTH[acc["type"]]
    item = np.dtype(dtype).itemsize
    stride = view.get("byteStride") or item * width
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    raw = np.frombuffer(binary, dtype=np.uint8, count=stride * (acc["count"] - 1) + item * width, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(acc["count"], item * width), strides=(stride, 1))
    values = np.ascontiguousarray(rows).view(dtype).reshape(acc["count"], width).astype(np.float64)
    if acc.get("normalized") and norm is not None:
        values = np.maximum(values / norm, -1.0)
    return values


def _gltf_node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    out = np.eye(4)
    out[:3, :3] = rot * np.asarray(node.get("scale", [1.0, 1.0, 1.0]))[None, :]
    out[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return out


def _gltf_morph_frames(doc: dict, binary: bytes, n_frames: int, fps: float) -> np.ndarray:
    """Frames of the first mesh's morph animation: node transform (base + weights(t) @ targets)."""
    nodes = doc["nodes"]
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    node = next(i for i, n in enumerate(nodes) if "mesh" in n)
    world, i = np.eye(4), node
    while i is not None:
        world = _gltf_node_matrix(nodes[i]) @ world
        i = parent.get(i)
    prim = doc["meshes"][nodes[node]["mesh"]]["primitives"][0]
    base = _gltf_accessor(doc, binary, prim["attributes"]["POSITION"])
    targets = np.stack([_gltf_accessor(doc, binary, t["POSITION"]) for t in prim.get("targets", [])])
    n_targets = targets.shape[0]
    weights = np.eye(n_targets)[:n_frames]
    for anim in doc.get("animations", []):
        for ch in anim["channels"]:
            if ch["target"].get("path") == "weights" and ch["target"].get("node") == node:
                sampler = anim["samplers"][ch["sampler"]]
                times = _gltf_accessor(doc, binary, sampler["input"]).ravel()
                values = _gltf_accessor(doc, binary, sampler["output"]).reshape(times.size, -1)
                # STEP interpolation sampled at each frame's time
                at = np.arange(n_frames) / fps
                key = np.clip(np.searchsorted(times, at + 1e-6, side="right") - 1, 0, times.size - 1)
                weights = values[key][:, :n_targets]
    local = base[None] + (weights @ targets.reshape(n_targets, -1)).reshape(n_frames, -1, 3)
    linear, shift = world[:3, :3], world[:3, 3]
    return local @ linear.T + shift


def _glb(doc: dict, binary: bytes) -> bytes:
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(js), 0x4E4F534A) + js
            + struct.pack("<II", len(binary), 0x004E4942) + binary)


def morph_target_glb(frames: np.ndarray, faces: np.ndarray, fps: float = 30.0) -> bytes:
    """A .glb of the animation as morph targets: frame 0 as the base mesh, one target per frame
    (its offset from frame 0), and a STEP weights animation selecting target t at frame t."""
    F = frames.shape[0]
    chunks, views, accessors = [], [], []

    def add(arr: np.ndarray, kind: str, ctype: int, target: int | None, bounds: bool) -> int:
        data = np.ascontiguousarray(arr).tobytes()
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * (-len(data) % 4))
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        acc = {"bufferView": len(views) - 1, "componentType": ctype, "count": int(arr.shape[0]), "type": kind}
        if bounds:
            flat = np.asarray(arr, dtype=np.float64).reshape(arr.shape[0], -1)
            acc["min"], acc["max"] = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    pos = add(frames[0].astype("<f4"), "VEC3", 5126, 34962, True)
    idx = add(np.asarray(faces, dtype="<u4").ravel(), "SCALAR", 5125, 34963, False)
    targets = [{"POSITION": add((frames[t] - frames[0]).astype("<f4"), "VEC3", 5126, 34962, True)}
               for t in range(F)]
    times = add((np.arange(F) / fps).astype("<f4"), "SCALAR", 5126, None, True)
    weights = add(np.eye(F, dtype="<f4").ravel(), "SCALAR", 5126, None, False)
    binary = b"".join(chunks)
    doc = {
        "asset": {"version": "2.0", "generator": "vhma bench"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": pos}, "indices": idx, "targets": targets}],
                    "weights": [0.0] * F}],
        "animations": [{"samplers": [{"input": times, "output": weights, "interpolation": "STEP"}],
                        "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}],
        "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(binary)}],
    }
    return _glb(doc, binary)


def _meshopt_decoder_js() -> str | None:
    """Path of meshoptimizer's ``meshopt_decoder.mjs`` (npm package ``meshoptimizer``), or None."""
    import subprocess

    candidates = []
    if os.environ.get("VHMA_MESHOPT_DECODER"):
        candidates.append(os.environ["VHMA_MESHOPT_DECODER"])
    npm = shutil.which("npm")
    if npm:
        try:
            root = subprocess.run([npm, "root", "-g"], capture_output=True, text=True, timeout=60).stdout.strip()
            candidates.append(os.path.join(root, "meshoptimizer", "meshopt_decoder.mjs"))
        except (OSError, subprocess.SubprocessError):
            pass
    return next((c for c in candidates if c and os.path.isfile(c)), None)


class Gltfpack(Baseline):
    """glTF morph targets compressed by gltfpack (meshoptimizer), decoded by meshoptimizer's decoder.

    The animation is written as a .glb of morph targets (:func:`morph_target_glb`), packed with
    ``gltfpack -cc -vp BITS -af 0`` (position bits 8 to 16), and the whole output file is charged (it
    carries its own connectivity). Decoding runs meshoptimizer's JavaScript decoder under node (the
    npm package ``meshoptimizer``) and rebuilds every frame from the base mesh, the targets and the
    weights animation; decode time is the decoder's own time plus that rebuild. gltfpack reorders
    vertices; they are matched back to the input by nearest trajectory, for measuring only.
    Skipped with a notice when ``gltfpack``, ``node`` or the decoder is missing.
    """

    name = "gltfpack"

    def __init__(self, bits=range(8, 17)):
        self.bits = list(bits)

    def available(self) -> str | None:
        if shutil.which("gltfpack") is None:
            return "gltfpack not on PATH (npm install -g gltfpack)"
        if shutil.which("node") is None:
            return "node not on PATH (needed for meshoptimizer's decoder)"
        if _meshopt_decoder_js() is None:
            return "meshoptimizer's decoder not found (npm install -g meshoptimizer, or set VHMA_MESHOPT_DECODER)"
        return None

    def run(self, seq: BenchSequence, bits: int) -> BaselineResult:
        """Pack at ``bits`` position bits; decode; map points back to the input order."""
        import subprocess
        import tempfile

        if seq.faces is None:
            raise ValueError("gltfpack needs a triangle mesh")
        with tempfile.TemporaryDirectory(prefix="vhma-gltfpack-") as tmp:
            src, out = os.path.join(tmp, "in.glb"), os.path.join(tmp, "out.glb")
            with open(src, "wb") as fh:
                fh.write(morph_target_glb(seq.frames, seq.faces))
            t0 = time.perf_counter()
            subprocess.run(["gltfpack", "-i", src, "-o", out, "-cc", "-vp", str(bits), "-af", "0"],
                           check=True, capture_output=True, timeout=600)
            encode_s = time.perf_counter() - t0
            n_bytes = os.path.getsize(out)
            script = os.path.join(tmp, "decode.mjs")
            with open(script, "w", encoding="utf-8") as fh:
                fh.write(_MESHOPT_DECODE_JS)
            js_out, bin_out = os.path.join(tmp, "dec.json"), os.path.join(tmp, "dec.bin")
            proc = subprocess.run(["node", script, _meshopt_decoder_js(), out, js_out, bin_out],
                                  check=True, capture_output=True, text=True, timeout=600)
            timing = json.loads(proc.stdout.strip().splitlines()[-1])
            with open(js_out, encoding="utf-8") as fh:
                doc = json.load(fh)
            with open(bin_out, "rb") as fh:
                binary = fh.read()
        t0 = time.perf_counter()
        packed = _gltf_morph_frames(doc, binary, seq.n_frames, 30.0)
        rebuild = time.perf_counter() - t0
        decoded = _match_trajectories(seq.frames, packed)
        return BaselineResult(
            method=self.name, params={"position_bits": bits, "flags": "-cc -af 0"},
            n_bytes=n_bytes, bytes_breakdown={"glb": n_bytes}, decoded=decoded, encode_s=encode_s,
            startup_s=timing["startup_ms"] / 1000.0, decode_s=timing["decode_ms"] / 1000.0 + rebuild,
        )

    def encode(self, seq: BenchSequence, max_error_abs: float) -> BaselineResult:
        t0 = time.perf_counter()
        best = None
        # a grid of 2^b steps over the largest extent needs about this many bits; start a little
        # below (each gltfpack run costs a process) and go up until the bound is met
        extent = float(np.ptp(seq.frames.reshape(-1, 3), axis=0).max())
        estimate = math.ceil(math.log2(max(extent * math.sqrt(3.0) / (2.0 * max_error_abs), 1.0)))
        tried: dict[int, BaselineResult] = {}

        def attempt(bits: int) -> BaselineResult:
            if bits not in tried:
                tried[bits] = self.run(seq, bits)
                tried[bits].met = _meets(seq, tried[bits].decoded, max_error_abs)
            return tried[bits]

        start = min((b for b in self.bits if b >= estimate - 1), default=self.bits[-1])
        bits = start
        while not attempt(bits).met and bits < self.bits[-1]:
            bits += 1
        while bits == start and bits > self.bits[0] and attempt(bits - 1).met:
            bits -= 1
            start = bits
        met = [b for b, r in tried.items() if r.met]
        best = tried[min(met)] if met else tried[max(tried)]
        best.bound_abs = max_error_abs
        best.search_s = time.perf_counter() - t0 - best.encode_s
        return best

    def sweep(self, seq: BenchSequence) -> list[BaselineResult]:
        return [self.run(seq, b) for b in self.bits[::2]]


def _match_trajectories(original: np.ndarray, decoded: np.ndarray) -> np.ndarray:
    """``decoded`` (F, m', 3) in some point order, rearranged to ``original``'s (F, m, 3) order by
    nearest trajectory (a few frames' positions together)."""
    from scipy.spatial import cKDTree

    pick = np.unique(np.linspace(0, original.shape[0] - 1, min(6, original.shape[0])).astype(int))
    feats = lambda a: a[pick].transpose(1, 0, 2).reshape(a.shape[1], -1)  # noqa: E731
    _, nearest = cKDTree(feats(decoded)).query(feats(original))
    return decoded[:, nearest]

"""A second ``.vhma`` decoder, written from ``format_spec/vhma-format.md`` alone.

It imports nothing of ``vhma``: only numpy, the public standards the specification cites (zstd through
``zstandard``, Draco through ``DracoPy``, CRC-32 through ``zlib``, SHA-256 through ``hashlib``) and the
specification's own pseudo-code (the range decoder and the context blocks of sections 2.3-2.4, the
basis of section 10.1, the cage checks of section 6.1). ``tests/test_conformance.py`` runs it on the
whole conformance suite: that is how the specification is checked to be complete, as far as a decoder
written by the same team can check it. It implements format 1.6: the group checks of section 9.1, the
integer range of section 1 (every stored integer and every partial running sum below 2^52), zstd frames
that fill their declared length (section 1, the frame walked as RFC 8878 lays it out), the residual
step against the lattice's bound and the work limits over the payload size (section 3), context
blocks whose rows are bounded by their code (section 2.3), the decoding levels of section 10.2
(``decode(..., level=)``), and the level order of section 9.2 (HEAD flags bit 3 from minor version 4,
the longer ``GIDX`` of section 8, ``FRES`` chunks and their residual checks) with its level prefixes
(section 9.3), which decode at the levels they hold, the geometric prediction of ``RBAS``
(section 7.2, coding bit 2, minor version 5), one scalar IEEE operation at a time, and the harmonic
weights of a trajectory-space ``RBAS`` (section 7.2, coding bit 3, minor version 6), whose harmonic
coefficients ``W_h`` are the coefficients it reports and the map of its ``harmonic`` level (section
10.2).
"""

from __future__ import annotations

import hashlib
import math
import struct
import zlib

import numpy as np

SIGNATURE = b"\x89VHMA\r\n\x1a"
M64 = (1 << 64) - 1
#: section 1: every stored integer and every running sum is below this in magnitude
RANGE = 1 << 52


class Corrupt(Exception):
    """Section 1's ``CorruptDataError``."""

    name = "CorruptDataError"


class Truncated(Corrupt):
    name = "TruncatedError"


class Unsupported(Corrupt):
    name = "UnsupportedVersionError"


class MissingInput(Exception):
    """A method-3 file decoded without its reference (section 4: not a corrupt file)."""


def need(condition, message: str = "") -> None:
    if not condition:
        raise Corrupt(message)


def in_range(values: np.ndarray, what: str = "integer") -> np.ndarray:
    """Section 1's integer range: ``|v| < 2^52`` (compared both ways: ``abs`` of ``-2^63`` is negative)."""
    v = np.asarray(values)
    need(v.size == 0 or (int(v.max()) < RANGE and int(v.min()) > -RANGE), f"{what} beyond 2^52")
    return v


def running(values: np.ndarray, axis: int = 0, what: str = "running sum") -> np.ndarray:
    """A running sum (section 1): every partial sum checked, not only the last.

    The stored values are already below 2^52, so the first partial sum that leaves the range is below
    2^53 and exact in int64: checking every int64 partial sum finds it before any could wrap.
    """
    return in_range(np.cumsum(in_range(np.asarray(values, dtype=np.int64), what), axis=axis), what)


class Payload:
    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def take(self, n: int) -> bytes:
        need(0 <= n <= len(self.data) - self.pos, "field overruns its chunk")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str):
        return struct.unpack("<" + fmt, self.take(struct.calcsize("<" + fmt)))

    def rest(self) -> bytes:
        return self.data[self.pos:]

    def done(self) -> None:
        need(self.pos == len(self.data), "bytes after the chunk's last field")


# ---- sections 2.3 and 2.4 --------------------------------------------------------------------------

def cdf(weights: list[float]) -> list[int]:
    S = len(weights)
    if not any(weights):
        weights = [1.0] * S
    norm = 0.0
    for w in weights:
        norm += w
    scale = (2.0 ** 24 - S) / norm
    C, acc = [0], 0.0
    for k in range(1, S):
        acc += weights[k - 1]
        C.append(math.floor(acc * scale) + k)
    return C + [1 << 24]


class RangeDecoder:
    def __init__(self, words: list[int]) -> None:
        self.words, self.read = words, 0
        self.lower, self.range = 0, M64
        self.point = (self.next() << 32) | self.next()

    def next(self) -> int:
        self.read += 1
        return self.words[self.read - 1] if self.read <= len(self.words) else 0

    def decode(self, C: list[int]) -> int:
        step = self.range >> 24
        t = ((self.point - self.lower) & M64) // step
        need(t < 1 << 24, "invalid range-coded data")
        lo, hi = 0, len(C) - 2
        while lo < hi:  # the symbol with C[s] <= t < C[s + 1]
            mid = (lo + hi + 1) // 2
            if C[mid] <= t:
                lo = mid
            else:
                hi = mid - 1
        s = lo
        self.lower = (self.lower + step * C[s]) & M64
        self.range = step * (C[s + 1] - C[s])
        if self.range < 1 << 32:
            self.lower = (self.lower << 32) & M64
            self.range = (self.range << 32) & M64
            self.point = ((self.point << 32) & M64) | self.next()
        return s

    def exhausted(self) -> bool:
        return self.read >= len(self.words) and (
            self.range == M64 or ((self.point - self.lower) & M64) < (1 << 33) - 1)


class RangeEncoder:
    """The informative encoder of section 2.4."""

    def __init__(self) -> None:
        self.lower, self.range, self.words = 0, M64, []

    def _carry(self) -> None:
        i = len(self.words) - 1
        while True:
            self.words[i] = (self.words[i] + 1) & 0xFFFFFFFF
            if self.words[i]:
                return
            i -= 1

    def encode(self, s: int, C: list[int]) -> None:
        step = self.range >> 24
        lower = self.lower + step * C[s]
        if lower > M64:
            self._carry()
        self.lower = lower & M64
        self.range = step * (C[s + 1] - C[s])
        if self.range < 1 << 32:
            self.words.append(self.lower >> 32)
            self.lower = (self.lower << 32) & M64
            self.range = (self.range << 32) & M64

    def finish(self) -> list[int]:
        if self.range == M64:
            return self.words
        point = self.lower + (1 << 32) - 1
        if point > M64:
            self._carry()
        self.words.append((point & M64) >> 32)
        while self.words and self.words[-1] == 0:
            self.words.pop()
        return self.words


THRESHOLDS = [math.ldexp(math.sqrt(2.0) if r % 2 else 1.0, r // 2 - 3) for r in range(31)]


def context_block(p: Payload, n: int, c: int, earlier) -> np.ndarray:
    """Section 2.3: ``earlier(i)`` is row ``i``'s list of earlier neighbours."""
    need(n <= 1 << 18 or (c == 1 and earlier is None), "context block too long")
    S, classes = p.unpack("BB")
    need(classes == 32 and S % 2 == 0 and 8 <= S <= 106, "alphabet or classes")
    scales = np.frombuffer(p.take(2 * c), "<f2").astype(np.float64).tolist()
    need(all(math.isfinite(x) and x >= 0 for x in scales), "scales")
    table = int_block(p, 32 * S, layouts=(0, 1))
    need(table.min(initial=0) >= 0 and table.max(initial=0) <= 65535, "table counts")
    tables = [cdf(row) for row in table.reshape(32, S).astype(np.float64).tolist()]
    (w,) = p.unpack("I")
    words = list(struct.unpack(f"<{w}I", p.take(4 * w)))
    (b,) = p.unpack("I")
    raw = p.take(-(-b // 8))
    # rows bounded by their code (section 2.3), for a block decoded row by row: every block but the
    # one column without earlier neighbours of integer-block layout 2 (the exception of the 2^18 rule;
    # the text's "more than one column, or earlier neighbours" leaves out a block of zero columns)
    if not (c == 1 and earlier is None):
        need(n <= 4096 + 4 * (4 * w + -(-b // 8)), "context block rows exceed what its code can pay for")
    bit = 0

    def bits(k: int) -> int:
        nonlocal bit
        need(bit + k <= b, "raw bits overrun")
        v = 0
        for _ in range(k):
            v = (v << 1) | (raw[bit >> 3] >> (7 - (bit & 7))) & 1
            bit += 1
        return v

    coder = RangeDecoder(words)
    out = [[0] * c for _ in range(n)]
    K = 1.0 - 0.7
    for i in range(n):
        rows = earlier(i) if earlier is not None else []
        for j in range(c):
            if rows:
                A = float(sum(abs(out[k][j]) for k in rows))
                x = 0.7 * (A / len(rows)) + K * scales[j]
            else:
                x = scales[j]
            s = coder.decode(tables[sum(1 for t in THRESHOLDS if t <= x)])
            if s:
                negative = bits(1)
                if s < 8:
                    a = s
                else:
                    e = (s - 8) // 2 + 4
                    a = (1 << (e - 1)) + ((s - 8) & 1) * (1 << (e - 2)) + bits(e - 2)
                out[i][j] = -a if negative else a
    need(bit == b, "raw bits left over")
    need(coder.exhausted(), "range-coded data does not end where it should")
    return np.array(out, dtype=np.int64).reshape(n, c)


# ---- section 2.2 -------------------------------------------------------------------------------------

def zstd_frame_length(data: bytes) -> int:
    """The length of the Zstandard frame at the start of ``data``, from its header and block headers
    (RFC 8878, sections 3.1.1-3.1.1.2): frame header, blocks, then the content checksum when flagged."""
    need(len(data) >= 5 and data[:4] == b"\x28\xb5\x2f\xfd", "not a zstd frame")
    fhd = data[4]
    fcs_flag, single, reserved, checksum, dict_flag = fhd >> 6, fhd >> 5 & 1, fhd >> 3 & 1, fhd >> 2 & 1, fhd & 3
    need(reserved == 0, "zstd frame header reserved bit")
    pos = 5 + (0 if single else 1) + (0, 1, 2, 4)[dict_flag] + ((1 if single else 0), 2, 4, 8)[fcs_flag]
    while True:
        need(pos + 3 <= len(data), "zstd frame overruns its field")
        header = int.from_bytes(data[pos:pos + 3], "little")
        pos += 3
        last, kind, size = header & 1, header >> 1 & 3, header >> 3
        need(kind != 3, "zstd reserved block type")
        pos += 1 if kind == 1 else size  # an RLE block stores one byte
        need(pos <= len(data), "zstd frame overruns its field")
        if last:
            break
    return pos + 4 * checksum


def zstd(frame: bytes, size: int) -> bytes:
    """Section 1: a zstd frame filling its declared length exactly, inflating to ``size`` bytes."""
    import zstandard

    need(zstd_frame_length(frame) == len(frame), "bytes after the zstd frame in its declared length")
    try:
        declared = zstandard.get_frame_parameters(frame).content_size
        need(declared in (zstandard.CONTENTSIZE_UNKNOWN, size), "zstd frame declares another size")
        # never more than one byte beyond the expected size, with or without a declared content size
        with zstandard.ZstdDecompressor().stream_reader(frame, read_across_frames=False) as reader:
            out = reader.read(size + 1)
    except zstandard.ZstdError:
        raise Corrupt("invalid zstd frame") from None
    need(len(out) == size, "zstd frame inflates to another size")
    return out


def unzigzag(z: np.ndarray) -> np.ndarray:
    z = z.astype(np.uint64)
    return ((z >> np.uint64(1)) ^ (np.uint64(0) - (z & np.uint64(1)))).view(np.int64)


def int_block(p: Payload, count: int, layouts=(0, 1, 2)) -> np.ndarray:
    width, layout, got = p.unpack("BBI")
    need(got == count, "integer block count")
    need(width in (0, 1, 2, 4, 8), "width")
    if width == 0:
        need(layout == 0, "layout")
        return np.zeros(count, dtype=np.int64)
    need(layout in layouts and not (layout == 1 and width == 1), "layout")
    (zlen,) = p.unpack("I")
    data = p.take(zlen)
    if layout == 2:
        q = Payload(data)
        v = context_block(q, count, 1, None).reshape(-1)
        q.done()
        z = (v << 1) ^ (v >> 63)
        need(width == 8 or z.astype(np.uint64).max(initial=0) < 1 << (8 * width), "value wider than width")
        return v
    raw = np.frombuffer(zstd(data, width * count), np.uint8)
    if layout == 1:
        raw = raw.reshape(width, count).T.copy()
    return in_range(unzigzag(raw.view(f"<u{width}").reshape(-1)), "stored integer")


# ---- section 6.1 -------------------------------------------------------------------------------------

def check_cage(V: np.ndarray, F: np.ndarray) -> None:
    nv = V.shape[0]
    need(np.all((F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])), "repeated corner")
    need(np.unique(F).size == nv, "unreferenced vertex")
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    need(diag > 0, "no extent")
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    need(np.all(np.linalg.norm(np.cross(p1 - p0, p2 - p0), axis=1) > 2e-12 * diag ** 2), "degenerate face")
    directed = [(int(F[f, k]), int(F[f, (k + 1) % 3])) for f in range(F.shape[0]) for k in range(3)]
    need(len(set(directed)) == len(directed), "an edge traversed twice in one direction")
    undirected = {}
    for a, b in directed:
        undirected[frozenset((a, b))] = undirected.get(frozenset((a, b)), 0) + 1
    need(all(v == 2 for v in undirected.values()), "not closed / not 2-manifold")
    for v in range(nv):  # a single fan: faces at v connected through edges at v
        faces = [f for f in range(F.shape[0]) if v in F[f]]
        seen, todo = {faces[0]}, [faces[0]]
        while todo:
            f = todo.pop()
            for g in faces:
                if g not in seen and len(set(F[f].tolist()) & set(F[g].tolist())) == 2:
                    seen.add(g)
                    todo.append(g)
        need(len(seen) == len(faces), "vertex is not manifold")
    vol = float(np.einsum("ij,ij->", p0, np.cross(p1, p2))) / 6.0
    need(abs(vol) > 1e-12 * diag ** 3, "zero volume")
    need(vol > 0, "inward cage")


# ---- section 10.1 ------------------------------------------------------------------------------------

def basis(V: np.ndarray, F: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``Phi`` at points ``X`` (n, 3), vectorised over the points, face by face."""
    nv, nf = V.shape[0], F.shape[0]
    A = V[None, :, :] - X[:, None, :]
    R = np.linalg.norm(A, axis=2)
    out = np.zeros((X.shape[0], nv + nf))

    def dot(u, w):
        return np.einsum("nd,nd->n", u, w)

    def edge(i: int, j: int) -> np.ndarray:
        a, b = A[:, i], A[:, j]
        L = np.linalg.norm(V[j] - V[i])
        P, s, ab = R[:, i] * R[:, j], R[:, i] + R[:, j], dot(a, b)
        axb = np.cross(a, b)
        with np.errstate(divide="ignore", invalid="ignore"):
            E = np.where(ab >= 0, P + ab, dot(axb, axb) / (P - ab))
            return np.log1p(L * (s + L) / E)

    with np.errstate(divide="ignore", invalid="ignore"):
        for f in range(nf):
            c = [int(x) for x in F[f]]
            p = V[c]
            a = [A[:, k] for k in c]
            r = [R[:, k] for k in c]
            omega = 2 * np.arctan2(dot(a[0], np.cross(a[1], a[2])),
                                   r[0] * r[1] * r[2] + dot(a[0], a[1]) * r[2] + dot(a[1], a[2]) * r[0]
                                   + dot(a[2], a[0]) * r[1])
            N = np.cross(p[1] - p[0], p[2] - p[0])
            n = N / np.linalg.norm(N)
            h = -(a[0] @ n)
            lk = [p[(k + 1) % 3] - p[k] for k in range(3)]
            m = [np.cross(lk[k] / np.linalg.norm(lk[k]), n) for k in range(3)]
            I = [edge(c[k], c[(k + 1) % 3]) for k in range(3)]
            out[:, nv + f] = -(sum((a[k] @ m[k]) * I[k] for k in range(3)) + h * omega) / (4 * math.pi)
            for k in range(3):
                g = np.cross(n, lk[(k + 1) % 3]) / np.linalg.norm(N)
                W = (1 - a[k] @ g) * omega + h * sum((g @ m[e]) * I[e] for e in range(3))
                out[:, c[k]] += W / (4 * math.pi)
    return out


# ---- section 4.1 -------------------------------------------------------------------------------------

def draco(data: bytes, geometry: int, methods: tuple[int, ...], m: int):
    need(len(data) >= 11 and data[:5] == b"DRACO", "Draco signature")
    version = (data[5], data[6])
    need(version in {(2, 0), (2, 1), (2, 2), (2, 3)}, "Draco version")
    need(data[7] == geometry and data[8] in methods, "Draco geometry or method does not match")
    need(struct.unpack_from("<H", data, 9)[0] == 0, "Draco flags")
    if data[8] == 0 and geometry == 0:
        need(len(data) >= 15 and struct.unpack_from("<i", data, 11)[0] == m, "Draco point count")
    elif data[8] == 0:
        if version >= (2, 2):
            pos, counts = 11, []
            for _ in range(2):
                value, shift, used = 0, 0, 0
                while True:
                    need(pos < len(data) and used < 6, "Draco varint")
                    byte = data[pos]
                    pos, used = pos + 1, used + 1
                    value |= (byte & 0x7F) << shift
                    shift += 7
                    if not byte & 0x80:
                        break
                counts.append(value)
            faces, points = counts
        else:
            need(len(data) >= 19, "Draco header")
            faces, points = struct.unpack_from("<II", data, 11)
        need(points == m and 1 <= faces <= 1024 * len(data) + 8 * m, "Draco counts")
    import DracoPy

    try:
        mesh = DracoPy.decode(data)
    except Exception:  # noqa: BLE001 (any failure of the Draco decoder)
        raise Corrupt("Draco data") from None
    points = np.asarray(mesh.points, dtype=np.float32).astype(np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    return points, faces


# ---- the file ------------------------------------------------------------------------------------------

ORDER = ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "RBAS", "GIDX", "FGRP")
#: section 9.2: the order of a level-ordered file (flags bit 3); FGRP and FRES repeat
LEVEL_ORDER = ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "GIDX", "FGRP", "RBAS", "FRES")
#: section 10.2's decoding levels, coarsest first
LEVELS = ("harmonic", "model", "full")
FLAG_LEVEL_ORDER = 8


def chunks(data: bytes) -> tuple[list[tuple[str, bytes, int]], int, bool]:
    """The chunks before ``IEND`` as ``(type, payload, offset)``, the file's minor version, and whether
    ``IEND`` ends the data (False: the data ends at a chunk boundary before ``IEND``, which only a level
    prefix of section 9.3 may do; the caller decides)."""
    n = len(data)
    if n < 8:
        raise (Truncated if SIGNATURE.startswith(data) else Corrupt)("signature")
    need(data[:8] == SIGNATURE, "signature")
    if n < 16:
        raise Truncated("header")
    major, minor, reserved = struct.unpack_from("<HHI", data, 8)
    if major == 0 or major > 1:
        raise Unsupported("major version")
    need(reserved == 0, "reserved")
    out, pos = [], 16
    while True:
        if pos == n:
            return out, minor, False
        if n - pos < 12:
            raise Truncated("inside a chunk header")
        kind = data[pos:pos + 4]
        (length,) = struct.unpack_from("<I", data, pos + 4)
        need(kind.isascii() and kind.isalpha(), "chunk type")
        need(length < 1 << 31, "chunk length")
        if pos + 12 + length > n:
            raise Truncated("chunk payload")
        payload = data[pos + 8:pos + 8 + length]
        need(zlib.crc32(kind + payload) == struct.unpack_from("<I", data, pos + 8 + length)[0], "CRC")
        if kind == b"IEND":
            need(length == 0 and pos + 12 == n, "IEND")
            return out, minor, True
        out.append((kind.decode(), payload, pos))
        need(len(out) <= 1 << 20, "too many chunks")
        pos += 12 + length


def _prefix_ends(critical, size: int) -> tuple[int, int] | None:
    """Section 9.3: ``(harmonic end, model end)`` where the data (``size`` bytes, ending at a chunk
    boundary before ``IEND``) is a level prefix that has its ``GIDX``; None where it is not one."""
    if not critical or critical[0][0] != "HEAD" or len(critical[0][1]) != 72:
        return None
    flags = struct.unpack_from("<I", critical[0][1], 64)[0]
    gidx = [(payload, pos) for kind, payload, pos in critical if kind == "GIDX"]
    if not flags & FLAG_LEVEL_ORDER or not gidx or len(gidx[0][0]) < 16:
        return None
    harmonic_end, model_end = struct.unpack_from("<QQ", gidx[0][0])
    arrived = gidx[0][1] + 12 + len(gidx[0][0])
    if harmonic_end < arrived or size not in (harmonic_end, model_end):
        return None
    return harmonic_end, model_end


def decode(data: bytes, reference: np.ndarray | None = None, level: str = "full") -> dict:
    """Everything section 12.1 says a decoder reproduces, as a dict of arrays (None where absent), with
    ``frames`` at decoding ``level`` (section 10.2) and ``levels``, the levels the data holds (all
    three for a whole file; a level prefix, section 9.3, holds ``harmonic``, and ``model`` when it
    reaches the model end). Every chunk present is checked whatever the level."""
    need(level in LEVELS, "unknown level")
    critical, ancillary = [], set()
    found, minor, complete = chunks(data)
    for kind, payload, pos in found:
        if kind[0].islower():
            need(critical and kind not in ancillary, "ancillary before HEAD or repeated")
            ancillary.add(kind)
        else:
            critical.append((kind, payload, pos))
    ends = None
    if not complete:  # section 9.3: a level prefix, or a file that ends before IEND
        ends = _prefix_ends(critical, len(data))
        if ends is None:
            raise Truncated("the data ends before IEND, not at a level end")
    held = LEVELS if complete else (("harmonic", "model") if len(data) == ends[1] else ("harmonic",))
    need(critical and critical[0][0] == "HEAD", "HEAD first")
    head = critical[0][1]
    need(len(head) == 72, "HEAD size")
    F, m, G, ng, nv, nf = struct.unpack_from("<6I", head)
    fps, eps, delta, q, diag = struct.unpack_from("<5d", head, 24)
    flags, reserved = struct.unpack_from("<2I", head, 64)
    need(reserved == 0 and flags & ~15 == 0, "HEAD flags or reserved")
    need(not flags & FLAG_LEVEL_ORDER or minor >= 4, "flags bit 3 (level order) in a file of minor version below 4")
    level_ordered = bool(flags & FLAG_LEVEL_ORDER)
    order = LEVEL_ORDER if level_ordered else ORDER
    repeated = ("FGRP", "FRES") if level_ordered else ("FGRP",)
    for kind, _, _ in critical:
        need(kind in order, "unknown critical chunk")
    ranks = [order.index(k) for k, _, _ in critical]
    need(all(b > a or (a == b and order[a] in repeated) for a, b in zip(ranks, ranks[1:])), "order")
    kinds = [k for k, _, _ in critical]
    need(all(k in kinds for k in ("HEAD", "REFS", "CAGE", "QPAR", "GIDX")), "missing chunk")
    one = {k: p for k, p, _ in critical if k not in repeated}
    groups = [(p, pos) for k, p, pos in critical if k == "FGRP"]
    fres = [(p, pos) for k, p, pos in critical if k == "FRES"]

    need(1 <= F <= 1 << 24 and 1 <= m <= 1 << 26 and 1 <= G <= 4096 and ng == -(-F // G), "HEAD counts")
    need(4 <= nv <= 1 << 17 and 4 <= nf <= 200000, "cage size")
    for v in (fps, q, diag):
        need(math.isfinite(v) and 1e-30 <= v <= 1e30, "HEAD value")
    residuals = bool(flags & 1)
    for v in (eps, delta):
        need(math.isfinite(v) and v >= 0 and (v > 0) == residuals, "inconsistent")
        need(v == 0 or 1e-30 <= v <= 1e30, "HEAD value")
    if residuals:  # section 3: the lattice keeps the stated bound
        rho = math.sqrt(5.0) / 4.0 if flags & 4 else math.sqrt(3.0) / 2.0
        need(delta * rho <= eps * (1.0 + 1e-12), "residual step too large for the bound")
    a = nv + nf
    # section 3: work limits over the payload size (file header, IEND, critical chunks with framing;
    # of a level prefix the critical chunks it holds, and IEND's 12 bytes all the same)
    P = 16 + 12 + sum(12 + len(payload) for _, payload, _ in critical)
    need(m * a <= (1 << 20) + 1024 * P, "basis work limit")
    limit = (1 << 20) + 4096 * P  # the group work limit, also for the CBAS and RBAS ranks
    need(3 * min(G, F) * (m + a) <= limit, "group work limit")
    # section 9.1: the model check, over the critical chunks before GIDX in file order; section 9.2:
    # the residual checks' seed M_R continues it over RBAS (which follows GIDX in a level-ordered file)
    checked = minor >= 3
    model_check = 0
    for kind, payload, _ in critical:
        if kind == "GIDX":
            break
        model_check = zlib.crc32(kind.encode() + struct.pack("<I", len(payload)) + payload, model_check)
    residual_seed = model_check
    if level_ordered and "RBAS" in one:
        residual_seed = zlib.crc32(b"RBAS" + struct.pack("<I", len(one["RBAS"])) + one["RBAS"], model_check)

    gidx = one["GIDX"]
    base = 0
    if level_ordered:  # section 8: the level ends, the FGRP entries, then with residuals the FRES entries
        need(len(gidx) == 16 + 20 * ng * (2 if residuals else 1), "GIDX size")
        harmonic_end, model_end = struct.unpack_from("<QQ", gidx)
        base = 16
    else:
        need(len(gidx) == 20 * ng, "GIDX size")
    need(len(groups) == ng, "FGRP count")
    for g in range(ng):
        first, count, offset, length = struct.unpack_from("<IIQI", gidx, base + 20 * g)
        need(first == g * G and count == min(G, F - g * G), "GIDX frames")
        need(offset == groups[g][1] and length == len(groups[g][0]), "GIDX pointer")
    if level_ordered:
        last = groups[-1][1] + 12 + len(groups[-1][0])
        need(harmonic_end == last, "GIDX harmonic end")
        rbas_at = [pos + 12 + len(p) for k, p, pos in critical if k == "RBAS"]
        if complete or len(data) == model_end:
            need(model_end == (rbas_at[0] if rbas_at else harmonic_end), "GIDX model end")
        else:  # a prefix at the harmonic end of a file with RBAS: what follows is not here
            need(model_end > harmonic_end, "GIDX model end")
        if complete:
            need(len(fres) == (ng if residuals else 0), "FRES count")
        else:
            need(not fres, "FRES in a level prefix")
        if residuals:
            for g in range(ng):
                first, count, offset, length = struct.unpack_from("<IIQI", gidx, base + 20 * (ng + g))
                need(first == g * G and count == min(G, F - g * G), "GIDX FRES frames")
                if complete:
                    need(offset == fres[g][1] and length == len(fres[g][0]), "GIDX FRES pointer")
    else:
        need(not fres, "FRES in a file that is not level-ordered")

    # REFS
    p = Payload(one["REFS"])
    method, count = p.unpack("BI")
    need(count == m, "REFS points")
    need((method == 3) == bool(flags & 2), "external flag")
    ref_faces = None
    if method == 3:
        digest = p.take(32)
        p.done()
        if reference is None:
            raise MissingInput("reference")
        ref = np.ascontiguousarray(reference, dtype="<f8")
        if ref.shape != (m, 3) or hashlib.sha256(ref.tobytes()).digest() != digest:
            raise MissingInput("reference")
        ref = ref.astype(np.float64)
    else:
        need(method in (0, 1, 2, 4, 5), "REFS method")
        (length,) = p.unpack("I")
        blob = p.take(length)
        if method == 0:
            need(24 * m <= 1024 * max(length, 1), "REFS expansion")
            ref = np.frombuffer(zstd(blob, 24 * m), "<f8").reshape(m, 3).astype(np.float64)
        else:
            need(m <= 64 * max(length, 1), "Draco expansion")
            pts, dfaces = draco(blob, 0 if method == 2 else 1, (0,) if method in (1, 2) else (0, 1), m)
            need(pts.shape[0] == m, "Draco point count")
            ref = pts
            if method != 2:
                need(dfaces.size and dfaces.min() >= 0 and dfaces.max() < m, "Draco faces")
                ref_faces = dfaces
            if method == 4:
                k = dfaces.shape[0]
                vmap = running(int_block(p, m), what="vertex map")
                fmap = running(int_block(p, k), what="face map")
                rot = int_block(p, k)
                for arr, size in ((vmap, m), (fmap, k)):
                    need(np.array_equal(np.sort(arr), np.arange(size)), "map is not a permutation")
                need(rot.min() >= 0 and rot.max() <= 2, "rotations")
                inv = np.empty(m, dtype=np.int64)
                inv[vmap] = np.arange(m)
                T = dfaces[fmap]
                rows = np.arange(k)
                ref_faces = inv[np.stack([T[rows, (cc - rot) % 3] for cc in range(3)], axis=1)]
                ref = pts[vmap]
        p.done()
        need(np.all(np.isfinite(ref)) and np.abs(ref).max() <= 1e30, "reference coordinates")

    # CONN
    faces, tets, polygons, components = ref_faces, None, None, None
    if "CONN" in one:
        p = Payload(one["CONN"])
        seen, pidx, psizes = set(), None, None
        for _ in range(p.unpack("B")[0]):
            tag, rows, width = p.unpack("BII")
            need(tag in (1, 2, 3, 4, 5) and tag not in seen, "CONN tag")
            seen.add(tag)
            need(width == {1: 3, 2: 4}.get(tag, 1) and rows <= 1 << 28
                 and rows * width <= 64 * m * width + (1 << 16), "CONN size")
            v = int_block(p, rows * width)
            if tag in (1, 2, 3):
                v = running(v, what="CONN indices")
                need(v.size == 0 or (v.min() >= 0 and v.max() < m), "CONN index outside")
                if tag == 1:
                    need(ref_faces is None, "faces twice")
                    faces = v.reshape(rows, 3)
                elif tag == 2:
                    tets = v.reshape(rows, 4)
                else:
                    pidx = v
            elif tag == 4:
                need(v.min(initial=1) >= 1, "polygon size")
                psizes = v
            else:
                need(v.min(initial=0) >= 0, "component size")
                components = np.concatenate([[0], running(v, what="component sizes")])
                need(components[-1] == m, "components")
        p.done()
        need((pidx is None) == (psizes is None), "polygons")
        if pidx is not None:
            offsets = np.concatenate([[0], running(psizes, what="polygon sizes")])
            need(offsets[-1] == pidx.size, "polygon sizes")
            polygons = (pidx, offsets)

    # CAGE
    p = Payload(one["CAGE"])
    cnv, cnf, width = p.unpack("IIB")
    need((cnv, cnf) == (nv, nf), "CAGE counts")
    (length,) = p.unpack("I")
    blob = p.take(length)
    if width == 0:
        p.done()
        V, CF = draco(blob, 1, (1,), nv)
        need(V.shape == (nv, 3) and CF.shape == (nf, 3), "Draco cage counts")
    else:
        need(width in (4, 8), "cage width")
        need(3 * width * nv <= 1024 * max(length, 1) and nf <= 64 * len(one["CAGE"]), "CAGE expansion")
        V = np.frombuffer(zstd(blob, 3 * width * nv), "<f4" if width == 4 else "<f8").reshape(nv, 3)
        V = V.astype(np.float64)
        CF = running(int_block(p, 3 * nf), what="cage faces").reshape(nf, 3)
        p.done()
    need(CF.min() >= 0 and CF.max() < nv, "cage faces")
    need(np.all(np.isfinite(V)) and np.abs(V).max() <= 1e30, "cage coordinates")
    check_cage(V, CF)

    # QPAR
    qpar = one["QPAR"]
    if len(qpar) == a:
        e = np.frombuffer(qpar, np.int8).astype(np.int64)
    else:
        p = Payload(qpar)
        d = int_block(p, a)
        p.done()
        need(np.abs(d).max(initial=0) <= 255, "QPAR steps")
        e = running(d, what="QPAR exponents")
    need(np.abs(e).max(initial=0) <= 100, "QPAR exponent")
    steps = (q * np.ldexp(1.0, -e))[:, None]

    # CBAS
    low_rank = None
    if "CBAS" in one:
        p = Payload(one["CBAS"])
        r, s = p.unpack("Ii")
        need(1 <= r <= 1024 and -64 <= s <= 64, "CBAS fields")
        need(r * a * 3 <= 16 * len(one["CBAS"]) + 4096 and 3 * r * (m + a) <= limit, "CBAS size")
        low_rank = (int_block(p, 3 * a).reshape(a, 3), int_block(p, 3 * r * a).reshape(r, a, 3), s)
        p.done()

    # RBAS
    detail, harmonic = None, None
    if "RBAS" in one:
        detail, harmonic = residual_model(one["RBAS"], m, F, a, limit, faces, tets, ref, minor, level_ordered)
    #: section 7.2, harmonic weights: ``V_j``, 1 for a vertex function and 0 for a face function
    vertex_functions = (np.arange(a) < nv).astype(np.float64)

    def residual_block(p: Payload, n: int, rmode: int, check: int) -> tuple[np.ndarray, int]:
        """A group's residual block (sections 9 and 10, step 4): ``R`` (n, m, 3) and the check continued."""
        stored = int_block(p, n * m * 3)
        check = zlib.crc32(stored.astype("<i8").tobytes(), check)
        R = stored.reshape(n, m, 3)
        if rmode == 2:
            R = running(R, axis=0, what="residuals")
        return R, check

    # section 9.2: the FRES chunks of a level-ordered file
    fres_residuals = []
    for g, (payload, _) in enumerate(fres):
        n = min(G, F - g * G)
        p = Payload(payload)
        prefix = p.take(8)
        index, rmode, reserved8, reserved16 = struct.unpack("<IBBH", prefix)
        need(index == g and rmode in (1, 2) and reserved8 == 0 and reserved16 == 0, "FRES prefix")
        R, check = residual_block(p, n, rmode, zlib.crc32(prefix, residual_seed))
        need(p.unpack("I")[0] == check, "residual check mismatch")
        p.done()
        fres_residuals.append(R)

    # GIDX/FGRP and section 10
    n_v = V.shape[0]
    N = np.cross(V[CF[:, 1]] - V[CF[:, 0]], V[CF[:, 2]] - V[CF[:, 0]])
    w_id = np.concatenate([V, -N / np.linalg.norm(N, axis=1)[:, None]])
    phi = basis(V, CF, ref)
    need(np.all(np.isfinite(phi)), "the basis is not finite")
    W_all, P_all = [], []
    for g, (payload, _) in enumerate(groups):
        n = min(G, F - g * G)
        p = Payload(payload)
        prefix = p.take(8)
        index, cmode, rmode, reserved = struct.unpack("<IBBH", prefix)
        need(index == g and reserved == 0 and cmode == (1 if low_rank else 0), "FGRP prefix")
        need(rmode in ((1, 2) if residuals and not level_ordered else (0,)), "residual mode")
        if low_rank:
            mean, B, s = low_rank
            stored = int_block(p, n * B.shape[0])
            cw = running(stored.reshape(n, B.shape[0]), axis=0, what="coefficient weights")
            Z = mean[None] + math.ldexp(1.0, -s) * np.einsum("tk,kac->tac", cw.astype(np.float64), B)
        else:
            stored = int_block(p, n * a * 3)
            Z = running(stored.reshape(n, a, 3), axis=0, what="coefficients").astype(np.float64)
        group_check = zlib.crc32(stored.astype("<i8").tobytes(), zlib.crc32(prefix, model_check))
        R = None
        if rmode:
            R, group_check = residual_block(p, n, rmode, group_check)
        elif fres_residuals:
            R = fres_residuals[g]
        if checked:  # section 9.1, after the integer range
            need(p.unpack("I")[0] == group_check, "group check mismatch")
        p.done()
        with np.errstate(all="ignore"):
            W = w_id[None] + Z * steps[None]
        need(np.all(np.abs(W) <= 1e30), "coefficients beyond 1e30")
        P = np.einsum("ma,tac->tmc", phi, W)
        W_h = W
        if harmonic is not None:  # section 7.2: W_h[t] = W[t] + V s D̄[t] + sum_{k<r} (σ_k H[:, k]) (s τ_k D[k, t])
            sm, comps, sigma_h = harmonic
            frames = slice(g * G, g * G + n)
            with np.errstate(all="ignore"):
                W_h = (W + vertex_functions[None, :, None] * sm[frames][:, None, :]
                       + np.einsum("jk,ktc->tjc", sigma_h, comps[:, frames]))
            need(np.all(np.isfinite(W_h)) and np.all(np.abs(W_h) <= 1e30), "harmonic coefficients beyond 1e30")
        # section 10.2: the harmonic level is the map of W_h (W without harmonic weights); model and full use W
        positions = {"harmonic": P if harmonic is None else np.einsum("ma,tac->tmc", phi, W_h)}
        if detail is not None:
            P = P + detail[g * G:g * G + n]
        positions["model"] = P
        if R is not None:
            if flags & 4:
                R1, R2, R3 = R[..., 0], R[..., 1], R[..., 2]
                P = P + (delta / 2) * np.stack([-R1 + R2 + R3, R1 - R2 + R3, R1 + R2 - R3], axis=-1)
            else:
                P = P + delta * R
        positions["full"] = P
        for v in positions.values():  # every level a decoder may be asked for
            need(np.all(np.isfinite(v)), "positions")
        W_all.append(W_h)  # sections 10, step 3, and 10.2: the coefficients reported are W_h with harmonic weights
        P_all.append(positions)
    assert n_v == nv
    if level not in held:
        raise Truncated(f"a level prefix holds {', '.join(held)}, not {level}")
    return {"frames": np.concatenate([x[level] for x in P_all]), "coefficients": np.concatenate(W_all),
            "basis": phi, "reference": ref, "cage_vertices": V, "cage_faces": CF, "faces": faces,
            "tets": tets, "polygons": polygons, "components": components, "levels": held}


def mesh_pairs(faces, tets):
    """Section 7.2's edges: ``(f0, f1), (f1, f2), (f2, f0)`` of every triangle face and the six pairs of
    every tetrahedron, pairs of equal indices dropped (repeats kept)."""
    for arr, combos in ((faces, ((0, 1), (1, 2), (2, 0))),
                        (tets, tuple((i, j) for i in range(4) for j in range(i + 1, 4)))):
        if arr is None or not len(arr):
            continue
        for i, j in combos:
            for u, v in zip(arr[:, i].tolist(), arr[:, j].tolist()):
                if u != v:
                    yield u, v


def earlier_lists(m: int, faces, tets) -> list[list[int]] | None:
    """Section 7.2's ``E(i)``: the (at most) 8 largest ``j < i`` joined to ``i`` by an edge."""
    pairs = {(max(u, v), min(u, v)) for u, v in mesh_pairs(faces, tets)}
    if not ((faces is not None and len(faces)) or (tets is not None and len(tets))):
        return None
    lists = [[] for _ in range(m)]
    for hi, lo in pairs:
        lists[hi].append(lo)
    return [sorted(x, reverse=True)[:8] for x in lists]


def fit_lists(m: int, faces, tets) -> list[list[int]]:
    """Section 7.2's ``R(i)``: the points ``j < i`` paired with ``i`` and the points ``l < i`` paired with
    such a ``j``, the (at most) 12 largest, in decreasing order."""
    adjacent = [set() for _ in range(m)]
    for u, v in mesh_pairs(faces, tets):
        adjacent[u].add(v)
        adjacent[v].add(u)
    out = []
    for i in range(m):
        ring = {j for j in adjacent[i] if j < i}
        for j in list(ring):
            ring |= {k for k in adjacent[j] if k < i}
        out.append(sorted(ring, reverse=True)[:12])
    return out


def geometric_weights(X: np.ndarray, nbrs: list[int], i: int, g: int) -> list[float] | None:
    """Section 7.2, geometric prediction, steps 1-9: the weights ``c_s`` of point ``i`` (None where the
    point is not geometric), one IEEE double operation at a time in the order the text gives."""
    n = len(nbrs)
    if n < 2:
        return None
    xi = [float(X[i, c]) for c in range(3)]
    d = [[float(X[j, c]) - xi[c] for c in range(3)] for j in nbrs]
    b = []
    for c in range(3):
        acc = d[0][c]
        for s_ in range(1, n):
            acc = acc + d[s_][c]
        b.append(acc / n)
    e = [[d[s_][c] - b[c] for c in range(3)] for s_ in range(n)]
    S = {}
    for a_, b_ in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)):
        acc = e[0][a_] * e[0][b_]
        for s_ in range(1, n):
            acc = acc + e[s_][a_] * e[s_][b_]
        S[a_, b_] = acc
    t = (S[0, 0] + S[1, 1]) + S[2, 2]
    if not (math.isfinite(t) and t > 0):
        return None
    lam = math.ldexp(t, -g)
    M00, M11, M22 = S[0, 0] + lam, S[1, 1] + lam, S[2, 2] + lam
    M01, M02, M12 = S[0, 1], S[0, 2], S[1, 2]
    A00 = M11 * M22 - M12 * M12
    A01 = M02 * M12 - M01 * M22
    A02 = M01 * M12 - M02 * M11
    A11 = M00 * M22 - M02 * M02
    A12 = M01 * M02 - M00 * M12
    A22 = M00 * M11 - M01 * M01
    delta = (M00 * A00 + M01 * A01) + M02 * A02
    if not (math.isfinite(delta) and delta > 0):
        return None
    r0, r1, r2 = -b[0], -b[1], -b[2]
    g0 = ((A00 * r0 + A01 * r1) + A02 * r2) / delta
    g1 = ((A01 * r0 + A11 * r1) + A12 * r2) / delta
    g2 = ((A02 * r0 + A12 * r1) + A22 * r2) / delta
    c = [(1.0 / n) + ((g0 * e[s_][0] + g1 * e[s_][1]) + g2 * e[s_][2]) for s_ in range(n)]
    return c if all(math.isfinite(x) for x in c) else None


def residual_model(payload: bytes, m: int, F: int, a: int, limit: int, faces, tets, X: np.ndarray,
                   minor: int, level_ordered: bool = False):
    """Section 7.2: the modelled detail and the harmonic weights of an ``RBAS`` payload.

    Parameters
    ----------
    payload : bytes
        The ``RBAS`` payload (``L`` bytes).
    m, F, a : int
        Points, frames and basis functions (``a = nv + nf``).
    limit : int
        The group work limit of section 3.
    faces, tets : numpy.ndarray or None
        The file's triangle faces and tetrahedra (section 7.2's edges).
    X : numpy.ndarray
        The decoded reference points (section 4), for the geometric prediction.
    minor : int
        The file's minor version (coding bit 2 needs 5, bit 3 needs 6; section 2).
    level_ordered : bool
        HEAD flags bit 3 (section 9.2), where coding bit 3 is corrupt.

    Returns
    -------
    E : numpy.ndarray
        The modelled detail ``E`` (F, m, 3).
    harmonic : tuple or None
        With coding bit 3, ``(s D̄ (F, 3), s τ_k D[k] of the first r components (r, F, 3), σ_k H (a, r))``,
        the factors of section 7.2's harmonic coefficients
        ``W_h[t, j, c] = W[t, j, c] + V_j s D̄[t, c] + sum_{k < r} (σ_k H[j, k]) (s τ_k D[k, t, c])``;
        else None.
    """
    p = Payload(payload)
    k, space, coding, s = p.unpack("IBBd")
    need(space in (0, 1) and coding & 7 in (0, 1, 2, 3, 5, 7) and not coding & ~15, "RBAS space or coding")
    need(not coding & 4 or minor >= 5, "RBAS coding bit 2 in a file of minor version below 5")
    # section 7.2, harmonic weights (format 1.6): trajectory space only, minor 6, not level-ordered
    need(not coding & 8 or space == 1, "RBAS coding bit 3 (harmonic weights) in shape space")
    need(not coding & 8 or minor >= 6, "RBAS coding bit 3 in a file of minor version below 6")
    need(not coding & 8 or not level_ordered, "RBAS coding bit 3 in a level-ordered file")
    prediction, context, geometric, harmonic = coding & 1, (coding >> 1) & 1, (coding >> 2) & 1, (coding >> 3) & 1
    E = earlier_lists(m, faces, tets)
    need(not prediction or E is not None, "prediction without faces")
    along, across = (m, F) if space == 0 else (F, m)
    need(k <= min(1024, across), "RBAS rank")
    need(math.isfinite(s) and 1e-30 <= s <= 1e30, "RBAS step")
    need(3 * k * along <= 1024 * len(payload) + 4096 and k * across <= 1024 * len(payload) + 4096, "RBAS size")
    need(3 * k * (m + a) <= limit, "RBAS work")
    e = np.frombuffer(p.take(k), np.int8).astype(np.int64)
    need(np.abs(e).max(initial=0) <= 64, "RBAS exponents")
    g = 0
    if geometric:
        (g,) = p.unpack("B")
        need(1 <= g <= 40, "RBAS ridge exponent")
    mean = int_block(p, 3 * along).reshape(along, 3)
    mesh = (lambda i: E[i]) if E is not None else None
    chain = lambda i: [i - 1] if i else []  # noqa: E731
    if context:
        rows = context_block(p, along, 3 * k, mesh if space == 0 else chain)
        basis_ = rows.reshape(along, k, 3).transpose(1, 0, 2)
        w = context_block(p, across, k, chain if space == 0 else mesh)
    else:
        basis_ = int_block(p, 3 * k * along).reshape(k, along, 3)
        w = int_block(p, k * across).reshape(across, k)
    r, sigma, H = 0, None, None
    if harmonic:  # section 7.2: u32 rank r, r i8 exponents, an integer block of a * r values H[j, k]
        (r,) = p.unpack("I")
        need(1 <= r <= k, "RBAS harmonic rank")
        need(a * r <= 1024 * len(payload) + 4096, "RBAS harmonic weights size")
        eh = np.frombuffer(p.take(r), np.int8).astype(np.int64)
        need(np.abs(eh).max(initial=0) <= 64, "RBAS harmonic exponents")
        sigma = np.ldexp(1.0, -eh)
        H = in_range(int_block(p, a * r), "RBAS harmonic weights").reshape(a, r)  # C order: H[j, 0..r-1]
    p.done()
    for arr in (mean, basis_, w):
        need(np.abs(arr).max(initial=0) < 2 ** 52, "beyond 2^52")

    R = fit_lists(m, faces, tets) if geometric else None
    weights_of = [geometric_weights(X, R[i], i, g) for i in range(m)] if geometric else None

    def restore(values: np.ndarray) -> np.ndarray:  # undo the prediction, point by point
        out = values.copy()
        for i in range(out.shape[0]):
            c = weights_of[i] if weights_of is not None else None
            if c is not None:
                for col in range(out.shape[1]):
                    q = c[0] * float(out[R[i][0], col])
                    for s_ in range(1, len(c)):
                        q = q + c[s_] * float(out[R[i][s_], col])
                    need(math.isfinite(q) and abs(q) < 2.0**53, "geometric prediction beyond 2^53")
                    out[i, col] = out[i, col] + int(math.floor(q + 0.5))
                need(np.abs(out[i]).max() < 2 ** 52, "beyond 2^52")
            elif E[i]:
                out[i] = out[i] + np.floor_divide(out[E[i]].sum(axis=0), len(E[i]))
                need(np.abs(out[i]).max() < 2 ** 52, "beyond 2^52")
        return out

    if space == 0:
        w = running(w, axis=0, what="RBAS weights")
        if prediction:
            mean = restore(mean)
            basis_ = restore(basis_.transpose(1, 0, 2).reshape(m, 3 * k)).reshape(m, k, 3).transpose(1, 0, 2)
    else:
        mean, basis_ = running(mean, axis=0, what="RBAS mean"), running(basis_, axis=1, what="RBAS basis")
        if prediction:
            w = restore(w)
    for arr in (mean, basis_, w):
        need(np.abs(arr).max(initial=0) < 2 ** 52, "beyond 2^52")
    with np.errstate(all="ignore"):
        sm = mean.astype(np.float64) * s
        comps = basis_.astype(np.float64) * (s * np.ldexp(1.0, -e))[:, None, None]
    need(np.all(np.isfinite(sm)) and np.all(np.isfinite(comps)), "RBAS not finite")
    if space == 0:
        return np.einsum("tk,kic->tic", w.astype(np.float64), comps) + sm[None], None
    detail = np.einsum("ik,ktc->tic", w.astype(np.float64), comps) + sm[:, None, :]
    if not harmonic:
        return detail, None
    # σ_k H[j, k]: an exact scaling by a power of two (|H| < 2^52, |e'| <= 64)
    return detail, (sm, comps[:r], H.astype(np.float64) * sigma[None, :])

"""The format's conformance suite: ``python -m vhma.bench.conformance --write``.

Writes ``format_spec/conformance/``: positive vectors (``NAME.vhma`` with ``NAME.expected.npz``) that
together use every chunk, method, mode, layout, width and flag the specification defines, negative
vectors (``NAME.vhma`` only) that a decoder must refuse with a given error class, and the manifest
``format_spec/conformance.json`` that lists both (for the positive ones what each exercises, for the
negative ones the error class and the rule broken).

Positive vectors are built chunk by chunk from chosen integers with the :mod:`vhma.format` packers
(forcing widths, layouts and codings the encoder would only choose for some data); their expected
values are computed here from those integers and the formulas of the specification (section 10), not
read back from the decoder, so that the decoder is checked against the text. The basis matrix
``Phi`` is the reference evaluation's. Negative vectors are positive ones with bytes edited, every
CRC recomputed except where the CRC itself is the defect.

The vectors of ``format_spec/vectors/`` (format 1.0 to 1.2) stay as they are; their manifest entries
point at them, with expected connectivity and basis in ``format_spec/conformance/legacy/``.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import vhma
from vhma.basis.harmonic import HarmonicBasis
from vhma.cage.boxes import box_cage
from vhma.cage.cage import Cage
from vhma.format import context as ctx
from vhma.format import integers as _integers
from vhma.format import reference as refmod
from vhma.format import residual_model as _residual_model
from vhma.format import zstd_blocks as _zstd_blocks
from vhma.format.cage_chunk import pack_cage, pack_cage_draco
from vhma.format.coefficients import unpack_qpar
from vhma.format.container import SIGNATURE, read_container
from vhma.format.context import encode_rows
from vhma.format.groups import pack_fgrp_prefix
from vhma.format.head import (
    COEFFICIENTS_DIRECT,
    COEFFICIENTS_LOW_RANK,
    FLAG_BCC_RESIDUALS,
    FLAG_EXTERNAL_REFERENCE,
    FLAG_RESIDUALS,
    KNOWN_FLAGS,
    RESIDUALS_ABSOLUTE,
    RESIDUALS_DELTA,
    RESIDUALS_NONE,
    Header,
)
from vhma.format.layout import CRITICAL_ORDER, lay_out
from vhma.format.reference import (
    METHOD_NAMES,
    RAW,
    Connectivity,
    encode_connectivity,
    pack_external,
    pack_raw,
    pack_refs,
)
from vhma.format.residual_model import ResidualModel
from vhma.format.residuals import MAX_PREDICTORS, bcc_points, earlier_neighbours
from vhma.format.zstd_blocks import WIDTHS, compress, zigzag

__all__ = ["SUITE_DIR", "MANIFEST", "LEGACY_DIR", "write_suite", "features", "defined_features", "int_block",
           "load_expected", "sections_of", "spec_table"]

ROOT = Path(__file__).resolve().parent.parent / "format_spec"
SUITE_DIR = ROOT / "conformance"
LEGACY_DIR = SUITE_DIR / "legacy"
MANIFEST = ROOT / "conformance.json"
#: decoding tolerances the suite states (specification section 12)
#: the format version the suite's vectors declare
SUITE_VERSION = (1, 2)
TOLERANCES = {"coefficients": 1e-12, "basis": 1e-10, "frames": 1e-9}
_LEVEL = 19


# ---- integer blocks with a forced width and layout ------------------------------------------------

def int_block(values, width: int | None = None, layout: int = 0) -> bytes:
    """An integer block (section 2.2) of ``values`` with the given width (default: the smallest) and
    layout; width 0 when every value is zero."""
    flat = np.ascontiguousarray(values, dtype=np.int64).reshape(-1)
    count = flat.size
    if count == 0 or not flat.any():
        return struct.pack("<BBI", 0, 0, count)
    u = zigzag(flat)
    smallest = next(w for w in WIDTHS[1:] if int(u.max()) < (1 << (8 * w)))
    width = smallest if width is None else width
    if width < smallest:
        raise ValueError(f"values need {smallest} bytes, not {width}")
    if layout == 2:
        data = encode_rows(flat[:, None], None, _LEVEL)
    else:
        raw = u.astype(f"<u{width}")
        payload = raw.view(np.uint8).reshape(count, width).T.tobytes() if layout == 1 else raw.tobytes()
        data = compress(payload, _LEVEL)
    return struct.pack("<BBII", width, layout, count, len(data)) + data


# ---- positive vectors -----------------------------------------------------------------------------

@dataclass
class _Vector:
    """One positive vector: its chunks and the values a decoder must produce."""

    name: str
    data: bytes
    expected: dict
    #: features it was built to exercise (the suite checks that it does)
    exercises: list[str]
    reference_supplied: bool = False


@dataclass
class _Scene:
    """A reference, a cage and the per-file constants every builder shares."""

    reference: np.ndarray
    cage: Cage
    phi: np.ndarray = field(init=False)
    w_id: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.phi = HarmonicBasis(self.cage, backend="numpy").values(self.reference)
        V, Fc = self.cage.vertices, self.cage.faces
        p1, p2, p3 = V[Fc[:, 0]], V[Fc[:, 1]], V[Fc[:, 2]]
        n = np.cross(p2 - p1, p3 - p1)
        n /= np.linalg.norm(n, axis=1)[:, None]
        self.w_id = np.concatenate([V, -n])  # section 10.2

    @property
    def a(self) -> int:
        return self.cage.n_functions


def _points_inside(rng, m: int, half: float = 0.55) -> np.ndarray:
    return rng.uniform(-half, half, (m, 3))


def _box() -> Cage:
    return box_cage([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], 1)


@dataclass
class _Plan:
    """What one file holds; :func:`_build` turns it into bytes and expected values."""

    scene: _Scene
    n_frames: int
    per_group: int
    coefficient_step: float
    exponents: np.ndarray
    #: mode 0: k (F, a, 3) step-unit integers; mode 1: weights c (F, r)
    coefficient_ints: np.ndarray
    low_rank: tuple[np.ndarray, np.ndarray, int] | None = None  # (mean (a,3), basis (r,a,3), s)
    residual_ints: np.ndarray | None = None  # R (F, m, 3)
    residual_modes: list[int] | None = None  # per group: 1 absolute, 2 delta
    residual_step: float = 0.0
    bcc: bool = False
    detail: ResidualModel | None = None
    conn: Connectivity | None = None
    refs: bytes | None = None
    cage_payload: bytes | None = None
    qpar_block: bool = False
    external: bool = False
    ancillary: list[tuple[str, bytes]] = field(default_factory=list)
    trailing_ancillary: list[tuple[str, bytes]] = field(default_factory=list)
    #: (width, layout) per block kind: "coefficients", "residuals", "cbas", "qpar"
    blocks: dict = field(default_factory=dict)


def _blk(plan: _Plan, kind: str, values) -> bytes:
    width, layout = plan.blocks.get(kind, (None, 0))
    return int_block(values, width, layout)


def _detail_positions(detail: ResidualModel, F: int) -> np.ndarray:
    """Section 7.2's formula for the modelled detail, from the model's integers."""
    s = detail.step
    tau = np.array([math.ldexp(1.0, -int(e)) for e in detail.weight_exponents])
    comps = detail.basis.astype(np.float64) * (s * tau)[:, None, None]
    if detail.space == 0:
        out = np.einsum("tk,kic->tic", detail.weights.astype(np.float64), comps)
        return out + detail.mean.astype(np.float64)[None] * s
    out = np.einsum("ik,ktc->tic", detail.weights.astype(np.float64), comps)
    return out + (detail.mean.astype(np.float64) * s)[:, None, :]


def _build(plan: _Plan) -> tuple[bytes, dict]:
    sc = plan.scene
    F, G, a = plan.n_frames, plan.per_group, sc.a
    m = sc.reference.shape[0]
    n_groups = -(-F // G)
    steps = plan.coefficient_step * np.ldexp(1.0, -plan.exponents.astype(np.int64))[:, None]
    # coefficients (section 10.3): running sums along time within each group
    if plan.low_rank is None:
        W = sc.w_id[None] + plan.coefficient_ints * steps[None]
    else:
        mean, basis, s = plan.low_rank
        tau = math.ldexp(1.0, -s)
        c = plan.coefficient_ints.astype(np.float64) * tau
        Z = mean[None].astype(np.float64) + np.einsum("tk,kac->tac", c, basis.astype(np.float64))
        W = sc.w_id[None] + Z * steps[None]
    frames = np.einsum("ma,tac->tmc", sc.phi, W)
    if plan.detail is not None:
        frames = frames + _detail_positions(plan.detail, F)
    if plan.residual_ints is not None:
        R = plan.residual_ints
        frames = frames + (bcc_points(R, plan.residual_step) if plan.bcc else R * plan.residual_step)
    groups = []
    for g in range(n_groups):
        f0, f1 = g * G, min(F, (g + 1) * G)
        mode = 0 if plan.residual_ints is None else plan.residual_modes[g]
        ints = plan.coefficient_ints[f0:f1]
        body = pack_fgrp_prefix(g, mode, 1 if plan.low_rank is not None else 0)
        body += _blk(plan, "coefficients", np.diff(ints, axis=0, prepend=0))
        if mode:
            R = plan.residual_ints[f0:f1]
            body += _blk(plan, "residuals", R if mode == 1 else np.diff(R, axis=0, prepend=0))
        groups.append(body)
    diag = float(np.linalg.norm(frames.max((0, 1)) - frames.min((0, 1))))
    flags = 0
    if plan.residual_ints is not None:
        flags |= FLAG_RESIDUALS | (FLAG_BCC_RESIDUALS if plan.bcc else 0)
    if plan.external:
        flags |= FLAG_EXTERNAL_REFERENCE
    radius = (math.sqrt(5.0) / 4.0 if plan.bcc else math.sqrt(3.0) / 2.0) * plan.residual_step
    head = Header(F, m, G, n_groups, sc.cage.n_vertices, sc.cage.n_faces, 25.0,
                  1.001 * radius if flags & FLAG_RESIDUALS else 0.0, plan.residual_step,
                  plan.coefficient_step, diag, flags)
    refs = plan.refs if plan.refs is not None else pack_refs(RAW, m, pack_raw(sc.reference))
    cage = plan.cage_payload if plan.cage_payload is not None else pack_cage(sc.cage.vertices, sc.cage.faces)
    e = plan.exponents.astype(np.int64)
    qpar = _blk(plan, "qpar", np.diff(e, prepend=0)) if plan.qpar_block else e.astype(np.int8).tobytes()
    assert (len(qpar) == a) != plan.qpar_block
    cbas = None
    if plan.low_rank is not None:
        mean, basis, s = plan.low_rank
        cbas = struct.pack("<Ii", basis.shape[0], s) + _blk(plan, "cbas", mean) + _blk(plan, "cbas", basis)
    critical = {"HEAD": head.pack(), "REFS": refs, "CAGE": cage, "QPAR": qpar, "CBAS": cbas,
                "CONN": encode_connectivity(plan.conn) if plan.conn is not None else None,
                "RBAS": None}
    if plan.detail is not None:
        faces = plan.conn.faces if plan.conn is not None else None
        tets = plan.conn.tets if plan.conn is not None else None
        critical["RBAS"] = plan.detail.pack(_LEVEL, earlier_neighbours(m, faces, tets))
    data, _ = lay_out(critical, plan.ancillary, groups, G, F)
    data = data[:8] + struct.pack("<HH", *SUITE_VERSION) + data[12:]  # a 1.2 file whatever this decoder's
    if plan.trailing_ancillary:  # after the last FGRP: no GIDX offset moves
        data = _insert_before_iend(data, plan.trailing_ancillary)
    expected = {"frames": frames, "coefficients": W, "basis": sc.phi, "basis_points": np.arange(m),
                "reference": sc.reference,
                "cage_vertices": np.asarray(sc.cage.vertices), "cage_faces": np.asarray(sc.cage.faces)}
    conn = plan.conn or Connectivity()
    if conn.faces is not None:
        expected["faces"] = conn.faces
    if conn.tets is not None:
        expected["tets"] = conn.tets
    if conn.polygons is not None:
        expected["polygon_indices"], expected["polygon_offsets"] = conn.polygons
    if conn.components is not None:
        expected["components"] = conn.components
    return data, expected


def _chunk(kind: str, payload: bytes, crc: int | None = None) -> bytes:
    raw = kind.encode("ascii")
    if crc is None:
        crc = zlib.crc32(payload, zlib.crc32(raw)) & 0xFFFFFFFF
    return raw + struct.pack("<I", len(payload)) + payload + struct.pack("<I", crc)


def _insert_before_iend(data: bytes, chunks: list[tuple[str, bytes]]) -> bytes:
    iend = _chunk("IEND", b"")
    assert data.endswith(iend)
    return data[: -len(iend)] + b"".join(_chunk(k, p) for k, p in chunks) + iend


def _rng(seed: int):
    return np.random.default_rng(seed)


def _coefficient_ints(rng, F: int, a: int, spread: int) -> np.ndarray:
    """Smooth step-unit integers (F, a, 3) whose deltas along time are small."""
    start = rng.integers(-spread, spread + 1, (1, a, 3))
    return start + np.cumsum(rng.integers(-3, 4, (F, a, 3)), axis=0)


def _exponents(rng, a: int) -> np.ndarray:
    return rng.integers(-2, 4, a)


def _random_faces(rng, m: int, k: int) -> np.ndarray:
    out = []
    while len(out) < k:
        f = rng.choice(m, 3, replace=False)
        out.append(f)
    return np.array(out, dtype=np.int64)


def _tets(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import Delaunay

    return np.asarray(Delaunay(points).simplices, dtype=np.int64)


def _positive() -> Iterator[_Vector]:
    box = _box()

    # 1. integer blocks of widths 4 and 8 (layouts 0 and 1), the cube lattice, residual modes 1 and 2
    rng = _rng(1)
    sc = _Scene(_points_inside(rng, 30), box)
    F = 5
    k = rng.integers(-3_000_000, 3_000_001, (1, sc.a, 3)) + np.cumsum(rng.integers(-9, 10, (F, sc.a, 3)), 0)
    R = rng.integers(-3_000_000_000, 3_000_000_001, (F, 30, 3))
    plan = _Plan(sc, F, 3, 1e-8, _exponents(rng, sc.a), k, residual_ints=R, residual_modes=[1, 2],
                 residual_step=1e-12, blocks={"coefficients": (4, 1), "residuals": (8, 1)},
                 conn=Connectivity(faces=_random_faces(rng, 30, 12)))
    data, exp = _build(plan)
    yield _Vector("widths-4-8", data, exp,
                  ["int-width:4", "int-width:8", "int-layout:1", "lattice:cube", "residual-mode:1",
                   "residual-mode:2", "conn-tag:1"])
    plan.blocks = {"coefficients": (8, 0), "residuals": (8, 0)}
    data, exp = _build(plan)
    yield _Vector("widths-8-plain", data, exp, ["int-width:8", "int-layout:0"])

    # 2. range-coded integer blocks (layout 2) for coefficients and residuals, the BCC lattice
    rng = _rng(2)
    sc = _Scene(_points_inside(rng, 60), box)
    F = 6
    k = _coefficient_ints(rng, F, sc.a, 200)
    R = rng.integers(-2, 3, (F, 60, 3)) * (rng.random((F, 60, 3)) < 0.2)
    plan = _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), k, residual_ints=R, residual_modes=[2, 1],
                 residual_step=2e-3, bcc=True, blocks={"coefficients": (2, 2), "residuals": (1, 2)})
    data, exp = _build(plan)
    yield _Vector("layout-2", data, exp, ["int-layout:2", "int-width:1", "int-width:2", "lattice:bcc",
                                          "residual-mode:1", "residual-mode:2", "context:none"])

    # 3. QPAR as an integer block, the low-rank coefficient model with range-coded CBAS blocks
    rng = _rng(3)
    sc = _Scene(_points_inside(rng, 40), box)
    F, r = 7, 2
    mean = rng.integers(-50, 51, (sc.a, 3))
    basis = rng.integers(-300, 301, (r, sc.a, 3))
    c = np.cumsum(rng.integers(-20, 21, (F, r)), axis=0)
    plan = _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), c, low_rank=(mean, basis, 6), qpar_block=True,
                 blocks={"cbas": (2, 2), "qpar": (1, 0)})
    data, exp = _build(plan)
    yield _Vector("qpar-block-low-rank", data, exp, ["qpar:block", "chunk:CBAS", "coefficient-mode:1",
                                                     "residual-mode:0", "int-layout:2"])

    # 4. a float64 cage, polygons, components, an unknown ancillary chunk (before GIDX and after the
    #    last group), meta and prov
    rng = _rng(4)
    verts = np.asarray(box.vertices) * (1.0 + 1e-9 * rng.standard_normal(box.vertices.shape))
    cage = Cage(verts, box.faces)
    sc = _Scene(_points_inside(rng, 24), cage)
    F = 4
    sizes = np.array([3, 4, 5, 3, 6])
    idx = rng.integers(0, 24, sizes.sum())
    polygons = (idx, np.concatenate([[0], np.cumsum(sizes)]))
    components = np.array([0, 10, 10, 24])  # an empty component in the middle
    meta = json.dumps({"encoder": "vhma conformance", "metadata": {"case": "cage-f64"}}).encode()
    prov = json.dumps({"source_sha256": "0" * 64}).encode()
    plan = _Plan(sc, F, 2, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 10),
                 residual_ints=rng.integers(-1, 2, (F, 24, 3)), residual_modes=[1, 1], residual_step=1e-3,
                 bcc=True, conn=Connectivity(polygons=polygons, components=components),
                 ancillary=[("meta", meta), ("prov", prov), ("xtRa", b"\x00\xffany bytes")],
                 trailing_ancillary=[("zzzz", b"after the last group")])
    data, exp = _build(plan)
    yield _Vector("cage-f64-polygons", data, exp,
                  ["cage-width:8", "conn-tag:3", "conn-tag:4", "conn-tag:5", "ancillary:meta",
                   "ancillary:prov", "ancillary:unknown"])

    # 5. the cage as a Draco mesh (vertex width 0)
    import DracoPy

    rng = _rng(5)
    V0 = np.asarray(box.vertices) * np.array([1.0, 0.9, 1.1])
    bits = bytes(DracoPy.encode(V0, np.asarray(box.faces), quantization_bits=14, compression_level=7))
    dec = DracoPy.decode(bits)
    dcage = Cage(np.asarray(dec.points, dtype=np.float64).reshape(-1, 3),
                 np.asarray(dec.faces, dtype=np.int64).reshape(-1, 3))
    assert np.array_equal(dcage.faces, np.asarray(dec.faces).reshape(-1, 3))  # outward as stored
    sc = _Scene(_points_inside(rng, 30, 0.5), dcage)
    F = 3
    plan = _Plan(sc, F, 3, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 10),
                 cage_payload=pack_cage_draco(dcage.n_vertices, dcage.n_faces, bits))
    data, exp = _build(plan)
    yield _Vector("cage-draco", data, exp, ["cage-width:0"])

    # 6. an external reference (REFS method 3, flags bit 1); the reference is in the expected file
    rng = _rng(6)
    sc = _Scene(_points_inside(rng, 20), box)
    F = 3
    plan = _Plan(sc, F, 2, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 10),
                 refs=pack_external(sc.reference), external=True,
                 residual_ints=rng.integers(-1, 2, (F, 20, 3)), residual_modes=[2, 1], residual_step=1e-3)
    data, exp = _build(plan)
    yield _Vector("refs-external", data, exp, ["refs-method:3", "flag:1"], reference_supplied=True)

    # 7. the residual model: every space and coding, with faces, tetrahedra (neighbour cap) or no mesh
    for space in (0, 1):
        for coding in (0, 1, 2, 3):
            yield _rbas_vector(space, coding, box)


def _rbas_vector(space: int, coding: int, box: Cage) -> _Vector:
    rng = _rng(10 + 4 * space + coding)
    prediction, context = coding & 1, coding >> 1
    # space 0 coding 2: context rows without neighbours (no mesh in the file)
    mesh = {(0, 0): None, (0, 1): "tets", (0, 2): None, (0, 3): "tets",
            (1, 0): None, (1, 1): "faces", (1, 2): "tets", (1, 3): "faces"}[(space, coding)]
    m, F, rank = 48, 10, 2
    pts = _points_inside(rng, m)
    conn = None
    if mesh == "tets":
        conn = Connectivity(tets=_tets(pts))
    elif mesh == "faces":
        conn = Connectivity(faces=_random_faces(rng, m, 60))
    sc = _Scene(pts, box)
    along, across = (m, F) if space == 0 else (F, m)
    smooth = np.cumsum(rng.integers(-30, 31, (rank, along, 3)), axis=1)
    mean = np.cumsum(rng.integers(-30, 31, (along, 3)), axis=0)
    weights = np.cumsum(rng.integers(-40, 41, (across, rank)), axis=0)
    detail = ResidualModel(1e-4, rng.integers(-3, 6, rank), mean, smooth, weights, space, prediction, context)
    plan = _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 5), detail=detail,
                 conn=conn, residual_ints=rng.integers(-1, 2, (F, m, 3)), residual_modes=[1, 2, 2],
                 residual_step=1e-3, bcc=True)
    data, exp = _build(plan)
    exercises = ["chunk:RBAS", f"rbas-space:{space}", f"rbas-coding:{coding}"]
    if mesh == "tets":
        exercises += ["conn-tag:2"]
        if prediction:
            exercises += ["neighbour-cap"]
    elif mesh == "faces":
        exercises += ["conn-tag:1"]
    if context:
        exercises += ["context:chain", "context:mesh" if mesh else "context:none"]
    return _Vector(f"rbas-space{space}-coding{coding}", data, exp, exercises)


# ---- negative vectors -----------------------------------------------------------------------------

def _split(data: bytes) -> list[list]:
    """``[type, payload]`` of every chunk, ``IEND`` included (no checks)."""
    pos, out = 16, []
    while pos < len(data):
        kind = data[pos:pos + 4].decode("ascii")
        (length,) = struct.unpack_from("<I", data, pos + 4)
        out.append([kind, data[pos + 8:pos + 8 + length]])
        pos += 12 + length
    return out


def _join(chunks: list[list], version: tuple[int, int] = SUITE_VERSION, gidx: bool = True) -> bytes:
    """A file of ``chunks`` with every CRC computed and (``gidx``) GIDX pointing at its FGRP chunks."""
    head = SIGNATURE + struct.pack("<HHI", *version, 0)
    if gidx and any(c[0] == "GIDX" for c in chunks):
        pos = len(head)
        offsets = []
        for kind, payload in chunks:
            if kind == "FGRP":
                offsets.append((pos, len(payload)))
            pos += 12 + len(payload)
        g = next(c for c in chunks if c[0] == "GIDX")
        entries = bytearray(g[1])
        for i, (off, length) in enumerate(offsets[: len(entries) // 20]):
            struct.pack_into("<QI", entries, 20 * i + 8, off, length)
        g[1] = bytes(entries)
    return head + b"".join(_chunk(k, p) for k, p in chunks)


def _payload(chunks, kind: str, nth: int = 0) -> list:
    return [c for c in chunks if c[0] == kind][nth]


def _edit_head(base: bytes, offset: int, fmt: str, value) -> bytes:
    ch = _split(base)
    head = bytearray(_payload(ch, "HEAD")[1])
    struct.pack_into("<" + fmt, head, offset, value)
    _payload(ch, "HEAD")[1] = bytes(head)
    return _join(ch)


def _negative(bases: dict[str, bytes], root: Path = ROOT) -> Iterator[tuple[str, bytes, str, str, list[str], str]]:
    """``(name, bytes, error class, message fragment, sections, what)`` of every negative vector."""
    base = bases["widths-4-8"]
    yield ("truncated-inside-chunk", base[: len(base) // 2], "TruncatedError", "truncated", ["2.1"],
           "the file ends inside a chunk")
    yield ("truncated-before-iend", base[:-12], "TruncatedError", "no IEND", ["2.1"],
           "the file ends after the last group, without IEND")
    yield ("truncated-header", base[:12], "TruncatedError", "header", ["2"], "12 bytes: inside the file header")
    bad = bytearray(base)
    bad[16 + 8 + 5] ^= 0x01  # a byte of the HEAD payload, CRC left as it was
    yield ("bad-crc", bytes(bad), "CorruptDataError", "CRC", ["2.1"], "one HEAD payload bit flipped")
    yield ("bad-signature-crlf", base[:6] + b"\r" + base[6:], "CorruptDataError", "signature", ["2"],
           "the signature's LF converted to CR LF (text-mode transfer)")
    yield ("newer-major", _join(_split(base), (2, 0)), "UnsupportedVersionError", "newer", ["2"],
           "major version 2")
    yield ("major-zero", _join(_split(base), (0, 9)), "UnsupportedVersionError", "not a released", ["2"],
           "major version 0")
    yield ("unknown-refs-method", _refs_method(base, 9), "CorruptDataError", "unknown reference coding",
           ["2", "4"], "REFS method 9 (a value no minor version defines)")
    yield ("trailing-data", base + b"\0", "CorruptDataError", "trailing", ["2.1"], "one byte after IEND")
    c2 = _split(base)
    c2[-1][1] = b"x"
    yield ("iend-not-empty", _join(c2), "CorruptDataError", "IEND", ["2.1"], "IEND with a payload")
    c2 = _split(base)
    i = [c[0] for c in c2].index("CAGE")
    c2[i - 1], c2[i] = c2[i], c2[i - 1]
    yield ("bad-order", _join(c2), "CorruptDataError", "out of order", ["2.1"], "CAGE before CONN")
    c2 = _split(base)
    c2.insert(3, ["ZZZZ", b""])
    yield ("unknown-critical", _join(c2), "CorruptDataError", "unknown critical", ["2.1"],
           "an unknown critical chunk ZZZZ")
    c2 = _split(bases["cage-f64-polygons"])
    c2.insert(1, ["meta", b"{}"])
    yield ("repeated-ancillary", _join(c2), "CorruptDataError", "repeated", ["2.1"], "meta twice")
    c2 = _split(base)
    c2 = [c for c in c2 if c[0] != "QPAR"]
    yield ("missing-required", _join(c2), "CorruptDataError", "missing", ["2.1"], "no QPAR chunk")
    # lying counts and lengths
    c2 = _split(base)
    g = _payload(c2, "FGRP")
    g[1] = g[1][:8 + 2] + struct.pack("<I", struct.unpack_from("<I", g[1], 10)[0] + 1) + g[1][14:]
    yield ("lying-block-count", _join(c2), "CorruptDataError", "values, expected", ["2.2", "9"],
           "the first group's coefficient block declares one value more")
    c2 = _split(base)
    g = _payload(c2, "FGRP")
    (zlen,) = struct.unpack_from("<I", g[1], 14)
    g[1] = g[1][:14] + struct.pack("<I", zlen + 100_000) + g[1][18:]
    yield ("lying-block-length", _join(c2), "CorruptDataError", "overruns", ["2.2", "11"],
           "a block length beyond its chunk")
    lying = bytearray(base)
    struct.pack_into("<I", lying, 16 + 4, 1 << 30)  # HEAD's length field
    yield ("lying-chunk-length", bytes(lying), "TruncatedError", "truncated", ["2.1"],
           "HEAD declares 2^30 payload bytes")
    yield ("lying-point-count", _edit_head(base, 4, "I", 31), "CorruptDataError", "points", ["3", "4"],
           "HEAD declares 31 points, REFS holds 30")
    yield ("lying-group-count", _edit_head(base, 12, "I", 3), "CorruptDataError", "groups", ["3"],
           "n_groups is not ceil(F / G)")
    c2 = _split(base)
    gi = _payload(c2, "GIDX")
    gi[1] = gi[1][:8] + struct.pack("<Q", 17) + gi[1][16:]
    yield ("gidx-offset", _join(c2, gidx=False), "CorruptDataError", "GIDX", ["8"],
           "GIDX entry 0 points elsewhere")
    c2 = _split(base)
    zf = compress(np.zeros(10, np.uint8).tobytes())
    _payload(c2, "REFS")[1] = struct.pack("<BI", 0, 30) + struct.pack("<I", len(zf)) + zf
    yield ("zstd-content-size", _join(c2), "CorruptDataError", "declares", ["1", "4"],
           "a zstd frame declaring 10 bytes where 720 are expected")
    yield ("oversized-work", _edit_head(base, 4, "I", 1 << 26), "CorruptDataError", "more work", ["3"],
           "2^26 points for a file of a few kilobytes (basis work limit)")
    big = base
    for offset, value in ((0, 1 << 24), (4, 1 << 16), (8, 4096), (12, 4096)):
        big = _edit_head(big, offset, "I", value)
    yield ("oversized-group", big, "CorruptDataError", "frame group", ["3"],
           "2^24 frames of 2^16 points in groups of 4096 (group work limit)")
    # inconsistent steps and flags
    yield ("inconsistent-step", _edit_head(base, 40, "d", 0.0), "CorruptDataError", "inconsistent",
           ["3"], "residual flag set with residual step 0")
    yield ("step-without-residuals", _edit_head(bases["qpar-block-low-rank"], 40, "d", 1e-3),
           "CorruptDataError", "inconsistent", ["3"], "a residual step in a file without residuals")
    yield ("unknown-flag", _edit_head(base, 64, "I", 1 | 8), "CorruptDataError", "flag", ["3"], "flags bit 3")
    yield ("residual-mode-without-flag", _fgrp_byte(bases["qpar-block-low-rank"], 5, 1), "CorruptDataError",
           "residual mode", ["9"], "residual mode 1 in a file without residuals")
    yield ("coefficient-mode-without-cbas", _fgrp_byte(base, 4, 1), "CorruptDataError", "coefficient mode",
           ["9"], "coefficient mode 1 without CBAS")
    # overflow and ranges
    yield ("overflow-coefficients", _overflow(bases["widths-4-8"]), "CorruptDataError", "coefficients beyond",
           ["9", "10"], "coefficient step 1e20 and integers of 2^51: coefficients beyond 1e30")
    yield ("overflow-residual-model", _rbas_mean(bases["rbas-space0-coding0"]), "CorruptDataError",
           "beyond 2^52", ["7.2"], "an RBAS mean value of 2^52")
    yield ("qpar-exponent-range", _qpar_exponent(base, 101), "CorruptDataError", "exponent", ["7"],
           "a raw QPAR exponent of 101")
    yield ("qpar-block-exponent-range", _qpar_block(bases["qpar-block-low-rank"], 101), "CorruptDataError",
           "exponent", ["7"], "a QPAR block whose exponents reach 101")
    # context blocks
    yield ("context-table-layout-2", _table_layout_2(bases["rbas-space1-coding2"]), "CorruptDataError",
           "invalid layout", ["2.3"], "a context block whose count table is range-coded")
    yield ("context-extra-word", _context_edit(bases["layout-2"], "word"), "CorruptDataError",
           "does not end", ["2.4"], "a range-coded block with two words more than it uses")
    yield ("context-extra-bits", _context_edit(bases["layout-2"], "bits"), "CorruptDataError", "left over",
           ["2.3"], "raw bits not all used")
    yield ("layout-2-too-wide", _layout2_width(bases["layout-2"]), "CorruptDataError", "wider", ["2.2"],
           "a range-coded block whose values do not fit its declared width")
    # geometry
    yield ("cage-inward", _cage_faces(base, lambda f: f[:, ::-1]), "CorruptDataError", "CAGE", ["6"],
           "every cage face reversed (inward)")
    yield ("cage-open", _cage_drop_face(base), "CorruptDataError", "CAGE", ["6"],
           "a cage face replaced by a copy of another (an open, non-manifold cage)")
    yield ("cage-degenerate", _cage_flat(base), "CorruptDataError", "degenerate", ["6"],
           "a cage vertex moved onto the line of two others (a zero-area face)")
    yield ("basis-not-finite", _reference_on_cage(base), "CorruptDataError", "not finite", ["10.1"],
           "a reference point on a cage vertex")
    yield ("conn-index-range", _conn_faces(base, 30), "CorruptDataError", "outside", ["5"],
           "a face index equal to the point count")
    c2 = _split(base)
    c2.insert(0, ["meta", b"{}"])
    yield ("ancillary-before-head", _join(c2), "CorruptDataError", "before HEAD", ["2.1"],
           "a meta chunk before HEAD")
    c2 = _split(bases["rbas-space0-coding1"])
    yield ("rbas-prediction-without-mesh", _join([c for c in c2 if c[0] != "CONN"]), "CorruptDataError",
           "without faces", ["7.2"], "the prediction bit in a file without faces or tetrahedra")
    # Draco headers (section 4.1): a sequential mesh of 162 points (REFS method 1), an edgebreaker cage
    mesh = (root / "vectors" / "sphere-draco-mesh.vhma").read_bytes()
    yield ("draco-flags", _draco_byte(mesh, "REFS", 9, 1), "CorruptDataError", "flags", ["4.1"],
           "Draco header flags 1 (metadata)")
    yield ("draco-geometry", _draco_byte(mesh, "REFS", 7, 0), "CorruptDataError", "does not match", ["4", "4.1"],
           "a point cloud where REFS method 1 needs a triangular mesh")
    yield ("draco-point-count", _draco_byte(mesh, "REFS", 13, 0xA3), "CorruptDataError", "declares 163 points",
           ["4.1"], "a sequential Draco mesh header declaring 163 points where HEAD declares 162")
    yield ("cage-draco-sequential", _draco_byte(bases["cage-draco"], "CAGE", 8, 0), "CorruptDataError",
           "does not match", ["4.1", "6"], "a cage Draco mesh whose header says sequential, not edgebreaker")


def _draco_byte(base: bytes, kind: str, offset: int, value: int) -> bytes:
    """Byte ``offset`` of the Draco bitstream in ``REFS`` or ``CAGE`` set to ``value``."""
    ch = _split(base)
    p = _payload(ch, kind)
    start = 9 if kind == "REFS" else 13
    body = bytearray(p[1])
    body[start + offset] = value
    p[1] = bytes(body)
    return _join(ch)


def _refs_method(base: bytes, method: int) -> bytes:
    ch = _split(base)
    p = _payload(ch, "REFS")
    p[1] = bytes([method]) + p[1][1:]
    return _join(ch)


def _fgrp_byte(base: bytes, offset: int, value: int) -> bytes:
    ch = _split(base)
    g = _payload(ch, "FGRP")
    g[1] = g[1][:offset] + bytes([value]) + g[1][offset + 1:]
    return _join(ch)


def _overflow(base: bytes) -> bytes:
    ch = _split(_edit_head(base, 48, "d", 1e20))  # coefficient step 1e20
    head = Header.unpack(_payload(ch, "HEAD")[1])
    a = head.n_functions
    g = _payload(ch, "FGRP")
    n = head.frames_per_group
    rest = g[1][8:]
    width, layout, count, zlen = struct.unpack_from("<BBII", rest)
    values = np.full(n * a * 3, 1 << 51, dtype=np.int64)
    values[3:] = 0
    g[1] = g[1][:8] + int_block(values, 8, 0) + rest[10 + zlen:]
    return _join(ch)


def _rbas_mean(base: bytes) -> bytes:
    ch = _split(base)
    p = _payload(ch, "RBAS")
    rank = struct.unpack_from("<I", p[1])[0]
    start = 14 + rank
    width, layout, count, zlen = struct.unpack_from("<BBII", p[1], start)
    values = np.zeros(count, dtype=np.int64)
    values[0] = 1 << 52
    p[1] = p[1][:start] + int_block(values, 8, 0) + p[1][start + 10 + zlen:]
    return _join(ch)


def _qpar_exponent(base: bytes, value: int) -> bytes:
    ch = _split(base)
    p = _payload(ch, "QPAR")
    p[1] = bytes([value]) + p[1][1:]
    return _join(ch)


def _qpar_block(base: bytes, value: int) -> bytes:
    ch = _split(base)
    head = Header.unpack(_payload(ch, "HEAD")[1])
    e = unpack_qpar(_payload(ch, "QPAR")[1], head)
    e[-1] = value
    _payload(ch, "QPAR")[1] = int_block(np.diff(e, prepend=0), None, 0)
    return _join(ch)


def _context_offsets(block: bytes, c: int) -> tuple[int, int, int]:
    """``(table start, words field, bits field)`` offsets inside a context block of ``c`` columns."""
    table = 2 + 2 * c
    width, layout, count = struct.unpack_from("<BBI", block, table)
    tlen = 6 if width == 0 else 10 + struct.unpack_from("<I", block, table + 6)[0]
    words_at = table + tlen
    (n_words,) = struct.unpack_from("<I", block, words_at)
    return table, words_at, words_at + 4 + 4 * n_words


def _table_layout_2(base: bytes) -> bytes:
    """The first context block of RBAS (after its mean) with its count table range-coded."""
    ch = _split(base)
    p = _payload(ch, "RBAS")
    payload = p[1]
    rank = struct.unpack_from("<I", payload)[0]
    start = 14 + rank
    width, layout, count = struct.unpack_from("<BBI", payload, start)
    start += 6 if width == 0 else 10 + struct.unpack_from("<I", payload, start + 6)[0]
    block = payload[start:]
    c = 3 * rank
    table, words_at, _ = _context_offsets(block, c)
    values, _ = _zstd_blocks.decode_plain_ints(block[table:], 32 * block[0], "table")
    recoded = int_block(values, None, 2)
    p[1] = payload[:start] + block[:table] + recoded + block[words_at:]
    return _join(ch)


def _context_edit(base: bytes, what: str) -> bytes:
    """The first group's range-coded coefficient block with two words or one raw bit more."""
    ch = _split(base)
    g = _payload(ch, "FGRP")
    body = g[1]
    width, layout, count, zlen = struct.unpack_from("<BBII", body, 8)
    assert layout == 2
    block = body[18:18 + zlen]
    _, words_at, bits_at = _context_offsets(block, 1)
    if what == "word":
        (n,) = struct.unpack_from("<I", block, words_at)
        block = (block[:words_at] + struct.pack("<I", n + 2) + block[words_at + 4:bits_at] + b"\xef\xbe\xad\xde" * 2
                 + block[bits_at:])
    else:
        (nbits,) = struct.unpack_from("<I", block, bits_at)
        nbytes = -(-nbits // 8)
        extra = b"" if (nbits + 1 + 7) // 8 == nbytes else b"\0"
        block = block[:bits_at] + struct.pack("<I", nbits + 1) + block[bits_at + 4:] + extra
    g[1] = body[:8] + struct.pack("<BBII", width, layout, count, len(block)) + block + body[18 + zlen:]
    return _join(ch)


def _layout2_width(base: bytes) -> bytes:
    ch = _split(base)
    g = _payload(ch, "FGRP")
    body = bytearray(g[1])
    assert body[9] == 2 and body[8] == 2
    body[8] = 1  # the values need 2 bytes after zigzag
    g[1] = bytes(body)
    return _join(ch)


def _cage_arrays(payload: bytes) -> tuple[np.ndarray, np.ndarray, int]:
    nv, nf, width = struct.unpack_from("<IIB", payload)
    (vlen,) = struct.unpack_from("<I", payload, 9)
    raw = zstd_decompress(payload[13:13 + vlen], 3 * width * nv)
    verts = np.frombuffer(raw, dtype="<f4" if width == 4 else "<f8").reshape(nv, 3).astype(np.float64)
    flat, _ = _integers.decode_ints(payload[13 + vlen:], 3 * nf, "faces")
    return verts, np.cumsum(flat).reshape(nf, 3), width


def zstd_decompress(frame: bytes, size: int) -> bytes:
    return _zstd_blocks.decompress(frame, size, "conformance")


def _repack_cage(base: bytes, verts: np.ndarray, faces: np.ndarray) -> bytes:
    ch = _split(base)
    _payload(ch, "CAGE")[1] = pack_cage(verts, faces)
    return _join(ch)


def _cage_faces(base: bytes, edit: Callable[[np.ndarray], np.ndarray]) -> bytes:
    verts, faces, _ = _cage_arrays(_payload(_split(base), "CAGE")[1])
    return _repack_cage(base, verts, np.ascontiguousarray(edit(faces)))


def _cage_drop_face(base: bytes) -> bytes:
    verts, faces, _ = _cage_arrays(_payload(_split(base), "CAGE")[1])
    faces = faces.copy()
    faces[0] = faces[1]
    return _repack_cage(base, verts, faces)


def _cage_flat(base: bytes) -> bytes:
    verts, faces, _ = _cage_arrays(_payload(_split(base), "CAGE")[1])
    f = faces[0]
    verts = verts.copy()
    verts[f[2]] = 0.5 * (verts[f[0]] + verts[f[1]])
    return _repack_cage(base, verts, faces)


def _reference_on_cage(base: bytes) -> bytes:
    ch = _split(base)
    verts, _, _ = _cage_arrays(_payload(ch, "CAGE")[1])
    refs = _payload(ch, "REFS")
    m = struct.unpack_from("<I", refs[1], 1)[0]
    (zlen,) = struct.unpack_from("<I", refs[1], 5)
    pts = np.frombuffer(zstd_decompress(refs[1][9:9 + zlen], 24 * m), "<f8").reshape(m, 3).copy()
    pts[0] = verts[0]
    refs[1] = pack_refs(RAW, m, pack_raw(pts))
    return _join(ch)


def _conn_faces(base: bytes, bad: int) -> bytes:
    ch = _split(base)
    p = _payload(ch, "CONN")
    rows = struct.unpack_from("<I", p[1], 2)[0]
    faces = np.zeros((rows, 3), dtype=np.int64)
    faces[:, 1], faces[:, 2] = 1, 2
    faces[-1, -1] = bad
    p[1] = encode_connectivity(Connectivity(faces=faces))
    return _join(ch)


# ---- what a file exercises ------------------------------------------------------------------------

def defined_features() -> set[str]:
    """Every feature the specification defines, from the format's own constants."""
    out = {f"chunk:{k}" for k in CRITICAL_ORDER} | {"chunk:IEND"}
    out |= {"ancillary:meta", "ancillary:prov", "ancillary:unknown"}
    out |= {f"refs-method:{k}" for k in METHOD_NAMES}
    tags = [v for k, v in vars(refmod).items() if k.startswith("_TAG_")]
    out |= {f"conn-tag:{t}" for t in tags}
    out |= {"cage-width:0", "cage-width:4", "cage-width:8", "qpar:raw", "qpar:block"}
    out |= {f"int-width:{w}" for w in WIDTHS} | {"int-layout:0", "int-layout:1", "int-layout:2"}
    out |= {f"coefficient-mode:{k}" for k in (COEFFICIENTS_DIRECT, COEFFICIENTS_LOW_RANK)}
    out |= {f"residual-mode:{k}" for k in (RESIDUALS_NONE, RESIDUALS_ABSOLUTE, RESIDUALS_DELTA)}
    out |= {f"flag:{b}" for b in range(32) if KNOWN_FLAGS >> b & 1} | {"lattice:cube", "lattice:bcc"}
    out |= {"rbas-space:0", "rbas-space:1"} | {f"rbas-coding:{c}" for c in range(4)}
    out |= {"context:none", "context:chain", "context:mesh", "neighbour-cap"}
    return out


@contextmanager
def _recording(seen: set[str]):
    """Record the integer blocks and context blocks the reference decoder reads."""
    orig_header, orig_rows = _zstd_blocks.read_block_header, ctx.decode_rows

    def header(block, expected_count, what, layouts=(0, 1, 2)):
        width, layout, zlen = orig_header(block, expected_count, what, layouts)
        seen.add(f"int-width:{width}")
        if width:
            seen.add(f"int-layout:{layout}")
        return width, layout, zlen

    def rows(block, n, c, neighbours, what):
        if neighbours is None:
            seen.add("context:none")
        elif np.array_equal(neighbours[1], np.arange(max(n - 1, 0))) and neighbours[0][-1] == max(n - 1, 0):
            seen.add("context:chain")
        else:
            seen.add("context:mesh")
        return orig_rows(block, n, c, neighbours, what)

    patched = [(_zstd_blocks, "read_block_header", header), (_integers, "read_block_header", header),
               (ctx, "decode_rows", rows), (_integers, "decode_rows", rows)]
    patched.append((_residual_model, "decode_rows", rows))
    saved = [(mod, name, getattr(mod, name)) for mod, name, _ in patched]
    try:
        for mod, name, fn in patched:
            setattr(mod, name, fn)
        yield
    finally:
        for mod, name, fn in saved:
            setattr(mod, name, fn)


def features(path: Path, reference=None) -> set[str]:
    """The features of the specification a file uses, as the reference decoder meets them decoding it."""
    data = Path(path).read_bytes()
    _, chunks = read_container(data)
    seen: set[str] = {"chunk:IEND"}
    with _recording(seen):
        f = vhma.open(path, reference=reference)
        f.coefficients()
        f.frames()
    by_type = {}
    for c in chunks:
        by_type.setdefault(c.type, []).append(c.payload)
        if c.ancillary:
            seen.add(f"ancillary:{c.type}" if c.type in ("meta", "prov") else "ancillary:unknown")
        else:
            seen.add(f"chunk:{c.type}")
    h = f.header
    seen.add(f"refs-method:{by_type['REFS'][0][0]}")
    seen.add(f"cage-width:{by_type['CAGE'][0][8]}")
    seen.add("qpar:raw" if len(by_type["QPAR"][0]) == h.n_functions else "qpar:block")
    seen |= {f"flag:{b}" for b in range(32) if h.flags >> b & 1}
    if h.has_residuals:
        seen.add("lattice:bcc" if h.flags & FLAG_BCC_RESIDUALS else "lattice:cube")
    for g in by_type["FGRP"]:
        seen |= {f"coefficient-mode:{g[4]}", f"residual-mode:{g[5]}"}
    if "CONN" in by_type:
        payload = by_type["CONN"][0]
        if f.faces is not None and by_type["REFS"][0][0] in (0, 2, 3):
            seen.add("conn-tag:1")
        for tag, attr in ((2, "tets"), (5, "components")):
            if getattr(f, attr) is not None:
                seen.add(f"conn-tag:{tag}")
        if f.polygons is not None:
            seen |= {"conn-tag:3", "conn-tag:4"}
        assert payload  # every tag is counted from what the decoder returned
    if f._residual_model is not None:
        d = f._residual_model
        seen |= {f"rbas-space:{d.space}", f"rbas-coding:{d.prediction | d.context << 1}"}
        if d.prediction and _over_cap(h.n_points, f.faces, f.tets):
            seen.add("neighbour-cap")
    return seen


def _over_cap(m: int, faces, tets) -> bool:
    """Whether some point has more earlier mesh neighbours than the prediction averages."""
    edges = []
    if faces is not None:
        edges += [faces[:, [i, j]] for i, j in ((0, 1), (1, 2), (2, 0))]
    if tets is not None:
        edges += [tets[:, [i, j]] for i in range(4) for j in range(i + 1, 4)]
    if not edges:
        return False
    e = np.concatenate(edges)
    e = np.unique(np.stack([e.max(1), e.min(1)], 1), axis=0)
    e = e[e[:, 0] != e[:, 1]]
    return bool(np.bincount(e[:, 0], minlength=m).max() > MAX_PREDICTORS)


# ---- expected values of the vectors of format_spec/vectors ----------------------------------------

#: basis rows stored for a vector of format_spec/vectors (``basis_points`` says which points)
_BASIS_ROWS = 48


def _legacy_expected(path: Path) -> dict:
    """What the vector's own ``.expected.npz`` lacks: basis, reference, cage and connectivity."""
    f = vhma.open(path)
    rows = np.unique(np.linspace(0, f.n_points - 1, min(f.n_points, _BASIS_ROWS)).round().astype(np.int64))
    out = {"basis": f.basis_matrix[rows], "basis_points": rows, "reference": f.reference,
           "cage_vertices": np.asarray(f.cage.vertices), "cage_faces": np.asarray(f.cage.faces)}
    for key in ("faces", "tets", "components"):
        if getattr(f, key) is not None:
            out[key] = getattr(f, key)
    if f.polygons is not None:
        out["polygon_indices"], out["polygon_offsets"] = f.polygons
    return out


def load_expected(entry: dict, root: Path = ROOT) -> dict:
    """The expected arrays of a manifest entry (its ``expected`` files merged)."""
    out = {}
    for name in entry["expected"]:
        with np.load(root / name) as z:
            out.update({k: z[k] for k in z.files})
    return out


# ---- writing ----------------------------------------------------------------------------------------

#: what each vector of format_spec/vectors was written to exercise (checked against what it does)
_LEGACY_INTENT = {
    "tube-residuals-delta": ["refs-method:0", "conn-tag:1", "lattice:bcc", "residual-mode:2"],
    "tube-cube-lattice": ["lattice:cube"],
    "tube-no-residuals": ["residual-mode:0"],
    "blocks-components": ["conn-tag:5"],
    "tets-raw-points": ["refs-method:2", "conn-tag:2"],
    "sphere-draco-mapped": ["refs-method:4"],
    "tube-low-rank-bcc": ["chunk:CBAS", "coefficient-mode:1"],
    "sphere-draco-mesh": ["refs-method:1"],
    "sphere-draco-reordered": ["refs-method:5"],
    "points-residual-model": ["chunk:RBAS", "rbas-space:0", "rbas-coding:0"],
    "sphere-residual-prediction": ["chunk:RBAS", "rbas-coding:1"],
    "points-trajectory-model": ["rbas-space:1", "rbas-coding:0"],
    "sphere-residual-context": ["rbas-space:1", "rbas-coding:3", "context:mesh", "context:chain"],
}

#: the specification's section for each feature (every vector also exercises 1, 2, 2.1, 10, 10.1, 12)
_SECTION_OF = {
    "chunk:HEAD": "3", "chunk:REFS": "4", "chunk:CONN": "5", "chunk:CAGE": "6", "chunk:QPAR": "7",
    "chunk:CBAS": "7.1", "chunk:RBAS": "7.2", "chunk:GIDX": "8", "chunk:FGRP": "9", "chunk:IEND": "2.1",
    "ancillary": "2.1", "refs-method": "4", "conn-tag": "5", "cage-width": "6", "qpar": "7",
    "int-width": "2.2", "int-layout": "2.2", "coefficient-mode": "9", "residual-mode": "9", "flag": "3",
    "lattice": "10", "rbas-space": "7.2", "rbas-coding": "7.2", "context": "2.3", "neighbour-cap": "7.2",
}
_BASE_SECTIONS = ("1", "2", "2.1", "6.1", "10", "10.1", "12")


def sections_of(exercised) -> list[str]:
    """The sections of the specification a vector with these features exercises, in document order."""
    out = set(_BASE_SECTIONS)
    for feature in exercised:
        out.add(_SECTION_OF.get(feature, _SECTION_OF.get(feature.split(":")[0])))
        if feature in ("int-layout:2",) or feature.startswith("context:"):
            out |= {"2.3", "2.4"}
        if feature in ("refs-method:1", "refs-method:2", "refs-method:4", "refs-method:5", "cage-width:0"):
            out.add("4.1")
    return sorted(out, key=lambda v: tuple(int(x) for x in v.split(".")))


def _checked(name: str, scanned: set[str], intent) -> list[str]:
    missing = set(intent) - scanned
    if missing:
        raise AssertionError(f"vector {name} does not exercise {sorted(missing)}")
    return sorted(scanned)


def _keep(path: Path, data: bytes, rewrite: bool) -> bytes:
    """Write ``data`` to ``path`` unless the file exists (a released vector never changes); its bytes."""
    if rewrite or not path.exists():
        path.write_bytes(data)
    return path.read_bytes()


def write_suite(root: Path = ROOT, rewrite: bool = False) -> dict:
    """Write the conformance vectors not yet present (all with ``rewrite``), the manifest, and the table
    of section 12.3 into the specification under ``root``; returns the manifest.

    The manifest is always rebuilt from the files as they are: what each vector exercises is what the
    reference decoder meets decoding it. Negative vectors are derived from the positive files on disk.
    """
    suite, legacy = root / "conformance", root / "conformance" / "legacy"
    suite.mkdir(parents=True, exist_ok=True)
    legacy.mkdir(parents=True, exist_ok=True)
    positive, bases = [], {}
    for name in sorted(p.stem for p in (root / "vectors").glob("*.vhma")):
        path = root / "vectors" / f"{name}.vhma"
        out = legacy / f"{name}.expected.npz"
        if rewrite or not out.exists():
            np.savez_compressed(out, **_legacy_expected(path))
        ex = _checked(name, features(path), _LEGACY_INTENT.get(name, []))
        positive.append({"name": name, "file": f"vectors/{name}.vhma",
                         "expected": [f"vectors/{name}.expected.npz", f"conformance/legacy/{name}.expected.npz"],
                         "format": ".".join(map(str, read_container(path.read_bytes())[0])),
                         "purpose": _LEGACY_INTENT.get(name, []), "exercises": ex, "sections": sections_of(ex)})
    for v in _positive():
        path = suite / f"{v.name}.vhma"
        fresh = rewrite or not path.exists()
        bases[v.name] = _keep(path, v.data, rewrite)
        if fresh:
            np.savez_compressed(suite / f"{v.name}.expected.npz", **v.expected)
        reference = v.expected["reference"] if v.reference_supplied else None
        ex = _checked(v.name, features(path, reference), v.exercises)
        entry = {"name": v.name, "file": f"conformance/{v.name}.vhma",
                 "expected": [f"conformance/{v.name}.expected.npz"],
                 "format": ".".join(map(str, read_container(bases[v.name])[0])),
                 "purpose": list(v.exercises), "exercises": ex, "sections": sections_of(ex)}
        if v.reference_supplied:
            entry["reference"] = "expected:reference"
        positive.append(entry)
    negative = []
    for name, data, error, fragment, sections, what in _negative(bases, root):
        _keep(suite / f"{name}.vhma", data, rewrite)
        negative.append({"name": name, "file": f"conformance/{name}.vhma", "error": error,
                         "message": fragment, "sections": sections, "what": what})
    manifest = {
        "format": "vhma conformance suite (format_spec/vhma-format.md, section 12)",
        "tolerances": TOLERANCES,
        "features": sorted(defined_features()),
        "positive": positive,
        "negative": negative,
    }
    (root / "conformance.json").write_text(json.dumps(manifest, indent=1) + "\n")
    spec = root / "vhma-format.md"
    if spec.exists():
        text = spec.read_text()
        start, end = text.find(TABLE_START), text.find(TABLE_END)
        if 0 <= start < end:
            spec.write_text(text[:start + len(TABLE_START)] + "\n" + spec_table(manifest) + text[end:])
    return manifest


#: the markers around the table of section 12.3 in the specification, which :func:`write_suite` rewrites
TABLE_START, TABLE_END = "<!-- conformance table: python -m vhma.bench.conformance --write -->", "<!-- end -->"


def spec_table(manifest: dict) -> str:
    """The specification's table of the suite (section 12.3): every vector and the sections it exercises."""
    lines = ["| vector | format | sections | built to exercise / must be refused with |", "|---|---|---|---|"]
    for e in manifest["positive"]:
        lines.append(f"| `{e['file']}` | {e['format']} | {', '.join(e['sections'])} | "
                     f"{', '.join(e['purpose']) or 'the basic layout'} |")
    for e in manifest["negative"]:
        lines.append(f"| `{e['file']}` | - | {', '.join(e['sections'])} | `{e['error']}`: {e['what']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true",
                        help="write the vectors not yet written, the manifest and the specification's table")
    parser.add_argument("--rewrite", action="store_true",
                        help="also rewrite the existing vectors (never for a released version)")
    parser.add_argument("--table", action="store_true", help="print the specification's table of the suite")
    parser.add_argument("--out", type=Path, default=ROOT, help="the format_spec folder to write into")
    args = parser.parse_args(argv)
    if args.table and not args.write:
        print(spec_table(json.loads((args.out / "conformance.json").read_text())), end="")
        return 0
    if not args.write:
        parser.error("pass --write to write the conformance suite (or --table to print its table)")
    manifest = write_suite(args.out, rewrite=args.rewrite)
    print(f"{len(manifest['positive'])} positive and {len(manifest['negative'])} negative vectors")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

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

The vectors of ``format_spec/vectors/`` (format 1.0 to 1.5, written by the encoder) stay as they are;
their manifest entries point at them, with expected connectivity and basis in
``format_spec/conformance/legacy/``.

Format 1.4's level-ordered vectors (section 9.2) are laid out here from the text (``_lay_out_levels``),
not by the library's writer, and its level prefixes (section 9.3) are cut from them at the level ends
their ``GIDX`` states; a prefix's manifest entry names the vector it is cut from (``prefix_of``) and
the levels it holds (``levels``), and its expected values hold ``frames_LEVEL`` for each of those
levels instead of ``frames``.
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
from vhma.format.container import SIGNATURE, read_container, read_container_prefix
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
from vhma.format.layout import CRITICAL_ORDER, LEVEL_ORDER, lay_out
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
from vhma.reconstruct import LEVELS

__all__ = ["SUITE_DIR", "MANIFEST", "LEGACY_DIR", "write_suite", "features", "defined_features", "int_block",
           "load_expected", "sections_of", "spec_table"]

ROOT = Path(__file__).resolve().parent.parent / "format_spec"
SUITE_DIR = ROOT / "conformance"
LEGACY_DIR = SUITE_DIR / "legacy"
MANIFEST = ROOT / "conformance.json"
#: the format version the suite's vectors of formats 1.0-1.2 rules declare (1.2: no group checks)
SUITE_VERSION = (1, 2)
#: the first version whose frame groups end with a group check (section 9.1)
CHECKED_VERSION = (1, 3)
#: the version of a level-ordered file (section 9.2: HEAD flags bit 3, FRES chunks, the longer GIDX)
LEVEL_VERSION = (1, 4)
#: the version of the geometric-prediction vectors (section 7.2, coding bit 2)
GEOMETRIC_VERSION = (1, 5)
#: the version of the harmonic-weights vectors (section 7.2, coding bit 3)
HARMONIC_VERSION = (1, 6)
#: HEAD flags bit 3 (section 3): level order
_LEVEL_FLAG = 1 << 3
#: the decoding levels of section 10.2, coarsest first; a level prefix (section 9.3) ends at the end
#: of one of the first two
_LEVELS = ("harmonic", "model", "full")
#: decoding tolerances the suite states (specification section 12)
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
    #: a level prefix (section 9.3): the name of the whole vector and the level end (0 harmonic, 1
    #: model) it is cut at; ``data`` is then cut from the whole vector as written
    prefix_of: tuple[str, int] | None = None
    #: the decoding levels a level prefix holds (its expected values hold ``frames_LEVEL`` of each)
    levels: list[str] | None = None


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
    residual_model: ResidualModel | None = None
    conn: Connectivity | None = None
    refs: bytes | None = None
    cage_payload: bytes | None = None
    qpar_block: bool = False
    external: bool = False
    ancillary: list[tuple[str, bytes]] = field(default_factory=list)
    trailing_ancillary: list[tuple[str, bytes]] = field(default_factory=list)
    #: (width, layout) per block kind: "coefficients", "residuals", "cbas", "qpar"
    blocks: dict = field(default_factory=dict)
    #: the version the file declares; before 1.3 its groups carry no check (section 9.1)
    version: tuple[int, int] = SUITE_VERSION
    #: format 1.4: laid out by level (section 9.2); ``version`` is then 1.4
    level_order: bool = False
    #: a change to the ``RBAS`` payload as packed (a negative vector: the groups are sealed after it)
    rbas_edit: object = None
    #: (level order) ancillary chunks after the last FGRP, before RBAS: inside the model level only
    between_ancillary: list[tuple[str, bytes]] = field(default_factory=list)


def _blk(plan: _Plan, kind: str, values) -> bytes:
    width, layout = plan.blocks.get(kind, (None, 0))
    return int_block(values, width, layout)


def _residual_model_positions(residual_model: ResidualModel, F: int) -> np.ndarray:
    """Section 7.2's formula for the modelled detail, from the model's integers."""
    s = residual_model.step
    tau = np.array([math.ldexp(1.0, -int(e)) for e in residual_model.weight_exponents])
    comps = residual_model.basis.astype(np.float64) * (s * tau)[:, None, None]
    if residual_model.space == 0:
        out = np.einsum("tk,kic->tic", residual_model.weights.astype(np.float64), comps)
        return out + residual_model.mean.astype(np.float64)[None] * s
    out = np.einsum("ik,ktc->tic", residual_model.weights.astype(np.float64), comps)
    return out + (residual_model.mean.astype(np.float64) * s)[:, None, :]


def _harmonic_coefficients(residual_model: ResidualModel, n_vertices: int) -> np.ndarray:
    """Section 7.2's ``W_h - W`` from the model's integers: ``s mean[t]`` on every vertex function and
    ``(sigma_k H[j, k]) (s tau_k D[k, t, c])`` summed over the harmonic components."""
    s = residual_model.step
    tau = np.array([math.ldexp(1.0, -int(e)) for e in residual_model.weight_exponents])
    sigma = np.array([math.ldexp(1.0, -int(e)) for e in residual_model.harmonic_exponents])
    r = min(residual_model.harmonic.shape[1], residual_model.rank)  # (a negative vector's rank may exceed k)
    comps = residual_model.basis[:r].astype(np.float64) * (s * tau[:r])[:, None, None]  # (r, F, 3)
    out = np.einsum("jk,ktc->tjc", residual_model.harmonic[:, :r].astype(np.float64) * sigma[:r], comps)
    out[:, :n_vertices] += (residual_model.mean.astype(np.float64) * s)[:, None, :]
    return out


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
    levels = {"harmonic": frames}  # section 10.2
    if plan.residual_model is not None:
        frames = frames + _residual_model_positions(plan.residual_model, F)
        if plan.residual_model.harmonic is not None and plan.residual_model.space == 1:  # 1.6: W_h (section 7.2)
            W = W + _harmonic_coefficients(plan.residual_model, sc.cage.n_vertices)
            levels["harmonic"] = np.einsum("ma,tac->tmc", sc.phi, W)
    levels["model"] = frames
    if plan.residual_ints is not None:
        R = plan.residual_ints
        frames = frames + (bcc_points(R, plan.residual_step) if plan.bcc else R * plan.residual_step)
    levels["full"] = frames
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
    flags = _LEVEL_FLAG if plan.level_order else 0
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
    if plan.residual_model is not None:
        faces = plan.conn.faces if plan.conn is not None else None
        tets = plan.conn.tets if plan.conn is not None else None
        critical["RBAS"] = plan.residual_model.pack(_LEVEL, earlier_neighbours(m, faces, tets, sc.reference))
        if plan.rbas_edit is not None:
            critical["RBAS"] = plan.rbas_edit(critical["RBAS"])
    if plan.level_order:  # 1.4: written here from the text of section 9.2, not by the library's layout
        assert plan.version >= LEVEL_VERSION
        data = _lay_out_levels(plan, critical, head)
    else:
        data, _ = lay_out(critical, plan.ancillary, groups, G, F)  # 1.3: every group sealed with its check
        if plan.version < CHECKED_VERSION:  # a 1.2 file whatever this encoder's: groups without their checks
            data = _join([[k, p[:-4] if k == "FGRP" else p] for k, p in _split(data)], plan.version)
        else:
            data = data[:8] + struct.pack("<HH", *plan.version) + data[12:]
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
    if plan.level_order:  # the frames of the coarser levels, for the level prefixes (section 9.3)
        expected.update({f"frames_{level}": levels[level] for level in _LEVELS[:2]})
    return data, expected


def _check(seed: int, prefix: bytes, values: np.ndarray) -> bytes:
    """A group check (section 9.1) or residual check (section 9.2): CRC-32 from ``seed`` over the
    8-byte prefix and the stored values as int64 little-endian."""
    crc = zlib.crc32(np.ascontiguousarray(values, dtype="<i8").tobytes(), zlib.crc32(prefix, seed))
    return struct.pack("<I", crc & 0xFFFFFFFF)


def _chunks_crc(chunks, seed: int = 0) -> int:
    """CRC-32 from ``seed`` over the type, u32 length and payload of each of ``chunks`` (section 9.1)."""
    for kind, payload in chunks:
        seed = zlib.crc32(payload, zlib.crc32(kind.encode("ascii") + struct.pack("<I", len(payload)), seed))
    return seed & 0xFFFFFFFF


def _lay_out_levels(plan: _Plan, critical: dict, head: Header) -> bytes:
    """A level-ordered file (format 1.4, section 9.2) of the plan, written here from the text: HEAD ..
    CBAS, the ancillary chunks, GIDX (level ends, FGRP entries, FRES entries), every FGRP (prefix with
    residual mode 0, coefficient block, group check from the model check M over HEAD .. CBAS), the
    ancillary chunks between the levels, RBAS, every FRES (prefix, residual block, residual check from
    M continued over RBAS), the trailing ancillary chunks, IEND."""
    F, G = plan.n_frames, plan.per_group
    models = [(k, critical[k]) for k in ("HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS") if critical.get(k) is not None]
    model = _chunks_crc(models)
    rbas = critical.get("RBAS")
    model_r = _chunks_crc([("RBAS", rbas)], model) if rbas is not None else model
    fgrp, fres = [], []
    for g in range(head.n_groups):
        f0, f1 = g * G, min(F, (g + 1) * G)
        stored = np.diff(plan.coefficient_ints[f0:f1], axis=0, prepend=0)
        prefix = pack_fgrp_prefix(g, RESIDUALS_NONE, 1 if plan.low_rank is not None else 0)
        fgrp.append(prefix + _blk(plan, "coefficients", stored) + _check(model, prefix, stored))
        if plan.residual_ints is not None:
            mode, R = plan.residual_modes[g], plan.residual_ints[f0:f1]
            stored = R if mode == 1 else np.diff(R, axis=0, prepend=0)
            prefix = struct.pack("<IBBH", g, mode, 0, 0)
            fres.append(prefix + _blk(plan, "residuals", stored) + _check(model_r, prefix, stored))
    gidx = bytes(16 + 20 * head.n_groups * (2 if fres else 1))
    chunks = [[k, p] for k, p in [*models, *plan.ancillary, ("GIDX", gidx), *(("FGRP", p) for p in fgrp),
                                   *plan.between_ancillary, *([("RBAS", rbas)] if rbas is not None else []),
                                   *(("FRES", p) for p in fres), *plan.trailing_ancillary, ("IEND", b"")]]
    return _join_levels(chunks, plan.version)


def _join_levels(chunks: list[list], version: tuple[int, int] = LEVEL_VERSION,
                 edit: Callable[[bytearray], None] | None = None) -> bytes:
    """A level-ordered file of ``chunks`` (``IEND`` included) with every CRC computed and its GIDX
    filled from the chunks (section 8): the harmonic end (past the last FGRP), the model end (past
    RBAS, else the harmonic end), the FGRP entries and the FRES entries, as far as the GIDX chunk's
    length holds them; ``edit`` then changes the GIDX payload."""
    head = Header.unpack(_payload(chunks, "HEAD")[1])
    G, F = head.frames_per_group, head.n_frames
    pos, where = 16, []
    for _, payload in chunks:
        where.append(pos)
        pos += 12 + len(payload)
    ends = {k: [(where[i], len(c[1])) for i, c in enumerate(chunks) if c[0] == k] for k in ("FGRP", "RBAS", "FRES")}
    harmonic_end = ends["FGRP"][-1][0] + 12 + ends["FGRP"][-1][1]
    model_end = ends["RBAS"][0][0] + 12 + ends["RBAS"][0][1] if ends["RBAS"] else harmonic_end
    full = struct.pack("<QQ", harmonic_end, model_end)
    for kind in ("FGRP", "FRES"):
        for g, (offset, length) in enumerate(ends[kind]):
            full += struct.pack("<IIQI", g * G, min(G, F - g * G), offset, length)
    g = _payload(chunks, "GIDX")
    gidx = bytearray(g[1])
    n = min(len(gidx), len(full))
    gidx[:n] = full[:n]
    if edit is not None:
        edit(gidx)
    g[1] = bytes(gidx)
    return _join(chunks, version, gidx=False)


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

    # 8. format 1.4: the level order (section 9.2) and level prefixes (section 9.3)
    yield from _level_vectors(box)

    # 9. format 1.5: the geometric prediction of the residual model (section 7.2, coding bit 2)
    for space in (0, 1):
        yield _geometric_vector(space, box)

    # 10. format 1.6: the harmonic weights of a trajectory-space residual model (section 7.2, bit 3)
    yield _harmonic_vector(box)


def _whole(expected: dict) -> dict:
    """The expected values of a whole file: its frames (section 12.1), not those of the coarser levels."""
    return {k: v for k, v in expected.items() if not k.startswith("frames_")}


def _prefix(expected: dict, levels: list[str]) -> dict:
    """The expected values of a level prefix holding ``levels``: ``frames_LEVEL`` of each, no ``frames``."""
    drop = {"frames"} | {f"frames_{level}" for level in _LEVELS if level not in levels}
    return {k: v for k, v in expected.items() if k not in drop}


def _level_vectors(box: Cage) -> Iterator[_Vector]:
    """Level-ordered files (format 1.4), chunk by chunk, and their prefixes at the level ends."""
    # a. residuals (modes 1 and 2, the BCC lattice) and RBAS, ancillary chunks before GIDX, between the
    #    harmonic and model levels and before IEND; three groups (4 + 4 + 1 frames)
    rng = _rng(30)
    m, F, rank = 36, 9, 2
    sc = _Scene(_points_inside(rng, m), box)
    residual_model = ResidualModel(1e-4, rng.integers(-3, 6, rank), np.cumsum(rng.integers(-30, 31, (m, 3)), 0),
                                   np.cumsum(rng.integers(-30, 31, (rank, m, 3)), axis=1),
                                   np.cumsum(rng.integers(-40, 41, (F, rank)), axis=0), 0, 0, 0)
    meta = json.dumps({"encoder": "vhma conformance", "metadata": {"case": "level order"}}).encode()
    plan = _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 5),
                 residual_model=residual_model, residual_ints=rng.integers(-1, 2, (F, m, 3)),
                 residual_modes=[1, 2, 2], residual_step=1e-3, bcc=True, version=LEVEL_VERSION, level_order=True,
                 ancillary=[("meta", meta)], between_ancillary=[("lvLs", b"between the harmonic and model levels")],
                 trailing_ancillary=[("zzzz", b"after the last FRES")])
    data, exp = _build(plan)
    yield _Vector("level-order-residuals", data, _whole(exp),
                  ["flag:3", "chunk:FRES", "chunk:RBAS", "residual-mode:1", "residual-mode:2", "lattice:bcc",
                   "ancillary:unknown"])
    yield _Vector("level-prefix-harmonic", b"", _prefix(exp, ["harmonic"]), ["flag:3", "level-prefix:harmonic"],
                  prefix_of=("level-order-residuals", 0), levels=["harmonic"])
    yield _Vector("level-prefix-model", b"", _prefix(exp, ["harmonic", "model"]),
                  ["flag:3", "level-prefix:model", "chunk:RBAS", "ancillary:unknown"],
                  prefix_of=("level-order-residuals", 1), levels=["harmonic", "model"])

    # b. no residuals and no RBAS: GIDX without FRES entries, three groups (2 + 2 + 1 frames)
    rng = _rng(31)
    sc = _Scene(_points_inside(rng, 20), box)
    F = 5
    plan = _Plan(sc, F, 2, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 10),
                 version=LEVEL_VERSION, level_order=True)
    data, exp = _build(plan)
    yield _Vector("level-order-no-residuals", data, _whole(exp), ["flag:3", "residual-mode:0"])

    # c. the low-rank coefficient model (CBAS, before GIDX) and residuals on the cube lattice without
    #    RBAS: the harmonic and model ends at one offset, so its prefix there holds both levels
    rng = _rng(32)
    m, F, r = 30, 7, 2
    sc = _Scene(_points_inside(rng, m), box)
    mean = rng.integers(-50, 51, (sc.a, 3))
    basis = rng.integers(-300, 301, (r, sc.a, 3))
    c = np.cumsum(rng.integers(-20, 21, (F, r)), axis=0)
    plan = _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), c, low_rank=(mean, basis, 6),
                 residual_ints=rng.integers(-2, 3, (F, m, 3)), residual_modes=[2, 1], residual_step=1e-3,
                 version=LEVEL_VERSION, level_order=True)
    data, exp = _build(plan)
    yield _Vector("level-order-low-rank", data, _whole(exp),
                  ["flag:3", "chunk:CBAS", "coefficient-mode:1", "chunk:FRES", "lattice:cube"])
    yield _Vector("level-prefix-shared-end", b"", _prefix(exp, ["harmonic", "model"]),
                  ["flag:3", "chunk:CBAS", "level-prefix:harmonic", "level-prefix:model"],
                  prefix_of=("level-order-low-rank", 0), levels=["harmonic", "model"])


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
    residual_model = ResidualModel(1e-4, rng.integers(-3, 6, rank), mean, smooth, weights, space, prediction, context)
    plan = _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 5),
                 residual_model=residual_model, conn=conn, residual_ints=rng.integers(-1, 2, (F, m, 3)),
                 residual_modes=[1, 2, 2], residual_step=1e-3, bcc=True)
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


def _geometric_plan(space: int, box: Cage, version: tuple[int, int] = GEOMETRIC_VERSION, rbas_edit=None) -> _Plan:
    """A residual model whose per-point values are smooth in the reference positions plus noise, coded
    with the geometric prediction: space 1 on triangle faces (context coded), space 0 on tetrahedra
    (integer blocks). Some points have one earlier neighbour, and two points sit on one spot (their
    later neighbour's fit is degenerate), so the mean prediction's fallback is exercised too."""
    rng = _rng(40 + space)
    m, F, rank = 64, 9, 3
    pts = _points_inside(rng, m)
    pts[5] = pts[4]  # two points on one spot
    if space == 1:  # point 7's fit reads only the two points on one spot: the mean prediction
        faces = _random_faces(rng, m, 90)
        faces = np.concatenate([faces[~np.any(np.isin(faces, (4, 5, 7)), axis=1)], [[4, 5, 7], [7, 40, 50]]])
        conn = Connectivity(faces=faces)
    else:
        conn = Connectivity(tets=_tets(pts))
    sc = _Scene(pts, box)
    along, across = (m, F) if space == 0 else (F, m)

    def smooth(count: int) -> np.ndarray:  # affine and quadratic in the position, plus noise, as integers
        a = rng.normal(0.0, 4000.0, (count, 3))
        q = rng.normal(0.0, 900.0, count)
        field = pts @ a.T + q * (pts**2).sum(axis=1)[:, None] + rng.normal(0.0, 3.0, (m, count))
        return np.round(field).astype(np.int64)

    if space == 1:
        weights = smooth(rank)
        mean = np.cumsum(rng.integers(-30, 31, (F, 3)), axis=0)
        basis = np.cumsum(rng.integers(-30, 31, (rank, F, 3)), axis=1)
    else:
        weights = np.cumsum(rng.integers(-40, 41, (F, rank)), axis=0)
        mean = smooth(3)
        basis = smooth(3 * rank).reshape(m, rank, 3).transpose(1, 0, 2)
    residual_model = ResidualModel(1e-4, rng.integers(-3, 6, rank), mean, basis, weights, space, 1, space,
                                   geometry=4 + space)
    return _Plan(sc, F, 4, 1e-3, _exponents(rng, sc.a), _coefficient_ints(rng, F, sc.a, 5),
                 residual_model=residual_model, conn=conn, residual_ints=rng.integers(-1, 2, (F, m, 3)),
                 residual_modes=[1, 2, 2], residual_step=1e-3, bcc=True, version=version, rbas_edit=rbas_edit)


def _geometric_vector(space: int, box: Cage) -> _Vector:
    data, exp = _build(_geometric_plan(space, box))
    coding = 5 | (space << 1)
    exercises = ["chunk:RBAS", f"rbas-space:{space}", f"rbas-coding:{coding}", "rbas-geometric",
                 "conn-tag:1" if space == 1 else "conn-tag:2"]
    if space == 1:
        exercises += ["context:chain", "context:mesh"]
    return _Vector(f"rbas-geometric-space{space}", data, exp, exercises)


def _harmonic_plan(box: Cage, version: tuple[int, int] = HARMONIC_VERSION, space: int = 1, rank: int | None = None,
                   exponent: int | None = None, level_order: bool = False) -> _Plan:
    """The geometric plan with harmonic weights: ``rank`` columns (default: two of its three
    components) of integers, their exponents (``exponent``: the first one's, where given)."""
    plan = _geometric_plan(space, box, version=version)
    model = plan.residual_model
    rng = _rng(60 + space)
    r = 2 if rank is None else rank
    model.harmonic = rng.integers(-900, 901, (plan.scene.a, r))
    model.harmonic_exponents = rng.integers(2, 9, r)
    if exponent is not None:
        model.harmonic_exponents[0] = exponent
    if level_order:
        plan.level_order = True
    return plan


def _harmonic_vector(box: Cage) -> _Vector:
    data, exp = _build(_harmonic_plan(box))
    return _Vector("rbas-harmonic-weights", data, exp,
                   ["chunk:RBAS", "rbas-space:1", "rbas-coding:7", "rbas-geometric", "rbas-harmonic",
                    "conn-tag:1", "context:chain", "context:mesh"])


def _harmonic_negative() -> Iterator[tuple[str, bytes, str, str, list[str], str]]:
    """Negative vectors of the harmonic weights (format 1.6), each breaking one rule of section 7.2."""
    box = _box()
    yield ("rbas-harmonic-in-1.5", _build(_harmonic_plan(box, version=GEOMETRIC_VERSION))[0], "CorruptDataError",
           "unknown coding", ["2", "7.2"], "RBAS coding bit 3 in a file of format 1.5")
    yield ("rbas-harmonic-space0", _build(_harmonic_plan(box, space=0))[0], "CorruptDataError", "shape space",
           ["7.2"], "RBAS harmonic weights in shape space")
    yield ("rbas-harmonic-rank-0", _build(_harmonic_plan(box, rank=0))[0], "CorruptDataError", "harmonic rank",
           ["7.2"], "an RBAS harmonic rank of 0")
    yield ("rbas-harmonic-rank-above-k", _build(_harmonic_plan(box, rank=4))[0], "CorruptDataError",
           "harmonic rank", ["7.2"], "an RBAS harmonic rank of 4 for a model of rank 3")
    yield ("rbas-harmonic-exponent-65", _build(_harmonic_plan(box, exponent=65))[0], "CorruptDataError",
           "harmonic exponent", ["7.2"], "an RBAS harmonic exponent of 65 (-64..64)")
    yield ("rbas-harmonic-level-ordered", _build(_harmonic_plan(box, level_order=True))[0], "CorruptDataError",
           "level-ordered", ["7.2", "9.2"], "RBAS harmonic weights in a level-ordered file")


def _geometric_negative() -> Iterator[tuple[str, bytes, str, str, list[str], str]]:
    """Negative vectors of the geometric prediction (format 1.5): each a whole file whose groups are
    sealed over its edited ``RBAS``, so the edit is what a decoder meets."""
    box = _box()
    yield ("rbas-geometric-in-1.4", _build(_geometric_plan(1, box, version=LEVEL_VERSION))[0], "CorruptDataError",
           "unknown coding", ["2", "7.2"], "RBAS coding bit 2 in a file of format 1.4")
    yield ("rbas-geometric-without-prediction", _build(_geometric_plan(1, box, rbas_edit=_rbas_coding_edit(6)))[0],
           "CorruptDataError", "unknown coding", ["7.2"], "RBAS coding 6: bit 2 without bit 0")
    for ridge in (0, 41):
        yield (f"rbas-ridge-exponent-{ridge}",
               _build(_geometric_plan(0, box, rbas_edit=_rbas_coding_edit(ridge=ridge)))[0],
               "CorruptDataError", "ridge exponent", ["7.2"], f"an RBAS ridge exponent of {ridge} (1..40)")


def _rbas_coding_edit(coding: int | None = None, ridge: int | None = None):
    """An ``RBAS`` edit that sets its coding byte and/or its ridge exponent byte (after the exponents)."""

    def edit(payload: bytes) -> bytes:
        body = bytearray(payload)
        if coding is not None:
            body[5] = coding
        if ridge is not None:
            body[14 + struct.unpack_from("<I", payload)[0]] = ridge
        return bytes(body)

    return edit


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


def _edit_head(base: bytes, offset: int, fmt: str, value, version: tuple[int, int] = SUITE_VERSION) -> bytes:
    ch = _split(base)
    head = bytearray(_payload(ch, "HEAD")[1])
    struct.pack_into("<" + fmt, head, offset, value)
    _payload(ch, "HEAD")[1] = bytes(head)
    return _join(ch, version)


def _version(data: bytes) -> tuple[int, int]:
    return struct.unpack_from("<HH", data, 8)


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
    # format 1.3: the group check (section 9.1), on an encoder-written 1.3 vector
    checked = (root / "vectors" / "tube-checked-delta.vhma").read_bytes()
    assert _version(checked) >= CHECKED_VERSION
    yield ("group-check-integer", _group_check_integer(checked), "CorruptDataError", "group check", ["9.1"],
           "a coded coefficient of the first group changed by one (block re-coded, chunk CRC recomputed)")
    yield ("group-check-model", _edit_head(checked, 24, "d", 30.0, _version(checked)), "CorruptDataError",
           "group check", ["9.1"], "HEAD fps changed, chunk CRC recomputed (the model check differs)")
    plain = (root / "vectors" / "tube-checked-no-residuals.vhma").read_bytes()
    yield ("group-check-missing", _join([[k, p[:-4] if k == "FGRP" else p] for k, p in _split(plain)],
                                        _version(plain)), "CorruptDataError", "overruns", ["9", "9.1"],
           "a 1.3 file whose groups end without their checks")
    # rules of 1.3 that apply to files of every version (sections 1, 2.3 and 3)
    head = Header.unpack(_payload(_split(base), "HEAD")[1])
    yield ("residual-step-bound", _edit_head(base, 40, "d", 1000 * head.residual_step), "CorruptDataError",
           "cannot keep the stated bound", ["3"],
           "residual step x1000: its covering radius exceeds max_error")
    yield ("running-sum-range", _running_sum(base), "CorruptDataError", "running sum", ["1", "9", "10"],
           "coefficient deltas 2^51, 2^51, -2^51 along a group: a partial sum of 2^52 (the last is 2^51)")
    yield ("zstd-trailing-frame", _zstd_trailing(base), "CorruptDataError", "after the compressed frame",
           ["1", "2.2"], "a skippable zstd frame after the frame of an integer block, inside its zlen")
    yield ("padded-work", padded_work(), "CorruptDataError", "more work", ["3"],
           "2^14 points and a 290-function cage in 1454 bytes of critical chunks, padded to 5562 by an "
           "ancillary chunk (basis work limit)")
    yield ("context-rows-unpaid", unpaid_rows(), "CorruptDataError", "rows cannot be coded", ["2.3", "7.2"],
           "an RBAS weights block of 6000 rows in a few bytes of code (rows bounded by their code)")
    yield from _level_negative(bases)
    yield from _geometric_negative()
    yield from _harmonic_negative()


def _level_negative(bases: dict[str, bytes]) -> Iterator[tuple[str, bytes, str, str, list[str], str]]:
    """Format 1.4's negative vectors: level-ordered files (section 9.2) and level prefixes (section 9.3),
    each breaking one rule; every check and CRC recomputed except where it is the defect."""
    base = bases["level-order-residuals"]
    plain = bases["level-order-no-residuals"]
    ch = _split(base)
    ng = Header.unpack(_payload(ch, "HEAD")[1]).n_groups
    yield ("level-order-minor-3", _join_levels(_split(base), CHECKED_VERSION), "CorruptDataError", "flags bit 3",
           ["2", "3"], "a level-ordered file (flags bit 3) of minor version 3")
    yield ("fres-check-integer", _fres_integer(base), "CorruptDataError", "residual check", ["9.2"],
           "a coded residual of the first FRES changed by one (block re-coded, GIDX and chunk CRC recomputed)")
    yield ("fres-check-model", _rbas_step(base), "CorruptDataError", "residual check", ["9.2"],
           "the RBAS step doubled, chunk CRC recomputed: the residual checks' seed differs (the group "
           "checks, which RBAS does not seed here, still match)")
    yield ("fres-group-index", _sealed(base, "FRES", 1, 0, struct.pack("<I", 0)), "CorruptDataError",
           "labelled as group", ["9.2"], "the second FRES labelled as group 0 (residual check recomputed)")
    yield ("fres-residual-mode", _sealed(base, "FRES", 0, 4, b"\0"), "CorruptDataError", "residual mode",
           ["9.2"], "an FRES of residual mode 0 (residual check recomputed)")
    yield ("level-order-fgrp-residual-mode", _sealed(base, "FGRP", 0, 5, b"\1"), "CorruptDataError",
           "residual mode", ["9", "9.2"], "an FGRP of residual mode 1 in a level-ordered file (group check "
           "recomputed)")
    last_fgrp = 16 + 20 * (ng - 1) + 8  # GIDX: the offset field of the last FGRP entry
    yield ("gidx-harmonic-end",
           _join_levels(_split(base), edit=lambda g: g.__setitem__(slice(0, 8), g[last_fgrp:last_fgrp + 8])),
           "CorruptDataError", "harmonic level ends", ["8"],
           "GIDX's harmonic end at the start of the last FGRP, not past it")
    yield ("gidx-model-end", _join_levels(_split(base), edit=lambda g: g.__setitem__(slice(8, 16), g[0:8])),
           "CorruptDataError", "model level ends", ["8"], "GIDX's model end equal to its harmonic end in a file "
           "with RBAS")
    c2 = _split(base)
    _payload(c2, "GIDX")[1] = bytes(16 + 20 * ng)
    yield ("gidx-level-length", _join_levels(c2), "CorruptDataError", "GIDX has", ["8"],
           "a GIDX of 16 + 20 n_groups bytes (no FRES entries) in a level-ordered file with residuals")
    fres_at = 16 + 20 * ng + 8  # GIDX: the offset field of the first FRES entry
    yield ("gidx-fres-offset",
           _join_levels(_split(base), edit=lambda g: g.__setitem__(slice(fres_at, fres_at + 8),
                                                                    g[fres_at + 20:fres_at + 28])),
           "CorruptDataError", "FRES entry", ["8"], "GIDX's first FRES entry points at the second FRES chunk")
    c2 = _split(base)
    i = [k for k, _ in c2].index("RBAS")
    c2.insert([k for k, _ in c2].index("GIDX"), c2.pop(i))
    yield ("level-order-rbas-before-gidx",
           _join_levels(_reseal(c2), edit=lambda g: g.__setitem__(slice(8, 16), g[0:8])), "CorruptDataError",
           "out of order", ["2.1", "9.2"],
           "RBAS before GIDX (its place in group order) in a level-ordered file (model end = harmonic end, "
           "checks recomputed with RBAS in the model check)")
    c2 = _split(plain)
    head = Header.unpack(_payload(c2, "HEAD")[1])
    n = min(head.frames_per_group, head.n_frames)
    prefix = struct.pack("<IBBH", 0, 1, 0, 0)
    zeros = np.zeros(n * head.n_points * 3, dtype=np.int64)
    fres = prefix + int_block(zeros) + _check(_level_seeds(c2)[1], prefix, zeros)
    c2.insert(len(c2) - 1, ["FRES", fres])
    yield ("fres-without-residuals", _join_levels(c2), "CorruptDataError", "without residuals", ["8", "9.2"],
           "an FRES chunk (group 0, residual mode 1, its check valid) in a level-ordered file without residuals")
    c2 = _split(bases["qpar-block-low-rank"])
    c2.insert(len(c2) - 1, ["FRES", fres])
    yield ("fres-without-level-order", _join(c2, _version(bases["qpar-block-low-rank"])), "CorruptDataError",
           "unknown critical", ["2.1", "9.2"], "an FRES chunk in a file that is not level-ordered")
    c2 = _split(base)
    i = [k for k, _ in c2].index("RBAS")
    c2[i][0] = "rbaZ"  # the residual model renamed to an ancillary chunk of the same size
    past = 16 + sum(12 + len(p) for _, p in c2[:i + 1])
    whole = _join_levels(_reseal(c2), edit=lambda g: g.__setitem__(slice(8, 16), struct.pack("<Q", past)))
    yield ("prefix-model-end-without-rbas", whole[:past], "CorruptDataError", "model level ends", ["8", "9.3"],
           "a prefix cut at a model end that lies past an ancillary chunk, with no RBAS before it (without RBAS "
           "the model end is the harmonic end)")
    # section 9.3: data that ends before IEND, but not at a level end
    ends = [16]
    for _, payload in ch:
        ends.append(ends[-1] + 12 + len(payload))
    kinds = [k for k, _ in ch]
    yield ("prefix-cut-in-groups", base[:ends[kinds.index("FGRP") + 1]], "TruncatedError", "truncated", ["9.3"],
           "a level-ordered file cut after its first FGRP (a chunk boundary before the harmonic end)")
    yield ("prefix-cut-in-residuals", base[:ends[kinds.index("FRES") + 1]], "TruncatedError", "truncated",
           ["9.3"], "a level-ordered file cut after its first FRES (a chunk boundary past the model end)")
    yield ("prefix-work", prefix_work(), "CorruptDataError", "more work", ["3", "9.3"],
           "the harmonic prefix of a level-ordered file of 2^14 points and a 290-function cage: its payload "
           "size of 1490 bytes does not justify the basis, the whole file's (with its FRES) would (basis "
           "work limit over the chunks a prefix holds)")


def _level_seeds(chunks) -> tuple[int, int]:
    """``(M, M_R)`` of a level-ordered file's chunks (section 9.2): the model check over the critical
    chunks before GIDX, and it continued over RBAS where the file has one."""
    kinds = [k for k, _ in chunks]
    models = [(k, p) for k, p in chunks[:kinds.index("GIDX")] if k[0].isupper()]
    model = _chunks_crc(models)
    rbas = [(k, p) for k, p in chunks[kinds.index("GIDX"):] if k == "RBAS"]
    return model, _chunks_crc(rbas, model)


def _reseal(chunks) -> list:
    """Every FGRP and FRES check of a level-ordered file's chunks recomputed from their payloads."""
    head = Header.unpack(_payload(chunks, "HEAD")[1])
    model, model_r = _level_seeds(chunks)
    cbas = [p for k, p in chunks if k == "CBAS"]
    for kind in ("FGRP", "FRES"):
        for g, c in enumerate(c for c in chunks if c[0] == kind):
            n = min(head.frames_per_group, head.n_frames - g * head.frames_per_group)
            if kind == "FRES":
                count, seed = n * head.n_points * 3, model_r
            else:
                count = n * struct.unpack_from("<I", cbas[0])[0] if cbas else n * head.n_functions * 3
                seed = model
            values, used = _integers.decode_ints(c[1][8:], count, kind)
            c[1] = c[1][:8 + used] + _check(seed, c[1][:8], values)
    return chunks


def _sealed(base: bytes, kind: str, nth: int, offset: int, value: bytes) -> bytes:
    """The ``nth`` ``kind`` chunk (FGRP or FRES) of a level-ordered file with ``value`` written at
    ``offset`` of its prefix, and its check recomputed (the chunk still decodes to its integers)."""
    ch = _split(base)
    head = Header.unpack(_payload(ch, "HEAD")[1])
    g = _payload(ch, kind, nth)
    n = min(head.frames_per_group, head.n_frames - nth * head.frames_per_group)
    if kind == "FRES":
        count, seed = n * head.n_points * 3, _level_seeds(ch)[1]
    else:
        cbas = [p for k, p in ch if k == "CBAS"]
        count = n * struct.unpack_from("<I", cbas[0])[0] if cbas else n * head.n_functions * 3
        seed = _level_seeds(ch)[0]
    prefix = bytearray(g[1][:8])
    prefix[offset:offset + len(value)] = value
    values, used = _integers.decode_ints(g[1][8:], count, kind)
    g[1] = bytes(prefix) + g[1][8:8 + used] + _check(seed, bytes(prefix), values)
    return _join_levels(ch)


def _fres_integer(base: bytes) -> bytes:
    """The first FRES's residual block with one value changed by one, re-coded in its own width and
    layout; GIDX and the chunk CRC recomputed, the residual check left as it was."""
    ch = _split(base)
    head = Header.unpack(_payload(ch, "HEAD")[1])
    g = _payload(ch, "FRES")
    width, layout, count = struct.unpack_from("<BBI", g[1], 8)
    values, used = _integers.decode_ints(g[1][8:], count, "residuals")
    assert count == min(head.frames_per_group, head.n_frames) * head.n_points * 3
    values = values.copy()
    values[int(np.argmin(np.abs(values)))] += 1  # a small value: the re-coded block keeps its width
    g[1] = g[1][:8] + int_block(values, width, layout) + g[1][8 + used:]
    return _join_levels(ch)


def _rbas_step(base: bytes) -> bytes:
    """A level-ordered file whose RBAS step (an f64 after rank, space and coding) is doubled."""
    ch = _split(base)
    p = _payload(ch, "RBAS")
    body = bytearray(p[1])
    struct.pack_into("<d", body, 6, 2 * struct.unpack_from("<d", body, 6)[0])
    p[1] = bytes(body)
    return _join_levels(ch)


def _group_check_integer(base: bytes) -> bytes:
    """The first group's coefficient block with one value changed by one, re-coded in its own width and
    layout; the chunk CRC is recomputed, the group check is left as it was."""
    ch = _split(base)
    g = _payload(ch, "FGRP")
    width, layout, count = struct.unpack_from("<BBI", g[1], 8)
    values, used = _integers.decode_ints(g[1][8:], count, "coefficients")
    values = values.copy()
    k = int(np.argmin(np.abs(values)))  # a small value: the re-coded block keeps its width
    values[k] += 1
    g[1] = g[1][:8] + int_block(values, width, layout) + g[1][8 + used:]
    return _join(ch, _version(base))


def _running_sum(base: bytes) -> bytes:
    """The first group (3 frames) with coefficient deltas 2^51, 2^51, -2^51 of one function: every
    stored value and the last running sum are within 2^52, the second partial sum reaches it."""
    ch = _split(base)
    head = Header.unpack(_payload(ch, "HEAD")[1])
    g = _payload(ch, "FGRP")
    n, a = head.frames_per_group, head.n_functions
    assert n == 3
    width, layout, count = struct.unpack_from("<BBI", g[1], 8)
    values, used = _integers.decode_ints(g[1][8:], count, "coefficients")
    values = values.reshape(n, a, 3).copy()
    values[:, 0, 0] = (1 << 51, 1 << 51, -(1 << 51))
    g[1] = g[1][:8] + int_block(values, 8, layout) + g[1][8 + used:]
    return _join(ch, _version(base))


def _zstd_trailing(base: bytes) -> bytes:
    """The first group's coefficient block with a skippable frame (RFC 8878, 3.1.2) after its zstd frame,
    inside the block's ``zlen``: a decoder that inflates frames until the data ends accepts it."""
    ch = _split(base)
    g = _payload(ch, "FGRP")
    width, layout, count, zlen = struct.unpack_from("<BBII", g[1], 8)
    assert width and layout in (0, 1)
    skippable = struct.pack("<II", 0x184D2A50, 4) + b"vhma"
    frame = g[1][18:18 + zlen] + skippable
    g[1] = g[1][:8] + struct.pack("<BBII", width, layout, count, len(frame)) + frame + g[1][18 + zlen:]
    return _join(ch, _version(base))


def prefix_work() -> bytes:
    """The harmonic prefix (section 9.3) of a level-ordered file whose basis work (``m a``) its critical
    chunks justify only with its ``FRES`` chunk: the points and cage of :func:`padded_work`, one frame
    of zero coefficients and incompressible residuals (section 3: a prefix's payload size counts the
    critical chunks it holds, and IEND's 12 bytes)."""
    cage = box_cage([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], 4)
    m, a = 1 << 14, cage.n_functions
    rng = _rng(42)
    points, refs = _crowded_refs(m, rng)
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    step = 1e-6
    head = Header(1, m, 1, 1, cage.n_vertices, cage.n_faces, 25.0, 1.001 * math.sqrt(3.0) / 2.0 * step, step,
                  1e-3, diag, FLAG_RESIDUALS | _LEVEL_FLAG)
    residuals = rng.integers(-1, 2, (m, 3))
    chunks = [["HEAD", head.pack()], ["REFS", refs], ["CAGE", pack_cage(cage.vertices, cage.faces)],
              ["QPAR", bytes(a)], ["GIDX", bytes(16 + 40)],
              ["FGRP", pack_fgrp_prefix(0, RESIDUALS_NONE) + int_block(np.zeros(3 * a, dtype=np.int64)) + bytes(4)],
              ["FRES", struct.pack("<IBBH", 0, 1, 0, 0) + int_block(residuals) + bytes(4)], ["IEND", b""]]
    data = _join_levels(_reseal(chunks))
    harmonic_end = level_ends(data)[0]
    held = harmonic_end + 12  # the file header and HEAD .. FGRP, and IEND's 12 bytes
    assert m * a > (1 << 20) + 1024 * held, "the prefix's critical chunks must not justify the basis"
    assert m * a <= (1 << 20) + 1024 * len(data), "the whole file's would"
    return data[:harmonic_end]


def _crowded_refs(m: int, rng) -> tuple[np.ndarray, bytes]:
    """``(points, raw REFS payload)``: ``m`` points almost all at one spot, with the fewest distinct
    points that keep the raw ``REFS`` within its 1024-fold expansion bound (section 4)."""
    for spread in range(8, 1024, 4):
        points = np.tile([0.1, -0.2, 0.3], (m, 1))
        points[:spread] = _points_inside(rng, spread)
        refs = pack_refs(RAW, m, pack_raw(points))
        if 24 * m <= 1024 * (len(refs) - 9):
            break
    return points, refs


def padded_work(pad: int = 4096) -> bytes:
    """A format 1.3 file whose basis work (``m a``) exceeds what its critical chunks justify, padded with
    an ancillary chunk until the whole file would justify it; otherwise valid (section 3).

    2^14 points, almost all at one spot (the raw ``REFS`` at nearly its 1024-fold expansion bound), a
    box cage of 98 vertices and 192 faces, one frame of zero coefficients.
    """
    cage = box_cage([-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], 4)
    m, a = 1 << 14, cage.n_functions
    points, refs = _crowded_refs(m, _rng(40))
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))
    head = Header(1, m, 1, 1, cage.n_vertices, cage.n_faces, 25.0, 0.0, 0.0, 1e-3, diag, 0)
    critical = {"HEAD": head.pack(), "REFS": refs, "CAGE": pack_cage(cage.vertices, cage.faces),
                "QPAR": bytes(a), "CONN": None, "CBAS": None, "RBAS": None}
    group = pack_fgrp_prefix(0, RESIDUALS_NONE) + int_block(np.zeros(3 * a, dtype=np.int64))
    data, chunks = lay_out(critical, [("pads", bytes(pad))], [group], 1, 1)
    data = data[:8] + struct.pack("<HH", *CHECKED_VERSION) + data[12:]
    payload = 16 + 12 + sum(12 + len(p) for k, p in chunks if k[0].isupper() and k != "IEND")
    assert m * a > (1 << 20) + 1024 * payload, "the critical chunks must not justify the basis"
    assert m * a <= (1 << 20) + 1024 * len(data), "the padded file would justify it"
    return data


def unpaid_rows(frames: int = 6000) -> bytes:
    """A format 1.3 file whose ``RBAS`` weights (space 0, context bit) are a context block of ``frames``
    rows of nearly all zero deltas: a few bytes of code for more rows than they pay for (section 2.3);
    otherwise valid. The reference encoder refuses to write such a block, so its row bound is lifted
    while the block is coded."""
    rng = _rng(41)
    cage, m, rank = _box(), 24, 1
    points = _points_inside(rng, m)
    a = cage.n_functions
    weights = np.zeros((frames, rank), dtype=np.int64)
    weights[frames // 3: frames // 3 + 7] = 5
    basis = np.cumsum(rng.integers(-30, 31, (rank, m, 3)), axis=1)
    saved = ctx.max_rows
    ctx.max_rows = lambda coded_bytes: ctx.MAX_ROWS
    try:
        rows = encode_rows(basis.transpose(1, 0, 2).reshape(m, 3 * rank), None, _LEVEL)  # no mesh: no neighbours
        deltas = encode_rows(np.diff(weights, axis=0, prepend=0), ctx.chain_neighbours(frames), _LEVEL)
    finally:
        ctx.max_rows = saved
    rbas = (struct.pack("<IBBd", rank, 0, 2, 1e-4) + np.array([2], dtype="<i1").tobytes()
            + int_block(rng.integers(-30, 31, (m, 3))) + rows + deltas)
    G = frames // 2
    diag = 2.0 * float(np.linalg.norm(points.max(0) - points.min(0)))  # informational
    head = Header(frames, m, G, 2, cage.n_vertices, cage.n_faces, 25.0, 0.0, 0.0, 1e-3, diag, 0)
    critical = {"HEAD": head.pack(), "REFS": pack_refs(RAW, m, pack_raw(points)),
                "CAGE": pack_cage(cage.vertices, cage.faces), "QPAR": bytes(a), "CONN": None, "CBAS": None,
                "RBAS": rbas}
    groups = [pack_fgrp_prefix(g, RESIDUALS_NONE) + int_block(np.zeros(G * a * 3, dtype=np.int64))
              for g in range(2)]
    data, _ = lay_out(critical, [], groups, G, frames)
    return data[:8] + struct.pack("<HH", *CHECKED_VERSION) + data[12:]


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
    out |= {"rbas-space:0", "rbas-space:1"} | {f"rbas-coding:{c}" for c in (0, 1, 2, 3, 5, 7)}
    out |= {"rbas-geometric"}  # format 1.5
    out |= {"rbas-harmonic"}  # format 1.6
    out |= {"context:none", "context:chain", "context:mesh", "neighbour-cap"}
    out |= {f"chunk:{k}" for k in LEVEL_ORDER}  # format 1.4: FRES
    out |= {f"level-prefix:{level}" for level in LEVELS[:-1]}  # section 9.3: cut at the harmonic or model end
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
    read_container_prefix(data)  # the container checks (a level prefix ends before IEND)
    chunks = _split(data)
    held = held_levels(data)
    seen: set[str] = set()
    if held != _LEVELS:  # a level prefix (section 9.3): cut at the harmonic end, the model end or both
        ends = level_ends(data)
        seen |= {f"level-prefix:{level}" for level, end in zip(_LEVELS, ends) if end == len(data)}
    with _recording(seen):
        f = vhma.open(path, reference=reference)
        f.coefficients()
        f.frames(level=held[-1])
    by_type = {}
    for kind, payload in chunks:
        by_type.setdefault(kind, []).append(payload)
        if kind[0].islower():
            seen.add(f"ancillary:{kind}" if kind in ("meta", "prov") else "ancillary:unknown")
        else:
            seen.add(f"chunk:{kind}")
    h = f.header
    seen.add(f"refs-method:{by_type['REFS'][0][0]}")
    seen.add(f"cage-width:{by_type['CAGE'][0][8]}")
    seen.add("qpar:raw" if len(by_type["QPAR"][0]) == h.n_functions else "qpar:block")
    seen |= {f"flag:{b}" for b in range(32) if h.flags >> b & 1}
    if h.has_residuals:
        seen.add("lattice:bcc" if h.flags & FLAG_BCC_RESIDUALS else "lattice:cube")
    for g in by_type["FGRP"]:
        seen |= {f"coefficient-mode:{g[4]}", f"residual-mode:{g[5]}"}
    for g in by_type.get("FRES", []):  # format 1.4: a level-ordered file's residuals
        seen.add(f"residual-mode:{g[4]}")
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
        geometric = bool(d.prediction and d.geometry)
        seen |= {f"rbas-space:{d.space}", f"rbas-coding:{d.prediction | d.context << 1 | geometric << 2}"}
        if geometric:
            seen.add("rbas-geometric")
        if d.harmonic is not None:
            seen.add("rbas-harmonic")
        if d.prediction and _over_cap(h.n_points, f.faces, f.tets):
            seen.add("neighbour-cap")
    return seen


def level_ends(data: bytes) -> tuple[int, int] | None:
    """``(harmonic end, model end)`` from the GIDX of a level-ordered file or prefix (section 8), else None."""
    chunks = _split(data)
    head = Header.unpack(_payload(chunks, "HEAD")[1])
    if not head.flags & _LEVEL_FLAG:
        return None
    return struct.unpack_from("<QQ", _payload(chunks, "GIDX")[1])


def held_levels(data: bytes) -> tuple[str, ...]:
    """The decoding levels ``data`` holds: all of them for a whole file (it ends with IEND); for a level
    prefix (section 9.3), ``harmonic``, and ``model`` when it ends at the model end."""
    if _split(data)[-1][0] == "IEND":
        return _LEVELS
    ends = level_ends(data)
    return _LEVELS[:2] if ends is not None and len(data) == ends[1] else _LEVELS[:1]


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
    "tube-level-ordered": ["flag:3", "chunk:FRES", "chunk:RBAS"],
    "sphere-geometric-prediction": ["chunk:RBAS", "rbas-space:1", "rbas-coding:7", "rbas-geometric"],
    "sphere-harmonic-weights": ["chunk:RBAS", "rbas-space:1", "rbas-coding:7", "rbas-geometric", "rbas-harmonic"],
}

#: the specification's section for each feature (every vector also exercises 1, 2, 2.1, 10, 10.1, 12)
_SECTION_OF = {
    "chunk:HEAD": "3", "chunk:REFS": "4", "chunk:CONN": "5", "chunk:CAGE": "6", "chunk:QPAR": "7",
    "chunk:CBAS": "7.1", "chunk:RBAS": "7.2", "chunk:GIDX": "8", "chunk:FGRP": "9", "chunk:IEND": "2.1",
    "ancillary": "2.1", "refs-method": "4", "conn-tag": "5", "cage-width": "6", "qpar": "7",
    "int-width": "2.2", "int-layout": "2.2", "coefficient-mode": "9", "residual-mode": "9", "flag": "3",
    "lattice": "10", "rbas-space": "7.2", "rbas-coding": "7.2", "context": "2.3", "neighbour-cap": "7.2",
    "rbas-geometric": "7.2", "rbas-harmonic": "7.2",
    "chunk:FRES": "9.2", "level-prefix": "9.3",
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
        if feature == "flag:3":  # the level order
            out.add("9.2")
        if feature.startswith("level-prefix:"):
            out.add("10.2")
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
        if v.prefix_of is not None:  # cut from the whole vector as written
            whole = bases[v.prefix_of[0]]
            v.data = whole[:level_ends(whole)[v.prefix_of[1]]]
        bases[v.name] = _keep(path, v.data, rewrite)
        if fresh:
            np.savez_compressed(suite / f"{v.name}.expected.npz", **v.expected)
        reference = v.expected["reference"] if v.reference_supplied else None
        ex = _checked(v.name, features(path, reference), v.exercises)
        entry = {"name": v.name, "file": f"conformance/{v.name}.vhma",
                 "expected": [f"conformance/{v.name}.expected.npz"],
                 "format": ".".join(map(str, _version(bases[v.name]))),
                 "purpose": list(v.exercises), "exercises": ex, "sections": sections_of(ex)}
        if v.reference_supplied:
            entry["reference"] = "expected:reference"
        if v.prefix_of is not None:
            assert list(held_levels(bases[v.name])) == v.levels, v.name
            entry["prefix_of"] = f"conformance/{v.prefix_of[0]}.vhma"
            entry["levels"] = list(v.levels)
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

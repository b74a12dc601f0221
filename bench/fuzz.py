"""Fuzzing the ``.vhma`` decoder and the encoder's readers: seed files, mutators that keep CRCs (or zip,
GLB and JSON structure) valid, two targets, a long run.

The target (:func:`decode_everything`) opens bytes as a file, asks for ``info()``, every frame and the
coefficients. The contract it checks: a hostile input either decodes or raises a
:class:`vhma.VhmaError` subclass; nothing else escapes, nothing hangs, nothing allocates without a bound.

Most random damage is caught by the chunk CRCs, so the mutators here also *re-CRC*: they change a
chunk's payload and recompute its CRC (:func:`mutate_chunk`, :func:`fix_crcs`), which drives the
damage past the container into the payload parsers (HEAD, REFS with Draco, CONN, CAGE, QPAR, GIDX,
FGRP, the JSON ancillaries).

Long run (coverage-guided with atheris when it is installed, else hypothesis with a large budget)::

    python -m vhma.bench.fuzz --seconds 600 --out findings/   # atheris (VHMA_FUZZ_SECONDS)
    python -m vhma.bench.fuzz --engine hypothesis --examples 100000   # (VHMA_FUZZ_EXAMPLES)
    python -m vhma.bench.fuzz --replay tests/regressions       # re-run saved findings
    python -m vhma.bench.fuzz --target readers --engine random --seconds 600   # the encoder's readers
    python -m vhma.bench.fuzz --target readers --replay tests/regressions/readers

Every finding (an escaping exception, a timeout, an over-budget allocation) is written as
``finding-<kind>-<sha256[:12]>.vhma`` into the output folder, with ``fuzz-stats.json`` (inputs tried,
outcomes, findings). Fix the decoder, then move the file to ``tests/regressions/`` under a name that
says what it found: ``tests/test_fuzz.py`` replays every file there. libFuzzer's own artifacts
(``crash-*``, ``timeout-*``, ``oom-*``: a hard crash, a hang, a memory blow-up) land in the same folder.

The readers target (``--target readers``, :func:`read_everything`) feeds the encoder's input readers
the way ``vhma encode`` and ``vhma transfer`` meet them: ``.npz``, a single ``.obj``, a folder of OBJ
frames, ``.gltf``/``.glb`` (with pygltflib) and landmark ``.json``, mutated from small seeds built here
(:func:`reader_seed_files`, shapes from :mod:`vhma.synthetic`) with zip, GLB and JSON structure kept
valid around the damage. Its findings keep their file type (``finding-<kind>-<sha>.npz``, an OBJ folder
as a folder); ``tests/test_fuzz_readers.py`` replays ``tests/regressions/readers/``.

A finding is an exception that is not a :class:`VhmaError`, an input over the time budget
(``--max-seconds``: 5 s for the decoder, 2 s for the readers) or one during which the peak RSS rose by
more than ``--max-rss-mb`` (500). ``fuzz-stats.json`` also records the slowest input and the peak RSS.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import resource
import struct
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

import vhma
import vhma.decode
import vhma.format.draco
from vhma.cage.boxes import box_cage
from vhma.decode import VhmaFile
from vhma.errors import VhmaError
from vhma.format.head import FLAG_LEVEL_ORDER
from vhma.format.integrity import CHECK_SIZE, GROUP_CHECK_VERSION, seal_groups
from vhma.format.residuals import earlier_neighbours

__all__ = [
    "seed_files",
    "split_chunks",
    "join_chunks",
    "mutate_chunk",
    "fix_crcs",
    "reseal",
    "random_mutation",
    "decode_everything",
    "reader_seed_files",
    "random_reader_mutation",
    "read_everything",
    "read_path",
    "main",
]

HEADER_SIZE = 16


# ---- seed files ----------------------------------------------------------------------------------

def _residual_model_sequence():
    """A small fan mesh whose points carry a smooth detail (mesh-neighbour prediction pays)."""
    base = small_sequence(2, 42, faces=True)
    ref = base.reference
    theta = np.arctan2(ref[:, 1], ref[:, 0])
    amp = np.stack([np.cos(theta), np.sin(2 * theta)], axis=1) * 0.02
    frames = np.stack([ref * (1 + 0.02 * t) + np.outer(amp[:, 0] * np.sin(t) + amp[:, 1] * np.cos(0.7 * t),
                                                     [0, 0, 1]) for t in range(6)])
    return base.replace(frames=frames)


def _trajectory_sequence():
    """Points whose amplitudes, smooth over them, follow three shared trajectories: on the rest pose's
    coefficients the residual model is over time, with harmonic weights (format 1.6)."""
    rng = np.random.default_rng(9)
    m, F = 60, 16
    ref = rng.uniform(-0.5, 0.5, (m, 3))
    amp = np.stack([ref[:, 0], ref[:, 1] * ref[:, 2], 1 + ref[:, 1]], axis=1)
    paths = 0.02 * np.stack([np.stack([np.sin(0.3 * k * (j + 1) + j * np.arange(3)) for k in range(F)])
                             for j in range(3)])
    return vhma.Sequence(ref[None] + np.einsum("ij,jtc->tic", amp, paths), reference=ref)


def small_sequence(n_frames: int = 4, n_points: int = 40, seed: int = 0, faces: bool = False):
    """A tiny deforming point set (or triangle mesh) inside the box ``[-0.5, 0.5]^3``."""

    rng = np.random.default_rng(seed)
    if faces:
        # an octahedron-like closed fan: a ring of points and two poles, triangulated
        k = n_points - 2
        theta = np.linspace(0, 2 * np.pi, k, endpoint=False)
        ring = np.column_stack([0.4 * np.cos(theta), 0.4 * np.sin(theta), 0.05 * np.sin(3 * theta)])
        pts = np.vstack([ring, [[0, 0, 0.4], [0, 0, -0.4]]])
        tri = []
        for i in range(k):
            j = (i + 1) % k
            tri += [[i, j, k], [j, i, k + 1]]
        face_array = np.asarray(tri, dtype=np.int64)
    else:
        pts = rng.uniform(-0.4, 0.4, (n_points, 3))
        face_array = None
    frames = np.stack([pts * (1 + 0.04 * t) + 0.005 * rng.standard_normal(pts.shape) for t in range(n_frames)])
    return vhma.Sequence(frames, reference=pts, faces=face_array)


def _low_rank_sequence(n_frames: int = 8, n_points: int = 24):
    """A breathing, swaying point set: two modes over time, so the low-rank coefficient model applies."""

    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.35, 0.35, (n_points, 3))
    t = np.arange(n_frames)[:, None, None]
    frames = pts * (1 + 0.05 * np.sin(t)) + 0.03 * np.cos(0.7 * t) * np.array([1.0, 0.0, 0.0])
    return vhma.Sequence(frames, reference=pts)


def seed_files(folder: str | os.PathLike | None = None) -> dict[str, bytes]:
    """Small valid files covering the decoder's paths, by name.

    ``points`` (Draco point cloud, residuals), ``mesh`` (faces), ``nores`` (no residuals, one group
    per frame), ``lowrank`` (low-rank coefficient model, CBAS chunk, raw reference), ``residual_model``
    (format 1.1: residual model, RBAS chunk, points in Draco's order) and ``context`` (format 1.2:
    ``residual_model`` with its residual model context-coded) and ``levels`` (format 1.4: the
    ``residual_model`` file level-ordered, FRES chunks), ``geometric`` (format 1.5: ``context``
    with the geometric prediction) and ``harmonic`` (format 1.6: a rest-pose file whose residual model
    over time has harmonic weights); each is a few hundred bytes to 2 KB. Every
    cage is stored as a Draco mesh (format 1.2).
    """

    cage = box_cage(np.full(3, -1.0), np.full(3, 1.0), 1)
    out: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="vhma-fuzz-seed-") as tmp:
        folder = Path(folder or tmp)
        specs = {
            "points": (small_sequence(4, 40), {"frames_per_group": 2}),
            "mesh": (small_sequence(3, 26, faces=True), {"frames_per_group": 2}),
            "nores": (small_sequence(3, 24, seed=1), {"residuals": False, "frames_per_group": 1}),
            "lowrank": (_low_rank_sequence(), {"coefficient_model": "low-rank", "frames_per_group": 4,
                                                        "reference_coding": "raw"}),
            "residual-model": (_residual_model_sequence(),
                               {"residual_model": 2, "frames_per_group": 3, "vertex_order": "coder"}),
            "levels": (_residual_model_sequence(),
                       {"residual_model": 2, "frames_per_group": 3, "vertex_order": "coder", "progressive": True}),
            "harmonic": (_trajectory_sequence(), {"coefficient_model": "rest", "frames_per_group": 4}),
        }
        for name, (seq, options) in specs.items():
            path = folder / f"{name}.vhma"
            vhma.encode(seq, path, cage=cage, level=3, **options)
            out[name] = path.read_bytes()
    out["context"] = _repacked(out["residual-model"], context=1, geometry=0)
    out["geometric"] = _repacked(out["residual-model"], context=1, geometry=5)
    return out


def _repacked(data: bytes, context: int, geometry: int) -> bytes:
    """The file with its RBAS re-packed: context blocks (format 1.2) or not, and (``geometry`` > 0) the
    geometric prediction at that ridge exponent (format 1.5; the version set to match); the same model
    and frames, the group checks recomputed."""

    f = VhmaFile(data)
    model = f._residual_model
    neighbours = earlier_neighbours(f.n_points, f.faces, f.tets, f.reference)
    model.context, model.geometry = context, geometry
    if geometry:
        model.prediction = 1
    minor = max(3, model.minor_version)
    out = mutate_chunk(data, "RBAS", lambda _: model.pack(3, neighbours))
    return reseal(out[:8] + struct.pack("<HH", 1, minor) + out[12:])


def reseal(data: bytes) -> bytes:
    """A file of format 1.3 or later whose chunks were changed, with every group check recomputed (and
    GIDX).

    For making seed and test files by chunk surgery; a file of an older version, or a level-ordered
    one (format 1.4, whose residual checks this does not recompute), is returned unchanged.
    """
    parsed = split_chunks(data)
    if parsed is None or struct.unpack_from("<HH", data, 8) < GROUP_CHECK_VERSION:
        return data
    header, chunks = parsed
    head = next((p for k, p in chunks if k == b"HEAD"), b"")
    if len(head) < 68 or struct.unpack_from("<I", head, 64)[0] & FLAG_LEVEL_ORDER:
        return data
    critical = [(k.decode("ascii"), p) for k, p in chunks if k[:1].isupper() and k not in (b"GIDX", b"FGRP", b"IEND")]
    groups = [p[:-CHECK_SIZE] for k, p in chunks if k == b"FGRP"]
    sealed = iter(seal_groups(critical, groups))
    chunks = [(k, next(sealed) if k == b"FGRP" else p) for k, p in chunks]
    return join_chunks(header, reindex(header, chunks))


# ---- chunk surgery ---------------------------------------------------------------------------------

def split_chunks(data: bytes) -> tuple[bytes, list[tuple[bytes, bytes]]] | None:
    """``(16-byte header, [(type, payload), ...])`` including ``IEND``, or None where lengths do not parse.

    CRCs are not checked (this is a tool for making hostile files, not a decoder).
    """
    if len(data) < HEADER_SIZE:
        return None
    pos, chunks = HEADER_SIZE, []
    while pos + 12 <= len(data):
        kind = data[pos : pos + 4]
        (length,) = struct.unpack_from("<I", data, pos + 4)
        end = pos + 8 + length
        if end + 4 > len(data):
            return None
        chunks.append((kind, data[pos + 8 : end]))
        pos = end + 4
    if pos != len(data):
        return None
    return data[:HEADER_SIZE], chunks


def join_chunks(header: bytes, chunks: list[tuple[bytes, bytes]]) -> bytes:
    """Serialise chunks with freshly computed lengths and CRCs."""
    parts = [header]
    for kind, payload in chunks:
        crc = zlib.crc32(payload, zlib.crc32(kind)) & 0xFFFFFFFF
        parts.append(kind + struct.pack("<I", len(payload)) + payload + struct.pack("<I", crc))
    return b"".join(parts)


def reindex(header: bytes, chunks: list[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    """``chunks`` with the ``GIDX`` offsets and lengths rewritten to point at the ``FGRP`` chunks (and in
    a level-ordered file, format 1.4, at the ``FRES`` chunks, with the level ends after the last
    ``FGRP`` and after ``RBAS``).

    Lets a mutation change an earlier chunk's length without the frame index giving it away.
    """
    offsets: dict[bytes, list] = {b"FGRP": [], b"FRES": []}
    pos, harmonic_end, model_end = len(header), None, None
    for kind, payload in chunks:
        if kind in offsets:
            offsets[kind].append((pos, len(payload)))
        pos += 12 + len(payload)
        if kind == b"FGRP":
            harmonic_end = model_end = pos
        elif kind == b"RBAS" and harmonic_end is not None:
            model_end = pos
    groups, residuals = offsets[b"FGRP"], offsets[b"FRES"]
    out = []
    for kind, payload in chunks:
        if kind == b"GIDX" and len(payload) == 20 * len(groups):
            payload = _with_entries(payload, 0, groups)
        elif kind == b"GIDX" and harmonic_end is not None and len(payload) == 16 + 20 * (len(groups) + len(residuals)):
            payload = _with_entries(payload, 16, groups + residuals)
            payload = struct.pack("<QQ", harmonic_end, model_end) + payload[16:]
        out.append((kind, payload))
    return out


def _with_entries(payload: bytes, start: int, offsets: list) -> bytes:
    """A GIDX payload with the (offset, length) of its entries from ``start`` on replaced."""
    entries = bytearray(payload)
    for g, (offset, length) in enumerate(offsets):
        struct.pack_into("<QI", entries, start + 20 * g + 8, offset, length)
    return bytes(entries)


def fix_crcs(data: bytes) -> bytes:
    """``data`` with every chunk CRC recomputed (unchanged where the chunk lengths do not parse)."""
    parsed = split_chunks(data)
    if parsed is None:
        return data
    return join_chunks(*parsed)


def mutate_chunk(data: bytes, kind: str | int, change: Callable[[bytes], bytes]) -> bytes:
    """Replace one chunk's payload by ``change(payload)`` and recompute its length and CRC.

    ``kind`` is a chunk type (the first chunk of that type) or an index into the chunk list.
    """
    parsed = split_chunks(data)
    if parsed is None:
        raise ValueError("data does not parse as chunks")
    header, chunks = parsed
    if isinstance(kind, int):
        index = kind
    else:
        index = next(i for i, (k, _) in enumerate(chunks) if k == kind.encode("ascii"))
    chunks = list(chunks)
    chunks[index] = (chunks[index][0], change(chunks[index][1]))
    return join_chunks(header, reindex(header, chunks))


def _flip(payload: bytes, rng: random.Random) -> bytes:
    if not payload:
        return payload
    b = bytearray(payload)
    i = rng.randrange(len(b))
    b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def _overwrite(payload: bytes, rng: random.Random) -> bytes:
    if not payload:
        return payload
    b = bytearray(payload)
    i = rng.randrange(len(b))
    n = min(len(b) - i, rng.choice((1, 2, 4, 8)))
    value = rng.choice((0, 0xFF, 0x7F, 0x80, rng.randrange(256)))
    b[i : i + n] = bytes([value]) * n if rng.random() < 0.5 else rng.randbytes(n)
    return bytes(b)


def _interesting_int(payload: bytes, rng: random.Random) -> bytes:
    """Write a boundary integer (0, 1, 2^k, 2^k - 1, 0xFFFFFFFF ...) as u8/u16/u32/u64 at a random offset."""
    size = rng.choice((1, 2, 4, 8))
    if len(payload) < size:
        return payload
    bits = 8 * size
    value = rng.choice((0, 1, 2, 3, 255, 1 << (bits - 1), (1 << bits) - 1, (1 << rng.randrange(bits)),
                        (1 << rng.randrange(bits)) - 1)) & ((1 << bits) - 1)
    i = rng.randrange(len(payload) - size + 1)
    return payload[:i] + value.to_bytes(size, "little") + payload[i + size :]


def _delete(payload: bytes, rng: random.Random) -> bytes:
    if not payload:
        return payload
    i = rng.randrange(len(payload))
    return payload[:i] + payload[i + rng.randint(1, 8) :]


def _insert(payload: bytes, rng: random.Random) -> bytes:
    i = rng.randrange(len(payload) + 1)
    return payload[:i] + rng.randbytes(rng.randint(1, 8)) + payload[i:]


_PAYLOAD_MUTATORS = (_flip, _overwrite, _interesting_int, _delete, _insert)


def random_mutation(data: bytes, rng: random.Random) -> bytes:
    """One hostile variant of a valid file: raw damage, or payload damage behind a recomputed CRC."""
    if not data:
        return rng.randbytes(rng.randint(1, 32))
    op = rng.randrange(10)
    if op == 0:  # truncate
        return data[: rng.randrange(len(data))]
    if op == 1:  # raw flip / overwrite / delete / insert anywhere (the CRC usually catches it)
        return rng.choice(_PAYLOAD_MUTATORS)(data, rng)
    parsed = split_chunks(data)
    if parsed is None or not parsed[1]:
        return _flip(data, rng)
    header, chunks = parsed
    chunks = list(chunks)
    if op == 2 and len(chunks) > 2:  # drop, duplicate or swap whole chunks
        i, j = rng.randrange(len(chunks)), rng.randrange(len(chunks))
        choice = rng.randrange(3)
        if choice == 0:
            del chunks[i]
        elif choice == 1:
            chunks.insert(j, chunks[i])
        else:
            chunks[i], chunks[j] = chunks[j], chunks[i]
        return join_chunks(header, chunks)
    if op == 3:  # the file header
        return _interesting_int(header, rng) + data[HEADER_SIZE:]
    # payload damage with a valid CRC, one to three edits in one chunk
    i = rng.randrange(len(chunks))
    payload = chunks[i][1]
    for _ in range(rng.randint(1, 3)):
        payload = rng.choice(_PAYLOAD_MUTATORS)(payload, rng)
    chunks[i] = (chunks[i][0], payload)
    if rng.random() < 0.7:
        chunks = reindex(header, chunks)
    return join_chunks(header, chunks)


# ---- the target ------------------------------------------------------------------------------------

def decode_everything(data: bytes) -> str:
    """Open ``data`` and decode everything in it; ``"ok"`` or ``"rejected"`` (a :class:`VhmaError`).

    Any other exception propagates: that is a finding.
    """
    import warnings


    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warning on a hostile file would be a second stderr line
        try:
            f = VhmaFile(bytes(data), name="fuzz")
            json.dumps(f.info(), allow_nan=False)
            frames = f.frames()
            if not np.all(np.isfinite(frames)):
                raise AssertionError("decoded frames hold non-finite values without an error")
            f.frame(f.n_frames - 1)
            f.coefficients()
        except VhmaError:
            return "rejected"
    return "ok"


def save_finding(data: bytes, kind: str, folder: Path) -> Path:
    """Write ``data`` as ``finding-<kind>-<sha>.vhma`` in ``folder`` (idempotent)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"finding-{kind}-{hashlib.sha256(data).hexdigest()[:12]}.vhma"
    if not path.exists():
        path.write_bytes(data)
    return path


# ---- bit flips behind recomputed CRCs, judged against the stated bound -------------------------------

#: critical chunks whose payload bits the sweep flips (GIDX and the ancillaries cannot change frames)
FLIP_CHUNKS = (b"HEAD", b"REFS", b"CONN", b"CAGE", b"QPAR", b"CBAS", b"RBAS", b"FGRP")


def flip_sites(data: bytes, stride: int = 1, sample: int | None = None, seed: int = 0) -> list[tuple[int, int, int]]:
    """``(chunk index, byte, bit)`` of the single-bit flips a sweep makes in ``data``'s critical payloads.

    Every ``stride``-th byte of every chunk of :data:`FLIP_CHUNKS`, bit ``byte mod 8`` (``stride`` 1:
    every byte), or ``sample`` random ``(byte, bit)`` sites drawn over all of their bits.
    """
    _, chunks = split_chunks(data)
    sites = [(i, b) for i, (kind, payload) in enumerate(chunks) if kind in FLIP_CHUNKS for b in range(len(payload))]
    if sample is not None:
        rng = random.Random(seed)
        picks = rng.sample(range(8 * len(sites)), min(sample, 8 * len(sites)))
        return sorted((sites[p // 8][0], sites[p // 8][1], p % 8) for p in picks)
    return [(i, b, b % 8) for i, b in sites[::stride]]


def flip_outcome(data: bytes, site: tuple[int, int, int], source: np.ndarray, expected: np.ndarray) -> str:
    """Decode ``data`` with one bit flipped at ``site`` (chunk CRC recomputed, GIDX re-pointed):
    ``"refused"`` (a :class:`VhmaError`), ``"within"`` (frames within the stated bound of ``source``;
    for a file without residuals: its frames equal ``expected`` to 1e-9 of the diagonal) or ``"outside"``
    (decoded without an error to frames beyond it: a silent wrong frame)."""
    index, byte, bit = site
    flipped = mutate_chunk(data, index, lambda p: p[:byte] + bytes([p[byte] ^ (1 << bit)]) + p[byte + 1:])
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            f = VhmaFile(flipped, name="flip")
            frames = f.frames()
    except VhmaError:
        return "refused"
    if frames.shape != source.shape:
        return "outside"
    diag = float(np.linalg.norm(source.max((0, 1)) - source.min((0, 1))))
    if f.header.has_residuals:
        ok = np.linalg.norm(frames - source, axis=2).max() <= f.header.max_error
    else:
        ok = np.abs(frames - expected).max() <= 1e-9 * diag
    return "within" if ok else "outside"


def bit_flip_sweep(folder: Path, stride: int = 1, sample: int | None = None, seed: int = 0) -> dict[str, dict]:
    """:func:`flip_outcome` over :func:`flip_sites` of every test vector in ``folder``; per vector the
    format version and the count of each outcome."""
    report = {}
    for path in sorted(Path(folder).glob("*.vhma")):
        data = path.read_bytes()
        expected = np.load(path.with_name(path.stem + ".expected.npz"))
        counts = {"refused": 0, "within": 0, "outside": 0}
        for site in flip_sites(data, stride, sample, seed):
            counts[flip_outcome(data, site, expected["source"], expected["frames"])] += 1
        version = "{}.{}".format(*struct.unpack_from("<HH", data, 8))
        report[path.stem] = {"version": version, **counts}
    return report


# ---- the encoder's readers: npz, OBJ (file and folder), glTF, landmark JSON ----------------------------
#
# A reader input travels through the engines as bytes: ``b"<kind>:" + payload``, with ``kind`` one of
# :data:`READER_KINDS`. An OBJ folder's payload is its files joined by NUL bytes, each ``name\n`` then its
# contents. :func:`read_everything` writes the input to a scratch folder and reads it as the encoder does
# (:func:`vhma.io.registry.load_sequence`, then the encoder's input checks); a landmark file is loaded,
# validated and resolved on a small tube.

#: reader input kinds: file extension (``objs``: a folder of OBJ frames)
READER_KINDS = {"npz": ".npz", "obj": ".obj", "objs": "/", "gltf": ".gltf", "glb": ".glb", "landmarks": ".json"}
_EXT_KINDS = {".npz": "npz", ".obj": "obj", ".gltf": "gltf", ".glb": "glb", ".json": "landmarks"}
_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]")
#: mutated reader inputs stay below this size (the readers' size limits are tested on their own)
MAX_READER_INPUT = 1 << 20


def pack_reader_input(kind: str, payload: bytes | list[tuple[str, bytes]]) -> bytes:
    """``kind`` and the file's bytes (or, for ``objs``, ``[(name, bytes), ...]``) as one fuzz input."""
    if kind not in READER_KINDS:
        raise ValueError(f"unknown reader kind {kind!r}")
    if kind == "objs":
        payload = b"\0".join(name.encode() + b"\n" + data for name, data in payload)
    return kind.encode() + b":" + payload


def unpack_reader_input(data: bytes) -> tuple[str, bytes | list[tuple[str, bytes]]] | None:
    """The inverse of :func:`pack_reader_input`; None when ``data`` names no known kind."""
    head, sep, payload = bytes(data[:16]).partition(b":")
    kind = head.decode("ascii", "replace")
    if not sep or kind not in READER_KINDS:
        return None
    payload = bytes(data[len(head) + 1:])
    if kind != "objs":
        return kind, payload
    files = []
    for i, entry in enumerate(payload.split(b"\0")):
        name, _, body = entry.partition(b"\n")
        name = _SAFE_NAME.sub("_", name.decode("utf-8", "replace"))[:48].lstrip(".") or f"frame_{i}"
        if not name.lower().endswith((".obj", ".off")):
            name += ".obj"
        files.append((name, body))
    return kind, files


def _tiny_tube(n_frames: int = 3):
    from vhma.synthetic import bending_tube

    return bending_tube(n_frames=n_frames, rings=4, segments=6)


_LANDMARK_SHAPE = None


def _landmark_shape():
    """The shape landmark inputs are validated and resolved on: a closed tube of 26 points."""
    global _LANDMARK_SHAPE
    if _LANDMARK_SHAPE is None:
        from vhma.retarget.landmarks import Shape

        seq = _tiny_tube(1)
        _LANDMARK_SHAPE = Shape(seq.reference, seq.faces)
    return _LANDMARK_SHAPE


def _skinned_gltf() -> dict:
    """A hand-made skinned, animated glTF (one quad on two joints, the second rotating), data URI buffer."""
    import base64

    pos = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint16)
    joints = np.array([[0, 1, 0, 0]] * 4, np.uint8)
    weights = np.array([[1, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 1, 0, 0], [0.25, 0.75, 0, 0]], np.float32)
    ibm = np.stack([np.eye(4), np.eye(4)]).astype(np.float32)
    ibm[1, 3, 1] = -0.5  # column-major: translation of the second joint's inverse bind matrix
    times = np.array([0.0, 0.5, 1.0], np.float32)
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[0, 0, 0, 1], [0, 0, s, c], [0, 0, 0, 1]], np.float32)
    blocks = [pos, idx, joints, weights, ibm, times, rot]
    data, views, offset = b"", [], 0
    for b in blocks:
        raw = b.tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(raw)})
        pad = (-len(raw)) % 4
        data += raw + b"\0" * pad
        offset += len(raw) + pad
    acc = [
        {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
        {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"},
        {"bufferView": 2, "componentType": 5121, "count": 4, "type": "VEC4"},
        {"bufferView": 3, "componentType": 5126, "count": 4, "type": "VEC4"},
        {"bufferView": 4, "componentType": 5126, "count": 2, "type": "MAT4"},
        {"bufferView": 5, "componentType": 5126, "count": 3, "type": "SCALAR", "min": [0], "max": [1]},
        {"bufferView": 6, "componentType": 5126, "count": 3, "type": "VEC4"},
    ]
    return {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0, "skin": 0}, {"children": [2], "translation": [0, 0, 0]},
                  {"translation": [0, 0.5, 0], "rotation": [0, 0, 0, 1], "scale": [1, 1, 1]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "JOINTS_0": 2, "WEIGHTS_0": 3}, "indices": 1}]}],
        "skins": [{"joints": [1, 2], "inverseBindMatrices": 4}],
        "animations": [{"channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}}],
                        "samplers": [{"input": 5, "output": 6, "interpolation": "LINEAR"}]}],
        "accessors": acc,
        "bufferViews": views,
        "buffers": [{"byteLength": len(data),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()}],
    }


def _has_pygltflib() -> bool:
    try:
        import pygltflib  # noqa: F401
    except ImportError:
        return False
    return True


def reader_seed_files() -> dict[str, bytes]:
    """Small valid inputs for every reader, packed (:func:`pack_reader_input`), by name.

    ``npz-mesh`` (faces, metadata), ``npz-polygons`` (quads, components, a separate reference),
    ``npz-tets``, ``obj-triangles``, ``obj-quads``, ``objs`` (three frames and ``reference.obj``),
    ``gltf-morph`` / ``glb-morph`` (vhma's writer: morph targets, an animation), ``gltf-skin`` /
    ``glb-skin`` (a skinned quad, node hierarchy, rotation channel) and ``landmarks`` (pairs of points
    and vertices, a segment, fixed entries). Each is a few hundred bytes to a few KB. The glTF seeds
    need pygltflib and are left out without it.
    """
    from vhma.io.registry import save_sequence
    from vhma.synthetic import twisting_blocks

    tube = _tiny_tube()
    quads = [[0, 1, 2, 3], [1, 4, 5, 2], [3, 2, 5, 6, 7]]
    qpts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0.5], [1, 2, 0], [0, 2, 0]], float)
    qseq = vhma.Sequence(np.stack([qpts, qpts * 1.1]), reference=qpts + 0.01, components=np.array([0, 4, 8]),
                         polygons=(np.concatenate(quads), np.array([0, 4, 8, 13])), fps=25.0)
    tets = vhma.Sequence(np.stack([np.eye(4, 3), np.eye(4, 3) * 1.2]), tets=np.array([[0, 1, 2, 3]]))
    blocks = twisting_blocks(2)
    out: dict[str, bytes] = {}
    with tempfile.TemporaryDirectory(prefix="vhma-fuzz-readers-") as tmp:
        folder = Path(tmp)

        def saved(seq, name):
            save_sequence(seq, folder / name)
            return (folder / name).read_bytes()

        out["npz-mesh"] = pack_reader_input("npz", saved(tube, "mesh.npz"))
        out["npz-polygons"] = pack_reader_input("npz", saved(qseq, "poly.npz"))
        out["npz-tets"] = pack_reader_input("npz", saved(tets, "tets.npz"))
        out["obj-triangles"] = pack_reader_input("obj", saved(tube.replace(frames=tube.frames[:1], reference=None),
                                                               "tri.obj"))
        out["obj-quads"] = pack_reader_input("obj", saved(qseq.replace(frames=qseq.frames[:1], reference=None,
                                                                       components=None), "quads.obj"))
        save_sequence(tube.replace(reference=tube.reference * 0.99), f"{folder / 'frames'}/")
        files = sorted((p.name, p.read_bytes()) for p in (folder / "frames").iterdir())
        out["objs"] = pack_reader_input("objs", files)
        if _has_pygltflib():
            out["gltf-morph"] = pack_reader_input("gltf", saved(blocks, "blocks.gltf"))
            out["glb-morph"] = pack_reader_input("glb", saved(tube, "tube.glb"))
            skin = _skinned_gltf()
            out["gltf-skin"] = pack_reader_input("gltf", json.dumps(skin).encode())
            out["glb-skin"] = pack_reader_input("glb", _gltf_to_glb(skin))
    pts = tube.reference
    out["landmarks"] = pack_reader_input("landmarks", json.dumps({
        "version": 1,
        "pairs": [{"source": [0.0, 0.0, 0.3], "target": [0.0, 0.0, 0.4], "name": "hip", "weight": 2.0},
                  {"source_vertex": 7, "target_vertex": 8}, {"source": [0.05, 0.0, 1.0], "target_vertex": 13}],
        "segments": [{"source": [[0, 0, 1.2], [0, 0, 1.8]], "target": [[0, 0, 1.1], [0, 0.02, 1.7]], "samples": 3}],
        "anchor": 1,
        "fixed": [0, {"pair": 2}, {"target": pts[:, :].mean(0).tolist()}, {"target_vertex": 20}],
        "index_base": 0,
    }).encode())
    return out


def _gltf_to_glb(doc: dict, blob: bytes | None = None) -> bytes:
    """A binary glTF of ``doc``: its first buffer's data URI moved into the BIN chunk (or ``blob``)."""
    import base64

    doc = json.loads(json.dumps(doc))
    buffers = doc.get("buffers") or []
    if blob is None and buffers and str(buffers[0].get("uri", "")).startswith("data:"):
        blob = base64.b64decode(buffers[0].pop("uri").split(",", 1)[1])
    return _glb_bytes(json.dumps(doc).encode(), blob)


def _glb_bytes(text: bytes, blob: bytes | None) -> bytes:
    """Assemble a GLB container (lengths and padding made consistent) from a JSON chunk and a BIN chunk."""
    text += b" " * ((-len(text)) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text
    if blob is not None:
        blob += b"\0" * ((-len(blob)) % 4)
        body += struct.pack("<I4s", len(blob), b"BIN\0") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _split_glb(data: bytes) -> tuple[bytes, bytes | None] | None:
    """``(JSON text, BIN blob or None)`` of a GLB container, or None where its chunks do not parse."""
    if len(data) < 20 or data[:4] != b"glTF":
        return None
    pos, text, blob = 12, None, None
    while pos + 8 <= len(data):
        length, kind = struct.unpack_from("<I4s", data, pos)
        chunk = data[pos + 8: pos + 8 + length]
        if kind == b"JSON" and text is None:
            text = chunk
        elif kind == b"BIN\0" and blob is None:
            blob = chunk
        pos += 8 + length
    return None if text is None else (text, blob)


# ---- reader mutators ------------------------------------------------------------------------------------

#: values a JSON mutation writes: boundaries, wrong types, hostile URIs and nesting, big lists
_JSON_VALUES = (0, -1, 1, 2, 3, 4, 255, 256, 65535, 2**31 - 1, 2**31, 2**32 + 1, 2**53 + 1, 2**63, 10**12, -10**12,
                10**400, 0.5, -0.0, 1e-308, 1e308, -1e308, float("nan"), float("inf"), float("-inf"), True, False,
                None, "", "x", "SCALAR", "VEC3", "VEC4", "MAT4", "STEP", "LINEAR", "CUBICSPLINE", "rotation",
                "translation", "scale", "weights", "POSITION", "/dev/zero", "/proc/self/mem", "/etc/hostname",
                "../../../../../../etc/hostname", "input.bin", "data:,", "data:application/octet-stream;base64,AAAA",
                "data:application/octet-stream;base64,!!", "ray", "none", [], {}, [0, 0, 0], [[0, 0, 0], [1, 1, 1]],
                [float("nan")] * 3, [1e308] * 3, [0] * 16)
_GLTF_COMPONENT_TYPES = (5120, 5121, 5122, 5123, 5125, 5126, 5124, 5130)


def _json_nodes(doc, limit: int = 4000) -> list[tuple[object, object]]:
    """``(container, key)`` of every value in ``doc`` (breadth first, at most ``limit``)."""
    out, queue = [], [doc]
    while queue and len(out) < limit:
        node = queue.pop(0)
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, value in items:
            out.append((node, key))
            if isinstance(value, dict | list):
                queue.append(value)
    return out


def _interesting_json(rng: random.Random):
    r = rng.random()
    if r < 0.08:  # deep nesting
        value: object = 0
        for _ in range(rng.choice((20, 200, 2000))):
            value = [value]
        return value
    if r < 0.14:  # a long list
        return [rng.choice((0, 1.5, [0, 0, 0], {"source": [0, 0, 0], "target": [0, 0, 1]}))] * rng.choice((100, 5000))
    if r < 0.2:
        return rng.choice(_GLTF_COMPONENT_TYPES)
    if r < 0.3:
        return rng.randint(-3, 40)
    return rng.choice(_JSON_VALUES)


def mutate_json(doc, rng: random.Random):
    """One structural change to a JSON document (in place where possible; returns the document)."""
    nodes = _json_nodes(doc)
    if not nodes:
        return _interesting_json(rng) if rng.random() < 0.5 else doc
    container, key = rng.choice(nodes)
    value = container[key]
    op = rng.randrange(8)
    if op <= 2:  # replace by an interesting value
        container[key] = _interesting_json(rng)
    elif op == 3 and isinstance(container, dict):  # drop a key
        del container[key]
    elif op == 3:
        container.pop(key)
    elif op == 4 and isinstance(value, list) and value:  # duplicate, drop or reorder list items
        choice = rng.randrange(3)
        if choice == 0:
            value.insert(rng.randrange(len(value) + 1), json.loads(json.dumps(rng.choice(value))))
        elif choice == 1:
            value.pop(rng.randrange(len(value)))
        else:
            rng.shuffle(value)
    elif op == 5 and isinstance(value, int | float) and not isinstance(value, bool):  # nudge a number
        container[key] = rng.choice((value + 1, value - 1, value * 2, -value, value * 1e6, value / 3, int(value) ** 2))
    elif op == 6 and isinstance(container, dict):  # an unexpected extra key
        container[rng.choice(("extras", "extensions", "sparse", "byteStride", "normalized", "targets", "matrix",
                              "weights", "children", "uri", "zzz"))] = _interesting_json(rng)
    else:  # copy another node's value here (indices of another kind, a subtree)
        other_container, other_key = rng.choice(nodes)
        container[key] = json.loads(json.dumps(other_container[other_key]))
    return doc


def _dumps(doc) -> bytes:
    try:
        return json.dumps(doc).encode()
    except (RecursionError, ValueError, TypeError):
        return b"{}"


def _mutate_npz(data: bytes, rng: random.Random) -> bytes:
    """An npz whose arrays (values, dtypes, shapes, keys) or ``.npy`` headers changed, in a valid zip."""
    import io
    import zipfile

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = {name: zf.read(name) for name in zf.namelist()}
    except Exception:  # noqa: BLE001 - an already damaged zip: damage it further
        return rng.choice(_PAYLOAD_MUTATORS)(data, rng)
    if not members:
        return data
    op = rng.randrange(9)
    if op == 8:  # a bare .npy where an archive belongs
        return members[rng.choice(sorted(members))]
    if op <= 2:  # the .npy header of one member: shape, dtype or order rewritten
        name = rng.choice(sorted(members))
        raw = members[name]
        m = re.match(rb"\x93NUMPY(.)(.)", raw)
        if m:
            hlen_size = 2 if raw[6] == 1 else 4
            hlen = int.from_bytes(raw[8: 8 + hlen_size], "little")
            header = raw[8 + hlen_size: 8 + hlen_size + hlen].decode("latin1")
            body = raw[8 + hlen_size + hlen:]
            choice = rng.randrange(4)
            if choice == 0:
                shape = rng.choice(("(1099511627776,)", "(0,)", "(0, 3)", "(4294967296, 3)", "(3, 1, 3)", "()",
                                    "(2, 2, 2, 2)", "(-1, 3)", "(99999999999, 99999999999, 3)", "(3,)"))
                header = re.sub(r"'shape': \([^)]*\)", f"'shape': {shape}", header)
            elif choice == 1:
                descr = rng.choice(("'<f4'", "'<f2'", "'<i8'", "'|u1'", "'|b1'", "'<c16'", "'<U7'", "'|S3'",
                                    "'|V8'", "'>f8'", "'<M8[s]'", "'O'", "[('a', '<f8')]", "'<f16'", "'zz'"))
                header = re.sub(r"'descr': [^,]*,", f"'descr': {descr},", header)
            elif choice == 2:
                header = header.replace("False", "True") if "False" in header else header.replace("True", "False")
            else:
                body = body[: rng.randrange(len(body) + 1)] if rng.random() < 0.6 else body + rng.randbytes(64)
            header = header.rstrip()
            total = 8 + hlen_size + len(header) + 1
            header += " " * ((-total) % 64) + "\n"
            members[name] = raw[:8] + len(header).to_bytes(hlen_size, "little") + header.encode("latin1") + body
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", rng.choice((zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED))) as zf:
            for name, raw in members.items():
                zf.writestr(name, raw)
        return buf.getvalue()
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: np.asarray(npz[k]) for k in npz.files}
    except Exception:  # noqa: BLE001
        return data
    keys = sorted(arrays)
    change = rng.randrange(7)
    key = rng.choice(keys)
    a = arrays[key]
    if change == 0:  # another dtype
        try:
            arrays[key] = a.astype(rng.choice(("<f4", "<f2", "<i8", "<i4", "|u1", "|b1", "<c16", "<U5", "|S3")))
        except (ValueError, TypeError, OverflowError):
            pass
    elif change == 1:  # another shape
        flat = a.reshape(-1)
        arrays[key] = rng.choice((flat, flat[: max(0, flat.size - 1)], flat[None], a[..., :2] if a.ndim else flat,
                                  np.swapaxes(a, 0, -1) if a.ndim > 1 else flat, np.zeros((0,) + a.shape[1:], a.dtype),
                                  np.concatenate([a, a]) if a.ndim else flat))
    elif change == 2 and a.size and a.dtype.kind in "fiu":  # hostile values
        b = a.astype(np.float64 if a.dtype.kind == "f" else np.int64).copy()
        flat = b.reshape(-1)
        i = rng.randrange(flat.size)
        flat[i] = rng.choice((np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-320, 0.0)) if b.dtype.kind == "f" else \
            rng.choice((-1, -2**63, 2**63 - 1, 2**31, 10**9, 0))
        arrays[key] = b
    elif change == 3:  # drop an array
        if len(arrays) > 1:
            del arrays[key]
    elif change == 4:  # add one the reader knows
        m = int(arrays["frames"].shape[1]) if "frames" in arrays and arrays["frames"].ndim == 3 else 8
        extra = rng.choice(("faces", "tets", "polygon_indices", "polygon_offsets", "components", "fps", "metadata",
                            "reference", "frames"))
        arrays[extra] = {
            "faces": np.array([[0, 1, m]]), "tets": np.array([[0, 1, 2, 3]] * 2),
            "polygon_indices": np.arange(5) % max(m, 1), "polygon_offsets": np.array([0, 2, 5]),
            "components": np.array([0, m // 2, m]), "fps": np.array(rng.choice((0.0, -1.0, np.nan, 1e300, 24.0))),
            "metadata": np.array(rng.choice(('{"a": 1}', "[1, 2]", "not json", "[" * 5000 + "]" * 5000,
                                             '{"a": ' * 3000 + "1" + "}" * 3000, "1" * 5000))),
            "reference": np.zeros((m + 1, 3)), "frames": np.zeros((2, m, 3)),
        }[extra]
    elif change == 5:  # rename a key
        arrays[rng.choice(("frames", "reference", "faces", "zzz"))] = arrays.pop(key)
    else:  # many frames of few points, or a scalar where an array belongs
        arrays[key] = rng.choice((np.zeros((5000, 1, 3)), np.array(3.0), np.array("text"), np.zeros((1, 1, 1, 3))))
    buf = io.BytesIO()
    try:
        (np.savez_compressed if rng.random() < 0.5 else np.savez)(buf, **arrays)
    except (ValueError, TypeError):
        return data
    return buf.getvalue()


_OBJ_TOKENS = (b"nan", b"inf", b"-inf", b"1e309", b"-1e309", b"0", b"-0", b"-1", b"1", b"2147483648",
               b"9223372036854775808", b"99999999999999999999", b"1/2/3", b"1//1", b"//", b"/", b"0x10", b"1e",
               b"+", b"-", b".", b"1e-400", b"3.4e38", b"\xd9\xa1", b"", b"1,5")
_OBJ_LINES = (b"v 1 2", b"v 1 2 3 4", b"v 1 2 3 0.5 0.5 0.5", b"v", b"f 1", b"f 1 2", b"f 1 2 3 4 5 6 7 8",
              b"f 0 1 2", b"f -1 -2 -3", b"f 1/1/1 2//2 3/3", b"f 1 1 1", b"vt 0 0", b"vn 0 0 1", b"o part",
              b"g g1", b"s off", b"usemtl m", b"mtllib ../../../../etc/hostname", b"f\t1\t2\t3", b"v\t0\t0\t0",
              b"#", b"f 1 2 3 ", b"f  1  2  3", b"v 1e308 1e308 1e308",
              b"f " + b" ".join(b"%d" % (i + 1) for i in range(200)))


def _mutate_obj_text(data: bytes, rng: random.Random) -> bytes:
    """Line and token edits of OBJ text (numbers replaced, records added, dropped, duplicated, swapped)."""
    lines = data.split(b"\n")
    op = rng.randrange(7)
    i = rng.randrange(len(lines))
    if op <= 1:  # a token replaced by an interesting one
        tokens = lines[i].split(b" ")
        if len(tokens) > 1:
            tokens[rng.randrange(1, len(tokens))] = rng.choice(_OBJ_TOKENS)
            lines[i] = b" ".join(tokens)
    elif op == 2:
        lines.insert(i, rng.choice(_OBJ_LINES))
    elif op == 3 and len(lines) > 1:
        del lines[i]
    elif op == 4:
        lines.insert(i, lines[rng.randrange(len(lines))])
    elif op == 5:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
    else:  # a record kind changed (v <-> f <-> vt), or CR line ends
        if lines[i][:2] in (b"v ", b"f "):
            lines[i] = rng.choice((b"f ", b"v ", b"vt ", b"vn ")) + lines[i][2:]
        else:
            return data.replace(b"\n", b"\r\n")
    return b"\n".join(lines)


def _mutate_objs(files: list[tuple[str, bytes]], rng: random.Random) -> list[tuple[str, bytes]]:
    files = list(files)
    op = rng.randrange(6)
    i = rng.randrange(len(files))
    if op <= 2:
        files[i] = (files[i][0], _mutate_obj_text(files[i][1], rng))
    elif op == 3 and len(files) > 1:
        del files[i]
    elif op == 4:
        files.insert(i, (f"frame_{rng.randrange(100)}.obj", files[rng.randrange(len(files))][1]))
    else:  # names: another reference candidate, an OFF file, a name that sorts first
        files[i] = (rng.choice(("reference.obj", "cat-reference.obj", "x_reference.obj", "frame.off", "0.obj",
                                "frame_10.obj", "frame_2.obj")), files[i][1])
    return files


def _mutate_gltf_doc(text: bytes, rng: random.Random) -> bytes:
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        return rng.choice(_PAYLOAD_MUTATORS)(text, rng)
    return _dumps(mutate_json(doc, rng))


def _mutate_buffer(blob: bytes, rng: random.Random) -> bytes:
    """Binary buffer damage: raw edits, or a float32 at an aligned offset set to a hostile value."""
    if blob and len(blob) >= 4 and rng.random() < 0.5:
        i = 4 * rng.randrange(len(blob) // 4)
        value = rng.choice((float("nan"), float("inf"), -float("inf"), 3.4e38, -3.4e38, 1e-45, 0.0, 1e10))
        return blob[:i] + struct.pack("<f", value) + blob[i + 4:]
    return rng.choice(_PAYLOAD_MUTATORS)(blob, rng)


def _mutate_gltf(data: bytes, rng: random.Random) -> bytes:
    import base64

    try:
        doc = json.loads(data)
        uri = doc["buffers"][0]["uri"]
    except (ValueError, RecursionError, KeyError, IndexError, TypeError):
        return _mutate_gltf_doc(data, rng)
    if rng.random() < 0.3 and isinstance(uri, str) and uri.startswith("data:"):  # the embedded buffer's bytes
        try:
            blob = base64.b64decode(uri.split(",", 1)[1])
        except ValueError:
            return _mutate_gltf_doc(data, rng)
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
            _mutate_buffer(blob, rng)).decode()
        return _dumps(doc)
    return _dumps(mutate_json(doc, rng))


def _mutate_glb(data: bytes, rng: random.Random) -> bytes:
    parts = _split_glb(data)
    if parts is None or rng.random() < 0.1:
        return rng.choice(_PAYLOAD_MUTATORS)(data, rng)  # container damage
    text, blob = parts
    if blob is not None and rng.random() < 0.35:
        return _glb_bytes(text, _mutate_buffer(blob, rng))
    return _glb_bytes(_mutate_gltf_doc(text, rng), blob)


def _mutate_landmarks(data: bytes, rng: random.Random) -> bytes:
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError):
        return rng.choice(_PAYLOAD_MUTATORS)(data, rng)
    if rng.random() < 0.1 and isinstance(doc, dict):  # landmark-specific totals
        key = rng.choice(("pairs", "segments", "fixed"))
        items = doc.get(key) or [0]
        if isinstance(items, list):
            k = min(rng.choice((10, 1000, 5000)), max(1, MAX_READER_INPUT // max(len(_dumps(items)), 1)))
            doc[key] = (items * k)[:20000]
        return _dumps(doc)
    return _dumps(mutate_json(doc, rng))


def random_reader_mutation(data: bytes, rng: random.Random) -> bytes:
    """One hostile variant of a packed reader input: structure-aware (a valid zip, GLB container or JSON
    document around the damage) most of the time, raw byte damage otherwise."""
    import warnings

    with warnings.catch_warnings():  # numpy's casts of hostile values are the mutator's business only
        warnings.simplefilter("ignore")
        return _reader_mutation(data, rng)


def _reader_mutation(data: bytes, rng: random.Random) -> bytes:
    unpacked = unpack_reader_input(data)
    if unpacked is None:
        return rng.choice(_PAYLOAD_MUTATORS)(data, rng)
    kind, payload = unpacked
    if kind == "objs":
        return pack_reader_input(kind, _mutate_objs(payload, rng) if payload else [("frame_1.obj", b"v 0 0 0")])
    if not payload:
        return pack_reader_input(kind, rng.randbytes(rng.randint(1, 32)))
    if rng.random() < 0.15:
        if rng.random() < 0.2:
            return pack_reader_input(kind, payload[: rng.randrange(len(payload))])
        return pack_reader_input(kind, rng.choice(_PAYLOAD_MUTATORS)(payload, rng))
    change = {"npz": _mutate_npz, "obj": _mutate_obj_text, "gltf": _mutate_gltf, "glb": _mutate_glb,
              "landmarks": _mutate_landmarks}[kind]
    try:
        out = change(payload, rng)
    except Exception:  # noqa: BLE001 - a mutator tripping over its own damage: damage the bytes instead
        out = rng.choice(_PAYLOAD_MUTATORS)(payload, rng)
    if len(out) > MAX_READER_INPUT:  # stacked copies of subtrees grow without bound: keep inputs small
        out = rng.choice(_PAYLOAD_MUTATORS)(payload, rng)
    return pack_reader_input(kind, out)


# ---- the readers' target ----------------------------------------------------------------------------------

def read_path(path: str | os.PathLike, kind: str | None = None) -> str:
    """Read a file (or OBJ folder) as the encoder reads its inputs; ``"ok"`` or ``"rejected"`` (a
    :class:`VhmaError`). Any other exception propagates: that is a finding.

    A sequence is read by :func:`vhma.io.registry.load_sequence` and put through the encoder's input
    checks (finite, representable coordinates); a landmark file is loaded, validated and resolved on a
    small tube. numpy's RuntimeWarnings (overflow, invalid values) are errors here: on a hostile file a
    warning is an unchecked value.
    """
    import warnings

    from vhma.encoder.pipeline import _check_magnitudes
    from vhma.io.registry import load_sequence
    from vhma.retarget.landmarks import degeneracy, load_landmarks

    path = Path(path)
    kind = kind or ("objs" if path.is_dir() else _EXT_KINDS.get(path.suffix.lower()))
    if kind not in READER_KINDS:
        raise ValueError(f"{path}: not a reader input (.npz, .obj, .gltf, .glb, .json or a folder)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # vhma's own warnings are one line each on the command line
        warnings.simplefilter("error", RuntimeWarning)
        try:
            if kind == "landmarks":
                shape = _landmark_shape()
                lm = load_landmarks(path)
                lm.validate(shape, shape)
                resolved = lm.resolve(shape, shape)
                degeneracy(resolved.source, resolved.target)
                json.dumps(lm.to_dict(), allow_nan=False)
            else:
                seq = load_sequence(path)
                seq.validate_finite()
                _check_magnitudes(seq)
                json.dumps(seq.metadata, default=str)
        except VhmaError:
            return "rejected"
    return "ok"


_SCRATCH: tempfile.TemporaryDirectory | None = None


def _scratch() -> Path:
    global _SCRATCH
    if _SCRATCH is None:
        _SCRATCH = tempfile.TemporaryDirectory(prefix="vhma-fuzz-read-")
    return Path(_SCRATCH.name)


def write_reader_input(data: bytes, folder: Path, stem: str = "input") -> tuple[Path, str]:
    """Write a packed reader input under ``folder`` as the file (or OBJ folder) it stands for."""
    unpacked = unpack_reader_input(data)
    if unpacked is None:
        raise ValueError("not a packed reader input")
    kind, payload = unpacked
    if kind == "objs":
        target = folder / stem
        target.mkdir(parents=True, exist_ok=True)
        for name, body in payload:
            (target / name).write_bytes(body)
        return target, kind
    target = folder / f"{stem}{READER_KINDS[kind]}"
    target.write_bytes(payload)
    return target, kind


def read_everything(data: bytes) -> str:
    """Write a packed reader input to a scratch folder and read it (:func:`read_path`); ``"skipped"`` for
    bytes that name no reader kind."""
    import shutil

    if unpack_reader_input(data) is None:
        return "skipped"
    folder = _scratch()
    for entry in folder.iterdir():
        shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    path, kind = write_reader_input(data, folder)
    return read_path(path, kind)


def save_reader_finding(data: bytes, kind: str, folder: Path) -> Path:
    """Write a reader finding as ``finding-<kind>-<sha>.<ext>`` (an OBJ folder: a folder of that name)."""
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"finding-{kind}-{hashlib.sha256(data).hexdigest()[:12]}"
    if unpack_reader_input(data) is None:
        path = folder / f"{stem}.bin"
        path.write_bytes(data)
        return path
    existing = [p for p in folder.glob(stem + "*")]
    if existing:
        return existing[0]
    return write_reader_input(data, folder, stem)[0]


def replay_readers(folder: Path) -> list[tuple[str, str]]:
    """Outcome of every reader input under ``folder`` (files by extension, sub-folders as OBJ folders)."""
    results = []
    for path in sorted(Path(folder).iterdir()):
        if path.name == "fuzz-stats.json" or not (path.is_dir() or path.suffix.lower() in _EXT_KINDS):
            continue
        try:
            results.append((path.name, read_path(path)))
        except Exception as exc:
            results.append((path.name, f"error: {type(exc).__name__}: {exc}"))
    return results


# ---- engines ---------------------------------------------------------------------------------------

def _peak_rss_mb(who: int = resource.RUSAGE_SELF) -> float:
    """Peak resident set size in MiB (``ru_maxrss``, KiB on Linux) of this process or its waited children."""
    return resource.getrusage(who).ru_maxrss / 1024.0


#: the two fuzz targets: the function an input goes through, how a finding is saved, the default time
#: budget per input (seconds) and how the slowest input is written
TARGETS = {
    "decoder": {"run": "decode_everything", "save": "save_finding", "max_seconds": 5.0},
    "readers": {"run": "read_everything", "save": "save_reader_finding", "max_seconds": 2.0},
}


class _Stats:
    """Runs inputs through a target and keeps the score: outcomes, findings, the slowest input, peak RSS.

    A finding is an exception that is not a :class:`VhmaError`, an input slower than ``max_seconds``
    (wall time, confirmed by a second run so a busy machine does not raise false alarms), or an input
    during which the process's peak RSS rose more than ``max_rss_mb`` above its level at the start.
    """

    def __init__(self, out: Path, target: str = "decoder", max_seconds: float | None = None,
                 max_rss_mb: float | None = 500.0) -> None:
        self.out = out
        self.target = target
        spec = TARGETS[target]
        self.run = globals()[spec["run"]]
        self.save = globals()[spec["save"]]
        self.max_seconds = float(spec["max_seconds"] if max_seconds is None else max_seconds)
        self.max_rss_mb = max_rss_mb
        self.tried = 0
        self.outcomes: dict[str, int] = {"ok": 0, "rejected": 0}
        self.findings: list[str] = []
        self.slowest = 0.0
        self.slowest_input: bytes | None = None
        self.rss_start = _peak_rss_mb()
        self.memory_flagged = False
        self.t0 = time.time()

    def _timed(self, data: bytes) -> tuple[str, float]:
        t = time.perf_counter()
        try:
            outcome = self.run(data)
        except Exception as exc:  # a finding: anything but a VhmaError
            kind = type(exc).__name__
            path = self.save(data, kind, self.out)
            self.findings.append(f"{path.name}: {kind}: {' '.join(str(exc).split())[:200]}")
            outcome = "finding"
        return outcome, time.perf_counter() - t

    def record(self, data: bytes) -> None:
        self.tried += 1
        outcome, dt = self._timed(data)
        if dt > self.max_seconds and outcome != "finding":
            again = time.perf_counter()
            self.run(data)
            dt = min(dt, time.perf_counter() - again)
            if dt > self.max_seconds:
                path = self.save(data, "slow", self.out)
                self.findings.append(f"{path.name}: took {dt:.1f} s")
        if dt > self.slowest:
            self.slowest, self.slowest_input = dt, bytes(data)
        if self.max_rss_mb is not None and not self.memory_flagged:
            rise = _peak_rss_mb() - self.rss_start
            if rise > self.max_rss_mb:
                self.memory_flagged = True
                path = self.save(data, "memory", self.out)
                self.findings.append(f"{path.name}: peak RSS rose {rise:.0f} MiB (budget {self.max_rss_mb:.0f})")
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        if self.tried % 2000 == 0:
            self.dump()

    def _describe_slowest(self) -> dict | None:
        data = self.slowest_input
        if data is None:
            return None
        kind = "vhma"
        if self.target == "readers":
            unpacked = unpack_reader_input(data)
            kind = unpacked[0] if unpacked else "unknown"
        return {"kind": kind, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()[:12],
                "seconds": round(self.slowest, 4)}

    def _save_slowest(self) -> str | None:
        """Write the slowest input so far as ``slowest-input.<ext>`` (an OBJ folder: ``slowest-input/``)."""
        import shutil

        if self.slowest_input is None:
            return None
        for old in self.out.glob("slowest-input*"):
            shutil.rmtree(old) if old.is_dir() else old.unlink()
        if self.target == "readers" and unpack_reader_input(self.slowest_input) is not None:
            return write_reader_input(self.slowest_input, self.out, "slowest-input")[0].name
        path = self.out / ("slowest-input.vhma" if self.target == "decoder" else "slowest-input.bin")
        path.write_bytes(self.slowest_input)
        return path.name

    def dump(self) -> dict:
        slowest = self._describe_slowest()
        if slowest is not None:
            slowest["file"] = self._save_slowest()
        doc = {"target": self.target, "inputs_tried": self.tried, "outcomes": self.outcomes,
               "findings": sorted(set(self.findings)), "slowest_seconds": round(self.slowest, 3),
               "slowest_input": slowest, "peak_rss_mb": round(_peak_rss_mb(), 1),
               "rss_at_start_mb": round(self.rss_start, 1),
               "peak_rss_children_mb": round(_peak_rss_mb(resource.RUSAGE_CHILDREN), 1),
               "max_seconds": self.max_seconds, "max_rss_rise_mb": self.max_rss_mb,
               "elapsed_seconds": round(time.time() - self.t0, 1)}
        (self.out / "fuzz-stats.json").write_text(json.dumps(doc, indent=2) + "\n")
        return doc


def _mutator(target: str) -> Callable[[bytes, random.Random], bytes]:
    return random_reader_mutation if target == "readers" else random_mutation


def run_random(seeds: list[bytes], seconds: float, stats: _Stats, seed: int = 0, max_inputs: int | None = None) -> None:
    """Plain random mutation of the seed files (one to four stacked mutations), for ``seconds`` or until
    ``max_inputs`` inputs have run."""
    rng = random.Random(seed)
    mutate = _mutator(stats.target)
    shortest = HEADER_SIZE if stats.target == "decoder" else 4
    deadline = time.time() + seconds
    while time.time() < deadline and (max_inputs is None or stats.tried < max_inputs):
        data = rng.choice(seeds)
        for _ in range(rng.randint(1, 4)):
            data = mutate(data, rng)
            if len(data) < shortest:
                break
        stats.record(data)


def run_hypothesis(seeds: list[bytes], examples: int, stats: _Stats) -> None:
    """Hypothesis-driven mutations (shrinks nothing: every example is recorded by :class:`_Stats`)."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    mutate = _mutator(stats.target)

    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(seeds), st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=4))
    def target(seed_file: bytes, rng_seeds: list[int]) -> None:
        data = seed_file
        for s in rng_seeds:
            data = mutate(data, random.Random(s))
        stats.record(data)

    target()


def run_atheris(seeds: list[bytes], seconds: int, stats: _Stats, workdir: Path) -> None:
    """Coverage-guided run with atheris/libFuzzer; the custom mutator re-CRCs most mutants."""
    import atheris

    corpus = workdir / "corpus"
    corpus.mkdir(parents=True, exist_ok=True)
    for i, s in enumerate(seeds):
        (corpus / f"seed-{i}.vhma").write_bytes(s)
    readers = stats.target == "readers"
    mutate = _mutator(stats.target)

    def one_input(data: bytes) -> None:
        stats.record(data)

    def mutator(data: bytes, max_size: int, seed: int) -> bytes:
        rng = random.Random(seed)
        usable = unpack_reader_input(data) is not None if readers else len(data) >= HEADER_SIZE
        if rng.random() < (0.7 if readers else 0.4):
            out = mutate(data if usable else rng.choice(seeds), rng)
        else:
            out = atheris.Mutate(data, max_size)
            if readers and unpack_reader_input(out) is None:  # keep the kind tag: re-prefix the damage
                tag = data.partition(b":")[0] if usable else rng.choice(seeds).partition(b":")[0]
                out = tag + b":" + out
            elif not readers and rng.random() < 0.8:
                out = fix_crcs(out)
        return out[:max_size]


    # the vhma modules are already imported (the seeds were encoded): instrument their code in place
    for name, module in list(sys.modules.items()):
        if name.startswith("vhma.") and not name.startswith(("vhma.bench", "vhma.cli")):
            for obj in list(vars(module).values()):
                if getattr(obj, "__module__", None) != name:
                    continue
                if isinstance(obj, type):
                    for attr, member in list(vars(obj).items()):
                        if callable(member) and hasattr(member, "__code__"):
                            setattr(obj, attr, atheris.instrument_func(member))
                elif callable(obj) and hasattr(obj, "__code__"):
                    setattr(module, obj.__name__, atheris.instrument_func(obj))
    argv = [sys.argv[0], str(corpus), f"-max_total_time={int(seconds)}", "-timeout=20", "-rss_limit_mb=3072",
            f"-max_len={262144 if readers else 65536}", "-print_final_stats=1", f"-artifact_prefix={stats.out}/"]
    atheris.Setup(argv, one_input, custom_mutator=mutator)
    try:
        atheris.Fuzz()
    finally:
        stats.dump()


def replay(folder: Path) -> list[tuple[str, str]]:
    """Outcome of every ``*.vhma`` under ``folder``: ``(name, "ok" | "rejected" | "error: ...")``."""
    results = []
    for path in sorted(folder.glob("*.vhma")):
        try:
            results.append((path.name, decode_everything(path.read_bytes())))
        except Exception as exc:
            results.append((path.name, f"error: {type(exc).__name__}: {exc}"))
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vhma.bench.fuzz", description=__doc__.splitlines()[0])
    parser.add_argument("--target", choices=tuple(TARGETS), default="decoder",
                        help="decoder (default): .vhma files; readers: the encoder's inputs (npz, OBJ file and "
                             "folder, glTF/GLB, landmark JSON)")
    parser.add_argument("--engine", choices=("auto", "atheris", "hypothesis", "random"), default="auto")
    parser.add_argument("--seconds", type=float, default=float(os.environ.get("VHMA_FUZZ_SECONDS", 300)))
    parser.add_argument("--examples", type=int, default=int(os.environ.get("VHMA_FUZZ_EXAMPLES", 20000)),
                        help="hypothesis example budget")
    parser.add_argument("--inputs", type=int, default=None, metavar="N",
                        help="random engine: stop after N inputs (or at --seconds, whichever comes first)")
    parser.add_argument("--max-seconds", type=float, default=None, metavar="S",
                        help="time budget per input (default: 5 for the decoder, 2 for the readers)")
    parser.add_argument("--max-rss-mb", type=float, default=500.0, metavar="MB",
                        help="memory budget: a rise of the peak RSS by more than this is a finding (default 500)")
    parser.add_argument("--out", default="fuzz-findings", help="folder for findings and fuzz-stats.json")
    parser.add_argument("--replay", metavar="FOLDER", help="replay saved inputs instead of fuzzing")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bit-flips", metavar="FOLDER", nargs="?", const=str(Path(__file__).resolve().parent.parent
                                                                            / "format_spec" / "vectors"),
                        help="single-bit flips behind recomputed CRCs across the test vectors (default folder: "
                             "format_spec/vectors): how many decode to frames outside their stated bound")
    parser.add_argument("--stride", type=int, default=1, help="bit flips: every N-th payload byte")
    parser.add_argument("--sample", type=int, default=None, help="bit flips: N random bits per file instead")
    args = parser.parse_args(argv)
    if args.bit_flips:
        report = bit_flip_sweep(Path(args.bit_flips), args.stride, args.sample, args.seed)
        totals: dict[str, dict[str, int]] = {}
        for name, row in report.items():
            print(f"{name:32s} {row['version']}  refused {row['refused']:6d}  within {row['within']:6d}  "
                  f"outside {row['outside']:6d}")
            t = totals.setdefault(row["version"], {"refused": 0, "within": 0, "outside": 0})
            for k in t:
                t[k] += row[k]
        print(json.dumps({"by_version": totals}, indent=2))
        return 1 if any(row["outside"] for row in report.values() if row["version"] >= "1.3") else 0
    if args.replay:
        bad = 0
        for name, outcome in (replay_readers if args.target == "readers" else replay)(Path(args.replay)):
            print(f"{name}: {outcome}")
            bad += outcome.startswith("error")
        return 1 if bad else 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stats = _Stats(out, args.target, args.max_seconds, args.max_rss_mb)
    seeds = list((reader_seed_files() if args.target == "readers" else seed_files()).values())
    if args.target == "readers":
        for data in seeds:  # warm up: the readers' lazy imports, outside the memory budget
            read_everything(data)
        stats.rss_start = _peak_rss_mb()
    engine = args.engine
    if engine == "auto":
        try:
            import atheris  # noqa: F401

            engine = "atheris"
        except ImportError:
            engine = "hypothesis"
    print(f"fuzzing the {args.target} with {engine}; findings go to {out}/", file=sys.stderr)
    if engine == "atheris":
        with tempfile.TemporaryDirectory(prefix="vhma-fuzz-corpus-") as work:
            run_atheris(seeds, int(args.seconds), stats, Path(work))
    elif engine == "hypothesis":
        run_hypothesis(seeds, args.examples, stats)
    else:
        run_random(seeds, args.seconds, stats, args.seed, args.inputs)
    doc = stats.dump()
    print(json.dumps(doc, indent=2))
    return 1 if doc["findings"] else 0


if __name__ == "__main__":
    sys.exit(main())

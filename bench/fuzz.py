"""Fuzzing the ``.vhma`` decoder: seed files, mutators that keep CRCs valid, one target, a long run.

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

Every finding (an escaping exception, a timeout, an over-budget allocation) is written as
``finding-<kind>-<sha256[:12]>.vhma`` into the output folder, with ``fuzz-stats.json`` (inputs tried,
outcomes, findings). Fix the decoder, then move the file to ``tests/regressions/`` under a name that
says what it found: ``tests/test_fuzz.py`` replays every file there. libFuzzer's own artifacts
(``crash-*``, ``timeout-*``, ``oom-*``: a hard crash, a hang, a memory blow-up) land in the same folder.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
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
    ``residual_model`` with its residual model context-coded); each is a few hundred bytes to 2 KB. Every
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
        }
        for name, (seq, options) in specs.items():
            path = folder / f"{name}.vhma"
            vhma.encode(seq, path, cage=cage, level=3, **options)
            out[name] = path.read_bytes()
    out["context"] = _with_context_coding(out["residual-model"])
    return out


def _with_context_coding(data: bytes) -> bytes:
    """The file with its RBAS re-packed as context blocks (format 1.2; the same model and frames)."""

    f = VhmaFile(data)
    model = f._residual_model
    neighbours = earlier_neighbours(f.n_points, f.faces, f.tets)
    model.context = 1
    return reseal(mutate_chunk(data, "RBAS", lambda _: model.pack(3, neighbours)))


def reseal(data: bytes) -> bytes:
    """A format 1.3 file whose chunks were changed, with every group check recomputed (and GIDX).

    For making seed and test files by chunk surgery; a file of an older version is returned unchanged.
    """
    parsed = split_chunks(data)
    if parsed is None or struct.unpack_from("<HH", data, 8) < GROUP_CHECK_VERSION:
        return data
    header, chunks = parsed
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
    """``chunks`` with the ``GIDX`` offsets and lengths rewritten to point at the ``FGRP`` chunks.

    Lets a mutation change an earlier chunk's length without the frame index giving it away.
    """
    offsets, pos = [], len(header)
    for kind, payload in chunks:
        if kind == b"FGRP":
            offsets.append((pos, len(payload)))
        pos += 12 + len(payload)
    out = []
    for kind, payload in chunks:
        if kind == b"GIDX" and len(payload) == 20 * len(offsets):
            entries = bytearray(payload)
            for g, (offset, length) in enumerate(offsets):
                struct.pack_into("<QI", entries, 20 * g + 8, offset, length)
            payload = bytes(entries)
        out.append((kind, payload))
    return out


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


# ---- engines ---------------------------------------------------------------------------------------

class _Stats:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.tried = 0
        self.outcomes: dict[str, int] = {"ok": 0, "rejected": 0}
        self.findings: list[str] = []
        self.slowest = 0.0
        self.t0 = time.time()

    def record(self, data: bytes) -> None:
        self.tried += 1
        t = time.perf_counter()
        try:
            outcome = decode_everything(data)
        except Exception as exc:  # a finding: anything but a VhmaError
            kind = type(exc).__name__
            path = save_finding(data, kind, self.out)
            self.findings.append(f"{path.name}: {kind}: {str(exc)[:200]}")
            outcome = "finding"
        dt = time.perf_counter() - t
        self.slowest = max(self.slowest, dt)
        if dt > 5.0:
            path = save_finding(data, "slow", self.out)
            self.findings.append(f"{path.name}: took {dt:.1f} s")
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        if self.tried % 2000 == 0:
            self.dump()

    def dump(self) -> dict:
        doc = {"inputs_tried": self.tried, "outcomes": self.outcomes, "findings": sorted(set(self.findings)),
               "slowest_seconds": round(self.slowest, 3), "elapsed_seconds": round(time.time() - self.t0, 1)}
        (self.out / "fuzz-stats.json").write_text(json.dumps(doc, indent=2) + "\n")
        return doc


def run_random(seeds: list[bytes], seconds: float, stats: _Stats, seed: int = 0) -> None:
    """Plain random mutation of the seed files (one to four stacked mutations)."""
    rng = random.Random(seed)
    deadline = time.time() + seconds
    while time.time() < deadline:
        data = rng.choice(seeds)
        for _ in range(rng.randint(1, 4)):
            data = random_mutation(data, rng)
            if len(data) < HEADER_SIZE:
                break
        stats.record(data)


def run_hypothesis(seeds: list[bytes], examples: int, stats: _Stats) -> None:
    """Hypothesis-driven mutations (shrinks nothing: every example is recorded by :class:`_Stats`)."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(seeds), st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=4))
    def target(seed_file: bytes, rng_seeds: list[int]) -> None:
        data = seed_file
        for s in rng_seeds:
            data = random_mutation(data, random.Random(s))
        stats.record(data)

    target()


def run_atheris(seeds: list[bytes], seconds: int, stats: _Stats, workdir: Path) -> None:
    """Coverage-guided run with atheris/libFuzzer; the custom mutator re-CRCs most mutants."""
    import atheris

    corpus = workdir / "corpus"
    corpus.mkdir(parents=True, exist_ok=True)
    for i, s in enumerate(seeds):
        (corpus / f"seed-{i}.vhma").write_bytes(s)

    def one_input(data: bytes) -> None:
        stats.record(data)

    def mutator(data: bytes, max_size: int, seed: int) -> bytes:
        rng = random.Random(seed)
        if rng.random() < 0.4:
            out = random_mutation(data if len(data) >= HEADER_SIZE else rng.choice(seeds), rng)
        else:
            out = atheris.Mutate(data, max_size)
            if rng.random() < 0.8:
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
            "-max_len=65536", "-print_final_stats=1", f"-artifact_prefix={stats.out}/"]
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
    parser.add_argument("--engine", choices=("auto", "atheris", "hypothesis", "random"), default="auto")
    parser.add_argument("--seconds", type=float, default=float(os.environ.get("VHMA_FUZZ_SECONDS", 300)))
    parser.add_argument("--examples", type=int, default=int(os.environ.get("VHMA_FUZZ_EXAMPLES", 20000)),
                        help="hypothesis example budget")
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
        for name, outcome in replay(Path(args.replay)):
            print(f"{name}: {outcome}")
            bad += outcome.startswith("error")
        return 1 if bad else 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stats = _Stats(out)
    seeds = list(seed_files().values())
    engine = args.engine
    if engine == "auto":
        try:
            import atheris  # noqa: F401

            engine = "atheris"
        except ImportError:
            engine = "hypothesis"
    print(f"fuzzing with {engine}; findings go to {out}/", file=sys.stderr)
    if engine == "atheris":
        with tempfile.TemporaryDirectory(prefix="vhma-fuzz-corpus-") as work:
            run_atheris(seeds, int(args.seconds), stats, Path(work))
    elif engine == "hypothesis":
        run_hypothesis(seeds, args.examples, stats)
    else:
        run_random(seeds, args.seconds, stats, args.seed)
    doc = stats.dump()
    print(json.dumps(doc, indent=2))
    return 1 if doc["findings"] else 0


if __name__ == "__main__":
    sys.exit(main())

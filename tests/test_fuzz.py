"""Hostile ``.vhma`` files: every one is rejected with a VhmaError (or, if still valid, decodes).

Exhaustive structured damage on small valid files (truncation at every offset, every single-bit flip,
re-CRC'd payload flips that reach the chunk parsers, huge declared counts), bounded hypothesis property
tests (``VHMA_FUZZ_EXAMPLES`` raises the budget), the CLI's answer (exit code 3, one stderr line, no
output), and a replay of every saved finding under ``tests/regressions/``. Each input must finish in
a few seconds and allocate at most a small multiple of its size (tracemalloc peak; the Draco decoder
runs in a limited child process and is bounded there).
"""

from __future__ import annotations

import os
import random
import struct
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import vhma
from vhma.bench.fuzz import (
    decode_everything,
    fix_crcs,
    join_chunks,
    mutate_chunk,
    random_mutation,
    seed_files,
    small_sequence,
    split_chunks,
)
from vhma.cage.boxes import box_cage
from vhma.decode import VhmaFile
from vhma.errors import CorruptDataError, TruncatedError, UnsupportedVersionError, VhmaError
from vhma.format.container import SIGNATURE
from vhma.format.head import Header
from vhma.format.integers import decode_ints, encode_ints

REGRESSIONS = Path(__file__).parent / "regressions"
EXAMPLES = int(os.environ.get("VHMA_FUZZ_EXAMPLES", "60"))
#: no hostile input may take longer than this (seconds)
MAX_SECONDS = 3.0
#: tracemalloc peak allowed per input: this many times the file's size, plus a fixed allowance for
#: Python/numpy object overhead
MEMORY_FACTOR = 64
MEMORY_SLACK = 1 << 20


@pytest.fixture(scope="module", autouse=True)
def numpy_backend():
    """The numpy reference basis: OpenCL's first-use allocations (kernel builds, buffers) are not the
    hostile input's and would blur the memory bound."""
    saved = os.environ.get("VHMA_BACKEND")
    os.environ["VHMA_BACKEND"] = "numpy"
    yield
    if saved is None:
        os.environ.pop("VHMA_BACKEND", None)
    else:
        os.environ["VHMA_BACKEND"] = saved


@pytest.fixture(scope="module")
def seeds(numpy_backend) -> dict[str, bytes]:
    files = seed_files()
    cage = box_cage(np.full(3, -1.0), np.full(3, 1.0), 1)
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"vhma-fuzz-raw-{os.getpid()}.vhma"
    try:  # the exhaustive payload flips use a raw-coded reference (fast: no Draco child per input)
        vhma.encode(small_sequence(3, 24, seed=2), tmp, cage=cage, level=3, frames_per_group=2,
                    reference_coding="raw")
        files["raw"] = tmp.read_bytes()
    finally:
        tmp.unlink(missing_ok=True)
    # warm up: lazy imports on the decoder's paths (scipy.sparse.csgraph, json, zstd errors ...) would
    # otherwise count as the first hostile input's allocations
    rng = random.Random(99)
    for _ in range(150):
        try:
            decode_everything(random_mutation(rng.choice(list(files.values())), rng))
        except Exception:  # noqa: BLE001 - findings are the tests' business, not the warm-up's
            pass
    return files


class Budget:
    """Runs inputs through the decoder: every one timed, every ``trace_every``-th traced for memory.

    (tracemalloc makes a decode about 4x slower, hence the sampling.)
    """

    def __init__(self, trace_every: int = 3) -> None:
        self.trace_every = trace_every
        self.count = 0
        self.worst_seconds = 0.0
        self.worst_peak = 0
        self.outcomes: dict[str, int] = {}

    def run(self, data: bytes, expect_rejected: bool = False) -> str:
        traced = self.count % self.trace_every == 0
        self.count += 1
        if traced:
            tracemalloc.start()
        t = time.process_time()  # CPU time: the work an input costs, steadier than wall time on a shared machine
        try:
            outcome = decode_everything(data)
        except Exception as exc:  # pragma: no cover - a finding
            raise AssertionError(f"{type(exc).__name__} escaped on a hostile input: {exc}") from exc
        finally:
            dt = time.process_time() - t
            peak = tracemalloc.get_traced_memory()[1] if traced else 0
            if traced:
                tracemalloc.stop()
        self.worst_seconds = max(self.worst_seconds, dt)
        self.worst_peak = max(self.worst_peak, peak)
        assert dt < MAX_SECONDS, f"hostile input took {dt:.1f} s"
        assert peak <= MEMORY_FACTOR * len(data) + MEMORY_SLACK, f"hostile input allocated {peak} bytes"
        if expect_rejected:
            assert outcome == "rejected"
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        return outcome


@pytest.fixture
def budget():
    return Budget()


def test_seed_files_decode(seeds):
    for name, data in seeds.items():
        assert decode_everything(data) == "ok", name
        assert len(data) < 4096, (name, len(data))


# ---- exhaustive structured damage ----------------------------------------------------------------

@pytest.mark.parametrize("name", ["points", "mesh"])
def test_truncation_at_every_offset(seeds, name):
    data = seeds[name]
    for n in range(len(data)):
        with pytest.raises(VhmaError) as info:
            VhmaFile(data[:n])
        if n >= len(SIGNATURE):
            assert isinstance(info.value, TruncatedError | CorruptDataError), n
    with pytest.raises(TruncatedError):
        VhmaFile(data[:-1])


def test_truncated_prefixes_decode_fully_bounded(seeds, budget):
    data = seeds["points"]
    for n in range(0, len(data), 7):
        budget.run(data[:n], expect_rejected=True)


@pytest.mark.parametrize("name", ["points", "mesh"])
def test_every_single_bit_flip(seeds, name):
    """CRC-32 catches every single-bit error in a chunk; header flips hit signature/version/reserved."""
    data = seeds[name]
    minor = range(len(SIGNATURE) + 2, len(SIGNATURE) + 4)  # a newer minor version is still readable
    for i in range(len(data)):
        for bit in range(8):
            bad = bytearray(data)
            bad[i] ^= 1 << bit
            if i in minor:
                try:
                    VhmaFile(bytes(bad))
                except VhmaError:
                    pass
                continue
            with pytest.raises(VhmaError):
                VhmaFile(bytes(bad))


def test_payload_flips_behind_valid_crcs(seeds, budget):
    """Flip one bit in every payload byte of every chunk and recompute the CRC: the chunk parsers answer."""
    data = seeds["raw"]
    header, chunks = split_chunks(data)
    for index, (kind, payload) in enumerate(chunks):
        # every byte of the fixed layouts; every 7th of the compressed streams (most such flips still
        # decode, slowly enough to matter: the random tests below cover the rest)
        stride = 7 if kind in (b"REFS", b"FGRP", b"meta") else 1
        for i in range(index % stride, len(payload), stride):
            flipped = mutate_chunk(data, index, lambda p, i=i: p[:i] + bytes([p[i] ^ (1 << (i % 8))]) + p[i + 1 :])
            budget.run(flipped)
    assert budget.outcomes.get("rejected", 0) > 0


def test_low_rank_payload_flips_behind_valid_crcs(seeds, budget):
    """Every CBAS byte and every fifth FGRP byte of the low-rank file flipped (re-CRC'd)."""
    data = seeds["lowrank"]
    _, chunks = split_chunks(data)
    for index, (kind, payload) in enumerate(chunks):
        if kind not in (b"CBAS", b"FGRP"):
            continue
        for i in range(0, len(payload), 1 if kind == b"CBAS" else 5):
            budget.run(mutate_chunk(data, index, lambda p, i=i: p[:i] + bytes([p[i] ^ (1 << (i % 8))]) + p[i + 1 :]))


def test_residual_model_payload_flips_behind_valid_crcs(seeds, budget):
    """Every RBAS byte and every third REFS byte of the 1.1 file flipped (re-CRC'd): decoded or refused."""
    data = seeds["residual-model"]
    _, chunks = split_chunks(data)
    kinds = [k for k, _ in chunks]
    assert b"RBAS" in kinds
    for index, (kind, payload) in enumerate(chunks):
        if kind not in (b"RBAS", b"REFS"):
            continue
        for i in range(0, len(payload), 1 if kind == b"RBAS" else 3):
            budget.run(mutate_chunk(data, index, lambda p, i=i: p[:i] + bytes([p[i] ^ (1 << (i % 8))]) + p[i + 1 :]))


def test_context_coded_and_cage_payload_flips_behind_valid_crcs(seeds, budget):
    """Every byte of the context-coded RBAS and of the Draco cage of the 1.2 file flipped (re-CRC'd):
    decoded or refused."""
    data = seeds["context"]
    f = VhmaFile(data)
    assert f._residual_model.context == 1
    assert np.array_equal(f.frames(), VhmaFile(seeds["residual-model"]).frames())
    _, chunks = split_chunks(data)
    for index, (kind, payload) in enumerate(chunks):
        if kind not in (b"RBAS", b"CAGE"):
            continue
        for i in range(len(payload)):
            budget.run(mutate_chunk(data, index, lambda p, i=i: p[:i] + bytes([p[i] ^ (1 << (i % 8))]) + p[i + 1 :]))


@pytest.mark.parametrize("rank, exponent", [(1024, 0), (1024, -64), (2, 64), (1025, 0), (0, 0)])
def test_low_rank_model_declaring_big_rank(seeds, budget, rank, exponent):
    """A CBAS with width-0 (all-zero) blocks claiming the largest rank: bounded, then decoded or refused."""
    from vhma.format.coefficients import LowRankModel

    data = seeds["lowrank"]
    header = Header.unpack(dict(split_chunks(data)[1])[b"HEAD"])
    a = header.n_functions

    def change(_: bytes) -> bytes:
        model = LowRankModel(np.zeros((a, 3), np.int64), np.ones((max(rank, 1), a, 3), np.int64), exponent)
        packed = model.pack(3)
        return struct.pack("<Ii", rank, exponent) + packed[8:]

    budget.run(mutate_chunk(data, "CBAS", change))


@pytest.mark.parametrize("name", ["points", "mesh"])
def test_draco_payload_flips_behind_valid_crcs(seeds, budget, name):
    """Every eighth byte of the Draco reference flipped (re-CRC'd): rejected or decoded, bounded."""
    data = seeds[name]
    for i in range(9, len(split_chunks(data)[1][1][1]), 8):
        budget.run(mutate_chunk(data, "REFS", lambda p, i=i: p[:i] + bytes([p[i] ^ 0xFF]) + p[i + 1 :]))


def test_chunk_structure_damage(seeds, budget):
    """Drop, duplicate, swap and append chunks (CRCs valid): order, presence and trailing bytes checked."""
    data = seeds["points"]
    header, chunks = split_chunks(data)
    n = len(chunks)
    for i in range(n):
        critical = chunks[i][0][:1].isupper()
        budget.run(join_chunks(header, chunks[:i] + chunks[i + 1 :]), expect_rejected=critical)
        dup = chunks[:i] + [chunks[i]] + chunks[i:]
        if chunks[i][0] != b"FGRP":
            budget.run(join_chunks(header, dup), expect_rejected=True)
        for j in range(i + 1, n):
            swapped = list(chunks)
            swapped[i], swapped[j] = swapped[j], swapped[i]
            if swapped[i][0] != swapped[j][0]:  # moving an ancillary chunk (after HEAD) is allowed
                both_critical = swapped[i][0][:1].isupper() and swapped[j][0][:1].isupper()
                budget.run(join_chunks(header, swapped), expect_rejected=both_critical or i == 0)
    budget.run(data + b"\0", expect_rejected=True)
    budget.run(data + data, expect_rejected=True)
    unknown = join_chunks(header, chunks[:-1] + [(b"ZZZZ", b"x")] + chunks[-1:])
    budget.run(unknown, expect_rejected=True)
    ancillary = join_chunks(header, chunks[:-1] + [(b"zzzz", b"x")] + chunks[-1:])
    assert budget.run(ancillary) == "ok"  # an unknown ancillary chunk is skipped


def test_header_fields(seeds, budget):
    data = seeds["points"]
    with pytest.raises(UnsupportedVersionError, match="newer than this decoder"):
        VhmaFile(data[:8] + struct.pack("<H", 2) + data[10:])
    with pytest.raises(UnsupportedVersionError):
        VhmaFile(data[:8] + struct.pack("<H", 0) + data[10:])
    with pytest.raises(CorruptDataError, match="reserved"):
        VhmaFile(data[:12] + struct.pack("<I", 1) + data[16:])
    text_mode = data.replace(b"\r\n", b"\n", 1)
    with pytest.raises(CorruptDataError, match="text mode"):
        VhmaFile(text_mode)


def _with_head(data: bytes, **changes) -> bytes:
    """``data`` with HEAD fields replaced (CRC recomputed)."""
    def change(payload: bytes) -> bytes:
        h = Header.unpack(payload)
        for k, v in changes.items():
            setattr(h, k, v)
        if "reserved" in changes:
            return h.pack()[:-4] + struct.pack("<I", changes["reserved"])
        return h.pack()
    return mutate_chunk(data, "HEAD", change)


@pytest.mark.parametrize("changes", [
    {"n_points": 1 << 26},
    {"n_points": (1 << 26) + 1},
    {"n_frames": 1 << 24, "frames_per_group": 4096, "n_groups": 4096},
    {"n_frames": (1 << 24) + 1},
    {"frames_per_group": 4096, "n_frames": 4096, "n_groups": 1, "n_points": 1 << 20},
    {"n_cage_vertices": 1 << 17, "n_cage_faces": 200_000},
    {"n_cage_vertices": 3},
    {"n_groups": 1},
    {"fps": float("inf")},
    {"fps": 1e-300},
    {"diagonal": float("nan")},
    {"max_error": 1e300},
    {"residual_step": -1.0},
    {"coefficient_step": 0.0},
    {"flags": 0xFF},
    {"reserved": 7},
])
def test_head_declaring_huge_or_impossible_values(seeds, budget, changes):
    budget.run(_with_head(seeds["points"], **changes), expect_rejected=True)


def test_huge_counts_refused_before_allocation(seeds):
    big = _with_head(seeds["points"], n_points=1 << 24)
    with pytest.raises(CorruptDataError, match=r"more work than \d+ bytes of critical chunks can justify"):
        VhmaFile(big)
    wide = _with_head(seeds["points"], n_points=1 << 18, frames_per_group=4096, n_frames=4096, n_groups=1)
    with pytest.raises(CorruptDataError, match="can justify"):
        VhmaFile(wide)


def test_big_cage_refused_before_basis_evaluation(seeds, monkeypatch):
    """A HEAD (and CAGE) claiming a 200k-face cage for this small file: the basis work is refused up front."""
    import vhma.basis.harmonic

    def never(*_args, **_kwargs):
        raise AssertionError("the basis was evaluated before the work limit refused the file")

    monkeypatch.setattr(vhma.basis.harmonic, "evaluate_numpy", never)
    big = _with_head(seeds["points"], n_cage_vertices=100_002, n_cage_faces=200_000)
    with pytest.raises(CorruptDataError, match=r"evaluating 300002 basis functions at 40 points"):
        VhmaFile(big)


def test_width_zero_block_declaring_huge_count():
    block = struct.pack("<BBI", 0, 0, 0xFFFFFFFF)
    with pytest.raises(CorruptDataError, match="holds 4294967295 values, expected 12"):
        decode_ints(block, 12, "test")
    good = encode_ints(np.arange(12))
    values, used = decode_ints(good, 12, "test")
    assert used == len(good) and np.array_equal(values, np.arange(12))
    bomb = bytearray(good)
    struct.pack_into("<I", bomb, 2, 1 << 30)  # count lies: refused before inflating
    with pytest.raises(CorruptDataError):
        decode_ints(bytes(bomb), 12, "test")


def test_consistent_big_file_costs_bounded_work(tmp_path, budget):
    """A self-consistent file with a 8k-point raw reference but a few hundred bytes of everything else."""
    rng = np.random.default_rng(0)
    pts = np.zeros((8000, 3))
    pts[:, 0] = rng.uniform(-0.4, 0.4, 8000).round(1)  # highly compressible reference
    pts[0] = [0.4, 0.4, 0.4]
    seq = vhma.Sequence(np.stack([pts, pts * 1.01]))
    cage = box_cage(np.full(3, -1.0), np.full(3, 1.0), 1)
    vhma.encode(seq, tmp_path / "big.vhma", cage=cage, residuals=False, reference_coding="raw")
    data = (tmp_path / "big.vhma").read_bytes()
    t = time.process_time()  # CPU time, as for the hostile inputs (its memory is legitimately larger)
    assert decode_everything(data) == "ok"  # legitimate: it decodes, and cheaply
    assert time.process_time() - t < MAX_SECONDS
    # the same file claiming 4096-frame groups (one group) would decode 8k x 4096 x 3 values: refused
    with pytest.raises(CorruptDataError, match="can justify"):
        VhmaFile(_with_head(data, frames_per_group=4096, n_frames=4096, n_groups=1))


def _with_meta(data: bytes, meta: bytes) -> bytes:
    """``data`` with its ``meta`` chunk replaced (GIDX offsets and CRCs recomputed)."""
    return mutate_chunk(data, "meta", lambda _: meta)


def test_meta_json_attacks(seeds, budget):
    data = seeds["points"]
    assert budget.run(_with_meta(data, b'{"encoder": "x"}')) == "ok"
    for meta in (b"[1, 2]", b"NaN", b'{"jacobian_error": Infinity}', b'{"jacobian_error": "x"}',
                 b'{"encoder": 5}', b'{"metadata": [1]}', b"[" * 100_000 + b"]" * 100_000, b"\xff\xfe",
                 b'{"a": 1e999}'):
        out = _with_meta(data, meta)
        if meta == b'{"a": 1e999}':
            assert budget.run(out) == "ok"  # unknown keys are not read
        else:
            budget.run(out, expect_rejected=True)


# ---- bounded property tests --------------------------------------------------------------------------

_hyp = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@_hyp
@given(st.sampled_from(["points", "mesh", "nores", "raw", "lowrank"]), st.lists(st.integers(0, 2**32 - 1), min_size=1,
                                                                     max_size=3))
def test_random_mutations(seeds, budget, name, rng_seeds):
    data = seeds[name]
    for s in rng_seeds:
        data = random_mutation(data, random.Random(s))
    budget.run(data)


@_hyp
@given(st.sampled_from(["points", "raw"]), st.data())
def test_random_overwrites_deletions_insertions(seeds, budget, name, draw):
    data = bytearray(seeds[name])
    op = draw.draw(st.sampled_from(["overwrite", "delete", "insert"]))
    i = draw.draw(st.integers(0, len(data) - 1))
    blob = draw.draw(st.binary(min_size=1, max_size=16))
    if op == "overwrite":
        data[i : i + len(blob)] = blob
    elif op == "delete":
        del data[i : i + len(blob)]
    else:
        data[i:i] = blob
    mutated = bytes(data)
    budget.run(mutated)
    if mutated != seeds[name]:
        # the same damage behind recomputed CRCs reaches the payload parsers
        budget.run(fix_crcs(mutated))


@_hyp
@given(st.binary(max_size=512))
def test_arbitrary_bytes(budget, data):
    budget.run(data, expect_rejected=True)
    budget.run(SIGNATURE + data, expect_rejected=True)


@_hyp
@given(st.sampled_from(["HEAD", "CAGE", "QPAR", "GIDX", "FGRP", "REFS"]),
       st.integers(0, 4096), st.sampled_from([1, 2, 4, 8]), st.integers(0, 2**64 - 1))
def test_interesting_integers_in_payloads(seeds, budget, kind, where, size, value):
    data = seeds["raw"]

    def change(payload: bytes) -> bytes:
        if len(payload) < size:
            return payload
        i = where % (len(payload) - size + 1)
        return payload[:i] + (value % (1 << (8 * size))).to_bytes(size, "little") + payload[i + size :]

    budget.run(mutate_chunk(data, kind, change))


# ---- saved findings ------------------------------------------------------------------------------------

def _regression_files():
    return sorted(REGRESSIONS.glob("*.vhma"))


@pytest.mark.parametrize("path", _regression_files(), ids=lambda p: p.name)
def test_regressions(path, budget):
    """Each saved fuzz finding is now rejected (or decodes), within the time and memory bounds."""
    budget.run(path.read_bytes())


# ---- the command line --------------------------------------------------------------------------------

def test_cli_rejects_hostile_files_with_exit_code_3(seeds, tmp_path):
    data = seeds["points"]
    samples = {
        "truncated.vhma": data[: len(data) // 2],
        "flipped.vhma": data[:100] + bytes([data[100] ^ 4]) + data[101:],
        "huge.vhma": _with_head(data, n_points=1 << 24),
        "trailing.vhma": data + b"junk",
        "draco.vhma": (REGRESSIONS / "draco-20s-7gb-f258549e9485.vhma").read_bytes(),
    }
    script = ("import sys\nfrom vhma.cli.main import main\nrc = 0\n"
              "for i in range(1, len(sys.argv), 2):\n"
              "    code = main(['decode', sys.argv[i], '-o', sys.argv[i + 1]])\n"
              "    print(f'rc {code}', file=sys.stderr, flush=True)\n")
    args = []
    for name, bad in samples.items():
        (tmp_path / name).write_bytes(bad)
        args += [str(tmp_path / name), str(tmp_path / f"{name}.npz")]
    proc = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 2 * len(samples), proc.stderr  # one error line and one rc line per file
    for k, name in enumerate(samples):
        assert lines[2 * k].startswith("vhma decode: error: "), (name, lines[2 * k])
        assert lines[2 * k + 1] == "rc 3", (name, lines)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(samples), "decode left an output behind"
    # the real console entry point: exit status 3 and exactly one line on stderr
    proc = subprocess.run([sys.executable, "-m", "vhma.cli", "info", str(tmp_path / "huge.vhma")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stdout == ""


def test_cli_debug_shows_traceback(tmp_path, seeds):
    bad = tmp_path / "bad.vhma"
    bad.write_bytes(seeds["points"][:50])
    proc = subprocess.run([sys.executable, "-m", "vhma.cli", "--debug", "info", str(bad)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 3 and "Traceback" in proc.stderr


@pytest.mark.slow
def test_long_random_fuzz(seeds, budget):
    """``pytest -m slow``: VHMA_FUZZ_EXAMPLES (default 60) x 100 stacked random mutations."""
    rng = random.Random(1234)
    pool = list(seeds.values())
    for _ in range(EXAMPLES * 100):
        data = rng.choice(pool)
        for _ in range(rng.randint(1, 4)):
            data = random_mutation(data, rng)
        budget.run(data)




# ---- the Draco sandbox ---------------------------------------------------------------------------------

def _draco_payload(data: bytes) -> bytes:
    refs = dict(split_chunks(data)[1])[b"REFS"]
    return refs[9:]  # method u8, count u32, blob length u32


def test_draco_child_memory_limit_is_enforced(seeds, monkeypatch):
    from vhma.format import draco

    blob = _draco_payload(seeds["points"])
    points, _ = draco.decode(blob, draco.POINT_CLOUD, draco.SEQUENTIAL, 40)
    assert points.shape == (40, 3)
    # a decoder that believes a hostile count: 2 GB, against a 64 MB budget
    monkeypatch.setattr(draco, "_decode_here", lambda data, want: (np.ones((1 << 28, 1)), None))
    monkeypatch.setattr(draco, "CHILD_MEMORY_FLOOR", 64 << 20)
    with pytest.raises(CorruptDataError, match="Draco decoder"):  # the child died at its limit
        draco.decode(blob, draco.POINT_CLOUD, draco.SEQUENTIAL, 40)


def test_draco_child_time_limit_is_enforced(seeds, monkeypatch):
    from vhma.format import draco

    monkeypatch.setattr(draco, "_decode_here", lambda data, want: time.sleep(60))
    monkeypatch.setattr(draco, "CHILD_SECONDS_FLOOR", 0.5)
    with pytest.raises(CorruptDataError, match="longer than"):  # raised when the timer fires, not after 60 s
        draco.decode(_draco_payload(seeds["points"]), draco.POINT_CLOUD, draco.SEQUENTIAL, 40)


def test_draco_child_crash_is_corrupt_data(seeds, monkeypatch):
    from vhma.format import draco

    monkeypatch.setattr(draco, "_decode_here", lambda data, want: os.kill(os.getpid(), 11))
    with pytest.raises(CorruptDataError, match="crashed|failed"):
        draco.decode(_draco_payload(seeds["points"]), draco.POINT_CLOUD, draco.SEQUENTIAL, 40)


@pytest.mark.parametrize("edit, message", [
    (lambda b: b"DRACX" + b[5:], "bad signature"),
    (lambda b: b[:5] + b"\x09\x09" + b[7:], "unsupported Draco bitstream version"),
    (lambda b: b[:7] + b"\x01" + b[8:], "does not match the REFS method"),
    (lambda b: b[:9] + b"\x00\x80" + b[11:], "flags"),
    (lambda b: b[:11] + struct.pack("<i", 41) + b[15:], "declares 41 points, HEAD declares 40"),
    (lambda b: b[:11] + struct.pack("<i", -1) + b[15:], "declares -1 points"),
])
def test_draco_header_checks(seeds, edit, message, monkeypatch):
    from vhma.format import draco

    monkeypatch.setenv("VHMA_DRACO_SANDBOX", "0")  # the header is checked before any decoding
    with pytest.raises(CorruptDataError, match=message):
        draco.decode(edit(_draco_payload(seeds["points"])), draco.POINT_CLOUD, draco.SEQUENTIAL,
                           40)


@pytest.mark.parametrize("coding", ["draco-mapped", "draco-mesh", "draco-points", "raw"])
def test_every_reference_coding_passes_the_guard(tmp_path, coding):
    """The header checks and the sandbox accept what the encoder writes, for every REFS method."""
    seq = small_sequence(2, 26, faces=True)
    cage = box_cage(np.full(3, -1.0), np.full(3, 1.0), 1)
    report = vhma.encode(seq, tmp_path / "a.vhma", cage=cage, reference_coding=coding, level=3)
    f = vhma.open(tmp_path / "a.vhma")
    assert f.reference_method == coding
    assert np.abs(f.frames() - seq.frames).max() <= report.max_error_bound
    assert np.array_equal(f.faces, seq.faces)

"""Issue 14's decoder findings, each a regression test: refused with CorruptDataError (exit code 3, one
line) before the expensive step, and the format 1.3 integrity rules (range of running sums, exact zstd
frames, the residual step against the bound, group checks, caller limits)."""

from __future__ import annotations

import random
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

import vhma
from vhma.bench.fuzz import (
    FLIP_CHUNKS,
    flip_outcome,
    flip_sites,
    join_chunks,
    mutate_chunk,
    reindex,
    reseal,
    split_chunks,
)
from vhma.cli.main import main
from vhma.decode import VhmaFile
from vhma.errors import CorruptDataError, InvalidInputError
from vhma.format import context
from vhma.format.container import BASE_MINOR
from vhma.format.context import chain_neighbours, decode_rows, encode_rows, max_rows
from vhma.format.head import BCC_RADIUS, CUBE_RADIUS, FLAG_BCC_RESIDUALS, Header
from vhma.format.integers import encode_ints
from vhma.format.integrity import model_check
from vhma.format.limits import BASIS_WORK_FLOOR, BASIS_WORK_PER_BYTE, Limits, critical_size
from vhma.format.zstd_blocks import compress, decompress, frame_length

VECTORS = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"


def _vector(name: str) -> bytes:
    return (VECTORS / f"{name}.vhma").read_bytes()


def _chunk(data: bytes, kind: bytes, nth: int = 0) -> tuple[int, bytes]:
    hits = [(i, p) for i, (k, p) in enumerate(split_chunks(data)[1]) if k == kind]
    return hits[nth]


def _with_head(data: bytes, **fields) -> bytes:
    h = Header.unpack(_chunk(data, b"HEAD")[1])
    for k, v in fields.items():
        setattr(h, k, v)
    return mutate_chunk(data, "HEAD", lambda _: h.pack())


@pytest.fixture
def no_basis(monkeypatch):
    """The basis evaluation (the expensive step) fails the test if it is reached."""
    from vhma.basis.harmonic import HarmonicBasis

    def refuse(*_a, **_k):
        raise AssertionError("the basis was evaluated before the refusal")

    monkeypatch.setattr(HarmonicBasis, "values", refuse)
    monkeypatch.setattr(HarmonicBasis, "evaluate", refuse)


def _cli_refuses(tmp_path, data: bytes, capsys, *extra: str, command: str = "info") -> str:
    path = tmp_path / "hostile.vhma"
    path.write_bytes(data)
    args = [command, str(path), *extra] + (["-o", str(tmp_path / "out.npz")] if command == "decode" else [])
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1, (code, err)
    return err[0]


# ---- work bounded by the payload, not by padding ------------------------------------------------------

def _padded_bomb(name: str = "tube-residuals-delta", pad: int = 64_000) -> bytes:
    """A file whose HEAD asks for more basis work than its critical chunks justify, padded with an
    ancillary chunk until the old whole-file rule (4096 terms per byte) would have let it through."""
    data = _vector(name)
    header, chunks = split_chunks(data)
    a = Header.unpack(chunks[0][1]).n_functions
    points = (BASIS_WORK_FLOOR + 4096 * (len(data) + pad)) // a - 1  # within the old rule
    chunks = chunks[:1] + [(b"ppad", bytes(pad))] + chunks[1:]
    padded = join_chunks(header, reindex(header, chunks))
    return _with_head(padded, n_points=points)


def test_ancillary_padding_buys_no_basis_work(no_basis, tmp_path, capsys):
    data = _padded_bomb()
    assert critical_size([]) == 28  # the file header and IEND
    with pytest.raises(CorruptDataError, match="critical chunks can justify"):
        VhmaFile(data)
    assert "critical chunks" in _cli_refuses(tmp_path, data, capsys)


@pytest.mark.parametrize("pad", [50_000, 960_000])
def test_padded_files_of_the_issue_are_refused(pad, no_basis):
    """50 KB and 960 KB of padding (37 s / 1.9 GB and a 31.5 GB basis before): refused at once."""
    with pytest.raises(CorruptDataError):
        VhmaFile(_padded_bomb(pad=pad))


def test_basis_work_beyond_the_fitted_constant_is_refused(no_basis):
    """A small file asking for about 2800 terms per byte (the issue's 15 KB file: 4.2e7 terms, 84 s)."""
    data = _vector("sphere-draco-mapped")
    size = critical_size([(k.decode(), p) for k, p in split_chunks(data)[1]])
    a = Header.unpack(_chunk(data, b"HEAD")[1]).n_functions
    with pytest.raises(CorruptDataError, match="more work than"):
        VhmaFile(_with_head(data, n_points=(BASIS_WORK_FLOOR + 2800 * size) // a))


def test_encoder_refuses_a_bound_beyond_the_format_range(tmp_path):
    from vhma.bench.fuzz import small_sequence
    from vhma.cage.boxes import box_cage

    with pytest.raises(InvalidInputError, match="outside the format's range"):
        vhma.encode(small_sequence(2, 10), tmp_path / "x.vhma", cage=box_cage([-1] * 3, [1] * 3, 1),
                    max_error=1e300)
    assert not (tmp_path / "x.vhma").exists()


def test_critical_size_leaves_ancillary_chunks_out():
    data = _vector("tube-residuals-delta")
    f = vhma.open(VECTORS / "tube-residuals-delta.vhma")
    sizes = f.chunk_sizes()
    assert f._payload_size == sum(v for k, v in sizes.items() if k[0].isupper() or k == "header")
    assert f._payload_size < len(data)


def test_every_vector_is_within_the_fitted_work_limits():
    """The fitted per-byte constants leave a margin on real files (the vectors here; the corpus's
    encodes are quoted in the spec)."""
    for path in sorted(VECTORS.glob("*.vhma")):
        f = vhma.open(path, deep=False)
        m, a = f.header.n_points, f.header.n_functions
        assert m * a <= (BASIS_WORK_FLOOR + BASIS_WORK_PER_BYTE * f._payload_size) / 4, path.name
        assert m * a / f._payload_size < BASIS_WORK_PER_BYTE / 8, path.name


# ---- context blocks: rows bounded by their coded bytes, before the row loop ----------------------------

def test_context_rows_beyond_their_code_are_refused_before_the_loop(monkeypatch):
    block = encode_rows(np.zeros((8, 3), dtype=np.int64), chain_neighbours(8))
    n = 1 << 18

    def loop_reached(*_a, **_k):
        raise AssertionError("rows were decoded before the row count was checked")

    monkeypatch.setattr(context, "_classes", loop_reached)
    monkeypatch.setattr(context, "_values", loop_reached)
    with pytest.raises(CorruptDataError, match="cannot be coded"):
        decode_rows(block, n, 3, chain_neighbours(n), "RBAS weights")


def test_context_row_bound_admits_real_rows_and_the_encoder_keeps_it():
    rng = np.random.default_rng(1)
    rows = rng.integers(-40, 40, (5000, 4))
    block = encode_rows(rows, chain_neighbours(5000))
    assert np.array_equal(decode_rows(block, 5000, 4, chain_neighbours(5000), "t")[0], rows)
    with pytest.raises(ValueError, match="more rows than a decoder accepts"):
        encode_rows(np.zeros((max_rows(0) + 1000, 2), dtype=np.int64), chain_neighbours(max_rows(0) + 1000))


def test_residual_model_with_cheap_rows_falls_back_to_integer_blocks():
    from vhma.format.residual_model import ResidualModel

    F, m = 6000, 4  # a rank-1 model whose weight deltas over 6000 frames are all zero: too cheap a row
    model = ResidualModel(1e-3, np.zeros(1, np.int64), np.zeros((m, 3), np.int64),
                        np.ones((1, m, 3), np.int64), np.zeros((F, 1), np.int64))
    model.choose_coding(3, None)
    assert model.context == 0


# ---- the residual step against the stated bound -----------------------------------------------------

@pytest.mark.parametrize("name", ["tube-residuals-delta", "tube-cube-lattice", "tube-checked-delta"])
def test_residual_step_too_large_for_the_bound_is_corrupt(name, no_basis, tmp_path, capsys):
    data = _vector(name)
    h = Header.unpack(_chunk(data, b"HEAD")[1])
    radius = BCC_RADIUS if h.flags & FLAG_BCC_RESIDUALS else CUBE_RADIUS
    assert h.residual_step * radius <= h.max_error  # the encoder's step keeps its bound
    bad = _with_head(data, residual_step=h.residual_step * 1000)
    with pytest.raises(CorruptDataError, match="cannot keep the stated bound"):
        VhmaFile(bad, deep=False)
    assert "residual step" in _cli_refuses(tmp_path, bad, capsys)
    # just at the lattice's covering radius is allowed; a little above it is not
    ok = _with_head(data, residual_step=h.max_error / radius)
    Header.unpack(_chunk(ok, b"HEAD")[1])
    with pytest.raises(CorruptDataError):
        Header.unpack(_chunk(_with_head(data, residual_step=h.max_error / radius * (1 + 1e-9)), b"HEAD")[1])


# ---- running sums within 2^52 ----------------------------------------------------------------------

def _replace_coefficients(data: bytes, g: int, change) -> bytes:
    """The file with group ``g``'s coefficient block replaced by ``change(current values)``."""
    f = VhmaFile(data, deep=False)
    index, payload = _chunk(data, b"FGRP", g)
    from vhma.format.integers import decode_ints

    body = payload[:-4] if f._checked else payload
    dk, used = decode_ints(body[8:], f.header.n_functions * 3 * f._entries[g][1], "t")
    new = body[:8] + encode_ints(change(dk), range_coded=False) + body[8 + used:]
    out = mutate_chunk(data, index, lambda _: new + (payload[-4:] if f._checked else b""))
    return reseal(out)


@pytest.mark.parametrize("name", ["tube-residuals-delta", "tube-checked-delta"])
def test_wrapping_coefficient_running_sums_are_corrupt(name, no_basis, tmp_path, capsys):
    """2^61 deltas: an int64 running sum wraps to a small value; refused before the basis, resealed
    1.3 files included (the range is checked first)."""
    data = _vector(name)

    def bomb(dk):
        dk = dk.copy()
        dk[::60] = 1 << 61  # the same function in every frame: its running sum reaches 2^63 and wraps
        return dk

    bad = _replace_coefficients(data, 0, bomb)
    with pytest.raises(CorruptDataError, match="2\\^52"):
        VhmaFile(bad).frames()
    assert "2^52" in _cli_refuses(tmp_path, bad, capsys, command="decode")


def test_running_sum_rule():
    from vhma.format.sums import running_sum

    v = np.array([(1 << 52) - 1, 0, 0])
    assert running_sum(v, 0, "t")[-1] == (1 << 52) - 1
    for bad in (np.array([1 << 52]), np.array([(1 << 51), (1 << 51)]), np.array([(1 << 51)] * 4 + [-(1 << 51)] * 4),
                np.full(4096, (1 << 52) - 1)):
        with pytest.raises(CorruptDataError, match="2\\^52"):
            running_sum(bad, 0, "t")


def test_rbas_running_sums_are_checked():
    data = _vector("points-trajectory-model")  # trajectory space: mean and basis delta-coded over time
    f = VhmaFile(data)
    model = f._residual_model
    from vhma.format.residual_model import ResidualModel

    model.mean = model.mean.copy()
    model.mean[:, 0] = np.arange(model.mean.shape[0]) * (1 << 49)  # the running sum passes 2^52
    with pytest.raises(CorruptDataError, match="2\\^52"):
        ResidualModel.unpack(model.pack(3), f.n_points, f.n_frames)


# ---- nothing after a zstd frame ----------------------------------------------------------------------

def test_bytes_after_a_zstd_frame_are_corrupt():
    frame = compress(b"\1" * 500)
    assert frame_length(frame, "t") == len(frame)
    for tail in (b"\0", compress(b"x" * 100), b"\x50\x2a\x4d\x18\0\0\0\0"):  # a byte, a frame, a skippable frame
        with pytest.raises(CorruptDataError, match="after the compressed frame"):
            decompress(frame + tail, 500, "t")


def test_integer_block_with_bytes_after_its_frame_is_corrupt(no_basis, tmp_path, capsys):
    data = _vector("tube-residuals-delta")  # format 1.0: no group check to catch it
    index, payload = _chunk(data, b"FGRP", 0)
    width, layout, count, zlen = struct.unpack_from("<BBII", payload, 8)
    assert layout in (0, 1)
    padded = (payload[:8] + struct.pack("<BBII", width, layout, count, zlen + 3) + payload[18:18 + zlen]
              + b"\0\0\0" + payload[18 + zlen:])
    bad = mutate_chunk(data, index, lambda _: padded)
    with pytest.raises(CorruptDataError, match="after the compressed frame"):
        VhmaFile(bad).frames()
    assert "after the compressed frame" in _cli_refuses(tmp_path, bad, capsys, command="decode")


# ---- format 1.3 group checks ------------------------------------------------------------------------

def test_encoder_writes_format_1_3_with_group_checks(tmp_path):
    from vhma.bench.fuzz import small_sequence
    from vhma.cage.boxes import box_cage

    path = tmp_path / "x.vhma"
    vhma.encode(small_sequence(5, 20), path, cage=box_cage([-1] * 3, [1] * 3, 1), frames_per_group=2,
                level=3, reference_coding="raw")
    f = vhma.open(path)
    assert BASE_MINOR == 3 and f.version == (1, 3) and f._checked  # a file that needs nothing of 1.4
    data = path.read_bytes()
    _, chunks = split_chunks(data)
    model = model_check([(k.decode(), p) for k, p in chunks if k in (b"HEAD", b"REFS", b"CONN", b"CAGE", b"QPAR")])
    assert model == f._model_check
    f.frames()


def test_spec_example_of_the_model_check():
    assert model_check([("HEAD", bytes(72))]) == zlib.crc32(b"HEAD" + b"\x48\0\0\0" + bytes(72)) == 0x420B9D00


@pytest.mark.parametrize("name", ["tube-checked-delta", "tube-checked-low-rank"])
def test_changed_integers_behind_a_valid_crc_fail_the_group_check(name, tmp_path, capsys):
    data = _vector(name)
    f = VhmaFile(data, deep=False)
    rank = f._low_rank.rank if f._low_rank is not None else None

    def nudge(dk):
        dk = dk.copy()
        dk[len(dk) // 2] += 1  # one coefficient step: a wrong frame by far more than the bound
        return dk

    index, payload = _chunk(data, b"FGRP", 1)
    from vhma.format.integers import decode_ints

    count = f._entries[1][1] * (rank if rank is not None else f.header.n_functions * 3)
    dk, used = decode_ints(payload[8:], count, "t")
    new = payload[:8] + encode_ints(nudge(dk), range_coded=False) + payload[8 + used:]
    bad = mutate_chunk(data, index, lambda _: new)
    with pytest.raises(CorruptDataError, match="group check"):
        VhmaFile(bad).frames()
    assert "group check" in _cli_refuses(tmp_path, bad, capsys, command="decode")
    # the same change in a file resealed by a tool that knows the format is not caught: by design
    assert VhmaFile(reseal(bad)).frames().shape[0] == f.n_frames


def test_a_changed_model_chunk_fails_every_group_check():
    data = _vector("tube-checked-delta")
    h = Header.unpack(_chunk(data, b"HEAD")[1])
    bad = _with_head(data, residual_step=h.residual_step / 2)  # a valid step: frames would be wrong
    f = VhmaFile(bad)
    with pytest.raises(CorruptDataError, match="group check"):
        f.frames()
    with pytest.raises(CorruptDataError, match="group check"):
        f.coefficients()  # checked whole even where the residuals are not wanted


def test_missing_group_check_is_corrupt():
    data = _vector("tube-checked-no-residuals")
    index, payload = _chunk(data, b"FGRP", 0)
    with pytest.raises(CorruptDataError):
        VhmaFile(mutate_chunk(data, index, lambda p: p[:-4])).frames()


# ---- bit flips behind recomputed CRCs (the full sweep: python -m vhma.bench.fuzz --bit-flips) --------

CHECKED = sorted(p.stem for p in VECTORS.glob("*checked*.vhma"))
OLDER = sorted(p.stem for p in VECTORS.glob("*.vhma") if "checked" not in p.stem)


@pytest.mark.parametrize("name", CHECKED)
def test_bit_flips_never_decode_outside_the_bound_in_1_3_files(name):
    data = _vector(name)
    expected = np.load(VECTORS / f"{name}.expected.npz")
    outcomes = [flip_outcome(data, site, expected["source"], expected["frames"])
                for site in flip_sites(data, sample=40, seed=14)]
    assert "outside" not in outcomes, outcomes
    assert outcomes.count("refused") >= len(outcomes) // 2


@pytest.mark.parametrize("name", OLDER[::4])
def test_bit_flips_in_older_files_decode_or_are_refused(name):
    """Format 1.0-1.2 files have no group check: a flip may still decode to a wrong frame, but only
    with a VhmaError or frames, never another exception."""
    data = _vector(name)
    expected = np.load(VECTORS / f"{name}.expected.npz")
    outcomes = {flip_outcome(data, site, expected["source"], expected["frames"])
                for site in flip_sites(data, sample=12, seed=3)}
    assert outcomes <= {"refused", "within", "outside"}


# ---- caller limits ---------------------------------------------------------------------------------

def test_caller_limits_from_the_api_the_environment_and_the_cli(monkeypatch, tmp_path, capsys, no_basis):
    path = VECTORS / "tube-residuals-delta.vhma"
    f = vhma.open(path, deep=False)
    m = f.n_points
    with pytest.raises(CorruptDataError, match="VHMA_MAX_POINTS"):
        vhma.open(path, limits={"max_points": m - 1})
    assert vhma.open(path, limits={"max_points": m}, deep=False).n_points == m
    monkeypatch.setenv("VHMA_MAX_FRAMES", "2")
    with pytest.raises(CorruptDataError, match="VHMA_MAX_FRAMES"):
        vhma.open(path, deep=False)
    assert vhma.open(path, limits={"max_frames": 0}, deep=False).n_frames == f.n_frames  # 0 lifts it
    monkeypatch.setenv("VHMA_MAX_FRAMES", "lots")
    with pytest.raises(InvalidInputError, match="VHMA_MAX_FRAMES"):
        vhma.open(path, deep=False)
    monkeypatch.delenv("VHMA_MAX_FRAMES")
    line = _cli_refuses(tmp_path, path.read_bytes(), capsys, "--limit", "max-basis-terms=10")
    assert "VHMA_MAX_BASIS_TERMS" in line
    assert main(["info", str(path), "--limit", "max-cats=1"]) == 2
    assert "max-cats" in capsys.readouterr().err
    with pytest.raises(CorruptDataError, match="MiB"):
        vhma.open(path, limits=Limits(max_memory=1000))


def test_default_limits_admit_the_vectors():
    for path in sorted(VECTORS.glob("*.vhma")):
        Limits().check(vhma.open(path, deep=False).header)


def test_flip_sites_cover_every_critical_payload_byte():
    data = _vector("tube-checked-delta")
    sites = flip_sites(data)
    _, chunks = split_chunks(data)
    n = sum(len(p) for k, p in chunks if k in FLIP_CHUNKS)
    assert n < len(data) - 16 - 12 * len(chunks)  # GIDX and the ancillaries are left out
    assert len(sites) == n
    rng = random.Random(0)
    assert len(flip_sites(data, sample=10, seed=rng.randrange(100))) == 10

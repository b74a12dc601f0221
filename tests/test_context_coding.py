"""Context blocks: exact round trips, contexts that pay, and strict refusal of malformed blocks."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from vhma.errors import CorruptDataError
from vhma.format.context import N_CLASSES, chain_neighbours, decode_rows, encode_rows
from vhma.format.integers import decode_ints, encode_ints
from vhma.format.residuals import earlier_neighbours


def _grid_neighbours(nx: int, ny: int):
    """Earlier mesh neighbours of a triangulated nx x ny grid (points in row-major order)."""
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return earlier_neighbours(nx * ny, faces, None)


@pytest.mark.parametrize("n, c", [(0, 3), (4, 0), (1, 1), (37, 5), (400, 12)])
@pytest.mark.parametrize("chain", [False, True])
def test_round_trip_exact(n, c, chain):
    rng = np.random.default_rng(n * 31 + c)
    scales = rng.choice([0.0, 0.3, 4.0, 1e3, 1e9], size=(n, 1))
    values = np.round(rng.laplace(0.0, 1.0, (n, c)) * scales).astype(np.int64)
    if n and c:  # the extremes of the value range
        values[0, 0], values[-1, -1] = (1 << 52) - 1, -((1 << 52) - 1)
    neighbours = chain_neighbours(n) if chain else None
    block = encode_rows(values, neighbours)
    decoded, used = decode_rows(block + b"\x00trailing", n, c, neighbours, "test")
    assert used == len(block)
    assert decoded.dtype == np.int64 and np.array_equal(decoded, values)


def test_every_magnitude_class_round_trips():
    # every bit length 0..52, both signs, in one column
    mags = np.array([0] + [1 << e for e in range(52)] + [(1 << e) + (1 << (e - 1)) - 1 for e in range(2, 52)])
    values = np.concatenate([mags, -mags])[:, None]
    block = encode_rows(values, chain_neighbours(values.shape[0]))
    assert np.array_equal(decode_rows(block, values.shape[0], 1, chain_neighbours(values.shape[0]), "t")[0], values)


def test_neighbour_contexts_beat_zstd_on_spatially_varying_scale():
    # a field whose scale varies smoothly over a grid: neighbours predict it, zstd cannot
    nx = ny = 60
    nb = _grid_neighbours(nx, ny)
    y, x = np.mgrid[0:ny, 0:nx]
    scale = np.exp(3.0 * np.sin(x / 9.0) * np.cos(y / 7.0)).reshape(-1, 1)
    values = np.round(np.random.default_rng(3).laplace(0.0, 1.0, (nx * ny, 8)) * scale).astype(np.int64)
    with_context = len(encode_rows(values, nb))
    assert with_context < 0.95 * len(encode_ints(values))
    assert with_context < len(encode_rows(values, None))
    assert np.array_equal(decode_rows(encode_rows(values, nb), nx * ny, 8, nb, "t")[0], values)


def test_mesh_neighbours_with_large_and_small_rows_round_trip():
    """Rows holding values of 8 and more (whose raw bits the decoder reads inside its row loop) mixed
    with small rows, under mesh neighbours: every later row's classes use their exact magnitudes."""
    nx, ny = 23, 17
    nb = _grid_neighbours(nx, ny)
    rng = np.random.default_rng(8)
    scales = rng.choice([0.0, 0.5, 2.0, 40.0, 3e5, 1e12], size=(nx * ny, 1))
    values = np.round(rng.laplace(0.0, 1.0, (nx * ny, 6)) * scales).astype(np.int64)
    block = encode_rows(values, nb)
    decoded, used = decode_rows(block, nx * ny, 6, nb, "t")
    assert used == len(block) and np.array_equal(decoded, values)


def test_neighbours_must_match_the_rows():
    with pytest.raises(ValueError):
        encode_rows(np.zeros((5, 2), dtype=np.int64), chain_neighbours(4))
    with pytest.raises(ValueError):
        encode_rows(np.array([[1 << 52]]), None)


def _block():
    values = np.round(np.random.default_rng(9).laplace(0.0, 20.0, (50, 4))).astype(np.int64)
    return values, encode_rows(values, chain_neighbours(50))


def _fields(block: bytes, c: int = 4):
    """Offsets of (alphabet, classes, scales, table, words, bits) in a block of c columns."""
    table_at = 2 + 2 * c
    width, _, count = struct.unpack_from("<BBI", block, table_at)
    table_len = 6 if width == 0 else 10 + struct.unpack_from("<I", block, table_at + 6)[0]
    words_at = table_at + table_len
    (n_words,) = struct.unpack_from("<I", block, words_at)
    bits_at = words_at + 4 + 4 * n_words
    return table_at, words_at, bits_at


@pytest.mark.parametrize("change, match", [
    (lambda b, f: b[:1] + bytes([7]) + b[2:], "context classes"),
    (lambda b, f: bytes([9]) + b[1:], "alphabet"),
    (lambda b, f: bytes([200]) + b[1:], "alphabet"),
    (lambda b, f: b[:2] + np.array([np.nan], dtype="<f2").tobytes() + b[4:], "column scales"),
    (lambda b, f: b[:2] + np.array([-1.0], dtype="<f2").tobytes() + b[4:], "column scales"),
    (lambda b, f: b[:f[1]] + struct.pack("<I", 1 << 30) + b[f[1] + 4:], "overruns the payload"),
    (lambda b, f: b[:f[2]] + struct.pack("<I", 8 * (len(b) - f[2] - 4) + 8) + b[f[2] + 4:], "overruns the payload"),
    (lambda b, f: b[:f[2]] + struct.pack("<I", struct.unpack_from("<I", b, f[2])[0] + 3) + b[f[2] + 4:] + b"\0",
     "raw bits left over"),
    (lambda b, f: b[:-3], "overruns the payload|raw bits"),
])
def test_malformed_blocks_refused(change, match):
    values, block = _block()
    bad = change(block, _fields(block))
    with pytest.raises(CorruptDataError, match=match):
        decode_rows(bad, 50, 4, chain_neighbours(50), "test")


def test_table_counts_out_of_range_refused():
    values, block = _block()
    table_at, words_at, _ = _fields(block)
    alphabet = block[0]
    table = np.zeros(N_CLASSES * alphabet, dtype=np.int64)
    table[0] = 70000
    bad = block[:table_at] + encode_ints(table) + block[words_at:]
    with pytest.raises(CorruptDataError, match="probability table"):
        decode_rows(bad, 50, 4, chain_neighbours(50), "test")


def test_flipped_words_never_crash():
    values, block = _block()
    _, words_at, bits_at = _fields(block)
    rng = np.random.default_rng(0)
    for _ in range(200):
        bad = bytearray(block)
        pos = int(rng.integers(words_at + 4, bits_at))
        bad[pos] ^= 1 << int(rng.integers(0, 8))
        try:
            decoded, _ = decode_rows(bytes(bad), 50, 4, chain_neighbours(50), "test")
        except CorruptDataError:
            continue
        assert decoded.shape == (50, 4) and np.abs(decoded).max() < 2**52


def test_one_class_fast_path_codes_what_row_by_row_coding_does():
    """A single column without neighbours is coded with one fixed model; the format defines the
    lazily built per-symbol model: both must give the same words."""
    import constriction

    rng = np.random.default_rng(2)
    probs = rng.integers(0, 50, 12).astype(np.float64)
    sym = rng.choice(12, 5000, p=(probs + 1e-3) / (probs + 1e-3).sum()).astype(np.int32)
    fixed = constriction.stream.queue.RangeEncoder()
    fixed.encode(sym, constriction.stream.model.Categorical(probs, perfect=False))
    lazy = constriction.stream.queue.RangeEncoder()
    lazy.encode(sym, constriction.stream.model.Categorical(perfect=False), np.tile(probs, (sym.size, 1)))
    assert np.array_equal(fixed.get_compressed(), lazy.get_compressed())


def test_sparse_integer_blocks_are_range_coded():
    from vhma.format.integers import decode_ints

    rng = np.random.default_rng(5)
    values = np.where(rng.random(200_000) < 0.002, rng.choice([-1, 1], 200_000), 0)
    block = encode_ints(values)
    assert block[1] == 2  # layout 2: range-coded
    assert len(block) < 0.9 * len(encode_ints(values, range_coded=False))
    decoded, used = decode_ints(block + b"tail", values.size, "t")
    assert used == len(block) and np.array_equal(decoded, values)
    dense = rng.integers(-1000, 1000, 5000)  # uniform values: zstd's layouts are as small
    assert encode_ints(dense)[1] in (0, 1)


def test_a_trial_level_weighs_the_layouts_there_and_codes_the_zstd_ones_at_the_level(monkeypatch):
    """``trial_level``: layout 2 is coded and weighed at the trial level; where it wins, that block is
    the one kept; where the zstd layouts win, they are coded again at the level asked. Both decode."""
    import vhma.format.integers as integers

    rng = np.random.default_rng(8)
    sparse = np.where(rng.random(100_000) < 0.003, rng.choice([-1, 1], 100_000), 0)
    repeated = np.tile(rng.integers(-3, 4, 997), 60)  # long repeats: zstd's matches win
    levels: list[int] = []
    compress = integers.encode_zstd_block

    def spy(flat, level):
        levels.append(level)
        return compress(flat, level)

    monkeypatch.setattr(integers, "encode_zstd_block", spy)
    kept = encode_ints(sparse, 19, trial_level=3)
    assert levels == [3]  # layout 2 won at the trial level: no zstd coding at 19
    assert kept[1] == 2 and kept == encode_ints(sparse, 3)
    levels.clear()
    coded = encode_ints(repeated, 19, trial_level=3)
    assert coded[1] in (0, 1) and levels == [3, 19]
    assert coded == encode_ints(repeated, 19, range_coded=False)
    levels.clear()  # layout 2 not allowed: nothing to weigh, the zstd layouts coded once, at the level
    assert encode_ints(repeated, 19, range_coded=False, trial_level=3) == coded and levels == [19]
    levels.clear()
    assert encode_ints(repeated[:100], 19, trial_level=3) == encode_ints(repeated[:100], 19) and levels == [19, 19]
    for block, values in ((kept, sparse), (coded, repeated)):
        decoded, used = decode_ints(block, values.size, "t")
        assert used == len(block) and np.array_equal(decoded, values)
    assert encode_ints(repeated, 9, trial_level=9) == encode_ints(repeated, 9)


@pytest.mark.parametrize("n", [65535, 65536, 70001, 131071, 196608 + 7, 250_000])
def test_counts_beyond_the_table_range_are_scaled_into_it(n):
    """Frequent symbols are counted far beyond 65535: the stored table is scaled, never refused."""
    rng = np.random.default_rng(n)
    sparse = np.where(rng.random(n) < 0.01, rng.integers(-3, 4, n), 0)[:, None]
    # row by row (neighbours), a row must cost 2 bits on average: denser values, zeros still beyond 65535
    dense = np.where(rng.random(n) < 0.5, rng.integers(-3, 4, n), 0)[:, None]
    for values, neighbours in ((sparse, None), (dense, chain_neighbours(n))):
        block = encode_rows(values, neighbours)
        assert np.array_equal(decode_rows(block, n, 1, neighbours, "t")[0], values)


def test_row_limit_of_row_by_row_blocks():
    from vhma.format.context import MAX_ROWS

    with pytest.raises(ValueError, match="at most"):
        encode_rows(np.zeros((MAX_ROWS + 1, 2), dtype=np.int64), None)
    with pytest.raises(CorruptDataError, match="more than a context block"):
        decode_rows(encode_rows(np.zeros((4, 2), dtype=np.int64), None), MAX_ROWS + 1, 2, None, "t")
    one = np.zeros((MAX_ROWS + 1, 1), dtype=np.int64)  # one column, no neighbours: one call, no limit
    assert np.array_equal(decode_rows(encode_rows(one, None), MAX_ROWS + 1, 1, None, "t")[0], one)


def test_large_integer_blocks_compress_their_layouts_at_once_to_the_same_bytes(monkeypatch):
    """Both layouts of a large block are compressed in two threads; the block is the one a single
    thread makes (and decodes back)."""
    import vhma.format.zstd_blocks as zstd_blocks

    rng = np.random.default_rng(5)
    values = (rng.standard_normal(40000) * 3000).astype(np.int64)
    threaded = encode_ints(values)
    monkeypatch.setattr(zstd_blocks, "PARALLEL_BYTES", 1 << 62)
    assert encode_ints(values) == threaded
    assert np.array_equal(decode_ints(threaded, values.size, "test")[0], values)

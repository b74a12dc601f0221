"""Context-adaptive range coding of integer rows (the residual model's per-point and per-frame values).

A *context block* codes an integer array ``(n, c)`` row by row. Each value's magnitude is one symbol
of a small alphabet, coded with a range coder (``constriction``) under the probability table of its
*class*; the sign and the low mantissa bits go to a raw bit stream. The class predicts the value's
scale from what the decoder already has: the magnitudes of the same column in the row's *earlier
neighbours* (mesh neighbours of a point, or the previous frame), blended with the column's mean
magnitude. Values of one column of a point's neighbourhood share their scale, which zstd's
order-0 literals cannot exploit (``vhma bench rd`` reports the sizes).

Layout::

    u8   alphabet     magnitude symbols (8..106)
    u8   classes      N_CLASSES
    f2   scale[c]     mean magnitude of each column (float16, finite, >= 0)
    ...  table        integer block (N_CLASSES x alphabet counts, each 0..65535)
    u32  words        range coder words, then the words (u32 little-endian)
    u32  bits         raw bits, then ceil(bits / 8) bytes

Magnitude ``a`` is its own symbol below 8; above, ``e`` its bit length and ``t`` the bit below the
leading one give symbol ``8 + 2 (e - 4) + t``, and the ``e - 2`` bits below follow raw, after the sign
bit (present for every non-zero value). All arithmetic that picks a class is exact or correctly
rounded IEEE, so every machine decodes the same classes.
"""

from __future__ import annotations

import struct

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.container import Reader
from vhma.format.zstd_blocks import decode_plain_ints, encode_plain_ints

__all__ = ["encode_rows", "decode_rows", "chain_neighbours", "neighbour_sums", "N_CLASSES", "MAX_ROWS", "max_rows"]

N_CLASSES = 32
_DIRECT = 8
_MAX_BITS = 52
_MAX_ALPHABET = _DIRECT + 2 * (_MAX_BITS - 3)
_MAX_COUNT = 65535
#: weight of the neighbours' mean magnitude against the column's (the rest)
_NEIGHBOUR_WEIGHT = 0.7
#: class thresholds: sigma >= 2 ** (j / 2 - 3) for j = 0 .. N_CLASSES - 2 (exact: ldexp and sqrt)
_THRESHOLDS = np.array([np.ldexp(np.sqrt(2.0) if j % 2 else 1.0, j // 2 - 3) for j in range(N_CLASSES - 1)])
#: most rows of a block decoded row by row (each row costs a model look-up: this bounds the decoding
#: time a block may demand); a single column without neighbours is decoded in one call and has no
#: such limit
MAX_ROWS = 1 << 18
#: rows a block decoded row by row may hold beyond :data:`ROW_FLOOR`, per byte of its coded symbols and
#: raw bits: a row costs at least 2 bits (real blocks use many more), so a short payload cannot
#: declare a long loop (an all-zero row under a skewed table costs almost nothing)
ROWS_PER_CODED_BYTE = 4
ROW_FLOOR = 4096
#: rows coded per range coder call by the encoder (bounds its probability table's memory)
_ENCODE_CHUNK = 4096


def max_rows(coded_bytes: int) -> int:
    """Most rows a context block decoded row by row may hold with ``coded_bytes`` bytes of range-coded
    words and raw bits (at most :data:`MAX_ROWS`)."""
    return min(MAX_ROWS, ROW_FLOOR + ROWS_PER_CODED_BYTE * coded_bytes)


def chain_neighbours(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(ptr, idx)`` where row ``t`` has the single earlier neighbour ``t - 1`` (a time series)."""
    return np.concatenate([[0], np.arange(n, dtype=np.int64)]), np.arange(max(n - 1, 0), dtype=np.int64)


def _no_neighbours(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)


def _bit_length(a: np.ndarray) -> np.ndarray:
    """Bit length of non-negative int64 values below 2**52 (exact through float64)."""
    return np.frexp(a.astype(np.float64))[1].astype(np.int64)


def _classes(scale: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Class of each value from its column scale and the summed magnitudes of its earlier neighbours."""
    with np.errstate(invalid="ignore", over="ignore"):
        mean = sums.astype(np.float64) / np.maximum(counts, 1)[..., None]
        sigma = np.where(counts[..., None] > 0, _NEIGHBOUR_WEIGHT * mean + (1.0 - _NEIGHBOUR_WEIGHT) * scale,
                         scale)
    return np.searchsorted(_THRESHOLDS, sigma, side="right")


def neighbour_sums(values: np.ndarray, neighbours) -> tuple[np.ndarray, np.ndarray]:
    """``(sums, counts)``: per row, the sum of ``values`` (n, c) over its earlier neighbours, and how many."""
    ptr, idx = neighbours
    counts = np.diff(ptr)
    sums = np.zeros(values.shape, dtype=np.int64)
    has = np.flatnonzero(counts)  # rows with neighbours: their runs of idx, summed run by run
    if has.size:
        gathered = np.asarray(values, dtype=np.int64)[idx[:ptr[-1]]]
        sums[has] = np.add.reduceat(gathered, ptr[has], axis=0)
    return sums, counts


def _probabilities(table: np.ndarray) -> np.ndarray:
    probs = table.astype(np.float64)
    empty = probs.sum(axis=1) == 0
    probs[empty] = 1.0  # a class no value uses (a hostile file may still name it)
    return probs


def _check_neighbours(neighbours, n: int) -> tuple[np.ndarray, np.ndarray]:
    if neighbours is None:
        return _no_neighbours(n)
    ptr, idx = neighbours
    if ptr.shape != (n + 1,):
        raise ValueError(f"neighbour structure for {ptr.size - 1} rows, expected {n}")
    return ptr, idx


def encode_rows(values: np.ndarray, neighbours=None, level: int = 19) -> bytes:
    """Code an integer array ``(n, c)`` (|values| < 2**52) as one context block.

    ``neighbours`` is ``(ptr, idx)``: the earlier rows ``idx[ptr[i]:ptr[i + 1]]`` (all ``< i``) whose
    magnitudes predict row ``i``'s scale; None: the column scales alone.
    """
    import constriction

    v = np.asarray(values, dtype=np.int64)
    if v.ndim != 2:
        raise ValueError("encode_rows takes a 2-D array")
    n, c = v.shape
    if n > MAX_ROWS and not (c == 1 and neighbours is None):
        raise ValueError(f"{n} rows: a context block decoded row by row holds at most {MAX_ROWS}")
    ptr, idx = _check_neighbours(neighbours, n)
    a = np.abs(v)
    if a.size and int(a.max()) >= 1 << _MAX_BITS:
        raise ValueError("values beyond 2**52")
    with np.errstate(over="ignore"):
        scale = (a.mean(axis=0) if n else np.zeros(c)).astype(np.float16)
    scale = np.where(np.isfinite(scale), scale, np.float16(65504.0)).astype(np.float16)
    if neighbours is None:  # each column's class is its scale's
        cls = np.broadcast_to(np.searchsorted(_THRESHOLDS, scale.astype(np.float64), side="right"), (n, c)).reshape(-1)
    else:
        sums, counts = neighbour_sums(a, (ptr, idx))
        cls = _classes(scale.astype(np.float64)[None, :], sums, counts).reshape(-1)
    flat = a.reshape(-1)
    # magnitudes below 8 are their own symbols and own one raw bit (the sign) where non-zero; only
    # the larger ones (few in real blocks) need their bit length. Raw bits are worked out for the
    # non-zero values alone (``signed``; ``wide``: those of them of 8 or more)
    signed = np.flatnonzero(flat)
    wide = np.flatnonzero(flat[signed] >= _DIRECT)
    big = signed[wide]
    fb = flat[big]
    e = _bit_length(fb)
    sym = flat.astype(np.int32)  # (values of 2**31 or more wrap here, and are all replaced)
    sym[big] = _DIRECT + 2 * (e - 4) + ((fb >> (e - 2)) & 1)
    nbits = np.ones(signed.size, dtype=np.int64)  # the sign, then the mantissa below the top two bits
    nbits[wide] = e - 1
    alphabet = int(max(_DIRECT, sym.max(initial=0) + 1))
    alphabet += alphabet % 2  # symbols above the direct ones come in pairs
    if neighbours is None and c == 1:  # one class
        table = np.zeros((N_CLASSES, alphabet), dtype=np.int64)
        if n:
            table[cls[0]] = np.bincount(sym, minlength=alphabet)
    else:
        table = np.bincount(cls * alphabet + sym, minlength=N_CLASSES * alphabet).astype(np.int64).reshape(
            N_CLASSES, alphabet)
    peak = table.max(axis=1, keepdims=True)
    scaled = np.where(peak > _MAX_COUNT, (table * _MAX_COUNT) // np.maximum(peak, 1), table)  # exact integers
    table = np.where(table > 0, np.maximum(scaled, 1), 0).astype(np.int64)
    probs = _probabilities(table)
    encoder = constriction.stream.queue.RangeEncoder()
    if c == 1 and neighbours is None:  # one class for every value: one fixed model (the same coding)
        if sym.size:
            encoder.encode(sym, constriction.stream.model.Categorical(probs[cls[0]], perfect=False))
    else:
        model = constriction.stream.model.Categorical(perfect=False)
        for s0 in range(0, sym.size, _ENCODE_CHUNK):
            s1 = min(sym.size, s0 + _ENCODE_CHUNK)
            encoder.encode(sym[s0:s1], model, probs[cls[s0:s1]])
    words = np.asarray(encoder.get_compressed(), dtype="<u4")
    total = int(nbits.sum())
    if not (c == 1 and neighbours is None) and n > max_rows(4 * words.size + -(-total // 8)):
        raise ValueError(f"{n} rows in {4 * words.size} bytes of code: more rows than a decoder accepts "
                         "for so little data")
    # raw bits: the sign of every non-zero value, then the mantissa below the top two bits
    field = (v.reshape(-1)[signed] < 0).astype(np.int64)
    low = e - 2
    field[wide] = (field[wide] << low) | (fb & ((np.int64(1) << low) - 1))
    bits = np.zeros(total, dtype=np.uint8)
    start = np.cumsum(nbits) - nbits
    bits[start] = (field >> (nbits - 1)) & 1  # every field's first bit
    start, field, nbits = start[wide], field[wide], nbits[wide]  # only large magnitudes own more
    for j in range(1, int(nbits.max(initial=0))):  # bit j of every field that long, most significant first
        has = np.flatnonzero(nbits > j)
        bits[start[has] + j] = (field[has] >> (nbits[has] - 1 - j)) & 1
    return (struct.pack("<BB", alphabet, N_CLASSES) + scale.astype("<f2").tobytes()
            + encode_plain_ints(table, level) + struct.pack("<I", words.size) + words.tobytes()
            + struct.pack("<I", total) + np.packbits(bits).tobytes())


#: per magnitude symbol: raw bits it owns (sign and low mantissa bits), whether it is an
#: exponent class (s >= 8), and the value of its two leading bits (s < 8: the value itself)
_SYMBOLS = np.arange(_MAX_ALPHABET, dtype=np.int64)
_BIG = _SYMBOLS >= _DIRECT
_EXPONENT = np.where(_BIG, (_SYMBOLS - _DIRECT) // 2 + 4, 0)
_RAW_BITS = np.where(_SYMBOLS > 0, 1 + np.where(_BIG, _EXPONENT - 2, 0), 0)
_TOP = np.where(_BIG, (np.int64(1) << np.maximum(_EXPONENT - 1, 0))
                | (((_SYMBOLS - _DIRECT) & 1) << np.maximum(_EXPONENT - 2, 0)), _SYMBOLS)
#: per raw field width ``k``: the mask of its ``k - 1`` bits below the sign
_LOW_MASK = (np.int64(1) << np.maximum(np.arange(64, dtype=np.int64) - 1, 0)) - 1


class _RawBits:
    """A context block's raw bit stream, read as fields of up to 51 bits by one gather per call.

    ``words[q]`` holds the 8 bytes from byte ``q`` on as a big-endian integer, so the field of ``n``
    bits at bit ``k`` (most significant bit first) is ``(words[k >> 3] << (k & 7)) >> (64 - n)``.
    """

    def __init__(self, data: bytes, total: int) -> None:
        padded = np.zeros(len(data) + 8, dtype=np.uint64)
        padded[:len(data)] = np.frombuffer(data, dtype=np.uint8)
        n = len(data) + 1
        words = np.zeros(n, dtype=np.uint64)
        for i in range(8):
            words |= padded[i:i + n] << np.uint64(56 - 8 * i)
        self.words = words
        self.total = total

    def fields(self, start: np.ndarray, nbits: np.ndarray) -> np.ndarray:
        """The fields of ``nbits`` (1..51) bits starting at bits ``start``, as int64."""
        w = self.words[start >> 3] << (start & 7).astype(np.uint64)
        return (w >> (64 - nbits).astype(np.uint64)).astype(np.int64)


def _values(sym: np.ndarray, raw: _RawBits, bit: int, what: str) -> tuple[np.ndarray, int]:
    """Signed values of magnitude symbols ``sym``, their raw bits read from bit ``bit`` on."""
    nz = np.flatnonzero(sym)
    if not nz.size:
        return sym.copy(), bit
    s = sym[nz]
    nbits = _RAW_BITS[s]  # the sign, then the mantissa below the top two bits
    ends = np.cumsum(nbits)
    width = int(ends[-1])
    if bit + width > raw.total:
        raise CorruptDataError(f"{what}: raw bits overrun their stream")
    field = raw.fields(bit + ends - nbits, nbits)
    low = nbits - 1
    a = np.where(_BIG[s], _TOP[s] | (field & ((np.int64(1) << low) - 1)), s)
    out = np.zeros(sym.shape, dtype=np.int64)
    out[nz] = np.where((field >> low) == 1, -a, a)
    return out, bit + width


def _magnitudes(sym: np.ndarray, raw: _RawBits, bit: int, what: str) -> tuple[np.ndarray, int]:
    """Magnitudes of one row's symbols ``sym`` (some of them 8 or more), their raw bits read from bit
    ``bit`` on: the absolute values of :func:`_values`, the signs skipped."""
    nbits = _RAW_BITS[sym]  # the sign, then the mantissa below the top two bits
    ends = nbits.cumsum()
    width = int(ends[-1])
    if bit + width > raw.total:
        raise CorruptDataError(f"{what}: raw bits overrun their stream")
    big = (sym >= _DIRECT).nonzero()[0]
    s, k = sym[big], nbits[big]
    out = sym.copy()
    out[big] = _TOP[s] | (raw.fields(bit + ends[big] - k, k) & _LOW_MASK[k])
    return out, bit + width


def _decode_row_by_row(decoder, probs: np.ndarray, scale: np.ndarray, ptr: np.ndarray, idx: np.ndarray,
                       raw: _RawBits, n: int, c: int, what: str) -> tuple[np.ndarray, int]:
    """The values of a context block with neighbours, row by row; ``(values, raw bits used)``.

    A row's classes need the exact magnitudes of its earlier neighbours. A symbol below 8 is its own
    magnitude, so only rows holding a larger symbol read their raw bits inside the loop (at the bit
    where the symbols before them end); the signed values of every row come from one pass over all
    symbols at the end, in the same order the raw bits were written.
    """
    import constriction

    model = constriction.stream.model.Categorical(perfect=False)
    if c == 0:
        return np.zeros((n, 0), dtype=np.int64), 0
    # mag holds every row's magnitudes: its symbols, except in rows holding a symbol of 8 or more,
    # whose symbols are kept aside until the values are read
    mag = np.zeros((n, c), dtype=np.int64)
    aside = {}
    counts = np.diff(ptr).tolist()
    starts = ptr.tolist()
    neighbour_rows = [idx[a:b] for a, b in zip(starts[:-1], starts[1:])]
    # the class arithmetic of _classes, row by row: (0.7 * (A / k)) + (1 - 0.7) * scale
    lone = probs[_classes(scale, np.zeros(c, dtype=np.int64), np.zeros((), dtype=np.int64))]
    tail = (1.0 - _NEIGHBOUR_WEIGHT) * scale
    weight = _NEIGHBOUR_WEIGHT
    classes_of = _THRESHOLDS.searchsorted
    add = np.add.reduce
    bit = 0  # raw bits owned by the symbols of rows [0, done)
    done = 0
    for i in range(n):
        k = counts[i]
        if k == 1:
            row_probs = probs[classes_of(weight * (mag[neighbour_rows[i][0]] / 1) + tail, side="right")]
        elif k:
            row_probs = probs[classes_of(weight * (add(mag[neighbour_rows[i]], axis=0) / k) + tail, side="right")]
        else:
            row_probs = lone
        try:
            row = decoder.decode(model, row_probs)
        except Exception as exc:  # noqa: BLE001 (any failure of the coder on hostile data)
            raise CorruptDataError(f"{what}: invalid range-coded data ({exc})") from None
        mag[i] = row
        if row.max() >= _DIRECT:
            bit += int(_RAW_BITS[mag[done:i]].sum())  # rows done..i-1 hold their symbols
            symbols = mag[i].copy()
            mag[i], bit = _magnitudes(symbols, raw, bit, what)
            aside[i] = symbols
            done = i + 1
    for i, symbols in aside.items():
        mag[i] = symbols
    out, bit = _values(mag.reshape(-1), raw, 0, what)
    return out.reshape(n, c), bit


def decode_rows(block: bytes, n: int, c: int, neighbours, what: str) -> tuple[np.ndarray, int]:
    """Decode a context block of ``(n, c)`` values from the start of ``block``; ``(values, bytes used)``.

    ``neighbours`` must be what the encoder was given (None: none). Every malformation, including a
    range-coded stream that does not end where it should, raises :class:`CorruptDataError`.
    """
    import constriction

    if n > MAX_ROWS and not (c == 1 and neighbours is None):
        raise CorruptDataError(f"{what}: {n} rows, more than a context block may hold ({MAX_ROWS})")
    ptr, idx = _check_neighbours(neighbours, n)
    r = Reader(block, what)
    alphabet, classes = r.unpack("BB")
    if classes != N_CLASSES:
        raise CorruptDataError(f"{what}: {classes} context classes, expected {N_CLASSES}")
    if not (_DIRECT <= alphabet <= _MAX_ALPHABET and alphabet % 2 == 0):
        raise CorruptDataError(f"{what}: invalid alphabet size {alphabet}")
    scale = np.frombuffer(r.take(2 * c), dtype="<f2").astype(np.float64)
    if not (np.all(np.isfinite(scale)) and np.all(scale >= 0)):
        raise CorruptDataError(f"{what}: invalid column scales")
    table, used = decode_plain_ints(r.data[r.pos:], N_CLASSES * alphabet, f"{what} table")
    r.take(used)
    if table.size and (table.min() < 0 or table.max() > _MAX_COUNT):
        raise CorruptDataError(f"{what}: probability table counts outside 0..{_MAX_COUNT}")
    probs = _probabilities(table.reshape(N_CLASSES, alphabet))
    words = np.frombuffer(r.take(4 * r.u32()), dtype="<u4").astype(np.uint32)
    total = r.u32()
    if not (c == 1 and neighbours is None) and n > max_rows(4 * words.size + -(-total // 8)):
        raise CorruptDataError(f"{what}: {n} rows cannot be coded in {4 * words.size + -(-total // 8)} bytes "
                               f"(at most {max_rows(4 * words.size + -(-total // 8))})")
    raw = _RawBits(r.take(-(-total // 8)), total)
    try:
        decoder = constriction.stream.queue.RangeDecoder(words)
    except Exception as exc:  # noqa: BLE001 (any failure of the coder on hostile data)
        raise CorruptDataError(f"{what}: invalid range-coded data ({exc})") from None

    def decode(count: int, model, *args) -> np.ndarray:
        try:
            return np.asarray(decoder.decode(model, *args), dtype=np.int64).reshape(count)
        except Exception as exc:  # noqa: BLE001
            raise CorruptDataError(f"{what}: invalid range-coded data ({exc})") from None

    if c == 1 and neighbours is None:  # every value in the same class: one call, one fixed model
        cls = int(np.searchsorted(_THRESHOLDS, scale[0], side="right"))  # no neighbours: the scale's
        sym = decode(n, constriction.stream.model.Categorical(probs[cls], perfect=False), n) if n else \
            np.zeros(0, dtype=np.int64)
        out, bit = _values(sym, raw, 0, what)
        out = out.reshape(n, 1)
    else:
        out, bit = _decode_row_by_row(decoder, probs, scale, ptr, idx, raw, n, c, what)
    if bit != total:
        raise CorruptDataError(f"{what}: {total - bit} raw bits left over")
    if not decoder.maybe_exhausted():
        raise CorruptDataError(f"{what}: range-coded data does not end where it should")
    return out, r.pos

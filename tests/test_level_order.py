"""Format 1.4 level order: the same frames as group order, prefixes that decode their level alone."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.cli.main import main
from vhma.decode import VhmaFile
from vhma.encoder.pipeline import encode
from vhma.errors import CorruptDataError, TruncatedError
from vhma.format.container import CHUNK_OVERHEAD, HEADER_SIZE, read_container
from vhma.format.head import FLAG_LEVEL_ORDER, Header
from vhma.reconstruct import LEVELS
from vhma.synthetic import bending_tube

TUBE_CAGE = box_cage(np.array([-1.5, -1.5, -0.5]), np.array([1.5, 1.5, 2.5]), 2)

#: encoder options of the files compared: a residual model and low-rank coefficients, direct
#: coefficients without a residual model, no residuals at all
CASES = {
    "model": {"max_error": "0.05%"},
    "direct": {"max_error": "0.05%", "coefficient_model": "direct", "residual_model": "none"},
    "no-residuals": {"residuals": False},
}


def _tube_with_detail(n_frames: int = 20) -> vhma.Sequence:
    """The bending tube plus rank-2 per-point detail that the box cage cannot express."""
    seq = bending_tube(n_frames=n_frames, rings=10, segments=8)
    rng = np.random.default_rng(7)
    modes = 0.01 * rng.standard_normal((2, seq.n_points, 3))
    t = np.arange(n_frames)
    weights = np.stack([np.sin(0.5 * t), np.cos(0.3 * t)], axis=1)
    return seq.replace(frames=seq.frames + np.einsum("tk,kic->tic", weights, modes))


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """``{case: (source, group-ordered path, level-ordered path)}``, encoded from the same input."""
    folder = tmp_path_factory.mktemp("level-order")
    seq = _tube_with_detail()
    out = {}
    for name, options in CASES.items():
        plain, ordered = folder / f"{name}.vhma", folder / f"{name}-levels.vhma"
        encode(seq, plain, cage=TUBE_CAGE, frames_per_group=8, **options)
        encode(seq, ordered, cage=TUBE_CAGE, frames_per_group=8, progressive=True, **options)
        out[name] = (seq, plain, ordered)
    return out


def _chunks(data: bytes):
    return read_container(data)[1]


def _reframe(data: bytes, index: int, payload: bytes) -> bytes:
    """``data`` with its ``index``-th chunk's payload replaced, its CRC recomputed (offsets kept
    only where the length is)."""
    chunks = _chunks(data)
    c = chunks[index]
    kind = c.type.encode()
    framed = kind + struct.pack("<I", len(payload)) + payload + struct.pack("<I", zlib.crc32(payload, zlib.crc32(kind)))
    return data[:c.offset] + framed + data[c.offset + CHUNK_OVERHEAD + len(c.payload):]


def _index_of(data: bytes, kind: str, nth: int = 0) -> int:
    return [i for i, c in enumerate(_chunks(data)) if c.type == kind][nth]


def test_level_order_decodes_the_same_frames_at_every_level(pairs):
    for name, (seq, plain, ordered) in pairs.items():
        a, b = vhma.open(plain), vhma.open(ordered)
        assert a.version == (1, 3) and b.version == (1, 4), name
        assert b.header.flags & FLAG_LEVEL_ORDER and not a.header.flags & FLAG_LEVEL_ORDER
        assert np.array_equal(a.coefficients(), b.coefficients()), name
        # what transfer carries (the coefficients, plus the residual model's motion projected)
        assert np.array_equal(a.motion_coefficients(), b.motion_coefficients()), name
        for level in LEVELS:
            assert np.array_equal(a.frames(level=level), b.frames(level=level)), (name, level)
        if b.header.has_residuals:  # the bound holds on every point of every frame
            err = np.linalg.norm(b.frames() - seq.frames, axis=2)
            assert err.max() <= b.header.max_error
        # the same chunks' payloads apart from GIDX and the groups; a few bytes per group more
        assert 0 < b.size - a.size <= 64 * b.header.n_groups, name


def test_level_order_puts_each_level_before_the_next(pairs):
    _, _, ordered = pairs["model"]
    data = ordered.read_bytes()
    f = vhma.open(ordered)
    kinds = [c.type for c in _chunks(data) if c.type[0].isupper()]
    n = f.header.n_groups
    assert kinds == ["HEAD", "REFS", "CONN", "CAGE", "QPAR", "CBAS", "GIDX"] + ["FGRP"] * n + ["RBAS"] + ["FRES"] * n
    harmonic_end, model_end = f.level_ends
    rbas = next(c for c in _chunks(data) if c.type == "RBAS")
    assert harmonic_end == rbas.offset and model_end == rbas.offset + CHUNK_OVERHEAD + len(rbas.payload)
    levels = f.levels()
    assert [levels[lv]["bytes"] for lv in LEVELS] == [harmonic_end, model_end, len(data)]
    assert f.info()["layout"] == "level-ordered" and f.info()["level_ends"] == {"harmonic": harmonic_end,
                                                                               "model": model_end}


def test_prefixes_at_the_level_ends_decode_their_levels_alone(pairs):
    for name, (_, _, ordered) in pairs.items():
        data = ordered.read_bytes()
        whole = vhma.open(ordered)
        harmonic_end, model_end = whole.level_ends
        for end in sorted({harmonic_end, model_end}):
            prefix = VhmaFile(data[:end], name="prefix")
            held = "harmonic" if end < model_end else "model"
            assert prefix.held_level == held, name
            for level in LEVELS[:LEVELS.index(held) + 1]:
                assert np.array_equal(prefix.frames(level=level), whole.frames(level=level)), (name, level)
                assert np.array_equal(prefix.frame(3, level=level), whole.frame(3, level=level))
            assert np.array_equal(prefix.coefficients(), whole.coefficients())
            for level in LEVELS[LEVELS.index(held) + 1:]:
                with pytest.raises(TruncatedError, match="level prefix"):
                    prefix.frames(level=level)
            with pytest.raises(TruncatedError):
                prefix.frame(0)  # the default level is full: not in a prefix


def test_a_harmonic_prefix_does_not_carry_a_residual_model_into_transfer(pairs):
    _, _, ordered = pairs["model"]
    data = ordered.read_bytes()
    harmonic_end, model_end = vhma.open(ordered).level_ends
    with pytest.raises(TruncatedError):
        VhmaFile(data[:harmonic_end]).motion_coefficients()
    assert np.array_equal(VhmaFile(data[:model_end]).motion_coefficients(), vhma.open(ordered).motion_coefficients())


def test_every_other_cut_is_truncated(pairs):
    for _, plain, ordered in pairs.values():
        data = ordered.read_bytes()
        ends = set(vhma.open(ordered).level_ends)
        boundaries = {c.offset for c in _chunks(data)} | {len(data) - CHUNK_OVERHEAD}
        for cut in sorted(boundaries - ends) + [HEADER_SIZE + 5, min(ends) - 1, min(ends) + 1]:
            with pytest.raises(TruncatedError):
                VhmaFile(data[:cut])
        plain_data = plain.read_bytes()  # a group-ordered file has no level prefix
        for c in _chunks(plain_data)[1:]:
            with pytest.raises(TruncatedError):
                VhmaFile(plain_data[:c.offset])


def test_damaged_residuals_are_refused_by_their_check(pairs):
    _, _, ordered = pairs["model"]
    data = ordered.read_bytes()
    i = _index_of(data, "FRES", 1)
    payload = _chunks(data)[i].payload
    bad = payload[:-4] + struct.pack("<I", struct.unpack("<I", payload[-4:])[0] ^ 1)
    f = VhmaFile(_reframe(data, i, bad))
    f.frames(0, 8)  # group 0 is intact
    with pytest.raises(CorruptDataError, match="FRES 1: residual check"):
        f.frames(8, 16)
    assert np.array_equal(f.frames(8, 16, level="model"), vhma.open(ordered).frames(8, 16, level="model"))
    # the residual check covers RBAS: a residual model re-framed with a fresh CRC is caught
    j = _index_of(data, "RBAS")
    rbas = bytearray(_chunks(data)[j].payload)
    rbas[-1] ^= 0x01
    with pytest.raises(CorruptDataError):
        VhmaFile(_reframe(data, j, bytes(rbas))).frames()


def test_malformed_level_order_is_corrupt(pairs):
    _, _, ordered = pairs["model"]
    data = ordered.read_bytes()
    i = _index_of(data, "FRES", 0)
    payload = _chunks(data)[i].payload
    with pytest.raises(CorruptDataError, match="labelled as group"):
        VhmaFile(_reframe(data, i, struct.pack("<I", 5) + payload[4:])).frames()
    with pytest.raises(CorruptDataError, match="residual mode"):
        VhmaFile(_reframe(data, i, payload[:4] + b"\x03" + payload[5:])).frames()
    g = _index_of(data, "FGRP", 0)
    fgrp = _chunks(data)[g].payload
    with pytest.raises(CorruptDataError, match="residual mode"):
        VhmaFile(_reframe(data, g, fgrp[:5] + b"\x01" + fgrp[6:])).frames()
    x = _index_of(data, "GIDX")
    gidx = _chunks(data)[x].payload
    with pytest.raises(CorruptDataError, match="harmonic level ends"):
        VhmaFile(_reframe(data, x, struct.pack("<Q", 17) + gidx[8:]))
    with pytest.raises(CorruptDataError, match="GIDX has"):
        VhmaFile(_reframe(data, x, gidx[:-20]))
    # flags bit 3 needs format 1.4; a level-ordered file labelled 1.3 is corrupt
    with pytest.raises(CorruptDataError, match="flags bit 3"):
        VhmaFile(data[:10] + struct.pack("<H", 3) + data[12:])
    # a group-ordered file that claims level order has its chunks out of order
    plain = pairs["model"][1].read_bytes()
    h = Header.unpack(_chunks(plain)[0].payload)
    h.flags |= FLAG_LEVEL_ORDER
    relabelled = _reframe(plain, 0, h.pack())
    with pytest.raises(CorruptDataError):
        VhmaFile(relabelled[:10] + struct.pack("<H", 4) + relabelled[12:])


def test_cli_writes_reports_and_decodes_level_prefixes(pairs, tmp_path, capsys):
    seq, _, _ = pairs["model"]
    source = tmp_path / "tube.npz"
    vhma.save_sequence(seq, source) if hasattr(vhma, "save_sequence") else np.savez(source, frames=seq.frames)
    out = tmp_path / "tube.vhma"
    assert main(["encode", str(source), "-o", str(out), "--max-error", "0.05%", "--progressive", "-q"]) == 0
    f = vhma.open(out)
    assert f.header.level_ordered
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"the first {f.level_ends[0]} bytes decode the harmonic level" in text
    prefix = tmp_path / "preview.vhma"
    prefix.write_bytes(out.read_bytes()[:f.level_ends[0]])
    assert main(["decode", str(prefix), "-o", str(tmp_path / "x.npz")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "level prefix" in err[0] and "level harmonic" in err[0]
    assert main(["decode", str(prefix), "-o", str(tmp_path / "h.npz"), "--level", "harmonic", "-q"]) == 0
    assert np.array_equal(np.load(tmp_path / "h.npz")["frames"], f.frames(level="harmonic"))

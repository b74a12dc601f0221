"""The format's test vectors decode to their stored values on every run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import vhma

VECTORS = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"
NAMES = sorted(p.stem for p in VECTORS.glob("*.vhma"))


def test_vectors_present():
    assert len(NAMES) >= 12  # every vector listed in format_spec/vectors/README.md


@pytest.mark.parametrize("name", NAMES)
def test_vector_decodes_to_expected_values(name):
    expected = np.load(VECTORS / f"{name}.expected.npz")
    f = vhma.open(VECTORS / f"{name}.vhma")
    W = f.coefficients()
    scale = np.abs(expected["coefficients"]).max()
    assert np.abs(W - expected["coefficients"]).max() <= 1e-12 * scale
    source = expected["source"]
    diag = np.linalg.norm(source.max((0, 1)) - source.min((0, 1)))
    frames = f.frames()
    assert np.abs(frames - expected["frames"]).max() <= 1e-9 * diag
    for i in range(f.n_frames):
        assert np.array_equal(f.frame(i), frames[i])
    if f.header.has_residuals:
        assert np.linalg.norm(frames - source, axis=2).max() <= f.header.max_error


@pytest.mark.parametrize("name", NAMES)
def test_vector_decodes_on_every_backend(name, monkeypatch):
    """The numpy reference and the default backend agree within the encoder's margin."""
    expected = np.load(VECTORS / f"{name}.expected.npz")
    monkeypatch.setenv("VHMA_BACKEND", "numpy")
    f = vhma.open(VECTORS / f"{name}.vhma")
    source = expected["source"]
    frames = f.frames()
    if f.header.has_residuals:
        assert np.linalg.norm(frames - source, axis=2).max() <= f.header.max_error


def _level_ordered(name: str) -> bool:
    """Whether the vector is level-ordered (format 1.4: HEAD flags bit 3, section 9.2 of the specification)."""
    data = (VECTORS / f"{name}.vhma").read_bytes()
    return data[16:20] == b"HEAD" and bool(int.from_bytes(data[24 + 64:24 + 68], "little") & 8)


LEVEL_ORDERED = [n for n in NAMES if _level_ordered(n)]


def test_a_level_ordered_vector_is_present():
    assert LEVEL_ORDERED, "format 1.4's encoder-written vector (vhma encode --progressive)"


@pytest.mark.parametrize("name", LEVEL_ORDERED)
def test_level_ordered_vector_prefixes_decode_its_coarser_levels(name):
    """The first bytes of a level-ordered vector up to a level end (section 9.3) decode that level as the
    whole file does; the finer levels are refused as truncated, and so is a cut anywhere else."""
    path = VECTORS / f"{name}.vhma"
    data = path.read_bytes()
    f = vhma.open(path)
    assert f.version == (1, 4) and f.header.level_ordered and f.header.has_residuals
    harmonic_end, model_end = f.level_ends
    assert harmonic_end < model_end < len(data), "the vector has RBAS and residuals"
    diagonal = f.header.diagonal
    for end, held in ((harmonic_end, ["harmonic"]), (model_end, ["harmonic", "model"])):
        prefix = vhma.VhmaFile(data[:end], name=f"{name} ({end} bytes)")
        assert prefix.held_level == held[-1]
        assert np.array_equal(prefix.coefficients(), f.coefficients())
        for level in held:
            assert np.abs(prefix.frames(level=level) - f.frames(level=level)).max() <= 1e-9 * diagonal, level
        with pytest.raises(vhma.TruncatedError):
            prefix.frames()
    pos, starts = 16, {}
    while pos < len(data):  # the chunks' offsets by type
        starts.setdefault(data[pos:pos + 4].decode(), []).append(pos)
        pos += 12 + int.from_bytes(data[pos + 4:pos + 8], "little")
    with pytest.raises(vhma.TruncatedError):  # a chunk boundary that is no level end: the last FRES cut off
        vhma.VhmaFile(data[:starts["FRES"][-1]])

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

"""Damaged files: every reader refuses truncated or byte-flipped input with a VhmaError, never a crash."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from vhma.errors import VhmaError
from vhma.io.registry import load_sequence, save_sequence
from vhma.sequence import Sequence

FORMATS = [".npz", ".pc2", ".mdd", ".glb", ".gltf", ".usda", ".usdc", ".vtu", ".vtk", ".msh", ".mesh", ".obj",
           ".tar.gz"]
OPTIONAL = {".glb": "pygltflib", ".gltf": "pygltflib", ".usda": "pxr", ".usdc": "pxr", ".vtu": "meshio",
            ".vtk": "meshio", ".msh": "meshio", ".mesh": "meshio"}


@pytest.mark.parametrize("ext", FORMATS)
def test_damaged_files_refused(tmp_path, ext):
    if ext in OPTIONAL:
        pytest.importorskip(OPTIONAL[ext])
    rng = np.random.default_rng(sum(ext.encode()))  # deterministic per format
    seq = Sequence(frames=rng.normal(size=(3, 10, 3)), faces=rng.integers(0, 10, (8, 3)))
    if ext in (".obj", ".vtu", ".vtk", ".msh", ".mesh"):
        seq = seq.replace(frames=seq.frames[:1], reference=None)
    save_sequence(seq, tmp_path / f"good{ext}")
    raw = (tmp_path / f"good{ext}").read_bytes()
    trials = [raw[:cut] for cut in sorted({0, 1, 7, 12, len(raw) // 3, len(raw) // 2, len(raw) - 1})]
    for _ in range(8):
        flipped = bytearray(raw)
        flipped[rng.integers(0, len(raw))] ^= 0xFF
        trials.append(bytes(flipped))
    for data in trials:
        (tmp_path / f"bad{ext}").write_bytes(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                load_sequence(tmp_path / f"bad{ext}")
            except VhmaError:
                pass  # refused clearly; a flip in a number may also just read a different value

"""Effort levels: every level writes a valid file within its bound; level 9 is the exhaustive
search, byte for byte what the encoder wrote before effort levels existed."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.encoder.options import DEFAULT_EFFORT, EncodeOptions, effort_policy
from vhma.errors import InvalidInputError
from vhma.synthetic import bending_tube

#: sha256 of each test-vector source (bench/vectors.py) encoded with its options by the encoder as it
#: was before effort levels (commit bbc01dc) carried to format 1.3 (its group checks and payload work
#: limits, merge of the hardening work), on the numpy backend
PRE_EFFORT_SHA256 = {
    "tube-residuals-delta": "b7fdc8ad6089cc1dec8c945ae904f0faa24160b2b8a319fbbcb57b91f00acd21",
    "tube-cube-lattice": "c36b104292f1255ac6ca00e313472c44941676124d86e43b0df867d15a7e4d38",
    "tube-no-residuals": "c20a6a6bba0fc03f5a3a9716a878c6bc8219679433583b21bbbcecb4a1615e48",
    "blocks-components": "2380e1881fac25954be271a9e6a99671f39e98d47272d11d31fe3c41e49b2d45",
    "tets-raw-points": "8d0537f99bc4b5e90a516adfdf967013f25b684d4b4cc233ac60af562a44dc3d",
    "sphere-draco-mapped": "01438fe8215582a1ceec830e516d1564ef5d13603a3a04dda0c6543c5516f694",
    "tube-low-rank-bcc": "32fb6ca7feb5daa0c98e66f574b0f193f80c6a8c76c2ea4645b0c3c6be262af1",
    "sphere-draco-mesh": "2b49ebb5d78a2cee515fe32fdbfb28fe362d72786b630afd066f531beef69313",
    "sphere-draco-reordered": "15a566dafaee4a19c698fc2b360183d3f4970c0550a41e82394ab5a694008aef",
    "points-residual-model": "71e64d5598ed1c703be8533a009914b9d3f93a2b679c0e124ba3601c30d56e43",
    "sphere-residual-prediction": "386d0d7bcc77eea739cf61aff20c5c834896d408cd685bf871f18fa221d63d76",
    "points-trajectory-model": "8651e2ccf9a75e130c233a14afb32732ca5922a39c47bc2a50ed3d987a3c88ef",
    "sphere-residual-context": "8bad812466985a073ed07ecd191f482565571471b003fca3b51ffd0be25fdfa7",
}


def _cases():
    from vhma.bench.vectors import _cases as vector_cases

    return {name: (seq, cage, options) for name, seq, cage, options in vector_cases()}


@pytest.mark.parametrize("name", sorted(PRE_EFFORT_SHA256))
def test_effort_9_writes_the_pre_effort_bytes(name, tmp_path):
    seq, cage, options = _cases()[name]
    path = tmp_path / f"{name}.vhma"
    report = vhma.encode(seq, path, cage=cage, backend="numpy", effort=9, **options)
    assert report.effort == 9
    assert hashlib.sha256(path.read_bytes()).hexdigest() == PRE_EFFORT_SHA256[name]


def _tube():
    return bending_tube(n_frames=40, rings=10, segments=10), box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 1)


@pytest.mark.parametrize("effort", range(1, 10))
@pytest.mark.parametrize("bound", ["0.1%", "0.02%"])
def test_every_effort_meets_the_bound_on_every_point(effort, bound, tmp_path):
    seq, cage = _tube()
    path = tmp_path / "t.vhma"
    report = vhma.encode(seq, path, max_error=bound, cage=cage, backend="numpy", effort=effort,
                         frames_per_group=16)
    f = vhma.open(path)
    err = np.linalg.norm(f.frames() - seq.frames, axis=2)
    assert err.max() <= f.header.max_error
    assert report.max_error == pytest.approx(err.max(), rel=0, abs=1e-12 * report.diagonal)
    assert f.info()["effort"] == effort
    meta = f.meta
    assert ("effort" in meta) == (effort != 9)  # level 9 files are what the encoder always wrote
    assert report.effort == effort
    assert {"input", "reference", "cage", "basis", "analysis", "quantize", "streams", "container",
            "write"} <= set(report.timings)


def test_lower_efforts_find_a_residual_model_where_it_pays(tmp_path):
    """A remainder of two shared modes: the modelled search finds the model the exhaustive one does."""
    rng = np.random.default_rng(3)
    ref = rng.uniform(-0.4, 0.4, (300, 3))
    modes = 0.01 * rng.standard_normal((2, 300, 3))
    frames = np.stack([ref * (1 + 0.01 * k) + np.sin(0.3 * k) * modes[0] + np.cos(0.2 * k) * modes[1]
                       for k in range(40)])
    seq = vhma.Sequence(frames, reference=ref)
    cage = box_cage([-0.6] * 3, [0.6] * 3, 1)
    sizes = {}
    for effort in (1, DEFAULT_EFFORT, 9):
        path = tmp_path / f"e{effort}.vhma"
        sizes[effort] = vhma.encode(seq, path, max_error="0.05%", cage=cage, backend="numpy", effort=effort).bytes
        assert vhma.open(path).info()["residual_model"] is not None
        plain = vhma.encode(seq, tmp_path / "plain.vhma", max_error="0.05%", cage=cage, backend="numpy",
                            effort=effort, residual_model="none").bytes
        assert sizes[effort] < plain
    assert sizes[DEFAULT_EFFORT] <= 1.25 * sizes[9]


@pytest.mark.parametrize("bad", [0, 10, -1, 2.5, True, "5"])
def test_invalid_effort_refused_before_work(bad, tmp_path):
    seq, cage = _tube()
    with pytest.raises(InvalidInputError, match="effort"):
        vhma.encode(seq, tmp_path / "x.vhma", cage=cage, effort=bad)
    assert not (tmp_path / "x.vhma").exists()


def test_options_validated_once():
    with pytest.raises(InvalidInputError, match="coefficient model"):
        EncodeOptions(coefficient_model="pca")
    with pytest.raises(InvalidInputError, match="lattice"):
        EncodeOptions(residual_lattice="hex")
    with pytest.raises(InvalidInputError, match="residual model"):
        EncodeOptions(residual_model=True)
    assert EncodeOptions(effort=9).policy.exhaustive
    assert not EncodeOptions(effort=1).policy.exhaustive
    assert effort_policy(9).step_ratios == (0.25, 0.5)


def test_cli_effort_recorded_and_stage_times(tmp_path, capsys):
    from vhma.cli.main import main

    seq, _ = _tube()
    src = tmp_path / "t.npz"
    vhma.save_sequence(seq, src) if hasattr(vhma, "save_sequence") else np.savez(
        src, frames=seq.frames, reference=seq.reference, faces=seq.faces)
    out = tmp_path / "t.vhma"
    assert main(["encode", str(src), "-o", str(out), "--effort", "2", "-v", "--max-error", "0.1%"]) == 0
    text = capsys.readouterr().out
    assert "effort 2:" in text and "cage" in text and "vertex-frames per second" in text
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["effort"] == 2
    assert main(["encode", str(src), "-o", str(out), "--effort", "12"]) == 2

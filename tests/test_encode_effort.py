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
#: was before effort levels (commit bbc01dc), on the numpy backend
PRE_EFFORT_SHA256 = {
    "tube-residuals-delta": "9b937f96ae83880d97b8f67defc554828ba8f359b190ca1595f3884d37c0d49b",
    "tube-cube-lattice": "cd1354d69ffbdf1e4b519029331d22439d2e8ce335a5230504ca31bcec3debac",
    "tube-no-residuals": "cf2ee6b2aa37805aa13267630c778ef0c8d123fbb3dfa4f9591c0c80c479d094",
    "blocks-components": "d29628beedebe400c703e6c9cc81b652d611f2e5677c0e2fe0fff0fad9bc4159",
    "tets-raw-points": "5677de8617af4b589238f0cd656c5f9ff85d164cbb29b6ec66fb3c9bcff2924d",
    "sphere-draco-mapped": "3f8ca1329be50fb5124ef07dd0a94391af32ee4dbb50b1ad6107281dd3ef2bfa",
    "tube-low-rank-bcc": "6d777f513ad17595799a286eb2aac9342130e510cc316868665780f02307d3c8",
    "sphere-draco-mesh": "102dc147def40d217ba400edef409d79cbc2865d1a572a0828205e2beca08c90",
    "sphere-draco-reordered": "1d4eb95eb73822b6491f1634c700def0675de5a8a6ddf50de2c807c843ab6286",
    "points-residual-model": "cb20d70d2fe27b56ca1f6d469eed09a0b5d0c21b6f6f61f73cdcbf2605584a69",
    "sphere-residual-prediction": "c95dc31dd12683285d9756a32d4df24363af4343b31f1889c0f7d06c604a0c6c",
    "points-trajectory-model": "2ad3276b7bc32913667dcec606f0821dfb2b13393700dc6162e62e251f023627",
    "sphere-residual-context": "5e0f3876388bca58d10869082285898e1e6b13521e19aa307dd9280680c3c858",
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

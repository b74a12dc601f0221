"""Decoding levels (no new bytes): harmonic, plus the residual model, plus the residuals (the bound)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import vhma
from vhma.bench.metrics import distortion, point_errors
from vhma.cage.boxes import box_cage
from vhma.cli.main import main
from vhma.encoder.pipeline import encode
from vhma.errors import InvalidInputError
from vhma.format.container import read_container
from vhma.format.groups import FGRP_PREFIX
from vhma.format.integers import decode_ints
from vhma.io.registry import load_sequence, save_sequence
from vhma.reconstruct import LEVELS, harmonic_positions
from vhma.sequence import Sequence
from vhma.synthetic import bending_tube

TUBE_CAGE = box_cage(np.array([-1.5, -1.5, -0.5]), np.array([1.5, 1.5, 2.5]), 2)


def _detailed_tube(n_frames: int = 24, seed: int = 0) -> Sequence:
    """The bending tube plus per-point detail the box cage cannot express, rank 3 over time (a
    residual model captures it)."""
    seq = bending_tube(n_frames=n_frames, rings=12, segments=10)
    rng = np.random.default_rng(seed)
    modes = 0.01 * rng.standard_normal((3, seq.n_points, 3))
    t = np.arange(n_frames)
    weights = np.stack([np.sin(0.4 * t), np.cos(0.25 * t), 0.5 * np.sin(0.9 * t)], axis=1)
    return seq.replace(frames=seq.frames + np.einsum("tk,kic->tic", weights, modes))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """``(source, {name: path})``: the detailed tube encoded with and without its models."""
    folder = tmp_path_factory.mktemp("levels")
    seq = _detailed_tube()
    options = {
        "low-rank": {},
        "direct": {"coefficient_model": "direct", "frames_per_group": 10},
        "no-model": {"residual_model": "none"},
        "no-residuals": {"residuals": False},
    }
    paths = {}
    for name, opts in options.items():
        paths[name] = folder / f"{name}.vhma"
        encode(seq, paths[name], max_error="0.05%", cage=TUBE_CAGE, **opts)
    return seq, paths


def test_full_level_is_the_default_decode_bit_for_bit(files):
    _, paths = files
    for path in paths.values():
        f = vhma.open(path)
        frames = f.frames()
        assert np.array_equal(f.frames(level="full"), frames)
        assert np.array_equal(f.frames(3, 17, level="full"), frames[3:17])
        assert np.array_equal(f.frame(11, level="full"), frames[11])
        assert np.array_equal(f.to_sequence(level="full").frames, frames)


def test_each_level_is_closer_to_the_source(files):
    seq, paths = files
    f = vhma.open(paths["low-rank"])
    assert f.header.has_residuals and f._residual_model is not None
    errors = []
    for level in LEVELS:
        decoded = f.frames(level=level)
        d = distortion(seq.frames, decoded)
        errors.append((d.max_abs, float(point_errors(seq.frames, decoded).mean()), d.kg))
    for coarse, fine in zip(errors, errors[1:]):
        assert all(b <= a for a, b in zip(coarse, fine)), errors
    assert errors[1][2] < 0.1 * errors[0][2]  # the residual model carries the detail
    assert errors[2][0] <= f.header.max_error < errors[1][0]  # the bound needs the residuals


def test_harmonic_level_is_the_harmonic_map_of_the_coefficients(files):
    _, paths = files
    for name in ("direct", "low-rank"):
        f = vhma.open(paths[name])
        expected = harmonic_positions(f.basis_matrix, f.coefficients())
        got = f.frames(level="harmonic")
        # the same map to rounding (products of other shapes: per group, or in factored form)
        assert np.abs(got - expected).max() <= 1e-12 * np.abs(expected).max()
        assert np.array_equal(f.frame(13, level="harmonic"), got[13])


def test_a_level_the_file_lacks_equals_the_one_before(files):
    _, paths = files
    f = vhma.open(paths["no-model"])
    assert f._residual_model is None
    assert np.array_equal(f.frames(level="model"), f.frames(level="harmonic"))
    sizes = f.levels()
    assert sizes["model"]["same_as"] == "harmonic" and sizes["model"]["bytes"] == sizes["harmonic"]["bytes"]
    f = vhma.open(paths["no-residuals"])
    assert not f.header.has_residuals
    assert np.array_equal(f.frames(level="full"), f.frames(level="model"))
    sizes = f.levels()
    coarsest = "model" if f._residual_model is not None else "harmonic"  # the coarsest level it equals
    assert sizes["full"]["same_as"] == coarsest and sizes["full"]["bytes"] == sizes["model"]["bytes"] == f.size
    assert "FGRP residuals" not in sizes["full"]["reads"]


def test_level_bytes_are_the_file_less_what_a_level_does_not_read(files):
    _, paths = files
    for path in paths.values():
        f = vhma.open(path)
        data = path.read_bytes()
        _, chunks = read_container(data)
        rbas = sum(len(c.payload) + 12 for c in chunks if c.type == "RBAS")
        residual_blocks = 0
        cbas = [c for c in chunks if c.type == "CBAS"]
        count = int(np.frombuffer(cbas[0].payload[:4], "<u4")[0]) if cbas else None  # the rank
        for g, c in enumerate(ch for ch in chunks if ch.type == "FGRP"):
            if c.payload[5] == 0:  # byte 5: the residual mode
                continue
            frames = f._entries[g][1]
            values = frames * count if count is not None else frames * f.header.n_functions * 3
            _, used = decode_ints(c.payload[FGRP_PREFIX:], values, "coefficients")
            _, res = decode_ints(c.payload[FGRP_PREFIX + used:], frames * f.n_points * 3, "residuals")
            residual_blocks += res
        levels = f.levels()
        assert list(levels) == list(LEVELS)
        assert levels["full"]["bytes"] == f.size
        assert levels["model"]["bytes"] == f.size - residual_blocks
        assert levels["harmonic"]["bytes"] == f.size - residual_blocks - rbas
        assert ("RBAS" in levels["model"]["reads"]) == (rbas > 0) and "RBAS" not in levels["harmonic"]["reads"]


def test_unknown_level_refused(files):
    _, paths = files
    f = vhma.open(paths["low-rank"])
    for call in (lambda: f.frames(level="coarse"), lambda: f.frame(0, level="Full"),
                 lambda: f.to_sequence(level=None)):
        with pytest.raises(InvalidInputError, match="decoding level"):
            call()


def test_cli_decode_level_and_info_levels(files, tmp_path, capsys):
    seq, paths = files
    src = tmp_path / "src.npz"
    save_sequence(seq, src)
    path = paths["low-rank"]
    f = vhma.open(path)
    for level in LEVELS:
        out = tmp_path / f"{level}.npz"
        assert main(["decode", str(path), "-o", str(out), "--level", level, "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["level"] == level
        assert np.array_equal(load_sequence(out).frames, f.frames(level=level))
    assert main(["decode", str(path), "-o", str(tmp_path / "x.npz"), "--level", "coarse"]) == 2
    capsys.readouterr()
    assert main(["info", str(path), "--levels", str(src), "--verify", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    levels = info["levels"]
    assert list(levels) == list(LEVELS)
    assert levels["full"]["max_error_percent"] == info["verify"]["max_error_percent"]
    assert levels["full"]["kg_error"] == info["verify"]["kg_error"]
    assert levels["harmonic"]["kg_error"] > levels["model"]["kg_error"] >= levels["full"]["kg_error"]
    assert levels["harmonic"]["bytes"] < levels["model"]["bytes"] < levels["full"]["bytes"] == info["bytes"]
    for v in levels.values():
        assert 0 <= v["mean_error_percent"] <= v["rms_error_percent"] <= v["max_error_percent"]
    assert main(["info", str(path), "--levels", str(src)]) == 0
    text = capsys.readouterr().out
    assert all(level in text for level in LEVELS) and "KG" in text


def test_cli_level_choices_are_the_decoder_levels():
    from vhma.cli.main import build_parser

    decode = build_parser()._subparsers._group_actions[0].choices["decode"]
    (action,) = [a for a in decode._actions if a.dest == "level"]
    assert tuple(action.choices) == LEVELS and action.default == "full"

"""The coefficient model a caller asks for: ``rest`` keeps every motion in the residual model."""

from __future__ import annotations

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.cli.main import main
from vhma.encoder.pipeline import encode
from vhma.errors import InvalidInputError
from vhma.synthetic import bending_tube

TUBE_CAGE = box_cage(np.array([-1.5, -1.5, -0.5]), np.array([1.5, 1.5, 2.5]), 2)


@pytest.mark.parametrize("effort", [5, 9])
def test_rest_model_holds_the_rest_pose_and_the_bound(tmp_path, effort):
    seq = bending_tube(n_frames=12, rings=8, segments=8)  # fewer frames than auto would try it on
    path = tmp_path / "rest.vhma"
    # format 1.5: no harmonic weights, so no harmonic motion at all
    report = encode(seq, path, max_error="0.05%", cage=TUBE_CAGE, coefficient_model="rest", effort=effort,
                    format_version="1.5")
    assert report.coefficient_model == "rest"
    f = vhma.open(path)
    assert f.meta["coefficient_model"] == "rest" and f.info()["residual_model"] is not None
    W = f.coefficients()
    assert np.array_equal(W, np.broadcast_to(W[0], W.shape))  # no harmonic motion
    assert np.allclose(f.frames(level="harmonic"), f.reference[None], atol=1e-9 * f.header.diagonal)
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= f.header.max_error
    # format 1.6 (the default): a trajectory-space model's harmonic weights put its motion in the
    # coefficients, and the harmonic level follows the frames closer than the rest pose does
    encode(seq, tmp_path / "rest16.vhma", max_error="0.05%", cage=TUBE_CAGE, coefficient_model="rest",
           effort=effort)
    g = vhma.open(tmp_path / "rest16.vhma")
    model = g.info()["residual_model"]
    assert model["harmonic_weights"] == (model["space"] == "trajectory")
    if model["harmonic_weights"]:
        assert g.version == (1, 6) and np.abs(np.diff(g.coefficients(), axis=0)).max() > 0
        still = np.linalg.norm(f.frames(level="harmonic") - seq.frames)
        assert np.linalg.norm(g.frames(level="harmonic") - seq.frames) < 0.5 * still
    assert np.linalg.norm(g.frames() - seq.frames, axis=2).max() <= g.header.max_error
    auto = encode(seq, tmp_path / "auto.vhma", max_error="0.05%", cage=TUBE_CAGE, effort=effort)
    assert auto.coefficient_model in ("direct", "low-rank")


def test_rest_model_needs_residuals_and_a_residual_model(tmp_path):
    seq = bending_tube(n_frames=6, rings=6, segments=6)
    for options in ({"residuals": False}, {"residual_model": "none"}):
        with pytest.raises(InvalidInputError, match="rest-pose coefficient model"):
            encode(seq, tmp_path / "x.vhma", cage=TUBE_CAGE, coefficient_model="rest", **options)
    with pytest.raises(InvalidInputError, match="unknown coefficient model"):
        encode(seq, tmp_path / "x.vhma", cage=TUBE_CAGE, coefficient_model="pca")


def test_cli_names_the_rest_model(tmp_path, capsys):
    seq = bending_tube(n_frames=10, rings=6, segments=6)
    source = tmp_path / "tube.npz"
    vhma.save_sequence(seq, source)
    out = tmp_path / "tube.vhma"
    assert main(["encode", str(source), "-o", str(out), "--coefficient-model", "rest", "--max-error", "0.1%"]) == 0
    assert "all motion in the residual model" in capsys.readouterr().out
    assert vhma.open(out).meta["coefficient_model"] == "rest"

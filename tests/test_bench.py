"""The rate-distortion benchmark: metrics on hand-computed cases, every baseline's decoder within its
claimed bound, and ``vhma bench --quick --json`` producing valid JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vhma.bench import baselines as bl
from vhma.bench.metrics import bbox_diagonal, bpvf, distortion, kg_error, point_errors

# --------------------------------------------------------------------------------------------------
# metrics


def test_bbox_diagonal_spans_all_frames():
    frames = np.zeros((2, 2, 3))
    frames[0, 1] = [1.0, 0.0, 0.0]
    frames[1, 1] = [0.0, 2.0, 2.0]  # the box is [0,1] x [0,2] x [0,2] only over both frames
    assert bbox_diagonal(frames) == pytest.approx(3.0)


def test_kg_error_of_a_known_perturbation():
    # one frame, two points at -1 and +1 on x: ||A - E(A)||_F = sqrt(2)
    a = np.array([[[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    b = a.copy()
    b[0, 0, 1] = 0.1  # one coordinate off by 0.1: ||A - A'||_F = 0.1
    assert kg_error(a, b) == pytest.approx(100 * 0.1 / math.sqrt(2.0))
    assert kg_error(a, a) == 0.0


def test_kg_error_removes_each_frames_own_mean():
    a = np.array([[[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    moved = np.concatenate([a, a + [5.0, 0.0, 0.0]])  # frame 2 translated: same spread about its mean
    b = moved.copy()
    b[:, 0, 2] += 0.2
    # numerator sqrt(2) * 0.2, denominator sqrt(2 frames * 2 points * 1^2) = 2
    assert kg_error(moved, b) == pytest.approx(100 * math.sqrt(2.0) * 0.2 / 2.0)


def test_distortion_max_rms_percent():
    a = np.zeros((1, 4, 3))
    a[0, 1] = [3.0, 0.0, 0.0]
    a[0, 2] = [0.0, 4.0, 0.0]  # diagonal of the box [0,3] x [0,4] x [0,0] is 5
    b = a.copy()
    b[0, 0] += [0.03, 0.04, 0.0]  # error 0.05 on one point of four
    d = distortion(a, b)
    assert d.diagonal == pytest.approx(5.0)
    assert d.max_abs == pytest.approx(0.05)
    assert d.max_percent == pytest.approx(1.0)
    assert d.rms_percent == pytest.approx(100 * math.sqrt(0.05**2 / 4) / 5.0)
    assert point_errors(a, b).shape == (1, 4)


def test_bpvf_arithmetic():
    assert bpvf(1000, 100, 10) == pytest.approx(8.0)  # 8000 bits over 1000 vertex-frames
    assert bpvf(12 * 50 * 7, 50, 7) == pytest.approx(96.0)  # float32 xyz
    with pytest.raises(ValueError):
        bpvf(10, 0, 1)


# --------------------------------------------------------------------------------------------------
# baselines


@pytest.fixture(scope="module")
def tube():
    import vhma.synthetic as synthetic

    seq = synthetic.bending_tube(n_frames=8, rings=12, segments=10)
    return bl.BenchSequence.from_sequence("tube", seq)


def test_pack_ints_round_trip():
    rng = np.random.default_rng(1)
    for scale in (3, 300, 70000, 2**40):
        v = rng.integers(-scale, scale, size=(17, 5))
        out, end = bl.unpack_ints(bl.pack_ints(v, level=3) + b"tail")
        np.testing.assert_array_equal(out.reshape(v.shape), v)


def test_connectivity_is_charged(tube):
    assert tube.connectivity > 0
    assert bl.connectivity_bytes(tube.frames[0], None) == 0


def test_draco_vertex_order_is_a_permutation(tube):
    order = bl.draco_vertex_order(tube.n_points, tube.faces)
    assert sorted(order.tolist()) == list(range(tube.n_points))


@pytest.mark.parametrize("coder", [
    bl.DracoPerFrame(bits=range(8, 17, 2)),
    bl.QuantDeltaZstd(),
    bl.PCA("shape"),
    bl.PCA("shape", residuals=True),
    bl.PCA("trajectory"),
    bl.PCA("trajectory", residuals=True),
    bl.RawFloat32(),
], ids=lambda c: c.name)
def test_baseline_decodes_within_its_bound(tube, coder):
    bound = 0.001 * tube.diagonal
    r = coder.encode(tube, bound)
    assert r.decoded.shape == tube.frames.shape
    err = np.linalg.norm(r.decoded - tube.frames, axis=-1).max()
    assert r.met and err <= bound
    assert r.n_bytes == sum(r.bytes_breakdown.values())
    if coder.name != "draco-per-frame":  # per-frame Draco carries its own connectivity
        assert r.bytes_breakdown["connectivity"] == tube.connectivity
    summary = r.summary(tube)
    assert summary["bpvf"] == pytest.approx(8 * r.n_bytes / (tube.n_points * tube.n_frames))


def test_tighter_bound_costs_more(tube):
    coder = bl.QuantDeltaZstd()
    loose = coder.encode(tube, 0.002 * tube.diagonal)
    tight = coder.encode(tube, 0.0002 * tube.diagonal)
    assert tight.n_bytes > loose.n_bytes


def test_pca_sweep_points_decode(tube):
    points = bl.PCA("shape").sweep(tube)
    assert points and all(p.decoded.shape == tube.frames.shape for p in points)
    errors = [distortion(tube.frames, p.decoded).kg for p in points]
    assert errors[-1] <= errors[0]  # more rank, less error


# --------------------------------------------------------------------------------------------------
# the command


def test_vhma_bench_quick_json(capsys):
    from vhma.cli.main import main

    code = main(["bench", "--quick", "--json"])
    out = capsys.readouterr().out
    assert code == 0
    def strict(name):
        raise ValueError(f"non-standard JSON constant {name}")

    doc = json.loads(out, parse_constant=strict)
    assert doc["schema"].startswith("vhma.bench.rd/")
    assert {"machine", "versions", "sequences", "targets_percent"} <= doc.keys()
    names = [s["name"] for s in doc["sequences"]]
    assert "bending-tube" in names
    rows = doc["sequences"][0]["results"]
    methods = {r["method"] for r in rows}
    assert {"draco-per-frame", "quant+delta+zstd", "raw-float32"} <= methods
    for r in rows:
        assert r["bpvf"] > 0 and r["max_percent"] >= 0
        if r["met"]:
            assert r["max_percent"] <= r["target_percent"] * (1 + 1e-9)
    # vhma's rows carry its coarser decoding levels: fewer bytes, no smaller error than the full file
    for r in (r for r in rows if r["method"] == "vhma"):
        levels = r["params"]["levels"]
        assert levels["harmonic"]["bytes"] <= levels["model"]["bytes"] <= r["bytes"]
        assert levels["harmonic"]["kg"] >= r["kg"] * (1 - 1e-9)


def test_gltfpack_decodes_within_its_bound(tube):
    coder = bl.Gltfpack(bits=range(10, 17, 2))
    reason = coder.available()
    if reason:
        pytest.skip(reason)
    bound = 0.001 * tube.diagonal
    r = coder.encode(tube, bound)
    assert r.met
    assert np.linalg.norm(r.decoded - tube.frames, axis=-1).max() <= bound


def test_morph_target_glb_round_trip(tube):
    glb = bl.morph_target_glb(tube.frames, tube.faces)
    json_len = int.from_bytes(glb[12:16], "little")
    doc = json.loads(glb[20 : 20 + json_len])
    binary = glb[20 + json_len + 8 :]
    frames = bl._gltf_morph_frames(doc, binary, tube.n_frames, 30.0)
    np.testing.assert_allclose(frames, tube.frames, atol=1e-5 * tube.diagonal)


def test_startup_bench_times_fresh_processes(tmp_path):
    """``vhma bench startup`` runs each command in a fresh process and reports its CPU and wall time."""
    import shutil

    from vhma.bench.startup import measure

    vectors = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"
    shutil.copy(vectors / "tube-no-residuals.vhma", tmp_path)
    result = measure(tmp_path, [str(tmp_path / "tube-no-residuals.vhma")], repeat=1)
    assert set(result["commands"]) == {"import vhma", "vhma --help", "info tube-no-residuals",
                                       "decode tube-no-residuals", "decode tube-no-residuals.vhma --frames 0:1"}
    for row in result["commands"].values():
        assert row["cpu_s"] > 0 and row["wall_s"] > 0
    # the library with the environment as given, with the OpenBLAS setting the command makes, and with
    # that setting and an empty basis cache (the first decode of a file), and with nothing cached (the
    # first run on a machine)
    assert len(result["files"]) == 4
    assert any(name.endswith("no basis cache yet") for name in result["files"])
    assert any(name.endswith("nothing cached yet") for name in result["files"])
    for name, frames in result["files"].items():
        assert name.startswith("tube-no-residuals.vhma, ")
        assert frames["frames"] == 6 and frames["first_frame_cpu"] > 0 and frames["frames_per_second_after_first"] > 0
        assert frames["frames_per_cpu_second_after_first"] > 0
    assert {f["openblas_thread_timeout"] for f in result["files"].values()} >= {"16"}


def test_vhma_bench_passes_the_reference_bits_and_refuses_bad_ones(capsys):
    from vhma.cli.main import main

    code = main(["bench", "rd", "--quick", "--json", "--methods", "vhma", "--sequences", "bending-tube",
                 "--vhma-reference-bits", "12"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)["sequences"][0]["results"]
    assert rows and all(r["params"]["reference_bits"] == 12 for r in rows)
    assert main(["bench", "rd", "--quick", "--vhma-reference-bits", "0"]) != 0
    assert main(["bench", "rd", "--quick", "--vhma-cage-faces", "3"]) != 0

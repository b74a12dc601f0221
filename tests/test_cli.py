"""The encode / decode / info commands end to end, with their exit codes and JSON."""

from __future__ import annotations

import json

import numpy as np

import vhma
from vhma.cage.boxes import bounding_box_cage
from vhma.cli.main import main
from vhma.io.registry import load_sequence, save_sequence
from vhma.synthetic import bending_tube


def _tube_files(tmp_path, seq):
    """``(source .npz, cage .obj, output .vhma)`` paths for a sequence, the first two written."""
    src = tmp_path / "tube.npz"
    save_sequence(seq, src)
    cage = tmp_path / "cage.obj"
    bounding_box_cage(seq.frames.reshape(-1, 3)).save(cage)
    return src, cage, tmp_path / "tube.vhma"


def test_encode_decode_info_verify(tmp_path, capsys):
    seq = bending_tube(n_frames=6, rings=10, segments=8)
    src, cage, out = _tube_files(tmp_path, seq)
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--max-error", "0.05%", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["schema_version"] == 1 and report["bytes"] == out.stat().st_size
    assert main(["info", str(out), "--verify", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 6 and info["verify"]["within_bound"] is True
    assert info["verify"]["max_error_percent"] <= 0.05
    dec = tmp_path / "dec.npz"
    assert main(["decode", str(out), "-o", str(dec), "--frames", "2:5"]) == 0
    capsys.readouterr()
    decoded = load_sequence(dec)
    assert decoded.frames.shape == (3, seq.n_points, 3)
    assert np.array_equal(decoded.faces, seq.faces)
    assert np.linalg.norm(decoded.frames - seq.frames[2:5], axis=2).max() <= info["max_error"]


def test_errors_are_one_line_with_exit_codes(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing.vhma")]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not found" in err
    bad = tmp_path / "bad.vhma"
    bad.write_bytes(b"\x89VHMA\r\n\x1a" + b"\0" * 20)
    assert main(["info", str(bad)]) == 3
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["encode"]) == 2
    assert "usage" in capsys.readouterr().err


def test_reordered_encode_and_verify(tmp_path, capsys):
    seq = bending_tube(n_frames=4, rings=10, segments=8)
    jitter = np.random.default_rng(1).normal(0.0, 2e-3, seq.reference.shape)
    seq = seq.replace(frames=seq.frames + jitter, reference=seq.reference + jitter)
    src, cage, out = _tube_files(tmp_path, seq)
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--max-error", "0.05%", "--reorder"]) == 0
    assert "coder's order" in capsys.readouterr().out
    assert main(["info", str(out), "--verify", str(src), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["verify"]["within_bound"] is True and info["verify"]["max_error_percent"] <= 0.05


def test_reordered_verify_tells_apart_points_of_one_quantization_cell(tmp_path, capsys):
    """A coarse reference puts points of one quantization cell at one place: ``info --verify`` matches
    the file's points to the source's by their motion too, so a triangle sitting on three tube points
    in the reference (and still while the tube bends away) is matched to itself, not to them."""
    from vhma.cli.commands.info import source_frames
    from vhma.encoder.pipeline import encode

    tube = bending_tube(n_frames=12, rings=20, segments=12)
    m = tube.reference.shape[0]
    still = tube.reference[[5, 50, 100]] + 1e-6
    reference = np.concatenate([tube.reference, still])
    frames = np.concatenate([tube.frames, np.repeat(still[None], tube.n_frames, axis=0)], axis=1)
    seq = tube.replace(frames=frames, reference=reference, faces=np.concatenate([tube.faces, [[m, m + 1, m + 2]]]))
    src, cage, out = _tube_files(tmp_path, seq)
    report = encode(seq, out, max_error="1%", vertex_order="coder", reference_bits=8, cage=vhma.Cage.load(cage))
    f = vhma.open(out)
    assert f.reference_method == "draco-reordered"
    assert np.array_equal(source_frames(f, str(src)), seq.frames[:, report.point_order])
    assert main(["info", str(out), "--verify", str(src), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verify"]["within_bound"] is True


def test_exact_cage_flag_keeps_the_given_cage(tmp_path, capsys):
    seq = bending_tube(n_frames=3, rings=8, segments=8)
    src, cage, out = _tube_files(tmp_path, seq)
    given = vhma.Cage.load(cage)
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--max-error", "0.05%", "--exact-cage"]) == 0
    f = vhma.open(out)
    assert np.array_equal(f.cage.faces, given.faces)
    assert np.allclose(f.cage.vertices, given.vertices, rtol=0, atol=1e-6 * np.abs(given.vertices).max())


def test_command_shortens_openblas_spin_unless_the_user_set_it(monkeypatch, capsys):
    """The ``vhma`` command sets OpenBLAS's thread timeout for its own process (before NumPy loads),
    keeping a value the user set."""
    import os

    from vhma.cli.main import OPENBLAS_THREAD_TIMEOUT, main

    monkeypatch.delenv("OPENBLAS_THREAD_TIMEOUT", raising=False)
    assert main(["--help"]) == 0
    assert os.environ["OPENBLAS_THREAD_TIMEOUT"] == OPENBLAS_THREAD_TIMEOUT
    monkeypatch.setenv("OPENBLAS_THREAD_TIMEOUT", "24")
    assert main(["--help"]) == 0
    assert os.environ["OPENBLAS_THREAD_TIMEOUT"] == "24"


def test_command_turns_off_numpy_huge_page_requests_unless_the_user_set_it(monkeypatch):
    """In a fresh process the ``vhma`` command's NumPy makes no huge-page requests, unless the user
    asked for them."""
    import os
    import subprocess
    import sys

    code = ("from vhma.cli.main import main; main(['--version']); import numpy as np; "
            "print(np._core.multiarray._get_madvise_hugepage())")
    for given, expected in ((None, "False"), ("1", "True")):
        env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
        if given is not None:
            env["NUMPY_MADVISE_HUGEPAGE"] = given
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip().splitlines()[-1] == expected

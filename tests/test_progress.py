"""Progress with an ETA on a terminal only: the bar itself, and ``vhma cage`` / ``vhma encode`` under a
pseudo-terminal (cage generation included), nothing with -q or on a pipe, ``--json`` unchanged."""

from __future__ import annotations

import fcntl
import io
import json
import os
import pty
import struct
import subprocess
import sys
import termios

import numpy as np
import pytest

from vhma.progress import Progress, allowed


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_bar_shows_its_stage_and_remaining_time_on_a_terminal_only(monkeypatch):
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    with Progress(10, "cage: simplify", unit="face") as bar:
        assert bar.active
        bar.update(4)
        bar.to(6)
    text = tty.getvalue()
    assert "cage: simplify" in text and "<" in text and "face" in text  # elapsed<remaining, the unit
    quiet = _Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    with allowed(False), Progress(10, "encode") as bar:
        bar.update(10)
        assert not bar.active
    assert quiet.getvalue() == ""
    pipe = io.StringIO()
    monkeypatch.setattr(sys, "stderr", pipe)
    with Progress(10, "encode") as bar:
        bar.update(10)
    assert pipe.getvalue() == ""


def _run_on_pty(argv: list[str], cwd) -> tuple[int, str, str]:
    """``(exit code, stdout, what the program wrote to its terminal stderr)``."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a terminal 100 columns wide
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave, cwd=cwd)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # the child closed its side
            break
        if not data:
            break
        chunks.append(data)
    out = proc.stdout.read().decode()
    proc.wait(timeout=300)
    os.close(master)
    return proc.returncode, out, b"".join(chunks).decode(errors="replace")


@pytest.fixture
def shape(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3).export(path)
    return path


def test_cage_generation_shows_progress_on_a_terminal_and_none_with_q_or_a_pipe(shape, tmp_path):
    vhma_cli = [sys.executable, "-m", "vhma.cli"]
    rc, out, err = _run_on_pty(vhma_cli + ["cage", str(shape), "-o", str(tmp_path / "c.obj"), "--faces", "60"],
                               tmp_path)
    assert rc == 0 and "cage: simplify" in err and "<" in err
    rc, out, err = _run_on_pty(vhma_cli + ["cage", str(shape), "-o", str(tmp_path / "d.obj"), "--faces", "60", "-q"],
                               tmp_path)
    assert rc == 0 and "cage: simplify" not in err and out == ""
    piped = subprocess.run(vhma_cli + ["cage", str(shape), "-o", str(tmp_path / "e.obj"), "--faces", "60"],
                           capture_output=True, text=True, cwd=tmp_path)
    assert piped.returncode == 0 and "cage: simplify" not in piped.stderr


def test_encode_json_on_a_terminal_is_one_json_object_on_stdout(shape, tmp_path):
    from vhma.synthetic import bending_tube

    seq = bending_tube(n_frames=6, rings=6, segments=6)
    src = tmp_path / "tube.npz"
    np.savez(src, frames=seq.frames, faces=seq.faces)
    rc, out, err = _run_on_pty([sys.executable, "-m", "vhma.cli", "encode", str(src), "-o", str(tmp_path / "t.vhma"),
                                "--cage-faces", "60", "--json"], tmp_path)
    assert rc == 0 and json.loads(out)["kind"] == "encode"  # stdout: the JSON object alone
    assert "cage: simplify" in err and "search" in err and "encode" in err  # the stages, on the terminal


def test_a_long_basis_evaluation_shows_progress_on_a_terminal_with_the_same_result(monkeypatch):
    trimesh = pytest.importorskip("trimesh")
    import vhma
    from vhma.basis import harmonic
    from vhma.cage.cage import Cage

    ball = trimesh.creation.icosphere(subdivisions=1)
    basis = vhma.HarmonicBasis(Cage(2 * ball.vertices, ball.faces), backend="numpy")
    X = np.random.default_rng(0).normal(scale=0.3, size=(300, 3))
    plain = basis.evaluate(X, 1)
    monkeypatch.setattr(harmonic, "LONG_WORK", 1000)  # this evaluation counts as long
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    shown = basis.evaluate(X, 1)
    assert "basis: gradients" in tty.getvalue() and "point" in tty.getvalue()
    for a, b in zip(plain, shown):
        np.testing.assert_array_equal(a, b)
    pipe = io.StringIO()
    monkeypatch.setattr(sys, "stderr", pipe)
    basis.evaluate(X, 0)
    assert pipe.getvalue() == ""


def _tube_transfer_files(transfer_tube, tmp_path) -> list[str]:
    """``vhma transfer`` arguments retargeting a bending tube onto itself through another cage."""
    _, src, target, cage = transfer_tube
    ends = [[0.0, 0.0, 0.15], [0.0, 0.0, 1.85]]
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"segments": [{"source": ends, "target": ends, "samples": 9}]}))
    return ["transfer", str(src), "--target", str(target), "-l", str(lm), "--target-cage", str(cage),
            "--samples", "300"]


def test_transfer_shows_its_stages_on_a_terminal_and_none_with_q_or_a_pipe(transfer_tube, tmp_path):
    vhma_cli = [sys.executable, "-m", "vhma.cli"]
    args = _tube_transfer_files(transfer_tube, tmp_path)
    rc, out, err = _run_on_pty(vhma_cli + args + ["-o", str(tmp_path / "a.vhma")], tmp_path)
    assert rc == 0 and "transfer: Hessian energy" in err and "transfer:" in err and "<" in err
    rc, out, err = _run_on_pty(vhma_cli + args + ["-o", str(tmp_path / "b.vhma"), "-q"], tmp_path)
    assert rc == 0 and "transfer" not in err and out == ""
    piped = subprocess.run(vhma_cli + args + ["-o", str(tmp_path / "c.vhma")], capture_output=True, text=True,
                           cwd=tmp_path)
    assert piped.returncode == 0 and "Hessian energy" not in piped.stderr


def test_landmarks_show_their_stages_on_a_terminal_and_none_with_q_or_a_pipe(shape, tmp_path):
    vhma_cli = [sys.executable, "-m", "vhma.cli", "landmarks", str(shape), "--resolution", "32"]
    rc, out, err = _run_on_pty(vhma_cli + ["-o", str(tmp_path / "a.json")], tmp_path)
    assert rc == 0 and "landmarks:" in err and "step" in err
    rc, out, err = _run_on_pty(vhma_cli + ["-o", str(tmp_path / "b.json"), "-q"], tmp_path)
    assert rc == 0 and "landmarks:" not in err and out == ""
    piped = subprocess.run(vhma_cli + ["-o", str(tmp_path / "c.json")], capture_output=True, text=True, cwd=tmp_path)
    assert piped.returncode == 0 and "landmarks:" not in piped.stderr and json.loads((tmp_path / "c.json").read_text())


def test_the_deliverable_fit_shows_its_rounds_on_a_terminal_when_long(monkeypatch):
    from vhma.io import gltf_deliver

    rng = np.random.default_rng(1)
    ref = rng.normal(size=(30, 3))
    frames = ref[None] + np.einsum("fk,knc->fnc", rng.normal(size=(12, 2)), rng.normal(size=(2, 30, 3)))
    bake = frames + rng.normal(scale=1e-4, size=frames.shape)
    tty = _Terminal()
    monkeypatch.setattr(sys, "stderr", tty)
    gltf_deliver.low_rank_targets(frames, ref, bake, 1e-3)
    assert "glTF deliverable: rank" not in tty.getvalue()  # a small fit: no bar
    monkeypatch.setattr(gltf_deliver, "_LONG_FIT", 0)
    fit = gltf_deliver.low_rank_targets(frames, ref, bake, 1e-3)
    assert "glTF deliverable: rank" in tty.getvalue() and fit["error"] <= 1e-3

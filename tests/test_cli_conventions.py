"""Command-line conventions: every argument and output checked before any work, one line, nothing written.

Each refusal test replaces the expensive step (reading the input, encoding, decoding) with a function
that fails the test if called, so "before the work" is checked, not assumed.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import vhma
import vhma.decode
import vhma.encoder.pipeline
import vhma.io.registry
from vhma.cage.boxes import bounding_box_cage
from vhma.cli.main import main
from vhma.io.registry import save_sequence
from vhma.synthetic import bending_tube


@pytest.fixture(scope="module")
def encoded(tmp_path_factory):
    """``(folder, source .npz, cage .obj, encoded .vhma)`` of a small tube."""
    folder = tmp_path_factory.mktemp("conventions")
    seq = bending_tube(n_frames=4, rings=8, segments=8)
    src = folder / "tube.npz"
    save_sequence(seq, src)
    cage = folder / "cage.obj"
    bounding_box_cage(seq.frames.reshape(-1, 3)).save(cage)
    out = folder / "tube.vhma"
    assert main(["encode", str(src), "-o", str(out), "--cage", str(cage), "--max-error", "0.1%", "-q"]) == 0
    return folder, src, cage, out


@pytest.fixture
def no_work(monkeypatch):
    """Reading, encoding or decoding fails the test."""

    def forbidden(*args, **kwargs):
        raise AssertionError("the work started before the arguments were checked")

    monkeypatch.setattr(vhma.encoder.pipeline, "encode", forbidden)
    monkeypatch.setattr(vhma.io.registry, "load_sequence", forbidden)
    monkeypatch.setattr(vhma.io.registry, "save_sequence", forbidden)
    monkeypatch.setattr(vhma, "open", forbidden)
    monkeypatch.setattr(vhma.decode, "open", forbidden)


def _listing(folder):
    return sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir())


def _refused(capsys, folder, argv, code=2, says=None):
    before = _listing(folder)
    assert main(argv) == code
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert captured.out == ""
    if says is not None:
        assert says in lines[0], lines[0]
    assert _listing(folder) == before, "something was written"
    return lines[0]


# ---- values -------------------------------------------------------------------------------------


@pytest.mark.parametrize("option, value", [("--max-error", "abc"), ("--max-error", ""), ("--max-error", "-1"),
                                           ("--max-error", "0%"), ("--fps", "0"), ("--fps", "nan"),
                                           ("--group", "0"), ("--group", "x"), ("--level", "30"),
                                           ("--cage-faces", "2")])
def test_bad_values_are_usage_errors(tmp_path, capsys, no_work, option, value):
    src = tmp_path / "in.npz"
    src.write_bytes(b"not read")
    line = _refused(capsys, tmp_path, ["encode", str(src), "-o", str(tmp_path / "out.vhma"), option, value])
    assert "usage error" in line and option in line


def test_fps_zero_on_decode_side_commands_too(tmp_path, capsys, no_work):
    _refused(capsys, tmp_path, ["probe", str(tmp_path / "x.glb"), "--fps", "0"], says="--fps")


def test_misspelt_option_is_named_not_the_input(tmp_path, capsys, no_work):
    src = tmp_path / "in.npz"
    src.write_bytes(b"not read")
    for argv in (["encode", str(src), "--max-eror", "0.1", "-o", str(tmp_path / "o.vhma")],
                 ["encode", "--max-eror", "0.1", str(src), "-o", str(tmp_path / "o.vhma")],
                 ["encode", str(src), "--outptu", str(tmp_path / "o.vhma")]):
        line = _refused(capsys, tmp_path, argv)
        assert "unknown option --" in line and "did you mean" in line
        assert str(src) not in line


def test_positional_output_gets_a_hint(tmp_path, capsys, no_work):
    line = _refused(capsys, tmp_path, ["encode", "in.glb", "out.vhma"])
    assert "-o out.vhma" in line


# ---- output formats and paths ---------------------------------------------------------------------


def test_encode_output_must_be_vhma(tmp_path, capsys, no_work):
    src = tmp_path / "in.npz"
    src.write_bytes(b"not read")
    _refused(capsys, tmp_path, ["encode", str(src), "-o", str(tmp_path / "x.glb")], says=".vhma")


def test_decode_unknown_output_format_refused_before_decoding(encoded, capsys, no_work):
    folder, _, _, out = encoded
    _refused(capsys, folder, ["decode", str(out), "-o", str(folder / "y.fbx")], says="y.fbx")


def test_missing_output_folder_refused_up_front(encoded, capsys, no_work):
    folder, src, cage, out = encoded
    _refused(capsys, folder, ["encode", str(src), "-o", str(folder / "nowhere" / "x.vhma")], says="does not exist")
    _refused(capsys, folder, ["decode", str(out), "-o", str(folder / "nowhere" / "y.npz")], says="does not exist")


def test_output_equal_to_the_input_refused(encoded, capsys, no_work):
    folder, _, _, out = encoded
    for argv in (["decode", str(out), "-o", str(out)],
                 ["encode", str(out), "-o", str(out)],
                 ["decode", str(out), "-o", str(folder / ".." / folder.name / out.name)]):
        _refused(capsys, folder, argv, says="input")


def test_hard_link_to_the_input_refused(tmp_path, encoded, capsys, no_work):
    _, _, _, out = encoded
    src = tmp_path / "a.vhma"
    src.write_bytes(out.read_bytes())
    link = tmp_path / "b.vhma"
    os.link(src, link)
    _refused(capsys, tmp_path, ["encode", str(src), "-o", str(link)], says="input")


def test_symlink_output_refused(tmp_path, encoded, capsys, no_work):
    _, _, _, out = encoded
    target = tmp_path / "target.npz"
    target.write_bytes(b"keep me")
    (tmp_path / "link.npz").symlink_to(target)
    _refused(capsys, tmp_path, ["decode", str(out), "-o", str(tmp_path / "link.npz")], says="symbolic link")
    assert target.read_bytes() == b"keep me"


def test_fifo_output_refused(tmp_path, encoded, capsys, no_work):
    _, _, _, out = encoded
    os.mkfifo(tmp_path / "pipe.npz")
    _refused(capsys, tmp_path, ["decode", str(out), "-o", str(tmp_path / "pipe.npz")], says="FIFO")


def test_device_node_output_refused(tmp_path, encoded, capsys, no_work):
    _, _, _, out = encoded
    assert main(["decode", str(out), "-o", os.devnull, "--format", "npz"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "device node" in err
    assert not os.path.isfile(os.devnull)


def test_no_overwrite_keeps_an_existing_output(tmp_path, encoded, capsys, no_work):
    _, _, _, out = encoded
    existing = tmp_path / "y.npz"
    existing.write_bytes(b"old")
    _refused(capsys, tmp_path, ["decode", str(out), "-o", str(existing), "-n"], says="exists")
    assert existing.read_bytes() == b"old"


def test_overwrite_is_the_default_and_y_states_it(tmp_path, encoded, capsys):
    _, _, _, out = encoded
    existing = tmp_path / "y.npz"
    existing.write_bytes(b"old")
    assert main(["decode", str(out), "-o", str(existing)]) == 0
    assert vhma.load_sequence(existing).n_frames == 4
    assert main(["decode", str(out), "-o", str(existing), "-y", "-q"]) == 0
    assert capsys.readouterr().out.count("\n") == 1  # the first summary only; -q prints nothing


# ---- words, warnings and metadata -----------------------------------------------------------------


def test_human_output_in_plain_words(encoded, capsys):
    folder, src, cage, out = encoded
    assert main(["info", str(out), "--verify", str(src)]) == 0
    text = capsys.readouterr().out
    for jargon in ("bpvf", "KG ", "1 groups", "smaller than float32", "Jacobian"):
        assert jargon not in text, jargon
    assert "bits per vertex per frame" in text and "% of the float32 size" in text


def test_coarse_absolute_bound_warns(tmp_path, encoded, capsys):
    folder, src, cage, _ = encoded
    diag = vhma.open(encoded[3]).header.diagonal
    argv = ["encode", str(src), "-o", str(tmp_path / "c.vhma"), "--cage", str(cage), "--max-error", f"{0.2 * diag}"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "20% of the bounding-box diagonal" in warnings[0]


def test_meta_stores_a_file_name_at_most(tmp_path, encoded, capsys):
    pytest.importorskip("pygltflib")
    folder, src, cage, out = encoded
    glb = tmp_path / "tube.glb"
    save_sequence(vhma.load_sequence(src), glb)
    named = tmp_path / "named.vhma"
    assert main(["encode", str(glb), "-o", str(named), "--cage", str(cage), "-q"]) == 0
    stored = vhma.open(named).meta["metadata"]
    assert stored["source"] == "tube.glb"
    assert not any(isinstance(v, str) and str(tmp_path) in v for v in stored.values())
    anon = tmp_path / "anon.vhma"
    assert main(["encode", str(glb), "-o", str(anon), "--cage", str(cage), "--no-meta", "--json"]) == 0
    capsys.readouterr()
    stored = vhma.open(anon).meta["metadata"]
    assert "source" not in stored and "animation" not in stored
    assert "tube" not in json.dumps(stored)


def test_quiet_prints_nothing_on_success(tmp_path, encoded, capsys):
    _, _, _, out = encoded
    assert main(["decode", str(out), "-o", str(tmp_path / "q.npz"), "-q"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    assert np.isfinite(vhma.load_sequence(tmp_path / "q.npz").frames).all()


def test_probe_describes_other_formats_too(encoded, capsys):
    folder, src, _, _ = encoded
    assert main(["probe", str(src), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 4 and doc["points"] == vhma.load_sequence(src).n_points and doc["clips"] == []
    assert main(["probe", str(src), "--animation", "walk"]) == 2  # clips are a glTF notion
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.slow
def test_demo_leaves_its_files_in_the_folder_it_names(tmp_path, capsys):
    folder = tmp_path / "demo"
    assert main(["demo", "-o", str(folder)]) == 0
    captured = capsys.readouterr()
    assert {"demo.vhma", "demo.glb", "demo-preview.png"} <= {p.name for p in folder.iterdir()}
    assert str(folder) in captured.out and "[1/6]" in captured.err  # the stages are announced
    assert vhma.load_sequence(folder / "demo.glb").n_frames == vhma.open(folder / "demo.vhma").n_frames


def test_quiet_hides_the_backend_notice_too(tmp_path, encoded):
    """The numpy fallback's notice is a warning: shown normally, not under -q (``VHMA_QUIET``)."""
    import subprocess
    import sys

    _, _, _, out = encoded
    env = {**os.environ, "VHMA_BACKEND": "opencl", "VHMA_OPENCL_DEVICE": "no-such-device"}
    env.pop("VHMA_QUIET", None)
    argv = [sys.executable, "-m", "vhma.cli", "decode", str(out), "-o"]
    loud = subprocess.run(argv + [str(tmp_path / "a.npz")], capture_output=True, text=True, env=env)
    assert loud.returncode == 0 and "using numpy" in loud.stderr and len(loud.stderr.strip().splitlines()) == 1
    quiet = subprocess.run(argv + [str(tmp_path / "b.npz"), "-q"], capture_output=True, text=True, env=env)
    assert quiet.returncode == 0 and quiet.stderr == "" and quiet.stdout == ""

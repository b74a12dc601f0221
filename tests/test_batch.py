"""Batch encoding (`vhma encode --jobs N`, :mod:`vhma.batch`): the same bytes whatever the engine, outputs
written atomically by the parent, nothing partial after a SIGKILL, ``--skip-existing`` redoing only the
missing files, and the same tasks on a dask LocalCluster."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import vhma
from vhma.batch import EncodeTask, encode_task, expand_inputs, output_names, run_batch
from vhma.cage.boxes import bounding_box_cage
from vhma.cli.main import main
from vhma.errors import UsageError
from vhma.format.container import SIGNATURE
from vhma.io.registry import save_sequence
from vhma.synthetic import bending_tube

#: fast encoder settings for the fixtures (a given cage: no cage generation)
FAST = ["--effort", "1", "--max-error", "0.05%"]


def _inputs(tmp_path, n: int, frames: int = 5):
    """``n`` small tubes (different bends) as .npz in ``tmp_path/in``, and one cage around them all."""
    folder = tmp_path / "in"
    folder.mkdir()
    seqs = [bending_tube(n_frames=frames, rings=6, segments=6, seed=i) for i in range(n)]
    for i, seq in enumerate(seqs):
        save_sequence(seq, folder / f"tube{i}.npz")
    cage = tmp_path / "cage.obj"
    bounding_box_cage(np.concatenate([s.frames.reshape(-1, 3) for s in seqs])).save(cage)
    return folder, cage


def _outputs(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_jobs_1_and_2_write_the_same_bytes(tmp_path, capsys):
    src, cage = _inputs(tmp_path, 3)
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    assert main(["encode", str(src), "-o", f"{one}/", "--cage", str(cage), "--jobs", "1", *FAST]) == 0
    assert main(["encode", str(src / "tube*.npz"), "-o", str(two), "--cage", str(cage), "--jobs", "2",
                 *FAST, "--json"]) == 0
    capsys.readouterr()
    a, b = _outputs(one), _outputs(two)
    assert sorted(a) == ["tube0.vhma", "tube1.vhma", "tube2.vhma"]
    assert a == b
    # and the same bytes as a single encode of the file
    single = tmp_path / "single.vhma"
    assert main(["encode", str(src / "tube1.npz"), "-o", str(single), "--cage", str(cage), *FAST]) == 0
    assert single.read_bytes() == a["tube1.vhma"]
    f = vhma.open(one / "tube2.vhma")
    assert f.n_frames == 5


def test_skip_existing_redoes_only_the_missing(tmp_path, capsys):
    src, cage = _inputs(tmp_path, 3)
    out = tmp_path / "out"
    out.mkdir()
    args = ["encode", str(src), "-o", str(out), "--cage", str(cage), *FAST, "--json"]
    assert main(args) == 0
    capsys.readouterr()
    kept = out / "tube0.vhma"
    before = kept.stat().st_mtime_ns
    (out / "tube1.vhma").unlink()
    assert main([*args, "--skip-existing", "--jobs", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["encoded"] == 1 and [f["output"] for f in doc["files"]] == [str(out / "tube1.vhma")]
    assert sorted(doc["skipped"]) == sorted([str(out / "tube0.vhma"), str(out / "tube2.vhma")])
    assert kept.stat().st_mtime_ns == before
    vhma.open(out / "tube1.vhma").frames()


def test_tasks_are_pure_and_picklable(tmp_path):
    src, cage = _inputs(tmp_path, 1)
    task = EncodeTask(str(src / "tube0.npz"), str(tmp_path / "t.vhma"), {},
                      {"max_error": "0.05%", "cage": str(cage), "effort": 1})
    assert pickle.loads(pickle.dumps(task)) == task
    result = encode_task(task)
    assert not (tmp_path / "t.vhma").exists()  # the task writes nothing
    assert pickle.loads(pickle.dumps(result)) == result
    assert result.data.startswith(SIGNATURE)
    bad = encode_task(EncodeTask(str(tmp_path / "missing.npz"), str(tmp_path / "m.vhma")))
    assert bad.error and bad.exit_code == 3 and not bad.data
    report = run_batch([task, EncodeTask(str(tmp_path / "missing.npz"), str(tmp_path / "m.vhma"))])
    assert (tmp_path / "t.vhma").read_bytes() == result.data
    assert len(report.failed) == 1 and not (tmp_path / "m.vhma").exists()


def test_inputs_expand_and_outputs_are_checked(tmp_path):
    src, _ = _inputs(tmp_path, 2)
    (src / ".hidden.npz").write_bytes(b"")
    assert expand_inputs([str(src)]) == [str(src / "tube0.npz"), str(src / "tube1.npz")]
    assert expand_inputs([str(src / "*.npz"), str(src / "tube0.npz")]) == [str(src / "tube0.npz"),
                                                                           str(src / "tube1.npz")]
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "f000.obj").write_text("v 0 0 0\n")
    assert expand_inputs([str(frames)]) == [str(frames)]  # a folder of OBJ frames is one animation
    with pytest.raises(UsageError, match="matches no file"):
        expand_inputs([str(tmp_path / "nothing*.npz")])
    (tmp_path / "b").mkdir()
    save_sequence(bending_tube(n_frames=2, rings=4, segments=4), tmp_path / "b" / "tube0.npz")
    with pytest.raises(UsageError, match="would both write"):
        output_names([str(src / "tube0.npz"), str(tmp_path / "b" / "tube0.npz")], tmp_path)
    # several inputs need a folder
    assert main(["encode", str(src / "tube0.npz"), str(src / "tube1.npz"), "-o", str(tmp_path / "x.vhma")]) == 2
    assert main(["encode", str(src), "-o", f"{tmp_path}/", "--jobs", "2", "--scheduler", "tcp://x:1"]) == 2


def _run_cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vhma.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)


def _group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigkill_leaves_no_partial_file_and_a_rerun_redoes_the_missing(tmp_path):
    src, cage = _inputs(tmp_path, 8, frames=4)
    out = tmp_path / "out"
    out.mkdir()
    args = [str(src), "-o", str(out), "--cage", str(cage), *FAST, "--jobs", "2"]
    proc = _run_cli("encode", *args)
    try:
        deadline = time.monotonic() + 300
        while not any(p.suffix == ".vhma" for p in out.iterdir()):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)  # the parent alone, mid-batch
        proc.wait()
        # its pool workers see it gone and end, and the pool's helpers with them: nothing left running
        deadline = time.monotonic() + 30
        while _group_alive(proc.pid):
            assert time.monotonic() < deadline, "pool processes outlived the killed batch"
            time.sleep(0.1)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    finished = sorted(p.name for p in out.iterdir() if p.suffix == ".vhma")
    assert finished
    for p in out.iterdir():  # complete files under output names, at most hidden temporaries beside them
        assert p.suffix == ".vhma" or (p.name.startswith(".") and p.name.endswith(".tmp")), p.name
    for name in finished:
        assert vhma.open(out / name).frames().shape[0] == 4
    stamps = {name: (out / name).stat().st_mtime_ns for name in finished}
    rerun = subprocess.run([sys.executable, "-m", "vhma.cli", "encode", *args, "--skip-existing", "--json"],
                           capture_output=True, check=True)
    doc = json.loads(rerun.stdout)
    assert sorted(os.path.basename(s) for s in doc["skipped"]) == finished
    assert doc["encoded"] == 8 - len(finished)
    assert sorted(p.name for p in out.iterdir() if p.suffix == ".vhma") == [f"tube{i}.vhma" for i in range(8)]
    assert {name: (out / name).stat().st_mtime_ns for name in finished} == stamps


def test_dask_local_cluster_gives_the_same_bytes(tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask.distributed not installed (pip install "
                                                             "'vhma[batch]')")
    src, cage = _inputs(tmp_path, 2)
    options = {"max_error": "0.05%", "cage": str(cage), "effort": 1}
    local = [EncodeTask(str(src / f"tube{i}.npz"), str(tmp_path / f"a{i}.vhma"), {}, options) for i in range(2)]
    remote = [EncodeTask(t.input, str(tmp_path / f"b{i}.vhma"), {}, options) for i, t in enumerate(local)]
    run_batch(local)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        report = run_batch(remote, scheduler=client)
    assert not report.failed
    for a, b in zip(local, remote):
        assert open(a.output, "rb").read() == open(b.output, "rb").read()

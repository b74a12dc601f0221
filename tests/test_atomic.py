"""No partial outputs: atomic writes, interrupted encodes, stale temporaries.

Policy under test (``vhma.io.atomic``): the final path only ever holds the previous file or the complete
new one. Ctrl-C, SIGTERM and exceptions remove the temporary; SIGKILL cannot, so it may leave a hidden
``.NAME.XXXXXXXX.tmp`` beside the output, which nothing reads and which the next write of the same
output removes once it is older than ``STALE_SECONDS``.
"""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import vhma
from vhma.io.atomic import STALE_SECONDS, atomic_write, stale_temporaries

TEMP = re.compile(r"\.out\.vhma\.[a-z0-9_]{8}\.tmp")


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name != "out.vhma" and not p.name.startswith("in"))


def test_exception_keeps_previous_file_and_no_temporary(tmp_path):
    out = tmp_path / "out.vhma"
    out.write_bytes(b"previous")
    with pytest.raises(RuntimeError):
        with atomic_write(out) as fh:
            fh.write(b"partial")
            raise RuntimeError("boom")
    assert out.read_bytes() == b"previous"
    assert _leftovers(tmp_path) == []


def test_keyboard_interrupt_removes_temporary(tmp_path):
    out = tmp_path / "out.vhma"
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(out) as fh:
            fh.write(b"x" * 1000)
            raise KeyboardInterrupt
    assert not out.exists() and _leftovers(tmp_path) == []


def test_success_replaces_and_keeps_permissions(tmp_path):
    out = tmp_path / "out.vhma"
    out.write_bytes(b"previous")
    os.chmod(out, 0o640)
    with atomic_write(out) as fh:
        fh.write(b"new")
    assert out.read_bytes() == b"new"
    assert out.stat().st_mode & 0o777 == 0o640
    assert _leftovers(tmp_path) == []


def test_stale_temporaries_are_removed_by_the_next_write(tmp_path):
    out = tmp_path / "out.vhma"
    old = tmp_path / ".out.vhma.abcd1234.tmp"
    young = tmp_path / ".out.vhma.zzzz9999.tmp"
    other = tmp_path / ".other.vhma.abcd1234.tmp"
    unrelated = tmp_path / ".out.vhma.notatemp.txt"
    for p in (old, young, other, unrelated):
        p.write_bytes(b"partial")
    past = time.time() - STALE_SECONDS - 60
    for p in (old, other, unrelated):
        os.utime(p, (past, past))
    assert stale_temporaries(out) == [old]
    with atomic_write(out) as fh:
        fh.write(b"new")
    assert not old.exists()
    assert young.exists() and other.exists() and unrelated.exists()  # a live writer's, another file's
    assert out.read_bytes() == b"new"


_SLOW_WRITER = textwrap.dedent(
    """
    import signal, sys, time
    from vhma.io.atomic import atomic_write
    from vhma.cli.main import _terminate
    signal.signal(signal.SIGTERM, _terminate)  # what the vhma command installs
    out, size = sys.argv[1], int(sys.argv[2])
    block = bytes(range(256)) * 1024
    with atomic_write(out) as fh:
        print("writing", flush=True)
        for _ in range(size // len(block)):
            fh.write(block)
            fh.flush()
            time.sleep(0.002)
    print("done", flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT, signal.SIGTERM])
def test_killed_mid_write_leaves_previous_file(tmp_path, sig):
    """A writer killed at a random moment while it writes 16 MB: the output is the old file or the new one."""
    rng = random.Random(sig)
    out = tmp_path / "out.vhma"
    script = tmp_path / "in_writer.py"
    script.write_text(_SLOW_WRITER)
    size = 16 << 20
    for attempt in range(2):
        out.write_bytes(b"previous")
        proc = subprocess.Popen([sys.executable, str(script), str(out), str(size)], stdout=subprocess.PIPE,
                                text=True)
        assert proc.stdout.readline().strip() == "writing"
        time.sleep(rng.uniform(0.0, 0.15))
        proc.send_signal(sig)
        proc.wait(timeout=30)
        data = out.read_bytes()
        assert data == b"previous" or len(data) == size, f"partial output after {sig!r} (attempt {attempt})"
        left = _leftovers(tmp_path)
        assert all(TEMP.fullmatch(name) for name in left), left
        if sig != signal.SIGKILL:  # Python unwinds: the temporary is gone
            assert left == [], left
        for name in left:  # what a SIGKILL left: removed by the next write once stale
            past = time.time() - STALE_SECONDS - 1
            os.utime(tmp_path / name, (past, past))
        with atomic_write(out) as fh:
            fh.write(b"previous")
        assert _leftovers(tmp_path) == []


_SLOW_ENCODE = textwrap.dedent(
    """
    import contextlib, sys, time
    import vhma, vhma.cage.boxes, vhma.encoder.pipeline

    real = vhma.encoder.pipeline.atomic_write

    class Slow:
        def __init__(self, fh):
            self.fh = fh
        def write(self, data):
            print("writing", flush=True)
            view = memoryview(data)
            for i in range(0, len(view), 1024):
                self.fh.write(view[i:i + 1024])
                self.fh.flush()
                time.sleep(0.002)

    @contextlib.contextmanager
    def slow_atomic_write(path):
        with real(path) as fh:
            yield Slow(fh)

    vhma.encoder.pipeline.atomic_write = slow_atomic_write
    seq = vhma.load_sequence(sys.argv[1])
    vhma.encode(seq, sys.argv[2], cage=vhma.cage.boxes.box_cage([-1.5] * 3, [1.5] * 3, 1), level=1)
    print("done", flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_encode_killed_mid_write(tmp_path, sig):
    """The real encoder, killed while its (slowed) write of the .vhma is under way."""
    import vhma.cage.boxes

    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (3000, 3))
    frames = np.stack([pts * (1 + 0.01 * t) + 0.01 * rng.standard_normal(pts.shape) for t in range(12)])
    vhma.save_sequence(vhma.Sequence(frames), tmp_path / "in.npz")
    out = tmp_path / "out.vhma"
    previous = tmp_path / "in_previous.vhma"
    vhma.encode(vhma.Sequence(frames[:2]), previous, cage=vhma.cage.boxes.box_cage([-1.5] * 3, [1.5] * 3, 1),
                level=1)
    out.write_bytes(previous.read_bytes())
    script = tmp_path / "in_encode.py"
    script.write_text(_SLOW_ENCODE)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "in.npz"), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline().strip()
    assert line == "writing", proc.stderr.read()
    time.sleep(float(rng.uniform(0.0, 0.05)))
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode != 0, "the encode finished before the signal: make its write slower"
    assert out.read_bytes() == previous.read_bytes(), "the previous output was damaged"
    vhma.open(out)  # still a complete, valid file
    left = _leftovers(tmp_path)
    assert all(TEMP.fullmatch(name) for name in left), left
    if sig == signal.SIGINT:
        assert left == []


def test_cli_sigterm_during_encode_leaves_nothing(tmp_path):
    """SIGTERM at a random moment of ``vhma encode``: exit without a partial output or a temporary."""
    rng = np.random.default_rng(5)
    pts = rng.uniform(-0.4, 0.4, (2000, 3))
    frames = np.stack([pts * (1 + 0.01 * t) for t in range(8)])
    vhma.save_sequence(vhma.Sequence(frames), tmp_path / "in.npz")
    out = tmp_path / "out.vhma"
    proc = subprocess.Popen([sys.executable, "-m", "vhma.cli", "encode", str(tmp_path / "in.npz"), "-o", str(out),
                             "--cage-faces", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(float(rng.uniform(0.5, 2.0)))
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    if out.exists():  # it finished before the signal: then the file is complete
        vhma.open(out)
    assert _leftovers(tmp_path) == []

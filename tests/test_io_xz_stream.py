"""The threaded ``.xz`` reader: the same bytes as :mod:`lzma`, errors where the data is read, no stray thread."""

from __future__ import annotations

import io
import lzma
import tarfile
import threading

import numpy as np
import pytest

from vhma.errors import InvalidInputError
from vhma.io import xz_stream
from vhma.io.obj import read_obj_sequence
from vhma.io.xz_stream import XzReader, is_xz


@pytest.fixture
def small_pieces(monkeypatch):
    """Pieces of a few hundred bytes and a queue of one, so a small file takes many hand-overs."""
    monkeypatch.setattr(xz_stream, "INPUT_PIECE", 97)
    monkeypatch.setattr(xz_stream, "OUTPUT_PIECE", 301)
    monkeypatch.setattr(xz_stream, "AHEAD", 1)


def _payload(n: int = 50_000, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    return " ".join(f"{x!r}" for x in rng.normal(size=n // 10).tolist()).encode()[:n]


def _read_all(path, size: int = 1000) -> bytes:
    with XzReader(path) as fh:
        parts = []
        while part := fh.read(size):
            parts.append(part)
        assert fh.read(size) == b""
    return b"".join(parts)


def _no_reader_thread() -> bool:
    return not any(t.name == "vhma-xz-reader" and t.is_alive() for t in threading.enumerate())


def _outcome(read):
    try:
        return read()
    except (EOFError, lzma.LZMAError) as exc:
        return type(exc)


@pytest.mark.parametrize("layout", ["one", "two streams", "padding", "trailing bytes"])
def test_reads_what_lzma_reads(tmp_path, small_pieces, layout):
    a, b = _payload(seed=1), _payload(seed=2)
    data = {
        "one": lzma.compress(a),
        "two streams": lzma.compress(a) + lzma.compress(b),
        "padding": lzma.compress(a) + b"\0" * 8,
        "trailing bytes": lzma.compress(a) + b"not an xz stream",
    }[layout]
    path = tmp_path / "x.xz"
    path.write_bytes(data)
    assert is_xz(path)
    expected = _outcome(lambda: lzma.open(path).read())
    assert _outcome(lambda: _read_all(path)) == expected
    with XzReader(path) as fh:
        assert _outcome(fh.read) == expected
    with XzReader(path) as fh:  # readinto, as a buffered reader uses it
        assert _outcome(io.BufferedReader(fh, 4096).read) == expected
    with XzReader(path) as fh:  # the first stream's bytes in any case
        assert fh.read(len(a)) == a
    assert _no_reader_thread()


def test_errors_come_where_the_data_is_read(tmp_path, small_pieces):
    payload = _payload()
    good = lzma.compress(payload, preset=0)
    (tmp_path / "cut.xz").write_bytes(good[: len(good) // 2])
    with XzReader(tmp_path / "cut.xz") as fh:
        start = fh.read(200)
        assert start == payload[:200]  # what precedes the damage is read
        with pytest.raises(EOFError, match="ended before the end-of-stream marker"):
            fh.read()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF
    (tmp_path / "flip.xz").write_bytes(bytes(flipped))
    with XzReader(tmp_path / "flip.xz") as fh, pytest.raises(lzma.LZMAError):
        fh.read()
    assert _no_reader_thread()


def test_worker_failure_reaches_the_reader(tmp_path, small_pieces, monkeypatch):
    (tmp_path / "x.xz").write_bytes(lzma.compress(_payload()))
    calls = []
    real = lzma.LZMADecompressor

    class Failing:
        def __init__(self) -> None:
            self._inner = real()

        def decompress(self, data, max_length=-1):
            calls.append(1)
            if len(calls) > 3:
                raise RuntimeError("decompressor failed")
            return self._inner.decompress(data, max_length)

        def __getattr__(self, name):
            return getattr(self._inner, name)

    monkeypatch.setattr(xz_stream.lzma, "LZMADecompressor", Failing)
    with XzReader(tmp_path / "x.xz") as fh:
        with pytest.raises(RuntimeError, match="decompressor failed"):
            fh.read()
        with pytest.raises(RuntimeError, match="decompressor failed"):  # and stays failed
            fh.read(10)
    assert _no_reader_thread()


def test_close_stops_a_worker_that_is_ahead(tmp_path, small_pieces):
    (tmp_path / "x.xz").write_bytes(lzma.compress(_payload(200_000)))
    fh = XzReader(tmp_path / "x.xz")
    assert len(fh.read(10)) == 10  # the worker is now blocked on the full queue
    fh.close()
    assert fh.closed and _no_reader_thread()
    with pytest.raises(ValueError):
        fh.read(1)


def test_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        XzReader(tmp_path / "none.xz")


# ---- tar.xz archives of OBJ frames ----------------------------------------------------------------


def _obj(points, faces) -> bytes:
    text = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in points.tolist())
    return (text + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())).encode()


def _archive(path, files: dict[str, bytes], mode: str) -> None:
    with tarfile.open(path, mode) as tf:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))


def _frames_archive(tmp_path, seed: int = 11):
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, 40, (30, 3))
    frames = rng.normal(size=(17, 40, 3)) * 10.0 ** rng.integers(-3, 4, size=(17, 40, 3))
    files = {f"models/run/{i + 1}.obj": _obj(frames[i], faces) for i in range(frames.shape[0])}
    files["models/run.obj"] = _obj(frames[3] + 1.0, faces)
    return files, frames, faces


def test_tar_xz_reads_the_same_arrays_as_a_plain_tar(tmp_path, small_pieces):
    files, frames, faces = _frames_archive(tmp_path)
    _archive(tmp_path / "a.tar", files, "w")
    _archive(tmp_path / "a.tar.xz", files, "w:xz")
    plain = read_obj_sequence(tmp_path / "a.tar")
    threaded = read_obj_sequence(tmp_path / "a.tar.xz")
    assert plain.frames.tobytes() == threaded.frames.tobytes() == frames.tobytes()
    assert plain.reference.tobytes() == threaded.reference.tobytes()
    np.testing.assert_array_equal(threaded.faces, faces)
    np.testing.assert_array_equal(plain.faces, threaded.faces)
    assert threaded.metadata["reference_source"] == plain.metadata["reference_source"] == "models/run.obj"
    assert threaded.metadata["first_frame"] == "a.tar.xz/models/run/1.obj"
    assert _no_reader_thread()


@pytest.mark.parametrize("damage", ["truncated", "flipped"])
def test_damaged_tar_xz_is_refused_clearly(tmp_path, small_pieces, damage):
    files, _, _ = _frames_archive(tmp_path)
    _archive(tmp_path / "a.tar.xz", files, "w:xz")
    raw = bytearray((tmp_path / "a.tar.xz").read_bytes())
    if damage == "truncated":
        raw = raw[: len(raw) // 2]
    else:
        raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "bad.tar.xz").write_bytes(bytes(raw))
    # (lzma may only see a flip at the block's check, after the damaged frames were read and refused)
    with pytest.raises(InvalidInputError, match=r"cannot read archive bad\.tar\.xz|^bad\.tar\.xz/models/run/"):
        read_obj_sequence(tmp_path / "bad.tar.xz")
    assert _no_reader_thread()


def test_unused_unparsable_member_does_not_fail_the_read(tmp_path, small_pieces):
    """Members are parsed as they are read; a parse failure counts only for a member that is used."""
    files, frames, _ = _frames_archive(tmp_path)
    files["models/other/broken.obj"] = b"v 1 2 x\n"
    _archive(tmp_path / "a.tar.xz", files, "w:xz")
    seq = read_obj_sequence(tmp_path / "a.tar.xz")
    assert seq.frames.tobytes() == frames.tobytes()
    files["models/run/5.obj"] = b"v 1 2\nv 3 4\n"
    files["models/run/9.obj"] = b"v 1 2\n"
    _archive(tmp_path / "b.tar.xz", files, "w:xz")
    with pytest.raises(InvalidInputError, match=r"^b\.tar\.xz/models/run/5\.obj: vertex 1 "):
        read_obj_sequence(tmp_path / "b.tar.xz")

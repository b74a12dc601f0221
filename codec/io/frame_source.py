"""Frames of an animation read block by block, for the memory-bounded encoder.

A :class:`FrameSource` gives an animation's shape (its :attr:`~FrameSource.template`: the reference,
connectivity, fps and metadata, with the reference as its only frame) and any run of its frames on
demand (:meth:`FrameSource.block`), so that a reader never needs more than one block of frames in
memory:

* an ``.npz`` whose ``frames`` member is stored (``np.savez``) is read in place: each block is read
  from the file at its offset (no mapping stays open, so what was read leaves the process with the
  block);
* an ``.npz`` whose ``frames`` member is deflated (``np.savez_compressed``, ``vhma decode -o x.npz``)
  is inflated once, as a stream, into a temporary file, then read the same way;
* a PC2 or MDD point cache is read in place (float32 frames after a header);
* a :class:`~vhma.sequence.Sequence` already in memory is sliced.

Other formats have no streaming reader: :func:`open_frames` returns None for them and the caller
reads the whole sequence.
"""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
import zipfile
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, TruncatedError
from vhma.io import npz, pointcache
from vhma.sequence import Sequence

__all__ = ["FrameSource", "ArrayFrames", "RawFrames", "open_frames", "probe_counts"]

#: bytes copied per step when a deflated ``frames`` member is inflated into a temporary file
_COPY_BYTES = 16 << 20


class FrameSource:
    """An animation whose frames are read on demand.

    Attributes
    ----------
    template : Sequence
        The shape: reference, connectivity, fps and metadata (its one frame is the reference).
    n_frames, n_points : int
        The animation's frame and point counts.
    """

    template: Sequence
    n_frames: int
    n_points: int

    def block(self, f0: int, f1: int) -> np.ndarray:
        """Frames ``f0:f1`` as a float64 array (f1 - f0, m, 3) that the caller may keep or modify."""
        raise NotImplementedError

    def points(self, lo: int, hi: int) -> np.ndarray:
        """Points ``lo:hi`` of every frame as a float64 array (F, hi - lo, 3)."""
        return np.concatenate([P[:, lo:hi] for _, P in self.blocks(32)], axis=0)

    def blocks(self, size: int):
        """``(f0, frames)`` of consecutive blocks of at most ``size`` frames, in order."""
        for f0 in range(0, self.n_frames, max(1, int(size))):
            yield f0, self.block(f0, min(self.n_frames, f0 + size))

    def sequence(self) -> Sequence:
        """The whole animation in memory (every frame read)."""
        return self.template.replace(frames=self.block(0, self.n_frames))

    def close(self) -> None:
        """Release what the source holds (a temporary file)."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _template(seq: Sequence) -> Sequence:
    return seq.replace(frames=seq.reference[None].copy())


class ArrayFrames(FrameSource):
    """The frames of a :class:`Sequence` in memory.

    Parameters
    ----------
    seq : Sequence
    """

    def __init__(self, seq: Sequence) -> None:
        self.seq = seq
        self.n_frames, self.n_points = seq.n_frames, seq.n_points
        self.template = _template(seq)

    def block(self, f0: int, f1: int) -> np.ndarray:
        return np.array(self.seq.frames[f0:f1], dtype=np.float64)

    def points(self, lo: int, hi: int) -> np.ndarray:
        return np.array(self.seq.frames[:, lo:hi], dtype=np.float64)


class RawFrames(FrameSource):
    """Frames stored as one C-order ``(F, m, 3)`` array at ``offset`` in a file.

    Parameters
    ----------
    path : path-like
        The file.
    offset : int
        Byte offset of the first value.
    dtype : numpy dtype
        Stored value type (float32/float64, any byte order, or integers).
    n_frames, n_points : int
    template : Sequence
        The shape (see :class:`FrameSource`).
    temporary : bool
        Delete ``path`` on :meth:`close` (an inflated copy).
    """

    def __init__(self, path: str | PathLike, offset: int, dtype, n_frames: int, n_points: int, template: Sequence,
                 temporary: bool = False) -> None:
        self.path = Path(path)
        self.offset = int(offset)
        self.dtype = np.dtype(dtype)
        self.n_frames, self.n_points = int(n_frames), int(n_points)
        self.template = template
        self.temporary = temporary
        need = self.offset + self.n_frames * self.n_points * 3 * self.dtype.itemsize
        if self.path.stat().st_size < need:
            raise TruncatedError(f"{self.path.name}: {self.path.stat().st_size} bytes; its frames need {need}")

    def block(self, f0: int, f1: int) -> np.ndarray:
        n = max(0, int(f1) - int(f0))
        per_frame = self.n_points * 3
        with open(self.path, "rb") as fh:
            fh.seek(self.offset + int(f0) * per_frame * self.dtype.itemsize)
            values = np.fromfile(fh, dtype=self.dtype, count=n * per_frame)
        if values.size != n * per_frame:
            raise TruncatedError(f"{self.path.name}: frames {f0}:{f1} run past the end of the file")
        return values.reshape(n, self.n_points, 3).astype(np.float64)

    def points(self, lo: int, hi: int) -> np.ndarray:
        per_frame, n = self.n_points * 3, 3 * (int(hi) - int(lo))
        out = np.empty((self.n_frames, n), dtype=self.dtype)
        with open(self.path, "rb") as fh:
            for f in range(self.n_frames):  # one run of values per frame
                fh.seek(self.offset + (f * per_frame + 3 * int(lo)) * self.dtype.itemsize)
                row = np.fromfile(fh, dtype=self.dtype, count=n)
                if row.size != n:
                    raise TruncatedError(f"{self.path.name}: frame {f} runs past the end of the file")
                out[f] = row
        return out.reshape(self.n_frames, -1, 3).astype(np.float64)

    def close(self) -> None:
        if self.temporary:
            self.path.unlink(missing_ok=True)


# ---- npz ------------------------------------------------------------------------------------------


def _member_data_offset(path: Path, info: zipfile.ZipInfo) -> int:
    """Offset in the archive of a stored member's first byte (after its local file header)."""
    with open(path, "rb") as fh:
        fh.seek(info.header_offset)
        local = fh.read(30)
    if len(local) != 30 or local[:4] != b"PK\x03\x04":
        raise InvalidInputError(f"{path.name}: bad local header for {info.filename}")
    name_len, extra_len = struct.unpack("<HH", local[26:30])
    return info.header_offset + 30 + name_len + extra_len


def _npz_frames(path: Path, reference=None, fps: float | None = None) -> FrameSource:
    """The frames of an ``.npz`` (see the module docstring); its other arrays are read whole."""
    try:
        with open(path, "rb") as fh:
            if fh.read(6) == b"\x93NUMPY":
                raise InvalidInputError(f"{path.name} is a single .npy array, not an .npz archive of named arrays")
        with np.load(path, allow_pickle=False) as data:
            npz._check_sizes(data, path)
            if "frames" not in data.files or "frames.npy" not in data.zip.namelist():
                raise InvalidInputError(f"{path.name} has no 'frames' array")
            arrays = {k: np.asarray(data[k]) for k in npz._KEYS if k != "frames" and k in data.files}
            info = data.zip.getinfo("frames.npy")
            with data.zip.open("frames.npy") as member:
                version = np.lib.format.read_magic(member)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, fortran, dtype = read(member)
                header_bytes = member.tell()
                if len(shape) != 3 or shape[2] != 3 or fortran or dtype.kind not in "biuf" or dtype.itemsize > 8:
                    order = " (Fortran order)" if fortran else ""
                    raise InvalidInputError(f"{path.name}: 'frames' must be a C-order (F, m, 3) array of real "
                                            f"numbers, got {dtype} {tuple(shape)}{order}")
                F, m = int(shape[0]), int(shape[1])
                if F == 0 or m == 0:
                    raise InvalidInputError(f"empty sequence: {F} frames of {m} points")
                raw_first = member.read(m * 3 * dtype.itemsize)
                if len(raw_first) != m * 3 * dtype.itemsize:
                    raise TruncatedError(f"{path.name}: 'frames' ends inside its first frame")
                first = np.frombuffer(raw_first, dtype=dtype).reshape(m, 3).astype(np.float64)
                temporary = None
                if info.compress_type == zipfile.ZIP_STORED:
                    offset = _member_data_offset(path, info) + header_bytes
                else:  # inflate once into a temporary file, as a stream
                    fd, temporary = tempfile.mkstemp(prefix="vhma-frames-", suffix=".raw")
                    with os.fdopen(fd, "wb") as out:
                        out.write(raw_first)
                        shutil.copyfileobj(member, out, _COPY_BYTES)
                    offset = 0
    except InvalidInputError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, NotImplementedError, SyntaxError,
            OverflowError, RuntimeError) as exc:
        raise InvalidInputError(f"cannot read {path.name}: {exc}") from None
    npz._check_values(arrays, path)
    if "reference" not in arrays and reference is None:
        arrays["reference"] = first
    seq = npz._sequence_of(arrays, first[None], path, reference, fps)
    if temporary is not None:
        return RawFrames(temporary, offset, dtype, F, m, seq, temporary=True)
    return RawFrames(path, offset, dtype, F, m, seq)


# ---- point caches -------------------------------------------------------------------------------


def _pc2_frames(path: Path, faces=None, reference=None, fps: float | None = None) -> FrameSource | None:
    """The frames of a PC2 file in place (None where its header or size is wrong: the whole-file
    reader then names what is)."""
    with open(path, "rb") as fh:
        head = fh.read(pointcache._PC2_HEADER.size)
    if len(head) < pointcache._PC2_HEADER.size:
        raise TruncatedError(f"{path.name}: {len(head)} bytes, shorter than the 32-byte PC2 header")
    sig, version, m, start, rate, n = pointcache._PC2_HEADER.unpack(head)
    if sig != pointcache.PC2_SIGNATURE or version != 1 or m <= 0 or n <= 0:
        return None  # the whole-file reader names what is wrong
    size = path.stat().st_size
    if size != pointcache._PC2_HEADER.size + 12 * m * n:
        return None
    source = RawFrames(path, pointcache._PC2_HEADER.size, "<f4", n, m, None)
    first = source.block(0, 1)[0]
    conn = pointcache._connectivity(faces, reference, m, path.name)
    conn.setdefault("reference", first)
    seq = Sequence(frames=conn["reference"][None], fps=30.0 if fps is None else fps, **conn)
    seq.metadata.update({"source": str(path), "start_frame": float(start), "sample_rate": float(rate)})
    source.template = seq
    return source


def _mdd_frames(path: Path, faces=None, reference=None, fps: float | None = None) -> FrameSource | None:
    """The frames of an MDD file in place (plain or with Blender's rest block; None where its size is
    wrong)."""
    with open(path, "rb") as fh:
        head = fh.read(8)
        if len(head) < 8:
            return None
        n, m = struct.unpack(">ii", head)
        if m <= 0 or n <= 0:
            return None
        times = np.frombuffer(fh.read(4 * n), ">f4").astype(np.float64)
    size = path.stat().st_size
    times_end = 8 + 4 * n
    plain, blender = times_end + 12 * m * n, times_end + 12 * m * (n + 1)
    if size not in (plain, blender) or times.size != n:
        return None
    extra = size == blender
    source = RawFrames(path, times_end + (12 * m if extra else 0), ">f4", n, m, None)
    if fps is None:  # as read_mdd: from evenly spaced times, else 30
        fps = 30.0
        steps = np.diff(times)
        if steps.size and steps[0] > 0 and np.allclose(steps, steps[0], rtol=1e-3, atol=0):
            rate = (n - 1) / (times[-1] - times[0])
            fps = float(round(rate, 3)) if abs(rate - round(rate, 3)) < 1e-4 * rate else float(rate)
    conn = pointcache._connectivity(faces, reference, m, path.name)
    if "reference" not in conn:
        conn["reference"] = (RawFrames(path, times_end, ">f4", 1, m, None).block(0, 1)[0] if extra
                             else source.block(0, 1)[0])
    seq = Sequence(frames=conn["reference"][None], fps=fps, **conn)
    seq.metadata.update({"source": str(path), "start_time": float(times[0])})
    if extra:
        seq.metadata["mdd_rest_block"] = "reference"
    source.template = seq
    return source


def open_frames(source, **options) -> FrameSource | None:
    """A :class:`FrameSource` for ``source``, or None where no streaming reader applies.

    Parameters
    ----------
    source : FrameSource, Sequence, path or array (F, m, 3)
        A source (returned as is), a sequence in memory, or a file: ``.npz``, ``.pc2`` or ``.mdd``
        are read block by block; any other path gives None (read it whole with
        :func:`vhma.load_sequence`).
    **options
        The reader options of :func:`vhma.load_sequence` (``reference=``, ``faces=``, ``fps=``);
        a streaming reader given any other option gives None.

    Returns
    -------
    FrameSource or None
    """
    if isinstance(source, FrameSource):
        return source
    if isinstance(source, Sequence):
        return ArrayFrames(source)
    if not isinstance(source, str | PathLike):
        return ArrayFrames(Sequence(source))
    path = Path(source)
    name = path.name.lower()
    if not path.is_file() or set(options) - {"reference", "faces", "fps"}:
        return None
    if name.endswith(".npz") and "faces" not in options:
        return _npz_frames(path, options.get("reference"), options.get("fps"))
    if name.endswith(".pc2"):
        return _pc2_frames(path, **options)
    if name.endswith(".mdd"):
        return _mdd_frames(path, **options)
    return None


def probe_counts(source) -> tuple[int, int] | None:
    """``(frames, points)`` of a sequence or file without reading its frames (None: not known
    without reading the file whole)."""
    if isinstance(source, Sequence | FrameSource):
        return source.n_frames, source.n_points
    if not isinstance(source, str | PathLike):
        try:
            shape = np.shape(source)
        except ValueError:  # ragged
            return None
        return (1, shape[0]) if len(shape) == 2 else ((shape[0], shape[1]) if len(shape) == 3 else None)
    path = Path(source)
    name = path.name.lower()
    try:
        if name.endswith(".npz") and path.is_file():
            with zipfile.ZipFile(path) as archive, archive.open("frames.npy") as member:
                version = np.lib.format.read_magic(member)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape = read(member)[0]
            return (int(shape[0]), int(shape[1])) if len(shape) == 3 else None
        if name.endswith(".pc2") and path.is_file():
            with open(path, "rb") as fh:
                head = fh.read(32)
            _, _, m, _, _, n = struct.unpack("<12siiffi", head)
            return n, m
        if name.endswith(".mdd") and path.is_file():
            with open(path, "rb") as fh:
                n, m = struct.unpack(">ii", fh.read(8))
            return n, m
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, struct.error, SyntaxError):
        return None
    return None

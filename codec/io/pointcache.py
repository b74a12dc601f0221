"""Point caches: PC2 (3ds Max / Blender "Point Cache 2") and MDD (LightWave / Blender "Motion Designer").

Both store bare float32 point positions per frame, with no connectivity: attach triangles with
``faces=`` (an (k, 3) array, or a mesh file such as the ``.obj`` the cache was baked from) and a rest
pose with ``reference=`` (an (m, 3) array or a mesh file, whose faces are used when ``faces=`` is not
given). Without them the sequence is a bare point cloud with the first frame as reference.

PC2 layout (little-endian)::

    offset  size  field
    0       12    signature  b"POINTCACHE2\\0"
    12      4     int32      file version (1)
    16      4     int32      number of points m
    20      4     float32    start frame
    24      4     float32    sample rate (frames between samples)
    28      4     int32      number of samples F
    32      12mF  float32    x y z of every point, sample after sample

PC2 stores no frame rate: the reader takes ``fps=`` (default 30) and keeps ``start_frame`` and
``sample_rate`` in ``metadata``; the writer writes them back (defaults 0 and 1).

MDD layout (big-endian)::

    offset  size  field
    0       4     int32      number of frames F
    4       4     int32      number of points m
    8       4F    float32    time of each frame, in seconds
    8+4F    12mF  float32    x y z of every point, frame after frame

The reader takes the frame rate from evenly spaced times (``fps=`` overrides). Blender's exporter
writes one extra block of points (the rest pose) before the F frames; a file exactly one block longer
is read that way, the extra block becoming the reference. The writer writes plain MDD (times
``i / fps``, no extra block). Any other size is refused as truncated or trailing data.

Positions are float32 in both formats: writing rounds float64 points to float32.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, TruncatedError
from vhma.io.atomic import atomic_write
from vhma.io.registry import load_sequence
from vhma.sequence import Sequence

__all__ = ["read_pc2", "write_pc2", "write_pc2_frames", "read_mdd", "write_mdd", "write_mdd_frames", "PC2_SIGNATURE"]

PC2_SIGNATURE = b"POINTCACHE2\0"
_PC2_HEADER = struct.Struct("<12siiffi")
#: refuse absurd header counts before allocating (2**31 floats is far beyond any real cache)
_MAX_VALUES = 1 << 31


def _connectivity(faces, reference, m: int, name: str) -> dict:
    """``faces``/``polygons``/``reference`` for a cache of ``m`` points from arrays or mesh files."""

    out: dict = {}
    if reference is not None:
        if isinstance(reference, str | PathLike):
            ref_seq = load_sequence(reference)
            out["reference"] = ref_seq.reference
            if faces is None:
                out["faces"], out["polygons"] = ref_seq.faces, ref_seq.polygons
        else:
            out["reference"] = np.asarray(reference, dtype=np.float64)
        if out["reference"].shape != (m, 3):
            raise InvalidInputError(f"reference has {out['reference'].shape[0]} points; {name} has {m}")
    if faces is not None:
        if isinstance(faces, str | PathLike):
            mesh = load_sequence(faces)
            if mesh.n_points != m:
                raise InvalidInputError(f"{Path(faces).name} has {mesh.n_points} points; {name} has {m}")
            out["faces"], out["polygons"] = mesh.faces, mesh.polygons
        else:
            out["faces"] = faces
    return out


def _points_block(raw: bytes, offset: int, count: int, m: int, dtype: str) -> np.ndarray:
    arr = np.frombuffer(raw, dtype=dtype, count=count * m * 3, offset=offset)
    return arr.reshape(count, m, 3).astype(np.float64)


# ---- PC2 -------------------------------------------------------------------------------------------


def read_pc2(
    path: str | PathLike, faces=None, reference=None, fps: float | None = None, **_options
) -> Sequence:
    """Read a PC2 point cache.

    Parameters
    ----------
    path : str or path-like
        The ``.pc2`` file.
    faces : array_like (k, 3) or str, optional
        Triangles, or a mesh file whose connectivity to use.
    reference : array_like (m, 3) or str, optional
        Rest pose (array or mesh file).
    fps : float, optional
        Frames per second (PC2 stores none; default 30).

    Returns
    -------
    Sequence
    """
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < _PC2_HEADER.size:
        raise TruncatedError(f"{path.name}: {len(raw)} bytes, shorter than the 32-byte PC2 header")
    sig, version, m, start, rate, n = _PC2_HEADER.unpack_from(raw)
    if sig != PC2_SIGNATURE:
        raise InvalidInputError(f"{path.name}: not a PC2 file (signature {sig!r})")
    if version != 1:
        raise InvalidInputError(f"{path.name}: PC2 version {version} is not supported (only 1)")
    if m <= 0 or n <= 0 or m * n * 3 > _MAX_VALUES:
        raise InvalidInputError(f"{path.name}: impossible PC2 counts ({n} samples of {m} points)")
    expected = _PC2_HEADER.size + 12 * m * n
    if len(raw) != expected:
        kind = TruncatedError if len(raw) < expected else InvalidInputError
        raise kind(f"{path.name}: {len(raw)} bytes; a PC2 of {n} samples x {m} points has {expected}")
    frames = _points_block(raw, _PC2_HEADER.size, n, m, "<f4")
    conn = _connectivity(faces, reference, m, path.name)
    seq = Sequence(frames=frames, fps=30.0 if fps is None else fps, **conn)
    seq.metadata.update({"source": str(path), "start_frame": float(start), "sample_rate": float(rate)})
    return seq


def write_pc2(seq: Sequence, path: str | PathLike, start_frame: float | None = None,
              sample_rate: float | None = None, **_options) -> None:
    """Write ``seq.frames`` as a PC2 cache (float32, little-endian), atomically.

    ``start_frame`` and ``sample_rate`` default to the values in ``seq.metadata`` (from a PC2 read),
    else 0 and 1.
    """
    write_pc2_frames(seq, [seq.frames], seq.n_frames, path, start_frame=start_frame, sample_rate=sample_rate)


def write_pc2_frames(template: Sequence, blocks: Iterable[np.ndarray], n_frames: int, path: str | PathLike,
                     start_frame: float | None = None, sample_rate: float | None = None, **_options) -> None:
    """Write ``n_frames`` frames arriving in blocks as a PC2 cache, one block in memory at a time (atomic).

    ``template`` gives the point count and the metadata (``start_frame``, ``sample_rate``) as for
    :func:`write_pc2`; :func:`vhma.io.registry.save_frames` checks the blocks' counts.
    """
    start = float(template.metadata.get("start_frame", 0.0) if start_frame is None else start_frame)
    rate = float(template.metadata.get("sample_rate", 1.0) if sample_rate is None else sample_rate)
    header = _PC2_HEADER.pack(PC2_SIGNATURE, 1, template.n_points, start, rate, n_frames)
    with atomic_write(path) as fh:
        fh.write(header)
        for block in blocks:
            fh.write(np.ascontiguousarray(block, dtype="<f4").tobytes())
            del block


# ---- MDD -------------------------------------------------------------------------------------------


def read_mdd(
    path: str | PathLike, faces=None, reference=None, fps: float | None = None, **_options
) -> Sequence:
    """Read an MDD point cache (big-endian); ``faces=``, ``reference=``, ``fps=`` as for :func:`read_pc2`.

    The frame rate comes from the stored times when they are evenly spaced, else 30 (``fps=`` wins).
    """
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < 8:
        raise TruncatedError(f"{path.name}: {len(raw)} bytes, shorter than the 8-byte MDD header")
    n, m = struct.unpack_from(">ii", raw)
    if m <= 0 or n <= 0 or m * n * 3 > _MAX_VALUES:
        raise InvalidInputError(f"{path.name}: impossible MDD counts ({n} frames of {m} points)")
    times_end = 8 + 4 * n
    plain = times_end + 12 * m * n
    blender = plain + 12 * m
    if len(raw) not in (plain, blender):
        kind = TruncatedError if len(raw) < plain else InvalidInputError
        raise kind(f"{path.name}: {len(raw)} bytes; an MDD of {n} frames x {m} points has {plain}")
    times = np.frombuffer(raw, ">f4", count=n, offset=8).astype(np.float64)
    extra = len(raw) == blender
    ref_block = None
    if extra:  # Blender's exporter: rest pose first, then the frames
        ref_block = _points_block(raw, times_end, 1, m, ">f4")[0]
        frames = _points_block(raw, times_end + 12 * m, n, m, ">f4")
    else:
        frames = _points_block(raw, times_end, n, m, ">f4")
    if fps is None:
        fps = 30.0
        steps = np.diff(times)
        if steps.size and steps[0] > 0 and np.allclose(steps, steps[0], rtol=1e-3, atol=0):
            rate = (n - 1) / (times[-1] - times[0])
            # float32 times: 1/25 reads back as 25.000001; snap to 3 decimals (23.976, 29.97 stay)
            fps = float(round(rate, 3)) if abs(rate - round(rate, 3)) < 1e-4 * rate else float(rate)
    conn = _connectivity(faces, reference, m, path.name)
    if ref_block is not None and "reference" not in conn:
        conn["reference"] = ref_block
    seq = Sequence(frames=frames, fps=fps, **conn)
    seq.metadata.update({"source": str(path), "start_time": float(times[0])})
    if extra:
        seq.metadata["mdd_rest_block"] = "reference"
    return seq


def write_mdd(seq: Sequence, path: str | PathLike, **_options) -> None:
    """Write ``seq.frames`` as MDD (big-endian float32; times ``i / fps`` seconds), atomically."""
    write_mdd_frames(seq, [seq.frames], seq.n_frames, path)


def write_mdd_frames(template: Sequence, blocks: Iterable[np.ndarray], n_frames: int, path: str | PathLike,
                     **_options) -> None:
    """Write ``n_frames`` frames arriving in blocks as MDD, one block in memory at a time (atomic)."""
    times = np.arange(n_frames, dtype=np.float64) / template.fps
    with atomic_write(path) as fh:
        fh.write(struct.pack(">ii", n_frames, template.n_points))
        fh.write(times.astype(">f4").tobytes())
        for block in blocks:
            fh.write(np.ascontiguousarray(block, dtype=">f4").tobytes())
            del block

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("pc2", (".pc2",), read_pc2, write_pc2, "Point Cache 2 (3ds Max/Blender): float32 points, no faces",
     write_pc2_frames),
    ("mdd", (".mdd",), read_mdd, write_mdd, "Motion Designer (LightWave/Blender): big-endian points",
     write_mdd_frames),
)

"""``.npz`` sequences: ``frames`` (F, m, 3) with optional ``faces``, ``tets``, ``fps``, ``reference``,
``polygon_indices``/``polygon_offsets``, ``components`` and ``metadata`` (a JSON object stored as a
0-d unicode string array, so no pickle is ever needed)."""

from __future__ import annotations

import io
import json
import tokenize
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError
from vhma.io.atomic import atomic_write
from vhma.io.registry import load_sequence
from vhma.sequence import Sequence

_KEYS = ("frames", "reference", "faces", "tets", "fps", "polygon_indices", "polygon_offsets", "components",
         "metadata")
_INDEX_KEYS = ("faces", "tets", "polygon_indices", "polygon_offsets", "components")
#: deflate expands at most about 1032:1, so a member cannot hold more than this many bytes per stored byte
_MAX_INFLATION = 1032


def _check_sizes(npz, path: Path) -> None:
    """Refuse members whose ``.npy`` header declares more data than the archive can hold, before numpy
    allocates it (a 1 KB file declaring a 8 TiB array)."""
    import math

    for key in _KEYS:
        name = f"{key}.npy"
        if key not in npz.files or name not in npz.zip.namelist():
            continue
        info = npz.zip.getinfo(name)
        with npz.zip.open(name) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
        declared = math.prod(int(n) for n in shape) * dtype.itemsize
        stored = info.compress_size if info.compress_type == zipfile.ZIP_STORED else _MAX_INFLATION * info.compress_size
        if declared > min(info.file_size, stored):
            raise InvalidInputError(f"cannot read {path.name}: '{key}' declares a {dtype} array of shape "
                                    f"{tuple(shape)} ({declared} bytes); the archive holds {info.file_size}")


def _check_values(arrays: dict, path: Path) -> None:
    """Real numbers where coordinates are, integers (or integral floats) where indices are."""
    for key in ("frames", "reference", "fps", *_INDEX_KEYS):
        if key not in arrays:
            continue
        a = arrays[key]
        kinds = "iuf" if key in _INDEX_KEYS else "biuf"
        if a.dtype.kind not in kinds or a.dtype.itemsize > 8:  # (float128 would overflow float64)
            raise InvalidInputError(f"{path.name}: '{key}' holds {a.dtype} values, not "
                                    f"{'indices' if key in _INDEX_KEYS else 'real numbers'}")
        b = a.astype(np.float64)  # (float16 would overflow comparing with 2^62)
        if key in _INDEX_KEYS and a.dtype.kind == "f" and a.size and not (
                np.isfinite(b).all() and np.abs(b).max() < 2.0**62 and np.all(b == np.round(b))):
            raise InvalidInputError(f"{path.name}: '{key}' holds values that are not integer indices")
    if "fps" in arrays and arrays["fps"].size != 1:
        raise InvalidInputError(f"{path.name}: 'fps' must be one number, got an array of shape {arrays['fps'].shape}")


def read_npz(path: Path, reference=None, fps: float | None = None, **_options) -> Sequence:
    """Read a ``.npz`` sequence (no pickled objects are ever loaded)."""
    try:
        with open(path, "rb") as fh:
            bare = fh.read(6) == b"\x93NUMPY"
        loaded = None if bare else np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise InvalidInputError(f"{path.name} is a single .npy array, not an .npz archive of named arrays")
        with loaded as data:
            _check_sizes(data, path)
            arrays = {k: np.asarray(data[k]) for k in _KEYS if k in data.files}
    except InvalidInputError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError, KeyError,
            tokenize.TokenError, SyntaxError, OverflowError, RuntimeError) as exc:
        # (numpy parsing a malformed .npy header; an encrypted member)
        raise InvalidInputError(f"cannot read {path.name}: {exc}") from None
    if "frames" not in arrays:
        raise InvalidInputError(f"{path.name} has no 'frames' array")
    _check_values(arrays, path)
    return _sequence_of(arrays, arrays["frames"], path, reference, fps)


def _sequence_of(arrays: dict, frames: np.ndarray, path: Path, reference, fps: float | None) -> Sequence:
    """The :class:`Sequence` of an archive's checked ``arrays`` with ``frames`` (all of them, or a
    stand-in for a reader that streams them)."""
    polygons = None
    if "polygon_indices" in arrays and "polygon_offsets" in arrays:
        polygons = (arrays["polygon_indices"], arrays["polygon_offsets"])
    ref = arrays.get("reference")
    if reference is not None:
        ref = reference if not isinstance(reference, str | Path) else _reference_from(reference)
    metadata = {}
    if "metadata" in arrays:
        try:
            metadata = json.loads(str(arrays["metadata"]))
        except (ValueError, RecursionError):
            raise InvalidInputError(f"{path.name}: 'metadata' is not a JSON object") from None
        if not isinstance(metadata, dict):
            raise InvalidInputError(f"{path.name}: 'metadata' is not a JSON object")
    return Sequence(
        metadata=metadata,
        frames=frames,
        reference=ref,
        faces=arrays.get("faces"),
        tets=arrays.get("tets"),
        polygons=polygons,
        components=arrays.get("components"),
        fps=float(fps if fps is not None else arrays["fps"].reshape(-1)[0] if "fps" in arrays else 30.0),
    )


def _reference_from(path) -> np.ndarray:

    return load_sequence(path).frames[0]


def write_npz(seq: Sequence, path: Path, **_options) -> None:
    """Write ``seq`` as ``.npz`` (compressed), atomically."""
    arrays = {"frames": seq.frames, **_other_arrays(seq)}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with atomic_write(path) as fh:
        fh.write(buf.getvalue())


def write_npz_frames(template: Sequence, blocks: Iterable[np.ndarray], n_frames: int, path: Path,
                     **_options) -> None:
    """Write ``n_frames`` frames arriving in blocks as ``.npz``, one block in memory at a time (atomic).

    The ``frames`` member is deflated as it is written (a ``.npy`` header for (n_frames, m, 3) float64,
    then the blocks); the other arrays come from ``template``. ``np.load`` reads it as any ``.npz``.
    """
    from numpy.lib import format as npy

    header = {"descr": npy.dtype_to_descr(np.dtype("<f8")), "fortran_order": False,
              "shape": (int(n_frames), template.n_points, 3)}
    with atomic_write(path) as fh, zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("frames.npy", "w", force_zip64=True) as member:
            npy.write_array_header_2_0(member, header)
            for block in blocks:
                member.write(np.ascontiguousarray(block, dtype="<f8").tobytes())
                del block
        for name, value in _other_arrays(template).items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                npy.write_array(member, np.asanyarray(value), allow_pickle=False)


def _other_arrays(seq: Sequence) -> dict:
    """Every array of the ``.npz`` layout but ``frames``."""
    arrays = {"reference": seq.reference, "fps": np.float64(seq.fps)}
    if seq.faces is not None:
        arrays["faces"] = seq.faces
    if seq.tets is not None:
        arrays["tets"] = seq.tets
    if seq.polygons is not None:
        arrays["polygon_indices"], arrays["polygon_offsets"] = seq.polygons
    if seq.components is not None:
        arrays["components"] = seq.components
    if seq.metadata:
        try:
            arrays["metadata"] = np.array(json.dumps(seq.metadata, default=str))
        except (TypeError, ValueError):
            pass  # metadata that JSON cannot hold is not carried (the arrays are what matters)
    return arrays

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("npz", (".npz",), read_npz, write_npz, "numpy archive: frames (F, m, 3) + connectivity", write_npz_frames),
)

"""``.npz`` sequences: ``frames`` (F, m, 3) with optional ``faces``, ``tets``, ``fps``, ``reference``,
``polygon_indices``/``polygon_offsets``, ``components`` and ``metadata`` (a JSON object stored as a
0-d unicode string array, so no pickle is ever needed)."""

from __future__ import annotations

import io
import json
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


def read_npz(path: Path, reference=None, fps: float | None = None, **_options) -> Sequence:
    """Read a ``.npz`` sequence (no pickled objects are ever loaded)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in _KEYS if k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError, KeyError) as exc:
        raise InvalidInputError(f"cannot read {path.name}: {exc}") from None
    if "frames" not in arrays:
        raise InvalidInputError(f"{path.name} has no 'frames' array")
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
        except ValueError:
            raise InvalidInputError(f"{path.name}: 'metadata' is not a JSON object") from None
        if not isinstance(metadata, dict):
            raise InvalidInputError(f"{path.name}: 'metadata' is not a JSON object")
    return Sequence(
        metadata=metadata,
        frames=arrays["frames"],
        reference=ref,
        faces=arrays.get("faces"),
        tets=arrays.get("tets"),
        polygons=polygons,
        components=arrays.get("components"),
        fps=float(fps if fps is not None else arrays.get("fps", 30.0)),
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

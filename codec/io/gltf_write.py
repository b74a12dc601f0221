"""glTF 2.0 export: a Sequence as the reference mesh plus one morph target per frame.

The file plays in standard viewers (Blender, three.js, Babylon.js, the Khronos sample viewer):

* one mesh, one primitive per component (``Sequence.components``; triangles, or ``POINTS`` for a bare
  point cloud), base ``POSITION`` = the reference pose;
* morph target ``i`` holds ``frames[i] - reference``; the mesh's default weights are zero, so a static
  viewer shows the reference pose;
* one animation ``"vhma"`` with a ``weights`` channel: at ``t = i / fps`` the weights are the unit
  vector ``e_i`` (frame ``i`` exactly). ``interpolation="LINEAR"`` (default) blends neighbouring
  frames between keys, ``"STEP"`` holds each frame. Only one or two weights are ever non-zero, which
  stays within viewers' limits on active morph targets.

Quantization (``max_error=``, in the sequence's units): positions and target displacements are stored
as integers on a uniform grid of step ``s`` (8-bit when that suffices, else 16-bit) with
``KHR_mesh_quantization``; the node's scale ``s`` and translation (the grid origin) map them back
(``world = origin + s * (q_base + q_target_i)``), so every point of every frame is within
``s * sqrt(3) / 2 <= max_error`` of the input. Where 16 bits cannot meet the bound, or without
``max_error``, positions are float32. Tetrahedral sequences export their boundary triangles (or
``faces``), polygon meshes their triangulation (``faces``).

``.glb`` is written as binary glTF; ``.gltf`` as JSON with the buffer embedded as a data URI.
Writing needs no third-party package.
"""

from __future__ import annotations

import base64
import json
import struct
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError
from vhma.geometry import tet_boundary
from vhma.io.atomic import atomic_write
from vhma.sequence import Sequence

__all__ = ["write_gltf", "quantization_step"]

_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _BYTE, _SHORT, _UINT, _USHORT = 5126, 5120, 5122, 5125, 5123
_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


def quantization_step(seq: Sequence, bits: int) -> tuple[float, np.ndarray]:
    """Grid step and origin so that the reference and every frame-minus-reference displacement fit in
    signed ``bits``-bit integers (``|q| <= 2**(bits-1) - 2``, one unit of rounding slack)."""
    limit = 2 ** (bits - 1) - 2
    pts = np.concatenate([seq.reference[None], seq.frames]).reshape(-1, 3)
    lo, hi = pts.min(0), pts.max(0)
    origin = (lo + hi) / 2
    span = max(float(np.max(hi - lo)) / 2, 0.0)
    disp = float(np.max(np.abs(seq.frames - seq.reference[None]))) if seq.n_frames else 0.0
    step = max(span / limit, disp / (limit - 1), np.finfo(np.float64).tiny)
    return float(step), origin


class _Bin:
    """The binary buffer: 4-byte aligned blocks, one bufferView each."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict] = []

    def add(self, raw: bytes, target: int | None = None, stride: int | None = None) -> int:
        while len(self.data) % 4:
            self.data.append(0)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        if stride is not None:
            view["byteStride"] = stride
        self.data += raw
        self.views.append(view)
        return len(self.views) - 1


def _primitive_ranges(seq: Sequence) -> list[tuple[int, int, np.ndarray | None]]:
    """``(start, stop, local triangles)`` per primitive: the components when faces stay inside them."""
    faces = seq.faces
    if faces is None and seq.tets is not None:

        faces = tet_boundary(seq.tets)
    comps = seq.components if seq.components is not None else np.array([0, seq.n_points])
    if faces is not None and comps.size > 2:
        owner = np.searchsorted(comps, faces, side="right") - 1
        if not np.all(owner == owner[:, :1]):
            comps = np.array([0, seq.n_points])  # faces cross components: one primitive
    out = []
    for c in range(comps.size - 1):
        a, b = int(comps[c]), int(comps[c + 1])
        if b == a:
            continue
        local = None
        if faces is not None:
            sel = faces[(faces[:, 0] >= a) & (faces[:, 0] < b)]
            local = sel - a if sel.size else None
        out.append((a, b, local))
    return out


def _component_names(seq: Sequence) -> dict[tuple[int, int], str]:
    """Component point ranges -> names from ``metadata["component_names"]`` (a JSON list), if any."""
    if seq.components is None or "component_names" not in seq.metadata:
        return {}
    try:
        names = json.loads(seq.metadata["component_names"])
    except (TypeError, ValueError):
        return {}
    comps = seq.components
    if not isinstance(names, list) or len(names) != comps.size - 1:
        return {}
    return {(int(comps[i]), int(comps[i + 1])): str(n) for i, n in enumerate(names)}


def _encode_positions(values: np.ndarray, kind: str):
    """``(bytes, componentType, byteStride, min, max)`` of (n, 3) values: float32, or int8/int16 grid
    units padded to 4-byte elements as vertex attributes require."""
    if kind == "float":
        v = np.ascontiguousarray(values, dtype="<f4")
        return v.tobytes(), _FLOAT, None, v.min(0).tolist(), v.max(0).tolist()
    dtype, ctype = ("<i1", _BYTE) if kind == "int8" else ("<i2", _SHORT)
    q = np.zeros((values.shape[0], 4), dtype=dtype)
    q[:, :3] = values
    stride = 4 * np.dtype(dtype).itemsize
    return q.tobytes(), ctype, stride, q[:, :3].min(0).tolist(), q[:, :3].max(0).tolist()


def write_gltf(
    seq: Sequence,
    path: str | PathLike,
    max_error: float | None = None,
    interpolation: str = "LINEAR",
    **_options,
) -> None:
    """Write ``seq`` as glTF 2.0 (``.glb`` binary, or ``.gltf`` with an embedded buffer), atomically.

    Parameters
    ----------
    seq : Sequence
        The animation.
    path : str or path-like
        Output ``.glb`` or ``.gltf``.
    max_error : float, optional
        Largest allowed position error (Euclidean, the sequence's units): enables
        KHR_mesh_quantization when an 8- or 16-bit grid meets it; float32 otherwise.
    interpolation : {"LINEAR", "STEP"}
        Sampler of the weights animation.
    """
    path = Path(path)
    interpolation = interpolation.upper()
    if interpolation not in ("LINEAR", "STEP"):
        raise InvalidInputError(f"interpolation must be LINEAR or STEP, got {interpolation!r}")
    if max_error is not None and not (np.isfinite(max_error) and max_error > 0):
        raise InvalidInputError(f"max_error must be a positive number, got {max_error}")
    seq.validate_finite()
    kind, step, origin = "float", 1.0, np.zeros(3)
    if max_error is not None:
        for bits, name in ((8, "int8"), (16, "int16")):
            s, o = quantization_step(seq, bits)
            # grid error, plus float32 evaluation in a viewer (origin + s * q)
            magnitude = float(np.max(np.abs(seq.frames))) if seq.n_frames else 0.0
            if s * np.sqrt(3) / 2 + 4 * magnitude * np.finfo(np.float32).eps <= max_error:
                kind, step, origin = name, s, o
                break
    if kind == "float":
        base = seq.reference
        targets = seq.frames - seq.reference[None]
    else:
        q_frames = np.rint((seq.frames - origin) / step)
        base = np.rint((seq.reference - origin) / step)
        targets = q_frames - base[None]

    animate = not (seq.n_frames == 1 and np.array_equal(seq.frames[0], seq.reference))
    binary = _Bin()
    accessors: list[dict] = []

    def accessor(view, ctype, count, type_, lo=None, hi=None, offset=0):
        acc = {"bufferView": view, "componentType": ctype, "count": int(count), "type": type_}
        if offset:
            acc["byteOffset"] = offset
        if lo is not None:
            acc["min"], acc["max"] = lo, hi
        accessors.append(acc)
        return len(accessors) - 1

    names = _component_names(seq)
    primitives = []
    for a, b, faces in _primitive_ranges(seq):
        raw, ctype, stride, lo, hi = _encode_positions(base[a:b], kind)
        prim = {
            "attributes": {
                "POSITION": accessor(binary.add(raw, _ARRAY_BUFFER, stride), ctype, b - a, "VEC3", lo, hi)
            }
        }
        if faces is not None:
            big = b - a > 65535
            idx = np.ascontiguousarray(faces.reshape(-1), dtype="<u4" if big else "<u2")
            prim["indices"] = accessor(
                binary.add(idx.tobytes(), _ELEMENT_ARRAY_BUFFER),
                _UINT if big else _USHORT,
                idx.size,
                "SCALAR",
            )
            prim["mode"] = 4
        else:
            prim["mode"] = 0  # POINTS
        if animate:
            prim["targets"] = []
            for i in range(seq.n_frames):
                raw, ctype, stride, lo, hi = _encode_positions(targets[i, a:b], kind)
                view = binary.add(raw, _ARRAY_BUFFER, stride)
                prim["targets"].append({"POSITION": accessor(view, ctype, b - a, "VEC3", lo, hi)})
        if (a, b) in names:
            prim["extras"] = {"name": names[(a, b)]}
        primitives.append(prim)

    mesh = {"name": seq.metadata.get("name", "vhma"), "primitives": primitives}
    node = {"name": "vhma", "mesh": 0}
    if kind != "float":
        node["translation"] = [float(v) for v in origin]
        node["scale"] = [step, step, step]
    doc: dict = {
        "asset": {"version": "2.0", "generator": f"vhma {_version()}"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [node],
        "meshes": [mesh],
    }
    if animate:
        mesh["weights"] = [0.0] * seq.n_frames
        mesh["extras"] = {"targetNames": [f"frame_{i + 1:04d}" for i in range(seq.n_frames)]}
        times = (np.arange(seq.n_frames) / seq.fps).astype("<f4")
        t_acc = accessor(
            binary.add(times.tobytes()), _FLOAT, times.size, "SCALAR", [float(times[0])], [float(times[-1])]
        )
        weights = np.eye(seq.n_frames, dtype="<f4")
        w_acc = accessor(binary.add(weights.tobytes()), _FLOAT, weights.size, "SCALAR")
        doc["animations"] = [
            {
                "name": "vhma",
                "samplers": [{"input": t_acc, "output": w_acc, "interpolation": interpolation}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
            }
        ]
    if kind != "float":
        doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    doc["extras"] = {
        "vhma": {
            "fps": seq.fps,
            "frames": seq.n_frames,
            "points": seq.n_points,
            "position_storage": kind,
            "max_position_error": (step * np.sqrt(3) / 2) if kind != "float" else None,
        }
    }
    doc["accessors"] = accessors
    doc["bufferViews"] = binary.views
    while len(binary.data) % 4:
        binary.data.append(0)
    doc["buffers"] = [{"byteLength": len(binary.data)}]

    if path.suffix.lower() == ".gltf":
        doc["buffers"][0]["uri"] = (
            "data:application/octet-stream;base64," + base64.b64encode(bytes(binary.data)).decode()
        )
        with atomic_write(path) as fh:
            fh.write(json.dumps(doc, separators=(",", ":")).encode())
        return
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary.data)
    with atomic_write(path) as fh:
        fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
        fh.write(struct.pack("<II", len(text), _CHUNK_JSON) + text)
        fh.write(struct.pack("<II", len(binary.data), _CHUNK_BIN) + bytes(binary.data))


def _version() -> str:
    try:
        from vhma import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"

"""glTF 2.0 import (``.glb``/``.gltf``): skinned, morphing and rigid animations baked to per-frame points.

Reading
-------
The default scene's node hierarchy is evaluated at ``fps`` samples per second over the chosen
animation (``animation=``: a name or an index, default the first; a file without animations gives one
frame). Samplers follow the glTF 2.0 specification:

* ``STEP``: the value of the last keyframe at or before the time;
* ``LINEAR``: linear interpolation, spherical linear (shortest arc) for rotations;
* ``CUBICSPLINE``: cubic Hermite with the stored in/out tangents scaled by the key interval,
  rotations normalized afterwards.

Quaternions are used as stored, as three.js uses them: one off unit length (the specification asks for
unit ones; SimpleSkin's keys are rounded to three decimals) turns and slightly scales, and the reader
warns, naming how many (a renormalised rotation would differ from what three.js shows by up to
``2 |1 - |q||`` of the distance to the joint).

Before the first and after the last keyframe the end values hold. Times run from 0 (the spec's time
origin) to the last keyframe of the animation; ``time_range=(t0, t1)`` samples a part of it. The
sequence's ``fps`` is the sampling rate and ``metadata["duration"]`` the animation's length in seconds.

Every mesh primitive drawn by a scene node becomes one component (``Sequence.components`` offsets, in
scene traversal order, and ``metadata["component_names"]``: a JSON list of ``"node/mesh/primitive"``
names). Per frame and primitive:

1. morph targets: ``POSITION + sum_i w_i * target_i.POSITION`` with the node's animated weights (or
   the node's / mesh's default ``weights``);
2. skinning (a node with ``skin`` and a primitive with ``JOINTS_n``/``WEIGHTS_n``): linear blend
   skinning, ``sum_k w_k * (G(joint_k) @ inverseBindMatrix_k) @ v``, with ``G`` the joint's global
   transform; as the specification requires, the skinned mesh node's own transform is ignored;
3. otherwise the node's global transform.

Triangles come from the indices (non-indexed primitives give a polygon soup: every corner its own
point, kept as stored, as in Fox.glb); strips and fans are converted to triangles; point and line
primitives contribute points without faces. Positions may be float or (KHR_mesh_quantization) integer,
normalized or not. KHR_draco_mesh_compression is decoded with DracoPy. Other required extensions
that change geometry (EXT_meshopt_compression ...) are refused with UnsupportedFeatureError.

The reference (``reference=``): ``"rest"`` (default) evaluates the hierarchy at the nodes' default
transforms with default morph weights, skinning applied: the un-animated scene a viewer shows, in the
same space as the frames. ``"bind"`` is the stored geometry in bind space for skinned primitives (the
pose the skin was bound in; for CesiumMan it is Z-up while the scene is Y-up) and the default pose for
the others; ``"first"`` is the first frame. An (m, 3) array or a mesh file works too.

Node transforms are evaluated for every node tree in the file, not only the scene's: skeletons may
live outside the scene (BrainStem_draco.glb's does, so its skinned mesh stays Z-up, as the spec's
"ignore the skinned mesh node's transform" rule implies).

Needs pygltflib: ``pip install "vhma[gltf]"``.
"""

from __future__ import annotations

import base64
import json
import os
import re
import struct
import warnings
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError, VhmaError
from vhma.io.gltf_meshopt import decode_view
from vhma.io.gltf_write import write_gltf
from vhma.io.registry import load_sequence
from vhma.sequence import Sequence

__all__ = ["read_gltf", "GltfDocument", "sample_channel", "quaternion_matrices"]

_COMPONENT_DTYPES = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
_TYPE_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
#: required extensions that do not change positions or connectivity (materials, textures, lights ...)
_HARMLESS_PREFIXES = ("KHR_materials_", "KHR_texture_", "KHR_lights_", "EXT_texture_", "KHR_xmp")
_SUPPORTED_REQUIRED = {"KHR_mesh_quantization", "KHR_draco_mesh_compression", "EXT_meshopt_compression",
                       "KHR_meshopt_compression"}
#: cap on the frames one read may sample (prevents a hostile duration from exhausting memory)
_MAX_FRAMES = 1_000_000
#: cap on values in one array the file's header alone sizes (zero accessors, baked frames): 2**31
_MAX_VALUES = 1 << 31
#: default cap on the JSON objects of a document (VHMA_MAX_GLTF_OBJECTS): pygltflib decodes objects
#: slowly, so a small file of many empty objects would otherwise take seconds; real assets stay below
#: it, or below one object per GLTF_BYTES_PER_OBJECT bytes of their file (a many-part deliverable's
#: accessors each own a buffer view of data), which the default also allows
MAX_GLTF_OBJECTS = 4096
GLTF_BYTES_PER_OBJECT = 256
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def max_gltf_objects(environ=None, file_bytes: int = 0) -> int | None:
    """``VHMA_MAX_GLTF_OBJECTS`` (an integer; ``0`` or ``none``: no limit), else :data:`MAX_GLTF_OBJECTS`
    or one object per :data:`GLTF_BYTES_PER_OBJECT` of a file of ``file_bytes``, the larger (the cost
    pygltflib may spend stays in proportion to the input)."""
    text = (os.environ if environ is None else environ).get("VHMA_MAX_GLTF_OBJECTS", "").strip().lower()
    if not text:
        return max(MAX_GLTF_OBJECTS, int(file_bytes) // GLTF_BYTES_PER_OBJECT)
    if text in ("0", "none"):
        return None
    try:
        return int(text)
    except ValueError:
        raise InvalidInputError(f"VHMA_MAX_GLTF_OBJECTS must be an integer, 0 or 'none', got {text!r}") from None


def _check_object_count(path: Path) -> None:
    """Refuse a document whose JSON holds more objects than :func:`max_gltf_objects`, before pygltflib
    decodes them (counted without parsing: ``{`` outside strings)."""
    try:
        cap = max_gltf_objects(file_bytes=path.stat().st_size)
    except OSError:
        return  # pygltflib reports it
    if cap is None:
        return
    try:
        with open(path, "rb") as fh:
            text = fh.read(20)
            if text[:4] == b"glTF" and len(text) == 20:  # GLB: the first chunk is the JSON
                text = fh.read(struct.unpack_from("<I", text, 12)[0])
            else:
                text += fh.read()
    except OSError:
        return  # pygltflib reports it
    count = _JSON_STRING.sub(b"", text).count(b"{")
    if count > cap:
        raise InvalidInputError(f"{path.name}: its JSON holds {count} objects, more than the limit of {cap} "
                                "(VHMA_MAX_GLTF_OBJECTS raises it; 0 or none: no limit)")


def _pygltflib():
    try:
        import pygltflib
    except ImportError:
        raise UnsupportedFeatureError('glTF needs pygltflib: pip install "vhma[gltf]"') from None
    return pygltflib


# ---- document and accessors -----------------------------------------------------------------------


class GltfDocument:
    """A loaded glTF with its buffers resolved, and typed accessor reads."""

    def __init__(self, path: Path) -> None:
        pygltflib = _pygltflib()
        self.path = path
        _check_object_count(path)
        try:
            with warnings.catch_warnings():  # pygltflib warns (not raises) on unknown GLB chunks
                warnings.simplefilter("ignore")
                self.gltf = pygltflib.GLTF2().load(str(path))
        except Exception as exc:  # pygltflib raises many kinds on bad JSON / GLB headers
            raise InvalidInputError(f"cannot read {path.name} as glTF: {type(exc).__name__}: {exc}") from None
        if self.gltf is None:
            raise InvalidInputError(f"cannot read {path.name} as glTF")
        self._buffers: dict[int, bytes] = {}
        self._decoded_views: dict[int, bytes] = {}
        required = set(self.gltf.extensionsRequired or [])
        bad = sorted(e for e in required - _SUPPORTED_REQUIRED if not e.startswith(_HARMLESS_PREFIXES))
        if bad:
            raise UnsupportedFeatureError(
                f"{path.name} requires glTF extensions vhma cannot read: {', '.join(bad)}"
            )

    def buffer(self, index: int) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        buffers = self.gltf.buffers or []
        if not 0 <= index < len(buffers):
            raise InvalidInputError(f"{self.path.name}: buffer {index} does not exist")
        buf = buffers[index]
        uri = buf.uri
        if uri is None:
            data = self.gltf.binary_blob()
            if data is None:
                raise InvalidInputError(
                    f"{self.path.name}: buffer {index} has no uri and the file no GLB chunk"
                )
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1])
            except (ValueError, IndexError):
                raise InvalidInputError(f"{self.path.name}: buffer {index} has a bad data URI") from None
        else:
            from urllib.parse import unquote

            file = None
            try:  # no more than the buffer declares (a uri may name any file)
                file = (self.path.parent / unquote(uri)).resolve()
                if file.is_file():
                    with open(file, "rb") as fh:
                        size = file.stat().st_size
                        data = fh.read(size if buf.byteLength is None else min(max(int(buf.byteLength), 0), size))
                else:
                    file = None
            except (OSError, ValueError, TypeError, OverflowError) as exc:
                raise InvalidInputError(f"{self.path.name}: cannot read buffer file {uri[:100]}: "
                                        f"{type(exc).__name__}") from None
            if file is None:
                raise InvalidInputError(f"{self.path.name}: buffer file {uri[:100]} not found beside it")
        if len(data) < (buf.byteLength or 0):
            raise InvalidInputError(
                f"{self.path.name}: buffer {index} holds {len(data)} of {buf.byteLength} bytes"
            )
        self._buffers[index] = data
        return data

    def buffer_view(self, index: int) -> tuple[bytes, int, int, int | None]:
        """``(buffer bytes, start offset, length, byteStride)`` of a buffer view, bounds-checked.

        A view compressed with ``EXT_meshopt_compression`` / ``KHR_meshopt_compression`` is decoded
        (once) with meshoptimizer's decoder (:mod:`vhma.io.gltf_meshopt`).
        """
        views = self.gltf.bufferViews or []
        if not 0 <= index < len(views):
            raise InvalidInputError(f"{self.path.name}: bufferView {index} does not exist")
        view = views[index]
        ext = view.extensions or {}
        compressed = ext.get("KHR_meshopt_compression") or ext.get("EXT_meshopt_compression")
        if compressed is not None:
            if index not in self._decoded_views:

                self._decoded_views[index] = decode_view(self, index, compressed)
            raw = self._decoded_views[index]
            if view.byteLength is not None and len(raw) < view.byteLength:
                raise InvalidInputError(f"{self.path.name}: meshopt bufferView {index} decodes to {len(raw)} of "
                                        f"{view.byteLength} bytes")
            return raw, 0, len(raw), view.byteStride
        data = self.buffer(view.buffer)
        start = view.byteOffset or 0
        if start + view.byteLength > len(data):
            raise InvalidInputError(f"{self.path.name}: bufferView {index} runs past its buffer")
        return data, start, view.byteLength, view.byteStride

    def _read_elements(self, view_index, byte_offset, count, dtype, width, stride_override=None):
        data, start, length, stride = self.buffer_view(view_index)
        item = np.dtype(dtype).itemsize * width
        stride = stride or item
        if not isinstance(stride, int) or stride < item:  # (a negative stride would read outside the buffer)
            raise InvalidInputError(f"{self.path.name}: bufferView {view_index} has byteStride {stride!r}, "
                                    f"less than its {item}-byte elements")
        begin = start + (byte_offset or 0)
        need = (count - 1) * stride + item if count else 0
        if (byte_offset or 0) + need > length:
            raise InvalidInputError(f"{self.path.name}: accessor data runs past bufferView {view_index}")
        if stride == item:
            arr = np.frombuffer(
                data, dtype=np.dtype(dtype).newbyteorder("<"), count=count * width, offset=begin
            )
            return arr.reshape(count, width)
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(data, dtype=np.uint8, count=need, offset=begin),
            shape=(count, item),
            strides=(stride, 1),
        )
        return np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder("<")).reshape(count, width)

    def accessor(self, index: int, as_float: bool = True) -> np.ndarray:
        """Accessor ``index`` as an array (count, width), sparse substitution and normalization applied.

        ``as_float`` converts to float64 (normalized integers scaled per the spec); otherwise integer
        accessors keep their integer values (indices, joints).
        """
        accessors = self.gltf.accessors or []
        if index is None or not 0 <= index < len(accessors):
            raise InvalidInputError(f"{self.path.name}: accessor {index} does not exist")
        acc = accessors[index]
        dtype = _COMPONENT_DTYPES.get(acc.componentType)
        width = _TYPE_WIDTH.get(acc.type)
        if dtype is None or width is None:
            raise InvalidInputError(f"{self.path.name}: accessor {index} has an invalid type")
        if acc.count is None or acc.count < 0:
            raise InvalidInputError(f"{self.path.name}: accessor {index} has an invalid count")
        if acc.bufferView is None:
            if acc.count * width > _MAX_VALUES:  # all-zero (sparse) accessors: sized by the header alone
                raise InvalidInputError(f"{self.path.name}: accessor {index} declares {acc.count} elements")
            arr = np.zeros((acc.count, width), dtype=dtype)
        else:
            arr = self._read_elements(acc.bufferView, acc.byteOffset, acc.count, dtype, width).copy()
        if acc.sparse is not None and acc.sparse.count:
            sp = acc.sparse
            idx_dtype = _COMPONENT_DTYPES.get(sp.indices.componentType)
            ids = self._read_elements(sp.indices.bufferView, sp.indices.byteOffset, sp.count, idx_dtype, 1)[
                :, 0
            ]
            vals = self._read_elements(sp.values.bufferView, sp.values.byteOffset, sp.count, dtype, width)
            if ids.size and int(ids.max()) >= acc.count:
                raise InvalidInputError(f"{self.path.name}: sparse accessor {index} indexes past its count")
            arr[ids.astype(np.int64)] = vals
        if not as_float:
            return arr
        out = arr.astype(np.float64)
        if acc.normalized and acc.componentType in _NORMALIZE:
            out = np.maximum(out / _NORMALIZE[acc.componentType], -1.0)
        return out


# ---- transforms -----------------------------------------------------------------------------------


def quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """Matrices (..., 3, 3) of quaternions ``q`` (..., 4) stored as glTF does: x, y, z, w.

    The rotation of a unit quaternion. A quaternion off unit length (the specification requires unit
    ones; some files store them rounded) is used as stored, as three.js composes it
    (``Matrix4.compose``): what a viewer shows, not a renormalised rotation.
    """
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def _trs_matrices(t, r, s) -> np.ndarray:
    m = np.zeros(t.shape[:-1] + (4, 4))
    m[..., :3, :3] = quaternion_matrices(r) * s[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Shortest-arc spherical interpolation as three.js computes it (``Quaternion.slerpFlat``): the keys
    themselves at ``u`` = 0 and 1 (as stored, unit or not), a renormalised lerp for tiny steps."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    sign = np.where(dot >= 0, 1.0, -1.0)  # shortest arc
    u = u[..., None]
    sqr_sin = 1.0 - dot * dot
    slerp = sqr_sin > np.finfo(np.float64).eps
    sin = np.sqrt(np.where(slerp, sqr_sin, 1.0))
    angle = np.arctan2(sin, dot * sign)
    a = np.where(slerp, np.sin((1 - u) * angle) / sin, 1 - u)
    b = np.where(slerp, np.sin(u * angle) / sin, u)
    q = a * q0 + (b * sign) * q1
    lerp = ~slerp
    if np.any(lerp):
        length = np.linalg.norm(q, axis=-1, keepdims=True)
        q = np.where(lerp, q / np.where(length > 0, length, 1.0), q)
    q = np.where(u <= 0, q0, q)
    return np.where(u >= 1, q1, q)


#: sample times this close to a keyframe time (seconds) are taken as the keyframe itself
SNAP_SECONDS = 1e-5


def _snap_to_keys(times: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Key times are float32: a frame at ``i / fps`` may fall a hair before its key, and a STEP
    sampler would then return the previous key. Times within :data:`SNAP_SECONDS` snap to the key."""
    j = np.clip(np.searchsorted(keys, times), 1, max(keys.size - 1, 1))
    lo, hi = keys[j - 1], keys[np.minimum(j, keys.size - 1)]
    nearest = np.where(np.abs(times - lo) <= np.abs(hi - times), lo, hi)
    return np.where(np.abs(nearest - times) <= SNAP_SECONDS, nearest, times)


def sample_channel(
    times: np.ndarray, keys: np.ndarray, values: np.ndarray, interpolation: str, rotation: bool = False
) -> np.ndarray:
    """Sample one animation sampler at ``times`` per the glTF 2.0 rules.

    Parameters
    ----------
    times : ndarray (T,)
        Sample times in seconds.
    keys : ndarray (K,)
        Keyframe times (strictly increasing).
    values : ndarray (K, w), or (3K, w) for CUBICSPLINE (in-tangent, value, out-tangent per key)
        Keyframe outputs.
    interpolation : {"LINEAR", "STEP", "CUBICSPLINE"}
    rotation : bool
        Quaternion outputs: slerp for LINEAR, normalization for CUBICSPLINE.

    Returns
    -------
    ndarray (T, w)
    """
    keys = np.asarray(keys, dtype=np.float64).reshape(-1)
    k = keys.size
    times = _snap_to_keys(np.asarray(times, dtype=np.float64), keys)
    if interpolation == "CUBICSPLINE":
        v = values.reshape(k, 3, -1)
        in_tan, val, out_tan = v[:, 0], v[:, 1], v[:, 2]
    else:
        val = values.reshape(k, -1)
    if k == 1:
        return np.repeat(val[:1], times.size, axis=0)
    i = np.clip(np.searchsorted(keys, times, side="right") - 1, 0, k - 2)
    t0, t1 = keys[i], keys[i + 1]
    u = np.clip((times - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)
    if interpolation == "STEP":
        out = np.where((times >= t1)[:, None], val[i + 1], val[i])
    elif interpolation == "CUBICSPLINE":
        dt = (t1 - t0)[:, None]
        u2, u3 = (u * u)[:, None], (u * u * u)[:, None]
        uu = u[:, None]
        out = (
            (2 * u3 - 3 * u2 + 1) * val[i]
            + (u3 - 2 * u2 + uu) * dt * out_tan[i]
            + (-2 * u3 + 3 * u2) * val[i + 1]
            + (u3 - u2) * dt * in_tan[i + 1]
        )
        if rotation:
            out = out / np.linalg.norm(out, axis=-1, keepdims=True)
    elif rotation:
        out = _slerp(val[i], val[i + 1], u)
    else:
        out = val[i] + (val[i + 1] - val[i]) * u[:, None]
    return out


# ---- scene evaluation -----------------------------------------------------------------------------


@dataclass
class _Primitive:
    node: int
    name: str
    positions: np.ndarray  # (n, 3) in mesh space
    targets: np.ndarray | None  # (t, n, 3) POSITION displacements
    default_weights: np.ndarray  # (t,)
    faces: np.ndarray | None  # (k, 3) local indices
    joints: np.ndarray | None = None  # (n, J) joint slots (into skin.joints)
    weights: np.ndarray | None = None  # (n, J)
    skin: int | None = None
    extras: dict = field(default_factory=dict)
    mesh: int | None = None  # the source mesh and primitive index (for writers that keep its attributes)
    primitive: int | None = None


def _triangles(mode: int, idx: np.ndarray, name: str) -> np.ndarray | None:
    if mode == 4:
        if idx.size % 3:
            raise InvalidInputError(f"{name}: {idx.size} triangle indices is not a multiple of 3")
        return idx.reshape(-1, 3)
    if mode == 5:  # strip: alternate winding
        if idx.size < 3:
            return None
        j = np.arange(idx.size - 2)
        tri = np.stack([idx[j], idx[j + 1], idx[j + 2]], 1)
        tri[1::2] = tri[1::2][:, [1, 0, 2]]
        return tri
    if mode == 6:  # fan
        if idx.size < 3:
            return None
        j = np.arange(1, idx.size - 1)
        return np.stack([np.full(j.size, idx[0]), idx[j], idx[j + 1]], 1)
    return None  # points, lines, line loops/strips: no faces


class _Scene:
    def __init__(self, doc: GltfDocument) -> None:
        self.doc = doc
        g = doc.gltf
        self.nodes = g.nodes or []
        n = len(self.nodes)
        self.parent = np.full(n, -1)
        for i, node in enumerate(self.nodes):
            for c in node.children or []:
                if not 0 <= c < n or self.parent[c] != -1:
                    raise InvalidInputError(f"{doc.path.name}: node {i} has an invalid or shared child {c}")
                self.parent[c] = i
        scenes = g.scenes or []
        if scenes:
            index = g.scene if g.scene is not None else 0
            if not 0 <= index < len(scenes):
                raise InvalidInputError(f"{doc.path.name}: default scene {index} does not exist")
            scene = scenes[index]
            roots = list(scene.nodes or [])
        else:
            roots = [i for i in range(n) if self.parent[i] == -1]
        if any(not 0 <= r < n for r in roots):
            raise InvalidInputError(f"{doc.path.name}: the scene lists a missing node")
        #: nodes the scene draws, parents before children (primitives come in this order)
        self.order = self._walk(roots)
        # Joints may live outside the scene's trees (BrainStem_draco's skeleton does): transforms are
        # evaluated for every tree of the file.
        self.all_order = self._walk([i for i in range(n) if self.parent[i] == -1])
        if len(self.all_order) != n:
            raise InvalidInputError(f"{doc.path.name}: node hierarchy has a cycle")
        t = np.zeros((n, 3))
        r = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        s = np.ones((n, 3))
        self.static_matrix: dict[int, np.ndarray] = {}
        for i, node in enumerate(self.nodes):
            if node.matrix is not None and not np.allclose(node.matrix, np.eye(4).reshape(-1)):
                self.static_matrix[i] = (
                    np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
                )  # column-major
            if node.translation is not None:
                t[i] = node.translation
            if node.rotation is not None:
                r[i] = node.rotation
            if node.scale is not None:
                s[i] = node.scale
        self.default_trs = (t, r, s)

    def _walk(self, roots) -> list[int]:
        order, stack, seen = [], list(reversed(roots)), set()
        while stack:
            i = stack.pop()
            if i in seen:
                raise InvalidInputError(f"{self.doc.path.name}: node hierarchy has a cycle at node {i}")
            seen.add(i)
            order.append(i)
            stack.extend(reversed(self.nodes[i].children or []))
        return order

    def globals(self, t, r, s) -> np.ndarray:
        """Global matrices (F, N, 4, 4) from per-frame local TRS arrays (F, N, ...)."""
        local = _trs_matrices(t, r, s)
        for i, m in self.static_matrix.items():
            local[:, i] = m
        glob = np.empty_like(local)
        glob[:] = np.eye(4)
        for i in self.all_order:
            p = self.parent[i]
            glob[:, i] = local[:, i] if p < 0 else glob[:, p] @ local[:, i]
        return glob

    def primitives(self) -> list[_Primitive]:
        doc, g = self.doc, self.doc.gltf
        out = []
        meshes = g.meshes or []
        for ni in self.order:
            node = self.nodes[ni]
            if node.mesh is None:
                continue
            if not 0 <= node.mesh < len(meshes):
                raise InvalidInputError(f"{doc.path.name}: node {ni} references missing mesh {node.mesh}")
            mesh = meshes[node.mesh]
            for pi, prim in enumerate(mesh.primitives):
                label = f"{node.name or f'node{ni}'}/{mesh.name or f'mesh{node.mesh}'}/{pi}"
                extras = prim.extras if isinstance(prim.extras, dict) else {}
                if isinstance(extras.get("name"), str):  # vhma's writer keeps component names here
                    label = extras["name"]
                result = self._primitive(ni, node, mesh, prim, label)
                result.mesh, result.primitive = node.mesh, pi
                out.append(result)
        return out

    def _primitive(self, ni, node, mesh, prim, label) -> _Primitive:
        doc = self.doc
        where = f"{doc.path.name}: {label}"
        draco = (prim.extensions or {}).get("KHR_draco_mesh_compression")
        attrs = prim.attributes
        joints_w: list[tuple[np.ndarray, np.ndarray]] = []
        if draco is not None:
            positions, faces, attr_data = _decode_draco(doc, draco, where)
            declared = getattr(attrs, "POSITION", None)
            accessors = doc.gltf.accessors or []
            if declared is not None and 0 <= declared < len(accessors) and \
                    accessors[declared].count != positions.shape[0]:
                raise InvalidInputError(f"{where}: Draco stream decodes {positions.shape[0]} points; the "
                                        f"POSITION accessor declares {accessors[declared].count}")
            for k in range(8):
                jn, wn = f"JOINTS_{k}", f"WEIGHTS_{k}"
                if jn in attr_data and wn in attr_data:
                    joints_w.append((attr_data[jn].astype(np.int64), attr_data[wn].astype(np.float64)))
        else:
            if getattr(attrs, "POSITION", None) is None:
                raise InvalidInputError(f"{where}: primitive has no POSITION attribute")
            positions = doc.accessor(attrs.POSITION)
            if positions.shape[1] != 3:
                raise InvalidInputError(f"{where}: POSITION is not VEC3")
            n = positions.shape[0]
            mode = 4 if prim.mode is None else prim.mode
            if prim.indices is not None:
                idx = doc.accessor(prim.indices, as_float=False).reshape(-1).astype(np.int64)
            else:
                idx = np.arange(n, dtype=np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise InvalidInputError(f"{where}: indices outside 0..{n - 1}")
            faces = _triangles(mode, idx, where)
            for k in range(8):
                ja, wa = getattr(attrs, f"JOINTS_{k}", None), getattr(attrs, f"WEIGHTS_{k}", None)
                if ja is None or wa is None:
                    break
                joints_w.append((doc.accessor(ja, as_float=False).astype(np.int64), doc.accessor(wa)))
        n = positions.shape[0]
        targets = None
        if prim.targets:
            if draco is not None:
                raise UnsupportedFeatureError(f"{where}: Draco-compressed morph targets are not supported")
            tlist = []
            for ti, tgt in enumerate(prim.targets):
                pos = tgt.get("POSITION") if isinstance(tgt, dict) else getattr(tgt, "POSITION", None)
                tlist.append(np.zeros((n, 3)) if pos is None else doc.accessor(pos))
                if tlist[-1].shape != (n, 3):
                    raise InvalidInputError(
                        f"{where}: morph target {ti} POSITION does not match the primitive"
                    )
            targets = np.stack(tlist)
        n_targets = 0 if targets is None else targets.shape[0]
        node_w = getattr(node, "weights", None)  # pygltflib (1.16) drops node weights
        w = node_w if node_w is not None else mesh.weights
        default_weights = np.zeros(n_targets)
        if w is not None and n_targets:
            w = np.asarray(w, dtype=np.float64)
            if w.size != n_targets:
                raise InvalidInputError(f"{where}: {w.size} default weights for {n_targets} morph targets")
            default_weights = w
        result = _Primitive(ni, label, positions, targets, default_weights, faces)
        if node.skin is not None and joints_w:
            skins = doc.gltf.skins or []
            if not 0 <= node.skin < len(skins):
                raise InvalidInputError(f"{where}: node {ni} references missing skin {node.skin}")
            result.skin = node.skin
            result.joints = np.concatenate([j for j, _ in joints_w], axis=1)
            result.weights = np.concatenate([wt for _, wt in joints_w], axis=1)
            n_joints = len(skins[node.skin].joints)
            if result.joints.shape[0] != n or result.joints.max() >= n_joints or result.joints.min() < 0:
                raise InvalidInputError(f"{where}: JOINTS index past the skin's {n_joints} joints")
        return result


def _decode_draco(doc: GltfDocument, ext: dict, where: str):
    try:
        import DracoPy
    except ImportError:
        raise UnsupportedFeatureError(
            f"{where}: KHR_draco_mesh_compression needs DracoPy (pip install DracoPy)"
        ) from None
    data, start, length, _ = doc.buffer_view(ext["bufferView"])
    try:
        mesh = DracoPy.decode(data[start : start + length])
    except Exception as exc:
        raise InvalidInputError(f"{where}: Draco decoding failed: {exc}") from None
    by_id = {a["unique_id"]: np.asarray(a["data"]) for a in mesh.attributes}
    attr_data = {}
    for name, uid in (ext.get("attributes") or {}).items():
        if uid not in by_id:
            raise InvalidInputError(f"{where}: Draco attribute {name} (id {uid}) missing from the stream")
        attr_data[name] = by_id[uid]
    if "POSITION" not in attr_data:
        raise InvalidInputError(f"{where}: Draco stream has no POSITION")
    positions = attr_data["POSITION"].astype(np.float64).reshape(-1, 3)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3) if len(mesh.faces) else None
    return positions, faces, attr_data


# ---- animation ------------------------------------------------------------------------------------


def _pick_animation(doc: GltfDocument, animation):
    anims = doc.gltf.animations or []
    if animation is None:
        return (0, anims[0]) if anims else (None, None)
    if isinstance(animation, str) and not animation.lstrip("-").isdigit():
        for i, a in enumerate(anims):
            if a.name == animation:
                return i, a
        names = ", ".join(repr(a.name or f"#{i}") for i, a in enumerate(anims)) or "none"
        raise InvalidInputError(f"{doc.path.name} has no animation named {animation!r}; it has {names}")
    i = int(animation)
    if not 0 <= i < len(anims):
        raise InvalidInputError(f"{doc.path.name} has {len(anims)} animations; index {i} is out of range")
    return i, anims[i]


def _channels(doc: GltfDocument, anim):
    """``[(node, path, keys, values, interpolation)]`` of one animation, validated."""
    out = []
    for ci, ch in enumerate(anim.channels):
        node, path = ch.target.node, ch.target.path
        if node is None or path not in ("translation", "rotation", "scale", "weights"):
            continue  # KHR_animation_pointer and other targets do not move vertices here
        if not 0 <= ch.sampler < len(anim.samplers):
            raise InvalidInputError(f"{doc.path.name}: channel {ci} uses missing sampler {ch.sampler}")
        smp = anim.samplers[ch.sampler]
        interp = smp.interpolation or "LINEAR"
        if interp not in ("LINEAR", "STEP", "CUBICSPLINE"):
            raise InvalidInputError(f"{doc.path.name}: sampler {ch.sampler} has interpolation {interp!r}")
        keys = doc.accessor(smp.input).reshape(-1)
        values = doc.accessor(smp.output)
        if keys.size == 0 or np.any(np.diff(keys) < 0) or not np.all(np.isfinite(keys)):
            raise InvalidInputError(
                f"{doc.path.name}: sampler {ch.sampler} keyframe times are not increasing"
            )
        per_key = 3 if interp == "CUBICSPLINE" else 1
        if values.shape[0] % (keys.size * per_key) and path != "weights":
            raise InvalidInputError(
                f"{doc.path.name}: sampler {ch.sampler} has {values.shape[0]} outputs for {keys.size} keys"
            )
        if path == "weights":  # scalars: per key, one weight per morph target
            values = values.reshape(keys.size * per_key, -1)
        out.append((node, path, keys, values, interp))
    return out


# ---- the reader -----------------------------------------------------------------------------------


def read_gltf(
    path: str | PathLike,
    animation: str | int | None = None,
    fps: float | None = None,
    reference="rest",
    time_range: tuple[float, float] | None = None,
    **_options,
) -> Sequence:
    """Read a glTF 2.0 file, baking its animation to per-frame points.

    Parameters
    ----------
    path : str or path-like
        ``.glb`` or ``.gltf`` (external buffers beside it, or data URIs).
    animation : str or int, optional
        Animation name or index (default: the first; a file with none gives one frame).
    fps : float, optional
        Sampling rate in frames per second (default 30).
    reference : {"rest", "bind", "first"}, array_like (m, 3) or str
        Rest pose (see the module docstring; default "rest").
    time_range : (float, float), optional
        Sample only this time interval (seconds, within the animation).

    Returns
    -------
    Sequence
        Frames (F, m, 3), faces, ``components`` (one per primitive) and metadata ``animation``,
        ``duration``, ``component_names``, ``up_axis`` ("Y", glTF's convention).
    """

    try:
        with np.errstate(all="ignore"):  # NaN or overflow from a hostile file: refused below, not warned about
            return _read_gltf(Path(path), animation, fps, reference, time_range)
    except VhmaError:
        raise
    except (TypeError, KeyError, AttributeError, IndexError, ValueError, OverflowError) as exc:
        # a JSON document with fields missing or of the wrong type (pygltflib leaves them None), or
        # numbers beyond what an offset or a count can be
        raise InvalidInputError(
            f"{Path(path).name}: malformed glTF ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None


#: key times of different channels closer than this (seconds) are one frame
KEY_MERGE_SECONDS = 1e-4


def clip_key_times(channels, t0: float, t1: float) -> np.ndarray:
    """The union of the channels' key times within ``[t0, t1]``, both ends included, near-equal keys
    (float32 times of different channels) merged."""
    keys = [c[2] for c in channels] + [np.array([t0, t1])]
    union = np.unique(np.concatenate(keys).astype(np.float64))
    union = union[(union >= t0 - KEY_MERGE_SECONDS) & (union <= t1 + KEY_MERGE_SECONDS)]
    kept = [t0]
    for t in union:
        if t - kept[-1] > KEY_MERGE_SECONDS:
            kept.append(float(t))
    if t1 - kept[-1] > KEY_MERGE_SECONDS:
        kept.append(t1)
    else:
        kept[-1] = t1 if len(kept) > 1 else kept[-1]
    return np.asarray(kept)


def sample_times(channels, t0: float, t1: float, fps: float | None) -> tuple[np.ndarray, float, bool]:
    """``(times, fps, uniform)`` of the frames read from one clip.

    Without ``fps``: the clip's own key times (every channel's, merged), the last included. With
    ``fps``: a uniform grid from ``t0`` to ``t1`` whose rate is the nearest to ``fps`` that puts a frame
    on ``t1`` (so the clip's duration is kept). ``uniform`` tells whether the times are evenly spaced
    (then ``fps`` is exact; otherwise it is the mean rate and the times must be kept).
    """
    duration = t1 - t0
    if fps is not None:
        intervals = max(int(round(duration * fps)), 1) if duration > 0 else 0
        if intervals + 1 > _MAX_FRAMES:
            raise InvalidInputError(f"{intervals + 1} frames at {fps} frames per second is more than {_MAX_FRAMES}")
        if intervals == 0:
            return np.array([t0]), float(fps), True
        return t0 + duration * np.arange(intervals + 1) / intervals, intervals / duration, True
    times = clip_key_times(channels, t0, t1)
    if times.size > _MAX_FRAMES:
        raise InvalidInputError(f"the clip has {times.size} key times, more than {_MAX_FRAMES}")
    if times.size < 2:
        return times, 30.0, True
    steps = np.diff(times)
    rate = (times.size - 1) / duration
    uniform = bool(np.max(np.abs(steps - duration / (times.size - 1))) <= KEY_MERGE_SECONDS)
    if uniform:  # a key rate such as 24 or 30 frames per second, float32 noise rounded off
        nice = round(rate, 3)
        rate = nice if abs(nice - rate) <= 1e-6 * rate + 1e-9 or abs(nice - rate) < 2e-3 else rate
    return times, float(rate), uniform


def _read_gltf(path: Path, animation, fps, reference, time_range) -> Sequence:
    requested_fps = fps
    if fps is not None:
        fps = float(fps)
        if not np.isfinite(fps) or fps <= 0:
            raise InvalidInputError(f"fps must be positive, got {fps}")
    doc = GltfDocument(path)
    scene = _Scene(doc)
    prims = scene.primitives()
    if not prims:
        raise InvalidInputError(f"{path.name}: the scene draws no meshes")
    anim_index, anim = _pick_animation(doc, animation)
    channels = _channels(doc, anim) if anim is not None else []
    duration = max((float(c[2][-1]) for c in channels), default=0.0)
    t0, t1 = 0.0, duration
    if time_range is not None:
        t0, t1 = float(time_range[0]), float(time_range[1])
        if not (np.isfinite(t0) and np.isfinite(t1) and t1 >= t0):
            raise InvalidInputError(f"time_range must be (start, end) with end >= start, got {time_range}")
    times, rate, uniform = sample_times(channels, t0, t1, fps)
    n_frames = times.size
    total_points = sum(p.positions.shape[0] for p in prims)
    if n_frames * total_points * 3 > _MAX_VALUES:
        raise InvalidInputError(
            f"{path.name}: {n_frames} frames x {total_points} points is too large to bake at once; "
            "use time_range= or a lower fps"
        )
    fps = rate
    _normalise_skin_weights(prims, path.name)
    _warn_non_unit_rotations(scene, channels, path.name)

    frames = _evaluate(doc, scene, prims, channels, times)
    ref = _reference(doc, scene, prims, reference, frames)
    if not np.isfinite(frames).all() or (ref is not None and not np.isfinite(ref).all()):
        raise InvalidInputError(f"{path.name}: evaluates to non-finite coordinates (NaN or infinite values in "
                                "its buffers, weights or transforms)")
    faces, comps, offset = [], [0], 0
    for p in prims:
        if p.faces is not None:
            faces.append(p.faces + offset)
        offset += p.positions.shape[0]
        comps.append(offset)
    seq = Sequence(
        frames=frames,
        reference=ref,
        faces=np.concatenate(faces) if faces else None,
        components=np.asarray(comps) if len(prims) > 1 else None,
        fps=fps,
    )
    seq.metadata.update(
        {
            "source": path.name,
            "animation": "" if anim is None else (anim.name or f"#{anim_index}"),
            "animation_index": "" if anim_index is None else str(anim_index),
            "duration": repr(duration),
            "start_time": repr(t0),
            "component_names": json.dumps([p.name for p in prims]),
            "up_axis": "Y",
            "sampling": "keys" if requested_fps is None else "fps",
        }
    )
    if not on_grid(times, rate):
        seq.metadata["frame_times"] = json.dumps([round(float(t), 7) for t in times])
    return seq


def on_grid(times: np.ndarray, fps: float) -> bool:
    """Whether frame times are ``times[0] + i / fps`` but for float32 rounding of the key times (what
    a decoder assumes without recorded times). Evenly spaced keys (:func:`sample_times`) may still be
    off that grid by more than float32 rounding (times an exporter accumulated or rounded): a pose that
    moves fast differs over that time by more than a tight bound, so such times are recorded."""
    times = np.asarray(times, dtype=np.float64)
    if times.size < 2:
        return True
    grid = times[0] + np.arange(times.size) / fps
    tolerance = 2 * float(np.finfo(np.float32).eps) * float(np.max(np.abs(times))) + 1e-9
    return bool(np.max(np.abs(times - grid)) <= tolerance)


#: a stored rotation whose length is this far from 1 is counted in the non-unit warning (float32
#: rounding of a unit quaternion is far below it)
ROTATION_UNIT_TOLERANCE = 1e-5


def _warn_non_unit_rotations(scene, channels, name: str) -> int:
    """Warn naming how many stored rotations (node defaults, LINEAR and STEP keys of the clip) are off
    unit length by more than :data:`ROTATION_UNIT_TOLERANCE`: they are used as stored, as three.js
    uses them (CUBICSPLINE results are normalised, as three.js's glTF loader does). Returns the count."""
    lengths = [np.linalg.norm(scene.default_trs[1], axis=1)]
    lengths += [np.linalg.norm(values[:, :4], axis=1) for _, path_, _, values, interp in channels
                if path_ == "rotation" and interp != "CUBICSPLINE"]
    off = np.abs(np.concatenate(lengths) - 1.0)
    count = int(np.count_nonzero(off > ROTATION_UNIT_TOLERANCE))
    if count:
        warnings.warn(f"{name}: {count} stored rotations are not unit quaternions (length off 1 by up to "
                      f"{float(off.max()):.3g}); used as stored, as three.js does", stacklevel=4)
    return count


#: a vertex whose skin weights sum this far from 1 is counted in the normalisation warning
WEIGHT_SUM_TOLERANCE = 1e-2


def _normalise_skin_weights(prims, name: str) -> int:
    """Divide each skinned vertex's weights by their sum, as three.js does on load (a vertex with no
    weight is bound to its first joint slot); warn naming the count of vertices whose weights summed
    more than :data:`WEIGHT_SUM_TOLERANCE` away from 1 (integer storage explains less). Returns it."""
    changed, worst = 0, 0.0
    for p in prims:
        if p.weights is None:
            continue
        total = np.abs(p.weights).sum(axis=1)
        off = np.abs(total - 1.0)
        bad = off > WEIGHT_SUM_TOLERANCE
        changed += int(np.count_nonzero(bad))
        worst = max(worst, float(off.max(initial=0.0)))
        zero = total == 0
        weights = p.weights / np.where(zero, 1.0, total)[:, None]
        weights[zero] = 0.0
        weights[zero, 0] = 1.0
        p.weights = weights
    if changed:
        warnings.warn(f"{name}: the skin weights of {changed} vertices do not sum to 1 (off by up to "
                      f"{worst:.3g}); normalised as viewers (three.js) do", stacklevel=4)
    return changed


def _animated_state(doc, scene: _Scene, prims, channels, times):
    n_nodes = len(scene.nodes)
    t, r, s = (np.broadcast_to(a, (times.size,) + a.shape).copy() for a in scene.default_trs)
    weights: dict[int, np.ndarray] = {}
    for node, path_, keys, values, interp in channels:
        if not 0 <= node < n_nodes:
            raise InvalidInputError(f"{doc.path.name}: animation targets missing node {node}")
        sampled = sample_channel(times, keys, values, interp, rotation=path_ == "rotation")
        if path_ == "translation":
            t[:, node] = sampled[:, :3]
        elif path_ == "rotation":
            r[:, node] = sampled[:, :4]
        elif path_ == "scale":
            s[:, node] = sampled[:, :3]
        else:
            weights[node] = sampled
    return t, r, s, weights


def _evaluate(doc, scene: _Scene, prims, channels, times) -> np.ndarray:
    t, r, s, anim_weights = _animated_state(doc, scene, prims, channels, times)
    glob = scene.globals(t, r, s)
    total = sum(p.positions.shape[0] for p in prims)
    frames = np.empty((times.size, total, 3))
    offset = 0
    for p in prims:
        n = p.positions.shape[0]
        frames[:, offset : offset + n] = _pose(doc, p, glob, anim_weights.get(p.node), times.size)
        offset += n
    return frames


def _morphed(p: _Primitive, weights: np.ndarray | None, n_frames: int) -> np.ndarray:
    """(F, n, 3) positions after morph targets (mesh space)."""
    if p.targets is None:
        return np.broadcast_to(p.positions, (n_frames,) + p.positions.shape)
    if weights is None:
        w = np.broadcast_to(p.default_weights, (n_frames, p.default_weights.size))
    else:
        if weights.shape[1] != p.targets.shape[0]:
            raise InvalidInputError(
                f"{p.name}: animated weights have {weights.shape[1]} values for "
                f"{p.targets.shape[0]} morph targets"
            )
        w = weights
    return p.positions[None] + np.einsum("ft,tnc->fnc", w, p.targets)


def _joint_matrices(doc, p: _Primitive, glob: np.ndarray) -> np.ndarray:
    skin = doc.gltf.skins[p.skin]
    joints = np.asarray(skin.joints, dtype=np.int64)
    if joints.size == 0 or joints.min() < 0 or joints.max() >= glob.shape[1]:
        raise InvalidInputError(f"{doc.path.name}: skin {p.skin} references missing nodes")
    if skin.inverseBindMatrices is not None:
        ibm = doc.accessor(skin.inverseBindMatrices)
        if ibm.shape != (joints.size, 16):
            raise InvalidInputError(
                f"{doc.path.name}: skin {p.skin} inverseBindMatrices do not match its joints"
            )
        ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    else:
        ibm = np.broadcast_to(np.eye(4), (joints.size, 4, 4))
    return glob[:, joints] @ ibm  # (F, J, 4, 4)


def _pose(doc, p: _Primitive, glob: np.ndarray, weights, n_frames: int) -> np.ndarray:
    pos = _morphed(p, weights, n_frames)
    if p.skin is None:
        m = glob[:, p.node]
        return np.einsum("fij,fnj->fni", m[:, :3, :3], pos) + m[:, None, :3, 3]
    jm = _joint_matrices(doc, p, glob)
    w = p.weights
    n = p.positions.shape[0]
    if p.targets is None:
        # v'_f = sum_j W_nj (J_fj @ [v 1]) for all frames as one product (n, 4J) @ (4J, 3F)
        n_joints = jm.shape[1]
        dense = np.zeros((n, n_joints))
        np.add.at(dense, (np.repeat(np.arange(n), p.joints.shape[1]), p.joints.reshape(-1)), w.reshape(-1))
        homogeneous = np.column_stack([p.positions, np.ones(n)])
        lifted = (dense[:, :, None] * homogeneous[:, None, :]).reshape(n, n_joints * 4)
        stacked = jm[:, :, :3, :].transpose(1, 3, 0, 2).reshape(n_joints * 4, n_frames * 3)
        return (lifted @ stacked).reshape(n, n_frames, 3).transpose(1, 0, 2)
    out = np.empty((n_frames,) + p.positions.shape)
    for f in range(n_frames):
        blended = np.einsum("nk,nkij->nij", w, jm[f][p.joints][..., :3, :])  # (n, 3, 4)
        out[f] = np.einsum("nij,nj->ni", blended[:, :, :3], pos[f]) + blended[:, :, 3]
    return out


def _reference(doc, scene: _Scene, prims, reference, frames) -> np.ndarray | None:
    if isinstance(reference, str) and reference in ("bind", "rest", "first"):
        if reference == "first":
            return None
        t, r, s = (a[None] for a in scene.default_trs)
        glob = scene.globals(t, r, s)
        parts = []
        for p in prims:
            if reference == "bind" and p.skin is not None:
                parts.append(_morphed(p, None, 1)[0])
            else:
                parts.append(_pose(doc, p, glob, None, 1)[0])
        return np.concatenate(parts)
    if isinstance(reference, str | PathLike):

        return load_sequence(reference).reference
    return np.asarray(reference, dtype=np.float64)


def _write_gltf(seq: Sequence, path, **options) -> None:

    write_gltf(seq, path, **options)

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("gltf", (".glb", ".gltf"), read_gltf, _write_gltf,
     "glTF 2.0: read skins (LBS), morphs, node animation at fps=; write morph-target animation (max_error=)"),
)

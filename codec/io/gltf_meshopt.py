"""glTF buffer views compressed with ``EXT_meshopt_compression`` / ``KHR_meshopt_compression``.

What ``gltfpack -c`` writes: each compressed bufferView carries the extension object ``{buffer,
byteOffset, byteLength, byteStride, count, mode, filter}`` pointing into a buffer of compressed bytes;
the view's own buffer is a fallback that may hold no data. The bytes are decoded with meshoptimizer's
own decoder through the ``meshopt`` binding (``pip install "vhma[gltf]"``), filters (octahedral,
quaternion, exponential, colour) included, and handed to the accessor reader as a plain view.
"""

from __future__ import annotations

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError

__all__ = ["decode_view", "MODES", "FILTERS"]

MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL", "COLOR")
#: decoded views larger than this are refused (a hostile count would otherwise size the allocation)
MAX_DECODED_BYTES = 1 << 31
#: a decoded view may be at most this many times its compressed bytes (plus a block): meshoptimizer's
#: codecs spend at least a few header bits per 16-byte group, so real data stays far below it
MAX_EXPANSION = 1024


def _meshopt():
    try:
        import meshopt
    except ImportError:
        raise UnsupportedFeatureError(
            'EXT_meshopt_compression input needs meshoptimizer\'s decoder: pip install meshopt '
            '(or pip install "vhma[gltf]")'
        ) from None
    return meshopt


def decode_view(doc, index: int, ext: dict) -> bytes:
    """The decoded bytes of bufferView ``index`` (``count * byteStride`` bytes).

    Parameters
    ----------
    doc : GltfDocument
        The document (its buffers are read through it).
    index : int
        The bufferView's index, for messages.
    ext : dict
        The view's ``EXT_meshopt_compression`` or ``KHR_meshopt_compression`` object.
    """
    where = f"{doc.path.name}: bufferView {index}"
    if not isinstance(ext, dict):
        raise InvalidInputError(f"{where}: meshopt extension is not an object")
    try:
        buffer, offset = int(ext["buffer"]), int(ext.get("byteOffset", 0))
        length, stride, count = int(ext["byteLength"]), int(ext["byteStride"]), int(ext["count"])
    except (KeyError, TypeError, ValueError):
        raise InvalidInputError(f"{where}: meshopt extension lacks buffer, byteLength, byteStride or count") from None
    mode, filt = ext.get("mode", "ATTRIBUTES"), ext.get("filter", "NONE")
    if mode not in MODES or filt not in FILTERS:
        raise InvalidInputError(f"{where}: meshopt mode {mode!r} / filter {filt!r} is not one of {MODES} / {FILTERS}")
    too_big = count * stride > min(MAX_DECODED_BYTES, MAX_EXPANSION * length + 65536)
    if min(offset, length, stride, count) < 0 or stride == 0 or too_big:
        raise InvalidInputError(f"{where}: meshopt sizes out of range (count {count}, byteStride {stride})")
    if mode == "ATTRIBUTES" and (stride % 4 or stride > 256):
        raise InvalidInputError(f"{where}: meshopt ATTRIBUTES byteStride {stride} is not a multiple of 4 up to 256")
    if mode != "ATTRIBUTES" and stride not in (2, 4):
        raise InvalidInputError(f"{where}: meshopt {mode} byteStride must be 2 or 4, got {stride}")
    data = doc.buffer(buffer)
    if offset + length > len(data):
        raise InvalidInputError(f"{where}: meshopt data runs past buffer {buffer}")
    meshopt = _meshopt()
    try:
        out = meshopt.decode_gltf_buffer(bytes(data[offset : offset + length]), count, stride, mode,
                                         None if filt == "NONE" else filt)
    except Exception as exc:  # the decoder reports malformed streams as exceptions of its own
        raise InvalidInputError(f"{where}: meshopt decoding failed: {exc}") from None
    arr = np.asarray(out)
    if mode != "ATTRIBUTES":
        arr = arr.astype("<u2" if stride == 2 else "<u4", copy=False)
    raw = arr.tobytes()
    if len(raw) != count * stride:
        raise InvalidInputError(f"{where}: meshopt decoded {len(raw)} bytes, expected {count * stride}")
    return raw

"""vhma: animation compression for deforming 3D shapes on harmonic cage bases.

The public contract (see the README and ``format_spec/``)::

    cage  = vhma.Cage(vertices, faces) / vhma.Cage.load(path) / vhma.make_cage(shape, max_faces=N)
    basis = vhma.HarmonicBasis(cage)      # values / gradients / hessians / affine_coefficients
    seq   = vhma.load_sequence(path);  vhma.save_sequence(seq, path)
    vhma.encode(seq, path, max_error=..., cage=None) -> report
    f     = vhma.open(path)               # .info() .frame(i) .frames() .coefficients() .cage .reference
    vhma.transfer(source_path, target, landmarks, out_path, target_cage=None)

Sub-packages, by concern: ``vhma.format`` (the bitstream, one module per spec section),
``vhma.basis`` (basis evaluation and projection), ``vhma.cage`` (the cage type, generation, checks),
``vhma.encode`` (search, quantization, stream coding), ``vhma.decode`` (the decoder),
``vhma.retarget`` (landmarks and transfer), ``vhma.io`` (sequence formats). Every public name is
imported on first use, so ``import vhma`` loads no numerical library.
"""

from __future__ import annotations

import importlib

from vhma.errors import (
    CorruptDataError,
    DegenerateCageError,
    InvalidInputError,
    OutsideCageError,
    TruncatedError,
    UnsupportedFeatureError,
    UnsupportedVersionError,
    UsageError,
    VhmaError,
)

__version__ = "0.1.0"

#: public name -> module that defines it, imported on first use
_LAZY = {
    "backend": "vhma.basis.backend",
    "HarmonicBasis": "vhma.basis.harmonic",
    "Cage": "vhma.cage.cage",
    "make_cage": "vhma.cage.generate",
    "Sequence": "vhma.sequence",
    "load_sequence": "vhma.io.registry",
    "save_sequence": "vhma.io.registry",
    "encode": "vhma.encoder.pipeline",
    "EncodeReport": "vhma.encoder.pipeline",
    "open": "vhma.decode",
    "VhmaFile": "vhma.decode",
    "transfer": "vhma.retarget.transfer",
    "Landmarks": "vhma.retarget.landmarks",
    "load_landmarks": "vhma.retarget.landmarks",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vhma' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "VhmaError",
    "InvalidInputError",
    "CorruptDataError",
    "TruncatedError",
    "UnsupportedVersionError",
    "UnsupportedFeatureError",
    "UsageError",
    "OutsideCageError",
    "DegenerateCageError",
    "__version__",
    *_LAZY,
]

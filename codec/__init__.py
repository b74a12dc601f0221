"""vhma: animation compression for deforming 3D shapes on harmonic cage bases.

The public contract (see the README and ``format_spec/``)::

    cage  = vhma.Cage(vertices, faces) / vhma.Cage.load(path) / vhma.make_cage(shape, max_faces=N)
    basis = vhma.HarmonicBasis(cage)      # values / gradients / hessians / affine_coefficients
    seq   = vhma.load_sequence(path);  vhma.save_sequence(seq, path)
    vhma.encode(seq, path, max_error=..., cage=None) -> report
    f     = vhma.open(path)               # .info() .frame(i) .frames() .coefficients() .cage .reference
    vhma.transfer(source_path, target, landmarks, out_path, target_cage=None)
"""

from __future__ import annotations

import importlib

from .backend import backend
from .basis import HarmonicBasis
from .cage import Cage
from .errors import (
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

# Names provided by heavier modules, imported on first use so `import vhma` stays fast.
_LAZY = {
    "make_cage": ".cagegen",
    "Sequence": ".sequence",
    "load_sequence": ".sequence",
    "save_sequence": ".sequence",
    "encode": ".encoder",
    "EncodeReport": ".encoder",
    "open": ".decoder",
    "VhmaFile": ".decoder",
    "transfer": ".transfer",
    "Landmarks": ".landmarks",
    "load_landmarks": ".landmarks",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vhma' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "Cage",
    "HarmonicBasis",
    "backend",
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

"""``.vhma`` files as a sequence format: ``load_sequence("x.vhma")`` decodes every frame (with the
file's connectivity, components and fps), ``save_sequence(seq, "x.vhma", max_error=...)`` encodes.

Readers that need only some frames should use :func:`vhma.open` and ``frame(i)`` instead.
"""

from __future__ import annotations

from os import PathLike

from vhma.decode import open as open_vhma
from vhma.sequence import Sequence

__all__ = ["read_vhma", "write_vhma"]


def read_vhma(path: str | PathLike, reference=None, frames: tuple[int, int] | None = None,
              **_options) -> Sequence:
    """Decode a ``.vhma`` file (``frames=(start, stop)`` for a range; ``reference=`` for files written
    with an external reference)."""

    f = open_vhma(path, reference=reference)
    start, stop = frames if frames is not None else (0, None)
    seq = f.to_sequence(start, stop)
    seq.metadata.setdefault("source", str(path))
    return seq


def write_vhma(seq: Sequence, path: str | PathLike, **options) -> None:
    """Encode ``seq`` to ``path`` with :func:`vhma.encode` (options such as ``max_error=``, ``cage=``)."""
    # imported here: the registry loads this module to list formats, and a decode must not load
    # the encoder (scipy and the search) to write a .npz
    from vhma.encoder.pipeline import encode

    encode(seq, path, **options)

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("vhma", (".vhma",), read_vhma, write_vhma, "vhma compressed animation (decode / encode)"),
)

"""The sequence-format registry: which module reads and writes which file names.

Built-in formats are declared by the modules named in :data:`BUILTIN_MODULES`, each with a
``FORMATS`` tuple of ``(name, extensions, reader, writer, description)``; they are imported on the
first look-up, so reading an ``.npz`` never costs a glTF or USD import at start-up. Other code may add
formats with :func:`register_format`. :func:`load_sequence` and :func:`save_sequence` pick a format
by extension (or by an explicit ``format``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from vhma.errors import InvalidInputError, UnsupportedFeatureError
from vhma.sequence import Sequence

__all__ = ["load_sequence", "save_sequence", "register_format", "formats", "BUILTIN_MODULES"]

Reader = Callable[..., Sequence]
Writer = Callable[..., None]

#: modules whose ``FORMATS`` are registered on first use, in this order
BUILTIN_MODULES = (
    "vhma.io.gltf",
    "vhma.io.npz",
    "vhma.io.obj",
    "vhma.io.pointcache",
    "vhma.io.usd",
    "vhma.io.vhma_format",
    "vhma.io.volume",
)


@dataclass(frozen=True)
class Format:
    """One registered format."""

    name: str
    extensions: tuple[str, ...]
    reader: Reader | None
    writer: Writer | None
    description: str


_FORMATS: dict[str, Format] = {}
_builtins_loaded = False


def register_format(
    name: str,
    extensions: tuple[str, ...],
    reader: Reader | None = None,
    writer: Writer | None = None,
    description: str = "",
) -> None:
    """Register a sequence format: ``reader(path, **options) -> Sequence``, ``writer(seq, path, **options)``.

    Extensions are matched case-insensitively against the end of the file name (``".tar.xz"`` works);
    ``"/"`` stands for a folder.
    """
    _FORMATS[name] = Format(name, tuple(e.lower() for e in extensions), reader, writer, description)


def _ensure_registered() -> None:
    global _builtins_loaded
    if _builtins_loaded:
        return
    _builtins_loaded = True
    for module in BUILTIN_MODULES:
        for entry in importlib.import_module(module).FORMATS:
            if entry[0] not in _FORMATS:  # a user's registration of the same name wins
                register_format(*entry)


def formats() -> dict[str, Format]:
    """Registered formats by name."""
    _ensure_registered()
    return dict(_FORMATS)

def _pick(path: Path, fmt: str | None, want: str) -> Format:
    _ensure_registered()
    if fmt is not None:
        f = _FORMATS.get(fmt.lower())
        if f is None:
            raise InvalidInputError(f"unknown format '{fmt}'; supported: {', '.join(sorted(_FORMATS))}")
        return f
    name = path.name.lower()
    candidates = []
    for f in _FORMATS.values():
        if getattr(f, want) is None:
            continue
        for ext in f.extensions:
            if ext == "/" and (path.is_dir() or (want == "writer" and str(path).endswith(("/", "\\")))):
                candidates.append((1, f))
            elif ext != "/" and name.endswith(ext):
                candidates.append((len(ext), f))
    if candidates:
        return max(candidates, key=lambda c: c[0])[1]
    if want == "reader" and any(ch in str(path) for ch in "*?["):
        glob_fmt = _FORMATS.get("obj-sequence")
        if glob_fmt is not None:
            return glob_fmt
    supported = sorted({e for f in _FORMATS.values() if getattr(f, want) for e in f.extensions})
    verb = "read" if want == "reader" else "write"
    raise UnsupportedFeatureError(
        f"cannot {verb} '{path.name}': unknown format; supported: {', '.join(supported)} (or --format NAME)"
    )


def load_sequence(path: str | PathLike, format: str | None = None, **options) -> Sequence:
    """Read an animation from ``path`` (format by extension unless ``format`` names one).

    Parameters
    ----------
    path : str or path-like
        A file, a folder or a glob pattern.
    format : str, optional
        A registered format name (see :func:`formats`) that overrides the extension.
    **options
        Passed to the format's reader (``reference=``, ``fps=``, ``animation=`` ...).
    """
    path = Path(path)
    f = _pick(path, format, "reader")
    if not any(ch in str(path) for ch in "*?[") and not path.exists():
        raise InvalidInputError(f"input not found: {path}")
    return f.reader(path, **options)


def save_sequence(seq: Sequence, path: str | PathLike, format: str | None = None, **options) -> None:
    """Write ``seq`` to ``path``, format chosen by extension unless ``format`` names one (atomic).

    A path ending in ``/`` (or an existing folder) selects the folder writer (OBJ frames).
    """
    text = str(path)
    wants_folder = text.endswith(("/", "\\"))
    path = Path(path)
    if wants_folder and format is None and not path.is_dir():
        format = "obj-sequence"
    f = _pick(path, format, "writer")
    f.writer(seq, path, **options)

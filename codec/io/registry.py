"""The sequence-format registry: which module reads and writes which file names.

Built-in formats are declared by the modules named in :data:`BUILTIN_MODULES`, each with a
``FORMATS`` tuple of ``(name, extensions, reader, writer, description)``, optionally followed by a
frames writer (frames written group by group, see :func:`save_frames`); they are imported on the
first look-up, so reading an ``.npz`` never costs a glTF or USD import at start-up. Other code may add
formats with :func:`register_format`. :func:`load_sequence` and :func:`save_sequence` pick a format
by extension (or by an explicit ``format``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError
from vhma.sequence import Sequence

__all__ = ["load_sequence", "save_sequence", "save_frames", "register_format", "formats", "BUILTIN_MODULES"]

Reader = Callable[..., Sequence]
Writer = Callable[..., None]
#: ``frames_writer(template, blocks, n_frames, path, **options)``: see :func:`save_frames`
FramesWriter = Callable[..., None]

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
    frames_writer: FramesWriter | None = None


_FORMATS: dict[str, Format] = {}
_builtins_loaded = False


def register_format(
    name: str,
    extensions: tuple[str, ...],
    reader: Reader | None = None,
    writer: Writer | None = None,
    description: str = "",
    frames_writer: FramesWriter | None = None,
) -> None:
    """Register a sequence format: ``reader(path, **options) -> Sequence``, ``writer(seq, path, **options)``.

    Extensions are matched case-insensitively against the end of the file name (``".tar.xz"`` works);
    ``"/"`` stands for a folder. ``frames_writer(template, blocks, n_frames, path, **options)``, where
    given, writes frames as they come (:func:`save_frames`).
    """
    _FORMATS[name] = Format(name, tuple(e.lower() for e in extensions), reader, writer, description,
                            frames_writer)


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
    path, f = _writer_for(path, format)
    f.writer(seq, path, **options)


def _writer_for(path: str | PathLike, format: str | None) -> tuple[Path, Format]:
    """The output path and its format: by ``format``, else by extension; a path ending in ``/``
    names the folder writer (OBJ frames) unless it is an existing folder."""
    wants_folder = str(path).endswith(("/", "\\"))
    path = Path(path)
    if wants_folder and format is None and not path.is_dir():
        format = "obj-sequence"
    return path, _pick(path, format, "writer")


def save_frames(
    template: Sequence,
    blocks: Iterable[np.ndarray],
    n_frames: int,
    path: str | PathLike,
    format: str | None = None,
    **options,
) -> None:
    """Write ``n_frames`` frames arriving in blocks to ``path``, holding one block at a time (atomic).

    Formats with a frames writer (PC2, MDD, ``.npz``) write each block as it comes and drop it; the
    others gather the blocks and write the whole sequence (:func:`save_sequence`).

    Parameters
    ----------
    template : Sequence
        Everything but the frames: reference, connectivity, ``fps`` and ``metadata`` (its own frames
        are ignored; :meth:`vhma.decode.VhmaFile.template`).
    blocks : iterable of ndarray (n, m, 3)
        The frames in order; their counts sum to ``n_frames``.
    n_frames : int
        How many frames the blocks hold (headers state it before the first block).
    path : str or path-like
        Output file (folder for OBJ frames).
    format : str, optional
        A registered format name that overrides the extension.
    **options
        Passed to the format's writer.

    Raises
    ------
    InvalidInputError
        The blocks hold another number of frames or points than declared (nothing is written).
    """
    path, f = _writer_for(path, format)
    checked = _checked_blocks(blocks, n_frames, template.n_points)
    if f.frames_writer is not None:
        f.frames_writer(template, checked, n_frames, path, **options)
        return
    frames = np.concatenate(list(checked), axis=0)
    f.writer(template.replace(frames=frames), path, **options)


def _checked_blocks(blocks: Iterable[np.ndarray], n_frames: int, n_points: int) -> Iterator[np.ndarray]:
    """The blocks as float64 (n, m, 3), refusing a count other than declared (before the file is renamed)."""
    seen = 0
    for block in blocks:
        block = np.asarray(block, dtype=np.float64)
        if block.ndim != 3 or block.shape[1:] != (n_points, 3):
            raise InvalidInputError(f"a block of frames has shape {block.shape}; expected (n, {n_points}, 3)")
        seen += block.shape[0]
        if seen > n_frames:
            raise InvalidInputError(f"more than the {n_frames} frames declared")
        yield block
        del block  # not held while the next block is produced
    if seen != n_frames:
        raise InvalidInputError(f"{seen} frames given; {n_frames} declared")

"""Argument and output-path checks every sub-command runs before doing any work.

Values (``--max-error``, ``--fps``, ``--group`` ...) are checked by argparse ``type=`` functions, so a
bad value is a usage error (exit 2) reported before anything is read. Output paths are checked by
:func:`check_output` once the input is known and before the work starts:

* the extension (or ``--format``) must name a format the command writes;
* the folder the output goes in must exist;
* the output must not be one of the inputs (paths compared after resolving links, and by device and
  inode, so a hard link to the input is caught too);
* an existing output must be a regular file (or, for folder formats, a folder): symbolic links,
  FIFOs, device nodes and the like are refused rather than replaced by a regular file;
* an existing regular file is replaced (atomically) unless ``-n/--no-overwrite`` is given;
  ``-y/--overwrite`` states the default explicitly, as ffmpeg's flags do. vhma never prompts: it is
  run from scripts and pipelines, and earlier versions replaced existing outputs.

Every refusal is a :class:`vhma.errors.UsageError` (exit 2) with one line of text.
"""

from __future__ import annotations

import argparse
import math
import os
import stat
from collections.abc import Iterable
from pathlib import Path

from vhma.errors import InvalidInputError, UsageError
from vhma.sizes import parse_memory

__all__ = [
    "add_overwrite_flags",
    "check_output",
    "int_in",
    "parse_limit_options",
    "LIMIT_NAMES",
    "max_error_type",
    "memory_size",
    "percent_or_positive",
    "positive_float",
    "positive_int",
    "writable_format",
]


# ---- argparse value types ------------------------------------------------------------------------


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def int_in(lo: int, hi: int):
    """argparse type factory: an integer within ``lo..hi``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number within {lo}..{hi}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected a whole number within {lo}..{hi}, got {text!r}")
        return value

    parse.__name__ = f"integer {lo}..{hi}"
    return parse


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def percent_or_positive(text: str) -> str:
    """argparse type: an absolute distance (``0.001``) or a percentage (``0.02%``), both > 0.

    Returns the text stripped (the library parses it again, knowing the diagonal).
    """
    stripped = text.strip()
    number = stripped[:-1].strip() if stripped.endswith("%") else stripped
    try:
        value = float(number)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a distance (0.001) or a percentage of the bounding-box diagonal (0.02%), got {text!r}"
        ) from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return stripped


#: ``--max-error``'s type (the same rules as :func:`percent_or_positive`)
max_error_type = percent_or_positive


def memory_size(text: str) -> int:
    """argparse type: a memory size in bytes (``2G``, ``512M``, ``1048576``)."""
    try:
        return parse_memory(text)
    except InvalidInputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# ---- output paths --------------------------------------------------------------------------------


def add_overwrite_flags(parser: argparse.ArgumentParser) -> None:
    """``-y/--overwrite`` and ``-n/--no-overwrite`` (exclusive), as ffmpeg spells them (a short form
    the command already uses for something else is left out)."""
    taken = parser._option_string_actions
    group = parser.add_mutually_exclusive_group()
    group.add_argument(*[o for o in ("-y", "--overwrite") if o not in taken], dest="overwrite",
                       action="store_true", default=None,
                       help="replace an existing output file (the default, stated explicitly)")
    group.add_argument(*[o for o in ("-n", "--no-overwrite") if o not in taken], dest="overwrite",
                       action="store_false", help="refuse to replace an existing output file")


def writable_format(path: str, fmt: str | None = None, allowed: Iterable[str] | None = None) -> str:
    """The registered format name that writes ``path`` (by ``fmt`` or the extension), or UsageError.

    ``allowed`` limits the choice (``encode`` writes ``vhma`` only).
    """
    from vhma.io.registry import formats

    registry = formats()
    allowed = None if allowed is None else set(allowed)
    writers = {n: f for n, f in registry.items() if f.writer is not None and (allowed is None or n in allowed)}
    name = Path(path).name.lower()
    if fmt is not None:
        if fmt.lower() not in writers:
            raise UsageError(f"--format {fmt!r} cannot be written here; choose one of {', '.join(sorted(writers))}")
        return fmt.lower()
    folder = str(path).endswith(("/", "\\")) or Path(path).is_dir()
    best, best_len = None, 0
    for n, f in writers.items():
        for ext in f.extensions:
            if ext == "/" and folder and best_len < 1:
                best, best_len = n, 1
            elif ext != "/" and name.endswith(ext) and len(ext) > best_len:
                best, best_len = n, len(ext)
    if best is None:
        exts = sorted({e for f in writers.values() for e in f.extensions if e != "/"})
        folder_note = ", or a folder/ (OBJ frames)" if any("/" in f.extensions for f in writers.values()) else ""
        raise UsageError(f"cannot write '{Path(path).name}': the output must end in {', '.join(exts)}{folder_note}")
    return best


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.resolve() == b.resolve():
            return True
    except (OSError, RuntimeError):
        pass
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_output(
    output: str,
    inputs: Iterable[str | None] = (),
    overwrite: bool | None = None,
    folder: bool = False,
    option: str = "-o",
) -> Path:
    """Refuse an output path that cannot or must not be written (see the module docstring).

    Parameters
    ----------
    output : str
        The output path as given.
    inputs : iterable of str
        Paths the command reads (``None`` entries are skipped); the output may be none of them.
    overwrite : bool or None
        ``False`` (``-n``): refuse an existing output; ``True``/``None``: replace it.
    folder : bool
        The output is a folder (OBJ frames): an existing folder is written into.
    option : str
        The option's name, for messages.

    Returns
    -------
    Path
    """
    if not output or not output.strip():
        raise UsageError(f"{option} needs a file name")
    path = Path(output)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"{option} {output}: folder {parent} does not exist")
    for source in inputs:
        if source is None or any(ch in str(source) for ch in "*?["):
            continue
        src = Path(source)
        if src.exists() and path.exists() and _same_file(path, src):
            raise UsageError(f"{option} {output} is the input {source}; refusing to overwrite the input")
        if src.is_dir() and path.resolve().is_relative_to(src.resolve()):
            raise UsageError(f"{option} {output} lies inside the input folder {source}")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return path
    except OSError as exc:
        raise UsageError(f"{option} {output}: {exc.strerror}") from None
    mode = st.st_mode
    if stat.S_ISLNK(mode):
        raise UsageError(f"{option} {output} is a symbolic link; give the path of the file itself")
    if folder and stat.S_ISDIR(mode):
        return path
    if not stat.S_ISREG(mode):
        kind = ("a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                else "a device node" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise UsageError(f"{option} {output} is {kind}; vhma writes regular files only")
    if st.st_nlink > 1:
        raise UsageError(f"{option} {output} has other hard links; replacing it would split them")
    if overwrite is False:
        raise UsageError(f"{option} {output} exists (-n/--no-overwrite given)")
    return path


#: the ``NAME=N`` names of :func:`parse_limit_options` (the CLI's ``--limit``)
LIMIT_NAMES = ("max-points", "max-frames", "max-basis-terms", "max-memory")


def parse_limit_options(items: list[str] | None) -> dict:
    """``{"max_points": N, ...}`` from ``NAME=N`` strings (the CLI's ``--limit``; ``0``: no limit).

    Raises
    ------
    UsageError
        An unknown name or a value that is not a non-negative integer.
    """
    out: dict[str, int | None] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip().lower()
        if not sep or name not in LIMIT_NAMES:
            raise UsageError(f"--limit {item!r}: expected NAME=N with NAME one of {', '.join(LIMIT_NAMES)}")
        try:
            number = int(value.strip(), 0)
        except ValueError:
            raise UsageError(f"--limit {item!r}: {value!r} is not an integer") from None
        if number < 0:
            raise UsageError(f"--limit {item!r}: a limit cannot be negative")
        out[name.replace("-", "_")] = number or None
    return out

"""Atomic file writes: a temporary file in the destination folder, renamed into place on success.

The final path never holds a partial file: it is either the previous file or the complete new one.
A process killed outright (SIGKILL, power loss) can leave its temporary behind; temporaries are named
``.NAME.XXXXXXXX.tmp`` (a hidden file beside ``NAME``), nothing ever reads them, and the next
``atomic_write`` of the same ``NAME`` deletes those older than :data:`STALE_SECONDS` (a write in
progress elsewhere is younger than that: the encoder writes its file in one go at the end).
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
import time
from collections.abc import Iterator
from os import PathLike
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "stale_temporaries", "STALE_SECONDS"]

#: a leftover temporary older than this (seconds, by modification time) is removed by the next write
STALE_SECONDS = 15 * 60


def stale_temporaries(path: str | PathLike, older_than: float = STALE_SECONDS) -> list[Path]:
    """Leftover temporaries of ``path`` (``.NAME.XXXXXXXX.tmp`` beside it) older than ``older_than`` s."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    pattern = re.compile(rf"\.{re.escape(path.name)}\.[a-z0-9_]{{8}}\.tmp")
    now = time.time()
    found = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    for entry in entries:
        if not pattern.fullmatch(entry.name):
            continue
        try:
            if entry.is_file(follow_symlinks=False) and now - entry.stat(follow_symlinks=False).st_mtime > older_than:
                found.append(Path(entry.path))
        except OSError:
            continue
    return found


@contextlib.contextmanager
def atomic_write(path: str | PathLike) -> Iterator[BinaryIO]:
    """Open a binary temporary file next to ``path``; rename it onto ``path`` when the block succeeds.

    On any exception (including ``KeyboardInterrupt``) the temporary file is removed and an existing
    file at ``path`` is left untouched.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    for stale in stale_temporaries(path):  # left by a killed writer of the same file
        with contextlib.suppress(OSError):
            stale.unlink()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    opened = False
    try:
        # mkstemp creates 0600 files; give the result the permissions a plain open() would
        try:
            mode = os.stat(path).st_mode & 0o777
        except FileNotFoundError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        fh = os.fdopen(fd, "wb")
        opened = True
        with fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if not opened:  # the chmod failed: the descriptor is still ours to close
            with contextlib.suppress(OSError):
                os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise

"""On-disk cache of compiled OpenCL programs, per device and source hash.

A program is compiled from source once per device, driver and source; later processes load its
binary (no compiler run, no build log). A program the device's compiler refuses is remembered too
(a ``.failed`` file holding the compiler's error line): later processes on that device, driver and
source raise :class:`KernelBuildError` at once instead of compiling again (a new driver, pyopencl or
source is a new key, and is tried). The cache lives in ``$VHMA_CACHE_DIR/opencl`` (default
``~/.cache/vhma/opencl``); ``VHMA_KERNEL_CACHE=0`` turns it off. Writes are atomic, and an
unreadable or rejected binary is rebuilt from source and replaced. :data:`STATS` counts hits,
misses, builds and remembered failures in this process.
"""

from __future__ import annotations

import hashlib
import os
import sys
import warnings
from pathlib import Path

import pyopencl as cl

from vhma.basis.notices import error_line, verbose
from vhma.io.atomic import atomic_write

__all__ = ["build_program", "cache_dir", "KernelBuildError", "STATS"]

#: this process's cache events: ``hits`` (loaded from a binary), ``misses`` (not in the cache),
#: ``builds`` (compiled from source), ``known_failures`` (refused at once: a build that failed before)
STATS = {"hits": 0, "misses": 0, "builds": 0, "known_failures": 0}


class KernelBuildError(RuntimeError):
    """The device's compiler refuses the program; ``known`` when an earlier process found it so."""

    def __init__(self, message: str, known: bool = False) -> None:
        super().__init__(message)
        self.known = known


def cache_dir() -> Path | None:
    """The cache folder, or None when the cache is off."""
    if os.environ.get("VHMA_KERNEL_CACHE", "1") == "0":
        return None
    root = os.environ.get("VHMA_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "vhma")
    return Path(root) / "opencl"


def _key(device: cl.Device, source: str, options: list[str]) -> str:
    h = hashlib.sha256()
    for part in (device.name, device.vendor, device.version, device.driver_version, device.platform.name,
                 device.platform.version, cl.VERSION_TEXT, " ".join(options), source):
        h.update(part.encode("utf-8", "replace") + b"\0")
    return h.hexdigest()


def _quiet_build(program: cl.Program, options: list[str]) -> cl.Program:
    with warnings.catch_warnings():
        if not verbose():  # the compiler's build log is noise unless asked for (-v)
            warnings.simplefilter("ignore", cl.CompilerWarning)
        return program.build(options=options)


def _from_source(context: cl.Context, source: str, options: list[str], failed: Path | None = None) -> cl.Program:
    STATS["builds"] += 1
    try:
        program = _quiet_build(cl.Program(context, source), options)
    except (cl.Error, RuntimeError) as exc:
        line = error_line(exc)
        if failed is not None:
            try:
                failed.parent.mkdir(parents=True, exist_ok=True)
                with atomic_write(failed) as fh:
                    fh.write(line.encode("utf-8", "replace"))
            except OSError:
                pass  # not remembered: the next process tries again
        if verbose():
            print(f"vhma: OpenCL build failed:\n{exc}", file=sys.stderr)
        raise KernelBuildError(line) from exc
    if verbose():
        log = program.get_build_info(context.devices[0], cl.program_build_info.LOG).strip()
        if log:
            print(f"vhma: OpenCL build log:\n{log}", file=sys.stderr)
    return program


def build_program(context: cl.Context, device: cl.Device, source: str, options: list[str]) -> cl.Program:
    """The program of ``source`` for ``device``, from the cache where it holds a binary."""
    folder = cache_dir()
    if folder is None:
        return _from_source(context, source, options)
    key = _key(device, source, options)
    path, failed = folder / f"{key}.bin", folder / f"{key}.failed"
    if failed.is_file() and not path.is_file():
        try:
            line = failed.read_text(encoding="utf-8", errors="replace").strip() or "an earlier build failed"
        except OSError:
            line = "an earlier build failed"
        STATS["known_failures"] += 1
        raise KernelBuildError(line, known=True)
    if path.is_file():
        try:
            binary = path.read_bytes()
            program = _quiet_build(cl.Program(context, [device], [binary]), options)
            STATS["hits"] += 1
            return program
        except (OSError, cl.Error):
            pass  # stale or damaged: rebuilt and replaced below
    STATS["misses"] += 1
    program = _from_source(context, source, options, failed)
    try:
        binary = program.get_info(cl.program_info.BINARIES)[0]
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as fh:
            fh.write(binary)
    except (OSError, cl.Error):
        pass  # a read-only cache folder costs a rebuild next time, nothing else
    return program

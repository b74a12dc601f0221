"""Backend policy for basis evaluation: ``VHMA_BACKEND=auto|numpy|opencl``.

``auto`` (the default) uses OpenCL when pyopencl finds a device and falls back to the numpy
reference with a one-line notice otherwise (a failed build's log only with ``vhma -v``, i.e.
``VHMA_VERBOSE`` set; no notice under ``vhma -q``, i.e. ``VHMA_QUIET`` set); ``numpy`` forces the
reference; ``opencl`` asks for OpenCL and still falls back, with the notice, when no device is
available. Where the device's compiler refuses the kernels, the notice is given by the process that
finds it out; later processes (which skip the compiler, see :mod:`vhma.basis.kernel_cache`) fall
back silently under ``auto``, and say so under ``opencl`` or with ``VHMA_VERBOSE``.
"""

from __future__ import annotations

import functools
import os
import sys

from vhma.basis.notices import error_line, verbose
from vhma.errors import UsageError

__all__ = ["backend", "resolve_backend", "BACKENDS"]

BACKENDS = ("auto", "numpy", "opencl")
_notified: set[str] = set()


class _Reason(str):
    """Why OpenCL is not used; ``known`` when an earlier process found and announced it."""

    known = False


def _notice(message: str) -> None:
    """Print ``message`` once per process (not under ``vhma -q``, which sets ``VHMA_QUIET``)."""
    if message not in _notified:
        _notified.add(message)
        if not os.environ.get("VHMA_QUIET"):
            print(f"vhma: {message}", file=sys.stderr)


def _reason(what: str, exc: Exception) -> str:
    """``what (Error: its one line); using numpy``: the whole message (a build log) follows on the next
    lines with ``vhma -v`` (``VHMA_VERBOSE``)."""
    text = str(exc).strip()
    detail = "\n" + text if verbose() and "\n" in text else ""
    return f"{what} ({type(exc).__name__}: {error_line(exc)}); using numpy{detail}"


def requested_backend(name: str | None = None) -> str:
    """The backend asked for, by argument or ``VHMA_BACKEND``, validated."""
    name = (name or os.environ.get("VHMA_BACKEND") or "auto").strip().lower()
    if name not in BACKENDS:
        raise UsageError(f"unknown backend '{name}' (VHMA_BACKEND must be one of {', '.join(BACKENDS)})")
    return name


@functools.lru_cache(maxsize=1)
def _opencl_context():
    """An OpenCL context and queue, or the reason there is none."""
    try:
        from vhma.basis import opencl
    except Exception as exc:  # pyopencl missing or broken
        return None, _reason("OpenCL backend unavailable", exc)
    from vhma.basis.kernel_cache import KernelBuildError

    try:
        return opencl.create_context(), None
    except KernelBuildError as exc:
        when = "known from an earlier run" if exc.known else "compiler"
        reason = _Reason(f"OpenCL kernels do not build on this device ({when}: {exc}); using numpy "
                         "(a newer OpenCL driver may know it: on Debian or Ubuntu, apt install pocl-opencl-icd)")
        reason.known = exc.known
        return None, reason
    except Exception as exc:
        return None, _reason("no OpenCL device", exc)


def backend(name: str | None = None) -> str:
    """Name of the backend basis evaluations use now: ``"numpy"`` or ``"opencl"``."""
    choice = requested_backend(name)
    if choice == "numpy":
        return "numpy"
    ctx, reason = _opencl_context()
    if ctx is None:
        if choice == "opencl" or not getattr(reason, "known", False) or verbose():
            _notice(reason)
        return "numpy"
    return "opencl"


def resolve_backend(name: str | None, geometry):
    """``(backend name, evaluator or None)`` for a cage geometry; ``None`` means the numpy path."""
    chosen = backend(name)
    if chosen == "numpy":
        return "numpy", None
    from vhma.basis import opencl

    ctx, _ = _opencl_context()
    return "opencl", opencl.OpenCLEvaluator(geometry, ctx)

"""What the basis backends tell the user: a failure in one line, and whether more was asked for.

Shared by the backend policy (:mod:`vhma.basis.backend`) and the kernel cache
(:mod:`vhma.basis.kernel_cache`); nothing here needs pyopencl.
"""

from __future__ import annotations

import os

__all__ = ["error_line", "verbose"]


def verbose() -> bool:
    """Whether ``VHMA_VERBOSE`` asks for detail (``vhma -v`` sets it; empty or ``0``: no)."""
    return os.environ.get("VHMA_VERBOSE", "0") not in ("", "0")


def error_line(exc: BaseException) -> str:
    """One line saying why OpenCL failed: a compiler's first ``error:`` line, else the message's first
    line (pyopencl's messages carry the whole build log, and repeat one reason with " - " between)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    errors = [line for line in lines if line.lower().startswith("error:")]
    line = errors[0] if errors else " - ".join(dict.fromkeys(lines[0].split(" - "))) if lines else type(exc).__name__
    return line if len(line) <= 200 else line[:197] + "..."

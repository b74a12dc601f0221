"""Memory sizes as people write them (``2G``, ``512M``): the decoder's ``memory=`` and ``VHMA_MEMORY``, the
CLI's ``--memory``; the default budget of the decoder and the encoder. Standard library only, so the CLI
checks it before any numerical import."""

from __future__ import annotations

import os

from vhma.errors import InvalidInputError

__all__ = ["parse_memory", "default_memory_budget"]

_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_memory(text: str | int) -> int:
    """Bytes from ``2G``, ``512M``, ``64k`` (powers of 1024; a trailing ``B`` or ``iB`` allowed) or an integer.

    Parameters
    ----------
    text : str or int

    Returns
    -------
    int
        A positive number of bytes.

    Raises
    ------
    InvalidInputError
        Not a positive size.
    """
    if isinstance(text, int) and not isinstance(text, bool):
        value = text
    else:
        raw = str(text).strip().lower().removesuffix("ib").removesuffix("b")
        unit = raw[-1:] if raw[-1:] and raw[-1:] in _UNITS else ""
        try:
            value = int(float(raw[: len(raw) - len(unit)]) * _UNITS[unit])
        except (ValueError, OverflowError):
            raise InvalidInputError(f"expected a memory size such as 2G or 512M, got {text!r}") from None
    if value <= 0:
        raise InvalidInputError(f"a memory budget must be positive, got {text!r}")
    return value


def default_memory_budget() -> int:
    """The memory budget of the decoder and the encoder in bytes: ``VHMA_MEMORY`` (``2G``, ``512M``,
    bytes) or a quarter of the machine's physical memory (4 GiB where that is unknown)."""
    text = os.environ.get("VHMA_MEMORY", "").strip()
    if text:
        try:
            return parse_memory(text)
        except InvalidInputError as exc:
            raise InvalidInputError(f"VHMA_MEMORY: {exc}") from None
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")) // 4
    except (AttributeError, ValueError, OSError):
        return 4 << 30

"""Shared output helpers for sub-commands: JSON on stdout with a schema version, human text in plain words."""

from __future__ import annotations

import json
import sys
from typing import Any

#: version of the JSON documents the CLI prints (bump on incompatible changes)
JSON_SCHEMA_VERSION = 1


def _default(obj: Any):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def print_json(kind: str, payload: dict) -> None:
    """Print one JSON object ``{"schema": ..., "kind": kind, **payload}`` on stdout."""
    doc = {"schema_version": JSON_SCHEMA_VERSION, "kind": kind, **payload}
    json.dump(doc, sys.stdout, indent=2, default=_default, allow_nan=False)
    sys.stdout.write("\n")


def say(args, text: str) -> None:
    """Print a line of the human summary on stdout (nothing with ``-q``)."""
    if int(getattr(args, "verbosity", 0) or 0) >= 0:
        print(text)


def warn(args, text: str) -> None:
    """One warning line on stderr, ``vhma COMMAND: warning: ...`` (nothing with ``-q``)."""
    if int(getattr(args, "verbosity", 0) or 0) >= 0:
        print(f"vhma {getattr(args, 'command', '')}: warning: {text}", file=sys.stderr)


def plural(count: int, word: str, many: str | None = None) -> str:
    """``"1 group"``, ``"3 groups"``."""
    return f"{count} {word if count == 1 else (many or word + 's')}"


def size_words(n_bytes: int, ratio_float32: float) -> str:
    """``"12345 bytes, 3.2% of the float32 size"``, or ``"... 1.4x larger than float32"`` when larger."""
    if ratio_float32 >= 1.0:
        return f"{n_bytes} bytes, {100.0 / ratio_float32:.3g}% of the float32 size"
    return f"{n_bytes} bytes, {1.0 / ratio_float32:.3g}x larger than float32"

"""Shared output helpers for sub-commands: JSON on stdout with a schema version, human text."""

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

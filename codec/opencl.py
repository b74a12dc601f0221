"""OpenCL backend (placeholder until the kernels land): reports itself unavailable."""

from __future__ import annotations


def create_context():
    raise RuntimeError("OpenCL kernels not built yet")


class OpenCLEvaluator:  # pragma: no cover - replaced by the real backend
    def __init__(self, geometry, context) -> None:
        raise RuntimeError("OpenCL kernels not built yet")

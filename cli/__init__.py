"""The ``vhma`` command line (``python -m vhma.cli`` or the ``vhma`` console script)."""

from .main import main

__all__ = ["main"]

"""The ``vhma`` command line (``python -m vhma.cli`` or the ``vhma`` console script)."""

from vhma.cli.main import main

__all__ = ["main"]

"""`vhma info` (not implemented yet)."""

from __future__ import annotations

from vhma.errors import UnsupportedFeatureError


def register(sub) -> None:
    p = sub.add_parser("info", help="(not implemented yet)")
    p.set_defaults(handler=run)


def run(args) -> int:
    raise UnsupportedFeatureError("'vhma info' is not implemented yet")

"""`vhma transfer` (not implemented yet)."""

from __future__ import annotations

from vhma.errors import UnsupportedFeatureError


def register(sub) -> None:
    p = sub.add_parser("transfer", help="(not implemented yet)")
    p.set_defaults(handler=run)


def run(args) -> int:
    raise UnsupportedFeatureError("'vhma transfer' is not implemented yet")

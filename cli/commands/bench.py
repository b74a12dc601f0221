"""`vhma bench SUITE`: benchmark suites, one module each under ``vhma.bench``.

Each suite module exposes ``add_arguments(parser)`` and ``run(args) -> int`` and is imported only
when its sub-command is registered or run; adding a suite is one line in :data:`SUITES`.
"""

from __future__ import annotations

import argparse
import importlib

#: suite name -> module implementing it (``add_arguments(parser)``, ``run(args) -> int``)
SUITES: dict[str, str] = {
    "basis": "vhma.bench.basis",
    "cage": "vhma.bench.cage",
    "deliver": "vhma.bench.deliver",
    "encode": "vhma.bench.encode",
    "rd": "vhma.bench.rd",
    "scale": "vhma.bench.scale",
    "startup": "vhma.bench.startup",
    "transfer": "vhma.bench.transfer",
}
#: the suite a bare ``vhma bench`` runs (its options are accepted there too)
DEFAULT_SUITE = "rd"

_HELP = {
    "basis": "throughput of the harmonic basis (values, gradients, Hessians) per backend",
    "deliver": "glTF round trips: deliverable size against the .vhma plus the static parts, error against the bound",
    "encode": "encoder time per stage, throughput and bpvf per effort level and bound; cost against m and F",
    "rd": "rate-distortion of vhma against every baseline (the default suite)",
    "scale": "peak memory and time of encode and decode against m and F; the --jobs speed-up of a batch",
    "startup": "start-up: import, --help, info and decode times, first frame",
}


def register(sub) -> None:
    """Add ``vhma bench``; its suites' own options are parsed when it runs, so that listing the
    commands never imports a benchmark."""
    p = sub.add_parser("bench", help="run a benchmark suite", add_help=False,
                       description="Run a benchmark suite.")
    p.set_defaults(handler=run, takes_rest=True)


def build_parser() -> argparse.ArgumentParser:
    """The full ``vhma bench`` parser: one sub-command per suite, the default suite's options on it."""
    p = argparse.ArgumentParser(prog="vhma bench", description="Run a benchmark suite.")
    importlib.import_module(SUITES[DEFAULT_SUITE]).add_arguments(p)
    suites = p.add_subparsers(dest="suite", metavar="SUITE", parser_class=type(p))
    for name, module_name in SUITES.items():
        sp = suites.add_parser(name, help=_HELP.get(name, f"the {name} benchmark"))
        importlib.import_module(module_name).add_arguments(sp)
        sp.set_defaults(suite_module=module_name)
    return p


def run(args: argparse.Namespace) -> int:
    """Parse the suite's arguments and dispatch to its ``run``."""
    parser = build_parser()
    try:
        suite_args = parser.parse_args(args.rest)
    except SystemExit as exc:  # --help or a usage error (exit 2)
        return int(exc.code or 0)
    module_name = getattr(suite_args, "suite_module", None) or SUITES[DEFAULT_SUITE]
    return int(importlib.import_module(module_name).run(suite_args) or 0)

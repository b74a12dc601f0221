"""`vhma bench SUITE`: benchmark suites, one module each under ``vhma.bench``.

Each suite module exposes ``add_arguments(parser)`` and ``run(args) -> int`` and is imported only
when its sub-command is registered or run; adding a suite is one line in :data:`SUITES`.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: suite name -> module implementing it (``add_arguments(parser)``, ``run(args) -> int``)
SUITES: dict[str, str] = {
    "basis": "vhma.bench.basis",
}

_HELP = {
    "basis": "throughput of the harmonic basis (values, gradients, Hessians) per backend",
}


def register(sub) -> None:
    """Add ``vhma bench`` and one sub-command per suite."""
    p = sub.add_parser("bench", help="run a benchmark suite", description="Run a benchmark suite.")
    suites = p.add_subparsers(dest="suite", metavar="SUITE", parser_class=type(p))
    for name, module_name in SUITES.items():
        sp = suites.add_parser(name, help=_HELP.get(name, f"the {name} benchmark"))
        module = importlib.import_module(module_name)
        module.add_arguments(sp)
        sp.set_defaults(suite_module=module_name)
    p.set_defaults(handler=run, bench_parser=p)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen suite's ``run``."""
    module_name = getattr(args, "suite_module", None)
    if module_name is None:
        args.bench_parser.print_help(sys.stderr)
        return 2
    return int(importlib.import_module(module_name).run(args) or 0)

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
    "encode": "vhma.bench.encode",
    "rd": "vhma.bench.rd",
    "transfer": "vhma.bench.transfer",
}
#: the suite a bare ``vhma bench`` runs (its options are accepted there too)
DEFAULT_SUITE = "rd"

_HELP = {
    "basis": "throughput of the harmonic basis (values, gradients, Hessians) per backend",
    "encode": "encoder time per stage, throughput and bpvf per effort level and bound; cost against m and F",
    "rd": "rate-distortion of vhma against every baseline (the default suite)",
}


def register(sub) -> None:
    """Add ``vhma bench`` and one sub-command per suite."""
    p = sub.add_parser("bench", help="run a benchmark suite", description="Run a benchmark suite.")
    importlib.import_module(SUITES[DEFAULT_SUITE]).add_arguments(p)
    suites = p.add_subparsers(dest="suite", metavar="SUITE", parser_class=type(p))
    for name, module_name in SUITES.items():
        sp = suites.add_parser(name, help=_HELP.get(name, f"the {name} benchmark"))
        module = importlib.import_module(module_name)
        module.add_arguments(sp)
        sp.set_defaults(suite_module=module_name)
    p.set_defaults(handler=run, bench_parser=p)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen suite's ``run``."""
    module_name = getattr(args, "suite_module", None) or SUITES[DEFAULT_SUITE]
    return int(importlib.import_module(module_name).run(args) or 0)

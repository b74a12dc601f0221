"""Entry point of the ``vhma`` command: sub-command registry, error and exit-code policy.

Each sub-command lives in ``vhma.cli.commands.<name>`` and exposes ``register(subparsers)``, which
adds its parser and sets ``handler`` (a function of the parsed arguments returning an exit code).
Handlers import heavy modules lazily so ``vhma --help`` stays fast.

Exit codes: 0 success, 1 runtime failure, 2 usage error, 3 invalid or corrupt input. Errors are one
line on stderr; ``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import traceback

from vhma import __version__
from vhma.errors import VhmaError

#: sub-command modules, in the order ``vhma --help`` lists them
COMMANDS = ("encode", "decode", "info", "cage", "transfer", "landmarks", "preview", "view", "bench", "demo")


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: usage error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The full ``vhma`` parser with every sub-command registered."""
    parser = _Parser(prog="vhma", description="Harmonic-cage animation codec, file format and transfer tool.")
    parser.add_argument("--version", action="version", version=f"vhma {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        module = importlib.import_module(f"vhma.cli.commands.{name}")
        module.register(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    """An error message on one line (messages quoting file content may hold line breaks)."""
    return " ".join(str(exc).split())


def _terminate(signum, frame) -> None:
    # SIGTERM unwinds like Ctrl-C, so atomic writes remove their temporaries
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    """Run the ``vhma`` command line; returns the process exit code."""
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version or usage error
        return int(exc.code or 0)
    if not getattr(args, "handler", None):
        parser.print_help(sys.stderr)
        return 2
    debug = bool(args.debug)
    try:
        code = args.handler(args)
        return int(code or 0)
    except VhmaError as exc:
        if debug:
            traceback.print_exc()
        print(f"vhma {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"vhma {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except MemoryError:
        print(f"vhma {args.command}: error: out of memory", file=sys.stderr)
        return 1
    except Exception as exc:  # an unexpected failure: still one line unless --debug
        if debug:
            traceback.print_exc()
        line = _one_line(exc)
        print(f"vhma {args.command}: internal error: {type(exc).__name__}: {line}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

"""Entry point of the ``vhma`` command: sub-command registry, error and exit-code policy.

Each sub-command lives in ``vhma.cli.commands.<name>`` and exposes ``register(subparsers)``, which
adds its parser and sets ``handler`` (a function of the parsed arguments returning an exit code).
Handlers import heavy modules lazily so ``vhma --help`` stays fast.

Exit codes: 0 success, 1 runtime failure, 2 usage error, 3 invalid or corrupt input. Errors are one
line on stderr; ``--debug`` adds the traceback. A usage error names a misspelt option as such (with the
closest known one) rather than the input, and hints at ``-o`` when an output is given positionally.

Every sub-command takes ``-v/--verbose`` (more detail; repeatable) and ``-q/--quiet`` (errors only:
no summary, no warnings, no progress). Warnings are one line each: ``vhma COMMAND: warning: ...``.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import re
import signal
import sys
import threading
import traceback
import warnings

from vhma import __version__
from vhma.errors import UsageError, VhmaError

#: sub-command modules, in the order ``vhma --help`` lists them
COMMANDS = ("probe", "encode", "decode", "info", "remux", "cage", "transfer", "landmarks", "preview", "view", "bench",
            "demo")


class _ArgumentsRefused(Exception):
    """A usage error found by argparse: reported by :func:`_main` with hints, exit code 2."""

    def __init__(self, parser: argparse.ArgumentParser, message: str) -> None:
        super().__init__(message)
        self.parser, self.message = parser, message


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _ArgumentsRefused(self, message)


def _verbosity_flags(parser: argparse.ArgumentParser) -> None:
    taken = parser._option_string_actions
    group = parser.add_mutually_exclusive_group()
    group.add_argument(*[o for o in ("-v", "--verbose") if o not in taken], dest="verbosity", action="count",
                       default=0, help="more detail (repeat for more)")
    group.add_argument(*[o for o in ("-q", "--quiet") if o not in taken], dest="verbosity", action="store_const",
                       const=-1, help="errors only: no summary, warnings or progress")


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every parser below ``parser`` (sub-commands, and their own sub-commands)."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                out += [child, *_subparsers(child)]
    return out


def build_parser() -> argparse.ArgumentParser:
    """The full ``vhma`` parser with every sub-command registered."""
    parser = _Parser(prog="vhma", description="Harmonic-cage animation codec, file format and transfer tool.")
    parser.add_argument("--version", action="version", version=f"vhma {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        module = importlib.import_module(f"vhma.cli.commands.{name}")
        module.register(sub)
    for child in _subparsers(parser):
        _verbosity_flags(child)
    return parser


_NUMBER = re.compile(r"^-\.?\d")


def _usage_message(parser: argparse.ArgumentParser, message: str, argv: list[str]) -> tuple[str, str]:
    """``(prog, message)`` of a usage error, with a misspelt option named as such and hints."""
    root = build_parser()
    command = next((a for a in argv if not a.startswith("-")), None)
    chain = [root]
    for token in argv:  # follow sub-commands (``bench rd``) down to the parser that owns the options
        subs = {name: child for action in chain[-1]._actions if isinstance(action, argparse._SubParsersAction)
                for name, child in action.choices.items()}
        if token in subs:
            chain.append(subs[token])
    known = {o for p in chain for o in p._option_string_actions}
    prog = chain[-1].prog
    for token in argv:
        if not token.startswith("-") or token == "-" or token == "--" or _NUMBER.match(token):
            continue
        name = token.split("=", 1)[0]
        if name in known or (name.startswith("--") and sum(o.startswith(name) for o in known) == 1):
            continue
        if not name.startswith("--") and len(name) > 2 and all(f"-{c}" in known for c in name[1:]):
            continue  # clustered short flags (-yq)
        close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]}?)" if close else ""
        return prog, f"unknown option {name}{hint}; see {prog} --help"
    if command in COMMANDS and "-o/--output" in message and "required" in message:
        positional = [a for a in argv[argv.index(command) + 1:] if not a.startswith("-")]
        if len(positional) >= 2:
            return prog, (f"the output is given with -o: {prog} {positional[0]} -o {positional[-1]}")
        return prog, f"{message} (the output file: -o OUT)"
    if command in COMMANDS and message.startswith("unrecognized arguments"):
        extra = message.split(":", 1)[1].split()
        return prog, f"unexpected argument {' '.join(extra)!r}; outputs are given with -o, see {prog} --help"
    return prog, message


class _OneLineWarnings:
    """``warnings.showwarning`` as one line ``vhma COMMAND: warning: ...`` (nothing with -q)."""

    def __init__(self, command: str, verbosity: int) -> None:
        self.command, self.verbosity = command, verbosity

    def __call__(self, message, category, filename, lineno, file=None, line=None) -> None:
        if self.verbosity < 0:
            return
        text = " ".join(str(message).split())
        where = f" ({category.__name__} at {filename}:{lineno})" if self.verbosity > 0 else ""
        print(f"vhma {self.command}: warning: {text}{where}", file=sys.stderr)


class _NotATerminal:
    """stderr that reports no terminal, so progress bars stay off under ``-q``."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def isatty(self) -> bool:
        return False

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _one_line(exc: BaseException) -> str:
    """An error message on one line (messages quoting file content may hold line breaks)."""
    return " ".join(str(exc).split())


def _terminate(signum, frame) -> None:
    # SIGTERM unwinds like Ctrl-C, so atomic writes remove their temporaries
    raise SystemExit(128 + signum)


#: OpenBLAS's worker threads wait 2^n cycles for work before sleeping (its default, 28, is about a
#: tenth of a second of a core after start-up and after every parallel call: CPU a short command
#: burns for nothing on a shared machine). 16 is a few microseconds; the parallel products stay.
#: Set for the command's own process (and its children) only, before NumPy loads, unless the user
#: set it.
OPENBLAS_THREAD_TIMEOUT = "16"
#: whether :func:`main` set ``OPENBLAS_THREAD_TIMEOUT`` (False: the user's value, or not run yet)
openblas_timeout_set_by_command = False
#: NumPy asks Linux for transparent huge pages on every large array (``madvise``); where the kernel
#: compacts memory on such a fault (``defrag`` set to ``madvise``, the default of many distributions),
#: the first touch of a fresh basis-sized array stalls on compaction, longer than the array's work.
#: The command turns the request off for its own process (``NUMPY_MADVISE_HUGEPAGE=0``, before NumPy
#: loads) unless the user set it; ``vhma bench encode`` records the setting.
NUMPY_MADVISE_HUGEPAGE = "0"


def main(argv: list[str] | None = None) -> int:
    """Run the ``vhma`` command line; returns the process exit code."""
    global openblas_timeout_set_by_command
    if "OPENBLAS_THREAD_TIMEOUT" not in os.environ:
        os.environ["OPENBLAS_THREAD_TIMEOUT"] = OPENBLAS_THREAD_TIMEOUT
        openblas_timeout_set_by_command = True
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", NUMPY_MADVISE_HUGEPAGE)
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        # a sub-command that parses its own arguments (``vhma bench SUITE ...``) takes the rest
        args, extra = parser.parse_known_args(argv)
        if extra and not getattr(args, "takes_rest", False):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.rest = extra
    except SystemExit as exc:  # --help or --version
        return int(exc.code or 0)
    except _ArgumentsRefused as exc:
        prog, message = _usage_message(exc.parser, exc.message, argv)
        print(f"{prog}: usage error: {message}", file=sys.stderr)
        return 2
    if not getattr(args, "handler", None):
        parser.print_help(sys.stderr)
        return 2
    debug = bool(args.debug)
    verbosity = int(getattr(args, "verbosity", 0) or 0)
    args.verbosity = verbosity
    stderr = sys.stderr
    quiet_set = verbosity < 0 and "VHMA_QUIET" not in os.environ
    if verbosity < 0:
        sys.stderr = _NotATerminal(stderr)
    if quiet_set:  # library notices (the basis backend's) stay off too
        os.environ["VHMA_QUIET"] = "1"
    if verbosity > 0:
        os.environ.setdefault("VHMA_VERBOSE", str(verbosity))
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _OneLineWarnings(args.command, verbosity)
            code = args.handler(args)
        return int(code or 0)
    except VhmaError as exc:
        if debug:
            traceback.print_exc()
        kind = "usage error" if isinstance(exc, UsageError) else "error"
        print(f"vhma {args.command}: {kind}: {_one_line(exc)}", file=sys.stderr)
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
    finally:
        sys.stderr = stderr
        if quiet_set:
            os.environ.pop("VHMA_QUIET", None)


if __name__ == "__main__":
    sys.exit(main())

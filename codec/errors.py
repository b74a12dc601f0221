"""The vhma exception hierarchy.

Every failure the library reports on purpose is a :class:`VhmaError`. The CLI maps the subclasses
to exit codes (see :data:`EXIT_CODES`) and prints one line. All classes pickle cleanly so they cross
process pools.
"""

from __future__ import annotations


class VhmaError(Exception):
    """Base class of every error vhma raises on purpose."""

    #: exit code the CLI uses for this class of error
    exit_code = 1

    def __init__(self, message: str = "") -> None:
        super().__init__(message)
        self.message = message

    def __reduce__(self):  # keep subclasses picklable whatever their __init__ takes
        return (self.__class__, (self.message,))

    def __str__(self) -> str:
        return self.message


class InvalidInputError(VhmaError, ValueError):
    """Input data (a mesh, a sequence, a cage, landmarks, a parameter) is not acceptable."""

    exit_code = 3


class CorruptDataError(VhmaError):
    """A ``.vhma`` file (or another input file) is malformed: bad signature, CRC, sizes or values."""

    exit_code = 3


class TruncatedError(CorruptDataError):
    """A file ends before the structure it declares is complete."""


class UnsupportedVersionError(CorruptDataError):
    """A file declares a format version this decoder does not implement."""


class UnsupportedFeatureError(VhmaError):
    """A valid request that this build cannot honour (a missing optional dependency, a format)."""

    exit_code = 3


class UsageError(VhmaError):
    """The command line or an API call is used wrongly."""

    exit_code = 2


class OutsideCageError(InvalidInputError):
    """Points that must lie strictly inside a cage do not."""


class DegenerateCageError(InvalidInputError):
    """A cage is not a closed, 2-manifold, consistently oriented, non-degenerate triangle mesh."""

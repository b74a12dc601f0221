"""Progress bars with an ETA for long stages, on a terminal only.

A bar shows on stderr (tqdm's: count, rate, elapsed and remaining time) when stderr is a terminal
and progress is allowed (:func:`allowed`; batch workers turn it off, their parent shows one bar over
the files). Under ``vhma -q`` the CLI gives stderr that reports no terminal, so nothing shows; on a
pipe or a file nothing shows either, and ``--json`` output (stdout) never carries progress.
"""

from __future__ import annotations

import contextlib
import contextvars
import sys

__all__ = ["Progress", "allowed", "shown"]

#: whether progress bars may show in this context
_ALLOWED: contextvars.ContextVar[bool] = contextvars.ContextVar("vhma_progress", default=True)


def shown() -> bool:
    """Whether a bar started now would show: allowed here and stderr is a terminal."""
    isatty = getattr(sys.stderr, "isatty", None)
    return bool(_ALLOWED.get() and isatty is not None and isatty())


@contextlib.contextmanager
def allowed(value: bool):
    """A context in which progress bars show (``True``, on a terminal) or never (``False``)."""
    token = _ALLOWED.set(bool(value))
    try:
        yield
    finally:
        _ALLOWED.reset(token)


class Progress:
    """One stage's bar: ``total`` units of work, ``update(n)`` as they are done (a no-op off a terminal).

    Parameters
    ----------
    total : int
        Units of work of the stage (0: an empty bar; nothing shows).
    desc : str
        The stage's name, shown before the bar.
    unit : str
        The unit's name (``frame``, ``face``, ``step``).
    """

    def __init__(self, total: int, desc: str, unit: str = "step") -> None:
        self._bar = None
        if total > 0 and shown():
            from tqdm import tqdm

            self._bar = tqdm(total=int(total), desc=desc, unit=unit, leave=False, file=sys.stderr,
                             dynamic_ncols=True)

    @property
    def active(self) -> bool:
        """Whether the bar is drawn."""
        return self._bar is not None

    def update(self, n: int = 1) -> None:
        """``n`` more units done."""
        if self._bar is not None:
            self._bar.update(n)

    def to(self, done: int) -> None:
        """``done`` units done in all (never goes back)."""
        if self._bar is not None and done > self._bar.n:
            self._bar.update(done - self._bar.n)

    def close(self) -> None:
        """Remove the bar (``leave=False``: the terminal line is cleared)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

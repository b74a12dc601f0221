"""Tables of decimal numbers in text (OBJ coordinates), parsed by a fast exact number parser.

Text meshes store coordinates as decimals, often with 17 significant digits. The parsers of numpy
(``loadtxt``, ``fromstring``) and Python's ``float`` round such digits correctly but slowly: a
large part of reading a long OBJ sequence (``vhma bench encode`` reports the input stage).
:func:`parse_float_rows` hands a table of numbers (lines of single-space separated numbers, the
layout exporters write) to orjson's number parser, which rounds correctly, so the values are bit for
bit those of ``float()`` (the tests check it), as one JSON array. It takes only what both
grammars read alike: digits, ``.``, ``-``, ``e``/``E``, ``+`` in exponents; anything else (``+1``,
``.5``, ``nan``, a bare ``-0``, an infinite value, tabs or runs of spaces) makes it return ``None``,
and the caller uses its general parser.
"""

from __future__ import annotations

import numpy as np

try:  # a dependency of the package; a broken install keeps the general parsers
    import orjson
except ImportError:  # pragma: no cover - exercised only without orjson
    orjson = None

__all__ = ["parse_float_rows"]

def parse_float_rows(text: bytes, rows: int, columns: int, tag: bytes = b"") -> np.ndarray | None:
    """The ``(rows, columns)`` float64 table of ``text``, or ``None`` where it is not one plainly.

    Parameters
    ----------
    text : bytes
        ``rows`` lines, separated by newlines (none at the end), each ``tag`` followed by
        ``columns`` numbers, all separated by single spaces (``tag`` is a word without spaces, such
        as OBJ's ``v``, or empty).
    rows, columns : int
        The table's shape.
    tag : bytes, optional
        The word that starts every line.

    Returns
    -------
    numpy.ndarray or None
        The numbers, equal bit for bit to ``float()`` of each; ``None`` where the layout is another
        (tabs, runs of spaces, a trailing space, a line of another count), a token is not a JSON
        number (``+1``, ``.5``, ``1.``, ``nan``, ``inf``), is ``-0`` (which JSON reads as the integer
        0, not -0.0), or a value overflows a double. The caller's general parser reads those.
    """
    if orjson is None or rows < 1 or columns < 1 or b" " in tag or not text.startswith(tag):
        return None
    head = len(tag) + 1 if tag else 0  # the first line's tag and its space
    if tag and text[len(tag):head] != b" ":
        return None
    if text.translate(None, _NUMBER_BYTES + tag):  # a byte no number holds
        return None
    raw = np.frombuffer(text, np.uint8)
    spaces = np.flatnonzero(raw == 32)
    newlines = np.flatnonzero(raw == 10)
    per_line = columns - 1 + bool(tag)
    if spaces.size != rows * per_line or newlines.size != rows - 1:
        return None
    if per_line and rows > 1:  # every line has exactly its spaces: line i's last before its newline,
        # line i + 1's first after it
        last, first = spaces[per_line - 1::per_line][:-1], spaces[per_line::per_line]
        if not (np.all(last < newlines) and np.all(newlines < first)):
            return None
    minus = np.flatnonzero(raw[:-1] == 45)
    if minus.size:  # a bare -0: JSON's integer 0, where float("-0") is -0.0
        after = minus + 2
        follow = raw[np.minimum(after, raw.size - 1)]
        if np.any((raw[minus + 1] == 48) & ((after == raw.size) | (follow == 32) | (follow == 10))):
            return None
    # one JSON array: the spaces commas; the tags deleted and the newlines blanks (JSON whitespace:
    # the space after a line's tag separates it from the line before), or without tags commas
    document = b"[" + (text[head:].translate(_TAGGED_TO_JSON, tag) if tag else text.translate(_TO_JSON)) + b"]"
    try:
        table = np.array(orjson.loads(document), dtype=np.float64)
    except (orjson.JSONDecodeError, ValueError, OverflowError, TypeError):
        return None
    return table.reshape(rows, columns) if table.shape == (rows * columns,) else None


#: the bytes a table may hold: those of JSON numbers, spaces and newlines
_NUMBER_BYTES = b"0123456789.-+eE \n"
#: spaces and newlines become commas; with a tag on every line newlines become blanks
_TO_JSON = bytes.maketrans(b" \n", b",,")
_TAGGED_TO_JSON = bytes.maketrans(b" \n", b", ")

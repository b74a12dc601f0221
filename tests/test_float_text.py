"""The fast number parser of text tables: the values of ``float()`` bit for bit, or a refusal."""

from __future__ import annotations

import io

import numpy as np
import pytest

from vhma.io.float_text import parse_float_rows
from vhma.io.obj import parse_obj


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def _table(tokens: list[str], columns: int, tag: str = "") -> bytes:
    rows = [tokens[i:i + columns] for i in range(0, len(tokens), columns)]
    return "\n".join(" ".join(([tag] if tag else []) + r) for r in rows).encode()


FORMATS = ["%.6f", "%.9g", "%g", "%.3e", "%.17g", "%.15g", "%.1f", "%.0f", "%.6E", "%r"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_value_is_that_of_float(fmt):
    rng = np.random.default_rng(FORMATS.index(fmt))
    x = rng.standard_normal(30000) * 10.0 ** rng.integers(-30, 30, 30000)
    x[:6] = [5e-324, 2.2250738585072011e-308, 1e308, 0.1, 1e23, 9007199254740993]
    tokens = [repr(float(v)) if fmt == "%r" else fmt % v for v in x]
    tokens = ["0" if t in ("-0", "0") else t for t in tokens]  # a bare -0 is refused: tested below
    table = parse_float_rows(_table(tokens, 3, "v"), 10000, 3, tag=b"v")
    assert table is not None, fmt
    expected = np.array([float(t) for t in tokens]).reshape(-1, 3)
    assert np.array_equal(_bits(table), _bits(expected))


def test_without_a_tag_and_with_signed_zeros():
    text = b"-0.0 0.0 -0e5\n1 -2 3"
    table = parse_float_rows(text, 2, 3)
    assert np.array_equal(_bits(table), _bits([[-0.0, 0.0, -0.0], [1.0, -2.0, 3.0]]))


@pytest.mark.parametrize("text", [
    b"v 1 2 3\nv -0 2 3",  # JSON's integer -0 is 0, float("-0") is -0.0
    b"v 1 2 -0\nv 1 2 3",
    b"v 1 2 3\nv 1 2 -0",
    b"v +1 2 3\nv 1 2 3",  # not JSON numbers
    b"v .5 2 3\nv 1 2 3",
    b"v 1. 2 3\nv 1 2 3",
    b"v nan 2 3\nv 1 2 3",
    b"v inf 2 3\nv 1 2 3",
    b"v 1e400 2 3\nv 1 2 3",  # not a finite double
    b"v 01 2 3\nv 1 2 3",
    b"v 1 2 3 4\nv 1 2",  # six numbers, but lines of four and two
    b"v 1 2\nv 1 2 3 4",
    b"v 1  2 3\nv 1 2 3",  # layouts of the general parser
    b"v 1 2 3 \nv 1 2 3",
    b"v\t1 2 3\nv 1 2 3",
    b"v 1 2 3\n\nv 1 2 3",
    b"v 1 2 3\nv 1 2 3\n",
    b"v true 2 3\nv 1 2 3",  # JSON that is not a number
    b"v [1] 2 3\nv 1 2 3",
    b"v 1,2 3 3\nv 1 2 3",
    b"w 1 2 3\nv 1 2 3",  # another tag
    b"v 1 2 3\nw 1 2 3",
])
def test_what_it_leaves_to_the_general_parser(text):
    assert parse_float_rows(text, 2, 3, tag=b"v") is None


def test_other_counts_are_refused():
    assert parse_float_rows(b"v 1 2 3\nv 4 5 6", 3, 3, tag=b"v") is None
    assert parse_float_rows(b"1 2 3\n4 5 6", 2, 2) is None
    assert parse_float_rows(b"", 1, 3) is None


@pytest.mark.parametrize("body", [
    "v 1.5 -2.25 3\nv -0 0 0\nv +1 .5 2.\n",
    "v 1 2 3\nv\t4 5 6\nv 7  8 9\n",
    "v 1e-5 2E+3 -3.5e2\nv 4 5 6\nv 7 8 9\n",
    "v 0.1 0.2 0.3\nv 0.4 0.5 0.6\nv 0.7 0.8 0.9\n",
])
def test_obj_points_are_those_of_the_general_parser(body):
    mesh = parse_obj((body + "f 1 2 3\n").encode())
    rows = [line.split()[1:] for line in body.splitlines()]
    expected = np.array([[float(t) for t in r] for r in rows])
    assert np.array_equal(_bits(mesh.points), _bits(expected))
    general = np.loadtxt(io.StringIO("\n".join(" ".join(r) for r in rows)))
    assert np.array_equal(_bits(mesh.points), _bits(general))

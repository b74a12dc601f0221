"""Write the fixtures of the JS decoder's format 1.4 tests (level order, decoding levels, prefixes).

Run from the repository root: ``.venv/bin/python web/test/make_level_fixtures.py``; writes into
``web/test/fixtures/levels/`` (small: a few tens of kilobytes in all):

* ``<vector>.levels.npz`` for the format 1.3 vectors ``tube-checked-*`` of ``format_spec/vectors``:
  their frames at each decoding level (``harmonic``, ``model``, ``full``), as the Python decoder
  makes them (``vhma.open(path).frames(level=...)``). ``test/levels.test.js`` lays those vectors out
  in level order itself (spec section 9.2) and decodes them against these.
* ``tube-progressive-*.vhma`` with ``.levels.npz``: level-ordered files written by the Python
  encoder (``vhma.encode(..., progressive=True)``, format 1.4) from the bending tube of
  ``vhma.synthetic`` with the options of the ``tube-checked-*`` vectors: one with residuals and
  ``RBAS``, one low-rank with ``CBAS``, one without residuals; their frames at each level, and the
  ends ``GIDX`` states (``ends``: harmonic end, model end). The script checks that the Python
  decoder decodes each level prefix (the file's first bytes up to a level end, ``head -c``) to the
  same frames and refuses the finer levels.
"""

import pathlib
import struct
import tempfile

import numpy as np

import vhma
from vhma.cage.boxes import box_cage
from vhma.synthetic import bending_tube

ROOT = pathlib.Path(__file__).resolve().parents[2]
OUT = pathlib.Path(__file__).parent / "fixtures" / "levels"
LEVELS = ("harmonic", "model", "full")


def level_frames(f) -> dict:
    return {f"frames_{level}": f.frames(level=level) for level in LEVELS}


def ends_of(data: bytes) -> tuple[int, int]:
    """The harmonic end and model end of a level-ordered file's GIDX."""
    pos = 16
    while pos < len(data):
        kind = data[pos:pos + 4]
        (length,) = struct.unpack_from("<I", data, pos + 4)
        if kind == b"GIDX":
            return struct.unpack_from("<QQ", data, pos + 8)
        pos += 12 + length
    raise ValueError("no GIDX")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name in ("tube-checked-delta", "tube-checked-low-rank", "tube-checked-no-residuals"):
        f = vhma.open(ROOT / "format_spec" / "vectors" / f"{name}.vhma")
        np.savez_compressed(OUT / f"{name}.levels.npz", **level_frames(f))

    # the recipe of bench/vectors.py's tube-checked-* vectors, written level-ordered
    tube = bending_tube(n_frames=6, rings=6, segments=8)
    long_tube = bending_tube(n_frames=20, rings=8, segments=8)
    cage = box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 1)
    cases = [
        ("tube-progressive-delta", tube, cage, {"max_error": "0.05%", "frames_per_group": 2}),
        ("tube-progressive-low-rank", long_tube, cage,
         {"max_error": "0.05%", "coefficient_model": "low-rank", "frames_per_group": 8}),
        ("tube-progressive-no-residuals", tube, cage, {"residuals": False, "frames_per_group": 4}),
    ]
    for name, seq, cage_, options in cases:
        path = OUT / f"{name}.vhma"
        vhma.encode(seq, path, cage=cage_, backend="numpy", progressive=True, **options)
        data = path.read_bytes()
        assert struct.unpack_from("<HH", data, 8) == (1, 4), "a level-ordered file is format 1.4"
        f = vhma.open(path)
        expected = level_frames(f)
        harmonic_end, model_end = ends_of(data)
        np.savez_compressed(OUT / f"{name}.levels.npz", **expected, coefficients=f.coefficients(),
                            ends=np.array([harmonic_end, model_end], dtype=np.int64))
        # the level prefixes decode alone, to the same frames, and refuse the finer levels
        with tempfile.TemporaryDirectory() as tmp:
            harmonic_held = "harmonic" if model_end > harmonic_end else "model"
            for end, held in ((harmonic_end, harmonic_held), (model_end, "model")):
                cut = pathlib.Path(tmp) / "prefix.vhma"
                cut.write_bytes(data[:end])
                p = vhma.open(cut)
                for level in LEVELS[:LEVELS.index(held) + 1]:
                    np.testing.assert_array_equal(p.frames(level=level), expected[f"frames_{level}"])
                for level in LEVELS[LEVELS.index(held) + 1:]:
                    try:
                        p.frames(level=level)
                    except vhma.TruncatedError:
                        pass
                    else:
                        raise AssertionError(f"{name}: a {held} prefix decoded the {level} level")
        print(f"{name}: {len(data)} bytes, harmonic end {harmonic_end}, model end {model_end}, "
              f"{f.info().get('layout', '?')}")


if __name__ == "__main__":
    main()

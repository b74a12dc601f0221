"""`vhma remux`: the other chunk layout without re-encoding, the same frames, damaged files refused."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

import vhma
from vhma.cage.boxes import box_cage
from vhma.cli.main import main
from vhma.decode import VhmaFile
from vhma.encoder.pipeline import encode_bytes
from vhma.errors import CorruptDataError, InvalidInputError
from vhma.format.container import read_container
from vhma.reconstruct import LEVELS
from vhma.remux import remux
from vhma.synthetic import bending_tube

VECTORS = Path(__file__).resolve().parent.parent / "format_spec" / "vectors"
TUBE_CAGE = box_cage(np.array([-1.5, -1.5, -0.5]), np.array([1.5, 1.5, 2.5]), 2)
CASES = {
    "model": {"max_error": "0.05%", "residual_model": 2},
    "low-rank": {"max_error": "0.05%", "coefficient_model": "low-rank"},
    "no-residuals": {"residuals": False},
    "external": {"max_error": "0.1%", "external_reference": True},
}


def _bytes(**options) -> bytes:
    out = encode_bytes(bending_tube(n_frames=20, rings=8, segments=8), cage=TUBE_CAGE, frames_per_group=8,
                       **options)
    return next(x for x in out if isinstance(x, bytes))


@pytest.mark.parametrize("case", sorted(CASES))
def test_remux_is_the_encoders_other_layout_byte_for_byte(case):
    plain, progressive = _bytes(**CASES[case]), _bytes(progressive=True, **CASES[case])
    assert remux(plain, level_order=True) == progressive
    assert remux(progressive, level_order=False) == plain
    assert remux(plain, level_order=False) == plain  # already in that layout: unchanged


def test_every_vector_remuxes_to_the_same_frames_at_every_level():
    for path in sorted(VECTORS.glob("*.vhma")):
        data = path.read_bytes()
        whole = VhmaFile(data)
        if whole.reference_method == "external":
            continue  # decoding needs the reference; the layout does not (test above)
        for level_order in (True, False):
            other = VhmaFile(remux(data, level_order))
            assert other.header.level_ordered == level_order, path.name
            geometric = whole.version >= (1, 5)  # a geometric RBAS keeps the file at 1.5 in both layouts
            harmonic = whole.version >= (1, 6)  # harmonic weights: 1.6 in group order, none by level
            floor = (1, 4) if level_order else (1, 3)  # 1.0-1.2 gain checks
            want = (1, 6) if harmonic and not level_order else (1, 5) if geometric else floor
            assert other.version == want, path.name
            for level in LEVELS:
                same = np.array_equal(other.frames(level=level), whole.frames(level=level))
                # by level, a file's harmonic weights go: its harmonic level becomes the rest pose's
                assert same != (harmonic and level_order and level == "harmonic"), (path.name, level)


def test_damaged_groups_and_prefixes_are_refused():
    data = _bytes(max_error="0.05%", residual_model=2, progressive=True)
    chunks = read_container(data)[1]
    fres = next(c for c in chunks if c.type == "FRES")
    payload = fres.payload[:-4] + struct.pack("<I", struct.unpack("<I", fres.payload[-4:])[0] ^ 1)
    crc = zlib.crc32(payload, zlib.crc32(b"FRES"))
    framed = b"FRES" + struct.pack("<I", len(payload)) + payload + struct.pack("<I", crc)
    damaged = data[:fres.offset] + framed + data[fres.offset + 12 + len(payload):]
    with pytest.raises(CorruptDataError, match="residual check"):
        remux(damaged, level_order=False)
    prefix = data[:VhmaFile(data).level_ends[0]]
    with pytest.raises(InvalidInputError, match="level prefix"):
        remux(prefix, level_order=False)


def test_cli_remux(tmp_path, capsys):
    src = tmp_path / "tube.vhma"
    src.write_bytes(_bytes(max_error="0.05%"))
    out = tmp_path / "tube-progressive.vhma"
    assert main(["remux", str(src), "-o", str(out), "--progressive"]) == 0
    assert "level-ordered (format 1.4)" in capsys.readouterr().out
    assert vhma.open(out).header.level_ordered
    assert main(["remux", str(out), "-o", str(tmp_path / "back.vhma"), "--group-order", "-q"]) == 0
    assert (tmp_path / "back.vhma").read_bytes() == src.read_bytes()
    # the input is never replaced; a layout must be named; a damaged input leaves no output
    assert main(["remux", str(src), "-o", str(src), "--progressive"]) == 2
    assert main(["remux", str(src), "-o", str(tmp_path / "x.vhma")]) == 2
    bad = tmp_path / "bad.vhma"
    bad.write_bytes(src.read_bytes()[:-20])
    capsys.readouterr()
    assert main(["remux", str(bad), "-o", str(tmp_path / "y.vhma"), "--progressive"]) == 3
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "y.vhma").exists()

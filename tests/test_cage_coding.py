"""The stored cage: a Draco mesh by default (format 1.2), exact on request, strictly decoded."""

from __future__ import annotations

import struct

import numpy as np
import pytest

import vhma
from vhma.bench.fuzz import mutate_chunk, split_chunks
from vhma.cage.boxes import box_cage
from vhma.decode import VhmaFile
from vhma.encoder.pipeline import encode
from vhma.errors import CorruptDataError
from vhma.format.cage_chunk import CAGE_DRACO
from vhma.synthetic import bending_tube

TUBE_CAGE = box_cage(np.array([-1.5, -1.5, -0.5]), np.array([1.5, 1.5, 2.5]), 3)


@pytest.fixture(scope="module")
def tube():
    return bending_tube(n_frames=6)


def _cage_width(path) -> int:
    _, chunks = split_chunks(path.read_bytes())
    payload = next(p for kind, p in chunks if kind == b"CAGE")
    return payload[8]


def test_draco_cage_is_the_basis_of_the_file(tmp_path, tube):
    report = encode(tube, tmp_path / "d.vhma", max_error="0.05%", cage=TUBE_CAGE)
    exact = encode(tube, tmp_path / "e.vhma", max_error="0.05%", cage=TUBE_CAGE, cage_coding="exact")
    assert _cage_width(tmp_path / "d.vhma") == CAGE_DRACO and _cage_width(tmp_path / "e.vhma") == 4
    assert report.chunk_bytes["CAGE"] < 0.6 * exact.chunk_bytes["CAGE"]
    f, g = vhma.open(tmp_path / "d.vhma"), vhma.open(tmp_path / "e.vhma")
    assert np.array_equal(g.cage.vertices, TUBE_CAGE.vertices) and np.array_equal(g.cage.faces, TUBE_CAGE.faces)
    # the same cage up to Draco's order and 14-bit rounding of its vertices
    assert f.cage.n_vertices == TUBE_CAGE.n_vertices and f.cage.n_faces == TUBE_CAGE.n_faces
    extent = np.ptp(TUBE_CAGE.vertices, axis=0).max()
    gap = np.array([np.linalg.norm(TUBE_CAGE.vertices - v, axis=1).min() for v in f.cage.vertices])
    assert gap.max() <= extent * 2.0**-13
    for h in (f, g):  # the bound holds on every point and the affine map is reproduced by the stored cage
        assert np.linalg.norm(h.frames() - tube.frames, axis=2).max() <= report.max_error_bound
        W_id = h.basis.affine_coefficients(np.eye(3), np.zeros(3))
        assert np.abs(h.basis_matrix @ W_id - h.reference).max() <= 1e-9


def test_hostile_draco_cage_refused(tmp_path, tube):
    encode(tube, tmp_path / "d.vhma", max_error="0.05%", cage=TUBE_CAGE)
    data = (tmp_path / "d.vhma").read_bytes()

    def garbage(payload: bytes) -> bytes:
        n = struct.unpack_from("<I", payload, 9)[0]
        body = bytearray(payload[13:13 + n])
        body[len(body) // 2:] = bytes(len(body) - len(body) // 2)
        return payload[:13] + bytes(body)

    for change in (garbage, lambda p: p[:20], lambda p: p[:9] + struct.pack("<I", 1 << 30) + p[13:]):
        with pytest.raises(CorruptDataError):
            VhmaFile(mutate_chunk(data, "CAGE", change))


def test_unknown_cage_width_refused(tmp_path, tube):
    encode(tube, tmp_path / "d.vhma", max_error="0.05%", cage=TUBE_CAGE)
    data = (tmp_path / "d.vhma").read_bytes()
    with pytest.raises(CorruptDataError, match="vertex width"):
        VhmaFile(mutate_chunk(data, "CAGE", lambda p: p[:8] + bytes([3]) + p[9:]))


def test_qpar_integer_block_round_trip_and_refusals():
    from vhma.format.coefficients import pack_qpar, unpack_qpar
    from vhma.format.integers import encode_ints

    class H:
        n_functions = 300

    exponents = np.repeat([-7, -3, 0, -2], 75)
    packed = pack_qpar(exponents)
    assert len(packed) < 300 and np.array_equal(unpack_qpar(packed, H), exponents)
    noisy = np.random.default_rng(1).integers(-100, 101, 300)
    assert len(pack_qpar(noisy)) == 300 and np.array_equal(unpack_qpar(pack_qpar(noisy), H), noisy)
    with pytest.raises(CorruptDataError, match="after its integer block"):
        unpack_qpar(packed + b"\0", H)
    with pytest.raises(CorruptDataError, match="exponent steps"):
        unpack_qpar(encode_ints(np.full(300, 300)), H)
    with pytest.raises(CorruptDataError, match="exponents outside"):
        unpack_qpar(encode_ints(np.full(300, 1)), H)
    with pytest.raises(CorruptDataError):
        unpack_qpar(packed[:-2], H)


def test_a_cage_with_nearly_coincident_vertices_is_still_draco_coded(tmp_path, tube):
    """Where the coarse quantizations merge two cage vertices (a point a few 1e-6 of the extent from a
    corner), the cage is Draco-coded at a finer one, not stored exact."""
    from vhma.cage.cage import Cage

    V, Fc = TUBE_CAGE.vertices, TUBE_CAGE.faces
    corner = int(np.flatnonzero((V == V.min(axis=0)).all(axis=1))[0])
    face = next(i for i in range(len(Fc)) if corner in Fc[i])
    a, b, c = np.roll(Fc[face], -list(Fc[face]).index(corner))
    p = V[a] + 0.8e-5 * ((V[b] - V[a]) + (V[c] - V[a]))  # inside the face, next to the corner
    n = len(V)
    faces = np.vstack([np.delete(Fc, face, axis=0), [[a, b, n], [b, c, n], [c, a, n]]])
    near = Cage(np.vstack([V, p]), faces)
    report = encode(tube, tmp_path / "n.vhma", max_error="0.05%", cage=near)
    exact = encode(tube, tmp_path / "x.vhma", max_error="0.05%", cage=near, cage_coding="exact")
    assert _cage_width(tmp_path / "n.vhma") == CAGE_DRACO
    assert report.chunk_bytes["CAGE"] < exact.chunk_bytes["CAGE"]
    f = vhma.open(tmp_path / "n.vhma")
    assert f.cage.n_vertices == n + 1
    assert np.linalg.norm(f.frames() - tube.frames, axis=2).max() <= report.max_error_bound

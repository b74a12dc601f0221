"""The encoder's closed-loop reconstruction is the decoder's, bit for bit (one routine: vhma.reconstruct)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import vhma
import vhma.encoder.pipeline as encoder
from vhma.cage.boxes import box_cage
from vhma.reconstruct import Reconstructor
from vhma.synthetic import bending_tube


def _closed_loop_frames(monkeypatch, seq, path, **options) -> np.ndarray:
    """Encode ``seq`` and return the frames the encoder's closed loop reconstructed for the written file."""
    per_stream: list = []
    original_code, original_add = encoder._code_streams, Reconstructor.add_residuals
    original_modelled = Reconstructor.modelled
    current: list = []
    # groups may be coded two at a time: each one's first frame, kept per thread from its modelled
    # positions to its residuals (the same thread), orders them
    group = threading.local()

    def modelled(self, ints, f0, *args, **kwargs):
        group.f0 = f0
        return original_modelled(self, ints, f0, *args, **kwargs)

    def add_residuals(self, out, residuals):
        result = original_add(self, out, residuals)
        current.append((group.f0, result.copy()))
        return result

    def code_streams(*args, **kwargs):
        current.clear()
        streams = original_code(*args, **kwargs)
        per_stream.append((streams, [frames for _, frames in sorted(current, key=lambda c: c[0])]))
        return streams

    chosen: list = []
    original_assemble = encoder._assemble

    def assemble(prep, options_, base_step, exponents, best, bcc):
        coded = original_assemble(prep, options_, base_step, exponents, best, bcc)
        chosen.append((coded.data, next(groups for s, groups in per_stream if s is best)))
        return coded

    monkeypatch.setattr(encoder, "_code_streams", code_streams)
    monkeypatch.setattr(Reconstructor, "add_residuals", add_residuals)
    monkeypatch.setattr(Reconstructor, "modelled", modelled)
    monkeypatch.setattr(encoder, "_assemble", assemble)
    vhma.encode(seq, path, **options)
    written = path.read_bytes()
    groups = next(g for data, g in chosen if data == written)
    return np.concatenate(groups, axis=0)


CAGE = box_cage([-1.0, -0.5, -0.3], [1.0, 0.5, 2.4], 1)


@pytest.mark.parametrize("options", [
    {"max_error": "0.05%", "coefficient_model": "direct", "residual_model": "none"},
    {"max_error": "0.05%", "coefficient_model": "low-rank", "residual_model": "none"},
    {"max_error": "0.02%", "residual_model": 3},
    {"max_error": "0.1%", "residual_lattice": "cube", "coefficient_model": "low-rank", "residual_model": 2},
    {"max_error": "0.05%", "effort": 1},
    {"max_error": "0.05%", "effort": 9},
])
@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_encoder_reconstruction_equals_decoded_frames(options, backend, tmp_path, monkeypatch):
    """On one machine and backend (the margin covers the others), encoder and decoder agree exactly."""
    monkeypatch.setenv("VHMA_BACKEND", backend)
    seq = bending_tube(n_frames=24, rings=8, segments=8)
    path = tmp_path / "r.vhma"
    encoded = _closed_loop_frames(monkeypatch, seq, path, cage=CAGE, frames_per_group=8, **options)
    decoded = vhma.open(path, cache=False).frames()
    assert encoded.shape == decoded.shape
    assert np.array_equal(encoded, decoded)  # bit for bit, not within a margin


def test_reconstructor_direct_is_one_gemm_of_the_coefficients():
    rng = np.random.default_rng(0)
    Phi = rng.standard_normal((50, 12))
    identity = rng.standard_normal((12, 3))
    steps = np.full((12, 1), 0.01)
    k = rng.integers(-50, 50, (5, 12, 3))
    recon = Reconstructor(Phi, identity, steps, residual_step=0.1, bcc=False)
    res = rng.integers(-3, 3, (5, 50, 3))
    out = recon.frames(k, res, 0)
    W = identity + k * steps
    expected = np.einsum("ma,fak->fmk", Phi, W) + res * 0.1
    assert np.allclose(out, expected, rtol=0, atol=1e-12)


def test_a_group_of_one_pose_is_one_product(monkeypatch):
    """Coefficients that do not change within a group (the rest pose's files) cost one frame's product,
    and every frame gets the very same harmonic positions."""
    import vhma.reconstruct as reconstruct

    rng = np.random.default_rng(1)
    Phi = rng.standard_normal((300, 40))
    identity = rng.standard_normal((40, 3))
    steps = np.full((40, 1), 0.01)
    recon = Reconstructor(Phi, identity, steps)
    products = []
    original = reconstruct.harmonic_positions
    monkeypatch.setattr(reconstruct, "harmonic_positions",
                        lambda P, W: (products.append(W.shape[0]), original(P, W))[1])
    still = np.broadcast_to(rng.integers(-50, 50, (1, 40, 3)), (16, 40, 3))
    out = recon.modelled(still, 0)
    assert products == [1]
    assert out.shape == (16, 300, 3) and out.flags.writeable and all(np.array_equal(out[t], out[0]) for t in range(16))
    assert np.allclose(out[0], Phi @ (identity + still[0] * steps), rtol=0, atol=1e-12)
    moving = still.copy()
    moving[3, 0, 0] += 1  # one change: the product of every frame
    assert np.allclose(recon.modelled(moving, 0)[3], Phi @ (identity + moving[3] * steps), rtol=0, atol=1e-12)
    assert products == [1, 16]


def test_kept_harmonic_positions_reconstruct_the_same_bits(monkeypatch):
    """The encoder's codings reuse a direct candidate's harmonic positions from its search: given
    them, ``modelled`` makes no product and returns exactly what it computes without them (the
    residual model's detail added the same way), leaving the kept array as it was."""
    import vhma.reconstruct as reconstruct
    from vhma.format.residual_model import TRAJECTORY_SPACE, ResidualModel

    rng = np.random.default_rng(2)
    Phi = rng.standard_normal((200, 30))
    recon = Reconstructor(Phi, rng.standard_normal((30, 3)), np.full((30, 1), 0.01))
    ints = rng.integers(-40, 40, (6, 30, 3))
    kept = recon.modelled(ints, 0)  # no residual model yet: the harmonic map alone
    recon.residual_model = ResidualModel(0.01, np.array([3, 4]), rng.integers(-9, 9, (6, 3)),
                                         rng.integers(-9, 9, (2, 6, 3)), rng.integers(-9, 9, (200, 2)),
                                         space=TRAJECTORY_SPACE)
    expected = recon.modelled(ints, 0)
    before = kept.copy()
    monkeypatch.setattr(reconstruct, "harmonic_positions", lambda *a: pytest.fail("recomputed"))
    got = recon.modelled(ints, 0, harmonic=kept)
    assert np.array_equal(got, expected) and np.array_equal(kept, before)
    assert not np.array_equal(got, kept)  # the residual model's detail is in it

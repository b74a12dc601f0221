"""The error-feedback quantizer's factorisation: the flipped Cholesky factor is the inverse's."""

from __future__ import annotations

import numpy as np
import pytest

from vhma.encoder.quantize import ErrorFeedback


@pytest.mark.parametrize("a", [1, 7, 200])
def test_the_flipped_factor_is_the_cholesky_factor_of_the_inverse(a):
    """``U`` from the reversed Cholesky factorisation is upper triangular with ``U^T U = H^-1`` and
    agrees with the factor of the explicit inverse to rounding; both round alike."""
    rng = np.random.default_rng(a)
    P = rng.standard_normal((3 * a + 5, a)) * 10.0 ** rng.uniform(-3, 1, a)  # ill-conditioned columns
    G = P.T @ P
    flipped, inverse = ErrorFeedback(G.copy()), ErrorFeedback(G.copy(), factor="inverse")
    U = flipped.U
    assert np.array_equal(U, np.triu(U)) and np.all(np.diag(U) > 0)
    H = G.copy()
    H[np.diag_indices(a)] += 1e-2 * float(np.mean(np.diag(G)))
    assert np.allclose(U.T @ U @ H, np.eye(a), rtol=0, atol=1e-8)
    assert np.abs(U - inverse.U).max() <= 1e-12 * np.abs(inverse.U).max()
    Z = rng.standard_normal((a, 40)) * 30
    assert np.array_equal(flipped.quantize(Z, 16), inverse.quantize(Z, 16))


def test_the_exhaustive_level_keeps_the_explicit_inverse():
    """``of_basis`` (the exhaustive level) still factors the explicit inverse: its files stay as they were."""
    P = np.random.default_rng(0).standard_normal((40, 9))
    assert np.array_equal(ErrorFeedback.of_basis(P).U, ErrorFeedback(P.T @ P, factor="inverse").U)
    with pytest.raises(ValueError):
        ErrorFeedback(P.T @ P, factor="other")

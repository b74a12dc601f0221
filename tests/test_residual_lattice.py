"""The residual lattice: :func:`bcc_quantize` gives a nearest body-centred cubic lattice point."""

import numpy as np
import pytest

from vhma.encoder.quantize import BCC_COVERING_RADIUS, bcc_quantize
from vhma.format.residuals import bcc_points


def _by_distances(R: np.ndarray, cell: float) -> np.ndarray:
    """The nearest corner or centre by comparing both squared distances (the definition)."""
    x = np.asarray(R, dtype=np.float64) / cell
    corner = np.rint(x)
    centre = np.floor(x) + 0.5
    d_corner = ((x - corner) ** 2).sum(axis=-1)
    d_centre = ((x - centre) ** 2).sum(axis=-1)
    v = (2.0 * np.where((d_centre < d_corner)[..., None], centre, corner)).astype(np.int64)
    return np.stack([v[..., 1] + v[..., 2], v[..., 0] + v[..., 2], v[..., 0] + v[..., 1]], axis=-1) // 2


def _near_ties(rng, n: int) -> np.ndarray:
    """Vectors whose distances to the nearest integer sum to 3/4 (the tie between a corner and a
    centre), each coordinate then moved by a few ulps either way."""
    g1 = rng.uniform(0.0, 0.5, size=4 * n)
    g2 = rng.uniform(0.25, 0.5, size=4 * n)
    g = np.stack([g1, g2, 0.75 - g1 - g2], axis=1)
    g = g[(g[:, 2] >= 0) & (g[:, 2] <= 0.5)][:n]
    base = np.floor(rng.normal(size=g.shape) * rng.choice([1.0, 100.0, 1e5, 1e9], size=(len(g), 1)))
    x = base + rng.choice([-1, 1], size=g.shape) * g
    return x + rng.integers(-4, 5, size=x.shape) * np.spacing(x)


@pytest.mark.parametrize("cell", [1.0, 0.37, 3e-5, 1e6])
def test_bcc_quantize_is_the_nearest_lattice_point_as_the_distances_decide(cell):
    rng = np.random.default_rng(7)
    shapes = [rng.normal(size=(40, 50, 3)) * 10.0 ** rng.uniform(-3, 6) * cell,
              _near_ties(rng, 20000) * cell,
              (np.floor(rng.normal(size=(4000, 3)) * 40) + rng.choice([0.0, 0.25, 0.5, 0.75], size=(4000, 3))) * cell]
    for R in shapes:
        n = bcc_quantize(R, cell)
        assert n.dtype == np.int64 and n.shape == R.shape
        np.testing.assert_array_equal(n, _by_distances(R, cell))
        error = np.linalg.norm(bcc_points(n, cell) - R, axis=-1)
        assert error.max() <= BCC_COVERING_RADIUS * cell * (1 + 1e-9) + 1e-9 * np.abs(R).max()


def test_bcc_quantize_keeps_lattice_points_and_huge_coordinates():
    rng = np.random.default_rng(3)
    n = rng.integers(-10**6, 10**6, size=(500, 3))
    np.testing.assert_array_equal(bcc_quantize(bcc_points(n, 0.5), 0.5), n)
    big = np.array([[2.0**52 + 2, 0.3, 0.3], [2.0**51 + 0.5, -3.5, 0.25], [-(2.0**50), 1.75, 0.75],
                    [2.0**53 + 6, 0.3, 0.3], [2.0**52 + 1, 0.45, 0.4]])
    np.testing.assert_array_equal(bcc_quantize(big, 1.0), _by_distances(big, 1.0))

"""The generated cage's face budget: one face per ten points, fewer at a coarse error bound."""

from __future__ import annotations

import numpy as np
import pytest

import vhma
from vhma.encoder.stages import (
    CAGE_FACES_PER_POINT,
    COARSE_CAGE_BOUND,
    COARSE_CAGE_FLOOR,
    MAX_CAGE_FACES,
    MIN_CAGE_FACES,
    default_cage_faces,
)
from vhma.synthetic import bending_tube


@pytest.mark.parametrize("n_points, expected", [(30, 15), (250, 100), (3030, 303), (8431, 843), (29299, 1000),
                                                (10**6, 1000)])
def test_the_budget_at_usual_bounds_is_one_face_per_ten_points(n_points, expected):
    """One face per ten points, at least 100 (half the points on a tiny shape), at most 1,000."""
    assert (CAGE_FACES_PER_POINT, MIN_CAGE_FACES, MAX_CAGE_FACES) == (0.1, 100, 1000)
    assert default_cage_faces(n_points) == expected
    for bound in (1e-5, 2e-4, 5e-4, COARSE_CAGE_BOUND):
        assert default_cage_faces(n_points, bound) == expected


@pytest.mark.parametrize("n_points", [250, 3030, 8431, 29299])
def test_the_budget_shrinks_with_a_coarser_bound_down_to_its_floor(n_points):
    bounds = np.geomspace(1e-4, 0.2, 40)
    budgets = [default_cage_faces(n_points, float(b)) for b in bounds]
    assert all(a >= b for a, b in zip(budgets, budgets[1:]))  # never more faces for a coarser bound
    full = default_cage_faces(n_points)
    tiny_floor = min(MIN_CAGE_FACES, max(12, n_points // 2))
    assert min(budgets) >= max(tiny_floor, round(COARSE_CAGE_FLOOR * full) - 1)
    if full * COARSE_CAGE_FLOOR > tiny_floor + 1:
        assert budgets[-1] < full  # (where the shape is not at the small shapes' floor)


def test_the_encoder_generates_the_smaller_cage_at_a_coarse_bound(tmp_path):
    seq = bending_tube(n_frames=3, rings=120, segments=24)  # 2,880 points: above the small shapes' floor
    fine = vhma.encode(seq, tmp_path / "fine.vhma", max_error="0.1%")
    coarse = vhma.encode(seq, tmp_path / "coarse.vhma", max_error="2%")
    assert fine.cage_faces <= default_cage_faces(seq.n_points)
    assert coarse.cage_faces <= default_cage_faces(seq.n_points, 0.02) < default_cage_faces(seq.n_points)
    assert coarse.cage_faces < fine.cage_faces
    f = vhma.open(tmp_path / "coarse.vhma")
    assert np.linalg.norm(f.frames() - seq.frames, axis=2).max() <= coarse.max_error_bound

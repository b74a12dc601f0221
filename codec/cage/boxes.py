"""Box cages: an axis-aligned box with gridded sides, and the padded bounding box of a point set."""

from __future__ import annotations

import numpy as np

from vhma.cage.cage import Cage

__all__ = ["box_cage", "bounding_box_cage"]


def box_cage(lo, hi, divisions: int = 3) -> Cage:
    """An axis-aligned box from ``lo`` to ``hi`` whose sides are ``divisions`` x ``divisions`` grids.

    Has ``6 divisions^2 + 2`` vertices and ``12 divisions^2`` faces, outward oriented.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    n = int(divisions)
    if n < 1:
        raise ValueError("divisions must be at least 1")
    grid = np.linspace(0.0, 1.0, n + 1)
    verts: dict[tuple[int, int, int], int] = {}
    V: list[np.ndarray] = []
    F: list[list[int]] = []

    def vid(ijk: tuple[int, int, int]) -> int:
        if ijk not in verts:
            verts[ijk] = len(V)
            V.append(lo + (hi - lo) * np.array([grid[ijk[0]], grid[ijk[1]], grid[ijk[2]]]))
        return verts[ijk]

    # each side: fixed axis, value 0 or n, and two running axes ordered so the normal points outward
    for axis in range(3):
        u_ax, v_ax = [a for a in range(3) if a != axis]
        for side in (0, n):
            for i in range(n):
                for j in range(n):
                    def corner(di: int, dj: int, axis=axis, side=side, u_ax=u_ax, v_ax=v_ax, i=i, j=j) -> int:
                        ijk = [0, 0, 0]
                        ijk[axis] = side
                        ijk[u_ax] = i + di
                        ijk[v_ax] = j + dj
                        return vid(tuple(ijk))

                    q = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)]
                    # (u, v, axis) is right-handed for axis 0 and 2 and left-handed for axis 1
                    outward = (side == n) == (axis != 1)
                    if not outward:
                        q = q[::-1]
                    F += [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
    return Cage(np.asarray(V), np.asarray(F, dtype=np.int64))


def bounding_box_cage(points: np.ndarray, divisions: int = 4) -> Cage:
    """A padded bounding box cage: always encloses ``points``, whatever their shape."""
    points = np.asarray(points, dtype=np.float64)
    lo, hi = points.min(0), points.max(0)
    pad = 0.05 * float(np.linalg.norm(hi - lo)) + 1e-9 * (1.0 + float(np.abs(points).max()))
    return box_cage(lo - pad, hi + pad, divisions)

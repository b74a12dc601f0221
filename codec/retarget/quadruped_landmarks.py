"""Landmark pairs for two quadrupeds from stated rules, with no ground truth and no picking.

The procedure (``vhma landmarks SOURCE --pair TARGET``) computes the same named medial points on both
reference shapes and pairs them by name, so a user confirms a proposal instead of picking points.
Both shapes stand on their lowest points along ``up`` (+y by default), face ``forward`` (+z) and are
roughly symmetric about the plane through their centre across the third axis. Every rule uses only
the reference shape:

* **feet**: the vertices below 5 % of the height are split into the four quadrants (left/right by the
  symmetry plane, front/hind by the middle of their forward extent); each foot is the mean of its
  quadrant's vertices near their median along ``forward``;
* **belly height**: the lowest vertex of the middle strip (within 10 % of the width of the symmetry
  plane) over the middle half of the span between the hind and front feet, above 15 % of the height;
* **legs** (a segment per leg, SDT section 4.2): from each foot upwards, the middle of the vertices in
  thin slabs at 5, 25, 50 and 80 % of the belly height, each slab searched near the previous middle;
* **spine**: middles of cross-sections above the belly at the hind feet, one and two thirds of the
  way to the front feet, and at the front feet;
* **head segment**: from the front of the spine to the frontmost vertex of the middle strip, the
  middles of cross-sections at one and two thirds of the way, each searched near the previous middle;
* **tail segment**: the middle of the rearmost 4 % of the length (tail tip) and of the body above the
  belly 5-12 % of the length behind the hind feet (tail root).

"Middle" is the centre of the points' axis-aligned extent: near the medial axis of a tubular part,
where SDT transfers Jacobians. Points not strictly inside their cage (:func:`pair_quadrupeds` is
given both cages) are dropped in pairs and listed, so the file is always usable.
"""

from __future__ import annotations

import numpy as np

from vhma.basis.harmonic import HarmonicBasis
from vhma.errors import InvalidInputError
from vhma.retarget.landmarks import LandmarkPair, Landmarks, shape_of

__all__ = ["quadruped_points", "pair_quadrupeds", "LEG_FRACTIONS", "FOOT_NAMES"]

#: heights along each leg, as fractions of the belly height
LEG_FRACTIONS = (0.05, 0.25, 0.5, 0.8)
FOOT_NAMES = ("front left", "front right", "hind left", "hind right")


def _mid(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P.min(0) + P.max(0))


def quadruped_points(shape, up: int = 1, forward: int = 2) -> dict[str, np.ndarray]:
    """Named medial points of a quadruped (see the module docstring for the rules).

    Raises
    ------
    InvalidInputError
        When a rule finds no vertices (the shape is not a quadruped standing on its feet along
        ``up`` and facing ``forward``), naming the rule.
    """
    R = shape_of(shape).points
    if up == forward or not {up, forward} <= {0, 1, 2}:
        raise InvalidInputError("up and forward must be two different axes (0, 1, 2)")
    side = 3 - up - forward
    # work in (side, up, forward) coordinates
    X = R[:, [side, up, forward]]
    lo, hi = X.min(0), X.max(0)
    H, L, Wd = hi[1] - lo[1], hi[2] - lo[2], hi[0] - lo[0]
    if min(H, L, Wd) <= 0:
        raise InvalidInputError("the shape is flat along an axis; cannot place quadruped landmarks")
    xc = 0.5 * (lo[0] + hi[0])

    def need(P, what):
        if P.shape[0] == 0:
            raise InvalidInputError(f"quadruped landmarks: no vertices for the {what} (is the shape a quadruped "
                                    "standing on +up and facing +forward?)")
        return P

    low = need(X[X[:, 1] < lo[1] + 0.05 * H], "feet")
    zmid = 0.5 * (low[:, 2].min() + low[:, 2].max())
    feet = {}
    for name, zs, xs in (("front left", 1, 1), ("front right", 1, -1), ("hind left", -1, 1), ("hind right", -1, -1)):
        sel = need(low[(np.sign(low[:, 0] - xc) == xs) & (np.sign(low[:, 2] - zmid) == zs)], f"{name} foot")
        zc = np.median(sel[:, 2])
        feet[name] = sel[np.abs(sel[:, 2] - zc) < 0.15 * L].mean(0)
    z_hind = 0.5 * (feet["hind left"][2] + feet["hind right"][2])
    z_front = 0.5 * (feet["front left"][2] + feet["front right"][2])
    strip = X[(np.abs(X[:, 0] - xc) < 0.1 * Wd)]
    a, b = z_hind + 0.25 * (z_front - z_hind), z_hind + 0.75 * (z_front - z_hind)
    under = need(strip[(strip[:, 2] > min(a, b)) & (strip[:, 2] < max(a, b)) & (strip[:, 1] > lo[1] + 0.15 * H)],
                 "belly")
    belly = float(under[:, 1].min()) - lo[1]
    out: dict[str, np.ndarray] = {}
    slab = 0.03 * belly
    for name, foot in feet.items():
        c = foot.copy()
        for frac in LEG_FRACTIONS:
            y = lo[1] + frac * belly
            m = (np.abs(X[:, 1] - y) < slab) & (np.linalg.norm(X[:, [0, 2]] - c[[0, 2]], axis=1) < 0.12 * L)
            m &= np.sign(X[:, 0] - xc) == np.sign(foot[0] - xc)
            c = _mid(need(X[m], f"{name} leg at {int(frac * 100)} %"))
            out[f"{name} leg {int(frac * 100)}%"] = c
    for u in (0.0, 1 / 3, 2 / 3, 1.0):
        z = z_hind + u * (z_front - z_hind)
        m = (np.abs(X[:, 2] - z) < 0.02 * L) & (X[:, 1] > lo[1] + belly)
        out[f"body {int(round(u * 100))}%"] = _mid(need(X[m], f"spine at {int(round(u * 100))} %"))
    sign = 1.0 if z_front > z_hind else -1.0
    tip = strip[np.argmax(sign * strip[:, 2])]
    c = out["body 100%"]
    start = c.copy()
    for u in (1 / 3, 2 / 3):
        z = start[2] + u * (tip[2] - start[2])
        m = (np.abs(X[:, 2] - z) < 0.02 * L) & (np.linalg.norm(X[:, :2] - c[:2], axis=1) < 0.25 * L)
        m &= np.abs(X[:, 0] - xc) < 0.25 * Wd
        c = _mid(need(X[m], f"head segment at {int(round(u * 100))} %"))
        out[f"head {int(round(u * 100))}%"] = c
    rear = X[X[:, 2] < lo[2] + 0.04 * L] if sign > 0 else X[X[:, 2] > hi[2] - 0.04 * L]
    out["tail tip"] = _mid(need(rear, "tail tip"))
    behind = sign * (z_hind - X[:, 2])
    root = X[(behind > 0.05 * L) & (behind < 0.12 * L) & (X[:, 1] > lo[1] + belly)]
    out["tail root"] = _mid(need(root, "tail root"))
    back = np.empty(3, dtype=np.int64)
    back[[side, up, forward]] = [0, 1, 2]
    return {k: v[back] for k, v in out.items()}


def pair_quadrupeds(source, target, source_cage=None, target_cage=None, up: int = 1, forward: int = 2,
                    anchor: str = "body 33%") -> tuple[Landmarks, list[str]]:
    """Landmarks pairing :func:`quadruped_points` of two shapes by name.

    Pairs with a point not strictly inside its cage (when the cages are given) are dropped.

    Returns
    -------
    (Landmarks, dropped names)
    """
    ps = quadruped_points(source, up, forward)
    pt = quadruped_points(target, up, forward)
    names = [n for n in ps if n in pt]
    keep = np.ones(len(names), bool)
    for cage, pts in ((source_cage, ps), (target_cage, pt)):
        if cage is not None:
            inside = HarmonicBasis(cage).inside(np.array([pts[n] for n in names]), clearance=1e-6 * cage.diagonal)
            keep &= inside
    dropped = [n for n, k in zip(names, keep) if not k]
    names = [n for n, k in zip(names, keep) if k]
    if len(names) < 4:
        raise InvalidInputError(f"only {len(names)} quadruped landmarks lie inside both cages; need at least 4")
    lm = Landmarks(pairs=[LandmarkPair(ps[n].tolist(), pt[n].tolist(), n) for n in names])
    lm.anchor = names.index(anchor) if anchor in names else 0
    return lm, dropped

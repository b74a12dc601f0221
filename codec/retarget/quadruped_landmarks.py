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
* **head segment**: from the front of the spine to the front of the head, the middles of
  cross-sections at one and two thirds of the way, each searched near the previous middle. The front
  of the head is the frontmost middle-strip vertex at or above the head's middle height, the middle of
  the cross-section through the crown (the highest point of the strip's dorsal profile ahead of the
  neck's dip, the dip being the profile's lowest point over the first third of the way from the front
  feet to the front end). The frontmost vertex itself would be an elephant's trunk hanging to the
  ground, and the segment would pair a horse's neck and head with an elephant's head and trunk root;
* **head proportions** (:func:`pair_quadrupeds`): the head pairs are used as they are only when the
  two head segments, each relative to its spine (``body 0%`` to ``body 100%``), differ by at most a
  factor of 1.5 (``NECK_RATIO_LIMIT``). A long neck paired with a short one asks the short one for
  the long one's rotations (a long-necked head turns far more against its rest pose than the
  shoulders do), which the smooth target map can only spread over the whole body. Then only the
  head itself is paired (``head 67%``; the neck point ``head 33%`` is dropped), with the turn
  between the two rest heads as its ``rest_rotation`` (:func:`head_rest_rotation`: the two heads'
  chains, ``head 33%`` to ``head 67%``, one raised and one level), so the target's head turns as the
  source's does from a corresponding rest pose (``head_rotation=False``: both head pairs dropped,
  the head left to the regulariser);
* **tail segment**: the tail tip is the middle of the rearmost 4 % of the length within 3 % of the
  length of its lowest middle-strip vertex (the end of a hanging tail); the tail root is the middle of
  the middle strip above the belly in a thin cross-section 5 % of the length behind the hind feet (the
  rump where the tail leaves it). The middle of the whole rearmost 4 % would be no tail point where
  the tail hangs against the rump (the elephant: it lies in the gap between the two, and the source
  tail's swings would be asked of the rump); the middle of everything above the belly 5-12 % of the
  length behind the hind feet fell outside the horse, between its thighs under the tail.

"Middle" is the centre of the points' axis-aligned extent: near the medial axis of a tubular part,
where SDT transfers Jacobians. Points not strictly inside their cage (:func:`pair_quadrupeds` is
given both cages) are dropped in pairs and listed, so the file is always usable; so is the neck pair
where the proportion rule applies, listed with the two proportions.
"""

from __future__ import annotations

import numpy as np

from vhma.basis.harmonic import HarmonicBasis
from vhma.errors import InvalidInputError
from vhma.retarget.landmarks import LandmarkPair, Landmarks, shape_of

__all__ = ["quadruped_points", "pair_quadrupeds", "neck_ratio", "head_rest_rotation", "LEG_FRACTIONS",
           "FOOT_NAMES", "HEAD_NAMES", "NECK_RATIO_LIMIT"]

#: heights along each leg, as fractions of the belly height
LEG_FRACTIONS = (0.05, 0.25, 0.5, 0.8)
FOOT_NAMES = ("front left", "front right", "hind left", "hind right")
HEAD_NAMES = ("head 33%", "head 67%")
#: head pairs are dropped when one head segment is more than this many times the other, both
#: relative to their spines (:func:`neck_ratio`)
NECK_RATIO_LIMIT = 1.5


def _pct(frac: float) -> str:
    """A leg fraction as it appears in a landmark name: 0.05 -> "5", 0.375 -> "37.5"."""
    return f"{100 * frac:.4g}"


def _mid(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P.min(0) + P.max(0))


def _head_front(X, strip, front_z, y_belly, sign, L, Wd, xc):
    """The front of the head: the frontmost middle-strip vertex at or above the head's middle height.

    The head's middle height is the middle of the cross-section through the crown (the highest point
    of the middle strip's dorsal profile ahead of the neck's dip, the dip being the profile's lowest
    point over the first third of the way from the front feet to the front end). A part hanging below
    the head (an elephant's trunk, a lowered jaw) then does not pull the head segment down to it.
    """
    ahead = strip[sign * (strip[:, 2] - front_z) > 0]
    if ahead.shape[0] == 0:
        return strip[np.argmax(sign * strip[:, 2])]
    d = sign * (ahead[:, 2] - front_z)
    bins = np.floor(d / (0.02 * L)).astype(np.int64)
    prof = np.array([ahead[bins == b][np.argmax(ahead[bins == b][:, 1])] for b in np.unique(bins)])
    dp = sign * (prof[:, 2] - front_z)
    first = prof[dp <= dp.max() / 3]
    dip = first[np.argmin(first[:, 1])]
    rest = prof[sign * (prof[:, 2] - dip[2]) >= 0]
    crown = rest[np.argmax(rest[:, 1])]
    m = (np.abs(X[:, 2] - crown[2]) < 0.02 * L) & (np.abs(X[:, 0] - xc) < 0.25 * Wd) & (X[:, 1] > y_belly)
    y_head = 0.5 * (X[m, 1].min() + X[m, 1].max()) if m.any() else y_belly
    high = strip[strip[:, 1] >= y_head]
    return high[np.argmax(sign * high[:, 2])]


def quadruped_points(shape, up: int = 1, forward: int = 2,
                     leg_fractions: tuple[float, ...] = LEG_FRACTIONS) -> dict[str, np.ndarray]:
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
        for frac in leg_fractions:
            y = lo[1] + frac * belly
            m = (np.abs(X[:, 1] - y) < slab) & (np.linalg.norm(X[:, [0, 2]] - c[[0, 2]], axis=1) < 0.12 * L)
            m &= np.sign(X[:, 0] - xc) == np.sign(foot[0] - xc)
            c = _mid(need(X[m], f"{name} leg at {_pct(frac)} %"))
            out[f"{name} leg {_pct(frac)}%"] = c
    for u in (0.0, 1 / 3, 2 / 3, 1.0):
        z = z_hind + u * (z_front - z_hind)
        m = (np.abs(X[:, 2] - z) < 0.02 * L) & (X[:, 1] > lo[1] + belly)
        out[f"body {int(round(u * 100))}%"] = _mid(need(X[m], f"spine at {int(round(u * 100))} %"))
    sign = 1.0 if z_front > z_hind else -1.0
    tip = _head_front(X, strip, z_front, lo[1] + belly, sign, L, Wd, xc)
    c = out["body 100%"]
    start = c.copy()
    for u in (1 / 3, 2 / 3):
        z = start[2] + u * (tip[2] - start[2])
        m = (np.abs(X[:, 2] - z) < 0.02 * L) & (np.linalg.norm(X[:, :2] - c[:2], axis=1) < 0.25 * L)
        m &= np.abs(X[:, 0] - xc) < 0.25 * Wd
        c = _mid(need(X[m], f"head segment at {int(round(u * 100))} %"))
        out[f"head {int(round(u * 100))}%"] = c
    rear = X[X[:, 2] < lo[2] + 0.04 * L] if sign > 0 else X[X[:, 2] > hi[2] - 0.04 * L]
    rear_strip = rear[np.abs(rear[:, 0] - xc) < 0.1 * Wd]
    end = need(rear_strip, "tail tip")[np.argmin(rear_strip[:, 1])]
    out["tail tip"] = _mid(rear[np.linalg.norm(rear - end, axis=1) < 0.03 * L])
    behind = sign * (z_hind - X[:, 2])
    root = X[(np.abs(behind - 0.05 * L) < 0.01 * L) & (X[:, 1] > lo[1] + belly) & (np.abs(X[:, 0] - xc) < 0.1 * Wd)]
    out["tail root"] = _mid(need(root, "tail root"))
    back = np.empty(3, dtype=np.int64)
    back[[side, up, forward]] = [0, 1, 2]
    return {k: v[back] for k, v in out.items()}


def neck_ratio(points: dict[str, np.ndarray]) -> float:
    """Length of the head segment (front of the spine to ``head 67%``) over the spine's length."""
    spine = np.linalg.norm(points["body 100%"] - points["body 0%"])
    return float(np.linalg.norm(points["head 67%"] - points["body 100%"]) / max(spine, 1e-300))


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the direction of ``a`` to that of ``b`` (3x3)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        # half turn about any axis perpendicular to a
        u = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
        u /= np.linalg.norm(u)
        return 2.0 * np.outer(u, u) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def head_rest_rotation(source_points: dict[str, np.ndarray], target_points: dict[str, np.ndarray]) -> np.ndarray:
    """Rest-pose offset of the heads: the rotation ``C`` taking the target's head direction to the source's.

    Deformation transfer assumes the two reference poses correspond; a horse holds its head up (its
    head chain, ``head 33%`` to ``head 67%``, rises steeply) where an elephant's is about level, so
    the horse's head Jacobians ``J`` measure turns from a raised head. ``J @ C`` (``C`` first turns the
    target's rest head into the source's rest orientation) is the head Jacobian relative to a
    corresponding rest pose. Uses only the two rest shapes' landmark chains; :func:`pair_quadrupeds`
    stores it as the head pair's ``rest_rotation`` when the head proportions differ.
    """
    d_s = source_points["head 67%"] - source_points["head 33%"]
    d_t = target_points["head 67%"] - target_points["head 33%"]
    return _turn(d_t, d_s)


def pair_quadrupeds(source, target, source_cage=None, target_cage=None, up: int = 1, forward: int = 2,
                    anchor: str = "body 33%", leg_fractions: tuple[float, ...] = LEG_FRACTIONS,
                    max_neck_ratio: float = NECK_RATIO_LIMIT,
                    head_rotation: bool = True) -> tuple[Landmarks, list[str]]:
    """Landmarks pairing :func:`quadruped_points` of two shapes by name.

    Pairs with a point not strictly inside its cage (when the cages are given) are dropped. When
    :func:`neck_ratio` of the two shapes differ by more than ``max_neck_ratio``, the neck pair
    (``head 33%``) is dropped and the head pair (``head 67%``) carries :func:`head_rest_rotation` as
    its ``rest_rotation`` (``head_rotation=False``: both are dropped).

    Returns
    -------
    (Landmarks, dropped names)
    """
    ps = quadruped_points(source, up, forward, leg_fractions)
    pt = quadruped_points(target, up, forward, leg_fractions)
    names = [n for n in ps if n in pt]
    dropped_head = []
    rotations: dict[str, np.ndarray] = {}
    rs, rt = neck_ratio(ps), neck_ratio(pt)
    if max(rs, rt) > max_neck_ratio * min(rs, rt):
        gone = HEAD_NAMES[:1] if head_rotation else HEAD_NAMES
        dropped_head = [f"{n} (head segments {rs:.2f} and {rt:.2f} of the spine)" for n in gone]
        if head_rotation:
            rotations[HEAD_NAMES[1]] = head_rest_rotation(ps, pt)
        names = [n for n in names if n not in gone]
    keep = np.ones(len(names), bool)
    for cage, pts in ((source_cage, ps), (target_cage, pt)):
        if cage is not None:
            inside = HarmonicBasis(cage).inside(np.array([pts[n] for n in names]), clearance=1e-6 * cage.diagonal)
            keep &= inside
    dropped = dropped_head + [f"{n} (outside a cage)" for n, k in zip(names, keep) if not k]
    names = [n for n, k in zip(names, keep) if k]
    if len(names) < 4:
        raise InvalidInputError(f"only {len(names)} quadruped landmarks lie inside both cages; need at least 4")
    lm = Landmarks(pairs=[LandmarkPair(ps[n].tolist(), pt[n].tolist(), n,
                                       rest_rotation=rotations[n].tolist() if n in rotations else None)
                          for n in names])
    lm.anchor = names.index(anchor) if anchor in names else 0
    return lm, dropped

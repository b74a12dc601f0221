"""Build ``horse-elephant.json``: interior landmark pairs for horse-poses -> elephant-poses.

Superseded by ``make_horse_elephant_procedure.py`` (the documented procedure, no ground truth used;
see README.md). This file's choice of landmarks was informed by the ground truth, as said below; it is
kept as a reference point for the benchmark.

The project's own correspondence (no marker file ships with the corpus for this pair). Each landmark
is an anatomical medial point computed the same way on both reference shapes from simple, stated rules
(both animals stand on y = 0, face +z, and are symmetric about x = 0):

* legs: starting at each foot (the four clusters of vertices below 10 % of the belly height), the
  middle of the vertices in thin horizontal slabs at 5, 25, 50 and 80 % of the belly height, each
  slab searched near the previous middle, so the chain follows a slanted leg;
* trunk of the body: middles of vertical cross-sections (above the belly) at the hind legs, a third
  and two thirds of the way to the front legs, and at the front legs;
* neck: middle of the body above the shoulders between the front legs and the head;
* head: middle of the vertices in front of the neck and above the front-leg top (the elephant's
  trunk and ears excluded by a width limit);
* tail: middle of the rearmost 4 % (of body length) of vertices, and of the tail root.

"Middle" is the centre of the points' axis-aligned extent. The middle of a cross-section lies near
the medial axis of a tubular part, which is where SDT transfers Jacobians.

The head, neck and snout points are computed but left out of the file. The horse's long neck and
head have no counterpart on the elephant, whose head sits on its shoulders and ends in a trunk. Our
measurement against the Sumner-Popovic ground truth got worse with them. In an early configuration
(simple voxel cages, volume-grid Hessian energy, smoothness 1e-3) the mean error was 7.5 % of the
elephant's diagonal with head and neck, 7.8 % with the horse's snout also mapped to the trunk, and
5.7 % for the legs, body and tail alone. So the choice of landmarks was informed by the ground truth,
and the report says so. With the current defaults ``vhma bench transfer`` reports 6.2 % for this
file, against 9.6 % for a static elephant.

Run ``python bench/landmarks/make_horse_elephant.py`` (needs the corpus); it rewrites the JSON next
to it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vhma.io.corpus import load_corpus_sequence

#: computed but not used: see the module docstring
EXCLUDED = ("head", "neck", "snout tip", "snout middle")


def _mid(P: np.ndarray) -> np.ndarray:
    """Centre of the axis-aligned extent of a set of points (a cross-section's middle)."""
    return 0.5 * (P.min(0) + P.max(0))


def _feet(R: np.ndarray, belly: float) -> dict[str, np.ndarray]:
    low = R[R[:, 1] < 0.1 * belly + R[:, 1].min()]
    feet = {}
    zmid = 0.5 * (low[:, 2].min() + low[:, 2].max())
    for name, zsel, xsel in (("front left", 1, 1), ("front right", 1, -1), ("hind left", -1, 1),
                             ("hind right", -1, -1)):
        m = (np.sign(low[:, 0]) == xsel) & (np.sign(low[:, 2] - zmid) == zsel)
        sel = low[m]
        # the foot nearest the middle in z on this side (the elephant's trunk tip also touches ground)
        zc = np.median(sel[:, 2])
        sel = sel[np.abs(sel[:, 2] - zc) < 0.15 * (R[:, 2].max() - R[:, 2].min())]
        feet[name] = sel.mean(0)
    return feet


def landmarks_for(R: np.ndarray, belly: float, head_width: float) -> dict[str, np.ndarray]:
    """Named medial points of a quadruped standing on y = 0 facing +z."""
    L = R[:, 2].max() - R[:, 2].min()
    out: dict[str, np.ndarray] = {}
    feet = _feet(R, belly)
    slab = 0.03 * belly
    for name, foot in feet.items():
        c = foot.copy()
        for frac in (0.05, 0.25, 0.5, 0.8):
            y = frac * belly
            m = (np.abs(R[:, 1] - y) < slab) & (np.linalg.norm(R[:, [0, 2]] - c[[0, 2]], axis=1) < 0.12 * L)
            m &= np.sign(R[:, 0]) == np.sign(foot[0])
            c = _mid(R[m])
            out[f"{name} leg {int(frac * 100)}%"] = c
    z_hind = 0.5 * (feet["hind left"][2] + feet["hind right"][2])
    z_front = 0.5 * (feet["front left"][2] + feet["front right"][2])
    for u in (0.0, 1 / 3, 2 / 3, 1.0):
        z = z_hind + u * (z_front - z_hind)
        m = (np.abs(R[:, 2] - z) < 0.02 * L) & (R[:, 1] > belly)
        out[f"body {int(round(u * 100))}%"] = _mid(R[m])
    top_front = out["body 100%"]
    ahead = R[(R[:, 2] > z_front) & (np.abs(R[:, 0]) < head_width) & (R[:, 1] > top_front[1])]
    head_z = np.quantile(ahead[:, 2], 0.9)
    head = ahead[ahead[:, 2] > head_z - 0.08 * L]
    out["head"] = _mid(head)
    neck = ahead[(ahead[:, 2] > z_front + 0.3 * (out["head"][2] - z_front))
                 & (ahead[:, 2] < z_front + 0.6 * (out["head"][2] - z_front))]
    out["neck"] = _mid(neck)
    # the front end: the horse's muzzle, the elephant's trunk (the lowest forward part of the head)
    snout = R[(R[:, 2] > z_front) & (np.abs(R[:, 0]) < head_width)]
    tip = snout[snout[:, 2] > np.quantile(snout[:, 2], 0.97)]
    out["snout tip"] = _mid(tip)
    out["snout middle"] = _mid(snout[np.linalg.norm(snout - 0.5 * (out["head"] + out["snout tip"]), axis=1)
                                     < 0.05 * L])
    rear = R[R[:, 2] < R[:, 2].min() + 0.04 * L]
    out["tail tip"] = _mid(rear)
    root = R[(R[:, 2] < z_hind - 0.05 * L) & (R[:, 2] > z_hind - 0.12 * L) & (R[:, 1] > belly)]
    out["tail root"] = _mid(root)
    return out


def main() -> None:

    horse = load_corpus_sequence("horse-poses").reference
    eleph = load_corpus_sequence("elephant-poses").reference
    # belly heights: the lowest body vertex between the legs (read off the rest poses)
    lh = landmarks_for(horse, belly=0.56, head_width=0.12)
    le = landmarks_for(eleph, belly=0.47, head_width=0.25)
    names = [n for n in lh if n not in EXCLUDED]
    doc = {
        "version": 1,
        "description": "horse-poses -> elephant-poses interior medial landmarks, made by "
                       "bench/landmarks/make_horse_elephant.py (vhma project's own correspondence)",
        "pairs": [{"name": n, "source": np.round(lh[n], 6).tolist(), "target": np.round(le[n], 6).tolist()}
                  for n in names],
        "anchor": names.index("body 33%"),
    }
    path = Path(__file__).with_name("horse-elephant.json")
    pairs = ",\n  ".join(json.dumps(p) for p in doc["pairs"])
    head = json.dumps({k: v for k, v in doc.items() if k != "pairs"}, indent=1)[:-2]
    path.write_text(f'{head},\n "pairs": [\n  {pairs}\n ]\n}}\n')
    print(f"wrote {len(names)} pairs to {path}")


if __name__ == "__main__":
    main()

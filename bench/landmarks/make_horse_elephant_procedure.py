"""Build ``horse-elephant-procedure.json`` by the documented quadruped procedure alone.

No ground-truth pose is read: only the two reference shapes (``horse-poses`` and ``elephant-poses``
rest poses) and the two cages ``vhma bench transfer`` generates for them (pairs outside a cage are
dropped). The procedure is :mod:`vhma.retarget.quadruped_landmarks` (README.md here), the same one
``vhma landmarks HORSE --pair ELEPHANT`` runs. It supersedes ``make_horse_elephant.py``, whose
choice of landmarks was informed by the ground truth.

Run ``python bench/landmarks/make_horse_elephant_procedure.py [CAGE_DIR]`` (needs the corpus; with
``CAGE_DIR`` the cages cached by ``vhma bench transfer --cage-cache CAGE_DIR`` are used, else they are
generated); it rewrites the JSON next to it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import vhma
from vhma.cage.policy import choose_cage
from vhma.io.corpus import load_corpus_sequence
from vhma.retarget.quadruped_landmarks import pair_quadrupeds


def main() -> None:
    horse = load_corpus_sequence("horse-poses")
    eleph = load_corpus_sequence("elephant-poses")
    horse, eleph = (s.replace(frames=s.reference[None]) for s in (horse, eleph))  # the rest poses only
    cages = []
    for name, seq in (("horse-poses", horse), ("elephant-poses", eleph)):
        cached = Path(sys.argv[1]) / f"{name}-500.obj" if len(sys.argv) > 1 else None
        cages.append(vhma.Cage.load(cached) if cached and cached.is_file() else choose_cage(seq, 500).cage)
    lm, dropped = pair_quadrupeds(horse, eleph, cages[0], cages[1])
    path = Path(__file__).with_name("horse-elephant-procedure.json")
    lm.save(path)
    note = f" (dropped: {', '.join(dropped)})" if dropped else ""
    print(f"wrote {lm.n_pairs} pairs to {path}{note}")


if __name__ == "__main__":
    main()

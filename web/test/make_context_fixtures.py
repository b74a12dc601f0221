"""Write context blocks coded by the reference encoder (constriction) for the JS decoder's tests.

Run from the repository root: ``.venv/bin/python web/test/make_context_fixtures.py``; writes
``web/test/fixtures/context-blocks.json`` (small: a few hundred values per case).
"""

import json
import pathlib

import numpy as np

from vhma.context_coding import chain_neighbours, encode_rows
from vhma.entropy import encode_ints


def main() -> None:
    rng = np.random.default_rng(7)
    cases = []
    for case in range(24):
        n = int(rng.integers(1, 200))
        c = int(rng.integers(1, 5))
        scale = float(10.0 ** rng.uniform(-1, 6))
        v = np.round(rng.laplace(0, scale, size=(n, c))).astype(np.int64)
        if case % 5 == 0:
            v[rng.random(v.shape) < 0.8] = 0
        if case == 3:
            v[:] = 0
        if case == 4:
            v[0, 0] = (1 << 51) + 12345
        kind = ("none", "chain", "random")[case % 3]
        if kind == "none":
            nb = None
        elif kind == "chain":
            nb = chain_neighbours(n)
        else:
            lists = [sorted(set(rng.integers(0, i, size=min(i, 3)).tolist()), reverse=True) if i else []
                     for i in range(n)]
            ptr = np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int64)
            idx = np.array([j for x in lists for j in x], dtype=np.int64)
            nb = (ptr, idx)
        block = encode_rows(v, nb)
        cases.append({"n": n, "c": c, "ptr": None if nb is None else nb[0].tolist(),
                      "idx": None if nb is None else nb[1].tolist(), "values": v.reshape(-1).tolist(),
                      "block": block.hex()})
    ints = []
    for _ in range(6):
        count = int(rng.integers(256, 3000))
        v = np.where(rng.random(count) < 0.9, 0, rng.integers(-40, 40, size=count)).astype(np.int64)
        block = encode_ints(v)
        ints.append({"values": v.tolist(), "block": block.hex(), "layout": block[1]})
    out = pathlib.Path(__file__).parent / "fixtures" / "context-blocks.json"
    out.write_text(json.dumps({"rows": cases, "ints": ints}))


if __name__ == "__main__":
    main()

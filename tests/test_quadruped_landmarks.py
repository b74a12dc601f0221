"""The quadruped landmark procedure's head rules (issue 19): head front and head proportions."""

from __future__ import annotations

import numpy as np

from vhma.retarget.quadruped_landmarks import (
    HEAD_NAMES,
    head_rest_rotation,
    neck_ratio,
    pair_quadrupeds,
    quadruped_points,
)


def _box_points(lo, hi, step=0.02):
    axes = [np.linspace(lo[d], hi[d], int(np.ceil((hi[d] - lo[d]) / step)) + 1) for d in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inner = np.all((g > np.asarray(lo) + 1e-9) & (g < np.asarray(hi) - 1e-9), axis=1)
    return g[~inner]


def _animal(head_end=0.8, trunk=False):
    """A box animal on y = 0 facing +z: body, four legs, neck/head to ``head_end``, tail, maybe a trunk."""
    parts = [([-0.2, 0.5, -0.5], [0.2, 0.8, 0.5])]
    for x in (-0.15, 0.1):
        for z in (-0.45, 0.35):
            parts.append(([x, 0.0, z], [x + 0.05, 0.5, z + 0.08]))
    parts.append(([-0.05, 0.7, 0.5], [0.05, 0.9, head_end]))
    parts.append(([-0.02, 0.6, -0.7], [0.02, 0.66, -0.5]))
    if trunk:  # hangs from the front of the head nearly to the ground, and reaches further forward
        parts.append(([-0.03, 0.1, head_end - 0.05], [0.03, 0.65, head_end + 0.1]))
    P = np.vstack([_box_points(lo, hi) for lo, hi in parts])
    return P + np.random.default_rng(3).uniform(-1e-3, 1e-3, P.shape)


def test_head_segment_ends_at_the_head_not_at_a_hanging_trunk():
    pts = quadruped_points(_animal(trunk=True))
    for name in HEAD_NAMES:
        assert 0.7 <= pts[name][1] <= 0.9, (name, pts[name])  # in the head box's height, not down the trunk
        assert pts[name][2] <= 0.8 + 1e-6
    plain = quadruped_points(_animal())
    assert np.linalg.norm(pts["head 67%"] - plain["head 67%"]) < 0.1


def test_head_pairs_when_the_head_proportions_differ():
    """The neck pair is dropped and the head pair carries the rest heads' turn (or both are dropped)."""
    short, long = _animal(), _animal(head_end=1.4)
    ps, pt = quadruped_points(long), quadruped_points(short)
    assert neck_ratio(ps) > 1.5 * neck_ratio(pt)
    lm, dropped = pair_quadrupeds(long, short)
    by_name = {p.name: p for p in lm.pairs}
    assert HEAD_NAMES[0] not in by_name and HEAD_NAMES[1] in by_name
    C = np.asarray(by_name[HEAD_NAMES[1]].rest_rotation)
    assert np.allclose(C, head_rest_rotation(ps, pt)) and np.allclose(C @ C.T, np.eye(3))
    assert all(p.rest_rotation is None for p in lm.pairs if p.name != HEAD_NAMES[1])
    assert [d.split(" (")[0] for d in dropped] == [HEAD_NAMES[0]] and "of the spine" in dropped[0]
    assert lm.pairs[lm.anchor].name == "body 33%"
    lm, dropped = pair_quadrupeds(long, short, head_rotation=False)
    assert not set(HEAD_NAMES) & {p.name for p in lm.pairs}
    assert [d.split(" (")[0] for d in dropped] == list(HEAD_NAMES)
    lm, dropped = pair_quadrupeds(short, 1.7 * short)  # same proportions: kept, no rotation
    assert not dropped and set(HEAD_NAMES) <= {p.name for p in lm.pairs}
    assert all(p.rest_rotation is None for p in lm.pairs)
    lm, dropped = pair_quadrupeds(long, short, max_neck_ratio=10.0)
    assert not dropped


def test_leg_fractions_name_the_leg_points():
    pts = quadruped_points(_animal(), leg_fractions=(0.1, 0.375, 0.9))
    legs = sorted(n for n in pts if " leg " in n)
    assert len(legs) == 12 and "front left leg 37.5%" in pts and "hind right leg 10%" in pts
    assert pts["front left leg 10%"][1] < pts["front left leg 37.5%"][1] < pts["front left leg 90%"][1]


def test_head_rest_rotation_turns_the_target_head_chain_onto_the_source_one():
    from vhma.retarget.quadruped_landmarks import head_rest_rotation

    src = {"head 33%": np.array([0.0, 1.0, 0.5]), "head 67%": np.array([0.0, 2.0, 1.5])}  # rises 45 degrees
    tgt = {"head 33%": np.array([0.0, 0.8, 0.5]), "head 67%": np.array([0.0, 0.8, 0.9])}  # level
    C = head_rest_rotation(src, tgt)
    np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(C) > 0
    np.testing.assert_allclose(C @ [0.0, 0.0, 1.0], [0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(C @ [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], atol=1e-12)  # about the side axis
    np.testing.assert_allclose(head_rest_rotation(src, src), np.eye(3), atol=1e-12)
    back = {k: v * [1, 1, -1] for k, v in tgt.items()}  # facing the other way: a half turn
    np.testing.assert_allclose(head_rest_rotation(tgt, back) @ [0.0, 0.0, -1.0], [0.0, 0.0, 1.0], atol=1e-12)

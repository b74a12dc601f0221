"""Shared pytest fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def corpus():
    """The shared corpus folder (``../shared/corpus`` or ``$VHMA_CORPUS``); skips the test when absent."""
    from vhma.io.corpus import corpus_dir

    root = corpus_dir()
    if root is None:
        pytest.skip("corpus not found (../shared/corpus or $VHMA_CORPUS): third-party data, not in the repo")
    return root


@pytest.fixture(scope="session")
def transfer_tube(tmp_path_factory):
    """``(seq, source.vhma, target.npz, target cage.obj)``: a bending tube (3 frames) encoded on a box
    cage, its rest pose as a target file and another box cage for it (the files of a ``vhma transfer``)."""
    import vhma
    from vhma.cage.boxes import box_cage
    from vhma.synthetic import bending_tube

    folder = tmp_path_factory.mktemp("transfer-tube")
    seq = bending_tube(n_frames=3)
    src = folder / "tube.vhma"
    vhma.encode(seq, src, cage=box_cage([-0.6, -0.6, -0.3], [0.6, 0.6, 2.3], 2))
    target = folder / "target.npz"
    vhma.save_sequence(seq.replace(frames=seq.reference[None]), target)
    cage = folder / "cage.obj"
    box_cage([-0.45, -0.5, -0.2], [0.5, 0.45, 2.2], 3).save(cage)
    return seq, src, target, cage

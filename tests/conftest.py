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

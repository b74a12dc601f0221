"""The shared benchmark corpus: where it is, and how each of its sequences is loaded.

The corpus (``../shared/corpus`` beside the repository, or ``$VHMA_CORPUS``) is third-party data that is
never copied into the repository; see its README. This module knows each archive's layout (frame folder,
reference mesh) so benchmarks, cage generation and transfer load the same sequences the same way::

    from vhma.io.corpus import corpus_dir, load_corpus_sequence
    if corpus_dir() is not None:
        seq = load_corpus_sequence("horse-gallop")    # 48 x 8431, reference = the horse rest pose
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from ..errors import InvalidInputError
from ..sequence import Sequence

__all__ = ["corpus_dir", "load_corpus_sequence", "corpus_sequences", "CorpusEntry"]


@dataclass(frozen=True)
class CorpusEntry:
    """Where one corpus sequence lives: ``archive`` (relative to the corpus folder), the frame selection
    inside it (``member``: a folder or glob), the reference member (or None: the first frame) and the
    counts the corpus documents (checked by the tests)."""

    archive: str
    member: str
    reference: str | None
    frames: int
    points: int
    description: str


_ENTRIES: dict[str, CorpusEntry] = {
    "horse-gallop": CorpusEntry(
        "horse-gallop/his_horse-gallop.tar.xz", "models/horse-gallop/", "models/horse-gallop.obj",
        48, 8431, "Sumner horse gallop (articulated); reference = horse rest pose"),
    "horse-collapse": CorpusEntry(
        "horse-collapse/his_horse-collapse.tar.xz", "models/horse-collapse/", "models/horse-collapse.obj",
        53, 8431, "Sumner horse collapse (cloth-like); reference == frame 1"),
    "horse-poses": CorpusEntry(
        "horse-poses/his_horse-poses.tar.xz", "models/horse-poses/", "models/horse-poses.obj",
        10, 8431, "Sumner horse poses (deformation-transfer source for elephant-poses)"),
    "elephant-poses": CorpusEntry(
        "elephant-poses/his_elephant-poses.tar.xz", "models/elephant-poses/", "models/elephant-poses.obj",
        10, 42321, "Sumner elephant poses (deformation-transfer target of horse-poses)"),
    "cat-poses": CorpusEntry(
        "cat-poses/sumner_original/cat-poses.tgz", "cat-poses/cat-0*.obj", "cat-poses/cat-reference.obj",
        9, 7207, "Sumner cat poses, original scale (transfer source for lion-poses)"),
    "lion-poses": CorpusEntry(
        "lion-poses/sumner_original/lion-poses.tgz", "lion-poses/lion-0*.obj",
        "lion-poses/lion-reference.obj",
        9, 5000, "Sumner lion poses, original scale (transfer target of cat-poses)"),
    "face-poses": CorpusEntry(
        "face-poses/his_face-poses.tar.xz", "models/face-poses/", "models/face-poses.obj",
        9, 29299, "Sumner face expressions (fine detail; a hard case)"),
    "chicken-crossing": CorpusEntry(
        "chicken-crossing/his_chickenCrossing.tar.xz", "models/chickenCrossing/",
        "models/chickenCrossing.obj",
        400, 3030, "Chicken crossing, classic compression benchmark; reference == frame 1"),
    "cow-elastic-pcow": CorpusEntry(
        "cow-elastic-pcow/his_pcow.tar.xz", "models/pcow/", "models/pcow.obj",
        204, 2904, "Elastic cow, classic compression benchmark; reference == frame 1"),
    "dance-pdance": CorpusEntry(
        "dance-pdance/his_pdance.tar.xz", "models/pdance/", "models/pdance.obj",
        201, 7061, "Dance, classic compression benchmark; reference == frame 1"),
}

#: short names people use, mapped to the corpus folder names
_ALIASES = {"chicken": "chicken-crossing", "cow": "cow-elastic-pcow", "dance": "dance-pdance",
            "pcow": "cow-elastic-pcow", "pdance": "dance-pdance"}


def corpus_dir() -> Path | None:
    """The corpus folder: see :func:`_locate_corpus`."""
    return _locate_corpus()


def _locate_corpus() -> Path | None:
    """The corpus folder: ``$VHMA_CORPUS`` if set, else ``../shared/corpus`` relative to the repository
    (then to the working directory); ``None`` when none exists."""
    env = os.environ.get("VHMA_CORPUS")
    candidates = [Path(env)] if env else []
    repo = Path(__file__).resolve().parents[2]
    candidates += [repo.parent / "shared" / "corpus", Path.cwd().parent / "shared" / "corpus"]
    for c in candidates:
        if c.is_dir():
            return c
    return None


def corpus_sequences() -> dict[str, CorpusEntry]:
    """Every sequence :func:`load_corpus_sequence` knows, by name."""
    return dict(_ENTRIES)


def load_corpus_sequence(name: str, corpus_dir: str | PathLike | None = None) -> Sequence:
    """Load a corpus sequence by name, with its reference pose.

    Parameters
    ----------
    name : str
        One of :func:`corpus_sequences` (``"horse-gallop"``, ``"chicken-crossing"`` ...; ``"chicken"``,
        ``"cow"``, ``"dance"`` also work).
    corpus_dir : str or path-like, optional
        The corpus folder; found with :func:`corpus_dir` when not given.

    Returns
    -------
    Sequence
        Frames in natural file order, the reference mesh's points as ``reference``, triangles as
        ``faces``, fps 30 (the archives state none), and ``metadata["corpus_name"]``.

    Raises
    ------
    InvalidInputError
        Unknown name, no corpus folder, or a missing archive.
    """
    key = _ALIASES.get(name, name)
    entry = _ENTRIES.get(key)
    if entry is None:
        raise InvalidInputError(f"unknown corpus sequence '{name}'; known: {', '.join(sorted(_ENTRIES))}")
    root = Path(corpus_dir) if corpus_dir is not None else _locate_corpus()
    if root is None:
        raise InvalidInputError("corpus not found: set VHMA_CORPUS or place it at ../shared/corpus")
    archive = root / entry.archive
    if not archive.is_file():
        raise InvalidInputError(f"corpus archive missing: {archive}")
    from .obj import read_obj_sequence

    seq = read_obj_sequence(archive, member=entry.member,
                            reference=entry.reference if entry.reference else False)
    seq.metadata["corpus_name"] = key
    return seq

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

import numpy as np

from vhma.errors import InvalidInputError
from vhma.io.gltf import read_gltf
from vhma.io.obj import read_obj, read_obj_sequence
from vhma.sequence import Sequence

__all__ = ["corpus_dir", "load_corpus_sequence", "corpus_sequences", "CorpusEntry", "read_dmat"]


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
    #: "obj-archive" (frames in a tar archive), "lbs" (libigl mesh + weights + bone animation baked by
    #: linear blend skinning) or "gltf" (baked at 30 fps; ``member`` names the animation)
    kind: str = "obj-archive"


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
    "elephant-lbs": CorpusEntry(
        "elephant-lbs-libigl/elephant.obj", "", None,
        457, 6034, "libigl elephant, 24-bone animation baked by linear blend skinning; reference = rest",
        kind="lbs"),
    "cesium-man": CorpusEntry(
        "gltf-skinned/CesiumMan.glb", "", None,
        61, 3273, "Khronos CesiumMan walk cycle (glTF skin), 2 s baked at 30 fps", kind="gltf"),
}

#: short names people use, mapped to the corpus folder names
_ALIASES = {"chicken": "chicken-crossing", "cow": "cow-elastic-pcow", "dance": "dance-pdance",
            "pcow": "cow-elastic-pcow", "pdance": "dance-pdance"}


def corpus_dir() -> Path | None:
    """The corpus folder: see :func:`_locate_corpus`."""
    return _locate_corpus()


def _locate_corpus() -> Path | None:
    """The corpus folder: ``$VHMA_CORPUS`` if set (None when it is not a folder), else
    ``../shared/corpus`` relative to the repository, then to the working directory; else ``None``."""
    env = os.environ.get("VHMA_CORPUS")
    if env:  # an explicit setting wins, even when it names nothing (tests run "without corpus" so)
        return Path(env) if Path(env).is_dir() else None
    repo = Path(__file__).resolve().parents[2]
    candidates = [repo.parent / "shared" / "corpus", Path.cwd().parent / "shared" / "corpus"]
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
    if entry.kind == "lbs":
        seq = _bake_libigl_lbs(archive)
    elif entry.kind == "gltf":

        seq = read_gltf(archive, animation=entry.member or None, fps=30.0)
    else:

        seq = read_obj_sequence(archive, member=entry.member,
                                reference=entry.reference if entry.reference else False)
    seq.metadata["corpus_name"] = key
    return seq


def read_dmat(path: str | PathLike) -> np.ndarray:
    """A libigl ``.dmat`` matrix (ASCII, or binary after a ``0 0`` line), column-major on disk."""
    raw = Path(path).read_bytes()
    first = raw.find(b"\n")
    head = raw[:first].split()
    try:
        if head == [b"0", b"0"]:
            second = raw.find(b"\n", first + 1)
            cols, rows = (int(v) for v in raw[first + 1 : second].split())
            if len(raw) - (second + 1) != 8 * cols * rows:
                raise ValueError("size")
            data = np.frombuffer(raw, "<f8", count=cols * rows, offset=second + 1)
        else:
            cols, rows = (int(v) for v in head)
            data = np.array(raw[first + 1 :].split(), dtype=np.float64)
            if data.size != cols * rows:
                raise ValueError("size")
    except ValueError:
        raise InvalidInputError(f"{Path(path).name}: malformed .dmat") from None
    return data.reshape(cols, rows).T


def _bake_libigl_lbs(mesh_path: Path) -> Sequence:
    """libigl's elephant: ``v' = sum_j w_ij [v 1] T_j(f)`` with T_j the 4x3 affine of bone j."""

    folder = mesh_path.parent
    rest = read_obj(mesh_path)
    weights = read_dmat(folder / "elephant-weights.dmat")  # (m, bones)
    anim = read_dmat(folder / "elephant-anim.dmat")  # (4 * bones * 3, F): column f = (4 bones, 3) stacked
    m, bones = weights.shape
    if m != rest.n_points or anim.shape[0] != 12 * bones:
        raise InvalidInputError(f"{folder.name}: weights {weights.shape} / animation {anim.shape} do not fit "
                                f"{rest.n_points} points")
    n_frames = anim.shape[1]
    transforms = anim.T.reshape(n_frames, 3, 4 * bones).transpose(0, 2, 1).reshape(n_frames, bones, 4, 3)
    homogeneous = np.column_stack([rest.reference, np.ones(m)])
    # sum_j w_nj sum_k h_nk T_fjkc as one matrix product: (m, bones*4) @ (bones*4, F*3)
    lifted = (weights[:, :, None] * homogeneous[:, None, :]).reshape(m, bones * 4)
    stacked = transforms.transpose(1, 2, 0, 3).reshape(bones * 4, n_frames * 3)
    frames = (lifted @ stacked).reshape(m, n_frames, 3).transpose(1, 0, 2).copy()
    return Sequence(frames=frames, reference=rest.reference, faces=rest.faces, fps=30.0,
                    metadata={"source": str(folder)})

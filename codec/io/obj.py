"""OBJ (and OFF) frame sequences: a folder, a glob pattern or a tar archive of mesh files, one per frame.

Where the frames come from
--------------------------
``load_sequence(path)`` accepts

* a folder: every ``.obj`` (or ``.off``) file in it is a frame;
* a glob pattern: ``"anim/frame_*.obj"``;
* a tar archive (``.tar``, ``.tar.gz``/``.tgz``, ``.tar.xz``, ``.tar.bz2``), read in place with
  :mod:`tarfile` in a single streaming pass (nothing is unpacked to disk);
* a path *into* an archive, as a glob: ``"his_horse-gallop.tar.xz/models/horse-gallop/*.obj"``
  (the part up to the archive file name is the archive; the rest is matched against member names),
  or the ``member=`` option (a member folder ``"models/horse-gallop/"`` or a glob
  ``"cat-poses/cat-0*.obj"``). A direct call also takes ``"archive.tar.xz#models/horse-gallop/"``.

Frames are ordered by *natural* sort of their names (``2.obj`` before ``10.obj``). Without ``member=``,
an archive's frames are the mesh files of the folder that holds the most of them.

The reference (rest) pose
-------------------------
``reference=`` names a mesh file on disk, a member of the archive, or gives an (m, 3) array. When it is
not given, a file in the frame folder whose stem is ``reference`` or ends in ``-reference`` /
``_reference`` (Sumner's ``cat-reference.obj``; this writer's ``reference.obj``) is the reference and
not a frame; in an archive, a mesh ``<folder>.obj`` beside the frame folder (the layout of the
Hyperspectral-Inverse-Skinning archives: ``models/horse-gallop.obj`` next to
``models/horse-gallop/0001.obj``) is the reference. Otherwise the first frame is. The choice is recorded
in ``Sequence.metadata["reference_source"]``.

From the command line, point ``vhma encode`` at the archive (auto-detection as above) or at a glob into
it, quoted so the shell leaves it alone::

    vhma encode his_horse-gallop.tar.xz -o horse.vhma
    vhma encode 'cat-poses.tgz/cat-poses/cat-0*.obj' --reference cat-poses.tgz/cat-poses/cat-reference.obj

(``reference=`` accepts ``ARCHIVE/member`` paths too.)

Parsing
-------
Vertices are kept exactly as written: no merging, no reordering, no removal of unreferenced points.
Only ``v`` and ``f`` records are used (``vt``/``vn`` indices in ``f 1/2/3`` are dropped; negative indices
are resolved). Every frame must have the first frame's point count and identical faces; a frame that
differs raises :class:`~vhma.errors.InvalidInputError` naming the frame file. Triangle-only meshes give
``Sequence.faces``. Meshes with quads or n-gons keep every face exactly in ``Sequence.polygons``
(``(indices, offsets)``) and also get a fan triangulation in ``faces`` (polygon ``[a, b, c, d]`` gives
``[a, b, c]``, ``[a, c, d]``) for code that needs triangles; the writer writes ``polygons`` when present.

The writer produces a folder (or, for an archive name such as ``out.tar.xz``, a tar archive holding
a folder) of ``frame_0001.obj`` ... (shortest round-trip ``repr`` coordinates, so
float64 values read back bit for bit) and, when the reference differs from the first frame,
``reference.obj``. It writes ``polygons`` when present, else ``faces``; OBJ cannot hold tetrahedra,
so a tet-only sequence gets its boundary triangles (use ``.npz``, ``.vtu`` or ``.usd`` to keep tets).
"""

from __future__ import annotations

import fnmatch
import glob as globmod
import io
import lzma
import re
import tarfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from os import PathLike
from pathlib import Path, PurePosixPath

import numpy as np

from vhma.errors import InvalidInputError
from vhma.geometry import fan_triangulate, tet_boundary
from vhma.io.atomic import atomic_write
from vhma.io.float_text import parse_float_rows
from vhma.io.registry import load_sequence
from vhma.io.xz_stream import XzReader, is_xz
from vhma.sequence import Sequence

__all__ = [
    "MeshFrame",
    "parse_obj",
    "parse_off",
    "read_mesh_file",
    "read_obj_sequence",
    "read_obj",
    "write_obj_sequence",
    "write_obj",
    "natural_key",
]

_ARCHIVE_EXTS = (".tar", ".tar.gz", ".tgz", ".tar.xz", ".txz", ".tar.bz2", ".tbz2")
_MESH_EXTS = (".obj", ".off")
_GLOB_CHARS = "*?["


class MeshFrame:
    """One parsed mesh file: ``points`` (m, 3) and its faces as ``(indices, offsets)``.

    ``face_key`` is the raw bytes of the face records, used to compare connectivity across frames
    without re-parsing faces when files are written identically (the common case).
    """

    __slots__ = ("points", "indices", "offsets", "face_key", "name")

    def __init__(self, points, indices, offsets, face_key: bytes, name: str) -> None:
        self.points = points
        self.indices = indices
        self.offsets = offsets
        self.face_key = face_key
        self.name = name

    @property
    def n_faces(self) -> int:
        return int(self.offsets.size - 1)


def natural_key(name: str) -> list:
    """Sort key ordering embedded numbers by value: ``2.obj`` < ``10.obj``."""
    return [(0, int(tok), "") if tok.isdigit() else (1, 0, tok.lower()) for tok in re.split(r"(\d+)", name)]


# ---- parsers ---------------------------------------------------------------------------------------

_SLASH_TAIL = re.compile(rb"/[^\s]*")


def parse_obj(data: bytes, name: str = "<obj>", like: MeshFrame | None = None) -> MeshFrame:
    """Parse OBJ text: ``v`` records in file order and ``f`` records (polygons of any size).

    The records are picked out with array operations on the bytes and all coordinates are parsed in
    one call, so the cost per file is a few passes over its bytes rather than a Python loop per line.

    Parameters
    ----------
    data : bytes
        The file's contents.
    name : str
        Used in error messages.
    like : MeshFrame, optional
        A mesh whose faces are reused (not re-parsed) when this file's face records are byte-identical.

    Returns
    -------
    MeshFrame
    """
    if b"\r" in data:
        data = data.replace(b"\r", b"")
    raw, starts, ends, kind = _records(data)
    is_v, is_f = kind == ord("v"), kind == ord("f")
    nv = int(np.count_nonzero(is_v))
    if nv == 0:
        raise InvalidInputError(f"{name}: no vertices ('v' records)")
    points = _parse_points(_gather(raw, starts, ends, is_v), nv, name)
    face_key = _gather(raw, starts, ends, is_f)
    if like is not None and like.face_key == face_key and like.points.shape[0] == nv:
        return MeshFrame(points, like.indices, like.offsets, face_key, name)
    f_lines = [ln[2:] for ln in face_key.split(b"\n")] if face_key else []
    indices, offsets = _parse_faces(f_lines, nv, name)
    return MeshFrame(points, indices, offsets, face_key, name)


def _records(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The bytes as an array, each line's start and end (newline excluded) and its record letter.

    A line's record letter is its first byte when the second is a space or a tab (``v 1 2 3``,
    ``f 1 2 3``), else 0 (``vn``, ``vt``, comments, blank lines).
    """
    raw = np.frombuffer(data, np.uint8)
    newlines = np.flatnonzero(raw == 10)
    starts = np.empty(newlines.size + 1, np.int64)
    starts[0] = 0
    starts[1:] = newlines + 1
    ends = np.empty_like(starts)
    ends[:-1] = newlines
    ends[-1] = raw.size
    padded = np.zeros(raw.size + 2, np.uint8)
    padded[: raw.size] = raw
    second = padded[starts + 1]
    kind = np.where((second == 32) | (second == 9), padded[starts], 0)
    kind[ends - starts < 2] = 0
    return raw, starts, ends, kind


def _gather(raw: np.ndarray, starts: np.ndarray, ends: np.ndarray, selected: np.ndarray) -> bytes:
    """The selected lines, whole (record letter included), joined by newlines."""
    rows = np.flatnonzero(selected)
    if rows.size == 0:
        return b""
    first, last = int(rows[0]), int(rows[-1])
    if last - first + 1 == rows.size:  # one run of lines (the usual layout: all v, then all f)
        return raw[starts[first] : ends[last]].tobytes()
    marks = np.zeros(raw.size + 2, np.int64)  # +1 where a selected line starts, -1 after its newline
    marks[starts[rows]] += 1
    marks[ends[rows] + 1] -= 1
    keep = np.cumsum(marks[: raw.size]) > 0
    return raw[keep].tobytes().rstrip(b"\n")


def _parse_points(block: bytes, nv: int, name: str) -> np.ndarray:
    """The coordinates of ``nv`` ``v`` records (``block``: the records joined by newlines)."""
    points = parse_float_rows(block, nv, 3, tag=b"v")  # the usual layout: "v x y z", single spaces
    if points is not None:
        return points
    text = np.frombuffer(block, np.uint8).copy()
    line_starts = np.flatnonzero(text == 10) + 1
    text[0] = 32  # the record letters become blanks: what is left is numbers and whitespace
    text[line_starts] = 32
    try:  # the layouts and numbers the fast parser leaves (tabs, +1, .5, nan, -0, 4 coordinates)
        points = np.loadtxt(io.BytesIO(text.tobytes()), dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        points = None
    if points is not None and points.shape == (nv, 3):
        return points
    # Slow path: 4-component (w) or coloured vertices; keep x y z.
    v_lines = [ln[2:] for ln in block.split(b"\n")]
    points = np.empty((nv, 3))
    for i, ln in enumerate(v_lines):
        tok = ln.split()
        try:
            points[i] = [float(t) for t in tok[:3]]
        except ValueError:
            raise InvalidInputError(f"{name}: vertex {i + 1} is not three numbers: {ln[:60]!r}") from None
        if len(tok) < 3:
            raise InvalidInputError(f"{name}: vertex {i + 1} has {len(tok)} coordinates, expected 3")
    return points


def _parse_faces(f_lines: list[bytes], nv: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    if not f_lines:
        return np.zeros(0, np.int64), np.zeros(1, np.int64)
    block = b"\n".join(f_lines)
    if b"/" in block:
        block = _SLASH_TAIL.sub(b"", block)
    rows = block.split(b"\n")
    counts = np.fromiter((r.count(b" ") + r.count(b"\t") for r in rows), np.int64, len(rows))
    try:
        flat = np.array(block.split(), dtype=np.int64)
    except (ValueError, OverflowError):  # (an index beyond int64)
        raise InvalidInputError(f"{name}: a face ('f' record) holds a non-integer index") from None
    if counts.sum() + len(rows) != flat.size:  # irregular whitespace: count tokens per row exactly
        counts = np.fromiter((len(r.split()) for r in rows), np.int64, len(rows))
    else:
        counts = counts + 1
    if np.any(counts < 3):
        bad = int(np.flatnonzero(counts < 3)[0])
        raise InvalidInputError(f"{name}: face {bad + 1} has {int(counts[bad])} vertices (at least 3 needed)")
    offsets = np.zeros(len(rows) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    # OBJ indices are 1-based; negative ones count back from the last vertex read so far. All 'v'
    # records normally come first; resolving relative to the total count is the common convention.
    indices = np.where(flat < 0, flat + nv, flat - 1)
    if np.any(flat == 0) or indices.min() < 0 or indices.max() >= nv:
        bad_pos = int(np.flatnonzero((flat == 0) | (indices < 0) | (indices >= nv))[0])
        face = int(np.searchsorted(offsets, bad_pos, side="right") - 1)
        raise InvalidInputError(
            f"{name}: face {face + 1} indexes vertex {int(flat[bad_pos])}; the file has {nv} vertices"
        )
    return indices, offsets


def parse_off(data: bytes, name: str = "<off>") -> MeshFrame:
    """Parse an ASCII OFF file (``OFF``/``COFF``/``NOFF`` header, then counts, vertices, faces)."""
    text = re.sub(rb"#[^\n]*", b"", data)
    tokens = text.split()
    if not tokens or not tokens[0].endswith(b"OFF"):
        raise InvalidInputError(f"{name}: not an OFF file (no 'OFF' header)")
    if tokens[0] != b"OFF":
        raise InvalidInputError(f"{name}: OFF variant {tokens[0].decode(errors='replace')} is not supported")
    try:
        nv, nf = int(tokens[1]), int(tokens[2])
        pos = 4
        points = np.array(tokens[pos : pos + 3 * nv], dtype=np.float64)
        if points.size != 3 * nv:
            raise ValueError
        points = points.reshape(nv, 3)
        pos += 3 * nv
        rest = np.array(tokens[pos:], dtype=np.int64)
    except (ValueError, IndexError, OverflowError):
        raise InvalidInputError(f"{name}: malformed OFF (counts, vertices or faces)") from None
    indices, offsets, p = [], [0], 0
    for _ in range(nf):
        if p >= rest.size:
            raise InvalidInputError(f"{name}: OFF ends after {len(offsets) - 1} of {nf} faces")
        k = int(rest[p])
        face = rest[p + 1 : p + 1 + k]
        if k < 3 or face.size != k:
            raise InvalidInputError(f"{name}: OFF face {len(offsets)} is malformed")
        indices.append(face)
        offsets.append(offsets[-1] + k)
        p += 1 + k
    idx = np.concatenate(indices) if indices else np.zeros(0, np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= nv):
        raise InvalidInputError(f"{name}: OFF faces index vertices outside 0..{nv - 1}")
    return MeshFrame(points, idx, np.asarray(offsets, np.int64), idx.tobytes(), name)


def _parse(data: bytes, name: str, like: MeshFrame | None = None) -> MeshFrame:
    if name.lower().endswith(".off"):
        return parse_off(data, name)
    return parse_obj(data, name, like)


def read_mesh_file(path: str | PathLike) -> MeshFrame:
    """Read one ``.obj`` or ``.off`` file from disk (or ``ARCHIVE/member`` inside a tar archive)."""
    path = Path(path)
    if path.is_file():
        return _parse(path.read_bytes(), path.name)
    split = _split_archive_path(str(path))
    if split is not None:
        archive, inner = split
        found = _read_archive(archive, lambda n: n == inner)
        if inner in found:
            return _mesh(found[inner], f"{archive.name}/{inner}")
        raise InvalidInputError(f"{archive.name} has no member '{inner}'")
    raise InvalidInputError(f"mesh file not found: {path}")


# ---- sources: folders, globs, archives ------------------------------------------------------------


def _is_archive(name: str) -> bool:
    return name.lower().endswith(_ARCHIVE_EXTS)


def _is_mesh(name: str) -> bool:
    return name.lower().endswith(_MESH_EXTS)


def _split_archive_path(text: str) -> tuple[Path, str] | None:
    """``"a/b.tar.xz/models/x/*.obj"`` -> (``a/b.tar.xz``, ``"models/x/*.obj"``); also ``#`` as separator."""
    if "#" in text:
        head, _, inner = text.partition("#")
        if _is_archive(head):
            return Path(head), inner.lstrip("/")
    parts = PurePosixPath(text.replace("\\", "/")).parts
    for i in range(len(parts) - 1, 0, -1):
        head = Path(*parts[:i])
        if _is_archive(parts[i - 1]) and head.is_file():
            return head, "/".join(parts[i:])
    return None


class _ArchiveMesh:
    """A mesh member of an archive, parsed as soon as it was read (while the rest is decompressed).

    ``mesh`` is the parse; when the parse failed, ``data`` keeps the member's bytes instead, so that the
    member is parsed again where it is used, under the name it is used with: the error is the one a
    parse at that point gives, raised only for a member that is used and in the order members are used.
    """

    __slots__ = ("mesh", "data")

    def __init__(self, data: bytes, name: str, like: MeshFrame | None) -> None:
        try:
            self.mesh: MeshFrame | None = _parse(data, name, like)
            self.data = b""
        except Exception:  # not yet an error: the member may not be used
            self.mesh, self.data = None, data


def _mesh(src: bytes | Path | _ArchiveMesh, name: str, like: MeshFrame | None = None) -> MeshFrame:
    """The mesh of a frame source (bytes, a file, or an archive member parsed on reading), named ``name``."""
    if isinstance(src, _ArchiveMesh):
        if src.mesh is not None:
            m = src.mesh
            return MeshFrame(m.points, m.indices, m.offsets, m.face_key, name)
        src = src.data
    elif isinstance(src, Path):
        src = src.read_bytes()
    return _parse(src, name, like)


#: bytes tarfile asks its stream for at a time (the archive's decompressed contents)
_TAR_PIECE = 1 << 18


@contextmanager
def _open_tar(archive: Path) -> Iterator[tarfile.TarFile]:
    """The archive as a :class:`tarfile.TarFile` to iterate once; ``.xz`` decompressed in a thread."""
    if not is_xz(archive):
        with tarfile.open(archive, "r:*") as tf:
            yield tf
        return
    with XzReader(archive) as fh, tarfile.open(fileobj=fh, mode="r|", bufsize=_TAR_PIECE) as tf:
        yield tf


def _read_archive(archive: Path, wanted) -> dict[str, _ArchiveMesh]:
    """Stream through a tar archive once, parsing the members whose name ``wanted`` accepts.

    A solid ``.tar.xz`` cannot seek, so one sequential pass is the fast way; members are parsed as they
    come (an ``.xz`` archive's next part is decompressed meanwhile, see :mod:`vhma.io.xz_stream`) and
    ordered later. Only the parsed meshes are kept, not the members' text.
    """
    out: dict[str, _ArchiveMesh] = {}
    like: MeshFrame | None = None  # the last OBJ parsed: its faces are reused when the records match
    try:
        with _open_tar(archive) as tf:
            for member in tf:
                if not member.isfile() or not wanted(member.name):
                    continue
                fh = tf.extractfile(member)
                if fh is None:
                    continue
                entry = out[member.name] = _ArchiveMesh(fh.read(), member.name, like)
                if entry.mesh is not None and not member.name.lower().endswith(".off"):
                    like = entry.mesh
    except (tarfile.TarError, OSError, EOFError, lzma.LZMAError, zlib.error) as exc:
        raise InvalidInputError(f"cannot read archive {archive.name}: {exc}") from None
    return out


def _is_reference_name(name: str) -> bool:
    stem = PurePosixPath(name).stem.lower()
    return stem == "reference" or stem.endswith(("-reference", "_reference", ".reference"))


def _collect(
    path: Path, member: str | None, also: str | None = None
) -> tuple[list[tuple[str, Path | _ArchiveMesh]], dict, str, dict[str, _ArchiveMesh]]:
    """Frame sources as ``(display name, file path or archive member)`` in natural order, plus reference
    candidates.

    Returns ``(frames, reference_candidates, source_description, extra)``; ``reference_candidates`` maps
    member names (or paths) to their members (or path) for the automatic reference rule (an archive
    member is an :class:`_ArchiveMesh`, parsed as it was read). In an archive,
    the member named ``also`` (an explicitly named reference) is read in the same pass and returned in
    ``extra`` (a solid ``.tar.xz`` costs a whole decompression per pass).
    """
    text = str(path)
    archive, inner = None, member
    if _is_archive(path.name) and path.is_file():
        archive = path
    else:
        split = _split_archive_path(text)
        if split is not None:
            archive, inner_from_path = split
            inner = inner_from_path if member is None else f"{inner_from_path.rstrip('/')}/{member}"
    if archive is not None:
        return _collect_archive(archive, inner, also)
    if member is not None:
        raise InvalidInputError(f"member= needs a tar archive; {path} is not one")
    if path.is_dir():
        files = [p for p in path.iterdir() if p.is_file() and _is_mesh(p.name)]
        where = f"folder {path}"
    elif any(ch in text for ch in _GLOB_CHARS):
        files = [Path(p) for p in globmod.glob(text) if Path(p).is_file() and _is_mesh(p)]
        where = f"pattern {text}"
    elif path.is_file() and _is_mesh(path.name):
        files = [path]
        where = str(path)
    else:
        raise InvalidInputError(f"input not found: {path}")
    refs = {str(p): p for p in files if _is_reference_name(p.name)} if len(files) > 1 else {}
    frames = sorted((p for p in files if str(p) not in refs), key=lambda p: natural_key(p.name))
    if not frames:
        raise InvalidInputError(f"no .obj or .off frames in {where}")
    return [(p.name, p) for p in frames], refs, where, {}


def _collect_archive(archive: Path, inner: str | None, also: str | None = None):
    """Select the frames (and reference candidates, and the member ``also``) of a tar archive in one pass."""
    if inner:
        exact = _is_mesh(inner) or any(ch in inner for ch in _GLOB_CHARS)  # a member file or a glob
        pattern = inner if exact else inner.rstrip("/") + "/*"
        # fnmatch's '*' crosses '/', so a folder pattern must not pick up files in sub-folders
        depth = pattern.count("/")

        def wanted(name: str) -> bool:
            return _is_mesh(name) and (
                (fnmatch.fnmatchcase(name, pattern) and name.count("/") == depth)
                or _sibling_reference(name, pattern)
            )
    else:

        def wanted(name: str) -> bool:
            return _is_mesh(name)

    found = _read_archive(archive, lambda name: wanted(name) or name == also)
    extra = {also: found[also]} if also in found else {}
    if also in found and not wanted(also):
        del found[also]
    if inner:
        selected = [n for n in found if fnmatch.fnmatchcase(n, pattern) and n.count("/") == depth]
        folder = str(PurePosixPath(pattern).parent)
    else:
        by_folder: dict[str, list[str]] = {}
        for n in found:
            by_folder.setdefault(str(PurePosixPath(n).parent), []).append(n)
        if not by_folder:
            raise InvalidInputError(f"archive {archive.name} holds no .obj or .off files")
        folder = max(by_folder, key=lambda k: (len(by_folder[k]), k))
        selected = by_folder[folder]
    where = f"{archive.name}/{inner or folder + '/'}"
    refs = {n: found[n] for n in selected if _is_reference_name(n)} if len(selected) > 1 else {}
    sibling = f"{folder}.obj" if folder not in (".", "") else None
    if not refs and sibling in found:
        refs = {sibling: found[sibling]}
    frames = sorted((n for n in selected if n not in refs), key=natural_key)
    if not frames:
        raise InvalidInputError(f"no .obj or .off frames in {where}")
    return [(f"{archive.name}/{n}", found[n]) for n in frames], refs, where, extra


def _sibling_reference(name: str, pattern: str) -> bool:
    folder = str(PurePosixPath(pattern).parent)
    return name == f"{folder}.obj"


# ---- readers ---------------------------------------------------------------------------------------


def read_obj_sequence(
    path: str | PathLike,
    reference=None,
    member: str | None = None,
    fps: float | None = None,
    **_options,
) -> Sequence:
    """Read a folder, glob or tar archive of OBJ/OFF frames (see the module docstring).

    Parameters
    ----------
    path : str or path-like
        Folder, glob pattern, single mesh file, tar archive, or ``ARCHIVE/inner/glob``.
    reference : str, path-like or array_like (m, 3), optional
        Rest pose: a mesh file, an archive member name, ``ARCHIVE/member``, or points. ``False``
        disables the automatic reference rule (the first frame is the reference).
    member : str, optional
        Inside an archive: a member folder (``"models/horse-gallop/"``) or glob (``"cat-poses/cat-0*.obj"``).
    fps : float, optional
        Frames per second (OBJ carries none; default 30).

    Returns
    -------
    Sequence
        ``frames`` (F, m, 3), ``reference``, ``faces`` and, for non-triangle meshes, ``polygons``.

    Raises
    ------
    InvalidInputError
        No frames, unparsable files, or a frame whose point count or faces differ from the first.
    """
    path = Path(path)
    also = None
    if isinstance(reference, str | PathLike):  # a member of the archive: read it in the frames' pass
        ref = str(reference)
        if not Path(ref).is_file() and _split_archive_path(ref) is None:
            also = ref.lstrip("/")
    sources, ref_candidates, where, extra = _collect(path, member, also)
    first = None
    frames = np.empty((len(sources), 0, 3))
    for i, (name, src) in enumerate(sources):
        mesh = _mesh(src, name, first)
        if first is None:
            first = mesh
            frames = np.empty((len(sources), mesh.points.shape[0], 3))
        else:
            _check_same(first, mesh)
        frames[i] = mesh.points
    assert first is not None
    ref_points, ref_source = _resolve_reference(reference, ref_candidates, path, first, extra)
    seq = _sequence_from(first, frames, ref_points, fps)
    seq.metadata.update({"source": where, "reference_source": ref_source, "first_frame": sources[0][0]})
    return seq


def _check_same(first: MeshFrame, mesh: MeshFrame) -> None:
    m0, m = first.points.shape[0], mesh.points.shape[0]
    if m != m0:
        raise InvalidInputError(f"{mesh.name} has {m} points; {first.name} (the first frame) has {m0}")
    if mesh.face_key == first.face_key:
        return
    if np.array_equal(mesh.offsets, first.offsets) and np.array_equal(mesh.indices, first.indices):
        return  # same faces, written differently (e.g. with and without /vt/vn)
    if mesh.n_faces != first.n_faces:
        detail = f"{mesh.n_faces} faces; {first.name} (the first frame) has {first.n_faces}"
    else:
        bad = _first_different_face(first, mesh)
        detail = f"different faces from {first.name} (the first frame), first at face {bad + 1}"
    raise InvalidInputError(
        f"{mesh.name} has {detail}: a sequence needs the same connectivity in every frame"
    )


def _first_different_face(a: MeshFrame, b: MeshFrame) -> int:
    if not np.array_equal(a.offsets, b.offsets):
        return int(np.flatnonzero(a.offsets != b.offsets)[0]) - 1
    pos = int(np.flatnonzero(a.indices != b.indices)[0])
    return int(np.searchsorted(a.offsets, pos, side="right") - 1)


def _resolve_reference(reference, candidates: dict, path: Path, first: MeshFrame, extra: dict | None = None):
    m = first.points.shape[0]
    if reference is False:
        return None, "first frame"
    if reference is None:
        if len(candidates) > 1:
            names = ", ".join(sorted(candidates))
            raise InvalidInputError(f"several reference candidates ({names}); choose one with reference=")
        if not candidates:
            return None, "first frame"
        (name, src), = candidates.items()
        mesh = _mesh(src, str(name))
        label = str(name)
    elif isinstance(reference, str | PathLike):
        mesh, label = _reference_mesh(reference, path, extra or {}), str(reference)
    else:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.shape != (m, 3):
            raise InvalidInputError(f"reference array has shape {ref.shape}; the frames have {m} points")
        return ref, "array"
    if mesh.points.shape[0] != m:
        raise InvalidInputError(f"reference {label} has {mesh.points.shape[0]} points; the frames have {m}")
    if mesh.n_faces and mesh.face_key != first.face_key and not (
        np.array_equal(mesh.offsets, first.offsets) and np.array_equal(mesh.indices, first.indices)
    ):
        raise InvalidInputError(f"reference {label} has different faces from the frames ({first.name})")
    return mesh.points, label


def _reference_mesh(reference, path: Path, extra: dict[str, _ArchiveMesh]) -> MeshFrame:
    ref = str(reference)
    if Path(ref).is_file():
        if _is_mesh(ref):
            return read_mesh_file(ref)

        seq = load_sequence(ref)
        idx = seq.polygons[0] if seq.polygons is not None else (
            seq.faces.reshape(-1) if seq.faces is not None else np.zeros(0, np.int64))
        off = seq.polygons[1] if seq.polygons is not None else (
            np.arange(0, idx.size + 1, 3) if seq.faces is not None else np.zeros(1, np.int64))
        return MeshFrame(seq.reference, idx, off, b"", ref)
    if _split_archive_path(ref) is not None:
        return read_mesh_file(ref)
    archive = path if _is_archive(path.name) and path.is_file() else None
    if archive is None:
        split = _split_archive_path(str(path))
        archive = split[0] if split else None
    if archive is not None:  # a member name of the same archive (read with the frames when it was there)
        found = extra if ref.lstrip("/") in extra else _read_archive(archive, lambda n: n == ref.lstrip("/"))
        if found:
            return _mesh(next(iter(found.values())), f"{archive.name}/{ref}")
    raise InvalidInputError(f"reference not found: {ref}")


def _sequence_from(mesh: MeshFrame, frames: np.ndarray, reference, fps) -> Sequence:
    faces, polygons = None, None
    if mesh.n_faces:
        counts = np.diff(mesh.offsets)
        if np.all(counts == 3):
            faces = mesh.indices.reshape(-1, 3)
        else:
            polygons = (mesh.indices.copy(), mesh.offsets.copy())
            faces = fan_triangulate(mesh.indices, mesh.offsets)
    return Sequence(
        frames=frames,
        reference=reference,
        faces=faces,
        polygons=polygons,
        fps=30.0 if fps is None else fps,
    )


def read_obj(path: str | PathLike, reference=None, fps: float | None = None, **_options) -> Sequence:
    """A single ``.obj``/``.off`` file as a one-frame sequence (``reference=`` as for sequences).

    A glob (``"frames/*.obj"``, ``"archive.tar.xz/models/x/*.obj"``) is read as a sequence.
    """
    path = Path(path)
    if any(ch in str(path) for ch in _GLOB_CHARS) or not path.is_file():
        return read_obj_sequence(path, reference=reference, fps=fps, **_options)
    mesh = read_mesh_file(path)
    ref_points, ref_source = _resolve_reference(reference, {}, path, mesh)
    seq = _sequence_from(mesh, mesh.points[None], ref_points, fps)
    seq.metadata.update({"source": str(path), "reference_source": ref_source})
    return seq


# ---- writers ---------------------------------------------------------------------------------------


def _obj_bytes(points: np.ndarray, face_block: bytes) -> bytes:
    flat = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    vtext = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in flat.tolist())
    return vtext.encode() + face_block


def _face_block(seq: Sequence) -> bytes:
    if seq.polygons is not None:
        idx, off = seq.polygons
        idx1 = (idx + 1).tolist()
        rows = [" ".join(map(str, idx1[off[i] : off[i + 1]])) for i in range(off.size - 1)]
    elif seq.faces is not None:
        rows = [f"{a} {b} {c}" for a, b, c in (seq.faces + 1).tolist()]
    elif seq.tets is not None:  # OBJ has no tetrahedra: their boundary, so the shape can be looked at

        rows = [f"{a} {b} {c}" for a, b, c in (tet_boundary(seq.tets) + 1).tolist()]
    else:
        return b""
    return ("f " + "\nf ".join(rows) + "\n").encode()


def write_obj_sequence(seq: Sequence, path: str | PathLike, **_options) -> None:
    """Write a folder of ``frame_0001.obj``... (and ``reference.obj`` when it differs from frame 1).

    Coordinates use Python's shortest round-trip ``repr``, so the float64 values read back exactly.
    Existing ``frame_*.obj`` files beyond the new frame count are removed so the folder reads back as
    this sequence.
    """
    folder = Path(path)
    if _is_archive(folder.name):
        _write_obj_archive(seq, folder)
        return
    folder.mkdir(parents=True, exist_ok=True)
    block = _face_block(seq)
    width = max(4, len(str(seq.n_frames)))
    names = set()
    for i, frame in enumerate(seq.frames):
        name = f"frame_{i + 1:0{width}d}.obj"
        names.add(name)
        with atomic_write(folder / name) as fh:
            fh.write(_obj_bytes(frame, block))
    for stale in folder.glob("frame_*.obj"):
        if stale.name not in names:
            stale.unlink()
    ref_path = folder / "reference.obj"
    if not np.array_equal(seq.reference, seq.frames[0]):
        with atomic_write(ref_path) as fh:
            fh.write(_obj_bytes(seq.reference, block))
    elif ref_path.exists():
        ref_path.unlink()


def _write_obj_archive(seq: Sequence, path: Path) -> None:
    """The same files as the folder writer, inside a tar archive (compression by extension), atomically.

    Members are ``<stem>/frame_0001.obj``... and ``<stem>/reference.obj`` (stem: the archive name
    without its extension), so the archive reads back through the automatic layout rules.
    """
    lower = path.name.lower()
    ext = next(e for e in sorted(_ARCHIVE_EXTS, key=len, reverse=True) if lower.endswith(e))
    mode = {".tar": "w", ".tar.gz": "w:gz", ".tgz": "w:gz", ".tar.xz": "w:xz", ".txz": "w:xz",
            ".tar.bz2": "w:bz2", ".tbz2": "w:bz2"}[ext]
    stem = path.name[: -len(ext)] or "frames"
    block = _face_block(seq)
    width = max(4, len(str(seq.n_frames)))
    buf = io.BytesIO()

    def add(tf, name: str, data: bytes) -> None:
        info = tarfile.TarInfo(f"{stem}/{name}")
        info.size = len(data)
        info.mode = 0o644
        tf.addfile(info, io.BytesIO(data))

    # fast presets: frames are text and compress well anyway; xz's default (6) is ~20x slower
    level = {"w:xz": {"preset": 1}, "w:gz": {"compresslevel": 6}, "w:bz2": {"compresslevel": 9}}.get(mode, {})
    with tarfile.open(fileobj=buf, mode=mode, **level) as tf:
        for i, frame in enumerate(seq.frames):
            add(tf, f"frame_{i + 1:0{width}d}.obj", _obj_bytes(frame, block))
        if not np.array_equal(seq.reference, seq.frames[0]):
            add(tf, "reference.obj", _obj_bytes(seq.reference, block))
    with atomic_write(path) as fh:
        fh.write(buf.getvalue())


def write_obj(seq: Sequence, path: str | PathLike, frame: int | None = None, **_options) -> None:
    """Write one frame of ``seq`` as a single ``.obj`` file.

    A sequence of several frames needs ``frame=`` (which one) or a folder path instead.
    """
    if frame is None:
        if seq.n_frames > 1:
            raise InvalidInputError(
                f"{Path(path).name}: one .obj holds one frame and the sequence has {seq.n_frames}; "
                "write a folder (--format obj-sequence) or select one frame (frame=, or --frames I:I+1)"
            )
        frame = 0
    if not -seq.n_frames <= frame < seq.n_frames:
        raise InvalidInputError(f"frame {frame} out of range for {seq.n_frames} frames")
    with atomic_write(path) as fh:
        fh.write(_obj_bytes(seq.frames[frame], _face_block(seq)))

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("obj-sequence", ("/",) + _ARCHIVE_EXTS, read_obj_sequence, write_obj_sequence,
     "folder, glob or tar archive of OBJ/OFF frames (natural order; ARCHIVE/inner/*.obj; member=, reference=)"),
    ("obj", (".obj",), read_obj, write_obj, "a single OBJ mesh (one frame)"),
    ("off", (".off",), read_obj, None, "a single OFF mesh (one frame)"),
)

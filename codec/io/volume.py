"""Tetrahedral and volume meshes through meshio: MEDIT ``.mesh``, Gmsh ``.msh``, VTK ``.vtk``, ``.vtu``.

A volume mesh is read as a one-frame :class:`~vhma.sequence.Sequence`: ``tets`` from the ``tetra``
cells, ``faces`` from the ``triangle`` cells (the boundary, as MEDIT and Gmsh files usually carry it),
``polygons`` when there are quads as well. Points keep the file's order and count, including points
no cell uses. When a file has tetrahedra but no triangles, ``faces`` is left empty unless
``boundary=True``, which derives the boundary triangles (faces of exactly one tet, oriented outward
for positively oriented tets). Lines and vertex cells are ignored; other volume cells (hexahedra,
wedges, pyramids) are refused, since a Sequence cannot carry them.

Gmsh 2.2 files whose ``$ElementData`` sections meshio cannot match to the cells (libigl's
``hand.msh``) are read again without those sections: vhma uses only nodes and elements.

The writer stores one frame (``frame=``, default the only one) with its tets and triangles. Needs
meshio: ``pip install "vhma[volume]"``.
"""

from __future__ import annotations

import contextlib
import io
import re
import tempfile
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError
from vhma.geometry import fan_triangulate, tet_boundary
from vhma.io.atomic import atomic_write
from vhma.sequence import Sequence

__all__ = ["read_volume", "write_volume"]

_VOLUME_CELLS_REFUSED = ("hexahedron", "wedge", "pyramid", "tetra10", "hexahedron20", "hexahedron27")
_IGNORED_CELLS = ("line", "vertex", "line3")


def _meshio():
    try:
        import meshio
    except ImportError:
        raise UnsupportedFeatureError(
            'volume meshes (.mesh, .msh, .vtk, .vtu) need meshio: pip install "vhma[volume]"'
        ) from None
    return meshio


def _read_mesh(path: Path):
    """``(meshio.Mesh, note)``; meshio's own console output is captured (it prints, and even exits, on
    some bad files) and turned into one InvalidInputError."""
    meshio = _meshio()
    console = io.StringIO()
    try:
        with contextlib.redirect_stdout(console), contextlib.redirect_stderr(console):
            return meshio.read(path), ""
    except ValueError as exc:
        if path.suffix.lower() != ".msh" or "cell data" not in str(exc).lower():
            raise InvalidInputError(f"cannot read {path.name}: {exc}") from None
    except (Exception, SystemExit) as exc:  # ReadError, KeyError, struct errors, sys.exit ...
        said = console.getvalue().strip().splitlines()
        detail = str(exc) if not isinstance(exc, SystemExit) else (said[-1] if said else "unreadable")
        raise InvalidInputError(f"cannot read {path.name}: {type(exc).__name__}: {detail}") from None
    raw = re.sub(rb"\$ElementData\n.*?\$EndElementData\n", b"", path.read_bytes(), flags=re.S)
    # meshio's binary Gmsh reader needs a real file (np.fromfile): use a private temporary copy
    with tempfile.TemporaryDirectory(prefix="vhma-msh-") as tmp:
        stripped = Path(tmp) / path.name
        stripped.write_bytes(raw)
        try:
            with contextlib.redirect_stdout(console), contextlib.redirect_stderr(console):
                return meshio.read(stripped, file_format="gmsh"), "$ElementData sections dropped"
        except (Exception, SystemExit) as exc:
            raise InvalidInputError(f"cannot read {path.name}: {type(exc).__name__}: {exc}") from None


def read_volume(
    path: str | PathLike, boundary: bool = False, fps: float | None = None, **_options
) -> Sequence:
    """Read a tet/volume mesh as a one-frame sequence.

    Parameters
    ----------
    path : str or path-like
        A ``.mesh``, ``.msh``, ``.vtk`` or ``.vtu`` file.
    boundary : bool
        Derive boundary triangles from the tets when the file stores none.
    fps : float, optional
        Frames per second recorded in the sequence (default 30).

    Returns
    -------
    Sequence
        One frame; ``tets``, ``faces`` (and ``polygons`` when quads are present).
    """
    path = Path(path)
    mesh, note = _read_mesh(path)
    points = np.asarray(mesh.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[0] == 0:
        raise InvalidInputError(f"{path.name}: no points")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(points.shape[0])])
    blocks: dict[str, list[np.ndarray]] = {}
    for block in mesh.cells:
        if block.type in _VOLUME_CELLS_REFUSED:
            raise UnsupportedFeatureError(
                f"{path.name} has {block.type} cells; vhma carries tetrahedra, triangles and polygons only"
            )
        if block.type in _IGNORED_CELLS or len(block.data) == 0:
            continue
        blocks.setdefault(block.type, []).append(np.asarray(block.data, dtype=np.int64))
    cat = {k: np.concatenate(v) for k, v in blocks.items()}
    tets = cat.pop("tetra", None)
    tris = cat.pop("triangle", None)
    quads = cat.pop("quad", None)
    if cat:
        raise UnsupportedFeatureError(f"{path.name} has unsupported cells: {', '.join(sorted(cat))}")
    faces_source = "file"
    if tris is None and tets is not None and boundary:
        tris, faces_source = tet_boundary(tets), "boundary of tets"
    polygons = None
    if quads is not None:
        parts = ([tris] if tris is not None else []) + [quads]
        idx = np.concatenate([p.reshape(-1) for p in parts])
        counts = np.concatenate([np.full(len(p), p.shape[1]) for p in parts])
        polygons = (idx, np.concatenate([[0], np.cumsum(counts)]))
        if tris is None:

            tris = fan_triangulate(*polygons)
        else:
            tris = np.concatenate([tris, quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    seq = Sequence(frames=points[None], faces=tris, tets=tets, polygons=polygons,
                   fps=30.0 if fps is None else fps)
    seq.metadata.update({"source": str(path), "faces_source": faces_source if tris is not None else "none"})
    if note:
        seq.metadata["read_note"] = note
    return seq


def write_volume(seq: Sequence, path: str | PathLike, frame: int | None = None, **_options) -> None:
    """Write one frame of ``seq`` (``frame=``; required when it has several) with its tets and triangles."""
    meshio = _meshio()

    path = Path(path)
    if frame is None:
        if seq.n_frames > 1:
            raise InvalidInputError(
                f"{path.name}: a volume mesh file holds one frame and the sequence has "
                f"{seq.n_frames}; select one (frame=, or --frames I:I+1)"
            )
        frame = 0
    if not -seq.n_frames <= frame < seq.n_frames:
        raise InvalidInputError(f"frame {frame} out of range for {seq.n_frames} frames")
    cells = []
    if seq.faces is not None:
        cells.append(("triangle", seq.faces))
    if seq.tets is not None:
        cells.append(("tetra", seq.tets))
    cell_data = None
    if path.suffix.lower() == ".msh" and cells:  # Gmsh wants tags; zeros say "none"
        zeros = [np.zeros(len(c[1]), dtype=np.int32) for c in cells]
        cell_data = {"gmsh:physical": zeros, "gmsh:geometrical": zeros}
    mesh = meshio.Mesh(seq.frames[frame], cells, cell_data=cell_data)
    ext = path.suffix.lower()
    fmt = {".mesh": "medit", ".msh": "gmsh22", ".vtk": "vtk", ".vtu": "vtu"}[ext]
    # meshio writes by file name; write beside the target, then move it into place atomically
    tmp = path.with_name(f".{path.stem}.vhma-tmp{ext}")
    try:
        if fmt == "gmsh22":
            meshio.write(tmp, mesh, file_format=fmt, binary=False)
        else:
            meshio.write(tmp, mesh, file_format=fmt)
        with atomic_write(path) as fh:
            fh.write(tmp.read_bytes())
    finally:
        tmp.unlink(missing_ok=True)

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("medit", (".mesh",), read_volume, write_volume, "MEDIT tet mesh (meshio)"),
    ("gmsh", (".msh",), read_volume, write_volume, "Gmsh mesh (meshio; written as 2.2 ASCII)"),
    ("vtk", (".vtk",), read_volume, write_volume, "legacy VTK unstructured grid (meshio)"),
    ("vtu", (".vtu",), read_volume, write_volume, "VTK XML unstructured grid (meshio)"),
)

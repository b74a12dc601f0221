"""The cage: a closed, 2-manifold, outward-oriented triangle mesh that encloses a shape.

:class:`Cage` validates its input once, at construction, and refuses anything the harmonic basis
cannot use, naming the first offending edge, face or vertex. An inward-oriented but otherwise valid
cage is flipped (with a warning).
"""

from __future__ import annotations

import warnings
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import DegenerateCageError, InvalidInputError
from vhma.io.atomic import atomic_write

__all__ = ["Cage"]

#: faces whose area is below this fraction of diag**2 are degenerate
_AREA_TOLERANCE = 1e-12
#: a cage larger than this is refused (the basis would have more functions than is sane to store)
MAX_CAGE_FACES = 200_000


def _edge_table(faces: np.ndarray, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed half-edges (corner k -> k+1), their undirected keys and counts."""
    heads = faces.reshape(-1)
    tails = np.roll(faces, -1, axis=1).reshape(-1)
    lo = np.minimum(heads, tails)
    hi = np.maximum(heads, tails)
    keys = lo.astype(np.int64) * nv + hi
    return heads, tails, keys


def _cycle_labels(successor: np.ndarray) -> np.ndarray:
    """The smallest index on each element's cycle of the permutation ``successor`` (pointer doubling)."""
    n = successor.size
    if not np.array_equal(np.sort(successor), np.arange(n)):
        raise DegenerateCageError("cage is not 2-manifold: an edge is used twice in the same direction")
    labels, step = np.arange(n), successor.copy()
    for _ in range(max(1, int(n).bit_length())):
        labels = np.minimum(labels, labels[step])
        step = step[step]
    return labels


class Cage:
    """A validated closed triangle cage.

    Parameters
    ----------
    vertices : array_like, shape (n, 3)
        Cage vertex positions.
    faces : array_like, shape (k, 3)
        Triangles as vertex indices, counter-clockwise seen from outside (inward-oriented input is
        flipped with a warning).

    Raises
    ------
    DegenerateCageError
        If the mesh is not closed, not 2-manifold, not consistently oriented, has degenerate faces,
        unreferenced vertices or zero volume.
    InvalidInputError
        If the arrays have the wrong shape or hold non-finite values or out-of-range indices.

    Examples
    --------
    >>> import numpy as np, vhma
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> vhma.Cage(v, f).faces.shape
    (4, 3)
    """

    def __init__(self, vertices, faces) -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        faces_in = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] < 4:
            raise InvalidInputError(f"cage vertices must have shape (n>=4, 3), got {vertices.shape}")
        if faces_in.ndim != 2 or faces_in.shape[1] != 3 or faces_in.shape[0] < 4:
            raise InvalidInputError(f"cage faces must be triangles of shape (k>=4, 3), got {faces_in.shape}")
        if faces_in.shape[0] > MAX_CAGE_FACES:
            raise InvalidInputError(f"cage has {faces_in.shape[0]} faces; at most {MAX_CAGE_FACES} are supported")
        if not np.all(np.isfinite(vertices)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(vertices), axis=1))[0])
            raise InvalidInputError(f"cage vertex {bad} has a non-finite coordinate")
        if not np.issubdtype(faces_in.dtype, np.integer):
            if not np.all(np.equal(np.mod(faces_in, 1), 0)):
                raise InvalidInputError("cage face indices must be integers")
        faces = faces_in.astype(np.int64)
        nv = vertices.shape[0]
        if faces.min() < 0 or faces.max() >= nv:
            bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= nv).any(1))[0])
            raise InvalidInputError(f"cage face {bad} indexes a vertex outside 0..{nv - 1}: {faces[bad].tolist()}")
        faces = self._validate(vertices, faces)
        self._vertices = vertices
        self._faces = faces
        self._vertices.setflags(write=False)
        self._faces.setflags(write=False)

    # -- validation -------------------------------------------------------------------------------
    @staticmethod
    def _validate(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        nv = vertices.shape[0]
        repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
        if repeated.any():
            bad = int(np.flatnonzero(repeated)[0])
            raise DegenerateCageError(f"cage face {bad} repeats a vertex: {faces[bad].tolist()}")
        used = np.zeros(nv, bool)
        used[faces.reshape(-1)] = True
        if not used.all():
            bad = int(np.flatnonzero(~used)[0])
            raise DegenerateCageError(
                f"cage vertex {bad} is not used by any face ({int((~used).sum())} unreferenced vertices)"
            )
        diag = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
        if diag == 0.0:
            raise DegenerateCageError("cage vertices all coincide")
        p0, p1, p2 = (vertices[faces[:, k]] for k in range(3))
        cross = np.cross(p1 - p0, p2 - p0)
        area2 = np.linalg.norm(cross, axis=1)
        small = area2 <= 2.0 * _AREA_TOLERANCE * diag * diag
        if small.any():
            idx = np.flatnonzero(small)
            raise DegenerateCageError(
                f"cage has {idx.size} degenerate (zero-area) face(s), first: face {int(idx[0])} "
                f"{faces[idx[0]].tolist()}"
            )
        heads, tails, keys = _edge_table(faces, nv)
        uniq, counts = np.unique(keys, return_counts=True)
        if (counts != 2).any():
            k = int(np.flatnonzero(counts != 2)[0])
            i, j = divmod(int(uniq[k]), nv)
            if counts[k] == 1:
                raise DegenerateCageError(
                    f"cage is not closed: edge ({i}, {j}) belongs to one face only "
                    f"({int((counts == 1).sum())} open edges)"
                )
            raise DegenerateCageError(
                f"cage is not 2-manifold: edge ({i}, {j}) is shared by {int(counts[k])} faces"
            )
        # consistent orientation: the two half-edges of each edge run in opposite directions
        directed = heads.astype(np.int64) * nv + tails
        _, dcounts = np.unique(directed, return_counts=True)
        if (dcounts != 1).any():
            order = np.argsort(directed, kind="stable")
            sd = directed[order]
            dup = int(sd[np.flatnonzero(sd[1:] == sd[:-1])[0]])
            i, j = divmod(dup, nv)
            raise DegenerateCageError(
                f"cage is not consistently oriented: edge ({i}, {j}) is traversed in the same direction "
                "by both of its faces"
            )
        Cage._check_vertex_manifold(faces, nv)
        # about the box centre, not the origin: far from it the products would cancel
        centre = 0.5 * (vertices.min(0) + vertices.max(0))
        volume = float(np.einsum("ij,ij->", p0 - centre, cross)) / 6.0
        if abs(volume) <= 1e-12 * diag**3:
            raise DegenerateCageError("cage encloses zero volume")
        if volume < 0:
            warnings.warn("cage faces were oriented inward; flipped to outward orientation", stacklevel=3)
            faces = faces[:, ::-1].copy()
        return faces

    @staticmethod
    def _check_vertex_manifold(faces: np.ndarray, nv: int) -> None:
        """Each vertex's faces form a single fan (no two cones touching at one vertex).

        Corner ``c = 3 f + k`` sits at vertex ``faces[f, k]``. Its neighbour in the fan is the corner
        at the same vertex in the face across the incoming half-edge; the fans are the connected
        components of that corner graph, and a manifold vertex has exactly one.
        """
        heads = faces.reshape(-1).astype(np.int64)
        tails = np.roll(faces, -1, axis=1).reshape(-1).astype(np.int64)
        prev = np.roll(faces, 1, axis=1).reshape(-1).astype(np.int64)
        half = heads * nv + tails
        order = np.argsort(half)
        pos = np.searchsorted(half[order], heads * nv + prev)
        neighbour = order[pos]
        labels = _cycle_labels(neighbour)
        corners = np.int64(max(heads.size, 1))  # labels are corner numbers: one key per (vertex, fan)
        keys = np.sort(heads * corners + labels)
        fans = keys[np.concatenate([[True], keys[1:] != keys[:-1]])] // corners
        fan_count = np.bincount(fans, minlength=nv)
        if (fan_count > 1).any():
            bad = int(np.flatnonzero(fan_count > 1)[0])
            raise DegenerateCageError(
                f"cage is not 2-manifold at vertex {bad}: {int(fan_count[bad])} separate face fans meet there"
            )

    # -- accessors --------------------------------------------------------------------------------
    @property
    def vertices(self) -> np.ndarray:
        """Cage vertex positions, shape (n, 3), read-only float64."""
        return self._vertices

    @property
    def faces(self) -> np.ndarray:
        """Outward-oriented triangles, shape (k, 3), read-only int64."""
        return self._faces

    @property
    def n_vertices(self) -> int:
        """Number of cage vertices."""
        return int(self._vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of cage faces."""
        return int(self._faces.shape[0])

    @property
    def n_functions(self) -> int:
        """Number of harmonic basis functions, ``n_vertices + n_faces``."""
        return self.n_vertices + self.n_faces

    @property
    def diagonal(self) -> float:
        """Length of the cage's bounding-box diagonal."""
        return float(np.linalg.norm(self._vertices.max(0) - self._vertices.min(0)))

    def volume(self) -> float:
        """Enclosed volume (positive for the stored outward orientation)."""
        p0, p1, p2 = (self._vertices[self._faces[:, k]] for k in range(3))
        centre = 0.5 * (self._vertices.min(0) + self._vertices.max(0))
        return float(np.einsum("ij,ij->", p0 - centre, np.cross(p1 - p0, p2 - p0))) / 6.0

    def to_trimesh(self):
        """The cage as a ``trimesh.Trimesh`` (no processing, same vertex order)."""
        import trimesh

        return trimesh.Trimesh(self._vertices.copy(), self._faces.copy(), process=False)

    def __repr__(self) -> str:
        return f"Cage({self.n_vertices} vertices, {self.n_faces} faces)"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Cage):
            return NotImplemented
        return np.array_equal(self._vertices, other._vertices) and np.array_equal(self._faces, other._faces)

    __hash__ = None  # mutable-looking numpy content; compare by value only

    # -- I/O --------------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | PathLike) -> Cage:
        """Read a cage from a mesh file (OBJ, PLY, OFF, STL, ... anything trimesh reads).

        Vertices are taken as stored: no merging or reordering.
        """
        import trimesh

        path = Path(path)
        if not path.is_file():
            raise InvalidInputError(f"cage file not found: {path}")
        try:
            mesh = trimesh.load(path, process=False, force="mesh")
        except Exception as exc:  # trimesh raises many types for unreadable files
            raise InvalidInputError(f"cannot read cage {path}: {exc}") from None
        if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
            raise InvalidInputError(f"cage file {path} holds no triangle faces")
        return cls(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))

    def save(self, path: str | PathLike) -> None:
        """Write the cage (format from the extension: .obj, .ply, .off, .stl), atomically."""

        path = Path(path)
        ext = path.suffix.lower().lstrip(".")
        if ext == "obj":
            # Write OBJ ourselves: full float precision, exact vertex order.
            lines = ["# vhma cage"]
            lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in self._vertices.tolist()]
            lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in self._faces.tolist()]
            data = ("\n".join(lines) + "\n").encode()
        elif ext in ("ply", "off", "stl", "glb"):
            data = self.to_trimesh().export(file_type=ext)
            if isinstance(data, str):
                data = data.encode()
        else:
            raise InvalidInputError(f"unsupported cage format '.{ext}' (use .obj, .ply, .off or .stl)")
        with atomic_write(path) as fh:
            fh.write(data)

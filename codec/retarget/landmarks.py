"""Landmark correspondences for deformation transfer: reading, validation, placement, suggestions.

File formats read by :func:`load_landmarks` (by extension):

``.json`` (the vhma schema)::

    {
      "version": 1,
      "pairs": [
        {"source": [x, y, z], "target": [x, y, z], "name": "left knee", "weight": 1.0},
        {"source_vertex": 2653, "target_vertex": 1316},
        {"source": [x, y, z], "target": [x, y, z], "rest_rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
      ],
      "segments": [
        {"source": [[x, y, z], [x, y, z]], "target": [[x, y, z], [x, y, z]], "samples": 4}
      ],
      "anchor": 0,
      "fixed": [5, {"pair": 6}, {"target": [x, y, z]}, {"target_vertex": 120}],
      "index_base": 0,
      "inward": "ray"
    }

* A pair names each side either by an interior point (``source`` / ``target``) or by a vertex of that
  side's reference shape (``source_vertex`` / ``target_vertex``, as in Sumner-Popovic marker files);
  the two kinds may be mixed within a pair. ``name`` and ``weight`` (of the pair's Jacobian term,
  default 1) are optional. ``rest_rotation`` (optional, a 3x3 rotation matrix ``C``) says that the two
  reference poses differ there by a turn: the pair's source Jacobian ``J`` is transferred as
  ``J C`` (``C`` turns the target's rest orientation into the source's), as for a head held
  differently by the two shapes at rest.
* A segment joins two points on each shape's medial axis (SDT section 4.2); it is sampled into
  ``samples`` point pairs at evenly spaced parameters including both ends (one sample: the midpoint).
  Segment samples are appended after the pairs, in file order.
* ``anchor`` (default 0) is the index of the pair, in that combined list, whose target follows the
  source anchor landmark's motion (the positional constraint of equation (2)).
* ``fixed`` adds positional constraints (SDT section 5): an integer or ``{"pair": i}`` makes pair ``i``
  follow its source landmark like the anchor; ``{"target": [x, y, z]}`` or ``{"target_vertex": j}``
  pins a target point at its rest position in every frame.
* ``index_base`` (0 or 1) says how vertex indices count; ``inward`` chooses how surface vertices are
  moved inside (``"ray"``, the default, or ``"none"`` to use them as they are).

**Limits.** A landmark set holds at most :data:`MAX_LANDMARK_PAIRS` pairs after segment sampling (10^4,
``VHMA_MAX_LANDMARKS`` overrides it: an integer, ``0`` or ``none`` for no limit) and as many ``fixed``
entries; a landmark file larger than :func:`max_file_bytes` (4 MiB at the default) or JSON nested more
than 16 deep is refused before it is parsed. :meth:`Landmarks.validate` refuses, before any expensive
work, vertex indices outside the shapes, all-zero weights and landmarks that coincide on one shape;
:func:`warn_if_degenerate` warns (:class:`DegenerateLandmarksWarning`) when the landmarks of a side have
fewer than 4 affinely independent points (one pair, all on one line, all in one plane).

``.cons`` (Sumner's marker files): a first line with the count, then ``source, target`` vertex index
pairs, one per line. ``.yml``/``.yaml``: a ``markers`` list of ``"source:target"`` strings (the
format of mickare/Deformation-Transfer-for-Triangle-Meshes). Both are 0-based unless told otherwise.

**Moving surface landmarks inside.** SDT transfers Jacobians on the medial axis (section 2), where
thick and thin parts bend alike. A vertex landmark is replaced by the midpoint of the chord through
the vertex along its inward normal: a ray is cast from the vertex against the area-weighted vertex
normal, its first hit with the shape's surface (ignoring the vertex's own faces) measures the local
thickness ``t``, and the landmark moves to ``p - (t / 2) n``. For a locally tubular part (a leg, a
tail, a neck) the normal passes near the axis, so the midpoint lies near the medial axis. If the
inward ray hits nothing (an inconsistently oriented polygon soup) the outward ray is tried; if that
fails too, the error names the landmark.
"""

from __future__ import annotations

import json
import math
import os
import re
import reprlib
import warnings
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from vhma.errors import InvalidInputError
from vhma.geometry import tet_boundary, vertex_normals
from vhma.io.atomic import atomic_write
from vhma.progress import Progress

__all__ = [
    "Landmarks",
    "LandmarkPair",
    "Segment",
    "Shape",
    "ResolvedLandmarks",
    "load_landmarks",
    "shape_of",
    "move_inside",
    "propose_landmarks",
    "MAX_LANDMARK_PAIRS",
    "max_landmark_pairs",
    "max_file_bytes",
    "affine_rank",
    "degeneracy",
    "warn_if_degenerate",
    "DegenerateLandmarksWarning",
]

SCHEMA_VERSION = 1
#: default cap on landmark pairs (after segment sampling) and on ``fixed`` entries (VHMA_MAX_LANDMARKS)
MAX_LANDMARK_PAIRS = 10_000
#: a landmark file may hold this many bytes per allowed pair, and at least 4 MiB
_FILE_BYTES_PER_PAIR = 400
_MIN_FILE_BYTES = 4 << 20
_YAML_BYTES_PER_PAIR = 100
_MIN_YAML_BYTES = 256 << 10
#: landmark coordinates beyond this are refused (the encoder's limit on coordinates, too)
MAX_COORDINATE = 1e30
#: the largest weight of a pair's Jacobian term (beyond it the synthesis matrix overflows)
MAX_WEIGHT = 1e6
#: JSON nesting deeper than this is refused before parsing (the schema itself needs 5 levels)
_MAX_JSON_DEPTH = 16
#: two landmarks closer than this fraction of their set's extent coincide
_COINCIDE = 1e-9
#: singular values of the centred landmarks below this fraction of the largest count as zero
_RANK_TOLERANCE = 1e-6
#: rays start this fraction of the shape diagonal inside the surface (to leave their own faces)
_RAY_OFFSET = 1e-7


class DegenerateLandmarksWarning(UserWarning):
    """Landmarks with fewer than 4 affinely independent points on a shape (see :func:`warn_if_degenerate`)."""


def max_landmark_pairs(environ=None) -> int | None:
    """The landmark cap: ``VHMA_MAX_LANDMARKS`` (an integer; ``0`` or ``none``: no limit) or
    :data:`MAX_LANDMARK_PAIRS`."""
    text = (os.environ if environ is None else environ).get("VHMA_MAX_LANDMARKS")
    if text is None or not text.strip():
        return MAX_LANDMARK_PAIRS
    if text.strip().lower() in ("0", "none"):
        return None
    try:
        value = int(text)
    except ValueError:
        raise InvalidInputError(f"VHMA_MAX_LANDMARKS must be an integer, 0 or 'none', got {text!r}") from None
    if value < 0:
        raise InvalidInputError(f"VHMA_MAX_LANDMARKS must not be negative, got {value}")
    return value


def max_file_bytes(environ=None, kind: str = "json") -> int | None:
    """The largest landmark file read (None: no limit): for JSON and ``.cons`` 400 bytes per allowed pair and
    at least 4 MiB; for YAML marker lists (slower to parse) 100 bytes per marker and at least 256 KiB."""
    cap = max_landmark_pairs(environ)
    if cap is None:
        return None
    if kind in (".yml", ".yaml", "yaml"):
        return max(_MIN_YAML_BYTES, _YAML_BYTES_PER_PAIR * cap)
    return max(_MIN_FILE_BYTES, _FILE_BYTES_PER_PAIR * cap)


def _check_total(count: int, where: str, what: str = "landmark pairs") -> None:
    cap = max_landmark_pairs()
    if cap is not None and count > cap:
        raise InvalidInputError(f"{where}: {count} {what}, more than the limit of {cap} "
                                "(VHMA_MAX_LANDMARKS raises it)")


def _show(value) -> str:
    """A short ``repr`` for error messages (bounded, however big or deep the value)."""
    return reprlib.repr(value)


# ---- shapes -------------------------------------------------------------------------------------


@dataclass
class Shape:
    """A reference shape for landmark placement: points and (optionally) surface triangles."""

    points: np.ndarray
    triangles: np.ndarray | None = None

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.points.max(0) - self.points.min(0)))


def shape_of(obj) -> Shape:
    """The :class:`Shape` of a :class:`vhma.Sequence`, an opened ``.vhma`` file, or a point array.

    Surface triangles come from ``faces``, else the boundary of ``tets``, else fan-triangulated
    ``polygons``; bare points have none.
    """
    if isinstance(obj, Shape):
        return obj
    if isinstance(obj, np.ndarray):
        return Shape(np.asarray(obj, dtype=np.float64).reshape(-1, 3))
    points = np.asarray(obj.reference, dtype=np.float64)
    tris = None
    faces = getattr(obj, "faces", None)
    tets = getattr(obj, "tets", None)
    polygons = getattr(obj, "polygons", None)
    if faces is not None and len(faces):
        tris = np.asarray(faces, dtype=np.int64)
    elif tets is not None and len(tets):
        tris = tet_boundary(np.asarray(tets, dtype=np.int64))
    elif polygons is not None:
        idx, off = (np.asarray(x, dtype=np.int64) for x in polygons)
        out = []
        for i in range(off.size - 1):
            poly = idx[off[i] : off[i + 1]]
            for j in range(1, poly.size - 1):
                out.append((poly[0], poly[j], poly[j + 1]))
        tris = np.asarray(out, dtype=np.int64).reshape(-1, 3) if out else None
    return Shape(points, tris)


def _first_hit(origin: np.ndarray, direction: np.ndarray, tri_pts: np.ndarray, skip: np.ndarray) -> float:
    """Distance along ``direction`` to the first triangle hit (Moller-Trumbore), or inf."""
    p0, p1, p2 = tri_pts[:, 0], tri_pts[:, 1], tri_pts[:, 2]
    e1, e2 = p1 - p0, p2 - p0
    pvec = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-300
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
    tvec = origin - p0
    u = np.einsum("ij,ij->i", tvec, pvec) * inv
    qvec = np.cross(tvec, e1)
    v = (qvec @ direction) * inv
    t = np.einsum("ij,ij->i", e2, qvec) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & ~skip
    return float(t[hit].min()) if hit.any() else math.inf


def move_inside(shape: Shape, vertices, names=None, what: str = "landmark") -> np.ndarray:
    """Move surface vertices of ``shape`` to the midpoint of their inward normal chord.

    Parameters
    ----------
    shape : Shape
        Must have surface triangles.
    vertices : array_like of int
        Vertex indices.
    names : sequence of str, optional
        Labels used in error messages.

    Returns
    -------
    ndarray, shape (k, 3)
    """
    idx = np.asarray(vertices, dtype=np.int64).reshape(-1)
    if shape.triangles is None:
        raise InvalidInputError(
            f"{what}s given as surface vertices need a shape with faces to be moved inside; "
            "give interior points instead, or set \"inward\": \"none\""
        )
    P, tris = shape.points, shape.triangles
    normals = vertex_normals(P, tris)
    tri_pts = P[tris]
    eps = _RAY_OFFSET * shape.diagonal
    out = np.empty((idx.size, 3))
    for n_i, v in enumerate(idx):
        n = normals[v]
        label = names[n_i] if names is not None else f"{what} vertex {int(v)}"
        if not np.any(n):
            raise InvalidInputError(f"{label}: vertex {int(v)} has no surface normal (not on any face)")
        skip = (tris == v).any(axis=1)
        for direction in (-n, n):
            t = _first_hit(P[v] + eps * direction, direction, tri_pts, skip)
            if math.isfinite(t):
                out[n_i] = P[v] + direction * (0.5 * (t + eps))
                break
        else:
            raise InvalidInputError(
                f"{label}: no surface found along the normal of vertex {int(v)} (is the shape closed?)"
            )
    return out


# ---- landmark description -----------------------------------------------------------------------


@dataclass
class LandmarkPair:
    """One correspondence: each side is a point (3,) or a vertex index (int)."""

    source: Any
    target: Any
    name: str | None = None
    weight: float = 1.0
    #: the turn ``C`` (3, 3) between the two rest poses at this pair (None: they correspond)
    rest_rotation: Any = None


@dataclass
class Segment:
    """Two corresponding medial segments, sampled into ``samples`` point pairs."""

    source: np.ndarray  # (2, 3)
    target: np.ndarray  # (2, 3)
    samples: int = 4
    name: str | None = None
    weight: float = 1.0

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        t = np.array([0.5]) if self.samples == 1 else np.linspace(0.0, 1.0, self.samples)
        s = self.source[0] + t[:, None] * (self.source[1] - self.source[0])
        g = self.target[0] + t[:, None] * (self.target[1] - self.target[0])
        return s, g


@dataclass
class ResolvedLandmarks:
    """Landmarks as interior points, ready for :class:`vhma.retarget.transfer.TransferOperator`."""

    source: np.ndarray
    target: np.ndarray
    anchor: int
    fixed: list[int]
    pinned: np.ndarray
    weights: np.ndarray
    names: list[str]
    #: per landmark, the rest-pose turn ``C`` (k, 3, 3) applied to its source Jacobian (None: none)
    rest_rotations: np.ndarray | None = None


@dataclass
class Landmarks:
    """Landmark pairs, segments, anchor and fixed constraints (see the module docstring).

    Examples
    --------
    >>> import vhma
    >>> lm = vhma.Landmarks.from_dict({"pairs": [{"source": [0, 0, 0], "target": [1, 1, 1]}]})
    >>> lm.n_pairs
    1
    """

    pairs: list[LandmarkPair] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    anchor: int = 0
    fixed: list[Any] = field(default_factory=list)
    inward: str = "ray"

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, doc: dict, where: str = "landmarks") -> Landmarks:
        """Validate and build from the JSON schema; errors name the offending entry."""
        if not isinstance(doc, dict):
            raise InvalidInputError(f"{where}: the top level must be a JSON object")
        unknown = set(doc) - {"version", "pairs", "segments", "anchor", "fixed", "index_base", "inward",
                              "comment", "description", "source", "target"}
        if unknown:
            raise InvalidInputError(f"{where}: unknown key(s) {_show(sorted(unknown))}")
        version = doc.get("version", SCHEMA_VERSION)
        if version != SCHEMA_VERSION:
            raise InvalidInputError(f"{where}: unsupported landmark schema version {_show(version)}")
        base = doc.get("index_base", 0)
        if isinstance(base, bool) or not isinstance(base, int) or base not in (0, 1):
            raise InvalidInputError(f"{where}: index_base must be 0 or 1, got {_show(base)}")
        inward = doc.get("inward", "ray")
        if inward not in ("ray", "none"):
            raise InvalidInputError(f"{where}: inward must be \"ray\" or \"none\", got {_show(inward)}")
        raw_pairs = doc.get("pairs", [])
        raw_segments = doc.get("segments", [])
        if not isinstance(raw_pairs, list) or not isinstance(raw_segments, list):
            raise InvalidInputError(f"{where}: 'pairs' and 'segments' must be lists")
        _check_total(len(raw_pairs) + len(raw_segments), where, "landmark pairs and segments")
        pairs = [_parse_pair(p, base, f"{where}: pairs[{i}]") for i, p in enumerate(raw_pairs)]
        segments, total = [], len(pairs)
        for i, raw in enumerate(raw_segments):
            segments.append(_parse_segment(raw, f"{where}: segments[{i}]"))
            total += segments[-1].samples
            _check_total(total, where, f"landmark pairs (with the samples of segments 0..{i})")
        lm = cls(pairs=pairs, segments=segments, inward=inward)
        total = lm.n_pairs
        if total == 0:
            raise InvalidInputError(f"{where}: no landmark pairs (need 'pairs' or 'segments')")
        anchor = doc.get("anchor", 0)
        if isinstance(anchor, bool) or not isinstance(anchor, int) or not 0 <= anchor < total:
            raise InvalidInputError(f"{where}: anchor must be a pair index in 0..{total - 1}, got {_show(anchor)}")
        lm.anchor = anchor
        raw_fixed = doc.get("fixed", [])
        if not isinstance(raw_fixed, list):
            raise InvalidInputError(f"{where}: 'fixed' must be a list")
        _check_total(len(raw_fixed), where, "'fixed' entries")
        lm.fixed = [_parse_fixed(f, base, total, f"{where}: fixed[{i}]") for i, f in enumerate(raw_fixed)]
        return lm

    @classmethod
    def from_vertex_pairs(cls, pairs, names=None, anchor: int = 0) -> Landmarks:
        """From (k, 2) 0-based ``(source_vertex, target_vertex)`` pairs (marker files)."""
        arr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if arr.size == 0:
            raise InvalidInputError("no marker pairs")
        _check_total(arr.shape[0], "markers", "marker pairs")
        if (arr < 0).any():
            raise InvalidInputError(f"marker pair {int(np.flatnonzero((arr < 0).any(1))[0])} has a negative index")
        lm = cls(pairs=[LandmarkPair(int(s), int(t), None if names is None else names[i])
                        for i, (s, t) in enumerate(arr)])
        if not 0 <= anchor < len(lm.pairs):
            raise InvalidInputError(f"anchor {anchor} out of range")
        lm.anchor = anchor
        return lm

    # -- sizes and export -----------------------------------------------------------------------
    @property
    def n_pairs(self) -> int:
        """Number of point pairs after segment sampling."""
        return len(self.pairs) + sum(s.samples for s in self.segments)

    def to_dict(self) -> dict:
        """The JSON schema form (0-based)."""
        def side(v, key):
            if isinstance(v, (int, np.integer)):
                return {f"{key}_vertex": int(v)}
            return {key: [float(x) for x in v]}

        pairs = []
        for p in self.pairs:
            d = {**side(p.source, "source"), **side(p.target, "target")}
            if p.name:
                d["name"] = p.name
            if p.weight != 1.0:
                d["weight"] = p.weight
            if p.rest_rotation is not None:
                d["rest_rotation"] = np.asarray(p.rest_rotation, dtype=np.float64).tolist()
            pairs.append(d)
        segs = []
        for s in self.segments:
            d = {"source": s.source.tolist(), "target": s.target.tolist(), "samples": s.samples}
            if s.name:
                d["name"] = s.name
            if s.weight != 1.0:
                d["weight"] = s.weight
            segs.append(d)
        fixed = []
        for f in self.fixed:
            if isinstance(f, int):
                fixed.append(f)
            elif isinstance(f, tuple) and f[0] == "vertex":
                fixed.append({"target_vertex": int(f[1])})
            else:
                fixed.append({"target": [float(x) for x in f]})
        out: dict[str, Any] = {"version": SCHEMA_VERSION, "pairs": pairs}
        if segs:
            out["segments"] = segs
        out["anchor"] = self.anchor
        if fixed:
            out["fixed"] = fixed
        if self.inward != "ray":
            out["inward"] = self.inward
        return out

    def save(self, path: str | PathLike) -> None:
        """Write the JSON schema form (atomically)."""

        with atomic_write(Path(path)) as fh:
            fh.write((json.dumps(self.to_dict(), indent=1) + "\n").encode())

    # -- checks -----------------------------------------------------------------------------------
    def validate(self, source_shape, target_shape) -> None:
        """Refuse landmarks that cannot make a transfer, cheaply and before any expensive work.

        Checks the totals (:func:`max_landmark_pairs`), that some weight is positive, that every
        vertex index (pairs and ``fixed``) lies on its shape, and that no two landmarks of a side
        coincide (as given: surface vertices before they are moved inside). Affine degeneracy is only
        warned about, on the resolved points (:func:`warn_if_degenerate`).

        Raises
        ------
        InvalidInputError
            Naming the first offending landmark and the reason.
        """
        total = self.n_pairs
        if total == 0:
            raise InvalidInputError("landmarks: no landmark pairs")
        _check_total(total, "landmarks")
        _check_total(len(self.fixed), "landmarks", "'fixed' entries")
        if not 0 <= self.anchor < total:
            raise InvalidInputError(f"landmarks: anchor {self.anchor} is not a pair index (0..{total - 1})")
        weights = [p.weight for p in self.pairs] + [s.weight for s in self.segments]
        if not any(w > 0 for w in weights):
            raise InvalidInputError(
                f"landmarks: all {total} landmark weights are 0 (at least one pair needs a positive weight)")
        src, tgt = shape_of(source_shape), shape_of(target_shape)
        names = [p.name or f"pair {i}" for i, p in enumerate(self.pairs)]
        for j, seg in enumerate(self.segments):
            names += [f"{seg.name or f'segment {j}'} sample {t}" for t in range(seg.samples)]
        for side, shape in (("source", src), ("target", tgt)):
            n_points = shape.points.shape[0]
            rows = []
            for i, p in enumerate(self.pairs):
                value = getattr(p, side)
                if isinstance(value, (int, np.integer)):
                    if not 0 <= value < n_points:
                        raise InvalidInputError(
                            f"landmark {names[i]}: {side} vertex {int(value)} is out of range "
                            f"(the {side} shape has {n_points} points)")
                    rows.append(shape.points[int(value)])
                else:
                    rows.append(np.asarray(value, dtype=np.float64))
            for seg in self.segments:
                rows.extend(seg.sample()[0 if side == "source" else 1])
            _refuse_coinciding(np.asarray(rows, dtype=np.float64).reshape(-1, 3), side, names)
        for f in self.fixed:
            if isinstance(f, tuple) and f[0] == "vertex" and not 0 <= f[1] < tgt.points.shape[0]:
                raise InvalidInputError(f"fixed target vertex {f[1]} is out of range "
                                        f"(the target shape has {tgt.points.shape[0]} points)")
            if isinstance(f, int) and not 0 <= f < total:
                raise InvalidInputError(f"fixed landmark {f} is not a pair index (0..{total - 1})")

    # -- resolution -----------------------------------------------------------------------------
    def resolve(self, source_shape, target_shape) -> ResolvedLandmarks:
        """Interior point pairs on the two reference shapes (vertex landmarks moved inside).

        Raises
        ------
        InvalidInputError
            If a vertex index is out of range or a surface landmark cannot be moved inside.
        """
        src, tgt = shape_of(source_shape), shape_of(target_shape)
        names: list[str] = []
        q_list: list[np.ndarray | None] = []
        r_list: list[np.ndarray | None] = []
        weights: list[float] = []
        rotations: list[np.ndarray] = []
        vert_q: dict[int, int] = {}
        vert_r: dict[int, int] = {}
        for i, p in enumerate(self.pairs):
            names.append(p.name or f"pair {i}")
            weights.append(p.weight)
            rotations.append(np.eye(3) if p.rest_rotation is None else np.asarray(p.rest_rotation, dtype=np.float64))
            for value, shape, lst, verts, side in ((p.source, src, q_list, vert_q, "source"),
                                                   (p.target, tgt, r_list, vert_r, "target")):
                if isinstance(value, (int, np.integer)):
                    if not 0 <= value < shape.points.shape[0]:
                        raise InvalidInputError(
                            f"landmark {names[-1]}: {side} vertex {int(value)} is out of range "
                            f"(the {side} shape has {shape.points.shape[0]} points)"
                        )
                    verts[i] = int(value)
                    lst.append(None)
                else:
                    lst.append(np.asarray(value, dtype=np.float64))
        for j, s in enumerate(self.segments):
            sq, sr = s.sample()
            for t in range(s.samples):
                names.append(f"{s.name or f'segment {j}'} sample {t}")
                weights.append(s.weight)
                rotations.append(np.eye(3))
                q_list.append(sq[t])
                r_list.append(sr[t])
        for verts, shape, lst, side in ((vert_q, src, q_list, "source"), (vert_r, tgt, r_list, "target")):
            if not verts:
                continue
            keys = list(verts)
            idx = [verts[k] for k in keys]
            if self.inward == "none":
                moved = shape.points[idx]
            else:
                moved = move_inside(shape, idx, names=[f"landmark {names[k]} ({side})" for k in keys])
            for k, p in zip(keys, moved):
                lst[k] = p
        pinned = []
        fixed = []
        for f in self.fixed:
            if isinstance(f, int):
                fixed.append(f)
            elif isinstance(f, tuple) and f[0] == "vertex":
                if not 0 <= f[1] < tgt.points.shape[0]:
                    raise InvalidInputError(f"fixed target vertex {f[1]} is out of range")
                pinned.append(tgt.points[f[1]])
            else:
                pinned.append(np.asarray(f, dtype=np.float64))
        return ResolvedLandmarks(
            source=np.vstack(q_list),
            target=np.vstack(r_list),
            anchor=self.anchor,
            fixed=fixed,
            pinned=np.asarray(pinned, dtype=np.float64).reshape(-1, 3),
            weights=np.asarray(weights, dtype=np.float64),
            names=names,
            rest_rotations=(np.stack(rotations) if any(p.rest_rotation is not None for p in self.pairs)
                            else None),
        )


def _refuse_coinciding(points: np.ndarray, side: str, names=None) -> None:
    """Raise naming the first two of ``points`` that coincide (closer than 1e-9 of the set's extent)."""
    if points.shape[0] < 2:
        return
    from scipy.spatial import cKDTree

    extent = float(np.linalg.norm(np.ptp(points, axis=0))) or 1.0
    close = cKDTree(points).query_pairs(_COINCIDE * extent, output_type="ndarray")
    if close.size:
        i, j = (int(v) for v in close[np.lexsort((close[:, 1], close[:, 0]))[0]])

        def label(k):
            name = names[k] if names is not None and k < len(names) else None
            return f"{k} ({name})" if name and name != f"pair {k}" else f"{k}"
        count = np.unique(close).size
        more = f"; {count} landmarks coincide with another" if count > 2 else ""
        raise InvalidInputError(f"degenerate landmarks: {side} landmarks {label(i)} and {label(j)} coincide "
                                f"(each pair needs its own point on both shapes{more})")


def affine_rank(points, rtol: float = _RANK_TOLERANCE) -> int:
    """The dimension of the affine hull of ``points`` (k, 3): 0 (one point), 1 (a line), 2 (a plane) or 3.

    Singular values of the centred points below ``rtol`` times the largest count as zero.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] < 2:
        return 0
    s = np.linalg.svd(P - P.mean(0), compute_uv=False)
    if not np.isfinite(s).all() or s[0] == 0:
        return 0
    return int((s > rtol * s[0]).sum())


_HULL = {0: "are a single point", 1: "lie on one line", 2: "lie in one plane"}


def degeneracy(source, target) -> str | None:
    """Why landmark sets ``source`` and ``target`` (k, 3) have fewer than 4 affinely independent points
    on a side, or None."""
    k = np.asarray(source).reshape(-1, 3).shape[0]
    ranks = {side: affine_rank(pts) for side, pts in (("source", source), ("target", target))}
    low = {side: r for side, r in ranks.items() if r < 3}
    if not low:
        return None
    if k == 1:
        what = "only 1 landmark pair"
    elif len(set(low.values())) == 1:
        sides = " and ".join(low)
        what = f"the {k} {sides} landmarks {_HULL[next(iter(low.values()))]}"
    else:
        what = " and ".join(f"the {k} {side} landmarks {_HULL[r]}" for side, r in low.items())
    advice = {0: "add pairs", 1: "add pairs off that line", 2: "add pairs off that plane"}[min(low.values())]
    return (f"{what} (fewer than 4 affinely independent points): away from them the transfer is set by the "
            f"smoothness term alone; {advice} unless this is meant (a limb's medial axis)")


def warn_if_degenerate(source, target, stacklevel: int = 2) -> str | None:
    """Warn (:class:`DegenerateLandmarksWarning`) when :func:`degeneracy` finds a reason; returns it."""
    reason = degeneracy(source, target)
    if reason is not None:
        warnings.warn(f"degenerate landmarks: {reason}", DegenerateLandmarksWarning, stacklevel=stacklevel + 1)
    return reason


def _point(value, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InvalidInputError(f"{where} must be 3 numbers, got {_show(value)}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.abs(arr).max() > MAX_COORDINATE:
        raise InvalidInputError(f"{where} must be 3 finite numbers within +-{MAX_COORDINATE:g}, got {_show(value)}")
    return arr


def _index(value, base: int, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidInputError(f"{where} must be an integer vertex index, got {_show(value)}")
    if value - base < 0:
        raise InvalidInputError(f"{where} = {value} is below index_base {base}")
    return value - base


def _parse_pair(p, base: int, where: str) -> LandmarkPair:
    if not isinstance(p, dict):
        raise InvalidInputError(f"{where} must be an object")
    unknown = set(p) - {"source", "target", "source_vertex", "target_vertex", "name", "weight", "rest_rotation"}
    if unknown:
        raise InvalidInputError(f"{where}: unknown key(s) {_show(sorted(unknown))}")
    sides = []
    for side in ("source", "target"):
        has_pt, has_v = side in p, f"{side}_vertex" in p
        if has_pt == has_v:
            raise InvalidInputError(f"{where} needs exactly one of '{side}' or '{side}_vertex'")
        sides.append(_point(p[side], f"{where}.{side}") if has_pt
                     else _index(p[f"{side}_vertex"], base, f"{where}.{side}_vertex"))
    rotation = _rotation(p["rest_rotation"], f"{where}.rest_rotation") if "rest_rotation" in p else None
    return LandmarkPair(sides[0], sides[1], _name(p, where), _weight(p, where), rotation)


def _rotation(value, where: str) -> list[list[float]]:
    """A 3x3 rotation matrix (orthonormal within 1e-6, determinant +1) from a JSON value."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        m = None
    if m is None or m.shape != (3, 3) or not np.isfinite(m).all():
        raise InvalidInputError(f"{where} must be a 3x3 matrix of numbers, got {_show(value)}")
    if np.abs(m @ m.T - np.eye(3)).max() > 1e-6 or np.linalg.det(m) < 0:
        raise InvalidInputError(f"{where} must be a rotation (orthonormal, determinant +1)")
    return m.tolist()


def _name(d: dict, where: str) -> str | None:
    name = d.get("name")
    if name is not None and not isinstance(name, str):
        raise InvalidInputError(f"{where}.name must be a string")
    return name


def _weight(d: dict, where: str) -> float:
    w = d.get("weight", 1.0)
    try:
        ok = not isinstance(w, bool) and isinstance(w, (int, float)) and 0 <= w <= MAX_WEIGHT
    except OverflowError:  # an integer beyond float range
        ok = False
    if not ok:
        raise InvalidInputError(f"{where}.weight must be a non-negative number up to {MAX_WEIGHT:g}, got {_show(w)}")
    return float(w)


def _parse_segment(s, where: str) -> Segment:
    if not isinstance(s, dict):
        raise InvalidInputError(f"{where} must be an object")
    unknown = set(s) - {"source", "target", "samples", "name", "weight"}
    if unknown:
        raise InvalidInputError(f"{where}: unknown key(s) {_show(sorted(unknown))}")
    ends = []
    for side in ("source", "target"):
        if side not in s:
            raise InvalidInputError(f"{where} needs '{side}': two points [p, q]")
        v = s[side]
        if not isinstance(v, list) or len(v) != 2:
            raise InvalidInputError(f"{where}.{side} must be two points [p, q]")
        ends.append(np.stack([_point(v[0], f"{where}.{side}[0]"), _point(v[1], f"{where}.{side}[1]")]))
    n = s.get("samples", 4)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 10_000:
        raise InvalidInputError(f"{where}.samples must be an integer in 1..10000, got {_show(n)}")
    return Segment(ends[0], ends[1], n, _name(s, where), _weight(s, where))


def _parse_fixed(f, base: int, total: int, where: str):
    if isinstance(f, dict):
        keys = set(f)
        if keys == {"pair"}:
            f = f["pair"]
        elif keys == {"target"}:
            return _point(f["target"], f"{where}.target")
        elif keys == {"target_vertex"}:
            return ("vertex", _index(f["target_vertex"], base, f"{where}.target_vertex"))
        else:
            raise InvalidInputError(f"{where} must be a pair index, {{'pair': i}}, {{'target': [x, y, z]}} "
                                    f"or {{'target_vertex': j}}, got {_show(f)}")
    if isinstance(f, bool) or not isinstance(f, int) or not 0 <= f < total:
        raise InvalidInputError(f"{where} must be a pair index in 0..{total - 1}, got {_show(f)}")
    return int(f)


# ---- readers ------------------------------------------------------------------------------------

_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def _json_depth(text: str) -> int:
    """The deepest bracket nesting of JSON ``text`` (brackets inside strings ignored), without parsing it."""
    if "[" not in text and "{" not in text:
        return 0
    raw = np.frombuffer(_JSON_STRING.sub("", text).encode("utf-8", "replace"), np.uint8)
    step = (raw == ord("[")).astype(np.int32) + (raw == ord("{")) - (raw == ord("]")) - (raw == ord("}"))
    return int(np.cumsum(step).max(initial=0))



def _read_cons(text: str, base: int, where: str) -> Landmarks:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InvalidInputError(f"{where}: empty marker file")
    try:
        count = int(lines[0])
    except ValueError:
        raise InvalidInputError(f"{where}: the first line must be the marker count, got {_show(lines[0])}") from None
    _check_total(max(count, len(lines) - 1), where, "markers")
    pairs = []
    for n, ln in enumerate(lines[1:], start=2):
        parts = ln.replace(",", " ").split()
        if len(parts) != 2:
            raise InvalidInputError(f"{where}: line {n} must be 'source, target', got {_show(ln)}")
        try:
            pairs.append((int(parts[0]) - base, int(parts[1]) - base))
        except ValueError:
            raise InvalidInputError(f"{where}: line {n} holds a non-integer index: {_show(ln)}") from None
        if not all(abs(v) < 1 << 62 for v in pairs[-1]):
            raise InvalidInputError(f"{where}: line {n} holds an index beyond any mesh: {_show(ln)}")
    if count != len(pairs):
        raise InvalidInputError(f"{where}: declares {count} markers but holds {len(pairs)}")
    return Landmarks.from_vertex_pairs(pairs)


def _read_yaml(text: str, base: int, where: str) -> Landmarks:
    import yaml

    cap = max_landmark_pairs()
    items = text.count(",") + text.count("\n")  # at least one separator per marker
    if cap is not None and items > 2 * cap + 64:
        raise InvalidInputError(f"{where}: {items} lines or list items, more than the {cap} markers allowed "
                                "(VHMA_MAX_LANDMARKS raises it)")
    try:
        # libyaml when PyYAML has it (ten times faster, and it bounds nesting itself)
        doc = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"{where}: not valid YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise InvalidInputError(f"{where}: YAML nested too deeply for a marker list") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("markers"), list):
        raise InvalidInputError(f"{where}: expected a 'markers' list of \"source:target\" strings")
    _check_total(len(doc["markers"]), where, "markers")
    pairs = []
    for i, m in enumerate(doc["markers"]):
        if not isinstance(m, str):  # (str() of an aliased YAML structure could be enormous)
            raise InvalidInputError(f"{where}: markers[{i}] must be a quoted \"source:target\" string, "
                                    f"got {_show(m)}")
        parts = m.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            pairs.append((int(parts[0]) - base, int(parts[1]) - base))
            if not all(abs(v) < 1 << 62 for v in pairs[-1]):
                raise ValueError
        except ValueError:
            raise InvalidInputError(f"{where}: markers[{i}] must be \"source:target\", got {_show(m)}") from None
    return Landmarks.from_vertex_pairs(pairs)


def load_landmarks(path: str | PathLike, index_base: int | None = None) -> Landmarks:
    """Read landmarks from a ``.json`` (vhma schema), ``.cons`` or ``.yml``/``.yaml`` marker file.

    Parameters
    ----------
    path : path
    index_base : {0, 1}, optional
        How vertex indices count in marker files (default 0); overrides ``index_base`` in JSON.

    Raises
    ------
    InvalidInputError
        On a missing, unreadable or malformed file, naming the offending entry.
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"landmark file not found: {path}")
    limit = max_file_bytes(kind=path.suffix.lower())
    try:
        size = path.stat().st_size
        if limit is not None and size > limit:
            raise InvalidInputError(
                f"{path}: landmark file of {size} bytes, more than the limit of {limit} "
                f"({max_landmark_pairs()} pairs; VHMA_MAX_LANDMARKS raises it)")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"cannot read landmark file {path}: {exc}") from None
    ext = path.suffix.lower()
    base = 0 if index_base is None else index_base
    if base not in (0, 1):
        raise InvalidInputError(f"index_base must be 0 or 1, got {index_base!r}")
    if ext == ".cons":
        return _read_cons(text, base, str(path))
    if ext in (".yml", ".yaml"):
        return _read_yaml(text, base, str(path))
    if ext != ".json":
        raise InvalidInputError(f"unknown landmark file type '{ext}' (use .json, .cons, .yml)")
    depth = _json_depth(text)
    if depth > _MAX_JSON_DEPTH:
        raise InvalidInputError(f"{path}: JSON nested {depth} deep; a landmark file needs at most "
                                f"{_MAX_JSON_DEPTH} levels")
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, or an integer of over 4300 digits
        raise InvalidInputError(f"{path}: not valid JSON: {' '.join(str(exc).split())[:200]}") from None
    if index_base is not None and isinstance(doc, dict):
        doc = {**doc, "index_base": index_base}
    return Landmarks.from_dict(doc, where=str(path))


# ---- suggestions --------------------------------------------------------------------------------


def propose_landmarks(shape, n: int = 40, resolution: int = 96) -> dict:
    """Candidate interior landmarks on the medial axis of ``shape`` (SDT section 2).

    The shape is voxelised (surface samples, closing, hole filling), its voxel skeleton computed with
    :func:`skimage.morphology.skeletonize` (or, where thinning leaves fewer than ``n`` voxels, the
    ridge of the distance transform), and ``n`` skeleton voxels chosen by farthest-point sampling.
    Each candidate carries its medial radius (distance to the voxelised surface). On a terminal the
    stages show as a progress bar (:mod:`vhma.progress`).

    Parameters
    ----------
    shape : Sequence, VhmaFile, ndarray or path
        The shape (its reference pose).
    n : int
        Number of candidates.
    resolution : int
        Voxels along the longest side of the bounding box.

    Returns
    -------
    dict
        ``{"version": 1, "candidates": [{"point": [x, y, z], "radius": r}, ...], "voxel": pitch}``,
        JSON-serialisable.
    """
    shp = shape_of(shape)
    P = shp.points
    if P.shape[0] < 4:
        raise InvalidInputError("need at least 4 points to propose landmarks")
    # the stages: surface samples, voxels (closing, hole filling), distance transform, skeleton, sampling
    with Progress(5, "landmarks", unit="step") as bar:
        return _propose(shp, n, resolution, bar)


def _propose(shp, n: int, resolution: int, bar: Progress) -> dict:
    """:func:`propose_landmarks` once the shape is read, its stages shown on ``bar``."""
    from scipy import ndimage
    from skimage.morphology import skeletonize

    P = shp.points
    samples = P
    if shp.triangles is not None and len(shp.triangles):
        T = shp.triangles
        rng = np.random.default_rng(0)
        diag = shp.diagonal
        areas = 0.5 * np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
        pitch_est = diag / resolution
        count = int(min(4_000_000, max(P.shape[0], 8 * areas.sum() / pitch_est**2)))
        pick = rng.choice(T.shape[0], size=count, p=areas / areas.sum())
        u = rng.random((count, 2))
        flip = u.sum(1) > 1
        u[flip] = 1 - u[flip]
        tri = P[T[pick]]
        samples = np.vstack([P, tri[:, 0] + u[:, :1] * (tri[:, 1] - tri[:, 0]) + u[:, 1:] * (tri[:, 2] - tri[:, 0])])
    bar.to(1)
    lo, hi = P.min(0), P.max(0)
    pitch = float((hi - lo).max()) / resolution
    if pitch <= 0:
        raise InvalidInputError("the shape has zero extent")
    pad = 3
    lo_g = lo - pad * pitch
    dims = np.ceil((hi - lo_g) / pitch).astype(int) + pad + 1
    occ = np.zeros(tuple(dims), bool)
    ijk = np.floor((samples - lo_g) / pitch).astype(int)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    occ = ndimage.binary_closing(occ, iterations=1)
    occ = ndimage.binary_fill_holes(occ)
    bar.to(2)
    dist = ndimage.distance_transform_edt(occ) * pitch
    bar.to(3)
    skel = skeletonize(occ) > 0
    method = "voxel skeleton (skimage.morphology.skeletonize)"
    if skel.sum() < n:
        # Lee's thinning can erase symmetric, even-width parts entirely; the ridge of the distance
        # transform (voxels at least as deep as their 26 neighbours) is a cruder medial set that cannot
        # vanish
        skel = occ & (dist >= ndimage.maximum_filter(dist, size=3)) & (dist > 0)
        method = "ridge of the voxel distance transform (the skeleton was too small)"
    bar.to(4)
    pts_idx = np.argwhere(skel)
    if pts_idx.shape[0] == 0:
        raise InvalidInputError("the voxelised shape has no interior (too thin for the resolution?)")
    pts = lo_g + (pts_idx + 0.5) * pitch
    radius = dist[tuple(pts_idx.T)]
    # farthest-point sampling, starting from the deepest skeleton voxel
    n = int(min(n, pts.shape[0]))
    chosen = [int(np.argmax(radius))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for _ in range(n - 1):
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(pts - pts[nxt], axis=1))
    return {
        "version": SCHEMA_VERSION,
        "method": f"{method} + farthest-point sampling",
        "voxel": pitch,
        "candidates": [{"point": pts[i].tolist(), "radius": float(radius[i])} for i in chosen],
    }

"""USD (``.usd``, ``.usda``, ``.usdc``): ``UsdGeomMesh`` / ``UsdGeomPoints`` / ``UsdGeomTetMesh`` point
time samples, read and written with usd-core (``pip install "vhma[usd]"``).

Reading
-------
Every Mesh, Points and TetMesh prim under the stage's pseudo-root (or under ``prim=``, a prim path) is
one component, in stage traversal order (``metadata["component_names"]``: a JSON list of prim paths).
The frames are the union of the ``points`` time samples of those prims, in time-code order (a prim
without a sample at some time contributes USD's interpolated value there); a stage without samples
gives one frame. Points are placed by each prim's local-to-world transform at that time
(``world=False`` keeps them in the prim's own space). ``fps`` is the stage's ``timeCodesPerSecond``.
Topology (``faceVertexCounts``/``faceVertexIndices``, ``tetVertexIndices``) must not change over
time; triangles give ``faces``, other polygons ``polygons`` plus a fan triangulation in ``faces``.
The reference is the ``points`` default value (the value authored without a time) when every prim
has one, else the first frame (``reference="first"`` forces that; an array or a mesh file works too).

Writing
-------
``/Root`` (Xform, the default prim, Y up, ``metersPerUnit`` 1) holds one prim per component
(``component_names`` when present, else ``component_0``...): a Mesh when there are faces, a TetMesh
when there are tets (with its boundary as ``surfaceFaceVertexIndices``), otherwise Points. The
reference is the ``points`` default value, frame ``i`` the time sample at time code ``start + i``
(``start=``, default 0), and ``timeCodesPerSecond``/``framesPerSecond`` are the sequence's fps.
``.usda`` is text, ``.usdc``/``.usd`` the binary crate format. Points are float32 (``point3f[]``).
"""

from __future__ import annotations

import json
import tempfile
from os import PathLike
from pathlib import Path

import numpy as np

from vhma.errors import InvalidInputError, UnsupportedFeatureError, VhmaError
from vhma.geometry import fan_triangulate, tet_boundary
from vhma.io.atomic import atomic_write
from vhma.io.registry import load_sequence
from vhma.sequence import Sequence

__all__ = ["read_usd", "write_usd"]


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise UnsupportedFeatureError('USD needs usd-core: pip install "vhma[usd]"') from None
    return Usd, UsdGeom, Sdf, Vt


def _geometry_prims(stage, UsdGeom, root: str | None):
    start = stage.GetPseudoRoot() if root is None else stage.GetPrimAtPath(root)
    if not start or not start.IsValid():
        raise InvalidInputError(f"no prim at {root}")
    kinds = (UsdGeom.Mesh, UsdGeom.Points) + ((UsdGeom.TetMesh,) if hasattr(UsdGeom, "TetMesh") else ())
    from pxr import Usd

    out = []
    for prim in Usd.PrimRange(start):
        if any(prim.IsA(k) for k in kinds):
            out.append(prim)
    return out


def _constant(attr, name: str, where: str):
    """An attribute's value, refused when it is time-varying (changing topology)."""
    if not attr or not attr.HasAuthoredValue():
        return None
    times = attr.GetTimeSamples()
    value = np.asarray(attr.Get(times[0]) if times and attr.Get() is None else attr.Get())
    for t in times:
        if not np.array_equal(np.asarray(attr.Get(t)), value):
            raise InvalidInputError(f"{where}: {name} changes at time {t}; a sequence needs fixed topology")
    return value


def read_usd(path: str | PathLike, **options) -> Sequence:
    """Read point time samples of the Mesh/Points/TetMesh prims of a USD stage.

    Parameters
    ----------
    path : str or path-like
        ``.usd``, ``.usda`` or ``.usdc``.
    prim : str, optional
        Read only prims at or under this path.
    reference : {"first"}, array_like (m, 3) or str, optional
        Rest pose; default the ``points`` default values when authored, else the first frame.
    world : bool
        Apply each prim's local-to-world transform (default True).
    fps : float, optional
        Override the stage's timeCodesPerSecond.

    Returns
    -------
    Sequence
    """

    try:
        return _read_usd(path, **options)
    except VhmaError:
        raise
    except (RuntimeError, UnicodeError, ValueError, TypeError) as exc:  # pxr's Tf.ErrorException is a RuntimeError
        lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
        raise InvalidInputError(
            f"cannot read {Path(path).name} as USD: {type(exc).__name__}: {lines[-1] if lines else ''}"
        ) from None


def _read_usd(
    path: str | PathLike,
    prim: str | None = None,
    reference=None,
    world: bool = True,
    fps: float | None = None,
    **_options,
) -> Sequence:
    Usd, UsdGeom, _Sdf, _Vt = _pxr()
    path = Path(path)
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException
        first = str(exc).strip().splitlines()
        raise InvalidInputError(f"cannot open {path.name} as USD: {first[-1] if first else exc}") from None
    if stage is None:
        raise InvalidInputError(f"cannot open {path.name} as USD")
    prims = _geometry_prims(stage, UsdGeom, prim)
    if not prims:
        raise InvalidInputError(f"{path.name} has no Mesh, Points or TetMesh prims")
    times = sorted({t for p in prims for t in UsdGeom.PointBased(p).GetPointsAttr().GetTimeSamples()})
    codes = [Usd.TimeCode(t) for t in times] or [Usd.TimeCode.Default()]
    cache_times = codes
    parts_frames, parts_default, faces, polygons, tets, comps = [], [], [], [], [], [0]
    all_tri = True
    for p in prims:
        where = f"{path.name}:{p.GetPath()}"
        attr = UsdGeom.PointBased(p).GetPointsAttr()
        frames = []
        for code in codes:
            value = attr.Get(code)
            if value is None:
                raise InvalidInputError(f"{where}: no points value at time {code.GetValue()}")
            pts = np.asarray(value, dtype=np.float64).reshape(-1, 3)
            if frames and pts.shape != frames[0].shape:
                raise InvalidInputError(
                    f"{where}: {pts.shape[0]} points at time {code.GetValue()}; {frames[0].shape[0]} before"
                )
            frames.append(pts)
        frames = np.stack(frames)
        default = attr.Get(Usd.TimeCode.Default())
        default = None if default is None else np.asarray(default, dtype=np.float64).reshape(-1, 3)
        if world:
            xf = UsdGeom.Xformable(p)
            mats = np.stack([np.asarray(xf.ComputeLocalToWorldTransform(c)) for c in cache_times])
            frames = np.einsum("fnj,fji->fni", frames, mats[:, :3, :3]) + mats[:, None, 3, :3]  # row vectors
            if default is not None:
                m0 = np.asarray(xf.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
                default = default @ m0[:3, :3] + m0[3, :3]
        n = frames.shape[1]
        if default is not None and default.shape[0] != n:
            default = None
        offset = comps[-1]
        if p.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(p)
            counts = _constant(mesh.GetFaceVertexCountsAttr(), "faceVertexCounts", where)
            indices = _constant(mesh.GetFaceVertexIndicesAttr(), "faceVertexIndices", where)
            if counts is not None and indices is not None and counts.size:
                counts, indices = counts.astype(np.int64), indices.astype(np.int64)
                if counts.sum() != indices.size or np.any(counts < 3):
                    raise InvalidInputError(f"{where}: faceVertexCounts do not match faceVertexIndices")
                if indices.min() < 0 or indices.max() >= n:
                    raise InvalidInputError(f"{where}: faceVertexIndices outside 0..{n - 1}")
                off = np.concatenate([[0], np.cumsum(counts)])
                polygons.append((indices + offset, counts))
                all_tri &= bool(np.all(counts == 3))

                faces.append(fan_triangulate(indices, off) + offset)
        elif hasattr(UsdGeom, "TetMesh") and p.IsA(UsdGeom.TetMesh):
            tm = UsdGeom.TetMesh(p)
            tv = _constant(tm.GetTetVertexIndicesAttr(), "tetVertexIndices", where)
            if tv is not None and tv.size:
                tv = tv.astype(np.int64).reshape(-1, 4)
                if tv.min() < 0 or tv.max() >= n:
                    raise InvalidInputError(f"{where}: tetVertexIndices outside 0..{n - 1}")
                tets.append(tv + offset)
            sf = _constant(tm.GetSurfaceFaceVertexIndicesAttr(), "surfaceFaceVertexIndices", where)
            if sf is not None and sf.size:
                tri = sf.astype(np.int64).reshape(-1, 3)
                faces.append(tri + offset)
                polygons.append((tri.reshape(-1) + offset, np.full(tri.shape[0], 3)))
        parts_frames.append(frames)
        parts_default.append(default)
        comps.append(offset + n)
    frames = np.concatenate(parts_frames, axis=1)
    if isinstance(reference, str) and reference == "first":
        ref = None
    elif reference is None:
        ref = np.concatenate(parts_default) if all(d is not None for d in parts_default) else None
    elif isinstance(reference, str | PathLike):

        ref = load_sequence(reference).reference
    else:
        ref = np.asarray(reference, dtype=np.float64)
    poly = None
    if polygons and not all_tri:
        idx = np.concatenate([p[0] for p in polygons])
        counts = np.concatenate([p[1] for p in polygons])
        poly = (idx, np.concatenate([[0], np.cumsum(counts)]))
    stage_fps = stage.GetTimeCodesPerSecond() or 24.0
    seq = Sequence(
        frames=frames,
        reference=ref,
        faces=np.concatenate(faces) if faces else None,
        tets=np.concatenate(tets) if tets else None,
        polygons=poly,
        components=np.asarray(comps) if len(prims) > 1 else None,
        fps=float(stage_fps if fps is None else fps),
    )
    seq.metadata.update(
        {
            "source": str(path),
            "component_names": json.dumps([str(p.GetPath()) for p in prims]),
            "start_time_code": repr(float(times[0])) if times else "default",
            "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
        }
    )
    return seq


def _prim_name(name: str, index: int, used: set) -> str:
    from pxr import Tf

    base = Tf.MakeValidIdentifier(name.rsplit("/", 1)[-1]) if name else f"component_{index}"
    out, k = base, 1
    while out in used:
        out, k = f"{base}_{k}", k + 1
    used.add(out)
    return out


def write_usd(seq: Sequence, path: str | PathLike, start: float = 0.0, **_options) -> None:
    """Write ``seq`` as a USD stage with one point-based prim per component, atomically.

    Parameters
    ----------
    seq : Sequence
    path : str or path-like
        ``.usda`` (text), ``.usdc`` or ``.usd`` (binary).
    start : float
        Time code of the first frame.
    """
    Usd, UsdGeom, Sdf, Vt = _pxr()
    path = Path(path)
    comps = seq.components if seq.components is not None else np.array([0, seq.n_points])
    try:
        names = json.loads(seq.metadata.get("component_names", "[]"))
    except (TypeError, ValueError):
        names = []
    if not isinstance(names, list) or len(names) != comps.size - 1:
        names = []
    with tempfile.TemporaryDirectory(prefix="vhma-usd-") as tmp:
        tmp_path = Path(tmp) / f"stage{path.suffix.lower()}"
        stage = Usd.Stage.CreateNew(str(tmp_path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(seq.fps)
        stage.SetFramesPerSecond(seq.fps)
        stage.SetStartTimeCode(start)
        stage.SetEndTimeCode(start + seq.n_frames - 1)
        root = UsdGeom.Xform.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        used: set = set()
        for c in range(comps.size - 1):
            a, b = int(comps[c]), int(comps[c + 1])
            name = _prim_name(str(names[c]) if names else "", c, used)
            prim_path = f"/Root/{name}"
            faces = _select(seq.faces, a, b)
            tets = _select(seq.tets, a, b)
            if tets is not None and hasattr(UsdGeom, "TetMesh"):
                geom = UsdGeom.TetMesh.Define(stage, prim_path)
                geom.GetTetVertexIndicesAttr().Set(Vt.Vec4iArray.FromNumpy(tets.astype(np.int32)))

                surface = faces if faces is not None else tet_boundary(tets)
                geom.GetSurfaceFaceVertexIndicesAttr().Set(Vt.Vec3iArray.FromNumpy(surface.astype(np.int32)))
            elif faces is not None or seq.polygons is not None:
                geom = UsdGeom.Mesh.Define(stage, prim_path)
                counts, indices = _mesh_topology(seq, a, b)
                geom.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
                geom.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
                geom.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
            else:
                geom = UsdGeom.Points.Define(stage, prim_path)
            attr = geom.GetPointsAttr()
            attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(seq.reference[a:b], dtype=np.float32)))
            for i in range(seq.n_frames):
                frame = np.ascontiguousarray(seq.frames[i, a:b], dtype=np.float32)
                attr.Set(Vt.Vec3fArray.FromNumpy(frame), Usd.TimeCode(start + i))
            lo = seq.frames[:, a:b].min(axis=(0, 1))
            hi = seq.frames[:, a:b].max(axis=(0, 1))
            geom.GetExtentAttr().Set(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
        stage.GetRootLayer().Save()
        data = tmp_path.read_bytes()
    with atomic_write(path) as fh:
        fh.write(data)


def _select(arr, a: int, b: int):
    """Rows of an index array whose first index lies in [a, b), shifted to the component (or None)."""
    if arr is None:
        return None
    sel = arr[(arr[:, 0] >= a) & (arr[:, 0] < b)]
    if sel.size and (sel.min() < a or sel.max() >= b):
        raise InvalidInputError("connectivity crosses components; USD prims cannot share points")
    return sel - a if sel.size else None


def _mesh_topology(seq: Sequence, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    if seq.polygons is not None:
        idx, off = seq.polygons
        first = idx[off[:-1]]
        keep = (first >= a) & (first < b)
        counts = np.diff(off)[keep]
        starts = off[:-1][keep]
        indices = np.concatenate([idx[s : s + k] for s, k in zip(starts, counts)]) if counts.size else idx[:0]
        if indices.size and (indices.min() < a or indices.max() >= b):
            raise InvalidInputError("polygons cross components; USD prims cannot share points")
        return counts, indices - a
    faces = _select(seq.faces, a, b)
    if faces is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.full(faces.shape[0], 3), faces.reshape(-1)

#: the formats this module reads and writes: (name, extensions, reader, writer, description)
FORMATS = (
    ("usd", (".usd", ".usda", ".usdc"), read_usd, write_usd,
     "USD stage: Mesh/Points/TetMesh points time samples (usd-core)"),
)

"""A fallback cage generator for transfer, used only while :func:`vhma.make_cage` is unavailable.

Voxelise the shape, fill and dilate the occupancy, extract its boundary with marching cubes, simplify
to the face budget with quadric decimation, and push the cage outward until every point is strictly
inside. It follows the envelope/simplify/offset recipe of the SDT paper (section 4.1) coarsely.
"""

from __future__ import annotations

import warnings

import numpy as np

from vhma.basis.harmonic import HarmonicBasis
from vhma.cage.cage import Cage
from vhma.errors import DegenerateCageError, InvalidInputError

__all__ = ["voxel_cage"]


def _occupancy(points: np.ndarray, lo: np.ndarray, pitch: float, shape: tuple[int, int, int]) -> np.ndarray:
    idx = np.floor((points - lo) / pitch).astype(int)
    idx = np.clip(idx, 0, np.array(shape) - 1)
    occ = np.zeros(shape, bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return occ


def voxel_cage(points, faces=None, max_faces: int = 500, resolution: int = 48, margin: float = 0.02) -> Cage:
    """A closed cage of at most about ``max_faces`` triangles around ``points`` (m, 3).

    Tries a few voxel resolutions when decimation produces a non-manifold mesh; see :func:`_attempt`.
    """
    last = None
    for res, marg in ((resolution, margin), (resolution + 8, margin), (resolution - 8, 1.5 * margin),
                      (resolution + 16, 1.5 * margin)):
        try:
            return _attempt(points, faces, max_faces, res, marg)
        except InvalidInputError as exc:
            last = exc
    raise last


def _attempt(points, faces, max_faces: int, resolution: int, margin: float) -> Cage:
    """A closed cage of at most about ``max_faces`` triangles around ``points`` (m, 3).

    Parameters
    ----------
    points : array_like, shape (m, 3)
    faces : array_like, optional
        Triangles of the shape; their area is sampled so thin parts are not missed.
    max_faces : int
    resolution : int
        Voxels along the longest side.
    margin : float
        Dilation as a fraction of the bounding-box diagonal.
    """
    import fast_simplification
    from scipy import ndimage
    from skimage.measure import marching_cubes


    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    samples = P
    if faces is not None and len(faces):
        F = np.asarray(faces, dtype=np.int64)
        rng = np.random.default_rng(0)
        u = rng.random((F.shape[0], 4, 2))
        flip = u.sum(-1) > 1
        u[flip] = 1 - u[flip]
        tri = P[F]
        s = tri[:, None, 0] + u[..., :1] * (tri[:, None, 1] - tri[:, None, 0]) + u[..., 1:] * (
            tri[:, None, 2] - tri[:, None, 0])
        samples = np.vstack([P, s.reshape(-1, 3)])
    lo, hi = P.min(0), P.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if diag == 0:
        raise InvalidInputError("cannot cage a shape whose points all coincide")
    pitch = float((hi - lo).max()) / resolution
    dil = max(1, int(round(margin * diag / pitch)))
    pad = dil + 3
    lo_g = lo - pad * pitch
    shape = tuple(int(v) for v in np.ceil((hi - lo_g + pad * pitch) / pitch).astype(int) + 1)
    occ = _occupancy(samples, lo_g, pitch, shape)
    occ = ndimage.binary_closing(occ, iterations=2)
    occ = ndimage.binary_fill_holes(occ)
    occ = ndimage.binary_dilation(occ, iterations=dil)
    field = ndimage.gaussian_filter(occ.astype(np.float32), 1.0)
    verts, tris, _, _ = marching_cubes(field, 0.5)
    verts = verts * pitch + lo_g
    target = min(1.0, max(0.0, 1.0 - max_faces / max(len(tris), 1)))
    V, Fc = fast_simplification.simplify(verts.astype(np.float32), tris.astype(np.int32), target_reduction=target)
    V = np.asarray(V, dtype=np.float64)
    Fc = np.asarray(Fc, dtype=np.int64)
    for _ in range(12):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # marching cubes' orientation: Cage flips it
                cage = Cage(V, Fc)
        except DegenerateCageError as exc:
            raise InvalidInputError(f"fallback cage generation failed: {exc}") from None
        basis = HarmonicBasis(cage)
        inside = basis.inside(P, clearance=1e-4 * diag)
        if inside.all():
            return cage
        # push vertices outward along their area-weighted normals
        mesh = cage.to_trimesh()
        V = V + 0.5 * pitch * np.asarray(mesh.vertex_normals)
        Fc = np.asarray(cage.faces)
    raise InvalidInputError("fallback cage generation could not enclose every point")

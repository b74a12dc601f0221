"""The envelope step of cage generation: a distance field of the shape, thresholded and meshed.

The shape is a dense set of surface samples (and its points). Its unsigned distance is sampled on a
regular grid (KD-tree queries, exact to the sample spacing); the envelope solid is every node within
the offset of the shape, with enclosed cavities filled, and its boundary is extracted with marching
cubes. Because the solid is a set of grid cells padded by empty space, the surface is closed and
oriented by construction, whatever the input was (a soup, several components, bare points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vhma.progress import Progress

__all__ = ["sample_triangles", "DistanceGrid", "envelope_surface", "fill_holes"]

#: grid nodes per nearest-sample query (the progress bar's step; each node's answer is its own)
_QUERY_BLOCK = 1 << 16


def sample_triangles(vertices: np.ndarray, triangles: np.ndarray, spacing: float) -> np.ndarray:
    """Deterministic samples of triangles on a barycentric lattice no coarser than ``spacing``.

    Every point of every triangle lies within about ``spacing`` of a sample or of a triangle corner
    (the lattices leave their corners out and triangles smaller than ``spacing`` give only their
    centroid: callers add the corners, which are the shape's points). Triangles are grouped by their
    lattice size so each group is one vectorised product.
    """
    V = np.asarray(vertices, dtype=np.float64)
    T = V[np.asarray(triangles, dtype=np.int64)]
    if T.shape[0] == 0:
        return np.zeros((0, 3))
    longest = np.linalg.norm(T - np.roll(T, -1, axis=1), axis=2).max(axis=1)
    steps = np.clip(np.ceil(longest / spacing), 1, 256).astype(np.int64)
    out = [T[steps == 1].mean(axis=1)]  # small triangles: the centroid (the corners are points already)
    for n in np.unique(steps[steps > 1]):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        keep[0, 0] = keep[n, 0] = keep[0, n] = False  # the corners: the shape's points
        b1, b2 = i[keep] / n, j[keep] / n
        bary = np.stack([1 - b1 - b2, b1, b2], axis=1)  # (s, 3)
        group = T[steps == n]  # (g, 3, 3)
        out.append(np.einsum("sk,gkd->gsd", bary, group).reshape(-1, 3))
    return np.concatenate(out)


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``scipy.ndimage.binary_fill_holes(mask)`` (6-connected background), from one labelling.

    The background components (6-connected) that touch the array's boundary are the outside; every
    other background node is a hole and is filled. The same array as SciPy's, which instead grows
    the outside from the boundary one layer per pass.

    Parameters
    ----------
    mask : bool array
        The solid.

    Returns
    -------
    bool array of ``mask``'s shape
        The solid with its enclosed cavities filled.
    """
    from scipy import ndimage

    mask = np.asarray(mask, dtype=bool)
    if mask.ndim == 0 or mask.size == 0:
        return mask.copy()
    labels, n = ndimage.label(~mask)
    border = [np.take(labels, i, axis=axis).reshape(-1) for axis in range(mask.ndim) for i in (0, -1)]
    outside = np.zeros(n + 1, bool)
    outside[np.concatenate(border)] = True
    outside[0] = False  # label 0: the solid
    return ~outside[labels]


def _distinct_rows(X: np.ndarray) -> np.ndarray:
    """The rows of ``X`` without exact repeats (bitwise equal coordinates), first occurrences in order.

    Rows are grouped by a hash of their bits and a row equal to its predecessor in that order is
    dropped; a repeat that a hash collision separates from its twin is kept (harmless).
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    if X.shape[0] < 2:
        return X
    bits = X.view(np.uint64)
    h = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)
    h ^= bits[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)
    h ^= bits[:, 2] * np.uint64(0x165667B19E3779F9)
    order = np.argsort(h, kind="stable")
    b = bits[order]
    repeat = (h[order[1:]] == h[order[:-1]]) & (b[1:] == b[:-1]).all(axis=1)
    keep = np.ones(X.shape[0], bool)
    keep[order[1:][repeat]] = False
    return X[keep]


@dataclass
class DistanceGrid:
    """Unsigned distance from the nodes of a regular grid to a point set.

    Attributes
    ----------
    origin : (3,) float
        Position of node ``(0, 0, 0)``.
    step : float
        Node spacing.
    distance : (nx, ny, nz) float
        Distance to the nearest sample, capped at ``cutoff``.
    cutoff : float
    direction : (nx, ny, nz, 3) float
        Unit vector from the nearest sample to the node (zero beyond the cutoff or on a sample).
    """

    origin: np.ndarray
    step: float
    distance: np.ndarray
    cutoff: float
    direction: np.ndarray

    @classmethod
    def build(cls, samples: np.ndarray, step: float, margin: float, cutoff: float) -> DistanceGrid:
        """Grid covering the samples' bounding box plus ``margin`` (and two empty layers)."""
        from scipy.spatial import cKDTree

        lo = samples.min(axis=0) - margin - 2 * step
        hi = samples.max(axis=0) + margin + 2 * step
        shape = np.ceil((hi - lo) / step).astype(np.int64) + 1
        # Only nodes near a sample can be closer than the cutoff: query that narrow band. A node within
        # the cutoff of a sample lies within ``cutoff / step + sqrt(3) / 2`` (grid units) of the
        # sample's nearest node, so the band is a Euclidean distance transform's sublevel set (the
        # rest stays empty).
        from scipy import ndimage

        node = np.clip(np.rint((samples - lo) / step).astype(np.int64), 0, shape - 1)
        occupied = np.ones(tuple(shape), bool)
        occupied[node[:, 0], node[:, 1], node[:, 2]] = False
        band = ndimage.distance_transform_edt(occupied) <= cutoff / step + 0.5 * np.sqrt(3.0) + 1e-6
        ijk = np.argwhere(band)
        # repeated samples (corners shared by triangles, the points among the samples) change no
        # distance: the tree holds each coordinate once
        # (leaves of 64 points: the queries are nearest-neighbour searches among dense samples, where
        # larger leaves visit fewer nodes; the distances do not depend on the leaf size)
        tree = cKDTree(_distinct_rows(samples), leafsize=64, compact_nodes=False, balanced_tree=False)
        unique = tree.data
        where = lo + step * ijk
        dist = np.empty(len(where))
        nearest = np.empty(len(where), dtype=np.intp)
        with Progress(len(where), "cage: envelope", unit="node") as bar:  # each node's query on its own
            for a in range(0, len(where), _QUERY_BLOCK):
                b = min(a + _QUERY_BLOCK, len(where))
                dist[a:b], nearest[a:b] = tree.query(where[a:b], k=1, distance_upper_bound=cutoff, workers=-1)
                bar.update(b - a)
        d = np.full(tuple(shape), float(cutoff))
        d[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = np.minimum(dist, cutoff)
        direction = np.zeros(tuple(shape) + (3,))
        found = np.isfinite(dist) & (dist > 0)
        u = where[found] - unique[nearest[found]]
        sel = ijk[found]
        direction[sel[:, 0], sel[:, 1], sel[:, 2]] = u / dist[found, None]
        return cls(lo, float(step), d, float(cutoff), direction)

    def nodes_to_world(self, ijk: np.ndarray) -> np.ndarray:
        return self.origin + self.step * np.asarray(ijk, dtype=np.float64)

    def world_to_nodes(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X, dtype=np.float64) - self.origin) / self.step

    def sample(self, field: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Trilinear interpolation of a node field at world points ``X`` (clamped to the grid)."""
        from scipy.ndimage import map_coordinates

        coords = self.world_to_nodes(X).T
        return map_coordinates(field, coords, order=1, mode="nearest")


def envelope_surface(
    grid: DistanceGrid, offset: np.ndarray | float, inside: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed outward surface of ``{x : distance(x) <= offset(x)}`` with its cavities filled.

    Parameters
    ----------
    grid : DistanceGrid
    offset : float or array of the grid's shape
        Offset distance per node.
    inside : (s, 3) float, optional
        Points the surface must enclose whatever the offset (the shape's samples). The eight nodes
        of each one's grid cell are put a grid step deep inside the solid, so a thin part that the
        offset and the smoothing would lose (a sheet, a thin tail) stays in the envelope, about half
        a step inside it.

    Returns
    -------
    vertices : (n, 3) float
    faces : (k, 3) int, outward
    solid : bool array of the grid's shape
        The filled envelope solid (nodes).
    """
    from scipy import ndimage
    from skimage.measure import marching_cubes

    field = grid.distance - offset
    stamp = None
    if inside is not None and len(inside):
        shape = np.array(field.shape)
        cell = np.clip(np.floor(grid.world_to_nodes(inside)).astype(np.int64), 0, shape - 2)
        stamp = np.zeros(field.shape, bool)
        for corner in np.ndindex(2, 2, 2):
            c = cell + np.array(corner)
            stamp[c[:, 0], c[:, 1], c[:, 2]] = True
        field = np.where(stamp, np.minimum(field, -grid.step), field)
    solid = fill_holes(field <= 0)
    # Filled cavities must not produce a level set of their own: make them negative. Nodes exactly
    # on the level would give zero-area triangles, so nudge them inside.
    level = np.where(solid & (field > 0), -grid.step, field)
    # A light blur removes the grid's staircase, which otherwise trips the quick decimator into
    # non-manifold collapses; the final cage is pushed out to the clearance anyway.
    level = ndimage.gaussian_filter(level, sigma=0.8, mode="nearest")
    if stamp is not None:
        # the blur must not thin the stamped cells away, nor leave cavities behind them
        level[stamp] = np.minimum(level[stamp], -grid.step)
        cavity = fill_holes(level <= 0) & (level > 0)
        level[cavity] = -0.5 * grid.step
        solid |= stamp | cavity
    level[level == 0] = -1e-9 * grid.step
    verts, faces, _, _ = marching_cubes(level, level=0.0, spacing=(grid.step,) * 3, allow_degenerate=False)
    verts = verts + grid.origin
    faces = faces.astype(np.int64)
    T = verts[faces]
    volume = np.einsum("ij,ij->", T[:, 0], np.cross(T[:, 1], T[:, 2])) / 6.0
    if volume < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces, solid

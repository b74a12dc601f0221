"""The Variational Harmonic Maps basis of a triangle cage.

``a = n_vertices + n_faces`` harmonic functions: one linear-density double layer per cage vertex and
one constant-density single layer per cage face, with ``G(x, xi) = -1 / (4 pi |x - xi|)`` and outward
faces (see ``vhm-basis.md``). Columns are ordered cage vertices first, then cage faces.

This module holds the cage geometry shared by every backend and the numpy reference evaluation; the
OpenCL backend (:mod:`vhma.opencl`) evaluates the same closed forms and must agree with it.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from .backend import resolve_backend
from .cage import Cage
from .errors import InvalidInputError

__all__ = ["HarmonicBasis", "CageGeometry"]

_FOUR_PI = 4.0 * math.pi
#: float64 elements one chunk of points may hold per (point x primitive) temporary
_CHUNK_ELEMENTS = 1 << 20


class CageGeometry:
    """Per-cage constants of the closed forms: undirected edges, face frames and corner terms.

    Attributes
    ----------
    vertices : (nv, 3) float64
    faces : (nf, 3) int64
    edges : (ne, 2) int64, undirected with ``edges[:, 0] < edges[:, 1]``
    edge_length : (ne,) float64
    edge_vector : (ne, 3) float64, ``p_j - p_i`` for the stored direction
    face_edges : (nf, 3) int64, edge index of face edge k (corner k to corner k+1)
    face_edge_sign : (nf, 3) float64, +1 where the face runs along the stored direction
    normal : (nf, 3) unit outward normals
    edge_normal : (nf, 3, 3) in-plane outward unit normal ``m_k`` of face edge k
    bary_gradient : (nf, 3, 3) gradient ``g_k`` of the barycentric coordinate of corner k
    corner_edge : (nf, 3, 3) ``c[k, e] = g_k . m_e``
    corner_to_vertex : sparse (3 nf, nv) incidence of face corners on vertices
    """

    def __init__(self, cage: Cage) -> None:
        V = np.ascontiguousarray(cage.vertices, dtype=np.float64)
        F = np.ascontiguousarray(cage.faces, dtype=np.int64)
        nv, nf = V.shape[0], F.shape[0]
        heads = F.reshape(-1)
        tails = np.roll(F, -1, axis=1).reshape(-1)
        lo, hi = np.minimum(heads, tails), np.maximum(heads, tails)
        keys = lo * nv + hi
        uniq, inverse = np.unique(keys, return_inverse=True)
        edges = np.stack(np.divmod(uniq, nv), axis=1).astype(np.int64)
        self.vertices = V
        self.faces = F
        self.edges = edges
        self.edge_vector = V[edges[:, 1]] - V[edges[:, 0]]
        self.edge_length = np.linalg.norm(self.edge_vector, axis=1)
        self.face_edges = inverse.reshape(nf, 3).astype(np.int64)
        self.face_edge_sign = np.where(heads < tails, 1.0, -1.0).reshape(nf, 3)

        p = V[F]  # (nf, 3 corners, 3)
        l_k = np.roll(p, -1, axis=1) - p  # directed edge k: corner k -> k+1
        cross = np.cross(l_k[:, 0], -l_k[:, 2])  # (p2 - p1) x (p3 - p1)
        area2 = np.linalg.norm(cross, axis=1)
        n = cross / area2[:, None]
        t = l_k / np.linalg.norm(l_k, axis=2, keepdims=True)
        m = np.cross(t, n[:, None, :])
        # g_k = n x l_{k+1} / (2 A): the edge opposite corner k is edge k+1
        g = np.cross(n[:, None, :], np.roll(l_k, -1, axis=1)) / area2[:, None, None]
        self.normal = n
        self.area = 0.5 * area2
        self.edge_normal = m
        self.bary_gradient = g
        self.corner_edge = np.einsum("fkd,fed->fke", g, m)
        self.corner_to_vertex = sp.csr_matrix(
            (np.ones(3 * nf), (np.arange(3 * nf), heads)), shape=(3 * nf, nv)
        )

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edges.shape[0])


def _outer(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., :, None] * v[..., None, :]


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    """``[v]_x`` for an array of vectors (..., 3) -> (..., 3, 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _symmetrize(H: np.ndarray) -> np.ndarray:
    return 0.5 * (H + np.swapaxes(H, -1, -2))


def evaluate_numpy(geom: CageGeometry, X: np.ndarray, order: int):
    """Reference evaluation of the basis at points ``X`` (n, 3), one chunk, no size control.

    Returns ``(values (n, a), gradients (n, a, 3) or None, hessians (n, a, 3, 3) or None)``.
    """
    V, F = geom.vertices, geom.faces
    nv, nf = geom.n_vertices, geom.n_faces
    n = X.shape[0]
    A = V[None, :, :] - X[:, None, :]  # a_v = p_v - x
    R = np.sqrt(np.einsum("nvd,nvd->nv", A, A))

    # ---- edges (undirected, stored direction i -> j) ----
    ei, ej = geom.edges[:, 0], geom.edges[:, 1]
    a, b = A[:, ei], A[:, ej]
    Ra, Rb = R[:, ei], R[:, ej]
    L = geom.edge_length[None, :]
    ab = np.einsum("ned,ned->ne", a, b)
    axb = np.cross(a, b)
    P = Ra * Rb
    with np.errstate(divide="ignore", invalid="ignore"):
        E = np.where(ab >= 0, P + ab, np.einsum("ned,ned->ne", axb, axb) / (P - ab))
    s = Ra + Rb
    I_edge = np.log1p(L * (s + L) / E)

    # ---- faces ----
    c0, c1, c2 = F[:, 0], F[:, 1], F[:, 2]
    a1, a2, a3 = A[:, c0], A[:, c1], A[:, c2]
    R1, R2, R3 = R[:, c0], R[:, c1], R[:, c2]
    num = np.einsum("nfd,nfd->nf", a1, np.cross(a2, a3))
    den = (
        R1 * R2 * R3
        + np.einsum("nfd,nfd->nf", a1, a2) * R3
        + np.einsum("nfd,nfd->nf", a2, a3) * R1
        + np.einsum("nfd,nfd->nf", a3, a1) * R2
    )
    Omega = 2.0 * np.arctan2(num, den)
    nrm = geom.normal
    h = -np.einsum("nfd,fd->nf", a1, nrm)  # n . (x - p1)
    corners = np.stack([a1, a2, a3], axis=2)  # (n, nf, 3 corners, 3)
    If = I_edge[:, geom.face_edges]  # (n, nf, 3 edges)
    d = np.einsum("fed,nfed->nfe", geom.edge_normal, corners)  # m_e . (p_e - x)
    S = np.einsum("nfe,nfe->nf", d, If) + h * Omega
    cI = np.einsum("fke,nfe->nfk", geom.corner_edge, If)
    phi = 1.0 - np.einsum("fkd,nfkd->nfk", geom.bary_gradient, corners)
    Wc = phi * Omega[..., None] + h[..., None] * cI  # (n, nf, 3)

    C = geom.corner_to_vertex
    values = np.empty((n, nv + nf))
    values[:, :nv] = (C.T @ Wc.reshape(n, 3 * nf).T).T / _FOUR_PI
    values[:, nv:] = -S / _FOUR_PI
    if order == 0:
        return values, None, None

    # ---- first derivatives ----
    ah = a / Ra[..., None]
    bh = b / Rb[..., None]
    u = ah + bh
    gI = (L / E)[..., None] * u  # (n, ne, 3)
    f = s / (P * E)
    K = axb * f[..., None]  # Biot-Savart of the stored direction
    sign = geom.face_edge_sign[None, :, :, None]
    fe = geom.face_edges
    gOmega = (K[:, fe] * sign).sum(axis=2)  # (n, nf, 3)
    gIf = gI[:, fe]  # (n, nf, 3 edges, 3)
    m = geom.edge_normal
    gS = Omega[..., None] * nrm[None] - np.einsum("nfe,fed->nfd", If, m)
    cgI = np.einsum("fke,nfed->nfkd", geom.corner_edge, gIf)  # sum_e c_ke grad I_e
    g = geom.bary_gradient
    gW = (
        Omega[..., None, None] * g[None]
        + phi[..., None] * gOmega[:, :, None, :]
        + cI[..., None] * nrm[None, :, None, :]
        + h[..., None, None] * cgI
    )  # (n, nf, 3 corners, 3)
    grads = np.empty((n, nv + nf, 3))
    gWflat = gW.reshape(n, 3 * nf, 3)
    for dim in range(3):
        grads[:, :nv, dim] = (C.T @ gWflat[:, :, dim].T).T
    grads[:, :nv] /= _FOUR_PI
    grads[:, nv:] = -gS / _FOUR_PI
    if order == 1:
        return values, grads, None

    # ---- second derivatives ----
    eye = np.eye(3)
    inv_a, inv_b = 1.0 / Ra, 1.0 / Rb
    HI = (L / E)[..., None, None] * (
        -(
            (inv_a + inv_b)[..., None, None] * eye
            - _outer(ah, ah) * inv_a[..., None, None]
            - _outer(bh, bh) * inv_b[..., None, None]
        )
        + (s / E)[..., None, None] * _outer(u, u)
    )
    grad_f = (
        -u / (P * E)[..., None]
        + (s / (P * P * E))[..., None] * (Rb[..., None] * ah + Ra[..., None] * bh)
        + (s * s / (P * E * E))[..., None] * u
    )
    dK = f[..., None, None] * _cross_matrix(geom.edge_vector)[None] + _outer(axb, grad_f)
    HOmega = _symmetrize((dK[:, fe] * sign[..., None]).sum(axis=2))  # (n, nf, 3, 3)
    HS = _symmetrize(_outer(nrm[None], gOmega) - np.einsum("fed,nfek->nfdk", m, gIf))
    cHI = np.einsum("fke,nfeij->nfkij", geom.corner_edge, HI[:, fe])
    gO = gOmega[:, :, None, :]
    nr = nrm[None, :, None, :]
    HW = (
        _outer(g[None], gO)
        + _outer(gO, g[None])
        + phi[..., None, None] * HOmega[:, :, None]
        + _outer(nr, cgI)
        + _outer(cgI, nr)
        + h[..., None, None, None] * cHI
    )  # (n, nf, 3, 3, 3)
    hess = np.empty((n, nv + nf, 3, 3))
    HWflat = HW.reshape(n, 3 * nf, 9)
    hv = np.empty((n, nv, 9))
    for k in range(9):
        hv[:, :, k] = (C.T @ HWflat[:, :, k].T).T
    hess[:, :nv] = _symmetrize(hv.reshape(n, nv, 3, 3)) / _FOUR_PI
    hess[:, nv:] = -HS / _FOUR_PI
    return values, grads, hess


class HarmonicBasis:
    """The harmonic basis of a cage, evaluated in closed form.

    Parameters
    ----------
    cage : Cage
        A validated cage (or anything with ``vertices``/``faces`` that :class:`Cage` accepts).
    backend : {"auto", "numpy", "opencl"}, optional
        Evaluation backend; default from ``VHMA_BACKEND`` (``auto``: OpenCL when a device is present).

    Notes
    -----
    The functions are defined off the cage only; evaluate strictly inside (or outside) it. Memory is
    bounded by evaluating points in chunks; only the returned arrays scale with ``N``.

    Examples
    --------
    >>> import numpy as np, vhma
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> cage = vhma.Cage(v, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> basis = vhma.HarmonicBasis(cage, backend="numpy")
    >>> x = np.array([[0.2, 0.2, 0.2]])
    >>> w = basis.affine_coefficients(np.eye(3), np.zeros(3))
    >>> np.allclose(basis.values(x) @ w, x)
    True
    """

    def __init__(self, cage: Cage, backend: str | None = None) -> None:
        if not isinstance(cage, Cage):
            cage = Cage(cage.vertices, cage.faces)
        self.cage = cage
        self.geometry = CageGeometry(cage)
        self._backend_name, self._impl = resolve_backend(backend, self.geometry)

    # -- sizes ------------------------------------------------------------------------------------
    @property
    def n_functions(self) -> int:
        """Number of basis functions ``a``."""
        return self.cage.n_functions

    @property
    def backend(self) -> str:
        """Name of the backend evaluating this basis (``"numpy"`` or ``"opencl"``)."""
        return self._backend_name

    # -- evaluation -------------------------------------------------------------------------------
    def _points(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1 and X.shape[0] == 3:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != 3:
            raise InvalidInputError(f"points must have shape (N, 3), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise InvalidInputError("points hold non-finite coordinates")
        return np.ascontiguousarray(X)

    def evaluate(self, X, order: int = 0):
        """Values and, up to ``order`` (0, 1 or 2), gradients and Hessians at points ``X`` (N, 3).

        Returns
        -------
        tuple
            ``(values (N, a), gradients (N, a, 3) or None, hessians (N, a, 3, 3) or None)``
        """
        if order not in (0, 1, 2):
            raise InvalidInputError(f"order must be 0, 1 or 2, got {order}")
        X = self._points(X)
        if self._impl is not None:
            return self._impl.evaluate(X, order)
        return self._evaluate_numpy(X, order)

    def _evaluate_numpy(self, X: np.ndarray, order: int):
        geom = self.geometry
        N, a = X.shape[0], self.n_functions
        values = np.empty((N, a))
        grads = np.empty((N, a, 3)) if order >= 1 else None
        hess = np.empty((N, a, 3, 3)) if order >= 2 else None
        per_point = (geom.n_edges + 3 * geom.n_faces) * (1, 6, 30)[order]
        chunk = max(1, _CHUNK_ELEMENTS // per_point)
        for start in range(0, N, chunk):
            sl = slice(start, min(N, start + chunk))
            v, g, H = evaluate_numpy(geom, X[sl], order)
            values[sl] = v
            if grads is not None:
                grads[sl] = g
            if hess is not None:
                hess[sl] = H
        return values, grads, hess

    def values(self, X) -> np.ndarray:
        """Basis values at points ``X`` (N, 3) -> (N, a)."""
        return self.evaluate(X, 0)[0]

    def gradients(self, X) -> np.ndarray:
        """Basis gradients at points ``X`` (N, 3) -> (N, a, 3)."""
        return self.evaluate(X, 1)[1]

    def hessians(self, X) -> np.ndarray:
        """Basis Hessians at points ``X`` (N, 3) -> (N, a, 3, 3), symmetric and traceless."""
        return self.evaluate(X, 2)[2]

    def affine_coefficients(self, A, b) -> np.ndarray:
        """Coefficients ``W`` (a, 3) whose map ``x -> W^T h(x)`` equals ``A x + b`` inside the cage.

        Parameters
        ----------
        A : array_like, shape (3, 3)
        b : array_like, shape (3,)
        """
        A = np.asarray(A, dtype=np.float64).reshape(3, 3)
        b = np.asarray(b, dtype=np.float64).reshape(3)
        V = self.geometry.vertices
        W = np.empty((self.n_functions, 3))
        W[: V.shape[0]] = V @ A.T + b
        W[V.shape[0] :] = -(self.geometry.normal @ A.T)
        return W

    def inside(self, X, clearance: float = 0.0) -> np.ndarray:
        """Boolean mask of points strictly inside the cage, by the partition of unity.

        The vertex functions sum to 1 inside and 0 outside (the solid angle of the closed cage over
        4 pi); points are called inside when the sum exceeds 0.5. ``clearance`` (a distance) further
        requires that distance to every cage face.
        """
        X = self._points(X)
        nv = self.cage.n_vertices
        total = np.empty(X.shape[0])
        chunk = max(1, _CHUNK_ELEMENTS // (self.geometry.n_faces + self.geometry.n_edges))
        for start in range(0, X.shape[0], chunk):
            sl = slice(start, start + chunk)
            total[sl] = self.evaluate(X[sl], 0)[0][:, :nv].sum(axis=1)
        mask = total > 0.5
        if clearance > 0 and mask.any():
            from .geometry import point_triangle_distance

            dist = point_triangle_distance(X[mask], self.cage.vertices, self.cage.faces)
            inner = mask.copy()
            inner[mask] = dist > clearance
            mask = inner
        return mask

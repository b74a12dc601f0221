"""The numpy reference evaluation of the basis closed forms (values, gradients, Hessians).

The OpenCL backend (:mod:`vhma.basis.opencl`) evaluates the same closed forms and must agree with it.
"""

from __future__ import annotations

import math

import numpy as np

from vhma.basis.tables import CageGeometry

__all__ = ["evaluate_numpy", "corner_sums"]

_FOUR_PI = 4.0 * math.pi


def corner_sums(values: np.ndarray, rounds: list[tuple[np.ndarray, np.ndarray]], n_vertices: int) -> np.ndarray:
    """``out[:, v] = sum of values[:, c]`` over the corners ``c`` at vertex ``v``, in ascending corner order.

    The summation order is fixed (each vertex's corners in ascending order, from 0.0), so the result
    is the same bit for bit wherever it is computed. It is summed in rounds, round ``j`` adding every
    vertex's ``j``-th corner at once (as many rounds as the largest valence), not corner by corner.

    Parameters
    ----------
    values : ndarray, shape (n, corners)
    rounds : list of (vertices, corners)
        The cage's :attr:`CageGeometry.corner_rounds` (:func:`vhma.basis.tables.corner_rounds`).
    n_vertices : int

    Returns
    -------
    ndarray, shape (n, n_vertices)
    """
    out = np.zeros((values.shape[0], n_vertices))
    for vertices, corners in rounds:
        out[:, vertices] += values[:, corners]
    return out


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
    if order == 0:
        return _values(geom, X), None, None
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

    values = np.empty((n, nv + nf))
    values[:, :nv] = corner_sums(Wc.reshape(n, 3 * nf), geom.corner_rounds, nv) / _FOUR_PI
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
        grads[:, :nv, dim] = corner_sums(gWflat[:, :, dim], geom.corner_rounds, nv)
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
        hv[:, :, k] = corner_sums(HWflat[:, :, k], geom.corner_rounds, nv)
    hess[:, :nv] = _symmetrize(hv.reshape(n, nv, 3, 3)) / _FOUR_PI
    hess[:, nv:] = -HS / _FOUR_PI
    return values, grads, hess


def _values(geom: CageGeometry, X: np.ndarray) -> np.ndarray:
    """The basis values alone (order 0): the closed forms above, one coordinate array per axis.

    Vectors are kept as three (n, k) arrays instead of (n, k, 3) ones, and the dot products of the
    face corners are the edges' (``a1 . a2`` is the dot product of the edge from corner 1 to 2). Each
    sum of three terms is written in the order numpy's ``einsum`` adds them in :func:`evaluate_numpy`
    (``(x + z) + y`` over coordinates, ``(0 + 1) + 2`` over a face's edges), so on the machines
    measured the two give the same values bit for bit (the backends' tolerance covers any other).
    """
    V, F = geom.vertices, geom.faces
    nv, nf = geom.n_vertices, geom.n_faces
    n = X.shape[0]
    Ax = V[None, :, 0] - X[:, 0, None]  # a_v = p_v - x, by coordinate
    Ay = V[None, :, 1] - X[:, 1, None]
    Az = V[None, :, 2] - X[:, 2, None]
    R = np.sqrt((Ax * Ax + Az * Az) + Ay * Ay)

    # ---- edges ----
    ei, ej = geom.edges[:, 0], geom.edges[:, 1]
    ax, ay, az = Ax[:, ei], Ay[:, ei], Az[:, ei]
    bx, by, bz = Ax[:, ej], Ay[:, ej], Az[:, ej]
    Ra, Rb = R[:, ei], R[:, ej]
    L = geom.edge_length[None, :]
    ab = (ax * bx + az * bz) + ay * by
    cx = ay * bz - az * by  # a x b
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    P = Ra * Rb
    with np.errstate(divide="ignore", invalid="ignore"):
        E = np.where(ab >= 0, P + ab, ((cx * cx + cz * cz) + cy * cy) / (P - ab))
    I_edge = np.log1p(L * ((Ra + Rb) + L) / E)

    # ---- faces ----
    c0, c1, c2 = F[:, 0], F[:, 1], F[:, 2]
    corners = [(Ax[:, c], Ay[:, c], Az[:, c]) for c in (c0, c1, c2)]
    (a1x, a1y, a1z), (a2x, a2y, a2z), (a3x, a3y, a3z) = corners
    R1, R2, R3 = R[:, c0], R[:, c1], R[:, c2]
    num = (a1x * (a2y * a3z - a2z * a3y) + a1z * (a2x * a3y - a2y * a3x)) + a1y * (a2z * a3x - a2x * a3z)
    fe = geom.face_edges
    den = R1 * R2 * R3 + ab[:, fe[:, 0]] * R3 + ab[:, fe[:, 1]] * R1 + ab[:, fe[:, 2]] * R2
    Omega = 2.0 * np.arctan2(num, den)
    nrm = geom.normal
    h = -((a1x * nrm[:, 0] + a1z * nrm[:, 2]) + a1y * nrm[:, 1])  # n . (x - p1)
    If = [I_edge[:, fe[:, e]] for e in range(3)]
    m = geom.edge_normal
    d = [(m[:, e, 0] * px + m[:, e, 2] * pz) + m[:, e, 1] * py for e, (px, py, pz) in enumerate(corners)]
    S = ((d[0] * If[0] + d[1] * If[1]) + d[2] * If[2]) + h * Omega
    ce, g = geom.corner_edge, geom.bary_gradient
    Wc = np.empty((n, nf, 3))
    for k, (px, py, pz) in enumerate(corners):
        cI = (ce[:, k, 0] * If[0] + ce[:, k, 1] * If[1]) + ce[:, k, 2] * If[2]
        phi = 1.0 - ((g[:, k, 0] * px + g[:, k, 2] * pz) + g[:, k, 1] * py)
        Wc[:, :, k] = phi * Omega + h * cI

    values = np.empty((n, nv + nf))
    values[:, :nv] = corner_sums(Wc.reshape(n, 3 * nf), geom.corner_rounds, nv) / _FOUR_PI
    values[:, nv:] = -S / _FOUR_PI
    return values

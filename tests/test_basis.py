"""Properties of the harmonic basis (numpy reference), as ``vhm-basis.md`` section 3 validates them.

Every check would fail on a wrong sign or factor of any primitive: exact affine reproduction
(values, Jacobians, zero Hessians) inside convex and strongly non-convex cages, partition of unity
inside and zero outside, symmetric traceless Hessians, agreement with an independent adaptive
quadrature of the defining integrals (section 1.2), finite differences, and the near-surface
accuracy sweep. The reproducing coefficients are built here from the cage, independently of
``HarmonicBasis.affine_coefficients`` (which is checked against them).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from cages import CAGES, exterior_points, icosphere, interior_points, l_prism

import vhma
from vhma.geometry import point_triangle_distance

FOUR_PI = 4.0 * math.pi


@functools.cache
def _cage(name: str) -> vhma.Cage:
    return CAGES[name]()


@functools.cache
def _basis(name: str) -> vhma.HarmonicBasis:
    return vhma.HarmonicBasis(_cage(name), backend="numpy")


@functools.cache
def _inside(name: str, n: int = 150, min_dist: float = 0.02) -> np.ndarray:
    return interior_points(_cage(name), n, min_dist=min_dist, seed=11)


def _normals(cage: vhma.Cage) -> np.ndarray:
    p = cage.vertices[cage.faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _affine_w(cage: vhma.Cage, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Reproducing coefficients of x -> A x + b: vertex rows A v + b, face rows -A n."""
    return np.vstack([cage.vertices @ A.T + b, -(_normals(cage) @ A.T)])


def _random_affine(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(3, 3)), rng.normal(size=3)


names = pytest.mark.parametrize("name", list(CAGES))


# --------------------------------------------------------------------------------------------------
# cages of the validation set are what they claim (so a broken helper cannot hollow out the tests)
def test_validation_cages_sizes():
    sizes = {k: (_cage(k).n_vertices, _cage(k).n_faces) for k in CAGES}
    assert sizes == {
        "cube": (8, 12),
        "icosphere1": (42, 80),
        "l_prism": (16, 28),
        "stellated": (32, 60),
        "jittered2": (162, 320),
    }
    assert _cage("l_prism").volume() == pytest.approx(3.0)
    assert _cage("cube").volume() == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------------
# (ii) affine reproduction
@names
def test_affine_reproduction(name):
    cage, basis = _cage(name), _basis(name)
    X = _inside(name)
    A, b = _random_affine(7)
    W = _affine_w(cage, A, b)
    np.testing.assert_allclose(basis.affine_coefficients(A, b), W, rtol=1e-15, atol=1e-15)
    h, G, H = basis.evaluate(X, 2)
    u = X @ A.T + b
    f = h @ W
    assert np.abs(f - u).max() / np.abs(u).max() < 1e-12
    J = np.einsum("nja,jb->nab", G, W).transpose(0, 2, 1)  # J[n, a, b] = d f_a / d x_b
    assert np.abs(J - A).max() / np.abs(A).max() < 1e-12
    Hf = np.einsum("njcd,ja->nacd", H, W)
    scale = np.einsum("njcd,ja->nacd", np.abs(H), np.abs(W)).max()
    assert np.abs(Hf).max() / scale < 1e-12


@names
def test_identity_map(name):
    cage, basis = _cage(name), _basis(name)
    X = _inside(name)
    W = np.vstack([cage.vertices, -_normals(cage)])
    assert np.abs(basis.values(X) @ W - X).max() < 1e-12 * cage.diagonal


@names
def test_exterior_zero(name):
    """Outside, the vertex functions sum to 0 and the reproducing coefficients give f = 0."""
    cage, basis = _cage(name), _basis(name)
    Y = exterior_points(cage, 80, min_dist=0.02)
    h = basis.values(Y)
    assert np.abs(h[:, : cage.n_vertices].sum(axis=1)).max() < 1e-13
    A, b = _random_affine(8)
    u = Y @ A.T + b
    assert np.abs(h @ _affine_w(cage, A, b)).max() / np.abs(u).max() < 1e-12


# --------------------------------------------------------------------------------------------------
# (iii) partition of unity, (iv) harmonicity
@names
def test_partition_of_unity(name):
    cage, basis = _cage(name), _basis(name)
    nv = cage.n_vertices
    h, G, H = basis.evaluate(_inside(name), 2)
    assert np.abs(h[:, :nv].sum(axis=1) - 1.0).max() < 1e-13
    assert np.abs(G[:, :nv].sum(axis=1)).max() < 1e-12 * np.abs(G[:, :nv]).max()
    assert np.abs(H[:, :nv].sum(axis=1)).max() < 1e-10 * np.abs(H[:, :nv]).max()


@names
def test_values_alone_match_the_full_evaluation(name):
    """The values-only path (order 0, per-coordinate arrays) agrees with the values of the general one."""
    cage = _cage(name)
    X = np.concatenate([_inside(name), exterior_points(cage, 20, seed=3)])
    alone = _basis(name).evaluate(X, 0)[0]
    full = _basis(name).evaluate(X, 1)[0]
    np.testing.assert_allclose(alone, full, rtol=0, atol=1e-14 * np.abs(full).max())


@names
def test_hessians_symmetric_traceless(name):
    H = _basis(name).hessians(_inside(name))
    scale = np.abs(H).max(axis=(2, 3))  # per point and function
    assert np.abs(H - H.transpose(0, 1, 3, 2)).max() <= 1e-14 * scale.max()
    trace = np.abs(np.trace(H, axis1=2, axis2=3))
    assert (trace <= 1e-11 * scale + 1e-300).all()


def test_signs_and_conventions():
    """G = -1/(4 pi r): face functions < 0 inside; vertex functions in (0, 1) inside a convex cage."""
    basis = _basis("icosphere1")
    h = basis.values(np.zeros((1, 3)))[0]
    nv = _cage("icosphere1").n_vertices
    assert (h[nv:] < 0).all()
    assert ((h[:nv] > 0) & (h[:nv] < 1)).all()


# --------------------------------------------------------------------------------------------------
# (i) independent adaptive quadrature of the defining integrals (section 1.2)
_GL_N = 12
_GL_T, _GL_W = np.polynomial.legendre.leggauss(_GL_N)
_GL_T, _GL_W = 0.5 * (_GL_T + 1.0), 0.5 * _GL_W
_U, _V = np.meshgrid(_GL_T, _GL_T, indexing="ij")
_WU = np.outer(_GL_W, _GL_W) * _U  # collapsed (Duffy) rule on the reference triangle, times u
_U, _V, _WU = _U.ravel(), _V.ravel(), _WU.ravel()


def _leaves(x: np.ndarray, tri: np.ndarray, eta: float = 0.5, max_depth: int = 16) -> np.ndarray:
    """Barycentric corners (L, 3, 3) of a subdivision of ``tri`` with diam <= eta * dist(x, leaf)."""
    out = []
    stack = [(np.eye(3), 0)]
    while stack:
        B, depth = stack.pop()
        P = B @ tri
        c = P.mean(axis=0)
        rad = np.linalg.norm(P - c, axis=1).max()
        diam = max(np.linalg.norm(P[0] - P[1]), np.linalg.norm(P[1] - P[2]), np.linalg.norm(P[2] - P[0]))
        if depth >= max_depth or diam <= eta * (np.linalg.norm(x - c) - rad):
            out.append(B)
            continue
        m01, m12, m20 = 0.5 * (B[0] + B[1]), 0.5 * (B[1] + B[2]), 0.5 * (B[2] + B[0])
        stack += [
            (np.array([B[0], m01, m20]), depth + 1),
            (np.array([m01, B[1], m12]), depth + 1),
            (np.array([m20, m12, B[2]]), depth + 1),
            (np.array([m01, m12, m20]), depth + 1),
        ]
    return np.array(out)


def _quadrature(cage: vhma.Cage, x: np.ndarray):
    """Values, gradients, Hessians at one point by adaptive Gauss-Legendre on every face.

    vertex i: int phi_i dG/dn_xi dA with dG/dn_xi = n.(xi - x) / (4 pi r^3); face j: int_tj G dA,
    G = -1 / (4 pi r); derivatives in x taken analytically under the integral.
    """
    V, F = cage.vertices, cage.faces
    nv, nf = V.shape[0], F.shape[0]
    val, grad, hess = np.zeros(nv + nf), np.zeros((nv + nf, 3)), np.zeros((nv + nf, 3, 3))
    eye = np.eye(3)
    for j, face in enumerate(F):
        tri = V[face]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        area2 = np.linalg.norm(n)
        n /= area2
        B = _leaves(x, tri)  # (L, 3, 3)
        d1, d2 = B[:, 1] - B[:, 0], B[:, 2] - B[:, 0]
        edge_mix = (1 - _V)[None, :, None] * d1[:, None] + _V[None, :, None] * d2[:, None]
        bary = B[:, None, 0] + _U[None, :, None] * edge_mix
        # leaf area / parent area = |det| of the barycentric map restricted to the plane
        ratio = np.abs(np.cross(d1 @ tri, d2 @ tri) @ n) / area2
        w = (area2 * ratio)[:, None] * _WU[None]  # 2 A_leaf u w_u w_v
        bary, w = bary.reshape(-1, 3), w.reshape(-1)
        d = bary @ tri - x  # xi - x
        r2 = np.einsum("qd,qd->q", d, d)
        r = np.sqrt(r2)
        ir3, ir5 = 1.0 / (r * r2), 1.0 / (r * r2 * r2)
        nd = d @ n
        # double layer kernel K = n.d / r^3 and its x-derivatives
        K = nd * ir3
        gK = -n[None] * ir3[:, None] + 3.0 * (nd * ir5)[:, None] * d
        hK = (
            -3.0 * ir5[:, None, None] * (n[None, :, None] * d[:, None, :] + d[:, :, None] * n[None, None, :])
            - 3.0 * (nd * ir5)[:, None, None] * eye
            + 15.0 * (nd * ir5 / r2)[:, None, None] * d[:, :, None] * d[:, None, :]
        )
        for k in range(3):
            wl = w * bary[:, k] / FOUR_PI
            i = face[k]
            val[i] += wl @ K
            grad[i] += wl @ gK
            hess[i] += np.einsum("q,qab->ab", wl, hK)
        # single layer -1/(4 pi r): d/dx (1/r) = d / r^3, d2/dx2 (1/r) = 3 d d^T / r^5 - I / r^3
        wf = -w / FOUR_PI
        val[nv + j] = wf @ (1.0 / r)
        grad[nv + j] = wf @ (d * ir3[:, None])
        ddT = d[:, :, None] * d[:, None, :]
        hess[nv + j] = np.einsum("q,qab->ab", wf, 3.0 * ir5[:, None, None] * ddT) - (wf @ ir3) * eye
    return val, grad, hess


def _spread_points(cage: vhma.Cage, k: int = 3) -> np.ndarray:
    """``k`` interior points from near the surface (>= 0.03) to deep inside."""
    X = interior_points(cage, 120, min_dist=0.03, seed=5)
    d = point_triangle_distance(X, cage.vertices, cage.faces)
    order = np.argsort(d)
    return X[order[np.linspace(0, len(X) - 1, k).astype(int)]]


@names
def test_quadrature_agreement(name):
    cage, basis = _cage(name), _basis(name)
    X = _spread_points(cage)
    h, G, H = basis.evaluate(X, 2)
    for p in range(X.shape[0]):
        qv, qg, qh = _quadrature(cage, X[p])
        assert np.abs(h[p] - qv).max() / np.abs(qv).max() < 1e-10
        assert np.abs(G[p] - qg).max() / np.abs(qg).max() < 1e-10
        assert np.abs(H[p] - qh).max() / np.abs(qh).max() < 1e-9


def test_quadrature_discriminates():
    """The quadrature check is sharp: it sees a 1e-6 relative change of one face function."""
    cage = _cage("icosphere1")
    x = _spread_points(cage, 1)[0]
    qv, _, _ = _quadrature(cage, x)
    h = _basis("icosphere1").values(x[None])[0]
    h[cage.n_vertices + 3] *= 1.0 + 1e-6
    assert np.abs(h - qv).max() / np.abs(qv).max() > 1e-10


# --------------------------------------------------------------------------------------------------
# finite differences (4th order; step 2.5e-4 diag keeps the h^4 truncation well below 1e-7)
def _fd(fun, X: np.ndarray, step: float) -> np.ndarray:
    """d fun / dx_c stacked on a new last axis, by the 4th-order central stencil."""
    cols = []
    for c in range(3):
        e = np.zeros(3)
        e[c] = step
        cols.append((-fun(X + 2 * e) + 8 * fun(X + e) - 8 * fun(X - e) + fun(X - 2 * e)) / (12 * step))
    return np.stack(cols, axis=-1)


@names
def test_finite_differences(name):
    cage, basis = _cage(name), _basis(name)
    X = interior_points(cage, 6, min_dist=0.1, seed=21)
    step = 2.5e-4 * cage.diagonal
    _, G, H = basis.evaluate(X, 2)
    Gfd = _fd(basis.values, X, step)
    assert np.abs(Gfd - G).max() / np.abs(G).max() < 1e-7
    Hfd = _fd(basis.gradients, X, step)
    assert np.abs(Hfd - H).max() / np.abs(H).max() < 1e-7


# --------------------------------------------------------------------------------------------------
# near the cage: approach a face centre, an edge midpoint and a vertex from inside
def _targets(cage: vhma.Cage) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Surface points and inward unit directions for the face / edge / vertex approaches."""
    V, F = cage.vertices, cage.faces
    n = _normals(cage)
    # face 0: centroid, along -n
    out = {"face": (V[F[0]].mean(0), -n[0])}
    # edge (F[0][0], F[0][1]): midpoint, along -(n0 + n1) (the bisector, also at reflex edges)
    i, j = F[0][0], F[0][1]
    other = [t for t in range(len(F)) if t != 0 and i in F[t] and j in F[t]][0]
    nb = n[0] + n[other]
    out["edge"] = (0.5 * (V[i] + V[j]), -nb / np.linalg.norm(nb))
    # vertex F[0][0]: along minus the mean normal of its faces
    around = [t for t in range(len(F)) if i in F[t]]
    nm = n[around].sum(0)
    out["vertex"] = (V[i], -nm / np.linalg.norm(nm))
    return out


def _reflex_edge_target(cage: vhma.Cage) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint of the L-prism's reflex edge (1,1,z) and the inward bisector."""
    p = np.array([1.0, 1.0, 0.5])
    return p, np.array([-1.0, -1.0, 0.0]) / math.sqrt(2.0)


@pytest.mark.parametrize("cage_fn", [icosphere, l_prism], ids=["icosphere1", "l_prism"])
def test_near_surface_sweep(cage_fn):
    cage = cage_fn()
    basis = vhma.HarmonicBasis(cage, backend="numpy")
    A, b = _random_affine(9)
    W = _affine_w(cage, A, b)
    targets = _targets(cage)
    if cage.n_vertices == 16:
        targets["reflex edge"] = _reflex_edge_target(cage)
    ds = np.array([1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
    for kind, (p, direction) in targets.items():
        X = p[None] + ds[:, None] * direction[None]
        assert (point_triangle_distance(X, cage.vertices, cage.faces) > 0.5 * ds).all()
        h, G = basis.evaluate(X, 1)[:2]
        u = X @ A.T + b
        err = np.abs(h @ W - u).max(axis=1) / np.abs(u).max()
        Jerr = np.abs(np.einsum("nja,jb->nba", G, W) - A).max(axis=(1, 2)) / np.abs(A).max()
        if kind == "face":  # bounded one-sided limits: rounding level at every distance
            assert err.max() < 1e-13, (kind, err)
            assert Jerr.max() < 1e-11, (kind, Jerr)
        else:  # attainable accuracy ~ eps * L / d (section 2.7)
            assert (err < np.maximum(1e-13, 1e-15 / ds)).all() and err.max() < 1e-10, (kind, err)
            assert (Jerr < np.maximum(1e-11, 1e-14 / ds)).all(), (kind, Jerr)
        # partition of unity survives too
        assert np.abs(h[:, : cage.n_vertices].sum(1) - 1).max() < 1e-10


# --------------------------------------------------------------------------------------------------
# API
def test_api_shapes_and_errors():
    basis = _basis("cube")
    a = basis.n_functions
    assert a == 20
    X = _inside("cube")[:5]
    assert basis.values(X).shape == (5, a)
    assert basis.gradients(X).shape == (5, a, 3)
    assert basis.hessians(X).shape == (5, a, 3, 3)
    assert basis.values(X[0]).shape == (1, a)
    v, g, h = basis.evaluate(X, 0)
    assert g is None and h is None
    with pytest.raises(vhma.InvalidInputError):
        basis.evaluate(X, 3)
    with pytest.raises(vhma.InvalidInputError):
        basis.values(np.zeros((4, 2)))
    with pytest.raises(vhma.InvalidInputError):
        basis.values(np.array([[np.nan, 0, 0]]))
    assert basis.values(np.zeros((0, 3))).shape == (0, a)


def test_chunking_is_invisible(monkeypatch):
    """Evaluating many points in several chunks equals point-by-point evaluation."""
    import vhma.basis.harmonic as basis_mod

    basis = _basis("icosphere1")
    X = _inside("icosphere1")[:40]
    full = basis.evaluate(X, 2)
    monkeypatch.setattr(basis_mod, "_CHUNK_ELEMENTS", 1)  # one point per chunk
    for a, b in zip(full, basis.evaluate(X, 2)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * np.abs(a).max())


def test_threads_give_the_values_of_one_thread(monkeypatch):
    """The numpy evaluation on several threads returns the single-threaded arrays bit for bit, at
    every order, and reports every point to a progress callback exactly once."""
    import vhma.basis.harmonic as basis_mod

    basis = _basis("stellated")
    X = _inside("stellated")
    monkeypatch.setattr(basis_mod, "_VALUES_CHUNK_ELEMENTS", 1)  # one point per chunk: many chunks
    monkeypatch.setattr(basis_mod, "_CHUNK_ELEMENTS", 1)
    monkeypatch.setenv("VHMA_BASIS_THREADS", "1")
    assert basis_mod.numpy_threads() == 1
    alone = basis.evaluate(X, 2)
    monkeypatch.setenv("VHMA_BASIS_THREADS", "3")
    assert basis_mod.numpy_threads() == 3
    for one, several in zip(alone, basis.evaluate(X, 2)):
        assert np.array_equal(one, several)
    counted = []
    values, _, _ = basis._in_pieces(lambda Y, o: (basis.values(Y), None, None), X, 0, 7, counted.append, threads=3)
    monkeypatch.setenv("VHMA_BASIS_THREADS", "1")
    assert np.array_equal(values, basis.values(X))
    assert sum(counted) == len(X) and len(counted) == -(-len(X) // 7)
    monkeypatch.setenv("VHMA_BASIS_THREADS", "not a number")
    assert 1 <= basis_mod.numpy_threads() <= basis_mod.MAX_NUMPY_THREADS


def test_inside_mask():
    cage, basis = _cage("stellated"), _basis("stellated")
    X, Y = _inside("stellated")[:50], exterior_points(cage, 50)
    assert basis.inside(X).all()
    assert not basis.inside(Y).any()

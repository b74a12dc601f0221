"""The Variational Harmonic Maps basis of a triangle cage.

``a = n_vertices + n_faces`` harmonic functions: one linear-density double layer per cage vertex and
one constant-density single layer per cage face, with ``G(x, xi) = -1 / (4 pi |x - xi|)`` and outward
faces (see ``vhm-basis.md``). Columns are ordered cage vertices first, then cage faces.

The cage tables are :mod:`vhma.basis.tables`, the numpy reference evaluation
:mod:`vhma.basis.reference`, the OpenCL fast path :mod:`vhma.basis.opencl`; the backend policy is
:mod:`vhma.basis.backend`.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from vhma.basis.backend import requested_backend, resolve_backend
from vhma.basis.reference import evaluate_numpy
from vhma.basis.tables import CageGeometry
from vhma.cage.cage import Cage
from vhma.errors import InvalidInputError
from vhma.geometry import point_triangle_distance
from vhma.progress import Progress, shown

__all__ = ["HarmonicBasis"]

_FOUR_PI = 4.0 * math.pi
#: float64 elements one chunk of points may hold per (point x primitive) temporary
_CHUNK_ELEMENTS = 1 << 20
#: for the values alone (order 0), elements of one (point x edge) temporary: the numpy path makes
#: dozens of passes over such arrays, fastest while a few of them stay in a core's cache (256 KiB each)
_VALUES_CHUNK_ELEMENTS = 1 << 15
#: with the ``auto`` backend, evaluations of fewer closed-form terms than this (points x primitives,
#: times 6 for gradients and 30 for Hessians) run on numpy: setting up OpenCL costs more than they do
SMALL_WORK = 1 << 19
#: evaluations of more terms than this take seconds (on numpy): on a terminal they show a progress bar
#: over the points (:mod:`vhma.progress`)
LONG_WORK = 1 << 25
#: pieces a long evaluation is split into for its progress bar
_PROGRESS_PIECES = 50
#: most threads the numpy evaluation runs on (each takes every ``threads``-th chunk of points: numpy
#: releases the interpreter lock inside its array operations, so they run on separate cores)
MAX_NUMPY_THREADS = 4
#: fewest chunks per thread worth a thread pool (a small evaluation runs on the calling thread)
_CHUNKS_PER_THREAD = 4


def numpy_threads() -> int:
    """Threads for the numpy evaluation: ``VHMA_BASIS_THREADS`` where set (1: on the calling thread
    alone), else the cores this process may run on, at most :data:`MAX_NUMPY_THREADS`."""
    try:
        return max(1, int(os.environ["VHMA_BASIS_THREADS"]))
    except (KeyError, ValueError):
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(MAX_NUMPY_THREADS, cores))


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
        self._requested = requested_backend(backend)
        self._resolved: tuple[str, object] | None = None

    def _backend(self) -> tuple[str, object]:
        """``(name, evaluator or None)``, resolved on first use (OpenCL is set up only when needed)."""
        if self._resolved is None:
            self._resolved = resolve_backend(self._requested, self.geometry)
        return self._resolved

    # -- sizes ------------------------------------------------------------------------------------
    @property
    def n_functions(self) -> int:
        """Number of basis functions ``a``."""
        return self.cage.n_functions

    @property
    def backend(self) -> str:
        """Name of the backend evaluating this basis (``"numpy"`` or ``"opencl"``); with ``auto``,
        evaluations smaller than :data:`SMALL_WORK` terms still run on numpy."""
        return self._backend()[0]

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
        work = X.shape[0] * (self.geometry.n_edges + self.geometry.n_faces) * (1, 6, 30)[order]
        run = self._evaluate_numpy
        if not (self._requested == "auto" and work < SMALL_WORK):
            impl = self._backend()[1]
            if impl is not None:
                run = impl.evaluate
        if work > LONG_WORK and shown():
            return self._evaluate_shown(run, X, order)
        return run(X, order)

    def _evaluate_shown(self, run, X: np.ndarray, order: int):
        """``run(X, order)`` in pieces of points, with a progress bar (ETA) over them."""
        what = ("values", "gradients", "Hessians")[order]
        with Progress(X.shape[0], f"basis: {what}", unit="point") as bar:
            return self._in_pieces(run, X, order, -(-X.shape[0] // _PROGRESS_PIECES), bar.update)

    def _in_pieces(self, run, X: np.ndarray, order: int, piece: int, done=None, threads: int = 1):
        """``run(X, order)`` evaluated ``piece`` points at a time into whole arrays (``done(count)``
        after each piece).

        With ``threads`` > 1 (where there are enough pieces), thread ``j`` evaluates pieces ``j``,
        ``j + threads``, ...: the same pieces as on one thread, and so the same values.
        """
        N, a = X.shape[0], self.n_functions
        values = np.empty((N, a))
        grads = np.empty((N, a, 3)) if order >= 1 else None
        hess = np.empty((N, a, 3, 3)) if order >= 2 else None
        starts = range(0, N, piece)
        lock = threading.Lock()

        def evaluate(first: int, stride: int) -> None:
            for start in starts[first::stride]:
                sl = slice(start, min(N, start + piece))
                v, g, H = run(X[sl], order)
                values[sl] = v
                if grads is not None:
                    grads[sl] = g
                if hess is not None:
                    hess[sl] = H
                if done is not None:
                    with lock:
                        done(sl.stop - sl.start)

        threads = max(1, min(threads, len(starts) // _CHUNKS_PER_THREAD))
        if threads == 1:
            evaluate(0, 1)
        else:
            with ThreadPoolExecutor(threads, thread_name_prefix="vhma-basis") as pool:
                for job in [pool.submit(evaluate, j, threads) for j in range(threads)]:
                    job.result()
        return values, grads, hess

    def _evaluate_numpy(self, X: np.ndarray, order: int):
        geom = self.geometry
        if order == 0:
            chunk = max(1, _VALUES_CHUNK_ELEMENTS // max(geom.n_edges, geom.n_faces))
        else:
            chunk = max(1, _CHUNK_ELEMENTS // ((geom.n_edges + 3 * geom.n_faces) * (6, 30)[order - 1]))
        return self._in_pieces(lambda Y, o: evaluate_numpy(geom, Y, o), X, order, chunk, threads=numpy_threads())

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

            dist = point_triangle_distance(X[mask], self.cage.vertices, self.cage.faces)
            inner = mask.copy()
            inner[mask] = dist > clearance
            mask = inner
        return mask

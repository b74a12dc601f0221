"""The decoded positions of a frame group: one routine for the decoder and the encoder's closed loop.

A group's positions are the harmonic map of its coefficients, plus the residual model
(``RBAS``), plus the lattice residuals: the three decoding levels of :data:`LEVELS` stop after the
first, the second or the third term (a term the file lacks adds nothing). The encoder quantizes its
residuals against exactly what this module computes, and the decoder computes the frames with it, so
the two agree bit for bit on one machine (the encoder's precision margin covers other machines and
basis backends only).

* direct coefficients: one GEMM per group, ``(m, a) @ (a, 3n)``;
* low-rank coefficients: the basis applied once to the model's mean and components (one GEMM), then
  one small ``(n, r) @ (r, 3m)`` product per group (factored form).

A decoder under a memory budget passes a :class:`PointChunks` instead of the matrix: the same
products, one per chunk of points, with only one chunk of the basis evaluated at a time.

Only numpy and format-level helpers are used here; overflow on hostile data is left to the callers'
checks (every product runs under ``np.errstate(all="ignore")``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from vhma.format.coefficients import LowRankModel
from vhma.format.residual_model import ResidualModel
from vhma.format.residuals import bcc_points

__all__ = ["Reconstructor", "PointChunks", "apply_basis", "harmonic_positions", "lattice_positions", "LEVELS",
           "DEFAULT_LEVEL", "check_level"]

#: decoding levels, coarsest first: the harmonic map of the stored coefficients; plus the residual
#: model (``RBAS``); plus the lattice residuals (the file's error bound)
LEVELS = ("harmonic", "model", "full")
DEFAULT_LEVEL = "full"


def check_level(level: str) -> str:
    """``level`` if it is one of :data:`LEVELS`.

    Raises
    ------
    ValueError
        Any other value (the decoder reports it as an :class:`vhma.errors.InvalidInputError`).
    """
    if level not in LEVELS:
        raise ValueError(f"unknown decoding level {level!r} (one of {', '.join(LEVELS)})")
    return level


class PointChunks:
    """A basis matrix ``Phi`` (m, a) that is never held whole: its rows evaluated chunk by chunk on use.

    Parameters
    ----------
    rows : callable
        ``rows(lo, hi) -> ndarray (hi - lo, a)``: the basis at points ``lo:hi`` (the same values as
        those rows of the whole matrix).
    shape : (int, int)
        ``(m, a)``.
    chunk : int
        Points per chunk (at least 1).
    """

    def __init__(self, rows: Callable[[int, int], np.ndarray], shape: tuple[int, int], chunk: int) -> None:
        self.rows = rows
        self.shape = (int(shape[0]), int(shape[1]))
        self.chunk = max(1, int(chunk))

    def ranges(self) -> Iterator[tuple[int, int]]:
        """``(lo, hi)`` of every chunk, in order."""
        m = self.shape[0]
        for lo in range(0, m, self.chunk):
            yield lo, min(m, lo + self.chunk)


def apply_basis(Phi: np.ndarray | PointChunks, B: np.ndarray) -> np.ndarray:
    """``Phi @ B`` for ``B`` (a, k): one GEMM, or one per point chunk of a :class:`PointChunks`."""
    with np.errstate(all="ignore"):
        if not isinstance(Phi, PointChunks):
            return Phi @ B
        out = np.empty((Phi.shape[0], B.shape[1]), dtype=np.result_type(B.dtype, np.float64))
        for lo, hi in Phi.ranges():
            out[lo:hi] = Phi.rows(lo, hi) @ B
        return out


def harmonic_positions(Phi: np.ndarray | PointChunks, W: np.ndarray) -> np.ndarray:
    """Positions (n, m, 3) of coefficients ``W`` (n, a, 3) at basis matrix ``Phi`` (m, a): one GEMM
    (one per point chunk of a :class:`PointChunks`)."""
    m, a = Phi.shape
    n = W.shape[0]
    out = apply_basis(Phi, np.transpose(W, (1, 0, 2)).reshape(a, 3 * n)).reshape(m, n, 3)
    return np.ascontiguousarray(out.transpose(1, 0, 2))


def lattice_positions(ints: np.ndarray, step: float, bcc: bool) -> np.ndarray:
    """Positions of lattice integers ``ints`` (..., 3): body-centred cubic or cube lattice of ``step``."""
    return bcc_points(ints, step) if bcc else ints * step


class Reconstructor:
    """What a decoder reconstructs from a file's integers, group by group.

    Parameters
    ----------
    Phi : ndarray (m, a) or PointChunks
        The basis at the decoded reference (whole, or evaluated in point chunks on use).
    identity : ndarray (a, 3)
        The identity map's coefficients.
    steps : ndarray (a, 1)
        Per-function coefficient steps.
    low_rank : LowRankModel, optional
        The coefficient model (``CBAS``); None: direct coefficients.
    residual_model : ResidualModel, optional
        The residual model (``RBAS``).
    residual_step : float
        Lattice step of the residuals (0 without residuals).
    bcc : bool
        Body-centred cubic residual lattice (else cube).
    n_vertices : int
        Cage vertices (the vertex functions come first): the harmonic level of a residual model's
        harmonic weights adds its mean to them (format 1.6).
    """

    def __init__(self, Phi: np.ndarray, identity: np.ndarray, steps: np.ndarray,
                 low_rank: LowRankModel | None = None, residual_model: ResidualModel | None = None,
                 residual_step: float = 0.0, bcc: bool = True, n_vertices: int = 0) -> None:
        self.Phi = Phi
        self.identity = identity
        self.steps = steps
        self.low_rank = low_rank
        self.residual_model = residual_model
        self.residual_step = residual_step
        self.bcc = bcc
        self.n_vertices = n_vertices
        self._fields: tuple[ResidualModel, np.ndarray] | None = None
        self._factored: tuple[np.ndarray, np.ndarray] | None = None

    def coefficients(self, ints: np.ndarray) -> np.ndarray:
        """Coefficients (n, a, 3) of a group's coefficient integers (``k`` direct, weights low-rank)."""
        with np.errstate(all="ignore"):
            if self.low_rank is not None:
                return self.identity + self.low_rank.reconstruct(ints) * self.steps
            return self.identity + ints * self.steps

    def factored(self) -> tuple[np.ndarray, np.ndarray]:
        """Low-rank model in position space: base (m, 3) and components (r, 3m) (computed once)."""
        if self._factored is None:
            model = self.low_rank
            with np.errstate(all="ignore"):
                base = apply_basis(self.Phi, self.identity + model.mean * self.steps)
                m, a = self.Phi.shape
                scaled = (model.basis * self.steps).transpose(1, 0, 2).reshape(a, 3 * model.rank)
                comps = apply_basis(self.Phi, scaled).reshape(m, model.rank, 3).transpose(1, 0, 2)
                comps *= model.weight_step
            self._factored = (base, np.ascontiguousarray(comps).reshape(model.rank, -1))
        return self._factored

    def modelled(self, ints: np.ndarray, f0: int, with_residual_model: bool = True,
                 harmonic: np.ndarray | None = None) -> np.ndarray:
        """Harmonic map plus the residual model's positions, (n, m, 3), of the group starting at ``f0``.

        With ``with_residual_model`` False, the harmonic map alone (the ``harmonic`` level).
        ``harmonic``: that map of these ``ints``, as this method made it before (copied, not recomputed).
        """
        n = ints.shape[0]
        m = self.Phi.shape[0]
        if harmonic is not None:
            out = np.array(harmonic, dtype=np.float64, copy=True)
        elif self.low_rank is not None:
            base, comps = self.factored()
            with np.errstate(all="ignore"):
                out = (ints.astype(np.float64) @ comps).reshape(n, m, 3)
                out += base
        elif n > 1 and not (ints != ints[:1]).any():  # one pose for the whole group (the rest pose's files)
            out = np.repeat(harmonic_positions(self.Phi, self.coefficients(ints[:1])), n, axis=0)
        else:
            out = harmonic_positions(self.Phi, self.coefficients(ints))
        model = self.residual_model
        if model is not None:
            with np.errstate(all="ignore"):
                if with_residual_model:
                    out += model.positions(f0, f0 + n)
                elif model.harmonic is not None:  # the harmonic level of harmonic weights (format 1.6)
                    out += model.harmonic_positions(self._harmonic_fields(model), np.arange(f0, f0 + n))
        return out

    def _harmonic_fields(self, model: ResidualModel) -> np.ndarray:
        """The basis times ``model``'s :meth:`~ResidualModel.harmonic_right` (computed once per model)."""
        if self._fields is None or self._fields[0] is not model:
            with np.errstate(all="ignore"):
                self._fields = (model, apply_basis(self.Phi, model.harmonic_right(self.Phi.shape[1], self.n_vertices)))
        return self._fields[1]

    def add_residuals(self, out: np.ndarray, residuals: np.ndarray) -> np.ndarray:
        """``out`` (n, m, 3) plus the lattice positions of ``residuals``, in place, frame by frame."""
        with np.errstate(all="ignore"):
            for t in range(out.shape[0]):  # frame by frame keeps the float temporaries small
                out[t] += lattice_positions(residuals[t], self.residual_step, self.bcc)
        return out

    def frames(self, ints: np.ndarray, residuals: np.ndarray | None, f0: int,
               level: str = DEFAULT_LEVEL) -> np.ndarray:
        """Decoded positions (n, m, 3) of a group from its coefficient and residual integers.

        Parameters
        ----------
        ints : ndarray
            The group's coefficient integers (``k`` (n, a, 3) direct, weights (n, r) low-rank).
        residuals : ndarray (n, m, 3) or None
            Its lattice integers; None without residuals (or where ``level`` does not read them).
        f0 : int
            The group's first frame.
        level : {"harmonic", "model", "full"}
            The decoding level (:data:`LEVELS`); ``full`` is what the file's error bound holds for.

        Returns
        -------
        ndarray (n, m, 3)
        """
        check_level(level)
        out = self.modelled(ints, f0, with_residual_model=level != "harmonic")
        return out if residuals is None or level != "full" else self.add_residuals(out, residuals)

"""Ground contacts for deformation transfer: target feet kept on the ground while the source's touch it.

SDT (section 5) notes that Jacobian transfer leaves feet free to float or sink and suggests positional
constraints on the feet. Here they are added frame by frame on top of a
:class:`~vhma.retarget.transfer.TransferOperator`, in the same factorisation:

* **Feet.** On each reference shape, the vertices within ``ground_band`` of the shape's height above
  its lowest point (the ground, along the up axis) are grouped into soles: connected clusters of
  points closer than ``cluster_radius`` times the diagonal. Each sole contributes up to
  ``points_per_sole`` candidate contact points: farthest-point samples of its vertices, starting
  from its lowest vertex. A target sole is paired
  with a source sole through the landmark pair whose target landmark lies nearest to it; two target
  soles paired with one source sole are refused.
* **Contact times.** A source sole touches the ground in a frame when its lowest contact point,
  moved by the source harmonic map (read from the coefficients, no frame decoded), lies within
  ``tolerance`` times the source cage's diagonal of the source ground.
* **Constraints.** In such a frame the up coordinate of the paired target sole's candidates that
  form its flat bottom in the reference pose (within ``flat_band`` of the height above the sole's
  lowest candidate) is held at the target's ground height; then, up to ``rounds`` times, every
  candidate of a held sole that the solution puts below the ground is held too (an active set: no
  sampled sole point sinks).
  Only the up column of the coefficients changes: the
  operator's minimiser ``x`` (which already meets the anchor and fixed constraints ``B``) is corrected
  by block elimination on the one Cholesky factor of ``Q``,

  .. math::

     x' = x - \\tilde Z_K \\, S_K^{-1} (C_K^T x - g), \\qquad
     \\tilde Z_K = Z_K - Z_B M_{BB}^{-1} M_{BK}, \\quad S_K = M_{KK} - M_{KB} M_{BB}^{-1} M_{BK},

  with ``Z = Q^{-1} C`` and ``M = C^T Q^{-1} C`` precomputed for all candidate points; a frame with
  contacts solves only the small system of its held points, and frames without contacts cost
  nothing more. The result is the exact minimiser of the transfer energy under the anchor, fixed
  and held constraints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from vhma.errors import InvalidInputError, OutsideCageError
from vhma.retarget.landmarks import Shape, shape_of

__all__ = ["Soles", "find_soles", "ContactConstraints", "contact_constraints", "ground_contact_report"]

#: vertices this fraction of the shape's height above its lowest point belong to a sole
DEFAULT_GROUND_BAND = 0.02
#: sole points closer than this fraction of the diagonal are one sole
DEFAULT_CLUSTER_RADIUS = 0.03
#: candidate contact points per sole (farthest-point samples of its band of vertices)
DEFAULT_POINTS_PER_SOLE = 64
#: candidates this fraction of the height above their sole's lowest one form its flat bottom
DEFAULT_FLAT_BAND = 0.0025
#: relative Tikhonov term of the held points' system (see :class:`ContactConstraints`)
DEFAULT_RIDGE = 1e-6
#: a source sole touches the ground within this fraction of the source cage diagonal
DEFAULT_TOLERANCE = 0.01


@dataclass
class Soles:
    """Contact points of a shape grouped by sole (foot)."""

    points: np.ndarray  # (n, 3) contact points
    sole: np.ndarray  # (n,) sole index of each point
    ground: float  # ground height along ``up``
    up: int
    height: float  # the shape's extent along ``up``

    @property
    def n_soles(self) -> int:
        return int(self.sole.max()) + 1 if self.sole.size else 0

    def centres(self) -> np.ndarray:
        return np.array([self.points[self.sole == s].mean(0) for s in range(self.n_soles)]).reshape(-1, 3)


def find_soles(shape, up: int = 1, ground_band: float = DEFAULT_GROUND_BAND,
               cluster_radius: float = DEFAULT_CLUSTER_RADIUS,
               points_per_sole: int = DEFAULT_POINTS_PER_SOLE) -> Soles:
    """The soles of a shape standing on the ground (its lowest points along axis ``up``).

    Returns
    -------
    Soles
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    shp = shape_of(shape) if not isinstance(shape, Shape) else shape
    P = shp.points
    if P.shape[0] < 4:
        raise InvalidInputError("contacts: the shape has fewer than 4 points")
    ground = float(P[:, up].min())
    height = float(P[:, up].max()) - ground
    if height <= 0:
        raise InvalidInputError("contacts: the shape has no extent along the up axis")
    low = np.flatnonzero(P[:, up] <= ground + ground_band * height)
    tree = cKDTree(P[low])
    graph = tree.sparse_distance_matrix(tree, cluster_radius * shp.diagonal, output_type="coo_matrix")
    n, labels = connected_components(graph, directed=False)
    pts, sole = [], []
    for s in range(n):
        idx = low[labels == s]
        Ps = P[idx]
        # farthest-point sampling over the sole band, from its lowest vertex
        chosen = [int(np.argmin(Ps[:, up]))]
        dist = np.linalg.norm(Ps - Ps[chosen[0]], axis=1)
        for _ in range(min(points_per_sole, idx.size) - 1):
            nxt = int(np.argmax(dist))
            if dist[nxt] <= 0:
                break
            chosen.append(nxt)
            dist = np.minimum(dist, np.linalg.norm(Ps - Ps[nxt], axis=1))
        for i in chosen:
            pts.append(P[idx[i]])
            sole.append(s)
    return Soles(np.asarray(pts, dtype=np.float64).reshape(-1, 3), np.asarray(sole, dtype=np.int64), ground, up,
                 height)


def _pair_soles(src: Soles, tgt: Soles, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Source sole of each target sole, through the nearest landmark pair."""
    cs, ct = src.centres(), tgt.centres()
    pairing = np.empty(tgt.n_soles, dtype=np.int64)
    for t in range(tgt.n_soles):
        i = int(np.argmin(np.linalg.norm(r - ct[t], axis=1)))
        pairing[t] = int(np.argmin(np.linalg.norm(cs - q[i], axis=1)))
    if len(set(pairing.tolist())) != pairing.size:
        raise InvalidInputError(
            f"contacts: {tgt.n_soles} target soles map onto only {len(set(pairing.tolist()))} source soles "
            "through the landmarks (add a landmark near each foot)"
        )
    return pairing


class ContactConstraints:
    """Ground contacts applied on top of a :class:`~vhma.retarget.transfer.TransferOperator` (module docstring).

    Parameters
    ----------
    op : TransferOperator
    source_soles, target_soles : Soles
        From :func:`find_soles` on the two reference shapes (same ``up`` axis).
    pairing : ndarray of int, optional
        Source sole of each target sole (default: through the operator's landmarks).
    tolerance : float
        A source sole touches the ground within this fraction of the source cage diagonal.
    flat_band : float
        Candidates this fraction of the target's height above their sole's lowest one are held first.
    rounds : int
        Active-set rounds adding candidates that sink below the ground.
    ridge : float
        Relative Tikhonov term on the held points' small system (nearby points make it nearly
        singular); it turns the held equalities into very stiff springs, the same as adding their
        penalty to ``Q`` by a Woodbury update of the one factorisation.
    """

    def __init__(self, op, source_soles: Soles, target_soles: Soles, pairing=None,
                 tolerance: float = DEFAULT_TOLERANCE, flat_band: float = DEFAULT_FLAT_BAND,
                 rounds: int = 3, ridge: float = DEFAULT_RIDGE) -> None:
        if source_soles.up != target_soles.up:
            raise InvalidInputError("contacts: source and target soles use different up axes")
        if target_soles.n_soles == 0 or source_soles.n_soles == 0:
            raise InvalidInputError("contacts: no sole found on the " +
                                    ("target" if target_soles.n_soles == 0 else "source") + " shape")
        self.op = op
        self.up = target_soles.up
        self.source_soles, self.target_soles = source_soles, target_soles
        sides = ((op.source_basis, source_soles, "source"), (op.target_basis, target_soles, "target"))
        for basis, soles, side in sides:
            inside = basis.inside(soles.points, clearance=1e-6 * basis.cage.diagonal)
            if not inside.all():
                p = soles.points[int(np.flatnonzero(~inside)[0])]
                raise OutsideCageError(f"contacts: {side} sole point ({p[0]:.6g}, {p[1]:.6g}, {p[2]:.6g}) is not "
                                       f"strictly inside the {side} cage")
        if pairing is None:
            pairing = _pair_soles(source_soles, target_soles, op.landmarks_source, op.landmarks_target)
        self.pairing = np.asarray(pairing, dtype=np.int64)
        self.tolerance = float(tolerance) * op.source_cage.diagonal
        # source contact heights are linear in the up column of W_S
        self._h_source = op.source_basis.values(source_soles.points)  # (n_s, a_S)
        C_K = op.target_basis.values(target_soles.points).T  # (a_T, n_t)
        Z_K = op.solve_q(C_K)
        Z_B, C_B = op._Z, op._C
        M_BK = C_B.T @ Z_K
        Sinv_B = op._S_inv
        self._C_K = C_K
        self._Zt = Z_K - Z_B @ (Sinv_B @ M_BK)  # (a_T, n_t)
        self._S = C_K.T @ Z_K - M_BK.T @ (Sinv_B @ M_BK)  # (n_t, n_t)
        self._groups = [np.flatnonzero(target_soles.sole == t) for t in range(target_soles.n_soles)]
        heights = target_soles.points[:, self.up]
        lowest = np.array([heights[g].min() for g in self._groups])[target_soles.sole]
        self._flat = heights <= lowest + flat_band * target_soles.height
        self.rounds = int(rounds)
        self.ridge = float(ridge)
        self._factors: dict[bytes, tuple] = {}  # Cholesky factors of held sets seen

    def contacts(self, coefficients) -> np.ndarray:
        """Which target soles are held, per frame: bool (F, n_target_soles)."""
        W = np.asarray(coefficients, dtype=np.float64)
        W = W[None] if W.ndim == 2 else W
        heights = W[:, :, self.up] @ self._h_source.T  # (F, n_s)
        near = heights - self.source_soles.ground <= self.tolerance
        touch = np.stack([near[:, self.source_soles.sole == s].any(1)
                          for s in range(self.source_soles.n_soles)], axis=1)  # (F, source soles)
        return touch[:, self.pairing]

    def _multipliers(self, held: np.ndarray, h0: np.ndarray, g: float) -> np.ndarray:
        """Multipliers (n_held, f) that put the ``held`` points (heights ``h0`` (n_held, f)) at ``g``."""
        key = held.tobytes()
        factor = self._factors.get(key)
        if factor is None:
            S = self._S[np.ix_(held, held)]
            S = S + (self.ridge * np.trace(S) / held.size) * np.eye(held.size)
            factor = sla.cho_factor(S, check_finite=False)
            if len(self._factors) < 256:
                self._factors[key] = factor
        return sla.cho_solve(factor, h0 - g, check_finite=False)

    def apply(self, coefficients) -> np.ndarray:
        """Target coefficients with the contacts held: like ``op.apply`` (same shapes).

        The heights of all candidates follow from the small matrix ``S`` (``C_K^T Z~_K = S_K``), so
        the active-set rounds never touch the (a_T, n) matrices; frames with the same held soles
        are solved together, and each frame's coefficients are corrected once at the end.
        """
        W = np.asarray(coefficients, dtype=np.float64)
        single = W.ndim == 2
        W = W[None] if single else W
        out = self.op.apply(W)
        active = self.contacts(W)
        g = self.target_soles.ground
        slack = 1e-5 * self.op.target_cage.diagonal
        patterns, inverse = np.unique(active, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        for p, pattern in enumerate(patterns):
            if not pattern.any():
                continue
            frames = np.flatnonzero(inverse == p)
            cand = np.concatenate([self._groups[t] for t in np.flatnonzero(pattern)])
            flat = cand[self._flat[cand]]
            x0 = out[frames, :, self.up].T  # (a_T, f)
            H0 = self._C_K[:, cand].T @ x0  # candidate heights, (n_cand, f)
            S_cc = self._S[np.ix_(cand, cand)]
            pos = {int(c): i for i, c in enumerate(cand)}
            flat_pos = np.array([pos[int(c)] for c in flat], dtype=np.int64)
            if flat.size:
                lam = self._multipliers(flat, H0[flat_pos], g)
                H = H0 - S_cc[:, flat_pos] @ lam
                X = x0 - self._Zt[:, flat] @ lam
            else:
                H, X = H0, x0.copy()
            for j in np.flatnonzero((H < g - slack).any(0)):
                held_pos, h = flat_pos, H[:, j]
                lam_j = None
                for _ in range(self.rounds):
                    below = np.setdiff1d(np.flatnonzero(h < g - slack), held_pos)
                    if below.size == 0:
                        break
                    held_pos = np.concatenate([held_pos, below])
                    held = cand[held_pos]
                    lam_j = self._multipliers(held, H0[held_pos, j:j + 1], g)
                    h = H0[:, j] - S_cc[:, held_pos] @ lam_j[:, 0]
                if lam_j is not None:
                    X[:, j] = x0[:, j] - self._Zt[:, cand[held_pos]] @ lam_j[:, 0]
            out[frames, :, self.up] = X.T
        return out[0] if single else out

    __call__ = apply

    def parameters(self) -> dict:
        return {
            "up_axis": self.up,
            "target_soles": self.target_soles.n_soles,
            "contact_points": int(self.target_soles.points.shape[0]),
            "source_sole_of_target_sole": self.pairing.tolist(),
            "tolerance": self.tolerance,
            "target_ground": self.target_soles.ground,
        }


def contact_constraints(op, source_shape, target_shape, up: int = 1, tolerance: float = DEFAULT_TOLERANCE,
                        ground_band: float = DEFAULT_GROUND_BAND) -> ContactConstraints:
    """Find the soles of both reference shapes and build :class:`ContactConstraints` for ``op``."""
    src = find_soles(source_shape, up=up, ground_band=ground_band)
    tgt = find_soles(target_shape, up=up, ground_band=ground_band)
    return ContactConstraints(op, src, tgt, tolerance=tolerance)


def ground_contact_report(frames, reference, soles: Soles, active) -> dict:
    """How far the target soles are from the ground in the frames where they should touch it.

    For each held (frame, sole), the lowest vertex among the reference vertices of that sole region
    (within the ground band, nearest to the sole's contact points) against the ground height, in %
    of the reference diagonal.

    Parameters
    ----------
    frames : ndarray, shape (F, m, 3)
    reference : ndarray, shape (m, 3)
    soles : Soles
        The target's soles.
    active : ndarray of bool, shape (F, n_soles)

    Returns
    -------
    dict
        ``{"held": count, "mean_gap_percent": ..., "max_gap_percent": ...}`` (gaps are absolute).
    """
    from scipy.spatial import cKDTree

    reference = np.asarray(reference, dtype=np.float64)
    diag = float(np.linalg.norm(reference.max(0) - reference.min(0)))
    up = soles.up
    low = np.flatnonzero(reference[:, up] <= soles.ground + DEFAULT_GROUND_BAND * soles.height)
    owner = cKDTree(soles.points).query(reference[low])[1]
    region = [low[soles.sole[owner] == s] for s in range(soles.n_soles)]
    gaps = []
    for f, row in enumerate(np.asarray(active, dtype=bool)):
        for s in np.flatnonzero(row):
            gaps.append(abs(float(frames[f, region[s], up].min()) - soles.ground) / diag * 100)
    gaps_arr = np.asarray(gaps)
    return {"held": int(gaps_arr.size),
            "mean_gap_percent": float(gaps_arr.mean()) if gaps else 0.0,
            "max_gap_percent": float(gaps_arr.max()) if gaps else 0.0}

"""Running sums of stored integers, kept within the format's stated range.

Delta-coded streams (coefficients and residuals along time, the residual model's means, bases and
weights, ``QPAR`` exponents) are restored by running sums. The format states one range for every
stored value and every running sum: magnitude below ``2^52`` (:data:`vhma.format.limits.MAX_INTEGER`);
a file that breaks it is corrupt. int64 sums could wrap silently, so they are guarded here: the sum is
first formed in float64, whose error is far below the margin to ``2^62``, and only then in int64.
"""

from __future__ import annotations

import numpy as np

from vhma.errors import CorruptDataError
from vhma.format.limits import MAX_INTEGER

__all__ = ["check_range", "running_sum"]

#: float64 running sums below this magnitude cannot hide an int64 wrap (their rounding error is
#: at most length x 2^-52 x 2^52 x length, far below 2^62 for any length a file may hold)
_SAFE_FLOAT = float(1 << 62)


def check_range(values: np.ndarray, what: str) -> np.ndarray:
    """``values`` unchanged, or :class:`CorruptDataError` where one is ``2^52`` or more in magnitude."""
    v = np.asarray(values)
    if v.size and (int(v.max()) >= MAX_INTEGER or int(v.min()) <= -MAX_INTEGER):
        raise CorruptDataError(f"{what}: value beyond the format's range of +-2^52")
    return v


def running_sum(values: np.ndarray, axis: int, what: str) -> np.ndarray:
    """``np.cumsum(values, axis)`` (int64) where every value and every partial sum is below ``2^52``.

    Raises
    ------
    CorruptDataError
        Where a stored value or a running sum reaches ``2^52`` in magnitude.
    """
    v = check_range(np.asarray(values, dtype=np.int64), what)
    if v.size == 0 or v.shape[axis] <= 1:
        return v.copy()
    approx = np.cumsum(v, axis=axis, dtype=np.float64)
    if np.abs(approx).max() >= _SAFE_FLOAT:
        raise CorruptDataError(f"{what}: running sum beyond the format's range of +-2^52")
    return check_range(np.cumsum(v, axis=axis), f"{what} (running sum)")

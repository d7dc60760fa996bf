"""Compiled kernel of the hysteresis identification: play outputs and their threshold derivatives."""

import numpy as np
from numba import njit

from piezodesign.kernels.hysteresis import play_clamp

__all__ = ["play_sensitivity"]


@njit(cache=True)
def play_sensitivity(v, r, p0, s0):
    """Play outputs and their derivatives with respect to the thresholds.

    A clamped operator follows ``v - r`` (derivative -1) or ``v + r`` (+1); a holding
    one keeps the derivative of the sample it last clamped at.

    Parameters
    ----------
    v, r, p0 : ndarray, ndarray, ndarray
        Input signal (N,), thresholds (n,) and initial play outputs (n,, not modified), as
        for :func:`~piezodesign.kernels.hysteresis.play_bank`.
    s0 : ndarray, shape (n,)
        Their initial derivatives with respect to the thresholds (not modified).

    Returns
    -------
    P : ndarray, shape (N, n)
        Play outputs after each sample.
    S : ndarray, shape (N, n)
        Their derivatives with respect to the thresholds.
    """
    n = r.shape[0]
    P = np.empty((v.shape[0], n))
    S = np.empty((v.shape[0], n))
    p = p0.copy()
    s = s0.copy()
    for k in range(v.shape[0]):
        for i in range(n):
            q = play_clamp(p[i], v[k], r[i])
            if q > p[i]:                 # pushed up to v - r
                s[i] = -1.0
            elif q < p[i]:               # pushed down to v + r
                s[i] = 1.0
            p[i] = q
            P[k, i] = p[i]
            S[k, i] = s[i]
    return P, S

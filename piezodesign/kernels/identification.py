"""Compiled kernel of the hysteresis identification: play outputs and their threshold derivatives."""

import numpy as np
from numba import njit

__all__ = ["play_sensitivity"]


@njit(cache=True)
def play_sensitivity(v, r, p0, s0):
    """Play outputs and their derivatives with respect to the thresholds.

    A clamped operator follows ``v - r`` (derivative -1) or ``v + r`` (+1); a holding
    one keeps the derivative of the sample it last clamped at.

    Parameters
    ----------
    v : ndarray, shape (N,)
        Input signal.
    r : ndarray, shape (n,)
        Thresholds.
    p0 : ndarray, shape (n,)
        Initial play outputs (not modified).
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
            if p[i] < v[k] - r[i]:
                p[i] = v[k] - r[i]
                s[i] = -1.0
            elif p[i] > v[k] + r[i]:
                p[i] = v[k] + r[i]
                s[i] = 1.0
            P[k, i] = p[i]
            S[k, i] = s[i]
    return P, S

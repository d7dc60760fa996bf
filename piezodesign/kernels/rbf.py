"""Gaussian radial-basis-function activations, one sample (Eq. 19), for the sliding-mode kernel."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["rbf_activations"]


@njit(cache=True)
def rbf_activations(z, centres, width, out):
    """Activations of one sub-network at input ``z``, bias first.

    ``out[0] = 1`` (bias), ``out[1 + l] = exp(-(z - mu_l)^2 / (2 width^2))``.

    Parameters
    ----------
    z : float
        The sub-network's input.
    centres : ndarray, shape (L,)
        Gaussian centres ``mu_l``, in the input's unit.
    width : float
        Common Gaussian width, in the input's unit.
    out : ndarray, shape (L + 1,)
        Written in place.
    """
    out[0] = 1.0
    c = -0.5 / (width * width)
    for j in range(centres.shape[0]):
        d = z - centres[j]
        out[1 + j] = np.exp(c * d * d)

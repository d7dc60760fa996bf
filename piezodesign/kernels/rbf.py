"""Gaussian radial-basis-function activations, one sample (Eq. 19), for the sliding-mode kernel."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["RBF_EXP_CUTOFF", "rbf_activations"]

#: An activation whose exponent is below ``-RBF_EXP_CUTOFF`` is set to 0 instead of computed:
#: exp(-40) = 4.2e-18 of the centre's value, below the round-off of any sum it enters, while
#: most of a 30-centre network's exponentials are skipped (the generated C does the same).
RBF_EXP_CUTOFF = 40.0


@njit(cache=True)
def rbf_activations(z, centres, width, out):
    """Activations of one sub-network at input ``z``, bias first.

    ``out[0] = 1`` (bias), ``out[1 + l] = exp(-(z - mu_l)^2 / (2 width^2))``, 0 where the
    exponent is below ``-RBF_EXP_CUTOFF``.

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
        a = c * d * d
        out[1 + j] = np.exp(a) if a > -RBF_EXP_CUTOFF else 0.0

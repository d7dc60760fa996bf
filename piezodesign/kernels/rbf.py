"""Gaussian radial-basis-function activations, one sample (Eq. 19), for the sliding-mode kernel."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["RBF_EXP_CUTOFF", "rbf_activations", "rbf_outputs"]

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


@njit(cache=True)
def rbf_outputs(z, centres, width, weights, out):
    """Outputs ``W' sigma(z_n)`` of one sub-network along the inputs ``z``, bias included.

    The activations of :func:`rbf_activations` (the same cutoff), summed with the weights
    sample by sample: along a long record this skips the dense (N, L + 1) activation matrix.

    Parameters
    ----------
    z : ndarray, shape (N,)
        The sub-network's inputs.
    centres : ndarray, shape (L,)
        Gaussian centres, in the input's unit.
    width : float
        Common Gaussian width, in the input's unit.
    weights : ndarray, shape (L + 1,)
        Bias weight first, then one per centre.
    out : ndarray, shape (N,)
        Written in place.
    """
    c = -0.5 / (width * width)
    for n in range(z.shape[0]):
        acc = weights[0]
        for j in range(centres.shape[0]):
            d = z[n] - centres[j]
            a = c * d * d
            if a > -RBF_EXP_CUTOFF:
                acc += weights[1 + j] * np.exp(a)
        out[n] = acc

"""Gaussian radial-basis-function activations, one sample (Eq. 19), for the sliding-mode kernel.

On a uniform grid of centres (``mu_j = mu_0 + j h``, as :meth:`SubNetwork.covering
<piezodesign.controllers.rbf.SubNetwork.covering>` lays them out) the Gaussians are computed
by a recurrence instead of one ``exp`` each: from the centre nearest the input, ``j0``,

    g_{j+1} = g_j r_j,   r_{j+1} = r_j q,   q = exp(-h^2 / width^2),

outward both ways (``r`` starts at ``exp(c (h^2 - 2 h d_j0))`` upward and ``exp(c (h^2 + 2 h
d_j0))`` downward, ``c = -1 / (2 width^2)``, ``d_j0 = z - mu_j0``): three ``exp`` per
sub-network.  The recurrence agrees with the formula to a relative ~1e-13 (each step adds
a rounding; ``tests/test_references.py`` holds it to that).  The set of active Gaussians is
exactly the formula's: the exponent ``c (z - mu_j)^2`` is computed directly for every
Gaussian the recurrence reaches, and the walk stops at the first one at or below
``-RBF_EXP_CUTOFF``.  Centres that are not on a uniform grid (``spacing`` 0) fall back to
one ``exp`` per Gaussian.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["RBF_EXP_CUTOFF", "rbf_window", "rbf_activations", "rbf_outputs", "uniform_spacing"]

#: An activation whose exponent is at or below ``-RBF_EXP_CUTOFF`` is set to 0 instead of
#: computed: exp(-40) = 4.2e-18 of the centre's value, below the round-off of any sum it
#: enters, while most of a network's exponentials are skipped (the generated C does the same).
RBF_EXP_CUTOFF = 40.0


def uniform_spacing(centres, width):
    """The grid spacing and recurrence ratio of a sub-network's centres, ``(0, 0)`` when not uniform.

    Centres count as uniform when they increase and each lies within 4 ulps (of the largest
    magnitude in the grid) of ``mu_0 + j h``, ``h = (mu_last - mu_0) / (L - 1)`` (what
    ``numpy.linspace`` gives).

    Parameters
    ----------
    centres : array_like, shape (L,)
        Gaussian centres, in the input's unit.
    width : float
        Common Gaussian width, in the input's unit.

    Returns
    -------
    spacing : float
        ``h``, or 0 for centres the kernel evaluates one ``exp`` each.
    ratio : float
        ``q = exp(-h^2 / width^2)``, or 0.
    """
    mu = np.asarray(centres, dtype=float).ravel()
    if mu.size < 2 or not np.all(np.isfinite(mu)):
        return 0.0, 0.0
    h = (mu[-1] - mu[0]) / (mu.size - 1)
    if not h > 0.0:
        return 0.0, 0.0
    tol = 4.0 * np.finfo(float).eps * max(float(np.max(np.abs(mu))), h)
    if np.max(np.abs(mu - (mu[0] + np.arange(mu.size) * h))) > tol or np.any(np.diff(mu) <= 0.0):
        return 0.0, 0.0
    return float(h), math.exp(-(h * h) / (width * width))


@njit(cache=True, inline="always")
def rbf_window(z, mu, m0, L, width, spacing, ratio, out, o0):
    """The active Gaussians of one sub-network at input ``z`` (no bias), and where they are.

    ``out[o0 + j] = exp(c (z - mu_j)^2)``, ``c = -1 / (2 width^2)``, for ``j`` in ``[lo, hi)``: the
    Gaussians whose exponent is above ``-RBF_EXP_CUTOFF``; every other activation is 0 and
    its slot is left as it was.  With ``spacing > 0`` the centres must be the uniform grid
    :func:`uniform_spacing` reports (the recurrence of the module docstring).  The arrays are
    read and written at offsets (no views: the step kernel calls this 8 times a sample).

    Parameters
    ----------
    z : float
        The sub-network's input.
    mu : ndarray
        Holds the Gaussian centres ``mu_j = mu[m0 + j]``, in the input's unit.
    m0 : int
        Where the centres start in ``mu``.
    L : int
        Number of Gaussians.
    width : float
        Common Gaussian width, in the input's unit.
    spacing : float
        Grid spacing ``h`` of the centres, 0 for one ``exp`` per Gaussian.
    ratio : float
        ``exp(-h^2 / width^2)`` (unused with ``spacing`` 0).
    out : ndarray
        Written in place at ``out[o0 + j]``, ``lo <= j < hi``.
    o0 : int
        Where Gaussian 0's activation goes in ``out``.

    Returns
    -------
    lo, hi : int
        The active Gaussians are ``lo <= j < hi`` (``lo == hi``: none).
    """
    c = -0.5 / (width * width)
    if spacing <= 0.0:
        for j in range(L):
            d = z - mu[m0 + j]
            a = c * d * d
            out[o0 + j] = np.exp(a) if a > -RBF_EXP_CUTOFF else 0.0
        return 0, L
    # the nearest centre: the grid's guess, then the exact nearest by distance
    t = (z - mu[m0]) / spacing
    j0 = 0
    if t >= L - 1:
        j0 = L - 1
    elif t > 0.0:
        j0 = int(t + 0.5)
    while j0 + 1 < L and abs(z - mu[m0 + j0 + 1]) < abs(z - mu[m0 + j0]):
        j0 += 1
    while j0 > 0 and abs(z - mu[m0 + j0 - 1]) < abs(z - mu[m0 + j0]):
        j0 -= 1
    d0 = z - mu[m0 + j0]
    a0 = c * d0 * d0
    if not a0 > -RBF_EXP_CUTOFF:
        return j0, j0
    g0 = np.exp(a0)
    out[o0 + j0] = g0
    h = spacing
    # the walks index with unsigned offsets (every index here is >= 0): numba then leaves out
    # its negative-index wraparound, three integer instructions per access in these loops
    um = np.uint64(m0)
    uo = np.uint64(o0)
    # upward: g_{j+1} = g_j r, r <- r q
    hi = j0 + 1
    g = g0
    r = np.exp(c * (h * h - 2.0 * h * d0))
    while hi < L:
        d = z - mu[um + np.uint64(hi)]
        if not c * d * d > -RBF_EXP_CUTOFF:
            break
        g = g * r
        out[uo + np.uint64(hi)] = g
        r = r * ratio
        hi += 1
    # downward
    lo = j0
    g = g0
    r = np.exp(c * (h * h + 2.0 * h * d0))
    while lo > 0:
        d = z - mu[um + np.uint64(lo - 1)]
        if not c * d * d > -RBF_EXP_CUTOFF:
            break
        g = g * r
        out[uo + np.uint64(lo - 1)] = g
        r = r * ratio
        lo -= 1
    return lo, hi


@njit(cache=True)
def rbf_activations(z, centres, width, spacing, ratio, out):
    """All activations of one sub-network at input ``z``, bias first (the formula of Eq. 19).

    ``out[0] = 1`` (bias), ``out[1 + j] = exp(-(z - mu_j)^2 / (2 width^2))``, 0 where the
    exponent is at or below ``-RBF_EXP_CUTOFF``: :func:`rbf_window` written out in full.

    Parameters
    ----------
    z : float
        The sub-network's input.
    centres : ndarray, shape (L,)
        Gaussian centres ``mu_j``, in the input's unit.
    width : float
        Common Gaussian width, in the input's unit.
    spacing : float
        Grid spacing of the centres (:func:`uniform_spacing`), 0 for one ``exp`` per Gaussian.
    ratio : float
        ``exp(-h^2 / width^2)`` (:func:`uniform_spacing`).
    out : ndarray, shape (L + 1,)
        Written in place.

    Returns
    -------
    lo, hi : int
        The active Gaussians' range, as :func:`rbf_window` returns it.
    """
    out[0] = 1.0
    out[1:] = 0.0
    return rbf_window(z, centres, 0, centres.shape[0], width, spacing, ratio, out, 1)


@njit(cache=True)
def rbf_outputs(z, centres, width, spacing, ratio, weights, out):
    """Outputs ``W' sigma(z_n)`` of one sub-network along the inputs ``z``, bias included.

    The active Gaussians of :func:`rbf_window` (the step's recurrence and cutoff), summed
    with the weights sample by sample: along a long record this skips the dense (N, L + 1)
    activation matrix.

    Parameters
    ----------
    z : ndarray, shape (N,)
        The sub-network's inputs.
    centres : ndarray, shape (L,)
        Gaussian centres, in the input's unit.
    width : float
        Common Gaussian width, in the input's unit.
    spacing, ratio : float
        As :func:`uniform_spacing` returns them (0, 0 for one ``exp`` per Gaussian).
    weights : ndarray, shape (L + 1,)
        Bias weight first, then one per centre.
    out : ndarray, shape (N,)
        Written in place.
    """
    L = centres.shape[0]
    g = np.zeros(L)
    for n in range(z.shape[0]):
        lo, hi = rbf_window(z[n], centres, 0, L, width, spacing, ratio, g, 0)
        acc = weights[0]
        for j in range(lo, hi):
            acc += weights[1 + j] * g[j]
        out[n] = acc

"""Gaussian radial-basis-function networks (Eqs. 17-21) and their offline fit.

A sub-network has ``L`` Gaussians of one scalar input plus a bias,
``sigma(z) = [1, exp(-(z - mu_l)^2 / (2 width^2))]``, and estimates
``G(z) ~ W^T sigma(z)``.  The paper splits ``G_i`` into four sub-networks
(Eq. 30, reading note 5), each fed by the input its term depends on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from piezodesign.errors import ConfigError

__all__ = ["SubNetwork", "rbf_activations", "fit_offline", "SUBNETS"]

#: The four sub-networks of Eq. (30) and the input each one takes.
SUBNETS = ("m", "c", "k", "co")
SUBNET_INPUTS = {
    "m": "xdd_d - lambda * de (um/s^2)",
    "c": "x_dot (um/s)",
    "k": "x (um)",
    "co": "x_j, the other axis (um)",
}


@njit(cache=True)
def rbf_activations(z, centres, width, out):
    """``out[0] = 1`` (bias), ``out[1 + l] = exp(-(z - mu_l)^2 / (2 width^2))``."""
    out[0] = 1.0
    c = -0.5 / (width * width)
    for j in range(centres.shape[0]):
        d = z - centres[j]
        out[1 + j] = np.exp(c * d * d)


@dataclass(frozen=True)
class SubNetwork:
    """Centres and width of one sub-network over the interval its input visits.

    Parameters
    ----------
    centres : ndarray, shape (L,)
    width : float
        Common Gaussian width (``eta_i`` of Eq. 19), in the input's unit.
    """

    centres: np.ndarray
    width: float

    def __post_init__(self):
        c = np.asarray(self.centres, float)
        if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
            raise ConfigError("centres must be a non-empty finite vector")
        if not (np.isfinite(self.width) and self.width > 0):
            raise ConfigError(f"width must be positive and finite, got {self.width!r}")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "width", float(self.width))

    @classmethod
    def covering(cls, lo, hi, n_centres=30, width_per_spacing=1.0):
        """``n_centres`` evenly spaced over ``[lo, hi]``, width a multiple of the spacing."""
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ConfigError(f"the interval [{lo}, {hi}] is empty or not finite")
        c = np.linspace(lo, hi, n_centres)
        spacing = (hi - lo) / max(n_centres - 1, 1)
        return cls(c, width_per_spacing * spacing)

    @property
    def interval(self):
        return float(self.centres[0]), float(self.centres[-1])

    def activations(self, z):
        """Activation matrix, shape (N, L + 1), bias first."""
        z = np.atleast_1d(np.asarray(z, float))
        return np.concatenate([np.ones((z.size, 1)),
                               np.exp(-0.5 * ((z[:, None] - self.centres[None, :]) / self.width) ** 2)],
                              axis=1)

    def coverage_gap(self, z):
        """Largest distance (in widths) from a visited input to its nearest centre."""
        z = np.atleast_1d(np.asarray(z, float))
        d = np.min(np.abs(z[:, None] - self.centres[None, :]), axis=1)
        return float(np.max(d) / self.width)


def fit_offline(nets, inputs, target, ridge=1e-9):
    """Least-squares weights of the summed sub-networks for ``target`` (N,).

    Parameters
    ----------
    nets : sequence of SubNetwork
    inputs : sequence of arrays (N,)
        The input of each sub-network.
    target : ndarray (N,)

    Returns
    -------
    weights : list of ndarray, one (L + 1,) per sub-network
    residual : ndarray (N,)
        ``target - estimate``; its largest magnitude is the ``delta_eps`` of Eq. (18).
    """
    Phi = np.concatenate([n.activations(z) for n, z in zip(nets, inputs)], axis=1)
    target = np.asarray(target, float)
    # ridge-regularised normal equations: the four biases are collinear
    A = Phi.T @ Phi
    A[np.diag_indices_from(A)] += ridge * max(np.trace(A) / A.shape[0], 1.0)
    w = np.linalg.solve(A, Phi.T @ target)
    residual = target - Phi @ w
    sizes = np.cumsum([n.centres.size + 1 for n in nets])[:-1]
    return np.split(w, sizes), residual

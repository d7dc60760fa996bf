"""Gaussian radial-basis-function networks (Eqs. 17-21) and their offline fit.

A sub-network has ``L`` Gaussians of one scalar input plus a bias,
``sigma(z) = [1, exp(-(z - mu_l)^2 / (2 width^2))]``, and estimates
``G(z) ~ W^T sigma(z)``.  ``G_i`` is split into four sub-networks (Eq. 30), each fed
by the one input its term depends on (:data:`SUBNET_INPUTS`); the paper does not give
centres and widths, so :meth:`SubNetwork.covering` spreads them over the interval the
input visits (see docs/method.md).  The compiled activations used by the controller are
:func:`piezodesign.kernels.rbf.rbf_activations`; :meth:`SubNetwork.activations` is the
same formula in numpy, and :meth:`SubNetwork.sparse_activations` the same with the step's
cutoff, as a sparse matrix, for the offline fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError
from piezodesign.kernels.rbf import RBF_EXP_CUTOFF, rbf_outputs, uniform_spacing

__all__ = ["SubNetwork", "fit_offline", "weight_set_radius", "SUBNETS", "SUBNET_INPUTS"]

#: The four sub-networks of Eq. (30) and the input each one takes.
SUBNETS = ("m", "c", "k", "co")
SUBNET_INPUTS = {
    "m": "xdd_d - lambda * de (um/s^2)",
    "c": "x_dot (um/s)",
    "k": "x (um)",
    "co": "x_j, the other axis (um)",
}


@dataclass(frozen=True)
class SubNetwork:
    """Centres and width of one sub-network over the interval its input visits.

    Parameters
    ----------
    centres : ndarray, shape (L,)
        Gaussian centres, in the input's unit.
    width : float
        Common Gaussian width (``eta_i`` of Eq. 19), in the input's unit.

    Raises
    ------
    ConfigError
        When the centres are empty or not finite, or the width is not a positive number.
    """

    centres: np.ndarray
    width: float

    def __post_init__(self):
        c = np.asarray(self.centres, float)
        if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
            raise ConfigError("centres must be a non-empty finite vector")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "width", number("width", self.width, positive=True))

    @classmethod
    def covering(cls, lo, hi, n_centres=30, width_per_spacing=1.0):
        """``n_centres`` evenly spaced over ``[lo, hi]``, width a multiple of the spacing.

        Parameters
        ----------
        lo, hi : float
            The interval, ``lo < hi``.
        n_centres : int
            Number of Gaussians ``L``.
        width_per_spacing : float
            Width in units of the centre spacing.

        Returns
        -------
        SubNetwork

        Raises
        ------
        ConfigError
            When the interval is empty or not finite.
        """
        lo = number("lo", lo)
        hi = number("hi", hi)
        if not hi > lo:
            raise ConfigError(f"the interval [{lo}, {hi}] is empty")
        c = np.linspace(lo, hi, n_centres)
        spacing = (hi - lo) / max(n_centres - 1, 1)
        return cls(c, width_per_spacing * spacing)

    @property
    def sum_sigma2(self):
        """``sum_l sigma_l(z)^2`` of the Gaussians (bias left out) away from the ends, averaged over ``z``.

        For evenly spaced centres it is ``sqrt(pi) width / spacing`` (``sqrt(pi)`` one width
        apart); the lumped integral gain of the adaptation on ``S`` is ``K`` times it.

        Returns
        -------
        float
        """
        if self.centres.size < 2:
            return 1.0
        spacing = float(np.mean(np.diff(self.centres)))
        return float(np.sqrt(np.pi) * self.width / spacing)

    @property
    def interval(self):
        """The first and last centre.

        Returns
        -------
        (float, float)
        """
        return float(self.centres[0]), float(self.centres[-1])

    def activations(self, z):
        """Activation matrix at the inputs ``z``, bias first.

        Parameters
        ----------
        z : array_like, shape (N,)
            Inputs, in the sub-network's unit.

        Returns
        -------
        ndarray, shape (N, L + 1)
        """
        z = np.atleast_1d(np.asarray(z, float))
        return np.concatenate([np.ones((z.size, 1)),
                               np.exp(-0.5 * ((z[:, None] - self.centres[None, :]) / self.width) ** 2)],
                              axis=1)

    def sparse_activations(self, z):
        """Activation matrix at the inputs ``z``, bias first, with the step's cutoff, as a sparse matrix.

        The Gaussians whose exponent is at or below ``-RBF_EXP_CUTOFF`` are 0, as in the
        compiled step (:mod:`piezodesign.kernels.rbf`); the others are :meth:`activations`'.

        Parameters
        ----------
        z : array_like, shape (N,)
            Inputs, in the sub-network's unit.

        Returns
        -------
        scipy.sparse.csr_matrix, shape (N, L + 1)
        """
        from scipy import sparse
        z = np.atleast_1d(np.asarray(z, float))
        c = np.asarray(self.centres, float)
        order = np.argsort(c, kind="stable")
        cs = c[order]
        reach = self.width * np.sqrt(2.0 * RBF_EXP_CUTOFF)
        lo = np.searchsorted(cs, z - reach, side="left")
        hi = np.searchsorted(cs, z + reach, side="right")
        k = int(max(np.max(hi - lo, initial=0), 0))
        idx = lo[:, None] + np.arange(k)[None, :]
        keep = idx < hi[:, None]
        idx = np.minimum(idx, cs.size - 1)
        a = -0.5 * ((z[:, None] - cs[idx]) / self.width) ** 2
        keep &= a > -RBF_EXP_CUTOFF
        rows = np.broadcast_to(np.arange(z.size)[:, None], idx.shape)[keep]
        cols = order[idx[keep]] + 1
        vals = np.exp(a[keep])
        n = z.size
        return sparse.csr_matrix((np.concatenate([np.ones(n), vals]),
                                  (np.concatenate([np.arange(n), rows]), np.concatenate([np.zeros(n, int), cols]))),
                                 shape=(n, c.size + 1))

    def output(self, z, weights, *, bias=True):
        """The sub-network's output ``W' sigma(z)`` at the inputs ``z``.

        Parameters
        ----------
        z : array_like, shape (N,)
            Inputs, in the sub-network's unit.
        weights : array_like, shape (L + 1,)
            Bias weight first, then one per centre.
        bias : bool, optional
            Include the bias weight (default True).

        Returns
        -------
        ndarray, shape (N,)
            Computed by the compiled kernel with the step's activation cutoff
            (:data:`~piezodesign.kernels.rbf.RBF_EXP_CUTOFF`).
        """
        z = np.ascontiguousarray(np.atleast_1d(np.asarray(z, float)))
        w = np.array(weights, float)
        if w.shape != (self.centres.size + 1,):
            raise ValueError(f"weights of shape {w.shape}; the sub-network has {self.centres.size} centres and a bias")
        if not bias:
            w[0] = 0.0
        out = np.empty(z.size)
        mu = np.ascontiguousarray(self.centres, dtype=float)
        rbf_outputs(z, mu, float(self.width), *uniform_spacing(mu, self.width), w, out)
        return out

    def coverage_gap(self, z):
        """Largest distance, in widths, from a visited input to its nearest centre.

        Parameters
        ----------
        z : array_like, shape (N,)
            Visited inputs.

        Returns
        -------
        float
        """
        z = np.atleast_1d(np.asarray(z, float))
        c = np.sort(np.asarray(self.centres, float))
        i = np.searchsorted(c, z)                   # the nearest centre is c[i - 1] or c[i]
        d = np.minimum(np.abs(z - c[np.maximum(i - 1, 0)]), np.abs(z - c[np.minimum(i, c.size - 1)]))
        return float(np.max(d) / self.width)


def fit_offline(nets, inputs, target, ridge=1e-9):
    """Least-squares weights of the summed sub-networks for ``target`` (N,).

    Parameters
    ----------
    nets : sequence of SubNetwork
        The sub-networks whose outputs are summed.
    inputs : sequence of arrays (N,)
        The input of each sub-network.
    target : ndarray (N,)
        The values of ``G`` to fit.
    ridge : float
        Ridge regularisation, relative to the mean diagonal of the normal equations.

    Returns
    -------
    weights : list of ndarray, one (L + 1,) per sub-network
    residual : ndarray (N,)
        ``target - estimate``; its largest magnitude is the ``delta_eps`` of Eq. (18).
    """
    from scipy import sparse
    # the step's activations (cutoff included), sparse: each row has a few dozen Gaussians per
    # sub-network, so the normal equations cost O(N x active^2), not O(N x (4 L)^2)
    Phi = sparse.hstack([n.sparse_activations(z) for n, z in zip(nets, inputs)], format="csr")
    target = np.asarray(target, float)
    # ridge-regularised normal equations: the four biases are collinear
    A = (Phi.T @ Phi).toarray()
    A[np.diag_indices_from(A)] += ridge * max(np.trace(A) / A.shape[0], 1.0)
    w = np.linalg.solve(A, Phi.T @ target)
    residual = target - Phi @ w
    sizes = np.cumsum([n.centres.size + 1 for n in nets])[:-1]
    return np.split(w, sizes), residual


def weight_set_radius(gains, shift_um):
    """Radius of the ball around ``W*`` that holds every least change of the weights shifting
    the networks' estimate by up to ``shift_um`` at any input.

    The least-norm change of the weights that moves ``W' sigma_a(z)`` by ``D`` has norm
    ``D / |sigma_a(z)|``, ``sigma_a`` the activations of the adapted weights; the biases are 1
    everywhere and the Gaussians vanish far from their centres, so ``|sigma_a(z)| >= sqrt(n_b)``,
    ``n_b`` the number of adapted biases, and ``r = shift_um / sqrt(n_b)``.

    Parameters
    ----------
    gains : sequence of 5 float
        The bias gain, then the gains ``K`` of the four sub-networks (one bias each).
    shift_um : float
        The largest shift of the estimate the ball must allow (um).

    Returns
    -------
    float
        The radius (um); ``inf`` when no bias adapts (no input-independent floor).
    """
    n_b = 4 if gains[0] > 0 else 0
    return float(shift_um) / np.sqrt(n_b) if n_b else float("inf")

"""Sliding-mode control: model-based (Eq. 12), with RBF estimation (Eqs. 16-22, 28, 30-31), alone.

Units.  The plant is written per unit stiffness (see :mod:`piezodesign.stage.plant`), so the
controller's command ``u`` and everything added to it are displacement-equivalent (um):
``G``, ``eta2``, ``|P|`` and ``delta_eps`` in um, ``eta1`` in s (it multiplies ``S`` in
um/s), ``lambda`` in 1/s, the adaptation gains ``Gamma`` dimensionless.  A gain given
in force units of a plant of stiffness ``k`` maps to these by dividing by ``k``; ``m``
becomes ``m / k = 1 / w_n^2``.  The paper's Table 1 and 2 values, which carry the
authors' unstated dSPACE scaling, are run as written by :func:`paper_gains`.

Per axis ``i`` (``j`` the other), every control period::

    e = y_i - x_d,  de = xdot_hat - xdot_d,  S = de + lambda e              (11)
    z = [xdd_d - lambda de,  xdot_hat,  y_i,  y_j]                           (20, 30)
    G_hat = sum_sub W_sub . sigma_sub(z_sub)  (+ the model's G, Eq. 12)     (21)
    u = G_hat - eta1 S - eta2 sgn(S)                                          (16)
    v = H^{-1}(u)                                                             (9)
    W_sub <- W_sub - dt Gamma_sub sigma_sub S                                 (28)

with ``Gamma_sub = diag(gamma_bias, K_sub, ..., K_sub)`` (Eq. 31 has ``gamma_bias = 1``).
Model-based ``G`` uses the consistent sign of the coupling (reading note 2):
``G = (1/w^2)(xdd_d - lambda de) + (2 zeta / w) xdot + x - C_i(x_j)``.

Practical options, all off in :func:`piezodesign.controllers.smc_design.paper_gains`: network inputs
taken from the reference; a boundary layer ``sat(S / phi)`` in
place of ``sgn(S)``; a first-order filtered velocity in place of the raw backward
difference; sigma-modification and a weight bound (bounded adaptation); adaptation
frozen while the command is outside the amplifier range.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from piezodesign.controllers.base import Controller, hysteresis_views
from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import hyst_inverse_step
from piezodesign.controllers.rbf import SUBNETS, SubNetwork, rbf_activations

__all__ = ["SMCGains", "SlidingModeController", "smc_layout"]

# per-axis parameter block: scalars, then K (4), widths (4), centres (4 x L)
_SCALARS = ("lambda_per_s", "eta1_s", "eta2_um", "boundary_layer_um_per_s", "use_rbf", "use_model",
            "velocity_filter_s", "sigma_mod_per_s", "w_max_um", "freeze_on_saturation",
            "v_min_V", "v_max_V", "a_m_s2", "a_c_s", "a_k", "c1", "c2", "travel_um", "gamma_bias",
            "reference_inputs")
_NS = len(_SCALARS)


def smc_layout(n_centres):
    """Sizes of the per-axis parameter and state blocks for ``n_centres`` Gaussians.

    Parameters: scalars, K (4), widths (4), centres (4 L), reference weights ``W*`` (4 (L+1))
    and the Lyapunov mass ``m/k = 1/w^2``; state: last position, velocity estimate, started
    flag, weights (4 (L+1)).
    """
    return _NS + 8 + 4 * n_centres + 4 * (n_centres + 1) + 1, 3 + 4 * (n_centres + 1)


@dataclass(frozen=True)
class SMCGains:
    """Gains and options of one axis of the sliding-mode controller.

    Parameters
    ----------
    lambda_per_s : float
        Sliding-surface slope ``lambda`` (Eq. 11), 1/s.
    eta1_s : float
        Linear reaching gain ``eta1`` (s).
    eta2_um : float
        Switching gain ``eta2`` (um); the bound ``eta2 > |P| + delta_eps`` is about it.
    K : tuple of 4 float
        Adaptation gains ``K_1..K_4`` of the sub-networks m, c, k, co (Eq. 31).
    gamma_bias : float
        Adaptation gain of each sub-network's bias (1 in Eq. 31).
    nets : tuple of 4 SubNetwork
        Centres and widths of the sub-networks m, c, k, co.
    use_rbf, use_model : bool
        Estimate ``G`` with the networks, and/or add the model's ``G`` (Eq. 12).
    model : tuple (a_m_s2, a_c_s, a_k, c1, c2, travel_um)
        ``G = a_m (xdd_d - lambda de) + a_c xdot + a_k x - travel (c1 s + c2 s^2)``,
        ``s = x_j / travel``; used when ``use_model``.
    boundary_layer_um_per_s : float
        ``phi``: 0 for ``sgn(S)``, else ``sat(S / phi)``.
    velocity_filter_s : float
        0 for the raw backward difference, else a first-order filter time constant.
    sigma_mod_per_s : float
        sigma-modification ``W' = -Gamma (sigma S + sigma_mod W)``; 0 for none.
    w_max_um : float
        Bound on each weight's magnitude (projection); ``inf`` for none.
    freeze_on_saturation : bool
        Hold the weights while the command is outside the amplifier range.
    reference_inputs : bool
        Feed the m, c and k sub-networks with ``xdd_d, xdot_d, x_d`` in place of
        ``xdd_d - lambda de, xdot, x`` (equal on the sliding surface).  With measured
        inputs a learned ``G_k(x)`` feeds position back through its local slope, and
        uneven weights make that slope exceed the stiffness it cancels: on the simulated
        stage this destabilises the loop (see the tests).  The co sub-network keeps ``x_j``.
    """

    lambda_per_s: float
    eta1_s: float
    eta2_um: float
    K: tuple
    nets: tuple
    gamma_bias: float = 1.0
    use_rbf: bool = True
    use_model: bool = False
    model: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    boundary_layer_um_per_s: float = 0.0
    velocity_filter_s: float = 0.0
    sigma_mod_per_s: float = 0.0
    w_max_um: float = float("inf")
    freeze_on_saturation: bool = False
    reference_inputs: bool = False
    notes: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        for name in ("lambda_per_s", "eta1_s", "eta2_um", "gamma_bias", "boundary_layer_um_per_s",
                     "velocity_filter_s", "sigma_mod_per_s"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
                raise ConfigError(f"{name} must be a number, got {x!r}")
            if not np.isfinite(x):
                raise ConfigError(f"{name} must be finite, got {x!r}")
            if x < 0:
                raise ConfigError(f"{name} must not be negative, got {x!r}")
        if not self.w_max_um > 0:
            raise ConfigError(f"w_max_um must be positive, got {self.w_max_um!r}")
        if len(self.K) != 4 or not all(np.isfinite(k) and k >= 0 for k in self.K):
            raise ConfigError(f"K must be four finite non-negative gains, got {self.K!r}")
        if len(self.nets) != 4 or not all(isinstance(n, SubNetwork) for n in self.nets):
            raise ConfigError("nets must be four SubNetwork objects (m, c, k, co)")
        if len({n.centres.size for n in self.nets}) != 1:
            raise ConfigError("the four sub-networks must have the same number of centres")
        if len(self.model) != 6 or not all(np.isfinite(self.model)):
            raise ConfigError(f"model must be six finite numbers, got {self.model!r}")
        object.__setattr__(self, "K", tuple(float(k) for k in self.K))
        object.__setattr__(self, "model", tuple(float(x) for x in self.model))

    @property
    def n_centres(self):
        return self.nets[0].centres.size

    def gamma(self, sub):
        """The diagonal of ``Gamma`` of sub-network ``sub`` (Eq. 31)."""
        k = SUBNETS.index(sub)
        return np.concatenate([[self.gamma_bias], np.full(self.n_centres, self.K[k])])

    def with_options(self, **kw):
        """A copy with some fields changed."""
        return replace(self, **kw)

    def pack(self, v_range_V):
        vals = {"lambda_per_s": self.lambda_per_s, "eta1_s": self.eta1_s, "eta2_um": self.eta2_um,
                "boundary_layer_um_per_s": self.boundary_layer_um_per_s,
                "use_rbf": float(self.use_rbf), "use_model": float(self.use_model),
                "velocity_filter_s": self.velocity_filter_s, "sigma_mod_per_s": self.sigma_mod_per_s,
                "w_max_um": min(self.w_max_um, 1e300), "freeze_on_saturation": float(self.freeze_on_saturation),
                "v_min_V": v_range_V[0], "v_max_V": v_range_V[1], "gamma_bias": self.gamma_bias,
                "reference_inputs": float(self.reference_inputs)}
        vals.update(zip(("a_m_s2", "a_c_s", "a_k", "c1", "c2", "travel_um"), self.model))
        return np.concatenate([[vals[k] for k in _SCALARS], self.K, [n.width for n in self.nets],
                               *[n.centres for n in self.nets]])


@njit(cache=True)
def _smc_axis(p, s, dt, L, y, y_other, xd, xd_dot, xd_ddot, hp, hs, log, i):
    """One axis of the sliding-mode step; returns the voltage."""
    lam = p[0]
    # velocity estimate
    if s[2] == 0.0:
        s[0] = y
        s[2] = 1.0
    raw = (y - s[0]) / dt
    tau = p[6]
    if tau > 0.0:
        s[1] += dt / (tau + dt) * (raw - s[1])
    else:
        s[1] = raw
    s[0] = y
    xdot = s[1]
    e = y - xd
    de = xdot - xd_dot
    S = de + lam * e
    zin = np.empty(4)
    if p[19] != 0.0:  # networks fed by the reference: no feedback through their slopes
        zin[0] = xd_ddot
        zin[1] = xd_dot
        zin[2] = xd
    else:
        zin[0] = xd_ddot - lam * de
        zin[1] = xdot
        zin[2] = y
    zin[3] = y_other
    nb = L + 1
    sig = np.empty((4, nb))
    ghat = 0.0
    if p[4] != 0.0:
        for k in range(4):
            rbf_activations(zin[k], p[_NS + 8 + k * L:_NS + 8 + (k + 1) * L], p[_NS + 4 + k], sig[k])
            W = s[3 + k * nb:3 + (k + 1) * nb]
            for j in range(nb):
                ghat += W[j] * sig[k, j]
    if p[5] != 0.0:
        xo = y_other / p[17]
        ghat += p[12] * (xd_ddot - lam * de) + p[13] * xdot + p[14] * y - p[17] * (p[15] * xo + p[16] * xo * xo)
    phi = p[3]
    if phi > 0.0:
        sw = min(1.0, max(-1.0, S / phi))
    else:
        sw = 1.0 if S > 0.0 else (-1.0 if S < 0.0 else 0.0)
    u = ghat - p[1] * S - p[2] * sw
    v = hyst_inverse_step(hp, hs, u, dt)
    # adaptation (28), with the optional bounds
    wnorm = 0.0
    if p[4] != 0.0:
        frozen = p[9] != 0.0 and (v < p[10] or v > p[11])
        for k in range(4):
            W = s[3 + k * nb:3 + (k + 1) * nb]
            for j in range(nb):
                g = p[18] if j == 0 else p[_NS + k]
                if not frozen:
                    W[j] -= dt * g * (sig[k, j] * S + p[7] * W[j])
                    if W[j] > p[8]:
                        W[j] = p[8]
                    elif W[j] < -p[8]:
                        W[j] = -p[8]
                wnorm += W[j] * W[j]
    # Lyapunov function (26) per unit stiffness: (1/2)(m/k) S^2 + (1/2) Wt' Gamma^-1 Wt
    ws = _NS + 8 + 4 * L
    V = 0.5 * p[ws + 4 * nb] * S * S
    if p[4] != 0.0:
        for k in range(4):
            W = s[3 + k * nb:3 + (k + 1) * nb]
            for j in range(nb):
                g = p[18] if j == 0 else p[_NS + k]
                if g > 0.0:
                    wt = W[j] - p[ws + k * nb + j]
                    V += 0.5 * wt * wt / g
    log[i] = S
    log[2 + i] = np.sqrt(wnorm)
    log[4 + i] = ghat
    log[6 + i] = u
    log[8 + i] = V
    return v


@njit(cache=True)
def smc_step(p, s, t, y_meas, ref, v_out, log):
    """The sliding-mode step for both axes (see the module docstring)."""
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po]
    L = int(p[po + 1])
    pb = _NS + 8 + 4 * L + 4 * (L + 1) + 1
    sb = 3 + 4 * (L + 1)
    a0 = po + 2
    v_out[0] = _smc_axis(p[a0:a0 + pb], s[so:so + sb], dt, L, y_meas[0], y_meas[1],
                         ref[0, 0], ref[0, 1], ref[0, 2], hp0, hs0, log, 0)
    v_out[1] = _smc_axis(p[a0 + pb:a0 + 2 * pb], s[so + sb:so + 2 * sb], dt, L, y_meas[1], y_meas[0],
                         ref[1, 0], ref[1, 1], ref[1, 2], hp1, hs1, log, 1)


class SlidingModeController(Controller):
    """Sliding-mode controller for both axes.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        Identified hysteresis models for the inverse compensation.
    gains : tuple of two SMCGains
    dt_s : float
    v_range_V : (float, float)
        Amplifier range (used when adaptation freezes on saturation).
    name : str
    initial_weights : ndarray, shape (2, 4, L + 1), optional
        Network weights at start (zero, as in the paper, by default).
    reference_weights : ndarray, shape (2, 4, L + 1), optional
        The ideal weights ``W*`` of Eq. (24) (e.g. the offline fit of ``G``), used only to
        log the Lyapunov function (26); zero by default.
    lyapunov_mass_s2 : (float, float)
        ``m/k = 1/w^2`` per axis for the Lyapunov function.
    """

    kernel = staticmethod(smc_step)
    log_names = ("S_x", "S_y", "W_norm_x", "W_norm_y", "G_hat_x", "G_hat_y", "u_x", "u_y",
                 "V_x", "V_y")

    def __init__(self, models, gains, dt_s, v_range_V=(-20.0, 120.0), name="SMC+RBF",
                 initial_weights=None, reference_weights=None, lyapunov_mass_s2=(0.0, 0.0)):
        super().__init__(models, dt_s)
        if len(gains) != 2 or not all(isinstance(g, SMCGains) for g in gains):
            raise ConfigError("gains must be two SMCGains (x, y)")
        if gains[0].n_centres != gains[1].n_centres:
            raise ConfigError("both axes must use the same number of centres")
        self.gains = tuple(gains)
        self.v_range_V = tuple(float(v) for v in v_range_V)
        self.name = name
        L = gains[0].n_centres
        if initial_weights is None:
            initial_weights = np.zeros((2, 4, L + 1))
        initial_weights = np.asarray(initial_weights, float)
        if initial_weights.shape != (2, 4, L + 1) or not np.all(np.isfinite(initial_weights)):
            raise ConfigError(f"initial_weights must be finite with shape (2, 4, {L + 1}),"
                              f" got {initial_weights.shape}")
        self.initial_weights = initial_weights
        self.reference_weights = (np.zeros_like(initial_weights) if reference_weights is None
                                  else np.asarray(reference_weights, float).reshape(initial_weights.shape))
        self.lyapunov_mass_s2 = tuple(float(m) for m in lyapunov_mass_s2)

    def _own(self):
        L = self.gains[0].n_centres
        p = np.concatenate([[L]] + [np.concatenate([g.pack(self.v_range_V), self.reference_weights[i].ravel(),
                                                     [self.lyapunov_mass_s2[i]]])
                                    for i, g in enumerate(self.gains)])
        sb = smc_layout(L)[1]
        s = np.zeros(2 * sb)
        for i in range(2):
            s[i * sb + 3:(i + 1) * sb] = self.initial_weights[i].ravel()
        return p, s

    def weights(self, state, axis):
        """The network weights of one axis from a state array, shape (4, L + 1)."""
        L = self.gains[0].n_centres
        _, sb = smc_layout(L)
        so = sum(int(m.pack()[0]) + 2 for m in self.models)
        blk = state[so + axis * sb: so + (axis + 1) * sb]
        return blk[3:].reshape(4, L + 1)

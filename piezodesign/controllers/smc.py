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

(the designed controller adds bounds: see the options below and docs/method.md, 4.3)

with ``Gamma_sub = diag(gamma_bias, K_sub, ..., K_sub)`` (Eq. 31 has ``gamma_bias = 1``).
Model-based ``G`` subtracts the coupling ``C_i(x_j)``, the sign that makes the law cancel
the coupling term of the plant (see docs/method.md):
``G = (1/w^2)(xdd_d - lambda de) + (2 zeta / w) xdot + x - C_i(x_j)``.

The step kernel is :func:`piezodesign.kernels.smc.smc_step`; its parameter and state
layout is declared in :mod:`piezodesign.kernels.layout`.

Practical options, all off in :func:`piezodesign.controllers.smc_design.paper_gains`: network inputs
taken from the reference; a boundary layer ``sat(S / phi)`` in
place of ``sgn(S)``; a first-order filtered velocity in place of the raw backward
difference; bounded adaptation (leakage toward ``W*``, projection onto
a ball around ``W*`` and a box); adaptation frozen while the command is outside the
amplifier range.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from piezodesign.checks import number
from piezodesign.controllers.base import Controller
from piezodesign.controllers.rbf import SUBNETS, SubNetwork
from piezodesign.errors import ConfigError
from piezodesign.kernels.layout import controller_layouts, smc_counts, smc_layouts
from piezodesign.controllers.resonance import ResonanceFilter, filter_coefficients, run_filter
from piezodesign.kernels.rbf import uniform_spacing
from piezodesign.kernels.smc import smc_axis_weights, smc_set_axis_weights, smc_step

__all__ = ["SMCGains", "SlidingModeController", "weight_rows", "weights_to_lists"]


def weight_rows(W, counts, name="weights"):
    """One axis' network weights as four rows, checked against the sub-networks' counts.

    The weights of an axis are a tuple of four 1-D arrays, one per sub-network m, c, k, co,
    each ``L_k + 1`` long (bias first): the sub-networks can hold different numbers of
    Gaussians, so the four rows need not have one length.  A ``(4, L + 1)`` array is
    accepted when the four counts are equal.

    Parameters
    ----------
    W : sequence of 4 array_like
        The rows, bias first.
    counts : sequence of 4 int
        ``(L_m, L_c, L_k, L_co)``.
    name : str, optional
        What the weights are, for the error message.

    Returns
    -------
    tuple of 4 ndarray
        New float arrays.

    Raises
    ------
    ConfigError
        Naming ``name`` and the sub-network: not four rows, a row of the wrong length, or a
        value that is not finite.
    """
    try:
        rows = [np.array(w, dtype=float).reshape(-1) for w in W]
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be four arrays of numbers (m, c, k, co)") from None
    if len(rows) != 4:
        raise ConfigError(f"{name} must be four arrays (m, c, k, co), got {len(rows)}")
    for sub, w, n in zip(SUBNETS, rows, counts):
        if w.size != n + 1:
            raise ConfigError(f"{name}[{sub}] must hold {n + 1} weights (bias and {n} Gaussians), got {w.size}")
        if not np.all(np.isfinite(w)):
            raise ConfigError(f"{name}[{sub}] must be finite")
    return tuple(rows)


def weights_to_lists(weights):
    """Weights of both axes (each a tuple of four rows, :func:`weight_rows`) as nested lists for JSON.

    Parameters
    ----------
    weights : sequence of 2 sequences of 4 array_like
        Axes x, y, then sub-networks m, c, k, co.

    Returns
    -------
    list
        ``[axis][sub-network][weight]``, rows of possibly different lengths.
    """
    return [[np.asarray(r, float).tolist() for r in axis] for axis in weights]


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
        sigma-modification (leakage) of the Gaussians' weights toward the reference weights
        ``W*``, ``W' = -Gamma (sigma S + sigma_mod (W - W*))`` (the biases do not leak: a leak
        on them leaves a static error where ``W*`` is off); 0 for none.
    w_max_um : float
        Bound on each weight's magnitude (a box); ``inf`` for none.
    w_radius_um : float
        Radius of the ball ``|W - W*| <= w_radius`` (Euclidean, over the four sub-networks of
        the axis) the weights are projected onto after every update; ``inf`` for none.
    freeze_on_saturation : bool
        Hold the weights while the command is outside the amplifier range.
    reference_inputs : bool
        Feed the m, c and k sub-networks with ``xdd_d, xdot_d, x_d`` in place of
        ``xdd_d - lambda de, xdot, x`` (equal on the sliding surface).  With measured
        inputs a learned ``G_k(x)`` feeds position back through its local slope, and
        uneven weights make that slope exceed the stiffness it cancels: on the simulated
        stage this destabilises the loop (see the tests).  The co sub-network keeps ``x_j``.
    resonance_filter : ResonanceFilter, dict or None
        A filter on ``S`` ahead of the reaching terms and the adaptation
        (:class:`~piezodesign.controllers.resonance.ResonanceFilter`); None for none.
    coupling_filter : ResonanceFilter, dict or None
        A filter on the other axis' measured position ahead of the coupling sub-network
        (:func:`~piezodesign.controllers.resonance.coupling_filter`, a low-pass well below the
        resonances); None: the raw measurement.
    velocity_input_filter : ResonanceFilter, dict or None
        A low-pass on the velocity sub-network's input (``x_d'`` with ``reference_inputs``,
        else the estimated velocity) well above the tasks' frequencies; None: the input as is.
        A short fast move (a small step) then barely moves the input, so what the velocity
        Gaussians learned at a standstill stays in the estimate (docs/method.md, 5).
    notes : dict
        Free-form notes of the design that produced the gains (not compared).

    Raises
    ------
    ConfigError
        When a gain is not a number in its range, or the networks are not four
        sub-networks.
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
    w_radius_um: float = float("inf")
    freeze_on_saturation: bool = False
    reference_inputs: bool = False
    resonance_filter: object = None
    coupling_filter: object = None
    velocity_input_filter: object = None
    notes: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        for name in ("lambda_per_s", "eta1_s", "eta2_um", "gamma_bias", "boundary_layer_um_per_s",
                     "velocity_filter_s", "sigma_mod_per_s"):
            object.__setattr__(self, name, number(name, getattr(self, name), nonneg=True))
        if not self.w_max_um > 0:   # inf (no bound) is allowed
            raise ConfigError(f"w_max_um must be positive, got {self.w_max_um!r}")
        if not self.w_radius_um > 0:   # inf (no ball) is allowed
            raise ConfigError(f"w_radius_um must be positive, got {self.w_radius_um!r}")
        if len(self.K) != 4:
            raise ConfigError(f"K must be four gains (m, c, k, co), got {self.K!r}")
        K = tuple(number(f"K[{i}]", k, nonneg=True) for i, k in enumerate(self.K))
        if len(self.nets) != 4 or not all(isinstance(n, SubNetwork) for n in self.nets):
            raise ConfigError("nets must be four SubNetwork objects (m, c, k, co)")
        if len(self.model) != 6:
            raise ConfigError(f"model must be six numbers (a_m_s2, a_c_s, a_k, c1, c2, travel_um), got {self.model!r}")
        model = tuple(number(f"model[{i}]", x) for i, x in enumerate(self.model))
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "resonance_filter", ResonanceFilter.coerce(self.resonance_filter))
        object.__setattr__(self, "coupling_filter", ResonanceFilter.coerce(self.coupling_filter))
        object.__setattr__(self, "velocity_input_filter", ResonanceFilter.coerce(self.velocity_input_filter))

    def network_inputs(self, zin, dt_s):
        """The sub-networks' inputs along a record as the compiled step reads them.

        The velocity input through :attr:`velocity_input_filter`, the coupling input through
        :attr:`coupling_filter` (each from rest at its first sample,
        :func:`~piezodesign.controllers.resonance.run_filter`); the other two as they are.

        Parameters
        ----------
        zin : sequence of four array_like
            The unfiltered inputs ``(z_m, z_c, z_k, z_co)``, one sample per control period.
        dt_s : float
            Control period (s).

        Returns
        -------
        tuple of four ndarray
        """
        z_m, z_c, z_k, z_co = (np.asarray(z, float) for z in zin)
        return (z_m, run_filter(self.velocity_input_filter, z_c, dt_s), z_k,
                run_filter(self.coupling_filter, z_co, dt_s))

    @property
    def n_centres(self):
        """Number of Gaussians of each sub-network, ``(L_m, L_c, L_k, L_co)``.

        Returns
        -------
        tuple of 4 int
        """
        return tuple(int(n.centres.size) for n in self.nets)

    def gamma(self, sub):
        """The diagonal of ``Gamma`` of one sub-network (Eq. 31).

        Parameters
        ----------
        sub : {"m", "c", "k", "co"}
            The sub-network.

        Returns
        -------
        ndarray, shape (L_sub + 1,)
            The bias gain, then ``K_sub`` per Gaussian.
        """
        k = SUBNETS.index(sub)
        return np.concatenate([[self.gamma_bias], np.full(self.n_centres[k], self.K[k])])

    def with_options(self, **kw):
        """A copy with some fields changed.

        Parameters
        ----------
        **kw
            Fields of :class:`SMCGains` and their new values.

        Returns
        -------
        SMCGains
        """
        return replace(self, **kw)

    def pack(self, v_range_V, reference_weights=None, lyapunov_mass_s2=0.0, dt_s=None):
        """This axis' parameter block for the kernel (``axis`` of :func:`~piezodesign.kernels.layout.smc_layouts`).

        Parameters
        ----------
        v_range_V : (float, float)
            Amplifier range (V), for the freeze on saturation.
        reference_weights : sequence of 4 array_like, optional
            The ideal weights ``W*``, one row of ``L_k + 1`` per sub-network (:func:`weight_rows`):
            the centre of the weight set, the reference of the logged Lyapunov function (zero
            by default).
        lyapunov_mass_s2 : float
            ``m/k = 1/w^2`` for the Lyapunov function.
        dt_s : float, optional
            Control period (s), for the resonance filter's coefficients (required with a filter).

        Returns
        -------
        ndarray

        Raises
        ------
        ConfigError
            With a resonance filter and no ``dt_s``; when the leakage per period
            ``dt_s K sigma_mod_per_s`` is not below 1 (the kernel's scaled weights rely on it:
            :mod:`piezodesign.kernels.smc`).  A ``W*`` outside the box ``|W| <= w_max_um`` is
            clipped into it, as the weights themselves are.
        """
        if (self.resonance_filter is not None or self.coupling_filter is not None
                or self.velocity_input_filter is not None) and dt_s is None:
            raise ConfigError("SMCGains.pack needs dt_s for the resonance, coupling and velocity input filters")
        L = self.n_centres
        if reference_weights is None:
            reference_weights = [np.zeros(n + 1) for n in L]
        rows = weight_rows(reference_weights, L, "reference_weights")
        # W* into the box: the weights never leave it, and the kernel's decay toward W* (a convex
        # combination with W*) keeps them there; a W* outside would be clamped on every step anyway
        reference_weights = np.clip(np.concatenate(rows), -self.w_max_um, self.w_max_um)
        if dt_s is not None:
            for k, K in enumerate(self.K):
                if not dt_s * K * self.sigma_mod_per_s < 1.0:
                    raise ConfigError(f"the leakage per period dt_s K[{k}] sigma_mod_per_s ="
                                      f" {dt_s * K * self.sigma_mod_per_s!r} must be below 1")
        grids = [uniform_spacing(n.centres, n.width) for n in self.nets]
        a_m, a_c, a_k, c1, c2, travel = self.model
        return smc_layouts(L).axis.pack(
            lambda_per_s=self.lambda_per_s, eta1_s=self.eta1_s, eta2_um=self.eta2_um,
            boundary_layer_um_per_s=self.boundary_layer_um_per_s,
            use_rbf=float(self.use_rbf), use_model=float(self.use_model),
            velocity_filter_s=self.velocity_filter_s, sigma_mod_per_s=self.sigma_mod_per_s,
            w_max_um=min(self.w_max_um, 1e300), w_radius_um=min(self.w_radius_um, 1e300),
            freeze_on_saturation=float(self.freeze_on_saturation),
            v_min_V=v_range_V[0], v_max_V=v_range_V[1], a_m_s2=a_m, a_c_s=a_c, a_k=a_k, c1=c1, c2=c2,
            travel_um=travel, gamma_bias=self.gamma_bias, reference_inputs=float(self.reference_inputs),
            K=self.K, widths=[n.width for n in self.nets], spacings=[g[0] for g in grids], ratios=[g[1] for g in grids],
            centres=np.concatenate([n.centres for n in self.nets]),
            reference_weights=reference_weights, lyapunov_mass_s2=lyapunov_mass_s2,
            filter=filter_coefficients(self.resonance_filter, dt_s),
            coupling_filter=filter_coefficients(self.coupling_filter, dt_s),
            velocity_input_filter=filter_coefficients(self.velocity_input_filter, dt_s))


class SlidingModeController(Controller):
    """Sliding-mode controller for both axes.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        Identified hysteresis models for the inverse compensation.
    gains : tuple of two SMCGains
        Gains of axes x and y.
    dt_s : float
        Control period (s).
    v_range_V : (float, float)
        Amplifier range (used when adaptation freezes on saturation).
    name : str
        Label for reports.
    initial_weights : sequence of 2 sequences of 4 array_like, optional
        Network weights at start per axis x, y, each four rows of ``L_k + 1`` (m, c, k, co,
        bias first: :func:`weight_rows`); zero, as in the paper, by default.
    reference_weights : sequence of 2 sequences of 4 array_like, optional
        The ideal weights ``W*`` of Eq. (24) (e.g. the offline fit of ``G``): the centre of
        the weight set (leakage and the ball of :class:`SMCGains` act toward it) and the
        reference of the logged Lyapunov function (26) and weight distance; zero by default.
    lyapunov_mass_s2 : (float, float)
        ``m/k = 1/w^2`` per axis for the Lyapunov function.

    Raises
    ------
    ConfigError
        When the gains are not two :class:`SMCGains` with the same numbers of centres, or
        the initial or reference weights have the wrong lengths or are not finite.
    """

    kernel = staticmethod(smc_step)
    log_names = ("S_x", "S_y", "W_norm_x", "W_norm_y", "G_hat_x", "G_hat_y", "u_x", "u_y",
                 "V_x", "V_y", "W_dist_x", "W_dist_y")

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
        zero = tuple(tuple(np.zeros(n + 1) for n in L) for _ in range(2))

        def both(w, name):
            if w is None:
                return zero
            if len(w) != 2:
                raise ConfigError(f"{name} must hold two axes (x, y), got {len(w)}")
            return tuple(weight_rows(w[i], L, f"{name}[{'xy'[i]}]") for i in range(2))
        #: Per axis x, y: four rows (m, c, k, co) of ``L_k + 1`` weights, bias first.
        self.initial_weights = both(initial_weights, "initial_weights")
        #: The ideal weights ``W*``, as :attr:`initial_weights`.
        self.reference_weights = both(reference_weights, "reference_weights")
        self.lyapunov_mass_s2 = tuple(float(m) for m in lyapunov_mass_s2)

    def _own(self):
        L = self.gains[0].n_centres
        layout = smc_layouts(L)
        p = layout.params.pack(n_centres=np.asarray(L, float), **{
            f"axis_{a}": g.pack(self.v_range_V, self.reference_weights[i], self.lyapunov_mass_s2[i], self.dt_s)
            for i, (a, g) in enumerate(zip("xy", self.gains))})
        work = layout.state.slot("work")     # the step's scratch (kernels.layout.smc_work_blocks)
        s = layout.state.pack(work=np.zeros(work.stop - work.start), **{
            f"axis_{a}": self._axis_state(layout, L, [np.clip(w, -g.w_max_um, g.w_max_um) for w in self.initial_weights[i]])
            for i, (a, g) in enumerate(zip("xy", self.gains))})
        return p, s

    @staticmethod
    def _axis_state(layout, L, weights):
        """A fresh axis state holding ``weights`` (scaled form: :func:`~piezodesign.kernels.smc.smc_set_axis_weights`)."""
        zero = np.zeros(4)
        s = layout.axis_state.pack(last_position_um=0.0, velocity_um_per_s=0.0, started=0.0, adaptation_hold=0.0,
                                   resum_countdown=0.0, scales=zero, deviation_sq_sums_um2=zero,
                                   reference_deviation_sums_um2=zero, reference_sq_sums_um2=zero,
                                   scaled_weights=np.zeros(sum(L) + 4), filter=zero, coupling_filter=zero,
                                   velocity_input_filter=zero)
        smc_set_axis_weights(s, L, weights)
        return s

    def weights(self, state, axis):
        """The network weights of one axis from a state array.

        Parameters
        ----------
        state : ndarray
            A state array of this controller (as :meth:`setup` returns and the kernel updates).
        axis : {0, 1}
            The axis (x, y).

        Returns
        -------
        tuple of 4 ndarray
            A copy of the weights, one row of ``L_k + 1`` per sub-network m, c, k, co, bias
            first (the state holds them in a scaled form:
            :func:`~piezodesign.kernels.smc.smc_axis_weights`).
        """
        L = self.gains[0].n_centres
        own = smc_layouts(L)
        ctrl = controller_layouts([m.pack().size for m in self.models],
                                  [m.initial_state(0.0).size for m in self.models],
                                  (own.params.size, own.state.size))
        blk = own.state.unpack(ctrl.state.unpack(state)["own"])[f"axis_{'xy'[axis]}"]
        p_axis = self.gains[axis].pack(self.v_range_V, self.reference_weights[axis], self.lyapunov_mass_s2[axis],
                                       self.dt_s)
        return smc_axis_weights(p_axis, blk, L)

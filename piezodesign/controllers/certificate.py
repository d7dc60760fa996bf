"""A certificate for the sampled SMC+RBF law as it runs: conditions and guaranteed ultimate bounds.

The law in use (see :mod:`piezodesign.controllers.smc`) is sampled at ``dt``, its command
is held back ``delay`` periods, the velocity is a first-order filtered difference, the
resonance filter ``F`` (``gains.resonance_filter``, a biquad) acts on ``S``, the
switching term is ``eta2 sat(F S / phi)`` and the networks are fed by the reference.  While
``|F S| < phi`` that law is linear in ``S``: ``u = G_hat - eta F S`` with
``eta = eta1 + eta2 / phi``, and the adapted networks act on ``F S`` like an integrator of gain
``K_I = 4 gamma_bias + sqrt(pi) sum K`` (their weights move by ``-dt Gamma sigma F S``).
A sub-network with ``K = 0`` (the coupling one of the robust design) keeps its offline
fit: a fixed function of its input, subtracted from the residual below.
The error dynamics are then the linear sampled loop of
:func:`~piezodesign.controllers.smc_design.smc_loop` (``F`` in series) driven by the
*residual input* ``w(t)``: what the plant needs to follow the reference (``G`` along the
reference, divided by the compensated gain) less what the held sub-networks supply, minus
what the adapted networks have learnt, plus ``P`` (the hysteresis model's error, creep,
perturbation).  Because the networks integrate,
``e = R(z) (w_k - w_{k-1})`` with ``R = T / (1 - z^-1)``, ``T`` the map from the plant
input to the position, so, with ``||.||_1`` the sum of the absolute impulse response
(the exact worst-case peak gain of a stable sampled system):

    |e| <= ||R||_1 max|w_k - w_{k-1}| + ||T_n||_1 n_max
    |S| <= ||(V + lambda) R||_1 max|w_k - w_{k-1}| + ||(V + lambda) S_n||_1 n_max

``T_n`` is the map from the sensor noise to the position, ``S_n = 1 - T_n`` the one to the
measured error ``S`` is computed from, ``n_max`` five times the noise RMS; the layer is
judged on ``F S``, the same gains with ``F`` in front.  ``max|w_k - w_{k-1}|`` is ``dt``
times the rate of the input the reference needs less the held sub-networks' output (the
adapted networks are given no credit for what they learn) plus the estimated rate of
``P``, plus the noise through the held sub-networks fed by a measurement.  An unstable
loop has no bound: the bounds are None, with the reason, and the conditions fail.
This is the quasi-sliding band of the sampled law: ``|S|`` ultimately stays inside
``s_bound`` (of order ``dt`` times the residual's rate, through the loop), and the
position error inside ``error_bound`` (also ``<= s_bound / lambda`` through the
first-order surface).

Conditions (each a :class:`~piezodesign.controllers.stability.Check`):

* the sampled loop's poles inside the unit circle, and its gain and phase margins at
  least the design's specification (recomputed for whatever gains are certified);
* ``eta2 > |P| + delta_eps``: the paper's reaching condition, outside the layer ``S`` is driven back
  into it.  The bounds do not rest on it: the band lies inside the layer, where the networks'
  integral action (not ``eta2``) rejects ``P``, and a perturbation of ``|P| + delta_eps`` cannot take
  ``S`` out of any layer the sampled loop tolerates (docs/method.md, 7.4); it is kept as the paper
  states it;
* the band of ``F S`` below ``phi``: the law stays in its linear layer, so the linear analysis applies;
* the bias weights' projection bound leaves room for the input the reference needs;
* ``error_bound`` within the error specification (default 1 % of the travel).

:func:`layer_from_error_spec` chooses ``phi`` from an error specification where the
sampled loop allows it, and says why not where it does not.

:func:`loop_lyapunov` gives the same sampled loop's quadratic Lyapunov function
``V = x' P x`` (:class:`LoopLyapunov`): ``sqrt(V_{k+1}) <= r sqrt(V_k) + beta`` with ``beta``
from the residual's change per period and the noise, so ``V`` falls outside the ultimate level
set ``(beta / (1 - r))^2``, on which ``|e| <= sqrt(c (P^-1)_ee)`` (a looser bound than the l1 one).
:func:`~piezodesign.controllers.stability.lyapunov_check` judges it along a run, the state read
from the run's signals.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from piezodesign.checks import number
from piezodesign.controllers.stability import Check, combine_ok
from piezodesign.stage.plant import zoh_second_order

__all__ = ["NOISE_PEAK_SIGMAS", "NOISE_EXCEEDANCE_PROBABILITY", "noise_peak_sigmas", "LoopNorms", "loop_norms", "required_input_rate", "AxisCertificate",
           "certify_axis", "layer_from_error_spec", "finite_or_none", "json_parts", "json_check",
           "linear_transient", "residual_impulses", "LoopLyapunov",
           "loop_lyapunov", "loop_state_names"]

#: The sensor noise's peak, in RMS: 5 sigma (exceeded on a Gaussian sample with probability 6e-7).  The
#: worst-case (l1) parts read it: the Lyapunov level, the scenarios' band check.
NOISE_PEAK_SIGMAS = 5.0
#: The probability the certificate's noise part may be exceeded on some sample of the whole record
#: (:func:`noise_peak_sigmas`).
NOISE_EXCEEDANCE_PROBABILITY = 1e-3


def noise_peak_sigmas(n_samples, probability=NOISE_EXCEEDANCE_PROBABILITY):
    """The k of a Gaussian's k-sigma peak that no sample of a record exceeds but with ``probability``.

    Union bound over the samples: ``P(max_k |X_k| > k sigma) <= 2 n Q(k)``, so ``k = Q^-1(p / 2n)``
    (6.0 for the circle's 377 000 samples at 20 kHz with ``p = 1e-3``), whatever their correlation.

    Parameters
    ----------
    n_samples : int
        Samples of the record.
    probability : float, optional

    Returns
    -------
    float
    """
    from scipy.stats import norm
    n = max(int(n_samples), 1)
    probability = number("probability", probability, positive=True)
    return float(norm.isf(probability / (2.0 * n)))


@dataclass(frozen=True)
class LoopNorms:
    """Peak gains (l1 norms of the impulse responses) of the sampled loop of one axis.

    Parameters
    ----------
    e_per_dw : float
        ``||R||_1``: um of error per um of residual-input change per period.
    s_per_dw : float
        ``||(V + lambda) R||_1`` (um/s per um): the sliding variable ``S``.
    e_per_noise : float
        ``||T_n||_1``: um of error per um of sensor noise.
    s_per_noise : float
        ``||(V + lambda) S_n||_1`` (1/s): ``S`` is computed from the measurement, so the
        noise reaches it through the sensitivity ``S_n = 1 - T_n``.
    sf_per_dw, sf_per_noise : float
        The same two gains to the filtered ``F S`` the reaching terms act on (``F`` the
        resonance filter on ``S``; equal to the unfiltered ones without it).
    max_pole_radius : float
        Largest closed-loop pole radius (stable below 1).
    gain_margin_dB, phase_margin_deg : float
        Margins of the loop.
    eta_s, K_I_per_s : float
        The linear reaching gain ``eta1 + eta2 / phi`` and the networks' integral gain
        (the adapted sub-networks only: a held sub-network has ``K = 0``).
    bounded : bool
        False when the loop is unstable: the norms are then infinite, and no bound exists.
    e_per_w, s_per_w, sf_per_w : float
        ``||plant S_n||_1`` and the same through ``V + lambda`` (and ``F``): a bounded residual
        input ``w`` itself (not its change), the sensor noise through a held network.
    e_per_noise_l2, s_per_noise_l2, sf_per_noise_l2 : float
        The l2 norms of the noise's maps (``||T_n||_2``, ...): white noise of RMS ``sigma`` gives
        an output of RMS ``sigma ||.||_2``.
    e_per_w_l2, s_per_w_l2, sf_per_w_l2 : float
        The l2 norms of the ``w`` maps.
    """

    e_per_dw: float
    s_per_dw: float
    e_per_noise: float
    s_per_noise: float
    sf_per_dw: float
    sf_per_noise: float
    max_pole_radius: float
    gain_margin_dB: float
    phase_margin_deg: float
    eta_s: float
    K_I_per_s: float
    bounded: bool = True
    e_per_w: float = float("inf")
    s_per_w: float = float("inf")
    sf_per_w: float = float("inf")
    e_per_noise_l2: float = float("inf")
    s_per_noise_l2: float = float("inf")
    sf_per_noise_l2: float = float("inf")
    e_per_w_l2: float = float("inf")
    s_per_w_l2: float = float("inf")
    sf_per_w_l2: float = float("inf")


def _filter(sys, u):
    """Response of the discrete SISO transfer function ``sys`` to the input sequence ``u``.

    The same difference equation ``control.forced_response`` integrates, run by
    ``scipy.signal.lfilter`` (compiled) instead of a Python loop over the samples: the
    impulse responses of the certificate run to 400k samples.
    """
    import control
    from scipy.signal import lfilter
    num, den = control.tfdata(sys)
    b = np.atleast_1d(np.asarray(num[0][0], float))
    a = np.atleast_1d(np.asarray(den[0][0], float))
    if b.size > a.size:
        raise ValueError(f"improper transfer function: numerator degree {b.size - 1} > {a.size - 1}")
    b = np.concatenate([np.zeros(a.size - b.size), b])    # powers of z -> powers of z^-1
    return lfilter(b, a, np.asarray(u, float))


def _l1(sys, dt_s, n):
    """``sum |h_k|`` over the first ``n`` samples of the impulse response of ``sys`` (a transfer
    function run by :func:`_filter`, or a state-space system run by :func:`_ss_impulse`)."""
    import control
    if isinstance(sys, control.StateSpace):
        return float(np.sum(np.abs(_ss_impulse(sys, n))))
    u = np.zeros(n)
    u[0] = 1.0
    return float(np.sum(np.abs(_filter(sys, u))))


def _ss_impulse(sys, n, block=512):
    """Impulse response ``h_0 = D``, ``h_k = C A^(k-1) B`` of a discrete SISO state-space system, ``n`` samples.

    Computed on the state-space matrices, in blocks of ``block`` samples (``X_(k+m) = A^m X_k``):
    no polynomial is formed.  The certified loop's transfer-function polynomials are products of
    factors with roots near ``z = 1`` (a slow resonance at a fast rate, the networks' integrator):
    at 20 kHz with a 200 Hz stage their product put a pole of ``R`` at ``|z| = 1.0008`` (the loop's
    poles are inside, at most 0.9978) and left the integrator's zero uncancelled, and the
    transfer-function norms came out as 1e14 um per um and NaN.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (sys.A, sys.B, sys.C, sys.D))
    n = int(n)
    h = np.zeros(n)
    h[0] = D[0, 0] if D.size else 0.0
    if n == 1 or A.size == 0:
        return h
    m = min(n - 1, int(block))
    X = np.empty((A.shape[0], m))
    x = B[:, 0].copy()
    for j in range(m):
        X[:, j] = x
        x = A @ x
    Am = np.linalg.matrix_power(A, m)
    k = 1
    while k < n:
        take = min(m, n - k)
        h[k:k + take] = C[0] @ X[:, :take]
        X = Am @ X
        k += take
    return h


def _loop_pieces(gains, w_rad_s, zeta, dt_s, delay_samples, gain):
    """The certified loop's pieces as discrete state-space systems (python-control).

    Each piece is of low order (the ZOH plant, the delay, the velocity filter, the reaching gain
    with the networks' integrator, the resonance filter) and is realised on its own; the loop is
    their series and feedback interconnection in state space, never a product of polynomials.

    Returns
    -------
    dict
        ``plant`` (ZOH, no delay), ``Pd`` (with the delay), ``V`` (velocity filter), ``C`` (the
        reaching gain and the integrator, ``F`` in series), ``F`` (1 without a filter), ``sv``
        (``V + lambda``), ``L`` (the loop), ``Tn`` (``L / (1 + L)``), ``Sn`` (``1 / (1 + L)``),
        ``eta``, ``K_I``.
    """
    import control
    from piezodesign.controllers.smc_design import lumped_integral_gain
    phi = gains.boundary_layer_um_per_s
    eta = gains.eta1_s + (gains.eta2_um / phi if phi > 0 else 0.0)
    K_I = lumped_integral_gain(gains)
    d = int(delay_samples)

    def ss(num, den):
        return control.ss(control.tf(num, den, dt_s))
    plant = ss(*zoh_second_order(gain, w_rad_s, zeta, dt_s))
    Pd = plant if d == 0 else plant * ss([1.0], [1.0] + [0.0] * d)
    a = dt_s / (gains.velocity_filter_s + dt_s)
    V = ss([a / dt_s, -a / dt_s], [1.0, -(1.0 - a)])
    filt = gains.resonance_filter
    F = ss([1.0], [1.0]) if filt is None else ss(*filt.discrete(dt_s))
    C = ss([eta, -eta + K_I * dt_s], [1.0, -1.0]) * F
    sv = V + gains.lambda_per_s
    L = Pd * C * sv
    Tn = control.feedback(L, 1)
    Sn = 1 - Tn
    return {"plant": plant, "Pd": Pd, "V": V, "C": C, "F": F, "sv": sv, "L": L, "Tn": Tn, "Sn": Sn,
            "eta": float(eta), "K_I": float(K_I)}


def loop_norms(gains, *, w_rad_s, zeta, dt_s, delay_samples, gain=1.0):
    """The sampled loop of ``gains`` on the identified axis, and its peak gains.

    The loop is the law as it runs: the velocity filter, the computation delay, the
    resonance filter ``F`` on ``S`` (``gains.resonance_filter``; the reaching terms and the
    adaptation act on ``F S``) and the networks lumped into one integrator of gain ``K_I``
    from the adapted sub-networks (:func:`~piezodesign.controllers.smc_design.smc_loop`).

    Parameters
    ----------
    gains : SMCGains
        The gains certified (designed, overridden or loaded): ``eta``, ``K_I`` and the
        filter are taken from them.
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    gain : float, optional
        Compensated-plant static gain.

    Returns
    -------
    LoopNorms
        With infinite norms, infinite negative margins and ``bounded`` False when the
        loop is unstable.
    """
    import control
    from piezodesign.controllers.smc_design import smc_loop
    pieces = _loop_pieces(gains, w_rad_s, zeta, dt_s, delay_samples, gain)
    eta, K_I = pieces["eta"], pieces["K_I"]
    # the closed loop's poles from its state-space realisation (the polynomial of 1 + L has roots
    # clustered near z = 1 on a slow stage at a fast rate: its roots are not accurate there)
    rho = float(np.max(np.abs(np.linalg.eigvals(np.asarray(pieces["Tn"].A, float)))))
    if not rho < 1.0:
        inf = float("inf")
        return LoopNorms(inf, inf, inf, inf, inf, inf, rho, -inf, -inf, float(eta), float(K_I), False)
    L = smc_loop(w_rad_s, zeta, dt_s, delay_samples, gains.lambda_per_s, eta, K_I,
                 gains.velocity_filter_s, gain, gains.resonance_filter)
    with warnings.catch_warnings():
        # python-control says when it falls back from its 'poly' to its 'frd' method: the
        # fallback is the accurate one, and the note is noise on a user's terminal
        warnings.filterwarnings("ignore", message="stability_margins: Falling back", category=UserWarning)
        gm, pm, _, _, _, _ = control.stability_margins(L)
    gm_dB = float(20 * np.log10(gm)) if np.isfinite(gm) and gm > 0 else float("inf")
    n = int(min(400000, max(20000, 30.0 / max(1.0 - rho, 1e-9))))
    plant, Sn, sv, F = pieces["plant"], pieces["Sn"], pieces["sv"], pieces["F"]

    def l1_R(front):
        """``||front R||_1``, ``R = plant Sn / (1 - z^-1)``: the running sum of ``front plant Sn``'s
        impulse response (``plant Sn`` has a zero at ``z = 1``: the sum decays)."""
        return float(np.sum(np.abs(np.cumsum(_ss_impulse(front * plant * Sn, n)))))
    h = {"e_n": _ss_impulse(pieces["Tn"], n), "s_n": _ss_impulse(sv * Sn, n), "sf_n": _ss_impulse(F * sv * Sn, n),
         "e_w": _ss_impulse(plant * Sn, n), "s_w": _ss_impulse(sv * plant * Sn, n),
         "sf_w": _ss_impulse(F * sv * plant * Sn, n)}
    l1 = {k: float(np.sum(np.abs(v))) for k, v in h.items()}
    l2 = {k: float(np.sqrt(np.sum(v * v))) for k, v in h.items()}
    return LoopNorms(l1_R(1), l1_R(sv), l1["e_n"], l1["s_n"], l1_R(F * sv), l1["sf_n"], rho, gm_dB, float(pm),
                     float(eta), float(K_I), True, l1["e_w"], l1["s_w"], l1["sf_w"], l2["e_n"], l2["s_n"], l2["sf_n"],
                     l2["e_w"], l2["s_w"], l2["sf_w"])


def required_input_rate(x_d, xd_dot, xd_ddot, x_other, dt_s, *, w_rad_s, zeta, coupling_um, gain=1.0,
                        held_um=None):
    """Largest rate of the input the reference needs, less what held networks supply (um/s).

    ``G_d = (1/w^2) xdd_d + (2 zeta / w) xdot_d + x_d - C(x_j)`` (Eq. 14 per unit
    stiffness, on the sliding surface), ``u_req = G_d / gain - h``, ``h`` the output of
    the sub-networks held at their offline fit (a fixed part of the law).

    Parameters
    ----------
    x_d, xd_dot, xd_ddot : ndarray
        Reference position, velocity, acceleration of this axis (um, um/s, um/s^2),
        sampled every ``dt_s``.
    x_other : ndarray
        The other axis' position along the task (um).
    dt_s : float
        Their sample time (s).
    w_rad_s, zeta : float
        Identified natural frequency and damping ratio.
    coupling_um : callable
        The identified coupling ``C(x_j)`` (um).
    gain : float, optional
        Compensated-plant static gain.
    held_um : ndarray, optional
        ``h`` along the task (um); none by default.

    Returns
    -------
    float
        ``max |d u_req / dt|`` (um/s).
    """
    G = xd_ddot / w_rad_s ** 2 + 2 * zeta / w_rad_s * xd_dot + x_d - coupling_um(np.asarray(x_other))
    u = G / gain - (0.0 if held_um is None else np.asarray(held_um, float))
    return float(np.max(np.abs(np.diff(u))) / dt_s)


@dataclass(frozen=True)
class AxisCertificate:
    """The certificate of one axis on one task: conditions and guaranteed ultimate bounds.

    Parameters
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    task : str
        The task the residual's rate was taken from.
    conditions : tuple of Check
        The conditions, each with its margin.
    s_bound_um_per_s : float or None
        Ultimate bound on ``|S|`` (the quasi-sliding band), um/s; None when there is none
        (see ``bound_reason``).
    error_bound_um : float or None
        Ultimate bound on ``|e|`` (um): the smaller of the direct bound and ``s_bound / lambda``;
        None when there is none.
    rate_um_per_s : float
        Bound on the residual input's rate used (um/s): reference part plus ``P`` part.
    parts : dict
        What the bounds are made of (norms, rates, noise peak), JSON-ready.
    p_estimated_um, delta_eps_estimated_um : float
        The design's ``|P|`` and ``delta_eps`` (um).
    bound_reason : str or None
        Why there is no bound (the sampled loop unstable, a gain infinite), None when there is one.
    """

    axis: str
    task: str
    conditions: tuple
    s_bound_um_per_s: object
    error_bound_um: object
    rate_um_per_s: float
    parts: dict = field(default_factory=dict)
    p_estimated_um: float = 0.0
    delta_eps_estimated_um: float = 0.0
    bound_reason: object = None

    @property
    def ok(self):
        """Whether every condition holds (None when there is none)."""
        return combine_ok(c.ok for c in self.conditions)

    def failed(self):
        """The conditions that fail.

        Returns
        -------
        list of Check
        """
        return [c for c in self.conditions if not c.ok]

    def to_dict(self):
        """The certificate as a JSON-ready dict: a missing bound and any non-finite figure are null.

        Returns
        -------
        dict
        """
        return {"axis": self.axis, "task": self.task, "ok": self.ok,
                "conditions": [json_check(c) for c in self.conditions],
                "s_bound_um_per_s": self.s_bound_um_per_s, "error_bound_um": self.error_bound_um,
                "bound_reason": self.bound_reason,
                "rate_um_per_s": finite_or_none(self.rate_um_per_s), "parts": json_parts(self.parts),
                "p_estimated_um": self.p_estimated_um, "delta_eps_estimated_um": self.delta_eps_estimated_um}


def finite_or_none(x):
    """``x`` as a float, or None when it is infinite or undefined (JSON has no such numbers).

    Parameters
    ----------
    x : float or None

    Returns
    -------
    float or None
    """
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def json_parts(parts):
    """A certificate's parts with every non-finite number as None.

    Parameters
    ----------
    parts : dict
        Names to numbers (or other JSON values).

    Returns
    -------
    dict
    """
    return {k: (finite_or_none(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
            for k, v in parts.items()}


def json_check(check):
    """A condition as a JSON-ready dict, its non-finite value, limit or margin as None.

    A condition on a figure that does not exist (the margins of an unstable loop) still
    fails: its ``ok`` is kept.

    Parameters
    ----------
    check : Check

    Returns
    -------
    dict
    """
    return json_parts(check.to_dict())


def certify_axis(gains, norms, *, axis, task, dt_s, reference_rate_um_per_s, p_rate_um_per_s, noise_rms_um,
                 p_um, delta_eps_um, required_input_max_um, error_spec_um, gm_min_dB, pm_min_deg,
                 held_noise_slope=0.0, record_samples=1_000_000, input_lag_um=0.0):
    """State the conditions and the guaranteed ultimate bounds of one axis on one task.

    Parameters
    ----------
    gains : SMCGains
        The gains certified.
    norms : LoopNorms
        Their sampled loop (:func:`loop_norms`).
    axis, task : str
        Names for the conditions.
    dt_s : float
        Control period (s).
    reference_rate_um_per_s : float
        Largest rate of the input the reference needs (:func:`required_input_rate`).
    p_rate_um_per_s : float
        Estimated largest rate of ``P`` along the task (um/s).
    noise_rms_um : float
        Estimated sensor noise RMS (um).
    p_um, delta_eps_um : float
        Estimated ``|P|`` and ``delta_eps`` (um).
    required_input_max_um : float
        Largest input the reference needs plus ``|P|`` (um): the biases must be allowed to reach it.
    error_spec_um : float
        The error the design must guarantee (um).
    gm_min_dB, pm_min_deg : float
        The design's margin specification.
    held_noise_slope : float, optional
        Largest slope (um per um) of a held sub-network fed by a measurement: the other axis'
        sensor noise reaches the residual input through it, as ``slope n``.
    record_samples : int, optional
        Samples of the run the bounds are stated for (the noise part's peak, :func:`noise_peak_sigmas`).
    input_lag_um : float, optional
        Largest change of ``G`` along the task between the inputs the networks read (through
        their low-passes) and the reference's own (um): added to ``delta_eps_um``, which is
        the fit's residual at the inputs read.

    Returns
    -------
    AxisCertificate

    Notes
    -----
    The bounds are the worst case of the residual's rate (``||R||_1`` times its largest change per
    period) plus the sensor noise's part, stated for white Gaussian noise of the estimated RMS on
    each axis, independent between the axes: the noise of this axis through ``T_n`` and of the
    other through a held network's slope and ``plant S_n`` give a Gaussian output of RMS
    ``sigma sqrt(||T_n||_2^2 + slope^2 ||plant S_n||_2^2)``, whose peak over the record stays within
    ``k`` of it but with probability :data:`NOISE_EXCEEDANCE_PROBABILITY` (``k`` from
    ``record_samples``).  The worst-case noise part (``||T_n||_1 n_max + ||plant S_n||_1 slope n_max``,
    ``n_max`` = :data:`NOISE_PEAK_SIGMAS` RMS on every sample) is in ``parts`` beside it.
    """
    for name, x in (("reference_rate_um_per_s", reference_rate_um_per_s), ("p_rate_um_per_s", p_rate_um_per_s),
                    ("noise_rms_um", noise_rms_um), ("error_spec_um", error_spec_um),
                    ("held_noise_slope", held_noise_slope), ("input_lag_um", input_lag_um)):
        number(name, x, nonneg=True)
    delta_fit_um = delta_eps_um
    delta_eps_um = delta_fit_um + input_lag_um
    dt_rate = reference_rate_um_per_s + p_rate_um_per_s
    n_max = NOISE_PEAK_SIGMAS * noise_rms_um
    dt_s = number("dt_s", dt_s, positive=True)
    parts = {"reference_rate_um_per_s": reference_rate_um_per_s, "p_rate_um_per_s": p_rate_um_per_s,
             "noise_peak_um": n_max, "e_per_dw": norms.e_per_dw, "s_per_dw": norms.s_per_dw,
             "e_per_noise": norms.e_per_noise, "s_per_noise": norms.s_per_noise,
             "eta_s": norms.eta_s, "K_I_per_s": norms.K_I_per_s, "max_pole_radius": norms.max_pole_radius,
             "gain_margin_dB": norms.gain_margin_dB, "phase_margin_deg": norms.phase_margin_deg}
    parts.update({"sf_per_dw": norms.sf_per_dw, "sf_per_noise": norms.sf_per_noise,
                  "delta_eps_fit_um": delta_fit_um, "input_lag_um": input_lag_um})
    lam = gains.lambda_per_s
    phi = gains.boundary_layer_um_per_s
    # the residual input's largest change in one period (um): its rate, and the noise through held networks
    # (the Lyapunov level and the scenarios' band check read this worst case)
    dw = dt_rate * dt_s + 2.0 * held_noise_slope * n_max
    parts.update({"held_noise_slope": held_noise_slope, "dw_per_period_um": dw})
    # the bounds: the rate's worst case through R, and the noise as a Gaussian through the l2 norms.  The
    # noise through a held network is a bounded input (slope n), not a change per period: summed through
    # ||R||_1 as 2 slope n_max per period it was 0.19 of small_noisy's 0.32 um
    dw_rate = dt_rate * dt_s
    sigma = noise_rms_um
    k_sig = noise_peak_sigmas(record_samples)

    def noise_part(l2_n, l2_w):
        return k_sig * sigma * float(np.hypot(l2_n, held_noise_slope * l2_w if held_noise_slope else 0.0))
    s_bound = norms.s_per_dw * dw_rate + noise_part(norms.s_per_noise_l2, norms.s_per_w_l2)
    sf_bound = norms.sf_per_dw * dw_rate + noise_part(norms.sf_per_noise_l2, norms.sf_per_w_l2)   # the filtered S
    e_direct = norms.e_per_dw * dw_rate + noise_part(norms.e_per_noise_l2, norms.e_per_w_l2)
    e_surface = s_bound / lam if lam > 0 else float("inf")
    parts.update({"dw_rate_per_period_um": dw_rate, "noise_peak_sigmas": k_sig,
                  "record_samples": int(record_samples), "noise_exceedance_probability": NOISE_EXCEEDANCE_PROBABILITY,
                  "e_per_noise_l2": norms.e_per_noise_l2, "e_per_w": norms.e_per_w, "e_per_w_l2": norms.e_per_w_l2,
                  "error_rate_part_um": norms.e_per_dw * dw_rate,
                  "error_noise_part_um": noise_part(norms.e_per_noise_l2, norms.e_per_w_l2),
                  "error_noise_part_l1_um": norms.e_per_noise * n_max + (norms.e_per_w * held_noise_slope * n_max
                                                                         if held_noise_slope else 0.0),
                  "error_bound_direct_um": e_direct, "error_bound_surface_um": e_surface,
                  "sf_bound_um_per_s": sf_bound})
    e_bound = min(e_direct, e_surface)
    if not norms.bounded:
        reason = (f"no bound: the sampled loop is unstable (max |z| = {norms.max_pole_radius:.4g} >= 1 with"
                  f" eta = {norms.eta_s:.4g} s, K_I = {norms.K_I_per_s:.4g} 1/s)")
    elif not (np.isfinite(e_bound) and np.isfinite(s_bound) and np.isfinite(sf_bound)):
        reason = (f"no bound: a peak gain or rate is not finite (error {e_bound:.4g} um, |S| {s_bound:.4g} um/s,"
                  f" residual rate {dt_rate:.4g} um/s)")
    else:
        reason = None
    checks = [
        Check(f"{axis}: sampled loop poles, max |z|", norms.max_pole_radius, 1.0, norms.max_pole_radius < 1.0,
              f"eta = {norms.eta_s:.4g} s, K_I = {norms.K_I_per_s:.4g} 1/s, the gains certified", sense="<"),
        Check(f"{axis}: gain margin (dB)", norms.gain_margin_dB, gm_min_dB, norms.gain_margin_dB >= gm_min_dB,
              "the design's specification"),
        Check(f"{axis}: phase margin (deg)", norms.phase_margin_deg, pm_min_deg, norms.phase_margin_deg >= pm_min_deg,
              "the design's specification"),
        Check(f"{axis}: reaching: eta2 > |P| + delta_eps (um)", gains.eta2_um, p_um + delta_eps_um,
              gains.eta2_um > p_um + delta_eps_um,
              f"|P| = {p_um:.4g}, delta_eps = {delta_eps_um:.4g} (fit {delta_fit_um:.4g} + input lag"
              f" {input_lag_um:.4g}); the paper's reaching condition (Eq. 29): outside"
              " the layer the switching term overpowers P.  The bounds here do not rest on it: inside the layer"
              " (band < phi) the networks' integral action rejects P, whatever eta2"),
    ]
    if phi > 0:
        checks.append(Check(f"{axis}: band inside the layer: s_bound < phi (um/s)", sf_bound, phi, sf_bound < phi,
                            "on the filtered S the reaching terms act on: the law stays linear, so the bound"
                            " applies", sense="<"))
    else:
        checks.append(Check(f"{axis}: band inside the layer: s_bound < phi (um/s)", s_bound, 0.0, False,
                            "sgn(S): no layer, the linear bound does not apply", sense="<"))
    room = 4 * min(gains.w_max_um, 1e300)
    checks.append(Check(f"{axis}: projection leaves room: needed input < 4 w_max (um)", required_input_max_um,
                        room, required_input_max_um < room, "the four biases carry the input", sense="<"))
    checks.append(Check(f"{axis}: error bound within the specification (um)", e_bound, error_spec_um,
                        reason is None and e_bound <= error_spec_um, reason or f"task {task}", sense="<"))
    if reason is not None:
        return AxisCertificate(axis, task, tuple(checks), None, None, float(dt_rate), parts, float(p_um),
                               float(delta_eps_um), reason)
    return AxisCertificate(axis, task, tuple(checks), float(s_bound), float(e_bound), float(dt_rate), parts,
                           float(p_um), float(delta_eps_um))


def layer_from_error_spec(error_spec_um, *, lambda_per_s, eta_s, eta2_min_um, eta1_s):
    """The boundary layer an error specification asks for, if the sampled loop allows it.

    On the sliding surface ``|e| = |S| / lambda``, so the switching term engages at the
    specified error when ``phi = lambda error_spec_um``.  Inside the layer it adds
    ``eta2 / phi`` to the linear reaching gain; the loop tolerates a reaching gain of at
    most ``eta_s`` (the design's), and the reaching condition needs
    ``eta2 >= eta2_min_um``.  So the layer is allowed when
    ``eta1 + eta2_min / phi <= eta_s``.

    Parameters
    ----------
    error_spec_um : float
        The position error specified (um).
    lambda_per_s : float
        Sliding-surface slope (1/s).
    eta_s : float
        The largest linear reaching gain the sampled loop was designed for (s).
    eta2_min_um : float
        The least switching gain the reaching condition allows (um).
    eta1_s : float
        Linear reaching gain (s).

    Returns
    -------
    phi_um_per_s : float or None
        The layer, or None when the loop does not allow it.
    eta2_um : float or None
        The switching gain that keeps ``eta1 + eta2 / phi = eta_s``.
    reason : str
        Why, with the numbers.
    """
    error_spec_um = number("error_spec_um", error_spec_um, positive=True)
    phi = lambda_per_s * error_spec_um
    room = eta_s - eta1_s
    need = eta2_min_um / phi
    if room > 0 and need <= room:
        return phi, room * phi, (f"phi = lambda e_spec = {phi:.4g} um/s: eta2 / phi = {need:.4g} s fits in the"
                                 f" {room:.4g} s the sampled loop leaves")
    smallest = eta2_min_um / room / lambda_per_s if room > 0 else float("inf")
    return None, None, (f"not allowed: phi = lambda e_spec = {phi:.4g} um/s needs eta2 / phi >= {need:.4g} s"
                        f" (eta2 >= |P| + delta_eps = {eta2_min_um:.4g} um), but the sampled loop leaves only"
                        f" {room:.4g} s of reaching gain; the smallest error specification it allows is"
                        f" {smallest:.4g} um")


def _step(sys, n):
    """Step response of a discrete SISO state-space system, ``n`` samples (the running sum of its impulse response)."""
    return np.cumsum(_ss_impulse(sys, n))


def linear_transient(gains, *, w_rad_s, zeta, dt_s, delay_samples, gain=1.0, n, offset_um=0.0,
                     disturbance_um=0.0):
    """What the certified sampled loop predicts after a reference offset or a disturbance step.

    The loop of :func:`loop_norms` (the law linear inside its layer, the networks one
    integrator, the delay, the velocity and resonance filters), in error coordinates:

    * ``offset_um`` ``d``: the reference stands ``d`` from where the stage rests at sample 0
      and holds there; the networks, fed by the reference, step the feedforward by ``d``
      (their offline fit to ``G``), and ``S = (V + lambda) y - lambda r``, so
      ``y = z^-d P (1 + C lambda) / (1 + L) d`` (the command delayed);
    * ``disturbance_um`` ``D``: a step of ``D`` at the plant input at sample 0,
      ``e = P / (1 + L) D``.

    Parameters
    ----------
    gains : SMCGains
        The gains certified.
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    gain : float, optional
        Compensated-plant static gain.
    n : int
        Samples predicted.
    offset_um, disturbance_um : float, optional
        The reference offset and the disturbance step (um); their responses add.

    Returns
    -------
    e_um : ndarray, shape (n,)
        The position error predicted (um).
    s_um_per_s : ndarray, shape (n,)
        The sliding variable predicted (um/s).
    y_rate_um_per_s : ndarray, shape (n,)
        The position's rate predicted (um/s), for the hysteresis model error's rate.
    """
    p = _loop_pieces(gains, w_rad_s, zeta, dt_s, delay_samples, gain)
    lam = gains.lambda_per_s
    d, D = float(offset_um), float(disturbance_um)
    y_of = p["Pd"] * (1 + p["C"] * lam) * p["Sn"]      # the feedforward and the command go through the delay
    y_dis = p["plant"] * p["Sn"]                       # the disturbance enters at the plant's input
    n = int(n)
    y = _step(y_of, n) * d + _step(y_dis, n) * D
    s = _step(p["sv"] * y_of, n) * d - lam * d + _step(p["sv"] * y_dis, n) * D
    return y - d, s, np.gradient(y, dt_s)


def residual_impulses(gains, *, w_rad_s, zeta, dt_s, delay_samples, gain=1.0, n):
    """Impulse responses of the certified loop from a change of the residual input in one period.

    ``e = R (w_k - w_{k-1})``, ``S = (V + lambda) R (w_k - w_{k-1})`` (see the module
    docstring): their absolute sums are the certificate's ``e_per_dw`` and ``s_per_dw``,
    and their running convolutions with a time-varying bound on ``|w_k - w_{k-1}|`` bound
    what a residual whose rate changes along a run does.

    Parameters
    ----------
    gains : SMCGains
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    gain : float, optional
        Compensated-plant static gain.
    n : int
        Samples.

    Returns
    -------
    h_e : ndarray, shape (n,)
        um of error per um of residual change.
    h_s : ndarray, shape (n,)
        um/s of ``S`` per um of residual change.
    """
    p = _loop_pieces(gains, w_rad_s, zeta, dt_s, delay_samples, gain)
    ps = p["plant"] * p["Sn"]              # R = plant Sn / (1 - z^-1): the running sum of plant Sn's response
    return _step(ps, n), _step(p["sv"] * ps, n)


@dataclass(frozen=True)
class LoopLyapunov:
    """A quadratic Lyapunov function ``V(x) = x' P x`` of the certified sampled loop of one axis.

    The state ``x`` (:attr:`state_names`) is the loop as it runs, each part scaled to um (a
    velocity divided by ``w``, a sliding variable by ``lambda``): the plant's error and error
    rate, the commands held back by the delay, the velocity filter's state, the resonance
    filter's two states, and the networks' output less what the plant needs (their integral
    action, gain ``K_I``).  The commands and the networks' output are counted from ``W``, the
    input the plant needs (the reference's and ``P``), so a constant ``W`` is the origin and
    only its change ``dW`` per period drives the loop, with the sensor noise ``n``::

        x_{k+1} = A x_k + b_w dW_k + b_n n_k

    ``P`` is modal (:func:`loop_lyapunov`), so ``||A||_P = r`` is the spectral radius and::

        sqrt(V_{k+1}) <= r sqrt(V_k) + beta,   beta = ||b_w||_P max|dW| + ||b_n||_P n_max

    (squared, by Young's inequality: ``V_{k+1} <= rho V_k + gamma max|dW|^2`` with any
    ``rho`` in ``(r^2, 1)``): outside the level set ``V > c = (beta / (1 - r))^2`` V
    decreases, over ``N`` periods too (``sqrt(V_{k+N}) <= r^N sqrt(V_k) + beta (1 - r^N) /
    (1 - r)``), and the loop ends inside it, where ``|e| <= sqrt(c (P^-1)_ee)``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        The closed loop, scaled state.
    P : ndarray, shape (n, n)
        The Lyapunov matrix.
    scale : ndarray, shape (n,)
        Physical units per scaled unit of each state.
    state_names : tuple of str
        What each state is.
    r : float
        ``||A||_P``, the contraction per period.
    bw_P, bn_P : float
        ``||b_w||_P`` and ``||b_n||_P`` (per um).
    spectral_radius : float
        The loop's largest pole radius.
    delay_samples : int
        The delay the loop holds the commands back by.
    """

    A: np.ndarray
    P: np.ndarray
    scale: np.ndarray
    state_names: tuple
    r: float
    bw_P: float
    bn_P: float
    spectral_radius: float
    delay_samples: int

    def beta(self, dw_um, noise_peak_um):
        """``beta = ||b_w||_P dw + ||b_n||_P n``: the most the inputs move ``sqrt(V)`` in one period.

        Parameters
        ----------
        dw_um : float or ndarray
            Bound on the plant's needed input's change per period (um).
        noise_peak_um : float
            The sensor noise's peak (um).

        Returns
        -------
        float or ndarray
        """
        return self.bw_P * np.asarray(dw_um, float) + self.bn_P * float(noise_peak_um)

    def level(self, dw_um, noise_peak_um):
        """The ultimate level set ``c = (beta / (1 - r))^2``: outside it V decreases.

        Parameters
        ----------
        dw_um : float
            Bound on the needed input's change per period (um).
        noise_peak_um : float
            The sensor noise's peak (um).

        Returns
        -------
        float
        """
        return float((self.beta(dw_um, noise_peak_um) / (1.0 - self.r)) ** 2)

    def error_bound_um(self, level):
        """The largest ``|e|`` on the level set ``V <= level`` (um).

        Parameters
        ----------
        level : float

        Returns
        -------
        float
        """
        return float(np.sqrt(level * np.linalg.inv(self.P)[0, 0]))

    def values(self, x_phys):
        """``V`` of states in physical units (rows).

        Parameters
        ----------
        x_phys : ndarray, shape (N, n)

        Returns
        -------
        ndarray, shape (N,)
        """
        xs = np.asarray(x_phys, float) / self.scale
        return np.einsum("ki,ij,kj->k", xs, self.P, xs)


def _plant_zoh(w_rad_s, zeta, dt_s, gain):
    """Exact ZOH of ``e'' = -w^2 e - 2 zeta w e' + gain w^2 u`` in the state ``(e, e' / w)``."""
    from scipy.linalg import expm
    w = w_rad_s
    M = np.zeros((3, 3))
    M[:2, :2] = [[0.0, w], [-w, -2 * zeta * w]]       # (e, e'/w)
    M[1, 2] = gain * w
    E = expm(M * dt_s)
    return E[:2, :2], E[:2, 2]


def loop_state_names(delay_samples, filtered):
    """Names of the states of :func:`loop_lyapunov`, in order.

    Parameters
    ----------
    delay_samples : int
        Commands held back.
    filtered : bool
        Whether a resonance filter acts on ``S``.

    Returns
    -------
    tuple of str
    """
    names = ["e_um", "e_dot_um_per_s"] + [f"u_minus_W_k-{j}_um" for j in range(1, int(delay_samples) + 1)]
    names += ["velocity_filter_um_per_s"]
    if filtered:
        names += ["F_state_1_um_per_s", "F_state_2_um_per_s"]
    return tuple(names + ["G_hat_minus_W_um"])


def loop_lyapunov(gains, *, w_rad_s, zeta, dt_s, delay_samples, gain=1.0):
    """The Lyapunov function of the certified sampled loop (:class:`LoopLyapunov`), or None when unstable.

    The loop is the one :func:`loop_norms` certifies (the law linear inside its layer, the
    networks one integrator of gain ``K_I``, the delay, the velocity filter, the resonance
    filter on ``S``), written state by state in the order the kernel runs a period, in a
    minimal realisation: the velocity filter's state ``(1 - a) v_{k-1} - (a / dt) e_{k-1}``,
    the resonance filter's two transposed-direct-form states.  ``P`` is modal: with
    ``A = T diag(z_i) T^-1`` (unit eigenvectors, scaled state), ``V = sum |(T^-1 x)_i|^2``,
    so ``||A||_P`` is the spectral radius and a mode that rings at another frequency than the
    model's (a stage whose resonance differs) turns in its own plane without moving ``V``.

    Parameters
    ----------
    gains : SMCGains
        The gains certified.
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    gain : float, optional
        Compensated-plant static gain.

    Returns
    -------
    LoopLyapunov or None
        None when the loop has a pole on or outside the unit circle (or is not
        diagonalisable): it has no such Lyapunov function.
    """
    from piezodesign.controllers.smc_design import lumped_integral_gain
    d = int(delay_samples)
    lam = gains.lambda_per_s
    phi = gains.boundary_layer_um_per_s
    eta = gains.eta1_s + (gains.eta2_um / phi if phi > 0 else 0.0)
    K_I = lumped_integral_gain(gains)
    filt = gains.resonance_filter
    fb = None if filt is None else filt.coefficients(dt_s)
    a = dt_s / (gains.velocity_filter_s + dt_s)
    Ad, Bd = _plant_zoh(w_rad_s, zeta, dt_s, gain)
    names = loop_state_names(d, filt is not None)
    n = len(names)
    w = w_rad_s
    scale = np.ones(n)
    scale[1] = w
    scale[2 + d] = w                                    # the velocity filter's state
    if filt is not None:
        scale[3 + d:5 + d] = lam

    def step(x, noise):
        """One period of the loop, physical units: x -> x_next (W constant)."""
        e, ed = x[0], x[1]
        q = x[2:2 + d]
        em = e + noise
        vf = x[2 + d] + a / dt_s * em
        S = vf + lam * em
        nx = np.zeros(n)
        if fb is not None:
            b0, b1, b2, a1, a2 = fb
            s1, s2 = x[3 + d:5 + d]
            Sf = b0 * S + s1
            nx[3 + d:5 + d] = [b1 * S - a1 * Sf + s2, b2 * S - a2 * Sf]
        else:
            Sf = S
        iota = x[-1]
        du = iota - eta * Sf                             # u_k - W
        applied = q[d - 1] if d else du
        nx[0:2] = (Ad @ np.array([e, ed / w]) + Bd * applied) * np.array([1.0, w])
        if d:
            nx[2] = du
            nx[3:2 + d] = q[:d - 1]
        nx[2 + d] = (1 - a) * vf - a / dt_s * em
        nx[-1] = iota - dt_s * K_I * Sf
        return nx
    A_phys = np.column_stack([step(np.eye(n)[i], 0.0) for i in range(n)])
    bn = step(np.zeros(n), 1.0)
    bw = np.zeros(n)
    bw[2:2 + d] = -1.0                                   # the commands and the networks are counted from W
    bw[-1] = -1.0
    A = A_phys * scale[None, :] / scale[:, None]
    z, T = np.linalg.eig(A)
    rho = float(np.max(np.abs(z)))
    if not rho < 1.0 or np.linalg.cond(T) > 1e12:
        return None
    T = T / np.linalg.norm(T, axis=0)
    Ti = np.linalg.inv(T)
    P = (Ti.conj().T @ Ti).real
    P = 0.5 * (P + P.T)
    Lc = np.linalg.cholesky(P)
    r = float(np.linalg.norm(Lc.T @ A @ np.linalg.inv(Lc.T), 2))      # ||A||_P

    def normP(v):
        v = v / scale
        return float(np.sqrt(v @ P @ v))
    return LoopLyapunov(A, P, scale, names, r, normP(bw), normP(bn), rho, d)

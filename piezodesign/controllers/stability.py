"""The stability bound ``eta2 > |P| + delta_eps`` (Eq. 29) and its companions, checked with numbers.

* ``|P|`` (:func:`estimate_perturbation`): the identified hysteresis model's worst error on
  held-out data (um), plus the perturbation amplitude of the hold record, plus the creep a
  step leaves uncompensated over the longest run (:func:`creep_decades`) (um).
* ``delta_eps`` (:func:`estimate_delta_eps`): the worst residual of the four
  sub-networks fitted offline to the identified ``G`` over the operating set.
* :func:`check_design`: the bound, ``lambda > 0``, ``eta1 > 0``, ``Gamma`` symmetric
  positive definite, the centres covering the operating set, and the sampling
  condition (the linearised discrete loop's poles inside the unit circle), each with
  its margin.
* :func:`lyapunov_check`: the Lyapunov function ``V = x' P x`` of the certified sampled loop
  (:func:`~piezodesign.controllers.certificate.loop_lyapunov`) along a simulated run, ``x_k``
  read from the run's own signals (:func:`loop_state_from_run`): outside its ultimate level
  set ``V`` must fall.  With no sample outside the set the check is "not judged" (``ok`` is
  None), never a pass.  (The paper's Eq. (26), which the kernel still logs as ``V_x``/``V_y``,
  is not a Lyapunov function of the sampled, delayed, filtered, reference-fed law, and is not
  judged.)
* :func:`combine_ok`: how True / False / None verdicts add up (False wins, then None).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError, StabilityConditionError
from piezodesign.controllers.rbf import SUBNETS, fit_offline

__all__ = ["PerturbationBound", "estimate_perturbation", "CREEP_FROM_S", "creep_decades", "NetworkFit", "estimate_delta_eps",
           "identified_G", "Check", "BoundReport", "check_design", "LyapunovCheck", "lyapunov_check",
           "loop_state_from_run", "LYAPUNOV_HORIZON_S", "PaperLyapunovCheck", "paper_lyapunov_check",
           "combine_ok"]


def combine_ok(verdicts):
    """Add up verdicts: False if any fails, else None if any was not judged (or there
    are none), else True.

    Parameters
    ----------
    verdicts : iterable of bool or None
        True (holds), False (fails), None (not judged).

    Returns
    -------
    bool or None
    """
    verdicts = list(verdicts)
    if any(v is False for v in verdicts):
        return False
    if not verdicts or any(v is None for v in verdicts):
        return None
    return True


@dataclass(frozen=True)
class PerturbationBound:
    """``|P|`` and what it was made of (um).

    Parameters
    ----------
    hysteresis_um : float
        Worst held-out error of the identified hysteresis model (um).
    disturbance_um : float
        Amplitude of the external perturbation (um).
    creep_um : float
        Creep a step leaves uncompensated (um).
    """

    hysteresis_um: float
    disturbance_um: float
    creep_um: float

    @property
    def total_um(self):
        """``|P|``, the sum of the three parts (um)."""
        return self.hysteresis_um + self.disturbance_um + self.creep_um

    def to_dict(self):
        """The parts and the total as a JSON-ready dict.

        Returns
        -------
        dict
            ``hysteresis_um``, ``disturbance_um``, ``creep_um``, ``total_um``.
        """
        return {"hysteresis_um": self.hysteresis_um, "disturbance_um": self.disturbance_um,
                "creep_um": self.creep_um, "total_um": self.total_um}


#: The hold record's first judged sample (s): its creep-per-decade trend is fitted from there on.
CREEP_FROM_S = 0.05


def creep_decades(run_s, from_s=CREEP_FROM_S):
    """Decades of time a run of ``run_s`` spans after ``from_s``: how many decades of creep ``|P|`` allows.

    The hold record measures the creep per decade of time (a ``log t`` trend from ``from_s``); a
    run that moves the output and lasts ``run_s`` leaves up to that creep per decade, over the
    output's motion, for every decade from ``from_s`` to ``run_s`` uncompensated (the hysteresis
    model was fitted at the identification's pace, and a task starts settled at its first point).
    One decade at least.

    Parameters
    ----------
    run_s : float
        Length of the longest run the estimate must cover (s).
    from_s : float, optional
        Where the hold record's creep trend starts (s).

    Returns
    -------
    float
        ``max(1, log10(run_s / from_s))``.

    Raises
    ------
    ConfigError
        If a value is not a positive finite number, naming it.
    """
    run_s = number("run_s", run_s, positive=True)
    from_s = number("from_s", from_s, positive=True)
    return float(max(1.0, np.log10(run_s / from_s)))


def estimate_perturbation(holdout_max_pct, output_range_um, disturbance_um=0.0, creep_um=0.0):
    """``|P|`` from the identification's held-out max error (% of its output range).

    Parameters
    ----------
    holdout_max_pct : float
        Largest held-out error of the identified hysteresis model, % of its output range.
    output_range_um : float
        That output range (um).
    disturbance_um : float, optional
        Amplitude of the external perturbation (um).
    creep_um : float, optional
        Creep a step leaves uncompensated (um).

    Returns
    -------
    PerturbationBound
        The three parts, ``holdout_max_pct / 100 * output_range_um`` the first.

    Raises
    ------
    ConfigError
        If a value is negative or not a finite number, naming it.
    """
    for name, x in (("holdout_max_pct", holdout_max_pct), ("output_range_um", output_range_um),
                    ("disturbance_um", disturbance_um), ("creep_um", creep_um)):
        number(name, x, nonneg=True)
    return PerturbationBound(holdout_max_pct / 100.0 * output_range_um, float(disturbance_um),
                             float(creep_um))


def identified_G(w_rad_s, zeta, coupling_um):
    """``G(z) = z_m / w^2 + (2 zeta / w) z_c + z_k - C(z_co)`` of the identified axis.

    Eq. (14) per unit stiffness: the force-unit ``G`` of the paper divided by ``k``, so
    ``m -> 1 / w^2`` and ``c -> 2 zeta / w`` (um-equivalent).

    Parameters
    ----------
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    coupling_um : callable
        ``C(x_other_um)``, the identified coupling (um).

    Returns
    -------
    callable
        ``G(z_m, z_c, z_k, z_co)`` (um), vectorised over arrays.
    """
    def G(zm, zc, zk, zco):
        return zm / w_rad_s ** 2 + 2 * zeta / w_rad_s * zc + zk - coupling_um(zco)
    return G


@dataclass(frozen=True)
class NetworkFit:
    """Offline fit of the networks to ``G``: the weights ``W*`` and ``delta_eps``.

    Parameters
    ----------
    weights : tuple of 4 ndarray
        ``W*`` of the m, c, k and coupling sub-networks, one row of ``L_k + 1`` each (bias
        first; the counts can differ: :func:`~piezodesign.controllers.smc.weight_rows`).
    delta_eps_um : float
        Largest residual ``|G - W*^T sigma|`` over the points (um).
    rms_um : float
        RMS residual (um).
    n_samples : int
        Points per sub-network the fit used.
    """

    weights: tuple             # four rows (L_k + 1,)
    delta_eps_um: float
    rms_um: float
    n_samples: int


def estimate_delta_eps(nets, G, n_samples=20000, seed=0):
    """Fit the sub-networks offline to ``G`` on points drawn over their intervals.

    Parameters
    ----------
    nets : tuple of four SubNetwork
        The m, c, k and coupling sub-networks.
    G : callable
        ``G(z_m, z_c, z_k, z_co)`` (um), e.g. from :func:`identified_G`.
    n_samples : int, optional
        Uniform random points per sub-network (200 points along each interval, ends
        included, are added).
    seed : int, optional
        Seed of the points.

    Returns
    -------
    NetworkFit
        The ideal weights and ``delta_eps = max |G - W*^T sigma|`` over the points.
    """
    rng = np.random.default_rng(seed)
    zs = [rng.uniform(*n.interval, n_samples) for n in nets]
    # the interval ends too, where the fit is worst
    zs = [np.concatenate([z, np.linspace(*n.interval, 200)]) for z, n in zip(zs, nets)]
    target = G(*zs)
    W, res = fit_offline(nets, zs, target)
    return NetworkFit(tuple(W), float(np.max(np.abs(res))), float(np.sqrt(np.mean(res ** 2))),
                      int(target.size))


@dataclass(frozen=True)
class Check:
    """One condition: its value, the limit it must exceed (``sense=">"``) or stay below
    (``sense="<"``), and the margin by which it does (negative when it fails).

    Parameters
    ----------
    name : str
        The condition, with the axis and the unit.
    value, limit : float
        The quantity and the limit it is judged against.
    ok : bool
        Whether the condition holds.
    detail : str, optional
        What the value was made of.
    sense : {">", "<"}, optional
        ``value > limit`` or ``value < limit`` is required.
    """

    name: str
    value: float
    limit: float
    ok: bool
    detail: str = ""
    sense: str = ">"

    @property
    def margin(self):
        """By how much the condition holds (negative when it fails)."""
        return self.value - self.limit if self.sense == ">" else self.limit - self.value

    def to_dict(self):
        """The condition as a JSON-ready dict (with its margin).

        Returns
        -------
        dict
        """
        return {"name": self.name, "value": self.value, "sense": self.sense, "limit": self.limit,
                "margin": self.margin, "ok": self.ok, "detail": self.detail}


@dataclass(frozen=True)
class BoundReport:
    """Every condition of a design, per axis.

    Parameters
    ----------
    checks : tuple of Check
        The conditions, in the order checked.
    perturbation : PerturbationBound
        ``|P|`` and its parts.
    delta_eps_um : float
        The networks' approximation bound (um).
    inputs : dict, optional
        The identified axis and timing the checks used.
    """

    checks: tuple
    perturbation: PerturbationBound
    delta_eps_um: float
    inputs: dict = field(default_factory=dict)

    @property
    def ok(self):
        """Whether every condition holds: None ("not judged") when there is no condition."""
        if not self.checks:
            return None
        return all(c.ok for c in self.checks)

    def failed(self):
        """The conditions that fail.

        Returns
        -------
        list of Check
        """
        return [c for c in self.checks if not c.ok]

    def table(self):
        """A plain-text table: condition, value, sense, limit, margin, ok.

        Returns
        -------
        str
        """
        rows = [f"{'condition':44s} {'value':>12s}   {'limit':>12s} {'margin':>12s}  ok"]
        for c in self.checks:
            rows.append(f"{c.name:44s} {c.value:12.5g} {c.sense} {c.limit:12.5g} {c.margin:12.5g}  "
                        f"{'yes' if c.ok else 'NO'}")
        return "\n".join(rows)

    def to_dict(self):
        """The report as a JSON-ready dict.

        Returns
        -------
        dict
            ``ok``, ``checks``, ``perturbation``, ``delta_eps_um``, ``inputs``.
        """
        return {"ok": self.ok, "checks": [c.to_dict() for c in self.checks],
                "perturbation": self.perturbation.to_dict(), "delta_eps_um": self.delta_eps_um,
                "inputs": self.inputs}


def check_design(gains, perturbation, delta_eps_um, visited, *, w_rad_s, zeta, dt_s,
                 delay_samples, axis="x", strict=False, gain=1.0):
    """Check one axis' SMC+RBF design.

    Parameters
    ----------
    gains : SMCGains
        The design's gains.
    perturbation : PerturbationBound
        ``|P|`` and its parts.
    delta_eps_um : float
        The networks' approximation bound (um).
    visited : sequence of four arrays
        The network inputs the references visit (m, c, k, co), for the coverage check.
    w_rad_s, zeta : float
        The identified axis' natural frequency (rad/s) and damping ratio.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    axis : str, optional
        Axis name put in front of each condition's name.
    strict : bool
        Raise :class:`StabilityConditionError` (carrying the report) when a check fails.
    gain : float, optional
        The largest compensated-plant static gain, for the sampling condition.

    Returns
    -------
    BoundReport
        Each condition with its value, limit and margin.

    Raises
    ------
    StabilityConditionError
        With ``strict``, when a condition fails.
    """
    from piezodesign.controllers.smc_design import lumped_integral_gain, smc_loop
    import control

    checks = []
    bound = perturbation.total_um + delta_eps_um
    checks.append(Check(f"{axis}: eta2 > |P| + delta_eps (um)", gains.eta2_um, bound,
                        gains.eta2_um > bound,
                        f"|P| = {perturbation.total_um:.4g}, delta_eps = {delta_eps_um:.4g}"))
    checks.append(Check(f"{axis}: lambda > 0 (1/s)", gains.lambda_per_s, 0.0, gains.lambda_per_s > 0))
    checks.append(Check(f"{axis}: eta1 > 0 (s)", gains.eta1_s, 0.0, gains.eta1_s > 0))
    # a sub-network whose Gaussians are not adapted (K = 0: held at their initial W*) has no
    # adaptation term in V: Gamma is judged on the adapted weights
    held = [s for s, k in zip(SUBNETS, gains.K) if k == 0]
    diag = np.concatenate([gains.gamma(s) if s not in held else gains.gamma(s)[:1] for s in SUBNETS])
    checks.append(Check(f"{axis}: Gamma symmetric positive definite (min eig)", float(diag.min()), 0.0,
                        bool(diag.min() > 0), "Gamma is diagonal by construction (Eq. 31)"
                        + (f"; the Gaussians of {', '.join(held)} are held (K = 0), only their bias adapts"
                           if held else "")))
    for sub, net, z in zip(SUBNETS, gains.nets, visited):
        gap = net.coverage_gap(z)
        checks.append(Check(f"{axis}: centres cover z_{sub} (gap, widths)", gap, 1.0, gap <= 1.0,
                            f"interval {net.interval[0]:.4g}..{net.interval[1]:.4g},"
                            f" visited {np.min(z):.4g}..{np.max(z):.4g}", sense="<"))
    eta = gains.eta1_s + (gains.eta2_um / gains.boundary_layer_um_per_s
                          if gains.boundary_layer_um_per_s > 0 else 0.0)
    K_I = lumped_integral_gain(gains)
    if gains.boundary_layer_um_per_s > 0:
        L = smc_loop(w_rad_s, zeta, dt_s, delay_samples, gains.lambda_per_s, eta, K_I,
                     gains.velocity_filter_s, gain, gains.resonance_filter)
        rho = float(np.max(np.abs(control.feedback(L, 1).poles())))
        checks.append(Check(f"{axis}: sampling: loop poles, max |z|", rho, 1.0, rho < 1.0,
                            f"eta = {eta:.4g} s, K_I = {K_I:.4g} 1/s", sense="<"))
    else:
        # sgn(S): one period moves S by w^2 eta2 dt; that chatter band must stay below
        # what the sliding surface turns into an error of at most |P| + delta_eps
        band = gain * w_rad_s ** 2 * gains.eta2_um * dt_s * (1 + delay_samples)
        limit = gains.lambda_per_s * max(bound, 1e-12)
        checks.append(Check(f"{axis}: sampling: sgn chatter band (um/s)", band, limit, band < limit,
                            "band = w^2 eta2 dt (1 + delay), limit lambda (|P| + delta_eps)",
                            sense="<"))
    report = BoundReport(tuple(checks), perturbation, float(delta_eps_um),
                         {"w_rad_s": w_rad_s, "zeta": zeta, "dt_s": dt_s, "delay_samples": delay_samples})
    if strict and not report.ok:
        bad = report.failed()
        raise StabilityConditionError(
            "design fails: " + "; ".join(f"{c.name}: {c.value:.4g} vs {c.limit:.4g}" for c in bad),
            checks=report)
    return report


@dataclass(frozen=True)
class LyapunovCheck:
    """Where the sampled loop's Lyapunov function increased outside its ultimate level set.

    ``V(x) = x' P x`` is the Lyapunov function of the certified sampled loop
    (:func:`~piezodesign.controllers.certificate.loop_lyapunov`), ``x_k`` read from the
    run's own signals (:func:`loop_state_from_run`).  Outside the level set ``V > level``
    the certificate says ``V`` decreases: every sample there is judged.

    Parameters
    ----------
    level : float or None
        The ultimate level set ``c = (beta / (1 - r))^2`` (None: the loop has no Lyapunov function).
    settle_s : float
        Samples before this time were not judged (s).
    n_judged : int
        Samples judged (``V_k > level``, after ``settle_s``).
    n_increasing : int
        Samples judged where ``V_{k+N} > V_k``.
    max_ratio : float or None
        Largest ``V_{k+N} / V_k`` on the judged samples (below 1 when the check holds).
    first_failure_s : float or None
        Time of the first increase, or None.
    ok : bool or None
        No increase outside the level set; None ("not judged") when no sample was outside it,
        False when the loop has no Lyapunov function (unstable).
    error_bound_um : float or None
        The largest ``|e|`` inside the level set: the Lyapunov function's ultimate bound on the error.
    r : float or None
        ``||A||_P``, the contraction per period.
    beta : float or None
        ``beta = ||b_w||_P max|dW| + ||b_n||_P n_max`` used for the level.
    max_v : float
        Largest ``V`` on the judged samples (0 when none).
    reason : str or None
        Why there is no Lyapunov function, None when there is one.
    horizon : int
        ``N``: ``V_{k+N}`` is judged against ``V_k``.
    n_step_increasing : int
        Judged samples where ``V`` rose over one period (information: the residual's
        bound holds over the horizon, not sample by sample).
    """

    level: object
    settle_s: float
    n_judged: int
    n_increasing: int
    max_ratio: object
    first_failure_s: object
    ok: object
    error_bound_um: object = None
    r: object = None
    beta: object = None
    max_v: float = 0.0
    reason: object = None
    horizon: int = 1
    n_step_increasing: int = 0

    @property
    def judged(self):
        """Whether any sample was judged (``n_judged > 0``)."""
        return self.n_judged > 0

    def to_dict(self):
        """The check as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"function": "sampled loop V = x' P x", "level": self.level, "settle_s": self.settle_s,
                "n_judged": self.n_judged, "n_increasing": self.n_increasing, "max_ratio": self.max_ratio,
                "first_failure_s": self.first_failure_s, "ok": self.ok, "error_bound_um": self.error_bound_um,
                "r": self.r, "beta": self.beta, "max_v": self.max_v, "reason": self.reason,
                "horizon_samples": self.horizon, "n_step_increasing": self.n_step_increasing}


def loop_state_from_run(result, axis, gains, lyap, *, w_rad_s, zeta, gain=1.0):
    """The state ``x_k`` of the certified sampled loop, read from a simulated run.

    Every part comes from the run, none from the linear model: the *true* position error and
    its rate (central differences of the true position), the commands ``u`` the law logged,
    held back ``delay_samples`` periods, the velocity filter's last input (the measured error)
    and output (``S - lambda e_meas``), ``S`` as logged and ``F S`` (the kernel's resonance
    filter run on it), and the networks' logged output ``G_hat``.  The commands and the
    networks are counted from ``W_k``, the input the plant needed in period ``k``: the
    constant input that takes the true error state from ``k`` to ``k + 1`` through the
    identified plant (least squares over position and rate).  A stage that moves otherwise
    than the model, a network that does not integrate as ``K_I``, a delay longer than the
    model's, all show up as ``x_{k+1} - A x_k`` beyond what ``dW`` and the noise explain.

    Parameters
    ----------
    result : SimulationResult
        A run of the SMC+RBF law (``S``, ``u`` and ``G_hat`` logged).
    axis : int
        0 (X) or 1 (Y).
    gains : SMCGains
        The gains that ran.
    lyap : LoopLyapunov
        The loop's Lyapunov function.
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    gain : float, optional
        Compensated-plant static gain.

    Returns
    -------
    k : ndarray of int
        The samples a state was read for.
    x : ndarray, shape (len(k), n)
        The states, physical units (:attr:`LoopLyapunov.state_names`).
    W_um : ndarray
        The input the plant needed at those samples (um).
    """
    from piezodesign.controllers.certificate import _plant_zoh
    from piezodesign.controllers.resonance import run_filter
    name = "xy"[axis]
    d = lyap.delay_samples
    t = result.t_s
    dt = float(t[1] - t[0])
    lam = gains.lambda_per_s
    r = result.ref_um[:, axis, 0]
    e = result.x_um[:, axis] - r
    ed = np.gradient(result.x_um[:, axis], dt) - result.ref_um[:, axis, 1]
    em = result.y_meas_um[:, axis] - r
    S = result.signal(f"S_{name}")
    u = result.signal(f"u_{name}")
    ghat = result.signal(f"G_hat_{name}")
    filt = gains.resonance_filter
    if filt is not None:
        b, a = filt.discrete(dt)
        Sf = run_filter(filt, S, dt)
    vf = S - lam * em
    Ad, Bd = _plant_zoh(w_rad_s, zeta, dt, gain)
    xi = np.column_stack([e, ed / w_rad_s])
    res = xi[1:] - xi[:-1] @ Ad.T
    v = res @ Bd / float(Bd @ Bd)                     # the input that moved the true state, in the model
    k = np.arange(max(d, 2), len(t) - 1)
    W = u[k - d] - v[k] if d else u[k] - v[k]
    a_v = dt / (gains.velocity_filter_s + dt)
    mu = (1 - a_v) * vf[k - 1] - a_v / dt * em[k - 1]      # the velocity filter's state
    cols = [e[k], ed[k]] + [u[k - j] - W for j in range(1, d + 1)] + [mu]
    if filt is not None:
        b0, b1, b2 = b
        a1, a2 = a[1], a[2]
        cols += [b1 * S[k - 1] - a1 * Sf[k - 1] + b2 * S[k - 2] - a2 * Sf[k - 2], b2 * S[k - 1] - a2 * Sf[k - 1]]
    cols.append(ghat[k] - W)
    return k, np.column_stack(cols), W


#: The horizon the Lyapunov function is judged over (s): the window the certificate's residual rates are
#: measured over (the hold record's 5 ms smoothing), within which the residual's change is bounded on
#: average, not sample by sample.
LYAPUNOV_HORIZON_S = 0.005


def lyapunov_check(result, axis, *, gains, lyap, w_rad_s, zeta, gain=1.0, dw_um, noise_peak_um,
                   settle_s=None, horizon_s=LYAPUNOV_HORIZON_S, rtol=1e-9):
    """Check that the sampled loop's Lyapunov function decreases outside its ultimate level set.

    ``V_k = x_k' P x_k`` with ``x_k`` read from the run (:func:`loop_state_from_run`);
    the level ``c = (beta / (1 - r))^2``, ``beta = ||b_w||_P dw + ||b_n||_P n_max``
    (:class:`~piezodesign.controllers.certificate.LoopLyapunov`).  Over ``N`` periods,
    ``sqrt(V_{k+N}) <= r^N sqrt(V_k) + beta (1 - r^N) / (1 - r)``, so outside the level set
    ``V_{k+N} < V_k``: every sample after ``settle_s`` with ``V_k > c`` (and ``N`` samples
    after it in the run) is judged on that.  ``N`` is ``horizon_s`` in periods (the window
    the residual's rates are measured over); ``N = 1`` is the one-period statement.  How
    often ``V`` rose from one period to the next on those samples is reported beside it.

    Parameters
    ----------
    result : SimulationResult
        A run of the SMC+RBF law.
    axis : int
        0 (X) or 1 (Y).
    gains : SMCGains
        The gains that ran.
    lyap : LoopLyapunov or None
        The certified loop's Lyapunov function; None (an unstable loop) fails the check.
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    gain : float, optional
        Compensated-plant static gain.
    dw_um : float
        The certificate's bound on the needed input's change per period (um).
    noise_peak_um : float
        The sensor noise's peak (um).
    settle_s : float, optional
        Samples before this are not judged (default one period of ``w_rad_s``: the mass has
        not answered the first command).
    horizon_s : float, optional
        The horizon ``N dt`` (s).
    rtol : float, optional
        An increase counts when above ``rtol`` times ``V_k``.

    Returns
    -------
    LyapunovCheck
        ``ok`` None when no sample lay outside the level set.
    """
    number("dw_um", dw_um, nonneg=True)
    number("noise_peak_um", noise_peak_um, nonneg=True)
    number("horizon_s", horizon_s, nonneg=True)
    if settle_s is None:
        settle_s = 2 * np.pi / w_rad_s
    dt = float(result.t_s[1] - result.t_s[0])
    N = max(int(round(horizon_s / dt)), 1)
    if lyap is None:
        return LyapunovCheck(None, float(settle_s), 0, 0, None, None, False, horizon=N,
                             reason="no Lyapunov function: the certified sampled loop is unstable (max |z| >= 1)"
                                    " or not diagonalisable")
    k, x, _ = loop_state_from_run(result, axis, gains, lyap, w_rad_s=w_rad_s, zeta=zeta, gain=gain)
    V = lyap.values(x)
    beta = float(lyap.beta(dw_um, noise_peak_um))
    level = lyap.level(dw_um, noise_peak_um)
    t = result.t_s[k]
    if V.size <= N:
        judged = np.zeros(0, bool)
        ratio = step_up = np.zeros(0)
    else:
        judged = (t[:-N] >= settle_s) & (V[:-N] > level) & np.isfinite(V[:-N])
        ratio = V[N:] / np.maximum(V[:-N], 1e-300)
        step_up = V[1:V.size - N + 1] > V[:-N] * (1.0 + rtol)
    inc = judged & ~(V[N:] <= V[:-N] * (1.0 + rtol)) if judged.size else judged
    first = float(t[:-N][np.argmax(inc)]) if inc.any() else None
    return LyapunovCheck(float(level), float(settle_s), int(judged.sum()), int(inc.sum()),
                         float(ratio[judged].max()) if judged.any() else None, first,
                         (not inc.any()) if judged.any() else None, lyap.error_bound_um(level), float(lyap.r), beta,
                         float(V[:-N][judged].max()) if judged.any() else 0.0, None, N,
                         int((judged & step_up).sum()) if judged.size else 0)


@dataclass(frozen=True)
class PaperLyapunovCheck:
    """Where the paper's ``V`` (Eq. 26) increased while ``|S|`` was outside the boundary (information only).

    Parameters
    ----------
    boundary_um_per_s : float
        Only samples with ``|S|`` above this were judged (um/s).
    settle_s : float
        Samples before this time were not judged (s).
    n_outside : int
        Samples judged.
    n_increasing : int
        Samples judged on which ``V`` increased.
    max_increase : float
        Largest increase of ``V`` on one of them.
    first_failure_s : float or None
        Time of the first, or None.
    ok : bool or None
        No increase outside the boundary; None ("not judged") when no sample was outside
        it, so that an empty check never counts as holding.
    """

    boundary_um_per_s: float
    settle_s: float
    n_outside: int
    n_increasing: int
    max_increase: float
    first_failure_s: float | None
    ok: bool | None

    @property
    def judged(self):
        """Whether any sample was judged (``n_outside > 0``)."""
        return self.n_outside > 0

    def to_dict(self):
        """The check as a JSON-ready dict.

        Returns
        -------
        dict
        """
        return {"boundary_um_per_s": self.boundary_um_per_s, "settle_s": self.settle_s,
                "n_outside": self.n_outside,
                "n_increasing": self.n_increasing, "max_increase": self.max_increase,
                "first_failure_s": self.first_failure_s, "ok": self.ok}


def paper_lyapunov_check(result, axis=0, boundary_um_per_s=None, gains=None, w_rad_s=None, rtol=1e-9,
                   settle_s=None):
    """The paper's Eq. (26), logged by the SMC kernel, judged outside a boundary on ``|S|``.

    Information, not part of any verdict: Eq. (26) is the Lyapunov function of the paper's
    continuous-time argument (it holds for ``sgn(S)`` with a model-based ``G`` on a slow
    stage, where ``eta2 > |P| + delta_eps`` is what makes it fall), not of the sampled law in
    use (:func:`lyapunov_check` judges that one).

    The boundary defaults to the boundary layer, or, for ``sgn(S)``, to one period's reach
    ``w^2 (eta2 + |P|) dt`` approximated by ``2 w^2 eta2 dt``.  Samples before
    ``settle_s`` (default: one period of the natural frequency, while the mass has not yet
    answered the first command and Eq. (23) does not hold) are not judged.

    Parameters
    ----------
    result : SimulationResult
        A run of an SMC controller, with the signals ``S_x``/``V_x`` (or ``_y``) logged.
    axis : int, optional
        0 (X) or 1 (Y).
    boundary_um_per_s : float, optional
        Judge only samples with ``|S|`` above this (um/s).
    gains : SMCGains, optional
        The controller's gains, for the default boundary.
    w_rad_s : float, optional
        The axis' natural frequency (rad/s), for the default boundary and ``settle_s``.
    rtol : float, optional
        An increase counts when above ``rtol`` times ``|V|``.
    settle_s : float, optional
        Samples before this time are not judged (s).

    Returns
    -------
    PaperLyapunovCheck
        Samples judged, samples where ``V`` increased, the first and the largest; its
        ``ok`` is None ("not judged") when no sample lay outside the boundary.

    Raises
    ------
    ConfigError
        If neither ``boundary_um_per_s`` nor both ``gains`` and ``w_rad_s`` are given.
    """
    name = "xy"[axis]
    if settle_s is None:
        settle_s = 2 * np.pi / w_rad_s if w_rad_s else 0.0
    keep = result.t_s >= settle_s
    S = result.signal(f"S_{name}")[keep]
    V = result.signal(f"V_{name}")[keep]
    t = result.t_s[keep]
    if boundary_um_per_s is None:
        if gains is None or w_rad_s is None:
            raise ConfigError("give boundary_um_per_s, or gains and w_rad_s")
        dt = t[1] - t[0]
        boundary_um_per_s = max(gains.boundary_layer_um_per_s, 2 * w_rad_s ** 2 * gains.eta2_um * dt)
    outside = np.abs(S[:-1]) > boundary_um_per_s
    dV = np.diff(V)
    inc = outside & (dV > rtol * np.maximum(np.abs(V[:-1]), 1e-300))
    first = float(t[np.argmax(inc)]) if inc.any() else None
    return PaperLyapunovCheck(float(boundary_um_per_s), float(settle_s), int(outside.sum()), int(inc.sum()),
                         float(dV[inc].max()) if inc.any() else 0.0, first,
                         (not inc.any()) if outside.any() else None)

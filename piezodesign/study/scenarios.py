"""Scenarios that exercise the reaching part of the stability argument: a reaching phase from an
offset and a disturbance step, run beside the tasks by :func:`~piezodesign.study.experiments.validate_study`.

On the paper's tasks ``|S|`` never leaves the quasi-sliding band of the certificate, so a check
that judges samples outside it has nothing to judge there.  Two runs make ``S`` leave it:

* ``reaching``: the stage starts at rest (settled at 0 V) and the reference holds at
  :data:`HOLD_FRACTION` of the travel (further where the sampled loop's Lyapunov level set is
  wider, :func:`scenario_hold_um`): the loop reaches from that offset;
* ``disturbance_step``: the stage starts settled on the same held reference, and a step of
  :data:`DISTURBANCE_FRACTION` of the travel is added to both axes' input at
  :data:`STEP_TIME_S`.

On each run and axis two checks judge samples, and say how many:

* the *band check*: the certified sampled loop (:func:`~piezodesign.controllers.certificate.linear_transient`)
  predicts the transient; from the first sample where the predicted transient stays below the
  certificate's band (``s_bound`` of the held reference, its reference rate zero), ``|S|`` must stay
  within ``s_bound`` plus what is left of the predicted transient, and ``|e|`` within
  ``error_bound`` plus the same for the error.  Every sample from there on is judged;
* the *Lyapunov check* (:func:`~piezodesign.controllers.stability.lyapunov_check`): the quadratic
  Lyapunov function ``V = x' P x`` of the same certified sampled loop
  (:func:`~piezodesign.controllers.certificate.loop_lyapunov`), ``x_k`` read from the run's own
  signals, judged on every sample after the transient's start where ``V_k`` is outside the
  loop's ultimate level set (the held reference's residual rate and noise): there
  ``V_{k+N} < V_k`` must hold (``N`` periods of
  :data:`~piezodesign.controllers.stability.LYAPUNOV_HORIZON_S`).

The paper's Eq. (26) (``m/2 S^2 + 1/2 Wt' Gamma^-1 Wt``, still logged by the kernel as ``V_x``/``V_y``)
is not a Lyapunov function of this sampled, delayed, filtered, reference-fed law and judges nothing here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.controllers.certificate import (certify_axis, finite_or_none, linear_transient, loop_lyapunov,
                                                 loop_norms, residual_impulses)
from piezodesign.controllers.stability import CREEP_FROM_S, lyapunov_check
from piezodesign.errors import SimulationError
from piezodesign.stage.simulate import Reference, simulate

__all__ = ["Scenario", "SCENARIOS", "HOLD_FRACTION", "DISTURBANCE_FRACTION", "STEP_TIME_S", "LEVEL_SET_OFFSET",
           "scenario_hold_um", "scenario_band",
           "run_scenario", "band_allowance", "judge_band", "axis_lyapunov_check", "creep_rate_after_motion"]

#: The held reference, as a fraction of the travel (both axes).
HOLD_FRACTION = 0.1
#: The disturbance step, as a fraction of the travel (both axes).
DISTURBANCE_FRACTION = 0.01
#: When the disturbance steps (s).
STEP_TIME_S = 0.05


@dataclass(frozen=True)
class Scenario:
    """A run that makes ``S`` leave the band.

    Parameters
    ----------
    name : str
        Identifier.
    start : {"rest", "reference"}
        Where the stage starts (:func:`~piezodesign.stage.simulate.simulate`).
    disturbance_fraction : float
        Step added to the input at ``step_s``, as a fraction of the travel (0: none).
    step_s : float
        When the transient starts (s): the step, or 0 for a start from rest.
    duration_s : float
        Run length (s).
    description : str
        One line for reports.
    """

    name: str
    start: str
    disturbance_fraction: float
    step_s: float
    duration_s: float
    description: str


SCENARIOS = (
    Scenario("reaching", "rest", 0.0, 0.0, 0.4,
             f"from rest at 0 V to a reference held at {HOLD_FRACTION:g} of the travel"),
    Scenario("disturbance_step", "reference", DISTURBANCE_FRACTION, STEP_TIME_S, 0.4,
             f"held at {HOLD_FRACTION:g} of the travel, an input step of {DISTURBANCE_FRACTION:g} of the travel"
             f" at {STEP_TIME_S:g} s"),
)


def _hold_reference(x_um):
    x = np.asarray(x_um, float)
    zero = lambda t: np.zeros((np.asarray(t).size, 2))  # noqa: E731
    return Reference("hold", lambda t: np.tile(x, (np.asarray(t).size, 1)), zero, zero, None,
                     f"held at {x.tolist()} um")


def scenario_band(study, axis, hold_um=None):
    """The certificate of one axis on the held reference: its band ``s_bound`` and ``error_bound``.

    The reference does not move (its rate is zero); ``P`` moves at the hold record's
    perturbation rate; the noise as on the tasks.

    Parameters
    ----------
    study : StudyDesign
    axis : int
        0 (X) or 1 (Y).
    hold_um : float, optional
        The held reference (um); default :data:`HOLD_FRACTION` of the travel.

    Returns
    -------
    AxisCertificate
    """
    from piezodesign.study.certify import held_networks
    stage, spec = study.stage, study.spec
    a = study.axes[axis]
    g = a.smc.gains
    dt = stage.control_period_s
    w = 2 * np.pi * a.dynamics.natural_freq_Hz
    norms = loop_norms(g, w_rad_s=w, zeta=a.dynamics.damping_ratio, dt_s=dt, delay_samples=stage.delay_samples,
                       gain=a.smc.gain)
    hold_um = HOLD_FRACTION * stage.travel_um if hold_um is None else float(hold_um)
    x0 = np.full(8, hold_um)
    zero = np.zeros(8)
    _, slope = held_networks(g, a.network_fit.weights, (zero, zero, x0, x0))
    m = a.measured
    spec_um = spec.error_spec_um if spec.error_spec_um is not None else 0.01 * stage.travel_um
    return certify_axis(g, norms, axis="xy"[axis], task="hold", dt_s=dt, reference_rate_um_per_s=0.0,
                        p_rate_um_per_s=m["hold"].perturbation_rate_um_per_s, noise_rms_um=m["hold"].noise_rms_um,
                        held_noise_slope=slope, p_um=a.bound.perturbation.total_um,
                        delta_eps_um=a.bound.delta_eps_um,
                        required_input_max_um=hold_um + a.bound.perturbation.total_um,
                        error_spec_um=spec_um, gm_min_dB=spec.gain_margin_dB, pm_min_deg=spec.phase_margin_deg,
                        record_samples=int(round(max(sc.duration_s for sc in SCENARIOS) / dt)))


#: The reaching run's offset from rest is at least this many times the sampled loop's Lyapunov level
#: set's ``|e|`` bound: a start inside the set judges nothing.
LEVEL_SET_OFFSET = 2.0


def scenario_hold_um(study):
    """The held reference of the scenarios, per axis (um).

    :data:`HOLD_FRACTION` of the travel, or :data:`LEVEL_SET_OFFSET` times the ``|e|`` bound of
    the sampled loop's ultimate level set (:func:`~piezodesign.controllers.certificate.loop_lyapunov`
    on the held reference's residual and noise) when that is further: a reaching run that starts
    inside the set gives the Lyapunov check nothing to judge.  Within the range the stage reaches
    (``study.tasks``).

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    ndarray, shape (2,)
    """
    stage = study.stage
    out = np.full(2, HOLD_FRACTION * stage.travel_um)
    reach = next(iter(study.tasks.values())).reach_um if study.tasks else None
    for i, a in enumerate(study.axes):
        lyap = loop_lyapunov(a.smc.gains, w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz,
                             zeta=a.dynamics.damping_ratio, dt_s=stage.control_period_s,
                             delay_samples=stage.delay_samples, gain=a.smc.gain)
        ce = scenario_band(study, i, out[i])
        if lyap is None or ce.s_bound_um_per_s is None:
            continue
        need = LEVEL_SET_OFFSET * lyap.error_bound_um(lyap.level(ce.parts["dw_per_period_um"],
                                                                 ce.parts["noise_peak_um"]))
        if need > out[i]:
            out[i] = need if reach is None else min(need, float(reach[i][1]))
    return out


def axis_lyapunov_check(study, result, axis, certificate, settle_s=None):
    """The sampled loop's Lyapunov check of one axis on one run of the study's SMC+RBF law.

    Parameters
    ----------
    study : StudyDesign
    result : SimulationResult
        The run.
    axis : int
        0 (X) or 1 (Y).
    certificate : AxisCertificate
        Of the run's reference: its residual change per period and noise peak set the level.
    settle_s : float, optional
        Samples before this are not judged (default one natural period).

    Returns
    -------
    LyapunovCheck
    """
    a = study.axes[axis]
    g = a.smc.gains
    w = 2 * np.pi * a.dynamics.natural_freq_Hz
    zeta = a.dynamics.damping_ratio
    lyap = loop_lyapunov(g, w_rad_s=w, zeta=zeta, dt_s=study.stage.control_period_s,
                         delay_samples=study.stage.delay_samples, gain=a.smc.gain)
    p = certificate.parts
    return lyapunov_check(result, axis, gains=g, lyap=lyap, w_rad_s=w, zeta=zeta, gain=a.smc.gain,
                          dw_um=p["dw_per_period_um"], noise_peak_um=p["noise_peak_um"], settle_s=settle_s)


def _smooth(y, n):
    """A centred moving average of ``n`` samples (the ends averaged over what there is)."""
    k = np.ones(n)
    return np.convolve(y, k, mode="same") / np.convolve(np.ones_like(y), k, mode="same")


def _tail(x):
    """``max_{j >= k} |x_j|`` for every ``k``."""
    return np.maximum.accumulate(np.abs(np.asarray(x, float))[::-1])[::-1]


def creep_rate_after_motion(y_rate_um_per_s, dt_s, creep_per_decade, from_s=CREEP_FROM_S):
    """The creep's rate that the stage's own motion leaves, by the certificate's creep model (um/s).

    The certificate's creep part of ``|P|`` is a share of a step per decade of time after it
    (:func:`~piezodesign.controllers.stability.creep_decades`, from the hold record's ``log t``
    trend, which starts at ``from_s``): a move ``dy`` at ``t_j`` creeps by ``c |dy| log10(t / t_j)``, at
    the rate ``c |dy| / (ln 10 (t - t_j))``, taken at ``from_s`` before ``from_s`` (the record does not
    say more).  Summed over every period's motion (superposition of the ``log t`` law):
    ``c / ln 10 sum_j |dy_j| / max(t_k - t_j, from_s)``.  After a 179 um jump (``p615_identified``'s
    reaching run, ``c`` 1.6 % per decade) that is 25 um/s at 0.05 s, against the hold record's
    1.33 um/s of perturbation rate.

    Parameters
    ----------
    y_rate_um_per_s : ndarray
        The stage's measured rate, per period (um/s).
    dt_s : float
        Control period (s).
    creep_per_decade : float
        Creep per decade, as a fraction of the step (the hold record's).
    from_s : float, optional
        Where the ``log t`` law is measured from (s).

    Returns
    -------
    ndarray
        The creep's rate in each period (um/s).
    """
    from scipy.signal import fftconvolve
    dy = np.abs(np.asarray(y_rate_um_per_s, float)) * dt_s
    n = dy.size
    if n == 0 or creep_per_decade <= 0.0:
        return np.zeros(n)
    tau = np.maximum(np.arange(n) * dt_s, from_s)
    return creep_per_decade / np.log(10.0) * np.maximum(fftconvolve(dy, 1.0 / tau)[:n], 0.0)


def band_allowance(s_pred, e_pred, h_s, h_e, dw_um, s_noise, e_noise):
    """What the certified loop allows ``|S|`` and ``|e|`` along a transient, sample by sample.

    Superposition on the linear loop: the predicted transient (its tail, ``max_{j >= k}``, so
    that a small error in its phase does not count), plus the residual input's changes
    through the loop (``sum_j |h_j| dw_{k-j}``), plus the sensor noise's part.

    Parameters
    ----------
    s_pred, e_pred : ndarray, shape (n,)
        The predicted transient (:func:`~piezodesign.controllers.certificate.linear_transient`).
    h_s, h_e : ndarray, shape (n,)
        Impulse responses from the residual's change (:func:`~piezodesign.controllers.certificate.residual_impulses`).
    dw_um : ndarray, shape (n,)
        Bound on the residual's change in each period (um).
    s_noise, e_noise : float
        The noise's part of the band and of the error bound.

    Returns
    -------
    allowed_s, allowed_e : ndarray, shape (n,)
    """
    n = len(s_pred)
    cs = np.convolve(np.abs(h_s), dw_um)[:n]
    ce = np.convolve(np.abs(h_e), dw_um)[:n]
    return _tail(s_pred) + cs + s_noise, _tail(e_pred) + ce + e_noise


def judge_band(s_um_per_s, e_um, allowed_s, allowed_e):
    """The band check: ``|S|`` and ``|e|`` within what the certified loop allows, on every sample given.

    Parameters
    ----------
    s_um_per_s, e_um : ndarray
        ``S`` and the true error on the judged samples.
    allowed_s, allowed_e : ndarray or None
        :func:`band_allowance` on the same samples (None: the certificate has no bound).

    Returns
    -------
    dict
        ``n_judged``, the worst ratios ``s_over_allowed`` and ``e_over_allowed`` (at most 1
        when it holds) and where (``worst_s_sample``), ``ok`` (None when nothing was judged,
        False without a bound).
    """
    if allowed_s is None or allowed_e is None:
        return {"n_judged": 0, "s_over_allowed": None, "e_over_allowed": None, "worst_s_sample": None,
                "ok": False, "reason": "the certificate has no bound"}
    if len(s_um_per_s) == 0:
        return {"n_judged": 0, "s_over_allowed": None, "e_over_allowed": None, "worst_s_sample": None,
                "ok": None, "reason": "no sample to judge"}
    rs = np.abs(s_um_per_s) / allowed_s
    re = np.abs(e_um) / allowed_e
    return {"n_judged": int(rs.size), "s_over_allowed": float(rs.max()), "e_over_allowed": float(re.max()),
            "worst_s_sample": int(np.argmax(rs)), "ok": bool(rs.max() <= 1.0 and re.max() <= 1.0), "reason": None}


def run_scenario(study, controller, scenario, seed=0):
    """Run one scenario and judge the band and Lyapunov checks on each controlled axis.

    Parameters
    ----------
    study : StudyDesign
        The design whose SMC+RBF runs.
    controller : SlidingModeController
        A new SMC+RBF of ``study``.
    scenario : Scenario
    seed : int, optional
        Noise seed.

    Returns
    -------
    dict
        ``axis name -> entry``, JSON-ready: the scenario, the band and the error bound, the
        largest ``|S|`` and ``|e|`` after the transient's start and the samples outside the
        band (the band left), the band check, the Lyapunov check (with ``n_judged``), ``ok``.
        A diverged run fails every axis, with the simulator's message.
    """
    from piezodesign.controllers.stability import combine_ok
    from piezodesign.study.certify import validation_approach_V
    stage = study.stage
    dt = stage.control_period_s
    n = int(round(scenario.duration_s / dt))
    x0 = scenario_hold_um(study)
    dist = None
    D = scenario.disturbance_fraction * stage.travel_um
    k0 = int(round(scenario.step_s / dt))
    if D:
        dist = np.zeros((n, 2))
        dist[k0:, :] = D
    certs = [scenario_band(study, i, x0[i]) for i in range(2)]
    try:
        res = simulate(stage, controller, _hold_reference(x0), scenario.duration_s, seed=seed,
                       start=scenario.start, disturbance_um=dist, approach_V=validation_approach_V(study))
    except SimulationError as err:
        # divergence: the consequence of a failed condition; every axis fails, with the message
        return {"xy"[i]: {"scenario": scenario.name, "description": scenario.description,
                          "offset_um": None, "disturbance_um": D, "step_s": scenario.step_s,
                          "s_bound_um_per_s": certs[i].s_bound_um_per_s, "error_bound_um": certs[i].error_bound_um,
                          "boundary_layer_um_per_s": study.axes[i].smc.gains.boundary_layer_um_per_s,
                          "max_s_um_per_s": None, "max_error_um": None, "predicted_max_s_um_per_s": None,
                          "n_outside_band": 0, "diverged": str(err),
                          "band": {"n_judged": 0, "s_over_allowed": None, "e_over_allowed": None, "worst_s_sample": None,
                                   "ok": False, "reason": "the run diverged", "judged_from_s": None, "worst_s_at_s": None},
                          "lyapunov": {"n_judged": 0, "n_increasing": None, "level": None,
                                       "max_ratio": None, "ok": False},
                          "ok": False, "failed": [f"{'xy'[i]}: {scenario.name}: the run diverged: {err}"]}
                for i in range(2)}
    out = {}
    for i, name in enumerate("xy"):
        a = study.axes[i]
        ce = certs[i]
        w = 2 * np.pi * a.dynamics.natural_freq_Hz
        e = res.error_um[k0:, i]
        S = res.signal(f"S_{name}")[k0:]
        offset = -float(res.error_um[0, i]) if scenario.start == "rest" else 0.0
        loop = dict(w_rad_s=w, zeta=a.dynamics.damping_ratio, dt_s=dt, delay_samples=stage.delay_samples,
                    gain=a.smc.gain, n=e.size)
        e_pred, s_pred, _ = linear_transient(a.smc.gains, offset_um=offset, disturbance_um=D, **loop)
        settle = max(scenario.step_s, 2 * np.pi / w)
        j0 = int(round((settle - scenario.step_s) / dt))     # the first samples: the mass has not answered yet
        if ce.s_bound_um_per_s is None:
            allowed_s = allowed_e = None
        else:
            h_e, h_s = residual_impulses(a.smc.gains, **loop)
            # the residual's change per period: the perturbation's rate, the hysteresis model's error
            # growing with the motion the stage made (kappa times its measured rate), the noise through
            # the held networks
            m, p = a.measured, ce.parts
            y_rate = np.abs(np.gradient(_smooth(res.y_meas_um[k0:, i], 10), dt))
            dw = dt * (m["hold"].perturbation_rate_um_per_s + m["kappa"] * y_rate
                       + creep_rate_after_motion(y_rate, dt, m["hold"].creep_per_decade)) \
                + 2.0 * p["held_noise_slope"] * p["noise_peak_um"]
            allowed_s, allowed_e = band_allowance(s_pred, e_pred, h_s, h_e, dw,
                                                  p["s_per_noise"] * p["noise_peak_um"],
                                                  p["e_per_noise"] * p["noise_peak_um"])
            allowed_s, allowed_e = allowed_s[j0:], allowed_e[j0:]
        band = judge_band(S[j0:], e[j0:], allowed_s, allowed_e)
        layer = a.smc.gains.boundary_layer_um_per_s
        lyap = axis_lyapunov_check(study, res, i, ce, settle_s=settle)
        failed = []
        if band["ok"] is False:
            failed.append(f"{name}: {scenario.name}: |S| or |e| beyond what the certified loop allows"
                          f" (|S| at {band['s_over_allowed']:.3g}, |e| at {band['e_over_allowed']:.3g} of it)"
                          if band["s_over_allowed"] is not None else f"{name}: {scenario.name}: no band")
        if lyap.ok is False:
            failed.append(f"{name}: {scenario.name}: " + (lyap.reason or
                          f"the sampled loop's Lyapunov function rises over {lyap.horizon} periods on"
                          f" {lyap.n_increasing} of {lyap.n_judged} samples outside its level set"
                          f" (V_k+N / V_k up to {lyap.max_ratio:.3g})"))
        outside = np.abs(S) > ce.s_bound_um_per_s if ce.s_bound_um_per_s is not None else np.ones(S.size, bool)
        out[name] = {
            "scenario": scenario.name, "description": scenario.description,
            "offset_um": offset, "disturbance_um": D, "step_s": scenario.step_s,
            "s_bound_um_per_s": ce.s_bound_um_per_s, "error_bound_um": ce.error_bound_um,
            "boundary_layer_um_per_s": layer,
            "max_s_um_per_s": finite_or_none(np.max(np.abs(S))), "max_error_um": finite_or_none(np.max(np.abs(e))),
            "predicted_max_s_um_per_s": finite_or_none(np.max(np.abs(s_pred))),
            "n_outside_band": int(outside.sum()),
            "band": {**band, "judged_from_s": settle,
                     "worst_s_at_s": None if band["worst_s_sample"] is None else settle + band["worst_s_sample"] * dt},
            "lyapunov": lyap.to_dict(), "diverged": None,
            "ok": combine_ok([band["ok"], lyap.ok]), "failed": failed}
    return out

"""|P| from records run on the stage, the certificate of a study's SMC+RBF law per task, and
what the simulation observes beside each estimate.

The design sees the stage only through the records it runs on it:

* a hold record (:func:`hold_record_estimates`): one axis stepped to a mid-range voltage and
  held; the sensor noise from the sample-to-sample differences, the creep per decade from
  a ``log t`` trend, the perturbation from what is left (its amplitude and rate);
* the held-out identification record (:func:`model_error_rate`): how fast the hysteresis
  model's error grows with the output's motion.

:func:`certify_study` states the certificate of every axis on every task
(:mod:`piezodesign.controllers.certificate`).  :func:`observe` reads the *true* stage of a
simulated run, through the simulator's door (``stage._true()``), to show beside each estimate
what the run saw: the largest ``|P(t)|`` (what drove the plant minus what the law
commanded), the largest ``|eps(t)|`` (the true ``G`` along the trajectory minus the
networks' ideal weights on the reference), the largest error and ``|S|`` after the settle
time.  Validation fails where the observed exceeds the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.controllers.stability import CREEP_FROM_S, identified_G
from piezodesign.controllers.certificate import (certify_axis, finite_or_none, json_check, json_parts, loop_norms,
                                                 required_input_rate)
from piezodesign.stage.simulate import Reference, simulate

__all__ = ["HoldEstimates", "hold_record_estimates", "hold_settle_s", "HOLD_SETTLE_DECAYS", "HOLD_JUDGED_S", "model_error_rate", "held_networks", "certify_study", "observe",
           "AxisObservation", "judge_entry", "diverged_entry", "with_gains", "validation_approach_V"]


@dataclass(frozen=True)
class HoldEstimates:
    """What a hold record of one axis shows.

    Parameters
    ----------
    noise_rms_um : float
        Sensor noise RMS (um), from the sample-to-sample differences.
    creep_per_decade : float
        Creep per decade of time, as a fraction of the step.
    perturbation_um : float
        Largest residual after the creep trend, less the noise (um).
    perturbation_rate_um_per_s : float
        Largest rate of that residual, smoothed over 5 ms (um/s).
    step_um : float
        The step's size (um): the held position's trend at 1 s less the position before the step.
    """

    noise_rms_um: float
    creep_per_decade: float
    perturbation_um: float
    perturbation_rate_um_per_s: float
    step_um: float


def _smooth(y, n):
    k = np.ones(n) / n
    return np.convolve(y, k, mode="valid")


#: The hold record's residual is judged from this many decay times ``1 / (zeta w)`` of the identified
#: resonance after the step (:func:`hold_settle_s`): before, it holds the resonance's ringing.
HOLD_SETTLE_DECAYS = 15.0
#: The hold record runs at least this long after its settle time (s).
HOLD_JUDGED_S = 2.0


def hold_settle_s(w_rad_s, zeta):
    """When the hold record's residual starts to be judged: the step's ringing decayed.

    ``max(CREEP_FROM_S, HOLD_SETTLE_DECAYS / (zeta w))`` with the identified resonance: the
    linear response to the step is the plant's, not a perturbation.  On ``slow_light_50k`` (100 Hz,
    zeta 0.005; identified 97.5 Hz, 0.0081) the ringing's decay time is 0.32 s and, judged from
    0.05 s, the residual's rate was 702 um/s (the error bound 94 um against a 2 um specification);
    from this settle time (3.0 s) it is 0.79 um/s.

    Parameters
    ----------
    w_rad_s : float
        Identified natural frequency (rad/s).
    zeta : float
        Identified damping ratio.

    Returns
    -------
    float
        Seconds after the step's start.
    """
    w_rad_s = number("w_rad_s", w_rad_s, positive=True)
    zeta = number("zeta", zeta, positive=True)
    return max(CREEP_FROM_S, HOLD_SETTLE_DECAYS / (zeta * w_rad_s))


def hold_record_estimates(stage, axis=0, *, hold_V=50.0, duration_s=3.0, seed=7, settle_s=None):
    """Step one axis to ``hold_V`` (in 10 ms) and hold it; estimate noise, creep and perturbation.

    The noise (sample differences) and the creep's ``log t`` trend are taken from
    :data:`~piezodesign.controllers.stability.CREEP_FROM_S` on; the perturbation and its rate
    from the residual after ``settle_s`` (:func:`hold_settle_s`, once the resonance is
    identified): what comes before is the plant's ringing after the step, and is discarded.

    Parameters
    ----------
    stage : Stage
        The stage, driven open loop (only its control period and voltage range are read).
    axis : int, optional
        0 (X) or 1 (Y).
    hold_V : float, optional
        The held voltage (V).
    duration_s : float, optional
        Length of the record (s), at least ``settle_s`` plus :data:`HOLD_JUDGED_S`.
    seed : int, optional
        Noise seed of the run.
    settle_s : float, optional
        When the residual starts to be judged (s); default ``CREEP_FROM_S`` (the resonance not
        yet known: the chirps' plausibility check reads that record).

    Returns
    -------
    HoldEstimates
    """
    dt = stage.control_period_s
    ramp_s = 0.01
    settle_s = CREEP_FROM_S if settle_s is None else max(float(number("settle_s", settle_s, nonneg=True)),
                                                         CREEP_FROM_S)
    duration_s = max(float(duration_s), settle_s + HOLD_JUDGED_S)

    def volt(t):
        v = np.minimum(np.asarray(t) / ramp_s, 1.0) * hold_V
        return np.where(np.arange(2)[None, :] == axis, v[:, None], 0.0)
    zeros = lambda t: np.zeros((np.asarray(t).size, 2))  # noqa: E731
    res = simulate(stage, None, Reference("hold", zeros, zeros, zeros, volt), duration_s, seed=seed)
    y = res.y_meas_um[:, axis]
    t = res.t_s
    sel = t >= CREEP_FROM_S
    noise = float(np.std(np.diff(y[sel])) / np.sqrt(2.0))
    n_s = max(int(round(0.005 / dt)), 1)
    ys = _smooth(y[sel], n_s)
    ts = _smooth(t[sel], n_s)
    A = np.column_stack([np.ones_like(ts), np.log10(ts)])
    coef, *_ = np.linalg.lstsq(A, ys, rcond=None)
    resid = ys - A @ coef
    # the step is the move from the rest before it (the record's first sample, at 0 V), not the held position:
    # as the held position it put small_noisy's creep at 39 % per decade (1.5 % on the stage; its hold sits
    # at 0.1 um, 3 um above its rest)
    step = float(abs(coef[0] - y[0]))
    judged = resid[ts >= settle_s]
    pert = float(max(np.max(np.abs(judged)) - noise / np.sqrt(n_s), 0.0))
    rate = float(np.max(np.abs(np.diff(_smooth(judged, n_s)))) / dt) if judged.size > n_s + 1 else 0.0
    return HoldEstimates(noise, float(abs(coef[1]) / max(step, 1e-12)), pert, rate, step)


def model_error_rate(identification, smooth_s=0.01):
    """How fast the hysteresis model's error grows per um/s of output motion, on the held-out record.

    ``kappa = max |d r / dt| / max |d y / dt|``, ``r = y - H(v)`` the model's residual,
    both smoothed over ``smooth_s``.

    Parameters
    ----------
    identification : IdentificationResult
        With its held-out record and the model's state before it.
    smooth_s : float, optional
        Smoothing window (s).

    Returns
    -------
    float
        ``kappa`` (dimensionless).
    """
    hold = identification.holdout
    model = identification.model
    dt = float(np.median(np.diff(hold.time_s)))
    state = identification.holdout_state
    pred = model.evaluate(np.asarray(hold.input, float), dt=dt,
                          state=None if state is None else np.array(state, float))
    r = np.asarray(hold.output, float) - pred
    n = max(int(round(smooth_s / dt)), 1)
    dr = np.abs(np.diff(_smooth(r, n))) / dt
    dy = np.abs(np.diff(_smooth(np.asarray(hold.output, float), n))) / dt
    return float(dr.max() / max(dy.max(), 1e-12))


def validation_approach_V(study):
    """Where validation starts the stage and the inverse from: the identification span's low end, below 0 V.

    The simulator starts a stage cycled over its whole amplifier range and back at 0 V, and the
    inverse at its model's falling state at 0 V.  The identification record starts at the span's
    low end (:func:`~piezodesign.study.experiments.identification_span_V`), reached from there; a
    model has no operator beyond the span, so where the span reaches below 0 V its falling state at
    0 V is a history it was never identified on (on ``slow_heavy_5k``, +-142.9 V of a +-200 V
    amplifier, the model's output there is 44.7 um against the stage's 17.8 um, and the inverse
    started 24 um off).  A fall from 0 V to the span's low end leaves every operator of the stage and
    of the model in its falling state there: the state the identification record starts from.  The
    validation's runs start from it (``simulate(approach_V=...)``); where the span starts at or above
    0 V the record starts on a rise from the rest, and the runs start at 0 V as before.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    (float, float) or None
        The voltages (V) of both axes, or None where the span does not reach below 0 V.
    """
    from piezodesign.study.experiments import identification_span_V
    lo = identification_span_V(study.stage)[0]
    return (lo, lo) if lo < 0.0 else None


def _task_signals(study, task, dt_s):
    """Reference of every axis over the measured part of a task, and the other axis' position."""
    from piezodesign.study.experiments import TASKS
    tk = TASKS[task]
    t = np.arange(0.0, tk.duration_s, dt_s)
    ref, vo = study.reference(task).sample(t)
    out = {}
    for i in range(2):
        if not np.all(np.isnan(vo[:, i])):
            continue
        j = 1 - i
        other = ref[:, j, 0]
        if not np.all(np.isnan(vo[:, j])):   # voltage-driven: through the identified model of that axis
            other = study.axes[j].identification.model.evaluate(np.nan_to_num(vo[:, j]), dt=dt_s)
        out[i] = (ref[:, i, 0], ref[:, i, 1], ref[:, i, 2], other, t)
    return out


def held_networks(gains, weights, zin):
    """What the sub-networks held at their offline fit (adaptation gain ``K = 0``) add to ``G_hat``.

    A held sub-network's Gaussians do not move (its bias still adapts with ``gamma_bias``
    and is lumped with the adapted networks), so the law subtracts a fixed function of
    its input from the residual input: its output along the task enters the residual's
    rate, and the sensor noise reaches it, through its slope, on the sub-networks fed by
    a measurement (the coupling one always, the others without ``reference_inputs``).

    Parameters
    ----------
    gains : SMCGains
        The gains certified (``K``, the sub-networks, ``reference_inputs``).
    weights : sequence of 4 ndarray
        The weights the law starts from (the offline fit), one row of ``L_k + 1`` per sub-network.
    zin : sequence of four ndarray
        The sub-networks' inputs along the task (m, c, k, co).

    Returns
    -------
    held_um : ndarray
        Their output along the task (um), bias excluded.
    noise_slope : float
        Largest slope (um per um) of a held sub-network fed by a measurement, where the task
        takes its input (a width either side: the sensor noise is far smaller than a width).
    """
    held = np.zeros(np.asarray(zin[0]).size)
    slope = 0.0
    for k, (net, w, z) in enumerate(zip(gains.nets, weights, zin)):
        if gains.K[k] != 0.0:
            continue
        w = np.asarray(w, float)
        held = held + net.output(z, w, bias=False)
        if k == 3 or not gains.reference_inputs:
            c = np.asarray(net.centres, float)
            z = np.asarray(z, float)       # where the task takes the input, a width either side
            n = int(np.ceil(20 * (np.ptp(z) / net.width + 2))) + 1
            grid = np.linspace(z.min() - net.width, z.max() + net.width, n)
            u = (grid[:, None] - c[None, :]) / net.width
            d = (-u / net.width * np.exp(-0.5 * u * u)) @ w[1:]
            slope = max(slope, float(np.max(np.abs(d))))
    return held, slope


def certify_study(study, tasks=None):
    """The certificate of every controlled axis on every task.

    Parameters
    ----------
    study : StudyDesign
        Its gains (designed, overridden or loaded) are the ones certified.
    tasks : sequence of str, optional
        Ids of :data:`~piezodesign.study.experiments.TASKS` (default all).

    Returns
    -------
    dict
        ``task -> {axis name: AxisCertificate}``.
    """
    from piezodesign.study.experiments import TASKS
    stage, spec = study.stage, study.spec
    dt = stage.control_period_s
    tasks = list(TASKS) if tasks is None else list(tasks)
    out = {}
    for task in tasks:
        sig = _task_signals(study, task, dt)
        out[task] = {}
        for i, (xd, xdd, xddd, other, t) in sig.items():
            a = study.axes[i]
            g = a.smc.gains
            w = 2 * np.pi * a.dynamics.natural_freq_Hz
            zeta = a.dynamics.damping_ratio
            norms = loop_norms(g, w_rad_s=w, zeta=zeta, dt_s=dt, delay_samples=stage.delay_samples,
                               gain=a.smc.gain)
            # the networks read x_d' and the other axis through their low-passes: eps along the task
            # is the fit's residual plus what the lag leaves of G (the filtered inputs' G against the true)
            zin = g.network_inputs((xddd, xdd, xd, other), dt)
            held, slope = held_networks(g, a.network_fit.weights, zin)
            G_id = identified_G(w, zeta, a.coupling_model)
            input_lag_um = float(np.max(np.abs(G_id(xddd, xdd, xd, other) - G_id(*zin))))
            rate = required_input_rate(xd, xdd, xddd, other, dt, w_rad_s=w, zeta=zeta,
                                       coupling_um=a.coupling_model, gain=a.smc.gain, held_um=held)
            m = a.measured
            p_rate = m["kappa"] * float(np.max(np.abs(xdd))) + m["hold"].perturbation_rate_um_per_s
            G_d = xddd / w ** 2 + 2 * zeta / w * xdd + xd - a.coupling_model(other)
            spec_um = spec.error_spec_um if spec.error_spec_um is not None else 0.01 * stage.travel_um
            out[task]["xy"[i]] = certify_axis(
                g, norms, axis="xy"[i], task=task, dt_s=dt, reference_rate_um_per_s=rate,
                p_rate_um_per_s=p_rate, noise_rms_um=m["hold"].noise_rms_um, held_noise_slope=slope,
                p_um=a.bound.perturbation.total_um, delta_eps_um=a.bound.delta_eps_um, input_lag_um=input_lag_um,
                required_input_max_um=float(np.max(np.abs(G_d)) / a.smc.gain + a.bound.perturbation.total_um),
                error_spec_um=spec_um, gm_min_dB=spec.gain_margin_dB, pm_min_deg=spec.phase_margin_deg,
                record_samples=t.size)
    return out


@dataclass(frozen=True)
class AxisObservation:
    """What one simulated run shows on one axis, beside the certificate's estimates.

    Parameters
    ----------
    measured_max_error_um : float
        Largest true position error after the settle time (um).
    measured_max_s_um_per_s : float
        Largest ``|S|`` after the settle time (um/s).
    n_judged : int
        Samples judged (after the settle time).
    p_observed_um : float
        Largest ``|P(t)|``: what drove the plant minus what the law commanded (um).
    delta_eps_observed_um : float
        Largest ``|eps(t)|``: the true ``G`` on the reference's (with ``reference_inputs``,
        else the trajectory's) inputs minus ``W*^T sigma`` on what the networks read of them,
        through their low-passes (um).
    """

    measured_max_error_um: float
    measured_max_s_um_per_s: float
    n_judged: int
    p_observed_um: float
    delta_eps_observed_um: float


def observe(study, result, axis, settle_s):
    """Read the true stage of a simulated run: largest error, ``|S|``, ``|P(t)|`` and ``|eps(t)|``.

    Parameters
    ----------
    study : StudyDesign
        The design whose SMC+RBF ran.
    result : SimulationResult
        The run (SMC+RBF, with ``S`` and ``u`` logged).
    axis : int
        0 (X) or 1 (Y).
    settle_s : float
        Samples before this are not judged (s).

    Returns
    -------
    AxisObservation
    """
    true = study.stage._true()      # the simulator's door: validation only, never the design
    name = "xy"[axis]
    j = 1 - axis
    dt = result.t_s[1] - result.t_s[0]
    ax = true.axes[axis]
    w_t = np.sqrt(ax.stiffness_N_per_m / ax.mass_kg)
    zeta_t = ax.damping_N_s_per_m / (2 * np.sqrt(ax.stiffness_N_per_m * ax.mass_kg))
    x = result.x_um[:, axis]
    xdot = np.gradient(x, dt)
    xddot = np.gradient(xdot, dt)
    coupling = true.coupling_um(axis, result.x_um[:, j])
    F = xddot / w_t ** 2 + 2 * zeta_t / w_t * xdot + x - coupling     # what drove the axis
    u = result.signal(f"u_{name}")
    d = int(true.delay_samples)
    u_del = np.r_[np.full(d, u[0]), u[:u.size - d]] if d else u
    P = F - u_del
    g = study.axes[axis].smc.gains
    lam = g.lambda_per_s
    ref = result.ref_um[:, axis]
    de = xdot - ref[:, 1]
    if g.reference_inputs:
        # the networks see (xdd_d, xd_dot, x_d): eps is the true G at those inputs; G(x) - G(x_d), linear
        # in (e, de), is the plant's own response to the error, in the sampled loop the bound is built on
        # (smc_loop).  At x it would count the tracking error itself as approximation error (it did: on
        # the default stage |eps| at x was the largest |e| to within 0.01 um, at the inputs 0.01-0.03 um)
        G_true = ref[:, 2] / w_t ** 2 + 2 * zeta_t / w_t * ref[:, 1] + ref[:, 0] - coupling
    else:
        G_true = (ref[:, 2] - lam * de) / w_t ** 2 + 2 * zeta_t / w_t * xdot + x - coupling
    W = study.axes[axis].network_fit.weights
    zin = g.network_inputs((ref[:, 2], ref[:, 1], ref[:, 0], result.y_meas_um[:, j]), dt)   # as the law read them
    G_star = sum(n.output(z, wk) for n, z, wk in zip(g.nets, zin, W))
    keep = result.t_s >= settle_s
    e = result.error_um[keep, axis]
    S = result.signal(f"S_{name}")[keep]
    return AxisObservation(float(np.max(np.abs(e))), float(np.max(np.abs(S))), int(keep.sum()),
                           float(np.max(np.abs(P[keep]))), float(np.max(np.abs((G_true - G_star)[keep]))))


def judge_entry(cert, obs):
    """The certificate of one axis on one task beside what the run observed, judged.

    Holds when every condition holds, the measured error stays within the bound and
    ``|S|`` within the band on every judged sample, and the observed ``|P|`` and
    ``delta_eps`` stay within their estimates; None (not judged) when no sample was judged.
    A certificate without a bound fails: the bound and the band are None, with
    ``bound_reason`` saying why, and the measurements cannot be within them.

    Parameters
    ----------
    cert : AxisCertificate
    obs : AxisObservation

    Returns
    -------
    dict
        JSON-ready: the bounds, the measurements, their ratio, the estimates and what was
        observed, the failing conditions by name, ``ok`` (conditions and observations) and
        ``bound_holds`` (the observations alone: the bound and the estimates held).  Every
        figure that does not exist or is not finite is None.
    """
    from piezodesign.controllers.stability import combine_ok
    judged = [c.ok for c in cert.conditions]
    failed = [c.name for c in cert.conditions if not c.ok]
    seen = []
    def within(x, bound):
        return bound is not None and x <= bound
    if obs.n_judged == 0:
        seen.append(None)
    else:
        for ok, what in ((within(obs.measured_max_error_um, cert.error_bound_um), "measured error within the bound"),
                         (within(obs.measured_max_s_um_per_s, cert.s_bound_um_per_s), "|S| within the band"),
                         (obs.p_observed_um <= cert.p_estimated_um, "observed |P| within the estimate"),
                         (obs.delta_eps_observed_um <= cert.delta_eps_estimated_um,
                          "observed delta_eps within the estimate")):
            seen.append(bool(ok))
            if not ok:
                failed.append(f"{cert.axis}: {what}")
    ratio = (cert.error_bound_um / obs.measured_max_error_um
             if cert.error_bound_um is not None and 0 < obs.measured_max_error_um else None)
    return {"ok": combine_ok(judged + seen), "bound_holds": combine_ok(seen), "task": cert.task,
            "error_bound_um": cert.error_bound_um, "s_bound_um_per_s": cert.s_bound_um_per_s,
            "bound_reason": cert.bound_reason,
            "measured_max_error_um": finite_or_none(obs.measured_max_error_um),
            "measured_max_s_um_per_s": finite_or_none(obs.measured_max_s_um_per_s),
            "bound_over_measured": finite_or_none(ratio),
            "n_judged": obs.n_judged, "p_estimated_um": cert.p_estimated_um,
            "p_observed_um": finite_or_none(obs.p_observed_um),
            "delta_eps_estimated_um": cert.delta_eps_estimated_um,
            "delta_eps_observed_um": finite_or_none(obs.delta_eps_observed_um), "failed": failed,
            "conditions": [json_check(c) for c in cert.conditions], "parts": json_parts(cert.parts)}


def diverged_entry(cert, message):
    """The entry of an axis whose run diverged: it fails, with the certificate's numbers.

    Parameters
    ----------
    cert : AxisCertificate
    message : str
        What the simulator said.

    Returns
    -------
    dict
        As :func:`judge_entry`, the measurements None (the run has none), ``ok`` False.
    """
    inf = float("inf")
    e = judge_entry(cert, AxisObservation(inf, inf, 1, inf, inf))
    e["failed"] = e["failed"] + [f"{cert.axis}: the run diverged: {message}"]
    e["ok"] = False
    return e


def with_gains(study, gains):
    """The study with other SMC gains, every condition and margin recomputed for them.

    Parameters
    ----------
    study : StudyDesign
    gains : sequence of two SMCGains
        The gains of X and Y (overridden, or read from a user's artefact).

    Returns
    -------
    StudyDesign
        Its axes carry the new gains, the stability conditions checked on them
        (:func:`~piezodesign.controllers.stability.check_design`) and the margins and
        pole radius of their sampled loop (not those of the gains they replace).
    """
    import dataclasses
    from piezodesign.controllers.stability import check_design
    stage = study.stage
    axes = []
    for i, (a, g) in enumerate(zip(study.axes, gains)):
        w = 2 * np.pi * a.dynamics.natural_freq_Hz
        norms = loop_norms(g, w_rad_s=w, zeta=a.dynamics.damping_ratio, dt_s=stage.control_period_s,
                           delay_samples=stage.delay_samples, gain=a.smc.gain)
        smc = dataclasses.replace(a.smc, gains=g, gain_margin_dB=norms.gain_margin_dB,
                                  phase_margin_deg=norms.phase_margin_deg, max_pole_radius=norms.max_pole_radius)
        bound = check_design(g, a.bound.perturbation, a.bound.delta_eps_um, a.visited, w_rad_s=w,
                             zeta=a.dynamics.damping_ratio, dt_s=stage.control_period_s,
                             delay_samples=stage.delay_samples, axis="xy"[i], gain=a.smc.gain)
        axes.append(dataclasses.replace(a, smc=smc, bound=bound))
    return dataclasses.replace(study, axes=tuple(axes))

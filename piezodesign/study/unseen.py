"""Runs the design has not seen: steps, a band-limited random reference, the tracking frequency
response and the noise-to-position response of each controller, designed on the nominal stage.

Every measurement is taken on the nonlinear simulation (:func:`piezodesign.stage.simulate.simulate`,
the true position, not the measured one) and, where the controller has a linear model, set beside
its linear prediction (python-control, the identified nominal axis with its delay):

* **steps** of 1, 10 and 100 um on each axis, centred on the operating point (the middle of the
  usable range: the travel, cut to what the identified models reach over the amplifier range), the
  other axis held there.  The sliding-mode law reads the reference's velocity and acceleration, so
  the step is a minimum-jerk transition (:func:`smooth_step`, position, velocity and acceleration
  exact) lasting one period of the identified resonance; every controller gets the same one.  A step
  that does not fit the usable range is scaled to 90 % of it and the result says so.  Measured:
  rise time 10-90 %, overshoot, settling time to 1 % of the step (:func:`step_metrics`), from the
  start of the transition;
* a **band-limited random reference** (:func:`random_reference`): a Gaussian random-phase multisine
  on a 2 Hz grid up to a tenth of the lowest identified resonance, RMS 2 % of the usable range
  (less where a quarter of what fits about a centre is smaller), independent on the two axes,
  seeded; never seen by the design.  It runs twice, the same draw about the operating point and
  about the centre of the paper's references (:func:`design_centre_um`): SMC+RBF's networks
  cover the stage's reachable travel (they once covered only the references' positions, and
  tracked about 6x worse at mid-travel), and the two runs show what leaving the references costs;
* the **tracking frequency response** (:func:`stepped_sine`): one run per axis of sines stepped
  over a log grid, each held for a settling part and a measured part, the complex gain fitted on
  the measured part (:func:`sine_gain`), the -3 dB bandwidth read off it (:func:`bandwidth_3dB`);
* the **noise-to-position** response: the RMS of the true position due to sensor noise alone,
  the difference of two runs holding the operating point on the stage without its perturbation,
  one with the stage's sensor noise and one without (same everything else), beside
  ``sigma ||T||_2`` of the linear complementary sensitivity (:func:`noise_rms_linear_um`).

Numerics only (no drawing): :func:`run_unseen` returns :class:`UnseenResult`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from piezodesign.errors import ConfigError, SimulationError
from piezodesign.stage.simulate import Reference, simulate

__all__ = ["STEP_AMPLITUDES_UM", "SETTLE_BAND_FRACTION", "StepMetrics", "step_metrics", "step_levels", "smooth_step",
           "random_reference", "stepped_sine", "sine_gain", "bandwidth_3dB", "noise_rms_linear_um",
           "pid_tracking_tf", "pid_noise_tf", "smc_noise_tf", "smc_alone_tracking_response",
           "usable_range_um", "design_centre_um", "sine_settle_s", "response_at", "UnseenResult", "run_unseen"]

#: The step amplitudes asked for (um).
STEP_AMPLITUDES_UM = (1.0, 10.0, 100.0)
#: Settling band, a fraction of the step.
SETTLE_BAND_FRACTION = 0.01
#: A response follows a step when its own step is within this share of the reference's; otherwise
#: rise, overshoot and settling are not read (they would describe a drift, not a step).
STEP_FOLLOWS = (0.5, 1.5)
#: Step runs: the hold before the step (the controller settles on the operating point from its start,
#: which on the default stage takes SMC+RBF about 20 ms) and the run length (s).
STEP_T0_S, STEP_DURATION_S = 0.05, 0.2
#: Random reference: RMS as a fraction of the usable range, grid (Hz), band top as a fraction of
#: the lowest identified resonance, run length (one period of the grid) and unmeasured start (s).
RANDOM_RMS_FRACTION, RANDOM_DF_HZ, RANDOM_BAND_FRACTION = 0.02, 2.0, 0.1
RANDOM_DURATION_S, RANDOM_SETTLE_S = 0.7, 0.2
#: Frequency response: sine amplitude (um), grid (Hz, log), cycles and least time per part.
SINE_AMPLITUDE_UM = 1.0
SINE_F_MIN_HZ, SINE_POINTS = 20.0, 11
SINE_SETTLE_CYCLES, SINE_MEASURE_CYCLES, SINE_MIN_PART_S = 2, 3, 0.01
#: Frequency response: the settling part of each sine lasts at least this many time constants of
#: the least damped identified resonance (a velocity step of the reference rings it), at most
#: ``SINE_SETTLE_MAX_S``.
SINE_SETTLE_TIME_CONSTANTS, SINE_SETTLE_MAX_S = 5.0, 0.2
#: Frequency response: the hold at the operating point before the first sine (s).
SINE_LEAD_S = 0.05
#: Noise-to-position runs: length and unmeasured start (s).
NOISE_DURATION_S, NOISE_SETTLE_S = 0.25, 0.1


# ---------------------------------------------------------------- step metrics
@dataclass(frozen=True)
class StepMetrics:
    """The step response measured on one run.

    Parameters
    ----------
    rise_s : float or None
        10-90 % rise time (s); None when 90 % is never reached.
    overshoot_pct : float or None
        Largest excursion past the final value, % of the step (0 without one); None when not read.
    settling_s : float or None
        Time from the step's start until the response stays within the band (s); None when
        it is outside the band at the end of the run.
    """

    rise_s: float | None
    overshoot_pct: float | None
    settling_s: float | None

    def to_dict(self):
        """Plain numbers (None where a time was not reached).

        Returns
        -------
        dict
        """
        return dataclasses.asdict(self)


def _first_crossing(t, y, level, start):
    """First time after index ``start`` where ``y`` reaches ``level`` (rising), interpolated; None if never."""
    above = np.flatnonzero(y[start:] >= level)
    if above.size == 0:
        return None
    k = start + int(above[0])
    if k == 0 or y[k - 1] >= level:
        return float(t[k])
    return float(t[k - 1] + (level - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1]))


def step_metrics(t_s, x_um, x0_um, x1_um, t0_s, band_fraction=SETTLE_BAND_FRACTION):
    """Rise time 10-90 %, overshoot and settling time of a step response.

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Times (s), increasing.
    x_um : ndarray, shape (N,)
        The response.
    x0_um, x1_um : float
        The levels before and after the step: the response's own (:func:`step_levels`, the
        classic definitions) or the reference's.
    t0_s : float
        When the step starts; times are measured from it.
    band_fraction : float
        Settling band, a fraction of ``|x1 - x0|``.

    Returns
    -------
    StepMetrics

    Raises
    ------
    ConfigError
        For a zero step, arrays of different lengths or a start outside the run.
    """
    t = np.asarray(t_s, float)
    x = np.asarray(x_um, float)
    if t.shape != x.shape or t.ndim != 1:
        raise ConfigError(f"t_s and x_um must be 1-d of one length, got {t.shape} and {x.shape}")
    amp = float(x1_um - x0_um)
    if amp == 0.0:
        raise ConfigError("a step needs x1_um != x0_um")
    if not t[0] <= t0_s < t[-1]:
        raise ConfigError(f"t0_s = {t0_s} is outside the run [{t[0]}, {t[-1]}]")
    y = (x - x0_um) / amp                     # normalised: 0 before, 1 after
    start = int(np.searchsorted(t, t0_s))
    t10 = _first_crossing(t, y, 0.1, start)
    t90 = _first_crossing(t, y, 0.9, start)
    rise = None if t10 is None or t90 is None else t90 - t10
    overshoot = max(0.0, float(np.max(y[start:]) - 1.0)) * 100.0
    outside = np.flatnonzero(np.abs(y[start:] - 1.0) > band_fraction)
    if outside.size == 0:
        settling = 0.0
    elif start + outside[-1] == t.size - 1:
        settling = None
    else:
        k = start + int(outside[-1])          # last sample outside; the band is entered between k and k + 1
        e0, e1 = abs(y[k] - 1.0), abs(y[k + 1] - 1.0)
        frac = (e0 - band_fraction) / (e0 - e1) if e0 != e1 else 1.0
        settling = float(t[k] + frac * (t[k + 1] - t[k]) - t0_s)
    return StepMetrics(rise, overshoot, settling)


def step_levels(t_s, x_um, t0_s, before_s=0.01, tail_fraction=0.1):
    """The response's own levels: its mean over ``before_s`` before the step and over the last
    ``tail_fraction`` of the run (the initial and final values of the classic step definitions).

    Parameters
    ----------
    t_s, x_um : ndarray
    t0_s : float
    before_s, tail_fraction : float

    Returns
    -------
    (float, float)
    """
    t = np.asarray(t_s, float)
    x = np.asarray(x_um, float)
    pre = (t >= t0_s - before_s) & (t < t0_s)
    tail = t >= t[-1] - tail_fraction * (t[-1] - t[0])
    return float(np.mean(x[pre])), float(np.mean(x[tail]))


# ---------------------------------------------------------------- references
def _const_pair(op_um):
    op = np.asarray(op_um, float)
    return lambda t: np.tile(op, (np.size(t), 1))


def smooth_step(op_um, axis, amplitude_um, t0_s, transition_s):
    """A minimum-jerk step of ``amplitude_um`` on one axis, centred on the operating point.

    The axis moves from ``op - A/2`` to ``op + A/2`` along ``10 s^3 - 15 s^4 + 6 s^5``,
    ``s = (t - t0) / transition_s``, with its exact velocity and acceleration; the other
    axis holds at its operating point.

    Parameters
    ----------
    op_um : (float, float)
        The operating point of both axes.
    axis : int
        0 (X) or 1 (Y).
    amplitude_um : float
        The step (signed).
    t0_s, transition_s : float
        Start and length of the transition (s).

    Returns
    -------
    Reference
    """
    op = np.asarray(op_um, float)
    A, T = float(amplitude_um), float(transition_s)
    if not T > 0:
        raise ConfigError(f"transition_s must be positive, got {transition_s!r}")

    def parts(t):
        s = np.clip((np.asarray(t, float) - t0_s) / T, 0.0, 1.0)
        inside = (s > 0.0) & (s < 1.0)
        p = s ** 3 * (10 - 15 * s + 6 * s * s)
        v = np.where(inside, 30 * s * s * (1 - s) ** 2 / T, 0.0)
        a = np.where(inside, 60 * s * (1 - s) * (1 - 2 * s) / T ** 2, 0.0)
        return p, v, a

    def make(k):
        def f(t):
            out = np.zeros((np.size(t), 2)) if k else np.tile(op, (np.size(t), 1))
            out[:, axis] += A * (parts(t)[k] - (0.5 if k == 0 else 0.0))
            return out
        return f

    return Reference("smooth_step", make(0), make(1), make(2), None,
                     f"{'xy'[axis]}: minimum-jerk step of {A:g} um about {op[axis]:g} um over {T * 1e3:.3g} ms"
                     f" from t = {t0_s:g} s")


def random_reference(op_um, rms_um, f_max_Hz, seed, *, df_Hz=RANDOM_DF_HZ):
    """A band-limited Gaussian random reference on both axes: a random-phase multisine.

    ``x_i(t) = op_i + sum_k a_ik cos(2 pi f_k t) + b_ik sin(2 pi f_k t)`` over ``f_k = k df``
    up to ``f_max_Hz``, ``a, b`` independent normal (the spectrum of white noise through an ideal
    low-pass, periodic in ``1/df``), scaled to ``rms_um`` per axis; velocity and acceleration exact.

    Parameters
    ----------
    op_um : (float, float)
        Mean position per axis.
    rms_um : float
        RMS about the mean, per axis.
    f_max_Hz : float
        Top of the band.
    seed : int
    df_Hz : float
        Grid spacing (the lowest frequency).

    Returns
    -------
    Reference
    """
    if not f_max_Hz >= df_Hz:
        raise ConfigError(f"f_max_Hz = {f_max_Hz} must be at least df_Hz = {df_Hz}")
    f = np.arange(1, int(np.floor(f_max_Hz / df_Hz)) + 1) * df_Hz
    w = 2 * np.pi * f
    rng = np.random.default_rng(seed)
    ab = rng.standard_normal((2, 2, f.size))           # (axis, cos/sin, k)
    scale = rms_um / np.sqrt(0.5 * np.sum(ab ** 2, axis=(1, 2)))
    ab = ab * scale[:, None, None]
    op = np.asarray(op_um, float)

    memo = {}

    def deriv(k):
        def g(t):
            return _multisine_table(memo, t, w, ab, op)[k]
        return g

    return Reference("random", deriv(0), deriv(1), deriv(2), None,
                     f"band-limited random, {f.size} sines {df_Hz:g}-{f[-1]:g} Hz, RMS {rms_um:.3g} um per axis,"
                     f" about ({op[0]:g}, {op[1]:g}) um, seed {seed}")


def _multisine_table(memo, t, w, ab, op):
    """Position, velocity and acceleration of the multisine at ``t``, once per time array (the simulator asks thrice)."""
    t = np.asarray(t, float)
    key = (t.size, float(t[0]), float(t[-1])) if t.size else (0, 0.0, 0.0)
    if memo.get("key") != key:
        ph = np.outer(t, w)
        c, s = np.cos(ph), np.sin(ph)
        pos = np.stack([c @ ab[i, 0] + s @ ab[i, 1] for i in range(2)], axis=1) + op
        vel = np.stack([(-s * w) @ ab[i, 0] + (c * w) @ ab[i, 1] for i in range(2)], axis=1)
        acc = np.stack([(-c * w * w) @ ab[i, 0] + (-s * w * w) @ ab[i, 1] for i in range(2)], axis=1)
        memo.update(key=key, value=(pos, vel, acc))
    return memo["value"]


def stepped_sine(op_um, axis, amplitude_um, freqs_Hz, *, settle_cycles=SINE_SETTLE_CYCLES,
                 measure_cycles=SINE_MEASURE_CYCLES, min_part_s=SINE_MIN_PART_S, lead_s=SINE_LEAD_S,
                 min_settle_s=0.0):
    """Sines stepped over ``freqs_Hz`` on one axis in one reference, each held to settle then measured.

    The axis first holds the operating point for ``lead_s`` (the controller settles from its
    start); part ``k`` then lasts ``settle + measure``, each a whole number of cycles (at least
    ``settle_cycles``, resp. ``measure_cycles``, and at least ``min_part_s``; the settling part at
    least ``min_settle_s``); each part starts at
    phase 0, so the position is continuous (the velocity steps) and the measured part starts at
    phase 0 too.

    Parameters
    ----------
    op_um : (float, float)
    axis : int
    amplitude_um : float
    freqs_Hz : sequence of float
    settle_cycles, measure_cycles : int
    min_part_s : float
        Least length of each part (s).
    lead_s : float
        The hold before the first sine (s).
    min_settle_s : float
        Least settling part (s): a few time constants of the slowest transient, which a
        velocity step of the reference excites (the lightly damped resonance).

    Returns
    -------
    ref : Reference
    parts : list of (f_Hz, t_measure_start_s, t_measure_end_s)
    duration_s : float
    """
    op = np.asarray(op_um, float)
    starts, ends, parts = [], [], []
    t = float(lead_s)
    for fk in freqs_Hz:
        settle = max(settle_cycles, int(np.ceil(max(min_part_s, min_settle_s) * fk))) / fk
        n_meas = max(measure_cycles, int(np.ceil(min_part_s * fk)))
        starts.append(t)
        parts.append((float(fk), t + settle, t + settle + n_meas / fk))
        t += settle + n_meas / fk
        ends.append(t)
    starts, ends = np.array(starts), np.array(ends)
    fr = np.asarray(freqs_Hz, float)
    A = float(amplitude_um)

    def seg(tt):
        tt = np.asarray(tt, float)
        k = np.clip(np.searchsorted(ends, tt, side="right"), 0, fr.size - 1)
        w = 2 * np.pi * fr[k]
        return w, w * (tt - starts[k]), tt >= starts[0]

    def make(kind):
        def g(tt):
            w, ph, on = seg(tt)
            val = on * (A * np.sin(ph), A * w * np.cos(ph), -A * w * w * np.sin(ph))[kind]
            out = np.zeros((np.size(tt), 2)) if kind else np.tile(op, (np.size(tt), 1))
            out[:, axis] += val
            return out
        return g

    ref = Reference("stepped_sine", make(0), make(1), make(2), None,
                    f"{'xy'[axis]}: sines of {A:g} um about {op[axis]:g} um, {fr[0]:g}-{fr[-1]:g} Hz")
    return ref, parts, float(t)


def sine_gain(t_s, x_um, f_Hz, t_start_s, t_end_s, amplitude_um):
    """The complex gain of a response to ``amplitude_um sin(2 pi f (t - t_part))``, by least squares.

    Fits ``a sin + b cos`` of ``2 pi f (t - t_start)`` plus a straight line (a loop that holds
    its point loosely drifts, and a drift read as a sine would be a gain) on ``[t_start, t_end)``
    and returns ``(a + j b) / amplitude``: the reference must be at phase 0 at ``t_start``.

    Parameters
    ----------
    t_s, x_um : ndarray
    f_Hz, t_start_s, t_end_s, amplitude_um : float

    Returns
    -------
    complex
    """
    t = np.asarray(t_s, float)
    sel = (t >= t_start_s - 1e-12) & (t < t_end_s - 1e-12)
    ph = 2 * np.pi * f_Hz * (t[sel] - t_start_s)
    tau = t[sel] - t_start_s
    M = np.column_stack([np.sin(ph), np.cos(ph), np.ones(ph.size), tau])
    coef, *_ = np.linalg.lstsq(M, np.asarray(x_um, float)[sel], rcond=None)
    return complex(coef[0], coef[1]) / amplitude_um


def bandwidth_3dB(freqs_Hz, magnitude):
    """The first frequency where ``|T|`` falls below -3 dB (``1/sqrt 2``), interpolated in log-log.

    Parameters
    ----------
    freqs_Hz : ndarray
        Increasing frequencies.
    magnitude : ndarray
        ``|T|`` at them (absolute).

    Returns
    -------
    (float or None, str)
        The bandwidth and ``"ok"``; None with ``"above"`` when ``|T|`` never falls below -3 dB on
        the grid, or ``"below"`` when it is below at the first frequency already.
    """
    f = np.asarray(freqs_Hz, float)
    m = np.asarray(magnitude, float)
    level = 1.0 / np.sqrt(2.0)
    below = np.flatnonzero(m < level)
    if below.size == 0:
        return None, "above"
    k = int(below[0])
    if k == 0:
        return None, "below"
    l0, l1 = np.log(m[k - 1]), np.log(m[k])
    frac = (np.log(level) - l0) / (l1 - l0)
    return float(np.exp(np.log(f[k - 1]) + frac * (np.log(f[k]) - np.log(f[k - 1])))), "ok"


# ---------------------------------------------------------------- linear predictions
def _filter_tf(gains, dt_s):
    import control
    f = gains.resonance_filter
    if f is None:
        return control.tf([1.0], [1.0], dt_s)
    return control.tf(*f.discrete(dt_s), dt_s)


def pid_tracking_tf(gains, plant, dt_s):
    """``x / x_d = P (1 + C F) / (1 + P C F)`` of the PD/PI kernel: feedforward ``x_d`` plus ``C`` on the filtered error.

    Parameters
    ----------
    gains : PIDGains
        With its resonance filter ``F`` (on the error, as the kernel runs it).
    plant : control.TransferFunction
        The discrete compensated axis with its delay (``tuning.loop_plant``).
    dt_s : float

    Returns
    -------
    control.TransferFunction
    """
    from piezodesign.controllers.tuning import pid_tf
    CF = pid_tf(gains, dt_s) * _filter_tf(gains, dt_s)
    return plant * (1 + CF) / (1 + plant * CF)


def pid_noise_tf(gains, plant, dt_s):
    """``T = P C F / (1 + P C F)``: the true position is ``-T`` times the sensor noise.

    Parameters
    ----------
    gains : PIDGains
    plant : control.TransferFunction
    dt_s : float

    Returns
    -------
    control.TransferFunction
    """
    import control
    from piezodesign.controllers.tuning import pid_tf
    return control.feedback(plant * pid_tf(gains, dt_s) * _filter_tf(gains, dt_s), 1)


def smc_noise_tf(loop):
    """``T = L / (1 + L)`` of a sliding-mode loop (:func:`~piezodesign.controllers.smc_design.smc_loop`).

    Parameters
    ----------
    loop : control.TransferFunction

    Returns
    -------
    control.TransferFunction
    """
    import control
    return control.feedback(loop, 1)


def smc_alone_tracking_response(f_Hz, loop, plant, eta, lam, dt_s, resonance_filter=None):
    """``x / x_d`` of the sliding-mode law without networks: ``u = -eta F S``, ``S = (D y - xd') + lam (y - x_d)``.

    The reference's velocity is exact (``j w x_d``), so the response is
    ``P eta F (j w + lam) / (1 + L)`` at ``z = exp(j w T)``, ``L`` the loop of
    :func:`~piezodesign.controllers.smc_design.smc_loop` with ``K_I = 0``.

    Parameters
    ----------
    f_Hz : ndarray
    loop, plant : control.TransferFunction
        ``L`` and the discrete plant with its delay.
    eta, lam : float
        Linear reaching gain (s) and surface gain (1/s).
    dt_s : float
    resonance_filter : ResonanceFilter, optional

    Returns
    -------
    ndarray of complex
    """
    w = 2 * np.pi * np.asarray(f_Hz, float)
    z = np.exp(1j * w * dt_s)
    F = 1.0 if resonance_filter is None else _polyval_tf(resonance_filter.discrete(dt_s), z)
    P = _polyval_tf((plant.num[0][0], plant.den[0][0]), z)
    L = _polyval_tf((loop.num[0][0], loop.den[0][0]), z)
    return P * eta * F * (1j * w + lam) / (1 + L)


def _polyval_tf(nd, z):
    return np.polyval(np.ravel(np.asarray(nd[0], float)), z) / np.polyval(np.ravel(np.asarray(nd[1], float)), z)


def response_at(tf, f_Hz):
    """A discrete transfer function at ``exp(j 2 pi f T)``.

    Parameters
    ----------
    tf : control.TransferFunction
    f_Hz : ndarray

    Returns
    -------
    ndarray of complex
    """
    z = np.exp(2j * np.pi * np.asarray(f_Hz, float) * tf.dt)
    return _polyval_tf((tf.num[0][0], tf.den[0][0]), z)


def noise_rms_linear_um(tf, sigma_um, n_samples=1 << 16):
    """``sigma ||T||_2``: the RMS output of a stable discrete ``T`` driven by white noise of RMS ``sigma``.

    From the impulse response (``scipy.signal.lfilter`` on a unit pulse), ``n_samples`` long.

    Parameters
    ----------
    tf : control.TransferFunction
        Discrete, stable.
    sigma_um : float
    n_samples : int

    Returns
    -------
    float

    Raises
    ------
    ConfigError
        When ``T`` is unstable or its impulse response has not decayed within ``n_samples``.
    """
    import scipy.signal
    num = np.trim_zeros(np.ravel(np.asarray(tf.num[0][0], float)), "f")
    den = np.trim_zeros(np.ravel(np.asarray(tf.den[0][0], float)), "f")
    if np.max(np.abs(np.roots(den)), initial=0.0) >= 1.0:
        raise ConfigError("noise_rms_linear_um: T is unstable")
    num = np.concatenate([np.zeros(den.size - num.size), num])   # powers of z^-1 from here
    pulse = np.zeros(int(n_samples))
    pulse[0] = 1.0
    h = scipy.signal.lfilter(num, den, pulse)
    tail = float(np.sum(h[-h.size // 8:] ** 2))
    total = float(np.sum(h ** 2))
    if tail > 1e-9 * total:
        raise ConfigError("noise_rms_linear_um: the impulse response has not decayed; raise n_samples")
    return float(sigma_um * np.sqrt(total))


# ---------------------------------------------------------------- the study
def usable_range_um(study):
    """The positions both axes can hold: the travel, cut to what the identified models reach.

    Each identified model is driven from 0 V (falling branch) to the amplifier's low end, up to
    its high end and back; the range is the largest low and the smallest high of the two axes,
    inside ``[0, travel]``.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    (float, float)
    """
    st = study.stage
    lows, highs = [0.0], [float(st.travel_um)]
    for m in study.models:
        v = np.r_[np.linspace(0.0, st.v_min_V, 200), np.linspace(st.v_min_V, st.v_max_V, 1000)]
        y = m.evaluate(v, state=m.initial_state(0.0, "falling"), dt=1e-3)
        lows.append(float(np.min(y)))
        highs.append(float(np.max(y)))
    return max(lows), min(highs)


def sine_settle_s(study):
    """The least settling part of each stepped sine: :data:`SINE_SETTLE_TIME_CONSTANTS` time constants
    ``1 / (zeta w_n)`` of the least damped identified resonance, at most :data:`SINE_SETTLE_MAX_S`.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    float
    """
    tau = max(1.0 / (2 * np.pi * a.dynamics.natural_freq_Hz * max(a.dynamics.damping_ratio, 1e-4))
              for a in study.axes)
    return float(min(SINE_SETTLE_TIME_CONSTANTS * tau, SINE_SETTLE_MAX_S))


def design_centre_um(study):
    """The centre of the positions the design saw: the middle of the paper's references over both axes.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    float
    """
    from piezodesign.study.experiments import TASKS
    t = np.linspace(0.0, 2 * np.pi, 2001)
    lo, hi = np.inf, -np.inf
    for task in TASKS.values():
        ref, v = task.reference().sample(t)
        for i in range(2):
            if np.all(np.isnan(v[:, i])):        # a controlled axis
                lo, hi = min(lo, float(np.min(ref[:, i, 0]))), max(hi, float(np.max(ref[:, i, 0])))
    return 0.5 * (lo + hi)


@dataclass
class UnseenResult:
    """What :func:`run_unseen` measured; ``to_dict`` holds every number, the other fields what the pages draw.

    Parameters
    ----------
    metrics : dict
        Plain JSON values (layout in ``reports/metrics_schema.md``, key ``unseen``).
    step_runs : dict
        ``(label, axis name, amplitude index) -> SimulationResult``.
    random_runs : dict
        ``(centre, label) -> SimulationResult``, centre ``"operating_point"`` or ``"design_centre"``.
    curves : dict
        ``label -> axis name -> {"f_Hz", "measured", "f_linear_Hz", "linear"}`` (complex arrays;
        ``linear`` None without a linear model).
    """

    metrics: dict
    step_runs: dict = field(default_factory=dict)
    random_runs: dict = field(default_factory=dict)
    curves: dict = field(default_factory=dict)


def _linear_models(study, label, axis):
    """``(tracking, noise T, what)`` of one controller's axis: tracking a TF, a callable of f, or None."""
    from piezodesign.controllers.robust import corner_axes
    from piezodesign.controllers.smc_design import smc_loop
    from piezodesign.controllers.tuning import loop_plant
    a = study.axes[axis]
    st = study.stage
    dt = st.control_period_s
    w = 2 * np.pi * a.dynamics.natural_freq_Hz
    zeta = a.dynamics.damping_ratio
    if label in ("PD", "PI"):
        res = getattr(a, label.lower())
        corner = corner_axes(w, zeta, a.gain, st.delay_samples, None)[0]   # the gain the comparators were tuned for
        P = loop_plant(corner.plant_tf(), dt_s=dt, delay_samples=st.delay_samples)
        g = res.gains
        return (pid_tracking_tf(g, P, dt), pid_noise_tf(g, P, dt),
                "P (1 + C F) / (1 + P C F) on the identified axis (gain, f_n, zeta) with its delay")
    if label in ("SMC+RBF", "SMC alone"):
        g = a.smc.gains
        if not g.boundary_layer_um_per_s > 0:
            return None, None, "no linear model (sgn(S), no boundary layer)"
        eta = g.eta1_s + g.eta2_um / g.boundary_layer_um_per_s
        K_I = a.smc.K_I_per_s if label == "SMC+RBF" else 0.0
        L = smc_loop(w, zeta, dt, st.delay_samples, g.lambda_per_s, eta, K_I, g.velocity_filter_s, a.smc.gain,
                     g.resonance_filter)
        if label == "SMC+RBF":
            return (None, smc_noise_tf(L), "noise: smc_loop with the networks lumped into the integrator K_I;"
                    " tracking: no linear model (the networks' feedforward of the reference is nonlinear)")
        import control
        plant = loop_plant(control.tf([a.smc.gain * w * w], [1.0, 2 * zeta * w, w * w]), dt_s=dt,
                           delay_samples=st.delay_samples)
        track = lambda f: smc_alone_tracking_response(f, L, plant, eta, g.lambda_per_s, dt,  # noqa: E731
                                                      g.resonance_filter)
        return track, smc_noise_tf(L), ("P eta F (j w + lambda) / (1 + L), L = smc_loop with K_I = 0 and the"
                                        " boundary layer linear")
    return None, None, "no linear model (the paper's gains: sgn(S), no boundary layer)"


def _run_entry(res, stage, settle_s=0.0):
    """Per controlled axis: the simulator's metrics plus the time at a range limit and at the slew limit."""
    m = res.metrics(settle_s)
    sel = res.t_s >= settle_s
    dv_slew = stage.slew_V_per_s * stage.control_period_s
    out = {}
    for i, name in enumerate("xy"):
        if name not in m:
            continue
        va = res.v_applied_V[sel, i]
        tol = 1e-9 * max(1.0, abs(stage.v_max_V), abs(stage.v_min_V))
        out[name] = {**m[name],
                     "saturated_fraction": float(np.mean((va <= stage.v_min_V + tol) | (va >= stage.v_max_V - tol))),
                     "slew_limited_fraction": float(np.mean(np.abs(np.diff(va)) >= dv_slew * (1 - 1e-9)))
                     if va.size > 1 else 0.0}
    return out


def run_unseen(study, labels=None, seed=0, operating_point_um=None):
    """Every controller of the comparison, designed on the nominal stage, on runs its design has not seen.

    Parameters
    ----------
    study : StudyDesign
    labels : sequence of str, optional
        Controller labels (default the registry's, in order).
    seed : int
        Seed of the sensor noise and of the random reference.
    operating_point_um : float, optional
        The centre of every run (both axes); default the middle of :func:`usable_range_um`.

    Returns
    -------
    UnseenResult
    """
    from piezodesign.study import registry
    labels = registry.LABELS if labels is None else tuple(labels)
    stage = study.stage
    dt = stage.control_period_s
    lo, hi = usable_range_um(study)
    op = 0.5 * (lo + hi) if operating_point_um is None else float(operating_point_um)
    span = 2 * min(op - lo, hi - op)          # what fits about the operating point
    f_n = min(a.dynamics.natural_freq_Hz for a in study.axes)
    transition = 1.0 / f_n
    amps, scaled = [], []
    for A in STEP_AMPLITUDES_UM:
        fits = A <= 0.9 * span
        amps.append(A if fits else 0.9 * span)
        scaled.append(not fits)
    ref_t = np.arange(int(round(STEP_DURATION_S / dt))) * dt
    probe = smooth_step((op, op), 0, 1.0, STEP_T0_S, transition).position(ref_t)[:, 0]
    ref_metrics = step_metrics(ref_t, probe, op - 0.5, op + 0.5, STEP_T0_S)   # the reference's own
    out = {"operating_point_um": op, "usable_range_um": [lo, hi],
           "usable_range": "the travel cut to the outputs of the identified models over the amplifier range",
           "controllers": list(labels)}
    steps = {"transition_s": transition, "t0_s": STEP_T0_S, "duration_s": STEP_DURATION_S,
             "band_fraction": SETTLE_BAND_FRACTION,
             "requested_um": list(STEP_AMPLITUDES_UM), "amplitudes_um": amps, "scaled": scaled,
             "reference_rise_s": ref_metrics.rise_s, "reference_settling_s": ref_metrics.settling_s,
             "shape": "minimum-jerk transition (position, velocity and acceleration exact) lasting one period"
                      " of the lowest identified resonance, centred on the operating point; the other axis holds",
             "controllers": {}}
    result = UnseenResult(out)
    for label in labels:
        per = {}
        for i, name in enumerate("xy"):
            entries = []
            for k, A in enumerate(amps):
                ref = smooth_step((op, op), i, A, STEP_T0_S, transition)
                ctrl = registry.build(study, [label])[label]
                try:
                    res = simulate(stage, ctrl, ref, STEP_DURATION_S, seed=seed)
                except SimulationError as exc:
                    entries.append({"amplitude_um": A, "status": "diverged", "error": str(exc)})
                    continue
                x0, x1 = step_levels(res.t_s, res.x_um[:, i], STEP_T0_S)
                follows = bool(STEP_FOLLOWS[0] <= (x1 - x0) / A <= STEP_FOLLOWS[1])
                sm = (step_metrics(res.t_s, res.x_um[:, i], x0, x1, STEP_T0_S) if follows
                      else StepMetrics(None, None, None))
                run = _run_entry(res, stage, STEP_T0_S)[name]
                entries.append({"amplitude_um": A, "status": "ok", "follows": follows, **sm.to_dict(),
                                "response_step_um": x1 - x0, "initial_error_um": x0 - (op - 0.5 * A),
                                "final_error_um": x1 - (op + 0.5 * A),
                                "max_dv_V": run["max_dv_V"], "saturated_fraction": run["saturated_fraction"],
                                "slew_limited_fraction": run["slew_limited_fraction"]})
                result.step_runs[label, name, k] = res
            per[name] = entries
        steps["controllers"][label] = per
    out["steps"] = steps

    # the band-limited random reference: about the operating point, and about the centre of the
    # positions the design saw (the paper's references), with the same RMS and the same draw
    centre = design_centre_um(study)
    rms = min(RANDOM_RMS_FRACTION * span, 0.25 * 2 * min(op - lo, hi - op), 0.25 * max(min(centre - lo, hi - centre), 0.0))
    f_top = RANDOM_BAND_FRACTION * f_n
    rnd = {"rms_um": rms, "f_max_Hz": float(np.floor(f_top / RANDOM_DF_HZ) * RANDOM_DF_HZ), "df_Hz": RANDOM_DF_HZ,
           "duration_s": RANDOM_DURATION_S, "settle_s": RANDOM_SETTLE_S, "seed": seed + 700,
           "design_centre_um": centre, "centres": {}}
    for where, c in (("operating_point", op), ("design_centre", centre)):
        rref = random_reference((c, c), rms, f_top, seed + 700)
        per = {"centre_um": c, "description": rref.description, "controllers": {}}
        for label in labels:
            ctrl = registry.build(study, [label])[label]
            try:
                res = simulate(stage, ctrl, rref, RANDOM_DURATION_S, seed=seed)
            except SimulationError as exc:
                per["controllers"][label] = {"status": "diverged", "error": str(exc), "axes": {}}
                continue
            result.random_runs[where, label] = res
            per["controllers"][label] = {"status": "ok", "axes": _run_entry(res, stage, RANDOM_SETTLE_S)}
        rnd["centres"][where] = per
    out["random"] = rnd

    # the tracking frequency response, and the noise-to-position response
    f_max = 0.2 / dt
    freqs = np.geomspace(SINE_F_MIN_HZ, f_max, SINE_POINTS)
    f_lin = np.geomspace(SINE_F_MIN_HZ / 2, 0.49 / dt, 600)
    settle_s = sine_settle_s(study)
    fr = {"amplitude_um": SINE_AMPLITUDE_UM, "f_Hz": [float(f) for f in freqs],
          "method": (f"stepped sines of {SINE_AMPLITUDE_UM:g} um about the operating point, one run per axis;"
                     f" each held at least {SINE_SETTLE_CYCLES} cycles and {settle_s * 1e3:.3g} ms"
                     f" ({SINE_SETTLE_TIME_CONSTANTS:g} time constants of the least damped identified resonance)"
                     f" to settle, then a sine plus a straight line fitted over at least {SINE_MEASURE_CYCLES}"
                     f" whole cycles and {SINE_MIN_PART_S * 1e3:g} ms"), "settle_s": settle_s, "controllers": {}}
    quiet_stage = stage.without("perturbation")
    silent_stage = quiet_stage.without("noise")
    sigma = float(stage.noise_rms_um)
    nz = {"sensor_noise_rms_um": sigma, "duration_s": NOISE_DURATION_S, "settle_s": NOISE_SETTLE_S,
          "method": "RMS of x(with noise) - x(without noise), two runs holding the operating point on the stage"
                    " without its perturbation, same seed and controller design", "controllers": {}}
    hold = Reference("hold", _const_pair((op, op)), _const_pair((0.0, 0.0)), _const_pair((0.0, 0.0)), None,
                     f"hold at ({op:g}, {op:g}) um")
    for label in labels:
        fr_c, nz_c, result.curves[label] = {}, {}, {}
        for i, name in enumerate("xy"):
            track, noise_tf, what = _linear_models(study, label, i)
            lin = None
            if track is not None:
                lin = track(f_lin) if callable(track) and not hasattr(track, "num") else response_at(track, f_lin)
            entry = {"linear_model": what,
                     "bandwidth_linear_Hz": None, "bandwidth_linear_status": "no linear model"}
            if lin is not None:
                entry["bandwidth_linear_Hz"], entry["bandwidth_linear_status"] = bandwidth_3dB(f_lin, np.abs(lin))
                entry["peak_linear_dB"] = float(20 * np.log10(np.max(np.abs(lin))))
            ref, parts, dur = stepped_sine((op, op), i, SINE_AMPLITUDE_UM, freqs, min_settle_s=settle_s)
            ctrl = registry.build(study, [label])[label]
            try:
                res = simulate(stage, ctrl, ref, dur, seed=seed)
            except SimulationError as exc:
                entry.update(status="diverged", error=str(exc))
                fr_c[name] = entry
                continue
            H = np.array([sine_gain(res.t_s, res.x_um[:, i], f, ta, tb, SINE_AMPLITUDE_UM) for f, ta, tb in parts])
            bw, why = bandwidth_3dB(freqs, np.abs(H))
            entry.update(status="ok", bandwidth_Hz=bw, bandwidth_status=why,
                         magnitude_dB=[float(20 * np.log10(abs(h))) for h in H],
                         phase_deg=[float(np.degrees(np.angle(h))) for h in H],
                         peak_dB=float(20 * np.log10(np.max(np.abs(H)))))
            fr_c[name] = entry
            result.curves[label][name] = {"f_Hz": freqs, "measured": H, "f_linear_Hz": f_lin, "linear": lin}
            # noise to position
            ne = {"linear_rms_um": None, "linear_model": what if noise_tf is not None else "no linear model"}
            if noise_tf is not None:
                try:
                    ne["linear_rms_um"] = noise_rms_linear_um(noise_tf, sigma)
                except ConfigError as exc:
                    ne["linear_model"] = f"{what}: {exc}"
            nz_c[name] = ne
        fr["controllers"][label] = fr_c
        runs = []
        try:
            for st in (quiet_stage, silent_stage):
                ctrl = registry.build(study, [label])[label]
                runs.append(simulate(st, ctrl, hold, NOISE_DURATION_S, seed=seed))
        except SimulationError as exc:
            nz["controllers"][label] = {"status": "diverged", "error": str(exc), "axes": nz_c}
            continue
        sel = runs[0].t_s >= NOISE_SETTLE_S
        for i, name in enumerate("xy"):
            d = runs[0].x_um[sel, i] - runs[1].x_um[sel, i]
            nz_c.setdefault(name, {"linear_rms_um": None, "linear_model": "no linear model"})
            nz_c[name]["rms_um"] = float(np.sqrt(np.mean(d ** 2)))
            nz_c[name]["measured_noise_rms_um"] = float(np.std(runs[0].y_meas_um[sel, i] - runs[0].x_um[sel, i]))
            nz_c[name]["slew_limited_fraction"] = _run_entry(runs[0], quiet_stage, NOISE_SETTLE_S)[name][
                "slew_limited_fraction"]
        nz["controllers"][label] = {"status": "ok", "axes": nz_c}
    out["frequency_response"] = fr
    out["noise"] = nz
    return result

"""What every identification layer shares: one training problem, the rate factors, the error measure.

Everything is fitted in normalised units (input divided by its training range, output
shifted and divided by its training range) and converted back, so the solvers see
well-scaled numbers.  All errors are reported in percent of the output range of the data
set they are measured on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from piezodesign.errors import DataError
from piezodesign.hysteresis.model import PrandtlIshlinskii

__all__ = ["model_error", "default_thresholds", "Problem", "Rate"]


def model_error(model, measurement, lag_samples=0, initial_history="relaxed", *,
                warmup_samples=0):
    """Output error of a model on a measurement.

    The model is driven by ``input[:N - lag]`` and compared with ``output[lag:]`` (the
    sensor responds `lag_samples` samples after the input), starting from
    ``model.initial_state(input[0], initial_history)``.

    Parameters
    ----------
    model : PrandtlIshlinskii
        The model.
    measurement : Measurement
        The record it is compared with.
    lag_samples : int
        Samples between an input and the sensor's response to it.
    initial_history : str
        One of :data:`~piezodesign.hysteresis.model.INITIAL_HISTORIES`.
    warmup_samples : int
        Leading samples of the residual left out of the figures (the model still runs
        through them).

    Returns
    -------
    rms_pct, max_pct : float
        RMS and largest absolute error in percent of the range of the compared output.
    residual : ndarray, shape (N - lag,)
        Model minus measurement, warm-up samples included.

    Raises
    ------
    DataError
        If the lag or the warm-up leaves nothing to compare, or the compared output is
        constant.
    """
    v, y = aligned(measurement, lag_samples)
    if not 0 <= warmup_samples < len(y) - 1:
        raise DataError(f"{measurement.source}: warm-up of {warmup_samples} samples leaves "
                        f"nothing of {len(y)} to compare")
    residual = model.evaluate(v, dt=1.0 / measurement.sample_rate_Hz,
                              history=initial_history) - y
    rms_pct, max_pct = error_pct(residual[warmup_samples:], y[warmup_samples:],
                                 measurement.source)
    return rms_pct, max_pct, residual


def error_pct(residual, y, source):
    """RMS and largest absolute `residual` in percent of the range of `y`.

    Parameters
    ----------
    residual, y : ndarray
        Model minus measurement, and the measurement, over the compared samples.
    source : str
        Named in the error message.

    Returns
    -------
    rms_pct, max_pct : float
        The two figures.

    Raises
    ------
    DataError
        If `y` is constant.
    """
    span = float(np.ptp(y))
    if span == 0:
        raise DataError(f"{source}: output is constant over the compared samples")
    return (100 * float(np.sqrt(np.mean(residual ** 2))) / span,
            100 * float(np.max(np.abs(residual))) / span)


def aligned(measurement, lag):
    """Input and output of a record paired by the sensor lag.

    Parameters
    ----------
    measurement : Measurement
        The record.
    lag : int
        Output sample ``k`` responds to input sample ``k - lag``.

    Returns
    -------
    v, y : ndarray
        ``input[:N - lag]`` and ``output[lag:]``.

    Raises
    ------
    DataError
        If `lag` is not an int in ``[0, N // 2)``.
    """
    n = len(measurement.input)
    if not (isinstance(lag, (int, np.integer)) and not isinstance(lag, bool)
            and 0 <= lag < n // 2):
        raise DataError(f"{measurement.source}: lag_samples must be an int in "
                        f"[0, {n // 2 - 1}], got {lag!r}")
    return (np.ascontiguousarray(measurement.input[:n - lag], dtype=float),
            np.ascontiguousarray(measurement.output[lag:], dtype=float))


def default_thresholds(v, n_operators):
    """Thresholds ``r_i = i/n * (max v - min v) / 2``, ``i = 0..n-1``.

    Evenly spread below half the input range, so that every operator switches within
    a full-range cycle; ``r_0 = 0`` is the linear term.

    Parameters
    ----------
    v : array_like
        The training input.
    n_operators : int
        Number of thresholds.

    Returns
    -------
    ndarray, shape (n_operators,)
        The thresholds, input units.
    """
    return np.arange(n_operators) / n_operators * np.ptp(v) / 2


def check_measurement(meas, role):
    """Check that `meas` is a usable record.

    Parameters
    ----------
    meas : Measurement
        The record.
    role : str
        ``"train"`` or ``"holdout"``, for the messages.

    Raises
    ------
    DataError
        If it is not a Measurement, has non-finite or constant data or a bad sample rate.
    """
    for name in ("input", "output", "sample_rate_Hz", "source"):
        if not hasattr(meas, name):
            raise DataError(f"{role}: expected a Measurement, got {type(meas).__name__}")
    v, y = np.asarray(meas.input, dtype=float), np.asarray(meas.output, dtype=float)
    if v.ndim != 1 or v.shape != y.shape:
        raise DataError(f"{meas.source}: input and output must be 1-D of one length")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(y))):
        raise DataError(f"{meas.source}: {role} data holds non-finite values")
    if not (math.isfinite(meas.sample_rate_Hz) and meas.sample_rate_Hz > 0):
        raise DataError(f"{meas.source}: sample rate must be positive, got {meas.sample_rate_Hz!r}")
    if np.ptp(v) == 0 or np.ptp(y) == 0:
        raise DataError(f"{meas.source}: {role} input or output is constant: nothing to fit")


@dataclass(frozen=True)
class Problem:
    """One training set at one lag and initial history, with its fixed fit settings.

    Parameters
    ----------
    train : Measurement
        The training record.
    lag : int
        Samples between an input and the sensor's response.
    history : str
        Initial history of the training record.
    dt : float
        Sample time, s.
    warm : int
        Leading compared samples left out of the residual (the model runs through them).
    V : float
        Input scale (training input range).
    y_lo, Y : float
        Output shift and scale (training output minimum and range).
    n_deadzones : int
        Dead-zones of the model.
    min_slope_n : float
        Smallest loading slope, normalised units.
    min_deadzone_slope : float
        Smallest slope of the dead-zone curve and its inverse.
    solver : str
        Conic solver of the weight QP.
    """

    train: object
    lag: int
    history: str
    dt: float
    warm: int
    V: float
    y_lo: float
    Y: float
    n_deadzones: int
    min_slope_n: float
    min_deadzone_slope: float
    solver: str

    def __post_init__(self):
        v, y = aligned(self.train, self.lag)
        object.__setattr__(self, "v", v)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "yn", (y - self.y_lo) / self.Y)

    def error(self, model):
        """Training error of a model.

        Parameters
        ----------
        model : PrandtlIshlinskii
            The model.

        Returns
        -------
        rms_pct, max_pct : float
            Over the compared samples after the warm-up, % of their output range.
        """
        return model_error(model, self.train, self.lag, self.history,
                           warmup_samples=self.warm)[:2]

    def residual(self, model):
        """Model minus measurement over every aligned sample, the warm-up included.

        Parameters
        ----------
        model : PrandtlIshlinskii
            The model compared with the training output.

        Returns
        -------
        ndarray, shape (N - lag,)
            The residual, output units.
        """
        return model.evaluate(self.v, dt=self.dt, history=self.history) - self.y


@dataclass(frozen=True)
class Rate:
    """Rate dependence of the weights: factor ``1 + a min(|rho|, rate_max)``.

    Parameters
    ----------
    a : float
        Rate gain, s/V; 0 for a rate-independent model.
    rate_max : float
        Largest rate used in the factor, V/s.
    tau : float
        Time constant of the rate filter, s.
    """

    a: float = 0.0
    rate_max: float = math.inf
    tau: float = 1e-3

    def factors(self, v, dt):
        """Weight factor per sample, as the model kernel computes it.

        Parameters
        ----------
        v, dt : ndarray, float
            Input signal and sample time (s), as for :func:`filtered_rate`.

        Returns
        -------
        ndarray, shape (len(v),)
            ``1 + a min(|rho_{k-1}|, rate_max)``.
        """
        if self.a == 0.0:
            return np.ones(len(v))
        rho = filtered_rate(v, dt, self.tau)
        prev = np.concatenate([[0.0], np.abs(rho[:-1])])
        return 1.0 + self.a * np.minimum(prev, self.rate_max)

    def extremes(self):
        """The smallest and largest weight factor.

        Returns
        -------
        tuple of float
            ``(1,)`` without rate dependence, else ``(1, 1 + a rate_max)``.
        """
        return (1.0,) if self.a == 0.0 else (1.0, 1.0 + self.a * self.rate_max)


def filtered_rate(v, dt, tau):
    """The low-pass filtered input rate of the model kernel after each sample.

    Parameters
    ----------
    v : ndarray
        Input signal.
    dt : float
        Sample time, s.
    tau : float
        Filter time constant, s.

    Returns
    -------
    ndarray
        Filtered rate, input units per second.
    """
    u = np.diff(v, prepend=v[0]) / dt
    alpha = dt / (tau + dt)
    return lfilter([alpha], [1.0, alpha - 1.0], u)


def initial_play_state(r, v0, history):
    """Initial play states and their derivatives with respect to the thresholds.

    Parameters
    ----------
    r : ndarray
        Thresholds.
    v0 : float
        First input sample.
    history : str
        One of :data:`~piezodesign.hysteresis.model.INITIAL_HISTORIES`.

    Returns
    -------
    p, s : ndarray
        Play states and their threshold derivatives.
    """
    p = PrandtlIshlinskii(r, np.ones(r.size)).initial_state(v0, history)[:r.size]
    if history == "relaxed":
        s = np.zeros(r.size)
    elif history == "rising":
        s = -np.ones(r.size)
    elif history == "falling":
        s = np.ones(r.size)
    else:  # virgin: clamped from 0 on one side or the other, or at 0
        s = np.where(v0 - r > 0, -1.0, np.where(v0 + r < 0, 1.0, 0.0))
    return p, s


def to_model(prob, r, wn, cn, dn, gn, rate):
    """Model from normalised parameters.

    Parameters
    ----------
    prob : Problem
        Gives the scales.
    r : ndarray
        Thresholds, input units.
    wn, cn, dn, gn : array_like
        Normalised weights, offset, dead-zone thresholds and dead-zone weights.
    rate : Rate
        Rate dependence.

    Returns
    -------
    PrandtlIshlinskii
        The model in the data's units.
    """
    return PrandtlIshlinskii(
        thresholds=r, weights=np.asarray(wn) * prob.Y / prob.V,
        deadzone_thresholds=np.asarray(dn) * prob.Y, deadzone_weights=gn,
        offset=prob.y_lo + prob.Y * cn, rate_gain_s_per_V=rate.a,
        rate_max_V_per_s=rate.rate_max, rate_time_constant_s=rate.tau)

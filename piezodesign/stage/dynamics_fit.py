"""Identification of one axis' linear dynamics from a small-signal chirp or step.

The model is the second-order axis of Eq. (3) seen from its input::

    y(s) = gain * w^2 / (s^2 + 2 zeta w s + w^2) * u(s) + offset

with ``u`` the input (um-equivalent, or volts times ``input_gain``) and ``y`` the
measured position.  The fit runs in two stages:

1. a discrete second-order ARX least-squares fit
   ``y_k = a_1 y_{k-1} + a_2 y_{k-2} + b_1 u_{k-1} + b_2 u_{k-2} + c``, whose poles,
   mapped to continuous time by ``s = ln(z) / dt``, give the starting gain, natural
   frequency and damping ratio (biased by sensor noise: equation error);
2. a refinement by :func:`scipy.optimize.least_squares` of the *output* error of the
   exact zero-order-hold model over the whole record (unbiased under white sensor noise),
   with the offset and the two initial output deviations as extra parameters, so a record
   need not start exactly at rest.

Given the moving mass (or the static stiffness), :meth:`DynamicsFit.mck` turns the modal
figures into ``m, c, k`` (``k = m w^2``, ``c = 2 zeta w m``).

:func:`excite_stage` produces such a record from a simulated stage, open loop, around an
operating voltage.  Use a stage without hysteresis and creep to identify the linear part
alone: the 10 ms creep lag and the hysteresis' minor loops are not second-order dynamics
and bias the gain (by up to the creep's total drift, 7.5 % on the default stage).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from piezodesign.checks import number
from piezodesign.errors import ConfigError, DataError

__all__ = ["DynamicsFit", "fit_dynamics", "arx_fit", "excite_stage", "MIN_SAMPLES"]

#: Fewest samples a fit accepts.
MIN_SAMPLES = 50


@dataclass(frozen=True)
class DynamicsFit:
    """A second-order fit of one axis.

    Parameters
    ----------
    gain : float
        Static gain from (scaled) input to output (output units per input unit).
    natural_freq_Hz, damping_ratio : float
        Undamped natural frequency (Hz) and damping ratio of the fitted model.
    fit_rms_pct : float
        RMS output error of the fitted model, in percent of the output's range.
    n_samples : int
        Samples of the record fitted.
    offset : float
        Output offset (output units): ``y = offset + gain * u`` at rest.
    dt_s : float
        Sample time of the record (s).
    delay_samples : int
        Input delay assumed (or chosen) by the fit.
    input_gain : float
        Factor applied to the input before fitting.
    initial : tuple
        ``(gain, natural_freq_Hz, damping_ratio)`` of the ARX start.
    initial_rms_pct : float
        Output error of the ARX start, as ``fit_rms_pct``.
    """

    gain: float
    natural_freq_Hz: float
    damping_ratio: float
    fit_rms_pct: float
    n_samples: int
    offset: float = 0.0
    dt_s: float = float("nan")
    delay_samples: int = 0
    input_gain: float = 1.0
    initial: tuple = ()
    initial_rms_pct: float = float("nan")

    @property
    def omega_rad_s(self):
        return 2 * np.pi * self.natural_freq_Hz

    def poles(self):
        """Continuous poles ``-zeta w +- j w sqrt(1 - zeta^2)`` (rad/s).

        Returns
        -------
        ndarray of two complex
        """
        w, z = self.omega_rad_s, self.damping_ratio
        return np.roots([1.0, 2 * z * w, w * w])

    def as_tf(self):
        """The fitted model as a python-control ``TransferFunction`` (without the offset).

        Returns
        -------
        control.TransferFunction
            ``gain w^2 / (s^2 + 2 zeta w s + w^2)``, continuous time.
        """
        import control
        w, z = self.omega_rad_s, self.damping_ratio
        return control.tf([self.gain * w * w], [1.0, 2 * z * w, w * w], name="fit")

    def mck(self, mass_kg=None, stiffness_N_per_m=None):
        """``(m, c, k)`` given the moving mass or the static stiffness (exactly one).

        ``k = m w^2`` and ``c = 2 zeta w m``; with the stiffness, ``m = k / w^2``.

        Parameters
        ----------
        mass_kg : float, optional
            Moving mass (kg).
        stiffness_N_per_m : float, optional
            Static stiffness (N/m).

        Returns
        -------
        (float, float, float)
            ``m`` (kg), ``c`` (N s/m), ``k`` (N/m).

        Raises
        ------
        ConfigError
            If neither or both are given, or the one given is not positive and finite.
        """
        if (mass_kg is None) == (stiffness_N_per_m is None):
            raise ConfigError("give exactly one of mass_kg and stiffness_N_per_m")
        w = self.omega_rad_s
        if mass_kg is not None:
            m = _positive("mass_kg", mass_kg)
        else:
            m = _positive("stiffness_N_per_m", stiffness_N_per_m) / (w * w)
        return m, 2 * self.damping_ratio * w * m, m * w * w

    def to_axis(self, hysteresis, *, mass_kg=None, stiffness_N_per_m=None, name="x"):
        """A :class:`~piezodesign.stage.plant.Axis` with the fitted dynamics.

        Parameters
        ----------
        hysteresis : PrandtlIshlinskii
            The axis' hysteresis (V to um).
        mass_kg, stiffness_N_per_m : float, optional
            Exactly one, as for :meth:`mck`.
        name : str, optional
            Axis name.

        Returns
        -------
        Axis
            ``m, c, k`` from :meth:`mck`.

        Raises
        ------
        ConfigError
            As :meth:`mck`.
        """
        from piezodesign.stage.plant import Axis
        m, c, k = self.mck(mass_kg, stiffness_N_per_m)
        return Axis(m, c, k, hysteresis, name)

    def predict(self, u):
        """Model output for the input ``u``, starting at rest at ``u[0]``.

        Parameters
        ----------
        u : array_like
            Input samples, unscaled (as given to :func:`fit_dynamics`).

        Returns
        -------
        ndarray
            The model's output, with the fitted delay, gain and offset.

        Raises
        ------
        DataError
            If ``u`` is not a 1-D array of finite numbers.
        """
        u = _vector("u", u)
        ud = _delayed(self.input_gain * u, self.delay_samples)
        return _simulate(ud, self.gain, self.omega_rad_s, self.damping_ratio, self.offset,
                         0.0, 0.0, self.dt_s)


def _positive(name, x):
    if isinstance(x, bool) or not np.isfinite(x) or not x > 0:
        raise ConfigError(f"{name} must be positive and finite, got {x!r}")
    return float(x)


def _vector(name, x):
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise DataError(f"{name} must be an array of numbers") from None
    if a.ndim != 1:
        raise DataError(f"{name} must be one-dimensional, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise DataError(f"{name}[{bad[0]}] is {float(a[bad[0]])!r}: samples must be finite")
    return a


def _delayed(u, d):
    """``u`` delayed by ``d`` samples, the first value held before the start."""
    if d == 0:
        return u
    return np.concatenate([np.full(d, u[0]), u[:-d]])


def _zoh(w, z, dt):
    """Numerator and denominator (in z^-1) of the ZOH-discretised ``w^2/(s^2+2 z w s+w^2)``."""
    A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    M = np.zeros((3, 3))
    M[:2, :2] = A * dt
    M[1, 2] = w * w * dt
    E = scipy.linalg.expm(M)
    a11, a12, a21, a22 = E[0, 0], E[0, 1], E[1, 0], E[1, 1]
    b1, b2 = E[0, 2], E[1, 2]
    num = np.array([0.0, b1, a12 * b2 - a22 * b1])
    den = np.array([1.0, -(a11 + a22), a11 * a22 - a12 * a21])
    return num, den


def _simulate(ud, gain, w, z, offset, e1, e2, dt):
    """Output for the (delayed, scaled) input ``ud``: at rest at ``ud[0]`` plus an
    initial deviation given by the two previous outputs ``e1 = y_{-1}``, ``e2 = y_{-2}``
    (relative to rest, in input units)."""
    num, den = _zoh(w, z, dt)
    zi = scipy.signal.lfiltic(num, den, [e1, e2], [0.0, 0.0])
    dev, _ = scipy.signal.lfilter(num, den, ud - ud[0], zi=zi)
    return offset + gain * (ud[0] + dev)


def _check(u, y, dt_s, input_gain, delay_samples):
    u = _vector("u", u)
    y = _vector("y", y)
    if u.size != y.size:
        raise DataError(f"u has {u.size} samples but y has {y.size}")
    if u.size < MIN_SAMPLES:
        raise DataError(f"{u.size} samples are too few for a fit (at least {MIN_SAMPLES})")
    if isinstance(dt_s, bool) or not (np.isfinite(dt_s) and dt_s > 0):
        raise DataError(f"dt_s must be positive and finite, got {dt_s!r}")
    if isinstance(input_gain, bool) or not (np.isfinite(input_gain) and input_gain != 0):
        raise DataError(f"input_gain must be finite and non-zero, got {input_gain!r}")
    if np.ptp(u) <= 1e-12 * max(1.0, float(np.max(np.abs(u)))):
        raise DataError("u does not vary: no excitation to identify dynamics from")
    if np.ptp(y) <= 1e-12 * max(1.0, float(np.max(np.abs(y)))):
        raise DataError("y does not vary: the output does not respond to the excitation")
    if delay_samples != "auto":
        if isinstance(delay_samples, bool) or not isinstance(delay_samples, (int, np.integer)) \
                or not 0 <= delay_samples < u.size // 4:
            raise DataError(f"delay_samples must be 'auto' or an integer in [0, {u.size // 4}),"
                            f" got {delay_samples!r}")
    return u, y, float(dt_s), float(input_gain)


def _modal_from_poles(zp, dt):
    """``(w, zeta)`` from the discrete poles, or None if they describe no stable 2nd-order axis."""
    if np.any(np.abs(zp) >= 1.0) or np.any(np.abs(zp) == 0.0):
        return None
    if np.all(np.abs(zp.imag) > 0):
        s = np.log(zp[0].astype(complex)) / dt
        w = abs(s)
        return float(w), float(-s.real / w)
    if np.all(zp.real > 0):  # two real poles: over-damped
        s1, s2 = np.log(zp.real) / dt
        w = np.sqrt(s1 * s2)
        return float(w), float(-(s1 + s2) / (2 * w))
    return None


def arx_fit(u, y, dt_s):
    """Second-order ARX least squares (step 1 of the fit, equation error).

    Parameters
    ----------
    u, y : ndarray
        Input and output samples, 1-D, of one length, both varying.
    dt_s : float
        Sample time (s).

    Returns
    -------
    (float, float or None, float or None, float)
        ``(gain, w_rad_s, zeta, offset)``; ``w_rad_s`` and ``zeta`` are None when the
        discrete poles describe no stable second-order axis.
    """
    su, sy = np.std(u), np.std(y)
    uc, yc = (u - u.mean()) / su, (y - y.mean()) / sy
    Phi = np.column_stack([yc[1:-1], yc[:-2], uc[1:-1], uc[:-2], np.ones(u.size - 2)])
    theta, *_ = np.linalg.lstsq(Phi, yc[2:], rcond=None)
    a1, a2, b1, b2, c = theta
    den = 1.0 - a1 - a2
    gain = (b1 + b2) / den * sy / su if den != 0 else float("nan")
    modal = _modal_from_poles(np.roots([1.0, -a1, -a2]), dt_s)
    w, z = modal if modal is not None else (None, None)
    offset = y.mean() - gain * u.mean() + c * sy / den if den != 0 else y.mean()
    return gain, w, z, offset


def _refine(ud, y, dt, start, initial=(0.0, 0.0)):
    span = np.ptp(y)
    gain0, w0, z0, off0 = start
    nyq = np.pi / dt
    w_lo = 2 * np.pi / (ud.size * dt)  # one cycle over the record

    def resid(p):
        gain, lw, z, off, e1, e2 = p
        return (_simulate(ud, gain, np.exp(lw), z, off, e1, e2, dt) - y) / span

    x0 = np.array([gain0, np.log(np.clip(w0, w_lo * 1.01, nyq * 0.99)),
                   np.clip(z0, 1e-4, 20.0), off0, *initial])
    lo = [-np.inf, np.log(w_lo), 1e-5, -np.inf, -np.inf, -np.inf]
    hi = [np.inf, np.log(nyq), 50.0, np.inf, np.inf, np.inf]
    sol = scipy.optimize.least_squares(resid, x0, bounds=(lo, hi), x_scale="jac",
                                       xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
    return sol.x, float(np.sqrt(np.mean(sol.fun ** 2)) * 100.0)


def _start(ud, y, dt):
    """ARX start; if its poles are unusable, the best of a coarse frequency grid."""
    gain, w, z, off = arx_fit(ud, y, dt)
    if w is None or not np.isfinite(gain):
        span = np.ptp(y)
        gain = np.ptp(y) / np.ptp(ud) if not np.isfinite(gain) else gain
        best = None
        for wg in np.geomspace(2 * np.pi / (ud.size * dt) * 2, np.pi / dt * 0.5, 25):
            r = _simulate(ud, gain, wg, 0.1, y[0] - gain * ud[0], 0.0, 0.0, dt) - y
            cost = np.mean(r ** 2) / span ** 2
            if best is None or cost < best[0]:
                best = (cost, wg)
        w, z, off = best[1], 0.1, y[0] - gain * ud[0]
    return gain, w, z, off


#: The start grid (:func:`_grid_start`): natural frequencies (log-spaced from two cycles over the
#: record to a quarter of the sample rate), damping ratios, and the rate it is evaluated at (the
#: record decimated to at most this many samples per second; the refinement runs at the full rate).
GRID_N_FREQ, GRID_ZETAS, GRID_RATE_HZ = 36, (0.003, 0.01, 0.03, 0.1, 0.3, 1.0), 10e3
#: The grid's start is refined when its own output error is below the refined ARX fit's, and
#: replaces it when the refined error is below this share of the ARX one's (a fit the ARX start
#: already finds is kept as it is).
GRID_BETTER = 0.99


def _grid_start(ud, y, dt):
    """The best start over a grid of ``(w, zeta)``, each with the gain, offset and initial deviation
    fitted by linear least squares on the record (decimated to :data:`GRID_RATE_HZ`).

    The ARX start (equation error) fails on a lightly damped resonance sampled far above it (a
    100 Hz, zeta 0.005 axis at 50 kHz: poles within 1e-4 of z = 1, the fit comes out overdamped
    at a kHz): the grid does not depend on it.

    Returns ``((gain, w, zeta, offset), (e1, e2), rms_pct)`` in :func:`_refine`'s terms, or None
    when no grid point fits (a degenerate record).
    """
    q = max(1, int(np.floor(1.0 / (GRID_RATE_HZ * dt))))
    x, yq, dtq = ud[::q] - ud[0], y[::q], dt * q
    if x.size < MIN_SAMPLES:
        return None
    zeros = np.zeros_like(x)
    best = None
    for w in np.geomspace(2 * 2 * np.pi / (ud.size * dt), 0.5 * np.pi / dtq, GRID_N_FREQ):
        for z in GRID_ZETAS:
            num, den = _zoh(w, z, dtq)
            cols = [np.ones_like(x), scipy.signal.lfilter(num, den, x)]
            for e in ([1.0, 0.0], [0.0, 1.0]):       # the free responses of the two initial outputs
                cols.append(scipy.signal.lfilter(num, den, zeros, zi=scipy.signal.lfiltic(num, den, e, [0.0, 0.0]))[0])
            A = np.column_stack(cols)
            c, *_ = np.linalg.lstsq(A, yq, rcond=None)
            cost = float(np.mean((A @ c - yq) ** 2))
            if np.isfinite(cost) and abs(c[1]) > 0 and (best is None or cost < best[0]):
                best = (cost, w, z, c)
    if best is None:
        return None
    cost, w, z, c = best
    gain = float(c[1])
    e1, e2 = float(c[2] / gain), float(c[3] / gain)      # y_-1, y_-2 of the decimated record
    e2 = e1 - (e1 - e2) / q                              # the same slope one full-rate sample back
    return (gain, w, z, float(c[0] - gain * ud[0])), (e1, e2), float(np.sqrt(cost) / np.ptp(y) * 100.0)


def fit_dynamics(u, y, dt_s, *, input_gain=1.0, delay_samples=0, max_delay=5):
    """Fit ``gain * w^2 / (s^2 + 2 zeta w s + w^2)`` to an input/output record.

    Parameters
    ----------
    u, y : array_like, shape (N,)
        Input (um-equivalent, or volts with ``input_gain``) and measured position.
    dt_s : float
        Sample time.
    input_gain : float
        Factor turning ``u`` into the model's input (e.g. the static um/V gain to fit a
        unit-gain model to a voltage record).
    delay_samples : int or "auto"
        Whole-sample input delay (the stage's computation delay); ``"auto"`` ranks the
        delays ``0 .. max_delay`` by the output error of their ARX starts and keeps the
        better of the two best after refinement.
    max_delay : int

    Returns
    -------
    DynamicsFit

    Raises
    ------
    DataError
        Mismatched lengths, fewer than :data:`MIN_SAMPLES` samples, non-finite samples,
        a bad ``dt_s``, or an input (or output) that does not vary.
    """
    u, y, dt, g_in = _check(u, y, dt_s, input_gain, delay_samples)
    us = g_in * u
    delays = range(0, min(int(max_delay), u.size // 4 - 1) + 1) if delay_samples == "auto" \
        else [int(delay_samples)]
    starts = []
    for d in delays:
        ud = _delayed(us, d)
        start = _start(ud, y, dt)
        r0 = _simulate(ud, *start, 0.0, 0.0, dt) - y
        rms0 = float(np.sqrt(np.mean(r0 ** 2)) / np.ptp(y) * 100.0)
        starts.append((rms0 if np.isfinite(rms0) else np.inf, d, start))
    starts.sort(key=lambda s: s[0])
    best = None
    for rms0, d, start in starts[:2]:  # refine the two most promising delays
        p, rms = _refine(_delayed(us, d), y, dt, start)
        if best is None or rms < best[0]:
            best = (rms, d, p, start, rms0)
    d = best[1]
    grid = _grid_start(_delayed(us, d), y, dt)     # a start that does not rest on the ARX poles
    if grid is not None and grid[2] < best[0]:       # the grid's start already beats the refined ARX fit
        start, initial, rms0 = grid
        p, rms = _refine(_delayed(us, d), y, dt, start, initial)
        if rms < GRID_BETTER * best[0]:
            best = (rms, d, p, start, rms0)
    rms, d, p, start, rms0 = best
    gain, lw, z, off = p[:4]
    return DynamicsFit(gain=float(gain), natural_freq_Hz=float(np.exp(lw) / (2 * np.pi)),
                       damping_ratio=float(z), fit_rms_pct=rms, n_samples=int(u.size),
                       offset=float(off), dt_s=dt, delay_samples=d, input_gain=g_in,
                       initial=(float(start[0]), float(start[1] / (2 * np.pi)), float(start[2])),
                       initial_rms_pct=rms0)


# ---------------------------------------------------------------- simulated records
def excite_stage(stage, kind="chirp", amplitude_V=1.0, duration_s=0.5, f0_Hz=10.0, f1_Hz=2000.0,
                 seed=0, *, axis=0, operating_V=50.0, settle_s=0.1, step_at_s=None):
    """Drive one axis of ``stage`` open loop with a small chirp or step; record it.

    Both axes are held at ``operating_V`` for ``settle_s`` (the transient from the rest
    state at 0 V dies out), then ``axis`` gets ``operating_V`` plus a logarithmic chirp
    from ``f0_Hz`` to ``f1_Hz`` of amplitude ``amplitude_V``, or a step of
    ``amplitude_V`` at ``step_at_s`` (default a tenth of ``duration_s``).

    Parameters
    ----------
    stage : Stage
        The simulated stage (use one without hysteresis and creep for the linear part).
    kind : {"chirp", "step"}, optional
        The excitation.
    amplitude_V : float, optional
        Chirp amplitude or step height (V).
    duration_s : float, optional
        Length of the record after ``settle_s`` (s).
    f0_Hz, f1_Hz : float, optional
        Start and end frequencies of the chirp, ``f0_Hz < f1_Hz <`` Nyquist.
    seed : int, optional
        Seed of the sensor noise.
    axis : int, optional
        The axis excited and recorded (0 X, 1 Y).
    operating_V : float, optional
        Voltage both axes are held at (V).
    settle_s : float, optional
        Time at ``operating_V`` before the excitation (s), not recorded.
    step_at_s : float, optional
        Time of the step from the start of the record (s).

    Returns
    -------
    t : ndarray (N,)
        Time from the start of the excitation (s).
    v : ndarray (N,)
        Commanded voltage of ``axis`` (V); the stage applies it ``stage.delay_samples``
        periods later.
    y : ndarray (N,)
        Measured position of ``axis`` (um), with the stage's sensor noise of ``seed``.

    Raises
    ------
    ConfigError
        For a bad argument, or an excitation the amplifier would distort (outside its
        range or faster than its slew limit).
    """
    from piezodesign.stage.simulate import Reference, simulate

    dt = stage.control_period_s
    if kind not in ("chirp", "step"):
        raise ConfigError(f"kind must be 'chirp' or 'step', got {kind!r}")
    if axis not in (0, 1):
        raise ConfigError(f"axis must be 0 or 1, got {axis!r}")
    for name, val in (("amplitude_V", amplitude_V), ("duration_s", duration_s)):
        _positive(name, val)
    settle_s = number("settle_s", settle_s, nonneg=True)
    operating_V = number("operating_V", operating_V)
    if kind == "chirp":
        _positive("f0_Hz", f0_Hz)
        _positive("f1_Hz", f1_Hz)
        if not f0_Hz < f1_Hz < 0.5 / dt:
            raise ConfigError(f"need f0_Hz < f1_Hz < the Nyquist frequency {0.5 / dt:g} Hz, "
                              f"got {f0_Hz:g} and {f1_Hz:g}")
    t_step = 0.1 * duration_s if step_at_s is None else step_at_s
    if kind == "step" and not 0 <= t_step < duration_s:
        raise ConfigError(f"step_at_s must be within [0, duration_s), got {t_step!r}")
    t_on = settle_s

    def excitation(t):
        tau = t - t_on
        e = np.zeros_like(t)
        on = tau >= 0
        if kind == "chirp":
            e[on] = amplitude_V * scipy.signal.chirp(tau[on], f0_Hz, duration_s, f1_Hz,
                                                     method="logarithmic", phi=-90)
        else:
            e[tau >= t_step] = amplitude_V
        return e

    def voltage(t):
        v = np.full((t.size, 2), float(operating_V))
        v[:, axis] += excitation(t)
        return v

    n = int(round((settle_s + duration_s) / dt))
    t_all = np.arange(n) * dt
    v_all = voltage(t_all)[:, axis]
    lo, hi = stage.v_min_V, stage.v_max_V
    if v_all.min() < lo or v_all.max() > hi:
        raise ConfigError(f"the excitation spans {v_all.min():g} to {v_all.max():g} V, outside the "
                          f"amplifier range {lo:g} to {hi:g} V")
    k_on = int(round(t_on / dt))
    rate = np.max(np.abs(np.diff(v_all[max(k_on - 1, 0):]))) / dt if n > 1 else 0.0
    if rate > stage.slew_V_per_s * (1 + 1e-9):
        raise ConfigError(f"the excitation changes at up to {rate:.4g} V/s, beyond the amplifier slew "
                          f"limit {stage.slew_V_per_s:.4g} V/s: lower amplitude_V (or f1_Hz), or use "
                          f"stage.without('amplifier')")
    zeros = lambda t: np.zeros((t.size, 2))  # noqa: E731
    ref = Reference(f"{kind} excitation", zeros, zeros, zeros, voltage,
                    f"{kind} of {amplitude_V:g} V around {operating_V:g} V on axis {'xy'[axis]}")
    res = simulate(stage, None, ref, settle_s + duration_s, seed=seed)
    sel = res.t_s >= t_on - 0.5 * dt
    return res.t_s[sel] - res.t_s[sel][0], res.v_cmd_V[sel, axis].copy(), res.y_meas_um[sel, axis].copy()

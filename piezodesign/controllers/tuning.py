"""Tuning of the PD and PI comparator controllers with python-control.

Naming: in this project "PI" is the proportional-integral controller of
:mod:`piezodesign.controllers.pid`; the Prandtl–Ishlinskii hysteresis model (which the
paper also abbreviates "PI") is always called "Prandtl–Ishlinskii" or ``hysteresis``.

The loop that is designed and checked is the **discrete** loop the simulator and a real
controller run, per axis::

    L(z) = C(z) P(z),    P(z) = ZOH{G(s)} z^{-d}

with ``G`` the compensated axis of Eq. (10) (``axis_model``), the exact zero-order-hold
discretisation at the control period (``plant.discretize``), ``d`` periods of computation
delay as a pure ``z^{-d}`` (no Pade approximation), and ``C(z)`` exactly the backward-Euler
controller the kernel runs (:func:`piezodesign.controllers.pid.discrete_coefficients`).  Every result is
checked with ``control.stability_margins`` and the poles of ``control.feedback(L, 1)``.

python-control has no PID auto-tuner, and its margins jump to ``inf``/``nan`` when a
crossover appears or disappears, so nothing here runs a gradient optimiser on them.  The
designs are analytic:

* **fixed crossover and phase margin** (:func:`tune_pi`, :func:`tune_pd` with both given):
  ``L(e^{j w_c T}) = 1 ∠(-180° + PM)`` fixes ``C(e^{j w_c T})``; ``C`` is linear in the gains,
  so the two real equations give ``(kp, ki)`` or ``(kp, kd)`` directly.  The gain margin,
  peak sensitivity and closed-loop poles are then *checked*; a specification the plant
  cannot meet raises :class:`~piezodesign.errors.DesignError` with the numbers.
* **constrained maximum gain** (:func:`tune_pi` without a phase margin, :func:`best_pd`):
  the controller's shape (the ratio ``kp/ki`` or ``kd/kp``) runs over a grid; for each shape
  the loop is ``k L_0`` and the gain margin scales exactly as ``1/k``, so the largest ``k``
  with the required gain margin is explicit; the peak-sensitivity and phase-margin limits are
  then met by bisection on ``k`` (scan first, so a non-monotone limit is not skipped).  PI
  maximises the integral gain ``ki`` (the low-frequency disturbance rejection, as in
  Åström–Hägglund's MIGO); PD maximises ``kp``.

Below a lightly damped resonance the integral action is limited by the resonance peak: with
``|G(j w_n)| = 1/(2 zeta)`` a pure integral loop has ``|L(j w_n)| ~ ki/(2 zeta w_n)``, so a
6 dB gain margin caps ``ki`` near ``zeta w_n`` (about 140 1/s, a 22 Hz crossover, for the
default 450 Hz, ``zeta = 0.05`` stage).  Specify a PI by crossover and gain margin or peak
sensitivity; a 60° phase margin at a crossover near or above the resonance is impossible
and says so.  A PI's crossover is a bandwidth: ``|L|`` must cross 0 dB there only (a loop
whose resonance peak merely grazes 0 dB while ``|L| < 1`` below it is rejected).  A PD, on
this plant, can only be placed above the resonance (below it the loop needs phase lag).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError, DesignError
from piezodesign.controllers.pid import PIDGains, discrete_coefficients
from piezodesign.stage.plant import axis_model, discretize

__all__ = ["TuningResult", "loop_plant", "pid_tf", "analyze_loop", "tune_pi", "tune_pd",
           "best_pd", "design_comparators", "default_comparators", "rate_limit_locus",
           "rate_limit_margin"]


# ---------------------------------------------------------------- the slew limit
@functools.lru_cache(maxsize=1)
def rate_limit_locus(n_rho=160, n_per_period=4000, periods=6):
    """The describing-function locus ``-1/N(rho)`` of a rate limiter.

    For an input ``A sin(w t)`` a rate limiter of rate ``R`` passes the sine unchanged while
    ``rho = R / (A w) >= 1`` and below it turns it into a slewing wave; its first harmonic over
    the input's is ``N(rho)`` (computed here: the limiter run over ``periods`` periods, the last
    one read).  ``N`` depends on ``rho`` alone, so the locus ``-1/N`` is one curve, from -1
    (``rho = 1``) towards ``-j inf`` (``rho -> 0``, ``N -> 4 rho / pi`` at -90 deg).  A loop
    ``L(e^{j w T})`` broken at the limiter that meets the locus at a ``rho`` the amplifier's
    voltage range can reach predicts a limit cycle (:func:`rate_limit_margin`).

    Parameters
    ----------
    n_rho : int, optional
        Points of ``rho`` in ``(0.002, 1]``.
    n_per_period : int, optional
        Samples per period of the limiter's run.
    periods : int, optional
        Periods run (the last read).

    Returns
    -------
    (ndarray, ndarray)
        ``rho`` (descending from 1) and ``-1/N(rho)`` (complex).
    """
    rho = np.r_[1.0, np.geomspace(0.999, 0.002, int(n_rho) - 1)]
    th = np.linspace(0.0, 2 * np.pi * periods, n_per_period * periods + 1)
    x = np.sin(th)
    d = rho * (th[1] - th[0])
    y = np.zeros((th.size, rho.size))
    for k in range(1, th.size):
        y[k] = y[k - 1] + np.clip(x[k] - y[k - 1], -d, d)
    t = th[-n_per_period - 1:-1]
    h = np.exp(-1j * t)
    N = np.mean(y[-n_per_period - 1:-1] * h[:, None], axis=0) / np.mean(np.sin(t) * h)
    return rho, -1.0 / N


def rate_limit_margin(Lw, w_rad_s, slew_V_per_s, half_range_V):
    """How far a loop stays from the rate limiter's describing-function locus, as a gain factor.

    At each frequency ``w`` a sine at the limiter's input reaches at most ``half_range_V`` (the
    amplifier's range), so only ``rho >= rho_min(w) = slew / (w half_range)`` is reachable: the
    part of the locus of :func:`rate_limit_locus` from -1 to ``-1/N(rho_min)``.  The margin is
    the smallest ``|-1/N(rho)| / |L(w)|`` over the frequencies where ``L``'s phase is that of a
    reachable point of the locus: the factor by which the loop could grow before it meets the
    locus (at ``rho = 1`` it is the ordinary gain margin).

    Parameters
    ----------
    Lw : ndarray
        The loop ``L(e^{j w T})`` broken at the limiter (complex, one per frequency).
    w_rad_s : ndarray
        The frequencies (rad/s).
    slew_V_per_s : float
        The rate limit.
    half_range_V : float
        Half the amplifier's voltage range.

    Returns
    -------
    float
        The margin (``inf`` where no reachable point of the locus shares ``L``'s phase).
    """
    rho, G = rate_limit_locus()
    ph_G = np.angle(G)
    ph_G = np.where(ph_G > 0, ph_G - 2 * np.pi, ph_G)   # -1 +- 0j at the start: -180 deg
    ph_G = np.maximum.accumulate(ph_G)
    mag_G = np.abs(G)
    rho_min = np.minimum(1.0, float(slew_V_per_s) / (float(half_range_V) * np.asarray(w_rad_s)))
    ph_reach = np.interp(-rho_min, -rho, ph_G)          # the locus' phase at rho_min (rho descends)
    ph = np.angle(Lw)
    m = (ph <= ph_reach) & (rho_min < 1.0)
    if not np.any(m):
        return np.inf
    return float(np.min(np.interp(ph[m], ph_G, mag_G) / np.abs(Lw[m])))


# ---------------------------------------------------------------- validation
def _delay(delay_samples):
    if isinstance(delay_samples, bool) or not isinstance(delay_samples, (int, np.integer)) \
            or delay_samples < 0:
        raise ConfigError(f"delay_samples must be a non-negative integer, got {delay_samples!r}")
    return int(delay_samples)


def _crossover(name, f_Hz, dt):
    f = number(name, f_Hz, positive=True)
    if f >= 0.5 / dt:
        raise ConfigError(f"{name} = {f:g} Hz must be below the Nyquist frequency {0.5 / dt:g} Hz")
    return f


def _gm_spec(gain_margin_dB, max_sensitivity):
    gm = number("gain_margin_dB", gain_margin_dB, nonneg=True, optional=True)
    ms = number("max_sensitivity", max_sensitivity, above=1.0, optional=True)
    return gm, ms


# ---------------------------------------------------------------- models
def loop_plant(plant_tf, *, dt_s=None, delay_samples):
    """The discrete plant of the loop, ``ZOH{G}(z) z^{-d}``, as a python-control ``TransferFunction``.

    ``plant_tf`` is a SISO continuous-time system (discretised by zero-order hold at
    ``dt_s``) or a discrete one whose sample time must equal ``dt_s`` (when given).

    Parameters
    ----------
    plant_tf : control.LTI
        The SISO plant, continuous or discrete.
    dt_s : float, optional
        Control period (s); required for a continuous plant.
    delay_samples : int
        Computation delay ``d`` (periods), appended as ``z^{-d}``.

    Returns
    -------
    control.TransferFunction
        ``ZOH{G}(z) z^{-d}``, input ``u``, output ``y``.

    Raises
    ------
    ConfigError
        If ``plant_tf`` is not a SISO python-control system, the sample times are
        missing or disagree, ``delay_samples`` is not a non-negative integer, or a
        coefficient is not finite.
    """
    import control
    if not isinstance(plant_tf, control.LTI):
        raise ConfigError(f"plant_tf must be a python-control system, got {type(plant_tf).__name__}")
    if plant_tf.ninputs != 1 or plant_tf.noutputs != 1:
        raise ConfigError(f"plant_tf must be SISO, got {plant_tf.noutputs}x{plant_tf.ninputs}")
    d = _delay(delay_samples)
    if plant_tf.isctime():
        if dt_s is None:
            raise ConfigError("dt_s is required for a continuous-time plant_tf")
        dt = number("dt_s", dt_s, positive=True)
        Gd = discretize(control.tf(plant_tf), dt, "zoh")
    else:
        pdt = plant_tf.dt
        if pdt is True or pdt is None or not (np.isfinite(pdt) and pdt > 0):
            raise ConfigError(f"a discrete plant_tf needs a numeric sample time, got dt = {pdt!r}")
        dt = float(pdt) if dt_s is None else number("dt_s", dt_s, positive=True)
        if abs(dt - pdt) > 1e-12 * dt:
            raise ConfigError(f"dt_s = {dt:g} s but the discrete plant_tf has dt = {pdt:g} s")
        Gd = control.tf(plant_tf)
    num = np.atleast_1d(np.asarray(Gd.num[0][0], float))
    den = np.atleast_1d(np.asarray(Gd.den[0][0], float))
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ConfigError("plant_tf has a non-finite coefficient")
    den = np.concatenate([den, np.zeros(d)])
    return control.tf(num, den, dt, inputs="u", outputs="y", name="plant")


def pid_tf(gains, dt_s):
    """The discrete controller ``C(z)`` the kernel runs (backward Euler), as a ``TransferFunction``.

    Parameters
    ----------
    gains : PIDGains
        The controller's gains.
    dt_s : float
        Control period (s).

    Returns
    -------
    control.TransferFunction
        ``C(z)``, named after ``gains.name``.

    Raises
    ------
    ConfigError
        If a gain or ``dt_s`` is not valid (from ``discrete_coefficients``).
    """
    import control
    kp, kiT, a, b = discrete_coefficients(gains, dt_s)
    C = control.tf([kp], [1.0], dt_s)
    if kiT > 0:
        C = C + control.tf([kiT, 0.0], [1.0, -1.0], dt_s)
    if b > 0:
        C = C + control.tf([b, -b], [1.0, -a], dt_s)
    C.name = gains.name
    return C


def _resonances(P):
    """Lightly damped poles of the discrete plant: list of (freq_Hz, zeta)."""
    out = []
    dt = P.dt
    for p in np.atleast_1d(P.poles()):
        if abs(p) < 1e-12 or p.imag <= 0:
            continue
        s = np.log(p) / dt
        wn = abs(s)
        zeta = -s.real / wn
        if zeta < 0.3:
            out.append((wn / (2 * np.pi), zeta))
    return sorted(out)


# ---------------------------------------------------------------- fast loop evaluation
def _padd(a, b):
    """Sum of two polynomials (highest power first)."""
    if a.size < b.size:
        a, b = b, a
    out = a.copy()
    out[a.size - b.size:] += b
    return out


class _Loop:
    """The discrete plant on a dense frequency grid, for the design searches.

    The searches use this numpy evaluation (about a hundred microseconds per candidate);
    every returned design is re-checked with python-control (:func:`analyze_loop`).
    ``rate_limit`` (``(slew_V_per_s, half_range_V)``, None by default): the limits also hold the
    loop's margin to the slew limit's describing-function locus (:func:`rate_limit_margin`).
    """

    rate_limit = None

    def __init__(self, P, damping=None):
        self.P = P
        self.dt = float(P.dt)
        self.pn = np.atleast_1d(np.asarray(P.num[0][0], float))
        self.pd = np.atleast_1d(np.asarray(P.den[0][0], float))
        # a damping loop K(z) on the position, in parallel with C(z) F(z): the loop is C P + K P_raw,
        # with P = F P_raw; ``damping`` = (kn, kd, q), q = kn rn fd, so that K P_raw = q / (kd pd)
        self.damping = damping
        nyq = np.pi / self.dt
        w = [np.logspace(-2, np.log10(nyq), 6000)]
        self.resonances = _resonances(P)
        for f, z in self.resonances:
            wn = 2 * np.pi * f
            w.append(np.linspace(wn * (1 - 8 * max(z, 0.005)), min(wn * (1 + 8 * max(z, 0.005)), nyq), 600))
        w = np.unique(np.clip(np.concatenate(w), 1e-2, nyq))
        self.w = w
        self.z = np.exp(1j * w * self.dt)
        self.Pw = np.polyval(self.pn, self.z) / np.polyval(self.pd, self.z)
        self.Lf = 0.0 if damping is None else \
            np.polyval(damping[2], self.z) / (np.polyval(damping[1], self.z) * np.polyval(self.pd, self.z))

    def P_at(self, w):
        z = np.exp(1j * w * self.dt)
        return np.polyval(self.pn, z) / np.polyval(self.pd, z)

    @staticmethod
    def term_at(z, T, kind, tf_s=None):
        if kind == "I":
            return T * z / (z - 1.0)
        a = tf_s / (tf_s + T)
        return (z - 1.0) / (z - a) / (tf_s + T)

    def char_poly(self, gains):
        kp, kiT, a, b = discrete_coefficients(gains, self.dt)
        cn = np.array([kp])
        cd = np.array([1.0])
        if kiT > 0:
            cn = _padd(np.convolve(cn, [1.0, -1.0]), np.convolve([kiT, 0.0], cd))
            cd = np.convolve(cd, [1.0, -1.0])
        if b > 0:
            cn = _padd(np.convolve(cn, [1.0, -a]), np.convolve([b, -b], cd))
            cd = np.convolve(cd, [1.0, -a])
        base = _padd(np.convolve(cd, self.pd), np.convolve(cn, self.pn))
        if self.damping is None:
            return base
        kn, kd, q = self.damping
        return _padd(np.convolve(kd, base), np.convolve(cd, q))

    def stable(self, gains):
        r = np.roots(self.char_poly(gains))
        return bool(r.size == 0 or np.max(np.abs(r)) < 1.0 - 1e-10)

    @staticmethod
    def crit_gain(Lw):
        """Smallest ``1/|L|`` over the crossings of the negative real axis (inf if none)."""
        im = Lw.imag
        re = Lw.real
        idx = np.flatnonzero(np.signbit(im[:-1]) != np.signbit(im[1:]))
        best = np.inf
        for i in idx:
            t = im[i] / (im[i] - im[i + 1]) if im[i] != im[i + 1] else 0.0
            r = re[i] + t * (re[i + 1] - re[i])
            if r < 0:
                best = min(best, -1.0 / r)
        if abs(im[-1]) <= 1e-9 * max(1.0, abs(re[-1])) and re[-1] < 0:
            best = min(best, -1.0 / re[-1])
        return best

    def gain_crossings(self, Lw):
        """Frequencies (rad/s) where ``|L|`` crosses 1 on the grid (interpolated)."""
        mag = np.abs(Lw)
        idx = np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) < 0)
        t = (mag[idx] - 1.0) / (mag[idx] - mag[idx + 1])
        return self.w[idx] + t * (self.w[idx + 1] - self.w[idx])

    @staticmethod
    def phase_margin(Lw):
        mag = np.abs(Lw)
        idx = np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) < 0)
        if idx.size == 0:
            return np.inf
        pm = []
        for i in idx:
            t = (mag[i] - 1.0) / (mag[i] - mag[i + 1])
            L = Lw[i] + t * (Lw[i + 1] - Lw[i])
            pm.append(np.degrees(np.angle(-L)))
        return float(min(pm, key=abs))

    @staticmethod
    def ms(Lw):
        return float(np.max(1.0 / np.abs(1.0 + Lw)))


def _feasible(loop, gains, Lw, gm, ms, pm_min, order=None):
    """Stable and meets every given limit (on the grid), at each loop when given lists.

    With lists, the limits are checked at every loop before any stability test, in the
    order ``order`` (a list of indices, updated in place: the loop that failed moves first).
    """
    if isinstance(loop, list):
        order = list(range(len(loop))) if order is None else order
        for pos, i in enumerate(order):
            if not _limits_met(loop[i], Lw[i], gm, ms, pm_min):
                order.insert(0, order.pop(pos))
                return False
        for pos, i in enumerate(order):
            if not loop[i].stable(gains):
                order.insert(0, order.pop(pos))
                return False
        return True
    return _limits_met(loop, Lw, gm, ms, pm_min) and loop.stable(gains)


def _limits_met(loop, Lw, gm, ms, pm_min):
    """The gain margin, peak sensitivity and phase margin limits on the grid (no stability test)."""
    if gm is not None and loop.crit_gain(Lw) < 10 ** (gm / 20) * (1 + 1e-9):
        return False
    if ms is not None and loop.ms(Lw) > ms:
        return False
    if pm_min is not None and loop.phase_margin(Lw) < pm_min:
        return False
    if loop.rate_limit is not None and rate_limit_margin(Lw, loop.w, *loop.rate_limit) < \
            10 ** ((6.0 if gm is None else gm) / 20):
        return False
    return True


def _max_gain(loop, make, L0w, gm, ms, pm_min, floor=0.0):
    """Largest ``k`` with ``make(k)`` feasible, the loop being ``k L0w``; 0 if none (or none above ``floor``).

    ``loop`` and ``L0w`` may be lists (one per corner of an uncertainty set): ``k`` must
    then be feasible at every one (and the bisection stops at 0.1 %: the result is
    re-checked exactly at each corner).  The gain margin gives ``k`` explicitly; then a
    descending scan and a bisection meet the peak-sensitivity and phase-margin limits.
    A shape that cannot beat ``floor`` (the best found so far) is not searched.
    """
    loops, L0s = (loop, L0w) if isinstance(loop, list) else ([loop], [L0w])
    kc = min(lp.crit_gain(L) for lp, L in zip(loops, L0s))
    if not np.isfinite(kc):
        kc = 1e6  # no crossing of the negative real axis on the grid: cap the search
    k_hi = kc / (10 ** (gm / 20)) if gm is not None else kc
    damped = any(lp.damping is not None for lp in loops)
    if damped:   # the loop is k L0 + K P: the gain margin of L0 bounds nothing; search from above
        k_hi = 30.0 * kc
    k_hi *= 1 - 1e-9
    if k_hi <= floor:
        return 0.0
    tol = 1e-3 if len(loops) > 1 else 1e-6
    order = list(range(len(loops)))
    ok = lambda k: _feasible(loops, make(k), [k * L + lp.Lf for L, lp in zip(L0s, loops)], gm, ms, pm_min,  # noqa: E731
                             order)
    if ok(k_hi):
        return k_hi
    ks = k_hi * np.logspace(0, -4, 41)[1:]
    prev = k_hi
    for k in ks:
        if prev <= floor:
            return 0.0
        if ok(k):
            lo, hi = k, prev
            for _ in range(40):
                mid = np.sqrt(lo * hi)
                if ok(mid):
                    lo = mid
                else:
                    hi = mid
                if hi / lo < 1 + tol:
                    break
            return lo
        prev = k
    return 0.0


# ---------------------------------------------------------------- results
@dataclass(frozen=True)
class TuningResult:
    """A tuned controller and what the discrete loop achieves with it.

    Parameters
    ----------
    gains : PIDGains
        The controller.
    gain_margin : float
        Gain margin (absolute) from ``control.stability_margins``; ``inf`` if the loop never
        crosses the negative real axis.
    phase_margin_deg : float
        Phase margin (deg).
    w_gain_margin_rad_s : float
        Phase-crossover frequency (where the gain margin is read).
    w_phase_margin_rad_s : float
        Gain-crossover frequency (where the phase margin is read).
    max_sensitivity : float
        Peak of ``|1/(1 + L)|`` (``1/sm`` of ``stability_margins``).
    closed_loop_poles : ndarray
        Poles of ``feedback(L, 1)`` (z-plane).
    stable : bool
        All closed-loop poles strictly inside the unit circle.
    loop, controller, plant : control.TransferFunction
        ``L(z)``, ``C(z)`` and the plant ``C`` acts on, ``P(z) = ZOH{G} z^{-d}`` (times the
        resonance filter ``F(z)`` on the error when the gains have one).  With a damping loop
        ``K(z)`` (``gains.damping``) the loop is the one broken at the plant's input,
        ``L = (C F + K) ZOH{G} z^{-d}``.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    spec : dict
        The specification that was asked for.
    notes : tuple of str
        What the tuning had to give up or found limiting.
    corner_margins : CornerMargins or None
        The exact margins at every corner of the uncertainty set tuned for
        (:class:`~piezodesign.controllers.robust.CornerMargins`); None when tuned on the
        nominal loop only.
    axis_plant : control.TransferFunction or None
        ``ZOH{G} z^{-d}`` without the resonance filter (None: ``plant``, which then has none).
    """

    gains: PIDGains
    gain_margin: float
    phase_margin_deg: float
    w_gain_margin_rad_s: float
    w_phase_margin_rad_s: float
    max_sensitivity: float
    closed_loop_poles: np.ndarray
    stable: bool
    loop: object
    controller: object
    plant: object
    dt_s: float
    delay_samples: int
    spec: dict = field(default_factory=dict)
    notes: tuple = ()
    corner_margins: object = None
    axis_plant: object = None

    @property
    def gain_margin_dB(self):
        """The gain margin in dB (``-inf`` for a zero margin)."""
        return float(20 * np.log10(self.gain_margin)) if self.gain_margin > 0 else -np.inf

    @property
    def crossover_Hz(self):
        """Gain-crossover frequency in Hz (nan if ``|L|`` never crosses 1)."""
        return self.w_phase_margin_rad_s / (2 * np.pi)

    @property
    def stability_margins(self):
        """``(gm, pm, wcg, wcp)`` in the order of ``control.margin``: gain margin (absolute),
        phase margin (deg), phase-crossover and gain-crossover frequencies (rad/s)."""
        return (self.gain_margin, self.phase_margin_deg, self.w_gain_margin_rad_s,
                self.w_phase_margin_rad_s)

    @property
    def spectral_radius(self):
        """Largest closed-loop pole radius (below 1: stable)."""
        return float(np.max(np.abs(self.closed_loop_poles))) if self.closed_loop_poles.size else 0.0

    def _polys(self):
        """``(a, b, k, pn, pd)``: the controller on the error ``C F = a/b``, the damping loop
        ``K = k[0]/k[1]`` and the axis ``P = pn/pd`` (without the filter)."""
        def pl(tf):
            return [np.ravel(np.asarray(x, float)) for x in (tf.num[0][0], tf.den[0][0])]
        cn, cd = pl(self.controller)
        P = self.plant if self.axis_plant is None else self.axis_plant
        pn, pd = pl(P)
        f = self.gains.resonance_filter
        if f is not None:
            fn, fd = f.discrete(self.dt_s)
            cn, cd = np.convolve(cn, fn), np.convolve(cd, fd)
        k = (np.array([0.0]), np.array([1.0])) if self.gains.damping is None else self.gains.damping.discrete(self.dt_s)
        return cn, cd, k, pn, pd

    def _char(self):
        """The closed loop's characteristic polynomial ``b kd pd + (a kd + kn b) pn`` and its parts."""
        a, b, (kn, kd), pn, pd = self._polys()
        den = _padd(np.convolve(np.convolve(b, kd), pd), np.convolve(_padd(np.convolve(a, kd), np.convolve(kn, b)), pn))
        return a, b, kn, kd, pn, pd, den

    def tracking_tf(self):
        """``x/x_d = P (1 + C F) / (1 + (C F + K) P)``: the loop as the kernel runs it (Fig. 15).

        The reference enters the command directly (the feedforward) and through the
        controller on the error, ``C F``; the damping loop ``K`` acts on the position only.
        Built from the polynomials, so the controller's integrator pole does not appear as a
        pole-zero pair at ``z = 1``.

        Returns
        -------
        control.TransferFunction
            Discrete, input ``x_d``, output ``x``.
        """
        import control
        a, b, kn, kd, pn, pd, den = self._char()
        num = np.convolve(np.convolve(pn, _padd(b, a)), kd)
        return control.tf(num, den, self.dt_s, inputs="x_d", outputs="x", name="tracking")

    def sensitivity_tf(self):
        """``e/x_d`` without feedforward, ``1/(1 + (C F + K) P)`` (``K`` and ``F`` when the gains have them).

        Returns
        -------
        control.TransferFunction
            Discrete.
        """
        import control
        a, b, kn, kd, pn, pd, den = self._char()
        return control.tf(np.convolve(np.convolve(b, kd), pd), den, self.dt_s, name="sensitivity")

    def summary(self):
        """One line: the gains, the margins with their frequencies, Ms, the pole radius.

        Returns
        -------
        str
        """
        g = self.gains
        return (f"{g.name}: kp={g.kp:.4g}, ki={g.ki:.4g} 1/s, kd={g.kd:.4g} s, tf={g.tf_s:.3g} s;"
                f" GM={self.gain_margin_dB:.2f} dB at {self.w_gain_margin_rad_s / 2 / np.pi:.1f} Hz,"
                f" PM={self.phase_margin_deg:.1f} deg at {self.crossover_Hz:.2f} Hz,"
                f" Ms={self.max_sensitivity:.3f}, |pole|max={self.spectral_radius:.6f},"
                f" {'stable' if self.stable else 'UNSTABLE'}")


def analyze_loop(gains, plant_tf, *, dt_s=None, delay_samples, spec=None, notes=()):
    """Margins, peak sensitivity and closed-loop poles of ``C(z) ZOH{G}(z) z^{-d}``.

    Parameters
    ----------
    gains : PIDGains
        The controller to analyse.
    plant_tf : control.LTI
        Continuous plant (discretised by ZOH at ``dt_s``) or the discrete plant.
    dt_s : float, optional
        Control period (required for a continuous plant).
    delay_samples : int
        Computation delay in control periods.
    spec : dict, optional
        The specification to record in the result.
    notes : tuple of str, optional
        Notes to record in the result.

    Returns
    -------
    TuningResult
        The margins, peak sensitivity and closed-loop poles.

    Raises
    ------
    ConfigError
        If ``gains`` is not :class:`PIDGains`, or as :func:`loop_plant`.
    """
    if not isinstance(gains, PIDGains):
        raise ConfigError(f"gains must be PIDGains, got {type(gains).__name__}")
    P = loop_plant(plant_tf, dt_s=dt_s, delay_samples=delay_samples)
    return _analyze(gains, P, int(delay_samples), spec, notes)


def _analyze(gains, P, delay_samples, spec=None, notes=(), damping=None, axis_plant=None):
    """:func:`analyze_loop` on the prepared discrete plant ``P`` (delay included; the filter
    too when there is one, and then ``axis_plant`` is the plant without it); with a damping
    loop ``K`` (``damping``) the loop ``C P + K axis_plant``."""
    import control
    dt = float(P.dt)
    C = pid_tf(gains, dt)
    L = C * P
    if damping is not None:
        L = L + control.tf(*damping.discrete(dt), dt) * (P if axis_plant is None else axis_plant)
    L.name = "loop"
    poles = np.atleast_1d(control.feedback(L, 1).poles())
    stable = bool(poles.size == 0 or np.max(np.abs(poles)) < 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, _ = control.stability_margins(L, method="poly")
    notes = list(notes)
    if damping is not None:
        # the sum C P + K P crosses 0 dB near the resonance, where stability_margins reads the
        # unwrapped phase: the margins are read exactly instead (robust.loop_margins)
        from piezodesign.controllers.robust import loop_margins
        lm = loop_margins(L)
        gm = 10 ** (lm.gain_margin_dB / 20) if np.isfinite(lm.gain_margin_dB) else np.inf
        pm = lm.phase_margin_deg
        notes.append("gain and phase margins read exactly (robust.loop_margins): a loop with a damping loop")
    loop = _Loop(P, _damping_polys(damping, axis_plant if axis_plant is not None else P, P))
    Lw = np.polyval(np.asarray(C.num[0][0], float), loop.z) / np.polyval(
        np.asarray(C.den[0][0], float), loop.z) * loop.Pw + loop.Lf
    ms_grid = loop.ms(Lw)
    ms = 1.0 / sm if sm > 0 else np.inf
    if np.isfinite(ms) and abs(ms_grid - ms) > 0.01 * ms:
        notes.append(f"peak sensitivity: stability_margins gives {ms:.4g}, a dense frequency grid"
                     f" {ms_grid:.4g}; the larger is reported")
        ms = max(ms, ms_grid)
    if not stable:
        notes.append("the closed loop is unstable: the margins do not describe a working loop")
    if damping is not None:
        import dataclasses
        gains = dataclasses.replace(gains, damping=damping)
    return TuningResult(gains, float(gm), float(pm), float(wpc), float(wgc), float(ms), poles,
                        stable, L, C, P, dt, int(delay_samples), dict(spec or {}), tuple(notes),
                        axis_plant=axis_plant)


def _damping_polys(damping, axis_plant, P):
    """``(kn, kd, q)`` of :class:`_Loop` for a damping loop on ``axis_plant`` (``P`` = F times it)."""
    if damping is None:
        return None
    kn, kd = damping.discrete(float(P.dt))
    rn = np.ravel(np.asarray(axis_plant.num[0][0], float))
    rd = np.ravel(np.asarray(axis_plant.den[0][0], float))
    pd = np.ravel(np.asarray(P.den[0][0], float))
    # K P_raw = kn rn / (kd rd) = q / (kd pd) with q = kn rn (pd / rd); pd / rd is the filter's denominator
    fd, rem = np.polydiv(pd, rd)
    if np.max(np.abs(rem)) > 1e-9 * np.max(np.abs(pd)):
        raise ConfigError("the plant with the filter is not the axis plant times the filter")
    return kn, kd, np.convolve(np.convolve(kn, rn), fd)


def _resonance_text(loop):
    if not loop.resonances:
        return "the plant has no lightly damped resonance"
    G = np.abs(loop.Pw)
    parts = []
    for f, z in loop.resonances:
        sel = np.abs(loop.w - 2 * np.pi * f) < 2 * np.pi * f * 8 * max(z, 0.005)
        peak = 20 * np.log10(G[sel].max()) if np.any(sel) else np.nan
        parts.append(f"{f:.1f} Hz (zeta {z:.3g}, peak {peak:+.1f} dB)")
    return "the plant has a lightly damped resonance at " + ", ".join(parts)


def _limits_text(gm, ms):
    parts = ([f"gain margin >= {gm:g} dB"] if gm is not None else []) + \
        ([f"peak sensitivity <= {ms:g}"] if ms is not None else [])
    return " and ".join(parts) or "closed-loop stability"


def _check(result, gm, ms, what, extra=""):
    """Raise DesignError unless ``result`` is stable and meets ``gm``/``ms``."""
    why = []
    if not result.stable:
        why.append(f"the closed loop is unstable (largest pole modulus {result.spectral_radius:.4f})")
    if gm is not None and not result.gain_margin_dB >= gm - 1e-6:
        why.append(f"the gain margin is {result.gain_margin_dB:.2f} dB < {gm:g} dB required")
    if ms is not None and not result.max_sensitivity <= ms * (1 + 1e-6):
        why.append(f"the peak sensitivity is {result.max_sensitivity:.3f} > {ms:g} allowed")
    if why:
        raise DesignError(f"{what}: " + "; ".join(why) + (f". {extra}" if extra else ""))


def _required_C(loop, wc, pm_deg):
    """``C(e^{j wc T})`` that puts ``L`` at ``1 ∠(-180° + PM)``."""
    Pc = loop.P_at(wc)
    if abs(Pc) == 0:
        raise DesignError(f"the plant has no gain at {wc / 2 / np.pi:g} Hz")
    return np.exp(1j * np.radians(-180.0 + pm_deg)) / Pc, Pc


def _c_at(gains, loop):
    """``C(z)`` of ``gains`` on ``loop``'s frequency grid."""
    kp, kiT, a, b = discrete_coefficients(gains, loop.dt)
    C = kp + (kiT * loop.z / (loop.z - 1.0) if kiT > 0 else 0.0)
    return C + (b * (loop.z - 1.0) / (loop.z - a) if b > 0 else 0.0)


def _enforce(result_fn, gains, gm, ms, scale):
    """Re-check with python-control; shrink the gains a little if the grid was optimistic."""
    res = result_fn(gains)
    for _ in range(20):
        ok_gm = gm is None or res.gain_margin_dB >= gm - 1e-9
        ok_ms = ms is None or res.max_sensitivity <= ms
        if res.stable and ok_gm and ok_ms:
            return res
        f = 0.995
        if res.stable and not ok_gm and np.isfinite(res.gain_margin_dB):
            f = min(f, 10 ** ((res.gain_margin_dB - gm) / 20) * (1 - 1e-6))
        gains = scale(gains, f)
        res = result_fn(gains)
    return res


def _corner_plant(c, dt, resonance_filter=None):
    """``F(z) ZOH{G_c}(z) z^{-d_c}`` of a corner (:class:`~piezodesign.controllers.robust.CornerAxis`)."""
    import control
    P = loop_plant(c.plant_tf(), dt_s=dt, delay_samples=c.delay_samples)
    if resonance_filter is not None:
        fn, fd = resonance_filter.discrete(dt)
        P = P * control.tf(fn, fd, dt)
    return P


def _corner_loops(corners, dt, resonance_filter=None, damping=None):
    """A grid loop (:class:`_Loop`) per corner, the filter in series, the damping loop in parallel."""
    out = []
    for c in corners:
        P = _corner_plant(c, dt, resonance_filter)
        out.append(_Loop(P, _damping_polys(damping, _corner_plant(c, dt), P)))
    return out


def _enforce_corners(res, corners, gm, ms, pm, scale, result_fn, what, resonance_filter=None, damping=None):
    """Re-check ``res`` exactly at every corner; lower the gains until each corner passes.

    Returns ``res`` with its ``corner_margins``; raises DesignError naming the corner and
    the margin when no scaling down to 1 % of the gains passes.
    """
    import dataclasses
    from piezodesign.controllers.robust import CornerMargins, polynomial_margins
    if not corners:
        return res
    dt = res.dt_s
    plants = [_corner_plant(c, dt) for c in corners]
    fn, fd = (np.array([1.0]), np.array([1.0])) if resonance_filter is None else resonance_filter.discrete(dt)
    kn, kd = (np.array([0.0]), np.array([1.0])) if damping is None else damping.discrete(dt)

    def margins(gains):
        # the loop broken at the plant's input: (C F + K) P
        C = pid_tf(gains, dt)
        cn, cd = np.convolve(np.ravel(C.num[0][0]), fn), np.convolve(np.ravel(C.den[0][0]), fd)
        num = _padd(np.convolve(cn, kd), np.convolve(kn, cd))
        den = np.convolve(cd, kd)
        return CornerMargins(tuple(
            (c, polynomial_margins(np.convolve(num, np.ravel(P.num[0][0])), np.convolve(den, np.ravel(P.den[0][0])), dt))
            for c, P in zip(corners, plants)))

    gains, f = res.gains, 1.0
    first = None
    while f > 0.01:
        cm = margins(gains)
        fail = cm.first_failure(gm, pm, ms)
        if fail is None:
            if f < 1.0:
                res = result_fn(gains)
            return dataclasses.replace(res, corner_margins=cm)
        first = first or fail
        gains, f = scale(gains, 0.98), f * 0.98
    raise DesignError(f"{what}: at {first[0].describe()} {'; '.join(first[1])}, and lowering the"
                      f" gains does not meet the limits there")


# ---------------------------------------------------------------- PI
def _pi_gains(kp, ki, name):
    return PIDGains(kp=max(kp, 0.0), ki=max(ki, 0.0), name=name)


def _pi_shapes(dt):
    """Ratios ``rho = kp/ki`` (s): pure integral and PI zeros ``1/rho`` from Nyquist down to 0.1 rad/s."""
    return [0.0] + list(1.0 / np.logspace(np.log10(np.pi / dt), -1, 80))


def _best_pi(loop, gm, ms, name, corners=(), pm_min=None):
    """``(ki, rho)`` of the largest-``ki`` PI meeting the limits (``rho`` None if none), at the
    nominal loop and at every loop of ``corners``."""
    loops = [loop] + list(corners)
    Is = [lp.dt * lp.z / (lp.z - 1.0) for lp in loops]
    best = (0.0, None)
    shapes = _pi_shapes(loop.dt)
    if corners:   # every other shape: each one is checked at every corner
        shapes = shapes[::2]
    for rho in shapes:
        L0w = [(rho + I) * lp.Pw for I, lp in zip(Is, loops)]
        k = _max_gain(loops, lambda k, r=rho: _pi_gains(r * k, k, name), L0w, gm, ms,
                      None if pm_min is None else pm_min + 0.02, floor=best[0] if corners else 0.0)
        if k > best[0]:
            best = (k, rho)
    return best


def _single_crossover(loop, Lw, wc, rel=0.02):
    """True when ``|L|`` crosses 1 only near ``wc`` (within ``rel``)."""
    wx = loop.gain_crossings(Lw)
    return wx.size > 0 and bool(np.all(np.abs(wx - wc) <= rel * wc))


def _pi_at_crossover(loop, wc, gm, ms, name):
    """The PI shapes crossing over at ``wc``: the largest-ki feasible one, and what is reachable.

    Returns ``(best_gains or None, best_gm_dB, best_pm_deg)``: the best gain margin of a
    stable PI crossing over once at ``wc``, and the best phase margin of one that also meets
    the gain margin and peak sensitivity.
    """
    dt = loop.dt
    I = dt * loop.z / (loop.z - 1.0)
    Ic = _Loop.term_at(np.exp(1j * wc * dt), dt, "I")
    Pc = loop.P_at(wc)
    best, best_gm, best_pm = None, -np.inf, -np.inf
    for rho in _pi_shapes(dt):
        k = 1.0 / abs((rho + Ic) * Pc)
        g = _pi_gains(rho * k, k, name)
        Lw = k * (rho + I) * loop.Pw
        if not (loop.stable(g) and _single_crossover(loop, Lw, wc)):
            continue
        best_gm = max(best_gm, 20 * np.log10(loop.crit_gain(Lw)))
        if _feasible(loop, g, Lw, gm, ms, None):
            best_pm = max(best_pm, loop.phase_margin(Lw))
            if best is None or g.ki > best.ki:
                best = g
    return best, best_gm, best_pm


def tune_pi(plant_tf, crossover_Hz=None, *, phase_margin_deg=None, gain_margin_dB=6.0,
            max_sensitivity=2.0, dt_s=None, delay_samples, name="PI", corners=(),
            phase_margin_min_deg=None, resonance_filter=None, damping=None):
    """Tune a PI controller ``kp + ki/s`` on the discrete loop with delay.

    Parameters
    ----------
    plant_tf : control.LTI
        The compensated axis ``G`` (continuous, e.g. ``plant.axis_model``) or its ZOH
        discretisation.
    crossover_Hz : float, optional
        Gain-crossover frequency; the loop must cross 0 dB there only (a bandwidth, not a
        resonance peak grazing 0 dB).  Without it the PI with the largest integral gain that
        meets the margins is returned: a high-gain integral controller.
    phase_margin_deg : float, optional
        With ``crossover_Hz``: place ``L`` at ``1 ∠(-180° + PM)`` at the crossover (exact, two
        linear equations); the gain margin and peak sensitivity are then checked.  Without
        it, among the PI crossing over at ``crossover_Hz`` the one with the largest ``ki``
        meeting the margins is returned.
    gain_margin_dB : float or None
        Required gain margin (default 6 dB); None to drop the requirement.
    max_sensitivity : float or None
        Largest allowed ``|1/(1 + L)|`` (default 2); None to drop it.
    dt_s : float
        Control period (required for a continuous plant).
    delay_samples : int
        Computation delay in periods (``stage.delay_samples``).
    name : str
        Name of the controller.
    corners : sequence of CornerAxis, optional
        Without ``crossover_Hz``: the corners of an uncertainty set
        (:func:`~piezodesign.controllers.robust.corner_axes`) where the loop must meet the
        same limits too; the result is re-checked exactly at each.
    phase_margin_min_deg : float, optional
        Without ``crossover_Hz``: the least phase margin (deg) of the largest-integral-gain
        PI, at the nominal loop and at every corner.
    resonance_filter : ResonanceFilter, optional
        Without ``crossover_Hz``: a filter on the error in series with the PI
        (:mod:`piezodesign.controllers.resonance`), part of every loop tuned and checked
        and of the gains returned (the result's ``plant`` includes it).
    damping : DampingLoop, optional
        Without ``crossover_Hz``: a damping loop ``K`` on the measured position
        (:func:`~piezodesign.controllers.resonance.design_damping_loop`), part of every loop
        tuned and checked, which is then the loop broken at the plant's input,
        ``(C F + K) ZOH{G} z^{-d}``, and of the gains returned.

    Returns
    -------
    TuningResult
        The tuned PI and its loop analysis (with ``corner_margins`` when ``corners`` is given).

    Raises
    ------
    DesignError
        When no PI meets the specification; the message gives the achievable margins and
        the resonance that limits them.
    ConfigError
        For a non-finite or out-of-range argument (named).
    """
    import control
    P = loop_plant(plant_tf, dt_s=dt_s, delay_samples=delay_samples)
    d = int(delay_samples)
    dt = float(P.dt)
    P_axis = P
    if (resonance_filter is not None or damping is not None) and crossover_Hz is not None:
        raise ConfigError("resonance_filter and damping apply to the largest-integral-gain PI (no crossover_Hz)")
    if resonance_filter is not None:
        P = P * control.tf(*resonance_filter.discrete(dt), dt)
    gm, ms = _gm_spec(gain_margin_dB, max_sensitivity)
    fc = None if crossover_Hz is None else _crossover("crossover_Hz", crossover_Hz, dt)
    pm = number("phase_margin_deg", phase_margin_deg, optional=True)
    if pm is not None and not 0 < pm < 180:
        raise ConfigError(f"phase_margin_deg must be between 0 and 180, got {phase_margin_deg!r}")
    if pm is not None and fc is None:
        raise ConfigError("phase_margin_deg needs crossover_Hz (a PI is placed by crossover and margin)")
    loop = _Loop(P, _damping_polys(damping, P_axis, P))
    spec = {"kind": "PI", "crossover_Hz": fc, "phase_margin_deg": pm, "gain_margin_dB": gm,
            "max_sensitivity": ms}
    analyse = lambda g, notes=(): _analyze(g, P, d, spec, notes, damping,  # noqa: E731
                                           P_axis if resonance_filter is not None else None)
    scale = lambda g, f: PIDGains(kp=g.kp * f, ki=g.ki * f, name=g.name)  # noqa: E731
    res_txt = _resonance_text(loop)
    lim_txt = _limits_text(gm, ms)

    corners = tuple(corners)
    pm_min = number("phase_margin_min_deg", phase_margin_min_deg, nonneg=True, optional=True)
    if (corners or pm_min is not None) and fc is not None:
        raise ConfigError("corners and phase_margin_min_deg apply to the largest-integral-gain PI"
                          " (no crossover_Hz)")
    where = f" at {len(corners)} corners" if corners else ""
    if pm_min is not None:
        lim_txt += f" and phase margin >= {pm_min:g} deg"

    def max_ki():
        k, rho = _best_pi(loop, gm, ms, name, _corner_loops(corners, dt, resonance_filter, damping), pm_min)
        if rho is None:
            return None
        note = f"largest ki over {len(_pi_shapes(dt))} PI shapes (kp/ki) with {lim_txt}{where}; {res_txt}"
        if resonance_filter is not None:
            note += f"; {resonance_filter.describe()} on the error"
        if damping is not None:
            note += f"; damping loop: {damping.describe()} (margins of the loop at the plant's input)"
        res = _enforce(lambda g: analyse(g, (note,)), _pi_gains(rho * k, k, name), gm, ms, scale)
        res = _enforce_corners(res, corners, gm, ms, pm_min, scale, lambda g: analyse(g, (note,)),
                               f"the PI with {lim_txt}", resonance_filter, damping)
        if resonance_filter is not None:
            import dataclasses
            res = dataclasses.replace(res, gains=dataclasses.replace(res.gains, resonance_filter=resonance_filter))
        return res

    def achievable():
        r = max_ki()
        if r is None or not r.stable:
            return f"no PI meets {lim_txt} at any crossover"
        return (f"with {lim_txt} the largest-integral-gain PI has ki = {r.gains.ki:.4g} 1/s,"
                f" kp = {r.gains.kp:.3g} and crosses over at {r.crossover_Hz:.1f} Hz"
                f" (phase margin {r.phase_margin_deg:.1f} deg)")

    if fc is None:
        r = max_ki()
        if r is None:
            raise DesignError(f"no PI controller is stable with {lim_txt}{where}; {res_txt}")
        return r

    wc = 2 * np.pi * fc
    best, best_gm, best_pm = _pi_at_crossover(loop, wc, gm, ms, name)
    if best is not None:
        reach = (f"at {fc:g} Hz the best phase margin of a PI meeting {lim_txt} is"
                 f" {best_pm:.1f} deg")
    elif np.isfinite(best_gm):
        reach = (f"no PI crossing over at {fc:g} Hz meets them: the best gain margin there is"
                 f" {best_gm:.2f} dB")
    else:
        reach = f"no stable PI crosses 0 dB at {fc:g} Hz only"
    if pm is None:
        if best is None:
            raise DesignError(f"no PI with crossover {fc:g} Hz meets {lim_txt}: {reach}; {res_txt};"
                              f" {achievable()}")
        note = f"largest ki among PI shapes crossing over at {fc:g} Hz with {lim_txt}; {res_txt}"
        return _enforce(lambda g: analyse(g, (note,)), best, gm, ms, scale)

    # exact placement at (fc, pm)
    Cstar, Pc = _required_C(loop, wc, pm)
    Iw = _Loop.term_at(np.exp(1j * wc * dt), dt, "I")  # per unit ki
    ki = Cstar.imag / Iw.imag
    kp = Cstar.real - ki * Iw.real
    what = f"PI with crossover {fc:g} Hz and phase margin {pm:g} deg"
    ph = np.degrees(np.angle(Cstar))
    if ki <= 0:
        raise DesignError(
            f"{what}: the controller would need {ph:+.1f} deg of phase at the crossover (the"
            f" plant with ZOH and {d} period(s) of delay has {np.degrees(np.angle(Pc)):.1f} deg"
            f" there), but a PI only lags (0 to -90 deg); {reach}; {res_txt}; {achievable()}")
    if kp < 0:
        raise DesignError(
            f"{what}: the controller would need {ph:+.1f} deg of phase at the crossover, more lag"
            f" than pure integral action (-90 deg): lower the phase margin or raise the crossover;"
            f" {reach}; {res_txt}; {achievable()}")
    gains = PIDGains(kp=kp, ki=ki, name=name)
    result = analyse(gains, (f"placed L at 1 /_ {-180 + pm:g} deg at {fc:g} Hz",))
    Lw = (kp + ki * dt * loop.z / (loop.z - 1.0)) * loop.Pw
    if not _single_crossover(loop, Lw, wc):
        below = loop.w < 0.98 * wc
        i = int(np.argmin(np.abs(Lw[below])))
        raise DesignError(
            f"{what}: it needs kp = {kp:.4g} and ki = {ki:.4g} 1/s, and then |L| is not above 0 dB"
            f" below the crossover: it falls to {20 * np.log10(abs(Lw[below][i])):.1f} dB at"
            f" {loop.w[below][i] / 2 / np.pi:.3g} Hz, so {fc:g} Hz is no bandwidth, only the"
            f" resonance peak reaching 0 dB (gain margin {result.gain_margin_dB:.2f} dB, peak"
            f" sensitivity {result.max_sensitivity:.3f}); {reach}; {res_txt}; {achievable()}")
    _check(result, gm, ms, what, f"{reach}; {res_txt}; {achievable()}")
    return result


# ---------------------------------------------------------------- PD
def tune_pd(plant_tf, crossover_Hz, phase_margin_deg, *, tf_s=None, gain_margin_dB=6.0,
            max_sensitivity=None, dt_s=None, delay_samples, name="PD"):
    """Place a PD ``kp + kd s/(tf_s s + 1)`` at a crossover with a phase margin (exact).

    ``L(e^{j w_c T}) = 1 ∠(-180° + PM)`` gives ``kp`` and ``kd`` from two linear equations for
    the discrete (backward-Euler) controller; then stability, gain margin and peak
    sensitivity are checked.  ``tf_s`` defaults to ``1/(10 w_c)`` (filter corner a decade
    above the crossover).

    Parameters
    ----------
    plant_tf : control.LTI
        The compensated axis ``G`` (continuous, e.g. ``plant.axis_model``) or its ZOH
        discretisation.
    crossover_Hz : float
        Gain-crossover frequency (Hz), below the Nyquist frequency.
    phase_margin_deg : float
        Phase margin at the crossover (deg), between 0 and 180.
    tf_s : float, optional
        Derivative filter time constant (s).
    gain_margin_dB : float or None, optional
        Required gain margin (dB), checked; None to drop it.
    max_sensitivity : float or None, optional
        Largest allowed ``|1/(1 + L)|``, checked; None to drop it.
    dt_s : float, optional
        Control period (required for a continuous plant).
    delay_samples : int
        Computation delay in periods.
    name : str, optional
        Name of the controller.

    Returns
    -------
    TuningResult
        The placed PD and its loop analysis.

    Raises
    ------
    DesignError
        When the required phase cannot be reached with ``kp, kd >= 0`` or the margins fail.
    ConfigError
        For a non-finite or out-of-range argument (named).
    """
    P = loop_plant(plant_tf, dt_s=dt_s, delay_samples=delay_samples)
    d = int(delay_samples)
    dt = float(P.dt)
    fc = _crossover("crossover_Hz", crossover_Hz, dt)
    pm = number("phase_margin_deg", phase_margin_deg)
    if not 0 < pm < 180:
        raise ConfigError(f"phase_margin_deg must be between 0 and 180, got {phase_margin_deg!r}")
    gm, ms = _gm_spec(gain_margin_dB, max_sensitivity)
    wc = 2 * np.pi * fc
    tf = 1.0 / (10 * wc) if tf_s is None else number("tf_s", tf_s, positive=True)
    loop = _Loop(P)
    Cstar, Pc = _required_C(loop, wc, pm)
    Dw = _Loop.term_at(np.exp(1j * wc * dt), dt, "D", tf)  # per unit kd
    kd = Cstar.imag / Dw.imag
    kp = Cstar.real - kd * Dw.real
    what = f"PD with crossover {fc:g} Hz and phase margin {pm:g} deg"
    ph = np.degrees(np.angle(Cstar))
    if kd < 0:
        raise DesignError(f"{what}: the controller would need {ph:+.1f} deg (lag) at the crossover;"
                          f" a PD only leads: lower the crossover or raise the phase margin")
    if kp < 0:
        lead = np.degrees(np.angle(Dw))
        raise DesignError(f"{what}: the controller would need {ph:+.1f} deg of lead at the crossover,"
                          f" more than the filtered derivative gives there ({lead:.1f} deg with"
                          f" tf_s = {tf:.3g} s); {_resonance_text(loop)}")
    gains = PIDGains(kp=kp, kd=kd, tf_s=tf, name=name)
    spec = {"kind": "PD", "crossover_Hz": fc, "phase_margin_deg": pm, "gain_margin_dB": gm,
            "max_sensitivity": ms, "tf_s": tf}
    result = _analyze(gains, P, d, spec, (f"placed L at 1 /_ {-180 + pm:g} deg at {fc:g} Hz",))
    _check(result, gm, ms, what, _resonance_text(loop))
    return result


def best_pd(plant_tf, *, gain_margin_dB=6.0, phase_margin_deg=30.0, max_sensitivity=None,
            tf_s=None, dt_s=None, delay_samples, name="PD", corners=(), rate_limit=None):
    """The PD with the largest ``kp`` that is stable and meets the margins.

    ``kp`` sets what the PD leaves of a low-frequency disturbance, ``1/(1 + kp)``.  The
    search runs over the derivative zero ``kp/kd`` (and the filter time constant, over
    ``(0.2, 0.5, 1, 2, 5)`` control periods unless ``tf_s`` is given); for each shape the
    gain margin gives the largest ``kp`` explicitly and the phase-margin and peak-sensitivity
    limits are met by bisection (with ``corners``: two filter time constants, 0.5 and 2
    periods, and 21 derivative zeros).  ``phase_margin_deg`` is a lower limit here (default 30 deg;
    without one the largest ``kp`` at 6 dB has a phase margin near 14 deg and Ms near 4.5 on
    the default stage).

    Parameters
    ----------
    plant_tf : control.LTI
        The compensated axis ``G`` (continuous, e.g. ``plant.axis_model``) or its ZOH
        discretisation.
    gain_margin_dB : float or None, optional
        Required gain margin (dB); None to drop it.
    phase_margin_deg : float or None, optional
        Least phase margin (deg); None to drop it.
    max_sensitivity : float or None, optional
        Largest allowed ``|1/(1 + L)|``; None to drop it.
    tf_s : float, optional
        Derivative filter time constant (s); searched when omitted.
    dt_s : float, optional
        Control period (required for a continuous plant).
    delay_samples : int
        Computation delay in periods.
    name : str, optional
        Name of the controller.
    corners : sequence of CornerAxis, optional
        The corners of an uncertainty set (:func:`~piezodesign.controllers.robust.corner_axes`)
        where the loop must meet the same limits too; the result is re-checked exactly at each.
    rate_limit : (float, float), optional
        ``(slew_V_per_s, half_range_V)`` of the amplifier: the loop (nominal and at every corner)
        must then also keep the gain margin to the slew limit's describing-function locus over
        the amplitudes the voltage range allows (:func:`rate_limit_margin`).  A PD with a large
        ``kp`` on a lightly damped resonance meets its linear margins and still diverges once a
        transient drives the command into the slew limit (``slow_light_50k``: ``kp`` 3.7, 1050 um
        of error on the multisine task); None (default): not checked.

    Returns
    -------
    TuningResult
        The best PD found and its loop analysis (with ``corner_margins`` when ``corners`` is given).

    Raises
    ------
    DesignError
        When no PD in the search is stable and meets the limits.
    ConfigError
        For a non-finite or out-of-range argument (named).
    """
    P = loop_plant(plant_tf, dt_s=dt_s, delay_samples=delay_samples)
    d = int(delay_samples)
    dt = float(P.dt)
    gm, ms = _gm_spec(gain_margin_dB, max_sensitivity)
    pm = number("phase_margin_deg", phase_margin_deg, optional=True)
    if pm is not None and not 0 <= pm < 180:
        raise ConfigError(f"phase_margin_deg must be between 0 and 180, got {phase_margin_deg!r}")
    # with corners each shape is checked at every corner: a coarser search
    tfs = [f * dt for f in ((0.5, 2.0) if corners else (0.2, 0.5, 1.0, 2.0, 5.0))] if tf_s is None else \
        [number("tf_s", tf_s, positive=True)]
    loop = _Loop(P)
    corners = tuple(corners)
    loops = [loop] + _corner_loops(corners, dt)
    if rate_limit is not None:
        rate_limit = (number("rate_limit[0] (slew_V_per_s)", rate_limit[0], positive=True),
                      number("rate_limit[1] (half_range_V)", rate_limit[1], positive=True))
        for lp in loops:
            lp.rate_limit = rate_limit
    nyq = np.pi / dt
    best = (0.0, None)
    n_zeros = 20 if corners else 60   # fewer derivative zeros when each is checked at every corner
    for tf in tfs:
        Ds = [(lp.z - 1.0) / (lp.z - tf / (tf + dt)) / (tf + dt) for lp in loops]
        for sigma in [0.0] + list(1.0 / np.logspace(np.log10(nyq), 1, n_zeros)):
            L0w = [(1.0 + sigma * D) * lp.Pw for D, lp in zip(Ds, loops)]

            def make(k, s=sigma, t=tf):
                return PIDGains(kp=k, kd=s * k, tf_s=t, name=name)
            k = _max_gain(loops, make, L0w, gm, ms, None if pm is None else pm + 0.02,
                          floor=best[0] if corners else 0.0)
            if k > best[0]:
                best = (k, make(k))
    if best[1] is None:
        raise DesignError(f"no PD is stable with gain margin {gm} dB, phase margin >= {pm} deg and"
                          f" peak sensitivity {ms}; {_resonance_text(loop)}")
    spec = {"kind": "PD", "gain_margin_dB": gm, "phase_margin_deg_min": pm, "max_sensitivity": ms}
    note = (f"largest kp over {len(tfs)} filter time constant(s) x {n_zeros + 1} derivative zeros with gain"
            f" margin >= {gm} dB, phase margin >= {pm} deg, peak sensitivity <= {ms};"
            f" {_resonance_text(loop)}")
    scale = lambda g, f: PIDGains(kp=g.kp * f, kd=g.kd * f, tf_s=g.tf_s, name=g.name)  # noqa: E731
    res = _enforce(lambda g: _analyze(g, P, d, spec, (note,)),
                   best[1], gm, ms, scale)
    res = _enforce_corners(res, corners, gm, ms, pm, scale, lambda g: _analyze(g, P, d, spec, (note,)),
                           "the best PD")
    if rate_limit is not None:
        import dataclasses
        worst = min(rate_limit_margin(lp.Pw * _c_at(res.gains, lp), lp.w, *rate_limit) for lp in loops)
        res = dataclasses.replace(res, notes=res.notes + (
            f"margin to the slew limit's describing-function locus ({rate_limit[0]:g} V/s over"
            f" +-{rate_limit[1]:g} V): {20 * np.log10(worst):.2f} dB at the worst of {len(loops)} loop(s)"
            f" (held >= {6.0 if gm is None else gm} dB)",))
    if pm is not None and res.phase_margin_deg < pm - 0.01:
        raise DesignError(f"the best PD found misses the phase margin on re-check"
                          f" ({res.phase_margin_deg:.2f} < {pm} deg)")
    return res


# ---------------------------------------------------------------- the paper's comparators
def design_comparators(stage, *, pd_gain_margin_dB=6.0, pd_phase_margin_deg=30.0,
                       pi_gain_margin_dB=6.0, pi_max_sensitivity=2.0):
    """PD and PI comparators (Section 4.2, Fig. 15) for ``stage``, per axis, with their analyses.

    PD: the largest-``kp`` PD with >= 6 dB gain margin and >= 30 deg phase margin
    (:func:`best_pd`).  PI: the largest-``ki`` PI with >= 6 dB gain margin and peak
    sensitivity <= 2 (:func:`tune_pi` without a crossover): integral action on top of the
    inverse feedforward, ``kp`` about 0.  Both on the stage's ZOH loop with its delay.
    Raise the margins (e.g. PI 10 dB / 1.5, PD 45 deg) for a plant whose compensated gain
    is less certain than the linear model says.

    Parameters
    ----------
    stage : Stage
        The stage; its axes' linear models, control period and delay are used.
    pd_gain_margin_dB, pd_phase_margin_deg : float, optional
        The PD's least gain margin (dB) and phase margin (deg).
    pi_gain_margin_dB, pi_max_sensitivity : float, optional
        The PI's least gain margin (dB) and largest peak sensitivity.

    Returns
    -------
    (pd_results, pi_results) : two tuples of two TuningResult (x, y)

    Raises
    ------
    DesignError
        When no PD or PI meets its limits on an axis.
    """
    import dataclasses
    dt = stage.control_period_s
    d = int(stage.delay_samples)
    pd, pi = [], []
    done = {}
    for i, ax in enumerate("xy"):
        G = axis_model(stage, i)
        key = (tuple(np.ravel(G.num[0][0])), tuple(np.ravel(G.den[0][0])))
        if key not in done:  # identical axes are tuned once
            done[key] = (
                best_pd(G, gain_margin_dB=pd_gain_margin_dB, phase_margin_deg=pd_phase_margin_deg,
                        dt_s=dt, delay_samples=d, name="PD"),
                tune_pi(G, gain_margin_dB=pi_gain_margin_dB, max_sensitivity=pi_max_sensitivity,
                        dt_s=dt, delay_samples=d, name="PI"))
        for out, r in zip((pd, pi), done[key]):
            named = dataclasses.replace(r.gains, name=f"{r.gains.name}_{ax}")
            out.append(dataclasses.replace(r, gains=named))
    return tuple(pd), tuple(pi)


def default_comparators(stage):
    """``(pd_gains, pi_gains)``, each a pair of :class:`PIDGains` (x, y), from :func:`design_comparators`.

    Parameters
    ----------
    stage : Stage
        The stage.

    Returns
    -------
    (tuple of two PIDGains, tuple of two PIDGains)
        The PD and PI gains of X and Y, with the default margins.

    Raises
    ------
    DesignError
        As :func:`design_comparators`.
    """
    pd, pi = design_comparators(stage)
    return tuple(r.gains for r in pd), tuple(r.gains for r in pi)

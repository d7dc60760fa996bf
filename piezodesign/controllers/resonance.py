"""Resonance handling: a second-order filter on the feedback signal, designed over an uncertainty set.

The lightly damped resonance of a piezo stage caps the integral action of every
controller here: with ``|G(j w_n)| = 1 / (2 zeta)`` a loop ``ki / s`` has
``|L(j w_n)| ~ ki / (2 zeta w_n)``, so a gain margin caps ``ki`` near ``zeta w_n``.  Over an
uncertainty set the cap is set by the corner with the lowest, least damped resonance.

:class:`ResonanceFilter` is the building block: a biquad that the compiled controller
step runs on its feedback signal (the error of the PI, the sliding variable ``S`` of
SMC+RBF; :func:`piezodesign.kernels.filters.biquad_step`), either

* ``"lowpass"``: ``w_f^2 / (s^2 + 2 zeta_f w_f s + w_f^2)``, a roll-off below the lowest
  resonance of the set, which attenuates the resonance wherever in the set it falls; or
* ``"notch"``: ``(s^2 + 2 zeta_z w_f s + w_f^2) / (s^2 + 2 zeta_f w_f s + w_f^2)``, deep at
  ``w_f`` and as wide as ``zeta_f`` makes it.

:func:`design_resonance_filter` measures, for each candidate, the largest integral gain
meeting the margins at every corner of the set, and keeps the best.  On the default stage
and set (the resonance between about 260 and 830 Hz over the corners: ±30 % at fixed mass,
±50 % mass) a notch at the nominal resonance cannot cover the spread; the low-pass wins
(see the numbers the design records).  Both are discretised by Tustin's method prewarped at
``w_f``; the static gain is 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError

__all__ = ["ResonanceFilter", "IDENTITY", "filter_coefficients", "run_filter", "design_resonance_filter", "coupling_filter",
           "choose_coupling_read",
           "COUPLING_FILTER_FRACTION", "DampingLoop", "NO_DAMPING", "damping_coefficients", "damping_ratios",
           "design_damping_loop"]

#: The biquad coefficients ``(b0, b1, b2, a1, a2)`` of no filter.
IDENTITY = (1.0, 0.0, 0.0, 0.0, 0.0)
#: The biquad coefficients of no damping loop (its output is 0).
NO_DAMPING = (0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ResonanceFilter:
    """A second-order filter on a controller's feedback signal.

    Parameters
    ----------
    kind : {"lowpass", "notch"}
        The shape (see the module docstring).
    freq_Hz : float
        Corner (low-pass) or centre (notch) frequency ``w_f / 2 pi`` (Hz).
    damping_ratio : float, optional
        Damping of the poles ``zeta_f`` (default 0.7).
    notch_damping_ratio : float, optional
        Damping of the zeros ``zeta_z`` of a notch (default 0.05; 0 for an infinitely deep notch).

    Raises
    ------
    ConfigError
        For an unknown kind or a figure out of its range.
    """

    kind: str
    freq_Hz: float
    damping_ratio: float = 0.7
    notch_damping_ratio: float = 0.05

    def __post_init__(self):
        if self.kind not in ("lowpass", "notch"):
            raise ConfigError(f"ResonanceFilter.kind must be 'lowpass' or 'notch', got {self.kind!r}")
        object.__setattr__(self, "freq_Hz", number("ResonanceFilter.freq_Hz", self.freq_Hz, positive=True))
        object.__setattr__(self, "damping_ratio",
                           number("ResonanceFilter.damping_ratio", self.damping_ratio, positive=True))
        object.__setattr__(self, "notch_damping_ratio",
                           number("ResonanceFilter.notch_damping_ratio", self.notch_damping_ratio, nonneg=True))

    def continuous(self):
        """The filter's continuous-time numerator and denominator (highest power first).

        Returns
        -------
        (ndarray, ndarray)
        """
        w = 2 * np.pi * self.freq_Hz
        den = np.array([1.0, 2 * self.damping_ratio * w, w * w])
        num = np.array([0.0, 0.0, w * w]) if self.kind == "lowpass" else \
            np.array([1.0, 2 * self.notch_damping_ratio * w, w * w])
        return num, den

    def coefficients(self, dt_s):
        """The biquad ``(b0, b1, b2, a1, a2)`` the kernel runs (Tustin, prewarped at ``freq_Hz``).

        Parameters
        ----------
        dt_s : float
            Control period (s).

        Returns
        -------
        tuple of five float

        Raises
        ------
        ConfigError
            If ``freq_Hz`` is not below the Nyquist frequency.
        """
        return _tustin(self.continuous(), self.freq_Hz, dt_s, "ResonanceFilter")

    def discrete(self, dt_s):
        """The filter the kernel runs as numerator and denominator in ``z`` (highest power first).

        Parameters
        ----------
        dt_s : float
            Control period (s).

        Returns
        -------
        (ndarray, ndarray)
        """
        return _in_z(self.coefficients(dt_s))

    def describe(self):
        """The filter in one phrase.

        Returns
        -------
        str
        """
        if self.kind == "lowpass":
            return f"second-order low-pass at {self.freq_Hz:.4g} Hz (zeta {self.damping_ratio:g})"
        return (f"notch at {self.freq_Hz:.4g} Hz (pole damping {self.damping_ratio:g}, zero damping"
                f" {self.notch_damping_ratio:g})")

    def to_dict(self):
        """The constructor's keyword arguments.

        Returns
        -------
        dict
        """
        return {"kind": self.kind, "freq_Hz": self.freq_Hz, "damping_ratio": self.damping_ratio,
                "notch_damping_ratio": self.notch_damping_ratio}

    @classmethod
    def coerce(cls, value, owner="resonance_filter"):
        """A filter from a filter, its dict, or None.

        Parameters
        ----------
        value : ResonanceFilter, dict or None
            What a gains object or an artefact holds.
        owner : str, optional
            Name for messages.

        Returns
        -------
        ResonanceFilter or None

        Raises
        ------
        ConfigError
            For anything else, or a dict with unknown keys.
        """
        if value is None or isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = sorted(set(value) - {"kind", "freq_Hz", "damping_ratio", "notch_damping_ratio"})
            if unknown:
                raise ConfigError(f"{owner}: unknown key {unknown[0]!r}")
            return cls(**value)
        raise ConfigError(f"{owner} must be a ResonanceFilter, its dict or None, got {type(value).__name__}")


def filter_coefficients(resonance_filter, dt_s):
    """The biquad coefficients of a filter, or of the identity for None.

    Parameters
    ----------
    resonance_filter : ResonanceFilter or None
        The filter.
    dt_s : float
        Control period (s).

    Returns
    -------
    tuple of five float
    """
    return IDENTITY if resonance_filter is None else resonance_filter.coefficients(dt_s)


def run_filter(resonance_filter, x, dt_s):
    """A filter run on a sampled signal as the compiled step runs it: from rest at the first sample.

    The same difference equation as :func:`piezodesign.kernels.filters.biquad_step`, on a whole
    record at once (``scipy.signal.lfilter``), for the analyses that read a logged run.

    Parameters
    ----------
    resonance_filter : ResonanceFilter or None
        The filter; None passes the signal through.
    x : array_like
        The signal, one sample per control period.
    dt_s : float
        Control period (s).

    Returns
    -------
    ndarray
        The filtered signal (a copy of ``x`` for None).
    """
    x = np.array(x, dtype=float)
    if resonance_filter is None or x.size == 0:
        return x
    from scipy.signal import lfilter, lfilter_zi
    b, a = resonance_filter.discrete(dt_s)
    return lfilter(b, a, x, zi=lfilter_zi(b, a) * x[0])[0]


#: Low-pass corners tried, as fractions of the lowest resonance over the corners.
LOWPASS_FRACTIONS = (0.15, 0.25, 0.35, 0.45, 0.6)
#: Notches tried: pole damping ratios, centred at the nominal resonance.
NOTCH_DAMPING = (0.5, 1.0, 2.0)


def design_resonance_filter(corners, dt_s, *, gain_margin_dB=6.0, phase_margin_deg=30.0,
                            max_sensitivity=2.0):
    """The filter that lets an integral loop reach the largest gain at every corner, measured.

    Each candidate (none; a low-pass at each of :data:`LOWPASS_FRACTIONS` of the lowest
    resonance over the corners; a notch at the nominal resonance with each pole damping of
    :data:`NOTCH_DAMPING`) is measured by the largest ``ki`` of the loop ``F(z) ki T z/(z-1)
    P(z)`` meeting the limits on a dense grid at every corner; the best is kept.

    Parameters
    ----------
    corners : sequence of CornerAxis
        The corners (:func:`piezodesign.controllers.robust.corner_axes`), the nominal first.
    dt_s : float
        Control period (s).
    gain_margin_dB, phase_margin_deg, max_sensitivity : float or None, optional
        The limits.

    Returns
    -------
    best : ResonanceFilter or None
        None when no filter beats none.
    measured : list of (str, float)
        Each candidate's description and its largest ``ki`` (1/s).
    """
    from piezodesign.controllers.pid import PIDGains
    from piezodesign.controllers.tuning import _Loop, _max_gain, loop_plant
    import control
    dt = number("dt_s", dt_s, positive=True)
    f_low = min(c.w_rad_s for c in corners) / (2 * np.pi)
    f_nom = corners[0].w_rad_s / (2 * np.pi)
    cands = [None] + [ResonanceFilter("lowpass", f * f_low) for f in LOWPASS_FRACTIONS] + \
        [ResonanceFilter("notch", f_nom, z) for z in NOTCH_DAMPING if f_nom < 0.45 / dt]
    plants = [loop_plant(c.plant_tf(), dt_s=dt, delay_samples=c.delay_samples) for c in corners]
    measured, best = [], (0.0, None)
    for F in cands:
        loops = []
        for P in plants:
            if F is not None:
                fn, fd = F.discrete(dt)
                P = P * control.tf(fn, fd, dt)
            loops.append(_Loop(P))
        L0 = [lp.dt * lp.z / (lp.z - 1.0) * lp.Pw for lp in loops]
        k = _max_gain(loops, lambda k: PIDGains(ki=k), L0, gain_margin_dB, max_sensitivity,
                      None if phase_margin_deg is None else phase_margin_deg + 0.02)
        measured.append(("none" if F is None else F.describe(), float(k)))
        if k > best[0] * 1.05 or (best[1] is None and F is None):
            best = (k, F)
    return best[1], measured


#: Corner of the coupling input's low-pass, as a fraction of the lowest resonance over the corners.
COUPLING_FILTER_FRACTION = 0.45


def coupling_filter(corners, fraction=COUPLING_FILTER_FRACTION):
    """The low-pass on the other axis' measured position that a comparator's coupling compensation reads.

    A second-order low-pass (damping 0.7) at ``fraction`` of the lowest resonance over the
    corners: the coupling acts at the reference's frequencies, far below, while compensating
    a measurement a period or two old at the resonance closes a loop through both axes'
    resonances (:mod:`piezodesign.controllers.pid`).

    Parameters
    ----------
    corners : sequence of CornerAxis
        The corners of every axis (:func:`piezodesign.controllers.robust.corner_axes`).
    fraction : float, optional
        The corner frequency over the lowest resonance, in ``(0, 1)``.

    Returns
    -------
    ResonanceFilter

    Raises
    ------
    ConfigError
        For no corners or a fraction outside ``(0, 1)``.
    """
    f = number("fraction", fraction, positive=True)
    if not f < 1.0:
        raise ConfigError(f"fraction must be below 1, got {fraction!r}")
    corners = list(corners)
    if not corners:
        raise ConfigError("coupling_filter needs at least one corner")
    return ResonanceFilter("lowpass", f * min(c.w_rad_s for c in corners) / (2 * np.pi))


# ---------------------------------------------------------------- the damping loop
@dataclass(frozen=True)
class DampingLoop:
    """A damping loop: a biquad ``K(z)`` on the measured position, subtracted from the command.

    The controller's command becomes ``u - K(z) y`` (um): the loop ``K P`` adds damping to the
    resonance whatever the reference, and the feedforward is untouched where ``K`` has no
    gain.  Two shapes (Tustin, prewarped at ``freq_Hz``):

    * ``"velocity"``: ``K(s) = gain w_h^2 s / (s^2 + 2 zeta_h w_h s + w_h^2)``, velocity feedback
      (``gain`` in s) rolled off at ``w_h``, far above the resonances; no static gain.  On
      ``w^2/(s^2 + 2 zeta w s + w^2)`` it adds about ``gain w / 2`` to the damping ratio,
      wherever in the set the resonance falls; the delay caps ``gain`` at the fastest corner.
    * ``"ppf"``: positive position feedback ``K(s) = -gain w_f^2 / (s^2 + 2 zeta_f w_f s + w_f^2)``
      (``gain`` dimensionless) tuned to one resonance; static gain ``-gain``.

    Parameters
    ----------
    kind : {"velocity", "ppf"}
        The shape.
    gain : float
        ``kv`` (s) of the velocity feedback or the PPF gain, positive.
    freq_Hz : float
        Roll-off (velocity) or tuning (PPF) frequency (Hz).
    damping_ratio : float, optional
        Damping of the filter's poles (default 0.7).

    Raises
    ------
    ConfigError
        For an unknown kind or a figure out of its range.
    """

    kind: str
    gain: float
    freq_Hz: float
    damping_ratio: float = 0.7

    def __post_init__(self):
        if self.kind not in ("velocity", "ppf"):
            raise ConfigError(f"DampingLoop.kind must be 'velocity' or 'ppf', got {self.kind!r}")
        for f in ("gain", "freq_Hz", "damping_ratio"):
            object.__setattr__(self, f, number(f"DampingLoop.{f}", getattr(self, f), positive=True))

    def continuous(self):
        """``K(s)``'s numerator and denominator (highest power first).

        Returns
        -------
        (ndarray, ndarray)
        """
        w = 2 * np.pi * self.freq_Hz
        den = np.array([1.0, 2 * self.damping_ratio * w, w * w])
        num = np.array([0.0, self.gain * w * w, 0.0]) if self.kind == "velocity" else \
            np.array([0.0, 0.0, -self.gain * w * w])
        return num, den

    def coefficients(self, dt_s):
        """The biquad ``(b0, b1, b2, a1, a2)`` the kernel runs
        (:func:`piezodesign.kernels.filters.damping_step`; Tustin, prewarped at ``freq_Hz``).

        Parameters
        ----------
        dt_s : float
            Control period (s).

        Returns
        -------
        tuple of five float

        Raises
        ------
        ConfigError
            If ``freq_Hz`` is not below the Nyquist frequency.
        """
        return _tustin(self.continuous(), self.freq_Hz, dt_s, "DampingLoop")

    def discrete(self, dt_s):
        """``K(z)`` as numerator and denominator in ``z`` (highest power first).

        Parameters
        ----------
        dt_s : float
            Control period (s).

        Returns
        -------
        (ndarray, ndarray)
        """
        return _in_z(self.coefficients(dt_s))

    def describe(self):
        """The loop in one phrase.

        Returns
        -------
        str
        """
        if self.kind == "velocity":
            return (f"velocity feedback {self.gain:.4g} s on the position, rolled off at {self.freq_Hz:.4g} Hz"
                    f" (zeta {self.damping_ratio:g})")
        return f"PPF gain {self.gain:.3g} at {self.freq_Hz:.4g} Hz (zeta {self.damping_ratio:g})"

    def to_dict(self):
        """The constructor's keyword arguments.

        Returns
        -------
        dict
        """
        return {"kind": self.kind, "gain": self.gain, "freq_Hz": self.freq_Hz, "damping_ratio": self.damping_ratio}

    @classmethod
    def coerce(cls, value, owner="damping"):
        """A damping loop from a loop, its dict, or None.

        Parameters
        ----------
        value : DampingLoop, dict or None
            What a gains object or an artefact holds.
        owner : str, optional
            Name for messages.

        Returns
        -------
        DampingLoop or None

        Raises
        ------
        ConfigError
            For anything else, or a dict with unknown or missing keys.
        """
        if value is None or isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = sorted(set(value) - {"kind", "gain", "freq_Hz", "damping_ratio"})
            if unknown:
                raise ConfigError(f"{owner}: unknown key {unknown[0]!r}")
            missing = sorted({"kind", "gain", "freq_Hz"} - set(value))
            if missing:
                raise ConfigError(f"{owner}: missing key {missing[0]!r}")
            return cls(**value)
        raise ConfigError(f"{owner} must be a DampingLoop, its dict or None, got {type(value).__name__}")


def _in_z(coefficients):
    """A biquad ``(b0, b1, b2, a1, a2)`` as numerator and denominator in ``z`` (highest power first)."""
    b0, b1, b2, a1, a2 = coefficients
    return np.array([b0, b1, b2]), np.array([1.0, a1, a2])


def _tustin(numden, f_Hz, dt_s, owner):
    """Biquad coefficients of a second-order ``num/den`` (s), Tustin prewarped at ``f_Hz``."""
    dt = number("dt_s", dt_s, positive=True)
    if f_Hz >= 0.5 / dt:
        raise ConfigError(f"{owner}.freq_Hz = {f_Hz:g} Hz must be below the Nyquist frequency {0.5 / dt:g} Hz")
    w = 2 * np.pi * f_Hz
    c = w / np.tan(w * dt / 2)            # s = c (z - 1) / (z + 1), exact at w

    def tustin(p):
        a2, a1, a0 = p                     # a2 s^2 + a1 s + a0
        return np.array([a2 * c * c + a1 * c + a0, 2 * (a0 - a2 * c * c), a2 * c * c - a1 * c + a0])
    num, den = numden
    b, a = tustin(num), tustin(den)
    b, a = b / a[0], a / a[0]
    return float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2])


def damping_coefficients(damping, dt_s):
    """The biquad coefficients of a damping loop, or :data:`NO_DAMPING` for None.

    Parameters
    ----------
    damping : DampingLoop or None
        The loop.
    dt_s : float
        Control period (s).

    Returns
    -------
    tuple of five float
    """
    return NO_DAMPING if damping is None else damping.coefficients(dt_s)


def damping_ratios(damping, corners, dt_s):
    """The least damping ratio of each corner's resonance with the damping loop closed alone.

    The closed-loop poles of ``1 + K(z) ZOH{G_c}(z) z^{-d_c}`` near each corner's resonance
    (imaginary part of ``ln(z)/T`` between 0.5 and 2 times ``w_n``), read as ``-Re s/|s|``.

    Parameters
    ----------
    damping : DampingLoop or None
        The loop (None: the open-loop resonances).
    corners : sequence of CornerAxis
        The corners.
    dt_s : float
        Control period (s).

    Returns
    -------
    ndarray
        One damping ratio per corner; ``-inf`` where the loop alone is unstable.
    """
    from piezodesign.controllers.tuning import loop_plant
    kn, kd = (np.array([0.0]), np.array([1.0])) if damping is None else damping.discrete(dt_s)
    out = []
    for c in corners:
        P = loop_plant(c.plant_tf(), dt_s=dt_s, delay_samples=c.delay_samples)
        pn, pd = np.ravel(P.num[0][0]), np.ravel(P.den[0][0])
        r = np.roots(np.polyadd(np.convolve(kd, pd), np.convolve(kn, pn)))
        if r.size and np.max(np.abs(r)) >= 1.0:
            out.append(-np.inf)
            continue
        s = np.log(r[np.abs(r) > 1e-12].astype(complex)) / dt_s
        near = s[(np.abs(s.imag) > 0.5 * c.w_rad_s) & (np.abs(s.imag) < 2 * c.w_rad_s)]
        out.append(float(np.min(-near.real / np.abs(near))) if near.size else np.inf)
    return np.array(out)


#: Velocity-feedback candidates: roll-off as a multiple of the highest resonance (held below
#: 0.4 of the sample rate) ...
VELOCITY_ROLLOFF = (4.0, 8.0)
#: ... and added damping at the highest resonance, ``gain w_max / 2``.
VELOCITY_DAMPING = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4)
#: PPF candidates: gains, tuned at the lowest resonance and at the geometric centre of the set.
PPF_GAINS = (0.1, 0.2, 0.4)


def design_damping_loop(corners, dt_s, *, gain_margin_dB=6.0, phase_margin_deg=30.0, max_sensitivity=2.0):
    """The damping loop that damps the least damped corner most, its own loop meeting the limits, measured.

    Each candidate (velocity feedback: each roll-off of :data:`VELOCITY_ROLLOFF` times each
    added damping of :data:`VELOCITY_DAMPING`; PPF: each gain of :data:`PPF_GAINS` at the
    lowest resonance and at the centre of the set) is kept when the loop ``K P`` alone is
    stable and meets the limits at every corner; the one with the largest least damping ratio
    over the corners (:func:`damping_ratios`) is returned (the limits are read only for a
    candidate that would win).  What it does for a controller
    around it is judged where that controller is tuned (the PI: on the loop ``(C F + K) P``,
    :func:`~piezodesign.controllers.tuning.tune_pi`).

    Parameters
    ----------
    corners : sequence of CornerAxis
        The corners (:func:`piezodesign.controllers.robust.corner_axes`), the nominal first.
    dt_s : float
        Control period (s).
    gain_margin_dB, phase_margin_deg, max_sensitivity : float or None, optional
        The limits on the damping loop alone.

    Returns
    -------
    best : DampingLoop or None
        None when no candidate meets the limits and damps better than none.
    measured : list of (str, float)
        Each candidate's description and its least damping ratio over the corners (``-inf``:
        unstable somewhere, or missing a limit where it would have won).
    """
    from piezodesign.controllers.robust import polynomial_margins
    from piezodesign.controllers.tuning import loop_plant
    dt = number("dt_s", dt_s, positive=True)
    corners = list(corners)
    w_lo = min(c.w_rad_s for c in corners)
    w_hi = max(c.w_rad_s for c in corners)
    f_cap = 0.4 / dt
    cands = []
    for r in VELOCITY_ROLLOFF:
        f_h = min(r * w_hi / (2 * np.pi), f_cap)
        cands += [DampingLoop("velocity", 2 * z / w_hi, f_h) for z in VELOCITY_DAMPING]
    for w_f in (w_lo, np.sqrt(w_lo * w_hi)):
        cands += [DampingLoop("ppf", g, w_f / (2 * np.pi)) for g in PPF_GAINS]
    plants = []
    for c in corners:
        P = loop_plant(c.plant_tf(), dt_s=dt, delay_samples=c.delay_samples)
        plants.append((np.ravel(P.num[0][0]), np.ravel(P.den[0][0])))
    measured, best = [], (float(np.min(damping_ratios(None, corners, dt))), None)
    for K in cands:
        kn, kd = K.discrete(dt)
        z = float(np.min(damping_ratios(K, corners, dt)))
        if z > best[0]:    # the margins only where it would win (they cost the most)
            ok = all(polynomial_margins(np.convolve(kn, pn), np.convolve(kd, pd), dt).meets(
                gain_margin_dB, phase_margin_deg, max_sensitivity) for pn, pd in plants)
            if ok:
                best = (z, K)
            else:
                z = -np.inf
        measured.append((K.describe(), z))
    return best[1], measured


# ---------------------------------------------------------------- the coupling compensation's read
#: The unfiltered read is chosen when it leaves the worst-corner peak of the cross transfer (the
#: other axis' input to this axis' position) at most this factor above the filtered read's.
COUPLING_READ_SHARE = 1.25


def _cross_loop(corners, gains, slopes, read, dt, other_open):
    """The two-axis discrete loop at one corner pair: ``(A_cl, B_w, C_x)``, the input at Y's plant
    input and the output X's position (module docstring of :func:`choose_coupling_read`)."""
    from scipy.linalg import expm
    from scipy.signal import tf2ss
    from piezodesign.controllers.tuning import pid_tf
    d = corners[0].delay_samples
    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    for i, c in enumerate(corners):
        w = c.w_rad_s
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i] = -w * w
        A[2 * i + 1, 2 * i + 1] = -2 * c.zeta * w
        A[2 * i + 1, 2 * (1 - i)] += w * w * slopes[i]      # the coupling acts at the input
        B[2 * i + 1, i] = w * w * c.gain
    M = expm(np.block([[A, B], [np.zeros((2, 6))]]) * dt)
    n = 4 + 2 * d
    Ap = np.zeros((n, n))
    Bp = np.zeros((n, 2))
    Ap[:4, :4], Bp[:4] = M[:4, :4], M[:4, 4:]
    pos = np.zeros((2, n))
    pos[0, 0] = pos[1, 2] = 1.0
    Cm = pos
    if d:                                                  # d samples of delay on the measurement
        Ap[4:6, :4] = pos[:, :4]
        for k in range(1, d):
            Ap[4 + 2 * k:6 + 2 * k, 2 + 2 * k:4 + 2 * k] = np.eye(2)
        Cm = np.zeros((2, n))
        Cm[:, 2 + 2 * d:4 + 2 * d] = np.eye(2)
    blocks = []                                            # (num, den, from axis, to axis): u_to -= H y_from
    for i in range(2):
        if i == 1 and other_open:
            continue
        C = pid_tf(gains[i], dt)
        num, den = np.ravel(C.num[0][0]), np.ravel(C.den[0][0])
        if gains[i].resonance_filter is not None:
            fn, fd = gains[i].resonance_filter.discrete(dt)
            num, den = np.convolve(num, fn), np.convolve(den, fd)
        blocks.append((num, den, i, i))
        if gains[i].damping is not None:
            blocks.append((*gains[i].damping.discrete(dt), i, i))
        fn, fd = (np.array([1.0]), np.array([1.0])) if read is None else read.discrete(dt)
        blocks.append((slopes[i] * fn, fd, 1 - i, i))
    ss = [tf2ss(np.atleast_1d(nm), np.atleast_1d(dn)) for nm, dn, _, _ in blocks]
    size = n + sum(s[0].shape[0] for s in ss)
    Acl = np.zeros((size, size))
    Acl[:n, :n] = Ap
    off = n
    for (a, b, c, dd), (_, _, j, i) in zip(ss, blocks):
        k = a.shape[0]
        Acl[:n, off:off + k] -= np.outer(Bp[:, i], np.ravel(c))
        Acl[:n, :n] -= float(np.ravel(dd)[0]) * np.outer(Bp[:, i], Cm[j])
        Acl[off:off + k, off:off + k] = a
        Acl[off:off + k, :n] += np.outer(np.ravel(b), Cm[j])
        off += k
    Bw = np.zeros(size)
    Bw[:n] = Bp[:, 1]
    Cx = np.zeros(size)
    Cx[0] = 1.0
    return Acl, Bw, Cx


def _peak(Acl, Bw, Cx, dt, n_w=3000):
    """The peak over frequency of ``|C_x (zI - A_cl)^-1 B_w|`` (``inf`` when the loop is unstable)."""
    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
        return np.inf
    eye = np.eye(Acl.shape[0])

    def mag(w):
        z = np.exp(1j * w * dt)
        rhs = np.broadcast_to(Bw.astype(complex), (w.size, Bw.size))[..., None]
        return np.abs(np.linalg.solve(z[:, None, None] * eye[None] - Acl[None], rhs)[..., 0] @ Cx)
    w = np.logspace(0, np.log10(0.999 * np.pi / dt), n_w)
    h = mag(w)
    k = int(np.argmax(h))
    return float(max(h[k], np.max(mag(np.linspace(w[max(k - 1, 0)], w[min(k + 1, w.size - 1)], 200)))))


def choose_coupling_read(corners, gains, slopes, filtered, dt_s, share=COUPLING_READ_SHARE):
    """Whether a comparator's coupling compensation reads the other axis unfiltered or through ``filtered``.

    The compensation ``-c_i y_j`` of a measurement ``d`` periods old cancels the coupling at the
    reference's frequencies either way; at the other axis' resonance the unfiltered read also
    cancels most of its ringing (a phase error of ``w_n d T`` only), but it adds a velocity-like
    cross term that, on a lightly damped fast stage, destabilises the pair of resonances.  The
    choice is read from the identified models: the two-axis loop (each axis
    ``gain w_n^2 / (s^2 + 2 zeta w_n s + w_n^2)`` at a corner, the coupling ``c_i`` acting at its
    input, ZOH, the corner's delay, each controller and the compensation through the read),
    with the other axis open loop (a voltage-driven axis, the sine task) and closed, at every
    corner.  The unfiltered read is chosen when it is stable at every corner in both and the
    peak of the transfer from the other axis' input to this axis' position is nowhere above
    ``share`` times the filtered read's.

    Parameters
    ----------
    corners : sequence of (CornerAxis, CornerAxis)
        The corners, one pair (x, y) each, the nominal first.
    gains : (PIDGains, PIDGains)
        The controllers (x, y).
    slopes : (float, float)
        The identified coupling's slope ``c_i`` of each axis (um per um).
    filtered : ResonanceFilter
        The low-pass of :func:`coupling_filter`.
    dt_s : float
        Control period (s).
    share : float, optional
        See above.

    Returns
    -------
    read : ResonanceFilter or None
        ``filtered``, or None for the unfiltered read.
    measured : dict
        ``"unfiltered"``: the larger over the two configurations (``"other_open"``, ``"both_closed"``)
        of the worst-corner peak unfiltered over filtered (``inf``: unstable at a corner);
        ``"nominal_ratio"``: the same ratio at the nominal corner.
    """
    dt = number("dt_s", dt_s, positive=True)
    out = {}
    for other_open in (True, False):
        pk = np.array([[_peak(*_cross_loop(pair, gains, slopes, r, dt, other_open), dt) for r in (filtered, None)]
                       for pair in corners])
        worst = np.max(pk, axis=0)
        key = "other_open" if other_open else "both_closed"
        out[key] = float(worst[1] / worst[0]) if np.isfinite(worst[1]) else np.inf
        out[key + "_nominal"] = float(pk[0, 1] / pk[0, 0]) if np.isfinite(pk[0, 1]) else np.inf
    out["unfiltered"] = max(out["other_open"], out["both_closed"])
    out["nominal_ratio"] = max(out["other_open_nominal"], out["both_closed_nominal"])
    return (None if out["unfiltered"] <= share else filtered), out

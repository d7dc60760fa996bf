"""Margins of a discrete loop at every corner of an uncertainty set, read exactly.

A design is robust over an :class:`~piezodesign.stage.uncertainty.UncertaintySet` when its
linearised discrete loop (ZOH plant, its computation delay, the controller the kernel runs)
is stable and meets the gain margin, the phase margin and the sensitivity peak ``Ms`` at
each corner of the set, each corner's loop built from that corner's linearised axis
(:meth:`~piezodesign.stage.uncertainty.Perturbation.linear_axis`).

The margins are read exactly, not off a frequency grid: each crossing (``|L| = 1`` for the
phase margin, the negative real axis for the gain margin) is bracketed on a dense grid and
solved to machine precision, the peak of ``|1/(1 + L)|`` below the Nyquist frequency is
refined by a bounded scalar search, and stability is read from the closed-loop poles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.errors import ConfigError

__all__ = ["CornerAxis", "LoopMargins", "CornerMargins", "corner_axes", "loop_margins",
           "polynomial_margins", "margins_over_corners"]


@dataclass(frozen=True)
class CornerAxis:
    """One corner's linearised axis: what the loop at that corner is built from.

    Parameters
    ----------
    label : str
        The corner's name (``"nominal"``, ``"corner 3"``).
    w_rad_s, zeta : float
        Natural frequency (rad/s) and damping ratio.
    gain : float
        Static gain of the compensated plant.
    delay_samples : int
        Computation delay (periods).
    """

    label: str
    w_rad_s: float
    zeta: float
    gain: float
    delay_samples: int

    def plant_tf(self):
        """The corner's compensated axis ``gain w^2 / (s^2 + 2 zeta w s + w^2)`` (continuous).

        Returns
        -------
        control.TransferFunction
        """
        import control
        w = self.w_rad_s
        return control.tf([self.gain * w * w], [1.0, 2 * self.zeta * w, w * w])

    def describe(self):
        """The corner in one phrase, for messages.

        Returns
        -------
        str
        """
        return (f"{self.label} (f_n {self.w_rad_s / 2 / np.pi:.1f} Hz, zeta {self.zeta:.3g},"
                f" gain {self.gain:.3g}, delay {self.delay_samples})")


def corner_axes(w_rad_s, zeta, gain, delay_samples, uncertainty):
    """The linearised axis at the nominal point and at every corner of ``uncertainty``.

    Parameters
    ----------
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    gain : float
        Static gain of the compensated plant at the nominal point.
    delay_samples : int
        Nominal computation delay (periods).
    uncertainty : UncertaintySet or None
        The set; None gives the nominal point alone.

    Returns
    -------
    list of CornerAxis
        The nominal first.
    """
    from piezodesign.stage.uncertainty import Perturbation
    perts = [Perturbation(label="nominal")] if uncertainty is None else uncertainty.corners()
    out = []
    for p in perts:
        w, z, g, d = p.linear_axis(w_rad_s, zeta, gain, delay_samples)
        out.append(CornerAxis(p.label, w, z, g, d))
    return out


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one discrete loop, read exactly.

    Parameters
    ----------
    gain_margin_dB : float
        Gain margin (dB; ``inf`` when ``L`` never crosses the negative real axis).
    phase_margin_deg : float
        Smallest phase margin over the gain crossovers (deg; ``inf`` with none).
    max_sensitivity : float
        Peak of ``|1 / (1 + L)|`` below the Nyquist frequency.
    max_pole_radius : float
        Largest closed-loop pole modulus.
    """

    gain_margin_dB: float
    phase_margin_deg: float
    max_sensitivity: float
    max_pole_radius: float

    @property
    def stable(self):
        """Closed-loop poles strictly inside the unit circle."""
        return self.max_pole_radius < 1.0

    def meets(self, gm_min_dB=None, pm_min_deg=None, ms_max=None):
        """Whether the loop is stable and meets every given limit.

        Parameters
        ----------
        gm_min_dB, pm_min_deg, ms_max : float or None
            The limits; None drops one.

        Returns
        -------
        bool
        """
        return self.stable and not self.failures(gm_min_dB, pm_min_deg, ms_max)

    def failures(self, gm_min_dB=None, pm_min_deg=None, ms_max=None):
        """The limits the loop misses, as phrases (empty when it meets them all).

        Parameters
        ----------
        gm_min_dB, pm_min_deg, ms_max : float or None
            The limits; None drops one.

        Returns
        -------
        list of str
        """
        out = []
        if not self.stable:
            out.append(f"the closed loop is unstable (largest pole modulus {self.max_pole_radius:.4f})")
        if gm_min_dB is not None and not self.gain_margin_dB >= gm_min_dB:
            out.append(f"gain margin {self.gain_margin_dB:.2f} dB < {gm_min_dB:g} dB")
        if pm_min_deg is not None and not self.phase_margin_deg >= pm_min_deg:
            out.append(f"phase margin {self.phase_margin_deg:.2f} deg < {pm_min_deg:g} deg")
        if ms_max is not None and not self.max_sensitivity <= ms_max:
            out.append(f"peak sensitivity Ms {self.max_sensitivity:.3f} > {ms_max:g}")
        return out

    def to_dict(self):
        """The margins as plain numbers.

        Returns
        -------
        dict
            A margin that does not exist (no crossing: infinite) is None.
        """
        f = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
        return {"gain_margin_dB": f(self.gain_margin_dB), "phase_margin_deg": f(self.phase_margin_deg),
                "max_sensitivity": f(self.max_sensitivity), "max_pole_radius": f(self.max_pole_radius)}


def _grid(den, dt):
    """Frequencies (rad/s) in ``(0, pi/dt]``: log-spaced, linear, and dense around each lightly damped pole."""
    nyq = np.pi / dt
    w = [np.geomspace(1e-2, nyq, 4000), np.linspace(0.0, nyq, 3000)[1:]]
    for p in np.roots(den):
        if abs(p) > 1e-9 and p.imag > 0:
            s = np.log(p) / dt
            wn, zeta = abs(s), -s.real / abs(s)
            if zeta < 0.3 and wn < nyq:
                w.append(np.linspace(wn * (1 - 10 * max(zeta, 1e-3)), wn * (1 + 10 * max(zeta, 1e-3)), 400))
    w = np.unique(np.concatenate(w))
    return w[(w > 0) & (w <= nyq)]


def loop_margins(L):
    """Gain margin, phase margin, sensitivity peak and pole radius of a discrete SISO loop.

    The crossings of ``|L| = 1`` and of the negative real axis are bracketed on a dense
    grid up to the Nyquist frequency (denser around each lightly damped pole) and solved
    with ``scipy.optimize.brentq``; the peak of ``|1/(1 + L)|`` is refined with a bounded
    scalar search; stability is read from the roots of the characteristic polynomial.
    The gain margin is the smallest over the crossings of the negative real axis (the
    Nyquist frequency included, where ``L`` is real), the phase margin the smallest distance
    in phase to -180 deg over the gain crossovers (as ``control.stability_margins`` reads it;
    a loop with a negative margin is caught by its poles).

    Parameters
    ----------
    L : control.LTI
        The discrete loop (negative feedback), its sample time set; a state-space system
        is converted to a transfer function.

    Returns
    -------
    LoopMargins

    Raises
    ------
    ConfigError
        If ``L`` is not a discrete SISO python-control system.
    """
    import control
    if not isinstance(L, control.LTI) or L.ninputs != 1 or L.noutputs != 1:
        raise ConfigError("L must be a SISO python-control system")
    if L.isctime() or L.dt is True:
        raise ConfigError("L must be discrete with a numeric sample time")
    L = control.tf(L)
    num = np.atleast_1d(np.asarray(L.num[0][0], float))
    den = np.atleast_1d(np.asarray(L.den[0][0], float))
    return polynomial_margins(num, den, float(L.dt))


def polynomial_margins(num, den, dt_s):
    """:func:`loop_margins` of the loop ``num(z) / den(z)`` (coefficients, highest power first).

    Parameters
    ----------
    num, den : array_like
        Numerator and denominator of ``L(z)``.
    dt_s : float
        Sample time (s).

    Returns
    -------
    LoopMargins
    """
    import scipy.optimize
    num = np.atleast_1d(np.asarray(num, float))
    den = np.atleast_1d(np.asarray(den, float))
    dt = float(dt_s)
    roots = np.roots(np.polyadd(den, num))
    rho = float(np.max(np.abs(roots))) if roots.size else 0.0

    def Lof(w):
        z = np.exp(1j * np.asarray(w, float) * dt)
        return np.polyval(num, z) / np.polyval(den, z)

    w = _grid(den, dt)
    Lw = Lof(w)
    # gain margin: crossings of the negative real axis
    gms = []
    im = Lw.imag
    for i in np.flatnonzero(np.signbit(im[:-1]) != np.signbit(im[1:])):
        wx = scipy.optimize.brentq(lambda x: float(Lof(x).imag), w[i], w[i + 1], xtol=1e-12 * w[i + 1])
        r = float(Lof(wx).real)
        if r < 0:
            gms.append(-1.0 / r)
    r_nyq = float(Lof(np.pi / dt).real)
    if r_nyq < 0:
        gms.append(-1.0 / r_nyq)
    gm_dB = float(20 * np.log10(min(gms))) if gms else float("inf")
    # phase margin: crossings of |L| = 1
    pms = []
    mag = np.abs(Lw) - 1.0
    f_mag = lambda x: float(abs(Lof(x)) - 1.0)  # noqa: E731
    brackets = [(w[i], w[i + 1]) for i in np.flatnonzero(np.signbit(mag[:-1]) != np.signbit(mag[1:]))]
    # a resonance peak (or notch) grazing 0 dB between two grid points: refine each extremum
    # of |L| next to 0 dB and bracket the two crossings it hides
    for i in range(1, mag.size - 1):
        for sgn in (1.0, -1.0):
            if sgn * mag[i] >= sgn * mag[i - 1] and sgn * mag[i] >= sgn * mag[i + 1] \
                    and -0.5 < sgn * mag[i] < 0:
                r = scipy.optimize.minimize_scalar(lambda x: -sgn * f_mag(x), bounds=(w[i - 1], w[i + 1]),
                                                   method="bounded", options={"xatol": 1e-12 * w[i + 1]})
                if sgn * f_mag(r.x) > 0:
                    brackets += [(w[i - 1], r.x), (r.x, w[i + 1])]
    for a, b in brackets:
        wx = scipy.optimize.brentq(f_mag, a, b, xtol=1e-12 * b)
        # the distance in phase to -180 deg, either way (a resonance peak above 0 dB on the
        # far side of -180 deg is phase-stabilised); stability itself is read from the poles
        pms.append(abs(float(np.degrees(np.angle(-Lof(wx))))))
    pm = float(min(pms)) if pms else float("inf")
    # sensitivity peak, below the Nyquist frequency
    v = np.abs(1.0 + Lw)
    i = int(np.argmin(v))
    best = float(v[i])
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    if hi > lo:
        r = scipy.optimize.minimize_scalar(lambda x: float(abs(1.0 + Lof(x))), bounds=(lo, hi),
                                           method="bounded", options={"xatol": 1e-10 * hi})
        best = min(best, float(r.fun))
    ms = float(1.0 / best) if best > 0 else float("inf")
    return LoopMargins(gm_dB, pm, ms, rho)


@dataclass(frozen=True)
class CornerMargins:
    """A loop's margins at every corner of a set, and the smallest of each.

    Parameters
    ----------
    corners : tuple of (CornerAxis, LoopMargins)
        The nominal first.
    """

    corners: tuple

    @property
    def nominal(self):
        """The nominal corner's margins (LoopMargins)."""
        return self.corners[0][1]

    @property
    def worst(self):
        """The smallest gain and phase margins, the largest ``Ms`` and pole radius over the corners (LoopMargins)."""
        m = [c[1] for c in self.corners]
        return LoopMargins(min(x.gain_margin_dB for x in m), min(x.phase_margin_deg for x in m),
                           max(x.max_sensitivity for x in m), max(x.max_pole_radius for x in m))

    def first_failure(self, gm_min_dB=None, pm_min_deg=None, ms_max=None):
        """The first corner missing a limit and what it misses, or None.

        Parameters
        ----------
        gm_min_dB, pm_min_deg, ms_max : float or None
            The limits.

        Returns
        -------
        (CornerAxis, list of str) or None
        """
        for ax, m in self.corners:
            f = m.failures(gm_min_dB, pm_min_deg, ms_max)
            if f:
                return ax, f
        return None

    def summary(self):
        """One line: the smallest margins over the corners and where they occur.

        Returns
        -------
        str
        """
        w = self.worst
        return (f"over {len(self.corners)} corners: GM >= {w.gain_margin_dB:.2f} dB,"
                f" PM >= {w.phase_margin_deg:.1f} deg, Ms <= {w.max_sensitivity:.3f}")

    def to_dict(self):
        """The smallest margins and each corner's, as plain numbers.

        Returns
        -------
        dict
        """
        return {"worst": self.worst.to_dict(), "n_corners": len(self.corners),
                "corners": [{"label": a.label, "natural_freq_Hz": a.w_rad_s / 2 / np.pi, "zeta": a.zeta,
                             "gain": a.gain, "delay_samples": a.delay_samples, **m.to_dict()}
                            for a, m in self.corners]}


def margins_over_corners(make_loop, corners):
    """The margins of ``make_loop(corner)`` at every corner.

    Parameters
    ----------
    make_loop : callable
        ``make_loop(CornerAxis)``, the discrete loop at a corner: a python-control
        ``TransferFunction`` or ``(num, den, dt_s)``.
    corners : sequence of CornerAxis
        From :func:`corner_axes`.

    Returns
    -------
    CornerMargins
    """
    def margins(L):
        return polynomial_margins(*L) if isinstance(L, tuple) else loop_margins(L)
    return CornerMargins(tuple((c, margins(make_loop(c))) for c in corners))

"""Gain design for the sliding-mode controller from the identified plant's own scale.

The paper's Table 1 and 2 gains are given without units, in the scaling of the authors'
dSPACE set-up, which the paper does not state; :func:`paper_gains` runs them as written.  :func:`design_smc` maps an
identified axis (natural frequency ``w``, damping ``zeta``, control period ``dt``,
computation delay) to gains with the mapping below, and checks the result on the
linearised discrete loop with python-control.

The mapping.  In the controller's displacement-equivalent units (see :mod:`piezodesign.controllers.smc`)
the sliding variable obeys ``(1/w^2) S' + eta S = ...`` within the boundary layer, where
``eta = eta1 + eta2 / phi``; the networks act on ``S`` like an integrator of gain
``K_I = 4 gamma_bias + sum_sub K_sub sum_l sigma_l^2`` (``sum_l sigma_l^2 ~ sqrt(pi)``
for centres one width apart).  So

* ``eta = w_S / w^2`` sets the bandwidth ``w_S`` of the reaching dynamics,
* ``lambda`` is the bandwidth of the sliding surface ``e' + lambda e = 0``,
* ``K_I`` is the adaptation bandwidth; the low-frequency rejection of ``P`` is ``K_I lambda``.

:func:`design_smc` searches ``(lambda, w_S, K_I)`` on the linearised discrete loop
(ZOH plant, delay, velocity filter, networks as one integrator) for the largest
``K_I lambda`` with a gain margin of at least ``gm_min_dB`` and a phase margin of at
least ``pm_min_deg``, then splits ``K_I`` between the biases and the Gaussians (keeping
Table 1's ratios ``K_1 : K_2 : K_3 : K_4``), sets ``eta2`` from the bound
``eta2 > |P| + delta_eps`` with a safety factor, and ``phi = 2 eta2 / eta`` so that half of
``eta`` comes from the switching term.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError, DesignError
from piezodesign.controllers.rbf import SubNetwork, weight_set_radius
from piezodesign.controllers.smc import SMCGains
from piezodesign.kernels.layout import smc_counts
from piezodesign.stage.plant import zoh_second_order

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "paper_gains", "OperatingSet", "SMCDesign",
           "smc_loop", "design_smc", "SUM_SIGMA2", "WIDTH_PER_SPACING", "BIAS_SHARE", "lumped_integral_gain",
           "LAMBDA_FRACTIONS", "W_S_FRACTIONS", "MIN_INTEGRAL_GAIN_PER_S"]

#: Table 1 (Section 4.1): K_1..K_4, lambda, eta1, eta2 (units unstated).
PAPER_TABLE1 = {"K": (100.0, 500.0, 2000.0, 500.0), "lambda": 300.0, "eta1": 200.0, "eta2": 20.0}
#: Table 2 (Section 4.3): K_1..K_4 per axis; lambda, eta1, eta2 as in Table 1.
PAPER_TABLE2 = {"x": (50.0, 100.0, 2500.0, 500.0), "y": (50.0, 100.0, 2000.0, 500.0)}
#: sum_l sigma_l(z)^2 for Gaussians one width apart, away from the ends.
SUM_SIGMA2 = float(np.sqrt(np.pi))
#: Share of the lumped integral gain ``K_I`` the design gives the four biases (the rest goes to the
#: Gaussians).  Both act as one integrator on ``S`` at a standstill (the margins do not see the
#: split), but along a task a bias learns one number for the whole travel and a Gaussian learns
#: where it is.  Measured on the default stage (``K_I`` and the leak's corner held; RMS um): bias
#: share 0.5 / 0.3 / 0.2 / 0.1 gave the multisine 0.115 / 0.104 / 0.099 / 0.094 (x), while the
#: short circle run on the hysteresis-gain-0.8 corners rose from 1.81x to 2.06 / 2.09 / 2.20x its
#: nominal (the biases learn the gain error at once, the Gaussians only where the task goes), past
#: the 2x the set allows; 0.5 is kept (docs/method.md, 5).
BIAS_SHARE = 0.5
#: Gaussian width of the designed sub-networks, in centre spacings.  One spacing (the first
#: design) fits the linear ``G_k = x_d`` with end ripple proportional to the spacing: over the
#: default stage's whole travel it left ``delta_eps`` 10.2 um; two spacings leave 0.74 um
#: (``sum sigma^2 = 2 sqrt(pi)``, counted in ``K_I``: :func:`lumped_integral_gain`).
WIDTH_PER_SPACING = 2.0


def lumped_integral_gain(gains):
    """``K_I = 4 gamma_bias + sum_sub K_sub sum_l sigma_l^2``: the networks as one integrator on ``S``.

    Parameters
    ----------
    gains : SMCGains
        The gains and their sub-networks (:attr:`~piezodesign.controllers.rbf.SubNetwork.sum_sigma2`).

    Returns
    -------
    float
        ``K_I`` (1/s).
    """
    return float(4 * gains.gamma_bias + sum(k * n.sum_sigma2 for k, n in zip(gains.K, gains.nets)))


@dataclass(frozen=True)
class OperatingSet:
    """The compact set of network inputs the references visit, per sub-network (m, c, k, co).

    Parameters
    ----------
    intervals : tuple of four (float, float)
        ``(lo, hi)`` of the inputs of the m, c, k and coupling sub-networks: ``x_d''``
        (um/s^2), ``x_d'`` (um/s), ``x_d`` (um) and the other axis' position (um).
    width_per_spacing : float, optional
        Gaussian width in centre spacings (:data:`WIDTH_PER_SPACING`).
    """

    intervals: tuple  # four (lo, hi)
    width_per_spacing: float = WIDTH_PER_SPACING

    @classmethod
    def from_references(cls, references, lam, velocity_noise_um_per_s=0.0, margin=0.1,
                        width_per_spacing=WIDTH_PER_SPACING):
        """The set the given references visit, widened by a margin and the velocity noise.

        Parameters
        ----------
        references : iterable of (ndarray, ndarray, ndarray, ndarray)
            ``(x_d, xd_dot, xd_ddot, x_other)`` of each task (um, um/s, um/s^2, um).
        lam : float
            The sliding-surface gain ``lambda`` (1/s): velocity noise enters the m input
            as ``lambda`` times the noise.
        velocity_noise_um_per_s : float, optional
            RMS noise of the velocity estimate (um/s); three times it widens the m and c
            intervals.
        margin : float, optional
            Fraction of each span added at both ends (spans below 1 count as 1).
        width_per_spacing : float, optional
            Gaussian width in centre spacings.

        Returns
        -------
        OperatingSet
            The four intervals.
        """
        lo = np.full(4, np.inf)
        hi = np.full(4, -np.inf)
        for xd, xdd, xddd, xo in references:
            zs = [xddd, xdd, xd, xo]
            for k, z in enumerate(zs):
                lo[k] = min(lo[k], np.min(z))
                hi[k] = max(hi[k], np.max(z))
        noise = 3.0 * velocity_noise_um_per_s
        extra = [lam * noise, noise, 0.0, 0.0]
        iv = []
        for k in range(4):
            span = max(hi[k] - lo[k], 1.0)
            iv.append((lo[k] - margin * span - extra[k], hi[k] + margin * span + extra[k]))
        return cls(tuple(iv), float(width_per_spacing))

    def networks(self, n_centres=120):
        """One RBF sub-network per interval, centres evenly spread, ``width_per_spacing`` spacings wide.

        Parameters
        ----------
        n_centres : int or sequence of 4 int, optional
            Gaussians per sub-network: one count for all four, or one per sub-network m, c, k, co.

        Returns
        -------
        tuple of four SubNetwork
            The m, c, k and coupling sub-networks.
        """
        return tuple(SubNetwork.covering(a, b, n, self.width_per_spacing)
                     for (a, b), n in zip(self.intervals, smc_counts(n_centres)))


def paper_gains(nets, table=1, axis="x"):
    """The paper's gains as written (Table 1 or 2): ``sgn(S)``, raw velocity, no bounds.

    Parameters
    ----------
    nets : tuple of four SubNetwork
        The m, c, k and coupling sub-networks.
    table : {1, 2}, optional
        Table 1 (Section 4.1) or Table 2 (Section 4.3, per axis).
    axis : {"x", "y"}, optional
        The axis' row of Table 2 (Table 1 has one row).

    Returns
    -------
    SMCGains
        lambda 300, eta1 200, eta2 20, the table's ``K`` and a bias gain of 1, read as
        the project's units (1/s, s, um, and adaptation gains).
    """
    K = PAPER_TABLE1["K"] if table == 1 else PAPER_TABLE2[axis]
    return SMCGains(PAPER_TABLE1["lambda"], PAPER_TABLE1["eta1"], PAPER_TABLE1["eta2"], K, nets,
                    gamma_bias=1.0, notes={"source": f"paper Table {table}, as written"})


def smc_loop(w_rad_s, zeta, dt_s, delay_samples, lam, eta, K_I, velocity_filter_s, gain=1.0,
             resonance_filter=None):
    """Loop transfer function of one axis of SMC+RBF, linearised, discrete (python-control).

    The networks are lumped into an integrator of gain ``K_I`` on ``S``; the boundary
    layer is linear (``eta`` includes ``eta2 / phi``); ``gain`` is the compensated plant's
    static gain (1 for a perfect inverse).  Negative feedback on ``y``.

    Parameters
    ----------
    w_rad_s, zeta : float
        Natural frequency (rad/s) and damping ratio of the compensated axis.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    lam : float
        Sliding-surface gain ``lambda`` (1/s).
    eta : float
        Linear reaching gain inside the boundary layer, ``eta1 + eta2 / phi`` (s).
    K_I : float
        Integral gain of the lumped networks on ``S`` (1/s).
    velocity_filter_s : float
        Time constant of the first-order velocity filter (s).
    gain : float, optional
        Static gain of the compensated plant.
    resonance_filter : ResonanceFilter, optional
        The filter on ``S`` (:mod:`piezodesign.controllers.resonance`), in series.

    Returns
    -------
    control.TransferFunction
        The discrete loop transfer function, sample time ``dt_s``.
    """
    import control
    num, den = _loop_polys(w_rad_s, zeta, dt_s, delay_samples, lam, eta, K_I, velocity_filter_s, gain,
                           resonance_filter)
    return control.tf(num, den, dt_s)


def _loop_polys(w_rad_s, zeta, dt_s, delay_samples, lam, eta, K_I, velocity_filter_s, gain=1.0,
                resonance_filter=None):
    """Numerator and denominator of :func:`smc_loop` (highest power of ``z`` first)."""
    Bp, Ap = zoh_second_order(gain, w_rad_s, zeta, dt_s)
    a = dt_s / (velocity_filter_s + dt_s)
    cn = np.polymul([eta, -eta + K_I * dt_s], [a / dt_s + lam, -a / dt_s - lam * (1 - a)])
    cd = np.polymul([1.0, -1.0], [1.0, -(1 - a)])
    if resonance_filter is not None:
        fn, fd = resonance_filter.discrete(dt_s)
        cn, cd = np.polymul(cn, fn), np.polymul(cd, fd)
    num = np.polymul(cn, Bp)
    den = np.polymul(np.polymul(cd, np.r_[1.0, np.zeros(int(delay_samples))]), Ap)
    return num, den


class _FastLoop:
    """The loop of :func:`smc_loop` at every corner, on one frequency grid, for the design search.

    The controller is the same at every corner and the plants differ, so the loop of a
    candidate is its controller's response times a precomputed matrix of plant responses
    (delay included).  Every accepted design is re-checked exactly
    (:func:`piezodesign.controllers.robust.loop_margins`).
    """

    def __init__(self, corners, dt_s, velocity_filter_s, resonance_filter=None):
        self.dt = dt_s
        self.a = dt_s / (velocity_filter_s + dt_s)
        self.filt = (np.array([1.0]), np.array([1.0])) if resonance_filter is None else \
            resonance_filter.discrete(dt_s)
        nyq = np.pi / dt_s
        w = [np.geomspace(0.1, nyq * 0.999, 2000)]
        for c in corners:
            w.append(np.linspace(c.w_rad_s * (1 - 6 * max(c.zeta, 0.005)),
                                 min(c.w_rad_s * (1 + 6 * max(c.zeta, 0.005)), nyq * 0.999), 80))
        self.w = np.unique(np.clip(np.concatenate(w), 0.1, nyq * 0.999))
        self.zw = np.exp(1j * self.w * dt_s)
        self.polys = []
        P = []
        for c in corners:
            Bp, Ap = zoh_second_order(c.gain, c.w_rad_s, c.zeta, dt_s)
            Ap = np.polymul(np.r_[1.0, np.zeros(c.delay_samples)], Ap)
            self.polys.append((Bp, Ap))
            P.append(np.polyval(Bp, self.zw) / np.polyval(Ap, self.zw))
        self.P = np.array(P)
        self.active = []

    def controller(self, lam, eta, K_I):
        """Numerator and denominator of the controller (velocity filter, surface, reaching, networks)."""
        a, dt = self.a, self.dt
        num = np.polymul([eta, -eta + K_I * dt], [a / dt + lam, -a / dt - lam * (1 - a)])
        den = np.polymul([1.0, -1.0], [1.0, -(1 - a)])
        return np.polymul(num, self.filt[0]), np.polymul(den, self.filt[1])

    def margins(self, lam, eta, K_I, idx=None):
        """Grid gain margin (dB), phase margin (deg) and Ms at each corner (or those in ``idx``)."""
        cn, cd = self.controller(lam, eta, K_I)
        P = self.P if idx is None else self.P[idx]
        L = (np.polyval(cn, self.zw) / np.polyval(cd, self.zw))[None, :] * P
        im, re = L.imag, L.real
        cross = np.signbit(im[:, :-1]) != np.signbit(im[:, 1:])
        with np.errstate(all="ignore"):
            t = np.where(cross, im[:, :-1] / (im[:, :-1] - im[:, 1:]), 0.0)
            r = re[:, :-1] + t * (re[:, 1:] - re[:, :-1])
            rmin = np.where(cross & (r < 0), r, 0.0).min(axis=1)
            gm = np.where(rmin < 0, -20 * np.log10(-np.where(rmin < 0, rmin, -1.0)), np.inf)
            mag = np.abs(L)
            mc = (mag[:, :-1] - 1.0) * (mag[:, 1:] - 1.0) < 0
            tm = np.where(mc, (mag[:, :-1] - 1.0) / (mag[:, :-1] - mag[:, 1:]), 0.0)
            Lc = L[:, :-1] + tm * (L[:, 1:] - L[:, :-1])
            pm = np.where(mc, np.abs(np.degrees(np.angle(-Lc))), np.inf).min(axis=1)
        ms = np.max(1.0 / np.abs(1.0 + L), axis=1)
        return gm, pm, ms

    def stable(self, lam, eta, K_I):
        """Largest closed-loop pole modulus over the corners."""
        cn, cd = self.controller(lam, eta, K_I)
        rho = 0.0
        for Bp, Ap in self.polys:
            num, den = np.polymul(cn, Bp), np.polymul(cd, Ap)
            char = np.polyadd(den, num)
            rho = max(rho, float(np.max(np.abs(np.roots(char)))))
        return rho

    def check(self, lam, eta, K_I, gm_min_dB, pm_min_deg, ms_max):
        """Whether the candidate meets the limits at every corner on the grid, with a small allowance.

        The corners that failed last are tried first (most candidates fail there).
        """
        for idx in (self.active, None):
            if idx is not None and not idx:
                continue
            gm, pm, ms = self.margins(lam, eta, K_I, None if idx is None else list(idx))
            bad = (gm < gm_min_dB + 0.05) | (pm < pm_min_deg + 0.2)
            if ms_max is not None:
                bad |= ms > 0.995 * ms_max
            if np.any(bad):
                if idx is None:
                    k = int(np.flatnonzero(bad)[0])
                    self.active = (self.active + [k])[-4:] if k not in self.active else self.active
                return False
        return bool(self.stable(lam, eta, K_I) < 1.0)

    def slack(self, lam, eta, K_I, gm_min_dB, pm_min_deg, ms_max):
        """The smallest relative slack over the corners and limits (negative: missed), and its corner."""
        gm, pm, ms = self.margins(lam, eta, K_I)
        s = np.minimum((gm - gm_min_dB) / max(gm_min_dB, 1.0), (pm - pm_min_deg) / max(pm_min_deg, 1.0))
        if ms_max is not None:
            s = np.minimum(s, (ms_max - ms) / ms_max)
        k = int(np.argmin(s))
        return float(s[k]), k


#: The least integral gain ``K_I lambda`` (1/s) a design must reach: a vanishing loop gain
#: meets any margin, and is no design.
MIN_INTEGRAL_GAIN_PER_S = 1.0
#: The fastest corner of the weight law's leakage toward ``W*``, ``max(K) sigma_mod``
#: (rad/s): a tenth of the paper's slowest task frequency (1 rad/s), so that the networks
#: keep their integral action at the tasks' frequencies (docs/method.md, 4.3).
LEAK_CORNER_RAD_S = 0.1
#: The corner of the low-pass on the velocity sub-network's input, a fraction of the lowest
#: resonance over the corners: well above the tasks' frequencies (the paper's multisine has
#: harmonics to about 6 Hz; on the default stage the corner is 51 Hz), well below a small step's
#: (its transition lasts one resonance period).  Without it the 960 velocity Gaussians hold their
#: share of a standstill correction at velocity 0 only, and the unseen 1 um step, whose velocity
#: leaves them for 2 ms, lost it: 40 % overshoot against 13 %; with it 11 % (0.05 / 0.1 / 0.3 /
#: 0.5 / 1 of the resonance: 12.6 / 13.1 / 9.8 / 25.4 / 36.4 %; docs/method.md, 5).
VELOCITY_INPUT_FRACTION = 0.2
#: The search grid of the design: lambda and w_S as fractions of the natural frequency.
LAMBDA_FRACTIONS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0)
W_S_FRACTIONS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)


@dataclass(frozen=True)
class SMCDesign:
    """A designed SMC+RBF axis: the gains, the loop it was checked on, and the mapping.

    Parameters
    ----------
    gains : SMCGains
        The designed gains.
    w_S_rad_s : float
        Bandwidth of the reaching dynamics, ``eta w^2`` (rad/s).
    K_I_per_s : float
        Adaptation bandwidth of the lumped networks (1/s).
    gain_margin_dB, phase_margin_deg : float
        Margins of the linearised discrete loop (python-control).
    max_pole_radius : float
        Largest closed-loop pole radius (below 1: stable).
    mapping : dict
        For each gain, how it follows from the plant (text).
    gain : float
        The compensated-plant static gain designed for.
    corner_margins : CornerMargins or None
        The exact margins at every corner of the uncertainty set designed for
        (:class:`~piezodesign.controllers.robust.CornerMargins`; the nominal alone without a set).
    layer : dict
        How ``phi`` was chosen: ``source`` ("error specification" or "designed"), the
        ``error_spec_um`` asked for (None: none), ``phi_um_per_s`` used,
        ``phi_over_lambda_um`` (the error at which the switching term saturates on the
        surface), ``smallest_error_spec_um`` the sampled loop allows, and ``reason``.
    """

    gains: SMCGains
    w_S_rad_s: float
    K_I_per_s: float
    gain_margin_dB: float
    phase_margin_deg: float
    max_pole_radius: float
    mapping: dict = field(default_factory=dict)
    gain: float = 1.0
    corner_margins: object = None
    layer: dict = field(default_factory=dict)


def _k_i_max(loop, lam, eta, limits, start=1.0):
    """Largest ``K_I`` meeting the limits at every corner on the grid for this ``(lambda, eta)``; None if none.

    From ``start``: doubled until it fails (the bound is found, never assumed) or halved
    until it holds, then bisected geometrically to 0.3 %.  None when even the least useful
    gain (``K_I lambda`` = :data:`MIN_INTEGRAL_GAIN_PER_S`) fails: a smaller one is no design,
    and its integrator pole sits so close to 1 that the roots of the characteristic
    polynomial cannot tell it from 1 (with a low-pass on ``S`` at 5 kHz they came out at
    1 + 1e-9 for ``K_I`` = 1e-9, and every grid point was refused).
    """
    floor = MIN_INTEGRAL_GAIN_PER_S / lam
    if not loop.check(lam, eta, floor, *limits):
        return None
    start = max(start, floor)
    k = start
    if loop.check(lam, eta, k, *limits):
        lo, hi = k, 2.0 * k
        while loop.check(lam, eta, hi, *limits):
            lo, hi = hi, 2.0 * hi
            if hi > 1e9:
                return lo
    else:
        lo, hi = 0.5 * k, k
        while not loop.check(lam, eta, lo, *limits):
            lo, hi = 0.5 * lo, lo
            if lo < floor:
                return floor
    for _ in range(8):
        mid = np.sqrt(lo * hi)
        if loop.check(lam, eta, mid, *limits):
            lo = mid
        else:
            hi = mid
    return lo


def design_smc(w_rad_s, zeta, dt_s, delay_samples, operating_set, eta2_bound_um, *,
               n_centres=120, bias_share=BIAS_SHARE, eta2_factor=1.5, gm_min_dB=6.0, pm_min_deg=30.0,
               ms_max=2.0, uncertainty=None, velocity_filter_s=None, sigma_mod_per_s=None,
               v_range_V=(-20.0, 120.0), gain=1.0, resonance_filter=None, adapt_coupling=False,
               error_spec_um=None, travel_um=None, coupling_filter=None, velocity_input_filter="auto"):
    """Design SMC+RBF gains for one axis from the plant's scale, robust over an uncertainty set.

    See the module docstring for the mapping.  The search runs ``lambda`` over
    :data:`LAMBDA_FRACTIONS` and ``w_S`` over :data:`W_S_FRACTIONS` of ``w`` and, for each,
    finds the largest ``K_I`` (grown until it fails, then bisected) meeting the limits at
    every corner of ``uncertainty`` on a frequency grid; the best design is then re-checked
    exactly at every corner (:func:`piezodesign.controllers.robust.loop_margins`) and
    ``K_I`` lowered until it passes.  A design at an end of the grid says so in its mapping.

    Parameters
    ----------
    w_rad_s, zeta : float
        Identified natural frequency and damping ratio of the compensated axis.
    dt_s : float
        Control period.
    delay_samples : int
        Computation delay in periods.
    operating_set : OperatingSet
        Where the network inputs go (centres and widths are spread over it).
    eta2_bound_um : float
        ``|P| + delta_eps`` (um): ``eta2 = eta2_factor * eta2_bound_um``.
    n_centres : int or sequence of 4 int, optional
        Gaussians per sub-network: one count for all four, or one per sub-network m, c, k, co
        (each sub-network's gain ``K`` keeps its share of the lumped integral gain whatever
        its count and width: ``K_k sum_l sigma_l^2`` is ``(1 - bias_share) K_I`` times its
        Table 1 ratio over their sum).
    bias_share : float, optional
        Fraction of ``K_I`` carried by the four biases (:data:`BIAS_SHARE`).
    eta2_factor : float, optional
        Safety factor on the bound: ``eta2 = eta2_factor * eta2_bound_um``.
    gm_min_dB, pm_min_deg : float, optional
        Least gain margin (dB) and phase margin (deg) of the linearised loop at every corner.
    ms_max : float or None, optional
        Largest sensitivity peak ``|1/(1 + L)|`` at every corner (default 2); None drops it.
    uncertainty : UncertaintySet or None, optional
        The set whose corners the loop must hold at (:func:`~piezodesign.controllers.robust.corner_axes`);
        None: the nominal loop only.
    velocity_filter_s : float, optional
        Time constant of the velocity filter (s); default half a control period.
    sigma_mod_per_s : float, optional
        Leakage of the weight law toward ``W*`` (1/s); default: the fastest leak corner
        ``max(K) sigma_mod`` at :data:`LEAK_CORNER_RAD_S`.
    v_range_V : (float, float), optional
        Amplifier range (V); not used by the design at present.
    gain : float
        Largest static gain of the compensated plant the loop must tolerate (1 for a
        perfect inverse; the identified small-signal gain when it is larger); the set's
        hysteresis gain scales it at the corners.
    resonance_filter : ResonanceFilter, optional
        A filter on ``S`` (:func:`piezodesign.controllers.resonance.design_resonance_filter`),
        part of the loop designed and of the gains returned.
    adapt_coupling : bool, optional
        Adapt the coupling sub-network's Gaussians (``K_co > 0``).  Off by default: that
        sub-network is fed the *measured* position of the other axis, so its learned local
        slope feeds the other axis' motion back; adapted, on the default stage at the corner
        of the set with the lowest resonance and the smaller hysteresis gain, its weights grew
        uneven and the loop diverged after about 8 s at that resonance (held at the offline
        fit ``W*`` it runs at 0.05 um RMS there, and the nominal tasks stay within 15 %).
        Its bias adapts either way.
    error_spec_um : float, optional
        The position error asked for (um): ``phi = lambda error_spec_um`` where the sampled
        loop allows it (:func:`~piezodesign.controllers.certificate.layer_from_error_spec`:
        ``eta1 + eta2 / phi`` within the designed reaching gain with ``eta2`` at least
        ``eta2_bound_um``); else the designed ``phi = 2 eta2 / eta``, and ``layer`` says why.
    travel_um : float, optional
        The positions the networks may have to hold span ``[0, travel_um]`` (um), for the
        weights' ball; default the upper end of the operating set's position interval.
    coupling_filter : ResonanceFilter, optional
        The low-pass the coupling sub-network reads the other axis' measured position through
        (:func:`~piezodesign.controllers.resonance.coupling_filter`); None: the raw measurement.
        Outside the axis' own loop (the Gaussians of that sub-network are held at ``W*``), so
        it leaves the margins as they are.
    velocity_input_filter : ResonanceFilter, None or "auto", optional
        The low-pass the velocity sub-network reads its input through; by default
        (``"auto"``) a second-order low-pass (damping 0.7) at :data:`VELOCITY_INPUT_FRACTION`
        of the lowest resonance over the corners; None: the input as is.  With the reference
        inputs the designed law uses it filters ``x_d'``, outside the loop, so it leaves the
        margins as they are.

    Returns
    -------
    SMCDesign
        The gains (with ``reference_inputs`` and freezing on saturation on), the nominal
        margins and pole radius, the margins at every corner, and the mapping as text.

    Raises
    ------
    ConfigError
        If ``w_rad_s``, ``dt_s``, ``eta2_bound_um`` or ``gain`` is not positive and
        finite, ``zeta`` is negative or not finite, or ``bias_share`` is outside [0, 1].
    DesignError
        When no ``(lambda, w_S, K_I)`` in the search meets the limits at every corner (the
        message names the corner and the margin that fail and the best reached there), or
        the largest integral gain that does is below :data:`MIN_INTEGRAL_GAIN_PER_S`.
    """
    from piezodesign.controllers.robust import corner_axes, margins_over_corners
    w_rad_s = number("w_rad_s", w_rad_s, positive=True)
    dt_s = number("dt_s", dt_s, positive=True)
    eta2_bound_um = number("eta2_bound_um", eta2_bound_um, positive=True)
    zeta = number("zeta", zeta, nonneg=True)
    if not 0.0 <= number("bias_share", bias_share) <= 1.0:
        raise ConfigError(f"bias_share must be within [0, 1], got {bias_share!r}")
    ms_max = number("ms_max", ms_max, above=1.0, optional=True)
    tau = 0.5 * dt_s if velocity_filter_s is None else float(velocity_filter_s)
    gain = number("gain", gain, positive=True)
    corners = corner_axes(w_rad_s, zeta, gain, delay_samples, uncertainty)
    loop = _FastLoop(corners, dt_s, tau, resonance_filter)
    limits = (gm_min_dB, pm_min_deg, ms_max)
    best = None
    scores = {}

    def visit(i, j):
        if (i, j) in scores or not (0 <= i < len(LAMBDA_FRACTIONS) and 0 <= j < len(W_S_FRACTIONS)):
            return
        lam = LAMBDA_FRACTIONS[i] * w_rad_s
        K_I = _k_i_max(loop, lam, W_S_FRACTIONS[j] / w_rad_s, limits,
                       start=1.0 if best is None else best[3])
        scores[(i, j)] = None if K_I is None else K_I * lam
        return None if K_I is None else (K_I * lam, i, j, K_I)

    # every other grid point, then the full grid around the best until it stays put
    for i in range(0, len(LAMBDA_FRACTIONS), 2):
        for j in range(0, len(W_S_FRACTIONS), 2):
            r = visit(i, j)
            if r is not None and (best is None or r[0] > best[0]):
                best = r
    moved = best is not None
    while moved:
        moved = False
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                r = visit(best[1] + di, best[2] + dj)
                if r is not None and r[0] > best[0]:
                    best, moved = r, True
    lim_txt = (f"gain margin >= {gm_min_dB} dB, phase margin >= {pm_min_deg} deg"
               + (f" and Ms <= {ms_max:g}" if ms_max is not None else ""))
    where = f"at {len(corners)} corner(s)" if uncertainty is not None else "on the nominal loop"

    def make_loop(lam, eta, K_I):
        return lambda c: (*_loop_polys(c.w_rad_s, c.zeta, dt_s, c.delay_samples, lam, eta, K_I, tau, c.gain,
                                       resonance_filter), dt_s)

    if best is None:
        # the best reachable: the (lambda, w_S) with the largest slack at a vanishing K_I
        s_best = max(((loop.slack(f_l * w_rad_s, f_s / w_rad_s, 1e-6, *limits), f_l, f_s)
                      for f_l in LAMBDA_FRACTIONS for f_s in W_S_FRACTIONS), key=lambda t: t[0][0])
        (_, k), f_l, f_s = s_best
        cm = margins_over_corners(make_loop(f_l * w_rad_s, f_s / w_rad_s, 1e-6), [corners[k]])
        fail = cm.first_failure(*limits)
        m = cm.nominal
        raise DesignError(
            f"no sliding-mode design meets {lim_txt} {where} (w = {w_rad_s:.4g} rad/s, zeta = {zeta:.3g},"
            f" dt = {dt_s:g} s, delay {delay_samples}): at {corners[k].describe()}"
            f" {'; '.join(fail[1]) if fail else 'a limit fails on the grid'}; the best there"
            f" (lambda {f_l:g} w, w_S {f_s:g} w) reaches GM {m.gain_margin_dB:.2f} dB,"
            f" PM {m.phase_margin_deg:.1f} deg, Ms {m.max_sensitivity:.3f}: lower the margins, the delay"
            f" or the uncertainty")
    if best[0] < MIN_INTEGRAL_GAIN_PER_S:
        raise DesignError(
            f"no useful sliding-mode design meets {lim_txt} {where} (w = {w_rad_s:.4g} rad/s, zeta ="
            f" {zeta:.3g}, dt = {dt_s:g} s, delay {delay_samples}): the largest integral gain K_I lambda"
            f" that does is {best[0]:.3g} 1/s, below {MIN_INTEGRAL_GAIN_PER_S:g} 1/s; lower the margins,"
            f" the delay or the uncertainty")
    _, i, j, K_I = best
    lam, eta = LAMBDA_FRACTIONS[i] * w_rad_s, W_S_FRACTIONS[j] / w_rad_s
    # the chosen design, re-checked exactly at every corner; K_I lowered until it passes
    for _ in range(60):
        cm = margins_over_corners(make_loop(lam, eta, K_I), corners)
        fail = cm.first_failure(*limits)
        if fail is None:
            break
        K_I *= 0.97
    else:
        raise DesignError(f"the sliding-mode design found on the grid misses {lim_txt} on the exact"
                          f" re-check at {fail[0].describe()}: {'; '.join(fail[1])}")
    nominal = cm.nominal
    gm, pm, rho = nominal.gain_margin_dB, nominal.phase_margin_deg, nominal.max_pole_radius
    ends = []
    for name, k, grid, axis_ in (("lambda", i, LAMBDA_FRACTIONS, 0), ("w_S", j, W_S_FRACTIONS, 1)):
        if k in (0, len(grid) - 1):
            inner = (i + (1 if k == 0 else -1), j) if axis_ == 0 else (i, j + (1 if k == 0 else -1))
            prev = scores.get(inner)
            gain_txt = (f", {100 * (best[0] / prev - 1):.1f} % above the next grid point" if prev
                        else "")
            ends.append(f"{name} at the {'lower' if k == 0 else 'upper'} end of its search"
                        f" ({grid[k]:g} w{gain_txt}): K_I lambda rises toward a pure integral loop")
    eta2 = eta2_factor * eta2_bound_um
    phi = 2.0 * eta2 / eta
    layer = _layer(error_spec_um, lam, eta, eta2_bound_um, phi)
    if layer["source"] == "error specification":
        phi, eta2 = layer["phi_um_per_s"], layer["eta2_um"]
    ratios = np.asarray(PAPER_TABLE1["K"], float)
    if not adapt_coupling:
        ratios[3] = 0.0
    nets = operating_set.networks(n_centres)
    sum_sigma2 = np.array([n.sum_sigma2 for n in nets])
    # each sub-network's share of the lumped gain (1 - bias_share) K_I is its Table 1 ratio over
    # their sum, whatever its count and width: K_k sum_l sigma_l^2 = share_k (1 - bias_share) K_I
    share = ratios / float(np.sum(ratios))
    K = tuple(float(v) for v in (1.0 - bias_share) * K_I * share / sum_sigma2)
    scale = (1.0 - bias_share) * K_I / float(np.dot(sum_sigma2, ratios))   # K / ratio with equal widths
    gamma_bias = bias_share * K_I / 4.0
    # bounded adaptation (docs/method.md 4.3): leakage toward W* with its fastest corner at
    # LEAK_CORNER_RAD_S, the weights projected onto the ball around W* of weight_set_radius
    # (room to shift the estimate by the travel plus |P| + delta_eps anywhere)
    sigma_mod = ((LEAK_CORNER_RAD_S / max(K) if max(K) > 0 else 0.0) if sigma_mod_per_s is None
                 else float(sigma_mod_per_s))
    travel = operating_set.intervals[2][1] if travel_um is None else number("travel_um", travel_um, positive=True)
    radius = weight_set_radius((gamma_bias,) + K, travel + eta2_bound_um)
    if isinstance(velocity_input_filter, str) and velocity_input_filter == "auto":
        from piezodesign.controllers.resonance import ResonanceFilter
        velocity_input_filter = ResonanceFilter(
            "lowpass", VELOCITY_INPUT_FRACTION * min(c.w_rad_s for c in corners) / (2 * np.pi))
    gains = SMCGains(lam, 0.5 * eta, eta2, K, nets, gamma_bias=gamma_bias,
                     boundary_layer_um_per_s=phi, velocity_filter_s=tau,
                     sigma_mod_per_s=sigma_mod, w_radius_um=radius, w_max_um=10.0 * max(abs(a) for iv in operating_set.intervals[2:] for a in iv),
                     freeze_on_saturation=True, reference_inputs=True,
                     resonance_filter=resonance_filter, coupling_filter=coupling_filter,
                     velocity_input_filter=velocity_input_filter, notes={"source": "design_smc"})
    mapping = {
        "lambda_per_s": f"{lam / w_rad_s:.3g} w",
        "eta1_s": f"0.5 w_S / w^2 with w_S = {eta * w_rad_s ** 2 / w_rad_s:.3g} w",
        "eta2_um": (f"{eta2_factor:g} (|P| + delta_eps) = {eta2:.4g} um" if layer["source"] == "designed"
                    else f"(eta - eta1) phi = {eta2:.4g} um, at least |P| + delta_eps = {eta2_bound_um:.4g} um"),
        "boundary_layer_um_per_s": (f"lambda e_spec: {layer['reason']}" if layer["source"] == "error specification"
                                    else "2 eta2 / (eta1 + eta2/phi): half of eta from the switching term"
                                    + (f"; from the error specification {layer['reason']}"
                                       if error_spec_um is not None else "")),
        "K": (f"per sub-network its Table 1 share of (1 - {bias_share:g}) K_I over its sum_l sigma_l^2"
              f" (sum_l sigma_l^2 = {sum_sigma2[2]:.3g}: Gaussians {operating_set.width_per_spacing:g}"
              f" spacings wide; counts {'/'.join(str(n.centres.size) for n in nets)}; with equal"
              f" widths Table 1 ratios x {scale:.4g})"
              + ("" if adapt_coupling else "; K_co = 0: the coupling sub-network stays at its offline fit")),
        "gamma_bias": f"{bias_share:g} K_I / 4 (the paper's bias gain 1 in its units)",
        "sigma_mod_per_s": (f"{sigma_mod:.4g}: leakage of the Gaussians toward W*, fastest corner max(K) sigma_mod ="
                            f" {LEAK_CORNER_RAD_S:g} rad/s" if sigma_mod_per_s is None else f"{sigma_mod:.4g}, given"),
        "w_radius_um": (f"{radius:.4g}: weights projected onto |W - W*| <= (travel + |P| + delta_eps) / |sigma_bias|"
                        f" = ({travel:.4g} + {eta2_bound_um:.4g}) um / 2: room to shift the estimate by the"
                        f" travel anywhere, no more"),
        "K_I_per_s": f"{K_I:.4g}, the largest meeting {lim_txt} {where}",
        "gain": f"designed for a compensated-plant gain up to {gain:.3g}",
        "corners": (f"{cm.summary()} (exact)"),
        "resonance_filter": "none" if resonance_filter is None else resonance_filter.describe() + " on S",
        "coupling_filter": ("none: the coupling sub-network reads the other axis' raw measurement"
                            if coupling_filter is None else coupling_filter.describe()
                            + " on the other axis' position, the coupling sub-network's input"),
        "velocity_input_filter": ("none: the velocity sub-network reads x_d' as it is"
                                  if velocity_input_filter is None else velocity_input_filter.describe()
                                  + f" on x_d', the velocity sub-network's input ({VELOCITY_INPUT_FRACTION:g} of"
                                  " the lowest corner resonance)"),
        "search": "; ".join(ends) if ends else "inside its grid",
        "force_units": "a gain G in force units of a plant of stiffness k is G / k here; m -> 1 / w^2",
    }
    return SMCDesign(gains, eta * w_rad_s ** 2, K_I, gm, pm, rho, mapping, float(gain), cm, layer)


def _layer(error_spec_um, lam, eta, eta2_min_um, phi_designed):
    """``phi`` from the error specification where the loop allows it (the reaching gain ``eta`` is
    split half ``eta1``, half the switching term's ``eta2 / phi``), else the designed one."""
    from piezodesign.controllers.certificate import layer_from_error_spec
    room = eta - 0.5 * eta
    smallest = eta2_min_um / room / lam
    if error_spec_um is None:
        return {"source": "designed", "error_spec_um": None, "phi_um_per_s": phi_designed,
                "eta2_um": None, "phi_over_lambda_um": phi_designed / lam, "smallest_error_spec_um": smallest,
                "reason": "no error specification given"}
    phi, eta2, why = layer_from_error_spec(error_spec_um, lambda_per_s=lam, eta_s=eta, eta2_min_um=eta2_min_um,
                                           eta1_s=0.5 * eta)
    if phi is None:
        return {"source": "designed", "error_spec_um": float(error_spec_um), "phi_um_per_s": phi_designed,
                "eta2_um": None, "phi_over_lambda_um": phi_designed / lam, "smallest_error_spec_um": smallest,
                "reason": why}
    return {"source": "error specification", "error_spec_um": float(error_spec_um), "phi_um_per_s": phi,
            "eta2_um": eta2, "phi_over_lambda_um": phi / lam, "smallest_error_spec_um": smallest, "reason": why}

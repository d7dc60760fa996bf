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
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.smc import SMCGains

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "paper_gains", "OperatingSet", "SMCDesign",
           "smc_loop", "design_smc", "SUM_SIGMA2"]

#: Table 1 (Section 4.1): K_1..K_4, lambda, eta1, eta2 (units unstated).
PAPER_TABLE1 = {"K": (100.0, 500.0, 2000.0, 500.0), "lambda": 300.0, "eta1": 200.0, "eta2": 20.0}
#: Table 2 (Section 4.3): K_1..K_4 per axis; lambda, eta1, eta2 as in Table 1.
PAPER_TABLE2 = {"x": (50.0, 100.0, 2500.0, 500.0), "y": (50.0, 100.0, 2000.0, 500.0)}
#: sum_l sigma_l(z)^2 for Gaussians one width apart, away from the ends.
SUM_SIGMA2 = float(np.sqrt(np.pi))


@dataclass(frozen=True)
class OperatingSet:
    """The compact set of network inputs the references visit, per sub-network (m, c, k, co).

    Parameters
    ----------
    intervals : tuple of four (float, float)
        ``(lo, hi)`` of the inputs of the m, c, k and coupling sub-networks: ``x_d''``
        (um/s^2), ``x_d'`` (um/s), ``x_d`` (um) and the other axis' position (um).
    """

    intervals: tuple  # four (lo, hi)

    @classmethod
    def from_references(cls, references, lam, velocity_noise_um_per_s=0.0, margin=0.1):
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
        return cls(tuple(iv))

    def networks(self, n_centres=30):
        """One RBF sub-network per interval, centres one width apart across it.

        Parameters
        ----------
        n_centres : int, optional
            Gaussians per sub-network.

        Returns
        -------
        tuple of four SubNetwork
            The m, c, k and coupling sub-networks.
        """
        return tuple(SubNetwork.covering(a, b, n_centres) for a, b in self.intervals)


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


def smc_loop(w_rad_s, zeta, dt_s, delay_samples, lam, eta, K_I, velocity_filter_s, gain=1.0):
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

    Returns
    -------
    control.TransferFunction
        The discrete loop transfer function, sample time ``dt_s``.
    """
    import control
    z = control.tf([1, 0], [1], dt_s)
    plant = control.sample_system(
        control.tf([gain * w_rad_s ** 2], [1, 2 * zeta * w_rad_s, w_rad_s ** 2]), dt_s)
    a = dt_s / (velocity_filter_s + dt_s)
    V = a * (1 - z ** -1) / dt_s / (1 - (1 - a) * z ** -1)
    S = V + lam
    C = eta * S + K_I * dt_s * z ** -1 / (1 - z ** -1) * S
    delay = z ** -int(delay_samples) if delay_samples else 1
    return control.minreal(C * delay * plant, verbose=False)


class _FastLoop:
    """The loop of :func:`smc_loop` as numpy polynomials, for the design search."""

    def __init__(self, w_rad_s, zeta, dt_s, delay_samples, velocity_filter_s, gain=1.0):
        import control
        plant = control.sample_system(
            control.tf([gain * w_rad_s ** 2], [1, 2 * zeta * w_rad_s, w_rad_s ** 2]), dt_s)
        self.Bp = np.asarray(plant.num[0][0], float)
        self.Ap = np.asarray(plant.den[0][0], float)
        self.dt, self.d = dt_s, int(delay_samples)
        self.a = dt_s / (velocity_filter_s + dt_s)
        self.w = np.geomspace(0.1, np.pi / dt_s * 0.999, 4000)
        self.zw = np.exp(1j * self.w * dt_s)

    def polys(self, lam, eta, K_I):
        a, dt = self.a, self.dt
        num = np.polymul(np.polymul([eta, -eta + K_I * dt], [a / dt + lam, -a / dt - lam * (1 - a)]), self.Bp)
        den = np.polymul(np.polymul([1.0, -1.0], [1.0, -(1 - a)]), np.polymul(np.r_[1.0, np.zeros(self.d)], self.Ap))
        return num, den

    def check(self, lam, eta, K_I, gm_min_dB, pm_min_deg):
        num, den = self.polys(lam, eta, K_I)
        n = len(den) - len(num)
        char = np.polyadd(den, np.r_[np.zeros(max(n, 0)), num])
        rho = float(np.max(np.abs(np.roots(char))))
        if rho >= 1.0:
            return False, rho, -np.inf, -np.inf
        L = np.polyval(num, self.zw) / np.polyval(den, self.zw)
        mag = np.abs(L)
        ph = np.unwrap(np.angle(L))
        # gain margin at the first -180 deg crossing (mod 360), phase margin at |L| = 1
        k = np.flatnonzero(np.diff(np.floor((ph + np.pi) / (2 * np.pi))) != 0)
        gm_dB = float(-20 * np.log10(mag[k].max())) if k.size else np.inf
        c = np.flatnonzero(np.diff(np.sign(mag - 1.0)) != 0)
        pm = float(np.min((np.degrees(np.angle(L[c])) + 180.0) % 360.0)) if c.size else 180.0
        return (gm_dB >= gm_min_dB and pm >= pm_min_deg), rho, gm_dB, pm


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
    """

    gains: SMCGains
    w_S_rad_s: float
    K_I_per_s: float
    gain_margin_dB: float
    phase_margin_deg: float
    max_pole_radius: float
    mapping: dict = field(default_factory=dict)
    gain: float = 1.0


def design_smc(w_rad_s, zeta, dt_s, delay_samples, operating_set, eta2_bound_um, *,
               n_centres=30, bias_share=0.5, eta2_factor=1.5, gm_min_dB=6.0, pm_min_deg=30.0,
               velocity_filter_s=None, sigma_mod_per_s=0.05, v_range_V=(-20.0, 120.0),
               gain=1.0):
    """Design SMC+RBF gains for one axis from the plant's scale.

    See the module docstring for the mapping; the result is checked once more with
    ``control.stability_margins`` on :func:`smc_loop`.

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
    n_centres : int, optional
        Gaussians per sub-network.
    bias_share : float
        Fraction of ``K_I`` carried by the four biases.
    eta2_factor : float, optional
        Safety factor on the bound: ``eta2 = eta2_factor * eta2_bound_um``.
    gm_min_dB, pm_min_deg : float, optional
        Least gain margin (dB) and phase margin (deg) of the linearised loop.
    velocity_filter_s : float, optional
        Time constant of the velocity filter (s); default half a control period.
    sigma_mod_per_s : float, optional
        Sigma-modification of the weight law (1/s).
    v_range_V : (float, float), optional
        Amplifier range (V); not used by the design at present.
    gain : float
        Largest static gain of the compensated plant the loop must tolerate (1 for a
        perfect inverse; the identified small-signal gain when it is larger).

    Returns
    -------
    SMCDesign
        The gains (with ``reference_inputs`` and freezing on saturation on), the
        margins and pole radius they were checked with, and the mapping as text.

    Raises
    ------
    ConfigError
        If ``w_rad_s``, ``dt_s``, ``eta2_bound_um`` or ``gain`` is not positive and
        finite, ``zeta`` is negative or not finite, or ``bias_share`` is outside [0, 1].
    DesignError
        When no ``(lambda, w_S, K_I)`` in the search meets the margins.
    """
    w_rad_s = number("w_rad_s", w_rad_s, positive=True)
    dt_s = number("dt_s", dt_s, positive=True)
    eta2_bound_um = number("eta2_bound_um", eta2_bound_um, positive=True)
    zeta = number("zeta", zeta, nonneg=True)
    if not 0.0 <= number("bias_share", bias_share) <= 1.0:
        raise ConfigError(f"bias_share must be within [0, 1], got {bias_share!r}")
    tau = 0.5 * dt_s if velocity_filter_s is None else float(velocity_filter_s)
    gain = number("gain", gain, positive=True)
    loop = _FastLoop(w_rad_s, zeta, dt_s, delay_samples, tau, gain)
    best = None
    for f_lam in (0.02, 0.04, 0.06, 0.1):           # lambda as a fraction of w
        lam = f_lam * w_rad_s
        for f_S in (0.1, 0.2, 0.35, 0.5):           # w_S as a fraction of w
            eta = f_S * w_rad_s / w_rad_s ** 2
            lo, hi = 0.0, 5.0                       # bisection on K_I (1/s)
            ok_hi = None
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                ok, rho, gm, pm = loop.check(lam, eta, mid, gm_min_dB, pm_min_deg)
                if ok:
                    lo, ok_hi = mid, (mid, rho, gm, pm)
                else:
                    hi = mid
            if ok_hi is None:
                continue
            K_I, rho, gm, pm = ok_hi
            score = K_I * lam
            if best is None or score > best[0]:
                best = (score, lam, eta, K_I, rho, gm, pm)
    if best is None:
        raise DesignError(
            f"no sliding-mode design meets gain margin >= {gm_min_dB} dB and phase margin >="
            f" {pm_min_deg} deg on this plant (w = {w_rad_s:.4g} rad/s, zeta = {zeta:.3g},"
            f" dt = {dt_s:g} s, delay {delay_samples}): lower the margins or the delay")
    _, lam, eta, K_I, rho, gm, pm = best
    # the chosen design, checked once more with python-control on the same loop
    import control
    for _ in range(60):
        L = smc_loop(w_rad_s, zeta, dt_s, delay_samples, lam, eta, K_I, tau, gain)
        rho = float(np.max(np.abs(control.feedback(L, 1).poles())))
        gm, pm, _, _, _, _ = control.stability_margins(L)
        gm = float(20 * np.log10(gm)) if np.isfinite(gm) and gm > 0 else float("inf")
        if rho < 1.0 and gm >= gm_min_dB and pm >= pm_min_deg:
            break
        K_I *= 0.98      # the search's grid estimate missed the specification: back off
    else:
        raise DesignError(f"the designed loop misses its own margin specification (GM {gm:.3g} dB >="
                          f" {gm_min_dB}, PM {pm:.3g} deg >= {pm_min_deg}) however far K_I is lowered")
    eta2 = eta2_factor * eta2_bound_um
    phi = 2.0 * eta2 / eta
    ratios = np.asarray(PAPER_TABLE1["K"])
    scale = (1.0 - bias_share) * K_I / (SUM_SIGMA2 * ratios.sum())
    K = tuple(scale * ratios)
    gamma_bias = bias_share * K_I / 4.0
    nets = operating_set.networks(n_centres)
    gains = SMCGains(lam, 0.5 * eta, eta2, K, nets, gamma_bias=gamma_bias,
                     boundary_layer_um_per_s=phi, velocity_filter_s=tau,
                     sigma_mod_per_s=sigma_mod_per_s, w_max_um=10.0 * max(abs(a) for iv in operating_set.intervals[2:] for a in iv),
                     freeze_on_saturation=True, reference_inputs=True,
                     notes={"source": "design_smc"})
    mapping = {
        "lambda_per_s": f"{lam / w_rad_s:.3g} w",
        "eta1_s": f"0.5 w_S / w^2 with w_S = {eta * w_rad_s ** 2 / w_rad_s:.3g} w",
        "eta2_um": f"{eta2_factor:g} (|P| + delta_eps) = {eta2:.4g} um",
        "boundary_layer_um_per_s": "2 eta2 / (eta1 + eta2/phi): half of eta from the switching term",
        "K": f"Table 1 ratios x {scale:.4g}: (1 - {bias_share:g}) K_I / (sqrt(pi) sum K_paper)",
        "gamma_bias": f"{bias_share:g} K_I / 4 (the paper's bias gain 1 in its units)",
        "K_I_per_s": f"{K_I:.4g}, the largest meeting GM >= {gm_min_dB} dB and PM >= {pm_min_deg} deg",
        "gain": f"designed for a compensated-plant gain up to {gain:.3g}",
        "force_units": "a gain G in force units of a plant of stiffness k is G / k here; m -> 1 / w^2",
    }
    return SMCDesign(gains, eta * w_rad_s ** 2, K_I, gm, pm, rho, mapping, float(gain))

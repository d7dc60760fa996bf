"""The 2-axis piezo stage of Eq. (5) and its linearised models.

Per axis ``i`` (``j`` the other axis)::

    m_i x_i'' + c_i x_i' + k_i x_i = k_i [ Cr(H_i(v_i)) + P_i(t) + C_i(x_j) ]

Positions are in micrometres, voltages in volts, time in seconds.  The right-hand
side is written per unit stiffness, so the hysteresis output ``H_i`` (um), the
perturbation ``P_i`` and the coupling ``C_i`` are displacement-equivalent (um); this is
the paper's ``k H_x(v)`` of Eq. (3).  ``Cr`` is creep: a bank of first-order lags with
time constants one per decade, so a step drifts by ``creep_pct_per_decade`` per decade
of time and settles at the hysteresis output.  The coupling (ACE) is a polynomial in
the other axis' position, ``C_i(x_j) = L sum_p a_ip (x_j / L)^p`` with ``L`` the travel.

Every effect can be switched off (:meth:`Stage.without`), so its cost can be measured.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from piezodesign.checks import number
from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import PrandtlIshlinskii

__all__ = ["Axis", "Stage", "EFFECTS", "linearize", "axis_model", "discretize", "zoh_second_order",
           "coupling_gain", "linear_part", "p615_like"]

EFFECTS = ("hysteresis", "creep", "coupling", "perturbation", "noise", "delay", "amplifier")


@dataclass(frozen=True)
class Axis:
    """Linear dynamics and hysteresis of one axis.

    Parameters
    ----------
    mass_kg, damping_N_s_per_m, stiffness_N_per_m : float
        ``m``, ``c``, ``k`` of Eq. (1).
    hysteresis : PrandtlIshlinskii
        The "true" voltage-to-displacement hysteresis (V to um).
    name : str
        Axis name used in messages (``"x"`` or ``"y"``).

    Raises
    ------
    ConfigError
        If a figure is not a finite number in its range, or ``hysteresis`` is not a
        :class:`PrandtlIshlinskii` model.
    """

    mass_kg: float
    damping_N_s_per_m: float
    stiffness_N_per_m: float
    hysteresis: PrandtlIshlinskii
    name: str = "x"

    def __post_init__(self):
        object.__setattr__(self, "mass_kg", number(f"{self.name}.mass_kg", self.mass_kg, positive=True))
        object.__setattr__(self, "damping_N_s_per_m",
                           number(f"{self.name}.damping_N_s_per_m", self.damping_N_s_per_m, nonneg=True))
        object.__setattr__(self, "stiffness_N_per_m",
                           number(f"{self.name}.stiffness_N_per_m", self.stiffness_N_per_m, positive=True))
        if not isinstance(self.hysteresis, PrandtlIshlinskii):
            raise ConfigError(f"{self.name}.hysteresis must be a PrandtlIshlinskii model")

    @property
    def omega_rad_s(self):
        """Undamped natural frequency ``sqrt(k/m)``."""
        return float(np.sqrt(self.stiffness_N_per_m / self.mass_kg))

    @property
    def natural_freq_Hz(self):
        return self.omega_rad_s / (2 * np.pi)

    @property
    def damping_ratio(self):
        return self.damping_N_s_per_m / (2 * np.sqrt(self.stiffness_N_per_m * self.mass_kg))

    @classmethod
    def from_modal(cls, natural_freq_Hz, damping_ratio, mass_kg, hysteresis, name="x"):
        """An axis from natural frequency, damping ratio and moving mass.

        Parameters
        ----------
        natural_freq_Hz : float
            Undamped natural frequency ``sqrt(k/m) / 2 pi`` (Hz), positive.
        damping_ratio : float
            ``c / (2 sqrt(k m))``, not negative.
        mass_kg : float
            Moving mass ``m`` (kg), positive.
        hysteresis : PrandtlIshlinskii
            The "true" hysteresis (V to um).
        name : str, optional
            Axis name used in messages.

        Returns
        -------
        Axis
            With ``k = m w^2`` and ``c = 2 zeta w m``.

        Raises
        ------
        ConfigError
            If a figure is not a finite number in its range.
        """
        w = 2 * np.pi * number(f"{name}.natural_freq_Hz", natural_freq_Hz, positive=True)
        z = number(f"{name}.damping_ratio", damping_ratio, nonneg=True)
        return cls(mass_kg, 2 * z * w * mass_kg, w * w * mass_kg, hysteresis, name)


@dataclass(frozen=True)
class Stage:
    """The 2-axis stage with every effect real stages have.

    Parameters
    ----------
    axes : tuple of two Axis
        The X and Y axes.
    control_period_s : float
        Sample time of the controller (default 10 kHz).
    travel_um : float
        Travel per axis, the coupling's length scale ``L``.
    coupling : ((float, ...), (float, ...))
        Coupling polynomial coefficients ``a_ip``, ``p = 1, 2, ...``: row ``i`` is the
        effect of the other axis on axis ``i``.
    creep_pct_per_decade : float
        Drift after a step, percent of the step per decade of time.
    creep_time_constants_s : tuple of float
        Time constants of the creep lags (one per decade).
    perturbation_um, perturbation_freq_Hz : tuple of two float
        ``P_i(t) = perturbation_um[i] sin(2 pi f_i t)`` (displacement-equivalent).
    noise_rms_um : float
        Position sensor noise, white, Gaussian.
    delay_samples : int
        Computation delay between measurement and applied voltage (0 or more periods).
    v_min_V, v_max_V, slew_V_per_s : float
        Amplifier output range and slew-rate limit.
    notes : dict
        Where each default figure comes from.

    Raises
    ------
    ConfigError
        If a figure is missing, not finite or out of its range, the coupling or a pair
        has the wrong length, or the creep adds up to 100 % or more.
    """

    axes: tuple
    control_period_s: float = 1e-4
    travel_um: float = 420.0
    coupling: tuple = ((0.012, 0.008), (0.012, 0.008))
    creep_pct_per_decade: float = 1.5
    creep_time_constants_s: tuple = (0.01, 0.1, 1.0, 10.0, 100.0)
    perturbation_um: tuple = (0.05, 0.05)
    perturbation_freq_Hz: tuple = (3.0, 4.0)
    noise_rms_um: float = 0.002
    delay_samples: int = 1
    v_min_V: float = -20.0
    v_max_V: float = 120.0
    slew_V_per_s: float = 1e4
    notes: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        if len(self.axes) != 2 or not all(isinstance(a, Axis) for a in self.axes):
            raise ConfigError("axes must be two Axis objects")
        number("control_period_s", self.control_period_s, positive=True)
        number("travel_um", self.travel_um, positive=True)
        if len(self.coupling) != 2:
            raise ConfigError("coupling must have one row per axis")
        coup = tuple(tuple(number(f"coupling[{i}][{p}]", c) for p, c in enumerate(row))
                     for i, row in enumerate(self.coupling))
        object.__setattr__(self, "coupling", coup)
        number("creep_pct_per_decade", self.creep_pct_per_decade, nonneg=True)
        taus = tuple(number(f"creep_time_constants_s[{i}]", t, positive=True)
                     for i, t in enumerate(self.creep_time_constants_s))
        object.__setattr__(self, "creep_time_constants_s", taus)
        if self.creep_pct_per_decade * len(taus) >= 100:
            raise ConfigError("creep_pct_per_decade times the number of decades must stay below 100 %")
        for name in ("perturbation_um", "perturbation_freq_Hz"):
            vals = getattr(self, name)
            if len(vals) != 2:
                raise ConfigError(f"{name} must have two entries (x, y)")
            object.__setattr__(self, name, tuple(
                number(f"{name}[{i}]", v, nonneg=True) for i, v in enumerate(vals)))
        number("noise_rms_um", self.noise_rms_um, nonneg=True)
        if (isinstance(self.delay_samples, (bool, np.bool_))
                or not isinstance(self.delay_samples, (int, np.integer)) or self.delay_samples < 0):
            raise ConfigError(f"delay_samples must be a non-negative integer, got {self.delay_samples!r}")
        lo = number("v_min_V", self.v_min_V)
        hi = number("v_max_V", self.v_max_V)
        if lo >= hi:
            raise ConfigError(f"v_min_V ({lo}) must be below v_max_V ({hi})")
        number("slew_V_per_s", self.slew_V_per_s, positive=True)

    # ---- effects
    def _true(self):
        """The stage with its true parameters: the simulator's door (a stage that hides its
        parameters from the design returns the one it wraps)."""
        return self

    def without(self, *effects):
        """A copy with the named effects switched off (see :data:`EFFECTS`).

        Parameters
        ----------
        *effects : str
            Names from :data:`EFFECTS`; ``"hysteresis"`` keeps the loop's straight line
            (:func:`linear_part`), ``"amplifier"`` removes range and slew limits.

        Returns
        -------
        Stage
            The copy.

        Raises
        ------
        ConfigError
            For a name not in :data:`EFFECTS`.
        """
        unknown = [e for e in effects if e not in EFFECTS]
        if unknown:
            raise ConfigError(f"unknown effect {unknown[0]!r}; effects are {', '.join(EFFECTS)}")
        kw = {}
        if "hysteresis" in effects:
            kw["axes"] = tuple(dataclasses.replace(a, hysteresis=linear_part(a.hysteresis))
                               for a in self.axes)
        if "creep" in effects:
            kw["creep_pct_per_decade"] = 0.0
        if "coupling" in effects:
            kw["coupling"] = ((), ())
        if "perturbation" in effects:
            kw["perturbation_um"] = (0.0, 0.0)
        if "noise" in effects:
            kw["noise_rms_um"] = 0.0
        if "delay" in effects:
            kw["delay_samples"] = 0
        if "amplifier" in effects:
            kw.update(v_min_V=-1e9, v_max_V=1e9, slew_V_per_s=1e15)
        return dataclasses.replace(self, **kw)

    def coupling_um(self, i, x_other_um):
        """``C_i(x_j)`` in um for the other axis' position ``x_other_um``.

        Parameters
        ----------
        i : int
            The axis the coupling acts on (0 X, 1 Y).
        x_other_um : float or array_like
            Position of the other axis (um).

        Returns
        -------
        float or ndarray
            ``L sum_p a_ip (x_j / L)^p`` (um), ``L`` the travel.
        """
        s = np.asarray(x_other_um, dtype=float) / self.travel_um
        return self.travel_um * sum(a * s ** (p + 1) for p, a in enumerate(self.coupling[i]))

    def rest_positions(self, u_um):
        """Static positions ``x = u_x + C_x(y)``, ``y = u_y + C_y(x)`` for the inputs ``u_um``.

        Parameters
        ----------
        u_um : array_like of two float
            Compensated commands of X and Y (um-equivalent).

        Returns
        -------
        ndarray of two float
            The rest positions (um), by fixed-point iteration.
        """
        x = np.asarray(u_um, float).copy()
        for _ in range(100):   # a contraction: the coupling's slope is a few percent
            x_new = np.asarray(u_um, float) + np.array([self.coupling_um(0, x[1]), self.coupling_um(1, x[0])])
            if np.max(np.abs(x_new - x)) < 1e-13 * max(1.0, np.max(np.abs(x_new))):
                return x_new
            x = x_new
        return x

    def creep_weights(self):
        """Weight of each creep lag (fraction of a step added per decade).

        Returns
        -------
        ndarray
            One weight per entry of ``creep_time_constants_s``.
        """
        return np.full(len(self.creep_time_constants_s), self.creep_pct_per_decade / 100.0)

    # ---- linear part for the simulator
    def continuous_matrices(self, with_coupling=True):
        """``A, B`` of the 4-state model ``[x, x', y, y']`` with inputs ``u`` (um-equivalent).

        Parameters
        ----------
        with_coupling : bool, optional
            Include the linear part of the coupling (``a_i1``).

        Returns
        -------
        A : ndarray, shape (4, 4)
        B : ndarray, shape (4, 2)
        """
        A = np.zeros((4, 4))
        B = np.zeros((4, 2))
        for i, ax in enumerate(self.axes):
            w2 = ax.stiffness_N_per_m / ax.mass_kg
            A[2 * i, 2 * i + 1] = 1.0
            A[2 * i + 1, 2 * i] = -w2
            A[2 * i + 1, 2 * i + 1] = -ax.damping_N_s_per_m / ax.mass_kg
            B[2 * i + 1, i] = w2
            if with_coupling and self.coupling[i]:
                A[2 * i + 1, 2 * (1 - i)] += w2 * self.coupling[i][0]
        return A, B

    def zoh_matrices(self, dt=None):
        """Exact zero-order-hold ``Ad, Bd`` at the control period (or ``dt``).

        Parameters
        ----------
        dt : float, optional
            Sample time (s); default ``control_period_s``.

        Returns
        -------
        Ad : ndarray, shape (4, 4)
        Bd : ndarray, shape (4, 2)

        Raises
        ------
        ConfigError
            If ``dt`` is not a positive finite number.
        """
        dt = self.control_period_s if dt is None else number("dt", dt, positive=True)
        A, B = self.continuous_matrices()
        M = np.zeros((6, 6))
        M[:4, :4] = A * dt
        M[:4, 4:] = B * dt
        E = scipy.linalg.expm(M)
        return np.ascontiguousarray(E[:4, :4]), np.ascontiguousarray(E[:4, 4:])


def linear_part(model, v_range_V=(0.0, 100.0)):
    """The straight line through ``model``'s loop over ``v_range_V``, as a one-operator model.

    Used when hysteresis is switched off: the stage keeps its gain and offset.

    Parameters
    ----------
    model : PrandtlIshlinskii
        The hysteresis model.
    v_range_V : (float, float), optional
        Input range cycled twice from the virgin state; the second cycle is fitted.

    Returns
    -------
    PrandtlIshlinskii
        A single zero-threshold operator with the fitted gain and offset.
    """
    lo, hi = v_range_V
    ramp = np.linspace(lo, hi, 500)
    v = np.concatenate([ramp, ramp[::-1], ramp, ramp[::-1]])  # 1 s per cycle at 1 kHz
    y = model.evaluate(v, dt=1e-3, state=model.initial_state(lo, "virgin"))
    gain, offset = np.polyfit(v[1000:], y[1000:], 1)
    return PrandtlIshlinskii([0.0], [gain], offset=offset, input_unit=model.input_unit,
                             output_unit=model.output_unit)


# ---------------------------------------------------------------- python-control models
def coupling_gain(stage, i, x_other_um):
    """Local slope ``dC_i/dx_j`` at the other axis' position (um/um).

    Parameters
    ----------
    stage : Stage
        The stage.
    i : int
        The axis the coupling acts on (0 X, 1 Y).
    x_other_um : float
        Position of the other axis (um).

    Returns
    -------
    float
        ``sum_p p a_ip (x_j / L)^(p-1)``.
    """
    s = float(x_other_um) / stage.travel_um
    return float(sum((p + 1) * a * s ** p for p, a in enumerate(stage.coupling[i])))


def linearize(stage, operating_point_um=(0.0, 0.0)):
    """The 2x2 stage after inverse-hysteresis compensation (Eq. 10), as a ``StateSpace``.

    Inputs ``u_x, u_y`` are the compensated commands (um), outputs ``x, y`` (um); the
    coupling is linearised at ``operating_point_um``.  Creep, delay and noise are not
    part of this model.

    Parameters
    ----------
    stage : Stage
        The stage.
    operating_point_um : (float, float), optional
        Positions of X and Y where the coupling is linearised (um).

    Returns
    -------
    control.StateSpace
        Inputs ``u_x, u_y``, outputs ``x, y``, states ``x, x_dot, y, y_dot``.

    Raises
    ------
    ConfigError
        If an operating point is not finite.
    """
    import control
    op = [number(f"operating_point_um[{i}]", v) for i, v in enumerate(operating_point_um)]
    A, B = stage.continuous_matrices(with_coupling=False)
    for i, ax in enumerate(stage.axes):
        w2 = ax.stiffness_N_per_m / ax.mass_kg
        A[2 * i + 1, 2 * (1 - i)] += w2 * coupling_gain(stage, i, op[1 - i])
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 2] = 1.0
    return control.ss(A, B, C, np.zeros((2, 2)), inputs=["u_x", "u_y"], outputs=["x", "y"],
                      states=["x", "x_dot", "y", "y_dot"], name="stage")


def axis_model(stage, axis=0, form="tf"):
    """One axis alone, ``w^2 / (s^2 + 2 zeta w s + w^2)`` from ``u`` (um) to position (um).

    Parameters
    ----------
    stage : Stage
        The stage.
    axis : int, optional
        0 (X) or 1 (Y).
    form : {"tf", "ss"}, optional
        A ``TransferFunction`` or a ``StateSpace``.

    Returns
    -------
    control.TransferFunction or control.StateSpace
        The axis model, without coupling, creep or delay.
    """
    import control
    ax = stage.axes[axis]
    w2 = ax.stiffness_N_per_m / ax.mass_kg
    name = "xy"[axis]
    sys = control.tf([w2], [1.0, ax.damping_N_s_per_m / ax.mass_kg, w2],
                     inputs=[f"u_{name}"], outputs=[name], name=f"axis_{name}")
    return sys if form == "tf" else control.ss(sys, inputs=[f"u_{name}"], outputs=[name])


def discretize(sys, dt_s, method="zoh"):
    """``control.sample_system`` with the sample time and coefficients checked first.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        A continuous-time system.
    dt_s : float
        Sample time (s).
    method : str, optional
        Discretisation method of ``control.sample_system``.

    Returns
    -------
    control.StateSpace or control.TransferFunction
        The discrete system.

    Raises
    ------
    ConfigError
        If ``dt_s`` is not positive and finite or a coefficient is not finite.
    """
    import control
    dt = number("dt_s", dt_s, positive=True)
    if isinstance(sys, control.StateSpace):
        mats = (sys.A, sys.B, sys.C, sys.D)
    else:
        mats = [np.concatenate([np.ravel(c) for row in sys.num for c in row]),
                np.concatenate([np.ravel(c) for row in sys.den for c in row])]
    if not all(np.all(np.isfinite(np.asarray(m, dtype=float))) for m in mats):
        raise ConfigError("the system has a non-finite coefficient")
    if isinstance(sys, control.TransferFunction) and sys.ninputs == 1 and sys.noutputs == 1:
        # the designs discretise the same few plants hundreds of times: once each is enough
        num, den = _sampled_tf(tuple(map(float, mats[0])), tuple(map(float, mats[1])), dt, method)
        return control.tf(list(num), list(den), dt, inputs=sys.input_labels, outputs=sys.output_labels)
    return control.sample_system(sys, dt, method=method)


@functools.lru_cache(maxsize=4096)
def _sampled_tf(num, den, dt_s, method):
    import control
    d = control.sample_system(control.tf(list(num), list(den)), dt_s, method=method)
    return tuple(np.ravel(d.num[0][0]).astype(float)), tuple(np.ravel(d.den[0][0]).astype(float))


def zoh_second_order(gain, w_rad_s, zeta, dt_s):
    """Zero-order-hold discretisation of ``gain w^2 / (s^2 + 2 zeta w s + w^2)``.

    Parameters
    ----------
    gain : float
        Static gain.
    w_rad_s : float
        Natural frequency (rad/s).
    zeta : float
        Damping ratio.
    dt_s : float
        Sample time (s).

    Returns
    -------
    num, den : ndarray
        Coefficients in ``z``, highest power first (``den[0] = 1``); fresh arrays.
    """
    num, den = _sampled_tf((float(gain * w_rad_s ** 2),), (1.0, float(2 * zeta * w_rad_s), float(w_rad_s ** 2)),
                           float(dt_s), "zoh")
    return np.array(num), np.array(den)


# ---------------------------------------------------------------- the default stage
def p615_like(hysteresis=None):
    """A P-615-NanoCube-like stage (see ``notes`` for where each figure comes from).

    Parameters
    ----------
    hysteresis : PrandtlIshlinskii, optional
        The true hysteresis of both axes; default
        :func:`~piezodesign.stage.default.default_hysteresis`.

    Returns
    -------
    Stage
        450 Hz, damping ratio 0.05, 0.1 kg per axis, 420 um travel, and the effects'
        defaults of :class:`Stage`.
    """
    from piezodesign.stage.default import default_hysteresis
    h = default_hysteresis() if hysteresis is None else hysteresis
    notes = {
        "travel_um": "420 um in X and Y: the paper, Section 4 (P-615 NanoCube).",
        "voltage": "-20 to 120 V: the usual range of PICMA multilayer piezo amplifiers;"
                   " assumption, no P-615 datasheet at hand.",
        "resonance": "450 Hz, damping ratio 0.05, moving mass 0.1 kg: assumption (lightly damped"
                     " flexure stage of this size); no datasheet figure at hand.",
        "hysteresis": "derived from the measured DBO actuator loop (shared/data/dbo), input scaled"
                      " from 0-3.6 V to 0-100 V and output to 3 um/V, rate dependence added;"
                      " see piezodesign/stage/default.py.",
        "creep": "1.5 % per decade from 10 ms to 100 s: typical open-loop piezo creep (assumption).",
        "coupling": "1.2 % linear plus 0.8 % quadratic crosstalk of the other axis at full travel"
                    " (assumption, in the 1-3 % range of parallel-kinematic stages).",
        "noise": "2 nm RMS capacitive sensor noise (assumption).",
        "delay": "one control period of computation delay (the paper's dSPACE loop).",
        "slew": "10 V/ms amplifier slew limit (assumption).",
    }
    axes = (Axis.from_modal(450.0, 0.05, 0.1, h, "x"), Axis.from_modal(450.0, 0.05, 0.1, h, "y"))
    return Stage(axes=axes, notes=notes)

"""PD and PI comparator controllers with inverse-hysteresis and coupling feedforward (Fig. 15).

Naming: in this project "PI" is only ever the Proportional–Integral *controller*; the
Prandtl–Ishlinskii model is called *hysteresis* (the paper uses "PI" for both).

Per axis the controller computes the compensated command (um) and turns it into a
voltage through the inverse hysteresis model::

    e_k = x_d,k - y_k                                   (um)
    u_k = x_d,k - C_i(y_j,k) + kp e_k + I_k + D_k - K(z) y_k
    v_k = clip(H^{-1}(u_k), v_min_V, v_max_V)           (V)

(feedforward, plus ``C(z)`` on the error, less an optional damping loop ``K(z)`` on the
measured position: :class:`~piezodesign.controllers.resonance.DampingLoop`, none by default),
so that, with an exact inverse and coupling model, the plant seen by the feedback is
Eq. (10), ``G(s) = w^2 / (s^2 + 2 zeta w s + w^2)`` from ``u`` to the position.  The
feedforward is the one SMC+RBF's model-based ``G`` carries: the inverse hysteresis and
the identified axes coupling ``C_i(x_j) = L (c1 s + c2 s^2)``, ``s = x_j / L``, of the
other axis' *measured* position (its reference need not exist: in the paper's first task
the other axis is driven by a voltage); none by default.  That position is read through an
optional low-pass (``coupling_filter``, below the lowest resonance of the uncertainty set):
compensating a measurement one or two periods old closes a loop x -> y -> x through both
axes' resonances, which a PD tuned to Ms = 2 at the resonance lets oscillate at the slew
limit on the least damped, fastest corner.  A reading beyond the travel (``|x_j| > L``) is
held at it: no position the coupling was identified on.

Discretisation: **backward Euler** for both dynamic terms of
``C(s) = kp + ki/s + kd s/(tf_s s + 1)``:

* integral ``I_k = I_{k-1} + ki T e_k``, i.e. ``ki T z/(z - 1)``;
* filtered derivative ``D_k = a D_{k-1} + b (e_k - e_{k-1})`` with
  ``a = tf/(tf + T)``, ``b = kd/(tf + T)``, i.e. ``b (z - 1)/(z - a)``.

Backward Euler keeps the derivative filter's pole at ``a`` in ``[0, 1)`` for every
``tf_s`` (Tustin puts it on the negative real axis for ``tf_s < T/2``, which rings at
the Nyquist frequency) and adds no delay to the integral.  The design in
:mod:`piezodesign.controllers.tuning` uses exactly this ``C(z)`` (:func:`discrete_coefficients`),
so no approximation sits between the tuned margins and the kernel.

Saturation: the voltage is clipped to the amplifier range the controller is given and,
when a slew-rate limit is given, its change per period to ``slew_V_per_s T`` (so the
amplifier's own slew limiter, which acts on the delayed command, never binds and the
controller knows the voltage that is really applied).  When it clips, the inverse model's
state is rewound and advanced with the clipped voltage (the compensator keeps tracking the
applied voltage), and with ``anti_windup`` on the integrator is *clamped* (conditional
integration): the integration step is skipped whenever it would push the voltage further
into the limit.  With ``anti_windup`` off the integrator integrates regardless (for
comparison).

The first sample is bumpless for the derivative: ``e_{-1}`` is taken equal to ``e_0``.

The step kernel is :func:`piezodesign.kernels.pid.pid_step`; its parameter and state
layout is declared in :mod:`piezodesign.kernels.layout`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.controllers.base import Controller
from piezodesign.errors import ConfigError
from piezodesign.kernels.layout import pid_layouts
from piezodesign.controllers.resonance import DampingLoop, ResonanceFilter, damping_coefficients, filter_coefficients
from piezodesign.kernels.pid import pid_step

__all__ = ["PIDGains", "PID", "discrete_coefficients"]


@dataclass(frozen=True)
class PIDGains:
    """Gains of ``C(s) = kp + ki/s + kd s/(tf_s s + 1)`` for one axis.

    Parameters
    ----------
    kp : float
        Proportional gain, um of command per um of error (dimensionless), ``>= 0``.
    ki : float
        Integral gain in 1/s, ``>= 0``.
    kd : float
        Derivative gain in s, ``>= 0``.
    tf_s : float
        Time constant of the first-order derivative filter in s; must be positive when
        ``kd > 0`` (ignored otherwise).
    name : str
        A label for reports ("PD", "PI", ...).
    resonance_filter : ResonanceFilter, dict or None
        A filter on the error ahead of the controller
        (:class:`~piezodesign.controllers.resonance.ResonanceFilter`); None for none.
    damping : DampingLoop, dict or None
        A damping loop on the measured position, subtracted from the command
        (:class:`~piezodesign.controllers.resonance.DampingLoop`); None for none.

    Raises
    ------
    ConfigError
        When a gain is not a non-negative number, or ``tf_s`` is not positive while ``kd > 0``.
    """

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    tf_s: float = 0.0
    name: str = "pid"
    resonance_filter: object = None
    damping: object = None

    def __post_init__(self):
        owner = f"PIDGains({self.name!r})"
        for f in ("kp", "ki", "kd", "tf_s"):
            object.__setattr__(self, f, number(f"{owner}.{f}", getattr(self, f), nonneg=True))
        if self.kd > 0 and not self.tf_s > 0:
            raise ConfigError(f"{owner}.tf_s must be positive when kd > 0 (derivative filter),"
                              f" got {self.tf_s!r}")
        if not isinstance(self.name, str):
            raise ConfigError(f"PIDGains.name must be a string, got {self.name!r}")
        object.__setattr__(self, "resonance_filter",
                           ResonanceFilter.coerce(self.resonance_filter, f"{owner}.resonance_filter"))
        object.__setattr__(self, "damping", DampingLoop.coerce(self.damping, f"{owner}.damping"))

    @property
    def kind(self):
        """The terms this controller has.

        Returns
        -------
        str
            ``"P"``, ``"PI"``, ``"PD"``, ``"PID"``, ``"I"``, ... (``"0"`` when every gain is zero).
        """
        s = ("P" if self.kp > 0 else "") + ("I" if self.ki > 0 else "") + ("D" if self.kd > 0 else "")
        return s or "0"

    def to_dict(self):
        """Plain-Python description (the constructor's keyword arguments).

        Returns
        -------
        dict
        """
        f = self.resonance_filter
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "tf_s": self.tf_s, "name": self.name,
                "resonance_filter": None if f is None else f.to_dict(),
                "damping": None if self.damping is None else self.damping.to_dict()}


def discrete_coefficients(gains, dt_s):
    """``(kp, ki T, a, b)`` of the backward-Euler controller the kernel runs.

    ``C(z) = kp + ki T z/(z - 1) + b (z - 1)/(z - a)``, ``a = tf/(tf + T)``,
    ``b = kd/(tf + T)`` (``a = b = 0`` without derivative action).

    Parameters
    ----------
    gains : PIDGains
        The continuous-time gains.
    dt_s : float
        Control period ``T`` (s).

    Returns
    -------
    (float, float, float, float)
        ``kp``, ``ki T``, ``a``, ``b``.

    Raises
    ------
    ConfigError
        When ``gains`` is not a :class:`PIDGains` or ``dt_s`` is not a positive number.
    """
    if not isinstance(gains, PIDGains):
        raise ConfigError(f"gains must be PIDGains, got {type(gains).__name__}")
    T = number("discrete_coefficients.dt_s", dt_s, positive=True)
    if gains.kd > 0:
        a = gains.tf_s / (gains.tf_s + T)
        b = gains.kd / (gains.tf_s + T)
    else:
        a = b = 0.0
    return gains.kp, gains.ki * T, a, b


class PID(Controller):
    """PD / PI / PID comparator with inverse-hysteresis feedforward (Fig. 15).

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        Hysteresis models (V to um) whose inverses compensate the stage.
    dt_s : float
        Control period.
    gains : PIDGains or (PIDGains, PIDGains)
        One set for both axes, or one per axis (x, y).
    v_min_V, v_max_V : float
        Amplifier range: the commanded voltage is clipped to it and anti-windup acts
        when it clips.
    slew_V_per_s : float, optional
        Amplifier slew-rate limit: the command's change per period is limited to it too,
        with the same anti-windup (default: no limit).
    anti_windup : bool
        Clamp the integrator while the voltage saturates (default on).
    name : str, optional
        Default ``"<kind> + inverse feedforward"``.
    coupling : ((float, ...), (float, ...)) or None, optional
        The identified coupling ``a_1, a_2`` of each axis (x, y), as
        :func:`~piezodesign.study.experiments.identify_coupling_on_stage` returns them (at
        most two coefficients; missing ones are 0); None (default): no coupling compensation.
    travel_um : float, optional
        The coupling's length scale ``L`` (um); required with ``coupling``.
    coupling_filter : ResonanceFilter, dict or None, optional
        A filter on the other axis' measured position the compensation reads
        (:func:`~piezodesign.controllers.resonance.coupling_filter`); None: read as measured.

    Raises
    ------
    ConfigError
        For gains that are not :class:`PIDGains`, a range with ``v_min_V >= v_max_V``, a
        non-positive slew-rate limit, a bad control period, or a coupling that is not two
        rows of at most two finite numbers with a positive travel.
    """

    kernel = staticmethod(pid_step)
    log_names = ("err_x_um", "err_y_um", "int_x_um", "int_y_um", "u_x_um", "u_y_um")

    def __init__(self, models, dt_s, gains, v_min_V, v_max_V, *, slew_V_per_s=None,
                 anti_windup=True, name=None, coupling=None, travel_um=None, coupling_filter=None):
        super().__init__(models, dt_s)
        if isinstance(gains, PIDGains):
            gains = (gains, gains)
        gains = tuple(gains)
        if len(gains) != 2 or not all(isinstance(g, PIDGains) for g in gains):
            raise ConfigError("gains must be one PIDGains or a pair (x, y) of PIDGains")
        lo = number("PID.v_min_V", v_min_V)
        hi = number("PID.v_max_V", v_max_V)
        if lo >= hi:
            raise ConfigError(f"PID.v_min_V ({lo}) must be below PID.v_max_V ({hi})")
        slew = number("PID.slew_V_per_s", slew_V_per_s, positive=True, optional=True)
        if slew is None:
            slew = np.inf
        self.gains = gains
        self.slew_V_per_s = slew
        self.v_min_V = lo
        self.v_max_V = hi
        self.anti_windup = bool(anti_windup)
        if name is None:
            kinds = {g.kind for g in gains}
            name = f"{'/'.join(sorted(kinds))} + inverse feedforward"
        self.name = str(name)
        self.coupling, self.travel_um = _coupling(coupling, travel_um)
        self.coupling_filter = ResonanceFilter.coerce(coupling_filter, "PID.coupling_filter")

    @classmethod
    def for_stage(cls, stage, models, gains, **kw):
        """A controller at ``stage``'s control period, amplifier range and slew-rate limit.

        Parameters
        ----------
        stage : piezodesign.stage.plant.Stage
            The stage the controller runs on.
        models : tuple of two PrandtlIshlinskii
            Hysteresis models whose inverses compensate the stage.
        gains : PIDGains or (PIDGains, PIDGains)
            One set for both axes, or one per axis.
        **kw
            Further keyword arguments of :class:`PID` (``slew_V_per_s`` defaults to the stage's,
            ``travel_um`` to the stage's when ``coupling`` is given).

        Returns
        -------
        PID
        """
        kw.setdefault("slew_V_per_s", stage.slew_V_per_s)
        if kw.get("coupling") is not None:
            kw.setdefault("travel_um", stage.travel_um)
        return cls(models, stage.control_period_s, gains, stage.v_min_V, stage.v_max_V, **kw)

    def _own(self):
        dv = self.slew_V_per_s * self.dt_s if np.isfinite(self.slew_V_per_s) else 1e300
        layout = pid_layouts([m.initial_state(0.0).size for m in self.models])
        p = layout.params.pack(
            v_min_V=self.v_min_V, v_max_V=self.v_max_V, anti_windup=1.0 if self.anti_windup else 0.0,
            dv_max_V=dv, travel_um=1.0 if self.travel_um is None else self.travel_um,
            **{f"axis_{a}": layout.axis.pack(
                filter=filter_coefficients(g.resonance_filter, self.dt_s), c1=c[0], c2=c[1],
                coupling_filter=filter_coefficients(self.coupling_filter, self.dt_s),
                damping=damping_coefficients(g.damping, self.dt_s),
                **dict(zip(("kp", "kiT", "a", "b"), discrete_coefficients(g, self.dt_s))))
                for a, g, c in zip("xy", self.gains, self._coefficients())})
        return p, np.zeros(layout.state.size)

    def coupling_um(self, axis, x_other_um):
        """The coupling this controller compensates on ``axis``, ``L (c1 s + c2 s^2)``, ``s = x_j / L``
        held within ``[-1, 1]``.

        Parameters
        ----------
        axis : int
            The axis it acts on (0 X, 1 Y).
        x_other_um : float
            The other axis' position (um).

        Returns
        -------
        float
            In um; 0 without coupling compensation.
        """
        if self.coupling is None:
            return 0.0
        c1, c2 = self._coefficients()[axis]
        xo = min(1.0, max(-1.0, float(x_other_um) / self.travel_um))   # held at the travel, as the kernel does
        return self.travel_um * (c1 * xo + c2 * xo * xo)

    def _coefficients(self):
        """``(c1, c2)`` per axis; zeros without coupling compensation."""
        if self.coupling is None:
            return ((0.0, 0.0), (0.0, 0.0))
        return tuple(tuple(row) + (0.0,) * (2 - len(row)) for row in self.coupling)


def _coupling(coupling, travel_um):
    """The checked coupling rows and travel (both None without compensation)."""
    if coupling is None:
        if travel_um is not None:
            number("PID.travel_um", travel_um, positive=True)
        return None, None if travel_um is None else float(travel_um)
    try:
        rows = [list(r) for r in coupling]
    except TypeError:
        raise ConfigError(f"PID.coupling must be two rows (x, y) of coefficients, got {coupling!r}") from None
    if len(rows) != 2:
        raise ConfigError(f"PID.coupling must have one row per axis (2), got {len(rows)}")
    out = []
    for i, row in enumerate(rows):
        if len(row) > 2:
            raise ConfigError(f"PID.coupling[{i}] has {len(row)} coefficients; the compensation takes at"
                              f" most 2 (a_1, a_2)")
        out.append(tuple(number(f"PID.coupling[{i}][{p}]", c) for p, c in enumerate(row)))
    if travel_um is None:
        raise ConfigError("PID.travel_um is required with a coupling (its length scale L)")
    return tuple(out), number("PID.travel_um", travel_um, positive=True)

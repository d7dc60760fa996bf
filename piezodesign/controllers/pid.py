"""PD and PI comparator controllers with inverse-hysteresis feedforward (Fig. 15).

Naming (paper.md, reading note 1): in this module "PI" is the Proportional–Integral
*controller*; the Prandtl–Ishlinskii *hysteresis* model is only ever called
``hysteresis`` here.

Per axis the controller computes the compensated command (um) and turns it into a
voltage through the inverse hysteresis model::

    e_k = x_d,k - y_k                                   (um)
    u_k = x_d,k + kp e_k + I_k + D_k                    (feedforward of x_d plus C(z) e)
    v_k = clip(H^{-1}(u_k), v_min_V, v_max_V)           (V)

so that, with an exact inverse, the plant seen by the feedback is Eq. (10),
``G(s) = w^2 / (s^2 + 2 zeta w s + w^2)`` from ``u`` to the position.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from piezodesign.controllers.base import Controller, hysteresis_views
from piezodesign.checks import number
from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import hyst_inverse_step, hyst_step

__all__ = ["PIDGains", "PID", "discrete_coefficients"]

# own parameter layout (after dt, which Controller.setup puts first):
#   [v_min, v_max, anti_windup, dv_max, kp_x, kiT_x, a_x, b_x, kp_y, kiT_y, a_y, b_y]
_P_HEAD = 4
_P_AXIS = 4
# own state layout:
#   [I_x, D_x, eprev_x, vprev_x, I_y, D_y, eprev_y, vprev_y, started, scratch_x (m0), scratch_y (m1)]
_S_AXIS = 4
_S_HEAD = 2 * _S_AXIS + 1


def _number(owner, field, x):
    return number(f"{owner}.{field}", x)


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
    """

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    tf_s: float = 0.0
    name: str = "pid"

    def __post_init__(self):
        owner = f"PIDGains({self.name!r})"
        for f in ("kp", "ki", "kd", "tf_s"):
            x = _number(owner, f, getattr(self, f))
            if x < 0:
                raise ConfigError(f"{owner}.{f} must not be negative, got {x!r}")
            object.__setattr__(self, f, x)
        if self.kd > 0 and not self.tf_s > 0:
            raise ConfigError(f"{owner}.tf_s must be positive when kd > 0 (derivative filter),"
                              f" got {self.tf_s!r}")
        if not isinstance(self.name, str):
            raise ConfigError(f"PIDGains.name must be a string, got {self.name!r}")

    @property
    def kind(self):
        """``"P"``, ``"PI"``, ``"PD"``, ``"PID"``, ``"I"``, ... (``"0"`` when every gain is zero)."""
        s = ("P" if self.kp > 0 else "") + ("I" if self.ki > 0 else "") + ("D" if self.kd > 0 else "")
        return s or "0"

    def to_dict(self):
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "tf_s": self.tf_s, "name": self.name}


def discrete_coefficients(gains, dt_s):
    """``(kp, ki T, a, b)`` of the backward-Euler controller the kernel runs.

    ``C(z) = kp + ki T z/(z - 1) + b (z - 1)/(z - a)``, ``a = tf/(tf + T)``,
    ``b = kd/(tf + T)`` (``a = b = 0`` without derivative action).
    """
    if not isinstance(gains, PIDGains):
        raise ConfigError(f"gains must be PIDGains, got {type(gains).__name__}")
    T = _number("discrete_coefficients", "dt_s", dt_s)
    if T <= 0:
        raise ConfigError(f"dt_s must be positive, got {dt_s!r}")
    if gains.kd > 0:
        a = gains.tf_s / (gains.tf_s + T)
        b = gains.kd / (gains.tf_s + T)
    else:
        a = b = 0.0
    return gains.kp, gains.ki * T, a, b


# ---------------------------------------------------------------- the compiled kernel
@njit(cache=True)
def _pid_axis(hp, hs, scratch, p, pb, s, sb, first, ref, y, dt, v_lo, v_hi, aw, dv_max):
    """One axis: returns ``(v, e, I, u)`` and updates the axis' state in place."""
    kp = p[pb]
    kiT = p[pb + 1]
    a = p[pb + 2]
    b = p[pb + 3]
    e = ref - y
    if first:
        s[sb + 2] = e
    else:  # the slew-rate limit, as a range around the previous command
        v_lo = max(v_lo, s[sb + 3] - dv_max)
        v_hi = min(v_hi, s[sb + 3] + dv_max)
    d = a * s[sb + 1] + b * (e - s[sb + 2])
    i_new = s[sb] + kiT * e
    u = ref + kp * e + i_new + d
    m = hs.shape[0]
    for j in range(m):
        scratch[j] = hs[j]
    v = hyst_inverse_step(hp, hs, u, dt)
    if v > v_hi or v < v_lo:
        vc = v_hi if v > v_hi else v_lo
        # rewind the compensator and move it with the voltage that is really applied
        for j in range(m):
            hs[j] = scratch[j]
        hyst_step(hp, hs, vc, dt)
        if aw and ((v > v_hi and kiT * e > 0.0) or (v < v_lo and kiT * e < 0.0)):
            i_new = s[sb]  # clamping: no integration further into the limit
        v = vc
    s[sb] = i_new
    s[sb + 1] = d
    s[sb + 2] = e
    s[sb + 3] = v
    return v, e, i_new, u


@njit(cache=True)
def pid_step(p, s, t, y_meas, ref, v_out, log):
    """PD/PI/PID feedback plus inverse-hysteresis feedforward, both axes, one period.

    ``log``: error (um), integrator state (um) and compensated command (um) per axis.
    """
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po]
    v_lo = p[po + 1]
    v_hi = p[po + 2]
    aw = p[po + 3] != 0.0
    dv_max = p[po + 4]
    pb = po + 1 + _P_HEAD
    first = s[so + 2 * _S_AXIS] == 0.0
    m0 = hs0.shape[0]
    m1 = hs1.shape[0]
    sc0 = s[so + _S_HEAD:so + _S_HEAD + m0]
    sc1 = s[so + _S_HEAD + m0:so + _S_HEAD + m0 + m1]
    v0, e0, i0, u0 = _pid_axis(hp0, hs0, sc0, p, pb, s, so, first,
                               ref[0, 0], y_meas[0], dt, v_lo, v_hi, aw, dv_max)
    v1, e1, i1, u1 = _pid_axis(hp1, hs1, sc1, p, pb + _P_AXIS, s, so + _S_AXIS, first,
                               ref[1, 0], y_meas[1], dt, v_lo, v_hi, aw, dv_max)
    s[so + 2 * _S_AXIS] = 1.0
    v_out[0] = v0
    v_out[1] = v1
    log[0] = e0
    log[1] = e1
    log[2] = i0
    log[3] = i1
    log[4] = u0
    log[5] = u1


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
    """

    kernel = staticmethod(pid_step)
    log_names = ("err_x_um", "err_y_um", "int_x_um", "int_y_um", "u_x_um", "u_y_um")

    def __init__(self, models, dt_s, gains, v_min_V, v_max_V, *, slew_V_per_s=None,
                 anti_windup=True, name=None):
        super().__init__(models, dt_s)
        if isinstance(gains, PIDGains):
            gains = (gains, gains)
        gains = tuple(gains)
        if len(gains) != 2 or not all(isinstance(g, PIDGains) for g in gains):
            raise ConfigError("gains must be one PIDGains or a pair (x, y) of PIDGains")
        lo = _number("PID", "v_min_V", v_min_V)
        hi = _number("PID", "v_max_V", v_max_V)
        if lo >= hi:
            raise ConfigError(f"PID.v_min_V ({lo}) must be below PID.v_max_V ({hi})")
        if slew_V_per_s is None:
            slew = np.inf
        else:
            slew = _number("PID", "slew_V_per_s", slew_V_per_s)
            if slew <= 0:
                raise ConfigError(f"PID.slew_V_per_s must be positive, got {slew_V_per_s!r}")
        self.gains = gains
        self.slew_V_per_s = slew
        self.v_min_V = lo
        self.v_max_V = hi
        self.anti_windup = bool(anti_windup)
        if name is None:
            kinds = {g.kind for g in gains}
            name = f"{'/'.join(sorted(kinds))} + inverse feedforward"
        self.name = str(name)

    @classmethod
    def for_stage(cls, stage, models, gains, **kw):
        """A controller at ``stage``'s control period, amplifier range and slew-rate limit."""
        kw.setdefault("slew_V_per_s", stage.slew_V_per_s)
        return cls(models, stage.control_period_s, gains, stage.v_min_V, stage.v_max_V, **kw)

    def _own(self):
        dv = self.slew_V_per_s * self.dt_s if np.isfinite(self.slew_V_per_s) else 1e300
        p = [self.v_min_V, self.v_max_V, 1.0 if self.anti_windup else 0.0, dv]
        for g in self.gains:
            p.extend(discrete_coefficients(g, self.dt_s))
        m = [m.initial_state(0.0).size for m in self.models]
        s = np.zeros(_S_HEAD + m[0] + m[1])
        return np.asarray(p, float), s

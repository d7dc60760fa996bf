"""A controller wrapped in the guard: output limits, measurement and reference checks, fault
latch and safe ramp, frozen-sensor detection, adaptation hold on saturation.

:class:`GuardedController` is itself a controller (``kernel``, ``setup``, ``dt_s``,
``log_names``, ``name``): its kernel is :func:`piezodesign.kernels.guard.guarded_step`, which
calls the wrapped controller's own step, so the simulator runs it as it runs any controller,
and :mod:`piezodesign.runtime` and the generated C run the same step.  What each check does
is described in :mod:`piezodesign.kernels.guard`; :class:`GuardConfig` holds its settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.controllers.base import Controller
from piezodesign.controllers.pid import PID
from piezodesign.controllers.smc import SlidingModeController
from piezodesign.errors import ConfigError
from piezodesign.kernels.guard import guarded_step
from piezodesign.kernels.layout import (
    FILT_S_SIZE, GUARD_KIND_FEEDFORWARD, GUARD_KIND_PID, GUARD_KIND_SMC, controller_layouts, guard_layouts,
    hysteresis_layouts, pid_layouts,
)

__all__ = ["GuardConfig", "GuardedController", "GUARD_LOG_NAMES", "DEFAULT_SLEW_V_PER_S"]

#: The guard's own log columns, before the controller's.
GUARD_LOG_NAMES = ("measurement_fault", "reference_fault", "fault_latched", "saturated")
#: The slew-rate limit a guard applies when neither its settings nor the controller give one
#: (the default stage's amplifier, :class:`piezodesign.stage.plant.Stage`).
DEFAULT_SLEW_V_PER_S = 1e4


@dataclass(frozen=True)
class GuardConfig:
    """Settings of the guard; ``None`` takes the default from the controller and its models.

    Parameters
    ----------
    v_range_V : (float, float), optional
        Output range; default the controller's amplifier range.
    slew_V_per_s : float, optional
        Slew-rate limit of the output; default the controller's, else :data:`DEFAULT_SLEW_V_PER_S`.
    measurement_range_um : (float, float), optional
        Valid measurements; default the reachable range widened by a quarter of its span on
        each side.
    reference_range_um : (float, float), optional
        Accepted reference positions; default the reachable range: the outputs of the
        controller's hysteresis models, both axes, over the output range (loading branch).
    burst_max_samples : int
        More consecutive invalid measurements than this latch the fault (default 50: 5 ms
        at 10 kHz).
    v_safe_V : float
        The voltage a latched fault ramps to (clipped into the output range).
    safe_ramp_V_per_s : float
        The rate of that ramp (at most the slew-rate limit).
    frozen_time_s : float
        A measurement repeating for this long while the output moves is a frozen sensor
        (0: no check).
    frozen_tol_um : float
        How close counts as repeating (0: the same value).
    frozen_dv_V : float
        How much the output must move (summed ``|dv|``) meanwhile.
    freeze_on_saturation : bool
        Hold the adaptation in the sample after a saturated one.

    Raises
    ------
    ConfigError
        For a value out of its range, naming the field.
    """

    v_range_V: tuple | None = None
    slew_V_per_s: float | None = None
    measurement_range_um: tuple | None = None
    reference_range_um: tuple | None = None
    burst_max_samples: int = 50
    v_safe_V: float = 0.0
    safe_ramp_V_per_s: float = 1000.0
    frozen_time_s: float = 0.005
    frozen_tol_um: float = 0.0
    frozen_dv_V: float = 1.0
    freeze_on_saturation: bool = True

    def __post_init__(self):
        for name in ("v_range_V", "measurement_range_um", "reference_range_um"):
            r = getattr(self, name)
            if r is not None:
                lo, hi = (number(f"{name}[{i}]", x) for i, x in enumerate(tuple(r)))
                if not lo < hi:
                    raise ConfigError(f"{name}: the lower bound {lo} must be below the upper {hi}")
                object.__setattr__(self, name, (lo, hi))
        number("slew_V_per_s", self.slew_V_per_s, positive=True, optional=True)
        number("burst_max_samples", self.burst_max_samples, nonneg=True)
        if int(self.burst_max_samples) != self.burst_max_samples:
            raise ConfigError(f"burst_max_samples must be a whole number, got {self.burst_max_samples!r}")
        number("v_safe_V", self.v_safe_V)
        number("safe_ramp_V_per_s", self.safe_ramp_V_per_s, positive=True)
        number("frozen_time_s", self.frozen_time_s, nonneg=True)
        number("frozen_tol_um", self.frozen_tol_um, nonneg=True)
        number("frozen_dv_V", self.frozen_dv_V, nonneg=True)


def _kind(controller):
    if isinstance(controller, SlidingModeController):
        return GUARD_KIND_SMC
    if isinstance(controller, PID):
        return GUARD_KIND_PID
    if type(controller).kernel is Controller.kernel or controller.kernel is None:
        raise ConfigError(f"{type(controller).__name__} has no step kernel to guard")
    from piezodesign.kernels.controller import feedforward_step
    if controller.kernel is not feedforward_step:
        raise ConfigError(f"the guard does not know the kernel of {type(controller).__name__}")
    return GUARD_KIND_FEEDFORWARD


def reachable_range_um(models, v_range_V, n=401):
    """The outputs of two models over ``v_range_V`` on the loading branch, both axes.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        The models.
    v_range_V : (float, float)
        The input range.
    n : int
        Samples of the ramp.

    Returns
    -------
    (float, float)
        The largest low and the smallest high output of the two axes (um): positions both
        axes can reach.
    """
    lows, highs = [], []
    for m in models:
        y = m.evaluate(np.linspace(v_range_V[0], v_range_V[1], n), dt=1e-3)
        lows.append(float(np.min(y)))
        highs.append(float(np.max(y)))
    return max(lows), min(highs)


class GuardedController:
    """A controller behind the guard of :mod:`piezodesign.kernels.guard`.

    Parameters
    ----------
    controller : SlidingModeController, PID or InverseFeedforward
        The controller the guard wraps.
    config : GuardConfig, optional
        The guard's settings (defaults from the controller).

    Raises
    ------
    ConfigError
        For a controller the guard cannot wrap or settings out of range.

    Attributes
    ----------
    limits : dict
        The resolved settings: ``v_range_V``, ``dv_max_V`` (per sample),
        ``measurement_range_um``, ``reference_range_um``.
    """

    kernel = staticmethod(guarded_step)

    def __init__(self, controller, config=None):
        config = GuardConfig() if config is None else config
        if not isinstance(config, GuardConfig):
            raise ConfigError("config must be a GuardConfig")
        self.kind = _kind(controller)
        self.controller = controller
        self.config = config
        self.dt_s = controller.dt_s
        self.name = f"{controller.name} (guarded)"
        self.log_names = GUARD_LOG_NAMES + tuple(controller.log_names)
        v_range = config.v_range_V
        if v_range is None:
            if isinstance(controller, SlidingModeController):
                v_range = controller.v_range_V
            elif isinstance(controller, PID):
                v_range = (controller.v_min_V, controller.v_max_V)
            else:
                raise ConfigError("v_range_V is needed for a controller without an amplifier range")
        slew = config.slew_V_per_s
        if slew is None:
            slew = getattr(controller, "slew_V_per_s", np.inf)
            slew = DEFAULT_SLEW_V_PER_S if not np.isfinite(slew) else slew
        reach = config.reference_range_um or reachable_range_um(controller.models, v_range)
        meas = config.measurement_range_um
        if meas is None:
            span = reach[1] - reach[0]
            meas = (reach[0] - 0.25 * span, reach[1] + 0.25 * span)
        dv = float(slew) * self.dt_s
        self.limits = {"v_range_V": tuple(float(v) for v in v_range), "dv_max_V": dv,
                       "measurement_range_um": tuple(meas), "reference_range_um": tuple(reach)}
        self._guard = {
            "kind": float(self.kind), "v_min_V": v_range[0], "v_max_V": v_range[1], "dv_max_V": dv,
            "y_min_um": meas[0], "y_max_um": meas[1], "ref_min_um": reach[0], "ref_max_um": reach[1],
            "burst_max_samples": float(config.burst_max_samples),
            "v_safe_V": min(v_range[1], max(v_range[0], config.v_safe_V)),
            "ramp_V": min(config.safe_ramp_V_per_s * self.dt_s, dv),
            "frozen_samples": float(round(config.frozen_time_s / self.dt_s)),
            "frozen_tol_um": config.frozen_tol_um, "frozen_dv_V": config.frozen_dv_V,
            "freeze_on_saturation": 1.0 if config.freeze_on_saturation else 0.0}

    def _layouts(self, cp, cs):
        sizes = [m.initial_state(0.0).size for m in self.controller.models]
        return guard_layouts(sizes, (cp.size, cs.size)), sizes

    def setup(self, y0_um=(0.0, 0.0), v0_V=None):
        """Parameter and initial state arrays of the guarded step.

        Parameters
        ----------
        y0_um : (float, float)
            Where the stage is (um): the inverse models settle there, as
            :meth:`Controller.setup <piezodesign.controllers.base.Controller.setup>` does, and
            the guard's last output is the voltage they settle at.
        v0_V : (float, float), optional
            The voltage the stage is at: the inverse models start relaxed at it, the last
            output is it, and a PD/PI integrator takes up the difference between the model's
            output there and ``y0_um`` (a bumpless start).

        Returns
        -------
        p, s : ndarray
            As :func:`~piezodesign.kernels.layout.guard_layouts` lays them out.
        """
        ctrl = self.controller
        cp, cs = ctrl.setup(y0_um)
        models = ctrl.models
        hyst = [hysteresis_layouts(m.n_operators, m.deadzone_thresholds.size).state for m in models]
        sizes = [m.pack().size for m in models]
        clay = controller_layouts(sizes, [h.size for h in hyst],
                                  (cp.size - controller_layouts(sizes, [h.size for h in hyst], (0, 0)).params.size,
                                   cs.size - sum(h.size for h in hyst)))
        cstate = clay.state.unpack(cs)
        if v0_V is None:
            v0 = [float(hyst[i].unpack(cstate[f"model_{a}"])["last_input_V"]) for i, a in enumerate("xy")]
        else:
            v0 = [number(f"v0_V[{i}]", v) for i, v in enumerate(v0_V)]
            y_model = []
            for i, (m, a) in enumerate(zip(models, "xy")):
                st = m.initial_state(v0[i])
                y_model.append(float(m.evaluate([v0[i]], dt=self.dt_s, state=st)[0]))
                cstate[f"model_{a}"] = st
            if self.kind == GUARD_KIND_PID:
                own = pid_layouts([h.size for h in hyst])
                ostate = own.state.unpack(cstate["own"])
                for i, a in enumerate("xy"):
                    ax = own.axis_state.unpack(ostate[f"axis_{a}"])
                    # u = x_d - C(y_j) + I is the model's output at v0 when x_d = y0
                    ax["integral_um"] = y_model[i] - float(y0_um[i]) + ctrl.coupling_um(i, float(y0_um[1 - i]))
                    ostate[f"axis_{a}"] = own.axis_state.pack(**ax)
                cstate["own"] = own.state.pack(**ostate)
        cs = clay.state.pack(**cstate)
        layout, sizes = self._layouts(cp, cs)
        p = layout.params.pack(**self._guard, state_offset=float(layout.state.slot("controller").start),
                               controller=cp)
        zeros = {f: 0.0 for f in layout.state.names if f not in ("filter_copy", "scratch_x", "scratch_y", "controller")}
        zeros.update(v_x_V=v0[0], v_y_V=v0[1], frozen_value_x_um=float(y0_um[0]),
                     frozen_value_y_um=float(y0_um[1]))
        s = layout.state.pack(**zeros, filter_copy=np.zeros(FILT_S_SIZE), scratch_x=np.zeros(sizes[0]),
                              scratch_y=np.zeros(sizes[1]), controller=cs)
        return p, s

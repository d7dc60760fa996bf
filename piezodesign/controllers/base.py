"""The controller interface, and the two trivial controllers.

A controller is a compiled step kernel plus two float arrays: its parameters ``p``
(never changed by the step) and its state ``s`` (changed in place).  The kernel is
called once per control period::

    step(p, s, t, y_meas, ref, v_out, log)

with ``y_meas`` the measured positions (2,) in um, ``ref`` the reference (2, 3):
position, velocity and acceleration per axis in um, um/s, um/s^2; it writes the
voltages (2,) into ``v_out`` and its internal signals into ``log``.  The simulator, the
runtime module and any exported code run this same kernel.

Every controller ends in the inverse hysteresis feedforward ``v_i = H_i^{-1}(u_i)``
(Eq. 9); the parameter and state arrays therefore begin with the two packed
hysteresis models and their states (:func:`pack_controller`), followed by the
controller's own part.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import PrandtlIshlinskii, hyst_inverse_step

__all__ = ["Controller", "OpenLoop", "InverseFeedforward", "pack_controller",
           "hysteresis_views"]


@njit(cache=True)
def hysteresis_views(p, s):
    """Views of the two packed models and states, and where the controller's own part starts."""
    n0 = int(p[0])
    n1 = int(p[1])
    hp0 = p[2:2 + n0]
    hp1 = p[2 + n0:2 + n0 + n1]
    m0 = int(hp0[0]) + 2
    m1 = int(hp1[0]) + 2
    return hp0, hp1, s[0:m0], s[m0:m0 + m1], 2 + n0 + n1, m0 + m1


def pack_controller(models, own_params, own_state, y0_um):
    """Parameter and state arrays: two packed inverse models, then the controller's own.

    The hysteresis states start as the stage does in :func:`piezodesign.stage.simulate.simulate`
    (:meth:`~piezodesign.hysteresis.model.PrandtlIshlinskii.settled_state` at ``y0_um``), so the
    inverse starts on the same branch as the stage it compensates.
    """
    hp = [m.pack() for m in models]
    states = [m.settled_state(y)[0] for m, y in zip(models, y0_um)]
    p = np.concatenate([[hp[0].size, hp[1].size], hp[0], hp[1], np.asarray(own_params, float)])
    s = np.concatenate([states[0], states[1], np.asarray(own_state, float)])
    return p, s


class Controller:
    """Base class: subclasses set ``kernel`` and ``log_names`` and implement ``_own``.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        The identified hysteresis models used for inverse compensation (V to um).
    dt_s : float
        Control period.
    """

    kernel = None
    log_names = ()
    name = "controller"

    def __init__(self, models, dt_s):
        if len(models) != 2 or not all(isinstance(m, PrandtlIshlinskii) for m in models):
            raise ConfigError("models must be two PrandtlIshlinskii models (x, y)")
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"dt_s must be positive and finite, got {dt_s!r}")
        for m in models:
            m.check_invertible()
        self.models = tuple(models)
        self.dt_s = float(dt_s)

    def _own(self):
        """The controller's own ``(params, state)`` arrays."""
        return np.zeros(1), np.zeros(1)

    def setup(self, y0_um=(0.0, 0.0)):
        """Parameter and initial state arrays for the kernel."""
        own_p, own_s = self._own()
        return pack_controller(self.models, np.concatenate([[self.dt_s], own_p]), own_s, y0_um)


@njit(cache=True)
def _feedforward_step(p, s, t, y_meas, ref, v_out, log):
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po]
    v_out[0] = hyst_inverse_step(hp0, hs0, ref[0, 0], dt)
    v_out[1] = hyst_inverse_step(hp1, hs1, ref[1, 0], dt)
    log[0] = ref[0, 0] - y_meas[0]
    log[1] = ref[1, 0] - y_meas[1]


class InverseFeedforward(Controller):
    """Open loop through the inverse hysteresis model: ``v = H^{-1}(x_d)`` (Fig. 6)."""

    kernel = staticmethod(_feedforward_step)
    log_names = ("err_x_um", "err_y_um")
    name = "inverse feedforward"


class OpenLoop(InverseFeedforward):
    """Open loop with a straight-line model: ``v = (x_d - offset) / gain`` per axis."""

    name = "open loop"

    def __init__(self, gains_um_per_V, offsets_um, dt_s):
        models = tuple(PrandtlIshlinskii([0.0], [g], offset=o)
                       for g, o in zip(gains_um_per_V, offsets_um))
        super().__init__(models, dt_s)

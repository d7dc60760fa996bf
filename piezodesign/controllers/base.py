"""The controller interface, and the two trivial controllers.

A controller is a compiled step kernel plus two float arrays: its parameters ``p``
(never changed by the step) and its state ``s`` (changed in place).  The kernel is
called once per control period::

    step(p, s, t, y_meas, ref, v_out, log)

with ``y_meas`` the measured positions (2,) in um, ``ref`` the reference (2, 3):
position, velocity and acceleration per axis in um, um/s, um/s^2; it writes the
voltages (2,) into ``v_out`` and its internal signals into ``log``.  The simulator, the
runtime module and any exported code run this same kernel.  The kernels live in
:mod:`piezodesign.kernels`.

Every controller ends in the inverse hysteresis feedforward ``v_i = H_i^{-1}(u_i)``
(Eq. 9); the parameter and state arrays therefore begin with the two packed
hysteresis models and their states, then the control period, then the controller's
own part (:func:`pack_controller`, layout in :mod:`piezodesign.kernels.layout`).
"""

from __future__ import annotations

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.kernels.controller import feedforward_step
from piezodesign.kernels.layout import controller_layouts

__all__ = ["Controller", "OpenLoop", "InverseFeedforward", "pack_controller"]


def pack_controller(models, dt_s, own_params, own_state, y0_um, approach_V=None):
    """Parameter and state arrays: two packed inverse models, the control period, then the controller's own part.

    The hysteresis states start as the stage does in :func:`piezodesign.stage.simulate.simulate`
    (:meth:`~piezodesign.hysteresis.model.PrandtlIshlinskii.settled_state` at ``y0_um``), so the
    inverse starts on the same branch as the stage it compensates.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        The hysteresis models of axes x and y.
    dt_s : float
        Control period (s).
    own_params, own_state : array_like
        The controller's own parameters and state.
    y0_um : (float, float)
        Initial positions the inverse models settle at.
    approach_V : (float, float), optional
        The voltages the models fall to before they approach ``y0_um``, as the stage does
        (``simulate(approach_V=...)``); default 0 V.

    Returns
    -------
    p, s : ndarray
        Laid out as :func:`~piezodesign.kernels.layout.controller_layouts` says.
    """
    hp = [m.pack() for m in models]
    v_rest = (0.0, 0.0) if approach_V is None else tuple(float(v) for v in approach_V)
    states = [m.settled_state(y, v_rest=v)[0] for m, y, v in zip(models, y0_um, v_rest)]
    own_params = np.asarray(own_params, float)
    own_state = np.asarray(own_state, float)
    layout = controller_layouts([h.size for h in hp], [x.size for x in states], (own_params.size, own_state.size))
    p = layout.params.pack(model_x_size=hp[0].size, model_y_size=hp[1].size, model_x=hp[0], model_y=hp[1],
                           dt_s=dt_s, own=own_params)
    s = layout.state.pack(model_x=states[0], model_y=states[1], own=own_state)
    return p, s


class Controller:
    """Base class: subclasses set ``kernel`` and ``log_names`` and implement ``_own``.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        The identified hysteresis models used for inverse compensation (V to um).
    dt_s : float
        Control period (s).

    Raises
    ------
    ConfigError
        When ``models`` are not two models or ``dt_s`` is not a positive number.
    NotInvertibleError
        When a model has no inverse.
    """

    kernel = None
    log_names = ()
    name = "controller"

    def __init__(self, models, dt_s):
        if len(models) != 2 or not all(isinstance(m, PrandtlIshlinskii) for m in models):
            raise ConfigError("models must be two PrandtlIshlinskii models (x, y)")
        dt_s = number("dt_s", dt_s, positive=True)
        for m in models:
            m.check_invertible()
        self.models = tuple(models)
        self.dt_s = dt_s

    def _own(self):
        """The controller's own ``(params, state)`` arrays (none here)."""
        return np.zeros(0), np.zeros(0)

    def setup(self, y0_um=(0.0, 0.0), approach_V=None):
        """Parameter and initial state arrays for the kernel.

        Parameters
        ----------
        y0_um : (float, float)
            Initial positions the inverse models settle at (um).
        approach_V : (float, float), optional
            Where the models fall to before they approach ``y0_um`` (:func:`pack_controller`).

        Returns
        -------
        p, s : ndarray
            See :func:`pack_controller`.
        """
        own_p, own_s = self._own()
        return pack_controller(self.models, self.dt_s, own_p, own_s, y0_um, approach_V)


class InverseFeedforward(Controller):
    """Open loop through the inverse hysteresis model: ``v = H^{-1}(x_d)`` (Fig. 6).

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        As for :class:`Controller`: the models whose inverses drive the stage.
    dt_s : float
        Control period (s).
    """

    kernel = staticmethod(feedforward_step)
    log_names = ("err_x_um", "err_y_um")
    name = "inverse feedforward"


class OpenLoop(InverseFeedforward):
    """Open loop with a straight-line model: ``v = (x_d - offset) / gain`` per axis.

    Parameters
    ----------
    gains_um_per_V : (float, float)
        Gain of each axis.
    offsets_um : (float, float)
        Offset of each axis.
    dt_s : float
        Control period (s).
    """

    name = "open loop"

    def __init__(self, gains_um_per_V, offsets_um, dt_s):
        models = tuple(PrandtlIshlinskii([0.0], [g], offset=o)
                       for g, o in zip(gains_um_per_V, offsets_um))
        super().__init__(models, dt_s)

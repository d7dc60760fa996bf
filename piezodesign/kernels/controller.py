"""What every controller kernel shares: views of its two hysteresis models, and the plain feedforward.

A controller's parameter array ``p`` starts with the two packed inverse models and a
controller's state ``s`` with their states (layout in :mod:`piezodesign.kernels.layout`);
:func:`hysteresis_views` cuts them out and says where the controller's part starts.
"""

from __future__ import annotations

from numba import njit

from piezodesign.kernels.hysteresis import hyst_inverse_step
from piezodesign.kernels.layout import (
    CTRL_DT, CTRL_MODEL_X, CTRL_SIZE_X, CTRL_SIZE_Y, CTRL_STATE_X, HYST_N, controller_blocks,
    controller_state_blocks, hyst_state_slots,
)

__all__ = ["hysteresis_views", "feedforward_step"]


@njit(cache=True, inline="always")
def hysteresis_views(p, s):
    """Views of the two packed models and their states, and where the controller's part starts.

    Parameters
    ----------
    p : ndarray
        A controller's parameter array.
    s : ndarray
        Its state array.

    Returns
    -------
    hp_x, hp_y : ndarray
        The packed hysteresis models of axes x and y (views of ``p``).
    hs_x, hs_y : ndarray
        Their states (views of ``s``).
    part : int
        Offset in ``p`` of the controller's part: the control period at
        ``part + CTRL_DT``, its own parameters from ``part + CTRL_OWN``.
    own_state : int
        Offset in ``s`` of the controller's own state.
    """
    size_x = int(p[CTRL_SIZE_X])
    size_y = int(p[CTRL_SIZE_Y])
    model_y, part = controller_blocks(size_x, size_y)
    hp0 = p[CTRL_MODEL_X:model_y]
    hp1 = p[model_y:part]
    m0 = hyst_state_slots(int(hp0[HYST_N]))[2]
    m1 = hyst_state_slots(int(hp1[HYST_N]))[2]
    state_y, own_state = controller_state_blocks(m0, m1)
    return hp0, hp1, s[CTRL_STATE_X:state_y], s[state_y:own_state], part, own_state


@njit(cache=True)
def feedforward_step(p, s, t, y_meas, ref, v_out, log):
    """Open loop through the inverse hysteresis models: ``v_i = H_i^{-1}(x_d,i)``.

    Parameters
    ----------
    p, s, t, y_meas, ref, v_out, log : step-kernel arguments
        The step convention of :mod:`piezodesign.kernels` (no own part in ``p`` or ``s``);
        ``log`` (2,) receives the errors ``x_d - y`` (um).
    """
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po + CTRL_DT]
    v_out[0] = hyst_inverse_step(hp0, hs0, ref[0, 0], dt)
    v_out[1] = hyst_inverse_step(hp1, hs1, ref[1, 0], dt)
    log[0] = ref[0, 0] - y_meas[0]
    log[1] = ref[1, 0] - y_meas[1]

"""The PD/PI/PID step kernel with inverse-hysteresis and coupling feedforward; the law and its
discretisation are described in :mod:`piezodesign.controllers.pid`, the parameter layout
in :mod:`piezodesign.kernels.layout`."""

from __future__ import annotations

from numba import njit

from piezodesign.kernels.controller import hysteresis_views
from piezodesign.kernels.hysteresis import hyst_inverse_step, hyst_step
from piezodesign.kernels.layout import (
    CTRL_DT, CTRL_OWN, PID_A, PID_ANTI_WINDUP, PID_AXES, PID_AXIS_SIZE, PID_B, PID_C1, PID_C2,
    PID_DV_MAX, PID_KIT, PID_KP, PID_S_AXES, PID_S_AXIS_SIZE, PID_S_DERIVATIVE, PID_S_ERROR, PID_S_INTEGRAL,
    PID_S_SCRATCH, PID_S_STARTED, PID_S_VOLTAGE, PID_TRAVEL, PID_V_MAX, PID_V_MIN,
)
from piezodesign.kernels.filters import biquad_step, damping_step
from piezodesign.kernels.layout import (
    PID_COUPLING_FILTER, PID_DAMPING, PID_FILTER, PID_S_COUPLING_FILTER, PID_S_DAMPING, PID_S_FILTER,
)

__all__ = ["pid_step"]


@njit(cache=True)
def _pid_axis(hp, hs, scratch, p, pb, s, sb, first, ref, y, y_other, travel, dt, v_lo, v_hi, aw, dv_max):
    """One axis (gains at ``p[pb:]``, state at ``s[sb:]``): returns ``(v, e, I, u)``, updates the state."""
    kp = p[pb + PID_KP]
    kiT = p[pb + PID_KIT]
    a = p[pb + PID_A]
    b = p[pb + PID_B]
    e_raw = ref - y
    # the resonance filter on the error (the identity when none is designed)
    e = biquad_step(p, pb + PID_FILTER, s, sb + PID_S_FILTER, e_raw, first)
    if first:
        s[sb + PID_S_ERROR] = e
    else:  # the slew-rate limit, as a range around the previous command
        v_lo = max(v_lo, s[sb + PID_S_VOLTAGE] - dv_max)
        v_hi = min(v_hi, s[sb + PID_S_VOLTAGE] + dv_max)
    d = a * s[sb + PID_S_DERIVATIVE] + b * (e - s[sb + PID_S_ERROR])
    i_new = s[sb + PID_S_INTEGRAL] + kiT * e
    # the feedforward: the reference less the identified coupling of the other axis, C_i(x_j),
    # read through a low-pass (the identity when none): the compensation of a delayed
    # measurement must not close a loop through the two axes' resonances; beyond the travel
    # a reading is no position the coupling was identified on: held at the travel
    xo = biquad_step(p, pb + PID_COUPLING_FILTER, s, sb + PID_S_COUPLING_FILTER, y_other, first) / travel
    xo = min(1.0, max(-1.0, xo))
    # the damping loop on the measured position (no static gain; zero when none is designed)
    w = damping_step(p, pb + PID_DAMPING, s, sb + PID_S_DAMPING, y, first)
    u = ref - travel * (p[pb + PID_C1] * xo + p[pb + PID_C2] * xo * xo) + kp * e + i_new + d - w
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
            i_new = s[sb + PID_S_INTEGRAL]  # clamping: no integration further into the limit
        v = vc
    s[sb + PID_S_INTEGRAL] = i_new
    s[sb + PID_S_DERIVATIVE] = d
    s[sb + PID_S_ERROR] = e
    s[sb + PID_S_VOLTAGE] = v
    return v, e_raw, i_new, u


@njit(cache=True)
def pid_step(p, s, t, y_meas, ref, v_out, log):
    """PD/PI/PID feedback plus inverse-hysteresis and coupling feedforward, both axes, one period.

    Parameters
    ----------
    p, s, t, y_meas, ref, v_out, log : step-kernel arguments
        The step convention of :mod:`piezodesign.kernels` (only the reference position is
        used; the other axis' measured position feeds the coupling compensation); the own parts of ``p`` and ``s`` as :func:`piezodesign.kernels.layout.pid_layouts`
        lays them out.  ``log`` (6,) receives the error, the integrator and the compensated
        command (um), per axis.
    """
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po + CTRL_DT]
    own = po + CTRL_OWN
    v_lo = p[own + PID_V_MIN]
    v_hi = p[own + PID_V_MAX]
    aw = p[own + PID_ANTI_WINDUP] != 0.0
    dv_max = p[own + PID_DV_MAX]
    travel = p[own + PID_TRAVEL]
    pb = own + PID_AXES
    first = s[so + PID_S_STARTED] == 0.0
    m0 = hs0.shape[0]
    m1 = hs1.shape[0]
    sc0 = s[so + PID_S_SCRATCH:so + PID_S_SCRATCH + m0]
    sc1 = s[so + PID_S_SCRATCH + m0:so + PID_S_SCRATCH + m0 + m1]
    sb = so + PID_S_AXES
    v0, e0, i0, u0 = _pid_axis(hp0, hs0, sc0, p, pb, s, sb, first,
                               ref[0, 0], y_meas[0], y_meas[1], travel, dt, v_lo, v_hi, aw, dv_max)
    v1, e1, i1, u1 = _pid_axis(hp1, hs1, sc1, p, pb + PID_AXIS_SIZE, s, sb + PID_S_AXIS_SIZE, first,
                               ref[1, 0], y_meas[1], y_meas[0], travel, dt, v_lo, v_hi, aw, dv_max)
    s[so + PID_S_STARTED] = 1.0
    v_out[0] = v0
    v_out[1] = v1
    log[0] = e0
    log[1] = e1
    log[2] = i0
    log[3] = i1
    log[4] = u0
    log[5] = u1

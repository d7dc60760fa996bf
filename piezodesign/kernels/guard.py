"""The guard: a controller step wrapped in the safety logic the runtime, the simulator and the
generated C share.

:func:`guarded_step` follows the step convention of :mod:`piezodesign.kernels`; its parameter
array is the guard's scalars followed by a controller's parameters, its state the guard's slots
and scratch followed by the controller's state (layout:
:func:`piezodesign.kernels.layout.guard_layouts`).  Each sample, in this order:

1. The measurement is checked: non-finite, or outside ``[y_min, y_max]`` on either axis, it is
   invalid; the reference is checked: non-finite, or its position outside ``[ref_min, ref_max]``,
   it is refused.  Either way the controller is not stepped (its weights, integrators,
   velocity estimate and inverse models are untouched) and the output is held; the flag is set
   in the same sample.  More than ``burst_max`` consecutive invalid measurements latch the
   fault.
2. Frozen sensor: an axis whose valid measurement stays within ``frozen_tol`` of one value for
   ``frozen_samples`` samples while that axis' output moved by ``frozen_dv`` (summed ``|dv|``)
   or more latches the fault.
3. Once latched, the controller is no longer stepped and the output ramps to ``v_safe`` by at
   most ``ramp`` per sample, until the state is reset or the fault cleared.
4. Otherwise the controller steps.  After samples it did not step, the differences it takes
   (the sliding-mode velocity estimate, the PD derivative) are rescaled to one sample, so a
   gap does not show as a velocity spike.  Adaptation is held (the sliding-mode kernel reads
   the hold slot) while the user froze it, and in the sample after a saturated one when
   ``freeze_on_saturation`` is set.  For a PD/PI, the user's hold holds the integrators: the
   step runs from ``I - ki T e`` and ``I`` is put back after it, so the output carries the
   held integral ``I`` and the state keeps it (a PD has ``ki = 0``: nothing to hold); on
   saturation a PD/PI relies on its own anti-windup (clamping).  The ``e`` of a PD/PI is the
   error after its resonance filter: the guard takes it from the filter's step on a copy of
   the filter's state, and rescales the previous error after a gap with it.
5. The controller's voltage is clamped to ``[v_min, v_max]`` and to ``dv_max`` around the last
   output.  When that changes it, the inverse models are moved with the voltage really
   applied (as the PD/PI kernel does for its own range), and the sample counts as saturated.
   A non-finite voltage holds the output and latches the fault.

The output is therefore always finite, in ``[v_min, v_max]`` and within ``dv_max`` of the
previous output (``ramp <= dv_max`` is enforced by the packer).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piezodesign.kernels.controller import feedforward_step, hysteresis_views
from piezodesign.kernels.filters import biquad_step
from piezodesign.kernels.hysteresis import hyst_step
from piezodesign.kernels.layout import (
    CTRL_DT, CTRL_OWN, FILT_S_SIZE, GS_BAD_RUN, GS_CTRL_FAULT, GS_FAULTS, GS_FROZEN, GS_FZ_MOVE_X,
    GS_FILTER_COPY, GS_FZ_RUN_X, GS_FZ_Y_X, GS_GAP, GS_LATCHED, GS_MEAS_FAULT, GS_REF_FAULT, GS_SAT_COUNT, GS_SATURATED, GS_SCRATCH, GS_STEPS,
    GS_USER_HOLD, GS_V_X, GS_V_Y, GUARD_BURST_MAX, GUARD_DV_MAX, GUARD_FREEZE_ON_SAT, GUARD_FROZEN_DV,
    GUARD_FROZEN_SAMPLES, GUARD_FROZEN_TOL, GUARD_KIND, GUARD_KIND_PID, GUARD_KIND_SMC, GUARD_LOG,
    GUARD_OUT_LOG, GUARD_OUT_VOLTS, CTRL_SIZE_X, CTRL_SIZE_Y, controller_blocks,
    GUARD_RAMP, GUARD_REF_MAX, GUARD_REF_MIN, GUARD_SIZE, GUARD_STATE_OFFSET, GUARD_V_MAX,
    GUARD_V_MIN, GUARD_V_SAFE, GUARD_Y_MAX, GUARD_Y_MIN, PID_AXES, PID_AXIS_SIZE, PID_FILTER, PID_KIT,
    PID_S_AXES, PID_S_AXIS_SIZE, PID_S_ERROR, PID_S_FILTER, PID_S_INTEGRAL, PID_S_STARTED, PID_S_VOLTAGE,
    SMC_N_CENTRES, SMC_S_AXES, SMC_S_HOLD, SMC_S_LAST_Y, smc_axis_blocks, smc_read_counts,
)
from piezodesign.kernels.pid import pid_step
from piezodesign.kernels.smc import smc_step

__all__ = ["guarded_step", "runtime_step"]


@njit(cache=True, inline="always")
def _smc_axis_state(cp, po, so, i):
    """Offset in the controller state ``cs`` of axis ``i``'s sliding-mode state."""
    L = smc_read_counts(cp, po + CTRL_OWN + SMC_N_CENTRES)
    sb = smc_axis_blocks(L)[3]
    return so + SMC_S_AXES + i * sb


@njit(cache=True, inline="always")
def _controller_step(kind, cp, cs, t, y, ref, v, log):
    """Step the controller kernel ``kind`` names."""
    if kind == GUARD_KIND_SMC:
        smc_step(cp, cs, t, y, ref, v, log)
    elif kind == GUARD_KIND_PID:
        pid_step(cp, cs, t, y, ref, v, log)
    else:
        feedforward_step(cp, cs, t, y, ref, v, log)


@njit(cache=True, inline="always")
def guarded_step(p, s, t, y_meas, ref, v_out, log):
    """One guarded control period: checks, the controller's step, limits (see the module).

    Parameters
    ----------
    p, s, t, y_meas, ref, v_out, log : step-kernel arguments
        The step convention of :mod:`piezodesign.kernels`; ``p`` and ``s`` as
        :func:`~piezodesign.kernels.layout.guard_layouts` lays them out.  ``log`` receives the
        measurement fault, reference fault, latched and saturated flags, then the controller's
        log.
    """
    kind = int(p[GUARD_KIND])
    cp = p[GUARD_SIZE:]
    off = int(p[GUARD_STATE_OFFSET])
    cs = s[off:]
    clog = log[GUARD_LOG:]
    v_lo = p[GUARD_V_MIN]
    v_hi = p[GUARD_V_MAX]
    dv_max = p[GUARD_DV_MAX]
    s[GS_STEPS] += 1.0
    # 1. the measurement and the reference
    meas_ok = True
    for i in range(2):
        y = y_meas[i]
        if not (np.isfinite(y) and y >= p[GUARD_Y_MIN] and y <= p[GUARD_Y_MAX]):
            meas_ok = False
    ref_ok = True
    for i in range(2):
        for j in range(3):
            if not np.isfinite(ref[i, j]):
                ref_ok = False
        if not (ref[i, 0] >= p[GUARD_REF_MIN] and ref[i, 0] <= p[GUARD_REF_MAX]):
            ref_ok = False
    s[GS_MEAS_FAULT] = 0.0 if meas_ok else 1.0
    s[GS_REF_FAULT] = 0.0 if ref_ok else 1.0
    if meas_ok:
        s[GS_BAD_RUN] = 0.0
    else:
        s[GS_BAD_RUN] += 1.0
        s[GS_FAULTS] += 1.0
        if s[GS_BAD_RUN] > p[GUARD_BURST_MAX]:
            s[GS_LATCHED] = 1.0
    # 2. frozen sensor
    n_frozen = p[GUARD_FROZEN_SAMPLES]
    if meas_ok and n_frozen > 0.0:
        for i in range(2):
            if abs(y_meas[i] - s[GS_FZ_Y_X + i]) <= p[GUARD_FROZEN_TOL]:
                s[GS_FZ_RUN_X + i] += 1.0
            else:
                s[GS_FZ_RUN_X + i] = 0.0
                s[GS_FZ_Y_X + i] = y_meas[i]
                s[GS_FZ_MOVE_X + i] = 0.0
            if s[GS_FZ_RUN_X + i] >= n_frozen and s[GS_FZ_MOVE_X + i] >= p[GUARD_FROZEN_DV]:
                s[GS_FROZEN] = 1.0
                s[GS_LATCHED] = 1.0
    saturated = False
    if s[GS_LATCHED] != 0.0:
        # 3. latched: ramp to the safe voltage
        ramp = p[GUARD_RAMP]
        for i in range(2):
            vp = s[GS_V_X + i]
            v = vp + min(ramp, max(-ramp, p[GUARD_V_SAFE] - vp))
            v_out[i] = min(v_hi, max(v_lo, v))
        s[GS_GAP] += 1.0
    elif not (meas_ok and ref_ok):
        v_out[0] = s[GS_V_X]
        v_out[1] = s[GS_V_Y]
        s[GS_GAP] += 1.0
    else:
        # 4. the controller's step
        hp0, hp1, hs0, hs1, po, so = hysteresis_views(cp, cs)
        dt = cp[po + CTRL_DT]
        gap = s[GS_GAP]
        hold = 1.0 if (s[GS_USER_HOLD] != 0.0 or (p[GUARD_FREEZE_ON_SAT] != 0.0 and s[GS_SATURATED] != 0.0)) else 0.0
        if kind == GUARD_KIND_SMC:
            for i in range(2):
                a = _smc_axis_state(cp, po, so, i)
                cs[a + SMC_S_HOLD] = hold
                if gap > 0.0:
                    cs[a + SMC_S_LAST_Y] = y_meas[i] - (y_meas[i] - cs[a + SMC_S_LAST_Y]) / (gap + 1.0)
        pid_e0 = 0.0
        pid_e1 = 0.0
        if kind == GUARD_KIND_PID:
            # the error the step will act on: the resonance filter's next output, from a copy
            # of its state (the step itself then advances the filter)
            first = cs[so + PID_S_STARTED] == 0.0
            fs = s[GS_FILTER_COPY:GS_FILTER_COPY + FILT_S_SIZE]     # no array allocated per step
            for i in range(2):
                sb = so + PID_S_AXES + i * PID_S_AXIS_SIZE
                for j in range(FILT_S_SIZE):
                    fs[j] = cs[sb + PID_S_FILTER + j]
                pb = po + CTRL_OWN + PID_AXES + i * PID_AXIS_SIZE + PID_FILTER
                e = biquad_step(cp, pb, fs, 0, ref[i, 0] - y_meas[i], first)
                if i == 0:
                    pid_e0 = e
                else:
                    pid_e1 = e
                if gap > 0.0:
                    a = sb + PID_S_ERROR
                    cs[a] = e - (e - cs[a]) / (gap + 1.0)
        s[GS_GAP] = 0.0
        m0 = hs0.shape[0]
        m1 = hs1.shape[0]
        for j in range(m0):
            s[GS_SCRATCH + j] = hs0[j]
        for j in range(m1):
            s[GS_SCRATCH + m0 + j] = hs1[j]
        pid_hold = kind == GUARD_KIND_PID and s[GS_USER_HOLD] != 0.0
        i_held0 = 0.0
        i_held1 = 0.0
        if pid_hold:
            # integrators held: the step adds ki T e (e the filtered error) to I, so it starts
            # from I - ki T e
            for i in range(2):
                a = so + PID_S_AXES + i * PID_S_AXIS_SIZE + PID_S_INTEGRAL
                kiT = cp[po + CTRL_OWN + PID_AXES + i * PID_AXIS_SIZE + PID_KIT]
                if i == 0:
                    i_held0 = cs[a]
                    cs[a] -= kiT * pid_e0
                else:
                    i_held1 = cs[a]
                    cs[a] -= kiT * pid_e1
        _controller_step(kind, cp, cs, t, y_meas, ref, v_out, clog)
        if pid_hold:
            cs[so + PID_S_AXES + PID_S_INTEGRAL] = i_held0
            cs[so + PID_S_AXES + PID_S_AXIS_SIZE + PID_S_INTEGRAL] = i_held1
        # 5. the limits
        for i in range(2):
            vc = v_out[i]
            vp = s[GS_V_X + i]
            if not np.isfinite(vc):
                s[GS_CTRL_FAULT] = 1.0
                s[GS_LATCHED] = 1.0
                v_out[i] = vp
                continue
            v = min(v_hi, max(v_lo, vc))
            v = min(vp + dv_max, max(vp - dv_max, v))
            if v != vc:
                saturated = True
                hs = hs0 if i == 0 else hs1
                hp = hp0 if i == 0 else hp1
                base = GS_SCRATCH if i == 0 else GS_SCRATCH + m0
                for j in range(hs.shape[0]):
                    hs[j] = s[base + j]
                hyst_step(hp, hs, v, dt)
                if kind == GUARD_KIND_PID:
                    cs[so + PID_S_AXES + i * PID_S_AXIS_SIZE + PID_S_VOLTAGE] = v
            v_out[i] = v
    if n_frozen > 0.0:
        for i in range(2):
            s[GS_FZ_MOVE_X + i] += abs(v_out[i] - s[GS_V_X + i])
    s[GS_SATURATED] = 1.0 if saturated else 0.0
    if saturated:
        s[GS_SAT_COUNT] += 1.0
    s[GS_V_X] = v_out[0]
    s[GS_V_Y] = v_out[1]
    log[0] = s[GS_MEAS_FAULT]
    log[1] = s[GS_REF_FAULT]
    log[2] = s[GS_LATCHED]
    log[3] = 1.0 if saturated else 0.0


@njit(cache=True)
def runtime_step(p, s, y_meas, ref, out):
    """:func:`guarded_step` as the runtime calls it: five arguments instead of seven.

    The time is ``t = steps * dt`` (the samples stepped so far, the control period from
    ``p``), the voltages and the log share one array.  Fewer arguments make the call from
    Python cheaper (each array costs its unboxing); the step is :func:`guarded_step`'s.

    Parameters
    ----------
    p, s, y_meas, ref : step-kernel arguments
        As :func:`guarded_step` takes them.
    out : ndarray
        Receives the voltages at ``GUARD_OUT_VOLTS`` (2) and the log from ``GUARD_OUT_LOG``.

    Returns
    -------
    bool
        False, and nothing stepped, when ``y_meas`` is not of shape (2,) or ``ref`` of shape (2, 3).
    """
    if y_meas.shape[0] != 2 or ref.shape[0] != 2 or ref.shape[1] != 3:
        return False
    cp = p[GUARD_SIZE:]
    part = controller_blocks(int(cp[CTRL_SIZE_X]), int(cp[CTRL_SIZE_Y]))[1]
    guarded_step(p, s, s[GS_STEPS] * cp[part + CTRL_DT], y_meas, ref,
                 out[GUARD_OUT_VOLTS:GUARD_OUT_VOLTS + 2], out[GUARD_OUT_LOG:])
    return True

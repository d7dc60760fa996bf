"""The simulator's loop over the control periods, and the no-controller step.

The loop is described in :mod:`piezodesign.stage.simulate`, which prepares its arguments.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piezodesign.kernels.hysteresis import hyst_step
from piezodesign.kernels.layout import PLANT_SIZE, PLANT_X, PLANT_Y

__all__ = ["simulation_loop", "voltage_only_step"]


# not cached: numba cannot always pickle the index of a function that takes another
# compiled function as an argument ("underlying object has vanished")
@njit(cache=False)
def simulation_loop(step, cp, cs, ref, v_override, noise, y_override, y_mask, pert, hp0, hp1, hs0, hs1,
                    Ad, Bd, X0, u0, v_start, coup_nl, travel, creep_w, creep_a, delay, v_lo, v_hi, dv_max, dt,
                    out_x, out_y, out_vc, out_va, out_log):
    """Run the closed loop over every period of ``ref``, writing the ``out_*`` arrays.

    Parameters
    ----------
    step : compiled function
        The controller kernel ``step(p, s, t, y_meas, ref, v_out, log)``.
    cp, cs : ndarray
        Its parameters and state (the state is updated).
    ref : ndarray, shape (N, 2, 3)
        Reference position, velocity, acceleration per period and axis.
    v_override : ndarray, shape (N, 2)
        Voltages that replace the controller's (NaN where the controller acts).
    noise, pert : ndarray, shape (N, 2)
        Sensor noise and perturbation (um).
    y_override, y_mask : ndarray, shape (N, 2)
        Sensor faults: where ``y_mask`` is non-zero the controller is given ``y_override``
        (any value, NaN included) in place of the measurement.
    hp0, hp1 : ndarray
        The stage's packed hysteresis models.
    hs0, hs1 : ndarray
        Their states (updated).
    Ad, Bd : ndarray, shape (4, 4), (4, 2)
        Zero-order-hold dynamics on the state ``[x, x_dot, y, y_dot]``.
    X0 : ndarray, shape (4,)
        Initial state.
    u0 : ndarray, shape (2,)
        Initial hysteresis outputs (the creep lags start there).
    v_start : ndarray, shape (2,)
        The amplifier's output before the first period (V), what the delay line holds until
        the first command reaches it; NaN: the first command, as if the loop had been
        running (a start settled on the reference).
    coup_nl : ndarray, shape (2, P)
        Nonlinear coupling coefficients (powers 2 and up of the other axis / travel).
    travel : float
        Travel (um) that normalises the coupling.
    creep_w, creep_a : ndarray, shape (C,)
        Creep weights and per-period filter coefficients.
    delay : int
        Computation delay in periods.
    v_lo, v_hi : float
        Amplifier range (V).
    dv_max : float
        Largest voltage change per period (V).
    dt : float
        Control period (s).
    out_x, out_y, out_vc, out_va : ndarray, shape (N, 2)
        Written: true and measured positions, commanded and applied voltages.
    out_log : ndarray, shape (N, L)
        Written: the controller's log.

    Returns
    -------
    int
        The number of completed periods (less than N when the run went unhealthy).
    """
    N = ref.shape[0]
    X = X0.copy()
    nc = creep_w.shape[0]
    creep = np.zeros((2, nc))
    for i in range(2):
        for c in range(nc):
            creep[i, c] = u0[i]  # the creep lags start settled at the initial hysteresis output
    v_amp = np.zeros(2)
    queue = np.zeros((delay + 1, 2))
    y_meas = np.empty(2)
    v_cmd = np.empty(2)
    u = np.empty(2)
    log = np.zeros(out_log.shape[1])
    first = True
    for k in range(N):
        t = k * dt
        y_meas[0] = X[PLANT_X] + noise[k, 0]
        y_meas[1] = X[PLANT_Y] + noise[k, 1]
        for i in range(2):
            if y_mask[k, i] != 0.0:
                y_meas[i] = y_override[k, i]
        step(cp, cs, t, y_meas, ref[k], v_cmd, log)
        for i in range(2):
            if not np.isnan(v_override[k, i]):
                v_cmd[i] = v_override[k, i]
        if not (np.isfinite(v_cmd[0]) and np.isfinite(v_cmd[1])):
            return k
        if first:
            for i in range(2):
                v0 = v_cmd[i] if np.isnan(v_start[i]) else v_start[i]
                v_amp[i] = min(v_hi, max(v_lo, v0))
                for j in range(delay + 1):
                    queue[j, i] = v_amp[i]
            first = False
        # computation delay: the command computed now is applied `delay` periods later
        for j in range(delay):
            queue[j, 0] = queue[j + 1, 0]
            queue[j, 1] = queue[j + 1, 1]
        queue[delay, 0] = v_cmd[0]
        queue[delay, 1] = v_cmd[1]
        for i in range(2):
            dv = min(dv_max, max(-dv_max, queue[0, i] - v_amp[i]))
            v_amp[i] = min(v_hi, max(v_lo, v_amp[i] + dv))
        uh0 = hyst_step(hp0, hs0, v_amp[0], dt)
        uh1 = hyst_step(hp1, hs1, v_amp[1], dt)
        for i in range(2):
            uh = uh0 if i == 0 else uh1
            acc = (1.0 - nc * creep_w[0]) * uh if nc > 0 else uh
            for c in range(nc):
                creep[i, c] += creep_a[c] * (uh - creep[i, c])
                acc += creep_w[c] * creep[i, c]
            # nonlinear part of the coupling (the linear part is in Ad)
            xo = X[PLANT_Y if i == 0 else PLANT_X] / travel
            cnl = 0.0
            pw = xo
            for p in range(coup_nl.shape[1]):
                pw *= xo
                cnl += coup_nl[i, p] * pw
            u[i] = acc + pert[k, i] + travel * cnl
        out_x[k, 0] = X[PLANT_X]
        out_x[k, 1] = X[PLANT_Y]
        out_y[k, 0] = y_meas[0]
        out_y[k, 1] = y_meas[1]
        out_vc[k, 0] = v_cmd[0]
        out_vc[k, 1] = v_cmd[1]
        out_va[k, 0] = v_amp[0]
        out_va[k, 1] = v_amp[1]
        for j in range(log.shape[0]):
            out_log[k, j] = log[j]
        Xn = Ad @ X + Bd @ u
        for j in range(PLANT_SIZE):
            if not np.isfinite(Xn[j]):
                return k + 1
        X = Xn
    return N


@njit(cache=True)
def voltage_only_step(p, s, t, y_meas, ref, v_out, log):
    """The step of a run without a controller: 0 V (the reference's voltage override replaces it).

    Parameters
    ----------
    p, s, t, y_meas, ref, v_out, log : step-kernel arguments
        The step convention of :mod:`piezodesign.kernels`; only ``v_out`` is written.
    """
    v_out[0] = 0.0
    v_out[1] = 0.0

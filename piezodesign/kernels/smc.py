"""The sliding-mode step kernel (Eqs. 11, 16, 20-22, 26, 28, 30-31); the law is described in
:mod:`piezodesign.controllers.smc`, the parameter layout in :mod:`piezodesign.kernels.layout`."""

from __future__ import annotations

import numpy as np
from numba import njit

from piezodesign.kernels.controller import hysteresis_views
from piezodesign.kernels.hysteresis import hyst_inverse_step
from piezodesign.kernels.layout import (
    CTRL_DT, CTRL_OWN, SMC_A_C, SMC_A_K, SMC_A_M, SMC_AXES, SMC_BOUNDARY_LAYER, SMC_C1, SMC_C2,
    SMC_CENTRES, SMC_ETA1, SMC_ETA2, SMC_FREEZE, SMC_GAMMA_BIAS, SMC_K, SMC_LAMBDA, SMC_N_CENTRES,
    SMC_REFERENCE_INPUTS, SMC_S_AXES, SMC_S_HOLD, SMC_S_LAST_Y, SMC_S_STARTED, SMC_S_VELOCITY, SMC_S_WEIGHTS,
    SMC_SIGMA_MOD, SMC_TRAVEL, SMC_USE_MODEL, SMC_USE_RBF, SMC_V_MAX, SMC_V_MIN,
    SMC_VELOCITY_FILTER, SMC_W_MAX, SMC_W_RADIUS, SMC_WIDTHS, smc_axis_blocks,
)
from piezodesign.kernels.filters import biquad_step
from piezodesign.kernels.layout import smc_coupling_filter_blocks, smc_filter_blocks
from piezodesign.kernels.rbf import rbf_activations

__all__ = ["smc_step"]


@njit(cache=True)
def _smc_axis(p, s, dt, L, y, y_other, xd, xd_dot, xd_ddot, hp, hs, log, i):
    """One axis of the sliding-mode step on its parameter block ``p`` and state ``s``; returns the voltage."""
    lam = p[SMC_LAMBDA]
    first = s[SMC_S_STARTED] == 0.0
    # velocity estimate
    if s[SMC_S_STARTED] == 0.0:
        s[SMC_S_LAST_Y] = y
        s[SMC_S_STARTED] = 1.0
    raw = (y - s[SMC_S_LAST_Y]) / dt
    tau = p[SMC_VELOCITY_FILTER]
    if tau > 0.0:
        s[SMC_S_VELOCITY] += dt / (tau + dt) * (raw - s[SMC_S_VELOCITY])
    else:
        s[SMC_S_VELOCITY] = raw
    s[SMC_S_LAST_Y] = y
    xdot = s[SMC_S_VELOCITY]
    e = y - xd
    de = xdot - xd_dot
    S = de + lam * e
    # the resonance filter: the reaching terms and the adaptation act on S filtered
    fp, fs = smc_filter_blocks(L)
    Sf = biquad_step(p, fp, s, fs, S, first)
    zin = np.empty(4)
    if p[SMC_REFERENCE_INPUTS] != 0.0:  # networks fed by the reference: no feedback through their slopes
        zin[0] = xd_ddot
        zin[1] = xd_dot
        zin[2] = xd
    else:
        zin[0] = xd_ddot - lam * de
        zin[1] = xdot
        zin[2] = y
    # the coupling sub-network reads the other axis' position through a low-pass (the identity when
    # none): fed the raw measurement, it put an open-loop axis' ringing into this axis' command
    cfp, cfs = smc_coupling_filter_blocks(L)
    zin[3] = biquad_step(p, cfp, s, cfs, y_other, first)
    nb = L + 1
    sig = np.empty((4, nb))
    ghat = 0.0
    use_rbf = p[SMC_USE_RBF] != 0.0
    if use_rbf:
        for k in range(4):
            rbf_activations(zin[k], p[SMC_CENTRES + k * L:SMC_CENTRES + (k + 1) * L], p[SMC_WIDTHS + k], sig[k])
            W = s[SMC_S_WEIGHTS + k * nb:SMC_S_WEIGHTS + (k + 1) * nb]
            for j in range(nb):
                ghat += W[j] * sig[k, j]
    if p[SMC_USE_MODEL] != 0.0:
        travel = p[SMC_TRAVEL]
        xo = y_other / travel
        ghat += (p[SMC_A_M] * (xd_ddot - lam * de) + p[SMC_A_C] * xdot + p[SMC_A_K] * y
                 - travel * (p[SMC_C1] * xo + p[SMC_C2] * xo * xo))
    phi = p[SMC_BOUNDARY_LAYER]
    if phi > 0.0:
        sw = min(1.0, max(-1.0, Sf / phi))
    else:
        sw = 1.0 if Sf > 0.0 else (-1.0 if Sf < 0.0 else 0.0)
    u = ghat - p[SMC_ETA1] * Sf - p[SMC_ETA2] * sw
    v = hyst_inverse_step(hp, hs, u, dt)
    # adaptation (28) with the optional bounds: leakage of the Gaussians' weights toward W*
    # (not of the biases: a leak on them would leave a static error), the projection onto the
    # ball |W - W*| <= w_radius, then the box |W_j| <= w_max
    ws, mass, _, _ = smc_axis_blocks(L)
    w_max = p[SMC_W_MAX]
    if use_rbf:
        frozen = s[SMC_S_HOLD] != 0.0 or (p[SMC_FREEZE] != 0.0 and (v < p[SMC_V_MIN] or v > p[SMC_V_MAX]))
        if not frozen:
            d2 = 0.0
            for k in range(4):
                W = s[SMC_S_WEIGHTS + k * nb:SMC_S_WEIGHTS + (k + 1) * nb]
                for j in range(nb):
                    g = p[SMC_GAMMA_BIAS] if j == 0 else p[SMC_K + k]
                    leak = p[SMC_SIGMA_MOD] if j > 0 else 0.0
                    W[j] -= dt * g * (sig[k, j] * Sf + leak * (W[j] - p[ws + k * nb + j]))
                    wt = W[j] - p[ws + k * nb + j]
                    d2 += wt * wt
            r = p[SMC_W_RADIUS]
            scale = r / np.sqrt(d2) if d2 > r * r else 1.0
            for k in range(4):
                W = s[SMC_S_WEIGHTS + k * nb:SMC_S_WEIGHTS + (k + 1) * nb]
                for j in range(nb):
                    if scale < 1.0:
                        W[j] = p[ws + k * nb + j] + scale * (W[j] - p[ws + k * nb + j])
                    if W[j] > w_max:
                        W[j] = w_max
                    elif W[j] < -w_max:
                        W[j] = -w_max
    # Lyapunov function (26) per unit stiffness: (1/2)(m/k) S^2 + (1/2) Wt' Gamma^-1 Wt
    V = 0.5 * p[mass] * S * S
    wnorm = 0.0
    wdist = 0.0
    if use_rbf:
        for k in range(4):
            W = s[SMC_S_WEIGHTS + k * nb:SMC_S_WEIGHTS + (k + 1) * nb]
            for j in range(nb):
                g = p[SMC_GAMMA_BIAS] if j == 0 else p[SMC_K + k]
                wt = W[j] - p[ws + k * nb + j]
                wnorm += W[j] * W[j]
                wdist += wt * wt
                if g > 0.0:
                    V += 0.5 * wt * wt / g
    log[i] = S
    log[2 + i] = np.sqrt(wnorm)
    log[4 + i] = ghat
    log[6 + i] = u
    log[8 + i] = V
    log[10 + i] = np.sqrt(wdist)
    return v


@njit(cache=True)
def smc_step(p, s, t, y_meas, ref, v_out, log):
    """The sliding-mode step for both axes, one control period.

    Parameters
    ----------
    p, s, t, y_meas, ref, v_out, log : step-kernel arguments
        The step convention of :mod:`piezodesign.kernels`; the own parts of ``p`` and ``s``
        as :func:`piezodesign.kernels.layout.smc_layouts` lays them out.  ``log`` (12,)
        receives ``S``, the weight norm, ``G_hat``, ``u``, the Lyapunov function and the
        weights' distance from ``W*``, x then y.
    """
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po + CTRL_DT]
    own = po + CTRL_OWN
    L = int(p[own + SMC_N_CENTRES])
    _, _, pb, sb = smc_axis_blocks(L)
    a0 = own + SMC_AXES
    s0 = so + SMC_S_AXES
    v_out[0] = _smc_axis(p[a0:a0 + pb], s[s0:s0 + sb], dt, L, y_meas[0], y_meas[1],
                         ref[0, 0], ref[0, 1], ref[0, 2], hp0, hs0, log, 0)
    v_out[1] = _smc_axis(p[a0 + pb:a0 + 2 * pb], s[s0 + sb:s0 + 2 * sb], dt, L, y_meas[1], y_meas[0],
                         ref[1, 0], ref[1, 1], ref[1, 2], hp1, hs1, log, 1)

"""The sliding-mode step kernel (Eqs. 11, 16, 20-22, 26, 28, 30-31); the law is described in
:mod:`piezodesign.controllers.smc`, the parameter layout in :mod:`piezodesign.kernels.layout`.

The weight law costs O(active Gaussians) per step, not O(all weights)
-------------------------------------------------------------------
Per sub-network ``k`` the law (28) with its bounds is, on the Gaussians' weights,
``W_j <- W*_j + beta_k (W_j - W*_j) - dt K_k sigma_j S_f`` (``beta_k = 1 - dt K_k sigma_mod``,
the leakage toward ``W*``), then the projection ``W <- W* + s (W - W*)`` onto the ball
``|W - W*| <= r`` (``s = r / |W - W*|`` when outside, one ``s`` for all four sub-networks
and the biases), then the box ``|W_j| <= w_max``.  Only the Gaussians the activations reach
(``sigma_j > 0``, a window of ~36 of 120) get the ``S_f`` term; the leakage and the
projection scale every deviation ``W_j - W*_j`` by a factor common to the sub-network.  So
the state holds each Gaussian weight as ``V_j`` with

    W_j = a_k V_j + (1 - a_k) W*_j,   i.e.   W_j - W*_j = a_k (V_j - W*_j),

and the leakage and projection multiply ``a_k`` only (O(1)); an active Gaussian's term
becomes ``V_j <- V_j - dt K_k sigma_j S_f / a_k``.  Running sums per sub-network of
``(V_j - W*_j)^2`` and ``W*_j (V_j - W*_j)`` (updated on the entries that change) and the
constant ``sum W*_j^2`` give ``|W - W*|^2``, ``|W|^2`` and the Lyapunov function (26) in
O(1).  Every :data:`RESUM_PERIOD_STEPS` adapting steps, or on the step after a scale fell
below :data:`SCALE_MIN`, the scales are folded back into ``V`` (``a_k = 1``) and the sums
recomputed exactly, so round-off in the running sums cannot drift.  The biases (not leaked)
are held as they are.

The box needs checking only on the entries that changed: before the step every weight is in
the box; leakage and projection map ``W_j`` to convex combinations of ``W_j`` and ``W*_j``
(``0 < beta_k <= 1``, ``0 < s <= 1``), and ``W*`` lies in the box (both checked where the
parameters are packed, :meth:`SMCGains.pack <piezodesign.controllers.smc.SMCGains.pack>`),
so an entry without the ``S_f`` term stays in the box.  Only the active Gaussians and the
biases can leave it, and only they are clamped -- the same law as clamping all.  By the same
argument an active Gaussian inside the box after its update is inside after the projection:
the box is looked at, after the projection, only in a sub-network where an update left it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piezodesign.kernels.controller import hysteresis_views
from piezodesign.kernels.hysteresis import hyst_inverse_step
from piezodesign.kernels.layout import (
    CTRL_DT, CTRL_OWN, SMC_A_C, SMC_A_K, SMC_A_M, SMC_AXES, SMC_BOUNDARY_LAYER, SMC_C1, SMC_C2,
    SMC_CENTRES, SMC_ETA1, SMC_ETA2, SMC_FREEZE, SMC_GAMMA_BIAS, SMC_K, SMC_LAMBDA, SMC_N_CENTRES,
    SMC_REFERENCE_INPUTS, SMC_S_AXES, SMC_S_HOLD, SMC_S_LAST_Y, SMC_S_STARTED, SMC_S_VELOCITY,
    SMC_RATIOS, SMC_S_DEV_SQ, SMC_S_REF_DEV, SMC_S_REF_SQ, SMC_S_RESUM, SMC_S_SCALED_WEIGHTS, SMC_S_SCALES,
    SMC_SIGMA_MOD, SMC_SPACINGS, SMC_TRAVEL, SMC_USE_MODEL, SMC_USE_RBF, SMC_V_MAX, SMC_V_MIN,
    SMC_VELOCITY_FILTER, SMC_W_BIAS, SMC_W_GAUSSIANS, SMC_W_MAX, SMC_W_RADIUS, SMC_WIDTHS, smc_axis_blocks,
    smc_counts, smc_read_counts, smc_work_blocks,
)
from piezodesign.kernels.filters import biquad_step
from piezodesign.kernels.layout import smc_coupling_filter_blocks, smc_filter_blocks, smc_velocity_input_filter_blocks
from piezodesign.kernels.rbf import rbf_window

__all__ = ["smc_step", "smc_axis_weights", "smc_set_axis_weights", "RESUM_PERIOD_STEPS", "SCALE_MIN"]


#: Adapting steps between two exact re-sums of the scaled weights (:mod:`piezodesign.kernels.smc`).
RESUM_PERIOD_STEPS = 1024
#: A sub-network scale below this is folded back into the weights on the next step.
SCALE_MIN = 1e-3


@njit(cache=True, inline="always")
def _unsigned(x):
    """``x`` (an offset or a count >= 0, int or float) as an unsigned index.

    The loops over the active Gaussians index with these: numba leaves out its negative-index
    wraparound for an unsigned index (three integer instructions per access, in loops that
    are otherwise a few floating-point operations long).  Nothing of the arithmetic changes.
    """
    return np.uint64(x)


@njit(cache=True)
def _resum(p, s, L):
    """Fold the scales of one axis' weights back (``a_k = 1``) and recompute its running sums exactly."""
    ws = smc_axis_blocks(L)[0]
    wk = 0                  # sub-network k's bias among the weights
    for k in range(4):
        a = s[SMC_S_SCALES + k]
        b = 1.0 - a
        nk = L[k]
        V = s[SMC_S_SCALED_WEIGHTS + wk + SMC_W_GAUSSIANS:SMC_S_SCALED_WEIGHTS + wk + SMC_W_GAUSSIANS + nk]
        Ws = p[ws + wk + SMC_W_GAUSSIANS:ws + wk + SMC_W_GAUSSIANS + nk]
        wk += nk + 1
        e2 = 0.0
        we = 0.0
        w2 = 0.0
        for j in range(nk):
            if a != 1.0:
                V[j] = a * V[j] + b * Ws[j]
            e = V[j] - Ws[j]
            e2 += e * e
            we += Ws[j] * e
            w2 += Ws[j] * Ws[j]
        s[SMC_S_SCALES + k] = 1.0
        s[SMC_S_DEV_SQ + k] = e2
        s[SMC_S_REF_DEV + k] = we
        s[SMC_S_REF_SQ + k] = w2
    s[SMC_S_RESUM] = RESUM_PERIOD_STEPS


@njit(cache=True, inline="always")
def _smc_axis(p, s, dt, L, y, y_other, xd, xd_dot, xd_ddot, hp, hs, log, i, scratch, window):
    """One axis of the sliding-mode step on its parameter block ``p`` and state ``s``; returns the voltage.

    ``scratch`` and ``window`` are the step's work area shared by the two axes (a region of the
    state, :func:`~piezodesign.kernels.layout.smc_work_blocks`): the active Gaussians'
    activations (sub-network ``k``'s at ``smc_net_offsets(L, k)[0] + j``) and the network inputs, then the active
    ranges ``[lo_k, hi_k)`` (held as floats).
    """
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
    _, inputs, _, _ = smc_work_blocks(L)
    zin = scratch[inputs:inputs + 4]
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
    # the velocity sub-network reads its input through a low-pass (the identity when none): what it
    # learns at a standstill stays where a short fast move takes its input (docs/method.md 5)
    vfp, vfs = smc_velocity_input_filter_blocks(L)
    zin[1] = biquad_step(p, vfp, s, vfs, zin[1], first)
    ws, mass, _, _ = smc_axis_blocks(L)
    lo = window[:4]
    hi = window[4:]
    ghat = 0.0
    use_rbf = p[SMC_USE_RBF] != 0.0
    if use_rbf:
        if s[SMC_S_RESUM] <= 0.0:
            _resum(p, s, L)
        gk = 0                  # sub-network k's first centre / activation
        for k in range(4):
            wk = gk + k         # its bias among the weights
            lo[k], hi[k] = rbf_window(zin[k], p, SMC_CENTRES + gk, L[k], p[SMC_WIDTHS + k], p[SMC_SPACINGS + k],
                                      p[SMC_RATIOS + k], scratch, gk)
            a = s[SMC_S_SCALES + k]
            b = 1.0 - a
            vb = SMC_S_SCALED_WEIGHTS + wk + SMC_W_GAUSSIANS    # V_j at s[vb + j], W*_j at p[wb + j]
            wb = ws + wk + SMC_W_GAUSSIANS
            ghat += s[SMC_S_SCALED_WEIGHTS + wk + SMC_W_BIAS]       # the bias, activation 1
            uv, uw, ug = _unsigned(vb), _unsigned(wb), _unsigned(gk)
            for j in range(_unsigned(lo[k]), _unsigned(hi[k])):
                ghat += (a * s[uv + j] + b * p[uw + j]) * scratch[ug + j]
            gk += L[k]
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
    # ball |W - W*| <= w_radius, then the box |W_j| <= w_max -- on the scaled form (module docstring)
    w_max = p[SMC_W_MAX]
    gb = p[SMC_GAMMA_BIAS]
    if use_rbf:
        frozen = s[SMC_S_HOLD] != 0.0 or (p[SMC_FREEZE] != 0.0 and (v < p[SMC_V_MIN] or v > p[SMC_V_MAX]))
        if not frozen:
            d2 = 0.0
            outside = 0      # bit k: a Gaussian of sub-network k left the box with its S_f term
            gk = 0
            for k in range(4):
                wk = gk + k
                K = p[SMC_K + k]
                a = s[SMC_S_SCALES + k] * (1.0 - dt * K * p[SMC_SIGMA_MOD])
                b = 1.0 - a
                s[SMC_S_SCALES + k] = a
                vb = SMC_S_SCALED_WEIGHTS + wk + SMC_W_GAUSSIANS
                wb = ws + wk + SMC_W_GAUSSIANS
                step = dt * K * Sf / a
                e2 = s[SMC_S_DEV_SQ + k]
                we = s[SMC_S_REF_DEV + k]
                uv, uw, ug = _unsigned(vb), _unsigned(wb), _unsigned(gk)
                for j in range(_unsigned(lo[k]), _unsigned(hi[k])):
                    wsj = p[uw + j]
                    e_old = s[uv + j] - wsj
                    s[uv + j] -= step * scratch[ug + j]
                    e_new = s[uv + j] - wsj
                    e2 += e_new * e_new - e_old * e_old
                    we += wsj * (e_new - e_old)
                    w = a * s[vb + j] + b * wsj
                    if w > w_max or w < -w_max:
                        outside |= 1 << k
                s[SMC_S_DEV_SQ + k] = e2
                s[SMC_S_REF_DEV + k] = we
                b0 = SMC_S_SCALED_WEIGHTS + wk + SMC_W_BIAS
                s[b0] -= dt * gb * Sf
                wt = s[b0] - p[ws + wk + SMC_W_BIAS]
                d2 += a * a * e2 + wt * wt
                gk += L[k]
            r = p[SMC_W_RADIUS]
            if d2 > r * r:
                scale = r / np.sqrt(d2)
                wk = 0
                for k in range(4):
                    s[SMC_S_SCALES + k] *= scale
                    b0 = SMC_S_SCALED_WEIGHTS + wk + SMC_W_BIAS
                    s[b0] = p[ws + wk + SMC_W_BIAS] + scale * (s[b0] - p[ws + wk + SMC_W_BIAS])
                    wk += L[k] + 1
            wk = 0
            for k in range(4):
                b0 = SMC_S_SCALED_WEIGHTS + wk + SMC_W_BIAS
                if s[b0] > w_max:
                    s[b0] = w_max
                elif s[b0] < -w_max:
                    s[b0] = -w_max
                a = s[SMC_S_SCALES + k]
                b = 1.0 - a
                vb = b0 + SMC_W_GAUSSIANS
                wb = ws + wk + SMC_W_GAUSSIANS
                wk += L[k] + 1
                # inside the box after the update, inside after the projection (a convex
                # combination with W*): only a sub-network with an entry outside is looked at
                uv, uw = _unsigned(vb), _unsigned(wb)
                for j in range(_unsigned(lo[k]), _unsigned(hi[k] if outside & (1 << k) else lo[k])):
                    wsj = p[uw + j]
                    w = a * s[uv + j] + b * wsj
                    if w > w_max or w < -w_max:
                        e_old = s[uv + j] - wsj
                        s[uv + j] = ((w_max if w > 0.0 else -w_max) - b * wsj) / a
                        e_new = s[uv + j] - wsj
                        s[SMC_S_DEV_SQ + k] += e_new * e_new - e_old * e_old
                        s[SMC_S_REF_DEV + k] += wsj * (e_new - e_old)
                if a < SCALE_MIN:
                    s[SMC_S_RESUM] = 0.0
            s[SMC_S_RESUM] -= 1.0
    # Lyapunov function (26) per unit stiffness: (1/2)(m/k) S^2 + (1/2) Wt' Gamma^-1 Wt
    V_lyap = 0.5 * p[mass] * S * S
    wnorm = 0.0
    wdist = 0.0
    if use_rbf:
        wk = 0
        for k in range(4):
            a = s[SMC_S_SCALES + k]
            K = p[SMC_K + k]
            e2 = a * a * s[SMC_S_DEV_SQ + k]
            bias = s[SMC_S_SCALED_WEIGHTS + wk + SMC_W_BIAS]
            wt = bias - p[ws + wk + SMC_W_BIAS]
            wk += L[k] + 1
            wnorm += bias * bias + s[SMC_S_REF_SQ + k] + 2.0 * a * s[SMC_S_REF_DEV + k] + e2
            wdist += wt * wt + e2
            if gb > 0.0:
                V_lyap += 0.5 * wt * wt / gb
            if K > 0.0:
                V_lyap += 0.5 * e2 / K
    log[i] = S
    log[2 + i] = np.sqrt(0.0 if wnorm < 0.0 else wnorm)   # a rounding below 0 is 0; NaN stays
    log[4 + i] = ghat
    log[6 + i] = u
    log[8 + i] = V_lyap
    log[10 + i] = np.sqrt(0.0 if wdist < 0.0 else wdist)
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
    L = smc_read_counts(p, own + SMC_N_CENTRES)
    _, _, pb, sb = smc_axis_blocks(L)
    a0 = own + SMC_AXES
    s0 = so + SMC_S_AXES
    w0, _, windows, w_size = smc_work_blocks(L)
    scratch = s[so + w0:so + w0 + w_size]       # the work area: no array allocated per step
    window = scratch[windows:windows + 8]
    v_out[0] = _smc_axis(p[a0:a0 + pb], s[s0:s0 + sb], dt, L, y_meas[0], y_meas[1],
                         ref[0, 0], ref[0, 1], ref[0, 2], hp0, hs0, log, 0, scratch, window)
    v_out[1] = _smc_axis(p[a0 + pb:a0 + 2 * pb], s[s0 + sb:s0 + 2 * sb], dt, L, y_meas[1], y_meas[0],
                         ref[1, 0], ref[1, 1], ref[1, 2], hp1, hs1, log, 1, scratch, window)


def smc_axis_weights(p_axis, s_axis, L):
    """The network weights of one axis, from its parameter block and its state (the scaled form).

    ``W_0`` as held, ``W_j = a_k V_j + (1 - a_k) W*_j`` for the Gaussians (module docstring),
    clipped to the box ``|W_j| <= w_max`` the law keeps them in (the scaled form can leave it
    by a rounding).  The one reader of the weights in a state: the controller, the runtime
    (status, warm start) and the tests go through it.

    Parameters
    ----------
    p_axis : ndarray
        The axis' parameter block (``axis`` of :func:`~piezodesign.kernels.layout.smc_layouts`).
    s_axis : ndarray
        The axis' state (``axis_state`` of the same layouts).
    L : int or sequence of 4 int
        Gaussians per sub-network (one count for all four, or one per sub-network m, c, k, co).

    Returns
    -------
    tuple of 4 ndarray
        New arrays, one per sub-network m, c, k, co, of shape ``(L_k + 1,)``, bias first (the
        sub-networks' counts can differ, so the weights are not one 2-D array).
    """
    L = smc_counts(L)
    ws = smc_axis_blocks(L)[0]
    w_max = p_axis[SMC_W_MAX]
    out = []
    wk = 0
    for k in range(4):
        nb = L[k] + 1
        Ws = np.asarray(p_axis[ws + wk:ws + wk + nb], float)
        held = np.asarray(s_axis[SMC_S_SCALED_WEIGHTS + wk:SMC_S_SCALED_WEIGHTS + wk + nb], float)
        a = float(s_axis[SMC_S_SCALES + k])
        W = held.copy()
        g = slice(SMC_W_GAUSSIANS, SMC_W_GAUSSIANS + L[k])
        W[g] = a * held[g] + (1.0 - a) * Ws[g]
        out.append(np.clip(W, -w_max, w_max))
        wk += nb
    return tuple(out)


def smc_set_axis_weights(s_axis, L, W):
    """Write network weights into one axis' state, in the scaled form (scales 1, re-sum on the next step).

    Parameters
    ----------
    s_axis : ndarray
        The axis' state (``axis_state`` of :func:`~piezodesign.kernels.layout.smc_layouts`),
        written in place.
    L : int or sequence of 4 int
        Gaussians per sub-network (one count for all four, or one per sub-network m, c, k, co).
    W : sequence of 4 array_like
        The weights per sub-network m, c, k, co, each of length ``L_k + 1``, bias first (as
        :func:`smc_axis_weights` returns them).

    Raises
    ------
    ValueError
        When ``W`` does not hold four sub-networks of the counts' lengths.
    """
    L = smc_counts(L)
    if len(W) != 4:
        raise ValueError(f"weights: expected 4 sub-networks (m, c, k, co), got {len(W)}")
    rows = [np.asarray(w, float).reshape(-1) for w in W]
    for k, (w, n) in enumerate(zip(rows, L)):
        if w.size != n + 1:
            raise ValueError(f"weights of sub-network {'m c k co'.split()[k]}: expected {n + 1} "
                             f"(bias and {n} Gaussians), got {w.size}")
    n = sum(L) + 4
    s_axis[SMC_S_SCALED_WEIGHTS:SMC_S_SCALED_WEIGHTS + n] = np.concatenate(rows)
    s_axis[SMC_S_SCALES:SMC_S_SCALES + 4] = 1.0
    s_axis[SMC_S_RESUM] = 0.0

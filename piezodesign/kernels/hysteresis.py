"""Prandtl–Ishlinskii kernels: play operators, and the forward and inverse model per sample.

The model equations are described in :mod:`piezodesign.hysteresis.model`; the kernels take
the model packed into one float array ``hp`` (:meth:`PrandtlIshlinskii.pack
<piezodesign.hysteresis.model.PrandtlIshlinskii.pack>`, layout in
:mod:`piezodesign.kernels.layout`) and its state ``hs`` (play outputs, last input, filtered
input rate), which they update in place.  :func:`hyst_step` and :func:`hyst_inverse_step`
are the single implementation used by the simulator, the controllers and the model class.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from piezodesign.kernels.layout import (
    HS_PLAY, HYST_M, HYST_N, HYST_OFFSET, HYST_RATE_GAIN, HYST_RATE_MAX, HYST_RATE_TAU,
    HYST_THRESHOLDS, hyst_blocks, hyst_state_slots,
)

__all__ = ["play_clamp", "play_operator", "play_bank", "state_size", "hyst_step", "hyst_inverse_step",
           "hyst_evaluate", "hyst_invert"]


@njit(cache=True)
def play_clamp(p, v, r):
    """One sample of a play operator: its output ``p`` moved into ``[v - r, v + r]``.

    Parameters
    ----------
    p : float
        The operator's output before the sample.
    v : float
        The input sample.
    r : float
        Threshold, ``r >= 0``.

    Returns
    -------
    float
        ``v - r`` if ``p`` is below it, ``v + r`` if ``p`` is above it, else ``p``.
    """
    lo = v - r
    hi = v + r
    if p < lo:
        return lo
    if p > hi:
        return hi
    return p


@njit(cache=True)
def play_operator(v, r, y0):
    """One play (backlash) operator, Eq. (6), over a signal.

    Parameters
    ----------
    v : ndarray, shape (N,)
        Input signal.
    r : float
        Threshold, ``r >= 0``.
    y0 : float
        Initial state; the first output is ``max(v[0] - r, min(v[0] + r, y0))``.

    Returns
    -------
    ndarray, shape (N,)
        The operator's output.
    """
    y = np.empty(v.shape[0])
    p = y0
    for k in range(v.shape[0]):
        p = play_clamp(p, v[k], r)
        y[k] = p
    return y


@njit(cache=True)
def play_bank(v, r, p0):
    """Outputs of a bank of play operators over a signal.

    Time is the outer loop and operators the inner one (5-10x faster than the
    other order).

    Parameters
    ----------
    v : ndarray, shape (N,)
        Input signal.
    r : ndarray, shape (n,)
        Thresholds.
    p0 : ndarray, shape (n,)
        Each operator's initial state (not changed).

    Returns
    -------
    ndarray, shape (N, n)
        Operator outputs, one column per operator.
    """
    n = r.shape[0]
    out = np.empty((v.shape[0], n))
    p = p0.copy()
    for k in range(v.shape[0]):
        vk = v[k]
        for i in range(n):
            p[i] = play_clamp(p[i], vk, r[i])
            out[k, i] = p[i]
    return out


def state_size(hp):
    """Length of the state array of a packed model.

    Parameters
    ----------
    hp : array_like
        A packed model (only its operator count ``hp[HYST_N]`` is read).

    Returns
    -------
    int
        ``n`` play states, the last input and the filtered rate.
    """
    return int(hyst_state_slots(int(hp[HYST_N]))[2])


@njit(cache=True, inline="always")
def _rate_factor(hp, state, dt):
    """The factor ``f = 1 + a |rho|`` of the rate-dependent weights (1 without rate dependence)."""
    n = int(hp[HYST_N])
    a = hp[HYST_RATE_GAIN]
    if a == 0.0:
        return 1.0
    _, rate, _ = hyst_state_slots(n)
    rho = abs(state[rate])
    if rho > hp[HYST_RATE_MAX]:
        rho = hp[HYST_RATE_MAX]
    return 1.0 + a * rho


@njit(cache=True, inline="always")
def _advance(hp, state, v, dt):
    """Move the play operators to input ``v``; update the last input and the filtered rate."""
    n = int(hp[HYST_N])
    r = hp[HYST_THRESHOLDS:HYST_THRESHOLDS + n]
    for i in range(n):
        state[HS_PLAY + i] = play_clamp(state[HS_PLAY + i], v, r[i])
    last, rate, _ = hyst_state_slots(n)
    if hp[HYST_RATE_GAIN] != 0.0:
        alpha = dt / (hp[HYST_RATE_TAU] + dt)
        state[rate] += alpha * ((v - state[last]) / dt - state[rate])
    state[last] = v


@njit(cache=True)
def hyst_step(hp, state, v, dt):
    """Forward model, one sample.

    Parameters
    ----------
    hp : ndarray
        The packed model.
    state : ndarray
        Its state, updated in place.
    v : float
        Input (V).
    dt : float
        Sample time (s); used by rate-dependent models.

    Returns
    -------
    float
        The output (um).
    """
    n = int(hp[HYST_N])
    m = int(hp[HYST_M])
    wo, do, go, _, _, _ = hyst_blocks(n, m)
    f = _rate_factor(hp, state, dt)
    _advance(hp, state, v, dt)
    w = hp[wo:wo + n]
    z = w[0] * state[HS_PLAY]
    for i in range(1, n):
        z += w[i] * (f * state[HS_PLAY + i] - (f - 1.0) * v)
    y = z
    for k in range(m):
        if z > hp[do + k]:
            y += hp[go + k] * (z - hp[do + k])
    return hp[HYST_OFFSET] + y


@njit(cache=True, inline="always")
def hyst_inverse_step(hp, state, y, dt):
    """Inverse model, one sample: the input ``v`` whose forward output is ``y``.

    Updates ``state`` exactly as :func:`hyst_step` would with that ``v``, so forward
    and inverse stay one consistent state machine.

    Parameters
    ----------
    hp, state, dt : ndarray, ndarray, float
        As for :func:`hyst_step`.
    y : float
        Desired output (um).

    Returns
    -------
    float
        The input (V).
    """
    n = int(hp[HYST_N])
    m = int(hp[HYST_M])
    wo, _, _, dio, gio, _ = hyst_blocks(n, m)
    f = _rate_factor(hp, state, dt)
    # dead-zone part: z = D^{-1}(y - offset), closed form with precomputed d', g'
    u = y - hp[HYST_OFFSET]
    z = u
    for k in range(m):
        if u > hp[dio + k]:
            z += hp[gio + k] * (u - hp[dio + k])
    # play part: inverse operators with state derived from the forward state
    r = hp[HYST_THRESHOLDS:HYST_THRESHOLDS + n]
    # the equivalent classical weights at this rate: w'_0 = w_0 - (f - 1) sum w_i, w'_i = f w_i
    w0 = hp[wo]
    tail = 0.0  # suffix sums of w'_j p_j for j > i
    for j in range(1, n):
        w0 -= (f - 1.0) * hp[wo + j]
        tail += f * hp[wo + j] * state[HS_PLAY + j]
    s_prev = w0
    v = z / w0
    s = w0
    wr = 0.0  # sum_{j<=i} w_j r_j (r_0 = 0)
    for i in range(1, n):
        wi = f * hp[wo + i]
        tail -= wi * state[HS_PLAY + i]
        s = s_prev + wi
        wr += wi * r[i]
        rinv = s * r[i] - wr
        q = s * state[HS_PLAY + i] + tail
        lo = z - rinv
        hi = z + rinv
        if q < lo:
            q = lo
        elif q > hi:
            q = hi
        v += (1.0 / s - 1.0 / s_prev) * q
        s_prev = s
    _advance(hp, state, v, dt)
    return v


@njit(cache=True)
def hyst_evaluate(hp, state, v, dt):
    """Forward model over a signal.

    Parameters
    ----------
    hp, state, dt : ndarray, ndarray, float
        As for :func:`hyst_step`.
    v : ndarray, shape (N,)
        Input signal (V).

    Returns
    -------
    ndarray, shape (N,)
        Output (um).
    """
    y = np.empty(v.shape[0])
    for k in range(v.shape[0]):
        y[k] = hyst_step(hp, state, v[k], dt)
    return y


@njit(cache=True)
def hyst_invert(hp, state, y, dt):
    """Inverse model over a signal.

    Parameters
    ----------
    hp, state, dt : ndarray, ndarray, float
        As for :func:`hyst_step`.
    y : ndarray, shape (N,)
        Desired output (um), one sample after the other through :func:`hyst_inverse_step`.

    Returns
    -------
    ndarray, shape (N,)
        Input (V).
    """
    v = np.empty(y.shape[0])
    for k in range(y.shape[0]):
        v[k] = hyst_inverse_step(hp, state, y[k], dt)
    return v

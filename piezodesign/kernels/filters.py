"""The resonance filter's step, a biquad on a controller's feedback signal, and the damping loop's
step, a biquad on the measured position whose output starts at its static gain (layout in
:mod:`piezodesign.kernels.layout`, ``FILT_*``; designed in :mod:`piezodesign.controllers.resonance`)."""

from __future__ import annotations

from numba import njit

from piezodesign.kernels.layout import (
    FILT_A1, FILT_A2, FILT_B0, FILT_B1, FILT_B2, FILT_S_X1, FILT_S_X2, FILT_S_Y1, FILT_S_Y2,
)

__all__ = ["biquad_step", "damping_step"]


@njit(cache=True, inline="always")
def biquad_step(p, pb, s, sb, x, first):
    """One step of ``y = b0 x + b1 x[-1] + b2 x[-2] - a1 y[-1] - a2 y[-2]``.

    Parameters
    ----------
    p : ndarray
        Parameters; the coefficients start at ``p[pb]``.
    pb : int
        Offset of the coefficients.
    s : ndarray
        State; the filter's state starts at ``s[sb]`` and is updated.
    sb : int
        Offset of the state.
    x : float
        The input.
    first : bool
        The first sample: the state starts at rest at ``x`` (the filter's static gain is 1).

    Returns
    -------
    float
        The output.
    """
    if first:
        s[sb + FILT_S_X1] = x
        s[sb + FILT_S_X2] = x
        s[sb + FILT_S_Y1] = x
        s[sb + FILT_S_Y2] = x
    return _biquad(p, pb, s, sb, x)


@njit(cache=True)
def damping_step(p, pb, s, sb, x, first):
    """One step of the damping loop's biquad ``K(z)`` on the measured position.

    The same difference equation as :func:`biquad_step`; on the first sample the state starts
    at rest at ``x`` with the output at the filter's static gain times ``x``,
    ``K(1) x = x (b0 + b1 + b2) / (1 + a1 + a2)`` (0 for a damping loop with no static gain,
    the velocity feedback of :class:`~piezodesign.controllers.resonance.DampingLoop`).

    Parameters
    ----------
    p : ndarray
        Parameters; the coefficients start at ``p[pb]``.
    pb : int
        Offset of the coefficients.
    s : ndarray
        State; the filter's state starts at ``s[sb]`` and is updated.
    sb : int
        Offset of the state.
    x : float
        The input (the measured position, um).
    first : bool
        The first sample: the state starts at rest at ``x``.

    Returns
    -------
    float
        The output.
    """
    if first:
        b = p[pb + FILT_B0] + p[pb + FILT_B1] + p[pb + FILT_B2]
        y0 = b * x / (1.0 + p[pb + FILT_A1] + p[pb + FILT_A2]) if b != 0.0 else 0.0
        s[sb + FILT_S_X1] = x
        s[sb + FILT_S_X2] = x
        s[sb + FILT_S_Y1] = y0
        s[sb + FILT_S_Y2] = y0
    return _biquad(p, pb, s, sb, x)


@njit(cache=True, inline="always")
def _biquad(p, pb, s, sb, x):
    """The difference equation and the shift of the state."""
    y = (p[pb + FILT_B0] * x + p[pb + FILT_B1] * s[sb + FILT_S_X1] + p[pb + FILT_B2] * s[sb + FILT_S_X2]
         - p[pb + FILT_A1] * s[sb + FILT_S_Y1] - p[pb + FILT_A2] * s[sb + FILT_S_Y2])
    s[sb + FILT_S_X2] = s[sb + FILT_S_X1]
    s[sb + FILT_S_X1] = x
    s[sb + FILT_S_Y2] = s[sb + FILT_S_Y1]
    s[sb + FILT_S_Y1] = y
    return y

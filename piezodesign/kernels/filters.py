"""The resonance filter's step: a biquad on a controller's feedback signal (layout in
:mod:`piezodesign.kernels.layout`, ``FILT_*``; designed in :mod:`piezodesign.controllers.resonance`)."""

from __future__ import annotations

from numba import njit

from piezodesign.kernels.layout import (
    FILT_A1, FILT_A2, FILT_B0, FILT_B1, FILT_B2, FILT_S_X1, FILT_S_X2, FILT_S_Y1, FILT_S_Y2,
)

__all__ = ["biquad_step"]


@njit(cache=True)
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
    y = (p[pb + FILT_B0] * x + p[pb + FILT_B1] * s[sb + FILT_S_X1] + p[pb + FILT_B2] * s[sb + FILT_S_X2]
         - p[pb + FILT_A1] * s[sb + FILT_S_Y1] - p[pb + FILT_A2] * s[sb + FILT_S_Y2])
    s[sb + FILT_S_X2] = s[sb + FILT_S_X1]
    s[sb + FILT_S_X1] = x
    s[sb + FILT_S_Y2] = s[sb + FILT_S_Y1]
    s[sb + FILT_S_Y1] = y
    return y

"""Argument validation shared by the modules: one place that says what a valid number is."""

import math

import numpy as np

from piezodesign.errors import ConfigError

__all__ = ["number"]


def number(name, x, *, positive=False, nonneg=False, above=None, optional=False):
    """``x`` as a finite float, or :class:`ConfigError` naming ``name``.

    Booleans and strings are not numbers (``"1"`` is rejected, not converted).

    Parameters
    ----------
    name : str
        The argument's name (or dotted key) as the message should show it.
    x : object
        The value: an int or float (not a boolean or a string).
    positive : bool, optional
        Require ``x > 0``.
    nonneg : bool, optional
        Require ``x >= 0``.
    above : float, optional
        Require ``x > above``.
    optional : bool, optional
        Let ``None`` pass through (returned as ``None``).

    Returns
    -------
    float or None
        ``x`` as a float (``None`` when ``optional`` and ``x`` is ``None``).

    Raises
    ------
    ConfigError
        If ``x`` is missing, not a number (booleans included), not finite, or out of the
        range asked for; the message names ``name`` and the value.
    """
    if x is None:
        if optional:
            return None
        raise ConfigError(f"{name} is required")
    if isinstance(x, (bool, np.bool_, str, bytes)):
        raise ConfigError(f"{name} must be a number, got {x!r}")
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {x!r}") from None
    if not math.isfinite(x):
        raise ConfigError(f"{name} must be finite, got {x!r}")
    if positive and x <= 0:
        raise ConfigError(f"{name} must be positive, got {x!r}")
    if nonneg and x < 0:
        raise ConfigError(f"{name} must not be negative, got {x!r}")
    if above is not None and x <= above:
        raise ConfigError(f"{name} must be above {above:g}, got {x!r}")
    return x

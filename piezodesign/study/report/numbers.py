"""Reading the metrics dict: values by key path, and numbers formatted with a record of each one printed."""

from __future__ import annotations

import math

__all__ = ["get_path", "finite_or_none", "Numbers", "ok_run", "run_axes"]


def get_path(metrics, path):
    """The value at a key path of a metrics dict.

    Parameters
    ----------
    metrics : dict
    path : sequence
        Keys and list indices, outermost first.

    Returns
    -------
    object
        The value there.

    Raises
    ------
    KeyError, IndexError
        When the path is not in ``metrics``.
    """
    value = metrics
    for key in path:
        value = value[key]
    return value


def finite_or_none(x):
    """A float, or None for an infinite or undefined value (JSON has no infinities).

    Parameters
    ----------
    x : float

    Returns
    -------
    float or None
    """
    x = float(x)
    return x if math.isfinite(x) else None


class Numbers:
    """Formats numbers from the metrics dict and records each one it prints.

    Parameters
    ----------
    metrics : dict
        The metrics the numbers are read from.

    Attributes
    ----------
    page : str
        Title of the page being drawn (recorded with each number).
    printed : list of (page, key path tuple, format, text)
    """

    def __init__(self, metrics):
        self.metrics = metrics
        self.page = ""
        self.printed = []

    def __call__(self, *path, fmt=".3g"):
        """The number at ``path`` formatted with ``fmt``; recorded in :attr:`printed`.

        Parameters
        ----------
        *path : str or int
            Its key path in the metrics.
        fmt : str
            A format specification (``format(value, fmt)``).

        Returns
        -------
        str

        Raises
        ------
        TypeError
            When the value there is not a number (a bool, a string, None).
        """
        value = get_path(self.metrics, path)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"metrics{list(path)} is {value!r}, not a number")
        text = format(value, fmt)
        self.printed.append((self.page, tuple(path), fmt, text))
        return text


def ok_run(metrics, task, controller):
    """The metrics entry of one controller on one task when that run completed, else None.

    Parameters
    ----------
    metrics : dict
    task, controller : str

    Returns
    -------
    dict or None
        ``metrics["experiments"][task]["controllers"][controller]`` when its status is ``"ok"``.
    """
    run = metrics["experiments"].get(task, {}).get("controllers", {}).get(controller)
    return run if run and run["status"] == "ok" else None


def run_axes(metrics, task, controller):
    """The axis names ("x", "y") measured in a completed run; empty when it did not complete.

    Parameters
    ----------
    metrics, task, controller : dict, str, str
        As for :func:`ok_run`.

    Returns
    -------
    list of str
    """
    run = ok_run(metrics, task, controller)
    return list(run["axes"]) if run else []

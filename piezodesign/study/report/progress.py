"""Progress of the report's pipeline: one line per step on a terminal; wall times recorded either way."""

from __future__ import annotations

import contextlib
import sys
import time

__all__ = ["Progress"]


class Progress:
    """One line per step of the pipeline on a terminal; wall times recorded either way.

    Parameters
    ----------
    enabled : bool, optional
        Print the lines.  Default: when ``stream`` is a terminal.
    stream : file, optional
        Default ``sys.stderr``.

    Attributes
    ----------
    timings : list of (step label, seconds)
    total : int or None
        The number of steps, when known (shown as ``[k/total]``).
    """

    def __init__(self, enabled=None, stream=None):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = bool(enabled)
        self.timings = []
        self.total = None
        self._t0 = time.perf_counter()

    @contextlib.contextmanager
    def step(self, label):
        """Time the block as one step named ``label`` (printed with its wall time when enabled).

        Parameters
        ----------
        label : str

        Raises
        ------
        BaseException
            Whatever the block raises, after printing "failed".
        """
        k = len(self.timings) + 1
        if self.enabled:
            count = f"{k}/{self.total}" if self.total else f"{k}"
            print(f"piezodesign report [{count}] {label} ...", end="", file=self.stream, flush=True)
        t = time.perf_counter()
        try:
            yield
        except BaseException:
            if self.enabled:
                print(" failed", file=self.stream, flush=True)
            raise
        dt_s = time.perf_counter() - t
        self.timings.append((label, dt_s))
        if self.enabled:
            print(f" {dt_s:.1f} s", file=self.stream, flush=True)

    def done(self, what):
        """Print the closing line, ``what`` and the total wall time (when enabled).

        Parameters
        ----------
        what : str
        """
        if self.enabled:
            print(f"piezodesign report: {what} in {time.perf_counter() - self._t0:.1f} s",
                  file=self.stream, flush=True)

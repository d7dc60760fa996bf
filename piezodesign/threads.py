"""One BLAS thread for the toolbox's own processes.

The toolbox's linear algebra is on small matrices (2x2 to a few hundred square): a
multithreaded BLAS spends more time waking and spinning its threads than computing (a 3x3
``expm`` took 1.09 ms with OpenBLAS's default threads on a loaded 2-core machine, 0.053 ms
with one), and its summation order, hence the last bits of every result, depends on the
thread count.  The command line, the test suite and the scripts call
:func:`pin_blas_threads` before numpy is imported, so their numbers are the same on any
machine.  A user's own program keeps whatever it sets; setting ``OPENBLAS_NUM_THREADS=1``
(or calling this first) gives it the same speed and the same numbers.
"""

from __future__ import annotations

import os
import sys

__all__ = ["BLAS_THREAD_VARIABLES", "pin_blas_threads"]

#: The variables the BLAS and OpenMP runtimes numpy and scipy load read at start-up.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def pin_blas_threads():
    """Ask for one BLAS thread, unless the environment already says how many.

    Returns
    -------
    bool
        True when the setting takes effect (numpy not imported yet, or the variables
        already set by the user); False when numpy was imported first with them unset,
        too late to change its BLAS.
    """
    unset = [v for v in BLAS_THREAD_VARIABLES if v not in os.environ]
    for v in unset:
        os.environ[v] = "1"
    return not unset or "numpy" not in sys.modules

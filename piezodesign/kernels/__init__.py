"""The compiled (numba) kernels of piezodesign, all of them, in one folder.

Kernels are pure functions on float arrays: they import nothing from piezodesign but
each other and :mod:`piezodesign.errors`, never a model class.  The classes above them
(:class:`~piezodesign.hysteresis.model.PrandtlIshlinskii`, the controllers, the
simulator) pack their parameters into arrays and call these functions.

Convention
----------
Every controller is a step kernel called once per control period::

    step(p, s, t, y_meas, ref, v_out, log)

``p`` holds its parameters (never changed by the step), ``s`` its state (changed in
place), ``t`` is the time in s, ``y_meas`` the measured positions (2,) in um, ``ref`` the
reference (2, 3): position, velocity and acceleration per axis in um, um/s, um/s^2.  The
step writes the voltages (2,) into ``v_out`` and its internal signals into ``log``.  The
simulator (:mod:`piezodesign.kernels.simulator`) and any exported code run this same
kernel.

Every layout of ``p`` and ``s`` (and of a packed hysteresis model and its state) is
declared once, in :mod:`piezodesign.kernels.layout`, as named offsets the kernels index
with and the packers and readers fill and read by name.

Modules: :mod:`~piezodesign.kernels.layout`, :mod:`~piezodesign.kernels.hysteresis`
(play operators, forward and inverse Prandtl–Ishlinskii model), :mod:`~piezodesign.kernels.rbf`,
:mod:`~piezodesign.kernels.controller` (what every controller shares, the plain
feedforward), :mod:`~piezodesign.kernels.smc`, :mod:`~piezodesign.kernels.pid`,
:mod:`~piezodesign.kernels.simulator`.

Cache
-----
Kernels compiled with ``cache=True`` are stored on disk by numba.  numba invalidates a
cached function only when its own file changes, not when a function or a constant it
takes from another module does (a layout offset, ``hyst_inverse_step`` inside a
controller step), so this package keys the cache folder on a hash of every ``.py``
file of this folder: any change here starts a fresh cache.  ``NUMBA_CACHE_DIR`` sets
the parent folder.  Importing this package (which every kernel module does first) sets
the cache folder before any kernel compiles.
"""

import hashlib
import os
from pathlib import Path


def _kernel_sources():
    """The source files the kernel cache is keyed on: every ``.py`` file of ``piezodesign/kernels/``.

    Returns
    -------
    list of pathlib.Path
        In a fixed (sorted) order.
    """
    return sorted(Path(__file__).resolve().parent.rglob("*.py"))


def _kernel_cache_dir():
    """The numba cache folder: ``NUMBA_CACHE_DIR`` (or the user cache) / a hash of the kernel sources.

    Returns
    -------
    str
    """
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in _kernel_sources():
        h.update(f.relative_to(here.parent).as_posix().encode())
        h.update(f.read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "piezodesign")
    return os.path.join(base, h.hexdigest()[:16])


def _set_kernel_cache():
    import numba
    numba.config.CACHE_DIR = _kernel_cache_dir()


_set_kernel_cache()

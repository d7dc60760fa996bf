"""piezodesign: control design for multi-axis piezoelectric nanopositioners.

The compiled kernels are cached by numba.  numba invalidates a cached function only
when its own file changes, not when a function it calls (in another module) does, so
the cache lives in a folder named after a hash of the modules that hold kernels
(:data:`KERNEL_MODULES`; a module that adds one belongs there): any change to any of
them starts a fresh cache.  ``NUMBA_CACHE_DIR`` sets the parent folder.
"""

import hashlib
import os
from pathlib import Path


KERNEL_MODULES = ("hysteresis", "rbf", "controllers", "smc", "pid", "simulate", "identification")


def _kernel_cache_dir():
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        f = here / f"{name}.py"
        h.update(f.name.encode())
        h.update(f.read_bytes())
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
        "piezodesign")
    return os.path.join(base, h.hexdigest()[:16])


def _set_kernel_cache():
    import numba
    numba.config.CACHE_DIR = _kernel_cache_dir()


_set_kernel_cache()
__version__ = "0.1.0"

"""piezodesign: control design for multi-axis piezoelectric nanopositioners.

The user-facing names are re-exported here (:data:`__all__`) and imported on first use,
so ``import piezodesign`` (and ``import piezodesign.runtime``) stays light.

The compiled kernels (all in :mod:`piezodesign.kernels`) are cached by numba.  numba
invalidates a cached function only when its own file changes, not when a function or a
layout constant it takes from another module does (``hyst_inverse_step`` inside a
controller step, ``SMC_LAMBDA`` from the layout module), so the cache lives in a folder
named after a hash of every ``.py`` file of ``piezodesign/kernels/`` (the folder is
listed, no list to keep): any change to any kernel or layout starts a fresh cache.
``NUMBA_CACHE_DIR`` sets the parent folder.
"""

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    # hysteresis
    "PrandtlIshlinskii": "piezodesign.hysteresis.model",
    "fit_hysteresis": "piezodesign.hysteresis.identification",
    # stage
    "Stage": "piezodesign.stage.plant",
    "Axis": "piezodesign.stage.plant",
    "p615_like": "piezodesign.stage.plant",
    "linearize": "piezodesign.stage.plant",
    "axis_model": "piezodesign.stage.plant",
    "simulate": "piezodesign.stage.simulate",
    "Reference": "piezodesign.stage.simulate",
    "fit_dynamics": "piezodesign.stage.dynamics_fit",
    # controllers
    "SlidingModeController": "piezodesign.controllers.smc",
    "SMCGains": "piezodesign.controllers.smc",
    "PID": "piezodesign.controllers.pid",
    "PIDGains": "piezodesign.controllers.pid",
    "DesignSpec": "piezodesign.controllers.spec",
    "design_smc": "piezodesign.controllers.smc_design",
    "check_design": "piezodesign.controllers.stability",
    # io
    "load_measurement": "piezodesign.io.data",
    "load_config": "piezodesign.io.config",
    "load_stage": "piezodesign.io.config",
    "save_controller": "piezodesign.io.artefacts",
    "load_controller": "piezodesign.io.artefacts",
    # study
    "TASKS": "piezodesign.study.experiments",
    "design_study": "piezodesign.study.experiments",
    "validate_study": "piezodesign.study.experiments",
    "compare": "piezodesign.study.experiments",
    "run_task": "piezodesign.study.experiments",
    "build_report": "piezodesign.study.report",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name):
    """Import a re-exported name on first use (PEP 562)."""
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'piezodesign' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

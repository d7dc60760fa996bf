"""The runtime controller: a tuned controller for a real-time loop, fault-safe by default.

::

    from piezodesign import runtime
    ctrl = runtime.load("my_design/smc_rbf.json")     # checked: format, version, content hash
    ctrl.start(read_sensor())                          # bumpless, from where the stage is
    while running:                                     # every 100 us (10 kHz)
        volts = ctrl.step(read_sensor(), ref[k])       # ref[k]: (2, 3) position, velocity, acceleration
        write_amplifier(volts)

The step is :func:`piezodesign.kernels.guard.guarded_step`: the compiled step of the artefact's
controller (the one the simulator runs) behind the guard (output clamp and slew limit,
measurement and reference checks, fault latch and safe ramp, frozen-sensor detection,
adaptation hold while saturating; settings in
:class:`~piezodesign.controllers.guard.GuardConfig`).  ``piezodesign export ARTEFACT --c``
writes the same step as C99.

Imports: this module imports numpy, numba and the package's kernels and controllers (the
artefact reader and the JSON helpers when :func:`load` first runs), never python-control, casadi
or matplotlib, and no scipy submodule; numba itself imports the top-level ``scipy`` package (its
version check), which loads no scipy subpackage.  With warm caches (numba's kernel cache and
Python's bytecode) the import takes about 0.3 s on an idle desktop, of which numba is about
0.2 s and numpy 0.06 s; the kernels load from the cache on first use.
"""

from __future__ import annotations

import contextlib
import gc
import os
import time
from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.controllers.guard import GuardConfig, GuardedController
from piezodesign.controllers.smc import SlidingModeController, weight_rows, weights_to_lists
from piezodesign.errors import ArtefactError, ConfigError
from piezodesign.kernels.guard import runtime_step
from piezodesign.kernels.layout import GUARD_OUT_LOG, GUARD_OUT_VOLTS, GUARD_SCALARS, GUARD_STATE, smc_layouts
from piezodesign.kernels.smc import smc_axis_weights, smc_set_axis_weights

__all__ = ["load", "RuntimeController", "RuntimeStatus", "reference_from_positions", "GuardConfig",
           "STATE_FORMAT", "RealtimeSettings", "realtime"]

#: The format of the files :meth:`RuntimeController.save_state` writes.
STATE_FORMAT = "piezodesign.runtime-state/2"   # /2: four rows per axis, one per sub-network (their counts can differ)

_clock_ns = time.perf_counter_ns
_NDARRAY = np.ndarray
_FLOAT64 = np.dtype(np.float64)


def _compiled_entry(kernel, args, any_layout=()):
    """The compiled overload of numba dispatcher ``kernel`` for ``args``, called without dispatch.

    ``kernel`` is compiled (or loaded from the cache) for the types of ``args``, the float64
    arrays at the positions ``any_layout`` typed as of any layout and alignment (numba's
    ``'A'``: indexed through their strides, so any strided float64 array of that dimension is
    read right), and run once on copies of ``args``.  The entry point does not check its
    arguments' types: call it only with arrays of exactly these types (at ``any_layout``: a
    float64 ndarray of that ``ndim``).  A plain function (numba's JIT off) is returned as it is.
    """
    overloads = getattr(kernel, "overloads", None)
    if overloads is None:
        kernel(*[a.copy() if isinstance(a, np.ndarray) else a for a in args])
        return kernel
    from numba import typeof, types
    sig = tuple(types.Array(types.float64, a.ndim, "A", aligned=False) if i in any_layout else typeof(a)
                for i, a in enumerate(args))
    kernel.compile(sig)
    entry = overloads[sig].entry_point
    entry(*[a.copy() if isinstance(a, np.ndarray) else a for a in args])
    return entry


@dataclass(frozen=True)
class RuntimeStatus:
    """A snapshot of a runtime controller's condition.

    Parameters
    ----------
    measurement_fault, reference_fault : bool
        The last sample's measurement was invalid / its reference refused (output held).
    fault_latched : bool
        A fault latched (long burst, frozen sensor, non-finite controller output): the output
        ramps to the safe voltage until :meth:`RuntimeController.clear_fault` or ``reset``.
    frozen_sensor, controller_fault : bool
        What latched it, when it was one of these.
    saturated : bool
        The last output was clamped or slew-limited.
    adaptation_frozen : bool
        Frozen by :meth:`RuntimeController.freeze_adaptation`.
    weight_norms : tuple of float
        Norm of the network weights per axis (sliding-mode controller; empty otherwise).
    steps, faults, saturated_steps, overruns : int
        Samples stepped, invalid measurements, saturated samples, and steps whose compute
        time exceeded the control period, since the last reset.
    """

    measurement_fault: bool
    reference_fault: bool
    fault_latched: bool
    frozen_sensor: bool
    controller_fault: bool
    saturated: bool
    adaptation_frozen: bool
    weight_norms: tuple
    steps: int
    faults: int
    saturated_steps: int
    overruns: int


def reference_from_positions(positions_um, dt_s):
    """References (position, velocity, acceleration) from a position-only trajectory.

    Velocity and acceleration are central differences (one-sided at the ends).

    Parameters
    ----------
    positions_um : array_like, shape (N, 2)
        Positions of axes x and y per sample, ``N >= 3``.
    dt_s : float
        Sample time (s).

    Returns
    -------
    ndarray, shape (N, 2, 3)
        ``ref[k]`` is what :meth:`RuntimeController.step` takes at sample ``k``.

    Raises
    ------
    ConfigError
        For a bad shape, a non-finite position or a bad time step.
    """
    dt = number("dt_s", dt_s, positive=True)
    x = np.asarray(positions_um, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2 or x.shape[0] < 3:
        raise ConfigError(f"positions_um must have shape (N >= 3, 2), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ConfigError(f"positions_um: row {int(np.argwhere(~np.isfinite(x))[0, 0])} is not finite")
    v = np.gradient(x, dt, axis=0)
    a = np.gradient(v, dt, axis=0)
    return np.ascontiguousarray(np.stack([x, v, a], axis=2))


class RuntimeController:
    """A guarded controller with its arrays, stepped one sample at a time.

    Parameters
    ----------
    controller : SlidingModeController or PID
        The tuned controller.
    config : GuardConfig, optional
        The guard's settings.
    source : str
        Where it came from (for messages and saved states).
    artefact_hash : str
        The artefact's content hash (a saved state is tied to it).

    Raises
    ------
    ConfigError
        For a bad control period or guard settings.
    """

    def __init__(self, controller, config=None, source="<controller>", artefact_hash=""):
        number("dt_s", controller.dt_s, positive=True)
        self.guarded = GuardedController(controller, config)
        self.controller = controller
        self.dt_s = float(controller.dt_s)
        self.source = str(source)
        self.artefact_hash = str(artefact_hash)
        self.limits = dict(self.guarded.limits)
        self._kernel = self.guarded.kernel
        self._p, s = self.guarded.setup()
        self._s0 = s.copy()
        self._s = s
        self._y = np.zeros(2)
        self._ref = np.zeros((2, 3))
        self._out = np.zeros(GUARD_OUT_LOG + len(self.guarded.log_names))
        self._v = self._out[GUARD_OUT_VOLTS:GUARD_OUT_VOLTS + 2]
        self._log = self._out[GUARD_OUT_LOG:]
        self._overruns = 0
        self._dt_ns = int(self.dt_s * 1e9)
        # the guarded step (self._kernel) through its runtime entry: t from the state, volts and log in one
        # array; the measurement and the reference of any strides (step() then checks class, dtype, ndim only)
        self._entry = _compiled_entry(runtime_step, (self._p, s, self._y, self._ref, self._out), any_layout=(2, 3))

    # ---------------------------------------------------------------- arrays
    @property
    def params(self):
        """A copy of the guarded parameter array (what the generated C holds as constants).

        Returns
        -------
        ndarray
        """
        return self._p.copy()

    @property
    def state(self):
        """A copy of the guarded state array.

        Returns
        -------
        ndarray
        """
        return self._s.copy()

    # ---------------------------------------------------------------- control
    def reset(self):
        """Back to the state as loaded: faults cleared, counters zero, weights as loaded.

        Call :meth:`start` before stepping again.
        """
        self._s[:] = self._s0
        self._overruns = 0

    def start(self, measured_um, volts=None):
        """Start (or restart) bumplessly from where the stage is; adapted weights are kept.

        Parameters
        ----------
        measured_um : array_like, shape (2,)
            The stage's position now (um).
        volts : array_like, shape (2,), optional
            The voltage applied now.  Given, the inverse models start at it and the output
            continues from it; otherwise from the voltage the inverse models settle at for
            ``measured_um``.

        Raises
        ------
        ConfigError
            For a non-finite or out-of-range position or voltage.
        """
        y = np.asarray(measured_um, dtype=float).reshape(2)
        lo, hi = self.limits["measurement_range_um"]
        for i in range(2):
            if not (np.isfinite(y[i]) and lo <= y[i] <= hi):
                raise ConfigError(f"start: measured_um[{i}] = {y[i]!r} is outside the valid range [{lo}, {hi}]")
        if volts is not None:
            v = np.asarray(volts, dtype=float).reshape(2)
            vlo, vhi = self.limits["v_range_V"]
            for i in range(2):
                if not (np.isfinite(v[i]) and vlo <= v[i] <= vhi):
                    raise ConfigError(f"start: volts[{i}] = {v[i]!r} is outside the output range [{vlo}, {vhi}]")
            volts = tuple(v)
        weights = self.weights()
        frozen = self._s[GUARD_STATE["adaptation_frozen"]]
        counters = {k: self._s[GUARD_STATE[k]] for k in ("steps", "faults", "saturated_steps")}
        _, s = self.guarded.setup(tuple(y), volts)
        self._s[:] = s
        if weights is not None:
            self._set_weights(weights)
        self._s[GUARD_STATE["adaptation_frozen"]] = frozen
        for k, v in counters.items():
            self._s[GUARD_STATE[k]] = v

    def clear_fault(self, measured_um):
        """Clear a latched fault and restart bumplessly from the present output.

        Parameters
        ----------
        measured_um : array_like, shape (2,)
            The stage's position now (um), valid.

        Raises
        ------
        ConfigError
            For a non-finite or out-of-range position.
        """
        self.start(measured_um, volts=self._s[GUARD_STATE["v_x_V"]:GUARD_STATE["v_y_V"] + 1].copy())

    def step(self, measured_um, reference):
        """One control period: the voltages to apply now.

        Parameters
        ----------
        measured_um : array_like, shape (2,)
            Measured positions (um); a non-finite or out-of-range value holds the output.
        reference : array_like, shape (2, 3)
            Rows x and y; columns position (um), velocity (um/s), acceleration (um/s^2).  A
            non-finite one, or a position outside the reachable range, is refused (output
            held, ``status.reference_fault``).

        Returns
        -------
        ndarray, shape (2,)
            A new array: finite, within the output range and the slew limit.

        Notes
        -----
        A float64 ndarray of the right dimension (what ``np.zeros(2)``, ``ref[k]`` of a
        ``(N, 2, 3)`` record, a strided or read-only view give) goes to the compiled step as it
        is: the step reads it through its strides and checks the shapes.  Anything else (a list,
        float32, an ndarray subclass) is copied into the controller's own arrays first (about
        0.3 us per argument).  The compiled step is called without numba's dispatch.  Either way
        the guard checks every value before anything enters the state.
        """
        t0 = _clock_ns()
        y = measured_um
        if not (y.__class__ is _NDARRAY and y.dtype is _FLOAT64 and y.ndim == 1):
            y = self._y
            y[:] = measured_um
        r = reference
        if not (r.__class__ is _NDARRAY and r.dtype is _FLOAT64 and r.ndim == 2):
            r = self._ref
            r[:] = reference
        if not self._entry(self._p, self._s, y, r, self._out):     # a shape other than (2,), (2, 3)
            y = self._y
            y[:] = measured_um
            r = self._ref
            r[:] = reference
            self._entry(self._p, self._s, y, r, self._out)
        if _clock_ns() - t0 > self._dt_ns:
            self._overruns += 1
        return self._v.copy()

    def freeze_adaptation(self):
        """Hold what adapts until :meth:`resume_adaptation`.

        A sliding-mode controller keeps its network weights; a PD/PI keeps its integrators
        (the output carries the held integral; a PD has none, so nothing changes).
        """
        self._s[GUARD_STATE["adaptation_frozen"]] = 1.0

    def resume_adaptation(self):
        """Let the network weights (sliding mode) or the integrators (PD/PI) adapt again."""
        self._s[GUARD_STATE["adaptation_frozen"]] = 0.0

    # ---------------------------------------------------------------- weights and status
    def _weight_blocks(self):
        """Per axis the (parameter, state) slices of its sliding-mode block, and ``L``; ``None`` for another controller."""
        c = self.controller
        if not isinstance(c, SlidingModeController):
            return None
        L = c.gains[0].n_centres
        own = smc_layouts(L)
        p_own = self._p.size - own.params.size        # the own parts end the guarded arrays
        s_own = self._s.size - own.state.size
        out = []
        for a in "xy":
            pb, sb = own.params.slot(f"axis_{a}"), own.state.slot(f"axis_{a}")
            out.append((slice(p_own + pb.start, p_own + pb.stop), slice(s_own + sb.start, s_own + sb.stop)))
        return out, L

    def weights(self):
        """The network weights now (sliding-mode controller), else ``None``.

        Returns
        -------
        tuple of 2 tuples of 4 ndarray, or None
            Per axis x, y the four rows (m, c, k, co) of ``L_k + 1`` weights, bias first (the
            counts can differ between sub-networks: :func:`~piezodesign.controllers.smc.weight_rows`).
        """
        wb = self._weight_blocks()
        if wb is None:
            return None
        blocks, L = wb
        return tuple(smc_axis_weights(self._p[pb], self._s[sb], L) for pb, sb in blocks)

    def _set_weights(self, w):
        blocks, L = self._weight_blocks()
        for i, (_, sb) in enumerate(blocks):
            smc_set_axis_weights(self._s[sb], L, w[i])

    @property
    def status(self):
        """The present condition (read-only snapshot).

        Returns
        -------
        RuntimeStatus
        """
        s = self._s
        g = {k: s[v] for k, v in GUARD_STATE.items()}
        w = self.weights()
        norms = () if w is None else tuple(float(np.linalg.norm(np.concatenate(w[i]))) for i in range(2))
        return RuntimeStatus(
            measurement_fault=bool(g["measurement_fault"]), reference_fault=bool(g["reference_fault"]),
            fault_latched=bool(g["latched"]), frozen_sensor=bool(g["frozen_sensor"]),
            controller_fault=bool(g["controller_fault"]), saturated=bool(g["saturated"]),
            adaptation_frozen=bool(g["adaptation_frozen"]), weight_norms=norms, steps=int(g["steps"]),
            faults=int(g["faults"]), saturated_steps=int(g["saturated_steps"]), overruns=self._overruns)

    # ---------------------------------------------------------------- warm start
    def save_state(self, path):
        """Write the adapted weights (warm start across sessions) as strict JSON.

        Parameters
        ----------
        path : str or pathlib.Path
            The file to write.

        Raises
        ------
        ConfigError
            For a controller without adapted weights.
        """
        from piezodesign.io.artefacts import content_hash
        from piezodesign.io.files import dumps_json, write_atomic
        w = self.weights()
        if w is None:
            raise ConfigError(f"{self.source}: a {type(self.controller).__name__} has no adapted weights to save")
        d = {"format": STATE_FORMAT, "artefact_sha256": self.artefact_hash, "weights": weights_to_lists(w)}
        d["content_sha256"] = content_hash(d)
        write_atomic(path, dumps_json(d) + "\n")

    def load_state(self, path):
        """Load weights saved by :meth:`save_state` into this controller (and its reset state).

        Parameters
        ----------
        path : str or pathlib.Path
            A file written by :meth:`save_state` for the same artefact.

        Raises
        ------
        ArtefactError
            Naming the file and the field: another format, another artefact, a hash mismatch,
            weights of the wrong shape or outside the weight bound.
        """
        from piezodesign.io.artefacts import content_hash
        from piezodesign.io.files import load_json
        src = str(path)
        d = load_json(path)
        if not isinstance(d, dict) or d.get("format") != STATE_FORMAT:
            raise ArtefactError(f"{src}: field 'format' must be {STATE_FORMAT!r}")
        if sorted(d) != ["artefact_sha256", "content_sha256", "format", "weights"]:
            raise ArtefactError(f"{src}: expected the fields artefact_sha256, content_sha256, format, weights")
        if d["content_sha256"] != content_hash(d):
            raise ArtefactError(f"{src}: field 'content_sha256' does not match the content")
        if d["artefact_sha256"] != self.artefact_hash:
            raise ArtefactError(f"{src}: field 'artefact_sha256': saved for another controller artefact")
        cur = self.weights()
        if cur is None:
            raise ArtefactError(f"{src}: field 'weights': {self.source} has no network weights")
        counts = self.controller.gains[0].n_centres
        raw = d["weights"]
        if not isinstance(raw, list) or len(raw) != 2:
            raise ArtefactError(f"{src}: field 'weights' must hold two axes (x, y) of four rows each")
        try:
            w = tuple(weight_rows(raw[i], counts, f"weights[{'xy'[i]}]") for i in range(2))
        except ConfigError as exc:
            raise ArtefactError(f"{src}: field {exc}") from None
        bound = min(g.w_max_um for g in self.controller.gains)
        if not all(np.all(np.abs(r) <= bound) for axis in w for r in axis):
            raise ArtefactError(f"{src}: field 'weights' leaves the weight bound {bound}")
        self._set_weights(w)
        s, self._s = self._s, self._s0
        self._set_weights(w)
        self._s = s


def load(path, config=None, state=None):
    """Load a controller artefact (``piezodesign design -o DIR`` writes them) for the runtime.

    Parameters
    ----------
    path : str or pathlib.Path
        ``smc_rbf.json``, ``pd.json``, ``pi.json``, or any artefact of the same format.
    config : GuardConfig, optional
        The guard's settings (default: on, limits from the artefact).
    state : str or pathlib.Path, optional
        Weights saved by :meth:`RuntimeController.save_state` to start from.

    Returns
    -------
    RuntimeController

    Raises
    ------
    DataError
        For a file that is not strict JSON (truncated, NaN or infinite values, duplicate keys).
    ArtefactError
        For another format version or a content hash that does not match (tampered).
    ConfigError
        For a missing, unknown or bad field, naming the file and the field.
    """
    from piezodesign.io.artefacts import controller_from_dict
    from piezodesign.io.files import load_json
    d = load_json(path)
    controller = controller_from_dict(d, str(path))
    rt = RuntimeController(controller, config, source=str(path), artefact_hash=d["content_sha256"])
    if state is not None:
        rt.load_state(state)
    return rt


@dataclass(frozen=True)
class RealtimeSettings:
    """What :func:`realtime` could set for its block.

    Parameters
    ----------
    gc_disabled : bool
        Python's cyclic garbage collector is off.
    cpu : int or None
        The CPU the process is pinned to (None: not pinned).
    fifo_priority : int or None
        The ``SCHED_FIFO`` priority the process runs at (None: the normal scheduler).
    notes : tuple of str
        What was asked and could not be set, and why.
    """

    gc_disabled: bool
    cpu: int | None
    fifo_priority: int | None
    notes: tuple = ()


@contextlib.contextmanager
def realtime(cpu=None, fifo_priority=None, disable_gc=True):
    """Process settings for a control loop in Python, for the duration of a ``with`` block.

    What a real-time loop on a general-purpose OS wants: no garbage-collector pause inside
    the loop, the process on a CPU of its own, and a real-time scheduling class so other
    processes do not preempt it.  Each is restored on leaving the block.  What the OS refuses
    (``SCHED_FIFO`` needs ``CAP_SYS_NICE``, affinity is Linux-only) is skipped and said in
    :attr:`RealtimeSettings.notes`, never raised.

    Parameters
    ----------
    cpu : int, optional
        Pin the process to this CPU (``os.sched_setaffinity``).
    fifo_priority : int, optional
        Run under ``SCHED_FIFO`` at this priority (1-99).  A loop that never sleeps at this
        class can starve the CPU it runs on: pin it to a CPU other tasks can leave.
    disable_gc : bool, optional
        Switch the cyclic garbage collector off (default True).  The runtime step leaves no
        object the collector tracks, so a loop of steps never starts a collection and does
        not grow memory with it off (a test counts).

    Yields
    ------
    RealtimeSettings
    """
    notes = []
    was_enabled = gc.isenabled()
    old_affinity = old_policy = None
    pinned = fifo = None
    if disable_gc:
        gc.disable()
    if cpu is not None:
        try:
            old_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {int(cpu)})
            pinned = int(cpu)
        except (AttributeError, OSError, ValueError) as exc:
            notes.append(f"cpu {cpu}: not pinned ({exc})")
    if fifo_priority is not None:
        try:
            old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo_priority)))
            fifo = int(fifo_priority)
        except (AttributeError, OSError, ValueError) as exc:
            old_policy = None
            notes.append(f"SCHED_FIFO {fifo_priority}: not set ({exc})")
    try:
        yield RealtimeSettings(gc_disabled=disable_gc, cpu=pinned, fifo_priority=fifo, notes=tuple(notes))
    finally:
        if old_policy is not None:
            os.sched_setscheduler(0, *old_policy)
        if old_affinity is not None:
            os.sched_setaffinity(0, old_affinity)
        if disable_gc and was_enabled:
            gc.enable()

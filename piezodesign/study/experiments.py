"""The paper's experiments as data, run on the simulated stage.

The pipeline of the paper, on a simulated stage standing in for the authors' rig: its
"true" hysteresis, creep, coupling, noise and delay differ from the models the
controllers are designed with, and the design only sees what it identifies on the stage:

1. identify each axis' hysteresis on the stage from the Fig. 9 input followed by minor
   loops, validated on other minor loops (:func:`identify_hysteresis_on_stage`);
2. identify each axis' linear dynamics and small-signal gain through the identified
   inverse from chirps (:func:`identify_dynamics_on_stage`), and the axes coupling from a
   sweep of the other axis (:func:`identify_coupling_on_stage`);
3. design SMC+RBF from those (:func:`piezodesign.controllers.smc_design.design_smc`), with ``|P|``
   from the held-out hysteresis error and ``delta_eps`` from the offline network fit,
   and check every stability condition (:func:`design_study`);
4. run every controller on every task of Sections 4.1-4.3 and measure (:func:`compare`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from piezodesign.io.data import Measurement
from piezodesign.controllers.spec import DesignSpec
from piezodesign.stage.dynamics_fit import excite_stage, fit_dynamics
from piezodesign.errors import ConfigError, DesignError, SimulationError
from piezodesign.hysteresis.model import hyst_evaluate
from piezodesign.hysteresis.identification import fit_hysteresis
from piezodesign.stage.simulate import Reference, circle, multisine, simulate, sine_with_y_drive, voltage_path
from piezodesign.controllers.resonance import coupling_filter, design_resonance_filter
from piezodesign.controllers.robust import corner_axes
from piezodesign.controllers.smc_design import OperatingSet, design_smc
from piezodesign.controllers.stability import (check_design, creep_decades, estimate_delta_eps, estimate_perturbation,
                                               identified_G)
from piezodesign.study import registry

__all__ = ["Task", "TASKS", "DesignSpec", "identify_hysteresis_on_stage", "identify_dynamics_on_stage",
           "identify_coupling_on_stage", "COUPLING_TERM_T", "identification_span_V", "HEADROOM_SHARE", "paper_reference",
           "fit_study_tasks", "task_fits", "small_signal_gain", "AxisDesign", "StudyDesign", "tune_comparators", "design_study",
           "controllers_of", "run_task", "CONTROLLERS", "stage_and_spec", "DEFAULT_STAGE_SOURCE", "Validation", "validate_study",
           "Comparison", "compare"]


@dataclass(frozen=True)
class Task:
    """One experiment of the paper: a reference, how long to run, when to start measuring.

    Parameters
    ----------
    title : str
    reference : callable
        Returns the task's :class:`~piezodesign.stage.simulate.Reference`.
    duration_s, settle_s : float
        Run length; the first ``settle_s`` are not measured.
    """

    title: str
    reference: object
    duration_s: float
    settle_s: float


#: The paper's tasks by id.  Each runs three periods of its slowest component; the first
#: period (the networks learning, the integrators winding up) is not measured.
TASKS = {
    "sine_y_driven": Task("4.1: x_d = 40 + 30 sin t, Y driven by 50 + 30 sin 10t V",
                          sine_with_y_drive, 3 * 2 * np.pi, 2 * np.pi),
    "multisine": Task("4.1: x_d = 70 + 10.5 (sin 5t + sin 7t + sin 10t)", multisine,
                      3 * 2 * np.pi, 2 * np.pi),
    "circle": Task("4.3: circle x_d = 40 + 30 sin t, y_d = 40 + 30 cos t", circle,
                   3 * 2 * np.pi, 2 * np.pi),
}

#: The controllers of the comparison, in report order (labels of :mod:`piezodesign.study.registry`).
CONTROLLERS = registry.LABELS

#: What the report and the metrics say the default stage is.
DEFAULT_STAGE_SOURCE = "default P-615-like stage (piezodesign.stage.plant.p615_like)"


def stage_and_spec(config=None):
    """The stage and design specification of a TOML file, or the default ones.

    Parameters
    ----------
    config : str or path-like, optional
        A stage TOML file (:func:`piezodesign.io.config.load_config`); None or empty: the
        P-615-like default stage (:func:`piezodesign.stage.plant.p615_like`) and the default
        :class:`~piezodesign.controllers.spec.DesignSpec`.

    Returns
    -------
    stage : Stage
    spec : DesignSpec
    source : str
        Where the stage comes from: the file name, or :data:`DEFAULT_STAGE_SOURCE`.

    Raises
    ------
    ConfigError, DataError
        As :func:`piezodesign.io.config.load_config` does for a bad file.
    """
    from piezodesign.io.config import load_config
    from piezodesign.stage.plant import p615_like
    if not config:
        return p615_like(), DesignSpec(), DEFAULT_STAGE_SOURCE
    stage, spec = load_config(config)
    return stage, spec, str(config)


#: Identification input: two periods of Fig. 9 (0-100 V triangle, 0.125 Hz), minor loops
#: closing in on 50 V and a full fall to 0 V (training); from there, where the full fall has
#: set every operator's state, a different set of minor loops (holdout).
IDENT_TRAIN_V = (0, 100, 0, 100, 0, 100, 20, 80, 35, 65, 45, 55, 50, 100, 0)
IDENT_HOLDOUT_V = (60, 40, 70, 30, 90, 10, 100, 0)

#: Share of the amplifier range kept free at each end as headroom for the feedback.  The design
#: identifies the stage, and fits the tasks, over the remaining central 5/7 of the range: the
#: identification voltages above (written in percent of that span) are the paper's 0-100 V on the
#: default -20..120 V amplifier.
HEADROOM_SHARE = 1.0 / 7.0


def identification_span_V(stage):
    """The voltages the design identifies the stage over and fits the tasks into.

    The amplifier range less :data:`HEADROOM_SHARE` of it at each end (the default stage's
    -20..120 V gives Fig. 9's 0-100 V).  Only the amplifier range is read, which a user knows.

    Parameters
    ----------
    stage : Stage

    Returns
    -------
    (float, float)
        Low and high voltage (V).
    """
    lo, hi = float(stage.v_min_V), float(stage.v_max_V)
    m = HEADROOM_SHARE * (hi - lo)
    return lo + m, hi - m


def _in_span(span, pct):
    """Voltages of the identification span from percentages of it (0: its low end, 100: its high end)."""
    return span[0] + (span[1] - span[0]) * np.asarray(pct, float) / 100.0


def identify_hysteresis_on_stage(stage, axis=0, *, kind="asymmetric", n_operators=20, decimate=10,
                                 seed=1, min_slope_fraction=0.05):
    """Identify one axis' hysteresis on the stage, open loop, fit on one input and validate on another.

    The input is the Fig. 9 triangle followed by minor loops (:data:`IDENT_TRAIN_V`), and
    the holdout other minor loops (:data:`IDENT_HOLDOUT_V`), at the pace of Fig. 9.  The
    paper's triangle alone has reversals only at 0 and 100 V: a model fitted to it got
    the slope after a reversal at mid-range 2.8x too low on this stage, which the
    feedback then sees as a 2.8x gain error; with the minor loops the small-signal gain
    through the inverse comes out at 1.0.  Loading slopes are kept above
    ``min_slope_fraction`` of the mean slope.

    Parameters
    ----------
    stage : Stage
    axis : int
        0 (X) or 1 (Y).
    kind : str
        Model kind (``"asymmetric"`` or ``"classical"``).
    n_operators : int
    decimate : int
        Keep every ``decimate``-th sample of the simulated record.
    seed : int
        Noise seed of the run.
    min_slope_fraction : float

    Returns
    -------
    IdentificationResult
        What :func:`piezodesign.hysteresis.identification.fit_hysteresis` returns.
    """
    span = identification_span_V(stage)
    ref, knots = voltage_path(tuple(_in_span(span, IDENT_TRAIN_V + IDENT_HOLDOUT_V)),
                              25.0 * (span[1] - span[0]) / 100.0, axes=(axis == 0, axis == 1))
    res = simulate(stage, None, ref, float(knots[-1]), seed=seed)
    v = res.v_applied_V[::decimate, axis]
    y = res.y_meas_um[::decimate, axis]
    rate = 1.0 / (stage.control_period_s * decimate)
    meas = Measurement(np.arange(v.size) / rate, v, y, rate, "simulated stage, minor-loop input",
                       "v_applied_V", "y_meas_um")
    split = int(round(knots[len(IDENT_TRAIN_V) - 1] * rate))
    train, hold = meas.slice(0, split), meas.slice(split, None)
    mean_slope = float(np.ptp(train.output) / np.ptp(train.input))
    return fit_hysteresis(train, hold, kind=kind, n_operators=n_operators, lag_samples=0,
                          initial_history="auto", min_slope=min_slope_fraction * mean_slope)


def identify_dynamics_on_stage(stage, model, axis=0, seed=2, operating_V=None):
    """Chirps at several operating voltages, input mapped through the identified model.

    ``u = H(v)`` is what the inverse would have to produce; the model's state follows the
    stage's history (cycled, back at 0 V, ramped to the operating voltage).  Returns the
    fits, one per operating voltage: their spread in gain is the gain uncertainty the
    feedback must tolerate (the inverse is exact only where the model is).

    Parameters
    ----------
    stage : Stage
    model : PrandtlIshlinskii
        The identified hysteresis model of this axis.
    axis : int
    seed : int
    operating_V : sequence of float, optional
        Default 20, 50 and 80 % of the identification span (:func:`identification_span_V`).

    Returns
    -------
    tuple of DynamicsFit
        One per operating voltage.
    """
    hp = model.pack()
    fits = []
    span = identification_span_V(stage)
    operating_V = _in_span(span, (20.0, 50.0, 80.0)) if operating_V is None else operating_V
    f1 = min(CHIRP_BAND_HZ[1], 0.4 / stage.control_period_s)
    for k, v_op in enumerate(operating_V):
        for settle_s in SETTLE_S:
            t, v, y = excite_stage(stage, "chirp", amplitude_V=CHIRP_AMPLITUDE_V, duration_s=0.5,
                                   f0_Hz=10.0, f1_Hz=f1, seed=seed + k, axis=axis, operating_V=float(v_op),
                                   settle_s=settle_s)
            state = model.initial_state(0.0, "falling")
            hyst_evaluate(hp, state, np.linspace(0.0, v[0], 2000), 1e-3)
            u = hyst_evaluate(hp, state, np.ascontiguousarray(v), stage.control_period_s)
            fit = fit_dynamics(u, y, stage.control_period_s, delay_samples="auto")
            if _plausible(fit):
                break
        fits.append(fit)
    return tuple(fits)


#: Time at the operating voltage before a chirp (s): the first, and the one a fit that is not
#: plausible (:func:`_plausible`) is repeated with.  A 100 Hz resonance of damping ratio 0.005
#: still rings after 0.1 s from the step to the operating voltage (decay time 0.32 s), tens of
#: um against the chirp's fraction of a um: the fit came out at 1.1 kHz, damping ratio 6.4.
SETTLE_S = (0.1, 2.0)


def _plausible(fit):
    """A fit of an underdamped resonance above the chirp's lowest frequency, with a positive gain."""
    return bool(fit.gain > 0 and fit.natural_freq_Hz >= CHIRP_BAND_HZ[0] and fit.damping_ratio <= 1.0)


#: |t| a coupling term above the linear one must reach to be kept (:func:`identify_coupling_on_stage`):
#: the two-sided 1e-3 point of the normal distribution.  A stage with a linear coupling then keeps a
#: spurious quadratic term on one record in a thousand (``small_noisy``'s, 20 nm of noise on 10 um:
#: |t| 0.1 and 0.2); the default stage's quadratic 0.008 on 420 um of travel stands at |t| 307.
COUPLING_TERM_T = 3.29


def identify_coupling_on_stage(stage, axis=0, *, order=2, seed=5):
    """The ACE ``C_i(x_j)`` of one axis, from an open-loop run: this axis held at 50 V, the
    other driven slowly over 0-100 V and back.

    Fits ``x_i = c + L sum_p a_p (x_j / L)^p + b t`` by least squares over the whole record:
    ``c`` is this axis' own position at the held voltage (a free offset, not the first noisy
    sample: anchored on that one sample, its 20 nm of noise on ``small_noisy`` came out as a
    quadratic term of 0.020 where the stage's coupling is linear) and ``b t`` takes up a drift
    of this axis at constant voltage.  Terms above the linear one are dropped from the highest
    down while ``|a_p|`` is under :data:`COUPLING_TERM_T` standard errors (from the residual,
    taken as white), and the rest refitted: a dropped term is returned as 0.

    Parameters
    ----------
    stage : Stage
    axis : int
    order : int
        Highest polynomial order of the coupling.
    seed : int

    Returns
    -------
    coefficients : tuple of float
        ``a_1..a_order`` (0 for a term the record does not support).
    rms_um : float
        RMS of the fit residual.
    """
    j = 1 - axis
    span = identification_span_V(stage)
    ref, knots = voltage_path(tuple(_in_span(span, (0, 100, 0))), 25.0 * (span[1] - span[0]) / 100.0,
                              axes=(j == 0, j == 1))
    hold = ref.voltage
    v_hold = float(_in_span(span, 50.0))
    volt = lambda t: np.where(np.arange(2)[None, :] == axis, v_hold, hold(t))  # noqa: E731
    ref = Reference("coupling", ref.position, ref.velocity, ref.acceleration, volt)
    res = simulate(stage, None, ref, float(knots[-1]), seed=seed)
    L = stage.travel_um
    xi = res.y_meas_um[::10, axis]
    xj = res.y_meas_um[::10, j] / L
    t = res.t_s[::10]
    kept = order
    while True:
        A = np.column_stack([L * xj ** p for p in range(1, kept + 1)] + [t, np.ones_like(t)])
        coef, *_ = np.linalg.lstsq(A, xi, rcond=None)
        r = A @ coef - xi
        if kept <= 1:
            break
        dof = max(A.shape[0] - A.shape[1], 1)
        cov = np.linalg.pinv(A.T @ A) * float(r @ r) / dof
        se = float(np.sqrt(max(cov[kept - 1, kept - 1], 0.0)))
        if abs(coef[kept - 1]) >= COUPLING_TERM_T * se:
            break
        kept -= 1
    rms = float(np.sqrt(np.mean(r ** 2)))
    return tuple(float(c) for c in coef[:kept]) + (0.0,) * (order - kept), rms


@dataclass(frozen=True)
class AxisDesign:
    """Everything identified and designed for one axis.

    Parameters
    ----------
    identification : IdentificationResult
    dynamics : DynamicsFit
        The fit at the middle operating voltage.
    dynamics_fits : tuple of DynamicsFit
    coupling : tuple of float
    coupling_fit_rms_um : float
    smc : SMCDesign
        None when its design was refused (:func:`design_study` with ``refused``).
    network_fit : object
        The offline network fit of ``G`` (weights ``W*``, ``delta_eps``).
    bound : object
        The stability conditions (:func:`~piezodesign.controllers.stability.check_design`).
    visited : tuple of ndarray
        The network inputs over every task.
    coupling_model : callable, optional
        The identified coupling ``C(x_j)`` (um).
    measured : dict, optional
        What the records run on the stage showed: ``hold``
        (:class:`~piezodesign.study.certify.HoldEstimates`) and ``kappa``
        (:func:`~piezodesign.study.certify.model_error_rate`).
    pd, pi : TuningResult
        The PD (the paper's comparator) and PI tuned on the identified axis for the same
        margins and sensitivity peak over the same uncertainty set
        (:func:`tune_comparators`); None when refused.
    """

    identification: object
    dynamics: object
    dynamics_fits: tuple
    coupling: tuple
    coupling_fit_rms_um: float
    smc: object
    network_fit: object
    bound: object
    visited: tuple
    pd: object = None
    pi: object = None
    coupling_model: object = None
    measured: dict = field(default_factory=dict)

    @property
    def gain(self):
        """The largest small-signal gain through the inverse, every loop of the axis is designed for
        (:func:`small_signal_gain` of :attr:`dynamics_fits`)."""
        return small_signal_gain(self.dynamics_fits)

    def corner_margins(self):
        """The smallest margins over the uncertainty set's corners of each designed loop.

        Returns
        -------
        dict
            ``{"SMC+RBF": {...}, "PD": {...}, "PI": {...}}``: the smallest gain margin (dB)
            and phase margin (deg), the largest sensitivity peak and pole radius, and the
            number of corners (a loop designed without a set has only the nominal).
        """
        out = {}
        for label, cm in (("SMC+RBF", getattr(self.smc, "corner_margins", None)),
                          ("PD", getattr(self.pd, "corner_margins", None)),
                          ("PI", getattr(self.pi, "corner_margins", None))):
            if cm is not None:
                out[label] = {**cm.worst.to_dict(), "n_corners": len(cm.corners)}
        return out


@dataclass(frozen=True)
class StudyDesign:
    """The identified models and designed controllers of both axes.

    Parameters
    ----------
    stage : Stage
    axes : tuple of AxisDesign
    spec : DesignSpec
    tasks : dict
        Task id -> :class:`~piezodesign.study.task_fit.TaskFit`: the paper's tasks as run on this
        stage (as written, or scaled into its reachable range); empty: the paper's as written.
    """

    stage: object
    axes: tuple
    spec: DesignSpec = field(default_factory=DesignSpec)
    tasks: dict = field(default_factory=dict)

    def reference(self, task):
        """The reference of ``task`` as run on this stage (:attr:`tasks`, else the paper's).

        Parameters
        ----------
        task : str
            An id of :data:`TASKS`.

        Returns
        -------
        Reference
        """
        if task in self.tasks:
            return self.tasks[task].reference
        return paper_reference(task)

    @property
    def reach_um(self):
        """Each axis' reachable range (um) the tasks were fitted into, or None without fitted tasks."""
        return next(iter(self.tasks.values())).reach_um if self.tasks else None

    @property
    def models(self):
        """The identified hysteresis model of each axis (tuple of PrandtlIshlinskii)."""
        return tuple(a.identification.model for a in self.axes)


def paper_reference(task, span_V=(0.0, 100.0)):
    """The paper's reference of ``task``, its open-loop voltages placed in the identification span.

    The Y drive of ``sine_y_driven`` (50 + 30 sin 10t V) and the Y hold of ``multisine`` (0 V)
    are written for 0-100 V; they are placed at the same share of ``span_V``
    (:func:`identification_span_V`), unchanged on the default stage.

    Parameters
    ----------
    task : str
        An id of :data:`TASKS`.
    span_V : (float, float), optional
        The identification span (V).

    Returns
    -------
    Reference

    Raises
    ------
    ConfigError
        For an unknown task.
    """
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; tasks are {', '.join(TASKS)}")
    if task == "sine_y_driven":
        return sine_with_y_drive(y_drive=(float(_in_span(span_V, 50.0)), 0.3 * (span_V[1] - span_V[0]), 10.0))
    if task == "multisine":
        return multisine(y_voltage_V=float(_in_span(span_V, 0.0)))
    return TASKS[task].reference()


def fit_study_tasks(stage, models):
    """The paper's tasks as they run on ``stage``: as written where its identified models reach them.

    Parameters
    ----------
    stage : Stage
        Only its amplifier range is read (:func:`identification_span_V`).
    models : tuple of two PrandtlIshlinskii
        The identified hysteresis models.

    Returns
    -------
    dict
        Task id -> :class:`~piezodesign.study.task_fit.TaskFit`.

    Raises
    ------
    DesignError
        When an axis reaches no range.
    """
    from piezodesign.study.task_fit import fit_tasks, reachable_range_um
    span = identification_span_V(stage)
    reach = reachable_range_um(models, span)
    return fit_tasks({t: (paper_reference(t, span), TASKS[t].duration_s) for t in TASKS}, reach)


def task_fits(stage, models, tasks=None, *, as_written=False):
    """The tasks as they run on ``stage`` for controllers with these identified ``models``.

    Parameters
    ----------
    stage : Stage
        Only its amplifier range is read.
    models : tuple of two PrandtlIshlinskii
        The identified hysteresis models (a study's, or a controller artefact's).
    tasks : sequence of str, optional
        Task ids (default all of :data:`TASKS`).
    as_written : bool, optional
        The paper's references as written (each checked against the reachable range) instead
        of fitted to it.

    Returns
    -------
    dict
        Task id -> :class:`~piezodesign.study.task_fit.TaskFit`.

    Raises
    ------
    UnreachableReferenceError
        With ``as_written``, for a reference the stage cannot reach (naming the task, the axis
        and the range).
    ConfigError
        For an unknown task.
    """
    from piezodesign.study.task_fit import TaskFit, check_reachable, reference_extent_um
    tasks = list(TASKS) if tasks is None else list(tasks)
    for t in tasks:
        paper_reference(t)   # an unknown task fails here, naming it
    fits = fit_study_tasks(stage, models)
    if not as_written:
        return {t: fits[t] for t in tasks}
    out = {}
    for t in tasks:
        ref = paper_reference(t, identification_span_V(stage))
        reach = fits[t].reach_um
        check_reachable(ref, TASKS[t].duration_s, reach, f"the paper's reference of task {t}")
        ext = reference_extent_um(ref, TASKS[t].duration_s)
        out[t] = TaskFit(t, ref, 1.0, (0.0, 0.0), ext, ext, reach)
    return out


def _visited(tasks, models):
    """Network inputs over every task: (x_d, xd_dot, xd_ddot, x_other) per axis; a
    voltage-driven other axis' position through its identified model."""
    t = np.arange(0.0, 2 * np.pi, 1e-3)
    out = [[], []]
    for fitted in tasks.values():
        ref = fitted.reference
        r, vo = ref.sample(t)
        for i in range(2):
            j = 1 - i
            other = r[:, j, 0].copy()
            if not np.all(np.isnan(vo[:, j])):   # voltage-driven: its position via the stage's gain
                h = models[j]
                other = h.evaluate(np.nan_to_num(vo[:, j]), dt=1e-3)
            out[i].append((r[:, i, 0], r[:, i, 1], r[:, i, 2], other))
    return out


#: The tracking band the operating set covers, a fraction of the identified resonance: what a
#: full-span sine at this frequency (bounded by the amplifier's slew) asks of the m and c inputs.
ENVELOPE_BAND_FRACTION = 0.1


def _envelope(stage, models, w_rad_s):
    """The network inputs the stage can be asked for, beside the tasks': ``(x_d, xd_dot, xd_ddot, x_other)``.

    Position: the travel cut to what both identified models reach over the amplifier range
    (:func:`~piezodesign.controllers.guard.reachable_range_um`), on both the own and the other
    axis.  Velocity: a sine over that whole span at :data:`ENVELOPE_BAND_FRACTION` of the
    resonance ``w_rad_s``, at most the amplifier's slew through the mean gain (span per volt);
    acceleration: that velocity times the band.  Without it the networks were fitted only where
    the paper's references go (1-107 um on the default stage): elsewhere every Gaussian is ~0,
    the feedforward of ``G ~ x_d`` vanishes and SMC+RBF tracked 6.7 um RMS where PI tracked 1.4.
    """
    from piezodesign.controllers.guard import reachable_range_um
    lo, hi = reachable_range_um(models, (stage.v_min_V, stage.v_max_V))
    lo, hi = max(lo, 0.0), min(hi, float(stage.travel_um))
    if not hi > lo:
        raise ConfigError(f"the identified models reach no position inside the travel [0, {stage.travel_um:g}] um"
                          f" over the amplifier range [{stage.v_min_V:g}, {stage.v_max_V:g}] V")
    w_b = ENVELOPE_BAND_FRACTION * float(w_rad_s)
    v = 0.5 * (hi - lo) * w_b
    slew = getattr(stage, "slew_V_per_s", None)
    if slew is not None and np.isfinite(slew) and slew > 0:
        v = min(v, float(slew) * (hi - lo) / (stage.v_max_V - stage.v_min_V))
    pos = np.array([lo, hi])
    return pos, np.array([-v, v]), np.array([-v * w_b, v * w_b]), pos


def tune_comparators(w_rad_s, zeta, gain, dt_s, delay_samples, spec, axis="x", resonance_filter="auto",
                     refused=None, rate_limit=None):
    """The PD and PI of one identified axis, for the spec's margins over its uncertainty set.

    PD: the largest ``kp`` (:func:`~piezodesign.controllers.tuning.best_pd`); PI: the
    largest ``ki`` (:func:`~piezodesign.controllers.tuning.tune_pi`); both with gain margin
    ``spec.gain_margin_dB``, phase margin ``spec.phase_margin_deg`` and sensitivity peak
    ``spec.max_sensitivity`` on the compensated axis ``gain w^2 / (s^2 + 2 zeta w s + w^2)``
    with the delay, and at every corner of ``spec.uncertainty``.

    Parameters
    ----------
    w_rad_s, zeta : float
        Identified natural frequency (rad/s) and damping ratio.
    gain : float
        Largest small-signal gain of the compensated axis.
    dt_s : float
        Control period (s).
    delay_samples : int
        Computation delay (periods).
    spec : DesignSpec
        The margins and the uncertainty set.
    axis : str, optional
        Axis name, for the controllers' names.
    resonance_filter : ResonanceFilter, None or "auto", optional
        The PI's filter on the error (None: none); by default (``"auto"``) the one
        :func:`~piezodesign.controllers.resonance.design_resonance_filter` measures best.
        The PD (the paper's comparator) has none.
    refused : dict, optional
        When given, a PD or PI the limits refuse is recorded there (:func:`design_study`) and
        returned as None, instead of raising.
    rate_limit : (float, float), optional
        The amplifier's ``(slew_V_per_s, half_range_V)``: the PD keeps its gain margin to the
        slew limit's describing-function locus too (:func:`~piezodesign.controllers.tuning.best_pd`).

    Returns
    -------
    (TuningResult, TuningResult)
        The PD and the PI, each with its margins at every corner (None: refused, with ``refused``).

    Raises
    ------
    DesignError
        When no PD or PI meets the limits at every corner (naming the corner), without ``refused``.
    """
    from piezodesign.controllers.tuning import best_pd, tune_pi
    corners = corner_axes(w_rad_s, zeta, gain, delay_samples, spec.uncertainty)
    G = corners[0].plant_tf()
    if isinstance(resonance_filter, str) and resonance_filter == "auto":
        resonance_filter, _ = design_resonance_filter(
            corners, dt_s, gain_margin_dB=spec.gain_margin_dB, phase_margin_deg=spec.phase_margin_deg,
            max_sensitivity=spec.max_sensitivity)
    pd = _refusable(refused, "PD", axis, lambda: best_pd(
        G, gain_margin_dB=spec.gain_margin_dB, phase_margin_deg=spec.phase_margin_deg,
        max_sensitivity=spec.max_sensitivity, dt_s=dt_s, delay_samples=delay_samples,
        name=f"PD_{axis}", corners=corners, rate_limit=rate_limit))
    pi = _refusable(refused, "PI", axis, lambda: tune_pi(
        G, gain_margin_dB=spec.gain_margin_dB, max_sensitivity=spec.max_sensitivity,
        phase_margin_min_deg=spec.phase_margin_deg, dt_s=dt_s, delay_samples=delay_samples,
        name=f"PI_{axis}", corners=corners, resonance_filter=resonance_filter))
    return pd, pi


def _rate_limit(stage):
    """The amplifier's ``(slew_V_per_s, half_range_V)``, or None without a finite slew limit."""
    slew = getattr(stage, "slew_V_per_s", None)
    if slew is None or not np.isfinite(slew):
        return None
    return float(slew), 0.5 * float(stage.v_max_V - stage.v_min_V)


def _refusable(refused, label, axis, design):
    """``design()``; with ``refused`` (a dict) a DesignError is recorded there under ``label``
    (``{"axis": ..., "error": ...}``, the first axis refused) and None returned."""
    try:
        return design()
    except DesignError as exc:
        if refused is None:
            raise
        refused.setdefault(label, {"axis": axis, "error": str(exc)})
        return None


def small_signal_gain(fits):
    """The largest small-signal gain through the inverse over the dynamics fits (at least 1): the
    gain every loop of the axis is designed for.

    Parameters
    ----------
    fits : sequence of DynamicsFit

    Returns
    -------
    float
    """
    return max([1.0] + [f.gain for f in fits])


#: The band of the identification chirps (Hz): 10 Hz to this, or 0.4 of the sample rate below 5 kHz.
CHIRP_BAND_HZ = (10.0, 2000.0)
#: Their amplitude (V): within a 1e4 V/s slew limit up to 2 kHz.
CHIRP_AMPLITUDE_V = 0.5


def _check_dynamics_fits(fits, stage, model, hold, axis):
    """The plausible dynamics fits (:func:`_plausible`, after the longer settle of :data:`SETTLE_S`) when they
    are most of them; else refuse, naming the chirp, the fit and the disturbance.

    (Above the band is not a failure: a 2 kHz resonance chirped up to 2 kHz fits to 0.1 %.)
    """
    f1 = min(CHIRP_BAND_HZ[1], 0.4 / stage.control_period_s)
    bad = [f for f in fits if not _plausible(f)]
    if len(bad) < len(fits) / 2:      # most operating points identified the resonance: keep those
        return tuple(f for f in fits if _plausible(f))
    span = identification_span_V(stage)
    loop = _in_span(span, np.r_[np.linspace(0, 100, 200), np.linspace(100, 0, 200)])
    slope = float(np.ptp(model.evaluate(loop, state=model.initial_state(span[0], "falling")))) / (span[1] - span[0])
    amp_V = CHIRP_AMPLITUDE_V
    f = bad[0]
    raise DesignError(
        f"axis {axis}: the dynamics identification failed: the chirps ({amp_V:.3g} V, {CHIRP_BAND_HZ[0]:g}-{f1:g} Hz)"
        f" fitted f_n {f.natural_freq_Hz:.4g} Hz, damping ratio {f.damping_ratio:.3g}, gain {f.gain:.3g}"
        f" (output error {f.fit_rms_pct:.2f} %);"
        f" the chirp's response is about {amp_V * slope:.3g} um against a disturbance of"
        f" {hold.perturbation_um:.3g} um and noise {hold.noise_rms_um:.3g} um RMS on the hold record: the design"
        f" needs an underdamped resonance above {CHIRP_BAND_HZ[0]:g} Hz and a disturbance well below the"
        f" chirp's response (a tenth of it or less)")


def design_study(stage, spec=None, *, refused=None):
    """Identify and design both axes of ``stage`` (the paper's pipeline, steps 1-3).

    Every model the design uses is identified on the stage: hysteresis, linear dynamics,
    small-signal gain through the inverse, and the coupling; the sensor noise, creep and
    perturbation come from a hold record (:func:`~piezodesign.study.certify.hold_record_estimates`).
    The stage's own parameters are never read, except its control period, delay, travel
    and amplifier range, which a user knows.

    Parameters
    ----------
    stage : Stage
    spec : DesignSpec, optional
    refused : dict, optional
        When given, a controller design the limits refuse (a DesignError of the SMC+RBF, PD or
        PI design) is recorded there, ``label -> {"axis", "error"}``, and that axis' design is
        None (``AxisDesign.smc``, ``.pd`` or ``.pi``), instead of raising: what could be
        designed is still returned.  A refused identification still raises.

    Returns
    -------
    StudyDesign
    """
    spec = DesignSpec() if spec is None else spec
    axes = []
    dt = stage.control_period_s
    from piezodesign.study.certify import hold_record_estimates, hold_settle_s, model_error_rate
    idents = [identify_hysteresis_on_stage(stage, i, n_operators=spec.n_operators, seed=spec.seed + 1 + i)
              for i in range(2)]
    tasks = fit_study_tasks(stage, tuple(d.model for d in idents))
    vis_all = _visited(tasks, [d.model for d in idents])
    span = identification_span_V(stage)
    for i in range(2):
        ident = idents[i]
        hold = hold_record_estimates(stage, i, hold_V=float(_in_span(span, 50.0)) if span[0] >= 0 else 0.5 * span[1],
                                     seed=spec.seed + 40 + i)
        fits = identify_dynamics_on_stage(stage, ident.model, i, seed=spec.seed + 3 + 10 * i)
        fits = _check_dynamics_fits(fits, stage, ident.model, hold, "xy"[i])
        dyn = fits[len(fits) // 2]
        gain = small_signal_gain(fits)
        coup, coup_rms = identify_coupling_on_stage(stage, i, seed=spec.seed + 30 + i)
        w = 2 * np.pi * dyn.natural_freq_Hz
        zeta = dyn.damping_ratio
        # the perturbation and its rate judged once the step's ringing has decayed (the first record, read
        # before the resonance is known, kept the ringing: 702 um/s of P rate on slow_light_50k)
        hold = hold_record_estimates(stage, i, hold_V=float(_in_span(span, 50.0)) if span[0] >= 0 else 0.5 * span[1],
                                     seed=spec.seed + 40 + i, settle_s=hold_settle_s(w, zeta))
        sigma_v = hold.noise_rms_um * np.sqrt(2.0) / dt * np.sqrt(0.5)
        op = OperatingSet.from_references(vis_all[i] + [_envelope(stage, [d.model for d in idents], w)],
                                          lam=0.1 * w, velocity_noise_um_per_s=sigma_v)
        nets = op.networks(spec.n_centres)
        L = stage.travel_um
        coupling = lambda x, c=coup: L * sum(a * (np.asarray(x) / L) ** (p + 1) for p, a in enumerate(c))  # noqa: E731
        fit = estimate_delta_eps(nets, identified_G(w, zeta, coupling))
        loop = _in_span(span, np.r_[np.linspace(0, 100, 500), np.linspace(100, 0, 500)])
        out_range = float(np.ptp(ident.model.evaluate(loop, state=ident.model.initial_state(0.0, "falling"))))
        # the creep a step leaves, over the output range, for every decade of the longest task after the
        # hold record's first judged sample (one decade left short_bipolar's y axis at 0.61 um of |P| against 0.41)
        creep_um = hold.creep_per_decade * out_range * creep_decades(max(t.duration_s for t in TASKS.values()))
        P = estimate_perturbation(ident.holdout_max_pct, out_range, hold.perturbation_um, creep_um)
        corners = corner_axes(w, zeta, gain, stage.delay_samples, spec.uncertainty)
        filt, filt_measured = design_resonance_filter(
            corners, dt, gain_margin_dB=spec.gain_margin_dB, phase_margin_deg=spec.phase_margin_deg,
            max_sensitivity=spec.max_sensitivity)
        d = _refusable(refused, "SMC+RBF", "xy"[i], lambda: design_smc(
            w, zeta, dt, stage.delay_samples, op, P.total_um + fit.delta_eps_um,
            n_centres=spec.n_centres, bias_share=spec.bias_share,
            eta2_factor=spec.eta2_factor, gm_min_dB=spec.gain_margin_dB,
            pm_min_deg=spec.phase_margin_deg, ms_max=spec.max_sensitivity,
            uncertainty=spec.uncertainty, sigma_mod_per_s=spec.sigma_mod_per_s,
            v_range_V=(stage.v_min_V, stage.v_max_V), gain=gain, resonance_filter=filt,
            error_spec_um=spec.error_spec_um if spec.error_spec_um is not None else 0.01 * stage.travel_um,
            travel_um=stage.travel_um))
        visited = tuple(np.concatenate([v[k] for v in vis_all[i]]) for k in (2, 1, 0, 3))
        layer, bound = None, None
        if d is not None:          # None: refused, recorded in `refused`
            d = dataclasses.replace(d, mapping={**d.mapping, "resonance_filter_measured": "; ".join(
                f"{name}: ki {k:.4g} 1/s" for name, k in filt_measured)})
            layer = d.layer
            overrides = {k: getattr(spec, k) for k in ("eta2_um", "lambda_per_s", "eta1_s")
                         if getattr(spec, k) is not None}
            if overrides:   # the margins of the gains in use, not of those they replace
                from piezodesign.controllers.certificate import loop_norms
                g = d.gains.with_options(**overrides)
                n = loop_norms(g, w_rad_s=w, zeta=zeta, dt_s=dt, delay_samples=stage.delay_samples, gain=gain)
                d = dataclasses.replace(d, gains=g, gain_margin_dB=n.gain_margin_dB,
                                        phase_margin_deg=n.phase_margin_deg, max_pole_radius=n.max_pole_radius)
            bound = check_design(d.gains, P, fit.delta_eps_um, visited, w_rad_s=w, zeta=zeta, dt_s=dt,
                                 delay_samples=stage.delay_samples, axis="xy"[i], gain=gain)
        pd, pi = tune_comparators(w, zeta, gain, dt, stage.delay_samples, spec, "xy"[i],
                                  resonance_filter=filt, refused=refused, rate_limit=_rate_limit(stage))
        axes.append(AxisDesign(ident, dyn, fits, coup, coup_rms, d, fit, bound, visited, pd, pi, coupling,
                               {"hold": hold, "kappa": model_error_rate(ident), "layer": layer}))
    # the coupling sub-networks read the other axis' measured position through the low-pass the
    # comparators' coupling compensation reads (a fraction of the lowest resonance over both axes'
    # corners): fed raw, an open-loop axis' ringing went into the other's command
    if all(a.smc is not None for a in axes):      # else SMC+RBF is refused (``refused``)
        cf = coupling_filter([c for a in axes for c, _ in a.smc.corner_margins.corners])
        axes = [dataclasses.replace(a, smc=dataclasses.replace(
            a.smc, gains=a.smc.gains.with_options(coupling_filter=cf),
            mapping={**a.smc.mapping, "coupling_filter": cf.describe() + " on the other axis' position,"
                     " the coupling sub-network's input (as the comparators' coupling compensation)"}))
            for a in axes]
    return StudyDesign(stage, tuple(axes), spec, tasks)


#: New controllers of the comparison for a study, by label (:data:`CONTROLLERS`): the
#: registry's :func:`~piezodesign.study.registry.build`.
controllers_of = registry.build


def run_task(stage, controller, task, seed=0, *, duration_s=None, settle_s=None, reference=None, approach_V=None):
    """Run one task on ``stage``.

    Parameters
    ----------
    stage : Stage
    controller : Controller
    task : str
        An id of :data:`TASKS`.
    seed : int
    duration_s, settle_s : float, optional
        Run length and unmeasured start (default the task's own).
    reference : Reference, optional
        The reference to run (a study's :meth:`StudyDesign.reference`); default the paper's.
    approach_V : (float, float), optional
        Where the stage and the inverse start from (:func:`~piezodesign.stage.simulate.simulate`).

    Returns
    -------
    result : SimulationResult
    metrics : dict
        Per axis, measured after the task's settle time.

    Raises
    ------
    ConfigError
        For an unknown task.
    """
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; tasks are {', '.join(TASKS)}")
    t = TASKS[task]
    ref = paper_reference(task) if reference is None else reference
    res = simulate(stage, controller, ref, t.duration_s if duration_s is None else duration_s, seed=seed,
                   approach_V=approach_V)
    return res, res.metrics(t.settle_s if settle_s is None else settle_s)


def _closest_to_bound(entry):
    """Measured error over its bound; infinite without a bound or a measurement (None): the worst."""
    m, b = entry["measured_max_error_um"], entry["error_bound_um"]
    return float("inf") if m is None or b is None else m / max(b, 1e-300)


@dataclass(frozen=True)
class Validation:
    """Every stability condition of a study's SMC+RBF design, and the Lyapunov check.

    Parameters
    ----------
    study : StudyDesign
    task : str
    lyapunov : tuple of (axis name, LyapunovCheck)
    metrics : dict
    certificate : dict, optional
        ``task -> axis name -> entry`` (:func:`~piezodesign.study.certify.judge_entry`):
        the certificate's bounds beside what each run measured and observed.
    scenarios : dict, optional
        ``scenario -> axis name -> entry`` (:func:`~piezodesign.study.scenarios.run_scenario`):
        the band and Lyapunov checks on a reaching phase and a disturbance step.
    """

    study: StudyDesign
    task: str
    lyapunov: tuple          # (axis name, LyapunovCheck) for each controlled axis
    metrics: dict
    certificate: dict = field(default_factory=dict)

    scenarios: dict = field(default_factory=dict)

    @property
    def ok(self):
        """True when every condition and check holds, False when one fails, None when none
        fails but one was not judged (a check with nothing to judge never counts as holding).
        The Lyapunov check of an axis is judged on every run that has samples outside its
        boundary (the task's and the scenarios'): it is not judged only when none has."""
        from piezodesign.controllers.stability import combine_ok
        return combine_ok([a.bound.ok for a in self.study.axes]
                          + [v["ok"] for v in self.lyapunov_verdicts().values()]
                          + [e["ok"] for per in self.certificate.values() for e in per.values()]
                          + [e["band"]["ok"] for per in self.scenarios.values() for e in per.values()])

    def lyapunov_verdicts(self):
        """Per axis, the Lyapunov check over every run: samples judged on each, and the verdict.

        Returns
        -------
        dict
            ``axis -> {"ok", "n_judged", "n_increasing", "runs": {run: samples judged}}``;
            ``ok`` is None when no run had a sample to judge.
        """
        from piezodesign.controllers.stability import combine_ok
        runs = {}
        for n, c in self.lyapunov:
            runs.setdefault(n, {})[f"task {self.task}"] = (c.n_judged, c.n_increasing, c.ok)
        for sc, per in self.scenarios.items():
            for n, e in per.items():
                ly = e["lyapunov"]
                runs.setdefault(n, {})[sc] = (ly["n_judged"], ly.get("n_increasing") or 0, ly["ok"])
        return {n: {"ok": combine_ok([ok for _, _, ok in r.values() if ok is not None]
                                     if any(ok is not None for _, _, ok in r.values()) else []),
                    "n_judged": int(sum(k for k, _, _ in r.values())),
                    "n_increasing": int(sum(k for _, k, _ in r.values())),
                    "runs": {run: k for run, (k, _, _) in r.items()}} for n, r in runs.items()}

    def certificate_by_axis(self):
        """Per axis: the entry of the task where the measured error comes closest to its bound,
        with every task's entry under ``tasks`` and ``ok`` over all of them.

        Returns
        -------
        dict
        """
        from piezodesign.controllers.stability import combine_ok
        out = {}
        for name in "xy":
            per = {t: e[name] for t, e in self.certificate.items() if name in e}
            if not per:
                continue
            worst = max(per.values(), key=_closest_to_bound)
            out[name] = {**{k: v for k, v in worst.items() if k not in ("conditions", "parts")},
                         "ok": combine_ok(e["ok"] for e in per.values()), "tasks": per,
                         "samples_judged": self.samples_judged(name)}
        return out

    def samples_judged(self, axis):
        """How many samples each check judged on one axis, per run.

        Parameters
        ----------
        axis : str
            ``"x"`` or ``"y"``.

        Returns
        -------
        dict
            ``{"certificate": {task: n}, "lyapunov": {run: n}, "band": {scenario: n}}``.
        """
        lv = self.lyapunov_verdicts().get(axis, {"runs": {}})
        return {"certificate": {t: e[axis]["n_judged"] for t, e in self.certificate.items() if axis in e},
                "lyapunov": dict(lv["runs"]),
                "band": {sc: per[axis]["band"]["n_judged"] for sc, per in self.scenarios.items() if axis in per}}

    def not_judged(self):
        """Names of the checks that had nothing to judge.

        Returns
        -------
        list of str
        """
        return ([f"{n}: stability conditions" for n, a in zip("xy", self.study.axes) if a.bound.ok is None]
                + [f"{n}: Lyapunov function of the sampled loop" for n, v in self.lyapunov_verdicts().items()
                   if v["ok"] is None]
                + [f"{n}: certificate on {t}" for t, per in self.certificate.items() for n, e in per.items()
                   if e["ok"] is None]
                + [f"{n}: band on {sc}" for sc, per in self.scenarios.items() for n, e in per.items()
                   if e["band"]["ok"] is None])

    def to_dict(self):
        """The validation as plain JSON values.

        Returns
        -------
        dict
        """
        axes = {}
        for name, a in zip("xy", self.study.axes):
            axes[name] = {
                "identified": {
                    "hysteresis_holdout_rms_pct": a.identification.holdout_rms_pct,
                    "hysteresis_holdout_max_pct": a.identification.holdout_max_pct,
                    "natural_freq_Hz": a.dynamics.natural_freq_Hz,
                    "damping_ratio": a.dynamics.damping_ratio,
                    "small_signal_gains": [f.gain for f in a.dynamics_fits],
                    "coupling": list(a.coupling),
                },
                "gains": {"lambda_per_s": a.smc.gains.lambda_per_s, "eta1_s": a.smc.gains.eta1_s,
                          "eta2_um": a.smc.gains.eta2_um, "K": list(a.smc.gains.K),
                          "gamma_bias": a.smc.gains.gamma_bias,
                          "boundary_layer_um_per_s": a.smc.gains.boundary_layer_um_per_s},
                "bound": a.bound.to_dict(),
                "corner_margins": a.corner_margins(),
                "boundary_layer": boundary_layer_choice(a),
            }
        return {"ok": self.ok, "task": self.task, "axes": axes,
                "lyapunov": {n: c.to_dict() for n, c in self.lyapunov}, "metrics": self.metrics,
                "lyapunov_judged": self.lyapunov_verdicts(), "scenarios": self.scenarios,
                "certificate": self.certificate_by_axis(),
                "references": {t: f.to_dict() for t, f in self.study.tasks.items()}}


def boundary_layer_choice(axis):
    """How the boundary layer of an axis' validated gains was chosen, and what it means in um of error.

    Parameters
    ----------
    axis : AxisDesign

    Returns
    -------
    dict
        ``phi_um_per_s`` and ``phi_over_lambda_um`` of the gains validated (the error at which
        the switching term saturates on the surface), the design's ``source`` ("error
        specification" or "designed"), ``error_spec_um``, ``smallest_error_spec_um`` the sampled
        loop allows and ``reason``; ``source`` is "gains validated" when the validated gains
        carry another layer than the design chose (an override or an artefact).
    """
    g = axis.smc.gains
    phi = g.boundary_layer_um_per_s
    layer = dict((axis.measured or {}).get("layer") or {})
    out = {"phi_um_per_s": phi, "phi_over_lambda_um": phi / g.lambda_per_s if g.lambda_per_s > 0 else None,
           "source": layer.get("source"), "error_spec_um": layer.get("error_spec_um"),
           "smallest_error_spec_um": layer.get("smallest_error_spec_um"), "reason": layer.get("reason")}
    designed = layer.get("phi_um_per_s")
    if designed is not None and abs(designed - phi) > 1e-9 * max(abs(phi), 1.0):
        out["source"] = "gains validated"
        out["reason"] = (f"the gains validated carry phi = {phi:.4g} um/s, not the designed {designed:.4g} um/s;"
                         f" the design's choice: {layer.get('reason')}")
    return out


def validate_study(study, task="circle", certify_tasks=None, scenarios=True, runs=None):
    """Check the design's conditions, the Lyapunov function along one simulated task and the
    scenarios, and the certificate on every task of ``certify_tasks`` beside what each run shows.

    Parameters
    ----------
    study : StudyDesign
    task : str
        The task of the Lyapunov check.
    certify_tasks : sequence of str, optional
        Tasks the certificate is judged on (default: ``task`` alone; empty: none).
    scenarios : bool, optional
        Also run :data:`~piezodesign.study.scenarios.SCENARIOS` (a reaching phase from an
        offset, a disturbance step): the Lyapunov and band checks judge samples there.
    runs : dict, optional
        ``task -> (SimulationResult, metrics)`` of SMC+RBF already run on the study's reference
        with the study's seed (:func:`run_task`, as :func:`compare` runs it): reused, not run again,
        where the validation starts the stage as they did (on a span reaching below 0 V it starts
        the stage and the inverse at the span's low end,
        :func:`~piezodesign.study.certify.validation_approach_V`, and runs its own).

    Returns
    -------
    Validation
    """
    from piezodesign.study.certify import certify_study, diverged_entry, judge_entry, observe, validation_approach_V
    from piezodesign.study.scenarios import SCENARIOS, axis_lyapunov_check, run_scenario
    c = controllers_of(study, ["SMC+RBF"])["SMC+RBF"]
    certify_tasks = [task] if certify_tasks is None else list(certify_tasks)
    certs = certify_study(study, certify_tasks)
    approach = validation_approach_V(study)
    # runs made from another start are not the validation's: reused only where the start is the same
    certificate, given, runs = {}, dict(runs or {}) if approach is None else {}, {}
    for t in certify_tasks:
        try:
            runs[t] = given[t] if t in given else run_task(study.stage, c, t, seed=study.spec.seed,
                                                           reference=study.reference(t), approach_V=approach)
        except SimulationError as err:     # divergence: the consequence of a failed condition
            certificate[t] = {n: diverged_entry(ce, str(err)) for n, ce in certs[t].items()}
            continue
        certificate[t] = {n: judge_entry(ce, observe(study, runs[t][0], "xy".index(n), TASKS[t].settle_s))
                          for n, ce in certs[t].items()}
    runs = {**given, **runs}
    res, metrics = runs[task] if task in runs else run_task(study.stage, c, task, seed=study.spec.seed,
                                                            reference=study.reference(task), approach_V=approach)
    band = certs[task] if task in certs else certify_study(study, [task])[task]
    checks = []
    for i, name in enumerate("xy"):
        if res.controlled[i]:
            checks.append((name, axis_lyapunov_check(study, res, i, band[name], settle_s=TASKS[task].settle_s)))
    sc = {s.name: run_scenario(study, controllers_of(study, ["SMC+RBF"])["SMC+RBF"], s, seed=study.spec.seed)
          for s in (SCENARIOS if scenarios else ())}
    return Validation(study, task, tuple(checks), metrics, certificate, sc)


@dataclass(frozen=True)
class Comparison:
    """Every controller on every task: the runs and their metrics.

    Parameters
    ----------
    rows : tuple of (controller, task, axis, metrics dict)
    results : dict
        ``(controller, task) -> SimulationResult``.
    """

    rows: tuple      # (controller, task, axis, metrics dict)
    results: dict    # (controller, task) -> SimulationResult

    def table(self):
        """Plain-text table: RMS and max error, chattering, largest voltage step.

        Returns
        -------
        str
        """
        head = (f"{'controller':22s} {'task':14s} {'axis':4s} {'RMS um':>9s} {'max um':>9s}"
                f" {'chatter V/s':>12s} {'max dV V':>9s}")
        lines = [head, "-" * len(head)]
        for c, t, ax, m in self.rows:
            lines.append(f"{c:22s} {t:14s} {ax:4s} {m['rms_um']:9.4g} {m['max_um']:9.4g}"
                         f" {m['chatter_v_per_s']:12.4g} {m['max_dv_V']:9.4g}")
        return "\n".join(lines)

    def metric(self, controller, task, axis="x", key="rms_um"):
        """One metric of one run.

        Parameters
        ----------
        controller, task, axis, key : str

        Returns
        -------
        float

        Raises
        ------
        KeyError
            When that run is not in the comparison.
        """
        for c, t, ax, m in self.rows:
            if (c, t, ax) == (controller, task, axis):
                return m[key]
        raise KeyError((controller, task, axis))


def compare(study, tasks=None, names=CONTROLLERS, seed=0):
    """Run every controller in ``names`` on every task.

    Parameters
    ----------
    study : StudyDesign
    tasks : sequence of str, optional
        Ids of :data:`TASKS` (default all).
    names : sequence of str
        Controller labels (default :data:`CONTROLLERS`).
    seed : int

    Returns
    -------
    Comparison
    """
    tasks = list(TASKS) if tasks is None else list(tasks)
    ctrls = controllers_of(study, names)
    rows, results = [], {}
    for name in names:
        for task in tasks:
            res, metrics = run_task(study.stage, ctrls[name], task, seed=seed, reference=study.reference(task))
            results[name, task] = res
            rows.extend((name, task, ax, m) for ax, m in metrics.items())
    return Comparison(tuple(rows), results)

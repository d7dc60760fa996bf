"""The report's numbers: the paper's study run once, one function per step, collected into the metrics.

:func:`compute_report` is the sequence of steps; each step returns its part of the metrics
(plain dicts of numbers and strings, the layout of ``reports/metrics_schema.md``) and,
where a page draws it, the runs or records behind the figure.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezodesign import __version__
from piezodesign.errors import ConfigError, SimulationError
from piezodesign.io import files as fileio
from piezodesign.study.registry import LABELS as CONTROLLERS
from piezodesign.study.report.claims import FEEDFORWARD, THRESHOLDS
from piezodesign.study.report.numbers import finite_or_none
from piezodesign.study.report.progress import Progress

__all__ = ["SCHEMA", "REPORT_TITLE", "ReportData", "compute_report", "dbo_identification", "source_date",
           "FIG3_KI_PER_S", "FIG3_DURATION_S", "FIG3_SETTLE_S", "unseen_runs", "corner_margins", "refusals",
           "LINEAR_OP_UM"]

#: Identifier of the metrics file layout (``metrics["schema"]``); see ``reports/metrics_schema.md``.
SCHEMA = "piezodesign.study.report.metrics/1"
#: The report's title (``metrics["report"]["title"]``).
REPORT_TITLE = "Robust control of a 2-axis piezo stage: the paper's experiments in simulation"
#: Fig. 3: a simple closed loop, an integral correction on a straight-line inverse.
FIG3_KI_PER_S, FIG3_DURATION_S, FIG3_SETTLE_S = 100.0, 0.5 + 2 * np.pi, 0.5
#: The operating point of the linearised coupled model (um, both axes): the references' centre.
LINEAR_OP_UM = (40.0, 40.0)


def source_date():
    """``SOURCE_DATE_EPOCH`` as an aware UTC datetime, or None when it is not set.

    Returns
    -------
    datetime.datetime or None

    Raises
    ------
    ConfigError
        When ``SOURCE_DATE_EPOCH`` is set but not an integer number of seconds.
    """
    raw = os.environ.get("SOURCE_DATE_EPOCH")
    if raw is None or raw == "":
        return None
    try:
        return datetime.datetime.fromtimestamp(int(raw), tz=datetime.timezone.utc)
    except (ValueError, OverflowError, OSError):
        raise ConfigError(f"SOURCE_DATE_EPOCH must be an integer number of seconds, got {raw!r}") from None


@dataclass
class ReportData:
    """Everything one run of the study computed: the metrics and the runs behind the figures.

    Parameters
    ----------
    metrics : dict
        Every number of the report (plain JSON values).
    study : StudyDesign
        The identified models and designed controllers.
    results : dict
        ``(controller label, task) -> SimulationResult`` of every closed-loop run drawn.
    extra : dict
        Other records the pages draw (identification records, linear models, Fig. 3 runs).
    timings : list of (step label, seconds)
    """

    metrics: dict
    study: object
    results: dict
    extra: dict = field(default_factory=dict)
    timings: list = field(default_factory=list)


# ---------------------------------------------------------------- small helpers of the steps
def _stage_dict(stage, source):
    axes = {}
    for name, a in zip("xy", stage.axes):
        h = a.hysteresis
        axes[name] = {
            "mass_kg": a.mass_kg, "damping_N_s_per_m": a.damping_N_s_per_m,
            "stiffness_N_per_m": a.stiffness_N_per_m, "natural_freq_Hz": a.natural_freq_Hz,
            "damping_ratio": a.damping_ratio,
            "hysteresis": {"kind": h.kind, "n_operators": int(h.n_operators),
                           "n_deadzones": int(h.deadzone_thresholds.size),
                           "rate_gain_s_per_V": h.rate_gain_s_per_V},
        }
    return {
        "source": source,
        "control_period_s": stage.control_period_s, "travel_um": stage.travel_um,
        "coupling": [list(r) for r in stage.coupling],
        "creep_pct_per_decade": stage.creep_pct_per_decade,
        "creep_time_constants_s": list(stage.creep_time_constants_s),
        "perturbation_um": list(stage.perturbation_um),
        "perturbation_freq_Hz": list(stage.perturbation_freq_Hz),
        "noise_rms_um": stage.noise_rms_um, "delay_samples": int(stage.delay_samples),
        "v_min_V": stage.v_min_V, "v_max_V": stage.v_max_V, "slew_V_per_s": stage.slew_V_per_s,
        "axes": axes,
        "notes": {str(k): str(v) for k, v in sorted(stage.notes.items())},
    }


def _poles(sys_):
    import control
    p = np.sort_complex(np.asarray(control.poles(sys_), complex))
    return [[float(z.real), float(z.imag)] for z in p]


def _fit_record(res):
    """``(t_s, v, y, y_model, split_s)`` over the training then the holdout record the fit
    compared (lag-aligned, exclusions left out): what Figs. 9-10 draw."""
    train, hold = res.train, res.holdout
    v = np.concatenate([train.input, hold.input])
    y = np.concatenate([train.output, hold.output])
    y_model = np.concatenate([res.prediction("train"), res.prediction("holdout")])
    rate = train.sample_rate_Hz
    return np.arange(v.size) / rate, v, y, y_model, len(train.input) / rate


def _training_rms_pct(res):
    """The training RMS error recomputed from the carried record (% of its output range)."""
    error = res.prediction("train") - res.train.output
    return float(100 * np.sqrt(np.mean(error ** 2)) / np.ptp(res.train.output))


def _ident_dict(res):
    model = res.model
    return {"kind": model.kind, "n_operators": int(model.n_operators),
            "n_deadzones": int(model.deadzone_thresholds.size), "rate_gain_s_per_V": model.rate_gain_s_per_V, "lag_samples": int(res.lag_samples),
            "initial_history": res.initial_history, "train_rms_pct": res.train_rms_pct,
            "train_max_pct": res.train_max_pct, "holdout_rms_pct": res.holdout_rms_pct,
            "holdout_max_pct": res.holdout_max_pct, "n_train": int(res.n_train),
            "lags_searched": [int(k) for k in res.lags_searched],
            "n_holdout": int(res.n_holdout), "solver": res.solver, "solver_status": str(res.solver_status)}


def _run_dict(res, settle_s, stage, metrics, window_s):
    """Per axis: the simulator's metrics plus the voltage range, saturation and bursts."""
    measured = res.t_s >= settle_s
    dt_s = float(res.t_s[1] - res.t_s[0])
    window = max(int(round(window_s / dt_s)), 1)
    out = {}
    for i, name in enumerate("xy"):
        if name not in metrics:
            continue
        axis_metrics = dict(metrics[name])
        v_cmd = res.v_cmd_V[measured, i]
        v_applied = res.v_applied_V[measured, i]
        tol = 1e-9 * max(1.0, abs(stage.v_max_V), abs(stage.v_min_V))
        error = res.error_um[measured, i]
        n_used = error.size // window * window
        window_rms = (np.sqrt(np.mean(error[:n_used].reshape(-1, window) ** 2, axis=1)) if n_used
                      else np.zeros(1))
        median = float(np.median(window_rms))
        span = float(np.ptp(res.ref_um[measured, i, 0]))
        level = max(THRESHOLDS["burst_window_factor"] * median, THRESHOLDS["burst_min_pct_of_range"] / 100 * span)
        axis_metrics.update({
            "v_cmd_min_V": float(np.min(v_cmd)), "v_cmd_max_V": float(np.max(v_cmd)),
            "saturated_fraction": float(np.mean((v_applied <= stage.v_min_V + tol)
                                                | (v_applied >= stage.v_max_V - tol))),
            "reference_range_um": span,
            "crest_factor": (float(axis_metrics["max_um"] / axis_metrics["rms_um"])
                             if axis_metrics["rms_um"] > 0 else 0.0),
            "burst_fraction": float(np.mean(window_rms > level)) if level > 0 else 0.0,
        })
        out[name] = axis_metrics
    return out


def dbo_identification(dbo_dir=None):
    """Identify the classical and asymmetric models on the measured DBO data, as
    ``scripts/identify_dbo.py`` does.

    Parameters
    ----------
    dbo_dir : path-like or False, optional
        The data folder; None: :func:`piezodesign.io.data.default_dbo_dir`; False: skip.

    Returns
    -------
    metrics : dict
        The fits' figures; when the data are not there it says so (``available`` false,
        ``skipped`` the reason) instead of raising.
    record : tuple or None
        ``(t_s, v, y, y_model, split_s)`` of the asymmetric fit, for the page's figure.
    """
    from piezodesign.hysteresis.identification import fit_hysteresis
    from piezodesign.io.data import DBO_HOLDOUT_START, DBO_TRAIN_ROWS, dbo_split, default_dbo_dir, load_dbo
    if dbo_dir is False:
        return {"available": False, "skipped": "skipped on request (no measured data used)"}, None
    folder = default_dbo_dir() if dbo_dir is None else Path(dbo_dir)
    if folder is None or not (Path(folder) / "Model_Vi_Do.dat").is_file():
        looked = str(folder) if folder is not None else "PIEZODESIGN_DBO_DIR and ../shared/data/dbo"
        return {"available": False,
                "skipped": f"the DBO data folder was not found (looked in {looked}): this section is skipped"}, None
    data = load_dbo(folder)["model"]
    train, hold = dbo_split(data)
    dbo = {"available": True, "source": str(data.source), "sample_rate_Hz": data.sample_rate_Hz,
           "train_rows": list(DBO_TRAIN_ROWS), "holdout_start_row": DBO_HOLDOUT_START, "n_samples": len(data)}
    fits = {}
    for kind in ("classical", "asymmetric"):
        fits[kind] = fit_hysteresis(train, hold, kind=kind, lag_samples=None)
        dbo[kind] = _ident_dict(fits[kind])
    return dbo, _fit_record(fits["asymmetric"])


# ---------------------------------------------------------------- the steps
def _ordered_tasks(tasks):
    """The requested task ids in report order; ConfigError for an unknown one or none."""
    from piezodesign.study.experiments import TASKS
    all_tasks = list(TASKS)
    tasks = all_tasks if tasks is None else list(dict.fromkeys(tasks))
    bad = [t for t in tasks if t not in TASKS]
    if bad or not tasks:
        raise ConfigError(f"unknown task {bad[0]!r}; tasks are {', '.join(all_tasks)}" if bad
                          else "give at least one task")
    return [t for t in all_tasks if t in tasks]


def _report_header(config, source, tasks, spec):
    date = source_date()
    return {"title": REPORT_TITLE, "config": None if config is None else str(config), "stage_source": source,
            "package_version": __version__, "creation_date": None if date is None else date.isoformat(),
            "tasks": tasks, "controllers": list(CONTROLLERS) + [FEEDFORWARD],
            "design_spec": dataclasses.asdict(spec)}


def identification_on_stage(stage, spec, study):
    """The identification figures of both axes on the simulated stage, and the records Figs. 9-10 draw.

    Parameters
    ----------
    stage : Stage
    spec : DesignSpec
    study : StudyDesign

    Returns
    -------
    metrics : dict
        Per axis: the fit's figures, the identified dynamics and coupling beside the true ones.
    records : dict
        Per axis, ``(t_s, v, y, y_model, split_s)``.
    """
    metrics, records = {}, {}
    for i, name in enumerate("xy"):
        axis = study.axes[i]
        fit = axis.identification
        records[name] = _fit_record(fit)
        rms_check = _training_rms_pct(fit)
        entry = _ident_dict(fit)
        entry.update({
            "holdout_initial_history": fit.holdout_initial_history,
            "record_matches_fit": bool(abs(rms_check - fit.train_rms_pct) <= 1e-6 * max(1.0, fit.train_rms_pct)),
            "output_range_um": float(np.ptp(records[name][2])),
            "true_kind": stage.axes[i].hysteresis.kind,
            "true_n_operators": int(stage.axes[i].hysteresis.n_operators),
            "natural_freq_Hz": axis.dynamics.natural_freq_Hz, "damping_ratio": axis.dynamics.damping_ratio,
            "true_natural_freq_Hz": stage.axes[i].natural_freq_Hz,
            "true_damping_ratio": stage.axes[i].damping_ratio,
            "small_signal_gains": [float(f.gain) for f in axis.dynamics_fits],
            "coupling": [float(c) for c in axis.coupling],
            "true_coupling": list(stage.coupling[i]),
            "coupling_fit_rms_um": float(axis.coupling_fit_rms_um),
        })
        metrics[name] = entry
    return metrics, records


def linear_models(stage, study):
    """The linearised coupled stage and the designed SMC+RBF loops (python-control).

    Parameters
    ----------
    stage : Stage
    study : StudyDesign

    Returns
    -------
    metrics : dict
        Poles, natural frequencies, and the loops' margins as designed.
    systems : dict
        ``{"stage": the coupled 2x2 model, "loops": {axis: loop transfer function}}``.
    """
    from piezodesign.controllers.smc_design import smc_loop
    from piezodesign.stage.plant import axis_model, linearize
    lin = {"operating_point_um": list(LINEAR_OP_UM), "axes": {}, "smc_loop": {}}
    coupled = linearize(stage, LINEAR_OP_UM)
    lin["coupled_poles"] = _poles(coupled)
    loops = {}
    for i, name in enumerate("xy"):
        axis = study.axes[i]
        lin["axes"][name] = {"poles": _poles(axis_model(stage, i)),
                             "natural_freq_Hz": stage.axes[i].natural_freq_Hz,
                             "damping_ratio": stage.axes[i].damping_ratio}
        if axis.smc is None:           # refused (metrics["refused"])
            continue
        gains = axis.smc.gains
        w_rad_s = 2 * np.pi * axis.dynamics.natural_freq_Hz
        eta = gains.eta1_s + (gains.eta2_um / gains.boundary_layer_um_per_s
                              if gains.boundary_layer_um_per_s > 0 else 0.0)
        K_I = axis.smc.K_I_per_s
        loops[name] = smc_loop(w_rad_s, axis.dynamics.damping_ratio, stage.control_period_s, stage.delay_samples,
                               gains.lambda_per_s, eta, K_I, gains.velocity_filter_s, axis.smc.gain,
                               gains.resonance_filter)
        lin["smc_loop"][name] = {"gain_margin_dB": finite_or_none(axis.smc.gain_margin_dB),
                                 "phase_margin_deg": finite_or_none(axis.smc.phase_margin_deg),
                                 "max_pole_radius": float(axis.smc.max_pole_radius),
                                 "w_S_rad_s": float(axis.smc.w_S_rad_s), "K_I_per_s": float(K_I),
                                 "gain": float(axis.smc.gain)}
    return lin, {"stage": coupled, "loops": loops}


def designed_gains(study, controllers):
    """The designed SMC+RBF, PD and PI gains of both axes beside the paper's Tables 1 and 2.

    Parameters
    ----------
    study : StudyDesign
    controllers : dict
        The comparison's controllers by label (:func:`piezodesign.study.registry.build`).

    Returns
    -------
    dict
    """
    from piezodesign.controllers.smc_design import PAPER_TABLE1, PAPER_TABLE2
    design = {"paper_table1": {"K": list(PAPER_TABLE1["K"]), "lambda": PAPER_TABLE1["lambda"],
                               "eta1": PAPER_TABLE1["eta1"], "eta2": PAPER_TABLE1["eta2"]},
              "paper_table2": {k: list(v) for k, v in PAPER_TABLE2.items()}, "axes": {}}
    for i, name in enumerate("xy"):
        axis = study.axes[i]
        comparators = {kind: controllers[kind.upper()].gains[i].to_dict() for kind in ("pd", "pi")
                       if kind.upper() in controllers}
        if axis.smc is None or "SMC+RBF" not in controllers:       # refused (metrics["refused"])
            design["axes"][name] = comparators
            continue
        gains = axis.smc.gains
        design["axes"][name] = {
            "lambda_per_s": gains.lambda_per_s, "eta1_s": gains.eta1_s, "eta2_um": gains.eta2_um,
            "K": [float(k) for k in gains.K], "gamma_bias": gains.gamma_bias,
            "boundary_layer_um_per_s": gains.boundary_layer_um_per_s,
            "velocity_filter_s": gains.velocity_filter_s, "sigma_mod_per_s": gains.sigma_mod_per_s,
            "w_radius_um": gains.w_radius_um,
            "n_centres": [int(n) for n in gains.n_centres], "K_I_per_s": float(axis.smc.K_I_per_s),
            "w_S_rad_s": float(axis.smc.w_S_rad_s), "gain": float(axis.smc.gain),
            "mapping": {str(k): str(v) for k, v in axis.smc.mapping.items()},
            "initial_weights": ("offline fit W*" if any(np.any(r) for r in controllers["SMC+RBF"].initial_weights[i])
                                else "zero"),
            **comparators,
        }
    return design


def run_comparison(study, task, seed, labels=CONTROLLERS):
    """Every controller of the registry on one task; a diverged one is recorded, the others still run.

    Parameters
    ----------
    study : StudyDesign
    task : str
    seed : int
    labels : sequence of str, optional
        The controllers to run (default the registry's; the report leaves out the refused ones).

    Returns
    -------
    results : dict
        ``(label, task) -> SimulationResult``.
    rows : list of (label, task, axis, metrics)
    failed : dict
        ``(label, task) -> error message`` of the runs that diverged.
    """
    from piezodesign.study import experiments
    try:
        parts, failed = [experiments.compare(study, [task], names=tuple(labels), seed=seed)], {}
    except SimulationError:
        parts, failed = [], {}
        for label in labels:               # one diverged: run the others alone, record it
            try:
                parts.append(experiments.compare(study, [task], names=(label,), seed=seed))
            except SimulationError as exc:
                failed[label, task] = str(exc)
    results, rows = {}, []
    for part in parts:
        results.update(part.results)
        rows.extend(part.rows)
    return results, rows, failed


def feedforward_alone(stage, study, tasks, seed):
    """Inverse feedforward alone (no feedback) on every task.

    Parameters
    ----------
    stage : Stage
    study : StudyDesign
    tasks : list of str
    seed : int

    Returns
    -------
    results : dict
        ``(FEEDFORWARD, task) -> SimulationResult``.
    metrics : dict
        ``task -> per-axis simulator metrics``.
    """
    from piezodesign.controllers.base import InverseFeedforward
    from piezodesign.study import experiments
    feedforward = InverseFeedforward(study.models, stage.control_period_s)
    results, metrics = {}, {}
    for task in tasks:
        results[FEEDFORWARD, task], metrics[task] = experiments.run_task(stage, feedforward, task, seed=seed,
                                                                                  reference=study.reference(task))
    return results, metrics


def experiments_metrics(stage, tasks, results, rows, failed, feedforward_metrics, task_fits=None, refused=None):
    """The ``experiments`` section: per task, per controller, its status and per-axis metrics.

    Parameters
    ----------
    stage : Stage
    tasks : list of str
    results : dict
        ``(label, task) -> SimulationResult``, the feedforward runs included.
    rows : list of (label, task, axis, metrics)
    failed : dict
        ``(label, task) -> error message``.
    feedforward_metrics : dict
        ``task -> per-axis metrics`` of inverse feedforward alone.
    task_fits : dict, optional
        ``task -> TaskFit`` (the study's :attr:`~piezodesign.study.experiments.StudyDesign.tasks`):
        each entry's ``reference`` says whether the paper's reference ran as written or scaled, by how much.
    refused : dict, optional
        ``label -> refusal`` (``metrics["refused"]``): those controllers were not designed, their
        entries say ``status: "refused"`` with the design's error.

    Returns
    -------
    dict
    """
    from piezodesign.study.experiments import TASKS
    refused = refused or {}
    window_s = THRESHOLDS["burst_window_s"]
    out = {}
    for task in tasks:
        spec = TASKS[task]
        entry = {"title": spec.title, "duration_s": float(spec.duration_s), "settle_s": float(spec.settle_s),
                 "controllers": {}}
        if task_fits and task in task_fits:
            entry["reference"] = task_fits[task].to_dict()
        for label in CONTROLLERS + (FEEDFORWARD,):
            if label in refused:
                entry["controllers"][label] = {"status": "refused", "error": refused[label]["error"], "axes": {}}
                continue
            if (label, task) in failed:
                entry["controllers"][label] = {"status": "diverged", "error": failed[label, task], "axes": {}}
                continue
            if label == FEEDFORWARD:
                run_metrics = feedforward_metrics[task]
            else:
                run_metrics = {ax: m for c, t, ax, m in rows if (c, t) == (label, task)}
            entry["controllers"][label] = {"status": "ok", "axes": _run_dict(results[label, task], spec.settle_s,
                                                                             stage, run_metrics, window_s)}
        out[task] = entry
    return out


def stability_checks(study, stage, tasks, runs=None):
    """Every stability condition of the designed and of the paper's gains, the Lyapunov check, and the
    certificate on every task (bound beside measured error, estimates beside observations).

    Parameters
    ----------
    study : StudyDesign
    stage : Stage
    tasks : list of str
        The Lyapunov check runs along "circle" when it is among them, else the first.
    runs : dict, optional
        ``task -> (SimulationResult, metrics)`` of SMC+RBF from the comparison: the certificate
        and the Lyapunov check read those runs instead of running them again (the same runs).

    Returns
    -------
    metrics : dict
    tables : dict
        Per axis, the bound's plain-text table.
    """
    from piezodesign.controllers.smc_design import paper_gains
    from piezodesign.controllers.stability import check_design
    from piezodesign.study import experiments
    task = "circle" if "circle" in tasks else tasks[0]
    validation = experiments.validate_study(study, task, list(tasks), runs=runs)
    as_dict = validation.to_dict()
    out = {"ok": validation.ok, "task": task, "axes": {}, "lyapunov": as_dict["lyapunov"],
           "lyapunov_metrics": as_dict["metrics"],
           "certificate": {t: {n: {k: v for k, v in e.items() if k not in ("conditions", "parts")}
                               for n, e in per.items()} for t, per in validation.certificate.items()},
           "layer": {n: a.measured["layer"]["reason"] for n, a in zip("xy", study.axes)
                     if a.measured and "layer" in a.measured},
           "boundary_layer": {n: experiments.boundary_layer_choice(a) for n, a in zip("xy", study.axes)},
           "lyapunov_judged": as_dict["lyapunov_judged"],
           "scenarios": {sc: {n: {k: v for k, v in e.items() if k != "description"} for n, e in per.items()}
                         for sc, per in validation.scenarios.items()},
           "scenario_descriptions": {sc: next(iter(per.values()))["description"]
                                     for sc, per in validation.scenarios.items()}}
    for i, name in enumerate("xy"):
        axis = study.axes[i]
        bound = axis.bound.to_dict()
        paper = check_design(paper_gains(axis.smc.gains.nets), axis.bound.perturbation, axis.bound.delta_eps_um,
                             axis.visited, w_rad_s=2 * np.pi * axis.dynamics.natural_freq_Hz,
                             zeta=axis.dynamics.damping_ratio, dt_s=stage.control_period_s,
                             delay_samples=stage.delay_samples, axis=name, gain=axis.smc.gain)
        out["axes"][name] = {"ok": bound["ok"], "checks": bound["checks"], "perturbation": bound["perturbation"],
                             "delta_eps_um": bound["delta_eps_um"], "eta2_um": axis.smc.gains.eta2_um,
                             "bound_um": bound["perturbation"]["total_um"] + bound["delta_eps_um"],
                             "paper_gains": {"ok": paper.ok, "checks": paper.to_dict()["checks"]}}
    return out, {name: a.bound.table() for name, a in zip("xy", study.axes)}


def coupling_effect(stage, study, seed):
    """Fig. 3: an integral loop on a straight-line inverse, X tracking a sine with Y held or driven.

    Parameters
    ----------
    stage : Stage
    study : StudyDesign
    seed : int

    Returns
    -------
    metrics : dict
    runs : tuple
        ``(run with Y held, run with Y driven)``.
    """
    from piezodesign.controllers.pid import PID, PIDGains
    from piezodesign.stage.plant import linear_part
    from piezodesign.stage.simulate import simulate, sine_with_y_drive
    straight = tuple(linear_part(m) for m in study.models)
    loop = PID.for_stage(stage, straight, PIDGains(ki=FIG3_KI_PER_S, name="I"), name="I + straight-line inverse")
    held = simulate(stage, loop, sine_with_y_drive(y_drive=(50.0, 0.0, 10.0)), FIG3_DURATION_S, seed=seed)
    moved = simulate(stage, loop, sine_with_y_drive(), FIG3_DURATION_S, seed=seed)
    x_held = held.metrics(FIG3_SETTLE_S)["x"]
    x_moved = moved.metrics(FIG3_SETTLE_S)["x"]
    metrics = {
        "controller": "integral correction on a straight-line inverse of the identified models",
        "ki_per_s": FIG3_KI_PER_S, "duration_s": float(FIG3_DURATION_S), "settle_s": FIG3_SETTLE_S,
        "y_held_V": 50.0, "y_drive": "50 + 30 sin 10t V",
        "x_rms_um_y_held": x_held["rms_um"], "x_rms_um_y_actuated": x_moved["rms_um"],
        "x_max_um_y_held": x_held["max_um"], "x_max_um_y_actuated": x_moved["max_um"],
        "ratio": x_moved["rms_um"] / x_held["rms_um"] if x_held["rms_um"] > 0 else 0.0,
        "y_range_um_actuated": float(np.ptp(moved.x_um[moved.t_s >= FIG3_SETTLE_S, 1])),
    }
    return metrics, (held, moved)


def rate_independent_ablation(stage, controllers, tasks, seed, study=None):
    """PI and SMC+RBF on a copy of the stage whose hysteresis is rate-independent.

    Parameters
    ----------
    stage : Stage
    controllers : dict
        The comparison's controllers by label (the same designs, not re-identified).
    tasks : list of str
    seed : int

    Returns
    -------
    metrics : dict
        ``run`` false with the reason when the stage is rate-independent already.
    results : dict
        ``("ablation " + label, task) -> SimulationResult``.
    """
    from piezodesign.study.experiments import TASKS, run_task
    rates = [a.hysteresis.rate_gain_s_per_V for a in stage.axes]
    if not any(rates):
        return {"run": False, "skipped": "the stage's hysteresis is rate-independent already"}, {}
    rate_free = dataclasses.replace(stage, axes=tuple(
        dataclasses.replace(a, hysteresis=dataclasses.replace(a.hysteresis, rate_gain_s_per_V=0.0))
        for a in stage.axes))
    out = {"run": True, "change": "rate_gain_s_per_V = 0 on each axis of the stage; "
                                  "the same identified models and designed controllers",
           "stage_rate_gain_s_per_V": rates, "tasks": {}}
    results = {}
    for task in tasks:
        out["tasks"][task] = {}
        for label in ("PI", "SMC+RBF"):
            if label not in controllers:       # refused
                out["tasks"][task][label] = {"status": "refused", "axes": {}}
                continue
            try:
                res, run_metrics = run_task(rate_free, controllers[label], task, seed=seed,
                                            reference=None if study is None else study.reference(task))
            except SimulationError as exc:
                out["tasks"][task][label] = {"status": "diverged", "error": str(exc), "axes": {}}
                continue
            results["ablation " + label, task] = res
            out["tasks"][task][label] = {"status": "ok", "axes": _run_dict(res, TASKS[task].settle_s, rate_free,
                                                                           run_metrics, THRESHOLDS["burst_window_s"])}
    return out, results


def unseen_runs(study, seed, labels=None):
    """Runs the design has not seen (:func:`piezodesign.study.unseen.run_unseen`): steps, a
    band-limited random reference, the tracking frequency response and the noise-to-position
    response of every controller.

    Parameters
    ----------
    study : StudyDesign
    seed : int
    labels : sequence of str, optional
        The controllers (default the registry's).

    Returns
    -------
    metrics : dict
    result : UnseenResult
        The runs and curves the pages draw.
    """
    from piezodesign.study.unseen import run_unseen
    result = run_unseen(study, labels=labels, seed=seed)
    return result.metrics, result


def refusals(refused, spec):
    """The ``refused`` section of the metrics: every controller that was not designed, why, and the limits.

    Parameters
    ----------
    refused : dict
        ``design label -> {"axis", "error"}`` as :func:`~piezodesign.study.experiments.design_study`
        records them.
    spec : DesignSpec
        The limits asked for.

    Returns
    -------
    dict
        ``label -> {"design", "axis", "error", "limits"}`` in registry order: ``design`` is the
        refused design the controller needs (SMC alone and the paper's gains need SMC+RBF's),
        ``error`` the design's message (the limit it misses and the best it reaches), ``limits``
        the margins asked for and whether over the uncertainty set.  Empty when nothing was refused.
    """
    from piezodesign.study.registry import refused_labels
    limits = {"gain_margin_dB": spec.gain_margin_dB, "phase_margin_deg": spec.phase_margin_deg,
              "max_sensitivity": spec.max_sensitivity,
              "over": "the nominal loop" if spec.uncertainty is None else "every corner of the uncertainty set"}
    return {label: {"design": design, "axis": refused[design]["axis"], "error": refused[design]["error"],
                    "limits": limits}
            for label, design in refused_labels(refused).items()}


def _worst_corner(corners, key, largest):
    """The label of the corner with the smallest (or largest) finite ``key``; None when every value is infinite."""
    finite = [c for c in corners if c[key] is not None]
    if not finite:
        return None
    return (max if largest else min)(finite, key=lambda c: c[key])["label"]


def corner_margins(study):
    """The margins of every designed loop at every corner of the design's uncertainty set
    (:class:`~piezodesign.controllers.robust.CornerMargins`), the smallest over the corners and where.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    dict
        ``axes.{x,y}.{SMC+RBF,PD,PI}``: ``nominal``, ``worst``, ``worst_at`` (corner labels),
        ``n_corners`` and ``corners`` (each corner's figures and margins); an infinite margin is
        None.  ``rms_ratio`` says that the corners' RMS in the nonlinear simulation is not run here.
    """
    spec = study.spec
    out = {"limits": {"gain_margin_dB": spec.gain_margin_dB, "phase_margin_deg": spec.phase_margin_deg,
                      "max_sensitivity": spec.max_sensitivity},
           "uncertainty": None if spec.uncertainty is None else spec.uncertainty.to_dict(),
           "rms_ratio": {"computed": False,
                         "reason": "the nonlinear runs at the corners (2x nominal RMS) are checked by"
                                   " tests/test_robust_simulation.py; 32 corners times the tasks would cost"
                                   " minutes, past the report's budget"},
           "axes": {}}
    for name, axis in zip("xy", study.axes):
        per = {}
        for label, cm in (("SMC+RBF", getattr(axis.smc, "corner_margins", None)),
                          ("PD", getattr(axis.pd, "corner_margins", None)),
                          ("PI", getattr(axis.pi, "corner_margins", None))):
            if cm is None:
                continue
            d = cm.to_dict()
            per[label] = {"nominal": cm.nominal.to_dict(), "worst": d["worst"], "n_corners": d["n_corners"],
                          "worst_at": {"gain_margin_dB": _worst_corner(d["corners"], "gain_margin_dB", False),
                                       "phase_margin_deg": _worst_corner(d["corners"], "phase_margin_deg", False),
                                       "max_sensitivity": _worst_corner(d["corners"], "max_sensitivity", True)},
                          "corners": d["corners"]}
        out["axes"][name] = per
    return out


def robustness_table(path):
    """The robustness page's numbers, from a study table written by ``piezodesign robustness``.

    The tracking threshold and what identifies the study are read from the ``study.json``
    beside the table when it is there.

    Parameters
    ----------
    path : path-like
        A ``cases.parquet``.

    Returns
    -------
    metrics : dict
        ``table``, ``study`` (the manifest, or None), ``n_cases`` and ``summary``
        (:meth:`~piezodesign.study.robustness.Summary.to_dict`).
    rows : list of dict
        The table's rows.

    Raises
    ------
    DataError
        When the file is not a readable study table.
    """
    from pathlib import Path
    from piezodesign.study.robustness import DEFAULT_TRACK_RMS_UM, summarize
    from piezodesign.study.robustness_engine import MANIFEST, read_rows
    path = Path(path)
    rows = read_rows(path)
    manifest = fileio.load_json(path.parent / MANIFEST) if (path.parent / MANIFEST).exists() else None
    track = (manifest or {}).get("track_rms_um", DEFAULT_TRACK_RMS_UM)
    return {"table": str(path), "study": manifest, "n_cases": len(rows),
            "summary": summarize(rows, track).to_dict()}, rows


def compute_report(config=None, *, tasks=None, dbo_dir=None, ablation=True, progress=None, robustness=None):
    """Run the paper's study once and collect every number of the report.

    Parameters
    ----------
    config : str or path-like, optional
        A stage TOML file (:func:`piezodesign.io.config.load_config`); default the P-615-like
        default stage and :class:`~piezodesign.controllers.spec.DesignSpec`.
    tasks : sequence of str, optional
        Task ids of :data:`piezodesign.study.experiments.TASKS` (default all): a reduced report
        runs fewer experiments through the same code and leaves out the pages of the others.
    dbo_dir : path-like or False, optional
        The DBO data folder (default :func:`piezodesign.io.data.default_dbo_dir`); False skips
        the measured-data identification (the report says so).
    ablation : bool
        Run the rate-independent ablation.
    progress : Progress, optional
    robustness : path-like, optional
        A robustness study table (``DIR/cases.parquet`` of ``piezodesign robustness``): the
        report gains its robustness page.  No study is run here (one of any size takes
        minutes, past the report's budget).

    Returns
    -------
    ReportData

    Raises
    ------
    ConfigError
        For an unknown task, none, or a bad config file.
    """
    from piezodesign.study import experiments
    progress = Progress(False) if progress is None else progress
    tasks = _ordered_tasks(tasks)
    progress.total = 10 + len(tasks) + (1 if ablation else 0) + (robustness is not None)
    stage, spec, source = experiments.stage_and_spec(config)
    metrics = {"schema": SCHEMA, "report": _report_header(config, source, tasks, spec),
               "stage": _stage_dict(stage, source)}
    extra = {"stage": stage, "spec": spec}
    if robustness is not None:   # first: a bad table fails before the study runs
        with progress.step("robustness study table"):
            metrics["robustness"], extra["robustness_rows"] = robustness_table(robustness)

    refused = {}
    with progress.step("design study: identification, dynamics, coupling, SMC+RBF gains"):
        study = experiments.design_study(stage, spec, refused=refused)
    metrics["refused"] = refusals(refused, spec)
    metrics["report"]["partial"] = bool(metrics["refused"])
    labels = [label for label in CONTROLLERS if label not in metrics["refused"]]
    with progress.step("controllers: PD and PI tuned with python-control"):
        controllers = experiments.controllers_of(study, labels)
    with progress.step("identification records (Figs. 9, 10)"):
        ident, extra["ident_records"] = identification_on_stage(stage, spec, study)
    with progress.step("identification on the measured DBO data"):
        dbo, extra["dbo_record"] = dbo_identification(dbo_dir)
        metrics["identification"] = {"stage": ident, "dbo": dbo}
    with progress.step("linearised models (python-control)"):
        metrics["linear_model"], extra["linear"] = linear_models(stage, study)
    metrics["design"] = designed_gains(study, controllers)

    results, rows, failed = {}, [], {}
    for task in tasks:
        with progress.step(f"experiment {task}: {len(CONTROLLERS)} controllers"):
            task_results, task_rows, task_failed = run_comparison(study, task, spec.seed, labels)
            results.update(task_results)
            rows.extend(task_rows)
            failed.update(task_failed)
    with progress.step("inverse feedforward alone"):
        feedforward_results, feedforward_metrics = feedforward_alone(stage, study, tasks, spec.seed)
        results.update(feedforward_results)
    metrics["experiments"] = experiments_metrics(stage, tasks, results, rows, failed, feedforward_metrics,
                                                 study.tasks, metrics["refused"])

    if "SMC+RBF" in controllers:
        with progress.step("stability bound and Lyapunov check (validate_study)"):
            smc_runs = {t: (results["SMC+RBF", t], {ax: m for c, tt, ax, m in rows if (c, tt) == ("SMC+RBF", t)})
                        for t in tasks if ("SMC+RBF", t) in results}
            metrics["stability"], extra["bound_tables"] = stability_checks(study, stage, tasks, smc_runs)
    else:                                   # nothing to check: the sliding-mode design was refused
        metrics["stability"] = {"refused": metrics["refused"]["SMC+RBF"]["error"]}
    with progress.step("coupling effect (Fig. 3)"):
        metrics["coupling_effect"], extra["fig3"] = coupling_effect(stage, study, spec.seed)
    if ablation:
        with progress.step("ablation: rate-independent stage hysteresis"):
            metrics["ablation"], ablation_results = rate_independent_ablation(stage, controllers, tasks, spec.seed, study)
            results.update(ablation_results)
    else:
        metrics["ablation"] = {"run": False, "skipped": "not requested"}
    with progress.step("runs the design has not seen: steps, random reference, frequency and noise responses"):
        metrics["unseen"], extra["unseen"] = unseen_runs(study, spec.seed, labels)
    metrics["corners"] = corner_margins(study)

    # plain JSON values from here on (numpy scalars become Python numbers; NaN fails with its key)
    metrics = fileio.loads_json(fileio.dumps_json(metrics), source="report metrics")
    return ReportData(metrics, study, results, extra, list(progress.timings))

"""The paper report: every experiment of the paper on a stage, as one PDF and one metrics file.

``build_report()`` runs the paper's study (:mod:`piezodesign.study.experiments`) on the default
P-615-like stage, or on the stage and design of a TOML file (:func:`piezodesign.io.config.load_config`),
and writes

* ``OUT.pdf``, a multi-page report (matplotlib ``PdfPages``): the stage and its
  assumptions, the linearised model, the hysteresis identification (simulated stage and the
  measured DBO data), inverse feedforward alone, the designed gains beside the paper's
  Tables 1 and 2, the stability bound and the Lyapunov check, Fig. 3 and the experiments
  of Sections 4.1-4.3 (Figs. 11-14, 16-20), one comparison of every controller on every
  task, an ablation, and a summary of where the simulation agrees with the paper;
* ``OUT.json`` beside it, the metrics: every number the report prints (schema:
  ``reports/metrics_schema.md``, :data:`SCHEMA`).

One run computes the numbers (:func:`compute_report`); the pages print them formatted from
the metrics dict (:func:`render_report`), and each printed number is recorded with its key
path (:attr:`ReportResult.printed`), so that a test can check the PDF against the file.
The plain-language summary is generated from the metrics by comparisons with the
thresholds in :data:`THRESHOLDS`: no conclusion is written in advance.

Both files are written to temporary files in the output folder and moved into place
only when everything has succeeded: a failed or interrupted run leaves an earlier report
untouched.  With ``SOURCE_DATE_EPOCH`` set, two runs give the same bytes.

Command line (:mod:`piezodesign.cli.report`)::

    piezodesign report                          # the paper's study on the default stage
    piezodesign report my_stage.toml -o out/my_stage.pdf
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import math
import os
import re
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezodesign import __version__
from piezodesign.io import files as fileio
from piezodesign.errors import ConfigError, DataError, SimulationError

__all__ = ["build_report", "compute_report", "render_report", "resolve_outputs", "dbo_identification",
           "ReportData", "ReportResult", "Progress", "THRESHOLDS", "SCHEMA", "DEFAULT_OUT",
           "cmd_report", "get_path"]

#: Identifier of the metrics file layout (``metrics["schema"]``); see ``reports/metrics_schema.md``.
SCHEMA = "piezodesign.study.report.metrics/1"
#: Where ``piezodesign report`` writes without ``-o`` (relative to the working folder).
DEFAULT_OUT = Path("reports") / "out" / "paper_report.pdf"

#: Thresholds of the summary's judgements (written into ``metrics["summary"]["thresholds"]``).
THRESHOLDS = {
    # "precise tracking": RMS error below this share of the reference's peak-to-peak range
    "precise_rms_pct_of_range": 1.0,
    # "the network matters" (Fig. 11 vs 12): SMC alone at least this many times worse
    "network_factor": 10.0,
    # Fig. 3: actuating Y raises the X error RMS at least this many times
    "coupling_factor": 1.5,
    # Fig. 10: "precise identification": held-out RMS error below this, % of the output range
    "identification_rms_pct": 2.0,
    # a run is "unstable" when the voltage sits at an amplifier limit longer than this share
    # of the measured time, or its largest error exceeds this share of the travel
    "unstable_saturated_fraction": 0.05,
    "unstable_max_error_pct_travel": 25.0,
    # Fig. 16: "PD is poor": its RMS at least this many times that of SMC+RBF
    "pd_poor_factor": 5.0,
    # bursts: a `burst_window_s` window is in a burst when its RMS error exceeds both
    # `burst_window_factor` times the run's median window and `burst_min_pct_of_range` % of the
    # reference's range (it loses precise tracking); a run has bursts when more than
    # `burst_fraction` of its windows are in one
    "burst_window_s": 0.05,
    "burst_window_factor": 5.0,
    "burst_min_pct_of_range": 1.0,
    "burst_fraction": 0.02,
    # ablation: a change "accounts for" an effect when it cuts the RMS to this share or less
    "ablation_factor": 0.5,
}

_CONTROLLERS = ("SMC+RBF", "SMC alone", "SMC+RBF paper gains", "PD", "PI")
_FF = "Inverse feedforward"
#: The DBO segments of scripts/identify_dbo.py: rows 10..4149 (0-based) train, 4150.. holdout.
DBO_TRAIN_ROWS, DBO_HOLDOUT_START = (10, 4150), 4150
#: Fig. 3: a simple closed loop, an integral correction on a straight-line inverse.
FIG3_KI_PER_S, FIG3_DURATION_S, FIG3_SETTLE_S = 100.0, 0.5 + 2 * np.pi, 0.5
#: The operating point of the linearised coupled model (um, both axes): the references' centre.
LINEAR_OP_UM = (40.0, 40.0)

_PAGE_IN = (8.27, 11.69)                 # A4 portrait
_MARGIN_IN = 0.6
_MAX_POINTS = 3000                       # points per drawn line (min/max thinning)


# ---------------------------------------------------------------- small helpers
def get_path(metrics, path):
    """The value at ``path`` (a sequence of keys and list indices) of a metrics dict."""
    v = metrics
    for k in path:
        v = v[k]
    return v


def _finite_or_none(x):
    """A float, or None for an infinite or undefined value (JSON has no infinities)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _source_date():
    """``SOURCE_DATE_EPOCH`` as an aware UTC datetime, or None when it is not set."""
    raw = os.environ.get("SOURCE_DATE_EPOCH")
    if raw is None or raw == "":
        return None
    try:
        return datetime.datetime.fromtimestamp(int(raw), tz=datetime.timezone.utc)
    except (ValueError, OverflowError, OSError):
        raise ConfigError(f"SOURCE_DATE_EPOCH must be an integer number of seconds, got {raw!r}") from None


class Progress:
    """One line per step of the pipeline on a terminal; wall times recorded either way.

    Parameters
    ----------
    enabled : bool, optional
        Default: when ``stream`` is a terminal.
    stream : file, optional
        Default ``sys.stderr``.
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
        dt = time.perf_counter() - t
        self.timings.append((label, dt))
        if self.enabled:
            print(f" {dt:.1f} s", file=self.stream, flush=True)

    def done(self, what):
        if self.enabled:
            print(f"piezodesign report: {what} in {time.perf_counter() - self._t0:.1f} s",
                  file=self.stream, flush=True)


# ---------------------------------------------------------------- results
@dataclass
class ReportData:
    """Everything one run of the study computed: the metrics and the runs behind the figures."""

    metrics: dict
    study: object
    results: dict                       # (controller, task) -> SimulationResult
    extra: dict = field(default_factory=dict)
    timings: list = field(default_factory=list)


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote.

    Attributes
    ----------
    pdf_path, metrics_path : pathlib.Path
    pages : tuple of str
        Page titles in order (``len(pages)`` is the page count).
    metrics : dict
        The metrics as written.
    printed : tuple of (page title, key path tuple, format, text)
        Every number printed on the pages, with where it comes from in ``metrics``.
    timings : tuple of (step, seconds)
    """

    pdf_path: Path
    metrics_path: Path
    pages: tuple
    metrics: dict
    printed: tuple
    timings: tuple = ()

    @property
    def n_pages(self):
        return len(self.pages)


# ---------------------------------------------------------------- output paths
def resolve_outputs(out=None, out_dir=None, config=None):
    """The validated ``(pdf_path, metrics_path)`` of a report.

    ``out`` is the PDF's path (default :data:`DEFAULT_OUT`); with ``out_dir``, ``out`` is a
    name inside that folder.  Either way the name is resolved inside its folder with
    :func:`piezodesign.io.files.safe_output_path`: a name that leads outside it (``..``, an
    absolute name with ``out_dir``, a symbolic link pointing elsewhere) is refused, as is a
    name not ending in ``.pdf`` or one that would overwrite ``config``.
    """
    if out_dir is None:
        p = Path(DEFAULT_OUT if out is None else out)
        folder, name = p.parent, p.name
    else:
        folder, name = Path(out_dir), Path(DEFAULT_OUT.name if out is None else out)
    if str(name) in ("", ".", "..") or not str(name).lower().endswith(".pdf"):
        raise DataError(f"report name {str(name)!r} must end in .pdf")
    pdf = fileio.safe_output_path(folder, name)
    metrics = fileio.safe_output_path(folder, Path(name).with_suffix(".json"))
    if pdf.is_dir():
        raise DataError(f"{pdf} is a folder, not a file name for the report")
    if config is not None and Path(config).resolve() in (pdf, metrics):
        raise DataError(f"the report would overwrite its input file {config}")
    return pdf, metrics


# ---------------------------------------------------------------- the numbers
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


def _identification_record(stage, axis, seed, decimate=10):
    """The open-loop record :func:`experiments.identify_hysteresis_on_stage` fits (same input,
    same seed): ``(t_s, v_V, y_um, split_index)``, for Figs. 9 and 10."""
    from piezodesign.study.experiments import IDENT_HOLDOUT_V, IDENT_TRAIN_V
    from piezodesign.stage.simulate import simulate, voltage_path
    ref, knots = voltage_path(IDENT_TRAIN_V + IDENT_HOLDOUT_V, 25.0, axes=(axis == 0, axis == 1))
    res = simulate(stage, None, ref, float(knots[-1]), seed=seed)
    v = res.v_applied_V[::decimate, axis]
    y = res.y_meas_um[::decimate, axis]
    rate = 1.0 / (stage.control_period_s * decimate)
    split = int(round(knots[len(IDENT_TRAIN_V) - 1] * rate))
    return np.arange(v.size) / rate, v, y, split, rate


def _prediction(model, meas, lag, history=None):
    """Model output on a measurement (``history`` None: the best initial history, as the
    identification estimates the holdout's state); ``(y_model, y_aligned, history)``."""
    from piezodesign.hysteresis.model import INITIAL_HISTORIES
    from piezodesign.hysteresis.identification import model_error
    best = None
    for h in ((history,) if history else INITIAL_HISTORIES):
        rms, _, res = model_error(model, meas, lag, h)
        if best is None or rms < best[0]:
            best = (rms, res, h)
    _, res, h = best
    y = np.asarray(meas.output[lag:], float)
    return res + y, y, h


def _fit_record(res, train, hold):
    """``(t_s, v, y, y_model, split_s)`` over training then holdout (lag-aligned), and the
    holdout's estimated initial history: what Fig. 10 draws."""
    lag = res.lag_samples
    ym_tr, y_tr, _ = _prediction(res.model, train, lag, res.initial_history)
    ym_ho, y_ho, h_ho = _prediction(res.model, hold, lag)
    v = np.concatenate([train.input[:len(train.input) - lag], hold.input[:len(hold.input) - lag]])
    rate = train.sample_rate_Hz
    return (np.arange(v.size) / rate, v, np.concatenate([y_tr, y_ho]), np.concatenate([ym_tr, ym_ho]),
            (len(train.input) - lag) / rate), h_ho


def _ident_dict(res):
    m = res.model
    return {"kind": m.kind, "n_operators": int(m.n_operators), "n_deadzones": int(m.deadzone_thresholds.size),
            "rate_gain_s_per_V": m.rate_gain_s_per_V, "lag_samples": int(res.lag_samples),
            "initial_history": res.initial_history, "train_rms_pct": res.train_rms_pct,
            "train_max_pct": res.train_max_pct, "holdout_rms_pct": res.holdout_rms_pct,
            "holdout_max_pct": res.holdout_max_pct, "n_train": int(res.n_train),
            "n_holdout": int(res.n_holdout), "solver": res.solver, "solver_status": str(res.solver_status)}


def _run_dict(res, settle_s, stage, metrics, window_s):
    """Per axis: the simulator's metrics plus the voltage range, saturation and bursts."""
    sel = res.t_s >= settle_s
    dt = float(res.t_s[1] - res.t_s[0])
    w = max(int(round(window_s / dt)), 1)
    out = {}
    for i, name in enumerate("xy"):
        if name not in metrics:
            continue
        m = dict(metrics[name])
        vc = res.v_cmd_V[sel, i]
        va = res.v_applied_V[sel, i]
        tol = 1e-9 * max(1.0, abs(stage.v_max_V), abs(stage.v_min_V))
        e = res.error_um[sel, i]
        n = e.size // w * w
        win = np.sqrt(np.mean(e[:n].reshape(-1, w) ** 2, axis=1)) if n else np.zeros(1)
        med = float(np.median(win))
        span = float(np.ptp(res.ref_um[sel, i, 0]))
        level = max(THRESHOLDS["burst_window_factor"] * med, THRESHOLDS["burst_min_pct_of_range"] / 100 * span)
        m.update({
            "v_cmd_min_V": float(np.min(vc)), "v_cmd_max_V": float(np.max(vc)),
            "saturated_fraction": float(np.mean((va <= stage.v_min_V + tol) | (va >= stage.v_max_V - tol))),
            "reference_range_um": span,
            "crest_factor": float(m["max_um"] / m["rms_um"]) if m["rms_um"] > 0 else 0.0,
            "burst_fraction": float(np.mean(win > level)) if level > 0 else 0.0,
        })
        out[name] = m
    return out


def dbo_identification(dbo_dir=None):
    """Identify the classical and asymmetric models on the measured DBO data, as
    ``scripts/identify_dbo.py`` does.

    ``dbo_dir`` None: :func:`piezodesign.io.data.default_dbo_dir`; False: skip.  Returns
    ``(metrics dict, Fig. 10 record or None)``; when the data are not there the dict says
    so (``available`` false, ``skipped`` the reason) instead of raising.
    """
    from piezodesign.io.data import default_dbo_dir, load_dbo
    from piezodesign.hysteresis.identification import fit_hysteresis
    if dbo_dir is False:
        return {"available": False, "skipped": "skipped on request (no measured data used)"}, None
    folder = default_dbo_dir() if dbo_dir is None else Path(dbo_dir)
    if folder is None or not (Path(folder) / "Model_Vi_Do.dat").is_file():
        looked = str(folder) if folder is not None else "PIEZODESIGN_DBO_DIR and ../shared/data/dbo"
        return {"available": False,
                "skipped": f"the DBO data folder was not found (looked in {looked}): this section is skipped"}, None
    data = load_dbo(folder)["model"]
    train, hold = data.slice(*DBO_TRAIN_ROWS), data.slice(DBO_HOLDOUT_START, len(data))
    dbo = {"available": True, "source": str(data.source), "sample_rate_Hz": data.sample_rate_Hz,
           "train_rows": list(DBO_TRAIN_ROWS), "holdout_start_row": DBO_HOLDOUT_START, "n_samples": len(data)}
    fits = {}
    for kind in ("classical", "asymmetric"):
        fits[kind] = fit_hysteresis(train, hold, kind=kind, lag_samples=None)
        dbo[kind] = _ident_dict(fits[kind])
    record, _ = _fit_record(fits["asymmetric"], train, hold)
    return dbo, record


def compute_report(config=None, *, tasks=None, dbo_dir=None, ablation=True, progress=None):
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

    Returns
    -------
    ReportData
    """
    from piezodesign.study import experiments as ex
    from piezodesign.io.config import load_config
    from piezodesign.stage.plant import axis_model, linearize, p615_like

    progress = Progress(False) if progress is None else progress
    all_tasks = list(ex.TASKS)
    tasks = all_tasks if tasks is None else list(dict.fromkeys(tasks))
    bad = [t for t in tasks if t not in ex.TASKS]
    if bad or not tasks:
        raise ConfigError(f"unknown task {bad[0]!r}; tasks are {', '.join(all_tasks)}" if bad
                          else "give at least one task")
    tasks = [t for t in all_tasks if t in tasks]          # report order
    missing = [c for c in _CONTROLLERS if c not in ex.CONTROLLERS]
    if missing:
        raise ConfigError(f"experiments.CONTROLLERS lacks {missing}: the report needs every controller")
    progress.total = 9 + len(tasks) + (1 if ablation else 0)

    if config is None:
        stage, spec, source = p615_like(), ex.DesignSpec(), "default P-615-like stage (piezodesign.stage.plant.p615_like)"
    else:
        stage, spec = load_config(config)
        source = str(config)
    M = {"schema": SCHEMA}
    date = _source_date()
    M["report"] = {
        "title": "Robust control of a 2-axis piezo stage: the paper's experiments in simulation",
        "config": None if config is None else str(config), "stage_source": source,
        "package_version": __version__,
        "creation_date": None if date is None else date.isoformat(),
        "tasks": tasks, "controllers": list(_CONTROLLERS) + [_FF],
        "design_spec": dataclasses.asdict(spec),
    }
    M["stage"] = _stage_dict(stage, source)
    extra = {"stage": stage, "spec": spec}

    with progress.step("design study: identification, dynamics, coupling, SMC+RBF gains"):
        study = ex.design_study(stage, spec)
    with progress.step("controllers: PD and PI tuned with python-control"):
        ctrls = ex.controllers_of(study)

    # ---- identification on the simulated stage (Figs. 9, 10)
    with progress.step("identification records (Figs. 9, 10)"):
        from piezodesign.io.data import Measurement
        ident = {}
        records = {}
        for i, name in enumerate("xy"):
            a = study.axes[i]
            r = a.identification
            t, v, y, split, rate = _identification_record(stage, i, spec.seed + 1 + i)
            train = Measurement(t[:split], v[:split], y[:split], rate, "train", "v", "y")
            hold = Measurement(t[split:], v[split:], y[split:], rate, "holdout", "v", "y")
            records[name], h_ho = _fit_record(r, train, hold)
            from piezodesign.hysteresis.identification import model_error
            rms_check = model_error(r.model, train, r.lag_samples, r.initial_history)[0]
            d = _ident_dict(r)
            d.update({
                "holdout_initial_history": h_ho,
                "record_matches_fit": bool(abs(rms_check - r.train_rms_pct) <= 1e-6 * max(1.0, r.train_rms_pct)),
                "output_range_um": float(np.ptp(y)),
                "true_kind": stage.axes[i].hysteresis.kind,
                "true_n_operators": int(stage.axes[i].hysteresis.n_operators),
                "natural_freq_Hz": a.dynamics.natural_freq_Hz, "damping_ratio": a.dynamics.damping_ratio,
                "true_natural_freq_Hz": stage.axes[i].natural_freq_Hz,
                "true_damping_ratio": stage.axes[i].damping_ratio,
                "small_signal_gains": [float(f.gain) for f in a.dynamics_fits],
                "coupling": [float(c) for c in a.coupling],
                "true_coupling": list(stage.coupling[i]),
                "coupling_fit_rms_um": float(a.coupling_fit_rms_um),
            })
            ident[name] = d
        extra["ident_records"] = records

    # ---- the measured DBO data
    with progress.step("identification on the measured DBO data"):
        dbo, extra["dbo_record"] = dbo_identification(dbo_dir)
        M["identification"] = {"stage": ident, "dbo": dbo}

    # ---- linearised models
    with progress.step("linearised models (python-control)"):
        from piezodesign.controllers.smc_design import smc_loop
        lin = {"operating_point_um": list(LINEAR_OP_UM), "axes": {}, "smc_loop": {}}
        sys2 = linearize(stage, LINEAR_OP_UM)
        lin["coupled_poles"] = _poles(sys2)
        loops = {}
        for i, name in enumerate("xy"):
            a = study.axes[i]
            lin["axes"][name] = {"poles": _poles(axis_model(stage, i)),
                                 "natural_freq_Hz": stage.axes[i].natural_freq_Hz,
                                 "damping_ratio": stage.axes[i].damping_ratio}
            g = a.smc.gains
            w = 2 * np.pi * a.dynamics.natural_freq_Hz
            eta = g.eta1_s + (g.eta2_um / g.boundary_layer_um_per_s if g.boundary_layer_um_per_s > 0 else 0.0)
            K_I = a.smc.K_I_per_s
            loops[name] = smc_loop(w, a.dynamics.damping_ratio, stage.control_period_s, stage.delay_samples,
                                   g.lambda_per_s, eta, K_I, g.velocity_filter_s, a.smc.gain)
            lin["smc_loop"][name] = {"gain_margin_dB": _finite_or_none(a.smc.gain_margin_dB),
                                     "phase_margin_deg": _finite_or_none(a.smc.phase_margin_deg),
                                     "max_pole_radius": float(a.smc.max_pole_radius),
                                     "w_S_rad_s": float(a.smc.w_S_rad_s), "K_I_per_s": float(K_I),
                                     "gain": float(a.smc.gain)}
        extra["linear"] = {"stage": sys2, "loops": loops}
        M["linear_model"] = lin

    # ---- gains
    from piezodesign.controllers.smc_design import PAPER_TABLE1, PAPER_TABLE2, paper_gains
    design = {"paper_table1": {"K": list(PAPER_TABLE1["K"]), "lambda": PAPER_TABLE1["lambda"],
                               "eta1": PAPER_TABLE1["eta1"], "eta2": PAPER_TABLE1["eta2"]},
              "paper_table2": {k: list(v) for k, v in PAPER_TABLE2.items()}, "axes": {}}
    for i, name in enumerate("xy"):
        a = study.axes[i]
        g = a.smc.gains
        design["axes"][name] = {
            "lambda_per_s": g.lambda_per_s, "eta1_s": g.eta1_s, "eta2_um": g.eta2_um,
            "K": [float(k) for k in g.K], "gamma_bias": g.gamma_bias,
            "boundary_layer_um_per_s": g.boundary_layer_um_per_s,
            "velocity_filter_s": g.velocity_filter_s, "sigma_mod_per_s": g.sigma_mod_per_s,
            "n_centres": int(g.n_centres), "K_I_per_s": float(a.smc.K_I_per_s),
            "w_S_rad_s": float(a.smc.w_S_rad_s), "gain": float(a.smc.gain),
            "mapping": {str(k): str(v) for k, v in a.smc.mapping.items()},
            "initial_weights": "offline fit W*" if np.any(ctrls["SMC+RBF"].initial_weights[i]) else "zero",
            "pd": ctrls["PD"].gains[i].to_dict(), "pi": ctrls["PI"].gains[i].to_dict(),
        }
    M["design"] = design

    # ---- experiments (Sections 4.1-4.3): every controller on every task
    results, rows, failed = {}, [], {}
    for task in tasks:
        with progress.step(f"experiment {task}: {len(_CONTROLLERS)} controllers"):
            try:
                cmp = ex.compare(study, [task], names=_CONTROLLERS, seed=spec.seed)
                parts = [cmp]
            except SimulationError:
                parts = []
                for name in _CONTROLLERS:    # one diverged: run the others alone, record it
                    try:
                        parts.append(ex.compare(study, [task], names=(name,), seed=spec.seed))
                    except SimulationError as exc:
                        failed[name, task] = str(exc)
            for p in parts:
                results.update(p.results)
                rows.extend(p.rows)
    order = {c: k for k, c in enumerate(_CONTROLLERS)}
    rows.sort(key=lambda r: (order[r[0]], tasks.index(r[1])))     # experiments.compare's order

    with progress.step("inverse feedforward alone"):
        from piezodesign.controllers.base import InverseFeedforward
        ff = InverseFeedforward(study.models, stage.control_period_s)
        ff_metrics = {}
        for task in tasks:
            res, m = ex.run_task(stage, ff, task, seed=spec.seed)
            results[_FF, task] = res
            ff_metrics[task] = m

    window = THRESHOLDS["burst_window_s"]
    exps = {}
    for task in tasks:
        T = ex.TASKS[task]
        entry = {"title": T.title, "duration_s": float(T.duration_s), "settle_s": float(T.settle_s),
                 "controllers": {}}
        for name in _CONTROLLERS + (_FF,):
            if (name, task) in failed:
                entry["controllers"][name] = {"status": "diverged", "error": failed[name, task], "axes": {}}
                continue
            if name == _FF:
                met = ff_metrics[task]
            else:
                met = {ax: m for c, t, ax, m in rows if (c, t) == (name, task)}
            entry["controllers"][name] = {"status": "ok",
                                          "axes": _run_dict(results[name, task], T.settle_s, stage, met, window)}
        exps[task] = entry
    M["experiments"] = exps

    # ---- stability
    with progress.step("stability bound and Lyapunov check (validate_study)"):
        from piezodesign.controllers.stability import check_design
        task_v = "circle" if "circle" in tasks else tasks[0]
        val = ex.validate_study(study, task_v)
        vd = val.to_dict()
        stab = {"ok": bool(val.ok), "task": task_v, "axes": {}, "lyapunov": vd["lyapunov"],
                "lyapunov_metrics": vd["metrics"]}
        for i, name in enumerate("xy"):
            a = study.axes[i]
            b = a.bound.to_dict()
            pg = check_design(paper_gains(a.smc.gains.nets), a.bound.perturbation, a.bound.delta_eps_um,
                              a.visited, w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz,
                              zeta=a.dynamics.damping_ratio, dt_s=stage.control_period_s,
                              delay_samples=stage.delay_samples, axis=name, gain=a.smc.gain)
            stab["axes"][name] = {"ok": b["ok"], "checks": b["checks"], "perturbation": b["perturbation"],
                                  "delta_eps_um": b["delta_eps_um"], "eta2_um": a.smc.gains.eta2_um,
                                  "bound_um": b["perturbation"]["total_um"] + b["delta_eps_um"],
                                  "paper_gains": {"ok": pg.ok, "checks": pg.to_dict()["checks"]}}
        M["stability"] = stab
        extra["bound_tables"] = {name: a.bound.table() for name, a in zip("xy", study.axes)}

    # ---- Fig. 3
    with progress.step("coupling effect (Fig. 3)"):
        from piezodesign.controllers.pid import PID, PIDGains
        from piezodesign.stage.plant import linear_part
        from piezodesign.stage.simulate import simulate, sine_with_y_drive
        straight = tuple(linear_part(m) for m in study.models)
        loop = PID.for_stage(stage, straight, PIDGains(ki=FIG3_KI_PER_S, name="I"), name="I + straight-line inverse")
        held = simulate(stage, loop, sine_with_y_drive(y_drive=(50.0, 0.0, 10.0)), FIG3_DURATION_S, seed=spec.seed)
        moved = simulate(stage, loop, sine_with_y_drive(), FIG3_DURATION_S, seed=spec.seed)
        mh = held.metrics(FIG3_SETTLE_S)["x"]
        mm = moved.metrics(FIG3_SETTLE_S)["x"]
        M["coupling_effect"] = {
            "controller": "integral correction on a straight-line inverse of the identified models",
            "ki_per_s": FIG3_KI_PER_S, "duration_s": float(FIG3_DURATION_S), "settle_s": FIG3_SETTLE_S,
            "y_held_V": 50.0, "y_drive": "50 + 30 sin 10t V",
            "x_rms_um_y_held": mh["rms_um"], "x_rms_um_y_actuated": mm["rms_um"],
            "x_max_um_y_held": mh["max_um"], "x_max_um_y_actuated": mm["max_um"],
            "ratio": mm["rms_um"] / mh["rms_um"] if mh["rms_um"] > 0 else 0.0,
            "y_range_um_actuated": float(np.ptp(moved.x_um[moved.t_s >= FIG3_SETTLE_S, 1])),
        }
        extra["fig3"] = (held, moved)

    # ---- ablation: the stage's hysteresis made rate-independent
    if ablation:
        with progress.step("ablation: rate-independent stage hysteresis"):
            rates = [a.hysteresis.rate_gain_s_per_V for a in stage.axes]
            if not any(rates):
                M["ablation"] = {"run": False, "skipped": "the stage's hysteresis is rate-independent already"}
            else:
                ri = dataclasses.replace(stage, axes=tuple(
                    dataclasses.replace(a, hysteresis=dataclasses.replace(a.hysteresis, rate_gain_s_per_V=0.0))
                    for a in stage.axes))
                abl = {"run": True, "change": "rate_gain_s_per_V = 0 on each axis of the stage; "
                                              "the same identified models and designed controllers",
                       "stage_rate_gain_s_per_V": rates, "tasks": {}}
                for task in tasks:
                    T = ex.TASKS[task]
                    abl["tasks"][task] = {}
                    for name in ("PI", "SMC+RBF"):
                        try:
                            res, m = ex.run_task(ri, ctrls[name], task, seed=spec.seed)
                        except SimulationError as exc:
                            abl["tasks"][task][name] = {"status": "diverged", "error": str(exc), "axes": {}}
                            continue
                        results["ablation " + name, task] = res
                        abl["tasks"][task][name] = {"status": "ok",
                                                    "axes": _run_dict(res, T.settle_s, ri, m, window)}
                M["ablation"] = abl
    else:
        M["ablation"] = {"run": False, "skipped": "not requested"}

    # plain JSON values from here on (numpy scalars become Python numbers; NaN fails with its key)
    M = fileio.loads_json(fileio.dumps_json(M), source="report metrics")
    return ReportData(M, study, results, extra, list(progress.timings))


# ---------------------------------------------------------------- the summary
class _Numbers:
    """Formats numbers from the metrics dict and records each one it prints."""

    def __init__(self, metrics):
        self.m = metrics
        self.page = ""
        self.printed = []

    def __call__(self, *path, fmt=".3g"):
        v = get_path(self.m, path)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError(f"metrics{list(path)} is {v!r}, not a number")
        text = format(v, fmt)
        self.printed.append((self.page, tuple(path), fmt, text))
        return text


def _exp(M, task, ctrl):
    e = M["experiments"].get(task, {}).get("controllers", {}).get(ctrl)
    return e if e and e["status"] == "ok" else None


def _summary(M, N):
    """Statements comparing the paper's claims with the measured numbers (generated, not written).

    Each statement judges one claim of the paper with a comparison against
    :data:`THRESHOLDS`; a number it prints that is not itself a metric (a ratio, a count) is
    first stored under ``metrics["summary"]["derived"]``, so that every printed number has a
    key path in the metrics file.
    """
    S = M["summary"]
    S["derived"] = {}
    T = S["thresholds"]
    out = []
    tasks = M["report"]["tasks"]
    travel = M["stage"]["travel_um"]

    def th(key, fmt="g"):
        return N("summary", "thresholds", key, fmt=fmt)

    def der(name, value, fmt=".3g"):
        S["derived"][name] = value.item() if isinstance(value, np.generic) else value
        return N("summary", "derived", name, fmt=fmt)

    def add(sid, paper, agrees, finding):
        out.append({"id": sid, "paper": paper, "agrees": agrees, "finding": finding})

    def axes_of(task, ctrl):
        e = _exp(M, task, ctrl)
        return list(e["axes"]) if e else []

    def num(task, ctrl, ax, key="rms_um", fmt=".3g"):
        return N("experiments", task, "controllers", ctrl, "axes", ax, key, fmt=fmt)

    def val(task, ctrl, ax, key="rms_um"):
        return M["experiments"][task]["controllers"][ctrl]["axes"][ax][key]

    # Fig. 10: identification, simulated stage and measured data
    idn = M["identification"]["stage"]
    ok = all(idn[a]["holdout_rms_pct"] < T["identification_rms_pct"] for a in "xy")
    add("identification", "Fig. 10: the modified Prandtl-Ishlinskii model identifies the hysteresis precisely.", ok,
        f"On the simulated stage the identified {idn['x']['kind']} model "
        f"({N('identification', 'stage', 'x', 'n_operators', fmt='d')} operators) is off by "
        f"{N('identification', 'stage', 'x', 'holdout_rms_pct')} % RMS (X) and "
        f"{N('identification', 'stage', 'y', 'holdout_rms_pct')} % RMS (Y) of the output range on held-out data, "
        f"{'below' if ok else 'not below'} the {th('identification_rms_pct')} % taken as precise.")
    dbo = M["identification"]["dbo"]
    if dbo["available"]:
        better = dbo["asymmetric"]["holdout_rms_pct"] < dbo["classical"]["holdout_rms_pct"]
        ok = dbo["asymmetric"]["holdout_rms_pct"] < T["identification_rms_pct"]
        add("identification_dbo", "Fig. 10 on real data: the modified model fits a real actuator.", ok,
            f"On the measured DBO actuator the asymmetric model holds out at "
            f"{N('identification', 'dbo', 'asymmetric', 'holdout_rms_pct')} % RMS "
            f"({N('identification', 'dbo', 'asymmetric', 'holdout_max_pct')} % max), the classical at "
            f"{N('identification', 'dbo', 'classical', 'holdout_rms_pct')} % RMS: the asymmetric model is "
            f"{'better' if better else 'not better'}, and {'below' if ok else 'not below'} the "
            f"{th('identification_rms_pct')} % taken as precise.")
    else:
        add("identification_dbo", "Fig. 10 on real data: the modified model fits a real actuator.", None,
            f"Not judged: {dbo['skipped']}.")

    # Fig. 3
    ce = M["coupling_effect"]
    ok = ce["ratio"] >= T["coupling_factor"]
    add("coupling", "Fig. 3: actuating Y raises the X tracking error of a closed loop (axis coupling).", ok,
        f"With Y driven the X error is {N('coupling_effect', 'x_rms_um_y_actuated')} um RMS against "
        f"{N('coupling_effect', 'x_rms_um_y_held')} um with Y held, {N('coupling_effect', 'ratio')} times "
        f"as large ({'at least' if ok else 'less than'} the {th('coupling_factor')} times taken as a clear effect).")

    # Figs. 11, 13, 19-20: precise tracking
    for task, fig in (("sine_y_driven", "Fig. 11"), ("multisine", "Fig. 13"), ("circle", "Figs. 19-20")):
        if task not in tasks or not _exp(M, task, "SMC+RBF"):
            continue
        axs = axes_of(task, "SMC+RBF")
        pct = {a: 100 * val(task, "SMC+RBF", a) / max(val(task, "SMC+RBF", a, "reference_range_um"), 1e-12)
               for a in axs}
        ok = all(v < T["precise_rms_pct_of_range"] for v in pct.values())
        nums = " and ".join(f"{num(task, 'SMC+RBF', a)} um ({a.upper()}, "
                            f"{der(f'precise_{task}_{a}_pct', pct[a], '.2g')} % of the range)" for a in axs)
        add(f"precise_{task}", f"{fig}: SMC+RBF tracks {M['experiments'][task]['title'].split(': ', 1)[-1]} precisely.",
            ok, f"SMC+RBF tracks with {nums} RMS error, "
            f"{'below' if ok else 'not below'} the {th('precise_rms_pct_of_range')} % of the reference's range "
            "taken as precise.")

    # Fig. 12: the network matters
    pairs = [(t, a) for t in tasks if _exp(M, t, "SMC+RBF") and _exp(M, t, "SMC alone")
             for a in axes_of(t, "SMC+RBF")]
    if pairs:
        f = {(t, a): val(t, "SMC alone", a) / max(val(t, "SMC+RBF", a), 1e-12) for t, a in pairs}
        ok = all(v >= T["network_factor"] for v in f.values())
        t0, a0 = min(f, key=f.get)
        add("network", "Fig. 12 against Fig. 11: without the neural network the error does not converge.", ok,
            f"SMC alone is off by {num(t0, 'SMC alone', a0)} um RMS against {num(t0, 'SMC+RBF', a0)} um with "
            f"the networks on {t0} ({a0.upper()}), {der('network_factor_min', f[t0, a0])} times as much, the "
            f"closest case: on every task it is {'at least' if ok else 'not always'} {th('network_factor')} times worse.")

    # Fig. 14: the bounded control input
    if "multisine" in tasks and _exp(M, "multisine", "SMC+RBF"):
        lo, hi = M["stage"]["v_min_V"], M["stage"]["v_max_V"]
        x = M["experiments"]["multisine"]["controllers"]["SMC+RBF"]["axes"]["x"]
        ok = lo <= x["v_cmd_min_V"] and x["v_cmd_max_V"] <= hi
        add("bounded_input", "Fig. 14: the control input stays bounded.", ok,
            f"On the multi-frequency task the SMC+RBF command stays within "
            f"{num('multisine', 'SMC+RBF', 'x', 'v_cmd_min_V', '.3g')} to "
            f"{num('multisine', 'SMC+RBF', 'x', 'v_cmd_max_V', '.3g')} V ({'inside' if ok else 'outside'} the "
            f"amplifier range {N('stage', 'v_min_V', fmt='g')} to {N('stage', 'v_max_V', fmt='g')} V); its largest "
            f"step in one period is {num('multisine', 'SMC+RBF', 'x', 'max_dv_V', '.3g')} V.")

    # Table 1 as written
    pg = [(t, a) for t in tasks for a in axes_of(t, "SMC+RBF paper gains")]
    div = [t for t in tasks if M["experiments"][t]["controllers"]["SMC+RBF paper gains"]["status"] == "diverged"]
    if pg or div:
        unstable = {(t, a): (val(t, "SMC+RBF paper gains", a, "saturated_fraction") > T["unstable_saturated_fraction"]
                             or val(t, "SMC+RBF paper gains", a, "max_um")
                             > T["unstable_max_error_pct_travel"] / 100 * travel)
                    for t, a in pg}
        n_bad = sum(unstable.values()) + len(div)
        text = (f"The paper's gains as written are unstable on this stage in {der('paper_gains_unstable_runs', n_bad, 'd')}"
                f" of {der('paper_gains_runs', len(pg) + len(div), 'd')} runs (unstable: the voltage at an amplifier "
                f"limit over {th('unstable_saturated_fraction', '.0%')} of the time, an error above "
                f"{th('unstable_max_error_pct_travel')} % of the travel, or a diverged simulation).")
        if pg:
            t0, a0 = max(pg, key=lambda k: val(k[0], "SMC+RBF paper gains", k[1], "saturated_fraction"))
            c = "SMC+RBF paper gains"
            text += (f" On {t0} ({a0.upper()}) the error reaches {num(t0, c, a0, 'max_um')} um with the voltage at a "
                     f"limit {num(t0, c, a0, 'saturated_fraction', '.0%')} of the time and chattering of "
                     f"{num(t0, c, a0, 'chatter_v_per_s')} V/s.")
        checks = M["stability"]["axes"]["x"]["paper_gains"]["checks"]
        failing = sorted((k for k, c in enumerate(checks) if not c["ok"]),
                         key=lambda k: "sampling" not in checks[k]["name"])   # the sampling check first
        if failing:
            k = failing[0]
            text += (f" The stability conditions predict it for X: '{checks[k]['name'].split(': ', 1)[-1]}' is "
                     f"{N('stability', 'axes', 'x', 'paper_gains', 'checks', k, 'value', fmt='.4g')} against a limit of "
                     f"{N('stability', 'axes', 'x', 'paper_gains', 'checks', k, 'limit', fmt='.4g')}.")
        elif n_bad:
            text += " The stability conditions do not predict it."
        add("paper_gains", "Table 1: the paper's gains give precise tracking (on the authors' rig).", n_bad == 0, text)

    # Fig. 16: PD poor; Fig. 17: PI better than PD; Fig. 18: the proposed controller best
    both = [(t, a) for t in tasks if _exp(M, t, "PD") and _exp(M, t, "SMC+RBF") for a in axes_of(t, "SMC+RBF")]
    if both:
        f = {k: val(k[0], "PD", k[1]) / max(val(k[0], "SMC+RBF", k[1]), 1e-12) for k in both}
        ok = all(v >= T["pd_poor_factor"] for v in f.values())
        t0, a0 = min(f, key=f.get)
        add("pd_poor", "Fig. 16: PD with inverse feedforward tracks poorly.", ok,
            f"PD leaves {num(t0, 'PD', a0)} um RMS on {t0} ({a0.upper()}), {der('pd_factor_min', f[t0, a0])} times "
            f"SMC+RBF's {num(t0, 'SMC+RBF', a0)} um in the closest case ({'at least' if ok else 'less than'} "
            f"{th('pd_poor_factor')} times on every task).")
    trip = [(t, a) for t in tasks if all(_exp(M, t, c) for c in ("PD", "PI", "SMC+RBF"))
            for a in axes_of(t, "SMC+RBF")]
    if trip:
        pi_better = all(val(t, "PI", a) < val(t, "PD", a) for t, a in trip)
        wins = [(t, a) for t, a in trip if val(t, "PI", a) < val(t, "SMC+RBF", a)]
        add("pi_vs_pd", "Fig. 17: PI reduces the error considerably against PD, but does not track perfectly.",
            pi_better and len(wins) < len(trip),
            "PI leaves " + ", ".join(f"{num(t, 'PI', a)} um ({t} {a.upper()})" for t, a in trip)
            + f" RMS: {'below' if pi_better else 'not always below'} PD on every task, and "
            + (f"below SMC+RBF on {der('pi_beats_smc', len(wins), 'd')} of them." if wins else "above SMC+RBF on all."))
        best = {}
        for t, a in trip:
            cands = {c: val(t, c, a) for c in _CONTROLLERS + (_FF,) if _exp(M, t, c) and a in axes_of(t, c)}
            best[t, a] = min(cands, key=cands.get)
        n_best = sum(1 for v in best.values() if v == "SMC+RBF")
        others = sorted({f"{v} on {t} ({a.upper()})" for (t, a), v in best.items() if v != "SMC+RBF"})
        add("proposed_best", "Fig. 18: the proposed SMC+RBF controller tracks best.", n_best == len(trip),
            f"SMC+RBF has the lowest RMS error of all controllers on {der('smc_best_count', n_best, 'd')} of "
            f"{der('smc_best_of', len(trip), 'd')} task axes" + (f"; best elsewhere: {', '.join(others)}." if others else "."))

    # PI bursts and their cause
    if any(_exp(M, t, "PI") for t in tasks):
        pib = [(t, a) for t in tasks if _exp(M, t, "PI") for a in axes_of(t, "PI")
               if val(t, "PI", a, "burst_fraction") > T["burst_fraction"]]
        claim = "Fig. 17: PI lacks robustness to the sensor noise and the axis coupling."
        if not pib:
            add("pi_bursts", claim, None, "Not judged: no bursts in the PI error on any task (more than "
                f"{th('burst_fraction', '.0%')} of the windows in a burst).")
        else:
            t0, a0 = max(pib, key=lambda k: val(k[0], "PI", k[1], "burst_fraction"))
            text = (f"The PI error has sporadic bursts on {der('pi_burst_axes', len(pib), 'd')} task axes: on {t0} "
                    f"({a0.upper()}) its largest error {num(t0, 'PI', a0, 'max_um')} um is "
                    f"{num(t0, 'PI', a0, 'crest_factor', '.2g')} times its RMS, and "
                    f"{num(t0, 'PI', a0, 'burst_fraction', '.0%')} of its {th('burst_window_s')} s windows are in a "
                    f"burst (RMS above {th('burst_window_factor')} times the median window and "
                    f"{th('burst_min_pct_of_range')} % of the reference's range).")
            agrees = None
            ab = M["ablation"]
            if ab.get("run") and t0 in ab["tasks"] and ab["tasks"][t0]["PI"]["status"] == "ok":
                r_ab = ab["tasks"][t0]["PI"]["axes"][a0]["rms_um"]
                cause = r_ab <= T["ablation_factor"] * val(t0, "PI", a0)
                agrees = not cause
                text += (f" With the stage's hysteresis made rate-independent the same PI gives "
                         f"{N('ablation', 'tasks', t0, 'PI', 'axes', a0, 'rms_um')} um RMS (bursts in "
                         f"{N('ablation', 'tasks', t0, 'PI', 'axes', a0, 'burst_fraction', fmt='.0%')} of the windows): "
                         + ("the stage's rate-dependent hysteresis accounts for the bursts, not the sensor noise or "
                            "the coupling the paper names." if cause else
                            "the rate dependence does not account for them."))
            else:
                text += " Their cause is not judged (no ablation run on this task)."
            add("pi_bursts", claim, agrees, text)

    # stability
    st = M["stability"]
    lyap_ok = all(v["ok"] for v in st["lyapunov"].values())
    n_checks = sum(len(st["axes"][a]["checks"]) for a in "xy")
    n_ok = sum(c["ok"] for a in "xy" for c in st["axes"][a]["checks"])
    add("stability", "Section 3.3: with eta2 > |P| + delta_eps the Lyapunov function decreases (Eq. 29).",
        bool(st["ok"]),
        f"{der('conditions_holding', n_ok, 'd')} of {der('conditions', n_checks, 'd')} conditions of the designed "
        f"gains hold (on X, eta2 = {N('stability', 'axes', 'x', 'eta2_um')} um against |P| + delta_eps = "
        f"{N('stability', 'axes', 'x', 'bound_um')} um); the Lyapunov function "
        f"{'does not increase' if lyap_ok else 'increases'} outside the boundary layer along the {st['task']} task"
        + ("; the check is empty there, since |S| never left the boundary layer."
           if all(v["n_outside"] == 0 for v in st["lyapunov"].values()) else "."))
    return out


# ---------------------------------------------------------------- pages
class _Page:
    """An A4 page: a header, an optional figure region, a text region and a footer."""

    def __init__(self, title, plot_frac=0.55, *, subtitle=None):
        from matplotlib.figure import Figure
        W, H = _PAGE_IN
        self.fig = Figure(figsize=_PAGE_IN, layout="constrained")
        head, foot = 0.8, 0.45
        body = H - head - foot
        plot_h = body * plot_frac
        text_h = body - plot_h
        ratios = [head] + ([plot_h] if plot_frac > 0 else []) + [text_h, foot]
        subs = self.fig.subfigures(len(ratios), 1, height_ratios=ratios, hspace=0.0)
        self.header, self.footer = subs[0], subs[-1]
        self.plot = subs[1] if plot_frac > 0 else None
        self.text_sub = subs[-2]
        self.title = title
        # about 0.6 em per character of bold DejaVu Sans: shrink a long title to the line
        size = min(13.5, (W - 2 * _MARGIN_IN) * 72.0 / (0.62 * max(len(title), 1)))
        self.header.text(_MARGIN_IN / W, 0.42, _units(title), fontsize=size, weight="bold", ha="left",
                         va="center")
        if subtitle:
            self.header.text(_MARGIN_IN / W, 0.08, subtitle, fontsize=9, ha="left", va="center", color="0.3")
        self.ax = self.text_sub.add_axes([_MARGIN_IN / W, 0.0, 1 - 2 * _MARGIN_IN / W, 1.0])
        self.ax.set_axis_off()
        self.width_in = W - 2 * _MARGIN_IN
        self.height_in = text_h
        self.y = 0.98
        self.overflow = False

    def text(self, s, size=9.0, **kw):
        width = int(100 * 9.0 / size * self.width_in / 7.07)
        self.y = _draw_text(self, _units(s), size, width, **kw)
        self._check()

    def gap(self, lines=0.6):
        self.y -= lines * 9.0 * 1.38 / 72.0 / self.height_in

    def heading(self, s):
        self.gap(0.3)
        self.text(s, size=10.0, weight="bold")

    def table(self, columns, rows, **kw):
        from piezodesign.plotting import draw_table
        kw.setdefault("fontsize", 8.0)
        columns = [_units(c) for c in columns]
        rows = [[_units(c) for c in r] for r in rows]
        self.y = draw_table(self.ax, self.y, columns, rows, height_in=self.height_in,
                            width_in=self.width_in, **kw) - 0.004
        self._check()

    def _check(self):
        if self.y < -0.005:
            self.overflow = True

    def finish(self, k, n, label):
        W = _PAGE_IN[0]
        self.footer.text(_MARGIN_IN / W, 0.5, label, fontsize=7.5, color="0.45", ha="left", va="center")
        self.footer.text(1 - _MARGIN_IN / W, 0.5, f"page {k} of {n}", fontsize=7.5, color="0.45",
                         ha="right", va="center")


_UM = re.compile(r"\bum\b")


def _units(s):
    """Text as printed: the ASCII 'um' of the code and metrics becomes the micro sign."""
    return _UM.sub("\u00b5m", str(s))


def _draw_text(page, s, size, width, **kw):
    from piezodesign.plotting import draw_text
    return draw_text(page.ax, page.y, s, fontsize=size, height_in=page.height_in, width_chars=width, **kw)


def _run_rows(N, M, task, ctrls, keys=("rms_um", "max_um", "chatter_v_per_s", "max_dv_V"), fmts=None):
    fmts = fmts or {}
    rows = []
    for c in ctrls:
        e = M["experiments"][task]["controllers"].get(c)
        if e is None:
            continue
        if e["status"] != "ok":
            rows.append([c, "-", "diverged"] + ["-"] * (len(keys) - 1))
            continue
        for ax in e["axes"]:
            rows.append([c, ax.upper()] + [N("experiments", task, "controllers", c, "axes", ax, k,
                                             fmt=fmts.get(k, ".3g")) for k in keys])
    return rows


_RUN_COLS = ["controller", "axis", "RMS error (um)", "max error (um)", "chattering (V/s)", "largest step (V)"]


def _pages(data, M, N):
    """The report's pages: a list of ``(title, plot_frac, draw(page))``."""
    from piezodesign import plotting as P
    ex_tasks = M["report"]["tasks"]
    st = M["stage"]
    R = data.results
    E = M["experiments"]
    mp = _MAX_POINTS
    pages = []
    contents = []          # the page titles, filled in once every page is known

    def page(title, plot_frac=0.55, subtitle=None):
        def deco(fn):
            pages.append((title, plot_frac, subtitle, fn))
            return fn
        return deco

    # ---- title and summary
    @page("Paper report: robust control of a 2-axis piezo stage", 0.0,
          subtitle="The experiments of the paper (shared/paper.md) run on a simulated stage")
    def _(p):
        p.text(M["report"]["title"], size=11, weight="bold")
        p.gap()
        p.text(f"Stage: {M['report']['stage_source']}.")
        p.text(f"Experiments: {', '.join(ex_tasks)}; controllers: {', '.join(M['report']['controllers'])}.")
        p.text(f"piezodesign {M['report']['package_version']}"
               + (f", built {M['report']['creation_date']}" if M['report']['creation_date'] else "") + ".")
        p.gap()
        p.text("Every number in this report is read from the metrics file written beside it (same name, .json; "
               "schema in reports/metrics_schema.md), produced by the same run. The summary on the next page is "
               "generated from those numbers by fixed thresholds; it is not written in advance.")
        p.gap()
        p.text("What is simulated and what is not (reading note 8 of the paper): the authors ran a P-615 NanoCube "
               "on a dSPACE DS1104. Here a simulated stage, whose 'true' hysteresis, creep, coupling, noise and "
               "delay differ from the models the controllers are designed with, stands in for it. Every model the "
               "design uses is identified on that stage; the stage's own parameters are never read by the design, "
               "except its control period, delay and amplifier range.")
        p.heading("Contents")
        for k, t in enumerate(contents, start=1):
            p.text(f"{k:>3}   {t}", size=9)

    @page("Summary: where the simulation agrees with the paper", 0.0,
          subtitle="Generated from the measured numbers; thresholds in the metrics file (summary.thresholds)")
    def _(p):
        S = M["summary"]
        p.text(f"{N('summary', 'n_agree', fmt='d')} statements agree with the paper, "
               f"{N('summary', 'n_differ', fmt='d')} differ, {N('summary', 'n_not_judged', fmt='d')} are not "
               "judged.", size=10, weight="bold")
        for s in S["statements"]:
            tag = {True: "[agrees]", False: "[differs]", None: "[not judged]"}[s["agrees"]]
            color = {True: "#1a6b1a", False: "#a11d1d", None: "0.35"}[s["agrees"]]
            p.gap(0.5)
            p.text(f"{tag}  {s['paper']}", size=9, weight="bold", color=color)
            p.text(s["finding"], size=8.8, indent=0.02)
        d = M["design"]["axes"]["x"]
        p.gap(0.5)
        p.text("How this run's set-up differs from the paper's: the networks start from "
               f"{'the offline fit W* of G' if d['initial_weights'] != 'zero' else 'zero weights (as in the paper)'}"
               "; a boundary layer, a filtered velocity and bounded adaptation replace sgn(S), the raw velocity "
               "and the unbounded law of the paper (the 'paper gains' controller runs without them).",
               size=8.5, color="0.25")

    # ---- 1. the stage
    @page("1. The stage and its assumptions", 0.0)
    def _(p):
        p.text(f"{st['source']}. The two axes are written per unit stiffness (displacement-equivalent inputs, um).")
        rows = []
        for k, label, unit in (("mass_kg", "moving mass", "kg"), ("stiffness_N_per_m", "stiffness", "N/m"),
                               ("damping_N_s_per_m", "damping", "N s/m"), ("natural_freq_Hz", "natural frequency", "Hz"),
                               ("damping_ratio", "damping ratio", "-")):
            rows.append([label, unit] + [N("stage", "axes", a, k, fmt=".4g") for a in "xy"])
        for k, label in (("n_operators", "true hysteresis: play operators"), ("n_deadzones", "true hysteresis: dead-zones")):
            rows.append([label, "-"] + [N("stage", "axes", a, "hysteresis", k, fmt="d") for a in "xy"])
        rows.append(["true hysteresis: rate gain", "s/V"] + [N("stage", "axes", a, "hysteresis", "rate_gain_s_per_V", fmt=".3g") for a in "xy"])
        rows.append(["coupling a_1, a_2 (of the other axis)", "-"] +
                    [", ".join(N("stage", "coupling", i, j, fmt=".3g") for j in range(len(st["coupling"][i])))
                     or "none" for i in range(2)])
        rows.append(["perturbation amplitude", "um"] + [N("stage", "perturbation_um", i) for i in range(2)])
        rows.append(["perturbation frequency", "Hz"] + [N("stage", "perturbation_freq_Hz", i) for i in range(2)])
        p.table(["per axis", "unit", "X", "Y"], rows)
        p.gap()
        rows = [["control period", "s", N("stage", "control_period_s")],
                ["travel (coupling length scale L)", "um", N("stage", "travel_um")],
                ["creep", "% per decade", N("stage", "creep_pct_per_decade")],
                ["sensor noise", "um RMS", N("stage", "noise_rms_um")],
                ["computation delay", "periods", N("stage", "delay_samples", fmt="d")],
                ["amplifier range", "V", f"{N('stage', 'v_min_V')} to {N('stage', 'v_max_V')}"],
                ["amplifier slew limit", "V/s", N("stage", "slew_V_per_s")]]
        p.table(["stage", "unit", "value"], rows)
        p.heading("Where each figure comes from (Stage.notes)")
        for k, v in st["notes"].items():
            p.text(f"{k}: {v}", size=8.3)

    # ---- 2. linear model
    @page("2. The linearised model of the compensated stage (Eq. 10)", 0.5)
    def _(p):
        P.fig_bode(data.extra["linear"]["stage"], margins=False, target=p.plot,
                   title="Stage after inverse compensation, coupling linearised at ("
                         f"{N('linear_model', 'operating_point_um', 0, fmt='g')}, "
                         f"{N('linear_model', 'operating_point_um', 1, fmt='g')}) um")
        p.text("plant.linearize: inputs u_x, u_y (um after the inverse), outputs x, y (um); the off-diagonal lines are "
               "the axis coupling. Creep, delay and noise are not part of this model.")
        lin = M["linear_model"]
        rows = []
        for a in "xy":
            for k, z in enumerate(lin["axes"][a]["poles"]):
                rows.append([f"{a.upper()} alone (plant.axis_model)", N("linear_model", "axes", a, "poles", k, 0, fmt=".5g"),
                             N("linear_model", "axes", a, "poles", k, 1, fmt=".5g")])
        for k, z in enumerate(lin["coupled_poles"]):
            rows.append(["coupled 2x2 (plant.linearize)", N("linear_model", "coupled_poles", k, 0, fmt=".5g"),
                         N("linear_model", "coupled_poles", k, 1, fmt=".5g")])
        p.table(["poles (rad/s)", "real part", "imaginary part"], rows)
        p.gap()
        rows = []
        idn = M["identification"]["stage"]
        for a in "xy":
            rows.append([a.upper(), N("identification", "stage", a, "true_natural_freq_Hz", fmt=".4g"),
                         N("identification", "stage", a, "natural_freq_Hz", fmt=".4g"),
                         N("identification", "stage", a, "true_damping_ratio", fmt=".3g"),
                         N("identification", "stage", a, "damping_ratio", fmt=".3g"),
                         " / ".join(N("identification", "stage", a, "small_signal_gains", k, fmt=".3g")
                                    for k in range(len(idn[a]["small_signal_gains"])))])
        p.table(["axis", "f_n true (Hz)", "f_n identified (Hz)", "zeta true", "zeta identified",
                 "small-signal gains through the inverse"], rows)

    @page("2. The designed SMC+RBF loop, linearised", 0.5)
    def _(p):
        P.fig_bode(data.extra["linear"]["loops"]["x"], target=p.plot,
                   title="X loop transfer function L(z) of SMC+RBF (smc_design.smc_loop)", freq_range_Hz=(1.0, 4999.0))
        p.text("The sliding-mode loop with the boundary layer made linear, the networks lumped into one integrator of gain "
               "K_I, the velocity filter, the computation delay and the zero-order-hold plant, as the design checks it "
               "(python-control). Margins as designed:")
        rows = []
        for a in "xy":
            L = M["linear_model"]["smc_loop"][a]
            rows.append([a.upper(),
                         N("linear_model", "smc_loop", a, "gain_margin_dB", fmt=".3g") if L["gain_margin_dB"] is not None else "infinite",
                         N("linear_model", "smc_loop", a, "phase_margin_deg", fmt=".3g") if L["phase_margin_deg"] is not None else "infinite",
                         N("linear_model", "smc_loop", a, "max_pole_radius", fmt=".5g"),
                         N("linear_model", "smc_loop", a, "w_S_rad_s", fmt=".4g"),
                         N("linear_model", "smc_loop", a, "K_I_per_s", fmt=".4g"),
                         N("linear_model", "smc_loop", a, "gain", fmt=".3g")])
        p.table(["axis", "gain margin (dB)", "phase margin (deg)", "closed-loop max |z|", "w_S (rad/s)",
                 "K_I (1/s)", "plant gain"], rows)
        p.gap()
        p.text(f"Required: gain margin at least {N('report', 'design_spec', 'gain_margin_dB', fmt='g')} dB, phase "
               f"margin at least {N('report', 'design_spec', 'phase_margin_deg', fmt='g')} deg (DesignSpec).")

    # ---- 3. identification
    @page("3. Hysteresis identification on the simulated stage (Figs. 9, 10)", 0.6)
    def _(p):
        t, v, y, ym, split = data.extra["ident_records"]["x"]
        top, bottom = p.plot.subfigures(2, 1, height_ratios=[1.0, 1.3])
        P.fig_identification_input(t, v, split, target=top, max_points=mp,
                                   title="Fig. 9: identification input, X axis (triangle 0-100 V at 0.125 Hz, then minor loops)")
        P.fig_hysteresis_fit(t, v, y, ym, split, target=bottom, max_points=mp,
                             title="Fig. 10: identified model against the simulated stage, X axis")
        p.text("The Fig. 9 triangle alone reverses only at 0 and 100 V; minor loops follow it so that the slope after a "
               "mid-range reversal is identified too. The last part (holdout) is never fitted. Errors in % of the output "
               "range of the data they are measured on:")
        rows = []
        for a in "xy":
            rows.append([a.upper(), M["identification"]["stage"][a]["kind"],
                         N("identification", "stage", a, "n_operators", fmt="d"),
                         N("identification", "stage", a, "train_rms_pct"), N("identification", "stage", a, "train_max_pct"),
                         N("identification", "stage", a, "holdout_rms_pct"), N("identification", "stage", a, "holdout_max_pct"),
                         N("identification", "stage", a, "output_range_um", fmt=".4g")])
        p.table(["axis", "model", "operators", "train RMS %", "train max %", "holdout RMS %", "holdout max %",
                 "range (um)"], rows)
        a = M["identification"]["stage"]["x"]
        p.gap()
        p.text(f"The stage's true hysteresis is {a['true_kind']} with "
               f"{N('identification', 'stage', 'x', 'true_n_operators', fmt='d')} operators, so the "
               "identified model is not the true one. Identified coupling a_1, a_2 (true in brackets): "
               + "; ".join(f"{ax.upper()} " + ", ".join(
                   f"{N('identification', 'stage', ax, 'coupling', k)} ({N('identification', 'stage', ax, 'true_coupling', k)})"
                   for k in range(min(len(M['identification']['stage'][ax]['coupling']),
                                      len(M['identification']['stage'][ax]['true_coupling']))))
                   for ax in "xy") + ".", size=8.5)
        if not all(M["identification"]["stage"][ax]["record_matches_fit"] for ax in "xy"):
            p.text("Note: the record drawn here was re-simulated and does not reproduce the fit's training error "
                   "exactly; the table's numbers are those of the fit.", size=8.5, color="#a11d1d")

    @page("3. Hysteresis identification on measured data (DBO actuator)",
          0.45 if M["identification"]["dbo"]["available"] else 0.0)
    def _(p):
        d = M["identification"]["dbo"]
        if not d["available"]:
            p.text(f"Skipped: {d['skipped']}.", size=11, weight="bold", color="#a11d1d")
            p.text("The metrics file records identification.dbo.available = false. Set PIEZODESIGN_DBO_DIR (or "
                   "'piezodesign report --data DIR') to include the measured data.")
            return
        t, v, y, ym, split = data.extra["dbo_record"]
        P.fig_hysteresis_fit(t, v, y, ym, split, target=p.plot, max_points=mp,
                             input_label="command (DAQ V)", output_label="sensor (\u00b5m)",
                             title="Asymmetric model against the measured DBO loop (1 Hz sine, 200 Hz sampling)")
        p.text(f"Real measurements of a piezo micromanipulator (shared/data/dbo, MIT licence): "
               f"{d['source']}. Rows {N('identification', 'dbo', 'train_rows', 0, fmt='d')} to "
               f"{N('identification', 'dbo', 'train_rows', 1, fmt='d')} (0-based, end excluded) train, rows from "
               f"{N('identification', 'dbo', 'holdout_start_row', fmt='d')} hold out, as scripts/identify_dbo.py; "
               "the lag between command and sensor is chosen from 0..3 samples by the training fit.")
        rows = []
        for kind in ("classical", "asymmetric"):
            rows.append([kind, N("identification", "dbo", kind, "n_operators", fmt="d"),
                         N("identification", "dbo", kind, "lag_samples", fmt="d"),
                         N("identification", "dbo", kind, "train_rms_pct"), N("identification", "dbo", kind, "train_max_pct"),
                         N("identification", "dbo", kind, "holdout_rms_pct"), N("identification", "dbo", kind, "holdout_max_pct")])
        p.table(["model", "operators", "lag", "train RMS %", "train max %", "holdout RMS %", "holdout max %"], rows)

    # ---- 4. inverse feedforward
    @page("4. Inverse feedforward alone (Fig. 6, Eq. 8)", 0.5)
    def _(p):
        t0 = ex_tasks[0]
        res = R[_FF, t0]
        P.fig_tracking(res, 0, target=p.plot, max_points=mp, settle_s=E[t0]["settle_s"],
                       title=f"Inverse feedforward alone, {t0}: v = H^-1(x_d), no feedback")
        p.text("Open loop through the identified inverse (controllers.InverseFeedforward). What remains is the residual "
               "the feedback must remove: the model error, creep, rate dependence, coupling and the perturbation.")
        p.table(["task"] + _RUN_COLS[1:], [[t] + r[1:] for t in ex_tasks for r in _run_rows(N, M, t, (_FF,))],
                align=["left", "left", "right", "right", "right", "right"])

    # ---- 5. gains
    @page("5. Designed gains beside the paper's Tables 1 and 2", 0.0)
    def _(p):
        D = M["design"]
        rows = [["lambda", "1/s", N("design", "paper_table1", "lambda", fmt="g"), "as Table 1"] +
                [N("design", "axes", a, "lambda_per_s", fmt=".4g") for a in "xy"],
                ["eta1", "s", N("design", "paper_table1", "eta1", fmt="g"), "as Table 1"] +
                [N("design", "axes", a, "eta1_s", fmt=".4g") for a in "xy"],
                ["eta2", "um", N("design", "paper_table1", "eta2", fmt="g"), "as Table 1"] +
                [N("design", "axes", a, "eta2_um", fmt=".4g") for a in "xy"]]
        for k in range(4):
            rows.append([f"K_{k + 1}", "-", N("design", "paper_table1", "K", k, fmt="g"),
                         f"{N('design', 'paper_table2', 'x', k, fmt='g')} / {N('design', 'paper_table2', 'y', k, fmt='g')}"] +
                        [N("design", "axes", a, "K", k, fmt=".4g") for a in "xy"])
        rows.append(["bias gain", "-", "1", "1"] + [N("design", "axes", a, "gamma_bias", fmt=".4g") for a in "xy"])
        rows.append(["boundary layer phi", "um/s", "none (sgn)", "none"] +
                    [N("design", "axes", a, "boundary_layer_um_per_s", fmt=".4g") for a in "xy"])
        rows.append(["velocity filter", "s", "none", "none"] + [N("design", "axes", a, "velocity_filter_s", fmt=".3g") for a in "xy"])
        p.table(["gain", "unit", "paper Table 1", "Table 2 (X / Y)", "designed X", "designed Y"], rows)
        p.gap()
        p.text("Reading note 4: the paper gives its gains without units, in the internal scaling of the authors' dSPACE "
               "model. Here the controller works per unit stiffness (G, eta2, |P|, delta_eps in um; eta1 in s; lambda in "
               "1/s; the adaptation gains dimensionless). The designed gains come from the identified plant's own scale "
               "by this mapping (smc_design.design_smc, X axis):", size=8.8)
        for k, v in D["axes"]["x"]["mapping"].items():
            p.text(f"{k}: {v}", size=8.2, indent=0.02)
        p.heading("PD and PI comparators (tuning.best_pd, tuning.tune_pi)")
        rows = []
        for kind in ("pd", "pi"):
            for a in "xy":
                rows.append([kind.upper(), a.upper()] + [N("design", "axes", a, kind, k, fmt=".4g") for k in ("kp", "ki", "kd", "tf_s")])
        p.table(["controller", "axis", "kp", "ki (1/s)", "kd (s)", "filter (s)"], rows)

    t_pg = "sine_y_driven" if "sine_y_driven" in ex_tasks else ex_tasks[0]

    @page("5. The paper's gains as written, on this stage", 0.5 if ("SMC+RBF paper gains", t_pg) in R else 0.0)
    def _(p):
        if ("SMC+RBF paper gains", t_pg) in R:
            res = R["SMC+RBF paper gains", t_pg]
            P.fig_tracking(res, 0, target=p.plot, max_points=mp, settle_s=E[t_pg]["settle_s"],
                           title=f"SMC+RBF with Table 1 as written, {t_pg}")
        p.text("Table 1 run as written: sgn(S), the raw velocity, the adaptation gains of Eq. (31), no bounds "
               "(smc_design.paper_gains), with the same identified inverse.")
        rows = [[t] + r[1:] for t in ex_tasks for r in _run_rows(N, M, t, ("SMC+RBF paper gains",),
                                                                  ("rms_um", "max_um", "chatter_v_per_s", "saturated_fraction"),
                                                                  fmts={"saturated_fraction": ".1%"})]
        p.table(["task", "axis", "RMS error (um)", "max error (um)", "chattering (V/s)", "time at a voltage limit"],
                rows, align=["left", "left", "right", "right", "right", "right"])
        p.heading("The stability conditions evaluated for the paper's gains (X axis)")
        ch = M["stability"]["axes"]["x"]["paper_gains"]["checks"]
        rows = [[c["name"].split(": ", 1)[-1], N("stability", "axes", "x", "paper_gains", "checks", k, "value", fmt=".4g"),
                 c["sense"], N("stability", "axes", "x", "paper_gains", "checks", k, "limit", fmt=".4g"),
                 "yes" if c["ok"] else "NO"] for k, c in enumerate(ch)]
        p.table(["condition", "value", "", "limit", "holds"], rows, highlight=[not c["ok"] for c in ch],
                align=["left", "right", "center", "right", "center"])

    # ---- 6. stability
    @page("6. Stability: eta2 > |P| + delta_eps (Eq. 29) and the Lyapunov check", 0.0)
    def _(p):
        S = M["stability"]
        for a in "xy":
            A = S["axes"][a]
            p.heading(f"{a.upper()} axis: {'every condition holds' if A['ok'] else 'a condition FAILS'}")
            p.text(f"|P| = {N('stability', 'axes', a, 'perturbation', 'total_um', fmt='.4g')} um: held-out hysteresis error "
                   f"{N('stability', 'axes', a, 'perturbation', 'hysteresis_um', fmt='.4g')} um + perturbation "
                   f"{N('stability', 'axes', a, 'perturbation', 'disturbance_um', fmt='.4g')} um + creep "
                   f"{N('stability', 'axes', a, 'perturbation', 'creep_um', fmt='.4g')} um; delta_eps = "
                   f"{N('stability', 'axes', a, 'delta_eps_um', fmt='.4g')} um (offline network fit to G); eta2 = "
                   f"{N('stability', 'axes', a, 'eta2_um', fmt='.4g')} um.", size=8.5)
            rows = [[c["name"].split(": ", 1)[-1], N("stability", "axes", a, "checks", k, "value", fmt=".5g"), c["sense"],
                     N("stability", "axes", a, "checks", k, "limit", fmt=".5g"),
                     N("stability", "axes", a, "checks", k, "margin", fmt=".4g"), "yes" if c["ok"] else "NO"]
                    for k, c in enumerate(A["checks"])]
            p.table(["condition", "value", "", "limit", "margin", "holds"], rows,
                    highlight=[not c["ok"] for c in A["checks"]],
                    align=["left", "right", "center", "right", "right", "center"])
        p.heading(f"Lyapunov function (26) along the {S['task']} task (experiments.validate_study)")
        rows = []
        for a, c in S["lyapunov"].items():
            rows.append([a.upper(), N("stability", "lyapunov", a, "boundary_um_per_s", fmt=".4g"),
                         N("stability", "lyapunov", a, "n_outside", fmt="d"),
                         N("stability", "lyapunov", a, "n_increasing", fmt="d"),
                         N("stability", "lyapunov", a, "max_increase", fmt=".3g"),
                         "yes" if c["ok"] else "NO"])
        p.table(["axis", "boundary |S| (um/s)", "samples outside", "of them V increasing", "largest increase", "ok"],
                rows, highlight=[not c["ok"] for c in S["lyapunov"].values()])
        p.text("V must not increase while |S| is outside the boundary layer (one control period's reach for sgn). "
               "When |S| never leaves the layer there is nothing outside to judge.", size=8.3)

    # ---- 7. Fig. 3
    @page("7. The effect of axis coupling (Fig. 3)", 0.5)
    def _(p):
        held, moved = data.extra["fig3"]
        P.fig_coupling_effect(held, moved, 0, FIG3_SETTLE_S, target=p.plot, max_points=mp)
        ce = M["coupling_effect"]
        p.text(f"A simple closed loop tracks x_d = 40 + 30 sin t: an integral correction (ki = "
               f"{N('coupling_effect', 'ki_per_s', fmt='g')} 1/s) on a straight-line inverse of the identified models. Y is "
               f"held at {N('coupling_effect', 'y_held_V', fmt='g')} V or driven by {ce['y_drive']} (Y then moves "
               f"{N('coupling_effect', 'y_range_um_actuated', fmt='.3g')} um peak to peak).")
        rows = [["Y held", N("coupling_effect", "x_rms_um_y_held"), N("coupling_effect", "x_max_um_y_held")],
                ["Y actuated", N("coupling_effect", "x_rms_um_y_actuated"), N("coupling_effect", "x_max_um_y_actuated")]]
        p.table(["", "X RMS error (um)", "X max error (um)"], rows)
        p.text(f"Ratio of the RMS errors: {N('coupling_effect', 'ratio', fmt='.3g')} (measured after "
               f"{N('coupling_effect', 'settle_s', fmt='g')} s).")

    # ---- 8. experiment 4.1
    def tracking_page(title, ctrl, task, note, axis=0):
        if task not in ex_tasks or (ctrl, task) not in R:
            return

        @page(title, 0.55)
        def _(p):
            P.fig_tracking(R[ctrl, task], axis, target=p.plot, max_points=mp, settle_s=E[task]["settle_s"],
                           title=f"{ctrl}: {E[task]['title']}")
            p.text(note)
            p.table(_RUN_COLS, _run_rows(N, M, task, (ctrl,)))
            p.text(f"Measured after the first {N('experiments', task, 'settle_s', fmt='.3g')} s (grey), over "
                   f"{N('experiments', task, 'duration_s', fmt='.3g')} s in all.", size=8.3)

    tracking_page("8. Experiment 4.1: SMC+RBF, x_d = 40 + 30 sin t with Y driven (Fig. 11)", "SMC+RBF",
                  "sine_y_driven", "Y is driven open loop by V_y = 50 + 30 sin 10t while SMC+RBF tracks X (Table 1 "
                  "structure, gains designed from the identified plant).")
    tracking_page("8. Experiment 4.1: sliding-mode control alone (Fig. 12)", "SMC alone", "sine_y_driven",
                  "The same controller without the networks' estimate of G (use_rbf off): what the networks buy.")
    tracking_page("8. Experiment 4.1: a multi-frequency reference (Fig. 13)", "SMC+RBF", "multisine",
                  "x_d = 70 + 10.5 (sin 5t + sin 7t + sin 10t) um; Y held at 0 V.")
    if "multisine" in ex_tasks:
        @page("8. Experiment 4.1: the bounded control input (Fig. 14)", 0.55)
        def _(p):
            P.fig_voltage(R["SMC+RBF", "multisine"], target=p.plot, max_points=mp, settle_s=E["multisine"]["settle_s"],
                          v_range_V=(st["v_min_V"], st["v_max_V"]), title="SMC+RBF on the multi-frequency task: voltages")
            rows = [[c, a.upper(), N("experiments", "multisine", "controllers", c, "axes", a, "v_cmd_min_V", fmt=".4g"),
                     N("experiments", "multisine", "controllers", c, "axes", a, "v_cmd_max_V", fmt=".4g"),
                     N("experiments", "multisine", "controllers", c, "axes", a, "max_dv_V", fmt=".3g"),
                     N("experiments", "multisine", "controllers", c, "axes", a, "saturated_fraction", fmt=".1%")]
                    for c in ("SMC+RBF",) if _exp(M, "multisine", c) for a in E["multisine"]["controllers"][c]["axes"]]
            p.text(f"Amplifier range {N('stage', 'v_min_V', fmt='g')} to {N('stage', 'v_max_V', fmt='g')} V (dotted). "
                   "Y (bottom) is held open loop.")
            p.table(["controller", "axis", "min command (V)", "max command (V)", "largest step (V)",
                     "time at a limit"], rows)

    # ---- 9. experiment 4.2
    tracking_page("9. Experiment 4.2: PD with inverse feedforward (Fig. 16)", "PD", "sine_y_driven",
                  "PD tuned with python-control on the identified dynamics (tuning.best_pd), with the same inverse "
                  "feedforward as every controller (Fig. 15).")
    tracking_page("9. Experiment 4.2: PI with inverse feedforward (Fig. 17)", "PI", "sine_y_driven",
                  "PI tuned by crossover and gain margin / peak sensitivity (tuning.tune_pi): below a lightly damped "
                  "resonance a PI loop cannot reach a large phase margin.")
    if "sine_y_driven" in ex_tasks and all((c, "sine_y_driven") in R for c in ("PD", "PI", "SMC+RBF")):
        @page("9. Experiment 4.2: the proposed controller on the same task (Fig. 18)", 0.5)
        def _(p):
            t = "sine_y_driven"
            P.fig_error_overlay([R["PD", t], R["PI", t], R["SMC+RBF", t]], 0, target=p.plot, max_points=mp,
                                settle_s=E[t]["settle_s"], title="X tracking error on the same task: PD, PI and SMC+RBF")
            p.text("Fig. 18 of the paper shows SMC+RBF on the PD/PI task; here the three errors share one axis.")
            p.table(_RUN_COLS, _run_rows(N, M, t, ("PD", "PI", "SMC+RBF")))
            rows = [[c, "X", N("experiments", t, "controllers", c, "axes", "x", "crest_factor", fmt=".3g"),
                     N("experiments", t, "controllers", c, "axes", "x", "burst_fraction", fmt=".0%")]
                    for c in ("PD", "PI", "SMC+RBF") if _exp(M, t, c)]
            p.gap()
            p.table(["controller", "axis", "max / RMS", "windows in a burst"], rows)
            p.text(f"A window of {N('summary', 'thresholds', 'burst_window_s', fmt='g')} s is in a burst when its RMS "
                   f"error exceeds both {N('summary', 'thresholds', 'burst_window_factor', fmt='g')} times the median "
                   f"window's and {N('summary', 'thresholds', 'burst_min_pct_of_range', fmt='g')} % of the "
                   "reference's range.", size=8.3)

    # ---- 10. experiment 4.3
    if "circle" in ex_tasks and ("SMC+RBF", "circle") in R:
        @page("10. Experiment 4.3: two axes at once, planar tracking (Fig. 19)", 0.6)
        def _(p):
            P.fig_planar(R["SMC+RBF", "circle"], target=p.plot, max_points=mp,
                         title="SMC+RBF: x_d = 40 + 30 sin t, y_d = 40 + 30 cos t (\u00b5m)")
            p.text("Both axes controlled at once; each axis' motion acts on the other through the coupling. The "
                   "adaptation gains keep Table 1's ratios on both axes (Table 2's differ only in scale here).")
            p.table(_RUN_COLS, _run_rows(N, M, "circle", ("SMC+RBF",)))

        @page("10. Experiment 4.3: axes tracking errors (Fig. 20)", 0.55)
        def _(p):
            P.fig_errors(R["SMC+RBF", "circle"], (0, 1), target=p.plot, max_points=mp,
                         settle_s=E["circle"]["settle_s"], title="SMC+RBF on the circle: X and Y tracking errors")
            p.table(_RUN_COLS, _run_rows(N, M, "circle", _CONTROLLERS + (_FF,)))

    # ---- 11. comparison
    @page("11. Every controller on every task", 0.38)
    def _(p):
        vals = {}
        for c in _CONTROLLERS + (_FF,):
            vals[c] = {}
            for t in ex_tasks:
                e = E[t]["controllers"].get(c)
                if e and e["status"] == "ok":
                    for a, m in e["axes"].items():
                        vals[c][f"{t} {a.upper()}"] = m["rms_um"]
        P.fig_comparison(vals, target=p.plot, title="RMS tracking error (log scale)")
        rows = []
        for c in _CONTROLLERS + (_FF,):
            for t in ex_tasks:
                for r in _run_rows(N, M, t, (c,)):
                    rows.append([c, t] + r[1:])
        p.table(["controller", "task", "axis", "RMS (um)", "max (um)", "chatter (V/s)", "max step (V)"], rows,
                fontsize=7.5, align=["left", "left", "left", "right", "right", "right", "right"])
        p.text("Chattering: total variation of the commanded voltage per second; largest step: its largest change in "
               "one control period (experiments.compare, plus inverse feedforward alone).", size=8.0)
        if not M["ablation"].get("run"):
            p.text(f"The rate-dependence ablation was not run: {M['ablation']['skipped']}.", size=8.0)

    # ---- 12. ablation
    ab = M["ablation"]
    if ab.get("run"):
        t_ab = "sine_y_driven" if "sine_y_driven" in ex_tasks else ex_tasks[0]

        @page("12. Ablation: the stage's hysteresis made rate-independent", 0.45)
        def _(p):
            if ("PI", t_ab) in R and ("ablation PI", t_ab) in R:
                P.fig_error_overlay([R["PI", t_ab], R["ablation PI", t_ab]], 0, target=p.plot, max_points=mp,
                                    labels=["PI, the stage as designed for", "PI, stage hysteresis rate-independent"],
                                    settle_s=E[t_ab]["settle_s"], title=f"PI on {t_ab}: X tracking error")
            p.text(f"Change: {ab['change']}. Everything else, the identified models and the controllers included, is "
                   "the same, so the difference is what the stage's rate dependence costs each controller.")
            rows = []
            for t in ex_tasks:
                for c in ("PI", "SMC+RBF"):
                    e = ab["tasks"][t][c]
                    if e["status"] != "ok" or not _exp(M, t, c):
                        continue
                    for a in e["axes"]:
                        cells = [c, t, a.upper()]
                        for k, f in (("rms_um", ".3g"), ("max_um", ".3g"), ("burst_fraction", ".0%")):
                            cells += [N("experiments", t, "controllers", c, "axes", a, k, fmt=f),
                                      N("ablation", "tasks", t, c, "axes", a, k, fmt=f)]
                        rows.append(cells)
            p.table(["controller", "task", "axis", "RMS (um)", "rate-indep.", "max (um)", "rate-indep.",
                     "bursts", "rate-indep."], rows, align=["left", "left", "left"] + ["right"] * 6, fontsize=7.5)
            p.text("Columns in pairs: the stage as designed for, then with its hysteresis rate-independent. Bursts: "
                   "share of the windows in a burst (page of Fig. 18).", size=8.0)

    contents.extend(t for t, *_ in pages)
    return pages


def render_report(data, pdf_path, metrics_path, *, progress=None):
    """Draw the pages of ``data`` and write the PDF and the metrics, atomically.

    The summary is generated here from the metrics; the page list and page count are
    added to the metrics.  Nothing at ``pdf_path`` or ``metrics_path`` changes unless
    everything succeeds.

    Returns
    -------
    ReportResult
    """
    import matplotlib
    from matplotlib.backends.backend_pdf import PdfPages

    progress = Progress(False) if progress is None else progress
    M = copy.deepcopy(data.metrics)
    N = _Numbers(M)
    N.page = "Summary: where the simulation agrees with the paper"
    M["summary"] = {"thresholds": dict(THRESHOLDS)}
    statements = _summary(M, N)
    M["summary"].update({"statements": statements,
                         "n_agree": sum(s["agrees"] is True for s in statements),
                         "n_differ": sum(s["agrees"] is False for s in statements),
                         "n_not_judged": sum(s["agrees"] is None for s in statements)})
    pages = _pages(data, M, N)
    titles = [t for t, *_ in pages]
    M["report"]["pages"] = titles
    M["report"]["n_pages"] = len(titles)
    date = _source_date()
    meta = {"Title": f"piezodesign paper report: {M['report']['stage_source']}",
            "Author": "piezodesign", "Creator": f"piezodesign {__version__} (piezodesign.study.report)",
            "Subject": "Robust control with unknown dynamic estimation for multi-axial piezoelectric actuators: "
                       "the paper's experiments in simulation",
            "Keywords": "piezo, hysteresis, Prandtl-Ishlinskii, sliding mode, RBF, report"}
    if date is not None:
        meta["CreationDate"] = date
    pdf_path, metrics_path = Path(pdf_path), Path(metrics_path)
    pdf_path.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex
    tmp_pdf = pdf_path.with_name(f".{pdf_path.name}.{tag}.tmp")
    tmp_json = metrics_path.with_name(f".{metrics_path.name}.{tag}.tmp")
    overflow = []
    try:
        with progress.step(f"drawing {len(pages)} pages"), matplotlib.rc_context(_rc()):
            with PdfPages(tmp_pdf, metadata=meta) as pdf:
                for k, (title, frac, subtitle, draw) in enumerate(pages, start=1):
                    N.page = title
                    pg = _Page(title, frac, subtitle=subtitle)
                    draw(pg)
                    pg.finish(k, len(pages), f"piezodesign {__version__}  -  {M['report']['stage_source']}")
                    if pg.overflow:
                        overflow.append(title)
                    _freeze_layout(pg.fig)
                    pdf.savefig(pg.fig)
        if overflow:
            M["report"]["layout_overflow"] = overflow
        text = fileio.dumps_json(M) + "\n"
        with open(tmp_json, "xb") as f:
            f.write(text.encode("utf-8"))
            f.flush()
            os.fsync(f.fileno())
        with open(tmp_pdf, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_json, metrics_path)
        os.replace(tmp_pdf, pdf_path)
    except BaseException:
        tmp_pdf.unlink(missing_ok=True)
        tmp_json.unlink(missing_ok=True)
        raise
    return ReportResult(pdf_path, metrics_path, tuple(titles), M, tuple(N.printed),
                        tuple(data.timings) + tuple(progress.timings[len(data.timings):]))


def _freeze_layout(fig, decimals=7):
    """Run the constrained layout once, round every position it chose, and switch it off.

    The layout solver (kiwisolver) can land one ulp apart from one process to the next
    (its internal order follows memory addresses), which changes the tenth decimal of a
    coordinate in the PDF; rounded to ``decimals`` of the figure size, the positions and
    so the bytes are the same in every run.
    """
    from matplotlib.transforms import Bbox
    fig.get_layout_engine().execute(fig)          # the layout part of a draw, without drawing

    def walk(f):
        for ax in f.axes:
            b = ax.get_position(original=False)
            ax.set_position(Bbox(np.round(b.get_points(), decimals)), which="both")
        for sf in f.subfigs:
            pts = np.round(sf.bbox_relative.get_points(), decimals)
            sf.bbox_relative.p0 = pts[0]
            sf.bbox_relative.p1 = pts[1]
            walk(sf)

    walk(fig)
    fig.set_layout_engine("none")


def _rc():
    """matplotlib settings of every page, fixed so that a user's matplotlibrc does not change the report."""
    from matplotlib import cycler
    return {"font.size": 9.0, "axes.titlesize": 9.5, "axes.labelsize": 9.0, "xtick.labelsize": 8.0,
            "ytick.labelsize": 8.0, "legend.fontsize": 8.0, "pdf.fonttype": 42, "pdf.compression": 6,
            "path.simplify": True, "figure.dpi": 100, "savefig.dpi": 100, "lines.linewidth": 1.0,
            "font.family": "DejaVu Sans", "axes.unicode_minus": True,
            "axes.prop_cycle": cycler(color=["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                                             "#8c564b", "#e377c2", "#7f7f7f"])}


def build_report(config=None, out=None, *, out_dir=None, tasks=None, dbo_dir=None, ablation=True,
                 quiet=False, progress=None):
    """Run the paper's study and write the report PDF and its metrics JSON.

    Parameters
    ----------
    config : str or path-like, optional
        A stage TOML file; default the P-615-like default stage.
    out : str or path-like, optional
        The PDF's path (default :data:`DEFAULT_OUT`), or with ``out_dir`` a name inside it;
        the metrics go beside it with the suffix ``.json``.  Validated first
        (:func:`resolve_outputs`), before any work.
    tasks, dbo_dir, ablation :
        See :func:`compute_report`.
    quiet : bool
        No progress lines (they go to stderr, and only when it is a terminal).
    progress : Progress, optional
        Overrides ``quiet``.

    Returns
    -------
    ReportResult
    """
    pdf, metrics = resolve_outputs(out, out_dir, config)
    _source_date()                                   # a bad SOURCE_DATE_EPOCH fails before the work
    if progress is None:
        progress = Progress(False if quiet else None)
    data = compute_report(config, tasks=tasks, dbo_dir=dbo_dir, ablation=ablation, progress=progress)
    result = render_report(data, pdf, metrics, progress=progress)
    progress.done(f"{result.n_pages} pages written to {pdf}")
    return result


# ---------------------------------------------------------------- command line

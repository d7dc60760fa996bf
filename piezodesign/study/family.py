"""A stage of the supported envelope, designed, validated and run: one row of the family table.

The family (``tests/stages/*.toml``, written by ``scripts/make_family.py``) spans the envelope
stated in README.md and docs/method.md.  :func:`run_stage` takes one stage file through what a
user does with it: design (identification on the stage, SMC+RBF, PD and PI robust over the
``[uncertainty]`` set), validation (:func:`~piezodesign.study.experiments.validate_study`) and
the paper's tasks as they fit the stage (:mod:`piezodesign.study.task_fit`) with each designed
controller, and measures each run against the family targets of :data:`TARGETS`.
:func:`family_table` prints the rows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezodesign.errors import DesignError, SimulationError

__all__ = ["TARGETS", "FAMILY_CONTROLLERS", "rms_target_um", "FamilyRow", "run_stage", "family_table"]

#: The family targets of issue 9: SMC+RBF RMS at most ``max(rms_um, rms_travel_share x travel)`` on
#: every task, its largest voltage step at most ``max_dv_V`` per period.
TARGETS = {"rms_um": 0.3, "rms_travel_share": 1e-3, "max_dv_V": 0.1}

#: The designed controllers run on every stage (the paper-gains and SMC-alone variants are the
#: paper's ablations, not designs for the stage).
FAMILY_CONTROLLERS = ("SMC+RBF", "PD", "PI")


def rms_target_um(travel_um):
    """The family's RMS target for a stage of ``travel_um``: ``max(0.3 um, 0.1 % of travel)``.

    Parameters
    ----------
    travel_um : float

    Returns
    -------
    float
    """
    return max(TARGETS["rms_um"], TARGETS["rms_travel_share"] * float(travel_um))


@dataclass
class FamilyRow:
    """One stage of the family: what was designed, its margins, and every run.

    Parameters
    ----------
    name : str
        The stage file's stem.
    figures : dict
        The stage's figures as written (resonance, damping, rate, delay, travel, amplifier).
    designed : bool
        Whether the design succeeded.
    design_error : str
        The design's error when it did not.
    identified : dict
        Identified natural frequency (Hz) and damping ratio of axis x.
    margins : dict
        Controller -> smallest GM (dB), PM (deg), largest Ms over the corners, worst axis.
    tasks : dict
        Task id -> :meth:`~piezodesign.study.task_fit.TaskFit.to_dict`.
    runs : dict
        ``(controller, task)`` -> ``{"rms_um", "max_um", "max_dv_V", "diverged", "error"}``
        (worst axis).
    validation_ok : bool or None
        :attr:`~piezodesign.study.experiments.Validation.ok` (None: not judged).
    validation_failed : list of str
        What failed or was not judged in that validation, with the numbers.
    seconds : dict
        Wall time of design, validation and runs (s).
    """

    name: str
    figures: dict
    designed: bool = False
    design_error: str = ""
    identified: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    tasks: dict = field(default_factory=dict)
    runs: dict = field(default_factory=dict)
    validation_ok: object = None
    validation_failed: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)

    @property
    def rms_target_um(self):
        """This stage's SMC+RBF RMS target (um)."""
        return rms_target_um(self.figures["travel_um"])

    def failures(self):
        """The family targets this row misses, as sentences (empty: every target met).

        Returns
        -------
        list of str
        """
        out = []
        if not self.designed:
            return [f"{self.name}: design refused: {self.design_error}"]
        for (label, task), r in self.runs.items():
            if r["diverged"]:
                out.append(f"{self.name}: {label} diverged on {task}: {r['error']}")
                continue
            if label == "SMC+RBF":
                if r["rms_um"] > self.rms_target_um:
                    out.append(f"{self.name}: SMC+RBF RMS {r['rms_um']:.4g} um on {task} above"
                               f" {self.rms_target_um:.4g} um")
                if r["max_dv_V"] > TARGETS["max_dv_V"]:
                    out.append(f"{self.name}: SMC+RBF largest step {r['max_dv_V']:.4g} V on {task} above"
                               f" {TARGETS['max_dv_V']:g} V per period")
        return out


def _figures(stage):
    a = stage.axes[0]
    return {"natural_freq_Hz": a.natural_freq_Hz, "damping_ratio": a.damping_ratio,
            "rate_kHz": 1e-3 / stage.control_period_s, "delay_samples": stage.delay_samples,
            "travel_um": stage.travel_um, "v_range_V": (stage.v_min_V, stage.v_max_V),
            "noise_nm": 1e3 * stage.noise_rms_um, "hysteresis": a.hysteresis.kind,
            "coupling": tuple(stage.coupling[0])}


def _diverged(res, metrics, span_um):
    """A run diverges when its largest error exceeds half the reference's span on an axis."""
    worst = max(m["max_um"] for m in metrics.values())
    return bool(not np.isfinite(worst) or worst > 0.5 * span_um), worst


def _validation_failed(v):
    """What failed or was not judged in a validation, as sentences with the numbers."""
    out = [f"{c.name}: {c.value:.4g} vs {c.limit:.4g}" for a in v.study.axes for c in a.bound.failed()]
    for t, per in v.certificate.items():
        for n, e in per.items():
            for f in e["failed"]:
                what = f
                if f.endswith("observed |P| within the estimate"):
                    what += f" ({e['p_observed_um']:.4g} vs {e['p_estimated_um']:.4g} um)"
                elif f.endswith("observed delta_eps within the estimate"):
                    what += f" ({e['delta_eps_observed_um']:.4g} vs {e['delta_eps_estimated_um']:.4g} um)"
                elif f.endswith("measured error within the bound"):
                    what += f" ({e['measured_max_error_um']:.4g} vs {e['error_bound_um']} um)"
                elif f.endswith("error bound within the specification (um)"):
                    c = next(c for c in e["conditions"] if c["name"] == f)
                    what += f" ({c['value']} vs {c['limit']:.4g} um)"
                out.append(f"{t} {what}")
    for n, ver in v.lyapunov_verdicts().items():
        if ver["ok"] is not True:
            out.append(f"{n}: Lyapunov check {'not judged' if ver['ok'] is None else 'fails'}: {ver['n_increasing']}"
                       f" of {ver['n_judged']} judged samples rise ({ver['runs']})")
    for sc, per in v.scenarios.items():
        for n, e in per.items():
            if e["band"]["ok"] is False:
                out.append(f"{sc} {n}: band check fails (|S| at {e['band']['s_over_allowed']}, |e| at"
                           f" {e['band']['e_over_allowed']} of the allowed)")
    return out


def run_stage(config, *, periods=2, tasks=None, controllers=FAMILY_CONTROLLERS, validate=True):
    """Design, validate and run the tasks on one stage file; the row of the family table.

    Parameters
    ----------
    config : str or path-like
        A stage TOML file.
    periods : int, optional
        Periods of each task's slowest component run (the first not measured; the paper's
        experiments run 3): 2 keeps the family test lean.
    tasks : sequence of str, optional
        Task ids (default all of :data:`~piezodesign.study.experiments.TASKS`).
    controllers : sequence of str, optional
        Controller labels (default :data:`FAMILY_CONTROLLERS`).
    validate : bool, optional
        Run :func:`~piezodesign.study.experiments.validate_study` (certificate and Lyapunov
        check on the circle task).

    Returns
    -------
    FamilyRow
        With ``designed`` False and the error's message when the design refuses the stage;
        a run that diverges (the simulation stops, or its largest error exceeds half the
        reference's span) is marked ``diverged``, never dropped.

    Raises
    ------
    ConfigError
        For a bad stage file.
    """
    from piezodesign.io.config import load_config
    from piezodesign.study import experiments
    from piezodesign.study.task_fit import reference_extent_um
    stage, spec = load_config(config)
    row = FamilyRow(Path(config).stem, _figures(stage))
    t0 = time.perf_counter()
    try:
        study = experiments.design_study(stage, spec)
    except DesignError as exc:
        row.design_error = str(exc)
        row.seconds["design"] = time.perf_counter() - t0
        return row
    row.seconds["design"] = time.perf_counter() - t0
    row.designed = True
    row.identified = {"natural_freq_Hz": study.axes[0].dynamics.natural_freq_Hz,
                      "damping_ratio": study.axes[0].dynamics.damping_ratio}
    for label in ("SMC+RBF", "PD", "PI"):
        per = [a.corner_margins().get(label) for a in study.axes]
        per = [p for p in per if p]
        if per:
            gms = [p["gain_margin_dB"] for p in per if p["gain_margin_dB"] is not None]
            pms = [p["phase_margin_deg"] for p in per if p["phase_margin_deg"] is not None]
            row.margins[label] = {"gain_margin_dB": min(gms) if gms else None,
                                  "phase_margin_deg": min(pms) if pms else None,
                                  "max_sensitivity": max(p["max_sensitivity"] for p in per),
                                  "n_corners": per[0]["n_corners"]}
    tasks = list(experiments.TASKS) if tasks is None else list(tasks)
    row.tasks = {t: study.tasks[t].to_dict() for t in tasks}
    if validate:
        t0 = time.perf_counter()
        v = experiments.validate_study(study, "circle", ["circle"])
        row.validation_ok = v.ok
        row.validation_failed = _validation_failed(v)
        row.seconds["validate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctrls = experiments.controllers_of(study, list(controllers))
    for task in tasks:
        spec_t = experiments.TASKS[task]
        period_s = spec_t.settle_s
        ref = study.reference(task)
        ext = [e for e in reference_extent_um(ref, spec_t.duration_s) if e is not None]
        span = max(e[1] - e[0] for e in ext)
        for label in controllers:
            try:
                res, metrics = experiments.run_task(stage, ctrls[label], task, seed=spec.seed,
                                                    duration_s=periods * period_s, settle_s=period_s,
                                                    reference=ref)
            except SimulationError as exc:
                row.runs[label, task] = {"rms_um": float("inf"), "max_um": float("inf"),
                                         "max_dv_V": float("inf"), "diverged": True, "error": str(exc)}
                continue
            diverged, worst = _diverged(res, metrics, span)
            row.runs[label, task] = {
                "rms_um": max(m["rms_um"] for m in metrics.values()), "max_um": worst,
                "max_dv_V": max(m["max_dv_V"] for m in metrics.values()), "diverged": diverged,
                "error": f"largest error {worst:.4g} um beyond half the reference's span {span:.4g} um"
                         if diverged else ""}
    row.seconds["runs"] = time.perf_counter() - t0
    return row


def _g(x, spec=".3g", none="-"):
    return none if x is None else format(x, spec)


def family_table(rows, tasks=None, controllers=FAMILY_CONTROLLERS):
    """The family table as Markdown: stage, design result, smallest margins, RMS per task and controller.

    Parameters
    ----------
    rows : sequence of FamilyRow
    tasks : sequence of str, optional
        Task ids (default those of the first designed row).
    controllers : sequence of str, optional

    Returns
    -------
    str
    """
    designed = [r for r in rows if r.designed]
    tasks = list(tasks) if tasks is not None else (list(designed[0].tasks) if designed else [])
    out = ["| stage | f_n Hz / zeta / kHz / delay / travel um / V | identified f_n, zeta | design |"
           " SMC+RBF GM dB / PM deg / Ms | PD GM / PM / Ms | PI GM / PM / Ms | tasks scaled |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r.figures
        fig = (f"{f['natural_freq_Hz']:.0f} / {f['damping_ratio']:.3g} / {f['rate_kHz']:.3g} / "
               f"{f['delay_samples']} / {f['travel_um']:.0f} / {f['v_range_V'][0]:g}..{f['v_range_V'][1]:g}")
        if not r.designed:
            out.append(f"| {r.name} | {fig} | - | refused: {r.design_error} | - | - | - | - |")
            continue
        margins = []
        for label in ("SMC+RBF", "PD", "PI"):
            m = r.margins.get(label)
            margins.append("-" if m is None else f"{_g(m['gain_margin_dB'], '.2f', 'inf')} / "
                           f"{_g(m['phase_margin_deg'], '.1f', 'inf')} / {m['max_sensitivity']:.3f}")
        scaled = ", ".join(f"{t} x{d['scale']:.3g}" for t, d in r.tasks.items() if d["scaled"]) or "none"
        ok = "designed" + ("" if r.validation_ok is None else
                           ("; validate ok" if r.validation_ok else "; validate FAILS"))
        out.append(f"| {r.name} | {fig} | {r.identified['natural_freq_Hz']:.0f} Hz, "
                   f"{r.identified['damping_ratio']:.3g} | {ok} | " + " | ".join(margins) + f" | {scaled} |")
    out += ["", "RMS error (um, worst axis, after the first period) per task and controller; SMC+RBF's largest"
                " voltage step (V per period); the stage's SMC+RBF target max(0.3 um, 0.1 % of travel):", ""]
    head = "| stage | target um | " + " | ".join(f"{c} {t}" for t in tasks for c in controllers) + \
           " | SMC+RBF max dV V | meets targets |"
    out += [head, "|" + "---|" * (head.count("|") - 1)]
    for r in designed:
        cells = []
        for t in tasks:
            for c in controllers:
                run = r.runs.get((c, t))
                cells.append("-" if run is None else ("DIVERGED" if run["diverged"] else f"{run['rms_um']:.3g}"))
        dv = max((run["max_dv_V"] for (c, _), run in r.runs.items() if c == "SMC+RBF"), default=None)
        out.append(f"| {r.name} | {r.rms_target_um:.3g} | " + " | ".join(cells) +
                   f" | {_g(dv, '.3g')} | {'yes' if not r.failures() else 'NO'} |")
    return "\n".join(out)

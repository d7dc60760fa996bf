"""Robustness studies: controllers designed on the nominal stage, run on many members of an uncertainty set.

A study answers "how far can the stage differ from my model before it stops tracking, and
which gains hold up?".  It is a list of cases (:class:`Case`), each one closed-loop run:
one member of the uncertainty set (:meth:`piezodesign.stage.uncertainty.UncertaintySet.sample`),
optionally one point of a grid of SMC gains, one controller, one task.  The controllers are
designed once on the nominal stage (what a user would deploy) and run unchanged on every
member; with ``redesign`` they are designed anew on each member.

This module holds the numerics only, with no parallel engine and no files: :func:`plan_study`
lists the cases from a seed, :func:`run_cases` runs some of them and returns one row
(a plain dict) per case, :func:`summarize` turns rows into the fractions and quantiles the
report shows.  :mod:`piezodesign.study.robustness_engine` runs the cases on Dask and streams
the rows to a parquet table.

Reproducible: the members are drawn from ``numpy.random.default_rng(seed)`` and each
member's sensor-noise seed from ``SeedSequence([seed, member])``, so the same seed gives the
same cases and, run anywhere and in any batches, the same rows.

A failed case is a row too: ``status`` is ``"ok"``, ``"unstable"`` (the run finished but its
largest error exceeded the stability threshold, :data:`DEFAULT_UNSTABLE_UM` by default), ``"diverged"`` (the state became non-finite:
:class:`~piezodesign.errors.SimulationError`), ``"bad_sample"`` (the member is no valid stage:
:class:`~piezodesign.errors.NotInvertibleError`, :class:`~piezodesign.errors.ConfigError`,
:class:`~piezodesign.errors.ModelError`), ``"design_failed"`` (with ``redesign``) or
``"error"`` (anything else), and ``reason`` says why.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from piezodesign.controllers.smc import SlidingModeController
from piezodesign.controllers.spec import DesignSpec
from piezodesign.controllers.stability import check_design
from piezodesign.errors import ConfigError, ModelError, PiezoDesignError, SimulationError
from piezodesign.stage.uncertainty import Perturbation, UncertaintySet
from piezodesign.study import registry

__all__ = ["GAIN_NAMES", "SMC_LABELS", "PERTURBATION_COLUMNS", "METRIC_COLUMNS", "STATUSES", "Case",
           "StudyPlan", "plan_study", "case_row", "parse_gain_grid", "StudyContext", "run_cases", "bound_holds",
           "Summary", "summarize", "DEFAULT_TRACK_RMS_UM", "DEFAULT_UNSTABLE_UM"]

#: The SMC gains a gain sweep may scale (factors of the designed value).
GAIN_NAMES = ("lambda_per_s", "eta1_s", "eta2_um", "boundary_layer_um_per_s")
#: The controllers whose gains a sweep scales and whose stability conditions are judged.
SMC_LABELS = ("SMC+RBF", "SMC alone")
#: The perturbation's columns in a row, in table order.
PERTURBATION_COLUMNS = ("natural_freq_factor", "damping_ratio", "mass_factor", "hysteresis_gain_factor",
                        "extra_delay_samples", "hysteresis_shape", "coupling_factor",
                        "creep_pct_per_decade", "noise_rms_um")
#: The results of a run in a row.
METRIC_COLUMNS = ("rms_um", "max_um", "chatter_v_per_s", "rms_x_um", "rms_y_um", "max_x_um", "max_y_um")
#: Every status a row may have.
STATUSES = ("ok", "unstable", "diverged", "bad_sample", "design_failed", "error", "lost")
#: The default tracking threshold: a case tracks when its worst axis' RMS error is below it (um).
DEFAULT_TRACK_RMS_UM = 1.0
#: The default stability threshold: a run whose largest error exceeds it is ``"unstable"``
#: (um; the paper's references swing 60 um peak to peak).
DEFAULT_UNSTABLE_UM = 50.0


def _noise_seed(seed, sample):
    return int(np.random.SeedSequence([int(seed), int(sample)]).generate_state(1)[0])


@dataclass(frozen=True)
class Case:
    """One closed-loop run of a study.

    Parameters
    ----------
    case_id : int
        Its index in the study (rows are keyed on it).
    sample : int
        Index of the uncertainty-set member.
    perturbation : Perturbation
        The member.
    seed : int
        Sensor-noise seed of the run (the same for every controller on one member).
    controller : str
        A registry label (:data:`piezodesign.study.registry.LABELS`).
    task : str
        An id of :data:`piezodesign.study.experiments.TASKS`.
    gain_factors : tuple of (str, float)
        Factors on the designed SMC gains (empty: as designed).
    """

    case_id: int
    sample: int
    perturbation: Perturbation
    seed: int
    controller: str
    task: str
    gain_factors: tuple = ()


@dataclass(frozen=True)
class StudyPlan:
    """Every case of a study, and what made them.

    Parameters
    ----------
    cases : tuple of Case
    seed : int
    n_samples : int
        Members of the uncertainty set (0: the nominal stage only).
    controllers, tasks : tuple of str
    uncertainty : UncertaintySet
    gain_grid : tuple of (str, tuple of float)
        The swept gains and their factors.
    duration_s : float or None
        Run length of every case (None: each task's own).
    redesign : bool
        Design the controllers on each member instead of once on the nominal stage.
    track_rms_um : float
        The tracking threshold of the summary.
    unstable_um : float
        A run whose largest error exceeds this is ``"unstable"`` (um).
    """

    cases: tuple
    seed: int
    n_samples: int
    controllers: tuple
    tasks: tuple
    uncertainty: UncertaintySet
    gain_grid: tuple = ()
    duration_s: float | None = None
    redesign: bool = False
    track_rms_um: float = DEFAULT_TRACK_RMS_UM
    unstable_um: float = DEFAULT_UNSTABLE_UM

    def manifest(self):
        """What identifies the study, as plain JSON values (compared on resume).

        Returns
        -------
        dict
        """
        return {"seed": self.seed, "n_samples": self.n_samples, "n_cases": len(self.cases),
                "controllers": list(self.controllers), "tasks": list(self.tasks),
                "uncertainty": self.uncertainty.to_dict(),
                "gain_grid": {k: list(v) for k, v in self.gain_grid}, "duration_s": self.duration_s,
                "redesign": self.redesign, "track_rms_um": self.track_rms_um,
                "unstable_um": self.unstable_um}

    @property
    def gain_names(self):
        """The swept gain names (tuple of str)."""
        return tuple(k for k, _ in self.gain_grid)


def parse_gain_grid(items):
    """A gain grid from ``NAME=f1,f2,...`` strings (factors of the designed gain).

    Parameters
    ----------
    items : sequence of str
        One per swept gain; names from :data:`GAIN_NAMES`.

    Returns
    -------
    tuple of (str, tuple of float)

    Raises
    ------
    ConfigError
        For an unknown name, a name given twice, or a factor that is not a positive number.
    """
    out = []
    for item in items or ():
        name, sep, values = str(item).partition("=")
        name = name.strip()
        if not sep or name not in GAIN_NAMES:
            raise ConfigError(f"gain grid {item!r}: expected NAME=f1,f2,... with NAME one of {', '.join(GAIN_NAMES)}")
        if name in dict(out):
            raise ConfigError(f"gain grid: {name} given twice")
        factors = []
        for k, v in enumerate(values.split(",")):
            try:
                f = float(v)
            except ValueError:
                raise ConfigError(f"gain grid {name}: factor {k} is {v!r}, not a number") from None
            if not (math.isfinite(f) and f > 0):
                raise ConfigError(f"gain grid {name}: factor {k} must be a positive number, got {v!r}")
            factors.append(f)
        out.append((name, tuple(factors)))
    return tuple(out)


def plan_study(stage, uncertainty=None, *, n_samples=200, seed=0, controllers=("SMC+RBF", "PI"),
               tasks=("circle",), gain_grid=(), duration_s=None, redesign=False,
               track_rms_um=DEFAULT_TRACK_RMS_UM, unstable_um=DEFAULT_UNSTABLE_UM, samples=None):
    """List the cases of a study: members x gain points x controllers x tasks, member-major.

    With a gain grid, each grid point applies to the controllers of :data:`SMC_LABELS`; the
    other controllers run once per member.

    Parameters
    ----------
    stage : Stage
        The nominal stage.
    uncertainty : UncertaintySet, optional
        Default :class:`~piezodesign.stage.uncertainty.UncertaintySet` ().
    n_samples : int
        Members drawn from the set; 0 runs the nominal stage only (a pure gain sweep).
    seed : int
        Seed of the draws and of the runs' noise.
    controllers : sequence of str
        Registry labels.
    tasks : sequence of str
        Task ids.
    gain_grid : tuple of (str, tuple of float)
        From :func:`parse_gain_grid`.
    duration_s : float, optional
        Run length of every case (default each task's own); the unmeasured start is the
        task's, scaled with it.
    redesign : bool
        Design on each member.
    track_rms_um : float
        Tracking threshold of the summary (um).
    unstable_um : float
        Stability threshold on the largest error (um).
    samples : sequence of Perturbation, optional
        The members themselves instead of draws (``n_samples`` is then ignored).

    Returns
    -------
    StudyPlan

    Raises
    ------
    ConfigError
        For an unknown controller or task, a negative ``n_samples``, a gain grid without an
        SMC controller, or a bad duration or threshold.
    """
    from piezodesign.checks import number
    from piezodesign.study.experiments import TASKS
    uncertainty = UncertaintySet() if uncertainty is None else uncertainty
    controllers, tasks = tuple(controllers), tuple(tasks)
    if not controllers or not tasks:
        raise ConfigError("a study needs at least one controller and one task")
    for c in controllers:
        registry.entry(c)
    for t in tasks:
        if t not in TASKS:
            raise ConfigError(f"unknown task {t!r}; tasks are {', '.join(TASKS)}")
    gain_grid = tuple((str(k), tuple(float(f) for f in v)) for k, v in gain_grid)
    if gain_grid and not any(c in SMC_LABELS for c in controllers):
        raise ConfigError(f"a gain grid scales SMC gains: add one of {', '.join(SMC_LABELS)} to the controllers")
    duration_s = None if duration_s is None else number("duration_s", duration_s, positive=True)
    track_rms_um = number("track_rms_um", track_rms_um, positive=True)
    unstable_um = number("unstable_um", unstable_um, positive=True)
    seed = int(seed)
    explicit = samples is not None
    if not explicit:
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 0:
            raise ConfigError(f"the number of cases must be a non-negative integer, got {n_samples!r}")
        samples = ([Perturbation(label="nominal")] if n_samples == 0 else
                   uncertainty.sample(stage, np.random.default_rng(seed), int(n_samples)))
    samples = tuple(samples)
    points = [()]
    if gain_grid:
        import itertools
        points = [tuple(zip((k for k, _ in gain_grid), p)) for p in itertools.product(*(v for _, v in gain_grid))]
    cases = []
    for k, pert in enumerate(samples):
        s = _noise_seed(seed, k)
        for c in controllers:
            for point in (points if c in SMC_LABELS else [()]):
                for t in tasks:
                    cases.append(Case(len(cases), k, pert, s, c, t, point))
    n = len(samples) if explicit or n_samples else 0
    return StudyPlan(tuple(cases), seed, n, controllers, tasks,
                     uncertainty, gain_grid, duration_s, bool(redesign), track_rms_um, unstable_um)


def _with_gains(design, factors):
    """The design with its SMC gains scaled by ``factors`` (both axes)."""
    if not factors:
        return design
    axes = []
    for a in design.axes:
        g = a.smc.gains
        g = g.with_options(**{k: getattr(g, k) * f for k, f in factors})
        axes.append(dataclasses.replace(a, smc=dataclasses.replace(a.smc, gains=g)))
    return dataclasses.replace(design, axes=tuple(axes))


@dataclass
class StudyContext:
    """What every case of a study needs: the nominal stage, its design, the run length.

    Controllers are built on first use and kept (a controller is reusable: each run packs a
    fresh state), so a worker holding one context builds each controller once.

    Parameters
    ----------
    stage : Stage
        The nominal stage.
    design : StudyDesign or None
        Its design (None with ``redesign``: every member designs its own).
    spec : DesignSpec
    duration_s : float or None
        Run length (None: each task's own).
    redesign : bool
    unstable_um : float
        A run whose largest error exceeds this is ``"unstable"`` (um).
    """

    stage: object
    design: object
    spec: DesignSpec = field(default_factory=DesignSpec)
    duration_s: float | None = None
    redesign: bool = False
    unstable_um: float = DEFAULT_UNSTABLE_UM
    _controllers: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def of(cls, plan, stage, design, spec=None):
        """The context of a plan: its run length, redesign and stability threshold.

        Parameters
        ----------
        plan : StudyPlan
        stage : Stage
            The nominal stage.
        design : StudyDesign or None
            Its design (None with ``plan.redesign``).
        spec : DesignSpec, optional

        Returns
        -------
        StudyContext
        """
        return cls(stage, design, DesignSpec() if spec is None else spec, plan.duration_s, plan.redesign,
                   plan.unstable_um)

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_controllers"] = {}
        return d

    def controller(self, design, label, gain_factors=()):
        """The controller ``label`` of ``design`` with its SMC gains scaled by ``gain_factors``.

        Parameters
        ----------
        design : StudyDesign
        label : str
        gain_factors : tuple of (str, float)

        Returns
        -------
        Controller
        """
        key = (label, tuple(gain_factors))
        if design is not self.design:
            return registry.entry(label).factory(_with_gains(design, gain_factors))
        if key not in self._controllers:
            self._controllers[key] = registry.entry(label).factory(_with_gains(design, gain_factors))
        return self._controllers[key]

    def warm(self, labels=None):
        """Load every compiled kernel the cases use (from numba's disk cache) with a short run.

        Parameters
        ----------
        labels : sequence of str, optional
            The controllers to warm (default SMC+RBF and PI: the SMC and the PID kernels).
        """
        from piezodesign.stage.simulate import circle, simulate
        if self.design is None:
            return
        for label in labels or ("SMC+RBF", "PI"):
            simulate(self.stage, self.controller(self.design, label), circle(), 20 * self.stage.control_period_s)


def bound_holds(design, controller, perturbation=None):
    """Whether the stability conditions hold for this controller on this member (None: not judged).

    Judged for the sliding-mode controllers: every condition of
    :func:`~piezodesign.controllers.stability.check_design` on both axes, with the controller's
    gains, the design's ``|P|``, ``delta_eps`` and visited inputs, and the identified axis as
    the member changes it: the natural frequency scaled by the member's resonance factor over
    the square root of its mass factor, the damping ratio capped by the member's and divided
    by that square root, the extra delay added, the static gain scaled by the member's
    hysteresis gain.  Other controllers: None.

    Parameters
    ----------
    design : StudyDesign
        The design the controller came from.
    controller : Controller
    perturbation : Perturbation, optional
        The member (default nominal: the design's own figures).

    Returns
    -------
    bool or None
    """
    if not isinstance(controller, SlidingModeController):
        return None
    p = Perturbation() if perturbation is None else perturbation
    root_m = math.sqrt(p.mass_factor)
    st = design.stage
    for i, (a, gains) in enumerate(zip(design.axes, controller.gains)):
        zeta = a.dynamics.damping_ratio
        if p.damping_ratio is not None:
            zeta = min(zeta, p.damping_ratio)
        rep = check_design(gains, a.bound.perturbation, a.bound.delta_eps_um, a.visited,
                           w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz * p.natural_freq_factor / root_m,
                           zeta=zeta / root_m, dt_s=st.control_period_s,
                           delay_samples=st.delay_samples + p.extra_delay_samples, axis="xy"[i],
                           gain=a.smc.gain * p.hysteresis_gain_factor)
        if not rep.ok:
            return False
    return True


def case_row(case, gain_names=()):
    """The row of a case before it runs: its keys and perturbation, no metrics, status ok.

    Parameters
    ----------
    case : Case
    gain_names : sequence of str
        The study's swept gains.

    Returns
    -------
    dict
    """
    r = {"case_id": case.case_id, "sample": case.sample, "label": case.perturbation.label, "seed": case.seed,
         "controller": case.controller, "task": case.task}
    d = case.perturbation.to_dict()
    r.update({k: d[k] for k in PERTURBATION_COLUMNS})
    f = dict(case.gain_factors)
    r.update({f"gain_{k}": f.get(k) for k in gain_names})
    r.update({k: None for k in METRIC_COLUMNS})
    r.update({"bound_holds": None, "status": "ok", "reason": ""})
    return r


def _status_of(exc):
    if isinstance(exc, SimulationError):
        return "diverged"
    if isinstance(exc, (ConfigError, ModelError)):
        return "bad_sample"
    return "error"


def run_cases(context, cases, gain_names=()):
    """Run cases in this process and return one row per case, failures included.

    Parameters
    ----------
    context : StudyContext
    cases : sequence of Case
    gain_names : sequence of str
        The study's swept gains (one ``gain_NAME`` column each).

    Returns
    -------
    list of dict
        One row per case, in the order given: the case's keys and perturbation, its metrics
        (worst axis ``rms_um``, ``max_um``, ``chatter_v_per_s``; per axis ``rms_x_um`` ...;
        None when not run), ``bound_holds`` (True, False, or None: not judged),
        ``status`` and ``reason``.
    """
    from piezodesign.study.experiments import TASKS, design_study, run_task
    rows = []
    designs = {}
    for case in cases:
        row = case_row(case, gain_names)
        rows.append(row)
        try:
            stage = case.perturbation.apply(context.stage)
        except Exception as exc:   # a member that is no valid stage is a row, never a stop
            row.update(status=_status_of(exc) if isinstance(exc, PiezoDesignError) else "error",
                       reason=f"{type(exc).__name__}: {exc}")
            continue
        design, pert = context.design, case.perturbation
        if context.redesign:
            if case.sample not in designs:
                try:
                    designs[case.sample] = design_study(stage, context.spec)
                except Exception as exc:
                    designs[case.sample] = exc
            design, pert = designs[case.sample], None
            if isinstance(design, Exception):
                row.update(status="design_failed", reason=f"{type(design).__name__}: {design}")
                continue
        try:
            ctrl = context.controller(design, case.controller, case.gain_factors)
            row["bound_holds"] = bound_holds(design, ctrl, pert)
            duration = context.duration_s
            settle = None
            if duration is not None:
                t = TASKS[case.task]
                settle = t.settle_s * duration / t.duration_s
            _, metrics = run_task(stage, ctrl, case.task, seed=case.seed, duration_s=duration, settle_s=settle,
                                  reference=design.reference(case.task))
        except Exception as exc:   # a diverging run or a bad member is a row with its reason
            row.update(status=_status_of(exc) if isinstance(exc, PiezoDesignError) else "error",
                       reason=f"{type(exc).__name__}: {exc}")
            continue
        for ax in "xy":
            if ax in metrics:
                row[f"rms_{ax}_um"] = metrics[ax]["rms_um"]
                row[f"max_{ax}_um"] = metrics[ax]["max_um"]
        row["rms_um"] = max(m["rms_um"] for m in metrics.values())
        row["max_um"] = max(m["max_um"] for m in metrics.values())
        row["chatter_v_per_s"] = max(m["chatter_v_per_s"] for m in metrics.values())
        if row["max_um"] > context.unstable_um:
            row.update(status="unstable",
                       reason=f"max error {row['max_um']:.4g} um exceeds {context.unstable_um:g} um")
    return rows


@dataclass(frozen=True)
class Summary:
    """What a study's rows say, per controller and task.

    Parameters
    ----------
    groups : tuple of dict
        One per (controller, task): ``controller``, ``task``, ``n``, ``n_failed`` (status not
        ok), ``stable`` (fraction with status ok), ``tracks`` (fraction ok with RMS below the
        threshold), ``bound_holds`` (fraction of the judged cases; None when none judged),
        ``n_judged``, ``rms_median_um``, ``rms_p95_um``, ``max_p95_um``, ``rms_worst_um``.
    track_rms_um : float
        The threshold.
    failures : dict
        Rows per status other than ``"ok"``.
    """

    groups: tuple
    track_rms_um: float
    failures: dict

    def to_dict(self):
        """The summary as plain JSON values.

        Returns
        -------
        dict
        """
        return {"groups": [dict(g) for g in self.groups], "track_rms_um": self.track_rms_um,
                "failures": dict(self.failures)}


def summarize(rows, track_rms_um=DEFAULT_TRACK_RMS_UM):
    """Fractions that stay stable, track and satisfy the bound, and RMS quantiles, per controller and task.

    Parameters
    ----------
    rows : sequence of dict
        Rows of :func:`run_cases` (or of the study table).
    track_rms_um : float
        A case tracks when its status is ok and its RMS error below this (um).

    Returns
    -------
    Summary
    """
    order, groups = [], {}
    failures = {}
    for r in rows:
        key = (r["controller"], r["task"])
        if key not in groups:
            order.append(key)
            groups[key] = []
        groups[key].append(r)
        if r["status"] != "ok":
            failures[r["status"]] = failures.get(r["status"], 0) + 1
    out = []
    for key in order:
        g = groups[key]
        ok = [r for r in g if r["status"] == "ok"]
        rms = np.array([r["rms_um"] for r in ok], float)
        mx = np.array([r["max_um"] for r in ok], float)
        judged = [r["bound_holds"] for r in g if r["bound_holds"] is not None]
        q = (lambda a, p: float(np.quantile(a, p)) if a.size else None)  # noqa: E731
        out.append({"controller": key[0], "task": key[1], "n": len(g), "n_failed": len(g) - len(ok),
                    "stable": len(ok) / len(g), "tracks": float(np.sum(rms < track_rms_um)) / len(g),
                    "bound_holds": (sum(bool(j) for j in judged) / len(judged)) if judged else None,
                    "n_judged": len(judged), "rms_median_um": q(rms, 0.5), "rms_p95_um": q(rms, 0.95),
                    "max_p95_um": q(mx, 0.95), "rms_worst_um": float(rms.max()) if rms.size else None})
    return Summary(tuple(out), float(track_rms_um), failures)

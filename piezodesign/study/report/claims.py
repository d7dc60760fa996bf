"""The paper's claims judged on the measured numbers: thresholds, one function per claim, the summary.

Each claim function takes a :class:`Judge` (the metrics, with helpers that format and
record every number it prints) and returns one statement::

    {"id": ..., "paper": the claim as the paper makes it,
     "agrees": True / False / None (not judged), "finding": what the numbers say}

or None when the report did not run what the claim needs (a task left out).  Nothing is
written in advance: each verdict is a comparison with :data:`THRESHOLDS`.  A number a
statement prints that is not itself a metric (a ratio, a count) is first stored under
``metrics["summary"]["derived"]``, so that every printed number has a key path in the
metrics file.  :data:`CLAIMS` is the summary, in order; :func:`summarise` runs it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.study.registry import LABELS as CONTROLLERS
from piezodesign.study.report.numbers import Numbers, ok_run, run_axes

__all__ = ["THRESHOLDS", "VERDICTS", "Verdict", "FEEDFORWARD", "Judge", "CLAIMS", "summarise", "judge", "count_phrase"]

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

#: Label of the inverse feedforward run alone (beside the registry's controllers).
FEEDFORWARD = "Inverse feedforward"


@dataclass(frozen=True)
class Verdict:
    """How a verdict is shown.

    Parameters
    ----------
    tag : str
        On the summary page, in brackets.
    color : str
        Its colour there (matplotlib colour).
    short : str
        Fixed-width tag of the command line's summary.
    """

    tag: str
    color: str
    short: str


#: The verdicts (``statement["agrees"]``: True, False, None = not judged) and how they are shown.
VERDICTS = {True: Verdict("agrees", "#1a6b1a", "agrees "),
            False: Verdict("differs", "#a11d1d", "differs"),
            None: Verdict("not judged", "0.35", "n/j    ")}


class Judge:
    """The metrics a claim reads, and the helpers it prints numbers with.

    Parameters
    ----------
    metrics : dict
        The report's metrics; ``metrics["summary"]["thresholds"]`` must be set (the
        derived numbers are written into ``metrics["summary"]["derived"]``).
    numbers : Numbers, optional
        Formats and records the printed numbers (default a new one on ``metrics``).
    """

    def __init__(self, metrics, numbers=None):
        self.metrics = metrics
        self.num = Numbers(metrics) if numbers is None else numbers
        summary = metrics["summary"]
        summary.setdefault("derived", {})
        self.thresholds = summary["thresholds"]

    @property
    def tasks(self):
        """The tasks the report ran (``metrics["report"]["tasks"]``)."""
        return self.metrics["report"]["tasks"]

    def threshold(self, key, fmt="g"):
        """A threshold, printed (and recorded) with ``fmt``.

        Parameters
        ----------
        key : str
            A key of :data:`THRESHOLDS`.
        fmt : str

        Returns
        -------
        str
        """
        return self.num("summary", "thresholds", key, fmt=fmt)

    def derived(self, name, value, fmt=".3g"):
        """Store ``value`` under ``summary.derived.name`` and print it (recorded).

        Parameters
        ----------
        name : str
        value : float or int
        fmt : str

        Returns
        -------
        str
        """
        self.metrics["summary"]["derived"][name] = value.item() if isinstance(value, np.generic) else value
        return self.num("summary", "derived", name, fmt=fmt)

    def run(self, task, controller):
        """The completed run's metrics entry, or None (:func:`~piezodesign.study.report.numbers.ok_run`).

        Parameters
        ----------
        task, controller : str

        Returns
        -------
        dict or None
        """
        return ok_run(self.metrics, task, controller)

    def axes(self, task, controller):
        """The axes measured in a completed run (empty when it did not complete).

        Parameters
        ----------
        task, controller : str

        Returns
        -------
        list of str
        """
        return run_axes(self.metrics, task, controller)

    def value(self, task, controller, axis, key="rms_um"):
        """One run metric, as a number.

        Parameters
        ----------
        task, controller, axis : str
        key : str

        Returns
        -------
        float
        """
        return self.metrics["experiments"][task]["controllers"][controller]["axes"][axis][key]

    def rms_factors(self, controller, reference="SMC+RBF"):
        """RMS of ``controller`` over that of ``reference`` on every task axis both completed.

        Parameters
        ----------
        controller, reference : str
            Controller labels.

        Returns
        -------
        dict
            ``{(task, axis): factor}``; empty when no task axis has both runs.
        """
        pairs = [(t, a) for t in self.tasks if self.run(t, reference) and self.run(t, controller)
                 for a in self.axes(t, reference)]
        return {(t, a): self.value(t, controller, a) / max(self.value(t, reference, a), 1e-12) for t, a in pairs}

    def show(self, task, controller, axis, key="rms_um", fmt=".3g"):
        """One run metric, printed (and recorded).

        Parameters
        ----------
        task, controller, axis : str
        key, fmt : str

        Returns
        -------
        str
        """
        return self.num("experiments", task, "controllers", controller, "axes", axis, key, fmt=fmt)


_CLAIM_SECTIONS = """

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """


def _statement(claim_id, paper, agrees, finding):
    return {"id": claim_id, "paper": paper, "agrees": agrees, "finding": finding}


# ---------------------------------------------------------------- the claims, in summary order
def identification(judge):
    """Fig. 10: the modified Prandtl-Ishlinskii model identifies the simulated stage's hysteresis
    (held-out RMS below ``identification_rms_pct`` on both axes).

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    num, ident = judge.num, judge.metrics["identification"]["stage"]
    ok = all(ident[a]["holdout_rms_pct"] < judge.thresholds["identification_rms_pct"] for a in "xy")
    return _statement(
        "identification", "Fig. 10: the modified Prandtl-Ishlinskii model identifies the hysteresis precisely.", ok,
        f"On the simulated stage the identified {ident['x']['kind']} model "
        f"({num('identification', 'stage', 'x', 'n_operators', fmt='d')} operators) is off by "
        f"{num('identification', 'stage', 'x', 'holdout_rms_pct')} % RMS (X) and "
        f"{num('identification', 'stage', 'y', 'holdout_rms_pct')} % RMS (Y) of the output range on held-out data, "
        f"{'below' if ok else 'not below'} the {judge.threshold('identification_rms_pct')} % taken as precise.")


def identification_dbo(judge):
    """Fig. 10 on measured data: the asymmetric model fits the DBO actuator (held-out RMS below
    ``identification_rms_pct``); not judged when the data are absent.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    num, dbo = judge.num, judge.metrics["identification"]["dbo"]
    paper = "Fig. 10 on real data: the modified model fits a real actuator."
    if not dbo["available"]:
        return _statement("identification_dbo", paper, None, f"Not judged: {dbo['skipped']}.")
    better = dbo["asymmetric"]["holdout_rms_pct"] < dbo["classical"]["holdout_rms_pct"]
    ok = dbo["asymmetric"]["holdout_rms_pct"] < judge.thresholds["identification_rms_pct"]
    return _statement(
        "identification_dbo", paper, ok,
        f"On the measured DBO actuator the asymmetric model holds out at "
        f"{num('identification', 'dbo', 'asymmetric', 'holdout_rms_pct')} % RMS "
        f"({num('identification', 'dbo', 'asymmetric', 'holdout_max_pct')} % max), the classical at "
        f"{num('identification', 'dbo', 'classical', 'holdout_rms_pct')} % RMS: the asymmetric model is "
        f"{'better' if better else 'not better'}, and {'below' if ok else 'not below'} the "
        f"{judge.threshold('identification_rms_pct')} % taken as precise.")


def coupling(judge):
    """Fig. 3: actuating Y raises the X error of a simple closed loop at least ``coupling_factor`` times.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    num, effect = judge.num, judge.metrics["coupling_effect"]
    ok = effect["ratio"] >= judge.thresholds["coupling_factor"]
    return _statement(
        "coupling", "Fig. 3: actuating Y raises the X tracking error of a closed loop (axis coupling).", ok,
        f"With Y driven the X error is {num('coupling_effect', 'x_rms_um_y_actuated')} um RMS against "
        f"{num('coupling_effect', 'x_rms_um_y_held')} um with Y held, {num('coupling_effect', 'ratio')} times "
        f"as large ({'at least' if ok else 'less than'} the {judge.threshold('coupling_factor')} times taken as a "
        "clear effect).")


def _precise_tracking(task, figure):
    def claim(judge):
        if task not in judge.tasks or not judge.run(task, "SMC+RBF"):
            return None
        axes = judge.axes(task, "SMC+RBF")
        pct = {a: 100 * judge.value(task, "SMC+RBF", a)
               / max(judge.value(task, "SMC+RBF", a, "reference_range_um"), 1e-12) for a in axes}
        ok = all(v < judge.thresholds["precise_rms_pct_of_range"] for v in pct.values())
        figures = " and ".join(f"{judge.show(task, 'SMC+RBF', a)} um ({a.upper()}, "
                               f"{judge.derived(f'precise_{task}_{a}_pct', pct[a], '.2g')} % of the range)"
                               for a in axes)
        title = judge.metrics["experiments"][task]["title"].split(": ", 1)[-1]
        return _statement(
            f"precise_{task}", f"{figure}: SMC+RBF tracks {title} precisely.", ok,
            f"SMC+RBF tracks with {figures} RMS error, {'below' if ok else 'not below'} the "
            f"{judge.threshold('precise_rms_pct_of_range')} % of the reference's range taken as precise.")
    claim.__name__ = claim.__qualname__ = f"precise_{task}"
    claim.__doc__ = (f"{figure}: SMC+RBF tracks the {task} task with an RMS error below "
                     "``precise_rms_pct_of_range`` % of the reference's range on every axis."
                     + _CLAIM_SECTIONS)
    return claim


precise_sine_y_driven = _precise_tracking("sine_y_driven", "Fig. 11")
precise_multisine = _precise_tracking("multisine", "Fig. 13")
precise_circle = _precise_tracking("circle", "Figs. 19-20")


def network(judge):
    """Fig. 12 against Fig. 11: SMC alone is at least ``network_factor`` times worse than SMC+RBF on every
    task axis.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    factor = judge.rms_factors("SMC alone")
    if not factor:
        return None
    ok = all(v >= judge.thresholds["network_factor"] for v in factor.values())
    task, axis = min(factor, key=factor.get)
    return _statement(
        "network", "Fig. 12 against Fig. 11: without the neural network the error does not converge.", ok,
        f"SMC alone is off by {judge.show(task, 'SMC alone', axis)} um RMS against "
        f"{judge.show(task, 'SMC+RBF', axis)} um with the networks on {task} ({axis.upper()}), "
        f"{judge.derived('network_factor_min', factor[task, axis])} times as much, the closest case: on every "
        f"task it is {'at least' if ok else 'not always'} {judge.threshold('network_factor')} times worse.")


def bounded_input(judge):
    """Fig. 14: the SMC+RBF command on the multi-frequency task stays within the amplifier range.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    if "multisine" not in judge.tasks or not judge.run("multisine", "SMC+RBF"):
        return None
    num, stage = judge.num, judge.metrics["stage"]
    x = judge.metrics["experiments"]["multisine"]["controllers"]["SMC+RBF"]["axes"]["x"]
    ok = stage["v_min_V"] <= x["v_cmd_min_V"] and x["v_cmd_max_V"] <= stage["v_max_V"]
    return _statement(
        "bounded_input", "Fig. 14: the control input stays bounded.", ok,
        f"On the multi-frequency task the SMC+RBF command stays within "
        f"{judge.show('multisine', 'SMC+RBF', 'x', 'v_cmd_min_V', '.3g')} to "
        f"{judge.show('multisine', 'SMC+RBF', 'x', 'v_cmd_max_V', '.3g')} V ({'inside' if ok else 'outside'} the "
        f"amplifier range {num('stage', 'v_min_V', fmt='g')} to {num('stage', 'v_max_V', fmt='g')} V); its largest "
        f"step in one period is {judge.show('multisine', 'SMC+RBF', 'x', 'max_dv_V', '.3g')} V.")


def paper_gains(judge):
    """Table 1: the paper's gains as written give stable, precise tracking here (no run at an amplifier
    limit over ``unstable_saturated_fraction``, none off by more than ``unstable_max_error_pct_travel`` %
    of the travel, none diverged); says which stability condition predicts a failure.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    num, limits, label = judge.num, judge.thresholds, "SMC+RBF paper gains"
    travel = judge.metrics["stage"]["travel_um"]
    runs = [(t, a) for t in judge.tasks for a in judge.axes(t, label)]
    diverged = [t for t in judge.tasks
                if judge.metrics["experiments"][t]["controllers"][label]["status"] == "diverged"]
    if not runs and not diverged:
        return None
    unstable = {(t, a): (judge.value(t, label, a, "saturated_fraction") > limits["unstable_saturated_fraction"]
                         or judge.value(t, label, a, "max_um") > limits["unstable_max_error_pct_travel"] / 100 * travel)
                for t, a in runs}
    n_unstable = sum(unstable.values()) + len(diverged)
    text = (f"The paper's gains as written are unstable on this stage in "
            f"{judge.derived('paper_gains_unstable_runs', n_unstable, 'd')}"
            f" of {judge.derived('paper_gains_runs', len(runs) + len(diverged), 'd')} runs (unstable: the voltage at "
            f"an amplifier limit over {judge.threshold('unstable_saturated_fraction', '.0%')} of the time, an error "
            f"above {judge.threshold('unstable_max_error_pct_travel')} % of the travel, or a diverged simulation).")
    if runs:
        task, axis = max(runs, key=lambda k: judge.value(k[0], label, k[1], "saturated_fraction"))
        text += (f" On {task} ({axis.upper()}) the error reaches {judge.show(task, label, axis, 'max_um')} um with "
                 f"the voltage at a limit {judge.show(task, label, axis, 'saturated_fraction', '.0%')} of the time "
                 f"and chattering of {judge.show(task, label, axis, 'chatter_v_per_s')} V/s.")
    checks = judge.metrics["stability"]["axes"]["x"]["paper_gains"]["checks"]
    failing = sorted((k for k, c in enumerate(checks) if not c["ok"]),
                     key=lambda k: "sampling" not in checks[k]["name"])   # the sampling check first
    if failing:
        k = failing[0]
        text += (f" The stability conditions predict it for X: '{checks[k]['name'].split(': ', 1)[-1]}' is "
                 f"{num('stability', 'axes', 'x', 'paper_gains', 'checks', k, 'value', fmt='.4g')} against a limit "
                 f"of {num('stability', 'axes', 'x', 'paper_gains', 'checks', k, 'limit', fmt='.4g')}.")
    elif n_unstable:
        text += " The stability conditions do not predict it."
    return _statement("paper_gains", "Table 1: the paper's gains give precise tracking (on the authors' rig).",
                      n_unstable == 0, text)


def pd_poor(judge):
    """Fig. 16: PD with inverse feedforward leaves at least ``pd_poor_factor`` times SMC+RBF's RMS error on
    every task axis.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    factor = judge.rms_factors("PD")
    if not factor:
        return None
    ok = all(v >= judge.thresholds["pd_poor_factor"] for v in factor.values())
    task, axis = min(factor, key=factor.get)
    return _statement(
        "pd_poor", "Fig. 16: PD with inverse feedforward tracks poorly.", ok,
        f"PD leaves {judge.show(task, 'PD', axis)} um RMS on {task} ({axis.upper()}), "
        f"{judge.derived('pd_factor_min', factor[task, axis])} times SMC+RBF's {judge.show(task, 'SMC+RBF', axis)} "
        f"um in the closest case ({'at least' if ok else 'less than'} {judge.threshold('pd_poor_factor')} times on "
        "every task).")


def _pd_pi_smc_axes(judge):
    return [(t, a) for t in judge.tasks if all(judge.run(t, c) for c in ("PD", "PI", "SMC+RBF"))
            for a in judge.axes(t, "SMC+RBF")]


def pi_vs_pd(judge):
    """Fig. 17: PI is below PD on every task axis, but not below SMC+RBF on all of them.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    trio = _pd_pi_smc_axes(judge)
    if not trio:
        return None
    pi_better = all(judge.value(t, "PI", a) < judge.value(t, "PD", a) for t, a in trio)
    wins = [(t, a) for t, a in trio if judge.value(t, "PI", a) < judge.value(t, "SMC+RBF", a)]
    return _statement(
        "pi_vs_pd", "Fig. 17: PI reduces the error considerably against PD, but does not track perfectly.",
        pi_better and len(wins) < len(trio),
        "PI leaves " + ", ".join(f"{judge.show(t, 'PI', a)} um ({t} {a.upper()})" for t, a in trio)
        + f" RMS: {'below' if pi_better else 'not always below'} PD on every task, and "
        + (f"below SMC+RBF on {judge.derived('pi_beats_smc', len(wins), 'd')} of them." if wins
           else "above SMC+RBF on all."))


def proposed_best(judge):
    """Fig. 18: SMC+RBF has the lowest RMS error of every controller (and of inverse feedforward alone)
    on every task axis.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    trio = _pd_pi_smc_axes(judge)
    if not trio:
        return None
    best = {}
    for t, a in trio:
        candidates = {c: judge.value(t, c, a) for c in CONTROLLERS + (FEEDFORWARD,)
                      if judge.run(t, c) and a in judge.axes(t, c)}
        best[t, a] = min(candidates, key=candidates.get)
    n_best = sum(1 for v in best.values() if v == "SMC+RBF")
    others = sorted({f"{v} on {t} ({a.upper()})" for (t, a), v in best.items() if v != "SMC+RBF"})
    # the closest any other controller comes, whichever way the comparison falls
    rivals = [(f, c, t, a) for c in CONTROLLERS + (FEEDFORWARD,) if c != "SMC+RBF"
              for (t, a), f in judge.rms_factors(c).items() if (t, a) in best]
    closest = ""
    if rivals:
        f, c, t, a = min(rivals)
        closest = (f"; the closest other is {c} on {t} ({a.upper()}), at "
                   f"{judge.derived('closest_to_smc_factor', f)} times SMC+RBF's RMS")
    return _statement(
        "proposed_best", "Fig. 18: the proposed SMC+RBF controller tracks best.", n_best == len(trio),
        f"SMC+RBF has the lowest RMS error of all controllers on {judge.derived('smc_best_count', n_best, 'd')} of "
        f"{judge.derived('smc_best_of', len(trio), 'd')} task axes"
        + (f"; best elsewhere: {', '.join(others)}" if others else "") + closest + ".")


def pi_bursts(judge):
    """Fig. 17: PI lacks robustness to the sensor noise and the coupling.  Judged by the ablation: when
    making the stage's hysteresis rate-independent cuts the bursting run's RMS to ``ablation_factor`` or
    less, the rate dependence (not noise or coupling) accounts for the bursts and the claim differs; not
    judged without bursts or without the ablation.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    num, limits = judge.num, judge.thresholds
    if not any(judge.run(t, "PI") for t in judge.tasks):
        return None
    bursting = [(t, a) for t in judge.tasks if judge.run(t, "PI") for a in judge.axes(t, "PI")
                if judge.value(t, "PI", a, "burst_fraction") > limits["burst_fraction"]]
    paper = "Fig. 17: PI lacks robustness to the sensor noise and the axis coupling."
    if not bursting:
        return _statement("pi_bursts", paper, None, "Not judged: no bursts in the PI error on any task (more than "
                          f"{judge.threshold('burst_fraction', '.0%')} of the windows in a burst).")
    task, axis = max(bursting, key=lambda k: judge.value(k[0], "PI", k[1], "burst_fraction"))
    text = (f"The PI error has sporadic bursts on {judge.derived('pi_burst_axes', len(bursting), 'd')} task axes: "
            f"on {task} ({axis.upper()}) its largest error {judge.show(task, 'PI', axis, 'max_um')} um is "
            f"{judge.show(task, 'PI', axis, 'crest_factor', '.2g')} times its RMS, and "
            f"{judge.show(task, 'PI', axis, 'burst_fraction', '.0%')} of its {judge.threshold('burst_window_s')} s "
            f"windows are in a burst (RMS above {judge.threshold('burst_window_factor')} times the median window "
            f"and {judge.threshold('burst_min_pct_of_range')} % of the reference's range).")
    agrees = None
    ablation = judge.metrics["ablation"]
    if ablation.get("run") and task in ablation["tasks"] and ablation["tasks"][task]["PI"]["status"] == "ok":
        rms_ablated = ablation["tasks"][task]["PI"]["axes"][axis]["rms_um"]
        cause = rms_ablated <= limits["ablation_factor"] * judge.value(task, "PI", axis)
        agrees = not cause
        text += (f" With the stage's hysteresis made rate-independent the same PI gives "
                 f"{num('ablation', 'tasks', task, 'PI', 'axes', axis, 'rms_um')} um RMS (bursts in "
                 f"{num('ablation', 'tasks', task, 'PI', 'axes', axis, 'burst_fraction', fmt='.0%')} of the windows): "
                 + ("the stage's rate-dependent hysteresis accounts for the bursts, not the sensor noise or "
                    "the coupling the paper names." if cause else
                    "the rate dependence does not account for them."))
    else:
        text += " Their cause is not judged (no ablation run on this task)."
    return _statement("pi_bursts", paper, agrees, text)


def stability(judge):
    """Section 3.3: every stability condition of the designed gains holds, and the Lyapunov function of the
    sampled loop in use falls outside its ultimate level set (``metrics["stability"]["ok"]``); "not judged" (None)
    when a check had nothing to judge, with the number of samples each judged.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``id``, ``paper``, ``agrees``, ``finding``), or None when the report
        did not run what the claim needs.
    """
    num, checked = judge.num, judge.metrics["stability"]
    if "refused" in checked:            # no sliding-mode design to check (:func:`refused`)
        return None
    n_checks = sum(len(checked["axes"][a]["checks"]) for a in "xy")
    n_ok = sum(c["ok"] for a in "xy" for c in checked["axes"][a]["checks"])
    text = (f"{judge.derived('conditions_holding', n_ok, 'd')} of {judge.derived('conditions', n_checks, 'd')} "
            f"conditions hold (X: eta2 = {num('stability', 'axes', 'x', 'eta2_um')} um, |P| + delta_eps = "
            f"{num('stability', 'axes', 'x', 'bound_um')} um)")
    if "lyapunov_judged" in checked:     # over the task and the scenarios
        lyap = checked["lyapunov_judged"]
        key = "n_judged"
        runs = " (" + ", ".join(next(iter(lyap.values()))["runs"]) + ")" if lyap else ""
        where, prefix = "outside its ultimate level set", ("stability", "lyapunov_judged")
    else:
        lyap = checked["lyapunov"]
        key, runs, where, prefix = "n_judged", f" on {checked['task']}", "outside its ultimate level set", ("stability",
                                                                                                         "lyapunov")
    judged = {a: v[key] for a, v in lyap.items()}
    text += (f"; the Lyapunov check of the sampled loop{runs} judged "
             + ", ".join(f"{num(*prefix, a, key, fmt='d')} samples on {a.upper()}" for a in lyap))
    if all(v["ok"] is None for v in lyap.values()):
        text += ": not judged, V never left its ultimate level set."
    else:
        increases = [a for a, v in lyap.items() if v["ok"] is False]
        text += (": V falls " + where + "." if not increases else
                 ": V rises " + where + " on " + ", ".join(
                     f"{num(*prefix, a, 'n_increasing', fmt='d')} of them on {a.upper()}" for a in increases)
                 + " (the loop does not behave as the certified one).")
        if any(n == 0 for n in judged.values()):
            text += " Unjudged: " + ", ".join(a.upper() for a, n in judged.items() if n == 0) + "."
    bands = [(sc, a, e["band"]) for sc, per in checked.get("scenarios", {}).items() for a, e in per.items()]
    if bands:
        held_b = sum(b["ok"] is True for _, _, b in bands)
        text += (f" Band check on the scenarios: held on {judge.derived('scenario_band_held', held_b, 'd')} of "
                 f"{judge.derived('scenario_band_entries', len(bands), 'd')} scenario-axes.")
    cert = [(t, a, e) for t, per in checked.get("certificate", {}).items() for a, e in per.items()]
    verdict = checked["ok"]
    if cert:
        from piezodesign.controllers.stability import combine_ok
        ratios = [e["bound_over_measured"] for _, _, e in cert if e["bound_over_measured"] is not None]
        held = sum(e["bound_holds"] is True for _, _, e in cert)
        text += (f" Certificate: bound {judge.derived('certificate_ratio_min', min(ratios), '.2f')} to "
                 f"{judge.derived('certificate_ratio_max', max(ratios), '.2f')} times the measured, held on"
                 if ratios else " Certificate: no bound on any task-axis, held on")
        text += (f" {judge.derived('certificate_held', held, 'd')} of "
                 f"{judge.derived('certificate_entries', len(cert), 'd')} task-axes.")
        # the claim is about stability: the bound and the Lyapunov check, not the error specification
        verdict = combine_ok([checked["axes"][a]["ok"] for a in "xy"] + [v["ok"] for v in lyap.values()]
                             + [e["bound_holds"] for _, _, e in cert] + [b["ok"] for _, _, b in bands])
    return _statement(
        "stability", "Section 3.3: with eta2 > |P| + delta_eps the Lyapunov function decreases (Eq. 29).",
        verdict, text)


def refused(judge):
    """The controllers whose design the limits refused (``metrics["refused"]``): the claims about them
    are not judged, and the report is partial.

    Parameters
    ----------
    judge : Judge
        The metrics and the number formatter.

    Returns
    -------
    dict or None
        The statement (``agrees`` None: not judged), or None when every controller was designed.
    """
    refusals = judge.metrics.get("refused") or {}
    if not refusals:
        return None
    num = judge.num
    direct = [c for c, r in refusals.items() if r["design"] == c]
    text = "; ".join(
        f"{c} was refused on axis {refusals[c]['axis'].upper()}: gain margin >= "
        f"{num('refused', c, 'limits', 'gain_margin_dB', fmt='g')} dB, phase margin >= "
        f"{num('refused', c, 'limits', 'phase_margin_deg', fmt='g')} deg and Ms <= "
        f"{num('refused', c, 'limits', 'max_sensitivity', fmt='g')} over {refusals[c]['limits']['over']} "
        f"cannot be met ({refusals[c]['error']})" for c in direct)
    others = [c for c in refusals if c not in direct]
    if others:
        text += f"; without it, {', '.join(others)} could not be built either"
    return _statement("refused", "The design gives every controller of the comparison for this stage.", None,
                      f"Not judged, the report is partial: {text}. The claims about "
                      f"{'these controllers' if len(refusals) > 1 else 'it'} are left out.")


#: The summary: every claim, in the order the summary page lists them.
CLAIMS = (refused, identification, identification_dbo, coupling, precise_sine_y_driven, precise_multisine, precise_circle,
          network, bounded_input, paper_gains, pd_poor, pi_vs_pd, proposed_best, pi_bursts, stability)


def summarise(metrics, numbers=None):
    """Judge every claim of :data:`CLAIMS` and write the summary into ``metrics["summary"]``.

    Parameters
    ----------
    metrics : dict
        The report's metrics; ``metrics["summary"]`` is replaced by the thresholds, the
        derived numbers, the statements and their counts.
    numbers : Numbers, optional
        Records the printed numbers (the report passes the one its pages use).

    Returns
    -------
    list of dict
        The statements, in order.
    """
    metrics["summary"] = {"thresholds": dict(THRESHOLDS), "derived": {}}
    judge_ = Judge(metrics, numbers)
    statements = [s for s in (claim(judge_) for claim in CLAIMS) if s is not None]
    metrics["summary"].update({"statements": statements,
                               "n_agree": sum(s["agrees"] is True for s in statements),
                               "n_differ": sum(s["agrees"] is False for s in statements),
                               "n_not_judged": sum(s["agrees"] is None for s in statements)})
    return statements


def count_phrase(summary, fmt=None):
    """The summary's counts as a sentence, each verb agreeing with its count.

    Parameters
    ----------
    summary : dict
        ``metrics["summary"]`` as :func:`summarise` writes it.
    fmt : callable, optional
        ``fmt(key)`` gives the text of the count ``summary[key]`` (the report passes its
        :class:`Numbers`, which records what it prints); default ``str`` of the count.

    Returns
    -------
    str
        For example "7 statements are checked against the paper: 5 agree, 1 differs, 1 is not
        judged."
    """
    fmt = fmt or (lambda key: str(summary[key]))

    def count(key, one, many):
        return f"{fmt(key)} {one if summary[key] == 1 else many}"
    n_all = summary["n_agree"] + summary["n_differ"] + summary["n_not_judged"]
    return (f"{n_all} {'statement is' if n_all == 1 else 'statements are'} checked against the paper: "
            f"{count('n_agree', 'agrees', 'agree')}, {count('n_differ', 'differs', 'differ')}, "
            f"{count('n_not_judged', 'is not judged', 'are not judged')}.")


def judge(claim, metrics, thresholds=None):
    """One claim judged on a metrics dict, without drawing anything (for tests and notebooks).

    Parameters
    ----------
    claim : callable
        One of :data:`CLAIMS`.
    metrics : dict
        Only the keys the claim reads are needed; ``metrics["summary"]`` is set up with
        ``thresholds`` (default :data:`THRESHOLDS`) when it is absent.
    thresholds : dict, optional

    Returns
    -------
    dict or None
        The statement, or None when the claim has nothing to judge (a task not run).
    """
    metrics.setdefault("summary", {"thresholds": dict(THRESHOLDS if thresholds is None else thresholds)})
    return claim(Judge(metrics))

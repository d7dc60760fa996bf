"""The controllers of the comparison: one registry of id, label, factory and artefact file name.

Every part that lists the controllers reads it from here: the experiments
(:data:`piezodesign.study.experiments.CONTROLLERS`, :func:`~piezodesign.study.experiments.controllers_of`),
the report (its tables, in registry order), and the command line (``piezodesign simulate
--controller ID``, the artefacts ``piezodesign design`` writes).

Each factory takes a :class:`~piezodesign.study.experiments.StudyDesign` (the identified
models and designed gains of both axes) and returns a new controller.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from piezodesign.controllers.pid import PID
from piezodesign.controllers.resonance import choose_coupling_read, coupling_filter
from piezodesign.controllers.smc import SlidingModeController
from piezodesign.controllers.smc_design import paper_gains
from piezodesign.errors import ConfigError

__all__ = ["ControllerEntry", "REGISTRY", "LABELS", "IDS", "entry", "build", "refused_labels"]


@dataclass(frozen=True)
class ControllerEntry:
    """One controller of the comparison.

    Parameters
    ----------
    id : str
        Command-line id (``piezodesign simulate --controller ID``).
    label : str
        Name in the experiments, the report and the metrics file.
    factory : callable
        ``factory(study) -> Controller``, from a :class:`~piezodesign.study.experiments.StudyDesign`.
    artefact : str or None
        File name of its artefact written by ``piezodesign design``; None: not written.
    design : str or None
        The label of the design it is built from, when not its own (SMC alone and the paper's
        gains reuse the SMC+RBF design): refused with it.
    """

    id: str
    label: str
    factory: Callable
    artefact: str | None = None
    design: str | None = None


def _voltage_range(study):
    return (study.stage.v_min_V, study.stage.v_max_V)


def _lyapunov_mass(study):
    """``1 / w_n^2`` per axis (the mass of the per-unit-stiffness plant)."""
    return tuple(1.0 / (2 * np.pi * a.dynamics.natural_freq_Hz) ** 2 for a in study.axes)


def smc_rbf(study):
    """SMC+RBF as designed, its networks starting at the offline fit ``W*``.

    The weights start at the offline fit ``W*`` of the identified ``G`` (the fit that gives
    ``delta_eps``), not at zero as the paper does: ``W*`` is the centre of the set the weight
    law keeps them in (leakage toward it, a ball around it), and from zero, on the default
    stage, the first period of the circle is 0.86 um RMS (x) against 0.03 um (docs/method.md, 4.3).

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    SlidingModeController
    """
    weights = tuple(a.network_fit.weights for a in study.axes)
    return SlidingModeController(study.models, tuple(a.smc.gains for a in study.axes),
                                 study.stage.control_period_s, _voltage_range(study), "SMC+RBF",
                                 initial_weights=weights, reference_weights=weights,
                                 lyapunov_mass_s2=_lyapunov_mass(study))


def smc_alone(study):
    """The designed sliding-mode controller without the networks (``use_rbf`` off; Fig. 12).

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    SlidingModeController
    """
    gains = tuple(a.smc.gains.with_options(use_rbf=False) for a in study.axes)
    return SlidingModeController(study.models, gains, study.stage.control_period_s, _voltage_range(study),
                                 "SMC alone", lyapunov_mass_s2=_lyapunov_mass(study))


def smc_rbf_paper_gains(study):
    """SMC+RBF with the paper's Table 1 as written (:func:`~piezodesign.controllers.smc_design.paper_gains`),
    networks starting at zero.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    SlidingModeController
    """
    gains = tuple(paper_gains(a.smc.gains.nets) for a in study.axes)
    return SlidingModeController(study.models, gains, study.stage.control_period_s, _voltage_range(study),
                                 "SMC+RBF paper gains", lyapunov_mass_s2=_lyapunov_mass(study))


def _tuned_pid(study, label, coupling=True):
    """The study's tuned PD or PI (``label``) with the feedforward SMC+RBF gets (inverse
    hysteresis and the identified coupling; ``coupling=False``: inverse hysteresis only), both axes."""
    gains = tuple(getattr(a, label.lower()).gains for a in study.axes)
    if not coupling:
        return PID.for_stage(study.stage, study.models, gains, name=label)
    # the corners the comparators were tuned on, both axes (the nominal alone without a set)
    corners = [c for a in study.axes for c, _ in (a.pi or a.pd).corner_margins.corners]
    filtered = coupling_filter(corners)
    # the PD reads the other axis through the low-pass: unfiltered, its loop (Ms = 2 near the
    # resonance) oscillated through both axes' resonances on the default set's fastest corner.
    # The PI's read is chosen from the identified models (coupling_read): unfiltered it cancels the
    # other axis' ringing at the default set's slowest corners (1.70x its nominal RMS there against
    # 2.41x filtered), and on fast_light_50k it destabilises the pair of resonances (13.2 um RMS)
    read = coupling_read(study)[0] if label == "PI" else filtered
    return PID.for_stage(study.stage, study.models, gains, name=label,
                         coupling=tuple(tuple(a.coupling) for a in study.axes),
                         coupling_filter=read)


def coupling_read(study):
    """The PI's coupling read for a study (:func:`~piezodesign.controllers.resonance.choose_coupling_read`
    on the identified axes, the PI's gains and every corner), computed once per study.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    (ResonanceFilter or None, dict)
        The read (None: unfiltered) and what was measured.
    """
    cached = getattr(study, "_pi_coupling_read", None)
    if cached is not None:
        return cached
    per_axis = [[c for c, _ in a.pi.corner_margins.corners] for a in study.axes]
    filtered = coupling_filter(per_axis[0] + per_axis[1])
    slopes = tuple(float(a.coupling[0]) if len(a.coupling) else 0.0 for a in study.axes)
    out = choose_coupling_read(list(zip(*per_axis)), tuple(a.pi.gains for a in study.axes), slopes,
                               filtered, study.stage.control_period_s)
    object.__setattr__(study, "_pi_coupling_read", out)
    return out


def pd(study):
    """PD with inverse-hysteresis and coupling feedforward (the paper's comparator), the largest ``kp``
    (:func:`~piezodesign.controllers.tuning.best_pd`) meeting the design's margins and
    sensitivity peak at every corner of its uncertainty set.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    PID
    """
    return _tuned_pid(study, "PD")


def pi(study):
    """PI with inverse-hysteresis and coupling feedforward, the largest ``ki``
    (:func:`~piezodesign.controllers.tuning.tune_pi`) meeting the same margins, sensitivity
    peak and set as the PD.

    Parameters
    ----------
    study : StudyDesign

    Returns
    -------
    PID
    """
    return _tuned_pid(study, "PI")


#: The controllers of the comparison, in report order.
REGISTRY = (
    ControllerEntry("smc_rbf", "SMC+RBF", smc_rbf, "smc_rbf.json"),
    ControllerEntry("smc_alone", "SMC alone", smc_alone, design="SMC+RBF"),
    ControllerEntry("smc_paper_gains", "SMC+RBF paper gains", smc_rbf_paper_gains, design="SMC+RBF"),
    ControllerEntry("pd", "PD", pd, "pd.json"),
    ControllerEntry("pi", "PI", pi, "pi.json"),
)
#: Their labels, in report order.
LABELS = tuple(e.label for e in REGISTRY)
#: Their command-line ids, in report order.
IDS = tuple(e.id for e in REGISTRY)


def entry(key):
    """The registry entry of a command-line id or a label.

    Parameters
    ----------
    key : str
        One of :data:`IDS` (``"smc_rbf"``) or :data:`LABELS` (``"SMC+RBF"``).

    Returns
    -------
    ControllerEntry

    Raises
    ------
    ConfigError
        For an unknown key (the message lists the known ids and labels).
    """
    for e in REGISTRY:
        if key in (e.id, e.label):
            return e
    raise ConfigError(f"unknown controller {key!r}; ids are {', '.join(IDS)}, labels {', '.join(LABELS)}")


def refused_labels(refused):
    """The labels of the controllers that cannot be built when the designs in ``refused`` were refused.

    SMC alone and the paper's gains reuse the SMC+RBF design (its networks and the identified
    axis), so they go with it.

    Parameters
    ----------
    refused : dict
        ``label -> ...`` of the refused designs (:func:`~piezodesign.study.experiments.design_study`).

    Returns
    -------
    dict
        ``label -> the refused design it needs`` (itself for one refused directly), in registry order.
    """
    return {e.label: e.design or e.label for e in REGISTRY if (e.design or e.label) in refused}


def build(study, labels=None):
    """New controllers for a study, by label.

    ``"SMC+RBF"`` starts its weights at the offline fit ``W*`` of the identified ``G``, not
    at zero as the paper does (:func:`smc_rbf` says why); ``"SMC+RBF paper gains"``
    (Table 1 as written) starts at zero.

    Parameters
    ----------
    study : StudyDesign
    labels : sequence of str, optional
        Labels of :data:`LABELS` (default all), built in that order.

    Returns
    -------
    dict
        ``{label: controller}``.

    Raises
    ------
    ConfigError
        For an unknown label.
    """
    labels = LABELS if labels is None else tuple(labels)
    return {label: entry(label).factory(study) for label in labels}

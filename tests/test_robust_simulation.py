"""Designed on the nominal stage, run on the corners of the default uncertainty set.

Every controller of the comparison that the design tunes (SMC+RBF, PD, PI) is designed once
on the default stage (identification included) and run, unchanged, on stages perturbed to
the corners of :class:`~piezodesign.stage.uncertainty.UncertaintySet` (resonance ±30 %,
damping down to 0.01, moving mass ±50 %, hysteresis gain ±20 %, one more sample of delay)
in the nonlinear simulation.  SMC+RBF and PI must stay within 2x their nominal RMS; no run
of any controller may diverge (a diverging run fails, it is not a table entry).

The PD (the paper's comparator) is held to 2x against its run on the nominal stage with the
corner's hysteresis gain (every other figure nominal), not against the nominal stage itself:
a PD has no integral action, so its error is the feedforward's error times
``1/(1 + kp g)``, and a hysteresis gain ``g`` = 0.8 or 1.2 adds ``(1 - g) x_d`` to that
error (0.2 x 45 um RMS of the circle's reference), which no PD gain takes out: the ratio to
nominal is set by the gain error alone.  Measured on the default stage with the coupling
compensated (the PD's margins over the set cap ``kp`` near 0.009): 4.5x (sine), 4.0x
(multisine), 4.2x (circle) at the gain-1.2 corners, the same (to 0.01x) at all 16 of them
whatever their resonance, damping, mass and delay; a P with a
second-order low-pass on its error at 0.15 or 0.05 times the lowest resonance of the set
reaches ``kp`` 0.86 or 3.9 at every corner (Ms <= 2), cuts the nominal RMS from 2.5 to 1.4 or
0.54 um (circle X), and still shows 3.8x (3.9x, 3.5x on the sine).  What the PD's loop must do is hold against
the rest of the set (resonance, damping, mass, delay), and that is what is tested.

Which runs, to stay near a minute on two cores:

* every one of the 32 corners on a short task: the first three seconds of the circle (from
  rest), measured after the first second, against the nominal's same window;
* the circle task at full length (three periods, the first not measured) for every
  controller on the corners hardest for the loops: the lowest and the highest resonance, each least
  damped, with the larger hysteresis gain and the extra delay, and the lowest resonance
  with the smaller gain and no extra delay (where an adapted coupling sub-network made
  SMC+RBF diverge: :func:`~piezodesign.controllers.smc_design.design_smc` ``adapt_coupling``).
"""

import numpy as np
import pytest

from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle, simulate
from piezodesign.stage.uncertainty import Perturbation, UncertaintySet
from piezodesign.study.experiments import TASKS, controllers_of, design_study, run_task

LABELS = ("SMC+RBF", "PD", "PI")
RATIO = 2.0
#: Not diverging: the RMS stays below this fraction of the reference's 60 um range (the
#: diverging runs seen reached 60-200 um).
BOUNDED = 0.5


@pytest.fixture(scope="module")
def designed():
    stage = p615_like()
    study = design_study(stage)
    return stage, study


def _rms(stage, study, label, duration_s, settle_s):
    ctrl = controllers_of(study, [label])[label]
    res = simulate(stage, ctrl, circle(), duration_s, seed=0)
    m = res.metrics(settle_s)
    assert np.all(np.isfinite(res.v_applied_V)), f"{label}: non-finite command"
    return np.array([v["rms_um"] for v in m.values()]), float(np.max(np.abs(np.diff(res.v_applied_V, axis=0))))


def _nominal_rms(stage, study, label, corner, nominal, duration_s, settle_s, cache):
    """What a corner's RMS is held against: the nominal run; for the PD, its run on the nominal
    stage with the corner's hysteresis gain (see the module docstring)."""
    if label != "PD":
        return nominal[label]
    g = corner.hysteresis_gain_factor
    if g not in cache:
        st = Perturbation(hysteresis_gain_factor=g, label=f"gain {g:g}").apply(stage)
        cache[g] = _rms(st, study, label, duration_s, settle_s)[0]
    return cache[g]


def _hard_corners():
    """The five hardest corners, by their figures."""
    corners = UncertaintySet().corners()[1:]
    out = []
    for c in corners:
        f = c.natural_freq_factor / np.sqrt(c.mass_factor)
        out.append((c, f))
    lo = min(f for _, f in out)
    hi = max(f for _, f in out)
    pick = []
    for c, f in out:
        low_damp = c.damping_ratio is not None
        if low_damp and c.hysteresis_gain_factor > 1 and c.extra_delay_samples == 1 and f in (lo, hi):
            pick.append(c)
        elif low_damp and f == lo and c.hysteresis_gain_factor < 1 and c.extra_delay_samples == 0:
            pick.append(c)
    return pick


def test_the_hard_corners_are_picked():
    picked = _hard_corners()
    assert len(picked) >= 3
    assert len({c.label for c in picked}) == len(picked)


@pytest.mark.slow
def test_every_controller_holds_on_the_hard_corners_circle_full_length(designed):
    stage, study = designed
    task = TASKS["circle"]
    nominal = {lab: _rms(stage, study, lab, task.duration_s, task.settle_s)[0] for lab in LABELS}
    worst, same_gain = {}, {}
    for corner in _hard_corners():
        st = corner.apply(stage)
        for lab in LABELS:
            rms, _ = _rms(st, study, lab, task.duration_s, task.settle_s)
            ref = _nominal_rms(stage, study, lab, corner, nominal, task.duration_s, task.settle_s, same_gain)
            ratio = float(np.max(rms / ref))
            worst[lab] = max(worst.get(lab, 0.0), ratio)
            assert np.max(rms) < BOUNDED * 60.0, f"{lab} diverges on {corner.label}: RMS {rms} um"
            assert ratio <= RATIO, (f"{lab} on {corner.label} ({corner.to_dict()}): RMS {rms} um,"
                                    f" {ratio:.2f}x its nominal {ref} um")
    print("worst corner RMS ratio, circle:", worst)


@pytest.mark.slow
def test_every_controller_holds_on_every_corner_short_run(designed):
    stage, study = designed
    nominal = {lab: _rms(stage, study, lab, 3.0, 1.0)[0] for lab in LABELS}
    worst, same_gain = {}, {}
    for corner in UncertaintySet().corners()[1:]:
        st = corner.apply(stage)
        for lab in LABELS:
            rms, _ = _rms(st, study, lab, 3.0, 1.0)
            ref = _nominal_rms(stage, study, lab, corner, nominal, 3.0, 1.0, same_gain)
            ratio = float(np.max(rms / ref))
            worst[lab] = max(worst.get(lab, 0.0), ratio)
            assert np.max(rms) < BOUNDED * 60.0, f"{lab} diverges on {corner.label}: RMS {rms} um"
            assert ratio <= RATIO, (f"{lab} on {corner.label} ({corner.to_dict()}): RMS {rms} um,"
                                    f" {ratio:.2f}x its nominal {ref} um")
    print("worst corner RMS ratio, 3 s:", worst,
          "; PD against the nominal stage itself:", {g: float(np.max(r / nominal["PD"])) for g, r in same_gain.items()})


@pytest.mark.slow
def test_the_pi_holds_on_every_corner_on_every_paper_task_full_length(designed):
    """The PI on each paper task at full length, at all 32 corners: within 2x its nominal RMS.

    The sine task drives Y open loop by a voltage: at the slowest, least damped corners
    (257 Hz, zeta 0.01) Y rings and the ringing reaches X through the coupling; read through the
    coupling low-pass the PI's compensation missed it (2.41x at corner 15).  The read is chosen
    from the identified models (:func:`~piezodesign.study.registry.coupling_read`): on this
    stage, unfiltered.
    """
    from piezodesign.study.registry import coupling_read
    stage, study = designed
    read, measured = coupling_read(study)
    assert read is None, f"the PI's coupling read on the default stage is filtered: {measured}"
    worst = {}
    for task in TASKS:
        ref = study.reference(task)
        nominal = None
        for corner in UncertaintySet().corners():
            ctrl = controllers_of(study, ["PI"])["PI"]
            _, m = run_task(corner.apply(stage), ctrl, task, reference=ref)
            rms = np.array([v["rms_um"] for v in m.values()])
            if nominal is None:
                nominal = rms
                continue
            ratio = float(np.max(rms / nominal))
            worst[task] = max(worst.get(task, 0.0), ratio)
            assert np.max(rms) < BOUNDED * 60.0, f"PI diverges on {corner.label}, {task}: RMS {rms} um"
            assert ratio <= RATIO, (f"PI on {corner.label} ({corner.to_dict()}), {task}: RMS {rms} um,"
                                    f" {ratio:.2f}x its nominal {nominal} um")
    print("PI, worst corner RMS ratio per task:", worst)

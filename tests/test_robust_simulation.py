"""Designed on the nominal stage, run on the corners of the default uncertainty set.

Every controller of the comparison that the design tunes (SMC+RBF, PD, PI) is designed once
on the default stage (identification included) and run, unchanged, on stages perturbed to
the corners of :class:`~piezodesign.stage.uncertainty.UncertaintySet` (resonance ±30 %,
damping down to 0.01, moving mass ±50 %, hysteresis gain ±20 %, one more sample of delay)
in the nonlinear simulation.  SMC+RBF and PI must stay within 2x their nominal RMS; no run
of any controller may diverge (a diverging run fails, it is not a table entry).  The PD
(the paper's comparator) is held to not diverging only: its largest gain meeting the
margins over the set is about 0.01, so its error is the feedforward's, which scales with
the hysteresis gain error (about 5x its nominal at a -20 % corner).

Which runs, to stay near a minute on two cores:

* every one of the 32 corners on a short task: the first three seconds of the circle (from
  rest), measured after the first second, against the nominal's same window;
* the circle task at full length (three periods, the first not measured) for SMC+RBF and
  PI on the corners hardest for the loops: the lowest and the highest resonance, each least
  damped, with the larger hysteresis gain and the extra delay, and the lowest resonance
  with the smaller gain and no extra delay (where an adapted coupling sub-network made
  SMC+RBF diverge: :func:`~piezodesign.controllers.smc_design.design_smc` ``adapt_coupling``).
"""

import numpy as np
import pytest

from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle, simulate
from piezodesign.stage.uncertainty import UncertaintySet
from piezodesign.study.experiments import TASKS, controllers_of, design_study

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
def test_smc_rbf_and_pi_hold_on_the_hard_corners_circle_full_length(designed):
    stage, study = designed
    task = TASKS["circle"]
    nominal = {lab: _rms(stage, study, lab, task.duration_s, task.settle_s)[0] for lab in ("SMC+RBF", "PI")}
    worst = {}
    for corner in _hard_corners():
        st = corner.apply(stage)
        for lab in ("SMC+RBF", "PI"):
            rms, _ = _rms(st, study, lab, task.duration_s, task.settle_s)
            ratio = float(np.max(rms / nominal[lab]))
            worst[lab] = max(worst.get(lab, 0.0), ratio)
            assert ratio <= RATIO, (f"{lab} on {corner.label} ({corner.to_dict()}): RMS {rms} um,"
                                    f" {ratio:.2f}x its nominal {nominal[lab]} um")
    print("worst corner RMS ratio, circle:", worst)


@pytest.mark.slow
def test_every_controller_holds_on_every_corner_short_run(designed):
    stage, study = designed
    nominal = {lab: _rms(stage, study, lab, 3.0, 1.0)[0] for lab in LABELS}
    worst = {}
    for corner in UncertaintySet().corners()[1:]:
        st = corner.apply(stage)
        for lab in LABELS:
            rms, _ = _rms(st, study, lab, 3.0, 1.0)
            ratio = float(np.max(rms / nominal[lab]))
            worst[lab] = max(worst.get(lab, 0.0), ratio)
            assert np.max(rms) < BOUNDED * 60.0, f"{lab} diverges on {corner.label}: RMS {rms} um"
            if lab != "PD":
                assert ratio <= RATIO, (f"{lab} on {corner.label} ({corner.to_dict()}): RMS {rms} um,"
                                        f" {ratio:.2f}x its nominal {nominal[lab]} um")
    print("worst corner RMS ratio, 3 s:", worst)

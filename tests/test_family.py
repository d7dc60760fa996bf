"""The supported envelope: every stage of the family is designed, validated and run on the tasks.

Each ``tests/stages/*.toml`` (written by ``scripts/make_family.py``; the envelope is stated in
README.md and docs/family.md) goes through :func:`piezodesign.study.family.run_stage`: the
design must succeed, and on every task (as it fits the stage) SMC+RBF must stay within
``max(0.3 um, 0.1 % of travel)`` RMS with voltage steps of at most 0.1 V per period, and no
designed controller (SMC+RBF, PD, PI) may diverge.  The runs are two periods of each task (the
first not measured), to keep the test lean; ``scripts/family_table.py`` runs the paper's three.

A stage that still misses a target is marked ``xfail(strict=True)`` with what was measured:
the day it passes, the mark must go.
"""

from pathlib import Path

import pytest

from piezodesign.study.family import FAMILY_CONTROLLERS, run_stage
from piezodesign.study.experiments import TASKS

STAGES = Path(__file__).parent / "stages"

#: Stages that miss a family target today, with what was measured (scripts/family_table.py).
KNOWN_FAILURES = {
    "slow_light_50k": "validate_study stops on a RuntimeWarning (invalid value in multiply) in "
                      "controllers/certificate.linear_transient for SMC+RBF's scenarios (the 100 Hz, zeta 0.008, "
                      "3-sample loop's predicted transient overflows); run_stage itself meets every target: the PD "
                      "(slew-limit margin) no longer diverges (1.05/0.89/1.05 um RMS), SMC+RBF and PI within target",
}

FILES = sorted(STAGES.glob("*.toml"))


def _params():
    out = []
    for p in FILES:
        marks = [pytest.mark.slow]
        if p.stem in KNOWN_FAILURES:
            marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[p.stem]))
        out.append(pytest.param(p, id=p.stem, marks=marks))
    return out


def test_family_spans_the_envelope():
    """At least ten stages, and the corners of the stated envelope appear among them."""
    from piezodesign.io.config import load_stage
    assert len(FILES) >= 10
    stages = [load_stage(p) for p in FILES]
    fn = [s.axes[0].natural_freq_Hz for s in stages]
    zeta = [s.axes[0].damping_ratio for s in stages]
    rate = [1.0 / s.control_period_s for s in stages]
    assert min(fn) == pytest.approx(100.0) and max(fn) == pytest.approx(2000.0)
    assert min(zeta) == pytest.approx(0.005) and max(zeta) == pytest.approx(0.1)
    assert min(rate) == pytest.approx(5e3) and max(rate) == pytest.approx(5e4)
    assert {s.delay_samples for s in stages} >= {0, 3}
    assert min(s.travel_um for s in stages) == 10.0 and max(s.travel_um for s in stages) == 500.0
    assert any(s.v_min_V == 0.0 and s.v_max_V == 100.0 for s in stages)          # unipolar 0-100 V
    assert any(s.v_min_V == -200.0 and s.v_max_V == 200.0 for s in stages)       # bipolar +-200 V
    coupling = [sum(s.coupling[0]) for s in stages]
    assert min(coupling) == pytest.approx(-0.05) and max(coupling) == pytest.approx(0.05)
    assert max(s.noise_rms_um for s in stages) == pytest.approx(0.02)
    assert {s.axes[0].hysteresis.kind for s in stages} == {"classical", "asymmetric"}


@pytest.mark.parametrize("path", _params())
def test_family_stage_meets_the_targets(path):
    row = run_stage(path, periods=2)
    assert row.designed, row.design_error
    assert set(row.runs) == {(c, t) for c in FAMILY_CONTROLLERS for t in TASKS}
    for task, fit in row.tasks.items():     # every reference the stage runs is inside its reach
        for n in "xy":
            run, reach = fit["run_range_um"][n], fit["reachable_um"][n]
            if run is not None:
                assert reach[0] - 1e-9 <= run[0] and run[1] <= reach[1] + 1e-9, (task, n)
    failures = row.failures()
    assert not failures, "\n".join(failures)

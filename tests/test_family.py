"""The supported envelope: every stage of the family is designed, validated and run on the tasks.

Each ``tests/stages/*.toml`` (written by ``scripts/make_family.py``; the envelope is stated in
README.md and docs/family.md) goes through :func:`piezodesign.study.family.run_stage`: the
design must succeed, ``validate_study`` on the circle (certificate, Lyapunov check, scenarios) must
hold, and on every task (as it fits the stage) SMC+RBF must stay within
``max(0.3 um, 0.1 % of travel)`` RMS with voltage steps of at most 0.1 V per period, and no
designed controller (SMC+RBF, PD, PI) may diverge.  The runs are two periods of each task (the
first not measured), to keep the test lean; ``scripts/family_table.py`` runs the paper's three.

A stage that still misses a target is marked ``xfail(strict=True)`` with what was measured:
the day it passes, the mark must go.  Each stage is designed and run once (the module's ``rows``
cache): the targets and the validation are two tests on the same row.
"""

from pathlib import Path

import pytest

from piezodesign.study.family import FAMILY_CONTROLLERS, run_stage
from piezodesign.study.experiments import TASKS

STAGES = Path(__file__).parent / "stages"

#: Stages that miss a family target today, with what was measured (scripts/family_table.py).
KNOWN_FAILURES = {}

#: Stages whose validation fails today, honestly (the certificate cannot be given), with what was measured
#: (``validate_study`` on the circle, as ``run_stage`` runs it; docs/family.md).
VALIDATION_FAILURES = {
    # the reaching run from rest, with the amplifier holding 0 V through the delay and slewing from there
    # (session 7): the certified loop is linear and does not slew; with the slew lifted the same runs stay
    # within their band (measured on each stage's design)
    "fast_heavy_25k": "the reaching run from rest leaves the band the certified loop allows because the amplifier slews from 0 V (since session 7 the simulator holds 0 V through the delay and slews from there, as an amplifier does; before, the first command reached the stage at once): |e| at 16.3 (x) and 16.5 (y) of the band, |S| at 12.0 / 12.0, the Lyapunov check"
                      " rises; with the slew lifted (slew_V_per_s 1e15) |e| at 1.13 / 1.13, |S| at 1.07 / 1.07, still"
                      " outside (cause not found: it was 1.09 / 1.10 from the old start, the run leading the linear"
                      " prediction by about two samples)",
    "p615_identified": "the reaching run from rest leaves the band the certified loop allows because the amplifier slews from 0 V (since session 7 the simulator holds 0 V through the delay and slews from there, as an amplifier does; before, the first command reached the stage at once): |e| at 2.50 (x) and 2.88 (y) of the band, |S| at 1.31 / 1.49, the"
                       " Lyapunov check rises; with the slew lifted |e| at 0.85 / 0.88, |S| at 0.86 / 0.88",
    "short_bipolar": "the reaching run from rest leaves the band the certified loop allows because the amplifier slews from 0 V (since session 7 the simulator holds 0 V through the delay and slews from there, as an amplifier does; before, the first command reached the stage at once): |e| at 1.38 (x) and 1.52 (y) of the band (|S| at 0.52 / 0.56), the Lyapunov"
                     " check rises; with the slew lifted |e| at 0.73 / 0.81, |S| at 0.77 / 0.83",
    "small_noisy": "the reaching run from rest leaves the band the certified loop allows because the amplifier slews from 0 V (since session 7 the simulator holds 0 V through the delay and slews from there, as an amplifier does; before, the first command reached the stage at once): |e| at 2.01 (x) and 2.00 (y) of the band (|S| at 0.79 / 0.77); with the slew"
                   " lifted |e| at 0.25 / 0.24, |S| at 0.35 / 0.33",
    "stiff_light": "the reaching run from rest leaves the band the certified loop allows because the amplifier slews from 0 V (since session 7 the simulator holds 0 V through the delay and slews from there, as an amplifier does; before, the first command reached the stage at once): |e| at 1.86 (x) and 2.10 (y) of the band, |S| at 1.50 / 1.41, the Lyapunov"
                   " check rises; with the slew lifted |e| at 0.82 / 0.85, |S| at 0.85 / 0.87",
    "slow_heavy_5k": "the Lyapunov check rises over 5 ms on 25621 of 50509 (x) and 25311 of 50231 (y) judged samples"
                     " (circle 25550 of 50210 on x): the law is not the certified loop, whose networks are one integrator"
                     " counted from the needed input W; the law's networks read the reference, so their output also follows"
                     " W (m_k = dG_hat + dt K_I S_f: 0.0042 um a period RMS, correlation 0.9985 with dW_k), an input on"
                     " G_hat - W the certified loop lacks, which its modal P weights 23017 per um (the 3-sample delay chain,"
                     " poles at |z| 0.005) against ||b_w||_P 8.57: V = (23017 m_k-1)^2 up to 21400 against the level 1901."
                     " The certified loop driven by the run's own dW and noise judges nothing (V <= 5.0); docs/family.md."
                     " The observed |P| is within its estimate (6.6 / 7.3 um against 16.5 / 16.5 um)",
    "slow_light_50k": "error bound 4.04 (x) and 4.17 (y) um against the 2 um specification (measured 0.05 um): the"
                      " loop's ||R||_1 is 5 300 um per um, and the reference's rate alone (30 um/s) gives 3.2 um of it;"
                      " the Lyapunov check rises on 9683 of 19218 (x) judged samples of the reaching run (V_k+N / V_k"
                      " up to 104; not analysed: the identified damping ratio is 0.0081, the stage's 0.005); the disturbance"
                      " step's |e| reaches 1.01 of the band on x",
}

FILES = sorted(STAGES.glob("*.toml"))


def _params(known):
    out = []
    for p in FILES:
        marks = [pytest.mark.slow]
        if p.stem in known:
            marks.append(pytest.mark.xfail(strict=True, reason=known[p.stem]))
        out.append(pytest.param(p, id=p.stem, marks=marks))
    return out


@pytest.fixture(scope="module")
def rows():
    """``run_stage`` once per stage file, shared by the targets' and the validation's tests."""
    return {}


def _row(rows, path):
    if path not in rows:
        rows[path] = run_stage(path, periods=2)
    return rows[path]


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


@pytest.mark.parametrize("path", _params(KNOWN_FAILURES))
def test_family_stage_meets_the_targets(path, rows):
    row = _row(rows, path)
    assert row.designed, row.design_error
    assert set(row.runs) == {(c, t) for c in FAMILY_CONTROLLERS for t in TASKS}
    for task, fit in row.tasks.items():     # every reference the stage runs is inside its reach
        for n in "xy":
            run, reach = fit["run_range_um"][n], fit["reachable_um"][n]
            if run is not None:
                assert reach[0] - 1e-9 <= run[0] and run[1] <= reach[1] + 1e-9, (task, n)
    failures = row.failures()
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("path", _params(VALIDATION_FAILURES))
def test_family_stage_validates(path, rows):
    """``validate_study`` on the circle holds: every condition, the certificate beside what the run observed,
    the sampled loop's Lyapunov check (judged: "not judged" is not a pass) and the scenarios' band checks."""
    row = _row(rows, path)
    assert row.designed, row.design_error
    assert row.validation_ok is True, "\n".join([f"validate: {row.validation_ok}"] + row.validation_failed)

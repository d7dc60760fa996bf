"""Tasks that fit the stage: reachable ranges, the paper's references as written or scaled, refusals."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from piezodesign.cli import main
from piezodesign.controllers.pid import PID, PIDGains
from piezodesign.errors import UnreachableReferenceError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.io.artefacts import save_controller
from piezodesign.io.config import load_stage
from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle
from piezodesign.study.experiments import (TASKS, fit_study_tasks, identification_span_V, paper_reference,
                                           task_fits)
from piezodesign.study.task_fit import check_reachable, fit_task, reachable_range_um, reference_extent_um

STAGES = Path(__file__).parent / "stages"


def _linear(gain_um_per_V, offset_um=0.0):
    """A hysteresis-free model: y = offset + gain v."""
    return PrandtlIshlinskii(np.array([0.0]), np.array([gain_um_per_V]), offset=offset_um)


def test_identification_span_is_fig9_on_the_default_stage():
    assert identification_span_V(p615_like()) == (0.0, 100.0)
    st = dataclasses.replace(p615_like(), v_min_V=-200.0, v_max_V=200.0)
    lo, hi = identification_span_V(st)
    assert lo == pytest.approx(-200 + 400 / 7) and hi == pytest.approx(200 - 400 / 7)


def test_paper_reference_unchanged_on_the_default_span():
    t = np.linspace(0.0, 6.0, 301)
    for task in TASKS:
        a = paper_reference(task).sample(t)
        b = TASKS[task].reference().sample(t)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_reachable_range_of_linear_models():
    reach = reachable_range_um((_linear(0.5), _linear(0.25, 10.0)), (0.0, 100.0))
    assert reach[0] == pytest.approx((0.0, 50.0))
    assert reach[1] == pytest.approx((10.0, 35.0))


def test_reference_inside_reach_runs_as_written():
    ref = circle()                                   # 10..70 um on both axes
    fit = fit_task("circle", ref, TASKS["circle"].duration_s, ((0.0, 100.0), (0.0, 100.0)))
    assert not fit.scaled and fit.scale == 1.0 and fit.reference is ref
    assert "as written" in fit.describe()


def test_reference_outside_reach_is_scaled_into_it_keeping_its_shape():
    ref = circle()
    reach = ((-5.0, 25.0), (2.0, 50.0))              # x narrower (30 um) than the circle (60 um)
    fit = fit_task("circle", ref, TASKS["circle"].duration_s, reach)
    assert fit.scaled
    assert fit.scale == pytest.approx(0.5, rel=1e-4)   # one factor for both axes
    for (lo, hi), (rlo, rhi) in zip(fit.fitted_um, reach):
        assert rlo - 1e-9 <= lo and hi <= rhi + 1e-9
        assert hi - lo == pytest.approx(30.0, rel=1e-4)
    t = np.linspace(0.0, 6.0, 500)
    r = fit.reference.sample(t)[0]
    radius = np.hypot(r[:, 0, 0] - np.mean(fit.fitted_um[0]), r[:, 1, 0] - np.mean(fit.fitted_um[1]))
    np.testing.assert_allclose(radius, 15.0, rtol=1e-3)   # still a circle, half the radius
    np.testing.assert_allclose(r[:, 0, 1], 0.5 * ref.sample(t)[0][:, 0, 1])   # velocity scaled too
    check_reachable(fit.reference, TASKS["circle"].duration_s, reach)        # the fit is reachable
    d = fit.to_dict()
    assert d["scaled"] and d["scale"] == pytest.approx(0.5, rel=1e-4) and "scaled by 0.5" in d["summary"]


def test_reference_only_moved_when_it_fits_elsewhere():
    fit = fit_task("circle", circle(), TASKS["circle"].duration_s, ((100.0, 200.0), (100.0, 200.0)))
    assert fit.scale == 1.0 and fit.scaled
    assert fit.shift_um == pytest.approx((90.0, 90.0), rel=1e-3)   # 10..70 -> 100..160: the least move


def test_unreachable_reference_is_refused_naming_axis_and_range():
    with pytest.raises(UnreachableReferenceError, match=r"axis y for 10\.\.70 um, outside .* 0\.\.50 um"):
        check_reachable(circle(), TASKS["circle"].duration_s, ((0.0, 100.0), (0.0, 50.0)), "the circle")


def test_voltage_driven_axis_has_no_extent():
    ext = reference_extent_um(paper_reference("sine_y_driven"), 6.0)
    assert ext[1] is None and ext[0] == pytest.approx((10.0, 70.0), abs=1e-3)


def test_short_stage_tasks_are_scaled_into_its_true_reach():
    """On the 40 um, +-150 V family stage (with its own models standing in for identified ones)
    the paper's references leave the range: every task is scaled, and the scaled ones stay inside."""
    stage = load_stage(STAGES / "short_bipolar.toml")
    models = tuple(a.hysteresis for a in stage.axes)
    fits = fit_study_tasks(stage, models)
    lo, hi = fits["circle"].reach_um[0]
    assert hi - lo < 60.0
    for task, fit in fits.items():
        assert fit.scaled and fit.scale < 1.0, task
        check_reachable(fit.reference, TASKS[task].duration_s, fit.reach_um)
    with pytest.raises(UnreachableReferenceError, match="task multisine asks axis x"):
        task_fits(stage, models, ["multisine"], as_written=True)


@pytest.fixture(scope="module")
def short_pi(tmp_path_factory):
    """A PI artefact for the short stage, on its own models (no design run)."""
    stage = load_stage(STAGES / "short_bipolar.toml")
    c = PID(tuple(a.hysteresis for a in stage.axes), stage.control_period_s, PIDGains(0.0, 50.0, 0.0),
            stage.v_min_V, stage.v_max_V, name="PI")
    path = tmp_path_factory.mktemp("short") / "pi.json"
    save_controller(c, path)
    return path


def test_cli_simulate_refuses_the_paper_reference_the_stage_cannot_reach(short_pi, capsys):
    code = main(["simulate", str(STAGES / "short_bipolar.toml"), "--task", "circle",
                 "--controller-file", str(short_pi), "--reference", "paper"])
    err = capsys.readouterr().err
    assert code == 2
    assert "task circle asks axis x for 10" in err and "outside the range the stage reaches" in err


def test_cli_simulate_runs_the_scaled_reference_and_says_so(short_pi, capsys):
    code = main(["simulate", str(STAGES / "short_bipolar.toml"), "--task", "circle",
                 "--controller-file", str(short_pi), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    ref = out["reference"]
    assert ref["scaled"] and 0 < ref["scale"] < 1
    lo, hi = ref["reachable_um"]["x"]
    assert lo - 1e-9 <= ref["run_range_um"]["x"][0] and ref["run_range_um"]["x"][1] <= hi + 1e-9
    # the scaled run stays off the amplifier's limits: an error far below the reference's span
    assert out["metrics"]["x"]["max_um"] < 0.1 * (ref["run_range_um"]["x"][1] - ref["run_range_um"]["x"][0])

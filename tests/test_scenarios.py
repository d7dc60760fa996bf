"""The scenarios that make S leave the band (a reaching phase, a disturbance step): the certified
loop's prediction agrees with the certificate's norms, the band check can hold, fail and judge
nothing, and the Lyapunov check of an axis is judged on whichever run has samples to judge."""

import numpy as np
import pytest

from piezodesign.controllers.certificate import linear_transient, loop_norms, residual_impulses
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.smc import SMCGains
from piezodesign.controllers.stability import BoundReport, Check, LyapunovCheck, PerturbationBound
from piezodesign.study.experiments import AxisDesign, StudyDesign, Validation
from piezodesign.study.scenarios import band_allowance, judge_band

W_N = 2 * np.pi * 450.0
DT = 1e-4
LOOP = dict(w_rad_s=W_N, zeta=0.05, dt_s=DT, delay_samples=1, gain=1.05)


@pytest.fixture(scope="module")
def gains():
    nets = (SubNetwork.covering(-2e4, 2e4), SubNetwork.covering(-400, 400),
            SubNetwork.covering(-10, 110), SubNetwork.covering(-10, 110))
    # lambda 0.5 w, eta = 7e-6 s as the designed default; without its resonance filter, a smaller K_I (stable)
    return SMCGains(1414.0, 3.5e-6, 30.0, (0.0004, 0.002, 0.008, 0.0), nets, gamma_bias=0.005,
                    boundary_layer_um_per_s=30.0 / 3.5e-6, velocity_filter_s=5e-5, reference_inputs=True)


def test_residual_impulses_sum_to_the_certificate_norms(gains):
    norms = loop_norms(gains, **LOOP)
    n = int(min(400000, max(20000, 30.0 / (1.0 - norms.max_pole_radius))))
    h_e, h_s = residual_impulses(gains, n=n, **LOOP)
    assert np.sum(np.abs(h_e)) == pytest.approx(norms.e_per_dw, rel=1e-6)
    assert np.sum(np.abs(h_s)) == pytest.approx(norms.s_per_dw, rel=1e-6)


def test_linear_transient_rejects_a_disturbance_step_and_reaches_an_offset(gains):
    n = 20000
    e, s, _ = linear_transient(gains, n=n, disturbance_um=5.0, **LOOP)
    assert e[0] == 0.0 and np.max(np.abs(e)) > 1.0          # the step moves the stage ...
    assert abs(e[-1]) < 1e-3 * np.max(np.abs(e))              # ... and the networks' integral rejects it
    e, s, rate = linear_transient(gains, n=n, offset_um=10.0, **LOOP)
    assert e[0] == pytest.approx(-10.0) and s[0] == pytest.approx(-1414.0 * 10.0)
    assert abs(e[-1]) < 1e-3 and abs(s[-1]) < 1.0 and np.max(np.abs(rate)) > 0


def test_judge_band_holds_fails_and_judges_nothing():
    n = 100
    s_pred = 1000.0 * 0.9 ** np.arange(n)
    e_pred = s_pred / 1000.0
    h = 0.5 ** np.arange(n)
    allowed_s, allowed_e = band_allowance(s_pred, e_pred, h, h, np.full(n, 1.0), 0.1, 0.1)
    # the tail of the prediction, plus sum(h) * 1 for the residual, plus the noise part
    assert allowed_s[-1] == pytest.approx(s_pred[-1] + np.sum(h) + 0.1)
    ok = judge_band(0.99 * allowed_s, 0.5 * allowed_e, allowed_s, allowed_e)
    assert ok["ok"] is True and ok["n_judged"] == n and ok["s_over_allowed"] == pytest.approx(0.99)
    s = 0.5 * allowed_s
    s[60] = 1.5 * allowed_s[60]                               # |S| leaves what the loop allows once
    bad = judge_band(s, 0.5 * allowed_e, allowed_s, allowed_e)
    assert bad["ok"] is False and bad["worst_s_sample"] == 60 and bad["s_over_allowed"] == pytest.approx(1.5)
    empty = judge_band(np.zeros(0), np.zeros(0), allowed_s[:0], allowed_e[:0])
    assert empty["ok"] is None and empty["n_judged"] == 0
    assert judge_band(s, s, None, None)["ok"] is False       # no bound: the check fails


def _validation(task_lyap, scenario_lyap, band_ok=True):
    P = PerturbationBound(1.0, 0.0, 0.0)
    rep = BoundReport((Check("x: eta2 > |P| + delta_eps (um)", 3.0, 2.0, True),), P, 0.5)
    axis = AxisDesign(None, None, (), (), 0.0, None, None, rep, ())
    n_task, ok_task = task_lyap
    lyap = LyapunovCheck(100.0, 0.0, n_task, 0, None, None, ok_task)
    n_sc, ok_sc = scenario_lyap
    sc = {"reaching": {"x": {"lyapunov": {"n_judged": n_sc, "n_increasing": 0 if ok_sc else 3, "ok": ok_sc},
                             "band": {"n_judged": 500, "ok": band_ok}}}}
    return Validation(StudyDesign(None, (axis, axis)), "circle", (("x", lyap),), {}, {}, sc)


def test_the_lyapunov_check_is_judged_on_the_scenarios_when_the_task_has_nothing_to_judge():
    v = _validation((0, None), (352, True))
    assert v.ok is True and v.not_judged() == []
    lv = v.lyapunov_verdicts()["x"]
    assert lv["n_judged"] == 352 and lv["runs"] == {"task circle": 0, "reaching": 352}
    assert v.samples_judged("x") == {"certificate": {}, "lyapunov": {"task circle": 0, "reaching": 352},
                                     "band": {"reaching": 500}}
    assert _validation((0, None), (352, False)).ok is False
    nothing = _validation((0, None), (0, None))
    assert nothing.ok is None and nothing.not_judged() == ["x: Lyapunov function of the sampled loop"]
    assert _validation((0, None), (352, True), band_ok=None).not_judged() == ["x: band on reaching"]
    assert _validation((0, None), (352, True), band_ok=False).ok is False

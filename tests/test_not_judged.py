"""A check with nothing to judge is "not judged" (None), never a pass: in the checks,
``Validation.ok``, ``piezodesign validate``, the report's claim and the pytest helpers."""


import numpy as np
import pytest

from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.controllers.stability import (BoundReport, Check, LyapunovCheck, PerturbationBound,
                                               combine_ok, lyapunov_check)
from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle, simulate
from piezodesign.study.experiments import AxisDesign, StudyDesign, Validation
from piezodesign.study.report import claims
from piezodesign.testing import assert_bound_holds, assert_lyapunov_decreasing

W_N = 2 * np.pi * 450.0


@pytest.fixture(scope="module")
def smc_run():
    st = p615_like()
    nets = (SubNetwork.covering(-2e4, 2e4), SubNetwork.covering(-400, 400),
            SubNetwork.covering(-10, 110), SubNetwork.covering(-10, 110))
    g = SMCGains(283.0, 8.8e-5, 30.0, (1e-4,) * 4, nets, gamma_bias=0.02, boundary_layer_um_per_s=3.4e5,
                 velocity_filter_s=5e-5, reference_inputs=True)
    c = SlidingModeController([a.hysteresis for a in st.axes], (g, g), st.control_period_s,
                              lyapunov_mass_s2=(1 / W_N ** 2,) * 2)
    return g, simulate(st, c, circle(), 0.2)


def test_combine_ok_false_wins_then_none():
    assert combine_ok([True, True]) is True
    assert combine_ok([True, None]) is None
    assert combine_ok([None, False, True]) is False
    assert combine_ok([]) is None


def test_lyapunov_check_inside_the_layer_is_not_judged(smc_run):
    g, r = smc_run
    chk = lyapunov_check(r, 0, gains=g, w_rad_s=W_N)
    assert np.max(np.abs(r.signal("S_x"))) < g.boundary_layer_um_per_s     # |S| never left the layer
    assert chk.n_outside == 0 and chk.ok is None and not chk.judged
    judged = lyapunov_check(r, 0, boundary_um_per_s=1.0, settle_s=0.0)     # a boundary |S| does cross
    assert judged.n_outside > 0 and judged.ok is not None


def test_assert_lyapunov_decreasing_fails_on_an_empty_check(smc_run):
    g, r = smc_run
    with pytest.raises(AssertionError, match="nothing judged: no sample had"):
        assert_lyapunov_decreasing(r, 0, gains=g, w_rad_s=W_N)


def test_assert_bound_holds_fails_on_an_empty_report():
    empty = BoundReport((), PerturbationBound(1.0, 0.0, 0.0), 0.5)
    assert empty.ok is None
    with pytest.raises(AssertionError, match="no stability condition to judge"):
        assert_bound_holds(empty)


def _validation(lyap_ok, n_outside):
    P = PerturbationBound(1.0, 0.0, 0.0)
    rep = BoundReport((Check("x: eta2 > |P| + delta_eps (um)", 3.0, 2.0, True),), P, 0.5)
    axis = AxisDesign(None, None, (), (), 0.0, None, None, rep, ())
    lyap = LyapunovCheck(1e5, 0.0, n_outside, 0, 0.0, None, lyap_ok)
    return Validation(StudyDesign(None, (axis, axis)), "circle", (("x", lyap),), {})


def test_validation_ok_is_none_when_a_check_judged_nothing():
    assert _validation(None, 0).ok is None
    assert _validation(None, 0).not_judged() == ["x: Lyapunov function (26)"]
    assert _validation(True, 10).ok is True
    assert _validation(False, 10).ok is False


def _stability_metrics(ok, n_outside):
    checks = [{"name": "x: eta2 > |P| + delta_eps (um)", "value": 3.0, "sense": ">", "limit": 2.0,
               "margin": 1.0, "ok": True, "detail": ""}]
    axis = {"ok": True, "checks": checks, "eta2_um": 3.0, "bound_um": 2.0}
    lyap = {"boundary_um_per_s": 3.4e5, "n_outside": n_outside, "n_increasing": 0, "max_increase": 0.0,
            "first_failure_s": None, "ok": ok}
    return {"stability": {"ok": ok, "task": "circle", "axes": {"x": axis, "y": axis},
                          "lyapunov": {"x": lyap, "y": lyap}}}


def test_section_3_3_claim_is_not_judged_with_the_numbers_when_the_check_is_empty():
    s = claims.judge(claims.stability, _stability_metrics(None, 0))
    assert s["agrees"] is None
    assert "not judged" in s["finding"] and "judged 0 samples on X" in s["finding"]
    assert "Lyapunov" in s["finding"]
    s = claims.judge(claims.stability, _stability_metrics(True, 1200))
    assert s["agrees"] is True and "judged 1200 samples on X" in s["finding"]

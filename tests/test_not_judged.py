"""A check with nothing to judge is "not judged" (None), never a pass: in the checks,
``Validation.ok``, ``piezodesign validate``, the report's claim and the pytest helpers."""


import numpy as np
import pytest

from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.controllers.certificate import loop_lyapunov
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


LOOP = dict(w_rad_s=W_N, zeta=0.05, delay_samples=1)


def _check(g, r, dw_um, noise_um=0.0, **kw):
    lyap = loop_lyapunov(g, dt_s=r.t_s[1] - r.t_s[0], **LOOP)
    return lyapunov_check(r, 0, gains=g, lyap=lyap, w_rad_s=W_N, zeta=0.05, dw_um=dw_um, noise_peak_um=noise_um, **kw)


def test_lyapunov_check_inside_its_level_set_is_not_judged(smc_run):
    g, r = smc_run
    chk = _check(g, r, dw_um=1e6)                         # a level set no state leaves
    assert chk.level > 1e6 and chk.n_judged == 0 and chk.ok is None and not chk.judged
    judged = _check(g, r, dw_um=0.0, settle_s=0.0)         # the level set {0}: every sample with V > 0
    assert judged.n_judged > 0 and judged.ok is not None


def test_assert_lyapunov_decreasing_fails_on_an_empty_check_and_on_an_unstable_loop(smc_run):
    g, r = smc_run
    with pytest.raises(AssertionError, match="nothing judged: V stayed inside its ultimate level set"):
        assert_lyapunov_decreasing(r, 0, gains=g, dw_um=1e6, noise_peak_um=0.0, **LOOP)
    hot = g.with_options(eta1_s=1000 * g.eta1_s)             # the sampled loop unstable: no Lyapunov function
    assert loop_lyapunov(hot, dt_s=r.t_s[1] - r.t_s[0], **LOOP) is None
    with pytest.raises(AssertionError, match="no Lyapunov function: the certified sampled loop is unstable"):
        assert_lyapunov_decreasing(r, 0, gains=hot, dw_um=0.0, noise_peak_um=0.0, **LOOP)


def test_assert_bound_holds_fails_on_an_empty_report():
    empty = BoundReport((), PerturbationBound(1.0, 0.0, 0.0), 0.5)
    assert empty.ok is None
    with pytest.raises(AssertionError, match="no stability condition to judge"):
        assert_bound_holds(empty)


def _validation(lyap_ok, n_outside):
    P = PerturbationBound(1.0, 0.0, 0.0)
    rep = BoundReport((Check("x: eta2 > |P| + delta_eps (um)", 3.0, 2.0, True),), P, 0.5)
    axis = AxisDesign(None, None, (), (), 0.0, None, None, rep, ())
    lyap = LyapunovCheck(1.0, 0.0, n_outside, 0, None, None, lyap_ok)
    return Validation(StudyDesign(None, (axis, axis)), "circle", (("x", lyap),), {})


def test_validation_ok_is_none_when_a_check_judged_nothing():
    assert _validation(None, 0).ok is None
    assert _validation(None, 0).not_judged() == ["x: Lyapunov function of the sampled loop"]
    assert _validation(True, 10).ok is True
    assert _validation(False, 10).ok is False


def _stability_metrics(ok, n_outside):
    checks = [{"name": "x: eta2 > |P| + delta_eps (um)", "value": 3.0, "sense": ">", "limit": 2.0,
               "margin": 1.0, "ok": True, "detail": ""}]
    axis = {"ok": True, "checks": checks, "eta2_um": 3.0, "bound_um": 2.0}
    lyap = {"level": 1.3, "n_judged": n_outside, "n_increasing": 0, "max_ratio": None,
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

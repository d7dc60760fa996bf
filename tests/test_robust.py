"""Margins over an uncertainty set, read exactly; the resonance filter; the robust designs."""

import warnings

import control
import numpy as np
import pytest

from piezodesign.controllers.resonance import ResonanceFilter, design_resonance_filter
from piezodesign.controllers.robust import CornerAxis, corner_axes, loop_margins
from piezodesign.controllers.smc_design import OperatingSet, design_smc, smc_loop
from piezodesign.controllers.tuning import best_pd, tune_pi
from piezodesign.errors import ConfigError, DesignError
from piezodesign.stage.plant import axis_model, p615_like
from piezodesign.stage.uncertainty import UncertaintySet

W = 2 * np.pi * 450.0
DT = 1e-4
OP = OperatingSet(((-1e4, 1e4), (-100.0, 100.0), (0.0, 80.0), (0.0, 80.0)))


def test_corner_axes_follow_what_perturbation_apply_does_to_the_stage():
    stage = p615_like()
    ax = stage.axes[0]
    for p, c in zip(UncertaintySet().corners(), corner_axes(ax.omega_rad_s, ax.damping_ratio, 1.0,
                                                              stage.delay_samples, UncertaintySet())):
        st = p.apply(stage)
        assert c.w_rad_s == pytest.approx(st.axes[0].omega_rad_s, rel=1e-12)
        assert c.zeta == pytest.approx(st.axes[0].damping_ratio, rel=1e-12)
        assert c.delay_samples == st.delay_samples
        assert c.gain == pytest.approx(p.hysteresis_gain_factor)
        G = axis_model(st, 0)
        np.testing.assert_allclose(np.ravel(c.plant_tf().den[0][0]), np.ravel(G.den[0][0]), rtol=1e-10)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_loop_margins_agree_with_python_control_and_a_fine_grid(delay):
    C = control.tf([0.05 + 40 * DT, -0.05], [1.0, -1.0], DT)     # a PI, kp 0.05, ki 40
    P = control.sample_system(control.tf([W * W], [1.0, 2 * 0.05 * W, W * W]), DT)
    L = C * P * control.tf([1.0], [1.0] + [0.0] * delay, DT)
    m = loop_margins(L)
    with warnings.catch_warnings():   # python-control may fall back to its grid ('frd')
        warnings.simplefilter("ignore")
        gm, pm, sm, _, _, _ = control.stability_margins(L)
    assert m.gain_margin_dB == pytest.approx(20 * np.log10(gm), abs=1e-3)
    assert m.phase_margin_deg == pytest.approx(abs(pm), abs=1e-2)
    w = np.linspace(1e-3, np.pi / DT, 2_000_001)[:-1]
    Lw = L(np.exp(1j * w * DT))
    assert m.max_sensitivity >= np.max(1 / np.abs(1 + Lw)) * (1 - 1e-9)
    assert m.max_sensitivity == pytest.approx(np.max(1 / np.abs(1 + Lw)), rel=1e-6)
    assert m.stable == bool(np.max(np.abs(control.feedback(L, 1).poles())) < 1)


def test_loop_margins_refuse_a_continuous_loop():
    with pytest.raises(ConfigError, match="discrete"):
        loop_margins(control.tf([1.0], [1.0, 1.0]))


@pytest.fixture(scope="module")
def robust_smc():
    return design_smc(W, 0.05, DT, 1, OP, 20.0, gain=1.05, uncertainty=UncertaintySet(),
                      resonance_filter=ResonanceFilter("lowpass", 115.0))


def test_the_robust_smc_design_meets_every_limit_at_every_corner_exactly(robust_smc):
    d = robust_smc
    g = d.gains
    eta = g.eta1_s + g.eta2_um / g.boundary_layer_um_per_s
    corners = corner_axes(W, 0.05, 1.05, 1, UncertaintySet())
    assert len(d.corner_margins.corners) == len(corners) == 33
    for c in corners:
        m = loop_margins(smc_loop(c.w_rad_s, c.zeta, DT, c.delay_samples, g.lambda_per_s, eta,
                                  d.K_I_per_s, g.velocity_filter_s, c.gain, g.resonance_filter))
        assert m.stable and m.gain_margin_dB >= 6.0 and m.phase_margin_deg >= 30.0
        assert m.max_sensitivity <= 2.0
    # a design at an end of the search grid says so
    from piezodesign.controllers.smc_design import LAMBDA_FRACTIONS
    at_end = g.lambda_per_s / W in (LAMBDA_FRACTIONS[0], LAMBDA_FRACTIONS[-1])
    assert ("lambda at the" in d.mapping["search"]) == at_end


def test_an_unreachable_set_names_the_corner_and_the_margin():
    with pytest.raises(DesignError, match=r"at corner \d+ \(f_n [\d.]+ Hz.*(gain margin|phase margin|Ms|unstable)"):
        # an undamped resonance at some corner: no loop gain has a gain margin there
        design_smc(W, 0.05, DT, 1, OP, 20.0, gain=1.05, uncertainty=UncertaintySet(damping_ratio_min=0.0))


def test_the_comparators_meet_the_limits_at_every_corner():
    corners = corner_axes(W, 0.05, 1.05, 1, UncertaintySet())
    F = ResonanceFilter("lowpass", 115.0)
    pi = tune_pi(corners[0].plant_tf(), gain_margin_dB=6.0, max_sensitivity=2.0, phase_margin_min_deg=30.0,
                 dt_s=DT, delay_samples=1, corners=corners, resonance_filter=F)
    pd = best_pd(corners[0].plant_tf(), gain_margin_dB=6.0, phase_margin_deg=30.0, max_sensitivity=2.0,
                 dt_s=DT, delay_samples=1, corners=corners)
    for r in (pi, pd):
        w = r.corner_margins.worst
        assert w.stable and w.gain_margin_dB >= 6.0 and w.phase_margin_deg >= 30.0 and w.max_sensitivity <= 2.0
    assert pi.gains.resonance_filter == F
    # without the filter the same limits allow far less integral action
    bare = tune_pi(corners[0].plant_tf(), gain_margin_dB=6.0, max_sensitivity=2.0, phase_margin_min_deg=30.0,
                   dt_s=DT, delay_samples=1, corners=corners)
    assert pi.gains.ki > 5 * bare.gains.ki


def test_the_measured_filter_is_a_lowpass_below_the_lowest_resonance():
    corners = corner_axes(W, 0.05, 1.05, 1, UncertaintySet())
    best, measured = design_resonance_filter(corners, DT)
    f_low = min(c.w_rad_s for c in corners) / 2 / np.pi
    assert best.kind == "lowpass" and best.freq_Hz < f_low
    k = dict(measured)
    assert k[best.describe()] == max(k.values()) and k[best.describe()] > 5 * k["none"]


def test_the_filter_kernel_runs_the_designed_biquad():
    from piezodesign.kernels.filters import biquad_step
    for F in (ResonanceFilter("lowpass", 120.0), ResonanceFilter("notch", 450.0, 1.0)):
        p = np.array(F.coefficients(DT))
        s = np.zeros(4)
        rng = np.random.default_rng(0)
        x = rng.normal(size=500)
        y = np.array([biquad_step(p, 0, s, 0, xi, k == 0) for k, xi in enumerate(np.r_[0.0, x])])[1:]
        num, den = F.discrete(DT)
        import scipy.signal
        np.testing.assert_allclose(y, scipy.signal.lfilter(num, den, x), rtol=1e-9, atol=1e-12)
        # the continuous filter's static gain is 1 and Tustin keeps it
        assert np.sum(num) / np.sum(den) == pytest.approx(1.0, rel=1e-12)


def test_a_filter_round_trips_through_the_artefacts(tmp_path):
    from piezodesign.controllers.pid import PID, PIDGains
    from piezodesign.io.artefacts import load_controller, save_controller
    st = p615_like()
    models = tuple(a.hysteresis for a in st.axes)
    F = ResonanceFilter("lowpass", 120.0)
    c = PID.for_stage(st, models, PIDGains(ki=200.0, resonance_filter=F), name="PI")
    save_controller(c, tmp_path / "pi.json")
    back = load_controller(tmp_path / "pi.json")
    assert back.gains[0].resonance_filter == F
    p0, _ = c.setup()
    p1, _ = back.setup()
    np.testing.assert_array_equal(p0, p1)
    with pytest.raises(ConfigError, match="kind"):
        ResonanceFilter("bandpass", 100.0)


def test_the_coupling_filter_sits_below_the_lowest_resonance_of_every_axis():
    from piezodesign.controllers.resonance import COUPLING_FILTER_FRACTION, coupling_filter
    cx = corner_axes(W, 0.05, 1.05, 1, UncertaintySet())
    cy = corner_axes(0.8 * W, 0.05, 1.05, 1, UncertaintySet())
    F = coupling_filter(cx + cy)
    f_low = min(c.w_rad_s for c in cx + cy) / 2 / np.pi
    assert F.kind == "lowpass" and F.freq_Hz == pytest.approx(COUPLING_FILTER_FRACTION * f_low, rel=1e-12)
    assert f_low < min(c.w_rad_s for c in cx) / 2 / np.pi   # the slower axis sets it
    assert coupling_filter(cx, 0.2).freq_Hz == pytest.approx(0.2 * min(c.w_rad_s for c in cx) / 2 / np.pi)
    with pytest.raises(ConfigError, match="fraction must be below 1"):
        coupling_filter(cx, 1.0)
    with pytest.raises(ConfigError, match="at least one corner"):
        coupling_filter([])


# ---------------------------------------------------------------- the damping loop
def test_the_damping_loop_is_measured_and_damps_the_least_damped_corner_within_the_limits():
    from piezodesign.controllers.resonance import DampingLoop, damping_ratios, design_damping_loop
    from piezodesign.controllers.robust import polynomial_margins
    from piezodesign.controllers.tuning import loop_plant
    corners = corner_axes(W, 0.05, 1.05, 1, UncertaintySet())
    best, measured = design_damping_loop(corners, DT)
    open_loop = float(np.min(damping_ratios(None, corners, DT)))
    assert open_loop == pytest.approx(0.01, abs=0.003)    # the set's least damped corner (ZOH and delay)
    assert best is not None and best.kind == "velocity"
    z = dict(measured)
    assert z[best.describe()] == max(z.values()) == pytest.approx(float(np.min(damping_ratios(best, corners, DT))))
    assert z[best.describe()] > open_loop
    assert any(name.startswith("PPF") for name in z)       # PPF was measured too
    # the kept loop meets the limits alone at every corner, read exactly (not from the design's search)
    kn, kd = best.discrete(DT)
    for c in corners:
        P = loop_plant(c.plant_tf(), dt_s=DT, delay_samples=c.delay_samples)
        m = polynomial_margins(np.convolve(kn, np.ravel(P.num[0][0])), np.convolve(kd, np.ravel(P.den[0][0])), DT)
        assert m.meets(6.0, 30.0, 2.0), (c.describe(), m)
    # a stronger velocity loop (four times the gain) fails somewhere in the set: the delay caps it
    strong = DampingLoop("velocity", 4 * best.gain, best.freq_Hz)
    assert not np.all(np.isfinite(damping_ratios(strong, corners, DT))) or not all(
        polynomial_margins(np.convolve(strong.discrete(DT)[0], np.ravel(P.num[0][0])),
                           np.convolve(strong.discrete(DT)[1], np.ravel(P.den[0][0])), DT).meets(6.0, 30.0, 2.0)
        for P in (loop_plant(c.plant_tf(), dt_s=DT, delay_samples=c.delay_samples) for c in corners))


def test_the_pi_with_a_damping_loop_meets_the_limits_on_the_loop_at_the_plant_input():
    from piezodesign.controllers.resonance import DampingLoop
    from piezodesign.controllers.robust import loop_margins
    from piezodesign.controllers.tuning import loop_plant, pid_tf
    corners = corner_axes(W, 0.05, 1.05, 1, UncertaintySet())
    F = ResonanceFilter("lowpass", 115.0)
    K = DampingLoop("velocity", 1.9e-5, 4000.0)
    pi = tune_pi(corners[0].plant_tf(), gain_margin_dB=6.0, max_sensitivity=2.0, phase_margin_min_deg=30.0,
                 dt_s=DT, delay_samples=1, corners=corners, resonance_filter=F, damping=K)
    assert pi.gains.resonance_filter == F and pi.gains.damping == K
    for (c, m) in pi.corner_margins.corners:
        # (C F + K) P built with python-control's algebra, read exactly
        P = loop_plant(c.plant_tf(), dt_s=DT, delay_samples=c.delay_samples)
        L = (pid_tf(pi.gains, DT) * control.tf(*F.discrete(DT), DT) + control.tf(*K.discrete(DT), DT)) * P
        ref = loop_margins(L)
        assert ref.meets(6.0, 30.0, 2.0), (c.describe(), ref)
        assert m.max_sensitivity == pytest.approx(ref.max_sensitivity, rel=1e-6)
        assert m.gain_margin_dB == pytest.approx(ref.gain_margin_dB, rel=1e-6)
    # the tuned loop without its damping loop is another loop: its margins differ at some corner
    assert any(abs(loop_margins(pid_tf(pi.gains, DT) * control.tf(*F.discrete(DT), DT)
                                * loop_plant(c.plant_tf(), dt_s=DT, delay_samples=c.delay_samples)).max_sensitivity
                   - m.max_sensitivity) > 1e-3 for c, m in pi.corner_margins.corners)


def test_the_damping_kernel_runs_the_designed_biquad_from_rest():
    from piezodesign.controllers.resonance import DampingLoop
    from piezodesign.kernels.filters import damping_step
    import scipy.signal
    for K in (DampingLoop("velocity", 2e-5, 4000.0), DampingLoop("ppf", 0.2, 300.0)):
        p = np.array(K.coefficients(DT))
        s = np.zeros(4)
        x0 = 30.0
        x = x0 + np.random.default_rng(0).normal(size=500)
        y = np.array([damping_step(p, 0, s, 0, xi, k == 0) for k, xi in enumerate(np.r_[x0, x])])
        num, den = K.discrete(DT)
        # at rest at x0 the output is the static gain times x0 (0 for velocity feedback, -0.2 x0 for the PPF)
        k_dc = float(np.sum(num) / np.sum(den))
        assert y[0] == pytest.approx(k_dc * x0, abs=1e-9)
        zi = scipy.signal.lfiltic(num, den, [k_dc * x0] * 2, [x0] * 2)
        np.testing.assert_allclose(y[1:], scipy.signal.lfilter(num, den, x, zi=zi)[0], rtol=1e-9, atol=1e-9)
    b0, b1, b2, _, _ = DampingLoop("velocity", 2e-5, 4000.0).coefficients(DT)
    assert b1 == 0.0 and b0 == -b2                                  # a zero at z = 1: no static gain
    with pytest.raises(ConfigError, match="DampingLoop.kind"):
        DampingLoop("irc", 1.0, 100.0)
    with pytest.raises(ConfigError, match="missing key 'gain'"):
        DampingLoop.coerce({"kind": "velocity", "freq_Hz": 100.0})

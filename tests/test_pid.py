"""The PD/PI comparator kernel (piezodesign.controllers.pid) in closed loop with the simulated stage.

"PI" is the Proportional–Integral controller here (paper.md, reading note 1).
"""

import dataclasses

import control
import numpy as np
import pytest

from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.controllers.pid import PID, PIDGains, discrete_coefficients
from piezodesign.stage.plant import EFFECTS, axis_model, p615_like
from piezodesign.stage.simulate import Reference, simulate, step_reference
from piezodesign.controllers import tuning

# A small classical hysteresis model, so these tests do not depend on the default stage's data.
HYST = PrandtlIshlinskii([0.0, 5.0, 10.0, 20.0], [2.0, 0.3, 0.2, 0.1], offset=1.0)


def _keep(*effects):
    return p615_like(hysteresis=HYST).without(*(e for e in EFFECTS if e not in effects))


@pytest.fixture(scope="module")
def stage_ideal():
    """Every effect off but the computation delay (the loop the tuning models)."""
    return _keep("delay")


@pytest.fixture(scope="module")
def comparators(stage_ideal):
    return tuning.design_comparators(stage_ideal)


def _models(stage):
    return tuple(a.hysteresis for a in stage.axes)


def _lti_response(stage, gains, ref_um, delay):
    """``x/x_d`` of the discrete loop (python-control) driven by the sampled reference."""
    res = tuning.analyze_loop(gains, axis_model(stage, 0), dt_s=stage.control_period_s,
                              delay_samples=delay)
    t = np.arange(ref_um.size) * stage.control_period_s
    return control.forced_response(res.tracking_tf(), T=t, U=ref_um).outputs


# ---------------------------------------------------------------- parameters
@pytest.mark.parametrize("field, value", [("kp", -1.0), ("ki", -0.1), ("kd", -1e-5), ("tf_s", -1e-4),
                                          ("kp", np.nan), ("ki", np.inf), ("kd", "x")])
def test_gains_reject_bad_values_naming_the_field(field, value):
    kw = dict(kp=0.1, ki=1.0, kd=1e-5, tf_s=1e-4)
    kw[field] = value
    with pytest.raises(ConfigError, match=rf"\.{field} "):
        PIDGains(**kw)


def test_gains_need_a_filter_with_derivative_action():
    with pytest.raises(ConfigError, match="tf_s must be positive when kd > 0"):
        PIDGains(kp=0.1, kd=1e-4)
    assert PIDGains(kp=0.1).kind == "P"
    assert PIDGains(ki=5.0).kind == "I"
    assert PIDGains(kp=0.1, kd=1e-4, tf_s=1e-4).kind == "PD"
    assert PIDGains(kp=0.1, ki=5.0, kd=1e-4, tf_s=1e-4).kind == "PID"


def test_discrete_coefficients_are_backward_euler():
    kp, kiT, a, b = discrete_coefficients(PIDGains(kp=0.3, ki=50.0, kd=2e-4, tf_s=3e-4), 1e-4)
    assert (kp, kiT) == (0.3, pytest.approx(5e-3, rel=1e-12))
    assert a == pytest.approx(0.75, rel=1e-12)
    assert b == pytest.approx(0.5, rel=1e-12)


def test_controller_rejects_bad_configuration(stage_ideal):
    m = _models(stage_ideal)
    with pytest.raises(ConfigError, match="v_min_V"):
        PID(m, 1e-4, PIDGains(kp=0.1), 10.0, 10.0)
    with pytest.raises(ConfigError, match="gains"):
        PID(m, 1e-4, (PIDGains(kp=0.1),), -20.0, 120.0)
    with pytest.raises(ConfigError, match="v_max_V must be finite"):
        PID(m, 1e-4, PIDGains(kp=0.1), -20.0, np.inf)


# ---------------------------------------------------------------- linear closed loop
@pytest.mark.parametrize("delay", [0, 1])
def test_pure_p_step_matches_python_control(delay):
    """Pure P + feedforward on the ideal stage follows ``P(1 + C)/(1 + PC)`` sample by sample."""
    stage = _keep("delay") if delay else _keep()
    gains = PIDGains(kp=0.05, name="P")
    assert tuning.analyze_loop(gains, axis_model(stage, 0), dt_s=1e-4, delay_samples=delay).stable
    ctrl = PID.for_stage(stage, _models(stage), gains)
    r = simulate(stage, ctrl, step_reference((10.0, 5.0), t_step_s=0.002), 0.08)
    for i in range(2):
        y = _lti_response(stage, gains, r.ref_um[:, i, 0], delay)
        # the same linear recursion: agreement to rounding (1e-9 of the 10 um step; about
        # 1e-13 is reached); a one-sample slip would be of order 1 um
        np.testing.assert_allclose(r.x_um[:, i], y, rtol=0, atol=1e-8)
        # and it converges to the reference (feedforward: unit DC gain), ringing decayed
        assert r.x_um[-1, i] == pytest.approx(r.ref_um[-1, i, 0], abs=2e-3)


def test_pid_discretisation_matches_python_control(stage_ideal):
    """I and filtered D of the kernel are exactly the C(z) the tuning analyses."""
    gains = PIDGains(kp=0.05, ki=60.0, kd=2e-5, tf_s=2e-4, name="PID")
    assert tuning.analyze_loop(gains, axis_model(stage_ideal, 0), dt_s=1e-4, delay_samples=1).stable
    ctrl = PID.for_stage(stage_ideal, _models(stage_ideal), gains)
    r = simulate(stage_ideal, ctrl, step_reference((10.0, 5.0), t_step_s=0.002), 0.05)
    y = _lti_response(stage_ideal, gains, r.ref_um[:, 0, 0], 1)
    np.testing.assert_allclose(r.x_um[:, 0], y, rtol=0, atol=1e-8)  # about 1e-10 is reached
    # a controller off by one sample in the integral (forward Euler) would not match
    fwd = PIDGains(kp=gains.kp + gains.ki * 1e-4, ki=gains.ki, kd=gains.kd, tf_s=gains.tf_s)
    y_off = _lti_response(stage_ideal, fwd, r.ref_um[:, 0, 0], 1)
    assert np.max(np.abs(r.x_um[:, 0] - y_off)) > 1e-3


def test_tracking_tf_is_the_loop_the_kernel_runs_with_a_filter_and_a_damping_loop(stage_ideal):
    """``tracking_tf`` of a PI with a low-pass on its error and a damping loop on the position is
    the kernel's response: the reference reaches the command directly and through ``C F``, the
    damping loop acts on the position only (the filter on the feedforward path too, as
    ``tracking_tf`` once had it, is off by far more than the tolerance)."""
    from piezodesign.controllers.resonance import DampingLoop, ResonanceFilter
    dt = stage_ideal.control_period_s
    F = ResonanceFilter("lowpass", 150.0)
    K = DampingLoop("velocity", 2e-5, 4000.0)
    res = tuning.tune_pi(axis_model(stage_ideal, 0), dt_s=dt, delay_samples=1, resonance_filter=F, damping=K)
    assert res.gains.resonance_filter == F and res.gains.damping == K and res.stable
    gains = (res.gains, dataclasses.replace(res.gains, name="PI_y"))
    ctrl = PID.for_stage(stage_ideal, _models(stage_ideal), gains)
    r = simulate(stage_ideal, ctrl, step_reference((10.0, 5.0), t_step_s=0.002), 0.06)
    t = np.arange(r.ref_um.shape[0]) * dt
    y = control.forced_response(res.tracking_tf(), T=t, U=r.ref_um[:, 0, 0]).outputs
    np.testing.assert_allclose(r.x_um[:, 0], y, rtol=0, atol=1e-8)
    # the filter on the feedforward path as well, P F (1 + C) / (1 + (C F + K) P), over the same denominator
    a, b, kn, kd, pn, pd, den = res._char()
    fn, _ = F.discrete(dt)
    cn, cd = (np.ravel(x) for x in (res.controller.num[0][0], res.controller.den[0][0]))
    wrong = control.tf(np.convolve(np.convolve(np.convolve(pn, fn), tuning._padd(cd, cn)), kd), den, dt)
    y_wrong = control.forced_response(wrong, T=t, U=r.ref_um[:, 0, 0]).outputs
    assert np.max(np.abs(r.x_um[:, 0] - y_wrong)) > 0.1
    # and without the damping loop in the prediction the kernel's response is not matched either
    no_k = dataclasses.replace(res, gains=dataclasses.replace(res.gains, damping=None))
    y_no_k = control.forced_response(no_k.tracking_tf(), T=t, U=r.ref_um[:, 0, 0]).outputs
    assert np.max(np.abs(r.x_um[:, 0] - y_no_k)) > 1e-4


# ---------------------------------------------------------------- disturbance rejection
def test_integral_removes_a_constant_disturbance_pd_leaves_a_residual(stage_ideal, comparators):
    """A model offset error delta acts as a constant input disturbance ``-delta``.

    PI: the error goes to zero.  PD: it settles at ``delta / (1 + kp)``.
    """
    delta = 2.0
    wrong = tuple(dataclasses.replace(m, offset=m.offset + delta) for m in _models(stage_ideal))
    pd, pi = (tuple(r.gains for r in rs) for rs in comparators)
    ref = step_reference((20.0, 30.0), t_step_s=0.0)
    tail = slice(-1000, None)  # last 0.1 s
    r_pi = simulate(stage_ideal, PID.for_stage(stage_ideal, wrong, pi), ref, 0.4)
    r_pd = simulate(stage_ideal, PID.for_stage(stage_ideal, wrong, pd), ref, 0.4)
    for i in range(2):
        assert np.max(np.abs(r_pi.error_um[tail, i])) < 1e-3 * delta
        assert np.mean(r_pd.error_um[tail, i]) == pytest.approx(-delta / (1 + pd[i].kp), rel=1e-3)
        assert np.abs(np.mean(r_pd.error_um[tail, i])) > 0.5 * delta
    # the integrator holds the disturbance: the plant sees u - delta, so I -> +delta
    assert np.all(np.abs(r_pi.signal("int_x_um")[tail] - delta) < 1e-3 * delta)


# ---------------------------------------------------------------- anti-windup
def _beyond_range_reference(x_mid, x_far, t_on, t_off):
    def pos(t):
        x = np.where((t >= t_on) & (t < t_off), x_far, x_mid)
        return np.stack([x, np.full_like(t, x_mid)], axis=1)
    zero = lambda t: np.zeros((t.size, 2))  # noqa: E731
    return Reference("beyond_range", pos, zero, zero, None, "mid-range, beyond the range, back")


def test_anti_windup_recovers_faster(comparators):
    """150 ms with the reference 40 um beyond the range, then 40 um inside it.

    With the integrator clamped the PI is back within 1 um as soon as the resonance has
    rung out; without, it first has to unwind ``ki * 40 um * 0.15 s`` of integral.
    """
    stage = _keep("delay", "amplifier")
    m = _models(stage)
    x_top = m[0].evaluate(np.array([stage.v_max_V]))[0]   # linear model: H(v_max)
    t_on, t_off = 0.02, 0.17
    ref = _beyond_range_reference(x_top - 40.0, x_top + 40.0, t_on, t_off)
    pi = tuple(r.gains for r in comparators[1])
    recovery = {}
    for aw in (True, False):
        r = simulate(stage, PID.for_stage(stage, m, pi, anti_windup=aw), ref, 0.5)
        assert np.max(r.v_cmd_V[:, 0]) <= stage.v_max_V  # the command is clipped too
        assert np.max(np.abs(np.diff(r.v_cmd_V[:, 0]))) <= stage.slew_V_per_s * 1e-4 * (1 + 1e-9)
        after = r.t_s >= t_off
        bad = np.flatnonzero(np.abs(r.error_um[after, 0]) > 1.0)
        recovery[aw] = (bad[-1] + 1) * stage.control_period_s if bad.size else 0.0
        assert bad.size < after.sum() - 100  # recovered before the end
    assert recovery[True] < 0.06   # about 37 ms: the 450 Hz, zeta 0.05 ringing of the 40 um return
    assert recovery[False] > 3 * recovery[True]


# ---------------------------------------------------------------- derivative filter
def test_derivative_filter_reduces_voltage_activity_under_noise():
    stage = dataclasses.replace(_keep("delay", "noise"), noise_rms_um=0.02)
    G = axis_model(stage, 0)
    filt = tuning.tune_pd(G, 600.0, 30.0, tf_s=1e-4, dt_s=1e-4, delay_samples=1).gains
    raw = dataclasses.replace(filt, tf_s=1e-7)
    for g in (filt, raw):
        assert tuning.analyze_loop(g, G, dt_s=1e-4, delay_samples=1).stable
    tv = {}
    for key, g in (("filtered", filt), ("raw", raw)):
        r = simulate(stage, PID.for_stage(stage, _models(stage), g), step_reference((30.0, 30.0)), 0.2)
        tv[key] = np.abs(np.diff(r.v_cmd_V[:, 0])).sum()
    assert tv["filtered"] < 0.7 * tv["raw"]


# ---------------------------------------------------------------- coupling feedforward
def test_coupling_compensation_cancels_the_coupling_of_the_other_axis():
    """Feedforward only (no feedback gains) on a stage whose one effect is the axes coupling:
    compensated with the coupling's coefficients, each axis settles at its reference; without,
    it settles off by the coupling ``C_i(x_j)`` (and a wrong-signed compensation doubles it)."""
    stage = _keep("coupling")
    ref = step_reference((30.0, 60.0), t_step_s=0.0)
    zero = PIDGains(name="none")
    tail = slice(-500, None)

    def settled(coupling):
        c = PID.for_stage(stage, _models(stage), zero, coupling=coupling)
        return np.mean(simulate(stage, c, ref, 0.3).error_um[tail], axis=0)

    off = settled(None)
    on = settled(stage.coupling)
    flipped = settled(tuple(tuple(-a for a in row) for row in stage.coupling))
    expected = stage.rest_positions((30.0, 60.0)) - (30.0, 60.0)   # x = u + C(y), y = u + C(x)
    assert np.all(expected > 0.3)
    np.testing.assert_allclose(np.abs(off), expected, rtol=1e-3)
    assert np.all((np.abs(flipped) > 1.9 * expected) & (np.abs(flipped) < 2.1 * expected))
    assert np.all(np.abs(on) < 1e-6 * expected)


def test_coupling_compensation_rejects_bad_coefficients():
    m = (HYST, HYST)
    with pytest.raises(ConfigError, match="travel_um is required"):
        PID(m, 1e-4, PIDGains(kp=0.1), -20.0, 120.0, coupling=((0.01,), (0.01,)))
    with pytest.raises(ConfigError, match=r"coupling\[1\] has 3 coefficients"):
        PID(m, 1e-4, PIDGains(kp=0.1), -20.0, 120.0, coupling=((0.01,), (0.01, 0.0, 0.1)), travel_um=100.0)
    with pytest.raises(ConfigError, match=r"coupling\[0\]\[1\]"):
        PID(m, 1e-4, PIDGains(kp=0.1), -20.0, 120.0, coupling=((0.01, np.nan), ()), travel_um=100.0)
    with pytest.raises(ConfigError, match="one row per axis"):
        PID(m, 1e-4, PIDGains(kp=0.1), -20.0, 120.0, coupling=((0.01,),), travel_um=100.0)


def test_a_guarded_start_at_a_voltage_is_bumpless_with_the_coupling_compensated():
    """``GuardedController.setup(y0, v0)``: the integrator takes up the model's output at v0 less
    the reference, plus the coupling the feedforward subtracts, so the first command is v0."""
    from piezodesign.controllers.guard import GuardedController
    from piezodesign.kernels.guard import guarded_step
    stage = p615_like(hysteresis=HYST)
    y0, v0 = (30.0, 60.0), (12.0, 25.0)
    for coupling in (None, stage.coupling):
        c = PID.for_stage(stage, _models(stage), PIDGains(ki=200.0, name="PI"), coupling=coupling)
        g = GuardedController(c)
        p, s = g.setup(y0, v0_V=v0)
        v, log = np.empty(2), np.zeros(len(g.log_names))
        guarded_step(p, s, 0.0, np.array(y0), np.array([[y0[0], 0.0, 0.0], [y0[1], 0.0, 0.0]]), v, log)
        np.testing.assert_allclose(v, v0, rtol=0, atol=1e-9)


def test_the_coupling_compensation_holds_a_reading_beyond_the_travel_at_the_travel():
    """A reading of the other axis beyond the travel (a sensor fault, absurd noise) moves the
    compensation no further than the travel does: finite, not the quadratic's extrapolation."""
    from piezodesign.kernels.pid import pid_step
    c = PID((HYST, HYST), 1e-4, PIDGains(kp=0.25), -20.0, 120.0, coupling=((0.02, 0.01), (0.02, 0.01)),
            travel_um=200.0)
    for far in (200.0, 1e3, 1e306):
        p, s = c.setup((40.0, 60.0))
        v, log = np.empty(2), np.zeros(len(c.log_names))
        pid_step(p, s, 0.0, np.array([40.0, far]), np.array([[41.0, 0.0, 0.0], [58.0, 0.0, 0.0]]), v, log)
        assert log[c.log_names.index("u_x_um")] == pytest.approx(41.0 - 200.0 * 0.03 + 0.25, rel=1e-14)
        assert log[c.log_names.index("u_x_um")] == pytest.approx(41.0 - c.coupling_um(0, far) + 0.25, rel=1e-14)


def test_the_rate_limit_locus_starts_at_minus_one_and_the_margin_reads_it():
    rho, G = tuning.rate_limit_locus()
    assert G[0] == pytest.approx(-1.0, abs=1e-3)
    assert np.all(np.diff(np.abs(G)) >= -1e-9)           # |-1/N| grows as the limiter slews more
    i = int(np.argmin(np.abs(rho - 0.3)))
    point = G[i] / 2.0                                    # half way to the locus at rho = 0.3
    w = np.array([1.0])
    # reachable: rho_min = slew / (half range w) = 0.1 <= 0.3
    assert tuning.rate_limit_margin(np.array([point]), w, 0.1 * 70.0, 70.0) == pytest.approx(2.0, rel=0.02)
    # not reachable: the voltage range caps the amplitude at rho_min = 0.5
    assert tuning.rate_limit_margin(np.array([point]), w, 0.5 * 70.0, 70.0) == np.inf


def test_the_pd_keeps_its_margin_to_the_slew_limit_on_a_lightly_damped_slow_stage():
    """slow_light_50k's identified axis (97.5 Hz, zeta 0.008, 50 kHz, 3 samples): the PD of the
    linear margins alone (kp 3.7) meets the slew limit's locus and diverged in the simulation
    (1050 um on the multisine task); with the amplifier's slew limit it keeps 6 dB to it."""
    G = control.tf([(2 * np.pi * 97.53) ** 2], [1.0, 2 * 0.00806 * 2 * np.pi * 97.53, (2 * np.pi * 97.53) ** 2])
    kw = dict(dt_s=2e-5, delay_samples=3, max_sensitivity=2.0)
    rl = (1e4, 70.0)
    free = tuning.best_pd(G, **kw)
    held = tuning.best_pd(G, rate_limit=rl, **kw)
    P = tuning.loop_plant(G, dt_s=2e-5, delay_samples=3)

    def margin(g):
        w = np.minimum(np.logspace(0, np.log10(np.pi / 2e-5), 20000), np.pi / 2e-5)   # rounding: not above Nyquist
        Lw = control.frequency_response(tuning.pid_tf(g, 2e-5) * P, w).complex.ravel()
        return tuning.rate_limit_margin(Lw, w, *rl)
    assert margin(free.gains) < 1.0
    assert margin(held.gains) >= 10 ** (6 / 20) * 0.98
    assert held.gains.kp < 0.1 * free.gains.kp
    assert held.gain_margin_dB >= 6.0 and held.phase_margin_deg >= 30.0 and held.max_sensitivity <= 2.0


@pytest.mark.slow
def test_the_coupling_read_is_chosen_from_the_two_axis_loop():
    """Unfiltered for the PI on the default set (stable at every corner, no peak above 1.25x the
    filtered read's); filtered for the PD there (its cross loop nearly oscillates at the fastest
    corner) and for the PI on a fast, lightly damped stage (unstable at corners)."""
    from piezodesign.controllers.resonance import ResonanceFilter, choose_coupling_read, coupling_filter
    from piezodesign.controllers.robust import corner_axes
    from piezodesign.stage.uncertainty import UncertaintySet

    def choose(f_Hz, zeta, dt, d, gains, slope):
        cs = corner_axes(2 * np.pi * f_Hz, zeta, 1.0, d, UncertaintySet())
        return choose_coupling_read([(c, c) for c in cs], (gains, gains), (slope, slope), coupling_filter(cs), dt)
    pi_default = PIDGains(kp=0.0691, ki=270.6, name="PI", resonance_filter=ResonanceFilter("lowpass", 115.74))
    pd_default = PIDGains(kp=0.009445, kd=1.072e-6, tf_s=5e-5, name="PD")
    pi_fast = PIDGains(ki=1163.5, name="PI", resonance_filter=ResonanceFilter("lowpass", 514.4))
    read, m = choose(450.0, 0.05, 1e-4, 1, pi_default, 0.012)
    assert read is None and m["unfiltered"] <= 1.25 and m["nominal_ratio"] < 0.6, m
    read, m = choose(450.0, 0.05, 1e-4, 1, pd_default, 0.012)
    assert read is not None and m["unfiltered"] > 1.25, m
    read, m = choose(2000.0, 0.005, 2e-5, 0, pi_fast, 0.05)
    assert read is not None and m["unfiltered"] == np.inf, m

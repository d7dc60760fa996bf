"""The simulator: cross-check against python-control, health checks, references, Fig. 3."""

import dataclasses

import control
import matplotlib
import numpy as np
import pytest
from numba import njit

from piezodesign import plotting
from piezodesign.controllers.base import Controller, InverseFeedforward, OpenLoop
from piezodesign.errors import SimulationError
from piezodesign.kernels.controller import hysteresis_views
from piezodesign.kernels.hysteresis import hyst_inverse_step
from piezodesign.stage.plant import EFFECTS, linear_part, linearize, p615_like
from piezodesign.stage.simulate import (Reference, SimulationResult, circle, multisine, simulate,
                                  sine_with_y_drive, step_reference, tracking_metrics,
                                  triangle_voltage)


@pytest.fixture(scope="module")
def stage():
    return p615_like()


def _zeros(t):
    return np.zeros((t.size, 2))


def drive(vx, vy):
    return Reference("voltage", _zeros, _zeros, _zeros, lambda t: np.stack([vx(t), vy(t)], axis=1))


def open_loop(stage):
    return OpenLoop((1.0, 1.0), (0.0, 0.0), stage.control_period_s)


# ---------------------------------------------------------------- a test controller
# not cached: a cached kernel keeps the hyst_inverse_step it was compiled with when
# hysteresis.py changes (numba does not track that dependency)
@njit(cache=False)
def _integral_step(p, s, t, y_meas, ref, v_out, log):
    """``v_i = H_i^{-1}(x_d + z_i) + bias``, ``z_i += ki dt (x_d - y_i)``.

    The voltage bias lets a test inject huge or NaN voltages; ``ki < 0`` is positive
    feedback.  Parameters: ``[dt, ki, bias]``; state ``[z_x, z_y]``.
    """
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    dt = p[po]
    ki = p[po + 1]
    bias = p[po + 2]
    for i in range(2):
        s[so + i] += ki * dt * (ref[i, 0] - y_meas[i])
    v_out[0] = hyst_inverse_step(hp0, hs0, ref[0, 0] + s[so], dt) + bias
    v_out[1] = hyst_inverse_step(hp1, hs1, ref[1, 0] + s[so + 1], dt) + bias
    log[0] = s[so]
    log[1] = s[so + 1]


class IntegralFeedforward(Controller):
    """Inverse feedforward plus an integral correction (a simple closed loop)."""

    kernel = _integral_step
    log_names = ("z_x_um", "z_y_um")
    name = "integral + inverse feedforward"

    def __init__(self, models, dt_s, ki_per_s, bias_V=0.0):
        super().__init__(models, dt_s)
        self.ki = float(ki_per_s)
        self.bias = float(bias_V)

    def _own(self):
        return np.array([self.ki, self.bias]), np.zeros(2)


def integral(stage, ki=100.0, bias=0.0):
    # ki = 100 /s: crossover 16 Hz; gain margin 9 dB at the 450 Hz resonance (peak 10x)
    return IntegralFeedforward([a.hysteresis for a in stage.axes], stage.control_period_s, ki, bias)


# ---------------------------------------------------------------- cross-check
def _linear_stage(stage):
    """Every effect off except the linear part of the coupling (hysteresis -> a straight line)."""
    lin = stage.without(*EFFECTS)
    a1 = (stage.coupling[0][0], stage.coupling[1][0])
    return dataclasses.replace(lin, coupling=((a1[0],), (a1[1],)))


def _cross_check(stage, start):
    st = _linear_stage(stage)
    dt = st.control_period_s
    ref = drive(lambda t: 30 + 5 * np.sin(2 * np.pi * 200 * t) + 3 * np.sin(2 * np.pi * 700 * t),
                lambda t: 20 + 10 * np.sin(2 * np.pi * 300 * t))
    res = simulate(st, open_loop(st), ref, 0.02, start=start)          # 200 periods
    # the input of the linear dynamics: the (straight-line) hysteresis of the applied voltage
    u = np.stack([ax.hysteresis.evaluate(res.v_applied_V[:, i], dt) for i, ax in enumerate(st.axes)])
    sys_d = control.sample_system(linearize(st, (0.0, 0.0)), dt)
    x0 = [res.x_um[0, 0], 0.0, res.x_um[0, 1], 0.0]
    return st, res, sys_d, u, x0


@pytest.mark.parametrize("start", ["rest", "reference"])
def test_simulator_matches_python_control_on_the_linear_stage(stage, start):
    st, res, sys_d, u, x0 = _cross_check(stage, start)
    expected = control.forced_response(sys_d, T=res.t_s, U=u, X0=x0).outputs.T
    scale = np.max(np.abs(expected))
    np.testing.assert_allclose(res.x_um, expected, rtol=0, atol=1e-9 * scale)
    # the same comparison catches a one-sample shift either way
    assert np.max(np.abs(res.x_um[1:] - expected[:-1])) > 1e-3 * scale
    assert np.max(np.abs(res.x_um[:-1] - expected[1:])) > 1e-3 * scale
    late = control.forced_response(sys_d, T=res.t_s, U=np.concatenate([u[:, :1], u[:, :-1]], axis=1),
                                   X0=x0).outputs.T
    assert np.max(np.abs(res.x_um - late)) > 1e-3 * scale


def test_linear_stage_is_linear_and_coupled(stage):
    st = _linear_stage(stage)
    assert st.noise_rms_um == 0 and st.delay_samples == 0 and st.creep_pct_per_decade == 0
    assert st.coupling == ((0.012,), (0.012,))
    assert all(ax.hysteresis.n_operators == 1 for ax in st.axes)


# ---------------------------------------------------------------- health checks
def test_huge_voltages_without_amplifier_raise_with_the_samples_so_far(stage):
    st = stage.without("amplifier")
    ctrl = integral(st, bias=1e300)
    with pytest.raises(SimulationError, match="non-finite") as info:
        simulate(st, ctrl, circle(), 0.1)
    part = info.value.partial
    assert isinstance(part, SimulationResult)
    n = part.t_s.size
    assert 0 < n < 1000
    for arr in (part.x_um, part.y_meas_um, part.v_cmd_V, part.v_applied_V, part.log, part.ref_um):
        assert arr.shape[0] == n
    assert np.all(np.isfinite(part.x_um))
    assert np.max(np.abs(part.x_um[-1])) > 1e6       # it was running away
    assert f"period {n}" in str(info.value)


def test_an_unstable_stage_raises_with_the_samples_so_far(stage):
    # a coupling of 2 both ways: x = u + 2 y, y = u + 2 x has a divergent static mode
    st = dataclasses.replace(stage.without("hysteresis", "creep", "noise"), coupling=((2.0,), (2.0,)))
    ref = drive(lambda t: np.full_like(t, 10.0), lambda t: np.full_like(t, 10.0))
    with pytest.raises(SimulationError) as info:
        simulate(st, open_loop(st), ref, 2.0)
    part = info.value.partial
    assert 10 < part.t_s.size < 20000
    assert np.all(np.isfinite(part.x_um)) and np.max(np.abs(part.x_um)) > 1e100


def test_a_positive_feedback_controller_is_stopped_by_the_amplifier(stage):
    res = simulate(stage, integral(stage, ki=-1e4), circle(), 0.05)
    assert res.v_applied_V.max() == stage.v_max_V or res.v_applied_V.min() == stage.v_min_V
    assert np.all(np.isfinite(res.x_um))


def test_a_nan_command_is_reported(stage):
    with pytest.raises(SimulationError, match="non-finite") as info:
        simulate(stage, integral(stage, bias=float("nan")), circle(), 0.01)
    assert info.value.partial.t_s.size == 0                 # caught in the first period


# ---------------------------------------------------------------- references
def _fd(f, t, h=1e-5):
    return (f(t + h) - f(t - h)) / (2 * h)


@pytest.mark.parametrize("make", [sine_with_y_drive, multisine, circle], ids=["sine", "multisine", "circle"])
def test_reference_derivatives_match_finite_differences(make):
    r = make()
    t = np.linspace(0.0, 7.0, 71)
    scale = np.max(np.abs(r.velocity(t))) + 1.0
    np.testing.assert_allclose(r.velocity(t), _fd(r.position, t), rtol=0, atol=1e-7 * scale)
    scale = np.max(np.abs(r.acceleration(t))) + 1.0
    np.testing.assert_allclose(r.acceleration(t), _fd(r.velocity, t), rtol=0, atol=1e-7 * scale)
    ref, volt = r.sample(t)
    assert ref.shape == (71, 2, 3) and volt.shape == (71, 2)


def test_reference_values_are_the_papers():
    t = np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2])
    s = sine_with_y_drive()                                  # Section 4.1
    np.testing.assert_allclose(s.position(t)[:, 0], [40, 70, 40, 10], atol=1e-12)
    v = s.voltage(t)
    assert np.all(np.isnan(v[:, 0]))                        # X is controlled
    np.testing.assert_allclose(v[:, 1], 50 + 30 * np.sin(10 * t), atol=1e-12)   # V_y = 50 + 30 sin 10t
    m = multisine()                                          # x_d = 70 + 10.5 [sin 5t + sin 7t + sin 10t]
    tt = np.array([0.0, 0.3, 1.1])
    np.testing.assert_allclose(m.position(tt)[:, 0],
                               70 + 10.5 * (np.sin(5 * tt) + np.sin(7 * tt) + np.sin(10 * tt)), atol=1e-12)
    c = circle()                                             # Section 4.3
    np.testing.assert_allclose(c.position(t), [[40, 70], [70, 40], [40, 10], [10, 40]], atol=1e-12)
    assert c.voltage is None
    tri = triangle_voltage()                                 # Fig. 9: 0-100 V at 0.125 Hz
    np.testing.assert_allclose(tri.voltage(np.array([0.0, 2.0, 4.0, 6.0, 8.0]))[:, 0],
                               [0, 50, 100, 50, 0], atol=1e-9)
    np.testing.assert_array_equal(tri.voltage(np.array([1.0]))[:, 1], [0.0])
    st = step_reference((40.0, 10.0), 0.5)
    np.testing.assert_array_equal(st.position(np.array([0.4, 0.5, 0.6])), [[0, 0], [40, 10], [40, 10]])


def test_tracking_metrics_of_a_controlled_axis(stage):
    res = simulate(stage, InverseFeedforward([a.hysteresis for a in stage.axes], stage.control_period_s),
                   sine_with_y_drive(), 0.2)
    m = tracking_metrics(res, settle_s=0.05)
    assert set(m) == {"x"}                                   # Y is driven by voltage
    sel = res.t_s >= 0.05
    assert m["x"]["rms_um"] == pytest.approx(np.sqrt(np.mean(res.error_um[sel, 0] ** 2)))


# ---------------------------------------------------------------- the exact inverse
def _ideal(stage):
    """No creep, perturbation, noise, delay, coupling, amplifier: only the true hysteresis."""
    return stage.without("creep", "perturbation", "noise", "delay", "coupling", "amplifier")


def test_exact_inverse_tracks_from_rest(stage):
    st = _ideal(stage)
    ff = InverseFeedforward([a.hysteresis for a in st.axes], st.control_period_s)
    res = simulate(st, ff, sine_with_y_drive(), 1.0, start="rest")
    late = res.t_s > 0.1
    assert np.max(np.abs(res.error_um[late, 0])) < 0.01      # only the second-order lag is left


def test_from_rest_the_amplifier_holds_0_V_through_the_delay_then_slews(stage):
    """A stage settled at 0 V: the first command reaches the amplifier ``delay`` periods later and it slews
    there from 0 V; a start on the reference holds the first command (the loop as if it had been running)."""
    st = dataclasses.replace(stage, delay_samples=2)
    ff = InverseFeedforward([a.hysteresis for a in st.axes], st.control_period_s)
    dv = st.slew_V_per_s * st.control_period_s
    res = simulate(st, ff, sine_with_y_drive(), 0.005, start="rest")
    va, vc = res.v_applied_V[:, 0], res.v_cmd_V[:, 0]
    assert vc[0] > 10 * dv                                   # the first command is far from 0 V
    np.testing.assert_array_equal(va[:2], 0.0)               # two periods of delay: still at rest
    np.testing.assert_allclose(va[2:6], dv * np.arange(1, 5))    # then at the slew limit
    assert np.all(np.abs(np.diff(va)) <= dv * (1 + 1e-12))
    held = simulate(st, ff, sine_with_y_drive(), 0.005)
    assert held.v_applied_V[0, 0] == pytest.approx(held.v_cmd_V[0, 0])


def test_reference_start_is_at_the_reference(stage):
    st = _ideal(stage)
    ff = InverseFeedforward([a.hysteresis for a in st.axes], st.control_period_s)
    res = simulate(st, ff, sine_with_y_drive(), 0.001)
    # reached on a ramp through the inverse, then held: a rate-dependent model's output
    # moves a little while its filtered rate decays (32 nm on the default model)
    assert res.x_um[0, 0] == pytest.approx(40.0, abs=0.1)


def test_exact_inverse_tracks_from_the_reference_start(stage):
    st = _ideal(stage)
    ff = InverseFeedforward([a.hysteresis for a in st.axes], st.control_period_s)
    res = simulate(st, ff, sine_with_y_drive(), 1.0)
    late = res.t_s > 0.1
    assert np.max(np.abs(res.error_um[late, 0])) < 0.05


def test_a_held_stage_starts_at_rest_with_coupling(stage):
    st = stage.without("perturbation")
    ref = drive(lambda t: np.full_like(t, 50.0), lambda t: np.full_like(t, 50.0))
    res = simulate(st, open_loop(st), ref, 0.1)
    assert np.max(np.abs(res.x_um - res.x_um[0])) < 1e-3


# ---------------------------------------------------------------- Fig. 3
def test_fig3_coupling_raises_the_x_tracking_error(stage, tmp_path):
    """X tracks 40 + 30 sin t with a simple closed loop: a straight-line inverse (the linear
    part of the true hysteresis, so no inverse state that could disagree with the stage's)
    plus an integral correction, ki = 100 /s.  Y is held at 50 V or driven by
    50 + 30 sin 10t.  With the coupling off, Y's motion leaves X's error unchanged."""
    import matplotlib.pyplot as plt
    figures_before = plt.get_fignums()
    st = stage
    ctrl = IntegralFeedforward([linear_part(a.hysteresis) for a in st.axes], st.control_period_s, 100.0)
    held_ref = sine_with_y_drive(y_drive=(50.0, 0.0, 10.0))        # V_y = 50 V
    moved_ref = sine_with_y_drive()                                 # V_y = 50 + 30 sin 10t
    rms = {}
    for name, s in (("on", st), ("off", st.without("coupling"))):
        held = simulate(s, ctrl, held_ref, 3.0)
        moved = simulate(s, ctrl, moved_ref, 3.0)
        rms[name] = (held.metrics(settle_s=0.5)["x"]["rms_um"], moved.metrics(settle_s=0.5)["x"]["rms_um"])
        if name == "on":
            runs = (held, moved)
            assert np.all(held.v_applied_V[:, 1] == 50.0)       # settled at 50 V from the start
            assert np.ptp(moved.x_um[moved.t_s > 0.5, 1]) > 100.0   # Y really moves
    assert rms["on"][1] > 2 * rms["on"][0]                  # Y moving raises the X error ...
    assert rms["off"][1] == pytest.approx(rms["off"][0], rel=0.02)  # ... through the coupling
    assert rms["on"][0] < 0.2                                 # and the loop tracks
    held, moved = runs
    fig = plotting.fig_coupling_effect(held, moved, settle_s=0.5)
    ax = fig.axes[0]
    assert "s" in ax.get_xlabel() and "\u00b5m" in ax.get_ylabel()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == 2 and "Y held" in labels[0] and "Y actuated" in labels[1]
    assert f"{rms['on'][1]:.3g}" in labels[1]                # the legend's RMS is the metric's
    path = plotting.save_figure(fig, tmp_path / "fig3.png")
    assert path.exists() and path.stat().st_size > 10_000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the other figures of a result, smoke-tested on the same runs
    for f in (plotting.fig_tracking(moved), plotting.fig_voltage(moved), plotting.fig_planar(moved),
              plotting.fig_bode(linearize(stage)), plotting.fig_bode(control.tf([100.0], [1.0, 0.0]))):
        assert f.axes and all(a.get_xlabel() or a.get_ylabel() for a in f.axes)
        plotting.save_figure(f, tmp_path / "other.png")
    assert plt.get_fignums() == figures_before              # no pyplot state
    assert matplotlib.get_backend()                          # untouched and importable


def test_planar_figure_of_two_controlled_axes(stage, tmp_path):
    res = simulate(stage, integral(stage), circle(), 0.5)
    fig = plotting.fig_planar(res)
    ax = fig.axes[0]
    assert "X" in ax.get_xlabel() and "Y" in ax.get_ylabel()
    np.testing.assert_allclose(ax.lines[0].get_xydata()[0], [40.0, 70.0])

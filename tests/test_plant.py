"""The 2-axis stage: each effect, the linearised models, parameter validation.

Effects are tested open loop (voltages forced through ``Reference.voltage``), because
in closed loop the true trajectory depends on everything the controller sees.
"""

import dataclasses
import re

import control
import numpy as np
import pytest
import scipy.linalg

from piezodesign.controllers.base import OpenLoop
from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.stage.plant import (EFFECTS, Axis, Stage, axis_model, coupling_gain, discretize,
                               linear_part, linearize, p615_like)
from piezodesign.stage.simulate import Reference, simulate


@pytest.fixture(scope="module")
def stage():
    return p615_like()


def _zeros(t):
    return np.zeros((t.size, 2))


def drive(vx, vy=None):
    """A reference that forces both axes' voltages: ``vx(t)``, ``vy(t)`` in V."""
    vy = vy or (lambda t: np.zeros_like(t))
    return Reference("voltage", _zeros, _zeros, _zeros, lambda t: np.stack([vx(t), vy(t)], axis=1))


def step_V(v1, t1, v0=0.0):
    return lambda t: np.where(t >= t1, v1, v0)


def run(stage, ref, duration_s, seed=0, start="rest"):
    """Open loop: the controller's output is overridden by ``ref.voltage``; by default the
    stage starts settled at 0 V."""
    ctrl = OpenLoop((1.0, 1.0), (0.0, 0.0), stage.control_period_s)
    return simulate(stage, ctrl, ref, duration_s, seed=seed, start=start)


# ---------------------------------------------------------------- Stage.without
CHANGED = {
    "hysteresis": {"axes"},
    "creep": {"creep_pct_per_decade"},
    "coupling": {"coupling"},
    "perturbation": {"perturbation_um"},
    "noise": {"noise_rms_um"},
    "delay": {"delay_samples"},
    "amplifier": {"v_min_V", "v_max_V", "slew_V_per_s"},
}


def test_every_effect_is_covered():
    assert set(CHANGED) == set(EFFECTS)


@pytest.mark.parametrize("effect", EFFECTS)
def test_without_changes_only_its_own_fields(stage, effect):
    off = stage.without(effect)
    changed = {f.name for f in dataclasses.fields(Stage)
               if f.compare and getattr(off, f.name) != getattr(stage, f.name)}
    assert changed == CHANGED[effect]
    if effect == "hysteresis":
        for a, b in zip(stage.axes, off.axes):
            assert (a.mass_kg, a.damping_N_s_per_m, a.stiffness_N_per_m, a.name) == \
                   (b.mass_kg, b.damping_N_s_per_m, b.stiffness_N_per_m, b.name)
            assert b.hysteresis == linear_part(a.hysteresis)
            assert b.hysteresis.n_operators == 1 and b.hysteresis.kind == "classical"
    twice = off.without(effect)
    if effect == "hysteresis":  # re-fits the straight line: equal up to rounding
        for a, b in zip(twice.axes, off.axes):
            assert a.hysteresis.weights[0] == pytest.approx(b.hysteresis.weights[0], rel=1e-12)
            assert a.hysteresis.offset == pytest.approx(b.hysteresis.offset, rel=1e-12)
    else:
        assert twice == off


def test_without_rejects_an_unknown_effect(stage):
    with pytest.raises(ConfigError, match="unknown effect 'noize'"):
        stage.without("noise", "noize")


# ---------------------------------------------------------------- noise
def test_noise_only_touches_the_measurement(stage):
    ref = drive(step_V(20.0, 2e-3), step_V(10.0, 5e-3))
    on = run(stage, ref, 0.5, seed=3)
    off = run(stage.without("noise"), ref, 0.5, seed=3)
    np.testing.assert_array_equal(off.y_meas_um, off.x_um)
    np.testing.assert_array_equal(on.x_um, off.x_um)          # open loop: noise does not act
    np.testing.assert_array_equal(on.v_applied_V, off.v_applied_V)
    n = on.y_meas_um - on.x_um
    np.testing.assert_allclose(n.std(axis=0), stage.noise_rms_um, rtol=0.05)   # 5000 samples
    assert np.all(np.abs(n.mean(axis=0)) < 4 * stage.noise_rms_um / np.sqrt(n.shape[0]))
    assert abs(np.corrcoef(n[:, 0], n[:, 1])[0, 1]) < 0.1
    again = run(stage, ref, 0.5, seed=3)
    np.testing.assert_array_equal(again.y_meas_um, on.y_meas_um)
    other = run(stage, ref, 0.5, seed=4)
    assert not np.allclose(other.y_meas_um, on.y_meas_um)


# ---------------------------------------------------------------- hysteresis
def test_hysteresis_off_leaves_a_straight_line(stage):
    base = stage.without("creep", "perturbation", "coupling", "noise")

    def tri(t):  # 0 -> 100 -> 0 V in 4 s, smooth (quasi-static for a 450 Hz stage)
        return 50.0 - 50.0 * np.cos(2 * np.pi * t / 4.0)

    spread = {}
    for name, st in (("on", base), ("off", base.without("hysteresis"))):
        r = run(st, drive(tri), 4.0)
        v, x = r.v_applied_V[:, 0], r.x_um[:, 0]
        coef = np.polyfit(v, x, 1)
        spread[name] = np.max(np.abs(x - np.polyval(coef, v)))
        ax = st.axes[0]
        lag = 2 * ax.damping_ratio / ax.omega_rad_s * np.max(np.abs(np.gradient(x, r.t_s)))
        if name == "off":
            lin = st.axes[0].hysteresis
            assert coef[0] == pytest.approx(lin.weights[0], rel=1e-4)
    # off: only the dynamic lag of the second-order axis, 2 zeta / w * dx/dt (7 nm here),
    # either way around the line
    assert spread["off"] < 2.5 * lag < 0.05
    assert spread["on"] > 2.0


# ---------------------------------------------------------------- creep
def test_creep_drifts_per_decade_and_not_without(stage):
    # hysteresis off: the default model is rate dependent, and the overshoot of its output
    # during a fast step charges the creep lags, which would blur the per-decade figure
    st = stage.without("perturbation", "hysteresis")
    ref = drive(step_V(30.0, 0.0))
    dt = st.control_period_s
    i01, i1, i10 = int(0.1 / dt), int(1.0 / dt), int(10.0 / dt) - 1
    x_c = run(st, ref, 10.0).x_um[:, 0]
    x_n = run(st.without("creep"), ref, 10.0).x_um[:, 0]
    step = x_n[-1] - x_n[0]   # the step without creep (settled)
    assert step == pytest.approx(30.0 * st.axes[0].hysteresis.weights[0], rel=1e-3)
    pct = st.creep_pct_per_decade
    # A bank of lags, one per decade, each of weight pct: over a decade well inside the
    # bank the lags move by sum(exp(-t1/tau) - exp(-t2/tau)) = 0.999 of one weight.
    drift1 = (x_c[i1] - x_c[i01]) / step * 100
    drift2 = (x_c[i10] - x_c[i1]) / step * 100
    assert drift1 == pytest.approx(pct, rel=0.03)
    assert drift2 == pytest.approx(pct, rel=0.03)
    # no creep: settled and constant (ringing is gone by 0.3 s: exp(-zeta w 0.3) ~ 1e-18)
    assert np.max(np.abs(x_n[int(0.3 / dt):] - x_n[-1])) < 1e-9
    # creep starts below the final value: (1 - 5 pct/100) of the step just after it
    assert x_c[i01] < x_n[i01] - 0.05 * step * pct / 100


# ---------------------------------------------------------------- coupling
def test_coupling_moves_x_only_when_on_and_nonlinearly(stage):
    # hysteresis off: a straight-line axis keeps Y's speed (and so the dynamic part of
    # the coupling, which the quasi-static prediction leaves out) independent of the model
    base = stage.without("perturbation", "creep", "noise", "hysteresis")
    vx = step_V(30.0, 0.0)

    def y_ramp(t):  # 0 V until 50 ms, a smooth rise to 100 V at 350 ms, then held
        return 50.0 - 50.0 * np.cos(np.pi * np.clip((t - 0.05) / 0.3, 0.0, 1.0))

    still = drive(vx)
    moving = drive(vx, y_ramp)
    off = base.without("coupling")
    np.testing.assert_array_equal(run(off, moving, 0.4).x_um[:, 0], run(off, still, 0.4).x_um[:, 0])

    on = run(base, moving, 0.4)
    ref_off = run(off, moving, 0.4)
    sel = on.t_s > 0.1
    dx = on.x_um[sel, 0] - ref_off.x_um[sel, 0]
    y = on.x_um[sel, 1]
    predicted = base.coupling_um(0, y)
    np.testing.assert_allclose(dx, predicted, atol=5e-3)      # quasi-static: lag < 1 nm
    a1, a2 = base.coupling[0]
    L = base.travel_um
    quadratic = dx - a1 * y
    assert np.max(quadratic) > 1.0                             # the nonlinear part is visible
    np.testing.assert_allclose(quadratic, a2 * L * (y / L) ** 2, atol=5e-3)
    # only the linear part would miss it by more than the tolerance
    assert np.max(np.abs(dx - a1 * y)) > 100 * 5e-3


# ---------------------------------------------------------------- delay
@pytest.mark.parametrize("delay", [1, 3])
def test_delay_shifts_the_response_by_whole_periods(stage, delay):
    # at rest from the start: no time-varying perturbation, no creep lags, no coupling offset
    base = stage.without("perturbation", "creep", "coupling")
    ref = drive(step_V(20.0, 5e-3), step_V(-5.0, 12e-3))
    r0 = run(dataclasses.replace(base, delay_samples=0), ref, 0.05)
    rd = run(dataclasses.replace(base, delay_samples=delay), ref, 0.05)
    np.testing.assert_array_equal(rd.v_cmd_V, r0.v_cmd_V)
    np.testing.assert_array_equal(rd.v_applied_V[delay:], r0.v_applied_V[:-delay])
    scale = np.max(np.abs(r0.x_um))
    np.testing.assert_allclose(rd.x_um[delay:], r0.x_um[:-delay], rtol=0, atol=1e-9 * scale)
    for wrong in (delay - 1, delay + 1):
        if wrong == 0:
            err = np.max(np.abs(rd.x_um - r0.x_um))
        else:
            err = np.max(np.abs(rd.x_um[wrong:] - r0.x_um[:-wrong]))
        assert err > 1e-3 * scale


# ---------------------------------------------------------------- amplifier
def test_amplifier_limits_range_and_slew(stage):
    base = stage.without("delay")
    dt = base.control_period_s
    cmd = lambda t: np.where(t < 1e-3, 0.0, np.where(t < 25e-3, 150.0, -50.0))  # noqa: E731
    r = run(base, drive(cmd), 0.05)
    va = r.v_applied_V[:, 0]
    np.testing.assert_array_equal(r.v_cmd_V[:, 0], cmd(r.t_s))
    assert va.max() == base.v_max_V and va.min() == base.v_min_V
    dv = np.diff(va)
    assert np.max(np.abs(dv)) == pytest.approx(base.slew_V_per_s * dt, rel=1e-12)
    # the rise 0 -> 120 V takes 120 V / (1 V per period) = 120 periods, the fall 140
    k1, k2 = int(round(1e-3 / dt)), int(round(25e-3 / dt))
    rise = np.flatnonzero(va >= base.v_max_V)[0] - k1
    fall = np.flatnonzero(va <= base.v_min_V)[0] - k2
    assert rise == pytest.approx(120, abs=1) and fall == pytest.approx(140, abs=1)
    free = run(base.without("amplifier"), drive(cmd), 0.05)
    np.testing.assert_array_equal(free.v_applied_V, free.v_cmd_V)


# ---------------------------------------------------------------- perturbation
def test_perturbation_appears_through_the_low_frequency_gain(stage):
    base = stage.without("coupling", "creep", "noise")
    ref = drive(lambda t: np.zeros_like(t))
    on = run(base, ref, 0.6)
    off = run(base.without("perturbation"), ref, 0.6)
    np.testing.assert_allclose(off.x_um, off.x_um[:1] + 0 * off.x_um, rtol=1e-12)  # at rest at 0 V
    sel = on.t_s > 0.1                                          # the start transient is gone
    t = on.t_s[sel]
    dt = base.control_period_s
    for i in range(2):
        a, f = base.perturbation_um[i], base.perturbation_freq_Hz[i]
        g = complex(axis_model(base, i)(2j * np.pi * f))
        assert abs(g) == pytest.approx(1.0, abs=1e-3)           # the low-frequency gain
        # the sampled perturbation is held over each period: half a period of lag
        predicted = a * abs(g) * np.sin(2 * np.pi * f * (t - dt / 2) + np.angle(g))
        dx = on.x_um[sel, i] - off.x_um[sel, i]
        np.testing.assert_allclose(dx, predicted, atol=1e-4 * a)
        assert np.max(dx) == pytest.approx(a, rel=2e-3)


# ---------------------------------------------------------------- linearised models
def test_axis_model_poles_and_dc_gain(stage):
    for i, ax in enumerate(stage.axes):
        sys = axis_model(stage, i)
        w, z = ax.omega_rad_s, ax.damping_ratio
        expected = np.array([-z * w + 1j * w * np.sqrt(1 - z * z), -z * w - 1j * w * np.sqrt(1 - z * z)])
        np.testing.assert_allclose(np.sort_complex(control.poles(sys)), np.sort_complex(expected), rtol=1e-12)
        assert control.dcgain(sys) == pytest.approx(1.0, rel=1e-12)
        assert ax.natural_freq_Hz == pytest.approx(450.0, rel=1e-12)
        assert ax.damping_ratio == pytest.approx(0.05, rel=1e-12)
        ss = axis_model(stage, i, form="ss")
        assert control.dcgain(ss) == pytest.approx(1.0, rel=1e-12)


def test_coupling_gain_by_hand(stage):
    a1, a2 = 0.012, 0.008
    assert stage.coupling == ((a1, a2), (a1, a2))
    # C(x) = L (a1 x/L + a2 (x/L)^2)  ->  C'(x) = a1 + 2 a2 x / L
    assert coupling_gain(stage, 0, 0.0) == pytest.approx(a1, rel=1e-15)
    assert coupling_gain(stage, 0, 250.0) == pytest.approx(0.012 + 0.016 * 250 / 420, rel=1e-14)
    assert coupling_gain(stage, 1, 100.0) == pytest.approx(0.012 + 0.016 * 100 / 420, rel=1e-14)
    h = 1e-3
    fd = (stage.coupling_um(0, 250 + h) - stage.coupling_um(0, 250 - h)) / (2 * h)
    assert fd == pytest.approx(coupling_gain(stage, 0, 250.0), rel=1e-8)
    assert stage.coupling_um(0, 420.0) == pytest.approx(420 * (a1 + a2), rel=1e-14)


def test_linearize_coupling_terms_at_an_operating_point(stage):
    op = (100.0, 250.0)
    sys = linearize(stage, op)
    gx = 0.012 + 0.016 * 250 / 420   # slope of C_x at y = 250 um
    gy = 0.012 + 0.016 * 100 / 420   # slope of C_y at x = 100 um
    w2 = stage.axes[0].stiffness_N_per_m / stage.axes[0].mass_kg
    assert sys.A[1, 2] == pytest.approx(w2 * gx, rel=1e-13)
    assert sys.A[3, 0] == pytest.approx(w2 * gy, rel=1e-13)
    assert sys.A[1, 0] == pytest.approx(-w2, rel=1e-13)
    # static: x = u_x + gx y, y = u_y + gy x
    dc = np.array([[1.0, gx], [gy, 1.0]]) / (1 - gx * gy)
    np.testing.assert_allclose(control.dcgain(sys), dc, rtol=1e-10)
    # without coupling: two copies of the axis poles, unit diagonal DC gain
    dec = linearize(stage.without("coupling"), op)
    np.testing.assert_allclose(control.dcgain(dec), np.eye(2), atol=1e-12)
    p_axis = np.sort_complex(control.poles(axis_model(stage, 0)))
    np.testing.assert_allclose(np.sort_complex(control.poles(dec)), np.sort_complex(np.repeat(p_axis, 2)),
                               rtol=1e-9)


def test_zoh_matrices_match_python_control(stage):
    sys_d = control.sample_system(linearize(stage, (0.0, 0.0)), stage.control_period_s)
    Ad, Bd = stage.zoh_matrices()
    np.testing.assert_allclose(Ad, sys_d.A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Bd, sys_d.B, rtol=1e-12, atol=1e-15)
    A, _ = stage.continuous_matrices()
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * stage.control_period_s), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("make", [lambda st: axis_model(st, 0), lambda st: axis_model(st, 1, "ss"),
                                  lambda st: linearize(st, (50.0, 80.0))])
def test_discretized_poles_are_exp_p_dt(stage, make):
    sys = make(stage)
    for dt in (1e-4, 5e-4):
        sd = discretize(sys, dt)
        assert sd.dt == dt
        np.testing.assert_allclose(np.sort_complex(control.poles(sd)),
                                   np.sort_complex(np.exp(control.poles(sys) * dt)), rtol=1e-10)


@pytest.mark.parametrize("dt", [0.0, -1e-4, float("nan"), float("inf"), float("-inf"), "fast"])
def test_discretize_rejects_bad_sample_times(stage, dt, monkeypatch):
    monkeypatch.setattr(control, "sample_system", _must_not_be_called)
    with pytest.raises(ConfigError, match="dt_s"):
        discretize(axis_model(stage), dt)


@pytest.mark.parametrize("sys", [
    control.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]]),
    control.ss([[-1.0]], [[1.0]], [[np.inf]], [[0.0]]),
    control.tf([np.nan], [1.0, 1.0]),
    control.tf([1.0], [1.0, np.inf]),
], ids=["ss-nan-A", "ss-inf-C", "tf-nan-num", "tf-inf-den"])
def test_discretize_rejects_non_finite_systems_before_python_control(sys, monkeypatch):
    monkeypatch.setattr(control, "sample_system", _must_not_be_called)
    with pytest.raises(ConfigError, match="non-finite"):
        discretize(sys, 1e-4)


def _must_not_be_called(*a, **k):
    raise AssertionError("python-control saw an unchecked value")


# ---------------------------------------------------------------- parameter validation
H = PrandtlIshlinskii([0.0], [3.0])


@pytest.mark.parametrize("kwargs, key", [
    (dict(mass_kg=-1.0), "x.mass_kg must be positive"),
    (dict(mass_kg=0.0), "x.mass_kg must be positive"),
    (dict(mass_kg=float("nan")), "x.mass_kg must be finite"),
    (dict(damping_N_s_per_m=-0.1), "x.damping_N_s_per_m must not be negative"),
    (dict(stiffness_N_per_m=0.0), "x.stiffness_N_per_m must be positive"),
    (dict(stiffness_N_per_m="stiff"), "x.stiffness_N_per_m must be a number"),
    (dict(hysteresis="default"), "x.hysteresis must be a PrandtlIshlinskii"),
])
def test_axis_rejects_bad_values(kwargs, key):
    args = dict(mass_kg=0.1, damping_N_s_per_m=30.0, stiffness_N_per_m=8e5, hysteresis=H, name="x")
    args.update(kwargs)
    with pytest.raises(ConfigError, match=key):
        Axis(**args)


@pytest.mark.parametrize("kwargs, key", [
    (dict(natural_freq_Hz=0.0), "y.natural_freq_Hz must be positive"),
    (dict(natural_freq_Hz=float("inf")), "y.natural_freq_Hz must be finite"),
    (dict(damping_ratio=-0.01), "y.damping_ratio must not be negative"),
    (dict(mass_kg=-2.0), "y.mass_kg must be positive"),
])
def test_axis_from_modal_rejects_bad_values(kwargs, key):
    args = dict(natural_freq_Hz=450.0, damping_ratio=0.05, mass_kg=0.1, hysteresis=H, name="y")
    args.update(kwargs)
    with pytest.raises(ConfigError, match=key):
        Axis.from_modal(**args)


@pytest.mark.parametrize("kwargs, key", [
    (dict(control_period_s=0.0), "control_period_s must be positive"),
    (dict(control_period_s=float("nan")), "control_period_s must be finite"),
    (dict(travel_um=-420.0), "travel_um must be positive"),
    (dict(coupling=((0.01, float("nan")), ())), r"coupling\[0\]\[1\] must be finite"),
    (dict(coupling=((0.01,),)), "coupling must have one row per axis"),
    (dict(creep_pct_per_decade=-1.0), "creep_pct_per_decade must not be negative"),
    (dict(creep_pct_per_decade=25.0), "below 100 %"),
    (dict(creep_time_constants_s=(0.01, 0.0)), r"creep_time_constants_s\[1\] must be positive"),
    (dict(perturbation_um=(0.05,)), "perturbation_um must have two entries"),
    (dict(perturbation_freq_Hz=(3.0, -4.0)), r"perturbation_freq_Hz\[1\] must not be negative"),
    (dict(noise_rms_um=-0.002), "noise_rms_um must not be negative"),
    (dict(delay_samples=-1), "delay_samples must be a non-negative integer"),
    (dict(delay_samples=1.5), "delay_samples must be a non-negative integer"),
    (dict(v_min_V=120.0), r"v_min_V \(120.0\) must be below v_max_V \(120.0\)"),
    (dict(v_max_V=float("inf")), "v_max_V must be finite"),
    (dict(slew_V_per_s=0.0), "slew_V_per_s must be positive"),
])
def test_stage_rejects_bad_values(stage, kwargs, key):
    with pytest.raises(ConfigError, match=key):
        dataclasses.replace(stage, **kwargs)


def test_stage_needs_two_axes(stage):
    with pytest.raises(ConfigError, match="axes must be two Axis"):
        dataclasses.replace(stage, axes=stage.axes[:1])


def test_defaults_carry_their_sources(stage):
    """Each default figure says where it comes from: the paper, the measured DBO data, or an
    assumption (named as such)."""
    source = {"travel_um": "the paper", "voltage": "assumption", "resonance": "assumption",
              "hysteresis": "measured DBO", "creep": "assumption", "coupling": "assumption",
              "noise": "assumption", "delay": "the paper's dSPACE loop", "slew": "assumption"}
    assert set(stage.notes) == set(source)
    for key, phrase in source.items():
        assert phrase in stage.notes[key], (key, stage.notes[key])


def test_default_notes_name_files_that_exist(stage):
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    named = [m for text in stage.notes.values() for m in re.findall(r"piezodesign/[\w/]+\.\w+", text)]
    assert named                                             # the hysteresis note names its module
    for path in named:
        assert (root / path).is_file(), path


# ---------------------------------------------------------------- the default model's inverse
def test_default_hysteresis_has_a_smooth_inverse(stage):
    """Regression: a rate term whose feedback through the filtered rate,
    a |sum_{i>=1} w_i p_i| / (tau + dt), exceeds the loading slope makes the exact inverse
    alternate from sample to sample (an earlier default did, by 10 V per period)."""
    h = stage.axes[0].hysteresis
    dt = stage.control_period_s
    t = np.arange(int(3.0 / dt)) * dt
    v = h.invert(40.0 + 30.0 * np.sin(t), dt=dt, history="falling")
    # a smooth reference moving 0.003 um per period needs a voltage moving about as slowly
    assert np.max(np.abs(np.diff(v))) < 0.1


@pytest.mark.parametrize("make, message", [
    (lambda st: Axis(True, 30.0, 8e5, H, "x"), "x.mass_kg must be a number, got True"),
    (lambda st: dataclasses.replace(st, delay_samples=True), "delay_samples must be a non-negative integer, got True"),
    (lambda st: dataclasses.replace(st, noise_rms_um=False), "noise_rms_um must be a number, got False"),
], ids=["axis-mass", "stage-delay", "stage-noise"])
def test_booleans_are_not_numbers(stage, make, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        make(stage)

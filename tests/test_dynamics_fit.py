"""Linear dynamics identification from simulated chirp and step records."""

import dataclasses

import control
import numpy as np
import pytest

from piezodesign.stage.dynamics_fit import MIN_SAMPLES, DynamicsFit, arx_fit, excite_stage, fit_dynamics
from piezodesign.errors import ConfigError, DataError
from piezodesign.stage.plant import Axis, p615_like

CHIRP = dict(kind="chirp", amplitude_V=0.5, duration_s=0.5, f0_Hz=20.0, f1_Hz=2000.0)
STEP = dict(kind="step", amplitude_V=1.0, duration_s=0.1)


@pytest.fixture(scope="module")
def lin():
    """Hysteresis off (a straight line), no creep, no perturbation, no coupling; the 2 nm
    sensor noise, the one-period delay and the amplifier stay."""
    return p615_like().without("hysteresis", "creep", "perturbation", "coupling")


@pytest.fixture(scope="module", params=[CHIRP, STEP], ids=["chirp", "step"])
def record(request, lin):
    return request.param["kind"], excite_stage(lin, seed=1, **request.param)


def test_recovers_gain_frequency_and_damping(lin, record):
    kind, (t, v, y) = record
    ax = lin.axes[0]
    fit = fit_dynamics(v, y, lin.control_period_s, delay_samples=lin.delay_samples)
    gain = ax.hysteresis.weights[0]                          # um/V of the straight line
    assert fit.gain == pytest.approx(gain, rel=0.02)
    assert fit.natural_freq_Hz == pytest.approx(ax.natural_freq_Hz, rel=0.02)
    assert fit.damping_ratio == pytest.approx(ax.damping_ratio, rel=0.02)
    assert fit.n_samples == t.size == v.size == y.size
    # the fit error is reported: near the noise floor (2 nm against a um-sized response)
    noise_pct = lin.noise_rms_um / np.ptp(y) * 100
    assert fit.fit_rms_pct < 3 * noise_pct + 0.01
    assert fit.fit_rms_pct <= fit.initial_rms_pct            # the refinement does not lose
    print(f"{kind}: gain {fit.gain:.5g} um/V ({gain:.5g}), f_n {fit.natural_freq_Hz:.5g} Hz, "
          f"zeta {fit.damping_ratio:.5g}, output error {fit.fit_rms_pct:.3g} % "
          f"(ARX start {fit.initial_rms_pct:.3g} %)")
    # much closer than the 2 % asked for
    assert fit.natural_freq_Hz == pytest.approx(ax.natural_freq_Hz, rel=1e-3)
    assert fit.damping_ratio == pytest.approx(ax.damping_ratio, rel=5e-3)


def test_recovers_m_c_k_from_the_mass_or_the_stiffness(lin, record):
    _, (t, v, y) = record
    ax = lin.axes[0]
    fit = fit_dynamics(v, y, lin.control_period_s, delay_samples=1)
    true = (ax.mass_kg, ax.damping_N_s_per_m, ax.stiffness_N_per_m)
    np.testing.assert_allclose(fit.mck(mass_kg=ax.mass_kg), true, rtol=0.02)
    np.testing.assert_allclose(fit.mck(stiffness_N_per_m=ax.stiffness_N_per_m), true, rtol=0.02)
    new = fit.to_axis(ax.hysteresis, mass_kg=ax.mass_kg, name="y")
    assert new == Axis(*fit.mck(mass_kg=ax.mass_kg), ax.hysteresis, "y")
    assert new.hysteresis is ax.hysteresis
    assert new.natural_freq_Hz == pytest.approx(fit.natural_freq_Hz, rel=1e-12)
    assert new.damping_ratio == pytest.approx(fit.damping_ratio, rel=1e-12)


def test_input_gain_gives_a_unit_gain_model(lin):
    t, v, y = excite_stage(lin, seed=2, **STEP)
    g = lin.axes[0].hysteresis.weights[0]
    fit = fit_dynamics(v, y, lin.control_period_s, input_gain=g, delay_samples=1)
    assert fit.gain == pytest.approx(1.0, rel=0.02)
    assert fit.input_gain == g


def test_noise_free_records_fit_exactly(lin):
    st = lin.without("noise")
    t, v, y = excite_stage(st, **STEP)
    fit = fit_dynamics(v, y, st.control_period_s, delay_samples=1)
    ax = st.axes[0]
    assert fit.natural_freq_Hz == pytest.approx(ax.natural_freq_Hz, rel=1e-9)
    assert fit.damping_ratio == pytest.approx(ax.damping_ratio, rel=1e-8)
    assert fit.gain == pytest.approx(ax.hysteresis.weights[0], rel=1e-9)
    assert fit.offset == pytest.approx(ax.hysteresis.offset, rel=1e-8)
    assert fit.fit_rms_pct < 1e-8
    np.testing.assert_allclose(fit.predict(v), y, atol=1e-9 * np.ptp(y))


def test_delay_can_be_found(lin):
    st = dataclasses.replace(lin, delay_samples=3)
    t, v, y = excite_stage(st, seed=3, **STEP)
    fit = fit_dynamics(v, y, st.control_period_s, delay_samples="auto")
    assert fit.delay_samples == 3
    assert fit.natural_freq_Hz == pytest.approx(450.0, rel=0.02)
    wrong = fit_dynamics(v, y, st.control_period_s, delay_samples=0)
    assert wrong.fit_rms_pct > 5 * fit.fit_rms_pct           # a wrong delay shows in the error


def test_other_axis_and_other_dynamics(lin):
    y_axis = Axis.from_modal(620.0, 0.03, 0.08, lin.axes[1].hysteresis, "y")
    st = dataclasses.replace(lin, axes=(lin.axes[0], y_axis))
    t, v, y = excite_stage(st, axis=1, seed=4, **CHIRP)
    fit = fit_dynamics(v, y, st.control_period_s, delay_samples=1)
    assert fit.natural_freq_Hz == pytest.approx(620.0, rel=0.02)
    assert fit.damping_ratio == pytest.approx(0.03, rel=0.02)
    np.testing.assert_allclose(fit.mck(mass_kg=0.08),
                               (0.08, y_axis.damping_N_s_per_m, y_axis.stiffness_N_per_m), rtol=0.02)


def test_coupling_splits_the_mode(lin):
    """With the coupling on, X's motion moves Y, whose identical resonance feeds back: the
    single second-order fit still finds the frequency, but a broader peak (zeta up ~3 %)."""
    st = p615_like().without("hysteresis", "creep", "perturbation")
    t, v, y = excite_stage(st, seed=5, **CHIRP)
    fit = fit_dynamics(v, y, st.control_period_s, delay_samples=1)
    assert fit.natural_freq_Hz == pytest.approx(450.0, rel=2e-3)
    assert fit.damping_ratio == pytest.approx(0.05, rel=0.06)


def test_the_fit_as_a_transfer_function(lin):
    t, v, y = excite_stage(lin, seed=6, **STEP)
    fit = fit_dynamics(v, y, lin.control_period_s, delay_samples=1)
    tf = fit.as_tf()
    w, z = fit.omega_rad_s, fit.damping_ratio
    # gain w^2 / (s^2 + 2 zeta w s + w^2), continuous
    assert tf.dt == 0
    s_test = np.array([0.0, 1j * w, 2j * w, -w + 3j * w])
    np.testing.assert_allclose([complex(tf(sk)) for sk in s_test],
                               fit.gain * w ** 2 / (s_test ** 2 + 2 * z * w * s_test + w ** 2), rtol=1e-12)
    assert control.dcgain(tf) == pytest.approx(fit.gain, rel=1e-12)
    np.testing.assert_allclose(np.sort_complex(control.poles(tf)), np.sort_complex(fit.poles()), rtol=1e-10)
    np.testing.assert_allclose(np.abs(fit.poles()), w, rtol=1e-12)
    np.testing.assert_allclose(-fit.poles().real, z * w, rtol=1e-10)


def test_arx_start_alone(lin):
    t, v, y = excite_stage(lin.without("noise"), **CHIRP)
    ud = np.concatenate([[v[0]], v[:-1]])                    # the one-period delay
    gain, w, z, offset = arx_fit(ud, y, lin.control_period_s)
    assert w / (2 * np.pi) == pytest.approx(450.0, rel=1e-6)  # exact without noise (ZOH poles)
    assert z == pytest.approx(0.05, rel=1e-5)


# ---------------------------------------------------------------- bad input
GOOD_U = np.sin(np.linspace(0, 20, 200))
GOOD_Y = np.cos(np.linspace(0, 20, 200))


@pytest.mark.parametrize("u, y, dt, kw, message", [
    (GOOD_U, GOOD_Y[:-1], 1e-4, {}, "u has 200 samples but y has 199"),
    (GOOD_U[:MIN_SAMPLES - 1], GOOD_Y[:MIN_SAMPLES - 1], 1e-4, {}, "too few"),
    (np.where(np.arange(200) == 7, np.nan, GOOD_U), GOOD_Y, 1e-4, {}, r"u\[7\] is nan"),
    (GOOD_U, np.where(np.arange(200) == 9, np.inf, GOOD_Y), 1e-4, {}, r"y\[9\] is inf"),
    (np.full(200, 3.0), GOOD_Y, 1e-4, {}, "u does not vary: no excitation"),
    (GOOD_U, np.full(200, 1.0), 1e-4, {}, "y does not vary"),
    (np.ones((200, 2)), GOOD_Y, 1e-4, {}, "u must be one-dimensional"),
    (["a"] * 200, GOOD_Y, 1e-4, {}, "u must be an array of numbers"),
    (GOOD_U, GOOD_Y, 0.0, {}, "dt_s must be positive"),
    (GOOD_U, GOOD_Y, float("nan"), {}, "dt_s must be positive"),
    (GOOD_U, GOOD_Y, 1e-4, {"input_gain": 0.0}, "input_gain must be finite and non-zero"),
    (GOOD_U, GOOD_Y, 1e-4, {"delay_samples": -1}, "delay_samples must be 'auto' or an integer"),
    (GOOD_U, GOOD_Y, 1e-4, {"delay_samples": True}, "delay_samples must be 'auto' or an integer"),
    (GOOD_U, GOOD_Y, 1e-4, {"delay_samples": 1.0}, "delay_samples must be 'auto' or an integer"),
])
def test_bad_input_raises_data_error(u, y, dt, kw, message):
    with pytest.raises(DataError, match=message):
        fit_dynamics(u, y, dt, **kw)


def test_mck_needs_exactly_one_scale():
    fit = DynamicsFit(gain=1.0, natural_freq_Hz=450.0, damping_ratio=0.05, fit_rms_pct=0.1, n_samples=100)
    with pytest.raises(ConfigError, match="exactly one"):
        fit.mck()
    with pytest.raises(ConfigError, match="exactly one"):
        fit.mck(mass_kg=0.1, stiffness_N_per_m=8e5)
    with pytest.raises(ConfigError, match="mass_kg must be positive"):
        fit.mck(mass_kg=-0.1)


@pytest.mark.parametrize("kw, message", [
    (dict(kind="noise"), "kind must be 'chirp' or 'step'"),
    (dict(axis=2), "axis must be 0 or 1"),
    (dict(amplitude_V=0.0), "amplitude_V must be positive"),
    (dict(duration_s=float("nan")), "duration_s must be positive"),
    (dict(f0_Hz=100.0, f1_Hz=50.0), "need f0_Hz < f1_Hz"),
    (dict(f1_Hz=6000.0), "Nyquist"),
    (dict(amplitude_V=2.0), "beyond the amplifier slew limit"),
    (dict(kind="step", amplitude_V=5.0), "beyond the amplifier slew limit"),
    (dict(operating_V=119.8), "outside the amplifier range"),
    (dict(kind="step", step_at_s=1.0), "step_at_s must be within"),
])
def test_excite_stage_rejects_bad_requests(lin, kw, message):
    args = dict(CHIRP)
    args.update(kw)
    with pytest.raises(ConfigError, match=message):
        excite_stage(lin, **args)

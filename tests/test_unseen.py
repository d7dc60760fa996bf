"""Runs the design has not seen (piezodesign.study.unseen): each metric against an independent reference.

* step metrics of an analytic second-order step response (rise time and settling found by root
  finding on the formula, overshoot in closed form);
* the -3 dB bandwidth of an analytic second-order closed loop (closed form);
* ``sigma ||T||_2`` against closed forms and the discrete Lyapunov equation;
* the random reference: its RMS, its band and its derivatives;
* the linear predictions (PI with a filter on the error, the sliding-mode law without networks)
  against the nonlinear simulator run on a stage made linear (no hysteresis, creep, coupling,
  perturbation, noise): the simulated complex gain and noise response must match the linear ones.
"""

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from piezodesign.controllers.pid import PID, PIDGains
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.resonance import ResonanceFilter
from piezodesign.controllers.robust import CornerAxis
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.controllers.smc_design import smc_loop
from piezodesign.controllers.tuning import loop_plant
from piezodesign.errors import ConfigError
from piezodesign.stage.plant import linear_part, p615_like
from piezodesign.stage.simulate import Reference, simulate
from piezodesign.study import unseen


# ---------------------------------------------------------------- step metrics
def _second_order(t, zeta, wn):
    wd = wn * np.sqrt(1 - zeta ** 2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * t))


@pytest.mark.parametrize("zeta", [0.2, 0.45, 0.8])
def test_step_metrics_of_a_second_order_response(zeta):
    wn, dt, t0, x0, A = 2 * np.pi * 50.0, 1e-5, 0.01, 3.0, -2.5      # a falling step, offset
    t = np.arange(0.0, 0.3, dt)
    x = x0 + A * np.where(t >= t0, _second_order(np.clip(t - t0, 0, None), zeta, wn), 0.0)
    m = unseen.step_metrics(t, x, x0, x0 + A, t0)
    y = lambda s: _second_order(s, zeta, wn)  # noqa: E731
    t_peak = np.pi / (wn * np.sqrt(1 - zeta ** 2))
    t10 = scipy.optimize.brentq(lambda s: y(s) - 0.1, 0.0, t_peak)
    t90 = scipy.optimize.brentq(lambda s: y(s) - 0.9, 0.0, t_peak)
    assert m.rise_s == pytest.approx(t90 - t10, abs=2 * dt)
    assert m.overshoot_pct == pytest.approx(100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2)), rel=1e-3)
    fine = np.arange(0.0, 0.29, 1e-7)
    k = np.flatnonzero(np.abs(y(fine) - 1) > 0.01)[-1]
    ts = scipy.optimize.brentq(lambda s: abs(y(s) - 1) - 0.01, fine[k], fine[k + 1])
    assert m.settling_s == pytest.approx(ts, abs=2 * dt)


def test_step_metrics_say_when_a_level_is_not_reached():
    t = np.linspace(0.0, 1.0, 1001)
    slow = np.clip(t - 0.1, 0, None) * 0.5                     # reaches 45 % of a unit step
    m = unseen.step_metrics(t, slow, 0.0, 1.0, 0.1)
    assert m.rise_s is None and m.settling_s is None and m.overshoot_pct == 0.0
    ringing = 1 + 0.05 * np.sin(200 * t) * (t > 0.1)           # never inside 1 %
    assert unseen.step_metrics(t, ringing, 0.0, 1.0, 0.1).settling_s is None
    with pytest.raises(ConfigError):
        unseen.step_metrics(t, slow, 1.0, 1.0, 0.1)


def test_step_levels_are_the_response_own():
    t = np.arange(0.0, 0.2, 1e-3)
    x = np.where(t < 0.1, 2.0, 5.0)
    assert unseen.step_levels(t, x, 0.1) == pytest.approx((2.0, 5.0))


def test_smooth_step_is_a_minimum_jerk_step_with_exact_derivatives():
    ref = unseen.smooth_step((10.0, 20.0), 1, 4.0, 0.01, 0.002)
    t = np.arange(0.0, 0.02, 1e-6)
    r, v = ref.sample(t)
    assert np.all(np.isnan(v))
    assert np.allclose(r[:, 0, 0], 10.0) and np.allclose(r[:, 0, 1:], 0.0)
    y = r[:, 1, 0]
    assert y[0] == pytest.approx(18.0) and y[-1] == pytest.approx(22.0)
    assert np.allclose(np.gradient(y, t), r[:, 1, 1], atol=1e-3 * np.max(r[:, 1, 1]))
    assert np.allclose(np.gradient(r[:, 1, 1], t), r[:, 1, 2], atol=2e-3 * np.max(np.abs(r[:, 1, 2])))


# ---------------------------------------------------------------- bandwidth
@pytest.mark.parametrize("zeta", [0.3, 0.7, 1.0])
def test_bandwidth_of_a_second_order_closed_loop(zeta):
    fn = 120.0
    f = np.geomspace(1.0, 2000.0, 400)
    w, wn = 2 * np.pi * f, 2 * np.pi * fn
    mag = np.abs(wn ** 2 / (wn ** 2 - w ** 2 + 2j * zeta * wn * w))
    bw, status = unseen.bandwidth_3dB(f, mag)
    exact = fn * np.sqrt(1 - 2 * zeta ** 2 + np.sqrt(4 * zeta ** 4 - 4 * zeta ** 2 + 2))
    assert status == "ok" and bw == pytest.approx(exact, rel=2e-3)


def test_bandwidth_outside_the_grid_is_said():
    f = np.geomspace(10.0, 100.0, 20)
    assert unseen.bandwidth_3dB(f, np.ones(20)) == (None, "above")
    assert unseen.bandwidth_3dB(f, np.full(20, 0.1)) == (None, "below")


# ---------------------------------------------------------------- noise
def test_noise_rms_of_first_and_second_order_loops():
    import control
    dt, a, sigma = 1e-4, 0.9, 0.002
    T1 = control.tf([1 - a], [1, -a], dt)
    assert unseen.noise_rms_linear_um(T1, sigma) == pytest.approx(sigma * np.sqrt((1 - a) / (1 + a)), rel=1e-9)
    T2 = control.sample_system(control.tf([400.0 ** 2], [1, 2 * 0.1 * 400.0, 400.0 ** 2]), dt)
    ss = control.ss(T2)
    P = scipy.linalg.solve_discrete_lyapunov(np.asarray(ss.A), np.asarray(ss.B) @ np.asarray(ss.B).T)
    exact = np.sqrt((np.asarray(ss.C) @ P @ np.asarray(ss.C).T + np.asarray(ss.D) ** 2).item())
    assert unseen.noise_rms_linear_um(T2, sigma) == pytest.approx(sigma * exact, rel=1e-7)
    with pytest.raises(ConfigError):
        unseen.noise_rms_linear_um(control.tf([1.0], [1, -1.01], dt), sigma)


# ---------------------------------------------------------------- random reference
def test_random_reference_rms_band_and_derivatives():
    ref = unseen.random_reference((100.0, 50.0), 3.0, 40.0, seed=3, df_Hz=2.0)
    dt = 1e-4
    t = np.arange(0.0, 0.5, dt)                                     # one period of the 2 Hz grid
    r, _ = ref.sample(t)
    assert np.mean(r[:, :, 0], axis=0) == pytest.approx([100.0, 50.0], abs=1e-9)
    assert np.std(r[:, :, 0], axis=0) == pytest.approx([3.0, 3.0], rel=1e-9)
    spec = np.abs(np.fft.rfft(r[:, 0, 0] - 100.0)) ** 2
    f = np.fft.rfftfreq(t.size, dt)
    assert spec[f > 40.5].sum() < 1e-18 * spec.sum()
    assert np.allclose(np.gradient(r[:, 0, 0], t)[1:-1], r[1:-1, 0, 1], rtol=0, atol=1e-3 * np.max(np.abs(r[:, 0, 1])))
    assert np.allclose(np.gradient(r[:, 0, 1], t)[1:-1], r[1:-1, 0, 2], rtol=0, atol=1e-3 * np.max(np.abs(r[:, 0, 2])))
    again, _ = unseen.random_reference((100.0, 50.0), 3.0, 40.0, seed=3, df_Hz=2.0).sample(t)
    assert np.array_equal(again, r)
    other, _ = unseen.random_reference((100.0, 50.0), 3.0, 40.0, seed=4, df_Hz=2.0).sample(t)
    assert not np.allclose(other, r)
    assert abs(np.corrcoef(r[:, 0, 0], r[:, 1, 0])[0, 1]) < 0.5  # independent axes


# ---------------------------------------------------------------- linear predictions on a linear stage
@pytest.fixture(scope="module")
def linear_stage():
    stage = p615_like().without("hysteresis", "creep", "coupling", "perturbation")
    models = tuple(linear_part(a.hysteresis) for a in stage.axes)
    a = stage.axes[0]
    corner = CornerAxis("nominal", 2 * np.pi * a.natural_freq_Hz, a.damping_ratio, 1.0, stage.delay_samples)
    plant = loop_plant(corner.plant_tf(), dt_s=stage.control_period_s, delay_samples=stage.delay_samples)
    return stage, models, corner, plant


FREQS = (30.0, 200.0, 450.0, 900.0)


def _measured_gains(stage, ctrl, freqs=FREQS):
    """The report's stepped sines (its settling rule: five time constants of the resonance)."""
    a = stage.axes[0]
    settle = min(unseen.SINE_SETTLE_TIME_CONSTANTS / (2 * np.pi * a.natural_freq_Hz * a.damping_ratio),
                 unseen.SINE_SETTLE_MAX_S)
    ref, parts, dur = unseen.stepped_sine((40.0, 40.0), 0, 0.5, freqs, min_settle_s=settle)
    res = simulate(stage.without("noise"), ctrl, ref, dur, seed=0)
    return np.array([unseen.sine_gain(res.t_s, res.x_um[:, 0], f, ta, tb, 0.5) for f, ta, tb in parts])


def test_pi_with_a_filter_on_the_error_matches_its_linear_tracking_and_noise(linear_stage):
    stage, models, corner, plant = linear_stage
    dt = stage.control_period_s
    gains = PIDGains(kp=0.05, ki=250.0, name="PI", resonance_filter=ResonanceFilter("lowpass", 120.0, 0.7))
    ctrl = PID.for_stage(stage, models, gains)
    measured = _measured_gains(stage, ctrl)
    predicted = unseen.response_at(unseen.pid_tracking_tf(gains, plant, dt), np.array(FREQS))
    tol = 1e-2 * np.abs(predicted) + 1e-3
    assert np.all(np.abs(measured - predicted) <= tol), np.abs(measured - predicted) / np.abs(predicted)
    # the filter sits on the error only: the feedforward of x_d does not pass through it
    # (the filter in series with the plant, as TuningResult.tracking_tf reads a filtered loop, predicts otherwise)
    import control
    from piezodesign.controllers.tuning import pid_tf
    FP = plant * control.tf(*gains.resonance_filter.discrete(dt), dt)
    C = pid_tf(gains, dt)
    wrong = FP * (1 + C) / (1 + FP * C)
    assert np.any(np.abs(measured - unseen.response_at(wrong, np.array(FREQS))) > 5 * tol)
    # noise to position: a run holding 40 um with the stage's noise, against sigma ||T||_2
    hold = Reference("hold", lambda t: np.full((t.size, 2), 40.0), lambda t: np.zeros((t.size, 2)),
                     lambda t: np.zeros((t.size, 2)))
    runs = [simulate(s, PID.for_stage(stage, models, gains), hold, 2.0, seed=5)
            for s in (stage, stage.without("noise"))]
    sel = runs[0].t_s > 0.2
    rms = np.sqrt(np.mean((runs[0].x_um[sel, 0] - runs[1].x_um[sel, 0]) ** 2))
    lin = unseen.noise_rms_linear_um(unseen.pid_noise_tf(gains, plant, dt), stage.noise_rms_um)
    assert rms == pytest.approx(lin, rel=0.08)


def test_sliding_mode_law_without_networks_matches_its_linear_tracking(linear_stage):
    stage, models, corner, plant = linear_stage
    dt = stage.control_period_s
    nets = (SubNetwork.covering(-50, 50), SubNetwork.covering(-50, 50), SubNetwork.covering(0, 110),
            SubNetwork.covering(0, 200))
    lam, eta1, eta2, phi, tau = 280.0, 1e-4, 1.0, 1e5, 2e-4          # |S| stays inside the layer
    g = SMCGains(lam, eta1, eta2, (0.0,) * 4, nets, use_rbf=False, boundary_layer_um_per_s=phi,
                 velocity_filter_s=tau)
    ctrl = SlidingModeController(models, (g, g), dt, (stage.v_min_V, stage.v_max_V), "SMC alone")
    measured = _measured_gains(stage, ctrl)
    eta = eta1 + eta2 / phi
    L = smc_loop(corner.w_rad_s, corner.zeta, dt, stage.delay_samples, lam, eta, 0.0, tau, 1.0)
    import control
    assert np.max(np.abs(control.feedback(L, 1).poles())) <= 1 + 1e-9     # stable (z = 1 cancels)
    predicted = unseen.smc_alone_tracking_response(np.array(FREQS), L, plant, eta, lam, dt)
    assert np.all(np.abs(measured - predicted) <= 1e-2 * np.abs(predicted) + 1e-3), \
        np.abs(measured - predicted) / np.abs(predicted)


def test_sine_gain_reads_a_known_sine():
    t = np.arange(0.0, 0.1, 1e-4)
    x = 7.0 + 0.3 * np.sin(2 * np.pi * 50 * t + 0.4)
    h = unseen.sine_gain(t, x, 50.0, 0.02, 0.08, 0.6)
    assert abs(h) == pytest.approx(0.5, rel=1e-9) and np.angle(h) == pytest.approx(0.4, abs=1e-9)
    drifting = x + 40.0 * t                                  # a loop drifting 40 um/s: not a sine
    h = unseen.sine_gain(t, drifting, 50.0, 0.02, 0.08, 0.6)
    assert abs(h) == pytest.approx(0.5, rel=1e-9) and np.angle(h) == pytest.approx(0.4, abs=1e-9)


# ---------------------------------------------------------------- in the report
UNSEEN_PAGES = ("14. Margins at the corners of the uncertainty set",
                "15. Runs the design has not seen: steps of three sizes on each axis",
                "16. Runs the design has not seen: a band-limited random reference",
                "17. Runs the design has not seen: tracking frequency response and noise")


@pytest.mark.slow
def test_the_pages_are_in_the_pdf_with_their_numbers(built):
    from pypdf import PdfReader
    from piezodesign.plotting import _two_lines
    r = built.result
    reader = PdfReader(str(r.pdf_path))
    for title, words in zip(UNSEEN_PAGES, (("GM worst", "Ms worst", "corner"), ("rise (s)", "overshoot", "settling"),
                                             ("RMS", "random-phase multisine"), ("-3 dB", "noise RMS"))):
        k = r.pages.index(title)
        text = " ".join(reader.pages[k].extract_text().replace("\u2212", "-").split())
        assert title in text
        for w in words:      # a table too wide for the page has its headers on two lines (plotting.draw_table)
            w = w.replace("(um)", "(\u00b5m)")
            assert w in text or all(line in text for line in _two_lines(w).split("\n")), (title, w)
        printed = [p for p in r.printed if p[0] == title]
        assert len(printed) > 20, title          # its numbers come from the metrics (checked by test_report)


@pytest.mark.slow
def test_the_report_numbers_are_the_study_s(built):
    M, study = built.result.metrics, built.data.study
    U = M["unseen"]
    assert U["controllers"] == ["SMC+RBF", "SMC alone", "SMC+RBF paper gains", "PD", "PI"]
    lo, hi = unseen.usable_range_um(study)
    assert U["operating_point_um"] == pytest.approx(0.5 * (lo + hi))
    assert U["steps"]["amplitudes_um"] == [1.0, 10.0, 100.0] and not any(U["steps"]["scaled"])
    for label in U["controllers"]:
        for name in "xy":
            for e in U["steps"]["controllers"][label][name]:
                assert e["status"] == "ok"
                if e["follows"] and e["rise_s"] is not None:
                    assert 0 <= e["rise_s"] < U["steps"]["duration_s"]
    # the comparators with an integral hold their point: they settle every step, within the run
    for e in U["steps"]["controllers"]["PI"]["x"]:
        assert e["follows"] and e["settling_s"] is not None and abs(e["final_error_um"]) < 0.01 * e["amplitude_um"] + 0.05
    for label, name in (("PD", "x"), ("PI", "x")):
        fr = U["frequency_response"]["controllers"][label][name]
        assert fr["bandwidth_status"] == "ok" and fr["bandwidth_linear_status"] == "ok"
        assert fr["bandwidth_Hz"] == pytest.approx(fr["bandwidth_linear_Hz"], rel=0.15)
        nz = U["noise"]["controllers"][label]["axes"][name]
        assert nz["rms_um"] == pytest.approx(nz["linear_rms_um"], rel=0.5)
    C = M["corners"]
    for name, axis in zip("xy", study.axes):
        w = axis.smc.corner_margins.worst
        assert C["axes"][name]["SMC+RBF"]["worst"]["max_sensitivity"] == pytest.approx(w.max_sensitivity, rel=1e-12)
        assert C["axes"][name]["PI"]["n_corners"] == len(axis.pi.corner_margins.corners)
        for label, e in C["axes"][name].items():
            ms = [c["max_sensitivity"] for c in e["corners"]]
            assert e["worst"]["max_sensitivity"] == pytest.approx(max(ms))
            assert e["corners"][ms.index(max(ms))]["label"] == e["worst_at"]["max_sensitivity"]

"""Identification: the weight QP, the model fits, their checks, and real DBO data."""

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import nnls

from piezodesign.io import files as fileio
from piezodesign.io.data import Measurement, dbo_split, load_dbo
from piezodesign.errors import ConfigError, DataError, IdentificationError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.kernels.hysteresis import play_bank
from piezodesign.hysteresis.identification import (
    QP_SOLVERS, default_thresholds, fit_hysteresis, fit_weights_qp, model_error)

FS = 1000.0
T = np.arange(4000) / FS
# a sine of varying amplitude: inner loops excite every threshold
V = 2 + (1 + 0.6 * np.cos(2 * np.pi * 0.25 * T)) * np.sin(2 * np.pi * 2 * T + 0.3)
N_OPS = 8
W = np.array([1.0, 0.6, 0.4, 0.3, 0.2, 0.15, 0.1, 0.05])


def measurement(y, v=V):
    return Measurement(time_s=np.arange(len(v)) / FS, input=v, output=y, sample_rate_Hz=FS,
                       source="synthetic", input_name="v", output_name="y")


def classical(thresholds=None):
    r = default_thresholds(V, N_OPS) if thresholds is None else thresholds
    return PrandtlIshlinskii(r, W, offset=0.3)


# ---------------------------------------------------------------- weight QP
@pytest.fixture(scope="module")
def constrained_problem():
    """Regressors and data whose unconstrained fit has a negative loading slope."""
    r = default_thresholds(V, N_OPS)
    Phi = play_bank(V, r, np.full(N_OPS, V[0]))
    w_true = np.array([1.0, -0.7, -0.6, 0.5, 0.2, 0.15, 0.1, 0.05])
    y = Phi @ w_true + 0.1 + 0.01 * np.random.default_rng(0).standard_normal(len(V))
    return Phi, y


@pytest.mark.parametrize("solver", ["daqp", "qpoases", "osqp", "proxqp"])
def test_qp_agrees_with_nnls_on_the_same_problem(constrained_problem, solver):
    """min ||Phi w + c - y|| s.t. cumsum(w) >= m, rewritten for nnls.

    With slopes s = cumsum(w) = m + t, t >= 0, w = D s and B = Phi D, the residual is
    B t + c - (y - m B 1); centring removes the free offset c exactly.
    """
    Phi, y = constrained_problem
    m = 0.05
    fit = fit_weights_qp(Phi, y, min_slope=m, solver=solver)
    D = np.eye(N_OPS) - np.eye(N_OPS, k=-1)
    B = Phi @ D
    b = y - m * B.sum(axis=1)
    t, _ = nnls(B - B.mean(axis=0), b - b.mean())
    assert np.min(t) == 0.0  # a slope constraint is active: the test is not trivial
    np.testing.assert_allclose(fit.coefficients, D @ (t + m), rtol=0, atol=1e-8)
    assert fit.offset == pytest.approx(b.mean() - B.mean(axis=0) @ t, abs=1e-8)
    assert np.min(np.cumsum(fit.coefficients)) >= m * (1 - 1e-7)


def test_qp_recovers_deadzone_coefficients():
    rng = np.random.default_rng(3)
    Phi = np.column_stack([rng.random(500), rng.random(500), -np.maximum(rng.random(500) - 0.5, 0)])
    y = Phi @ [2.0, 1.0, 0.4] + 0.7
    fit = fit_weights_qp(Phi, y, n_deadzones=1)
    np.testing.assert_allclose(fit.coefficients, [2.0, 1.0, 0.4], atol=1e-9)
    assert fit.offset == pytest.approx(0.7, abs=1e-9)
    assert fit.solver == "daqp" and "optimal" in fit.status and fit.solve_s > 0


@pytest.mark.parametrize("solver", ["daqp", "qpoases", "osqp"])
def test_infeasible_qp_raises_with_the_solver_status(constrained_problem, solver):
    Phi, y = constrained_problem
    dz = -np.maximum(y[:, None] - [0.5, 1.0], 0.0)
    # dead-zone slopes in [2, 1/2]: an empty set, left for the solver to detect
    with pytest.raises(IdentificationError, match=solver) as info:
        fit_weights_qp(np.column_stack([Phi, dz]), y, n_deadzones=2, min_deadzone_slope=2.0,
                       solver=solver)
    assert info.value.status
    assert str(info.value.status) in str(info.value)


def test_nan_data_is_rejected_before_the_solver(constrained_problem):
    # daqp and highs report success on NaN data, so the check must come first
    Phi, y = constrained_problem
    Phi = Phi.copy()
    Phi[7, 2] = np.nan
    with pytest.raises(DataError, match=r"index \(7, 2\)"):
        fit_weights_qp(Phi, y)
    with pytest.raises(ConfigError, match="solver"):
        fit_weights_qp(Phi[:, :2] * 0 + 1, y, solver="nope")


def test_qp_solvers_table_is_what_the_wheel_ships():
    assert {"daqp", "qpoases", "osqp", "highs"} <= set(QP_SOLVERS)


# ---------------------------------------------------------------- fits on synthetic data
@pytest.mark.parametrize("history", ["relaxed", "falling", "virgin"])
def test_classical_fit_recovers_weights_noise_free(history):
    true = classical()
    res = fit_hysteresis(measurement(true.evaluate(V, history=history)), kind="classical",
                         n_operators=N_OPS, joint=False)
    np.testing.assert_allclose(res.model.weights, W, rtol=0, atol=1e-6)
    assert res.model.offset == pytest.approx(0.3, abs=1e-6)
    np.testing.assert_array_equal(res.model.thresholds, true.thresholds)
    assert res.train_rms_pct < 1e-6
    # "virgin" from 0 up to V[0] > every threshold is the same state as "rising"
    assert res.initial_history == {"virgin": "rising"}.get(history, history)


def test_classical_fit_with_sensor_noise():
    true = classical()
    y = true.evaluate(V)
    noisy = y + 0.002 * np.ptp(y) * np.random.default_rng(1).standard_normal(len(y))
    res = fit_hysteresis(measurement(noisy), n_operators=N_OPS, joint=False)
    np.testing.assert_allclose(res.model.weights, W, rtol=0, atol=0.02)
    assert res.train_rms_pct == pytest.approx(0.2, rel=0.05)   # the noise, nothing more
    assert model_error(res.model, measurement(y), 0, "relaxed")[0] < 0.03


def test_first_cycle_is_fitted_from_a_consistent_initial_state():
    y = classical().evaluate(V, history="falling")
    auto = fit_hysteresis(measurement(y), n_operators=N_OPS, joint=False)
    relaxed = fit_hysteresis(measurement(y), n_operators=N_OPS, joint=False,
                             initial_history="relaxed")
    first_cycle = slice(0, 500)
    e_auto = model_error(auto.model, measurement(y), 0, auto.initial_history)[2]
    e_relaxed = model_error(relaxed.model, measurement(y), 0, "relaxed")[2]
    assert auto.initial_history == "falling"
    assert np.max(np.abs(e_auto[first_cycle])) < 1e-8
    assert np.max(np.abs(e_relaxed[first_cycle])) > 0.01 * np.ptp(y)


def test_lag_is_estimated():
    y = classical().evaluate(V)
    lagged = np.concatenate([[y[0]] * 2, y[:-2]])    # output[k] responds to input[k - 2]
    res = fit_hysteresis(measurement(lagged), n_operators=N_OPS, lag_samples=None, joint=False)
    assert res.lag_samples == 2
    assert res.train_rms_pct < 1e-6
    assert any("lag 2" in note for note in res.notes)


def test_fitted_model_stays_invertible():
    # data from a model with a falling loading-curve segment: the fit must not follow it
    bad = PrandtlIshlinskii(default_thresholds(V, N_OPS), [1.0, -1.5, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2])
    assert not bad.is_invertible
    res = fit_hysteresis(measurement(bad.evaluate(V)), n_operators=N_OPS, min_slope=0.01,
                         joint=False)
    assert np.min(res.model.loading_slopes()) >= 0.01 * (1 - 1e-7)
    res.model.check_invertible()


def test_joint_refinement_moves_thresholds_and_never_worsens():
    r = default_thresholds(V, N_OPS)
    shifted = r + np.r_[0, np.full(N_OPS - 1, 0.35 * r[1])]    # off the default grid
    y = classical(shifted).evaluate(V)
    qp = fit_hysteresis(measurement(y), n_operators=N_OPS, joint=False)
    joint = fit_hysteresis(measurement(y), n_operators=N_OPS, joint=True)
    assert joint.train_rms_pct < 0.5 * qp.train_rms_pct
    assert not np.array_equal(joint.model.thresholds, qp.model.thresholds)
    assert joint.solver == "daqp+ipopt" and joint.solver_status == "Solve_Succeeded"
    # exact data on the default grid: nothing to gain, the QP result is kept
    exact = fit_hysteresis(measurement(classical().evaluate(V)), n_operators=N_OPS)
    np.testing.assert_allclose(exact.model.weights, W, atol=1e-6)
    assert any("did not improve" in note for note in exact.notes)


def test_asymmetric_fit_beats_classical_on_asymmetric_data():
    true = PrandtlIshlinskii(default_thresholds(V, N_OPS), W, [2.5, 4.0], [0.3, -0.2], offset=0.3)
    data = measurement(true.evaluate(V))
    asym = fit_hysteresis(data, kind="asymmetric", n_operators=N_OPS, n_deadzones=4)
    plain = fit_hysteresis(data, kind="classical", n_operators=N_OPS, joint=False)
    assert asym.model.kind == "asymmetric"
    assert asym.train_rms_pct < 0.2 < plain.train_rms_pct
    asym.model.check_invertible()
    # the forward dead-zone converted from the equation-error fit reproduces it (checked
    # inside); here: the inverse round trip of the identified model
    y = asym.model.evaluate(V)
    np.testing.assert_allclose(asym.model.evaluate(asym.model.invert(y, v0=V[0])), y, atol=1e-9)


def test_rate_dependent_fit_recovers_the_rate_gain():
    t = np.arange(6000) / FS
    v = 2 + np.sin(2 * np.pi * (0.5 * t + 0.6 * t ** 2))       # chirp, 0.5 to 7.7 Hz
    true = PrandtlIshlinskii(default_thresholds(v, N_OPS), W, offset=0.3, rate_gain_s_per_V=0.01,
                             rate_max_V_per_s=60.0, rate_time_constant_s=5e-3)
    res = fit_hysteresis(measurement(true.evaluate(v, dt=1 / FS), v), kind="rate-dependent",
                         n_operators=N_OPS, n_deadzones=0, joint=False)
    assert res.model.rate_gain_s_per_V == pytest.approx(0.01, rel=1e-3)
    np.testing.assert_allclose(res.model.weights, W, atol=1e-3)
    assert res.train_rms_pct < 1e-3


def test_result_is_strict_json_and_validates_options():
    y = classical().evaluate(V)
    train, holdout = measurement(y).split(0.25)
    res = fit_hysteresis(train, holdout, n_operators=N_OPS, joint=False)
    d = fileio.loads_json(fileio.dumps_json(res.to_dict()))
    assert PrandtlIshlinskii.from_dict(d["model"]) == res.model
    assert d["holdout_rms_pct"] == res.holdout_rms_pct < 1.0    # starts mid-cycle: not exact
    assert d["n_holdout"] == 1000 and d["n_train"] == 3000
    alone = fit_hysteresis(train, n_operators=N_OPS, joint=False).to_dict()
    assert alone["holdout_rms_pct"] is None and alone["n_holdout"] == 0
    for bad in (dict(kind="preisach"), dict(n_operators=0), dict(initial_history="cold"),
                dict(lag_samples=-1), dict(warmup_s=float("nan")), dict(warmup_s="soon"),
                dict(kind="asymmetric", n_deadzones=0), dict(holdout_state="later"),
                dict(rate_time_constant_s=0.0), dict(min_slope=-1.0)):
        with pytest.raises(ConfigError):
            fit_hysteresis(train, joint=False, **bad)
    # a holdout that does not follow the training record cannot continue its state
    with pytest.raises(DataError, match="follows the training"):
        fit_hysteresis(train, train, joint=False, holdout_state="continue")


# ---------------------------------------------------------------- real data (DBO)
@pytest.fixture(scope="module")
def dbo_fits(dbo_dir):
    train, holdout = dbo_split(load_dbo(dbo_dir)["model"])
    return {kind: fit_hysteresis(train, holdout, kind=kind, lag_samples=None)
            for kind in ("classical", "asymmetric")}


def test_dbo_asymmetric_model_validates_on_held_out_cycles(dbo_fits):
    asym, plain = dbo_fits["asymmetric"], dbo_fits["classical"]
    print({k: (r.holdout_rms_pct, r.holdout_max_pct, r.lag_samples) for k, r in dbo_fits.items()})
    assert asym.holdout_rms_pct <= 1.0
    assert asym.holdout_max_pct <= 3.0
    assert asym.holdout_rms_pct <= plain.holdout_rms_pct
    assert asym.n_holdout > 3800
    asym.model.check_invertible()
    # the README: a lag of one or two fits better than none; the estimate lies inside the
    # searched range, not at its edge
    assert 1 <= asym.lag_samples < asym.lags_searched[1]
    assert plain.lag_samples < plain.lags_searched[1]


# ---------------------------------------------------------------- the records of a result
def test_result_holds_exactly_the_records_it_was_fitted_and_validated_on():
    y = classical().evaluate(V)
    lagged = np.concatenate([[y[0]] * 2, y[:-2]])
    train, holdout = measurement(lagged).split(0.25)
    res = fit_hysteresis(train, holdout, n_operators=N_OPS, lag_samples=None, warmup_s=0.1,
                         holdout_state="continue", joint=False)
    assert res.lag_samples == 2
    warm = 100                                          # 0.1 s at 1 kHz
    assert len(res.train) == res.n_train == len(train) - 2 - warm
    np.testing.assert_array_equal(res.train.output, train.output[2 + warm:])
    np.testing.assert_array_equal(res.train.input, train.input[warm:len(train) - 2])
    np.testing.assert_array_equal(res.train.time_s, train.time_s[2 + warm:])
    assert res.excluded == ({"part": "train", "start_row": 0, "stop_row": 2 + warm,
                             "start_s": 0.0, "stop_s": train.time_s[2 + warm],
                             "reason": "warm-up of 0.1 s requested"},)
    # the figures are those of the stored records and states
    for part, rms in (("train", res.train_rms_pct), ("holdout", res.holdout_rms_pct)):
        rec = getattr(res, part)
        e = res.prediction(part) - rec.output
        assert 100 * np.sqrt(np.mean(e ** 2)) / np.ptp(rec.output) == pytest.approx(rms, rel=1e-12)
    # the continued holdout is the model run over the whole record
    assert res.holdout_initial_history == "continued" and len(res.holdout) == len(holdout)
    whole = res.model.evaluate(V[:-2], history=res.initial_history)
    np.testing.assert_allclose(res.prediction("holdout"), whole[len(train) - 2:], atol=1e-12)
    with pytest.raises(ConfigError):
        fit_hysteresis(train, n_operators=N_OPS, joint=False).prediction("holdout")


def test_lag_search_widens_until_the_estimate_is_inside_it():
    y = classical().evaluate(V)
    lagged = np.concatenate([[y[0]] * 11, y[:-11]])   # beyond the first range 0..7
    res = fit_hysteresis(measurement(lagged), n_operators=N_OPS, lag_samples=None, joint=False)
    assert res.lag_samples == 11
    assert res.lags_searched == (0, 15)
    assert res.train_rms_pct < 1e-6
    assert not any("edge" in note for note in res.notes)


# ---------------------------------------------------------------- start-up transients
FS_S = 200.0
T_S = np.arange(4000) / FS_S
V_S = 1.8 * (1 - np.cos(2 * np.pi * T_S))          # 1 Hz, 0..3.6, from 0 (demagnetised)
TRUE_S = PrandtlIshlinskii(default_thresholds(V_S, N_OPS), 10 * W, [6.0, 12.0], [0.3, -0.2],
                           offset=-119.0)
TAU_S, NOISE = 0.02, 0.002                          # settling time constant; noise / range
LAG_S = 2


def synthetic_record(settling=0.0, first_cycle=0.0, seed=0):
    """The known model from the demagnetised state (its first rising stroke is the virgin
    curve), sensor lag 2 samples, noise 0.2 % of the range; optionally a sensor settling
    ``settling * range * exp(-t / TAU_S)`` and a first cycle off the model by up to
    ``first_cycle * range`` (a virgin curve the model cannot follow)."""
    y = TRUE_S.evaluate(V_S, history="virgin")
    y = np.concatenate([[y[0]] * LAG_S, y[:-LAG_S]])
    span = np.ptp(y)
    y = y + NOISE * span * np.random.default_rng(seed).standard_normal(len(y))
    y = y - settling * span * np.exp(-T_S / TAU_S)
    y = y + first_cycle * span * np.where(T_S < 1.0, np.sin(np.pi * T_S) ** 2, 0.0)
    return Measurement(T_S, V_S, y, FS_S, "synthetic", "v", "y"), span


def test_detector_excludes_a_sensor_settling_and_fits_the_virgin_curve():
    meas, span = synthetic_record(settling=0.2)
    res = fit_hysteresis(meas, kind="asymmetric", n_operators=N_OPS, n_deadzones=2,
                         lag_samples=None, warmup_s="auto", joint=False)
    assert res.lag_samples == LAG_S
    (ex,) = res.excluded
    # the settling exceeds 10 noise sigmas until TAU ln(20) and 1 sigma until TAU ln(100)
    assert TAU_S * np.log(20) <= ex["stop_s"] <= TAU_S * np.log(100)
    assert ex["start_row"] == 0 and "start-up transient" in ex["reason"]
    assert any("left out of the fit" in note for note in res.notes)
    # the virgin first cycle stays in and is fitted from the demagnetised state
    assert res.initial_history in ("virgin", "relaxed")      # the same state at v = 0
    assert res.train_rms_pct == pytest.approx(100 * NOISE, rel=0.1)
    first_cycle = res.train.time_s < 1.0
    e = res.prediction("train") - res.train.output
    assert np.max(np.abs(e[first_cycle])) < 5 * NOISE * span
    # without the detection the settling dominates the max
    plain = fit_hysteresis(meas, kind="asymmetric", n_operators=N_OPS, n_deadzones=2,
                           lag_samples=LAG_S, joint=False)
    assert plain.train_max_pct > 5 and res.train_max_pct < 1.5


def test_detector_excludes_a_first_cycle_the_model_cannot_follow():
    meas, span = synthetic_record(settling=0.2, first_cycle=0.15)
    res = fit_hysteresis(meas, kind="asymmetric", n_operators=N_OPS, n_deadzones=2,
                         lag_samples=None, warmup_s="auto", joint=False)
    (ex,) = res.excluded
    # the deviation exceeds 5 noise sigmas (1 % of the range) until about 0.93 s
    assert 0.85 <= ex["stop_s"] <= 1.0
    e = res.prediction("train") - res.train.output       # the rest is fitted to the noise
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(NOISE * span, rel=0.1)


def test_detector_excludes_nothing_from_a_clean_record():
    meas, _ = synthetic_record()
    res = fit_hysteresis(meas, kind="asymmetric", n_operators=N_OPS, n_deadzones=2,
                         lag_samples=None, warmup_s="auto", joint=False)
    assert res.excluded == () and res.n_train == len(meas) - LAG_S
    assert any("no start-up transient" in note for note in res.notes)


# ---------------------------------------------------------------- axes coupling (identify_coupling_on_stage)
COUPLING_STAGE = Path(__file__).parent / "stages" / "small_noisy.toml"

#: Where the coupling curves are compared: the other axis within +-3 um of small_noisy's 10 um travel, which
#: its sweep over the identification span covers (-3.1..3.3 um).
COUPLING_SWEPT_UM = 3.0

#: How far the identified coupling curve may be from the stage's there (um): a tenth of small_noisy's 20 nm
#: noise RMS, about 7 standard errors of the linear fit (20 nm of white noise on 16 000 samples of the
#: sweep: 0.0003 um at 3 um).  The old fit, anchored on the record's first noisy sample, was 0.028 um off
#: (x, seed 30), 0.0053 um (y, seed 31) and 0.036 um (x, seed 3).
COUPLING_CURVE_TOL_UM = 0.002


def _coupling_curve_error_um(stage, axis, coefficients):
    x = np.linspace(-COUPLING_SWEPT_UM, COUPLING_SWEPT_UM, 121)
    s = x / stage.travel_um
    fitted = stage.travel_um * sum(a * s ** (p + 1) for p, a in enumerate(coefficients))
    return float(np.max(np.abs(fitted - stage.coupling_um(axis, x))))


@pytest.fixture(scope="module")
def noisy_stage():
    from piezodesign.io.config import load_stage
    return load_stage(COUPLING_STAGE)


@pytest.mark.parametrize("axis, seed", [(0, 30), (1, 31), (0, 3)])
def test_a_linear_coupling_under_noise_is_identified_linear(noisy_stage, axis, seed):
    """small_noisy (linear coupling 0.01, 20 nm noise; seeds 30 and 31 are the design's, 3 gave the old fit's
    largest quadratic term, 0.026): the quadratic term is not supported and dropped, and the curve is the
    stage's to within :data:`COUPLING_CURVE_TOL_UM`; the fit residual is the noise."""
    from piezodesign.study.experiments import identify_coupling_on_stage
    assert noisy_stage.coupling[axis] == (0.01,)
    coef, rms_um = identify_coupling_on_stage(noisy_stage, axis, seed=seed)
    assert len(coef) == 2 and coef[1] == 0.0, coef
    assert _coupling_curve_error_um(noisy_stage, axis, coef) < COUPLING_CURVE_TOL_UM, coef
    assert rms_um == pytest.approx(noisy_stage.noise_rms_um, rel=0.05)


def test_a_quadratic_coupling_under_noise_keeps_its_quadratic_term(noisy_stage):
    """The same stage with a quadratic term half the linear one (0.0045 um at 3 um, under the noise RMS, yet
    about 8 standard errors on the record): the order test keeps it, and the curve is the stage's to within
    :data:`COUPLING_CURVE_TOL_UM`, which a linear fit of the same record misses."""
    import dataclasses
    from piezodesign.study.experiments import identify_coupling_on_stage
    stage = dataclasses.replace(noisy_stage, coupling=((0.01, 0.005), (0.01, 0.005)))
    coef, _ = identify_coupling_on_stage(stage, 0, seed=30)
    assert coef[1] != 0.0 and coef[1] == pytest.approx(0.005, abs=0.002), coef
    assert _coupling_curve_error_um(stage, 0, coef) < COUPLING_CURVE_TOL_UM, coef
    lin, _ = identify_coupling_on_stage(stage, 0, order=1, seed=30)
    assert len(lin) == 1 and _coupling_curve_error_um(stage, 0, lin) > COUPLING_CURVE_TOL_UM, lin

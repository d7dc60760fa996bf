"""Identification: the weight QP, the model fits, their checks, and real DBO data."""

import numpy as np
import pytest
from scipy.optimize import nnls

from piezodesign.io import files as fileio
from piezodesign.io.data import Measurement, load_dbo
from piezodesign.errors import DataError, IdentificationError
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
    with pytest.raises(DataError, match="solver"):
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
                dict(lag_samples=-1), dict(warmup_s=float("nan")), dict(kind="asymmetric",
                                                                      n_deadzones=0)):
        with pytest.raises(DataError):
            fit_hysteresis(train, joint=False, **bad)


# ---------------------------------------------------------------- real data (DBO)
@pytest.fixture(scope="module")
def dbo_fits(dbo_dir):
    data = load_dbo(dbo_dir)["model"]
    # rows 11..4150 (1-based): after the ten-row start-up transient, ~20.7 cycles;
    # rows 4151..8027: ~19.4 cycles never fitted, starting at an input minimum.
    train, holdout = data.slice(10, 4150), data.slice(4150, len(data))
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
    assert asym.lag_samples in (1, 2, 3)       # the README: a lag of one or two fits better

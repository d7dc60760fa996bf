"""Identification of Prandtl–Ishlinskii hysteresis models from measured input/output data.

:func:`fit_hysteresis` fits a :class:`~piezodesign.hysteresis.model.PrandtlIshlinskii` model in
two stages:

1. **Weight QP.**  With the play thresholds fixed, the output is linear in the weights,
   so the fit is a least-squares problem with linear constraints (the loading-curve
   slopes must stay positive for the analytic inverse to exist).  :func:`fit_weights_qp`
   solves it in Gram form with a casadi conic solver.  The asymmetric (dead-zone) model
   is made linear in its parameters by the equation-error form: the play sum is fitted
   to an *inverse* dead-zone curve of the measured output, which is then converted to
   the forward dead-zone in closed form.
2. **Joint refinement** (``joint=True``).  Thresholds, weights, dead-zone thresholds
   and weights and the offset together, as an output-error NLP solved with ipopt,
   warm-started from the QP.  The play outputs are continuous and piecewise affine in
   the thresholds, and the dead-zones piecewise linear in their arguments; each NLP
   holds the switching pattern (which operators are clamped at which sample, which
   dead-zones are active) fixed at the current point, where it is exact, and a trust
   region on the step keeps it honest.  The candidate is then evaluated with the true
   model and accepted only if the training fit improves; the pattern is re-derived and
   the step repeated.

Everything is fitted in normalised units (input divided by its training range, output
shifted and divided by its training range) and converted back, so the solvers see
well-scaled numbers.  All errors are reported in percent of the output range of the
data set they are measured on.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numba import njit
from scipy.optimize import minimize_scalar
from scipy.signal import lfilter

from piezodesign.errors import DataError, IdentificationError
from piezodesign.hysteresis.model import INITIAL_HISTORIES, PrandtlIshlinskii, play_bank

__all__ = ["KINDS", "QP_SOLVERS", "WeightFit", "IdentificationResult", "fit_weights_qp",
           "fit_hysteresis", "model_error", "default_thresholds"]

KINDS = ("classical", "asymmetric", "rate-dependent")

#: Conic solvers shipped in the casadi wheel, with (plugin options, solver options) that
#: keep them quiet and accurate.  daqp (dual active set) is the default: fastest here and
#: exact to about 1e-11.  qpoases prints a copyright banner on C stdout at every solve
#: (whatever its printLevel), so do not use it where stdout carries data.
QP_SOLVERS = {
    "daqp": ({}, {"primal_tol": 1e-10}),
    "qpoases": ({"printLevel": "none"}, {}),
    "highs": ({}, {"output_flag": False}),
    "osqp": ({}, {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000,
                  "polish": True}),
    "proxqp": ({}, {"eps_abs": 1e-12}),
}
_DAQP_EXIT = {2: "soft optimal", 1: "optimal", -1: "infeasible", -2: "cycling",
              -3: "unbounded", -4: "iteration limit", -5: "nonconvex",
              -6: "overdetermined initial active set"}
_IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# each NLP is re-linearised afterwards, so a moderate tolerance suffices
_IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "max_iter": 1000, "tol": 1e-6,
                  "mu_strategy": "adaptive"}
_LAG_CANDIDATES = range(4)
_GAP = 1e-3          # smallest spacing of thresholds, normalised units
_TRUST0 = 0.03       # first trust-region radius of the joint refinement, normalised units
_MAX_OUTER = 8       # outer (re-linearisation) steps of the joint refinement
_RATE_SEARCH = (-0.5, 2.0)  # range of a * rate_max searched for rate-dependent models
_EXACT = 1e-20       # relative mean-square error below which a fit is exact to rounding


# ---------------------------------------------------------------- the weight QP
@dataclass(frozen=True)
class WeightFit:
    """Solution of :func:`fit_weights_qp`.

    Attributes
    ----------
    coefficients : ndarray
        One per regressor column (play weights, then dead-zone coefficients).
    offset : float
        The free offset.
    solver, status : str
        Conic solver and its return status.
    solve_s : float
        Wall time of building and solving the QP (Gram products included).
    """

    coefficients: np.ndarray
    offset: float
    solver: str
    status: str
    solve_s: float


def fit_weights_qp(Phi, y, *, n_deadzones=0, min_slope=1e-6, min_deadzone_slope=0.05,
                   rate_factors=(1.0,), solver="daqp"):
    """Least-squares weights of fixed regressors, constrained to an invertible model.

    Solves ``min ||Phi x + c - y||^2`` over ``x`` and a free offset ``c`` as a QP in Gram
    form (``H = A'A/N``, ``f = A'y/N`` with ``A = [Phi, 1]``) through casadi
    ``Opti('conic')``.

    Parameters
    ----------
    Phi : array_like, shape (N, p)
        Regressors.  The first ``p - n_deadzones`` columns are play-operator outputs, the
        first of them the linear term; their coefficients ``w`` are constrained to
        loading slopes ``f s_i - (f - 1) s_{n-1} >= min_slope`` (``s_i = w_0 + ... + w_i``) for every ``f`` in
        `rate_factors`.  The last `n_deadzones` columns are dead-zone regressors whose
        coefficients ``g`` give curve slopes ``1 + g_1 + ... + g_k`` constrained to
        ``[min_deadzone_slope, 1 / min_deadzone_slope]`` (so both the curve and its
        inverse have slopes of at least `min_deadzone_slope`).
    y : array_like, shape (N,)
    n_deadzones : int
    min_slope : float
        Smallest loading slope, output units per input unit of `Phi`; positive.
    min_deadzone_slope : float
        Positive.  Above 1 the slope interval is empty: the solver reports infeasibility.
    rate_factors : sequence of float
        Weight factors ``1 + a |rate|`` at which the loading slopes are constrained
        (the extremes of the rate range suffice: the slopes are linear in the factor).
    solver : str
        One of :data:`QP_SOLVERS`.

    Returns
    -------
    WeightFit

    Raises
    ------
    DataError
        If `Phi` or `y` have bad shapes or non-finite values (some solvers report
        success on NaN data, so they are rejected before solving).
    IdentificationError
        If the solver fails, reports infeasibility, or returns a non-finite point or
        one that violates the constraints; ``status`` holds the solver's status.
    """
    t0 = time.perf_counter()
    Phi = np.asarray(Phi, dtype=float)
    y = np.asarray(y, dtype=float)
    if Phi.ndim != 2 or y.ndim != 1 or Phi.shape[0] != y.shape[0]:
        raise DataError(f"Phi must be (N, p) and y (N,), got shapes {Phi.shape} and {y.shape}")
    N, p = Phi.shape
    n_play = p - n_deadzones
    if not (isinstance(n_deadzones, int) and 0 <= n_deadzones < p):
        raise DataError(f"n_deadzones must be an int in [0, {p - 1}], got {n_deadzones!r}")
    if N <= p + 1:
        raise DataError(f"{N} samples cannot determine {p + 1} coefficients")
    for name, a in (("Phi", Phi), ("y", y)):
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            raise DataError(f"{name} holds {len(bad)} non-finite values, the first at index "
                            f"{tuple(int(i) for i in bad[0])}")
    factors = np.atleast_1d(np.asarray(rate_factors, dtype=float))
    for name, val in (("min_slope", min_slope), ("min_deadzone_slope", min_deadzone_slope)):
        if not (math.isfinite(val) and val > 0):
            raise DataError(f"{name} must be positive and finite, got {val!r}")
    if factors.size == 0 or not np.all(np.isfinite(factors) & (factors > 0)):
        raise DataError(f"rate_factors must be positive and finite, got {factors.tolist()}")
    if solver not in QP_SOLVERS:
        raise DataError(f"solver must be one of {sorted(QP_SOLVERS)}, got {solver!r}")

    A = np.column_stack([Phi, np.ones(N)])
    H = A.T @ A / N
    f = A.T @ y / N
    L = _slope_matrix(n_play, factors)
    T = np.tril(np.ones((n_deadzones, n_deadzones)))

    opti = ca.Opti("conic")
    x = opti.variable(p + 1)
    opti.minimize(0.5 * ca.bilin(ca.DM(H), x, x) - ca.dot(ca.DM(f), x))
    opti.subject_to(ca.mtimes(ca.DM(L), x[:n_play]) >= min_slope)
    if n_deadzones:
        g = x[n_play:p]
        opti.subject_to(ca.mtimes(ca.DM(T), g) >= min_deadzone_slope - 1.0)
        opti.subject_to(ca.mtimes(ca.DM(T), g) <= 1.0 / min_deadzone_slope - 1.0)
    plugin_options, solver_options = QP_SOLVERS[solver]
    opti.solver(solver, {"print_time": False, "error_on_fail": False, **plugin_options},
                solver_options)
    sol, status = _solve(opti, solver)
    xs = np.atleast_1d(np.asarray(sol.value(x), dtype=float))

    if not np.all(np.isfinite(xs)):
        raise IdentificationError(f"QP solver {solver} returned a non-finite point "
                                  f"(status {status})", status=status)
    tol = 1e-6  # relative to the bounds: the slopes stay positive with a margin
    violation = max(np.max(min_slope - L @ xs[:n_play]) / min_slope,
                    np.max(min_deadzone_slope - 1.0 - T @ xs[n_play:p], initial=-1.0),
                    np.max(T @ xs[n_play:p] - 1.0 / min_deadzone_slope + 1.0, initial=-1.0))
    if violation > tol:
        raise IdentificationError(f"QP solver {solver} returned a point that violates the "
                                  f"slope constraints by {violation:.3g} (status {status})",
                                  status=status)
    return WeightFit(coefficients=xs[:p], offset=float(xs[p]), solver=solver, status=status,
                     solve_s=time.perf_counter() - t0)


def _slope_matrix(n, factors):
    """Rows giving the loading slopes ``w_0 + f sum_{1<=j<=i} w_j - (f - 1) sum_{j>=1} w_j``."""
    rows = []
    for fct in factors:
        L = np.tril(np.full((n, n), fct)) - (fct - 1.0)
        L[:, 0] = 1.0
        rows.append(L)
    return np.vstack(rows)


def _solve(opti, solver):
    """Solve an Opti problem; return (solution, status) or raise IdentificationError."""
    try:
        sol = opti.solve()
        stats = sol.stats()
    except RuntimeError as exc:
        try:
            stats = opti.stats()
        except RuntimeError:
            status = str(exc).strip().splitlines()[-1]
            raise IdentificationError(f"{solver} failed: {status}", status=status) from None
        status = _status_text(solver, stats)
        raise IdentificationError(f"{solver} failed: status {status}", status=status) from None
    status = _status_text(solver, stats)
    ok = stats["return_status"] in _IPOPT_OK if solver == "ipopt" else stats.get("success")
    if not ok:
        raise IdentificationError(f"{solver} failed: status {status}", status=status)
    return sol, status


def _status_text(solver, stats):
    status = stats.get("return_status")
    if solver == "daqp" and status in _DAQP_EXIT:
        return f"{status} ({_DAQP_EXIT[status]})"
    return str(status)


# ---------------------------------------------------------------- errors
def model_error(model, measurement, lag_samples=0, initial_history="relaxed", *,
                warmup_samples=0):
    """Output error of a model on a measurement.

    The model is driven by ``input[:N - lag]`` and compared with ``output[lag:]`` (the
    sensor responds `lag_samples` samples after the input), starting from
    ``model.initial_state(input[0], initial_history)``.

    Parameters
    ----------
    model : PrandtlIshlinskii
    measurement : Measurement
    lag_samples : int
    initial_history : str
        One of :data:`~piezodesign.hysteresis.model.INITIAL_HISTORIES`.
    warmup_samples : int
        Leading samples of the residual left out of the figures.

    Returns
    -------
    rms_pct, max_pct : float
        RMS and largest absolute error in percent of the range of the compared output.
    residual : ndarray, shape (N - lag,)
        Model minus measurement, warm-up samples included.
    """
    v, y = _aligned(measurement, lag_samples)
    if not 0 <= warmup_samples < len(y) - 1:
        raise DataError(f"{measurement.source}: warm-up of {warmup_samples} samples leaves "
                        f"nothing of {len(y)} to compare")
    residual = model.evaluate(v, dt=1.0 / measurement.sample_rate_Hz,
                              history=initial_history) - y
    e = residual[warmup_samples:]
    span = np.ptp(y[warmup_samples:])
    if span == 0:
        raise DataError(f"{measurement.source}: output is constant over the compared samples")
    return (100 * float(np.sqrt(np.mean(e ** 2))) / span,
            100 * float(np.max(np.abs(e))) / span, residual)


def _aligned(measurement, lag):
    n = len(measurement.input)
    if not (isinstance(lag, (int, np.integer)) and 0 <= lag < n // 2):
        raise DataError(f"{measurement.source}: lag_samples must be an int in "
                        f"[0, {n // 2 - 1}], got {lag!r}")
    return (np.ascontiguousarray(measurement.input[:n - lag], dtype=float),
            np.ascontiguousarray(measurement.output[lag:], dtype=float))


# ---------------------------------------------------------------- results
@dataclass(frozen=True)
class IdentificationResult:
    """An identified model and how well it fits.

    Attributes
    ----------
    model : PrandtlIshlinskii
    solver : str
        Solvers used, e.g. ``"daqp+ipopt"``.
    solver_status : str
        Status of the solve that produced `model`.
    solve_s : float
        Wall time of all QP and NLP solves, seconds.
    lag_samples : int
        Samples between an input and the sensor's response to it.
    initial_history : str
        Initial state history used on the training data.
    train_rms_pct, train_max_pct : float
        Training output error, % of the training output range.
    holdout_rms_pct, holdout_max_pct : float or None
        The same on the holdout data (None without holdout).
    n_train, n_holdout : int
        Samples compared (after lag and warm-up); ``n_holdout`` is 0 without holdout.
    notes : tuple of str
        What was chosen and why, in words.
    """

    model: PrandtlIshlinskii
    solver: str
    solver_status: str
    solve_s: float
    lag_samples: int
    initial_history: str
    train_rms_pct: float
    train_max_pct: float
    holdout_rms_pct: float | None
    holdout_max_pct: float | None
    n_train: int
    n_holdout: int
    notes: tuple = ()

    def to_dict(self):
        """Plain-Python description (strict-JSON friendly)."""
        return {
            "model": self.model.to_dict(),
            "solver": self.solver,
            "solver_status": self.solver_status,
            "solve_s": self.solve_s,
            "lag_samples": self.lag_samples,
            "initial_history": self.initial_history,
            "train_rms_pct": self.train_rms_pct,
            "train_max_pct": self.train_max_pct,
            "holdout_rms_pct": self.holdout_rms_pct,
            "holdout_max_pct": self.holdout_max_pct,
            "n_train": self.n_train,
            "n_holdout": self.n_holdout,
            "notes": list(self.notes),
        }


# ---------------------------------------------------------------- fitting
def default_thresholds(v, n_operators):
    """Thresholds ``r_i = i/n * (max v - min v) / 2``, ``i = 0..n-1``.

    Evenly spread below half the input range, so that every operator switches within
    a full-range cycle; ``r_0 = 0`` is the linear term.
    """
    return np.arange(n_operators) / n_operators * np.ptp(v) / 2


@dataclass(frozen=True)
class _Problem:
    """One training set at one lag and initial history, with its fixed fit settings."""

    train: object          # the Measurement
    lag: int
    history: str
    dt: float
    warm: int              # leading samples left out of the residual
    V: float               # input scale (training input range)
    y_lo: float            # output shift and scale (training output minimum and range)
    Y: float
    n_deadzones: int
    min_slope_n: float     # smallest loading slope, normalised units
    min_deadzone_slope: float
    solver: str

    def __post_init__(self):
        v, y = _aligned(self.train, self.lag)
        object.__setattr__(self, "v", v)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "yn", (y - self.y_lo) / self.Y)

    def error(self, model):
        """Training (rms_pct, max_pct) of a model."""
        return model_error(model, self.train, self.lag, self.history,
                           warmup_samples=self.warm)[:2]


@dataclass(frozen=True)
class _Rate:
    a: float = 0.0              # rate gain, s/V
    rate_max: float = math.inf  # V/s
    tau: float = 1e-3           # s

    def factors(self, v, dt):
        """Weight factor ``1 + a min(|rho_{k-1}|, rate_max)`` per sample, as the kernel has it."""
        if self.a == 0.0:
            return np.ones(len(v))
        rho = _filtered_rate(v, dt, self.tau)
        prev = np.concatenate([[0.0], np.abs(rho[:-1])])
        return 1.0 + self.a * np.minimum(prev, self.rate_max)

    def extremes(self):
        return (1.0,) if self.a == 0.0 else (1.0, 1.0 + self.a * self.rate_max)


def _filtered_rate(v, dt, tau):
    """The low-pass filtered input rate of the model kernel after each sample."""
    u = np.diff(v, prepend=v[0]) / dt
    alpha = dt / (tau + dt)
    return lfilter([alpha], [1.0, alpha - 1.0], u)


def fit_hysteresis(train, holdout=None, *, kind="classical", n_operators=10, n_deadzones=4,
                   lag_samples=0, initial_history="auto", joint=True, warmup_s=0.0,
                   min_slope=None, min_deadzone_slope=0.05, rate_time_constant_s=5e-3,
                   solver="daqp"):
    """Identify a Prandtl–Ishlinskii model from a measurement.

    Parameters
    ----------
    train : Measurement
        Training data (input command, sensor output, constant sample rate).
    holdout : Measurement, optional
        Validation data the fit never sees; its figures are reported.
    kind : {"classical", "asymmetric", "rate-dependent"}
        Classical: play operators only.  Asymmetric: play operators followed by
        `n_deadzones` one-sided dead-zones.  Rate-dependent: the asymmetric structure
        (or classical with ``n_deadzones=0``) with weights scaled by
        ``1 + a |filtered rate|``; ``a`` is found by a bounded 1-D search over
        ``a * rate_max`` in [-0.5, 2] with the QP inside, ``rate_max`` being the largest
        filtered rate of the training input and the filter time constant fixed.
    n_operators : int
        Play operators including the linear term; thresholds from
        :func:`default_thresholds` of the training input.
    n_deadzones : int
        Dead-zones of the asymmetric and rate-dependent models.  The equation-error QP
        places the inverse dead-zone thresholds at ``k/(m+1)`` of the training output
        range, ``k = 1..m``, so that the curve has slope 1 below the first one.
    lag_samples : int or None
        Output sample ``k`` responds to input sample ``k - lag``.  None: try 0..3 and
        keep the best training fit.
    initial_history : str
        One of :data:`~piezodesign.hysteresis.model.INITIAL_HISTORIES`, or ``"auto"``: try
        each on the training data and keep the best; the holdout's initial state is
        then estimated the same way (a state, not a parameter, as in the usual
        validation practice) and named in `notes`.
    joint : bool
        Refine thresholds, weights, dead-zones and offset jointly (ipopt, output error);
        kept only if the training fit improves.
    warmup_s : float
        Leading seconds of every data set left out of the residual and the figures.
    min_slope : float, optional
        Smallest loading-curve slope, output units per input unit; default 1e-3 times
        the training output range over the input range.
    min_deadzone_slope : float
        Smallest slope of the dead-zone curve and of its inverse.
    rate_time_constant_s : float
        Time constant of the rate filter of rate-dependent models.
    solver : str
        Conic solver for the weight QP, one of :data:`QP_SOLVERS`.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    DataError
        For unusable data or options.
    IdentificationError
        If a solver fails (its status is attached).

    Notes
    -----
    The equation-error form of the dead-zone fit is biased (it weights errors by the
    local slope of the inverse dead-zone); the joint output-error refinement removes
    the bias.  What the joint step buys, measured: on synthetic data whose thresholds lie
    off the default grid it cuts the training RMS about sixfold; on the DBO data
    (10 operators, lag 3) only a little: asymmetric training RMS 0.416 -> 0.391 %,
    held-out RMS 0.613 -> 0.606 % and max 1.47 -> 1.42 %; classical 0.750 -> 0.744 %
    and 0.896 -> 0.890 %.  The notes of each result report its own figures.  The NLP
    takes tenths of a second at 10 operators and several seconds at 40.
    """
    if kind not in KINDS:
        raise DataError(f"kind must be one of {KINDS}, got {kind!r}")
    if not (isinstance(n_operators, int) and n_operators >= 1):
        raise DataError(f"n_operators must be an int >= 1, got {n_operators!r}")
    m = 0 if kind == "classical" else n_deadzones
    if not (isinstance(m, int) and m >= (1 if kind == "asymmetric" else 0)):
        raise DataError(f"n_deadzones must be an int >= 1 for the asymmetric model "
                        f"(>= 0 for rate-dependent), got {n_deadzones!r}")
    if initial_history != "auto" and initial_history not in INITIAL_HISTORIES:
        raise DataError(f"initial_history must be 'auto' or one of {INITIAL_HISTORIES}, "
                        f"got {initial_history!r}")
    if not (math.isfinite(warmup_s) and warmup_s >= 0):
        raise DataError(f"warmup_s must be finite and >= 0, got {warmup_s!r}")
    if not (math.isfinite(rate_time_constant_s) and rate_time_constant_s > 0):
        raise DataError(f"rate_time_constant_s must be positive, got {rate_time_constant_s!r}")
    _check_measurement(train, "train")
    if holdout is not None:
        _check_measurement(holdout, "holdout")
    lags = _LAG_CANDIDATES if lag_samples is None else [lag_samples]
    histories = INITIAL_HISTORIES if initial_history == "auto" else [initial_history]

    dt = 1.0 / train.sample_rate_Hz
    warm = int(round(warmup_s * train.sample_rate_Hz))
    V, Y = float(np.ptp(train.input)), float(np.ptp(train.output))
    if min_slope is None:
        min_slope = 1e-3 * Y / V
    if not (math.isfinite(min_slope) and min_slope > 0):
        raise DataError(f"min_slope must be positive and finite, got {min_slope!r}")
    r = default_thresholds(train.input, n_operators)
    base = dict(dt=dt, warm=warm, V=V, y_lo=float(np.min(train.output)), Y=Y, n_deadzones=m,
                min_slope_n=min_slope * V / Y, min_deadzone_slope=min_deadzone_slope,
                solver=solver)
    min_len = warm + 10 * (n_operators + m + 1)
    if len(train.input) - max(lags) < min_len:
        raise DataError(f"{train.source}: {len(train.input)} samples are too few for "
                        f"{n_operators} operators and {m} dead-zones (need about {min_len} "
                        f"after lag and warm-up)")

    solve_s = 0.0
    best = None
    for lag in lags:
        for history in histories:
            prob = _Problem(train=train, lag=lag, history=history, **base)
            if kind == "rate-dependent":
                model, status, rate, t = _search_rate(prob, r, rate_time_constant_s)
            else:
                rate = _Rate(tau=rate_time_constant_s)
                model, status, t = _fit_qp(prob, r, rate)
            solve_s += t
            rms = prob.error(model)[0]
            if best is None or rms < best[0]:
                best = (rms, lag, prob, model, status, rate)
    rms, lag, prob, model, status, rate = best
    notes = []
    if lag_samples is None:
        notes.append(f"lag {lag} samples chosen from 0..3 by the training fit")
    if initial_history == "auto":
        notes.append(f"training initial history {prob.history!r} chosen by the training fit")
    if kind == "rate-dependent":
        notes.append(f"rate gain a = {rate.a:.4g} s/V (a * rate_max = "
                     f"{rate.a * rate.rate_max:.3g}) by 1-D search")
    solver_name = solver
    if joint:
        qp_rms = rms
        refined, nlp_status, steps, t = _refine(prob, model, rate)
        solve_s += t
        solver_name = f"{solver}+ipopt"
        new_rms = prob.error(refined)[0]
        if steps:
            model, status = refined, nlp_status
            notes.append(f"joint refinement of thresholds, weights and dead-zones: training "
                         f"RMS {qp_rms:.4f} % -> {new_rms:.4f} % in {steps} accepted steps")
        else:
            notes.append(f"joint refinement did not improve the training fit "
                         f"(RMS {qp_rms:.4f} %); the QP result is kept")

    train_rms, train_max = prob.error(model)
    h_rms = h_max = None
    n_holdout = 0
    if holdout is not None:
        if holdout.sample_rate_Hz != train.sample_rate_Hz:
            raise DataError(f"{holdout.source}: holdout sampled at {holdout.sample_rate_Hz:g} Hz"
                            f", training at {train.sample_rate_Hz:g} Hz")
        h_warm = int(round(warmup_s * holdout.sample_rate_Hz))
        h_best = min((model_error(model, holdout, lag, h, warmup_samples=h_warm)[:2], h)
                     for h in histories)
        (h_rms, h_max), h_hist = h_best
        n_holdout = len(holdout.input) - lag - h_warm
        if initial_history == "auto":
            notes.append(f"holdout initial history {h_hist!r} estimated from the holdout")
    return IdentificationResult(
        model=model, solver=solver_name, solver_status=status, solve_s=solve_s,
        lag_samples=int(lag), initial_history=prob.history, train_rms_pct=train_rms,
        train_max_pct=train_max, holdout_rms_pct=h_rms, holdout_max_pct=h_max,
        n_train=len(prob.y) - warm, n_holdout=n_holdout, notes=tuple(notes))


def _check_measurement(meas, role):
    for name in ("input", "output", "sample_rate_Hz", "source"):
        if not hasattr(meas, name):
            raise DataError(f"{role}: expected a Measurement, got {type(meas).__name__}")
    v, y = np.asarray(meas.input, dtype=float), np.asarray(meas.output, dtype=float)
    if v.ndim != 1 or v.shape != y.shape:
        raise DataError(f"{meas.source}: input and output must be 1-D of one length")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(y))):
        raise DataError(f"{meas.source}: {role} data holds non-finite values")
    if not (math.isfinite(meas.sample_rate_Hz) and meas.sample_rate_Hz > 0):
        raise DataError(f"{meas.source}: sample rate must be positive, got {meas.sample_rate_Hz!r}")
    if np.ptp(v) == 0 or np.ptp(y) == 0:
        raise DataError(f"{meas.source}: {role} input or output is constant: nothing to fit")


def _initial_play_state(r, v0, history):
    """Initial play states and their derivatives with respect to the thresholds."""
    p = PrandtlIshlinskii(r, np.ones(r.size)).initial_state(v0, history)[:r.size]
    if history == "relaxed":
        s = np.zeros(r.size)
    elif history == "rising":
        s = -np.ones(r.size)
    elif history == "falling":
        s = np.ones(r.size)
    else:  # virgin: clamped from 0 on one side or the other, or at 0
        s = np.where(v0 - r > 0, -1.0, np.where(v0 + r < 0, 1.0, 0.0))
    return p, s


def _to_model(prob, r, wn, cn, dn, gn, rate):
    """Model from normalised parameters (see the module notes)."""
    return PrandtlIshlinskii(
        thresholds=r, weights=np.asarray(wn) * prob.Y / prob.V,
        deadzone_thresholds=np.asarray(dn) * prob.Y, deadzone_weights=gn,
        offset=prob.y_lo + prob.Y * cn, rate_gain_s_per_V=rate.a,
        rate_max_V_per_s=rate.rate_max, rate_time_constant_s=rate.tau)


def _regressors(prob, r, rate):
    """Normalised play regressors, rate-scaled hysteretic parts: ``f p_i - (f - 1) v``, i >= 1."""
    P = play_bank(prob.v, r, _initial_play_state(r, prob.v[0], prob.history)[0]) / prob.V
    f = rate.factors(prob.v, prob.dt)[:, None]
    P[:, 1:] = f * P[:, 1:] - (f - 1.0) * P[:, :1]
    return P


def _fit_qp(prob, r, rate):
    """Weight QP at fixed thresholds (equation error for the dead-zones); verified model."""
    P = _regressors(prob, r, rate)
    yn = prob.yn
    m = prob.n_deadzones
    dz_inv = np.arange(1, m + 1) / (m + 1)               # inverse dead-zone thresholds
    Q = np.maximum(yn[:, None] - dz_inv, 0.0)            # h(y) = y + Q g'
    Phi = np.column_stack([P, -Q])
    w = prob.warm
    fit = fit_weights_qp(Phi[w:], yn[w:], n_deadzones=m, min_slope=prob.min_slope_n,
                         min_deadzone_slope=prob.min_deadzone_slope,
                         rate_factors=rate.extremes(), solver=prob.solver)
    n = r.size
    wn, g_inv, cn = fit.coefficients[:n], fit.coefficients[n:], fit.offset
    # forward dead-zone: breakpoints h(d'_k), slopes the reciprocals of h's slopes
    h_at = dz_inv + np.array([np.sum(g_inv * np.maximum(d - dz_inv, 0.0)) for d in dz_inv])
    slopes = 1.0 / (1.0 + np.cumsum(g_inv))
    gn = np.diff(np.concatenate([[1.0], slopes]))
    model = _to_model(prob, r, wn, cn, h_at - cn, gn, rate)
    # the model must reproduce the fitted relation h(y_model) = P w + c
    yhat = (model.evaluate(prob.v, dt=prob.dt, history=prob.history) - prob.y_lo) / prob.Y
    mismatch = np.max(np.abs(yhat + np.maximum(yhat[:, None] - dz_inv, 0.0) @ g_inv
                             - (P @ wn + cn)))
    if mismatch > 1e-8:
        raise IdentificationError(f"internal check failed: the converted model differs from "
                                  f"the fitted relation by {mismatch:.3g} (normalised)",
                                  status="conversion check")
    return model, fit.status, fit.solve_s


def _search_rate(prob, r, tau):
    """1-D search of the rate gain (as a * rate_max) with the weight QP inside."""
    rate_max = float(np.max(np.abs(_filtered_rate(prob.v, prob.dt, tau))))
    fits = {}

    def rms(q):
        rate = _Rate(a=q / rate_max, rate_max=rate_max, tau=tau)
        model, status, t = _fit_qp(prob, r, rate)
        fits[q] = (prob.error(model)[0], model, status, rate, t)
        return fits[q][0]

    minimize_scalar(rms, bounds=_RATE_SEARCH, method="bounded", options={"xatol": 1e-4})
    rms(0.0)  # the rate-independent fit is a candidate too
    _, model, status, rate, _ = min(fits.values(), key=lambda f: f[0])
    return model, status, rate, sum(f[4] for f in fits.values())


@njit(cache=True)
def _play_sensitivity(v, r, p0, s0):
    """Play outputs (N, n) and their derivatives with respect to the thresholds.

    A clamped operator follows ``v - r`` (derivative -1) or ``v + r`` (+1); a holding
    one keeps the derivative of the sample it last clamped at.
    """
    n = r.shape[0]
    P = np.empty((v.shape[0], n))
    S = np.empty((v.shape[0], n))
    p = p0.copy()
    s = s0.copy()
    for k in range(v.shape[0]):
        for i in range(n):
            if p[i] < v[k] - r[i]:
                p[i] = v[k] - r[i]
                s[i] = -1.0
            elif p[i] > v[k] + r[i]:
                p[i] = v[k] + r[i]
                s[i] = 1.0
            P[k, i] = p[i]
            S[k, i] = s[i]
    return P, S


def _refine(prob, model, rate):
    """Joint output-error refinement; returns (model, status, accepted steps, solve time).

    With the switching pattern fixed, the normalised play sum is ``z = B u`` with
    ``B = [P, S]`` (play outputs and their threshold derivatives) and
    ``u = [w, w_{1:} * dr]``; the dead-zones cut the samples into bands ``j = 0..m``
    (``j`` dead-zones active) where the output is affine in ``z``:
    ``y = a_j z + b_j``, ``a_j = 1 + g_1 + ... + g_j``, ``b_j = c - g_1 d_1 - ... - g_j d_j``.
    The squared error is then a sum of small quadratic forms per band, independent of N,
    written as increments from the current point so that it keeps its precision however
    small the residual.
    """
    best, best_rms = model, prob.error(model)[0]
    status, steps, solve_s, radius = "", 0, 0.0, _TRUST0
    yn = prob.yn[prob.warm:]
    N = len(yn)
    n, m = model.n_operators, prob.n_deadzones
    for _ in range(_MAX_OUTER):
        r0 = best.thresholds
        P, S = _play_sensitivity(prob.v, r0, *_initial_play_state(r0, prob.v[0], prob.history))
        f = rate.factors(prob.v, prob.dt)[:, None]
        P = P / prob.V
        P[:, 1:] = f * P[:, 1:] - (f - 1.0) * P[:, :1]
        S[:, 1:] *= f
        B = np.column_stack([P, S[:, 1:]])[prob.warm:]
        wn0 = best.weights * prob.V / prob.Y
        cn0 = (best.offset - prob.y_lo) / prob.Y
        dn0 = best.deadzone_thresholds / prob.Y
        gn0 = best.deadzone_weights
        u0 = np.concatenate([wn0, np.zeros(n - 1)])
        z0 = B @ u0
        band = np.sum(z0[:, None] > dn0, axis=1)           # dead-zones active per sample
        a0 = 1 + np.concatenate([[0.0], np.cumsum(gn0)])
        b0 = cn0 - np.concatenate([[0.0], np.cumsum(gn0 * dn0)])
        e0 = a0[band] * z0 + b0[band] - yn
        mse0 = float(np.mean(e0 ** 2))
        if mse0 < _EXACT * float(np.mean(yn ** 2)):
            break  # exact to rounding: nothing to gain

        opti = ca.Opti()
        wn, drn, cn = opti.variable(n), opti.variable(n - 1), opti.variable()
        dn, gn = opti.variable(m), opti.variable(m)
        u = ca.vertcat(wn, wn[1:] * drn)
        a, b = [1], [cn]
        for k in range(m):
            a.append(a[-1] + gn[k])
            b.append(b[-1] - gn[k] * dn[k])
        mse = mse0
        for j in range(m + 1):
            rows = band == j
            if not rows.any():
                continue
            Bj, ej = B[rows], e0[rows]
            q = a[j] * u - a0[j] * u0                        # change of the band's slope * z
            db = b[j] - b0[j]
            mse += (2 * ca.dot(ca.DM(Bj.T @ ej), q) + 2 * db * ej.sum()
                    + ca.bilin(ca.DM(Bj.T @ Bj), q, q) + 2 * db * ca.dot(ca.DM(Bj.sum(0)), q)
                    + db ** 2 * rows.sum()) / N
        opti.minimize(mse / mse0)
        rn0 = r0[1:] / prob.V
        if n > 1:
            rn = ca.DM(rn0) + drn
            opti.subject_to(rn[0] >= _GAP)
            if n > 2:
                opti.subject_to(rn[1:] - rn[:-1] >= _GAP)
        if m:
            opti.subject_to(opti.bounded(prob.min_deadzone_slope, 1 + ca.cumsum(gn),
                                         1 / prob.min_deadzone_slope))
            if m > 1:
                opti.subject_to(dn[1:] - dn[:-1] >= _GAP)
        opti.subject_to(ca.mtimes(ca.DM(_slope_matrix(n, rate.extremes())), wn)
                        >= prob.min_slope_n)
        for var, start in ((wn, wn0), (drn, np.zeros(n - 1)), (cn, cn0), (dn, dn0), (gn, gn0)):
            if var.numel():
                opti.set_initial(var, start)
                opti.subject_to(opti.bounded(ca.DM(start) - radius, var, ca.DM(start) + radius))
        opti.solver("ipopt", {"print_time": False}, _IPOPT_OPTIONS)
        t = time.perf_counter()
        sol, nlp_status = _solve(opti, "ipopt")
        solve_s += time.perf_counter() - t

        value = lambda var: np.atleast_1d(np.asarray(sol.value(var), dtype=float)) \
            if var.numel() else np.zeros(0)
        r_new = np.concatenate([[0.0], (rn0 + value(drn)) * prob.V])
        cand = _to_model(prob, r_new, value(wn), float(sol.value(cn)), value(dn), value(gn),
                         rate)
        cand_rms = prob.error(cand)[0]
        if cand_rms < best_rms:
            gain = 1 - cand_rms / best_rms
            best, best_rms, status, steps = cand, cand_rms, nlp_status, steps + 1
            if gain < 1e-4:
                break
        else:
            radius /= 4
            if radius < 1e-3:
                break
    return best, status, steps, solve_s

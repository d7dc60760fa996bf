"""The weight QP: least-squares weights of fixed regressors, constrained to an invertible model.

With the play thresholds fixed, the model output is linear in the weights, so the fit is a
least-squares problem with linear constraints (the loading-curve slopes must stay positive
for the analytic inverse to exist).  :func:`fit_weights_qp` solves it in Gram form with a
casadi conic solver.  The helpers :func:`solve` and :func:`slope_matrix` are shared with the
joint refinement (:mod:`piezodesign.hysteresis.identification.nlp`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError, DataError, IdentificationError
from piezodesign.hysteresis.identification.problem import initial_play_state, to_model
from piezodesign.hysteresis.model import play_bank

__all__ = ["QP_SOLVERS", "WeightFit", "fit_weights_qp", "fit_model_qp", "slope_matrix", "solve"]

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


@dataclass(frozen=True)
class WeightFit:
    """Solution of :func:`fit_weights_qp`.

    Parameters
    ----------
    coefficients : ndarray
        One per regressor column (play weights, then dead-zone coefficients).
    offset : float
        The free offset.
    solver : str
        Conic solver used.
    status : str
        Its return status.
    solve_s : float
        Wall time of building and solving the QP (Gram products included), seconds.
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
        loading slopes ``f s_i - (f - 1) s_{n-1} >= min_slope`` (``s_i = w_0 + ... + w_i``)
        for every ``f`` in `rate_factors`.  The last `n_deadzones` columns are dead-zone
        regressors whose coefficients ``g`` give curve slopes ``1 + g_1 + ... + g_k``
        constrained to ``[min_deadzone_slope, 1 / min_deadzone_slope]`` (so both the curve
        and its inverse have slopes of at least `min_deadzone_slope`).
    y : array_like, shape (N,)
        The fitted data.
    n_deadzones : int
        Number of trailing dead-zone columns of `Phi`.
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
        The coefficients, the offset and the solver's status.

    Raises
    ------
    DataError
        If `Phi` or `y` have bad shapes or non-finite values (some solvers report
        success on NaN data, so they are rejected before solving).
    ConfigError
        If an option is out of range or `solver` is unknown.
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
        raise ConfigError(f"n_deadzones must be an int in [0, {p - 1}], got {n_deadzones!r}")
    if N <= p + 1:
        raise DataError(f"{N} samples cannot determine {p + 1} coefficients")
    for name, a in (("Phi", Phi), ("y", y)):
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            raise DataError(f"{name} holds {len(bad)} non-finite values, the first at index "
                            f"{tuple(int(i) for i in bad[0])}")
    min_slope = number("min_slope", min_slope, positive=True)
    min_deadzone_slope = number("min_deadzone_slope", min_deadzone_slope, positive=True)
    factors = np.atleast_1d(np.asarray(rate_factors, dtype=float))
    if factors.size == 0:
        raise ConfigError("rate_factors must hold at least one factor")
    for i, fct in enumerate(factors):
        number(f"rate_factors[{i}]", fct, positive=True)
    if solver not in QP_SOLVERS:
        raise ConfigError(f"solver must be one of {sorted(QP_SOLVERS)}, got {solver!r}")

    A = np.column_stack([Phi, np.ones(N)])
    H = A.T @ A / N
    f = A.T @ y / N
    L = slope_matrix(n_play, factors)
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
    sol, status = solve(opti, solver)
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


def fit_model_qp(prob, r, rate):
    """The model whose weights solve the weight QP at fixed thresholds.

    The asymmetric (dead-zone) model is made linear in its parameters by the
    equation-error form: the play sum is fitted to an *inverse* dead-zone curve of the
    measured output (inverse thresholds at ``k/(m+1)`` of the normalised output range),
    which is then converted to the forward dead-zone in closed form and checked.

    Parameters
    ----------
    prob : Problem
        The training problem (lag, initial history, warm-up, scales, constraints).
    r : ndarray
        Thresholds, input units.
    rate : Rate
        Rate dependence of the weights (fixed here).

    Returns
    -------
    model : PrandtlIshlinskii
        The fitted model.
    status : str
        The QP solver's status.
    solve_s : float
        Wall time of the QP, s.

    Raises
    ------
    IdentificationError
        If the QP fails, or the converted model does not reproduce the fitted relation.
    """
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
    model = to_model(prob, r, wn, cn, h_at - cn, gn, rate)
    # the model must reproduce the fitted relation h(y_model) = P w + c
    yhat = (model.evaluate(prob.v, dt=prob.dt, history=prob.history) - prob.y_lo) / prob.Y
    mismatch = np.max(np.abs(yhat + np.maximum(yhat[:, None] - dz_inv, 0.0) @ g_inv
                             - (P @ wn + cn)))
    if mismatch > 1e-8:
        raise IdentificationError(f"internal check failed: the converted model differs from "
                                  f"the fitted relation by {mismatch:.3g} (normalised)",
                                  status="conversion check")
    return model, fit.status, fit.solve_s


def _regressors(prob, r, rate):
    """Normalised play regressors, rate-scaled hysteretic parts: ``f p_i - (f - 1) v``, i >= 1."""
    P = play_bank(prob.v, r, initial_play_state(r, prob.v[0], prob.history)[0]) / prob.V
    f = rate.factors(prob.v, prob.dt)[:, None]
    P[:, 1:] = f * P[:, 1:] - (f - 1.0) * P[:, :1]
    return P


def slope_matrix(n, factors):
    """Rows giving the loading slopes of a (rate-scaled) play sum.

    Parameters
    ----------
    n : int
        Play operators, the linear term first.
    factors : sequence of float
        Rate factors ``f`` at which the slopes are taken.

    Returns
    -------
    ndarray, shape (n * len(factors), n)
        Row ``i`` of block ``f`` gives ``w_0 + f sum_{1<=j<=i} w_j - (f - 1) sum_{j>=1} w_j``.
    """
    rows = []
    for fct in factors:
        L = np.tril(np.full((n, n), fct)) - (fct - 1.0)
        L[:, 0] = 1.0
        rows.append(L)
    return np.vstack(rows)


def solve(opti, solver):
    """Solve a casadi ``Opti`` problem and check that the solver succeeded.

    Parameters
    ----------
    opti : casadi.Opti
        The problem, its solver already set.
    solver : str
        Name of that solver (``"ipopt"`` or one of :data:`QP_SOLVERS`), for the messages
        and the success test.

    Returns
    -------
    solution : casadi.OptiSol
        The solution.
    status : str
        The solver's return status, in words where it is a code.

    Raises
    ------
    IdentificationError
        If the solve raises or the solver reports failure; ``status`` holds its status.
    """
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

"""Joint refinement: thresholds, weights, dead-zones and offset together, warm-started from the QP.

An output-error NLP solved with ipopt.  The play outputs are continuous and piecewise affine
in the thresholds, and the dead-zones piecewise linear in their arguments; each NLP holds
the switching pattern (which operators are clamped at which sample, which dead-zones are
active) fixed at the current point, where it is exact, and a trust region on the step keeps
it honest.  The candidate is then evaluated with the true model and accepted only if the
training fit improves; the pattern is re-derived and the step repeated.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from piezodesign.hysteresis.identification.problem import initial_play_state, to_model
from piezodesign.hysteresis.identification.qp import slope_matrix, solve
from piezodesign.kernels.identification import play_sensitivity

__all__ = ["refine"]

# each NLP is re-linearised afterwards, so a moderate tolerance suffices
_IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "max_iter": 1000, "tol": 1e-6,
                  "mu_strategy": "adaptive"}
_GAP = 1e-3          # smallest spacing of thresholds, normalised units
_TRUST0 = 0.03       # first trust-region radius of the joint refinement, normalised units
_MAX_OUTER = 8       # outer (re-linearisation) steps of the joint refinement
_EXACT = 1e-20       # relative mean-square error below which a fit is exact to rounding


def refine(prob, model, rate):
    """Joint output-error refinement of thresholds, weights, dead-zones and offset.

    Parameters
    ----------
    prob : Problem
        The training problem.
    model : PrandtlIshlinskii
        The start (the weight-QP fit).
    rate : Rate
        Rate dependence of the weights (fixed).

    Returns
    -------
    model : PrandtlIshlinskii
        The best model found (`model` itself if no step improved the fit).
    status : str
        ipopt's status of the last accepted step ("" if none).
    steps : int
        Accepted steps.
    solve_s : float
        Wall time of the NLP solves, s.

    Raises
    ------
    IdentificationError
        If ipopt fails.

    Notes
    -----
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
        P, S = play_sensitivity(prob.v, r0, *initial_play_state(r0, prob.v[0], prob.history))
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
        opti.subject_to(ca.mtimes(ca.DM(slope_matrix(n, rate.extremes())), wn)
                        >= prob.min_slope_n)
        for var, start in ((wn, wn0), (drn, np.zeros(n - 1)), (cn, cn0), (dn, dn0), (gn, gn0)):
            if var.numel():
                opti.set_initial(var, start)
                opti.subject_to(opti.bounded(ca.DM(start) - radius, var, ca.DM(start) + radius))
        opti.solver("ipopt", {"print_time": False}, _IPOPT_OPTIONS)
        t = time.perf_counter()
        sol, nlp_status = solve(opti, "ipopt")
        solve_s += time.perf_counter() - t

        value = lambda var: np.atleast_1d(np.asarray(sol.value(var), dtype=float)) \
            if var.numel() else np.zeros(0)
        r_new = np.concatenate([[0.0], (rn0 + value(drn)) * prob.V])
        cand = to_model(prob, r_new, value(wn), float(sol.value(cn)), value(dn), value(gn),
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

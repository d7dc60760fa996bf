"""The searches around the weight QP: sensor lag, initial history, rate gain, start-up transient.

Each candidate (lag, initial history, rate gain) is a weight QP at fixed thresholds; the
one with the best training fit is kept.  The lag is searched over a widening range until
the best lag lies inside it.  A start-up transient (a sensor settling, or a first cycle the
model cannot follow) is found from the residual of such a fit and left out of the next one.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from piezodesign.hysteresis.identification.problem import Rate, filtered_rate
from piezodesign.hysteresis.identification.qp import fit_model_qp

__all__ = ["search_fit", "search_rate", "detect_start_transient", "error_spans",
           "stroke_samples", "LAG_FIRST", "TRANSIENT_SIGMAS", "TRANSIENT_MAX_SHARE"]

#: Lags tried first when the lag is estimated: 0..LAG_FIRST-1; the range doubles while the
#: best lag sits at its upper edge.
LAG_FIRST = 8
#: A sample belongs to a start-up transient when its error exceeds this many robust
#: standard deviations (1.4826 x the median absolute deviation) of the whole residual.
TRANSIENT_SIGMAS = 5.0
#: A leading span longer than this share of the record is not called a transient (the
#: model, not the start, is then at fault): nothing is excluded.
TRANSIENT_MAX_SHARE = 0.25
_RATE_SEARCH = (-0.5, 2.0)  # range of a * rate_max searched for rate-dependent models
_TURN_BAND = 0.1            # input reversals smaller than this share of its range are ignored


def fit_at(prob, r, kind, tau):
    """The weight-QP fit of one training problem, the rate gain searched if rate-dependent.

    Parameters
    ----------
    prob : Problem
        The training problem (one lag, one initial history).
    r, kind, tau : ndarray, str, float
        Thresholds, model kind and rate filter time constant, as for :func:`search_fit`.

    Returns
    -------
    model : PrandtlIshlinskii
        The fit.
    status : str
        The QP status.
    rate : Rate
        The rate dependence used.
    solve_s : float
        Wall time of the QP solves, s.
    """
    if kind == "rate-dependent":
        return search_rate(prob, r, tau)
    rate = Rate(tau=tau)
    model, status, t = fit_model_qp(prob, r, rate)
    return model, status, rate, t


def search_rate(prob, r, tau):
    """1-D search of the rate gain (as ``a * rate_max``) with the weight QP inside.

    Parameters
    ----------
    prob : Problem
        The training problem.
    r, tau : ndarray, float
        Thresholds and rate filter time constant, as for :func:`search_fit`.

    Returns
    -------
    model : PrandtlIshlinskii
        The best fit (the rate-independent fit is a candidate too).
    status : str
        Its QP status.
    rate : Rate
        Its rate dependence.
    solve_s : float
        Wall time of all QP solves, s.
    """
    rate_max = float(np.max(np.abs(filtered_rate(prob.v, prob.dt, tau))))
    fits = {}

    def rms(q):
        rate = Rate(a=q / rate_max, rate_max=rate_max, tau=tau)
        model, status, t = fit_model_qp(prob, r, rate)
        fits[q] = (prob.error(model)[0], model, status, rate, t)
        return fits[q][0]

    minimize_scalar(rms, bounds=_RATE_SEARCH, method="bounded", options={"xatol": 1e-4})
    rms(0.0)
    _, model, status, rate, _ = min(fits.values(), key=lambda f: f[0])
    return model, status, rate, sum(f[4] for f in fits.values())


def search_fit(make_problem, r, kind, tau, lag_samples, histories, max_lag):
    """Best weight-QP fit over the candidate lags and initial histories.

    Parameters
    ----------
    make_problem : callable
        ``make_problem(lag, history)`` returns the :class:`Problem`.
    r : ndarray
        Thresholds, input units.
    kind : str
        Model kind.
    tau : float
        Rate filter time constant, s.
    lag_samples : int or None
        A fixed lag, or None to estimate it: lags ``0..LAG_FIRST-1`` first, the range
        doubled while the best lag is at its upper edge, up to `max_lag`.  For
        rate-dependent models the lag is estimated without rate dependence, then the rate
        gain is searched at that lag.
    histories : sequence of str
        Initial histories tried.
    max_lag : int
        Largest lag searched.

    Returns
    -------
    best : tuple
        ``(rms_pct, lag, problem, model, status, rate)`` of the best fit.
    searched : range
        The lags searched.
    solve_s : float
        Wall time of all QP solves, s.
    """
    solve_s = 0.0

    def run(lags, fit_kind):
        nonlocal solve_s
        best = None
        for lag in lags:
            for history in histories:
                prob = make_problem(lag, history)
                model, status, rate, t = fit_at(prob, r, fit_kind, tau)
                solve_s += t
                rms = prob.error(model)[0]
                if best is None or rms < best[0]:
                    best = (rms, lag, prob, model, status, rate)
        return best

    if lag_samples is not None:
        return run([lag_samples], kind), range(lag_samples, lag_samples + 1), solve_s
    search_kind = "static" if kind == "rate-dependent" else kind   # the QP alone
    hi = min(LAG_FIRST, max_lag + 1)
    best = run(range(hi), search_kind)
    while best[1] == hi - 1 and hi <= max_lag:
        new_hi = min(2 * hi, max_lag + 1)
        cand = run(range(hi, new_hi), search_kind)
        hi = new_hi
        if cand[0] < best[0]:
            best = cand
    if kind == "rate-dependent":
        best = run([best[1]], kind)
    return best, range(hi), solve_s


def stroke_samples(v):
    """Typical samples between reversals of the input (half an input cycle).

    Reversals smaller than a tenth of the input range are ignored.

    Parameters
    ----------
    v : ndarray
        Input signal.

    Returns
    -------
    int
        The median number of samples between successive reversals, or a twentieth of
        the record when the input reverses fewer than twice.
    """
    band = _TURN_BAND * float(np.ptp(v))
    turns = []
    lo = hi = 0
    direction = 0
    for k in range(1, len(v)):
        if v[k] > v[hi]:
            hi = k
        if v[k] < v[lo]:
            lo = k
        if direction >= 0 and v[hi] - v[k] > band:       # fell from a maximum
            turns.append(hi)
            direction, lo = -1, k
        elif direction <= 0 and v[k] - v[lo] > band:     # rose from a minimum
            turns.append(lo)
            direction, hi = 1, k
    if len(turns) < 3:
        return max(1, len(v) // 20)
    return max(1, int(np.median(np.diff(turns))))


def detect_start_transient(residual, gap, *, floor=0.0):
    """Leading samples where the model cannot follow the record.

    A sample is flagged when its error (about the median) exceeds
    :data:`TRANSIENT_SIGMAS` robust standard deviations of the whole residual
    (1.4826 x its median absolute deviation, which a transient covering less than half
    the record does not move).  The transient is the chain of flagged samples that starts
    within the first `gap` samples, successive flags at most `gap` samples apart.

    Parameters
    ----------
    residual : ndarray
        Model minus measurement over the record, from its first sample.
    gap : int
        Largest run of unflagged samples inside the transient (half an input stroke
        lets the chain cross the zeros of an oscillating error).
    floor : float
        Smallest error ever flagged, output units (keeps rounding noise of an exact fit
        from counting).

    Returns
    -------
    n_samples : int
        Leading samples to exclude; 0 if the record starts clean, or if the chain is
        longer than :data:`TRANSIENT_MAX_SHARE` of the record (then it is not a start-up
        transient but a model that does not fit).
    threshold : float
        The error level that flagged a sample, output units.
    """
    d = np.abs(residual - np.median(residual))
    sigma = 1.4826 * float(np.median(d))
    threshold = max(TRANSIENT_SIGMAS * sigma, floor)
    flagged = np.flatnonzero(d > threshold)
    if flagged.size == 0 or flagged[0] >= gap:
        return 0, threshold
    end = int(flagged[0])
    for k in flagged[1:]:
        if k - end > gap:
            break
        end = int(k)
    n = end + 1
    if n > TRANSIENT_MAX_SHARE * len(residual):
        return 0, threshold
    return n, threshold


def error_spans(residual, threshold, gap, time_s, limit=3):
    """The spans of a residual where its magnitude exceeds a threshold.

    Parameters
    ----------
    residual : ndarray
        Model minus measurement over the compared samples.
    threshold : float
        Output units.
    gap : int
        Flagged samples at most this far apart belong to one span.
    time_s : ndarray
        Time of each compared sample, s.
    limit : int
        Most spans returned (those with the most samples).

    Returns
    -------
    list of dict
        ``{"start_s", "stop_s", "n_samples"}`` per span, in time order.
    """
    idx = np.flatnonzero(np.abs(residual) > threshold)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > gap)
    starts = np.concatenate([[0], breaks + 1])
    stops = np.concatenate([breaks, [idx.size - 1]])
    spans = [{"start_s": float(time_s[idx[a]]), "stop_s": float(time_s[idx[b]]),
              "n_samples": int(b - a + 1)} for a, b in zip(starts, stops)]
    spans = sorted(spans, key=lambda s: -s["n_samples"])[:limit]
    return sorted(spans, key=lambda s: s["start_s"])

"""Identification of Prandtl–Ishlinskii hysteresis models from measured input/output data.

:func:`fit_hysteresis` fits a :class:`~piezodesign.hysteresis.model.PrandtlIshlinskii` model in
three layers, one module each:

1. **The weight QP** (:mod:`.qp`).  With the play thresholds fixed, the output is linear in
   the weights, so the fit is a least-squares problem with linear constraints (the
   loading-curve slopes must stay positive for the analytic inverse to exist), solved in
   Gram form with a casadi conic solver.  The asymmetric (dead-zone) model is made linear
   in its parameters by the equation-error form: the play sum is fitted to an *inverse*
   dead-zone curve of the measured output, which is then converted to the forward
   dead-zone in closed form.
2. **The searches** (:mod:`.search`).  The sensor lag, the initial history and the rate
   gain, each candidate a weight QP; a start-up transient found from the residual and
   left out of the fit.
3. **Joint refinement** (:mod:`.nlp`, ``joint=True``).  Thresholds, weights, dead-zone
   thresholds and weights and the offset together, as an output-error NLP solved with
   ipopt, warm-started from the QP, accepted only where the training fit improves.

:mod:`.problem` holds what the layers share.  Everything is fitted in normalised units
and converted back; all errors are reported in percent of the output range of the data
set they are measured on.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError, DataError
from piezodesign.hysteresis.identification.nlp import refine
from piezodesign.hysteresis.identification.problem import (
    Problem, check_measurement, default_thresholds, error_pct, model_error)
from piezodesign.hysteresis.identification.qp import QP_SOLVERS, WeightFit, fit_weights_qp
from piezodesign.hysteresis.identification.search import (
    TRANSIENT_SIGMAS, detect_start_transient, error_spans, search_fit, stroke_samples)
from piezodesign.hysteresis.model import INITIAL_HISTORIES, PrandtlIshlinskii, hyst_evaluate

__all__ = ["KINDS", "QP_SOLVERS", "HOLDOUT_STATES", "WeightFit", "IdentificationResult",
           "fit_weights_qp", "fit_hysteresis", "model_error", "default_thresholds",
           "detect_start_transient", "DOMINANCE_RATIO"]

KINDS = ("classical", "asymmetric", "rate-dependent")
#: How the holdout's initial state is set: ``"estimate"`` (the best of the initial
#: histories on the holdout itself) or ``"continue"`` (the holdout follows the training
#: record in time: the model runs through the training input into it).
HOLDOUT_STATES = ("estimate", "continue")
#: A training maximum above this multiple of the training RMS is explained in the notes
#: (which samples dominate it).
DOMINANCE_RATIO = 3.0
#: Smallest upper end of the estimated-lag search range (else a twentieth of the record).
LAG_MIN_CAP = 15
_MAX_PASSES = 4      # fit / detect passes of the start-up transient detection


@dataclass(frozen=True, eq=False)
class IdentificationResult:
    """An identified model, how well it fits, and the records it was fitted and validated on.

    Parameters
    ----------
    model : PrandtlIshlinskii
        The identified model.
    solver : str
        Solvers used, e.g. ``"daqp+ipopt"``.
    solver_status : str
        Status of the solve that produced `model`.
    solve_s : float
        Wall time of all QP and NLP solves, seconds.
    lag_samples : int
        Samples between an input and the sensor's response to it.
    initial_history : str
        Initial state history of the training record (at its first sample, before any
        excluded samples, which the model runs through).
    train_rms_pct, train_max_pct : float
        Training output error, % of the compared training output range.
    holdout_rms_pct, holdout_max_pct : float or None
        The same on the holdout data (None without holdout).
    n_train, n_holdout : int
        Samples compared (after lag and exclusion); ``n_holdout`` is 0 without holdout.
    notes : tuple of str
        What was chosen, excluded and why, in words.
    train : Measurement
        Exactly the training pairs the fit compared, after any exclusion: ``input[k]`` is
        the command that ``output[k]`` responds to (the input shifted by the lag),
        ``time_s`` the output's times.
    holdout : Measurement or None
        The same for the holdout.
    train_state, holdout_state : ndarray or None
        The model state before the first sample of `train` and `holdout`, so that
        ``model.evaluate(train.input, dt, state=train_state) - train.output`` is the
        training residual (see :meth:`prediction`).
    holdout_initial_history : str or None
        ``"continued"`` (the model ran through the training input into the holdout) or
        the initial history estimated on the holdout; None without holdout.
    excluded : tuple of dict
        Spans left out of the figures: ``part``, ``start_row``, ``stop_row`` (0-based
        rows of the given record, stop exclusive), ``start_s``, ``stop_s``, ``reason``.
    lags_searched : tuple of int
        ``(first, last)`` lag tried.
    train_max_s, holdout_max_s : float or None
        Time of the largest error, s.
    dominant : tuple of dict
        When the training max exceeds :data:`DOMINANCE_RATIO` times the training RMS: the
        spans (``start_s``, ``stop_s``, ``n_samples``) where the error does; else empty.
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
    train: object = None
    holdout: object = None
    train_state: np.ndarray | None = None
    holdout_state: np.ndarray | None = None
    holdout_initial_history: str | None = None
    excluded: tuple = ()
    lags_searched: tuple = ()
    train_max_s: float | None = None
    holdout_max_s: float | None = None
    dominant: tuple = ()

    def prediction(self, part="train"):
        """The model's output over a stored record, as the figures compared it.

        Parameters
        ----------
        part : {"train", "holdout"}
            Which record.

        Returns
        -------
        ndarray
            Model output at each sample of ``self.train`` (or ``self.holdout``); minus
            that record's ``output`` it is the residual of the figures.

        Raises
        ------
        ConfigError
            If `part` is unknown, or is ``"holdout"`` without a holdout.
        """
        if part not in ("train", "holdout"):
            raise ConfigError(f"part must be 'train' or 'holdout', got {part!r}")
        record, state = ((self.train, self.train_state) if part == "train"
                         else (self.holdout, self.holdout_state))
        if record is None:
            raise ConfigError(f"this result has no {part} record")
        return self.model.evaluate(record.input, dt=1.0 / record.sample_rate_Hz, state=state)

    def to_dict(self):
        """Plain-Python description (strict-JSON friendly), without the records.

        Returns
        -------
        dict
            The model, the figures, what was excluded and the notes.
        """
        return {
            "model": self.model.to_dict(),
            "solver": self.solver,
            "solver_status": self.solver_status,
            "solve_s": self.solve_s,
            "lag_samples": self.lag_samples,
            "lags_searched": list(self.lags_searched),
            "initial_history": self.initial_history,
            "holdout_initial_history": self.holdout_initial_history,
            "train_rms_pct": self.train_rms_pct,
            "train_max_pct": self.train_max_pct,
            "train_max_s": self.train_max_s,
            "holdout_rms_pct": self.holdout_rms_pct,
            "holdout_max_pct": self.holdout_max_pct,
            "holdout_max_s": self.holdout_max_s,
            "n_train": self.n_train,
            "n_holdout": self.n_holdout,
            "excluded": [dict(e) for e in self.excluded],
            "dominant": [dict(s) for s in self.dominant],
            "notes": list(self.notes),
        }


def fit_hysteresis(train, holdout=None, *, kind="classical", n_operators=10, n_deadzones=4,
                   lag_samples=0, initial_history="auto", joint=True, warmup_s=0.0,
                   holdout_state="estimate", min_slope=None, min_deadzone_slope=0.05,
                   rate_time_constant_s=5e-3, solver="daqp"):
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
        Output sample ``k`` responds to input sample ``k - lag``.  None: estimated by the
        training fit over lags 0..7, the range doubled while the best lag sits at its
        upper edge (up to a twentieth of the record); a note says so if it still does.
    initial_history : str
        One of :data:`~piezodesign.hysteresis.model.INITIAL_HISTORIES`, or ``"auto"``: try
        each on the training data and keep the best ("virgin" fits a record that starts
        from the demagnetised state).
    joint : bool
        Refine thresholds, weights, dead-zones and offset jointly (ipopt, output error);
        kept only if the training fit improves.
    warmup_s : float or "auto"
        Leading seconds of the training record left out of the residual and the figures
        (the model still runs through them, from the initial history); with a holdout
        whose state is estimated, of the holdout too.  ``"auto"``: a start-up transient
        is detected (:func:`detect_start_transient` on the residual of a fit, then
        refitted without it, until the span settles) and named in `excluded` and `notes`.
    holdout_state : {"estimate", "continue"}
        ``"estimate"``: the holdout's initial state is the best of the initial histories
        on the holdout (a state, not a parameter).  ``"continue"``: the holdout follows
        the training record in time (checked), and the model runs through the training
        input into it, so no holdout output sets its state.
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
        The model, its figures and the records it was fitted and validated on.

    Raises
    ------
    ConfigError
        For options out of range or of the wrong type.
    DataError
        For unusable data (too short, non-finite, constant, a holdout that does not
        follow the training record where ``holdout_state="continue"``).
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
        raise ConfigError(f"kind must be one of {KINDS}, got {kind!r}")
    if not (_is_int(n_operators) and n_operators >= 1):
        raise ConfigError(f"n_operators must be an int >= 1, got {n_operators!r}")
    m = 0 if kind == "classical" else n_deadzones
    if not (_is_int(m) and m >= (1 if kind == "asymmetric" else 0)):
        raise ConfigError(f"n_deadzones must be an int >= 1 for the asymmetric model "
                          f"(>= 0 for rate-dependent), got {n_deadzones!r}")
    if initial_history != "auto" and initial_history not in INITIAL_HISTORIES:
        raise ConfigError(f"initial_history must be 'auto' or one of {INITIAL_HISTORIES}, "
                          f"got {initial_history!r}")
    if lag_samples is not None and not (_is_int(lag_samples) and lag_samples >= 0):
        raise ConfigError(f"lag_samples must be None or an int >= 0, got {lag_samples!r}")
    auto_warmup = isinstance(warmup_s, str) and warmup_s == "auto"
    if not auto_warmup:
        warmup_s = number("warmup_s", warmup_s, nonneg=True)
    if holdout_state not in HOLDOUT_STATES:
        raise ConfigError(f"holdout_state must be one of {HOLDOUT_STATES}, got {holdout_state!r}")
    rate_time_constant_s = number("rate_time_constant_s", rate_time_constant_s, positive=True)
    min_deadzone_slope = number("min_deadzone_slope", min_deadzone_slope, positive=True)
    if solver not in QP_SOLVERS:
        raise ConfigError(f"solver must be one of {sorted(QP_SOLVERS)}, got {solver!r}")
    check_measurement(train, "train")
    if holdout is not None:
        check_measurement(holdout, "holdout")
        if holdout.sample_rate_Hz != train.sample_rate_Hz:
            raise DataError(f"{holdout.source}: holdout sampled at {holdout.sample_rate_Hz:g} Hz"
                            f", training at {train.sample_rate_Hz:g} Hz")
        if holdout_state == "continue":
            _check_continues(train, holdout)
    histories = INITIAL_HISTORIES if initial_history == "auto" else [initial_history]

    n = len(train.input)
    dt = 1.0 / train.sample_rate_Hz
    V, Y = float(np.ptp(train.input)), float(np.ptp(train.output))
    min_slope = 1e-3 * Y / V if min_slope is None else number("min_slope", min_slope,
                                                               positive=True)
    r = default_thresholds(train.input, n_operators)
    max_lag = max(LAG_MIN_CAP, n // 20) if lag_samples is None else lag_samples
    warm = 0 if auto_warmup else int(round(warmup_s * train.sample_rate_Hz))
    min_len = 10 * (n_operators + m + 1)
    if n - max_lag - warm < min_len:
        raise DataError(f"{train.source}: {n} samples are too few for {n_operators} "
                        f"operators and {m} dead-zones (need about {min_len} after lag and "
                        f"warm-up)")
    gap = stroke_samples(np.asarray(train.input, dtype=float)) // 2

    def make_problem(lag, history, warm_samples):
        return Problem(train=train, lag=lag, history=history, dt=dt, warm=warm_samples, V=V,
                       y_lo=float(np.min(train.output)), Y=Y, n_deadzones=m,
                       min_slope_n=min_slope * V / Y, min_deadzone_slope=min_deadzone_slope,
                       solver=solver)

    solve_s = 0.0
    tried = set()
    threshold = None
    for _ in range(_MAX_PASSES):
        best, searched, t = search_fit(lambda lag, h: make_problem(lag, h, warm), r, kind,
                                       rate_time_constant_s, lag_samples, histories, max_lag)
        solve_s += t
        if not auto_warmup:
            break
        tried.add(warm)
        prob, model = best[2], best[3]
        new, threshold = detect_start_transient(prob.residual(model), gap, floor=1e-9 * Y)
        if new in tried:
            break
        warm = new
    rms, lag, prob, model, status, rate = best
    if auto_warmup and warm != prob.warm:      # the passes did not settle: keep the last fit
        warm = prob.warm

    notes = []
    excluded = []
    if lag_samples is None:
        notes.append(f"lag {lag} samples chosen from {searched.start}..{searched.stop - 1} "
                     f"by the training fit")
        if lag == searched.stop - 1:
            notes.append(f"the lag estimate sits at the edge of the searched range "
                         f"0..{searched.stop - 1}: the sensor may lag more; set the lag "
                         f"explicitly to check")
    if warm:
        k0 = lag + warm                       # first compared output row
        why = (f"start-up transient: the error of a fit to the rest exceeds "
               f"{TRANSIENT_SIGMAS:g}x its robust spread ({100 * threshold / Y:.3g} % of the "
               f"range) up to there" if auto_warmup else f"warm-up of {warmup_s:g} s requested")
        excluded.append({"part": "train", "start_row": 0, "stop_row": int(k0),
                         "start_s": float(train.time_s[0]), "stop_s": float(train.time_s[k0]),
                         "reason": why})
        notes.append(f"training rows 0..{k0 - 1} ({train.time_s[0]:g}-{train.time_s[k0]:g} s) "
                     f"left out of the fit and the figures: {why}")
    elif auto_warmup:
        notes.append("no start-up transient detected: no training samples excluded")
    if initial_history == "auto":
        notes.append(f"training initial history {prob.history!r} chosen by the training fit")
    if kind == "rate-dependent":
        notes.append(f"rate gain a = {rate.a:.4g} s/V (a * rate_max = "
                     f"{rate.a * rate.rate_max:.3g}) by 1-D search")
    solver_name = solver
    if joint:
        qp_rms = rms
        refined, nlp_status, steps, t = refine(prob, model, rate)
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

    # the training record as compared, and the figures on it
    residual = prob.residual(model)[warm:]
    train_rec = _record(train, prob.v[warm:], prob.y[warm:], train.time_s[lag + warm:])
    train_rms, train_max = error_pct(residual, train_rec.output, train.source)
    train_state = _state_after(model, prob.v, warm, prob.history, dt)
    k_max = int(np.argmax(np.abs(residual)))
    dominant = []
    if train_max > DOMINANCE_RATIO * train_rms:
        dominant = error_spans(residual, DOMINANCE_RATIO * train_rms / 100 * np.ptp(
            train_rec.output), gap, train_rec.time_s)
        spans = ", ".join(f"{s['start_s']:.3g}-{s['stop_s']:.3g} s ({s['n_samples']} samples)"
                          for s in dominant)
        notes.append(f"training max {train_max:.3g} % (at {train_rec.time_s[k_max]:.3g} s) "
                     f"exceeds {DOMINANCE_RATIO:g}x the RMS; the error does so at {spans}")

    h = _holdout_figures(model, train, holdout, holdout_state, prob, histories,
                         warmup_s, auto_warmup, gap, Y, excluded, notes) if holdout else None
    return IdentificationResult(
        model=model, solver=solver_name, solver_status=status, solve_s=solve_s,
        lag_samples=int(lag), initial_history=prob.history, train_rms_pct=train_rms,
        train_max_pct=train_max, holdout_rms_pct=h and h["rms"], holdout_max_pct=h and h["max"],
        n_train=len(train_rec), n_holdout=len(h["record"]) if h else 0, notes=tuple(notes),
        train=train_rec, holdout=h and h["record"], train_state=train_state,
        holdout_state=h and h["state"], holdout_initial_history=h and h["history"],
        excluded=tuple(excluded), lags_searched=(searched.start, searched.stop - 1),
        train_max_s=float(train_rec.time_s[k_max]), holdout_max_s=h and h["max_s"],
        dominant=tuple(dominant))


def _is_int(x):
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _check_continues(train, holdout):
    dt = 1.0 / train.sample_rate_Hz
    step = float(holdout.time_s[0] - train.time_s[-1])
    if abs(step - dt) > 1e-3 * dt:
        raise DataError(f"{holdout.source}: holdout_state='continue' needs a holdout that "
                        f"follows the training record; it starts {step:g} s after the "
                        f"training's last sample, not one sample ({dt:g} s)")


def _record(meas, v, y, time_s):
    """The record of the compared pairs (input shifted by the lag)."""
    return dataclasses.replace(meas, time_s=np.asarray(time_s, dtype=float),
                               input=np.asarray(v, dtype=float),
                               output=np.asarray(y, dtype=float))


def _state_after(model, v, n, history, dt):
    """The model state after the first `n` samples of `v`, started from `history`."""
    state = model.initial_state(v[0], history)
    if n:
        hyst_evaluate(model.pack(), state, np.ascontiguousarray(v[:n], dtype=float), dt)
    return state


def _best_history(model, prob, holdout, histories, warm):
    """The initial history that fits the holdout best (by RMS, then max, after `warm`)."""
    fits = [(dataclasses.replace(prob, train=holdout, history=hist, warm=warm), hist)
            for hist in histories]
    return min(fits, key=lambda f: (f[0].error(model), f[1]))


def _holdout_figures(model, train, holdout, holdout_state, prob, histories, warmup_s,
                     auto_warmup, gap, Y, excluded, notes):
    """The holdout's figures, record and state (see :func:`fit_hysteresis`)."""
    dt, lag = prob.dt, prob.lag
    if holdout_state == "continue":
        # the model runs from the training record's start, through its input, into the holdout
        v = np.concatenate([np.asarray(train.input, float), np.asarray(holdout.input, float)])
        n0 = len(train.input) - lag                 # input sample driving holdout output 0
        drive = v[n0:n0 + len(holdout.input)]
        state = _state_after(model, v, n0, prob.history, dt)
        y = np.asarray(holdout.output, dtype=float)
        res = model.evaluate(drive, dt=dt, state=state) - y
        record, h_hist, warm = _record(holdout, drive, y, holdout.time_s), "continued", 0
        notes.append("holdout state continued from the training record: the model runs "
                     "through the training input into the holdout")
    else:
        warm = 0 if auto_warmup else int(round(warmup_s * holdout.sample_rate_Hz))
        h_prob, h_hist = _best_history(model, prob, holdout, histories, warm)
        if auto_warmup:
            warm = detect_start_transient(h_prob.residual(model), gap, floor=1e-9 * Y)[0]
            if warm:      # the best history with the exclusion in place
                h_prob, h_hist = _best_history(model, prob, holdout, histories, warm)
        full = h_prob.residual(model)
        res = full[warm:]
        record = _record(holdout, h_prob.v[warm:], h_prob.y[warm:], holdout.time_s[lag + warm:])
        state = _state_after(model, h_prob.v, warm, h_hist, dt)
        if len(histories) > 1:
            notes.append(f"holdout initial history {h_hist!r} estimated from the holdout")
        if warm:
            k0 = lag + warm
            excluded.append({"part": "holdout", "start_row": 0, "stop_row": int(k0),
                             "start_s": float(holdout.time_s[0]),
                             "stop_s": float(holdout.time_s[k0]),
                             "reason": "start-up transient" if auto_warmup
                             else f"warm-up of {warmup_s:g} s requested"})
            notes.append(f"holdout rows 0..{k0 - 1} left out of the figures")
    rms, mx = error_pct(res, record.output, holdout.source)
    return {"rms": rms, "max": mx, "record": record, "state": state, "history": h_hist,
            "max_s": float(record.time_s[int(np.argmax(np.abs(res)))])}

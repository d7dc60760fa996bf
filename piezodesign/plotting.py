"""Figures from result objects (matplotlib), one small function per figure.

Every function builds its axes on a :class:`matplotlib.figure.Figure` of its own (or, with
``target=``, on a given ``Figure`` or ``SubFigure``, e.g. one part of a report page) and
returns that figure: no pyplot, no global state, nothing shown.  Save with
:func:`save_figure` (atomic write) or ``fig.savefig``; assemble reports with ``PdfPages``
(see :mod:`piezodesign.study.report`).  Positions are in um, voltages in V, time in s; axes are
labelled with their units.

Long time series can be thinned for drawing with ``max_points``: each line keeps, in each
of ``max_points / 2`` consecutive blocks, its smallest and its largest sample (real
samples, in time order), so peaks, bursts and chattering stay visible while a 190k-sample
run becomes a few thousand points.  Nothing is computed here that a report prints:
the numbers come from the result objects and metrics.
"""

from __future__ import annotations

import io
import textwrap
import warnings

import numpy as np
from matplotlib.figure import Figure

from piezodesign.errors import ConfigError
from piezodesign.io.files import write_atomic

__all__ = ["fig_coupling_effect", "fig_tracking", "fig_voltage", "fig_planar", "fig_bode",
           "fig_identification_input", "fig_hysteresis_fit", "fig_errors", "fig_comparison",
           "fig_error_overlay", "draw_table", "draw_text", "freeze_layout", "thin_indices", "save_figure"]

UM = "\u00b5m"
_AXES = "XY"


# The numpydoc entries the figure functions share, written once: ``%(name)s`` in a docstring
# (at the indentation of a parameter line) stands for ``_DOC_PARTS[name]``.
_DOC_PARTS = {
    "target": "target : Figure or SubFigure, optional\n        Draw there instead of on a new figure.",
    "max_points": "max_points : int, optional\n        Thin each line for drawing (:func:`thin_indices`).",
    "settle_s": "settle_s : float, optional\n        Shade the start of the run that the metrics leave out (s).",
    "title": "title : str, optional\n        Replaces the default title.",
    "result": "result : SimulationResult\n        The run to draw.",
    "axis": "axis : int, optional\n        0 (X) or 1 (Y).",
    "split_s": "split_s : float, optional\n        Time that separates training (before) and holdout (after) samples.",
    "t_s": "t_s : array_like\n        Sample times (s).",
    "raises_axis": "Raises\n    ------\n    ConfigError\n        If ``axis`` is not 0 or 1.",
    "returns": "Returns\n    -------\n    matplotlib.figure.Figure or SubFigure\n        The figure drawn on (``target`` when given).",
}
# the drawing options of a time-series figure and what it returns, in that order
_DOC_PARTS["drawing_returns"] = "\n    ".join(
    [_DOC_PARTS[k] for k in ("target", "max_points", "settle_s", "title")]) + "\n\n    " + _DOC_PARTS["returns"]


def _shared_doc(func):
    """Fill the ``%(name)s`` placeholders of ``func.__doc__`` from ``_DOC_PARTS``."""
    if func.__doc__:                                  # None under python -OO
        func.__doc__ %= _DOC_PARTS
    return func


def _figure(nrows=1, ncols=1, size=(7.0, 4.0), target=None, **kw):
    """A new constrained-layout figure, or ``target`` (a Figure or SubFigure), with a grid of axes."""
    fig = Figure(figsize=size, layout="constrained") if target is None else target
    axs = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axs


def _axis_index(axis):
    if axis not in (0, 1):
        raise ConfigError(f"axis must be 0 (X) or 1 (Y), got {axis!r}")
    return axis


def thin_indices(y, max_points=None):
    """Indices of the samples of ``y`` kept for drawing at most about ``max_points`` points.

    ``None`` (or a short ``y``) keeps every sample.  Otherwise ``y`` is cut into
    ``max_points // 2`` blocks and each block keeps the indices of its minimum and its
    maximum; the first and the last sample are always kept.

    Parameters
    ----------
    y : array_like
        The samples (NaN counts as 0 when picking a block's extremes).
    max_points : int or None, optional
        About how many points to keep, at least 4; None keeps all.

    Returns
    -------
    ndarray of int
        Sorted indices of the kept samples.

    Raises
    ------
    ConfigError
        If ``max_points`` is not None or an integer of at least 4.
    """
    y = np.asarray(y, dtype=float)
    n = y.size
    if max_points is None or n <= max_points:
        return np.arange(n)
    if not (isinstance(max_points, (int, np.integer)) and max_points >= 4):
        raise ConfigError(f"max_points must be an integer >= 4 or None, got {max_points!r}")
    k = -(-n // (max_points // 2))                # block length
    m = n // k * k
    blocks = np.nan_to_num(y[:m]).reshape(-1, k)
    base = np.arange(blocks.shape[0]) * k
    keep = [np.array([0, n - 1]), base + np.argmin(blocks, axis=1), base + np.argmax(blocks, axis=1)]
    if m < n:
        tail = np.nan_to_num(y[m:])
        keep.append(np.array([m + np.argmin(tail), m + np.argmax(tail)]))
    return np.unique(np.concatenate(keep))


def _line(ax, t, y, max_points, *args, **kw):
    """``ax.plot(t, y)`` through :func:`thin_indices`."""
    k = thin_indices(y, max_points)
    return ax.plot(np.asarray(t)[k], np.asarray(y)[k], *args, **kw)


def _shade_settle(ax, settle_s, label=True):
    """Grey band over the unmeasured start of a run."""
    if settle_s:
        ax.axvspan(0.0, settle_s, color="0.9", zorder=0,
                   label="not measured (first period)" if label else None)


def save_figure(fig, path, *, dpi=120, format=None):
    """Write ``fig`` to ``path`` atomically (format from the suffix unless given).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or path-like
        The file to write.
    dpi : float, optional
        Resolution of raster formats.
    format : str, optional
        File format (``"png"``, ``"pdf"``, ...); default from the suffix of ``path``.

    Returns
    -------
    str or path-like
        ``path``.
    """
    buf = io.BytesIO()
    fmt = format or str(path).rsplit(".", 1)[-1].lower()
    fig.savefig(buf, format=fmt, dpi=dpi)
    write_atomic(path, buf.getvalue())
    return path


@_shared_doc
def fig_coupling_effect(result_without_y, result_with_y, axis=0, settle_s=0.0, *, target=None,
                        max_points=None):
    """The paper's Fig. 3: tracking error of one axis with the other axis held and driven.

    Parameters
    ----------
    result_without_y, result_with_y : SimulationResult
        The same closed loop with the other axis held and actuated.
    axis : int
        The tracked axis (0 = X).
    settle_s : float
        Start of the plotted window (and of the RMS in the legend): leaves out the
        start transient.
    %(target)s
    %(max_points)s

    %(returns)s

    %(raises_axis)s
    """
    i = _axis_index(axis)
    fig, axs = _figure(target=target)
    ax = axs[0, 0]
    other = _AXES[1 - i]
    for res, label in ((result_without_y, f"{other} held"), (result_with_y, f"{other} actuated")):
        sel = res.t_s >= settle_s
        if not np.any(sel):
            raise ConfigError(f"settle_s = {settle_s} leaves no samples of a {res.t_s[-1]:g} s run")
        e = res.error_um[sel, i]
        rms = float(np.sqrt(np.mean(e ** 2)))
        _line(ax, res.t_s[sel], e, max_points, lw=0.8, label=f"{label} (RMS {rms:.3g} {UM})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{_AXES[i]} tracking error ({UM})")
    ax.set_title(f"Effect of axis coupling on the {_AXES[i]} tracking error")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


@_shared_doc
def fig_tracking(result, axis=0, *, target=None, max_points=None, settle_s=None, title=None):
    """Reference and position (top) and tracking error (bottom), Figs. 11-13 style.

    Parameters
    ----------
    %(result)s
    %(axis)s
    %(target)s
    %(max_points)s
    %(settle_s)s
    title : str, optional
        Replaces the default "controller: reference".

    %(returns)s

    %(raises_axis)s
    """
    i = _axis_index(axis)
    fig, axs = _figure(2, 1, size=(7.0, 5.0), target=target, sharex=True)
    top, bottom = axs[0, 0], axs[1, 0]
    name = _AXES[i]
    _line(top, result.t_s, result.ref_um[:, i, 0], max_points, "k--", lw=1.0, label="reference")
    _line(top, result.t_s, result.x_um[:, i], max_points, lw=0.9, label="position")
    top.set_ylabel(f"{name} position ({UM})")
    top.set_title(title or f"{result.controller or 'controller'}: {result.reference or 'reference'}")
    _line(bottom, result.t_s, result.error_um[:, i], max_points, lw=0.8, color="C3", label="error")
    bottom.set_ylabel(f"{name} tracking error ({UM})")
    bottom.set_xlabel("time (s)")
    for ax in (top, bottom):
        _shade_settle(ax, settle_s, label=ax is bottom)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    return fig


@_shared_doc
def fig_voltage(result, *, target=None, max_points=None, settle_s=None, v_range_V=None, title=None):
    """Commanded and applied voltage of each axis (Fig. 14).

    Parameters
    ----------
    %(result)s
    %(target)s
    %(max_points)s
    %(settle_s)s
    v_range_V : (float, float), optional
        Mark the amplifier range (V).
    %(title)s

    %(returns)s
    """
    fig, axs = _figure(2, 1, size=(7.0, 5.0), target=target, sharex=True)
    for i in range(2):
        ax = axs[i, 0]
        _line(ax, result.t_s, result.v_cmd_V[:, i], max_points, lw=0.9, label="commanded")
        _line(ax, result.t_s, result.v_applied_V[:, i], max_points, lw=0.8, ls="--", label="applied")
        if v_range_V is not None:
            for k, v in enumerate(v_range_V):
                ax.axhline(v, color="0.4", lw=0.8, ls=":", label="amplifier range" if k == 0 else None)
        _shade_settle(ax, settle_s, label=i == 1)
        ax.set_ylabel(f"{_AXES[i]} voltage (V)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[1, 0].set_xlabel("time (s)")
    axs[0, 0].set_title(title or "Control input")
    return fig


@_shared_doc
def fig_planar(result, *, target=None, max_points=None, title=None):
    """Planar trajectory, reference and actual (Fig. 19).

    Parameters
    ----------
    %(result)s
    %(target)s
    max_points : int, optional
        Draw about this many points (every n-th sample).
    %(title)s

    %(returns)s
    """
    fig, axs = _figure(size=(5.5, 5.0), target=target)
    ax = axs[0, 0]
    n = result.t_s.size
    k = slice(None) if max_points is None or n <= max_points else slice(None, None, -(-n // max_points))
    ax.plot(result.ref_um[k, 0, 0], result.ref_um[k, 1, 0], "k--", lw=1.0, label="reference")
    ax.plot(result.x_um[k, 0], result.x_um[k, 1], lw=0.9, label="position")
    ax.set_xlabel(f"X ({UM})")
    ax.set_ylabel(f"Y ({UM})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title or "Planar trajectory")
    return fig


@_shared_doc
def fig_errors(result, axes=(0, 1), *, target=None, max_points=None, settle_s=None, title=None):
    """Tracking error of each axis in ``axes``, one panel each (Fig. 20).

    Parameters
    ----------
    %(result)s
    axes : sequence of int, optional
        The axes drawn, 0 (X) and 1 (Y).
    %(drawing_returns)s

    Raises
    ------
    ConfigError
        If an entry of ``axes`` is not 0 or 1.
    """
    axes = [_axis_index(a) for a in axes]
    fig, axs = _figure(len(axes), 1, size=(7.0, 2.5 * len(axes)), target=target, sharex=True)
    for k, i in enumerate(axes):
        ax = axs[k, 0]
        _line(ax, result.t_s, result.error_um[:, i], max_points, lw=0.8, color=f"C{3 + k}",
              label=f"{_AXES[i]} error")
        _shade_settle(ax, settle_s, label=k == len(axes) - 1)
        ax.set_ylabel(f"{_AXES[i]} tracking error ({UM})")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axs[-1, 0].set_xlabel("time (s)")
    axs[0, 0].set_title(title or f"{result.controller or 'controller'}: axis tracking errors")
    return fig


@_shared_doc
def fig_error_overlay(results, axis=0, *, labels=None, target=None, max_points=None, settle_s=None,
                      title=None):
    """Tracking errors of several runs of one axis on one axes (e.g. Fig. 18 against Figs. 16-17).

    Parameters
    ----------
    results : sequence of SimulationResult
        The runs, drawn in order (later on top).
    %(axis)s
    labels : sequence of str, optional
        One per result; default their controllers' names.
    %(drawing_returns)s

    Raises
    ------
    ConfigError
        If ``axis`` is not 0 or 1, or the labels do not match the results.
    """
    i = _axis_index(axis)
    labels = [r.controller for r in results] if labels is None else list(labels)
    if len(labels) != len(results):
        raise ConfigError("give one label per result")
    fig, axs = _figure(size=(7.0, 3.5), target=target)
    ax = axs[0, 0]
    for k, (res, lab) in enumerate(zip(results, labels)):
        _line(ax, res.t_s, res.error_um[:, i], max_points, lw=0.8, color=f"C{k}", label=lab, zorder=3 + k)
    _shade_settle(ax, settle_s)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{_AXES[i]} tracking error ({UM})")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or f"{_AXES[i]} tracking error")
    return fig


def _split_lines(ax, t, y, split_s, max_points, lw, labels):
    """``y`` over ``t`` as one line (``labels[0]``), or training and holdout parts split at ``split_s``."""
    if split_s is None:
        _line(ax, t, y, max_points, lw=lw, label=labels[0])
        return
    tr = t < split_s
    _line(ax, t[tr], y[tr], max_points, lw=lw, label=labels[1])
    _line(ax, t[~tr], y[~tr], max_points, lw=lw, label=labels[2])
    ax.axvline(split_s, color="0.3", ls=":", lw=0.8)


@_shared_doc
def fig_identification_input(t_s, v_V, split_s=None, *, target=None, max_points=None,
                             axis_name="X", title=None):
    """The open-loop identification input (Fig. 9): voltage against time, training and holdout.

    Parameters
    ----------
    %(t_s)s
    v_V : array_like
        Input voltage (V).
    %(split_s)s
    %(target)s
    %(max_points)s
    axis_name : str, optional
        Axis name for the labels.
    %(title)s

    %(returns)s
    """
    t = np.asarray(t_s, float)
    v = np.asarray(v_V, float)
    fig, axs = _figure(size=(7.0, 3.0), target=target)
    ax = axs[0, 0]
    _split_lines(ax, t, v, split_s, max_points, 1.0, ("input", "training", "holdout (not fitted)"))
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{axis_name} voltage (V)")
    ax.set_title(title or f"Identification input, {axis_name} axis (open loop)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig


@_shared_doc
def fig_hysteresis_fit(t_s, v, y_meas, y_model, split_s=None, *, target=None, max_points=None,
                       input_label="voltage (V)", output_label=f"displacement ({UM})", title=None,
                       model_label="identified model"):
    """The fitted loop against the data (Fig. 10, left) and the model error over time (right).

    Parameters
    ----------
    %(t_s)s
    v : array_like
        Model input.
    y_meas : array_like
        Measured output.
    y_model : array_like
        The model's output for ``v``.
    %(split_s)s
    %(target)s
    max_points : int, optional
        Draw about this many points of the loop (every n-th sample) and thin the error
        lines (:func:`thin_indices`).
    input_label, output_label : str, optional
        Axis labels of the loop, with units.
    %(title)s
    model_label : str, optional
        Legend entry of the model.

    %(returns)s

    Raises
    ------
    ConfigError
        If the four arrays do not have one shape.
    """
    t = np.asarray(t_s, float)
    v, y, ym = (np.asarray(a, float) for a in (v, y_meas, y_model))
    if not (t.shape == v.shape == y.shape == ym.shape):
        raise ConfigError("t_s, v, y_meas and y_model must have one shape")
    fig, axs = _figure(1, 2, size=(9.0, 3.6), target=target, width_ratios=(1.0, 1.25))
    loop, res = axs[0, 0], axs[0, 1]
    step = 1 if max_points is None or t.size <= max_points else -(-t.size // max_points)
    loop.plot(v[::step], y[::step], color="0.55", lw=1.6, label="data")
    loop.plot(v[::step], ym[::step], color="C1", lw=0.8, ls="--", label=model_label)
    loop.set_xlabel(input_label)
    loop.set_ylabel(output_label)
    loop.grid(True, alpha=0.3)
    loop.legend(loc="best", fontsize="small")
    loop.set_title("loop: data and model")
    e = ym - y
    _split_lines(res, t, e, split_s, max_points, 0.7, ("model - data", "training", "holdout"))
    res.set_xlabel("time (s)")
    res.set_ylabel(f"model error ({output_label.split('(')[-1].rstrip(')')})")
    res.grid(True, alpha=0.3)
    res.legend(loc="best", fontsize="small")
    res.set_title("model minus data")
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


@_shared_doc
def fig_comparison(values, *, target=None, ylabel=f"RMS tracking error ({UM})", log=True, title=None):
    """Grouped bars: one group per task, one bar per controller.

    Parameters
    ----------
    values : dict
        ``{controller: {label: value}}`` in display order; a missing label leaves a gap.
    %(target)s
    ylabel : str, optional
        Label of the value axis, with its unit.
    log : bool, optional
        Logarithmic value axis.
    %(title)s

    %(returns)s
    """
    ctrls = list(values)
    labels = []
    for c in ctrls:
        labels.extend(k for k in values[c] if k not in labels)
    fig, axs = _figure(size=(7.0, 3.5), target=target)
    ax = axs[0, 0]
    width = 0.8 / max(len(ctrls), 1)
    x = np.arange(len(labels))
    for k, c in enumerate(ctrls):
        h = [values[c].get(lab, np.nan) for lab in labels]
        ax.bar(x + (k - (len(ctrls) - 1) / 2) * width, h, width, label=c, color=f"C{k}")
    ax.set_xticks(x, labels)
    if log:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    ax.set_title(title or "Every controller on every task")
    return fig


@_shared_doc
def fig_bode(sys, margins=True, *, freq_range_Hz=None, n_points=600, target=None, title=None):
    """Bode plot (magnitude in dB, phase in degrees, frequency in Hz) of an LTI system.

    Parameters
    ----------
    sys : control.LTI
        SISO or MIMO; MIMO systems get one line per input/output pair.
    margins : bool
        For a SISO ``sys`` read as a loop transfer function: mark the gain and phase
        margins (when finite) from ``control.stability_margins``.
    freq_range_Hz : (float, float), optional
        Default from two decades below to one above the system's poles and zeros.
    n_points : int, optional
        Frequencies, spaced logarithmically.
    %(target)s
    %(title)s

    %(returns)s

    Raises
    ------
    ConfigError
        If the frequency range is not increasing, positive and finite.
    """
    import control

    if freq_range_Hz is None:
        roots = np.concatenate([np.atleast_1d(control.poles(sys)), np.atleast_1d(control.zeros(sys))])
        if sys.isdtime(strict=True):
            roots = np.log(roots[roots != 0].astype(complex)) / sys.dt
        mags = np.abs(roots[np.isfinite(roots) & (np.abs(roots) > 0)]) / (2 * np.pi)
        lo, hi = (mags.min() / 100, mags.max() * 10) if mags.size else (0.1, 1e4)
        if sys.isdtime(strict=True):
            hi = min(hi, 0.499 / sys.dt)
    else:
        lo, hi = freq_range_Hz
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ConfigError(f"freq_range_Hz must be increasing, positive and finite, got {(lo, hi)}")
    f = np.geomspace(lo, hi, n_points)
    resp = control.frequency_response(sys, 2 * np.pi * f)
    mag = np.asarray(resp.magnitude).reshape(sys.noutputs, sys.ninputs, -1)
    ph = np.asarray(resp.phase).reshape(sys.noutputs, sys.ninputs, -1)
    fig, axs = _figure(2, 1, size=(7.0, 5.0), target=target, sharex=True)
    am, ap = axs[0, 0], axs[1, 0]
    siso = sys.ninputs == 1 and sys.noutputs == 1
    for o in range(sys.noutputs):
        for i in range(sys.ninputs):
            label = None if siso else f"{sys.input_labels[i]} -> {sys.output_labels[o]}"
            am.semilogx(f, 20 * np.log10(mag[o, i]), lw=1.0, label=label)
            ap.semilogx(f, np.degrees(np.unwrap(ph[o, i])), lw=1.0, label=label)
    if margins and siso:
        # (gain margin, phase margin, stability margin, and the frequencies of each); the
        # fall-back to the frequency-response method is what a plot wants anyway
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="stability_margins: Falling back", category=UserWarning)
            gm, pm, _, wcg, wcp, _ = control.stability_margins(sys)
        if np.isfinite(gm) and np.isfinite(wcg) and wcg > 0:
            am.axvline(wcg / (2 * np.pi), color="C3", ls=":", lw=1.0,
                       label=f"gain margin {20 * np.log10(gm):.1f} dB at {wcg / (2 * np.pi):.3g} Hz")
        if np.isfinite(pm) and np.isfinite(wcp) and wcp > 0:
            ap.axvline(wcp / (2 * np.pi), color="C2", ls=":", lw=1.0,
                       label=f"phase margin {pm:.1f} deg at {wcp / (2 * np.pi):.3g} Hz")
    am.set_ylabel("magnitude (dB)")
    ap.set_ylabel("phase (deg)")
    ap.set_xlabel("frequency (Hz)")
    for ax in (am, ap):
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small")
    am.set_title(title or f"Bode plot: {sys.name}")
    return fig


# ---------------------------------------------------------------- text and tables
def draw_text(ax, y, text, *, fontsize=9.0, height_in, width_chars=100, weight="normal",
              family=None, color="black", indent=0.0):
    """Write ``text`` (wrapped at ``width_chars``) on an axes used as a page, from ``y`` down.

    Parameters
    ----------
    ax : matplotlib Axes
        An axes with its axis off, covering the text part of a page.
    y : float
        Top of the text in axes fraction (1 = top).
    text : str
        The text; each line break starts a paragraph, a blank line leaves a line free.
    fontsize : float, optional
        Font size (pt).
    height_in : float
        The axes' height in inches, so that lines are spaced in points.
    width_chars : int, optional
        Wrap width in characters.
    weight : str, optional
        Font weight.
    family : str, optional
        Font family (default matplotlib's).
    color : str, optional
        Text colour.
    indent : float, optional
        Left edge in axes fraction.

    Returns
    -------
    float
        The ``y`` below the text.
    """
    line_h = fontsize * 1.38 / 72.0 / height_in
    for para in str(text).split("\n"):
        lines = textwrap.wrap(para, width_chars) if para.strip() else [""]
        for ln in lines:
            ax.text(indent, y, ln, transform=ax.transAxes, fontsize=fontsize, va="top", ha="left",
                    weight=weight, family=family, color=color)
            y -= line_h
    return y


def freeze_layout(fig, decimals=7):
    """Run a figure's constrained layout once, round every position it chose, and switch it off.

    The layout solver (kiwisolver) can land one ulp apart from one run to the next (its
    internal order follows memory addresses), which changes the tenth decimal of a
    coordinate in a PDF, or the sign of a zero ("-0"); rounded to ``decimals`` of the figure
    size (and -0 made 0), the positions and so the bytes are the same in every run.

    Parameters
    ----------
    fig : matplotlib Figure
        A figure with the constrained layout engine.
    decimals : int, optional
        Decimals of the figure fraction kept.
    """
    from matplotlib.transforms import Bbox
    fig.get_layout_engine().execute(fig)          # the layout part of a draw, without drawing

    def walk(f):
        for ax in f.axes:
            b = ax.get_position(original=False)
            ax.set_position(Bbox(np.round(b.get_points(), decimals) + 0.0), which="both")
        for sf in f.subfigs:
            pts = np.round(sf.bbox_relative.get_points(), decimals) + 0.0
            sf.bbox_relative.p0 = pts[0]
            sf.bbox_relative.p1 = pts[1]
            walk(sf)

    walk(fig)
    # no engine at all: "none" leaves a placeholder engine, for which savefig draws the whole
    # page once more, without rendering, before drawing it into the PDF (a third of its time)
    fig.set_layout_engine(None)
    assert fig.get_layout_engine() is None, "rcParams figure.autolayout or constrained_layout.use is on"


def draw_table(ax, y, columns, rows, *, height_in, width_in, fontsize=8.0, align=None,
               highlight=None, char_width_em=0.56):
    """Draw a table on an axes used as a page, its top at ``y`` (axes fraction).

    Parameters
    ----------
    ax : matplotlib Axes
        An axes with its axis off, covering the text part of a page.
    y : float
        Top of the table in axes fraction.
    columns : sequence of str
        Header cells.
    rows : sequence of sequences of str
        Body cells, already formatted (the numbers a report prints).
    height_in, width_in : float
        Size of the axes in inches: rows are spaced and columns sized in points, so a
        table looks the same on any page.
    align : sequence of {"left", "right", "center"}, optional
        Per column (default: first column left, the others right).
    highlight : sequence of bool, optional
        Rows drawn on a light red background (e.g. a failed condition).
    fontsize : float, optional
        Font size (pt).  Where the columns at this size are wider than the axes, the headers
        go on two lines, and if that is not enough the font is made smaller.
    char_width_em : float, optional
        Width of one character in ems, to size the columns from their longest cell.

    Returns
    -------
    float
        The ``y`` below the table.

    Raises
    ------
    ConfigError
        If a row has not one cell per column.
    """
    from matplotlib.patches import Rectangle
    from matplotlib.table import Table

    ncol = len(columns)
    rows = [[str(c) for c in r] for r in rows]
    if any(len(r) != ncol for r in rows):
        raise ConfigError(f"every row must have {ncol} cells")
    if align is None:
        align = ["left"] + ["right"] * (ncol - 1)
    columns = [str(c) for c in columns]

    def sized(headers):
        em = fontsize / 72.0 / width_in               # one em as a fraction of the width
        return np.array([max(max(len(line) for line in headers[c].split("\n")) * (char_width_em + 0.08),
                             max([len(r[c]) for r in rows] or [0]) * char_width_em) + 1.6
                         for c in range(ncol)]) * em
    widths = sized(columns)
    if widths.sum() > 1.0:           # wider than the page: headers on two lines, then a smaller font
        columns = [_two_lines(c) for c in columns]
        widths = sized(columns)
    if widths.sum() > 1.0:
        fontsize /= widths.sum()
        widths /= widths.sum()
    row_h = fontsize * 1.8 / 72.0 / height_in
    head_h = row_h * (1.0 + 0.75 * max(c.count("\n") for c in columns))
    total_h = head_h + len(rows) * row_h
    table = Table(ax, bbox=[0.0, y - total_h, float(widths.sum()), total_h])
    for r, cells in enumerate([columns] + rows):
        h = head_h if r == 0 else row_h
        top = y if r == 0 else y - head_h - (r - 1) * row_h
        for c, text in enumerate(cells):
            cell = table.add_cell(r, c, width=float(widths[c]), height=h, text=text,
                                  loc=align[c], edgecolor="0.6")
            cell.visible_edges = "BT" if r == 0 else "B"      # rules only: cells with open edges do not fill
            cell.set_linewidth(0.4)
            cell.PAD = 0.02
            if r == 0:
                cell.get_text().set_weight("bold")
        shade = "0.92" if r == 0 else ("#fbdcdc" if highlight is not None and highlight[r - 1] else None)
        if shade:
            ax.add_patch(Rectangle((0.0, top - h), float(widths.sum()), h, transform=ax.transAxes,
                                   facecolor=shade, edgecolor="none", zorder=0.5, gid="table-shade"))
    table.set_zorder(1.0)                                     # above the shading
    table.auto_set_font_size(False)
    table.set_fontsize(fontsize)
    ax.add_table(table)
    return y - total_h


def _two_lines(header):
    """A header broken at the space that leaves its longer line shortest (one word stays one line)."""
    words = header.split(" ")
    if len(words) < 2:
        return header
    k = min(range(1, len(words)), key=lambda k: max(len(" ".join(words[:k])), len(" ".join(words[k:]))))
    return " ".join(words[:k]) + "\n" + " ".join(words[k:])

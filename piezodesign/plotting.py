"""Figures from result objects (matplotlib), one small function per figure.

Every function builds a :class:`matplotlib.figure.Figure` directly and returns it: no
pyplot, no global state, nothing shown.  Save with :func:`save_figure` (atomic write) or
``fig.savefig``; assemble reports with ``PdfPages``.  Positions are in um, voltages in V,
time in s; axes are labelled with their units.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.figure import Figure

from .errors import ConfigError
from .fileio import write_atomic

__all__ = ["fig_coupling_effect", "fig_tracking", "fig_voltage", "fig_planar", "fig_bode",
           "save_figure"]

UM = "\u00b5m"
_AXES = "XY"


def _figure(nrows=1, ncols=1, size=(7.0, 4.0), **kw):
    fig = Figure(figsize=size, layout="constrained")
    axs = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axs


def _axis_index(axis):
    if axis not in (0, 1):
        raise ConfigError(f"axis must be 0 (X) or 1 (Y), got {axis!r}")
    return axis


def save_figure(fig, path, *, dpi=120, format=None):
    """Write ``fig`` to ``path`` atomically (format from the suffix unless given)."""
    buf = io.BytesIO()
    fmt = format or str(path).rsplit(".", 1)[-1].lower()
    fig.savefig(buf, format=fmt, dpi=dpi)
    write_atomic(path, buf.getvalue())
    return path


def fig_coupling_effect(result_without_y, result_with_y, axis=0, settle_s=0.0):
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
    """
    i = _axis_index(axis)
    fig, axs = _figure()
    ax = axs[0, 0]
    other = _AXES[1 - i]
    for res, label in ((result_without_y, f"{other} held"), (result_with_y, f"{other} actuated")):
        sel = res.t_s >= settle_s
        if not np.any(sel):
            raise ConfigError(f"settle_s = {settle_s} leaves no samples of a {res.t_s[-1]:g} s run")
        e = res.error_um[sel, i]
        rms = float(np.sqrt(np.mean(e ** 2)))
        ax.plot(res.t_s[sel], e, lw=0.8, label=f"{label} (RMS {rms:.3g} {UM})")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{_AXES[i]} tracking error ({UM})")
    ax.set_title(f"Effect of axis coupling on the {_AXES[i]} tracking error")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


def fig_tracking(result, axis=0):
    """Reference and position (top) and tracking error (bottom), Figs. 11-13 style."""
    i = _axis_index(axis)
    fig, axs = _figure(2, 1, size=(7.0, 5.0), sharex=True)
    top, bottom = axs[0, 0], axs[1, 0]
    name = _AXES[i]
    top.plot(result.t_s, result.ref_um[:, i, 0], "k--", lw=1.0, label="reference")
    top.plot(result.t_s, result.x_um[:, i], lw=0.9, label="position")
    top.set_ylabel(f"{name} position ({UM})")
    top.legend(loc="best")
    top.set_title(f"{result.controller or 'controller'}: {result.reference or 'reference'}")
    bottom.plot(result.t_s, result.error_um[:, i], lw=0.8, color="C3", label="error")
    bottom.set_ylabel(f"{name} tracking error ({UM})")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="best")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
    return fig


def fig_voltage(result):
    """Commanded and applied voltage of each axis (Fig. 14)."""
    fig, axs = _figure(2, 1, size=(7.0, 5.0), sharex=True)
    for i in range(2):
        ax = axs[i, 0]
        ax.plot(result.t_s, result.v_cmd_V[:, i], lw=0.9, label="commanded")
        ax.plot(result.t_s, result.v_applied_V[:, i], lw=0.8, ls="--", label="applied")
        ax.set_ylabel(f"{_AXES[i]} voltage (V)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
    axs[1, 0].set_xlabel("time (s)")
    axs[0, 0].set_title("Control input")
    return fig


def fig_planar(result):
    """Planar trajectory, reference and actual (Fig. 19)."""
    fig, axs = _figure(size=(5.5, 5.0))
    ax = axs[0, 0]
    ax.plot(result.ref_um[:, 0, 0], result.ref_um[:, 1, 0], "k--", lw=1.0, label="reference")
    ax.plot(result.x_um[:, 0], result.x_um[:, 1], lw=0.9, label="position")
    ax.set_xlabel(f"X ({UM})")
    ax.set_ylabel(f"Y ({UM})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("Planar trajectory")
    return fig


def fig_bode(sys, margins=True, *, freq_range_Hz=None, n_points=600):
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
    fig, axs = _figure(2, 1, size=(7.0, 5.0), sharex=True)
    am, ap = axs[0, 0], axs[1, 0]
    siso = sys.ninputs == 1 and sys.noutputs == 1
    for o in range(sys.noutputs):
        for i in range(sys.ninputs):
            label = None if siso else f"{sys.input_labels[i]} -> {sys.output_labels[o]}"
            am.semilogx(f, 20 * np.log10(mag[o, i]), lw=1.0, label=label)
            ap.semilogx(f, np.degrees(np.unwrap(ph[o, i])), lw=1.0, label=label)
    if margins and siso:
        # (gain margin, phase margin, stability margin, and the frequencies of each)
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
    am.set_title(f"Bode plot: {sys.name}")
    return fig

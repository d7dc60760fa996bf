"""The robustness study's figures and its PDF (``DIR/robustness.pdf``).

Pages: the summary (per controller and task: cases, the fractions that stay stable, track
and satisfy the stability conditions, RMS quantiles; failures by status), the
distributions of RMS and max error, RMS against each sampled figure, the worst cases with
their parameters, and for a gain sweep the region of gains where the conditions hold
beside the region that tracks.  Every figure takes the study's rows (plain dicts, as
:func:`~piezodesign.study.robustness_engine.read_rows` returns them).  With
``SOURCE_DATE_EPOCH`` set, two runs give identical files.
"""

from __future__ import annotations

import io
import math

import numpy as np
from matplotlib.figure import Figure

from piezodesign.io import files as fileio
from piezodesign.plotting import UM, draw_table, draw_text, freeze_layout
from piezodesign.study.robustness import DEFAULT_TRACK_RMS_UM, summarize

__all__ = ["PAGE_IN", "summary_rows", "fig_distributions", "fig_sensitivity", "fig_gain_regions",
           "worst_cases", "write_pdf"]

PAGE_IN = (8.27, 11.69)
_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]
_RC = {"font.size": 9.0, "axes.titlesize": 9.5, "axes.labelsize": 9.0, "xtick.labelsize": 8.0,
       "ytick.labelsize": 8.0, "legend.fontsize": 8.0, "pdf.fonttype": 42, "font.family": "DejaVu Sans",
       "lines.linewidth": 1.0}
SENSITIVITY = (("natural_freq_factor", "resonance factor"), ("mass_factor", "moving-mass factor"),
               ("damping_ratio", "damping ratio"), ("hysteresis_gain_factor", "hysteresis gain factor"),
               ("extra_delay_samples", "extra delay (periods)"), ("coupling_factor", "coupling factor"))


def _fmt(x, spec=".3g"):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def _pct(x):
    return "-" if x is None else f"{100 * x:.0f} %"


def summary_rows(summary):
    """The summary table's columns and formatted rows.

    Parameters
    ----------
    summary : Summary
        What :func:`~piezodesign.study.robustness.summarize` returned.

    Returns
    -------
    columns : list of str
    rows : list of list of str
    """
    cols = ["controller", "task", "cases", "failed", "stable", "tracks", "bound holds",
            f"median RMS ({UM})", f"95 % RMS ({UM})", f"95 % max ({UM})"]
    rows = [[g["controller"], g["task"], str(g["n"]), str(g["n_failed"]), _pct(g["stable"]), _pct(g["tracks"]),
             _pct(g["bound_holds"]), _fmt(g["rms_median_um"]), _fmt(g["rms_p95_um"]), _fmt(g["max_p95_um"])]
            for g in summary.groups]
    return cols, rows


def _groups(rows):
    out = {}
    for r in rows:
        out.setdefault((r["controller"], r["task"]), []).append(r)
    return out


def fig_distributions(rows, track_rms_um=DEFAULT_TRACK_RMS_UM, *, target=None):
    """Histograms of the RMS and the max error of the finished cases, one colour per controller and task.

    Parameters
    ----------
    rows : sequence of dict
    track_rms_um : float
        The tracking threshold, drawn on the RMS panel.
    target : Figure or SubFigure, optional

    Returns
    -------
    Figure or SubFigure
    """
    fig = Figure(figsize=(7.0, 5.0), layout="constrained") if target is None else target
    axs = fig.subplots(2, 1)
    vals = [r[k] for r in rows for k in ("rms_um", "max_um") if r[k] is not None and r[k] > 0]
    lo, hi = (min(vals), max(vals)) if vals else (1e-3, 1.0)
    bins = np.logspace(math.log10(lo) - 0.05, math.log10(hi) + 0.05, 31)
    for ax, key, name in zip(axs, ("rms_um", "max_um"), ("RMS error", "max error")):
        for k, ((c, t), g) in enumerate(_groups(rows).items()):
            v = [r[key] for r in g if r["status"] in ("ok", "unstable") and r[key] is not None and r[key] > 0]
            if v:
                ax.hist(v, bins=bins, histtype="step", color=_COLOURS[k % len(_COLOURS)], label=f"{c}, {t}")
        ax.set_xscale("log")
        ax.set_xlabel(f"{name} ({UM}), worst axis")
        ax.set_ylabel("cases")
        if key == "rms_um":
            ax.axvline(track_rms_um, color="0.4", ls="--", lw=0.8, label=f"tracking threshold {track_rms_um:g} {UM}")
        ax.legend(loc="upper right")
    axs[0].set_title("Distribution of the tracking error over the sampled stages")
    return fig


def fig_sensitivity(rows, *, target=None):
    """RMS error against each sampled figure of the stage (one panel each, one colour per controller and task).

    Parameters
    ----------
    rows : sequence of dict
    target : Figure or SubFigure, optional

    Returns
    -------
    Figure or SubFigure
    """
    fig = Figure(figsize=(7.0, 7.0), layout="constrained") if target is None else target
    axs = fig.subplots(3, 2)
    for ax, (key, name) in zip(axs.ravel(), SENSITIVITY):
        for k, ((c, t), g) in enumerate(_groups(rows).items()):
            pts = [(r[key], r["rms_um"]) for r in g if r[key] is not None and r["rms_um"] is not None]
            if pts:
                x, y = np.array(pts, float).T
                ax.scatter(x, y, s=6, color=_COLOURS[k % len(_COLOURS)], label=f"{c}, {t}")
        ax.set_yscale("log")
        ax.set_xlabel(name)
        ax.set_ylabel(f"RMS ({UM})")
    axs[0, 0].legend(loc="best")
    fig.suptitle("RMS error against each figure of the sampled stage")
    return fig


def fig_gain_regions(rows, gain_x, gain_y=None, track_rms_um=DEFAULT_TRACK_RMS_UM, *, target=None):
    """A gain sweep: where the stability conditions hold, beside where the controller tracks.

    Each grid point (factors of the designed gains) is coloured by the fraction of its
    cases with the conditions holding (left) and the fraction that track (right).

    Parameters
    ----------
    rows : sequence of dict
    gain_x : str
        Swept gain on the x axis (a :data:`~piezodesign.study.robustness.GAIN_NAMES` name).
    gain_y : str, optional
        Swept gain on the y axis (None: one row).
    track_rms_um : float
    target : Figure or SubFigure, optional

    Returns
    -------
    Figure or SubFigure
    """
    fig = Figure(figsize=(7.0, 3.6), layout="constrained") if target is None else target
    axs = fig.subplots(1, 2)
    pts = {}
    for r in rows:
        fx = r.get(f"gain_{gain_x}")
        if fx is None:
            continue
        fy = r.get(f"gain_{gain_y}") if gain_y else 1.0
        p = pts.setdefault((fx, fy), {"n": 0, "bound": 0, "judged": 0, "tracks": 0})
        p["n"] += 1
        if r["bound_holds"] is not None:
            p["judged"] += 1
            p["bound"] += bool(r["bound_holds"])
        p["tracks"] += bool(r["status"] == "ok" and r["rms_um"] is not None and r["rms_um"] < track_rms_um)
    keys = sorted(pts)
    x = np.array([k[0] for k in keys], float)
    y = np.array([k[1] for k in keys], float)
    for ax, what, title in ((axs[0], "bound", "stability conditions hold"), (axs[1], "tracks",
                                                                               f"tracks (RMS < {track_rms_um:g} {UM})")):
        den = [pts[k]["judged"] if what == "bound" else pts[k]["n"] for k in keys]
        frac = np.array([pts[k][what] / d if d else np.nan for k, d in zip(keys, den)], float)
        sc = ax.scatter(x, y, c=frac, cmap="RdYlGn", vmin=0.0, vmax=1.0, s=120, marker="s", edgecolors="0.3")
        ax.set_xscale("log")
        if gain_y:
            ax.set_yscale("log")
        else:
            ax.set_yticks([])
        ax.set_xlabel(f"{gain_x} / designed")
        ax.set_ylabel(f"{gain_y} / designed" if gain_y else "")
        ax.set_title(title)
    fig.colorbar(sc, ax=list(axs), label="fraction of cases")
    return fig


def worst_cases(rows, n=12):
    """The worst cases: failed ones first, then by RMS, with their parameters.

    Parameters
    ----------
    rows : sequence of dict
    n : int
        How many.

    Returns
    -------
    columns : list of str
    table : list of list of str
    """
    def key(r):
        return (r["status"] == "ok", -(r["rms_um"] if r["rms_um"] is not None else math.inf), r["case_id"])

    gains = sorted({k for r in rows for k in r if k.startswith("gain_")})
    cols = ["case", "controller", "status", f"RMS ({UM})", f"max ({UM})", "bound", "f_n", "mass", "zeta",
            "hyst", "delay", "coupl"] + [g[5:] for g in gains]
    out = []
    for r in sorted(rows, key=key)[:n]:
        out.append([str(r["case_id"]), r["controller"], r["status"], _fmt(r["rms_um"]), _fmt(r["max_um"]),
                    {True: "holds", False: "fails", None: "-"}[r["bound_holds"]],
                    _fmt(r["natural_freq_factor"]), _fmt(r["mass_factor"]), _fmt(r["damping_ratio"]),
                    _fmt(r["hysteresis_gain_factor"]), str(r["extra_delay_samples"]), _fmt(r["coupling_factor"])]
                   + [_fmt(r[g]) for g in gains])
    return cols, out


def _text_page(pdf, title, blocks):
    fig = Figure(figsize=PAGE_IN)
    ax = fig.add_axes((0.07, 0.05, 0.86, 0.9))
    ax.axis("off")
    h, w = 0.9 * PAGE_IN[1], 0.86 * PAGE_IN[0]
    y = draw_text(ax, 1.0, title, fontsize=13, weight="bold", height_in=h)
    for kind, content in blocks:
        y -= 0.01
        if kind == "text":
            y = draw_text(ax, y, content, height_in=h, width_chars=105)
        else:
            cols, rows = content
            y = draw_table(ax, y, cols, rows, height_in=h, width_in=w, fontsize=7.0)
    pdf.savefig(fig)


def _figure_page(pdf, title, draw, height=0.94):
    fig = Figure(figsize=PAGE_IN, layout="constrained")
    top, body, _ = fig.subfigures(3, 1, height_ratios=(0.06, height, 1.0 - height))
    top.text(0.02, 0.5, title, fontsize=12, weight="bold", va="center")
    draw(body)
    freeze_layout(fig)      # the same bytes from every write (plotting.freeze_layout)
    pdf.savefig(fig)


def write_pdf(rows, path, *, manifest=None, track_rms_um=DEFAULT_TRACK_RMS_UM):
    """Write the study's PDF atomically.

    Parameters
    ----------
    rows : sequence of dict
        The study's rows.
    path : path-like
        The PDF (replaced only when it is whole).
    manifest : dict, optional
        What identifies the study (``study.json``), printed on the first page.
    track_rms_um : float
        The tracking threshold.

    Returns
    -------
    Summary
        What the first page shows.
    """
    import matplotlib
    from matplotlib.backends.backend_pdf import PdfPages

    rows = list(rows)
    summary = summarize(rows, track_rms_um)
    buf = io.BytesIO()
    with matplotlib.rc_context(_RC), PdfPages(buf, metadata={"Title": "piezodesign robustness study",
                                                            "Creator": "piezodesign"}) as pdf:
        info = []
        if manifest:
            u = manifest.get("uncertainty", {})
            info.append(f"{manifest.get('n_cases', len(rows))} cases from {manifest.get('n_samples')} members of the "
                        f"uncertainty set (seed {manifest.get('seed')}), controllers "
                        f"{', '.join(manifest.get('controllers', []))}, tasks {', '.join(manifest.get('tasks', []))}"
                        f"{', redesigned on each member' if manifest.get('redesign') else ', designed once on the nominal stage'}"
                        f"; stage: {manifest.get('stage', 'default')}.")
            info.append("Uncertainty set: " + ", ".join(f"{k} = {v}" for k, v in u.items()) + ".")
        info.append(f"Stable: the run finished with its largest error below "
                    f"{(manifest or {}).get('unstable_um', '-')} {UM}.  Tracks: stable with an RMS error below "
                    f"{track_rms_um:g} {UM} on the worst axis.  Bound holds: the stability conditions hold on the "
                    "member (judged for the sliding-mode controllers only; '-' where none was judged).")
        fails = ", ".join(f"{k}: {v}" for k, v in sorted(summary.failures.items())) or "none"
        info.append(f"Cases not ok by status: {fails}.")
        _text_page(pdf, "Robustness study", [("text", "\n".join(info)), ("table", summary_rows(summary))])
        _figure_page(pdf, "Tracking error over the sampled stages", lambda f: fig_distributions(rows, track_rms_um,
                                                                                               target=f))
        _figure_page(pdf, "Sensitivity to each figure of the stage", lambda f: fig_sensitivity(rows, target=f))
        reasons = sorted({r["reason"] for r in rows if r["status"] != "ok"})[:8]
        _text_page(pdf, "The worst cases", [("table", worst_cases(rows, 25))]
                   + ([("text", "Reasons:\n" + "\n".join(reasons))] if reasons else []))
        gains = sorted({k[5:] for r in rows for k in r if k.startswith("gain_")})
        if gains:
            _figure_page(pdf, "Gain sweep: where the conditions hold, where it tracks",
                         lambda f: fig_gain_regions(rows, gains[0], gains[1] if len(gains) > 1 else None,
                                                    track_rms_um, target=f), height=0.45)
    fileio.write_atomic(path, buf.getvalue())
    return summary

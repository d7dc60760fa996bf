"""The report's pages of the runs the design has not seen and of the uncertainty corners.

Four drawing functions (registered in :data:`piezodesign.study.report.pages.PAGES`): the margins
of every designed loop at the corners of the uncertainty set, the steps, the band-limited random
reference, and the tracking frequency response beside the noise-to-position response.  Numbers
come from ``metrics["corners"]`` and ``metrics["unseen"]`` (:mod:`piezodesign.study.unseen`),
each printed through the recording formatter; a time that was not reached or a margin that does
not exist is printed in words, never as a number.
"""

from __future__ import annotations

import numpy as np

from piezodesign.study.registry import LABELS as CONTROLLERS
from piezodesign.study.report.layout import MAX_POINTS

__all__ = ["corners_page", "steps_page", "random_page", "frequency_page"]

_MARKERS = {"SMC+RBF": "o", "SMC alone": "v", "SMC+RBF paper gains": "x", "PD": "s", "PI": "D"}


def _colour(label):
    return f"C{CONTROLLERS.index(label) % 10}" if label in CONTROLLERS else "0.3"


def _num_or(num, value, path, fmt, missing):
    """The number at ``path`` formatted (and recorded), or ``missing`` when it is None."""
    return missing if value is None else num(*path, fmt=fmt)


# ---------------------------------------------------------------- corners
def corners_page(ctx, page):
    """The margins at every corner of the uncertainty set, per designed loop and axis.

    Parameters
    ----------
    ctx : PageContext
    page : Page
    """
    num, cm = ctx.numbers, ctx.metrics["corners"]
    lim = cm["limits"]
    axs = page.plot.subplots(2, 1, sharex=True)
    for name, fill in (("x", True), ("y", False)):
        for label, e in cm["axes"][name].items():
            k = np.arange(len(e["corners"]))
            for ax, key in ((axs[0], "max_sensitivity"), (axs[1], "phase_margin_deg")):
                v = np.array([np.nan if c[key] is None else c[key] for c in e["corners"]], float)
                ax.plot(k, v, _MARKERS.get(label, "o"), ms=3.5, color=_colour(label),
                        mfc=_colour(label) if fill else "none", label=f"{label} {name.upper()}")
    if lim["max_sensitivity"] is not None:
        axs[0].axhline(lim["max_sensitivity"], color="k", ls="--", lw=0.8, label="limit")
    if lim["phase_margin_deg"] is not None:
        axs[1].axhline(lim["phase_margin_deg"], color="k", ls="--", lw=0.8, label="limit")
    axs[0].set_ylabel("sensitivity peak Ms")
    axs[1].set_ylabel("phase margin (deg)")
    axs[1].set_xlabel("corner (0: nominal)")
    axs[0].set_title("Each designed loop at each corner of the uncertainty set (filled X, open Y)")
    for ax in axs:
        ax.grid(True, alpha=0.3)
    axs[0].legend(fontsize="x-small", ncol=4, loc="best")
    rows = []
    for name in "xy":
        for label, e in cm["axes"][name].items():
            base = ("corners", "axes", name, label)
            cells = [name.upper(), label, num(*base, "n_corners", fmt="d")]
            for key, fmt in (("gain_margin_dB", ".2f"), ("phase_margin_deg", ".1f"), ("max_sensitivity", ".3f")):
                cells.append(_num_or(num, e["nominal"][key], base + ("nominal", key), fmt, "infinite"))
                worst = _num_or(num, e["worst"][key], base + ("worst", key), fmt, "infinite")
                at = e["worst_at"][key]
                cells.append(worst if at is None else f"{worst} ({at})")
            rows.append(cells)
    page.table(["axis", "loop", "corners", "GM nominal (dB)", "GM worst (dB)", "PM nominal (deg)",
                "PM worst (deg)", "Ms nominal", "Ms worst"], rows, fontsize=7.0,
               align=["left", "left"] + ["right"] * 7)
    page.text(f"Limits (DesignSpec): gain margin at least {num('corners', 'limits', 'gain_margin_dB', fmt='g')} dB, "
              f"phase margin at least {num('corners', 'limits', 'phase_margin_deg', fmt='g')} deg, Ms at most "
              f"{num('corners', 'limits', 'max_sensitivity', fmt='g')}. Each loop is linearised and discrete (ZOH plant, "
              "its delay, the controller the kernel runs: controllers.robust), read exactly at every corner of the "
              "set (resonance, damping, mass, hysteresis gain, one more period of delay), the nominal first; the "
              "corner named in brackets is where the worst value occurs. An infinite margin: the loop never "
              "crosses the negative real axis (GM) or 0 dB (PM).", size=8.3)
    named = {}
    for name in "xy":
        for e in cm["axes"][name].values():
            for at in e["worst_at"].values():
                if at is not None and at not in named:
                    named[at] = next(c for c in e["corners"] if c["label"] == at)
    if named:
        page.text("The worst corners: " + "; ".join(
            f"{at}: f_n {c['natural_freq_Hz']:.4g} Hz, zeta {c['zeta']:.3g}, gain {c['gain']:.3g}, delay "
            f"{c['delay_samples']:d}" for at, c in sorted(named.items(), key=lambda kv: kv[0])) + ".", size=8.3)
    page.text(f"Not in this report: the corners' RMS in the nonlinear simulation ({cm['rms_ratio']['reason']}).",
              size=8.3, color="0.25")
    refused = [c for c, r in ctx.metrics.get("refused", {}).items() if r["design"] == c]
    if refused:
        page.text(f"Refused, so not in the table: {', '.join(refused)} (no design meets the limits; the summary and "
                  "their pages give the design's error).", size=8.3, color="#a11d1d")


# ---------------------------------------------------------------- steps
def steps_page(ctx, page):
    """Steps of 1, 10 and 100 um on each axis: normalised responses and rise, overshoot, settling.

    Parameters
    ----------
    ctx : PageContext
    page : Page
    """
    num, un = ctx.numbers, ctx.metrics["unseen"]
    st = un["steps"]
    runs = ctx.data.extra["unseen"].step_runs
    amps = st["amplitudes_um"]
    axs = page.plot.subplots(1, len(amps), sharey=True, squeeze=False)[0]
    t0 = st["t0_s"]
    for k, A in enumerate(amps):
        ax = axs[k]
        ref_done = False
        for label in un["controllers"]:
            res = runs.get((label, "x", k))
            if res is None:
                continue
            sel = (res.t_s >= t0 - 0.005) & (res.t_s <= t0 + 0.06)
            pre = (res.t_s >= t0 - 0.01) & (res.t_s < t0)
            if not ref_done:
                r0 = float(np.mean(res.ref_um[pre, 0, 0]))
                ax.plot((res.t_s[sel] - t0) * 1e3, (res.ref_um[sel, 0, 0] - r0) / A, "k--", lw=0.9, label="reference")
                ref_done = True
            y = (res.x_um[sel, 0] - float(np.mean(res.x_um[pre, 0]))) / A
            faint = label == "SMC+RBF paper gains"
            ax.plot((res.t_s[sel] - t0) * 1e3, np.clip(y, -1.0, 3.0), lw=0.5 if faint else 0.9,
                    alpha=0.35 if faint else 1.0, color=_colour(label), label=label)
        ax.set_title(f"X step of {A:.3g} \u00b5m", fontsize=9)
        ax.set_xlabel("time from the step (ms)")
        ax.set_ylim(-0.5, 2.0)
        ax.grid(True, alpha=0.3)
    axs[0].set_ylabel("(x - x before the step) / step")
    axs[0].legend(fontsize="x-small", loc="lower right")
    scaled = [f"{r:g} um scaled to {a:.3g} um" for r, a, s in zip(st["requested_um"], amps, st["scaled"]) if s]
    page.text(f"From the operating point {num('unseen', 'operating_point_um', fmt='.4g')} um (the middle of the usable "
              f"range {num('unseen', 'usable_range_um', 0, fmt='.4g')}-{num('unseen', 'usable_range_um', 1, fmt='.4g')} "
              "um: the travel cut to what the identified models reach over the amplifier range), each step centred on it, "
              "the other axis holding. "
              + ("Every step fits. " if not scaled else f"Scaled to fit: {', '.join(scaled)}. ")
              + "The sliding-mode law reads the reference's velocity and acceleration, so every controller gets the same "
              f"minimum-jerk transition lasting {num('unseen', 'steps', 'transition_s', fmt='.3g')} s (one period of the "
              f"identified resonance; its own 10-90 % rise {num('unseen', 'steps', 'reference_rise_s', fmt='.3g')} s), "
              f"after {num('unseen', 'steps', 't0_s', fmt='g')} s holding the point. Measured on the true position by the "
              "classic definitions, against the response's own levels before and after (mean of the last 10 ms before, "
              "of the last 10 % of the run): rise 10-90 %, overshoot past the final level, settling into 1 % of the "
              "step from the start of the transition; 'no step' where the response's own step is not within "
              "50-150 % of the reference's (a drift, not a step response). 'Final error': the final level minus the "
              "reference's. "
              "Slew: share of the periods at the amplifier's slew limit.", size=8.0)
    rows = []
    for label in un["controllers"]:
        for name in "xy":
            for k, e in enumerate(st["controllers"][label][name]):
                base = ("unseen", "steps", "controllers", label, name, k)
                if e["status"] != "ok":
                    rows.append([label, name.upper(), num(*base, "amplitude_um", fmt="g"), "diverged", "-", "-", "-", "-"])
                    continue
                if not e["follows"]:
                    rise = over = settle = "no step"
                else:
                    rise = "not reached" if e["rise_s"] is None else num(*base, "rise_s", fmt=".3g")
                    over = num(*base, "overshoot_pct", fmt=".3g")
                    settle = "not settled" if e["settling_s"] is None else num(*base, "settling_s", fmt=".3g")
                rows.append([label, name.upper(), num(*base, "amplitude_um", fmt="g"), rise, over, settle,
                             num(*base, "final_error_um", fmt=".3g"), num(*base, "slew_limited_fraction", fmt=".1%")])
    page.table(["controller", "axis", "step (um)", "rise (s)", "overshoot (%)", "settling (s)", "final error (um)",
                "slew"], rows, fontsize=6.6, align=["left", "left"] + ["right"] * 6)


# ---------------------------------------------------------------- random reference
def random_page(ctx, page):
    """The band-limited random reference: error traces and RMS/max per controller, at two centres.

    Parameters
    ----------
    ctx : PageContext
    page : Page
    """
    num, un = ctx.numbers, ctx.metrics["unseen"]
    rnd = un["random"]
    runs = ctx.data.extra["unseen"].random_runs
    axs = page.plot.subplots(2, 1, sharex=True)
    drawn = [c for c in ("SMC+RBF", "PD", "PI") if c in un["controllers"]]
    for ax, where in zip(axs, ("operating_point", "design_centre")):
        for label in drawn:
            res = runs.get((where, label))
            if res is None or rnd["centres"][where]["controllers"][label]["status"] != "ok":
                continue
            sel = res.t_s >= rnd["settle_s"]
            e = res.error_um[sel, 0]
            thin = slice(None, None, max(1, e.size // MAX_POINTS))
            ax.plot(res.t_s[sel][thin], e[thin], lw=0.7, color=_colour(label), label=label)
        ax.set_ylabel("X error (\u00b5m)")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"about {rnd['centres'][where]['centre_um']:.4g} \u00b5m"
                     + (" (the operating point)" if where == "operating_point" else
                        " (the centre of the paper's references, the tasks)"), fontsize=9)
    axs[0].legend(fontsize="x-small", ncol=3, loc="upper right")
    axs[1].set_xlabel("time (s)")
    page.text(f"A Gaussian random-phase multisine (white noise through an ideal low-pass): sines on a "
              f"{num('unseen', 'random', 'df_Hz', fmt='g')} Hz grid up to {num('unseen', 'random', 'f_max_Hz', fmt='g')} Hz "
              f"(a tenth of the identified resonance), RMS {num('unseen', 'random', 'rms_um', fmt='.3g')} um per axis, "
              f"independent on X and Y, seed {num('unseen', 'random', 'seed', fmt='d')}; no design step saw it. The same "
              "draw runs about the operating point and about the centre of the paper's references, "
              f"{num('unseen', 'random', 'design_centre_um', fmt='.3g')} um. Measured after "
              f"{num('unseen', 'random', 'settle_s', fmt='g')} s of {num('unseen', 'random', 'duration_s', fmt='g')} s. "
              f"The traces: {', '.join(drawn)}; every controller is in the table.", size=8.3)
    rows = []
    for label in un["controllers"]:
        for name in "xy":
            cells = [label, name.upper()]
            for where in ("operating_point", "design_centre"):
                e = rnd["centres"][where]["controllers"][label]
                if e["status"] != "ok":
                    cells += ["diverged", "-", "-"]
                    continue
                base = ("unseen", "random", "centres", where, "controllers", label, "axes", name)
                cells += [num(*base, "rms_um", fmt=".3g"), num(*base, "max_um", fmt=".3g"),
                          num(*base, "max_dv_V", fmt=".3g")]
            rows.append(cells)
    page.table(["controller", "axis", "RMS (um)", "max (um)", "max step (V)", "RMS (um)", "max (um)",
                "max step (V)"], rows, fontsize=7.2, align=["left", "left"] + ["right"] * 6)
    page.text("Columns in threes: about the operating point, then about the centre of the paper's references. Max step: "
              "the largest change of the command in one period.", size=8.0)


# ---------------------------------------------------------------- frequency and noise
def frequency_page(ctx, page):
    """The tracking frequency response (measured beside linear, -3 dB marked) and the noise-to-position response.

    Parameters
    ----------
    ctx : PageContext
    page : Page
    """
    num, un = ctx.numbers, ctx.metrics["unseen"]
    fr, nz = un["frequency_response"], un["noise"]
    curves = ctx.data.extra["unseen"].curves
    ax = page.plot.subplots(1, 1)
    for label in un["controllers"]:
        c = curves.get(label, {}).get("x")
        if c is None:
            continue
        col = _colour(label)
        ax.semilogx(c["f_Hz"], 20 * np.log10(np.abs(c["measured"])), _MARKERS.get(label, "o") + "-", ms=3.5, lw=0.6,
                    color=col, label=f"{label} (simulated)")
        if c["linear"] is not None:
            ax.semilogx(c["f_linear_Hz"], 20 * np.log10(np.abs(c["linear"])), "--", lw=0.9, color=col,
                        label=f"{label} (linear)")
        bw = fr["controllers"][label]["x"].get("bandwidth_Hz")
        if bw is not None:
            ax.axvline(bw, color=col, lw=0.6, ls=":")
    ax.axhline(-3.0, color="k", lw=0.8, ls="--")
    ax.text(fr["f_Hz"][0], -2.2, "-3 dB", fontsize=7)
    ax.set_ylim(-50, 30)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|x / x_d| (dB), X axis")
    ax.set_title("Tracking frequency response: stepped sines on the nonlinear stage (markers), linear models (dashed)",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="xx-small", ncol=3, loc="lower left")
    page.text(f"Method: {fr['method']}; {num('unseen', 'frequency_response', 'amplitude_um', fmt='g')} um about "
              f"{num('unseen', 'operating_point_um', fmt='.4g')} um. Linear: python-control on the identified axis "
              "(gain, natural frequency, damping) with the delay and ZOH; PD and PI P (1 + C F) / (1 + P C F) (feedforward "
              "of x_d through the inverse, C on the filtered error), SMC alone P eta F (j w + lambda) / (1 + L); SMC+RBF "
              "has none (its networks' feedforward of the reference is nonlinear), nor has the paper-gains law (sgn). "
              "Dotted: the measured -3 dB bandwidth.", size=8.0)

    def bw(entry, base, key, status_key):
        status = entry.get(status_key)
        if entry.get(key) is not None:
            return num(*base, key, fmt=".4g")
        return {"above": f"above {fr['f_Hz'][-1]:.4g}", "below": f"below {fr['f_Hz'][0]:.4g}"}.get(status, "-")

    rows = []
    for label in un["controllers"]:
        for name in "xy":
            e = fr["controllers"][label][name]
            base = ("unseen", "frequency_response", "controllers", label, name)
            n = nz["controllers"][label]
            nbase = ("unseen", "noise", "controllers", label, "axes", name)
            ne = n["axes"].get(name, {})
            measured = "diverged" if e.get("status") != "ok" else bw(e, base, "bandwidth_Hz", "bandwidth_status")
            linear = (bw(e, base, "bandwidth_linear_Hz", "bandwidth_linear_status")
                      if e.get("bandwidth_linear_status") != "no linear model" else "none")
            peak = num(*base, "peak_dB", fmt=".3g") if e.get("status") == "ok" else "-"
            noise = (num(*nbase, "rms_um", fmt=".3g") if n["status"] == "ok" and "rms_um" in ne else
                     n["status"] if n["status"] != "ok" else "-")
            noise_lin = "none" if ne.get("linear_rms_um") is None else num(*nbase, "linear_rms_um", fmt=".3g")
            rows.append([label, name.upper(), measured, linear, peak, noise, noise_lin])
    page.table(["controller", "axis", "-3 dB simulated (Hz)", "-3 dB linear (Hz)", "peak (dB)",
                "noise RMS (um)", "noise RMS linear (um)"], rows, fontsize=7.0,
               align=["left", "left"] + ["right"] * 5)
    if "SMC+RBF" in un["controllers"]:
        page.text(f"SMC+RBF's networks cover the reachable travel, not only the positions of the paper's references "
                  f"(centre {num('unseen', 'random', 'design_centre_um', fmt='.3g')} um); these sines run about the operating "
                  "point, outside the references. The random-reference page runs the same draw about both.", size=8.0)
    page.text(f"Noise to position (the closed-loop resolution): RMS of the true position due to sensor noise of "
              f"{num('unseen', 'noise', 'sensor_noise_rms_um', fmt='.3g')} um RMS alone: {nz['method']}, measured after "
              f"{num('unseen', 'noise', 'settle_s', fmt='g')} s of {num('unseen', 'noise', 'duration_s', fmt='g')} s. "
              "Linear: sigma ||T||_2 of the complementary sensitivity T = L / (1 + L) (the SMC+RBF loop with its "
              "networks lumped into the integrator K_I). A law at its slew limit on every period moves the same way "
              "with or without noise, so its noise response reads 0.", size=8.0)

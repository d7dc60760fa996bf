"""The report's pages: one drawing function per page, in a registered list (:data:`PAGES`, report order).

Each drawing function takes a :class:`PageContext` (the computed data, the metrics, the
number formatter that records what is printed) and a :class:`~piezodesign.study.report.layout.Page`
to draw on.  :data:`PAGES` says, for each page, its title, the share of the page its figure
takes, and when the report includes it (a page about a task that was not run is left out).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from piezodesign import plotting
from piezodesign.study.registry import LABELS as CONTROLLERS
from piezodesign.study.report.claims import FEEDFORWARD, VERDICTS, count_phrase
from piezodesign.study.report.compute import FIG3_SETTLE_S
from piezodesign.study.report.layout import MAX_POINTS
from piezodesign.study.report.numbers import ok_run
from piezodesign.study.report.unseen_pages import corners_page, frequency_page, random_page, steps_page

__all__ = ["PageContext", "PageSpec", "PAGES", "pages_of"]


@dataclass
class PageContext:
    """What a page's drawing function reads.

    Parameters
    ----------
    data : ReportData
        The computed study (runs and records behind the figures).
    metrics : dict
        The metrics, the summary included.
    numbers : Numbers
        Formats numbers from ``metrics`` and records each one printed.
    contents : list of str
        The titles of the report's pages (the title page lists them).
    """

    data: object
    metrics: dict
    numbers: object
    contents: list = field(default_factory=list)

    @property
    def runs(self):
        """``(controller label, task) -> SimulationResult``."""
        return self.data.results

    @property
    def experiments(self):
        """``metrics["experiments"]``."""
        return self.metrics["experiments"]

    @property
    def stage(self):
        """``metrics["stage"]``."""
        return self.metrics["stage"]

    @property
    def tasks(self):
        """The tasks the report ran, in report order."""
        return self.metrics["report"]["tasks"]

    @property
    def paper_gains_task(self):
        """The task the page of the paper's gains draws: the Y-driven sine when it was run."""
        return "sine_y_driven" if "sine_y_driven" in self.tasks else self.tasks[0]

    @property
    def ablation_task(self):
        """The task the ablation page draws: the Y-driven sine when it was run."""
        return "sine_y_driven" if "sine_y_driven" in self.tasks else self.tasks[0]


_RUN_COLS = ["controller", "axis", "RMS error (um)", "max error (um)", "chattering (V/s)", "largest step (V)"]


def _run_rows(ctx, task, controllers, keys=("rms_um", "max_um", "chatter_v_per_s", "max_dv_V"), fmts=None):
    """Table rows of run metrics, one per controller and axis ("diverged" for a run that did not finish)."""
    fmts = fmts or {}
    rows = []
    for controller in controllers:
        entry = ctx.experiments[task]["controllers"].get(controller)
        if entry is None:
            continue
        if entry["status"] != "ok":       # "diverged", or "refused" (not designed)
            rows.append([controller, "-", entry["status"]] + ["-"] * (len(keys) - 1))
            continue
        for axis in entry["axes"]:
            rows.append([controller, axis.upper()] + [
                ctx.numbers("experiments", task, "controllers", controller, "axes", axis, key,
                            fmt=fmts.get(key, ".3g")) for key in keys])
    return rows


# ---------------------------------------------------------------- title and summary
def _title_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    page.text(metrics["report"]["title"], size=11, weight="bold")
    page.gap()
    page.text(f"Stage: {metrics['report']['stage_source']}.")
    page.text(f"Experiments: {', '.join(ctx.tasks)}; controllers: {', '.join(metrics['report']['controllers'])}.")
    page.text(f"piezodesign {metrics['report']['package_version']}"
           + (f", built {metrics['report']['creation_date']}" if metrics['report']['creation_date'] else "") + ".")
    page.gap()
    page.text("Every number in this report is read from the metrics file written beside it (same name, .json; "
           "schema in reports/metrics_schema.md), produced by the same run. The summary on the next page is "
           "generated from those numbers by fixed thresholds; it is not written in advance.")
    page.gap()
    page.text("What is simulated and what is not: the paper's authors ran a P-615 NanoCube "
           "on a dSPACE DS1104. Here a simulated stage, whose 'true' hysteresis, creep, coupling, noise and "
           "delay differ from the models the controllers are designed with, stands in for it. Every model the "
           "design uses is identified on that stage; the stage's own parameters are never read by the design, "
           "except its control period, delay, travel and amplifier range: the noise, creep and perturbation come "
           "from a hold record run on the stage.")
    page.heading("Contents")
    for k, t in enumerate(ctx.contents, start=1):
        page.text(f"{k:>3}   {t}", size=9)

def _refusal_text(ctx, label):
    """One sentence: ``label`` refused, the limits asked for (recorded) and the design's own error."""
    num, r = ctx.numbers, ctx.metrics["refused"][label]
    limits = (f"gain margin >= {num('refused', label, 'limits', 'gain_margin_dB', fmt='g')} dB, phase margin >= "
              f"{num('refused', label, 'limits', 'phase_margin_deg', fmt='g')} deg and Ms <= "
              f"{num('refused', label, 'limits', 'max_sensitivity', fmt='g')} over {r['limits']['over']}")
    needs = "" if r["design"] == label else f" (it is built from the {r['design']} design)"
    return (f"{label}: refused{needs}. The {r['design']} design of axis {r['axis'].upper()} cannot meet {limits}; "
            f"the design says: {r['error']}.")


def _partial_banner(ctx, page):
    """The partial report's notice: which controllers were refused and why (nothing when none was)."""
    refused = ctx.metrics.get("refused") or {}
    if not refused:
        return
    page.text(f"Partial report: {', '.join(refused)} could not be designed for this stage and the design's "
              "limits (the first statement below says why); their pages say so, and the other controllers' "
              "results follow.", size=9.5, weight="bold", color="#a11d1d")
    page.gap(0.3)


def _refused_page(labels):
    """The drawing of a page whose controllers were refused: what is refused, the limits, the best reached."""
    def refused_page(ctx, page):
        refused = [c for c in labels if c in ctx.metrics["refused"]]
        page.text(f"Refused: {', '.join(refused)} not designed, so this page has no run to show.", size=11,
                  weight="bold", color="#a11d1d")
        page.gap()
        for label in refused:
            page.text(_refusal_text(ctx, label), size=9.0)
            page.gap(0.3)
        page.text("The limits are those of the design file ([design] and [uncertainty], DesignSpec); the error names "
                  "where they fail and the best the design reaches there. The other controllers' pages and the "
                  "comparison (page 11) show what could be designed.", size=8.5, color="0.25")
    return refused_page


def _summary_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    _partial_banner(ctx, page)
    page.text(count_phrase(metrics["summary"], lambda key: num("summary", key, fmt="d")), size=10, weight="bold")
    for statement in metrics["summary"]["statements"]:
        verdict = VERDICTS[statement["agrees"]]
        page.gap(0.3)
        page.text(f"[{verdict.tag}]  {statement['paper']}", size=8.5, weight="bold", color=verdict.color)
        page.text(statement["finding"], size=8.0, indent=0.02)
    design_x = metrics["design"]["axes"]["x"]
    page.gap(0.5)
    if "initial_weights" not in design_x:          # SMC+RBF refused: no set-up to describe
        return
    warm = design_x["initial_weights"] != "zero"
    page.text("How this run's set-up differs from the paper's: the networks start from "
           + ("the offline fit W* of G, not from zero as in the paper: W* is the centre of the set the "
              "weights are kept in, and from zero every task opens with a learning transient (docs/method.md, "
              "4.3, gives the figures)" if warm else "zero weights (as in the paper)")
           + "; a boundary layer, a filtered velocity and bounded adaptation (leakage toward W*, the weights "
           f"projected onto a ball of radius {num('design', 'axes', 'x', 'w_radius_um', fmt='.3g')} um around "
           "it, axis x) replace sgn(S), the raw velocity and the unbounded law of the paper (the 'paper gains' "
           "controller runs without them).",
           size=8.0, color="0.25")

# ---------------------------------------------------------------- 1. the stage
def _stage_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    page.text(f"{ctx.stage['source']}. The two axes are written per unit stiffness (displacement-equivalent inputs, um).")
    rows = []
    for k, label, unit in (("mass_kg", "moving mass", "kg"), ("stiffness_N_per_m", "stiffness", "N/m"),
                           ("damping_N_s_per_m", "damping", "N s/m"), ("natural_freq_Hz", "natural frequency", "Hz"),
                           ("damping_ratio", "damping ratio", "-")):
        rows.append([label, unit] + [num("stage", "axes", a, k, fmt=".4g") for a in "xy"])
    for k, label in (("n_operators", "true hysteresis: play operators"), ("n_deadzones", "true hysteresis: dead-zones")):
        rows.append([label, "-"] + [num("stage", "axes", a, "hysteresis", k, fmt="d") for a in "xy"])
    rows.append(["true hysteresis: rate gain", "s/V"] + [num("stage", "axes", a, "hysteresis", "rate_gain_s_per_V", fmt=".3g") for a in "xy"])
    rows.append(["coupling a_1, a_2 (of the other axis)", "-"] +
                [", ".join(num("stage", "coupling", i, j, fmt=".3g") for j in range(len(ctx.stage["coupling"][i])))
                 or "none" for i in range(2)])
    rows.append(["perturbation amplitude", "um"] + [num("stage", "perturbation_um", i) for i in range(2)])
    rows.append(["perturbation frequency", "Hz"] + [num("stage", "perturbation_freq_Hz", i) for i in range(2)])
    page.table(["per axis", "unit", "X", "Y"], rows)
    page.gap()
    rows = [["control period", "s", num("stage", "control_period_s")],
            ["travel (coupling length scale L)", "um", num("stage", "travel_um")],
            ["creep", "% per decade", num("stage", "creep_pct_per_decade")],
            ["sensor noise", "um RMS", num("stage", "noise_rms_um")],
            ["computation delay", "periods", num("stage", "delay_samples", fmt="d")],
            ["amplifier range", "V", f"{num('stage', 'v_min_V')} to {num('stage', 'v_max_V')}"],
            ["amplifier slew limit", "V/s", num("stage", "slew_V_per_s")]]
    page.table(["stage", "unit", "value"], rows)
    page.heading("Where each figure comes from (Stage.notes)")
    for k, v in ctx.stage["notes"].items():
        page.text(f"{k}: {v}", size=8.3)

# ---------------------------------------------------------------- 2. linear model
def _linear_model_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    plotting.fig_bode(ctx.data.extra["linear"]["stage"], margins=False, target=page.plot,
               title="Stage after inverse compensation, coupling linearised at ("
                     f"{num('linear_model', 'operating_point_um', 0, fmt='g')}, "
                     f"{num('linear_model', 'operating_point_um', 1, fmt='g')}) um")
    page.text("plant.linearize: inputs u_x, u_y (um after the inverse), outputs x, y (um); the off-diagonal lines are "
           "the axis coupling. Creep, delay and noise are not part of this model.")
    lin = metrics["linear_model"]
    rows = []
    for a in "xy":
        for k, z in enumerate(lin["axes"][a]["poles"]):
            rows.append([f"{a.upper()} alone (plant.axis_model)", num("linear_model", "axes", a, "poles", k, 0, fmt=".5g"),
                         num("linear_model", "axes", a, "poles", k, 1, fmt=".5g")])
    for k, z in enumerate(lin["coupled_poles"]):
        rows.append(["coupled 2x2 (plant.linearize)", num("linear_model", "coupled_poles", k, 0, fmt=".5g"),
                     num("linear_model", "coupled_poles", k, 1, fmt=".5g")])
    page.table(["poles (rad/s)", "real part", "imaginary part"], rows)
    page.gap()
    rows = []
    idn = metrics["identification"]["stage"]
    for a in "xy":
        rows.append([a.upper(), num("identification", "stage", a, "true_natural_freq_Hz", fmt=".4g"),
                     num("identification", "stage", a, "natural_freq_Hz", fmt=".4g"),
                     num("identification", "stage", a, "true_damping_ratio", fmt=".3g"),
                     num("identification", "stage", a, "damping_ratio", fmt=".3g"),
                     " / ".join(num("identification", "stage", a, "small_signal_gains", k, fmt=".3g")
                                for k in range(len(idn[a]["small_signal_gains"])))])
    page.table(["axis", "f_n true (Hz)", "f_n identified (Hz)", "zeta true", "zeta identified",
             "small-signal gains through the inverse"], rows)

def _smc_loop_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    plotting.fig_bode(ctx.data.extra["linear"]["loops"]["x"], target=page.plot,
               title="X loop transfer function L(z) of SMC+RBF (smc_design.smc_loop)", freq_range_Hz=(1.0, 4999.0))
    page.text("The sliding-mode loop with the boundary layer made linear, the networks lumped into one integrator of gain "
           "K_I, the velocity filter, the computation delay and the zero-order-hold plant, as the design checks it "
           "(python-control). Margins as designed:")
    rows = []
    for a in "xy":
        loop = metrics["linear_model"]["smc_loop"][a]
        rows.append([a.upper(),
                     num("linear_model", "smc_loop", a, "gain_margin_dB", fmt=".3g") if loop["gain_margin_dB"] is not None else "infinite",
                     num("linear_model", "smc_loop", a, "phase_margin_deg", fmt=".3g") if loop["phase_margin_deg"] is not None else "infinite",
                     num("linear_model", "smc_loop", a, "max_pole_radius", fmt=".5g"),
                     num("linear_model", "smc_loop", a, "w_S_rad_s", fmt=".4g"),
                     num("linear_model", "smc_loop", a, "K_I_per_s", fmt=".4g"),
                     num("linear_model", "smc_loop", a, "gain", fmt=".3g")])
    page.table(["axis", "gain margin (dB)", "phase margin (deg)", "closed-loop max |z|", "w_S (rad/s)",
             "K_I (1/s)", "plant gain"], rows)
    page.gap()
    page.text(f"Required: gain margin at least {num('report', 'design_spec', 'gain_margin_dB', fmt='g')} dB, phase "
           f"margin at least {num('report', 'design_spec', 'phase_margin_deg', fmt='g')} deg (DesignSpec).")

# ---------------------------------------------------------------- 3. identification
def _identification_stage_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    t, v, y, ym, split = ctx.data.extra["ident_records"]["x"]
    top, bottom = page.plot.subfigures(2, 1, height_ratios=[1.0, 1.3])
    plotting.fig_identification_input(t, v, split, target=top, max_points=MAX_POINTS,
                               title="Fig. 9: identification input, X axis (triangle 0-100 V at 0.125 Hz, then minor loops)")
    plotting.fig_hysteresis_fit(t, v, y, ym, split, target=bottom, max_points=MAX_POINTS,
                         title="Fig. 10: identified model against the simulated stage, X axis")
    page.text("The Fig. 9 triangle alone reverses only at 0 and 100 V; minor loops follow it so that the slope after a "
           "mid-range reversal is identified too. The last part (holdout) is never fitted. Errors in % of the output "
           "range of the data they are measured on:")
    rows = []
    for a in "xy":
        rows.append([a.upper(), metrics["identification"]["stage"][a]["kind"],
                     num("identification", "stage", a, "n_operators", fmt="d"),
                     num("identification", "stage", a, "train_rms_pct"), num("identification", "stage", a, "train_max_pct"),
                     num("identification", "stage", a, "holdout_rms_pct"), num("identification", "stage", a, "holdout_max_pct"),
                     num("identification", "stage", a, "output_range_um", fmt=".4g")])
    page.table(["axis", "model", "operators", "train RMS %", "train max %", "holdout RMS %", "holdout max %",
             "range (um)"], rows)
    x_axis = metrics["identification"]["stage"]["x"]
    page.gap()
    page.text(f"The stage's true hysteresis is {x_axis['true_kind']} with "
           f"{num('identification', 'stage', 'x', 'true_n_operators', fmt='d')} operators, so the "
           "identified model is not the true one. Identified coupling a_1, a_2 (true in brackets): "
           + "; ".join(f"{ax.upper()} " + ", ".join(
               f"{num('identification', 'stage', ax, 'coupling', k)} ({num('identification', 'stage', ax, 'true_coupling', k)})"
               for k in range(min(len(metrics['identification']['stage'][ax]['coupling']),
                                  len(metrics['identification']['stage'][ax]['true_coupling']))))
               for ax in "xy") + ".", size=8.5)
    if not all(metrics["identification"]["stage"][ax]["record_matches_fit"] for ax in "xy"):
        page.text("Note: the record drawn here does not reproduce the fit's training error exactly; the table's "
               "numbers are those of the fit.", size=8.5, color="#a11d1d")

def _identification_dbo_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    dbo = metrics["identification"]["dbo"]
    if not dbo["available"]:
        page.text(f"Skipped: {dbo['skipped']}.", size=11, weight="bold", color="#a11d1d")
        page.text("The metrics file records identification.dbo.available = false. Set PIEZODESIGN_DBO_DIR (or "
               "'piezodesign report --data DIR') to include the measured data.")
        return
    t, v, y, ym, split = ctx.data.extra["dbo_record"]
    plotting.fig_hysteresis_fit(t, v, y, ym, split, target=page.plot, max_points=MAX_POINTS,
                         input_label="command (DAQ V)", output_label="sensor (\u00b5m)",
                         title="Asymmetric model against the measured DBO loop (1 Hz sine, 200 Hz sampling)")
    page.text(f"Real measurements of a piezo micromanipulator (shared/data/dbo, MIT licence): "
           f"{dbo['source']}. Rows {num('identification', 'dbo', 'train_rows', 0, fmt='d')} to "
           f"{num('identification', 'dbo', 'train_rows', 1, fmt='d')} (0-based, end excluded) train, rows from "
           f"{num('identification', 'dbo', 'holdout_start_row', fmt='d')} hold out, as scripts/identify_dbo.py; "
           "the lag between command and sensor is chosen from "
           f"{num('identification', 'dbo', 'asymmetric', 'lags_searched', 0, fmt='d')}.."
           f"{num('identification', 'dbo', 'asymmetric', 'lags_searched', 1, fmt='d')} samples by the training fit.")
    rows = []
    for kind in ("classical", "asymmetric"):
        rows.append([kind, num("identification", "dbo", kind, "n_operators", fmt="d"),
                     num("identification", "dbo", kind, "lag_samples", fmt="d"),
                     num("identification", "dbo", kind, "train_rms_pct"), num("identification", "dbo", kind, "train_max_pct"),
                     num("identification", "dbo", kind, "holdout_rms_pct"), num("identification", "dbo", kind, "holdout_max_pct")])
    page.table(["model", "operators", "lag", "train RMS %", "train max %", "holdout RMS %", "holdout max %"], rows)

# ---------------------------------------------------------------- 4. inverse feedforward
def _feedforward_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    t0 = ctx.tasks[0]
    res = ctx.runs[FEEDFORWARD, t0]
    plotting.fig_tracking(res, 0, target=page.plot, max_points=MAX_POINTS, settle_s=ctx.experiments[t0]["settle_s"],
                   title=f"Inverse feedforward alone, {t0}: v = H^-1(x_d), no feedback")
    page.text("Open loop through the identified inverse (controllers.InverseFeedforward). What remains is the residual "
           "the feedback must remove: the model error, creep, rate dependence, coupling and the perturbation.")
    page.table(["task"] + _RUN_COLS[1:], [[t] + r[1:] for t in ctx.tasks for r in _run_rows(ctx, t, (FEEDFORWARD,))],
            align=["left", "left", "right", "right", "right", "right"])

# ---------------------------------------------------------------- 5. gains
def _gains_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    if "SMC+RBF" in metrics.get("refused", {}):
        page.text(_refusal_text(ctx, "SMC+RBF"), size=9.0, color="#a11d1d")
    else:
        _smc_gains(ctx, page)
    page.heading("PD and PI comparators (tuning.best_pd, tuning.tune_pi)")
    rows = []
    for kind in ("pd", "pi"):
        if kind.upper() in metrics.get("refused", {}):
            rows.append([kind.upper(), "X, Y", "refused", "-", "-", "-"])
            continue
        for a in "xy":
            rows.append([kind.upper(), a.upper()] + [num("design", "axes", a, kind, k, fmt=".4g") for k in ("kp", "ki", "kd", "tf_s")])
    page.table(["controller", "axis", "kp", "ki (1/s)", "kd (s)", "filter (s)"], rows)
    for kind in ("PD", "PI"):
        if kind in metrics.get("refused", {}):
            page.text(_refusal_text(ctx, kind), size=8.0, color="#a11d1d")


def _smc_gains(ctx, page):
    """The designed SMC+RBF gains beside the paper's tables, and the mapping (the gains page)."""
    metrics, num = ctx.metrics, ctx.numbers
    rows = [["lambda", "1/s", num("design", "paper_table1", "lambda", fmt="g"), "as Table 1"] +
            [num("design", "axes", a, "lambda_per_s", fmt=".4g") for a in "xy"],
            ["eta1", "s", num("design", "paper_table1", "eta1", fmt="g"), "as Table 1"] +
            [num("design", "axes", a, "eta1_s", fmt=".4g") for a in "xy"],
            ["eta2", "um", num("design", "paper_table1", "eta2", fmt="g"), "as Table 1"] +
            [num("design", "axes", a, "eta2_um", fmt=".4g") for a in "xy"]]
    for k in range(4):
        rows.append([f"K_{k + 1}", "-", num("design", "paper_table1", "K", k, fmt="g"),
                     f"{num('design', 'paper_table2', 'x', k, fmt='g')} / {num('design', 'paper_table2', 'y', k, fmt='g')}"] +
                    [num("design", "axes", a, "K", k, fmt=".4g") for a in "xy"])
    rows.append(["bias gain", "-", "1", "1"] + [num("design", "axes", a, "gamma_bias", fmt=".4g") for a in "xy"])
    rows.append(["boundary layer phi", "um/s", "none (sgn)", "none"] +
                [num("design", "axes", a, "boundary_layer_um_per_s", fmt=".4g") for a in "xy"])
    rows.append(["velocity filter", "s", "none", "none"] + [num("design", "axes", a, "velocity_filter_s", fmt=".3g") for a in "xy"])
    page.table(["gain", "unit", "paper Table 1", "Table 2 (X / Y)", "designed X", "designed Y"], rows)
    page.gap()
    page.text("Units: the paper gives its gains without units, in the internal scaling of the authors' dSPACE "
           "model. Here the controller works per unit stiffness (G, eta2, |P|, delta_eps in um; eta1 in s; lambda in "
           "1/s; the adaptation gains dimensionless). The designed gains come from the identified plant's own scale "
           "by this mapping (smc_design.design_smc, X axis):", size=8.8)
    for k, v in metrics["design"]["axes"]["x"]["mapping"].items():
        page.text(f"{k}: {v}", size=8.2, indent=0.02)

def _paper_gains_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    t_pg = ctx.paper_gains_task
    if ("SMC+RBF paper gains", t_pg) in ctx.runs:
        res = ctx.runs["SMC+RBF paper gains", t_pg]
        plotting.fig_tracking(res, 0, target=page.plot, max_points=MAX_POINTS, settle_s=ctx.experiments[t_pg]["settle_s"],
                       title=f"SMC+RBF with Table 1 as written, {t_pg}")
    page.text("Table 1 run as written: sgn(S), the raw velocity, the adaptation gains of Eq. (31), no bounds "
           "(smc_design.paper_gains), with the same identified inverse.")
    rows = [[t] + r[1:] for t in ctx.tasks for r in _run_rows(ctx, t, ("SMC+RBF paper gains",),
                                                              ("rms_um", "max_um", "chatter_v_per_s", "saturated_fraction"),
                                                              fmts={"saturated_fraction": ".1%"})]
    page.table(["task", "axis", "RMS error (um)", "max error (um)", "chattering (V/s)", "time at a voltage limit"],
            rows, align=["left", "left", "right", "right", "right", "right"])
    page.heading("The stability conditions evaluated for the paper's gains (X axis)")
    ch = metrics["stability"]["axes"]["x"]["paper_gains"]["checks"]
    rows = [[c["name"].split(": ", 1)[-1], num("stability", "axes", "x", "paper_gains", "checks", k, "value", fmt=".4g"),
             c["sense"], num("stability", "axes", "x", "paper_gains", "checks", k, "limit", fmt=".4g"),
             "yes" if c["ok"] else "NO"] for k, c in enumerate(ch)]
    page.table(["condition", "value", "", "limit", "holds"], rows, highlight=[not c["ok"] for c in ch],
            align=["left", "right", "center", "right", "center"])

# ---------------------------------------------------------------- 6. stability
def _stability_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    stability = metrics["stability"]
    for a in "xy":
        axis_checks = stability["axes"][a]
        page.heading(f"{a.upper()} axis: {'every condition holds' if axis_checks['ok'] else 'a condition FAILS'}")
        page.text(f"|P| = {num('stability', 'axes', a, 'perturbation', 'total_um', fmt='.4g')} um: held-out hysteresis error "
               f"{num('stability', 'axes', a, 'perturbation', 'hysteresis_um', fmt='.4g')} um + perturbation "
               f"{num('stability', 'axes', a, 'perturbation', 'disturbance_um', fmt='.4g')} um + creep "
               f"{num('stability', 'axes', a, 'perturbation', 'creep_um', fmt='.4g')} um; delta_eps = "
               f"{num('stability', 'axes', a, 'delta_eps_um', fmt='.4g')} um (offline network fit to G); eta2 = "
               f"{num('stability', 'axes', a, 'eta2_um', fmt='.4g')} um.", size=8.5)
        rows = [[c["name"].split(": ", 1)[-1], num("stability", "axes", a, "checks", k, "value", fmt=".5g"), c["sense"],
                 num("stability", "axes", a, "checks", k, "limit", fmt=".5g"),
                 num("stability", "axes", a, "checks", k, "margin", fmt=".4g"), "yes" if c["ok"] else "NO"]
                for k, c in enumerate(axis_checks["checks"])]
        page.table(["condition", "value", "", "limit", "margin", "holds"], rows,
                highlight=[not c["ok"] for c in axis_checks["checks"]],
                align=["left", "right", "center", "right", "right", "center"])
    if stability.get("certificate"):
        page.heading("Certificate of the sampled law (controllers.certificate): guaranteed ultimate |e| beside the measured")
        rows, bad = [], []
        for t, per in stability["certificate"].items():
            for a, e in per.items():
                k = ("stability", "certificate", t, a)
                bounded = e["error_bound_um"] is not None
                rows.append([t, a.upper(), num(*k, "error_bound_um", fmt=".3g") if bounded else "none",
                             num(*k, "measured_max_error_um", fmt=".3g"),
                             num(*k, "bound_over_measured", fmt=".2f") if bounded else "-", num(*k, "n_judged", fmt="d"),
                             f"{num(*k, 'p_estimated_um', fmt='.3g')} / {num(*k, 'p_observed_um', fmt='.3g')}",
                             f"{num(*k, 'delta_eps_estimated_um', fmt='.3g')} / {num(*k, 'delta_eps_observed_um', fmt='.3g')}",
                             "not judged" if e["ok"] is None else ("yes" if e["ok"] else "NO")])
                bad.append(e["ok"] is not True)
        page.table(["task", "axis", "|e| bound (um)", "measured (um)", "ratio", "samples judged",
                    "|P| est. / obs. (um)", "delta_eps est. / obs. (um)", "holds"], rows, highlight=bad)
        failed = sorted({f for per in stability["certificate"].values() for e in per.values() for f in e["failed"]})
        page.text("The bound follows from the sampled loop's peak gains and the residual input's rate (reference and "
                  "|P| estimated from the stage's records); |P| and delta_eps observed along each run from the true "
                  "stage. A task's estimated delta_eps is the offline fit's plus what the networks' input low-passes "
                  "(velocity, coupling) lag G by along it. " + ("Failing: " + "; ".join(failed) + ". " if failed else "")
                  + " ".join(f"{a.upper()}: layer from the error specification {r}." for a, r in
                             stability.get("layer", {}).items()), size=7.5)


def _stability_runs_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    stability = metrics["stability"]
    page.heading("Lyapunov function of the sampled loop on every run (experiments.validate_study): samples judged"
                 " outside its ultimate level set, V_k+N < V_k required")
    rows, bad = [], []

    def lrow(run, a, k, ly):
        def opt(key, fmt):
            return "-" if ly.get(key) is None else num(*k, key, fmt=fmt)
        return [run, a.upper(), opt("level", ".4g"), opt("n_judged", "d"), opt("n_increasing", "d"),
                opt("max_ratio", ".3g"), opt("error_bound_um", ".3g"),
                "not judged" if ly["ok"] is None else ("yes" if ly["ok"] else "NO")]
    for a, c in stability["lyapunov"].items():
        rows.append(lrow(f"task {stability['task']}", a, ("stability", "lyapunov", a), c))
        bad.append(c["ok"] is not True)
    for sc, per in stability.get("scenarios", {}).items():
        for a, e in per.items():
            rows.append(lrow(sc, a, ("stability", "scenarios", sc, a, "lyapunov"), e["lyapunov"]))
            bad.append(e["lyapunov"]["ok"] is not True)
    page.table(["run", "axis", "level set V", "samples judged", "of them V_k+N > V_k", "largest V_k+N / V_k",
                "|e| on the set (um)", "ok"], rows, highlight=bad)
    if stability.get("scenarios"):
        page.heading("Scenarios that leave the band: |S| and |e| against what the certified loop allows")
        rows, bad = [], []

        def opt(*k, fmt):
            """A number, or "-" where it does not exist (a diverged run has none)."""
            v = stability
            for part in k[1:]:
                v = v.get(part) if isinstance(v, dict) else None
            return "-" if v is None else num(*k, fmt=fmt)
        for sc, per in stability["scenarios"].items():
            for a, e in per.items():
                k = ("stability", "scenarios", sc, a)
                b = e["band"]
                rows.append([sc, a.upper(), opt(*k, "s_bound_um_per_s", fmt=".4g"), opt(*k, "max_s_um_per_s", fmt=".4g"),
                             opt(*k, "n_outside_band", fmt="d"), opt(*k, "max_error_um", fmt=".3g"),
                             opt(*k, "band", "n_judged", fmt="d"), opt(*k, "band", "s_over_allowed", fmt=".3f"),
                             opt(*k, "band", "e_over_allowed", fmt=".3f"),
                             "not judged" if b["ok"] is None else ("yes" if b["ok"] else "NO")])
                bad.append(b["ok"] is not True)
        page.table(["scenario", "axis", "|S| band (um/s)", "max |S| (um/s)", "samples outside", "max |e| (um)",
                    "samples judged", "|S| / allowed", "|e| / allowed", "holds"], rows, highlight=bad)
        page.text("; ".join(f"{sc}: {d}" for sc, d in stability.get("scenario_descriptions", {}).items())
                  + ". The band check judges every sample after the transient starts (after one natural period): |S| and "
                  "|e| must stay within the certified loop's predicted transient (its tail) plus the residual input's "
                  "changes through the loop (the perturbation's rate, kappa times the stage's measured rate, the noise).",
                  size=7.5)
    layer = stability.get("boundary_layer", {})
    page.text("V must not increase while |S| is outside the narrower of the boundary layer (one control period's reach "
              "for sgn) and the certificate's quasi-sliding band. "
              + " ".join(f"{a.upper()}: phi = {num('stability', 'boundary_layer', a, 'phi_um_per_s', fmt='.4g')} um/s, "
                         f"phi / lambda = {num('stability', 'boundary_layer', a, 'phi_over_lambda_um', fmt='.4g')} um of "
                         f"error ({b['source']})." for a, b in layer.items() if b.get("phi_over_lambda_um") is not None)
              + " A run with nothing outside to judge is \"not judged\", which never counts as holding.", size=8.3)

# ---------------------------------------------------------------- 7. Fig. 3
def _coupling_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    held, moved = ctx.data.extra["fig3"]
    plotting.fig_coupling_effect(held, moved, 0, FIG3_SETTLE_S, target=page.plot, max_points=MAX_POINTS)
    ce = metrics["coupling_effect"]
    page.text(f"A simple closed loop tracks x_d = 40 + 30 sin t: an integral correction (ki = "
           f"{num('coupling_effect', 'ki_per_s', fmt='g')} 1/s) on a straight-line inverse of the identified models. Y is "
           f"held at {num('coupling_effect', 'y_held_V', fmt='g')} V or driven by {ce['y_drive']} (Y then moves "
           f"{num('coupling_effect', 'y_range_um_actuated', fmt='.3g')} um peak to peak).")
    rows = [["Y held", num("coupling_effect", "x_rms_um_y_held"), num("coupling_effect", "x_max_um_y_held")],
            ["Y actuated", num("coupling_effect", "x_rms_um_y_actuated"), num("coupling_effect", "x_max_um_y_actuated")]]
    page.table(["", "X RMS error (um)", "X max error (um)"], rows)
    page.text(f"Ratio of the RMS errors: {num('coupling_effect', 'ratio', fmt='.3g')} (measured after "
           f"{num('coupling_effect', 'settle_s', fmt='g')} s).")

# ---------------------------------------------------------------- 8. experiment 4.1
def _tracking(controller, task, note, axis=0):
    """The drawing of a tracking page: one controller on one task (Figs. 11-13, 16, 17)."""
    def tracking_page(ctx, page):
        num = ctx.numbers
        plotting.fig_tracking(ctx.runs[controller, task], axis, target=page.plot, max_points=MAX_POINTS,
                              settle_s=ctx.experiments[task]["settle_s"],
                              title=f"{controller}: {ctx.experiments[task]['title']}")
        page.text(note)
        page.table(_RUN_COLS, _run_rows(ctx, task, (controller,)))
        page.text(f"Measured after the first {num('experiments', task, 'settle_s', fmt='.3g')} s (grey), over "
                  f"{num('experiments', task, 'duration_s', fmt='.3g')} s in all.", size=8.3)
    return tracking_page


def _bounded_input_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    plotting.fig_voltage(ctx.runs["SMC+RBF", "multisine"], target=page.plot, max_points=MAX_POINTS, settle_s=ctx.experiments["multisine"]["settle_s"],
                  v_range_V=(ctx.stage["v_min_V"], ctx.stage["v_max_V"]), title="SMC+RBF on the multi-frequency task: voltages")
    rows = [[c, a.upper(), num("experiments", "multisine", "controllers", c, "axes", a, "v_cmd_min_V", fmt=".4g"),
             num("experiments", "multisine", "controllers", c, "axes", a, "v_cmd_max_V", fmt=".4g"),
             num("experiments", "multisine", "controllers", c, "axes", a, "max_dv_V", fmt=".3g"),
             num("experiments", "multisine", "controllers", c, "axes", a, "saturated_fraction", fmt=".1%")]
            for c in ("SMC+RBF",) if ok_run(metrics, "multisine", c) for a in ctx.experiments["multisine"]["controllers"][c]["axes"]]
    page.text(f"Amplifier range {num('stage', 'v_min_V', fmt='g')} to {num('stage', 'v_max_V', fmt='g')} V (dotted). "
           "Y (bottom) is held open loop.")
    page.table(["controller", "axis", "min command (V)", "max command (V)", "largest step (V)",
             "time at a limit"], rows)

# ---------------------------------------------------------------- 9. experiment 4.2
def _pd_pi_smc_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    t = "sine_y_driven"
    plotting.fig_error_overlay([ctx.runs["PD", t], ctx.runs["PI", t], ctx.runs["SMC+RBF", t]], 0, target=page.plot, max_points=MAX_POINTS,
                        settle_s=ctx.experiments[t]["settle_s"], title="X tracking error on the same task: PD, PI and SMC+RBF")
    page.text("Fig. 18 of the paper shows SMC+RBF on the PD/PI task; here the three errors share one axis.")
    page.table(_RUN_COLS, _run_rows(ctx, t, ("PD", "PI", "SMC+RBF")))
    rows = [[c, "X", num("experiments", t, "controllers", c, "axes", "x", "crest_factor", fmt=".3g"),
             num("experiments", t, "controllers", c, "axes", "x", "burst_fraction", fmt=".0%")]
            for c in ("PD", "PI", "SMC+RBF") if ok_run(metrics, t, c)]
    page.gap()
    page.table(["controller", "axis", "max / RMS", "windows in a burst"], rows)
    page.text(f"A window of {num('summary', 'thresholds', 'burst_window_s', fmt='g')} s is in a burst when its RMS "
           f"error exceeds both {num('summary', 'thresholds', 'burst_window_factor', fmt='g')} times the median "
           f"window's and {num('summary', 'thresholds', 'burst_min_pct_of_range', fmt='g')} % of the "
           "reference's range.", size=8.3)

# ---------------------------------------------------------------- 10. experiment 4.3
def _planar_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    plotting.fig_planar(ctx.runs["SMC+RBF", "circle"], target=page.plot, max_points=MAX_POINTS,
                 title="SMC+RBF: x_d = 40 + 30 sin t, y_d = 40 + 30 cos t (\u00b5m)")
    page.text("Both axes controlled at once; each axis' motion acts on the other through the coupling. The "
           "adaptation gains keep Table 1's ratios on both axes (Table 2's differ only in scale here).")
    page.table(_RUN_COLS, _run_rows(ctx, "circle", ("SMC+RBF",)))

def _circle_errors_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    plotting.fig_errors(ctx.runs["SMC+RBF", "circle"], (0, 1), target=page.plot, max_points=MAX_POINTS,
                 settle_s=ctx.experiments["circle"]["settle_s"], title="SMC+RBF on the circle: X and Y tracking errors")
    page.table(_RUN_COLS, _run_rows(ctx, "circle", CONTROLLERS + (FEEDFORWARD,)))

# ---------------------------------------------------------------- 11. comparison
def _comparison_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    vals = {}
    for c in CONTROLLERS + (FEEDFORWARD,):
        vals[c] = {}
        for t in ctx.tasks:
            e = ctx.experiments[t]["controllers"].get(c)
            if e and e["status"] == "ok":
                for a, m in e["axes"].items():
                    vals[c][f"{t} {a.upper()}"] = m["rms_um"]
    plotting.fig_comparison(vals, target=page.plot, title="RMS tracking error (log scale)")
    rows = []
    for c in CONTROLLERS + (FEEDFORWARD,):
        for t in ctx.tasks:
            for r in _run_rows(ctx, t, (c,)):
                rows.append([c, t] + r[1:])
    page.table(["controller", "task", "axis", "RMS (um)", "max (um)", "chatter (V/s)", "max step (V)"], rows,
            fontsize=7.5, align=["left", "left", "left", "right", "right", "right", "right"])
    page.text("Chattering: total variation of the commanded voltage per second; largest step: its largest change in "
           "one control period (experiments.compare, plus inverse feedforward alone).", size=8.0)
    page.text("PD is the paper's comparator, kept as the paper has it (no integral action). PI is the fair "
           "comparator: tuned for the largest bandwidth under the same margins over the same uncertainty set as "
           "SMC+RBF, with the same feedforward (inverse hysteresis and the identified axes coupling) and a "
           "resonance filter.", size=8.0)
    if not metrics["ablation"].get("run"):
        page.text(f"The rate-dependence ablation was not run: {metrics['ablation']['skipped']}.", size=8.0)
    for label, r in metrics.get("refused", {}).items():
        if r["design"] == label:
            page.text(_refusal_text(ctx, label), size=8.0, color="#a11d1d")

# ---------------------------------------------------------------- 12. ablation
def _ablation_page(ctx, page):
    metrics, num = ctx.metrics, ctx.numbers
    ablation, t_ab = metrics["ablation"], ctx.ablation_task
    if ("PI", t_ab) in ctx.runs and ("ablation PI", t_ab) in ctx.runs:
        plotting.fig_error_overlay([ctx.runs["PI", t_ab], ctx.runs["ablation PI", t_ab]], 0, target=page.plot, max_points=MAX_POINTS,
                            labels=["PI, the stage as designed for", "PI, stage hysteresis rate-independent"],
                            settle_s=ctx.experiments[t_ab]["settle_s"], title=f"PI on {t_ab}: X tracking error")
    page.text(f"Change: {ablation['change']}. Everything else, the identified models and the controllers included, is "
           "the same, so the difference is what the stage's rate dependence costs each controller.")
    rows = []
    for t in ctx.tasks:
        for c in ("PI", "SMC+RBF"):
            e = ablation["tasks"][t].get(c)
            if e is None or e["status"] != "ok" or not ok_run(metrics, t, c):
                continue
            for a in e["axes"]:
                cells = [c, t, a.upper()]
                for k, f in (("rms_um", ".3g"), ("max_um", ".3g"), ("burst_fraction", ".0%")):
                    cells += [num("experiments", t, "controllers", c, "axes", a, k, fmt=f),
                              num("ablation", "tasks", t, c, "axes", a, k, fmt=f)]
                rows.append(cells)
    page.table(["controller", "task", "axis", "RMS (um)", "rate-indep.", "max (um)", "rate-indep.",
             "bursts", "rate-indep."], rows, align=["left", "left", "left"] + ["right"] * 6, fontsize=7.5)
    page.text("Columns in pairs: the stage as designed for, then with its hysteresis rate-independent. Bursts: "
           "share of the windows in a burst (page of Fig. 18).", size=8.0)


# ---------------------------------------------------------------- 13. robustness
def _robustness_page(ctx, page):
    from piezodesign.study.robustness_pdf import fig_distributions
    num, rob = ctx.numbers, ctx.metrics["robustness"]
    summary = rob["summary"]
    fig_distributions(ctx.data.extra["robustness_rows"], summary["track_rms_um"], target=page.plot)
    study = rob["study"] or {}
    how = ("redesigned on each member" if study.get("redesign") else "designed once on the nominal stage")
    page.text(f"{rob['n_cases']} closed-loop runs from the study table {rob['table']}: members of the stage's "
              f"uncertainty set (seed {study.get('seed', '-')}), the controllers {how}. Stable: the run finished "
              f"with its largest error below {study.get('unstable_um', '-')} um; tracks: stable with an RMS error "
              f"below {num('robustness', 'summary', 'track_rms_um', fmt='g')} um on the worst axis; bound holds: "
              "the stability conditions hold on the member (sliding-mode controllers only).")
    rows = []
    for i, g in enumerate(summary["groups"]):
        def pct(key):
            return "-" if g[key] is None else num("robustness", "summary", "groups", i, key, fmt=".0%")

        def um(key):
            return "-" if g[key] is None else num("robustness", "summary", "groups", i, key, fmt=".3g")
        rows.append([g["controller"], g["task"], num("robustness", "summary", "groups", i, "n", fmt="d"),
                     pct("stable"), pct("tracks"), pct("bound_holds"), um("rms_median_um"), um("rms_p95_um"),
                     um("max_p95_um")])
    page.table(["controller", "task", "cases", "stable", "tracks", "bound holds", "median RMS (um)",
                "95 % RMS (um)", "95 % max (um)"], rows, fontsize=7.5,
               align=["left", "left"] + ["right"] * 7)
    fails = ", ".join(f"{k}: {v}" for k, v in sorted(summary["failures"].items())) or "none"
    page.text(f"Cases not ok, by status: {fails}. The study's own PDF (robustness.pdf beside the table) has "
              "the sensitivity to each figure of the stage and the worst cases with their parameters.", size=8.0)


# ---------------------------------------------------------------- the registry
@dataclass(frozen=True)
class PageSpec:
    """One page of the report.

    Parameters
    ----------
    title : str
    draw : callable
        ``draw(ctx, page)``.
    plot_frac : float or callable, optional
        Share of the page body for the figure (0: text only), or ``plot_frac(ctx)``.
    subtitle : str, optional
    shown : callable, optional
        ``shown(ctx) -> bool``: whether the report includes the page (default always).
    needs : tuple of str, optional
        The controllers the page draws: when one of them was refused (``metrics["refused"]``)
        and ``task`` was run, the page says "refused", with the limits and the design's error,
        in place of its figure.
    task : str, optional
        The task the page draws (None: none in particular).
    """

    title: str
    draw: Callable
    plot_frac: object = 0.55
    subtitle: str | None = None
    shown: Callable | None = None
    needs: tuple = ()
    task: str | None = None


def _has_run(controller, task):
    return lambda ctx: task in ctx.tasks and (controller, task) in ctx.runs


def _has_runs(controllers, task):
    return lambda ctx: task in ctx.tasks and all((c, task) in ctx.runs for c in controllers)


#: Every page, in report order.
PAGES = (
    PageSpec("Paper report: robust control of a 2-axis piezo stage", _title_page, 0.0,
             subtitle="The experiments of the paper run on a simulated stage"),
    PageSpec("Summary: where the simulation agrees with the paper", _summary_page, 0.0,
             subtitle="Generated from the measured numbers; thresholds in the metrics file (summary.thresholds)"),
    PageSpec("1. The stage and its assumptions", _stage_page, 0.0),
    PageSpec("2. The linearised model of the compensated stage (Eq. 10)", _linear_model_page, 0.5),
    PageSpec("2. The designed SMC+RBF loop, linearised", _smc_loop_page, 0.5, needs=("SMC+RBF",)),
    PageSpec("3. Hysteresis identification on the simulated stage (Figs. 9, 10)", _identification_stage_page, 0.6),
    PageSpec("3. Hysteresis identification on measured data (DBO actuator)", _identification_dbo_page,
             lambda ctx: 0.45 if ctx.metrics["identification"]["dbo"]["available"] else 0.0),
    PageSpec("4. Inverse feedforward alone (Fig. 6, Eq. 8)", _feedforward_page, 0.5),
    PageSpec("5. Designed gains beside the paper's Tables 1 and 2", _gains_page, 0.0),
    PageSpec("5. The paper's gains as written, on this stage", _paper_gains_page,
             lambda ctx: 0.5 if ("SMC+RBF paper gains", ctx.paper_gains_task) in ctx.runs else 0.0,
             needs=("SMC+RBF paper gains",)),
    PageSpec("6. Stability: eta2 > |P| + delta_eps (Eq. 29) and the certificate", _stability_page, 0.0,
             needs=("SMC+RBF",)),
    PageSpec("6. Stability: the Lyapunov and band checks on runs that leave the band", _stability_runs_page, 0.0,
             needs=("SMC+RBF",)),
    PageSpec("7. The effect of axis coupling (Fig. 3)", _coupling_page, 0.5),
    PageSpec("8. Experiment 4.1: SMC+RBF, x_d = 40 + 30 sin t with Y driven (Fig. 11)",
             _tracking("SMC+RBF", "sine_y_driven", "Y is driven open loop by V_y = 50 + 30 sin 10t while SMC+RBF "
                       "tracks X (Table 1 structure, gains designed from the identified plant)."),
             shown=_has_run("SMC+RBF", "sine_y_driven"), needs=("SMC+RBF",), task="sine_y_driven"),
    PageSpec("8. Experiment 4.1: sliding-mode control alone (Fig. 12)",
             _tracking("SMC alone", "sine_y_driven",
                       "The same controller without the networks' estimate of G (use_rbf off): what the networks buy."),
             shown=_has_run("SMC alone", "sine_y_driven"), needs=("SMC alone",), task="sine_y_driven"),
    PageSpec("8. Experiment 4.1: a multi-frequency reference (Fig. 13)",
             _tracking("SMC+RBF", "multisine", "x_d = 70 + 10.5 (sin 5t + sin 7t + sin 10t) um; Y held at 0 V."),
             shown=_has_run("SMC+RBF", "multisine"), needs=("SMC+RBF",), task="multisine"),
    PageSpec("8. Experiment 4.1: the bounded control input (Fig. 14)", _bounded_input_page, 0.55,
             shown=lambda ctx: "multisine" in ctx.tasks, needs=("SMC+RBF",), task="multisine"),
    PageSpec("9. Experiment 4.2: PD with inverse feedforward, the paper's comparator (Fig. 16)",
             _tracking("PD", "sine_y_driven", "The paper's comparator, kept as the paper has it: a PD (no integral "
                       "action, no resonance filter), its largest kp meeting the design's margins at every corner of "
                       "the uncertainty set (tuning.best_pd), with the feedforward every controller gets (the inverse "
                       "hysteresis and the identified axes coupling, Fig. 15)."),
             shown=_has_run("PD", "sine_y_driven"), needs=("PD",), task="sine_y_driven"),
    PageSpec("9. Experiment 4.2: PI with inverse feedforward (Fig. 17)",
             _tracking("PI", "sine_y_driven", "The fair comparator: a PI with the largest integral gain meeting "
                       "the same margins over the same uncertainty set (tuning.tune_pi), with the measured-best "
                       "resonance filter on its error and the same feedforward as SMC+RBF (the inverse hysteresis and "
                       "the identified axes coupling)."),
             shown=_has_run("PI", "sine_y_driven"), needs=("PI",), task="sine_y_driven"),
    PageSpec("9. Experiment 4.2: the proposed controller on the same task (Fig. 18)", _pd_pi_smc_page, 0.5,
             shown=_has_runs(("PD", "PI", "SMC+RBF"), "sine_y_driven"), needs=("PD", "PI", "SMC+RBF"),
             task="sine_y_driven"),
    PageSpec("10. Experiment 4.3: two axes at once, planar tracking (Fig. 19)", _planar_page, 0.6,
             shown=_has_run("SMC+RBF", "circle"), needs=("SMC+RBF",), task="circle"),
    PageSpec("10. Experiment 4.3: axes tracking errors (Fig. 20)", _circle_errors_page, 0.55,
             shown=_has_run("SMC+RBF", "circle"), needs=("SMC+RBF",), task="circle"),
    PageSpec("11. Every controller on every task", _comparison_page, 0.38),
    PageSpec("12. Ablation: the stage's hysteresis made rate-independent", _ablation_page, 0.45,
             shown=lambda ctx: bool(ctx.metrics["ablation"].get("run"))),
    PageSpec("13. Robustness: the controllers on members of the stage's uncertainty set", _robustness_page, 0.45,
             shown=lambda ctx: "robustness" in ctx.metrics),
    PageSpec("14. Margins at the corners of the uncertainty set", corners_page, 0.42,
             subtitle="Every designed loop, linearised and discrete, at every corner (controllers.robust)",
             shown=lambda ctx: "corners" in ctx.metrics),
    PageSpec("15. Runs the design has not seen: steps of three sizes on each axis", steps_page, 0.3,
             shown=lambda ctx: "unseen" in ctx.metrics),
    PageSpec("16. Runs the design has not seen: a band-limited random reference", random_page, 0.45,
             shown=lambda ctx: "unseen" in ctx.metrics),
    PageSpec("17. Runs the design has not seen: tracking frequency response and noise", frequency_page, 0.42,
             shown=lambda ctx: "unseen" in ctx.metrics),
)


def pages_of(ctx):
    """The pages this report includes, in order, and the contents list of the title page.

    Parameters
    ----------
    ctx : PageContext
        ``ctx.contents`` is filled with the included pages' titles.

    Returns
    -------
    list of (title, plot_frac, subtitle, draw)
        ``plot_frac`` resolved for this report.
    """
    pages = []
    refused = ctx.metrics.get("refused") or {}
    for spec in PAGES:
        if any(c in refused for c in spec.needs) and (spec.task is None or spec.task in ctx.tasks):
            pages.append((spec.title, 0.0, spec.subtitle, _refused_page(spec.needs)))
            continue
        if spec.shown is not None and not spec.shown(ctx):
            continue
        frac = spec.plot_frac(ctx) if callable(spec.plot_frac) else spec.plot_frac
        pages.append((spec.title, frac, spec.subtitle, spec.draw))
    ctx.contents[:] = [title for title, *_ in pages]
    return pages

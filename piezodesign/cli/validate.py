"""``piezodesign validate``: every condition of the stability argument, with its margin."""

from __future__ import annotations

import argparse

from piezodesign.cli.common import EXIT_CHECK_FAILED, EXIT_OK, corner_rows
from piezodesign.io import files as fileio
from piezodesign.study.experiments import TASKS

HELP = """\
Identify the stage described by CONFIG.toml (hysteresis, dynamics, small-signal gain,
coupling: all on the simulated stage), design the SMC+RBF controller for it, and check
every condition of its stability argument with its margin:

  eta2 > |P| + delta_eps   |P| from the held-out hysteresis error, the perturbation and
                           creep; delta_eps from the networks fitted offline to G
  lambda > 0, eta1 > 0, Gamma symmetric positive definite
  the RBF centres cover the inputs the references visit
  sampling: the linearised discrete loop's poles inside the unit circle
  the smallest gain and phase margins and the largest sensitivity peak of the SMC+RBF,
  PD and PI loops over the corners of the [uncertainty] set
  the Lyapunov function V = x' P x of the certified sampled loop (plant, delay,
  velocity and resonance filters, the networks' integral action), x read from the
  run's own signals: outside its ultimate level set V must fall over 5 ms
  (V_k+N < V_k), along a simulated run of --task (default circle) and two scenarios
  that leave the set: a reaching phase from rest to a held reference, and a
  disturbance step on it (the paper's Eq. (26) is not a Lyapunov function of the
  sampled law and is not judged)
  the band check on those scenarios: |S| and |e| within what the certified loop
  allows along the transient (its prediction plus the residual through the loop)
  the certificate of the sampled law (piezodesign.controllers.certificate), on every
  task (or --task): its conditions, the guaranteed ultimate bounds on |S| and |e|
  beside the largest measured, and |P|, delta_eps estimated from the records the
  design ran beside what the simulation observes; it fails where a bound is exceeded
  or an observation exceeds its estimate

--controller-file F validates the gains of an SMC+RBF artefact written by
`piezodesign design` (its margins and conditions recomputed), not the designed ones.

A check with nothing to judge (e.g. the Lyapunov check when V never leaves its
ultimate level set) is "not judged": it never counts as holding.  The JSON's "ok" is true,
false, or null when nothing failed but something was not judged.

Exit 0 when every condition holds, 1 when one fails or one was not judged (unless
--allow-not-judged), 2 on bad input.
"""

EXAMPLE = """\
example:
  piezodesign validate reports/p615_default.toml
  piezodesign validate my_stage.toml --task sine_y_driven --json > checks.json
  piezodesign validate my_stage.toml --controller-file out/smc_rbf.json --allow-not-judged
"""


NAME = "validate"
SUMMARY = "check a stage's SMC+RBF design against its stability conditions"


def configure(p):
    """Add the arguments of ``piezodesign validate`` to its parser ``p``."""
    p.add_argument("config", metavar="CONFIG.toml",
                   help="stage and design file (schema: piezodesign.io.config; reports/p615_default.toml)")
    p.add_argument("--task", default=None, choices=sorted(TASKS),
                   help="the one experiment simulated for the Lyapunov check and the certificate"
                        " (default: the certificate on every task, the Lyapunov check on circle)")
    p.add_argument("--controller-file", default=None, metavar="F",
                   help="validate the SMC+RBF gains of this artefact (from `piezodesign design`)")
    p.add_argument("--reference", choices=("fitted", "paper"), default="fitted",
                   help="fitted (default): the paper's references where the stage reaches them, else the same"
                        " shapes scaled into its reachable range; paper: as written, refused (exit 2) when"
                        " the stage cannot reach one")
    p.add_argument("--allow-not-judged", action="store_true",
                   help="exit 0 when nothing fails but a check had nothing to judge")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def run(args):
    """Run ``piezodesign validate``.

    Returns the exit code: 0 when every check holds (or none fails and
    ``--allow-not-judged``), 1 when one fails or was not judged.
    """
    from piezodesign.io.config import load_config
    import dataclasses
    from piezodesign.study.experiments import design_study, task_fits, validate_study
    stage, spec = load_config(args.config)
    study = design_study(stage, spec)
    if getattr(args, "reference", "fitted") == "paper":
        study = dataclasses.replace(study, tasks=task_fits(stage, study.models, as_written=True))
    if getattr(args, "controller_file", None):
        study = _with_artefact(study, args.controller_file)
    task = args.task or "circle"
    v = validate_study(study, task, [args.task] if args.task else list(TASKS))
    if args.json:
        print(fileio.dumps_json({"command": "validate", "config": args.config, **v.to_dict()}))
    else:
        print(_validate_table(args.config, v))
    ok = v.ok
    if ok is None and getattr(args, "allow_not_judged", False):
        return EXIT_OK
    return EXIT_OK if ok else EXIT_CHECK_FAILED


def _with_artefact(study, path):
    from piezodesign.controllers.smc import SlidingModeController
    from piezodesign.errors import ConfigError
    from piezodesign.io.artefacts import load_controller
    from piezodesign.study.certify import with_gains
    c = load_controller(path)
    if not isinstance(c, SlidingModeController):
        raise ConfigError(f"{path}: not a sliding-mode controller artefact (kind {type(c).__name__})")
    if abs(c.dt_s - study.stage.control_period_s) > 1e-12:
        raise ConfigError(f"{path}: dt_s = {c.dt_s} but the stage runs at {study.stage.control_period_s} s")
    return with_gains(study, c.gains)


def _num(x, width, fmt):
    """``x`` formatted in ``width`` columns; "none" for a figure that does not exist (None)."""
    return f"{'none':>{width}s}" if x is None else format(x, f"{width}{fmt}")


def _certificate_rows(v):
    rows = ["certificate of the sampled law (bound guaranteed ultimately, beside the largest measured"
            " after the settle time):",
            f"  {'task':14s} {'axis':4s} {'|e| bound':>10s} {'measured':>9s} {'ratio':>6s} {'|S| band':>9s}"
            f" {'|S| meas':>9s} {'judged':>7s} {'|P| est':>8s} {'|P| obs':>8s} {'d_eps est':>9s}"
            f" {'d_eps obs':>9s}  ok"]
    for t, per in v.certificate.items():
        for n, e in per.items():
            ok = "not judged" if e["ok"] is None else ("yes" if e["ok"] else "NO")
            rows.append(f"  {t:14s} {n:4s} {_num(e['error_bound_um'], 10, '.4g')}"
                        f" {_num(e['measured_max_error_um'], 9, '.4g')} {_num(e['bound_over_measured'], 6, '.2f')}"
                        f" {_num(e['s_bound_um_per_s'], 9, '.4g')} {_num(e['measured_max_s_um_per_s'], 9, '.4g')}"
                        f" {e['n_judged']:7d} {e['p_estimated_um']:8.4g} {_num(e['p_observed_um'], 8, '.4g')}"
                        f" {e['delta_eps_estimated_um']:9.4g} {_num(e['delta_eps_observed_um'], 9, '.4g')}  {ok}")
            if e.get("bound_reason"):
                rows.append(f"      {e['bound_reason']}")
            for name in e["failed"]:
                rows.append(f"      FAILS: {name}")
    from piezodesign.study.experiments import boundary_layer_choice
    for n, a in zip("xy", v.study.axes):
        b = boundary_layer_choice(a)
        spec = "" if b["error_spec_um"] is None else f" (error specification {b['error_spec_um']:.4g} um)"
        rows.append(f"  {n}: boundary layer phi = {b['phi_um_per_s']:.4g} um/s, phi / lambda ="
                    f" {_num(b['phi_over_lambda_um'], 0, '.4g').strip()} um of error, {b['source']}{spec}:"
                    f" {b['reason']}")
    return rows


def _scenario_rows(v):
    if not v.scenarios:
        return []
    rows = ["", "scenarios that make S leave the band (the certified loop's transient, plus the residual through the"
            " loop, is what |S| and |e| may reach):",
            f"  {'scenario':17s} {'axis':4s} {'|S| band':>9s} {'max |S|':>9s} {'outside':>7s} {'max |e|':>8s}"
            f" {'judged':>7s} {'|S|/allowed':>11s} {'|e|/allowed':>11s}  band ok"]
    for sc, per in v.scenarios.items():
        for n, e in per.items():
            b = e["band"]
            ok = "not judged" if b["ok"] is None else ("yes" if b["ok"] else "NO")
            rows.append(f"  {sc:17s} {n:4s} {_num(e.get('s_bound_um_per_s'), 9, '.4g')}"
                        f" {_num(e.get('max_s_um_per_s'), 9, '.4g')} {e.get('n_outside_band', 0):7d}"
                        f" {_num(e.get('max_error_um'), 8, '.4g')} {b['n_judged']:7d}"
                        f" {_num(b.get('s_over_allowed'), 11, '.3f')} {_num(b.get('e_over_allowed'), 11, '.3f')}  {ok}")
            for f in e["failed"]:
                rows.append(f"      FAILS: {f}")
        rows.append(f"      {sc}: {next(iter(per.values()))['description']}")
    return rows


def _validate_table(config, v):
    rows = [f"stability conditions of the SMC+RBF design for {config}", ""]
    for name, a in zip("xy", v.study.axes):
        ident = a.identification
        rows.append(f"axis {name}: identified f_n {a.dynamics.natural_freq_Hz:.1f} Hz, zeta "
                    f"{a.dynamics.damping_ratio:.3f}, small-signal gain "
                    f"{min(f.gain for f in a.dynamics_fits):.2f}-{max(f.gain for f in a.dynamics_fits):.2f},"
                    f" hysteresis held-out error {ident.holdout_rms_pct:.2f} % RMS,"
                    f" {ident.holdout_max_pct:.2f} % max")
        rows += corner_rows(a.corner_margins())
    rows.append("")
    rows += [f"task {fit.describe()}" for fit in v.study.tasks.values()] + [""]
    for a in v.study.axes:
        rows.append(a.bound.table())
        rows.append("")
    rows += _certificate_rows(v)
    rows.append("")
    rows += _scenario_rows(v)
    rows.append("")
    rows.append("Lyapunov function of the sampled loop, V = x' P x (x read from the run): outside its ultimate"
                " level set V must fall over the horizon (V_k+N < V_k), on every run:")

    def _ly(c):
        if c.get("reason"):
            return c["reason"]
        if not c["n_judged"]:
            lvl = c.get("level")
            return ("V stayed inside its level set on every sample: nothing to judge" if lvl is None
                    else f"V stayed inside its level set {lvl:.4g} on every sample: nothing to judge")
        def g(key, fmt):
            return "?" if c.get(key) is None else format(c[key], fmt)
        return (f"{c['n_increasing']} of {c['n_judged']} samples outside V <= {g('level', '.4g')} rise over"
                f" {g('horizon_samples', 'd')} periods (V_k+N / V_k up to {g('max_ratio', '.3g')}; over one period"
                f" V rose on {g('n_step_increasing', 'd')}); on the level set |e| <= {g('error_bound_um', '.3g')} um")
    for name, c in v.lyapunov:
        verdict = "not judged" if c.ok is None else ("ok" if c.ok else "FAILS")
        rows.append(f"  {name} on task {v.task}: {verdict}: {_ly(c.to_dict())}")
    for sc, per in v.scenarios.items():
        for name, e in per.items():
            ly = e["lyapunov"]
            verdict = "not judged" if ly["ok"] is None else ("ok" if ly["ok"] else "FAILS")
            if e.get("diverged"):
                rows.append(f"  {name} on {sc}: FAILS: the run diverged")
                continue
            rows.append(f"  {name} on {sc}: {verdict}: {_ly(ly)}")
    for name, lv in v.lyapunov_verdicts().items():
        verdict = "not judged" if lv["ok"] is None else ("holds" if lv["ok"] else "FAILS")
        rows.append(f"  {name}: {verdict}: {lv['n_increasing']} of {lv['n_judged']} samples judged rise ("
                    + ", ".join(f"{k} on {run}" for run, k in lv["runs"].items()) + ")")
    if v.ok is None:
        rows += ["", "no condition fails, but not judged: " + "; ".join(v.not_judged())
                 + " (exit 1 unless --allow-not-judged)"]
    else:
        rows += ["", "all conditions hold" if v.ok else "a condition FAILS (exit 1)"]
    return "\n".join(rows)

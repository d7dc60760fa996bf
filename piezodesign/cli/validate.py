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
  Lyapunov function (26) does not increase outside the boundary layer, along a
  simulated run of --task

Exit 0 when every condition holds, 1 when one fails, 2 on bad input.
"""

EXAMPLE = """\
example:
  piezodesign validate reports/p615_default.toml
  piezodesign validate my_stage.toml --task sine_y_driven --json > checks.json
"""


def add_parser(subparsers):
    """Add the ``validate`` subcommand.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned.

    Returns
    -------
    argparse.ArgumentParser
        The subcommand's parser.
    """
    p = subparsers.add_parser("validate", help="check a stage's SMC+RBF design against its stability conditions",
                              description=HELP, epilog=EXAMPLE,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG.toml",
                   help="stage and design file (schema: piezodesign.io.config; reports/p615_default.toml)")
    p.add_argument("--task", default="circle", choices=sorted(TASKS),
                   help="experiment simulated for the Lyapunov check (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(handler=run)
    return p


def run(args):
    """Run ``piezodesign validate``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments.

    Returns
    -------
    int
        0 when every check holds, 1 when one fails.

    Raises
    ------
    PiezoDesignError
        For bad input.
    """
    from piezodesign.io.config import load_config
    from piezodesign.study.experiments import design_study, validate_study
    stage, spec = load_config(args.config)
    v = validate_study(design_study(stage, spec), args.task)
    if args.json:
        print(fileio.dumps_json({"command": "validate", "config": args.config, **v.to_dict()}))
    else:
        print(_validate_table(args.config, v))
    return EXIT_OK if v.ok else EXIT_CHECK_FAILED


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
    for a in v.study.axes:
        rows.append(a.bound.table())
        rows.append("")
    rows.append(f"Lyapunov function (26) along the '{v.task}' task:")
    for name, c in v.lyapunov:
        judged = (f"{c.n_increasing} of {c.n_outside} samples outside |S| <= "
                  f"{c.boundary_um_per_s:.4g} um/s increase V")
        if c.n_outside == 0:
            judged = (f"|S| stayed inside {c.boundary_um_per_s:.4g} um/s (the boundary layer) on every"
                      " sample: nothing outside to judge")
        where = f", first at t = {c.first_failure_s:.4g} s" if c.first_failure_s is not None else ""
        rows.append(f"  {name}: {'ok' if c.ok else 'FAILS'}: {judged}{where}")
    rows += ["", "all conditions hold" if v.ok else "a condition FAILS (exit 1)"]
    return "\n".join(rows)

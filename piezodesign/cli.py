"""The ``piezodesign`` command line.

Each subcommand is a ``_cmd_<name>(args)`` function returning the exit code:
0 success, 1 a check failed, 2 bad input (any piezodesign error, or a file that cannot
be read or written: the message goes to stderr as ``piezodesign: error: ...``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import fileio
from .data import load_measurement
from .errors import DataError, PiezoDesignError
from .experiments import TASKS
from .identification import KINDS, fit_hysteresis

__all__ = ["main", "EXIT_OK", "EXIT_CHECK_FAILED", "EXIT_BAD_INPUT"]

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2

_IDENTIFY_HELP = """\
Identify a Prandtl-Ishlinskii hysteresis model from a measured record of actuator
input (command, e.g. volts) and sensor output (e.g. micrometres).

The file is CSV with a header row (choose columns by name) or headerless
whitespace-separated numbers (choose columns by 1-based index).  Give the sampling
as a time column in seconds (--time) or a rate in Hz (--rate).  The model keeps the
file's units.  With --holdout, the last part of the record is kept out of the fit
and the error on it is reported.  Errors are in percent of the output range of the
data they are measured on (RMS and largest absolute error).
"""

_IDENTIFY_EXAMPLE = """\
example:
  piezodesign identify Model_Vi_Do.dat --input 1 --output 5 --rate 200 \\
      --model asymmetric --holdout 0.5 --lag auto --warmup 0.05 -o stage_x.json
  (whitespace file: column 1 the command in V, column 5 the sensor in um, 200 Hz;
  the first 0.05 s, a start-up transient, are left out of the errors)
"""


_VALIDATE_HELP = """\
Identify the stage described by CONFIG.toml (hysteresis, dynamics, small-signal gain,
coupling: all on the simulated stage), design the SMC+RBF controller for it, and check
every condition of its stability argument with its margin:

  eta2 > |P| + delta_eps   |P| from the held-out hysteresis error, the perturbation and
                           creep; delta_eps from the networks fitted offline to G
  lambda > 0, eta1 > 0, Gamma symmetric positive definite
  the RBF centres cover the inputs the references visit
  sampling: the linearised discrete loop's poles inside the unit circle
  Lyapunov function (26) does not increase outside the boundary layer, along a
  simulated run of --task

Exit 0 when every condition holds, 1 when one fails, 2 on bad input.
"""

_VALIDATE_EXAMPLE = """\
example:
  piezodesign validate reports/p615_default.toml
  piezodesign validate my_stage.toml --task sine_y_driven --json > checks.json
"""


def main(argv=None) -> int:
    """Run the command line; return the exit code."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return args.handler(args)
    except (PiezoDesignError, OSError) as exc:
        print(f"piezodesign: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _parser():
    parser = argparse.ArgumentParser(
        prog="piezodesign",
        description="Control design for piezoelectric nanopositioners: identify hysteresis "
                    "models from measured data.",
        epilog="exit codes: 0 success, 1 a check failed, 2 bad input.  "
               "Run 'piezodesign COMMAND --help' for a command's options.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("identify", help="fit a hysteresis model to measured data",
                       description=_IDENTIFY_HELP, epilog=_IDENTIFY_EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="measurement file (CSV or whitespace numbers)")
    p.add_argument("--input", required=True, metavar="COL",
                   help="input (command) column: header name or 1-based index")
    p.add_argument("--output", required=True, metavar="COL",
                   help="output (sensor) column: header name or 1-based index")
    sampling = p.add_mutually_exclusive_group(required=True)
    sampling.add_argument("--time", metavar="COL", help="time column, seconds")
    sampling.add_argument("--rate", type=float, metavar="HZ", help="sample rate, Hz")
    p.add_argument("--model", choices=KINDS, default="classical",
                   help="model kind (default: %(default)s); asymmetric adds one-sided "
                        "dead-zones, rate-dependent also scales the weights with the input rate")
    p.add_argument("--operators", type=int, default=10, metavar="N",
                   help="play operators including the linear term (default: %(default)s)")
    p.add_argument("--deadzones", type=int, default=4, metavar="N",
                   help="dead-zones of the asymmetric and rate-dependent models "
                        "(default: %(default)s)")
    p.add_argument("--holdout", type=float, metavar="FRACTION",
                   help="share of the record, at its end, kept out of the fit for validation "
                        "(between 0 and 1; default: none)")
    p.add_argument("--lag", default="0", metavar="N|auto",
                   help="samples between an input and the sensor's response; 'auto' tries "
                        "0..3 (default: %(default)s)")
    p.add_argument("--warmup", type=float, default=0.0, metavar="SECONDS",
                   help="leading seconds of each part left out of the error (default: 0)")
    p.add_argument("--no-joint", action="store_true",
                   help="skip the joint threshold/weight refinement (faster)")
    p.add_argument("-o", "--out", metavar="MODEL.json",
                   help="write the model as JSON (written atomically)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with the figures instead of a table")
    p.set_defaults(handler=_cmd_identify)

    p = sub.add_parser("validate", help="check a stage's SMC+RBF design against its stability conditions",
                       description=_VALIDATE_HELP, epilog=_VALIDATE_EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG.toml",
                   help="stage and design file (schema: piezodesign.config; reports/p615_default.toml)")
    p.add_argument("--task", default="circle", choices=sorted(TASKS),
                   help="experiment simulated for the Lyapunov check (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(handler=_cmd_validate)
    return parser


def _cmd_identify(args):
    lag = _parse_lag(args.lag)
    if args.out and Path(args.out).resolve() == Path(args.file).resolve():
        raise DataError(f"-o {args.out}: would overwrite the input file")
    meas = load_measurement(args.file, args.input, args.output, time=args.time,
                            rate_Hz=args.rate)
    train, holdout = meas.split(args.holdout) if args.holdout is not None else (meas, None)
    result = fit_hysteresis(train, holdout, kind=args.model, n_operators=args.operators,
                            n_deadzones=args.deadzones, lag_samples=lag,
                            warmup_s=args.warmup, joint=not args.no_joint)
    if args.out:
        fileio.write_atomic(args.out, fileio.dumps_json(result.model.to_dict()) + "\n")
    model = result.model
    summary = {
        "command": "identify",
        "file": args.file,
        "input": meas.input_name,
        "output": meas.output_name,
        "sample_rate_Hz": meas.sample_rate_Hz,
        "model_kind": model.kind,
        "operators": model.n_operators,
        "deadzones": model.deadzone_thresholds.size,
        "lag_samples": result.lag_samples,
        "initial_history": result.initial_history,
        "train_rms_pct": result.train_rms_pct,
        "train_max_pct": result.train_max_pct,
        "holdout_rms_pct": result.holdout_rms_pct,
        "holdout_max_pct": result.holdout_max_pct,
        "n_train": result.n_train,
        "n_holdout": result.n_holdout,
        "solver": result.solver,
        "solver_status": result.solver_status,
        "solve_s": result.solve_s,
        "notes": list(result.notes),
        "model_file": args.out,
        "model": model.to_dict(),
    }
    if args.json:
        print(fileio.dumps_json(summary))
    else:
        print(_identify_table(summary, meas, result))
    return EXIT_OK


def _parse_lag(text):
    if text == "auto":
        return None
    if text.isdecimal():
        return int(text)
    raise DataError(f"--lag must be a non-negative integer or 'auto', got {text!r}")


def _identify_table(s, meas, result):
    dt_ms = 1e3 / meas.sample_rate_Hz
    rows = [
        f"identified {s['model_kind']} Prandtl-Ishlinskii model from {s['file']}",
        f"  input {s['input']}, output {s['output']}, {s['sample_rate_Hz']:g} Hz",
        f"  {s['operators']} play operators, {s['deadzones']} dead-zones"
        + (f", rate gain {result.model.rate_gain_s_per_V:.4g} s/V"
           if result.model.rate_gain_s_per_V else ""),
        f"  lag {s['lag_samples']} samples ({s['lag_samples'] * dt_ms:g} ms), "
        f"initial history {s['initial_history']}",
        "",
        f"  {'error, % of output range':<28}{'RMS':>8}{'max':>8}{'samples':>9}",
        f"  {'training':<28}{s['train_rms_pct']:8.3f}{s['train_max_pct']:8.3f}"
        f"{s['n_train']:9d}",
    ]
    if s["holdout_rms_pct"] is not None:
        rows.append(f"  {'holdout (not fitted)':<28}{s['holdout_rms_pct']:8.3f}"
                    f"{s['holdout_max_pct']:8.3f}{s['n_holdout']:9d}")
    rows += ["", f"  solver {s['solver']}, status {s['solver_status']}, "
                 f"{s['solve_s'] * 1e3:.1f} ms in solves"]
    rows += [f"  note: {n}" for n in s["notes"]]
    if s["model_file"]:
        rows.append(f"  model written to {s['model_file']}")
    return "\n".join(rows)


def _cmd_validate(args):
    from .config import load_config
    from .experiments import design_study, validate_study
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

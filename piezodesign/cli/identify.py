"""``piezodesign identify``: fit a hysteresis model to measured data.

The defaults serve a raw record as it comes off a rig: the sensor lag is estimated, a
start-up transient (a sensor settling, or a first cycle the model cannot follow) is
detected and left out, and the holdout is evaluated from the state the training input
leaves the model in.  The output says what was excluded and, when the training maximum
is far above the RMS, which samples make it so.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from piezodesign.cli.common import EXIT_OK
from piezodesign.errors import ConfigError, DataError
from piezodesign.hysteresis.identification import KINDS, fit_hysteresis
from piezodesign.io import files as fileio
from piezodesign.io.data import load_measurement

HELP = """\
Identify a Prandtl-Ishlinskii hysteresis model from a measured record of actuator
input (command, e.g. volts) and sensor output (e.g. micrometres).

The file is CSV with a header row (choose columns by name) or headerless
whitespace-separated numbers (choose columns by 1-based index).  Give the sampling
as a time column in seconds (--time) or a rate in Hz (--rate).  The model keeps the
file's units.  With --holdout, the last part of the record is kept out of the fit
and the error on it is reported; the model runs through the training input into it,
so no holdout sample sets its state.  Errors are in percent of the output range of the
data they are measured on (RMS and largest absolute error).

By default the sensor lag is estimated (lags 0..7, the range widened while the best
lag sits at its edge) and a start-up transient is detected from the residual of a fit
(errors above 5 robust standard deviations at the start of the record) and left out
of the fit and the figures; the output names the excluded rows and seconds and why.
"""

EXAMPLE = """\
example:
  piezodesign identify Model_Vi_Do.dat --input 1 --output 5 --rate 200 \\
      --model asymmetric --holdout 0.5 -o stage_x.json
  (whitespace file: column 1 the command in V, column 5 the sensor in um, 200 Hz;
  the lag and the start-up transient are found from the data; --lag 2 --warmup 0.05
  would set them instead)
"""


NAME = "identify"
SUMMARY = "fit a hysteresis model to measured data"


def configure(p):
    """Add the arguments of ``piezodesign identify`` to its parser ``p``."""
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
    p.add_argument("--lag", default="auto", metavar="N|auto",
                   help="samples between an input and the sensor's response; 'auto' "
                        "estimates it by the training fit over 0..7, widening the range "
                        "while the best lag sits at its edge (default: %(default)s)")
    p.add_argument("--warmup", default="auto", metavar="SECONDS|auto",
                   help="leading seconds of the record left out of the fit and the error "
                        "(the model still runs through them); 'auto' detects a start-up "
                        "transient and excludes it, 0 excludes nothing (default: %(default)s)")
    p.add_argument("--no-joint", action="store_true",
                   help="skip the joint threshold/weight refinement (faster)")
    p.add_argument("-o", "--out", metavar="MODEL.json",
                   help="write the model as JSON (written atomically)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with the figures instead of a table")


def run(args):
    """Run ``piezodesign identify``: fit, optionally write the model, print the figures; return 0."""
    lag = _parse_lag(args.lag)
    warmup = _parse_warmup(args.warmup)
    if args.out and Path(args.out).resolve() == Path(args.file).resolve():
        raise DataError(f"-o {args.out}: would overwrite the input file")
    meas = load_measurement(args.file, args.input, args.output, time=args.time,
                            rate_Hz=args.rate)
    train, holdout = meas.split(args.holdout) if args.holdout is not None else (meas, None)
    result = fit_hysteresis(train, holdout, kind=args.model, n_operators=args.operators,
                            n_deadzones=args.deadzones, lag_samples=lag, warmup_s=warmup,
                            holdout_state="continue", joint=not args.no_joint)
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
        "lags_searched": list(result.lags_searched),
        "initial_history": result.initial_history,
        "holdout_initial_history": result.holdout_initial_history,
        "train_rms_pct": result.train_rms_pct,
        "train_max_pct": result.train_max_pct,
        "train_max_s": result.train_max_s,
        "holdout_rms_pct": result.holdout_rms_pct,
        "holdout_max_pct": result.holdout_max_pct,
        "holdout_max_s": result.holdout_max_s,
        "n_train": result.n_train,
        "n_holdout": result.n_holdout,
        "excluded": [dict(e) for e in result.excluded],
        "dominant": [dict(d) for d in result.dominant],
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
    raise ConfigError(f"--lag must be a non-negative integer or 'auto', got {text!r}")


def _parse_warmup(text):
    if text == "auto":
        return "auto"
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ConfigError(f"--warmup must be a non-negative number of seconds or 'auto', "
                          f"got {text!r}")
    return seconds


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
    ]
    rows += [
        "",
        f"  {'error, % of output range':<28}{'RMS':>8}{'max':>8}{'samples':>9}{'max at, s':>11}",
        f"  {'training':<28}{s['train_rms_pct']:8.3f}{s['train_max_pct']:8.3f}"
        f"{s['n_train']:9d}{s['train_max_s']:11.3f}",
    ]
    if s["holdout_rms_pct"] is not None:
        rows.append(f"  {'holdout (not fitted)':<28}{s['holdout_rms_pct']:8.3f}"
                    f"{s['holdout_max_pct']:8.3f}{s['n_holdout']:9d}{s['holdout_max_s']:11.3f}")
    rows += ["", f"  solver {s['solver']}, status {s['solver_status']}, "
                 f"{s['solve_s'] * 1e3:.1f} ms in solves"]
    rows += [f"  note: {n}" for n in s["notes"]]
    if s["model_file"]:
        rows.append(f"  model written to {s['model_file']}")
    return "\n".join(rows)

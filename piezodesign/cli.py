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


_DESIGN_HELP = """\
Identify the stage described by CONFIG.toml on its simulated twin (hysteresis from the
Fig. 9 input with minor loops, linear dynamics and small-signal gain from chirps, the
axes coupling), design the SMC+RBF controller from the plant's own scale, tune the PD
and PI comparators with python-control, and write each as a JSON artefact
(smc_rbf.json, pd.json, pi.json) plus design.json with the identified figures, the
gains, their margins and the stability conditions.  Exit 1 when a condition fails.
"""

_DESIGN_EXAMPLE = """\
example:
  piezodesign design reports/p615_default.toml -o my_design
  piezodesign simulate --controller-file my_design/smc_rbf.json --task circle
"""

_SIMULATE_HELP = """\
Run one experiment of the paper (Section 4) on the stage of CONFIG.toml with one
controller, and print its RMS and max tracking error (um, after the first period) and
its chattering (voltage total variation per second).  The controller is designed for
the stage (as 'piezodesign design' does) unless --controller-file names an artefact.
"""

_SIMULATE_EXAMPLE = """\
tasks:
  sine_y_driven  x_d = 40 + 30 sin t um, Y driven by 50 + 30 sin 10t V (Figs. 11, 12)
  multisine      x_d = 70 + 10.5 (sin 5t + sin 7t + sin 10t) um (Figs. 13, 14)
  circle         x_d = 40 + 30 sin t, y_d = 40 + 30 cos t um (Figs. 19, 20)
example:
  piezodesign simulate --task circle --controller pi -o circle_pi.csv
"""

#: command-line ids of the comparison's controllers
CONTROLLER_IDS = {"smc_rbf": "SMC+RBF", "smc_alone": "SMC alone",
                  "smc_paper_gains": "SMC+RBF paper gains", "pd": "PD", "pi": "PI"}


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
                    "models, design and validate controllers, simulate the paper's experiments "
                    "and write the design report.",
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

    p = sub.add_parser("design", help="identify a stage and write tuned controllers (SMC+RBF, PD, PI)",
                       description=_DESIGN_HELP, epilog=_DESIGN_EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG.toml", nargs="?",
                   help="stage and design file (default: the P-615-like default stage)")
    p.add_argument("-o", "--out", default="reports/out/design", metavar="DIR",
                   help="folder for the artefacts (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(handler=_cmd_design)

    p = sub.add_parser("simulate", help="run one experiment of the paper with one controller",
                       description=_SIMULATE_HELP, epilog=_SIMULATE_EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG.toml", nargs="?",
                   help="stage and design file (default: the P-615-like default stage)")
    p.add_argument("--task", default="sine_y_driven", choices=sorted(TASKS),
                   help="experiment (default: %(default)s)")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--controller", default="smc_rbf", choices=sorted(CONTROLLER_IDS),
                     help="controller designed for the stage (default: %(default)s)")
    who.add_argument("--controller-file", metavar="FILE",
                     help="a controller artefact written by 'piezodesign design' (no design run)")
    p.add_argument("-o", "--out", metavar="OUT.json|OUT.csv",
                   help="write the metrics and the time series (JSON) or the time series (CSV)")
    p.add_argument("--every", type=int, default=10, metavar="N",
                   help="keep every N-th sample in the written series (default: %(default)s, 1 kHz)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(handler=_cmd_simulate)

    from . import report
    report.add_parser(sub)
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


def _stage_and_spec(config):
    from .config import load_config
    from .experiments import DesignSpec
    from .plant import p615_like
    return load_config(config) if config else (p615_like(), DesignSpec())


def _cmd_design(args):
    from .artefacts import save_controller
    from .experiments import controllers_of, design_study
    stage, spec = _stage_and_spec(args.config)
    study = design_study(stage, spec)
    ctrls = controllers_of(study)
    out = Path(args.out)
    files = {"smc_rbf.json": ctrls["SMC+RBF"], "pd.json": ctrls["PD"], "pi.json": ctrls["PI"]}
    for name, c in files.items():
        save_controller(c, fileio.safe_output_path(out, name))
    summary = {"command": "design", "config": args.config, "out": str(out),
               "artefacts": sorted(files), "ok": all(a.bound.ok for a in study.axes), "axes": {}}
    for name, a in zip("xy", study.axes):
        summary["axes"][name] = {
            "natural_freq_Hz": a.dynamics.natural_freq_Hz, "damping_ratio": a.dynamics.damping_ratio,
            "small_signal_gains": [f.gain for f in a.dynamics_fits], "coupling": list(a.coupling),
            "hysteresis_holdout_rms_pct": a.identification.holdout_rms_pct,
            "hysteresis_holdout_max_pct": a.identification.holdout_max_pct,
            "smc": {"lambda_per_s": a.smc.gains.lambda_per_s, "eta1_s": a.smc.gains.eta1_s,
                    "eta2_um": a.smc.gains.eta2_um, "K": list(a.smc.gains.K),
                    "gamma_bias": a.smc.gains.gamma_bias,
                    "boundary_layer_um_per_s": a.smc.gains.boundary_layer_um_per_s,
                    "gain_margin_dB": a.smc.gain_margin_dB, "phase_margin_deg": a.smc.phase_margin_deg,
                    "mapping": a.smc.mapping},
            "pd": ctrls["PD"].gains["xy".index(name)].to_dict(),
            "pi": ctrls["PI"].gains["xy".index(name)].to_dict(),
            "bound": a.bound.to_dict(),
        }
    fileio.write_atomic(fileio.safe_output_path(out, "design.json"), fileio.dumps_json(summary) + "\n")
    if args.json:
        print(fileio.dumps_json(summary))
    else:
        rows = [f"designed controllers for {args.config or 'the default stage'}, written to {out}/"]
        for name, a in summary["axes"].items():
            g = a["smc"]
            rows.append(f"  axis {name}: f_n {a['natural_freq_Hz']:.1f} Hz, zeta {a['damping_ratio']:.3f};"
                        f" SMC+RBF lambda {g['lambda_per_s']:.4g} 1/s, eta1 {g['eta1_s']:.4g} s,"
                        f" eta2 {g['eta2_um']:.4g} um, GM {g['gain_margin_dB']:.1f} dB,"
                        f" PM {g['phase_margin_deg']:.1f} deg; PD kp {a['pd']['kp']:.4g},"
                        f" kd {a['pd']['kd']:.4g} s; PI ki {a['pi']['ki']:.4g} 1/s")
        rows.append("  stability conditions: " + ("all hold" if summary["ok"] else
                                                  "a condition FAILS (see design.json; exit 1)"))
        print("\n".join(rows))
    return EXIT_OK if summary["ok"] else EXIT_CHECK_FAILED


def _cmd_simulate(args):
    import numpy as np
    from .artefacts import load_controller
    from .experiments import controllers_of, design_study, run_task
    if args.every < 1:
        raise DataError(f"--every must be a positive integer, got {args.every}")
    stage, spec = _stage_and_spec(args.config)
    if args.controller_file:
        controller = load_controller(args.controller_file)
    else:
        controller = controllers_of(design_study(stage, spec))[CONTROLLER_IDS[args.controller]]
    res, metrics = run_task(stage, controller, args.task, seed=spec.seed)
    summary = {"command": "simulate", "config": args.config, "task": args.task,
               "controller": controller.name, "metrics": metrics}
    if args.out:
        k = slice(None, None, args.every)
        cols = {"t_s": res.t_s[k], "x_um": res.x_um[k, 0], "y_um": res.x_um[k, 1],
                "x_ref_um": res.ref_um[k, 0, 0], "y_ref_um": res.ref_um[k, 1, 0],
                "v_x_V": res.v_cmd_V[k, 0], "v_y_V": res.v_cmd_V[k, 1]}
        if args.out.lower().endswith(".csv"):
            table = np.column_stack(list(cols.values()))
            lines = [",".join(cols)] + [",".join(f"{v:.9g}" for v in row) for row in table]
            fileio.write_atomic(args.out, "\n".join(lines) + "\n")
        elif args.out.lower().endswith(".json"):
            fileio.write_atomic(args.out, fileio.dumps_json(
                {**summary, "series": {n: c.tolist() for n, c in cols.items()}}) + "\n")
        else:
            raise DataError(f"-o {args.out}: the name must end in .json or .csv")
    if args.json:
        print(fileio.dumps_json(summary))
    else:
        rows = [f"{controller.name} on {args.task} ({TASKS[args.task].title}), after the first period:"]
        for ax, m in metrics.items():
            rows.append(f"  {ax}: RMS {m['rms_um']:.4g} um, max {m['max_um']:.4g} um, chattering"
                        f" {m['chatter_v_per_s']:.4g} V/s, largest step {m['max_dv_V']:.4g} V")
        print("\n".join(rows))
    return EXIT_OK

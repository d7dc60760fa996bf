"""``piezodesign robustness``: Monte Carlo over the stage's uncertainty and gain sweeps, on Dask."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from piezodesign.cli.common import CONTROLLER_IDS, EXIT_OK, stage_and_spec
from piezodesign.io import files as fileio
from piezodesign.study import registry
from piezodesign.study.experiments import TASKS
from piezodesign.study.robustness import DEFAULT_TRACK_RMS_UM, DEFAULT_UNSTABLE_UM, GAIN_NAMES

#: Exit code of a study stopped by Ctrl-C (what it had is kept).
EXIT_INTERRUPTED = 130

HELP = """\
Sample the uncertain stage parameters (the [uncertainty] section of CONFIG.toml, or the
defaults) and/or a grid of SMC gains, run every case in the simulator for each chosen
controller and task, and write DIR/cases.parquet (one row per case: its parameters, seed,
controller, task, RMS and max error, chattering, whether the stability conditions hold,
status and failure reason) and DIR/robustness.pdf.

The controllers are designed once on the nominal stage and run unchanged on every sampled
stage (--redesign: designed on each).  The cases run in batches on Dask: a local cluster
of --workers processes on this machine (default: one per CPU), or an existing cluster
with --scheduler tcp://HOST:8786.  Rows are written as batches finish: an interrupted
study keeps them, and --resume runs only the remainder.  The same seed gives the same
cases and results wherever they run.  Progress goes to stderr on a terminal.
"""

EXAMPLE = """\
examples:
  piezodesign robustness -o studies/default
  piezodesign robustness my_stage.toml --cases 1000 --controllers smc_rbf pd pi --tasks circle multisine -o studies/big
  piezodesign robustness --cases 0 --gain-grid lambda_per_s=0.5,1,2 --gain-grid eta2_um=0.5,1,2 -o studies/gains
  piezodesign robustness --scheduler tcp://10.0.0.5:8786 --cases 5000 -o studies/cluster
  piezodesign robustness -o studies/default --resume
"""


NAME = "robustness"
SUMMARY = "Monte-Carlo runs over plant uncertainty and gain sweeps, on Dask"


def configure(p):
    """Add the arguments of ``piezodesign robustness`` to its parser ``p``."""
    p.add_argument("config", metavar="CONFIG.toml", nargs="?",
                   help="stage, design and [uncertainty] file (default: the P-615-like stage, default set)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="study folder")
    p.add_argument("--cases", type=int, default=200, metavar="N",
                   help="members drawn from the uncertainty set (0: the nominal stage only; default %(default)s)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the draws and the runs (default 0)")
    p.add_argument("--controllers", nargs="+", choices=CONTROLLER_IDS, default=["smc_rbf", "pi"], metavar="ID",
                   help=f"controllers ({', '.join(CONTROLLER_IDS)}; default smc_rbf pi)")
    p.add_argument("--tasks", nargs="+", choices=list(TASKS), default=["circle"], metavar="TASK",
                   help=f"tasks ({', '.join(TASKS)}; default circle)")
    p.add_argument("--gain-grid", action="append", default=[], metavar="NAME=F1,F2,...",
                   help=f"sweep an SMC gain over factors of its designed value (repeatable; NAME one of "
                        f"{', '.join(GAIN_NAMES)})")
    p.add_argument("--redesign", action="store_true", help="design the controllers on each sampled stage")
    p.add_argument("--duration", type=float, metavar="S", help="run length of every case (default each task's)")
    p.add_argument("--track-um", type=float, default=DEFAULT_TRACK_RMS_UM, metavar="UM",
                   help="a case tracks below this RMS error (default %(default)s)")
    p.add_argument("--unstable-um", type=float, default=DEFAULT_UNSTABLE_UM, metavar="UM",
                   help="a case is unstable above this max error (default %(default)s)")
    eng = p.add_mutually_exclusive_group()
    eng.add_argument("--workers", type=int, metavar="N", help="processes of the local Dask cluster (default: CPUs)")
    eng.add_argument("--scheduler", metavar="ADDRESS", help="address of an existing Dask scheduler")
    eng.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    p.add_argument("--batch-size", type=int, metavar="N", help="cases per Dask task (default: automatic)")
    p.add_argument("--resume", action="store_true", help="finish the study in DIR (same options)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.add_argument("--json", action="store_true", help="print the paths and summary as one JSON object")


def run(args) -> int:
    """Run ``piezodesign robustness``.

    Returns the exit code: 0 when the study is complete, 130 when interrupted (its rows are kept).
    """
    from piezodesign.io.config import load_uncertainty
    from piezodesign.stage.uncertainty import UncertaintySet
    from piezodesign.study.experiments import design_study
    from piezodesign.study.robustness import StudyContext, parse_gain_grid, plan_study
    from piezodesign.study.robustness_engine import StudyProgress, connect, run_study
    from piezodesign.study.robustness_pdf import write_pdf

    stage, spec, source = stage_and_spec(args.config)
    uncertainty = load_uncertainty(args.config) if args.config else UncertaintySet()
    plan = plan_study(stage, uncertainty, n_samples=args.cases, seed=args.seed,
                      controllers=[registry.entry(c).label for c in args.controllers], tasks=args.tasks,
                      gain_grid=parse_gain_grid(args.gain_grid), duration_s=args.duration, redesign=args.redesign,
                      track_rms_um=args.track_um, unstable_um=args.unstable_um)
    out = Path(args.out)
    say = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))  # noqa: E731
    if args.scheduler is not None:   # before the design: a scheduler that does not answer fails at once
        with connect(scheduler=args.scheduler):
            pass

    def context():
        design = None
        if not plan.redesign:
            say("piezodesign robustness: designing the controllers on the nominal stage ...")
            design = design_study(stage, spec)
        return StudyContext.of(plan, stage, design, spec)

    progress = StudyProgress(len(plan.cases), enabled=False if args.quiet else None)
    try:
        r = run_study(plan, context, out, workers=args.workers, scheduler=args.scheduler, serial=args.serial,
                      batch_size=args.batch_size, resume=args.resume, progress=progress,
                      manifest_extra={"stage": source})
    except KeyboardInterrupt:
        print(f"piezodesign robustness: interrupted; the finished cases are in {out / 'cases.parquet'}: "
              f"run again with --resume to finish", file=sys.stderr)
        return EXIT_INTERRUPTED
    manifest = fileio.load_json(out / "study.json")
    summary = write_pdf(r.rows, out / "robustness.pdf", manifest=manifest, track_rms_um=plan.track_rms_um)
    if args.json:
        print(fileio.dumps_json({"command": "robustness", "table": str(r.table_path),
                                 "pdf": str(out / "robustness.pdf"), "cases": len(r.rows), "run": r.n_run,
                                 "failed": r.n_failed, "elapsed_s": r.elapsed_s, "summary": summary.to_dict()}))
    else:
        print(f"{len(r.rows)} cases in {r.table_path} ({r.n_run} run now in {r.elapsed_s:.1f} s, "
              f"{r.n_failed} not ok), figures in {out / 'robustness.pdf'}")
        for g in summary.groups:
            bound = "-" if g["bound_holds"] is None else f"{100 * g['bound_holds']:.0f} %"
            med = "-" if g["rms_median_um"] is None else f"{g['rms_median_um']:.3g} um"
            print(f"  {g['controller']:10s} {g['task']:14s} stable {100 * g['stable']:.0f} %, tracks "
                  f"{100 * g['tracks']:.0f} %, bound holds {bound}, median RMS {med}")
    return EXIT_OK

"""``piezodesign simulate``: one experiment of the paper with one controller."""

from __future__ import annotations

import argparse

from piezodesign.cli.common import CONTROLLER_IDS, EXIT_OK, stage_and_spec
from piezodesign.errors import DataError
from piezodesign.io import files as fileio
from piezodesign.study.experiments import TASKS

HELP = """\
Run one experiment of the paper (Section 4) on the stage of CONFIG.toml with one
controller, and print its RMS and max tracking error (um, after the first period) and
its chattering (voltage total variation per second).  The controller is designed for
the stage (as 'piezodesign design' does) unless --controller-file names an artefact.
"""

EXAMPLE = """\
tasks:
  sine_y_driven  x_d = 40 + 30 sin t um, Y driven by 50 + 30 sin 10t V (Figs. 11, 12)
  multisine      x_d = 70 + 10.5 (sin 5t + sin 7t + sin 10t) um (Figs. 13, 14)
  circle         x_d = 40 + 30 sin t, y_d = 40 + 30 cos t um (Figs. 19, 20)
example:
  piezodesign simulate --task circle --controller pi -o circle_pi.csv
"""


NAME = "simulate"
SUMMARY = "run one experiment of the paper with one controller"


def configure(p):
    """Add the arguments of ``piezodesign simulate`` to its parser ``p``."""
    p.add_argument("config", metavar="CONFIG.toml", nargs="?",
                   help="stage and design file (default: the P-615-like default stage)")
    p.add_argument("--task", default="sine_y_driven", choices=sorted(TASKS),
                   help="experiment (default: %(default)s)")
    who = p.add_mutually_exclusive_group()
    who.add_argument("--controller", default="smc_rbf", choices=sorted(CONTROLLER_IDS),
                     help="controller designed for the stage (default: %(default)s)")
    who.add_argument("--controller-file", metavar="FILE",
                     help="a controller artefact written by 'piezodesign design' (no design run)")
    p.add_argument("--reference", choices=("fitted", "paper"), default="fitted",
                   help="fitted (default): the paper's reference where the stage reaches it, else the same"
                        " shape scaled into its reachable range; paper: as written, refused (exit 2) when"
                        " the stage cannot reach it")
    p.add_argument("-o", "--out", metavar="OUT.json|OUT.csv",
                   help="write the metrics and the time series (JSON) or the time series (CSV)")
    p.add_argument("--every", type=int, default=10, metavar="N",
                   help="keep every N-th sample in the written series (default: %(default)s, 1 kHz)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")


def run(args):
    """Run ``piezodesign simulate``: one task with one controller; print or write its metrics.

    Returns the exit code: 0.
    """
    import numpy as np
    from piezodesign.io.artefacts import load_controller
    from piezodesign.study.experiments import design_study, run_task, task_fits
    from piezodesign.study.registry import entry
    if args.every < 1:
        raise DataError(f"--every must be a positive integer, got {args.every}")
    stage, spec, _ = stage_and_spec(args.config)
    as_written = getattr(args, "reference", "fitted") == "paper"
    if args.controller_file:
        controller = load_controller(args.controller_file)
        models = controller.models
    else:
        study = design_study(stage, spec)
        controller = entry(args.controller).factory(study)
        models = study.models
    fit = task_fits(stage, models, [args.task], as_written=as_written)[args.task]
    res, metrics = run_task(stage, controller, args.task, seed=spec.seed, reference=fit.reference)
    summary = {"command": "simulate", "config": args.config, "task": args.task,
               "controller": controller.name, "reference": fit.to_dict(), "metrics": metrics}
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
        rows = [f"{controller.name} on {args.task} ({TASKS[args.task].title}), after the first period:",
                f"  reference: {fit.describe()}"]
        for ax, m in metrics.items():
            rows.append(f"  {ax}: RMS {m['rms_um']:.4g} um, max {m['max_um']:.4g} um, chattering"
                        f" {m['chatter_v_per_s']:.4g} V/s, largest step {m['max_dv_V']:.4g} V")
        print("\n".join(rows))
    return EXIT_OK

"""``piezodesign report``: the design report (PDF) and its metrics (JSON)."""

from __future__ import annotations

import argparse
from pathlib import Path

from piezodesign.cli.common import EXIT_OK, EXIT_PARTIAL
from piezodesign.errors import DataError
from piezodesign.io import files as fileio
from piezodesign.study.experiments import TASKS
from piezodesign.study.report import DEFAULT_OUT, VERDICTS, build_report, count_phrase

HELP = """\
Run the paper's study on a stage and write a multi-page PDF report with a metrics file
beside it (same name, .json): the stage and its assumptions, the linearised model, the
hysteresis identification (simulated stage and the measured DBO data), inverse
feedforward alone, the designed gains beside the paper's Tables 1 and 2, the stability
bound and the Lyapunov check, Fig. 3, the experiments of Sections 4.1-4.3 (Figs. 11-20),
a comparison of every controller on every task, a rate-dependence ablation, and a
summary of where the simulation agrees with the paper, generated from the numbers.

Without CONFIG.toml: the default P-615-like stage.  The files are replaced only when the
whole run succeeds.  Progress goes to stderr on a terminal.  With SOURCE_DATE_EPOCH set,
two runs give identical files.

When a controller's design is refused (no SMC+RBF, PD or PI meets the margins over the
uncertainty set), the report is still written with what could be designed: the refused
controller's pages say "refused" with the limit it misses and the best the design reaches,
the summary says so, and the exit code is 3 (partial).  A refused identification writes
nothing (exit code 2).

exit codes: 0 the report is written; 3 written but partial (a design was refused, listed
under "refused" in the metrics); 2 bad input or nothing could be designed.
"""

EXAMPLE = """\
examples:
  piezodesign report
  piezodesign report my_stage.toml -o reports/out/my_stage.pdf --quiet
  piezodesign report --task circle --no-ablation -o /tmp/quick.pdf
"""


NAME = "report"
SUMMARY = "build the paper report (PDF) and its metrics (JSON)"


def configure(p):
    """Add the arguments of ``piezodesign report`` to its parser ``p``."""
    p.add_argument("config", metavar="CONFIG.toml", nargs="?",
                   help="stage and design file (default: the P-615-like default stage)")
    p.add_argument("-o", "--out", default=str(DEFAULT_OUT), metavar="OUT.pdf",
                   help="report path; the metrics go to OUT.json (default: %(default)s)")
    p.add_argument("--data", metavar="DIR",
                   help="folder of the measured DBO data (default: $PIEZODESIGN_DBO_DIR or ../shared/data/dbo; "
                        "skipped with a note when absent)")
    p.add_argument("--task", action="append", choices=list(TASKS), metavar="TASK",
                   help=f"run only this task (repeatable; default all: {', '.join(TASKS)})")
    p.add_argument("--no-ablation", action="store_true", help="leave out the rate-dependence ablation")
    p.add_argument("--robustness", metavar="DIR/cases.parquet",
                   help="add the robustness page from a study table of 'piezodesign robustness' "
                        "(no study runs without it)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true",
                   help="print the paths, page count and summary as one JSON object")


def run(args) -> int:
    """Run ``piezodesign report``: build the report and print where it went and its summary.

    Returns the exit code: 0 when the report is written, 3 (:data:`EXIT_PARTIAL`) when it is written
    but partial (a controller's design was refused).
    """
    if args.data is not None and not Path(args.data).is_dir():
        raise DataError(f"--data {args.data}: not a folder")
    r = build_report(args.config, args.out, tasks=args.task, dbo_dir=args.data,
                     ablation=not args.no_ablation, quiet=args.quiet, robustness=args.robustness)
    S = r.metrics["summary"]
    refused = r.metrics.get("refused") or {}
    if args.json:
        print(fileio.dumps_json({"command": "report", "config": args.config, "pdf": str(r.pdf_path),
                                 "metrics": str(r.metrics_path), "pages": r.n_pages, "partial": bool(refused),
                                 "refused": refused, "summary": S["statements"]}))
    else:
        print(f"report written to {r.pdf_path} ({r.n_pages} pages), metrics to {r.metrics_path}"
              + (" (partial)" if refused else ""))
        for label, e in refused.items():
            if e["design"] == label:
                print(f"  refused: {label} (axis {e['axis']}): {e['error']}")
        print(f"summary: {count_phrase(S)}")
        for s in S["statements"]:
            print(f"  [{VERDICTS[s['agrees']].short}] {s['paper']}")
    return EXIT_PARTIAL if refused else EXIT_OK

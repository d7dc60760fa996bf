"""Reproduce the paper's experiments on the default simulated stage, as one PDF report.

Run:  python scripts/reproduce_paper.py [-o OUT.pdf] [--quiet]

Identifies the stage's hysteresis, dynamics and coupling, designs SMC+RBF from them,
tunes the PD and PI comparators, runs every experiment of Sections 4.1-4.3 and writes
the report with its metrics file beside it (OUT.json).  To use your own stage, copy
reports/p615_default.toml, edit it, and pass it to ``piezodesign report``.
"""

import argparse
import sys

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

from piezodesign.errors import PiezoDesignError
from piezodesign.study.report import DEFAULT_OUT, build_report


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--out", default=str(DEFAULT_OUT), metavar="OUT.pdf",
                        help="report path; the metrics go to OUT.json (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    args = parser.parse_args()
    try:
        result = build_report(out=args.out, quiet=args.quiet)
    except PiezoDesignError as exc:
        sys.exit(f"error: {exc}")
    summary = result.metrics["summary"]
    print(f"{result.n_pages} pages written to {result.pdf_path}, metrics to {result.metrics_path}")
    for s in summary["statements"]:
        mark = {True: "agrees ", False: "differs", None: "n/j    "}[s["agrees"]]
        print(f"  [{mark}] {s['paper']}")


if __name__ == "__main__":
    main()

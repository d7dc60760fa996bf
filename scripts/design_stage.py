"""Design controllers for your own stage from a TOML file, check them, and write a report.

Run:  python scripts/design_stage.py STAGE.toml [-o DIR] [--task ID ...] [--quiet]

Copy reports/p615_default.toml, change what differs on your stage (its schema is in
piezodesign/config.py), and run this.  It identifies the stage, designs SMC+RBF from the
plant's own scale, tunes PD and PI, checks every stability condition, writes the three
controllers as JSON artefacts (load them with piezodesign.io.artefacts.load_controller) and
the design report with its metrics into DIR.  Exits 1 when a stability condition fails.
"""

import argparse
import sys
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

from piezodesign.io.artefacts import save_controller
from piezodesign.io.config import load_config
from piezodesign.errors import PiezoDesignError
from piezodesign.study.experiments import controllers_of, design_study
from piezodesign.study.registry import REGISTRY
from piezodesign.io.files import safe_output_path
from piezodesign.study.report import build_report


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", metavar="STAGE.toml")
    parser.add_argument("-o", "--out", default="reports/out/my_stage", metavar="DIR",
                        help="folder for the artefacts and the report (default: %(default)s)")
    parser.add_argument("--task", action="append", metavar="ID",
                        help="experiments in the report (repeatable; default all)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    args = parser.parse_args()
    out = Path(args.out)
    try:
        stage, spec = load_config(args.config)
        study = design_study(stage, spec)
        controllers = controllers_of(study)
        for entry in REGISTRY:
            if entry.artefact:
                save_controller(controllers[entry.label], safe_output_path(out, entry.artefact))
        for a in study.axes:
            print(a.bound.table(), end="\n\n")
        report = build_report(args.config, "report.pdf", out_dir=out, tasks=args.task,
                              ablation=False, quiet=args.quiet)
    except PiezoDesignError as exc:
        sys.exit(f"error: {exc}")
    print(f"controllers and a {report.n_pages}-page report written to {out}/")
    return 0 if all(a.bound.ok for a in study.axes) else 1


if __name__ == "__main__":
    sys.exit(main())

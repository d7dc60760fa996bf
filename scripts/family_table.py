"""Design, validate and run the paper's tasks on every stage of the family; print the family table.

Run:  python scripts/family_table.py [STAGE.toml ...] [--periods N] [--json OUT.json]

Default: every ``tests/stages/*.toml`` (the envelope of README.md, written by
``scripts/make_family.py``).  Per stage: the design result (or the design's refusal, with the
limit it names), the smallest gain and phase margins and the largest sensitivity peak of
SMC+RBF, PD and PI over the corners of the uncertainty set, which tasks were scaled into the
stage's reachable range and by how much, and the RMS error of each controller on each task
(``piezodesign.study.family``).  The printed table is pasted into docs/family.md.
"""

import argparse
import sys
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

from piezodesign.io import files as fileio  # noqa: E402
from piezodesign.study.family import family_table, run_stage  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("stages", nargs="*", metavar="STAGE.toml",
                        help="stage files (default: tests/stages/*.toml)")
    parser.add_argument("--periods", type=int, default=3,
                        help="periods of each task run, the first not measured (default: %(default)s, the paper's)")
    parser.add_argument("--json", metavar="OUT.json", help="also write the rows as JSON")
    args = parser.parse_args()
    root = Path(__file__).resolve().parents[1]
    stages = [Path(s) for s in args.stages] or sorted((root / "tests" / "stages").glob("*.toml"))
    if not stages:
        sys.exit("no stage files")
    rows = []
    for path in stages:
        row = run_stage(path, periods=args.periods)
        rows.append(row)
        secs = ", ".join(f"{k} {v:.0f} s" for k, v in row.seconds.items())
        print(f"{row.name}: {'designed' if row.designed else 'refused'} ({secs})"
              + "".join(f"\n  {f}" for f in row.failures()), flush=True)
    print()
    print(family_table(rows))
    if args.json:
        data = [{"name": r.name, "figures": r.figures, "designed": r.designed, "design_error": r.design_error,
                 "identified": r.identified, "margins": r.margins, "tasks": r.tasks,
                 "runs": {f"{c} {t}": v for (c, t), v in r.runs.items()}, "validation_ok": r.validation_ok,
                 "failures": r.failures()} for r in rows]
        fileio.write_atomic(args.json, fileio.dumps_json(data) + "\n")


if __name__ == "__main__":
    main()

"""Wall time of each stage of the paper report's pipeline.

Run:  python scripts/bench_report.py [-o OUT.pdf] [--task TASK ...] [--budget SECONDS]

Builds the whole report (every experiment) once and prints the time of each step:
imports, the design study, each experiment, the drawing of the pages.  The first run
after a change to any module of the package also compiles the numba kernels (their
cache is keyed on the package sources), so run it twice to see both the cold and the
warm figure.  Exit status 1 when the total exceeds the budget (default 60 s).
"""

import argparse
import sys
import time

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

T0 = time.perf_counter()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--out", default="reports/out/bench_report.pdf", metavar="OUT.pdf")
    parser.add_argument("--task", action="append", metavar="TASK", help="only this task (repeatable)")
    parser.add_argument("--budget", type=float, default=60.0, metavar="SECONDS")
    args = parser.parse_args()

    t = time.perf_counter()
    from piezodesign.study import report
    import piezodesign.study.experiments  # noqa: F401  (control, casadi, numba: the import cost)
    t_import = time.perf_counter() - t

    progress = report.Progress(enabled=False)
    result = report.build_report(out=args.out, tasks=args.task, progress=progress)
    total = time.perf_counter() - T0
    print(f"paper report: {result.n_pages} pages, {len(result.printed)} printed numbers -> {result.pdf_path}")
    print(f"{'step':62s} {'seconds':>8s}")
    print(f"{'interpreter start and imports':62s} {t_import + (t - T0):8.2f}")
    for step, seconds in result.timings:
        print(f"{step:62s} {seconds:8.2f}")
    print(f"{'total wall time':62s} {total:8.2f}   (budget {args.budget:g} s)")
    return 0 if total <= args.budget else 1


if __name__ == "__main__":
    sys.exit(main())

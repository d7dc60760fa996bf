"""Benchmark design plus validation of one stage: the robust design against a nominal-only one.

Runs, in one process, on the default stage (or ``--config CONFIG.toml``):

1. the baseline: the design with ``uncertainty = None`` (the nominal loop only, what the
   toolbox designed before the uncertainty set), then its validation;
2. the toolbox's design (``design_study``: identification on the stage, SMC+RBF and the
   comparators held over every corner of the uncertainty set), then its validation
   (``validate_study``, what ``piezodesign validate`` runs: the certificate on every task);

and prints the seconds of each step side by side.  Kernel compilation is excluded: a warm-up
design runs first (numba caches kernels on disk, so a user's second run starts warm as
well).  Target: design plus validation of one stage in at most 20 s.

Usage::

    python scripts/bench_design.py [--config CONFIG.toml] [--no-warmup]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

TARGET_S = 20.0


def _timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def main(argv=None):
    """Print the design and validation times, baseline beside the robust design.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="stage TOML (default: the default stage)")
    ap.add_argument("--no-warmup", action="store_true", help="time the first run (kernel compilation included)")
    args = ap.parse_args(argv)

    from piezodesign.study.experiments import TASKS, design_study, stage_and_spec, validate_study

    stage, spec = stage_and_spec(args.config)[:2]
    nominal_spec = dataclasses.replace(spec, uncertainty=None)
    if not args.no_warmup:
        _timed(design_study, stage, nominal_spec)
    rows = []
    for label, sp in (("nominal-only design (baseline)", nominal_spec), ("robust design (toolbox)", spec)):
        study, t_design = _timed(design_study, stage, sp)
        _, t_validate = _timed(validate_study, study, "circle", list(TASKS))
        rows.append((label, t_design, t_validate))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"design + validation of one stage ({args.config or 'default stage'}); "
          f"{os.cpu_count()} CPUs, load average {load:.2f}")
    print(f"{'':32s}{'design s':>10s}{'validate s':>12s}{'total s':>10s}")
    for label, td, tv in rows:
        print(f"{label:32s}{td:10.1f}{tv:12.1f}{td + tv:10.1f}")
    total = rows[-1][1] + rows[-1][2]
    print(f"target: robust design + validation <= {TARGET_S:g} s: {'met' if total <= TARGET_S else 'MISSED'}"
          f" ({total:.1f} s; the robust set costs {total - rows[0][1] - rows[0][2]:+.1f} s over the baseline)")


if __name__ == "__main__":
    main()

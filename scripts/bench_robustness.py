"""Benchmark the robustness engine: throughput in process, on 1 and on 2 Dask workers, and the per-task overhead.

Designs the controllers once on the default stage, plans ``--cases`` members of the default
uncertainty set run by SMC+RBF on the circle task for ``--duration`` s each (about 0.2 s of
compute a case at the default 5 s), and runs the same cases

1. serially in this process (:func:`~piezodesign.study.robustness_engine.run_study` with ``serial``);
2. on a loopback LocalCluster of 1 worker process;
3. on a loopback LocalCluster of 2 worker processes;

checking that the three tables are equal.  Throughput counts from the first submission to
the last row written (the cluster's start and the workers' kernel loading are printed
apart).  The per-task overhead is the round trip of a no-op task through the scheduler,
and the 1-worker run's extra time over the serial loop per batch.  Target on a 2-core
machine: 2 workers at least 1.7x the serial throughput.

Usage::

    python scripts/bench_robustness.py [--cases 48] [--duration 5] [--batch-size 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=48)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--batch-size", type=int, default=3)
    ap.add_argument("--noop-tasks", type=int, default=200)
    args = ap.parse_args(argv)

    import pyarrow.parquet as pq
    from distributed import Client, LocalCluster

    from piezodesign.stage.plant import p615_like
    from piezodesign.study.experiments import design_study
    from piezodesign.study.robustness import StudyContext, plan_study
    from piezodesign.study.robustness_engine import run_study

    stage = p615_like()
    t = time.perf_counter()
    design = design_study(stage)
    print(f"design on the nominal stage: {time.perf_counter() - t:.1f} s")
    plan = plan_study(stage, n_samples=args.cases, seed=0, controllers=("SMC+RBF",), tasks=("circle",),
                      duration_s=args.duration)
    ctx = StudyContext.of(plan, stage, design)
    ctx.warm()
    quiet = lambda rows: None  # noqa: E731
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        r = run_study(plan, ctx, tmp / "serial", serial=True, batch_size=args.batch_size, progress=quiet)
        out["serial"] = (r.elapsed_s, 0.0)
        tables = {"serial": pq.read_table(r.table_path)}
        for n in (1, 2):
            t = time.perf_counter()
            r = run_study(plan, ctx, tmp / f"w{n}", workers=n, batch_size=args.batch_size, progress=quiet)
            total = time.perf_counter() - t
            out[f"{n} worker{'s' if n > 1 else ''}"] = (r.elapsed_s, total - r.elapsed_s)
            tables[n] = pq.read_table(r.table_path)
        same = all(tables[k].equals(tables["serial"]) for k in (1, 2))

        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster, Client(cluster) as client:
            client.submit(int, 0, pure=False).result()
            t = time.perf_counter()
            for k in range(args.noop_tasks):
                client.submit(int, k, pure=False).result()
            noop_ms = (time.perf_counter() - t) / args.noop_tasks * 1e3

    n_batches = -(-args.cases // args.batch_size)
    serial_s = out["serial"][0]
    print(f"{args.cases} cases (SMC+RBF, circle, {args.duration:g} s each), batches of {args.batch_size}: "
          f"{serial_s / args.cases:.3f} s a case in process; tables equal: {same}")
    print(f"{'engine':12s} {'run s':>8s} {'cases/s':>9s} {'speed-up':>9s} {'start s':>8s}")
    for name, (run_s, start_s) in out.items():
        print(f"{name:12s} {run_s:8.2f} {args.cases / run_s:9.2f} {serial_s / run_s:8.2f}x {start_s:8.1f}")
    extra_ms = (out["1 worker"][0] - serial_s) / n_batches * 1e3
    print(f"per-task overhead: {noop_ms:.2f} ms a no-op task (round trip, one at a time); "
          f"{extra_ms:.1f} ms a batch of {args.batch_size} cases on 1 worker beyond the serial loop "
          f"({extra_ms / (args.batch_size * serial_s / args.cases * 1e3) * 100:.1f} % of its compute)")
    print("target: 2 workers >= 1.7x serial: "
          + ("met" if serial_s / out["2 workers"][0] >= 1.7 else "NOT met"))


if __name__ == "__main__":
    main()

"""Benchmark the robustness engine: throughput in process, on 1 and on 2 Dask workers, where the time goes.

Designs the controllers once on the default stage, plans ``--cases`` members of the default
uncertainty set run by SMC+RBF on the circle task for ``--duration`` s each (about 0.2 s of
compute a case at the default 5 s), and runs the same cases, in this order,

1. serially in this process (:func:`~piezodesign.study.robustness_engine.run_study` with ``serial``);
2. on a loopback LocalCluster of 2 worker processes started with Dask's default settings
   (passed to the engine as an existing scheduler): the A of an A/B;
3. on the engine's own LocalCluster of 2 workers (its
   :data:`~piezodesign.study.robustness_engine.LOCAL_CLUSTER_CONFIG`): the B;
4. on the engine's LocalCluster of 1 worker;
5. serially again (the speed-ups are against the mean of the two serial runs; their spread
   shows how much the machine drifted meanwhile);

checking that every table equals the first serial one.  Throughput counts from the first
submission to the last row written (the cluster's start and the workers' kernel loading are
printed apart).  For each run it prints, per case, the wall time, the CPU time of the thread
that ran it and the time that thread waited for a CPU (Linux's run-queue delay: other
processes held both cores), the share of the run the workers spent in cases, and the CPU
that Dask itself used a case (client, scheduler, nannies, and the workers' other threads).
A case's wall time is its CPU time plus its wait (plus any blocking, "other"); its page
faults count the fresh memory the kernel mapped and zeroed for it (Dask's default worker
environment has every case's arrays mapped afresh: see
:data:`~piezodesign.study.robustness_engine.WORKER_ENVIRON`).

The per-task overhead is the round trip of a no-op task through the scheduler.  Target on a
2-core machine: 2 workers at least 1.7x the serial throughput; judged only when the machine
was quiet (the task threads waited for a CPU less than 5 % of their wall time in the serial
runs and the engine's 2-worker run), else "not judged", with the figures.

Usage::

    python scripts/bench_robustness.py [--cases 48] [--duration 5] [--batch-size 3]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

#: Judge the target only when every run's task threads waited for a CPU less than this share of their wall.
QUIET_WAIT_FRACTION = 0.05


def _figures(run, n_cases):
    """Per-case means (ms), the busy share and Dask's CPU a case of one run."""
    t = run.timings
    wall = sum(x["wall_s"] for x in t)
    cpu = sum(x["cpu_s"] for x in t)
    waits = [x["wait_s"] for x in t]
    wait = None if any(w is None for w in waits) else sum(waits)
    other_threads = sum(x["process_cpu_s"] - x["cpu_s"] for x in t)
    faults = [x["minor_faults"] for x in t]
    threads = max(run.n_workers, 1)
    dask_cpu = (run.client_cpu_s - (cpu if run.n_workers == 0 else 0.0) + other_threads) / n_cases
    return {"wall_ms": wall / n_cases * 1e3, "cpu_ms": cpu / n_cases * 1e3,
            "wait_ms": None if wait is None else wait / n_cases * 1e3,
            "wait_frac": None if wait is None else wait / wall,
            "busy": wall / (threads * run.elapsed_s), "dask_cpu_ms": dask_cpu * 1e3,
            "faults": None if any(f is None for f in faults) else sum(faults) / n_cases}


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
    print(f"design on the nominal stage: {time.perf_counter() - t:.1f} s; load average at start "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    plan = plan_study(stage, n_samples=args.cases, seed=0, controllers=("SMC+RBF",), tasks=("circle",),
                      duration_s=args.duration)
    ctx = StudyContext.of(plan, stage, design)
    ctx.warm()
    quiet = lambda rows: None  # noqa: E731
    runs, tables = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def study(name, **kw):
            t = time.perf_counter()
            r = run_study(plan, ctx, tmp / f"run{len(runs)}", batch_size=args.batch_size, progress=quiet, **kw)
            runs.append((name, r, time.perf_counter() - t - r.elapsed_s, os.getloadavg()[0]))
            tables.append(pq.read_table(r.table_path))

        study("serial", serial=True)
        t = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.ERROR) as cluster:
            start_s = time.perf_counter() - t
            study("2 w, Dask defaults", scheduler=cluster.scheduler_address)
            runs[-1] = runs[-1][:2] + (runs[-1][2] + start_s,) + runs[-1][3:]
        study("2 workers", workers=2)
        study("1 worker", workers=1)
        study("serial again", serial=True)
        same = all(tab.equals(tables[0]) for tab in tables[1:])

        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            client.submit(int, 0, pure=False).result()
            t = time.perf_counter()
            for k in range(args.noop_tasks):
                client.submit(int, k, pure=False).result()
            noop_ms = (time.perf_counter() - t) / args.noop_tasks * 1e3

    serial_runs = [r.elapsed_s for name, r, _, _ in runs if name.startswith("serial")]
    serial_s = sum(serial_runs) / len(serial_runs)
    print(f"{args.cases} cases (SMC+RBF, circle, {args.duration:g} s each), batches of {args.batch_size}: "
          f"{serial_s / args.cases:.3f} s a case in process (serial runs {serial_runs[0]:.2f} s and "
          f"{serial_runs[1]:.2f} s); tables equal: {same}")
    print(f"{'engine':19s} {'run s':>6s} {'cases/s':>7s} {'speed-up':>8s} {'start s':>7s} | per case, ms: "
          f"{'wall':>6s} {'CPU':>6s} {'wait':>6s} {'other':>5s} {'faults':>6s} | {'busy':>5s} {'Dask CPU':>8s} {'load':>5s}")
    figures = {}
    for name, r, start_s, load in runs:
        f = figures[name] = _figures(r, args.cases)
        wait = "   n/a" if f["wait_ms"] is None else f"{f['wait_ms']:6.1f}"
        other = f["wall_ms"] - f["cpu_ms"] - (f["wait_ms"] or 0.0)
        faults = "   n/a" if f["faults"] is None else f"{f['faults']:6.0f}"
        print(f"{name:19s} {r.elapsed_s:6.2f} {args.cases / r.elapsed_s:7.2f} {serial_s / r.elapsed_s:7.2f}x "
              f"{start_s:7.1f} |               {f['wall_ms']:6.1f} {f['cpu_ms']:6.1f} {wait} {other:5.1f} {faults} | "
              f"{f['busy'] * 100:4.0f}% {f['dask_cpu_ms']:6.1f}ms {load:5.2f}")
    print("  wall = CPU of the task thread + wait (ready, but both cores held by other processes) + other "
          "(blocked); faults: fresh pages the kernel mapped and zeroed for the case; busy: the workers' share "
          "of the run spent in cases; Dask CPU: client, scheduler, nannies and the workers' other threads, a case")
    one = next(r for name, r, _, _ in runs if name == "1 worker")
    extra_ms = (one.elapsed_s - serial_s) / -(-args.cases // args.batch_size) * 1e3
    print(f"per-task overhead: {noop_ms:.2f} ms a no-op task (round trip, one at a time); "
          f"{extra_ms:.1f} ms a batch of {args.batch_size} cases on 1 worker beyond the serial loop")
    speedup = serial_s / next(r.elapsed_s for name, r, _, _ in runs if name == "2 workers")
    waits = {name: f["wait_frac"] for name, f in figures.items() if name in ("serial", "2 workers", "serial again")}
    loud = {name: w for name, w in waits.items() if w is None or w >= QUIET_WAIT_FRACTION}
    verdict = "met" if speedup >= 1.7 else "NOT met"
    if loud:
        verdict = (f"not judged ({speedup:.2f}x measured): the machine was not quiet, the task threads waited "
                   "for a CPU " + ", ".join("n/a" if w is None else f"{w * 100:.0f} %" for w in loud.values())
                   + " of their wall time in " + ", ".join(loud) + f" (judged below {QUIET_WAIT_FRACTION:.0%})")
    print(f"target: 2 workers >= 1.7x serial: {verdict}; load average at end "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()

"""Benchmark the robustness engine: throughput in process, on 1 and on 2 Dask workers, where the time goes.

Designs the controllers once on the default stage, plans ``--cases`` members of the default
uncertainty set run by SMC+RBF on the circle task for ``--duration`` s each (about 0.2 s of
compute a case at the default 5 s), and runs the same cases ``--rounds`` times in turn as

1. serially in this process (:func:`~piezodesign.study.robustness_engine.run_study` with ``serial``);
2. on the engine's own LocalCluster of 2 workers (its
   :data:`~piezodesign.study.robustness_engine.LOCAL_CLUSTER_CONFIG`);
3. as two plain processes without Dask, each running half the cases through the same serial
   loop, started together once both have loaded the kernels and run one case (as the engine's
   workers do), with the engine's worker malloc settings: the machine's own ceiling for two
   processes, the baseline no engine can beat;

then serially once more, then once on a loopback LocalCluster of 2 workers with Dask's default
settings (passed to the engine as an existing scheduler) and once on the engine's LocalCluster
of 1 worker.  Every table must equal the first serial one.

This virtual machine's CPU cost per case drifts by 30-45 % from one minute to the next, so
each round's speed-ups are against the mean of the serial runs before and after it (the
interleaving puts the drift into both sides of the ratio), and the verdict is on the median
round.  Throughput counts from the first submission to the last row written (cluster start
and kernel loading are printed apart).  For each run it prints, per case, the wall time, the
CPU time of the thread that ran it and the time that thread waited for a CPU (Linux's
run-queue delay: other processes held both cores), the share of the run the workers spent in
cases, and the CPU that Dask itself used a case (client, scheduler, nannies, and the workers'
other threads).  A case's page faults count the fresh memory the kernel mapped and zeroed for
it (see :data:`~piezodesign.study.robustness_engine.WORKER_ENVIRON`).

The per-task overhead is the round trip of a no-op task through the scheduler.  Target on a
2-core machine: 2 workers at least 1.7x the serial throughput; judged only when the machine
was quiet (the task threads waited for a CPU less than 5 % of their wall time in the serial
and 2-worker runs of the round), else "not judged", with the figures.  Beside it the bench
prints the engine's throughput as a share of the two plain processes' (what Dask costs on
top of what the machine gives two processes).

Usage::

    python scripts/bench_robustness.py [--cases 48] [--duration 5] [--batch-size 3] [--rounds 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

from piezodesign.study.robustness_engine import WORKER_ENVIRON  # noqa: E402

#: Judge the target only when every run's task threads waited for a CPU less than this share of their wall.
QUIET_WAIT_FRACTION = 0.05
TARGET_SPEEDUP = 1.7


@dataclasses.dataclass
class PlainRun:
    """Two plain processes' run, shaped like the parts of a ``StudyRun`` the figures read."""

    elapsed_s: float
    timings: tuple
    n_workers: int = 2
    client_cpu_s: float = 0.0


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


def _plain_half(plan, ctx_pickle, out_dir, batch_size, ready, go, results):
    """One of the two plain processes: load the kernels, wait for the start, run its half serially."""
    import pickle

    from piezodesign.study.robustness_engine import run_study
    ctx = pickle.loads(ctx_pickle)
    ctx.warm()
    # one case first, as the engine's workers run one before their batches (first-case costs)
    run_study(dataclasses.replace(plan, cases=plan.cases[:1]), ctx, out_dir.with_name(out_dir.name + "-warm"),
              serial=True, progress=lambda rows: None)
    ready.release()
    go.wait()
    t0 = time.perf_counter()      # CLOCK_MONOTONIC: one clock for both processes
    r = run_study(plan, ctx, out_dir, serial=True, batch_size=batch_size, progress=lambda rows: None)
    results.put((t0, time.perf_counter(), r.timings))


def _plain_pair(plan, ctx, tmp, batch_size):
    """The cases split in two (even and odd), run by two spawned processes at once, without Dask."""
    import cloudpickle   # as Dask ships the context to its workers (it holds closures)
    mp = multiprocessing.get_context("spawn")
    ctx_pickle = cloudpickle.dumps(ctx)
    ready, go, results = mp.Semaphore(0), mp.Event(), mp.Queue()
    t = time.perf_counter()
    procs = [mp.Process(target=_plain_half, args=(dataclasses.replace(plan, cases=plan.cases[i::2]), ctx_pickle,
                                                  tmp / f"half{i}", batch_size, ready, go, results))
             for i in range(2)]
    saved = {k: os.environ.get(k) for k in WORKER_ENVIRON}
    os.environ.update({k: str(v) for k, v in WORKER_ENVIRON.items()})   # the engine's workers' malloc settings
    try:
        for p in procs:
            p.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    for _ in procs:
        ready.acquire()
    start_s = time.perf_counter() - t
    go.set()
    halves = [results.get() for _ in procs]
    for p in procs:
        p.join()
    timings = tuple(x for h in halves for x in h[2])
    return PlainRun(max(h[1] for h in halves) - min(h[0] for h in halves), timings), start_s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=48)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per case")
    ap.add_argument("--batch-size", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3, help="serial / 2 workers / two plain processes rounds")
    ap.add_argument("--noop-tasks", type=int, default=200)
    args = ap.parse_args(argv)

    import pyarrow as pa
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

        def record(name, r, start_s, table):
            runs.append((name, r, start_s, os.getloadavg()[0]))
            tables.append(table)

        def study(name, **kw):
            t = time.perf_counter()
            r = run_study(plan, ctx, tmp / f"run{len(runs)}", batch_size=args.batch_size, progress=quiet, **kw)
            record(name, r, time.perf_counter() - t - r.elapsed_s, pq.read_table(r.table_path))

        def plain(name):
            folder = tmp / f"run{len(runs)}"
            r, start_s = _plain_pair(plan, ctx, folder, args.batch_size)
            halves = [pq.read_table(folder / f"half{i}" / "cases.parquet") for i in range(2)]
            record(name, r, start_s, pa.concat_tables(halves))

        for k in range(args.rounds):
            study(f"serial {k + 1}", serial=True)
            study(f"2 workers {k + 1}", workers=2)
            plain(f"2 plain {k + 1}")
        study(f"serial {args.rounds + 1}", serial=True)
        t = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.ERROR) as cluster:
            start_s = time.perf_counter() - t
            study("2 w, Dask defaults", scheduler=cluster.scheduler_address)
            runs[-1] = runs[-1][:2] + (runs[-1][2] + start_s,) + runs[-1][3:]
        study("1 worker", workers=1)
        tables = [tab.sort_by("case_id") for tab in tables]
        same = all(tab.equals(tables[0]) for tab in tables[1:])

        with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            client.submit(int, 0, pure=False).result()
            t = time.perf_counter()
            for k in range(args.noop_tasks):
                client.submit(int, k, pure=False).result()
            noop_ms = (time.perf_counter() - t) / args.noop_tasks * 1e3

    serial = {name: r.elapsed_s for name, r, _, _ in runs if name.startswith("serial")}
    serial_s = statistics.mean(serial.values())
    print(f"{args.cases} cases (SMC+RBF, circle, {args.duration:g} s each), batches of {args.batch_size}: "
          f"{serial_s / args.cases:.3f} s a case in process (serial runs "
          + ", ".join(f"{s:.2f}" for s in serial.values()) + f" s); tables equal: {same}")
    print(f"{'run':19s} {'run s':>6s} {'cases/s':>7s} {'speed-up':>8s} {'start s':>7s} | per case, ms: "
          f"{'wall':>6s} {'CPU':>6s} {'wait':>6s} {'other':>5s} {'faults':>6s} | {'busy':>5s} {'Dask CPU':>8s} {'load':>5s}")
    figures, speedups = {}, {}
    serial_list = list(serial.values())
    for name, r, start_s, load in runs:
        f = figures[name] = _figures(r, args.cases)
        k = int(name.rsplit(" ", 1)[1]) - 1 if name[-1].isdigit() and not name.startswith("serial") else None
        base = statistics.mean(serial_list[k:k + 2]) if k is not None else serial_s
        speedups[name] = base / r.elapsed_s
        wait = "   n/a" if f["wait_ms"] is None else f"{f['wait_ms']:6.1f}"
        other = f["wall_ms"] - f["cpu_ms"] - (f["wait_ms"] or 0.0)
        faults = "   n/a" if f["faults"] is None else f"{f['faults']:6.0f}"
        print(f"{name:19s} {r.elapsed_s:6.2f} {args.cases / r.elapsed_s:7.2f} {speedups[name]:7.2f}x "
              f"{start_s:7.1f} |               {f['wall_ms']:6.1f} {f['cpu_ms']:6.1f} {wait} {other:5.1f} {faults} | "
              f"{f['busy'] * 100:4.0f}% {f['dask_cpu_ms']:6.1f}ms {load:5.2f}")
    print("  speed-up: a round's runs against the mean of the serial runs before and after them, the others "
          "against the mean of all serial runs; wall = CPU of the task thread + wait (ready, but both cores held "
          "by other processes) + other (blocked); faults: fresh pages the kernel mapped and zeroed for the case; "
          "busy: the workers' share of the run spent in cases; Dask CPU: client, scheduler, nannies and the "
          "workers' other threads, a case; 2 plain: two processes without Dask, each half the cases")
    one = next(r for name, r, _, _ in runs if name == "1 worker")
    extra_ms = (one.elapsed_s - serial_s) / -(-args.cases // args.batch_size) * 1e3
    print(f"per-task overhead: {noop_ms:.2f} ms a no-op task (round trip, one at a time); "
          f"{extra_ms:.1f} ms a batch of {args.batch_size} cases on 1 worker beyond the serial loop")

    rounds = []
    for k in range(args.rounds):
        names = (f"serial {k + 1}", f"2 workers {k + 1}", f"serial {k + 2}")
        loud = [n for n in names if figures[n]["wait_frac"] is None
                or figures[n]["wait_frac"] >= QUIET_WAIT_FRACTION]
        rounds.append((speedups[f"2 workers {k + 1}"], speedups[f"2 plain {k + 1}"], loud))
        print(f"round {k + 1}: 2 workers {rounds[-1][0]:.2f}x, two plain processes {rounds[-1][1]:.2f}x, "
              f"the engine at {rounds[-1][0] / rounds[-1][1]:.0%} of the plain processes"
              + ("" if not loud else "; not quiet: " + ", ".join(
                  f"{n} waited {figures[n]['wait_frac'] * 100:.0f} %" if figures[n]["wait_frac"] is not None
                  else f"{n} wait n/a" for n in loud)))
    quiet_rounds = [r for r in rounds if not r[2]]
    if not quiet_rounds:
        verdict = (f"not judged (2 workers {statistics.median(r[0] for r in rounds):.2f}x, median of the rounds): "
                   f"no round was quiet (task threads waited for a CPU {QUIET_WAIT_FRACTION:.0%} or more)")
    else:
        med = statistics.median(r[0] for r in quiet_rounds)
        plain_med = statistics.median(r[1] for r in quiet_rounds)
        verdict = (f"{'met' if med >= TARGET_SPEEDUP else 'NOT met'}: 2 workers {med:.2f}x, the median of "
                   f"{len(quiet_rounds)} quiet round(s) of {len(rounds)} (two plain processes {plain_med:.2f}x)")
    print(f"target: 2 workers >= {TARGET_SPEEDUP}x serial: {verdict}; load average at end "
          + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()

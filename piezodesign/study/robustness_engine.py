"""Run a robustness study on Dask, streaming its rows to a parquet table; resume an interrupted one.

The cases of a :class:`~piezodesign.study.robustness.StudyPlan` run in batches (so the per-task
overhead of the scheduler stays small against a run's cost) on a ``dask.distributed`` cluster:
by default a :class:`~distributed.LocalCluster` of worker processes on the loopback interface,
started and stopped here; with ``scheduler`` an existing cluster (``dask scheduler`` and
``dask worker`` on any machines that have piezodesign installed).

The study's context (the nominal stage and its design) reaches each worker once, in a worker
plugin that also loads the compiled kernels from numba's disk cache on the worker, so no
batch compiles or ships the design again; each worker then runs the first case once, untimed,
in the thread its tasks run in (the first case a thread runs is slower).

The local cluster runs with :data:`LOCAL_CLUSTER_CONFIG`: Dask's defaults wake every worker,
nanny and the scheduler tens of times a second (event-loop ticks every 20 ms, the worker's
sampling profiler every 10 ms, the memory monitors every 100 ms), which cost 15 % of a core
on an idle 2-worker cluster here and 7-10 % of the cases' own compute during a study; with
these settings 2 % idle and 3-4 % in a study.  Its workers start with :data:`WORKER_ENVIRON`,
so that glibc's malloc reuses the memory of one case for the next, as the in-process loop
does, instead of Dask's setting that had the kernel fault in and zero 40 MB of fresh pages a
case in every worker.  Each worker takes one task at a time (so none
holds a queued batch while another idles), and the last batches are single cases, so the
workers finish together.  Every case's wall time, the CPU time of its thread and the time
that thread waited for a CPU are kept in :attr:`StudyRun.timings`.

Files in the output folder:

* ``study.json``: what identifies the study (seed, cases, controllers, tasks, uncertainty set);
  ``resume`` refuses a folder whose study differs;
* ``parts/part-NNNNNN.parquet``: the rows of one batch, written atomically as the batch ends,
  so an interrupted study keeps every finished batch;
* ``cases.parquet``: every row, sorted by ``case_id``, merged from the parts (and the
  previous table) at the end, on an interruption, and on resume; written atomically.

With ``resume``, only the cases without a row (or whose batch was lost with its worker) run.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import sys
import threading
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

from distributed import WorkerPlugin

from piezodesign.errors import ConfigError, DataError
from piezodesign.io import files as fileio
from piezodesign.study.robustness import METRIC_COLUMNS, PERTURBATION_COLUMNS, case_row, run_cases

__all__ = ["TABLE", "MANIFEST", "PARTS", "StudyRun", "StudyProgress", "connect", "run_study", "read_rows",
           "table_schema", "CONNECT_TIMEOUT_S", "LOCAL_CLUSTER_CONFIG", "WORKER_ENVIRON", "case_clock"]

TABLE = "cases.parquet"
MANIFEST = "study.json"
PARTS = "parts"
#: How long to wait for an existing scheduler to answer (s).
CONNECT_TIMEOUT_S = 5.0
_MANIFEST_SCHEMA = "piezodesign.robustness/1"
#: Environment of the local cluster's worker processes, set before they start: glibc's malloc
#: serves blocks up to 32 MiB from its heap and keeps up to 128 MiB of freed heap before giving it
#: back.  Dask starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which also freezes the mmap
#: threshold at 128 KiB: every array of a case above that (a 5 s case allocates about 40 MB of
#: them) was then a fresh mapping, its pages faulted in and zeroed by the kernel, 9872 page faults
#: and 13-18 ms of system time a case that the in-process loop does not pay (it faults none).
WORKER_ENVIRON = {"MALLOC_MMAP_THRESHOLD_": 32 * 2**20, "MALLOC_TRIM_THRESHOLD_": 128 * 2**20}
#: Dask settings of the local cluster :func:`connect` starts (an existing cluster keeps its own):
#: each worker runs one task at a time; the diagnostics that wake every process tens of times a
#: second (event-loop ticks, the sampling profiler, the memory and system monitors) run rarely or
#: not at all (the memory limit is still enforced, checked every second); the workers start with
#: :data:`WORKER_ENVIRON`.
LOCAL_CLUSTER_CONFIG = {
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.profile.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.deploy.cluster-repr-interval": "10s",
    **{f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in WORKER_ENVIRON.items()},
}


def table_schema(gain_names=()):
    """The parquet schema of a study's table.

    Parameters
    ----------
    gain_names : sequence of str
        The swept gains: one nullable ``gain_NAME`` column (the factor) each.

    Returns
    -------
    pyarrow.Schema
    """
    import pyarrow as pa
    f64, i64, s = pa.float64(), pa.int64(), pa.string()
    cols = [("case_id", i64), ("sample", i64), ("label", s), ("seed", i64), ("controller", s), ("task", s)]
    types = {"extra_delay_samples": i64, "hysteresis_shape": pa.list_(f64)}
    cols += [(k, types.get(k, f64)) for k in PERTURBATION_COLUMNS]
    cols += [(f"gain_{k}", f64) for k in gain_names]
    cols += [(k, f64) for k in METRIC_COLUMNS]
    cols += [("bound_holds", pa.bool_()), ("status", s), ("reason", s)]
    return pa.schema(cols)


def _write_table(path, rows, schema):
    import pyarrow as pa
    import pyarrow.parquet as pq
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        pq.write_table(pa.Table.from_pylist(list(rows), schema=schema), tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_rows(path):
    """The rows of a study table, as dicts sorted by ``case_id``.

    Parameters
    ----------
    path : path-like
        A ``cases.parquet`` (or part) file.

    Returns
    -------
    list of dict

    Raises
    ------
    DataError
        When the file cannot be read as a study table (naming the file, and the missing column).
    """
    import pyarrow.parquet as pq
    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable parquet table ({exc})") from None
    for col in ("case_id", "controller", "task", "status", "rms_um", "max_um", "bound_holds"):
        if col not in table.column_names:
            raise DataError(f"{path}: not a robustness study table: no column {col!r}")
    return sorted(table.to_pylist(), key=lambda r: r["case_id"])


@dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` did.

    Parameters
    ----------
    table_path : pathlib.Path
        The merged ``cases.parquet``.
    rows : list of dict
        Every row of the table, sorted by ``case_id``.
    n_run : int
        Cases run by this call (the remainder, on resume).
    elapsed_s : float
        Wall time of the runs (s): from the first submission (after the cluster started and
        its workers loaded the context and the kernels) to the last row written.
    n_workers : int
        Worker threads the cases ran on (0: in-process).
    timings : tuple of dict, optional
        One per case run (warm-up cases excluded; with ``redesign``, one per member's cases, which
        share its design), in the order they finished: ``case_ids`` (tuple),
        ``worker`` (its address; ``""`` in-process), ``wall_s``, ``cpu_s`` (CPU time of the thread
        that ran it), ``process_cpu_s`` (of its whole process meanwhile: the worker's other
        threads too), ``wait_s`` (time that thread was ready but waiting for a CPU) and
        ``minor_faults`` (fresh pages the kernel gave it); the last two None where the system
        does not tell (:func:`case_clock`).
    client_cpu_s : float, optional
        CPU time of this process over ``elapsed_s`` (s): the serial loop, or the client and,
        for a local cluster, its scheduler and nannies.
    """

    table_path: Path
    rows: list
    n_run: int
    elapsed_s: float
    n_workers: int
    timings: tuple = ()
    client_cpu_s: float = 0.0

    @property
    def n_failed(self):
        """Rows whose status is not ``"ok"`` (int)."""
        return sum(r["status"] != "ok" for r in self.rows)


class StudyProgress:
    """One line on a terminal, rewritten as batches finish: cases done, failed, rate, time left.

    Parameters
    ----------
    total : int
        Cases of the study.
    done : int
        Cases already in the table (resume).
    enabled : bool, optional
        Print (default: when ``stream`` is a terminal).
    stream : file, optional
        Default ``sys.stderr``.
    """

    def __init__(self, total, done=0, enabled=None, stream=None):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = bool(enabled)
        self.total, self.before, self.done, self.failed = int(total), int(done), int(done), 0
        self._t0 = time.perf_counter()

    def line(self):
        """The progress line (str)."""
        dt = time.perf_counter() - self._t0
        new = self.done - self.before
        rate = new / dt if dt > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.inf
        eta = "?" if not math.isfinite(left) else f"{int(left // 60)}m{int(left % 60):02d}s"
        return (f"robustness: {self.done}/{self.total} cases, {self.failed} failed, "
                f"{rate:.2f} cases/s, {eta} left")

    def update(self, rows):
        """Count a finished batch.

        Parameters
        ----------
        rows : sequence of dict
            Its rows.
        """
        self.done += len(rows)
        self.failed += sum(r["status"] != "ok" for r in rows)
        if self.enabled:
            print("\r" + self.line(), end="", file=self.stream, flush=True)

    def close(self):
        """End the line."""
        if self.enabled:
            print(file=self.stream, flush=True)


@contextlib.contextmanager
def connect(workers=None, scheduler=None, timeout_s=CONNECT_TIMEOUT_S):
    """A ``dask.distributed`` client: a new loopback :class:`~distributed.LocalCluster`, or an existing scheduler.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster (one thread each; default the CPU count), started
        with :data:`LOCAL_CLUSTER_CONFIG` and :data:`WORKER_ENVIRON` (over this process's values
        of those variables, which it keeps).
    scheduler : str, optional
        Address of an existing scheduler (``tcp://HOST:PORT``); ``workers`` must then be None.
    timeout_s : float
        How long to wait for that scheduler.

    Yields
    ------
    distributed.Client

    Raises
    ------
    ConfigError
        When both are given, ``workers`` is not a positive integer, or no scheduler answers
        at ``scheduler`` within ``timeout_s`` (the message names the address).
    """
    import dask
    from distributed import Client, LocalCluster
    if scheduler is not None and workers is not None:
        raise ConfigError("give either a number of workers (a local cluster) or a scheduler address, not both")
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"no Dask scheduler answered at {scheduler!r} within {timeout_s:g} s: {exc}") from None
        with client:
            yield client
        return
    n = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    # the nannies copy their workers' environment into this process's (Dask gives the variables
    # already there precedence, so a cluster started earlier here would pass its own on): set ours
    # for the start, and put this process's back afterwards
    saved = {k: os.environ.get(k) for k in WORKER_ENVIRON}
    try:
        os.environ.update({k: str(v) for k, v in WORKER_ENVIRON.items()})
        with warnings.catch_warnings():
            # the scheduler's HTTP routes (health, metrics) move to a free loopback port when 8787 is taken
            warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
            with dask.config.set(LOCAL_CLUSTER_CONFIG):   # read by the scheduler and the nannies as they start
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=logging.ERROR)
    finally:
        _restore_environ(saved)
    try:
        with cluster, Client(cluster) as client:
            yield client
    finally:
        _restore_environ(saved)     # a nanny that restarted its worker wrote them again


def _restore_environ(saved):
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def case_clock():
    """This thread's clocks: wall time, its CPU time, its process's, the time it waited for a CPU, its page faults.

    The wait is the run-queue delay Linux keeps per thread (``/proc/self/task/TID/schedstat``,
    second field): the time the thread was ready to run while other threads held the CPUs.
    A case's wall time is its CPU time plus that wait plus any time blocked (on the GIL, I/O).
    The page faults are the thread's minor faults (``getrusage(RUSAGE_THREAD)``): each is a
    fresh page of memory the kernel mapped and zeroed for it.

    Returns
    -------
    tuple
        ``(wall_s, cpu_s, process_cpu_s, wait_s, minor_faults)``; the last two are None where
        the system does not tell.
    """
    wall, cpu, pcpu = time.perf_counter(), time.thread_time(), time.process_time()
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as f:
            wait = int(f.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        wait = None
    try:
        import resource
        faults = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    except (ImportError, AttributeError, OSError):
        faults = None
    return wall, cpu, pcpu, wait, faults


def _units(cases, redesign):
    """The cases one at a time; with ``redesign``, the consecutive cases of one member together."""
    units = []
    for case in cases:
        if units and redesign and units[-1][-1].sample == case.sample:
            units[-1].append(case)
        else:
            units.append([case])
    return units


def _timed_cases(context, cases, gain_names, worker=""):
    """:func:`run_cases` case by case, with the clocks of each case.

    With ``redesign``, the cases of one member run together (as one timed unit): they share
    the member's design, made once.
    """
    rows, timings = [], []
    for unit in _units(cases, getattr(context, "redesign", False)):
        w0, c0, p0, q0, f0 = case_clock()
        rows += run_cases(context, unit, gain_names)
        w1, c1, p1, q1, f1 = case_clock()
        timings.append({"case_ids": tuple(c.case_id for c in unit), "worker": worker, "wall_s": w1 - w0,
                        "cpu_s": c1 - c0, "process_cpu_s": p1 - p0,
                        "wait_s": None if q0 is None or q1 is None else q1 - q0,
                        "minor_faults": None if f0 is None or f1 is None else f1 - f0})
    return rows, timings


class _ContextPlugin(WorkerPlugin):
    """Holds the study's context on a worker, and loads the kernels there once."""

    def __init__(self, name, context):
        self.name = name
        self.context = context

    def setup(self, worker):
        self.context.warm()


def _worker_batch(plugin_name, cases, gain_names):
    from distributed import get_worker
    worker = get_worker()
    return _timed_cases(worker.plugins[plugin_name].context, cases, gain_names, worker.address)


def _batches(cases, batch_size, n_threads):
    """Full batches of ``batch_size`` cases, then the last ``n_threads * batch_size`` or more one a batch.

    A fixed batch size leaves one worker idle for up to a batch at the end while another
    finishes its last; single cases at the end bound that to about one case, for fewer than
    ``(n_threads + 1) * batch_size`` more tasks.
    """
    if batch_size == 1 or n_threads == 1:
        return [cases[i:i + batch_size] for i in range(0, len(cases), batch_size)]
    n_head = max(len(cases) - n_threads * batch_size, 0) // batch_size * batch_size
    return [cases[i:i + batch_size] for i in range(0, n_head, batch_size)] + [[c] for c in cases[n_head:]]


def _check_folder(out_dir, manifest, resume):
    out_dir = Path(out_dir)
    mpath = out_dir / MANIFEST
    if resume:
        if not mpath.exists():
            raise ConfigError(f"--resume: {out_dir} holds no study ({MANIFEST} missing)")
        old = fileio.load_json(mpath)
        for k, v in manifest.items():
            if old.get(k) != v:
                raise ConfigError(f"--resume: {mpath}: {k} is {old.get(k)!r} there but {v!r} now; "
                                  "resume with the same options")
        return
    for name in (MANIFEST, TABLE, PARTS):
        if (out_dir / name).exists():
            raise ConfigError(f"{out_dir / name} exists: that folder holds a study already; "
                              "finish it with --resume or choose another folder")


def _merge(out_dir, schema):
    """Merge the parts into the table (parts win over older rows), remove them; return the rows."""
    out_dir = Path(out_dir)
    rows = {}
    table = out_dir / TABLE
    if table.exists():
        rows.update((r["case_id"], r) for r in read_rows(table))
    parts = sorted((out_dir / PARTS).glob("part-*.parquet")) if (out_dir / PARTS).is_dir() else []
    for p in parts:
        rows.update((r["case_id"], r) for r in read_rows(p))
    merged = [rows[k] for k in sorted(rows)]
    _write_table(table, merged, schema)
    for p in parts:
        p.unlink()
    return merged


def _default_batch(n_cases, n_workers):
    return max(1, min(25, math.ceil(n_cases / (8 * max(n_workers, 1)))))


def run_study(plan, context, out_dir, *, workers=None, scheduler=None, serial=False, batch_size=None,
              resume=False, progress=None, manifest_extra=None):
    """Run a study's cases (or the remainder, with ``resume``) and write ``out_dir/cases.parquet``.

    Parameters
    ----------
    plan : StudyPlan
        The cases (:func:`~piezodesign.study.robustness.plan_study`).
    context : StudyContext or callable
        The nominal stage and its design, or a function returning them, called only when
        cases remain to run (so a refused folder or a finished study designs nothing).
    out_dir : path-like
        The study folder (created).
    workers : int, optional
        Processes of the local cluster (default the CPU count).
    scheduler : str, optional
        Address of an existing Dask scheduler instead.
    serial : bool
        Run the batches one after the other in this process, without Dask (the reference
        the parallel runs are checked against).
    batch_size : int, optional
        Cases per task (default: about eight batches per worker, at most 25 cases); on Dask
        the last ``batch_size`` cases per worker thread run one a task, so the workers finish
        together.
    resume : bool
        Finish the study already in ``out_dir``.
    progress : StudyProgress or callable, optional
        Called with each finished batch's rows (default a :class:`StudyProgress` on stderr,
        shown on a terminal).  An exception it raises (as ``KeyboardInterrupt`` does) stops
        the study after its finished batches are merged into the table.
    manifest_extra : dict, optional
        More keys identifying the study (the stage's source), stored and compared on resume.

    Returns
    -------
    StudyRun

    Raises
    ------
    ConfigError
        For a folder that holds another study (or none, with ``resume``), a bad batch size,
        or a scheduler that does not answer.
    """
    out_dir = Path(out_dir)
    manifest = {"schema": _MANIFEST_SCHEMA, **plan.manifest(), **(manifest_extra or {})}
    manifest = fileio.loads_json(fileio.dumps_json(manifest))   # as it reads back
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int)
                                   or batch_size < 1):
        raise ConfigError(f"batch_size must be a positive integer, got {batch_size!r}")
    _check_folder(out_dir, manifest, resume)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / PARTS).mkdir(exist_ok=True)
    schema = table_schema(plan.gain_names)
    if resume:
        done = {r["case_id"] for r in _merge(out_dir, schema) if r["status"] != "lost"}
    else:
        fileio.write_atomic(out_dir / MANIFEST, fileio.dumps_json(manifest) + "\n")
        done = set()
    remaining = [c for c in plan.cases if c.case_id not in done]
    if remaining and callable(context):
        context = context()
    if progress is None:
        progress = StudyProgress(len(plan.cases), len(done))
    update = progress.update if isinstance(progress, StudyProgress) else progress

    def finish(batch, rows):
        _write_table(out_dir / PARTS / f"part-{batch[0].case_id:06d}.parquet", rows, schema)
        update(rows)

    n_workers, elapsed, timings, cpu = 0, 0.0, [], [0.0]
    try:
        if serial:
            t0, cpu[0] = time.perf_counter(), time.process_time()
            bs = batch_size or _default_batch(len(remaining), 1)
            for i in range(0, len(remaining), bs):
                batch = remaining[i:i + bs]
                rows, times = _timed_cases(context, batch, plan.gain_names)
                timings += times
                finish(batch, rows)
            elapsed, cpu[0] = time.perf_counter() - t0, time.process_time() - cpu[0]
        elif remaining:
            with connect(workers, scheduler) as client:
                n_workers = max(sum(client.nthreads().values()), 1)
                elapsed = _run_on(client, plan, context, remaining,
                                  batch_size or _default_batch(len(remaining), n_workers), finish, timings, cpu)
    finally:
        if isinstance(progress, StudyProgress):
            progress.close()
        rows = _merge(out_dir, schema)
    return StudyRun(out_dir / TABLE, rows, len(remaining), elapsed, n_workers, tuple(timings), cpu[0])


def _run_on(client, plan, context, remaining, batch_size, finish, timings, cpu):
    from distributed import as_completed
    name = f"piezodesign-robustness-{uuid.uuid4().hex[:12]}"
    client.register_plugin(_ContextPlugin(name, context), name=name)
    try:
        # one case on each worker first, in the thread its tasks run in: the first case a
        # thread runs costs a few tenths of a second more (kernel dispatch, buffers), once
        warm = [client.submit(_worker_batch, name, remaining[:1], plan.gain_names, pure=False, workers=[w],
                              allow_other_workers=False, key=f"{name}-warm-{i}")
                for i, w in enumerate(client.scheduler_info()["workers"])]
        for fut in warm:
            with contextlib.suppress(Exception):     # a worker that fails here fails its batches below
                fut.result()
        t0, cpu[0] = time.perf_counter(), time.process_time()
        batches = _batches(remaining, batch_size, max(sum(client.nthreads().values()), 1))
        futures = {client.submit(_worker_batch, name, b, plan.gain_names, pure=False,
                                 key=f"{name}-{b[0].case_id}"): b for b in batches}
        for fut in as_completed(futures):
            batch = futures[fut]
            try:
                rows, times = fut.result()
                timings += times
            except Exception as exc:   # the batch's worker died or the task failed: its cases are rows
                rows = [dict(case_row(c, plan.gain_names), status="lost",
                             reason=f"batch lost: {type(exc).__name__}: {exc}") for c in batch]
            finish(batch, rows)
        cpu[0] = time.process_time() - cpu[0]
        return time.perf_counter() - t0
    finally:
        with contextlib.suppress(Exception):
            client.unregister_worker_plugin(name)

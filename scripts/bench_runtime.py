"""Latency of the runtime controller's two-axis step: from Python, in plain Python/numpy, and in C.

    python scripts/bench_runtime.py [ARTEFACT.json] [--steps N] [--floor-seconds S]

Without an artefact, the default stage's SMC+RBF is designed first (``piezodesign design``,
about a minute).  Three timings of the same guarded step over a paper task (the circle, with
a measurement that follows it):

* ``runtime.step()`` called from Python, one call per sample (the compiled kernel behind the
  Python method; the rows of the record are float64 C arrays, which the step passes to the
  kernel as they are): median and 99.9th percentile of ``time.perf_counter_ns`` around each call
  (targets: median <= 10 us, stretch 3 us; p99.9 <= 50 us), once in a plain process and once
  inside ``runtime.realtime()`` (garbage collector off, pinned to the last CPU, ``SCHED_FIFO``
  where the OS allows it: what a real-time loop in Python runs under);
* the same step as plain Python on numpy arrays: the kernels' own source run with numba's
  compiler switched off (``NUMBA_DISABLE_JIT=1``, in a subprocess), checked to give the same
  voltages as the compiled step to 1e-12;
* the generated C (``piezodesign export --c``) compiled with the system C compiler at ``-O2``,
  stepped in a C loop by its ``pz_bench`` (target <= 2 us, stretch 0.5 us): the time per step of
  the whole loop, best of five rounds.

Beside them, the machine's floor in the same run: a busy loop of clock reads (the timed window
shrunk to one clock read) and the interrupts ``/proc/interrupts`` counts meanwhile on its CPU.
Every gap in that loop is time the CPU spent elsewhere (an interrupt, or another task); a
``step()`` sample gets one with probability about (rate of gaps) x (its own length), so the
step's 99.9th percentile lands on such samples once that product passes 0.1 %.  The script
prints the rate and sizes of the gaps, that prediction and the share of step samples actually
that slow.

The step's median is also printed for each tenth of the run: the work is the same in each, so a
spread between them is the machine changing speed during the run.  The machine's load shows in
the numbers: say so when you report them.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

import numpy as np

TARGETS = {"python median": (10.0, 3.0), "python p99.9": (50.0, None), "c": (2.0, 0.5)}
#: A gap in the busy loop, or a step sample, this much slower than usual counts as taken away (us).
SLOW_US = 20.0

_PLAIN = r"""
import json, sys, time
import numpy as np
from piezodesign import runtime
rt = runtime.load(sys.argv[1])
d = np.load(sys.argv[2])
y, ref, n = d["y"], d["ref"], int(sys.argv[3])
rt.start(y[0])
v = np.zeros((n, 2))
lat = np.zeros(n)
for k in range(n):
    t0 = time.perf_counter_ns()
    v[k] = rt.step(y[k], ref[k])
    lat[k] = time.perf_counter_ns() - t0
np.save(sys.argv[4], v)
print(json.dumps({"median_us": float(np.median(lat)) / 1e3, "p999_us": float(np.percentile(lat, 99.9)) / 1e3}))
"""


def circle_record(dt_s, n):
    """``n`` samples of the circle task at ``dt_s``: a measurement that follows it, and the reference rows."""
    from piezodesign.stage.simulate import circle
    t = np.arange(n) * dt_s
    ref, _ = circle().sample(t)
    rng = np.random.default_rng(0)
    y = ref[:, :, 0] + 0.05 * np.sin(40 * t)[:, None] + 0.002 * rng.standard_normal((n, 2))
    return np.ascontiguousarray(y), np.ascontiguousarray(ref)


def _interrupts(cpu):
    """Interrupt counts per source on CPU ``cpu`` from ``/proc/interrupts`` (empty where unreadable)."""
    try:
        lines = Path("/proc/interrupts").read_text().splitlines()
    except OSError:
        return {}
    ncpu = len(lines[0].split())
    out = {}
    for line in lines[1:]:
        parts = line.split()
        if len(parts) < 2 or not parts[0].endswith(":"):
            continue
        counts = parts[1:1 + ncpu]
        if cpu < len(counts) and counts[cpu].isdigit():
            name = parts[0][:-1]
            label = " ".join(parts[1 + ncpu:])[-24:] if len(parts) > 1 + ncpu else ""
            out[f"{name} {label}".strip()] = int(counts[cpu])
    return out


def _steal_ticks(cpu):
    """The host's steal time of CPU ``cpu`` from ``/proc/stat`` (clock ticks), None where unreadable."""
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            parts = line.split()
            if parts[0] == f"cpu{cpu}" and len(parts) > 8:
                return int(parts[8])
    except (OSError, ValueError, IndexError):
        pass
    return None


def machine_floor(seconds=2.0):
    """The gaps in a busy loop of clock reads, and the interrupts on this CPU meanwhile.

    Parameters
    ----------
    seconds : float
        How long the loop runs.

    Returns
    -------
    dict
        ``reads``, ``read_ns`` (mean time between two reads), ``gaps_us`` (every gap above
        5 us, sorted), ``seconds``, ``cpu`` (the one CPU the process is pinned to, else None)
        ``tick`` (the share of gaps above :data:`SLOW_US` that start in one 15 % window of the
        local timer's period, and that period; None when not counted),
        ``interrupts`` (per source, counted on that CPU over the loop, largest first;
        empty when not pinned) and ``steal_ms`` (time the host ran something else on that
        virtual CPU meanwhile, from ``/proc/stat``; None when not known).
    """
    aff = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    cpu = next(iter(aff)) if len(aff) == 1 else None
    before = _interrupts(cpu) if cpu is not None else {}
    steal0 = _steal_ticks(cpu) if cpu is not None else None
    clock = time.perf_counter_ns
    gaps = []
    starts = []
    n = 0
    t_start = prev = clock()
    t_end = t_start + int(seconds * 1e9)
    while prev < t_end:
        t = clock()
        if t - prev > 5000:
            gaps.append(t - prev)
            starts.append(prev)
        prev = t
        n += 1
    elapsed_s = (prev - t_start) / 1e9
    after = _interrupts(cpu) if cpu is not None else {}
    steal1 = _steal_ticks(cpu) if cpu is not None else None
    steal_ms = None if steal0 is None or steal1 is None else (steal1 - steal0) * 1e3 / os.sysconf("SC_CLK_TCK")
    irq = {k: after[k] - before.get(k, 0) for k in after}
    irq = dict(sorted(((k, v) for k, v in irq.items() if v > 0), key=lambda kv: -kv[1]))
    g_us = np.array(gaps, float) / 1e3
    g = np.sort(g_us)
    # the periodic part: the slow gaps' start times modulo the tick period the interrupt count gives
    tick = None
    loc = next((v for k, v in irq.items() if k.startswith("LOC")), 0)
    slow_t = np.array(starts, float)[g_us > SLOW_US]
    if loc > 10 and slow_t.size > 10:
        period_ns = 1e9 / round(loc / elapsed_s / 50.0) / 50.0      # 250/s -> 4 ms (rates rounded to 50/s)
        phase = np.mod(slow_t, period_ns) / period_ns
        hist = np.histogram(phase, bins=20, range=(0.0, 1.0))[0]
        top = int(np.argmax(hist))
        near = hist[top] + hist[(top - 1) % 20] + hist[(top + 1) % 20]
        tick = {"period_ms": period_ns / 1e6, "share": float(near) / slow_t.size}
    return {"reads": n, "read_ns": (prev - t_start) / n, "gaps_us": g, "seconds": elapsed_s, "cpu": cpu,
            "interrupts": irq, "steal_ms": steal_ms,
            "tick": tick}


def _print_floor(fl, median_step_us, share_step, label):
    g, sec = fl["gaps_us"], fl["seconds"]
    irq = ", ".join(f"{k} {v / sec:.0f}/s" for k, v in list(fl["interrupts"].items())[:4]) or "not counted"
    print(f"machine floor, {label}: a busy loop of clock reads, {sec:.1f} s on cpu {fl['cpu']}"
          f" ({fl['read_ns']:.0f} ns a read)")
    if g.size:
        q = np.percentile(g, [50, 90, 99])
        print(f"  gaps > 5 us: {g.size / sec:.0f}/s, > {SLOW_US:g} us: {np.sum(g > SLOW_US) / sec:.0f}/s;"
              f" sizes median {q[0]:.1f} us, p90 {q[1]:.1f} us, p99 {q[2]:.1f} us, max {g[-1]:.0f} us")
    else:
        print("  no gap > 5 us")
    print(f"  interrupts on that cpu meanwhile: {irq}"
          + ("" if fl["steal_ms"] is None else f"; host steal time {fl['steal_ms']:.0f} ms"))
    if fl["tick"] is not None:
        tk = fl["tick"]
        print(f"  of the gaps > {SLOW_US:g} us, {100 * tk['share']:.0f} % start in one 15 % window of the"
              f" {tk['period_ms']:.1f}-ms timer period (evenly spread would be 15 %): the timer tick")
    try:
        rt_us = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
        period_us = int(Path("/proc/sys/kernel/sched_rt_period_us").read_text())
        if 0 <= rt_us < period_us:
            print(f"  (RT throttling: a SCHED_FIFO task that never sleeps is stopped {(period_us - rt_us) / 1e3:.0f} ms"
                  f" every {period_us / 1e6:g} s: the largest gaps)")
    except (OSError, ValueError):
        pass
    # a step sample of length W is over SLOW_US when a gap above SLOW_US - W lands in it
    rate = np.sum(g > SLOW_US - median_step_us) / sec
    pred = rate * median_step_us * 1e-6 * 100
    print(f"  predicted share of {median_step_us:.2f}-us step samples over {SLOW_US:g} us: {pred:.3f} %"
          f" ({rate:.0f} gaps/s above {SLOW_US - median_step_us:.1f} us x {median_step_us:.2f} us);"
          f" measured: {share_step:.3f} % -> the p99.9 {'falls on' if share_step > 0.1 else 'stays below'}"
          f" the interrupted samples")


def bench_python(rt, y, ref):
    """Per-call latency of ``rt.step`` (us): median, p99.9, the share of samples slower than :data:`SLOW_US` (%), and the voltages."""
    rt.reset()
    rt.start(y[0])
    for k in range(min(2000, y.shape[0])):   # warm up (compilation, caches)
        rt.step(y[k], ref[k])
    rt.reset()
    rt.start(y[0])
    n = y.shape[0]
    lat = np.zeros(n)
    v = np.zeros((n, 2))
    clock = time.perf_counter_ns
    step = rt.step
    for k in range(n):
        t0 = clock()
        v[k] = step(y[k], ref[k])
        lat[k] = clock() - t0
    return (float(np.median(lat)) / 1e3, float(np.percentile(lat, 99.9)) / 1e3,
            float(np.mean(lat > SLOW_US * 1e3)) * 100, v, chunk_medians_us(lat))


def chunk_medians_us(lat_ns, n_chunks=10):
    """The median of each of ``n_chunks`` consecutive stretches of the timed samples (us).

    One step's work is the same in every stretch, so a spread between them is the machine
    changing speed under the run (on this virtual machine the host: a step of about 3.0 us
    in one stretch and about 4.5 us in the next, in one process with the same arrays).
    """
    return [float(np.median(c)) / 1e3 for c in np.array_split(np.asarray(lat_ns), n_chunks)]


def _print_chunks(chunks):
    print(f"{'':45s}median of each tenth of the run: {min(chunks):.2f}-{max(chunks):.2f} us "
          f"({', '.join(f'{c:.2f}' for c in chunks)})")


def bench_plain(art, y, ref, n, v_compiled, tmp):
    """The same step as plain Python/numpy (numba's JIT off, a subprocess); checked to 1e-12."""
    np.savez(tmp / "inputs.npz", y=y, ref=ref)
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", _PLAIN, str(art), str(tmp / "inputs.npz"), str(n),
                          str(tmp / "v_plain.npy")], env=env, check=True, capture_output=True, text=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    v = np.load(tmp / "v_plain.npy")
    res["max_diff_V"] = float(np.max(np.abs(v - v_compiled[:n])))
    return res


def bench_c(rt, art, y, ref, tmp, rounds=5):
    """Time per step of the generated C's own loop (``pz_bench``), best of ``rounds``, in us."""
    from piezodesign.cli import main
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    with contextlib.redirect_stdout(io.StringIO()):      # the files it writes: not the benchmark's
        assert main(["export", str(art), "--c", "-o", str(tmp / "c")]) == 0
    lib = tmp / "c" / "libpz.so"
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-shared", "-fPIC", "-o", str(lib),
                    str(tmp / "c" / "pz_step.c"), "-lm"], check=True)
    dll = ctypes.CDLL(str(lib))
    dp = ctypes.POINTER(ctypes.c_double)
    dll.pz_bench.argtypes = [dp, dp, ctypes.c_int, ctypes.c_int]
    dll.pz_bench.restype = ctypes.c_double
    dll.pz_state.restype = dp
    dll.pz_state_size.restype = ctypes.c_int
    rt.reset()
    rt.start(y[0])
    state = np.ctypeslib.as_array(dll.pz_state(), shape=(dll.pz_state_size(),))
    n = y.shape[0]
    best = np.inf
    for _ in range(rounds):
        state[:] = rt.state
        t0 = time.perf_counter_ns()
        dll.pz_bench(y.ctypes.data_as(dp), ref.ctypes.data_as(dp), n, 1)
        best = min(best, (time.perf_counter_ns() - t0) / n / 1e3)
    return best


def import_times_s(tmp, rounds=5):
    """Seconds ``import piezodesign.runtime`` takes in fresh interpreters with warm caches.

    numba's kernel cache and Python's bytecode (written under ``tmp``) are warmed by one
    import first, as in a lab; then ``rounds`` fresh interpreters each time the import.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    subprocess.run([sys.executable, "-c", "import piezodesign.runtime"], check=True, env=env)
    code = "import time; t = time.perf_counter(); import piezodesign.runtime; print(time.perf_counter() - t)"
    return sorted(float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                       env=env).stdout) for _ in range(rounds))


def _mark(value, key):
    target, stretch = TARGETS[key]
    if stretch is not None and value <= stretch:
        return f"(target {target:g} us: met; stretch {stretch:g} us: met)"
    ok = "met" if value <= target else "MISSED"
    return f"(target {target:g} us: {ok}" + (f"; stretch {stretch:g} us: missed)" if stretch else ")")


def main(argv=None):
    """Print the three timings.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0.
    """
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("artefact", nargs="?", help="a controller artefact (default: design the default stage's)")
    ap.add_argument("--steps", type=int, default=100_000, help="samples timed from Python and in C")
    ap.add_argument("--plain-steps", type=int, default=2_000, help="samples of the plain Python/numpy step")
    ap.add_argument("--floor-seconds", type=float, default=2.0,
                    help="length of the busy loop that measures the machine's floor (s)")
    ap.add_argument("--fifo-priority", type=int, default=50,
                    help="SCHED_FIFO priority of the runtime.realtime() run (default 50)")
    args = ap.parse_args(argv)
    from piezodesign import runtime
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        art = args.artefact
        if art is None:
            from piezodesign.cli import main as cli
            assert cli(["design", "-o", str(tmp / "design")]) == 0
            art = tmp / "design" / "smc_rbf.json"
        rt = runtime.load(art)
        y, ref = circle_record(rt.dt_s, args.steps)
        print(f"{Path(art).name}: {rt.controller.name}, guarded, two axes, {args.steps} samples of the circle"
              f" at {1 / rt.dt_s:g} Hz; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
        med, p999, slow, v, chunks = bench_python(rt, y, ref)
        print(f"runtime.step() from Python, a plain process: median {med:6.2f} us {_mark(med, 'python median')}")
        print(f"{'':45s}p99.9  {p999:6.2f} us {_mark(p999, 'python p99.9')}")
        print(f"{'':45s}samples > {SLOW_US:g} us: {slow:.3f} %")
        _print_chunks(chunks)
        cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        with runtime.realtime(cpu=cpu, fifo_priority=args.fifo_priority) as rts:
            med_rt, p999_rt, slow_rt, v_rt, chunks_rt = bench_python(rt, y, ref)
            floor = machine_floor(args.floor_seconds)
        print(f"runtime.step() in runtime.realtime():        median {med_rt:6.2f} us {_mark(med_rt, 'python median')}")
        print(f"{'':45s}p99.9  {p999_rt:6.2f} us {_mark(p999_rt, 'python p99.9')}")
        print(f"{'':45s}samples > {SLOW_US:g} us: {slow_rt:.3f} %")
        _print_chunks(chunks_rt)
        print(f"  (garbage collector off, cpu {rts.cpu}, SCHED_FIFO {rts.fifo_priority}"
              + (f"; {'; '.join(rts.notes)})" if rts.notes else ")"))
        _print_floor(floor, med_rt, slow_rt, "in runtime.realtime()")
        assert np.array_equal(v, v_rt)
        plain = bench_plain(art, y, ref, min(args.plain_steps, args.steps), v, tmp)
        print(f"plain Python/numpy step:    median {plain['median_us']:6.1f} us, p99.9 {plain['p999_us']:6.1f} us"
              f" ({min(args.plain_steps, args.steps)} samples; max |dv| vs compiled {plain['max_diff_V']:.1e} V)")
        if plain["max_diff_V"] > 1e-12:
            print("  the plain step does NOT match the compiled one")
            return 1
        c = bench_c(rt, art, y, ref, tmp)
        if c is None:
            print("C step: no C compiler (cc, gcc) found")
        else:
            with runtime.realtime(cpu=cpu, fifo_priority=args.fifo_priority):
                c_rt = bench_c(rt, art, y, ref, tmp)
            print(f"C step in a C loop (pz_bench, -O2), plain:   {c:6.3f} us per step {_mark(c, 'c')}")
            print(f"C step in a C loop, in runtime.realtime():   {c_rt:6.3f} us per step {_mark(c_rt, 'c')}")
        t_import = import_times_s(tmp)
        print(f"import piezodesign.runtime, fresh interpreter, warm caches: best {t_import[0]:.3f} s of "
              f"{len(t_import)} (all: {', '.join(f'{t:.3f}' for t in t_import)}; target 0.5 s: "
              f"{'met' if t_import[0] <= 0.5 else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Where the sliding-mode step's time goes: the kernels in a numba loop, a baseline and this tree interleaved.

    python scripts/profile_smc_step.py ARTEFACT.json [--baseline REV] [--steps N] [--rounds R]

The kernels of git revision ``REV`` (default ``main``: ``kernels/{rbf,smc,guard}.py`` and the
modules they take, copied under other names into a folder of ``/tmp``) and of this tree are
run on the same record (the circle of ``scripts/bench_runtime.py``, with a measurement that
follows it), round after round, the variants one after the other in each round, from the
same state.  Per variant the median over the rounds of the time per step of a whole numba
loop (``time.perf_counter_ns`` around it), in us:

* ``guarded``: the guarded step (:func:`~piezodesign.kernels.guard.runtime_step`), what the
  runtime calls;
* ``smc``: the sliding-mode step alone (:func:`~piezodesign.kernels.smc.smc_step`);
* ``smc, held``: the same with the weights held (no weight update: the RBF evaluation and
  the rest);
* ``smc, no RBF``: the networks off (velocity, filters, model terms, the inverse models);
* ``inverse models``: the two hysteresis inverse steps alone;
* ``runtime.step()``: the Python method, median per call (the baseline's method body on its
  kernels, this tree's on its own).

The voltages of the two trees are compared sample for sample (they must agree exactly or
to 1e-12).  The machine's load shows in the numbers: the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
import types
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from bench_runtime import circle_record  # noqa: E402  (the same record as the benchmark; scripts/ is on the path)
from piezodesign import runtime as R  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: The kernel modules copied from the baseline revision (the others are shared with this tree).
_COPIED = ("hysteresis", "filters", "controller", "rbf", "smc", "pid", "guard")


def _baseline_modules(rev):
    """Import the baseline's kernel modules, renamed ``pzbase_<name>``; returns them by name."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], check=True, capture_output=True,
                         text=True).stdout.strip()
    folder = Path("/tmp") / "pz_profile_baseline" / sha[:12]
    folder.mkdir(parents=True, exist_ok=True)
    for name in _COPIED:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{sha}:piezodesign/kernels/{name}.py"],
                             check=True, capture_output=True, text=True).stdout
        for other in _COPIED:
            src = re.sub(rf"\bpiezodesign\.kernels\.{other}\b", f"pzbase_{other}", src)
        target = folder / f"pzbase_{name}.py"
        if not target.exists() or target.read_text() != src:
            target.write_text(src)
    sys.path.insert(0, str(folder))
    import importlib
    return sha, {name: importlib.import_module(f"pzbase_{name}") for name in _COPIED}


def _step_loop(kernel):
    """A numba loop of step kernel ``kernel`` (the seven-argument convention) over a record."""
    @njit
    def loop(p, s, dt, y, ref, v, log):
        for k in range(y.shape[0]):
            kernel(p, s, k * dt, y[k], ref[k], v[k], log)
    return loop


def _runtime_loop(kernel):
    """A numba loop of :func:`runtime_step`-like ``kernel`` (five arguments) over a record."""
    @njit
    def loop(p, s, y, ref, out, v):
        for k in range(y.shape[0]):
            kernel(p, s, y[k], ref[k], out)
            v[k, 0] = out[0]
            v[k, 1] = out[1]
    return loop


def _inverse_loop(hysteresis, controller):
    @njit
    def loop(p, s, dt, y, ref, v, log):
        hp0, hp1, hs0, hs1, _, _ = controller.hysteresis_views(p, s)
        for k in range(y.shape[0]):
            v[k, 0] = hysteresis.hyst_inverse_step(hp0, hs0, ref[k, 0, 0], dt)
            v[k, 1] = hysteresis.hyst_inverse_step(hp1, hs1, ref[k, 1, 0], dt)
    return loop


def _old_step(self, measured_um, reference):
    """The baseline's ``RuntimeController.step`` body (main at 2561db7), bound to a controller."""
    t0 = R._clock_ns()
    y = measured_um
    if not (y.__class__ is R._NDARRAY and y.dtype is R._FLOAT64 and y.ndim == 1 and y.flags.carray):
        y = self._y
        y[:] = measured_um
    r = reference
    if not (r.__class__ is R._NDARRAY and r.dtype is R._FLOAT64 and r.ndim == 2 and r.flags.carray):
        r = self._ref
        r[:] = reference
    if not self._entry(self._p, self._s, y, r, self._out):
        y = self._y
        y[:] = measured_um
        r = self._ref
        r[:] = reference
        self._entry(self._p, self._s, y, r, self._out)
    if R._clock_ns() - t0 > self._dt_ns:
        self._overruns += 1
    return self._v.copy()


def main(argv=None):
    """Print the variants' times, baseline beside this tree.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0, or 1 when the two trees' voltages differ by more than 1e-12 V.
    """
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("artefact", help="an SMC+RBF controller artefact (piezodesign design -o DIR)")
    ap.add_argument("--baseline", default="main", help="git revision of the baseline kernels (default main)")
    ap.add_argument("--steps", type=int, default=20_000, help="samples per loop")
    ap.add_argument("--rounds", type=int, default=15, help="rounds (each runs every variant once)")
    ap.add_argument("--python-steps", type=int, default=20_000, help="runtime.step() calls per round and tree")
    args = ap.parse_args(argv)

    from piezodesign import runtime
    from piezodesign.kernels import controller as k_ctrl, guard as k_guard, hysteresis as k_hyst, smc as k_smc
    from piezodesign.kernels.layout import (
        CTRL_OWN, GUARD_SIZE, GUARD_STATE_OFFSET, SMC_AXES, SMC_N_CENTRES, SMC_S_AXES, SMC_S_HOLD,
        SMC_USE_RBF, smc_axis_blocks, smc_read_counts,
    )
    sha, base = _baseline_modules(args.baseline)
    trees = {"base": {"guard": base["guard"], "smc": base["smc"], "hyst": base["hysteresis"],
                      "ctrl": base["controller"]},
             "new": {"guard": k_guard, "smc": k_smc, "hyst": k_hyst, "ctrl": k_ctrl}}

    rt = runtime.load(args.artefact)
    y, ref = circle_record(rt.dt_s, args.steps)
    rt.start(y[0])
    P, S0 = rt.params, rt.state
    off = int(P[GUARD_STATE_OFFSET])
    cp, cs0 = P[GUARD_SIZE:].copy(), S0[off:].copy()
    _, _, _, _, po, so = k_ctrl.hysteresis_views(cp, cs0)
    L = smc_read_counts(cp, po + CTRL_OWN + SMC_N_CENTRES)
    _, _, pb, sb = smc_axis_blocks(L)
    cp_norbf = cp.copy()
    cs0_held = cs0.copy()
    for i in range(2):
        cp_norbf[po + CTRL_OWN + SMC_AXES + i * pb + SMC_USE_RBF] = 0.0
        cs0_held[so + SMC_S_AXES + i * sb + SMC_S_HOLD] = 1.0
    dt = rt.dt_s
    n = y.shape[0]
    out_size = rt._out.size
    log_size = 16

    variants = []          # (label, tree, callable(state) -> voltages)
    for tree, k in trees.items():
        g_loop = _runtime_loop(k["guard"].runtime_step)
        s_loop = _step_loop(k["smc"].smc_step)
        h_loop = _inverse_loop(k["hyst"], k["ctrl"])

        def guarded(g_loop=g_loop):
            s, v, out = S0.copy(), np.zeros((n, 2)), np.zeros(out_size)
            t0 = time.perf_counter_ns()
            g_loop(P, s, y, ref, out, v)
            return time.perf_counter_ns() - t0, v

        def smc(s_loop=s_loop, p=cp, s_init=cs0):
            s, v, log = s_init.copy(), np.zeros((n, 2)), np.zeros(log_size)
            t0 = time.perf_counter_ns()
            s_loop(p, s, dt, y, ref, v, log)
            return time.perf_counter_ns() - t0, v

        def inverse(h_loop=h_loop):
            s, v, log = cs0.copy(), np.zeros((n, 2)), np.zeros(log_size)
            t0 = time.perf_counter_ns()
            h_loop(cp, s, dt, y, ref, v, log)
            return time.perf_counter_ns() - t0, v

        variants += [("guarded", tree, guarded), ("smc", tree, smc),
                     ("smc, held", tree, lambda f=smc: f(s_init=cs0_held)),
                     ("smc, no RBF", tree, lambda f=smc: f(p=cp_norbf)),
                     ("inverse models", tree, inverse)]
    # runtime.step() from Python: the baseline's method body on its kernels, this tree's method
    rt_base = runtime.load(args.artefact)
    rt_base._entry = runtime._compiled_entry(base["guard"].runtime_step,
                                             (rt_base._p, rt_base._s, rt_base._y, rt_base._ref, rt_base._out))
    rt_base.step = types.MethodType(_old_step, rt_base)
    n_py = min(args.python_steps, n)

    def python_step(r):
        r.reset()
        r.start(y[0])
        step = r.step
        clock = time.perf_counter_ns
        lat = np.zeros(n_py)
        v = np.zeros((n_py, 2))
        for k in range(n_py):
            t0 = clock()
            v[k] = step(y[k], ref[k])
            lat[k] = clock() - t0
        return float(np.median(lat)) * n_py, v

    variants += [("runtime.step()", "base", lambda: python_step(rt_base)),
                 ("runtime.step()", "new", lambda: python_step(rt))]

    for _, _, f in variants:        # compile, warm up
        f()
    times = {(label, tree): [] for label, tree, _ in variants}
    volts = {}
    load0 = os.getloadavg()
    for _ in range(args.rounds):
        for label, tree, f in variants:
            ns, v = f()
            times[(label, tree)].append(ns / (n_py if label == "runtime.step()" else n) / 1e3)
            volts[(label, tree)] = v
    load1 = os.getloadavg()
    print(f"{Path(args.artefact).name}: L = {L}, {n} samples of the circle, {args.rounds} rounds interleaved;"
          f" baseline {args.baseline} ({sha[:10]}) vs this tree; load average {load0[0]:.2f} -> {load1[0]:.2f}")
    print(f"{'':24s}{'baseline':>20s}{'this tree':>20s}   (median [min-max] us per step)")
    worst = 0.0
    for label in dict.fromkeys(lab for lab, _, _ in variants):
        row = []
        for tree in ("base", "new"):
            t = np.array(times[(label, tree)])
            row.append(f"{np.median(t):6.3f} [{t.min():.2f}-{t.max():.2f}]")
        d = float(np.max(np.abs(volts[(label, "base")] - volts[(label, "new")])))
        worst = max(worst, d)
        print(f"  {label:22s}{row[0]:>20s}{row[1]:>20s}   max |dv| {d:.1e} V")
    return 0 if worst <= 1e-12 else 1


if __name__ == "__main__":
    sys.exit(main())

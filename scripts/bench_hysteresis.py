"""Benchmark: the compiled play-operator bank and the weight QP, each beside a reference.

Run:  python scripts/bench_hysteresis.py

Everything printed is measured in this run: best of several repeats after a warm-up.
"""

import contextlib
import os
import sys
import time

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

import numpy as np
from scipy.optimize import lsq_linear

from piezodesign.kernels.hysteresis import play_bank
from piezodesign.hysteresis.identification import QP_SOLVERS, default_thresholds, fit_weights_qp


def best_time(fn, repeats):
    fn()  # warm-up (compilation, caches)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


@contextlib.contextmanager
def c_stdout_silenced():
    """Silence C-level stdout (qpOASES prints a banner at every solve, osqp a polish note)."""
    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def play_bank_numpy(v, r, p0):
    """Reference: vectorised over operators, Python loop over time."""
    out = np.empty((v.size, r.size))
    p = p0.copy()
    for k, vk in enumerate(v):
        p = np.maximum(vk - r, np.minimum(vk + r, p))
        out[k] = p
    return out


def signal(n_samples, rate_Hz=10_000.0):
    t = np.arange(n_samples) / rate_Hz
    return 50 + 40 * (0.7 + 0.3 * np.cos(2 * np.pi * 0.3 * t)) * np.sin(2 * np.pi * 5 * t)


def bench_play_bank(n_ops=20):
    print(f"play_bank, {n_ops} operators (time outer, operators inner)")
    print(f"  {'samples':>8} {'numba ns/sample/op':>20} {'numpy ns/sample/op':>20} {'speed-up':>9}")
    for n in (16_000, 200_000):
        v = signal(n)
        r = default_thresholds(v, n_ops)
        p0 = np.full(n_ops, v[0])
        assert np.array_equal(play_bank(v, r, p0), play_bank_numpy(v, r, p0))
        t_numba = best_time(lambda: play_bank(v, r, p0), 20)
        t_numpy = best_time(lambda: play_bank_numpy(v, r, p0), 3 if n > 50_000 else 5)
        scale = 1e9 / (n * n_ops)
        print(f"  {n:>8} {t_numba * scale:>20.2f} {t_numpy * scale:>20.1f} "
              f"{t_numpy / t_numba:>8.0f}x")


def bench_weight_qp(n_ops=15, n=16_000, min_slope=0.05):
    print(f"\nweight QP, {n_ops} operators, {n} samples, loading slopes >= {min_slope}")
    v = signal(n)
    r = default_thresholds(v, n_ops)
    Phi = play_bank(v, r, np.full(n_ops, v[0]))
    rng = np.random.default_rng(0)
    w_true = np.r_[1.0, -0.8, -0.4, rng.normal(0.1, 0.05, n_ops - 3)]  # slopes dip below 0
    y = Phi @ w_true + 3.0 + 0.05 * rng.standard_normal(n)

    # the same problem for lsq_linear: slopes s = cumsum(w) >= min_slope, w = D s
    D = np.eye(n_ops) - np.eye(n_ops, k=-1)
    A = np.column_stack([Phi @ D, np.ones(n)])
    lb = np.r_[np.full(n_ops, min_slope), -np.inf]

    def reference():
        return lsq_linear(A, y, bounds=(lb, np.inf), method="bvls", tol=1e-12).x

    x_ref = reference()
    w_ref, c_ref = D @ x_ref[:n_ops], x_ref[n_ops]
    t_ref = best_time(reference, 10)
    active = int(np.sum(x_ref[:n_ops] <= min_slope * (1 + 1e-9)))
    print(f"  {active} of {n_ops} slope constraints active")
    print(f"  {'solver':<28} {'time ms':>8} {'max |w - w_lsq|':>16} {'|c - c_lsq|':>12}")
    print(f"  {'scipy lsq_linear (bvls)':<28} {t_ref * 1e3:>8.2f} {'-':>16} {'-':>12}")
    for solver in QP_SOLVERS:
        with c_stdout_silenced():
            fit = fit_weights_qp(Phi, y, min_slope=min_slope, solver=solver)
            t = best_time(lambda: fit_weights_qp(Phi, y, min_slope=min_slope, solver=solver), 20)
        print(f"  {'casadi ' + solver + ' (Gram form)':<28} {t * 1e3:>8.2f} "
              f"{np.max(np.abs(fit.coefficients - w_ref)):>16.2e} "
              f"{abs(fit.offset - c_ref):>12.2e}")
    print("  (QP times include the Gram products, building the casadi Opti problem and solving)")


if __name__ == "__main__":
    bench_play_bank()
    bench_weight_qp()

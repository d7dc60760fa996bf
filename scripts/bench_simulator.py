"""Benchmark the compiled closed-loop simulator against plain Python and python-control.

Runs the default 2-axis stage (``p615_like()``, every effect on) closed loop with the PI
comparator and inverse hysteresis feedforward on the true models (``--controller
feedforward``: the feedforward alone), following the paper's circle (Section 4.3),
for 10 s at 10 kHz (100k periods), and measures in the same run:

1. ``simulate`` with its compiled (numba) loop, after compilation; target <= 0.3 s;
2. the *same* loop as plain Python: the simulator's ``simulation_loop`` and every compiled function
   it calls (controller step, ``hyst_step``, ``hyst_inverse_step``, ...) re-bound to their
   ``py_func`` sources, so the per-step maths is identical; run on a shorter horizon and
   extrapolated; target speed-up >= 25x;
3. python-control: the same period written as the update function of a discrete-time
   ``control.nlsys`` and run by ``control.input_output_response`` on a shorter horizon,
   extrapolated; once with plain-Python kernels in the update, once with the compiled
   controller step and ``hyst_step`` called from it (python-control's own per-step cost).

Both references are checked against the compiled run on their horizon (maximum position
difference), so the table compares the same computation.

Usage::

    python scripts/bench_simulator.py [--duration 10] [--python-horizon 0.5] [--control-horizon 0.5]
"""

from __future__ import annotations

import argparse
import inspect
import time
import types

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

import numpy as np


def _is_jit(obj):
    """A numba dispatcher (it keeps its Python source function as ``py_func``)."""
    return callable(obj) and isinstance(getattr(obj, "py_func", None), types.FunctionType)


def pure_python(func, memo=None):
    """A plain-Python copy of a numba ``njit`` function (or of a Python function calling them).

    Globals that name other compiled functions are re-bound, recursively, to their own
    plain-Python copies; everything else (numpy, constants) is shared.
    """
    memo = {} if memo is None else memo
    py = func.py_func if _is_jit(func) else func
    if py in memo:
        return memo[py]
    g = dict(py.__globals__)
    new = types.FunctionType(py.__code__, g, py.__name__, py.__defaults__, py.__closure__)
    memo[py] = new
    for name in py.__code__.co_names:
        if _is_jit(g.get(name)):
            g[name] = pure_python(g[name], memo)
    return new


def setup(controller="pi"):
    """The default stage, the controller, the circle reference.

    ``"pi"``: the PI comparator with inverse feedforward (``piezodesign.controllers.pid``; kp = 0.05,
    ki = 100 /s, clipped to the amplifier), a closed loop on both axes;
    ``"feedforward"``: the inverse feedforward alone.
    """
    from piezodesign.controllers.base import InverseFeedforward
    from piezodesign.stage.plant import p615_like
    from piezodesign.stage.simulate import circle
    stage = p615_like()
    models = [a.hysteresis for a in stage.axes]
    if controller == "pi":
        from piezodesign.controllers.pid import PID, PIDGains
        ctrl = PID.for_stage(stage, models, PIDGains(kp=0.05, ki=100.0, name="PI"))
    else:
        ctrl = InverseFeedforward(models, stage.control_period_s)
    return stage, ctrl, circle()


def run_with_loop(loop, stage, ctrl, ref, duration_s):
    """``simulate`` with its loop function replaced by ``loop`` (same setup, same arguments)."""
    from piezodesign.stage import simulate as sim
    real = sim.simulation_loop
    sim.simulation_loop = loop
    try:
        return sim.simulate(stage, ctrl, ref, duration_s)
    finally:
        sim.simulation_loop = real


def capture_loop_arguments(stage, ctrl, ref, duration_s):
    """The arguments ``simulate`` hands its loop, by name (copied before the loop runs)."""
    from piezodesign.stage import simulate as sim
    real = sim.simulation_loop
    names = list(inspect.signature(real.py_func).parameters)
    captured = {}

    def spy(*args):
        captured.update({n: (a.copy() if isinstance(a, np.ndarray) else a) for n, a in zip(names, args)})
        return real(*args)

    res = run_with_loop(spy, stage, ctrl, ref, duration_s)
    return captured, res


def python_control_run(a, duration_s, pure=False):
    """One loop period as a discrete ``nlsys`` update; run by ``input_output_response``.

    The update calls the compiled controller step and ``hyst_step`` (``pure=False``) or
    their plain-Python copies (``pure=True``).
    """
    import control

    from piezodesign.kernels.hysteresis import hyst_step

    step = a["step"]
    a_hyst_step = hyst_step
    if pure:
        memo = {}
        step, a_hyst_step = pure_python(step, memo), pure_python(hyst_step, memo)
    cp, hp0, hp1 = a["cp"], a["hp0"], a["hp1"]
    Ad, Bd, dt, d = a["Ad"], a["Bd"], a["dt"], int(a["delay"])
    creep_w, creep_a, coup_nl = a["creep_w"], a["creep_a"], a["coup_nl"]
    v_lo, v_hi, dv_max, travel = a["v_lo"], a["v_hi"], a["dv_max"], a["travel"]
    nc = creep_w.size
    n0, n1, ncs = a["hs0"].size, a["hs1"].size, a["cs"].size
    nlog = a["out_log"].shape[1]
    # state layout: X (4) | creep (2 nc) | v_amp (2) | queue (2 (d+1)) | hs0 | hs1 | cs
    i_cr = 4
    i_va = i_cr + 2 * nc
    i_q = i_va + 2
    i_h0 = i_q + 2 * (d + 1)
    i_h1 = i_h0 + n0
    i_cs = i_h1 + n1
    n_state = i_cs + ncs

    def update(t, x, u, params):
        x = np.array(x, dtype=float)
        X = x[:4]
        creep = x[i_cr:i_va].reshape(2, nc)
        v_amp = x[i_va:i_q]
        queue = x[i_q:i_h0].reshape(d + 1, 2)
        hs0, hs1, cs = x[i_h0:i_h1], x[i_h1:i_cs], x[i_cs:]
        u = np.asarray(u, dtype=float)
        ref = np.ascontiguousarray(u[:6].reshape(2, 3))
        vo, noise, pert = u[6:8], u[8:10], u[10:12]
        y_meas = np.array([X[0] + noise[0], X[2] + noise[1]])
        v_cmd = np.empty(2)
        log = np.zeros(nlog)
        step(cp, cs, t, y_meas, ref, v_cmd, log)
        for i in range(2):
            if not np.isnan(vo[i]):
                v_cmd[i] = vo[i]
        queue[:d] = queue[1:].copy()
        queue[d] = v_cmd
        for i in range(2):
            dv = min(dv_max, max(-dv_max, queue[0, i] - v_amp[i]))
            v_amp[i] = min(v_hi, max(v_lo, v_amp[i] + dv))
        uh = (a_hyst_step(hp0, hs0, v_amp[0], dt), a_hyst_step(hp1, hs1, v_amp[1], dt))
        uin = np.empty(2)
        for i in range(2):
            acc = (1.0 - nc * creep_w[0]) * uh[i] if nc else uh[i]
            for c in range(nc):
                creep[i, c] += creep_a[c] * (uh[i] - creep[i, c])
                acc += creep_w[c] * creep[i, c]
            xo = X[2 * (1 - i)] / travel
            cnl = sum(coup_nl[i, p] * xo ** (p + 2) for p in range(coup_nl.shape[1]))
            uin[i] = acc + pert[i] + travel * cnl
        x[:4] = Ad @ X + Bd @ uin
        return x

    def output(t, x, u, params):
        return np.array([x[0], x[2]])

    # the initial state: as the loop's first period (queue and amplifier at the first command)
    x0 = np.zeros(n_state)
    x0[:4] = a["X0"]
    x0[i_cr:i_va] = np.repeat(a["u0"], nc)
    x0[i_h0:i_h1], x0[i_h1:i_cs], x0[i_cs:] = a["hs0"], a["hs1"], a["cs"]
    # first command: the controller on copies of the initial state
    v0 = np.empty(2)
    y0 = a["X0"][[0, 2]] + a["noise"][0]
    step(cp, a["cs"].copy(), 0.0, y0, np.ascontiguousarray(a["ref"][0]), v0, np.zeros(nlog))
    for i in range(2):
        if not np.isnan(a["v_override"][0, i]):
            v0[i] = a["v_override"][0, i]
    v0 = np.clip(v0, v_lo, v_hi)
    x0[i_va:i_q] = v0
    x0[i_q:i_h0] = np.tile(v0, d + 1)

    n = int(round(duration_s / dt))
    T = np.arange(n) * dt
    U = np.concatenate([a["ref"][:n].reshape(n, 6), a["v_override"][:n], a["noise"][:n], a["pert"][:n]],
                       axis=1).T
    sys = control.nlsys(update, output, inputs=12, outputs=2, states=n_state, dt=dt, name="closed_loop")
    t0 = time.perf_counter()
    resp = control.input_output_response(sys, T, U, x0)
    wall = time.perf_counter() - t0
    return wall, resp.outputs.T


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated time (s), default 10")
    ap.add_argument("--python-horizon", type=float, default=0.5, help="plain-Python horizon (s)")
    ap.add_argument("--control-horizon", type=float, default=0.5, help="python-control horizon (s)")
    ap.add_argument("--repeat", type=int, default=3, help="compiled runs, best is kept")
    ap.add_argument("--controller", choices=("pi", "feedforward"), default="pi",
                    help="PI + inverse feedforward (default) or the feedforward alone")
    args = ap.parse_args(argv)

    from piezodesign.stage import simulate as sim
    stage, ctrl, ref = setup(args.controller)
    dt = stage.control_period_s
    n = int(round(args.duration / dt))

    t0 = time.perf_counter()
    sim.simulate(stage, ctrl, ref, 0.01)
    first = time.perf_counter() - t0                       # compilation or cache load
    walls = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = sim.simulate(stage, ctrl, ref, args.duration)
        walls.append(time.perf_counter() - t0)
    compiled = min(walls)

    # plain Python: the same loop and kernels, interpreted
    pure_loop = pure_python(sim.simulation_loop)
    memo = {}

    def loop_py(step, *rest):
        return pure_loop(pure_python(step, memo), *rest)

    n_py = int(round(args.python_horizon / dt))
    t0 = time.perf_counter()
    res_py = run_with_loop(loop_py, stage, ctrl, ref, args.python_horizon)
    wall_py = time.perf_counter() - t0
    err_py = float(np.max(np.abs(res_py.x_um - res.x_um[:n_py])))

    # python-control
    captured, res_c = capture_loop_arguments(stage, ctrl, ref, args.control_horizon)
    wall_c, x_c = python_control_run(captured, args.control_horizon)
    n_c = x_c.shape[0]
    err_c = float(np.max(np.abs(x_c - res_c.x_um[:n_c])))
    wall_cp, x_cp = python_control_run(captured, args.control_horizon, pure=True)
    err_cp = float(np.max(np.abs(x_cp - res_c.x_um[:n_c])))

    scale = n / 1.0
    rows = [
        ("compiled simulate (numba)", args.duration, compiled, compiled / n * 1e6, compiled, 1.0, "-"),
        ("plain Python (same code)", args.python_horizon, wall_py, wall_py / n_py * 1e6,
         wall_py / n_py * scale, wall_py / n_py * n / compiled, f"{err_py:.1e}"),
        ("python-control nlsys", args.control_horizon, wall_cp, wall_cp / n_c * 1e6,
         wall_cp / n_c * scale, wall_cp / n_c * n / compiled, f"{err_cp:.1e}"),
        ("  same, compiled kernels", args.control_horizon, wall_c, wall_c / n_c * 1e6,
         wall_c / n_c * scale, wall_c / n_c * n / compiled, f"{err_c:.1e}"),
    ]
    rms = res.metrics(settle_s=1.0)
    print(f"2-axis loop: {ctrl.name} on p615_like() (all effects), {ref.name} reference, "
          f"{args.duration:g} s at {1 / dt:g} Hz = {n} periods; tracking RMS x {rms['x']['rms_um']:.3g} um, "
          f"y {rms['y']['rms_um']:.3g} um")
    print(f"first call (compilation or cache load): {first:.2f} s; compiled runs: "
          + ", ".join(f"{w:.3f}" for w in walls) + " s")
    head = (f"{'method':28s} {'horizon s':>9s} {'wall s':>8s} {'us/step':>8s} "
            f"{f'{args.duration:g} s run, s':>13s} {'vs compiled':>11s} {'max |dx| um':>11s}")
    print(head)
    print("-" * len(head))
    for name, hor, wall, us, full, ratio, err in rows:
        print(f"{name:28s} {hor:9.3g} {wall:8.3f} {us:8.2f} {full:13.2f} {ratio:10.0f}x {err:>11s}")
    if max(err_py, err_cp) > 1e-9 * max(1.0, float(np.max(np.abs(res.x_um)))):
        print("WARNING: the compiled code and its Python source disagree; a stale numba cache "
              "(a kernel cached before a module it calls changed) is the usual cause: delete "
              "piezodesign/__pycache__/*.nbi and *.nbc, or set NUMBA_CACHE_DIR to a fresh folder")
    ok_time = compiled <= 0.3 * args.duration / 10.0
    ok_speed = rows[1][5] >= 25
    print(f"target compiled <= 0.3 s per 10 s: {'met' if ok_time else 'MISSED'} ({compiled:.3f} s); "
          f"target speed-up >= 25x over plain Python: {'met' if ok_speed else 'MISSED'} ({rows[1][5]:.0f}x)")
    return 0 if (ok_time and ok_speed) else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""The SMC step's weight law, O(active Gaussians) on a scaled form (kernels/smc.py), is the dense law.

The compiled step holds the Gaussians' weights as ``W_j = a_k V_j + (1 - a_k) W*_j`` with
running sums, and touches only the Gaussians its activations reach.  Here it runs side by
side with the law written out densely in numpy (every weight, every step: the update with
leakage toward ``W*``, the projection onto the ball around ``W*``, the box), on a run where
the leakage, the projection, the box, the freeze on saturation, the periodic re-sum and the
fold-back of small scales all act.  Weights, ``G_hat`` and the logged norms, distance and
Lyapunov function must agree to a relative 1e-9; the generated C keeps to the Python step to 1e-12 on
the same run.
"""

import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest

from piezodesign import runtime
from piezodesign.controllers.guard import GuardConfig
from piezodesign.export.c import c_sources

from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.errors import ConfigError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.kernels.layout import smc_layouts
from piezodesign.kernels.rbf import RBF_EXP_CUTOFF
from piezodesign.kernels.smc import RESUM_PERIOD_STEPS

DT = 1e-4
L = (40, 64, 32, 48)   # Gaussians of the sub-networks m, c, k, co: a count each, all different
NW = sum(L) + 4        # the weights of one axis, rows concatenated (bias first in each)
N = 3 * RESUM_PERIOD_STEPS + 200


def _nets():
    return (SubNetwork.covering(-3e4, 3e4, L[0], 2.0), SubNetwork.covering(-300.0, 300.0, L[1], 2.0),
            SubNetwork.covering(0.0, 100.0, L[2], 2.0), SubNetwork.covering(0.0, 100.0, L[3], 1.5))


def _rows(w):
    """One axis' flat weights (NW,) as the four rows the controller takes."""
    return np.split(np.asarray(w, float), np.cumsum([n + 1 for n in L])[:-1])


def _flat(rows):
    return np.concatenate([np.asarray(r, float) for r in rows])


def _gains(**kw):
    base = dict(lambda_per_s=300.0, eta1_s=5e-3, eta2_um=0.0, K=(2e-4, 5e-3, 40.0, 20.0), nets=_nets(),
                gamma_bias=2.0, sigma_mod_per_s=10.0, w_max_um=0.6, w_radius_um=1.5,
                freeze_on_saturation=True, reference_inputs=True, v_range_V=None)
    base.update(kw)
    base.pop("v_range_V")
    return SMCGains(**base)


def _dense_reference(gains, W0, W_star, mass, inputs, S_log, v_log):
    """The law of Eq. (28) with its bounds, every weight every step (the kernel before the scaled form)."""
    W = W0.copy()
    out = {"W": [], "G_hat": [], "W_norm": [], "W_dist": [], "V": []}
    counts = {"projected": 0, "clamped": 0, "frozen": 0}
    starts = np.r_[0, np.cumsum([n + 1 for n in L])[:-1]]     # each sub-network's bias in the flat weights
    bias = np.zeros(NW, bool)
    bias[starts] = True
    gam = np.concatenate([np.r_[gains.gamma_bias, np.full(n, K)] for n, K in zip(L, gains.K)])
    leak = np.where(bias, 0.0, gains.sigma_mod_per_s)
    for n in range(len(S_log)):
        z, S, v = inputs[n], S_log[n], v_log[n]
        sig = np.ones(NW)
        for k, net in enumerate(gains.nets):
            a = -0.5 / net.width ** 2 * (z[k] - net.centres) ** 2
            sig[starts[k] + 1:starts[k] + 1 + L[k]] = np.where(a > -RBF_EXP_CUTOFF, np.exp(a), 0.0)
        out["G_hat"].append(float(np.sum(W * sig)))
        frozen = v < -20.0 or v > 120.0
        counts["frozen"] += frozen
        if not frozen:
            g = gam
            W = W - DT * g * (sig * S + leak * (W - W_star))
            d = math.sqrt(np.sum((W - W_star) ** 2))
            if d > gains.w_radius_um:
                W = W_star + gains.w_radius_um / d * (W - W_star)
                counts["projected"] += 1
            counts["clamped"] += int(np.sum(np.abs(W) > gains.w_max_um))
            W = np.clip(W, -gains.w_max_um, gains.w_max_um)
        out["W"].append(W.copy())
        out["W_norm"].append(np.linalg.norm(W))
        out["W_dist"].append(np.linalg.norm(W - W_star))
        out["V"].append(0.5 * mass * S * S + float(np.sum(0.5 * (W - W_star) ** 2 / gam)))
    return {k: np.asarray(v) for k, v in out.items()}, counts


def _controller():
    rng = np.random.default_rng(3)
    g = _gains()
    linear = PrandtlIshlinskii([0.0], [1.0])
    W_star = rng.uniform(-0.3, 0.3, (2, NW))
    W0 = W_star + rng.uniform(-0.05, 0.05, W_star.shape)
    mass = (2e-7, 3e-7)
    c = SlidingModeController((linear, linear), (g, g), DT, initial_weights=[_rows(w) for w in W0],
                              reference_weights=[_rows(w) for w in W_star], lyapunov_mass_s2=mass)
    return c, g, W0, W_star, mass, rng


def _inputs(rng):
    t = np.arange(N) * DT
    w = 2 * np.pi * 7.0
    xd = 50.0 + 45.0 * np.sin(w * t)
    ref = np.zeros((N, 2, 3))
    ref[:, 0] = np.stack([xd, 45.0 * w * np.cos(w * t), -45.0 * w * w * np.sin(w * t)], axis=1)
    ref[:, 1] = np.stack([100.0 - xd, -ref[:, 0, 1], -ref[:, 0, 2]], axis=1)
    # a measurement that lags and wanders, with spells far off (the command saturates: frozen)
    y = ref[:, :, 0] + 0.5 * np.sin(2 * np.pi * 3.0 * t)[:, None] + 0.05 * rng.standard_normal((N, 2))
    y[1500:1600, 0] += 150.0
    y[2500:2550, 1] -= 150.0
    return np.ascontiguousarray(y), np.ascontiguousarray(ref)


@pytest.fixture(scope="module")
def run():
    c, g, W0, W_star, mass, rng = _controller()
    p, s = c.setup((50.0, 50.0))
    y, ref = _inputs(rng)
    log = np.zeros((N, len(c.log_names)))
    v = np.zeros((N, 2))
    W = np.zeros((N, 2, NW))
    vk = np.zeros(2)
    own = smc_layouts(L)
    countdown = s.size - own.state.size + own.state.slot("axis_x").start + own.axis_state.slot("resum_countdown")
    resums = []      # the steps that began with a re-sum (the countdown went up)
    for n in range(N):
        before = s[countdown]
        c.kernel(p, s, n * DT, y[n], ref[n], vk, log[n])
        v[n] = vk
        W[n] = [_flat(c.weights(s, i)) for i in range(2)]
        if s[countdown] > before:
            resums.append(n)
    return c, g, W0, W_star, mass, ref, y, log, v, W, resums


@pytest.mark.parametrize("axis", [0, 1])
def test_the_scaled_law_is_the_dense_law(run, axis):
    c, g, W0, W_star, mass, ref, y, log, v, W, resums = run
    names = list(c.log_names)
    a = "xy"[axis]
    # reference inputs: m <- xdd_d, c <- xdot_d, k <- x_d; co <- the other axis' measurement
    inputs = np.stack([ref[:, axis, 2], ref[:, axis, 1], ref[:, axis, 0], y[:, 1 - axis]], axis=1)
    S = log[:, names.index(f"S_{a}")]     # no resonance filter: S_f = S
    ref_out, counts = _dense_reference(g, W0[axis], W_star[axis], mass[axis], inputs, S, v[:, axis])
    # every part of the law acted in this run
    assert counts["projected"] > 50 and counts["clamped"] > 50 and 50 <= counts["frozen"] < N // 4, counts
    # the scales were folded back early (a scale fell below SCALE_MIN) as well as on schedule
    gaps = np.diff(resums)
    assert resums[0] == 0 and np.any(gaps < RESUM_PERIOD_STEPS // 2), resums[:20]
    scale = np.max(np.abs(ref_out["W"]))
    assert np.max(np.abs(W[:, axis] - ref_out["W"])) <= 1e-9 * scale
    for key in ("G_hat", "W_norm", "W_dist", "V"):
        got = log[:, names.index(f"{key}_{a}")]
        assert np.max(np.abs(got - ref_out[key])) <= 1e-9 * np.max(np.abs(ref_out[key])), key
    assert np.all(np.abs(W[:, axis]) <= g.w_max_um)


def test_the_dense_reference_tells_a_wrong_law_apart(run):
    """Sharpness: the same comparison misses by far more than the tolerance without the projection."""
    c, g, W0, W_star, mass, ref, y, log, v, W, resums = run
    inputs = np.stack([ref[:, 0, 2], ref[:, 0, 1], ref[:, 0, 0], y[:, 1]], axis=1)
    S = log[:, list(c.log_names).index("S_x")]
    wrong, _ = _dense_reference(g.with_options(w_radius_um=float("inf")), W0[0], W_star[0], mass[0], inputs, S,
                                v[:, 0])
    assert np.max(np.abs(W[:, 0] - wrong["W"])) > 1e-3 * np.max(np.abs(wrong["W"]))


def test_packing_refuses_what_the_scaled_form_cannot_hold():
    linear = PrandtlIshlinskii([0.0], [1.0])
    g = _gains()
    W = [[np.zeros(n + 1) for n in L] for _ in range(2)]
    W[1][2][7] = 0.7       # W* (and the start) outside the box |W| <= 0.6: clipped into it, as the weights are
    c = SlidingModeController((linear, linear), (g, g), DT, initial_weights=W, reference_weights=W)
    edge = [[r.copy() for r in axis] for axis in W]
    edge[1][2][7] = 0.6
    e = SlidingModeController((linear, linear), (g, g), DT, initial_weights=edge, reference_weights=edge)
    (p, s), (pe, se) = c.setup((50.0, 50.0)), e.setup((50.0, 50.0))
    np.testing.assert_array_equal(p, pe)
    np.testing.assert_array_equal(s, se)
    assert c.weights(s, 1)[2][7] == 0.6
    # the rows must have the sub-networks' lengths: one of another length is refused, naming it
    short = [[r.copy() for r in axis] for axis in W]
    short[0][1] = np.zeros(L[1])
    with pytest.raises(ConfigError, match=r"initial_weights\[x\]\[c\] must hold 65 weights"):
        SlidingModeController((linear, linear), (g, g), DT, initial_weights=short)
    fast = g.with_options(sigma_mod_per_s=1.0 / (DT * 40.0))     # dt K sigma = 1 for K = 40
    with pytest.raises(ConfigError, match=r"leakage per period dt_s K\[2\]"):
        SlidingModeController((linear, linear), (fast, fast), DT).setup((50.0, 50.0))


def test_the_generated_c_keeps_to_the_python_step_where_every_bound_acts(tmp_path):
    """The C port of the scaled law (export/pz_step.c.in) on the same run, through the guard: 1e-12."""
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler (cc or gcc) is needed: apt-get install -y gcc"
    c, _, _, _, _, rng = _controller()
    y, ref = _inputs(rng)
    # a guard that lets the measurement's wanderings through (the spells saturate the output)
    rt = runtime.RuntimeController(c, GuardConfig(measurement_range_um=(-500.0, 500.0)))
    for name, text in c_sources(rt).items():
        (tmp_path / name).write_text(text)
    lib = tmp_path / "libpz.so"
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Werror", "-pedantic", "-shared",
                    "-fPIC", "-o", str(lib), str(tmp_path / "pz_step.c"), "-lm"], check=True)
    dll = ctypes.CDLL(str(lib))
    dp = ctypes.POINTER(ctypes.c_double)
    dll.pz_step.argtypes = [dp, dp, dp]
    dll.pz_state.restype = dp
    dll.pz_state_size.restype = ctypes.c_int
    dll.pz_log_values.restype = dp
    rt.start(y[0])
    state = np.ctypeslib.as_array(dll.pz_state(), shape=(dll.pz_state_size(),))
    state[:] = rt.state
    v_c = np.zeros(2)
    out_py, out_c = np.zeros((N, 2)), np.zeros((N, 2))
    log_c = np.ctypeslib.as_array(dll.pz_log_values(), shape=(len(rt.guarded.log_names),))
    w_dist = list(rt.guarded.log_names).index("W_dist_x")
    g = c.gains[0]
    on_ball = at_box = 0
    for k in range(N):
        out_py[k] = rt.step(y[k], ref[k])
        yk, rk = y[k].copy(), ref[k].copy()
        dll.pz_step(yk.ctypes.data_as(dp), rk.ctypes.data_as(dp), v_c.ctypes.data_as(dp))
        out_c[k] = v_c
        on_ball += abs(log_c[w_dist] - g.w_radius_um) < 1e-9
        at_box += int(np.sum(np.isclose(np.abs(_flat(rt.weights()[0])), g.w_max_um, rtol=1e-12, atol=0.0)))
    # the projection held on this run and weights sat on the box; the output saturated
    assert on_ball > 50 and at_box > 50 and rt.status.saturated_steps > 50 and not rt.status.fault_latched
    np.testing.assert_allclose(out_c, out_py, rtol=0, atol=1e-12)
    np.testing.assert_allclose(state, rt.state, rtol=0, atol=1e-12)

"""Fault injection on the simulated stage at 10 kHz: the guarded controllers of the default design.

The guarded SMC+RBF and PI (:class:`~piezodesign.controllers.guard.GuardedController`, default
:class:`~piezodesign.controllers.guard.GuardConfig`) run on the default stage following the
circle; the simulator replaces the measurement by NaN or an out-of-range value over a burst,
freezes the sensor, adds a step disturbance, or runs a million periods with noise and a
sensor bias.  Each faulty run is compared with the fault-free run of the same task.
"""

import dataclasses
import math

import numpy as np
import pytest

from piezodesign.controllers.guard import GuardConfig, GuardedController
from piezodesign.io.artefacts import load_controller
from piezodesign.kernels.layout import GUARD_STATE
from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle, simulate

DT_S = 1e-4             # 10 kHz
K0 = 2000               # the fault starts at 0.2 s
RECOVERY = 200          # 20 ms
WINDOW = 500            # the RMS window after recovery (50 ms)
DURATION_S = 0.6


class Recorded:
    """A guarded controller whose parameter and state arrays stay readable after a run
    (the simulator updates the state array it was given in place)."""

    def __init__(self, guarded):
        self.guarded = guarded
        self.kernel = guarded.kernel
        self.dt_s = guarded.dt_s
        self.log_names = guarded.log_names
        self.name = guarded.name
        self.p = self.s = None

    def setup(self, y0_um=(0.0, 0.0)):
        self.p, self.s = self.guarded.setup(y0_um)
        return self.p, self.s


@pytest.fixture(scope="module")
def stage():
    s = p615_like()
    assert s.control_period_s == DT_S
    return s


@pytest.fixture(scope="module")
def guarded(design_artefacts):
    """The default design's SMC+RBF and PI behind the default guard (one design per session)."""
    return {name: GuardedController(load_controller(design_artefacts / f"{name}.json"))
            for name in ("smc_rbf", "pi")}


@pytest.fixture(scope="module")
def nominal(stage, guarded):
    """The fault-free runs the faulty ones are compared with."""
    return {name: simulate(stage, g, circle(), DURATION_S) for name, g in guarded.items()}


def _col(result, name):
    return result.log[:, result.log_names.index(name)]


def _rms(e, a, b):
    return np.sqrt(np.mean(e[a:b] ** 2, axis=0))


def _burst(n, length, value):
    mask = np.zeros((n, 2), bool)
    mask[K0:K0 + length] = True
    return mask, np.full((n, 2), value)


def _invalid_value(g, kind):
    lo, hi = g.limits["measurement_range_um"]
    return np.nan if kind == "nan" else hi + 0.5 * (hi - lo)


@pytest.mark.parametrize("name", ["smc_rbf", "pi"])
@pytest.mark.parametrize("kind", ["nan", "out_of_range"])
@pytest.mark.parametrize("length", [1, 10])
def test_short_burst_holds_then_recovers_within_20_ms(stage, guarded, nominal, name, kind, length):
    g, nom = guarded[name], nominal[name]
    assert length <= g.config.burst_max_samples
    r = simulate(stage, g, circle(), DURATION_S, sensor_faults=_burst(nom.t_s.size, length, _invalid_value(g, kind)))
    burst = slice(K0, K0 + length)
    # flagged in the sample, output held over the burst, nothing latched
    assert np.all(_col(r, "measurement_fault")[burst] == 1.0)
    assert not np.any(_col(r, "measurement_fault")[K0 + length:])
    assert np.all(r.v_cmd_V[burst] == r.v_cmd_V[K0 - 1])
    assert not np.any(_col(r, "fault_latched"))
    # 20 ms after the burst, tracking as good as without it (RMS within 1.2x, both axes)
    a = K0 + length + RECOVERY
    ratio = _rms(r.error_um, a, a + WINDOW) / _rms(nom.error_um, a, a + WINDOW)
    assert np.all(ratio <= 1.2), ratio
    assert np.all(np.isfinite(r.v_cmd_V)) and np.all(np.isfinite(r.x_um))


@pytest.mark.parametrize("name", ["smc_rbf", "pi"])
@pytest.mark.parametrize("kind", ["nan", "out_of_range"])
def test_long_burst_latches_and_ramps_to_the_safe_voltage(stage, guarded, nominal, name, kind):
    g, nom = guarded[name], nominal[name]
    length = 100
    burst_max = g.config.burst_max_samples
    assert length > burst_max
    r = simulate(stage, g, circle(), DURATION_S, sensor_faults=_burst(nom.t_s.size, length, _invalid_value(g, kind)))
    latched = _col(r, "fault_latched")
    k_latch = K0 + burst_max              # the (burst_max + 1)-th invalid sample latches
    assert not np.any(latched[:k_latch]) and np.all(latched[k_latch:] == 1.0)   # and stays after the burst
    v = r.v_cmd_V
    assert np.all(v[K0:k_latch] == v[K0 - 1])          # held until it latched
    v_safe = g.config.v_safe_V
    ramp = g.config.safe_ramp_V_per_s * DT_S
    assert ramp < g.limits["dv_max_V"]
    # from the latch on: towards the safe voltage by the ramp rate each sample, then there
    expected = v[k_latch - 1].copy()
    for k in range(k_latch, v.shape[0]):
        expected = expected + np.clip(v_safe - expected, -ramp, ramp)
        np.testing.assert_allclose(v[k], expected, rtol=0, atol=1e-12)
    n_ramp = math.ceil(np.max(np.abs(v[k_latch - 1] - v_safe)) / ramp - 1e-9)
    assert n_ramp > 10                                       # a ramp, not a jump
    assert k_latch + n_ramp < v.shape[0]
    assert np.all(v[k_latch + n_ramp - 1:] == v_safe)        # reached and stays
    assert np.max(np.abs(v[k_latch + n_ramp - 2] - v_safe)) > 0     # not earlier


@pytest.mark.parametrize("name", ["smc_rbf", "pi"])
def test_frozen_sensor_is_flagged_and_latches(stage, guarded, nominal, name):
    g, nom = guarded[name], nominal[name]
    n = nom.t_s.size
    mask = np.zeros((n, 2), bool)
    mask[K0:] = True
    values = np.tile(nom.y_meas_um[K0], (n, 1))      # the sensor sticks at its value at 0.2 s
    rec = Recorded(g)
    r = simulate(stage, rec, circle(), DURATION_S, sensor_faults=(mask, values))
    assert not np.any(_col(r, "measurement_fault"))  # a valid value, only it does not move
    latched = np.flatnonzero(_col(r, "fault_latched"))
    frozen_samples = round(g.config.frozen_time_s / DT_S)
    assert latched.size and K0 + frozen_samples <= latched[0] <= K0 + 1000   # within 100 ms
    assert np.all(_col(r, "fault_latched")[latched[0]:] == 1.0)
    assert rec.s[GUARD_STATE["frozen_sensor"]] == 1.0
    assert np.all(r.v_cmd_V[-1] == g.config.v_safe_V)
    # the fault-free run with its sensor noise never looks frozen
    rec0 = Recorded(g)
    r0 = simulate(stage, rec0, circle(), DURATION_S)
    assert rec0.s[GUARD_STATE["frozen_sensor"]] == 0.0 and not np.any(_col(r0, "fault_latched"))


@pytest.mark.parametrize("name", ["smc_rbf", "pi"])
def test_step_disturbance_is_bounded_and_rejected_by_the_smc(stage, guarded, nominal, name):
    g, nom = guarded[name], nominal[name]
    n = nom.t_s.size
    step_um = 2.0
    d = np.zeros((n, 2))
    d[K0:] = step_um
    r = simulate(stage, g, circle(), DURATION_S, disturbance_um=d)
    de = r.error_um - nom.error_um             # what the disturbance does to the error
    assert np.all(np.abs(de[:K0]) == 0)
    lo, hi = g.limits["v_range_V"]
    assert np.all((r.v_cmd_V >= lo) & (r.v_cmd_V <= hi))
    assert not np.any(_col(r, "fault_latched"))
    if name == "pi":
        # the PI (no robust term) lets it through slowly: bounded, no more
        assert np.max(np.abs(de[K0:])) <= 8 * step_um     # 12 um peak on x measured
        return
    assert np.max(np.abs(de[K0:])) <= 2 * step_um                       # bounded
    # rejected: 0.35 s after the step at most a quarter of it shows in the error
    assert np.all(np.abs(np.mean(de[-WINDOW:], axis=0)) <= 0.25 * step_um)


@pytest.mark.slow
def test_soak_one_million_steps_with_noise_and_bias(stage, guarded):
    g = guarded["smc_rbf"]
    noisy = dataclasses.replace(stage, noise_rms_um=0.02)
    rec = Recorded(g)
    n = 1_000_000
    r = simulate(noisy, rec, circle(), n * DT_S, seed=7, sensor_bias_um=(0.3, -0.2))
    assert r.t_s.size == n
    for a in (r.v_cmd_V, r.v_applied_V, r.x_um, r.y_meas_um, r.log):
        assert np.all(np.isfinite(a))
    lo, hi = g.limits["v_range_V"]
    v = r.v_cmd_V
    assert np.all((v >= lo) & (v <= hi))
    assert np.all(np.abs(np.diff(v, axis=0)) <= g.limits["dv_max_V"] * (1 + 1e-12))
    assert not np.any(_col(r, "fault_latched")) and not np.any(_col(r, "measurement_fault"))
    # the weights' set is the box |w| <= w_max: its norm bound on every step, the box itself at the end
    gains = g.controller.gains
    n_weights = sum(n + 1 for n in gains[0].n_centres)
    for i, a in enumerate("xy"):
        assert np.all(_col(r, f"W_norm_{a}") <= math.sqrt(n_weights) * gains[i].w_max_um)
    from piezodesign import runtime
    rt = runtime.RuntimeController(g.controller)
    rt._s[:] = rec.s
    w = [np.concatenate(axis) for axis in rt.weights()]
    assert np.all(np.isfinite(w))
    for i in range(2):
        assert np.all(np.abs(w[i]) <= gains[i].w_max_um)
    # adapted, and still tracking: the bias shows in the true position, not as a drift
    assert np.any(np.concatenate(w) != np.concatenate([r for axis in runtime.RuntimeController(g.controller).weights()
                                                         for r in axis]))
    e = r.error_um[-20000:]
    assert np.all(np.sqrt(np.mean(e ** 2, axis=0)) < 5.0)

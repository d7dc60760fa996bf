"""The compiled kernels and the design loops against references built independently of them.

* Prandtl–Ishlinskii: :func:`hyst_step`, :func:`hyst_evaluate`, :func:`hyst_invert` and
  :meth:`PrandtlIshlinskii.evaluate` / :meth:`~PrandtlIshlinskii.invert` against plain-Python
  loops written from the definitions (play operator ``p <- max(v - r, min(v + r, p))``,
  the weighted sum, the one-sided dead-zones, the rate scaling through the filtered rate),
  the inverse found by bisection on the forward definition (not the closed-form inverse).
* RBF: the compiled :func:`rbf_activations`, the numpy :class:`SubNetwork` used for the
  offline fit (``W*``, ``delta_eps``) and the Gaussian written out with :func:`math.exp`;
  and the networks' output inside the compiled sliding-mode step against ``W . sigma``
  from :class:`SubNetwork`.
* The linearised SMC loop of :mod:`piezodesign.controllers.smc_design` (:func:`smc_loop` and
  the design search's polynomial loop) against a loop put together here with
  python-control from the stage's :func:`axis_model`, the delay and a state-space
  realisation of the controller's linear part written from its difference equations.
"""

import math

import control
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from piezodesign.controllers import smc_design
from piezodesign.controllers.rbf import SubNetwork, fit_offline
from piezodesign.kernels.rbf import RBF_EXP_CUTOFF, rbf_activations, uniform_spacing
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.kernels.hysteresis import hyst_evaluate, hyst_invert, hyst_step
from piezodesign.stage.plant import axis_model, p615_like

# python-control warns that it computes these loops' margins on a frequency grid, and scipy
# that the loops' polynomial coefficients span many decades (the comparisons hold to 1e-6)
pytestmark = [pytest.mark.filterwarnings("ignore:stability_margins:UserWarning"),
              pytest.mark.filterwarnings("ignore:Badly conditioned filter coefficients")]

HISTORIES = ("relaxed", "rising", "falling", "virgin")
finite = dict(allow_nan=False, allow_infinity=False)


# ================================================================ Prandtl–Ishlinskii
class Reference:
    """The model from its definitions, one sample at a time, in plain Python floats.

    State: play outputs ``p_i``, the last input, and the filtered input rate ``rho``.
    Per sample ``v``: ``f = 1 + a min(|rho|, rate_max)`` from the rate up to the previous
    sample; ``p_i <- max(v - r_i, min(v + r_i, p_i))``;
    ``z = w_0 p_0 + sum_{i>=1} w_i (p_i + (f - 1)(p_i - v))``;
    ``y = offset + z + sum_k g_k max(z - d_k, 0)``; then
    ``rho <- rho + dt / (tau + dt) ((v - v_last) / dt - rho)``.
    """

    def __init__(self, model, dt):
        self.r = [float(x) for x in model.thresholds]
        self.w = [float(x) for x in model.weights]
        self.d = [float(x) for x in model.deadzone_thresholds]
        self.g = [float(x) for x in model.deadzone_weights]
        self.offset = float(model.offset)
        self.a = float(model.rate_gain_s_per_V)
        self.rate_max = float(model.rate_max_V_per_s)
        self.tau = float(model.rate_time_constant_s)
        self.dt = float(dt)

    def start(self, v0, history):
        """The play outputs after the input reached ``v0`` as ``history`` says."""
        if history == "relaxed":        # resting at v0
            p = [v0 for _ in self.r]
        elif history == "rising":       # a long rise ending at v0: every play lags by r below
            p = [v0 - r for r in self.r]
        elif history == "falling":      # a long fall: every play lags by r above
            p = [v0 + r for r in self.r]
        else:                           # virgin: from every play at 0, moved to v0
            p = [max(v0 - r, min(v0 + r, 0.0)) for r in self.r]
        return {"p": p, "v_last": v0, "rho": 0.0}

    def step(self, state, v):
        """Output at input ``v``; returns ``(y, new_state)`` (the state is not changed)."""
        f = 1.0 + self.a * min(abs(state["rho"]), self.rate_max) if self.a else 1.0
        p = [max(v - r, min(v + r, pi)) for r, pi in zip(self.r, state["p"])]
        z = self.w[0] * p[0]
        for wi, pi in zip(self.w[1:], p[1:]):
            z += wi * (pi + (f - 1.0) * (pi - v))
        y = self.offset + z
        for dk, gk in zip(self.d, self.g):
            y += gk * max(z - dk, 0.0)
        rho = state["rho"]
        if self.a:
            rho += self.dt / (self.tau + self.dt) * ((v - state["v_last"]) / self.dt - rho)
        return y, {"p": p, "v_last": v, "rho": rho}

    def evaluate(self, state, v):
        ys = []
        for vk in v:
            y, state = self.step(state, float(vk))
            ys.append(y)
        return np.array(ys), state

    def solve(self, out, target):
        """The ``x`` with ``out(x) = target`` for an increasing ``out``, by bisection."""
        lo, hi, width = -1.0, 1.0, 1.0
        while out(lo) > target:
            width *= 2
            lo -= width
        width = 1.0
        while out(hi) < target:
            width *= 2
            hi += width
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            if out(mid) < target:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def invert(self, state, y):
        """The inputs whose forward outputs are ``y``, one sample at a time."""
        vs = []
        for yk in y:
            vk = self.solve(lambda v: self.step(state, v)[0], float(yk))
            _, state = self.step(state, vk)
            vs.append(vk)
        return np.array(vs), state

    def start_input(self, y0, history):
        """The ``v0`` at which :meth:`start` of ``history`` outputs ``y0``."""
        return self.solve(lambda v0: self.step(self.start(v0, history), v0)[0], float(y0))


def packed_state(ref_state):
    """The kernels' state array (plays, last input, filtered rate) of a reference state."""
    return np.array(ref_state["p"] + [ref_state["v_last"], ref_state["rho"]])


def scale_of(x):
    return max(float(np.ptp(x)), float(np.max(np.abs(x))) * 1e-3, 1.0)


# ---------------------------------------------------------------- hand-computed cases
def test_hand_computed_classical_asymmetric_and_rate_dependent():
    # r = (0, 1), w = (1, 0.5), relaxed at 0 (both plays at 0); v = 0, 2, 3, 1, -1:
    #   v = 0 : p = (0, 0)                                 z = 0
    #   v = 2 : p0 = 2, p1 = max(2 - 1, min(2 + 1, 0)) = 1 z = 2 + 0.5 * 1 = 2.5
    #   v = 3 : p0 = 3, p1 = max(2, min(4, 1)) = 2         z = 3 + 0.5 * 2 = 4
    #   v = 1 : p0 = 1, p1 = max(0, min(2, 2)) = 2         z = 1 + 0.5 * 2 = 2     (reversal)
    #   v = -1: p0 = -1, p1 = max(-2, min(0, 2)) = 0       z = -1 + 0.5 * 0 = -1
    v = np.array([0.0, 2.0, 3.0, 1.0, -1.0])
    z = np.array([0.0, 2.5, 4.0, 2.0, -1.0])
    classical = PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5])
    np.testing.assert_allclose(classical.evaluate(v), z, rtol=0, atol=1e-15)
    np.testing.assert_allclose(classical.invert(z, v0=0.0), v, rtol=0, atol=1e-14)
    # dead-zone d = 1.5, g = 2, offset 0.5: y = 0.5 + z + 2 max(z - 1.5, 0)
    #   = 0.5 + (0, 2.5 + 2, 4 + 5, 2 + 1, -1) = (0.5, 5, 9.5, 3.5, -0.5)
    asym = PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5], deadzone_thresholds=[1.5], deadzone_weights=[2.0],
                             offset=0.5)
    y_asym = np.array([0.5, 5.0, 9.5, 3.5, -0.5])
    np.testing.assert_allclose(asym.evaluate(v), y_asym, rtol=0, atol=1e-14)
    np.testing.assert_allclose(asym.invert(y_asym, v0=0.0), v, rtol=0, atol=1e-14)
    # rate-dependent, a = 1e-3 s/V, dt = tau = 0.1 s (filter gain dt / (tau + dt) = 0.5),
    # v = 0, 2, 3, 1, 1; f from the filtered rate rho up to the previous sample:
    #   v = 0: f = 1,                   z = 0;              rho = 0
    #   v = 2: f = 1,        p = (2, 1), z = 2 + 0.5 * 1 = 2.5; rho = 0.5 (20 - 0) = 10
    #   v = 3: f = 1.01,     p = (3, 2), z = 3 + 0.5 (2 + 0.01 (2 - 3)) = 3.995
    #                                                       rho = 10 + 0.5 (10 - 10) = 10
    #   v = 1: f = 1.01,     p = (1, 2), z = 1 + 0.5 (2 + 0.01 (2 - 1)) = 2.005
    #                                                       rho = 10 + 0.5 (-20 - 10) = -5
    #   v = 1: f = 1.005 (|rho|), p = (1, 2), z = 1 + 0.5 (2 + 0.005) = 2.0025
    rate = PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5], rate_gain_s_per_V=1e-3, rate_max_V_per_s=100.0,
                             rate_time_constant_s=0.1)
    v_r = np.array([0.0, 2.0, 3.0, 1.0, 1.0])
    y_r = np.array([0.0, 2.5, 3.995, 2.005, 2.0025])
    state = rate.initial_state(0.0)
    np.testing.assert_allclose(hyst_evaluate(rate.pack(), state, v_r, 0.1), y_r, rtol=0, atol=1e-14)
    np.testing.assert_allclose(state, [1.0, 2.0, 1.0, -5.0 + 0.5 * (0.0 - -5.0)], rtol=0, atol=1e-13)
    np.testing.assert_allclose(rate.invert(y_r, dt=0.1, v0=0.0), v_r, rtol=0, atol=1e-13)
    # and the reference agrees with the hand figures
    ref = Reference(rate, 0.1)
    np.testing.assert_allclose(ref.evaluate(ref.start(0.0, "relaxed"), v_r)[0], y_r, rtol=0, atol=1e-14)


# ---------------------------------------------------------------- random models and inputs
@st.composite
def models(draw):
    """A random invertible model: classical, asymmetric or rate-dependent (signed weights)."""
    kind = draw(st.sampled_from(("classical", "asymmetric", "rate-dependent")))
    n = draw(st.integers(1, 5))
    r = np.concatenate([[0.0], np.cumsum(draw(st.lists(st.floats(0.1, 3.0), min_size=n - 1,
                                                        max_size=n - 1)))])
    slopes = np.array(draw(st.lists(st.floats(0.1, 3.0), min_size=n, max_size=n)))
    kw = {}
    if kind == "rate-dependent":
        # at the largest factor f = 1 + 2e-4 * 2000 = 1.4 the slopes f s_i - 0.4 s_{n-1} stay > 0
        slopes = np.maximum(slopes, 0.5 * slopes[-1])
        kw = dict(rate_gain_s_per_V=draw(st.floats(1e-5, 2e-4)), rate_max_V_per_s=2000.0,
                  rate_time_constant_s=draw(st.floats(5e-3, 5e-2)))
    m = draw(st.integers(1, 3)) if kind == "asymmetric" else draw(st.integers(0, 1)) * (kind != "classical")
    if m:
        d = draw(st.floats(-10.0, 10.0)) + np.concatenate([[0.0], np.cumsum(
            draw(st.lists(st.floats(0.5, 5.0), min_size=m - 1, max_size=m - 1)))])
        dz_slopes = np.array(draw(st.lists(st.floats(0.2, 3.0), min_size=m, max_size=m)))
        kw.update(deadzone_thresholds=d, deadzone_weights=np.diff(np.concatenate([[1.0], dz_slopes])))
    model = PrandtlIshlinskii(r, np.diff(np.concatenate([[0.0], slopes])),
                              offset=draw(st.floats(-3.0, 3.0)), **kw)
    assert model.kind == kind and model.is_invertible
    return model


@st.composite
def inputs(draw, amplitude=10.0):
    """Arbitrary samples, or a noisy multi-cycle sine: many reversals, nested minor loops."""
    if draw(st.booleans()):
        return np.array(draw(st.lists(st.floats(-amplitude, amplitude, **finite), min_size=1,
                                      max_size=60)))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    n = draw(st.integers(20, 200))
    t = np.arange(n) / n
    cycles = draw(st.floats(0.5, 5.0))
    x = amplitude * (0.7 * np.sin(2 * np.pi * cycles * t) * np.exp(-t) + 0.3 * np.sin(2 * np.pi * 3.1 * cycles * t))
    return x + 0.05 * amplitude * rng.standard_normal(n)


DT = 1e-3


@given(model=models(), v=inputs(), history=st.sampled_from(HISTORIES), rho0=st.floats(-3000.0, 3000.0),
       v0=st.floats(-10.0, 10.0))
def test_forward_kernels_match_the_definitions(model, v, history, rho0, v0):
    ref = Reference(model, DT)
    start = ref.start(v0, history)
    if model.rate_gain_s_per_V:
        start["rho"] = rho0
    y_ref, end = ref.evaluate(start, v)
    hp = model.pack()
    state = packed_state(start)
    y = hyst_evaluate(hp, state, v, DT)
    tol = 1e-11 * scale_of(y_ref)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=tol)
    np.testing.assert_allclose(state, packed_state(end), rtol=0, atol=1e-11 * scale_of(packed_state(end)))
    state = packed_state(start)
    np.testing.assert_allclose([hyst_step(hp, state, vk, DT) for vk in v], y_ref, rtol=0, atol=tol)
    np.testing.assert_allclose(model.evaluate(v, dt=DT, state=packed_state(start)), y_ref, rtol=0, atol=tol)


@given(model=models(), v=inputs(), history=st.sampled_from(HISTORIES))
def test_evaluate_default_start_is_the_named_history(model, v, history):
    ref = Reference(model, DT)
    y_ref, _ = ref.evaluate(ref.start(float(v[0]), history), v)
    np.testing.assert_allclose(model.evaluate(v, dt=DT, history=history), y_ref, rtol=0,
                               atol=1e-11 * scale_of(y_ref))


@given(model=models(), y=inputs(amplitude=20.0), history=st.sampled_from(HISTORIES),
       v0=st.floats(-10.0, 10.0))
def test_inverse_kernel_matches_bisection_on_the_forward_definition(model, y, history, v0):
    ref = Reference(model, DT)
    start = ref.start(v0, history)
    v_ref, end = ref.invert(start, y)
    state = packed_state(start)
    v = hyst_invert(model.pack(), state, y, DT)
    tol = 1e-9 * scale_of(v_ref)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=tol)
    np.testing.assert_allclose(state, packed_state(end), rtol=0, atol=1e-9 * scale_of(packed_state(end)))
    np.testing.assert_allclose(model.invert(y, dt=DT, v0=v0, history=history), v_ref, rtol=0, atol=tol)


@given(model=models(), y=inputs(amplitude=20.0), history=st.sampled_from(HISTORIES))
def test_invert_default_start_outputs_the_first_sample(model, y, history):
    """Without ``state`` or ``v0``, the inverse starts at the input whose ``history`` state
    outputs ``y[0]``."""
    ref = Reference(model, DT)
    v0 = ref.start_input(y[0], history)
    v_ref, _ = ref.invert(ref.start(v0, history), y)
    np.testing.assert_allclose(model.invert(y, dt=DT, history=history), v_ref, rtol=0,
                               atol=1e-9 * scale_of(v_ref))


def test_the_reference_tells_a_wrong_kernel_apart():
    """The comparison is sharp: a reference with the rate taken after the current sample,
    or without the dead-zone, misses the kernel by far more than the tolerance."""
    model = PrandtlIshlinskii([0.0, 1.0, 2.5], [0.6, 0.3, 0.2], deadzone_thresholds=[1.0],
                              deadzone_weights=[0.5], rate_gain_s_per_V=2e-4, rate_max_V_per_s=2000.0,
                              rate_time_constant_s=1e-2)
    v = 5.0 * np.sin(np.linspace(0.0, 6 * np.pi, 300))
    ref = Reference(model, DT)
    y = model.evaluate(v, dt=DT)
    y_ref, _ = ref.evaluate(ref.start(v[0], "relaxed"), v)
    assert np.max(np.abs(y - y_ref)) < 1e-11 * scale_of(y)
    ref.g = [0.0]
    assert np.max(np.abs(y - ref.evaluate(ref.start(v[0], "relaxed"), v)[0])) > 0.1
    ref.g = [0.5]
    ref.a = 0.0
    assert np.max(np.abs(y - ref.evaluate(ref.start(v[0], "relaxed"), v)[0])) > 1e-3


# ================================================================ RBF activations
def gaussians(z, centres, width):
    """``[1, exp(-(z - mu_l)^2 / (2 width^2))]`` written out."""
    return [1.0] + [math.exp(-((z - mu) ** 2) / (2.0 * width ** 2)) for mu in centres]


@given(z=st.floats(-500.0, 500.0), centres=st.lists(st.floats(-300.0, 300.0), min_size=1, max_size=40),
       width=st.floats(0.05, 200.0))
def test_compiled_activations_match_subnetwork_and_the_formula(z, centres, width):
    centres = np.array(centres)
    out = np.full(centres.size + 1, np.nan)
    rbf_activations(z, centres, width, *uniform_spacing(centres, width), out)
    numpy_row = SubNetwork(centres, width).activations(z)
    assert numpy_row.shape == (1, centres.size + 1)
    formula = np.asarray(gaussians(z, centres, width), float)
    np.testing.assert_allclose(numpy_row[0], formula, rtol=1e-12, atol=1e-300)
    # the compiled kernel sets an activation below exp(-RBF_EXP_CUTOFF) to 0 (kernels/rbf.py)
    cut = np.concatenate([[False], (z - centres) ** 2 / (2 * width ** 2) > RBF_EXP_CUTOFF])
    np.testing.assert_allclose(out[~cut], formula[~cut], rtol=1e-12, atol=1e-300)
    assert np.all(out[cut] == 0.0) and np.all(formula[cut] <= math.exp(-RBF_EXP_CUTOFF) * (1 + 1e-12))


@given(z=st.lists(st.floats(-500.0, 500.0), min_size=1, max_size=20),
       centres=st.lists(st.floats(-300.0, 300.0), min_size=1, max_size=40), width=st.floats(0.05, 200.0))
def test_sparse_activations_are_the_compiled_steps(z, centres, width):
    """The offline fit's sparse matrix: the compiled step's activations, row by row, cutoff included."""
    centres = np.array(centres)
    sparse_rows = SubNetwork(centres, width).sparse_activations(z).toarray()
    assert sparse_rows.shape == (len(z), centres.size + 1)
    for zi, row in zip(z, sparse_rows):
        out = np.zeros(centres.size + 1)
        rbf_activations(zi, centres, width, 0.0, 0.0, out)         # one exp each: the formula with the cutoff
        np.testing.assert_allclose(row, out, rtol=1e-13, atol=0.0)


def test_activations_at_hand_points():
    # centres 0 and 2, width 1, z = 1: exp(-1/2) each; z = 0: 1 and exp(-2)
    out = np.zeros(3)
    assert uniform_spacing([0.0, 2.0], 1.0) == (2.0, math.exp(-4.0))
    rbf_activations(1.0, np.array([0.0, 2.0]), 1.0, 2.0, math.exp(-4.0), out)   # the recurrence
    np.testing.assert_allclose(out, [1.0, math.exp(-0.5), math.exp(-0.5)], rtol=1e-15)
    rbf_activations(1.0, np.array([0.0, 2.0]), 1.0, 0.0, 0.0, out)              # one exp each
    np.testing.assert_allclose(out, [1.0, math.exp(-0.5), math.exp(-0.5)], rtol=1e-15)
    np.testing.assert_allclose(SubNetwork([0.0, 2.0], 1.0).activations([0.0, 1.0]),
                               [[1.0, 1.0, math.exp(-2.0)], [1.0, math.exp(-0.5), math.exp(-0.5)]],
                               rtol=1e-15)


@given(lo=st.floats(-300.0, 300.0), span=st.floats(1.0, 400.0), L=st.integers(2, 160),
       width_per_spacing=st.floats(0.3, 4.0), where=st.floats(-0.3, 1.3))
def test_the_recurrence_on_a_uniform_grid_matches_the_formula(lo, span, L, width_per_spacing, where):
    """The grids the design lays out (:meth:`SubNetwork.covering`) take the recurrence: its
    active set is exactly the formula's (exponent above -RBF_EXP_CUTOFF, computed as the
    kernel does), its values agree with the formula to a relative 1e-13 (each step of the
    recurrence adds a rounding: not bit-identical) plus the formula's own sensitivity to the
    centres' last bit (the recurrence runs on the ideal grid ``mu_0 + j h``; linspace's
    centres sit ulps of ``|mu|`` off it: ``2 eps |z - mu_j| max|mu, z| / width^2`` relative,
    which only matters for grids far narrower than their distance from 0), and what it
    leaves is the formula's 0."""
    net = SubNetwork.covering(lo, lo + span, L, width_per_spacing)
    spacing, ratio = uniform_spacing(net.centres, net.width)
    assert spacing > 0.0 and ratio == math.exp(-spacing ** 2 / net.width ** 2)
    z = lo + where * span
    out = np.full(L + 1, np.nan)
    first, last = rbf_activations(z, net.centres, net.width, spacing, ratio, out)
    c = -0.5 / (net.width * net.width)
    d = z - net.centres
    active = c * d * d > -RBF_EXP_CUTOFF
    assert np.array_equal(np.flatnonzero(active), np.arange(first, last))
    formula = np.asarray(gaussians(z, net.centres, net.width), float)
    on = np.concatenate([[True], active])
    eps = np.finfo(float).eps
    sensitivity = 2 * eps * np.abs(d) * max(np.max(np.abs(net.centres)), abs(z)) / net.width ** 2
    rel = np.abs(out[1:][active] - formula[1:][active]) / formula[1:][active]
    assert out[0] == 1.0 and np.all(rel <= 1e-13 + sensitivity[active]), np.max(rel)
    assert np.all(out[~on] == 0.0) and np.all(formula[~on] <= math.exp(-RBF_EXP_CUTOFF) * (1 + 1e-12))


def test_a_grid_off_uniform_takes_one_exp_per_gaussian():
    mu = np.linspace(0.0, 10.0, 11)
    assert uniform_spacing(mu, 1.0)[0] == pytest.approx(1.0)
    mu[4] += 1e-9
    assert uniform_spacing(mu, 1.0) == (0.0, 0.0)
    assert uniform_spacing(mu[::-1], 1.0) == (0.0, 0.0)
    out = np.zeros(12)
    assert rbf_activations(4.3, mu, 1.0, 0.0, 0.0, out) == (0, 11)
    np.testing.assert_allclose(out, gaussians(4.3, mu, 1.0), rtol=1e-14)


@given(seed=st.integers(0, 2 ** 32 - 1), L=st.integers(2, 12))
def test_offline_fit_weights_are_what_the_controller_kernel_evaluates(seed, L):
    """W* and delta_eps come from the numpy networks; the compiled SMC step evaluates
    ``G_hat = sum_sub W_sub . sigma_sub(z_sub)`` with the compiled activations on the packed
    centres and widths.  Both must give the same G_hat for the same weights and inputs."""
    rng = np.random.default_rng(seed)
    nets = []
    for _ in range(4):
        lo = rng.uniform(-100, 100)
        nets.append(SubNetwork.covering(lo, lo + rng.uniform(1, 200), L, rng.uniform(0.5, 2.0)))
    nets = tuple(nets)
    z = [rng.uniform(*n.interval, 50) for n in nets]
    weights, residual = fit_offline(nets, z, rng.standard_normal(50))
    # the residual is the target minus the numpy networks' estimate
    target = residual + sum(n.activations(zi) @ w for n, zi, w in zip(nets, z, weights))
    gains = SMCGains(10.0, 0.0, 0.0, (0.0,) * 4, nets, gamma_bias=0.0, reference_inputs=True)
    linear = PrandtlIshlinskii([0.0], [1.0])
    W = np.stack([np.stack(weights), np.stack(weights)])            # both axes, shape (2, 4, L + 1)
    ctrl = SlidingModeController((linear, linear), (gains, gains), 1e-4, initial_weights=W)
    p, s = ctrl.setup()
    log = np.zeros(len(ctrl.log_names))
    v_out = np.zeros(2)
    k = 7
    zk = [zi[k] for zi in z]
    # reference inputs: m <- xdd_d, c <- xdot_d, k <- x_d; co <- the other axis' measurement
    ref = np.array([[zk[2], zk[1], zk[0]], [zk[2], zk[1], zk[0]]])
    ctrl.kernel(p, s, 0.0, np.array([zk[2], zk[3]]), ref, v_out, log)
    g_hat = log[list(ctrl.log_names).index("G_hat_x")]
    expected = sum(float(n.activations(zi)[0] @ w) for n, zi, w in zip(nets, zk, weights))
    # the kernel's activations come from a recurrence (relative ~1e-13 each, kernels/rbf.py):
    # the sum agrees to that relative to the size of its terms (the fit's weights cancel)
    terms = sum(float(n.activations(zi)[0] @ np.abs(w)) for n, zi, w in zip(nets, zk, weights))
    assert abs(g_hat - expected) <= 1e-12 * max(terms, 1.0)
    assert g_hat == pytest.approx(target[k] - residual[k], rel=1e-9, abs=1e-9)


# ================================================================ the linearised SMC loop
def controller_linear_part(lam, eta, K_I, tau, dt):
    """The SMC's linear part from its difference equations, as a state-space ``y -> c``
    (``u = -c``, negative feedback), states ``(y[k-1], xdot[k-1], I[k])``::

        xdot[k] = (1 - a) xdot[k-1] + (a / dt)(y[k] - y[k-1]),   a = dt / (tau + dt)
        S[k]    = xdot[k] + lambda y[k]                         (reference 0)
        c[k]    = eta S[k] + K_I dt I[k],   I[k+1] = I[k] + S[k]   (networks: one integrator)
    """
    a = dt / (tau + dt)
    A = np.array([[0.0, 0.0, 0.0],
                  [-a / dt, 1 - a, 0.0],
                  [-a / dt, 1 - a, 1.0]])
    B = np.array([[1.0], [a / dt], [a / dt + lam]])
    C = np.array([[-eta * a / dt, eta * (1 - a), K_I * dt]])
    D = np.array([[eta * (a / dt + lam)]])
    return control.ss(A, B, C, D, dt)


def independent_loop(stage, axis, lam, eta, K_I, tau, gain=1.0, delay=None):
    dt = stage.control_period_s
    d = stage.delay_samples if delay is None else delay
    plant = control.sample_system(gain * axis_model(stage, axis), dt, method="zoh")
    delay_tf = control.tf([1.0], np.r_[1.0, np.zeros(d)], dt)
    return controller_linear_part(lam, eta, K_I, tau, dt) * delay_tf * plant


@pytest.fixture(scope="module")
def stage():
    return p615_like()


def _design_point(stage):
    """A stable design point near what design_smc picks on the default stage (lambda = 0.1 w,
    w_S = 0.1 w) with a smaller K_I, stable for delays 0 to 3."""
    ax = stage.axes[0]
    w = ax.omega_rad_s
    return dict(w_rad_s=w, zeta=ax.damping_ratio, dt_s=stage.control_period_s,
                lam=0.1 * w, eta=0.1 / w, K_I=0.05, velocity_filter_s=0.5 * stage.control_period_s)


def _freq_response(sys, w):
    return np.array([complex(sys(np.exp(1j * wk * sys.dt))) for wk in w])


def _compare(L, ref, w):
    np.testing.assert_allclose(_freq_response(L, w), _freq_response(ref, w), rtol=1e-6)
    # smc_loop cancels common factors (minreal): each of its closed-loop poles is one of the
    # independent loop's, and the largest radius (what the design checks) is the same
    p, p_ref = control.poles(control.feedback(L, 1)), control.poles(control.feedback(ref, 1))
    assert np.max(np.min(np.abs(p[:, None] - p_ref[None, :]), axis=1)) < 1e-6
    assert np.max(np.abs(p)) == pytest.approx(np.max(np.abs(p_ref)), rel=1e-7)
    gm, pm, _, _ = control.margin(L)
    gm_r, pm_r, _, _ = control.margin(ref)
    # python-control reads the phase margin of loops of this order off a frequency grid
    # (its 'frd' fallback): the two agree to the grid's resolution, not to rounding
    assert gm == pytest.approx(gm_r, rel=1e-6) and pm == pytest.approx(pm_r, abs=0.05)
    return gm_r, pm_r


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_smc_loop_matches_the_loop_built_from_axis_model(stage, delay):
    import dataclasses
    st_d = dataclasses.replace(stage, delay_samples=delay)
    dp = _design_point(st_d)
    L = smc_design.smc_loop(dp["w_rad_s"], dp["zeta"], dp["dt_s"], delay, dp["lam"], dp["eta"], dp["K_I"],
                            dp["velocity_filter_s"], gain=1.3)
    ref = independent_loop(st_d, 0, dp["lam"], dp["eta"], dp["K_I"], dp["velocity_filter_s"], gain=1.3)
    w = np.geomspace(1.0, 0.99 * np.pi / dp["dt_s"], 400)
    _compare(L, ref, w)


def test_a_wrong_delay_is_told_apart(stage):
    dp = _design_point(stage)
    L = smc_design.smc_loop(dp["w_rad_s"], dp["zeta"], dp["dt_s"], stage.delay_samples, dp["lam"],
                            dp["eta"], dp["K_I"], dp["velocity_filter_s"])
    w = np.geomspace(1.0, 0.99 * np.pi / dp["dt_s"], 400)
    for wrong in (stage.delay_samples - 1, stage.delay_samples + 1):
        ref = independent_loop(stage, 0, dp["lam"], dp["eta"], dp["K_I"], dp["velocity_filter_s"],
                               delay=wrong)
        with pytest.raises(AssertionError):
            _compare(L, ref, w)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_design_search_loop_matches_the_independent_loop(stage, delay):
    """The polynomial loop the design search runs: the same frequency response, closed-loop
    pole radius and margins as the loop built from ``axis_model``."""
    import dataclasses
    st_d = dataclasses.replace(stage, delay_samples=delay)
    dp = _design_point(st_d)
    K_I = dp["K_I"]
    from piezodesign.controllers.robust import CornerAxis, loop_margins
    corner = CornerAxis("nominal", dp["w_rad_s"], dp["zeta"], 1.2, delay)
    fast = smc_design._FastLoop([corner], dp["dt_s"], dp["velocity_filter_s"])
    ref = independent_loop(st_d, 0, dp["lam"], dp["eta"], K_I, dp["velocity_filter_s"], gain=1.2)
    cn, cd = fast.controller(dp["lam"], dp["eta"], K_I)
    L = np.polyval(cn, fast.zw) / np.polyval(cd, fast.zw) * fast.P[0]
    np.testing.assert_allclose(L, _freq_response(ref, fast.w), rtol=1e-6)
    rho = fast.stable(dp["lam"], dp["eta"], K_I)
    rho_ref = float(np.max(np.abs(control.poles(control.feedback(ref, 1)))))
    assert rho == pytest.approx(rho_ref, rel=1e-6)
    assert rho_ref < 1.0 and fast.check(dp["lam"], dp["eta"], K_I, 0.0, 0.0, None)
    gm_dB, pm, ms = (float(x[0]) for x in fast.margins(dp["lam"], dp["eta"], K_I))
    exact = loop_margins(ref)
    # the search reads the margins off its grid, interpolated within a cell: they agree with
    # the exact margins to within what the loop's phase (at |L| = 1) and gain (at -180 deg)
    # change over that grid cell, and Ms to the grid's resolution
    L_ref = _freq_response(ref, fast.w)
    c = np.flatnonzero(np.diff(np.sign(np.abs(L_ref) - 1.0)) != 0)
    ph = np.degrees(np.unwrap(np.angle(L_ref)))
    assert pm == pytest.approx(exact.phase_margin_deg, abs=np.max(np.abs(ph[c + 1] - ph[c])) + 1e-3)
    k = np.flatnonzero(np.diff(np.floor((np.radians(ph) + np.pi) / (2 * np.pi))) != 0)
    mag_dB = 20 * np.log10(np.abs(L_ref))
    assert gm_dB == pytest.approx(exact.gain_margin_dB, abs=np.max(np.abs(mag_dB[k + 1] - mag_dB[k])) + 1e-3)
    assert ms == pytest.approx(exact.max_sensitivity, rel=1e-3) and ms <= exact.max_sensitivity * (1 + 1e-9)
    # python-control reads the same gain margin (for the longer delays it falls back to its
    # frequency-grid method, which agrees to about 1e-4 dB)
    gm_r, _, _, _ = control.margin(ref)
    assert exact.gain_margin_dB == pytest.approx(20 * np.log10(gm_r), abs=1e-3)
    # and with a wrong delay the independent loop is another loop
    wrong = independent_loop(st_d, 0, dp["lam"], dp["eta"], K_I, dp["velocity_filter_s"], gain=1.2,
                             delay=delay + 1)
    assert np.max(np.abs(L - _freq_response(wrong, fast.w)) / np.abs(L)) > 0.1

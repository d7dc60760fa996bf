"""Sliding-mode controllers: the closed loop (13), the network's role, the designed gains."""

import dataclasses

import numpy as np
import pytest
import scipy.signal

from piezodesign.errors import ConfigError, DesignError
from piezodesign.study.experiments import CONTROLLERS, TASKS, compare, controllers_of, design_study
from piezodesign.stage.plant import linear_part, p615_like
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.stage.simulate import circle, sine_with_y_drive, simulate
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.controllers.smc_design import OperatingSet, design_smc, paper_gains


def _nets():
    return (SubNetwork.covering(-50, 50), SubNetwork.covering(-50, 50),
            SubNetwork.covering(0, 110), SubNetwork.covering(0, 200))


# ---------------------------------------------------------------- Eq. (13)
def _model_based_run(coupling_sign):
    """Model-based SMC with exact parameters on a stage whose only unknown is P(t)."""
    st = p615_like()
    lin = tuple(dataclasses.replace(a, hysteresis=linear_part(a.hysteresis)) for a in st.axes)
    st = dataclasses.replace(st, axes=lin, perturbation_um=(0.3, 0.3), perturbation_freq_Hz=(3.0, 3.0))
    st = st.without("creep", "noise", "delay", "amplifier")
    ax = st.axes[0]
    w, z = ax.omega_rad_s, ax.damping_ratio
    c1, c2 = st.coupling[0]
    model = (1 / w ** 2, 2 * z / w, 1.0, coupling_sign * c1, coupling_sign * c2, st.travel_um)
    eta1, eta2, phi = 1e-4, 0.5, 0.5 / 1e-4          # linear inside the layer: eta = 2e-4 s
    g = SMCGains(300.0, eta1, eta2, (0, 0, 0, 0), _nets(), use_rbf=False, use_model=True,
                 model=model, boundary_layer_um_per_s=phi)
    c = SlidingModeController([a.hysteresis for a in st.axes], (g, g), st.control_period_s)
    r = simulate(st, c, sine_with_y_drive(), 1.0)
    return st, r, w, eta1 + eta2 / phi


def _predicted_S(st, r, w, eta):
    """Eq. (13) inside the boundary layer: (1/w^2) S' + eta S = P(t)."""
    P = st.perturbation_um[0] * np.sin(2 * np.pi * st.perturbation_freq_Hz[0] * r.t_s)
    sys = scipy.signal.lti([1.0], [1 / w ** 2, eta])
    _, S, _ = scipy.signal.lsim(sys, P, r.t_s)   # its transient lasts (1/w^2)/eta < 1 ms
    return S


def test_model_based_smc_with_exact_parameters_gives_closed_loop_13():
    st, r, w, eta = _model_based_run(+1.0)
    late = r.t_s > 0.3
    S = r.signal("S_x")[late]
    S_pred = _predicted_S(st, r, w, eta)[late]
    rel = np.sqrt(np.mean((S - S_pred) ** 2)) / np.sqrt(np.mean(S_pred ** 2))
    assert rel < 0.05, f"S deviates from Eq. (13) by {rel:.1%}"


def test_the_papers_coupling_sign_breaks_closed_loop_13():
    # the sign of the coupling in G: with +C_i (as printed in the paper) the coupling is doubled instead of cancelled
    st, r_ok, w, eta = _model_based_run(+1.0)
    _, r_bad, _, _ = _model_based_run(-1.0)
    late = r_ok.t_s > 0.3
    S_pred = _predicted_S(st, r_ok, w, eta)[late]
    dev_ok = np.sqrt(np.mean((r_ok.signal("S_x")[late] - S_pred) ** 2))
    dev_bad = np.sqrt(np.mean((r_bad.signal("S_x")[late] - S_pred) ** 2))
    assert dev_bad > 10 * dev_ok


# ---------------------------------------------------------------- the designed controller
@pytest.fixture(scope="module")
def study():
    return design_study(p615_like())


@pytest.fixture(scope="module")
def controllers(study):
    return controllers_of(study)


@pytest.fixture(scope="module")
def comparison(study):
    return compare(study)


@pytest.fixture(scope="module")
def runs(comparison):
    out = {}
    for (name, task), res in comparison.results.items():
        out[name, task] = res, {ax: m for c, t, ax, m in comparison.rows if (c, t) == (name, task)}
    return out


@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_designed_smc_rbf_meets_the_targets(runs, task):
    """Issue 9's targets on the default stage: at most 0.1 um RMS on every paper task, 0.05 V per period.

    Measured (x; circle x / y): sine 0.0355 um, multisine 0.0962 um, circle 0.0286 / 0.0289 um;
    largest step 0.0050, 0.0121, 0.0018 V.  The multisine met it once the velocity sub-network
    had 960 centres read through a low-pass on x_d' (120 each, no low-pass: 0.1165 um; 960 with
    no low-pass: 0.0961 um but the unseen 1 um step overshot 40 %: docs/method.md, 5).
    """
    _, m = runs["SMC+RBF", task]
    for axis, v in m.items():
        assert v["rms_um"] <= 0.1, f"{task} {axis}: RMS {v['rms_um']:.3f} um"
        assert v["max_dv_V"] <= 0.05, f"{task} {axis}: {v['max_dv_V']:.3f} V in one period"


@pytest.mark.slow
@pytest.mark.parametrize("task", list(TASKS))
def test_the_network_matters(runs, task):
    # Fig. 11 vs Fig. 12: the same SMC without the network
    with_net = runs["SMC+RBF", task][1]["x"]["rms_um"]
    without = runs["SMC alone", task][1]["x"]["rms_um"]
    assert without >= 5 * with_net


@pytest.mark.slow
def test_the_papers_gains_as_written_do_not_transfer(runs):
    # Table 1 is in the internal units of the authors' dSPACE model; on this stage the loop goes unstable
    r, m = runs["SMC+RBF paper gains", "sine_y_driven"]
    assert m["x"]["rms_um"] > 10.0
    assert np.max(np.abs(r.v_cmd_V[:, 0])) > 1e3     # the command runs away; the amplifier clips


@pytest.mark.slow
def test_comparison_table_of_every_controller_on_every_task(comparison, tmp_path):
    # Section 4.2: PD / PI / SMC+RBF with inverse feedforward, on every task
    text = comparison.table()
    (tmp_path / "comparison.txt").write_text(text)
    for name in CONTROLLERS:
        for task in TASKS:
            assert f"{name:22s} {task:14s}" in text
    assert len(comparison.rows) == len(CONTROLLERS) * (1 + 1 + 2)   # the circle has both axes
    for c, t, ax, m in comparison.rows:
        assert all(np.isfinite(v) for v in m.values()), (c, t, ax)
    # the PD leaves the stiffness-limited error the paper describes (Fig. 16); PI does better
    for task in TASKS:
        assert comparison.metric("PD", task) > 3 * comparison.metric("PI", task)


@pytest.mark.slow
def test_the_control_input_stays_bounded_on_the_multisine(runs, study):
    # Fig. 14: the voltage stays within the amplifier range without clipping
    r, _ = runs["SMC+RBF", "multisine"]
    st = study.stage
    assert st.v_min_V < r.v_cmd_V[:, 0].min() and r.v_cmd_V[:, 0].max() < st.v_max_V


def test_weights_start_at_zero_and_adapt(study):
    st = study.stage
    g = tuple(a.smc.gains for a in study.axes)
    c = SlidingModeController(study.models, g, st.control_period_s)
    r = simulate(st, c, sine_with_y_drive(), 0.2)
    W = r.signal("W_norm_x")            # logged after each period's update
    assert W[-1] > 1.0
    assert W[0] < 0.01 * W[-1]
    w0 = c.weights(c.setup((40.0, 0.0))[1], 0)
    assert [w.size for w in w0] == [n + 1 for n in g[0].n_centres] and all(np.all(w == 0) for w in w0)


def test_the_coupling_network_reads_the_other_axis_through_a_low_pass(study):
    # fed the raw measurement, the coupling sub-network put an open-loop axis' ringing into the other
    # axis' command (fast_light_50k: 11.9 um RMS); it reads the comparators' low-pass, below every resonance
    from piezodesign.controllers.resonance import COUPLING_FILTER_FRACTION
    corners = [c for a in study.axes for c, _ in a.smc.corner_margins.corners]
    f_low_Hz = min(c.w_rad_s for c in corners) / (2 * np.pi)
    for a in study.axes:
        f = a.smc.gains.coupling_filter
        assert f is not None and f.kind == "lowpass"
        assert f.freq_Hz == pytest.approx(COUPLING_FILTER_FRACTION * f_low_Hz)
        assert "coupling_filter" in a.smc.mapping


def test_the_coupling_filter_is_what_the_coupling_network_reads():
    # the kernel: a step of the other axis reaches the coupling sub-network's estimate through the
    # low-pass (slowly), and at once without it
    from piezodesign.controllers.resonance import ResonanceFilter
    st = p615_like().without("noise", "creep", "perturbation", "delay")
    nets = _nets()
    W = np.zeros((2, 4, nets[0].centres.size + 1))
    W[:, 3, 1:] = np.linspace(0.0, 1.0, nets[0].centres.size)     # G_co rises with the other axis
    out = {}
    for label, cf in (("raw", None), ("filtered", ResonanceFilter("lowpass", 50.0))):
        g = SMCGains(300.0, 1e-5, 0.0, (0, 0, 0, 0), nets, gamma_bias=0.0, coupling_filter=cf)
        c = SlidingModeController([a.hysteresis for a in st.axes], (g, g), st.control_period_s,
                                  initial_weights=W)
        p, s = c.setup((40.0, 40.0))
        ref = np.array([[40.0, 0.0, 0.0], [40.0, 0.0, 0.0]])
        v, log = np.zeros(2), np.zeros(12)
        g_hat = []
        for k in range(40):
            c.kernel(p, s, k * st.control_period_s, np.array([40.0, 40.0 if k < 5 else 140.0]), ref, v, log)
            g_hat.append(log[4])
        out[label] = np.array(g_hat)
    jump = out["raw"][-1] - out["raw"][4]
    assert abs(jump) > 0.1
    assert out["raw"][5] - out["raw"][4] == pytest.approx(jump)       # raw: all of it in one period
    assert abs(out["filtered"][5] - out["filtered"][4]) < 0.01 * abs(jump)   # filtered: a little
    assert abs(out["filtered"][-1] - out["filtered"][4]) < abs(jump)


# ---------------------------------------------------------------- design procedure and bad input
def test_design_meets_its_margins_on_the_python_control_loop(study):
    for a in study.axes:
        d = a.smc
        assert d.gain_margin_dB >= 6.0 - 0.05
        assert d.phase_margin_deg >= 30.0 - 0.5
        assert d.max_pole_radius < 1.0
        assert set(d.mapping) >= {"lambda_per_s", "eta1_s", "eta2_um", "K", "gamma_bias"}


def test_a_design_the_plant_cannot_meet_raises():
    op = OperatingSet(((-1, 1), (-1, 1), (0, 1), (0, 1)))
    with pytest.raises(DesignError, match="gain margin"):
        design_smc(2 * np.pi * 450, 0.05, 1e-4, 1, op, 1.0, gm_min_dB=60.0)


@pytest.mark.parametrize("field,value,match", [
    ("lambda_per_s", -1.0, "lambda_per_s must not be negative"),
    ("eta1_s", float("nan"), "eta1_s must be finite"),
    ("eta2_um", "1", "eta2_um must be a number"),
    ("K", (1.0, 2.0), "K must be four"),
    ("w_max_um", 0.0, "w_max_um must be positive"),
    ("w_radius_um", -1.0, "w_radius_um must be positive"),
    ("model", (1.0,), "model must be six"),
    ("boundary_layer_um_per_s", True, "must be a number"),
])
def test_bad_gains_are_rejected(field, value, match):
    kw = dict(lambda_per_s=300.0, eta1_s=1e-4, eta2_um=1.0, K=(0, 0, 0, 0), nets=_nets())
    kw[field] = value
    with pytest.raises(ConfigError, match=match):
        SMCGains(**kw)


def test_paper_gains_are_table_1():
    g = paper_gains(_nets())
    assert (g.lambda_per_s, g.eta1_s, g.eta2_um, g.K) == (300.0, 200.0, 20.0, (100.0, 500.0, 2000.0, 500.0))
    assert g.boundary_layer_um_per_s == 0.0 and g.velocity_filter_s == 0.0
    np.testing.assert_array_equal(g.gamma("k"), np.r_[1.0, np.full(30, 2000.0)])


def test_controller_rejects_mismatched_inputs(study):
    g = study.axes[0].smc.gains
    with pytest.raises(ConfigError, match="two SMCGains"):
        SlidingModeController(study.models, (g,), 1e-4)
    with pytest.raises(ConfigError, match="initial_weights"):
        SlidingModeController(study.models, (g, g), 1e-4, initial_weights=np.zeros((2, 4, 3)))


# ---------------------------------------------------------------- bounded adaptation (docs/method.md 4.3)
def test_leakage_pulls_the_weights_toward_W_star_not_zero():
    # measurement on the reference and at rest: S = 0, so only the leak moves the weights:
    # W - W* = (1 - dt K sigma_mod)^n (W0 - W*) for each Gaussian's weight; the biases do not leak
    from piezodesign.kernels.smc import smc_step
    st = p615_like()
    nets = (SubNetwork.covering(-50, 50, 30), SubNetwork.covering(-50, 50, 45),    # a count each
            SubNetwork.covering(0, 110, 20), SubNetwork.covering(0, 200, 35))
    g = SMCGains(300.0, 1e-4, 1.0, (0.01, 0.02, 0.03, 0.0), nets, gamma_bias=0.05, sigma_mod_per_s=2.0)
    L = g.n_centres
    assert L == (30, 45, 20, 35)
    rng = np.random.default_rng(1)
    w_star = [[rng.normal(0.0, 3.0, n + 1) for n in L] for _ in range(2)]
    w0 = [[w + rng.normal(0.0, 1.0, w.size) for w in axis] for axis in w_star]
    c = SlidingModeController([a.hysteresis for a in st.axes], (g, g), st.control_period_s,
                              initial_weights=w0, reference_weights=w_star)
    p, s = c.setup((40.0, 40.0))
    y, ref, v, log = np.array([40.0, 40.0]), np.zeros((2, 3)), np.zeros(2), np.zeros(len(c.log_names))
    ref[:, 0] = 40.0
    n = 2000
    for k in range(n):
        smc_step(p, s, k * c.dt_s, y, ref, v, log)
    for i in range(2):
        W = c.weights(s, i)
        for k, sub in enumerate(("m", "c", "k", "co")):
            gam = g.gamma(sub)
            gam[0] = 0.0
            expect = w_star[i][k] + (1.0 - c.dt_s * gam * g.sigma_mod_per_s) ** n * (w0[i][k] - w_star[i][k])
            np.testing.assert_allclose(W[k], expect, rtol=1e-10, atol=1e-12)
        assert log[10 + i] == pytest.approx(np.linalg.norm(np.concatenate(W) - np.concatenate(w_star[i])), rel=1e-12)


def test_projection_keeps_the_weights_in_their_ball(study):
    # a ball small enough to bind: every logged distance from W* is within it, and the same
    # run without the ball leaves it (so the projection is what keeps the weights in)
    from piezodesign.study.registry import smc_rbf
    r_ball = 0.5
    dist = {}
    for radius in (r_ball, float("inf")):
        c = smc_rbf(study)
        c.gains = tuple(g.with_options(w_radius_um=radius, sigma_mod_per_s=0.0) for g in c.gains)
        r = simulate(study.stage, c, circle(), 2.0)
        dist[radius] = np.stack([r.signal("W_dist_x"), r.signal("W_dist_y")], axis=1)
    assert np.all(dist[r_ball] <= r_ball * (1 + 1e-12))
    assert dist[r_ball].max() > 0.999 * r_ball
    assert dist[float("inf")].max() > 2 * r_ball


def test_the_designed_weight_set_is_stated(study):
    for a in study.axes:
        g = a.smc.gains
        assert 0 < g.w_radius_um < float("inf") and g.sigma_mod_per_s > 0
        # room for the biases to shift the estimate by the travel (the networks must hold any position)
        assert g.w_radius_um >= study.stage.travel_um / 2
        assert "w_radius_um" in a.smc.mapping and "sigma_mod_per_s" in a.smc.mapping
        # the leak's fastest corner is LEAK_CORNER_RAD_S
        from piezodesign.controllers.smc_design import LEAK_CORNER_RAD_S
        assert max(g.K) * g.sigma_mod_per_s == pytest.approx(LEAK_CORNER_RAD_S)


@pytest.mark.slow
def test_ten_minutes_of_the_circle_hold_their_accuracy(study):
    # Ask 6 of issue 9: 10 simulated minutes of the circle (6 M periods at 10 kHz), weights
    # starting at W*: the RMS of the last minute within 1.2x that of the second minute, and
    # the weights within their ball around W* on every period
    c = controllers_of(study, ["SMC+RBF"])["SMC+RBF"]
    r = simulate(study.stage, c, circle(), 600.0)
    e = r.error_um
    minute2 = (r.t_s >= 60.0) & (r.t_s < 120.0)
    last = r.t_s >= 540.0
    for i, a in enumerate("xy"):
        rms2 = np.sqrt(np.mean(e[minute2, i] ** 2))
        rms_last = np.sqrt(np.mean(e[last, i] ** 2))
        assert rms_last <= 1.2 * rms2, f"{a}: last minute {rms_last:.4g} um against {rms2:.4g} um in minute 2"
        radius = c.gains[i].w_radius_um
        dist = r.signal(f"W_dist_{a}")
        assert np.all(dist <= radius * (1 + 1e-12)), f"{a}: weights {dist.max():.4g} um from W*, ball {radius:.4g}"


# ---------------------------------------------------------------- where the networks are fitted
@pytest.mark.parametrize("width_per_spacing", [1.0, 1.5, 2.0])
def test_sum_sigma2_is_the_interior_mean_of_the_squared_activations(width_per_spacing):
    # the lumped integral gain K_I of the design and of the checks counts sum_l sigma_l^2 of the actual width
    net = SubNetwork.covering(0.0, 100.0, 41, width_per_spacing)
    z = np.linspace(30.0, 70.0, 4001)                 # away from the ends
    numeric = float(np.mean(np.sum(net.activations(z)[:, 1:] ** 2, axis=1)))
    assert net.sum_sigma2 == pytest.approx(numeric, rel=1e-3)
    from piezodesign.controllers.smc_design import lumped_integral_gain
    g = SMCGains(100.0, 1e-4, 1.0, (1.0, 2.0, 3.0, 0.0), (net,) * 4, gamma_bias=5.0)
    assert lumped_integral_gain(g) == pytest.approx(20.0 + 6.0 * numeric, rel=1e-3)


def test_the_position_network_covers_the_usable_travel(study):
    # centres over the paper's references alone (1-107 um of 413 um) left mid-travel unfitted
    from piezodesign.study.unseen import usable_range_um
    lo, hi = usable_range_um(study)
    for a in study.axes:
        for sub in (2, 3):                            # own position, other axis' position
            c0, c1 = a.smc.gains.nets[sub].interval
            assert c0 <= lo and c1 >= hi, (sub, (c0, c1), (lo, hi))


@pytest.fixture(scope="module")
def unseen_runs(study):
    """SMC+RBF and PI on study.unseen's random reference about mid-travel and about the paper's
    references (the same draw), and SMC+RBF on a 1 um step at mid-travel."""
    from piezodesign.study import registry, unseen
    lo, hi = unseen.usable_range_um(study)
    op, centre = 0.5 * (lo + hi), unseen.design_centre_um(study)
    rms = min(unseen.RANDOM_RMS_FRACTION * (hi - lo), 0.25 * min(centre - lo, hi - centre))
    f_n = min(a.dynamics.natural_freq_Hz for a in study.axes)
    out = {}
    for where, c in (("mid", op), ("centre", centre)):
        ref = unseen.random_reference((c, c), rms, unseen.RANDOM_BAND_FRACTION * f_n, 700)
        for label in ("SMC+RBF", "PI"):
            res = simulate(study.stage, registry.build(study, [label])[label], ref, unseen.RANDOM_DURATION_S)
            out[where, label] = res.metrics(unseen.RANDOM_SETTLE_S)
    step = unseen.smooth_step((op, op), 0, 1.0, unseen.STEP_T0_S, 1.0 / f_n)
    res = simulate(study.stage, registry.build(study, ["SMC+RBF"])["SMC+RBF"], step, unseen.STEP_DURATION_S)
    out["step"] = res, op
    return out


@pytest.mark.slow
@pytest.mark.parametrize("axis", ["x", "y"])
def test_smc_rbf_tracks_a_random_reference_at_mid_travel(unseen_runs, axis):
    # measured (default stage, um RMS): mid-travel 1.17 / 1.27 (x / y), about the references 1.03 / 0.99,
    # PI at mid-travel 1.36 / 1.42; with the networks fitted over the references only, mid-travel was
    # 6.74 / 6.49 (6.4x the same draw about the references, 4.9x PI)
    mid = unseen_runs["mid", "SMC+RBF"][axis]["rms_um"]
    assert mid <= 1.5 * unseen_runs["centre", "SMC+RBF"][axis]["rms_um"]
    assert mid <= 2.0 * unseen_runs["mid", "PI"][axis]["rms_um"]     # loose: the PI comparator may improve


@pytest.mark.slow
def test_smc_rbf_takes_a_1um_step_at_mid_travel(unseen_runs):
    # measured: the response moves 1.11 um peak to peak from the step's start, the step's own levels
    # within 0.02 um; fitted over the references only it swung 74 um
    from piezodesign.study.unseen import STEP_T0_S, step_levels
    res, op = unseen_runs["step"]
    x = res.x_um[:, 0]
    x0, x1 = step_levels(res.t_s, x, STEP_T0_S)
    assert abs(x0 - (op - 0.5)) < 0.1 and abs(x1 - (op + 0.5)) < 0.1
    assert np.ptp(x[res.t_s >= STEP_T0_S]) < 1.5


@pytest.mark.slow
def test_the_velocity_input_low_pass_keeps_the_small_step_as_smooth_as_the_coarse_network(study, unseen_runs):
    """The 960 velocity Gaussians hold their share of a standstill correction at velocity 0; the 1 um
    step's x_d' (about 830 um/s for 2 ms) leaves them unless their input is low-passed.

    Measured (default stage, x): with the designed low-pass (51 Hz) overshoot 11.2 %, largest step
    0.0420 V after the step's start; without it 40.1 % and 0.0848 V; 120 velocity Gaussians, no
    low-pass: 12.9 % and 0.0423 V (docs/method.md, 5).
    """
    from piezodesign.study import registry
    from piezodesign.study.unseen import STEP_T0_S, smooth_step, step_levels, step_metrics, STEP_DURATION_S
    assert study.axes[0].smc.gains.velocity_input_filter is not None

    def overshoot_and_dv(res):
        x = res.x_um[:, 0]
        x0, x1 = step_levels(res.t_s, x, STEP_T0_S)
        return step_metrics(res.t_s, x, x0, x1, STEP_T0_S).overshoot_pct, res.metrics(STEP_T0_S)["x"]["max_dv_V"]

    res, op = unseen_runs["step"]
    with_lp = overshoot_and_dv(res)
    raw = dataclasses.replace(study, axes=tuple(dataclasses.replace(a, smc=dataclasses.replace(
        a.smc, gains=a.smc.gains.with_options(velocity_input_filter=None))) for a in study.axes))
    f_n = min(a.dynamics.natural_freq_Hz for a in study.axes)
    step = smooth_step((op, op), 0, 1.0, STEP_T0_S, 1.0 / f_n)
    without = overshoot_and_dv(simulate(raw.stage, registry.build(raw, ["SMC+RBF"])["SMC+RBF"], step, STEP_DURATION_S))
    assert with_lp[0] <= 13.0 and with_lp[1] <= 0.045, with_lp
    assert without[0] >= 2 * with_lp[0], (with_lp, without)

"""The certificate of the sampled law: it holds and is informative on the default stage, each of its
conditions can fail (and the simulation shows why), any gains are certified with their own margins,
and the design reads the stage only through the records it runs on it."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from piezodesign.cli import main
from piezodesign.controllers.certificate import layer_from_error_spec
from piezodesign.controllers.stability import PerturbationBound
from piezodesign.io.files import dumps_json
from piezodesign.stage.plant import p615_like
from piezodesign.study.certify import with_gains
from piezodesign.study.experiments import TASKS, design_study, validate_study
from piezodesign.testing import HiddenStage

DEFAULT = Path(__file__).resolve().parents[1] / "reports" / "p615_default.toml"


@pytest.fixture(scope="module")
def study():
    return design_study(p615_like())


@pytest.fixture(scope="module")
def validation(study):
    return validate_study(study, "circle", list(TASKS))


def _entries(v):
    return [(t, n, e) for t, per in v.certificate.items() for n, e in per.items()]


@pytest.mark.slow
def test_certificate_holds_and_is_informative_on_every_default_task(validation, study):
    travel = study.stage.travel_um
    entries = _entries(validation)
    assert {t for t, _, _ in entries} == set(TASKS) and len(entries) == 4        # circle has X and Y
    for t, n, e in entries:
        print(f"{t} {n}: bound {e['error_bound_um']:.4g} um, measured {e['measured_max_error_um']:.4g} um,"
              f" ratio {e['bound_over_measured']:.2f}, |S| band {e['s_bound_um_per_s']:.4g} vs"
              f" {e['measured_max_s_um_per_s']:.4g}, judged {e['n_judged']}")
        assert e["n_judged"] > 100000
        assert e["measured_max_error_um"] <= e["error_bound_um"] <= 10 * e["measured_max_error_um"], (t, n)
        assert e["measured_max_s_um_per_s"] <= e["s_bound_um_per_s"]
        assert e["p_observed_um"] <= e["p_estimated_um"] and e["delta_eps_observed_um"] <= e["delta_eps_estimated_um"]
    # under 1 % of the travel on every task: with the resonance filter on S the multisine's bound is too
    for t, n, e in entries:
        assert e["error_bound_um"] < 0.01 * travel, (t, n)
    dumps_json(validation.to_dict())                               # strict JSON: every figure finite
    # the scenarios leave the band (the Lyapunov and band checks judge samples there); the band check holds
    # and is informative: |S| comes within 4x of what the certified loop allows
    for sc, per in validation.scenarios.items():
        for n, e in per.items():
            print(f"{sc} {n}: max |S| {e['max_s_um_per_s']:.4g} vs band {e['s_bound_um_per_s']:.4g},"
                  f" {e['band']['n_judged']} judged, |S| at {e['band']['s_over_allowed']:.3f},"
                  f" |e| at {e['band']['e_over_allowed']:.3f} of the allowed; Lyapunov {e['lyapunov']['n_judged']} judged")
            assert e["max_s_um_per_s"] > 10 * e["s_bound_um_per_s"] and e["n_outside_band"] > 100
            assert e["band"]["n_judged"] > 1000 and e["band"]["ok"] is True and 0.25 < e["band"]["s_over_allowed"] <= 1.0
            # the sampled loop's Lyapunov function, x read from the run: it falls outside its level set over the
            # horizon on every judged sample, and the level set's |e| bound lies beside the l1 bound (looser)
            ly = e["lyapunov"]
            print(f"  Lyapunov: {ly['n_judged']} judged, V_k+N/V_k up to {ly['max_ratio']:.3f}, level {ly['level']:.4g},"
                  f" |e| on the set {ly['error_bound_um']:.3g} um; one-period rises {ly['n_step_increasing']}")
            assert ly["n_judged"] > 100 and ly["ok"] is True and ly["max_ratio"] < 0.9
            assert ly["error_bound_um"] >= e["error_bound_um"]
    assert all(v["ok"] is True for v in validation.lyapunov_verdicts().values())


@pytest.mark.slow
def test_the_design_reads_only_what_it_measures_on_a_hidden_stage(study):
    hidden = HiddenStage(p615_like())
    with pytest.raises(AssertionError, match="hidden stage parameter 'noise_rms_um'"):
        hidden.noise_rms_um
    with pytest.raises(AssertionError, match="hidden axis parameter 'hysteresis'"):
        hidden.axes[0].hysteresis
    d = design_study(hidden)               # every hidden read raises: the design runs on records alone
    for a, b in zip(d.axes, study.axes):
        assert a.smc.gains.eta2_um == b.smc.gains.eta2_um and a.smc.gains.K == b.smc.gains.K
        assert a.bound.perturbation == b.bound.perturbation


def _violate(study, **kw):
    return with_gains(study, [a.smc.gains.with_options(**kw) for a in study.axes])


def _failed(v):
    return sorted({f.split(": ", 1)[1] for _, _, e in _entries(v) for f in e["failed"]})


@pytest.mark.slow
def test_unstable_sampled_loop_fails_and_the_run_oscillates_at_the_amplifier_limits(study, validation):
    # the resonance filter on S rolls the loop off: eta1 x 100 is still stable (below the margins), x 300 is not
    v = validate_study(_violate(study, eta1_s=300 * study.axes[0].smc.gains.eta1_s), "circle", ["circle"])
    assert v.ok is False
    for n, e in v.scenarios["disturbance_step"].items():       # the same input step: the error grows far past it
        designed = validation.scenarios["disturbance_step"][n]["max_error_um"]
        assert e["band"]["ok"] is False
        assert e["diverged"] is not None or e["max_error_um"] > 5 * designed
    f = _failed(v)
    assert "sampled loop poles, max |z|" in f and "measured error within the bound" in f
    for per in v.scenarios.values():                            # an unstable loop has no Lyapunov function
        for e in per.values():
            assert e["lyapunov"]["ok"] is False
    for n, e in v.certificate["circle"].items():
        assert e["error_bound_um"] is None and e["s_bound_um_per_s"] is None     # no bound for an unstable loop
        assert "unstable" in e["bound_reason"] and e["bound_over_measured"] is None
        designed = validation.certificate["circle"][n]["error_bound_um"]
        assert e["measured_max_error_um"] > 10 * designed            # the consequence: it oscillates
    doc = json.loads(dumps_json(v.to_dict()))                        # strict JSON: null, never Infinity
    for n in "xy":
        assert doc["certificate"][n]["error_bound_um"] is None and doc["certificate"][n]["ok"] is False


@pytest.mark.slow
def test_thin_layer_fails_the_band_condition_and_the_run_leaves_the_band(study):
    g = study.axes[0].smc.gains
    eta2 = g.eta1_s * 50.0                      # keeps eta = eta1 + eta2 / phi as designed
    v = validate_study(_violate(study, boundary_layer_um_per_s=50.0, eta2_um=eta2), "circle", ["circle"],
                       scenarios=False)
    assert v.ok is False
    f = _failed(v)
    assert "band inside the layer: s_bound < phi (um/s)" in f
    assert "reaching: eta2 > |P| + delta_eps (um)" in f
    # the consequence: |S| leaves the layer on the task, so the linear bound's premise is gone
    for n, e in v.certificate["circle"].items():
        assert e["measured_max_s_um_per_s"] > 2 * 50.0


@pytest.mark.slow
def test_projection_without_room_fails_and_the_error_exceeds_the_bound(study):
    v = validate_study(_violate(study, w_max_um=1.0), "circle", ["circle"])
    f = _failed(v)
    assert "projection leaves room: needed input < 4 w_max (um)" in f
    assert "measured error within the bound" in f
    # the consequence: the biases cannot carry the input; the error exceeds the bound many times over
    # on the task, and the disturbance step is not rejected (|e| past what the certified loop allows)
    for n, e in v.certificate["circle"].items():
        assert e["measured_max_error_um"] > 10 * e["error_bound_um"]
    for n, e in v.scenarios["disturbance_step"].items():
        assert e["band"]["ok"] is False and e["band"]["e_over_allowed"] > 10


@pytest.mark.slow
def test_margins_are_recomputed_for_overridden_gains_and_fail_below_the_spec(study):
    g = study.axes[0].smc.gains
    hot = _violate(study, eta1_s=100 * g.eta1_s)      # stable, its gain margin below the 6 dB specified
    assert hot.axes[0].smc.phase_margin_deg != study.axes[0].smc.phase_margin_deg
    v = validate_study(hot, "circle", ["circle"], scenarios=False)
    f = _failed(v)
    assert "phase margin (deg)" in f or "gain margin (dB)" in f or "sampled loop poles, max |z|" in f
    # the consequence: too little margin for the true stage; the error exceeds the recomputed bound
    for n, e in v.certificate["circle"].items():
        assert e["error_bound_um"] is not None and e["measured_max_error_um"] > 10 * e["error_bound_um"]


@pytest.mark.slow
def test_observed_perturbation_above_the_estimate_fails(study):
    axes = tuple(dataclasses.replace(a, bound=dataclasses.replace(a.bound, perturbation=PerturbationBound(0.1, 0.0, 0.0)))
                 for a in study.axes)
    v = validate_study(dataclasses.replace(study, axes=axes), "circle", ["circle"], scenarios=False)
    assert v.ok is False and "observed |P| within the estimate" in _failed(v)
    for n, e in v.certificate["circle"].items():        # the simulation sees the |P| the estimate left out
        assert e["p_observed_um"] > 10 * e["p_estimated_um"]


@pytest.mark.slow
def test_a_tight_error_spec_fails_and_the_measured_error_exceeds_it(study):
    v = validate_study(dataclasses.replace(study, spec=dataclasses.replace(study.spec, error_spec_um=0.05)),
                       "circle", ["circle"], scenarios=False)
    assert "error bound within the specification (um)" in _failed(v)
    assert all(e["measured_max_error_um"] > 0.05 for _, _, e in _entries(v))


def test_layer_from_error_spec_says_when_the_loop_does_not_allow_it():
    phi, eta2, why = layer_from_error_spec(4.2, lambda_per_s=283.0, eta_s=1.77e-4, eta2_min_um=20.0, eta1_s=8.8e-5)
    assert phi is None and eta2 is None and "not allowed" in why and "smallest error specification" in why
    phi, eta2, why = layer_from_error_spec(2000.0, lambda_per_s=283.0, eta_s=1.77e-4, eta2_min_um=20.0, eta1_s=8.8e-5)
    assert phi == pytest.approx(283.0 * 2000.0) and eta2 >= 20.0


@pytest.mark.slow
def test_validate_json_carries_the_certificate_and_a_controller_file(tmp_path, capsys):
    out = tmp_path / "design"
    assert main(["design", str(DEFAULT), "--out", str(out)]) == 0
    art = next(p for p in out.iterdir() if p.name.startswith("smc") and p.suffix == ".json")
    capsys.readouterr()
    code = main(["validate", str(DEFAULT), "--controller-file", str(art), "--task", "circle", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == (0 if doc["ok"] is True else 1)
    for axis in "xy":
        c = doc["certificate"][axis]
        for key in ("error_bound_um", "s_bound_um_per_s", "measured_max_error_um", "n_judged", "p_estimated_um",
                    "p_observed_um", "delta_eps_estimated_um", "delta_eps_observed_um", "ok"):
            assert key in c, key
        assert c["measured_max_error_um"] <= c["error_bound_um"]


def test_design_smc_takes_phi_from_the_error_spec_where_the_loop_allows_it_and_says_why_not():
    from piezodesign.controllers.smc_design import OperatingSet, design_smc
    w = 2 * 3.141592653589793 * 450.0
    op = OperatingSet(((-2e4, 2e4), (-400.0, 400.0), (-10.0, 110.0), (-10.0, 110.0)))
    kw = dict(n_centres=10, uncertainty=None)
    tight = design_smc(w, 0.05, 1e-4, 1, op, 20.0, error_spec_um=4.2, **kw)
    assert tight.layer["source"] == "designed" and "not allowed" in tight.layer["reason"]
    g = tight.gains
    assert g.boundary_layer_um_per_s == pytest.approx(2 * g.eta2_um / (g.eta1_s * 2))     # phi = 2 eta2 / eta
    assert tight.layer["phi_over_lambda_um"] == pytest.approx(g.boundary_layer_um_per_s / g.lambda_per_s)
    smallest = tight.layer["smallest_error_spec_um"]
    assert smallest > 4.2 and "smallest error specification it allows" in tight.mapping["boundary_layer_um_per_s"]
    wide = design_smc(w, 0.05, 1e-4, 1, op, 20.0, error_spec_um=1.5 * smallest, **kw)
    gw = wide.gains
    assert wide.layer["source"] == "error specification"
    assert gw.boundary_layer_um_per_s == pytest.approx(gw.lambda_per_s * 1.5 * smallest)
    assert gw.eta2_um >= 20.0                                       # the reaching condition kept
    # the linear reaching gain the loop was designed for is kept: eta1 + eta2 / phi unchanged
    assert gw.eta1_s + gw.eta2_um / gw.boundary_layer_um_per_s == pytest.approx(g.eta1_s + g.eta2_um / g.boundary_layer_um_per_s)
    assert (gw.lambda_per_s, gw.K) == (g.lambda_per_s, g.K)


def _with_gains_fast(study, **kw):
    """The study running other gains, for a simulation only (no margins recomputed)."""
    axes = tuple(dataclasses.replace(a, smc=dataclasses.replace(a.smc, gains=a.smc.gains.with_options(**kw)))
                 for a in study.axes)
    return dataclasses.replace(study, axes=axes)


@pytest.mark.slow
def test_a_loop_without_margin_fails_the_lyapunov_check_and_the_reaching_run_does_not_settle(study):
    from piezodesign.study.experiments import controllers_of
    from piezodesign.study.scenarios import SCENARIOS, scenario_band, run_scenario
    from piezodesign.testing import assert_lyapunov_decreasing
    # eta1 x 100: the certified sampled loop is still stable (max |z| 0.993, so V = x' P x exists) but below
    # the margin specification; on the stage V does not fall as the certified loop's does
    hot = with_gains(study, [a.smc.gains.with_options(eta1_s=100 * a.smc.gains.eta1_s) for a in study.axes])
    reach = SCENARIOS[0]
    out = run_scenario(hot, controllers_of(hot, ["SMC+RBF"])["SMC+RBF"], reach, seed=study.spec.seed)
    for i, (n, e) in enumerate(out.items()):
        ly = e["lyapunov"]
        assert ly["reason"] is None and ly["ok"] is False
        assert ly["n_increasing"] > 100 and ly["max_ratio"] > 1.0
        assert any("Lyapunov function rises" in f for f in e["failed"])
    # the consequence: the stage does not settle on the held reference; it keeps swinging tens of um about it
    # (the designed law settles within nm there)
    from piezodesign.stage.simulate import simulate
    from piezodesign.study.scenarios import _hold_reference, HOLD_FRACTION

    def reach_run(s):
        return simulate(s.stage, controllers_of(s, ["SMC+RBF"])["SMC+RBF"],
                        _hold_reference([HOLD_FRACTION * s.stage.travel_um] * 2), reach.duration_s,
                        seed=study.spec.seed, start="rest")
    res, ref = reach_run(hot), reach_run(study)
    late = res.t_s > 0.2
    for i in range(2):
        assert np.max(np.abs(res.error_um[late, i])) > 10.0 > 0.01 > np.max(np.abs(ref.error_um[late, i]))
    # the pytest helper fails on the same run, and passes on the designed one
    a = hot.axes[0]
    p = scenario_band(hot, 0).parts
    with pytest.raises(AssertionError, match="V rose over 50 periods on"):
        assert_lyapunov_decreasing(res, 0, gains=a.smc.gains, w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz,
                                   zeta=a.dynamics.damping_ratio, delay_samples=hot.stage.delay_samples,
                                   dw_um=p["dw_per_period_um"], noise_peak_um=p["noise_peak_um"], gain=a.smc.gain)
    a, p = study.axes[0], scenario_band(study, 0).parts
    ok = assert_lyapunov_decreasing(ref, 0, gains=a.smc.gains, w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz,
                                    zeta=a.dynamics.damping_ratio, delay_samples=study.stage.delay_samples,
                                    dw_um=p["dw_per_period_um"], noise_peak_um=p["noise_peak_um"], gain=a.smc.gain)
    assert ok.ok is True and ok.n_judged > 100


@pytest.mark.slow
def test_eta2_above_the_bound_is_not_what_rejects_the_perturbation_of_the_sampled_law(study):
    """eta2 > |P| + delta_eps has no consequence for the law in use: with the networks' integral action the
    perturbation is rejected with eta2 at half the bound as at twice it, and without it eta2 at twice the bound
    does not reject it (the layer any stable sampled loop allows is too wide for the switching to saturate)."""
    from piezodesign.study.experiments import controllers_of
    from piezodesign.study.scenarios import Scenario, _hold_reference, HOLD_FRACTION
    from piezodesign.stage.simulate import simulate
    a = study.axes[0]
    g = a.smc.gains
    bound = a.bound.perturbation.total_um + a.bound.delta_eps_um
    eta = g.eta1_s + g.eta2_um / g.boundary_layer_um_per_s
    phi = 2.0 * bound / (10 * eta)                 # the reaching gain at 10x the designed at eta2 = 2 bound
    travel = study.stage.travel_um
    sc = Scenario("step", "reference", bound / travel, 0.05, 0.3, "an input step of |P| + delta_eps")
    late = {}
    for name, kw in (("integral, eta2 0.5x", dict(eta2_um=0.5 * bound)), ("integral, eta2 2x", dict(eta2_um=2 * bound)),
                     ("no integral, eta2 2x", dict(eta2_um=2 * bound, K=(0.0,) * 4, gamma_bias=0.0))):
        s = _with_gains_fast(study, boundary_layer_um_per_s=phi, **kw)
        dist = np.zeros((int(round(sc.duration_s / study.stage.control_period_s)), 2))
        dist[int(round(sc.step_s / study.stage.control_period_s)):] = bound
        r = simulate(s.stage, controllers_of(s, ["SMC+RBF"])["SMC+RBF"], _hold_reference([HOLD_FRACTION * travel] * 2),
                     sc.duration_s, seed=study.spec.seed, start="reference", disturbance_um=dist)
        keep = r.t_s > 0.2
        late[name] = (float(np.max(np.abs(r.error_um[keep, 0]))), float(np.max(np.abs(r.signal("S_x")[keep]))))
        print(name, "late max |e| %.4g um, |S| %.4g um/s (phi %.4g)" % (*late[name], phi))
    for name in ("integral, eta2 0.5x", "integral, eta2 2x"):       # rejected either way: the integral action
        assert late[name][0] < 0.05 and late[name][1] < phi
    # without the integral action eta2 = 2 (|P| + delta_eps) leaves most of the step as error: S stays in the
    # (wide) layer, where the switching term is a small linear gain
    assert late["no integral, eta2 2x"][0] > 0.5 * bound and late["no integral, eta2 2x"][1] < phi


def test_peak_gains_of_a_slow_stage_at_a_fast_rate_are_those_of_the_loop_as_it_runs():
    """200 Hz at 20 kHz with two samples of delay (slow_20k_d2's designed gains): the loop is stable (max |z|
    0.9978), and its peak gains are computed on the state space, not on polynomials (the product of the
    factors with roots near z = 1 put a pole of R outside the unit circle: 1.8e14 um per um, NaN).  The
    residual's impulse response to the error agrees with the kernel-order realisation of the Lyapunov check."""
    from piezodesign.controllers.certificate import loop_lyapunov, loop_norms, residual_impulses
    from piezodesign.controllers.rbf import SubNetwork
    from piezodesign.controllers.resonance import ResonanceFilter
    from piezodesign.controllers.smc import SMCGains
    nets = tuple(SubNetwork.covering(lo, hi, 60) for lo, hi in ((-2e4, 2e4), (-300.0, 300.0), (-10.0, 160.0),
                                                               (-10.0, 160.0)))
    g = SMCGains(942.39, 7.9585e-7, 4.2195, (7.335e-4, 3.6675e-3, 1.467e-2, 0.0), nets, gamma_bias=0.016901,
                 boundary_layer_um_per_s=5.3019e6, velocity_filter_s=2.5e-5, reference_inputs=True,
                 resonance_filter=ResonanceFilter("lowpass", 51.434, 0.7))
    loop = dict(w_rad_s=2 * np.pi * 199.98, zeta=0.0309, dt_s=5e-5, delay_samples=2, gain=1.1213)
    n = loop_norms(g, **loop)
    assert n.bounded and 0.99 < n.max_pole_radius < 1.0
    parts = (n.e_per_dw, n.s_per_dw, n.e_per_noise, n.s_per_noise, n.sf_per_dw, n.sf_per_noise)
    assert all(np.isfinite(parts)) and n.e_per_dw < 1e4 and n.e_per_noise < 10, parts
    ly = loop_lyapunov(g, **loop)
    bw = np.zeros(ly.A.shape[0])
    bw[2:4] = -1.0                           # the two delayed commands and the networks, counted from W
    bw[-1] = -1.0
    x, h = bw / ly.scale, np.zeros(20000)
    for k in range(h.size):
        h[k] = x[0] * ly.scale[0]
        x = ly.A @ x
    assert n.e_per_dw == pytest.approx(np.sum(np.abs(h)), rel=1e-6)
    h_e, _ = residual_impulses(g, n=h.size, **{k: v for k, v in loop.items()})
    assert np.sum(np.abs(h_e)) == pytest.approx(np.sum(np.abs(h)), rel=1e-6)


def test_hold_record_creep_is_a_fraction_of_the_step_from_rest():
    """small_noisy holds at 0.1 um, 2.6 um above its rest at 0 V: creep per decade as a fraction of the held
    position was 39 % there; of the step from rest it is the stage's 1.5 % (to the log-t fit), and without
    creep it is none."""
    from piezodesign.io.config import load_config
    from piezodesign.study.certify import hold_record_estimates
    stage, _ = load_config(Path(__file__).parent / "stages" / "small_noisy.toml")
    h = hold_record_estimates(stage, 0, hold_V=50.0, seed=47)
    assert 2.0 < h.step_um < 3.5
    assert 0.012 < h.creep_per_decade < 0.02, h
    flat = hold_record_estimates(stage.without("creep"), 0, hold_V=50.0, seed=47)
    assert flat.creep_per_decade < 0.002, flat


STAGES = Path(__file__).parent / "stages"


def test_the_hold_record_judges_the_perturbation_after_the_ringing_and_still_sees_one():
    """slow_light_50k (100 Hz, zeta 0.005, 50 kHz): judged from 0.05 s the hold record's residual is the
    resonance ringing after the step (hundreds of um/s); judged from ``hold_settle_s`` of the resonance the
    design identifies there (97.5 Hz, 0.0081) it is the perturbation's, and ten times the perturbation
    still shows as several times the amplitude and the rate."""
    from piezodesign.controllers.stability import CREEP_FROM_S
    from piezodesign.io.config import load_config
    from piezodesign.study.certify import HOLD_SETTLE_DECAYS, hold_record_estimates, hold_settle_s
    stage, _ = load_config(STAGES / "slow_light_50k.toml")
    w, zeta = 2 * np.pi * 97.53, 0.00806
    settle = hold_settle_s(w, zeta)
    assert settle == pytest.approx(HOLD_SETTLE_DECAYS / (zeta * w)) and settle > 2.0
    assert hold_settle_s(2 * np.pi * 2000.0, 0.1) == CREEP_FROM_S          # a damped fast stage: as before
    raw = hold_record_estimates(stage, 0, hold_V=50.0, seed=47)
    judged = hold_record_estimates(stage, 0, hold_V=50.0, seed=47, settle_s=settle)
    assert raw.perturbation_rate_um_per_s > 100 * judged.perturbation_rate_um_per_s, (raw, judged)
    assert raw.perturbation_um > 10 * judged.perturbation_um
    a = stage.perturbation_um[0]
    true_rate = 2 * np.pi * stage.perturbation_freq_Hz[0] * a
    assert judged.perturbation_rate_um_per_s > 0.5 * true_rate, (judged, true_rate)
    loud = dataclasses.replace(stage, perturbation_um=(10 * a, 10 * a))
    heard = hold_record_estimates(loud, 0, hold_V=50.0, seed=47, settle_s=settle)
    assert heard.perturbation_um > 5 * judged.perturbation_um
    assert heard.perturbation_rate_um_per_s > 5 * judged.perturbation_rate_um_per_s
    assert heard.creep_per_decade == pytest.approx(judged.creep_per_decade, rel=0.05)   # the creep fit is kept


def test_the_noise_part_is_a_gaussian_peak_through_the_l2_norm_and_is_exceeded_when_the_noise_is_underestimated(study):
    """White Gaussian noise through the certified loop's T_n: its peak over a record of the circle's length stays
    within k sigma ||T_n||_2 (k for a 1e-3 chance over the record), reaches more than half of it (the bound is
    not vacuous), and is exceeded when the noise is three times the estimate."""
    from scipy.signal import fftconvolve
    from scipy.stats import norm
    from piezodesign.controllers.certificate import (NOISE_EXCEEDANCE_PROBABILITY, _loop_pieces, _ss_impulse,
                                                     loop_norms, noise_peak_sigmas)
    a = study.axes[0]
    dt = study.stage.control_period_s
    loop = dict(w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz, zeta=a.dynamics.damping_ratio, dt_s=dt,
                delay_samples=study.stage.delay_samples, gain=a.smc.gain)
    norms = loop_norms(a.smc.gains, **loop)
    h = _ss_impulse(_loop_pieces(a.smc.gains, loop["w_rad_s"], loop["zeta"], dt, loop["delay_samples"],
                                 loop["gain"])["Tn"], 20000)
    assert np.sqrt(np.sum(h * h)) == pytest.approx(norms.e_per_noise_l2, rel=1e-6)
    assert norms.e_per_noise_l2 < norms.e_per_noise
    n = int(round(TASKS["circle"].duration_s / dt))
    k = noise_peak_sigmas(n)
    assert k == pytest.approx(norm.isf(NOISE_EXCEEDANCE_PROBABILITY / (2 * n)))
    sigma = 0.01
    bound = k * sigma * norms.e_per_noise_l2
    rng = np.random.default_rng(3)
    for _ in range(3):
        peak = float(np.max(np.abs(fftconvolve(rng.normal(0.0, sigma, n), h)[:n])))
        assert 0.5 * bound < peak <= bound, (peak, bound)
        assert 3 * peak > bound                            # three times the noise estimated: exceeded
    # the certificate's noise part is that peak (no held sub-network on the default stage's x: slope 0)
    ce = certify_axis_for(study, 0, noise_rms_um=sigma, record_samples=n)
    assert ce.parts["error_noise_part_um"] == pytest.approx(bound, rel=1e-9)
    assert ce.parts["error_noise_part_l1_um"] == pytest.approx(5 * sigma * norms.e_per_noise, rel=1e-9)


def certify_axis_for(study, i, *, noise_rms_um, record_samples):
    from piezodesign.controllers.certificate import certify_axis, loop_norms
    a = study.axes[i]
    loop = dict(w_rad_s=2 * np.pi * a.dynamics.natural_freq_Hz, zeta=a.dynamics.damping_ratio,
                dt_s=study.stage.control_period_s, delay_samples=study.stage.delay_samples, gain=a.smc.gain)
    return certify_axis(a.smc.gains, loop_norms(a.smc.gains, **loop), axis="x", task="t", dt_s=loop["dt_s"],
                        reference_rate_um_per_s=0.0, p_rate_um_per_s=0.0, noise_rms_um=noise_rms_um, p_um=1.0,
                        delta_eps_um=0.1, required_input_max_um=1.0, error_spec_um=1.0, gm_min_dB=6.0,
                        pm_min_deg=30.0, record_samples=record_samples)


def test_the_creep_after_a_motion_scales_with_the_motion():
    """The reaching allowance's creep: a jump J at t = 0 creeps at c J / (ln 10 t) (taken at CREEP_FROM_S
    before it), twice the jump twice the rate, none without creep."""
    from piezodesign.controllers.stability import CREEP_FROM_S
    from piezodesign.study.scenarios import creep_rate_after_motion
    dt, n, c = 1e-4, 4000, 0.016
    t = np.arange(n) * dt
    y_rate = np.zeros(n)
    y_rate[0] = 179.0 / dt
    r = creep_rate_after_motion(y_rate, dt, c)
    late = t >= CREEP_FROM_S
    np.testing.assert_allclose(r[late], c * 179.0 / (np.log(10.0) * t[late]), rtol=1e-6)
    np.testing.assert_allclose(r[~late], c * 179.0 / (np.log(10.0) * CREEP_FROM_S), rtol=1e-6)
    np.testing.assert_allclose(creep_rate_after_motion(2 * y_rate, dt, c), 2 * r, rtol=1e-9)
    assert not np.any(creep_rate_after_motion(y_rate, dt, 0.0))


def test_validation_starts_the_stage_and_the_inverse_where_the_identification_record_starts():
    """On a span below 0 V (slow_heavy_5k: -142.9..142.9 V of +-200 V) validation starts both at the span's low
    end: a fall from the stage's rest there leaves every operator in its falling state, the state the record
    starts from and the model's; on a span from 0 V (the default stage) it starts as every run does."""
    import types
    from piezodesign.errors import ConfigError
    from piezodesign.kernels.hysteresis import hyst_evaluate
    from piezodesign.io.config import load_config
    from piezodesign.stage.simulate import Reference, simulate
    from piezodesign.study.certify import validation_approach_V
    from piezodesign.study.experiments import identification_span_V
    stage, _ = load_config(STAGES / "slow_heavy_5k.toml")
    lo, hi = identification_span_V(stage)
    assert validation_approach_V(types.SimpleNamespace(stage=stage)) == (lo, lo) and lo < 0
    assert validation_approach_V(types.SimpleNamespace(stage=p615_like())) is None
    h = stage.axes[0].hysteresis
    fell = h.initial_state(0.0, "falling")
    hyst_evaluate(h.pack(), fell, np.linspace(0.0, lo, 2000), 1e-3)
    path = np.r_[np.linspace(lo, hi, 3000), np.linspace(hi, 0.0, 2000)]
    y_fell = hyst_evaluate(h.pack(), fell, path, 1e-3)
    y_there = hyst_evaluate(h.pack(), h.initial_state(lo, "falling"), path, 1e-3)
    np.testing.assert_allclose(y_fell, y_there, atol=1e-9)
    # at 0 V, from the rest as every run starts, and back up from the span's low end: another history
    y_rest = hyst_evaluate(h.pack(), h.initial_state(0.0, "falling"), np.zeros(10), 1e-3)[-1]
    y_back = hyst_evaluate(h.pack(), h.initial_state(lo, "falling"), np.linspace(lo, 0.0, 2000), 1e-3)[-1]
    assert abs(y_rest - y_back) > 10.0, (y_rest, y_back)
    zero = lambda t: np.zeros((np.asarray(t).size, 2))  # noqa: E731
    with pytest.raises(ConfigError, match="approach_V"):
        simulate(stage, None, Reference("v", zero, zero, zero, zero), 0.01, approach_V=(1.0, 0.0))


@pytest.mark.slow
def test_from_the_span_low_end_the_identified_model_follows_the_stage_and_from_the_old_start_it_does_not():
    """slow_heavy_5k: the identified model against the stage along the circle's voltages (-7..67 V), both started
    in their falling state at 0 V (every run's start; the model's is a history beyond its span) and both after a
    fall to the span's low end (validation's start): on a 30 +- 37 V sine 26.9 um apart against 7.2 um on x
    (session 6; along the circle run's own voltages 26.8 against 7.2)."""
    from piezodesign.io.config import load_config
    from piezodesign.kernels.hysteresis import hyst_evaluate
    from piezodesign.study.experiments import identification_span_V, identify_hysteresis_on_stage
    stage, _ = load_config(STAGES / "slow_heavy_5k.toml")
    lo, _ = identification_span_V(stage)
    model = identify_hysteresis_on_stage(stage, 0).model
    h = stage.axes[0].hysteresis
    t = np.arange(0.0, 8.0, 1e-3)
    v = 30.0 + 37.0 * np.sin(2 * np.pi * 0.5 * t)

    def apart(v_rest):
        path = np.r_[np.linspace(0.0, v_rest, 2000), np.linspace(v_rest, v[0], 2000), v]
        ys = hyst_evaluate(h.pack(), h.initial_state(0.0, "falling"), path, 1e-3)
        ym = hyst_evaluate(model.pack(), model.initial_state(v_rest, "falling"), path[2000:], 1e-3)
        return float(np.max(np.abs(ys[-v.size:] - ym[-v.size:])))
    old, new = apart(0.0), apart(lo)
    print(f"model against stage: {old:.3g} um from the rest, {new:.3g} um from the span's low end")
    assert old > 3 * new, (old, new)


def test_the_certificate_reads_the_networks_inputs_through_their_low_passes_as_the_law_does(study):
    """With the weights held at W*, G_hat is W*^T sigma of what the law read: the certificate's inputs give it to
    1e-9 um; the unfiltered inputs it used before miss it by the lag, which the certificate now adds to delta_eps."""
    from piezodesign.study.certify import certify_study
    from piezodesign.study.experiments import controllers_of, run_task
    held = _with_gains_fast(study, K=(0.0, 0.0, 0.0, 0.0), gamma_bias=0.0)
    res, _ = run_task(held.stage, controllers_of(held, ["SMC+RBF"])["SMC+RBF"], "sine_y_driven", seed=held.spec.seed,
                      duration_s=0.3, settle_s=0.1, reference=held.reference("sine_y_driven"))
    g, W = held.axes[0].smc.gains, held.axes[0].network_fit.weights
    dt = res.t_s[1] - res.t_s[0]
    raw = (res.ref_um[:, 0, 2], res.ref_um[:, 0, 1], res.ref_um[:, 0, 0], res.y_meas_um[:, 1])
    ghat = res.signal("G_hat_x")
    for label, zin in (("read", g.network_inputs(raw, dt)), ("raw", raw)):
        out = sum(n.output(z, w) for n, z, w in zip(g.nets, zin, W))
        gap = float(np.max(np.abs(out - ghat)))
        print(f"{label} inputs: max |W* sigma - G_hat| = {gap:.3g} um")
        if label == "read":
            assert gap < 1e-9
        else:
            assert gap > 1e-3          # the y driven by its voltage: the coupling low-pass lags it
    cert = certify_study(study, ["sine_y_driven"])["sine_y_driven"]["x"]
    lag = cert.parts["input_lag_um"]
    assert lag > 1e-3 and cert.delta_eps_estimated_um == pytest.approx(cert.parts["delta_eps_fit_um"] + lag)

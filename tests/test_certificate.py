"""The certificate of the sampled law: it holds and is informative on the default stage, each of its
conditions can fail (and the simulation shows why), any gains are certified with their own margins,
and the design reads the stage only through the records it runs on it."""

import dataclasses
import json
from pathlib import Path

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
            assert e["band"]["n_judged"] > 1000 and e["lyapunov"]["n_judged"] > 100
            assert e["band"]["ok"] is True and 0.25 < e["band"]["s_over_allowed"] <= 1.0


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
    # the consequence: |S| leaves the layer on the task, so the linear bound's premise is gone, and outside
    # it the switching term (eta2 below |P| + delta_eps) does not drive S back: V increases there
    for n, e in v.certificate["circle"].items():
        assert e["measured_max_s_um_per_s"] > 2 * 50.0
    for n, c in v.lyapunov:
        assert c.boundary_um_per_s == 50.0 and c.n_outside > 10000 and c.n_increasing > 0.2 * c.n_outside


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

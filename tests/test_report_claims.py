"""The paper's claims judged on hand-made metrics: each agrees, differs, or is not judged as its numbers say.

No study runs and no page is drawn: every claim reads only the metrics it needs
(:func:`piezodesign.study.report.claims.judge`).
"""

import copy

from piezodesign.study.report import claims


def _run(rms_um, **kw):
    axis = {"rms_um": rms_um, "max_um": 3 * rms_um, "reference_range_um": 60.0, "saturated_fraction": 0.0,
            "burst_fraction": 0.0, "crest_factor": 3.0, "chatter_v_per_s": 1.0, "max_dv_V": 0.01,
            "v_cmd_min_V": 5.0, "v_cmd_max_V": 90.0}
    axis.update(kw)
    return {"status": "ok", "axes": {"x": axis}}


def _metrics(rms, tasks=("sine_y_driven",), ablation=None):
    """Metrics of tasks whose runs have the RMS errors ``rms[controller]`` (um, X only)."""
    experiments = {t: {"title": "4.1: x_d = 40 + 30 sin t", "controllers": {c: (_run(r) if isinstance(r, float) else r)
                                                                           for c, r in rms.items()}}
                   for t in tasks}
    return {"report": {"tasks": list(tasks)}, "experiments": experiments,
            "stage": {"v_min_V": 0.0, "v_max_V": 100.0, "travel_um": 100.0},
            "ablation": ablation or {"run": False, "skipped": "not requested"}}


# ---------------------------------------------------------------- Fig. 12: the network matters
def test_network_agrees_when_smc_alone_is_ten_times_worse():
    s = claims.judge(claims.network, _metrics({"SMC+RBF": 0.1, "SMC alone": 2.0}))
    assert s["id"] == "network" and s["agrees"] is True
    assert "20 times as much" in s["finding"]


def test_network_differs_when_smc_alone_is_close():
    m = _metrics({"SMC+RBF": 0.1, "SMC alone": 0.5})
    s = claims.judge(claims.network, m)
    assert s["agrees"] is False and "not always" in s["finding"]
    assert m["summary"]["derived"]["network_factor_min"] == 5.0       # the printed ratio has a key


def test_network_is_left_out_when_smc_alone_did_not_run():
    assert claims.judge(claims.network, _metrics({"SMC+RBF": 0.1})) is None


# ---------------------------------------------------------------- Fig. 11: precise tracking
def test_precise_tracking_against_the_range():
    s = claims.judge(claims.precise_sine_y_driven, _metrics({"SMC+RBF": 0.3}))      # 0.5 % of 60 um
    assert s["agrees"] is True and s["id"] == "precise_sine_y_driven"
    s = claims.judge(claims.precise_sine_y_driven, _metrics({"SMC+RBF": 1.2}))      # 2 % of 60 um
    assert s["agrees"] is False and "not below" in s["finding"]
    assert claims.judge(claims.precise_sine_y_driven, _metrics({"SMC+RBF": 0.3}, tasks=("circle",))) is None


# ---------------------------------------------------------------- Fig. 17: PI bursts
def _bursting_pi():
    return {"SMC+RBF": 0.1, "PI": _run(0.4, burst_fraction=0.1, max_um=4.0, crest_factor=10.0)}


def test_pi_bursts_not_judged_without_bursts():
    s = claims.judge(claims.pi_bursts, _metrics({"SMC+RBF": 0.1, "PI": 0.4}))
    assert s["agrees"] is None and s["finding"].startswith("Not judged: no bursts")


def test_pi_bursts_not_judged_without_the_ablation():
    s = claims.judge(claims.pi_bursts, _metrics(_bursting_pi()))
    assert s["agrees"] is None and "not judged (no ablation run" in s["finding"]


def test_pi_bursts_differ_when_the_rate_dependence_accounts_for_them():
    ablation = {"run": True, "tasks": {"sine_y_driven": {"PI": _run(0.1)}}}          # 0.4 -> 0.1 um
    s = claims.judge(claims.pi_bursts, _metrics(_bursting_pi(), ablation=ablation))
    assert s["agrees"] is False and "accounts for the bursts" in s["finding"]
    ablation = {"run": True, "tasks": {"sine_y_driven": {"PI": _run(0.35)}}}         # hardly changed
    s = claims.judge(claims.pi_bursts, _metrics(_bursting_pi(), ablation=ablation))
    assert s["agrees"] is True and "does not account" in s["finding"]


# ---------------------------------------------------------------- Fig. 10 on measured data
def _dbo(asymmetric_rms_pct):
    fit = {"holdout_rms_pct": asymmetric_rms_pct, "holdout_max_pct": 3 * asymmetric_rms_pct}
    return {"identification": {"dbo": {"available": True, "asymmetric": fit,
                                       "classical": {"holdout_rms_pct": 2.5, "holdout_max_pct": 6.0}}}}


def test_identification_dbo_agrees_differs_and_is_not_judged():
    assert claims.judge(claims.identification_dbo, _dbo(0.8))["agrees"] is True
    s = claims.judge(claims.identification_dbo, _dbo(2.2))
    assert s["agrees"] is False and "the asymmetric model is better, and not below" in s["finding"]
    absent = {"identification": {"dbo": {"available": False, "skipped": "the DBO data folder was not found"}}}
    s = claims.judge(claims.identification_dbo, absent)
    assert s["agrees"] is None and s["finding"] == "Not judged: the DBO data folder was not found."


# ---------------------------------------------------------------- Fig. 3 and the thresholds
def test_coupling_against_its_threshold():
    effect = {"coupling_effect": {"x_rms_um_y_actuated": 0.9, "x_rms_um_y_held": 0.3, "ratio": 3.0}}
    assert claims.judge(claims.coupling, copy.deepcopy(effect))["agrees"] is True
    assert claims.judge(claims.coupling, copy.deepcopy(effect), {**claims.THRESHOLDS, "coupling_factor": 4.0})[
        "agrees"] is False


def test_summary_counts_every_verdict():
    metrics = {**_metrics({"SMC+RBF": 0.1, "SMC alone": 2.0}), **_dbo(0.8)}
    metrics["report"]["tasks"] = ["sine_y_driven"]
    only = (claims.network, claims.identification_dbo, claims.precise_multisine)
    statements = [s for s in (claims.judge(c, metrics) for c in only) if s]
    assert [s["id"] for s in statements] == ["network", "identification_dbo"]
    assert set(claims.VERDICTS) == {True, False, None}
    assert [claims.VERDICTS[v].short for v in (True, False, None)] == ["agrees ", "differs", "n/j    "]


def test_count_phrase_agrees_in_number():
    one = {"n_agree": 1, "n_differ": 1, "n_not_judged": 1}
    assert claims.count_phrase(one) == ("3 statements are checked against the paper: 1 agrees, 1 differs, "
                                        "1 is not judged.")
    many = {"n_agree": 5, "n_differ": 0, "n_not_judged": 2}
    assert claims.count_phrase(many) == ("7 statements are checked against the paper: 5 agree, 0 differ, "
                                         "2 are not judged.")
    shown = claims.count_phrase(one, fmt=lambda key: f"<{key}>")
    assert shown.startswith("3 statements are") and "<n_differ> differs" in shown


# ---------------------------------------------------------------- Fig. 18: the comparison, whichever way it falls
def test_proposed_best_states_the_closest_rival_whichever_way_it_falls():
    s = claims.judge(claims.proposed_best, _metrics({"SMC+RBF": 0.040, "PD": 2.2, "PI": 0.041}))
    assert s["agrees"] is True
    assert "1 of 1 task axes" in s["finding"] and "the closest other is PI on sine_y_driven (X), at 1.02 times" in s[
        "finding"]
    s = claims.judge(claims.proposed_best, _metrics({"SMC+RBF": 0.040, "PD": 2.2, "PI": 0.020}))
    assert s["agrees"] is False
    assert "0 of 1 task axes; best elsewhere: PI on sine_y_driven (X)" in s["finding"]
    assert "the closest other is PI on sine_y_driven (X), at 0.5 times SMC+RBF's RMS" in s["finding"]

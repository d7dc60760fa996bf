"""`piezodesign validate`, the [design] section, and the piezodesign.testing helpers."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from piezodesign.cli import main
from piezodesign.io.config import design_from_dict, load_config
from piezodesign.errors import ConfigError
from piezodesign.controllers.spec import DesignSpec
from piezodesign.stage.simulate import circle, simulate
from piezodesign.controllers.stability import BoundReport, Check, PerturbationBound
from piezodesign.testing import assert_bound_holds, assert_tracks

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "reports" / "p615_default.toml"


def test_design_section_reads_into_a_spec(tmp_path):
    assert design_from_dict({}) == DesignSpec()
    spec = design_from_dict({"design": {"gain_margin_dB": 8, "n_centres": 20, "eta2_um": 2.5}})
    assert (spec.gain_margin_dB, spec.n_centres, spec.eta2_um) == (8.0, (20, 20, 20, 20), 2.5)
    # one count per sub-network: a table, the ones it leaves out at their defaults
    spec = design_from_dict({"design": {"n_centres": {"c": 480, "co": 60}}})
    assert spec.n_centres == (120, 480, 120, 60) and DesignSpec().n_centres == (120, 960, 120, 120)
    with pytest.raises(ConfigError, match="design.bias_share must be at most 1"):
        design_from_dict({"design": {"bias_share": 1.5}})
    f = tmp_path / "s.toml"
    f.write_text("[stage]\nnoise_rms_um = 0.001\n[design]\nseed = 3\n")
    stage, spec = load_config(f)
    assert stage.noise_rms_um == 0.001 and spec.seed == 3


@pytest.fixture(scope="module")
def default_study(monkeypatch_module):
    """The default config's study, designed once: ``validate`` runs reuse it."""
    from piezodesign.study import experiments
    real = experiments.design_study
    cache = {}

    def design_once(stage, spec=None):
        key = (repr(stage), repr(spec))
        if key not in cache:
            cache[key] = real(stage, spec)
        return cache[key]
    monkeypatch_module.setattr(experiments, "design_study", design_once)
    return design_once


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@pytest.fixture(scope="module")
def recorded(monkeypatch_module):
    """Every Validation the validate runs of this module produced, in order."""
    from piezodesign.study import experiments
    real = experiments.validate_study
    seen = []

    def record(*a, **kw):
        seen.append(real(*a, **kw))
        return seen[-1]
    monkeypatch_module.setattr(experiments, "validate_study", record)
    return seen


@pytest.mark.slow
def test_validate_default_config_judges_every_check_and_exits_0(default_study, recorded, capsys):
    assert main(["validate", str(DEFAULT)]) == 0
    out = capsys.readouterr().out
    assert "x: eta2 > |P| + delta_eps (um)" in out and "y: sampling" in out
    assert "certificate of the sampled law" in out and "scenarios that make S leave the band" in out
    assert "boundary layer phi = " in out and "phi / lambda = " in out
    v = recorded[-1]
    # every check judged something: the Lyapunov check on the scenarios, the band check there, the certificate
    # on every task; nothing is "not judged"
    assert v.not_judged() == [] and "not judged" not in out.splitlines()[-1]
    for n in "xy":
        judged = v.samples_judged(n)
        assert judged["lyapunov"]["reaching"] > 0 and judged["lyapunov"]["disturbance_step"] > 0
        assert judged["band"]["reaching"] > 0 and judged["band"]["disturbance_step"] > 0
        assert all(k > 100000 for k in judged["certificate"].values())
    # the sampled loop's Lyapunov function falls outside its level set on both scenarios, the certificate's
    # conditions, its bounds and the scenarios' band all hold: nothing fails on the default stage
    fails = [line for line in out.splitlines() if "FAILS" in line]
    assert not fails, fails
    assert all(e["band"]["ok"] is True and e["lyapunov"]["ok"] is True
               for per in v.scenarios.values() for e in per.values())
    assert all(e["ok"] is True for per in v.certificate.values() for e in per.values())
    assert v.ok is True and "all conditions hold" in out
    capsys.readouterr()
    assert main(["validate", str(DEFAULT), "--task", "circle", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is True
    for n in "xy":
        c = doc["certificate"][n]
        for key in ("error_bound_um", "s_bound_um_per_s", "measured_max_error_um", "n_judged", "p_estimated_um",
                    "p_observed_um", "delta_eps_estimated_um", "delta_eps_observed_um", "ok"):
            assert key in c, key
        assert c["ok"] is True and c["n_judged"] > 0
        assert c["samples_judged"]["lyapunov"]["reaching"] > 0 and c["samples_judged"]["band"]["disturbance_step"] > 0
        assert doc["lyapunov_judged"][n]["ok"] is True and doc["lyapunov_judged"][n]["n_judged"] > 100
        assert doc["scenarios"]["reaching"][n]["band"]["n_judged"] > 0
        layer = doc["axes"][n]["boundary_layer"]
        assert layer["source"] == "designed" and "not allowed" in layer["reason"]
        assert layer["phi_over_lambda_um"] > layer["smallest_error_spec_um"] > 4.2    # wider than the travel


@pytest.mark.slow
def test_validate_exit_codes_follow_ok_true_false_and_null(default_study, recorded, capsys):
    """0 when every check holds, 1 when one fails, 1 when one was not judged unless --allow-not-judged."""
    import dataclasses
    from piezodesign.controllers.stability import LyapunovCheck
    from piezodesign.study import experiments
    if not recorded:
        main(["validate", str(DEFAULT), "--task", "circle", "--json"])
    capsys.readouterr()
    base = recorded[-1]
    holds = LyapunovCheck(1.0, 0.0, 50, 0, 0.5, None, True)
    empty = LyapunovCheck(1.0, 0.0, 0, 0, None, None, None)
    variants = {"holds": dataclasses.replace(base, lyapunov=(("x", holds), ("y", holds)), scenarios={}),
                "empty": dataclasses.replace(base, lyapunov=(("x", empty), ("y", holds)), scenarios={})}
    mp = pytest.MonkeyPatch()
    try:
        for name, expect, flags in (("holds", 0, []), ("empty", 1, []), ("empty", 0, ["--allow-not-judged"])):
            mp.setattr(experiments, "validate_study", lambda *a, _v=variants[name], **kw: _v)
            assert main(["validate", str(DEFAULT), "--task", "circle", "--json", *flags]) == expect, (name, flags)
            doc = json.loads(capsys.readouterr().out)
            assert doc["ok"] is (True if name == "holds" else None)
        mp.setattr(experiments, "validate_study", lambda *a, **kw: variants["empty"])
        assert main(["validate", str(DEFAULT), "--task", "circle"]) == 1
        out = capsys.readouterr().out
        assert "not judged: x: Lyapunov function of the sampled loop" in out and "all conditions hold" not in out
    finally:
        mp.undo()


@pytest.mark.slow
def test_validate_fails_with_exit_1_when_eta2_is_below_the_bound(tmp_path):
    f = tmp_path / "weak.toml"
    f.write_text(DEFAULT.read_text() + "\n[design]\neta2_um = 0.5\n")
    proc = subprocess.run([sys.executable, "-m", "piezodesign", "validate", str(f), "--json"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["ok"] is False
    bound = doc["axes"]["x"]["bound"]["checks"][0]
    assert bound["name"].startswith("x: eta2") and bound["ok"] is False and bound["margin"] < 0
    assert {"lyapunov", "metrics", "task"} <= set(doc)


@pytest.mark.parametrize("text,match", [
    ("[design]\nn_centres = 0\n", "design.n_centres must be positive"),
    ("[design]\netaa2_um = 1\n", "unknown key 'design.etaa2_um'"),
    ("[stage]\ntravel_um = -3\n", "stage.travel_um must be positive"),
])
def test_validate_bad_config_exits_2_naming_the_key(tmp_path, capsys, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["validate", str(f)]) == 2
    err = capsys.readouterr().err
    assert match in err and str(f) in err


def test_validate_help_explains_itself(capsys):
    assert main(["validate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "eta2 > |P| + delta_eps" in out and "Exit 0" in out


def test_assert_bound_holds_says_what_failed():
    P = PerturbationBound(1.0, 0.1, 0.2)
    good = BoundReport((Check("x: eta2 > |P| + delta_eps (um)", 3.0, 2.0, True),), P, 0.7)
    assert_bound_holds(good)
    bad = BoundReport((Check("x: eta2 > |P| + delta_eps (um)", 1.0, 2.0, False, "|P| = 1.3"),), P, 0.7)
    with pytest.raises(AssertionError, match=r"eta2 > \|P\| \+ delta_eps \(um\): 1 > 2 fails by 1 \(\|P\| = 1.3\)"):
        assert_bound_holds(bad)
    with pytest.raises(TypeError):
        assert_bound_holds(42)


def test_assert_tracks_names_the_axis_and_the_number():
    from piezodesign.controllers.base import InverseFeedforward
    from piezodesign.stage.plant import p615_like
    st = p615_like()
    r = simulate(st, InverseFeedforward([a.hysteresis for a in st.axes], st.control_period_s),
                 circle(), 0.2)
    assert_tracks(r, rms_um=1.0)
    with pytest.raises(AssertionError, match=r"x: RMS error .* um > 1e-06 um"):
        assert_tracks(r, rms_um=1e-6)

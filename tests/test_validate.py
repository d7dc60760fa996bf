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
    assert (spec.gain_margin_dB, spec.n_centres, spec.eta2_um) == (8.0, 20, 2.5)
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


@pytest.mark.slow
def test_validate_default_config_prints_the_table_and_exits_1_when_not_judged(default_study, capsys):
    assert main(["validate", str(DEFAULT)]) == 1
    out = capsys.readouterr().out
    assert "x: eta2 > |P| + delta_eps (um)" in out and "y: sampling" in out
    assert "certificate of the sampled law" in out
    # every task's guaranteed bound is within 1 % of travel (the multisine's too, with the resonance filter
    # on S): no certificate condition fails, the exit 1 is the Lyapunov check's nothing judged
    assert "FAILS:" not in out and "no condition fails, but not judged" in out
    assert main(["validate", str(DEFAULT), "--task", "circle"]) == 1   # the Lyapunov check judges nothing
    out = capsys.readouterr().out
    assert "not judged: x: Lyapunov function (26)" in out and "all conditions hold" not in out
    assert main(["validate", str(DEFAULT), "--task", "circle", "--allow-not-judged"]) == 0
    capsys.readouterr()
    assert main(["validate", str(DEFAULT), "--task", "circle", "--json", "--allow-not-judged"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is None and doc["lyapunov"]["x"]["ok"] is None and doc["lyapunov"]["x"]["n_outside"] == 0
    assert doc["certificate"]["x"]["ok"] is True and doc["certificate"]["x"]["n_judged"] > 0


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

"""`piezodesign design` and `piezodesign simulate`, and the controller artefacts they exchange."""

import json

import numpy as np
import pytest

from piezodesign.io.artefacts import controller_from_dict, controller_to_dict, load_controller
from piezodesign.cli import main
from piezodesign.errors import ConfigError
from piezodesign.study.experiments import controllers_of, design_study, run_task
from piezodesign.stage.plant import p615_like


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("design")
    assert main(["design", "-o", str(out)]) == 0
    return out


@pytest.mark.slow
def test_design_writes_three_artefacts_and_a_summary(design_dir):
    names = sorted(p.name for p in design_dir.iterdir())
    assert names == ["design.json", "pd.json", "pi.json", "smc_rbf.json"]
    summary = json.loads((design_dir / "design.json").read_text())
    assert summary["ok"] is True
    x = summary["axes"]["x"]
    assert abs(x["natural_freq_Hz"] - 450.0) < 5.0
    assert x["smc"]["gain_margin_dB"] >= 6.0 - 0.05 and x["pi"]["ki"] > 0 and x["pd"]["kd"] > 0
    assert x["bound"]["checks"][0]["name"].startswith("x: eta2")


@pytest.mark.slow
def test_artefacts_load_back_to_the_same_controllers(design_dir):
    study = design_study(p615_like())
    designed = controllers_of(study)
    for file, name in (("smc_rbf.json", "SMC+RBF"), ("pd.json", "PD"), ("pi.json", "PI")):
        loaded = load_controller(design_dir / file)
        p0, s0 = designed[name].setup((40.0, 70.0))
        p1, s1 = loaded.setup((40.0, 70.0))
        np.testing.assert_array_equal(p0, p1)
        np.testing.assert_array_equal(s0, s1)
        assert loaded.kernel is designed[name].kernel


@pytest.mark.slow
def test_simulate_from_an_artefact_reproduces_the_designed_run(design_dir, tmp_path, capsys):
    out = tmp_path / "circle.json"
    assert main(["simulate", "--controller-file", str(design_dir / "smc_rbf.json"),
                 "--task", "circle", "-o", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert printed["metrics"] == written["metrics"]
    _, m = run_task(p615_like(), load_controller(design_dir / "smc_rbf.json"), "circle")
    assert written["metrics"]["x"]["rms_um"] == m["x"]["rms_um"]
    assert len(written["series"]["t_s"]) == len(written["series"]["x_um"]) > 1000
    csv = tmp_path / "circle.csv"
    assert main(["simulate", "--controller-file", str(design_dir / "pi.json"), "--task", "circle",
                 "-o", str(csv), "--every", "100"]) == 0
    lines = csv.read_text().splitlines()
    assert lines[0] == "t_s,x_um,y_um,x_ref_um,y_ref_um,v_x_V,v_y_V"
    assert len(lines) == 1 + int(np.ceil(3 * 2 * np.pi / 1e-4 / 100))


def test_simulate_rejects_bad_output_and_artefact(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    assert main(["simulate", "--controller-file", str(bad)]) == 2
    assert "not a controller artefact" in capsys.readouterr().err
    assert main(["simulate", "--controller-file", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err


def test_artefact_errors_name_the_key():
    from piezodesign.controllers.pid import PID, PIDGains
    st = p615_like()
    c = PID.for_stage(st, [a.hysteresis for a in st.axes], PIDGains(ki=100.0, name="PI"), name="PI")
    d = controller_to_dict(c)
    assert controller_from_dict(json.loads(json.dumps(d))).gains == c.gains
    with pytest.raises(ConfigError, match="unknown key 'extra'"):
        controller_from_dict({**d, "extra": 1}, "pi.json")
    d2 = dict(d)
    d2.pop("anti_windup")
    with pytest.raises(ConfigError, match="missing key 'anti_windup'"):
        controller_from_dict(d2, "pi.json")
    with pytest.raises(ConfigError, match="kind must be"):
        controller_from_dict({**d, "kind": "lqr"}, "pi.json")


def test_design_and_simulate_help(capsys):
    assert main(["design", "--help"]) == 0
    assert "smc_rbf.json" in capsys.readouterr().out
    assert main(["simulate", "--help"]) == 0
    out = capsys.readouterr().out
    assert "sine_y_driven" in out and "--controller-file" in out

"""Stage TOML files: the schema, every rejection path, the default file."""

import dataclasses
import re
import tomllib
from pathlib import Path

import pytest

from piezodesign.io import config
from piezodesign.io.config import SCHEMA, load_stage, stage_from_dict, validate
from piezodesign.errors import ConfigError
from piezodesign.io.files import dumps_json
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.stage.plant import Stage, p615_like

DEFAULT_TOML = Path(__file__).resolve().parents[1] / "reports" / "p615_default.toml"

MODEL = PrandtlIshlinskii([0.0, 5.0, 20.0], [2.0, 0.4, 0.2], offset=1.0)


def write(tmp_path, text, files=None):
    for name, content in (files or {}).items():
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(content)
    path = tmp_path / "stage.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------- rejections
BAD = [
    # (id, toml, extra files, message regex after "stage.toml")
    ("unknown-key-suggestion", "[axis.x]\nmass_kgg = 0.1\n", None,
     r"unknown key 'axis\.x\.mass_kgg'; did you mean 'mass_kg'\?"),
    ("unknown-stage-key", "[stage]\ntravle_um = 400\n", None,
     r"unknown key 'stage\.travle_um'; did you mean 'travel_um'\?"),
    ("key-in-wrong-section", "[stage]\nmass_kg = 0.1\n", None,
     r"unknown key 'stage\.mass_kg'; it belongs in \[axis\.x\] or \[axis\.y\]"),
    ("top-level-key", "travel_um = 400\n", None,
     r"unknown top-level key 'travel_um'; it belongs in \[stage\]"),
    ("unknown-key-no-suggestion", "[axis.y]\ncolour = 'red'\n", None,
     r"unknown key 'axis\.y\.colour'; allowed: mass_kg, "),
    ("string-for-number", "[stage]\ntravel_um = \"420\"\n", None,
     r"stage\.travel_um must be a number, got '420' \(a string\)"),
    ("bool-for-number", "[stage]\nnoise_rms_um = true\n", None,
     r"stage\.noise_rms_um must be a number, got true \(a boolean\)"),
    ("bool-for-integer", "[stage]\ndelay_samples = false\n", None,
     r"stage\.delay_samples must be an integer, got false \(a boolean\)"),
    ("float-for-integer", "[stage]\ndelay_samples = 1.5\n", None,
     r"stage\.delay_samples must be an integer, got 1\.5 \(a float\)"),
    ("date-for-number", "[stage]\ntravel_um = 1979-05-27\n", None,
     r"stage\.travel_um must be a number, got datetime\.date\(1979, 5, 27\) \(a date\)"),
    ("bool-in-array", "[axis.x]\ncoupling = [0.01, true]\n", None,
     r"axis\.x\.coupling\[1\] must be a number, got true \(a boolean\)"),
    ("number-for-array", "[axis.x]\ncoupling = 0.012\n", None,
     r"axis\.x\.coupling must be an array, got 0\.012 \(a float\)"),
    ("table-for-number", "[stage.travel_um]\nvalue = 3\n", None,
     r"stage\.travel_um must be a number, got \{\.\.\.\} \(a table\)"),
    ("value-for-section", "stage = 3\n", None, r"stage must be a table, got 3 \(an integer\)"),
    ("nan", "[axis.y]\nstiffness_N_per_m = nan\n", None,
     r"axis\.y\.stiffness_N_per_m must be finite, got nan"),
    ("inf", "[stage]\nslew_V_per_s = inf\n", None, r"stage\.slew_V_per_s must be finite, got inf"),
    ("minus-inf-in-array", "[stage]\ncreep_time_constants_s = [0.01, -inf]\n", None,
     r"stage\.creep_time_constants_s\[1\] must be finite, got -inf"),
    ("negative-mass", "[axis.x]\nmass_kg = -1\n", None, r"axis\.x\.mass_kg must be positive, got -1$"),
    ("zero-mass", "[axis.y]\nmass_kg = 0.0\nnatural_freq_Hz = 400.0\n", None,
     r"axis\.y\.mass_kg must be positive, got 0\.0"),
    ("zero-stiffness", "[axis.x]\nstiffness_N_per_m = 0\n", None,
     r"axis\.x\.stiffness_N_per_m must be positive, got 0"),
    ("negative-damping", "[axis.x]\ndamping_N_s_per_m = -0.5\n", None,
     r"axis\.x\.damping_N_s_per_m must not be negative, got -0\.5"),
    ("negative-damping-ratio", "[axis.y]\ndamping_ratio = -0.01\n", None,
     r"axis\.y\.damping_ratio must not be negative, got -0\.01"),
    ("negative-delay", "[stage]\ndelay_samples = -1\n", None,
     r"stage\.delay_samples must not be negative, got -1"),
    ("zero-period", "[stage]\ncontrol_period_s = 0\n", None,
     r"stage\.control_period_s must be positive, got 0"),
    ("v-min-above-v-max", "[stage]\nv_min_V = 130.0\n", None,
     r"stage\.v_min_V \(130\) must be below stage\.v_max_V \(120\)"),
    ("v-min-equals-v-max", "[stage]\nv_min_V = 50\nv_max_V = 50\n", None,
     r"stage\.v_min_V \(50\) must be below stage\.v_max_V \(50\)"),
    ("too-much-creep", "[stage]\ncreep_pct_per_decade = 25\n", None,
     r"stage\.creep_pct_per_decade \(25\) times the number of stage\.creep_time_constants_s \(5\)"),
    ("mixed-dynamics", "[axis.x]\nnatural_freq_Hz = 400.0\nstiffness_N_per_m = 6e5\n", None,
     r"axis\.x: give either \(mass_kg, damping_N_s_per_m, stiffness_N_per_m\) or \(natural_freq_Hz, "
     r"damping_ratio, mass_kg\), not both"),
    ("unknown-effect", "[stage]\neffects_off = [\"noise\", \"noize\"]\n", None,
     r"stage\.effects_off\[1\]: unknown value 'noize'; did you mean 'noise'\? \(allowed: hysteresis, "),
    ("effect-not-string", "[stage]\neffects_off = [\"noise\", 3]\n", None,
     r"stage\.effects_off\[1\] must be a string, got 3 \(an integer\)"),
    ("unknown-section", "[stagee]\ntravel_um = 1\n", None, r"unknown section \[stagee\]; did you mean \[stage\]\?"),
    ("unknown-design-key", "[design]\ncrossover_Hz = 50\n", None,
     r"unknown key 'design\.crossover_Hz'"),
    ("design-bad-type", "[design]\nn_centres = 2.5\n", None, r"design\.n_centres must be an integer"),
    ("design-counts-unknown-sub", "[design.n_centres]\nc = 480\nkk = 60\n", None,
     r"unknown key design\.n_centres\.kk; did you mean 'k'\?"),
    ("design-counts-bad-type", "[design.n_centres]\nc = 4.5\n", None, r"design\.n_centres\.c must be an integer"),
    ("design-counts-zero", "[design.n_centres]\nm = 0\n", None, r"design\.n_centres\.m must be positive"),
    ("design-counts-array", "[design]\nn_centres = [120, 960, 120, 120]\n", None,
     r"design\.n_centres must be an integer or a table \(m, c, k, co\), got an array"),
    ("design-negative", "[design]\neta2_um = -1\n", None, r"design\.eta2_um must be positive"),
    ("section-from-nowhere", "[report]\ntitle = 'x'\n", None,
     r"unknown section \[report\]; sections are \[stage\], \[axis\], \[design\]"),
    ("unknown-axis", "[axis.z]\nmass_kg = 0.1\n", None, r"unknown key 'axis\.z'; allowed: x, y"),
    ("hysteresis-not-string", "[axis.x]\nhysteresis = 3\n", None,
     r"axis\.x\.hysteresis must be a string, got 3 \(an integer\)"),
    ("hysteresis-empty", "[axis.x]\nhysteresis = \"\"\n", None, r"axis\.x\.hysteresis is empty"),
    ("missing-hysteresis-file", "[axis.y]\nhysteresis = \"models/missing.json\"\n", None,
     r"axis\.y\.hysteresis = 'models/missing\.json': cannot load the model: .*missing\.json: file not found"),
    ("hysteresis-bad-json", "[axis.x]\nhysteresis = \"h.json\"\n", {"h.json": "{\"weights\": [1.0], NaN}"},
     r"axis\.x\.hysteresis = 'h\.json': cannot load the model: .*invalid JSON"),
    ("hysteresis-bad-model", "[axis.x]\nhysteresis = \"h.json\"\n",
     {"h.json": "{\"thresholds\": [0.0], \"weights\": [1.0], \"colour\": 1}"},
     r"axis\.x\.hysteresis = 'h\.json': cannot load the model: .*unknown key 'colour'"),
    ("hysteresis-nonfinite-json", "[axis.x]\nhysteresis = \"h.json\"\n",
     {"h.json": "{\"thresholds\": [0.0], \"weights\": [Infinity]}"},
     r"axis\.x\.hysteresis = 'h\.json': cannot load the model: .*non-finite"),
    ("syntax-error", "[stage]\ntravel_um = 420.0\nnoise_rms_um = \n", None,
     r", line 3, column \d+: TOML syntax error: Invalid value"),
    ("duplicate-key", "[stage]\ntravel_um = 420.0\ntravel_um = 400.0\n", None,
     r", line 3, column \d+: TOML syntax error"),
    ("duplicate-section", "[axis.x]\nmass_kg = 0.1\n\n[axis.x]\nmass_kg = 0.2\n", None,
     r", line 4, column \d+: TOML syntax error"),
]


@pytest.mark.parametrize("text, files, message", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_stage_files_are_rejected_with_file_and_key(tmp_path, text, files, message):
    path = write(tmp_path, text, files)
    with pytest.raises(ConfigError) as info:
        load_stage(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg                  # names the file first
    assert re.search(message, msg), msg
    assert isinstance(info.value, ValueError)


def test_the_message_names_file_and_dotted_key_exactly(tmp_path, monkeypatch):
    (tmp_path / "stage.toml").write_text("[axis.x]\nmass_kg = -1\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_stage("stage.toml")
    assert str(info.value) == "stage.toml: axis.x.mass_kg must be positive, got -1"


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: file not found"):
        load_stage(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[stage]")
    with pytest.raises(ConfigError, match=r"bin\.toml: not UTF-8"):
        load_stage(tmp_path / "bin.toml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_stage(tmp_path)                                  # a folder


def test_stage_from_dict_names_its_source():
    with pytest.raises(ConfigError, match=r"^my-dict: stage\.travel_um must be positive, got -3"):
        stage_from_dict({"stage": {"travel_um": -3}}, source="my-dict")
    with pytest.raises(ConfigError, match="expected a table of sections"):
        stage_from_dict([1, 2], source="x")


# ---------------------------------------------------------------- the default file
def test_default_file_is_the_default_stage_in_every_field():
    before = DEFAULT_TOML.read_bytes()
    loaded = load_stage(DEFAULT_TOML)
    default = p615_like()
    for f in dataclasses.fields(Stage):
        if f.name == "notes":
            continue
        assert getattr(loaded, f.name) == getattr(default, f.name), f.name
    for a, b in zip(loaded.axes, default.axes):
        for f in dataclasses.fields(a):
            assert getattr(a, f.name) == getattr(b, f.name), f"axes.{a.name}.{f.name}"
    assert loaded == default
    assert DEFAULT_TOML.read_bytes() == before               # input files are never modified
    # the notes keep the default's sources (no figure in the file differs from them)
    for key, text in default.notes.items():
        assert loaded.notes[key] == text
    assert loaded.notes["source"] == str(DEFAULT_TOML)


def test_default_file_spells_out_every_key_and_comments_the_figures():
    doc = tomllib.loads(DEFAULT_TOML.read_text())
    assert set(doc["stage"]) == set(config.STAGE_KEYS)
    physical_only = {"damping_N_s_per_m", "stiffness_N_per_m"}
    for name in ("x", "y"):
        assert set(doc["axis"][name]) == set(config.AXIS_KEYS) - physical_only
    text = DEFAULT_TOML.read_text()
    for phrase in ("the paper, Section 4", "assumption", "dSPACE", "DBO"):
        assert phrase in text


def test_an_empty_file_is_the_default_stage(tmp_path):
    assert load_stage(write(tmp_path, "")) == p615_like()
    assert stage_from_dict({}) == p615_like()
    assert stage_from_dict({"stage": {}, "axis": {"x": {}}}) == p615_like()


# ---------------------------------------------------------------- good files
def test_partial_files_fall_back_per_key(tmp_path):
    st = load_stage(write(tmp_path, "[stage]\ntravel_um = 100\ndelay_samples = 3\n"
                                    "[axis.y]\nperturbation_um = 0.2\ncoupling = []\n"))
    d = p615_like()
    assert st.travel_um == 100.0 and isinstance(st.travel_um, float)
    assert st.delay_samples == 3 and isinstance(st.delay_samples, int)
    assert st.perturbation_um == (d.perturbation_um[0], 0.2)
    assert st.coupling == (d.coupling[0], ())
    assert st.axes == d.axes
    assert st.notes["travel_um"].startswith("set in") and st.notes["creep"] == d.notes["creep"]


def test_physical_and_modal_forms(tmp_path):
    st = load_stage(write(tmp_path, "[axis.x]\nmass_kg = 0.2\ndamping_N_s_per_m = 40\n"
                                    "stiffness_N_per_m = 1.6e6\n[axis.y]\nnatural_freq_Hz = 600\n"))
    x, y = st.axes
    assert (x.mass_kg, x.damping_N_s_per_m, x.stiffness_N_per_m) == (0.2, 40.0, 1.6e6)
    d = p615_like().axes[1]
    assert y.natural_freq_Hz == pytest.approx(600.0, rel=1e-12)
    assert y.damping_ratio == pytest.approx(d.damping_ratio, rel=1e-12)
    assert y.mass_kg == d.mass_kg
    # only the mass: the default flexure (k, c) keeps, the resonance moves
    st = load_stage(write(tmp_path, "[axis.x]\nmass_kg = 0.4\n"))
    x, d = st.axes[0], p615_like().axes[0]
    assert (x.damping_N_s_per_m, x.stiffness_N_per_m) == (d.damping_N_s_per_m, d.stiffness_N_per_m)
    assert x.natural_freq_Hz == pytest.approx(d.natural_freq_Hz / 2, rel=1e-12)
    assert x.name == "x" and st.axes[1].name == "y"


def test_effects_off_are_applied_last(tmp_path):
    st = load_stage(write(tmp_path, "[stage]\nnoise_rms_um = 0.01\neffects_off = [\"noise\", \"delay\", "
                                    "\"coupling\"]\n"))
    assert st == p615_like().without("noise", "delay", "coupling")
    assert "noise" in st.notes["effects_off"]


def test_hysteresis_file_is_relative_to_the_toml(tmp_path, monkeypatch):
    folder = tmp_path / "cfg"
    write(folder, "", {"models/h.json": dumps_json(MODEL.to_dict())})
    path = write(folder, "[axis.x]\nhysteresis = \"models/h.json\"\n[axis.y]\nhysteresis = \"default\"\n")
    monkeypatch.chdir(tmp_path)                              # not the TOML's folder
    st = load_stage(path)
    assert st.axes[0].hysteresis == MODEL
    assert st.axes[1].hysteresis == p615_like().axes[1].hysteresis
    assert st.notes["hysteresis"].startswith("set in")
    st = load_stage(write(folder, f"[axis.x]\nhysteresis = \"{(folder / 'models' / 'h.json').as_posix()}\"\n"))
    assert st.axes[0].hysteresis == MODEL                    # absolute paths work too


def test_integers_are_accepted_as_numbers():
    st = stage_from_dict({"stage": {"v_min_V": -10, "v_max_V": 100, "slew_V_per_s": 20000}})
    assert (st.v_min_V, st.v_max_V, st.slew_V_per_s) == (-10.0, 100.0, 20000.0)
    assert all(isinstance(v, float) for v in (st.v_min_V, st.v_max_V, st.slew_V_per_s))


# ---------------------------------------------------------------- the schema
def test_docstring_table_documents_every_key():
    doc = config.__doc__
    for section, table in SCHEMA.items():
        assert f"[{section}" in doc
        keys = table if all(isinstance(v, config.Key) for v in table.values()) else \
            {k for sub in table.values() for k in sub}
        for key in keys:
            assert key in doc, key


def test_the_schema_takes_a_new_section(monkeypatch):
    design = {"crossover_Hz": config.Key("number", "positive", doc="PI crossover (Hz)")}
    monkeypatch.setitem(SCHEMA, "design", design)
    out = validate({"design": {"crossover_Hz": 50}, "stage": {"travel_um": 300}}, "d.toml")
    assert out == {"design": {"crossover_Hz": 50.0}, "stage": {"travel_um": 300.0}}
    with pytest.raises(ConfigError, match=r"d\.toml: design\.crossover_Hz must be positive, got -1"):
        validate({"design": {"crossover_Hz": -1}}, "d.toml")
    with pytest.raises(ConfigError, match=r"did you mean 'crossover_Hz'"):
        validate({"design": {"crossover_hz": 1}}, "d.toml")
    # the stage builder ignores sections it does not own
    assert stage_from_dict({"design": {"crossover_Hz": 50}}) == p615_like()


def test_validate_returns_plain_floats_and_tuples():
    out = validate({"stage": {"creep_time_constants_s": [1, 10], "effects_off": ["noise"]},
                    "axis": {"x": {"coupling": [0, 1e-2]}}})
    assert out["stage"]["creep_time_constants_s"] == (1.0, 10.0)
    assert out["stage"]["effects_off"] == ("noise",)
    assert out["axis"]["x"]["coupling"] == (0.0, 0.01)
    # plain Python floats (1 == 1.0 would let integers through the comparisons above)
    assert [type(v) for v in out["stage"]["creep_time_constants_s"] + out["axis"]["x"]["coupling"]] == [float] * 4

import dataclasses
import math

import numpy as np
import pytest

from piezodesign.io import data
from piezodesign.io.data import Measurement, default_dbo_dir, load_dbo, load_measurement
from piezodesign.errors import DataError, PiezoDesignError

N = 60
DT = 0.005


def signals(n=N, t0=0.0):
    t = t0 + np.arange(n) * DT
    u = 1.5 + np.sin(2 * np.pi * 5 * t)
    y = 2 * u - 100
    return t, u, y


def csv_lines(n=N, delimiter=",", t0=0.0):
    """Header "time,u,y,note" then n rows; line k of the file is lines[k - 1]."""
    t, u, y = signals(n, t0)
    rows = [delimiter.join(["time", "u", "y", "note"])]
    rows += [delimiter.join([repr(float(v)) for v in row] + ["ok"]) for row in zip(t, u, y)]
    return rows


def dat_lines(n=N):
    """DBO-like headerless file: col 1 input, col 5 output, others constant."""
    _, u, y = signals(n)
    return ["\t".join(f"{v:.6f}" for v in (a, 0, 0, 0, b, -317.2, -317.2)) for a, b in zip(u, y)]


def set_cell(lines, line_no, column, value, delimiter=","):
    lines = list(lines)
    cells = lines[line_no - 1].split(delimiter if delimiter else None)
    cells[column - 1] = value
    lines[line_no - 1] = (delimiter or "\t").join(cells)
    return lines


def set_dat(line_no, column, value):
    return set_cell(dat_lines(), line_no, column, value, delimiter=None)


def csv_with_times(times):
    _, u, y = signals(len(times))
    return ["time,u,y"] + [",".join(repr(float(v)) for v in row) for row in zip(times, u, y)]


def times_with(line_no, value):
    """Regular times with the value on file line `line_no` (header is line 1) replaced."""
    t = list(np.arange(N) * DT)
    t[line_no - 2] = value
    return csv_with_times(t)


CSV = dict(input="u", output="y", time="time")
DAT = dict(input=1, output=5, rate_Hz=200)

BAD = [
    pytest.param(None, CSV, ["file not found"], id="not-found"),
    pytest.param([], CSV, ["empty"], id="empty"),
    pytest.param(["  ", ""], CSV, ["empty"], id="blank-only"),
    pytest.param(["time,u,y"], CSV, ["no data rows", "line 1"], id="header-only"),
    pytest.param(csv_lines(), dict(CSV, input="v"), ["'v'", "not in the header", "'u'"],
                 id="missing-column"),
    pytest.param(["time,u,u,y"] + csv_lines()[1:], CSV, ["duplicate column name 'u'", "line 1"],
                 id="duplicate-column"),
    pytest.param(csv_lines(), dict(CSV, input=1), ["input=1", "header row", "by name"],
                 id="index-for-csv"),
    pytest.param(dat_lines(), dict(DAT, input=0), ["input column index 0", "from 1"],
                 id="index-0"),
    pytest.param(dat_lines(), dict(DAT, output=8), ["output column 8", "beyond", "7 columns"],
                 id="index-beyond-width"),
    pytest.param(dat_lines(), dict(DAT, output="y"), ["output='y'", "no header row"],
                 id="name-for-headerless"),
    pytest.param(dat_lines(), dict(DAT, input=-1), ["index -1"], id="index-negative"),
    pytest.param(set_cell(csv_lines(), 5, 2, "abc"), CSV, ["line 5", "column 'u'", "'abc'",
                                                           "not a number"], id="non-numeric"),
    pytest.param(set_cell(csv_lines(), 6, 3, ""), CSV, ["line 6", "column 'y'", "not a number"],
                 id="empty-cell"),
    pytest.param(set_dat(7, 5, "abc"), DAT, ["line 7", "column 5", "not a number"],
                 id="non-numeric-headerless"),
    pytest.param(set_cell(csv_lines(), 5, 2, "nan"), CSV, ["line 5", "column 'u'", "not finite"],
                 id="nan"),
    pytest.param(set_dat(9, 1, "inf"), DAT, ["line 9", "column 1", "not finite"], id="inf"),
    pytest.param(set_cell(csv_lines(), 3, 1, "-Infinity"), CSV, ["line 3", "column 'time'",
                                                                 "not finite"], id="-inf-time"),
    pytest.param(csv_lines()[:4] + ["0.1,1.0,2.0"] + csv_lines()[5:], CSV,
                 ["line 5", "short row", "3 cells", "expected 4"], id="short-row"),
    pytest.param(dat_lines()[:10] + [dat_lines()[10] + "\t1.0"] + dat_lines()[11:], DAT,
                 ["line 11", "long row", "8 cells", "expected 7"], id="long-row"),
    pytest.param(times_with(10, 0.01), CSV, ["line 10", "backwards"], id="time-backwards"),
    pytest.param(times_with(10, 7 * DT), CSV, ["line 10", "repeats"], id="time-repeats"),
    pytest.param(times_with(20, 18.5 * DT), CSV, ["line 20", "irregular sampling"],
                 id="time-irregular"),
    pytest.param(csv_with_times(np.arange(N) * DT * (1 + (np.arange(N) >= 50) * 0.01)), CSV,
                 ["line 52", "irregular"], id="rate-change"),
    pytest.param(csv_lines(n=49), CSV, ["only 49 samples", "min_samples=50"], id="too-few"),
    pytest.param(csv_lines(), dict(CSV, min_samples=1), ["min_samples"], id="min-samples-1"),
    pytest.param(["1.0" + line[line.index("\t"):] for line in dat_lines()], DAT,
                 ["column 1", "input is constant (1)", "no excitation"], id="input-constant"),
    pytest.param(dat_lines(), dict(DAT, output=2), ["column 2", "output is constant",
                                                    "no excitation"], id="output-constant"),
    pytest.param(csv_lines(), dict(CSV, rate_Hz=200), ["exactly one", "both"], id="time-and-rate"),
    pytest.param(csv_lines(), dict(input="u", output="y"), ["exactly one", "neither"],
                 id="no-timebase"),
    pytest.param(dat_lines(), dict(DAT, rate_Hz=0), ["rate_Hz", "positive", "0"], id="rate-0"),
    pytest.param(dat_lines(), dict(DAT, rate_Hz=-200), ["rate_Hz", "-200"], id="rate-negative"),
    pytest.param(dat_lines(), dict(DAT, rate_Hz=math.nan), ["rate_Hz", "nan"], id="rate-nan"),
    pytest.param(dat_lines(), dict(DAT, rate_Hz=math.inf), ["rate_Hz", "inf"], id="rate-inf"),
    pytest.param(dat_lines(), dict(DAT, rate_Hz="fast"), ["rate_Hz", "'fast'"], id="rate-text"),
    pytest.param(csv_lines(), dict(CSV, output="u"), ["input and output", "same column 'u'"],
                 id="same-column-csv"),
    pytest.param(dat_lines(), dict(DAT, output="1"), ["input and output", "same column 1"],
                 id="same-column-headerless"),
    pytest.param(csv_lines(), dict(CSV, time="u"), ["time and input", "same column 'u'"],
                 id="time-is-input"),
]


@pytest.mark.parametrize("lines, kwargs, expected", BAD)
def test_bad_input_raises_data_error(tmp_path, lines, kwargs, expected):
    path = tmp_path / "meas.txt"
    if lines is not None:
        path.write_text("\n".join(lines) + ("\n" if lines else ""))
    with pytest.raises(DataError) as info:
        load_measurement(path, **kwargs)
    message = str(info.value)
    assert str(path) in message
    for part in expected:
        assert part in message
    assert isinstance(info.value, PiezoDesignError) and isinstance(info.value, ValueError)


def test_not_utf8_and_directory(tmp_path):
    path = tmp_path / "binary.dat"
    path.write_bytes(b"\xff\xfe\x00\x81 1 2\n")
    with pytest.raises(DataError, match="not a UTF-8 text file"):
        load_measurement(path, 1, 2, rate_Hz=1)
    with pytest.raises(DataError, match="cannot read file"):
        load_measurement(tmp_path, 1, 2, rate_Hz=1)


def test_headerless_values_and_time_from_rate(tmp_path):
    path = tmp_path / "run.dat"
    path.write_text("\n".join(dat_lines()) + "\n")
    before = (path.read_bytes(), path.stat().st_mtime_ns)
    m = load_measurement(path, 1, 5, rate_Hz=200)
    _, u, y = signals()
    np.testing.assert_allclose(m.input, u, atol=1e-6)
    np.testing.assert_allclose(m.output, y, atol=1e-6)
    np.testing.assert_allclose(m.time_s, np.arange(N) / 200)
    assert len(m) == N and m.sample_rate_Hz == 200.0
    assert (m.source, m.input_name, m.output_name) == (str(path), "column 1", "column 5")
    assert (path.read_bytes(), path.stat().st_mtime_ns) == before
    same = load_measurement(str(path), "1", " 5", rate_Hz="200", min_samples=N)
    np.testing.assert_array_equal(same.output, m.output)


@pytest.mark.parametrize("delimiter", [",", ";", "\t"])
def test_csv_values_and_rate_from_time(tmp_path, delimiter):
    path = tmp_path / "run.csv"
    path.write_text("\n".join(csv_lines(delimiter=delimiter, t0=10.0)) + "\n")
    m = load_measurement(path, "u", "y", time="time")
    t, u, y = signals(t0=10.0)
    np.testing.assert_array_equal(m.time_s, t)
    np.testing.assert_array_equal(m.input, u)
    np.testing.assert_array_equal(m.output, y)
    assert m.sample_rate_Hz == pytest.approx(200.0)
    assert (m.input_name, m.output_name) == ("u", "y")


def test_csv_quoting_bom_crlf_and_blank_lines(tmp_path):
    lines = csv_lines()
    lines[0] = '"time", "u" ,"y","note, free text"'
    path = tmp_path / "run.csv"
    path.write_bytes(("\ufeff" + "\r\n".join(lines[:10] + [""] + lines[10:]) + "\r\n\r\n")
                     .encode("utf-8"))
    m = load_measurement(path, "u", "y", time="time")
    assert len(m) == N
    np.testing.assert_array_equal(m.input, signals()[1])
    path.write_text("\n".join(set_cell(lines[:10] + [""] + lines[10:], 12, 2, "x")))
    with pytest.raises(DataError, match="line 12, column 'u'"):
        load_measurement(path, "u", "y", time="time")


def make_measurement(n=10):
    t = np.arange(n) * 0.01
    return Measurement(t, np.sin(t), np.cos(t), 100.0, "mem", "u", "y")


def test_measurement_is_frozen_and_read_only():
    m = make_measurement()
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.input = np.zeros(10)
    with pytest.raises(ValueError):
        m.input[0] = 1.0
    with pytest.raises(DataError, match="one length"):
        Measurement(np.arange(3), np.arange(3), np.arange(4), 1.0, "mem", "u", "y")


def test_split_by_time():
    m = make_measurement(10)
    train, holdout = m.split(0.3)
    assert (len(train), len(holdout)) == (7, 3)
    np.testing.assert_array_equal(np.concatenate([train.time_s, holdout.time_s]), m.time_s)
    np.testing.assert_array_equal(holdout.output, m.output[7:])
    assert holdout.time_s[0] == m.time_s[7] and holdout.sample_rate_Hz == 100.0
    assert holdout.source == "mem" and holdout.input_name == "u"


@pytest.mark.parametrize("fraction", [0, 1, -0.2, 1.5, math.nan, math.inf, "half", None])
def test_split_rejects_bad_fraction(fraction):
    with pytest.raises(DataError, match="--holdout.*holdout_fraction"):
        make_measurement().split(fraction)


def test_split_rejects_empty_part():
    with pytest.raises(DataError, match="empty part of 3 samples"):
        make_measurement(3).split(0.01)


def test_slice_python_style():
    m = make_measurement(10)
    np.testing.assert_array_equal(m.slice(2, 5).input, m.input[2:5])
    np.testing.assert_array_equal(m.slice(-3, None).time_s, m.time_s[-3:])
    assert len(m.slice(0, 100)) == 10
    with pytest.raises(DataError, match=r"rows \[5:5\] select no samples"):
        m.slice(5, 5)


def _dbo_layout(tmp_path, monkeypatch):
    """A checkout at tmp/checkout (the package file moved there), the working directory at
    tmp/elsewhere/work, no PIEZODESIGN_DBO_DIR; returns the folders searched."""
    monkeypatch.setattr(data, "__file__", str(tmp_path / "checkout" / "piezodesign" / "io" / "data.py"))
    cwd = tmp_path / "elsewhere" / "work"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    monkeypatch.delenv(data.DBO_ENV_VAR, raising=False)
    return {"env": tmp_path / "env", "beside_checkout": tmp_path / "shared" / "data" / "dbo",
            "beside_cwd": tmp_path / "elsewhere" / "shared" / "data" / "dbo"}


def _holds_dbo(folder):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "Model_Vi_Do.dat").write_text("")
    return folder


def test_default_dbo_dir_env_var_then_cwd(tmp_path, monkeypatch):
    where = _dbo_layout(tmp_path, monkeypatch)
    assert default_dbo_dir() is None
    (tmp_path / "elsewhere" / "shared" / "data" / "dbo").mkdir(parents=True)
    assert default_dbo_dir() is None                        # a folder without the file is no match
    _holds_dbo(where["beside_cwd"])
    assert default_dbo_dir() == where["beside_cwd"]
    monkeypatch.setenv(data.DBO_ENV_VAR, str(_holds_dbo(where["env"])))
    assert default_dbo_dir() == where["env"]               # the variable comes first
    monkeypatch.setenv(data.DBO_ENV_VAR, str(tmp_path / "nowhere"))
    assert default_dbo_dir() == where["beside_cwd"]        # a variable naming no data falls through


def test_default_dbo_dir_beside_the_checkout_before_the_cwd(tmp_path, monkeypatch):
    where = _dbo_layout(tmp_path, monkeypatch)
    _holds_dbo(where["beside_cwd"])
    _holds_dbo(where["beside_checkout"])
    assert default_dbo_dir() == where["beside_checkout"]


def test_load_dbo_not_found_says_where(tmp_path, monkeypatch):
    with pytest.raises(DataError, match="Model_Vi_Do.dat: file not found"):
        load_dbo(tmp_path)
    monkeypatch.setattr(data, "_dbo_candidates", lambda: [tmp_path / "a", tmp_path / "b"])
    with pytest.raises(DataError) as info:
        load_dbo()
    assert str(tmp_path / "a") in str(info.value) and str(tmp_path / "b") in str(info.value)
    assert "PIEZODESIGN_DBO_DIR" in str(info.value)


def test_real_dbo_data(dbo_dir):
    runs = load_dbo(dbo_dir)
    model, test = runs["model"], runs["test"]
    assert (len(model), len(test)) == (8027, 14155)
    for m, name in ((model, "Model_Vi_Do.dat"), (test, "Test_Vi_Do_Di.dat")):
        assert m.source.endswith(name) and m.sample_rate_Hz == 200.0
        assert m.time_s[0] == 0 and m.time_s[1] == pytest.approx(0.005)
    assert model.input.min() == pytest.approx(0.0) and model.input.max() == pytest.approx(3.6)
    assert model.output[0] == pytest.approx(-123.059139)
    steady = model.slice(3151, 3151 + 200).output
    assert -120 < steady.min() < steady.max() < -73

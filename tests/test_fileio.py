import json
import os

import numpy as np
import pytest

from piezodesign.io import files as fileio
from piezodesign.errors import DataError, PiezoDesignError
from piezodesign.io.files import dumps_json, load_json, loads_json, safe_output_path, write_atomic


def test_write_atomic_creates_parents_and_replaces(tmp_path):
    path = tmp_path / "a" / "b" / "out.txt"
    write_atomic(path, "µm\n")
    assert path.read_bytes() == "µm\n".encode("utf-8")
    write_atomic(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert os.listdir(path.parent) == ["out.txt"]


class BadText(str):
    def encode(self, *args, **kwargs):
        raise RuntimeError("encoding failed")


@pytest.mark.parametrize("data, error", [(BadText("new"), RuntimeError), (42, TypeError)],
                         ids=["encode-raises", "not-bytes"])
def test_write_atomic_bad_data_keeps_old_file(tmp_path, data, error):
    path = tmp_path / "report.json"
    path.write_text("old")
    with pytest.raises(error):
        write_atomic(path, data)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["report.json"]


@pytest.mark.parametrize("step", ["fsync", "replace"])
def test_write_atomic_failure_mid_way_keeps_old_file(tmp_path, monkeypatch, step):
    path = tmp_path / "report.json"
    path.write_text("old")

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(fileio.os, step, fail)
    with pytest.raises(OSError, match="disk full"):
        write_atomic(path, "new" * 1000)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["report.json"]


def test_dumps_json_converts_numpy():
    obj = {"b": np.float64(1.5), "a": np.arange(3), "c": (np.int32(2), np.bool_(True)),
           41: {"m": np.array([[1.0, 2.0]])}, "s": np.str_("x"), "n": None}
    text = dumps_json(obj, sort_keys=True)
    assert json.loads(text) == {"a": [0, 1, 2], "b": 1.5, "c": [2, True], "41": {"m": [[1.0, 2.0]]},
                                "s": "x", "n": None}
    assert text.startswith('{\n  "41"')
    assert list(json.loads(dumps_json({"z": 1, "a": 2}))) == ["z", "a"]


@pytest.mark.parametrize("obj, expected", [
    ({"metrics": {"exp41": {"rms_um": float("nan")}}}, "metrics.exp41.rms_um is NaN"),
    ({"trace": np.array([0.0, 1.0, np.inf])}, "trace[2] is Infinity"),
    ({"gain": np.float32(-np.inf)}, "gain is -Infinity"),
    ([{"x": [1, np.nan]}], "[0].x[1] is NaN"),
    (np.nan, "value is NaN"),
])
def test_dumps_json_rejects_non_finite(obj, expected):
    with pytest.raises(DataError) as info:
        dumps_json(obj)
    assert expected in str(info.value)
    assert isinstance(info.value, PiezoDesignError)


@pytest.mark.parametrize("obj, expected", [({"p": {1, 2}}, "p: set"),
                                           ({"q": {(1, 2): 3}}, r"q: key \(1, 2\) is a tuple")])
def test_dumps_json_rejects_unserialisable(obj, expected):
    with pytest.raises(TypeError, match=expected):
        dumps_json(obj)


@pytest.mark.parametrize("text, expected", [
    ('{"a": NaN}', "a is NaN"),
    ('{"a": {"b": [1, Infinity]}}', "a.b[1] is Infinity"),
    ('{"a": -Infinity}', "a is -Infinity"),
    ('{"a": 1e999}', "a is 1e999"),
    ('{"a": 1, "a": 2}', "duplicate key 'a'"),
    ('{"x": {"k": 1, "k": 1}}', "duplicate key 'k'"),
    ('{\n  "a": 1,\n  "b": \n}', "line 4, column 1: invalid JSON"),
])
def test_loads_json_strict(text, expected):
    with pytest.raises(DataError) as info:
        loads_json(text, source="cfg.json")
    assert "cfg.json" in str(info.value) and expected in str(info.value)


def test_json_round_trip(tmp_path):
    obj = {"name": "exp41", "rms_um": np.float64(0.125), "trace": np.linspace(0, 1, 5),
           "nested": {"ok": True, "list": [1, "two", None]}}
    path = tmp_path / "out" / "r.json"
    write_atomic(path, dumps_json(obj))
    back = load_json(path)
    assert back == loads_json(dumps_json(obj)) == json.loads(dumps_json(obj))
    assert back["trace"] == [0.0, 0.25, 0.5, 0.75, 1.0] and back["rms_um"] == 0.125


def test_load_json_errors(tmp_path):
    with pytest.raises(DataError, match="missing.json: file not found"):
        load_json(tmp_path / "missing.json")
    path = tmp_path / "bad.json"
    path.write_text('{"a": NaN}')
    with pytest.raises(DataError, match="bad.json: a is NaN"):
        load_json(path)


def test_safe_output_path_inside(tmp_path):
    assert safe_output_path(tmp_path, "fig.pdf") == tmp_path.resolve() / "fig.pdf"
    expected = tmp_path.resolve() / "sub" / "fig.pdf"
    assert safe_output_path(str(tmp_path), "sub/../sub/fig.pdf") == expected


@pytest.mark.parametrize("name, expected", [
    ("../x.pdf", "escapes"),
    ("sub/../../x.pdf", "escapes"),
    ("/etc/x.pdf", "must be relative"),
    ("", "escapes"),
    (".", "escapes"),
    ("link/x.pdf", "escapes"),
])
def test_safe_output_path_escape(tmp_path, name, expected):
    out = tmp_path / "out"
    out.mkdir()
    (out / "link").symlink_to(tmp_path)
    with pytest.raises(DataError, match=expected):
        safe_output_path(out, name)

"""`piezodesign identify` end to end."""

import json
import subprocess
import sys

import numpy as np
import pytest

from piezodesign.io import files as fileio
from piezodesign.cli import main
from piezodesign.hysteresis.model import PrandtlIshlinskii

FS = 500.0
KEYS = {"train_rms_pct", "train_max_pct", "holdout_rms_pct", "holdout_max_pct", "solve_s",
        "solver_status", "model_kind", "operators", "lag_samples"}


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory):
    """A CSV record of an asymmetric model, 1 sensor sample after the input."""
    t = np.arange(3000) / FS
    v = 50 + 40 * (0.7 + 0.3 * np.cos(2 * np.pi * 0.2 * t)) * np.sin(2 * np.pi * t)
    r = np.arange(6) / 6 * np.ptp(v) / 2
    true = PrandtlIshlinskii(r, [0.2, 0.1, 0.08, 0.05, 0.04, 0.02], [10.0], [0.2])
    y = np.concatenate([[0.0], true.evaluate(v)[:-1]])
    path = tmp_path_factory.mktemp("data") / "stage x.csv"
    rows = "\n".join(f"{a:.6f},{b:.9f},{c:.9f}" for a, b, c in zip(t, v, y))
    path.write_text("time_s,command_V,position_um\n" + rows + "\n")
    return path


def identify(csv_file, *extra):
    return main(["identify", str(csv_file), "--input", "command_V", "--output", "position_um",
                 "--time", "time_s", *extra])


def test_json_figures_and_model_file_round_trip(csv_file, tmp_path, capsys):
    out = tmp_path / "model.json"
    code = identify(csv_file, "--model", "asymmetric", "--operators", "6", "--holdout", "0.3",
                    "--lag", "auto", "--json", "-o", str(out))
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads(captured.out)
    assert KEYS <= set(summary)
    assert summary["model_kind"] == "asymmetric" and summary["operators"] == 6
    assert summary["lag_samples"] == 1
    assert summary["train_rms_pct"] < 0.2 and summary["holdout_rms_pct"] < 1.0
    written = PrandtlIshlinskii.from_dict(fileio.load_json(out))
    assert written == PrandtlIshlinskii.from_dict(summary["model"])
    assert summary["model_file"] == str(out)


def test_table_output(csv_file, capsys):
    assert identify(csv_file, "--operators", "6", "--holdout", "0.25", "--no-joint") == 0
    text = capsys.readouterr().out
    assert "classical" in text and "training" in text and "holdout (not fitted)" in text
    assert "% of output range" in text


@pytest.mark.parametrize("args, needle", [
    (["identify", "missing.csv", "--input", "a", "--output", "b", "--rate", "10"], "missing.csv"),
    (["identify", "{csv}", "--input", "volts", "--output", "position_um", "--rate", "10"],
     "'volts'"),
    (["identify", "{csv}", "--input", "command_V", "--output", "position_um", "--rate", "10",
      "--lag", "soon"], "--lag"),
    (["identify", "{csv}", "--input", "command_V", "--output", "position_um", "--rate", "10",
      "--holdout", "1.5"], "--holdout"),
    (["identify", "{csv}", "--input", "command_V", "--output", "position_um", "--rate", "10",
      "--warmup", "-1"], "--warmup"),
    (["identify", "{csv}", "--input", "command_V", "--output", "position_um", "--rate", "10",
      "-o", "{csv}"], "overwrite the input"),
])
def test_bad_input_exits_2_with_a_message(csv_file, capsys, args, needle):
    args = [a.replace("{csv}", str(csv_file)) for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("piezodesign: error: ") and needle in err


def test_usage_errors_and_help(capsys):
    assert main(["identify", "x.csv", "--rate", "10"]) == 2          # argparse: no --input
    assert "--input" in capsys.readouterr().err
    assert main([]) == 2
    assert main(["identify", "--help"]) == 0
    text = capsys.readouterr().out
    assert "example:" in text and "percent of the output range" in text
    assert "start-up transient" in text and "'auto'" in text


def test_plain_command_serves_the_measured_dbo_record(dbo_dir, capsys):
    """The plain command a new user types, on real data: the figures the defaults must meet."""
    path = dbo_dir / "Model_Vi_Do.dat"
    code = main(["identify", str(path), "--input", "1", "--output", "5", "--rate", "200",
                 "--model", "asymmetric", "--holdout", "0.5", "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    s = json.loads(captured.out)
    print({k: s[k] for k in ("lag_samples", "lags_searched", "train_rms_pct", "train_max_pct",
                             "holdout_rms_pct", "holdout_max_pct", "excluded", "dominant")})
    assert s["holdout_rms_pct"] <= 1.0 and s["holdout_max_pct"] <= 3.0
    # the lag is estimated, and not at the edge of the range searched
    assert s["lag_samples"] >= 1
    assert s["lag_samples"] < s["lags_searched"][1]
    # the start-up transient (the README: the first ten rows) is excluded, and said so
    (ex,) = s["excluded"]
    assert ex["part"] == "train" and ex["start_row"] == 0 and 10 <= ex["stop_row"] <= 40
    assert "start-up transient" in ex["reason"]
    # the training max is within 3x the RMS, or the output says which samples dominate it
    if s["train_max_pct"] > 3 * s["train_rms_pct"]:
        assert s["dominant"] and any("exceeds 3x the RMS" in n for n in s["notes"])
        assert any(d["start_s"] <= s["train_max_s"] <= d["stop_s"] for d in s["dominant"])
    else:
        assert s["dominant"] == []
    assert s["n_train"] + ex["stop_row"] == 4014 and s["n_holdout"] == 4013


def test_python_dash_m(csv_file):
    proc = subprocess.run(
        [sys.executable, "-m", "piezodesign", "identify", str(csv_file), "--input", "command_V",
         "--output", "position_um", "--time", "time_s", "--operators", "6", "--no-joint",
         "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert KEYS <= set(json.loads(proc.stdout))      # stdout holds nothing but the JSON

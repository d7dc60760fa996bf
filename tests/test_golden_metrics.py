"""The default report's metrics held to their recorded values (tests/golden/paper_report_metrics.json).

The golden file is the metrics JSON of the default report (default stage, every task, the
DBO data, the ablation, SOURCE_DATE_EPOCH = ``conftest.REPORT_EPOCH``), recorded before the
report was split into a package.  Any figure that moves, and any key added or removed,
fails this test with its dotted key, so that a restructure shows it moved nothing, and
later work shows what it moved.  A change meant to move figures re-records the file
(``python tests/test_golden_metrics.py --record``) and says why in its commit.

Tolerances, by what produces the number:

* counts, integers, strings (the summary's sentences included), booleans (verdicts) and
  None: exact;
* stage parameters, the paper's tables and the thresholds (inputs, copied through):
  relative 1e-12;
* identified and designed quantities (hysteresis fits from the casadi QP/NLP, dynamics and
  coupling fits from least squares, gains and margins from python-control, the stability
  conditions): relative 1e-7 -- deterministic, but an optimiser's converged point and a
  LAPACK solve can move in the last digits with another BLAS build or CPU; a change in
  the method moves them far more;
* closed-loop runs (experiments, ablation, Fig. 3, the Lyapunov check and the summary's
  ratios of run metrics): relative 2e-4 with an absolute floor of 1e-9 (for shares that
  are zero) -- about 19 000 control periods through sliding-mode switching and adaptation
  amplify a last-digit difference of the identified model or of a libm/BLAS call; on one
  machine the runs are bit-identical (test_two_builds_give_the_same_bytes), and every real
  change of a controller, reference, simulator or metric moves them by far more than that.
"""

import json
import math
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parent / "golden" / "paper_report_metrics.json"

#: (dotted key prefix, relative tolerance, absolute tolerance); the first matching prefix wins
TOLERANCES = (
    ("stage.", 1e-12, 0.0),
    ("design.paper_table", 1e-12, 0.0),
    ("summary.thresholds.", 1e-12, 0.0),
    ("report.design_spec.", 1e-12, 0.0),
    ("experiments.", 2e-4, 1e-9),
    ("ablation.", 2e-4, 1e-9),
    ("coupling_effect.", 2e-4, 1e-9),
    ("stability.lyapunov", 2e-4, 1e-9),          # the Lyapunov check and its run's metrics
    ("stability.certificate", 2e-4, 1e-9),       # the certificate beside its runs' measurements
    ("summary.derived.", 2e-4, 1e-9),
    ("unseen.", 2e-4, 1e-9),                     # closed-loop runs the design has not seen
    ("corners.", 1e-7, 1e-12),                   # margins at the corners, from python-control
    ("identification.", 1e-7, 1e-12),
    ("linear_model.", 1e-7, 1e-12),
    ("design.axes.", 1e-7, 1e-12),
    ("stability.", 1e-7, 1e-12),
)

#: Values that depend on the machine or the release, not on the computation: compared as given.
NORMALISE = {
    # an absolute path on the machine that built it: its file name is the figure
    "identification.dbo.source": lambda v: Path(v).name,
}
#: Keys whose value is checked against its source instead of the golden file.
NOT_GOLDEN = {"report.package_version"}


def tolerance(key):
    """``(rel, abs)`` of a float at dotted ``key`` (see the module docstring)."""
    for prefix, rel, abs_ in TOLERANCES:
        if key.startswith(prefix):
            return rel, abs_
    raise AssertionError(f"no tolerance class for float {key!r}: add its prefix to TOLERANCES")


def flatten(obj, key=""):
    """``{dotted key: leaf}``; empty dicts and lists are leaves (their emptiness is the value)."""
    if isinstance(obj, dict) and obj:
        out = {}
        for k, v in obj.items():
            out.update(flatten(v, f"{key}.{k}" if key else str(k)))
        return out
    if isinstance(obj, list) and obj:
        out = {}
        for i, v in enumerate(obj):
            out.update(flatten(v, f"{key}.{i}"))
        return out
    return {key: obj}


def differences(golden, new):
    """Every difference between two metrics dicts, as readable lines (empty when they agree)."""
    g, n = flatten(golden), flatten(new)
    lines = []
    removed = sorted(set(g) - set(n) - NOT_GOLDEN)
    added = sorted(set(n) - set(g) - NOT_GOLDEN)
    if removed:
        lines.append(f"keys removed ({len(removed)}): " + ", ".join(removed))
    if added:
        lines.append(f"keys added ({len(added)}): " + ", ".join(added))
    for key in sorted(set(g) & set(n) - NOT_GOLDEN):
        a, b = g[key], n[key]
        if key in NORMALISE:
            a, b = NORMALISE[key](a), NORMALISE[key](b)
        if isinstance(a, float) and isinstance(b, (int, float)) and not isinstance(b, bool):
            rel, abs_ = tolerance(key)
            if not math.isclose(a, b, rel_tol=rel, abs_tol=abs_):
                lines.append(f"{key}: golden {a!r}, new {b!r} (relative change "
                             f"{abs(b - a) / max(abs(a), 1e-300):.3g}, tolerance {rel:g})")
        elif type(a) is not type(b) or a != b:
            lines.append(f"{key}: golden {a!r}, new {b!r}")
    return lines


@pytest.mark.slow
def test_default_report_metrics_match_the_golden_file(built):
    from piezodesign import __version__
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    new = built.result.metrics
    assert new["report"]["package_version"] == __version__
    problems = differences(golden, new)
    assert not problems, f"{len(problems)} differences from {GOLDEN.name}:\n" + "\n".join(problems[:60])


# ---------------------------------------------------------------- the comparison itself
def test_comparison_names_a_moved_figure_and_keys_added_or_removed():
    golden = {"experiments": {"circle": {"rms_um": 0.1, "n": 3, "ok": True}},
              "stage": {"travel_um": 100.0}, "summary": {"statements": [{"finding": "a"}]}}
    assert differences(golden, json.loads(json.dumps(golden))) == []
    new = json.loads(json.dumps(golden))
    new["experiments"]["circle"]["rms_um"] = 0.1 * (1 + 1e-5)           # within the closed-loop tolerance
    assert differences(golden, new) == []
    new["experiments"]["circle"]["rms_um"] = 0.1 * (1 + 1e-3)
    (line,) = differences(golden, new)
    assert line.startswith("experiments.circle.rms_um: golden 0.1, new 0.1001")
    new = json.loads(json.dumps(golden))
    new["stage"]["travel_um"] = 100.0 * (1 + 1e-9)                      # inputs are held to 1e-12
    assert differences(golden, new)[0].startswith("stage.travel_um: golden 100.0")
    new = json.loads(json.dumps(golden))
    new["experiments"]["circle"]["ok"] = False
    new["experiments"]["circle"]["n"] = 4
    new["summary"]["statements"][0]["finding"] = "b"
    assert differences(golden, new) == ["experiments.circle.n: golden 3, new 4",
                                        "experiments.circle.ok: golden True, new False",
                                        "summary.statements.0.finding: golden 'a', new 'b'"]
    new = json.loads(json.dumps(golden))
    del new["experiments"]["circle"]["n"]
    new["experiments"]["circle"]["max_um"] = 0.3
    assert differences(golden, new) == ["keys removed (1): experiments.circle.n",
                                        "keys added (1): experiments.circle.max_um"]
    with pytest.raises(AssertionError, match="no tolerance class"):
        differences({"elsewhere": 1.0}, {"elsewhere": 2.0})


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    # one BLAS thread, as the test suite runs (tests/conftest.py, piezodesign.threads): a record made with
    # the default threads differs from what the test computes by about 1 % in the identified models
    from piezodesign.threads import pin_blas_threads
    assert pin_blas_threads(), "numpy was imported before the record could pin its BLAS threads"
    import os
    os.environ["SOURCE_DATE_EPOCH"] = "1700000000"
    from piezodesign.study.report import build_report
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        r = build_report(out=Path(tmp) / "paper_report.pdf", quiet=True)
    GOLDEN.write_text(json.dumps(r.metrics, indent=1) + "\n", encoding="utf-8")
    print(f"recorded {GOLDEN}")

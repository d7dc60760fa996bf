"""A report on a stage whose sliding-mode design is refused: still written, partial, and saying so.

The default stage with a sensitivity peak of at most 1.02 asked of every loop (``[design]``): no
SMC+RBF meets it over the default uncertainty set (its integral action has a floor, and the
least damped corner's resonance reaches the limit), while the PD and the PI do, with small gains.  The
report is built once (one task, no ablation, no measured data) and read back from the PDF with
the test extras' extractor (pypdf).
"""

import argparse
import json
import re
from pathlib import Path

import pytest
from pypdf import PdfReader

from piezodesign.cli import report as report_cli
from piezodesign.cli.common import EXIT_PARTIAL
from piezodesign.study import report

DEFAULT_TOML = Path(__file__).resolve().parents[1] / "reports" / "p615_default.toml"
#: A sensitivity peak the sliding-mode loop cannot keep at every corner, the comparators can.
MAX_SENSITIVITY = 1.02


def _text(path):
    """Every page's text (pypdf), whitespace collapsed."""
    return [" ".join(p.extract_text().replace("\u2212", "-").split()) for p in PdfReader(str(path)).pages]


@pytest.fixture(scope="module")
def refused_report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("refused")
    config = folder / "stage.toml"
    config.write_text(DEFAULT_TOML.read_text() + f"\n[design]\nmax_sensitivity = {MAX_SENSITIVITY}\n")
    result = report.build_report(config, folder / "r.pdf", tasks=["circle"], dbo_dir=False, ablation=False,
                                 quiet=True)
    return result, _text(result.pdf_path)


@pytest.mark.slow
def test_a_refused_design_still_gives_a_report_that_says_so(refused_report):
    result, pages = refused_report
    m = result.metrics
    assert m["report"]["partial"] is True
    assert set(m["refused"]) == {"SMC+RBF", "SMC alone", "SMC+RBF paper gains"}     # the three need its design
    smc = m["refused"]["SMC+RBF"]
    assert smc["design"] == "SMC+RBF" and m["refused"]["SMC alone"]["design"] == "SMC+RBF"
    assert smc["limits"]["max_sensitivity"] == MAX_SENSITIVITY
    # the design's error names the limit, where it fails, and the best reached there
    assert "Ms <= 1.02" in smc["error"] and "at corner" in smc["error"]
    best = re.search(r"reaches GM (?:[\d.]+|inf) dB, PM (?:[\d.]+|inf|nan) deg, Ms ([\d.]+)", smc["error"])
    assert best, smc["error"]
    best_ms = f"Ms {best.group(1)}"
    for label in ("SMC+RBF", "SMC alone", "SMC+RBF paper gains"):
        assert m["experiments"]["circle"]["controllers"][label]["status"] == "refused"
    assert "refused" in m["stability"]

    # the summary states it, with the limit and the best reached
    summary = pages[m["report"]["pages"].index(report.render.SUMMARY_TITLE)]
    assert "Partial report: SMC+RBF, SMC alone, SMC+RBF paper gains could not be designed" in summary
    assert "Ms <= 1.02 over every corner of the uncertainty set" in summary and best_ms in summary
    refused_statement = next(s for s in m["summary"]["statements"] if s["id"] == "refused")
    assert refused_statement["agrees"] is None and "partial" in refused_statement["finding"]
    assert not any(s["id"].startswith("precise_") or s["id"] == "stability" for s in m["summary"]["statements"])

    # the refused controller's pages say so; the other controllers' pages carry their runs
    titles = m["report"]["pages"]
    for key in ("(Fig. 19)", "(Fig. 20)", "2. The designed SMC+RBF loop", "6. Stability: eta2"):
        k = next(i for i, t in enumerate(titles) if key in t)
        assert "Refused: SMC+RBF" in pages[k] and best_ms in pages[k], key
    k = next(i for i, t in enumerate(titles) if "5. The paper's gains" in t)
    assert "Refused: SMC+RBF paper gains" in pages[k]

    comparison = pages[next(i for i, t in enumerate(titles) if t.startswith("11. Every controller"))]
    for label in ("PD", "PI"):
        entry = m["experiments"]["circle"]["controllers"][label]
        assert entry["status"] == "ok"
        for axis in "xy":
            rms = format(entry["axes"][axis]["rms_um"], ".3g")
            assert re.search(rf"{re.escape(label)} circle {axis.upper()} {re.escape(rms)}\b", comparison), (label, axis)
    assert re.search(r"SMC\+RBF circle - refused", comparison)
    gains = pages[next(i for i, t in enumerate(titles) if t.startswith("5. Designed gains"))]
    assert "SMC+RBF: refused" in gains
    assert format(m["design"]["axes"]["x"]["pi"]["ki"], ".4g") in gains
    # the corners and the runs the design has not seen are there for the comparators
    assert set(m["corners"]["axes"]["x"]) == {"PD", "PI"}
    assert m["unseen"]["controllers"] == ["PD", "PI"]
    assert not m["report"].get("layout_overflow")


@pytest.mark.slow
def test_the_exit_code_says_the_report_is_partial(refused_report, monkeypatch, capsys):
    result, _ = refused_report
    parser = argparse.ArgumentParser(prog="piezodesign")
    sub = parser.add_subparsers(dest="command")
    command = sub.add_parser(report_cli.NAME)
    report_cli.configure(command)
    monkeypatch.setattr(report_cli, "build_report", lambda config, out, **kw: result)
    assert report_cli.run(parser.parse_args(["report", "stage.toml", "--quiet"])) == EXIT_PARTIAL == 3
    out = capsys.readouterr().out
    assert "(partial)" in out and "refused: SMC+RBF (axis x)" in out
    assert report_cli.run(parser.parse_args(["report", "stage.toml", "--json"])) == EXIT_PARTIAL
    doc = json.loads(capsys.readouterr().out)
    assert doc["partial"] is True and set(doc["refused"]) == set(result.metrics["refused"])
    assert "exit codes" in report_cli.HELP and "3" in report_cli.HELP.split("exit codes", 1)[1]

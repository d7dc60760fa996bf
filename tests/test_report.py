"""The paper report: pages, metadata, the metrics file, printed numbers, determinism, atomic writes.

The whole report is built once per session (``built``, tests/conftest.py, shared with the
golden metrics test); at the same time a second, independent process builds it again with
the same SOURCE_DATE_EPOCH, for the determinism check.  The other tests reuse the built
report, its data, or monkeypatch the pipeline, so that nothing else runs the study.
"""

import argparse
import copy
import io
import json
import math
import os
import re
from pathlib import Path

import pytest
from pypdf import PdfReader

from piezodesign.io import files as fileio
from piezodesign.cli import report as report_cli
from piezodesign.study import report
from piezodesign.errors import ConfigError, DataError


SECTIONS = ("Summary", "1. The stage", "2. The linearised model", "3. Hysteresis identification on the simulated",
            "3. Hysteresis identification on measured data", "4. Inverse feedforward alone",
            "5. Designed gains", "5. The paper's gains as written", "6. Stability",
            "7. The effect of axis coupling (Fig. 3)", "(Fig. 11)", "(Fig. 12)", "(Fig. 13)", "(Fig. 14)",
            "(Fig. 16)", "(Fig. 17)", "(Fig. 18)", "(Fig. 19)", "(Fig. 20)", "11. Every controller on every task",
            "12. Ablation", "14. Margins at the corners", "15. Runs the design has not seen: steps",
            "16. Runs the design has not seen: a band-limited random", "17. Runs the design has not seen: tracking")

def _page_count(pdf_bytes):
    """Page objects in the file (``/Type /Page``, not ``/Pages``): matplotlib leaves them uncompressed."""
    return len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", pdf_bytes))


def _info(pdf_bytes, key):
    m = re.search(rb"/" + key.encode() + rb" \(((?:\\.|[^\\)])*)\)", pdf_bytes)
    assert m, f"no /{key} in the document information"
    return re.sub(rb"\\(.)", rb"\1", m.group(1)).decode("latin-1")


def _pdf_text(path, page):
    """The text of one page (1-based), extracted with pypdf (the test extras)."""
    out = PdfReader(str(path)).pages[page - 1].extract_text()
    return out.replace("\u2212", "-")


# ---------------------------------------------------------------- pages and metadata
@pytest.mark.slow
def test_page_count_and_titles(built):
    r = built.result
    pdf = r.pdf_path.read_bytes()
    assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
    assert _page_count(pdf) == r.n_pages == len(r.pages) == r.metrics["report"]["n_pages"]
    assert r.n_pages >= 20
    assert list(r.pages) == r.metrics["report"]["pages"]
    for s in SECTIONS:
        assert any(s in t for t in r.pages), f"no page titled with {s!r}"
    assert not r.metrics["report"].get("layout_overflow"), "text ran past the bottom of a page"


@pytest.mark.slow
def test_every_page_shows_its_title(built):
    for k, title in enumerate(built.result.pages, start=1):
        text = " ".join(_pdf_text(built.result.pdf_path, k).split())
        assert " ".join(title.split()) in text, f"page {k}: {title!r} not found"
        assert f"page {k} of {built.result.n_pages}" in text


@pytest.mark.slow
def test_pdf_metadata(built):
    pdf = built.result.pdf_path.read_bytes()
    assert _info(pdf, "Title").startswith("piezodesign paper report: default P-615-like stage")
    assert _info(pdf, "Author") == "piezodesign"
    assert _info(pdf, "Creator").startswith("piezodesign ")
    assert _info(pdf, "CreationDate") == "D:20231114221320Z"          # from SOURCE_DATE_EPOCH
    assert built.result.metrics["report"]["creation_date"] == "2023-11-14T22:13:20+00:00"


# ---------------------------------------------------------------- the metrics file
def _walk_numbers(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _walk_numbers(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _walk_numbers(v, path + (i,))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


@pytest.mark.slow
def test_metrics_file_schema(built):
    M = fileio.load_json(built.result.metrics_path)          # strict: no NaN, Infinity, duplicates
    assert M == built.result.metrics
    assert M["schema"] == report.SCHEMA
    for key in ("report", "stage", "identification", "linear_model", "design", "stability",
                "coupling_effect", "experiments", "ablation", "summary"):
        assert isinstance(M[key], dict), key
    assert all(math.isfinite(v) for _, v in _walk_numbers(M))
    tasks = M["report"]["tasks"]
    assert tasks == ["sine_y_driven", "multisine", "circle"]
    assert M["refused"] == {} and M["report"]["partial"] is False          # every controller designed
    controllers = ("SMC+RBF", "SMC alone", "SMC+RBF paper gains", "PD", "PI", "Inverse feedforward")
    for t in tasks:
        e = M["experiments"][t]
        assert isinstance(e["title"], str) and e["duration_s"] > e["settle_s"] > 0
        for c in controllers:
            run = e["controllers"][c]
            assert run["status"] == "ok"
            assert set(run["axes"]) == ({"x", "y"} if t == "circle" else {"x"})
            for m in run["axes"].values():
                for k in ("rms_um", "max_um", "chatter_v_per_s", "max_dv_V", "saturated_fraction",
                          "burst_fraction", "crest_factor", "v_cmd_min_V", "v_cmd_max_V"):
                    assert isinstance(m[k], float) and m[k] == m[k], (t, c, k)
                assert 0 <= m["rms_um"] <= m["max_um"]
                assert 0 <= m["saturated_fraction"] <= 1 and 0 <= m["burst_fraction"] <= 1
    for a in ("x", "y"):
        s = M["stability"]["axes"][a]
        assert isinstance(s["ok"], bool)
        assert s["checks"][0]["name"].startswith(f"{a}: eta2 > |P| + delta_eps")
        for c in s["checks"] + s["paper_gains"]["checks"]:
            assert set(c) >= {"name", "value", "sense", "limit", "margin", "ok"}
            assert c["sense"] in (">", "<") and isinstance(c["ok"], bool)
        assert s["bound_um"] == pytest.approx(s["perturbation"]["total_um"] + s["delta_eps_um"])
        assert s["eta2_um"] == s["checks"][0]["value"]
        lyapunov = M["stability"]["lyapunov"][a]
        # ok: V never rose outside its level set; None (not judged) when no sample was outside it
        assert lyapunov["ok"] is (None if lyapunov["n_judged"] == 0 else lyapunov["n_increasing"] == 0)
        assert 0 <= lyapunov["n_increasing"] <= lyapunov["n_judged"]
    for t, per in M["stability"]["certificate"].items():
        for a, e in per.items():            # the certificate's bound beside the measured error, per task
            assert e["n_judged"] > 0 and e["bound_over_measured"] == pytest.approx(
                e["error_bound_um"] / e["measured_max_error_um"])
    dbo = M["identification"]["dbo"]
    assert isinstance(dbo["available"], bool)
    assert ("classical" in dbo and "asymmetric" in dbo) if dbo["available"] else isinstance(dbo["skipped"], str)
    S = M["summary"]
    assert S["thresholds"] == report.THRESHOLDS
    assert S["n_agree"] + S["n_differ"] + S["n_not_judged"] == len(S["statements"]) >= 10
    for st in S["statements"]:
        assert st["agrees"] in (True, False, None) and st["paper"] and st["finding"]
    # one run: the Lyapunov run of validate_study is the circle run of the comparison
    assert M["stability"]["lyapunov_metrics"]["x"]["rms_um"] == \
        M["experiments"]["circle"]["controllers"]["SMC+RBF"]["axes"]["x"]["rms_um"]


@pytest.mark.slow
def test_the_expected_findings_show_in_the_numbers(built):
    """What the study is known to give on the default stage (loose bounds, not golden values)."""
    E = built.result.metrics["experiments"]
    for t, e in E.items():
        c = e["controllers"]
        for a, m in c["SMC+RBF"]["axes"].items():
            assert m["rms_um"] < 0.5, (t, a)
            assert c["SMC alone"]["axes"][a]["rms_um"] > 10 * m["rms_um"]      # the network matters
            assert c["PD"]["axes"][a]["rms_um"] > c["PI"]["axes"][a]["rms_um"]
    statements = {s["id"]: s for s in built.result.metrics["summary"]["statements"]}
    assert statements["paper_gains"]["agrees"] is False                        # Table 1 unstable here
    assert statements["network"]["agrees"] is True


# ---------------------------------------------------------------- printed numbers
@pytest.mark.slow
def test_printed_numbers_are_formatted_from_the_metrics_file(built):
    r = built.result
    M = json.loads(r.metrics_path.read_text())
    assert len(r.printed) > 300
    pages = set(r.pages)
    for page, path, fmt, text in r.printed:
        assert page in pages
        assert format(report.get_path(M, path), fmt) == text, (page, path)
    # the summary's sentences, as written into the file, contain what was printed for them
    summary = " ".join(s["finding"] for s in M["summary"]["statements"])
    for page, path, fmt, text in r.printed:
        if path[:2] == ("summary", "derived"):
            assert text in summary


@pytest.mark.slow
def test_printed_numbers_appear_on_their_pages(built):
    r = built.result
    texts = {t: _pdf_text(r.pdf_path, k) for k, t in enumerate(r.pages, start=1)}
    missing = []
    for page, path, fmt, text in r.printed:
        pattern = r"(?<![\w.])" + re.escape(text) + r"(?![\w])"
        if not re.search(pattern, texts[page]):
            missing.append((page, path, text))
    assert not missing, missing[:10]
    summary = texts["Summary: where the simulation agrees with the paper"]
    assert "[agrees]" in summary and "[differs]" in summary


# ---------------------------------------------------------------- determinism
@pytest.mark.slow
def test_two_builds_give_the_same_bytes(built):
    assert built.twin_returncode == 0, built.twin_stderr[-2000:]
    r = built.result
    assert built.twin_pdf.read_bytes() == r.pdf_path.read_bytes()
    assert built.twin_pdf.with_suffix(".json").read_bytes() == r.metrics_path.read_bytes()


def test_bad_source_date_epoch_is_refused_before_any_work(monkeypatch, tmp_path):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    monkeypatch.setattr(report, "compute_report", _must_not_run)
    with pytest.raises(ConfigError, match="SOURCE_DATE_EPOCH"):
        report.build_report(out=tmp_path / "r.pdf", quiet=True)


# ---------------------------------------------------------------- atomic writes
def _must_not_run(*a, **kw):
    raise AssertionError("the study ran although the output was refused")


@pytest.mark.slow
def test_a_failed_run_leaves_the_earlier_report_untouched(built, tmp_path, monkeypatch):
    # an earlier report at the path, with the DBO section skipped (its page must say so)
    data = copy.copy(built.data)
    data.metrics = copy.deepcopy(built.data.metrics)
    data.metrics["identification"]["dbo"], _ = report.dbo_identification(tmp_path / "no-such-folder")
    pdf, js = report.resolve_outputs("r.pdf", tmp_path)
    first = report.render_report(data, pdf, js)
    assert first.metrics["identification"]["dbo"]["available"] is False
    assert "skipped" in first.metrics["identification"]["dbo"]["skipped"]
    k = next(i for i, t in enumerate(first.pages, 1) if t.startswith("3. Hysteresis identification on measured"))
    assert "Skipped: the DBO data folder was not found" in " ".join(_pdf_text(pdf, k).split())
    before = (pdf.read_bytes(), js.read_bytes())

    # a later step raises: drawing the comparison page, after most pages are done
    import piezodesign.plotting as plotting

    def boom(*a, **kw):
        raise RuntimeError("injected failure while drawing")

    monkeypatch.setattr(plotting, "fig_comparison", boom)
    with pytest.raises(RuntimeError, match="injected"):
        report.render_report(built.data, pdf, js)
    assert (pdf.read_bytes(), js.read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r.pdf"]     # no temporary left

    # an early step raises (the study itself): nothing is written either
    monkeypatch.undo()
    from piezodesign.study import experiments

    def fail(*a, **kw):
        raise RuntimeError("injected failure in the design")

    monkeypatch.setattr(experiments, "design_study", fail)
    with pytest.raises(RuntimeError, match="injected failure in the design"):
        report.build_report(out=pdf, quiet=True)
    assert (pdf.read_bytes(), js.read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "r.pdf"]


def test_dbo_identification_skips_plainly_when_the_data_are_absent(tmp_path):
    d, record = report.dbo_identification(tmp_path)
    assert d["available"] is False and record is None and str(tmp_path) in d["skipped"]
    d, record = report.dbo_identification(False)
    assert d == {"available": False, "skipped": "skipped on request (no measured data used)"}


# ---------------------------------------------------------------- output paths
@pytest.mark.parametrize("name", ["../escape.pdf", "sub/../../escape.pdf", "/tmp/abs.pdf"])
def test_output_names_that_leave_the_folder_are_refused(tmp_path, monkeypatch, name):
    monkeypatch.setattr(report, "compute_report", _must_not_run)
    folder = tmp_path / "reports"
    with pytest.raises(DataError, match="escapes the output folder|must be relative"):
        report.build_report(out=name, out_dir=folder, quiet=True)
    assert not (tmp_path / "escape.pdf").exists()


def test_a_symlink_out_of_the_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compute_report", _must_not_run)
    folder = tmp_path / "reports"
    folder.mkdir()
    (folder / "r.pdf").symlink_to(tmp_path / "elsewhere.pdf")
    with pytest.raises(DataError, match="escapes"):
        report.build_report(out=folder / "r.pdf", quiet=True)
    with pytest.raises(DataError, match="escapes"):
        report.build_report(out="r.pdf", out_dir=folder, quiet=True)


def test_other_bad_outputs_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(report, "compute_report", _must_not_run)
    with pytest.raises(DataError, match="must end in .pdf"):
        report.build_report(out=tmp_path / "r.json", quiet=True)
    cfg = tmp_path / "stage.pdf"
    cfg.write_text("")
    with pytest.raises(DataError, match="overwrite its input"):
        report.build_report(cfg, out=cfg, quiet=True)
    (tmp_path / "dir.pdf").mkdir()
    with pytest.raises(DataError, match="is a folder"):
        report.build_report(out=tmp_path / "dir.pdf", quiet=True)
    pdf, js = report.resolve_outputs(None, tmp_path)
    assert (pdf.name, js.name) == ("paper_report.pdf", "paper_report.json")
    pdf, js = report.resolve_outputs()
    assert pdf == (Path.cwd() / report.DEFAULT_OUT).resolve()


def test_unknown_task_is_refused(monkeypatch):
    with pytest.raises(ConfigError, match="unknown task 'nope'"):
        report.compute_report(tasks=["nope"])


# ---------------------------------------------------------------- progress and the command line
def test_progress_lines_only_when_enabled():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet = io.StringIO()
    p = report.Progress(stream=quiet)                    # not a terminal: silent
    with p.step("a step"):
        pass
    assert quiet.getvalue() == "" and p.timings[0][0] == "a step"
    tty = Tty()
    p = report.Progress(stream=tty)
    p.total = 2
    with p.step("first"):
        pass
    assert tty.getvalue().startswith("piezodesign report [1/2] first ...") and tty.getvalue().endswith(" s\n")
    assert report.Progress(False, stream=Tty()).enabled is False             # --quiet wins


def test_cli_parser_and_command(monkeypatch, capsys, tmp_path):
    parser = argparse.ArgumentParser(prog="piezodesign")
    sub = parser.add_subparsers(dest="command")
    command = sub.add_parser(report_cli.NAME)
    report_cli.configure(command)
    command.set_defaults(handler=report_cli.run)
    args = parser.parse_args(["report", "my.toml", "-o", "x/y.pdf", "--quiet", "--task", "circle",
                              "--no-ablation"])
    assert args.handler is report_cli.run
    assert (args.config, args.out, args.quiet, args.task, args.no_ablation) == ("my.toml", "x/y.pdf", True,
                                                                                 ["circle"], True)
    args = parser.parse_args(["report"])
    assert args.config is None and args.out == str(report.DEFAULT_OUT) and args.task is None
    statements = [{"id": "a", "paper": "claim A", "agrees": True, "finding": "found A"},
                  {"id": "b", "paper": "claim B", "agrees": None, "finding": "found B"}]
    fake_result = report.ReportResult(tmp_path / "r.pdf", tmp_path / "r.json", ("p1", "p2"),
                                      {"summary": {"statements": statements, "n_agree": 1, "n_differ": 0,
                                                   "n_not_judged": 1}}, ())
    seen = {}

    def fake(config, out, **kw):
        seen.update(config=config, out=out, **kw)
        return fake_result

    monkeypatch.setattr(report_cli, "build_report", fake)
    assert report_cli.run(args) == 0
    out = capsys.readouterr().out
    assert "(2 pages)" in out and "claim B" in out
    assert "2 statements are checked against the paper: 1 agrees, 0 differ, 1 is not judged." in out
    assert seen == {"config": None, "out": str(report.DEFAULT_OUT), "tasks": None, "dbo_dir": None,
                    "ablation": True, "quiet": False, "robustness": None}
    assert parser.parse_args(["report", "--robustness", "s/cases.parquet"]).robustness == "s/cases.parquet"
    assert report_cli.run(parser.parse_args(["report", "--json"])) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["pages"] == 2 and doc["summary"] == statements
    with pytest.raises(DataError, match="not a folder"):
        report_cli.run(parser.parse_args(["report", "--data", str(tmp_path / "none")]))

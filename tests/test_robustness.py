"""Robustness studies on a real Dask LocalCluster (two worker processes on loopback).

The cases are short (0.6 s of the circle task) so that the file stays near a minute; the
controllers are designed once for the module on the default stage.
"""

import socket
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from distributed import LocalCluster

from piezodesign.cli import main
from piezodesign.errors import ConfigError
from piezodesign.stage.plant import p615_like
from piezodesign.stage.uncertainty import Perturbation, UncertaintySet
from piezodesign.study.experiments import design_study
from piezodesign.study.robustness import StudyContext, parse_gain_grid, plan_study, summarize
from piezodesign.study.robustness_engine import PARTS, TABLE, connect, read_rows, run_study

DURATION_S = 0.6


@pytest.fixture(scope="module")
def nominal():
    stage = p615_like()
    return stage, design_study(stage)


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as c:
        yield c.scheduler_address


def _plan(stage, seed=3, n=5, **kw):
    return plan_study(stage, UncertaintySet(), n_samples=n, seed=seed, controllers=("SMC+RBF", "PI"),
                      tasks=("circle",), duration_s=DURATION_S, **kw)


@pytest.fixture(scope="module")
def serial_run(nominal, tmp_path_factory):
    stage, design = nominal
    plan = _plan(stage)
    out = tmp_path_factory.mktemp("serial")
    return plan, run_study(plan, StudyContext.of(plan, stage, design), out, serial=True, progress=lambda rows: None)


@pytest.fixture(scope="module")
def dask_run(nominal, cluster, tmp_path_factory):
    stage, design = nominal
    plan = _plan(stage)
    out = tmp_path_factory.mktemp("dask")
    return run_study(plan, StudyContext.of(plan, stage, design), out, scheduler=cluster, batch_size=3,
                     progress=lambda rows: None)


def test_dask_gives_the_rows_of_the_serial_loop(serial_run, dask_run):
    plan, serial = serial_run
    assert dask_run.n_workers == 2 and serial.n_workers == 0
    assert len(dask_run.rows) == len(plan.cases) == 10
    assert pq.read_table(dask_run.table_path).equals(pq.read_table(serial.table_path))
    ok = [r for r in dask_run.rows if r["status"] == "ok"]
    assert ok and all(np.isfinite(r["rms_um"]) and r["rms_um"] > 0 for r in ok)
    # every member is run by both controllers, with the same member and noise seed
    for k in range(5):
        pair = [r for r in dask_run.rows if r["sample"] == k]
        assert [r["controller"] for r in pair] == ["SMC+RBF", "PI"]
        assert pair[0]["mass_factor"] == pair[1]["mass_factor"] and pair[0]["seed"] == pair[1]["seed"]
    assert {r["bound_holds"] for r in dask_run.rows if r["controller"] == "PI"} == {None}
    assert all(isinstance(r["bound_holds"], bool) for r in dask_run.rows if r["controller"] == "SMC+RBF")
    assert not list((dask_run.table_path.parent / PARTS).iterdir())   # merged into the table


def test_every_case_is_timed_where_it_ran(serial_run, dask_run, cluster):
    plan, serial = serial_run
    workers = set(_worker_addresses(cluster))
    for run, where in ((serial, {""}), (dask_run, workers)):
        t = run.timings
        assert [x["case_ids"] for x in t] and all(len(x["case_ids"]) == 1 for x in t)
        assert sorted(x["case_ids"][0] for x in t) == [c.case_id for c in plan.cases]   # warm-up cases not counted
        assert {x["worker"] for x in t} <= where
        for x in t:
            assert 0 < x["cpu_s"] <= x["process_cpu_s"] + 1e-3 and x["cpu_s"] <= x["wall_s"] + 1e-3
            assert x["wait_s"] is not None and 0 <= x["wait_s"] <= x["wall_s"]   # Linux keeps the run-queue delay
            assert x["minor_faults"] is not None and x["minor_faults"] >= 0
        assert run.client_cpu_s > 0
    assert len({x["worker"] for x in dask_run.timings}) == 2                     # both workers ran cases
    # in process, the loop is the process: its CPU covers the cases' CPU
    assert serial.client_cpu_s >= sum(x["cpu_s"] for x in serial.timings) - 1e-3


def _worker_addresses(address):
    from distributed import Client
    with Client(address) as c:
        return list(c.scheduler_info()["workers"])


def test_the_last_batches_are_single_cases_so_workers_finish_together():
    from piezodesign.study.robustness_engine import _batches
    cases = list(range(20))
    b = _batches(cases, 3, 2)
    assert [len(x) for x in b] == [3] * 4 + [1] * 8
    assert [c for x in b for c in x] == cases                                  # every case once, in order
    assert [len(x) for x in _batches(cases, 3, 1)] == [3] * 6 + [2]             # one thread: no tail to even out
    assert [len(x) for x in _batches(cases[:4], 3, 2)] == [1] * 4
    assert _batches(cases, 1, 2) == [[c] for c in cases]


def test_the_local_clusters_workers_reuse_their_memory_case_after_case(nominal, dask_run, tmp_path):
    """Dask's own worker environment (the module's cluster) faults in fresh pages every case; the engine's does not."""
    stage, design = nominal
    plan = _plan(stage)
    ours = run_study(plan, StudyContext.of(plan, stage, design), tmp_path / "ours", workers=1, batch_size=3,
                     progress=lambda rows: None)
    assert pq.read_table(ours.table_path).equals(pq.read_table(dask_run.table_path))
    faults = {name: [x["minor_faults"] for x in run.timings] for name, run in (("dask", dask_run), ("ours", ours))}
    # Dask's fixed 128 KiB mmap threshold maps every large array of a case afresh: each case faults
    # in at least the pages of one (n, 2) float64 record (how many more depends on where the heap
    # was trimmed, so the SMC+RBF cases vary from case to case and run to run)
    record_pages = DURATION_S / stage.control_period_s * 2 * 8 / 4096
    assert min(faults["dask"]) > record_pages, faults
    assert sum(faults["ours"]) < 0.05 * sum(faults["dask"]), faults


def test_cases_are_timed_one_by_one_and_a_members_cases_together_with_redesign(nominal):
    from piezodesign.study.robustness_engine import _units
    stage, _ = nominal
    cases = _plan(stage, n=3).cases                     # SMC+RBF and PI on each of 3 members
    assert [[c.case_id for c in u] for u in _units(cases, False)] == [[c.case_id] for c in cases]
    together = _units(cases[1:], True)                  # a batch may start inside a member
    assert [[c.sample for c in u] for u in together] == [[0], [1, 1], [2, 2]]


def test_the_local_cluster_runs_with_the_engines_dask_settings(monkeypatch):
    import os

    import dask
    from piezodesign.study.robustness_engine import LOCAL_CLUSTER_CONFIG, WORKER_ENVIRON
    keys = sorted(LOCAL_CLUSTER_CONFIG)
    assert dask.config.get("distributed.worker.profile.enabled") is True          # Dask's default, here
    # what an earlier cluster with Dask's settings leaves in this process's environment
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    with connect(workers=1) as client:
        seen = client.run(lambda: [dask.config.get(k) for k in keys])
        assert list(seen.values()) == [[LOCAL_CLUSTER_CONFIG[k] for k in keys]]   # in the worker process
        env = client.run(lambda: {k: os.environ.get(k) for k in WORKER_ENVIRON})
        assert list(env.values()) == [{k: str(v) for k, v in WORKER_ENVIRON.items()}]
        assert client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.WORKER_SATURATION) == 1.0
    assert dask.config.get("distributed.worker.profile.enabled") is True          # not left set in this process
    assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "65536" and "MALLOC_MMAP_THRESHOLD_" not in os.environ


def test_one_seed_gives_the_same_cases_and_results_twice(nominal, cluster, dask_run, tmp_path):
    stage, design = nominal
    plan = _plan(stage)
    assert plan.cases == _plan(stage).cases
    assert plan.cases != _plan(stage, seed=4).cases
    again = run_study(plan, StudyContext.of(plan, stage, design), tmp_path / "again", scheduler=cluster,
                      batch_size=4, progress=lambda rows: None)
    assert pq.read_table(again.table_path).equals(pq.read_table(dask_run.table_path))


def test_resume_runs_only_the_remainder(nominal, cluster, dask_run, tmp_path):
    stage, design = nominal
    plan = _plan(stage)
    ctx = StudyContext.of(plan, stage, design)
    out = tmp_path / "study"
    seen = []

    def stop_after_first_batch(rows):
        seen.append(len(rows))
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(plan, ctx, out, scheduler=cluster, batch_size=4, progress=stop_after_first_batch)
    kept = read_rows(out / TABLE)
    # the finished batch was kept, nothing else
    assert seen[0] >= 1
    assert len(kept) == seen[0]
    assert len(kept) < len(plan.cases)
    with pytest.raises(ConfigError, match="--resume"):
        run_study(plan, ctx, out, scheduler=cluster, progress=lambda rows: None)
    with pytest.raises(ConfigError, match="seed"):
        other = _plan(stage, seed=9)
        run_study(other, StudyContext.of(other, stage, design), out, scheduler=cluster, resume=True,
                  progress=lambda rows: None)
    done = run_study(plan, ctx, out, scheduler=cluster, batch_size=3, resume=True, progress=lambda rows: None)
    assert done.n_run == len(plan.cases) - seen[0]
    assert pq.read_table(done.table_path).equals(pq.read_table(dask_run.table_path))
    finished = run_study(plan, ctx, out, scheduler=cluster, resume=True, progress=lambda rows: None)
    assert finished.n_run == 0


def test_a_failing_case_is_a_row_with_its_reason(nominal, cluster, tmp_path):
    stage, design = nominal
    w = stage.axes[0].hysteresis.weights
    not_invertible = Perturbation(hysteresis_shape=tuple(np.where(w[1:] < 0, 50.0, 1.0)), label="bad shape")
    samples = [Perturbation(label="nominal"), not_invertible, Perturbation(noise_rms_um=1e306, label="huge noise")]
    plan = plan_study(stage, samples=samples, controllers=("SMC+RBF", "PI"), duration_s=DURATION_S)
    r = run_study(plan, StudyContext.of(plan, stage, design), tmp_path / "fail", scheduler=cluster,
                  batch_size=2, progress=lambda rows: None)
    by = {(row["label"], row["controller"]): row for row in r.rows}
    assert len(r.rows) == 6
    assert by["nominal", "SMC+RBF"]["status"] == "ok" and by["nominal", "SMC+RBF"]["bound_holds"] is True
    for c in ("SMC+RBF", "PI"):
        assert by["bad shape", c]["status"] == "bad_sample"
        assert "NotInvertibleError" in by["bad shape", c]["reason"] and by["bad shape", c]["rms_um"] is None
    assert by["huge noise", "SMC+RBF"]["status"] == "diverged"
    assert "SimulationError" in by["huge noise", "SMC+RBF"]["reason"]
    assert by["huge noise", "PI"]["status"] == "unstable" and "exceeds" in by["huge noise", "PI"]["reason"]
    s = summarize(r.rows)
    assert s.failures == {"bad_sample": 2, "diverged": 1, "unstable": 1}
    assert [g["stable"] for g in s.groups] == [pytest.approx(1 / 3)] * 2


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_that_does_not_answer_is_a_clear_error(capsys, tmp_path):
    addr = f"tcp://127.0.0.1:{_free_port()}"
    t = time.perf_counter()
    with pytest.raises(ConfigError, match="no Dask scheduler answered at 'tcp://127.0.0.1:"):
        with connect(scheduler=addr, timeout_s=2.0):
            pass
    assert time.perf_counter() - t < 15
    assert main(["robustness", "--scheduler", addr, "--cases", "1", "-o", str(tmp_path / "x")]) == 2
    assert addr in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_gain_grid_and_pdf(nominal, tmp_path, monkeypatch):
    from pypdf import PdfReader
    from piezodesign.study.robustness_pdf import write_pdf
    stage, design = nominal
    with pytest.raises(ConfigError, match="eta3"):
        parse_gain_grid(["eta3=1,2"])
    with pytest.raises(ConfigError, match="positive"):
        parse_gain_grid(["eta2_um=1,-2"])
    grid = parse_gain_grid(["lambda_per_s=0.5,1", "eta2_um=1,4"])
    plan = plan_study(stage, n_samples=0, controllers=("SMC+RBF", "PI"), gain_grid=grid, duration_s=DURATION_S)
    assert [c.gain_factors for c in plan.cases if c.controller == "SMC+RBF"] == [
        (("lambda_per_s", 0.5), ("eta2_um", 1.0)), (("lambda_per_s", 0.5), ("eta2_um", 4.0)),
        (("lambda_per_s", 1.0), ("eta2_um", 1.0)), (("lambda_per_s", 1.0), ("eta2_um", 4.0))]
    r = run_study(plan, StudyContext.of(plan, stage, design), tmp_path / "g", serial=True, progress=lambda rows: None)
    rows = {(row["gain_lambda_per_s"], row["gain_eta2_um"]): row for row in r.rows}
    assert rows[None, None]["controller"] == "PI"
    # the designed gains meet every condition on the nominal stage; the other points are judged anew
    assert rows[1.0, 1.0]["bound_holds"] is True
    assert rows[1.0, 1.0]["rms_um"] != rows[0.5, 1.0]["rms_um"]
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
    write_pdf(r.rows, tmp_path / "a.pdf")
    write_pdf(r.rows, tmp_path / "b.pdf")
    assert (tmp_path / "a.pdf").read_bytes() == (tmp_path / "b.pdf").read_bytes()
    text = "\n".join(p.extract_text() for p in PdfReader(tmp_path / "a.pdf").pages)
    assert "Robustness study" in text and "Gain sweep" in text and "The worst cases" in text


def test_cli_runs_a_study_on_a_local_cluster(tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["robustness", "--cases", "2", "--duration", str(DURATION_S), "--workers", "2", "-q", "-o", str(out)]
    assert main(args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["cases.parquet", "parts", "robustness.pdf", "study.json"]
    rows = read_rows(out / TABLE)
    assert [(r["controller"], r["task"]) for r in rows] == [("SMC+RBF", "circle"), ("PI", "circle")] * 2
    assert "4 cases in" in capsys.readouterr().out
    assert main(args) == 2                                      # the folder holds a study
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0
    assert "0 run now" in capsys.readouterr().out


def test_the_report_page_of_a_study_table(nominal, tmp_path, capsys):
    import matplotlib.text
    from piezodesign.study.report.compute import ReportData, robustness_table
    from piezodesign.study.report.layout import Page
    from piezodesign.study.report.numbers import Numbers
    from piezodesign.study.report.pages import PAGES, PageContext
    stage, design = nominal
    plan = plan_study(stage, n_samples=2, seed=5, controllers=("SMC+RBF", "PI"), duration_s=DURATION_S)
    r = run_study(plan, StudyContext.of(plan, stage, design), tmp_path / "s", serial=True, progress=lambda rows: None)
    metrics, rows = robustness_table(r.table_path)
    assert metrics["n_cases"] == 4 and metrics["study"]["seed"] == 5
    assert metrics["summary"] == summarize(r.rows).to_dict()
    metrics = {"robustness": metrics}
    spec = next(p for p in PAGES if p.title.startswith("13. Robustness"))
    numbers = Numbers(metrics)
    ctx = PageContext(ReportData(metrics, None, {}, {"robustness_rows": rows}), metrics, numbers)
    assert spec.shown(ctx) and not spec.shown(PageContext(None, {}, numbers))
    page = Page(spec.title, spec.plot_frac)
    spec.draw(ctx, page)
    assert not page.overflow
    text = " ".join(t.get_text() for t in page.fig.findobj(matplotlib.text.Text))
    assert "SMC+RBF" in text and "PI" in text and "4 closed-loop runs" in text
    stable = [p for p in numbers.printed if p[1][-1] == "stable"]
    assert [p[1][3] for p in stable] == [0, 1]
    # the report refuses a file that is not a study table before it runs anything
    bad = tmp_path / "not.parquet"
    bad.write_text("x")
    assert main(["report", "--robustness", str(bad), "-q", "-o", str(tmp_path / "r.pdf")]) == 2
    assert "not.parquet" in capsys.readouterr().err


def test_progress_line_counts_done_failed_rate_and_time_left():
    import io
    from piezodesign.study.robustness_engine import StudyProgress
    out = io.StringIO()
    p = StudyProgress(10, done=2, enabled=True, stream=out)
    assert "?" in p.line()                                   # no rate yet: time left unknown
    p.update([{"status": "ok"}, {"status": "diverged"}])
    p.close()
    line = out.getvalue().strip().split("\r")[-1]
    assert line.startswith("robustness: 4/10 cases, 1 failed, ") and "cases/s" in line and line.endswith("s left")
    assert "?" not in line

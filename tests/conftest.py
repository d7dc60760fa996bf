"""Shared test configuration."""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from hypothesis import HealthCheck, settings

# Fast, deterministic-enough default for property tests; numba kernels make the
# first call slow (compilation), so no per-example deadline.
settings.register_profile(
    "piezodesign",
    max_examples=50,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("thorough", parent=settings.get_profile("piezodesign"), max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "piezodesign"))


@pytest.fixture(scope="session")
def dbo_dir():
    """The measured DBO data folder; absent data skips locally but fails on CI, which has it."""
    from piezodesign.io.data import default_dbo_dir
    d = default_dbo_dir()
    if d is None:
        msg = "DBO data not found (set PIEZODESIGN_DBO_DIR to shared/data/dbo)"
        if os.environ.get("CI"):
            pytest.fail(msg + ": CI must have ../shared/data/dbo")
        pytest.skip(msg)
    return d


#: SOURCE_DATE_EPOCH of the shared report build (2023-11-14 22:13:20 UTC).
REPORT_EPOCH = 1_700_000_000

_TWIN = """
import sys
from piezodesign.study.report import build_report
r = build_report(out=sys.argv[1], quiet=True)
print(r.n_pages)
"""


@dataclass
class BuiltReport:
    """The default report built once per session, and a twin built by another process."""

    result: object
    data: object
    twin_pdf: Path
    twin_returncode: int
    twin_stderr: str


@pytest.fixture(scope="session")
def built(tmp_path_factory):
    """The default paper report (default stage, every task), built once for the whole session.

    The report takes about 40 s; tests/test_report.py and tests/test_golden_metrics.py share
    this build.  At the same time a second, independent process builds it again with the
    same SOURCE_DATE_EPOCH, for the determinism check (two cores: the builds run side by side).
    """
    from piezodesign.study import report

    out = tmp_path_factory.mktemp("report")
    twin = tmp_path_factory.mktemp("twin") / "paper_report.pdf"
    env = {**os.environ, "SOURCE_DATE_EPOCH": str(REPORT_EPOCH), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "-c", _TWIN, str(twin)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    captured = {}
    compute = report.compute_report

    def keep(*a, **kw):
        captured["data"] = compute(*a, **kw)
        return captured["data"]

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SOURCE_DATE_EPOCH", str(REPORT_EPOCH))
        mp.setattr(report, "compute_report", keep)
        result = report.build_report(out=out / "paper_report.pdf", quiet=True)
    _, err = proc.communicate(timeout=900)
    return BuiltReport(result, captured["data"], twin, proc.returncode, err)

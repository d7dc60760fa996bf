"""Shared test configuration.

Besides the hypothesis profiles and the DBO data fixture, two checks hold for every run:

* On CI (``CI`` set to anything but ``""``, ``0``, ``false`` or ``no``) a skipped test
  fails the run: the suite must run everything there.  ``.ci/run`` sets ``CI=true``.
* Every test leaves the process-wide defaults as it found them (numpy's floating-point
  error state, matplotlib's rcParams, numba's cache folder), as python-control's
  conftest checks for its own defaults.
"""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from piezodesign.threads import pin_blas_threads

# one BLAS thread, as the command line has (piezodesign.threads): the same numbers on any machine
assert pin_blas_threads(), "numpy was imported before tests/conftest.py could pin its BLAS threads"

import numpy as np  # noqa: E402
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


def on_ci():
    """True when the ``CI`` environment variable says the run is a CI run."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


@pytest.fixture(scope="session")
def dbo_dir():
    """The measured DBO data folder; absent data skips locally but fails on CI, which has it."""
    from piezodesign.io.data import default_dbo_dir
    d = default_dbo_dir()
    if d is None:
        msg = "DBO data not found (set PIEZODESIGN_DBO_DIR to shared/data/dbo)"
        if on_ci():
            pytest.fail(msg + ": CI must have ../shared/data/dbo")
        pytest.skip(msg)
    return d


# ---------------------------------------------------------------- no skips on CI
_SKIPS = []  # (node id, reason) of every test or module skipped in this session


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    _SKIPS.clear()


def _record_skip(report):
    # an expected failure is reported as skipped with ``wasxfail``: not a skip
    if report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        _SKIPS.append((report.nodeid, reason))


def pytest_runtest_logreport(report):
    _record_skip(report)


def pytest_collectreport(report):
    _record_skip(report)


def pytest_sessionfinish(session, exitstatus):
    if on_ci() and _SKIPS and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if on_ci() and _SKIPS:
        terminalreporter.section("skipped tests fail a CI run", sep="=", red=True, bold=True)
        for nodeid, reason in _SKIPS:
            terminalreporter.line(f"SKIPPED {nodeid}: {reason}")


# ---------------------------------------------------------------- one worker per costly fixture
#: Session fixtures that cost a design or a report build, and the xdist group of their users.
_SHARED_GROUPS = {"built": "report", "design_artefacts": "design-artefacts"}
#: Cheap module or session fixtures that need no group.
_CHEAP = {"dbo_dir", "tmp_path_factory", "testrun_uid", "worker_id"}


def pytest_collection_modifyitems(config, items):
    """Keep the users of one costly fixture on one xdist worker (``--dist loadgroup``).

    A module- or session-scoped fixture is computed once per worker that runs one of its
    users: spread over two workers, a 15 s design or a 90 s report build is paid twice.
    Users of the shared session fixtures go to one named group each, users of a module's
    own fixture to that module's group; other tests are spread one by one.
    """
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None or item.get_closest_marker("xdist_group"):
            continue
        names = set(item.fixturenames)
        group = next((g for f, g in _SHARED_GROUPS.items() if f in names), None)
        if group is None:
            for name in names - _CHEAP:
                defs = info.name2fixturedefs.get(name)
                if defs and defs[-1].scope in ("module", "session"):
                    group = item.nodeid.split("::")[0]
                    break
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(name=group))


# ---------------------------------------------------------------- process-wide defaults
def _defaults():
    state = {"numpy.geterr": np.geterr()}
    if "matplotlib" in sys.modules:
        import matplotlib
        # the backend resolves on pyplot's first import: not a test's doing
        state["matplotlib.rcParams"] = {k: v for k, v in matplotlib.rcParams.items() if k != "backend"}
    if "numba" in sys.modules:
        import numba
        state["numba.config.CACHE_DIR"] = numba.config.CACHE_DIR
    return state


@pytest.fixture(autouse=True)
def _defaults_unchanged():
    """Fail a test that leaves numpy's error state, matplotlib's rcParams or numba's cache folder changed."""
    before = _defaults()
    yield
    after = _defaults()
    changed = [k for k in before if k in after and before[k] != after[k]]
    if "matplotlib.rcParams" in changed:
        b, a = before["matplotlib.rcParams"], after["matplotlib.rcParams"]
        keys = sorted(k for k in b if b[k] != a.get(k))
        changed[changed.index("matplotlib.rcParams")] = f"matplotlib.rcParams {keys}"
    assert not changed, f"the test changed process-wide defaults: {', '.join(changed)}"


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


@pytest.fixture(scope="session")
def design_artefacts(tmp_path_factory):
    """The artefacts ``piezodesign design -o DIR`` writes for the default stage (one run per session)."""
    from piezodesign.cli import main
    out = tmp_path_factory.mktemp("design_artefacts")
    assert main(["design", "-o", str(out)]) == 0
    return out

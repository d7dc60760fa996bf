"""The CI run fails on a skipped test (the hook in tests/conftest.py) and .ci/run asks for it."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

PASSING = "def test_passes():\n    assert 1 + 1 == 2\n"
SKIPPING = "import pytest\n\n\ndef test_skipped():\n    pytest.skip('no tool here')\n"
SKIP_MARK = "import pytest\n\n\n@pytest.mark.skipif(True, reason='never here')\ndef test_marked():\n    pass\n"
MODULE_SKIP = "import pytest\n\npytest.importorskip('a_module_that_does_not_exist')\n"
XFAIL = ("import pytest\n\n\n@pytest.mark.xfail(strict=True, reason='known bug')\n"
         "def test_known_bug():\n    assert 1 == 2\n")


def _run(tmp_path, files, ci):
    """pytest in a fresh interpreter on ``files`` with this suite's conftest; (exit code, output)."""
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "PYTEST_ADDOPTS")}
    if ci is not None:
        env["CI"] = ci
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    return p.returncode, p.stdout + p.stderr


@pytest.mark.parametrize("files, skipped_id", [
    ({"test_a.py": PASSING, "test_b.py": SKIPPING}, "test_b.py::test_skipped"),
    ({"test_a.py": PASSING, "test_c.py": SKIP_MARK}, "test_c.py::test_marked"),
    ({"test_a.py": PASSING, "test_d.py": MODULE_SKIP}, "test_d.py"),
], ids=["pytest.skip", "skipif", "module-skip"])
def test_a_skip_fails_the_run_on_ci_only(tmp_path, files, skipped_id):
    code, out = _run(tmp_path, files, ci="true")
    assert code == pytest.ExitCode.TESTS_FAILED, out
    assert "skipped tests fail a CI run" in out and f"SKIPPED {skipped_id}" in out, out
    for ci in (None, "false") if skipped_id.endswith("test_skipped") else (None,):
        code, out = _run(tmp_path, files, ci=ci)
        assert code == pytest.ExitCode.OK, (ci, out)
        assert "skipped tests fail a CI run" not in out


def test_on_ci_without_skips_the_run_passes_and_failures_stay_failures(tmp_path):
    (tmp_path / "first").mkdir()
    code, out = _run(tmp_path / "first", {"test_a.py": PASSING, "test_x.py": XFAIL}, ci="true")
    assert code == pytest.ExitCode.OK, out                    # an expected failure is no skip
    assert "1 passed, 1 xfailed" in out
    failing = "def test_fails():\n    assert 1 == 2\n"
    (tmp_path / "second").mkdir()
    code, out = _run(tmp_path / "second", {"test_f.py": failing, "test_b.py": SKIPPING}, ci="true")
    assert code == pytest.ExitCode.TESTS_FAILED and "1 failed, 1 skipped" in out, out
    assert "SKIPPED test_b.py::test_skipped" in out


def test_ci_script_runs_the_readme_test_command_as_a_ci_run():
    script = (ROOT / ".ci" / "run").read_text()
    lines = [ln.strip() for ln in script.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert "python3 scripts/run.py test" in lines
    assert "python3 scripts/run.py test" in (ROOT / "README.md").read_text()
    assert "export CI=true" in lines
    assert lines.index("export CI=true") < lines.index("python3 scripts/run.py test")


def test_a_test_that_changes_process_wide_defaults_fails(tmp_path):
    changes = ("import numpy as np\nimport matplotlib\n\n\n"
               "def test_numpy():\n    np.seterr(over='raise')\n\n\n"
               "def test_rcparams():\n    matplotlib.rcParams['lines.linewidth'] = 7.0\n\n\n"
               "def test_restores():\n    old = np.seterr(all='ignore')\n    np.seterr(**old)\n")
    code, out = _run(tmp_path, {"test_defaults.py": changes}, ci=None)
    assert code == pytest.ExitCode.TESTS_FAILED, out
    assert "ERROR at teardown of test_numpy" in out and "numpy.geterr" in out, out
    assert "ERROR at teardown of test_rcparams" in out and "matplotlib.rcParams ['lines.linewidth']" in out
    assert "3 passed, 2 errors" in out, out

"""Set up a virtual environment with piezodesign and run its main job or its tests.

    python3 scripts/run.py report     # the paper's design report (the main job)
    python3 scripts/run.py identify   # identify the real DBO actuator data
    python3 scripts/run.py test       # the whole test suite

The environment lives in ``.venv`` at the top of the checkout and is created (and the
package installed with its test dependencies) on first use; later runs reuse it.
Extra arguments after the job name are passed on (to pytest for ``test``).
"""
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VENV = ROOT / ".venv"
PY = VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
STAMP = VENV / ".piezodesign-installed"


def ensure_env():
    if not PY.exists():
        print(f"creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    pyproject = ROOT / "pyproject.toml"
    if not STAMP.exists() or STAMP.stat().st_mtime < pyproject.stat().st_mtime:
        print("installing piezodesign and its dependencies (first run only)", flush=True)
        subprocess.check_call([str(PY), "-m", "pip", "install", "-q", "-e", f"{ROOT}[test]"])
        STAMP.write_text("ok\n")


def main(argv):
    if not argv or argv[0] not in ("report", "identify", "test"):
        print(__doc__)
        return 2
    ensure_env()
    job, rest = argv[0], argv[1:]
    env = dict(os.environ, MPLBACKEND="Agg")
    if job == "test":
        # one pytest worker per CPU (pytest-xdist): the suite is CPU-bound closed-loop runs; the
        # users of one costly fixture stay on one worker (tests/conftest.py); the slowest listed
        cmd = [str(PY), "-m", "pytest", "-q", "-n", "auto", "--dist", "loadgroup", "--durations", "25", *rest]
    elif job == "report":
        cmd = [str(PY), "-m", "piezodesign", "report", *rest]
    else:
        cmd = [str(PY), str(ROOT / "scripts" / "identify_dbo.py"), *rest]
    return subprocess.call(cmd, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

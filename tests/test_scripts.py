"""The design scripts a user would copy, run as a user runs them."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[1]


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_identify_dbo_writes_its_model(tmp_path, dbo_dir):
    out = tmp_path / "dbo.json"
    proc = _run("scripts/identify_dbo.py", "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert "holdout RMS" in proc.stdout and out.exists()


def test_identify_dbo_names_a_missing_data_folder(tmp_path):
    proc = _run("scripts/identify_dbo.py", "--data", tmp_path / "nowhere")
    assert proc.returncode != 0
    assert "nowhere" in proc.stdout + proc.stderr


@pytest.mark.slow
def test_design_stage_writes_controllers_and_a_report(tmp_path):
    cfg = tmp_path / "my_stage.toml"
    cfg.write_text((ROOT / "reports" / "p615_default.toml").read_text()
                   + "\n[design]\ngain_margin_dB = 8\n")
    out = tmp_path / "out"
    proc = _run("scripts/design_stage.py", cfg, "-o", out, "--task", "circle", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["pd.json", "pi.json", "report.json",
                                                      "report.pdf", "smc_rbf.json"]
    assert "eta2 > |P| + delta_eps" in proc.stdout
    assert (out / "report.pdf").read_bytes().startswith(b"%PDF")


@pytest.mark.slow
def test_reproduce_paper_builds_the_report(tmp_path):
    out = tmp_path / "paper.pdf"
    proc = _run("scripts/reproduce_paper.py", "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert out.exists() and out.with_suffix(".json").exists()
    assert "pages written to" in proc.stdout


def _loads_numpy(node):
    """Whether an import statement loads numpy (itself, or through scipy, python-control, casadi or piezodesign)."""
    names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
    return any(n.split(".")[0] in ("numpy", "scipy", "control", "casadi") or
               (n.startswith("piezodesign") and n != "piezodesign.threads") for n in names)


def _pins_before_numpy(path):
    """Whether ``path`` calls ``pin_blas_threads()`` at top level before any import that loads numpy."""
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Call) \
                and getattr(node.value.func, "id", None) == "pin_blas_threads":
            return True
        if isinstance(node, (ast.Import, ast.ImportFrom)) and _loads_numpy(node):
            return False
    return False


@pytest.mark.parametrize("path", sorted(p for p in (ROOT / "scripts").glob("*.py")
                                        if any(isinstance(n, (ast.Import, ast.ImportFrom)) and _loads_numpy(n)
                                               for n in ast.walk(ast.parse(p.read_text())))),
                         ids=lambda p: p.name)
def test_every_script_pins_one_blas_thread_before_numpy_loads(path):
    """With OpenBLAS's threads on this 2-core machine a stage's design took 60-360 s against 20-80 s,
    and the identified gains moved in the fourth digit: a script that does not pin prints other numbers
    than the tests (family_table.py did, until session 6)."""
    assert _pins_before_numpy(path), f"{path.name}: call pin_blas_threads() before numpy or piezodesign load"

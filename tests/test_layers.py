"""Imports run only down the layers, and ``import piezodesign`` stays light.

Layers, bottom to top (imports within one layer are fine)::

    0 piezodesign.errors, piezodesign.checks, piezodesign.threads
    1 piezodesign.kernels
    2 piezodesign.hysteresis
    3 piezodesign.stage
    4 piezodesign.controllers
    5 piezodesign.io, piezodesign.runtime, piezodesign.export
    6 piezodesign.plotting
    7 piezodesign.study
    8 piezodesign.testing
    9 piezodesign.cli

``piezodesign/__init__.py`` and ``__main__.py`` are outside the layering (the package's
lazy re-exports and the ``python -m`` entry point).
"""

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "piezodesign"

LAYERS = (
    ("piezodesign.errors", "piezodesign.checks", "piezodesign.threads"),
    ("piezodesign.kernels",),
    ("piezodesign.hysteresis",),
    ("piezodesign.stage",),
    ("piezodesign.controllers",),
    ("piezodesign.io", "piezodesign.runtime", "piezodesign.export"),
    ("piezodesign.plotting",),
    ("piezodesign.study",),
    ("piezodesign.testing",),
    ("piezodesign.cli",),
)
OUTSIDE = {"piezodesign", "piezodesign.__main__"}
#: what a module may take from the top-level package itself (not a re-export)
PACKAGE_CONSTANTS = {"piezodesign.__version__"}


def layer_of(module):
    """The layer index of a dotted module name of the package; None outside the layering."""
    for i, roots in enumerate(LAYERS):
        if any(module == r or module.startswith(r + ".") for r in roots):
            return i
    return None


def module_name(path):
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path):
    """``(line, imported module)`` for every import in the file, at any depth (functions too).

    ``from a.b import c`` yields ``a.b.c`` when that is a module of the package and ``a.b``
    otherwise; relative imports are resolved against the file's package.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            for a in node.names:
                sub = f"{mod}.{a.name}"
                if _is_module(sub):
                    out.append((node.lineno, sub))
                elif mod == "piezodesign":
                    out.append((node.lineno, _reexported_from(a.name)))
                else:
                    out.append((node.lineno, mod))
    return out


def _reexported_from(name):
    """Where a name taken from the top-level package is defined: its own module for a
    re-export (so the layers apply to it), the package itself for its constants."""
    import piezodesign
    defined_in = getattr(getattr(piezodesign, name, None), "__module__", None)
    return defined_in if defined_in and defined_in.startswith("piezodesign.") else "piezodesign.__version__"


def _is_module(dotted):
    if not dotted.startswith("piezodesign."):
        return False
    p = PACKAGE.parent.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def upward_imports(root=PACKAGE):
    """``"file:line: module imports target (layer i -> j)"`` for every import up the layers."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        me = module_name(path)
        if me in OUTSIDE:
            continue
        mine = layer_of(me)
        if mine is None:
            bad.append(f"{path.relative_to(root.parent)}: module {me} is in no layer")
            continue
        for line, target in imports(path):
            theirs = layer_of(target)
            if target in PACKAGE_CONSTANTS:
                continue
            if target.startswith("piezodesign") and theirs is None and target not in OUTSIDE:
                bad.append(f"{path.relative_to(root.parent)}:{line}: {me} imports {target}, in no layer")
            elif target in OUTSIDE and target.startswith("piezodesign"):
                bad.append(f"{path.relative_to(root.parent)}:{line}: {me} imports {target}"
                           " (the top-level package's re-exports): import the defining module")
            elif theirs is not None and theirs > mine:
                bad.append(f"{path.relative_to(root.parent)}:{line}: {me} (layer {mine}) imports"
                           f" {target} (layer {theirs}), up the layers")
    return bad


def test_no_import_runs_up_the_layers():
    bad = upward_imports()
    assert not bad, "imports up the layers:\n" + "\n".join(bad)


def test_every_module_is_in_a_layer_or_outside_it():
    for path in PACKAGE.rglob("*.py"):
        me = module_name(path)
        assert me in OUTSIDE or layer_of(me) is not None, me


def test_the_checker_finds_upward_imports_at_any_depth(tmp_path):
    """A package laid out like this one with three planted violations: all three are named."""
    pkg = tmp_path / "piezodesign"
    for sub in ("hysteresis", "stage", "study"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from piezodesign.study import report\n")   # outside: allowed
    (pkg / "errors.py").write_text("")
    (pkg / "hysteresis" / "model.py").write_text(textwrap.dedent("""\
        import numpy as np
        from piezodesign.errors import ModelError
        from piezodesign.hysteresis import other


        def f():
            from piezodesign.stage.plant import Stage
            return Stage
        """))
    (pkg / "hysteresis" / "other.py").write_text("from . import model\n")
    (pkg / "stage" / "plant.py").write_text("from ..study import report\nimport piezodesign\n")
    (pkg / "study" / "report.py").write_text("from piezodesign.stage import plant\nfrom piezodesign import __version__\n")
    (pkg / "stage" / "simulate.py").write_text("from piezodesign import load_stage\n")  # a re-export of io
    global PACKAGE
    saved, PACKAGE = PACKAGE, pkg
    try:
        bad = upward_imports(pkg)
    finally:
        PACKAGE = saved
    assert bad == [
        "piezodesign/hysteresis/model.py:7: piezodesign.hysteresis.model (layer 2) imports"
        " piezodesign.stage.plant (layer 3), up the layers",
        "piezodesign/stage/plant.py:1: piezodesign.stage.plant (layer 3) imports"
        " piezodesign.study.report (layer 7), up the layers",
        "piezodesign/stage/plant.py:2: piezodesign.stage.plant imports piezodesign"
        " (the top-level package's re-exports): import the defining module",
        "piezodesign/stage/simulate.py:1: piezodesign.stage.simulate (layer 3) imports"
        " piezodesign.io.config (layer 5), up the layers",
    ]


@pytest.mark.parametrize("module, layer", [
    ("piezodesign.errors", 0), ("piezodesign.checks", 0), ("piezodesign.threads", 0), ("piezodesign.kernels.hyst", 1),
    ("piezodesign.hysteresis.model", 2), ("piezodesign.stage", 3), ("piezodesign.controllers.smc", 4),
    ("piezodesign.io.config", 5), ("piezodesign.plotting", 6), ("piezodesign.study.report.pages", 7),
    ("piezodesign.testing", 8), ("piezodesign.cli.design", 9), ("piezodesign", None),
    ("piezodesign.iox", None), ("numpy", None),
])
def test_layer_of(module, layer):
    assert layer_of(module) == layer


def test_import_piezodesign_alone_loads_no_heavy_dependency():
    code = ("import sys, piezodesign\n"
            "heavy = ('control', 'casadi', 'matplotlib', 'scipy')\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & set(heavy)))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=PACKAGE.parent, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert out.strip() == "[]"
    # and the check sees a heavy import when there is one
    out = subprocess.run([sys.executable, "-c", code.replace("import sys, piezodesign",
                                                             "import sys, piezodesign, scipy")],
                         cwd=PACKAGE.parent, capture_output=True, text=True, timeout=120, check=True).stdout
    assert out.strip() == "['scipy']"

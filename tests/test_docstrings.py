"""Every public name of piezodesign is documented, numpydoc style.

Modelled on python-control's docstring test (control/tests/docstrings_test.py): the
package is walked with :mod:`pkgutil`; in every public module (no component of its name
starts with ``_``) the names listed in ``__all__`` are public.  Each public function,
class and public method (defined in the class, name not starting with ``_``) must have a
docstring, and every parameter of its signature must appear in a numpydoc
``Parameters`` (or ``Other Parameters``) section as a line ``name : type`` or
``name1, name2 : type``.  ``self`` and ``cls`` are exempt; ``*args`` and ``**kwargs``
are exempt only when the docstring documents them otherwise (it names ``*args`` or
``**kwargs``).  A class is checked against the signature of its constructor, documented
in the class docstring (or in its ``__init__`` docstring).

The test collects every offender and fails once, naming ``module.object`` and the
parameter, so one run shows all that is left to document.
"""

import importlib
import inspect
import pkgutil
import re
from collections import Counter

import pytest

import piezodesign

SECTION_RULE = re.compile(r"^\s*-{3,}\s*$")
PARAM_SECTIONS = ("Parameters", "Other Parameters")
# a parameter line: "name : type" or "name1, name2 : type"; "*args" and "**kwargs" may stand alone
PARAM_LINE = re.compile(r"^(?P<names>\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)*)\s+:\s+(?P<type>\S.*)$"
                        r"|^(?P<star>\*{1,2}\w+)$")


def documented_parameters(doc):
    """The parameter names listed in the numpydoc parameter sections of ``doc``.

    Parameters
    ----------
    doc : str or None
        A cleaned docstring (:func:`inspect.getdoc`).

    Returns
    -------
    set of str
        The names, without leading ``*``.
    """
    if not doc:
        return set()
    lines = doc.splitlines()
    names = set()
    section, indent = None, None
    for i, line in enumerate(lines):
        if i + 1 < len(lines) and SECTION_RULE.match(lines[i + 1]) and line.strip():
            section, indent = line.strip(), None
            continue
        if SECTION_RULE.match(line) or section not in PARAM_SECTIONS or not line.strip():
            continue
        here = len(line) - len(line.lstrip())
        if indent is None:
            indent = here
        if here != indent:
            continue                                 # a description line
        m = PARAM_LINE.match(line.strip())
        if m:
            listed = m.group("names") or m.group("star")
            names.update(n.strip().lstrip("*") for n in listed.split(","))
    return names


def _constructor_is_python(cls):
    """Whether ``cls`` gets its constructor from Python code (not a built-in type)."""
    for klass in cls.__mro__:
        for name in ("__init__", "__new__"):
            member = klass.__dict__.get(name)
            if member is None:
                continue
            if isinstance(member, staticmethod):
                member = member.__func__
            if inspect.isfunction(member):
                return True
        if klass.__module__ == "builtins":
            return False
    return False


def _unwrap(obj):
    """The Python function behind a compiled (numba) kernel, else ``obj``."""
    return getattr(obj, "py_func", obj)


def check_callable(qualname, obj):
    """The offences of one function, method or class.

    Parameters
    ----------
    qualname : str
        ``module.object`` (or ``module.Class.method``), used in the messages.
    obj : callable
        The function, method, compiled kernel or class.

    Returns
    -------
    list of str
        One message per offence: a missing docstring, or each undocumented parameter.
    """
    target = _unwrap(obj)
    doc = inspect.getdoc(target)
    if not doc:
        return [f"{qualname}: no docstring"]
    if inspect.isclass(target) and not _constructor_is_python(target):
        return []
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return []
    documented = documented_parameters(doc)
    if inspect.isclass(target):                      # numpydoc allows either place
        init = target.__dict__.get("__init__")
        if inspect.isfunction(init):
            documented |= documented_parameters(inspect.getdoc(init))
    problems = []
    for name, par in sig.parameters.items():
        if name in ("self", "cls"):
            continue
        if par.kind is inspect.Parameter.VAR_POSITIONAL and f"*{name}" in doc:
            continue
        if par.kind is inspect.Parameter.VAR_KEYWORD and f"**{name}" in doc:
            continue
        if name not in documented:
            problems.append(f"{qualname}: parameter {name!r} is not in a 'Parameters' section")
    return problems


def _methods(cls):
    """The public methods defined in ``cls`` itself (functions, static and class methods)."""
    for name, member in cls.__dict__.items():
        if name.startswith("_"):
            continue
        if isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if inspect.isfunction(member):
            yield name, member


def public_modules():
    """Every public module of piezodesign, imported.

    Returns
    -------
    list of module
        ``piezodesign`` and each submodule with no ``_``-prefixed name component.
    """
    names = ["piezodesign"] + sorted(
        info.name for info in pkgutil.walk_packages(piezodesign.__path__, "piezodesign.")
        if not any(part.startswith("_") for part in info.name.split(".")))
    return [importlib.import_module(n) for n in names]


def offenders():
    """Every documentation offence in the package, each public object checked once.

    Returns
    -------
    list of (str, str)
        (module where the object is defined, message) pairs.
    """
    seen = set()
    found = []
    for module in public_modules():
        for name in getattr(module, "__all__", ()):
            if not hasattr(module, name):
                found.append((module.__name__, f"{module.__name__}.{name}: listed in __all__ "
                                               f"but not defined"))
                continue
            obj = getattr(module, name)
            target = _unwrap(obj)
            if not (inspect.isfunction(target) or inspect.isclass(target)):
                continue                             # constants, type aliases
            home = getattr(target, "__module__", "") or ""
            if not (home == "piezodesign" or home.startswith("piezodesign.")):
                continue                             # re-exported from another package
            key = (home, target.__qualname__)
            if key in seen:
                continue
            seen.add(key)
            qualname = f"{home}.{target.__qualname__}"
            found += [(home, p) for p in check_callable(qualname, obj)]
            if inspect.isclass(target):
                for mname, method in _methods(target):
                    found += [(home, p) for p in check_callable(f"{qualname}.{mname}", method)]
    return found


# ---- the checker itself: it finds what it should, and only that ----

def _documented(a, b, *, c=1, **kwargs):
    """Summary.

    Parameters
    ----------
    a, b : float
        The first two, with a description line that mentions ``d : int``.
    c : int, optional
        Third.
    **kwargs
        Passed on.
    """


def _half_documented(a, b, c=1):
    """Summary.

    Parameters
    ----------
    a : float
        First.

    Returns
    -------
    b : float
        A return value of the same name is not a parameter.
    """


class _Documented:
    """A class documents its constructor.

    Parameters
    ----------
    x_um : float
        Position.
    """

    def __init__(self, x_um):
        self.x_um = x_um

    def move(self, dx_um):
        """Move.

        Parameters
        ----------
        dx_um : float
            Step.
        """


class _InitDocumented:
    """Documented in ``__init__``, as numpydoc also allows."""

    def __init__(self, v_V, dt_s):
        """Make one.

        Parameters
        ----------
        v_V : float
            Voltage.
        """


def test_checker_accepts_a_documented_function_and_class():
    assert check_callable("m._documented", _documented) == []
    assert check_callable("m._InitDocumented", _InitDocumented) == [
        "m._InitDocumented: parameter 'dt_s' is not in a 'Parameters' section"]
    assert check_callable("m._Documented", _Documented) == []
    assert check_callable("m._Documented.move", _Documented.move) == []


def test_checker_names_each_undocumented_parameter():
    assert check_callable("m._half_documented", _half_documented) == [
        "m._half_documented: parameter 'b' is not in a 'Parameters' section",
        "m._half_documented: parameter 'c' is not in a 'Parameters' section",
    ]


def test_checker_flags_a_missing_docstring_and_unlisted_kwargs():
    def bare(x):
        pass

    def kw(x, **options):
        """Summary.

        Parameters
        ----------
        x : float
            X.
        """

    assert check_callable("m.bare", bare) == ["m.bare: no docstring"]
    assert check_callable("m.kw", kw) == ["m.kw: parameter 'options' is not in a 'Parameters' section"]


def test_checker_reads_only_parameter_sections():
    assert documented_parameters(inspect.getdoc(_documented)) == {"a", "b", "c", "kwargs"}
    assert documented_parameters(inspect.getdoc(_half_documented)) == {"a"}


def test_walk_reaches_every_layer():
    names = {m.__name__ for m in public_modules()}
    for expected in ("piezodesign.errors", "piezodesign.checks", "piezodesign.hysteresis.model",
                     "piezodesign.stage.plant", "piezodesign.controllers.smc",
                     "piezodesign.io.config", "piezodesign.plotting", "piezodesign.study.experiments",
                     "piezodesign.testing", "piezodesign.cli"):
        assert expected in names
    assert "piezodesign.__main__" not in names


# ---- the package ----

def test_every_public_parameter_is_documented():
    found = offenders()
    if found:
        counts = Counter(module for module, _ in found)
        summary = ", ".join(f"{m}: {n}" for m, n in sorted(counts.items()))
        details = "\n".join(f"  {message}" for _, message in found)
        pytest.fail(f"{len(found)} documentation offences ({summary}):\n{details}", pytrace=False)

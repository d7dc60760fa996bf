"""Stage description files (TOML): the schema, loading and validation.

A stage file describes a 2-axis stage (:class:`piezodesign.stage.plant.Stage`).  Every key is
optional: a missing section or key takes the value of the P-615-like default stage
(:func:`piezodesign.stage.plant.p615_like`), so an empty file is the default stage.
``reports/p615_default.toml`` is that default written out in full, with where each
figure comes from.

Schema
------

========================  ======================  =============  ==========================================
key                       type                    allowed        meaning
========================  ======================  =============  ==========================================
**[stage]**
control_period_s          number                  > 0            controller sample time (s)
travel_um                 number                  > 0            travel per axis, the coupling's scale L (um)
creep_pct_per_decade      number                  >= 0           drift after a step, % of the step per decade
creep_time_constants_s    array of numbers        each > 0       creep lags, one per decade (s)
noise_rms_um              number                  >= 0           position sensor noise, RMS (um)
delay_samples             integer                 >= 0           computation delay (control periods)
v_min_V, v_max_V          number                  v_min < v_max  amplifier output range (V)
slew_V_per_s              number                  > 0            amplifier slew-rate limit (V/s)
effects_off               array of strings        plant.EFFECTS  effects switched off (``Stage.without``)
**[axis.x], [axis.y]**
mass_kg                   number                  > 0            moving mass m (kg)
damping_N_s_per_m         number                  >= 0           damping c (N s/m)   } physical form
stiffness_N_per_m         number                  > 0            stiffness k (N/m)   }
natural_freq_Hz           number                  > 0            sqrt(k/m) / 2 pi    } modal form
damping_ratio             number                  >= 0           c / (2 sqrt(k m))   }
hysteresis                string                  see below      ``"default"`` or a model JSON file
coupling                  array of numbers        finite         ACE coefficients a_1, a_2, ... (see below)
perturbation_um           number                  >= 0           amplitude of P_i(t) (um)
perturbation_freq_Hz      number                  >= 0           frequency of P_i(t) (Hz)
**[design]**
gain_margin_dB            number                  > 0            gain margin of SMC+RBF, PD, PI loops (dB)
phase_margin_deg          number                  > 0            phase margin of SMC+RBF, PD, PI loops (deg)
max_sensitivity           number                  > 1            largest sensitivity peak of every loop
bias_share                number                  0 to 1         adaptation bandwidth share of the biases
eta2_factor               number                  > 0            eta2 = factor (abs(P) + delta_eps)
n_centres                 integer or table        > 0            Gaussians per sub-network: all four, or
                          {m, c, k, co}                          per sub-network (missing: the default)
sigma_mod_per_s           number                  >= 0           leakage of the weight law toward W* (1/s)
n_operators               integer                 > 0            play operators of the identified models
eta2_um                   number                  > 0            override the designed eta2 (um)
lambda_per_s              number                  > 0            override the designed lambda (1/s)
eta1_s                    number                  > 0            override the designed eta1 (s)
seed                      integer                 >= 0           seed of identification and noise
error_spec_um             number                  > 0            error the certificate must guarantee (um)
**[uncertainty]**                                                the set every design must hold over
natural_freq_pct          number                  0 to < 100     resonance +- % (default 30)
damping_ratio_min         number                  >= 0           lowest damping ratio (default 0.01)
mass_pct                  number                  0 to < 100     moving mass +- % (default 50)
hysteresis_gain_pct       number                  0 to < 100     hysteresis gain +- % (default 20)
extra_delay_samples       integer                 >= 0           extra periods of delay (default 1)
hysteresis_shape_pct      number                  0 to < 100     sampling only: play weights +- %
coupling_scale            array of two numbers    low <= high    sampling only: coupling factor range
creep_pct_per_decade      array of two numbers    >= 0           sampling only: creep range
noise_rms_um              array of two numbers    >= 0           sampling only: sensor noise range (um)
========================  ======================  =============  ==========================================

Notes on the keys:

* **Dynamics.**  An axis gives either the physical form (``mass_kg``,
  ``damping_N_s_per_m``, ``stiffness_N_per_m``) or the modal form (``natural_freq_Hz``,
  ``damping_ratio``, ``mass_kg``); mixing the two is an error.  Keys missing from the
  chosen form take the default axis' values in that form.  With only ``mass_kg`` (or
  no dynamics key at all) the physical form is used: a heavier mass on the default
  flexure keeps its stiffness and damping, and the resonance moves.
* **hysteresis** is ``"default"`` (the default stage's model) or the path of a JSON
  file written from :meth:`PrandtlIshlinskii.to_dict`, relative to the TOML file.
* **coupling** row of axis ``i``: ``C_i(x_j) = L sum_p a_p (x_j / L)^p``, the effect of
  the *other* axis on this one; ``[]`` means none.
* **perturbation**: ``P_i(t) = perturbation_um sin(2 pi perturbation_freq_Hz t)``.
* **effects_off** is applied last, so ``effects_off = ["noise"]`` overrides
  ``noise_rms_um``.

Numbers may be TOML integers or floats; booleans, strings, dates, NaN and infinities are
rejected.  Every problem raises :class:`~piezodesign.errors.ConfigError` whose message
names the file and the dotted key, e.g. ``stage.toml: axis.x.mass_kg must be positive,
got -1``; an unknown key comes with a did-you-mean suggestion, a TOML syntax error with
its line.

``[design]`` is read by :func:`design_from_dict` into a
:class:`~piezodesign.controllers.spec.DesignSpec`; every key is optional.  ``[uncertainty]``
(:func:`uncertainty_from_dict`) becomes the spec's uncertainty set: every designed loop
meets the margins at each of its corners.

Extending the schema
--------------------

:data:`SCHEMA` maps each top-level section to a table of allowed keys (:class:`Key`),
or to a table of named sub-tables (``axis`` -> ``x``, ``y``).  A later section such as
``[design]`` or ``[report]`` is one more entry there plus a builder that reads the
validated dictionary returned by :func:`validate`; any section not in :data:`SCHEMA` is
rejected.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from piezodesign.errors import ConfigError, DataError, ModelError
from piezodesign.io.files import load_json
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.controllers.rbf import SUBNETS
from piezodesign.controllers.spec import DEFAULT_N_CENTRES, DesignSpec
from piezodesign.stage.uncertainty import UncertaintySet
from piezodesign.stage.plant import EFFECTS, Axis, Stage, p615_like

__all__ = ["Key", "SCHEMA", "STAGE_KEYS", "AXIS_KEYS", "AXIS_NAMES", "DESIGN_KEYS", "UNCERTAINTY_KEYS",
           "read_toml", "validate", "load_stage", "stage_from_dict", "design_from_dict", "load_config",
           "uncertainty_from_dict", "load_uncertainty"]


# ---------------------------------------------------------------- the schema
@dataclass(frozen=True)
class Key:
    """One allowed key: its kind, range and meaning.

    Parameters
    ----------
    kind : {"number", "integer", "string", "numbers", "strings", "counts"}
        ``"numbers"`` / ``"strings"`` are arrays of those; ``"counts"`` is one integer (for the
        four sub-networks) or a table of integers keyed m, c, k, co (a missing one keeps its
        default, :data:`~piezodesign.controllers.spec.DEFAULT_N_CENTRES`).
    check : {"", "positive", "nonneg"}
        Range of a number (of each element for arrays).
    choices : tuple of str
        Allowed values of a string (of each element for arrays), if restricted.
    doc : str
    """

    kind: str
    check: str = ""
    choices: tuple = ()
    doc: str = ""


STAGE_KEYS = {
    "control_period_s": Key("number", "positive", doc="controller sample time (s)"),
    "travel_um": Key("number", "positive", doc="travel per axis (um)"),
    "creep_pct_per_decade": Key("number", "nonneg", doc="creep, % of a step per decade"),
    "creep_time_constants_s": Key("numbers", "positive", doc="creep lag time constants (s)"),
    "noise_rms_um": Key("number", "nonneg", doc="sensor noise RMS (um)"),
    "delay_samples": Key("integer", "nonneg", doc="computation delay (periods)"),
    "v_min_V": Key("number", doc="amplifier minimum output (V)"),
    "v_max_V": Key("number", doc="amplifier maximum output (V)"),
    "slew_V_per_s": Key("number", "positive", doc="amplifier slew-rate limit (V/s)"),
    "effects_off": Key("strings", choices=EFFECTS, doc="effects switched off"),
}

AXIS_KEYS = {
    "mass_kg": Key("number", "positive", doc="moving mass (kg)"),
    "damping_N_s_per_m": Key("number", "nonneg", doc="damping (N s/m)"),
    "stiffness_N_per_m": Key("number", "positive", doc="stiffness (N/m)"),
    "natural_freq_Hz": Key("number", "positive", doc="undamped natural frequency (Hz)"),
    "damping_ratio": Key("number", "nonneg", doc="damping ratio"),
    "hysteresis": Key("string", doc='"default" or a model JSON path'),
    "coupling": Key("numbers", doc="ACE polynomial coefficients a_1, a_2, ..."),
    "perturbation_um": Key("number", "nonneg", doc="perturbation amplitude (um)"),
    "perturbation_freq_Hz": Key("number", "nonneg", doc="perturbation frequency (Hz)"),
}

AXIS_NAMES = ("x", "y")

DESIGN_KEYS = {
    "gain_margin_dB": Key("number", "positive", doc="gain margin of the SMC+RBF, PD and PI loops (dB)"),
    "phase_margin_deg": Key("number", "positive", doc="phase margin of the SMC+RBF, PD and PI loops (deg)"),
    "max_sensitivity": Key("number", "positive", doc="largest sensitivity peak of every loop, above 1"),
    "bias_share": Key("number", "nonneg", doc="share of the adaptation bandwidth on the biases, <= 1"),
    "eta2_factor": Key("number", "positive", doc="eta2 = factor (|P| + delta_eps)"),
    "n_centres": Key("counts", "positive", doc="Gaussians per sub-network: one integer, or a table m, c, k, co"),
    "sigma_mod_per_s": Key("number", "nonneg", doc="leakage of the weight law toward W* (1/s)"),
    "n_operators": Key("integer", "positive", doc="play operators of the identified models"),
    "eta2_um": Key("number", "positive", doc="override the designed eta2 (um)"),
    "lambda_per_s": Key("number", "positive", doc="override the designed lambda (1/s)"),
    "eta1_s": Key("number", "positive", doc="override the designed eta1 (s)"),
    "seed": Key("integer", "nonneg", doc="seed of the identification and simulation noise"),
    "error_spec_um": Key("number", "positive", doc="error the certificate must guarantee (um; default 1 % of travel)"),
}

UNCERTAINTY_KEYS = {
    "natural_freq_pct": Key("number", "nonneg", doc="resonance +- % at fixed mass and damping ratio"),
    "damping_ratio_min": Key("number", "nonneg", doc="lowest damping ratio"),
    "mass_pct": Key("number", "nonneg", doc="moving mass +- % at fixed stiffness"),
    "hysteresis_gain_pct": Key("number", "nonneg", doc="hysteresis gain +- %"),
    "extra_delay_samples": Key("integer", "nonneg", doc="extra periods of delay"),
    "hysteresis_shape_pct": Key("number", "nonneg", doc="sampling: each play weight +- %"),
    "coupling_scale": Key("numbers", doc="sampling: [low, high] factor on the coupling"),
    "creep_pct_per_decade": Key("numbers", "nonneg", doc="sampling: [low, high] creep (% per decade)"),
    "noise_rms_um": Key("numbers", "nonneg", doc="sampling: [low, high] sensor noise RMS (um)"),
}

#: Top-level sections: a table of keys, or a table of named sub-tables of keys.
SCHEMA = {
    "stage": STAGE_KEYS,
    "axis": {name: AXIS_KEYS for name in AXIS_NAMES},
    "design": DESIGN_KEYS,
    "uncertainty": UNCERTAINTY_KEYS,
}

_PHYSICAL = ("mass_kg", "damping_N_s_per_m", "stiffness_N_per_m")
_MODAL = ("natural_freq_Hz", "damping_ratio", "mass_kg")

# the Stage fields (or Axis fields) behind each entry of Stage.notes
_NOTE_FIELDS = {
    "travel_um": ("travel_um",), "voltage": ("v_min_V", "v_max_V"), "slew": ("slew_V_per_s",),
    "creep": ("creep_pct_per_decade", "creep_time_constants_s"), "noise": ("noise_rms_um",),
    "delay": ("delay_samples",), "coupling": ("coupling",),
    "perturbation": ("perturbation_um", "perturbation_freq_Hz"),
    "hysteresis": ("axes.hysteresis",),
    "resonance": ("axes.mass_kg", "axes.damping_N_s_per_m", "axes.stiffness_N_per_m"),
}


# ---------------------------------------------------------------- reading
def read_toml(path):
    """Parse a TOML file; I/O and syntax errors become :class:`ConfigError` with file and line.

    Parameters
    ----------
    path : str or path-like
        The TOML file, UTF-8.

    Returns
    -------
    dict
        The parsed document, unchecked (see :func:`validate`).

    Raises
    ------
    ConfigError
        If the file is missing, unreadable, not UTF-8, or not valid TOML (with line and
        column).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read file ({exc})") from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        m = re.search(r"\(at line (\d+), column (\d+)\)", msg)
        if m:
            what = msg[:m.start()].strip()
            raise ConfigError(f"{path}, line {m.group(1)}, column {m.group(2)}: "
                              f"TOML syntax error: {what}") from None
        m = re.search(r"\(at end of document\)", msg)
        where = "end of document" if m else "unknown position"
        raise ConfigError(f"{path}, {where}: TOML syntax error: {msg}") from None


# ---------------------------------------------------------------- validation
def _type_name(v):
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a float"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, list):
        return "an array"
    return f"a {type(v).__name__}"


def _show(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, dict):
        return "{...}"
    return repr(v)


def _suggest(word, options):
    options = list(options)
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    if not close:
        lower = {o.lower(): o for o in options}
        close = [lower[word.lower()]] if word.lower() in lower else []
    return close[0] if close else None


def _where_else(key, schema, here):
    """Dotted sections (other than ``here``) in which ``key`` is allowed."""
    found = []
    for sec, table in schema.items():
        if all(isinstance(v, Key) for v in table.values()):
            if key in table and sec != here:
                found.append(f"[{sec}]")
        else:
            for sub, keys in table.items():
                if key in keys and f"{sec}.{sub}" != here:
                    found.append(f"[{sec}.{sub}]")
    return found


def _unknown(key, allowed, path, source, schema, what="key"):
    dotted = f"{path}.{key}" if path else key
    msg = f"{source}: unknown {what} {dotted!r}"
    s = _suggest(key, allowed)
    if s is not None:
        msg += f"; did you mean {s!r}?"
    else:
        elsewhere = _where_else(key, schema, path)
        if elsewhere:
            msg += f"; it belongs in {' or '.join(elsewhere)}"
        else:
            msg += f"; allowed: {', '.join(allowed)}"
    return ConfigError(msg)


def _number(v, dotted, source, check, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{source}: {dotted} must be {kind}, got {_show(v)} ({_type_name(v)})")
    if integer and not isinstance(v, int):
        raise ConfigError(f"{source}: {dotted} must be an integer, got {_show(v)} ({_type_name(v)})")
    if not math.isfinite(v):
        raise ConfigError(f"{source}: {dotted} must be finite, got {v!r}")
    if check == "positive" and not v > 0:
        raise ConfigError(f"{source}: {dotted} must be positive, got {v!r}")
    if check == "nonneg" and v < 0:
        raise ConfigError(f"{source}: {dotted} must not be negative, got {v!r}")
    return v if integer else float(v)


def _string(v, dotted, source, choices):
    if not isinstance(v, str):
        raise ConfigError(f"{source}: {dotted} must be a string, got {_show(v)} ({_type_name(v)})")
    if choices and v not in choices:
        s = _suggest(v, choices)
        hint = f"; did you mean {s!r}?" if s else ""
        raise ConfigError(f"{source}: {dotted}: unknown value {v!r}{hint} (allowed: {', '.join(choices)})")
    return v


def _value(v, spec, dotted, source):
    if spec.kind == "number":
        return _number(v, dotted, source, spec.check)
    if spec.kind == "integer":
        return _number(v, dotted, source, spec.check, integer=True)
    if spec.kind == "string":
        return _string(v, dotted, source, spec.choices)
    if spec.kind == "counts":
        if isinstance(v, dict):
            out = list(DEFAULT_N_CENTRES)
            for k, e in v.items():
                if k not in SUBNETS:
                    s = _suggest(k, list(SUBNETS))
                    hint = f"; did you mean {s!r}?" if s else ""
                    raise ConfigError(f"{source}: unknown key {dotted}.{k}{hint} (sub-networks: {', '.join(SUBNETS)})")
                out[SUBNETS.index(k)] = _number(e, f"{dotted}.{k}", source, spec.check, integer=True)
            return tuple(out)
        if isinstance(v, list):
            raise ConfigError(f"{source}: {dotted} must be an integer or a table (m, c, k, co), got an array")
        return (_number(v, dotted, source, spec.check, integer=True),) * 4
    if spec.kind in ("numbers", "strings"):
        if not isinstance(v, list):
            raise ConfigError(f"{source}: {dotted} must be an array, got {_show(v)} ({_type_name(v)})")
        if spec.kind == "numbers":
            return tuple(_number(e, f"{dotted}[{i}]", source, spec.check) for i, e in enumerate(v))
        return tuple(_string(e, f"{dotted}[{i}]", source, spec.choices) for i, e in enumerate(v))
    raise AssertionError(f"unknown key kind {spec.kind!r}")  # a schema bug, not a user error


def _check_table(table, spec, path, source, schema):
    """Validate ``table`` against ``spec`` (keys -> Key, or names -> sub-spec)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: {path} must be a table, got {_show(table)} ({_type_name(table)})")
    out = {}
    for key, v in table.items():
        if key not in spec:
            raise _unknown(key, list(spec), path, source, schema)
        dotted = f"{path}.{key}"
        sub = spec[key]
        out[key] = _value(v, sub, dotted, source) if isinstance(sub, Key) else \
            _check_table(v, sub, dotted, source, schema)
    return out


def validate(doc, source="<dict>", schema=None):
    """Check a parsed document against ``schema`` (default :data:`SCHEMA`).

    Parameters
    ----------
    doc : dict
        The parsed document (sections of keys).
    source : str, optional
        Name used in the messages (the file name).
    schema : dict, optional
        Sections to :class:`Key` tables; default :data:`SCHEMA`.

    Returns
    -------
    dict
        The same nesting with numbers as floats (integers for ``"integer"`` keys) and
        arrays as tuples.

    Raises
    ------
    ConfigError
        For an unknown section or key (with the nearest valid name), a wrong type, a
        non-finite or out-of-range value, naming ``source`` and the dotted key.
    """
    schema = SCHEMA if schema is None else schema
    if not isinstance(doc, dict):
        raise ConfigError(f"{source}: expected a table of sections, got {_type_name(doc)}")
    out = {}
    for sec, table in doc.items():
        if sec not in schema:
            if not isinstance(table, dict):
                raise _unknown(sec, list(schema), "", source, schema, "top-level key")
            s = _suggest(sec, list(schema))
            hint = f"; did you mean [{s}]?" if s else f"; sections are {', '.join(f'[{k}]' for k in schema)}"
            raise ConfigError(f"{source}: unknown section [{sec}]{hint}")
        out[sec] = _check_table(table, schema[sec], sec, source, schema)
    return out


# ---------------------------------------------------------------- building the stage
def _load_hysteresis(value, dotted, source, base_dir, default):
    if value == "default":
        return default
    if not value.strip():
        raise ConfigError(f"{source}: {dotted} is empty: give \"default\" or a model JSON path")
    p = Path(value)
    if not p.is_absolute():
        p = Path(base_dir) / p
    try:
        return PrandtlIshlinskii.from_dict(load_json(p), source=str(p))
    except (DataError, ModelError) as exc:
        raise ConfigError(f"{source}: {dotted} = {value!r}: cannot load the model: {exc}") from None


def _axis(cfg, name, default, source, base_dir):
    path = f"axis.{name}"
    h = _load_hysteresis(cfg.get("hysteresis", "default"), f"{path}.hysteresis", source, base_dir,
                         default.hysteresis)
    modal = [k for k in ("natural_freq_Hz", "damping_ratio") if k in cfg]
    physical = [k for k in ("damping_N_s_per_m", "stiffness_N_per_m") if k in cfg]
    if modal and physical:
        raise ConfigError(
            f"{source}: {path}: give either (mass_kg, damping_N_s_per_m, stiffness_N_per_m) or "
            f"(natural_freq_Hz, damping_ratio, mass_kg), not both (got {path}.{modal[0]} and "
            f"{path}.{physical[0]})")
    try:
        if not modal and not physical and "mass_kg" not in cfg:
            return dataclasses.replace(default, hysteresis=h, name=name)
        if modal:
            return Axis.from_modal(cfg.get("natural_freq_Hz", default.natural_freq_Hz),
                                   cfg.get("damping_ratio", default.damping_ratio),
                                   cfg.get("mass_kg", default.mass_kg), h, name)
        return Axis(cfg.get("mass_kg", default.mass_kg),
                    cfg.get("damping_N_s_per_m", default.damping_N_s_per_m),
                    cfg.get("stiffness_N_per_m", default.stiffness_N_per_m), h, name)
    except (ConfigError, ModelError) as exc:
        raise ConfigError(f"{source}: {path}: {exc}") from None


def _update_notes(stage, default, source, effects_off):
    """Keep the default's note for each figure the file leaves at its default value."""
    def value(st, name):
        if name.startswith("axes."):
            return tuple(getattr(a, name[5:]) for a in st.axes)
        return getattr(st, name)
    for note, names in _NOTE_FIELDS.items():
        if any(value(stage, n) != value(default, n) for n in names):
            stage.notes[note] = f"set in {source}"
    if effects_off:
        stage.notes["effects_off"] = f"switched off in {source}: {', '.join(effects_off)}"
    stage.notes["source"] = source


def stage_from_dict(d, source="<dict>", *, base_dir=None):
    """A :class:`~piezodesign.stage.plant.Stage` from a parsed stage document.

    Parameters
    ----------
    d : dict
        The document (as from ``tomllib``); see the module docstring for the schema.
    source : str
        Name used in error messages (the file name).
    base_dir : path-like, optional
        Folder against which relative hysteresis paths resolve; default the current
        working directory.

    Returns
    -------
    Stage
        The stage, its figures' provenance in ``notes``; effects named in
        ``stage.effects_off`` are switched off.

    Raises
    ------
    ConfigError
        Naming ``source`` and the dotted key at fault.
    """
    cfg = validate(d, source)
    cfg.pop("design", None)   # read by design_from_dict
    base_dir = Path.cwd() if base_dir is None else Path(base_dir)
    default = p615_like()
    st = cfg.get("stage", {})
    ax_cfg = cfg.get("axis", {})
    axes = tuple(_axis(ax_cfg.get(name, {}), name, default.axes[i], source, base_dir)
                 for i, name in enumerate(AXIS_NAMES))

    def get(key):
        return st.get(key, getattr(default, key))

    def per_axis(key, default_pair):
        return tuple(ax_cfg.get(name, {}).get(key, default_pair[i]) for i, name in enumerate(AXIS_NAMES))

    lo, hi = get("v_min_V"), get("v_max_V")
    if not lo < hi:
        raise ConfigError(f"{source}: stage.v_min_V ({lo:g}) must be below stage.v_max_V ({hi:g})")
    pct, taus = get("creep_pct_per_decade"), tuple(get("creep_time_constants_s"))
    if pct * len(taus) >= 100:
        raise ConfigError(
            f"{source}: stage.creep_pct_per_decade ({pct:g}) times the number of "
            f"stage.creep_time_constants_s ({len(taus)}) must stay below 100 %")
    try:
        stage = Stage(
            axes=axes,
            control_period_s=get("control_period_s"),
            travel_um=get("travel_um"),
            coupling=per_axis("coupling", default.coupling),
            creep_pct_per_decade=pct,
            creep_time_constants_s=taus,
            perturbation_um=per_axis("perturbation_um", default.perturbation_um),
            perturbation_freq_Hz=per_axis("perturbation_freq_Hz", default.perturbation_freq_Hz),
            noise_rms_um=get("noise_rms_um"),
            delay_samples=get("delay_samples"),
            v_min_V=lo,
            v_max_V=hi,
            slew_V_per_s=get("slew_V_per_s"),
            notes=dict(default.notes),
        )
        off = st.get("effects_off", ())
        _update_notes(stage, default, source, off)
        return stage.without(*off) if off else stage
    except ConfigError as exc:  # a rule of Stage not mirrored above
        raise ConfigError(f"{source}: {exc}") from None


def load_stage(path):
    """Load and validate a stage TOML file (see the module docstring for the schema).

    Hysteresis model paths are relative to the file's folder.

    Parameters
    ----------
    path : str or path-like
        The stage TOML file.

    Returns
    -------
    Stage
        The stage the file describes (the default P-615-like stage where it is silent).

    Raises
    ------
    ConfigError
        Naming the file and the dotted key (or the line of a syntax error).
    """
    path = Path(path)
    return stage_from_dict(read_toml(path), source=str(path), base_dir=path.parent)


def design_from_dict(d, source="<dict>"):
    """The :class:`~piezodesign.controllers.spec.DesignSpec` of a document's ``[design]`` section.

    Parameters
    ----------
    d : dict
        The parsed document; only ``[design]`` is used (the rest is still validated).
    source : str, optional
        Name used in the messages (the file name).

    Returns
    -------
    DesignSpec
        The defaults, replaced by the keys the section gives.

    Raises
    ------
    ConfigError
        For a bad key or value in the document, naming ``source`` and the dotted key.
    """
    cfg = validate(d, source).get("design", {})
    if cfg.get("bias_share", 0.0) > 1.0:
        raise ConfigError(f"{source}: design.bias_share must be at most 1, got {cfg['bias_share']:g}")
    if cfg.get("max_sensitivity", 2.0) <= 1.0:
        raise ConfigError(f"{source}: design.max_sensitivity must be above 1, got {cfg['max_sensitivity']:g}")
    return DesignSpec(**cfg)


def load_config(path):
    """``(stage, design_spec)`` from a TOML file with ``[stage]``, ``[axis.*]`` and ``[design]``.

    Parameters
    ----------
    path : str or path-like
        The TOML file; hysteresis model paths are relative to its folder.

    Returns
    -------
    (Stage, DesignSpec)
        The stage and the design specification the file describes.

    Raises
    ------
    ConfigError
        As for :func:`load_stage`, or for a ``[design]`` value out of range.
    """
    path = Path(path)
    doc = read_toml(path)
    spec = dataclasses.replace(design_from_dict(doc, source=str(path)),
                               uncertainty=uncertainty_from_dict(doc, source=str(path)))
    return stage_from_dict(doc, source=str(path), base_dir=path.parent), spec


def uncertainty_from_dict(d, source="<dict>"):
    """The :class:`~piezodesign.stage.uncertainty.UncertaintySet` of a document's ``[uncertainty]`` section.

    Parameters
    ----------
    d : dict
        A parsed TOML document; a missing section gives the defaults.
    source : str
        Name used in the messages (the file name).

    Returns
    -------
    UncertaintySet
        The section's figures, the defaults where it is silent.

    Raises
    ------
    ConfigError
        For a bad key or value, naming ``source`` and the dotted key.
    """
    cfg = dict(validate(d, source).get("uncertainty", {}))
    for name in ("coupling_scale", "creep_pct_per_decade", "noise_rms_um"):
        if name in cfg:
            if len(cfg[name]) != 2:
                raise ConfigError(f"{source}: uncertainty.{name} must be [low, high], got {cfg[name]!r}")
            cfg[name] = tuple(cfg[name])
    try:
        return UncertaintySet(**cfg)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_uncertainty(path):
    """The uncertainty set of a TOML file (its ``[uncertainty]`` section, or the defaults).

    Parameters
    ----------
    path : str or path-like
        The TOML file.

    Returns
    -------
    UncertaintySet
        As from :func:`uncertainty_from_dict`.

    Raises
    ------
    ConfigError
        As for :func:`load_stage`, or for an uncertainty figure out of range.
    """
    path = Path(path)
    return uncertainty_from_dict(read_toml(path), source=str(path))

"""Tuned controllers as strict-JSON artefacts: written by ``piezodesign design``, read back to the
same controller (same kernel, same parameter arrays) by :func:`load_controller`.

Format ``piezodesign.controller/3``: an object with ``format``, ``toolbox_version`` (the
``piezodesign.__version__`` that wrote it), ``content_sha256``, ``kind`` (``"smc"`` or
``"pid"``), ``name``, ``dt_s``, ``models`` (two hysteresis models, see
:meth:`~piezodesign.hysteresis.model.PrandtlIshlinskii.to_dict`) and the kind's own keys.
``content_sha256`` is the SHA-256 of the canonical JSON (:func:`content_hash`) of the object
without that key: a file changed after it was written (tampered, truncated, edited) no longer
matches and is refused.  Files of another format version are refused too (/2 held one
Gaussian count for the four sub-networks; /3 holds the weights, ``initial_weights`` and
``reference_weights``, as ``[axis][sub-network][weight]`` with rows of ``L_k + 1``).

An artefact holds the controller's construction arguments, never its packed arrays: the
loader rebuilds the controller, whose ``setup`` packs the arrays through the layouts of
:mod:`piezodesign.kernels.layout`, so a loaded controller has exactly the parameter and
state arrays of the one that was saved.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import hashlib
import json

from piezodesign import __version__
from piezodesign.errors import ArtefactError, ConfigError, ModelError
from piezodesign.io.files import dumps_json, load_json, write_atomic
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.controllers.pid import PID, PIDGains
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.smc import SMCGains, SlidingModeController, weights_to_lists

__all__ = ["FORMAT", "HASH_KEY", "content_hash", "check_artefact", "controller_to_dict", "controller_from_dict", "save_controller", "load_controller"]

FORMAT = "piezodesign.controller/3"   # /3: a Gaussian count per sub-network (weight rows of different lengths)
#: The key of the content hash.
HASH_KEY = "content_sha256"


def content_hash(d):
    """SHA-256 of the canonical JSON of ``d`` without :data:`HASH_KEY`.

    Canonical: keys sorted, no whitespace, ASCII, no NaN or infinity (``repr`` of each float).

    Parameters
    ----------
    d : dict
        An artefact.

    Returns
    -------
    str
        The hex digest.
    """
    body = {k: v for k, v in d.items() if k != HASH_KEY}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def check_artefact(d, source="<artefact>"):
    """Check an artefact's format version, toolbox version and content hash.

    Parameters
    ----------
    d : object
        What the file parsed to.
    source : str
        Where it was read from, for messages.

    Raises
    ------
    ArtefactError
        Naming ``source`` and the field: not an object, another format, no or a malformed
        ``toolbox_version``, a missing or mismatching ``content_sha256``.
    """
    if not isinstance(d, dict):
        raise ArtefactError(f"{source}: not a controller artefact (expected a JSON object)")
    if d.get("format") != FORMAT:
        raise ArtefactError(f"{source}: not a controller artefact of this version: field 'format' is"
                            f" {d.get('format')!r}, this toolbox reads {FORMAT!r} (re-run piezodesign design)")
    v = d.get("toolbox_version")
    if not isinstance(v, str) or not v:
        raise ArtefactError(f"{source}: field 'toolbox_version' must be a version string, got {v!r}")
    h = d.get(HASH_KEY)
    if not isinstance(h, str):
        raise ArtefactError(f"{source}: field {HASH_KEY!r} is missing or not a string")
    if h != content_hash(d):
        raise ArtefactError(f"{source}: field {HASH_KEY!r} does not match the content: the file was"
                            " changed after it was written")
#: The fields of SMCGains written as plain values (the networks are written apart, the notes not at all).
_SMC_FIELDS = tuple(f.name for f in dataclasses.fields(SMCGains) if f.name not in ("nets", "notes"))


def _smc_gains_to_dict(g):
    d = {f: getattr(g, f) for f in _SMC_FIELDS}
    d["K"] = list(g.K)
    d["model"] = list(g.model)
    d["w_max_um"] = None if not np.isfinite(g.w_max_um) else g.w_max_um
    d["w_radius_um"] = None if not np.isfinite(g.w_radius_um) else g.w_radius_um
    d["resonance_filter"] = None if g.resonance_filter is None else g.resonance_filter.to_dict()
    d["coupling_filter"] = None if g.coupling_filter is None else g.coupling_filter.to_dict()
    d["velocity_input_filter"] = None if g.velocity_input_filter is None else g.velocity_input_filter.to_dict()
    d["nets"] = [{"centres": n.centres.tolist(), "width": n.width} for n in g.nets]
    return d


def controller_to_dict(controller):
    """A plain-Python description of a controller.

    Parameters
    ----------
    controller : SlidingModeController or PID
        The controller to describe.

    Returns
    -------
    dict
        Strict-JSON friendly (infinite values as ``None``), with its content hash.

    Raises
    ------
    ConfigError
        For any other kind of controller.
    """
    base = {"format": FORMAT, "toolbox_version": __version__, "name": controller.name, "dt_s": controller.dt_s,
            "models": [m.to_dict() for m in controller.models]}
    if isinstance(controller, SlidingModeController):
        d = {**base, "kind": "smc", "v_range_V": list(controller.v_range_V),
                "gains": [_smc_gains_to_dict(g) for g in controller.gains],
                "initial_weights": weights_to_lists(controller.initial_weights),
                "reference_weights": weights_to_lists(controller.reference_weights),
                "lyapunov_mass_s2": list(controller.lyapunov_mass_s2)}
    elif isinstance(controller, PID):
        d = {**base, "kind": "pid", "gains": [g.to_dict() for g in controller.gains],
                "v_min_V": controller.v_min_V, "v_max_V": controller.v_max_V,
                "slew_V_per_s": None if not np.isfinite(controller.slew_V_per_s) else controller.slew_V_per_s,
                "anti_windup": controller.anti_windup,
                "coupling": None if controller.coupling is None else [list(r) for r in controller.coupling],
                "travel_um": controller.travel_um,
                "coupling_filter": None if controller.coupling_filter is None else controller.coupling_filter.to_dict()}
    else:
        raise ConfigError(f"cannot describe a {type(controller).__name__} as an artefact")
    d = json.loads(dumps_json(d))   # plain values, as a reader sees them
    d[HASH_KEY] = content_hash(d)
    return d


def _keys(d, allowed, where):
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected an object, got {type(d).__name__}")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}")
    missing = sorted(set(allowed) - set(d))
    if missing:
        raise ConfigError(f"{where}: missing key {missing[0]!r}")


def controller_from_dict(d, source="<artefact>"):
    """The controller an artefact describes.

    Parameters
    ----------
    d : dict
        An artefact, as :func:`controller_to_dict` writes it.
    source : str
        Where ``d`` was read from, for messages.

    Returns
    -------
    SlidingModeController or PID

    Raises
    ------
    ConfigError
        Naming ``source`` and the key at fault, for a wrong format or kind, an unknown or
        missing key, or values the controller rejects.
    """
    common = ("format", "toolbox_version", HASH_KEY, "kind", "name", "dt_s", "models")
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        check_artefact(d, source)
    kind = d.get("kind")
    own = {"smc": ("v_range_V", "gains", "initial_weights", "reference_weights", "lyapunov_mass_s2"),
           "pid": ("gains", "v_min_V", "v_max_V", "slew_V_per_s", "anti_windup")}
    if kind not in own:
        raise ConfigError(f"{source}: kind must be 'smc' or 'pid', got {kind!r}")
    # written before the comparators compensated the coupling: none
    optional = {"pid": {"coupling": None, "travel_um": None, "coupling_filter": None}}.get(kind, {})
    _keys({**optional, **d}, common + own[kind] + tuple(optional), source)
    check_artefact(d, source)
    d = {**optional, **d}
    try:
        models = tuple(PrandtlIshlinskii.from_dict(m, f"{source}: models[{i}]")
                       for i, m in enumerate(d["models"]))
        if kind == "pid":
            gains = tuple(PIDGains(**g) for g in d["gains"])
            return PID(models, d["dt_s"], gains, d["v_min_V"], d["v_max_V"],
                       slew_V_per_s=d["slew_V_per_s"], anti_windup=d["anti_windup"], name=d["name"],
                       coupling=d["coupling"], travel_um=d["travel_um"], coupling_filter=d["coupling_filter"])
        gains = []
        for i, g in enumerate(d["gains"]):
            # absent: written before the filters existed
            g = ({"resonance_filter": None, "coupling_filter": None, "velocity_input_filter": None, **g}
                 if isinstance(g, dict) else g)
            _keys(g, _SMC_FIELDS + ("nets",), f"{source}: gains[{i}]")
            kw = {f: g[f] for f in _SMC_FIELDS}
            kw["K"] = tuple(kw["K"])
            kw["model"] = tuple(kw["model"])
            kw["w_max_um"] = float("inf") if kw["w_max_um"] is None else kw["w_max_um"]
            kw["w_radius_um"] = float("inf") if kw["w_radius_um"] is None else kw["w_radius_um"]
            kw["nets"] = tuple(SubNetwork(np.asarray(n["centres"], float), n["width"]) for n in g["nets"])
            gains.append(SMCGains(**kw))
        return SlidingModeController(models, tuple(gains), d["dt_s"], tuple(d["v_range_V"]), d["name"],
                                     initial_weights=d["initial_weights"],
                                     reference_weights=d["reference_weights"],
                                     lyapunov_mass_s2=tuple(d["lyapunov_mass_s2"]))
    except (TypeError, KeyError, ValueError) as exc:
        if isinstance(exc, (ConfigError, ModelError)):
            raise ConfigError(f"{source}: {exc}") from None
        raise ConfigError(f"{source}: malformed artefact: {exc}") from None


def save_controller(controller, path):
    """Write a controller's artefact atomically as strict JSON.

    Parameters
    ----------
    controller : SlidingModeController or PID
        The controller to save.
    path : str or pathlib.Path
        The file to write.

    Raises
    ------
    ConfigError
        For a controller that has no artefact form.
    """
    write_atomic(path, dumps_json(controller_to_dict(controller)) + "\n")


def load_controller(path):
    """Read an artefact written by :func:`save_controller`.

    Parameters
    ----------
    path : str or pathlib.Path
        The artefact file.

    Returns
    -------
    SlidingModeController or PID
        Built by :func:`controller_from_dict`, whose errors name the file and the key.

    Raises
    ------
    DataError
        For a file that is not strict JSON (truncated, NaN, duplicate keys).
    ArtefactError
        For a wrong format version or content hash (see :func:`check_artefact`).
    ConfigError
        For a missing, unknown or bad key.
    """
    return controller_from_dict(load_json(path), source=str(path))

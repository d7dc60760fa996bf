"""The default stage's "true" hysteresis, derived from measured data.

``default_hysteresis.json`` beside this file was fitted to the DBO actuator loop
(``shared/data/dbo``, MIT licence) by ``scripts/derive_default_hysteresis.py``, which
says how it was rescaled; the package ships the model, not the data.
"""

import json
from functools import lru_cache
from pathlib import Path

from piezodesign.hysteresis.model import PrandtlIshlinskii

__all__ = ["default_hysteresis"]

_PATH = Path(__file__).with_name("default_hysteresis.json")


@lru_cache(maxsize=1)
def default_hysteresis():
    """The P-615-like stage's true hysteresis (V to um): asymmetric, rate-dependent, 40 operators.

    Returns
    -------
    PrandtlIshlinskii
        The model read from ``default_hysteresis.json`` (cached: one object per process).

    Raises
    ------
    ModelError
        If the shipped file does not describe a valid model.
    """
    return PrandtlIshlinskii.from_dict(json.loads(_PATH.read_text())["model"], source=str(_PATH))

"""How far the real stage may differ from its model: an uncertainty set, its corners, samples.

An engineer knows a stage's figures to about ±30 %.  :class:`UncertaintySet` states by how
much each figure may differ; :class:`Perturbation` is one such difference, applied to a
nominal stage with :meth:`Perturbation.apply`.  Robust design checks a controller at every
corner of the set (:meth:`UncertaintySet.corners`); robustness studies run it on random
members (:meth:`UncertaintySet.sample`).

What each figure means:

* resonance: the natural frequency scaled by ``1 ± natural_freq_pct / 100`` at fixed
  moving mass and damping ratio;
* damping: the damping ratio anywhere from ``damping_ratio_min`` up to its nominal value
  (an axis already below ``damping_ratio_min`` keeps its own);
* moving mass: scaled by ``1 ± mass_pct / 100`` at fixed stiffness and damping
  coefficient, so the resonance falls (rises) by ``1 / sqrt(factor)`` and the damping
  ratio with it;
* hysteresis gain: the hysteresis output scaled by ``1 ± hysteresis_gain_pct / 100``
  (:meth:`piezodesign.hysteresis.model.PrandtlIshlinskii.scaled`);
* delay: up to ``extra_delay_samples`` more periods of computation delay.

A member's damping ratio applies to each axis whose nominal one is higher.  Sampling only
(not corners): the hysteresis shape (each play weight but the linear one
scaled by its own factor within ``± hysteresis_shape_pct``), the coupling scaled by a
factor in ``coupling_scale`` (a negative factor flips its sign), creep and sensor noise
drawn from their ranges.  Draws are uniform; the delay is drawn as an integer.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError

__all__ = ["UncertaintySet", "Perturbation"]


def _range(name, value, *, nonneg=False):
    if value is None:
        return None
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair [low, high], got {value!r}") from None
    lo, hi = number(f"{name}[0]", lo, nonneg=nonneg), number(f"{name}[1]", hi, nonneg=nonneg)
    if lo > hi:
        raise ConfigError(f"{name} must be [low, high] with low <= high, got [{lo:g}, {hi:g}]")
    return (lo, hi)


@dataclass(frozen=True)
class Perturbation:
    """One member of an uncertainty set, relative to a nominal stage.

    Parameters
    ----------
    natural_freq_factor : float
        Natural frequency scale at fixed mass and damping ratio.
    damping_ratio : float or None
        Damping ratio of every axis whose nominal one is higher; ``None`` keeps the nominal.
    mass_factor : float
        Moving-mass scale at fixed stiffness and damping coefficient.
    hysteresis_gain_factor : float
        Scale of the hysteresis output.
    extra_delay_samples : int
        Periods of delay added to the nominal.
    hysteresis_shape : tuple of float
        Per-operator weight factors for operators ``1, 2, ...`` (empty: the nominal shape);
        shorter than the model, the remaining operators keep their weights.
    coupling_factor : float
        Scale of the coupling coefficients (negative flips the sign).
    creep_pct_per_decade, noise_rms_um : float or None
        Replace the nominal creep and sensor noise; ``None`` keeps them.
    label : str
        A name for tables (``"nominal"``, ``"corner 3"``, ``"case 17"``).

    Raises
    ------
    ConfigError
        If a factor is not a positive finite number (``coupling_factor`` may be any
        finite number) or the delay is negative.
    """

    natural_freq_factor: float = 1.0
    damping_ratio: float | None = None
    mass_factor: float = 1.0
    hysteresis_gain_factor: float = 1.0
    extra_delay_samples: int = 0
    hysteresis_shape: tuple = ()
    coupling_factor: float = 1.0
    creep_pct_per_decade: float | None = None
    noise_rms_um: float | None = None
    label: str = ""

    def __post_init__(self):
        for name in ("natural_freq_factor", "mass_factor", "hysteresis_gain_factor"):
            object.__setattr__(self, name, number(name, getattr(self, name), positive=True))
        object.__setattr__(self, "coupling_factor", number("coupling_factor", self.coupling_factor))
        for name in ("damping_ratio", "creep_pct_per_decade", "noise_rms_um"):
            object.__setattr__(self, name, number(name, getattr(self, name), nonneg=True, optional=True))
        d = self.extra_delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise ConfigError(f"extra_delay_samples must be a non-negative integer, got {d!r}")
        object.__setattr__(self, "extra_delay_samples", int(d))
        object.__setattr__(self, "hysteresis_shape", tuple(
            number(f"hysteresis_shape[{i}]", f, positive=True) for i, f in enumerate(self.hysteresis_shape)))

    def apply(self, stage):
        """The stage this perturbation describes.

        Parameters
        ----------
        stage : piezodesign.stage.plant.Stage
            The nominal stage.

        Returns
        -------
        piezodesign.stage.plant.Stage
            A new stage; ``stage`` is not changed.

        Raises
        ------
        NotInvertibleError
            If the perturbed hysteresis shape is no longer invertible (a loading slope not
            positive).
        """
        from piezodesign.stage.plant import Axis

        axes = []
        for ax in stage.axes:
            zeta = ax.damping_ratio
            if self.damping_ratio is not None:
                zeta = min(zeta, self.damping_ratio)
            modal = Axis.from_modal(ax.natural_freq_Hz * self.natural_freq_factor, zeta, ax.mass_kg,
                                    self._hysteresis(ax.hysteresis), ax.name)
            axes.append(dataclasses.replace(modal, mass_kg=modal.mass_kg * self.mass_factor))
        kw = {"axes": tuple(axes),
              "delay_samples": stage.delay_samples + self.extra_delay_samples,
              "coupling": tuple(tuple(self.coupling_factor * c for c in row) for row in stage.coupling)}
        if self.creep_pct_per_decade is not None:
            kw["creep_pct_per_decade"] = self.creep_pct_per_decade
        if self.noise_rms_um is not None:
            kw["noise_rms_um"] = self.noise_rms_um
        return dataclasses.replace(stage, **kw)

    def linear_axis(self, w_rad_s, zeta, gain=1.0, delay_samples=0):
        """The linearised axis this perturbation makes of a nominal one, as :meth:`apply` does.

        The resonance scales by ``natural_freq_factor / sqrt(mass_factor)``, the damping
        ratio is capped at ``damping_ratio`` and divided by ``sqrt(mass_factor)``
        (stiffness and damping coefficient fixed), the compensated plant's static gain
        scales with the hysteresis gain, and the delay grows.

        Parameters
        ----------
        w_rad_s, zeta : float
            Nominal natural frequency (rad/s) and damping ratio.
        gain : float, optional
            Nominal static gain of the compensated plant.
        delay_samples : int, optional
            Nominal computation delay (periods).

        Returns
        -------
        (float, float, float, int)
            ``(w_rad_s, zeta, gain, delay_samples)`` of the perturbed axis.
        """
        z = zeta if self.damping_ratio is None else min(zeta, self.damping_ratio)
        s = float(np.sqrt(self.mass_factor))
        return (float(w_rad_s) * self.natural_freq_factor / s, float(z) / s,
                float(gain) * self.hysteresis_gain_factor, int(delay_samples) + self.extra_delay_samples)

    def _hysteresis(self, model):
        if self.hysteresis_shape:
            w = model.weights.copy()
            n = min(len(self.hysteresis_shape), w.size - 1)
            w[1:1 + n] *= np.asarray(self.hysteresis_shape[:n])
            model = dataclasses.replace(model, weights=w)
            model.check_invertible()
        return model.scaled(self.hysteresis_gain_factor) if self.hysteresis_gain_factor != 1.0 else model

    def to_dict(self):
        """The perturbation as plain numbers, for tables and JSON.

        Returns
        -------
        dict
            Every field; ``hysteresis_shape`` as a list.
        """
        d = dataclasses.asdict(self)
        d["hysteresis_shape"] = list(self.hysteresis_shape)
        return d


@dataclass(frozen=True)
class UncertaintySet:
    """By how much the real stage may differ from its model (the TOML ``[uncertainty]`` section).

    Parameters
    ----------
    natural_freq_pct : float
        Resonance ``± %`` at fixed mass and damping ratio (default 30).
    damping_ratio_min : float
        Lowest damping ratio (default 0.01).
    mass_pct : float
        Moving mass ``± %`` at fixed stiffness and damping coefficient (default 50), below 100.
    hysteresis_gain_pct : float
        Hysteresis gain ``± %`` (default 20), below 100.
    extra_delay_samples : int
        Extra periods of delay (default 1).
    hysteresis_shape_pct : float
        Sampling only: each play weight but the linear one within ``± %`` (default 0), below 100.
    coupling_scale : (float, float)
        Sampling only: range of the coupling factor (default ``(1, 1)``: as nominal;
        ``(-1, 1)`` draws both signs).
    creep_pct_per_decade, noise_rms_um : (float, float) or None
        Sampling only: ranges of creep and sensor noise (default ``None``: nominal).

    Raises
    ------
    ConfigError
        If a figure is out of its range, naming it.
    """

    natural_freq_pct: float = 30.0
    damping_ratio_min: float = 0.01
    mass_pct: float = 50.0
    hysteresis_gain_pct: float = 20.0
    extra_delay_samples: int = 1
    hysteresis_shape_pct: float = 0.0
    coupling_scale: tuple = (1.0, 1.0)
    creep_pct_per_decade: tuple | None = None
    noise_rms_um: tuple | None = None

    def __post_init__(self):
        for name in ("natural_freq_pct", "mass_pct", "hysteresis_gain_pct", "hysteresis_shape_pct"):
            v = number(f"uncertainty.{name}", getattr(self, name), nonneg=True)
            if v >= 100:
                raise ConfigError(f"uncertainty.{name} must be below 100, got {v:g}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "damping_ratio_min",
                           number("uncertainty.damping_ratio_min", self.damping_ratio_min, nonneg=True))
        d = self.extra_delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise ConfigError(f"uncertainty.extra_delay_samples must be a non-negative integer, got {d!r}")
        object.__setattr__(self, "extra_delay_samples", int(d))
        object.__setattr__(self, "coupling_scale", _range("uncertainty.coupling_scale", self.coupling_scale))
        for name in ("creep_pct_per_decade", "noise_rms_um"):
            object.__setattr__(self, name, _range(f"uncertainty.{name}", getattr(self, name), nonneg=True))

    def corners(self):
        """Every corner of the set, the nominal first.

        The corners combine the extremes of resonance, damping, mass, hysteresis gain and
        delay (up to 32); a figure with no spread contributes one value.

        Returns
        -------
        list of Perturbation
            ``[nominal, corner 1, corner 2, ...]``.
        """
        def two(pct):
            return (1.0,) if pct == 0 else (1.0 - pct / 100, 1.0 + pct / 100)

        values = itertools.product(two(self.natural_freq_pct), (None, self.damping_ratio_min),
                                   two(self.mass_pct), two(self.hysteresis_gain_pct),
                                   sorted({0, self.extra_delay_samples}))
        out = [Perturbation(label="nominal")]
        for k, (f, z, m, g, d) in enumerate(values, start=1):
            out.append(Perturbation(natural_freq_factor=f, damping_ratio=z, mass_factor=m,
                                    hysteresis_gain_factor=g, extra_delay_samples=d, label=f"corner {k}"))
        return out

    def sample(self, stage, rng, n):
        """``n`` members drawn uniformly from the set around ``stage``.

        Parameters
        ----------
        stage : piezodesign.stage.plant.Stage
            The nominal stage (its damping ratios bound the damping draw, its hysteresis
            models give the number of shape factors).
        rng : numpy.random.Generator
            The source of randomness (the same seed gives the same members).
        n : int
            How many.

        Returns
        -------
        list of Perturbation
            Labelled ``"case 0"``, ``"case 1"``, ...

        Raises
        ------
        ConfigError
            If ``n`` is not a positive integer.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"n must be a positive integer, got {n!r}")

        def around(pct):
            return float(rng.uniform(1.0 - pct / 100, 1.0 + pct / 100))

        def within(r):
            return None if r is None else float(rng.uniform(*r))

        n_operators = max(ax.hysteresis.weights.size for ax in stage.axes)
        zeta_max = max(max(ax.damping_ratio for ax in stage.axes), self.damping_ratio_min)
        out = []
        for k in range(int(n)):
            shape = ()
            if self.hysteresis_shape_pct > 0 and n_operators > 1:
                shape = tuple(rng.uniform(1 - self.hysteresis_shape_pct / 100, 1 + self.hysteresis_shape_pct / 100,
                                          n_operators - 1))
            out.append(Perturbation(
                natural_freq_factor=around(self.natural_freq_pct),
                damping_ratio=float(rng.uniform(self.damping_ratio_min, zeta_max)),
                mass_factor=around(self.mass_pct),
                hysteresis_gain_factor=around(self.hysteresis_gain_pct),
                extra_delay_samples=int(rng.integers(0, self.extra_delay_samples + 1)),
                hysteresis_shape=shape,
                coupling_factor=float(rng.uniform(*self.coupling_scale)),
                creep_pct_per_decade=within(self.creep_pct_per_decade),
                noise_rms_um=within(self.noise_rms_um),
                label=f"case {k}"))
        return out

    def to_dict(self):
        """The set as plain numbers, for tables and JSON.

        Returns
        -------
        dict
        """
        d = dataclasses.asdict(self)
        for name in ("coupling_scale", "creep_pct_per_decade", "noise_rms_um"):
            d[name] = None if d[name] is None else list(d[name])
        return d


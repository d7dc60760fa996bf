"""Prandtl–Ishlinskii hysteresis: play operators, models and their analytic inverses.

One model class covers the three variants of the paper and its references:

* classical (Eq. 7): ``y = offset + sum_i w_i F_{r_i}[v]`` with ``r_0 = 0`` (the linear term);
* asymmetric (modified, after Kuhnen): the classical sum ``z`` passed through a
  superposition of one-sided dead-zone operators,
  ``y = offset + z + sum_k g_k max(z - d_k, 0)``, which bends the two branches differently;
* rate-dependent (after Ang et al. 2007): the loop widens with the input rate: the
  hysteretic part of each operator with ``r_i > 0`` scales with the rate,
  ``w_i p_i -> w_i (p_i + (f - 1)(p_i - v))`` with ``f = 1 + a |rho|``, ``i >= 1``, so
  the loop's centre curve and its end slope stay put.  This equals a classical model
  with weights ``w'_0 = w_0 - (f - 1) sum_{i>=1} w_i``, ``w'_i = f w_i``.
  In discrete time ``rho`` is the input rate low-pass filtered with time constant
  ``tau`` up to the previous sample; with that definition the inverse below is exact,
  not approximate (the weights are known before the sample is inverted).  The filter
  is what keeps the inverse well conditioned: an unfiltered one-sample difference makes
  the output depend on the previous input ``a |z| / dt`` times more than on the current
  one, and the inverse then amplifies rounding errors from sample to sample.

The inverse is the closed-form inverse Prandtl–Ishlinskii operator: inverse thresholds
``r'_i = sum_{j<=i} w_j (r_i - r_j)``, inverse weights ``w'_0 = 1/s_0``,
``w'_i = 1/s_i - 1/s_{i-1}`` with the loading-curve slopes ``s_i = sum_{j<=i} w_j``,
and the dead-zone part inverted the same way.  The inverse operators' state is derived
from the forward play-operator state at every sample, ``q_i = s_i p_i + sum_{j>i} w_j p_j``,
so forward model and inverse share one state and the inverse always starts consistent.

The sample-by-sample kernels (:func:`~piezodesign.kernels.hysteresis.hyst_step`,
:func:`~piezodesign.kernels.hysteresis.hyst_inverse_step`) live in
:mod:`piezodesign.kernels.hysteresis`; they are the single implementation used by the
simulator, the controllers and this class.  They take the model packed into one float
array (:meth:`PrandtlIshlinskii.pack`, layout in :mod:`piezodesign.kernels.layout`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from piezodesign.errors import ModelError, NotInvertibleError
from piezodesign.kernels.hysteresis import hyst_evaluate, hyst_inverse_step, hyst_invert, hyst_step
from piezodesign.kernels.hysteresis import play_bank  # noqa: F401  (still imported from here by identification)
from piezodesign.kernels.layout import hysteresis_layouts

__all__ = ["PrandtlIshlinskii", "INITIAL_HISTORIES"]

INITIAL_HISTORIES = ("relaxed", "rising", "falling", "virgin")


# ---------------------------------------------------------------- the model
def _as_vector(name, x):
    a = np.atleast_1d(np.asarray(x, dtype=float))
    if a.ndim != 1:
        raise ModelError(f"{name} must be one-dimensional, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name} holds a non-finite value: {a.tolist()}")
    a = a.copy()
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class PrandtlIshlinskii:
    """A Prandtl–Ishlinskii hysteresis model (classical, asymmetric or rate-dependent).

    Parameters
    ----------
    thresholds : array_like, shape (n,)
        Play-operator thresholds in input units, ``0 = r_0 < r_1 < ...``.
    weights : array_like, shape (n,)
        Operator weights, output units per input unit; ``w_0`` is the linear term.
    deadzone_thresholds : array_like, shape (m,), optional
        One-sided dead-zone thresholds ``d_k`` (output units, before ``offset``), increasing.
    deadzone_weights : array_like, shape (m,), optional
        Dead-zone weights ``g_k``.
    offset : float
        Output offset.
    rate_gain_s_per_V : float
        Rate dependence ``a``: the hysteretic parts ``w_i (p_i - v)``, ``i >= 1``, scale
        by ``1 + a |dv/dt|``.
    rate_max_V_per_s : float
        Rate above which the weights stop changing; must be finite when ``a != 0``.
    rate_time_constant_s : float
        Time constant of the low-pass filter on the input rate.
    input_unit, output_unit : str
        Units, for reports.

    Raises
    ------
    ModelError
        When the parameters do not describe a valid model (shapes, order, non-finite values).
    """

    thresholds: np.ndarray
    weights: np.ndarray
    deadzone_thresholds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    deadzone_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    offset: float = 0.0
    rate_gain_s_per_V: float = 0.0
    rate_max_V_per_s: float = float("inf")
    rate_time_constant_s: float = 1e-3
    input_unit: str = "V"
    output_unit: str = "um"

    def __post_init__(self):
        r = _as_vector("thresholds", self.thresholds)
        w = _as_vector("weights", self.weights)
        d = _as_vector("deadzone_thresholds", self.deadzone_thresholds)
        g = _as_vector("deadzone_weights", self.deadzone_weights)
        if r.size == 0:
            raise ModelError("thresholds is empty: a model needs at least the linear term r_0 = 0")
        if r.shape != w.shape:
            raise ModelError(f"thresholds has {r.size} entries but weights has {w.size}")
        if d.shape != g.shape:
            raise ModelError(f"deadzone_thresholds has {d.size} entries but deadzone_weights has {g.size}")
        if r[0] != 0.0:
            raise ModelError(f"thresholds[0] must be 0 (the linear term), got {r[0]!r}")
        if np.any(np.diff(r) <= 0):
            raise ModelError("thresholds must be strictly increasing")
        if d.size and np.any(np.diff(d) <= 0):
            raise ModelError("deadzone_thresholds must be strictly increasing")
        for name in ("offset", "rate_gain_s_per_V"):
            if not np.isfinite(getattr(self, name)):
                raise ModelError(f"{name} must be finite, got {getattr(self, name)!r}")
        if self.rate_gain_s_per_V != 0.0 and not (
                np.isfinite(self.rate_max_V_per_s) and self.rate_max_V_per_s > 0):
            raise ModelError("rate_max_V_per_s must be finite and positive for a rate-dependent model")
        if not (np.isfinite(self.rate_time_constant_s) and self.rate_time_constant_s > 0):
            raise ModelError(f"rate_time_constant_s must be finite and positive, got {self.rate_time_constant_s!r}")
        if not self.rate_max_V_per_s > 0:
            raise ModelError(f"rate_max_V_per_s must be positive, got {self.rate_max_V_per_s!r}")
        object.__setattr__(self, "thresholds", r)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "deadzone_thresholds", d)
        object.__setattr__(self, "deadzone_weights", g)
        object.__setattr__(self, "offset", float(self.offset))
        object.__setattr__(self, "rate_gain_s_per_V", float(self.rate_gain_s_per_V))
        object.__setattr__(self, "rate_max_V_per_s", float(self.rate_max_V_per_s))
        object.__setattr__(self, "rate_time_constant_s", float(self.rate_time_constant_s))

    # ---- description
    @property
    def kind(self):
        """The model variant.

        Returns
        -------
        str
            ``"rate-dependent"``, ``"asymmetric"`` or ``"classical"``.
        """
        if self.rate_gain_s_per_V != 0.0:
            return "rate-dependent"
        return "asymmetric" if self.deadzone_thresholds.size else "classical"

    @property
    def n_operators(self):
        """Number of play operators ``n`` (the linear term included).

        Returns
        -------
        int
        """
        return self.thresholds.size

    def loading_slopes(self, rate_V_per_s=0.0):
        """Slopes ``s_i = sum_{j<=i} w_j`` of the play part's loading curve at a given rate.

        Parameters
        ----------
        rate_V_per_s : float
            Input rate (only matters for a rate-dependent model).

        Returns
        -------
        ndarray, shape (n,)
        """
        f = 1.0 + self.rate_gain_s_per_V * min(abs(rate_V_per_s), self.rate_max_V_per_s)
        w = self.weights.copy()
        w[0] -= (f - 1.0) * w[1:].sum()
        w[1:] *= f
        return np.cumsum(w)

    def deadzone_slopes(self):
        """Slopes ``1 + sum_{j<=k} g_j`` of the dead-zone part above each threshold.

        Returns
        -------
        ndarray, shape (m,)
        """
        return 1.0 + np.cumsum(self.deadzone_weights)

    def scaled(self, gain):
        """The model with its output scaled: ``y' = gain * y`` for every input history.

        The play weights, the offset and the dead-zone thresholds scale by ``gain``; the
        dead-zone weights and the rate dependence stay (``max(g z - g d, 0) = g max(z - d, 0)``).

        Parameters
        ----------
        gain : float
            Positive scale of the output.

        Returns
        -------
        PrandtlIshlinskii
            The scaled model (this one is not changed).

        Raises
        ------
        ModelError
            If ``gain`` is not a positive finite number.
        """
        if isinstance(gain, bool) or not (np.isfinite(gain) and gain > 0):
            raise ModelError(f"gain must be a positive finite number, got {gain!r}")
        g = float(gain)
        return replace(self, weights=self.weights * g, deadzone_thresholds=self.deadzone_thresholds * g,
                       offset=self.offset * g)

    def check_invertible(self):
        """Check that every slope is positive at every rate.

        Raises
        ------
        NotInvertibleError
            Naming the first slope that is not positive.
        """
        rates = [0.0] if self.rate_gain_s_per_V == 0 else [0.0, self.rate_max_V_per_s]
        for rate in rates:
            s = self.loading_slopes(rate)
            bad = np.flatnonzero(s <= 0)
            if bad.size:
                i = int(bad[0])
                raise NotInvertibleError(
                    f"loading-curve slope s_{i} = w_0 + ... + w_{i} = {s[i]:.6g} is not positive"
                    f" (at rate {rate:g} V/s): the model has no inverse")
        gs = self.deadzone_slopes()
        bad = np.flatnonzero(gs <= 0)
        if bad.size:
            k = int(bad[0])
            raise NotInvertibleError(
                f"dead-zone slope 1 + g_0 + ... + g_{k} = {gs[k]:.6g} is not positive: the model has no inverse")

    @property
    def is_invertible(self):
        """Whether :meth:`check_invertible` passes.

        Returns
        -------
        bool
        """
        try:
            self.check_invertible()
        except NotInvertibleError:
            return False
        return True

    # ---- packing for the compiled kernels
    def pack(self):
        """The model as one float array for the kernels of :mod:`piezodesign.kernels.hysteresis`.

        The layout is ``params`` of :func:`piezodesign.kernels.layout.hysteresis_layouts`:
        ``[n, m, offset, a, rate_max, tau, r (n), w (n), d (m), g (m), d' (m), g' (m)]``
        where ``d', g'`` describe the inverse dead-zone part (zeros when not invertible).

        Returns
        -------
        ndarray
        """
        n, m = self.thresholds.size, self.deadzone_thresholds.size
        d, g = self.deadzone_thresholds, self.deadzone_weights
        slopes = self.deadzone_slopes()
        if m and np.all(slopes > 0):
            d_inv = np.array([self._deadzone(dk) for dk in d]) - self.offset
            inv_slopes = 1.0 / slopes
            g_inv = np.diff(np.concatenate([[1.0], inv_slopes]))
        else:
            d_inv = np.zeros(m)
            g_inv = np.zeros(m)
        rate_max = self.rate_max_V_per_s if np.isfinite(self.rate_max_V_per_s) else 1e300
        return hysteresis_layouts(n, m).params.pack(
            n_operators=n, n_deadzones=m, offset=self.offset, rate_gain_s_per_V=self.rate_gain_s_per_V,
            rate_max_V_per_s=rate_max, rate_time_constant_s=self.rate_time_constant_s,
            thresholds=self.thresholds, weights=self.weights, deadzone_thresholds=d, deadzone_weights=g,
            inverse_deadzone_thresholds=d_inv, inverse_deadzone_weights=g_inv)

    def _deadzone(self, z):
        d, g = self.deadzone_thresholds, self.deadzone_weights
        return self.offset + z + float(np.sum(g * np.maximum(z - d, 0.0)))

    def initial_state(self, v0, history="relaxed"):
        """A state consistent with the first input sample ``v0``.

        Parameters
        ----------
        v0 : float
            The first input (V).
        history : {"relaxed", "rising", "falling", "virgin"}
            How the input reached ``v0``: resting there (every operator at ``v0``),
            on a long rising or falling ramp, or from a demagnetised start at 0.

        Returns
        -------
        ndarray
            The state (``state`` of :func:`piezodesign.kernels.layout.hysteresis_layouts`).

        Raises
        ------
        ModelError
            For an unknown ``history``.
        """
        r = self.thresholds
        if history == "relaxed":
            p = np.full(r.size, float(v0))
        elif history == "rising":
            p = v0 - r
        elif history == "falling":
            p = v0 + r
        elif history == "virgin":
            p = np.clip(0.0, v0 - r, v0 + r)
        else:
            raise ModelError(f"history must be one of {INITIAL_HISTORIES}, got {history!r}")
        return hysteresis_layouts(r.size, self.deadzone_thresholds.size).state.pack(play=p, last_input_V=v0, input_rate_V_per_s=0.0)

    def settled_state(self, y_target, history="falling", v_rest=0.0, ramp_s=2.0, hold_s=0.05):
        """The state after a slow approach to the output ``y_target``.

        Starts at ``v_rest`` (with ``history``), moves along a slow ramp of the output to
        ``y_target`` through the inverse, and holds there.  The simulator starts the stage
        this way and the controllers start their inverse this way, so both sit on the same
        branch.

        Parameters
        ----------
        y_target : float
            Output to settle at (um).
        history : str
            History of the start at ``v_rest`` (see :meth:`initial_state`).
        v_rest : float
            Starting input (V).
        ramp_s, hold_s : float
            Duration of the ramp and of the hold (s), sampled at 1 ms.

        Returns
        -------
        state : ndarray
        y_final : float
            The output at the end of the hold.

        Raises
        ------
        NotInvertibleError
            When the model has no inverse.
        """
        self.check_invertible()
        dt = 1e-3
        hp = self.pack()
        state = self.initial_state(v_rest, history)
        y_rest = hyst_step(hp, state.copy(), v_rest, dt)
        v = hyst_invert(hp, state, np.linspace(y_rest, float(y_target), int(ramp_s / dt)), dt)
        y = hyst_evaluate(hp, state, np.full(int(hold_s / dt), v[-1]), dt)
        return state, float(y[-1])

    def _dt(self, dt):
        if self.rate_gain_s_per_V != 0.0:
            if dt is None or not np.isfinite(dt) or dt <= 0:
                raise ModelError("a rate-dependent model needs a positive, finite sample time dt")
            return float(dt)
        return 1.0 if dt is None else float(dt)

    def evaluate(self, v, dt=None, state=None, history="relaxed"):
        """Output for the input signal ``v``.

        Parameters
        ----------
        v : array_like, shape (N,)
            Input (V).
        dt : float, optional
            Sample time in seconds (needed by rate-dependent models).
        state : ndarray, optional
            Initial state (copied); default :meth:`initial_state` of ``v[0]``.
        history : str
            History of the default initial state (see :meth:`initial_state`).

        Returns
        -------
        ndarray, shape (N,)
            Output (um).

        Raises
        ------
        ModelError
            For a rate-dependent model without a valid ``dt``, or an unknown ``history``.
        """
        v = np.ascontiguousarray(v, dtype=float)
        s = self.initial_state(v[0], history) if state is None else np.array(state, dtype=float)
        return hyst_evaluate(self.pack(), s, v, self._dt(dt))

    def invert(self, y, dt=None, state=None, v0=None, history="relaxed"):
        """Input signal that makes the model output ``y`` (the inverse feedforward).

        The state starts consistent with the forward model: ``state`` if given, else
        :meth:`initial_state` of ``v0`` for ``history`` (default: the input at which that
        state outputs ``y[0]``).

        Parameters
        ----------
        y : array_like, shape (N,)
            Desired output (um).
        dt : float, optional
            Sample time in seconds (needed by rate-dependent models).
        state : ndarray, optional
            Initial state (copied).
        v0 : float, optional
            Initial input, when ``state`` is not given.
        history : str
            History of the initial state (see :meth:`initial_state`).

        Returns
        -------
        ndarray, shape (N,)
            Input (V).

        Raises
        ------
        NotInvertibleError
            When the model has no inverse (checked before anything is computed).
        ModelError
            For a rate-dependent model without a valid ``dt``, or an unknown ``history``.
        """
        self.check_invertible()
        y = np.ascontiguousarray(y, dtype=float)
        hp = self.pack()
        dt = self._dt(dt)
        if state is None:
            if v0 is None:
                v0 = self._start_input(y[0], history, hp, dt)
            state = self.initial_state(v0, history)
        return hyst_invert(hp, np.array(state, dtype=float), y, dt)

    def _start_input(self, y0, history, hp, dt):
        """The input ``v0`` at which :meth:`initial_state` of ``history`` outputs ``y0``."""
        if history == "virgin":
            return hyst_inverse_step(hp, self.initial_state(0.0, "relaxed"), y0, dt)
        packed = hysteresis_layouts(self.thresholds.size, self.deadzone_thresholds.size).params.unpack(hp)
        u = y0 - self.offset
        z = u + float(np.sum(packed["inverse_deadzone_weights"]
                             * np.maximum(u - packed["inverse_deadzone_thresholds"], 0.0)))
        s = float(np.sum(self.weights))
        wr = float(np.sum(self.weights * self.thresholds))
        shift = {"relaxed": 0.0, "rising": wr, "falling": -wr}
        if history not in shift:
            raise ModelError(f"history must be one of {INITIAL_HISTORIES}, got {history!r}")
        return (z + shift[history]) / s

    # ---- serialisation
    def to_dict(self):
        """Plain-Python description (strict-JSON friendly).

        Returns
        -------
        dict
            Every parameter, the kind and the units; an infinite ``rate_max_V_per_s`` as ``None``.
        """
        return {
            "kind": self.kind,
            "thresholds": self.thresholds.tolist(),
            "weights": self.weights.tolist(),
            "deadzone_thresholds": self.deadzone_thresholds.tolist(),
            "deadzone_weights": self.deadzone_weights.tolist(),
            "offset": self.offset,
            "rate_gain_s_per_V": self.rate_gain_s_per_V,
            "rate_max_V_per_s": self.rate_max_V_per_s if np.isfinite(self.rate_max_V_per_s) else None,
            "rate_time_constant_s": self.rate_time_constant_s,
            "input_unit": self.input_unit,
            "output_unit": self.output_unit,
        }

    @classmethod
    def from_dict(cls, d, source="model"):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict
            A description written by :meth:`to_dict`.
        source : str
            What ``d`` was read from, for messages.

        Returns
        -------
        PrandtlIshlinskii
            The model ``d`` describes.

        Raises
        ------
        ModelError
            For an unknown or missing key, a ``kind`` that does not match the parameters,
            or invalid parameters.
        """
        if not isinstance(d, dict):
            raise ModelError(f"{source}: expected an object, got {type(d).__name__}")
        keys = {"kind", "thresholds", "weights", "deadzone_thresholds", "deadzone_weights",
                "offset", "rate_gain_s_per_V", "rate_max_V_per_s", "rate_time_constant_s",
                "input_unit", "output_unit"}
        unknown = sorted(set(d) - keys)
        if unknown:
            raise ModelError(f"{source}: unknown key {unknown[0]!r}")
        missing = sorted({"thresholds", "weights"} - set(d))
        if missing:
            raise ModelError(f"{source}: missing key {missing[0]!r}")
        kw = {k: d[k] for k in keys - {"kind"} if k in d}
        if kw.get("rate_max_V_per_s") is None:
            kw["rate_max_V_per_s"] = float("inf")
        model = cls(**kw)
        if "kind" in d and d["kind"] != model.kind:
            raise ModelError(f"{source}: key 'kind' says {d['kind']!r} but the parameters describe {model.kind!r}")
        return model

    def __eq__(self, other):
        if not isinstance(other, PrandtlIshlinskii):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    __hash__ = None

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

The sample-by-sample kernels (:func:`hyst_step`, :func:`hyst_inverse_step`) are the single
implementation used by the simulator, the controllers and the runtime module.  They take
the model packed into one float array (see :meth:`PrandtlIshlinskii.pack`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from piezodesign.errors import ModelError, NotInvertibleError

__all__ = [
    "PrandtlIshlinskii", "play_operator", "play_bank", "hyst_step", "hyst_inverse_step",
    "hyst_evaluate", "hyst_invert", "state_size", "INITIAL_HISTORIES",
]

# Packed layout: header, then arrays.
_HDR = 6  # n, m, offset, rate_gain, rate_max, rate_tau
INITIAL_HISTORIES = ("relaxed", "rising", "falling", "virgin")


# ---------------------------------------------------------------- compiled kernels
@njit(cache=True)
def play_operator(v, r, y0):
    """One play (backlash) operator, Eq. (6), over a signal.

    Parameters
    ----------
    v : ndarray, shape (N,)
    r : float
        Threshold, ``r >= 0``.
    y0 : float
        Initial state; the first output is ``max(v[0] - r, min(v[0] + r, y0))``.
    """
    y = np.empty(v.shape[0])
    p = y0
    for k in range(v.shape[0]):
        p = max(v[k] - r, min(v[k] + r, p))
        y[k] = p
    return y


@njit(cache=True)
def play_bank(v, r, p0):
    """Outputs of a bank of play operators over a signal, shape (N, n).

    Time is the outer loop and operators the inner one (5-10x faster than the
    other order).  ``p0`` holds each operator's initial state.
    """
    n = r.shape[0]
    out = np.empty((v.shape[0], n))
    p = p0.copy()
    for k in range(v.shape[0]):
        vk = v[k]
        for i in range(n):
            p[i] = max(vk - r[i], min(vk + r[i], p[i]))
            out[k, i] = p[i]
    return out


def state_size(hp):
    """Length of the state array of a packed model: n play states, last input, filtered rate."""
    return int(hp[0]) + 2


@njit(cache=True)
def _rate_factor(hp, state, dt):
    n = int(hp[0])
    a = hp[3]
    if a == 0.0:
        return 1.0
    rho = abs(state[n + 1])
    if rho > hp[4]:
        rho = hp[4]
    return 1.0 + a * rho


@njit(cache=True)
def _advance(hp, state, v, dt):
    """Move the play operators to input ``v``; update the last input and the filtered rate."""
    n = int(hp[0])
    r = hp[_HDR:_HDR + n]
    for i in range(n):
        lo = v - r[i]
        hi = v + r[i]
        p = state[i]
        if p < lo:
            p = lo
        elif p > hi:
            p = hi
        state[i] = p
    if hp[3] != 0.0:
        alpha = dt / (hp[5] + dt)
        state[n + 1] += alpha * ((v - state[n]) / dt - state[n + 1])
    state[n] = v


@njit(cache=True)
def hyst_step(hp, state, v, dt):
    """Forward model, one sample: apply input ``v``, update ``state``, return the output."""
    n = int(hp[0])
    m = int(hp[1])
    f = _rate_factor(hp, state, dt)
    _advance(hp, state, v, dt)
    w = hp[_HDR + n:_HDR + 2 * n]
    z = w[0] * state[0]
    for i in range(1, n):
        z += w[i] * (f * state[i] - (f - 1.0) * v)
    y = z
    base = _HDR + 2 * n
    for k in range(m):
        if z > hp[base + k]:
            y += hp[base + m + k] * (z - hp[base + k])
    return hp[2] + y


@njit(cache=True)
def hyst_inverse_step(hp, state, y, dt):
    """Inverse model, one sample: the input ``v`` whose forward output is ``y``.

    Updates ``state`` exactly as :func:`hyst_step` would with that ``v``, so forward
    and inverse stay one consistent state machine.
    """
    n = int(hp[0])
    m = int(hp[1])
    f = _rate_factor(hp, state, dt)
    # dead-zone part: z = D^{-1}(y - offset), closed form with precomputed d', g'
    u = y - hp[2]
    z = u
    base = _HDR + 2 * n + 2 * m
    for k in range(m):
        if u > hp[base + k]:
            z += hp[base + m + k] * (u - hp[base + k])
    # play part: inverse operators with state derived from the forward state
    r = hp[_HDR:_HDR + n]
    # the equivalent classical weights at this rate: w'_0 = w_0 - (f - 1) sum w_i, w'_i = f w_i
    w0 = hp[_HDR + n]
    tail = 0.0  # suffix sums of w'_j p_j for j > i
    for j in range(1, n):
        w0 -= (f - 1.0) * hp[_HDR + n + j]
        tail += f * hp[_HDR + n + j] * state[j]
    s_prev = w0
    v = z / w0
    s = w0
    wr = 0.0  # sum_{j<=i} w_j r_j (r_0 = 0)
    for i in range(1, n):
        wi = f * hp[_HDR + n + i]
        tail -= wi * state[i]
        s = s_prev + wi
        wr += wi * r[i]
        rinv = s * r[i] - wr
        q = s * state[i] + tail
        lo = z - rinv
        hi = z + rinv
        if q < lo:
            q = lo
        elif q > hi:
            q = hi
        v += (1.0 / s - 1.0 / s_prev) * q
        s_prev = s
    _advance(hp, state, v, dt)
    return v


@njit(cache=True)
def hyst_evaluate(hp, state, v, dt):
    """Forward model over a signal (updates ``state``)."""
    y = np.empty(v.shape[0])
    for k in range(v.shape[0]):
        y[k] = hyst_step(hp, state, v[k], dt)
    return y


@njit(cache=True)
def hyst_invert(hp, state, y, dt):
    """Inverse model over a signal (updates ``state``)."""
    v = np.empty(y.shape[0])
    for k in range(y.shape[0]):
        v[k] = hyst_inverse_step(hp, state, y[k], dt)
    return v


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
        """``"rate-dependent"``, ``"asymmetric"`` or ``"classical"``."""
        if self.rate_gain_s_per_V != 0.0:
            return "rate-dependent"
        return "asymmetric" if self.deadzone_thresholds.size else "classical"

    @property
    def n_operators(self):
        return self.thresholds.size

    def loading_slopes(self, rate_V_per_s=0.0):
        """Slopes ``s_i = sum_{j<=i} w_j`` of the play part's loading curve at a given rate."""
        f = 1.0 + self.rate_gain_s_per_V * min(abs(rate_V_per_s), self.rate_max_V_per_s)
        w = self.weights.copy()
        w[0] -= (f - 1.0) * w[1:].sum()
        w[1:] *= f
        return np.cumsum(w)

    def deadzone_slopes(self):
        """Slopes ``1 + sum_{j<=k} g_j`` of the dead-zone part above each threshold."""
        return 1.0 + np.cumsum(self.deadzone_weights)

    def check_invertible(self):
        """Raise :class:`NotInvertibleError` unless every slope is positive at every rate."""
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
        try:
            self.check_invertible()
        except NotInvertibleError:
            return False
        return True

    # ---- packing for the compiled kernels
    def pack(self):
        """The model as one float array for :func:`hyst_step` / :func:`hyst_inverse_step`.

        Layout: ``[n, m, offset, a, rate_max, tau, r(n), w(n), d(m), g(m), d'(m), g'(m)]``
        where ``d', g'`` describe the inverse dead-zone part (zeros when not invertible).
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
        return np.concatenate([[n, m, self.offset, self.rate_gain_s_per_V, rate_max,
                                 self.rate_time_constant_s],
                               self.thresholds, self.weights, d, g, d_inv, g_inv])

    def _deadzone(self, z):
        d, g = self.deadzone_thresholds, self.deadzone_weights
        return self.offset + z + float(np.sum(g * np.maximum(z - d, 0.0)))

    def initial_state(self, v0, history="relaxed"):
        """A state consistent with the first input sample ``v0``.

        history : {"relaxed", "rising", "falling", "virgin"}
            How the input reached ``v0``: resting there (every operator at ``v0``),
            on a long rising or falling ramp, or from a demagnetised start at 0.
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
        return np.concatenate([p, [v0, 0.0]]).astype(float)

    def settled_state(self, y_target, history="falling", v_rest=0.0, ramp_s=2.0, hold_s=0.05):
        """The state after starting at ``v_rest`` (with ``history``), moving along a slow
        ramp of the output to ``y_target`` through the inverse, and holding there.

        The simulator starts the stage this way and the controllers start their inverse
        this way, so both sit on the same branch.  Returns ``(state, y_final)``.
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
        dt : float, optional
            Sample time in seconds (needed by rate-dependent models).
        state : ndarray, optional
            Initial state (copied); default :meth:`initial_state` of ``v[0]``.
        """
        v = np.ascontiguousarray(v, dtype=float)
        s = self.initial_state(v[0], history) if state is None else np.array(state, dtype=float)
        return hyst_evaluate(self.pack(), s, v, self._dt(dt))

    def invert(self, y, dt=None, state=None, v0=None, history="relaxed"):
        """Input signal that makes the model output ``y`` (the inverse feedforward).

        The state starts consistent with the forward model: ``state`` if given, else
        :meth:`initial_state` of ``v0`` for ``history`` (default: the input at which that
        state outputs ``y[0]``).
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
        n, m = self.thresholds.size, self.deadzone_thresholds.size
        base = _HDR + 2 * n + 2 * m
        u = y0 - self.offset
        z = u + float(np.sum(hp[base + m:base + 2 * m] * np.maximum(u - hp[base:base + m], 0.0)))
        s = float(np.sum(self.weights))
        wr = float(np.sum(self.weights * self.thresholds))
        shift = {"relaxed": 0.0, "rising": wr, "falling": -wr}
        if history not in shift:
            raise ModelError(f"history must be one of {INITIAL_HISTORIES}, got {history!r}")
        return (z + shift[history]) / s

    # ---- serialisation
    def to_dict(self):
        """Plain-Python description (strict-JSON friendly)."""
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
        """Inverse of :meth:`to_dict`; unknown or missing keys raise :class:`ModelError`."""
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

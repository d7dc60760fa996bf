"""Fixed-step closed-loop simulation of the 2-axis stage, the paper's references, metrics.

One period ``k`` (time ``t_k = k dt``) of the loop:

1. the sensor reads ``y_k = x(t_k) + noise``;
2. the controller's step turns ``y_k`` and the reference into voltages;
3. the computation delay holds them back ``delay_samples`` periods;
4. the amplifier limits the slew rate and the range;
5. the true hysteresis and creep turn the applied voltage into a displacement-equivalent
   input, to which the perturbation and the nonlinear part of the coupling are added;
6. the linear dynamics (with the linear part of the coupling) advance one period by the
   exact zero-order-hold discretisation.

Numerics only: plotting lives in :mod:`piezodesign.plotting`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from piezodesign.checks import number
from piezodesign.errors import ConfigError, SimulationError
from piezodesign.kernels.hysteresis import hyst_evaluate
from piezodesign.kernels.simulator import simulation_loop, voltage_only_step

__all__ = ["Reference", "SimulationResult", "simulate", "tracking_metrics",
           "sine_with_y_drive", "multisine", "circle", "triangle_voltage", "voltage_path",
           "step_reference"]


# ---------------------------------------------------------------- references
@dataclass(frozen=True)
class Reference:
    """A reference for both axes.

    Parameters
    ----------
    name : str
        Identifier of the reference.
    position, velocity, acceleration : callable
        Map a time array (N,) to (N, 2) arrays in um, um/s and um/s^2.
    voltage : callable, optional
        Maps time to (N, 2) voltages for axes driven open loop, NaN where the controller
        acts (the paper drives Y by a voltage in Section 4.1).
    description : str
        One line for reports.
    """

    name: str
    position: object
    velocity: object
    acceleration: object
    voltage: object = None
    description: str = ""

    def sample(self, t):
        """The reference and the voltage override at times ``t``.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Times (s).

        Returns
        -------
        ref : ndarray, shape (N, 2, 3)
            Position, velocity, acceleration per sample and axis.
        v_override : ndarray, shape (N, 2)
            Voltages, NaN where the controller acts.
        """
        ref = np.stack([self.position(t), self.velocity(t), self.acceleration(t)], axis=2)
        v = np.full((t.size, 2), np.nan) if self.voltage is None else self.voltage(t)
        return np.ascontiguousarray(ref, dtype=float), np.ascontiguousarray(v, dtype=float)


def _pair(fx, fy):
    return lambda t: np.stack([fx(t), fy(t)], axis=1)


def _const(c):
    return lambda t: np.full(np.shape(t), float(c))


def sine_with_y_drive(offset_um=40.0, amp_um=30.0, w_rad_s=1.0, y_drive=(50.0, 30.0, 10.0)):
    """Section 4.1: ``x_d = 40 + 30 sin t`` um, Y driven by ``V_y = 50 + 30 sin 10t`` V.

    Parameters
    ----------
    offset_um, amp_um : float
        Offset and amplitude of ``x_d``.
    w_rad_s : float
        Angular frequency of ``x_d``.
    y_drive : (float, float, float)
        Offset (V), amplitude (V) and angular frequency (rad/s) of the Y voltage.

    Returns
    -------
    Reference
    """
    v0, va, vw = y_drive
    return Reference(
        "sine_y_driven",
        _pair(lambda t: offset_um + amp_um * np.sin(w_rad_s * t), _const(0.0)),
        _pair(lambda t: amp_um * w_rad_s * np.cos(w_rad_s * t), _const(0.0)),
        _pair(lambda t: -amp_um * w_rad_s ** 2 * np.sin(w_rad_s * t), _const(0.0)),
        _pair(_const(np.nan), lambda t: v0 + va * np.sin(vw * t)),
        f"x_d = {offset_um:g} + {amp_um:g} sin({w_rad_s:g} t) um; V_y = {v0:g} + {va:g} sin({vw:g} t) V")


def multisine(offset_um=70.0, amp_um=10.5, w_rad_s=(5.0, 7.0, 10.0), y_voltage_V=0.0):
    """Section 4.1: ``x_d = 70 + 10.5 [sin 5t + sin 7t + sin 10t]`` um; Y held at a voltage.

    Parameters
    ----------
    offset_um, amp_um : float
        Offset and amplitude of each sine of ``x_d``.
    w_rad_s : sequence of float
        Angular frequencies of the sines.
    y_voltage_V : float
        Voltage Y is held at.

    Returns
    -------
    Reference
    """
    w = np.asarray(w_rad_s, float)
    return Reference(
        "multisine",
        _pair(lambda t: offset_um + amp_um * np.sin(np.outer(t, w)).sum(1), _const(0.0)),
        _pair(lambda t: amp_um * (w * np.cos(np.outer(t, w))).sum(1), _const(0.0)),
        _pair(lambda t: -amp_um * (w ** 2 * np.sin(np.outer(t, w))).sum(1), _const(0.0)),
        _pair(_const(np.nan), _const(y_voltage_V)),
        f"x_d = {offset_um:g} + {amp_um:g} [sin 5t + sin 7t + sin 10t] um; V_y = {y_voltage_V:g} V")


def circle(offset_um=40.0, amp_um=30.0, w_rad_s=1.0):
    """Section 4.3: ``x_d = 40 + 30 sin t``, ``y_d = 40 + 30 cos t`` um, both axes controlled.

    Parameters
    ----------
    offset_um, amp_um : float
        Centre coordinate and radius of the circle.
    w_rad_s : float
        Angular frequency.

    Returns
    -------
    Reference
    """
    a, w = amp_um, w_rad_s
    return Reference(
        "circle",
        _pair(lambda t: offset_um + a * np.sin(w * t), lambda t: offset_um + a * np.cos(w * t)),
        _pair(lambda t: a * w * np.cos(w * t), lambda t: -a * w * np.sin(w * t)),
        _pair(lambda t: -a * w * w * np.sin(w * t), lambda t: -a * w * w * np.cos(w * t)),
        None,
        f"x_d = {offset_um:g} + {a:g} sin t, y_d = {offset_um:g} + {a:g} cos t um")


def triangle_voltage(amplitude_V=100.0, freq_Hz=0.125, axes=(True, False)):
    """Fig. 9: triangular voltage 0 to ``amplitude_V`` at ``freq_Hz``, open loop.

    Parameters
    ----------
    amplitude_V : float
        Peak voltage.
    freq_Hz : float
        Frequency of the triangle.
    axes : (bool, bool)
        Which axes the triangle drives (the others are held at 0 V).

    Returns
    -------
    Reference
    """
    def tri(t):
        ph = (t * freq_Hz) % 1.0
        return amplitude_V * np.where(ph < 0.5, 2 * ph, 2 - 2 * ph)
    volt = _pair(*(tri if on else _const(0.0) for on in axes))
    zero = _pair(_const(0.0), _const(0.0))
    return Reference("triangle", zero, zero, zero, volt,
                     f"triangular voltage 0-{amplitude_V:g} V at {freq_Hz:g} Hz")


def voltage_path(points_V, rate_V_per_s=25.0, axes=(True, False)):
    """Open-loop voltage moving linearly through ``points_V`` at ``rate_V_per_s``.

    With ``rate_V_per_s = 25`` a 0-100 V leg takes 4 s, the pace of Fig. 9.

    Parameters
    ----------
    points_V : sequence of float
        The voltages to pass through, at least two.
    rate_V_per_s : float
        Speed of the voltage.
    axes : (bool, bool)
        Which axes the path drives (the others are held at 0 V).

    Returns
    -------
    ref : Reference
    knots_s : ndarray
        The time at which each point is reached.

    Raises
    ------
    ConfigError
        When there are fewer than two finite points or the rate is not positive.
    """
    pts = np.asarray(points_V, float)
    if pts.ndim != 1 or pts.size < 2 or not np.all(np.isfinite(pts)):
        raise ConfigError("points_V must be at least two finite voltages")
    rate_V_per_s = number("rate_V_per_s", rate_V_per_s, positive=True)
    knots = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(pts)) / rate_V_per_s)])
    path = lambda t: np.interp(t, knots, pts)  # noqa: E731
    volt = _pair(*(path if on else _const(0.0) for on in axes))
    zero = _pair(_const(0.0), _const(0.0))
    ref = Reference("voltage_path", zero, zero, zero, volt,
                    f"voltage through {pts.tolist()} V at {rate_V_per_s:g} V/s")
    return ref, knots


def step_reference(x_um=(40.0, 0.0), t_step_s=0.0):
    """A position step at ``t_step_s`` (both axes controlled).

    Parameters
    ----------
    x_um : (float, float)
        Position after the step.
    t_step_s : float
        Time of the step.

    Returns
    -------
    Reference
    """
    x = np.asarray(x_um, float)
    zero = _pair(_const(0.0), _const(0.0))
    return Reference("step", lambda t: np.outer(t >= t_step_s, x), zero, zero, None,
                     f"step to {x.tolist()} um at {t_step_s:g} s")


# ---------------------------------------------------------------- the loop (kernel: piezodesign.kernels.simulator)
class _VoltageOnly:
    """No controller: the reference's voltage override, 0 V where it has none."""

    kernel = staticmethod(voltage_only_step)
    log_names = ()
    name = "voltage drive"

    def __init__(self, dt_s):
        self.dt_s = dt_s

    def setup(self, y0_um=(0.0, 0.0)):
        return np.zeros(1), np.zeros(1)


def _advanced(model, ramp, v_hold, hold=50):
    """``(state, output)`` of ``model`` after ``ramp`` from 'falling' at 0 V, then ``hold`` ms at ``v_hold``."""
    state = model.initial_state(0.0, "falling")
    y = hyst_evaluate(model.pack(), state, np.concatenate([ramp, np.full(hold, v_hold)]), 1e-3)
    return state, float(y[-1])


@dataclass(frozen=True)
class SimulationResult:
    """What one run recorded, sample by sample (positions um, voltages V).

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Times.
    x_um, y_meas_um : ndarray, shape (N, 2)
        True and measured positions.
    ref_um : ndarray, shape (N, 2, 3)
        Reference position, velocity, acceleration.
    v_cmd_V, v_applied_V : ndarray, shape (N, 2)
        Controller output and amplifier output.
    log : ndarray, shape (N, L)
        The controller's internal signals.
    log_names : tuple of str
        Their names.
    controlled : (bool, bool)
        Which axes the controller drives.
    reference, controller : str
        Names of the reference and the controller.
    meta : dict
        ``dt_s``, ``seed`` and the reference's description.
    """

    t_s: np.ndarray
    x_um: np.ndarray          # true positions (N, 2)
    y_meas_um: np.ndarray     # measured positions (N, 2)
    ref_um: np.ndarray        # reference position, velocity, acceleration (N, 2, 3)
    v_cmd_V: np.ndarray       # controller output (N, 2)
    v_applied_V: np.ndarray   # amplifier output (N, 2)
    log: np.ndarray           # controller's internal signals (N, L)
    log_names: tuple
    controlled: tuple         # which axes the controller drives
    reference: str = ""
    controller: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def error_um(self):
        """Tracking error ``x - x_d`` on the true position.

        Returns
        -------
        ndarray, shape (N, 2)
        """
        return self.x_um - self.ref_um[:, :, 0]

    def signal(self, name):
        """One of the controller's logged signals by name.

        Parameters
        ----------
        name : str
            One of :attr:`log_names`.

        Returns
        -------
        ndarray, shape (N,)
        """
        return self.log[:, self.log_names.index(name)]

    def metrics(self, settle_s=0.0):
        """:func:`tracking_metrics` of this run.

        Parameters
        ----------
        settle_s : float
            Samples before this time are left out.

        Returns
        -------
        dict
        """
        return tracking_metrics(self, settle_s)


def tracking_metrics(result, settle_s=0.0):
    """RMS and max tracking error and chattering per controlled axis, after ``settle_s``.

    Chattering is the total variation of the commanded voltage per second (V/s);
    ``max_dv_V`` is its largest change in one period.

    Parameters
    ----------
    result : SimulationResult
        The run.
    settle_s : float
        Samples before this time are left out.

    Returns
    -------
    dict
        Per controlled axis (``"x"``, ``"y"``): ``rms_um``, ``max_um``,
        ``chatter_v_per_s``, ``max_dv_V``.

    Raises
    ------
    ConfigError
        When ``settle_s`` leaves no samples.
    """
    sel = result.t_s >= settle_s
    if not np.any(sel):
        raise ConfigError(f"settle_s = {settle_s} leaves no samples of a {result.t_s[-1]:g} s run")
    dt = result.t_s[1] - result.t_s[0]
    out = {}
    for i, name in enumerate("xy"):
        if not result.controlled[i]:
            continue
        e = result.error_um[sel, i]
        dv = np.abs(np.diff(result.v_cmd_V[sel, i]))
        out[name] = {
            "rms_um": float(np.sqrt(np.mean(e ** 2))),
            "max_um": float(np.max(np.abs(e))),
            "chatter_v_per_s": float(dv.sum() / (dv.size * dt)) if dv.size else 0.0,
            "max_dv_V": float(dv.max()) if dv.size else 0.0,
        }
    return out


def _per_period(name, a, n):
    """``a`` as a float array of shape (n, 2), or a ConfigError naming it."""
    a = np.asarray(a, dtype=float)
    if a.shape != (n, 2):
        raise ConfigError(f"{name} must have shape ({n}, 2), one row per period, got {a.shape}")
    return np.ascontiguousarray(a)


def simulate(stage, controller, reference, duration_s, *, seed=0, start="reference",
             sensor_faults=None, disturbance_um=None, sensor_bias_um=(0.0, 0.0), approach_V=None):
    """Run ``controller`` on ``stage`` following ``reference`` for ``duration_s``.

    Parameters
    ----------
    stage : piezodesign.stage.plant.Stage
    controller : piezodesign.controllers.base.Controller or None
        Any object with ``kernel``, ``setup``, ``dt_s``, ``log_names`` and ``name`` (the
        controller interface); ``None`` for an open-loop run on the reference's voltage
        override, axes without one held at 0 V.
    reference : Reference
    duration_s : float
    seed : int
        Seed of the sensor noise.
    start : {"reference", "rest"}
        ``"reference"``: the stage starts settled at the reference's first position
        (reached on a slow ramp from 0 V after a full cycle, creep settled), as an
        experiment starts after moving to its first point, the amplifier holding the first
        command; ``"rest"``: settled at 0 V, the amplifier holding 0 V until the first command
        comes through the delay.
    sensor_faults : (mask, values), optional
        Sensor faults: two arrays of shape (N, 2), ``N`` the number of periods; where
        ``mask`` is true the controller is given ``values`` (any float, NaN included) in
        place of the measurement.
    disturbance_um : ndarray, shape (N, 2), optional
        A disturbance added to the stage's input (displacement-equivalent um), e.g. a step.
    sensor_bias_um : (float, float)
        A constant offset of the measurement (um).
    approach_V : (float, float), optional
        Voltages at or below 0 V: after its cycle, back at 0 V, each controlled axis falls to this
        voltage before it approaches its start (or, with ``"rest"``, returns to 0 V), and the
        controller's inverse models start there too (``controller.setup(approach_V=...)``).  Below
        0 V a fall leaves every operator of the stage and of a model in its falling state there, the
        state an identification record starting there assumes.  Default: from 0 V.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigError
        For a non-positive duration, a controller at another control period, a
        voltage-only run without a voltage override, an unknown ``start``, or fault and
        disturbance arrays that are not (N, 2).
    SimulationError
        When the state becomes non-finite; ``err.partial`` holds the samples so far.
    """
    stage = stage._true()     # the simulator reads the true parameters, whatever the design may see
    dt = stage.control_period_s
    duration_s = number("duration_s", duration_s, positive=True)
    if controller is None:
        if reference.voltage is None:
            raise ConfigError("controller=None needs a reference with a voltage override")
        controller = _VoltageOnly(dt)
    if abs(controller.dt_s - dt) > 1e-12 * dt:
        raise ConfigError(f"the controller runs at {controller.dt_s} s but the stage at {dt} s")
    n = int(round(duration_s / dt))
    t = np.arange(n) * dt
    ref, v_override = reference.sample(t)
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n, 2)) * stage.noise_rms_um
    pert = np.stack([a * np.sin(2 * np.pi * f * t)
                     for a, f in zip(stage.perturbation_um, stage.perturbation_freq_Hz)], axis=1)
    noise += np.asarray(sensor_bias_um, float).reshape(1, 2)
    y_mask, y_override = np.zeros((n, 2)), np.zeros((n, 2))
    if sensor_faults is not None:
        y_mask, y_override = (_per_period(f"sensor_faults[{i}]", a, n) for i, a in enumerate(sensor_faults))
    if disturbance_um is not None:
        pert = pert + _per_period("disturbance_um", disturbance_um, n)
    if start not in ("reference", "rest"):
        raise ConfigError(f"start must be 'reference' or 'rest', got {start!r}")
    if approach_V is not None:
        approach_V = np.asarray(approach_V, float).reshape(2)
        if not (np.all(np.isfinite(approach_V)) and np.all(approach_V <= 0.0)):
            raise ConfigError(f"approach_V must be two finite voltages at or below 0 V, got {approach_V.tolist()}")
    hp = [ax.hysteresis.pack() for ax in stage.axes]
    hs, u0, y0, v_from = [], np.zeros(2), np.zeros(2), np.zeros(2)
    v_start = np.full(2, np.nan)        # settled on the reference: the amplifier holds the first command
    for i, ax in enumerate(stage.axes):
        h = ax.hysteresis
        va = v_from[i] = 0.0 if approach_V is None or not np.isnan(v_override[0, i]) else float(approach_V[i])
        if start == "rest" or not np.isnan(v_override[0, i]):
            # cycled over its range and back at 0 V, then (voltage-driven) ramped to its first voltage
            v0 = 0.0 if start == "rest" else v_override[0, i]
            path = np.linspace(0.0, v0, 2000) if va == 0.0 else np.r_[np.linspace(0.0, va, 2000),
                                                                        np.linspace(va, v0, 2000)]
            state, u0[i] = _advanced(h, path, v0)
            y0[i] = u0[i]
            if start == "rest" and np.isnan(v_override[0, i]):
                v_start[i] = v0     # at rest the amplifier holds 0 V until the first command comes through the delay
        else:
            y0[i] = ref[0, i, 0]
            state, u0[i] = h.settled_state(y0[i], v_rest=va)   # a fall from 0 V to va: falling there
        hs.append(state)
    X0 = np.zeros(4)
    X0[0], X0[2] = stage.rest_positions(u0)
    Ad, Bd = stage.zoh_matrices()
    ncoef = max(len(c) for c in stage.coupling)
    coup_nl = np.zeros((2, max(ncoef - 1, 0)))
    for i, row in enumerate(stage.coupling):
        coup_nl[i, :len(row) - 1] = row[1:]
    taus = np.asarray(stage.creep_time_constants_s, float)
    creep_w = stage.creep_weights() if stage.creep_pct_per_decade > 0 else np.zeros(0)
    creep_a = 1.0 - np.exp(-dt / taus) if creep_w.size else np.zeros(0)
    # its inverse starts as the stage did
    cp, cs = (controller.setup(y0_um=tuple(y0)) if approach_V is None else
              controller.setup(y0_um=tuple(y0), approach_V=tuple(v_from)))
    out = [np.zeros((n, 2)) for _ in range(4)]
    log = np.zeros((n, max(len(controller.log_names), 1)))
    done = simulation_loop(controller.kernel, cp, cs, ref, v_override, noise, y_override, y_mask, pert,
                           hp[0], hp[1], hs[0], hs[1],
                           Ad, Bd, X0, u0, v_start, coup_nl, stage.travel_um, creep_w, creep_a, int(stage.delay_samples),
                           stage.v_min_V, stage.v_max_V, stage.slew_V_per_s * dt, dt, *out, log)
    controlled = tuple(bool(np.all(np.isnan(v_override[:, i]))) for i in range(2))
    result = SimulationResult(t[:done], *(o[:done] for o in out[:2]), ref[:done],
                              *(o[:done] for o in out[2:]), log[:done], tuple(controller.log_names),
                              controlled, reference.name, controller.name,
                              {"dt_s": dt, "seed": seed, "description": reference.description})
    if done < n:
        raise SimulationError(
            f"the state or the command became non-finite at t = {done * dt:.6g} s (period {done}) with"
            f" {controller.name} on {reference.name}; the samples so far are in .partial",
            partial=result)
    return result

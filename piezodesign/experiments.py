"""The paper's experiments as data, run on the simulated stage.

The pipeline of the paper, on a stage whose "true" hysteresis, creep, coupling, noise
and delay differ from what the controllers are designed with (reading note 8):

1. identify the hysteresis of each axis from the Fig. 9 input (triangular, 100 V,
   0.125 Hz), on the simulated stage, with a held-out cycle;
2. identify each axis' linear dynamics from a small-signal chirp through the identified
   inverse (the compensated plant of Eq. 10);
3. design SMC+RBF from those (:func:`piezodesign.smc_design.design_smc`), with ``|P|``
   from the held-out hysteresis error and ``delta_eps`` from the offline network fit;
4. run every controller on every task of Sections 4.1-4.3 and measure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np

from .data import Measurement
from .dynamics_fit import excite_stage, fit_dynamics
from .hysteresis import pi_evaluate
from .identification import fit_hysteresis
from .simulate import circle, multisine, simulate, sine_with_y_drive, voltage_path
from .pid import PID
from .smc import SlidingModeController
from .smc_design import OperatingSet, design_smc, paper_gains
from .stability import check_design, estimate_delta_eps, estimate_perturbation, identified_G
from .tuning import best_pd, tune_pi

__all__ = ["TASKS", "identify_hysteresis_on_stage", "identify_dynamics_on_stage", "AxisDesign",
           "StudyDesign", "design_study", "controllers_of", "run_task"]

#: The paper's tasks: name -> (reference factory, duration s, settle s).
TASKS = {
    "4.1 sine, Y driven": (sine_with_y_drive, 3 * 2 * np.pi, 2 * np.pi),
    "4.1 multisine": (multisine, 3 * 2 * np.pi, 2 * np.pi),
    "4.3 circle": (circle, 3 * 2 * np.pi, 2 * np.pi),
}


#: Identification input: two periods of Fig. 9 (0-100 V triangle, 0.125 Hz), minor loops
#: closing in on 50 V and a full fall to 0 V (training); from there, where the full fall has
#: set every operator's state, a different set of minor loops (holdout).
IDENT_TRAIN_V = (0, 100, 0, 100, 0, 100, 20, 80, 35, 65, 45, 55, 50, 100, 0)
IDENT_HOLDOUT_V = (60, 40, 70, 30, 90, 10, 100, 0)


def identify_hysteresis_on_stage(stage, axis=0, *, kind="asymmetric", n_operators=20, decimate=10,
                                 seed=1, min_slope_fraction=0.05):
    """Identify one axis' hysteresis on the stage, open loop, fit on one input and validate on another.

    The input is the Fig. 9 triangle followed by minor loops (:data:`IDENT_TRAIN_V`), and
    the holdout other minor loops (:data:`IDENT_HOLDOUT_V`), at the pace of Fig. 9.  The
    paper's triangle alone has reversals only at 0 and 100 V: a model fitted to it got
    the slope after a reversal at mid-range 2.8x too low on this stage, which the
    feedback then sees as a 2.8x gain error; with the minor loops the small-signal gain
    through the inverse comes out at 1.0.  Loading slopes are kept above
    ``min_slope_fraction`` of the mean slope.
    """
    ref, knots = voltage_path(IDENT_TRAIN_V + IDENT_HOLDOUT_V, 25.0, axes=(axis == 0, axis == 1))
    res = simulate(stage, _VoltageOnly(stage), ref, float(knots[-1]), seed=seed)
    v = res.v_applied_V[::decimate, axis]
    y = res.y_meas_um[::decimate, axis]
    rate = 1.0 / (stage.control_period_s * decimate)
    meas = Measurement(np.arange(v.size) / rate, v, y, rate, "simulated stage, minor-loop input",
                       "v_applied_V", "y_meas_um")
    split = int(round(knots[len(IDENT_TRAIN_V) - 1] * rate))
    train, hold = meas.slice(0, split), meas.slice(split, None)
    mean_slope = float(np.ptp(train.output) / np.ptp(train.input))
    return fit_hysteresis(train, hold, kind=kind, n_operators=n_operators, lag_samples=0,
                          initial_history="auto", min_slope=min_slope_fraction * mean_slope)


class _VoltageOnly:
    """A controller that never acts (every axis is voltage-driven by the reference)."""

    def __init__(self, stage):
        from .controllers import OpenLoop
        self._ol = OpenLoop((1.0, 1.0), (0.0, 0.0), stage.control_period_s)
        self.kernel, self.log_names, self.name = self._ol.kernel, self._ol.log_names, "voltage"
        self.dt_s = stage.control_period_s

    def setup(self, y0_um=(0.0, 0.0)):
        return self._ol.setup(y0_um)


def identify_dynamics_on_stage(stage, model, axis=0, seed=2, operating_V=(20.0, 50.0, 80.0)):
    """Chirps at several operating voltages, input mapped through the identified model.

    ``u = H(v)`` is what the inverse would have to produce; the model's state follows the
    stage's history (cycled, back at 0 V, ramped to the operating voltage).  Returns the
    fits, one per operating voltage: their spread in gain is the gain uncertainty the
    feedback must tolerate (the inverse is exact only where the model is).
    """
    hp = model.pack()
    fits = []
    for k, v_op in enumerate(operating_V):
        t, v, y = excite_stage(stage, "chirp", amplitude_V=0.5, duration_s=0.5, f0_Hz=10.0,
                               f1_Hz=2000.0, seed=seed + k, axis=axis, operating_V=v_op)
        state = model.initial_state(0.0, "falling")
        pi_evaluate(hp, state, np.linspace(0.0, v[0], 2000), 1e-3)
        u = pi_evaluate(hp, state, np.ascontiguousarray(v), stage.control_period_s)
        fits.append(fit_dynamics(u, y, stage.control_period_s, delay_samples="auto"))
    return tuple(fits)


@dataclass(frozen=True)
class AxisDesign:
    """Everything designed for one axis."""

    identification: object
    dynamics: object
    dynamics_fits: tuple
    smc: object
    network_fit: object
    bound: object
    visited: tuple


@dataclass(frozen=True)
class StudyDesign:
    """The identified models and designed controllers of both axes."""

    stage: object
    axes: tuple
    notes: dict = field(default_factory=dict)

    @property
    def models(self):
        return tuple(a.identification.model for a in self.axes)


def _visited(stage, lam):
    """Network inputs over every task: (x_d, xd_dot, xd_ddot, x_other) per axis."""
    t = np.arange(0.0, 2 * np.pi, 1e-3)
    out = [[], []]
    for factory, _, _ in TASKS.values():
        ref = factory()
        r, vo = ref.sample(t)
        for i in range(2):
            j = 1 - i
            other = r[:, j, 0].copy()
            if not np.all(np.isnan(vo[:, j])):   # voltage-driven: its position via the stage's gain
                h = stage.axes[j].hysteresis
                other = h.evaluate(np.nan_to_num(vo[:, j]), dt=1e-3)
            out[i].append((r[:, i, 0], r[:, i, 1], r[:, i, 2], other))
    return out


def design_study(stage, *, seed=0):
    """Identify and design both axes of ``stage`` (the paper's pipeline, steps 1-3)."""
    axes = []
    dt = stage.control_period_s
    vis_all = _visited(stage, 0.0)
    for i, ax in enumerate(stage.axes):
        ident = identify_hysteresis_on_stage(stage, i, seed=seed + 1 + i)
        fits = identify_dynamics_on_stage(stage, ident.model, i, seed=seed + 3 + 10 * i)
        dyn = fits[len(fits) // 2]
        gain = max([1.0] + [f.gain for f in fits])   # the largest small-signal gain through the inverse
        w = 2 * np.pi * dyn.natural_freq_Hz
        zeta = dyn.damping_ratio
        sigma_v = stage.noise_rms_um * np.sqrt(2.0) / dt * np.sqrt(0.5)
        op = OperatingSet.from_references(vis_all[i], lam=0.1 * w, velocity_noise_um_per_s=sigma_v)
        nets = op.networks(30)
        coupling = lambda x, i=i: stage.coupling_um(i, x)   # noqa: E731  (identified ACE: see notes)
        fit = estimate_delta_eps(nets, identified_G(w, zeta, coupling))
        out_range = float(np.ptp(ident.model.evaluate(np.r_[np.linspace(0, 100, 500), np.linspace(100, 0, 500)])))
        creep_um = stage.creep_pct_per_decade / 100.0 * out_range
        P = estimate_perturbation(ident.holdout_max_pct, out_range, max(stage.perturbation_um), creep_um)
        d = design_smc(w, zeta, dt, stage.delay_samples, op, P.total_um + fit.delta_eps_um,
                       v_range_V=(stage.v_min_V, stage.v_max_V), gain=gain)
        visited = tuple(np.concatenate([v[k] for v in vis_all[i]]) for k in (2, 1, 0, 3))
        bound = check_design(d.gains, P, fit.delta_eps_um, visited, w_rad_s=w, zeta=zeta, dt_s=dt,
                             delay_samples=stage.delay_samples, axis="xy"[i], gain=gain)
        axes.append(AxisDesign(ident, dyn, fits, d, fit, bound, visited))
    return StudyDesign(stage, tuple(axes))


def controllers_of(design):
    """The controllers of the comparison, by name."""
    st = design.stage
    dt = st.control_period_s
    models = design.models
    vr = (st.v_min_V, st.v_max_V)
    g = tuple(a.smc.gains for a in design.axes)
    W = np.stack([a.network_fit.weights for a in design.axes])
    mass = tuple(1.0 / (2 * np.pi * a.dynamics.natural_freq_Hz) ** 2 for a in design.axes)
    out = {
        "SMC+RBF": SlidingModeController(models, g, dt, vr, "SMC+RBF", initial_weights=W,
                                         reference_weights=W, lyapunov_mass_s2=mass),
        "SMC alone": SlidingModeController(models, tuple(x.with_options(use_rbf=False) for x in g), dt, vr,
                                           "SMC alone", lyapunov_mass_s2=mass),
        "SMC+RBF paper gains": SlidingModeController(
            models, tuple(paper_gains(x.nets) for x in g), dt, vr, "SMC+RBF paper gains",
            lyapunov_mass_s2=mass),
    }
    # PD and PI comparators tuned on the same identified dynamics and worst-case gain
    pd, pi = [], []
    for i, a in enumerate(design.axes):
        w = 2 * np.pi * a.dynamics.natural_freq_Hz
        g = a.smc.gain
        G = control.tf([g * w * w], [1.0, 2 * a.dynamics.damping_ratio * w, w * w])
        pd.append(best_pd(G, dt_s=dt, delay_samples=st.delay_samples, name=f"PD_{'xy'[i]}").gains)
        pi.append(tune_pi(G, gain_margin_dB=6.0, max_sensitivity=2.0, dt_s=dt,
                          delay_samples=st.delay_samples, name=f"PI_{'xy'[i]}").gains)
    out["PD"] = PID.for_stage(st, models, tuple(pd), name="PD")
    out["PI"] = PID.for_stage(st, models, tuple(pi), name="PI")
    return out


def run_task(design, controller, task, seed=0):
    """Run one task; returns ``(result, metrics)`` (metrics after the task's settle time)."""
    factory, duration, settle = TASKS[task]
    res = simulate(design.stage, controller, factory(), duration, seed=seed)
    return res, res.metrics(settle)

"""pytest assertion helpers for a user's own tests of a design.

Each raises ``AssertionError`` with a message that says which condition failed and by
how much, e.g.::

    from piezodesign.testing import assert_bound_holds
    def test_my_stage_design():
        study = design_study(load_config("my_stage.toml")[0])
        assert_bound_holds(study)
"""

from __future__ import annotations

__all__ = ["assert_bound_holds", "assert_lyapunov_decreasing", "assert_tracks", "HiddenStage",
           "HIDDEN_STAGE_FIELDS", "HIDDEN_AXIS_FIELDS"]

#: The stage's fields a design must not read: it has to measure them.
HIDDEN_STAGE_FIELDS = ("noise_rms_um", "perturbation_um", "perturbation_freq_Hz", "creep_pct_per_decade",
                       "creep_time_constants_s", "creep_weights", "coupling", "coupling_um")
#: An axis' fields a design must not read.
HIDDEN_AXIS_FIELDS = ("hysteresis", "mass_kg", "damping_N_s_per_m", "stiffness_N_per_m")


class _HiddenAxis:
    def __init__(self, axis):
        object.__setattr__(self, "_axis", axis)

    def __getattr__(self, name):
        if name in HIDDEN_AXIS_FIELDS:
            raise AssertionError(f"the design read the hidden axis parameter {name!r}")
        return getattr(object.__getattribute__(self, "_axis"), name)


class HiddenStage:
    """A stage whose true parameters raise when read: only the simulator may see them.

    The control period, delay, travel and amplifier range (what a user knows) read
    through; the noise, perturbation, creep, coupling and each axis' hysteresis and
    dynamics raise ``AssertionError`` naming the field.  The simulator reads the wrapped
    stage through ``_true()``.

    Parameters
    ----------
    stage : Stage
        The stage to hide.
    """

    def __init__(self, stage):
        object.__setattr__(self, "_stage", stage)

    def _true(self):
        """The wrapped stage (the simulator's door).

        Returns
        -------
        Stage
        """
        return object.__getattribute__(self, "_stage")

    def __getattr__(self, name):
        stage = object.__getattribute__(self, "_stage")
        if name in HIDDEN_STAGE_FIELDS:
            raise AssertionError(f"the design read the hidden stage parameter {name!r}")
        if name == "axes":
            return tuple(_HiddenAxis(a) for a in stage.axes)
        if name == "without":
            return lambda *effects: HiddenStage(stage.without(*effects))
        return getattr(stage, name)


def _reports(obj):
    """BoundReports of a BoundReport, an AxisDesign, a StudyDesign or a Validation."""
    if hasattr(obj, "checks") and hasattr(obj, "perturbation"):
        return [obj]
    if hasattr(obj, "bound"):
        return [obj.bound]
    if hasattr(obj, "study"):
        obj = obj.study
    if hasattr(obj, "axes"):
        return [a.bound for a in obj.axes]
    raise TypeError(f"expected a BoundReport, AxisDesign, StudyDesign or Validation, got {type(obj).__name__}")


def assert_bound_holds(design):
    """Every stability condition holds (``eta2 > |P| + delta_eps`` and its companions).

    Parameters
    ----------
    design : BoundReport, AxisDesign, StudyDesign or Validation
        The design whose stability conditions are judged (every axis of a study).

    Raises
    ------
    AssertionError
        Listing each failing condition, its value, limit and shortfall; or saying that
        there was no condition to judge.
    TypeError
        If ``design`` is none of the types above.
    """
    reports = _reports(design)
    if not any(r.checks for r in reports):
        raise AssertionError("no stability condition to judge: an empty check is not a pass")
    failed = [c for r in reports for c in r.checks if not c.ok]
    if failed:
        lines = [f"  {c.name}: {c.value:.6g} {c.sense} {c.limit:.6g} fails by {-c.margin:.6g}"
                 + (f" ({c.detail})" if c.detail else "") for c in failed]
        raise AssertionError(f"{len(failed)} stability condition(s) fail:\n" + "\n".join(lines))


def assert_lyapunov_decreasing(result, axis, *, gains, w_rad_s, zeta, delay_samples, dw_um, noise_peak_um,
                               gain=1.0, settle_s=None):
    """The Lyapunov function of the certified sampled loop falls outside its ultimate level set along ``result``.

    ``V = x' P x`` of :func:`~piezodesign.controllers.certificate.loop_lyapunov`, ``x_k``
    read from the run's signals (:func:`~piezodesign.controllers.stability.lyapunov_check`).

    Parameters
    ----------
    result : SimulationResult
        A run of the SMC+RBF law (``S``, ``u`` and ``G_hat`` logged).
    axis : int
        0 (X) or 1 (Y).
    gains : SMCGains
        The gains that ran.
    w_rad_s : float
        The identified natural frequency (rad/s).
    zeta : float
        The identified damping ratio.
    delay_samples : int
        The computation delay (periods).
    dw_um : float
        Bound on the plant's needed input's change per period (um), e.g. the certificate's
        ``parts["dw_per_period_um"]``.
    noise_peak_um : float
        The sensor noise's peak (um).
    gain : float, optional
        Compensated-plant static gain.
    settle_s : float, optional
        Samples before this are not judged.

    Returns
    -------
    LyapunovCheck
        The check, when it passes.

    Raises
    ------
    AssertionError
        When the loop has no Lyapunov function (unstable), when ``V`` rises outside the level
        set (how often, first when, by how much), or when no sample lay outside the level set
        (nothing judged, which is not a pass).
    """
    from piezodesign.controllers.certificate import loop_lyapunov
    from piezodesign.controllers.stability import lyapunov_check
    dt = float(result.t_s[1] - result.t_s[0])
    lyap = loop_lyapunov(gains, w_rad_s=w_rad_s, zeta=zeta, dt_s=dt, delay_samples=delay_samples, gain=gain)
    c = lyapunov_check(result, axis, gains=gains, lyap=lyap, w_rad_s=w_rad_s, zeta=zeta, gain=gain, dw_um=dw_um,
                       noise_peak_um=noise_peak_um, settle_s=settle_s)
    if c.reason is not None:
        raise AssertionError(c.reason)
    if c.ok is None:
        raise AssertionError(
            f"nothing judged: V stayed inside its ultimate level set {c.level:.4g} after t = {c.settle_s:.4g} s,"
            " so the Lyapunov check is empty (not a pass); run a scenario that leaves it (an initial offset,"
            " a disturbance step)")
    if not c.ok:
        raise AssertionError(
            f"V rose over {c.horizon} periods on {c.n_increasing} of {c.n_judged} samples outside its level set"
            f" {c.level:.4g}, first at t = {c.first_failure_s:.6g} s, V_k+N / V_k up to {c.max_ratio:.4g}")
    return c


def assert_tracks(result, *, rms_um, max_um=None, max_dv_V=None, settle_s=0.0):
    """Tracking after ``settle_s`` within ``rms_um`` RMS (and ``max_um``, ``max_dv_V``) on each axis.

    Parameters
    ----------
    result : SimulationResult
        The run to judge.
    rms_um : float
        Largest RMS tracking error allowed per axis (um).
    max_um : float, optional
        Largest absolute tracking error allowed (um).
    max_dv_V : float, optional
        Largest change of the command in one control period (V).
    settle_s : float, optional
        Samples before this time are not judged (s).

    Raises
    ------
    AssertionError
        Naming the controller, the reference and each axis and bound that fails.
    """
    problems = []
    for axis, m in result.metrics(settle_s).items():
        if m["rms_um"] > rms_um:
            problems.append(f"{axis}: RMS error {m['rms_um']:.4g} um > {rms_um:g} um")
        if max_um is not None and m["max_um"] > max_um:
            problems.append(f"{axis}: max error {m['max_um']:.4g} um > {max_um:g} um")
        if max_dv_V is not None and m["max_dv_V"] > max_dv_V:
            problems.append(f"{axis}: voltage step {m['max_dv_V']:.4g} V > {max_dv_V:g} V per period")
    if problems:
        raise AssertionError(f"{result.controller} on {result.reference}: " + "; ".join(problems))

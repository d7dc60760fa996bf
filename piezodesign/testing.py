"""pytest assertion helpers for a user's own tests of a design.

Each raises ``AssertionError`` with a message that says which condition failed and by
how much, e.g.::

    from piezodesign.testing import assert_bound_holds
    def test_my_stage_design():
        study = design_study(load_config("my_stage.toml")[0])
        assert_bound_holds(study)
"""

from __future__ import annotations

__all__ = ["assert_bound_holds", "assert_lyapunov_decreasing", "assert_tracks"]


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
    """Every stability condition holds (``eta2 > |P| + delta_eps`` and its companions)."""
    failed = [c for r in _reports(design) for c in r.checks if not c.ok]
    if failed:
        lines = [f"  {c.name}: {c.value:.6g} {c.sense} {c.limit:.6g} fails by {-c.margin:.6g}"
                 + (f" ({c.detail})" if c.detail else "") for c in failed]
        raise AssertionError(f"{len(failed)} stability condition(s) fail:\n" + "\n".join(lines))


def assert_lyapunov_decreasing(result, axis, *, gains, w_rad_s, boundary_um_per_s=None):
    """The Lyapunov function logged in ``result`` does not increase outside the boundary."""
    from piezodesign.controllers.stability import lyapunov_check
    c = lyapunov_check(result, axis, boundary_um_per_s=boundary_um_per_s, gains=gains, w_rad_s=w_rad_s)
    if not c.ok:
        raise AssertionError(
            f"V increased on {c.n_increasing} of {c.n_outside} samples with |S| > "
            f"{c.boundary_um_per_s:.4g} um/s, first at t = {c.first_failure_s:.6g} s, by up to "
            f"{c.max_increase:.4g}")
    return c


def assert_tracks(result, *, rms_um, max_um=None, max_dv_V=None, settle_s=0.0):
    """Tracking after ``settle_s`` within ``rms_um`` RMS (and ``max_um``, ``max_dv_V``) on each axis."""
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

"""Tasks that fit the stage: the paper's references where the stage reaches them, else the same shapes scaled.

The paper's references (Section 4: 10-101.5 um) were written for a 420 um stage.  On another
stage they may leave the positions it can reach, and a loop driven there saturates its
amplifier: the RMS then measures the amplifier, not the controller.  What the design knows is
the identified hysteresis model of each axis and the amplifier range, so the *reachable
range* of an axis is the identified model's output over the identification span of the
amplifier (:func:`piezodesign.study.experiments.identification_span_V`: the amplifier range
less a headroom at each end, kept for the feedback).  A paper reference inside it runs as
written; one outside is scaled about its centre by the largest factor that fits (at most 1,
one factor for both axes, so a circle stays a circle) and its centre moved the least
distance that brings it inside.  :class:`TaskFit` records which, and by how much.

:func:`check_reachable` refuses a reference that leaves the reachable range, naming the axis
and the range (:class:`~piezodesign.errors.UnreachableReferenceError`), so no run goes into
saturation silently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezodesign.errors import DesignError, UnreachableReferenceError
from piezodesign.stage.simulate import Reference

__all__ = ["TaskFit", "reachable_range_um", "reference_extent_um", "fit_task", "fit_tasks",
           "check_reachable"]

#: Samples per second used to find a reference's extent (its fastest component is 10 rad/s).
_EXTENT_RATE_HZ = 1000.0


def reachable_range_um(models, span_V, n=401):
    """Each axis' reachable positions: its identified model's output over ``span_V``.

    Parameters
    ----------
    models : tuple of two PrandtlIshlinskii
        The identified hysteresis model of each axis.
    span_V : (float, float)
        The voltages the design uses (the identification span).
    n : int
        Samples of the ramp.

    Returns
    -------
    tuple of two (float, float)
        ``(low_um, high_um)`` per axis: the smallest and largest output of a loading ramp
        over ``span_V`` and back (both branches of the loop).

    Raises
    ------
    DesignError
        When an axis reaches no range (a model whose output does not rise over the span).
    """
    out = []
    ramp = np.r_[np.linspace(span_V[0], span_V[1], n), np.linspace(span_V[1], span_V[0], n)]
    for i, m in enumerate(models):
        y = m.evaluate(ramp, dt=1e-3, state=m.initial_state(span_V[0], "falling"))
        # positions reachable on both branches: the largest low and the smallest high of the two
        lo = float(max(np.min(y[:n]), np.min(y[n:])))
        hi = float(min(np.max(y[:n]), np.max(y[n:])))
        if not hi > lo:
            raise DesignError(f"axis {'xy'[i]}: the identified model reaches no position range over "
                              f"{span_V[0]:g}..{span_V[1]:g} V (outputs {lo:.4g}..{hi:.4g} um)")
        out.append((lo, hi))
    return tuple(out)


def reference_extent_um(reference, duration_s):
    """The position range each controlled axis of ``reference`` visits over ``duration_s``.

    Parameters
    ----------
    reference : Reference
    duration_s : float

    Returns
    -------
    tuple of two ((float, float) or None)
        ``(low_um, high_um)`` per axis; None for an axis driven by a voltage.
    """
    t = np.arange(0.0, duration_s, 1.0 / _EXTENT_RATE_HZ)
    r, vo = reference.sample(t)
    out = []
    for i in range(2):
        if np.all(np.isfinite(vo[:, i])):
            out.append(None)
        else:
            out.append((float(np.min(r[:, i, 0])), float(np.max(r[:, i, 0]))))
    return tuple(out)


@dataclass(frozen=True)
class TaskFit:
    """One task as run on a stage: the paper's reference, or the same shape scaled into reach.

    Parameters
    ----------
    task : str
        The task id.
    reference : Reference
        The reference run.
    scale : float
        Amplitude factor against the paper's reference (1: as written).
    shift_um : (float, float)
        Move of each axis' centre (um), after scaling.
    paper_um, fitted_um : tuple of two ((float, float) or None)
        The position range of each controlled axis of the paper's and of the run reference.
    reach_um : tuple of two (float, float)
        Each axis' reachable range.
    """

    task: str
    reference: Reference
    scale: float
    shift_um: tuple
    paper_um: tuple
    fitted_um: tuple
    reach_um: tuple

    @property
    def scaled(self):
        """True when the reference differs from the paper's (scaled or moved)."""
        return self.scale != 1.0 or any(s != 0.0 for s in self.shift_um)

    def describe(self):
        """One line: as written, or scaled by how much into which range.

        Returns
        -------
        str
        """
        rng = "; ".join(f"{n} {r[0]:.4g}..{r[1]:.4g} um" for n, r in zip("xy", self.reach_um))
        if not self.scaled:
            return f"{self.task}: the paper's reference as written (reachable: {rng})"
        moved = ", ".join(f"{n} {s:+.4g} um" for n, s, p in zip("xy", self.shift_um, self.paper_um) if p is not None)
        return (f"{self.task}: the paper's reference scaled by {self.scale:.4g} about its centre and moved"
                f" {moved} into the reachable range ({rng})")

    def to_dict(self):
        """The fit as plain JSON values.

        Returns
        -------
        dict
        """
        pair = lambda r: None if r is None else [float(r[0]), float(r[1])]  # noqa: E731
        return {"scaled": bool(self.scaled), "scale": float(self.scale),
                "shift_um": [float(s) for s in self.shift_um],
                "paper_range_um": {n: pair(r) for n, r in zip("xy", self.paper_um)},
                "run_range_um": {n: pair(r) for n, r in zip("xy", self.fitted_um)},
                "reachable_um": {n: pair(r) for n, r in zip("xy", self.reach_um)},
                "description": self.reference.description, "summary": self.describe()}


def _transformed(ref, scale, centre, shift):
    """``ref`` scaled by ``scale`` about ``centre`` (per axis) and moved by ``shift``."""
    c = np.asarray(centre, float)
    d = np.asarray(shift, float)

    def pos(t):
        return c + scale * (ref.position(t) - c) + d
    return Reference(ref.name, pos, lambda t: scale * ref.velocity(t), lambda t: scale * ref.acceleration(t),
                     ref.voltage, f"{ref.description} (scaled by {scale:.4g} about its centre, moved "
                                  f"{d[0]:+.4g}, {d[1]:+.4g} um)")


def fit_task(task, reference, duration_s, reach_um):
    """The paper's ``reference`` as written when it stays in ``reach_um``, else scaled and moved into it.

    Parameters
    ----------
    task : str
        The task id (for messages).
    reference : Reference
        The paper's reference.
    duration_s : float
        How long the task runs.
    reach_um : tuple of two (float, float)
        Each axis' reachable range (:func:`reachable_range_um`).

    Returns
    -------
    TaskFit
    """
    paper = reference_extent_um(reference, duration_s)
    inside = all(p is None or (p[0] >= r[0] and p[1] <= r[1]) for p, r in zip(paper, reach_um))
    if inside:
        return TaskFit(task, reference, 1.0, (0.0, 0.0), paper, paper, tuple(reach_um))
    scale = min([1.0] + [(r[1] - r[0]) / (p[1] - p[0]) for p, r in zip(paper, reach_um)
                         if p is not None and p[1] > p[0]])
    centre, shift = [], []
    for p, r in zip(paper, reach_um):
        if p is None:
            centre.append(0.0)
            shift.append(0.0)
            continue
        mid, half = 0.5 * (p[0] + p[1]), 0.5 * scale * (p[1] - p[0])
        new = float(np.clip(mid, r[0] + half, r[1] - half))
        centre.append(mid)
        shift.append(new - mid)
    ref = _transformed(reference, scale, centre, shift)
    return TaskFit(task, ref, float(scale), tuple(shift), paper, reference_extent_um(ref, duration_s),
                   tuple(reach_um))


def fit_tasks(tasks, reach_um):
    """:func:`fit_task` for each of ``tasks``.

    Parameters
    ----------
    tasks : dict
        Task id -> ``(reference, duration_s)``.
    reach_um : tuple of two (float, float)

    Returns
    -------
    dict
        Task id -> :class:`TaskFit`.
    """
    return {t: fit_task(t, ref, d, reach_um) for t, (ref, d) in tasks.items()}


def check_reachable(reference, duration_s, reach_um, what="the reference"):
    """Refuse a reference whose positions leave the reachable range.

    Parameters
    ----------
    reference : Reference
    duration_s : float
    reach_um : tuple of two (float, float)
    what : str
        How the message names the reference.

    Raises
    ------
    UnreachableReferenceError
        Naming the axis, the positions asked and the reachable range.
    """
    for n, p, r in zip("xy", reference_extent_um(reference, duration_s), reach_um):
        if p is not None and (p[0] < r[0] - 1e-9 or p[1] > r[1] + 1e-9):
            raise UnreachableReferenceError(
                f"{what} asks axis {n} for {p[0]:.4g}..{p[1]:.4g} um, outside the range the stage reaches with"
                f" its identified model and amplifier headroom, {r[0]:.4g}..{r[1]:.4g} um; the paper's tasks"
                f" are scaled into that range unless the paper's references are asked for as written")

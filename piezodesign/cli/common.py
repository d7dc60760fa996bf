"""What the subcommands share: exit codes, and the stage of a config file (one source for each)."""

from __future__ import annotations

from piezodesign.study.experiments import stage_and_spec
from piezodesign.study.registry import IDS as CONTROLLER_IDS

__all__ = ["EXIT_OK", "EXIT_CHECK_FAILED", "EXIT_BAD_INPUT", "EXIT_PARTIAL", "CONTROLLER_IDS", "stage_and_spec",
           "corner_rows"]

#: exit codes: success, a check failed, bad input
EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2
#: exit code of ``piezodesign report`` when the report is written but partial (a design was refused)
EXIT_PARTIAL = 3


def corner_rows(margins):
    """Lines for a table: the smallest margins over the corners of each loop.

    Parameters
    ----------
    margins : dict
        What :meth:`piezodesign.study.experiments.AxisDesign.corner_margins` returns.

    Returns
    -------
    list of str
        One line per loop (a margin that does not exist, None, prints as ``inf``).
    """
    def fmt(x, spec, none):
        return none if x is None else format(x, spec)
    return [f"    {label} over {m['n_corners']} corners: GM >= {fmt(m['gain_margin_dB'], '.2f', 'inf')} dB,"
            f" PM >= {fmt(m['phase_margin_deg'], '.1f', 'inf (|L| < 1 everywhere)')} deg,"
            f" Ms <= {fmt(m['max_sensitivity'], '.3f', 'inf')}"
            for label, m in margins.items()]

"""What the subcommands share: exit codes, and the stage of a config file (one source for each)."""

from __future__ import annotations

from piezodesign.study.experiments import stage_and_spec
from piezodesign.study.registry import IDS as CONTROLLER_IDS

__all__ = ["EXIT_OK", "EXIT_CHECK_FAILED", "EXIT_BAD_INPUT", "CONTROLLER_IDS", "stage_and_spec"]

#: exit codes: success, a check failed, bad input
EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2

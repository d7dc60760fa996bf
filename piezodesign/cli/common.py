"""What the subcommands share: exit codes, controller ids, the stage of a config file."""

from __future__ import annotations

__all__ = ["EXIT_OK", "EXIT_CHECK_FAILED", "EXIT_BAD_INPUT", "CONTROLLER_IDS", "stage_and_spec"]

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT = 0, 1, 2

#: command-line ids of the comparison's controllers
CONTROLLER_IDS = {"smc_rbf": "SMC+RBF", "smc_alone": "SMC alone",
                  "smc_paper_gains": "SMC+RBF paper gains", "pd": "PD", "pi": "PI"}


def stage_and_spec(config):
    """``(stage, design_spec)`` of a TOML file, or the default stage and spec."""
    from piezodesign.io.config import load_config
    from piezodesign.controllers.spec import DesignSpec
    from piezodesign.stage.plant import p615_like
    return load_config(config) if config else (p615_like(), DesignSpec())

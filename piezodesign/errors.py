"""The error hierarchy of piezodesign.

Every error derives from :class:`PiezoDesignError` and from the built-in type
that fits, so callers can catch either.  Messages name the file, row, column
or key at fault.
"""

__all__ = [
    "PiezoDesignError", "DataError", "ConfigError", "ModelError",
    "NotInvertibleError", "IdentificationError", "DesignError",
    "StabilityConditionError", "SimulationError", "ArtefactError", "UnreachableReferenceError",
]


class PiezoDesignError(Exception):
    """Base class of every error raised by piezodesign."""


class DataError(PiezoDesignError, ValueError):
    """Measured data that cannot be used (bad file, cell, column, sampling)."""


class ConfigError(PiezoDesignError, ValueError):
    """A configuration value or key that is missing, unknown or non-physical."""


class ModelError(PiezoDesignError, ValueError):
    """Model parameters that do not describe a valid model."""


class NotInvertibleError(ModelError):
    """A hysteresis model whose loading-curve slopes are not all positive."""


class IdentificationError(PiezoDesignError, RuntimeError):
    """A solver that failed or returned no valid solution; carries its status.

    Parameters
    ----------
    message : str
        What failed, naming the solver and the problem.
    status : str, optional
        The solver's return status, kept as :attr:`status`.
    """

    def __init__(self, message, status=None):
        super().__init__(message)
        self.status = status


class DesignError(PiezoDesignError, ValueError):
    """A design specification the plant cannot meet."""


class StabilityConditionError(PiezoDesignError, ValueError):
    """A design that violates a stability condition; carries the checks.

    Parameters
    ----------
    message : str
        Which conditions fail and by how much.
    checks : list of Check, optional
        Every condition evaluated, kept as :attr:`checks`.
    """

    def __init__(self, message, checks=None):
        super().__init__(message)
        self.checks = checks


class SimulationError(PiezoDesignError, RuntimeError):
    """A simulation that went unhealthy (non-finite state); carries the samples so far.

    Parameters
    ----------
    message : str
        When and where the state stopped being finite.
    partial : object, optional
        The result up to that sample, kept as :attr:`partial`.
    """

    def __init__(self, message, partial=None):
        super().__init__(message)
        self.partial = partial


class ArtefactError(ConfigError):
    """An artefact that cannot be trusted: another format version, or a content hash that does
    not match (a file changed after it was written)."""


class UnreachableReferenceError(ConfigError):
    """A reference that leaves the positions the stage can reach (the message names the axis
    and the range): refused rather than run into the amplifier's limits."""

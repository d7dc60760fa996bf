"""What a design aims for: margins, network size, and optional gain overrides."""

from __future__ import annotations

from dataclasses import dataclass, field

from piezodesign.errors import ConfigError
from piezodesign.kernels.layout import smc_counts
from piezodesign.stage.uncertainty import UncertaintySet

#: The default Gaussian counts of the sub-networks m, c, k, co: the velocity (c) sub-network
#: finer than the others, read through a low-pass (docs/method.md 5, "The networks' resolution").
DEFAULT_N_CENTRES = (120, 960, 120, 120)

__all__ = ["DesignSpec"]


@dataclass(frozen=True)
class DesignSpec:
    """What the design aims for, and optional overrides of the designed SMC gains.

    Parameters
    ----------
    gain_margin_dB, phase_margin_deg : float
        Least gain and phase margins of every designed loop (SMC+RBF, PD, PI) at every
        corner of ``uncertainty``.
    max_sensitivity : float
        Largest sensitivity peak ``|1/(1 + L)|`` of every designed loop at every corner.
    bias_share : float
        Share of the adaptation bandwidth carried by the four network biases (0 to 1; default
        :data:`~piezodesign.controllers.smc_design.BIAS_SHARE`, 0.5).
    eta2_factor : float
        ``eta2 = eta2_factor * (|P| + delta_eps)``, above 1 for a margin.
    n_centres : int or tuple of 4 int
        Gaussian centres of the RBF sub-networks m, c, k, co (one number: all four), held as
        four counts (default :data:`DEFAULT_N_CENTRES`, 120 / 960 / 120 / 120: the position
        sub-network spans the whole reachable travel, and on the default stage 30 centres
        there, 34 um wide, cost the multisine task 0.143 um RMS against 0.101 um with 120; 960
        on the velocity sub-network, read through the design's low-pass on ``x_d'``, bring the
        multisine from 0.1165 to 0.0962 um with the unseen 1 um step as smooth as with 120:
        docs/method.md 5).
    sigma_mod_per_s : float, optional
        Leakage of the weight law toward ``W*`` (1/s); None (default): from the design
        (:data:`~piezodesign.controllers.smc_design.LEAK_CORNER_RAD_S`).
    n_operators : int
        Play operators of the identified hysteresis models.
    eta2_um, lambda_per_s, eta1_s : float, optional
        Replace the designed values (to check a gain of one's own).
    seed : int
        Seed of the random parts of the design (noise of the identification runs).
    error_spec_um : float, optional
        The position error the certificate must guarantee (um); default 1 % of the travel.
        The boundary layer is chosen from it where the sampled loop allows
        (:func:`~piezodesign.controllers.certificate.layer_from_error_spec`).
    uncertainty : UncertaintySet or None
        The set the designs must hold over (the TOML ``[uncertainty]`` section; default
        :class:`~piezodesign.stage.uncertainty.UncertaintySet` with its defaults); None:
        the nominal loop only.
    """

    gain_margin_dB: float = 6.0
    phase_margin_deg: float = 30.0
    bias_share: float = 0.5
    eta2_factor: float = 1.5
    n_centres: tuple = DEFAULT_N_CENTRES
    sigma_mod_per_s: float | None = None
    n_operators: int = 20
    eta2_um: float | None = None
    lambda_per_s: float | None = None
    eta1_s: float | None = None
    seed: int = 0
    error_spec_um: float | None = None
    max_sensitivity: float = 2.0
    uncertainty: UncertaintySet | None = field(default_factory=UncertaintySet)

    def __post_init__(self):
        try:
            object.__setattr__(self, "n_centres", smc_counts(self.n_centres))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"n_centres: {exc}") from None

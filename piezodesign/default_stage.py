"""TEMPORARY synthetic default (replaced by the DBO-derived model)."""
import numpy as np
from .hysteresis import PrandtlIshlinskii
def default_hysteresis():
    n = 40
    r = np.linspace(0, 60, n)
    w = np.r_[1.8, 0.5*np.exp(-np.arange(1, n)/6)/6*2]
    return PrandtlIshlinskii(r, w*1.0, deadzone_thresholds=[50., 150., 250.], deadzone_weights=[0.05, -0.08, -0.05],
                             offset=0.0, rate_gain_s_per_V=2e-5, rate_max_V_per_s=5000., rate_time_constant_s=5e-3)

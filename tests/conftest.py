"""Shared test configuration."""

import os

from hypothesis import HealthCheck, settings

# Fast, deterministic-enough default for property tests; numba kernels make the
# first call slow (compilation), so no per-example deadline.
settings.register_profile(
    "piezodesign",
    max_examples=50,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("thorough", parent=settings.get_profile("piezodesign"), max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "piezodesign"))

"""Shared test configuration."""

import os

import pytest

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


@pytest.fixture(scope="session")
def dbo_dir():
    """The measured DBO data folder; absent data skips locally but fails on CI, which has it."""
    from piezodesign.io.data import default_dbo_dir
    d = default_dbo_dir()
    if d is None:
        msg = "DBO data not found (set PIEZODESIGN_DBO_DIR to shared/data/dbo)"
        if os.environ.get("CI"):
            pytest.fail(msg + ": CI must have ../shared/data/dbo")
        pytest.skip(msg)
    return d

"""The uncertainty set: corners, samples, what a perturbation does to a stage, the TOML section."""

import numpy as np
import pytest

from piezodesign.errors import ConfigError, ModelError
from piezodesign.io.config import uncertainty_from_dict
from piezodesign.stage.plant import p615_like
from piezodesign.stage.uncertainty import Perturbation, UncertaintySet


@pytest.fixture(scope="module")
def stage():
    return p615_like()


def test_the_default_set_is_the_one_a_stage_known_to_30_percent_needs():
    u = UncertaintySet()
    assert (u.natural_freq_pct, u.damping_ratio_min, u.mass_pct, u.hysteresis_gain_pct,
            u.extra_delay_samples) == (30.0, 0.01, 50.0, 20.0, 1)


def test_corners_combine_every_extreme_once(stage):
    corners = UncertaintySet().corners()
    assert corners[0].label == "nominal" and corners[0].apply(stage) == stage
    assert len(corners) == 1 + 2 ** 5
    keys = {(c.natural_freq_factor, c.damping_ratio, c.mass_factor, c.hysteresis_gain_factor,
             c.extra_delay_samples) for c in corners[1:]}
    assert len(keys) == 32
    assert {k[0] for k in keys} == {0.7, 1.3} and {k[2] for k in keys} == {0.5, 1.5}
    assert {k[1] for k in keys} == {None, 0.01} and {k[4] for k in keys} == {0, 1}
    # a figure without spread gives one value
    assert len(UncertaintySet(natural_freq_pct=0, mass_pct=0, hysteresis_gain_pct=0,
                              extra_delay_samples=0).corners()) == 1 + 2


def test_a_perturbation_moves_the_figures_it_names_and_no_other(stage):
    p = Perturbation(natural_freq_factor=1.3, damping_ratio=0.01, mass_factor=1.5,
                     hysteresis_gain_factor=0.8, extra_delay_samples=1, coupling_factor=-0.5,
                     noise_rms_um=0.02)
    s = p.apply(stage)
    for a, b in zip(stage.axes, s.axes):
        # resonance x1.3 at fixed mass, then the mass x1.5 at fixed k and c
        assert b.natural_freq_Hz == pytest.approx(a.natural_freq_Hz * 1.3 / np.sqrt(1.5), rel=1e-12)
        assert b.damping_ratio == pytest.approx(min(a.damping_ratio, 0.01) / np.sqrt(1.5), rel=1e-12)
        assert b.stiffness_N_per_m == pytest.approx(a.stiffness_N_per_m * 1.3 ** 2, rel=1e-12)
        v = np.linspace(0, 100, 400)
        np.testing.assert_allclose(b.hysteresis.evaluate(v, dt=1e-3), 0.8 * a.hysteresis.evaluate(v, dt=1e-3), rtol=1e-12)
    assert s.delay_samples == stage.delay_samples + 1
    assert s.coupling == tuple(tuple(-0.5 * c for c in row) for row in stage.coupling)
    assert s.noise_rms_um == 0.02
    assert (s.travel_um, s.creep_pct_per_decade, s.v_max_V) == (stage.travel_um, stage.creep_pct_per_decade,
                                                                stage.v_max_V)


def test_samples_stay_in_the_set_and_repeat_with_the_seed(stage):
    u = UncertaintySet(hysteresis_shape_pct=10, coupling_scale=(-1, 1), noise_rms_um=(0.0, 0.02))
    a = u.sample(stage, np.random.default_rng(7), 200)
    b = u.sample(stage, np.random.default_rng(7), 200)
    assert a == b
    f = np.array([p.natural_freq_factor for p in a])
    assert f.min() >= 0.7 and f.max() <= 1.3 and f.std() > 0.1
    c = np.array([p.coupling_factor for p in a])
    assert c.min() < 0 < c.max()
    assert {p.extra_delay_samples for p in a} == {0, 1}
    assert all(0.9 <= x <= 1.1 for p in a for x in p.hysteresis_shape)
    assert len(a[0].hysteresis_shape) == stage.axes[0].hysteresis.weights.size - 1
    assert all(0.01 <= p.damping_ratio <= max(ax.damping_ratio for ax in stage.axes) for p in a)


def test_the_toml_section_gives_the_set_and_names_a_bad_key():
    u = uncertainty_from_dict({"uncertainty": {"natural_freq_pct": 10, "coupling_scale": [-1, 1]}}, "s.toml")
    assert u.natural_freq_pct == 10 and u.coupling_scale == (-1.0, 1.0) and u.mass_pct == 50
    assert uncertainty_from_dict({}, "s.toml") == UncertaintySet()
    with pytest.raises(ConfigError, match=r"s\.toml.*uncertainty\.natural_freq_pc"):
        uncertainty_from_dict({"uncertainty": {"natural_freq_pc": 10}}, "s.toml")
    with pytest.raises(ConfigError, match=r"s\.toml: uncertainty\.mass_pct must be below 100"):
        uncertainty_from_dict({"uncertainty": {"mass_pct": 100}}, "s.toml")
    with pytest.raises(ConfigError, match=r"uncertainty\.coupling_scale must be \[low, high\]"):
        uncertainty_from_dict({"uncertainty": {"coupling_scale": [1, 2, 3]}}, "s.toml")
    with pytest.raises(ConfigError, match="low <= high"):
        UncertaintySet(coupling_scale=(1, -1))


def test_bad_perturbations_are_refused_by_name():
    with pytest.raises(ConfigError, match="natural_freq_factor must be positive"):
        Perturbation(natural_freq_factor=0)
    with pytest.raises(ConfigError, match="extra_delay_samples must be a non-negative integer"):
        Perturbation(extra_delay_samples=-1)
    with pytest.raises(ModelError, match="gain must be a positive"):
        p615_like().axes[0].hysteresis.scaled(-1.0)

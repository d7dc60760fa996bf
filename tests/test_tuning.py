"""PD/PI tuning with python-control (piezodesign.controllers.tuning) on the discrete loop with delay.

"PI" is the Proportional–Integral controller here (paper.md, reading note 1).
"""

import warnings

import control
import numpy as np
import pytest

from piezodesign.controllers import tuning
from piezodesign.errors import ConfigError, DesignError
from piezodesign.controllers.pid import PIDGains
from piezodesign.stage.plant import axis_model, linearize, p615_like

DT = 1e-4


@pytest.fixture(scope="module")
def stage():
    return p615_like()


@pytest.fixture(scope="module")
def G(stage):
    return axis_model(stage, 0)


@pytest.fixture(scope="module")
def comparators(stage):
    return tuning.design_comparators(stage)


def _independent_loop(G, gains, delay):
    """``C(z) ZOH{G}(z) z^-d`` built here from python-control alone (not from tuning)."""
    Gd = control.sample_system(G, DT, method="zoh")
    z_d = control.tf([1.0], [1.0] + [0.0] * delay, DT)
    C = control.tf([gains.kp], [1.0], DT)
    if gains.ki > 0:
        C = C + control.tf([gains.ki * DT, 0.0], [1.0, -1.0], DT)
    if gains.kd > 0:
        a = gains.tf_s / (gains.tf_s + DT)
        b = gains.kd / (gains.tf_s + DT)
        C = C + control.tf([b, -b], [1.0, -a], DT)
    return C * Gd * z_d


def _margins(L):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, sm, wpc, wgc, _ = control.stability_margins(L)
    poles = control.feedback(L, 1).poles()
    return 20 * np.log10(gm), pm, 1 / sm, wgc, np.max(np.abs(poles))


def _assert_meets(result, G, gm_dB=None, ms=None, pm=None, delay=1):
    """Re-check a result independently: margins and poles of the discrete loop with delay."""
    gm_i, pm_i, ms_i, wgc_i, rho = _margins(_independent_loop(G, result.gains, delay))
    assert result.stable and rho < 1.0
    assert result.spectral_radius == pytest.approx(rho, abs=1e-9)
    assert result.gain_margin_dB == pytest.approx(gm_i, abs=0.01)
    assert result.phase_margin_deg == pytest.approx(pm_i, abs=0.01)
    assert result.max_sensitivity == pytest.approx(ms_i, rel=1e-3)
    if gm_dB is not None:
        assert gm_i >= gm_dB - 1e-6
    if ms is not None:
        assert ms_i <= ms * (1 + 1e-6)
    if pm is not None:
        assert pm_i >= pm - 0.01
    return gm_i, pm_i, ms_i, wgc_i


# ---------------------------------------------------------------- PI
def test_max_integral_pi_meets_its_margins(G):
    r = tuning.tune_pi(G, gain_margin_dB=6.0, max_sensitivity=2.0, dt_s=DT, delay_samples=1)
    _assert_meets(r, G, gm_dB=6.0, ms=2.0)
    # integral action limited by the resonance: ki near 2 zeta w_n / |L| scale (about 140 1/s)
    assert 100 < r.gains.ki < 200
    assert r.gains.kp < 0.05
    # no more integral gain is possible: 3 % more breaks a limit
    more = PIDGains(kp=r.gains.kp * 1.03, ki=r.gains.ki * 1.03)
    gm_i, _, ms_i, _, _ = _margins(_independent_loop(G, more, 1))
    assert gm_i < 6.0 or ms_i > 2.0
    assert r.delay_samples == 1 and r.dt_s == DT
    assert r.stability_margins == (r.gain_margin, r.phase_margin_deg, r.w_gain_margin_rad_s,
                                   r.w_phase_margin_rad_s)


def test_pi_at_a_crossover(G):
    r = tuning.tune_pi(G, 10.0, gain_margin_dB=6.0, max_sensitivity=2.0, dt_s=DT, delay_samples=1)
    _, _, _, wgc = _assert_meets(r, G, gm_dB=6.0, ms=2.0)
    assert wgc / (2 * np.pi) == pytest.approx(10.0, rel=1e-6)


def test_pi_placed_by_crossover_and_phase_margin(G):
    r = tuning.tune_pi(G, 10.0, phase_margin_deg=90.0, dt_s=DT, delay_samples=1)
    _, pm, _, wgc = _assert_meets(r, G, gm_dB=6.0, ms=2.0)
    assert pm == pytest.approx(90.0, abs=1e-6)
    assert wgc / (2 * np.pi) == pytest.approx(10.0, rel=1e-6)


def test_delay_is_part_of_the_design(G):
    """A PD placed at 30 deg with one period of delay has more margin without the delay."""
    r1 = tuning.tune_pd(G, 600.0, 30.0, tf_s=1e-4, dt_s=DT, delay_samples=1)
    r0 = tuning.analyze_loop(r1.gains, G, dt_s=DT, delay_samples=0)
    # one period at 600 Hz is 21.6 deg of phase
    assert r0.phase_margin_deg > r1.phase_margin_deg + 10
    assert r1.loop.dt == DT
    assert np.ravel(r1.plant.den[0][0]).size == 4  # ZOH z^2 denominator times z (the delay)
    assert np.ravel(r0.plant.den[0][0]).size == 3


@pytest.mark.parametrize("fc", [300.0, 440.0, 450.0, 600.0])
def test_pi_cannot_reach_60_degrees_near_or_above_the_resonance(G, fc):
    with pytest.raises(DesignError) as err:
        tuning.tune_pi(G, fc, phase_margin_deg=60.0, gain_margin_dB=6.0, dt_s=DT, delay_samples=1)
    msg = str(err.value)
    assert "450.0 Hz" in msg and "zeta 0.05" in msg       # the resonance
    assert "crosses over at 22." in msg                     # what is achievable instead
    assert f"{fc:g} Hz" in msg


def test_pi_crossover_too_high_for_the_gain_margin(G):
    with pytest.raises(DesignError, match=r"best gain margin there is \d\.\d\d dB") as err:
        tuning.tune_pi(G, 30.0, gain_margin_dB=6.0, dt_s=DT, delay_samples=1)
    assert "resonance at 450.0 Hz" in str(err.value)


# ---------------------------------------------------------------- PD
def test_pd_placed_by_crossover_and_phase_margin(G):
    r = tuning.tune_pd(G, 600.0, 30.0, tf_s=1e-4, dt_s=DT, delay_samples=1)
    _, pm, _, wgc = _assert_meets(r, G, gm_dB=6.0)
    assert pm == pytest.approx(30.0, abs=1e-6)
    assert wgc / (2 * np.pi) == pytest.approx(600.0, rel=1e-6)
    assert r.gains.kd > 0 and r.gains.kp > 0 and r.gains.tf_s == 1e-4


def test_pd_needs_lead_below_the_resonance(G):
    with pytest.raises(DesignError, match="a PD only leads"):
        tuning.tune_pd(G, 100.0, 60.0, dt_s=DT, delay_samples=1)
    with pytest.raises(DesignError, match="more than the filtered derivative gives"):
        tuning.tune_pd(G, 1000.0, 45.0, dt_s=DT, delay_samples=1)


def test_best_pd_meets_its_margins(G):
    r = tuning.best_pd(G, gain_margin_dB=6.0, phase_margin_deg=30.0, tf_s=2e-5, dt_s=DT,
                       delay_samples=1)
    _assert_meets(r, G, gm_dB=6.0, pm=30.0)
    # 5 % more proportional gain breaks a limit
    g = r.gains
    more = PIDGains(kp=g.kp * 1.05, kd=g.kd * 1.05, tf_s=g.tf_s)
    gm_i, pm_i, _, _, rho = _margins(_independent_loop(G, more, 1))
    assert gm_i < 6.0 or pm_i < 30.0 or rho >= 1


# ---------------------------------------------------------------- comparators
def test_default_comparators(stage, G, comparators):
    pd, pi = tuning.default_comparators(stage)
    assert [g.name for g in pd + pi] == ["PD_x", "PD_y", "PI_x", "PI_y"]
    assert pd[0].kind == "PD" and pi[0].ki > 0 and pi[0].kd == 0
    for r_pd, r_pi in zip(*comparators):
        _assert_meets(r_pd, G, gm_dB=6.0, pm=30.0)
        _assert_meets(r_pi, G, gm_dB=6.0, ms=2.0)
        assert r_pi.spec["gain_margin_dB"] == 6.0 and r_pd.spec["phase_margin_deg_min"] == 30.0
        # mostly integral: at the crossover the integral term dominates kp by far
        wc = r_pi.w_phase_margin_rad_s
        assert r_pi.gains.ki / wc > 10 * r_pi.gains.kp
    assert pd == tuple(r.gains for r in comparators[0])


def test_tracking_tf_has_unit_dc_gain(comparators):
    for r in comparators[0] + comparators[1]:
        assert float(np.real(r.tracking_tf().dcgain())) == pytest.approx(1.0, rel=1e-9)


def test_analyze_reports_unstable_loops(G):
    gains = PIDGains(ki=2000.0)
    r = tuning.analyze_loop(gains, G, dt_s=DT, delay_samples=1)
    rho = _margins(_independent_loop(G, gains, 1))[4]
    assert rho > 1 and not r.stable
    assert r.spectral_radius == pytest.approx(rho, abs=1e-9)
    assert "the closed loop is unstable: the margins do not describe a working loop" in r.notes


def test_discrete_plant_is_accepted(G):
    Gd = control.sample_system(G, DT, method="zoh")
    a = tuning.tune_pi(Gd, 10.0, delay_samples=1)
    b = tuning.tune_pi(G, 10.0, dt_s=DT, delay_samples=1)
    assert a.gains.ki == pytest.approx(b.gains.ki, rel=1e-9)
    with pytest.raises(ConfigError, match="dt_s"):
        tuning.tune_pi(Gd, 10.0, dt_s=2e-4, delay_samples=1)


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize("kw, name", [
    (dict(crossover_Hz=np.nan), "crossover_Hz"),
    (dict(crossover_Hz=-5.0), "crossover_Hz"),
    (dict(crossover_Hz=6000.0), "crossover_Hz"),
    (dict(gain_margin_dB=-1.0), "gain_margin_dB"),
    (dict(gain_margin_dB=np.inf), "gain_margin_dB"),
    (dict(max_sensitivity=0.9), "max_sensitivity"),
    (dict(crossover_Hz=10.0, phase_margin_deg=200.0), "phase_margin_deg"),
    (dict(phase_margin_deg=60.0), "phase_margin_deg"),
    (dict(dt_s=0.0), "dt_s"),
    (dict(dt_s=None), "dt_s"),
    (dict(delay_samples=-1), "delay_samples"),
    (dict(delay_samples=1.5), "delay_samples"),
])
def test_pi_rejects_bad_specs_naming_the_argument(G, kw, name):
    args = dict(dt_s=DT, delay_samples=1)
    args.update(kw)
    with pytest.raises(ConfigError, match=name):
        tuning.tune_pi(G, **args)


@pytest.mark.parametrize("kw, name", [
    (dict(crossover_Hz=np.inf), "crossover_Hz"),
    (dict(phase_margin_deg=np.nan), "phase_margin_deg"),
    (dict(phase_margin_deg=0.0), "phase_margin_deg"),
    (dict(tf_s=-1e-4), "tf_s"),
    (dict(tf_s=np.nan), "tf_s"),
])
def test_pd_rejects_bad_specs_naming_the_argument(G, kw, name):
    args = dict(crossover_Hz=600.0, phase_margin_deg=30.0, dt_s=DT, delay_samples=1)
    args.update(kw)
    with pytest.raises(ConfigError, match=name):
        tuning.tune_pd(G, **args)


def test_bad_plants_are_rejected(stage):
    with pytest.raises(ConfigError, match="SISO"):
        tuning.tune_pi(linearize(stage), dt_s=DT, delay_samples=1)
    with pytest.raises(ConfigError, match="python-control system"):
        tuning.tune_pi([1.0, 2.0], dt_s=DT, delay_samples=1)
    nan_plant = control.tf([np.nan], [1.0, 1.0])
    with pytest.raises(ConfigError, match="non-finite"):
        tuning.tune_pi(nan_plant, dt_s=DT, delay_samples=1)
    with pytest.raises(ConfigError, match="gains must be PIDGains"):
        tuning.analyze_loop((0.1, 1.0), axis_model(stage, 0), dt_s=DT, delay_samples=1)

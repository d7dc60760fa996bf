"""The bound eta2 > |P| + delta_eps, its companions, and the Lyapunov check along trajectories."""

import dataclasses

import numpy as np
import pytest

from piezodesign.errors import ConfigError, StabilityConditionError
from piezodesign.stage.plant import Axis, linear_part, p615_like
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.stage.simulate import circle, simulate
from piezodesign.controllers.smc import SlidingModeController, SMCGains
from piezodesign.controllers.stability import (check_design, estimate_delta_eps, estimate_perturbation,
                                   identified_G, paper_lyapunov_check as lyapunov_check)

W_N = 2 * np.pi * 450.0
ZETA = 0.05


def _nets():
    return (SubNetwork.covering(-2000, 2000), SubNetwork.covering(-300, 300),
            SubNetwork.covering(0, 110), SubNetwork.covering(0, 110))


def _visited(n=500):
    t = np.linspace(0, 2 * np.pi, n)
    return (-30 * np.sin(t), 30 * np.cos(t), 40 + 30 * np.sin(t), 40 + 30 * np.cos(t))


@pytest.fixture(scope="module")
def fit():
    st = p615_like()
    return estimate_delta_eps(_nets(), identified_G(W_N, ZETA, lambda x: st.coupling_um(0, x)))


def test_delta_eps_is_the_worst_residual_of_the_offline_fit(fit):
    nets = _nets()
    G = identified_G(W_N, ZETA, lambda x: 0.012 * x)
    z = [np.linspace(*n.interval, 300) for n in nets]
    est = sum((n.activations(zi) @ w) for n, zi, w in zip(nets, z, fit.weights))
    assert np.max(np.abs(est - G(*z))) <= fit.delta_eps_um * 1.5
    assert 0 < fit.rms_um < fit.delta_eps_um
    # more centres fit better
    fine = estimate_delta_eps(tuple(SubNetwork.covering(*n.interval, 60) for n in nets), G)
    coarse = estimate_delta_eps(tuple(SubNetwork.covering(*n.interval, 10) for n in nets), G)
    assert fine.delta_eps_um < coarse.delta_eps_um


def test_perturbation_bound_adds_its_parts():
    P = estimate_perturbation(2.0, 300.0, disturbance_um=0.05, creep_um=1.0)
    assert P.hysteresis_um == pytest.approx(6.0)
    assert P.total_um == pytest.approx(7.05)
    with pytest.raises(ConfigError, match="holdout_max_pct"):
        estimate_perturbation(float("nan"), 300.0)


def _gains(eta2, **kw):
    base = dict(lambda_per_s=300.0, eta1_s=1e-4, eta2_um=eta2, K=(1e-3,) * 4, nets=_nets(),
                gamma_bias=1e-3, boundary_layer_um_per_s=2 * eta2 / 2e-4, velocity_filter_s=5e-5)
    base.update(kw)
    return SMCGains(**base)


def test_a_design_that_holds_passes_every_check(fit):
    P = estimate_perturbation(1.0, 300.0, 0.05, 1.0)
    eta2 = 1.5 * (P.total_um + fit.delta_eps_um)
    rep = check_design(_gains(eta2), P, fit.delta_eps_um, _visited(), w_rad_s=W_N, zeta=ZETA,
                       dt_s=1e-4, delay_samples=1)
    assert rep.ok, rep.table()
    bound = rep.checks[0]
    assert bound.margin == pytest.approx(eta2 - P.total_um - fit.delta_eps_um)
    # the table: a header, then one row per check with its name, value, limit and "yes"
    rows = rep.table().splitlines()
    assert len(rows) == 1 + len(rep.checks)
    for row, c in zip(rows[1:], rep.checks):
        assert row.startswith(c.name) and row.endswith("  yes")
        assert f"{c.value:12.5g} {c.sense} {c.limit:12.5g}" in row


def test_a_design_that_fails_the_bound_says_so_with_numbers(fit):
    P = estimate_perturbation(1.0, 300.0, 0.05, 1.0)
    g = _gains(0.5 * (P.total_um + fit.delta_eps_um))
    rep = check_design(g, P, fit.delta_eps_um, _visited(), w_rad_s=W_N, zeta=ZETA, dt_s=1e-4,
                       delay_samples=1)
    assert not rep.ok
    assert [c.name for c in rep.failed()] == ["x: eta2 > |P| + delta_eps (um)"]
    assert rep.failed()[0].margin < 0
    with pytest.raises(StabilityConditionError, match=r"eta2 > \|P\| \+ delta_eps") as err:
        check_design(g, P, fit.delta_eps_um, _visited(), w_rad_s=W_N, zeta=ZETA, dt_s=1e-4,
                     delay_samples=1, strict=True)
    assert [c.to_dict() for c in err.value.checks.checks] == [c.to_dict() for c in rep.checks]
    assert f"{rep.failed()[0].value:.4g} vs {rep.failed()[0].limit:.4g}" in str(err.value)


def test_uncovered_operating_set_and_unstable_sampling_fail(fit):
    P = estimate_perturbation(1.0, 300.0)
    eta2 = 2 * (P.total_um + fit.delta_eps_um)
    far = list(_visited())
    far[2] = far[2] + 200.0                     # positions the k network never covers
    rep = check_design(_gains(eta2), P, fit.delta_eps_um, far, w_rad_s=W_N, zeta=ZETA,
                       dt_s=1e-4, delay_samples=1)
    assert [c.name for c in rep.failed()] == ["x: centres cover z_k (gap, widths)"]
    assert rep.failed()[0].margin < 0 and rep.failed()[0].sense == "<"
    hot = _gains(eta2, eta1_s=5e-3)             # reaching dynamics far beyond the sample rate
    rep = check_design(hot, P, fit.delta_eps_um, _visited(), w_rad_s=W_N, zeta=ZETA, dt_s=1e-4,
                       delay_samples=1)
    assert [c.name for c in rep.failed()] == ["x: sampling: loop poles, max |z|"]
    assert rep.failed()[0].value > 1.0                       # a closed-loop pole outside the unit circle


# ---------------------------------------------------------------- the paper's Lyapunov function (26), information only
# A slow (20 Hz) stage, so that the reaching phase lasts long after the first resonance
# period, where Eq. (23) does not hold yet because the mass has not answered.
W_SLOW = 2 * np.pi * 20.0


@pytest.fixture(scope="module")
def slow_stage():
    from piezodesign.stage.plant import Axis
    st = p615_like()
    axes = tuple(Axis.from_modal(20.0, 0.05, 0.1, linear_part(a.hysteresis), a.name) for a in st.axes)
    st = dataclasses.replace(st, axes=axes, perturbation_um=(0.3, 0.3), perturbation_freq_Hz=(3.0, 4.0))
    return st.without("creep", "noise", "delay", "amplifier")


def _lyapunov_run(stage, eta2_um):
    """SMC with the exact model's G plus the networks (ideal weights W* = 0), sgn(S).

    The unknowns are P(t) (0.3 um) and the networks' output, so Eq. (23) holds with
    ``|G~| <= |W~^T sigma|``.  (With the networks alone, a large reaching transient drives
    ``z_m = xdd_d - lambda de`` far outside the set the networks were fitted on; there the
    offline ``delta_eps`` does not bound the error and V rose on a third of the samples.)
    """
    nets = (SubNetwork.covering(-2e4, 2e4), SubNetwork.covering(-1e3, 1e3),
            SubNetwork.covering(-10, 120), SubNetwork.covering(-10, 120))
    c1, c2 = stage.coupling[0]
    g = SMCGains(300.0, 1e-4, eta2_um, (1e-4,) * 4, nets, gamma_bias=1e-4, use_model=True,
                 model=(1 / W_SLOW ** 2, 2 * 0.05 / W_SLOW, 1.0, c1, c2, stage.travel_um))
    c = SlidingModeController([a.hysteresis for a in stage.axes], (g, g), stage.control_period_s,
                              lyapunov_mass_s2=(1 / W_SLOW ** 2,) * 2)
    return g, simulate(stage, c, circle(), 1.0, start="rest")


def test_lyapunov_function_does_not_increase_outside_the_boundary_when_the_bound_holds(slow_stage):
    g, r = _lyapunov_run(slow_stage, 1.5 * 0.3)
    chk = lyapunov_check(r, 0, gains=g, w_rad_s=W_SLOW)
    assert chk.n_outside > 1000                # a long reaching phase to judge
    assert chk.ok, chk


def test_lyapunov_check_reports_where_it_fails_when_the_bound_is_violated(slow_stage):
    g, r = _lyapunov_run(slow_stage, 0.05)    # below |P| = 0.3 um
    chk = lyapunov_check(r, 0, gains=g, w_rad_s=W_SLOW)
    assert not chk.ok
    assert chk.n_increasing > 100 and chk.max_increase > 0
    # the first failure is the first judged sample where V rose with |S| outside the boundary
    keep = r.t_s >= chk.settle_s
    S, V, t = r.signal("S_x")[keep], r.signal("V_x")[keep], r.t_s[keep]
    rising = (np.abs(S[:-1]) > chk.boundary_um_per_s) & (np.diff(V) > 1e-9 * np.abs(V[:-1]))
    assert rising.sum() == chk.n_increasing
    assert chk.first_failure_s == t[np.flatnonzero(rising)[0]]
    assert chk.max_increase == np.diff(V)[rising].max()
    with pytest.raises(ConfigError, match="boundary_um_per_s"):
        lyapunov_check(r, 0)


# ---------------------------------------------------------------- the sampled loop's state, read from a run
W_100 = 2 * np.pi * 100.0


@pytest.fixture(scope="module")
def delayed_smc_run():
    """slow_heavy_5k's loop on the plant it is certified on: 100 Hz, zeta 0.1, 5 kHz, three samples of delay,
    a resonance low-pass on S, networks fed by the reference and started at their offline fit, 2 nm of sensor
    noise; no hysteresis (its linear part, inverted exactly), creep, amplifier or coupling."""
    from piezodesign.controllers.resonance import ResonanceFilter
    st = p615_like()
    axes = tuple(Axis.from_modal(100.0, 0.1, 0.1, linear_part(a.hysteresis), a.name) for a in st.axes)
    st = dataclasses.replace(st, axes=axes, control_period_s=2e-4, delay_samples=3).without(
        "creep", "amplifier", "coupling")
    nets = (SubNetwork.covering(-60, 60, 120, 2.0), SubNetwork.covering(-60, 60, 120, 2.0),
            SubNetwork.covering(0, 80, 120, 2.0), SubNetwork.covering(0, 80, 120, 2.0))
    g = SMCGains(465.0, 1.6e-5, 25.0, (7.2e-4, 3.6e-3, 1.43e-2, 0.0), nets, gamma_bias=0.0165,
                 boundary_layer_um_per_s=1.56e6, velocity_filter_s=1e-4, reference_inputs=True,
                 resonance_filter=ResonanceFilter("lowpass", 25.4, 0.7))
    ws = estimate_delta_eps(nets, identified_G(W_100, 0.1, lambda xo: 0.0 * xo), n_samples=4000).weights
    c = SlidingModeController([a.hysteresis for a in st.axes], (g, g), st.control_period_s,
                              initial_weights=(ws, ws), reference_weights=(ws, ws))
    return g, simulate(st, c, circle(), 0.6)


def test_the_run_obeys_the_certified_loop_but_for_the_networks_own_motion(delayed_smc_run):
    """``loop_state_from_run`` reads the state the certified loop advances: on the plant it is certified on,
    ``x_{k+1} - A x_k - b_w dW_k - b_n n_k`` vanishes on every state (the error and its rate, the delayed
    commands, the velocity and resonance filters' states: at most 1e-3 of each state's RMS, 2e-5 measured; a
    command held back one period less gives 2.5 on the rate, the velocity filter's state read one period late
    0.5, the resonance filter's second state 0.011) but the networks' ``G_hat - W``.  There it is the networks' own output change
    beyond their integrator, ``m_k = G_hat_{k+1} - G_hat_k + dt K_I S_f,k``: fed by the reference, they follow
    the needed input (``m - dW`` within a tenth of ``dW``, RMS), an input the certified loop does not
    carry (slow_heavy_5k's Lyapunov check, docs/family.md)."""
    from piezodesign.controllers.certificate import loop_lyapunov
    from piezodesign.controllers.resonance import run_filter
    from piezodesign.controllers.smc_design import lumped_integral_gain
    from piezodesign.controllers.stability import loop_state_from_run
    g, r = delayed_smc_run
    dt, d = r.t_s[1] - r.t_s[0], 3
    ly = loop_lyapunov(g, w_rad_s=W_100, zeta=0.1, dt_s=dt, delay_samples=d)
    assert ly is not None
    k, x, W = loop_state_from_run(r, 0, g, ly, w_rad_s=W_100, zeta=0.1)
    A = ly.A * ly.scale[:, None] / ly.scale[None, :]              # physical units
    bw = np.zeros(x.shape[1])
    bw[2:2 + d] = -1.0
    bw[-1] = -1.0
    # the noise enters the loop as the error does, but for the plant (it acts on the true error): b_n is A's error
    # column without the plant's rows (with a delay the plant's input does not depend on this period's reading)
    bn = A[:, 0].copy()
    bn[:2] = 0.0
    noise = (r.y_meas_um[:, 0] - r.x_um[:, 0])[k[:-1]]
    assert np.std(noise) > 1e-3
    dW = np.diff(W)
    res = x[1:] - x[:-1] @ A.T - np.outer(dW, bw) - np.outer(noise, bn)
    keep = r.t_s[k[:-1]] > 0.1                                     # after the start's transient
    rms = np.sqrt(np.mean(x[:-1][keep] ** 2, axis=0))
    worst = np.max(np.abs(res[keep]), axis=0)
    assert np.all(worst[:-1] <= 1e-3 * rms[:-1]), dict(zip(ly.state_names, worst / rms))
    ghat = r.signal("G_hat_x")
    Sf = run_filter(g.resonance_filter, r.signal("S_x"), dt)
    m = ghat[k[1:]] - ghat[k[:-1]] + dt * lumped_integral_gain(g) * Sf[k[:-1]]
    assert np.max(np.abs(res[keep, -1] - m[keep])) < 1e-9
    m, dW = m[keep], dW[keep]
    assert np.sqrt(np.mean(m ** 2)) > 0.5 * np.sqrt(np.mean(dW ** 2)) > 0.0
    assert np.sqrt(np.mean((m - dW) ** 2)) < 0.1 * np.sqrt(np.mean(dW ** 2)), \
        (np.sqrt(np.mean((m - dW) ** 2)), np.sqrt(np.mean(dW ** 2)))

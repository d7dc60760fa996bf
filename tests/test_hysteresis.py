"""Property tests for piezodesign.hysteresis.model (Prandtl–Ishlinskii models and kernels)."""

import json

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from piezodesign.hysteresis import model as hmod
from piezodesign.errors import ModelError, NotInvertibleError, PiezoDesignError
from piezodesign.hysteresis.model import INITIAL_HISTORIES, PrandtlIshlinskii
from piezodesign.kernels.hysteresis import (
    hyst_evaluate, hyst_inverse_step, hyst_invert, hyst_step, play_bank, play_operator, state_size,
)

DT = 1e-3          # sample time for rate-dependent models
RATE_MAX = 2000.0  # V/s
KINDS = ("classical", "asymmetric", "rate-dependent")

finite = dict(allow_nan=False, allow_infinity=False)


# ---------------------------------------------------------------- strategies
def _floats(lo, hi):
    return st.floats(lo, hi, **finite)


@st.composite
def signals(draw, lo=-10.0, hi=10.0, min_size=1, max_size=60):
    """Either an arbitrary list of samples or a long noisy sine with many reversals."""
    if draw(st.booleans()):
        return np.array(draw(st.lists(_floats(lo, hi), min_size=min_size, max_size=max_size)))
    seed = draw(st.integers(0, 2**32 - 1))
    n = draw(st.integers(max(min_size, 20), 300))
    rng = np.random.default_rng(seed)
    amp = draw(_floats(0.0, (hi - lo) / 2))
    cycles = draw(_floats(0.2, 6.0))
    noise = draw(_floats(0.0, 0.1 * (hi - lo)))
    centre = (hi + lo) / 2
    t = np.arange(n) / n
    v = centre + amp * np.sin(2 * np.pi * cycles * t + rng.uniform(0, 2 * np.pi))
    v = v + noise * rng.standard_normal(n)
    return np.clip(v, lo, hi)


@st.composite
def thresholds(draw, n):
    incr = draw(st.lists(_floats(0.05, 3.0), min_size=n - 1, max_size=n - 1))
    return np.concatenate([[0.0], np.cumsum(incr)])


@st.composite
def models(draw, kind=None, nonnegative_weights=False, max_operators=7):
    """A random VALID (invertible) model of the given kind."""
    if kind is None:
        kind = draw(st.sampled_from(KINDS))
    n = draw(st.integers(1, max_operators))
    r = draw(thresholds(n))
    # draw the loading-curve slopes s_i > 0 and take w = diff(s): signed weights, valid model
    if nonnegative_weights:
        w = np.array(draw(st.lists(_floats(0.0, 1.0), min_size=n, max_size=n)))
        w[0] = max(w[0], 0.05)
    else:
        s = np.array(draw(st.lists(_floats(0.05, 3.0), min_size=n, max_size=n)))
        if kind == "rate-dependent":
            # keep the slopes f s_i - (f - 1) s_{n-1} positive at the largest rate factor
            # (1 + 2e-4 * 2000 = 1.4): s_i > 0.29 s_{n-1}
            s = np.maximum(s, 0.5 * s[-1])
        w = np.diff(np.concatenate([[0.0], s]))
    kw = dict(thresholds=r, weights=w, offset=draw(_floats(-5.0, 5.0)))
    m_dz = {"classical": 0, "asymmetric": draw(st.integers(1, 4)),
            "rate-dependent": draw(st.integers(0, 2))}[kind]
    if m_dz:
        d0 = draw(_floats(-15.0, 15.0))
        dinc = draw(st.lists(_floats(0.1, 8.0), min_size=m_dz - 1, max_size=m_dz - 1))
        gs = np.array(draw(st.lists(_floats(0.1, 3.0), min_size=m_dz, max_size=m_dz)))
        kw["deadzone_thresholds"] = np.concatenate([[d0], d0 + np.cumsum(dinc)])
        kw["deadzone_weights"] = np.diff(np.concatenate([[1.0], gs]))
    if kind == "rate-dependent":
        kw["rate_gain_s_per_V"] = draw(_floats(1e-6, 2e-4))
        kw["rate_time_constant_s"] = draw(_floats(5e-3, 5e-2))
        kw["rate_max_V_per_s"] = RATE_MAX
    model = PrandtlIshlinskii(**kw)
    assert model.kind == kind
    assume(model.is_invertible)
    return model


def scale_of(x):
    """The signal range the round-trip tolerances are relative to."""
    x = np.asarray(x)
    return max(float(np.ptp(x)), float(np.max(np.abs(x))) * 1e-3, 1.0)


def consistent(state, v0, r):
    """Play consistency in the kernels' own arithmetic: clamping to [v0-r, v0+r] changes nothing."""
    p = state[: r.size]
    return np.all(p >= v0 - r) and np.all(p <= v0 + r)


# ---------------------------------------------------------------- play operator
@given(v=signals(), r=_floats(0.0, 5.0), y0=_floats(-20.0, 20.0))
def test_play_output_within_threshold_of_input(v, r, y0):
    y = play_operator(v, r, y0)
    assert y.shape == v.shape
    assert np.all(np.abs(y - v) <= r * (1 + 1e-12) + 1e-12)


@given(v=signals(max_size=40), r=_floats(0.0, 5.0), y0=_floats(-20.0, 20.0), data=st.data())
def test_play_rate_independent(v, r, y0, data):
    """Repeating samples and inserting points on the (monotone) segment between two samples
    does not change the outputs at the original samples."""
    parts, idx = [v[:1]], [0]
    for k in range(1, v.size):
        a, b = v[k - 1], v[k]
        ts = np.sort(data.draw(st.lists(_floats(0.0, 1.0), max_size=4), label=f"t{k}"))
        mids = np.clip(a + ts * (b - a), min(a, b), max(a, b))
        reps = data.draw(st.integers(0, 2), label=f"rep{k}")
        parts.append(mids)
        parts.append(np.full(1 + reps, b))
        idx.append(idx[-1] + mids.size + 1 + reps)
    fine = np.concatenate(parts)
    assert np.array_equal(fine[idx], v)
    y = play_operator(v, r, y0)
    y_fine = play_operator(fine, r, y0)
    np.testing.assert_array_equal(y_fine[idx], y)


@st.composite
def excursion_case(draw):
    """prefix ... A, B, (excursion inside [B, A] ending at B), continuation."""
    prefix = draw(st.lists(_floats(-10, 10), max_size=20))
    a = draw(_floats(-10, 10))
    b = draw(_floats(-10, 10).filter(lambda x: x != a))
    ts = draw(st.lists(_floats(0.0, 1.0), min_size=1, max_size=20))
    lo, hi = min(a, b), max(a, b)
    exc = np.clip(b + np.array(ts) * (a - b), lo, hi)
    cont = draw(st.lists(_floats(-10, 10), min_size=1, max_size=20))
    base = np.array(prefix + [a, b])
    with_loop = np.concatenate([base, exc, [b], cont])
    without = np.concatenate([base, cont])
    return with_loop, without, len(cont)


@given(case=excursion_case(), r=_floats(0.0, 5.0), y0=_floats(-20.0, 20.0))
def test_play_return_point_memory(case, r, y0):
    with_loop, without, nc = case
    y1 = play_operator(with_loop, r, y0)
    y2 = play_operator(without, r, y0)
    np.testing.assert_array_equal(y1[-nc:], y2[-nc:])
    # back at B the state is the one before the inner loop
    assert y1[-nc - 1] == y2[-nc - 1]


@given(v0=_floats(-10, 10), r=_floats(0.0, 5.0), y0=_floats(-30.0, 30.0),
       rest=st.lists(_floats(-10, 10), max_size=20))
def test_play_initial_state_eq6(v0, r, y0, rest):
    v = np.array([v0] + rest)
    y = play_operator(v, r, y0)
    assert y[0] == max(v0 - r, min(v0 + r, y0))
    # the operator is a state machine: restarting from y[0] reproduces the rest
    np.testing.assert_array_equal(play_operator(v[1:], r, y[0]), y[1:])


def test_play_initial_state_plain():
    v = np.array([1.0])
    assert play_operator(v, 0.5, 0.0)[0] == 0.5      # y0 below v0 - r: pulled up
    assert play_operator(v, 0.5, 3.0)[0] == 1.5      # y0 above v0 + r: pulled down
    assert play_operator(v, 0.5, 0.8)[0] == 0.8      # inside the band: kept
    assert play_operator(v, 0.0, 7.0)[0] == 1.0      # r = 0: identity


@given(v=signals(), data=st.data())
def test_play_bank_equals_stacked_operators(v, data):
    n = data.draw(st.integers(1, 6))
    r = np.array(data.draw(st.lists(_floats(0.0, 5.0), min_size=n, max_size=n)))
    p0 = np.array(data.draw(st.lists(_floats(-20, 20), min_size=n, max_size=n)))
    p0_before = p0.copy()
    out = play_bank(v, r, p0)
    assert out.shape == (v.size, n)
    stacked = np.column_stack([play_operator(v, r[i], p0[i]) for i in range(n)])
    np.testing.assert_array_equal(out, stacked)
    np.testing.assert_array_equal(p0, p0_before)  # initial states not mutated


@given(v=signals(), r=st.lists(_floats(0.01, 5.0), max_size=4), p0=_floats(-20, 20))
def test_play_bank_zero_threshold_is_identity(v, r, p0):
    rr = np.array([0.0] + r)
    out = play_bank(v, rr, np.full(rr.size, p0))
    np.testing.assert_array_equal(out[:, 0], v)


# ---------------------------------------------------------------- model: structure
@given(model=models(), v0=_floats(-10, 10), history=st.sampled_from(INITIAL_HISTORIES))
def test_initial_state_consistent(model, v0, history):
    r = model.thresholds
    s = model.initial_state(v0, history)
    assert s.shape == (state_size(model.pack()),)
    assert consistent(s, v0, r)
    assert s[r.size] == v0 and s[r.size + 1] == 0.0
    # consistency means the first sample at v0 moves no operator
    s2 = s.copy()
    hyst_step(model.pack(), s2, v0, DT)
    np.testing.assert_array_equal(s2[: r.size], s[: r.size])


@given(model=models(kind="classical"), v0=_floats(-10, 10))
def test_initial_state_histories_mean_what_they_say(model, v0):
    r = model.thresholds
    span = 2 * r[-1] + 25.0
    up = np.linspace(v0 - span, v0, 50)
    down = np.linspace(v0 + span, v0, 50)
    virgin = np.linspace(0.0, v0, 50)
    rising = play_bank(up, r, np.full(r.size, up[0]))[-1]
    falling = play_bank(down, r, np.full(r.size, down[0]))[-1]
    from_zero = play_bank(virgin, r, np.zeros(r.size))[-1]
    np.testing.assert_allclose(model.initial_state(v0, "rising")[: r.size], rising, atol=1e-12)
    np.testing.assert_allclose(model.initial_state(v0, "falling")[: r.size], falling, atol=1e-12)
    np.testing.assert_allclose(model.initial_state(v0, "virgin")[: r.size], from_zero, atol=1e-12)
    np.testing.assert_array_equal(model.initial_state(v0, "relaxed")[: r.size], np.full(r.size, v0))


def test_kind_property():
    r, w = [0.0, 1.0], [1.0, 0.5]
    assert PrandtlIshlinskii(r, w).kind == "classical"
    assert PrandtlIshlinskii(r, w, deadzone_thresholds=[0.5], deadzone_weights=[0.2]).kind == "asymmetric"
    assert PrandtlIshlinskii(r, w, rate_gain_s_per_V=1e-4, rate_max_V_per_s=RATE_MAX).kind == "rate-dependent"
    assert PrandtlIshlinskii(r, w, deadzone_thresholds=[0.5], deadzone_weights=[0.2],
                             rate_gain_s_per_V=1e-4, rate_max_V_per_s=RATE_MAX).kind == "rate-dependent"


@given(model=models())
def test_dict_round_trip(model):
    d = model.to_dict()
    assert d["kind"] == model.kind
    text = json.dumps(d, allow_nan=False)  # strict JSON
    back = PrandtlIshlinskii.from_dict(json.loads(text))
    assert back == model
    assert back.kind == model.kind
    np.testing.assert_array_equal(back.pack(), model.pack())


def test_dict_round_trip_units_and_inf_rate_max():
    m = PrandtlIshlinskii([0.0, 0.5], [1.0, 0.3], offset=2.0, input_unit="mV", output_unit="nm")
    d = m.to_dict()
    assert d["rate_max_V_per_s"] is None
    back = PrandtlIshlinskii.from_dict(d)
    assert back == m and back.input_unit == "mV" and back.output_unit == "nm"
    assert back.rate_max_V_per_s == float("inf")
    assert m != PrandtlIshlinskii([0.0, 0.5], [1.0, 0.3], offset=2.0)


def test_from_dict_rejects_unknown_key_kind_mismatch_missing_key():
    d = PrandtlIshlinskii([0.0, 0.5], [1.0, 0.3]).to_dict()
    with pytest.raises(ModelError, match="'colour'"):
        PrandtlIshlinskii.from_dict({**d, "colour": "red"})
    with pytest.raises(ModelError, match="kind"):
        PrandtlIshlinskii.from_dict({**d, "kind": "asymmetric"})
    with pytest.raises(ModelError, match="kind"):
        PrandtlIshlinskii.from_dict({**d, "kind": "rate-dependent"})
    d_missing = dict(d)
    del d_missing["weights"]
    with pytest.raises(ModelError, match="'weights'"):
        PrandtlIshlinskii.from_dict(d_missing)
    with pytest.raises(ModelError):
        PrandtlIshlinskii.from_dict([1, 2])
    # a dict without "kind" is fine
    d_nokind = dict(d)
    del d_nokind["kind"]
    assert PrandtlIshlinskii.from_dict(d_nokind) == PrandtlIshlinskii([0.0, 0.5], [1.0, 0.3])


@pytest.mark.parametrize("kw", [
    dict(thresholds=[0.1, 1.0], weights=[1.0, 0.5]),                       # r_0 != 0
    dict(thresholds=[0.0, 1.0, 1.0], weights=[1.0, 0.5, 0.2]),             # not strictly increasing
    dict(thresholds=[0.0, 2.0, 1.0], weights=[1.0, 0.5, 0.2]),             # decreasing
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5, 0.2]),                  # mismatched lengths
    dict(thresholds=[0.0, 1.0], weights=[1.0, float("nan")]),              # NaN weight
    dict(thresholds=[0.0, 1.0], weights=[1.0, float("inf")]),              # inf weight
    dict(thresholds=[], weights=[]),                                        # empty
    dict(thresholds=[[0.0, 1.0]], weights=[[1.0, 0.5]]),                   # 2-D
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5],
         deadzone_thresholds=[0.0, 1.0], deadzone_weights=[0.2]),          # dead-zone lengths
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5],
         deadzone_thresholds=[1.0, 0.0], deadzone_weights=[0.2, 0.1]),     # dead-zone order
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5], rate_gain_s_per_V=1e-4),  # rate_max inf
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5], rate_gain_s_per_V=1e-4,
         rate_max_V_per_s=float("nan")),
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5], rate_gain_s_per_V=float("nan"),
         rate_max_V_per_s=RATE_MAX),
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5], rate_time_constant_s=0.0),
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5], rate_max_V_per_s=-1.0),
    dict(thresholds=[0.0, 1.0], weights=[1.0, 0.5], offset=float("nan")),
], ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()))
def test_invalid_construction_raises_model_error(kw):
    with pytest.raises(ModelError):
        PrandtlIshlinskii(**kw)


def test_bad_history_and_dt_raise_model_error():
    m = PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5])
    with pytest.raises(ModelError, match="history"):
        m.initial_state(0.0, "sideways")
    with pytest.raises(ModelError, match="history"):
        m.evaluate([0.0, 1.0], history="sideways")
    with pytest.raises(ModelError, match="history"):
        m.invert([0.0, 1.0], history="sideways")
    mr = PrandtlIshlinskii([0.0, 1.0], [1.0, 0.5], rate_gain_s_per_V=1e-4, rate_max_V_per_s=RATE_MAX)
    for dt in (None, 0.0, -1e-3, float("nan")):
        with pytest.raises(ModelError, match="dt"):
            mr.evaluate([0.0, 1.0], dt=dt)


def test_error_hierarchy():
    assert issubclass(NotInvertibleError, ModelError)
    assert issubclass(ModelError, PiezoDesignError) and issubclass(ModelError, ValueError)


# ---------------------------------------------------------------- invertibility
@given(model=models(kind="classical"), data=st.data())
def test_non_positive_loading_slope_not_invertible(model, data):
    n = model.n_operators
    bad_idx = data.draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=3, unique=True),
                        label="bad slope indices")
    s = model.loading_slopes().copy()
    for j in bad_idx:
        s[j] = data.draw(_floats(-2.0, 0.0), label=f"bad slope {j}")
    w = np.diff(np.concatenate([[0.0], s]))
    bad = PrandtlIshlinskii(model.thresholds, w, offset=model.offset)
    first = int(np.flatnonzero(bad.loading_slopes() <= 0)[0])
    assert not bad.is_invertible
    with pytest.raises(NotInvertibleError, match=rf"\bs_{first}\b"):
        bad.check_invertible()
    with pytest.raises(NotInvertibleError, match=rf"\bs_{first}\b"):
        bad.invert(np.linspace(-1.0, 1.0, 5))
    bad.evaluate(np.linspace(-1.0, 1.0, 5))  # the forward model still works


@given(model=models(kind="asymmetric"), data=st.data())
def test_non_positive_deadzone_slope_not_invertible(model, data):
    m = model.deadzone_weights.size
    bad_idx = data.draw(st.lists(st.integers(0, m - 1), min_size=1, max_size=2, unique=True),
                        label="bad dead-zone slope indices")
    gs = model.deadzone_slopes().copy()
    for k in bad_idx:
        gs[k] = data.draw(_floats(-2.0, 0.0), label=f"bad slope {k}")
    g = np.diff(np.concatenate([[1.0], gs]))
    bad = PrandtlIshlinskii(model.thresholds, model.weights,
                            deadzone_thresholds=model.deadzone_thresholds, deadzone_weights=g)
    first = int(np.flatnonzero(bad.deadzone_slopes() <= 0)[0])
    with pytest.raises(NotInvertibleError, match=rf"dead-zone slope .*g_{first}\b"):
        bad.check_invertible()
    with pytest.raises(NotInvertibleError, match=rf"g_{first}\b"):
        bad.invert(np.linspace(-1.0, 1.0, 5))


def test_rate_dependent_slope_checked_at_rate_max():
    # slopes s = (0.5, 1, 2) at rate 0; at rate_max (f = 3) s'_i = f s_i - (f - 1) s_2,
    # so s'_0 = 1.5 - 4 < 0
    m = PrandtlIshlinskii([0.0, 1.0, 2.0], [0.5, 0.5, 1.0], rate_gain_s_per_V=1e-3,
                          rate_max_V_per_s=2000.0)
    assert np.all(m.loading_slopes(0.0) > 0)
    np.testing.assert_allclose(m.loading_slopes(2000.0), [-2.5, -1.0, 2.0])
    with pytest.raises(NotInvertibleError, match=r"s_0\b.*2000"):
        m.check_invertible()
    # zero slope counts as not invertible
    z = PrandtlIshlinskii([0.0, 1.0, 2.0], [1.0, 0.5, -1.5])
    with pytest.raises(NotInvertibleError, match=r"s_2\b"):
        z.check_invertible()
    with pytest.raises(NotInvertibleError, match=r"s_0\b"):
        PrandtlIshlinskii([0.0, 1.0], [0.0, 1.0]).check_invertible()
    dz = PrandtlIshlinskii([0.0], [1.0], deadzone_thresholds=[0.0, 1.0], deadzone_weights=[0.5, -1.5])
    with pytest.raises(NotInvertibleError, match=r"g_1\b"):
        dz.check_invertible()


def test_invert_checks_before_computing(monkeypatch):
    def boom(*args, **kwargs):
        raise AssertionError("computed something before checking invertibility")

    monkeypatch.setattr(hmod, "hyst_invert", boom)
    monkeypatch.setattr(hmod, "hyst_inverse_step", boom)
    monkeypatch.setattr(PrandtlIshlinskii, "pack", boom)
    monkeypatch.setattr(PrandtlIshlinskii, "initial_state", boom)
    bad = PrandtlIshlinskii([0.0, 1.0], [1.0, -2.0])
    state = np.zeros(state_size([2]))
    before = state.copy()
    with pytest.raises(NotInvertibleError, match=r"s_1\b"):
        bad.invert(np.array([0.0, 1.0]), state=state)
    with pytest.raises(NotInvertibleError):
        bad.invert(np.array([0.0, 1.0]))
    np.testing.assert_array_equal(state, before)


# ---------------------------------------------------------------- loading curve
@given(model=st.sampled_from(["classical", "asymmetric"]).flatmap(lambda k: models(kind=k)),
       v0=_floats(-10, 10), length=_floats(0.5, 20.0), n=st.integers(10, 200))
def test_loading_curve_monotone(model, v0, length, n):
    up = np.linspace(v0, v0 + length, n)
    y = model.evaluate(up, history="relaxed")
    assert np.all(np.diff(y) > 0)
    down = np.linspace(v0, v0 - length, n)
    assert np.all(np.diff(model.evaluate(down, history="relaxed")) < 0)


@given(model=models(kind="classical"), v0=_floats(-10, 10), length=_floats(0.5, 20.0))
def test_loading_curve_slopes_match_loading_slopes(model, v0, length):
    """From the relaxed state the rising output is piecewise linear with slopes s_i on
    [v0 + r_i, v0 + r_{i+1}]."""
    v = np.linspace(v0, v0 + length, 101)
    y = model.evaluate(v)
    s, r = model.loading_slopes(), model.thresholds
    dv = v - v0
    expected = model.offset + s[-1] * v0 + np.sum(
        model.weights[None, :] * np.maximum(dv[:, None] - r[None, :], 0.0), axis=1)
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-10 * scale_of(y))
    # and on each linear piece the slope is s_i
    k_seg = np.searchsorted(r, dv[:-1], side="right") - 1
    inside = np.searchsorted(r, dv[1:], side="left") - 1 == k_seg
    slopes = np.diff(y) / np.diff(v)
    np.testing.assert_allclose(slopes[inside], s[k_seg[inside]], rtol=1e-7, atol=1e-9)


@given(model=models(kind="rate-dependent", nonnegative_weights=True),
       rate=_floats(1.0, 5000.0), n=st.integers(10, 200))
def test_rate_dependent_loading_curve_monotone_from_rest(model, rate, n):
    """Relaxed at 0, then a constant-rate ramp: the filtered rate (and so the weights)
    only grows and every play output is >= 0, so the output rises monotonically."""
    up = np.arange(n) * rate * DT
    y = model.evaluate(up, dt=DT, history="relaxed")
    assert np.all(np.diff(y) > 0)
    assert np.all(np.diff(model.evaluate(-up, dt=DT, history="relaxed")) < 0)


@given(model=models(kind="rate-dependent"), v0=_floats(-10, 10), rate=_floats(1.0, 5000.0),
       n=st.integers(10, 200))
def test_rate_dependent_loading_curve_monotone_steady_rate(model, v0, rate, n):
    """Relaxed play operators at v0 with the rate filter already settled at the ramp
    rate: a constant factor, so the loading curve is monotone for signed weights too."""
    up = v0 + np.arange(n) * rate * DT
    state = model.initial_state(v0)
    state[-1] = rate
    assert np.all(np.diff(model.evaluate(up, dt=DT, state=state)) > 0)


# The forward and inverse kernels against the definitions: tests/test_references.py.


@given(model=models(kind="rate-dependent"), amp=_floats(0.5, 10.0))
def test_rate_dependent_loop_point_symmetric_without_deadzones(model, amp):
    """The rate enters through |rho|, so a symmetric drive still gives a symmetric loop."""
    model = PrandtlIshlinskii(model.thresholds, model.weights, offset=model.offset,
                              rate_gain_s_per_V=model.rate_gain_s_per_V,
                              rate_max_V_per_s=model.rate_max_V_per_s,
                              rate_time_constant_s=model.rate_time_constant_s)
    k = np.arange(1200)
    v = amp * np.sin(2 * np.pi * k / 200)   # 5 Hz at dt = 1 ms
    y = model.evaluate(v, dt=DT)
    a, b = y[800:1000], y[900:1100]  # long after the filter transient
    np.testing.assert_allclose(a + b, 2 * model.offset, atol=1e-6 * scale_of(y))


def test_rate_dependence_present_only_with_gain():
    r, w = [0.0, 0.5, 1.0], [0.5, 0.3, 0.2]
    t = np.arange(400) * DT
    v = 5 * np.sin(2 * np.pi * 10 * t)
    m0 = PrandtlIshlinskii(r, w)
    np.testing.assert_array_equal(m0.evaluate(v, dt=DT), m0.evaluate(v, dt=DT / 10))
    ma = PrandtlIshlinskii(r, w, rate_gain_s_per_V=2e-4, rate_max_V_per_s=RATE_MAX,
                           rate_time_constant_s=1e-2)
    fast, slow = ma.evaluate(v, dt=DT), ma.evaluate(v, dt=DT * 10)
    assert np.max(np.abs(fast - slow)) > 1e-3
    # slower drive -> closer to the rate-independent model
    assert np.max(np.abs(slow - m0.evaluate(v))) < np.max(np.abs(fast - m0.evaluate(v)))


# ---------------------------------------------------------------- inverse
@given(model=models(), v=signals(), history=st.sampled_from(INITIAL_HISTORIES))
def test_inverse_of_forward_is_identity(model, v, history):
    s0 = model.initial_state(v[0], history)
    s0_copy = s0.copy()
    y = model.evaluate(v, dt=DT, state=s0)
    np.testing.assert_array_equal(s0, s0_copy)  # evaluate copies the state
    v_back = model.invert(y, dt=DT, state=s0)
    np.testing.assert_array_equal(s0, s0_copy)
    np.testing.assert_allclose(v_back, v, rtol=0, atol=1e-9 * scale_of(v))


@given(model=models(), y=signals(lo=-30.0, hi=30.0), v0=_floats(-10, 10),
       history=st.sampled_from(INITIAL_HISTORIES))
def test_forward_of_inverse_is_identity(model, y, v0, history):
    s0 = model.initial_state(v0, history)
    v = model.invert(y, dt=DT, state=s0)
    y_back = model.evaluate(v, dt=DT, state=s0)
    np.testing.assert_allclose(y_back, y, rtol=0, atol=1e-9 * scale_of(y))


@given(model=models(), y=signals(lo=-30.0, hi=30.0))
def test_invert_default_state_virgin_round_trip(model, y):
    v = model.invert(y, dt=DT, history="virgin")
    np.testing.assert_allclose(model.evaluate(v, dt=DT, history="virgin"), y,
                               rtol=0, atol=1e-9 * scale_of(y))


def test_invert_default_start_is_input_whose_relaxed_output_is_y0():
    m = PrandtlIshlinskii([0.0, 1.0, 2.0, 3.0], [0.5, 0.3, 0.2, 0.1])
    y = np.array([3.0, 3.1, 3.2, 2.0])
    v = m.invert(y)
    # relaxed output of the first inverse sample is y[0] ...
    assert m.evaluate(v[:1])[0] == pytest.approx(y[0], abs=1e-12)  # got 2.2125
    # ... and so the default forward model reproduces y
    np.testing.assert_allclose(m.evaluate(v), y, atol=1e-12)


def test_invert_v0_argument_sets_start_state():
    m = PrandtlIshlinskii([0.0, 1.0, 2.0], [0.5, 0.3, 0.2], deadzone_thresholds=[1.0],
                          deadzone_weights=[0.5], offset=1.0)
    y = np.array([2.0, 2.5, 1.0, 3.0])
    v = m.invert(y, v0=0.7, history="rising")
    s0 = m.initial_state(0.7, "rising")
    np.testing.assert_array_equal(v, m.invert(y, state=s0))
    np.testing.assert_allclose(m.evaluate(v, state=s0), y, atol=1e-12)


# ---------------------------------------------------------------- kernels
@given(model=models(), y=signals(lo=-30.0, hi=30.0), v0=_floats(-10, 10))
def test_inverse_step_leaves_forward_state(model, y, v0):
    """After each inverse step the state is the one the forward step would leave."""
    hp = model.pack()
    s_inv = model.initial_state(v0)
    s_fwd = s_inv.copy()
    for yk in y:
        vk = hyst_inverse_step(hp, s_inv, yk, DT)
        yk_back = hyst_step(hp, s_fwd, vk, DT)
        assert abs(yk_back - yk) <= 1e-9 * scale_of(y)
        np.testing.assert_allclose(s_inv, s_fwd, rtol=0, atol=1e-9 * scale_of(y))
        s_fwd[:] = s_inv  # keep them in lock-step (no drift across samples)


# ---------------------------------------------------------------- model-level memory & rate independence
@given(model=models(), case=excursion_case(), history=st.sampled_from(INITIAL_HISTORIES))
def test_model_return_point_memory(model, case, history):
    assume(model.kind != "rate-dependent")
    with_loop, without, nc = case
    y1 = model.evaluate(with_loop, history=history)
    y2 = model.evaluate(without, history=history)
    np.testing.assert_array_equal(y1[-nc:], y2[-nc:])


@given(model=models(), v=signals(max_size=40), data=st.data())
def test_model_rate_independent_without_gain(model, v, data):
    assume(model.kind != "rate-dependent")
    reps = np.array(data.draw(st.lists(st.integers(1, 3), min_size=v.size, max_size=v.size)))
    fine = np.repeat(v, reps)
    idx = np.cumsum(reps) - 1
    y = model.evaluate(v)
    np.testing.assert_array_equal(model.evaluate(fine)[idx], y)


# ---------------------------------------------------------------- asymmetry
def _loop_asymmetry(model, amp, n_per=200, periods=3):
    """Spread of y(k) + y(k + T/2) over the steady loop: 0 for a point-symmetric loop."""
    k = np.arange(periods * n_per)
    v = amp * np.sin(2 * np.pi * k / n_per)
    y = model.evaluate(v, history="relaxed")
    a, b = y[n_per:2 * n_per], y[n_per + n_per // 2: 2 * n_per + n_per // 2]
    return np.ptp(a + b), a + b, y


@given(model=models(kind="classical"), amp=_floats(0.5, 10.0))
def test_classical_loop_point_symmetric(model, amp):
    spread, total, y = _loop_asymmetry(model, amp)
    assert spread <= 1e-9 * scale_of(y)
    np.testing.assert_allclose(total, 2 * model.offset, atol=1e-9 * scale_of(y))


@given(model=models(kind="classical"), amp=_floats(0.5, 10.0), frac=_floats(-0.8, 0.8),
       g=st.one_of(_floats(0.1, 2.0), _floats(-0.9, -0.1)))
def test_deadzone_loop_not_point_symmetric(model, amp, frac, g):
    k = np.arange(600)
    z = model.evaluate(amp * np.sin(2 * np.pi * k / 200)) - model.offset
    z_max = np.max(np.abs(z[200:]))
    d = frac * z_max
    asym = PrandtlIshlinskii(model.thresholds, model.weights, deadzone_thresholds=[d],
                             deadzone_weights=[g], offset=model.offset)
    assert asym.kind == "asymmetric"
    spread, _, y = _loop_asymmetry(asym, amp)
    assert spread > 0.25 * abs(g) * (z_max - abs(d))
    # the branches differ: the rising and falling half-loops are not mirror images
    sym_spread, _, _ = _loop_asymmetry(model, amp)
    assert spread > 1e3 * sym_spread + 1e-6


def test_asymmetric_plain_example():
    r, w = [0.0, 1.0, 2.0], [0.6, 0.3, 0.2]
    classical = PrandtlIshlinskii(r, w)
    asym = PrandtlIshlinskii(r, w, deadzone_thresholds=[0.5, 2.0], deadzone_weights=[0.4, 0.3])
    assert _loop_asymmetry(classical, 4.0)[0] < 1e-12
    assert _loop_asymmetry(asym, 4.0)[0] > 0.5
    # the asymmetric output is the dead-zone map of the classical one
    v = 4.0 * np.sin(np.linspace(0, 6 * np.pi, 300))
    z = classical.evaluate(v)
    expected = z + 0.4 * np.maximum(z - 0.5, 0) + 0.3 * np.maximum(z - 2.0, 0)
    np.testing.assert_allclose(asym.evaluate(v), expected, atol=1e-12)

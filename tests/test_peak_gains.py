"""The certificate's impulse responses and peak gains (l1 norms), run by a compiled filter,
against closed forms and python-control's own simulation."""

import control
import numpy as np
import pytest

from piezodesign.controllers.certificate import _filter, _l1


def test_l1_of_a_first_order_lag_is_its_closed_form():
    p, dt = 0.97, 1e-4
    sys = control.tf([1.0], [1.0, -p], dt)             # h_k = p^(k-1), k >= 1
    assert _l1(sys, dt, 5000) == pytest.approx(1.0 / (1.0 - p), rel=1e-12)
    sys = control.tf([1.0], [1.0, p], dt)              # alternating signs: the same l1, not the DC gain
    assert _l1(sys, dt, 5000) == pytest.approx(1.0 / (1.0 - p), rel=1e-12)


def test_responses_match_python_control_on_a_sampled_resonance():
    dt = 1e-4
    plant = control.sample_system(control.tf([(2 * np.pi * 800) ** 2], [1, 2 * 0.02 * 2 * np.pi * 800,
                                                                         (2 * np.pi * 800) ** 2]), dt)
    loop = control.feedback(0.3 * plant * control.tf([1, 0], [1, -1], dt), 1)
    n = 3000
    for u in (np.r_[1.0, np.zeros(n - 1)], np.ones(n)):
        ref = np.asarray(control.forced_response(loop, T=np.arange(n) * dt, U=u).outputs).ravel()
        np.testing.assert_allclose(_filter(loop, u), ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_an_improper_system_is_refused():
    with pytest.raises(ValueError, match="improper"):
        _filter(control.tf([1.0, 0.0, 0.0], [1.0, 0.5], 1e-4), np.ones(3))

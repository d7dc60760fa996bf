"""A sub-network's evaluations along a record: its output (the compiled ``SubNetwork.output``) is
the activation matrix times the weights, with the step's activation cutoff, and its coverage gap
is the distance to the nearest centre."""

import numpy as np
import pytest

from piezodesign.controllers.rbf import SubNetwork


@pytest.mark.parametrize("width_per_spacing", [0.5, 2.0, 6.0])
def test_output_is_the_activations_times_the_weights(width_per_spacing):
    net = SubNetwork.covering(-50.0, 350.0, 120, width_per_spacing)
    rng = np.random.default_rng(3)
    w = rng.standard_normal(121)
    z = rng.uniform(-120.0, 420.0, 5000)                   # inside and well outside the centres
    dense = net.activations(z) @ w
    # the cutoff drops terms below exp(-40) = 4e-18 of a weight: far below round-off here
    np.testing.assert_allclose(net.output(z, w), dense, rtol=0, atol=1e-13 * np.abs(w).sum())
    np.testing.assert_allclose(net.output(z, w, bias=False), dense - w[0], rtol=0, atol=1e-13 * np.abs(w).sum())
    assert net.output(np.array([1e6]), w)[0] == w[0]      # far from every centre: the bias alone


def test_output_refuses_weights_of_the_wrong_size():
    net = SubNetwork.covering(0.0, 1.0, 10, 2.0)
    with pytest.raises(ValueError, match="10 centres and a bias"):
        net.output([0.5], np.zeros(10))


def test_coverage_gap_is_the_largest_distance_to_the_nearest_centre():
    rng = np.random.default_rng(5)
    for net in (SubNetwork.covering(0.0, 400.0, 120, 2.0), SubNetwork.covering(-5.0, 5.0, 3, 1.0)):
        z = np.r_[rng.uniform(-100.0, 500.0, 3000), net.centres, -1e3, 1e3]
        brute = np.max(np.min(np.abs(z[:, None] - net.centres[None, :]), axis=1)) / net.width
        assert net.coverage_gap(z) == brute
        inside = rng.uniform(*net.interval, 500)            # between centres: at most half a spacing
        spacing = np.diff(net.centres).max()
        assert net.coverage_gap(inside) <= 0.5 * spacing / net.width + 1e-12

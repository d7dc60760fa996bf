"""Figures and page helpers of piezodesign.plotting, on synthetic results (no simulation)."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from piezodesign import plotting
from piezodesign.errors import ConfigError
from piezodesign.stage.simulate import SimulationResult

UM = "\u00b5m"


def _result(n=20_000, dt=1e-4, controlled=(True, True), burst_at=None):
    """A two-axis run: a sine reference, a small error, optionally a burst in X."""
    t = np.arange(n) * dt
    ref = np.zeros((n, 2, 3))
    ref[:, 0, 0] = 40 + 30 * np.sin(t)
    ref[:, 1, 0] = 40 + 30 * np.cos(t)
    err = 0.01 * np.sin(2 * np.pi * 50 * t)[:, None] * np.ones((1, 2))
    if burst_at is not None:
        err[burst_at, 0] = 5.0
    x = ref[:, :, 0] + err
    v = np.stack([10 + 0.1 * ref[:, 0, 0], 10 + 0.1 * ref[:, 1, 0]], axis=1)
    return SimulationResult(t, x, x.copy(), ref, v, v.copy(), np.zeros((n, 1)), ("none",), controlled,
                            reference="synthetic", controller="test")


def _labelled(fig):
    axes = fig.get_axes()
    assert axes
    for ax in axes:
        assert ax.get_ylabel(), "every axes has a y label"
    return axes


# ---------------------------------------------------------------- thinning
def test_thin_indices_keep_extremes_first_and_last_in_order():
    rng = np.random.default_rng(0)
    y = rng.standard_normal(100_003)
    y[54_321] = 50.0                      # a one-sample spike must survive the thinning
    y[777] = -40.0
    k = plotting.thin_indices(y, 1000)
    assert k[0] == 0 and k[-1] == y.size - 1
    assert np.all(np.diff(k) > 0)
    assert k.size <= 1000 + 4
    assert 54_321 in k and 777 in k
    assert np.max(y[k]) == np.max(y) and np.min(y[k]) == np.min(y)


def test_thin_indices_short_or_none_keeps_everything_and_checks_its_argument():
    y = np.arange(10.0)
    np.testing.assert_array_equal(plotting.thin_indices(y, None), np.arange(10))
    np.testing.assert_array_equal(plotting.thin_indices(y, 100), np.arange(10))
    with pytest.raises(ConfigError, match="max_points"):
        plotting.thin_indices(np.arange(100.0), 2)


# ---------------------------------------------------------------- figures
def test_time_series_figures_label_units_and_keep_a_burst_when_thinned():
    res = _result(burst_at=12_345)
    fig = plotting.fig_tracking(res, 0, max_points=500, settle_s=0.5, title="t")
    top, bottom = _labelled(fig)
    assert UM in top.get_ylabel() and "(s)" in bottom.get_xlabel()
    err_line = bottom.get_lines()[0]
    assert err_line.get_xydata().shape[0] <= 504
    assert np.max(err_line.get_ydata()) == pytest.approx(5.0)          # the burst is drawn
    assert any("not measured" in t.get_text() for t in bottom.get_legend().get_texts())
    for f, labels in (
            (plotting.fig_voltage(res, max_points=500, v_range_V=(-20, 120)),
             [("", "X voltage (V)"), ("time (s)", "Y voltage (V)")]),
            (plotting.fig_errors(res, (0, 1), max_points=500, settle_s=0.5),
             [("", f"X tracking error ({UM})"), ("time (s)", f"Y tracking error ({UM})")]),
            (plotting.fig_error_overlay([res, res], 0, labels=["a", "b"], max_points=500),
             [("time (s)", f"X tracking error ({UM})")]),
            (plotting.fig_planar(res, max_points=500), [(f"X ({UM})", f"Y ({UM})")])):
        # units on every axis; the time label on the bottom one only (shared x)
        assert [(ax.get_xlabel(), ax.get_ylabel()) for ax in _labelled(f)] == labels
    # the unthinned default keeps every sample (the earlier behaviour)
    assert plotting.fig_tracking(res).axes[1].get_lines()[0].get_xydata().shape[0] == res.t_s.size
    with pytest.raises(ConfigError, match="one label per result"):
        plotting.fig_error_overlay([res], 0, labels=["a", "b"])


def test_identification_figures():
    t = np.arange(0, 10, 1e-3)
    v = 50 + 50 * np.sin(t)
    y = 3 * v + np.sin(3 * t)
    fig = plotting.fig_identification_input(t, v, 6.0, max_points=400)
    ax = _labelled(fig)[0]
    assert "(V)" in ax.get_ylabel() and "(s)" in ax.get_xlabel()
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["training", "holdout (not fitted)"]
    fig = plotting.fig_hysteresis_fit(t, v, y, 3 * v, 6.0, max_points=400, title="fit")
    loop, res = _labelled(fig)
    assert "(V)" in loop.get_xlabel() and UM in loop.get_ylabel() and UM in res.get_ylabel()
    np.testing.assert_allclose(np.concatenate([ln.get_ydata() for ln in res.get_lines()[:2]]).max(),
                               1.0, atol=1e-3)                            # model minus data
    with pytest.raises(ConfigError, match="one shape"):
        plotting.fig_hysteresis_fit(t, v, y[:-1], 3 * v)


def test_comparison_bars_with_a_missing_entry():
    vals = {"A": {"task1 X": 0.2, "task2 X": 0.3}, "B": {"task1 X": 40.0}}
    fig = plotting.fig_comparison(vals)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and UM in ax.get_ylabel()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["task1 X", "task2 X"]
    assert len(ax.patches) == 4                                          # one NaN bar for the gap
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["A", "B"]


def test_figures_draw_into_a_given_subfigure():
    page = Figure(figsize=(8.27, 11.69), layout="constrained")
    top, bottom = page.subfigures(2, 1)
    fig = plotting.fig_tracking(_result(), 0, target=top, max_points=300)
    assert fig is top and len(top.axes) == 2 and all(ax.figure is top for ax in top.axes)
    plotting.fig_errors(_result(), (0, 1), target=bottom, max_points=300)
    assert len(bottom.axes) == 2
    page.draw_without_rendering()


# ---------------------------------------------------------------- page helpers
def test_draw_table_and_text_move_down_the_page():
    fig = Figure(figsize=(8.27, 4.0))
    ax = fig.add_axes([0.05, 0.0, 0.9, 1.0])
    ax.set_axis_off()
    y = plotting.draw_text(ax, 0.98, "a paragraph " * 30, height_in=4.0, width_chars=60)
    assert 0.0 < y < 0.98
    y2 = plotting.draw_table(ax, y, ["name", "value"], [["a", "1.5"], ["b", "2"]], height_in=4.0,
                             width_in=7.4, highlight=[False, True])
    assert y2 < y
    cells = ax.tables[0].get_celld()
    assert cells[0, 0].get_text().get_text() == "name" and cells[2, 1].get_text().get_text() == "2"
    shades = [pt for pt in ax.patches if pt.get_gid() == "table-shade"]
    assert len(shades) == 2                                              # the header and the highlighted row
    assert shades[1].get_y() == pytest.approx(y - 3 * shades[1].get_height())
    with pytest.raises(ConfigError, match="2 cells"):
        plotting.draw_table(ax, y2, ["a", "b"], [["only one"]], height_in=4.0, width_in=7.4)
    fig.draw_without_rendering()


def test_a_table_wider_than_the_page_breaks_its_headers_then_shrinks_its_font_so_no_cell_overflows():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    columns = ["task", "axis", "|e| bound (um)", "measured (um)", "ratio", "samples judged",
               "|P| est. / obs. (um)", "delta_eps est. / obs. (um)", "holds"]
    row = ["sine_y_driven", "X", "0.315", "0.207", "1.52", "125664", "25.7 / 7.5", "0.567 / 0.0801", "yes"]
    for width_in, shrunk in ((7.4, False), (5.0, True)):       # two-line headers fit; on a narrower page they do not
        fig = Figure(figsize=(width_in / 0.9, 4.0))
        FigureCanvasAgg(fig)
        ax = fig.add_axes([0.05, 0.0, 0.9, 1.0])
        ax.set_axis_off()
        y = plotting.draw_table(ax, 0.9, columns, [row, row], height_in=4.0, width_in=width_in)
        fig.canvas.draw()                                               # the cells place their text when drawn
        renderer = fig.canvas.get_renderer()
        cells = ax.tables[0].get_celld()
        assert "\n" in cells[0, 7].get_text().get_text() and "\n" not in cells[0, 0].get_text().get_text()
        assert (cells[0, 0].get_text().get_fontsize() < 8.0) is shrunk
        for (r, c), cell in cells.items():
            box, text = cell.get_window_extent(renderer), cell.get_text().get_window_extent(renderer)
            assert box.x0 - 0.5 <= text.x0 and text.x1 <= box.x1 + 0.5, (width_in, r, c, cell.get_text().get_text())
            assert box.y0 - 0.5 <= text.y0 and text.y1 <= box.y1 + 0.5, (width_in, r, c, cell.get_text().get_text())
        shades = [pt for pt in ax.patches if pt.get_gid() == "table-shade"]
        assert shades[0].get_height() > cells[1, 0].get_height()           # the header row is taller
        assert y == pytest.approx(0.9 - shades[0].get_height() - 2 * cells[1, 0].get_height())


def test_no_pyplot_state_is_created():
    import matplotlib.pyplot as plt
    before = plt.get_fignums()
    plotting.fig_comparison({"A": {"x": 1.0}})
    plotting.fig_errors(_result(n=100), (0,))
    assert plt.get_fignums() == before

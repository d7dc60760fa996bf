"""The kernels' parameter and state layouts: declared once, shared by packers, kernels and loader.

* every layout packs by name and reads back by name to the same values, and its fields
  tile the array in order;
* the real packers (the model, the controllers) write what the layout says, and the
  kernels read the slots the packers wrote;
* a controller saved as an artefact and loaded back has identical arrays and runs
  identically, bit for bit;
* every compiled kernel lives in ``piezodesign/kernels/``, and the kernels import nothing
  above :mod:`piezodesign.errors` and index their parameter arrays only by name.
"""

import ast
import re
from pathlib import Path

import numpy as np
import pytest

import piezodesign
import piezodesign.kernels as kernels_package
from piezodesign.controllers.base import InverseFeedforward
from piezodesign.controllers.pid import PID, PIDGains, discrete_coefficients
from piezodesign.controllers.rbf import SubNetwork
from piezodesign.controllers.resonance import ResonanceFilter
from piezodesign.controllers.smc import SMCGains, SlidingModeController
from piezodesign.errors import ModelError
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.io.artefacts import load_controller, save_controller
from piezodesign.kernels import layout as lay
from piezodesign.kernels.controller import hysteresis_views
from piezodesign.kernels.hysteresis import hyst_step, state_size
from piezodesign.kernels.pid import pid_step
from piezodesign.kernels.smc import smc_step
from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle, simulate, step_reference

PACKAGE = Path(piezodesign.__file__).resolve().parent
KERNELS = PACKAGE / "kernels"
L = (5, 8, 4, 6)  # Gaussians of the sub-networks m, c, k, co in these tests (a count each)

LAYOUTS = {
    "hysteresis": lambda: lay.hysteresis_layouts(4, 2).params,
    "hysteresis, no dead zone": lambda: lay.hysteresis_layouts(3, 0).params,
    "hysteresis state": lambda: lay.hysteresis_layouts(4, 2).state,
    "controller": lambda: lay.controller_layouts((20, 26), (6, 8), (7, 5)).params,
    "controller state": lambda: lay.controller_layouts((20, 26), (6, 8), (7, 5)).state,
    "smc": lambda: lay.smc_layouts(L).params,
    "smc axis": lambda: lay.smc_layouts(L).axis,
    "smc state": lambda: lay.smc_layouts(L).state,
    "smc axis state": lambda: lay.smc_layouts(L).axis_state,
    "pid": lambda: lay.pid_layouts((6, 8)).params,
    "pid axis": lambda: lay.pid_layouts((6, 8)).axis,
    "pid state": lambda: lay.pid_layouts((6, 8)).state,
    "pid axis state": lambda: lay.pid_layouts((6, 8)).axis_state,
}


def _counting_values(layout):
    """A value per field such that the packed array, if the fields tile it in order, is 0, 1, 2, ..."""
    values, k = {}, 0
    for name, _, n in layout.fields:
        if n is None:
            values[name] = float(k)
            k += 1
        else:
            values[name] = np.arange(k, k + n, dtype=float)
            k += n
    return values, k


# ---------------------------------------------------------------- each layout on its own
@pytest.mark.parametrize("which", sorted(LAYOUTS))
def test_pack_then_unpack_by_name_gives_the_inputs(which):
    layout = LAYOUTS[which]()
    values, total = _counting_values(layout)
    a = layout.pack(**values)
    assert layout.size == total
    np.testing.assert_array_equal(a, np.arange(total, dtype=float))  # tiled in order, no gap, no overlap
    back = layout.unpack(a)
    assert list(back) == list(values)
    for name, v in values.items():
        np.testing.assert_array_equal(back[name], v)
        np.testing.assert_array_equal(a[layout.slot(name)], v)


def test_a_layout_refuses_missing_unknown_and_misshapen_fields():
    layout = lay.pid_layouts((6, 8)).axis
    good = dict(kp=1.0, kiT=2.0, a=3.0, b=4.0, c1=0.0, c2=0.0, filter=[1.0, 0.0, 0.0, 0.0, 0.0],
                coupling_filter=[1.0, 0.0, 0.0, 0.0, 0.0], damping=[0.0] * 5)
    with pytest.raises(ModelError, match="missing field 'b'"):
        layout.pack(**{k: v for k, v in good.items() if k != "b"})
    with pytest.raises(ModelError, match="unknown field 'kd'"):
        layout.pack(**good, kd=1.0)
    with pytest.raises(ModelError, match="'filter' needs 5 values, got 4"):
        layout.pack(**{**good, "filter": [1.0, 0.0, 0.0, 0.0]})
    with pytest.raises(ModelError, match="'axis_x' needs 21 values, got 3"):
        lay.pid_layouts((6, 8)).params.pack(v_min_V=0, v_max_V=1, anti_windup=1, dv_max_V=1, travel_um=1,
                                            axis_x=[1, 2, 3], axis_y=list(range(21)))
    with pytest.raises(ModelError, match="expected 21 values"):
        layout.unpack(np.zeros(5))
    with pytest.raises(ModelError, match="starts at 2, expected 1"):
        lay.Layout("broken", [("a", 0, None), ("b", 2, None)])


def test_the_smc_scalars_are_every_scalar_slot_before_the_gains():
    assert sorted(lay.SMC_SCALARS.values()) == list(range(lay.SMC_K))


# ---------------------------------------------------------------- the packers and the kernels
def _asymmetric_model():
    return PrandtlIshlinskii([0.0, 10.0, 30.0, 60.0], [0.5, 0.2, 0.1, 0.05],
                             deadzone_thresholds=[20.0, 50.0], deadzone_weights=[0.1, -0.05],
                             offset=1.5, rate_gain_s_per_V=1e-3, rate_max_V_per_s=500.0,
                             rate_time_constant_s=2e-3)


def test_the_model_packs_what_the_layout_names():
    m = _asymmetric_model()
    got = lay.hysteresis_layouts(4, 2).params.unpack(m.pack())
    assert (got["n_operators"], got["n_deadzones"]) == (4.0, 2.0)
    assert (got["offset"], got["rate_gain_s_per_V"], got["rate_max_V_per_s"], got["rate_time_constant_s"]) \
        == (1.5, 1e-3, 500.0, 2e-3)
    np.testing.assert_array_equal(got["thresholds"], m.thresholds)
    np.testing.assert_array_equal(got["weights"], m.weights)
    np.testing.assert_array_equal(got["deadzone_thresholds"], m.deadzone_thresholds)
    np.testing.assert_array_equal(got["deadzone_weights"], m.deadzone_weights)
    # the inverse dead zone: thresholds are the forward outputs at d_k (before the offset)
    np.testing.assert_allclose(got["inverse_deadzone_thresholds"], [20.0, 50.0 + 0.1 * 30.0])
    np.testing.assert_allclose(got["inverse_deadzone_weights"], [1 / 1.1 - 1, 1 / 1.05 - 1 / 1.1])
    st = lay.hysteresis_layouts(4, 2).state.unpack(m.initial_state(7.0, "rising"))
    np.testing.assert_array_equal(st["play"], 7.0 - m.thresholds)
    assert (st["last_input_V"], st["input_rate_V_per_s"]) == (7.0, 0.0)
    assert state_size(m.pack()) == lay.hysteresis_layouts(4, 2).state.size


def test_the_forward_kernel_reads_the_offset_and_weights_where_the_layout_put_them():
    m = PrandtlIshlinskii([0.0, 1.0], [2.0, 0.5])
    layout = lay.hysteresis_layouts(2, 0).params
    fields = layout.unpack(m.pack())
    fields.update(offset=10.0, weights=[3.0, 0.0])
    hp = layout.pack(**fields)
    y = hyst_step(hp, m.initial_state(4.0), 4.0, 1e-3)
    assert y == 10.0 + 3.0 * 4.0   # relaxed state: every operator at the input


def _models():
    return tuple(ax.hysteresis for ax in p615_like().axes)


def _nets():
    return (SubNetwork.covering(-2e4, 2e4, L[0]), SubNetwork.covering(-400.0, 400.0, L[1]),
            SubNetwork.covering(0.0, 100.0, L[2]), SubNetwork.covering(0.0, 100.0, L[3]))


def _smc(rng):
    g = SMCGains(lambda_per_s=300.0, eta1_s=2e-4, eta2_um=0.05, K=(1e-7, 1e-5, 1e-3, 1e-3), nets=_nets(),
                 gamma_bias=0.5, velocity_filter_s=1e-4, sigma_mod_per_s=0.1, w_max_um=50.0,
                 freeze_on_saturation=True, use_model=True, model=(2.5e-7, 3e-5, 1.0, 0.01, 0.002, 100.0))
    gy = g.with_options(lambda_per_s=250.0, reference_inputs=True)
    W = [[rng.normal(0.0, 0.1, n + 1) for n in L] for _ in range(2)]
    return SlidingModeController(_models(), (g, gy), 1e-4, (-20.0, 120.0), "SMC test", initial_weights=W,
                                 reference_weights=[[r + 0.01 for r in axis] for axis in W],
                                 lyapunov_mass_s2=(1e-7, 2e-7))


def _pid():
    gx = PIDGains(kp=0.3, ki=400.0, kd=2e-4, tf_s=5e-5, name="PID_x")
    gy = PIDGains(kp=0.1, ki=900.0, name="PI_y")
    return PID(_models(), 1e-4, (gx, gy), -20.0, 120.0, slew_V_per_s=2e4, anti_windup=True, name="PID test",
               coupling=((0.012, 0.008), (-0.01,)), travel_um=420.0,
               coupling_filter=ResonanceFilter("lowpass", 120.0))


def _split(controller, p, s):
    """The controller's own parameter and state parts, through the layouts."""
    hp = [m.pack() for m in controller.models]
    hs = [m.initial_state(0.0) for m in controller.models]
    layout = lay.controller_layouts([h.size for h in hp], [h.size for h in hs],
                                    (p.size - hp[0].size - hp[1].size - 3, s.size - hs[0].size - hs[1].size))
    pc, sc = layout.params.unpack(p), layout.state.unpack(s)
    np.testing.assert_array_equal(pc["model_x"], hp[0])
    np.testing.assert_array_equal(pc["model_y"], hp[1])
    assert (pc["model_x_size"], pc["model_y_size"], pc["dt_s"]) == (hp[0].size, hp[1].size, controller.dt_s)
    return pc["own"], sc["own"]


def test_the_smc_controller_packs_what_the_layout_names():
    c = _smc(np.random.default_rng(1))
    p, s = c.setup((40.0, 70.0))
    own_p, own_s = _split(c, p, s)
    layout = lay.smc_layouts(L)
    own = layout.params.unpack(own_p)
    np.testing.assert_array_equal(own["n_centres"], L)
    for i, a in enumerate("xy"):
        g = c.gains[i]
        blk = layout.axis.unpack(own[f"axis_{a}"])
        for name in ("lambda_per_s", "eta1_s", "eta2_um", "boundary_layer_um_per_s", "velocity_filter_s",
                     "sigma_mod_per_s", "w_max_um", "gamma_bias"):
            assert blk[name] == getattr(g, name), name
        for name in ("use_rbf", "use_model", "freeze_on_saturation", "reference_inputs"):
            assert blk[name] == float(getattr(g, name)), name
        assert (blk["v_min_V"], blk["v_max_V"]) == (-20.0, 120.0)
        assert tuple(blk[k] for k in ("a_m_s2", "a_c_s", "a_k", "c1", "c2", "travel_um")) == g.model
        np.testing.assert_array_equal(blk["K"], g.K)
        np.testing.assert_array_equal(blk["widths"], [n.width for n in g.nets])
        np.testing.assert_array_equal(blk["centres"], np.concatenate([n.centres for n in g.nets]))
        np.testing.assert_array_equal(blk["reference_weights"], np.concatenate(c.reference_weights[i]))
        # sub-network k's centres and weights start where smc_net_offsets says
        for k, n in enumerate(g.nets):
            oc, ow = lay.smc_net_offsets(L, k)
            np.testing.assert_array_equal(blk["centres"][oc:oc + L[k]], n.centres)
            np.testing.assert_array_equal(blk["reference_weights"][ow:ow + L[k] + 1], c.reference_weights[i][k])
        assert blk["lyapunov_mass_s2"] == c.lyapunov_mass_s2[i]
    st = layout.state.unpack(own_s)
    for i, a in enumerate("xy"):
        ax = layout.axis_state.unpack(st[f"axis_{a}"])
        assert (ax["last_position_um"], ax["velocity_um_per_s"], ax["started"]) == (0.0, 0.0, 0.0)
        # the scaled form as packed: scales 1 (W = V exactly), re-summed before the first step
        np.testing.assert_array_equal(ax["scaled_weights"], np.concatenate(c.initial_weights[i]))
        np.testing.assert_array_equal(ax["scales"], np.ones(4))
        assert ax["resum_countdown"] <= 0.0
        got = c.weights(s, i)
        assert [w.size for w in got] == [n + 1 for n in L]
        for w, w0 in zip(got, c.initial_weights[i]):
            np.testing.assert_array_equal(w, w0)
        # the grid spacings of the evenly spread centres, and their recurrence ratio
        blk = layout.axis.unpack(own[f"axis_{a}"])
        for k, n in enumerate(c.gains[i].nets):
            h = (n.centres[-1] - n.centres[0]) / (L[k] - 1)
            assert blk["spacings"][k] == h > 0.0
            assert blk["ratios"][k] == np.exp(-h * h / n.width ** 2)


def test_the_pid_controller_packs_what_the_layout_names():
    c = _pid()
    p, s = c.setup((40.0, 70.0))
    own_p, own_s = _split(c, p, s)
    layout = lay.pid_layouts([mm.initial_state(0.0).size for mm in c.models])
    own = layout.params.unpack(own_p)
    assert (own["v_min_V"], own["v_max_V"], own["anti_windup"]) == (-20.0, 120.0, 1.0)
    assert own["dv_max_V"] == 2e4 * 1e-4
    assert own["travel_um"] == 420.0
    for a, g, cc in zip("xy", c.gains, ((0.012, 0.008), (-0.01, 0.0))):
        blk = layout.axis.unpack(own[f"axis_{a}"])
        assert (blk["kp"], blk["kiT"], blk["a"], blk["b"]) == discrete_coefficients(g, 1e-4)
        assert (blk["c1"], blk["c2"]) == cc
        assert tuple(blk["coupling_filter"]) == ResonanceFilter("lowpass", 120.0).coefficients(1e-4)
    st = layout.state.unpack(own_s)
    assert st["started"] == 0.0 and not np.any(st["scratch_x"]) and not np.any(st["axis_y"])


def test_hysteresis_views_cut_the_arrays_where_the_packer_put_them():
    c = InverseFeedforward(_models(), 1e-4)
    p, s = c.setup((30.0, 50.0))
    hp0, hp1, hs0, hs1, po, so = hysteresis_views(p, s)
    np.testing.assert_array_equal(hp0, c.models[0].pack())
    np.testing.assert_array_equal(hp1, c.models[1].pack())
    np.testing.assert_array_equal(hs0, c.models[0].settled_state(30.0)[0])
    np.testing.assert_array_equal(hs1, c.models[1].settled_state(50.0)[0])
    assert p[po + lay.CTRL_DT] == 1e-4 and po + lay.CTRL_OWN == p.size and so == s.size


def _one_step(kernel, p, s, y_meas, ref, n_log):
    v, log = np.empty(2), np.zeros(n_log)
    kernel(p, s, 0.0, np.asarray(y_meas, float), np.ascontiguousarray(ref, dtype=float), v, log)
    return v, log


def test_the_smc_kernel_reads_lambda_and_the_reaching_gains_from_their_named_slots():
    # no networks, no model: u = -eta1 S - eta2 sgn(S); on the first sample the velocity
    # estimate is 0, so S = -xd_dot + lambda (y - xd)
    gx = SMCGains(lambda_per_s=123.0, eta1_s=4e-3, eta2_um=0.7, K=(0, 0, 0, 0), nets=_nets(), use_rbf=False)
    gy = gx.with_options(lambda_per_s=45.0, eta1_s=1e-3, eta2_um=0.2)
    c = SlidingModeController(_models(), (gx, gy), 1e-4)
    p, s = c.setup((40.0, 60.0))
    ref = [[40.5, 30.0, 0.0], [59.0, -20.0, 0.0]]
    y = (40.0, 60.0)
    _, log = _one_step(smc_step, p, s, y, ref, len(c.log_names))
    for i, g in enumerate((gx, gy)):
        S = -ref[i][1] + g.lambda_per_s * (y[i] - ref[i][0])
        assert log[c.log_names.index(f"S_{'xy'[i]}")] == pytest.approx(S, rel=1e-12)
        u = -g.eta1_s * S - g.eta2_um * np.sign(S)
        assert log[c.log_names.index(f"u_{'xy'[i]}")] == pytest.approx(u, rel=1e-12)


def test_the_pid_kernel_reads_each_axis_gain_from_its_named_slot():
    # P only: u = x_d + kp e on the first sample
    c = PID(_models(), 1e-4, (PIDGains(kp=0.25), PIDGains(kp=2.0)), -20.0, 120.0)
    p, s = c.setup((40.0, 60.0))
    ref = [[41.0, 0.0, 0.0], [58.0, 0.0, 0.0]]
    _, log = _one_step(pid_step, p, s, (40.0, 60.0), ref, len(c.log_names))
    assert log[c.log_names.index("u_x_um")] == 41.0 + 0.25 * 1.0
    assert log[c.log_names.index("u_y_um")] == 58.0 + 2.0 * -2.0


def test_the_pid_kernel_subtracts_the_coupling_of_the_other_axis_measured():
    # P only, coupling x <- y: u_x = x_d - L (c1 s + c2 s^2), s = y_meas / L; y uncompensated
    c = PID(_models(), 1e-4, (PIDGains(kp=0.25), PIDGains(kp=2.0)), -20.0, 120.0,
            coupling=((0.02, 0.01), ()), travel_um=200.0)
    p, s = c.setup((40.0, 60.0))
    ref = [[41.0, 0.0, 0.0], [58.0, 0.0, 0.0]]
    _, log = _one_step(pid_step, p, s, (40.0, 60.0), ref, len(c.log_names))
    so = 60.0 / 200.0
    assert log[c.log_names.index("u_x_um")] == pytest.approx(41.0 - 200.0 * (0.02 * so + 0.01 * so * so) + 0.25,
                                                             rel=1e-14)
    assert log[c.log_names.index("u_y_um")] == 58.0 + 2.0 * -2.0


def test_a_pid_artefact_written_before_the_coupling_compensation_loads_without_it(tmp_path):
    import json
    from piezodesign.io.artefacts import HASH_KEY, content_hash
    path = tmp_path / "old.json"
    save_controller(_pid(), path)
    d = json.loads(path.read_text())
    for k in ("coupling", "travel_um", "coupling_filter", HASH_KEY):
        d.pop(k)
    d[HASH_KEY] = content_hash(d)
    path.write_text(json.dumps(d))
    old = load_controller(path)
    assert old.coupling is None and old.travel_um is None and old.coupling_filter is None
    own = lay.pid_layouts([mm.initial_state(0.0).size for mm in old.models]).params
    p, _ = old.setup((40.0, 70.0))
    blk = own.unpack(_split(old, p, _)[0])
    assert blk["travel_um"] == 1.0 and blk["axis_x"][lay.PID_C1] == 0.0 and blk["axis_y"][lay.PID_C2] == 0.0
    f = lay.PID_COUPLING_FILTER
    assert tuple(blk["axis_x"][f:f + lay.FILT_SIZE]) == (1.0, 0.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------- the artefact loader
@pytest.mark.parametrize("make", [_smc, _pid], ids=["smc", "pid"])
def test_a_saved_and_loaded_controller_has_identical_arrays_and_run(make, tmp_path):
    c = make(np.random.default_rng(7)) if make is _smc else make()
    path = tmp_path / "controller.json"
    save_controller(c, path)
    loaded = load_controller(path)
    assert type(loaded) is type(c) and loaded.kernel is c.kernel
    for y0 in ((40.0, 70.0), (0.0, 10.0)):
        p0, s0 = c.setup(y0)
        p1, s1 = loaded.setup(y0)
        np.testing.assert_array_equal(p0, p1)
        np.testing.assert_array_equal(s0, s1)
    stage = p615_like()
    for ref in (circle(), step_reference((45.0, 35.0))):
        a = simulate(stage, c, ref, 0.05)
        b = simulate(stage, loaded, ref, 0.05)
        for name in ("x_um", "y_meas_um", "v_cmd_V", "v_applied_V", "log"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ---------------------------------------------------------------- where kernels live
_JIT = re.compile(r"@\s*(numba\s*\.\s*)?(njit|jit|generated_jit|vectorize|guvectorize|cfunc|stencil)\b"
                  r"|\bnumba\s*\.\s*(njit|jit)\s*\(")


def _modules_with_kernels():
    return {f.relative_to(PACKAGE).as_posix() for f in PACKAGE.rglob("*.py")
            if _JIT.search(f.read_text(encoding="utf-8"))}


def test_the_jit_pattern_sees_every_spelling():
    for src in ("@njit\ndef f(): pass", "@njit(cache=True)", "@numba.njit(cache=True)", "@ jit",
                "g = numba.njit(f)", "@vectorize(['f8(f8)'])"):
        assert _JIT.search(src), src
    assert not _JIT.search("from numba import njit  # in a comment: njit")


def test_every_compiled_kernel_lives_in_the_kernels_package():
    outside = {m for m in _modules_with_kernels() if not m.startswith("kernels/")}
    assert not outside, f"compiled kernels outside piezodesign/kernels/: {sorted(outside)}"
    inside = {m for m in _modules_with_kernels() if m.startswith("kernels/")}
    assert {"kernels/hysteresis.py", "kernels/smc.py", "kernels/pid.py", "kernels/simulator.py",
            "kernels/identification.py"} <= inside


def test_the_kernel_cache_key_covers_every_file_of_the_kernels_package():
    keyed = {f.relative_to(PACKAGE).as_posix() for f in kernels_package._kernel_sources()}
    assert keyed == {f.relative_to(PACKAGE).as_posix() for f in KERNELS.rglob("*.py")}
    assert {"kernels/__init__.py", "kernels/layout.py", "kernels/hysteresis.py"} <= keyed


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.module


@pytest.mark.parametrize("path", sorted(KERNELS.glob("*.py")), ids=lambda p: p.name)
def test_kernels_import_nothing_above_errors(path):
    mods = [m for m in _imports(ast.parse(path.read_text(encoding="utf-8"))) if m.split(".")[0] == "piezodesign"]
    bad = [m for m in mods if not (m == "piezodesign.errors" or m.startswith("piezodesign.kernels"))]
    assert not bad, f"{path.name} imports {bad}"


#: The names the kernels give their parameter and state arrays.
_ARRAYS = {"p", "s", "hp", "hs", "state", "cp", "cs"}


def _terms(node):
    """The terms of a top-level sum or difference."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub)):
        return _terms(node.left) + _terms(node.right)
    return [node]


def _bare_offsets(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id in _ARRAYS:
            idx = node.slice
            parts = [idx.lower, idx.upper] if isinstance(idx, ast.Slice) else [idx]
            if any(isinstance(t, ast.Constant) for part in parts if part is not None for t in _terms(part)):
                yield node.lineno, ast.unparse(node)


def test_the_offset_finder_sees_bare_indices():
    assert len(list(_bare_offsets(ast.parse("p[6]; hp[pb + 1]; s[0:3]; p[SMC_K + k]; p[A:(k + 1) * L]")))) == 3


@pytest.mark.parametrize("path", sorted(KERNELS.glob("*.py")), ids=lambda p: p.name)
def test_kernels_index_their_arrays_by_name_only(path):
    bare = list(_bare_offsets(ast.parse(path.read_text(encoding="utf-8"))))
    assert not bare, f"{path.name}: bare offsets {bare}"


def test_an_artefact_of_the_format_before_the_counts_per_sub_network_is_refused(tmp_path):
    # /2 held one Gaussian count for the four sub-networks; /3 rows of L_k + 1 weights each
    import json
    from piezodesign.errors import ArtefactError
    from piezodesign.io.artefacts import FORMAT, content_hash
    path = tmp_path / "controller.json"
    save_controller(_smc(np.random.default_rng(7)), path)
    d = json.loads(path.read_text())
    assert FORMAT == "piezodesign.controller/3" and [len(r) for r in d["initial_weights"][0]] == [n + 1 for n in L]
    d["format"] = "piezodesign.controller/2"
    d["content_sha256"] = content_hash(d)
    path.write_text(json.dumps(d))
    with pytest.raises(ArtefactError, match=r"field 'format' is 'piezodesign\.controller/2'"):
        load_controller(path)

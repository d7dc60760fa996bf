"""piezodesign.runtime: the simulator's step, light import, trusted artefacts, warm start, safety."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from piezodesign import runtime
from piezodesign.controllers.guard import GuardConfig, GuardedController
from piezodesign.controllers.spec import DesignSpec
from piezodesign.errors import ArtefactError, ConfigError, DataError
from piezodesign.io.artefacts import load_controller
from piezodesign.stage.plant import p615_like
from piezodesign.stage.simulate import circle, simulate


def test_import_is_light():
    # what the import loads; how long it takes is scripts/bench_runtime.py's (no timed tests)
    code = "import sys; import piezodesign.runtime; print(sorted(sys.modules))"
    mods = set(eval(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                                   text=True).stdout))
    bare = set(eval(subprocess.run([sys.executable, "-c", "import sys, scipy; print(sorted(sys.modules))"],
                                   check=True, capture_output=True, text=True).stdout))
    assert "piezodesign.runtime" in mods
    for heavy in ("control", "casadi", "matplotlib"):
        assert not any(m == heavy or m.startswith(heavy + ".") for m in mods), heavy
    scipy_parts = {m for m in mods if m.startswith("scipy.")}
    assert scipy_parts <= bare, scipy_parts - bare   # only what numba's bare `import scipy` loads


@pytest.mark.parametrize("name", ["smc_rbf", "pi"])
def test_step_is_the_simulators_step(design_artefacts, name):
    art = design_artefacts / f"{name}.json"
    stage = p615_like()
    # the guard with limits that do not bind: the plain controller's numbers, sample for sample
    cfg = GuardConfig(slew_V_per_s=1e12, v_range_V=(-1e6, 1e6))
    sim = simulate(stage, load_controller(art), circle(), 2.0)
    rt = runtime.load(art, config=cfg)
    rt._s[:] = GuardedController(rt.controller, cfg).setup(tuple(sim.ref_um[0, :, 0]))[1]
    v = np.array([rt.step(sim.y_meas_um[k], sim.ref_um[k]) for k in range(sim.t_s.size)])
    np.testing.assert_allclose(v, sim.v_cmd_V, rtol=0, atol=1e-12)
    # the default guard in the simulator and in the runtime: the same numbers too
    g = GuardedController(load_controller(art))
    sim = simulate(stage, g, circle(), 2.0)
    rt = runtime.load(art)
    rt._s[:] = g.setup(tuple(sim.ref_um[0, :, 0]))[1]
    v = np.array([rt.step(sim.y_meas_um[k], sim.ref_um[k]) for k in range(sim.t_s.size)])
    np.testing.assert_allclose(v, sim.v_cmd_V, rtol=0, atol=1e-12)


def test_load_refuses_untrusted_files(design_artefacts, tmp_path):
    good = json.loads((design_artefacts / "pi.json").read_text())
    cases = {
        "truncated": ((design_artefacts / "pi.json").read_text()[:500], DataError, "invalid JSON"),
        "tampered": (json.dumps({**good, "name": "PJ"}), ArtefactError, "content_sha256"),
        "version": (json.dumps({**good, "format": "piezodesign.controller/1"}), ArtefactError, "format"),
        "nan": ((design_artefacts / "pi.json").read_text().replace('"dt_s": 0.0001', '"dt_s": NaN'), DataError, "NaN"),
        "extra": (json.dumps({**good, "extra": 1}), ConfigError, "extra"),
    }
    for what, (text, err, field) in cases.items():
        f = tmp_path / f"{what}.json"
        f.write_text(text)
        with pytest.raises(err, match=field) as info:
            runtime.load(f)
        assert str(f) in str(info.value), what
    bad_dt = dict(good, dt_s=0.0)
    from piezodesign.io.artefacts import content_hash
    bad_dt["content_sha256"] = content_hash(bad_dt)
    (tmp_path / "dt.json").write_text(json.dumps(bad_dt))
    with pytest.raises(ConfigError, match="dt_s"):
        runtime.load(tmp_path / "dt.json")


def _flat(w):
    """Both axes' weights (four rows each, of the sub-networks' lengths) as one array."""
    return np.concatenate([r for axis in w for r in axis])


def test_save_state_warm_starts_and_faults_hold(design_artefacts, tmp_path):
    art = design_artefacts / "smc_rbf.json"
    rt = runtime.load(art)
    counts = rt.controller.gains[0].n_centres
    # the designed default counts (uneven counts: tests/test_smc_weight_law.py, the C included); the rows follow them
    assert counts == DesignSpec().n_centres
    w0 = rt.weights()
    assert [[r.size for r in axis] for axis in w0] == [[n + 1 for n in counts]] * 2
    w0 = _flat(w0)
    rt.start([40.0, 70.0])
    ref = runtime.reference_from_positions(np.column_stack([40 + np.arange(200) * 1e-3, np.full(200, 70.0)]), rt.dt_s)
    for k in range(200):
        rt.step([40.0 + k * 1e-3 + 0.05, 70.0], ref[k])
    w1 = _flat(rt.weights())
    assert np.abs(w1 - w0).max() > 0
    rt.save_state(tmp_path / "w.json")
    rt2 = runtime.load(art, state=tmp_path / "w.json")
    np.testing.assert_array_equal(_flat(rt2.weights()), w1)
    # a NaN sample: output held, weights untouched, flag set within the sample
    v = rt.step([41.0, 70.0], ref[-1])
    w = _flat(rt.weights())
    assert np.array_equal(rt.step([np.nan, 70.0], ref[-1]), v)
    assert rt.status.measurement_fault and np.array_equal(_flat(rt.weights()), w)
    rt.freeze_adaptation()
    rt.step([41.0, 70.0], ref[-1])
    assert np.array_equal(_flat(rt.weights()), w) and rt.status.adaptation_frozen
    rt.resume_adaptation()
    rt.step([41.0, 70.0], ref[-1])
    assert not np.array_equal(_flat(rt.weights()), w)
    d = json.loads((tmp_path / "w.json").read_text())
    # a row of the wrong length (a state saved for other counts) is refused, naming the row
    short = json.loads(json.dumps(d))
    short["weights"][0][1] = short["weights"][0][1][:-1]
    from piezodesign.io.artefacts import content_hash
    short.pop("content_sha256")
    short["content_sha256"] = content_hash(short)
    (tmp_path / "short.json").write_text(json.dumps(short))
    with pytest.raises(ArtefactError, match=rf"weights\[x\]\[c\] must hold {counts[1] + 1} weights"):
        rt.load_state(tmp_path / "short.json")
    # a state file of the format before the counts per sub-network is refused, naming the field
    old = dict(d, format="piezodesign.runtime-state/1")
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(ArtefactError, match="field 'format'"):
        rt.load_state(tmp_path / "old.json")
    d["weights"][0][0][0] += 1.0
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ArtefactError, match="content_sha256"):
        rt.load_state(tmp_path / "bad.json")


_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                    st.floats(-50.0, 150.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_values, _values, _values, _values, _values), min_size=1, max_size=80))
def test_voltage_is_finite_in_range_and_slew_limited(_rt, seq):
    rt = _rt
    rt.reset()
    rt.start([40.0, 70.0])
    lo, hi = rt.limits["v_range_V"]
    dv = rt.limits["dv_max_V"]
    prev = rt.state[:2].copy()
    for yx, yy, rx, ry, rv in seq:
        v = rt.step([yx, yy], [[rx, rv, 0.0], [ry, 0.0, 0.0]])
        assert np.all(np.isfinite(v)) and np.all(v >= lo) and np.all(v <= hi)
        assert np.all(np.abs(v - prev) <= dv * (1 + 1e-12))
        prev = v


@pytest.fixture(scope="module")
def _rt(design_artefacts):
    return runtime.load(design_artefacts / "smc_rbf.json")


@pytest.mark.parametrize("name", ["pi", "pd"])
def test_freeze_adaptation_holds_the_integrators(design_artefacts, name):
    rt = runtime.load(design_artefacts / f"{name}.json")
    names = rt.guarded.log_names
    col = [names.index("int_x_um"), names.index("int_y_um")]
    rt.start([40.0, 70.0])
    ref = np.array([[41.0, 0.0, 0.0], [69.0, 0.0, 0.0]])     # a standing error of 1 um on each axis
    # a measurement that never changes while the output moves is a frozen sensor (the guard
    # latches after frozen_time_s): a dither of 1 nm keeps it live
    dither = 1e-3 * np.array([[0.0, 0.0], [1.0, -1.0]])

    def run(n):
        ints = []
        for k in range(n):
            rt.step(np.array([40.0, 70.0]) + dither[k % 2], ref)
            ints.append(rt._log[col].copy())
            assert not rt.status.fault_latched
        return np.array(ints)

    moving = run(50)
    ki_nonzero = [g.ki != 0 for g in rt.controller.gains]
    for i in range(2):
        assert (np.ptp(moving[:, i]) > 0) == ki_nonzero[i]
    rt.freeze_adaptation()
    held = moving[-1]
    frozen = run(50)
    np.testing.assert_allclose(frozen, np.tile(held, (50, 1)), rtol=1e-12, atol=1e-12)   # output carries I held
    assert rt.status.adaptation_frozen
    rt.resume_adaptation()
    again = run(50)
    for i in range(2):
        assert (np.ptp(again[:, i]) > 0) == ki_nonzero[i]
        assert abs(again[0, i] - held[i]) <= 2 * abs(moving[1, i] - moving[0, i]) + 1e-12   # no jump on resume


def test_readme_use_the_tuned_controller_block_runs(design_artefacts, tmp_path, monkeypatch):
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Use the tuned controller\n", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert "runtime.load(\"my_design/smc_rbf.json\")" in code
    (tmp_path / "my_design").symlink_to(design_artefacts, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my_design" / "weights.json").unlink(missing_ok=True)
    exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    rt = runtime.load("my_design/smc_rbf.json", state="my_design/weights.json")
    assert rt.status.steps == 0 and rt.weights() is not None
    (tmp_path / "my_design" / "weights.json").unlink()


def test_step_leaves_nothing_for_the_garbage_collector(design_artefacts):
    """The collector's count (tracked objects allocated less those freed), which starts a
    collection pause when it passes a threshold, does not grow over a loop of steps."""
    import gc
    rt = runtime.load(design_artefacts / "smc_rbf.json")
    t = np.arange(3000) * rt.dt_s
    ref = runtime.reference_from_positions(np.column_stack([40 + 5 * np.sin(60 * t), 40 + 5 * np.cos(60 * t)]),
                                           rt.dt_s)
    y = ref[:, :, 0] + 0.01
    rt.start(y[0])
    for k in range(500):
        rt.step(y[k], ref[k])
    with runtime.realtime() as settings:
        assert settings.gc_disabled and not gc.isenabled()
        n0 = gc.get_count()[0]
        for k in range(500, 3000):
            rt.step(y[k], ref[k])
        grown = gc.get_count()[0] - n0
    assert gc.isenabled()
    assert grown <= 5, f"{grown} tracked objects left by 2500 steps"


def test_realtime_restores_what_it_set_and_says_what_it_could_not():
    import gc
    affinity = os.sched_getaffinity(0)
    cpu = min(affinity)
    with runtime.realtime(cpu=cpu) as settings:
        assert settings.cpu == cpu and os.sched_getaffinity(0) == {cpu}
    assert os.sched_getaffinity(0) == affinity and gc.isenabled()
    with runtime.realtime(cpu=10 ** 6, fifo_priority=1000, disable_gc=False) as settings:
        assert settings.cpu is None and settings.fifo_priority is None and gc.isenabled()
        assert [n.split(":")[0] for n in settings.notes] == [f"cpu {10 ** 6}", "SCHED_FIFO 1000"]
    assert os.sched_getaffinity(0) == affinity and os.sched_getscheduler(0) == os.SCHED_OTHER


_NRT_SCRIPT = r"""
import sys
import numpy as np
from numba.core.runtime import rtsys
from piezodesign import runtime
for art in sys.argv[1:]:
    rt = runtime.load(art)
    t = np.arange(1500) * rt.dt_s
    ref = runtime.reference_from_positions(np.column_stack([40 + 5 * np.sin(60 * t), 40 + 5 * np.cos(60 * t)]),
                                           rt.dt_s)
    y = ref[:, :, 0] + 0.01
    rt.start(y[0])
    for k in range(100):
        rt.step(y[k], ref[k])
    a = rtsys.get_allocation_stats().alloc
    for k in range(100, 600):
        rt.step(y[k], ref[k])
    stepping = rtsys.get_allocation_stats().alloc - a
    assert not rt.status.fault_latched and rt.status.steps == 600
    bad = np.array([np.nan, np.nan])
    while not rt.status.fault_latched:
        rt.step(bad, ref[600])
    a = rtsys.get_allocation_stats().alloc
    for k in range(1000, 1500):
        rt.step(y[k], ref[k])
    latched = rtsys.get_allocation_stats().alloc - a
    print(stepping, latched)
"""


@pytest.mark.parametrize("name", ["smc_rbf", "pi"])
def test_the_controller_step_allocates_nothing(design_artefacts, name):
    """numba's allocation count over 500 steps of the controller equals that over 500 latched
    steps (the guard ramps, no controller runs): the step's work space is part of the state."""
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}
    out = subprocess.run([sys.executable, "-c", _NRT_SCRIPT, str(design_artefacts / f"{name}.json")],
                         check=True, capture_output=True, text=True, env=env).stdout.split()
    stepping, latched = int(out[-2]), int(out[-1])
    assert stepping == latched, f"{stepping} allocations over 500 steps, {latched} latched"


def test_step_takes_float64_arrays_as_they_are_and_copies_the_rest(design_artefacts):
    """A float64 ndarray (C-ordered, strided, Fortran-ordered, read-only, misaligned) goes to the
    kernel as it is; a list or float32 is copied in first: the same voltages and state either way."""
    a, b = runtime.load(design_artefacts / "smc_rbf.json"), runtime.load(design_artefacts / "smc_rbf.json")
    t = np.arange(400) * a.dt_s
    ref = runtime.reference_from_positions(np.column_stack([40 + 5 * np.sin(60 * t), 40 + 5 * np.cos(60 * t)]),
                                           a.dt_s)
    y = ref[:, :, 0] + 0.01
    a.start(y[0])
    b.start(y[0])
    y_b = np.asfortranarray(np.repeat(y, 2, axis=1))        # y_b[k, ::2] is a strided view of y[k]
    for k in range(400):
        v_a = a.step(y[k], ref[k])
        kind = k % 5
        if kind == 0:
            args = (y[k].tolist(), ref[k].tolist())
        elif kind == 1:
            args = (y_b[k, ::2], np.asfortranarray(ref[k]))
        elif kind == 2:
            args = (y[k].astype(np.float32).astype(np.float64, order="F")[::1], ref[k].astype(np.float32))
        elif kind == 3:
            ro_y, ro_r = y[k].copy(), ref[k].copy()
            ro_y.flags.writeable = ro_r.flags.writeable = False
            args = (ro_y, ro_r)
        else:       # float64 at an odd address
            buf = bytearray(1 + 8 * 8)
            mis = np.frombuffer(buf, dtype=np.float64, offset=1, count=8)
            mis[:2] = y[k]
            mis[2:] = ref[k].ravel()
            assert mis.ctypes.data % 8 != 0
            args = (mis[:2], mis[2:].reshape(2, 3))
        v_b = b.step(*args)
        assert v_a is not v_b
        if kind == 2:   # float32 rounding: a different input, only the path is checked
            b._s[:] = a._s
            continue
        np.testing.assert_array_equal(v_a, v_b)
    np.testing.assert_array_equal(a.state, b.state)
    assert not np.any(a._y) and not np.any(a._ref)           # C arrays never went through the copy
    c, d = runtime.load(design_artefacts / "smc_rbf.json"), runtime.load(design_artefacts / "smc_rbf.json")
    c.start(y[0])
    d.start(y[0])
    for k in range(8):      # nor do strided and read-only float64 views
        ro_r = ref[k].copy()
        ro_r.flags.writeable = False
        np.testing.assert_array_equal(c.step(y_b[k, ::2], ro_r if k % 2 else np.asfortranarray(ref[k])),
                                      d.step(y[k], ref[k]))
    assert not np.any(c._y) and not np.any(c._ref)
    with pytest.raises(ValueError):
        a.step(np.zeros(3), ref[0])

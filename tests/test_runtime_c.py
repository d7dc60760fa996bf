"""The generated C: compiled with the system C compiler, it matches the Python runtime step for step."""

import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from piezodesign import runtime
from piezodesign.cli import main
from piezodesign.stage.simulate import circle

N = 12000


def _compile(folder):
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler (cc or gcc) is needed: apt-get install -y gcc"
    lib = folder / "libpz.so"
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Werror", "-pedantic", "-shared",
                    "-fPIC", "-o", str(lib), str(folder / "pz_step.c"), "-lm"], check=True)
    dll = ctypes.CDLL(str(lib))
    dp = ctypes.POINTER(ctypes.c_double)
    dll.pz_step.argtypes = [dp, dp, dp]
    dll.pz_step.restype = ctypes.c_int
    dll.pz_reset.restype = None
    dll.pz_state.restype = dp
    dll.pz_state_size.restype = ctypes.c_int
    return dll


def _inputs(rt):
    """A paper task (the circle) with a measurement that follows it, a 20-sample NaN burst,
    an out-of-range sample, a latching 80-sample burst and a refused reference."""
    t = np.arange(N) * rt.dt_s
    ref, _ = circle().sample(t)
    rng = np.random.default_rng(1)
    y = ref[:, :, 0] + 0.05 * np.sin(40 * t)[:, None] + 0.002 * rng.standard_normal((N, 2))
    y[3000:3020, 0] = np.nan
    y[5000, 1] = 1e6
    y[7000:7080] = np.nan
    ref[9000, 1, 0] = np.inf
    return np.ascontiguousarray(y), np.ascontiguousarray(ref)


def _pi_with_damping(design_artefacts, folder):
    """The designed PI with a damping loop on each axis (its artefact, written and read back)."""
    import dataclasses
    from piezodesign.controllers.resonance import DampingLoop
    from piezodesign.io.artefacts import load_controller, save_controller
    c = load_controller(design_artefacts / "pi.json")
    c.gains = tuple(dataclasses.replace(g, damping=DampingLoop("velocity", 2e-5, 4000.0)) for g in c.gains)
    path = folder / "pi_damped.json"
    save_controller(c, path)
    assert load_controller(path).gains[0].damping == DampingLoop("velocity", 2e-5, 4000.0)
    return path


@pytest.mark.parametrize("name", ["smc_rbf", "pi", "pd", "pi_damped"])
def test_generated_c_matches_the_python_step(design_artefacts, tmp_path, tmp_path_factory, name):
    if name == "pi_damped":
        art = _pi_with_damping(design_artefacts, tmp_path_factory.mktemp("damped"))
    else:
        art = design_artefacts / f"{name}.json"
    assert main(["export", str(art), "--c", "-o", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md", "pz_step.c", "pz_step.h"]
    src = (tmp_path / "pz_step.c").read_text()
    assert "malloc" not in src and "static const double PZ_P" in src
    dll = _compile(tmp_path)
    rt = runtime.load(art)
    # the designed default: the resonance filter on for SMC+RBF (on S) and PI (on the error)
    filtered = [g.resonance_filter is not None for g in rt.controller.gains]
    assert filtered == [name != "pd"] * 2
    assert [getattr(g, "damping", None) is not None for g in rt.controller.gains] == [name == "pi_damped"] * 2
    if name == "smc_rbf":   # and the coupling and velocity sub-networks' inputs read through their low-passes
        assert all(g.coupling_filter is not None and g.velocity_input_filter is not None for g in rt.controller.gains)
    y, ref = _inputs(rt)
    rt.start(y[0])
    s = rt.state
    dll.pz_reset()
    state = np.ctypeslib.as_array(dll.pz_state(), shape=(dll.pz_state_size(),))
    state[:] = s
    dp = ctypes.POINTER(ctypes.c_double)
    v_c = np.zeros(2)
    vc_ptr = v_c.ctypes.data_as(dp)
    out_py, out_c, flags = np.zeros((N, 2)), np.zeros((N, 2)), np.zeros(N, int)
    for k in range(N):
        if k in (1000, 2000):   # adaptation (weights, integrators) held over samples 1000-1999
            rt.freeze_adaptation() if k == 1000 else rt.resume_adaptation()
            dll.pz_freeze_adaptation(int(k == 1000))
        out_py[k] = rt.step(y[k], ref[k])
        yk, rk = y[k].copy(), ref[k].copy()
        flags[k] = dll.pz_step(yk.ctypes.data_as(dp), rk.ctypes.data_as(dp), vc_ptr)
        out_c[k] = v_c
    np.testing.assert_allclose(out_c, out_py, rtol=0, atol=1e-12)
    np.testing.assert_allclose(state, rt.state, rtol=0, atol=1e-12)
    assert flags[3000] & 1 and flags[5000] & 1 and flags[9000] & 2
    assert not flags[3100] & 4 and flags[7080] & 4    # the short burst recovered, the long one latched
    assert rt.status.fault_latched

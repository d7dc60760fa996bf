"""Write the stage family of the supported envelope: ``tests/stages/*.toml`` and their hysteresis models.

Run:  python scripts/make_family.py [--data DIR] [-o tests/stages]

Each stage is a TOML file as a user writes one (schema: ``piezodesign.io.config``), and its
hysteresis is a model written by ``piezodesign identify`` from measured data, the way a user
gets one: the real DBO actuator record (``shared/data/dbo/Model_Vi_Do.dat``, 0-3.6 V in, a
capacitive sensor out) with its input mapped onto the stage's amplifier range and its output
onto the stage's travel, identified classical or asymmetric.  The stages together span the
envelope stated in README.md and docs/method.md, corners included (``FAMILY`` below says which
corner each stage holds).  The files are committed; this script regenerates them.
"""

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

import numpy as np  # noqa: E402

#: The family: name -> figures.  ``rate_kHz`` control rate, ``fn_Hz`` resonance, ``zeta`` damping
#: ratio, ``delay`` samples, ``travel_um``, ``v_V`` amplifier range, ``model`` identified kind,
#: ``coupling`` [a1, a2] (both axes), ``noise_nm`` sensor noise RMS, ``why`` the corner it holds.
FAMILY = {
    "fast_light_50k": dict(fn_Hz=2000.0, zeta=0.005, rate_kHz=50.0, delay=0, travel_um=100.0, v_V=(0.0, 100.0),
                           model="classical", coupling=(0.03, 0.02), noise_nm=2.0,
                           why="fastest resonance, lightest damping, 50 kHz, no delay, unipolar 0-100 V, +5 % coupling"),
    "slow_heavy_5k": dict(fn_Hz=100.0, zeta=0.1, rate_kHz=5.0, delay=3, travel_um=500.0, v_V=(-200.0, 200.0),
                          model="asymmetric", coupling=(-0.03, -0.02), noise_nm=20.0,
                          why="slowest resonance, heaviest damping, 5 kHz, 3 samples, 500 um, +-200 V, -5 % coupling, 20 nm"),
    "fast_at_5k": dict(fn_Hz=2000.0, zeta=0.02, rate_kHz=5.0, delay=0, travel_um=10.0, v_V=(0.0, 100.0),
                       model="asymmetric", coupling=(0.05,), noise_nm=2.0,
                       why="fastest resonance at the slowest rate (0.4 of the sample rate), 10 um travel"),
    "slow_light_50k": dict(fn_Hz=100.0, zeta=0.005, rate_kHz=50.0, delay=3, travel_um=200.0, v_V=(-20.0, 120.0),
                           model="classical", coupling=(-0.05,), noise_nm=5.0,
                           why="slowest resonance, lightest damping, 50 kHz with 3 samples of delay"),
    "small_noisy": dict(fn_Hz=1000.0, zeta=0.05, rate_kHz=20.0, delay=1, travel_um=10.0, v_V=(-30.0, 130.0),
                        model="classical", coupling=(0.01,), noise_nm=20.0,
                        why="10 um travel with 20 nm noise"),
    "large_asym": dict(fn_Hz=300.0, zeta=0.08, rate_kHz=10.0, delay=2, travel_um=500.0, v_V=(0.0, 150.0),
                       model="asymmetric", coupling=(0.04, 0.01), noise_nm=10.0,
                       why="500 um travel, 0-150 V, 2 samples of delay"),
    "p615_identified": dict(fn_Hz=450.0, zeta=0.05, rate_kHz=10.0, delay=1, travel_um=420.0, v_V=(-20.0, 120.0),
                            model="asymmetric", coupling=(0.012, 0.008), noise_nm=2.0,
                            why="the default stage's figures with a hysteresis identify wrote"),
    "stiff_light": dict(fn_Hz=1500.0, zeta=0.01, rate_kHz=10.0, delay=1, travel_um=60.0, v_V=(-20.0, 120.0),
                        model="asymmetric", coupling=(0.02,), noise_nm=2.0,
                        why="the issue's stiff, lightly damped stage (refused on main)"),
    "short_bipolar": dict(fn_Hz=600.0, zeta=0.03, rate_kHz=10.0, delay=1, travel_um=40.0, v_V=(-150.0, 150.0),
                          model="classical", coupling=(-0.02,), noise_nm=2.0,
                          why="the issue's 40 um, +-150 V stage (the paper's references leave its range)"),
    "slow_20k_d2": dict(fn_Hz=200.0, zeta=0.03, rate_kHz=20.0, delay=2, travel_um=150.0, v_V=(0.0, 120.0),
                        model="asymmetric", coupling=(0.02, -0.01), noise_nm=5.0,
                        why="the issue's slower stage at 20 kHz with two samples of delay"),
    "fast_heavy_25k": dict(fn_Hz=2000.0, zeta=0.1, rate_kHz=25.0, delay=2, travel_um=30.0, v_V=(-100.0, 100.0),
                           model="classical", coupling=(0.0,), noise_nm=1.0,
                           why="fastest resonance with the heaviest damping, +-100 V, no coupling"),
}


#: The unmodelled disturbance P(t) of every family stage, as a share of its travel: the default
#: stage's 0.05 um on 420 um.  A disturbance comparable to the identification chirp's response
#: (0.5 % of the stroke) defeats the dynamics fit (docs/family.md), so it scales with the stage.
PERTURBATION_SHARE = 0.05 / 420.0


def _dbo(folder):
    raw = np.loadtxt(Path(folder) / "Model_Vi_Do.dat")
    return raw[10:, 0], raw[10:, 4]      # the first ten rows are a start-up transient (README of the data)


def _write_model(name, f, v_in, y_in, out_dir, tmp):
    lo, hi = f["v_V"]
    v = lo + (hi - lo) * (v_in - 0.0) / 3.6
    y = (y_in - y_in.min()) / np.ptp(y_in) * f["travel_um"]
    if lo < 0:                                   # a bipolar amplifier: positions about zero
        y = y - 0.5 * f["travel_um"]
    csv = Path(tmp) / f"{name}.csv"
    np.savetxt(csv, np.column_stack([v, y]), delimiter=",", header="v_V,y_um", comments="", fmt="%.9g")
    out = out_dir / f"{name}_hysteresis.json"
    cmd = [sys.executable, "-m", "piezodesign", "identify", str(csv), "--input", "v_V", "--output", "y_um",
           "--rate", "200", "--model", f["model"], "--holdout", "0.5", "-o", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"identify failed for {name}: {done.stderr or done.stdout}")
    return out.name


def _toml(name, f, model_file):
    lo, hi = f["v_V"]
    coup = ", ".join(f"{c:g}" for c in f["coupling"])
    pert = PERTURBATION_SHARE * f["travel_um"]
    axis = (f'natural_freq_Hz = {f["fn_Hz"]:g}\ndamping_ratio = {f["zeta"]:g}\nmass_kg = 0.1\n'
            f'hysteresis = "{model_file}"\ncoupling = [{coup}]\nperturbation_um = {pert:.4g}\n')
    return (f"# Family stage {name}: {f['why']}.\n"
            f"# Written by scripts/make_family.py; hysteresis identified by `piezodesign identify` from the\n"
            f"# DBO record mapped onto {lo:g}..{hi:g} V and {f['travel_um']:g} um.\n\n"
            f"[stage]\ncontrol_period_s = {1e-3 / f['rate_kHz']:.9g}\ntravel_um = {f['travel_um']:g}\n"
            f"delay_samples = {f['delay']}\nv_min_V = {lo:g}\nv_max_V = {hi:g}\n"
            f"noise_rms_um = {f['noise_nm'] / 1000:g}\n\n"
            f"[axis.x]\n{axis}\n[axis.y]\n{axis}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "dbo"),
                        metavar="DIR", help="folder with Model_Vi_Do.dat (default: %(default)s)")
    parser.add_argument("-o", "--out", default="tests/stages", metavar="DIR", help="(default: %(default)s)")
    parser.add_argument("--toml-only", action="store_true",
                        help="rewrite the TOML files only, keeping the hysteresis models already there")
    args = parser.parse_args()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    v_in, y_in = _dbo(args.data)
    with tempfile.TemporaryDirectory() as tmp:
        for name, f in FAMILY.items():
            model_file = (f"{name}_hysteresis.json" if args.toml_only
                          else _write_model(name, f, v_in, y_in, out_dir, tmp))
            (out_dir / f"{name}.toml").write_text(_toml(name, f, model_file))
            print(f"{name}: {f['why']}")


if __name__ == "__main__":
    main()

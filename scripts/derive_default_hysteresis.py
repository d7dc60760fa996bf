"""Derive the default stage's "true" hysteresis from the measured DBO actuator loop.

Fits a rich asymmetric Prandtl–Ishlinskii model (40 operators, 6 dead-zones) to the
steady cycles of ``Model_Vi_Do.dat``, rescales it to a P-615-like stage (input 0-3.6 V
to 0-100 V, output to 3 um/V over that range, starting at 0 um) and adds a rate
dependence (loop width +5 % at 2000 V/s, rate filtered over 10 ms).  The result is written to
``piezodesign/default_hysteresis.json``, which the package ships (the data itself is not).

    python scripts/derive_default_hysteresis.py [--data DIR]
"""
import argparse
import sys
from pathlib import Path

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

import numpy as np

from piezodesign.io.data import default_dbo_dir, load_dbo
from piezodesign.io.files import dumps_json, write_atomic
from piezodesign.hysteresis.model import PrandtlIshlinskii
from piezodesign.hysteresis.identification import fit_hysteresis

IN_SCALE = 100.0 / 3.6       # DAQ volts -> amplifier volts
GAIN_UM_PER_V = 3.0          # 420 um over the -20..120 V range
RATE_GAIN_S_PER_V = 2.5e-5   # +5 % loop width at 2000 V/s
RATE_MAX_V_PER_S = 2000.0
# rate filter: keeps the inverse well conditioned, a * loop half-width / tau ~ 0.15 < slope
RATE_TAU_S = 0.01


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="folder with the DBO files")
    args = ap.parse_args(argv)
    folder = args.data or default_dbo_dir()
    if folder is None:
        print("DBO data not found (give --data DIR): nothing derived, the shipped model is kept.")
        return 0
    m = load_dbo(folder)["model"].slice(3151, 7951)
    # a third of the mean slope right after a reversal: the coarse 200 Hz data cannot resolve
    # the initial slope, and a near-zero one would make the stage a backlash for control
    res = fit_hysteresis(m, kind="asymmetric", n_operators=40, n_deadzones=6, joint=False,
                         min_slope=4.0)
    h = res.model
    # rescale: v' = IN_SCALE v, y' = s (y - y0)
    v = np.concatenate([np.linspace(0, 3.6, 400), np.linspace(3.6, 0, 400)])
    y = h.evaluate(np.concatenate([v, v]), state=h.initial_state(0.0, "virgin"))[800:]
    s = GAIN_UM_PER_V * 100.0 / float(np.ptp(y))
    y0 = float(y.min())
    scaled = PrandtlIshlinskii(
        h.thresholds * IN_SCALE, h.weights * s / IN_SCALE,
        deadzone_thresholds=h.deadzone_thresholds * s, deadzone_weights=h.deadzone_weights,
        offset=(h.offset - y0) * s, rate_gain_s_per_V=RATE_GAIN_S_PER_V,
        rate_max_V_per_s=RATE_MAX_V_PER_S, rate_time_constant_s=RATE_TAU_S)
    scaled.check_invertible()
    out = Path(__file__).resolve().parents[1] / "piezodesign" / "default_hysteresis.json"
    doc = {"source": "fitted to shared/data/dbo/Model_Vi_Do.dat rows 3152-7951 (MIT licence,"
                     " Aye & Ang 2018), rescaled; see scripts/derive_default_hysteresis.py",
           "fit_train_rms_pct": res.train_rms_pct, "model": scaled.to_dict()}
    write_atomic(out, dumps_json(doc))
    print(f"fit: train RMS {res.train_rms_pct:.3f} %, max {res.train_max_pct:.3f} % of range;"
          f" wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

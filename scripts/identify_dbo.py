"""Identify hysteresis models of the DBO micromanipulator from its measured data.

Run:  python scripts/identify_dbo.py [--data DIR] [-o OUT.json]

Fits the classical and the asymmetric Prandtl-Ishlinskii model on the first half of
the steady cycles of Model_Vi_Do.dat (piezodesign.io.data.dbo_split), validates both on
the second half, prints the figures side by side and writes the asymmetric model as JSON.
"""

import argparse
import sys

from piezodesign.threads import pin_blas_threads

pin_blas_threads()  # one BLAS thread, before numpy loads: see piezodesign.threads

from piezodesign.io import files as fileio
from piezodesign.io.data import dbo_split, default_dbo_dir, load_dbo
from piezodesign.errors import DataError
from piezodesign.hysteresis.identification import fit_hysteresis


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", metavar="DIR", help="folder with Model_Vi_Do.dat "
                        "(default: found by piezodesign.io.data.default_dbo_dir)")
    parser.add_argument("-o", "--out", default="reports/out/dbo_asymmetric.json", metavar="OUT.json",
                        help="where to write the asymmetric model (default: %(default)s)")
    args = parser.parse_args()

    folder = args.data or default_dbo_dir()
    if folder is None:
        print("DBO data not found (set PIEZODESIGN_DBO_DIR or pass --data): nothing identified.")
        return
    try:
        data = load_dbo(folder)["model"]
        train, holdout = dbo_split(data)
    except DataError as exc:
        sys.exit(f"error: {exc}")

    results = {kind: fit_hysteresis(train, holdout, kind=kind, lag_samples=None)
               for kind in ("classical", "asymmetric")}
    print(f"DBO {data.source}: train {len(train)} samples, holdout {len(holdout)} samples")
    print(f"errors in % of the output range    {'classical':>12} {'asymmetric':>12}")
    for label, key, fmt in (("training RMS", "train_rms_pct", ".3f"),
                            ("training max", "train_max_pct", ".3f"),
                            ("holdout RMS", "holdout_rms_pct", ".3f"),
                            ("holdout max", "holdout_max_pct", ".3f"),
                            ("lag, samples", "lag_samples", "d"),
                            ("solve time, s", "solve_s", ".2f")):
        row = [getattr(results[k], key) for k in ("classical", "asymmetric")]
        print(f"  {label:<33}" + "".join(f"{x:>13{fmt}}" for x in row))
    fileio.write_atomic(args.out, fileio.dumps_json(results["asymmetric"].model.to_dict()) + "\n")
    print(f"asymmetric model written to {args.out}")


if __name__ == "__main__":
    main()

"""``piezodesign design``: identify a stage and write tuned controllers as artefacts."""

from __future__ import annotations

import argparse
from pathlib import Path

from piezodesign.cli.common import EXIT_CHECK_FAILED, EXIT_OK, corner_rows, stage_and_spec
from piezodesign.io import files as fileio

HELP = """\
Identify the stage described by CONFIG.toml on its simulated twin (hysteresis from the
Fig. 9 input with minor loops, linear dynamics and small-signal gain from chirps, the
axes coupling), design the SMC+RBF controller from the plant's own scale, tune the PD
and PI comparators with python-control, and write each as a JSON artefact
(smc_rbf.json, pd.json, pi.json) plus design.json with the identified figures, the
gains, their margins (the smallest over the corners of the [uncertainty] set too) and
the stability conditions.  Exit 1 when a condition fails.
"""

EXAMPLE = """\
example:
  piezodesign design reports/p615_default.toml -o my_design
  piezodesign simulate --controller-file my_design/smc_rbf.json --task circle
"""


NAME = "design"
SUMMARY = "identify a stage and write tuned controllers (SMC+RBF, PD, PI)"


def configure(p):
    """Add the arguments of ``piezodesign design`` to its parser ``p``."""
    p.add_argument("config", metavar="CONFIG.toml", nargs="?",
                   help="stage and design file (default: the P-615-like default stage)")
    p.add_argument("-o", "--out", default="reports/out/design", metavar="DIR",
                   help="folder for the artefacts (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args):
    """Run ``piezodesign design``: design, write the artefacts and design.json, print a summary.

    Returns the exit code: 0 when every stability condition holds, 1 when one fails.
    """
    from piezodesign.io.artefacts import save_controller
    from piezodesign.study.experiments import controllers_of, design_study
    from piezodesign.study.registry import REGISTRY
    from piezodesign.controllers.stability import combine_ok
    stage, spec, _ = stage_and_spec(args.config)
    study = design_study(stage, spec)
    ctrls = controllers_of(study)
    out = Path(args.out)
    files = {e.artefact: ctrls[e.label] for e in REGISTRY if e.artefact}
    for name, c in files.items():
        save_controller(c, fileio.safe_output_path(out, name))
    summary = {"command": "design", "config": args.config, "out": str(out),
               "artefacts": sorted(files), "ok": combine_ok(a.bound.ok for a in study.axes), "axes": {}}
    for name, a in zip("xy", study.axes):
        summary["axes"][name] = {
            "natural_freq_Hz": a.dynamics.natural_freq_Hz, "damping_ratio": a.dynamics.damping_ratio,
            "small_signal_gains": [f.gain for f in a.dynamics_fits], "coupling": list(a.coupling),
            "hysteresis_holdout_rms_pct": a.identification.holdout_rms_pct,
            "hysteresis_holdout_max_pct": a.identification.holdout_max_pct,
            "smc": {"lambda_per_s": a.smc.gains.lambda_per_s, "eta1_s": a.smc.gains.eta1_s,
                    "eta2_um": a.smc.gains.eta2_um, "K": list(a.smc.gains.K),
                    "gamma_bias": a.smc.gains.gamma_bias,
                    "boundary_layer_um_per_s": a.smc.gains.boundary_layer_um_per_s,
                    "gain_margin_dB": a.smc.gain_margin_dB, "phase_margin_deg": a.smc.phase_margin_deg,
                    "mapping": a.smc.mapping},
            "pd": ctrls["PD"].gains["xy".index(name)].to_dict(),
            "pi": ctrls["PI"].gains["xy".index(name)].to_dict(),
            "corner_margins": a.corner_margins(),
            "bound": a.bound.to_dict(),
        }
    fileio.write_atomic(fileio.safe_output_path(out, "design.json"), fileio.dumps_json(summary) + "\n")
    if args.json:
        print(fileio.dumps_json(summary))
    else:
        rows = [f"designed controllers for {args.config or 'the default stage'}, written to {out}/"]
        for name, a in summary["axes"].items():
            g = a["smc"]
            rows.append(f"  axis {name}: f_n {a['natural_freq_Hz']:.1f} Hz, zeta {a['damping_ratio']:.3f};"
                        f" SMC+RBF lambda {g['lambda_per_s']:.4g} 1/s, eta1 {g['eta1_s']:.4g} s,"
                        f" eta2 {g['eta2_um']:.4g} um, GM {g['gain_margin_dB']:.1f} dB,"
                        f" PM {g['phase_margin_deg']:.1f} deg; PD kp {a['pd']['kp']:.4g},"
                        f" kd {a['pd']['kd']:.4g} s; PI ki {a['pi']['ki']:.4g} 1/s")
            rows += corner_rows(a["corner_margins"])
        rows.append("  stability conditions: " + ("all hold" if summary["ok"] else
                                                  "a condition FAILS (see design.json; exit 1)"))
        print("\n".join(rows))
    return EXIT_OK if summary["ok"] else EXIT_CHECK_FAILED

"""``piezodesign export``: the guarded step of a controller artefact as C99 source."""

from __future__ import annotations

import argparse

from piezodesign.cli.common import EXIT_OK
from piezodesign.errors import ConfigError

HELP = """\
Load a controller artefact (checked: format version, content hash) as the runtime does and
write the same guarded step as self-contained C99 (pz_step.h, pz_step.c: parameters as
static const arrays, no dynamic allocation) plus a README on calling it from a 10 kHz
interrupt.
"""

EXAMPLE = """\
example:
  piezodesign design -o my_design
  piezodesign export my_design/smc_rbf.json --c -o my_design/c
"""


NAME = "export"
SUMMARY = "write a controller artefact's step as C99"


def configure(p):
    """Add the arguments of ``piezodesign export`` to its parser ``p``."""
    p.add_argument("artefact", metavar="ARTEFACT.json", help="a controller artefact (piezodesign design)")
    p.add_argument("--c", action="store_true", help="write C99 source (the one target so far)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="folder for the generated files")


def run(args):
    """Run ``piezodesign export``: write the C sources and print what was written.

    Returns the exit code: 0.
    """
    if not args.c:
        raise ConfigError("choose a target: --c")
    from piezodesign.export.c import write_c
    from piezodesign.runtime import load
    for f in write_c(load(args.artefact), args.out):
        print(f)
    return EXIT_OK

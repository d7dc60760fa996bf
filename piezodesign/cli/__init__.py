"""The ``piezodesign`` command line: one module per subcommand.

Each subcommand module has ``NAME``, ``SUMMARY``, ``HELP``, ``EXAMPLE``,
``configure(parser)`` (its arguments) and ``run(args)``, which returns the exit code:
0 success, 1 a check failed, 2 bad input (any piezodesign error, or a file that cannot be
read or written: the message goes to stderr as ``piezodesign: error: ...``).
"""

from __future__ import annotations

import argparse
import sys

from piezodesign.threads import pin_blas_threads

pin_blas_threads()   # before numpy loads (the subcommands import it): see piezodesign.threads

from piezodesign.cli import design, export, identify, report, robustness, simulate, validate
from piezodesign.cli.common import EXIT_BAD_INPUT, EXIT_CHECK_FAILED, EXIT_OK
from piezodesign.errors import PiezoDesignError

__all__ = ["main", "EXIT_OK", "EXIT_CHECK_FAILED", "EXIT_BAD_INPUT"]

#: the subcommands, in ``--help`` order
SUBCOMMANDS = (identify, validate, design, simulate, report, robustness, export)


def main(argv=None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code: 0 success, 1 a check failed, 2 bad input, 3 a partial report.
    """
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return args.handler(args)
    except (PiezoDesignError, OSError) as exc:
        print(f"piezodesign: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _parser():
    parser = argparse.ArgumentParser(
        prog="piezodesign",
        description="Control design for piezoelectric nanopositioners: identify hysteresis "
                    "models, design and validate controllers, simulate the paper's experiments "
                    "and write the design report.",
        epilog="exit codes: 0 success, 1 a check failed, 2 bad input, 3 a partial report (a design refused).  "
               "Run 'piezodesign COMMAND --help' for a command's options.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    for module in SUBCOMMANDS:
        p = sub.add_parser(module.NAME, help=module.SUMMARY, description=module.HELP, epilog=module.EXAMPLE,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.configure(p)
        p.set_defaults(handler=module.run)
    return parser

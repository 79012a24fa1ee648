"""The ``graphpose`` command line: the parser, each command registering itself from its own module."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from graphpose import __version__
from graphpose.app.cli import calibrate as cli_calibrate
from graphpose.app.cli import check as cli_check
from graphpose.app.cli import compare as cli_compare
from graphpose.app.cli import cpa as cli_cpa
from graphpose.app.cli import demo as cli_demo
from graphpose.app.cli import estimate as cli_estimate
from graphpose.app.cli import importing as cli_import
from graphpose.app.cli import init as cli_init
from graphpose.app.cli import model as cli_model
from graphpose.app.cli import report as cli_report
from graphpose.app.cli import retarget as cli_retarget
from graphpose.app.cli import rula as cli_rula
from graphpose.app.cli import simulate as cli_simulate
from graphpose.app.console import one_line_warning


class CommandError(Exception):
    """A user-facing failure: printed as ``graphpose: error: ...`` with exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graphpose",
        description=(
            "3D upper-body posture of a seated person holding a robot's stylus, from the robot's "
            "stylus trajectory and one camera's 2D keypoints (OpenPose), and its RULA score. "
            "Run 'graphpose COMMAND --help' for a command's options."
        ),
    )
    parser.add_argument("--version", action="version", version=f"graphpose {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    cli_model.register(commands)
    cli_calibrate.register(commands)
    cli_simulate.register(commands)
    cli_cpa.register(commands)
    cli_init.register(commands)
    cli_import.register(commands)
    cli_check.register(commands)
    cli_estimate.register(commands)
    cli_retarget.register(commands)
    cli_rula.register(commands)
    cli_report.register(commands)
    cli_demo.register(commands)
    cli_compare.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = warnings.formatwarning
    warnings.formatwarning = one_line_warning
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:  # Ctrl-C: one line, the shell's status for SIGINT
        print(f"graphpose {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 0
    except (CommandError, ValueError) as exc:
        print(f"graphpose {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file that cannot be read or written (permissions, a full disk, a folder, ...)
        print(f"graphpose {args.command}: error: {os_error_text(exc)}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = previous


def os_error_text(exc: OSError) -> str:
    """An OSError as ``FILE: reason``, naming the file when the error carries one."""
    reason = exc.strerror or str(exc)
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

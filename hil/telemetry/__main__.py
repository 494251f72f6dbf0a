"""``python -m hil.telemetry watch|status ...``: the telemetry clients on their own, the same
subcommands :func:`hil.telemetry.cli.add_cli` registers on ``hil``."""

from __future__ import annotations

import argparse
import sys

from hil.telemetry.cli import add_cli


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hil.telemetry", description="HIL telemetry clients (hil watch, hil status)"
    )
    add_cli(parser.add_subparsers(dest="command", required=True, metavar="COMMAND"))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())

"""The ``arrester`` console command: one subcommand per job.

Bad input raises an ``InputError`` (from shapes or dem); main() prints it as ``error: ...`` and exits 2.
A simulation that becomes unstable (``SimulationError``: its message names the likely cause) is
printed the same way and exits 1; finished outputs are kept either way.
"""
from __future__ import annotations

import argparse
import sys

from shapes.errors import InputError as ShapeInputError


def _input_errors():
    from dem.errors import InputError as DemInputError
    return (ShapeInputError, DemInputError)


def _simulation_error():
    from dem.errors import SimulationError
    return SimulationError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="arrester", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from . import shape_commands
    shape_commands.register(sub)
    from . import dem_commands
    dem_commands.register(sub)
    from . import discover_commands
    discover_commands.register(sub)
    from . import ui_commands
    ui_commands.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.handler(args)
    except _input_errors() as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; finished outputs are kept", file=sys.stderr)
        return 130
    except _simulation_error() as exc:
        print(f"error: {exc}; finished outputs are kept", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())

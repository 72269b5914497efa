"""The ``grainfall`` command's entry point: ``python -m grainfall`` or the installed script.

It loads the command line (numpy, numba and the rest) inside a guard, so that Ctrl-C at any
moment, imports included, ends with one line and exit status 130, never a traceback.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    try:
        from .cli import main as run_command

        return run_command(argv)
    except KeyboardInterrupt:
        print("grainfall: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

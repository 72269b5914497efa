"""The ``grainfall`` command's entry point: ``python -m grainfall`` or the installed script.

It loads the command line (numpy, numba and the rest) inside a guard, so that Ctrl-C at any
moment, imports included, ends with one line and exit status 130, never a traceback. A run
handles Ctrl-C itself (it saves the step in progress); an interrupt anywhere else has nothing
to save, and the process leaves at once: a native library interrupted while it loads may not
survive the interpreter's shutdown.
"""

from __future__ import annotations

import os
import sys


def main(argv: list[str] | None = None) -> int:
    try:
        from .cli import main as run_command

        return run_command(argv)
    except KeyboardInterrupt:
        print("grainfall: interrupted", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)


if __name__ == "__main__":
    sys.exit(main())

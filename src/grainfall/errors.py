"""The errors a user can cause. Each one's message says, in one line, what is wrong (the file,
field or value, and what was expected); the command line prints them so, and lets any other
exception show its traceback, since that is a bug.

Each subclass also derives from the built-in error it refines (``ValueError`` for bad values),
so code that caught those before keeps working.
"""

from __future__ import annotations


class GrainfallError(Exception):
    """Base of every error a user can cause."""


class InputError(GrainfallError, ValueError):
    """A value passed to grainfall (an argument, an option) is out of range or malformed."""

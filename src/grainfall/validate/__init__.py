"""The physics validation suite: experiments that measure the model against reality.

Each experiment is a module with an ``experiment(quick, backend)`` function that returns a
:class:`Result`; its other functions build the setup and measure it, for Python users too.
"""

from __future__ import annotations

from .result import Result

__all__ = ["Result"]

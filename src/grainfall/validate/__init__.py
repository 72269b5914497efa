"""The physics validation suite: experiments that measure the model against reality.

Each experiment is a module with an ``experiment(quick, backend)`` function returning one
:class:`Result` or a list of them; its other functions build the setup and measure it, for
Python users too. :data:`EXPERIMENTS` lists them; :func:`run` runs a selection and
:func:`write_report` writes ``report.md``, ``results.json`` and one plot per result.

>>> from grainfall.validate import levelling
>>> levelling.steps_to_level(levelling.column_tank(32), backend="cpu")  # doctest: +SKIP
64
"""

from __future__ import annotations

from .report import write_report
from .result import Result
from .suite import EXPERIMENTS, run

__all__ = ["EXPERIMENTS", "Result", "run", "write_report"]

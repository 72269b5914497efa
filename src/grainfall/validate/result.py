"""What every experiment of the validation suite returns."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Result:
    """One measured quantity against its reference.

    Attributes:
        name: the experiment's name (``grainfall validate --only NAME``).
        value: what the model gives.
        unit: of ``value`` and ``reference``.
        reference: what reality (or the model's design) gives.
        tolerance: ``passed`` is ``abs(value - reference) <= tolerance`` (with ``at_most``:
            ``value <= reference + tolerance``).
        source: where ``reference`` comes from.
        note: one line where the model cannot match reality, or says how it is measured.
        plot: draws the experiment's data on a matplotlib ``Axes``.
        data: the measured series behind ``value``, for ``results.json``.
    """

    name: str
    value: float
    unit: str
    reference: float
    tolerance: float
    source: str
    note: str = ""
    plot: Callable | None = field(default=None, repr=False)
    data: dict = field(default_factory=dict)
    at_most: bool = False

    @property
    def passed(self) -> bool:
        if self.at_most:
            return self.value <= self.reference + self.tolerance
        return abs(self.value - self.reference) <= self.tolerance

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "value": self.value,
            "unit": self.unit,
            "reference": self.reference,
            "tolerance": self.tolerance,
            "passed": self.passed,
            "source": self.source,
            "note": self.note,
            "data": self.data,
        }

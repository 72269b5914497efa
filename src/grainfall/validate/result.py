"""What every experiment of the validation suite returns."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal


@dataclass
class Result:
    """One measured quantity against its reference.

    Attributes:
        name: the experiment's name (``grainfall validate --only NAME``).
        value: what the model gives.
        unit: of ``value`` and ``reference``.
        reference: what reality (or the model's design) gives.
        tolerance: ``passed`` is ``abs(value - reference) <= tolerance``; with ``side``
            ``"at most"`` it is ``value <= reference + tolerance``, with ``"at least"``
            ``value >= reference - tolerance``.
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
    side: Literal["both", "at most", "at least"] = "both"

    def __post_init__(self) -> None:
        if self.side not in ("both", "at most", "at least"):
            raise ValueError(f"side must be 'both', 'at most' or 'at least', got {self.side!r}")

    @property
    def passed(self) -> bool:
        if self.side == "at most":
            return self.value <= self.reference + self.tolerance
        if self.side == "at least":
            return self.value >= self.reference - self.tolerance
        return abs(self.value - self.reference) <= self.tolerance

    @property
    def bound(self) -> str:
        """The tolerance as the report prints it: ``± t``, ``<= x`` or ``>= x``."""
        if self.side == "at most":
            return f"<= {self.reference + self.tolerance:.4g}"
        if self.side == "at least":
            return f">= {self.reference - self.tolerance:.4g}"
        return f"± {self.tolerance:g}"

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

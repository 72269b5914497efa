"""The experiments of the suite, in report order, and the function that runs them."""

from __future__ import annotations

import importlib
from collections.abc import Iterable

from ..errors import InputError
from .result import Result

#: Experiment name -> module in this package (each has ``experiment(quick, backend)``).
EXPERIMENTS: dict[str, str] = {
    "free-fall": "free_fall",
    "repose": "repose",
    "repose-angles": "angles",
    "segregation": "segregation",
    "cohesion": "cohesion",
    "silo": "silo",
    "silo-wide": "silo_wide",
    "hourglass": "hourglass",
    "levelling": "levelling",
    "u-tube": "vessels",
    "torricelli": "draining",
    "torricelli-jet": "jet",
    "dam-break": "surge",
    "stratification": "stratification",
    "gas-rise": "gas_rise",
    "conservation": "conservation",
    "heat": "heat",
}


def run(
    names: Iterable[str] | None = None,
    quick: bool = False,
    backend: str = "auto",
    progress: bool = True,
) -> list[Result]:
    """Run the experiments ``names`` (all when None) and return their results, in order.

    ``quick`` uses smaller grids and fewer steps (the whole suite in under a minute on two
    cores); ``progress`` shows a progress bar on a terminal.
    """
    from tqdm import tqdm

    chosen = list(EXPERIMENTS) if names is None else list(names)
    unknown = [n for n in chosen if n not in EXPERIMENTS]
    if unknown:
        raise InputError(
            f"unknown experiment(s) {', '.join(unknown)} (expected: {', '.join(EXPERIMENTS)})"
        )
    results: list[Result] = []
    bar = tqdm(chosen, unit="experiment", desc="validate", disable=None if progress else True)
    for name in bar:
        bar.set_postfix_str(name)
        module = importlib.import_module(f"{__package__}.{EXPERIMENTS[name]}")
        out = module.experiment(quick=quick, backend=backend)
        results.extend(out if isinstance(out, list) else [out])
    return results

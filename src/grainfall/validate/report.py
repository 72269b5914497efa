"""The suite's report: a Markdown page with a summary table and one section and plot per
result, and the results as JSON."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

from ..files import write_atomic
from .result import Result


def _number(value: float) -> str:
    return f"{value:.4g}"


def write_report(
    results: list[Result], out: str | Path, command: str, report: str | Path | None = None
) -> Path:
    """Write ``out/results.json``, ``out/NAME.png`` for each result and the report (``report``,
    ``out/report.md`` by default, linking the plots relative to itself); ``command`` is the
    command line that regenerates it. Returns the report's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = out / "report.md" if report is None else Path(report)
    plots = Path(os.path.relpath(out, report.parent))
    met = sum(r.passed for r in results)
    lines = [
        "# Physics validation",
        "",
        f"Regenerate with `{command}`. {met} of {len(results)} measurements are within the",
        "tolerance of their reference; the others are where the model departs from reality,",
        "and each section says why.",
        "",
        "| experiment | measured | reference | tolerance | verdict | source |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        verdict = "meets" if r.passed else "**misses**"
        lines.append(
            f"| [{r.name}](#{r.name}) | {_number(r.value)} {r.unit} | {_number(r.reference)} | "
            f"{r.bound} | {verdict} | {r.source} |"
        )
    for r in results:
        lines += ["", f"## {r.name}", "", f"Measured {_number(r.value)} ({r.unit}); reference "]
        lines[-1] += f"{_number(r.reference)}: {r.source}."
        if r.note:
            lines += ["", r.note[0].upper() + r.note[1:] + "."]
        if r.plot is not None:
            figure, axes = plt.subplots(figsize=(6, 4))
            r.plot(axes)
            axes.set_title(axes.get_title() or r.name)
            figure.tight_layout()
            buffer = io.BytesIO()
            figure.savefig(buffer, format="png", dpi=80)
            plt.close(figure)
            write_atomic(out / f"{r.name}.png", buffer.getvalue())
            lines += ["", f"![{r.name}]({(plots / f'{r.name}.png').as_posix()})"]
    write_atomic(out / "results.json", json.dumps([r.to_dict() for r in results], indent=1))
    write_atomic(report, "\n".join(lines) + "\n")
    return report
